"""`visgrasp grasp`: image (or a saved plan) -> pipeline -> slip controller on a mock or serial glove.

Top floor: composes visgrasp.pipeline (imported only when an image is given) with visgrasp.control
and prints what happened; `--plan FILE` replays a GraspPlan (or a GraspResult's plan) without vision.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..errors import InputError

EXIT_HELD, EXIT_NOT_HELD = 0, 1


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "grasp",
        help="image -> grasp plan -> slip controller on a glove (mock or serial)",
        description="Run the pipeline on IMAGE (or load --plan FILE), then grasp with the slip controller on the "
        "chosen backend and print what happened. Exit code 0 when the object was held, 1 when not.",
    )
    p.add_argument("image", nargs="?", help="first-person image (JPEG/PNG); omit with --plan")
    p.add_argument(
        "--plan",
        help="GraspPlan JSON (or a GraspResult JSON with a plan) to replay instead of an image",
    )
    p.add_argument(
        "--backend",
        default="mock",
        help="'mock' (simulated glove) or 'serial:URL' (device path, "
        "socket://127.0.0.1:PORT, loop://)",
    )
    p.add_argument(
        "--imu",
        help="JSON file with an ImuReading or a raw window (fused by the EKF), as `visgrasp run`",
    )
    p.add_argument(
        "--imu-calibration",
        help="with a raw --imu window: the IMU calibration JSON (ImuCalibration)",
    )
    p.add_argument("--material", help="surface material of the target, skipping the classifier")
    p.add_argument("--config", help="pipeline configuration (.toml or .json)")
    p.add_argument(
        "--mode",
        choices=("vision", "baseline"),
        default="vision",
        help="start from the plan's forces (vision) or from 2 N / 200 N*mm (baseline slip-grasp)",
    )
    p.add_argument(
        "--object",
        help="mock only: simulated object to hold (default: one with the plan's mass and friction)",
    )
    p.add_argument("--seed", type=int, default=0, help="mock only: sensor-noise seed")
    p.add_argument(
        "--watchdog-ms",
        type=float,
        default=50.0,
        help="controller watchdog: a loop stall this long releases the glove (real backends)",
    )
    p.add_argument(
        "--link-timeout-ms",
        type=int,
        default=100,
        help="serial only: the device releases the glove after this long without a frame",
    )
    p.add_argument("--log", help="write the grasp time series here (.json or .csv)")
    p.add_argument("--json", action="store_true", help="print a JSON summary instead of text")
    p.set_defaults(func=_cmd_grasp)


def load_plan(path: str | Path):
    """A GraspPlan from a JSON file holding a GraspPlan or a GraspResult with a plan."""
    from pydantic import ValidationError

    from ..errors import from_validation
    from ..records import GraspPlan, GraspResult

    p = Path(path)
    if not p.is_file():
        raise InputError(f"plan file not found: {p}")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"plan file {p} is not JSON: {exc}") from None
    try:
        if isinstance(data, dict) and "plan" in data and "grasp_type" not in data:
            result = GraspResult.model_validate(data)
            if result.plan is None:
                raise InputError(f"{p} is a GraspResult without a plan")
            return result.plan
        return GraspPlan.model_validate(data)
    except ValidationError as exc:
        raise from_validation(exc, f"plan file {p}", InputError) from None


def make_backend(spec: str, obj=None, seed: int = 0, link_timeout_ms: int = 100):
    """'mock' -> MockBackend(obj); 'serial:URL' -> SerialBackend(URL)."""
    if spec == "mock":
        from ..control.mock import MockBackend

        return MockBackend(obj, seed=seed)
    if spec.startswith("serial:"):
        url = spec[len("serial:") :]
        if not url:
            raise InputError(
                "--backend serial: needs a URL, e.g. serial:/dev/ttyACM0 or serial:socket://127.0.0.1:7000"
            )
        from ..control.serial_backend import SerialBackend

        return SerialBackend(url, link_timeout_ms=link_timeout_ms)
    raise InputError(f"unknown backend '{spec}'; use 'mock' or 'serial:URL'")


def simulated_object(name: str | None, plan):
    """The mock's object: a named one, or one with the plan's own mass and friction."""
    from ..control.sim import OBJECTS, SimObject

    if name is not None:
        if name not in OBJECTS:
            raise InputError(f"unknown simulated object '{name}'; choose from {', '.join(OBJECTS)}")
        return OBJECTS[name]
    if plan is None:
        raise InputError("the mock needs an object: give --object NAME or a plan")
    return SimObject(
        f"{plan.material} object of the plan",
        float(plan.mass_g),
        float(plan.friction_coefficient),
        plan.grasp_type,
        material=plan.material,
    )


def _plan_from_image(args):
    try:
        from ..pipeline import Pipeline
    except ModuleNotFoundError as exc:  # pragma: no cover - depends on what is installed/written
        raise InputError(f"the vision pipeline is not available ({exc}); use --plan FILE") from None
    from ..config import PipelineConfig
    from .run import load_imu

    imu = load_imu(args.imu, args.imu_calibration)  # checked (and fused) before the models load
    cfg = PipelineConfig.load(args.config) if args.config else None
    result = Pipeline(cfg).run(args.image, imu, material=args.material)
    if result.plan is None:
        raise InputError(f"the pipeline produced no grasp plan for {args.image}")
    return result.plan, result


def _cmd_grasp(args) -> int:
    from ..control.controller import ControllerConfig, SlipController

    if (args.image is None) == (args.plan is None):
        raise InputError("give either an IMAGE or --plan FILE (not both)")
    if args.log and Path(args.log).suffix.lower() not in (".json", ".csv"):
        raise InputError(f"--log must end in .json or .csv, got '{args.log}'")
    result = None
    if args.plan and (args.imu or args.imu_calibration):
        raise InputError("--imu and --imu-calibration apply to an IMAGE, not to a --plan")
    if args.plan:
        plan = load_plan(args.plan)
    else:
        plan, result = _plan_from_image(args)
    obj = simulated_object(args.object, plan) if args.backend == "mock" else None
    if not (args.watchdog_ms > 0 and math.isfinite(args.watchdog_ms)):
        raise InputError(f"--watchdog-ms must be > 0, got {args.watchdog_ms}")
    if not 20 <= args.link_timeout_ms <= 2000:
        raise InputError(f"--link-timeout-ms must be in 20..2000, got {args.link_timeout_ms}")
    backend = make_backend(args.backend, obj, args.seed, args.link_timeout_ms)
    cfg = ControllerConfig(mode=args.mode, watchdog_s=args.watchdog_ms / 1000.0)
    with backend:
        glog = SlipController(backend, cfg).run(plan, grasp_type=plan.grasp_type)
        truth = backend.object_status() if args.backend == "mock" else None
        link = backend.link_stats() if hasattr(backend, "link_stats") else None
    if args.log:
        glog.write(args.log)
    summary = _summary(plan, glog, truth, link, result)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(_text(summary, args))
    return (
        EXIT_HELD if glog.outcome == "held" and (truth is None or truth.success) else EXIT_NOT_HELD
    )


def _summary(plan, glog, truth, link, result) -> dict:
    names = glog.actuator_names

    def at(values, name):
        return float(values[names.index(name)]) if name in names else math.nan

    out = {
        "target": getattr(getattr(result, "target", None), "category", None),
        "plan": {
            "grasp_type": plan.grasp_type.value,
            "index_force_n": plan.finger_forces_n.get("index", 0.0),
            "thumb_torque_nmm": plan.thumb_torque_nmm,
            "force_cap_n": plan.force_cap_n,
            "mass_g": plan.mass_g,
            "material": plan.material,
            # world gravity in the glove frame the plan used (None: planned without an IMU)
            "gravity_in_glove": plan.gravity_in_glove,
        },
        "mode": glog.mode,
        "outcome": glog.outcome,
        "error": glog.error,
        "slip_events": glog.slip_events,
        "force_steps": glog.force_steps,
        "cap_reached": glog.cap_reached,
        "initial": {
            "index_force_n": at(glog.initial_targets, "index"),
            "thumb_torque_nmm": at(glog.initial_targets, "thumb_rotation"),
        },
        "final": {
            "index_force_n": at(glog.final_targets, "index"),
            "thumb_torque_nmm": at(glog.final_targets, "thumb_rotation"),
        },
        "samples": len(glog),
        "duration_s": (glog.t_s[-1] - glog.t_s[0]) if len(glog) > 1 else 0.0,
        "clamps": sum(
            e.kind in ("plan-clamped", "command-clamped", "non-finite") for e in glog.events
        ),
    }
    if truth is not None:
        out["simulation"] = {
            "outcome": truth.outcome,
            "success": truth.success,
            "max_normal_n": truth.max_normal_n,
            "max_slip_mm": truth.max_slip_mm,
        }
    if link is not None:
        out["link"] = link
    return out


def _text(s: dict, args) -> str:
    p = s["plan"]
    lines = []
    if s["target"]:
        lines.append(f"target: {s['target']} ({p['material']}, {p['mass_g']:.0f} g)")
    lines.append(
        f"plan: {p['grasp_type']} grasp, index {p['index_force_n']:.2f} N, thumb {p['thumb_torque_nmm']:.1f} N*mm,"
        f" cap {p['force_cap_n']:.2f} N"
    )
    lines.append(
        f"controller ({s['mode']}, backend {args.backend}): {s['outcome']}"
        + (f" - {s['error']}" if s["error"] else "")
    )
    lines.append(
        f"  start index {s['initial']['index_force_n']:.2f} N / thumb {s['initial']['thumb_torque_nmm']:.1f} N*mm;"
        f" end {s['final']['index_force_n']:.2f} N / {s['final']['thumb_torque_nmm']:.1f} N*mm;"
        f" {s['slip_events']} slip(s), {s['force_steps']} force step(s)"
        + (", cap reached" if s["cap_reached"] else "")
    )
    if "simulation" in s:
        sim = s["simulation"]
        lines.append(
            f"  simulated object: {sim['outcome']} (peak normal {sim['max_normal_n']:.2f} N, "
            f"slid {sim['max_slip_mm']:.1f} mm)"
        )
    if s["clamps"]:
        lines.append(f"  safety: {s['clamps']} value(s) clamped or replaced")
    if args.log:
        lines.append(f"grasp log written to {args.log}")
    return "\n".join(lines)
