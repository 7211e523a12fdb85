"""MockBackend: a simulated glove holding a simulated object, with a fixed control period.

Time is simulated (each read() advances one control period) so tests and trials are exact and
fast; faults can be injected at a simulated time: lost feedback, stuck actuator, sensor spike,
disconnect, slow responses (real sleeps, to exercise the watchdog).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

from ..errors import HardwareError
from .backend import HardwareBackend
from .sim import GloveWorld, LiftProfile, SensorNoise, SimObject, WorldStatus, default_capabilities
from .types import Capabilities, Command, GloveState

FAULT_KINDS = ("lost_feedback", "stuck_actuator", "sensor_spike", "disconnect", "slow_response")


@dataclass
class InjectedFault:
    kind: str
    at_s: float
    actuator: int = 0
    value: float = 1.0e3
    delay_s: float = 0.0
    duration_s: float = math.inf
    fired: bool = False

    def active(self, t: float) -> bool:
        return self.at_s <= t < self.at_s + self.duration_s


class MockBackend(HardwareBackend):
    """A simulated glove (see :class:`~visgrasp.control.sim.GloveWorld`).

    >>> from visgrasp.control.sim import OBJECTS
    >>> with MockBackend(OBJECTS["wine glass"], seed=1) as glove:
    ...     glove.capabilities.n_actuators
    7
    """

    simulated = True

    def __init__(
        self,
        obj: SimObject | None = None,
        *,
        seed: int = 0,
        period_s: float = 0.002,
        capabilities: Capabilities | None = None,
        lift: LiftProfile | None = None,
        noise: SensorNoise | None = None,
        sea_tau_s: float = 0.015,
        fail_configure: bool = False,
    ) -> None:
        super().__init__()
        self._obj = obj
        self._seed = seed
        self._period = period_s
        self._caps_given = capabilities
        self._lift = lift or LiftProfile()
        self._noise = noise or SensorNoise()
        self._tau = sea_tau_s
        self._fail_configure = fail_configure
        self.world: GloveWorld | None = None
        self.faults: list[InjectedFault] = []
        self.commands: list[Command] = []  # everything that reached the simulated actuators
        self.safe_commands = 0
        self._last_state: GloveState | None = None
        self._sim_lock = threading.Lock()

    # -- fault injection ------------------------------------------------------------------
    def inject_fault(self, kind: str, at_s: float = 0.0, **params) -> InjectedFault:
        """Schedule a fault at simulated time `at_s` (kinds: see FAULT_KINDS)."""
        if kind not in FAULT_KINDS:
            raise HardwareError(f"unknown fault '{kind}'; choose from {FAULT_KINDS}")
        f = InjectedFault(kind, at_s, **params)
        self.faults.append(f)
        return f

    def _active(self, kind: str) -> InjectedFault | None:
        t = self.world.t if self.world is not None else 0.0
        for f in self.faults:
            if f.kind == kind and f.active(t):
                return f
        return None

    # -- hooks ----------------------------------------------------------------------------
    def _on_configure(self) -> Capabilities:
        if self._fail_configure:
            raise HardwareError("mock configured to fail on configure")
        caps = self._caps_given or default_capabilities(self._period)
        self.world = GloveWorld(self._obj, caps, self._seed, self._tau, self._lift, self._noise)
        return caps

    def _read(self) -> GloveState:
        w = self.world
        if self._active("disconnect"):
            raise OSError("simulated disconnect: the glove stopped answering")
        slow = self._active("slow_response")
        if slow is not None:
            time.sleep(slow.delay_s)
        with self._sim_lock:
            stuck = self._active("stuck_actuator")
            if stuck is not None:
                w.stuck.add(stuck.actuator)
            w.step(self._period)
            if self._active("lost_feedback") and self._last_state is not None:
                return self._last_state  # the same old sample, timestamp included
            state = w.sense()
            spike = self._active("sensor_spike")
            if spike is not None and not spike.fired:
                spike.fired = True
                eff = list(state.efforts)
                eff[spike.actuator] = spike.value
                state = GloveState(
                    state.timestamp_s,
                    tuple(eff),
                    state.joint_deg,
                    state.fsr_n,
                    state.accel_mps2,
                    state.gyro_dps,
                    state.faults,
                    state.ack_seq,
                )
        self._last_state = state
        return state

    def _write(self, command: Command) -> None:
        if self._active("disconnect"):
            raise OSError("simulated disconnect: the glove stopped answering")
        with self._sim_lock:
            self.world.apply(command)
            self.commands.append(command)

    def _send_safe(self, reason: str) -> None:
        with self._sim_lock:
            if self.world is not None:
                self.world.release_all()
                self.safe_commands += 1

    def now(self) -> float:
        return self.world.t if self.world is not None else 0.0

    def object_status(self) -> WorldStatus | None:
        """What happened to the simulated object (held, slipped, crushed...); None before the
        glove was configured. Only a simulation knows this: a real glove cannot tell."""
        return self.world.status if self.world is not None else None
