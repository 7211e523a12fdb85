"""The module-level `__getattr__` of an old module whose names moved: each resolves in its new
home, with a DeprecationWarning naming it (detect/aruco.py, detect/mask_sizing.py)."""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable
from typing import Any


def forwarder(old: str, homes: tuple[str, ...]) -> Callable[[str], Any]:
    """A `__getattr__` for module ``old`` that finds a name in the first of ``homes`` holding it."""

    def __getattr__(name: str) -> Any:
        if not name.startswith("__"):
            for home in homes:
                module = importlib.import_module(home)
                if hasattr(module, name):
                    warnings.warn(
                        f"{old} is deprecated: import {name} from {home}",
                        DeprecationWarning,
                        stacklevel=2,
                    )
                    return getattr(module, name)
        raise AttributeError(f"module {old!r} has no attribute {name!r}")

    return __getattr__
