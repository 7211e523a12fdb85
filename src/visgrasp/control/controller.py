"""SlipController: the slip-grasp method (SEA + FSR hybrid slip detection, force added in steps).

A state machine OPEN -> CLOSE -> LIFT -> HOLD -> RELEASE -> DONE (RECOVER after a slip, FAULT on
any hardware or plausibility failure) started from the vision plan's initial forces or from the
paper's baseline 2 N / 200 N*mm; every command passes the SafetyGate; each grasp is a GraspLog.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from ..errors import HardwareError, PlanningError
from ..glove import CONTACT_FINGERS, THUMB_LEVER_MM
from ..records import FINGERS, GraspPlan, GraspType
from .backend import HardwareBackend
from .log import GraspLog, LogEvent, finite_or_none
from .safety import SafetyGate, Watchdog, targets_from_plan
from .types import ActuatorKind, Capabilities, Command, CommandMode, Fault, GloveState, Lifecycle, Phase

log = logging.getLogger(__name__)


class ControllerConfig(BaseModel):
    """Slip-grasp parameters. Forces in N, torques in N*mm, times in s."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    mode: Literal["vision", "baseline"] = "vision"
    baseline_force_n: float = Field(2.0, gt=0)  # paper: slip-grasp starts at 2 N per fingertip
    baseline_thumb_torque_nmm: float = Field(200.0, gt=0)  # ... and 200 N*mm thumb torque
    lever_mm: float = Field(THUMB_LEVER_MM, gt=0)  # thumb torque / thumb force (the glove's, Table 5)
    force_step_n: float = Field(0.25, gt=0)  # added per opposed fingertip at the first step of a slip
    step_growth: float = Field(1.5, ge=1)  # each further step of the same slip is this much larger
    step_interval_s: float = Field(0.02, gt=0)  # at most one step per interval (SEA settling)
    max_force_n: float | None = Field(None, gt=0)  # cap; None: plan cap (vision) / backend limit
    max_thumb_torque_nmm: float | None = Field(None, gt=0)
    open_s: float = Field(0.05, ge=0)
    close_timeout_s: float = Field(1.0, gt=0)
    close_tolerance: float = Field(0.15, gt=0, lt=1)  # reached when within this fraction of target
    settle_s: float = Field(0.04, ge=0)
    lift_s: float = Field(0.8, gt=0)
    hold_s: float = Field(1.0, ge=0)
    release_s: float = Field(0.15, ge=0)
    recover_settle_s: float = Field(0.08, gt=0)  # no slip for this long ends RECOVER
    # Slip detection: SEA force falling faster than this (filtered), and FSR drop/vibration.
    slip_window_s: float = Field(0.01, gt=0)
    sea_slip_rate: float = Field(6.0, gt=0)  # fraction of target per second (e.g. 6/s: 2 N -> 12 N/s)
    sea_deficit: float = Field(0.12, gt=0, lt=1)  # ... or settled SEA force this fraction below target
    sea_settle_s: float = Field(0.05, gt=0)  # the deficit test waits this long after a force step
    fsr_slip_n: float = Field(0.12, gt=0)  # FSR drop or vibration amplitude
    fusion: Literal["and", "or"] = "and"
    lost_contact_n: float = Field(0.12, gt=0)
    lost_contact_s: float = Field(0.02, gt=0)
    # Plausibility and watchdogs.
    stale_s: float = Field(0.05, gt=0)  # device timestamp not advancing this long -> fault
    spike_margin: float = Field(1.5, gt=1)  # |reading| beyond margin x limit is implausible
    spike_limit: int = Field(5, ge=1)  # consecutive implausible samples -> fault
    tracking_fraction: float = Field(0.6, gt=0, lt=1)
    tracking_timeout_s: float = Field(0.3, gt=0)
    watchdog_s: float = Field(0.05, gt=0)  # controller loop stall -> safe state (real backends)
    # Simulated backends run faster than real time, so a stall there is only CPU contention on the
    # host; their watchdog (still real time) is looser. Tests of the watchdog set it short.
    simulated_watchdog_s: float = Field(2.0, gt=0)

    @classmethod
    def baseline(cls, **kw) -> ControllerConfig:
        return cls(mode="baseline", **kw)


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
        self.config = config or ControllerConfig()
        self.phase = Phase.IDLE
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

    def prepare(self, plan: GraspPlan | None = None, grasp_type: GraspType | str | None = None,
                caps: Capabilities | None = None) -> None:
        """Turn the plan (vision mode) or the baseline (slip-only mode) into initial targets and caps.

        Raises PlanningError (nothing sent) for a plan holding NaN/inf/negative values or for a
        baseline run without a grasp type.
        """
        self._reset_run_state()
        cfg = self.config
        caps = caps or self.backend.capabilities
        self.caps = caps
        self.plan = plan
        t0 = 0.0
        if cfg.mode == "vision":
            if plan is None:
                raise PlanningError("vision mode needs a GraspPlan; use mode='baseline' for slip-only grasps")
            targets, contact, evs = targets_from_plan(plan, caps, cfg.lever_mm, t0)
            self.grasp_type = GraspType(plan.grasp_type)
            for e in evs:
                self._event(e.kind, e.message, e.t_s)
            plan_cap = float(plan.force_cap_n)
        else:
            gt = grasp_type if grasp_type is not None else (plan.grasp_type if plan is not None else None)
            if gt is None:
                raise PlanningError("baseline mode needs a grasp type (or a plan to take it from)")
            try:
                self.grasp_type = GraspType(gt)
            except ValueError:
                raise PlanningError(f"unknown grasp type {gt!r}; choose from {[g.value for g in GraspType]}") from None
            contact = CONTACT_FINGERS[self.grasp_type]
            targets = []
            for spec in caps.actuators:
                if spec.finger is None or spec.finger not in contact:
                    targets.append(0.0)
                elif spec.kind is ActuatorKind.TORQUE:
                    targets.append(cfg.baseline_thumb_torque_nmm)
                else:
                    targets.append(cfg.baseline_force_n)
            plan_cap = math.inf
        self.contact = tuple(contact)
        # Caps: the smallest of the backend's limit, the configured cap, and (vision) the plan's cap.
        force_cap = min(plan_cap, cfg.max_force_n or math.inf)
        n_opp = max(1, sum(1 for f in self.contact if f != "thumb"))
        # The thumb opposes all the other contacts. In vision mode the plan's cap is per contact,
        # the thumb included; in baseline mode a per-fingertip cap allows the thumb their sum.
        thumb_cap = force_cap if cfg.mode == "vision" else force_cap * n_opp
        torque_cap = cfg.max_thumb_torque_nmm or (cfg.lever_mm * thumb_cap)  # torque = lever x thumb force
        caps_list = []
        for spec in caps.actuators:
            if spec.kind is ActuatorKind.TORQUE:
                cap = torque_cap
            elif spec.finger == "thumb":
                cap = thumb_cap
            else:
                cap = force_cap
            caps_list.append(min(spec.max_effort, cap))
        self.effort_caps = tuple(caps_list)
        self.gate = SafetyGate(caps, self.effort_caps)
        self._gate_n = 0
        clamped = []
        for spec, v, c in zip(caps.actuators, targets, self.effort_caps):
            if v > c:
                self._event("plan-clamped", f"{spec.name} {v:.3f} {spec.unit} clamped to the cap {c:g} {spec.unit}", t0)
                v = c
            clamped.append(v)
        self.initial_targets = tuple(clamped)
        self.targets = list(clamped)
        self._contact_idx = [i for i, s in enumerate(caps.actuators)
                             if s.finger in self.contact and self.initial_targets[i] > 0]
        self._force_idx = [i for i in self._contact_idx if caps.actuators[i].kind is ActuatorKind.FORCE]
        self._fsr_idx = [j for j, f in enumerate(caps.fsr_fingers) if f in self.contact]
        period = caps.control_period_s
        self._win = max(2, int(round(cfg.slip_window_s / period)) + 1)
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

    # -- events ---------------------------------------------------------------------------
    def _event(self, kind: str, message: str, t_s: float) -> None:
        if len(self.events) < 2000:
            self.events.append(LogEvent(t_s=t_s, kind=kind, message=message))
        lvl = logging.WARNING if kind in ("fault", "plan-clamped", "cap-reached", "sensor") else logging.INFO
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
            if not (isinstance(v, float) or isinstance(v, int)) or not math.isfinite(v) or not -lim <= v <= lim:
                bad.append(spec.name)
                eff[i] = self._good_effort[i]
        fsr = list(state.fsr_n)
        if len(fsr) != len(caps.fsr_fingers):
            self._fault(f"state has {len(fsr)} FSR readings, expected {len(caps.fsr_fingers)}", t)
            return False
        fsr_lim = self.config.spike_margin * max(s.max_effort for s in caps.actuators if s.kind is ActuatorKind.FORCE) \
            if any(s.kind is ActuatorKind.FORCE for s in caps.actuators) else math.inf
        for j, f in enumerate(caps.fsr_fingers):
            v = fsr[j]
            if not math.isfinite(v) or not -fsr_lim <= v <= fsr_lim:
                bad.append(f"fsr_{f}")
                fsr[j] = self._good_fsr[j]
        if bad:
            self._bad_count += 1
            self._event("sensor", f"implausible reading(s) ignored: {', '.join(bad)}", t)
            if self._bad_count >= self.config.spike_limit:
                self._fault(f"sensor(s) {', '.join(bad)} implausible for {self._bad_count} samples", t)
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
        for i in self._force_idx:
            target = self.targets[i]
            if target <= 0:
                continue
            rate = (self._filt[i] - f_old[i]) / dt
            if rate < -cfg.sea_slip_rate * max(target, 0.5):
                sea = True
                break
            settled = t - max(self._last_step_t, self._phase_entry_lift) >= cfg.sea_settle_s
            if settled and self._filt[i] < (1.0 - cfg.sea_deficit) * target:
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
                self._fault(f"feedback stale: device timestamp stuck at {self._last_stamp:.4f} s for "
                            f"{(t - self._stale_since) * 1000:.0f} ms", t)
                return None
        else:
            self._stale_since = None
            self._last_stamp = stamp
        if not self._plausible(state, t):
            return None
        slip = self._detect_slip(t) if self.phase in (Phase.LIFT, Phase.HOLD, Phase.RECOVER) else False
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
            fractions = [self._good_effort[i] / self.targets[i] for i in self._contact_idx if self.targets[i] > 0]
            self._close_peak = max(self._close_peak, min(fractions, default=0.0))
            if self._close_peak >= 0.5 and self._check_contact(t, "while closing (crushed, ejected or missing?)") is False:
                return self._gated(CommandMode.RELEASE, [0.0] * n, t)
            reached = all(self._good_effort[i] >= (1 - cfg.close_tolerance) * self.targets[i]
                          for i in self._contact_idx)
            if reached:
                self._reached_since = self._reached_since if self._reached_since is not None else t
                if t - self._reached_since >= cfg.settle_s:
                    self._enter(Phase.LIFT, t, "initial force reached")
                    self._phase_entry_lift = t
            else:
                self._reached_since = None
                if dt_phase > cfg.close_timeout_s:
                    worst = min(self._contact_idx, key=lambda i: self._good_effort[i] / max(self.targets[i], 1e-9))
                    spec = self.caps.actuators[worst]
                    self._fault(
                        f"close timeout: {spec.name} reached {self._good_effort[worst]:.2f} of "
                        f"{self.targets[worst]:.2f} {spec.unit} in {cfg.close_timeout_s:g} s", t)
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
        for ev in self.gate.events[self._gate_n:]:
            self._event(ev.kind, ev.message, ev.t_s)
        self._gate_n = len(self.gate.events)
        return cmd

    def _check_contact(self, t: float, when: str = "") -> bool:
        cfg = self.config
        eff = self._good_effort
        fsr = self._good_fsr
        none = all(eff[i] < cfg.lost_contact_n for i in self._force_idx) and all(
            fsr[j] < cfg.lost_contact_n for j in self._fsr_idx)
        if none:
            self._lost_since = self._lost_since if self._lost_since is not None else t
            if t - self._lost_since >= cfg.lost_contact_s:
                self.outcome = "lost"
                self._enter(Phase.RELEASE, t, "object lost: no contact force on any fingertip"
                            + (f" {when}" if when else ""))
                return False
        else:
            self._lost_since = None
        return True

    def _check_tracking(self, t: float) -> bool:
        cfg = self.config
        worst = None
        for i in self._contact_idx:
            target = self.targets[i]
            if target <= 0.3 * (1 if self.caps.actuators[i].kind is ActuatorKind.FORCE else cfg.lever_mm):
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
            self._fault(f"actuator {spec.name} does not follow: {self._good_effort[worst]:.2f} vs target "
                        f"{self.targets[worst]:.2f} {spec.unit} for {(t - self._track_since) * 1000:.0f} ms", t)
            return False
        return True

    def _add_force(self, t: float) -> None:
        cfg = self.config
        n_opp = max(1, sum(1 for f in self.contact if f != "thumb"))
        before = list(self.targets)
        step = cfg.force_step_n * cfg.step_growth ** self._steps_this_slip
        self._steps_this_slip += 1
        for i, spec in enumerate(self.caps.actuators):
            if i not in self._contact_idx:
                continue
            if spec.kind is ActuatorKind.TORQUE:
                inc = cfg.lever_mm * step * n_opp
            elif spec.finger == "thumb":
                inc = step * n_opp
            else:
                inc = step
            self.targets[i] = min(self.effort_caps[i], self.targets[i] + inc)
        self._last_step_t = t
        if self.targets == before:
            if not self.cap_reached:
                self.cap_reached = True
                self._event("cap-reached", "slip continues but every contact actuator is at its cap", t)
            return
        self.force_steps += 1
        desc = ", ".join(f"{self.caps.actuators[i].name} {self.targets[i]:.2f}" for i in self._contact_idx)
        self._event("force-step", f"step {self.force_steps}: {desc}", t)

    # -- the loop -------------------------------------------------------------------------
    def run(self, plan: GraspPlan | None = None, grasp_type: GraspType | str | None = None,
            max_duration_s: float = 10.0) -> GraspLog:
        """Run one grasp on the (active) backend and return its log; never raises on a hardware
        failure (the outcome is 'fault' and the backend is in its safe state)."""
        b = self.backend
        if b.lifecycle is not Lifecycle.ACTIVE:
            raise HardwareError(f"backend must be ACTIVE to grasp, it is {b.lifecycle.value}"
                                f"{' (' + b.error + ')' if b.error else ''}")
        self.prepare(plan, grasp_type)
        period = self.caps.control_period_s
        timeout = self.config.simulated_watchdog_s if b.simulated else self.config.watchdog_s
        dog = Watchdog(timeout, b.emergency_stop, "control loop")
        simulated = b.simulated
        t_begin = b.now()
        next_deadline = time.monotonic()
        dog.start()
        try:
            while True:
                try:
                    state = b.read()
                    t = b.now()
                    if t - t_begin > max_duration_s:
                        self._fault(f"grasp exceeded {max_duration_s:g} s", t)
                        break
                    cmd = self.step(state, t)
                    if cmd is None:
                        self._record(t, state, None)
                        if self.phase is Phase.DONE:
                            b.write(Command.release(self.caps.n_actuators, Phase.DONE))
                        break
                    b.write(cmd)
                    self._record(t, state, cmd)
                except HardwareError as exc:
                    self.error = dog.reason or str(exc)
                    self.outcome = "fault"
                    self._event("fault", self.error, b.now() if b.lifecycle is not Lifecycle.FINALIZED else 0.0)
                    self.phase = Phase.FAULT
                    break
                dog.kick()
                if not simulated:
                    next_deadline += period
                    delay = next_deadline - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    elif delay < -period:
                        self.overruns += 1
                        next_deadline = time.monotonic()
        finally:
            dog.stop()
        if dog.fired and self.outcome != "fault":
            self.outcome, self.error = "fault", dog.reason
        return self.to_log()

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


__all__ = ["ControllerConfig", "SlipController", "FINGERS", "Fault"]
