"""The coarse-to-fine marker search (downscaled frame, then a full-resolution region) finds the
same marker pose as the full-frame search on every image of the committed FPV set (to within
5e-3 px: ArUco returns float32 corners, whose rounding differs where the coordinates are smaller)."""

from __future__ import annotations

import numpy as np
import pytest

from visgrasp.detect.detector import GivenBoxesDetector
from visgrasp.errors import MarkerError, NoMarkerError
from visgrasp.pipeline import Pipeline


def _marker(pipe, img, cam, scale):
    pipe.marker_coarse_scale = scale
    try:
        return pipe._detect_marker(img, None, cam)
    except MarkerError as exc:
        return type(exc).__name__, str(exc)


def _same(a, b) -> bool:
    if isinstance(a, tuple) or isinstance(b, tuple):
        return a == b
    num = (
        "corners_px",
        "center_px",
        "rvec",
        "tvec_cm",
        "reprojection_error_px",
        "tilt_deg",
        "alternative_rvec",
        "alternative_tvec_cm",
        "alternative_reprojection_error_px",
    )
    for name in num:
        x, y = getattr(a, name), getattr(b, name)
        if (x is None) != (y is None) or (
            x is not None
            and not np.allclose(x, y, rtol=0, atol=5e-3 if name == "corners_px" else 1e-3)
        ):
            return False
    return all(getattr(a, n) == getattr(b, n) for n in type(a).model_fields if n not in num)


def test_coarse_to_fine_marker_equals_full_frame_search(fpv_set):
    pipe = Pipeline(detector=GivenBoxesDetector([]), load_default_material_classifier=False)
    cam, found = fpv_set.camera, 0
    for ann in fpv_set:
        img = fpv_set.load_image(ann)
        full = _marker(pipe, img, cam, None)
        assert _same(_marker(pipe, img, cam, 0.5), full), ann.file
        found += not isinstance(full, tuple)
    assert found >= 25


def test_a_region_without_the_marker_falls_back_to_the_full_frame(fpv_set):
    pipe = Pipeline(detector=GivenBoxesDetector([]), load_default_material_classifier=False)
    img, cam = fpv_set.load_image(0), fpv_set.camera
    full = pipe.marker_detector.detect_marker(img, camera=cam)
    assert _same(pipe._detect_marker(img, None, cam, roi=(0, 0, 40, 40)), full)
    with pytest.raises(NoMarkerError):
        pipe.marker_detector.detect_marker(img, camera=cam, roi_xyxy=(0, 0, 40, 40))
    c = np.asarray(full.corners_px)
    x0, y0 = (c.min(0) - 60).astype(int)
    x1, y1 = (c.max(0) + 60).astype(int)
    md = pipe.marker_detector
    assert _same(md.detect_marker(img, camera=cam, roi_xyxy=(x0, y0, x1, y1)), full)
