"""Latency of Pipeline.run per 1280x720 frame, stage by stage (the layout of the paper's Table 6),
the latency levers against each other in the same run, the stream mode's frame rate, the cold
start of `visgrasp run`, and the same with every core busy; writes section "pipeline-latency" of
docs/benchmarks.md.

Run: .venv/bin/python benchmarks/pipeline_latency.py [--runs 20] [--frames 90] [--cold 3]
The section records how long the run took (21 min at a load average of 12 on 2 cores);
--quick does fewer rounds and only prints its tables (a smoke run, not written to the page).

The levers and the backends are measured interleaved (one run of each in turn, `--runs` rounds),
so that a load that comes and goes on the machine falls on all of them alike. The cold starts use
a cache folder of their own (VISGRASP_CACHE_DIR), filled by the first of them.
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
from typing import NamedTuple

sys.path.insert(0, str(Path(__file__).resolve().parent))

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from _report import stamp, write_section  # noqa: E402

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


def _planned_all(*args, **kw):
    """The weight stage's conservative choice as it was made before: a plan per material, of
    which only the material, its weight and the cap were kept (the quantile planner replans)."""
    from visgrasp.physics.conservative import plan_conservative

    mat, weight, plan = plan_conservative(*args, **kw)
    return mat, weight, plan.force_cap_n


class Lever(NamedTuple):
    """One row of the lever table: the pipeline's settings while it is measured."""

    name: str
    scale: float | None  # the marker's coarse-to-fine search scale (None: the full frame)
    threads: int | None  # OpenCV + torch threads (None: their defaults)
    backend: str  # the material classifier's backend
    plan_all: bool  # the weight stage plans every material first
    beside: bool  # the material classified in a worker thread beside the size stage
    fast_fit: bool  # the world fit's fast paths
    ssd: str  # where the COCO SSD runs (a key of the SSD table below)
    parallel: bool  # the head's zoom passes in a worker thread beside its other passes
    scan: bool = False  # the world fit's pitch scan at world_fit.SCAN_QUALITY (refit at full)
    gate: bool = False  # the zoom passes only on a spoon/fork of the ROI pass (learned_zoom_gate)


def _levers() -> list[Lever]:
    """Each row measured against the one above it, and written as what it changes of it."""
    rows = [
        Lever(
            name="full-frame marker search, material on torch, default threads (before)",
            scale=None,
            threads=None,
            backend="torch",
            plan_all=True,
            beside=False,
            fast_fit=False,
            ssd="cv2",
            parallel=False,
        )
    ]
    steps: list[dict] = [
        dict(
            name="+ marker found on the frame at 1/2, read at full resolution",
            scale=0.5,
        ),
        dict(
            name="+ material classifier on ONNX Runtime (1 thread)",
            backend="onnxruntime",
        ),
        dict(
            name="+ weight stage: the conservative material without a plan per material",
            plan_all=False,
        ),
        dict(
            name="+ material classified in a worker thread beside the size stage",
            beside=True,
        ),
        dict(
            name="+ world fit: stacked disc tests, axis search stopped once its comparisons are "
            "settled, 4 bisection steps per batch",
            fast_fit=True,
        ),
        dict(
            name="+ COCO SSD on ONNX Runtime (2 threads; its graph rebuilt from cv2.dnn's weights), "
            "all 91 classes scored",
            ssd="onnxruntime-all",
        ),
        dict(
            name="+ the SSD's class predictors cut to the 13 classes of the grasp categories",
            ssd="onnxruntime",
        ),
        dict(
            name="+ the head's cutlery zoom pass in a worker thread beside its ROI pass and the "
            "SSD",
            parallel=True,
        ),
        dict(
            name="+ the zoom pass only when the head's ROI pass has a spoon or fork at 0.05 or "
            "more, or nothing is kept (detector.learned_zoom_gate)",
            gate=True,
        ),
        dict(
            name="+ marker found on the frame at 1/4 (not 1/2)",
            scale=0.25,
        ),
        dict(
            name="+ one thread for OpenCV (and torch)",
            scale=0.5,  # against the package's 1/2, not the row above's 1/4
            threads=1,
        ),
        dict(
            name="the package's defaults (row 10) + the world fit's pitch scan at fewer search steps "
            "(world_fit.SCAN_QUALITY, the centre refitted at it, the pitch found refitted at full "
            "quality; not the default: benchmarks/world_fit_scan.py)",
            threads=None,
            scan=True,
        ),
    ]
    for step in steps:
        rows.append(rows[-1]._replace(**step))
    return rows


LEVERS = _levers()
KEPT = 9  # the row of the package's defaults


def measure_levers(
    pipe: Pipeline, classifiers: dict, ssds: dict, img, imu, rounds: int
) -> dict[str, dict[str, list[float]]]:
    out: dict[str, dict[str, list[float]]] = {name: {} for name, *_ in LEVERS}
    results = {}
    import visgrasp.detect.sizing as S
    import visgrasp.pipeline as P

    choice, scan0 = P.conservative_choice, S.PITCH_SCAN_QUALITY
    for _ in range(rounds):
        for (
            name,
            scale,
            threads,
            backend,
            plan_all,
            beside,
            fast_fit,
            ssd,
            par,
            scan,
            gate,
        ) in LEVERS:
            _scan_quality(scan)
            _ssd_pass(pipe).base = ssds[ssd]
            _parallel_passes(pipe, par)
            _zoom_gate(pipe, gate)
            pipe.marker_coarse_scale = scale
            pipe.material_beside_size = beside
            _fast_world_fit(fast_fit)
            pipe.material_classifier = classifiers[backend]
            P.conservative_choice = _planned_all if plan_all else choice  # type: ignore[assignment]
            _set_threads(threads)
            r = pipe.run(img, imu)
            results.setdefault(name, r)
            for k, v in r.timings_ms.items():
                out[name].setdefault(k, []).append(v)
    ref = results[LEVERS[0][0]].model_copy(update={"timings_ms": {}})
    scans = {lv.name: lv.scan for lv in LEVERS}
    for name, r in results.items():  # a lever that changes the answer is no lever
        same = r.model_copy(update={"timings_ms": {}})
        if (
            # the weight goes with width^2 x height: a plan within three times the size's bound
            not _same_plan(same.plan, ref.plan, 1e-4 if not scans[name] else 3 * SCAN_BOUND)
            or not _same_size(same.size, ref.size, 0.0 if not scans[name] else SCAN_BOUND)
            or not _same_target(same.target, ref.target)
            or same.material.label != ref.material.label
        ):
            print(f"warning: '{name}' changes the result", file=sys.stderr)
            out[name]["_changed"] = [1.0]
    P.conservative_choice = choice  # type: ignore[assignment]
    _fast_world_fit(True)
    S.PITCH_SCAN_QUALITY = scan0
    return out


# the pitch scan lever's bound: sizes (and the plan's figures) within this share of the full scan's
SCAN_BOUND = 0.005


def _scan_quality(on: bool) -> None:
    """The pitch scan's fits at world_fit.SCAN_QUALITY, or at full quality (the scan before)."""
    import visgrasp.detect.sizing as S
    from visgrasp.detect.world_fit import SCAN_QUALITY

    S.PITCH_SCAN_QUALITY = SCAN_QUALITY if on else None


def _same_size(a, b, rel: float) -> bool:
    """Sizes equal (rel 0), or their width and height within rel (the notes' words the same)."""
    if a is None or b is None or rel == 0.0:
        return a == b
    return (
        abs(a.width_cm - b.width_cm) <= rel * abs(b.width_cm)
        and abs(a.height_cm - b.height_cm) <= rel * abs(b.height_cm)
        and a.model == b.model
        and [n.split()[:3] for n in a.notes] == [n.split()[:3] for n in b.notes]
    )


def _same_target(a, b) -> bool:
    """The same target up to the SSD runtimes' last digits (boxes within 0.01 px, scores 1e-4:
    float32 sums in another order; the table of the SSD runtimes below)."""
    if a is None or b is None:
        return a is b
    return (
        a.category == b.category
        and a.source == b.source
        and max(abs(x - y) for x, y in zip(a.bbox_xyxy, b.bbox_xyxy)) <= 0.01
        and abs(a.score - b.score) <= 1e-4
        and a.model_dump(exclude={"bbox_xyxy", "score"})
        == b.model_dump(exclude={"bbox_xyxy", "score"})
    )


def _ssd_all_classes(ssd_ort):
    """A copy of the ONNX Runtime SSD detector whose export scores all of COCO's classes."""
    from visgrasp.detect import ssd_runtime as R
    from visgrasp.detect.detector import SsdMobileNetDetector

    cfg = ssd_ort.config
    graph, pbtxt = SsdMobileNetDetector.model_files(cfg)
    d = SsdMobileNetDetector.__new__(SsdMobileNetDetector)
    d.__dict__.update(ssd_ort.__dict__)
    d.ort = R.load(graph, pbtxt, cfg.input_size, cfg.swap_rb, "onnxruntime")
    d.warm_up()
    return d


def _ssd_pass(pipe: Pipeline):
    """The default detector's SSD passes (a MultiPassDetector whose `base` is the SSD)."""
    return pipe.detector.ssd  # type: ignore[attr-defined]


def _parallel_passes(pipe: Pipeline, on: bool) -> None:
    """The default detector's zoom passes in a worker thread (detector.parallel_passes) or in turn
    (the same detections: tests/detect/test_learned.py)."""
    det = pipe.detector
    det.config = det.config.model_copy(update={"parallel_passes": on})  # type: ignore[attr-defined]


def _zoom_gate(pipe: Pipeline, on: bool) -> None:
    """The default detector's zoom passes gated by its ROI pass (the package's
    detector.learned_zoom_gate; the detector is built with it) or run on every frame (None)."""
    from visgrasp.config import DetectorConfig

    det = pipe.detector
    gate = DetectorConfig().learned_zoom_gate if on else None
    det.config = det.config.model_copy(update={"learned_zoom_gate": gate})  # type: ignore[attr-defined]


def _fast_world_fit(on: bool) -> None:
    """The world fit's fast paths on (the package's default) or off (the reference paths: the same
    sizes, tests/detect/test_world_fit_fast.py)."""
    import visgrasp.detect.world_fit as WF
    from visgrasp.detect.world_geometry import DiscBatch

    DiscBatch.use_stacked = on
    DiscBatch.LOOKAHEAD = 4 if on else 1
    WF.AXIS_SEARCH_STOPS_EARLY = on


def _same_plan(a, b, rel: float = 1e-4) -> bool:
    """Plans equal up to the classifier backends' last digits (probabilities within ~1e-6)."""
    if a is None or b is None:
        return a is b
    da, db = a.model_dump(), b.model_dump()

    def close(x, y) -> bool:
        if isinstance(x, dict) and isinstance(y, dict):
            return x.keys() == y.keys() and all(close(x[k], y[k]) for k in x)
        if isinstance(x, (list, tuple)) and isinstance(y, (list, tuple)):
            return len(x) == len(y) and all(close(u, v) for u, v in zip(x, y))
        if isinstance(x, float) and isinstance(y, (int, float)):
            return abs(x - y) <= rel * max(1.0, abs(x), abs(y))
        return x == y

    return close(da, db)


def stage_rows(samples: dict[str, list[float]]) -> list[str]:
    rows = []
    for k in ("load", *STAGES, "total"):
        if k not in samples:
            continue
        v = samples[k]
        rows.append(
            f"| {k} | {statistics.median(v):.1f} | {statistics.mean(v):.1f} | {max(v):.1f} | {PAPER_MS.get(k, '')} |"
        )
    wp = [a + b for a, b in zip(samples["weight"], samples["plan"])]
    rows.insert(
        -1,
        f"| weight+plan | {statistics.median(wp):.1f} | {statistics.mean(wp):.1f} | {max(wp):.1f} | {PAPER_MS['weight+plan']} |",
    )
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
        f = cv2.warpPerspective(
            img,
            h,
            (img.shape[1], img.shape[0]),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        frames.append(np.clip(f + rng.normal(0, 2.0, f.shape), 0, 255).astype(np.uint8))
    return frames


def measure_stream(
    pipe: Pipeline, frames, imu, detect_every: int, background: bool = False
) -> dict:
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
        "frames": len(recs),
        "fps": len(recs) / wall,
        "ok": sum(r.status == "ok" for r in recs),
        "detect_n": len(detect),
        "track_n": len(track),
        "ids": len(ids),
        "track_ms": statistics.median(track) if track else float("nan"),
        "track_marker_ms": statistics.median(track_marker) if track_marker else float("nan"),
        "track_tracker_ms": statistics.median(track_tracker) if track_tracker else float("nan"),
        "detect_ms": statistics.median(detect) if detect else float("nan"),
        "worst_ms": worst,
        "results": sum(r.result is not None for r in recs),
        "std_first": next(r.size.width_std_cm for r in recs if r.size is not None),
        "std_last": recs[-1].size.width_std_cm if recs[-1].size is not None else float("nan"),
        "views_last": recs[-1].size_views,
    }


def _stream_rows(cols: list[dict]) -> list[str]:
    def row(label, fmt):
        return f"| {label} | " + " | ".join(fmt(c) for c in cols) + " |"

    return [
        row("frames per second (wall, all frames)", lambda c: f"{c['fps']:.1f}"),
        row(
            "tracking frame, median ms (marker / tracker)",
            lambda c: (
                f"{c['track_ms']:.1f} ({c['track_marker_ms']:.1f} / {c['track_tracker_ms']:.1f})"
            ),
        ),
        row("detection frame (the stream waits), median ms", lambda c: f"{c['detect_ms']:.1f}"),
        row("slowest frame after the first, ms", lambda c: f"{c['worst_ms']:.1f}"),
        row(
            "frames ok / detection / tracking / full results taken in",
            lambda c: f"{c['ok']} / {c['detect_n']} / {c['track_n']} / {c['results']}",
        ),
        row("target identities seen", lambda c: f"{c['ids']}"),
        row(
            "fused width 1-sigma, first -> last frame (views)",
            lambda c: f"{c['std_first']:.2f} -> {c['std_last']:.2f} cm ({c['views_last']})",
        ),
    ]


def size_parts(pipe: Pipeline, img, imu, rounds: int) -> list[str]:
    """The size stage's two parts on the demo frame, interleaved: GrabCut inside the target box
    (`segment_target`) and the world fit of its mask (`ArucoSizer.measure`), the fit with its fast
    paths and with the reference paths; the sizes of both compared."""
    from visgrasp.detect.sizing import segment_target

    r = pipe.run(img, imu)
    target, marker, cam = r.target, r.marker, pipe.camera
    cfg = pipe.config.sizing
    times: dict[str, list[float]] = {"grabcut": [], "fast": [], "reference": []}
    sizes = {}
    for _ in range(rounds):
        t = time.perf_counter()
        mask = segment_target(img, target, cfg, False, [])
        times["grabcut"].append((time.perf_counter() - t) * 1000.0)
        for name, on in (("reference", False), ("fast", True)):
            _fast_world_fit(on)
            t = time.perf_counter()
            sizes[name] = pipe.sizer.measure(target, marker, mask=mask, camera=cam)
            times[name].append((time.perf_counter() - t) * 1000.0)
    _fast_world_fit(True)
    same = "the same size" if sizes["fast"] == sizes["reference"] else "A DIFFERENT SIZE"
    med = {k: statistics.median(v) for k, v in times.items()}
    return [
        f"The size stage's parts on the demo frame ({rounds} rounds, interleaved; {same} on both "
        f"paths: {sizes['fast'].width_cm:.2f} x {sizes['fast'].height_cm:.2f} cm, "
        f"{sizes['fast'].model})",
        "",
        "| part | median ms |",
        "|---|---|",
        f"| GrabCut inside the target box (200 px crop, 3 iterations) | {med['grabcut']:.1f} |",
        f"| world fit, reference paths (before) | {med['reference']:.1f} |",
        f"| world fit, fast paths | {med['fast']:.1f} |",
    ]


# (crop's longer side px, GrabCut iterations, coarse side px, coarse iterations); the first is the
# package's default; a coarse side runs GrabCut there first and starts the iterations at the
# crop's side from its mask
GRABCUT_VARIANTS = [
    (200, 3, None, 0),
    (200, 2, None, 0),
    (200, 1, None, 0),
    (160, 3, None, 0),
    (128, 3, None, 0),
    (96, 3, None, 0),
    (200, 1, 128, 3),
    (200, 1, 100, 3),
    (200, 2, 100, 2),
    (200, 1, 128, 2),
]


def grabcut_sides(variants=GRABCUT_VARIANTS) -> list[str]:
    """GrabCut's working size (the crop's longer side) and iteration count against time, size
    error, and the change from the default's mask and size, on the committed FPV set
    (tests/data/fpv: the true target boxes, the marker as detected)."""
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
            marker = sizer.detect_marker(img, imu=ann.imu)  # as the pipeline does
        except MarkerError:
            continue
        t = ann.target
        items.append(
            (img, marker, Detection(category=t.category, bbox_xyxy=t.bbox_xyxy), t.size_cm)
        )
    times: dict[tuple, list[float]] = {v: [] for v in variants}
    got: dict[tuple, list] = {v: [] for v in variants}  # (mask, width, height) per image
    for _round in range(2):  # two interleaved passes; the timing is the median over both
        for v in variants:
            side, iters, coarse, coarse_iters = v
            for img, marker, det, _truth in items:
                a = time.perf_counter()
                mask = refine_mask_in_box(
                    img,
                    det.bbox_xyxy,
                    iterations=iters,
                    max_side_px=side,
                    coarse_side_px=coarse,
                    coarse_iterations=coarse_iters,
                )
                times[v].append((time.perf_counter() - a) * 1000.0)
                if _round == 0:
                    size = sizer.measure(det, marker, mask=mask, camera=ds.camera)
                    got[v].append((mask, size.width_cm, size.height_cm))
    ref = got[variants[0]]
    out = []
    for v in variants:
        errs, change, ious = [], [], []
        for (mask, w, h), (rmask, rw, rh), (*_, truth) in zip(got[v], ref, items):
            errs += [abs(w - truth[0]) / truth[0], abs(h - truth[1]) / truth[1]]
            change.append(max(abs(w - rw) / rw, abs(h - rh) / rh))
            ious.append((mask & rmask).sum() / max(1, (mask | rmask).sum()))
        default = " (default)" if v == variants[0] else ""
        first = "" if v[2] is None else f"; first {v[3]} at {v[2]} px"
        out.append(
            f"| {v[0]} | {v[1]}{default}{first} | {statistics.median(times[v]):.1f} | "
            f"{100.0 * float(np.mean(errs)):.2f} | {100.0 * max(change):.1f} | "
            f"{sum(c > 0.01 for c in change)} | {min(ious):.3f} |"
        )
    return [
        f"GrabCut's working size and iterations on the {len(items)} committed FPV images (true "
        "boxes): the mask's cost against the size error (mean of |width| and |height| relative "
        "errors) and against the default's own mask and size",
        "",
        "| crop's longer side px | iterations | GrabCut median ms | size MAPE % | largest size "
        "change vs default % | images whose size moves > 1% | smallest mask IoU with default |",
        "|---|---|---|---|---|---|---|",
        *out,
    ]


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
from visgrasp.config import PipelineConfig
from visgrasp.pipeline import Pipeline
from visgrasp.records import ImuReading
imu = ImuReading.from_file(sys.argv[2])
cfg = PipelineConfig()
cfg.material.backend = sys.argv[4]
Pipeline.material_after_detector = sys.argv[5:] != ["together"]
Pipeline(cfg, load_in_background=sys.argv[3] == "1").run(sys.argv[1], imu).to_json()
print("COLD", time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)
"""
# the same, with the cyclic garbage collector left on (visgrasp run pauses it)
COLD_GC_CODE = "import gc\ngc.disable = lambda: None\n" + COLD_CODE
# the same without importing scipy.special ahead in a thread
COLD_NO_PREFETCH_CODE = COLD_CODE.replace(
    "from visgrasp.cli import main",
    "from visgrasp.pipeline import Pipeline\nPipeline.prefetch_imports = ()\nfrom visgrasp.cli import main",
)
# ... and with the marker's level-prior refinement through scipy.optimize's MINPACK, as before
COLD_SCIPY_MARKER_CODE = COLD_NO_PREFETCH_CODE.replace(
    "from visgrasp.cli import main",
    """import visgrasp.detect.marker as _m
def _lm(fun, x0, scale, **kw):
    from scipy.optimize import least_squares
    sol = least_squares(fun, x0, method="lm", x_scale=scale)
    return sol.x if sol.success else None
_m.levenberg_marquardt = _lm
from visgrasp.cli import main""",
)
# ... and with the COCO SSD on cv2.dnn (its graph read, no ONNX export loaded)
COLD_CV2_SSD_CODE = COLD_CODE.replace(
    "from visgrasp.cli import main",
    "import visgrasp.detect.ssd_runtime as _s\n_s.load = lambda *a, **k: None\n"
    "from visgrasp.cli import main",
)
RUN_ARGS = ["run", IMAGE, "--imu", IMU_FILE, "--json"]
COLD_FIRST = (
    "`visgrasp run demo.jpg --imu demo_imu.json --json`, first use: empty cache "
    "(exports the classifier and the COCO SSD to ONNX)",
    COLD_CODE,
    RUN_ARGS,
)
COLD_VARIANTS = [
    (
        "`Pipeline().run(demo, imu)`, torch classifier, models loaded one after the other (before)",
        COLD_API_CODE,
        [IMAGE, IMU_FILE, "0", "torch"],
    ),
    (
        "`Pipeline(load_in_background=True).run(demo, imu)`, torch classifier",
        COLD_API_CODE,
        [IMAGE, IMU_FILE, "1", "torch"],
    ),
    (
        "`Pipeline(load_in_background=True).run(demo, imu)`, ONNX Runtime classifier",
        COLD_API_CODE,
        [IMAGE, IMU_FILE, "1", "onnxruntime"],
    ),
    (
        "`Pipeline(load_in_background=True).run(demo, imu)`, ONNX Runtime classifier loaded at the "
        "same time as the detector (not after it)",
        COLD_API_CODE,
        [IMAGE, IMU_FILE, "1", "onnxruntime", "together"],
    ),
    (
        "`Pipeline(load_in_background=True).run(demo, imu)`, classifier through cv2.dnn",
        COLD_API_CODE,
        [IMAGE, IMU_FILE, "1", "opencv"],
    ),
    (
        "`visgrasp run demo.jpg --imu demo_imu.json --json` (the default: ONNX Runtime, "
        "background loading)",
        COLD_CODE,
        RUN_ARGS,
    ),
    ("`visgrasp run ...`, the COCO SSD on cv2.dnn (before)", COLD_CV2_SSD_CODE, RUN_ARGS),
    ("`visgrasp run ...`, the garbage collector left on during the run", COLD_GC_CODE, RUN_ARGS),
    (
        "`visgrasp run ... --material metal` (no classifier loaded)",
        COLD_CODE,
        [*RUN_ARGS, "--material", "metal"],
    ),
    (
        "`visgrasp run ...`, the marker refined through scipy.optimize, scipy.special imported "
        "when the plan needs it (before)",
        COLD_SCIPY_MARKER_CODE,
        RUN_ARGS,
    ),
    (
        "`visgrasp run ...`, the marker refined by its own solver, scipy.special imported when "
        "the plan needs it",
        COLD_NO_PREFETCH_CODE,
        RUN_ARGS,
    ),
]


def _progress(what: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {what}", file=sys.stderr, flush=True)


def _cold_once(code: str, argv: list[str], env: dict) -> tuple[float, float]:
    t0 = time.perf_counter()
    # through a shell that forks the interpreter (`; exit $?` keeps it from exec'ing it), so
    # that the child's peak RSS does not start from this process's
    p = subprocess.run(
        ["/bin/sh", "-c", '"$@"; exit $?', "sh", sys.executable, "-c", code, *argv],
        capture_output=True,
        text=True,
        env=env,
    )
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"cold start {argv} failed: {p.stderr.strip().splitlines()[-1:]}")
    line = [x for x in p.stderr.splitlines() if x.startswith("COLD")][-1]
    return wall, int(line.split()[2]) / 1024.0


def measure_cold(repeats: int, cache: Path, variants=None) -> list[tuple[str, float, float, float]]:
    """Wall seconds from process start (interpreter included) and peak RSS of each variant, with
    `cache` as the ONNX export cache (filled before the first variant)."""
    env = {**os.environ, "VISGRASP_CACHE_DIR": str(cache)}
    variants = variants or COLD_VARIANTS
    samples: dict[str, list[tuple[float, float]]] = {name: [] for name, _, _ in variants}
    for _ in range(repeats):
        for name, code, argv in variants:
            _progress(f"cold start: {name}")
            samples[name].append(_cold_once(code, argv, env))
    return [
        (name, statistics.median(w for w, _ in s), min(w for w, _ in s), max(m for _, m in s))
        for name, s in samples.items()
    ]


def import_time_s(repeats: int = 5) -> float:
    code = "import time; t = time.perf_counter(); import visgrasp; print(time.perf_counter() - t)"
    return statistics.median(
        float(
            subprocess.run(
                [sys.executable, "-c", code], capture_output=True, text=True, check=True
            ).stdout
        )
        for _ in range(repeats)
    )


def detect_passes(pipe: Pipeline, img, imu, rounds: int) -> list[str]:
    """The default detector's three passes on the demo frame as they run in `detect` (the zoom
    pass in its worker thread beside the head's ROI pass and then the SSD on the main thread):
    wall and thread CPU time of each, interleaved with the same detect with the passes in turn
    and with the zoom pass on a head session of two ONNX Runtime threads (not one)."""
    import copy

    from visgrasp import onnx_cache as C

    r = pipe.run(img, imu)
    det, corners = pipe.detector, r.marker.corners_px
    zoom = det.zooms[0]  # type: ignore[attr-defined]
    head = zoom.base.head
    rec: dict[str, list[tuple[float, float]]] = {}
    passes = {"ssd": det.ssd, "head roi": det.learned, "head zoom": zoom}  # type: ignore[attr-defined]

    def timed(obj, name):
        f = obj.detect

        def g(*a, **k):
            t0, c0 = time.perf_counter(), time.thread_time()
            out = f(*a, **k)
            rec.setdefault(name, []).append(
                ((time.perf_counter() - t0) * 1000.0, (time.thread_time() - c0) * 1000.0)
            )
            return out

        obj.detect = g

    for name, obj in passes.items():
        timed(obj, name)
    two = None
    if getattr(head, "session", None) is not None and getattr(head, "onnx_path", None):
        two = copy.copy(head)
        two.session = C.session(head.onnx_path, 2, "head, 2 threads")
    variants = {"beside": (True, head), "in turn": (False, head)}
    if two is not None:
        variants["beside, zoom on 2 threads"] = (True, two)
    tot: dict[str, list[float]] = {k: [] for k in variants}
    outs: dict[str, list] = {}
    pass_t: dict[str, dict[str, list]] = {k: {} for k in variants}
    cfg0 = det.config
    try:
        for _ in range(rounds + 1):  # the first round warms up
            for name, (beside, h) in variants.items():
                # the zoom pass on every frame: the demo frame's gate would skip it
                det.config = cfg0.model_copy(
                    update={"parallel_passes": beside, "learned_zoom_gate": None}
                )
                zoom.base.head = h
                rec.clear()
                t0 = time.perf_counter()
                outs[name] = det.detect(img, marker_corners_px=corners)
                tot[name].append((time.perf_counter() - t0) * 1000.0)
                for k, v in rec.items():
                    pass_t[name].setdefault(k, []).append(v[0])
    finally:
        det.config, zoom.base.head = cfg0, head
        for obj in passes.values():
            del obj.detect  # the class's method again
    ref = [(d.category, d.bbox_xyxy, d.score) for d in outs["beside"]]
    rows = []
    for name in variants:
        same = [(d.category, d.bbox_xyxy, d.score) for d in outs[name]] == ref
        cells = []
        for k in passes:
            v = pass_t[name].get(k, [])[1:]
            cells.append(
                f"{statistics.median(x[0] for x in v):.1f} / {statistics.median(x[1] for x in v):.1f}"
                if v
                else ""
            )
        rows.append(
            f"| {name} | {' | '.join(cells)} | {statistics.median(tot[name][1:]):.1f} | "
            f"{'yes' if same else 'NO'} |"
        )
    return [
        f"The detect stage's passes on the demo frame as they run ({rounds} rounds, interleaved; "
        "each pass: wall ms / CPU ms of the thread that runs it, ONNX Runtime's own worker "
        "threads not counted; the zoom pass runs in a worker thread beside the other two, which "
        "run one after the other on the main thread)",
        "",
        "| detect | SSD (2 threads) | head ROI pass, 384 px (1 thread) | head zoom pass, 640 px "
        "(1 thread) | detect ms (median) | the same detections |",
        "|---|---|---|---|---|---|",
        *rows,
    ]


def zoom_roi_sides(pipe: Pipeline, sides=(22.0, 18.0, 16.0, 14.0)) -> list[str]:
    """The head's zoom pass on a smaller square around the marker at the same pixels per marker
    side as the default (22 sides at 640 px), on the committed FPV set: detect time, the images
    whose detections differ from the default's, and the targets found (IoU >= 0.5)."""
    from visgrasp.detect.multipass import HeadAtScale, MultiPassDetector
    from visgrasp.detect.occlusion import box_iou
    from visgrasp.detect.roi import marker_roi
    from visgrasp.errors import MarkerError
    from visgrasp.eval.dataset import load_dataset

    ds = load_dataset(Path(__file__).resolve().parent.parent / "tests" / "data" / "fpv")
    det = pipe.detector
    z0 = det.zooms[0]  # type: ignore[attr-defined]
    head, (s0, px0) = z0.base.head, det.config.learned_zoom_passes[0]  # type: ignore[attr-defined]
    times: dict[float, list[float]] = {s: [] for s in sides}
    outs: dict[float, list] = {s: [] for s in sides}
    found = dict.fromkeys(sides, 0)
    n = 0
    cfg0 = det.config
    det.config = cfg0.model_copy(update={"learned_zoom_gate": None})  # type: ignore[attr-defined]
    try:
        for ann in ds:
            img = ds.load_image(ann)
            try:
                mk = pipe.sizer.detect_marker(img, imu=ann.imu, camera=ds.camera)
            except MarkerError:
                continue
            n += 1
            wh = (img.shape[1], img.shape[0])
            r0 = marker_roi(mk.corners_px, wh, s0)
            for s in sides:
                rs = marker_roi(mk.corners_px, wh, s)
                px = round(
                    max(rs[2] - rs[0], rs[3] - rs[1]) * px0 / max(r0[2] - r0[0], r0[3] - r0[1])
                )
                det.zooms = [  # type: ignore[attr-defined]
                    MultiPassDetector(
                        HeadAtScale(head, max(32, px)),
                        z0.config.model_copy(update={"roi_marker_sides": s}),
                    )
                ]
                t0 = time.perf_counter()
                got = det.detect(img, marker_corners_px=mk.corners_px)
                times[s].append((time.perf_counter() - t0) * 1000.0)
                outs[s].append(got)
                t = ann.target
                found[s] += any(
                    d.category == t.category and box_iou(d.bbox_xyxy, t.bbox_xyxy) >= 0.5
                    for d in got
                )
    finally:
        det.zooms = [z0]  # type: ignore[attr-defined]
        det.config = cfg0  # type: ignore[attr-defined]

    def same(a, b) -> bool:
        key = lambda d: (d.category, d.bbox_xyxy)  # noqa: E731
        a, b = sorted(a, key=key), sorted(b, key=key)
        return len(a) == len(b) and all(
            p.category == q.category
            and max(abs(u - v) for u, v in zip(p.bbox_xyxy, q.bbox_xyxy)) <= 1.0
            and abs(p.score - q.score) <= 1e-3
            for p, q in zip(a, b)
        )

    rows = []
    for s in sides:
        differ = sum(not same(a, b) for a, b in zip(outs[sides[0]], outs[s]))
        rows.append(
            f"| {s:g}{' (default)' if s == s0 else ''} | {statistics.median(times[s]):.1f} | "
            f"{differ} | {found[s]}/{n} |"
        )
    return [
        f"The zoom pass on a smaller square around the marker, at the default's pixels per marker "
        f"side ({s0:g} sides at {px0} px), on the {n} committed FPV images (the marker as "
        "detected with the image's IMU reading): detect ms, images whose detections differ from "
        "the default's (label, box > 1 px, score > 1e-3), targets found (IoU >= 0.5)",
        "",
        "| zoom square, marker sides | detect median ms | images that differ | targets found |",
        "|---|---|---|---|",
        *rows,
    ]


def _crops(pipe: Pipeline, n: int = 30) -> list[np.ndarray]:
    """The material classifier's centre crops of the committed FPV set's targets."""
    from visgrasp.eval.dataset import load_dataset
    from visgrasp.material import crop as C
    from visgrasp.records import Detection

    ds = load_dataset(Path(__file__).resolve().parent.parent / "tests" / "data" / "fpv")
    clf = pipe.material_classifier
    out = []
    for ann in list(ds)[:n]:
        img = ds.load_image(ann)
        det = Detection(category=ann.target.category, bbox_xyxy=ann.target.bbox_xyxy)
        out.append(C.crop(img, clf.target_box(img, det)))
    return out


def material_backends(torch_clf, ort_clf, crops: list[np.ndarray], rounds: int) -> list[str]:
    """Per-crop latency (preprocess + forward) of the classifier's network on each backend, and how
    far its probabilities move from torch's (2 threads) on the committed FPV set's target crops."""
    import torch

    from visgrasp.material import runtime as R

    cores = os.cpu_count() or 1
    variants: list[tuple[str, object, int | None]] = []  # (name, probabilities fn, torch threads)
    variants.append((f"torch, {cores} threads (torch's default)", torch_clf.probabilities, cores))
    variants.append(("torch, 1 thread", torch_clf.probabilities, 1))
    cl_net = torch_clf.net

    def channels_last(c):
        x = torch_clf.preprocess(c).contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            z = cl_net(x)[0].numpy().astype(np.float64) / torch_clf.temperature
        return np.exp(z - z.max()) / np.exp(z - z.max()).sum()

    variants.append(("torch, 1 thread, channels_last", channels_last, 1))
    onnx_path = ort_clf.onnx_path
    for th in (1, 2):
        sess = R.session(onnx_path, th)
        clf = R.OnnxMaterialClassifier(sess, ort_clf.meta, ort_clf.config, source="bench")
        label = f"ONNX Runtime, {th} thread" + ("s" if th > 1 else " (default)")
        variants.append((label, clf.probabilities, None))
    for th in (1, 2):
        net = cv2.dnn.readNetFromONNX(str(onnx_path))

        def dnn(c, net=net, th=th):
            cv2.setNumThreads(th)
            net.setInput(ort_clf.preprocess_np(c))
            z = net.forward()[0].astype(np.float64) / ort_clf.temperature
            cv2.setNumThreads(cores)
            return np.exp(z - z.max()) / np.exp(z - z.max()).sum()

        label = f"OpenCV DNN on the ONNX file, {th} thread{'s' if th > 1 else ''}"
        variants.append((label, dnn, None))
    try:  # int8: weights and activations quantised at run time (ConvInteger / MatMulInteger)
        from onnxruntime.quantization import QuantType, quantize_dynamic

        q_path = onnx_path.with_name(onnx_path.stem + ".int8.onnx")
        if not q_path.exists():
            import logging

            logging.getLogger().setLevel(logging.ERROR)
            quantize_dynamic(str(onnx_path), str(q_path), weight_type=QuantType.QUInt8)
        q = R.OnnxMaterialClassifier(
            R.session(q_path, 1), ort_clf.meta, ort_clf.config, source="bench"
        )
        variants.append(
            ("ONNX Runtime int8 (dynamic quantisation), 1 thread", q.probabilities, None)
        )
    except ImportError:
        print("onnx is not installed: the int8 row is left out", file=sys.stderr)
    ref = [torch_clf.probabilities(c) for c in crops]
    times: dict[str, list[float]] = {name: [] for name, _, _ in variants}
    probs: dict[str, list[np.ndarray]] = {name: [] for name, _, _ in variants}
    for rnd in range(rounds):
        for name, fn, threads in variants:
            torch.set_num_threads(threads or cores)
            for c in crops:
                t = time.perf_counter()
                p = fn(c)
                times[name].append((time.perf_counter() - t) * 1000.0)
                if rnd == 0:
                    probs[name].append(p)
    torch.set_num_threads(cores)
    rows = []
    for name, _, _ in variants:
        d = max(float(np.abs(p - r).max()) for p, r in zip(probs[name], ref))
        agree = sum(int(np.argmax(p) == np.argmax(r)) for p, r in zip(probs[name], ref))
        med = statistics.median(times[name])
        rows.append(f"| {name} | {med:.1f} | {agree}/{len(crops)} | {d:.1e} |")
    return rows


def detector_rows(img: np.ndarray, ssd_cv2, ssd_ort, ssd_all, rounds: int) -> list[str]:
    """The COCO SSD on cv2.dnn and on ONNX Runtime: loading, first pass, warm passes at 1 and 2
    threads, interleaved (the same detections on every setting)."""
    from visgrasp.detect import ssd_runtime as R
    from visgrasp.detect.detector import SsdMobileNetDetector

    cores = os.cpu_count() or 1
    cfg = ssd_cv2.config
    t = time.perf_counter()
    det = SsdMobileNetDetector(cfg)
    cv_load_ms = (time.perf_counter() - t) * 1000.0
    t = time.perf_counter()
    first = det.detect(img)
    cv_first_ms = (time.perf_counter() - t) * 1000.0
    graph, pbtxt = SsdMobileNetDetector.model_files(cfg)
    t = time.perf_counter()
    ids = ssd_ort.ort.class_ids
    ort = {
        n: R.load(graph, pbtxt, cfg.input_size, cfg.swap_rb, "onnxruntime", n, ids) for n in (1,)
    }
    ort_load_ms = (time.perf_counter() - t) * 1000.0
    t = time.perf_counter()
    ort[1].rows(img, cfg.lowest_threshold())
    ort_first_ms = (time.perf_counter() - t) * 1000.0
    ort[cores] = ssd_ort.ort
    ort_det = {}
    for n, runner in ort.items():
        d = SsdMobileNetDetector.__new__(SsdMobileNetDetector)
        d.__dict__.update(ssd_ort.__dict__)
        d.ort = runner
        ort_det[n] = d
    cv: dict[int, list[float]] = {1: [], cores: []}
    on_ort: dict[int, list[float]] = {1: [], cores: []}
    on_all: list[float] = []
    same = True
    blob: list[float] = []
    for _ in range(rounds):
        for th in cv:
            cv2.setNumThreads(th)
            t = time.perf_counter()
            got = det.detect(img)
            cv[th].append((time.perf_counter() - t) * 1000.0)
            same = same and got == first
        cv2.setNumThreads(cores)
        for th, d in ort_det.items():
            t = time.perf_counter()
            got = d.detect(img)
            on_ort[th].append((time.perf_counter() - t) * 1000.0)
            same = same and [x.category for x in got] == [x.category for x in first]
        t = time.perf_counter()
        got = ssd_all.detect(img)
        on_all.append((time.perf_counter() - t) * 1000.0)
        same = same and [x.category for x in got] == [x.category for x in first]
        t = time.perf_counter()
        cv2.dnn.blobFromImage(img, 1.0, tuple(cfg.input_size), (0, 0, 0), True, False)
        blob.append((time.perf_counter() - t) * 1000.0)
    cv2.setNumThreads(cores)
    rows = [
        f"| cv2.dnn: graph load (`readNetFromTensorflow`) | {cv_load_ms:.0f} |",
        f"| cv2.dnn: first forward pass (layer set-up) | {cv_first_ms:.0f} |",
        "| ONNX Runtime: load of the cached export (sha256 of both model files, session) | "
        f"{ort_load_ms:.0f} |",
        f"| ONNX Runtime: first forward pass | {ort_first_ms:.0f} |",
    ]
    rows += [
        f"| warm pass, cv2.dnn, {th} OpenCV thread{'s' if th > 1 else ''} | "
        f"{statistics.median(v):.1f} |"
        for th, v in cv.items()
    ]
    rows += [
        f"| warm pass, ONNX Runtime, {th} thread{'s' if th > 1 else ''}"
        f"{' (default)' if th == R.DEFAULT_THREADS else ''} | {statistics.median(v):.1f} |"
        for th, v in on_ort.items()
    ]
    rows.append(
        f"| warm pass, ONNX Runtime, {R.DEFAULT_THREADS} threads, all 91 classes scored (not "
        f"only the {len(ids)} of the categories) | {statistics.median(on_all):.1f} |"
    )
    rows.append(
        "| of which the input blob (resize of the 1280x720 frame, BGR to RGB) | "
        f"{statistics.median(blob):.2f} |"
    )
    if not same:
        rows.append("| (the settings gave different detections) | |")
    return rows


SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def ssd_sets() -> list[tuple[str, list[Path]]]:
    """Image sets the two SSD runtimes are compared on (the shared photos when they are there)."""
    root = Path(__file__).resolve().parents[1]
    sets = [
        ("the demo frame", [Path(IMAGE)]),
        ("committed FPV set", sorted((root / "tests" / "data" / "fpv").glob("*.jpg"))),
        (
            "committed TrashNet bottles",
            sorted((root / "tests" / "data" / "trashnet_bottles").glob("*.jpg")),
        ),
    ]
    scenes = sorted((SHARED / "real-scenes").glob("*.png"))
    if scenes:
        sets.append(("real scenes (../shared/data/real-scenes)", scenes))
    trash = sorted((SHARED / "materials-real").glob("*/trashnet_*.jpg"))
    if trash:
        sets.append((f"TrashNet photos (every 8th of {len(trash)}, materials-real)", trash[::8]))
    return sets


def ssd_equivalence(ssd_cv2, ssd_ort, floor: float = 0.1) -> list[str]:
    """Per image set: the DetectionOutput rows scored `floor` or more on both runtimes (matched by
    label and box), and the detector's own detections at the default thresholds."""
    from visgrasp.detect.ssd_runtime import MAX_DIFF, only_classes

    rows = []
    for name, files in ssd_sets():
        n_rows = unmatched = differ = n_dets = 0
        box_px = score = 0.0
        for f in files:
            img = cv2.imread(str(f))
            if img is None:
                continue
            h, w = img.shape[:2]
            a = only_classes(ssd_cv2._forward(img)[0], ssd_ort.ort.class_ids).reshape(-1, 7)
            b = ssd_ort.ort.rows(img, floor).reshape(-1, 7)
            for x, y in ((a, b), (b, a)):
                for r in x[x[:, 2] >= floor + MAX_DIFF]:
                    cand = y[y[:, 1] == r[1]]
                    if not len(cand):
                        unmatched += 1
                        continue
                    d = np.abs(cand[:, 3:] - r[3:]) * [w, h, w, h]
                    j = int(np.argmin(d.max(1)))
                    box_px = max(box_px, float(d[j].max()))
                    score = max(score, float(abs(cand[j, 2] - r[2])))
                    if x is a:
                        n_rows += 1
            da, db = ssd_cv2.detect(img), ssd_ort.detect(img)
            n_dets += len(da)
            if [d.category for d in da] != [d.category for d in db] or any(
                np.abs(np.subtract(p.bbox_xyxy, q.bbox_xyxy)).max() >= 1.0
                or abs(p.score - q.score) >= 1e-3
                for p, q in zip(da, db)
            ):
                differ += 1
        rows.append(
            f"| {name} | {len(files)} | {n_rows} | {unmatched} | {box_px:.3f} | {score:.1e} | "
            f"{n_dets} | {differ} |"
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20, help="interleaved rounds of the levers")
    ap.add_argument("--frames", type=int, default=90, help="frames of the demo-like stream")
    ap.add_argument("--detect-every", type=int, default=15)
    ap.add_argument("--cold", type=int, default=3, help="cold starts per variant")
    ap.add_argument(
        "--quick",
        action="store_true",
        help="fewer rounds, tables printed but not written (a smoke run)",
    )
    args = ap.parse_args()
    if args.quick:
        args.runs, args.frames, args.cold = 4, 30, 1
    import tempfile

    t_start = time.perf_counter()
    load0 = os.getloadavg()
    cache = Path(tempfile.mkdtemp(prefix="visgrasp-bench-cache-"))
    # cold starts first, while this process is small (a child's peak RSS counts from its fork); the
    # first one fills the empty cache
    cold_first = measure_cold(1, cache, [COLD_FIRST])
    cold = measure_cold(args.cold, cache)
    imp = import_time_s()
    os.environ["VISGRASP_CACHE_DIR"] = str(cache)
    imu = ImuReading.model_validate_json(Path(IMU_FILE).read_text())
    img = cv2.imread(IMAGE)
    from visgrasp.config import PipelineConfig
    from visgrasp.material.classifier import MaterialClassifier

    cfg = PipelineConfig()
    pipe = Pipeline(cfg)
    ort_clf = pipe.material_classifier
    if ort_clf is None or ort_clf.backend != "onnxruntime":
        raise SystemExit(
            f"the default pipeline has no ONNX Runtime classifier here: {pipe.material_load_note}"
        )
    torch_clf = MaterialClassifier.default(cfg.material.model_copy(update={"backend": "torch"}))
    classifiers = {"torch": torch_clf, "onnxruntime": ort_clf}
    pipe.run(img, imu)  # warm-up: model loading and first-inference allocation
    pipe.material_classifier = torch_clf
    pipe.run(img, imu)
    from visgrasp.detect.detector import SsdMobileNetDetector

    ssd_ort = _ssd_pass(pipe).base
    if getattr(ssd_ort, "runtime", None) != "onnxruntime":
        raise SystemExit("the default pipeline's SSD does not run on ONNX Runtime here")
    ssd_cv2 = SsdMobileNetDetector(cfg.detector.model_copy(update={"ssd_runtime": "cv2"}))
    ssd_cv2.warm_up()
    ssd_all = _ssd_all_classes(ssd_ort)
    ssds = {"cv2": ssd_cv2, "onnxruntime-all": ssd_all, "onnxruntime": ssd_ort}

    _progress("levers")
    levers = measure_levers(pipe, classifiers, ssds, img, imu, args.runs)
    lever_rows = []
    prev = None
    for name, *_ in LEVERS:
        s = levers[name]
        tot, mk = statistics.median(s["total"]), statistics.median(s["marker"])
        vs = "" if prev is None else f"{(tot - prev) / prev:+.0%}"
        changed = " (changes the result)" if "_changed" in s else ""
        wp = statistics.median(a + b for a, b in zip(s["weight"], s["plan"]))
        lever_rows.append(
            f"| {name}{changed} | {mk:.1f} | {statistics.median(s['detect']):.1f} | "
            f"{statistics.median(s['size']):.1f} | {statistics.median(s['material']):.1f} | "
            f"{statistics.median(s['weight']):.1f} | {wp:.1f} | {tot:.1f} | {vs} |"
        )
        prev = tot
    # the package's defaults from here on: coarse-to-fine marker search, ONNX Runtime, default
    # thread counts
    pipe.marker_coarse_scale = Pipeline.marker_coarse_scale
    pipe.material_beside_size = Pipeline.material_beside_size
    pipe.material_classifier = ort_clf
    _ssd_pass(pipe).base = ssd_ort
    _set_threads(None)
    kept = levers[LEVERS[KEPT][0]]

    _progress("material backends, detector")
    crops = _crops(pipe)
    backend_rows = material_backends(torch_clf, ort_clf, crops, max(2, args.runs // 5))
    det_rows = detector_rows(img, ssd_cv2, ssd_ort, ssd_all, max(5, args.runs // 2))
    pass_rows = detect_passes(pipe, img, imu, max(5, args.runs // 2))
    _progress("zoom pass squares on the FPV set")
    zoom_rows = zoom_roi_sides(pipe)
    _progress("SSD runtimes on the image sets")
    eq_rows = ssd_equivalence(ssd_cv2, ssd_ort)
    _progress("GrabCut sizes, size stage parts, stream")
    grabcut_rows = grabcut_sides()
    parts_rows = size_parts(pipe, img, imu, max(6, args.runs // 2))
    frames = demo_video(img, pipe.camera, args.frames)
    pipe.run(frames[0], imu)
    st = measure_stream(pipe, frames, imu, args.detect_every)
    st_bg = measure_stream(pipe, frames, imu, args.detect_every, background=True)

    # the same with every core kept busy by another process (a control loop, a logger, ...)
    spinners = [mp.Process(target=_spin, args=(900.0,), daemon=True) for _ in range(mp.cpu_count())]
    for p in spinners:
        p.start()
    _progress("every core busy")
    try:
        busy = {}
        for _ in range(max(5, args.runs // 2)):
            r = pipe.run(img, imu)
            for k, v in r.timings_ms.items():
                busy.setdefault(k, []).append(v)
        st_busy = measure_stream(pipe, frames[: max(30, args.frames // 2)], imu, args.detect_every)
        st_busy_bg = measure_stream(
            pipe, frames[: max(30, args.frames // 2)], imu, args.detect_every, background=True
        )
        cold_busy = measure_cold(
            args.cold, cache, [COLD_VARIANTS[0], COLD_VARIANTS[-2], COLD_VARIANTS[5]]
        )
    finally:
        for p in spinners:
            p.terminate()
    import shutil

    shutil.rmtree(cache, ignore_errors=True)

    load = os.getloadavg()
    minutes = (time.perf_counter() - t_start) / 60.0
    cold_rows = [
        f"| {name} | {med:.2f} | {best:.2f} | {mem:.0f} |"
        for name, med, best, mem in cold_first + cold
    ]
    md = "\n".join(
        [
            "## Pipeline latency per 1280x720 frame (`benchmarks/pipeline_latency.py`)",
            "",
            stamp(),
            f"Load average at the start: {load0[0]:.1f} / {load0[1]:.1f} / {load0[2]:.1f}, at the "
            "end: "
            f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / 15 min) on {os.cpu_count()} "
            "cores: other "
            "work on the machine shows in every figure, alike for the rows measured interleaved. "
            f"The script took {minutes:.1f} min at niceness {os.nice(0)}.",
            "",
            "Frame: the shipped demo (`src/visgrasp/data/demo_fpv.jpg`); detector: the default "
            "(COCO SSD-MobileNetV2 300x300 on the marker's ROI, on ONNX Runtime from row 7 on (its classes cut from row 8 on), "
            "plus the learned FPV head on ONNX Runtime); material: the shipped classifier. The paper's figures (Table "
            "6: "
            "E5-1260 CPU, YOLOv4 + ResNet50V2) are for comparison.",
            "",
            f"### Levers, measured interleaved ({args.runs} rounds), each against the row above",
            "",
            "| configuration | marker ms | detect ms | size ms | material ms | weight ms | "
            "weight+plan ms | total ms (median) | vs row above |",
            "|---|---|---|---|---|---|---|---|---|",
            *lever_rows,
            "",
            "Each row's result (target, size, material, plan) is compared with the first row's; a "
            "row that "
            "changes it is marked. The package keeps the coarse-to-fine marker search "
            "(`Pipeline.marker_coarse_scale = 0.5`, the same pose as the full-frame search: "
            "tests/detect/test_marker_roi.py), the ONNX Runtime classifier "
            '(`material.backend = "auto"`, one intra-op thread; the same probabilities: '
            "tests/material/test_runtime.py) and, under quantile planning, the weight stage's "
            "conservative material chosen from the contact solve per material rather than a plan "
            "per material that the quantile planner replaced (the same result on the demo frame, "
            "the FPV set and 400 material rankings: tests/test_weight_stage.py), and the material "
            "classified in a worker thread while the size stage runs (the same result and "
            "warnings: tests/test_material_beside_size.py; from that row on, the material column "
            "is the wait for the worker after the size stage), and the world fit's fast paths "
            "(the disc tests with the coordinates stacked and a per-cell table deciding most "
            "samples, the axis search's comparisons stopping their bisections once settled, four "
            "bisection steps of the largest-disc search per batch: the same sizes bit for bit, "
            "tests/detect/test_world_fit_fast.py; GrabCut, the other half of the size stage, is "
            "unchanged: see its table below), and the COCO SSD on ONNX Runtime (the same "
            "detections as cv2.dnn: tests/detect/test_ssd_runtime.py and the SSD tables below), "
            "and the head's zoom pass only where its ROI pass saw a spoon or fork at 0.05 or "
            "more or nothing is kept (`detector.learned_zoom_gate`: it changes the detections "
            "on frames where the zoom pass would have added cutlery the ROI pass did not see at "
            "all, and was kept on accuracy, the e2e validation trials and the FPV and detection "
            "benchmarks unchanged: docs/detectors.md; the demo frame skips the zoom pass; on a "
            "frame that runs it, it starts after the ROI pass instead of beside it). The search at 1/4 "
            "found the same corners on the demo frame and the 30 FPV images but is not the default: "
            "a smaller or farther marker than these falls back to the full-frame search. Thread "
            "counts: OpenCV's is process-wide and left at its default (one per core) for the "
            "application to set; the row before last measures one thread. The last row is the "
            "package's defaults with the world fit's pitch scan on cheaper searches "
            "(`sizing.PITCH_SCAN_QUALITY = world_fit.SCAN_QUALITY`; its sizes count as the same "
            "within 0.5%, the plan's figures within 1.5%): not the default "
            "(benchmarks/world_fit_scan.py: with the centre refitted the scan tests more discs "
            "than the full one, without it a turn flips on one exact scene).",
            "",
            "### Material classifier backends (EfficientNet-Lite0 + head, 256 px input; "
            f"{len(crops)} target "
            "crops of the committed FPV set, interleaved)",
            "",
            "| backend | ms per crop (median) | same class as torch | max probability change |",
            "|---|---|---|---|",
            *backend_rows,
            "",
            "The ONNX file is exported once per checkpoint (torch.onnx, opset 17) into the user "
            "cache "
            "folder and checked against torch before use. The default is ONNX Runtime with one "
            "thread "
            "(`material.threads` sets more). int8 dynamic quantisation (ONNX Runtime's "
            "ConvInteger) is "
            "measured for completeness; it is not offered as an option.",
            "",
            "### COCO SSD-MobileNetV2: cv2.dnn and ONNX Runtime (the demo frame's ROI pass "
            "is one such pass; interleaved)",
            "",
            "| step | ms |",
            "|---|---|",
            *det_rows,
            "",
            'The SSD runs on ONNX Runtime without TensorFlow (`detector.ssd_runtime = "auto"`, '
            "detect/ssd_runtime.py): the network is rebuilt in torch from the text graph "
            "(topology, strides, SAME padding) and the weights cv2.dnn reads from the frozen graph, "
            "batch norms folded, the box decoding on cv2's own prior boxes; exported once into "
            "the user cache (torch.onnx, opset 17) and used only if it reproduces cv2.dnn on probe "
            "frames (boxes and scores within 1e-3, the same detection rows), else the SSD stays "
            "on cv2.dnn. The per-class NMS and top-k of the DetectionOutput layer run in numpy on "
            "the candidates above the detector's lowest threshold. The export scores only the "
            "classes of `detector.categories` (13 of COCO's 91 by default): the class "
            "predictors (3x3 convolutions to anchors x 91 channels on the 19x19 and 10x10 maps) "
            "are most of the network's multiply-adds, and the other classes' scores are never "
            "looked at (the rows of the kept classes are the whole network's unless more than "
            "100 candidates of all classes pass the NMS above the threshold). A first use exports "
            "it (torch "
            "is imported once; tens of seconds on this machine); a cache hit imports no torch and "
            "loads no cv2 graph.",
            "",
            "The two runtimes on image sets: DetectionOutput rows scored 0.1 or more of the "
            "categories' classes (cv2's rows matched to ONNX Runtime's by label and nearest box, "
            "and the other way), and the "
            "detector's detections at the default thresholds",
            "",
            "| images | n | rows >= 0.1 | rows without a match | largest box change px | "
            "largest score change | detections at the defaults | images whose detections "
            "differ (label, > 1 px or > 1e-3) |",
            "|---|---|---|---|---|---|---|---|",
            *eq_rows,
            "",
            "### The detect stage's three passes",
            "",
            *pass_rows,
            "",
            "The zoom pass (the head again on the ROI pass's square of 22 marker sides, resized to "
            "640 px instead of 384, for thin cutlery) is about half the detect stage's CPU and "
            "its critical path: the worker thread runs it while the main thread runs the head's ROI "
            "pass and then the SSD. It cannot reuse the ROI pass's trunk features: the two passes "
            "see the same crop at two input scales (384 and 640 px long side), so the trunk's "
            "stride-8 and stride-16 maps are different tensors (at one scale they would be the "
            "ROI pass itself, which at 640 px adds wrong boxes of every category: "
            "docs/detectors.md). The zoom pass on two ONNX Runtime threads (a second session of "
            "the same file) gives the same detections; it is not the default unless its row is "
            "faster when measured quiet (the second core is busy with the main thread's passes "
            "for most of the zoom pass).",
            "",
            *zoom_rows,
            "",
            "A smaller zoom square is kept only if the detections stay the default's on every "
            "FPV image (detector accuracy is the detector's benchmarks' to change, not a latency "
            "lever's); the zoom's square stays at 22 sides (`detector.learned_zoom_passes`, its "
            "own, not `learned_roi_marker_sides`) unless the table shows one that does.",
            "",
            *parts_rows,
            "",
            *grabcut_rows,
            "",
            "A smaller crop, fewer iterations or a coarse-to-fine mask (GrabCut first on the crop "
            "at a smaller side, its mask scaled up to start the iterations at 200 px: "
            "`refine_mask_in_box(coarse_side_px=...)`) is kept only if the size stays the "
            "default's within 1% on every image; the default stays at 200 px and 3 iterations "
            "unless the table shows one that does. The default's own mask is not settled after 3 "
            "iterations (one fewer moves the size of several images by more than 1%), and no "
            "other path to a mask measured here keeps every size within 1%.",
            "",
            f"### Warm single frame, per stage (the package's defaults: row {KEPT + 1} above)",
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
            *cold_rows,
            "",
            f"With every core kept busy by {mp.cpu_count()} spinning processes:",
            "",
            "| command | wall s (median) | wall s (best) | peak MB |",
            "|---|---|---|---|",
            *[
                f"| {name} | {med:.2f} | {best:.2f} | {mem:.0f} |"
                for name, med, best, mem in cold_busy
            ],
            "",
            "The first use of a checkpoint, and of the SSD's graph, exports it (torch is "
            "imported once; the SSD's rebuild, export and check against cv2.dnn are most of the "
            "first row); every later process loads the cached ONNX files and never imports torch "
            "or reads the SSD's TensorFlow graph (the SSD on cv2.dnn: the row marked so). The marker's level-prior refinement "
            "runs on its own Levenberg-Marquardt solver (scipy's MINPACK pose to 1e-6: "
            "tests/detect/test_marker_solver.py), so a run no longer imports scipy.optimize; "
            "scipy.special (the quantile planner's normal CDF) is imported in a thread started "
            "with the background loads (`Pipeline.prefetch_imports`). The last two rows of the "
            "first table are the run without those.",
            "",
            f"### Warm single frame with every core kept busy by {mp.cpu_count()} spinning processes "
            f"({max(5, args.runs // 2)} runs; torch runs with OMP_WAIT_POLICY=PASSIVE, set by visgrasp.material "
            "unless the user set it; ONNX Runtime's threads do not spin)",
            "",
            "| stage | median ms | mean ms | max ms | paper ms |",
            "|---|---|---|---|---|",
            *stage_rows(busy),
        ]
    )
    if not args.quick:
        write_section("pipeline-latency", md)
    print(md)


if __name__ == "__main__":
    main()
