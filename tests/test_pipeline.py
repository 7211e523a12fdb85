"""Pipeline end to end: the shipped demo frame, synthetic scenes, bad input, step_through."""

import json
from importlib import resources

import numpy as np
import pytest

import visgrasp
from visgrasp.config import PipelineConfig
from visgrasp.detect.detector import GivenBoxesDetector
from visgrasp.errors import (
    ConfigError,
    ImageError,
    ImuError,
    NoMarkerError,
    NoTargetError,
    VisgraspError,
)
from visgrasp.pipeline import Pipeline
from visgrasp.records import Detection, GraspResult, ImuReading
from visgrasp.sim.geometry import board_texture, render_board

from helpers import pose_looking_at, rect_bbox

DATA = resources.files("visgrasp") / "data"


@pytest.fixture(scope="module")
def demo():
    return str(DATA / "demo_fpv.jpg"), ImuReading.model_validate_json(
        (DATA / "demo_imu.json").read_text()
    )


@pytest.fixture(scope="module")
def pipe():
    return Pipeline(load_default_material_classifier=False)


def synthetic(tilt=(20, 0)):
    tex, board = board_texture(rect_cm=(6.0, 10.0))
    rvec, tvec = pose_looking_at(*tilt, 45.0, (2.0, 3.0))
    cam = visgrasp.Camera.paper_default()
    img = render_board(tex, board, rvec, tvec, cam)
    return img, Detection(category="bottle", bbox_xyxy=rect_bbox(img), score=0.9)


def test_demo_frame_end_to_end(pipe, demo):
    path, imu = demo
    r = pipe.run(path, imu, material="metal")
    # the frame is tests/data/fpv/000012.jpg: a glass bottle of 8.7 x 15.2 cm (its own size)
    assert (
        r.target.category == "bottle"
        and r.material.label == "metal"
        and r.material.source == "given"
    )
    assert r.size.width_cm == pytest.approx(8.66, rel=0.15) and r.size.height_cm == pytest.approx(
        15.16, rel=0.15
    )
    assert r.weight.grams > 0 and r.plan.grasp_type.value == "cylinder"
    assert r.plan.finger_forces_n["index"] > 0 and r.plan.thumb_torque_nmm > 0
    assert set(r.timings_ms) >= {
        "marker",
        "detect",
        "target",
        "size",
        "material",
        "weight",
        "plan",
        "total",
    }
    data = json.loads(r.to_json())
    for key in ("target", "size", "material", "weight", "plan", "timings_ms", "warnings"):
        assert key in data
    assert GraspResult.from_json(r.to_json()) == r


def test_unknown_material_plans_conservatively_and_says_so(pipe, demo):
    path, imu = demo
    r = pipe.run(path, imu)
    assert r.material.source == "conservative"
    assert any("conservative material" in w for w in r.warnings)
    known = {
        m: pipe.run(path, imu, material=m).plan
        for m in ("plastic", "metal", "glass", "ceramic", "wood")
    }
    # never more force per contact than the most fragile plausible material allows
    assert max(r.plan.finger_forces_n.values()) <= min(p.force_cap_n for p in known.values()) + 1e-9
    # and it asks for at least what any known material asks for
    assert (
        r.plan.required_total_normal_n
        >= max(p.required_total_normal_n for p in known.values()) - 1e-9
    )


def test_step_through_yields_every_stage(demo):
    path, imu = demo
    pipe = Pipeline(load_default_material_classifier=False)
    names = [name for name, _ in pipe.step_through(path, imu, material="glass")]
    assert names == ["marker", "detect", "target", "size", "material", "weight", "plan", "result"]


def test_given_boxes_on_synthetic_scene():
    img, det = synthetic()
    p = Pipeline(detector=GivenBoxesDetector([det]), load_default_material_classifier=False)
    r = p.run(img, None, material="plastic")
    assert r.target == det
    assert any("no IMU" in w for w in r.warnings)


def test_no_marker_keeps_partial_result(pipe):
    img = np.full((720, 1280, 3), 120, np.uint8)
    with pytest.raises(NoMarkerError) as exc:
        pipe.run(img)
    assert exc.value.partial.image_size == (1280, 720)


def test_marker_but_no_object():
    img, _ = synthetic()
    p = Pipeline(detector=GivenBoxesDetector([]), load_default_material_classifier=False)
    with pytest.raises(NoTargetError, match="no graspable object") as exc:
        p.run(img)
    assert exc.value.partial.marker is not None


def test_bad_inputs(pipe, tmp_path):
    with pytest.raises(ImageError, match="not found"):
        pipe.run(tmp_path / "none.jpg")
    with pytest.raises(ImageError, match="at least"):
        pipe.run(np.zeros((1, 1, 3), np.uint8))
    img, det = synthetic()
    p = Pipeline(detector=GivenBoxesDetector([det]), load_default_material_classifier=False)
    with pytest.raises(ConfigError, match="unknown material 'marble'"):
        p.run(img, material="marble")
    with pytest.raises(ImuError):
        p.run(img, {"roll_deg": float("nan")})
    with pytest.raises(ImuError, match="roll_deg"):
        p.run(img, {"roll_deg": "flat"})
    with pytest.raises(ImuError, match="bogus"):
        p.run(img, {"bogus": 1.0})


def test_resized_image_rescales_intrinsics():
    import cv2

    img, det = synthetic()
    small = cv2.resize(img, (640, 360), interpolation=cv2.INTER_AREA)
    x0, y0, x1, y1 = det.bbox_xyxy
    d2 = Detection(category="bottle", bbox_xyxy=(x0 / 2, y0 / 2, x1 / 2, y1 / 2))
    p = Pipeline(detector=GivenBoxesDetector([d2]), load_default_material_classifier=False)
    full = Pipeline(detector=GivenBoxesDetector([det]), load_default_material_classifier=False).run(
        img, material="plastic"
    )
    half = p.run(small, material="plastic")
    assert any("rescaled" in w for w in half.warnings)
    assert half.size.width_cm == pytest.approx(full.size.width_cm, rel=0.05)
    strict = PipelineConfig()
    strict.camera.scale_to_image = False
    with pytest.raises(ConfigError, match="calibrated for 1280x720"):
        Pipeline(
            strict, detector=GivenBoxesDetector([d2]), load_default_material_classifier=False
        ).run(small)


def test_all_errors_are_visgrasp_errors():
    for cls in (NoMarkerError, NoTargetError, ImageError, ImuError, ConfigError):
        assert issubclass(cls, VisgraspError)


def test_mask_sizing_through_grabcut_on_synthetic_scene():
    img, det = synthetic(tilt=(25, 0))
    det = det.model_copy(update={"category": "spoon"})  # a flat object: the thin-plate shape prior
    cfg = PipelineConfig()
    cfg.sizing.method = "mask"
    cfg.sizing.plane = "marker"
    p = Pipeline(cfg, detector=GivenBoxesDetector([det]), load_default_material_classifier=False)
    r = p.run(img, material="plastic")
    assert r.size.method == "mask"
    assert r.size.width_cm == pytest.approx(6.0, rel=0.05) and r.size.height_cm == pytest.approx(
        10.0, rel=0.05
    )


class _FailingClassifier:
    def classify(self, image, target, mask=None):
        from visgrasp.errors import ImageError

        raise ImageError("crop is 8 px, under 16 px")


class _UnsureClassifier:
    def classify(self, image, target, mask=None):
        from visgrasp.records import MaterialEstimate

        return MaterialEstimate(
            label="glass",
            probabilities={"glass": 0.4, "plastic": 0.35, "metal": 0.25},
            confidence=0.4,
        )


@pytest.mark.parametrize(
    "clf, says", [(_FailingClassifier(), "could not run"), (_UnsureClassifier(), "unsure")]
)
def test_material_classifier_trouble_falls_back_to_conservative(clf, says):
    img, det = synthetic()
    p = Pipeline(detector=GivenBoxesDetector([det]), material_classifier=clf)
    r = p.run(img)
    assert r.material.source == "conservative" and any(says in w for w in r.warnings)
    if isinstance(clf, _UnsureClassifier):  # only the plausible materials are considered
        assert r.material.label in {"glass", "plastic", "metal"}


def test_shipped_material_classifier_is_used_by_default(demo):
    pytest.importorskip("torch")
    path, imu = demo
    pipe = Pipeline()
    assert pipe.material_classifier is not None, pipe.material_load_note
    r = pipe.run(path, imu)
    assert r.material.probabilities and abs(sum(r.material.probabilities.values()) - 1) < 1e-3
    assert r.material.source in ("classifier", "conservative")


def test_step_through_runs_pipeline_STAGES_in_order_and_times_each(demo):
    from visgrasp.pipeline import STAGES

    path, imu = demo
    pipe = Pipeline(load_default_material_classifier=False)
    steps = list(pipe.step_through(path, imu, material="glass"))
    assert tuple(name for name, _ in steps[:-1]) == STAGES and steps[-1][0] == "result"
    assert set(STAGES) | {"load", "total"} <= set(steps[-1][1].timings_ms)


def _marker_box(img):
    """A detection around the synthetic board's printed marker, a 'cell phone' of marker size."""
    from visgrasp.detect.marker import MarkerDetector

    m = MarkerDetector().detect_marker(img)
    xs, ys = zip(*m.corners_px)
    box = (min(xs) - 3, min(ys) - 3, max(xs) + 3, max(ys) + 3)
    return Detection(category="cell phone", bbox_xyxy=box, score=0.95)


def test_marker_only_detections_are_dropped_unless_configured():
    img, _ = synthetic()
    phone = _marker_box(img)
    p = Pipeline(detector=GivenBoxesDetector([phone]), load_default_material_classifier=False)
    with pytest.raises(NoTargetError) as e:
        p.run(img, material="plastic")
    assert e.value.partial.detections == []
    cfg = PipelineConfig()
    cfg.aruco.marker_only_max_sides = None
    keep = Pipeline(
        cfg, detector=GivenBoxesDetector([phone]), load_default_material_classifier=False
    )
    stages = dict(s for _, s in zip(range(2), keep.step_through(img, material="plastic")))
    assert stages["detect"] == [phone]


def test_size_stage_policy_lives_in_the_sizing_config():
    img, det = synthetic()
    r = Pipeline(detector=GivenBoxesDetector([det]), load_default_material_classifier=False).run(
        img, material="plastic"
    )
    assert r.size.method == "mask"  # GrabCut inside the box, then the world fit
    assert not any("size uncertainty is high" in w for w in r.warnings)
    cfg = PipelineConfig()
    cfg.sizing.segmentation = "off"
    cfg.sizing.high_uncertainty_rel = 1e-6
    r2 = Pipeline(
        cfg, detector=GivenBoxesDetector([det]), load_default_material_classifier=False
    ).run(img, material="plastic")
    assert r2.size.method == "bbox"  # no segmentation: the box itself
    assert any("size uncertainty is high" in w for w in r2.warnings)


def test_an_imu_calibration_object_is_used_as_given():
    from visgrasp.records import ImuCalibration

    cal = ImuCalibration()
    p = Pipeline(
        detector=GivenBoxesDetector([]), load_default_material_classifier=False, imu_calibration=cal
    )
    assert p.imu_calibration is cal


def test_material_load_note_is_public():
    p = Pipeline(detector=GivenBoxesDetector([]), load_default_material_classifier=False)
    assert p.material_load_note is None


def test_one_object_per_stage_and_an_all_in_one_sizer_still_serves():
    from visgrasp.detect.marker import MarkerDetector
    from visgrasp.detect.sizing import ArucoSizer
    from visgrasp.detect.target import TargetSelector

    p = Pipeline(detector=GivenBoxesDetector([]), load_default_material_classifier=False)
    assert type(p.marker_detector) is MarkerDetector and type(p.target_selector) is TargetSelector
    assert p.marker_detector is not p.sizer
    sizer = ArucoSizer(p.config.aruco, p.camera, p.config.sizing)
    q = Pipeline(
        detector=GivenBoxesDetector([]), load_default_material_classifier=False, sizer=sizer
    )
    assert q.sizer is q.marker_detector is q.target_selector is sizer
    img, det = synthetic()
    r1 = Pipeline(detector=GivenBoxesDetector([det]), load_default_material_classifier=False).run(
        img, material="plastic"
    )
    r2 = Pipeline(
        detector=GivenBoxesDetector([det]), load_default_material_classifier=False, sizer=sizer
    ).run(img, material="plastic")
    assert r1.marker == r2.marker and r1.size == r2.size and r1.selection == r2.selection
