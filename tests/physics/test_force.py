"""ForcePlanner: friction equilibrium, orientation, caps; properties with hypothesis."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from visgrasp.config import ForceConfig
from visgrasp.errors import PlanningError
from visgrasp.physics.force import CONTACTS, ForcePlanner
from visgrasp.records import GraspType, ImuReading, WeightEstimate

MATS = ["plastic", "metal", "glass", "ceramic", "wood"]
CATS = ["bottle", "cup", "wine glass", "spoon", "fork", "bowl", "apple", "cell phone", "sports ball"]


def W(g):
    return WeightEstimate(grams=g, lower_g=g, upper_g=g, rule="test")


def test_cylinder_equilibrium_by_hand():
    cfg = ForceConfig(safety_factor=1.5, lift_acceleration_mps2=2.0, min_contact_force_n=0.0)
    plan = ForcePlanner(cfg).plan("bottle", W(512), "plastic")
    load = 0.512 * (9.81 + 2.0)
    n_low = 1.5 * load / (2 * 0.35)
    assert plan.grasp_type is GraspType.CYLINDER
    assert plan.finger_forces_n["thumb"] == pytest.approx(n_low, rel=1e-5)
    for f in ("index", "middle", "ring", "little"):
        assert plan.finger_forces_n[f] == pytest.approx(n_low / 4, rel=1e-5)
    # friction equilibrium holds with the safety factor
    held = plan.friction_coefficient * sum(plan.finger_forces_n.values())
    assert held == pytest.approx(1.5 * load, rel=1e-5)
    # Table 5: torque / index force = 168 mm for a 4-finger cylinder grasp
    assert plan.thumb_torque_nmm / plan.finger_forces_n["index"] == pytest.approx(168.0, rel=1e-5)


def test_tip_grasp_torque_over_force_is_42mm():
    plan = ForcePlanner().plan("spoon", W(48), "metal")
    assert plan.contact_fingers == ["thumb", "index"]
    assert plan.finger_forces_n["middle"] == 0.0
    assert plan.thumb_torque_nmm / plan.finger_forces_n["index"] == pytest.approx(42.0)


def test_orientation_wrap_and_pinch():
    planner = ForcePlanner(ForceConfig(min_contact_force_n=0.0))
    load = 0.3 * (9.81 + 2.0)
    # cylinder grasp, hand on its side (thumb up): the bottle's axis (glove y) is vertical, so
    # friction carries everything, as in the paper
    upright = planner.plan("bottle", W(300), "glass", ImuReading(roll_deg=90))
    assert upright.required_total_normal_n == pytest.approx(1.5 * load / 0.25, rel=1e-3)
    # palm down around a lying bottle: the axis is horizontal, the fingers cage the weight
    lying = planner.plan("bottle", W(300), "glass", ImuReading(roll_deg=0.0))
    assert lying.required_total_normal_n == pytest.approx(load, rel=1e-3)
    assert lying.gravity_in_glove == pytest.approx((0, 0, -1), abs=1e-9)
    # tip pinch with the palm down: the pinch axis (y) is horizontal, all on friction
    flat = planner.plan("spoon", W(40), "metal", ImuReading(roll_deg=0.0))
    assert flat.required_total_normal_n == pytest.approx(1.5 * 0.04 * 11.81 / 0.3, rel=1e-3)
    # thumb up: the pinch axis is vertical, the spoon rests on the index finger
    vertical = planner.plan("spoon", W(40), "metal", ImuReading(roll_deg=90))
    assert vertical.required_total_normal_n == pytest.approx(0.04 * 11.81, rel=1e-3)
    # spherical grasps never count on the geometry
    ball = [planner.plan("apple", W(180), "plastic", ImuReading(roll_deg=r)).required_total_normal_n for r in (0, 45, 90)]
    assert ball[0] == pytest.approx(ball[1]) == pytest.approx(ball[2])


def test_no_imu_is_the_worst_case():
    planner = ForcePlanner()
    none = planner.plan("cup", W(200), "ceramic", None)
    def squeeze(p):  # the force on the lighter side: what friction equilibrium sets
        f = p.finger_forces_n
        return min(f["thumb"], sum(v for k, v in f.items() if k != "thumb"))

    for roll in (0, 20, 45, 70, 90):
        for cat in ("cup", "spoon", "bowl", "apple"):
            tilted = planner.plan(cat, W(200), "ceramic", ImuReading(roll_deg=roll, pitch_deg=roll / 3))
            assert squeeze(tilted) <= squeeze(planner.plan(cat, W(200), "ceramic", None)) + 1e-9


def test_cap_and_warning():
    planner = ForcePlanner()
    plan = planner.plan("bottle", W(3000), "plastic")
    assert plan.capped and max(plan.finger_forces_n.values()) == pytest.approx(plan.force_cap_n)
    assert "capped" in planner.plan_warnings(plan)[0]
    spoon = planner.plan("spoon", W(3000), "metal")
    assert spoon.force_cap_n == 3.0  # thin objects squeeze out of a pinch


def test_cap_override_only_lowers():
    planner = ForcePlanner()
    assert planner.plan("cup", W(100), "metal", cap_n=5.0).force_cap_n == 5.0
    assert planner.plan("cup", W(100), "metal", cap_n=500.0).force_cap_n == planner.force_cap("cup", "metal")
    with pytest.raises(PlanningError, match="finite"):
        planner.plan("cup", W(100), "metal", cap_n=float("nan"))


def test_unknown_inputs():
    with pytest.raises(PlanningError, match="no grasp type for category 'chair'"):
        ForcePlanner().plan("chair", W(100), "wood")
    with pytest.raises(PlanningError, match="no friction coefficient for material 'ice'"):
        ForcePlanner().plan("cup", W(100), "ice")


@settings(max_examples=150, deadline=None)
@given(
    cat=st.sampled_from(CATS),
    mat=st.sampled_from(MATS),
    g=st.floats(1.0, 5000.0),
    roll=st.floats(-180, 180),
    pitch=st.floats(-89, 89),
)
def test_never_exceeds_cap_and_torque_matches_lever(cat, mat, g, roll, pitch):
    planner = ForcePlanner()
    plan = planner.plan(cat, W(g), mat, ImuReading(roll_deg=roll, pitch_deg=pitch))
    assert max(plan.finger_forces_n.values()) <= plan.force_cap_n + 1e-9
    assert plan.force_cap_n <= planner.config.hardware_max_force_n
    assert all(math.isfinite(v) and v >= 0 for v in plan.finger_forces_n.values())
    expected_torque = min(plan.finger_forces_n["thumb"] * 42.0, planner.config.hardware_max_thumb_torque_nmm)
    assert plan.thumb_torque_nmm == pytest.approx(expected_torque)
    touching = {f for f, v in plan.finger_forces_n.items() if v > 0}
    assert touching == {"thumb", *CONTACTS[plan.grasp_type]}


@settings(max_examples=100, deadline=None)
@given(cat=st.sampled_from(CATS), mat=st.sampled_from(MATS), g=st.floats(1.0, 2000.0), k=st.floats(1.01, 3.0))
def test_force_grows_with_mass(cat, mat, g, k):
    planner = ForcePlanner()
    a = planner.plan(cat, W(g), mat)
    b = planner.plan(cat, W(g * k), mat)
    assert b.required_total_normal_n >= a.required_total_normal_n
    assert b.finger_forces_n["index"] >= a.finger_forces_n["index"] - 1e-9


@settings(max_examples=100, deadline=None)
@given(g=st.floats(1.0, 2000.0), mu=st.floats(0.1, 0.9), k=st.floats(1.01, 2.0))
def test_force_falls_with_friction(g, mu, k):
    lo = ForcePlanner(ForceConfig(friction={"plastic": mu})).plan("cup", W(g), "plastic")
    hi = ForcePlanner(ForceConfig(friction={"plastic": min(mu * k, 2.0)})).plan("cup", W(g), "plastic")
    assert hi.required_total_normal_n <= lo.required_total_normal_n
    assert hi.finger_forces_n["index"] <= lo.finger_forces_n["index"] + 1e-9
