"""The photo check (detect/photo_check.py): weak SSD boxes on photos without a marker, confirmed by
EfficientNet-Lite0's ImageNet classifier."""

import os
from pathlib import Path

import numpy as np
import pytest

from visgrasp.config import DetectorConfig
from visgrasp.detect.photo_check import (
    IMAGENET_CLASSES,
    PhotoCheck,
    category_sums,
    crop_views,
    drop_parts,
)
from visgrasp.records import Detection


def _det(cat, box, score=0.3):
    return Detection(category=cat, bbox_xyxy=box, score=score)


class _FakeClassifier:
    """ImageNet probabilities that put ``mass`` on one class of ``category`` for every view."""

    def __init__(self, category="bottle", mass=0.8):
        self.category, self.mass, self.batches = category, mass, []

    def probs(self, rgb):
        self.batches.append(rgb.shape)
        p = np.zeros((len(rgb), 1000))
        p[:, 0] = 1.0 - self.mass  # tench: no category's class
        p[:, next(iter(IMAGENET_CLASSES[self.category]))] = self.mass
        return p


def test_imagenet_class_indices_name_the_classes_they_say():
    tv = pytest.importorskip("torchvision.models")
    names = tv.EfficientNet_B0_Weights.IMAGENET1K_V1.meta["categories"]
    for cat, classes in IMAGENET_CLASSES.items():
        for i, name in classes.items():
            assert names[i] == name, (cat, i)
    assert "vase" not in IMAGENET_CLASSES  # the SSD's own confusion of bottles, not repeated


def test_category_sums_add_each_category_classes_only():
    p = np.zeros(1000)
    p[440], p[898], p[504], p[883] = 0.3, 0.2, 0.4, 0.1  # beer + water bottle, coffee mug, vase
    s = category_sums(p, ["bottle", "cup", "fork"])
    assert s == pytest.approx({"bottle": 0.5, "cup": 0.4})  # fork has no ImageNet class


def test_crop_views_are_the_box_upright_and_turned_clockwise():
    img = np.zeros((100, 200, 3), np.uint8)
    img[:, 100:] = 255  # the box's right half white
    up, turned = crop_views(img, (50, 20, 150, 80))
    assert up.shape == turned.shape == (224, 224, 3)
    assert up[:, :100].mean() < 10 and up[:, 124:].mean() > 245  # dark left, white right
    # turned by 90 degrees clockwise: the left (dark) becomes the top
    assert turned[:100].mean() < 10 and turned[124:].mean() > 245
    assert crop_views(img, (300, 0, 310, 10)) == []  # outside the frame: nothing to classify


def test_confirm_adds_a_box_whose_category_sum_reaches_the_threshold():
    img = np.full((120, 160, 3), 128, np.uint8)
    weak = [_det("vase", (10, 10, 80, 110), 0.4)]
    sure = PhotoCheck(DetectorConfig(), _FakeClassifier("bottle", 0.8))
    out = sure.confirm(img, weak)
    assert [(d.category, d.bbox_xyxy, d.source) for d in out] == [
        ("bottle", (10, 10, 80, 110), "PhotoCheck")
    ]
    assert out[0].score == pytest.approx(0.8)
    unsure = PhotoCheck(DetectorConfig(), _FakeClassifier("bottle", 0.4))
    assert unsure.confirm(img, weak) == []  # below photo_check_threshold (0.5)
    assert PhotoCheck(DetectorConfig(), _FakeClassifier()).confirm(img, []) == []


def test_confirm_crops_one_place_once_and_at_most_max_boxes():
    img = np.full((120, 160, 3), 128, np.uint8)
    clf = _FakeClassifier()
    check = PhotoCheck(DetectorConfig(photo_check_max_boxes=2), clf)
    weak = [
        _det("vase", (10, 10, 80, 110), 0.5),
        _det("bottle", (11, 10, 80, 110), 0.3),  # the same place, another label: cropped once
        _det("cup", (90, 10, 150, 60), 0.2),
        _det("cup", (90, 60, 150, 110), 0.1),  # past max_boxes
    ]
    check.confirm(img, weak)
    assert clf.batches == [(4, 224, 224, 3)]  # two places x two views


def test_drop_parts_keeps_the_larger_box_of_a_category():
    whole = _det("bottle", (0, 0, 100, 40), 0.6)
    neck = _det("bottle", (60, 5, 100, 35), 0.9)  # inside the whole bottle
    cup = _det("cup", (60, 5, 100, 35), 0.9)  # the same place, another category: kept
    assert drop_parts([neck, whole, cup], []) == [whole, cup]
    ssd_bottle = _det("bottle", (0, 0, 100, 40), 0.8)
    assert drop_parts([neck], [ssd_bottle]) == []  # a part of what the SSD already kept


class _Recorder:
    """A fake detector: fixed boxes on the upright frame (100 x 200), none on turned ones."""

    def __init__(self, dets):
        self.dets, self.shapes = list(dets), []

    def detect(self, image_bgr, long_px=None):
        self.shapes.append(image_bgr.shape[:2])
        return list(self.dets) if image_bgr.shape[:2] == (100, 200) else []


def _union(ssd_dets, cfg, clf):
    from visgrasp.detect.multipass import MarkerGatedUnion

    ssd, head = _Recorder(ssd_dets), _Recorder([])
    det = MarkerGatedUnion(ssd, head, cfg)
    if det.photo_check is not None:
        det.photo_check._classifier = clf
    return det, ssd, head


def test_union_checks_weak_boxes_on_photos_without_a_marker_only():
    weak = _det("vase", (20, 10, 80, 90), 0.3)  # below the SSD's 0.75
    img = np.full((100, 200, 3), 128, np.uint8)
    clf = _FakeClassifier("bottle", 0.9)
    det, ssd, _ = _union([weak], DetectorConfig(), clf)
    out = det.detect(img)
    assert [(d.category, d.source) for d in out] == [("bottle", "PhotoCheck")]
    assert det.last_passes[-1] == "photo-check"
    # the weak passes run every rotation
    assert [p for p in det.last_passes if p.startswith("weak:")] == [
        "weak:full@0",
        "weak:full@90",
        "weak:full@270",
    ]
    # with a marker the check never runs (the passes chosen on first-person renders)
    clf.batches.clear()
    corners = [(90, 40), (100, 40), (100, 50), (90, 50)]
    det.detect(img, marker_corners_px=corners)
    assert clf.batches == [] and "photo-check" not in det.last_passes


def test_union_with_the_check_off_is_the_ssd_alone():
    weak = _det("vase", (20, 10, 80, 90), 0.3)
    det, ssd, _ = _union([weak], DetectorConfig(photo_check="off", photo_check_head=False), None)
    assert det.photo_check is None and det.ssd_weak is None
    assert det.detect(np.full((100, 200, 3), 128, np.uint8)) == []
    assert ssd.shapes == [(100, 200), (200, 100), (200, 100)]


def test_the_check_never_removes_what_the_ssd_kept():
    sure = _det("cup", (100, 10, 180, 90), 0.9)
    det, _, _ = _union([sure], DetectorConfig(), _FakeClassifier("bottle", 0.2))
    out = det.detect(np.full((100, 200, 3), 128, np.uint8))
    assert [(d.category, d.score) for d in out] == [("cup", 0.9)]


def test_config_rejects_bad_photo_check_settings():
    from pydantic import ValidationError

    for bad in (
        {"photo_check": "always"},
        {"photo_check_threshold": 0.0},
        {"photo_check_min_score": 1.5},
        {"photo_check_max_boxes": 0},
    ):
        with pytest.raises(ValidationError, match="photo_check"):
            DetectorConfig(**bad)


# Real TrashNet photos (MIT; ../shared/data, not in the repository) that the default SSD misses at
# 0.75 and the check finds: from the photos the thresholds were chosen on, not the benchmark's
# labelled ones (tests/data/real_photo_labels.json).
SHARED = Path(
    os.environ.get("VISGRASP_SHARED_DATA", Path(__file__).resolve().parents[3] / "shared" / "data")
)
GAINS = [
    "materials-real/glass/trashnet_glass219.jpg",
    "materials-real/plastic/trashnet_plastic8.jpg",
    "materials-real/plastic/trashnet_plastic80.jpg",
]


@pytest.fixture(scope="module")
def real_detectors():
    from visgrasp.detect.detector import build_detector

    return build_detector(DetectorConfig()), build_detector(DetectorConfig(photo_check="off"))


@pytest.mark.parametrize("rel", GAINS, ids=lambda r: Path(r).name)
def test_real_bottle_photos_found_by_the_check(real_detectors, rel):
    import cv2

    path = SHARED / rel
    if not path.is_file():
        pytest.skip(f"{path} absent (../shared/data is not part of a fresh clone)")
    img = cv2.imread(str(path))
    on, off = real_detectors
    assert "bottle" not in {d.category for d in off.detect(img)}
    found = [d for d in on.detect(img) if d.category == "bottle"]
    assert found and found[0].source == "PhotoCheck" and found[0].score >= 0.5


def test_relabel_gives_a_box_the_category_the_classifier_is_sure_of():
    img = np.full((120, 160, 3), 128, np.uint8)
    ball = _det("sports ball", (10, 10, 80, 110), 0.8)
    fork = _det("fork", (90, 10, 150, 60), 0.6)  # no ImageNet class: never classified
    clf = _FakeClassifier("bowl", 0.7)
    out = PhotoCheck(DetectorConfig(), clf).relabel(img, [ball, fork])
    assert [(d.category, d.score, d.bbox_xyxy) for d in out] == [
        ("bowl", 0.8, (10, 10, 80, 110)),
        ("fork", 0.6, (90, 10, 150, 60)),
    ]
    assert out[0].source.endswith("+PhotoCheck") and clf.batches == [(2, 224, 224, 3)]
    unsure = PhotoCheck(DetectorConfig(), _FakeClassifier("bowl", 0.4)).relabel(img, [ball])
    assert unsure == [ball]  # below photo_check_threshold
    same = PhotoCheck(DetectorConfig(), _FakeClassifier("sports ball", 0.9)).relabel(img, [ball])
    assert same == [ball]


def test_union_relabels_only_the_head_boxes_the_ssd_did_not_find():
    from visgrasp.detect.multipass import MarkerGatedUnion

    ssd_cup = _det("cup", (150, 5, 190, 45), 0.9)
    head_ball = _det("sports ball", (10, 10, 60, 60), 0.8)
    cfg = DetectorConfig(
        roi="off", learned_roi_marker_sides=None, learned_zoom_passes=[], tta_rotations_deg=[]
    )
    ssd, head = _Recorder([ssd_cup]), _Recorder([head_ball])
    det = MarkerGatedUnion(ssd, head, cfg.model_copy(update={"roi": "only"}))
    clf = _FakeClassifier("bowl", 0.9)
    det.photo_check._classifier = clf
    corners = [(95, 45), (105, 45), (105, 55), (95, 55)]
    out = det.detect(np.full((100, 200, 3), 128, np.uint8), marker_corners_px=corners)
    cats = sorted((d.category, d.source) for d in out)
    assert ("bowl", "detector+PhotoCheck") in cats and ("cup", "detector") in cats
    assert clf.batches == [(2, 224, 224, 3)]  # the head's box only, not the SSD's cup
    assert "photo-check:head" in det.last_passes
    off, _, _ = _union([ssd_cup], cfg.model_copy(update={"photo_check_head": False}), clf)
    assert off.photo_check is not None  # still there for photos without a marker


def test_onnx_runtime_classifier_gives_torch_probabilities(tmp_path, monkeypatch):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("torch")
    from visgrasp.detect.photo_check import ImageNetClassifier

    monkeypatch.setenv("VISGRASP_CACHE_DIR", str(tmp_path))
    ort = ImageNetClassifier()
    assert ort.runtime == "onnxruntime" and list(tmp_path.rglob("*.onnx"))
    ref = ImageNetClassifier(backend="torch")
    rgb = np.random.default_rng(1).integers(0, 256, (3, 224, 224, 3), dtype=np.uint8)
    assert np.abs(ort.probs(rgb) - ref.probs(rgb)).max() < 1e-4
    assert ImageNetClassifier().runtime == "onnxruntime"  # the cached export, no second export


def test_classifier_names_a_bad_backend_and_a_bad_weights_file(tmp_path):
    from visgrasp.detect.photo_check import ImageNetClassifier
    from visgrasp.errors import DetectionError, WeightsFileError

    with pytest.raises(DetectionError, match="photo check backend"):
        ImageNetClassifier(backend="tensorrt")
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(WeightsFileError, match="bad.pth"):
        ImageNetClassifier(weights_path=bad, backend="torch")
