"""`visgrasp train material DATA_DIR --out CKPT`: the material stage's command-line entry.
Importing this module is cheap (argparse only); torch loads when the command runs."""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError


def register(subparsers) -> None:
    """Add ``train`` (with its ``material`` subcommand) to the visgrasp command line."""
    train = subparsers.add_parser(
        "train",
        help="train a model (material, detector)",
        description="Train one of visgrasp's models.",
    )
    sub = train.add_subparsers(dest="train_what", required=True, metavar="MODEL")
    p = sub.add_parser(
        "material",
        help="transfer-learn the material classifier on an ImageFolder tree",
        description=(
            "Transfer-learn the material classifier. DATA_DIR holds train/ val/ test/ "
            "folders of CLASS/ image folders, or CLASS/ folders of photos directly (split "
            "deterministically by file-name source and object group; see docs/material.md). "
            "--synthetic adds the train split of a generated material set."
        ),
    )
    p.add_argument("data_dir", metavar="DATA_DIR")
    p.add_argument("--out", required=True, metavar="CKPT", help="checkpoint file to write (.pt)")
    p.add_argument(
        "--backbone",
        default="efficientnet_lite0",
        choices=["efficientnet_lite0", "mobilenet_v2", "resnet50", "tiny"],
    )
    p.add_argument("--input-size", type=int, default=None, help="network input side, px")
    p.add_argument(
        "--train-stages",
        type=int,
        default=1,
        help="trailing backbone stages to train (0: head only, -1: all)",
    )
    p.add_argument(
        "--init",
        default="imagenet",
        help="'imagenet', 'none', or a previous material checkpoint to transfer from",
    )
    p.add_argument(
        "--imagenet-weights",
        default=None,
        help="torchvision resnet50 state dict (ResNet-50 ships no ImageNet weights offline)",
    )
    p.add_argument(
        "--classes", default=None, help="comma-separated class order (default: folder names)"
    )
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument(
        "--patience", type=int, default=10, help="early stop after N epochs without val-loss gain"
    )
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--lr-backbone", type=float, default=3e-4)
    p.add_argument(
        "--label-smoothing", type=float, default=0.0, help="training-target smoothing in [0, 1)"
    )
    p.add_argument(
        "--mixup",
        type=float,
        default=0.0,
        metavar="ALPHA",
        help="mixup of cached features, Beta(ALPHA, ALPHA); 0 = off",
    )
    p.add_argument(
        "--epoch-views",
        type=int,
        default=None,
        help="training views drawn per epoch (default: as many as are cached)",
    )
    p.add_argument("--views", type=int, default=2, help="augmented views cached per training image")
    p.add_argument(
        "--max-views",
        type=int,
        default=None,
        help="scarce classes get up to this many views per image (default: --views)",
    )
    p.add_argument(
        "--class-views",
        action="append",
        default=[],
        metavar="CLASS=N",
        help="augmented views per training image of CLASS, overriding --views/--max-views "
        "(repeatable)",
    )
    p.add_argument(
        "--glare",
        type=float,
        default=0.2,
        help="probability of a specular highlight in each augmented view",
    )
    p.add_argument(
        "--freeze-bn",
        action="store_true",
        help="keep the batch-norm statistics of the trained stages (their scale and shift learn)",
    )
    p.add_argument(
        "--average-with",
        action="append",
        default=[],
        metavar="CKPT",
        help="average the trained tail's weights with this checkpoint's (same backbone, classes "
        "and trained stages; a 'model soup'), before calibrating on val (repeatable)",
    )
    p.add_argument(
        "--synthetic",
        action="append",
        default=[],
        metavar="SET_DIR",
        help="a `python -m visgrasp.sim.material_set` folder: its train split joins training, "
        "its val split is reported (repeatable)",
    )
    p.add_argument(
        "--synthetic-views", type=int, default=1, help="augmented views per synthetic image"
    )
    p.add_argument(
        "--real-share",
        type=float,
        default=0.5,
        help="within a class, sampling share of DATA_DIR images against synthetic ones",
    )
    p.add_argument(
        "--no-balance", action="store_true", help="sample views uniformly, not class-balanced"
    )
    p.add_argument(
        "--cache-stages",
        type=int,
        default=0,
        help="trailing stages run per epoch even if frozen, so runs that train fewer share a cache",
    )
    p.add_argument(
        "--cache-dir", default=None, help="keep frozen-trunk features here and reuse them"
    )
    p.add_argument(
        "--skip-test",
        action="store_true",
        help="do not evaluate the test split (saves time; benchmarks/material.py measures it)",
    )
    p.add_argument(
        "--calibration",
        default="temperature",
        choices=["temperature", "vector", "auto"],
        help="fitted on the val split: one temperature, per-class vector scaling folded into "
        "the head, or whichever has the lower cross-validated val NLL",
    )
    p.add_argument("--val-fraction", type=float, default=0.15)
    p.add_argument("--test-fraction", type=float, default=0.2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--full-precision", action="store_true", help="store float32 instead of float16")
    p.add_argument("--data-description", default="", help="recorded in the checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress bar or per-epoch lines")
    p.set_defaults(func=_cmd_train_material)
    from ._train_detector import register_detector

    register_detector(sub)


def _cmd_train_material(args) -> int:
    for name in ("epochs", "patience", "batch_size", "views", "synthetic_views"):
        if getattr(args, name) < 1:
            raise ConfigError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if not 0 <= args.val_fraction < 1 or not 0 <= args.test_fraction < 1:
        raise ConfigError("--val-fraction and --test-fraction must be in [0, 1)")
    if not 0 <= args.label_smoothing < 1:
        raise ConfigError(f"--label-smoothing must be in [0, 1), got {args.label_smoothing}")
    if args.mixup < 0:
        raise ConfigError(f"--mixup must be >= 0, got {args.mixup}")
    if args.epoch_views is not None and args.epoch_views < 1:
        raise ConfigError(f"--epoch-views must be >= 1, got {args.epoch_views}")
    if not 0 <= args.real_share <= 1:
        raise ConfigError(f"--real-share must be in [0, 1], got {args.real_share}")
    if not 0 <= args.glare <= 1:
        raise ConfigError(f"--glare must be in [0, 1], got {args.glare}")
    class_views = {}
    for item in args.class_views:
        name, _, n = item.partition("=")
        if not name.strip() or not n.strip().isdigit() or int(n) < 1:
            raise ConfigError(f"--class-views takes CLASS=N with N >= 1, got '{item}'")
        class_views[name.strip()] = int(n)
    from ..material.train import TrainConfig, train

    cfg = TrainConfig(
        backbone=args.backbone,
        input_size=args.input_size,
        train_stages=args.train_stages,
        init=args.init,
        imagenet_weights=args.imagenet_weights,
        classes=[c.strip() for c in args.classes.split(",")] if args.classes else None,
        epochs=args.epochs,
        patience=args.patience,
        batch_size=args.batch_size,
        lr=args.lr,
        lr_backbone=args.lr_backbone,
        views=args.views,
        label_smoothing=args.label_smoothing,
        mixup=args.mixup,
        epoch_views=args.epoch_views,
        max_views=args.max_views if args.max_views is not None else args.views,
        class_views=class_views,
        glare=args.glare,
        freeze_bn=args.freeze_bn,
        average_with=list(args.average_with),
        synthetic=list(args.synthetic),
        synthetic_views=args.synthetic_views,
        real_share=args.real_share,
        balanced=not args.no_balance,
        skip_test=args.skip_test,
        cache_stages=args.cache_stages,
        cache_dir=args.cache_dir,
        val_fraction=args.val_fraction,
        test_fraction=args.test_fraction,
        seed=args.seed,
        threads=args.threads,
        half=not args.full_precision,
        data_description=args.data_description,
        calibration=args.calibration,
        progress=not args.quiet,
    )
    if cfg.init not in ("imagenet", "none") and not Path(cfg.init).is_file():
        raise ConfigError(
            f"--init must be 'imagenet', 'none' or an existing checkpoint, got '{cfg.init}'"
        )
    for ck in cfg.average_with:
        if not Path(ck).is_file():
            raise ConfigError(f"--average-with: no checkpoint file '{ck}'")
    res = train(args.data_dir, args.out, cfg)
    split = "test" if "test" in res else "val"
    print(
        f"{split} accuracy {res[split]['accuracy']:.3f} (mean per class "
        f"{res[split]['mean_class_accuracy']:.3f}) on {res[split]['n']} images; temperature "
        f"{res['temperature']:.3f}; checkpoint {res['checkpoint']} sha256 {res['sha256']}"
    )
    return 0
