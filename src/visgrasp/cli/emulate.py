"""`visgrasp emulate-glove`: the glove emulator as a subcommand of the visgrasp CLI.

Registered by visgrasp.cli; importing this module stays light (no pyserial, no emulator loop).
"""

from __future__ import annotations


def register(subparsers) -> None:
    from ..control import emulator

    p = subparsers.add_parser(
        "emulate-glove",
        help="emulate the glove firmware on a pty or a 127.0.0.1 socket",
        description="Speak the firmware side of docs/protocol.md on a pseudo-terminal (its path is "
        "printed as 'PTY /dev/pts/N') or on 127.0.0.1 ('TCP 127.0.0.1:PORT'), backed by the mock physics.",
    )
    emulator.add_arguments(p)
    p.set_defaults(func=_cmd_emulate)


def _cmd_emulate(args) -> int:
    from ..control import emulator

    return emulator.run(args)
