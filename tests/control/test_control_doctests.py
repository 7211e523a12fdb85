"""Run the `>>>` examples of the control modules (pytest collects only tests/ by default)."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = [
    "visgrasp.control.mock",
    "visgrasp.control.controller",
    "visgrasp.control.protocol",
    "visgrasp.sim.trials",
]


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    try:
        mod = importlib.import_module(name)
    except ModuleNotFoundError:
        pytest.skip(f"{name} not written yet")
    result = doctest.testmod(mod, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
