"""Learned FPV head latency, torch vs ONNX Runtime: the head's forward (trunk + head, its own
preprocessing, no decoding) on the committed FPV frames, and building the detector in a fresh
process from a warm export cache; writes the "detector-head-latency" section of docs/benchmarks.md.

Usage: python benchmarks/detector_head_latency.py [--repeats 3] [--threads 2]
(run it at low priority on a shared machine; the section records the load average it saw).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "benchmarks"))

FPV = ROOT / "tests" / "data" / "fpv"
BUILD = (
    "import sys, time; t = time.perf_counter(); "
    "from visgrasp.config import DetectorConfig; "
    "from visgrasp.detect.learned import LearnedFpvDetector as L; "
    "d = L(DetectorConfig(learned_backend=sys.argv[1])); "
    "print(d.backend, time.perf_counter() - t, 'torch' in sys.modules)"
)


def _forward_ms(det, images, repeats: int) -> list[float]:
    det.raw(images[0])  # first-run set-up outside the timing
    out = []
    for _ in range(repeats):
        for img in images:
            t = time.perf_counter()
            det.raw(img)
            out.append((time.perf_counter() - t) * 1000)
    return out


def _build_s(backend: str, cache: str) -> tuple[str, float, bool]:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "VISGRASP_CACHE_DIR": cache}
    out = subprocess.run(
        [sys.executable, "-c", BUILD, backend], capture_output=True, text=True, env=env, check=True
    )
    name, secs, torch_loaded = out.stdout.split()
    return name, float(secs), torch_loaded == "True"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch threads")
    args = ap.parse_args()

    import importlib

    import cv2
    from _report import stamp, write_section

    from visgrasp.config import DetectorConfig
    from visgrasp.detect.learned import LearnedFpvDetector  # sets OMP_WAIT_POLICY before torch

    torch = importlib.import_module("torch")  # only after the line above (passive OpenMP waits)

    images = [cv2.imread(str(p)) for p in sorted(FPV.glob("*.jpg"))]
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as cache:
        os.environ["VISGRASP_CACHE_DIR"] = cache
        t = time.perf_counter()
        ort_det = LearnedFpvDetector(DetectorConfig(learned_backend="onnxruntime"))
        export_s = time.perf_counter() - t
        torch_det = LearnedFpvDetector(DetectorConfig(learned_backend="torch"))
        tf = ort_det.raw(images[0])[0]
        ms = {}
        for n in args.threads:
            torch.set_num_threads(n)
            ms[("torch", n)] = _forward_ms(torch_det, images, args.repeats)
        ms[("onnxruntime", 1)] = _forward_ms(ort_det, images, args.repeats)
        builds = {b: _build_s(b, cache) for b in ("torch", "onnxruntime")}
    load1 = os.getloadavg()[0]

    rows = [
        "| backend | threads | head forward median ms | p90 ms | fresh-process build s | "
        "imports torch |",
        "|---|---|---|---|---|---|",
    ]
    for (b, threads), vals in ms.items():
        q = statistics.quantiles(vals, n=10)
        name, secs, torch_loaded = builds[b]
        rows.append(
            f"| {name} | {threads} | {statistics.median(vals):.1f} | {q[-1]:.1f} | {secs:.2f} | "
            f"{'yes' if torch_loaded else 'no'} |"
        )
    md = "\n".join(
        [
            "## Learned FPV head latency: torch vs ONNX Runtime",
            "",
            stamp(),
            f"Load average {load0:.1f} at the start, {load1:.1f} at the end (2 cores shared with "
            "other jobs: absolute times are high and noisy, the ratio is the finding).",
            "",
            f"{len(images)} committed FPV frames (tests/data/fpv) x {args.repeats}, input "
            f"{tf.input_w}x{tf.input_h} px; `LearnedFpvDetector.raw` (preprocess + trunk + head). "
            "Build: constructing the detector in a fresh Python process with the export already "
            f"cached (imports included). The one-off export + check took {export_s:.1f} s.",
            "",
            *rows,
            "",
            "`python benchmarks/detector_head_latency.py`",
        ]
    )
    write_section("detector-head-latency", md)
    print(md)


if __name__ == "__main__":
    main()
