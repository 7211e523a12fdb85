"""Simulated grasp trials on the mock: one trial, a friction-equilibrium plan, success statistics.

Used by tests and benchmarks/grasp_trials.py to compare "vision initial force + slip" with "slip
only from 2 N / 200 N*mm"; the ground truth (held, dropped, crushed) comes from the simulation.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass

from ..records import FINGERS, GraspPlan, GraspType
from .controller import ControllerConfig, SlipController
from .log import GraspLog
from .mock import MockBackend
from .sim import CONTACT_FINGERS, G_MPS2, THUMB_LEVER_MM, LiftProfile, SimObject


def equilibrium_plan(
    mass_g: float,
    friction: float,
    grasp_type: GraspType | str,
    *,
    safety_factor: float = 1.5,
    accel_mps2: float = 2.0,
    force_cap_n: float = 10.0,
    min_force_n: float = 0.3,
    lever_mm: float = THUMB_LEVER_MM,
    material: str = "unknown",
) -> GraspPlan:
    """A GraspPlan from friction equilibrium: sum_i mu F_i = M (g + a) x safety factor.

    The thumb opposes the other contact fingers, so F_thumb = sum of the opposed forces and the
    sum over all contacts is 2 F_thumb; opposed fingers share equally; thumb torque = lever x
    F_thumb. Forces are capped at `force_cap_n` per fingertip.

    >>> p = equilibrium_plan(188, 0.35, "cylinder", safety_factor=1.0, accel_mps2=0.0)
    >>> round(p.finger_forces_n["index"], 3), round(p.thumb_torque_nmm, 1)
    (0.659, 110.7)
    """
    gt = GraspType(grasp_type)
    contact = CONTACT_FINGERS[gt]
    opposed = [f for f in contact if f != "thumb"]
    required = (mass_g / 1000.0) * (G_MPS2 + accel_mps2) * safety_factor / friction
    thumb = required / 2.0
    per_finger = max(min_force_n, thumb / len(opposed))
    thumb = max(thumb, per_finger * len(opposed))
    capped = per_finger > force_cap_n or thumb > force_cap_n
    per_finger = min(per_finger, force_cap_n)
    thumb = min(thumb, force_cap_n)
    forces = {f: (per_finger if f in opposed else 0.0) for f in FINGERS}
    forces["thumb"] = thumb
    return GraspPlan(
        grasp_type=gt,
        finger_forces_n=forces,
        thumb_torque_nmm=lever_mm * thumb,
        friction_coefficient=friction,
        mass_g=mass_g,
        material=material,
        safety_factor=safety_factor,
        required_total_normal_n=required,
        force_cap_n=force_cap_n,
        capped=capped,
        contact_fingers=list(contact),
    )


@dataclass(frozen=True)
class TrialResult:
    """One simulated grasp: what the controller saw and what really happened."""

    object: str
    mode: str
    seed: int
    success: bool
    outcome: str  # ground truth: held | slipping | dropped | crushed | squeezed-out | resting
    controller_outcome: str  # held | lost | fault
    slip_events: int
    force_steps: int
    max_normal_n: float
    max_slip_mm: float
    peak_index_n: float
    peak_thumb_torque_nmm: float
    error: str | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def run_trial(
    obj: SimObject,
    plan: GraspPlan | None,
    *,
    mode: str = "vision",
    seed: int = 0,
    config: ControllerConfig | None = None,
    lift: LiftProfile | None = None,
    keep_log: bool = False,
) -> tuple[TrialResult, GraspLog | None]:
    """Run one grasp of `obj` on a fresh MockBackend; success = lifted and still held at release."""
    cfg = (config or ControllerConfig()).model_copy(update={"mode": mode})
    with MockBackend(obj, seed=seed, lift=lift) as glove:
        ctl = SlipController(glove, cfg)
        glog = ctl.run(plan, grasp_type=obj.grasp_type)
        st = glove.world.status
        names = list(glove.capabilities.names)
    def peak(name: str) -> float:
        return glog.peak_command[names.index(name)] if name in names else 0.0
    success = st.success and glog.outcome == "held"
    res = TrialResult(
        object=obj.name, mode=mode, seed=seed, success=success, outcome=st.outcome,
        controller_outcome=glog.outcome, slip_events=glog.slip_events, force_steps=glog.force_steps,
        max_normal_n=st.max_normal_n, max_slip_mm=st.max_slip_mm, peak_index_n=peak("index"),
        peak_thumb_torque_nmm=peak("thumb_rotation"), error=glog.error,
    )
    return res, (glog if keep_log else None)


@dataclass(frozen=True)
class Rate:
    successes: int
    trials: int

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else math.nan


def success_rate(results: Iterable[TrialResult]) -> Rate:
    rs = list(results)
    return Rate(sum(r.success for r in rs), len(rs))


def group_rates(results: Iterable[TrialResult], key: Callable[[TrialResult], object]) -> dict:
    """Success Rate per group (e.g. key=lambda r: (r.object, r.mode))."""
    groups: dict = {}
    for r in results:
        groups.setdefault(key(r), []).append(r)
    return {k: success_rate(v) for k, v in groups.items()}


def mean_std_over(rates: Iterable[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for a single value) of per-seed rates."""
    xs = [x for x in rates if not math.isnan(x)]
    if not xs:
        return math.nan, math.nan
    return statistics.fmean(xs), (statistics.stdev(xs) if len(xs) > 1 else 0.0)
