"""Benchmark: end-to-end grasp trials (`visgrasp trials --protocol paper`): rendered FPV scenes, the
whole default Pipeline, grasps on the mock glove's physics; writes section "e2e-trials" (or
"e2e-trials-extended") of docs/benchmarks.md with the figures, the wall time and the command.

Run: nice -n 15 env PYTHONPATH=src .venv/bin/python benchmarks/e2e_trials.py
     [--protocol paper|extended] [--seed 0 1 2] [--limit N] [--no-oracle] [--any-fill] [--out DIR]
     [--arms ARM ...] [--no-write]

`--arms` runs a subset of the arms (default: all four); a run without every one of vision_slip,
slip_only and vision_only compares nothing with the paper, so it prints its figures and writes
nothing (it needs --no-write, said so up front).

`--protocol paper` redraws a container's fill level while no arm could hold the true object (the
paper's 64 trials were real lifts of objects its glove held); `--any-fill` keeps the draw as it
falls (the draw before this change) and writes section "e2e-trials-any-fill" instead.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from _report import stamp, write_section  # noqa: E402

from visgrasp.sim.e2e_trials import (  # noqa: E402
    ALL_ARMS,
    ARMS,
    MATERIAL_FRICTION,
    MAX_FILL_REDRAWS,
    ORACLE_ARM,
    PAPER_PHYSICS,
    TrialSettings,
    markdown_report,
    over_seeds,
    run_trials,
    summarize,
    write_report,
)

SCENE = (
    "rendered at 1280x720 in a random FPV scene (camera pitch, marker pose, distractors, "
    "lighting) by `visgrasp.sim.render.render_scene`; the default `Pipeline` (detector, shipped "
    "material classifier, weight model, planner) runs on the image with the glove IMU consistent "
    "with the rendered marker (`visgrasp.sim.geometry.imu_for_marker`). The grasp runs on the "
    "MockBackend with the rendered object's true mass and fluid, the fingertip friction of the "
    "mock's closest object (+-15%) and a failure force drawn from the fragility table for the "
    "object's material and category. Closest mock objects: "
)
ARMS_TEXT = (
    "Arms: `vision_slip` = the pipeline's plan + slip control; `slip_only` = 2 N per fingertip / "
    "200 N*mm thumb torque (the thumb pad gets the 4.76 N that torque gives over the 42 mm "
    "lever), slip steps up to the actuator limits; `vision_only` = the pipeline's plan, slip "
    "detection off; `oracle_slip` = the same pipeline on the same image with the scene's true "
    "detections (every visible object's category and box) and true marker pose "
    "(`visgrasp.sim.oracle_perception`), everything after them real (target choice, GrabCut, "
    "world sizing, material, weight, plan), slip control on: `vision_slip` against `oracle_slip` "
    "separates the detector and marker search from everything after them. A trial where the "
    "pipeline raised is a failure of that arm, named by the stage it stopped at (`marker`, "
    "`detection`; with true boxes no target near the marker is `target`; later stages by name). A"
    " failed grasp on a plan for the wrong object (IoU < 0.5 with the true box) or category (so "
    "often the wrong grasp type: fingers pressing on nothing end in a close-timeout fault) counts"
    " as `detection` (`target` for the oracle arm), on a wrong material as `material`; `slip`, "
    "`crush` and `squeeze-out` are what the simulated object did; `other` is a grasp that never "
    "lifted."
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocol", choices=("paper", "extended"), default="paper")
    ap.add_argument("--seed", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--limit", type=int)
    ap.add_argument("--no-oracle", action="store_true", help=f"leave out the {ORACLE_ARM} arm")
    ap.add_argument(
        "--arms",
        nargs="+",
        choices=ALL_ARMS,
        help="run only these arms (a subset of the paper's three arms needs --no-write)",
    )
    ap.add_argument(
        "--any-fill",
        action="store_true",
        help="paper protocol: keep the fill level as drawn even where no arm can hold the object",
    )
    ap.add_argument("--out", default="", help="also write the full report (markdown + PNG) here")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    if args.arms:
        if args.no_oracle:
            ap.error("--arms and --no-oracle together: name the arms with --arms alone")
        arms = tuple(a for a in ALL_ARMS if a in args.arms)  # the report's order
        if not args.no_write and not set(ARMS) <= set(arms):
            ap.error(
                f"--arms {' '.join(arms)} leaves out "
                f"{', '.join(a for a in ARMS if a not in arms)}: the e2e-trials section compares "
                "all three of the paper's arms; add --no-write to run a subset"
            )
    else:
        arms = ARMS if args.no_oracle else ALL_ARMS
    logging.disable(logging.ERROR)
    from visgrasp.pipeline import Pipeline

    load_avg = [os.getloadavg()[0]]
    t0 = time.perf_counter()
    pipe = Pipeline.default()  # loaded once for every seed
    load_s = time.perf_counter() - t0
    by_seed, wall = {}, {}
    for s in args.seed:
        ts = time.perf_counter()
        st = TrialSettings(
            protocol=args.protocol,
            seed=s,
            arms=arms,
            limit=args.limit,
            holdable_only=not args.any_fill,
        )
        by_seed[s] = run_trials(st, pipeline=pipe, progress=True)
        wall[s] = time.perf_counter() - ts
    load_avg.append(os.getloadavg()[0])
    summaries = {s: summarize(t, arms) for s, t in by_seed.items()}
    if args.out:
        write_report(Path(args.out), by_seed, args.protocol)
    n = len(by_seed[args.seed[0]])
    seeds = " ".join(map(str, args.seed))
    niceness = os.nice(0)
    cmd = (
        (f"nice -n {niceness} " if niceness else "")
        + "env PYTHONPATH=src .venv/bin/python benchmarks/e2e_trials.py "
        + f"--protocol {args.protocol} --seed {seeds}"
    )
    cmd += f" --limit {args.limit}" if args.limit else ""
    cmd += " --no-oracle" if args.no_oracle and not args.arms else ""
    cmd += f" --arms {' '.join(arms)}" if args.arms else ""
    any_fill = args.any_fill and args.protocol == "paper"
    cmd += " --any-fill" if any_fill else ""
    cli = f"visgrasp trials --protocol {args.protocol} --seed {seeds}"
    cli_arms = [a for a in arms if a != ORACLE_ARM]
    cli += "" if cli_arms == list(ARMS) else f" --arms {' '.join(cli_arms)}"
    cli += " --oracle-perception" if ORACLE_ARM in arms else ""
    cli += " --any-fill" if any_fill else ""
    agg = over_seeds(list(summaries.values()))
    tot = {
        a: (
            sum(summaries[s]["arms"][a]["successes"] for s in args.seed),
            sum(summaries[s]["arms"][a]["trials"] for s in args.seed),
        )
        for a in arms
    }
    pf = {a: sum(summaries[s]["arms"][a]["perception_failures"] for s in args.seed) for a in arms}
    if args.protocol == "paper":
        what = (
            "Per trial: one of the paper's 15 Table 3 objects (cycled, 64 trials), built to "
            "its Table 3 size by `visgrasp.sim.catalog.paper_instance` with a random fill "
            "level, "
        )
        what += (
            "kept as drawn even where no arm can hold the object (`--any-fill`: the draw before "
            "the holdable draw; section e2e-trials has the holdable one), "
            if any_fill
            else "redrawn (`visgrasp.sim.e2e_trials.holdable_fill`, at most "
            f"{MAX_FILL_REDRAWS} times) while at the true friction, failure force and lift no "
            "arm could hold the object: the paper's 64 trials were real lifts of objects its "
            "glove held, and a 19 x 11.5 cm ceramic cup full of water (~1.7 kg) is not one of "
            "them. The redraw looks only at the true object, never at perception, and is the "
            "same for every arm (`--any-fill` keeps the old draw: section e2e-trials-any-fill), "
        )
    else:
        what = (
            "Per trial: a random catalogue instance of a target category or an apple "
            "(`visgrasp.sim.catalog.random_instance`: random material, size, fill level), "
        )
    seed_list = ", ".join(map(str, args.seed))
    if args.protocol == "paper":
        physics = "; ".join(f"{k} -> {v}" for k, v in PAPER_PHYSICS.items()) + "."
    else:
        physics = (
            "none (random instances): the fingertip friction is the material's, "
            + ", ".join(f"{k} {v:.2f}" for k, v in MATERIAL_FRICTION.items())
            + " (+-15%)."
        )
    timing = (
        f"{stamp()} {n} trials per arm and seed, seeds {seed_list}, "
        f"{len(arms)} arms on the same trials. Wall time per seed (one render per trial, one "
        f"pipeline run per perception, {len(arms)} grasps): "
        + ", ".join(f"seed {s} {wall[s]:.0f} s" for s in args.seed)
        + f"; one pipeline for every seed (built in {load_s:.1f} s; its models load lazily, inside "
        f"the first seed's time). Run at nice {niceness} on a 2-core "
        f"machine (1-minute load average {load_avg[0]:.1f} at the start, "
        f"{load_avg[1]:.1f} at the end)."
    )
    totals = (
        "Totals over the seeds: "
        + "; ".join(
            f"{a} {tot[a][0]}/{tot[a][1]}" + (f" ({pf[a]} perception failures)" if pf[a] else "")
            for a in arms
        )
        + ". Success, mean (std) over seeds: "
        + ", ".join(
            f"{a} {agg[a]['success_rate_mean']:.1%} ({agg[a]['success_rate_std']:.1%})"
            for a in arms
        )
        + ". The paper: 87.5% (56/64) vision + slip against 71.9% (46/64) slip only, on a "
        "real glove."
    )
    lines = [
        (
            f"## End-to-end grasp trials (`visgrasp trials --protocol {args.protocol}"
            + (" --any-fill`, the draw as it falls" if any_fill else "`")
            + "): rendered scenes, full pipeline, mock glove"
        ),
        "",
        timing,
        "",
        f"Command: `{cmd}` (the same figures: `{cli} --json`).",
        "",
        what + SCENE + physics,
        "",
        ARMS_TEXT,
        "",
        markdown_report(summaries, args.protocol),
        totals,
        "",
        (
            'The modelled-estimate section ("Grasp trials ... controller test") stays: it tests '
            "the controller with a modelled perception error, this one runs perception."
        ),
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        name = "e2e-trials" if args.protocol == "paper" else "e2e-trials-extended"
        write_section(name + ("-any-fill" if any_fill else ""), text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
