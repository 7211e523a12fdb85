"""The `visgrasp` command line: `run`, `schema`, and the subcommands other folders register.

Every failure the user can cause ends as one line on stderr and a non-zero exit code; a traceback
is printed only with `--debug`.
"""

from __future__ import annotations

import argparse
import importlib
import itertools
import json
import sys
from pathlib import Path

from .errors import VisgraspError

# Modules that add subcommands: each has `register(subparsers)`; a missing one is skipped so that
# the command line works with only some extras installed.
COMMAND_MODULES = (
    "visgrasp.sim.commands",
    "visgrasp.sim.e2e_trials",  # `trials`: end-to-end grasp trials (issue 13)
    "visgrasp.eval.commands",
    "visgrasp.material.commands",
    "visgrasp.control.commands",
    "visgrasp.grasp_command",
)


def _add_run(sub) -> None:
    p = sub.add_parser("run", help="image (+ IMU) -> grasp plan", description="Run the pipeline on one image.")
    p.add_argument("image", help="path to a first-person image (JPEG/PNG); with --stream a video file or a camera index")
    p.add_argument("--imu", help="JSON file with an ImuReading (roll_deg, pitch_deg, yaw_deg, ...)")
    p.add_argument("--material", help="surface material of the target, skipping the classifier")
    p.add_argument("--config", help="pipeline configuration (.toml or .json)")
    p.add_argument("--calibration", help="camera calibration (.json, .yml, .xml)")
    p.add_argument("--json", action="store_true", help="print the GraspResult as JSON")
    p.add_argument("--overlay", help="write an annotated overlay PNG here")
    p.add_argument("--stream", action="store_true",
                   help="video mode: IMAGE is a video file or a camera device index (0, 1, ...); one record per frame")
    p.add_argument("--jsonl", action="store_true", help="with --stream: print one JSON line (a StreamFrame) per frame")
    p.add_argument("--detect-every", type=int, default=15, metavar="N",
                   help="with --stream: rerun the full pipeline at least every N frames (0: only on scene change)")
    p.add_argument("--background-detect", action="store_true",
                   help="with --stream: periodic full detections run beside the tracking instead of pausing it")
    p.set_defaults(func=_cmd_run)


def _load_config(args):
    from .config import PipelineConfig

    cfg = PipelineConfig.load(args.config) if getattr(args, "config", None) else PipelineConfig()
    if getattr(args, "calibration", None):
        from .camera import Camera

        Camera.load(args.calibration)  # the file's own errors, named, before anything runs
        cfg.camera.calibration_file = Path(args.calibration)
    return cfg


def load_imu(path: str | None):
    """Read an ImuReading from a JSON file (None -> None); errors name the file."""
    from .records import ImuReading

    return None if path is None else ImuReading.from_file(path)


def check_image_output(path: str, option: str = "--overlay") -> None:
    """Refuse an output image path OpenCV cannot write, before any work is done."""
    import cv2

    from .errors import InputError

    p = Path(path)
    if not p.suffix:
        raise InputError(f"{option} {path}: give a file name with an image extension such as .png or .jpg")
    try:
        ok = cv2.haveImageWriter(str(p))
    except cv2.error:
        ok = False
    if not ok:
        raise InputError(f"{option} {path}: OpenCV cannot write '{p.suffix}' images; use .png or .jpg")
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
    from .pipeline import Pipeline

    if args.jsonl:
        raise VisgraspError("--jsonl is for --stream (one line per frame); use --json for one image")
    if args.overlay:
        check_image_output(args.overlay)
    imu = load_imu(args.imu)  # every input checked before the models load
    # no material classifier when the material is given; the models load in threads beside the
    # marker search and the sizing (docs/benchmarks.md, cold start)
    pipe = Pipeline(_load_config(args), load_default_material_classifier=args.material is None,
                    load_in_background=True)
    result = pipe.run(args.image, imu, material=args.material)
    if args.overlay:
        from .viz import write_overlay

        write_overlay(args.image, result, args.overlay, camera=pipe.camera.scaled_to(*result.image_size))
    if args.json:
        print(result.to_json())
    else:
        from .viz import summary

        print(summary(result))
        if args.overlay:
            print(f"overlay written to {args.overlay}")
    return 0


def _cmd_stream(args) -> int:
    from .pipeline import Pipeline
    from .stream import StreamOptions, video_frames

    if args.overlay:
        raise VisgraspError("--overlay writes one image; it cannot be used with --stream")
    opts = StreamOptions(detect_every=args.detect_every, background_detection=args.background_detect)
    imu = load_imu(args.imu)
    frames = video_frames(args.image)
    end = object()
    first = next(frames, end)  # the source is opened before the models load: a bad one fails fast
    if first is end:
        raise VisgraspError(f"{args.image}: the video has no frames")
    pipe = Pipeline(_load_config(args), load_default_material_classifier=args.material is None,
                    load_in_background=True)
    for rec in pipe.stream(itertools.chain([first], frames), itertools.repeat(imu), options=opts,
                           material=args.material):
        if args.jsonl:
            print(rec.to_json(indent=None), flush=True)
        else:
            plan = rec.plan
            forces = f"{sum(plan.finger_forces_n.values()):.2f} N" if plan is not None else "no plan"
            age = f" (age {rec.plan_age_frames} frames)" if rec.plan_age_frames else ""
            note = f": {rec.message}" if rec.message else ""
            print(f"frame {rec.index}: {rec.status} {rec.mode} target {rec.track_id} {forces}{age}{note}", flush=True)
    return 0


def _add_schema(sub) -> None:
    p = sub.add_parser("schema", help="print the JSON schema of a record (default GraspResult)")
    p.add_argument("record", nargs="?", default="GraspResult")
    p.set_defaults(func=_cmd_schema)


def _cmd_schema(args) -> int:
    from .records import RECORD_TYPES
    from .stream import StreamFrame

    types = {**RECORD_TYPES, "StreamFrame": StreamFrame}  # the video mode's line (above the records)
    if args.record not in types:
        raise VisgraspError(f"unknown record '{args.record}'; choose from {sorted(types)}")
    print(json.dumps(types[args.record].model_json_schema(), indent=2))
    return 0


CORE_COMMANDS = ("run", "schema")  # defined here; the others come from COMMAND_MODULES


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with `command` one of CORE_COMMANDS, only the core ones (the other
    folders' command modules import the simulator and the glove controller: work a cold
    `visgrasp run` does not need)."""
    parser = argparse.ArgumentParser(prog="visgrasp", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.add_argument("--version", action="version", version=f"visgrasp {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_run(sub)
    _add_schema(sub)
    for name in () if command in CORE_COMMANDS else COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and name.startswith(exc.name):
                continue  # that folder has no commands (yet)
            raise
        mod.register(sub)
    return parser


def _version() -> str:
    from . import __version__

    return __version__


def _command_word(argv: list[str]) -> str | None:
    """The subcommand named on the command line (the first word that is not an option)."""
    return next((a for a in argv if not a.startswith("-")), None)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser(_command_word(sys.argv[1:] if argv is None else argv))
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except VisgraspError as exc:
        if args.debug:
            raise
        # one line whatever the message holds (some come from OpenCV with newlines in them)
        print("visgrasp: error: " + " ".join(str(exc).split()), file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("visgrasp: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and the like: not an error
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as exc:  # a bug, not a bad input: still one line (the tests fail on this text)
        if args.debug:
            raise
        first = (str(exc).strip().splitlines() or [""])[0][:200]
        print(f"visgrasp: internal error: {type(exc).__name__}: {first} (rerun with --debug for the traceback)",
              file=sys.stderr)
        return 3


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
