"""Planning for an unknown material: the worst plausible material on both sides, the force the
heaviest / most slippery one asks for, capped by the most fragile one's limit (docs/decisions.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

from ..config import known_materials as config_known_materials
from ..errors import PlanningError
from ..records import GraspPlan, ImuReading, MaterialEstimate, ObjectSize, WeightEstimate
from .force import ForcePlanner, support_direction_in_glove
from .weight import WeightModel

# a material the classifier gives less than this probability is not plausible for the object
PLAUSIBLE_PROBABILITY = 0.05


def known_materials(weight_model: WeightModel, planner: ForcePlanner) -> list[str]:
    """The materials both the weight model (a density) and the planner (a friction) know, sorted
    (`config.known_materials` is the one definition)."""
    return sorted(config_known_materials(weight_model.config, planner.config))


def _plausible(
    category: str,
    estimate: MaterialEstimate,
    weight_model: WeightModel,
    planner: ForcePlanner,
    materials: Iterable[str] | None,
) -> tuple[list[str], float]:
    """The materials to plan over (those the classifier's ranking leaves plausible, all when it
    gave none) and the most fragile one's force cap."""
    known = sorted(materials) if materials is not None else known_materials(weight_model, planner)
    if estimate.probabilities:  # the classifier ranked them: keep the plausible ones
        plausible = [
            m for m in known if estimate.probabilities.get(m, 0.0) >= PLAUSIBLE_PROBABILITY
        ]
        known = plausible or known
    return known, min(planner.force_cap(category, m) for m in known)


def plan_conservative(
    category: str,
    size: ObjectSize,
    estimate: MaterialEstimate,
    imu: ImuReading | None,
    weight_model: WeightModel,
    planner: ForcePlanner,
    materials: Iterable[str] | None = None,
    adjust_weight: Callable[[WeightEstimate], WeightEstimate] | None = None,
) -> tuple[MaterialEstimate, WeightEstimate, GraspPlan]:
    """(material planned for, its weight, the plan) for the worst plausible material.

    Every material of ``materials`` (default: `known_materials`) the classifier's probabilities
    leave plausible (all when it gave none) is planned at the most fragile one's force cap; the
    plan asking the most total normal force wins, ties to the later name. ``adjust_weight`` is
    applied to each weight before planning (e.g. an occluded target planned for its upper bound).
    """
    known, cap = _plausible(category, estimate, weight_model, planner, materials)
    best = None
    for m in known:
        weight = weight_model.estimate(category, size, m)
        if adjust_weight is not None:
            weight = adjust_weight(weight)
        plan = planner.plan(category, weight, m, imu, cap_n=cap)
        key = (plan.required_total_normal_n, m)
        if best is None or key > best[0]:
            best = (key, m, weight, plan)
    assert best is not None
    _, m, weight, plan = best
    return estimate.model_copy(update={"label": m, "source": "conservative"}), weight, plan


def conservative_choice(
    category: str,
    size: ObjectSize,
    estimate: MaterialEstimate,
    imu: ImuReading | None,
    weight_model: WeightModel,
    planner: ForcePlanner,
    materials: Iterable[str] | None = None,
    adjust_weight: Callable[[WeightEstimate], WeightEstimate] | None = None,
) -> tuple[MaterialEstimate, WeightEstimate, float]:
    """(material planned for, its weight, the force cap) of `plan_conservative`, without building
    a plan per material: for a planner that makes its own plan (physics.uncertainty, the default
    quantile planning). Each plausible material's need is the contact solve's total normal force
    at its planning load, which is what `plan_conservative` ranks the plans by."""
    known, cap = _plausible(category, estimate, weight_model, planner, materials)
    if not (cap > 0 and math.isfinite(cap)):
        raise PlanningError(f"force cap must be a positive finite number, got {cap}")
    gtype = planner.grasp_type(category)
    direction = None if imu is None else support_direction_in_glove(imu)
    best = None
    for m in known:
        weight = weight_model.estimate(category, size, m)
        if adjust_weight is not None:
            weight = adjust_weight(weight)
        mass_g = weight.plan_g
        if not (mass_g > 0 and math.isfinite(mass_g)):
            raise PlanningError(f"mass must be a positive finite number, got {mass_g}")
        load = planner.load_magnitude_n(mass_g, planner.config.safety_factor)
        sol = planner.solve(gtype, planner.friction(m), load, direction)
        need = sol.total_n if sol is not None and math.isfinite(sol.total_n) else 0.0
        key = (need, m)
        if best is None or key > best[0]:
            best = (key, m, weight)
    assert best is not None
    _, m, weight = best
    return estimate.model_copy(update={"label": m, "source": "conservative"}), weight, cap


CONSERVATIVE_NOTE = "conservative material for planning:"


def conservative_note(
    material: MaterialEstimate, plan: GraspPlan | None, cap_n: float | None = None
) -> str:
    """The warning that says which material the plan assumed and at what cap."""
    return (
        f"{CONSERVATIVE_NOTE} {material.label} (the most force), capped at "
        f"{plan.force_cap_n if plan is not None else cap_n:.1f} N (the most fragile plausible material)"
    )


def cap_set_aside_note(material: MaterialEstimate) -> str:
    """The same warning when the quantile planner set that cap aside (it would more likely drop
    the object than hold it); the plan's own note gives the cap and the forces."""
    return (
        f"{CONSERVATIVE_NOTE} {material.label} (the most force); the most fragile plausible "
        "material's cap was set aside: it would more likely drop the object than hold it (see the "
        "force plan)"
    )
