"""detect/target.py: the marker-only filter and Eq. 4-5's choice, as functions of the config."""

from __future__ import annotations

import pytest

from visgrasp.config import ArucoConfig
from visgrasp.detect.sizing import ArucoSizer
from visgrasp.detect.target import (
    covers_marker_only,
    drop_marker_only,
    select_target,
    selection_distances,
)
from visgrasp.errors import NoTargetError
from visgrasp.records import Detection, MarkerPose

from helpers import square_marker

SIDE_PX = 40.0


def _marker(cx: float = 600.0, cy: float = 400.0) -> MarkerPose:
    return square_marker(
        cx, cy, SIDE_PX / 2, rvec=(3.14159, 0.0, 0.0), z_cm=40.0, reprojection_error_px=0.1
    )


def _box(
    cx: float, cy: float, w: float, h: float, category: str = "cell phone", score: float = 0.9
) -> Detection:
    return Detection(
        category=category, bbox_xyxy=(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2), score=score
    )


@pytest.mark.parametrize(
    "w_sides, h_sides, offset_px, is_marker",
    [
        (1.2, 1.2, 0.0, True),  # the printed marker called a phone
        (1.9, 1.5, 5.0, True),
        (2.1, 1.5, 0.0, False),  # wider than two sides: an object
        (1.2, 1.2, 60.0, False),  # marker-sized but not on the marker
    ],
)
def test_covers_marker_only(w_sides, h_sides, offset_px, is_marker):
    m = _marker()
    det = _box(600.0 + offset_px, 400.0, w_sides * SIDE_PX, h_sides * SIDE_PX)
    assert covers_marker_only(det, m) is is_marker


def test_drop_marker_only_follows_the_config():
    m = _marker()
    on_marker = _box(600.0, 400.0, 1.5 * SIDE_PX, 1.5 * SIDE_PX)
    bigger = _box(600.0, 400.0, 3.0 * SIDE_PX, 3.0 * SIDE_PX, "bottle")
    beside = _box(450.0, 400.0, 60.0, 120.0, "bottle")
    dets = [on_marker, bigger, beside]
    assert drop_marker_only(dets, m) == [bigger, beside]
    assert drop_marker_only(dets, m, ArucoConfig(marker_only_max_sides=4.0)) == [beside]
    assert drop_marker_only(dets, m, ArucoConfig(marker_only_max_sides=None)) == dets


def test_select_target_is_eq5_with_the_configured_weights():
    m = _marker()
    left = _box(500.0, 400.0, 60.0, 120.0, "bottle")  # 100 px left of the marker
    right = _box(690.0, 400.0, 60.0, 120.0, "cup")  # 90 px right: nearer, on the thumb side
    cfg = ArucoConfig(w0=0.5, w1=0.5)
    assert selection_distances([left, right], m, cfg) == pytest.approx([100.0 - 50.0, 90.0 + 45.0])
    assert select_target([left, right], m, cfg).target == left
    assert select_target([left, right], m, ArucoConfig(w0=0.0, w1=0.0)).target == right
    # left-handed: the thumb is on the other side
    assert select_target([left, right], m, ArucoConfig(handedness="left")).target == right
    # the sizer's own methods are these functions with its config
    sizer = ArucoSizer(cfg)
    assert sizer.select_target([left, right], m) == select_target([left, right], m, cfg)
    with pytest.raises(NoTargetError):
        select_target([], m, cfg)
    with pytest.raises(NoTargetError, match="within 50 px"):
        select_target([left, right], m, ArucoConfig(max_target_distance_px=50.0))
