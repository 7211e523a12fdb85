"""CPU time per pipeline stage of two source trees, measured interleaved on the same frames.

    python benchmarks/stage_cpu_ab.py OLD_SRC NEW_SRC [--rounds 10] [--fpv 5] [--new-fields JSON]

One worker process per tree (PYTHONPATH=<tree>), each with a warm default Pipeline; they take
turns, one round each at a time (never both computing at once), so a load that comes and goes on
a shared machine falls on both alike. A round is one warm `Pipeline.run` of the demo frame and of
the first --fpv images of the committed FPV set. Per stage the CPU time of the whole process
(`time.process_time`: every thread, ONNX Runtime's and OpenCV's too) is recorded; the material
classifier and the head's zoom pass run in turn here (not in their worker threads), so that each
stage's CPU is its own. Prints the median per frame, summed over the round's frames, per stage,
and how much of the whole is ONNX Runtime's inference (every network) and GrabCut.
`--new-fields` gives the second worker's Pipeline config fields of its own (a lever that changes
outputs, measured on one tree: `src src --new-fields '{"detector": {...}}'`).
The figures are CPU time under whatever load the machine has (printed with the run). `--write`
also puts them in section "stage-cpu-ab" of docs/benchmarks.md, naming the trees by `--labels`
(e.g. the commits they are checkouts of).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def worker(n_fpv: int, fields: dict | None = None) -> None:
    import cv2

    import visgrasp.pipeline as P
    from visgrasp.eval.dataset import load_dataset
    from visgrasp.records import ImuReading

    class Timed(P._timed):  # type: ignore[name-defined,misc]
        def __enter__(self):
            self.c = time.process_time()
            return super().__enter__()

        def __exit__(self, *exc):
            cpu[self.name] = cpu.get(self.name, 0.0) + (time.process_time() - self.c) * 1000.0
            return super().__exit__(*exc)

    cpu: dict[str, float] = {}
    P._timed = Timed  # type: ignore[attr-defined,misc]

    def counted(name: str, f):
        def timed(*a, **k):
            c = time.process_time()
            try:
                return f(*a, **k)
            finally:
                cpu[name] = cpu.get(name, 0.0) + (time.process_time() - c) * 1000.0

        return timed

    # the parts no exact rewrite can make cheaper: the networks' inference and GrabCut
    import onnxruntime

    onnxruntime.InferenceSession.run = counted(  # type: ignore[method-assign]
        "of which ONNX Runtime inference", onnxruntime.InferenceSession.run
    )
    cv2.grabCut = counted("of which GrabCut", cv2.grabCut)
    data = ROOT / "src" / "visgrasp" / "data"
    frames = [
        (
            cv2.imread(str(data / "demo_fpv.jpg")),
            ImuReading.model_validate_json((data / "demo_imu.json").read_text()),
        )
    ]
    ds = load_dataset(ROOT / "tests" / "data" / "fpv")
    frames += [(ds.load_image(a), a.imu) for a in list(ds)[:n_fpv]]
    pipe = P.Pipeline.default()
    fields = fields or {}
    if fields:  # config fields for this worker's Pipeline: {"detector": {...}, "sizing": {...}}
        cfg = pipe.config.model_copy(
            update={k: getattr(pipe.config, k).model_copy(update=v) for k, v in fields.items()}
        )
        pipe = P.Pipeline(cfg)
    pipe.material_beside_size = False
    det = pipe.detector
    det.config = det.config.model_copy(update={"parallel_passes": False})  # type: ignore[attr-defined]
    for img, imu in frames:  # warm-up
        pipe.run(img, imu)
    print("ready", flush=True)
    for line in sys.stdin:
        if line.strip() != "round":
            break
        cpu.clear()
        wall = 0.0
        c0 = time.process_time()
        for img, imu in frames:
            t0 = time.perf_counter()
            pipe.run(img, imu)
            wall += time.perf_counter() - t0
        cpu["frame"] = (time.process_time() - c0) * 1000.0
        stages = sum(v for k, v in cpu.items() if k in P.STAGES)
        cpu["load, outside the stages"] = cpu["frame"] - stages
        cpu["wall"] = wall * 1000.0
        print(json.dumps({k: v / len(frames) for k, v in cpu.items()}), flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trees", nargs="*", help="two src folders (old, new)")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--fpv", type=int, default=5)
    ap.add_argument("--labels", nargs=2, help="names of the two trees in the report (old, new)")
    ap.add_argument("--write", action="store_true", help='write section "stage-cpu-ab"')
    ap.add_argument(
        "--new-fields",
        default="{}",
        help='config fields for the second tree\'s Pipeline only, as JSON: {"detector": {...}, '
        '"sizing": {...}} (both trees may then be one: src src)',
    )
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--fields", default="{}", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args.fpv, json.loads(args.fields))
        return 0
    if len(args.trees) != 2:
        ap.error("give two src folders: old and new")
    procs = []
    for i, tree in enumerate(args.trees):
        env = dict(os.environ, PYTHONPATH=str(Path(tree).resolve()))
        fields = args.new_fields if i == 1 else "{}"
        p = subprocess.Popen(
            [sys.executable, __file__, "--worker", "--fpv", str(args.fpv), "--fields", fields],
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert p.stdout is not None
        while p.stdout.readline().strip() != "ready":  # one warms up at a time
            if p.poll() is not None:
                raise SystemExit(f"worker for {tree} failed")
        procs.append(p)
    load0 = os.getloadavg()
    got: list[list[dict]] = [[], []]
    for _ in range(args.rounds):
        for i, p in enumerate(procs):
            assert p.stdin is not None and p.stdout is not None
            p.stdin.write("round\n")
            p.stdin.flush()
            got[i].append(json.loads(p.stdout.readline()))
    for p in procs:
        assert p.stdin is not None
        p.stdin.close()
        p.wait()
    load1 = os.getloadavg()
    keys = [k for k in got[0][0] if k not in ("frame", "wall") and not k.startswith("of which")]
    keys += ["frame", *(k for k in got[0][0] if k.startswith("of which")), "wall"]
    old, new = args.labels or args.trees
    lines = [
        f"{args.rounds} interleaved rounds of {1 + args.fpv} frames (demo + {args.fpv} FPV)",
        "load average (1/5/15 min) at the start "
        + " / ".join(f"{v:.1f}" for v in load0)
        + ", at the end "
        + " / ".join(f"{v:.1f}" for v in load1),
        "",
        f"| stage | {old} CPU ms | {new} CPU ms | change |",
        "|---|---|---|---|",
    ]
    for k in keys:
        a = statistics.median(r[k] for r in got[0])
        b = statistics.median(r[k] for r in got[1])
        name = {"frame": "whole run (CPU)", "wall": "whole run (wall)"}.get(k, k)
        ch = f"{(b - a) / a:+.0%}" if a > 0.05 else ""
        lines.append(f"| {name} | {a:.1f} | {b:.1f} | {ch} |")
    print("\n".join(lines))
    if args.write:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from _report import stamp, write_section

        head = [
            "## CPU time per stage, two source trees interleaved (`benchmarks/stage_cpu_ab.py`)",
            "",
            f"{stamp()} Command: `env PYTHONPATH=src .venv/bin/python benchmarks/stage_cpu_ab.py "
            f"OLD/src src --rounds {args.rounds} --fpv {args.fpv} --labels {old} {new} --write`. "
            "One warm default Pipeline per tree in its own process, taking turns a round at a "
            "time; per stage the process's CPU time (every thread), median per frame; the "
            "material classifier and the head's zoom pass run in turn here, not in their "
            "worker threads, so the wall row is not the pipeline-latency section's.",
            "",
        ]
        write_section("stage-cpu-ab", "\n".join(head + lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
