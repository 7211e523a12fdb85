"""Occlusion awareness: an overlapped or border-cut target is flagged (box and mask geometry), a
clear one is not, and the flag reaches the warnings, the size uncertainty and the plan."""

from __future__ import annotations

import numpy as np
import pytest

import visgrasp
from visgrasp.config import OcclusionConfig, PipelineConfig
from visgrasp.detect.detector import GivenBoxesDetector
from visgrasp.detect.occlusion import (
    assess_occlusion,
    box_iou,
    occlusion_warning,
    plan_for_upper_bound,
    widen_size,
)
from visgrasp.errors import InputError
from visgrasp.pipeline import Pipeline
from visgrasp.records import Detection, MaskRLE, ObjectSize, WeightEstimate
from visgrasp.sim.geometry import board_texture, render_board

from helpers import pose_looking_at, rect_bbox

WH = (640, 480)


def box(cat, x0, y0, x1, y1, mask=None):
    return Detection(category=cat, bbox_xyxy=(x0, y0, x1, y1), score=0.9, mask=mask)


@pytest.mark.parametrize(
    "others, frac, occluded",
    [
        ([], 0.0, False),
        ([box("bowl", 300, 100, 400, 200)], 0.0, False),  # far away
        ([box("bottle", 190, 100, 260, 200)], 0.1, False),  # 10% of the box: under the 15% limit
        ([box("bottle", 150, 100, 260, 200)], 0.5, True),
        # two occluders overlapping each other: their union counts once (25% + 25% - 6.25%)
        (
            [box("cup", 150, 100, 260, 150), box("cup", 175, 100, 260, 200)],
            0.5 * 0.5 + 0.25 * 1.0 - 0.25 * 0.5,
            True,
        ),
        (
            [box("vase", 101, 101, 199, 201)],
            0.0,
            False,
        ),  # IoU 0.97: a second label on the same object
    ],
)
def test_box_overlap(others, frac, occluded):
    dets = [box("cup", 100, 100, 200, 200), *others]
    occ = assess_occlusion(0, dets, WH)
    assert occ.overlap_fraction == pytest.approx(frac)
    assert occ.occluded is occluded and occ.method == "box" and occ.cut_sides == []
    assert occ.occluders == ([i for i in range(1, len(dets))] if occluded else [])
    assert (occlusion_warning(occ, dets) is None) is (not occluded)


def test_target_index_and_threshold_are_respected():
    dets = [box("bottle", 150, 100, 260, 200), box("cup", 100, 100, 200, 200)]
    occ = assess_occlusion(1, dets, WH, OcclusionConfig(max_overlap=0.6))
    assert occ.overlap_fraction == pytest.approx(0.5) and not occ.occluded
    with pytest.raises(InputError, match="outside the 2 detections"):
        assess_occlusion(2, dets, WH)


@pytest.mark.parametrize(
    "b, sides",
    [
        ((0, 100, 50, 200), ["left"]),
        ((1.5, 0.5, 50, 60), ["left", "top"]),
        ((600, 400, 640, 480), ["right", "bottom"]),
        ((3, 3, 637, 477), []),
    ],
)
def test_border_cut(b, sides):
    occ = assess_occlusion(0, [box("cup", *b)], WH)
    assert occ.cut_sides == sides and occ.occluded is bool(sides)
    if sides:
        assert "cut by the image border" in occlusion_warning(occ)


def test_mask_overlap_is_counted_in_pixels():
    h, w = WH[1], WH[0]
    yy, xx = np.mgrid[:h, :w]
    disc = (xx - 150) ** 2 + (yy - 150) ** 2 < 40**2  # the target's silhouette
    target = box("cup", 110, 110, 190, 190, mask=MaskRLE.encode(disc))
    # a box over the right half of the box: it covers the right half of the disc, not 50% of the box
    other = box("bottle", 150, 100, 260, 200)
    occ = assess_occlusion(0, [target, other], WH)
    assert occ.method == "mask"
    assert occ.overlap_fraction == pytest.approx(
        float((disc & (xx >= 150)).sum()) / disc.sum(), abs=1e-9
    )
    # an occluder whose mask lies beside the disc, inside the target's box corner, hides nothing
    corner = np.zeros((h, w), bool)
    corner[110:120, 180:190] = True
    occ2 = assess_occlusion(
        0, [target, box("spoon", 175, 100, 200, 125, mask=MaskRLE.encode(corner))], WH
    )
    assert occ2.overlap_fraction == 0.0 and not occ2.occluded


def test_widen_size_per_axis_and_plan_bound():
    size = ObjectSize(
        width_cm=6.0, height_cm=10.0, width_std_cm=0.3, height_std_cm=0.4, method="bbox"
    )
    cut = assess_occlusion(0, [box("cup", 0, 100, 50, 200)], WH)  # cut on the left: width only
    s = widen_size(size, cut, OcclusionConfig(size_rel_std=0.25))
    assert s.width_std_cm == pytest.approx(np.hypot(0.3, 1.5)) and s.height_std_cm == 0.4
    over = assess_occlusion(
        0, [box("cup", 100, 100, 200, 200), box("bottle", 150, 100, 260, 200)], WH
    )
    s2 = widen_size(size, over)
    assert s2.width_std_cm > 0.3 and s2.height_std_cm == pytest.approx(np.hypot(0.4, 2.5))
    clear = assess_occlusion(0, [box("cup", 100, 100, 200, 200)], WH)
    assert widen_size(size, clear) == size
    wt = WeightEstimate(grams=100, lower_g=50, upper_g=300, rule="r", planning_g=200)
    up = plan_for_upper_bound(wt)
    assert up.planning_g == 300 and up.plan_g == 300 and "upper weight bound" in up.assumptions[-1]


def test_box_iou():
    assert box_iou((0, 0, 10, 10), (0, 0, 10, 10)) == 1.0
    assert box_iou((0, 0, 10, 10), (20, 20, 30, 30)) == 0.0


# ------------------------------------------------------------------------ through the pipeline
@pytest.fixture(scope="module")
def scene():
    tex, board = board_texture(rect_cm=(6.0, 10.0))
    rvec, tvec = pose_looking_at(20, 0, 45.0, (2.0, 3.0))
    img = render_board(tex, board, rvec, tvec, visgrasp.Camera.paper_default())
    return img, Detection(category="bottle", bbox_xyxy=rect_bbox(img), score=0.9)


def run(img, dets, planning="quantile"):
    cfg = PipelineConfig.from_dict({"sizing": {"method": "bbox"}, "force": {"planning": planning}})
    return Pipeline(
        cfg, detector=GivenBoxesDetector(dets), load_default_material_classifier=False
    ).run(img, material="plastic")


def test_occluded_target_reaches_warnings_size_and_plan(scene):
    img, target = scene
    clear = run(img, [target])
    assert clear.occlusion is not None and not clear.occlusion.occluded
    assert not clear.plan.target_occluded and not any("occluded" in w for w in clear.warnings)

    x0, y0, x1, y1 = target.bbox_xyxy
    # a cup in front of the upper half of the bottle, reaching beyond it (IoU well under 0.8)
    cup = Detection(category="cup", bbox_xyxy=(x0 - 20, y0 - 30, x1 + 20, (y0 + y1) / 2), score=0.8)
    hidden = run(img, [target, cup])
    assert hidden.target == target
    occ = hidden.occlusion
    assert (
        occ.occluded
        and occ.occluders == [1]
        and occ.overlap_fraction == pytest.approx(0.5, abs=0.01)
    )
    assert any("target may be occluded" in w and "cup" in w for w in hidden.warnings)
    assert hidden.size.width_cm == clear.size.width_cm  # the measurement itself is unchanged
    assert (
        hidden.size.width_std_cm > clear.size.width_std_cm
        and hidden.size.height_std_cm > clear.size.height_std_cm
    )
    assert hidden.plan.target_occluded
    assert hidden.weight.planning_g == hidden.weight.upper_g > clear.weight.plan_g
    # the default (quantile) planner sees the widened size: the required force spreads upwards
    q_hidden, q_clear = (
        hidden.plan.required_force_quantiles_n,
        clear.plan.required_force_quantiles_n,
    )
    assert q_hidden["q95"] > q_clear["q95"] and q_hidden["q50"] == pytest.approx(
        q_clear["q50"], rel=0.25
    )
    assert max(hidden.plan.finger_forces_n.values()) <= hidden.plan.force_cap_n
    assert visgrasp.GraspResult.from_json(hidden.to_json()).occlusion == occ


def test_occluded_target_plans_for_the_upper_bound_with_a_safety_factor(scene):
    img, target = scene
    x0, y0, x1, y1 = target.bbox_xyxy
    cup = Detection(category="cup", bbox_xyxy=(x0 - 20, y0 - 30, x1 + 20, (y0 + y1) / 2), score=0.8)
    hidden = run(img, [target, cup], planning="safety-factor")
    assert hidden.plan.target_occluded
    assert hidden.plan.mass_g == pytest.approx(hidden.weight.upper_g)
    assert max(hidden.plan.finger_forces_n.values()) <= hidden.plan.force_cap_n
