"""Simulated grasp trials on the mock glove: one trial from a plan (or none: slip only), plans from
the physics planner for a modelled perception estimate, vision + slip vs slip-only, success rates.

Top floor (sim/): composes physics (ForcePlanner) and control (mock glove, slip controller); ground
truth comes from the simulation.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass

import numpy as np

from ..config import ForceConfig
from ..control.controller import ControllerConfig, SlipController
from ..control.log import GraspLog
from ..control.mock import MockBackend
from ..control.sim import OBJECTS, LiftProfile, SimObject, perturbed, required_squeeze_n
from ..fragility import default_fragility
from ..glove import default_glove
from ..records import MATERIALS, GraspPlan, GraspType

# The vision side's errors, modelled on the paper's figures: weight MAPE 59.8% with deliberate
# over-estimation (containers assumed full) -> a log-normal factor, median x1.2, sigma 0.45;
# material accuracy 96% -> a 4% chance of another material (and its friction and fragility).
MASS_LOG_MEAN, MASS_LOG_SIGMA = math.log(1.2), 0.45
MATERIAL_ERROR = 0.04
ESTIMATE_LABEL = "controller test: modelled perception estimate"
# The mock glove lifts with the load tangential to every pad (its one-axis friction model): the
# hand on its side around an upright object, world up along glove y (roll -90 deg). The IMU reports
# that orientation with an error of the EKF's size (benchmarks.md "imu-fusion": <1 deg): 1 deg sd.
LIFT_ROLL_DEG, IMU_ERROR_DEG = -90.0, 1.0


def equilibrium_plan(
    mass_g: float,
    friction: float,
    grasp_type: GraspType | str,
    *,
    safety_factor: float = 1.5,
    accel_mps2: float = 2.0,
    force_cap_n: float = 10.0,
    min_force_n: float = 0.3,
    lever_mm: float | None = None,
    material: str = "unknown",
) -> GraspPlan:
    """A safety-factor plan from the physics planner (Eq. 22, worst orientation) for a known mass
    and friction: what tests of the controller need. Capped at `force_cap_n` per contact.

    >>> p = equilibrium_plan(188, 0.35, "cylinder", safety_factor=1.0, accel_mps2=0.0)
    >>> round(p.finger_forces_n["index"], 3), round(p.thumb_torque_nmm, 1)
    (0.659, 110.7)
    """
    from ..physics.force import ForcePlanner

    glove = default_glove()
    if lever_mm is not None:
        glove = glove.model_copy(update={"thumb_lever_mm": float(lever_mm)})
    cfg = ForceConfig(
        friction={material: friction} if 0 < friction <= 2 else {},
        safety_factor=max(1.0, safety_factor),
        lift_acceleration_mps2=accel_mps2,
        min_contact_force_n=min_force_n,
        planning="safety-factor",
    )
    planner = ForcePlanner(cfg, glove=glove)
    gt = GraspType(grasp_type)
    load = planner.load_magnitude_n(mass_g, safety_factor)
    return planner.plan_from_load(
        gt,
        "",
        material,
        friction,
        load,
        None,
        force_cap_n,
        mass_g=mass_g,
        safety_factor=safety_factor,
    )


@dataclass(frozen=True)
class ModelledEstimate:
    """What the perception side is modelled to report for one trial."""

    mass_g: float
    material: str
    probabilities: dict[str, float]


def trial_world(
    rng: np.random.Generator, name: str, crush_spread: bool = True
) -> tuple[SimObject, LiftProfile]:
    """The object as it really is in this trial (mass, fluid level, friction, and, with
    `crush_spread`, its failure force drawn from the fragility table's spread) and the arm's lift."""
    base = OBJECTS[name]
    fluid = (
        base.fluid_g * rng.uniform(0.3, 1.0) if base.fluid_g > 0 else 0.0
    )  # containers are rarely full
    changes = dict(
        mass_g=base.mass_g * rng.uniform(0.9, 1.1),
        fluid_g=fluid,
        friction=base.friction * rng.uniform(0.85, 1.15),
    )
    z = rng.standard_normal()
    if crush_spread:
        fr = default_fragility().lookup(base.material, base.category)
        changes["crush_force_n"] = fr.median_n * math.exp(fr.log_sigma * z)
    obj = perturbed(base, **changes)
    lift = LiftProfile(peak_accel_mps2=rng.uniform(1.0, 3.0), duration_s=rng.uniform(0.5, 0.8))
    return obj, lift


def modelled_estimate(rng: np.random.Generator, obj: SimObject) -> ModelledEstimate:
    mass = obj.total_g * math.exp(rng.normal(MASS_LOG_MEAN, MASS_LOG_SIGMA))
    material = obj.material
    if rng.uniform() < MATERIAL_ERROR:
        material = str(rng.choice([m for m in MATERIALS if m != obj.material]))
    others = [m for m in MATERIALS if m != material]
    probs = {material: 1.0 - MATERIAL_ERROR, **{m: MATERIAL_ERROR / len(others) for m in others}}
    return ModelledEstimate(mass, material, probs)


class TrialPlanner:
    """Plans for the modelled estimate with the physics planner: at a quantile under the estimate's
    uncertainty (default), or with the safety factor on the point estimate."""

    def __init__(self, config: ForceConfig | None = None, samples: int = 1000, imu: bool = True):
        from ..physics.force import ForcePlanner
        from ..physics.uncertainty import UncertaintyPlanner

        self.config = config or ForceConfig()
        self.uncertain = UncertaintyPlanner(ForcePlanner(self.config))
        self.samples = samples
        self.imu = imu  # False: no orientation, the plan is for the worst one

    @property
    def name(self) -> str:
        c = self.config
        where = "worst orientation"
        if self.imu:
            where = f"IMU orientation of the lift +-{IMU_ERROR_DEG:g} deg"
        if c.planning == "quantile":
            return (
                f"visgrasp.physics.uncertainty.UncertaintyPlanner (required-force quantile {c.force_quantile:g}, "
                f"crush quantile {c.crush_quantile:g}, Eq. 22 LP, {where})"
            )
        return (
            f"visgrasp.physics.force.ForcePlanner (safety factor {c.safety_factor:g}, "
            f"Eq. 22 LP, {where})"
        )

    def reading(self, seed: int):
        """The IMU's report of the mock's lift orientation (None without an IMU): its own
        generator, so that the trial's other draws stay as they are."""
        from ..records import ImuReading

        if not self.imu:
            return None
        err = np.random.default_rng([seed, 7]).normal(0.0, IMU_ERROR_DEG, 3)
        return ImuReading(roll_deg=LIFT_ROLL_DEG + err[0], pitch_deg=err[1], yaw_deg=err[2])

    def plan(self, category: str, est: ModelledEstimate, seed: int = 0) -> GraspPlan:
        from ..records import WeightEstimate

        planner = self.uncertain.planner
        if self.config.planning == "safety-factor":
            m = est.mass_g
            w = WeightEstimate(grams=m, lower_g=m * 0.5, upper_g=m * 1.5, rule=ESTIMATE_LABEL)
            return planner.plan(category, w, est.material, imu=self.reading(seed))
        rng = np.random.default_rng(seed)
        names = tuple(sorted(est.probabilities))
        p = np.array([est.probabilities[m] for m in names])
        p = p / p.sum()
        idx = rng.choice(len(names), size=self.samples, p=p)
        grams = est.mass_g * np.exp(MASS_LOG_SIGMA * rng.standard_normal(self.samples))
        return self.uncertain.plan_from_samples(
            category, grams, idx, names, p, self.reading(seed), est.material, rng
        )


def compare(
    names: list[str] | None = None,
    seeds: int = 5,
    trials: int = 6,
    planner: TrialPlanner | None = None,
    crush_spread: bool = True,
    variants: dict[str, TrialPlanner] | None = None,
) -> list[tuple[int, TrialResult]]:
    """Every object, seed and trial: the same world and lift for vision + slip and for slip only
    (and for each named planner variant, whose results carry its name as `mode`)."""
    from dataclasses import replace

    planner = planner or TrialPlanner()
    names = names or list(OBJECTS)
    results = []
    for seed in range(seeds):
        for oi, name in enumerate(names):
            for k in range(trials):
                rng = np.random.default_rng([seed, oi, k])
                obj, lift = trial_world(rng, name, crush_spread)
                est = modelled_estimate(rng, obj)
                plan_seed = int(rng.integers(1 << 30))
                plan = planner.plan(obj.category, est, seed=plan_seed)
                sensor_seed = int(rng.integers(1 << 30))
                for mode in ("vision", "baseline"):
                    res, _ = run_trial(
                        obj,
                        plan if mode == "vision" else None,
                        mode=mode,
                        seed=sensor_seed,
                        lift=lift,
                    )
                    results.append((seed, res))
                for label, other in (variants or {}).items():
                    p2 = other.plan(obj.category, est, seed=plan_seed)
                    res, _ = run_trial(obj, p2, mode="vision", seed=sensor_seed, lift=lift)
                    results.append((seed, replace(res, mode=label)))
    return results


# -- one trial on the mock glove and success rates (no planner needed: plans arrive as records) --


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
    mock = MockBackend(obj, seed=seed, lift=lift)
    with mock as glove:
        ctl = SlipController(glove, cfg)
        glog = ctl.run(plan, grasp_type=obj.grasp_type)
        world = mock.world
        assert world is not None  # entering the context configured it
        st = world.status
        names = list(glove.capabilities.names)

    def peak(name: str) -> float:
        return glog.peak_command[names.index(name)] if name in names else 0.0

    success = st.success and glog.outcome == "held"
    res = TrialResult(
        object=obj.name,
        mode=mode,
        seed=seed,
        success=success,
        outcome=st.outcome,
        controller_outcome=glog.outcome,
        slip_events=glog.slip_events,
        force_steps=glog.force_steps,
        max_normal_n=st.max_normal_n,
        max_slip_mm=st.max_slip_mm,
        peak_index_n=peak("index"),
        peak_thumb_torque_nmm=peak("thumb_rotation"),
        error=glog.error,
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


def world_limits(
    names: list[str] | None = None,
    seeds: int = 5,
    trials: int = 6,
    planner: TrialPlanner | None = None,
    crush_spread: bool = True,
) -> dict[str, dict[str, float]]:
    """For the very worlds `compare` runs: per object, the share of trials whose required squeeze
    (the least thumb force holding the lift, `required_squeeze_n`) exceeds the object's own failure
    force (no force can hold it: the ceiling of any controller with perfect knowledge) and the share
    exceeding the vision plan's cap (the most slip control may add in vision mode)."""
    planner = planner or TrialPlanner()
    names = names or list(OBJECTS)
    out = {}
    for oi, name in enumerate(names):
        n = past_failure = past_cap = 0
        for seed in range(seeds):
            for k in range(trials):
                rng = np.random.default_rng([seed, oi, k])
                obj, lift = trial_world(rng, name, crush_spread)
                est = modelled_estimate(rng, obj)
                plan = planner.plan(obj.category, est, seed=int(rng.integers(1 << 30)))
                req = required_squeeze_n(obj, lift)
                n += 1
                past_failure += req >= obj.crush_force_n
                past_cap += req > plan.force_cap_n
        out[name] = {"trials": n, "past_failure": past_failure / n, "past_cap": past_cap / n}
    return out
