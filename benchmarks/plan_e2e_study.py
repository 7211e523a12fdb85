"""Study: planner, weight and slip-controller variants on the end-to-end trials, without re-rendering.

Reads the perception cache of benchmarks/material_e2e_study.py (`cache` step: the rendered trials'
pipeline records per seed) and re-runs only weight + plan + grasp, with the cached material
estimate, under a variant of `ForceConfig` (the Monte Carlo planner: fill prior, overlap search,
...) and of the slip controller's `ControllerConfig` (its ceiling over an overlap plan's cap, its
steps). Counts the vision_slip and oracle_slip arms' outcomes with the cause rules of
`visgrasp.sim.e2e_trials.run_trials`.

Writes nothing to docs/. Validation seeds only (3 and up), never 0-2.

Run (docs/physics.md, "Tried on 2026-12-22 (fourth session)"):
     nice -n 10 env PYTHONPATH=src .venv/bin/python benchmarks/material_e2e_study.py cache \
         --seed 3 4 5 6 --cache /tmp/phys7cache
     nice -n 10 env PYTHONPATH=src .venv/bin/python benchmarks/plan_e2e_study.py STEP \
         --seed 3 4 5 6 --cache /tmp/phys7cache
with STEP `failures` (every slip and crush failure of the two arms, and the material failures
whose grasp slipped or crushed: true mass, the plan's mass draws, material probabilities, plan,
cap, need, slip-control summary) or `variants [--only NAME ...]` (each variant's outcomes), or
`modelled --seed 5 6 7 8 9 [--only NAME ...]` (no cache: the vision + slip arm of
benchmarks/grasp_trials.py's modelled worlds, the same worlds and plans as `compare`, under each
variant's ForceConfig and ControllerConfig; module constants are not patched there).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import sys
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import material_e2e_study as M  # noqa: E402

ARMS = ("vision_slip", "oracle_slip")

# name -> (ForceConfig overrides, ControllerConfig overrides[, module constants "module:NAME" ->
# value]); "main" is the default of all.
UP = "visgrasp.physics.uncertainty"
VARIANTS: dict[str, tuple] = {
    "main": ({}, {}),
    # a fill prior for open containers that is not uniform: Beta(a, b), mean a / (a + b)
    "fill beta(1,2)": ({"fill_beta": (1.0, 2.0)}, {}),
    "fill beta(1,3)": ({"fill_beta": (1.0, 3.0)}, {}),
    "fill beta(0.5,1)": ({"fill_beta": (0.5, 1.0)}, {}),
    "fill beta(2,2)": ({"fill_beta": (2.0, 2.0)}, {}),
    # the slip controller's recovery ceiling over an overlap plan's cap, and its steps
    "ceiling 1.2": ({}, {"over_cap_ratio": 1.2}),
    "ceiling 1.4": ({}, {"over_cap_ratio": 1.4}),
    "ceiling 1.5": ({}, {"over_cap_ratio": 1.5}),
    # the ceiling at one failure-force quantile for every kind of object instead of one ratio over
    # the 5% quantile: the quantile 1.3 gives the narrowest entry (plastic cup, log-sd 0.2: 38%),
    # ratio exp((z(q) - z(0.05)) log-sd) from the perceived category's and the plan's material's
    # fragility entry (perception only); capped at the config's bound 2
    "ceiling at failure q38": ({}, {"over_cap_ratio": "quantile:0.38"}),
    "ceiling at failure q50": ({}, {"over_cap_ratio": "quantile:0.5"}),
    "headroom step 0.15": ({}, {"headroom_step_fraction": 0.15}),
    "headroom step 0.4": ({}, {"headroom_step_fraction": 0.4}),
    "plan step 0.3": ({}, {"plan_step_fraction": 0.3}),
    # how the plan searches on overlap when material classes disagree
    "overlap search mixture": ({"overlap_search": "mixture"}, {}),
    "overlap search hardware": ({"overlap_search": "hardware"}, {}),
    # unknown material: the mixture's optimum replaces the worst-case plan only if it is itself
    # at least this likely to hold
    "mixture replaces at P 0.5": ({}, {}, {f"{UP}:MIXTURE_REPLACES_P": 0.5}),
    "worst case stands at P 0.3": ({}, {}, {f"{UP}:WORST_CASE_STANDS_P": 0.3}),
}


def variant_pipeline(pipe, force: dict):
    """A shallow copy of `pipe` whose planner has the ForceConfig overrides `force`."""
    if not force:
        return pipe
    from visgrasp.physics.force import ForcePlanner

    cfg = pipe.config.force.model_copy(update=force)
    ForceConfigCls = type(pipe.config.force)
    cfg = ForceConfigCls.model_validate(cfg.model_dump())  # validated like a config file
    out = copy.copy(pipe)
    out.planner = ForcePlanner(cfg)
    out.config = pipe.config.model_copy(update={"force": cfg})
    return out


@contextlib.contextmanager
def controller_overrides(ctrl: dict):
    """`visgrasp.sim.e2e_trials.execute` with ControllerConfig overrides for the vision arms."""
    import visgrasp.sim.e2e_trials as E

    if not ctrl:
        yield
        return
    real = E.ControllerConfig

    class Patched(real):  # type: ignore[misc, valid-type]
        def __init__(self, **kw):
            super().__init__(**{**ctrl, **kw})

    E.ControllerConfig = Patched
    try:
        yield
    finally:
        E.ControllerConfig = real


@contextlib.contextmanager
def constants(patches: dict):
    """Module constants set to the variant's values ("module:NAME" -> value) for the block."""
    import importlib

    old = []
    for key, value in patches.items():
        mod, name = key.split(":")
        m = importlib.import_module(mod)
        old.append((m, name, getattr(m, name)))
        setattr(m, name, value)
    try:
        yield
    finally:
        for m, name, value in reversed(old):
            setattr(m, name, value)


def _replan(it, perc):
    return perc["result"].material


def run_variant(pipe, items, force: dict, ctrl: dict, patches=None, arms=ARMS):
    """{arm: (successes, trials, causes, {(seed, index): ArmOutcome})} of one variant."""
    vp = variant_pipeline(pipe, force)
    out = {}
    ratio_q = None
    if isinstance(ctrl.get("over_cap_ratio"), str):
        ratio_q = float(ctrl["over_cap_ratio"].split(":")[1])
    for arm in arms:
        per = {}
        for it in items:
            c = dict(ctrl)
            if ratio_q is not None:
                c["over_cap_ratio"] = quantile_ratio(vp, it, arm, ratio_q)
            with controller_overrides(c), constants(patches or {}):
                o, _ = M.replay_trial(vp, it, arm, _replan)
            per[(it["seed"], it["index"])] = o
        fails = Counter(o.cause for o in per.values() if not o.success)
        ok = sum(o.success for o in per.values())
        out[arm] = (ok, len(items), dict(sorted(fails.items())), per)
    return out


def quantile_ratio(pipe, it, arm, q: float) -> float:
    """Failure quantile q over the 5% quantile for the perceived category and the plan's
    material (the fragility table; the default `over_cap_ratio` where perception gave no plan),
    within [1, 2]."""
    from scipy.stats import norm

    import visgrasp.sim.e2e_trials as E
    from visgrasp.control.controller import ControllerConfig

    perc = it["oracle"] if arm == E.ORACLE_ARM else it["vision"]
    res = perc["result"] if perc is not None else None
    if res is None or res.plan is None:
        return ControllerConfig().over_cap_ratio
    fr = pipe.planner.fragility(res.target.category, res.plan.material)
    z = norm.ppf(q) - norm.ppf(pipe.planner.config.crush_quantile)
    return float(min(2.0, max(1.0, np.exp(z * fr.log_sigma))))


def need_n(obj, lift) -> float:
    """The least squeeze (N, at the thumb pad) that holds `obj` at rest through its lift."""
    from visgrasp.sim.e2e_trials import holding_margin

    return 1.0 / holding_margin(replace(obj, crush_force_n=1.0), lift)


def mass_draws(pipe, res) -> np.ndarray:
    """The plan's Monte Carlo mass draws (g) for a cached perception, as the planner drew them."""
    from visgrasp.physics.uncertainty import UncertaintyPlanner

    up = UncertaintyPlanner(pipe.planner, pipe.weight_model)
    rng = np.random.default_rng(pipe.planner.config.mc_seed)
    mats, probs = up._materials(res.material)
    g, _ = up.sample_mass(
        res.target.category, res.size, mats, probs, rng, pipe.planner.config.mc_samples
    )
    return g


def failures(pipe, items) -> None:
    import visgrasp.sim.e2e_trials as E
    from visgrasp.glove import THUMB_LEVER_MM

    rows = []
    for it in items:
        for arm in ARMS:
            o = it["trial"].arms[arm]
            perc = it["oracle"] if arm == E.ORACLE_ARM else it["vision"]
            if o.success or o.outcome not in ("dropped", "slipping", "crushed"):
                continue
            res = perc["result"]
            obj = it["obj"]
            g = mass_draws(pipe, res)
            plan = res.plan
            probs = ", ".join(
                f"{m} {p:.2f}"
                for m, p in sorted(res.material.probabilities.items(), key=lambda kv: -kv[1])
                if p >= 0.02
            )
            need = need_n(obj, it["lift"])
            q = plan.required_force_quantiles_n or {}
            rows.append(
                f"| s{it['seed']} #{it['index']} | {arm.split('_')[0]} | {obj.material} "
                f"{obj.category} {obj.total_g:.0f} g (fluid {obj.fluid_g:.0f}) | "
                f"{res.size.width_cm:.1f} x {res.size.height_cm:.1f} | "
                f"{np.quantile(g, 0.05):.0f} / {np.median(g):.0f} / {np.quantile(g, 0.95):.0f} | "
                f"{probs} ({res.material.source}) | "
                f"{max(plan.finger_forces_n.values()):.2f} / {plan.force_cap_n:.2f} / "
                f"{plan.p_hold if plan.p_hold is not None else float('nan'):.2f} | "
                f"{q.get('q50', float('nan')):.2f} / {q.get('q95', float('nan')):.2f} | "
                f"{need:.2f} / {need / E.KINETIC_RATIO:.2f} / {obj.crush_force_n:.2f} | "
                f"{o.peak_index_n:.2f} / {o.peak_thumb_torque_nmm / THUMB_LEVER_MM:.2f} / "
                f"{o.slip_events} | {o.outcome} | {o.cause} |"
            )
    print(
        "| trial | arm | true object | size cm | mass draws q05/q50/q95 g | material (source) "
        "| plan largest N / cap / P | required q50 / q95 N | need / sliding / failure N "
        "| peak index N / thumb pad N (torque / lever) / slips | outcome | cause |"
    )
    print("|" + "---|" * 12)
    print("\n".join(rows))


def variants(pipe, items, only=None) -> None:
    base = None
    for name, spec in VARIANTS.items():
        if only and name != "main" and not any(s in name for s in only):
            continue
        t0 = time.time()
        r = run_variant(pipe, items, *spec)
        line = f"{name:26s}"
        for arm in ARMS:
            ok, n, fails, per = r[arm]
            line += f" | {arm} {ok}/{n} {fails}"
        print(line + f"  ({time.time() - t0:.0f} s)", flush=True)
        if base is None:
            base = r
            continue
        for arm in ARMS:
            changed = [
                f"s{k[0]}#{k[1]} {base[arm][3][k].outcome}->{o.outcome}"
                for k, o in r[arm][3].items()
                if o.success != base[arm][3][k].success
            ]
            if changed:
                print(f"    {arm} changed: {', '.join(changed)}")


def modelled(seeds: list[int], only=None, trials: int = 6) -> None:
    """Vision + slip successes of the modelled grasp trials (`visgrasp.sim.trials.compare`'s
    worlds, estimates and plan seeds) under each variant."""
    import logging

    from visgrasp.config import ForceConfig
    from visgrasp.control.controller import ControllerConfig
    from visgrasp.control.sim import OBJECTS
    from visgrasp.sim.trials import TrialPlanner, modelled_estimate, run_trial, trial_world

    logging.getLogger("visgrasp").setLevel(logging.CRITICAL)
    names = list(OBJECTS)
    for name, spec in VARIANTS.items():
        if only and name != "main" and not any(s in name for s in only):
            continue
        force, ctrl = spec[0], spec[1]
        if len(spec) > 2 and spec[2]:
            continue  # module constants: the e2e replay only
        t0 = time.time()
        planner = TrialPlanner(ForceConfig(**force))
        cfg = ControllerConfig(**ctrl)
        ok, n, by_obj = 0, 0, Counter()
        for seed in seeds:
            for oi, obj_name in enumerate(names):
                for k in range(trials):
                    rng = np.random.default_rng([seed, oi, k])
                    obj, lift = trial_world(rng, obj_name, True)
                    est = modelled_estimate(rng, obj)
                    plan = planner.plan(obj.category, est, seed=int(rng.integers(1 << 30)))
                    sensor_seed = int(rng.integers(1 << 30))
                    res, _ = run_trial(
                        obj, plan, mode="vision", seed=sensor_seed, config=cfg, lift=lift
                    )
                    ok += int(res.success)
                    n += 1
                    if not res.success:
                        by_obj[f"{obj_name} {res.outcome}"] += 1
        print(
            f"{name:26s} | modelled vision + slip {ok}/{n} | failures {dict(sorted(by_obj.items()))}"
            f"  ({time.time() - t0:.0f} s)",
            flush=True,
        )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("step", choices=("failures", "variants", "modelled"))
    ap.add_argument("--seed", type=int, nargs="+", default=[3, 4, 5, 6])
    ap.add_argument("--cache", default="/tmp/phys7cache")
    ap.add_argument("--only", nargs="*", help="variants: the variants whose name contains one")
    a = ap.parse_args(argv)
    if a.step == "modelled":  # its seeds are grasp_trials.py's worlds, not the e2e seeds
        modelled(a.seed, a.only)
        return 0
    if any(s in (0, 1, 2) for s in a.seed):
        raise SystemExit("e2e seeds 0-2 are the held-out figures: study on seeds 3 and up")
    from visgrasp.pipeline import Pipeline

    pipe = Pipeline.default()
    items = M.load(Path(a.cache), a.seed)
    if a.step == "failures":
        failures(pipe, items)
    else:
        variants(pipe, items, a.only)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
