"""`visgrasp train material DATA_DIR --out CKPT`: the material stage's command-line entry.
Importing this module is cheap (argparse only); torch loads when the command runs."""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError


def register(subparsers) -> None:
    """Add ``train`` (with its ``material`` subcommand) to the visgrasp command line."""
    train = subparsers.add_parser("train", help="train a model (material)",
                                  description="Train one of visgrasp's models.")
    sub = train.add_subparsers(dest="train_what", required=True, metavar="MODEL")
    p = sub.add_parser(
        "material", help="transfer-learn the material classifier on an ImageFolder tree",
        description=("Transfer-learn the material classifier. DATA_DIR holds train/ val/ test/ "
                     "folders of CLASS/ image folders, or CLASS/ folders directly (split at random)."))
    p.add_argument("data_dir", metavar="DATA_DIR")
    p.add_argument("--out", required=True, metavar="CKPT", help="checkpoint file to write (.pt)")
    p.add_argument("--backbone", default="efficientnet_lite0",
                   choices=["efficientnet_lite0", "resnet50", "tiny"])
    p.add_argument("--input-size", type=int, default=None, help="network input side, px")
    p.add_argument("--train-stages", type=int, default=1,
                   help="trailing backbone stages to train (0: head only, -1: all)")
    p.add_argument("--init", default="imagenet",
                   help="'imagenet', 'none', or a previous material checkpoint to transfer from")
    p.add_argument("--imagenet-weights", default=None,
                   help="torchvision resnet50 state dict (ResNet-50 ships no ImageNet weights offline)")
    p.add_argument("--classes", default=None, help="comma-separated class order (default: folder names)")
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--patience", type=int, default=10, help="early stop after N epochs without val-loss gain")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--lr-backbone", type=float, default=3e-4)
    p.add_argument("--views", type=int, default=2, help="augmented views cached per training image")
    p.add_argument("--val-fraction", type=float, default=0.15)
    p.add_argument("--test-fraction", type=float, default=0.15)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--full-precision", action="store_true", help="store float32 instead of float16")
    p.add_argument("--data-description", default="", help="recorded in the checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress bar or per-epoch lines")
    p.set_defaults(func=_cmd_train_material)


def _cmd_train_material(args) -> int:
    for name in ("epochs", "patience", "batch_size", "views"):
        if getattr(args, name) < 1:
            raise ConfigError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if not 0 <= args.val_fraction < 1 or not 0 <= args.test_fraction < 1:
        raise ConfigError("--val-fraction and --test-fraction must be in [0, 1)")
    from .train import TrainConfig, train

    cfg = TrainConfig(
        backbone=args.backbone, input_size=args.input_size, train_stages=args.train_stages,
        init=args.init, imagenet_weights=args.imagenet_weights,
        classes=[c.strip() for c in args.classes.split(",")] if args.classes else None,
        epochs=args.epochs, patience=args.patience, batch_size=args.batch_size, lr=args.lr,
        lr_backbone=args.lr_backbone, views=args.views, val_fraction=args.val_fraction,
        test_fraction=args.test_fraction, seed=args.seed, threads=args.threads,
        half=not args.full_precision, data_description=args.data_description,
        progress=not args.quiet)
    if cfg.init not in ("imagenet", "none") and not Path(cfg.init).is_file():
        raise ConfigError(f"--init must be 'imagenet', 'none' or an existing checkpoint, got '{cfg.init}'")
    res = train(args.data_dir, args.out, cfg)
    split = "test" if "test" in res else "val"
    print(f"{split} accuracy {res[split]['accuracy']:.3f} on {res[split]['n']} images; temperature "
          f"{res['temperature']:.3f}; checkpoint {res['checkpoint']} sha256 {res['sha256']}")
    return 0
