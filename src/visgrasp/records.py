"""Pydantic records exchanged between the stages: the only shared vocabulary of visgrasp.

Every stage takes records (and the image) and returns a record; every record round-trips through
JSON. Lengths are in centimetres (suffix ``_cm``), forces in newtons, torques in N*mm, masses in
grams, angles in degrees unless a field name says otherwise.
"""

from __future__ import annotations

import functools
import math
import typing
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

from .errors import ImuError, from_validation
from .vocabulary import FINGERS, GraspType
from .vocabulary import MATERIALS as MATERIALS  # re-exported: records speak the shared names

SCHEMA_VERSION = "1"


def _finite(v: float) -> float:
    if not math.isfinite(v):
        raise ValueError(f"value must be finite, got {v!r}")
    return v


Finite = Annotated[float, AfterValidator(_finite)]
NonNeg = Annotated[float, Field(ge=0.0), AfterValidator(_finite)]
Vec2 = tuple[Finite, Finite]
Vec3 = tuple[Finite, Finite, Finite]
BBox = tuple[Finite, Finite, Finite, Finite]


def _leaf_types(ann) -> set:
    args = typing.get_args(ann)
    if not args:
        return {ann}
    out: set = set()
    for a in args:
        out |= _leaf_types(a)
    return out


def _holds_bool(value) -> bool:
    if isinstance(value, bool):
        return True
    if isinstance(value, (list, tuple)):
        return any(_holds_bool(v) for v in value)
    if isinstance(value, dict):
        return any(_holds_bool(v) for v in value.values())
    return False


@functools.cache
def _numbers_only(model: type[BaseModel], name: str) -> bool:
    """True when field ``name`` of ``model`` admits no bool (and is no nested model)."""
    field = model.model_fields.get(name)
    if field is None:
        return False
    leaves = _leaf_types(field.annotation)
    if bool in leaves or typing.Any in leaves:
        return False
    return not any(isinstance(t, type) and issubclass(t, BaseModel) for t in leaves)


def reject_booleans(model: type[BaseModel], name: str, value):
    """Before-validation of one field: a JSON/TOML ``true`` where a number is meant is an error.

    Pydantic reads ``True`` as 1 (and 1.0), so ``{"roll_deg": true}`` would mean one degree.
    Fields whose type admits ``bool`` are left alone; nested models check their own fields.
    """
    if _numbers_only(model, name) and _holds_bool(value):
        raise ValueError("expected a number, got a boolean")
    return value


class Record(BaseModel):
    """Base of all records: frozen, strict about unknown fields, finite numbers, JSON round-trip."""

    model_config = ConfigDict(
        frozen=True, extra="forbid", arbitrary_types_allowed=False, allow_inf_nan=False
    )

    @field_validator("*", mode="before")
    @classmethod
    def _no_booleans(cls, value, info):
        return reject_booleans(cls, info.field_name, value)

    def to_json(self, indent: int | None = 2) -> str:
        return self.model_dump_json(indent=indent)

    @classmethod
    def from_json(cls, text: str | bytes):
        return cls.model_validate_json(text)


# --------------------------------------------------------------------------------------------
# Masks


class MaskRLE(Record):
    """A binary mask as COCO-style uncompressed run-length encoding (column-major, starts with 0s)."""

    height: int = Field(gt=0)
    width: int = Field(gt=0)
    counts: list[int]

    @model_validator(mode="after")
    def _check(self) -> MaskRLE:
        if any(c < 0 for c in self.counts):
            raise ValueError("RLE counts must be non-negative")
        if sum(self.counts) != self.height * self.width:
            raise ValueError(
                f"RLE counts sum to {sum(self.counts)}, expected height*width = "
                f"{self.height * self.width}"
            )
        return self

    @classmethod
    def encode(cls, mask: np.ndarray) -> MaskRLE:
        m = np.asarray(mask)
        if m.ndim != 2:
            raise ValueError(f"mask must be 2-D (H, W), got shape {m.shape}")
        flat = (m.astype(bool)).flatten(order="F")
        if flat.size == 0:
            raise ValueError("mask is empty")
        change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
        bounds = np.concatenate([[0], change, [flat.size]])
        runs = np.diff(bounds).tolist()
        if flat[0]:
            runs = [0, *runs]
        return cls(height=m.shape[0], width=m.shape[1], counts=[int(r) for r in runs])

    def decode(self) -> np.ndarray:
        flat = np.zeros(self.height * self.width, dtype=bool)
        pos, val = 0, False
        for c in self.counts:
            if val:
                flat[pos : pos + c] = True
            pos += c
            val = not val
        return flat.reshape((self.height, self.width), order="F")

    def area(self) -> int:
        return int(sum(self.counts[1::2]))


# --------------------------------------------------------------------------------------------
# Inputs


class ImuReading(Record):
    """One orientation sample of the glove's IMU (the paper: MPU-9250 with EKF fusion).

    The orientation is the rotation from the glove frame (ECS) to the world frame (WCS, z up),
    given either as roll/pitch/yaw (intrinsic Z-Y-X, degrees) or as a unit quaternion (w, x, y, z).
    With every angle zero the glove frame coincides with the world frame. The ``accel_mps2`` and
    ``gyro_dps`` samples are optional raw readings kept for logging.

    A reading must state its orientation (``{}`` is an ImuError, not a level glove; a level glove
    is ``roll_deg = 0``). Given a quaternion, the angles are filled in from it; given both, they
    must agree within 1 degree (a saved reading carries both). Booleans, NaN/inf and absurd
    integers are refused by name.
    """

    roll_deg: Finite = 0.0
    pitch_deg: Finite = 0.0
    yaw_deg: Finite = 0.0
    quaternion_wxyz: tuple[Finite, Finite, Finite, Finite] | None = None
    accel_mps2: Vec3 | None = None
    gyro_dps: Vec3 | None = None
    timestamp_s: Finite | None = None

    @model_validator(mode="before")
    @classmethod
    def _check_input(cls, data):
        # Raise our own error type with the field name so callers see a clear message.
        if not isinstance(data, dict):
            return data  # pydantic names the type error
        for key, val in data.items():
            vals = val if isinstance(val, (list, tuple)) else [val]
            for v in vals:
                if isinstance(v, bool):
                    raise ImuError(f"IMU field '{key}' must be a number, got a boolean: {val!r}")
                if isinstance(v, int) and abs(v) > (10**12 if key == "timestamp_s" else 10**6):
                    shown = (
                        f"an integer of about {int(v.bit_length() * 0.30103) + 1} digits"
                        if abs(v) > 10**30
                        else v
                    )
                    raise ImuError(f"IMU field '{key}' is out of range: {shown}")
                if isinstance(v, float) and not math.isfinite(v):
                    raise ImuError(f"IMU field '{key}' is not finite: {val!r}")
        if any(k not in cls.model_fields for k in data):
            return data  # pydantic names the unknown field first
        angles = [k for k in ("roll_deg", "pitch_deg", "yaw_deg") if data.get(k) is not None]
        if not angles and data.get("quaternion_wxyz") is None:
            raise ImuError(
                "IMU reading has no orientation: give roll_deg/pitch_deg/yaw_deg or quaternion_wxyz "
                "(a level glove is roll_deg = 0)"
            )
        return data

    @model_validator(mode="after")
    def _check_ranges(self) -> ImuReading:
        for name in ("roll_deg", "pitch_deg", "yaw_deg"):
            v = getattr(self, name)
            if abs(v) > 360.0:
                raise ImuError(f"IMU field '{name}' = {v} is outside [-360, 360] degrees")
        if self.quaternion_wxyz is not None:
            n = math.sqrt(sum(q * q for q in self.quaternion_wxyz))
            if not 0.9 < n < 1.1:
                raise ImuError(f"IMU quaternion has norm {n:.3f}; expected a unit quaternion")
            given = sorted({"roll_deg", "pitch_deg", "yaw_deg"} & self.model_fields_set)
            r_q = self.rotation_world_from_glove()
            if given:
                # both forms: they must describe the same orientation (a saved reading carries
                # both); otherwise which one the glove is in cannot be told
                euler = ImuReading(
                    roll_deg=self.roll_deg, pitch_deg=self.pitch_deg, yaw_deg=self.yaw_deg
                )
                cos = (np.trace(euler.rotation_world_from_glove().T @ r_q) - 1.0) / 2.0
                diff_deg = math.degrees(math.acos(max(-1.0, min(1.0, cos))))
                if diff_deg > 1.0:
                    raise ImuError(
                        f"IMU reading gives both Euler angles ({', '.join(given)}) and quaternion_wxyz, "
                        f"{diff_deg:.1f} deg apart; give one orientation"
                    )
            else:  # the angles of the quaternion, so that both fields describe the reading
                roll, pitch, yaw = _euler_zyx_deg(r_q)
                object.__setattr__(self, "roll_deg", roll)
                object.__setattr__(self, "pitch_deg", pitch)
                object.__setattr__(self, "yaw_deg", yaw)
        return self

    @classmethod
    def from_file(cls, path) -> ImuReading:
        """Read a reading from a JSON file; errors name the file and the field."""
        from pathlib import Path

        p = Path(path)
        if not p.is_file():
            raise ImuError(f"IMU file not found: {p}")
        try:
            return cls.parse_input(p.read_text(encoding="utf-8"), f"IMU file {p}", json_text=True)
        except UnicodeDecodeError:
            raise ImuError(f"IMU file {p} is not UTF-8 text") from None

    @classmethod
    def parse_input(cls, data, origin: str, json_text: bool = False) -> ImuReading:
        """Validate a mapping (or JSON text) into a reading; every error is an ImuError naming ``origin``."""
        from pydantic import ValidationError

        if isinstance(data, ImuReading):
            return data
        try:
            return cls.model_validate_json(data) if json_text else cls.model_validate(data)
        except ValidationError as exc:
            raise from_validation(exc, origin, ImuError) from None
        except ImuError as exc:
            raise ImuError(f"{origin}: {exc}") from None

    def rotation_world_from_glove(self) -> np.ndarray:
        """3x3 rotation matrix wR_e of Eq. 22 (glove frame -> world frame)."""
        if self.quaternion_wxyz is not None:
            w, x, y, z = np.asarray(self.quaternion_wxyz, dtype=float)
            n = math.sqrt(w * w + x * x + y * y + z * z)
            w, x, y, z = w / n, x / n, y / n, z / n
            return np.array(
                [
                    [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
                ]
            )
        r, p, y = (math.radians(a) for a in (self.roll_deg, self.pitch_deg, self.yaw_deg))
        cr, sr, cp, sp, cy, sy = (
            math.cos(r),
            math.sin(r),
            math.cos(p),
            math.sin(p),
            math.cos(y),
            math.sin(y),
        )
        rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        return rz @ ry @ rx


def _euler_zyx_deg(r: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (intrinsic Z-Y-X, degrees) of a rotation matrix, as ImuReading uses them."""
    pitch = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
    roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
    yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


class ImuSample(Record):
    """One raw 9-DoF sample of the glove's IMU (MPU-9250): accelerometer m/s^2 (specific force,
    +g up at rest), gyroscope rad/s, optional magnetometer uT, all in the glove frame."""

    timestamp_s: Finite
    accel_mps2: Vec3
    gyro_rps: Vec3
    mag_ut: Vec3 | None = None


class ImuWindow(Record):
    """A short raw stream (strictly increasing timestamps) to fuse into one orientation."""

    samples: list[ImuSample] = Field(min_length=2)

    @model_validator(mode="before")
    @classmethod
    def _finite(cls, data):
        if isinstance(data, dict) and isinstance(data.get("samples"), list):
            for i, smp in enumerate(data["samples"]):
                if not isinstance(smp, dict):
                    continue
                for key, val in smp.items():
                    vals = val if isinstance(val, (list, tuple)) else [val]
                    for v in vals:
                        if isinstance(v, (int, float)) and not math.isfinite(float(v)):
                            raise ImuError(
                                f"IMU window field 'samples[{i}].{key}' is not finite: {val!r}"
                            )
        return data

    @model_validator(mode="after")
    def _increasing(self) -> ImuWindow:
        for i in range(1, len(self.samples)):
            if not self.samples[i].timestamp_s > self.samples[i - 1].timestamp_s:
                raise ValueError(
                    f"samples[{i}].timestamp_s must be later than the sample before it"
                )
        return self

    @classmethod
    def parse(cls, data) -> ImuWindow:
        """Validate a dict/JSON text; errors are one-line ImuError naming the field."""
        from pydantic import ValidationError

        try:
            return (
                cls.model_validate_json(data)
                if isinstance(data, (str, bytes))
                else cls.model_validate(data)
            )
        except ValidationError as exc:
            raise from_validation(exc, "IMU window", ImuError) from None


class ImuCalibration(Record):
    """Calibration of the glove's IMU (the JSON file format): gyro bias (rad/s), accelerometer
    bias (m/s^2), magnetometer hard iron (uT) and soft iron (3x3, calibrated = soft @ (raw - hard))."""

    gyro_bias_rps: Vec3 = (0.0, 0.0, 0.0)
    accel_bias_mps2: Vec3 = (0.0, 0.0, 0.0)
    mag_hard_iron_ut: Vec3 = (0.0, 0.0, 0.0)
    mag_soft_iron: tuple[Vec3, Vec3, Vec3] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    field_ut: Annotated[float, Field(gt=0)] | None = None

    @field_validator("mag_soft_iron")
    @classmethod
    def _invertible(cls, v):
        if abs(float(np.linalg.det(np.asarray(v, dtype=float)))) < 1e-9:
            raise ValueError("mag_soft_iron must be an invertible 3x3 matrix")
        return v

    @classmethod
    def from_file(cls, path) -> ImuCalibration:
        from pathlib import Path

        from pydantic import ValidationError

        p = Path(path)
        if not p.is_file():
            raise ImuError(f"IMU calibration file not found: {p}")
        try:
            return cls.model_validate_json(p.read_text(encoding="utf-8"))
        except ValidationError as exc:
            raise from_validation(exc, f"IMU calibration file {p}", ImuError) from None
        except UnicodeDecodeError:
            raise ImuError(f"IMU calibration file {p} is not UTF-8 text") from None


# --------------------------------------------------------------------------------------------
# Stage outputs


class Detection(Record):
    """One detected object: category (COCO name), box in pixels (x0, y0, x1, y1), score."""

    category: str = Field(min_length=1)
    bbox_xyxy: BBox
    score: Annotated[float, Field(ge=0.0, le=1.0)] = 1.0
    mask: MaskRLE | None = None
    source: str = "detector"

    @field_validator("bbox_xyxy")
    @classmethod
    def _ordered(cls, b: tuple[float, float, float, float]):
        if not (b[2] > b[0] and b[3] > b[1]):
            raise ValueError(f"bbox_xyxy must have x1 > x0 and y1 > y0, got {b}")
        return b

    @property
    def center(self) -> tuple[float, float]:
        x0, y0, x1, y1 = self.bbox_xyxy
        return ((x0 + x1) / 2.0, (y0 + y1) / 2.0)


class MarkerPose(Record):
    """Pose of the glove's ArUco marker in the camera frame (OpenCV convention, cm).

    ``alternative_*`` hold the second solution of the planar (IPPE) ambiguity; ``ambiguity_ratio``
    is reprojection error of the chosen pose over that of the other (near 1: ambiguous).
    """

    marker_id: int
    dictionary: str
    side_cm: Annotated[float, Field(gt=0)]
    corners_px: tuple[Vec2, Vec2, Vec2, Vec2]
    center_px: Vec2
    rvec: Vec3
    tvec_cm: Vec3
    reprojection_error_px: NonNeg
    tilt_deg: NonNeg
    alternative_rvec: Vec3 | None = None
    alternative_tvec_cm: Vec3 | None = None
    alternative_reprojection_error_px: NonNeg | None = None
    ambiguous: bool = False
    pose_choice: str = "lowest-reprojection"
    # world up (unit, camera frame) implied by this pose and the glove IMU ("imu"), by the marker
    # normal's elevation alone with level glasses ("imu-normal"), or assumed from the config ("config")
    world_up_cam: Vec3 | None = None
    alternative_world_up_cam: Vec3 | None = None
    world_up_source: Literal["imu", "imu-normal", "config"] = "config"

    def rotation(self) -> np.ndarray:
        import cv2

        rmat, _ = cv2.Rodrigues(np.asarray(self.rvec, dtype=np.float64))
        return rmat


class TargetSelection(Record):
    """Result of Eq. 4-5: which detection is the grasp target and the distance of each candidate."""

    index: int = Field(ge=0)
    target: Detection
    distances: list[Finite]
    w0: Finite
    w1: Finite
    handedness: Literal["right", "left"]


class ObjectSize(Record):
    """Width and height of the target, cm, with 1-sigma uncertainty.

    With a world fit (``model`` "upright", "round" or "lying") these are the object's own
    dimensions: its widest extent across its axis x its extent along it (Table 3's actual size);
    otherwise (``model`` None) its extent in the marker plane (Eq. 6-9). ``notes`` say what the
    sizing assumed.
    """

    width_cm: Annotated[float, Field(gt=0)]
    height_cm: Annotated[float, Field(gt=0)]
    width_std_cm: NonNeg = 0.0
    height_std_cm: NonNeg = 0.0
    method: Literal["bbox", "mask", "given"] = "bbox"
    depth_cm: Annotated[float, Field(gt=0)] | None = None
    corners_marker_cm: list[Vec3] = Field(default_factory=list)
    model: Literal["upright", "round", "lying"] | None = None
    world_up_cam: Vec3 | None = None  # world up (camera frame) the world fit used
    notes: list[str] = Field(default_factory=list)

    @property
    def area_cm2(self) -> float:
        return self.width_cm * self.height_cm


class MaterialEstimate(Record):
    """Surface material of the target: label, class probabilities, and where the label came from."""

    label: str
    probabilities: dict[str, Annotated[float, Field(ge=0.0, le=1.0)]] = Field(default_factory=dict)
    source: Literal["classifier", "given", "conservative"] = "classifier"
    confidence: Annotated[float, Field(ge=0.0, le=1.0)] = 1.0
    mask: MaskRLE | None = None
    # The CAM/CRF material map, one image-sized mask per class (empty unless a map was computed).
    region_masks: dict[str, MaskRLE] = Field(default_factory=dict)


class WeightEstimate(Record):
    """Estimated mass of the target, with bounds and the rule that produced it (Sec. 6)."""

    grams: Annotated[float, Field(gt=0)]
    lower_g: Annotated[float, Field(gt=0)]
    upper_g: Annotated[float, Field(gt=0)]
    rule: str
    planning_g: Annotated[float, Field(gt=0)] | None = (
        None  # mass the force plan uses (None: grams)
    )
    density_g_cm3: Annotated[float, Field(gt=0)] | None = None
    shell_volume_cm3: NonNeg | None = None
    fluid_volume_cm3: NonNeg | None = None
    assumptions: list[str] = Field(default_factory=list)

    @model_validator(mode="after")
    def _bounds(self) -> WeightEstimate:
        if not (self.lower_g <= self.grams <= self.upper_g):
            raise ValueError(
                f"weight bounds must satisfy lower <= grams <= upper, got "
                f"{self.lower_g} <= {self.grams} <= {self.upper_g}"
            )
        if self.planning_g is not None and not (self.lower_g <= self.planning_g <= self.upper_g):
            raise ValueError(
                f"planning_g {self.planning_g} is outside the bounds [{self.lower_g}, {self.upper_g}]"
            )
        return self

    @property
    def plan_g(self) -> float:
        """The mass a force plan should use."""
        return self.planning_g if self.planning_g is not None else self.grams


class Occlusion(Record):
    """Whether the target is hidden in part by another detection or cut by the image border
    (MetaGraspNetV2's occlusion-aware targets): its size and weight are then unreliable.

    ``overlap_fraction`` is the share of the target's mask (or box) that other detections' masks
    (or boxes) cover; ``occluders`` their indices in the detections; ``cut_sides`` the image
    borders the target's box touches.
    """

    occluded: bool
    overlap_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    occluders: list[int] = Field(default_factory=list)
    cut_sides: list[Literal["left", "top", "right", "bottom"]] = Field(default_factory=list)
    method: Literal["mask", "box"] = "box"


class GraspPlan(Record):
    """Initial grasp for the slip controller: fingertip normal forces (N) and thumb torque (N*mm).

    ``finger_forces_n`` holds one entry per finger of :data:`FINGERS`; fingers not in contact get
    0. ``required_total_normal_n`` is what friction equilibrium asks for before any cap.
    """

    grasp_type: GraspType
    finger_forces_n: dict[str, NonNeg]
    thumb_torque_nmm: NonNeg
    friction_coefficient: Annotated[float, Field(gt=0)]
    mass_g: Annotated[float, Field(gt=0)]
    material: str
    safety_factor: Annotated[float, Field(ge=1.0)]
    required_total_normal_n: NonNeg
    force_cap_n: Annotated[float, Field(gt=0)]
    capped: bool = False
    contact_fingers: list[str]
    gravity_in_glove: Vec3 | None = None
    target_occluded: bool = False  # planned for the weight's upper bound: the size was unreliable
    # Eq. 22 as a linear program: False when no force within the caps holds the object (past the
    # cap, or an orientation the grasp cannot hold); the forces are then the capped best effort.
    feasible: bool = True
    infeasible_reason: str | None = None
    # Planning under uncertainty (physics/uncertainty.py): quantiles of the largest contact force the
    # object needs ("q05", "q50", "q95", ...), the quantile planned at, the crush-force quantile
    # that caps it, and the predicted probability that the planned force holds without failure.
    planning: Literal["safety-factor", "quantile"] = "safety-factor"
    force_quantile: Annotated[float, Field(gt=0.0, lt=1.0)] | None = None
    required_force_quantiles_n: dict[str, NonNeg] = Field(default_factory=dict)
    crush_quantile_n: Annotated[float, Field(gt=0)] | None = None
    p_hold: Annotated[float, Field(ge=0.0, le=1.0)] | None = None
    planning_note: str | None = None  # e.g. required and failure forces overlap

    @field_validator("finger_forces_n")
    @classmethod
    def _fingers(cls, v: dict[str, float]):
        unknown = set(v) - set(FINGERS)
        if unknown:
            raise ValueError(f"unknown finger name(s) {sorted(unknown)}; expected {FINGERS}")
        return {f: float(v.get(f, 0.0)) for f in FINGERS}

    @model_validator(mode="after")
    def _within_cap(self) -> GraspPlan:
        worst = max(self.finger_forces_n.values())
        if worst > self.force_cap_n + 1e-9:
            raise ValueError(
                f"finger force {worst:.3f} N exceeds the plan's cap {self.force_cap_n} N"
            )
        return self


class GraspResult(Record):
    """Everything one `Pipeline.run` produced: each stage's record, timings, warnings."""

    schema_version: str = SCHEMA_VERSION
    image_size: tuple[int, int]  # (width, height)
    imu: ImuReading | None = None
    detections: list[Detection] = Field(default_factory=list)
    marker: MarkerPose | None = None
    selection: TargetSelection | None = None
    target: Detection | None = None
    size: ObjectSize | None = None
    material: MaterialEstimate | None = None
    weight: WeightEstimate | None = None
    plan: GraspPlan | None = None
    occlusion: Occlusion | None = None
    timings_ms: dict[str, NonNeg] = Field(default_factory=dict)
    warnings: list[str] = Field(default_factory=list)


RECORD_TYPES: dict[str, type[Record]] = {
    cls.__name__: cls
    for cls in (
        ImuReading,
        ImuSample,
        ImuWindow,
        ImuCalibration,
        Detection,
        MaskRLE,
        MarkerPose,
        TargetSelection,
        ObjectSize,
        MaterialEstimate,
        WeightEstimate,
        GraspPlan,
        Occlusion,
        GraspResult,
    )
}
