"""Lifecycle of HardwareBackend (on the mock): transitions, context manager, ERROR and its safe state."""

from __future__ import annotations

import math

import pytest

from visgrasp.control.backend import check_command
from visgrasp.control.mock import MockBackend
from visgrasp.control.sim import DEFAULT_ACTUATORS, OBJECTS, default_capabilities
from visgrasp.control.types import (
    ActuatorKind,
    ActuatorSpec,
    Capabilities,
    Command,
    CommandMode,
    Lifecycle,
    Phase,
)
from visgrasp.errors import HardwareError

TORQUE_MAX = DEFAULT_ACTUATORS[0].max_effort
FORCE_MAX = DEFAULT_ACTUATORS[2].max_effort


def effort(glove, value):
    return Command(CommandMode.EFFORT, (value,) * glove.capabilities.n_actuators, Phase.HOLD)


def test_lifecycle_transitions():
    g = MockBackend()
    assert g.lifecycle is Lifecycle.UNCONFIGURED
    with pytest.raises(HardwareError, match="before configure"):
        _ = g.capabilities  # the property raises before configure()
    with pytest.raises(HardwareError, match="cannot activate .* unconfigured"):
        g.activate()
    caps = g.configure()
    assert g.lifecycle is Lifecycle.INACTIVE and caps.n_actuators == 7
    with pytest.raises(HardwareError, match="cannot write"):
        g.write(effort(g, 1.0))
    g.activate()
    assert g.lifecycle is Lifecycle.ACTIVE
    sent = g.write(effort(g, 1.0))
    assert sent.seq == 1
    assert g.write(effort(g, 1.0)).seq == 2
    g.deactivate()
    assert g.lifecycle is Lifecycle.INACTIVE
    assert g.world.target_effort == [0.0] * 7  # deactivate releases
    g.shutdown()
    assert g.lifecycle is Lifecycle.FINALIZED
    with pytest.raises(HardwareError, match="finalized"):
        g.read()


def test_context_manager_releases_and_finalizes():
    with MockBackend(OBJECTS["wine glass"]) as g:
        assert g.lifecycle is Lifecycle.ACTIVE
        g.write(effort(g, 2.0))
        g.read()
        world = g.world
    assert g.lifecycle is Lifecycle.FINALIZED
    assert world.target_effort == [0.0] * 7


def test_configure_failure_enters_error_and_recover():
    g = MockBackend(fail_configure=True)
    with pytest.raises(HardwareError, match="configure failed: mock configured to fail"):
        g.configure()
    assert g.lifecycle is Lifecycle.ERROR
    g.recover()
    assert g.lifecycle is Lifecycle.UNCONFIGURED


@pytest.mark.parametrize(
    "targets, problem",
    [
        (
            (TORQUE_MAX + 0.5,) + (0.0,) * 6,
            f"thumb_rotation' effort {TORQUE_MAX + 0.5:g} N.mm outside",
        ),
        ((0.0, 0.0, FORCE_MAX + 0.5, 0.0, 0.0, 0.0, 0.0), "index.*outside"),
        ((0.0, 0.0, -0.1, 0.0, 0.0, 0.0, 0.0), "index.*outside"),
        ((0.0, 0.0, math.nan, 0.0, 0.0, 0.0, 0.0), "nan"),
        ((0.0, 0.0, math.inf, 0.0, 0.0, 0.0, 0.0), "inf"),
        ((0.0,) * 6, "6 targets for 7"),
    ],
)
def test_backend_refuses_out_of_limit_commands_and_goes_safe(targets, problem):
    g = MockBackend()
    g.configure()
    g.activate()
    g.write(effort(g, 1.0))
    with pytest.raises(HardwareError, match=problem):
        g.write(Command(CommandMode.EFFORT, targets))
    assert g.lifecycle is Lifecycle.ERROR
    assert g.world.target_effort == [0.0] * 7  # the refused command never reached the actuators
    assert all(c.targets != targets for c in g.commands)
    assert g.safe_commands == 1


def test_disconnect_lands_in_safe_error_state():
    g = MockBackend(OBJECTS["wine glass"])
    g.configure()
    g.activate()
    g.inject_fault("disconnect", at_s=0.01)
    g.write(effort(g, 2.0))
    for _ in range(4):
        g.read()
    with pytest.raises(HardwareError, match="read failed: OSError: simulated disconnect"):
        for _ in range(10):
            g.read()
    assert g.lifecycle is Lifecycle.ERROR
    assert "disconnect" in g.error
    assert g.world.target_effort == [0.0] * 7
    with pytest.raises(HardwareError, match="cannot write .* error"):
        g.write(effort(g, 1.0))
    g.recover()
    g.configure()
    assert g.lifecycle is Lifecycle.INACTIVE


def test_emergency_stop_is_idempotent_and_blocks_writes():
    g = MockBackend()
    g.configure()
    g.activate()
    g.write(effort(g, 3.0))
    g.emergency_stop("test")
    g.emergency_stop("again")
    assert g.lifecycle is Lifecycle.ERROR and g.error == "emergency stop: test"
    assert g.safe_state_count == 1
    with pytest.raises(HardwareError):
        g.write(effort(g, 1.0))


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(max_effort=0.0), "max_effort"),
        (dict(max_effort=math.nan), "max_effort"),
        (dict(max_rate=-1.0), "max_rate"),
        (dict(finger="toe"), "unknown finger"),
        (dict(min_deg=10.0, max_deg=5.0), "joint range"),
        (dict(name=""), "name"),
    ],
)
def test_actuator_spec_rejects_bad_limits(kw, match):
    base = dict(name="a", kind=ActuatorKind.FORCE, finger="index", max_effort=1.0, max_rate=1.0)
    base.update(kw)
    with pytest.raises(HardwareError, match=match):
        ActuatorSpec(**base)


def test_capabilities_checks():
    a = default_capabilities().actuators
    with pytest.raises(HardwareError, match="unique"):
        Capabilities((a[0], a[0]))
    with pytest.raises(HardwareError, match="1..32"):
        Capabilities(())
    with pytest.raises(HardwareError, match="control period"):
        Capabilities(a, control_period_s=0.0)
    with pytest.raises(HardwareError, match="no actuator named"):
        default_capabilities().index("elbow")


def test_check_command_accepts_the_limits_themselves():
    caps = default_capabilities()
    assert check_command(Command(CommandMode.EFFORT, caps.max_efforts()), caps) is None
    assert check_command(Command(CommandMode.POSITION, (0.0,) * 7), caps) is None
    assert "angle 95" in check_command(Command(CommandMode.POSITION, (95.0,) + (0.0,) * 6), caps)


def test_command_rejects_non_numbers():
    with pytest.raises(HardwareError, match="sequence of numbers"):
        Command(CommandMode.EFFORT, ("x",))
