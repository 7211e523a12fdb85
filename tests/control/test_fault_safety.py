"""No controller exception leaves force applied: fuzzed backend faults, plans, configs and clocks
(hypothesis), and the reproducers of issue 8 (overflowing force steps, unvalidated plans, a
constant or NaN backend clock, exceptions of every kind inside the loop)."""

from __future__ import annotations

import logging
import math
import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from visgrasp.control.controller import ControllerConfig, SlipController
from visgrasp.control.fuzz import (
    CLOCKS,
    EXCEPTIONS,
    INJECT_AT,
    WEIRD,
    FuzzBackend,
    Scenario,
    random_caps,
    random_plan,
    run_scenario,
)
from visgrasp.control.mock import MockBackend
from visgrasp.control.sim import DEFAULT_ACTUATORS, OBJECTS, default_capabilities
from visgrasp.control.types import Capabilities, GloveState, Lifecycle
from visgrasp.errors import ConfigError, PlanningError
from visgrasp.records import FINGERS, GraspPlan

CAPS = default_capabilities()
SHORT = dict(open_s=0.004, settle_s=0.004, lift_s=0.05, hold_s=0.05, release_s=0.01)


@pytest.fixture(autouse=True)
def _quiet_controller_logs(caplog):
    caplog.set_level(logging.CRITICAL, logger="visgrasp.control")


def sound_plan(cap_n: float = 12.0, force_n: float = 3.0, **changes):
    fields = dict(
        grasp_type="cylinder",
        finger_forces_n={f: force_n for f in FINGERS},
        thumb_torque_nmm=42.0 * force_n * 4,
        friction_coefficient=0.35,
        mass_g=188.0,
        material="glass",
        safety_factor=1.5,
        required_total_normal_n=10.0,
        force_cap_n=cap_n,
        capped=False,
        contact_fingers=list(FINGERS),
        gravity_in_glove=None,
    )
    fields.update(changes)
    return GraspPlan.model_construct(**fields)


def assert_released(res):
    assert res.ok, (res.violations[:3], res.force_left, res.active_after_fault, res.unexpected)


# -- the property -----------------------------------------------------------------------------

config_values = {
    "step_growth": st.one_of(st.floats(1.0, 100.0), st.sampled_from(WEIRD)),
    "step_interval_s": st.one_of(st.floats(1e-4, 0.05), st.sampled_from(WEIRD)),
    "force_step_n": st.one_of(st.floats(1e-3, 50.0), st.sampled_from(WEIRD)),
    "max_force_n": st.one_of(st.none(), st.floats(0.2, 20.0), st.sampled_from(WEIRD)),
    "stale_s": st.one_of(st.floats(0.005, 0.1), st.sampled_from(WEIRD)),
    "fusion": st.sampled_from(["and", "or", "xor", 1]),
    "mode": st.sampled_from(["vision", "baseline", "other"]),
}


@st.composite
def scenarios(draw):
    rng = random.Random(draw(st.integers(0, 2**32 - 1)))
    caps = random_caps(rng)
    config = dict(SHORT, close_timeout_s=0.5, simulated_watchdog_s=5.0)
    for key in draw(st.lists(st.sampled_from(sorted(config_values)), max_size=3, unique=True)):
        config[key] = draw(config_values[key])
    mode = config.get("mode", "vision")
    plan = random_plan(rng, weird_p=draw(st.sampled_from([0.0, 0.0, 0.05, 0.3])))
    ticks = int(0.6 / caps.control_period_s)
    return Scenario(
        caps=caps,
        mode=mode if isinstance(mode, str) else "vision",
        plan=plan if mode != "baseline" or draw(st.booleans()) else None,
        grasp_type=draw(st.sampled_from(["cylinder", "tip", "tripod", "spherical", "fist"])),
        config=config,
        max_duration_s=draw(
            st.one_of(
                st.just(0.6), st.floats(0.01, 0.6), st.sampled_from([0.0, math.nan, math.inf, "1"])
            )
        ),
        clock=draw(st.sampled_from(CLOCKS)),
        clock_tick=draw(st.integers(0, ticks)),
        jump_s=draw(st.sampled_from([0.003, 0.5, 1e6])),
        inject=draw(st.sampled_from(INJECT_AT)),
        inject_tick=draw(st.integers(1, ticks)),
        exception=draw(st.sampled_from(EXCEPTIONS)),
        plant_seed=rng.getrandbits(32),
        slip_p=draw(st.sampled_from([0.0, 0.02, 0.3, 1.0])),
        spike_p=draw(st.sampled_from([0.0, 0.05])),
        stale_p=draw(st.sampled_from([0.0, 0.1])),
        device_fault_tick=draw(st.one_of(st.none(), st.integers(1, ticks))),
    )


@settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(scenarios())
def test_no_controller_exception_leaves_a_backend_active_with_force(scenario):
    assert_released(run_scenario(scenario))


def test_the_property_detects_force_left_applied(monkeypatch):
    # The check is not vacuous: with the safe state disabled, an injected fault leaves force on.
    monkeypatch.setattr(FuzzBackend, "_send_safe", lambda self, reason: None)
    scn = Scenario(
        caps=CAPS,
        plan=sound_plan(),
        config=dict(SHORT, hold_s=0.5),
        inject="read",
        inject_tick=60,
        exception=OSError,
        slip_p=0.0,
    )
    res = run_scenario(scn)
    assert res.commands > 0 and res.force_left


# -- issue 8 reproducers ----------------------------------------------------------------------


class SlippingAtTheCap(FuzzBackend):
    """Once lifted, the SEAs read alternately full and 30% of their targets: a slip that never
    stops, whatever force is added."""

    def _read(self):
        state = super()._read()
        if self._lifted and self.tick % 2:
            state = GloveState(
                state.timestamp_s,
                tuple(0.3 * v for v in state.efforts),
                state.joint_deg,
                tuple(0.3 * v for v in state.fsr_n),
            )
        return state


@pytest.mark.parametrize(
    "changes, duration_s, overflow_after",
    [
        (dict(step_growth=10.0), 40.0, 309),  # 10 ** 309 overflows
        (dict(step_interval_s=0.002), 40.0, 1751),  # 1.5 ** 1751 overflows
        (dict(), 60.0, 1751),  # the defaults, with a long grasp
    ],
)
def test_force_steps_never_overflow_when_slip_continues_at_the_cap(
    changes, duration_s, overflow_after
):
    # 10 ms periods keep the test fast; the slip lasts long enough for the old step arithmetic
    # (force_step_n * step_growth ** steps) to overflow.
    cfg = ControllerConfig(**SHORT, close_timeout_s=0.5, **changes)
    scn = Scenario(caps=default_capabilities(0.01), plan=sound_plan(), slip_p=0.0)
    b = SlippingAtTheCap(scn)
    b.configure()
    b.activate()
    ctl = SlipController(b, cfg)
    glog = ctl.run(scn.plan, max_duration_s=duration_s)
    assert glog.outcome == "fault" and glog.error == f"grasp exceeded {duration_s:g} s", glog.error
    assert glog.cap_reached and glog.slip_events == 1 and ctl._steps_this_slip > overflow_after
    assert b.applied == [0.0] * 7 and b.lifecycle is Lifecycle.ERROR


def test_force_step_stays_at_the_cap_for_thousands_of_steps():
    with MockBackend(OBJECTS["wine glass"]) as g:
        ctl = SlipController(g, ControllerConfig(step_growth=100.0))
        ctl.prepare(sound_plan(cap_n=12.0))
        for k in range(5000):
            ctl._add_force(k * 0.02)
        assert ctl.cap_reached
        assert ctl.targets == list(ctl.effort_caps[:1]) + [12.0] * 5 + [0.0]
        assert all(math.isfinite(v) for v in ctl.targets)


@pytest.mark.parametrize(
    "forces, match",
    [
        ({"thumb": "5", "index": 1.0}, "force of 'thumb' is not a number: '5'"),
        ({"thumb": True, "index": 1.0}, "force of 'thumb' is not a number: True"),
        ({"thumb": 1.0, "index": math.nan}, "force of 'index' is not finite"),
        (
            {"thumb": 13.0, "index": 1.0},
            r"force of 'thumb' \(13 N\) exceeds the plan's own cap 12 N",
        ),
    ],
)
def test_unvalidated_plans_are_refused_before_anything_is_sent(forces, match):
    plan = sound_plan(finger_forces_n=forces)
    with MockBackend(OBJECTS["wine glass"]) as g:
        with pytest.raises(PlanningError, match=match):
            SlipController(g, ControllerConfig(**SHORT)).run(plan)
        assert g.commands == [] and g.world.target_effort == [0.0] * 7


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(mass_g="heavy"), "field 'mass_g' is invalid"),
        (dict(safety_factor=math.nan), "field 'safety_factor' is invalid"),
        (dict(contact_fingers="thumb"), "contact_fingers must be a list"),
        (
            dict(finger_forces_n={"thumb": 0.0, "index": 0.0}),
            "no force to any of its contact fingers",
        ),
    ],
)
def test_every_field_of_a_plan_is_validated_at_entry(changes, match):
    with MockBackend(OBJECTS["wine glass"]) as g:
        with pytest.raises(PlanningError, match=match):
            SlipController(g, ControllerConfig(**SHORT)).run(sound_plan(**changes))
        assert g.commands == []


def test_a_plan_built_without_validation_completes_and_logs():
    # Before: to_log() raised after the grasp, because the log re-validated the raw plan.
    plan = sound_plan(force_n=2.0)
    with MockBackend(OBJECTS["wine glass"]) as g:
        glog = SlipController(g, ControllerConfig(**SHORT)).run(plan)
        assert g.world.target_effort == [0.0] * 7
    assert glog.outcome in ("held", "lost", "fault")
    assert isinstance(glog.plan, GraspPlan) and glog.plan.finger_forces_n["index"] == 2.0
    assert GraspPlan.model_validate(glog.plan.model_dump()) == glog.plan
    assert type(glog).from_json(glog.to_json()).plan == glog.plan


@pytest.mark.parametrize(
    "clock", ["constant", "nan", "inf", "backwards", "freeze", "none", "string", "raise"]
)
@pytest.mark.parametrize("at_tick", [0, 40])
def test_a_broken_backend_clock_ends_the_grasp_in_the_safe_state(clock, at_tick):
    scn = Scenario(
        caps=CAPS,
        plan=sound_plan(),
        config=dict(SHORT, hold_s=5.0),
        max_duration_s=10.0,
        clock=clock,
        clock_tick=at_tick,
        slip_p=0.0,
    )
    res = run_scenario(scn)
    assert_released(res)
    assert res.outcome == "fault"
    assert res.ticks < 100, res.ticks  # detected within stale_s (25 periods), not after 10 s
    assert "clock" in res.error


def test_the_loop_is_bounded_by_ticks_when_the_clock_creeps():
    # A clock that advances, but far too slowly for the time bound to end the grasp.
    class Creeping(FuzzBackend):
        def now(self):
            return self.tick * 1e-9

    scn = Scenario(
        caps=CAPS,
        plan=sound_plan(),
        config=dict(SHORT, hold_s=100.0, stale_s=1.0),
        max_duration_s=0.5,
        slip_p=0.0,
    )
    b = Creeping(scn)
    b.configure()
    b.activate()
    glog = SlipController(b, ControllerConfig(**scn.config)).run(scn.plan, max_duration_s=0.5)
    assert glog.outcome == "fault" and "control periods" in glog.error
    assert b.tick <= int(0.5 * 1.05 / CAPS.control_period_s) + 11
    assert b.applied == [0.0] * 7 and b.lifecycle is Lifecycle.ERROR


@pytest.mark.parametrize("where", ["read", "write", "now", "state"])
@pytest.mark.parametrize("exc", [OSError, ZeroDivisionError, OverflowError, TypeError, MemoryError])
def test_any_exception_inside_the_loop_lands_in_the_safe_state(where, exc):
    scn = Scenario(
        caps=CAPS,
        plan=sound_plan(),
        config=dict(SHORT, hold_s=1.0),
        inject=where,
        inject_tick=80,
        exception=exc,
        slip_p=0.0,
    )
    res = run_scenario(scn)
    assert_released(res)
    assert res.outcome == "fault" and exc.__name__ in res.error


def test_keyboard_interrupt_releases_the_glove_then_propagates():
    scn = Scenario(
        caps=CAPS,
        plan=sound_plan(),
        config=dict(SHORT, hold_s=1.0),
        inject="read",
        inject_tick=80,
        exception=KeyboardInterrupt,
        slip_p=0.0,
    )
    b = FuzzBackend(scn)
    b.configure()
    b.activate()
    ctl = SlipController(b, ControllerConfig(**scn.config))
    with pytest.raises(KeyboardInterrupt):
        ctl.run(scn.plan)
    assert b.applied == [0.0] * 7 and b.lifecycle is Lifecycle.ERROR
    assert ctl.outcome == "fault" and "KeyboardInterrupt" in ctl.error


# -- configuration ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("step_growth", math.inf, "'step_growth'"),
        ("step_growth", 1e6, "'step_growth'"),
        ("force_step_n", math.nan, "'force_step_n'"),
        ("hold_s", 1e300, "'hold_s'"),
        ("watchdog_s", -1.0, "'watchdog_s'"),
        ("lift_s", "soon", "'lift_s'"),
        ("nonsense", 1, "'nonsense'"),
    ],
)
def test_bad_controller_configs_are_one_line_config_errors(field, value, match):
    with pytest.raises(ConfigError, match=match) as info:
        ControllerConfig(**{field: value})
    assert "\n" not in str(info.value)
    cfg = ControllerConfig()
    if field != "nonsense":
        with pytest.raises(ConfigError, match=match):
            setattr(cfg, field, value)
        # A config built without validation is re-validated by the controller.
        raw = ControllerConfig.model_construct(**{**ControllerConfig().model_dump(), field: value})
        with MockBackend() as g, pytest.raises(ConfigError, match=match):
            SlipController(g, raw)


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf, "10", True, 1e9])
def test_bad_max_duration_is_refused_before_anything_is_sent(value):
    with MockBackend(OBJECTS["wine glass"]) as g:
        with pytest.raises(ConfigError, match="max_duration_s must be"):
            SlipController(g).run(sound_plan(), max_duration_s=value)
        assert g.commands == []


def test_a_backend_without_actuators_for_the_contact_fingers_is_refused():
    caps = Capabilities(tuple(a for a in DEFAULT_ACTUATORS if a.finger in (None, "ring", "little")))
    with MockBackend(OBJECTS["metal spoon"], capabilities=caps) as g:
        with pytest.raises(PlanningError, match="would press"):
            SlipController(g, ControllerConfig.baseline()).run(grasp_type="tip")
        assert g.commands == []
