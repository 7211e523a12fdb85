"""End-to-end grasp trials: render an FPV scene, run the whole default Pipeline on it, then grasp the
object's true mass, friction and fragility on the mock glove; vision + slip, slip only, vision only.

Top floor (sim/): composes the renderer, the pipeline and control (mock glove, slip controller).
"""

from __future__ import annotations

import json
import math
import statistics
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..config import DEFAULT_GRASP_TYPES
from ..control.controller import ControllerConfig, SlipController
from ..control.mock import MockBackend
from ..control.sim import OBJECTS, LiftProfile, SimObject
from ..detect.occlusion import box_iou
from ..errors import ConfigError, MarkerError, NoTargetError, VisgraspError
from ..fragility import default_fragility
from ..records import GraspPlan, WeightEstimate

ARMS = ("vision_slip", "slip_only", "vision_only")
# With --oracle-perception: the scene's true detections and marker pose, the rest of the pipeline
# real, slip control on. Against vision_slip it separates the detector from everything after it.
ORACLE_ARM = "oracle_slip"
ALL_ARMS = (*ARMS, ORACLE_ARM)
VISION_ARMS = ("vision_slip", "vision_only")
PROTOCOLS = ("paper", "extended")
PAPER_TRIALS_PER_ARM = 64  # the paper's 64 real trials per arm over its 15 objects
# The paper's trials were real lifts of objects its glove held: a `paper` trial whose drawn fill
# level makes the true object too heavy for any arm (holding_margin < 1) gets its fill redrawn, at
# most this many times (`holdable_only=False`, `--any-fill`: the draw as it falls).
MAX_FILL_REDRAWS = 20

# The physics of each Table 3 object comes from the mock glove's closest object (control/sim.py):
# its fingertip friction and grasp; mass (shell and fluid) comes from the rendered instance itself,
# the failure force from the fragility table for the object's own material and category.
PAPER_PHYSICS: dict[str, str] = {
    "plastic bottle A": "water bottle",
    "plastic bottle B": "water bottle",
    "plastic spoon": "plastic spoon",
    "plastic fork": "plastic fork",
    "plastic cup": "plastic cup",
    "plastic ball": "apple",
    "metal spoon": "metal spoon",
    "metal fork": "metal spoon",
    "metal cup": "metal cup",
    "wood spoon": "wood spoon",
    "glass cup": "glass cup",
    "wine glass": "wine glass",
    "ceramic cup": "ceramic cup",
    "ceramic bowl": "ceramic cup",
    "cell phone": "cell phone",
}
# Extended protocol (random catalogue instances): fingertip friction per material, the values of
# the mock's objects of that material (assumptions for a rubber pad, docs/control.md).
MATERIAL_FRICTION: dict[str, float] = {
    "plastic": 0.40,
    "metal": 0.35,
    "glass": 0.32,
    "ceramic": 0.35,
    "wood": 0.45,
}
# the mock's kinetic / static friction ratio (SimObject.kinetic_ratio): a sliding object needs
# 1 / KINETIC_RATIO x the squeeze that holds it at rest
KINETIC_RATIO = SimObject.kinetic_ratio  # the dataclass field's default
TIP_DROP_MM = 8.0  # thin objects in a tip pinch are lost after a short slide (as the mock's spoons)

# Vision only: the plan's forces, never raised. With "and" fusion the FSR test alone can veto every
# slip, so an FSR threshold no reading reaches switches slip detection off.
VISION_ONLY = {"fsr_slip_n": 1000.0}


@dataclass(frozen=True)
class ArmOutcome:
    """One arm's grasp of one trial's object."""

    arm: str
    success: bool
    cause: (
        str | None
    )  # None on success; marker | detection | material | perception | slip | crush | squeeze-out | other
    outcome: str  # the simulated world's: held | slipping | dropped | crushed | squeezed-out | resting | not-run
    time_to_stable_s: float | None
    peak_index_n: float
    final_index_n: float
    peak_thumb_torque_nmm: float
    final_thumb_torque_nmm: float
    slip_events: int = 0
    error: str | None = None


@dataclass(frozen=True)
class Trial:
    """One trial: the object as it really is, what perception said, and each arm's outcome."""

    index: int
    seed: int
    object: str
    category: str
    material: str
    grasp_type: str
    true_mass_g: float
    friction: float
    crush_force_n: float
    perception_error: str | None = None
    perception_cause: str | None = None  # marker | detection | material | perception
    perceived_category: str | None = None
    perceived_material: str | None = None
    perceived_mass_g: float | None = None
    target_ok: bool | None = None
    # > 1: the glove can hold the object through its lift at its true friction without breaking
    # it; < 1: no arm can (docs/benchmarks.md counts these apart)
    holding_margin: float | None = None
    fill_redraws: int = 0  # times the fill level was redrawn to make the object holdable (paper)
    oracle: dict | None = None  # the oracle perception's fields (as above), when that arm ran
    arms: dict[str, ArmOutcome] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------------------------------------
# The world and one grasp


def grasp_type_for(category: str):
    from ..records import GraspType

    return DEFAULT_GRASP_TYPES.get(category, GraspType.CYLINDER)


def true_object(
    model, rng: np.random.Generator, paper_row: str | None = None
) -> tuple[SimObject, LiftProfile]:
    """The simulated object for a rendered instance: its true mass and fluid, its friction (the
    closest mock object's, or the material's) with a +-15% spread, and a failure force drawn from
    the fragility table's log-normal spread for its material and category; and the arm's lift."""
    cat, mat = model.category, model.material
    if (
        mat not in MATERIAL_FRICTION
    ):  # apple skin: the five-class material set's closest, as the mock's apple
        mat = "wood"
    fluid = float(model.fluid_volume_cm3) if model.fixed_mass_g is None else 0.0
    total = float(model.mass_g)
    shell = max(total - fluid, 0.5)
    base = OBJECTS.get(PAPER_PHYSICS.get(paper_row or "", ""))
    mu0 = base.friction if base is not None else MATERIAL_FRICTION.get(mat, 0.4)
    gt = grasp_type_for(cat)
    fr = default_fragility().lookup(mat, cat)
    crush = fr.median_n * math.exp(fr.log_sigma * rng.standard_normal())
    obj = SimObject(
        name=paper_row or model.name,
        mass_g=shell,
        friction=mu0 * rng.uniform(0.85, 1.15),
        grasp_type=gt,
        crush_force_n=crush,
        failure_mode=fr.mode,
        fluid_g=fluid,
        drop_mm=TIP_DROP_MM if gt.value == "tip" else 20.0,
        material=mat,
        category=cat,
    )
    lift = LiftProfile(peak_accel_mps2=rng.uniform(1.0, 3.0), duration_s=rng.uniform(0.5, 0.8))
    return obj, lift


def holding_margin(obj: SimObject, lift: LiftProfile, caps=None) -> float:
    """The most friction the glove can give `obj` over the largest load of its lift, as a ratio
    (< 1: no controller can hold it). Ground truth of the mock's one-axis model: the squeeze is
    bounded by the thumb pad (its flexion SEA and its torque over the lever), by the opposed
    fingertips' sum, and by the object's own failure force (more breaks or ejects it)."""
    from ..control.sim import default_capabilities
    from ..control.types import ActuatorKind
    from ..glove import CONTACT_FINGERS, G_MPS2, THUMB_LEVER_MM

    caps = caps or default_capabilities()
    contact = CONTACT_FINGERS[obj.grasp_type]
    thumb, opposed = [], 0.0
    for a in caps.actuators:
        if a.finger == "thumb":
            torque = a.kind is ActuatorKind.TORQUE
            thumb.append(a.max_effort / THUMB_LEVER_MM if torque else a.max_effort)
        elif a.finger in contact and a.kind is ActuatorKind.FORCE:
            opposed += a.max_effort
    squeeze = min(min(thumb, default=0.0), opposed, obj.crush_force_n)
    t = np.arange(0.0, lift.duration_s + 1.0, 0.001)
    accel = np.where(
        t <= lift.duration_s, lift.peak_accel_mps2 * np.sin(2 * np.pi * t / lift.duration_s), 0.0
    )
    slosh = 0.0
    if obj.fluid_g > 0:
        slosh = (
            (obj.fluid_g / 1000.0)
            * G_MPS2
            * obj.slosh_fraction
            * np.sin(2 * np.pi * obj.slosh_hz * t)
            * np.exp(-t / 0.8)
        )
    support = np.clip(1.0 - t / lift.support_release_s, 0.0, 1.0)
    load = np.maximum(0.0, obj.total_g / 1000.0 * (G_MPS2 + accel) + slosh) * (1.0 - support)
    return float(obj.friction * 2.0 * squeeze / max(float(load.max()), 1e-9))


def execute(
    obj: SimObject,
    plan: GraspPlan | None,
    arm: str,
    *,
    seed: int = 0,
    lift: LiftProfile | None = None,
) -> ArmOutcome:
    """Grasp `obj` on a fresh MockBackend: `plan` for the vision arms, none for slip only."""
    if arm not in ALL_ARMS:
        raise ConfigError(f"unknown arm '{arm}'; choose from {list(ALL_ARMS)}")
    if arm == "slip_only":
        cfg, plan = ControllerConfig.baseline(), None
    elif plan is None:
        raise ConfigError(f"arm '{arm}' needs a grasp plan")
    else:
        cfg = ControllerConfig(**(VISION_ONLY if arm == "vision_only" else {}))
    with MockBackend(obj, seed=seed, lift=lift) as glove:
        glog = SlipController(glove, cfg).run(plan, grasp_type=obj.grasp_type)
        st = glove.world.status
        names = list(glove.capabilities.names)
    success = bool(st.success and glog.outcome == "held")

    def col(values, name):
        return float(values[names.index(name)]) if name in names and values else 0.0

    cause = None
    if not success:
        cause = {
            "dropped": "slip",
            "slipping": "slip",
            "crushed": "crush",
            "squeezed-out": "squeeze-out",
        }.get(st.outcome, "other")
    return ArmOutcome(
        arm,
        success,
        cause,
        st.outcome,
        _time_to_stable(glog) if success else None,
        col(glog.peak_command, "index"),
        col(glog.final_targets, "index"),
        col(glog.peak_command, "thumb_rotation"),
        col(glog.final_targets, "thumb_rotation"),
        glog.slip_events,
        glog.error,
    )


def _time_to_stable(glog) -> float | None:
    """From the start of the closing to the last moment the grasp still slipped (or to the lift,
    if it never did): after it the forces no longer had to change."""
    t, ph, slip = glog.t_s, glog.phase, glog.slip
    close = next((t[k] for k in range(len(t)) if ph[k] == "CLOSE"), None)
    lift = next((t[k] for k in range(len(t)) if ph[k] == "LIFT"), None)
    if close is None or lift is None:
        return None
    last = max([t[k] for k in range(len(t)) if slip[k]], default=lift)
    return float(max(last, lift) - close)


def _perception_cause(exc: VisgraspError) -> str:
    """The stage perception stopped at: the first record its partial result lacks."""
    partial = getattr(exc, "partial", None)
    if isinstance(exc, MarkerError) or (partial is not None and partial.marker is None):
        return "marker"
    if isinstance(exc, NoTargetError) or (partial is not None and partial.target is None):
        return "detection"
    for stage in ("size", "material", "weight", "plan"):
        if partial is not None and getattr(partial, stage, None) is None:
            return stage  # a stage after the target: not the detector's failure
    return "perception"


# ------------------------------------------------------------------------------------------
# The runner


@dataclass
class TrialSettings:
    protocol: str = "paper"
    seed: int = 0
    arms: tuple[str, ...] = ARMS
    limit: int | None = None
    scale: float = 1.0  # render at this fraction of the 1280x720 FPV resolution (tests: 0.5)
    n_trials: int | None = None  # default: 64 (paper) or 128 (extended)
    # paper protocol: redraw a container's fill level while the glove cannot hold the true object
    # (the paper's trials lifted objects its glove could hold); False: the draw as it falls
    holdable_only: bool = True


def scene_config(scale: float = 1.0):
    from .render import SceneConfig

    c = SceneConfig()
    if scale == 1.0:
        return c
    w, h = int(round(c.width * scale)), int(round(c.height * scale))
    return SceneConfig(
        width=w,
        height=h,
        fx=c.fx * w / c.width,
        fy=c.fy * h / c.height,
        cx=c.cx * w / c.width,
        cy=c.cy * h / c.height,
    )


def trial_targets(protocol: str, n: int, seed: int):
    """(index, render seed, Instance) of each trial: `paper` cycles through Table 3's 15 objects;
    `extended` draws random catalogue instances of every target category (fill level random)."""
    from ..eval.metrics import PAPER_TABLE3
    from .catalog import TARGET_CATEGORIES, paper_instance, random_instance

    if protocol not in PROTOCOLS:
        raise ConfigError(f"unknown protocol '{protocol}'; choose from {list(PROTOCOLS)}")
    rows = [r[0] for r in PAPER_TABLE3]
    for i in range(n):
        rng = _trial_rng(seed, i)
        if protocol == "paper":
            inst = paper_instance(rows[i % len(rows)], rng)
        else:
            cats = (*TARGET_CATEGORIES, "apple")
            inst = random_instance(cats[int(rng.integers(len(cats)))], rng)
        yield i, int(seed) * 100_000 + i, inst, rng


def _trial_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), 13, int(index)])


def holdable_fill(inst, obj: SimObject, lift: LiftProfile, seed: int, index: int, caps=None):
    """(instance, true object, redraws): the paper trial `index` of `seed` with its fill level
    redrawn (the same shape, material, friction, failure force and lift; only the fluid changes)
    while no arm could hold it (`holding_margin` < 1), at most MAX_FILL_REDRAWS times. A property
    of the object alone, the same for every arm; an object still beyond the glove after the last
    redraw (or one without fluid) is kept and counted apart by the report."""
    from dataclasses import replace

    from .catalog import paper_fill_range, paper_instance

    row = inst.paper_row
    if row is None or obj.fluid_g <= 0 or holding_margin(obj, lift, caps) >= 1.0:
        return inst, obj, 0
    redraw = np.random.default_rng([int(seed), 13, int(index), 1])
    lo, hi = paper_fill_range(row)
    redraws = 0
    while redraws < MAX_FILL_REDRAWS:
        redraws += 1
        new = paper_instance(row, _trial_rng(seed, index), fill=float(redraw.uniform(lo, hi)))
        fluid = float(new.model.fluid_volume_cm3)
        cand = replace(obj, mass_g=max(float(new.model.mass_g) - fluid, 0.5), fluid_g=fluid)
        inst, obj = new, cand
        if holding_margin(obj, lift, caps) >= 1.0:
            break
    return inst, obj, redraws


def run_trials(
    settings: TrialSettings,
    pipeline=None,
    progress: bool = False,
    perceive=None,
    perceive_oracle=None,
) -> list[Trial]:
    """Every trial of the protocol; the same world, lift and sensor noise for each arm.

    Each trial's scene is rendered once and shared by every arm that looks at it: the vision arms
    run the default Pipeline on it (with the IMU reading consistent with the rendered marker), the
    `oracle_slip` arm the same pipeline with the scene's true detections and marker pose.
    `perceive(render seed, instance, scene config, pipeline, true object) -> (GraspPlan | None,
    dict of perception fields)` replaces the render + pipeline step (tests use it to feed known
    estimates), `perceive_oracle` the oracle's (default: `perceive`)."""
    for a in settings.arms:
        if a not in ALL_ARMS:
            raise ConfigError(f"unknown arm '{a}'; choose from {list(ALL_ARMS)}")
    n = settings.n_trials or (PAPER_TRIALS_PER_ARM if settings.protocol == "paper" else 128)
    if settings.limit is not None:
        if settings.limit < 1:
            raise ConfigError(f"--limit must be >= 1, got {settings.limit}")
        n = min(n, settings.limit)
    needs_vision = any(a in VISION_ARMS for a in settings.arms)
    needs_oracle = ORACLE_ARM in settings.arms
    perceive_oracle = perceive_oracle or perceive
    renders = (needs_vision and perceive is None) or (needs_oracle and perceive_oracle is None)
    if renders and pipeline is None:
        from ..pipeline import Pipeline

        pipeline = Pipeline.default()
    cfg = scene_config(settings.scale)
    it = trial_targets(settings.protocol, n, settings.seed)
    if progress:
        try:
            from tqdm import tqdm

            it = tqdm(it, total=n, desc=f"trials ({settings.protocol})", unit="trial")
        except ImportError:  # the progress bar is optional
            pass
    out = []
    for i, rseed, inst, rng in it:
        obj, lift = true_object(inst.model, rng, inst.paper_row)
        redraws = 0
        if settings.protocol == "paper" and settings.holdable_only:
            inst, obj, redraws = holdable_fill(inst, obj, lift, settings.seed, i)
        sensor_seed = int(rng.integers(1 << 30))
        scene = None
        if renders:
            from .render import render_scene

            scene = render_scene(rseed, cfg, target=inst)  # once per trial, for every arm
        plan, info = None, {}
        if needs_vision:
            plan, info = (
                perceive(rseed, inst, cfg, pipeline, obj)
                if perceive is not None
                else _perceive_scene(scene, pipeline)
            )
        oplan, oinfo = None, None
        if needs_oracle:
            if perceive_oracle is not None:
                oplan, oinfo = perceive_oracle(rseed, inst, cfg, pipeline, obj)
            else:
                oplan, oinfo = _perceive_scene(scene, pipeline, oracle=cfg)
        trial = Trial(
            i,
            rseed,
            obj.name,
            obj.category,
            obj.material,
            obj.grasp_type.value,
            obj.total_g,
            obj.friction,
            obj.crush_force_n,
            holding_margin=holding_margin(obj, lift),
            fill_redraws=redraws,
            oracle=oinfo,
            **info,
        )
        for arm in settings.arms:
            p, inf = (oplan, oinfo) if arm == ORACLE_ARM else (plan, info)
            if arm != "slip_only" and p is None:
                cause = _perception_cause_name(inf, oracle=arm == ORACLE_ARM)
                trial.arms[arm] = ArmOutcome(
                    arm,
                    False,
                    cause,
                    "not-run",
                    None,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    error=inf.get("perception_error"),
                )
                continue
            res = execute(obj, p, arm, seed=sensor_seed, lift=lift)
            if arm != "slip_only":
                res = blame_perception(
                    res,
                    arm,
                    obj,
                    inf.get("target_ok"),
                    inf.get("perceived_category"),
                    inf.get("perceived_material"),
                )
            trial.arms[arm] = res
        out.append(trial)
    return out


def blame_perception(
    res: ArmOutcome,
    arm: str,
    obj: SimObject,
    target_ok: bool | None,
    category: str | None,
    material: str | None,
) -> ArmOutcome:
    """A vision arm's failed grasp on a plan made for the wrong object (``target_ok`` False),
    category (hence grasp type) or material is perception's fault: its cause becomes
    "detection" ("target" for the oracle arm, whose boxes are true) or "material"."""
    if res.success:
        return res
    if target_ok is False or category not in (None, obj.category):
        return _with_cause(res, "target" if arm == ORACLE_ARM else "detection")
    if material not in (None, obj.material):
        return _with_cause(res, "material")
    return res


def _with_cause(res: ArmOutcome, cause: str) -> ArmOutcome:
    from dataclasses import replace

    return replace(res, cause=cause)


def _perception_cause_name(info: dict, oracle: bool = False) -> str:
    cause = info.get("perception_cause") or "perception"
    # with the true boxes, finding no target near the marker is the target choice's failure
    return "target" if oracle and cause == "detection" else cause


def _perceive_rendered(rseed: int, inst, cfg, pipeline, obj=None) -> tuple[GraspPlan | None, dict]:
    """Render the trial's scene and run `pipeline` on it (the default perception step)."""
    from .render import render_scene

    return _perceive_scene(render_scene(rseed, cfg, target=inst), pipeline)


def _perceive_scene(scene, pipeline, oracle=None) -> tuple[GraspPlan | None, dict]:
    """Run `pipeline` on a rendered scene; with `oracle` (the scene config), on its true detections
    and marker pose instead of the detector's and the marker search's."""
    from .geometry import imu_for_marker

    imu = imu_for_marker(
        scene.marker_rvec,
        float(scene.scene["camera_pitch_deg"]),
        pipeline.config.aruco.marker_mount_yaw_deg,
    )
    truth = next((o for o in scene.objects if o["is_target"]), None)
    pipe = pipeline
    if oracle is not None:
        from .oracle_perception import oracle_pipeline

        pipe = oracle_pipeline(pipeline, scene, oracle)
    try:
        res = pipe.run(scene.image_bgr, imu)
    except VisgraspError as exc:
        cause = _perception_cause(exc)
        return None, {
            "perception_error": f"{cause}: {' '.join(str(exc).split())[:160]}",
            "perception_cause": cause,
        }
    ok = truth is not None and box_iou(res.target.bbox_xyxy, truth["bbox_xyxy"]) >= 0.5
    return res.plan, {
        "perceived_category": res.target.category,
        "perceived_material": res.material.label,
        "perceived_mass_g": float(res.weight.grams),
        "target_ok": bool(ok),
    }


def truth_plan(obj: SimObject, config=None) -> GraspPlan:
    """The plan the default planner makes when perception reports the object's true category,
    material and mass (a tight +-10% bracket)."""
    from ..config import ForceConfig
    from ..physics.force import ForcePlanner

    cfg = config or ForceConfig()
    cfg = cfg.model_copy(update={"friction": {**cfg.friction, obj.material: obj.friction}})
    m = obj.total_g
    w = WeightEstimate(grams=m, lower_g=0.9 * m, upper_g=1.1 * m, rule="true mass")
    return ForcePlanner(cfg).plan(obj.category, w, obj.material, imu=None)


# ------------------------------------------------------------------------------------------
# Summary and report


def summarize(trials: list[Trial], arms: tuple[str, ...] = ALL_ARMS) -> dict:
    """The figures of the report, all counted from the per-trial outcomes."""
    summary: dict = {
        "trials": len(trials),
        "arms": {},
        "beyond_glove": sum(1 for t in trials if _beyond(t)),
        # holdable, but not once it slides: kinetic friction (0.8 x static in the mock) must then
        # stop it, and the largest squeeze allowed gives less than that
        "no_slip_window": sum(1 for t in trials if _no_slip_window(t)),
        "fill_redrawn_trials": sum(1 for t in trials if t.fill_redraws > 0),
        "fill_redraws": sum(t.fill_redraws for t in trials),
        "object_mass_g": {
            name: _mean([t.true_mass_g for t in trials if t.object == name])
            for name in sorted({t.object for t in trials})
        },
    }
    for arm in arms:
        outs = [(t, t.arms[arm]) for t in trials if arm in t.arms]
        if not outs:
            continue
        ok = [o for _, o in outs if o.success]
        ran = [o for _, o in outs if o.outcome != "not-run"]
        fails = Counter(o.cause for _, o in outs if not o.success)
        tts = [o.time_to_stable_s for o in ok if o.time_to_stable_s is not None]

        def groups(key, outs=outs):
            g: dict = {}
            for t, o in outs:
                s = g.setdefault(key(t), [0, 0])
                s[0] += int(o.success)
                s[1] += 1
            return {
                k: {"successes": v[0], "trials": v[1], "success_rate": v[0] / v[1]}
                for k, v in sorted(g.items())
            }

        summary["arms"][arm] = {
            "trials": len(outs),
            "successes": len(ok),
            "success_rate": len(ok) / len(outs),
            "perception_failures": sum(1 for _, o in outs if o.outcome == "not-run"),
            "failures_beyond_glove": sum(1 for t, o in outs if not o.success and _beyond(t)),
            "failures_no_slip_window": sum(
                1 for t, o in outs if not o.success and _no_slip_window(t)
            ),
            "failures": dict(sorted(fails.items())),
            "mean_index_force_n": _mean([o.final_index_n for o in ran]),
            "std_index_force_n": _std([o.final_index_n for o in ran]),
            "mean_peak_index_force_n": _mean([o.peak_index_n for o in ran]),
            "mean_thumb_torque_nmm": _mean([o.final_thumb_torque_nmm for o in ran]),
            "std_thumb_torque_nmm": _std([o.final_thumb_torque_nmm for o in ran]),
            "mean_time_to_stable_s": _mean(tts),
            "per_object": groups(lambda t: t.object),
            "per_grasp_type": groups(lambda t: t.grasp_type),
            "force_per_object": {
                name: {
                    "index_n": _mean(
                        [
                            o.final_index_n
                            for t, o in outs
                            if t.object == name and o.outcome != "not-run"
                        ]
                    ),
                    "thumb_nmm": _mean(
                        [
                            o.final_thumb_torque_nmm
                            for t, o in outs
                            if t.object == name and o.outcome != "not-run"
                        ]
                    ),
                }
                for name in sorted({t.object for t, _ in outs})
            },
        }
    return summary


def _beyond(t: Trial) -> bool:
    return t.holding_margin is not None and t.holding_margin < 1.0


def _no_slip_window(t: Trial) -> bool:
    """Holdable (margin >= 1), but only by a grasp that never lets it slide: once it slides, the
    largest allowed squeeze under kinetic friction no longer carries the lift's peak load."""
    m = t.holding_margin
    return m is not None and 1.0 <= m < 1.0 / KINETIC_RATIO


def _mean(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return statistics.fmean(xs) if xs else None


def _std(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return statistics.stdev(xs) if len(xs) > 1 else (0.0 if xs else None)


def over_seeds(summaries: list[dict]) -> dict:
    """Mean (std) over seeds of each arm's success rate and mean index force."""
    out = {}
    arms = {a for s in summaries for a in s["arms"]}
    for arm in sorted(arms):
        rates = [s["arms"][arm]["success_rate"] for s in summaries if arm in s["arms"]]
        forces = [s["arms"][arm]["mean_index_force_n"] for s in summaries if arm in s["arms"]]
        out[arm] = {
            "success_rate_mean": _mean(rates),
            "success_rate_std": _std(rates),
            "mean_index_force_n_mean": _mean(forces),
            "mean_index_force_n_std": _std(forces),
            "seeds": len(rates),
        }
    return out


def _f(x, fmt="{:.2f}") -> str:
    return "-" if x is None else fmt.format(x)


def markdown_report(summaries: dict[int, dict], protocol: str) -> str:
    """The report: success per arm (mean (std) over seeds), per grasp type and per object, forces
    in the layout of the paper's Table 5, and failure causes."""
    seeds = sorted(summaries)
    first = summaries[seeds[0]]
    arms = list(first["arms"])
    agg = over_seeds([summaries[s] for s in seeds])
    lines = [
        f"### End-to-end grasp trials (`--protocol {protocol}`, seeds {', '.join(map(str, seeds))})",
        "",
    ]
    lines += [
        "| arm | success, mean (std) over seeds | trials per seed | perception failures | failures by cause "
        "| mean final index force over the grasps run (N) | mean time to stable grasp, successes (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for a in arms:
        g = agg[a]
        fails = Counter()
        for s in seeds:
            fails.update(summaries[s]["arms"][a]["failures"])
        pf = sum(summaries[s]["arms"][a]["perception_failures"] for s in seeds)
        tts = _mean([summaries[s]["arms"][a]["mean_time_to_stable_s"] for s in seeds])
        lines.append(
            f"| {a} | {g['success_rate_mean']:.1%} ({_f(g['success_rate_std'], '{:.1%}')}) | "
            f"{first['arms'][a]['trials']} | {pf} | "
            f"{', '.join(f'{k} {v}' for k, v in sorted(fails.items())) or 'none'} | "
            f"{_f(g['mean_index_force_n_mean'])} | {_f(tts)} |"
        )
    beyond = sum(summaries[sd].get("beyond_glove", 0) for sd in seeds)
    redrawn = sum(summaries[sd].get("fill_redrawn_trials", 0) for sd in seeds)
    if redrawn:
        n_all = sum(summaries[sd]["trials"] for sd in seeds)
        lines += [
            "",
            (
                f"Holdable draw: {redrawn} of the {n_all} trials had their fill level redrawn "
                f"({sum(summaries[sd].get('fill_redraws', 0) for sd in seeds)} redraws in all, at "
                f"most {MAX_FILL_REDRAWS} per trial) because at the first draw no arm could hold "
                "the true object (the same object for every arm; the paper lifted objects its "
                "glove could hold)."
            ),
        ]
    if beyond:
        per_arm = ", ".join(
            f"{a} {sum(summaries[sd]['arms'][a].get('failures_beyond_glove', 0) for sd in seeds)}"
            for a in arms
        )
        n_all = sum(summaries[sd]["trials"] for sd in seeds)
        ask, them = ("asks", "it") if beyond == 1 else ("ask", "them")
        lines += [
            "",
            (
                f"{beyond} of the {n_all} trials {ask} more than the glove can give: at the "
                "object's true friction, the largest squeeze its actuators allow without "
                "breaking it (thumb pad, opposed fingertips, failure force) holds less than "
                f"the lift's peak load, so no arm can hold {them}. Failures among them: "
                f"{per_arm}."
            ),
        ]
    window = sum(summaries[sd].get("no_slip_window", 0) for sd in seeds)
    if window:
        per_arm = ", ".join(
            f"{a} {sum(summaries[sd]['arms'][a].get('failures_no_slip_window', 0) for sd in seeds)}"
            for a in arms
        )
        lines += [
            "",
            (
                f"{window} of the {sum(summaries[sd]['trials'] for sd in seeds)} trials are "
                "holdable only by a grasp that never lets the object slide: their margin is "
                f"between 1 and {1 / KINETIC_RATIO:.2f} (kinetic friction is {KINETIC_RATIO:g} x "
                "static, so once the object slides the largest squeeze its failure force and the "
                "actuators allow no longer carries the lift's peak load; slip control can only "
                f"wait for the load to fall). Failures among them: {per_arm}."
            ),
        ]
    lines += _light_objects(summaries, seeds, arms)
    lines += [
        "",
        f"Per grasp type (seed {seeds[0]}; successes / trials):",
        "",
        "| grasp type | " + " | ".join(arms) + " |",
        "|---" * (len(arms) + 1) + "|",
    ]
    gts = sorted({k for a in arms for k in first["arms"][a]["per_grasp_type"]})
    for gt in gts:
        cells = [_cell(first["arms"][a]["per_grasp_type"].get(gt)) for a in arms]
        lines.append(f"| {gt} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Per object, with forces in Table 5's layout (seed {seeds[0]}; mean final index force N / "
        "thumb torque N*mm over the grasps run):",
        "",
        "| object | " + " | ".join(f"{a} success | {a} index N / thumb N*mm" for a in arms) + " |",
        "|---" * (2 * len(arms) + 1) + "|",
    ]
    objs = sorted({k for a in arms for k in first["arms"][a]["per_object"]})
    for o in objs:
        cells = []
        for a in arms:
            fp = first["arms"][a]["force_per_object"].get(o, {})
            cells += [
                _cell(first["arms"][a]["per_object"].get(o)),
                f"{_f(fp.get('index_n'))} / {_f(fp.get('thumb_nmm'), '{:.0f}')}",
            ]
        lines.append(f"| {o} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


LIGHT_OBJECT_G = 100.0  # "light": the cutlery of Table 3 (the paper's spoons: 3 g and 48 g)


def _light_objects(summaries: dict[int, dict], seeds: list[int], arms: list[str]) -> list[str]:
    """Mean final index force per light object and arm, the mean over seeds of each seed's mean
    over the grasps run (the paper's Table 5: plastic spoon 0.75 N vision against 2 N slip only)."""
    light = sorted(
        {
            o
            for sd in seeds
            for o, m in summaries[sd].get("object_mass_g", {}).items()
            if m < LIGHT_OBJECT_G
        }
    )
    if not light:
        return []
    out = [
        "",
        (
            f"Light objects (true mass < {LIGHT_OBJECT_G:.0f} g), mean final index force over "
            "the grasps run, N (mean over seeds):"
        ),
        "",
        "| object | mean mass (g) | " + " | ".join(arms) + " |",
        "|---" * (len(arms) + 2) + "|",
    ]
    for o in light:
        mass = _mean([summaries[sd]["object_mass_g"].get(o) for sd in seeds])
        cells = [
            _f(
                _mean(
                    [
                        summaries[sd]["arms"][a]["force_per_object"].get(o, {}).get("index_n")
                        for sd in seeds
                        if a in summaries[sd]["arms"]
                    ]
                )
            )
            for a in arms
        ]
        out.append(f"| {o} | {_f(mass, '{:.0f}')} | " + " | ".join(cells) + " |")
    return out


def _cell(g) -> str:
    return "-" if not g else f"{g['successes']}/{g['trials']}"


def write_report(out_dir: Path, trials_by_seed: dict[int, list[Trial]], protocol: str) -> Path:
    """trials.json (per trial), summary.json, report.md and PNG plots into `out_dir`."""
    from ..errors import require

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summaries = {s: summarize(t) for s, t in trials_by_seed.items()}
    (out_dir / "trials.json").write_text(
        json.dumps(
            {str(s): [t.to_dict() for t in ts] for s, ts in trials_by_seed.items()}, indent=1
        )
    )
    (out_dir / "summary.json").write_text(
        json.dumps(
            {
                "per_seed": {str(s): v for s, v in summaries.items()},
                "over_seeds": over_seeds(list(summaries.values())),
            },
            indent=1,
        )
    )
    md = markdown_report(summaries, protocol)
    require("matplotlib", "eval")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = summaries[min(summaries)]
    arms = list(first["arms"])
    agg = over_seeds(list(summaries.values()))
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.bar(
        arms,
        [agg[a]["success_rate_mean"] * 100 for a in arms],
        yerr=[(agg[a]["success_rate_std"] or 0) * 100 for a in arms],
        color=["C0", "C1", "C2", "C3"][: len(arms)],
    )
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    ax.set_title(f"grasp success per arm ({protocol})")
    fig.tight_layout()
    fig.savefig(out_dir / "success_per_arm.png", dpi=100)
    plt.close(fig)
    for key, fname, title in (
        ("per_grasp_type", "success_per_grasp_type.png", "per grasp type"),
        ("per_object", "success_per_object.png", "per object"),
    ):
        cats = sorted({k for a in arms for k in first["arms"][a][key]})
        fig, ax = plt.subplots(figsize=(max(5, 0.6 * len(cats) * len(arms) / 2), 3.6))
        x = np.arange(len(cats))
        w = 0.8 / len(arms)
        for j, a in enumerate(arms):
            ax.bar(
                x + j * w,
                [first["arms"][a][key].get(c, {}).get("success_rate", 0) * 100 for c in cats],
                w,
                label=a,
            )
        ax.set_xticks(
            x + 0.4 - w / 2,
            cats,
            rotation=45 if key == "per_object" else 0,
            ha="right" if key == "per_object" else "center",
        )
        ax.set_ylabel("success (%)")
        ax.set_ylim(0, 100)
        ax.set_title(f"grasp success {title}")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out_dir / fname, dpi=100)
        plt.close(fig)
    objs = sorted({k for a in arms for k in first["arms"][a]["force_per_object"]})
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    x = np.arange(len(objs))
    w = 0.8 / len(arms)
    for j, a in enumerate(arms):
        fp = first["arms"][a]["force_per_object"]
        axes[0].bar(x + j * w, [fp.get(o, {}).get("index_n") or 0 for o in objs], w, label=a)
        axes[1].bar(x + j * w, [fp.get(o, {}).get("thumb_nmm") or 0 for o in objs], w, label=a)
    for ax, lab in zip(axes, ("index force (N)", "thumb torque (N*mm)"), strict=True):
        ax.set_xticks(x + 0.4 - w / 2, objs, rotation=60, ha="right", fontsize=7)
        ax.set_ylabel(lab)
    axes[0].legend(fontsize=7)
    fig.suptitle("final forces per object (Table 5 layout)")
    fig.tight_layout()
    fig.savefig(out_dir / "forces.png", dpi=100)
    plt.close(fig)
    md += (
        "\n![success per arm](success_per_arm.png) ![per grasp type](success_per_grasp_type.png)\n\n"
        "![per object](success_per_object.png)\n\n![forces](forces.png)\n"
    )
    (out_dir / "report.md").write_text(md, encoding="utf-8")
    return out_dir / "report.md"
