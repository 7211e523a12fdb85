"""Deprecated: the old home of the mask method and the world fit, now detect/world_fit.py and
detect/sizing.py. Its names resolve there, with a DeprecationWarning naming the new home.
"""

from __future__ import annotations

import importlib
import warnings

_HOMES = ("visgrasp.detect.world_fit", "visgrasp.detect.sizing")


def __getattr__(name: str):
    if not name.startswith("__"):
        for home in _HOMES:
            module = importlib.import_module(home)
            if hasattr(module, name):
                warnings.warn(
                    f"{__name__} is deprecated: import {name} from {home}",
                    DeprecationWarning,
                    stacklevel=2,
                )
                return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
