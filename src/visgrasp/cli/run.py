"""`visgrasp run IMAGE`: one image (or, with --stream, a video) through the pipeline, printed as a
summary or as the GraspResult's JSON; `load_imu` and `check_image_output` serve the other commands.
"""

from __future__ import annotations

import itertools
from pathlib import Path

from ..errors import VisgraspError


def register(sub) -> None:
    _add_run(sub)


def _add_run(sub) -> None:
    p = sub.add_parser(
        "run", help="image (+ IMU) -> grasp plan", description="Run the pipeline on one image."
    )
    p.add_argument(
        "image",
        help="path to a first-person image (JPEG/PNG); with --stream a video file or a camera index",
    )
    p.add_argument(
        "--imu",
        help="JSON file with an ImuReading (roll_deg, pitch_deg, yaw_deg, ...) "
        'or a raw window ({"samples": [{timestamp_s, accel_mps2, gyro_rps, mag_ut}, '
        "...]}, fused by the EKF)",
    )
    p.add_argument(
        "--imu-calibration",
        help="with a raw --imu window: the IMU calibration JSON (ImuCalibration)",
    )
    p.add_argument("--material", help="surface material of the target, skipping the classifier")
    p.add_argument("--config", help="pipeline configuration (.toml or .json)")
    p.add_argument("--calibration", help="camera calibration (.json, .yml, .xml)")
    p.add_argument("--json", action="store_true", help="print the GraspResult as JSON")
    p.add_argument("--overlay", help="write an annotated overlay PNG here")
    p.add_argument(
        "--stream",
        action="store_true",
        help="video mode: IMAGE is a video file or a camera device index (0, 1, ...); one record per frame",
    )
    p.add_argument(
        "--jsonl",
        action="store_true",
        help="with --stream: print one JSON line (a StreamFrame) per frame",
    )
    p.add_argument(
        "--detect-every",
        type=int,
        default=15,
        metavar="N",
        help="with --stream: rerun the full pipeline at least every N frames (0: only on scene change)",
    )
    p.add_argument(
        "--background-detect",
        action="store_true",
        help="with --stream: periodic full detections run beside the tracking instead of pausing it",
    )
    p.set_defaults(func=_cmd_run)


def _load_config(args):
    from ..config import PipelineConfig

    cfg = PipelineConfig.load(args.config) if getattr(args, "config", None) else PipelineConfig()
    if getattr(args, "calibration", None):
        from ..camera import Camera

        Camera.load(args.calibration)  # the file's own errors, named, before anything runs
        cfg.camera.calibration_file = Path(args.calibration)
    return cfg


def load_imu(path: str | None, calibration: str | None = None):
    """Read an ImuReading from a JSON file (None -> None), or a raw window (an object with
    "samples") fused into one orientation with the calibration file if given; every error is one
    ImuError line naming the file and the field."""
    import json

    from ..errors import ImuError
    from ..records import ImuCalibration, ImuReading, ImuWindow

    cal = None if calibration is None else ImuCalibration.from_file(calibration)
    if path is None:
        if cal is not None:
            raise ImuError("--imu-calibration calibrates a raw --imu window; give --imu as well")
        return None
    p = Path(path)
    if not p.is_file():
        raise ImuError(f"IMU file not found: {p}")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ImuError(f"IMU file {p} is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise ImuError(f"IMU file {p}: Invalid JSON ({exc.msg} at line {exc.lineno})") from None
    if not (isinstance(data, dict) and "samples" in data):
        if cal is not None:
            raise ImuError(
                f"IMU file {p} holds an orientation, not a raw window: "
                "--imu-calibration does not apply"
            )
        return ImuReading.from_file(p)
    try:
        window = ImuWindow.parse(data)
    except ImuError as exc:
        raise ImuError(f"IMU file {p}: {str(exc).removeprefix('IMU window: ')}") from None
    from ..physics.imu import orientation_from_window

    try:
        return orientation_from_window(window, cal)
    except ImuError as exc:
        raise ImuError(f"IMU file {p}: {exc}") from None


def check_image_output(path: str, option: str = "--overlay") -> None:
    """Refuse an output image path OpenCV cannot write, before any work is done."""
    import cv2

    from ..errors import InputError

    p = Path(path)
    if not p.suffix:
        raise InputError(
            f"{option} {path}: give a file name with an image extension such as .png or .jpg"
        )
    try:
        ok = cv2.haveImageWriter(str(p))
    except cv2.error:
        ok = False
    if not ok:
        raise InputError(
            f"{option} {path}: OpenCV cannot write '{p.suffix}' images; use .png or .jpg"
        )
    if p.is_dir():
        raise InputError(f"{option} {path} is a folder; give a file name")


def _cmd_run(args) -> int:
    if args.stream:
        return _cmd_stream(args)
    import gc

    # A one-shot run makes about a million objects while it imports and loads, and the cyclic
    # collector's passes over them free nothing (docs/benchmarks.md's cold start has a row with
    # the collector left on).
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        return _run_image(args)
    finally:
        if was_enabled:
            gc.enable()


def _run_image(args) -> int:
    from ..pipeline import Pipeline

    if args.jsonl:
        raise VisgraspError(
            "--jsonl is for --stream (one line per frame); use --json for one image"
        )
    if args.overlay:
        check_image_output(args.overlay)
    imu = load_imu(args.imu, args.imu_calibration)  # every input checked before the models load
    # no material classifier when the material is given; the models load in threads beside the
    # marker search and the sizing (docs/benchmarks.md, cold start)
    pipe = Pipeline(
        _load_config(args),
        load_default_material_classifier=args.material is None,
        load_in_background=True,
    )
    result = pipe.run(args.image, imu, material=args.material)
    if args.overlay:
        from ..viz import write_overlay

        write_overlay(
            args.image, result, args.overlay, camera=pipe.camera.scaled_to(*result.image_size)
        )
    if args.json:
        print(result.to_json())
    else:
        from ..viz import summary

        print(summary(result))
        if args.overlay:
            print(f"overlay written to {args.overlay}")
    return 0


def _cmd_stream(args) -> int:
    from ..pipeline import Pipeline
    from ..stream import StreamOptions, video_frames

    if args.overlay:
        raise VisgraspError("--overlay writes one image; it cannot be used with --stream")
    opts = StreamOptions(
        detect_every=args.detect_every, background_detection=args.background_detect
    )
    imu = load_imu(args.imu, args.imu_calibration)
    frames = video_frames(args.image)
    end = object()
    first = next(frames, end)  # the source is opened before the models load: a bad one fails fast
    if first is end:
        raise VisgraspError(f"{args.image}: the video has no frames")
    pipe = Pipeline(
        _load_config(args),
        load_default_material_classifier=args.material is None,
        load_in_background=True,
    )
    for rec in pipe.stream(
        itertools.chain([first], frames),
        itertools.repeat(imu),
        options=opts,
        material=args.material,
    ):
        if args.jsonl:
            print(rec.to_json(indent=None), flush=True)
        else:
            plan = rec.plan
            forces = (
                f"{sum(plan.finger_forces_n.values()):.2f} N" if plan is not None else "no plan"
            )
            age = f" (age {rec.plan_age_frames} frames)" if rec.plan_age_frames else ""
            note = f": {rec.message}" if rec.message else ""
            print(
                f"frame {rec.index}: {rec.status} {rec.mode} target {rec.track_id} {forces}{age}{note}",
                flush=True,
            )
    return 0
