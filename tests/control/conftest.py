"""Fixtures of the control tests: the glove emulator as a real separate process (pty or TCP)."""

from __future__ import annotations

import pytest

from visgrasp.control.emulator import EmulatorProcess


@pytest.fixture
def emulator():
    """`emulator(*args)` starts one emulator process; all are killed after the test."""
    started: list[EmulatorProcess] = []

    def start(*args: str, **kw) -> EmulatorProcess:
        e = EmulatorProcess(*args, **kw)
        started.append(e)
        return e

    yield start
    for e in started:
        e.kill()
