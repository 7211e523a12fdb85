"""Deprecated: the old home of the marker and sizing code, split by issue 11 into detect/marker.py,
detect/sizing.py and camera.py. Its names resolve there, with a DeprecationWarning naming the home.
"""

from __future__ import annotations

from ._moved import forwarder

__getattr__ = forwarder(
    __name__, ("visgrasp.detect.marker", "visgrasp.detect.sizing", "visgrasp.camera")
)
