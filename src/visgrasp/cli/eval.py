"""`visgrasp eval DIR`: run the pipeline over an FPV set and print the paper's measures.

Writes Markdown, JSON and PNG plots with `--out`; `--json` prints the measures as one JSON object.
"""

from __future__ import annotations


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "eval",
        help="score the pipeline on an FPV set (R_s, mAP@0.5, size/weight MAPE, latency)",
        description="Evaluate visgrasp on an FPV dataset folder (images + annotations.json).",
    )
    p.add_argument("dir", help="FPV set folder")
    p.add_argument(
        "--detector",
        choices=("oracle", "default"),
        default="default",
        help="oracle: ground-truth boxes (isolates sizing and weight); default: the COCO SSD detector",
    )
    p.add_argument(
        "--sizing",
        choices=("bbox", "mask"),
        default=None,
        help="bbox: the paper's box corners; mask: the mask (GrabCut without one), "
        "fitted in the world; default: the pipeline's own (sizing.method, mask)",
    )
    p.add_argument(
        "--material",
        choices=("auto", "given", "classifier"),
        default="auto",
        help="auto: the classifier if one is available, else the ground-truth material",
    )
    p.add_argument(
        "--score-threshold",
        type=float,
        default=None,
        help="detector score threshold (default: the config's, the paper's 0.75); the learned FPV "
        "head keeps its own detector.learned_threshold (set it in a config file)",
    )
    p.add_argument("--limit", type=int, default=None, help="only the first N images")
    p.add_argument("--json", action="store_true", help="print the measures as one JSON object")
    p.add_argument("--out", help="write report.md, report.json and PNG plots to this folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--export-coco",
        metavar="FILE",
        help="only write the set's boxes and masks as COCO JSON to FILE",
    )
    p.set_defaults(func=_cmd_eval)


def _cmd_eval(args) -> int:
    import json
    import sys

    from ..eval.dataset import load_dataset
    from ..eval.report import dumps_strict, summary_json, to_markdown, write_report
    from ..eval.runner import evaluate

    if args.limit is not None and args.limit < 1:
        from ..errors import ConfigError

        raise ConfigError(f"--limit must be at least 1, got {args.limit}")
    ds = load_dataset(args.dir)
    if args.export_coco:
        from pathlib import Path

        from ..eval.dataset import to_coco

        Path(args.export_coco).write_text(json.dumps(to_coco(ds)), encoding="utf-8")
        print(f"COCO annotations of {len(ds)} images written to {args.export_coco}")
        return 0
    report = evaluate(
        ds,
        args.detector,
        args.sizing,
        args.material,
        progress=not args.no_progress and sys.stderr.isatty(),
        limit=args.limit,
        score_threshold=args.score_threshold,
    )
    if args.out:
        write_report(report, args.out)
    if args.json:
        print(dumps_strict(summary_json(report)))
    else:
        print(to_markdown(report), end="")
        if args.out:
            print(f"report written to {args.out}")
    return 0
