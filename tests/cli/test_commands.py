"""The cli/ package: one module per command, each registered, each light to import."""

from __future__ import annotations

import pkgutil

import visgrasp.cli as cli

COMMANDS = {
    "run": "run",
    "schema": "schema",
    "render": "render",
    "trials": "trials",
    "eval": "eval",
    "train": "train",
    "emulate": "emulate-glove",
    "grasp": "grasp",
}


def test_every_module_of_cli_is_a_registered_command():
    mods = {m.name for m in pkgutil.iter_modules(cli.__path__) if not m.name.startswith("_")}
    assert mods == set(COMMANDS)
    assert set(cli.COMMAND_MODULES) == {f"visgrasp.cli.{m}" for m in mods}


def test_the_parser_offers_every_command():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert list(sub.choices) == [COMMANDS[m.rsplit(".", 1)[1]] for m in cli.COMMAND_MODULES]
