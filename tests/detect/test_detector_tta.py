"""Rotation TTA on committed real photos (three TrashNet bottles lying down, MIT): the upright pass
of the COCO SSD misses each one, the default detector's quarter turns find it, boxed in the upright photo."""

from pathlib import Path

import cv2
import pytest

from visgrasp.config import DetectorConfig
from visgrasp.detect.detector import build_detector
from visgrasp.detect.multipass import wrap_for_config
from visgrasp.eval.metrics import iou

# where each bottle is in the upright photo, drawn by eye (x0, y0, x1, y1 px)
BOTTLES = {
    "trashnet_glass113.jpg": (35, 105, 335, 188),
    "trashnet_glass229.jpg": (60, 95, 340, 228),
    "trashnet_plastic471.jpg": (62, 10, 290, 262),
}
PHOTOS = sorted((Path(__file__).resolve().parents[1] / "data" / "trashnet_bottles").glob("*.jpg"))


@pytest.fixture(scope="module")
def detectors():
    # upright: the SSD's upright pass alone (the photo check, which also finds some of these
    # bottles, is tests/detect/test_photo_check.py's)
    cfg = DetectorConfig()
    upright_cfg = DetectorConfig(tta_rotations_deg=[], photo_check="off")
    return wrap_for_config(build_detector(cfg), cfg), wrap_for_config(
        build_detector(upright_cfg), upright_cfg
    )


@pytest.mark.parametrize("path", PHOTOS, ids=lambda p: p.name)
def test_sideways_bottle_found_only_with_the_quarter_turns(detectors, path):
    default, upright = detectors
    img = cv2.imread(str(path))
    assert img is not None
    assert not any(d.category == "bottle" for d in upright.detect(img))
    bottles = [d for d in default.detect(img) if d.category == "bottle"]
    assert bottles and bottles[0].score >= 0.75
    assert iou(bottles[0].bbox_xyxy, BOTTLES[path.name]) >= 0.7, bottles[0].bbox_xyxy
    assert default.last_passes[0] == "full@0" and len(default.last_passes) > 1


def test_the_photos_are_committed():
    assert sorted(p.name for p in PHOTOS) == sorted(BOTTLES)
