"""Latency of Pipeline.run per 1280x720 frame, stage by stage (the layout of the paper's Table 6),
on the shipped demo frame; writes section "pipeline-latency" of docs/benchmarks.md.

Run: .venv/bin/python benchmarks/pipeline_latency.py [--runs 30]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import sys
import time
from importlib import resources
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import stamp, write_section  # noqa: E402

from visgrasp.pipeline import STAGES, Pipeline  # noqa: E402
from visgrasp.records import ImuReading  # noqa: E402

def _spin(seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pass


PAPER_MS = {"marker": 7, "detect": 470, "material": 228, "weight+plan": 3, "total": 708}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=30)
    args = ap.parse_args()
    data = resources.files("visgrasp") / "data"
    image = str(data / "demo_fpv.jpg")
    imu = ImuReading.model_validate_json((data / "demo_imu.json").read_text())
    pipe = Pipeline.default()
    material_note = "shipped classifier" if pipe.material_classifier is not None else "no classifier (conservative fallback)"
    pipe.run(image, imu)  # warm-up: model loading and first-inference allocation

    def measure(runs: int) -> dict[str, list[float]]:
        samples: dict[str, list[float]] = {}
        for _ in range(runs):
            r = pipe.run(image, imu)
            for k, v in r.timings_ms.items():
                samples.setdefault(k, []).append(v)
        return samples

    def table(samples: dict[str, list[float]]) -> list[str]:
        rows = []
        for k in ("load", *STAGES, "total"):
            if k not in samples:
                continue
            v = samples[k]
            rows.append(f"| {k} | {statistics.median(v):.1f} | {statistics.mean(v):.1f} | {max(v):.1f} | {PAPER_MS.get(k, '')} |")
        wp = [a + b for a, b in zip(samples["weight"], samples["plan"])]
        rows.insert(-1, f"| weight+plan | {statistics.median(wp):.1f} | {statistics.mean(wp):.1f} | {max(wp):.1f} | {PAPER_MS['weight+plan']} |")
        return rows

    rows = table(measure(args.runs))
    # the same with every core kept busy by another process (a control loop, a logger, ...)
    spinners = [mp.Process(target=_spin, args=(600.0,), daemon=True) for _ in range(mp.cpu_count())]
    for p in spinners:
        p.start()
    try:
        busy_rows = table(measure(max(5, args.runs // 3)))
    finally:
        for p in spinners:
            p.terminate()
    md = "\n".join(
        [
            "## Pipeline latency per 1280x720 frame (`benchmarks/pipeline_latency.py`)",
            "",
            stamp(),
            f"Frame: the shipped demo (`src/visgrasp/data/demo_fpv.jpg`), {args.runs} warm runs after one warm-up; "
            f"detector: COCO SSD-MobileNetV2 300x300 through cv2.dnn; material: {material_note}. "
            "The paper's figures (Table 6: E5-1260 CPU, YOLOv4 + ResNet50V2) are for comparison.",
            "",
            "| stage | median ms | mean ms | max ms | paper ms |",
            "|---|---|---|---|---|",
            *rows,
            "",
            f"With every core kept busy by {mp.cpu_count()} spinning processes ({max(5, args.runs // 3)} runs; torch "
            "runs with OMP_WAIT_POLICY=PASSIVE, set by visgrasp.material unless the user set it):",
            "",
            "| stage | median ms | mean ms | max ms | paper ms |",
            "|---|---|---|---|---|",
            *busy_rows,
        ]
    )
    write_section("pipeline-latency", md)
    print(md)


if __name__ == "__main__":
    main()
