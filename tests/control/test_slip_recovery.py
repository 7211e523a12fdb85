"""Slip recovery on the mock glove: the baseline's thumb, slip detection between force steps, steps
that never run ahead of the actuators, what the paper's slip-grasp catches, heavy filled cups.
"""

from __future__ import annotations

import pytest

from visgrasp.control.controller import ControllerConfig, SlipController
from visgrasp.control.mock import MockBackend
from visgrasp.control.sim import DEFAULT_ACTUATORS, OBJECTS, LiftProfile, perturbed
from visgrasp.glove import THUMB_LEVER_MM
from visgrasp.sim.trials import run_trial

LIFT = LiftProfile(peak_accel_mps2=2.0, duration_s=0.6)


def _cup(total_g: float, name: str = "glass cup"):
    base = OBJECTS[name]
    return perturbed(base, fluid_g=total_g - base.mass_g)


def _run_watching(obj, config: ControllerConfig, plan=None, seed: int = 1, lift=LIFT):
    """A grasp run period by period, with the world's truth beside the controller's view."""
    rows = []
    with MockBackend(obj, seed=seed, lift=lift) as glove:
        ctl = SlipController(glove, config)
        ctl.prepare(plan, obj.grasp_type)
        while True:
            state = glove.read()
            cmd = ctl.step(state, glove.now())
            if cmd is None:
                break
            glove.write(cmd)
            w = glove.world
            rows.append(
                (ctl.phase.name, ctl._slip_now, w.v_rel, w.normals["thumb"], w.status.outcome)
            )
        return ctl, glove.world.status, rows


def test_baseline_thumb_pad_gets_the_force_of_its_torque():
    # 200 N*mm over the 42 mm lever is 4.76 N on the thumb pad. A 2 N thumb flexion target in
    # series with it used to throttle the squeeze to 2 N against 8 N of opposed fingertips.
    ctl, _, rows = _run_watching(OBJECTS["metal cup"], ControllerConfig.baseline())
    names = list(ctl.caps.names)
    thumb = ctl.initial_targets[names.index("thumb")]
    assert thumb == pytest.approx(200.0 / THUMB_LEVER_MM)
    assert ctl.initial_targets[names.index("thumb_rotation")] == pytest.approx(200.0)
    assert ctl.initial_targets[names.index("index")] == pytest.approx(2.0)
    squeeze_at_lift = next(r[3] for r in rows if r[0] == "LIFT")
    assert squeeze_at_lift == pytest.approx(thumb, rel=0.05)


def test_a_gross_slip_stays_detected_between_force_steps():
    # An 800 g cup from the baseline slides for a while: every period of fast sliding (beyond
    # the sensing's full-scale 30 mm/s) after the first detection must read as slip. The deficit
    # test used to be blind for 50 ms after every step, most of the time the cup needed to fall.
    _, _, rows = _run_watching(_cup(800.0), ControllerConfig.baseline())
    first = next(k for k, r in enumerate(rows) if r[1])
    fast = [r for r in rows[first:] if r[2] > 0.03 and r[4] == "slipping"]
    assert len(fast) > 20
    assert sum(r[1] for r in fast) >= 0.9 * len(fast)


def test_no_false_slip_once_the_object_has_stopped():
    # After the slide stops, the force still rising toward the last step's target is no slip.
    _, status, rows = _run_watching(_cup(450.0), ControllerConfig.baseline())
    assert status.success
    last_slide = max(k for k, r in enumerate(rows) if r[2] > 0)
    settled = [r for r in rows[last_slide + 40 :] if r[0] in ("LIFT", "HOLD", "RECOVER")]
    assert settled and not any(r[1] for r in settled)


def test_force_steps_never_run_ahead_of_what_the_actuators_deliver():
    # A 450 g glass cup held from the baseline: the force rises as fast as the SEAs allow and
    # stops near what holds it. Steps grown without that bound took its fingertips to 20 N.
    cfg = ControllerConfig.baseline()
    res, glog = run_trial(_cup(450.0), None, mode="baseline", seed=1, keep_log=True, lift=LIFT)
    assert res.success and glog.force_steps >= 1
    idx = glog.actuator_names.index("index")
    assert glog.final_targets[idx] < 6.0
    rates = [a.max_rate for a in DEFAULT_ACTUATORS]
    steps = [e for e in glog.events if e.kind == "force-step"]
    prev = list(glog.initial_targets)
    for ev in steps:
        values = dict(part.rsplit(" ", 1) for part in ev.message.split(": ", 1)[1].split(", "))
        for name, v in values.items():
            i = glog.actuator_names.index(name)
            assert float(v) - prev[i] <= rates[i] * cfg.step_interval_s + 0.01, (name, ev.message)
            prev[i] = float(v)


@pytest.mark.parametrize("seed", range(3))
def test_slip_only_catches_what_the_papers_slip_grasp_caught(seed):
    # Table 5: from 2 N / 200 N*mm the paper's slip-grasp held the 512 g water bottle (3 of 6,
    # ending at 3.67 N / 367 N*mm), the 188 g wine glass (6/6) and the 48 g metal spoon (3/4).
    bottle, glog = run_trial(
        OBJECTS["water bottle"], None, mode="baseline", seed=seed, keep_log=True
    )
    assert bottle.success and bottle.slip_events >= 1 and glog.force_steps >= 1
    assert 2.0 < glog.final_targets[glog.actuator_names.index("index")] < 5.0
    for name in ("wine glass", "metal spoon"):
        res, _ = run_trial(OBJECTS[name], None, mode="baseline", seed=seed)
        assert res.success, name


def test_a_filled_cup_of_1200_g_with_its_true_weight_is_held():
    from visgrasp.sim.e2e_trials import execute, holding_margin, truth_plan

    cup = _cup(1200.0, "ceramic cup")  # 300 g of stoneware, 900 g of water, mu 0.35
    lift = LiftProfile(peak_accel_mps2=1.0, duration_s=0.7)
    assert holding_margin(cup, lift) > 1.0
    plan = truth_plan(cup)
    for arm in ("vision_slip", "vision_only"):
        res = execute(cup, plan, arm, seed=2, lift=lift)
        assert res.success, (arm, res)


def test_a_cup_beyond_the_gloves_squeeze_is_held_by_no_arm():
    # 1.65 kg of glass and water at mu 0.30: the 20 N thumb pad gives 12 N of friction, less
    # than its weight. The holding margin says so before any grasp, and no arm holds it.
    from visgrasp.sim.e2e_trials import execute, holding_margin, truth_plan

    cup = _cup(1650.0)
    assert holding_margin(cup, LIFT) < 1.0
    plan = truth_plan(cup)
    for arm in ("vision_slip", "vision_only", "slip_only"):
        res = execute(cup, None if arm == "slip_only" else plan, arm, seed=0, lift=LIFT)
        assert not res.success and res.cause == "slip", arm
