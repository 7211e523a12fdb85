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
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from _report import stamp, write_section  # noqa: E402

from visgrasp.config import ForceConfig  # noqa: E402
from visgrasp.control.sim import DEFAULT_ACTUATORS, OBJECTS, LiftProfile, perturbed  # noqa: E402
from visgrasp.control.trials import group_rates, mean_std_over, run_trial  # noqa: E402
from visgrasp.records import MATERIALS, WeightEstimate  # noqa: E402

# COCO category of each simulated object (what the detector would report).
CATEGORY = {
    "water bottle": "bottle", "wine glass": "wine glass", "plastic spoon": "spoon", "metal spoon": "spoon",
    "plastic fork": "fork", "wood spoon": "spoon", "ceramic cup": "cup", "metal cup": "cup",
    "plastic cup": "cup", "glass cup": "cup", "apple": "apple", "cell phone": "cell phone",
}

# The vision side's errors, modelled on the paper's figures: weight MAPE 59.8% with deliberate
# over-estimation (containers assumed full) -> log-normal factor, median x1.2, sigma 0.45;
# material accuracy 96% -> a 4% chance of another material (and its friction and cap).
MASS_LOG_MEAN, MASS_LOG_SIGMA = math.log(1.2), 0.45
MATERIAL_ERROR = 0.04
FMAX, TMAX = DEFAULT_ACTUATORS[2].max_effort, DEFAULT_ACTUATORS[0].max_effort


def make_planner():
    """The real visgrasp planner (default ForceConfig), fed the simulated vision estimate."""
    from visgrasp.physics.force import ForcePlanner

    planner = ForcePlanner(ForceConfig())

    def plan(category, mass_g, material):
        w = WeightEstimate(grams=mass_g, lower_g=mass_g * 0.5, upper_g=mass_g * 1.5, rule="simulated estimate")
        return planner.plan(category, w, material, imu=None)

    return plan, "visgrasp.physics.force.ForcePlanner (default ForceConfig)"


def trial_world(rng: np.random.Generator, name: str):
    """The object as it really is in this trial (mass, fluid level, friction vary) and the arm's lift."""
    base = OBJECTS[name]
    fluid = base.fluid_g * rng.uniform(0.3, 1.0) if base.fluid_g > 0 else 0.0  # containers are rarely full
    obj = perturbed(base, mass_g=base.mass_g * rng.uniform(0.9, 1.1), fluid_g=fluid,
                    friction=base.friction * rng.uniform(0.85, 1.15))
    lift = LiftProfile(peak_accel_mps2=rng.uniform(1.0, 3.0), duration_s=rng.uniform(0.5, 0.8))
    return obj, lift


def vision_estimate(rng: np.random.Generator, obj) -> tuple[float, str]:
    mass = obj.total_g * math.exp(rng.normal(MASS_LOG_MEAN, MASS_LOG_SIGMA))
    material = obj.material
    if rng.uniform() < MATERIAL_ERROR:
        material = str(rng.choice([m for m in MATERIALS if m != obj.material]))
    return mass, material


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--trials", type=int, default=6, help="trials per object per seed and mode")
    ap.add_argument("--quick", action="store_true", help="2 seeds x 2 trials")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    logging.getLogger("visgrasp").setLevel(logging.CRITICAL)  # clamps and faults are counted, not printed
    seeds, trials = (2, 2) if args.quick else (args.seeds, args.trials)
    plan_for, planner_name = make_planner()
    names = list(OBJECTS)
    results = []
    t0 = time.perf_counter()
    for seed in range(seeds):
        for oi, name in enumerate(names):
            for k in range(trials):
                rng = np.random.default_rng([seed, oi, k])
                obj, lift = trial_world(rng, name)
                mass_est, mat_est = vision_estimate(rng, obj)
                plan = plan_for(CATEGORY[name], mass_est, mat_est)
                sensor_seed = int(rng.integers(1 << 30))
                for mode in ("vision", "baseline"):
                    res, _ = run_trial(obj, plan if mode == "vision" else None, mode=mode, seed=sensor_seed, lift=lift)
                    results.append((seed, res))
    elapsed = time.perf_counter() - t0

    def rate_table(key):
        rows = {}
        for mode in ("vision", "baseline"):
            per_seed = []
            for seed in range(seeds):
                rs = [r for s, r in results if s == seed and r.mode == mode and key(r)]
                per_seed.append(sum(r.success for r in rs) / len(rs) if rs else math.nan)
            rows[mode] = mean_std_over(per_seed)
        return rows

    lines = [
        "## Grasp trials (simulated): vision initial force + slip vs slip only",
        "",
        stamp() + f" {seeds} seeds x {trials} trials per object and mode, {len(results)} grasps in {elapsed:.0f} s.",
        "",
        f"Mock glove (7 SEAs, {FMAX:g} N / {TMAX:g} N*mm limits from ForceConfig), SlipController defaults. "
        "Per trial the object's mass "
        "(+-10%), fluid level (30-100% of capacity), friction (+-15%) and the arm's lift (1-3 m/s^2) vary; the "
        f"vision plan comes from {planner_name} fed a modelled estimate: mass x lognormal(median 1.2, "
        f"sigma {MASS_LOG_SIGMA}), material wrong with p = {MATERIAL_ERROR}. Baseline: 2 N per fingertip, "
        "200 N*mm thumb torque, slip steps up to the actuator limits. Success = lifted and still held when "
        "set down (ground truth of the simulation). Rates: mean (std) over seeds.",
        "",
        "| object | mass (g) | grasp | vision + slip | slip only | vision: peak index N / thumb N*mm | slip only: peak index N / thumb N*mm | slip-only failures |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in names:
        o = OBJECTS[name]
        rt = rate_table(lambda r, n=name: r.object == n)
        peaks = {}
        for mode in ("vision", "baseline"):
            rs = [r for _, r in results if r.object == name and r.mode == mode]
            peaks[mode] = (np.mean([r.peak_index_n for r in rs]), np.mean([r.peak_thumb_torque_nmm for r in rs]))
        fails = {}
        for _, r in results:
            if r.object == name and r.mode == "baseline" and not r.success:
                fails[r.outcome] = fails.get(r.outcome, 0) + 1
        fail_txt = ", ".join(f"{k} {v}" for k, v in sorted(fails.items())) or "-"
        lines.append(
            f"| {name} | {o.total_g:.0f} | {o.grasp_type.value} | {rt['vision'][0]:.0%} ({rt['vision'][1]:.0%}) | "
            f"{rt['baseline'][0]:.0%} ({rt['baseline'][1]:.0%}) | {peaks['vision'][0]:.2f} / {peaks['vision'][1]:.0f} | "
            f"{peaks['baseline'][0]:.2f} / {peaks['baseline'][1]:.0f} | {fail_txt} |"
        )
    overall = rate_table(lambda r: True)
    totals = group_rates([r for _, r in results], key=lambda r: r.mode)
    lines += [
        f"| **all** | | | **{overall['vision'][0]:.1%} ({overall['vision'][1]:.1%})** | "
        f"**{overall['baseline'][0]:.1%} ({overall['baseline'][1]:.1%})** | | | |",
        "",
        f"Totals: vision + slip {totals['vision'].successes}/{totals['vision'].trials}, slip only "
        f"{totals['baseline'].successes}/{totals['baseline'].trials}. The paper reports 87.5% (56/64) vs 71.9% "
        "(46/64) on a real glove; these simulated figures test the controller and the comparison, not that result.",
    ]
    vfails = {}
    for _, r in results:
        if r.mode == "vision" and not r.success:
            vfails[r.outcome] = vfails.get(r.outcome, 0) + 1
    lines.append("Vision + slip failures by kind: " + (", ".join(f"{k} {v}" for k, v in sorted(vfails.items())) or "none") + ".")
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        write_section("grasp-trials", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
