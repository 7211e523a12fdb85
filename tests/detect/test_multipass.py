"""Marker ROI, rotation TTA and their merge: exact box mapping on hand-made images, with a detector
that reports the bounding box of the bright pixels, so every expected box is known to the pixel."""

import numpy as np
import pytest

from visgrasp.config import DetectorConfig, PipelineConfig
from visgrasp.detect.detector import GivenBoxesDetector
from visgrasp.detect.multipass import (
    MultiPassDetector,
    detect_with_marker,
    merge_detections,
    wrap_for_config,
)
from visgrasp.detect.roi import boxes_to_frame, marker_roi, marker_side_px
from visgrasp.detect.tta import (
    box_to_original,
    detections_to_original,
    rotate_image,
    rotate_image_reference,
)
from visgrasp.errors import ConfigError, DetectionError
from visgrasp.records import Detection, MaskRLE


class BrightBoxDetector:
    """One 'cup' per call: the pixel-edge box of every pixel brighter than 128, with its mask.
    Records the shape of each image it is given."""

    def __init__(self):
        self.shapes = []

    def detect(self, image_bgr):
        self.shapes.append(image_bgr.shape[:2])
        m = image_bgr[..., 0] > 128
        if not m.any():
            return []
        ys, xs = np.nonzero(m)
        box = (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))
        return [Detection(category="cup", bbox_xyxy=box, score=0.9, mask=MaskRLE.encode(m))]


def _image(w=160, h=100, rect=(30, 20, 70, 45)):
    img = np.zeros((h, w, 3), np.uint8)
    x0, y0, x1, y1 = rect
    img[y0:y1, x0:x1] = 255
    return img


def _square(cx, cy, side):
    s = side / 2
    return [(cx - s, cy - s), (cx + s, cy - s), (cx + s, cy + s), (cx - s, cy + s)]


@pytest.mark.parametrize("angle", [0, 90, 180, 270])
def test_rotated_boxes_and_masks_map_back_exactly(angle):
    img = _image()
    det = BrightBoxDetector()
    [d] = det.detect(rotate_image(img, angle))
    [back] = detections_to_original([d], angle, (160, 100))
    assert back.bbox_xyxy == (30.0, 20.0, 70.0, 45.0)
    assert np.array_equal(back.mask.decode(), img[..., 0] > 128)


def test_quarter_turn_is_counter_clockwise_and_box_mapping_is_its_inverse():
    img = _image()
    turned = rotate_image(img, 90)
    assert turned.shape[:2] == (160, 100) and turned.flags["C_CONTIGUOUS"]
    marked = img.copy()
    marked[0, 159] = (1, 2, 3)  # the top-right pixel comes to the top-left on screen
    assert tuple(rotate_image(marked, 90)[0, 0]) == (1, 2, 3)
    # a fractional box: turning the original image's box with the forward map and back is the identity
    box = (3.5, 7.25, 40.0, 90.0)
    forward = {
        90: lambda b: (b[1], 160 - b[2], b[3], 160 - b[0]),
        180: lambda b: (160 - b[2], 100 - b[3], 160 - b[0], 100 - b[1]),
        270: lambda b: (100 - b[3], b[0], 100 - b[1], b[2]),
    }
    for angle, fwd in forward.items():
        assert box_to_original(fwd(box), angle, (160, 100)) == pytest.approx(box)
    with pytest.raises(DetectionError, match="rotation must be one of"):
        rotate_image(img, 45)


@pytest.mark.parametrize("angle", [0, 90, 180, 270])
@pytest.mark.parametrize(
    "view",
    [
        lambda a: a,
        lambda a: a[37:611, 101:1099],  # an ROI crop of a frame, as the passes hand it over
        lambda a: a[::2, ::3],
        lambda a: a[..., ::-1],
        lambda a: a[..., 0],  # one channel
        lambda a: a.astype(np.float32),  # another dtype: numpy's path
    ],
)
def test_rotate_image_gives_the_numpy_reference_pixels(angle, view):
    rng = np.random.default_rng(angle)
    img = view(rng.integers(0, 256, (720, 1280, 3), dtype=np.uint8))
    new, ref = rotate_image(img, angle), rotate_image_reference(img, angle)
    assert new.dtype == ref.dtype and new.shape == ref.shape and new.flags["C_CONTIGUOUS"]
    assert np.array_equal(new, ref)


def test_marker_roi_size_position_and_clipping():
    corners = _square(640, 360, 50)
    assert marker_side_px(corners) == pytest.approx(50)
    assert marker_roi(corners, (1280, 720), 8) == (440, 160, 840, 560)
    # near the left edge the square is moved inside the frame, not shrunk
    assert marker_roi(_square(30, 360, 50), (1280, 720), 8) == (0, 160, 400, 560)
    # taller than the frame: clipped to the frame's height, still centred in x
    assert marker_roi(corners, (1280, 720), 20) == (140, 0, 1140, 720)
    with pytest.raises(DetectionError, match="4 finite"):
        marker_roi([(0, 0), (1, 1)], (1280, 720), 8)


def test_roi_boxes_shift_exactly_and_cut_boxes_are_dropped():
    roi = (100, 50, 300, 250)
    inside = Detection(category="cup", bbox_xyxy=(10.0, 20.5, 60.0, 80.0), score=0.8)
    cut = Detection(
        category="bowl", bbox_xyxy=(150.0, 20.0, 200.0, 80.0), score=0.9
    )  # right crop edge
    out = boxes_to_frame([inside, cut], roi, (1280, 720))
    assert [d.bbox_xyxy for d in out] == [(110.0, 70.5, 160.0, 130.0)]
    assert len(boxes_to_frame([inside, cut], roi, (1280, 720), drop_cut=False)) == 2
    # a crop edge that is also the frame edge does not cut anything
    at_frame_edge = Detection(category="cup", bbox_xyxy=(0.0, 20.0, 50.0, 80.0))
    assert boxes_to_frame([at_frame_edge], (0, 50, 200, 250), (1280, 720))[0].bbox_xyxy == (
        0.0,
        70.0,
        50.0,
        130.0,
    )


def test_merge_is_class_aware_nms():
    a = Detection(category="cup", bbox_xyxy=(0, 0, 100, 100), score=0.9)
    a2 = Detection(
        category="cup", bbox_xyxy=(2, 2, 100, 100), score=0.8
    )  # same object, lower score
    b = Detection(category="bowl", bbox_xyxy=(1, 1, 100, 100), score=0.7)  # same place, other class
    c = Detection(category="cup", bbox_xyxy=(200, 0, 300, 100), score=0.95)
    merged = merge_detections([[a, b], [a2, c]], nms_iou=0.5)
    assert merged == [c, a, b]
    assert merge_detections([[a, b], [a2, c]], nms_iou=0.5, max_detections=2) == [c, a]
    assert merge_detections([[], []], 0.5) == []


@pytest.mark.parametrize("angles", [[], [90], [90, 270], [180]])
@pytest.mark.parametrize("mode", ["off", "add", "only"])
def test_multipass_finds_the_exact_box_in_every_mode(mode, angles):
    img = np.zeros((720, 1280, 3), np.uint8)
    img[300:420, 500:590] = 255  # the object, left of the marker
    marker = _square(650, 360, 40)
    base = BrightBoxDetector()
    det = MultiPassDetector(
        base,
        DetectorConfig(roi=mode, roi_marker_sides=8, tta_rotations_deg=angles, tta_when="always"),
    )
    [d] = det.detect(img, marker_corners_px=marker)
    assert d.bbox_xyxy == (500.0, 300.0, 590.0, 420.0)
    assert np.array_equal(d.mask.decode(), img[..., 0] > 128)
    n_rot = 1 + len(angles)
    expected = {"off": ["full"], "add": ["full", "roi"], "only": ["roi"]}[mode]
    assert det.last_passes == [f"{p}@{a}" for a in (0, *angles) for p in expected]
    roi_shape = (320, 320)  # 8 sides of 40 px
    assert (roi_shape in base.shapes) == (mode != "off")
    assert len(base.shapes) == n_rot * len(expected)


def test_rotations_run_only_when_the_upright_pass_finds_nothing():
    img = np.zeros((720, 1280, 3), np.uint8)
    img[300:420, 500:590] = 255
    marker = _square(650, 360, 40)

    class UprightBlind(BrightBoxDetector):  # sees the object only in images taller than wide
        def detect(self, image_bgr):
            dets = super().detect(image_bgr)
            return dets if image_bgr.shape[0] > image_bgr.shape[1] else []

    cfg = DetectorConfig(
        roi="add", roi_marker_sides=8, tta_rotations_deg=[90, 270], tta_when="empty"
    )
    det = MultiPassDetector(UprightBlind(), cfg)
    [d] = det.detect(img, marker_corners_px=marker)
    assert d.bbox_xyxy == (500.0, 300.0, 590.0, 420.0)
    assert det.last_passes == [
        "full@0",
        "roi@0",
        "full@90",
        "roi@90",
    ]  # 270 not needed: 90 found it
    seeing = MultiPassDetector(BrightBoxDetector(), cfg)
    assert len(seeing.detect(img, marker_corners_px=marker)) == 1
    assert seeing.last_passes == ["full@0", "roi@0"]


def test_wrapper_applies_its_own_per_class_thresholds():
    dets = [
        Detection(category="cup", bbox_xyxy=(0, 0, 10, 10), score=0.6),
        Detection(category="bowl", bbox_xyxy=(20, 0, 30, 10), score=0.6),
    ]
    cfg = DetectorConfig(roi="off", tta_rotations_deg=[], class_thresholds={"bowl": 0.5})
    out = MultiPassDetector(GivenBoxesDetector(dets), cfg).detect(np.zeros((50, 50, 3), np.uint8))
    assert [d.category for d in out] == ["bowl"]


def test_roi_only_falls_back_to_the_full_frame_without_a_marker():
    det = MultiPassDetector(BrightBoxDetector(), DetectorConfig(roi="only"))
    [d] = det.detect(_image())
    assert d.bbox_xyxy == (30.0, 20.0, 70.0, 45.0) and det.last_passes == ["full@0"]
    with pytest.raises(DetectionError, match="HxWx3"):
        det.detect(np.zeros((10, 10), np.uint8))


def test_wrapping_and_dispatch():
    base = GivenBoxesDetector([Detection(category="cup", bbox_xyxy=(1, 2, 30, 40))])
    assert wrap_for_config(base, DetectorConfig(roi="off", tta_rotations_deg=[])) is base
    assert isinstance(
        wrap_for_config(base, DetectorConfig()), MultiPassDetector
    )  # the default uses ROI + TTA
    wrapped = wrap_for_config(base, DetectorConfig(roi="add"))
    assert isinstance(wrapped, MultiPassDetector)
    img = np.zeros((100, 100, 3), np.uint8)
    assert detect_with_marker(base, img, _square(50, 50, 10)) == base.detections
    assert len(detect_with_marker(wrapped, img, _square(50, 50, 10))) == 1


def test_per_class_thresholds_are_validated_and_applied(tmp_path):
    cfg = DetectorConfig(score_threshold=0.75, class_thresholds={"bowl": 0.5, "fork": 0.9})
    assert cfg.threshold_for("bowl") == 0.5 and cfg.threshold_for("cup") == 0.75
    assert cfg.lowest_threshold() == 0.5
    bad = tmp_path / "bad.toml"
    bad.write_text("[detector.class_thresholds]\ncup = 1.5\n")
    with pytest.raises(ConfigError, match="class_thresholds"):
        PipelineConfig.load(bad)
    bad.write_text('[detector]\nroi = "sideways"\n')
    with pytest.raises(ConfigError, match="roi"):
        PipelineConfig.load(bad)


def test_pipeline_hands_the_found_marker_to_a_marker_aware_detector(fpv_sample):
    from visgrasp.pipeline import Pipeline

    class Spy:
        uses_marker = True

        def __init__(self):
            self.corners = None

        def detect(self, image_bgr, marker_corners_px=None):
            self.corners = marker_corners_px
            return []

    spy = Spy()
    pipe = Pipeline(detector=spy, load_default_material_classifier=False)
    stages = dict(
        s for _, s in zip(range(2), pipe.step_through(fpv_sample.image_bgr))
    )  # marker, detect
    assert np.allclose(spy.corners, stages["marker"].corners_px)
    assert np.allclose(spy.corners, fpv_sample.annotation.marker.corners_px, atol=1.5)
