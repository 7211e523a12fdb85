"""SlipController: the slip-grasp method (SEA + FSR hybrid slip detection, force added in steps).

A state machine OPEN -> CLOSE -> LIFT -> HOLD -> RELEASE -> DONE (RECOVER after a slip, FAULT on
any hardware or plausibility failure) started from the vision plan's initial forces or from the
paper's baseline 2 N / 200 N*mm; every command passes the SafetyGate; each grasp is a GraspLog.
"""

from __future__ import annotations

import logging
import math
import numbers
import time
from collections import deque
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..errors import ConfigError, HardwareError, PlanningError, from_validation
from ..glove import CONTACT_FINGERS, THUMB_LEVER_MM
from ..records import FINGERS, GraspPlan, GraspType
from .backend import HardwareBackend
from .log import GraspLog, LogEvent, finite_or_none
from .safety import SafetyGate, Watchdog, targets_from_plan, validate_plan
from .types import (
    ActuatorKind,
    Capabilities,
    Command,
    CommandMode,
    Fault,
    GloveState,
    Lifecycle,
    Phase,
)

log = logging.getLogger(__name__)

# Upper bounds of the configuration: generous, but finite, so that no product or ratio of two
# settings can overflow or make a loop, a buffer or a step unbounded.
_MAX_S = 3600.0  # any duration
_MAX_N = 1.0e4  # any force
_MAX_NMM = 1.0e6  # any torque
_MAX_TICKS = 10**12  # a count of control periods derived from a duration


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _config_error(exc: ValidationError) -> ConfigError:
    return from_validation(exc, "controller config", ConfigError)


class ControllerConfig(BaseModel):
    """Slip-grasp parameters. Forces in N, torques in N*mm, times in s.

    Every value must be finite and within its bounds, and a number where a number is meant (strict:
    no "0.5" strings, no booleans); a bad one raises ConfigError naming it.
    """

    model_config = ConfigDict(
        extra="forbid", validate_assignment=True, allow_inf_nan=False, strict=True
    )

    mode: Literal["vision", "baseline"] = "vision"
    baseline_force_n: float = Field(
        2.0, gt=0, le=_MAX_N
    )  # paper: slip-grasp starts at 2 N per fingertip
    baseline_thumb_torque_nmm: float = Field(
        200.0, gt=0, le=_MAX_NMM
    )  # ... and 200 N*mm thumb torque
    lever_mm: float = Field(
        THUMB_LEVER_MM, gt=0, le=1000
    )  # thumb torque / thumb force (the glove's, Table 5)
    force_step_n: float = Field(
        0.25, gt=0, le=_MAX_N
    )  # added per opposed fingertip at the first step of a slip
    step_growth: float = Field(
        1.5, ge=1, le=100
    )  # each further step of the same slip is this much larger
    step_interval_s: float = Field(
        0.02, gt=0, le=_MAX_S
    )  # at most one step per interval (SEA settling)
    # Vision mode sizes the steps to the plan instead (force_step_n then also bounds them): the
    # first step of a slip adds at most this fraction of the plan's largest contact force (the
    # thumb's in an opposed grasp, shared out over the opposed fingertips; 0.1 until 2026-12-22
    # let a light object planned too light slide out before the force caught up) ...
    plan_step_fraction: float = Field(0.5, gt=0, le=1)
    # ... and at most this fraction of the headroom between the start and the ceiling.
    headroom_step_fraction: float = Field(0.25, gt=0, le=1)
    # A quantile plan whose predicted P(hold) is below this is an overlap plan (required and
    # failure forces overlap: the plan alone cannot hold it): the grasp then starts at the plan's
    # `overlap_start` required-force quantile (never above the plan) and slip control may go up to
    # `over_cap_ratio` x the plan's cap (never above max_force_n or the actuator limits). 0: off.
    overlap_p_hold: float = Field(0.95, ge=0, le=1)
    overlap_at_cap: float = Field(0.95, gt=0, le=1)  # ... whose largest force is this near its cap
    overlap_start: Literal["plan", "q05", "q50", "q95"] = "plan"
    # 1.3: below the failure median of every fragility entry (the narrowest, the thin plastic
    # cup's, is 1.39 x its 5% quantile). 1.4 won on validation and lost held out (docs/control.md)
    over_cap_ratio: float = Field(1.3, ge=1, le=2)
    max_force_n: float | None = Field(
        None, gt=0, le=_MAX_N
    )  # cap; None: plan cap (vision) / backend limit
    max_thumb_torque_nmm: float | None = Field(None, gt=0, le=_MAX_NMM)
    open_s: float = Field(0.05, ge=0, le=_MAX_S)
    close_timeout_s: float = Field(1.0, gt=0, le=_MAX_S)
    close_tolerance: float = Field(0.15, gt=0, lt=1)  # reached when within this fraction of target
    settle_s: float = Field(0.04, ge=0, le=_MAX_S)
    lift_s: float = Field(0.8, gt=0, le=_MAX_S)
    hold_s: float = Field(1.0, ge=0, le=_MAX_S)
    release_s: float = Field(0.15, ge=0, le=_MAX_S)
    recover_settle_s: float = Field(0.08, gt=0, le=_MAX_S)  # no slip for this long ends RECOVER
    # Slip detection: SEA force falling faster than this (filtered), and FSR drop/vibration.
    slip_window_s: float = Field(0.01, gt=0, le=1.0)
    sea_slip_rate: float = Field(
        6.0, gt=0, le=1e6
    )  # fraction of target per second (e.g. 6/s: 2 N -> 12 N/s)
    sea_deficit: float = Field(
        0.12, gt=0, lt=1
    )  # ... or settled SEA force this fraction below target
    sea_settle_s: float = Field(
        0.05, gt=0, le=_MAX_S
    )  # the deficit test waits this long after a force step
    fsr_slip_n: float = Field(0.12, gt=0, le=_MAX_N)  # FSR drop or vibration amplitude
    fusion: Literal["and", "or"] = "and"
    lost_contact_n: float = Field(0.12, gt=0, le=_MAX_N)
    lost_contact_s: float = Field(0.02, gt=0, le=_MAX_S)
    # Plausibility and watchdogs.
    stale_s: float = Field(
        0.05, gt=0, le=_MAX_S
    )  # device timestamp (or backend clock) stuck this long -> fault
    spike_margin: float = Field(1.5, gt=1, le=1e6)  # |reading| beyond margin x limit is implausible
    spike_limit: int = Field(5, ge=1, le=10**6)  # consecutive implausible samples -> fault
    tracking_fraction: float = Field(0.6, gt=0, lt=1)
    tracking_timeout_s: float = Field(0.3, gt=0, le=_MAX_S)
    watchdog_s: float = Field(
        0.05, gt=0, le=_MAX_S
    )  # controller loop stall -> safe state (real backends)
    # Simulated backends run faster than real time, so a stall there is only CPU contention on the
    # host; their watchdog (still real time) is looser. Tests of the watchdog set it short.
    simulated_watchdog_s: float = Field(2.0, gt=0, le=_MAX_S)

    def __init__(self, **data) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise _config_error(exc) from None

    def __setattr__(self, name: str, value) -> None:
        try:
            super().__setattr__(name, value)
        except ValidationError as exc:
            raise _config_error(exc) from None

    @classmethod
    def baseline(cls, **kw) -> ControllerConfig:
        return cls(mode="baseline", **kw)

    @classmethod
    def checked(cls, config) -> ControllerConfig:
        """`config` re-validated (it may have been built with `model_construct`); ConfigError if bad."""
        if config is None:
            return cls()
        if isinstance(config, ControllerConfig):
            return cls(**dict(config.__dict__))
        if isinstance(config, dict):
            return cls(**config)
        raise ConfigError(
            f"controller config must be a ControllerConfig or a dict, got {type(config).__name__}"
        )


def _ticks(seconds: float, period_s: float) -> int:
    """How many control periods `seconds` lasts, bounded (a tiny period must not overflow)."""
    return int(min(seconds / period_s, float(_MAX_TICKS)))


def _describe(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return text if isinstance(exc, HardwareError) else f"{type(exc).__name__}: {text}"


class SlipController:
    """Drive a HardwareBackend through one grasp.

    >>> from visgrasp.control.mock import MockBackend
    >>> from visgrasp.control.sim import OBJECTS
    >>> with MockBackend(OBJECTS["wine glass"], seed=0) as glove:
    ...     result = SlipController(glove, ControllerConfig.baseline()).run(grasp_type="cylinder")
    >>> result.outcome
    'held'
    """

    def __init__(self, backend: HardwareBackend, config: ControllerConfig | None = None) -> None:
        self.backend = backend
        self.config = ControllerConfig.checked(config)
        self.phase = Phase.IDLE
        self.plan: GraspPlan | None = None
        self._reset_run_state()

    # -- setup ----------------------------------------------------------------------------
    def _reset_run_state(self) -> None:
        self.events: list[LogEvent] = []
        self.outcome = "unknown"
        self.error: str | None = None
        self.slip_events = 0
        self.force_steps = 0
        self.cap_reached = False
        self._rows: list[tuple] = []
        self.overruns = 0
        self._t_last = 0.0  # the latest controller time (for events logged outside step())

    def prepare(
        self,
        plan: GraspPlan | None = None,
        grasp_type: GraspType | str | None = None,
        caps: Capabilities | None = None,
    ) -> None:
        """Turn the plan (vision mode) or the baseline (slip-only mode) into initial targets and caps.

        Raises PlanningError (nothing sent) for a plan that `validate_plan` refuses (NaN/inf/
        negative/non-numeric values, a force above its own cap), for a baseline run without a grasp
        type, or when the backend has no actuator for any contact finger.
        """
        self._reset_run_state()
        cfg = self.config
        caps = caps or self.backend.capabilities
        self.caps = caps
        self.plan = None
        t0 = 0.0
        if cfg.mode == "vision" and plan is None:
            raise PlanningError(
                "vision mode needs a GraspPlan; use mode='baseline' for slip-only grasps"
            )
        if plan is not None:
            plan = validate_plan(plan)  # what is logged is then a valid GraspPlan as well
        self.plan = plan
        if cfg.mode == "vision":
            targets, contact, evs = targets_from_plan(plan, caps, cfg.lever_mm, t0)
            self.grasp_type = GraspType(plan.grasp_type)
            for e in evs:
                self._event(e.kind, e.message, e.t_s)
            plan_cap = float(plan.force_cap_n)
            overlap = _overlap(plan, cfg)
        else:
            gt = (
                grasp_type
                if grasp_type is not None
                else (plan.grasp_type if plan is not None else None)
            )
            if gt is None:
                raise PlanningError("baseline mode needs a grasp type (or a plan to take it from)")
            try:
                self.grasp_type = GraspType(gt)
            except (ValueError, TypeError):
                raise PlanningError(
                    f"unknown grasp type {gt!r}; choose from {[g.value for g in GraspType]}"
                ) from None
            contact = CONTACT_FINGERS[self.grasp_type]
            targets = []
            for spec in caps.actuators:
                if spec.finger is None or spec.finger not in contact:
                    targets.append(0.0)
                elif spec.kind is ActuatorKind.TORQUE:
                    targets.append(cfg.baseline_thumb_torque_nmm)
                elif spec.finger == "thumb":
                    # The paper sets the thumb by its torque (200 N*mm). The thumb's flexion SEA
                    # acts in series with the rotary joint on the same pad, so it gets the pad
                    # force that torque makes: at 2 N it would throttle the torque to 2 N of squeeze
                    # (against 8 N of fingertips in a cylinder grasp), and the torque, which the
                    # paper names as the cause of its slip-only drops, would not matter at all.
                    targets.append(cfg.baseline_thumb_torque_nmm / cfg.lever_mm)
                else:
                    targets.append(cfg.baseline_force_n)
            plan_cap = math.inf
            overlap = None
        self.contact = tuple(contact)
        self.overlap = overlap is not None
        if overlap is not None:
            # Slip persisting at the plan's cap is a drop unless the force rises: past the cap a
            # crush is possible, at the cap a drop is certain. Still within every configured limit.
            plan_cap *= cfg.over_cap_ratio
        # Caps: the smallest of the backend's limit, the configured cap, and (vision) the plan's cap
        # (x over_cap_ratio for an overlap plan).
        effort_caps = self._effort_caps(caps, plan_cap)
        if overlap is not None:
            start = overlap[0]
            if start is not None and not self._room_above_plan(targets, contact, caps, effort_caps):
                # A slide needs more squeeze to stop than a grip at rest (kinetic friction). A
                # start below the plan is only safe when slip control may rise over_cap_ratio x
                # past the plan: at a ceiling clipped by max_force_n or the actuators (a heavy
                # mug planned at the glove's limit) every object the plan alone would hold but
                # whose slide the ceiling cannot stop is lost. Start at the plan there.
                self._event(
                    "overlap",
                    "no room above the plan for slip control (ceiling clipped by the limits): "
                    "start at the plan",
                    t0,
                )
                start = None
            targets = self._overlap_start(targets, contact, caps, start, t0)
        self.effort_caps = effort_caps
        self.gate = SafetyGate(caps, self.effort_caps)
        self._gate_n = 0
        clamped = []
        for spec, v, c in zip(caps.actuators, targets, self.effort_caps):
            if v > c:
                self._event(
                    "plan-clamped",
                    f"{spec.name} {v:.3f} {spec.unit} clamped to the cap {c:g} {spec.unit}",
                    t0,
                )
                v = c
            clamped.append(v)
        self.initial_targets = tuple(clamped)
        self.targets = list(clamped)
        self._contact_idx = [
            i
            for i, s in enumerate(caps.actuators)
            if s.finger in self.contact and self.initial_targets[i] > 0
        ]
        if not self._contact_idx:
            raise PlanningError(
                f"no actuator of this backend ({', '.join(caps.names)}) would press: "
                f"contact fingers {list(self.contact)}, targets {list(self.initial_targets)}"
            )
        self._force_idx = [
            i for i in self._contact_idx if caps.actuators[i].kind is ActuatorKind.FORCE
        ]
        self._first_step_n = self._plan_step_n() if cfg.mode == "vision" else cfg.force_step_n
        # No force step ever needs to exceed the largest cap; bounding it keeps the growth finite.
        self._step_ceiling = max(self._first_step_n, max(self.effort_caps))
        self._step_n = self._first_step_n
        self._fsr_idx = [j for j, f in enumerate(caps.fsr_fingers) if f in self.contact]
        period = caps.control_period_s
        self._win = max(
            2, min(1000, round(min(cfg.slip_window_s / period, 1e6)) + 1)
        )  # bounded: tiny periods
        self._hist: deque = deque(maxlen=self._win)
        self._filt: list[float] | None = None
        self._fsr_filt: list[float] | None = None
        self._fsr_slow: list[float] | None = None
        self._good_effort = [0.0] * caps.n_actuators
        self._good_fsr = [0.0] * len(caps.fsr_fingers)
        self._bad_count = 0
        self._last_stamp: float | None = None
        self._stale_since: float | None = None
        self._phase_t0 = 0.0
        self._reached_since: float | None = None
        self._close_peak = 0.0
        self._last_step_t = -math.inf
        # (time, targets) of the commands sent while holding, for the deficit test's settled
        # reference: at most ~64 per sea_settle_s are kept (a subset only ever gives an older,
        # lower reference, never a false deficit) and the newest is kept apart, so the history
        # stays short whatever the control period.
        self._cmd_hist: deque = deque([(-math.inf, tuple(self.initial_targets))])
        self._cmd_last: tuple[float, tuple] = self._cmd_hist[0]
        self._steps_this_slip = 0
        self._phase_entry_lift = math.inf
        self._last_slip_t = -math.inf
        self._resume: Phase = Phase.HOLD
        self._resume_elapsed = 0.0
        self._lost_since: float | None = None
        self._track_since: float | None = None
        self._t_start: float | None = None
        self.phase = Phase.OPEN
        self._slip_now = False

    def _overlap_start(
        self, targets, contact, caps: Capabilities, start_n: float | None, t0: float
    ) -> list[float]:
        """An overlap plan's start: every contact target scaled by one factor (the balance of the
        plan kept) so that its largest contact force is the chosen required-force quantile."""
        targets = list(targets)
        forces = [
            v
            for spec, v in zip(caps.actuators, targets)
            if spec.kind is ActuatorKind.FORCE and spec.finger in contact
        ]
        largest = max(forces, default=0.0)
        if start_n is None or not largest > start_n:
            self._event(
                "overlap",
                "plan's P(hold) below overlap_p_hold: slip control may pass its "
                f"cap (x{self.config.over_cap_ratio:g})",
                t0,
            )
            return targets
        scale = start_n / largest
        self._event(
            "overlap",
            f"plan's P(hold) below overlap_p_hold: start at its required-force "
            f"{self.config.overlap_start} {start_n:.2f} N instead of {largest:.2f} N, slip "
            f"control may pass its cap (x{self.config.over_cap_ratio:g})",
            t0,
        )
        return [
            v * scale if spec.finger in contact else v for spec, v in zip(caps.actuators, targets)
        ]

    def _effort_caps(self, caps: Capabilities, plan_cap: float) -> tuple[float, ...]:
        """The cap of every actuator, the one the SafetyGate enforces: the smallest of the
        backend's limit, max_force_n (max_thumb_torque_nmm for the thumb's torque) and, in vision
        mode, `plan_cap` (the plan's cap, x over_cap_ratio for an overlap plan)."""
        cfg = self.config
        force_cap = min(plan_cap, cfg.max_force_n or math.inf)
        n_opp = max(1, sum(1 for f in self.contact if f != "thumb"))
        # The thumb opposes all the other contacts. In vision mode the plan's cap is per contact,
        # the thumb included; in baseline mode a per-fingertip cap allows the thumb their sum.
        thumb_cap = force_cap if cfg.mode == "vision" else force_cap * n_opp
        torque_cap = cfg.max_thumb_torque_nmm or (
            cfg.lever_mm * thumb_cap
        )  # torque = lever x thumb force
        out = []
        for spec in caps.actuators:
            if spec.kind is ActuatorKind.TORQUE:
                cap = torque_cap
            elif spec.finger == "thumb":
                cap = thumb_cap
            else:
                cap = force_cap
            out.append(min(spec.max_effort, cap))
        return tuple(out)

    def _room_above_plan(
        self, targets, contact, caps: Capabilities, effort_caps: tuple[float, ...]
    ) -> bool:
        """Whether slip control may raise every planned contact effort (`targets`, the plan's)
        over_cap_ratio x past the plan within the caps the SafetyGate enforces (`effort_caps`:
        max_force_n, max_thumb_torque_nmm, the actuator limits, the plan's cap)."""
        ratio = self.config.over_cap_ratio
        for spec, v, cap in zip(caps.actuators, targets, effort_caps):
            if spec.finger not in contact or v <= 0:
                continue
            if v * ratio > cap * (1 + 1e-9):
                return False
        return True

    def _plan_step_n(self) -> float:
        """The first step of a slip in vision mode, per opposed fingertip: a fraction of the
        largest starting contact force, at most a fraction of its headroom to the ceiling, and
        never more than force_step_n."""
        cfg = self.config
        n_opp = max(1, sum(1 for f in self.contact if f != "thumb"))
        idx = self._force_idx
        if idx:
            start = max(self.initial_targets[i] for i in idx)
            ceiling = max(self.effort_caps[i] for i in idx)
        else:  # a torque-only glove: thumb-pad forces from the torques
            start = max(self.initial_targets[i] for i in self._contact_idx) / cfg.lever_mm
            ceiling = max(self.effort_caps[i] for i in self._contact_idx) / cfg.lever_mm
        step = cfg.plan_step_fraction * start
        headroom = ceiling - start
        if headroom > 0:
            step = min(step, cfg.headroom_step_fraction * headroom)
        # The thumb (largest) gets n_opp x the per-fingertip step: back to per fingertip.
        largest_is_thumb = "thumb" in self.contact and n_opp > 1
        per_tip = step / n_opp if largest_is_thumb else step
        return max(1e-6, min(cfg.force_step_n, per_tip))

    # -- events ---------------------------------------------------------------------------
    def _event(self, kind: str, message: str, t_s: float) -> None:
        if len(self.events) < 2000:
            self.events.append(LogEvent(t_s=t_s, kind=kind, message=message))
        lvl = (
            logging.WARNING
            if kind in ("fault", "plan-clamped", "cap-reached", "sensor")
            else logging.INFO
        )
        log.log(lvl, "[%.3f s] %s: %s", t_s, kind, message)

    def _enter(self, phase: Phase, t: float, why: str = "") -> None:
        self._event("phase", f"{self.phase.name} -> {phase.name}{': ' + why if why else ''}", t)
        self.phase = phase
        self._phase_t0 = t
        self._reached_since = None

    def _fault(self, reason: str, t: float) -> None:
        self.error = reason
        self.outcome = "fault"
        self._event("fault", reason, t)
        self.phase = Phase.FAULT
        self.backend.emergency_stop(reason)

    # -- sensing --------------------------------------------------------------------------
    def _plausible(self, state: GloveState, t: float) -> bool:
        """Replace implausible readings by the last good ones; fault after too many in a row."""
        caps = self.caps
        bad = []
        eff = list(state.efforts)
        for i, spec in enumerate(caps.actuators):
            v = eff[i]
            lim = self.config.spike_margin * spec.max_effort
            if _implausible(v, lim):
                bad.append(spec.name)
                eff[i] = self._good_effort[i]
        fsr = list(state.fsr_n)
        if len(fsr) != len(caps.fsr_fingers):
            self._fault(f"state has {len(fsr)} FSR readings, expected {len(caps.fsr_fingers)}", t)
            return False
        fsr_lim = (
            self.config.spike_margin
            * max(s.max_effort for s in caps.actuators if s.kind is ActuatorKind.FORCE)
            if any(s.kind is ActuatorKind.FORCE for s in caps.actuators)
            else math.inf
        )
        for j, f in enumerate(caps.fsr_fingers):
            v = fsr[j]
            if _implausible(v, fsr_lim):
                bad.append(f"fsr_{f}")
                fsr[j] = self._good_fsr[j]
        if bad:
            self._bad_count += 1
            self._event("sensor", f"implausible reading(s) ignored: {', '.join(bad)}", t)
            if self._bad_count >= self.config.spike_limit:
                self._fault(
                    f"sensor(s) {', '.join(bad)} implausible for {self._bad_count} samples", t
                )
                return False
        else:
            self._bad_count = 0
        self._good_effort, self._good_fsr = eff, fsr
        return True

    def _detect_slip(self, t: float) -> bool:
        cfg = self.config
        eff, fsr = self._good_effort, self._good_fsr
        a = min(1.0, self.caps.control_period_s / 0.004)  # ~4 ms low-pass
        if self._filt is None:
            self._filt = list(eff)
            self._fsr_filt = list(fsr)
            self._fsr_slow = list(fsr)
        else:
            self._filt = [p + a * (v - p) for p, v in zip(self._filt, eff)]
            self._fsr_filt = [p + a * (v - p) for p, v in zip(self._fsr_filt, fsr)]
            b = min(1.0, self.caps.control_period_s / 0.05)
            self._fsr_slow = [p + b * (v - p) for p, v in zip(self._fsr_slow, fsr)]
        self._hist.append((t, list(self._filt)))
        if len(self._hist) < self._win:
            return False
        t_old, f_old = self._hist[0]
        dt = t - t_old
        if dt <= 0:
            return False
        sea = False
        # The deficit test compares each SEA with the effort it has had sea_settle_s to reach: the
        # one commanded that long ago. Blanking the test for sea_settle_s after every step (as it
        # once did) left an object that kept slipping undetected between steps, for most of the
        # time it needed to slide out of the fingers.
        ref = self._settled_targets(t) if t - self._phase_entry_lift >= cfg.sea_settle_s else None
        for i in self._force_idx:
            target = self.targets[i]
            if target <= 0:
                continue
            rate = (self._filt[i] - f_old[i]) / dt
            if rate < -cfg.sea_slip_rate * max(target, 0.5):
                sea = True
                break
            if ref is not None and self._filt[i] < (1.0 - cfg.sea_deficit) * ref[i]:
                sea = True
                break
        fsr_slip = False
        for j in self._fsr_idx:
            drop = self._fsr_slow[j] - self._fsr_filt[j]
            vib = abs(fsr[j] - self._fsr_filt[j])
            if drop > cfg.fsr_slip_n or vib > cfg.fsr_slip_n:
                fsr_slip = True
                break
        if not self._fsr_idx:
            fsr_slip = sea
        return (sea and fsr_slip) if cfg.fusion == "and" else (sea or fsr_slip)

    def _settled_targets(self, t: float) -> tuple:
        """The efforts commanded at t - sea_settle_s: what each SEA has had that long to reach.

        Not the controller's own targets: the gate lets a command rise only at the actuator's
        max_rate, so after a large step the target is ahead of anything the SEA could have shown.
        While a grasp is held commands only rise, so an older entry is a lower reference.
        """
        horizon = t - self.config.sea_settle_s
        if self._cmd_last[0] <= horizon:
            return self._cmd_last[1]
        hist = self._cmd_hist
        while len(hist) > 1 and hist[1][0] <= horizon:
            hist.popleft()  # an older entry can no longer be the one in force
        return hist[0][1]

    def _note_command(self, cmd: Command, t: float) -> None:
        if cmd.mode is not CommandMode.EFFORT or cmd.targets == self._cmd_last[1]:
            return
        self._cmd_last = (t, cmd.targets)
        if t - self._cmd_hist[-1][0] >= self.config.sea_settle_s / 64:
            self._cmd_hist.append(self._cmd_last)

    # -- the state machine ----------------------------------------------------------------
    def step(self, state: GloveState, t: float) -> Command | None:
        """One control period: read `state` at controller time `t`, return the (gated) command.

        Returns None once the grasp is over (DONE or FAULT).
        """
        cfg = self.config
        if self.phase in (Phase.DONE, Phase.FAULT):
            return None
        if self._t_start is None:
            self._t_start = t
            self._enter(Phase.OPEN, t)
        # Device-reported faults and stale feedback.
        if state.faults:
            self._fault(f"device reports fault(s) {state.faults!r}", t)
            return None
        stamp = state.timestamp_s
        if not math.isfinite(stamp):
            stamp = self._last_stamp if self._last_stamp is not None else -math.inf
        if self._last_stamp is not None and stamp <= self._last_stamp:
            if self._stale_since is None:
                self._stale_since = t
            elif t - self._stale_since > cfg.stale_s:
                self._fault(
                    f"feedback stale: device timestamp stuck at {self._last_stamp:.4f} s for "
                    f"{(t - self._stale_since) * 1000:.0f} ms",
                    t,
                )
                return None
        else:
            self._stale_since = None
            self._last_stamp = stamp
        if not self._plausible(state, t):
            return None
        slip = (
            self._detect_slip(t) if self.phase in (Phase.LIFT, Phase.HOLD, Phase.RECOVER) else False
        )
        self._slip_now = slip
        n = self.caps.n_actuators
        mode, targets = CommandMode.EFFORT, self.targets
        dt_phase = t - self._phase_t0

        if self.phase is Phase.OPEN:
            mode, targets = CommandMode.RELEASE, [0.0] * n
            if dt_phase >= cfg.open_s:
                self._enter(Phase.CLOSE, t, "closing to the initial force")
                self.gate.reset(tuple(0.0 for _ in range(n)), t)
        elif self.phase is Phase.CLOSE:
            fractions = [
                self._good_effort[i] / self.targets[i]
                for i in self._contact_idx
                if self.targets[i] > 0
            ]
            self._close_peak = max(self._close_peak, min(fractions, default=0.0))
            if (
                self._close_peak >= 0.5
                and self._check_contact(t, "while closing (crushed, ejected or missing?)") is False
            ):
                return self._gated(CommandMode.RELEASE, [0.0] * n, t)
            reached = all(
                self._good_effort[i] >= (1 - cfg.close_tolerance) * self.targets[i]
                for i in self._contact_idx
            )
            if reached:
                self._reached_since = self._reached_since if self._reached_since is not None else t
                if t - self._reached_since >= cfg.settle_s:
                    self._enter(Phase.LIFT, t, "initial force reached")
                    self._phase_entry_lift = t
            else:
                self._reached_since = None
                if dt_phase > cfg.close_timeout_s:
                    worst = min(
                        self._contact_idx,
                        key=lambda i: self._good_effort[i] / max(self.targets[i], 1e-9),
                    )
                    spec = self.caps.actuators[worst]
                    self._fault(
                        f"close timeout: {spec.name} reached {self._good_effort[worst]:.2f} of "
                        f"{self.targets[worst]:.2f} {spec.unit} in {cfg.close_timeout_s:g} s",
                        t,
                    )
                    return None
        elif self.phase in (Phase.LIFT, Phase.HOLD, Phase.RECOVER):
            if self._check_contact(t) is False:
                return self._gated(CommandMode.RELEASE, [0.0] * n, t)
            if self.phase is not Phase.FAULT and self._check_tracking(t) is False:
                return None
            if slip:
                self._last_slip_t = t
                if self.phase is not Phase.RECOVER:
                    self.slip_events += 1
                    self._resume = self.phase
                    self._resume_elapsed = dt_phase
                    self._enter(Phase.RECOVER, t, "slip detected (SEA force falling, FSR)")
                    self._steps_this_slip = 0
                    self._step_n = self._first_step_n
                if t - self._last_step_t >= cfg.step_interval_s:
                    self._add_force(t)
            elif self.phase is Phase.RECOVER and t - self._last_slip_t >= cfg.recover_settle_s:
                resume, elapsed = self._resume, self._resume_elapsed
                self._enter(resume, t, "slip stopped")
                self._phase_t0 = t - elapsed
            elif self.phase is Phase.LIFT and dt_phase >= cfg.lift_s:
                self._enter(Phase.HOLD, t, "lift complete")
            elif self.phase is Phase.HOLD and dt_phase >= cfg.hold_s:
                self.outcome = "held"
                self._enter(Phase.RELEASE, t, "hold complete")
            targets = self.targets
        elif self.phase is Phase.RELEASE:
            mode, targets = CommandMode.RELEASE, [0.0] * n
            if dt_phase >= cfg.release_s:
                self._enter(Phase.DONE, t)
        if self.phase in (Phase.DONE, Phase.FAULT):
            return None
        return self._gated(mode, targets, t)

    def _gated(self, mode: CommandMode, targets, t: float) -> Command:
        cmd = self.gate.apply(mode, targets, self.phase, t)
        if self.phase in (Phase.LIFT, Phase.HOLD, Phase.RECOVER):
            self._note_command(cmd, t)
        for ev in self.gate.events[self._gate_n :]:
            self._event(ev.kind, ev.message, ev.t_s)
        self._gate_n = len(self.gate.events)
        return cmd

    def _check_contact(self, t: float, when: str = "") -> bool:
        cfg = self.config
        eff = self._good_effort
        fsr = self._good_fsr
        none = all(eff[i] < cfg.lost_contact_n for i in self._force_idx) and all(
            fsr[j] < cfg.lost_contact_n for j in self._fsr_idx
        )
        if none:
            self._lost_since = self._lost_since if self._lost_since is not None else t
            if t - self._lost_since >= cfg.lost_contact_s:
                self.outcome = "lost"
                self._enter(
                    Phase.RELEASE,
                    t,
                    "object lost: no contact force on any fingertip" + (f" {when}" if when else ""),
                )
                return False
        else:
            self._lost_since = None
        return True

    def _check_tracking(self, t: float) -> bool:
        cfg = self.config
        worst = None
        for i in self._contact_idx:
            target = self.targets[i]
            if target <= 0.3 * (
                1 if self.caps.actuators[i].kind is ActuatorKind.FORCE else cfg.lever_mm
            ):
                continue
            if abs(self._good_effort[i] - target) > cfg.tracking_fraction * target:
                worst = i
                break
        if worst is None:
            self._track_since = None
            return True
        self._track_since = self._track_since if self._track_since is not None else t
        if t - self._track_since > cfg.tracking_timeout_s:
            spec = self.caps.actuators[worst]
            self._fault(
                f"actuator {spec.name} does not follow: {self._good_effort[worst]:.2f} vs target "
                f"{self.targets[worst]:.2f} {spec.unit} for {(t - self._track_since) * 1000:.0f} ms",
                t,
            )
            return False
        return True

    def _add_force(self, t: float) -> None:
        cfg = self.config
        n_opp = max(1, sum(1 for f in self.contact if f != "thumb"))
        before = list(self.targets)
        # Grown by multiplication and bounded by the largest cap: never an overflow however long
        # a slip lasts (force_step_n * step_growth ** steps overflowed after ~1750 steps).
        step = self._step_n
        self._step_n = min(self._step_n * cfg.step_growth, self._step_ceiling)
        self._steps_this_slip += 1
        incs = {}
        for i, spec in enumerate(self.caps.actuators):
            if i not in self._contact_idx:
                continue
            if spec.kind is ActuatorKind.TORQUE:
                incs[i] = cfg.lever_mm * step * n_opp
            elif spec.finger == "thumb":
                incs[i] = step * n_opp
            else:
                incs[i] = step
        # No actuator is asked for more than it can deliver before the next step (max_rate x
        # step_interval_s): a larger step only runs the target ahead of the force, and what is
        # still owed when the slip stops is overshoot (the geometric growth once took a 450 g
        # cup's fingertips to the 20 N limit). All increments shrink together, so the thumb still
        # balances the opposed fingertips.
        scale = min(
            [1.0]
            + [
                self.caps.actuators[i].max_rate * cfg.step_interval_s / v
                for i, v in incs.items()
                if v > 0
            ]
        )
        for i, v in incs.items():
            self.targets[i] = min(self.effort_caps[i], self.targets[i] + v * scale)
        self._last_step_t = t
        if self.targets == before:
            if not self.cap_reached:
                self.cap_reached = True
                self._event(
                    "cap-reached", "slip continues but every contact actuator is at its cap", t
                )
            return
        self.force_steps += 1
        desc = ", ".join(
            f"{self.caps.actuators[i].name} {self.targets[i]:.2f}" for i in self._contact_idx
        )
        self._event("force-step", f"step {self.force_steps}: {desc}", t)

    # -- the loop -------------------------------------------------------------------------
    def run(
        self,
        plan: GraspPlan | None = None,
        grasp_type: GraspType | str | None = None,
        max_duration_s: float = 10.0,
    ) -> GraspLog:
        """Run one grasp on the (active) backend and return its log.

        A bad plan, config or duration raises (PlanningError / ConfigError) before anything is
        sent. Once the grasp has started it never raises on a failure: any exception (hardware,
        backend clock, or a bug in this loop) ends it in FAULT with the backend in its safe state,
        `error` saying why; KeyboardInterrupt and SystemExit release the glove and propagate.
        """
        b = self.backend
        if b.lifecycle is not Lifecycle.ACTIVE:
            raise HardwareError(
                f"backend must be ACTIVE to grasp, it is {b.lifecycle.value}"
                f"{' (' + b.error + ')' if b.error else ''}"
            )
        if (
            isinstance(max_duration_s, bool)
            or not isinstance(max_duration_s, numbers.Real)
            or not 0 < max_duration_s <= _MAX_S
        ):
            raise ConfigError(
                f"max_duration_s must be a number in (0, {_MAX_S:g}] s, got {_short(max_duration_s)}"
            )
        self.prepare(plan, grasp_type)
        timeout = self.config.simulated_watchdog_s if b.simulated else self.config.watchdog_s
        dog = Watchdog(timeout, b.emergency_stop, "control loop")
        dog.start()
        try:
            self._loop(dog, float(max_duration_s))
        except BaseException as exc:  # noqa: BLE001 - whatever happened, the glove must let go
            self._crash(exc)
            if not isinstance(exc, Exception):
                raise
        finally:
            dog.stop()
        if dog.fired and self.outcome != "fault":
            self.outcome, self.error = "fault", dog.reason
        return self.to_log()

    def _loop(self, dog: Watchdog, max_duration_s: float) -> None:
        b = self.backend
        period = self.caps.control_period_s
        simulated = b.simulated
        # Bounded by ticks as well as by time: a backend clock that stops, runs backwards or is NaN
        # must not keep the loop (and the force) going. Time normally ends it first.
        max_ticks = _ticks(max_duration_s * 1.05, period) + 10
        stall_ticks = max(5, _ticks(self.config.stale_s, period))
        ticks = stalled = 0
        t_begin: float | None = None
        next_deadline = time.monotonic()
        while True:
            try:
                state = b.read()
                raw = b.now()
                if (
                    isinstance(raw, bool)
                    or not isinstance(raw, numbers.Real)
                    or not math.isfinite(raw)
                ):
                    self._fault(f"backend clock returned {_short(raw)}", self._t_last)
                    return
                t = float(raw)
                ticks += 1
                if t_begin is None:
                    t_begin = t
                elif t <= self._t_last:
                    stalled += 1
                    if stalled >= stall_ticks:
                        self._fault(
                            f"backend clock not advancing: {stalled} periods at "
                            f"{self._t_last:.6f} s",
                            self._t_last,
                        )
                        return
                    t = self._t_last  # controller time never runs backwards
                else:
                    stalled = 0
                self._t_last = t
                if t - t_begin > max_duration_s:
                    self._fault(f"grasp exceeded {max_duration_s:g} s", t)
                    return
                if ticks > max_ticks:
                    self._fault(
                        f"grasp exceeded {max_ticks} control periods ({max_duration_s:g} s); "
                        f"the backend clock advanced only {t - t_begin:.6f} s",
                        t,
                    )
                    return
                cmd = self.step(state, t)
                if cmd is None:
                    self._record(t, state, None)
                    if self.phase is Phase.DONE:
                        b.write(Command.release(self.caps.n_actuators, Phase.DONE))
                    return
                b.write(cmd)
                self._record(t, state, cmd)
            except HardwareError as exc:
                self.error = dog.reason or str(exc)
                self.outcome = "fault"
                self._event("fault", self.error, self._t_last)
                self.phase = Phase.FAULT
                self._safe_state(self.error)  # a no-op when the backend already went safe
                return
            dog.kick()
            if not simulated:
                next_deadline += period
                delay = next_deadline - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -period:
                    self.overruns += 1
                    next_deadline = time.monotonic()

    def _crash(self, exc: BaseException) -> None:
        """Any exception escaping the loop: record it and put the backend in its safe state."""
        reason = f"controller error: {_describe(exc)}"
        if isinstance(exc, Exception):
            log.error("SlipController: %s", reason, exc_info=exc)
        self.error = reason
        self.outcome = "fault"
        self.phase = Phase.FAULT
        try:
            self._event("fault", reason, self._t_last)
        finally:
            self._safe_state(reason)

    def _safe_state(self, reason: str) -> None:
        try:
            self.backend.emergency_stop(reason)
        except BaseException:  # noqa: BLE001 - nothing more can be done here; the device watchdog remains
            log.exception("SlipController: emergency stop failed (%s)", reason)

    def _record(self, t: float, state: GloveState, cmd: Command | None) -> None:
        targets = cmd.targets if cmd is not None else (0.0,) * self.caps.n_actuators
        self._rows.append((t, self.phase.name, self._slip_now, targets, state.efforts, state.fsr_n))

    def to_log(self) -> GraspLog:
        caps = self.caps
        rows = self._rows
        peak = [max((r[3][i] for r in rows), default=0.0) for i in range(caps.n_actuators)]
        return GraspLog(
            mode=self.config.mode,
            grasp_type=self.grasp_type.value,
            actuator_names=list(caps.names),
            actuator_units=[a.unit for a in caps.actuators],
            fsr_fingers=list(caps.fsr_fingers),
            contact_fingers=list(self.contact),
            period_s=caps.control_period_s,
            plan=self.plan,
            initial_targets=list(self.initial_targets),
            effort_caps=[c for c in self.effort_caps],
            t_s=[r[0] for r in rows],
            phase=[r[1] for r in rows],
            slip=[r[2] for r in rows],
            command=[list(r[3]) for r in rows],
            effort=[finite_or_none(r[4]) for r in rows],
            fsr=[finite_or_none(r[5]) for r in rows],
            events=self.events,
            outcome=self.outcome,
            error=self.error,
            slip_events=self.slip_events,
            force_steps=self.force_steps,
            cap_reached=self.cap_reached,
            final_targets=list(self.targets),
            peak_command=peak,
            overruns=self.overruns,
        )


def _positive(value) -> float | None:
    """A finite positive number, or None (plans may arrive built with `model_construct`)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return None
    v = float(value)
    return v if math.isfinite(v) and v > 0 else None


def _overlap(plan: GraspPlan, cfg: ControllerConfig):
    """None for a plan that is not an overlap plan; else (start force,), None: the plan's own.

    An overlap plan is a quantile plan reporting P(hold) below `overlap_p_hold` and a crush
    quantile whose required-force quantile lies above its cap, or whose force is at the cap: its
    force is the planner's P(hold) optimum, which may lie below the cap.
    """
    if (
        getattr(plan, "planning", None) != "quantile"
        or _positive(getattr(plan, "crush_quantile_n", None)) is None
    ):
        return None
    p_hold = getattr(plan, "p_hold", None)
    if isinstance(p_hold, bool) or not isinstance(p_hold, numbers.Real) or not 0 <= p_hold <= 1:
        return None
    if not p_hold < cfg.overlap_p_hold:
        return None
    cap = _positive(getattr(plan, "force_cap_n", None))
    if cap is None:
        return None
    largest = max((v for v in (plan.finger_forces_n or {}).values() if _positive(v)), default=0.0)
    quantiles = getattr(plan, "required_force_quantiles_n", None) or {}
    if not isinstance(quantiles, dict):
        quantiles = {}
    q = _positive(getattr(plan, "force_quantile", None))
    need = _positive(quantiles.get(f"q{q * 100:g}")) if q is not None else None
    # An overlap plan: its own required-force quantile is above its cap (the planner's test), or
    # its force is at the cap. Below its cap with the quantile under it, the plan's optimum is
    # not limited by the failure side.
    if largest < cfg.overlap_at_cap * cap and not (need is not None and need > cap):
        return None
    if cfg.overlap_start == "plan":
        return (None,)
    return (_positive(quantiles.get(cfg.overlap_start)) if isinstance(quantiles, dict) else None,)


def _implausible(value, limit: float) -> bool:
    # Fast path for the usual float (this runs for every sensor, every period).
    if type(value) is not float and (
        isinstance(value, bool) or not isinstance(value, numbers.Real)
    ):
        return True
    return not (math.isfinite(value) and -limit <= value <= limit)


__all__ = ["ControllerConfig", "SlipController", "FINGERS", "Fault"]
