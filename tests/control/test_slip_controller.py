"""SlipController on the mock: holds known objects, drops them under a low cap, slip recovery,
plan rejection and clamping, fault injection, and the grasp log."""

from __future__ import annotations

import json
import math

import pytest

from visgrasp.control.controller import ControllerConfig, SlipController
from visgrasp.control.log import GraspLog
from visgrasp.control.mock import MockBackend
from visgrasp.control.sim import DEFAULT_ACTUATORS, OBJECTS, SimObject
from visgrasp.control.types import Lifecycle
from visgrasp.errors import HardwareError, PlanningError
from visgrasp.records import GraspPlan
from visgrasp.sim.trials import equilibrium_plan, run_trial


def true_plan(obj: SimObject, **kw) -> GraspPlan:
    return equilibrium_plan(
        obj.total_g,
        obj.friction,
        obj.grasp_type,
        force_cap_n=min(10.0, 0.9 * obj.crush_force_n),
        **kw,
    )


@pytest.mark.parametrize(
    "name", ["water bottle", "wine glass", "plastic spoon", "metal spoon", "apple", "cell phone"]
)
def test_holds_objects_of_known_mass_and_friction(name):
    obj = OBJECTS[name]
    plan = true_plan(obj)
    res, glog = run_trial(obj, plan, seed=3, keep_log=True)
    assert res.success, (res, glog.events[-5:])
    assert res.outcome == "held" and res.controller_outcome == "held"
    # Never above the plan's cap per fingertip.
    for name_, peak, unit in zip(glog.actuator_names, glog.peak_command, glog.actuator_units):
        if unit == "N":
            assert peak <= plan.force_cap_n + 1e-9, name_


@pytest.mark.parametrize("name", ["water bottle", "wine glass", "ceramic cup"])
def test_drops_objects_when_the_cap_is_too_low(name):
    obj = OBJECTS[name]
    plan = true_plan(obj, safety_factor=1.0)
    # A cap at 40% of what equilibrium needs: slip recovery cannot reach a holding force.
    low = 0.4 * plan.finger_forces_n["index"]
    res, glog = run_trial(
        obj, None, mode="baseline", seed=1, keep_log=True, config=ControllerConfig(max_force_n=low)
    )
    assert not res.success
    assert res.outcome == "dropped"
    assert glog.cap_reached or glog.force_steps > 0
    assert max(glog.peak_command[2:6]) <= low + 1e-9  # fingertip actuators never above the cap


def test_slip_is_detected_and_force_added_from_the_baseline():
    obj = OBJECTS["water bottle"]  # the paper's slip-grasp raised its force too (Table 5)
    res, glog = run_trial(obj, None, mode="baseline", seed=0, keep_log=True)
    assert res.success
    assert glog.slip_events >= 1 and glog.force_steps >= 1
    assert glog.initial_targets[glog.actuator_names.index("index")] == pytest.approx(2.0)
    assert glog.initial_targets[glog.actuator_names.index("thumb_rotation")] == pytest.approx(200.0)
    assert glog.final_targets[glog.actuator_names.index("index")] > 2.0
    kinds = [e.kind for e in glog.events]
    assert "force-step" in kinds
    assert any(p == "RECOVER" for p in glog.phase)


@pytest.mark.parametrize("seed", range(4))
def test_no_false_slip_when_the_grip_is_ample(seed):
    obj = OBJECTS["metal cup"]
    plan = equilibrium_plan(obj.total_g, obj.friction, obj.grasp_type, safety_factor=2.5)
    res, glog = run_trial(obj, plan, seed=seed, keep_log=True)
    assert res.success
    assert glog.slip_events == 0 and glog.force_steps == 0


def test_baseline_squeezes_out_the_plastic_spoon_vision_does_not():
    obj = OBJECTS["plastic spoon"]
    base, _ = run_trial(obj, None, mode="baseline", seed=0)
    vis, _ = run_trial(obj, true_plan(obj), seed=0)
    assert not base.success and base.outcome == "squeezed-out"
    assert vis.success


def test_object_failing_while_closing_is_lost_not_a_fault():
    res, glog = run_trial(OBJECTS["plastic fork"], None, mode="baseline", seed=0, keep_log=True)
    assert res.outcome == "squeezed-out" and glog.outcome == "lost" and glog.error is None
    assert any("while closing" in e.message for e in glog.events)
    assert "LIFT" not in glog.phase


def test_phases_follow_the_state_machine():
    obj = OBJECTS["metal spoon"]
    _, glog = run_trial(obj, true_plan(obj), seed=0, keep_log=True)
    order = []
    for p in glog.phase:
        if not order or order[-1] != p:
            order.append(p)
    assert order[:4] == ["OPEN", "CLOSE", "LIFT", "HOLD"]
    assert order[-1] in ("RELEASE", "DONE")


def bad_plan(**changes) -> GraspPlan:
    good = equilibrium_plan(188, 0.35, "cylinder").model_dump()
    good.update(changes)
    return GraspPlan.model_construct(**good)


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(finger_forces_n={"thumb": math.nan, "index": 1.0}), "force of 'thumb' is not finite"),
        (dict(finger_forces_n={"thumb": 1.0, "index": math.inf}), "force of 'index' is not finite"),
        (dict(finger_forces_n={"thumb": 1.0, "index": -2.0}), "negative"),
        (dict(thumb_torque_nmm=math.nan), "thumb torque is not finite"),
        (dict(force_cap_n=math.inf), "force cap is not finite"),
        (dict(force_cap_n=0.0), "force cap is 0"),
        (dict(finger_forces_n={"toe": 1.0}), "unknown finger"),
        (dict(finger_forces_n={"thumb": "lots"}), "not a number"),
        (dict(grasp_type="claw"), "unknown grasp type"),
    ],
)
def test_nan_or_bad_plans_never_reach_an_actuator(changes, match):
    plan = bad_plan(**changes)
    with MockBackend(OBJECTS["wine glass"]) as g:
        with pytest.raises(PlanningError, match=match):
            SlipController(g).run(plan)
        assert g.commands == []  # nothing was written
        assert g.world.target_effort == [0.0] * 7


def test_plan_beyond_the_actuator_limit_is_clamped_and_logged():
    fmax, tmax = DEFAULT_ACTUATORS[2].max_effort, DEFAULT_ACTUATORS[0].max_effort
    big = fmax + 5.0
    plan = bad_plan(
        finger_forces_n={"thumb": big, "index": big, "middle": big, "ring": big, "little": big},
        thumb_torque_nmm=5 * tmax,
        force_cap_n=big + 5,
    )
    with MockBackend(OBJECTS["water bottle"]) as g:
        glog = SlipController(g).run(plan)
        caps = g.capabilities
        for cmd in g.commands:
            for spec, v in zip(caps.actuators, cmd.targets):
                assert v <= spec.max_effort
    msgs = [e.message for e in glog.events if e.kind == "plan-clamped"]
    assert any(f"index {big:.3f} N clamped to the actuator limit {fmax:g} N" in m for m in msgs)
    assert any(
        f"thumb_rotation {5 * tmax:.3f} N*mm clamped to the actuator limit {tmax:g} N*mm" in m
        for m in msgs
    )


def test_vision_mode_needs_a_plan_and_baseline_a_grasp_type():
    with MockBackend() as g:
        with pytest.raises(PlanningError, match="vision mode needs a GraspPlan"):
            SlipController(g).run(None)
        with pytest.raises(PlanningError, match="needs a grasp type"):
            SlipController(g, ControllerConfig.baseline()).run(None)
        with pytest.raises(PlanningError, match="unknown grasp type"):
            SlipController(g, ControllerConfig.baseline()).run(None, grasp_type="fist")


def test_run_needs_an_active_backend():
    g = MockBackend()
    with pytest.raises(HardwareError, match="must be ACTIVE"):
        SlipController(g).run(true_plan(OBJECTS["wine glass"]))


# -- fault injection --------------------------------------------------------------------------


def run_with_fault(kind, at_s=0.3, obj="wine glass", config=None, **params):
    o = OBJECTS[obj]
    g = MockBackend(o, seed=0)
    g.configure()
    g.activate()
    g.inject_fault(kind, at_s=at_s, **params)
    glog = SlipController(g, config).run(true_plan(o))
    return g, glog


def assert_safe(g, glog, match):
    assert glog.outcome == "fault", glog.outcome
    assert g.lifecycle is Lifecycle.ERROR
    assert g.world.target_effort == [0.0] * g.capabilities.n_actuators  # released
    assert match in (glog.error or ""), glog.error


def test_lost_feedback_faults_to_the_safe_state():
    g, glog = run_with_fault("lost_feedback")
    assert_safe(g, glog, "feedback stale")


def test_stuck_actuator_faults_to_the_safe_state():
    g, glog = run_with_fault("stuck_actuator", at_s=0.0, actuator=2)
    assert_safe(g, glog, "close timeout: index")


def test_single_sensor_spike_is_ignored():
    g, glog = run_with_fault("sensor_spike", actuator=2, value=math.nan)
    assert glog.outcome == "held"
    assert any(e.kind == "sensor" and "index" in e.message for e in glog.events)
    assert None in glog.column("index")  # the NaN sample is in the log as None


def test_persistent_sensor_spike_faults():
    g, glog = run_with_fault("sensor_spike", actuator=3, value=1e6)
    # a one-shot spike is ignored: make it persistent by re-arming it every period
    assert glog.outcome == "held"
    o = OBJECTS["wine glass"]
    g = MockBackend(o)
    g.configure()
    g.activate()
    for k in range(20):
        g.inject_fault(
            "sensor_spike", at_s=0.3 + 0.002 * k, duration_s=0.002, actuator=3, value=1e6
        )
    glog = SlipController(g).run(true_plan(o))
    assert_safe(g, glog, "middle")


def test_disconnect_during_hold_is_a_fault_with_release():
    g, glog = run_with_fault("disconnect", at_s=0.5)
    assert_safe(g, glog, "disconnect")
    assert g.world.status.outcome in ("held", "slipping", "dropped")  # released mid-air


def test_slow_responses_trip_the_controller_watchdog():
    cfg = ControllerConfig(simulated_watchdog_s=0.1)
    g, glog = run_with_fault("slow_response", at_s=0.3, delay_s=0.3, config=cfg)
    assert_safe(g, glog, "control loop stalled")


# -- the log ----------------------------------------------------------------------------------


def test_grasp_log_json_and_csv_round_trip(tmp_path):
    obj = OBJECTS["wine glass"]
    _, glog = run_trial(obj, true_plan(obj), seed=0, keep_log=True)
    back = GraspLog.from_json(glog.to_json())
    assert back == glog
    assert json.loads(glog.to_json(indent=None))["outcome"] == "held"
    rows = GraspLog.rows_from_csv(glog.to_csv())
    assert len(rows) == len(glog)
    assert set(rows[0]) >= {"t_s", "phase", "slip", "cmd_index", "eff_thumb_rotation", "fsr_little"}
    assert float(rows[-1]["t_s"]) == pytest.approx(glog.t_s[-1], abs=1e-6)
    p = glog.write(tmp_path / "g.csv")
    assert p.read_text().startswith("t_s,phase,slip")
    glog.write(tmp_path / "g.json")
    assert GraspLog.from_json((tmp_path / "g.json").read_text()).outcome == "held"
    with pytest.raises(Exception, match="json or .csv"):
        glog.write(tmp_path / "g.txt")
