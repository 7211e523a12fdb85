"""`visgrasp render OUT_DIR --n N --seed S`: render a synthetic FPV grasp set with exact ground truth.

Needs the `sim` extra (pybullet); the heavy imports happen inside the handler.
"""

from __future__ import annotations


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "render",
        help="render a synthetic FPV grasp set (needs visgrasp[sim])",
        description="Render first-person grasp scenes with pybullet into OUT_DIR (JPEG images + annotations.json).",
    )
    p.add_argument("out_dir", help="folder to write (created if missing)")
    p.add_argument("--n", type=int, default=30, help="number of images (default 30)")
    p.add_argument(
        "--seed", type=int, default=0, help="first scene seed; scene i uses seed+i (default 0)"
    )
    p.add_argument(
        "--tilt-max", type=float, default=0.0, help="an upright target's axis off world up, +-deg"
    )
    p.add_argument(
        "--depth-offset-max",
        type=float,
        default=5.0,
        help="target axis off the marker's range along the line of sight, +-cm",
    )
    p.add_argument(
        "--paper-fraction", type=float, default=0.3, help="share of targets built from Table 3"
    )
    p.add_argument("--jpeg-quality", type=int, default=90)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_render)


def _cmd_render(args) -> int:
    from pathlib import Path

    from pydantic import ValidationError

    from ..errors import ConfigError, from_validation
    from ..sim.render import SceneConfig, render_dataset

    out = Path(args.out_dir)
    if (out / "annotations.json").exists():
        raise ConfigError(
            f"{out} already holds an FPV set (annotations.json); choose an empty folder"
        )
    try:
        cfg = SceneConfig(
            target_tilt_deg=(-abs(args.tilt_max), abs(args.tilt_max)),
            target_depth_offset_cm=(-abs(args.depth_offset_max), abs(args.depth_offset_max)),
            paper_object_fraction=args.paper_fraction,
            jpeg_quality=args.jpeg_quality,
        )
    except ValidationError as exc:
        raise from_validation(exc, "render options", ConfigError) from None
    path = render_dataset(out, args.n, args.seed, cfg, progress=not args.no_progress)
    print(f"wrote {args.n} images and {path}")
    return 0
