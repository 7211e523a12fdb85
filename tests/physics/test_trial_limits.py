"""The required squeeze of a simulated lift (control.sim.required_squeeze_n) is the mock glove's own
threshold: a constant grasp a little above it holds the lift, a little below it does not."""

from __future__ import annotations

import pytest

from visgrasp.control.controller import ControllerConfig
from visgrasp.control.sim import OBJECTS, LiftProfile, perturbed, required_squeeze_n
from visgrasp.sim.trials import equilibrium_plan, run_trial, world_limits

# no force steps: the grasp stays at its initial forces, so only the squeeze decides
FROZEN = ControllerConfig(force_step_n=1e-6, step_growth=1.0)


def _plan_with_thumb(obj, thumb_n: float):
    plan = equilibrium_plan(
        obj.total_g, obj.friction, obj.grasp_type, force_cap_n=50.0, min_force_n=0.0
    )
    k = len([f for f in plan.contact_fingers if f != "thumb"])
    forces = {
        f: (thumb_n if f == "thumb" else thumb_n / k) if f in plan.contact_fingers else 0.0
        for f in plan.finger_forces_n
    }
    return plan.model_copy(update={"finger_forces_n": forces, "thumb_torque_nmm": thumb_n * 42.0})


@pytest.mark.parametrize("name", ["plastic cup", "water bottle", "metal spoon"])
def test_required_squeeze_is_the_mock_threshold(name):
    obj = perturbed(OBJECTS[name], crush_force_n=1e3)
    lift = LiftProfile(peak_accel_mps2=2.0, duration_s=0.6)
    req = required_squeeze_n(obj, lift)
    held, _ = run_trial(obj, _plan_with_thumb(obj, 1.08 * req), seed=1, config=FROZEN, lift=lift)
    short, _ = run_trial(obj, _plan_with_thumb(obj, 0.8 * req), seed=1, config=FROZEN, lift=lift)
    assert held.outcome in ("held", "slipping") and held.max_slip_mm < 1.0
    assert short.max_slip_mm > held.max_slip_mm + 1.0


def test_world_limits_report_shares():
    lim = world_limits(["plastic cup", "ceramic cup"], seeds=1, trials=4)
    for v in lim.values():
        assert (
            v["trials"] == 4
            and 0.0 <= v["past_failure"] <= v["past_cap"] + 1.0
            and 0 <= v["past_cap"] <= 1
        )
    assert (
        lim["ceramic cup"]["past_failure"] == 0.0
    )  # a mug fails far beyond any force the lift needs
