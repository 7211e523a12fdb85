"""Simulated grasp trials on the mock: one trial from a given plan (or none: slip only), success
statistics. Needs no planner: plans come through GraspPlan records (visgrasp.sim.trials makes them
with the physics planner for benchmarks/grasp_trials.py); ground truth comes from the simulation.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass

from ..records import GraspPlan
from .controller import ControllerConfig, SlipController
from .log import GraspLog
from .mock import MockBackend
from .sim import LiftProfile, SimObject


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
