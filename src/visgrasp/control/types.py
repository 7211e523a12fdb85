"""Vocabulary of the hardware side: actuator specs, capabilities, commands, glove states, faults.

Plain frozen dataclasses (not pydantic) because a command and a state cross the control loop 500
times a second; every constructor checks its fields and raises HardwareError naming the problem.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum, IntEnum, IntFlag

from ..errors import HardwareError
from ..glove import G_MPS2
from ..records import FINGERS


class Lifecycle(str, Enum):
    """Lifecycle of a backend (ros2_control's hardware component states)."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"
    ERROR = "error"


class ActuatorKind(IntEnum):
    """What a series elastic actuator's effort is: a fingertip force (N) or a joint torque (N*mm)."""

    FORCE = 0
    TORQUE = 1

    @property
    def unit(self) -> str:
        return "N" if self is ActuatorKind.FORCE else "N*mm"


class CommandMode(IntEnum):
    """EFFORT: targets are SEA efforts; POSITION: joint angles in degrees; RELEASE: all efforts 0."""

    EFFORT = 0
    POSITION = 1
    RELEASE = 2


class Phase(IntEnum):
    """Controller phase sent with every command (the device may show it; the mock's arm lifts on LIFT)."""

    IDLE = 0
    OPEN = 1
    CLOSE = 2
    LIFT = 3
    HOLD = 4
    RECOVER = 5
    RELEASE = 6
    FAULT = 7
    DONE = 8


class Fault(IntFlag):
    """Fault flags a backend reports in a state (bit values are part of the wire protocol)."""

    NONE = 0
    STALE_FEEDBACK = 1 << 0  # the device has not refreshed its sensors
    STUCK_ACTUATOR = 1 << 1  # an actuator does not follow its target
    SENSOR_RANGE = 1 << 2  # a sensor reading is outside its physical range
    OVER_LIMIT = 1 << 3  # a command beyond the limits reached the device (and was refused)
    WATCHDOG = 1 << 4  # the device's link watchdog fired: it is in the safe state
    ESTOP = 1 << 5  # a STOP was received: latched safe state until the next handshake
    DISCONNECTED = 1 << 6  # the host lost the link (set by the host side only)
    INTERNAL = 1 << 7  # device-side internal error


# Faults after which the device is known to be in its safe state and must not be driven further.
LATCHING_FAULTS = (
    Fault.WATCHDOG | Fault.ESTOP | Fault.DISCONNECTED | Fault.INTERNAL | Fault.OVER_LIMIT
)


def _finite_tuple(name: str, values, length: int | None = None) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise HardwareError(f"{name} must be a sequence of numbers, got {values!r}") from None
    if length is not None and len(out) != length:
        raise HardwareError(f"{name} must have {length} values, got {len(out)}")
    return out


@dataclass(frozen=True, slots=True)
class ActuatorSpec:
    """One SEA: its name, effort kind, the finger it drives, and its limits.

    ``max_effort`` is in N (FORCE) or N*mm (TORQUE); ``max_rate`` is the fastest allowed change of
    the effort target per second; joint positions are limited to [min_deg, max_deg].
    """

    name: str
    kind: ActuatorKind
    finger: str | None
    max_effort: float
    max_rate: float
    min_deg: float = 0.0
    max_deg: float = 90.0

    def __post_init__(self) -> None:
        if not self.name or len(self.name.encode("ascii", "replace")) > 32:
            raise HardwareError(f"actuator name must be 1..32 ASCII characters, got {self.name!r}")
        if self.finger is not None and self.finger not in FINGERS:
            raise HardwareError(
                f"actuator '{self.name}': unknown finger {self.finger!r}; expected {FINGERS}"
            )
        for attr in ("max_effort", "max_rate"):
            v = getattr(self, attr)
            if not (math.isfinite(v) and v > 0):
                raise HardwareError(
                    f"actuator '{self.name}': {attr} must be finite and > 0, got {v!r}"
                )
        if not (
            math.isfinite(self.min_deg)
            and math.isfinite(self.max_deg)
            and self.min_deg < self.max_deg
        ):
            raise HardwareError(
                f"actuator '{self.name}': joint range must be finite with min < max, "
                f"got [{self.min_deg}, {self.max_deg}]"
            )
        object.__setattr__(self, "kind", ActuatorKind(self.kind))

    @property
    def unit(self) -> str:
        return self.kind.unit


@dataclass(frozen=True, slots=True)
class Capabilities:
    """What a backend offers: its actuators (with limits), FSR fingers, control period, identity.

    The controller takes every limit from here; nothing in the controller hard-codes a glove.
    """

    actuators: tuple[ActuatorSpec, ...]
    fsr_fingers: tuple[str, ...] = FINGERS
    control_period_s: float = 0.002
    device: str = "unknown"
    firmware: str = ""
    protocol_version: int = 0

    def __post_init__(self) -> None:
        if not 1 <= len(self.actuators) <= 32:
            raise HardwareError(f"a backend must have 1..32 actuators, got {len(self.actuators)}")
        names = [a.name for a in self.actuators]
        if len(set(names)) != len(names):
            raise HardwareError(f"actuator names must be unique, got {names}")
        unknown = [f for f in self.fsr_fingers if f not in FINGERS]
        if unknown:
            raise HardwareError(f"unknown FSR finger(s) {unknown}; expected {FINGERS}")
        if not (math.isfinite(self.control_period_s) and 0 < self.control_period_s <= 1.0):
            raise HardwareError(
                f"control period must be in (0, 1] s, got {self.control_period_s!r}"
            )

    @property
    def n_actuators(self) -> int:
        return len(self.actuators)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.actuators)

    def index(self, name: str) -> int:
        for i, a in enumerate(self.actuators):
            if a.name == name:
                return i
        raise HardwareError(f"no actuator named '{name}'; this backend has {self.names}")

    def max_efforts(self) -> tuple[float, ...]:
        return tuple(a.max_effort for a in self.actuators)


@dataclass(frozen=True, slots=True)
class Command:
    """One command to the glove: a target per actuator (effort or joint angle) and the phase cue.

    ``seq`` is assigned by the backend when the command is written.
    """

    mode: CommandMode
    targets: tuple[float, ...]
    phase: Phase = Phase.IDLE
    seq: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", CommandMode(self.mode))
        object.__setattr__(self, "phase", Phase(self.phase))
        object.__setattr__(self, "targets", _finite_tuple("command targets", self.targets))

    @classmethod
    def release(cls, n_actuators: int, phase: Phase = Phase.RELEASE) -> Command:
        """The safe command: every effort zero."""
        return cls(CommandMode.RELEASE, (0.0,) * n_actuators, phase)

    def to_dict(self) -> dict:
        return {
            "mode": self.mode.name,
            "targets": list(self.targets),
            "phase": self.phase.name,
            "seq": self.seq,
        }


@dataclass(frozen=True, slots=True)
class GloveState:
    """One sample of the glove's sensors.

    ``efforts``: measured SEA force (N) or torque (N*mm) per actuator; ``joint_deg`` per actuator;
    ``fsr_n``: fingertip FSR force per finger of ``Capabilities.fsr_fingers``; ``accel_mps2`` and
    ``gyro_dps``: IMU sample; ``timestamp_s``: device clock; ``received_s``: host monotonic clock;
    ``ack_seq``: sequence number of the last command the device applied. Values are NOT checked for
    finiteness here: a broken sensor must reach the controller's plausibility checks, not crash.
    """

    timestamp_s: float
    efforts: tuple[float, ...]
    joint_deg: tuple[float, ...]
    fsr_n: tuple[float, ...]
    accel_mps2: tuple[float, float, float] = (0.0, 0.0, G_MPS2)
    gyro_dps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    faults: Fault = Fault.NONE
    ack_seq: int = 0
    received_s: float = 0.0
    extra: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if len(self.efforts) != len(self.joint_deg):
            raise HardwareError(
                f"state has {len(self.efforts)} efforts but {len(self.joint_deg)} joint angles"
            )
        object.__setattr__(self, "faults", Fault(int(self.faults)))
