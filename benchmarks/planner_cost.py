"""Benchmark: the cost of the quantile force planner (the pipeline's plan stage) per frame, warm and
on the first frame, and the plans it makes; writes section "planner-cost" of docs/benchmarks.md.

Run: python benchmarks/planner_cost.py [--rounds 15] [--before FILE] [--json-out FILE] [--no-write]

The same cases run on any checkout: `--json-out` stores one run's figures, `--before` puts a stored
run (e.g. of the previous commit, with its own src on PYTHONPATH) beside this one, with the
largest difference in the planned force and P(hold) between the two.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
if "visgrasp" not in sys.modules and not any(
    "src" in p and Path(p, "visgrasp").is_dir() for p in sys.path
):
    sys.path.insert(0, str(HERE.parent / "src"))


def _cases():
    from visgrasp.records import ImuReading, MaterialEstimate, ObjectSize

    bottle = ObjectSize(width_cm=7.0, height_cm=20.0, width_std_cm=0.3, height_std_cm=0.6)
    cup = ObjectSize(width_cm=8.0, height_cm=9.5, width_std_cm=0.3, height_std_cm=0.4)
    apple = ObjectSize(width_cm=7.5, height_cm=7.5, width_std_cm=0.3, height_std_cm=0.3)
    known = MaterialEstimate(
        label="plastic", probabilities={"plastic": 0.9, "glass": 0.06, "metal": 0.04}
    )
    glass = MaterialEstimate(label="glass", probabilities={"glass": 0.97, "plastic": 0.03})
    unknown = MaterialEstimate(
        label="plastic",
        probabilities={"plastic": 0.4, "glass": 0.35, "ceramic": 0.25},
        source="conservative",
    )
    wood = MaterialEstimate(label="wood", probabilities={"wood": 1.0})

    def imu(i):  # a hand that moves a little between frames: no two frames share an orientation
        return ImuReading(
            roll_deg=-70.0 + 0.37 * i, pitch_deg=12.0 - 0.21 * i, yaw_deg=30.0 + 0.5 * i
        )

    return [
        ("bottle, plastic, IMU", "bottle", bottle, known, imu),
        ("bottle, plastic, no IMU", "bottle", bottle, known, lambda i: None),
        ("wine glass, glass, IMU", "wine glass", bottle, glass, imu),
        ("cup, material unknown, IMU", "cup", cup, unknown, imu),
        ("apple (spherical), IMU", "apple", apple, wood, imu),
    ]


def run(rounds: int) -> dict:
    # scipy is imported once per process: not a cost of the first frame
    import scipy.optimize
    import scipy.special

    from visgrasp.physics.force import ForcePlanner
    from visgrasp.physics.uncertainty import UncertaintyPlanner
    from visgrasp.physics.weight import WeightModel

    del scipy

    out = {}
    for name, cat, size, mat, imu in _cases():
        # first frame: a fresh planner (no cached worst direction or curve), as a new Pipeline
        t0 = time.perf_counter()
        fp, wm = ForcePlanner(), WeightModel()
        first = UncertaintyPlanner(fp, wm).plan(cat, size, mat, imu(0))
        first_ms = (time.perf_counter() - t0) * 1000.0
        times, plans = [], []
        for i in range(1, rounds + 1):
            t0 = time.perf_counter()
            p = UncertaintyPlanner(fp, wm).plan(
                cat, size, mat, imu(i)
            )  # the pipeline's per-frame use
            times.append((time.perf_counter() - t0) * 1000.0)
            plans.append(p)
        out[name] = {
            "first_ms": first_ms,
            "warm_median_ms": statistics.median(times),
            "warm_max_ms": max(times),
            "plans": [
                {
                    "max_force_n": max(p.finger_forces_n.values()),
                    "p_hold": p.p_hold,
                    "q95_n": p.required_force_quantiles_n.get("q95"),
                    "grasp": p.grasp_type.value,
                }
                for p in [first, *plans]
            ],
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15, help="warm frames per case")
    ap.add_argument("--before", help="JSON of an earlier run (--json-out) to compare with")
    ap.add_argument("--before-label", default="before")
    ap.add_argument("--json-out", help="store this run's figures here")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    logging.getLogger("visgrasp").setLevel(logging.CRITICAL)
    from _report import stamp, write_section

    now = run(args.rounds)
    if args.json_out:
        Path(args.json_out).write_text(json.dumps({"stamp": stamp(), "cases": now}, indent=1))
    before = json.loads(Path(args.before).read_text()) if args.before else None
    lines = [
        "## Planner cost: the quantile plan per frame (`benchmarks/planner_cost.py`)",
        "",
        stamp()
        + f" {args.rounds} warm frames per case, each with a slightly different IMU "
        "orientation (a moving hand: no two frames share a load direction); a fresh "
        "UncertaintyPlanner per frame as the pipeline makes one, over a kept ForcePlanner; "
        '"first" is a fresh ForcePlanner (a new Pipeline\'s first frame: nothing cached; scipy '
        "already imported). Monte Carlo: 2000 draws (`force.mc_samples`). Load average at the "
        "end: {:.1f} / {:.1f} / {:.1f} (1 / 5 / 15 min) on 2 cores: other work on the machine "
        "shows in every figure.".format(*os.getloadavg()),
        "",
    ]
    if before:
        lines += [
            (
                f"Beside it, the same script on {args.before_label} "
                f'({before["stamp"].removeprefix("Measured ")}); "plan diff" is the largest '
                "difference over the case's frames in the planned largest contact force and in "
                "P(hold)."
            ),
            "",
            (
                f"| case | {args.before_label}: first / warm median ms "
                "| now: first / warm median / warm max ms | plan diff: force N / P(hold) |"
            ),
            "|---|---|---|---|",
        ]
    else:
        lines += [
            (
                "| case | first ms | warm median ms | warm max ms | largest force N (first frame) "
                "| P(hold) |"
            ),
            "|---|---|---|---|---|---|",
        ]
    for name, r in now.items():
        if before and name in before["cases"]:
            b = before["cases"][name]
            df = max(
                abs(x["max_force_n"] - y["max_force_n"]) for x, y in zip(r["plans"], b["plans"])
            )
            dp = max(
                abs((x["p_hold"] or 0) - (y["p_hold"] or 0)) for x, y in zip(r["plans"], b["plans"])
            )
            lines.append(
                f"| {name} | {b['first_ms']:.0f} / {b['warm_median_ms']:.1f} "
                f"| {r['first_ms']:.0f} / {r['warm_median_ms']:.1f} / {r['warm_max_ms']:.1f} "
                f"| {df:.3f} / {dp:.3f} |"
            )
        else:
            p = r["plans"][0]
            lines.append(
                f"| {name} | {r['first_ms']:.0f} | {r['warm_median_ms']:.1f} "
                f"| {r['warm_max_ms']:.1f} | {p['max_force_n']:.2f} | {p['p_hold']:.3f} |"
            )
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        write_section("planner-cost", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
