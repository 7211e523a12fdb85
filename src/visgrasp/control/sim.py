"""Simulated glove and object physics behind MockBackend and the glove emulator.

A one-axis model: SEAs with first-order dynamics squeeze the object between thumb and fingers;
friction holds the load M (g + a) while the arm lifts; slip when it cannot, drop after a set slide,
failure (crush or squeeze-out) beyond the object's force limit; noisy SEA, FSR and IMU sensing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import HardwareError
from ..fragility import default_fragility
from ..glove import CONTACT_FINGERS, G_MPS2, THUMB_LEVER_MM
from ..records import FINGERS, GraspType
from .types import (
    ActuatorKind,
    ActuatorSpec,
    Capabilities,
    Command,
    CommandMode,
    Fault,
    GloveState,
    Phase,
)

# G_MPS2, THUMB_LEVER_MM and CONTACT_FINGERS are the glove's (visgrasp.glove, data/glove.toml).


def glove_actuators(
    max_force_n: float | None = None, max_thumb_torque_nmm: float | None = None
) -> tuple[ActuatorSpec, ...]:
    """The simulated glove's 7 SEAs. The paper gives the count, not the list: this layout is an
    assumption (docs/control.md). Limits default to ForceConfig's hardware_max_* values, so that
    the mock is the glove the force planner plans for."""
    if max_force_n is None or max_thumb_torque_nmm is None:
        from ..config import ForceConfig

        cfg = ForceConfig()
        max_force_n = cfg.hardware_max_force_n if max_force_n is None else max_force_n
        max_thumb_torque_nmm = (
            cfg.hardware_max_thumb_torque_nmm
            if max_thumb_torque_nmm is None
            else max_thumb_torque_nmm
        )
    f, tq = float(max_force_n), float(max_thumb_torque_nmm)
    return (
        ActuatorSpec("thumb_rotation", ActuatorKind.TORQUE, "thumb", tq, 8.0 * tq, 0.0, 90.0),
        ActuatorSpec("thumb", ActuatorKind.FORCE, "thumb", f, 80.0, 0.0, 90.0),
        ActuatorSpec("index", ActuatorKind.FORCE, "index", f, 80.0, 0.0, 90.0),
        ActuatorSpec("middle", ActuatorKind.FORCE, "middle", f, 80.0, 0.0, 90.0),
        ActuatorSpec("ring", ActuatorKind.FORCE, "ring", f, 80.0, 0.0, 90.0),
        ActuatorSpec("little", ActuatorKind.FORCE, "little", f, 80.0, 0.0, 90.0),
        ActuatorSpec("thumb_abduction", ActuatorKind.TORQUE, None, 800.0, 4000.0, -30.0, 60.0),
    )


DEFAULT_ACTUATORS: tuple[ActuatorSpec, ...] = glove_actuators()


def default_capabilities(period_s: float = 0.002, device: str = "mock-glove") -> Capabilities:
    return Capabilities(DEFAULT_ACTUATORS, FINGERS, period_s, device, "sim-1", 1)


@dataclass(frozen=True)
class SimObject:
    """A simulated object: shell mass and fluid (g), true friction, force limit, grasp type.

    ``crush_force_n``: the largest normal force any fingertip may apply before the object fails,
    by breaking ("crush") or popping out of the pinch ("squeeze-out", thin objects such as spoons).
    ``drop_mm``: how far it may slide through the fingers before it is lost.
    """

    name: str
    mass_g: float
    friction: float
    grasp_type: GraspType
    crush_force_n: float = math.inf
    failure_mode: str = "crush"
    fluid_g: float = 0.0
    kinetic_ratio: float = 0.8
    drop_mm: float = 20.0
    slosh_hz: float = 2.5
    slosh_fraction: float = 0.25
    material: str = "plastic"
    category: str = ""  # the COCO category a detector would report (fragility table key)

    def __post_init__(self) -> None:
        for attr in ("mass_g", "friction", "drop_mm"):
            v = getattr(self, attr)
            if not (math.isfinite(v) and v > 0):
                raise HardwareError(
                    f"SimObject '{self.name}': {attr} must be finite and > 0, got {v!r}"
                )
        if not (self.fluid_g >= 0 and math.isfinite(self.fluid_g)):
            raise HardwareError(
                f"SimObject '{self.name}': fluid_g must be finite and >= 0, got {self.fluid_g!r}"
            )
        if not self.crush_force_n > 0:
            raise HardwareError(
                f"SimObject '{self.name}': crush_force_n must be > 0, got {self.crush_force_n!r}"
            )
        if not 0 < self.kinetic_ratio <= 1:
            raise HardwareError(f"SimObject '{self.name}': kinetic_ratio must be in (0, 1]")
        if self.failure_mode not in ("crush", "squeeze-out"):
            raise HardwareError(
                f"SimObject '{self.name}': failure_mode must be 'crush' or 'squeeze-out'"
            )
        object.__setattr__(self, "grasp_type", GraspType(self.grasp_type))

    @property
    def total_g(self) -> float:
        return self.mass_g + self.fluid_g


def _object(
    name: str,
    mass_g: float,
    friction: float,
    grasp_type: GraspType,
    material: str,
    category: str,
    **kw,
) -> SimObject:
    """A SimObject whose failure force and mode are the fragility table's median for its
    (material, category): the planner's table and the simulated world share one fact."""
    fr = default_fragility().lookup(material, category)
    return SimObject(
        name,
        mass_g,
        friction,
        grasp_type,
        fr.median_n,
        fr.mode,
        material=material,
        category=category,
        **kw,
    )


# The paper's four objects of Fig. 13 (512 g water bottle, 188 g wine glass, 3 g plastic spoon,
# 48 g metal spoon) and others of the FPV set. Friction values are plausible for a rubber
# fingertip pad, not measurements (docs/control.md); failure forces come from the fragility table
# (visgrasp/data/fragility.toml, sources in docs/physics.md).
OBJECTS: dict[str, SimObject] = {
    o.name: o
    for o in (
        _object("water bottle", 22.0, 0.45, GraspType.CYLINDER, "plastic", "bottle", fluid_g=490.0),
        _object("wine glass", 188.0, 0.35, GraspType.CYLINDER, "glass", "wine glass"),
        _object("plastic spoon", 3.0, 0.40, GraspType.TIP, "plastic", "spoon", drop_mm=8.0),
        _object("metal spoon", 48.0, 0.35, GraspType.TIP, "metal", "spoon", drop_mm=8.0),
        _object("plastic fork", 4.0, 0.40, GraspType.TIP, "plastic", "fork", drop_mm=8.0),
        _object("wood spoon", 25.0, 0.45, GraspType.TIP, "wood", "spoon", drop_mm=8.0),
        _object("ceramic cup", 300.0, 0.35, GraspType.CYLINDER, "ceramic", "cup"),
        _object("metal cup", 140.0, 0.35, GraspType.CYLINDER, "metal", "cup", fluid_g=150.0),
        _object("plastic cup", 10.0, 0.40, GraspType.CYLINDER, "plastic", "cup", fluid_g=180.0),
        _object("glass cup", 250.0, 0.30, GraspType.CYLINDER, "glass", "cup", fluid_g=200.0),
        _object("apple", 182.0, 0.50, GraspType.SPHERICAL, "wood", "apple"),
        _object("cell phone", 190.0, 0.35, GraspType.TRIPOD, "plastic", "cell phone"),
    )
}


@dataclass
class LiftProfile:
    """The arm's lift once the controller cues LIFT: half-sine acceleration, then at rest."""

    peak_accel_mps2: float = 2.0
    duration_s: float = 0.6
    support_release_s: float = 0.25  # the table's support fades out over this time (load transfer)

    def accel(self, t: float) -> float:
        if t < 0 or t > self.duration_s:
            return 0.0
        return self.peak_accel_mps2 * math.sin(2 * math.pi * t / self.duration_s)

    def support(self, t: float) -> float:
        if t < 0:
            return 1.0
        return max(0.0, 1.0 - t / self.support_release_s)


def lift_load_n(
    obj: SimObject, lift: LiftProfile, t_s: float, mass_kg: float | None = None
) -> float:
    """The load the grasp must hold t_s after the lift starts: M (g + a(t)) plus the fluid's slosh,
    less what the table still carries."""
    m = obj.total_g / 1000.0 if mass_kg is None else mass_kg
    slosh = 0.0
    if obj.fluid_g > 0:
        slosh = (
            (obj.fluid_g / 1000.0)
            * G_MPS2
            * obj.slosh_fraction
            * math.sin(2 * math.pi * obj.slosh_hz * t_s)
            * math.exp(-t_s / 0.8)
        )
    return max(0.0, m * (G_MPS2 + lift.accel(t_s)) + slosh) * (1.0 - lift.support(t_s))


def required_squeeze_n(
    obj: SimObject, lift: LiftProfile, horizon_s: float = 3.0, step_s: float = 0.001
) -> float:
    """The least thumb (squeeze) force that holds the object through the whole lift without
    slipping: the largest load over 2 mu (static friction at the thumb and at the opposed pads)."""
    n = int(horizon_s / step_s) + 1
    peak = max(lift_load_n(obj, lift, i * step_s) for i in range(n))
    return peak / (2.0 * obj.friction)


@dataclass
class SensorNoise:
    sea_force_n: float = 0.02
    sea_torque_nmm: float = 0.8
    fsr_n: float = 0.03
    accel_mps2: float = 0.03
    slip_drop: float = 0.35  # fractional dip of contact force at full slip speed
    slip_speed_ref_mps: float = 0.03
    fsr_vibration_n: float = 0.25  # FSR vibration amplitude at full slip speed


@dataclass
class WorldStatus:
    """Ground truth of a simulated grasp (never visible to the controller)."""

    outcome: str = "resting"  # resting | held | slipping | dropped | crushed | squeezed-out
    lifted: bool = False
    max_normal_n: float = 0.0
    max_slip_mm: float = 0.0
    slip_mm: float = 0.0
    max_load_n: float = 0.0

    @property
    def success(self) -> bool:
        return self.lifted and self.outcome in ("held", "slipping")


@dataclass
class GloveWorld:
    """SEAs + object + arm; `apply(command)` then `step(dt)`; `sense()` gives a GloveState."""

    obj: SimObject | None
    caps: Capabilities = field(default_factory=default_capabilities)
    seed: int = 0
    sea_tau_s: float = 0.015
    lift: LiftProfile = field(default_factory=LiftProfile)
    noise: SensorNoise = field(default_factory=SensorNoise)
    lever_mm: float = THUMB_LEVER_MM

    def __post_init__(self) -> None:
        n = self.caps.n_actuators
        self.rng = np.random.default_rng(self.seed)
        self.t = 0.0
        # Plain lists: scalar numpy arithmetic would cost more than the physics itself.
        self.effort = [0.0] * n
        self.target_effort = [0.0] * n
        self.joint = [0.0] * n
        self.target_joint = [0.0] * n
        self.mode = CommandMode.RELEASE
        self.phase = Phase.IDLE
        self.ack_seq = 0
        self.stuck: set[int] = set()
        self.placed = False
        self.status = WorldStatus()
        self.lift_t0: float | None = None
        self.v_rel = 0.0  # object sliding down through the fingers, m/s
        self.hand_accel = 0.0
        self.normals = dict.fromkeys(FINGERS, 0.0)
        self._vib_phase = float(self.rng.uniform(0, 2 * math.pi))
        self._idx = {f: None for f in FINGERS}
        self._thumb_torque = None
        for i, a in enumerate(self.caps.actuators):
            if a.finger is None:
                continue
            if a.kind is ActuatorKind.TORQUE and a.finger == "thumb":
                self._thumb_torque = i
            elif a.kind is ActuatorKind.FORCE:
                self._idx[a.finger] = i
        self.contact = CONTACT_FINGERS[self.obj.grasp_type] if self.obj is not None else ()

    # -- commands -------------------------------------------------------------------------
    def apply(self, command: Command) -> None:
        """Take a command; the device side must have refused out-of-limit values already."""
        self.mode = command.mode
        self.phase = command.phase
        self.ack_seq = command.seq
        n = self.caps.n_actuators
        if command.mode is CommandMode.EFFORT:
            self.target_effort = [float(v) for v in command.targets]
        else:
            self.target_effort = [0.0] * n
            if command.mode is CommandMode.POSITION:
                self.target_joint = [float(v) for v in command.targets]
            else:
                self.target_joint = [0.0] * n
        if command.phase is Phase.LIFT and self.lift_t0 is None and self.obj is not None:
            self.lift_t0 = self.t
            self.status.lifted = True
        if command.phase in (Phase.RELEASE, Phase.DONE) and self.lift_t0 is not None:
            self.placed = True  # the arm has set the object down: the table carries it again

    def release_all(self) -> None:
        """The safe state: every effort target zero, joints free."""
        self.mode = CommandMode.RELEASE
        self.target_effort = [0.0] * self.caps.n_actuators

    # -- physics --------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """Advance by dt seconds (sub-stepped at 1 ms at most)."""
        if not (dt >= 0 and math.isfinite(dt)):
            raise HardwareError(f"simulation step must be finite and >= 0, got {dt!r}")
        while dt > 1e-12:
            h = min(dt, 0.001)
            self._substep(h)
            dt -= h

    def _substep(self, h: float) -> None:
        self.t += h
        k = 1.0 - math.exp(-h / self.sea_tau_s)
        kj = min(1.0, h / 0.05)
        pos = self.mode is CommandMode.POSITION
        eff, tgt, joint = self.effort, self.target_effort, self.joint
        for i, spec in enumerate(self.caps.actuators):
            if i in self.stuck:
                continue
            d = (tgt[i] - eff[i]) * k
            lim = spec.max_rate * h
            eff[i] += lim if d > lim else (-lim if d < -lim else d)
            goal = self.target_joint[i] if pos else (45.0 if tgt[i] > 0.05 else 0.0)
            joint[i] += (min(max(goal, spec.min_deg), spec.max_deg) - joint[i]) * kj
        self._object(h)

    def _finger_effort(self, finger: str) -> float:
        i = self._idx.get(finger)
        return max(0.0, float(self.effort[i])) if i is not None else 0.0

    def _object(self, h: float) -> None:
        st = self.status
        if self.obj is None or self.placed or st.outcome in ("dropped", "crushed", "squeezed-out"):
            self.normals = dict.fromkeys(FINGERS, 0.0)
            self.hand_accel = (
                self.lift.accel(self.t - self.lift_t0) if self.lift_t0 is not None else 0.0
            )
            return
        obj = self.obj
        # Thumb: the rotary joint's torque and the flexion SEA act in series on the thumb pad.
        thumb_sources = []
        if self._thumb_torque is not None:
            thumb_sources.append(max(0.0, float(self.effort[self._thumb_torque])) / self.lever_mm)
        if self._idx["thumb"] is not None:
            thumb_sources.append(self._finger_effort("thumb"))
        thumb_n = min(thumb_sources) if thumb_sources else 0.0
        opposed = {f: self._finger_effort(f) for f in self.contact if f != "thumb"}
        opposed_sum = sum(opposed.values())
        squeeze = min(thumb_n, opposed_sum)  # the weaker side sets the squeeze
        scale = squeeze / opposed_sum if opposed_sum > 1e-9 else 0.0
        normals = dict.fromkeys(FINGERS, 0.0)
        normals["thumb"] = squeeze
        for f, v in opposed.items():
            normals[f] = v * scale
        self.normals = normals
        worst = max(normals.values())
        st.max_normal_n = max(st.max_normal_n, worst)
        if worst > obj.crush_force_n:
            st.outcome = "crushed" if obj.failure_mode == "crush" else "squeezed-out"
            self.normals = dict.fromkeys(FINGERS, 0.0)
            self.v_rel = 0.0
            return
        m = obj.total_g / 1000.0
        if self.lift_t0 is None:
            self.hand_accel = 0.0
            return
        tl = self.t - self.lift_t0
        self.hand_accel = self.lift.accel(tl)
        load = lift_load_n(obj, self.lift, tl, m)
        st.max_load_n = max(st.max_load_n, load)
        static_cap = obj.friction * 2.0 * squeeze  # Eq. 22: mu * (thumb + opposed) normal forces
        kinetic_cap = obj.kinetic_ratio * static_cap
        if self.v_rel <= 0.0 and load <= static_cap:
            self.v_rel = 0.0
        else:
            self.v_rel = max(0.0, self.v_rel + (load - kinetic_cap) / m * h)
        st.slip_mm += self.v_rel * h * 1000.0
        st.max_slip_mm = max(st.max_slip_mm, st.slip_mm)
        if st.slip_mm > obj.drop_mm:
            st.outcome = "dropped"
            self.normals = dict.fromkeys(FINGERS, 0.0)
            self.v_rel = 0.0
            return
        st.outcome = "slipping" if self.v_rel > 0 else "held"

    # -- sensing --------------------------------------------------------------------------
    def sense(self, faults: Fault = Fault.NONE) -> GloveState:
        nz = self.noise
        rng = self.rng
        slip = min(1.0, self.v_rel / nz.slip_speed_ref_mps) if nz.slip_speed_ref_mps > 0 else 0.0
        in_hand = self.obj is not None and self.status.outcome in ("resting", "held", "slipping")
        n, nf = self.caps.n_actuators, len(self.caps.fsr_fingers)
        z = rng.standard_normal(
            n + nf + 3
        ).tolist()  # one draw per sample: same stream, less overhead
        efforts = []
        for i, spec in enumerate(self.caps.actuators):
            e = float(self.effort[i])
            if spec.finger is not None and self.obj is not None:
                if not in_hand or spec.finger not in self.contact:
                    e = 0.0  # nothing to push against: the spring stays uncompressed
                elif slip > 0:
                    e *= 1.0 - nz.slip_drop * slip
            sigma = nz.sea_force_n if spec.kind is ActuatorKind.FORCE else nz.sea_torque_nmm
            efforts.append(e + sigma * z[i])
        fsr = []
        vib = 2 * math.pi * 80.0 * self.t + self._vib_phase
        for j, f in enumerate(self.caps.fsr_fingers):
            normal = self.normals.get(f, 0.0)
            v = normal * (1.0 - nz.slip_drop * slip)
            if normal > 0:  # stick-slip vibration is felt only where the pad touches the object
                v += nz.fsr_vibration_n * slip * math.sin(vib + 1.3 * j)
            fsr.append(max(0.0, v + nz.fsr_n * z[n + j]))
        az = G_MPS2 + self.hand_accel + nz.accel_mps2 * z[n + nf + 2]
        return GloveState(
            timestamp_s=self.t,
            efforts=tuple(efforts),
            joint_deg=tuple(self.joint),
            fsr_n=tuple(fsr),
            accel_mps2=(nz.accel_mps2 * z[n + nf], nz.accel_mps2 * z[n + nf + 1], az),
            gyro_dps=(0.0, 0.0, 0.0),
            faults=faults,
            ack_seq=self.ack_seq,
        )


def perturbed(obj: SimObject, **changes) -> SimObject:
    """A copy of `obj` with some fields changed (for trials over object variants)."""
    return replace(obj, **changes)
