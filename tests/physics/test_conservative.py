"""physics/conservative.py: planning for an unknown material, on both sides."""

from __future__ import annotations

import pytest

from visgrasp.physics.conservative import conservative_note, known_materials, plan_conservative
from visgrasp.physics.force import ForcePlanner
from visgrasp.physics.weight import WeightModel
from visgrasp.records import ImuReading, MaterialEstimate, ObjectSize

BOTTLE = ObjectSize(width_cm=7.0, height_cm=20.0, width_std_cm=0.3, height_std_cm=0.6)
UNKNOWN = MaterialEstimate(label="unknown", source="conservative", confidence=0.0)
LEVEL = ImuReading(roll_deg=90.0, pitch_deg=0.0, yaw_deg=0.0)


@pytest.fixture(scope="module")
def models():
    return WeightModel(), ForcePlanner()


def test_the_most_demanding_material_capped_by_the_most_fragile(models):
    wm, fp = models
    mat, weight, plan = plan_conservative("bottle", BOTTLE, UNKNOWN, LEVEL, wm, fp)
    known = known_materials(wm, fp)
    assert mat.label in known and mat.source == "conservative"
    each = {m: fp.plan("bottle", wm.estimate("bottle", BOTTLE, m), m, LEVEL) for m in known}
    assert plan.required_total_normal_n == pytest.approx(
        max(p.required_total_normal_n for p in each.values())
    )
    assert weight == wm.estimate("bottle", BOTTLE, mat.label)
    cap = min(fp.force_cap("bottle", m) for m in known)
    assert max(plan.finger_forces_n.values()) <= cap + 1e-9
    assert mat.label in conservative_note(
        mat, plan
    ) and f"{plan.force_cap_n:.1f} N" in conservative_note(mat, plan)


def test_only_the_materials_the_classifier_left_plausible(models):
    wm, fp = models
    est = MaterialEstimate(
        label="plastic",
        probabilities={"plastic": 0.9, "wood": 0.08, "glass": 0.02},
        source="conservative",
        confidence=0.9,
    )
    mat, _, _ = plan_conservative("bottle", BOTTLE, est, LEVEL, wm, fp)
    assert mat.label in ("plastic", "wood")  # glass under 5%: not plausible
    only = plan_conservative("bottle", BOTTLE, UNKNOWN, LEVEL, wm, fp, materials=["plastic"])
    assert only[0].label == "plastic"


def test_adjust_weight_reaches_the_plan(models):
    wm, fp = models

    def doubled(w):
        return w.model_copy(update={"planning_g": 2 * w.planning_g})

    _, w1, p1 = plan_conservative("bottle", BOTTLE, UNKNOWN, LEVEL, wm, fp, materials=["plastic"])
    _, w2, p2 = plan_conservative(
        "bottle", BOTTLE, UNKNOWN, LEVEL, wm, fp, materials=["plastic"], adjust_weight=doubled
    )
    assert w2.planning_g == pytest.approx(2 * w1.planning_g)
    assert p2.required_total_normal_n > p1.required_total_normal_n
