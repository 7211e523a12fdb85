"""Deprecated: the old home of the marker and sizing code, split by issue 11 into detect/marker.py,
detect/sizing.py and camera.py. Its names resolve there, with a DeprecationWarning naming the home.
"""

from __future__ import annotations

import importlib
import warnings

_HOMES = ("visgrasp.detect.marker", "visgrasp.detect.sizing", "visgrasp.camera")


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
