"""ForcePlanner: Eq. 22 as an LP over friction cones; closed forms, orientation, cones, caps,
infeasibility; properties with hypothesis."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from visgrasp.config import ForceConfig
from visgrasp.errors import PlanningError
from visgrasp.glove import CONTACT_FINGERS, default_glove
from visgrasp.physics.force import ForcePlanner, solve_contact_forces
from visgrasp.records import GraspType, ImuReading, WeightEstimate

MATS = ["plastic", "metal", "glass", "ceramic", "wood"]
CATS = [
    "bottle",
    "cup",
    "wine glass",
    "spoon",
    "fork",
    "bowl",
    "apple",
    "cell phone",
    "sports ball",
]
G = 9.81


def W(g):
    return WeightEstimate(grams=g, lower_g=g, upper_g=g, rule="test")


def upright_for(gtype):
    """An IMU reading whose world 'up' lies along glove y: tangential to every pad of the planar
    model (hand on its side around an upright bottle; a pinch held with the thumb up)."""
    return ImuReading(roll_deg=-90)


@pytest.mark.parametrize(
    "cat,mat,grams",
    [
        ("bottle", "plastic", 300),
        ("wine glass", "glass", 188),
        ("spoon", "metal", 48),
        ("spoon", "plastic", 3),
    ],
)
def test_closed_form_sum_mu_f_equals_sf_m_g(cat, mat, grams):
    cfg = ForceConfig(
        safety_factor=1.5,
        lift_acceleration_mps2=2.0,
        min_contact_force_n=0.0,
        planning="safety-factor",
    )
    planner = ForcePlanner(cfg)
    plan = planner.plan(cat, W(grams), mat, upright_for(planner.grasp_type(cat)))
    load = 1.5 * grams / 1000 * (G + 2.0)
    if plan.capped:
        pytest.skip("capped")
    assert plan.friction_coefficient * sum(plan.finger_forces_n.values()) == pytest.approx(
        load, rel=1e-6
    )
    f = plan.finger_forces_n
    assert f["thumb"] == pytest.approx(sum(v for k, v in f.items() if k != "thumb"), rel=1e-6)


def test_table5_torque_ratios():
    planner = ForcePlanner(ForceConfig(min_contact_force_n=0.0))
    cyl = planner.plan("bottle", W(300), "metal")
    tip = planner.plan("spoon", W(30), "metal")
    assert cyl.thumb_torque_nmm / cyl.finger_forces_n["index"] == pytest.approx(168.0, rel=1e-6)
    assert tip.thumb_torque_nmm / tip.finger_forces_n["index"] == pytest.approx(42.0, rel=1e-6)
    assert tip.contact_fingers == ["thumb", "index"] and tip.finger_forces_n["middle"] == 0.0


def test_no_imu_is_the_worst_orientation():
    planner = ForcePlanner()
    for cat in ("cup", "spoon", "bowl", "apple"):
        worst = planner.plan(cat, W(200), "ceramic", None).required_total_normal_n
        for roll in (0, 20, 45, 70, 90, -90, 180):
            tilted = planner.plan(
                cat, W(200), "ceramic", ImuReading(roll_deg=roll, pitch_deg=roll / 3)
            )
            assert tilted.required_total_normal_n <= worst + 1e-6


def test_tilt_changes_forces_as_physics_says():
    """Palm down around a lying bottle the curled fingers' pads (normal tilted up by 30 deg) carry
    part of the weight: less total normal force than upright, and the fingers press more than the
    thumb by exactly the weight's share along their normals."""
    cfg = ForceConfig(
        min_contact_force_n=0.0,
        safety_factor=1.0,
        lift_acceleration_mps2=0.0,
        planning="safety-factor",
    )
    planner = ForcePlanner(cfg)
    m = 0.3
    upright = planner.plan("bottle", W(300), "glass", ImuReading(roll_deg=-90))
    flat = planner.plan("bottle", W(300), "glass", ImuReading(roll_deg=0.0))
    assert upright.required_total_normal_n == pytest.approx(m * G / 0.25, rel=1e-6)
    assert flat.required_total_normal_n < upright.required_total_normal_n
    assert flat.gravity_in_glove == pytest.approx((0, 0, -1), abs=1e-9)
    f = flat.finger_forces_n
    fingers = sum(v for k, v in f.items() if k != "thumb")
    assert fingers > f["thumb"]
    # monotone in the tilt: rolling from palm-down to hand-on-side moves load from cage to friction
    totals = [
        planner.plan("bottle", W(300), "glass", ImuReading(roll_deg=-r)).required_total_normal_n
        for r in (0, 30, 60, 90)
    ]
    assert all(a <= b + 1e-9 for a, b in zip(totals, totals[1:]))


def test_friction_cones_hold_and_wrench_balances():
    planner = ForcePlanner(ForceConfig(min_contact_force_n=0.0))
    gl = default_glove()
    rng = np.random.default_rng(3)
    for gt in GraspType:
        nrm = planner.normals(gt)
        for _ in range(5):
            d = rng.standard_normal(3)
            d /= np.linalg.norm(d)
            mu = float(rng.uniform(0.2, 0.8))
            sol = planner.solve(gt, mu, 5.0, d)
            assert sol is not None
            assert np.allclose(sol.force_vectors.sum(axis=0), 5.0 * d, atol=1e-6)  # force balance
            for i, _f in enumerate(gl.contact_fingers(gt)):
                fn = sol.force_vectors[i] @ nrm[i]
                ft = np.linalg.norm(sol.force_vectors[i] - fn * nrm[i])
                assert fn == pytest.approx(sol.normal_n[i], abs=1e-6)
                assert ft <= mu * fn + 1e-6  # inside the (true, circular) cone


def test_infeasible_orientation_is_reported():
    # two pads both facing +z cannot hold a load that pulls along +z
    assert (
        solve_contact_forces(np.array([[0, 0, 1.0], [0, 0, 1.0]]), np.array([0, 0, -1.0]), 0.5)
        is None
    )
    # ... and a cap below what the grasp needs is reported with the reason
    planner = ForcePlanner()
    plan = planner.plan("bottle", W(3000), "metal")
    assert plan.capped and not plan.feasible
    assert "past the cap" in plan.infeasible_reason
    assert max(plan.finger_forces_n.values()) == pytest.approx(plan.force_cap_n)
    assert "infeasible" in planner.plan_warnings(plan)[0]


def test_caps_from_fragility_and_hardware():
    planner = ForcePlanner()
    fr = planner.fragility("spoon", "plastic")
    assert planner.force_cap("spoon", "plastic") == pytest.approx(fr.quantile(0.05))
    assert planner.force_cap("cup", "metal") <= planner.config.hardware_max_force_n
    assert planner.plan("cup", W(100), "metal", cap_n=1.0).force_cap_n == 1.0
    assert planner.plan("cup", W(100), "metal", cap_n=500.0).force_cap_n == planner.force_cap(
        "cup", "metal"
    )
    with pytest.raises(PlanningError, match="finite"):
        planner.plan("cup", W(100), "metal", cap_n=float("nan"))


def test_unknown_inputs():
    with pytest.raises(PlanningError, match="no grasp type for category 'chair'"):
        ForcePlanner().plan("chair", W(100), "wood")
    with pytest.raises(PlanningError, match="no friction coefficient for material 'ice'"):
        ForcePlanner().plan("cup", W(100), "ice")


PLANNER = ForcePlanner()
# Monotonicity is a property of Eq. 22 itself; the minimum contact force is left out because a
# finger pressing at its minimum can push a very light object up, which its weight then balances.
BARE = ForcePlanner(ForceConfig(min_contact_force_n=0.0))


@settings(max_examples=40, deadline=None)
@given(
    cat=st.sampled_from(CATS),
    mat=st.sampled_from(MATS),
    g=st.floats(1.0, 5000.0),
    roll=st.floats(-180, 180),
    pitch=st.floats(-89, 89),
)
def test_never_exceeds_cap_and_torque_matches_lever(cat, mat, g, roll, pitch):
    plan = PLANNER.plan(cat, W(g), mat, ImuReading(roll_deg=roll, pitch_deg=pitch))
    assert max(plan.finger_forces_n.values()) <= plan.force_cap_n + 1e-9
    assert all(math.isfinite(v) and v >= 0 for v in plan.finger_forces_n.values())
    expected = min(
        plan.finger_forces_n["thumb"] * 42.0, PLANNER.config.hardware_max_thumb_torque_nmm
    )
    assert plan.thumb_torque_nmm == pytest.approx(expected)
    touching = {f for f, v in plan.finger_forces_n.items() if v > 0}
    assert touching == set(CONTACT_FINGERS[plan.grasp_type])


@settings(max_examples=30, deadline=None)
@given(
    cat=st.sampled_from(CATS),
    mat=st.sampled_from(MATS),
    g=st.floats(1.0, 2000.0),
    k=st.floats(1.01, 3.0),
    roll=st.floats(-180, 180),
)
def test_force_grows_with_mass(cat, mat, g, k, roll):
    imu = ImuReading(roll_deg=roll)
    a = BARE.plan(cat, W(g), mat, imu)
    b = BARE.plan(cat, W(g * k), mat, imu)
    assert b.required_total_normal_n >= a.required_total_normal_n - 1e-9
    assert (
        b.finger_forces_n["index"] >= a.finger_forces_n["index"] - 1e-9
    )  # homogeneous: scales with M


@settings(max_examples=30, deadline=None)
@given(
    g=st.floats(1.0, 2000.0),
    mu=st.floats(0.1, 0.9),
    k=st.floats(1.01, 2.0),
    roll=st.floats(-180, 180),
)
def test_force_falls_with_friction(g, mu, k, roll):
    imu = ImuReading(roll_deg=roll)
    lo = ForcePlanner(ForceConfig(friction={"plastic": mu}, min_contact_force_n=0)).plan(
        "cup", W(g), "plastic", imu
    )
    hi = ForcePlanner(
        ForceConfig(friction={"plastic": min(mu * k, 2.0)}, min_contact_force_n=0)
    ).plan("cup", W(g), "plastic", imu)
    # the LP's objective (the total normal force) can only fall when the cones widen; how it is
    # shared between thumb and fingers may shift
    assert hi.required_total_normal_n <= lo.required_total_normal_n * (1 + 1e-9) + 1e-9


def test_a_glove_that_cannot_oppose_is_reported_infeasible():
    """A (broken) glove whose thumb pad faces the same way as the index's cannot hold a pinch in
    every orientation: the plan says so instead of planning for the orientations it can hold."""
    from visgrasp.physics.uncertainty import UncertaintyPlanner
    from visgrasp.records import MaterialEstimate, ObjectSize

    g = default_glove()
    fingers = dict(g.fingers)
    fingers["thumb"] = fingers["thumb"].model_copy(update={"base_rpy_deg": (0.0, 0.0, 0.0)})
    bad = g.model_copy(update={"fingers": fingers})
    planner = ForcePlanner(glove=bad)
    plan = planner.plan("spoon", W(40), "metal")
    assert not plan.feasible and "cannot hold" in plan.infeasible_reason
    assert max(plan.finger_forces_n.values()) <= plan.force_cap_n + 1e-9
    up = UncertaintyPlanner(planner).plan(
        "spoon", ObjectSize(width_cm=15, height_cm=3), MaterialEstimate(label="metal")
    )
    assert not up.feasible and up.p_hold == 0.0


@settings(max_examples=150, deadline=None)
@given(
    st.sampled_from([GraspType.CYLINDER, GraspType.TIP, GraspType.TRIPOD]),
    st.lists(st.floats(-30, 30), min_size=3, max_size=3),
    st.floats(0.1, 1.5),
    st.sampled_from([0.0, 0.3, 1.0]),
    st.sampled_from([None, 2.0, 8.0]),
)
def test_opposed_closed_form_is_the_lp_optimum(gtype, load, mu, fmin, fmax):
    """Opposed pads pressing equally: the closed form gives the LP's own normal forces (and the
    same infeasibility), with a balanced wrench inside every cone."""
    import visgrasp.physics.force as force

    # HiGHS solves to about 1e-7 N: a load that small (1.2e-7 N came up) it returns rounded
    # to zero forces, so the comparison at 1e-7 only means something above that scale
    assume(float(np.linalg.norm(load)) == 0.0 or float(np.linalg.norm(load)) > 1e-5)
    nrm = ForcePlanner().normals(gtype)
    groups = [list(range(1, len(nrm)))] if len(nrm) > 2 else None
    kw = dict(equal_groups=groups, min_force_n=fmin, max_force_n=fmax)
    fast = solve_contact_forces(nrm, np.array(load), mu, **kw)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(force, "_opposed_closed_form", lambda *a, **k: force._NOT_OPPOSED)
        lp = solve_contact_forces(nrm, np.array(load), mu, **kw)
    assert (fast is None) == (lp is None)
    if lp is None:
        return
    assert np.allclose(fast[0], lp[0], rtol=1e-7, atol=1e-7)
    assert np.allclose(fast[1].sum(axis=0), load, atol=1e-7)
    unit = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    for v, n_i, f_n in zip(fast[1], unit, fast[0]):
        assert v @ n_i == pytest.approx(f_n, abs=1e-9)
        assert np.linalg.norm(v - (v @ n_i) * n_i) <= mu * f_n + 1e-9
