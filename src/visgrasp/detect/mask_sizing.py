"""Deprecated: the old home of the mask method and the world fit, now detect/world_fit.py and
detect/sizing.py. Its names resolve there, with a DeprecationWarning naming the new home.
"""

from __future__ import annotations

from ._moved import forwarder

__getattr__ = forwarder(__name__, ("visgrasp.detect.world_fit", "visgrasp.detect.sizing"))
