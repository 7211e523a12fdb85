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
