"""The learned FPV detector: exact decoding and box mapping on hand-made head outputs, score
calibration, the union with another detector, and the shipped head on committed FPV frames."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from visgrasp.config import DetectorConfig
from visgrasp.detect.detector import GivenBoxesDetector
from visgrasp.detect.learned import (
    CLASSES,
    STRIDE,
    InputTransform,
    UnionDetector,
    calibrate,
    decode,
    preprocess,
    preprocess_reference,
)
from visgrasp.errors import DetectionError, WeightsFileError
from visgrasp.records import Detection

from helpers import marker_at_corners

FPV = Path(__file__).resolve().parents[1] / "data" / "fpv"


@pytest.mark.parametrize(
    "wh, long_px, expect",
    [
        ((1280, 720), 384, (384, 224)),
        ((1000, 720), 384, (384, 288)),
        ((720, 720), 384, (384, 384)),
        ((300, 900), 384, (128, 384)),
        ((10, 10), 384, (384, 384)),
        ((2000, 20), 384, (384, 32)),
    ],
)
def test_input_transform_sizes_are_multiples_of_32(wh, long_px, expect):
    tf = InputTransform.fit(*wh, long_px)
    assert (tf.input_w, tf.input_h) == expect


def test_input_transform_maps_boxes_back_exactly():
    tf = InputTransform.fit(1000, 720, 384)  # 384 x 288: x scale 1000/384, y scale 2.5
    out = tf.to_image(np.array([[0.0, 0.0, 384.0, 288.0], [38.4, 28.8, 76.8, 57.6]]))
    np.testing.assert_allclose(out, [[0, 0, 1000, 720], [100, 72, 200, 144]], rtol=0, atol=1e-9)


def test_input_transform_rejects_an_empty_image():
    with pytest.raises(DetectionError, match="positive"):
        InputTransform.fit(0, 10, 384)


def _outputs(k=3, h=6, w=8):
    return (
        np.zeros((k, h, w), np.float32),
        np.zeros((2, h, w), np.float32),
        np.zeros((2, h, w), np.float32),
    )


def test_decode_a_hand_made_peak_exactly():
    heat, size, off = _outputs()
    heat[1, 2, 3] = 0.9
    heat[1, 2, 4] = 0.8  # beside the peak in the same class: not a peak
    heat[2, 2, 4] = 0.7  # same cell in another class: a peak of its own
    off[:, 2, 3] = (0.25, 0.5)
    size[:, 2, 3] = (math.log(2.0), math.log(3.0))
    boxes, scores, cls = decode(heat, size, off, threshold=0.5)
    assert cls.tolist() == [1, 2]
    np.testing.assert_allclose(scores, [0.9, 0.7], rtol=1e-6)
    # centre (3.25, 2.5) cells = (26, 20) px; 2 x 3 cells = 16 x 24 px
    np.testing.assert_allclose(boxes[0], [18.0, 8.0, 34.0, 32.0], atol=1e-5)
    # the second peak: offset 0, size 1 cell, centred on the corner of cell (2, 4)
    np.testing.assert_allclose(
        boxes[1], [4 * STRIDE - 4, 2 * STRIDE - 4, 4 * STRIDE + 4, 2 * STRIDE + 4], atol=1e-5
    )


def test_decode_threshold_topk_and_plateaus():
    heat, size, off = _outputs()
    heat[0, 0, 0] = 0.4
    heat[0, 5, 7] = 0.95
    heat[0, 3, 1] = heat[0, 3, 2] = 0.6  # a plateau: both cells are maxima of their neighbourhood
    boxes, scores, _cls = decode(heat, size, off, threshold=0.5)
    assert scores.tolist() == pytest.approx([0.95, 0.6, 0.6])
    boxes, scores, _ = decode(heat, size, off, threshold=0.5, max_det=1)
    assert len(boxes) == 1 and scores[0] == pytest.approx(0.95)
    assert decode(heat, size, off, threshold=0.99)[0].shape == (0, 4)


def test_decode_rejects_mismatched_outputs():
    heat, size, off = _outputs()
    with pytest.raises(DetectionError, match="do not fit"):
        decode(heat, size[:, :3], off, 0.5)


def test_decoded_boxes_map_to_the_frame_through_the_transform():
    """A peak on the input grid of a 1280x720 frame lands on the frame pixels it stands for."""
    tf = InputTransform.fit(1280, 720, 384)  # 384 x 224, cells 48 x 28
    heat, size, off = _outputs(1, 28, 48)
    heat[0, 10, 20] = 0.9
    size[:, 10, 20] = (math.log(4.0), math.log(8.0))  # 32 x 64 input px
    boxes, _, _ = decode(heat, size, off, 0.5)
    frame = tf.to_image(boxes)[0]
    sx, sy = 1280 / 384, 720 / 224
    np.testing.assert_allclose(
        frame, [(160 - 16) * sx, (80 - 32) * sy, (160 + 16) * sx, (80 + 32) * sy], atol=1e-6
    )


def test_preprocess_layout_and_range():
    img = np.zeros((720, 1280, 3), np.uint8)
    img[..., 2] = 255  # red in BGR
    x = preprocess(img, InputTransform.fit(1280, 720, 384))
    assert x.shape == (1, 3, 224, 384) and x.dtype == np.float32
    assert x[0, 0].min() == pytest.approx(1.0) and x[0, 2].max() == pytest.approx(-1.0)  # RGB order


@pytest.mark.parametrize(
    "shape, long_px, view",
    [
        ((720, 1280, 3), 384, False),  # shrunk (INTER_AREA)
        ((200, 150, 3), 640, False),  # enlarged (INTER_LINEAR)
        ((256, 384, 3), 384, False),  # already the input size: no resize
        ((720, 1280, 3), 640, True),  # a crop view of a frame, as the ROI passes hand it over
    ],
)
def test_preprocess_looks_up_the_reference_arithmetic_bit_for_bit(shape, long_px, view):
    rng = np.random.default_rng(sum(shape) + long_px)
    img = rng.integers(0, 256, shape, dtype=np.uint8)
    img[0, :3] = [[0, 0, 0], [255, 255, 255], [1, 128, 254]]  # the table's ends are in it
    if view:
        img = img[37:611, 101:1099]
    tf = InputTransform.fit(img.shape[1], img.shape[0], long_px)
    new, ref = preprocess(img, tf), preprocess_reference(img, tf)
    assert new.shape == ref.shape == (1, 3, tf.input_h, tf.input_w)
    assert new.dtype == ref.dtype == np.float32 and new.flags["C_CONTIGUOUS"]
    assert np.array_equal(new.view(np.uint32), ref.view(np.uint32))
    # a float image keeps the arithmetic path
    f = img.astype(np.float64)
    assert np.array_equal(preprocess(f, tf), preprocess_reference(f, tf))


def test_calibration_is_monotone_and_the_floor_inverts_it():
    from visgrasp.detect.learned import LearnedFpvDetector

    raw = np.linspace(0.01, 0.99, 50)
    cal = calibrate(raw, 2.0, 1.0)
    assert np.all(np.diff(cal) > 0)
    det = LearnedFpvDetector.__new__(LearnedFpvDetector)
    det.config, det.platt = DetectorConfig(score_threshold=0.75), (2.0, 1.0)
    assert calibrate(np.array([det._raw_floor()]), 2.0, 1.0)[0] == pytest.approx(0.75)


def test_union_merges_by_class_aware_nms():
    a = GivenBoxesDetector([Detection(category="cup", bbox_xyxy=(0, 0, 10, 10), score=0.9)])
    b = GivenBoxesDetector(
        [
            Detection(
                category="cup", bbox_xyxy=(1, 0, 11, 10), score=0.8
            ),  # the same cup: suppressed
            Detection(category="bowl", bbox_xyxy=(1, 0, 11, 10), score=0.8),  # another class: kept
            Detection(category="cup", bbox_xyxy=(50, 50, 60, 60), score=0.85),
        ]
    )
    out = UnionDetector([a, b]).detect(np.zeros((100, 100, 3), np.uint8))
    assert [(d.category, d.score) for d in out] == [("cup", 0.9), ("cup", 0.85), ("bowl", 0.8)]
    with pytest.raises(DetectionError, match="at least one"):
        UnionDetector([])


def test_a_missing_or_foreign_head_file_is_one_line(tmp_path):
    pytest.importorskip("torch")
    from visgrasp.detect.learned import LearnedFpvDetector

    with pytest.raises(WeightsFileError, match="cannot load detector head") as e:
        LearnedFpvDetector(weights_path=tmp_path / "nope.pt")
    assert "\n" not in str(e.value)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(WeightsFileError, match="bad.pt"):
        LearnedFpvDetector(weights_path=bad)


class _Recorder:
    """A fake detector that records the image shapes it saw and returns fixed boxes."""

    def __init__(self, dets):
        self.dets, self.shapes = list(dets), []

    def detect(self, image_bgr, long_px=None):
        self.shapes.append(image_bgr.shape[:2])
        return list(self.dets)


def test_marker_gated_union_is_the_ssd_alone_without_a_marker():
    from visgrasp.detect.multipass import MarkerGatedUnion

    ssd = _Recorder([])
    head = _Recorder([Detection(category="cup", bbox_xyxy=(10, 10, 30, 30), score=0.9)])
    det = MarkerGatedUnion(ssd, head, DetectorConfig(photo_check="off"))
    assert det.detect(np.zeros((100, 200, 3), np.uint8)) == []
    assert head.shapes == [] and ssd.shapes == [(100, 200), (200, 100), (200, 100)]  # SSD's TTA ran
    # with the photo check (the default, tests/detect/test_photo_check.py) the SSD's weak passes
    # run as well; the head still never does
    det = MarkerGatedUnion(ssd, head, DetectorConfig())
    assert det.detect(np.zeros((100, 200, 3), np.uint8)) == [] and head.shapes == []


def test_marker_gated_union_pools_the_head_roi_pass_with_the_ssd():
    from visgrasp.detect.multipass import MarkerGatedUnion

    ssd = _Recorder([Detection(category="bowl", bbox_xyxy=(5, 5, 15, 15), score=0.8)])
    head = _Recorder([Detection(category="cup", bbox_xyxy=(10, 10, 30, 30), score=0.9)])
    cfg = DetectorConfig(
        roi_marker_sides=10,
        learned_roi_marker_sides=None,
        learned_zoom_passes=[],
        photo_check_head=False,
    )
    det = MarkerGatedUnion(ssd, head, cfg)
    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker: a 100 x 100 ROI
    out = det.detect(np.zeros((100, 300, 3), np.uint8), marker_corners_px=corners)
    assert head.shapes == [(100, 100)]  # the ROI only, upright only
    assert det.last_passes == ["roi@0", "head:roi@0"]
    assert ssd.shapes == [(100, 100)]  # the SSD found a bowl upright: no rotated passes
    # boxes shifted from the ROI (x0 = 45) to the frame, best score first
    assert [(d.category, d.bbox_xyxy) for d in out] == [
        ("cup", (55, 10, 75, 30)),
        ("bowl", (50, 5, 60, 15)),
    ]


def test_marker_gated_head_first_runs_the_ssd_only_when_the_head_keeps_nothing():
    from visgrasp.detect.multipass import MarkerGatedUnion

    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker: a 100 x 100 ROI at x 45
    img = np.zeros((100, 300, 3), np.uint8)
    cfg = DetectorConfig(
        roi_marker_sides=10,
        learned_roi_marker_sides=None,
        learned_policy="head-first",
        learned_zoom_passes=[],
    )
    ssd = _Recorder([Detection(category="bowl", bbox_xyxy=(5, 5, 15, 15), score=0.8)])
    head = _Recorder([Detection(category="cup", bbox_xyxy=(10, 10, 30, 30), score=0.9)])
    det = MarkerGatedUnion(ssd, head, cfg)
    out = det.detect(img, marker_corners_px=corners)
    assert ssd.shapes == [] and det.last_passes == ["head:roi@0"]
    assert [(d.category, d.bbox_xyxy) for d in out] == [("cup", (55, 10, 75, 30))]
    # a head detection under the threshold is not kept: the SSD runs and is pooled
    weak = _Recorder([Detection(category="cup", bbox_xyxy=(10, 10, 30, 30), score=0.3)])
    det = MarkerGatedUnion(ssd, weak, cfg)
    out = det.detect(img, marker_corners_px=corners)
    assert ssd.shapes == [(100, 100)] and det.last_passes == ["roi@0", "head:roi@0"]
    assert [d.category for d in out] == ["bowl"]
    # without a marker it is the SSD alone, as with "union"
    ssd.shapes.clear()
    assert [d.category for d in det.detect(img)] == ["bowl"] and weak.shapes == [(100, 100)]


def test_marker_gated_union_can_give_the_head_its_own_roi_size():
    from visgrasp.detect.multipass import MarkerGatedUnion

    ssd = _Recorder([Detection(category="bowl", bbox_xyxy=(5, 5, 15, 15), score=0.8)])
    head = _Recorder([])
    cfg = DetectorConfig(roi_marker_sides=10, learned_roi_marker_sides=6, learned_zoom_passes=[])
    det = MarkerGatedUnion(ssd, head, cfg)
    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker
    det.detect(np.zeros((100, 300, 3), np.uint8), marker_corners_px=corners)
    assert ssd.shapes == [(100, 100)] and head.shapes == [(60, 60)]


def test_marker_gated_union_keeps_the_ssd_box_where_both_see_the_object():
    from visgrasp.detect.multipass import MarkerGatedUnion

    # the SSD's bowl (ROI px 5-15) and the head's tighter, surer bowl on it; the head's cup alone
    ssd = _Recorder([Detection(category="bowl", bbox_xyxy=(5, 5, 15, 15), score=0.8)])
    head = _Recorder(
        [
            Detection(category="bowl", bbox_xyxy=(6, 6, 15, 15), score=0.99),
            Detection(category="cup", bbox_xyxy=(30, 30, 50, 50), score=0.9),
        ]
    )
    cfg = DetectorConfig(roi_marker_sides=10, learned_roi_marker_sides=None)
    det = MarkerGatedUnion(ssd, head, cfg)
    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # the ROI starts at x = 45
    out = det.detect(np.zeros((100, 300, 3), np.uint8), marker_corners_px=corners)
    assert [(d.category, d.bbox_xyxy, d.score) for d in out] == [
        ("cup", (75, 30, 95, 50), 0.9),
        ("bowl", (50, 5, 60, 15), 0.8),
    ]


class _HeadRecorder(_Recorder):
    learned_head = True  # as LearnedFpvDetector: wrappers apply detector.learned_threshold


def test_the_head_keeps_its_own_threshold_and_the_ssd_the_papers():
    from visgrasp.detect.multipass import MarkerGatedUnion

    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker: a 100 x 100 ROI at x 45
    img = np.zeros((100, 300, 3), np.uint8)
    ssd = _Recorder([Detection(category="bowl", bbox_xyxy=(5, 5, 15, 15), score=0.7)])
    head = _Recorder([Detection(category="cup", bbox_xyxy=(30, 30, 50, 50), score=0.65)])
    own = dict(roi_marker_sides=10, learned_roi_marker_sides=None, score_threshold=0.75)
    own.update(learned_fallback_threshold=None, learned_fallback_full_frame="off")  # no fallbacks
    det = MarkerGatedUnion(ssd, head, DetectorConfig(**own, learned_threshold=0.6))
    out = det.detect(img, marker_corners_px=corners)
    assert [(d.category, d.score) for d in out] == [("cup", 0.65)]  # the SSD's 0.7 < 0.75
    assert det.ssd.config.score_threshold == 0.75  # and without a marker the SSD alone, at 0.75
    assert [d.category for d in det.detect(img)] == []
    # None: the head uses score_threshold like every other detector
    det = MarkerGatedUnion(ssd, head, DetectorConfig(**own, learned_threshold=None))
    assert det.detect(img, marker_corners_px=corners) == []
    # a class threshold still names an exception for the head
    cfg = DetectorConfig(**own, learned_threshold=0.6, class_thresholds={"cup": 0.7})
    assert MarkerGatedUnion(ssd, head, cfg).detect(img, marker_corners_px=corners) == []


def test_any_wrapper_of_the_head_applies_the_heads_threshold():
    from visgrasp.detect.multipass import wrap_for_config

    dets = [Detection(category="cup", bbox_xyxy=(0, 0, 10, 10), score=0.5)]
    cfg = DetectorConfig(roi="off", tta_rotations_deg=[90], learned_threshold=0.45)
    img = np.zeros((50, 50, 3), np.uint8)
    assert [d.score for d in wrap_for_config(_HeadRecorder(dets), cfg).detect(img)] == [0.5]
    assert wrap_for_config(_Recorder(dets), cfg).detect(img) == []  # another detector: 0.75


def test_the_head_threshold_is_validated_and_defaults_below_the_papers():
    d = DetectorConfig()
    assert d.learned_threshold is not None and d.learned_threshold < d.score_threshold == 0.75
    assert DetectorConfig(learned_threshold=None).head_config().score_threshold == 0.75
    assert DetectorConfig(learned_threshold=0.3).head_config().score_threshold == 0.3
    for bad in (1.5, -0.1, float("nan"), True):
        with pytest.raises(ValueError):
            DetectorConfig(learned_threshold=bad)


def test_a_bad_head_threshold_in_a_config_file_names_the_field(tmp_path):
    from visgrasp.config import PipelineConfig
    from visgrasp.errors import ConfigError

    p = tmp_path / "bad.toml"
    p.write_text("[detector]\nlearned_threshold = 2.0\n")
    with pytest.raises(ConfigError, match="detector.learned_threshold"):
        PipelineConfig.load(p)
    p.write_text("[detector]\nlearned_threshold = 0.4\n")
    assert PipelineConfig.load(p).detector.learned_threshold == 0.4


def test_merge_groups_sums_overlapping_peaks_of_a_group_only():
    from visgrasp.detect.learned import CLASSES, merge_groups

    k = CLASSES.index
    boxes = np.array(
        [
            [0, 0, 100, 20],  # spoon 0.25
            [2, 0, 100, 20],  # fork 0.2 on it: absorbed
            [0, 0, 100, 20],  # cup 0.9 on it: another category, not in the group
            [1, 0, 100, 20],  # spoon 0.1 on it: the same category, left to NMS
            [300, 0, 400, 20],  # fork 0.3 elsewhere
            [500, 0, 600, 20],  # fork 0.7
            [500, 0, 600, 21],  # spoon 0.6 on it: absorbed, the sum capped at 1
        ],
        float,
    )
    scores = np.array([0.25, 0.2, 0.9, 0.1, 0.3, 0.7, 0.6])
    cls = np.array([k("spoon"), k("fork"), k("cup"), k("spoon"), k("fork"), k("fork"), k("spoon")])
    b, s, c = merge_groups(boxes, scores, cls, CLASSES, [["spoon", "fork"]], 0.5)
    got = sorted((CLASSES[i], round(float(v), 6), tuple(bb)) for i, v, bb in zip(c, s, b))
    assert got == sorted(
        [
            ("spoon", 0.45, (0, 0, 100, 20)),
            ("cup", 0.9, (0, 0, 100, 20)),
            ("spoon", 0.1, (1, 0, 100, 20)),
            ("fork", 0.3, (300, 0, 400, 20)),
            ("fork", 1.0, (500, 0, 600, 20)),
        ]
    )
    # no groups, or boxes that do not overlap enough: unchanged
    b2, s2, _ = merge_groups(boxes, scores, cls, CLASSES, [], 0.5)
    assert np.array_equal(b2, boxes) and np.array_equal(s2, scores)
    assert len(merge_groups(boxes, scores, cls, CLASSES, [["spoon", "fork"]], 0.99)[1]) == 7


class _HandMadeHead:
    """LearnedFpvDetector.detect on hand-made head outputs (identity calibration)."""

    @staticmethod
    def make(cfg, heat):
        from visgrasp.detect.learned import CLASSES, LearnedFpvDetector

        det = LearnedFpvDetector.__new__(LearnedFpvDetector)
        det.config, det.platt, det.classes, det.long_px = cfg.head_config(), (1.0, 0.0), CLASSES, 64
        size = np.zeros((2, *heat.shape[1:]), np.float32)
        off = np.zeros_like(size)
        det.raw = lambda img, long_px=None: (InputTransform.fit(64, 64, 64), heat, size, off)
        return det


def test_the_head_scores_a_spoon_or_fork_by_both_peaks_before_its_threshold():
    from visgrasp.detect.learned import CLASSES

    heat = np.zeros((len(CLASSES), 8, 8), np.float32)
    heat[CLASSES.index("spoon"), 3, 3] = 0.25  # under the head's 0.4 on its own
    heat[CLASSES.index("fork"), 3, 3] = 0.2
    heat[CLASSES.index("cup"), 6, 6] = 0.3  # not a group: under 0.4, dropped
    img = np.zeros((64, 64, 3), np.uint8)
    out = _HandMadeHead.make(DetectorConfig(), heat).detect(img)
    assert [(d.category, round(d.score, 6)) for d in out] == [("spoon", 0.45)]
    assert _HandMadeHead.make(DetectorConfig(learned_merge_groups=[]), heat).detect(img) == []


def test_the_head_has_its_own_class_thresholds():
    d = DetectorConfig()
    assert d.head_config().threshold_for("wine glass") == 0.2  # the shipped default
    assert d.threshold_for("wine glass") == 0.75  # the SSD keeps the paper's
    cfg = DetectorConfig(
        class_thresholds={"cup": 0.7, "bowl": 0.9}, learned_class_thresholds={"bowl": 0.3}
    )
    head = cfg.head_config()
    assert (head.threshold_for("cup"), head.threshold_for("bowl")) == (0.7, 0.3)
    assert head.threshold_for("bottle") == cfg.learned_threshold
    assert head.head_config() == head  # applying it twice changes nothing
    assert cfg.threshold_for("bowl") == 0.9
    with pytest.raises(ValueError, match="learned_class_thresholds"):
        DetectorConfig(learned_class_thresholds={"cup": 1.5})
    with pytest.raises(ValueError, match="two categories"):
        DetectorConfig(learned_merge_groups=[["spoon", "spoon"]])


def test_marker_gated_union_gives_an_ssd_box_of_a_category_the_head_lacks_the_heads():
    from visgrasp.detect.multipass import MarkerGatedUnion

    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker: a 100 x 100 ROI at x 45
    img = np.zeros((100, 300, 3), np.uint8)
    ssd = _Recorder(
        [
            Detection(category="vase", bbox_xyxy=(5, 5, 25, 45), score=0.9),
            Detection(category="bowl", bbox_xyxy=(60, 60, 90, 80), score=0.8),
            Detection(category="knife", bbox_xyxy=(40, 5, 50, 30), score=0.8),
        ]
    )
    head = _Recorder(
        [
            Detection(category="bottle", bbox_xyxy=(6, 6, 24, 44), score=0.5),
            Detection(category="cup", bbox_xyxy=(61, 60, 90, 80), score=0.95),
        ]
    )
    head.classes = ("bottle", "cup", "bowl")
    cfg = DetectorConfig(
        roi_marker_sides=10, learned_roi_marker_sides=None, learned_relabel_known_iou=None
    )
    out = MarkerGatedUnion(ssd, head, cfg).detect(img, marker_corners_px=corners)
    got = sorted((d.category, d.bbox_xyxy, d.score) for d in out)
    # the vase is the head's bottle, in the SSD's box at the SSD's score; without
    # learned_relabel_known_iou the head's cup does not overrule the SSD's bowl (a category the
    # head knows): both stay; no head box on the knife
    assert got == sorted(
        [
            ("bottle", (50, 5, 70, 45), 0.9),
            ("bowl", (105, 60, 135, 80), 0.8),
            ("cup", (106, 60, 135, 80), 0.95),
            ("knife", (85, 5, 95, 30), 0.8),
        ]
    )
    # by default the head, surer, gives the SSD's bowl box its cup (relabel_known)
    on = cfg.model_copy(update={"learned_relabel_known_iou": 0.5})
    out = MarkerGatedUnion(ssd, head, on).detect(img, marker_corners_px=corners)
    assert ("cup", (105, 60, 135, 80), 0.8) in [(d.category, d.bbox_xyxy, d.score) for d in out]
    assert "bowl" not in {d.category for d in out}
    off = cfg.model_copy(update={"learned_relabel_unknown": False})
    out = MarkerGatedUnion(ssd, head, off).detect(img, marker_corners_px=corners)
    assert "vase" in {d.category for d in out}


class _ScaledRecorder(_Recorder):
    """A fake head that also records the input long side each pass asked it for."""

    def __init__(self, dets):
        super().__init__(dets)
        self.long_px: list[int | None] = []

    def detect(self, image_bgr, long_px=None):
        self.long_px.append(long_px)
        return super().detect(image_bgr)


def test_marker_gated_union_runs_the_head_at_its_own_input_size_and_zoom_passes():
    from visgrasp.detect.multipass import MarkerGatedUnion

    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker
    img = np.zeros((100, 300, 3), np.uint8)
    ssd = _Recorder([])
    head = _ScaledRecorder([Detection(category="cup", bbox_xyxy=(10, 10, 30, 30), score=0.9)])
    # by default: the ROI pass at the head's own size, and one zoom pass at 640 px on 22 sides
    # (in a worker thread beside it: in either order) when the zoom gate is off; the photo
    # check's relabel of head-only boxes off (tests/detect/test_photo_check.py's)
    every = DetectorConfig(learned_zoom_gate=None, photo_check_head=False)
    MarkerGatedUnion(ssd, head, every).detect(img, marker_corners_px=corners)
    assert sorted(head.long_px, key=str) == [640, None] and head.shapes == [(100, 220)] * 2
    head.long_px.clear(), head.shapes.clear()
    # the default gate: a cup and no spoon or fork in the ROI pass, so no zoom pass
    gated = DetectorConfig(photo_check_head=False)
    MarkerGatedUnion(ssd, head, gated).detect(img, marker_corners_px=corners)
    assert head.long_px == [None]
    head.long_px.clear(), head.shapes.clear()
    base = DetectorConfig(
        roi_marker_sides=10,
        learned_roi_marker_sides=None,
        learned_zoom_passes=[],
        parallel_passes=False,  # the passes in turn: their order below is the config's
        photo_check_head=False,
        learned_zoom_gate=None,
    )
    MarkerGatedUnion(ssd, head, base).detect(img, marker_corners_px=corners)
    assert head.long_px == [None]  # the head's own size unless the config names one
    head.long_px.clear(), head.shapes.clear()
    cfg = base.model_copy(
        update={
            "learned_input_long_px": 512,
            "learned_zoom_passes": [(6.0, 640)],
            "learned_zoom_categories": [],
        }
    )
    det = MarkerGatedUnion(ssd, head, cfg)
    out = det.detect(img, marker_corners_px=corners)
    assert head.long_px == [512, 640] and head.shapes == [(100, 100), (60, 60)]
    assert det.last_passes[-2:] == ["head:roi@0", "head-zoom0:roi@0"]
    # the zoom pass's box (ROI x0 = 65, y0 = 15) and the main pass's (x0 = 45, y0 = 0) do not
    # overlap: both kept, best score first (equal scores: the main pass's first)
    assert [d.bbox_xyxy for d in out] == [(55, 10, 75, 30), (75, 25, 95, 45)]
    # the same box from both passes is one detection after NMS
    one = _ScaledRecorder([Detection(category="cup", bbox_xyxy=(20, 20, 60, 60), score=0.9)])
    cfg = base.model_copy(update={"learned_zoom_passes": [(10.0, 640)]})
    assert len(MarkerGatedUnion(ssd, one, cfg).detect(img, marker_corners_px=corners)) == 1
    with pytest.raises(ValueError):
        DetectorConfig(learned_zoom_passes=[(6.0, 16)])
    with pytest.raises(ValueError):
        DetectorConfig(learned_input_long_px=0)


def test_cross_class_suppression_keeps_the_more_confident_label_of_one_object():
    from visgrasp.detect.multipass import MarkerGatedUnion, cross_class_suppress

    cup = Detection(category="cup", bbox_xyxy=(0, 0, 100, 100), score=0.92)
    bowl = Detection(category="bowl", bbox_xyxy=(2, 0, 100, 98), score=0.99)
    fork = Detection(category="fork", bbox_xyxy=(40, 40, 60, 90), score=0.5)  # inside, IoU 0.1
    spoon = Detection(category="spoon", bbox_xyxy=(200, 0, 220, 80), score=0.3)
    assert cross_class_suppress([cup, bowl, fork, spoon], 0.7) == [bowl, fork, spoon]
    assert cross_class_suppress([cup, bowl], 1.0) == [cup, bowl]  # IoU under 1: both kept
    assert cross_class_suppress([], 0.5) == []
    # in the union: the SSD's cup and the head's bowl on one object -> the bowl alone
    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker: ROI x0 = 45
    img = np.zeros((100, 300, 3), np.uint8)
    ssd = _Recorder([Detection(category="cup", bbox_xyxy=(5, 5, 55, 55), score=0.92)])
    head = _Recorder([Detection(category="bowl", bbox_xyxy=(6, 5, 55, 55), score=0.99)])
    base = DetectorConfig(roi_marker_sides=10, learned_roi_marker_sides=None)
    both = MarkerGatedUnion(ssd, head, base).detect(img, marker_corners_px=corners)
    assert sorted(d.category for d in both) == ["bowl", "cup"]
    cfg = base.model_copy(update={"cross_class_iou": 0.7})
    one = MarkerGatedUnion(ssd, head, cfg).detect(img, marker_corners_px=corners)
    assert [d.category for d in one] == ["bowl"]
    # without a marker the SSD is alone and nothing is suppressed
    ssd2 = _Recorder([cup, bowl])
    assert len(MarkerGatedUnion(ssd2, head, cfg).detect(img)) == 2


def test_a_zoom_pass_adds_no_part_of_an_object_the_roi_pass_found():
    from visgrasp.detect.multipass import MarkerGatedUnion

    class _PerSize(_Recorder):
        def __init__(self, by_px):
            super().__init__([])
            self.by_px = by_px

        def detect(self, image_bgr, long_px=None):
            return list(self.by_px[long_px])

    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker: ROI x0 = 45
    img = np.zeros((100, 300, 3), np.uint8)
    spoon = Detection(category="spoon", bbox_xyxy=(10, 20, 40, 80), score=0.6)
    head = _PerSize(
        {
            None: [spoon],
            640: [
                Detection(category="spoon", bbox_xyxy=(12, 20, 30, 40), score=0.9),  # its part
                Detection(category="fork", bbox_xyxy=(60, 20, 70, 80), score=0.5),  # a new one
            ],
        }
    )
    cfg = DetectorConfig(
        roi_marker_sides=10,
        learned_roi_marker_sides=None,
        learned_zoom_passes=[(10.0, 640)],
        learned_zoom_categories=["spoon", "fork"],
    )
    out = MarkerGatedUnion(_Recorder([]), head, cfg).detect(img, marker_corners_px=corners)
    assert sorted((d.category, d.bbox_xyxy) for d in out) == [
        ("fork", (105, 20, 115, 80)),
        ("spoon", (55, 20, 85, 80)),
    ]
    # a zoom category only: the zoom pass's cup is not added
    head.by_px[640].append(Detection(category="cup", bbox_xyxy=(50, 50, 90, 90), score=0.99))
    out = MarkerGatedUnion(_Recorder([]), head, cfg).detect(img, marker_corners_px=corners)
    assert "cup" not in {d.category for d in out}
    # without zoom passes the ROI pass alone
    off = cfg.model_copy(update={"learned_zoom_passes": []})
    out = MarkerGatedUnion(_Recorder([]), head, off).detect(img, marker_corners_px=corners)
    assert [d.category for d in out] == ["spoon"]


def test_zoom_passes_with_a_head_that_has_no_input_size_are_a_config_error():
    from visgrasp.detect.multipass import MarkerGatedUnion
    from visgrasp.errors import ConfigError

    class _FixedSizeHead:
        def detect(self, image_bgr):
            return []

    with pytest.raises(ConfigError, match="learned_zoom_passes") as e:
        MarkerGatedUnion(_Recorder([]), _FixedSizeHead(), DetectorConfig())
    assert "_FixedSizeHead" in str(e.value) and "\n" not in str(e.value)
    # without the zoom the same head is fine
    MarkerGatedUnion(_Recorder([]), _FixedSizeHead(), DetectorConfig(learned_zoom_passes=[]))


def test_zoom_passes_in_a_worker_thread_give_the_detections_of_the_passes_in_turn():
    import threading

    from visgrasp.detect.multipass import MarkerGatedUnion

    class _Threads(_Recorder):
        def __init__(self, by_px):
            super().__init__([])
            self.by_px, self.threads = by_px, {}

        def detect(self, image_bgr, long_px=None):
            self.threads[long_px] = threading.current_thread().name
            return list(self.by_px[long_px])

    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker: ROI x0 = 45
    img = np.zeros((100, 300, 3), np.uint8)
    head = _Threads(
        {
            None: [Detection(category="cup", bbox_xyxy=(10, 10, 40, 40), score=0.9)],
            640: [
                Detection(category="spoon", bbox_xyxy=(50, 20, 60, 80), score=0.6),
                Detection(
                    category="fork", bbox_xyxy=(12, 12, 30, 30), score=0.5
                ),  # in the cup: kept
                Detection(category="cup", bbox_xyxy=(70, 0, 90, 20), score=0.99),  # not zoom's
            ],
        }
    )
    ssd = _Recorder([Detection(category="bowl", bbox_xyxy=(0, 60, 30, 95), score=0.8)])
    cfg = DetectorConfig(
        roi_marker_sides=10,
        learned_roi_marker_sides=None,
        learned_zoom_passes=[(10.0, 640)],
        cutlery_in_cup_share=None,  # the fork in the cup would go as its handle
        learned_zoom_gate=None,  # the zoom pass beside the ROI pass, not after it
    )
    outs, passes = {}, {}
    for par in (False, True):
        det = MarkerGatedUnion(ssd, head, cfg.model_copy(update={"parallel_passes": par}))
        outs[par] = det.detect(img, marker_corners_px=corners)
        passes[par] = det.last_passes
        if par:
            assert head.threads[640] != head.threads[None] == threading.current_thread().name
        else:
            assert head.threads[640] == head.threads[None]
    assert outs[True] == outs[False] and passes[True] == passes[False]
    assert sorted(d.category for d in outs[True]) == ["bowl", "cup", "fork", "spoon"]
    # a zoom pass that raises raises in the caller, as in turn
    head.by_px[640] = None  # list(None): TypeError inside the worker
    det = MarkerGatedUnion(ssd, head, cfg)
    with pytest.raises(TypeError):
        det.detect(img, marker_corners_px=corners)


def test_relabel_known_gives_an_ssd_box_the_head_s_surer_category_of_the_same_object():
    from visgrasp.detect.multipass import MarkerGatedUnion, relabel_known

    classes = frozenset(CLASSES)
    cup = Detection(category="cup", bbox_xyxy=(0, 0, 100, 100), score=0.92)
    bowl = Detection(category="bowl", bbox_xyxy=(0, 10, 100, 100), score=0.99)  # IoU 0.9
    out = relabel_known([cup], [bowl], classes, 0.5)
    assert [(d.category, d.bbox_xyxy, d.score) for d in out] == [("bowl", cup.bbox_xyxy, 0.92)]
    # a less sure head, a box overlapping too little, a category the head lacks: unchanged
    assert relabel_known([cup], [bowl.model_copy(update={"score": 0.9})], classes, 0.5) == [cup]
    assert relabel_known([cup], [bowl], classes, 0.95) == [cup]
    vase = cup.model_copy(update={"category": "vase"})
    assert relabel_known([vase], [bowl], classes, 0.5) == [vase]
    assert relabel_known([cup], [cup.model_copy(update={"score": 0.99})], classes, 0.5) == [cup]
    # in the union: off, both labels stay; on (the default), one bowl with the SSD box
    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker: ROI x0 = 45
    img = np.zeros((100, 300, 3), np.uint8)
    ssd = _Recorder([Detection(category="cup", bbox_xyxy=(5, 5, 55, 55), score=0.92)])
    head = _Recorder([Detection(category="bowl", bbox_xyxy=(6, 10, 55, 55), score=0.99)])
    head.classes = CLASSES
    cfg = DetectorConfig(roi_marker_sides=10, learned_roi_marker_sides=None)
    off = cfg.model_copy(update={"learned_relabel_known_iou": None})
    both = MarkerGatedUnion(ssd, head, off).detect(img, marker_corners_px=corners)
    assert sorted(d.category for d in both) == ["bowl", "cup"]
    one = MarkerGatedUnion(ssd, head, cfg).detect(img, marker_corners_px=corners)
    assert [(d.category, d.bbox_xyxy) for d in one] == [("bowl", (50, 5, 100, 55))]


def test_the_fallback_threshold_keeps_the_head_s_best_guess_only_when_nothing_else_is_kept():
    from visgrasp.detect.multipass import MarkerGatedUnion, floored

    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker: ROI x0 = 45
    img = np.zeros((100, 300, 3), np.uint8)
    weak = Detection(category="cup", bbox_xyxy=(10, 10, 40, 40), score=0.3)  # under 0.4
    head = _Recorder([weak])  # the same box on every pass
    cfg = DetectorConfig(
        roi_marker_sides=10, learned_roi_marker_sides=None, learned_fallback_full_frame="off"
    )
    base = cfg.model_copy(update={"learned_fallback_threshold": None})
    assert MarkerGatedUnion(_Recorder([]), head, base).detect(img, marker_corners_px=corners) == []
    assert cfg.learned_fallback_threshold == 0.2  # the default
    det = MarkerGatedUnion(_Recorder([]), head, cfg)
    out = det.detect(img, marker_corners_px=corners)
    assert [(d.category, d.bbox_xyxy, d.score) for d in out] == [("cup", (55, 10, 85, 40), 0.3)]
    assert det.last_passes[-1] == "head:fallback"
    # under the fallback threshold: still nothing
    low = cfg.model_copy(update={"learned_fallback_threshold": 0.35})
    assert MarkerGatedUnion(_Recorder([]), head, low).detect(img, marker_corners_px=corners) == []
    # something kept (here the SSD's bottle): the weak cup is not added
    ssd = _Recorder([Detection(category="bottle", bbox_xyxy=(150, 10, 170, 60), score=0.9)])
    out = MarkerGatedUnion(ssd, head, cfg).detect(img, marker_corners_px=corners)
    assert [d.category for d in out] == ["bottle"]
    # the head kept at its own threshold, the fallback's floor under every one of them
    f = floored(DetectorConfig(learned_class_thresholds={"wine glass": 0.1}), 0.2).head_config()
    assert f.threshold_for("cup") == 0.2 and f.threshold_for("wine glass") == 0.1


def test_the_full_frame_fallback_sees_an_object_the_marker_rois_cut():
    from visgrasp.detect.multipass import MarkerGatedUnion

    class _WholeOnly(_Recorder):
        """Finds its box on the whole 100 x 300 frame only (in any ROI crop it is cut)."""

        def detect(self, image_bgr, long_px=None):
            self.shapes.append(image_bgr.shape[:2])
            return list(self.dets) if image_bgr.shape[:2] == (100, 300) else []

    corners = [(190, 40), (200, 40), (200, 50), (190, 50)]  # 10 px marker: ROI x 145-245
    img = np.zeros((100, 300, 3), np.uint8)
    big = Detection(category="bowl", bbox_xyxy=(20, 5, 180, 95), score=0.9)
    cfg = DetectorConfig(
        roi_marker_sides=10, learned_roi_marker_sides=None, tta_rotations_deg=[]
    ).model_copy(update={"learned_zoom_passes": [], "learned_fallback_full_frame": "off"})
    ssd, head = _WholeOnly([big]), _WholeOnly([])
    assert MarkerGatedUnion(ssd, head, cfg).detect(img, marker_corners_px=corners) == []
    assert (100, 300) not in ssd.shapes  # ROI only: the whole frame never ran
    on = cfg.model_copy(update={"learned_fallback_full_frame": "empty"})
    det = MarkerGatedUnion(ssd, head, on)
    assert [d.bbox_xyxy for d in det.detect(img, marker_corners_px=corners)] == [big.bbox_xyxy]
    assert "fallback:full@0" in det.last_passes and "fallback:head:full@0" in det.last_passes
    # a frame where the ROI passes keep something never runs the whole frame
    ssd2 = _Recorder([Detection(category="cup", bbox_xyxy=(40, 40, 60, 60), score=0.9)])
    det.ssd.base = det.ssd_full.base = ssd2
    out = det.detect(img, marker_corners_px=corners)
    assert [d.category for d in out] == ["cup"] and ssd2.shapes == [(100, 100)]
    # "cut": a pass that dropped a box its ROI cut runs the whole frame too, pooled with the rest
    cut_cfg = on.model_copy(update={"learned_fallback_full_frame": "cut"})
    cutter = _Recorder([Detection(category="cup", bbox_xyxy=(40, 40, 60, 60), score=0.9)])
    cutter.dets.append(Detection(category="bowl", bbox_xyxy=(0, 5, 50, 95), score=0.9))  # cut
    det = MarkerGatedUnion(cutter, _WholeOnly([]), cut_cfg)
    out = det.detect(img, marker_corners_px=corners)
    assert det.ssd.last_cut == 1 and "fallback:full@0" in det.last_passes
    # the fake finds the same boxes in every pass: the ROI's cup (x0 = 145) and, from the whole
    # frame, the bowl the ROI cut and a cup at its frame position
    assert sorted((d.category, d.bbox_xyxy) for d in out) == [
        ("bowl", (0, 5, 50, 95)),
        ("cup", (40, 40, 60, 60)),
        ("cup", (185, 40, 205, 60)),
    ]
    det = MarkerGatedUnion(cutter, _WholeOnly([]), on)  # "empty": the cup is enough
    assert [d.category for d in det.detect(img, marker_corners_px=corners)] == ["cup"]


class _ByShape(_Recorder):
    """A fake detector whose boxes depend on the shape of the image it is given."""

    def __init__(self, by_shape):
        super().__init__([])
        self.by_shape = by_shape

    def detect(self, image_bgr, long_px=None):
        self.shapes.append(image_bgr.shape[:2])
        return list(self.by_shape.get(image_bgr.shape[:2], []))


def _cut_scene(kept_box):
    """An SSD that, in the 100 x 100 ROI at x 145, finds a cup the ROI cuts (its left edge on
    the crop's) and a bottle at ``kept_box``; on the whole frame, the whole cup and a bowl."""
    roi = [
        Detection(category="cup", bbox_xyxy=(0, 5, 50, 95), score=0.9),  # frame x 145-195: cut
        Detection(category="bottle", bbox_xyxy=kept_box, score=0.9),
    ]
    whole = [
        Detection(category="cup", bbox_xyxy=(20, 5, 194, 95), score=0.85),  # the cup, whole
        Detection(category="bowl", bbox_xyxy=(250, 10, 290, 40), score=0.9),  # another object
    ]
    return _ByShape({(100, 100): roi, (100, 300): whole})


def test_a_box_the_rois_cut_is_recovered_whole_from_the_whole_frame():
    from visgrasp.detect.multipass import MarkerGatedUnion

    corners = [(190, 40), (200, 40), (200, 50), (190, 50)]  # 10 px marker: ROI x 145-245
    img = np.zeros((100, 300, 3), np.uint8)
    cfg = DetectorConfig(
        roi_marker_sides=10, learned_roi_marker_sides=None, tta_rotations_deg=[]
    ).model_copy(update={"learned_zoom_passes": []})
    assert cfg.learned_recover_cut == "nearer"  # the default

    def run(mode, kept_box):
        ssd = _cut_scene(kept_box)
        c = cfg.model_copy(update={"learned_recover_cut": mode})
        det = MarkerGatedUnion(ssd, _Recorder([]), c)
        out = det.detect(img, marker_corners_px=corners)
        return sorted((d.category, d.bbox_xyxy) for d in out), det, ssd

    far, near = (80, 40, 88, 60), (60, 40, 70, 60)  # the bottle 34 / 15 px from the marker
    got, det, ssd = run("always", near)
    # the whole cup is added, not the bowl the whole frame also sees; the cut box stays dropped
    assert got == [("bottle", (205, 40, 215, 60)), ("cup", (20, 5, 194, 95))]
    assert "recover-cut:full@0" in det.last_passes and (100, 300) in ssd.shapes
    got, det, ssd = run("off", near)
    assert got == [("bottle", (205, 40, 215, 60))] and (100, 300) not in ssd.shapes
    # "nearer": only when the cut box is nearer the marker than everything kept
    got, _, ssd = run("nearer", near)
    assert got == [("bottle", (205, 40, 215, 60))] and (100, 300) not in ssd.shapes
    got, _, _ = run("nearer", far)
    assert got == [("bottle", (225, 40, 233, 60)), ("cup", (20, 5, 194, 95))]
    # nothing cut: the whole frame never runs
    ssd = _ByShape({(100, 100): [Detection(category="bottle", bbox_xyxy=near, score=0.9)]})
    MarkerGatedUnion(ssd, _Recorder([]), cfg).detect(img, marker_corners_px=corners)
    assert (100, 300) not in ssd.shapes
    with pytest.raises(ValueError):
        DetectorConfig(learned_recover_cut="sometimes")


@pytest.mark.parametrize(
    "cutlery, cup_score, dropped",
    [
        ((80, 30, 120, 90), 0.9, True),  # the handle: at the cup's side, under its rim
        ((40, 30, 60, 90), 0.9, True),  # wholly inside, under the rim
        ((40, 0, 60, 60), 0.9, False),  # reaches above the rim: a spoon standing in the cup
        ((80, 30, 120, 90), 0.3, False),  # the cup less sure than the fork
        ((95, 30, 140, 90), 0.9, False),  # less than half inside
    ],
)
def test_a_fork_on_a_cup_s_handle_is_dropped(cutlery, cup_score, dropped):
    from visgrasp.detect.multipass import drop_cup_handles

    cup = Detection(category="cup", bbox_xyxy=(0, 20, 100, 100), score=cup_score)
    fork = Detection(category="fork", bbox_xyxy=cutlery, score=0.45)
    bowl = Detection(category="bowl", bbox_xyxy=cutlery, score=0.45)  # not cutlery: stays
    out = drop_cup_handles([cup, fork, bowl], 0.5)
    assert out == ([cup, bowl] if dropped else [cup, fork, bowl])


def test_the_union_drops_a_cup_s_handle_by_default():
    from visgrasp.detect.multipass import MarkerGatedUnion

    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker: ROI x0 = 45
    img = np.zeros((100, 300, 3), np.uint8)
    head = _Recorder(
        [
            Detection(category="cup", bbox_xyxy=(10, 10, 60, 90), score=0.94),
            Detection(category="fork", bbox_xyxy=(50, 30, 70, 80), score=0.43),  # its handle
        ]
    )
    cfg = DetectorConfig(roi_marker_sides=10, learned_roi_marker_sides=None, learned_zoom_passes=[])
    assert cfg.cutlery_in_cup_share == 0.5  # the default
    out = MarkerGatedUnion(_Recorder([]), head, cfg).detect(img, marker_corners_px=corners)
    assert [d.category for d in out] == ["cup"]
    off = cfg.model_copy(update={"cutlery_in_cup_share": None})
    out = MarkerGatedUnion(_Recorder([]), head, off).detect(img, marker_corners_px=corners)
    assert sorted(d.category for d in out) == ["cup", "fork"]


def test_the_last_resort_takes_the_zoom_pass_s_other_categories():
    from visgrasp.detect.multipass import MarkerGatedUnion

    class _ZoomOnly(_Recorder):
        def detect(self, image_bgr, long_px=None):
            return list(self.dets) if long_px == 640 else []

    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker: ROI x0 = 45
    img = np.zeros((100, 300, 3), np.uint8)
    phone = Detection(category="cell phone", bbox_xyxy=(10, 10, 40, 30), score=0.95)
    cfg = DetectorConfig(
        roi_marker_sides=10,
        learned_roi_marker_sides=None,
        learned_zoom_passes=[(10.0, 640)],
        tta_rotations_deg=[],
    )
    assert cfg.learned_fallback_zoom_all  # the default
    det = MarkerGatedUnion(_Recorder([]), _ZoomOnly([phone]), cfg)
    out = det.detect(img, marker_corners_px=corners)
    assert [(d.category, d.bbox_xyxy) for d in out] == [("cell phone", (55, 10, 85, 30))]
    assert det.last_passes[-1] == "head:fallback"
    off = cfg.model_copy(update={"learned_fallback_zoom_all": False})
    assert (
        MarkerGatedUnion(_Recorder([]), _ZoomOnly([phone]), off).detect(
            img, marker_corners_px=corners
        )
        == []
    )
    # a frame where a pass keeps something: the zoom's phone is not added
    ssd = _Recorder([Detection(category="bottle", bbox_xyxy=(60, 10, 70, 40), score=0.9)])
    out = MarkerGatedUnion(ssd, _ZoomOnly([phone]), cfg).detect(img, marker_corners_px=corners)
    assert [d.category for d in out] == ["bottle"]


class _PerSizeRecorder(_ScaledRecorder):
    """A fake head whose detections depend on the input long side it is asked for."""

    def __init__(self, by_px):
        super().__init__([])
        self.by_px = by_px

    def detect(self, image_bgr, long_px=None):
        self.long_px.append(long_px)
        return list(self.by_px[long_px])


@pytest.mark.parametrize("parallel", [True, False])
def test_the_zoom_gate_runs_the_zoom_pass_only_on_a_cutlery_peak_or_when_nothing_is_kept(parallel):
    from visgrasp.detect.multipass import MarkerGatedUnion

    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker: ROI x0 = 45
    img = np.zeros((100, 300, 3), np.uint8)
    cup = Detection(category="cup", bbox_xyxy=(60, 10, 90, 40), score=0.9)
    fork = Detection(category="fork", bbox_xyxy=(10, 20, 20, 80), score=0.5)  # zoom pass only
    zoom_cup = Detection(category="cup", bbox_xyxy=(0, 50, 30, 90), score=0.95)
    always = DetectorConfig(
        roi_marker_sides=10,
        learned_roi_marker_sides=None,
        learned_zoom_passes=[(10.0, 640)],
        parallel_passes=parallel,
        learned_zoom_gate=None,
    )
    gated = always.model_copy(update={"learned_zoom_gate": 0.3})

    def run(cfg, roi_dets, ssd_dets=()):
        head = _PerSizeRecorder({None: roi_dets, 640: [fork, zoom_cup]})
        det = MarkerGatedUnion(_Recorder(list(ssd_dets)), head, cfg)
        out = det.detect(img, marker_corners_px=corners)
        return sorted((d.category, d.bbox_xyxy) for d in out), 640 in head.long_px, det

    # a cup and no cutlery in the ROI pass: ungated the zoom pass adds its fork, gated it never runs
    out, ran, _ = run(always, [cup])
    assert ran and ("fork", (55, 20, 65, 80)) in out
    out, ran, det = run(gated, [cup])
    assert not ran and not det.zoom_ran and out == [("cup", (105, 10, 135, 40))]
    assert not any("zoom" in p for p in det.last_passes)
    # a spoon peak at the gate (under the head's 0.4, over its 0.2 floor): the zoom pass runs and
    # the result is the ungated one
    weak = Detection(category="spoon", bbox_xyxy=(70, 50, 80, 90), score=0.3)
    assert run(gated, [cup, weak])[:2] == run(always, [cup, weak])[:2]
    assert run(gated, [cup, weak])[1]
    under = weak.model_copy(update={"score": 0.29})
    assert not run(gated, [cup, under])[1]
    # an SSD detection but nothing from the head: gated off as well
    ssd_cup = Detection(category="cup", bbox_xyxy=(5, 5, 35, 35), score=0.9)
    out, ran, _ = run(gated, [], [ssd_cup])
    assert not ran and [c for c, _ in out] == ["cup"]
    # nothing kept by the ROI pass or the SSD: the zoom pass runs anyway, as ungated (its fork is
    # kept, and the last resort would take its other categories)
    out, ran, det = run(gated, [])
    assert ran and det.zoom_ran and (out, ran) == run(always, [])[:2]
    assert ("fork", (55, 20, 65, 80)) in out
    with pytest.raises(ValueError):
        DetectorConfig(learned_zoom_gate=1.5)


@pytest.mark.parametrize(
    "box, score, added",
    [
        ((60, 50, 90, 60), 0.3, True),  # beside the marker, nearer than the cup: added
        ((60, 50, 90, 60), 0.05, False),  # under the floor
        ((0, 80, 10, 95), 0.3, False),  # farther from the marker than the cup
        ((40, 20, 90, 60), 0.3, False),  # overlaps the kept cup (a part of it)
    ],
)
def test_a_weak_spoon_nearer_the_marker_than_everything_kept_is_added(box, score, added):
    from visgrasp.detect.multipass import add_nearer_weak

    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # centre (95, 45)
    cup = Detection(category="cup", bbox_xyxy=(0, 5, 50, 30), score=0.9)  # centre 54 px away
    spoon = Detection(category="spoon", bbox_xyxy=box, score=score, source="head")
    out = add_nearer_weak([cup], [spoon], corners, 0.1)
    if added:
        assert out == [cup, spoon.model_copy(update={"source": "head+near"})]
    else:
        assert out == [cup]
    # of several nearer ones, the highest-scored only
    fork = spoon.model_copy(update={"category": "fork", "score": 0.35})
    if added:
        assert add_nearer_weak([cup], [spoon, fork], corners, 0.1) == [
            cup,
            fork.model_copy(update={"source": "head+near"}),
        ]


def test_the_union_adds_the_head_s_weak_spoon_beside_the_glove_by_default():
    from visgrasp.detect.multipass import MarkerGatedUnion

    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker: ROI x0 = 45
    img = np.zeros((100, 300, 3), np.uint8)
    ssd = _Recorder([Detection(category="cup", bbox_xyxy=(5, 5, 25, 30), score=0.9)])
    near = Detection(category="spoon", bbox_xyxy=(20, 55, 45, 65), score=0.3)  # under 0.4
    far = Detection(category="fork", bbox_xyxy=(2, 80, 12, 95), score=0.35)  # none cut
    cfg = DetectorConfig(
        roi_marker_sides=10,
        learned_roi_marker_sides=None,
        learned_zoom_passes=[],
        tta_rotations_deg=[],
        photo_check_head=False,
    )
    assert cfg.learned_near_cutlery_floor == 0.1  # the default
    out = MarkerGatedUnion(ssd, _Recorder([near, far]), cfg).detect(img, marker_corners_px=corners)
    assert [(d.category, d.bbox_xyxy, d.score) for d in out] == [
        ("cup", (50, 5, 70, 30), 0.9),  # centre 45 px from the marker's
        ("spoon", (65, 55, 90, 65), 0.3),  # 23 px
    ]
    assert out[1].source.endswith("+near")
    # only the farther fork: nothing added; the rule off: nothing added
    out = MarkerGatedUnion(ssd, _Recorder([far]), cfg).detect(img, marker_corners_px=corners)
    assert [d.category for d in out] == ["cup"]
    off = cfg.model_copy(update={"learned_near_cutlery_floor": None})
    out = MarkerGatedUnion(ssd, _Recorder([near]), off).detect(img, marker_corners_px=corners)
    assert [d.category for d in out] == ["cup"]


def _pose(corners):
    return marker_at_corners(
        corners, rvec=(3.14159, 0.0, 0.0), z_cm=40.0, reprojection_error_px=0.1
    )


def test_the_near_cutlery_rule_ranks_by_the_target_rule_when_it_is_handed():
    from visgrasp.detect.multipass import add_nearer_weak
    from visgrasp.detect.target import target_rank

    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # centre (95, 45), right hand
    rank = target_rank(_pose(corners))  # Eq. 4-5 at w0 = w1 = 0.5
    cup = Detection(category="cup", bbox_xyxy=(45, 35, 65, 55), score=0.9)  # 40 px; Eq. 4: 20
    # right of the marker (the thumb's side): 30 px but Eq. 4 45
    right = Detection(category="spoon", bbox_xyxy=(115, 42, 135, 48), score=0.3)
    # below and left: 42.4 px but Eq. 4 12.4
    below = Detection(category="fork", bbox_xyxy=(55, 70, 75, 80), score=0.2)
    assert [round(k, 1) for k in rank([cup, right, below])] == [20.0, 45.0, 12.4]
    near = below.model_copy(update={"source": "detector+near"})
    assert add_nearer_weak([cup], [right, below], corners, 0.1, rank) == [cup, near]
    # without the rank: the centres' distance, which takes the spoon on the thumb's side
    assert add_nearer_weak([cup], [right, below], corners, 0.1) == [
        cup,
        right.model_copy(update={"source": "detector+near"}),
    ]
    # a box the target rule drops (the marker itself, rank inf) is nearer than nothing
    marker_box = Detection(category="cell phone", bbox_xyxy=(88, 38, 102, 52), score=0.9)
    assert add_nearer_weak([marker_box, cup], [right, below], corners, 0.1) == [marker_box, cup]
    assert add_nearer_weak([marker_box, cup], [right, below], corners, 0.1, rank) == [
        marker_box,
        cup,
        near,
    ]


def test_the_union_s_nearness_rules_take_the_target_rank_only_when_asked():
    from visgrasp.detect.multipass import MarkerGatedUnion
    from visgrasp.detect.target import target_rank

    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]  # 10 px marker: ROI x 45-145
    rank = target_rank(_pose(corners))
    img = np.zeros((100, 300, 3), np.uint8)
    ssd = _Recorder([Detection(category="cup", bbox_xyxy=(5, 35, 25, 55), score=0.9)])
    # frame (60, 70, 80, 80): 39.1 px from the marker, Eq. 4 11.5; the cup 35 px, Eq. 4 17.5
    fork = Detection(category="fork", bbox_xyxy=(15, 70, 35, 80), score=0.3)
    cfg = DetectorConfig(
        roi_marker_sides=10,
        learned_roi_marker_sides=None,
        learned_zoom_passes=[],
        tta_rotations_deg=[],
        photo_check_head=False,
    )
    assert cfg.learned_near_cutlery_by == "target"  # the default

    def cats(c, r):
        det = MarkerGatedUnion(ssd, _Recorder([fork]), c)
        return [d.category for d in det.detect(img, marker_corners_px=corners, target_rank=r)]

    by_centre = cfg.model_copy(update={"learned_near_cutlery_by": "centre"})
    assert cats(cfg, rank) == ["cup", "fork"]
    assert cats(cfg, None) == ["cup"]  # no rank handed: the centres'
    assert cats(by_centre, rank) == ["cup"]


def test_the_cut_recovery_ranks_by_the_target_rule_when_asked():
    from visgrasp.detect.multipass import MarkerGatedUnion
    from visgrasp.detect.target import target_rank

    corners = [(190, 40), (200, 40), (200, 50), (190, 50)]  # 10 px marker: ROI x 145-245
    rank = target_rank(_pose(corners))
    img = np.zeros((100, 300, 3), np.uint8)
    cfg = DetectorConfig(
        roi_marker_sides=10, learned_roi_marker_sides=None, tta_rotations_deg=[]
    ).model_copy(update={"learned_zoom_passes": []})
    assert cfg.learned_recover_cut_by == "target"  # the default

    def run(c, r):
        # the cut cup's centre (170, 50): 25.5 px, Eq. 4 10.5; the bottle's (210, 50): 15.8 px,
        # Eq. 4 20.8
        ssd = _cut_scene((60, 40, 70, 60))
        det = MarkerGatedUnion(ssd, _Recorder([]), c)
        out = det.detect(img, marker_corners_px=corners, target_rank=r)
        return sorted((d.category, d.bbox_xyxy) for d in out)

    bottle = ("bottle", (205, 40, 215, 60))
    by_centre = cfg.model_copy(update={"learned_recover_cut_by": "centre"})
    assert run(cfg, rank) == [bottle, ("cup", (20, 5, 194, 95))]
    assert run(cfg, None) == [bottle]  # no rank handed: the centres'
    assert run(by_centre, rank) == [bottle]
    with pytest.raises(ValueError):
        DetectorConfig(learned_recover_cut_by="nearest")
