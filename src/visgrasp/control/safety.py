"""Safety layer between the vision side and the actuators: plan checks, command clamp, watchdog.

`validate_plan` / `targets_from_plan` reject NaN/inf/negative/non-numeric plan values and clamp the
rest to the backend's limits; `SafetyGate` clamps and rate-limits every command before it is
written; `Watchdog` puts the glove in the safe state when the control loop stops ticking.
"""

from __future__ import annotations

import logging
import math
import numbers
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from pydantic import ValidationError

from ..errors import PlanningError, from_validation
from ..records import FINGERS, GraspPlan, GraspType
from .types import ActuatorKind, Capabilities, Command, CommandMode, Phase

log = logging.getLogger(__name__)

MAX_RATE_PERIODS = 5


@dataclass(frozen=True)
class SafetyEvent:
    """Something the safety layer changed or refused, with the controller time it happened."""

    t_s: float
    kind: (
        str  # plan-clamped | plan-rejected | command-clamped | rate-limited | non-finite | watchdog
    )
    message: str


def _plan_value(plan, name: str):
    try:
        return getattr(plan, name)
    except AttributeError:
        raise PlanningError(f"grasp plan has no field '{name}'") from None


def _check_number(label: str, value) -> float:
    # bool is an int and "5" converts with float(): neither is a force anybody meant to send.
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise PlanningError(
            f"grasp plan {label} is not a number: {value!r}; refusing to drive the glove"
        )
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise PlanningError(f"grasp plan {label} is not a number: {value!r}") from None
    if not math.isfinite(v):
        raise PlanningError(
            f"grasp plan {label} is not finite: {value!r}; refusing to drive the glove"
        )
    if v < 0:
        raise PlanningError(f"grasp plan {label} is negative ({v:g}); refusing to drive the glove")
    return v


def validate_plan(plan) -> GraspPlan:
    """The plan as a fully validated GraspPlan, or PlanningError naming the first bad field.

    A plan may arrive built with `model_construct`, from an old file or from a bug, so the fields
    the glove acts on are checked here with stricter rules than pydantic's lax conversion (no
    strings, no booleans, nothing non-finite, no force above the plan's own cap), and then the
    whole record is re-validated so that everything logged with it is a valid GraspPlan too.
    """
    if plan is None:
        raise PlanningError("no grasp plan given")
    forces = _plan_value(plan, "finger_forces_n")
    if not isinstance(forces, dict):
        raise PlanningError(
            f"grasp plan finger_forces_n must be a mapping, got {type(forces).__name__}"
        )
    unknown = [k for k in forces if k not in FINGERS]
    if unknown:
        raise PlanningError(
            f"grasp plan names unknown finger(s) {sorted(map(str, unknown))}; expected {FINGERS}"
        )
    f = {name: _check_number(f"force of '{name}'", forces.get(name, 0.0)) for name in FINGERS}
    _check_number("thumb torque", _plan_value(plan, "thumb_torque_nmm"))
    cap = _check_number("force cap", _plan_value(plan, "force_cap_n"))
    if cap == 0:
        raise PlanningError("grasp plan force cap is 0 N; refusing to drive the glove")
    for name in FINGERS:
        if f[name] > cap + 1e-9:
            raise PlanningError(
                f"grasp plan force of '{name}' ({f[name]:g} N) exceeds the plan's own cap "
                f"{cap:g} N; refusing an inconsistent plan"
            )
    raw_type = _plan_value(plan, "grasp_type")
    try:
        GraspType(raw_type)
    except (ValueError, TypeError):
        raise PlanningError(
            f"grasp plan has unknown grasp type {raw_type!r}; "
            f"choose from {[g.value for g in GraspType]}"
        ) from None
    contact = _plan_value(plan, "contact_fingers")
    if not isinstance(contact, (list, tuple)) or any(not isinstance(c, str) for c in contact):
        raise PlanningError(
            f"grasp plan contact_fingers must be a list of finger names, got {contact!r}"
        )
    bad = [c for c in contact if c not in FINGERS]
    if bad:
        raise PlanningError(f"grasp plan contact fingers {bad} are not fingers of {FINGERS}")
    if contact and not any(f[c] > 0 for c in contact):
        raise PlanningError(
            f"grasp plan gives no force to any of its contact fingers {list(contact)}"
        )
    if isinstance(plan, GraspPlan):
        data = {name: getattr(plan, name, None) for name in GraspPlan.model_fields}
    else:
        data = {name: getattr(plan, name) for name in GraspPlan.model_fields if hasattr(plan, name)}
    data["finger_forces_n"] = f
    try:
        return GraspPlan.model_validate(data)
    except ValidationError as exc:
        wording = "{origin} field '{field}' is invalid: {msg}{got}"  # the controller's own wording
        raise from_validation(exc, "grasp plan", PlanningError, wording=wording) from None


def targets_from_plan(
    plan: GraspPlan, caps: Capabilities, lever_mm: float, t_s: float = 0.0
) -> tuple[tuple[float, ...], tuple[str, ...], list[SafetyEvent]]:
    """Map a GraspPlan onto the backend's actuators: (effort targets, contact fingers, events).

    The plan is re-checked by `validate_plan` even though GraspPlan validates itself, because a
    plan may arrive built with `model_construct`, from an old file or from a bug: NaN, inf,
    negative, non-numeric or above-cap forces raise PlanningError (nothing is sent); values beyond
    an actuator's limit are clamped, each clamp logged as an event. A missing thumb torque is
    derived from the thumb force and the lever (torque = lever x thumb force).
    """
    events: list[SafetyEvent] = []
    plan = validate_plan(plan)
    f = dict(plan.finger_forces_n)
    torque = float(plan.thumb_torque_nmm)
    grasp = GraspType(plan.grasp_type)
    contact = tuple(plan.contact_fingers)
    if not contact:
        contact = tuple(n for n in FINGERS if f[n] > 0)
    if not contact:
        raise PlanningError(f"grasp plan ({grasp.value}) has no finger with a force")
    if torque == 0 and f["thumb"] > 0:
        torque = f["thumb"] * lever_mm
    targets = []
    for spec in caps.actuators:
        if spec.finger is None:
            want = 0.0
        elif spec.kind is ActuatorKind.TORQUE:
            want = torque if spec.finger == "thumb" else 0.0
        else:
            want = f[spec.finger] if spec.finger in contact else 0.0
        if want > spec.max_effort:
            events.append(
                SafetyEvent(
                    t_s,
                    "plan-clamped",
                    f"{spec.name} {want:.3f} {spec.unit} clamped to the actuator limit {spec.max_effort:g} {spec.unit}",
                )
            )
            want = spec.max_effort
        targets.append(want)
    return tuple(targets), contact, events  # the caller logs the events (SlipController does)


class SafetyGate:
    """The last step before a command leaves the controller.

    Every effort target is made finite (non-finite -> 0, the safe value), clamped to
    [0, min(actuator limit, cap)], and rate-limited to the actuator's max_rate since the previous
    command (at most MAX_RATE_PERIODS control periods' worth per command); joint angles are
    clamped to the joint range. Each change is logged as an event.
    Release is never rate-limited (letting go must be immediate).
    """

    def __init__(self, caps: Capabilities, caps_override: tuple[float, ...] | None = None) -> None:
        self.caps = caps
        limits = list(caps.max_efforts())
        if caps_override is not None:
            if len(caps_override) != len(limits):
                raise PlanningError(f"{len(caps_override)} caps for {len(limits)} actuators")
            limits = [
                min(a, max(0.0, b)) if math.isfinite(b) else a
                for a, b in zip(limits, caps_override)
            ]
        self.limits = tuple(limits)
        self._last: list[float] = [0.0] * caps.n_actuators
        self._last_t: float | None = None
        self.events: list[SafetyEvent] = []
        self.clamped = 0
        self.rate_limited = 0

    def reset(self, efforts: tuple[float, ...] | None = None, t_s: float | None = None) -> None:
        self._last = list(efforts) if efforts is not None else [0.0] * self.caps.n_actuators
        self._last_t = t_s

    def _event(self, t_s: float, kind: str, message: str) -> None:
        self.clamped += 1
        if len(self.events) < 1000:  # a stuck loop must not eat memory
            self.events.append(SafetyEvent(t_s, kind, message))

    def apply(self, mode: CommandMode, targets, phase: Phase, t_s: float) -> Command:
        n = self.caps.n_actuators
        vals = list(targets)
        if len(vals) != n:
            self._event(t_s, "non-finite", f"{len(vals)} targets for {n} actuators; releasing")
            mode, vals = CommandMode.RELEASE, [0.0] * n
        dt = None if self._last_t is None else max(0.0, t_s - self._last_t)
        if dt is not None and not math.isfinite(dt):
            dt = 0.0
        if dt is not None:
            # A clock that jumps ahead must not allow a step: no single command rises by more than
            # MAX_RATE_PERIODS control periods' worth of max_rate, whatever the clock says.
            dt = min(dt, MAX_RATE_PERIODS * self.caps.control_period_s)
        out = []
        for i, spec in enumerate(self.caps.actuators):
            try:
                v = float(vals[i])
            except (TypeError, ValueError):
                v = math.nan
            if not math.isfinite(v):
                self._event(t_s, "non-finite", f"{spec.name} target {vals[i]!r} replaced by 0")
                v = 0.0
            if mode is CommandMode.POSITION:
                c = min(max(v, spec.min_deg), spec.max_deg)
                if c != v:
                    self._event(
                        t_s, "command-clamped", f"{spec.name} angle {v:g} deg clamped to {c:g}"
                    )
                out.append(c)
                continue
            if mode is CommandMode.RELEASE:
                out.append(0.0)
                continue
            c = min(max(v, 0.0), self.limits[i])
            if c != v:
                self._event(
                    t_s, "command-clamped", f"{spec.name} {v:g} {spec.unit} clamped to {c:g}"
                )
            # Only rises are rate-limited: lowering an effort is always the safe direction.
            hi = self._last[i] + spec.max_rate * (
                dt if dt is not None else self.caps.control_period_s
            )
            if c > hi:
                c = hi
                self.rate_limited += 1
            out.append(c)
        if mode is CommandMode.EFFORT:
            self._last = out
        else:
            self._last = [0.0] * n
        self._last_t = t_s
        return Command(mode, tuple(out), phase)


class Watchdog:
    """Calls `on_timeout(reason)` once when `kick()` has not been called for `timeout_s`.

    Runs a daemon thread that checks every `timeout_s / 4`; the reaction is therefore at most
    1.25 x timeout_s after the last kick (plus scheduling jitter). Uses the real monotonic clock.
    """

    def __init__(
        self, timeout_s: float, on_timeout: Callable[[str], None], name: str = "controller"
    ) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise PlanningError(f"watchdog timeout must be finite and > 0, got {timeout_s!r}")
        self.timeout_s = timeout_s
        self._on_timeout = on_timeout
        self._name = name
        self._last = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.fired_at: float | None = None
        self.reason: str | None = None

    def kick(self) -> None:
        self._last = time.monotonic()

    @property
    def fired(self) -> bool:
        return self.fired_at is not None

    def start(self) -> Watchdog:
        self._last = time.monotonic()
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._run, name=f"watchdog-{self._name}", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._thread = None

    def _run(self) -> None:
        period = self.timeout_s / 4.0
        while not self._stop.wait(period):
            idle = time.monotonic() - self._last
            if idle > self.timeout_s:
                self.fired_at = time.monotonic()
                self.reason = (
                    f"{self._name} stalled: no tick for {idle * 1000:.1f} ms "
                    f"(limit {self.timeout_s * 1000:.1f} ms)"
                )
                log.error("watchdog: %s", self.reason)
                try:
                    self._on_timeout(self.reason)
                except Exception:  # noqa: BLE001 - the thread must end cleanly; the error is logged
                    log.exception("watchdog: the timeout action failed")
                return

    def __enter__(self) -> Watchdog:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
