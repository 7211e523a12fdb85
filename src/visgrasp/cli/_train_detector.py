"""`visgrasp train detector SET_DIR ... --val VAL_DIR --out HEAD.pt`: the learned FPV detector's
head from rendered FPV sets. Importing this module is cheap (argparse only); torch loads on run."""

from __future__ import annotations

_DEFAULT = "default: the shipped head's (visgrasp.eval.detector_train.DetectorTrainConfig)"
_FIELDS = ("epochs", "batch", "lr", "width", "schedule", "views", "init", "seed", "threads")


def register_detector(sub) -> None:
    """Add the ``detector`` subcommand under ``visgrasp train``."""
    p = sub.add_parser(
        "detector",
        help="train the learned FPV detector's head on rendered FPV sets",
        description=(
            "Train the learned FPV detector's head (docs/detectors.md) on FPV set folders "
            "(annotations.json beside the images, e.g. from `visgrasp render`): frozen "
            "EfficientNet-Lite0 features of several views per frame, the CenterNet-style head, "
            "then Platt calibration of its scores on the --val sets. weights/README.md has the "
            "command that made the shipped head."
        ),
    )
    p.add_argument("sets", nargs="+", metavar="SET_DIR", help="training FPV set folders")
    p.add_argument("--val", nargs="+", required=True, metavar="VAL_DIR", help="validation sets")
    p.add_argument("--out", required=True, help="the head checkpoint to write (.pt)")
    p.add_argument("--epochs", type=int, default=None, help=_DEFAULT)
    p.add_argument("--batch", type=int, default=None, help=_DEFAULT)
    p.add_argument("--lr", type=float, default=None, help=_DEFAULT)
    p.add_argument("--width", type=int, default=None, help="channels of the head's layers")
    p.add_argument("--schedule", default=None, choices=("cosine", "onecycle"), help=_DEFAULT)
    p.add_argument("--views", type=int, default=None, help="views cached per frame")
    p.add_argument(
        "--no-full-view", action="store_true", help="no whole-frame view (the ROI views only)"
    )
    p.add_argument("--init", default=None, help="start from this head checkpoint")
    p.add_argument("--cache-dir", default=None, help="keep the trunk's features here, reuse them")
    p.add_argument("--seed", type=int, default=None, help=_DEFAULT)
    p.add_argument("--threads", type=int, default=None, help=_DEFAULT)
    p.add_argument("--quiet", action="store_true", help="no progress bar or per-epoch lines")
    p.set_defaults(func=_cmd_train_detector)


def _cmd_train_detector(args) -> int:
    from ..eval.detector_train import DetectorTrainConfig, train_detector

    given = {k: getattr(args, k) for k in _FIELDS if getattr(args, k) is not None}
    if args.no_full_view:
        given["full_view"] = False
    cfg = DetectorTrainConfig(progress=not args.quiet, **given)
    meta = train_detector(args.sets, args.val, args.out, cfg, cache_dir=args.cache_dir)
    print(
        f"validation views {meta['n_val_views']}: recall {meta['val_recall@cal0.75']:.3f} / "
        f"precision {meta['val_precision@cal0.75']:.3f} at calibrated score 0.75 (marker ROI "
        f"views: {meta['val_roi_recall@cal0.75']:.3f} / {meta['val_roi_precision@cal0.75']:.3f}); "
        f"head {args.out}"
    )
    return 0
