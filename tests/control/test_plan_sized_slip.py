"""Slip steps sized to the plan, and overlap plans: a start at the required-force median and a
ceiling past the plan's cap that still never passes a configured or actuator limit.
"""

from __future__ import annotations

import math

import pytest

from visgrasp.control.controller import ControllerConfig, SlipController
from visgrasp.control.mock import MockBackend
from visgrasp.control.sim import DEFAULT_ACTUATORS, OBJECTS, LiftProfile, perturbed
from visgrasp.errors import PlanningError
from visgrasp.records import GraspPlan
from visgrasp.sim.trials import equilibrium_plan, run_trial

CUP = OBJECTS["plastic cup"]
LIFT = LiftProfile(peak_accel_mps2=2.5, duration_s=0.6)
CAP_N = 2.17  # the cup's failure force, 5% quantile (docs/physics.md)
RATIO = ControllerConfig().over_cap_ratio  # slip control's ceiling over an overlap plan's cap


def cup_plan(
    p_hold: float | None = 0.3, q50: float = 3.2, mass_factor: float = 2.0, **changes
) -> GraspPlan:
    """A quantile plan pressed against the cup's cap, as the planner makes for a full cup."""
    plan = equilibrium_plan(CUP.total_g * mass_factor, CUP.friction, "cylinder", force_cap_n=CAP_N)
    fields = dict(
        planning="quantile",
        force_quantile=0.95,
        crush_quantile_n=CAP_N,
        p_hold=p_hold,
        required_force_quantiles_n={"q05": 1.5, "q50": q50, "q95": 7.0},
    )
    fields.update(changes)
    return plan.model_copy(update=fields)


def prepared(plan: GraspPlan | None, **cfg) -> SlipController:
    with MockBackend(CUP, seed=0) as glove:
        ctl = SlipController(glove, ControllerConfig(**cfg))
        ctl.prepare(plan, grasp_type="cylinder")
        return ctl


def force_of(ctl: SlipController, name: str, which: str = "targets") -> float:
    return getattr(ctl, which)[list(ctl.caps.names).index(name)]


def test_vision_steps_are_a_fraction_of_the_plan_and_baseline_keeps_its_fixed_step():
    plan = equilibrium_plan(150, 0.4, "cylinder", force_cap_n=10.0)
    ctl = prepared(plan, plan_step_fraction=0.1)
    thumb0, index0 = force_of(ctl, "thumb"), force_of(ctl, "index")
    ctl._add_force(0.0)
    d_thumb, d_index = force_of(ctl, "thumb") - thumb0, force_of(ctl, "index") - index0
    # A tenth of the plan's largest (thumb) force, shared out over the four opposed fingertips.
    assert d_thumb == pytest.approx(0.1 * thumb0, rel=1e-6)
    assert d_index == pytest.approx(d_thumb / 4, rel=1e-6)
    assert d_index < ControllerConfig().force_step_n
    base = prepared(None, mode="baseline")
    assert base._first_step_n == ControllerConfig().force_step_n  # the paper's fixed steps


def test_vision_step_is_bounded_by_the_headroom_and_by_force_step_n():
    plan = equilibrium_plan(150, 0.4, "cylinder", force_cap_n=10.0)
    thumb = plan.finger_forces_n["thumb"]
    tight = prepared(plan, max_force_n=thumb * 1.1)  # headroom 10% of the thumb's force
    assert tight._first_step_n * 4 == pytest.approx(0.25 * 0.1 * thumb, rel=1e-6)
    small = prepared(plan, force_step_n=0.01)
    assert small._first_step_n == 0.01


def test_an_overlap_plan_starts_at_the_plan_by_default_and_may_pass_its_cap():
    plan = cup_plan(q50=1.6)
    ctl = prepared(plan)
    assert ctl.overlap and ControllerConfig().overlap_start == "plan"
    assert force_of(ctl, "thumb", "initial_targets") == pytest.approx(plan.finger_forces_n["thumb"])
    assert force_of(ctl, "thumb", "effort_caps") == pytest.approx(CAP_N * RATIO)


def test_an_overlap_plan_starts_at_its_required_median_when_asked_and_may_pass_its_cap():
    plan = cup_plan(q50=1.6)
    ctl = prepared(plan, overlap_start="q50")
    assert ctl.overlap
    assert force_of(ctl, "thumb", "initial_targets") == pytest.approx(1.6)
    # The plan's balance is kept: every contact target shrinks by the same factor.
    scale = 1.6 / plan.finger_forces_n["thumb"]
    index0 = plan.finger_forces_n["index"]
    assert force_of(ctl, "index", "initial_targets") == pytest.approx(index0 * scale)
    assert force_of(ctl, "thumb", "effort_caps") == pytest.approx(CAP_N * RATIO)
    assert any(e.kind == "overlap" for e in ctl.events)


@pytest.mark.parametrize(
    "changes, overlap, start_is_plan",
    [
        (dict(q50=5.0), True, True),  # the median above the plan: the plan's own start
        (dict(p_hold=0.99), False, True),  # the plan holds by itself
        (dict(p_hold=None), False, True),
        (dict(planning="safety-factor"), False, True),
        (dict(crush_quantile_n=None), False, True),
        # well below its cap, its required quantile under it: not limited by the failure side
        (
            dict(mass_factor=0.3, required_force_quantiles_n={"q05": 0.3, "q50": 0.5, "q95": 0.9}),
            False,
            True,
        ),
    ],
)
def test_which_plans_are_overlap_plans(changes, overlap, start_is_plan):
    plan = cup_plan(**changes)
    ctl = prepared(plan, overlap_start="q50")
    assert ctl.overlap is overlap
    if start_is_plan:
        thumb0 = plan.finger_forces_n["thumb"]
        assert force_of(ctl, "thumb", "initial_targets") == pytest.approx(thumb0)
    cap = CAP_N * (RATIO if overlap else 1.0)
    assert force_of(ctl, "thumb", "effort_caps") == pytest.approx(cap)


@pytest.mark.parametrize(
    "field, value",
    [
        ("p_hold", math.nan),
        ("p_hold", 1.5),
        ("p_hold", "high"),
        ("p_hold", -1.0),
        ("required_force_quantiles_n", {"q50": math.inf}),
        ("required_force_quantiles_n", {"q50": -1.0}),
        ("required_force_quantiles_n", "q50"),
        ("crush_quantile_n", math.nan),
    ],
)
def test_malformed_overlap_fields_are_refused_naming_the_field(field, value):
    # validate_plan re-checks a plan built with model_construct: nothing is sent for these.
    plan = GraspPlan.model_construct(**{**cup_plan().__dict__, field: value})
    with pytest.raises(PlanningError, match=field):
        prepared(plan)


def test_the_ceiling_past_the_cap_never_passes_max_force_n_or_the_actuator_limit():
    ctl = prepared(cup_plan(), max_force_n=2.4)
    assert force_of(ctl, "thumb", "effort_caps") == pytest.approx(2.4)
    big = cup_plan(force_cap_n=19.0, crush_quantile_n=19.0)
    big = big.model_copy(update={"finger_forces_n": {**big.finger_forces_n, "thumb": 19.0}})
    ctl = prepared(big, over_cap_ratio=2.0)
    for spec, cap in zip(ctl.caps.actuators, ctl.effort_caps):
        assert cap <= spec.max_effort


def test_slip_at_the_cap_of_an_overlap_plan_is_held_past_it_and_dropped_without():
    # A fuller cup than the plan's cap can hold through this lift (it needs ~2.4 N of squeeze),
    # with a failure force above that: past the cap it is held, at the cap it drops.
    obj = perturbed(CUP, fluid_g=170.0, crush_force_n=5.0)
    plan = cup_plan()
    held, glog = run_trial(obj, plan, seed=1, lift=LIFT, keep_log=True)
    at_cap = ControllerConfig(over_cap_ratio=1.0)
    dropped, _ = run_trial(obj, plan, seed=1, lift=LIFT, config=at_cap)
    assert held.success and held.outcome == "held"
    assert not dropped.success and dropped.outcome == "dropped"
    names = glog.actuator_names
    peak = glog.peak_command[names.index("thumb")]
    assert CAP_N < peak <= CAP_N * RATIO + 1e-9
    for spec, p in zip(DEFAULT_ACTUATORS, glog.peak_command):
        assert p <= spec.max_effort


@pytest.mark.parametrize(
    "ratio, max_force_n", [(1.0, None), (1.3, None), (2.0, None), (2.0, 3.0), (1.3, 2.3)]
)
def test_a_slip_that_never_stops_ends_at_the_ceiling_and_never_beyond(ratio, max_force_n):
    # 600 g of water in the cup and no failure force: it slides whatever the controller does,
    # so slip control climbs to its ceiling and stops there.
    obj = perturbed(CUP, fluid_g=600.0, crush_force_n=math.inf)
    cfg = ControllerConfig(over_cap_ratio=ratio, max_force_n=max_force_n)
    res, glog = run_trial(obj, cup_plan(), seed=2, lift=LIFT, config=cfg, keep_log=True)
    assert not res.success
    ceiling = min(CAP_N * ratio, max_force_n or math.inf)
    forces = [p for p, u in zip(glog.peak_command, glog.actuator_units) if u == "N"]
    assert max(forces) <= ceiling + 1e-9
    for row in glog.command:
        for v, u in zip(row, glog.actuator_units):
            assert v <= (ceiling if u == "N" else ceiling * ControllerConfig().lever_mm) + 1e-9
    assert glog.force_steps > 0 and max(forces) == pytest.approx(ceiling)  # reached, not avoided


def test_a_start_below_the_plan_needs_room_above_it_for_slip_control():
    """An overlap plan at the glove's limit (a heavy mug planned at 20 N): slip control cannot go
    over_cap_ratio x past it, so a slide from a lower start could not be stopped where the plan
    alone would have held: it starts at the plan even with overlap_start = q50."""
    limit = DEFAULT_ACTUATORS[2].max_effort
    big = cup_plan(q50=9.0, force_cap_n=limit, crush_quantile_n=limit)
    forces = {f: (limit if f == "thumb" else v) for f, v in big.finger_forces_n.items()}
    big = big.model_copy(update={"finger_forces_n": forces, "thumb_torque_nmm": limit * 42.0 * 0.9})
    ctl = prepared(big, overlap_start="q50")
    assert ctl.overlap
    assert force_of(ctl, "thumb", "initial_targets") == pytest.approx(limit)
    assert any("no room above the plan" in e.message for e in ctl.events)
    # with room (the cup's cap far below the limits) the q50 start stands
    ctl = prepared(cup_plan(q50=1.6), overlap_start="q50")
    assert force_of(ctl, "thumb", "initial_targets") == pytest.approx(1.6)
    assert not any("no room above the plan" in e.message for e in ctl.events)


def test_the_room_above_the_plan_is_checked_against_the_caps_the_gate_enforces():
    """With max_thumb_torque_nmm set, the thumb torque's cap is that setting (the SafetyGate's),
    not lever x force cap: a plan whose thumb torque is above its thumb force's lever equivalent
    has room under a generous torque setting, and none without it."""
    plan = cup_plan(q50=1.6, thumb_torque_nmm=110.0)  # 2.17 N x 42 mm = 91 N*mm
    ctl = prepared(plan, overlap_start="q50", max_thumb_torque_nmm=300.0)
    assert force_of(ctl, "thumb_rotation", "effort_caps") == pytest.approx(300.0)
    assert force_of(ctl, "thumb", "initial_targets") == pytest.approx(1.6)
    assert not any("no room above the plan" in e.message for e in ctl.events)
    # without the setting the torque cap is lever x ratio x the cap: 110 x ratio does not fit under it
    ctl = prepared(plan, overlap_start="q50")
    assert force_of(ctl, "thumb_rotation", "effort_caps") == pytest.approx(42.0 * CAP_N * RATIO)
    assert force_of(ctl, "thumb", "initial_targets") == pytest.approx(CAP_N)
    assert any("no room above the plan" in e.message for e in ctl.events)


def test_a_plan_below_its_cap_whose_required_quantile_is_above_it_is_an_overlap_plan():
    """The planner's overlap test: its required-force quantile above its cap. Its P(hold)
    optimum may lie a little below the cap (a 60 g guess for a 150 g cup: 2.04 N under a 2.17 N
    cap); slip control may still pass the cap as for any overlap plan. A plan below its cap whose
    quantile is under it is not one."""
    low = cup_plan(p_hold=0.89, q50=1.2)
    forces = {f: v * 2.04 / CAP_N for f, v in low.finger_forces_n.items()}
    low = low.model_copy(
        update={
            "finger_forces_n": forces,
            "thumb_torque_nmm": 2.04 * 42.0,
            "required_force_quantiles_n": {"q05": 1.2, "q50": 1.2, "q95": 2.34},
        }
    )
    ctl = prepared(low)
    assert ctl.overlap
    assert force_of(ctl, "thumb", "effort_caps") == pytest.approx(CAP_N * RATIO)
    assert force_of(ctl, "thumb", "initial_targets") == pytest.approx(2.04)
    held = low.model_copy(
        update={"required_force_quantiles_n": {"q05": 1.0, "q50": 1.2, "q95": 2.0}}
    )
    ctl = prepared(held)
    assert not ctl.overlap
    assert force_of(ctl, "thumb", "effort_caps") == pytest.approx(CAP_N)


def test_a_light_plan_with_room_above_it_steps_like_the_baseline_and_catches_the_slide():
    """A 38 g metal spoon planned for 13 g (0.33 N per pad, cap 2.37 N): a tenth of the plan per
    first step (0.03 N) let it slide its 8 mm before the force caught up; the default first step,
    half the plan (0.16 N, under the baseline's 0.25 N and a quarter of the headroom), holds it."""
    spoon = perturbed(OBJECTS["metal spoon"], mass_g=38.0)
    plan = equilibrium_plan(13.0, 0.35, "tip", force_cap_n=2.37)
    assert plan.finger_forces_n["thumb"] < 0.4
    ctl = prepared(plan)
    assert ctl._first_step_n == pytest.approx(0.5 * plan.finger_forces_n["thumb"])
    lift = LiftProfile(peak_accel_mps2=2.0, duration_s=0.6)
    for seed in range(3):
        held, _ = run_trial(spoon, plan, seed=seed, lift=lift)
        timid, _ = run_trial(
            spoon, plan, seed=seed, lift=lift, config=ControllerConfig(plan_step_fraction=0.1)
        )
        assert held.success and held.max_slip_mm < 8.0
        assert not timid.success and timid.outcome == "dropped"


def test_the_default_ceiling_over_an_overlap_plans_cap_stays_below_every_failure_median():
    """The default `over_cap_ratio` (1.3) lets slip control pass an overlap plan's cap, but not
    up to the failure median of even the narrowest fragility entry (the thin plastic cup, log-sd
    0.2: its median is 1.39 x its 5% quantile); 1.4, about that median, was tried on 2026-12-22
    and crushed more held-out objects than it saved (docs/control.md, "Overlap plans")."""
    from scipy.stats import norm

    from visgrasp.fragility import default_fragility

    z = -norm.ppf(0.05)
    narrow = min(e.log_sigma for e in default_fragility().entries.values() if e.log_sigma > 0)
    assert narrow == pytest.approx(0.2)
    assert 1.0 < RATIO < math.exp(z * narrow)  # 1.39
    plan = cup_plan(q50=1.6)
    ctl = prepared(plan)
    assert ctl.overlap
    assert force_of(ctl, "thumb", "effort_caps") == pytest.approx(CAP_N * RATIO)
    assert CAP_N * RATIO < 3.0  # below the cup's failure median
