"""Planning for an unknown material: the worst plausible material on both sides, the force the
heaviest / most slippery one asks for, capped by the most fragile one's limit (docs/decisions.md).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from ..config import known_materials as config_known_materials
from ..records import GraspPlan, ImuReading, MaterialEstimate, ObjectSize, WeightEstimate
from .force import ForcePlanner
from .weight import WeightModel

# a material the classifier gives less than this probability is not plausible for the object
PLAUSIBLE_PROBABILITY = 0.05


def known_materials(weight_model: WeightModel, planner: ForcePlanner) -> list[str]:
    """The materials both the weight model (a density) and the planner (a friction) know, sorted
    (`config.known_materials` is the one definition)."""
    return sorted(config_known_materials(weight_model.config, planner.config))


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
    known = sorted(materials) if materials is not None else known_materials(weight_model, planner)
    if estimate.probabilities:  # the classifier ranked them: keep the plausible ones
        plausible = [
            m for m in known if estimate.probabilities.get(m, 0.0) >= PLAUSIBLE_PROBABILITY
        ]
        known = plausible or known
    cap = min(planner.force_cap(category, m) for m in known)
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


def conservative_note(material: MaterialEstimate, plan: GraspPlan) -> str:
    """The warning that says which material the plan assumed and at what cap."""
    return (
        f"conservative material for planning: {material.label} (the most force), capped at "
        f"{plan.force_cap_n:.1f} N (the most fragile plausible material)"
    )
