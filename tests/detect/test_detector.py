"""Detectors: the default COCO SSD on a real photo, a user's own model files, given boxes."""

import cv2
import numpy as np
import pytest

from visgrasp.config import DetectorConfig
from visgrasp.detect.detector import (
    Detector,
    GivenBoxesDetector,
    OpenCvDnnDetector,
    SsdMobileNetDetector,
    build_detector,
)
from visgrasp.errors import DetectionError
from visgrasp.records import Detection

skimage_data = pytest.importorskip("skimage.data")


@pytest.fixture(scope="module")
def ssd():
    return SsdMobileNetDetector(DetectorConfig())


@pytest.fixture(scope="module")
def coffee():
    return cv2.cvtColor(skimage_data.coffee(), cv2.COLOR_RGB2BGR)


def test_default_detector_finds_the_cup_in_coffee_png(ssd, coffee):
    dets = ssd.detect(coffee)
    cups = [d for d in dets if d.category == "cup"]
    assert cups, f"no cup among {[(d.category, round(d.score, 2)) for d in dets]}"
    x0, y0, x1, y1 = cups[0].bbox_xyxy
    # the cup sits in the upper middle of the 600x400 photo
    assert 100 < (x0 + x1) / 2 < 400 and (y0 + y1) / 2 < 250
    assert cups[0].score >= 0.75
    assert all(d.category in DetectorConfig().categories for d in dets)


def test_threshold_and_categories_are_applied(ssd, coffee):
    strict = SsdMobileNetDetector(DetectorConfig(score_threshold=0.999))
    assert strict.detect(coffee) == []
    only_bowls = SsdMobileNetDetector(DetectorConfig(categories=["bowl"], score_threshold=0.3))
    assert all(d.category == "bowl" for d in only_bowls.detect(coffee))


def test_user_model_files_through_opencv_dnn(coffee):
    graph, pbtxt = SsdMobileNetDetector.model_files(DetectorConfig())
    det = OpenCvDnnDetector(
        DetectorConfig(backend="opencv-dnn", model_path=graph, config_path=pbtxt)
    )
    assert any(d.category == "cup" for d in det.detect(coffee))


def test_missing_user_files_are_named(tmp_path):
    with pytest.raises(DetectionError, match="needs detector.model_path"):
        OpenCvDnnDetector(DetectorConfig(backend="opencv-dnn"))
    with pytest.raises(DetectionError, match="not found"):
        OpenCvDnnDetector(DetectorConfig(backend="opencv-dnn", model_path=tmp_path / "x.onnx"))
    bad = tmp_path / "x.onnx"
    bad.write_bytes(b"garbage")
    with pytest.raises(DetectionError, match="cannot read"):
        OpenCvDnnDetector(DetectorConfig(backend="opencv-dnn", model_path=bad))
    with pytest.raises(DetectionError, match="not found"):
        SsdMobileNetDetector(DetectorConfig(model_path=tmp_path / "none.pb"))


def test_given_boxes_and_protocol():
    d = Detection(category="cup", bbox_xyxy=(1, 2, 30, 40))
    g = GivenBoxesDetector([d])
    assert g.detect(np.zeros((100, 100, 3), np.uint8)) == [d]
    assert isinstance(g, Detector)
    assert isinstance(build_detector(DetectorConfig(backend="given")), GivenBoxesDetector)


def test_blank_image_gives_no_detections(ssd):
    assert ssd.detect(np.full((720, 1280, 3), 127, np.uint8)) == []
