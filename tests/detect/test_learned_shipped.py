"""The shipped learned FPV head: it loads (sha256-checked), through the default passes it finds the
target on committed FPV frames (never trained on); the SSD + head union keeps the SSD's boxes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from visgrasp.config import DetectorConfig
from visgrasp.eval.dataset import load_dataset
from visgrasp.eval.metrics import iou

pytest.importorskip("torch")
pytest.importorskip("efficientnet_lite_pytorch")

FPV = Path(__file__).resolve().parents[1] / "data" / "fpv"


@pytest.fixture(scope="module")
def learned():
    from visgrasp.detect.learned import LearnedFpvDetector

    return LearnedFpvDetector(DetectorConfig(learned_threshold=0.5))


def _target_found(dets, tgt) -> bool:
    return any(d.category == tgt.category and iou(d.bbox_xyxy, tgt.bbox_xyxy) >= 0.5 for d in dets)


def test_shipped_head_is_registered_and_verified():
    from visgrasp import weights as W

    p = W.locate(W.DETECTOR_DEFAULT)
    assert p.is_file() and W.sha256_of(p) == W.DETECTOR_DEFAULT.sha256


def test_shipped_head_finds_targets_on_committed_frames(learned):
    """Measured (benchmarks/detection.py --learned, target recall): the target on 18 of the 30
    committed frames (the previous head 17, COCO's SSD through the same passes 4); the bar leaves
    room for float differences across machines."""
    from visgrasp.detect.multipass import MultiPassDetector

    ds = load_dataset(FPV)
    # the paper's 0.75 for every class (no per-class exception of the head's)
    det = MultiPassDetector(
        learned, DetectorConfig(learned_threshold=0.75, learned_class_thresholds={})
    )
    found = 0
    for ann in ds:
        dets = det.detect(ds.load_image(ann), marker_corners_px=ann.marker.corners_px)
        assert all(d.score >= 0.75 for d in dets)
        found += _target_found(dets, ann.target)
    assert found >= 15, f"target found on {found} of {len(ds)} committed frames"


def test_union_keeps_the_ssd_boxes(learned):
    from visgrasp.detect.detector import SsdMobileNetDetector
    from visgrasp.detect.learned import UnionDetector

    ds = load_dataset(FPV)
    cfg = DetectorConfig(score_threshold=0.5)
    ssd_det = SsdMobileNetDetector(cfg)
    union = UnionDetector([ssd_det, learned], cfg)
    n_ssd = 0
    for k in range(len(ds)):
        img = ds.load_image(ds[k])
        ssd = ssd_det.detect(img)
        both = union.detect(img)
        n_ssd += len(ssd)
        for d in ssd:  # each SSD box survives, or a same-class box at least as confident covers it
            assert any(
                e.category == d.category
                and e.score >= d.score
                and iou(e.bbox_xyxy, d.bbox_xyxy) > 0.5
                for e in both
            )
        if n_ssd >= 3:
            break
    assert n_ssd >= 3


def test_the_default_detector_knows_the_heads_classes_for_the_relabel():
    from visgrasp.detect.detector import build_detector
    from visgrasp.detect.learned import CLASSES

    det = build_detector(DetectorConfig())
    assert det.head_classes == frozenset(
        CLASSES
    )  # vase is not one of them: the SSD's gets relabelled
    assert "vase" not in det.head_classes


def test_the_head_runs_at_another_input_size_when_asked(learned):
    """``long_px`` (a supersampled pass): the input is resized to that long side, the head's
    outputs are 1/8 of it, boxes come back in image pixels; a size out of range is one line."""
    from visgrasp.errors import DetectionError

    img = np.full((360, 640, 3), 90, np.uint8)
    tf, heat, size, off = learned.raw(img)
    assert (tf.input_w, tf.input_h) == (learned.long_px, 224)
    tf, heat, size, off = learned.raw(img, 512)
    assert (tf.input_w, tf.input_h) == (512, 288)
    assert heat.shape[1:] == (36, 64) and size.shape == (2, 36, 64) and off.shape == (2, 36, 64)
    for d in learned.detect(img, long_px=512):
        assert 0 <= d.bbox_xyxy[0] < d.bbox_xyxy[2] <= 640
    with pytest.raises(DetectionError, match="long side"):
        learned.raw(img, 16)


def test_the_zoom_gate_skips_the_zoom_pass_only_where_it_adds_nothing():
    """``detector.learned_zoom_gate`` (the default) on the committed FPV frames (the marker at its
    annotated corners): the detections are those with the zoom pass on every frame; the zoom pass
    runs on every frame whose target is a spoon or fork, and is skipped on others."""
    from visgrasp.detect.detector import build_detector

    ds = load_dataset(FPV)
    gated = DetectorConfig(parallel_passes=False)
    assert gated.learned_zoom_gate == 0.05
    det = build_detector(gated)
    always = det.config.model_copy(update={"learned_zoom_gate": None})
    skipped = 0
    for ann in ds:
        img = ds.load_image(ann)
        corners = ann.marker.corners_px
        det.config = gated
        a = det.detect(img, marker_corners_px=corners)
        ran = det.zoom_ran
        det.config = always
        b = det.detect(img, marker_corners_px=corners)
        assert det.zoom_ran and a == b, ann.file
        if ann.target.category in ("spoon", "fork"):
            assert ran, ann.file
        skipped += not ran
    assert skipped >= 5, f"the zoom pass skipped on {skipped} of {len(ds)} frames"


def test_the_demo_frame_needs_no_zoom_pass_and_keeps_its_result():
    """The shipped demo frame (a bottle, no cutlery): the default pipeline skips the zoom pass
    and gives the target, size and plan it gives with the zoom pass on."""
    import cv2

    from visgrasp.pipeline import Pipeline
    from visgrasp.records import ImuReading

    data = Path(__file__).resolve().parents[2] / "src" / "visgrasp" / "data"
    img = cv2.imread(str(data / "demo_fpv.jpg"))
    imu = ImuReading.model_validate_json((data / "demo_imu.json").read_text())
    pipe = Pipeline(load_default_material_classifier=False)
    gated = pipe.run(img, imu, material="glass")
    det = pipe.detector
    assert not det.zoom_ran and not any("zoom" in p for p in det.last_passes)
    det.config = det.config.model_copy(update={"learned_zoom_gate": None})
    every = pipe.run(img, imu, material="glass")
    assert det.zoom_ran
    assert gated.target == every.target and gated.target.category == "bottle"
    assert gated.size == every.size and gated.plan == every.plan
