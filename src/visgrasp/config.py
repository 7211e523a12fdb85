"""Pydantic configuration of every stage, with the paper's defaults.

A whole `PipelineConfig` loads from TOML or JSON (`PipelineConfig.load(path)`); every field has a
default, so a file need only name what it changes. Values and their sources are in docs/decisions.md.
"""

from __future__ import annotations

import json
import tomllib
import warnings
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import PydanticCustomError

from .errors import ConfigError, from_validation
from .records import MATERIALS, GraspType, MaterialEstimate, reject_booleans

# Bounds of plausible values: a setting beyond them is a typo, not a camera or a glove.
MAX_IMAGE_SIDE_PX = 32768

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
    # allow_inf_nan: NaN fails every comparison, so `gt=0` alone would let it through
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_booleans(cls, value, info):
        return reject_booleans(cls, info.field_name, value)


class CameraIntrinsics(_Cfg):
    """Pinhole intrinsics and distortion; defaults are the paper's SVWSUN glasses at 1280x720.
    The pipeline's CameraConfig and the renderer's SceneConfig are both built on these fields."""

    width: int = Field(1280, gt=0, le=MAX_IMAGE_SIDE_PX)
    height: int = Field(720, gt=0, le=MAX_IMAGE_SIDE_PX)
    fx: float = Field(1184.0, gt=0)
    fy: float = Field(1249.0, gt=0)
    cx: float = 640.0
    cy: float = 360.0
    dist: list[float] = Field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0, 0.0])

    @model_validator(mode="after")
    def _dist(self) -> CameraIntrinsics:
        if len(self.dist) not in (4, 5, 8, 12, 14):
            raise ValueError(f"dist must have 4, 5, 8, 12 or 14 coefficients, got {len(self.dist)}")
        return self


class CameraConfig(CameraIntrinsics):
    """The pipeline's camera: the intrinsics above, or a calibration file that replaces them."""

    calibration_file: Path | None = None
    scale_to_image: bool = True  # rescale intrinsics when the image size differs


class UserModelConfig(_Cfg):
    """A user's own detector (YOLO ONNX, Darknet, torchvision): file check, head layout, runtime,
    and how its classes map to visgrasp categories (docs/detectors.md)."""

    weights: str | None = (
        None  # a name in the weights registry (visgrasp.weights), instead of model_path
    )
    weights_manifest: Path | None = (
        None  # a TOML/JSON manifest registering such names (docs/detectors.md)
    )
    sha256: str | None = None  # when set, model_path must have this sha256
    yolo_head: Literal["auto", "v5", "v8"] = "auto"  # auto: from the output shape
    runtime: Literal["opencv", "onnxruntime"] = "opencv"  # ONNX YOLO only
    letterbox: bool | None = None  # None: on for ONNX (as Ultralytics trains), off for Darknet
    pad_value: int = Field(114, ge=0, le=255)
    architecture: str | None = None  # torchvision builder, e.g. "fasterrcnn_resnet50_fpn"
    num_classes: int | None = Field(None, gt=0)  # torchvision: None -> len(labels), else 91 (COCO)
    min_size: int | None = Field(None, gt=0)  # torchvision input resize (None: the builder's)
    max_size: int | None = Field(None, gt=0)
    batch_size: int = Field(4, gt=0)
    # model class name (or id as a string) -> visgrasp category, e.g. {"mug": "cup", "41": "cup"}
    category_map: dict[str, str] = Field(default_factory=dict)
    unknown: Literal["drop", "other"] = "drop"  # classes mapping to no category
    class_thresholds: dict[str, Annotated[float, Field(ge=0.0, le=1.0)]] = Field(
        default_factory=dict
    )


class OcclusionConfig(_Cfg):
    """When the target counts as occluded (overlapped by another detection, or cut by the image
    border) and how much that widens its size uncertainty (docs/detectors.md)."""

    max_overlap: float = Field(
        0.15, ge=0.0, le=1.0
    )  # covered fraction of the target above this: occluded
    border_margin_px: float = Field(2.0, ge=0.0)  # a box edge this close to the frame edge is cut
    duplicate_iou: float = Field(
        0.8, gt=0.0, le=1.0
    )  # another label on the same object, not an occluder
    size_rel_std: float = Field(0.25, ge=0.0)  # 1-sigma added, relative, to each affected dimension


_TTA_DEG: tuple[Literal[90, 180, 270], ...] = (90, 270)  # typed, so the default is a list of these


class DetectorConfig(_Cfg):
    """Object detector: backend, model files, score threshold (paper 0.75) and categories kept."""

    backend: Literal[
        "ssd-mobilenet-v2",
        "opencv-dnn",
        "yolo-onnx",
        "darknet",
        "torchvision",
        "given",
        "learned-fpv",
        "ssd+learned-fpv",
    ] = "ssd+learned-fpv"  # COCO SSD + the learned FPV head on the marker ROI (docs/detectors.md)
    # the learned FPV head (detect/learned.py) for "learned-fpv" / "ssd+learned-fpv"; None: the
    # shipped weights (visgrasp.weights.DETECTOR_DEFAULT)
    learned_head_path: Path | None = None
    # where the head runs: "auto" = ONNX Runtime on a cached export (made once, checked against
    # torch) when onnxruntime is installed, else torch (detect/learned_runtime.py)
    learned_backend: Literal["auto", "torch", "onnxruntime"] = "auto"
    # "ssd+learned-fpv" with a marker: "union" runs the SSD's passes and the head's ROI pass and
    # pools them; "head-first" runs the head first and the SSD only when the head keeps nothing
    learned_policy: Literal["union", "head-first"] = "union"
    # the head's marker ROI in "ssd+learned-fpv", in marker sides (None: roi_marker_sides); 22
    # was the best of 18/22/26/30 for R_s on the head's validation renders (weights/README.md)
    learned_roi_marker_sides: float | None = Field(22.0, gt=0)
    # where the COCO SSD runs: "auto" = ONNX Runtime on a cached export of the TF graph (made
    # once, checked against cv2.dnn) when onnxruntime is installed, else cv2.dnn
    # (detect/ssd_runtime.py)
    ssd_runtime: Literal["auto", "cv2", "onnxruntime"] = "auto"
    # the long side (px) the head's ROI pass is resized to; None: the head's own (its checkpoint's
    # input_long_px, 384). Larger supersamples thin and small objects, at the cost of the pass
    learned_input_long_px: int | None = Field(None, ge=32, le=4096)
    # more head passes pooled with its ROI pass by class-aware NMS, each (marker sides, long side
    # px): a square of that many marker sides around the marker, resized to that long side. A
    # zoom box mostly inside one the ROI pass kept of learned_zoom_categories is not added.
    # Default: the ROI pass again at 640 px for thin cutlery, which the head scores low at 384
    # (of 512/576/640, with and without these rules: the best R_s on the head's validation
    # renders, 76.9% -> 81.9%; docs/detectors.md)
    learned_zoom_passes: list[
        tuple[Annotated[float, Field(gt=0)], Annotated[int, Field(ge=32, le=4096)]]
    ] = Field(default_factory=lambda: [(22.0, 640)])
    # the categories the zoom passes may add (empty: all of the head's); at 640 px the head adds
    # wrong boxes of every other category (R_s 48.8% with the ROI pass itself at 640)
    learned_zoom_categories: list[str] = Field(default_factory=lambda: ["spoon", "fork"])
    # "ssd+learned-fpv" with a marker: where the head's box and an SSD box of another category
    # the head knows overlap by this IoU or more and the head's score is higher, the SSD's box
    # takes the head's category (a bowl the SSD calls a cup or a sports ball). None: off.
    # 0.5 (0.3 the same): e2e validation trials (seeds 3, 4) 3 more targets right, the
    # validation renders and real scenes with a marker unchanged (docs/detectors.md)
    learned_relabel_known_iou: float | None = Field(0.5, gt=0.0, le=1.0)
    # "ssd+learned-fpv" with a marker: when no pass keeps a detection (after the full-frame
    # fallback below), the head's detections (ROI, zoom and full-frame passes) down to this
    # score are kept instead. None: off. Of 0.1/0.2/0.3 on the e2e validation trials, 0.2
    # (docs/detectors.md)
    learned_fallback_threshold: float | None = Field(0.2, ge=0.0, le=1.0)
    # "ssd+learned-fpv" with a marker: the SSD's passes and the head's pass run on the whole
    # frame as well ("empty": when no pass keeps a detection; "cut": also when a pass dropped a
    # box its ROI cut), pooled with the rest: an object larger than the ROIs is cut by them, and
    # a cut box is dropped. "off": never. "empty": on the e2e validation trials 3 bowls, cups
    # and wine glasses found that nothing was found for; "cut" no better, and costs more
    learned_fallback_full_frame: Literal["off", "empty", "cut"] = "empty"
    # "ssd+learned-fpv" with a marker, when a pass kept a detection: where an ROI cut a box
    # (kept at its pass's threshold; "nearer": only one whose centre is nearer the marker than
    # that of every detection kept; "always": any), the SSD's and the head's passes run on the
    # whole frame and only their boxes of the cut objects are added (same category, half the
    # cut box's area or more inside): a cup close to the glasses, wider than the ROIs, is
    # otherwise lost to a smaller object farther away. "off": never. "nearer": e2e validation
    # trials (seeds 3-6) one cup more found, nothing else changed; "always" one more, but more
    # unmatched boxes on real scenes with a marker (docs/detectors.md)
    learned_recover_cut: Literal["off", "nearer", "always"] = "nearer"
    # what "nearer the marker" means in learned_recover_cut "nearer": "centre", the box centre's
    # pixel distance to the marker's; "target", the target rule's own rank (Eq. 4-5's distance,
    # inf for a marker-only box) when the caller hands it (MarkerGatedUnion.detect's
    # target_rank; the pipeline does when its selector is Eq. 4-5's), the centres' otherwise.
    # "target": e2e validation seeds 3-8 vision_slip 351 of 384 with learned_near_cutlery_by
    # "target" (350 with "centre" here; +2 cut targets, -1 cup lost to its handle), oracle_slip
    # and the detection benchmarks unchanged (docs/detectors.md, "The target rule's distance")
    learned_recover_cut_by: Literal["centre", "target"] = "target"
    # "ssd+learned-fpv" with a marker: a spoon, fork or knife box with this share of its area
    # or more inside a higher-scored cup box, and whose top is not above the cup's, is the
    # cup's handle and is dropped (a spoon standing in a cup reaches above its rim). None: off.
    # e2e validation trials: a cup's handle the head called a fork (docs/detectors.md)
    cutlery_in_cup_share: float | None = Field(0.5, gt=0.0, le=1.0)
    # "ssd+learned-fpv" with a marker: when nothing is kept anywhere, the last resort also takes
    # the zoom passes' detections of every category that pass the head's thresholds (not only
    # learned_zoom_categories); e2e validation trials: a cell phone only the zoom pass saw
    learned_fallback_zoom_all: bool = True
    # "ssd+learned-fpv" with a marker: a spoon or fork (learned_zoom_categories) of the head's
    # ROI pass scored this much or more but under its threshold, whose centre is nearer the
    # marker's than that of every detection kept and which overlaps none of them, is added (the
    # highest-scored such box): the user reaches for the object next to the glove, and the head
    # scores thin cutlery low. The ROI pass keeps boxes down to learned_fallback_threshold
    # (learned_zoom_gate when that is lower and zoom passes are on): the rule sees none under
    # that. None: off. 0.1: e2e validation seeds 3-8 vision_slip 344 -> 349 of 384, detection
    # failures 13 -> 8 (0.2: 347, 10), oracle_slip and the detection benchmarks unchanged
    # (docs/detectors.md, "Weak cutlery next to the glove")
    learned_near_cutlery_floor: float | None = Field(0.1, ge=0.0, le=1.0)
    # what "nearer the marker" means in learned_near_cutlery_floor's rule: "centre" or "target"
    # (as learned_recover_cut_by: the target rule's rank when the caller hands it). "target":
    # e2e validation seeds 3-8 vision_slip 349 -> 350 of 384 (the recovery by centres), one
    # wood spoon more and none lost; oracle_slip and the detection benchmarks unchanged
    learned_near_cutlery_by: Literal["centre", "target"] = "target"
    # under learned_policy "union", run the zoom passes in a worker thread beside the head's ROI
    # pass and the SSD (the same detections as in turn; docs/benchmarks.md, pipeline-latency)
    parallel_passes: bool = True
    # "ssd+learned-fpv" without a marker (photos): the SSD's boxes of photo_check_min_score or
    # more (its passes with every rotation) are cropped and classified by EfficientNet-Lite0's
    # ImageNet classifier; a box whose category's ImageNet classes sum to photo_check_threshold
    # or more is added as a detection of that category (detect/photo_check.py). "off": the SSD
    # alone. Chosen on real TrashNet photos outside the benchmark's labelled ones: bottles
    # found 7 -> 15 of 18, no photo with a wrong category more (docs/detectors.md)
    photo_check: Literal["off", "no-marker"] = "no-marker"
    photo_check_min_score: float = Field(0.05, ge=0.0, le=1.0)
    photo_check_threshold: float = Field(0.5, gt=0.0, le=1.0)
    photo_check_max_boxes: int = Field(8, ge=1, le=100)
    # "ssd+learned-fpv" with a marker: the head's boxes the SSD did not also find are classified
    # the same way, and one the classifier gives to another category (its sum reaching
    # photo_check_threshold and above the head category's) takes that category. The head was
    # trained on renders and calls real bowls sports balls; on renders (e2e validation seeds
    # 3-6, both FPV sets) no target and no R_s changed; real scenes with a marker beside each
    # object: the target right 21 -> 23 of 29 (docs/detectors.md)
    photo_check_head: bool = True
    # which head boxes the check classifies when the caller hands the detector its target rule
    # (the pipeline does, for Eq. 4-5's own selectors): "target" only those that can be the grasp
    # target (the target is the one "all" gives; the boxes skipped keep the head's category and
    # say "+unchecked" in their source: detect/target_check.py), "all" every head box. Without a
    # target rule (Detector.detect alone) every head box is checked
    photo_check_head_scope: Literal["all", "target"] = "target"
    # "ssd+learned-fpv" with a marker: the zoom passes run only when the head's ROI pass has a
    # detection of learned_zoom_categories scored this much or more (the ROI pass keeps its
    # detections down to this score for the check), or when no other pass keeps a detection (the
    # last resort still takes theirs); they then start after the ROI pass, not beside it. None:
    # on every frame. 0.05: e2e validation seeds 3-8 the same trials and failures (the zoom pass
    # ran on 223 of 384 frames; the lowest ROI-pass score of a spoon or fork target of seeds 3-6
    # was 0.059; 0.1 lost 3 spoons and forks), the detection and FPV benchmarks the same; the demo
    # frame's detect stage 135 -> 65 ms CPU (docs/detectors.md). A gate under 0.05
    # (detect.learned.GROUP_FLOOR) also sums lower spoon and fork peaks into the head's scores.
    learned_zoom_gate: float | None = Field(0.05, ge=0.0, le=1.0)
    model_path: Path | None = None  # a user's own frozen graph / ONNX / Darknet weights
    config_path: Path | None = None  # its .pbtxt / .cfg, where the format needs one
    labels: list[str] | None = None  # class-id -> name for a user's own model
    user_model: UserModelConfig = Field(default_factory=UserModelConfig)
    occlusion: OcclusionConfig = Field(default_factory=OcclusionConfig)
    input_size: tuple[
        Annotated[int, Field(gt=0, le=4096)], Annotated[int, Field(gt=0, le=4096)]
    ] = (300, 300)
    swap_rb: bool = True
    score_threshold: float = Field(0.75, ge=0.0, le=1.0)
    # the learned FPV head's own score threshold (its calibrated scores), wherever the head runs;
    # None: score_threshold. The SSD keeps score_threshold, so photos without a marker are
    # unchanged. 0.4: the best R_s through the pipeline on the head's validation renders of
    # 0.15-0.75 (0.35 ties; 0.75: 53.8% -> 0.4: 73.8%, weights/README.md)
    learned_threshold: float | None = Field(0.4, ge=0.0, le=1.0)
    # the head's own per-category exceptions to learned_threshold (they win over class_thresholds
    # for the head); wine glass 0.2: the one category whose own threshold raised R_s through the
    # pipeline by 2 frames or more on the head's validation renders (docs/detectors.md)
    learned_class_thresholds: dict[str, float] = Field(default_factory=lambda: {"wine glass": 0.2})
    # head categories it tells apart poorly: overlapping peaks of a group (IoU >= nms_iou) become
    # one detection, labelled by the highest, scored by their sum (capped at 1; the chance that
    # one of the group is there). Spoon and fork: the same tip grasp, and the head splits its
    # belief between them on thin cutlery (docs/detectors.md)
    learned_merge_groups: list[list[str]] = Field(default_factory=lambda: [["spoon", "fork"]])
    # where a head detection and an SSD detection of a category the head does not know (vase,
    # knife, ...) are one object (IoU >= nms_iou), the SSD's box takes the head's category
    learned_relabel_unknown: bool = True
    nms_iou: float = Field(0.5, gt=0.0, le=1.0)
    # "ssd+learned-fpv" with a marker: two detections of different categories whose boxes overlap
    # by this IoU or more are one object seen twice (a bowl the SSD calls a cup); the lower
    # score goes. None: categories never suppress each other (class-aware NMS only)
    cross_class_iou: float | None = Field(None, gt=0.0, le=1.0)
    categories: list[str] = Field(default_factory=lambda: sorted(DEFAULT_GRASP_TYPES))
    max_detections: int = Field(50, gt=0, le=10000)
    # per-category score thresholds; a category not named here uses score_threshold
    class_thresholds: dict[str, float] = Field(default_factory=dict)
    # Marker-guided region of interest (detect/roi.py): a square of roi_marker_sides marker sides
    # around the glove's marker, run through the detector at its own input size. "add" merges it
    # with the full frame, "only" replaces the full-frame pass (the full frame runs when no marker).
    # Defaults from benchmarks/detection.py (docs/benchmarks.md, "detection").
    roi: Literal["off", "add", "only"] = "only"
    roi_marker_sides: float = Field(18.0, gt=1.0, le=1000.0)
    # rotation test-time augmentation (detect/tta.py): extra passes on the image turned by these angles,
    # on every frame ("always") or only when the upright passes find nothing ("empty": no extra cost
    # on frames where the upright view already finds an object)
    tta_rotations_deg: list[Literal[90, 180, 270]] = Field(default_factory=lambda: list(_TTA_DEG))
    tta_when: Literal["always", "empty"] = "empty"

    @model_validator(mode="after")
    def _thresholds(self) -> DetectorConfig:
        for name in ("class_thresholds", "learned_class_thresholds"):
            for cat, thr in getattr(self, name).items():
                if not 0.0 <= thr <= 1.0:
                    raise ValueError(f"{name}['{cat}'] must be in [0, 1], got {thr}")
        for group in self.learned_merge_groups:
            if len(set(group)) < 2:
                raise ValueError(f"learned_merge_groups: a group needs two categories, got {group}")
        return self

    def threshold_for(self, category: str) -> float:
        """The score a detection of `category` needs, the one rule every detector and wrapper
        applies: a user model's own `user_model.class_thresholds` (keyed by visgrasp category,
        after mapping), then `class_thresholds`, then `score_threshold`."""
        um = self.user_model.class_thresholds
        if category in um:
            return float(um[category])
        return self.class_thresholds.get(category, self.score_threshold)

    def head_config(self) -> DetectorConfig:
        """This config as the learned head applies it: `learned_threshold` (when set) in place
        of `score_threshold`; `learned_class_thresholds`, then `class_thresholds`, name
        per-category exceptions."""
        update: dict = {}
        if self.learned_threshold is not None and self.learned_threshold != self.score_threshold:
            update["score_threshold"] = self.learned_threshold
        own = {**self.class_thresholds, **self.learned_class_thresholds}
        if own != self.class_thresholds:
            update["class_thresholds"] = own
        return self.model_copy(update=update) if update else self

    def lowest_threshold(self) -> float:
        """The lowest score any category needs (decoders pre-filter with it)."""
        return min(
            [
                self.score_threshold,
                *self.class_thresholds.values(),
                *self.user_model.class_thresholds.values(),
            ]
        )


class ArucoConfig(_Cfg):
    """Glove marker and target selection (Eq. 4-5).

    w0 penalises objects on the thumb side of the marker (right of it for a right-handed glove),
    w1 objects above it (image y grows downwards); see docs/decisions.md for the sign convention.
    """

    dictionary: str = "DICT_4X4_50"
    marker_id: int | None = Field(
        None, ge=0, le=100000
    )  # None: accept exactly one marker of the dictionary
    side_cm: float = Field(2.0, ge=0.1, le=100.0)  # a printed marker, not a speck or a wall
    w0: float = Field(0.5, ge=0.0)
    w1: float = Field(0.5, ge=0.0)
    handedness: Literal["right", "left"] = "right"
    max_reprojection_px: float = Field(3.0, gt=0)
    min_marker_side_px: float = Field(8.0, gt=0)
    expected_tilt_deg: tuple[float, float] = (0.0, 70.0)

    @field_validator("expected_tilt_deg")
    @classmethod
    def _tilt_range(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not 0.0 <= v[0] <= v[1] <= 90.0:
            raise ValueError(f"must satisfy 0 <= low <= high <= 90 degrees, got {v}")
        return v

    corner_noise_px: float = Field(0.5, ge=0.0)  # 1-sigma, for the size uncertainty
    corner_refinement: Literal["edges", "opencv"] = (
        "edges"  # edge-line fit, or OpenCV's subpix only
    )
    max_target_distance_px: float | None = None  # None: any distance; else farther -> NoTarget
    # a detection centred on the marker and under this many marker sides across is the printed
    # marker itself (COCO models call it a 'cell phone'): dropped. None keeps every detection.
    marker_only_max_sides: float | None = Field(2.0, gt=0.0)
    # IPPE ambiguity prior: with an IMU reading, the pose whose marker normal matches the glove's
    # orientation (seen by glasses with no roll, pitched down this much) wins.
    use_orientation_prior: bool = True
    camera_pitch_down_deg: float = Field(35.0, ge=-90.0, le=90.0)
    ambiguity_error_ratio: float = Field(3.0, ge=1.0)
    ambiguity_min_error_px: float = Field(0.3, ge=0.0)
    # the prior decides only when the two poses' "up" cosines differ from the IMU's by more than this
    # more for one than the other (0.2 ~ 12 deg: well above the error of a fused IMU)
    ambiguity_prior_margin: float = Field(0.2, ge=0.0)
    # How the marker sits on the glove: its frame is the glove frame turned about the common z axis
    # (the marker normal, the back of the hand) by this angle. 180: the marker's x points from the
    # fingertips towards the wrist and its y away from the thumb (the rendered glove proxy).
    marker_mount_yaw_deg: float = Field(180.0, ge=-360.0, le=360.0)
    # With the glove's full orientation each IPPE pose implies a camera orientation in the world;
    # glasses on a head have little roll and look down within this range. The pose whose camera is
    # the more plausible wins when the two differ by more than the margin (deg).
    camera_pitch_range_deg: tuple[float, float] = (-10.0, 80.0)
    max_camera_roll_deg: float = Field(25.0, gt=0.0)
    ambiguity_prior_margin_deg: float = Field(6.0, ge=0.0)
    # A marker seen nearly face-on fixes its own tilt poorly (degrees from a fraction of a pixel);
    # with an IMU, a pose tilted less than refine_below_tilt_deg is refined towards level glasses
    # (roll ~ N(0, camera_roll_std_deg)) within what its corners allow. 0 turns this off.
    refine_below_tilt_deg: float = Field(25.0, ge=0.0)
    camera_roll_std_deg: float = Field(3.0, gt=0.0)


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
    # World sizing (docs/decisions.md, "Size in the world"): masks of known categories are fitted
    # as solids standing on a horizontal support (`detect.world_fit.WORLD_SHAPES`) instead of
    # being measured in the marker plane; "off" keeps the marker-plane measure with shape priors,
    # and so does naming a `plane` explicitly.
    world: Literal["on", "off"] = "on"
    world_fit_boxes: bool = False  # also fit a bbox (as a rectangle silhouette: a cylinder)
    # the object's axis stands within this many cm of the marker's horizontal range (uniform)
    object_depth_bound_cm: float = Field(5.0, ge=0.0)
    # The support (table) lies this far below the marker's centre (cm, a uniform range) when the
    # glove rests on or hovers just above the table the object stands on, with probability
    # support_weight; otherwise anywhere in support_other_below_marker_cm (the hand held above
    # it). The object's lowest point on that plane narrows its depth within the bound above
    # (`detect.sizing.depth_from_support`). None: no support-plane cue.
    support_below_marker_cm: tuple[float, float] | None = (1.5, 5.0)
    support_other_below_marker_cm: tuple[float, float] | None = (0.0, 30.0)
    support_weight: float = Field(0.75, ge=0.0, le=1.0)
    # Objects of a category have typical sizes (a mug ~8 cm across, a 500 mL bottle ~21 cm tall):
    # "on" multiplies that depth posterior by a per-category log-normal over the object's own
    # width and height (`detect.size_prior`; size_prior_file, None: the packaged
    # visgrasp/data/size_prior.toml, a source per row), raised to size_prior_weight (0: none).
    # A category without a row gets no prior. On: on validation it helps every exact family
    # (most where the table is not where the glove rests) and the rendered set is not worse;
    # weight 1 is the sources' spreads as written, sharper was worse on the rendered set
    # (docs/decisions.md, "Size in the world", has the figures).
    size_prior: Literal["on", "off"] = "on"
    size_prior_file: str | None = None
    size_prior_weight: float = Field(1.0, ge=0.0, le=10.0)
    # without an IMU the glasses' pitch is the config's, known to about this much (1 sigma, deg)
    no_imu_pitch_std_deg: float = Field(10.0, ge=0.0)
    # an upright fit that explains less of the mask than this is rejected (a lying bottle)
    upright_min_coverage: float = Field(0.85, gt=0.0, le=1.0)
    # relative model error of a world fit, 1 sigma per dimension (exact silhouettes: within 1%)
    world_model_rel_std: float = Field(0.02, ge=0.0)
    # a size whose 1-sigma exceeds this share of either dimension gets a warning in the result
    high_uncertainty_rel: float = Field(0.15, gt=0.0)
    # a target with no mask of its own is segmented inside its box (GrabCut) for the mask
    # method; "off" measures the box itself. Colourless frames always measure the box.
    segmentation: Literal["grabcut", "off"] = "grabcut"
    # GrabCut's iterations for that mask (detect.sizing.refine_mask_in_box, at its 200 px crop);
    # 2 was tried and not kept (docs/decisions.md)
    grabcut_iterations: int = Field(3, ge=1, le=20)
    # a coarse-to-fine mask: GrabCut first grabcut_coarse_iterations times on the crop at this
    # side (px), its mask starting the grabcut_iterations above. None: off (docs/decisions.md)
    grabcut_coarse_side_px: int | None = Field(None, ge=16, le=1000)
    grabcut_coarse_iterations: int = Field(3, ge=1, le=20)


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
    fluid_density: float = Field(1.0, gt=0, le=25.0)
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
    wine_glass_capacity_fraction: float = Field(0.5, ge=0.0, le=1.0)  # wine_glass_rule "paper" only
    # "stemware": bowl + solid stem + foot (docs/physics.md); "paper": Eq. 21, a cup's shell at
    # half a cup's capacity, which counts glass all the way down the stem.
    wine_glass_rule: Literal["paper", "stemware"] = "stemware"
    wine_glass_bowl_fraction: float = Field(0.55, gt=0.0, le=1.0)
    wine_glass_stem_radius_cm: float = Field(0.4, gt=0.0, le=5.0)
    wine_glass_foot_cm: float = Field(0.3, ge=0.0, le=5.0)
    category_average_g: dict[str, float] = Field(
        default_factory=lambda: {
            "apple": 182.0,
            "orange": 140.0,
            "cell phone": 190.0,
            "banana": 120.0,
        }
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
    bowl_depth_fraction: float = Field(
        0.45, gt=0, le=1.0
    )  # bowl depth / rim diameter, when seen side-on
    bowl_fill_fraction: float = Field(0.5, ge=0, le=1.0)
    bounds_size_sigma: float = Field(2.0, ge=0)  # bounds span +-k sigma of the size uncertainty
    # Wall thickness by "category/material" (cm), typical of real objects (docs/physics.md); the
    # paper's single 0.2 cm (`wall_cm`) for anything not listed.
    wall_cm_by_kind: dict[str, float] = Field(
        default_factory=lambda: {
            "bottle/plastic": 0.05,
            "bottle/glass": 0.3,
            "bottle/metal": 0.06,
            "cup/ceramic": 0.45,
            "cup/plastic": 0.15,
            "cup/metal": 0.08,
            "cup/glass": 0.3,
            "bowl/ceramic": 0.5,
            "bowl/plastic": 0.2,
            "bowl/wood": 0.6,
            "bowl/metal": 0.1,
            "wine glass/glass": 0.15,
            "sports ball/plastic": 0.2,
            "sports ball/wood": 0.5,
        }
    )
    # Container volume / bounding cylinder by "category/material" (the paper's 2/3, `cone_factor`,
    # for anything not listed) and the flat plate's effective thickness of cutlery (cm; the paper's
    # 0.1 cm, `cutlery_thickness_cm`, where not listed). Values and reasoning: docs/physics.md.
    cone_factor_by_kind: dict[str, float] = Field(
        default_factory=lambda: {
            "cup/plastic": 0.67,
            "cup/ceramic": 0.95,
            "cup/metal": 0.95,
            "cup/glass": 0.82,
            "bottle/plastic": 0.75,
            "bottle/glass": 0.6,
            "bottle/metal": 0.8,
        }
    )
    cutlery_thickness_cm_by_kind: dict[str, float] = Field(
        default_factory=lambda: {
            "spoon/metal": 0.08,
            "fork/metal": 0.08,
            "knife/metal": 0.08,
            "spoon/plastic": 0.063,
        }
    )
    # A bottle or wine glass wider than tall lies on its side: its diameter is the height.
    lying_containers: bool = True
    # "paper": the Sec. 6 buckets (20 / 100 / 250 g); "shell": a hollow sphere of the material
    ball_rule: Literal["paper", "shell"] = "shell"

    @model_validator(mode="after")
    def _positive(self) -> WeightConfig:
        for k, v in self.densities.items():
            if not 0 < v <= 25.0:  # osmium, the densest element, is 22.6 g/cm^3
                raise ValueError(f"density of '{k}' must be in (0, 25] g/cm^3, got {v}")
        for k, v in self.category_average_g.items():
            if not v > 0:
                raise ValueError(f"category_average_g of '{k}' must be > 0, got {v}")
        for k, (lo, hi) in self.category_range_g.items():
            if not 0 < lo <= hi:
                raise ValueError(
                    f"category_range_g of '{k}' must satisfy 0 < low <= high, got ({lo}, {hi})"
                )
        lo, hi = self.ball_diameter_limits_cm
        if not 0 < lo <= hi:
            raise ValueError(
                f"ball_diameter_limits_cm must satisfy 0 < low <= high, got ({lo}, {hi})"
            )
        if not all(g > 0 for g in self.ball_grams):
            raise ValueError(f"ball_grams must all be > 0, got {self.ball_grams}")
        for k, v in self.cone_factor_by_kind.items():
            if not 0 < v <= 1.0:
                raise ValueError(f"cone_factor_by_kind of '{k}' must be in (0, 1], got {v}")
        for k, v in {**self.cutlery_thickness_cm_by_kind, **self.wall_cm_by_kind}.items():
            if not 0 < v <= 5.0:
                raise ValueError(f"thickness of '{k}' must be in (0, 5] cm, got {v}")
        return self


# ForceConfig fields removed when the glove got its own file (issue 12): where each one went. A file
# that still gives one at its old default loads with a DeprecationWarning (the value is the glove's
# anyway); any other value is refused, naming the field and its new place, never silently dropped.
_GLOVE_FILE = "the glove file's {} (force.glove_file; default visgrasp/data/glove.toml)"
_REMOVED_FORCE_FIELDS: dict[str, tuple[object, str]] = {
    "gravity_mps2": (9.81, _GLOVE_FILE.format("gravity_mps2")),
    "thumb_lever_mm": (42.0, _GLOVE_FILE.format("thumb_lever_mm")),
    "grasp_axes": (
        None,
        "the glove's kinematics: pad normals per grasp type in the glove file "
        + "(force.glove_file)",
    ),
}
_OLD_GRASP_AXES = {
    "cylinder": ("wrap", (0.0, 1.0, 0.0)),
    "tip": ("pinch", (0.0, 1.0, 0.0)),
    "tripod": ("pinch", (0.0, 1.0, 0.0)),
    "spherical": ("full", (0.0, 0.0, 1.0)),
}


def _is_old_default(name: str, value) -> bool:
    if name == "grasp_axes":
        try:
            got = {
                str(getattr(k, "value", k)): (str(v[0]), tuple(float(x) for x in v[1]))
                for k, v in dict(value).items()
            }
        except (TypeError, ValueError, IndexError, KeyError):
            return False
        return got == _OLD_GRASP_AXES
    default = _REMOVED_FORCE_FIELDS[name][0]
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and isinstance(default, (int, float))
        and abs(float(value) - float(default)) < 1e-9
    )


class ForceConfig(_Cfg):
    """Friction equilibrium (Eq. 22), safety margins, force caps and planning under uncertainty.

    The glove itself (contact fingers, pad normals, thumb lever, g) is described by `glove_file`
    (visgrasp.glove); fragility by `fragility_file` (visgrasp.fragility).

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
    safety_factor: float = Field(1.5, ge=1.0, le=10.0)
    lift_acceleration_mps2: float = Field(2.0, ge=0.0, le=50.0)
    min_contact_force_n: float = Field(0.3, ge=0.0)
    # upper bounds: beyond any exoskeleton glove (a strong human pinch is ~100 N)
    hardware_max_force_n: float = Field(20.0, gt=0, le=100.0)
    hardware_max_thumb_torque_nmm: float = Field(1000.0, gt=0, le=10000.0)
    # Extra per-contact caps (N) on top of the fragility table (visgrasp/data/fragility.toml), per
    # material and per category; empty by default: fragility is one table (docs/physics.md).
    material_cap_n: dict[str, float] = Field(default_factory=dict)
    category_cap_n: dict[str, float] = Field(default_factory=dict)
    glove_file: Path | None = None  # None: visgrasp/data/glove.toml (the paper's glove)
    fragility_file: Path | None = None  # None: visgrasp/data/fragility.toml
    friction_cone_edges: int = Field(8, ge=3, le=64)  # polyhedral cone, inscribed (conservative)
    share_equally: bool = True  # the opposed fingers press equally (one target per grasp)
    # Planning under uncertainty: Monte Carlo over size, material, density, fill and friction; the
    # plan holds the object at `force_quantile` of the required force, capped at `crush_quantile`
    # of the failure force; where the two overlap it maximises P(hold) and warns. benchmarks.md's
    # grasp trials also run 0.8 (a lower start that slip control raises): no better there.
    planning: Literal["quantile", "safety-factor"] = "quantile"
    force_quantile: float = Field(0.95, gt=0.5, lt=1.0)
    crush_quantile: float = Field(0.05, gt=0.0, lt=0.5)
    # Where required and failure forces overlap, P(hold) (over the material mixture) is maximised
    # over forces up to the mixture's crush quantile ("mixture"), or, with more than one material
    # drawn, up to the most probable material's own crush quantile ("label") or the hardware cap
    # ("hardware"): a minority material's failure force then no longer caps the plan.
    # docs/physics.md has the measured trade-off.
    overlap_search: Literal["mixture", "label", "hardware"] = "label"
    mc_samples: int = Field(2000, ge=100, le=200000)
    mc_seed: int = 0
    friction_log_sigma: float = Field(0.2, ge=0.0, le=1.0)  # spread of mu around the table value
    density_log_sigma: float = Field(0.1, ge=0.0, le=1.0)  # spread of density within a material
    # The unknown fill level of a container in the Monte Carlo: Beta(a, b) on 0..1; (1, 1) is the
    # uniform prior (drawn as before). docs/physics.md has what a non-uniform prior did.
    fill_beta: tuple[float, float] = (1.0, 1.0)
    grasp_types: dict[str, GraspType] = Field(default_factory=lambda: dict(DEFAULT_GRASP_TYPES))
    grasp_overrides_file: Path | None = (
        None  # user-taught category -> grasp type (physics/grasp_select.py)
    )
    # "category": the table above (the paper); "features": rules over MagicHand's features
    # [length, height, width, mass, shape, rigidity, material]. A taught override wins over both.
    grasp_selection: Literal["category", "features"] = "category"

    @model_validator(mode="before")
    @classmethod
    def _removed_fields(cls, data):
        """Old files: a removed field at its old default warns and is dropped; another value is
        refused with its replacement named (it would change the plan, so it is not ignored)."""
        if not isinstance(data, dict) or not set(data) & set(_REMOVED_FORCE_FIELDS):
            return data
        data = dict(data)
        for name, (_, where) in _REMOVED_FORCE_FIELDS.items():
            if name not in data:
                continue
            value = data.pop(name)
            if not _is_old_default(name, value):
                raise PydanticCustomError(
                    "removed_field",
                    "'force.{name}' was removed; set it in {where} (got {got})",
                    {"name": name, "where": where, "got": repr(value)[:60]},
                )
            warnings.warn(
                f"force.{name} is deprecated and ignored (it equals the default); it now "
                f"lives in {where}",
                DeprecationWarning,
                stacklevel=2,
            )
        return data

    @model_validator(mode="after")
    def _check(self) -> ForceConfig:
        for k, v in self.friction.items():
            if not 0.0 < v <= 2.0:
                raise ValueError(f"friction coefficient of '{k}' must be in (0, 2], got {v}")
        for k, v in {**self.material_cap_n, **self.category_cap_n}.items():
            if not 0 < v <= 100.0:
                raise ValueError(f"force cap of '{k}' must be in (0, 100] N, got {v}")
        a, b = self.fill_beta
        if not (0.05 <= a <= 100.0 and 0.05 <= b <= 100.0):
            raise ValueError(f"fill_beta's shape parameters must be in [0.05, 100], got {a}, {b}")
        return self


def known_materials(weight: WeightConfig, force: ForceConfig) -> tuple[str, ...]:
    """The materials a plan can be made for: those with both a density and a friction coefficient,
    in the friction table's order (the one set the planner, the pipeline and the evaluation use).

    >>> known_materials(WeightConfig(), ForceConfig())
    ('plastic', 'metal', 'glass', 'ceramic', 'wood')
    """
    return tuple(m for m in force.friction if m in weight.densities)


class MaterialConfig(_Cfg):
    """Material stage: classifier checkpoint, classes, and the low-confidence fallback."""

    classes: list[str] = Field(default_factory=lambda: list(MATERIALS))
    checkpoint: Path | None = None
    min_confidence: float = Field(0.6, ge=0.0, le=1.0)
    crop_size: int = Field(362, gt=0, le=4096)
    # Object-level decision: "centre" classifies the centre crop only; "tiles" adds up to
    # `tiles` squares inside the object's box/mask and fuses them (docs/material.md).
    fusion: Literal["centre", "tiles"] = "centre"
    tiles: int = Field(4, ge=1, le=8)
    # Where the network runs: "auto" is ONNX Runtime on a cached export when onnxruntime is
    # installed, else torch (material/runtime.py; measured in docs/benchmarks.md, pipeline-latency).
    backend: Literal["auto", "torch", "onnxruntime", "opencv"] = "auto"
    threads: int | None = Field(None, ge=1, le=64)  # ONNX Runtime intra-op threads (None: 1)

    def is_confident(self, estimate: MaterialEstimate) -> bool:
        """Whether a classifier's estimate is sure enough to plan with (``min_confidence``)."""
        return estimate.confidence >= self.min_confidence

    def unsure_note(self, estimate: MaterialEstimate) -> str:
        """The one wording of an estimate below ``min_confidence``, for results and logs."""
        return (
            f"material classifier unsure ({estimate.label} at {estimate.confidence:.0%} < "
            f"min_confidence {self.min_confidence:.0%}): "
            "planning for the conservative material"
        )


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

    def known_materials(self) -> tuple[str, ...]:
        """Materials with a density and a friction coefficient (`known_materials`)."""
        return known_materials(self.weight, self.force)

    @classmethod
    def from_dict(cls, data: dict, origin: str = "config") -> PipelineConfig:
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise from_validation(exc, origin, ConfigError) from None
