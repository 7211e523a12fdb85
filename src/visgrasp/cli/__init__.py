"""The `visgrasp` command line: one module per command (`run`, `schema`, `grasp`, `train`, `eval`,
`render`, `trials`, `emulate-glove`), each with `register(subparsers)`, and `main`.

Every failure the user can cause ends as one line on stderr and a non-zero exit code; a traceback
is printed only with `--debug`. Top floor: nothing in visgrasp imports this package.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ..errors import VisgraspError
from .run import check_image_output, load_imu

__all__ = ["COMMAND_MODULES", "build_parser", "check_image_output", "load_imu", "main"]

# Each module adds its subcommand with `register(subparsers)`, in this order in `--help`. Importing
# one stays light (argparse and the core dependencies only): optional extras (torch, pybullet,
# pyserial, ...) load when a command runs, so every command is listed with only some installed.
COMMANDS = {
    "run": "visgrasp.cli.run",
    "schema": "visgrasp.cli.schema",
    "render": "visgrasp.cli.render",
    "trials": "visgrasp.cli.trials",  # end-to-end grasp trials (issue 13)
    "eval": "visgrasp.cli.eval",
    "train": "visgrasp.cli.train",
    "emulate-glove": "visgrasp.cli.emulate",
    "grasp": "visgrasp.cli.grasp",
}
COMMAND_MODULES = tuple(COMMANDS.values())


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with `command` one of COMMANDS, only that command's module is
    imported (importing all of them was a fifth of a cold `visgrasp run`)."""
    parser = argparse.ArgumentParser(prog="visgrasp", description="The `visgrasp` command line.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.add_argument("--version", action="version", version=f"visgrasp {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in (COMMANDS[command],) if command in COMMANDS else COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def _command_word(argv: list[str]) -> str | None:
    """The subcommand named on the command line (the first word that is not an option)."""
    return next((a for a in argv if not a.startswith("-")), None)


def _version() -> str:
    from .. import __version__

    return __version__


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
        print(
            f"visgrasp: internal error: {type(exc).__name__}: {first} "
            "(rerun with --debug for the traceback)",
            file=sys.stderr,
        )
        return 3
