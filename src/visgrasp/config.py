"""Pydantic configuration of every stage, with the paper's defaults.

A whole `PipelineConfig` loads from TOML or JSON (`PipelineConfig.load(path)`); every field has a
default, so a file need only name what it changes. Values and their sources are in docs/decisions.md.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .errors import ConfigError
from .records import MATERIALS, GraspType

# COCO categories the glove can grasp, with the grasp type each one needs.
DEFAULT_GRASP_TYPES: dict[str, GraspType] = {
    "bottle": GraspType.CYLINDER,
    "cup": GraspType.CYLINDER,
    "wine glass": GraspType.CYLINDER,
    "vase": GraspType.CYLINDER,
    "fork": GraspType.TIP,
    "knife": GraspType.TIP,
    "spoon": GraspType.TIP,
    "bowl": GraspType.TRIPOD,
    "cell phone": GraspType.TRIPOD,
    "apple": GraspType.SPHERICAL,
    "orange": GraspType.SPHERICAL,
    "sports ball": GraspType.SPHERICAL,
    "banana": GraspType.CYLINDER,
}


class _Cfg(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class CameraConfig(_Cfg):
    """Pinhole intrinsics and distortion; defaults are the paper's SVWSUN glasses at 1280x720."""

    width: int = Field(1280, gt=0)
    height: int = Field(720, gt=0)
    fx: float = Field(1184.0, gt=0)
    fy: float = Field(1249.0, gt=0)
    cx: float = 640.0
    cy: float = 360.0
    dist: list[float] = Field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0, 0.0])
    calibration_file: Path | None = None
    scale_to_image: bool = True  # rescale intrinsics when the image size differs

    @model_validator(mode="after")
    def _dist(self) -> CameraConfig:
        if len(self.dist) not in (4, 5, 8, 12, 14):
            raise ValueError(f"dist must have 4, 5, 8, 12 or 14 coefficients, got {len(self.dist)}")
        return self


class DetectorConfig(_Cfg):
    """Object detector: backend, model files, score threshold (paper 0.75) and categories kept."""

    backend: Literal["ssd-mobilenet-v2", "opencv-dnn", "given"] = "ssd-mobilenet-v2"
    model_path: Path | None = None  # a user's own frozen graph / ONNX / Darknet weights
    config_path: Path | None = None  # its .pbtxt / .cfg, where the format needs one
    labels: list[str] | None = None  # class-id -> name for a user's own model
    input_size: tuple[int, int] = (300, 300)
    swap_rb: bool = True
    score_threshold: float = Field(0.75, ge=0.0, le=1.0)
    nms_iou: float = Field(0.5, gt=0.0, le=1.0)
    categories: list[str] = Field(default_factory=lambda: sorted(DEFAULT_GRASP_TYPES))
    max_detections: int = Field(50, gt=0)


class ArucoConfig(_Cfg):
    """Glove marker and target selection (Eq. 4-5).

    w0 penalises objects on the thumb side of the marker (right of it for a right-handed glove),
    w1 objects above it (image y grows downwards); see docs/decisions.md for the sign convention.
    """

    dictionary: str = "DICT_4X4_50"
    marker_id: int | None = None  # None: accept exactly one marker of the dictionary
    side_cm: float = Field(2.0, gt=0)
    w0: float = Field(0.5, ge=0.0)
    w1: float = Field(0.5, ge=0.0)
    handedness: Literal["right", "left"] = "right"
    max_reprojection_px: float = Field(3.0, gt=0)
    min_marker_side_px: float = Field(8.0, gt=0)
    expected_tilt_deg: tuple[float, float] = (0.0, 70.0)
    corner_noise_px: float = Field(0.5, ge=0.0)  # 1-sigma, for the size uncertainty
    corner_refinement: Literal["edges", "opencv"] = "edges"  # edge-line fit, or OpenCV's subpix only
    max_target_distance_px: float | None = None  # None: any distance; else farther -> NoTarget
    # IPPE ambiguity prior: with an IMU reading, the pose whose marker normal matches the glove's
    # orientation (seen by glasses with no roll, pitched down this much) wins.
    use_orientation_prior: bool = True
    camera_pitch_down_deg: float = Field(35.0, ge=-90.0, le=90.0)
    ambiguity_error_ratio: float = Field(3.0, ge=1.0)
    ambiguity_min_error_px: float = Field(0.3, ge=0.0)
    # the prior decides only when the two poses' "up" cosines differ from the IMU's by more than this
    # more for one than the other (0.2 ~ 12 deg: well above the error of a fused IMU)
    ambiguity_prior_margin: float = Field(0.2, ge=0.0)


class SizingConfig(_Cfg):
    """How the target is measured in the marker plane."""

    method: Literal["bbox", "mask"] = "mask"
    # "fronto": the paper's Eq. 6-9, the box at the marker's depth in a plane facing the camera
    # (right for upright objects beside the hand); "marker": the box's rays meet the marker's own
    # plane (right for flat objects lying in that plane). docs/decisions.md compares them.
    # None: "fronto" for the bbox method, "marker" for the mask method (whose shape priors correct
    # for the object's depth in the marker plane).
    plane: Literal["fronto", "marker"] | None = None
    box_noise_px: float = Field(2.0, ge=0.0)  # 1-sigma of a detector's box edges
    # Model error of the mask method (silhouette vs orthographic size, shape priors), relative,
    # 1-sigma per dimension: about half its area MAPE on the FPV sets (docs/benchmarks.md).
    mask_model_rel_std: float = Field(0.04, ge=0.0)


class WeightConfig(_Cfg):
    """Sec. 6 weight rules. Densities in g/cm^3; the ceramic value is decided in docs/decisions.md."""

    densities: dict[str, float] = Field(
        default_factory=lambda: {
            "plastic": 0.92,
            "metal": 7.85,
            "glass": 2.7,
            "ceramic": 2.4,
            "wood": 0.9,
        }
    )
    fluid_density: float = Field(1.0, gt=0)
    wall_cm: float = Field(0.2, gt=0)
    cutlery_thickness_cm: float = Field(0.1, gt=0)
    cone_factor: float = Field(2.0 / 3.0, gt=0, le=1.0)
    cone_factor_applies_to_fluid: bool = True
    # The fluid level cannot be seen in general. `grams` is the estimate at `fill_fraction` (the
    # middle of the unknown range); the force plan uses `planning_g`, at `plan_fill_fraction`
    # (the paper's deliberate over-estimate: containers full). Bounds: empty .. full.
    fill_fraction: float = Field(0.5, ge=0.0, le=1.0)
    plan_fill_fraction: float = Field(1.0, ge=0.0, le=1.0)
    cup_handle_fraction: float = Field(0.3, ge=0.0, lt=1.0)
    wine_glass_capacity_fraction: float = Field(0.5, ge=0.0, le=1.0)
    category_average_g: dict[str, float] = Field(
        default_factory=lambda: {"apple": 182.0, "orange": 140.0, "cell phone": 190.0, "banana": 120.0}
    )
    category_range_g: dict[str, tuple[float, float]] = Field(
        default_factory=lambda: {
            "apple": (100.0, 300.0),
            "orange": (90.0, 250.0),
            "cell phone": (120.0, 260.0),
            "banana": (80.0, 200.0),
        }
    )
    # Sports ball by diameter: < 5 cm 20 g, 5-10 cm 100 g, > 10 cm 250 g (Sec. 6).
    ball_diameter_limits_cm: tuple[float, float] = (5.0, 10.0)
    ball_grams: tuple[float, float, float] = (20.0, 100.0, 250.0)
    bowl_depth_fraction: float = Field(0.45, gt=0, le=1.0)  # bowl depth / rim diameter, when seen side-on
    bowl_fill_fraction: float = Field(0.5, ge=0, le=1.0)
    bounds_size_sigma: float = Field(2.0, ge=0)  # bounds span +-k sigma of the size uncertainty

    @model_validator(mode="after")
    def _positive(self) -> WeightConfig:
        for k, v in self.densities.items():
            if not v > 0:
                raise ValueError(f"density of '{k}' must be > 0, got {v}")
        return self


class ForceConfig(_Cfg):
    """Friction equilibrium (Eq. 22), safety margins and force caps.

    Friction coefficients are fingertip-pad-on-material values, kept at the low end of published
    dry ranges on purpose (underestimating mu raises the force); sources in docs/decisions.md.
    """

    friction: dict[str, float] = Field(
        default_factory=lambda: {
            "plastic": 0.35,
            "metal": 0.30,
            "glass": 0.25,
            "ceramic": 0.30,
            "wood": 0.40,
        }
    )
    safety_factor: float = Field(1.5, ge=1.0)
    lift_acceleration_mps2: float = Field(2.0, ge=0.0)
    gravity_mps2: float = Field(9.81, gt=0)
    min_contact_force_n: float = Field(0.3, ge=0.0)
    thumb_lever_mm: float = Field(42.0, gt=0)  # Table 5: torque/force 42 mm per opposed finger
    hardware_max_force_n: float = Field(20.0, gt=0)
    hardware_max_thumb_torque_nmm: float = Field(1000.0, gt=0)
    # Fragility caps per material (MagicHand: sturdy / medium / soft), per contact, N.
    material_cap_n: dict[str, float] = Field(
        default_factory=lambda: {
            "wood": 20.0,
            "metal": 20.0,
            "ceramic": 18.0,
            "glass": 15.0,
            "plastic": 15.0,
        }
    )
    # Thin objects squeeze out of a pinch before they break (the paper's plastic spoon).
    category_cap_n: dict[str, float] = Field(
        default_factory=lambda: {"spoon": 3.0, "fork": 3.0, "knife": 3.0}
    )
    grasp_types: dict[str, GraspType] = Field(default_factory=lambda: dict(DEFAULT_GRASP_TYPES))
    # How each grasp type holds against gravity, in the glove frame (x along the fingers, y towards
    # the thumb, z out of the back of the hand). "wrap": the fingers cage the object around an axis
    # (a cylinder grasp holds a bottle lying along y); friction carries the load along the axis,
    # the cage the rest. "pinch": two sides oppose along an axis; friction carries the load across
    # it. "full": friction carries all of it whatever the orientation.
    grasp_axes: dict[GraspType, tuple[Literal["wrap", "pinch", "full"], tuple[float, float, float]]] = Field(
        default_factory=lambda: {
            GraspType.CYLINDER: ("wrap", (0.0, 1.0, 0.0)),
            GraspType.TIP: ("pinch", (0.0, 1.0, 0.0)),
            GraspType.TRIPOD: ("pinch", (0.0, 1.0, 0.0)),
            GraspType.SPHERICAL: ("full", (0.0, 0.0, 1.0)),
        }
    )

    @model_validator(mode="after")
    def _check(self) -> ForceConfig:
        for k, v in self.friction.items():
            if not 0.0 < v <= 2.0:
                raise ValueError(f"friction coefficient of '{k}' must be in (0, 2], got {v}")
        for k, v in self.material_cap_n.items():
            if not v > 0:
                raise ValueError(f"force cap of '{k}' must be > 0, got {v}")
        for g, (_, axis) in self.grasp_axes.items():
            if not sum(a * a for a in axis) > 1e-12:
                raise ValueError(f"grasp axis of '{g.value}' must be a non-zero vector")
        missing = set(GraspType) - set(self.grasp_axes)
        if missing:
            raise ValueError(f"grasp_axes lacks {sorted(m.value for m in missing)}")
        return self


class MaterialConfig(_Cfg):
    """Material stage: classifier checkpoint, classes, and the low-confidence fallback."""

    classes: list[str] = Field(default_factory=lambda: list(MATERIALS))
    checkpoint: Path | None = None
    min_confidence: float = Field(0.6, ge=0.0, le=1.0)
    crop_size: int = Field(362, gt=0)
    # Object-level decision: "centre" classifies the centre crop only; "tiles" adds up to
    # `tiles` squares inside the object's box/mask and fuses them (docs/material.md).
    fusion: Literal["centre", "tiles"] = "centre"
    tiles: int = Field(4, ge=1, le=8)


class PipelineConfig(_Cfg):
    """Configuration of the whole pipeline; every stage's defaults are the paper's."""

    camera: CameraConfig = Field(default_factory=CameraConfig)
    detector: DetectorConfig = Field(default_factory=DetectorConfig)
    aruco: ArucoConfig = Field(default_factory=ArucoConfig)
    sizing: SizingConfig = Field(default_factory=SizingConfig)
    material: MaterialConfig = Field(default_factory=MaterialConfig)
    weight: WeightConfig = Field(default_factory=WeightConfig)
    force: ForceConfig = Field(default_factory=ForceConfig)

    @classmethod
    def load(cls, path: str | Path) -> PipelineConfig:
        """Load from a .toml or .json file; unknown keys and bad values raise ConfigError."""
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"config file not found: {p}")
        try:
            if p.suffix.lower() == ".toml":
                data = tomllib.loads(p.read_text(encoding="utf-8"))
            elif p.suffix.lower() == ".json":
                data = json.loads(p.read_text(encoding="utf-8"))
            else:
                raise ConfigError(f"config file must be .toml or .json, got '{p.suffix}': {p}")
        except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"cannot parse config file {p}: {exc}") from None
        return cls.from_dict(data, origin=str(p))

    @classmethod
    def from_dict(cls, data: dict, origin: str = "config") -> PipelineConfig:
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            first = exc.errors()[0]
            loc = ".".join(str(x) for x in first["loc"])
            raise ConfigError(f"{origin}: '{loc}': {first['msg']}") from None
