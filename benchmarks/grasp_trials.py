"""Benchmark: simulated grasp trials, "vision initial force + slip" vs "slip only from 2 N / 200 N*mm",
on the mock glove over a set of objects (the paper's four and others). Writes section
"grasp-trials" of docs/benchmarks.md with success per object and overall, mean (std) over seeds.

Run: .venv/bin/python benchmarks/grasp_trials.py [--seeds 5] [--trials 6] [--quick]

Simulated, not measured on a glove: the objects' friction and force limits are assumptions
(src/visgrasp/control/sim.py), and the vision estimates are modelled with the noise below.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from _report import stamp, write_section  # noqa: E402

from visgrasp.config import ForceConfig  # noqa: E402
from visgrasp.control.controller import ControllerConfig  # noqa: E402
from visgrasp.control.sim import DEFAULT_ACTUATORS, OBJECTS  # noqa: E402
from visgrasp.sim.trials import (  # noqa: E402
    ESTIMATE_LABEL,
    MASS_LOG_SIGMA,
    MATERIAL_ERROR,
    TrialPlanner,
    compare,
    group_rates,
    mean_std_over,
    world_limits,
)

FMAX, TMAX = DEFAULT_ACTUATORS[2].max_effort, DEFAULT_ACTUATORS[0].max_effort


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--trials", type=int, default=6, help="trials per object per seed and mode")
    ap.add_argument("--quick", action="store_true", help="2 seeds x 2 trials")
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--planning", choices=["quantile", "safety-factor"], default="quantile")
    ap.add_argument(
        "--fixed-crush", action="store_true", help="every object fails at its table median"
    )
    ap.add_argument(
        "--also-quantile",
        type=float,
        default=0.8,
        help="also run the vision plan at this required-force quantile (0: no)",
    )
    ap.add_argument(
        "--no-imu-variant", action="store_true", help="skip the variant planned without an IMU"
    )
    args = ap.parse_args()
    logging.getLogger("visgrasp").setLevel(
        logging.CRITICAL
    )  # clamps and faults are counted, not printed
    seeds, trials = (2, 2) if args.quick else (args.seeds, args.trials)
    planner = TrialPlanner(ForceConfig(planning=args.planning))
    alt = f"vision q{args.also_quantile:g}"
    variants = (
        {alt: TrialPlanner(ForceConfig(force_quantile=args.also_quantile))}
        if args.also_quantile
        else {}
    )
    if not args.no_imu_variant:
        variants["vision no IMU"] = TrialPlanner(ForceConfig(planning=args.planning), imu=False)
    titles = {
        alt: f"vision + slip, required-force quantile {args.also_quantile:g}",
        "vision no IMU": "vision + slip, no IMU (worst orientation)",
    }
    names = list(OBJECTS)
    load_avg = [os.getloadavg()[0]]
    t0 = time.perf_counter()
    results = compare(
        names,
        seeds=seeds,
        trials=trials,
        planner=planner,
        crush_spread=not args.fixed_crush,
        variants=variants,
    )
    modes = ("vision", *variants, "baseline")
    elapsed = time.perf_counter() - t0
    load_avg.append(os.getloadavg()[0])

    def rate_table(key):
        rows = {}
        for mode in modes:
            per_seed = []
            for seed in range(seeds):
                rs = [r for s, r in results if s == seed and r.mode == mode and key(r)]
                per_seed.append(sum(r.success for r in rs) / len(rs) if rs else math.nan)
            rows[mode] = mean_std_over(per_seed)
        return rows

    lines = [
        f"## Grasp trials (simulated, {ESTIMATE_LABEL}): vision initial force + slip vs slip only",
        "",
        stamp()
        + f" {seeds} seeds x {trials} trials per object and mode, {len(results)} grasps in {elapsed:.0f} s"
        + f" at nice {os.nice(0)} on a {os.cpu_count()}-core machine (1-minute load average "
        + f"{load_avg[0]:.1f} at the start, {load_avg[1]:.1f} at the end).",
        "",
        f"Mock glove (7 SEAs, {FMAX:g} N / {TMAX:g} N*mm limits from ForceConfig), SlipController defaults. "
        "Per trial the object's mass "
        "(+-10%), fluid level (30-100% of capacity), friction (+-15%), the arm's lift (1-3 m/s^2) and "
        + (
            "its failure force (fixed at the fragility table's median) "
            if args.fixed_crush
            else "its failure force (a draw from the fragility table's log-normal, visgrasp/data/fragility.toml) "
        )
        + f"vary; the vision plan comes from {planner.name} fed a modelled perception estimate (not the "
        f"vision pipeline): mass x lognormal(median 1.2, sigma {MASS_LOG_SIGMA}), told to the planner as "
        f"its uncertainty, material wrong with p = {MATERIAL_ERROR} (probability {1 - MATERIAL_ERROR:g} on the "
        "label). The mock lifts with the load tangential to every pad (hand on its side, object "
        "upright): the IMU reports that orientation (world up along glove y) with 1 deg sd of "
        "error per axis; the no-IMU variant plans for the worst orientation instead. Vision + "
        "slip and slip only run on the same worlds and lifts. Baseline: 2 N per fingertip, "
        "200 N*mm thumb torque, slip steps up to the actuator limits; vision + slip: steps "
        "sized to the plan, overlap plans started at "
        + (
            "the plan"
            if ControllerConfig().overlap_start == "plan"
            else f"their required-force {ControllerConfig().overlap_start}"
        )
        + " (docs/control.md). "
        "Success = lifted and still held when "
        "set down (ground truth of the simulation). Rates: mean (std) over seeds.",
        "",
        "| object | mass (g) | grasp | vision + slip | "
        + "".join(f"{titles[v]} | " for v in variants)
        + "slip only | vision: peak index N / thumb N*mm | slip only: peak index N / thumb N*mm | slip-only failures |",
        "|---|---|---|---|" + "---|" * len(variants) + "---|---|---|---|",
    ]
    for name in names:
        o = OBJECTS[name]
        rt = rate_table(lambda r, n=name: r.object == n)
        peaks = {}
        for mode in ("vision", "baseline"):
            rs = [r for _, r in results if r.object == name and r.mode == mode]
            peaks[mode] = (
                np.mean([r.peak_index_n for r in rs]),
                np.mean([r.peak_thumb_torque_nmm for r in rs]),
            )
        fails = {}
        for _, r in results:
            if r.object == name and r.mode == "baseline" and not r.success:
                fails[r.outcome] = fails.get(r.outcome, 0) + 1
        fail_txt = ", ".join(f"{k} {v}" for k, v in sorted(fails.items())) or "-"
        lines.append(
            f"| {name} | {o.total_g:.0f} | {o.grasp_type.value} | {rt['vision'][0]:.0%} ({rt['vision'][1]:.0%}) | "
            + "".join(f"{rt[v][0]:.0%} ({rt[v][1]:.0%}) | " for v in variants)
            + f"{rt['baseline'][0]:.0%} ({rt['baseline'][1]:.0%}) | {peaks['vision'][0]:.2f} / {peaks['vision'][1]:.0f} | "
            f"{peaks['baseline'][0]:.2f} / {peaks['baseline'][1]:.0f} | {fail_txt} |"
        )
    overall = rate_table(lambda r: True)
    totals = group_rates([r for _, r in results], key=lambda r: r.mode)
    lines += [
        f"| **all** | | | **{overall['vision'][0]:.1%} ({overall['vision'][1]:.1%})** | "
        + "".join(f"**{overall[v][0]:.1%} ({overall[v][1]:.1%})** | " for v in variants)
        + f"**{overall['baseline'][0]:.1%} ({overall['baseline'][1]:.1%})** | | | |",
        "",
        f"Totals: vision + slip {totals['vision'].successes}/{totals['vision'].trials}, slip only "
        f"{totals['baseline'].successes}/{totals['baseline'].trials}. The paper reports 87.5% (56/64) vs 71.9% "
        "(46/64) on a real glove; these simulated figures test the controller and the comparison, not that result.",
    ]
    limits = world_limits(
        names, seeds=seeds, trials=trials, planner=planner, crush_spread=not args.fixed_crush
    )
    lines += [
        "",
        "Why an object fails, on the same worlds: the least thumb force that holds its lift "
        "(largest load / 2 mu, `visgrasp.control.sim.required_squeeze_n`) against the object's own "
        "failure force (past it no controller can hold it) and against the vision plan's cap, the "
        "failure force's "
        f"{planner.config.crush_quantile:g} quantile (slip control passes it only for an "
        f"overlap plan, up to {ControllerConfig().over_cap_ratio:g} x, docs/control.md).",
        "",
        "| object | required force >= its failure force | required force > the vision plan's cap |",
        "|---|---|---|",
    ]
    for name in names:
        lim = limits[name]
        lines.append(f"| {name} | {lim['past_failure']:.0%} | {lim['past_cap']:.0%} |")
    lines.append("")
    for mode in ("vision", *variants):
        vfails = {}
        for _, r in results:
            if r.mode == mode and not r.success:
                vfails[r.outcome] = vfails.get(r.outcome, 0) + 1
        what = "Vision + slip" if mode == "vision" else titles[mode][0].upper() + titles[mode][1:]
        lines.append(
            f"{what} failures by kind: "
            + (", ".join(f"{k} {v}" for k, v in sorted(vfails.items())) or "none")
            + f" ({totals[mode].successes}/{totals[mode].trials} held)."
        )
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        write_section("grasp-trials", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
