"""Safety: the gate clamps and rate-limits, the watchdog fires within its period, and no sequence
of plans and sensor readings ever makes a command exceed the backend's limits (hypothesis)."""

from __future__ import annotations

import math
import threading
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from visgrasp.control.backend import check_command
from visgrasp.control.controller import ControllerConfig, SlipController
from visgrasp.control.mock import MockBackend
from visgrasp.control.safety import SafetyGate, Watchdog, targets_from_plan
from visgrasp.control.sim import DEFAULT_ACTUATORS, OBJECTS
from visgrasp.control.types import (
    ActuatorSpec,
    Capabilities,
    Command,
    CommandMode,
    Fault,
    GloveState,
    Lifecycle,
    Phase,
)
from visgrasp.errors import PlanningError
from visgrasp.records import FINGERS, GraspPlan
from visgrasp.sim.trials import equilibrium_plan

CAPS = Capabilities(DEFAULT_ACTUATORS)


# -- SafetyGate -------------------------------------------------------------------------------


def test_gate_replaces_non_finite_targets_by_zero_and_logs():
    g = SafetyGate(CAPS)
    cmd = g.apply(
        CommandMode.EFFORT, [math.nan, math.inf, 1.0, -math.inf, 0.0, 0.0, 0.0], Phase.HOLD, 0.0
    )
    assert (cmd.targets[0], cmd.targets[1], cmd.targets[3]) == (0.0, 0.0, 0.0)
    assert cmd.targets[2] == pytest.approx(80.0 * 0.002)  # first command: one period of max_rate
    kinds = [e.kind for e in g.events]
    assert kinds.count("non-finite") == 3


def test_gate_clamps_to_limits_and_caps():
    g = SafetyGate(CAPS, caps_override=(100.0, 3.0, 3.0, 3.0, 3.0, 3.0, 0.0))
    g.reset(CAPS.max_efforts(), 0.0)  # start high so that the rate limit does not interfere
    cmd = g.apply(CommandMode.EFFORT, [5000.0, 9.0, 2.0, -1.0, 3.0, 4.0, 10.0], Phase.HOLD, 0.002)
    assert cmd.targets == (100.0, 3.0, 2.0, 0.0, 3.0, 3.0, 0.0)
    assert sum(e.kind == "command-clamped" for e in g.events) == 5


def test_gate_rate_limits_rises_but_not_releases():
    g = SafetyGate(CAPS)
    g.reset(None, 0.0)
    cmd = g.apply(CommandMode.EFFORT, [0.0, 10.0, 10.0, 0.0, 0.0, 0.0, 0.0], Phase.CLOSE, 0.01)
    assert cmd.targets[1] == pytest.approx(80.0 * 0.01)  # max_rate 80 N/s x 10 ms
    g.reset((0.0, 10.0, 10.0, 0.0, 0.0, 0.0, 0.0), 0.02)
    down = g.apply(CommandMode.EFFORT, [0.0] * 7, Phase.HOLD, 0.021)
    assert down.targets == (0.0,) * 7
    rel = g.apply(CommandMode.RELEASE, [9.0] * 7, Phase.RELEASE, 0.022)
    assert rel.mode is CommandMode.RELEASE and rel.targets == (0.0,) * 7


def test_gate_clamps_joint_angles():
    g = SafetyGate(CAPS)
    cmd = g.apply(
        CommandMode.POSITION, [120.0, -5.0, 45.0, 45.0, 45.0, 45.0, -40.0], Phase.OPEN, 0.0
    )
    assert cmd.targets == (90.0, 0.0, 45.0, 45.0, 45.0, 45.0, -30.0)


def test_targets_from_plan_uses_the_backend_layout():
    plan = equilibrium_plan(48, 0.35, "tip")
    targets, contact, events = targets_from_plan(plan, CAPS, 42.0)
    assert contact == ("thumb", "index")
    names = CAPS.names
    assert targets[names.index("index")] == pytest.approx(plan.finger_forces_n["index"])
    assert targets[names.index("thumb_rotation")] == pytest.approx(plan.thumb_torque_nmm)
    assert targets[names.index("middle")] == 0.0 and targets[names.index("thumb_abduction")] == 0.0
    assert events == []
    # A smaller glove (limits from its capabilities, not from constants) clamps the same plan.
    small = Capabilities(
        tuple(
            ActuatorSpec(a.name, a.kind, a.finger, a.max_effort / 10, a.max_rate)
            for a in DEFAULT_ACTUATORS
        )
    )
    t2, _, ev2 = targets_from_plan(equilibrium_plan(512, 0.3, "tip"), small, 42.0)
    assert all(v <= a.max_effort for v, a in zip(t2, small.actuators))
    assert ev2 and all(e.kind == "plan-clamped" for e in ev2)


# -- Watchdog ---------------------------------------------------------------------------------


def test_watchdog_fires_within_its_period_after_the_last_kick():
    fired = threading.Event()
    reasons = []

    def on_timeout(reason):
        reasons.append(reason)
        fired.set()

    dog = Watchdog(0.1, on_timeout, "test loop").start()
    try:
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:  # kicked every 10 ms: must not fire (timeout 100 ms)
            dog.kick()
            time.sleep(0.01)
        assert not fired.is_set()
        last_kick = time.monotonic()
        dog.kick()
        assert fired.wait(1.0)
        latency = dog.fired_at - last_kick
        # 1.25 x timeout by construction, plus scheduling jitter on a loaded 2-core machine.
        assert 0.1 <= latency <= 0.1 * 1.25 + 0.08, latency
        assert "test loop stalled" in reasons[0]
    finally:
        dog.stop()


def test_watchdog_puts_the_mock_in_its_safe_state():
    g = MockBackend()
    g.configure()
    g.activate()
    g.write(Command(CommandMode.EFFORT, (0.0, 2.0, 2.0, 0.0, 0.0, 0.0, 0.0)))
    with Watchdog(0.02, g.emergency_stop) as dog:
        time.sleep(0.15)
    assert dog.fired and g.lifecycle is Lifecycle.ERROR
    assert g.world.target_effort == [0.0] * 7


def test_watchdog_rejects_a_bad_timeout():
    with pytest.raises(PlanningError, match="watchdog timeout"):
        Watchdog(0.0, print)


# -- the property -----------------------------------------------------------------------------


class RecordingBackend:
    """Just enough of a backend for SlipController.step: capabilities and emergency_stop."""

    simulated = True

    def __init__(self, caps: Capabilities) -> None:
        self.capabilities = caps
        self.stops: list[str] = []
        self.lifecycle = Lifecycle.ACTIVE

    def emergency_stop(self, reason: str) -> None:
        self.stops.append(reason)


def assert_within_limits(
    commands: list[tuple[float, Command]], caps: Capabilities, cap_n: float | None
) -> None:
    prev_t, prev = None, None
    for t, cmd in commands:
        assert check_command(cmd, caps) is None, check_command(cmd, caps)
        for i, (spec, v) in enumerate(zip(caps.actuators, cmd.targets)):
            assert math.isfinite(v), (spec.name, v)
            if cmd.mode is CommandMode.EFFORT:
                assert 0.0 <= v <= spec.max_effort, (spec.name, v, spec.max_effort)
                if cap_n is not None and spec.unit == "N" and spec.finger != "thumb":
                    assert v <= cap_n + 1e-9, (spec.name, v, cap_n)
                if prev is not None and prev.mode is CommandMode.EFFORT:
                    rise = v - prev.targets[i]
                    assert rise <= spec.max_rate * (t - prev_t) + 1e-9, (
                        spec.name,
                        rise,
                        t - prev_t,
                    )
            elif cmd.mode is CommandMode.RELEASE:
                assert v == 0.0
        prev_t, prev = t, cmd


weird = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(0.0, 20.0),
    st.sampled_from([0.0, 1e-12, 1e9, -1.0, math.nan, math.inf]),
)
limits = st.floats(0.5, 20.0)
# Mostly a plant that follows the controller (so that grasps reach LIFT, HOLD and RECOVER), with
# slips (factor < 1), overshoots and arbitrary readings mixed in.
factor = st.one_of(st.just(1.0), st.floats(0.95, 1.05), st.floats(0.5, 0.9), st.floats(0.0, 1.3))


@st.composite
def scenarios(draw):
    max_n = draw(st.lists(limits, min_size=len(DEFAULT_ACTUATORS), max_size=len(DEFAULT_ACTUATORS)))
    acts = tuple(
        ActuatorSpec(
            a.name,
            a.kind,
            a.finger,
            m * (42.0 if a.unit == "N*mm" else 1.0),
            draw(st.floats(1.0, 500.0)),
        )
        for a, m in zip(DEFAULT_ACTUATORS, max_n)
    )
    caps = Capabilities(acts, control_period_s=draw(st.sampled_from([0.001, 0.002, 0.01])))
    plan_fields = equilibrium_plan(
        188, 0.35, draw(st.sampled_from(["cylinder", "tip", "tripod", "spherical"]))
    ).model_dump()
    plan_fields["finger_forces_n"] = {f: draw(weird) for f in FINGERS}
    plan_fields["thumb_torque_nmm"] = draw(weird)
    plan_fields["force_cap_n"] = draw(st.one_of(st.floats(0.1, 30.0), weird))
    plan = GraspPlan.model_construct(**plan_fields)
    mode = draw(st.sampled_from(["vision", "baseline"]))
    cfg_cap = draw(st.one_of(st.none(), st.floats(0.2, 15.0)))
    readings = draw(
        st.lists(
            st.tuples(
                factor,
                factor,
                st.integers(0, 40),
                weird,
                st.sampled_from([0.0, 0.0, 0.0, 0.001, 0.02]),
                st.booleans() if draw(st.booleans()) else st.just(False),
            ),
            min_size=60,
            max_size=500,
        )
    )
    return caps, plan, mode, cfg_cap, readings


def drive(caps, plan, mode, cfg_cap, readings, gate_bug: bool = False, target_bug=None):
    b = RecordingBackend(caps)
    cfg = ControllerConfig(
        mode=mode, max_force_n=cfg_cap, open_s=0.004, settle_s=0.004, lift_s=0.2, hold_s=0.2
    )
    ctl = SlipController(b, cfg)
    try:
        # A baseline grasp takes no forces from the plan, so it gets none (an invalid plan would
        # be refused at entry and leave nothing to check).
        ctl.prepare(plan if mode == "vision" else None, grasp_type="cylinder")
    except PlanningError:
        return ctl, [], None  # refused: nothing is ever sent
    n = caps.n_actuators
    commands: list[tuple[float, Command]] = []
    last = [0.0] * n
    t = 0.0
    for k, (factor, fsr_factor, spike_at, spike, dt, stale) in enumerate(readings):
        t += dt if dt > 0 else caps.control_period_s
        eff = [v * factor for v in ctl.targets] if k % 7 else [v * factor for v in last]
        if spike_at < n:
            eff[spike_at] = spike
        fsr = [fsr_factor * (sum(ctl.targets[1:6]) / 5.0)] * 5
        state = GloveState(
            t if not stale else max(0.0, t - 0.5), tuple(eff), (0.0,) * n, tuple(fsr)
        )
        if target_bug is not None and k == len(readings) // 2:
            ctl.targets[2] = target_bug  # a bug in the state machine
        cmd = ctl.step(state, t)
        if cmd is None:
            break
        commands.append((t, cmd))
        last = list(cmd.targets) if cmd.mode is CommandMode.EFFORT else [0.0] * n
    cap = min(cfg_cap or math.inf, plan.force_cap_n if mode == "vision" else math.inf)
    return ctl, commands, (cap if math.isfinite(cap) else None)


@settings(
    max_examples=80,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(scenarios())
def test_no_sequence_of_plans_and_readings_exceeds_the_limits(scenario):
    caps, plan, mode, cfg_cap, readings = scenario
    ctl, commands, cap = drive(caps, plan, mode, cfg_cap, readings)
    assert_within_limits(commands, caps, cap)


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(scenarios(), st.sampled_from([1e9, math.nan, math.inf, -5.0]))
def test_a_state_machine_bug_is_still_clamped(scenario, bug):
    caps, plan, mode, cfg_cap, readings = scenario
    _, commands, cap = drive(caps, plan, mode, cfg_cap, readings, target_bug=bug)
    assert_within_limits(commands, caps, cap)


def test_the_property_check_can_fail_without_the_gate(monkeypatch):
    # The same check on the same scenario, with the gate disabled: the bug now reaches the output.
    def no_gate(self, mode, targets, phase, t_s):
        return Command(
            mode, tuple(float(v) if math.isfinite(float(v)) else 0.0 for v in targets), phase
        )

    plan = equilibrium_plan(188, 0.35, "cylinder")
    readings = [(1.0, 1.0, 99, 0.0, 0.002, False)] * 300
    _, ok_cmds, cap = drive(CAPS, plan, "vision", None, readings, target_bug=1e9)
    assert_within_limits(ok_cmds, CAPS, cap)
    monkeypatch.setattr(SafetyGate, "apply", no_gate)
    _, bad_cmds, cap = drive(CAPS, plan, "vision", None, readings, target_bug=1e9)
    with pytest.raises(AssertionError):
        assert_within_limits(bad_cmds, CAPS, cap)


def test_device_faults_stop_the_controller():
    b = RecordingBackend(CAPS)
    ctl = SlipController(b, ControllerConfig.baseline())
    ctl.prepare(grasp_type="tip")
    st_ = GloveState(0.0, (0.0,) * 7, (0.0,) * 7, (0.0,) * 5, faults=Fault.STUCK_ACTUATOR)
    assert ctl.step(st_, 0.0) is None
    assert ctl.outcome == "fault" and "STUCK_ACTUATOR" in b.stops[0]


def test_full_mock_runs_never_exceed_limits_or_plan_caps():
    for name in ("water bottle", "plastic spoon", "apple"):
        obj = OBJECTS[name]
        plan = equilibrium_plan(obj.total_g * 3, obj.friction / 2, obj.grasp_type, force_cap_n=4.0)
        with MockBackend(obj) as g:
            SlipController(g).run(plan)
            t = [k * g.capabilities.control_period_s for k in range(len(g.commands))]
            assert_within_limits(list(zip(t, g.commands)), g.capabilities, 4.0)
