"""Latency of Pipeline.run per 1280x720 frame, stage by stage (the layout of the paper's Table 6),
the latency levers against each other in the same run, the stream mode's frame rate, the cold
start of `visgrasp run`, and the same with every core busy; writes section "pipeline-latency" of
docs/benchmarks.md.

Run: .venv/bin/python benchmarks/pipeline_latency.py [--runs 20] [--frames 90] [--cold 3]

The levers are measured interleaved (one run of each in turn, `--runs` rounds), so that a load
that comes and goes on the machine falls on all of them alike.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import stamp, write_section  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from visgrasp.pipeline import STAGES, Pipeline  # noqa: E402
from visgrasp.records import ImuReading  # noqa: E402
from visgrasp.stream import StreamOptions  # noqa: E402

PAPER_MS = {"marker": 7, "detect": 470, "material": 228, "weight+plan": 3, "total": 708}
DATA = resources.files("visgrasp") / "data"
IMAGE = str(DATA / "demo_fpv.jpg")
IMU_FILE = str(DATA / "demo_imu.json")


def _spin(seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pass


def _set_threads(n: int | None) -> None:
    """n threads for OpenCV and torch (None: their defaults, one per core)."""
    import torch

    cores = os.cpu_count() or 1
    cv2.setNumThreads(n if n is not None else cores)
    torch.set_num_threads(n if n is not None else cores)


# (name, marker coarse-to-fine scale, threads); each row is measured against the one above it
LEVERS = [
    ("full-frame marker search, default threads (before)", None, None),
    ("+ marker found on the frame at 1/2, read at full resolution", 0.5, None),
    ("+ one thread for OpenCV and torch", 0.5, 1),
]


def measure_levers(pipe: Pipeline, img, imu, rounds: int) -> dict[str, dict[str, list[float]]]:
    out: dict[str, dict[str, list[float]]] = {name: {} for name, _, _ in LEVERS}
    results = {}
    for _ in range(rounds):
        for name, scale, threads in LEVERS:
            pipe.marker_coarse_scale = scale
            _set_threads(threads)
            r = pipe.run(img, imu)
            results.setdefault(name, r)
            for k, v in r.timings_ms.items():
                out[name].setdefault(k, []).append(v)
    ref = results[LEVERS[0][0]].model_copy(update={"timings_ms": {}})
    for name, r in results.items():  # a lever that changes the answer is no lever
        same = r.model_copy(update={"timings_ms": {}})
        if same.plan != ref.plan or same.size != ref.size or same.target != ref.target:
            print(f"warning: '{name}' changes the result", file=sys.stderr)
            out[name]["_changed"] = [1.0]
    return out


def stage_rows(samples: dict[str, list[float]]) -> list[str]:
    rows = []
    for k in ("load", *STAGES, "total"):
        if k not in samples:
            continue
        v = samples[k]
        rows.append(f"| {k} | {statistics.median(v):.1f} | {statistics.mean(v):.1f} | {max(v):.1f} | {PAPER_MS.get(k, '')} |")
    wp = [a + b for a, b in zip(samples["weight"], samples["plan"])]
    rows.insert(-1, f"| weight+plan | {statistics.median(wp):.1f} | {statistics.mean(wp):.1f} | {max(wp):.1f} | {PAPER_MS['weight+plan']} |")
    return rows


def demo_video(img: np.ndarray, cam, n: int, seed: int = 14) -> list[np.ndarray]:
    """A demo-like stream: the demo frame seen by a head that pans and tilts slowly (a pure
    rotation moves the image by the homography K R K^-1), with fresh sensor noise per frame."""
    k = cam.K
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        a = np.radians([0.8 * np.sin(i / 15.0), 1.5 * np.sin(i / 25.0), 0.0])
        h = k @ cv2.Rodrigues(a)[0] @ np.linalg.inv(k)
        f = cv2.warpPerspective(img, h, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)
        frames.append(np.clip(f + rng.normal(0, 2.0, f.shape), 0, 255).astype(np.uint8))
    return frames


def measure_stream(pipe: Pipeline, frames, imu, detect_every: int, background: bool = False) -> dict:
    t0 = time.perf_counter()
    opts = StreamOptions(detect_every=detect_every, background_detection=background)
    recs = list(pipe.stream(frames, [imu] * len(frames), options=opts))
    wall = time.perf_counter() - t0
    track = [r.timings_ms["total"] for r in recs if r.mode == "track"]
    detect = [r.timings_ms["total"] for r in recs if r.mode == "detect"]
    worst = max(r.timings_ms["total"] for r in recs[1:]) if len(recs) > 1 else float("nan")
    track_marker = [r.timings_ms["marker"] for r in recs if r.mode == "track"]
    track_tracker = [r.timings_ms["track"] for r in recs if r.mode == "track"]
    ids = {r.track_id for r in recs if r.status == "ok"}
    return {
        "frames": len(recs), "fps": len(recs) / wall, "ok": sum(r.status == "ok" for r in recs),
        "detect_n": len(detect), "track_n": len(track), "ids": len(ids),
        "track_ms": statistics.median(track) if track else float("nan"),
        "track_marker_ms": statistics.median(track_marker) if track_marker else float("nan"),
        "track_tracker_ms": statistics.median(track_tracker) if track_tracker else float("nan"),
        "detect_ms": statistics.median(detect) if detect else float("nan"),
        "worst_ms": worst, "results": sum(r.result is not None for r in recs),
        "std_first": next(r.size.width_std_cm for r in recs if r.size is not None),
        "std_last": recs[-1].size.width_std_cm if recs[-1].size is not None else float("nan"),
        "views_last": recs[-1].size_views,
    }


def _stream_rows(cols: list[dict]) -> list[str]:
    def row(label, fmt):
        return f"| {label} | " + " | ".join(fmt(c) for c in cols) + " |"

    return [
        row("frames per second (wall, all frames)", lambda c: f"{c['fps']:.1f}"),
        row("tracking frame, median ms (marker / tracker)",
            lambda c: f"{c['track_ms']:.1f} ({c['track_marker_ms']:.1f} / {c['track_tracker_ms']:.1f})"),
        row("detection frame (the stream waits), median ms", lambda c: f"{c['detect_ms']:.1f}"),
        row("slowest frame after the first, ms", lambda c: f"{c['worst_ms']:.1f}"),
        row("frames ok / detection / tracking / full results taken in",
            lambda c: f"{c['ok']} / {c['detect_n']} / {c['track_n']} / {c['results']}"),
        row("target identities seen", lambda c: f"{c['ids']}"),
        row("fused width 1-sigma, first -> last frame (views)",
            lambda c: f"{c['std_first']:.2f} -> {c['std_last']:.2f} cm ({c['views_last']})"),
    ]


def grabcut_sides(sides=(200, 160, 128, 96)) -> list[str]:
    """GrabCut's working size (the crop's longer side) against time and size error on the committed
    FPV set (tests/data/fpv: the true target boxes, the marker as detected)."""
    from visgrasp.detect.sizing import ArucoSizer, refine_mask_in_box
    from visgrasp.errors import MarkerError
    from visgrasp.eval.dataset import load_dataset
    from visgrasp.records import Detection

    ds = load_dataset(Path(__file__).resolve().parent.parent / "tests" / "data" / "fpv")
    sizer = ArucoSizer(camera=ds.camera)
    items = []
    for ann in ds:
        img = ds.load_image(ann)
        try:
            marker = sizer.detect_marker(img)
        except MarkerError:
            continue
        t = ann.target
        items.append((img, marker, Detection(category=t.category, bbox_xyxy=t.bbox_xyxy), t.size_cm))
    rows = []
    for rnd in range(2):  # two interleaved passes; the timing is the median over both
        for side in sides:
            for img, marker, det, truth in items:
                a = time.perf_counter()
                mask = refine_mask_in_box(img, det.bbox_xyxy, max_side_px=side)
                ms = (time.perf_counter() - a) * 1000.0
                size = sizer.measure(det, marker, mask=mask, camera=ds.camera)
                rows.append((side, ms, abs(size.width_cm - truth[0]) / truth[0], abs(size.height_cm - truth[1]) / truth[1]))
    out = []
    for side in sides:
        r = [x for x in rows if x[0] == side]
        mape = 100.0 * float(np.mean([x[2] for x in r] + [x[3] for x in r]))
        out.append(f"| {side}{' (default)' if side == 200 else ''} | {statistics.median(x[1] for x in r):.1f} | "
                   f"{mape:.2f} |")
    return [f"GrabCut's working size on the {len(items)} committed FPV images (true boxes): the mask's cost "
            "against the size error (mean of |width| and |height| relative errors)", "",
            "| crop's longer side px | GrabCut median ms | size MAPE % |", "|---|---|---|", *out]


COLD_CODE = """
import resource, sys, time
t0 = time.perf_counter()
from visgrasp.cli import main
rc = main(sys.argv[1:])
print("COLD", time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)
"""
COLD_API_CODE = """
import resource, sys, time
t0 = time.perf_counter()
from visgrasp.pipeline import Pipeline
from visgrasp.records import ImuReading
imu = ImuReading.from_file(sys.argv[2])
Pipeline(load_in_background=sys.argv[3] == "1").run(sys.argv[1], imu).to_json()
print("COLD", time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)
"""
COLD_VARIANTS = [
    ("`Pipeline().run(demo, imu)`, classifier loaded first (before)", COLD_API_CODE, [IMAGE, IMU_FILE, "0"]),
    ("`Pipeline(load_in_background=True).run(demo, imu)`", COLD_API_CODE, [IMAGE, IMU_FILE, "1"]),
    ("`visgrasp run demo.jpg --imu demo_imu.json --json`", COLD_CODE,
     ["run", IMAGE, "--imu", IMU_FILE, "--json"]),
    ("`visgrasp run ... --material metal` (no classifier loaded)", COLD_CODE,
     ["run", IMAGE, "--imu", IMU_FILE, "--json", "--material", "metal"]),
]


def measure_cold(repeats: int) -> list[tuple[str, float, float, float]]:
    """Wall seconds from process start (interpreter included) and peak RSS of each variant."""
    samples: dict[str, list[tuple[float, float]]] = {name: [] for name, _, _ in COLD_VARIANTS}
    for _ in range(repeats):
        for name, code, argv in COLD_VARIANTS:
            t0 = time.perf_counter()
            # through a shell that forks the interpreter (`; exit $?` keeps it from exec'ing it), so that
            # the child's peak RSS does not start from this process's
            p = subprocess.run(["/bin/sh", "-c", '"$@"; exit $?', "sh", sys.executable, "-c", code, *argv],
                               capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if p.returncode != 0:
                raise SystemExit(f"cold start '{name}' failed: {p.stderr.strip().splitlines()[-1:]}")
            line = [x for x in p.stderr.splitlines() if x.startswith("COLD")][-1]
            samples[name].append((wall, int(line.split()[2]) / 1024.0))
    return [(name, statistics.median(w for w, _ in s), min(w for w, _ in s), max(m for _, m in s))
            for name, s in samples.items()]


def import_time_s(repeats: int = 5) -> float:
    code = "import time; t = time.perf_counter(); import visgrasp; print(time.perf_counter() - t)"
    return statistics.median(float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                                  check=True).stdout) for _ in range(repeats))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20, help="interleaved rounds of the levers")
    ap.add_argument("--frames", type=int, default=90, help="frames of the demo-like stream")
    ap.add_argument("--detect-every", type=int, default=15)
    ap.add_argument("--cold", type=int, default=3, help="cold starts per variant")
    args = ap.parse_args()
    # cold starts first, while this process is small (a child's peak RSS counts from its fork)
    cold = measure_cold(args.cold)
    imp = import_time_s()
    imu = ImuReading.model_validate_json(Path(IMU_FILE).read_text())
    img = cv2.imread(IMAGE)
    pipe = Pipeline.default()
    material_note = "shipped classifier" if pipe.material_classifier is not None else "no classifier (conservative fallback)"
    pipe.run(img, imu)  # warm-up: model loading and first-inference allocation

    levers = measure_levers(pipe, img, imu, args.runs)
    lever_rows = []
    prev = None
    for name, _scale, _threads in LEVERS:
        s = levers[name]
        tot, mk = statistics.median(s["total"]), statistics.median(s["marker"])
        vs = "" if prev is None else f"{(tot - prev) / prev:+.0%}"
        changed = " (changes the result)" if "_changed" in s else ""
        lever_rows.append(f"| {name}{changed} | {mk:.1f} | {statistics.median(s['detect']):.1f} | "
                          f"{statistics.median(s['size']):.1f} | {statistics.median(s['material']):.1f} | {tot:.1f} | {vs} |")
        prev = tot
    # the package's defaults from here on: coarse-to-fine marker search, default thread counts
    pipe.marker_coarse_scale = Pipeline.marker_coarse_scale
    _set_threads(None)
    kept = levers[LEVERS[1][0]]

    grabcut_rows = grabcut_sides()
    frames = demo_video(img, pipe.camera, args.frames)
    pipe.run(frames[0], imu)
    st = measure_stream(pipe, frames, imu, args.detect_every)
    st_bg = measure_stream(pipe, frames, imu, args.detect_every, background=True)

    # the same with every core kept busy by another process (a control loop, a logger, ...)
    spinners = [mp.Process(target=_spin, args=(900.0,), daemon=True) for _ in range(mp.cpu_count())]
    for p in spinners:
        p.start()
    try:
        busy = {}
        for _ in range(max(5, args.runs // 2)):
            r = pipe.run(img, imu)
            for k, v in r.timings_ms.items():
                busy.setdefault(k, []).append(v)
        st_busy = measure_stream(pipe, frames[: max(30, args.frames // 2)], imu, args.detect_every)
        st_busy_bg = measure_stream(pipe, frames[: max(30, args.frames // 2)], imu, args.detect_every, background=True)
    finally:
        for p in spinners:
            p.terminate()

    load = os.getloadavg()
    md = "\n".join(
        [
            "## Pipeline latency per 1280x720 frame (`benchmarks/pipeline_latency.py`)",
            "",
            stamp(),
            f"Load average at the end: {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / 15 min) on "
            f"{os.cpu_count()} cores: other work on the machine shows in every figure, alike for the "
            "rows measured interleaved.",
            "",
            f"Frame: the shipped demo (`src/visgrasp/data/demo_fpv.jpg`); detector: COCO SSD-MobileNetV2 "
            f"300x300 through cv2.dnn; material: {material_note}. The paper's figures (Table 6: E5-1260 CPU, "
            "YOLOv4 + ResNet50V2) are for comparison.",
            "",
            f"### Levers, measured interleaved ({args.runs} rounds), each against the row above",
            "",
            "| configuration | marker ms | detect ms | size ms | material ms | total ms (median) | vs row above |",
            "|---|---|---|---|---|---|---|",
            *lever_rows,
            "",
            "Each row's result (target, size, plan) is compared with the first row's; a row that changes it "
            "is marked. The package keeps the coarse-to-fine marker search (`Pipeline.marker_coarse_scale = "
            "0.5`, the same pose as the full-frame search: tests/detect/test_marker_roi.py). Thread counts are "
            "process-wide settings left to the application (`cv2.setNumThreads`, `torch.set_num_threads`); "
            "the tables below use the defaults.",
            "",
            *grabcut_rows,
            "",
            "A smaller GrabCut crop is kept only if it loses no accuracy; the default stays at 200 px unless "
            "the table says otherwise.",
            "",
            "### Warm single frame, per stage (the package's defaults: the second row above)",
            "",
            "| stage | median ms | mean ms | max ms | paper ms |",
            "|---|---|---|---|---|",
            *stage_rows(kept),
            "",
            f"### Stream mode (`Pipeline.stream`), demo-like stream: {st['frames']} frames of the demo frame "
            "under a slow pan and tilt (+-1.5 / +-0.8 deg) with sensor noise",
            "",
            f"Full detection every {args.detect_every} frames (or on a lost target); between them the marker "
            "is searched next to its last position and the target box follows an NCC template search (a "
            "template of at most 64 px). Synchronous: the stream waits for each detection. Background "
            "(`StreamOptions(background_detection=True)`): periodic detections run in a worker thread while "
            "the stream goes on tracking, and their result is taken in when it is ready.",
            "",
            "| | synchronous | background detection | synchronous, every core busy | background, every core busy |",
            "|---|---|---|---|---|",
            *_stream_rows([st, st_bg, st_busy, st_busy_bg]),
            "",
            f"### Cold start (a fresh process per run, median of {args.cold}; peak memory = max RSS)",
            "",
            f"`import visgrasp`: {imp * 1000:.0f} ms (median of 5; numpy and pydantic, no torch or OpenCV).",
            "",
            "| command | wall s (median) | wall s (best) | peak MB |",
            "|---|---|---|---|",
            *[f"| {name} | {med:.2f} | {best:.2f} | {mem:.0f} |" for name, med, best, mem in cold],
            "",
            f"### Warm single frame with every core kept busy by {mp.cpu_count()} spinning processes "
            f"({max(5, args.runs // 2)} runs; torch runs with OMP_WAIT_POLICY=PASSIVE, set by visgrasp.material "
            "unless the user set it)",
            "",
            "| stage | median ms | mean ms | max ms | paper ms |",
            "|---|---|---|---|---|",
            *stage_rows(busy),
        ]
    )
    write_section("pipeline-latency", md)
    print(md)


if __name__ == "__main__":
    main()
