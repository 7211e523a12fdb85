"""`visgrasp trials`: end-to-end grasp trials (render, the default pipeline, the mock glove) for the
paper's protocol or the extended one, one or more seeds; the work is `visgrasp.sim.e2e_trials`.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import ConfigError
from ..sim.e2e_trials import (
    ALL_ARMS,
    ARMS,
    ORACLE_ARM,
    PROTOCOLS,
    TrialSettings,
    markdown_report,
    over_seeds,
    run_trials,
    summarize,
    write_report,
)


def register(sub) -> None:
    p = sub.add_parser(
        "trials",
        help="end-to-end grasp trials: render, pipeline, mock glove",
        description="Render FPV scenes, run the default pipeline, grasp on the mock glove's "
        "physics.",
    )
    p.add_argument("--protocol", choices=PROTOCOLS, default="paper")
    p.add_argument(
        "--seed", type=int, nargs="+", default=[0], help="one or more seeds (mean (std) over seeds)"
    )
    p.add_argument(
        "--arms", nargs="+", default=list(ARMS), help=f"arms to run, from {', '.join(ALL_ARMS)}"
    )
    p.add_argument(
        "--oracle-perception",
        action="store_true",
        help=f"add the '{ORACLE_ARM}' arm: true detections and marker pose, the rest of the "
        "pipeline real (separates the detector from everything after it)",
    )
    p.add_argument("--limit", type=int, help="run only the first N trials of the protocol")
    p.add_argument(
        "--any-fill",
        action="store_true",
        help="paper protocol: keep each container's fill level as drawn, even where no arm "
        "could hold the object (default: redraw it until the glove can)",
    )
    p.add_argument(
        "--scale", type=float, default=1.0, help="render resolution as a fraction of 1280x720"
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--out", help="write report.md, PNG plots, trials.json and summary.json here")
    p.set_defaults(func=cmd_trials)


def cmd_trials(args) -> int:
    if args.oracle_perception and ORACLE_ARM not in args.arms:
        args.arms = [*args.arms, ORACLE_ARM]
    for a in args.arms:
        if a not in ALL_ARMS:
            raise ConfigError(f"unknown arm '{a}'; choose from {list(ALL_ARMS)}")
    if args.limit is not None and args.limit < 1:  # checked before the models load
        raise ConfigError(f"--limit must be >= 1, got {args.limit}")
    if not 0.1 <= args.scale <= 2.0:
        raise ConfigError(f"--scale must be in [0.1, 2], got {args.scale}")
    pipeline = None
    if any(a != "slip_only" for a in args.arms):
        from ..pipeline import Pipeline

        pipeline = Pipeline.default()
    by_seed = {}
    for s in args.seed:
        st = TrialSettings(
            protocol=args.protocol,
            seed=s,
            arms=tuple(args.arms),
            limit=args.limit,
            scale=args.scale,
            holdable_only=not args.any_fill,
        )
        by_seed[s] = run_trials(st, pipeline=pipeline, progress=True)
    summaries = {s: summarize(t, tuple(args.arms)) for s, t in by_seed.items()}
    if args.out:
        path = write_report(Path(args.out), by_seed, args.protocol)
    if args.json:
        first = summaries[args.seed[0]]
        obj = {"protocol": args.protocol, "seeds": list(args.seed), **first}
        if len(args.seed) > 1:
            obj["per_seed"] = {str(s): v for s, v in summaries.items()}
            obj["over_seeds"] = over_seeds(list(summaries.values()))
        print(json.dumps(obj, indent=1))
    else:
        print(markdown_report(summaries, args.protocol))
        if args.out:
            print(f"report written to {path}")
    return 0
