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
from ..errors import ConfigError, MarkerError, NoTargetError, VisgraspError
from ..fragility import default_fragility
from ..records import GraspPlan, WeightEstimate

ARMS = ("vision_slip", "slip_only", "vision_only")
PROTOCOLS = ("paper", "extended")
PAPER_TRIALS_PER_ARM = 64  # the paper's 64 real trials per arm over its 15 objects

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
MATERIAL_FRICTION: dict[str, float] = {"plastic": 0.40, "metal": 0.35, "glass": 0.32, "ceramic": 0.35, "wood": 0.45}
TIP_DROP_MM = 8.0  # thin objects in a tip pinch are lost after a short slide (as the mock's spoons)

# Vision only: the plan's forces, never raised. With "and" fusion the FSR test alone can veto every
# slip, so an FSR threshold no reading reaches switches slip detection off.
VISION_ONLY = {"fsr_slip_n": 1000.0}


@dataclass(frozen=True)
class ArmOutcome:
    """One arm's grasp of one trial's object."""

    arm: str
    success: bool
    cause: str | None  # None on success; marker | detection | material | perception | slip | crush | squeeze-out | other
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
    arms: dict[str, ArmOutcome] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------------------------------------
# The world and one grasp


def grasp_type_for(category: str):
    from ..records import GraspType

    return DEFAULT_GRASP_TYPES.get(category, GraspType.CYLINDER)


def true_object(model, rng: np.random.Generator, paper_row: str | None = None) -> tuple[SimObject, LiftProfile]:
    """The simulated object for a rendered instance: its true mass and fluid, its friction (the
    closest mock object's, or the material's) with a +-15% spread, and a failure force drawn from
    the fragility table's log-normal spread for its material and category; and the arm's lift."""
    cat, mat = model.category, model.material
    if mat not in MATERIAL_FRICTION:  # apple skin: the five-class material set's closest, as the mock's apple
        mat = "wood"
    fluid = float(model.fluid_volume_cm3) if model.fixed_mass_g is None else 0.0
    total = float(model.mass_g)
    shell = max(total - fluid, 0.5)
    base = OBJECTS.get(PAPER_PHYSICS.get(paper_row or "", ""))
    mu0 = base.friction if base is not None else MATERIAL_FRICTION.get(mat, 0.4)
    gt = grasp_type_for(cat)
    fr = default_fragility().lookup(mat, cat)
    crush = fr.median_n * math.exp(fr.log_sigma * rng.standard_normal())
    obj = SimObject(name=paper_row or model.name, mass_g=shell, friction=mu0 * rng.uniform(0.85, 1.15),
                    grasp_type=gt, crush_force_n=crush, failure_mode=fr.mode, fluid_g=fluid,
                    drop_mm=TIP_DROP_MM if gt.value == "tip" else 20.0, material=mat, category=cat)
    lift = LiftProfile(peak_accel_mps2=rng.uniform(1.0, 3.0), duration_s=rng.uniform(0.5, 0.8))
    return obj, lift


def execute(obj: SimObject, plan: GraspPlan | None, arm: str, *, seed: int = 0,
            lift: LiftProfile | None = None) -> ArmOutcome:
    """Grasp `obj` on a fresh MockBackend: `plan` for the vision arms, none for slip only."""
    if arm not in ARMS:
        raise ConfigError(f"unknown arm '{arm}'; choose from {list(ARMS)}")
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
        cause = {"dropped": "slip", "slipping": "slip", "crushed": "crush",
                 "squeezed-out": "squeeze-out"}.get(st.outcome, "other")
    return ArmOutcome(arm, success, cause, st.outcome, _time_to_stable(glog) if success else None,
                      col(glog.peak_command, "index"), col(glog.final_targets, "index"),
                      col(glog.peak_command, "thumb_rotation"), col(glog.final_targets, "thumb_rotation"),
                      glog.slip_events, glog.error)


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


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _perception_cause(exc: VisgraspError) -> str:
    partial = getattr(exc, "partial", None)
    if isinstance(exc, MarkerError) or (partial is not None and partial.marker is None):
        return "marker"
    if isinstance(exc, NoTargetError) or (partial is not None and partial.target is None):
        return "detection"
    if partial is not None and partial.material is None:
        return "material"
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


def scene_config(scale: float = 1.0):
    from .render import SceneConfig

    c = SceneConfig()
    if scale == 1.0:
        return c
    w, h = int(round(c.width * scale)), int(round(c.height * scale))
    return SceneConfig(width=w, height=h, fx=c.fx * w / c.width, fy=c.fy * h / c.height, cx=c.cx * w / c.width,
                       cy=c.cy * h / c.height)


def trial_targets(protocol: str, n: int, seed: int):
    """(index, render seed, Instance) of each trial: `paper` cycles through Table 3's 15 objects;
    `extended` draws random catalogue instances of every target category (fill level random)."""
    from ..eval.metrics import PAPER_TABLE3
    from .catalog import TARGET_CATEGORIES, paper_instance, random_instance

    if protocol not in PROTOCOLS:
        raise ConfigError(f"unknown protocol '{protocol}'; choose from {list(PROTOCOLS)}")
    rows = [r[0] for r in PAPER_TABLE3]
    for i in range(n):
        rng = np.random.default_rng([int(seed), 13, i])
        if protocol == "paper":
            inst = paper_instance(rows[i % len(rows)], rng)
        else:
            cats = (*TARGET_CATEGORIES, "apple")
            inst = random_instance(cats[int(rng.integers(len(cats)))], rng)
        yield i, int(seed) * 100_000 + i, inst, rng


def run_trials(settings: TrialSettings, pipeline=None, progress: bool = False, perceive=None) -> list[Trial]:
    """Every trial of the protocol; the same world, lift and sensor noise for each arm.

    `perceive(render seed, instance, scene config, pipeline, true object) -> (GraspPlan | None, dict
    of Trial fields)` replaces the render + pipeline
    step (tests use it to feed known estimates); by default the scene is rendered and the default
    Pipeline runs on it with the IMU reading consistent with the rendered marker."""
    for a in settings.arms:
        if a not in ARMS:
            raise ConfigError(f"unknown arm '{a}'; choose from {list(ARMS)}")
    n = settings.n_trials or (PAPER_TRIALS_PER_ARM if settings.protocol == "paper" else 128)
    if settings.limit is not None:
        if settings.limit < 1:
            raise ConfigError(f"--limit must be >= 1, got {settings.limit}")
        n = min(n, settings.limit)
    needs_vision = any(a != "slip_only" for a in settings.arms)
    if needs_vision and perceive is None and pipeline is None:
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
        sensor_seed = int(rng.integers(1 << 30))
        plan, info = None, {}
        if needs_vision:
            plan, info = (perceive or _perceive_rendered)(rseed, inst, cfg, pipeline, obj)
        trial = Trial(i, rseed, obj.name, obj.category, obj.material, obj.grasp_type.value, obj.total_g,
                      obj.friction, obj.crush_force_n, **info)
        for arm in settings.arms:
            if arm != "slip_only" and plan is None:
                cause = _perception_cause_name(info)
                trial.arms[arm] = ArmOutcome(arm, False, cause, "not-run", None, 0.0, 0.0, 0.0, 0.0,
                                             error=info.get("perception_error"))
                continue
            res = execute(obj, plan, arm, seed=sensor_seed, lift=lift)
            if not res.success and arm != "slip_only":
                # the grasp failed on a plan made for the wrong object, category (hence grasp type) or
                # material: perception's fault
                if info.get("target_ok") is False or info.get("perceived_category") not in (None, obj.category):
                    res = _with_cause(res, "detection")
                elif info.get("perceived_material") not in (None, obj.material):
                    res = _with_cause(res, "material")
            trial.arms[arm] = res
        out.append(trial)
    return out


def _with_cause(res: ArmOutcome, cause: str) -> ArmOutcome:
    from dataclasses import replace

    return replace(res, cause=cause)


def _perception_cause_name(info: dict) -> str:
    return info.get("perception_cause") or "perception"


def _perceive_rendered(rseed: int, inst, cfg, pipeline, obj=None) -> tuple[GraspPlan | None, dict]:
    from .geometry import imu_for_marker
    from .render import render_scene

    scene = render_scene(rseed, cfg, target=inst)
    imu = imu_for_marker(scene.marker_rvec, float(scene.scene["camera_pitch_deg"]),
                         pipeline.config.aruco.marker_mount_yaw_deg)
    truth = next((o for o in scene.objects if o["is_target"]), None)
    try:
        res = pipeline.run(scene.image_bgr, imu)
    except VisgraspError as exc:
        cause = _perception_cause(exc)
        return None, {"perception_error": f"{cause}: {' '.join(str(exc).split())[:160]}",
                      "perception_cause": cause}
    ok = truth is not None and _iou(res.target.bbox_xyxy, truth["bbox_xyxy"]) >= 0.5
    return res.plan, {"perceived_category": res.target.category, "perceived_material": res.material.label,
                      "perceived_mass_g": float(res.weight.grams), "target_ok": bool(ok)}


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


def summarize(trials: list[Trial], arms: tuple[str, ...] = ARMS) -> dict:
    """The figures of the report, all counted from the per-trial outcomes."""
    summary: dict = {"trials": len(trials), "arms": {}}
    for arm in arms:
        outs = [(t, t.arms[arm]) for t in trials if arm in t.arms]
        if not outs:
            continue
        ok = [o for _, o in outs if o.success]
        ran = [o for _, o in outs if o.outcome != "not-run"]
        fails = Counter(o.cause for _, o in outs if not o.success)
        tts = [o.time_to_stable_s for o in ok if o.time_to_stable_s is not None]

        def groups(key):
            g: dict = {}
            for t, o in outs:
                s = g.setdefault(key(t), [0, 0])
                s[0] += int(o.success)
                s[1] += 1
            return {k: {"successes": v[0], "trials": v[1], "success_rate": v[0] / v[1]} for k, v in sorted(g.items())}

        summary["arms"][arm] = {
            "trials": len(outs),
            "successes": len(ok),
            "success_rate": len(ok) / len(outs),
            "perception_failures": sum(1 for _, o in outs if o.outcome == "not-run"),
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
                name: {"index_n": _mean([o.final_index_n for t, o in outs if t.object == name and o.outcome != "not-run"]),
                       "thumb_nmm": _mean([o.final_thumb_torque_nmm for t, o in outs
                                           if t.object == name and o.outcome != "not-run"])}
                for name in sorted({t.object for t, _ in outs})},
        }
    return summary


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
        out[arm] = {"success_rate_mean": _mean(rates), "success_rate_std": _std(rates),
                    "mean_index_force_n_mean": _mean(forces), "mean_index_force_n_std": _std(forces),
                    "seeds": len(rates)}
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
    lines = [f"### End-to-end grasp trials (`--protocol {protocol}`, seeds {', '.join(map(str, seeds))})", ""]
    lines += ["| arm | success, mean (std) over seeds | trials per seed | perception failures | failures by cause "
              "| mean final index force over the grasps run (N) | mean time to stable grasp, successes (s) |", "|---|---|---|---|---|---|---|"]
    for a in arms:
        g = agg[a]
        fails = Counter()
        for s in seeds:
            fails.update(summaries[s]["arms"][a]["failures"])
        pf = sum(summaries[s]["arms"][a]["perception_failures"] for s in seeds)
        tts = _mean([summaries[s]["arms"][a]["mean_time_to_stable_s"] for s in seeds])
        lines.append(f"| {a} | {g['success_rate_mean']:.1%} ({_f(g['success_rate_std'], '{:.1%}')}) | "
                     f"{first['arms'][a]['trials']} | {pf} | "
                     f"{', '.join(f'{k} {v}' for k, v in sorted(fails.items())) or 'none'} | "
                     f"{_f(g['mean_index_force_n_mean'])} | {_f(tts)} |")
    lines += ["", f"Per grasp type (seed {seeds[0]}; successes / trials):", "",
              "| grasp type | " + " | ".join(arms) + " |", "|---" * (len(arms) + 1) + "|"]
    gts = sorted({k for a in arms for k in first["arms"][a]["per_grasp_type"]})
    for gt in gts:
        cells = [_cell(first["arms"][a]["per_grasp_type"].get(gt)) for a in arms]
        lines.append(f"| {gt} | " + " | ".join(cells) + " |")
    lines += ["", f"Per object, with forces in Table 5's layout (seed {seeds[0]}; mean final index force N / "
              "thumb torque N*mm over the grasps run):", "",
              "| object | " + " | ".join(f"{a} success | {a} index N / thumb N*mm" for a in arms) + " |",
              "|---" * (2 * len(arms) + 1) + "|"]
    objs = sorted({k for a in arms for k in first["arms"][a]["per_object"]})
    for o in objs:
        cells = []
        for a in arms:
            fp = first["arms"][a]["force_per_object"].get(o, {})
            cells += [_cell(first["arms"][a]["per_object"].get(o)), f"{_f(fp.get('index_n'))} / {_f(fp.get('thumb_nmm'), '{:.0f}')}"]
        lines.append(f"| {o} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _cell(g) -> str:
    return "-" if not g else f"{g['successes']}/{g['trials']}"


def write_report(out_dir: Path, trials_by_seed: dict[int, list[Trial]], protocol: str) -> Path:
    """trials.json (per trial), summary.json, report.md and PNG plots into `out_dir`."""
    from ..errors import require

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summaries = {s: summarize(t) for s, t in trials_by_seed.items()}
    (out_dir / "trials.json").write_text(json.dumps({str(s): [t.to_dict() for t in ts]
                                                     for s, ts in trials_by_seed.items()}, indent=1))
    (out_dir / "summary.json").write_text(json.dumps({"per_seed": {str(s): v for s, v in summaries.items()},
                                                      "over_seeds": over_seeds(list(summaries.values()))}, indent=1))
    md = markdown_report(summaries, protocol)
    require("matplotlib", "eval")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = summaries[min(summaries)]
    arms = list(first["arms"])
    agg = over_seeds(list(summaries.values()))
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.bar(arms, [agg[a]["success_rate_mean"] * 100 for a in arms],
           yerr=[(agg[a]["success_rate_std"] or 0) * 100 for a in arms], color=["C0", "C1", "C2"][: len(arms)])
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    ax.set_title(f"grasp success per arm ({protocol})")
    fig.tight_layout()
    fig.savefig(out_dir / "success_per_arm.png", dpi=100)
    plt.close(fig)
    for key, fname, title in (("per_grasp_type", "success_per_grasp_type.png", "per grasp type"),
                              ("per_object", "success_per_object.png", "per object")):
        cats = sorted({k for a in arms for k in first["arms"][a][key]})
        fig, ax = plt.subplots(figsize=(max(5, 0.6 * len(cats) * len(arms) / 2), 3.6))
        x = np.arange(len(cats))
        w = 0.8 / len(arms)
        for j, a in enumerate(arms):
            ax.bar(x + j * w, [first["arms"][a][key].get(c, {}).get("success_rate", 0) * 100 for c in cats], w, label=a)
        ax.set_xticks(x + 0.4 - w / 2, cats, rotation=45 if key == "per_object" else 0, ha="right" if key == "per_object" else "center")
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
    md += "\n![success per arm](success_per_arm.png) ![per grasp type](success_per_grasp_type.png)\n\n" \
          "![per object](success_per_object.png)\n\n![forces](forces.png)\n"
    (out_dir / "report.md").write_text(md, encoding="utf-8")
    return out_dir / "report.md"
