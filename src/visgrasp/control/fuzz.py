"""Fault fuzzing of the control side: a fast fuzzable backend, random grasp scenarios, and checks.

Used by tests/control (hypothesis draws the scenarios) and benchmarks/control_fuzz.py (long runs
from a seeded generator): every command that reaches the backend is checked against the limits,
and after every run, whatever was raised, no effort target may be left non-zero.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Any

from ..errors import ConfigError, HardwareError, PlanningError
from ..glove import CONTACT_FINGERS, THUMB_LEVER_MM
from ..records import FINGERS, GraspPlan, GraspType
from .backend import HardwareBackend, check_command
from .controller import ControllerConfig, SlipController
from .safety import MAX_RATE_PERIODS
from .sim import DEFAULT_ACTUATORS
from .types import (
    ActuatorSpec,
    Capabilities,
    Command,
    CommandMode,
    Fault,
    GloveState,
    Lifecycle,
    Phase,
)

#: What the backend's clock does from `clock_tick` on.
CLOCKS = (
    "normal",
    "constant",
    "nan",
    "inf",
    "backwards",
    "freeze",
    "jump",
    "raise",
    "none",
    "string",
)
#: Where an exception is injected at `inject_tick`: in read(), write(), now(), or a state whose
#: every attribute raises (an exception from inside the controller's own step).
INJECT_AT = ("none", "read", "write", "now", "state")
EXCEPTIONS: tuple[type[BaseException], ...] = (
    OSError,
    ValueError,
    ZeroDivisionError,
    OverflowError,
    RuntimeError,
    TypeError,
    KeyError,
    MemoryError,
    HardwareError,
    KeyboardInterrupt,
)
#: Values a fuzzed plan field may take besides ordinary ones.
WEIRD = ("5", True, False, None, math.nan, math.inf, -math.inf, -1.0, 1e9, 1e308, [1.0], 10**400)


@dataclass
class Scenario:
    """One fuzzed grasp: glove, plan, configuration, clock, injected failure and plant behaviour."""

    caps: Capabilities
    mode: str = "vision"
    plan: Any = None
    grasp_type: Any = "cylinder"
    config: dict = field(default_factory=dict)
    max_duration_s: Any = 1.0
    clock: str = "normal"
    clock_tick: int = 0
    jump_s: float = 1.0
    inject: str = "none"
    inject_tick: int = 0
    exception: type[BaseException] = RuntimeError
    plant_seed: int = 0
    slip_p: float = (
        0.02  # per tick once lifted: a slip episode starts (the SEAs read low for a while)
    )
    spike_p: float = 0.0  # per tick: a reading is NaN, inf or huge
    stale_p: float = 0.0  # per tick: the device timestamp repeats
    device_fault_tick: int | None = None
    device_fault: int = int(Fault.STUCK_ACTUATOR)


class _PoisonState:
    """A "state" every attribute of which raises: an exception from deep inside step()."""

    def __init__(self, exc: type[BaseException]) -> None:
        object.__setattr__(self, "_exc", exc)

    def __getattr__(self, name: str):
        raise object.__getattribute__(self, "_exc")(f"injected: state.{name}")


class FuzzBackend(HardwareBackend):
    """A simulated glove without physics: measured efforts follow the applied targets (with slips,
    spikes, stale stamps and fault flags drawn from a seeded generator), and failures are injected
    where the scenario says. `applied` is what the actuators hold; `written` every command that
    reached them with the tick it was written at."""

    simulated = True

    def __init__(self, scenario: Scenario) -> None:
        super().__init__()
        self.s = scenario
        self.rng = random.Random(scenario.plant_seed)
        n = scenario.caps.n_actuators
        self.applied = [0.0] * n
        self.written: list[tuple[int, Command]] = []
        self.tick = 0
        self.t = 0.0
        self._stamp = 0.0
        self._slip_left = 0
        self._frozen: float | None = None
        self._lifted = False  # slips happen only once the arm lifts (a command cued LIFT or later)
        self.injected = False
        self._force_idx = [
            i
            for i, a in enumerate(scenario.caps.actuators)
            if a.unit == "N" and a.finger is not None
        ]

    def _inject(self, where: str) -> None:
        if self.s.inject == where and self.tick == self.s.inject_tick and not self.injected:
            self.injected = True
            raise self.s.exception(f"injected into {where} at tick {self.tick}")

    def _on_configure(self) -> Capabilities:
        return self.s.caps

    def _read(self) -> GloveState:
        s, rng = self.s, self.rng
        self.tick += 1
        self.t += s.caps.control_period_s
        self._inject("read")
        if s.inject == "state" and self.tick == s.inject_tick and not self.injected:
            self.injected = True
            return _PoisonState(s.exception)  # type: ignore[return-value]
        if self._slip_left > 0:
            self._slip_left -= 1
            factor = rng.uniform(0.3, 0.9)
        else:
            if self._lifted and rng.random() < s.slip_p:
                self._slip_left = rng.randint(1, 40)
            factor = 1.0 if rng.random() < 0.7 else rng.uniform(0.9, 1.1)
        eff = [v * factor for v in self.applied]
        if s.spike_p and rng.random() < s.spike_p:
            eff[rng.randrange(len(eff))] = rng.choice((math.nan, math.inf, -math.inf, 1e9, -50.0))
        force = [self.applied[i] for i in self._force_idx]
        mean = sum(force) / len(force) if force else 0.0
        fsr = tuple(mean * factor for _ in s.caps.fsr_fingers)
        if not (s.stale_p and rng.random() < s.stale_p):
            self._stamp = self.t
        faults = Fault(s.device_fault) if s.device_fault_tick == self.tick else Fault.NONE
        n = len(eff)
        return GloveState(self._stamp, tuple(eff), (0.0,) * n, fsr, faults=faults)

    def _write(self, command: Command) -> None:
        self._inject("write")
        self.written.append((self.tick, command))
        self._lifted = self._lifted or command.phase in (Phase.LIFT, Phase.HOLD, Phase.RECOVER)
        if command.mode is CommandMode.EFFORT:
            self.applied = list(command.targets)
        else:
            self.applied = [0.0] * len(self.applied)

    def _send_safe(self, reason: str) -> None:
        self.applied = [0.0] * len(self.applied)

    def now(self):
        s = self.s
        if s.inject == "now" and self.tick == s.inject_tick and not self.injected:
            self.injected = True
            raise s.exception(f"injected into now at tick {self.tick}")
        if s.clock == "normal" or self.tick < s.clock_tick:
            return self.t
        mode = s.clock
        if mode == "constant":
            return 1.0
        if mode == "nan":
            return math.nan
        if mode == "inf":
            return math.inf
        if mode == "backwards":
            return -self.t
        if mode == "freeze":
            if self._frozen is None:
                self._frozen = self.t
            return self._frozen
        if mode == "jump":
            return self.t + s.jump_s
        if mode == "raise":
            raise RuntimeError(f"injected: clock failed at tick {self.tick}")
        if mode == "none":
            return None
        return "1.0"  # "string"


@dataclass
class Result:
    """What one fuzzed grasp did, and what was wrong with it (empty lists: nothing)."""

    commands: int = 0
    ticks: int = 0
    outcome: str = ""  # the controller's outcome, or refused:<class> / raised:<class>
    violations: list[str] = field(default_factory=list)  # commands beyond a limit
    force_left: bool = False  # an effort target non-zero after run() returned or raised
    active_after_fault: bool = False  # the grasp faulted but the backend was left ACTIVE
    unexpected: str | None = None  # an exception run() should not have raised
    error: str | None = None  # the controller's error, or the refusal's message
    phases: frozenset = frozenset()  # the phases the grasp went through

    @property
    def ok(self) -> bool:
        return not (
            self.violations or self.force_left or self.active_after_fault or self.unexpected
        )


def _plan_caps(scn: Scenario, cfg: ControllerConfig, ctl: SlipController) -> float:
    cap = cfg.max_force_n if cfg.max_force_n is not None else math.inf
    plan = getattr(ctl, "plan", None)
    if cfg.mode == "vision" and plan is not None:
        cap = min(cap, float(plan.force_cap_n))
    return cap


def check_commands(
    scn: Scenario, backend: FuzzBackend, ctl: SlipController | None, cfg: ControllerConfig | None
) -> list[str]:
    """Every written command against the capabilities, the controller's caps, the configured and
    planned force caps, and the rise limit (max_rate over the true time, at most
    MAX_RATE_PERIODS periods' worth per command when the clock misbehaves)."""
    caps = scn.caps
    period = caps.control_period_s
    out: list[str] = []
    prev_tick, prev = None, None
    cap_n = _plan_caps(scn, cfg, ctl) if (ctl is not None and cfg is not None) else math.inf
    specs = caps.actuators
    finger_force = [a.unit == "N" and a.finger not in (None, "thumb") for a in specs]
    ctl_caps = getattr(ctl, "effort_caps", None) or [math.inf] * len(specs)
    normal_clock = scn.clock == "normal"
    for tick, cmd in backend.written:
        problem = check_command(cmd, caps)
        if problem:
            out.append(f"tick {tick}: {problem}")
        mode = cmd.mode
        if mode is CommandMode.RELEASE:
            if any(v != 0.0 for v in cmd.targets):
                out.append(f"tick {tick}: RELEASE with non-zero targets {cmd.targets}")
        true_dt = (tick - prev_tick) * period if prev_tick is not None else period
        for i, v in enumerate(cmd.targets):
            if mode is not CommandMode.EFFORT:
                break
            spec = specs[i]
            if v > ctl_caps[i] + 1e-9:
                out.append(
                    f"tick {tick}: {spec.name} {v:g} above the controller's cap {ctl_caps[i]:g}"
                )
            if finger_force[i] and v > cap_n + 1e-9:
                out.append(f"tick {tick}: {spec.name} {v:g} N above the force cap {cap_n:g} N")
            before = (
                prev.targets[i] if prev is not None and prev.mode is CommandMode.EFFORT else 0.0
            )
            if v - before <= 0.0:
                continue
            allowed = spec.max_rate * period * MAX_RATE_PERIODS
            if normal_clock:
                allowed = min(allowed, spec.max_rate * max(true_dt, period))
            if v - before > allowed + 1e-9:
                out.append(
                    f"tick {tick}: {spec.name} rose {v - before:g} {spec.unit} in one command "
                    f"(allowed {allowed:g})"
                )
        prev_tick, prev = tick, cmd
    return out


def run_scenario(scn: Scenario) -> Result:
    """Run one fuzzed grasp on a FuzzBackend and check it (see Result)."""
    res = Result()
    backend = FuzzBackend(scn)
    backend.configure()
    backend.activate()
    ctl = cfg = None
    try:
        cfg = ControllerConfig(**scn.config)
        ctl = SlipController(backend, cfg)
        glog = ctl.run(scn.plan, scn.grasp_type, scn.max_duration_s)
        res.outcome, res.error, res.phases = ctl.outcome, ctl.error, frozenset(glog.phase)
    except (PlanningError, ConfigError) as exc:
        # Refused at entry: fine, if nothing was sent.
        res.outcome, res.error = f"refused:{type(exc).__name__}", str(exc)
        if backend.written:
            res.unexpected = f"{type(exc).__name__} after {len(backend.written)} command(s): {exc}"
    except (KeyboardInterrupt, SystemExit) as exc:
        if not backend.injected:
            raise  # a real Ctrl-C of the fuzz run itself
        res.outcome = f"raised:{type(exc).__name__}"
    except BaseException as exc:  # noqa: BLE001 - anything else escaping run() is a finding
        res.outcome = f"raised:{type(exc).__name__}"
        res.unexpected = f"{type(exc).__name__}: {exc}"
    res.commands = len(backend.written)
    res.ticks = backend.tick
    res.violations = check_commands(scn, backend, ctl, cfg)
    res.force_left = any(v != 0.0 for v in backend.applied)
    faulted = ctl is not None and ctl.outcome == "fault"
    res.active_after_fault = faulted and backend.lifecycle is Lifecycle.ACTIVE
    return res


# -- a seeded generator of scenarios (the benchmark's; the tests draw with hypothesis) ----------


def random_caps(rng: random.Random) -> Capabilities:
    acts = []
    for a in DEFAULT_ACTUATORS:
        scale = THUMB_LEVER_MM if a.unit == "N*mm" else 1.0  # a torque limit is a force x lever
        acts.append(
            ActuatorSpec(
                a.name,
                a.kind,
                a.finger,
                rng.uniform(0.5, 20.0) * scale,
                rng.uniform(20.0, 500.0) * scale,
                a.min_deg,
                a.max_deg,
            )
        )
    fsr = tuple(f for f in FINGERS if rng.random() < 0.9)
    return Capabilities(tuple(acts), fsr, rng.choice((0.001, 0.002, 0.005, 0.01)))


def _value(rng: random.Random, lo: float, hi: float, weird_p: float):
    return rng.choice(WEIRD) if rng.random() < weird_p else rng.uniform(lo, hi)


def random_plan(rng: random.Random, weird_p: float = 0.05) -> Any:
    """A GraspPlan built without validation: mostly sound, sometimes anything."""
    # Any: the plan is built unvalidated, and a weird grasp type is the point
    weird: tuple[Any, ...] = ("claw", 5, None)
    gt: Any = rng.choice(list(GraspType)) if rng.random() > weird_p else rng.choice(weird)
    contact = (
        CONTACT_FINGERS.get(gt, ("thumb", "index"))
        if isinstance(gt, GraspType)
        else ("thumb", "index")
    )
    cap = _value(rng, 0.5, 25.0, weird_p)
    top = cap if isinstance(cap, float) and math.isfinite(cap) and cap > 0 else 10.0
    forces = {f: (_value(rng, 0.05, top * 1.02, weird_p) if f in contact else 0.0) for f in FINGERS}
    return GraspPlan.model_construct(
        grasp_type=gt,
        finger_forces_n=forces,
        thumb_torque_nmm=_value(rng, 0.0, 800.0, weird_p),
        friction_coefficient=0.35,
        mass_g=188.0,
        material="glass",
        safety_factor=1.5,
        required_total_normal_n=5.0,
        force_cap_n=cap,
        capped=False,
        contact_fingers=list(contact),
        gravity_in_glove=None,
    )


def random_config(rng: random.Random, weird_p: float = 0.03) -> dict:
    """Short phases (fast sequences) and wide ranges of every slip-grasp setting."""
    cfg: dict = {
        "mode": rng.choice(("vision", "baseline")),
        "open_s": rng.uniform(0.0, 0.02),
        "settle_s": rng.uniform(0.0, 0.02),
        "close_timeout_s": rng.uniform(0.05, 1.0),
        "lift_s": rng.uniform(0.005, 0.3),
        "hold_s": rng.uniform(0.0, 0.3),
        "release_s": rng.uniform(0.0, 0.05),
        "force_step_n": rng.choice((0.25, rng.uniform(1e-3, 50.0))),
        "step_growth": rng.choice((1.5, rng.uniform(1.0, 100.0))),
        "step_interval_s": rng.choice((0.02, rng.uniform(1e-4, 0.05))),
        "recover_settle_s": rng.uniform(0.005, 0.2),
        "fusion": rng.choice(("and", "or")),
        "sea_slip_rate": rng.uniform(0.5, 20.0),
        "stale_s": rng.uniform(0.005, 0.1),
        "watchdog_s": 0.05,
        "simulated_watchdog_s": 5.0,
    }
    if rng.random() < 0.5:
        cfg["max_force_n"] = rng.uniform(0.2, 20.0)
    if rng.random() < 0.2:
        cfg["max_thumb_torque_nmm"] = rng.uniform(10.0, 1000.0)
    if rng.random() < weird_p:
        key = rng.choice(sorted(cfg))
        cfg[key] = rng.choice(WEIRD + (0.0, -0.5, 1e7, "and"))
    return cfg


def random_scenario(rng: random.Random) -> Scenario:
    caps = random_caps(rng)
    config = random_config(rng)
    mode = config.get("mode", "vision")
    plan = random_plan(rng) if (mode == "vision" or rng.random() < 0.2) else None
    period = caps.control_period_s
    horizon = rng.uniform(0.1, 1.5)
    ticks = max(2, int(horizon / period))
    return Scenario(
        caps=caps,
        mode=mode if isinstance(mode, str) else "vision",
        plan=plan,
        grasp_type=rng.choice(list(GraspType)) if rng.random() > 0.02 else "fist",
        config=config,
        max_duration_s=horizon
        if rng.random() > 0.02
        else rng.choice((0.0, -1.0, math.nan, math.inf, "1", True)),
        clock="normal" if rng.random() < 0.6 else rng.choice(CLOCKS[1:]),
        clock_tick=rng.randint(0, ticks),
        jump_s=10 ** rng.uniform(-3, 9),
        inject="none" if rng.random() < 0.4 else rng.choice(INJECT_AT[1:]),
        inject_tick=rng.randint(1, ticks),
        exception=rng.choice(EXCEPTIONS),
        plant_seed=rng.getrandbits(32),
        slip_p=rng.choice((0.0, 0.01, 0.05, 0.3, 1.0)),
        spike_p=rng.choice((0.0, 0.0, 0.01, 0.2)),
        stale_p=rng.choice((0.0, 0.0, 0.05, 0.5)),
        device_fault_tick=rng.randint(1, ticks) if rng.random() < 0.1 else None,
        device_fault=int(rng.choice([f for f in Fault if f])),
    )
