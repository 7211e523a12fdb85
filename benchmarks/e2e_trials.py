"""Benchmark: end-to-end grasp trials (`visgrasp trials --protocol paper`): rendered FPV scenes, the
whole default Pipeline, grasps on the mock glove's physics; writes section "e2e-trials" of
docs/benchmarks.md with the figures, the wall time and the command.

Run: nice -n 10 .venv/bin/python benchmarks/e2e_trials.py [--seed 0 ...] [--limit N] [--out DIR]
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from _report import stamp, write_section  # noqa: E402

from visgrasp.sim.e2e_trials import (  # noqa: E402
    PAPER_PHYSICS,
    TrialSettings,
    markdown_report,
    run_trials,
    summarize,
    write_report,
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, nargs="+", default=[0])
    ap.add_argument("--limit", type=int)
    ap.add_argument("--out", default="", help="also write the full report (markdown + PNG) here")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    from visgrasp.pipeline import Pipeline

    t0 = time.perf_counter()
    pipe = Pipeline.default()
    by_seed = {}
    for s in args.seed:
        by_seed[s] = run_trials(TrialSettings(protocol="paper", seed=s, limit=args.limit), pipeline=pipe, progress=True)
    wall_s = time.perf_counter() - t0
    summaries = {s: summarize(t) for s, t in by_seed.items()}
    if args.out:
        write_report(Path(args.out), by_seed, "paper")
    n = sum(len(t) for t in by_seed.values())
    cmd = "nice -n 10 .venv/bin/python benchmarks/e2e_trials.py --seed " + " ".join(map(str, args.seed))
    if args.limit:
        cmd += f" --limit {args.limit}"
    first = summaries[args.seed[0]]
    vs, so = first["arms"]["vision_slip"], first["arms"]["slip_only"]
    spoon = {a: first["arms"][a]["force_per_object"].get("plastic spoon", {}).get("index_n") for a in first["arms"]}
    lines = [
        "## End-to-end grasp trials (`visgrasp trials --protocol paper`): rendered scenes, full pipeline, mock glove",
        "",
        f"{stamp()} {n} trials per arm ({len(args.seed)} seed(s)), three arms on the same trials; "
        f"wall time {wall_s:.0f} s for the whole run (render + pipeline once per trial, three grasps), "
        "niced, on a machine shared with other jobs.",
        "",
        f"Command: `{cmd}` (the same figures: `visgrasp trials --protocol paper --seed "
        + " ".join(map(str, args.seed)) + " --json`).",
        "",
        "Per trial: one of the paper's 15 Table 3 objects (cycled, 64 trials), built to its Table 3 size by "
        "`visgrasp.sim.catalog.paper_instance` with a random fill level, rendered at 1280x720 in a random FPV "
        "scene (camera pitch, marker pose, distractors, lighting) by `visgrasp.sim.render.render_scene`; the "
        "default `Pipeline` (COCO SSD detector, shipped material classifier, weight model, planner) runs on the "
        "image with the glove IMU consistent with the rendered marker (`visgrasp.sim.geometry.imu_for_marker`). The "
        "grasp runs on the MockBackend with the rendered object's true mass and fluid, the fingertip friction of "
        "the mock's closest object (+-15%) and a failure force drawn from the fragility table for the object's "
        "material and category. Closest mock objects: "
        + "; ".join(f"{k} -> {v}" for k, v in PAPER_PHYSICS.items()) + ".",
        "",
        "Arms: `vision_slip` = the pipeline's plan + slip control; `slip_only` = 2 N per fingertip / 200 N*mm, "
        "slip steps up to the actuator limits; `vision_only` = the pipeline's plan, slip detection off. "
        "A trial where the pipeline raised (no marker, no target detected, ...) is a failure of both vision arms; "
        "a failed grasp on a plan for the wrong detected object (IoU < 0.5 with the true box) or the wrong "
        "category (so often the wrong grasp type: fingers pressing on nothing end in a close-timeout fault) "
        "counts as `detection`, on a wrong material as `material`; `other` is a grasp that never lifted.",
        "",
        markdown_report(summaries, "paper"),
        f"Vision + slip {vs['successes']}/{vs['trials']} ({vs['perception_failures']} perception failures) "
        f"against slip only {so['successes']}/{so['trials']}; the paper: 87.5% (56/64) against 71.9% (46/64) "
        "on a real glove. Plastic spoon, mean final index force: "
        + ", ".join(f"{a} {v:.2f} N" if v is not None else f"{a} -" for a, v in spoon.items())
        + " (paper: 0.75 N vision against 2 N slip only).",
        "",
        "The modelled-estimate section (\"Grasp trials ... controller test\") stays: it tests the controller "
        "with a modelled perception error, this one runs perception.",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        write_section("e2e-trials", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
