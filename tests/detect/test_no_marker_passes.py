"""Photos without a marker: the union's SSD passes taken from the photo check's weak passes
(MarkerGatedUnion.derive_alone), identical to running them."""

import os
from pathlib import Path

import numpy as np
import pytest

from visgrasp.config import DetectorConfig
from visgrasp.records import Detection

SHARED = Path(
    os.environ.get("VISGRASP_SHARED_DATA", Path(__file__).resolve().parents[3] / "shared" / "data")
)


class _Ssd:
    """A fake SSD that filters fixed candidates by its config as the real one does (thresholds,
    then the best ``max_detections``); the candidates depend on the image's shape, so each quarter
    turn sees others. Counts its forwards."""

    def __init__(self, cfg, by_shape):
        self.config, self.by_shape, self.calls = cfg, by_shape, [0]

    def detect(self, image_bgr):
        self.calls[0] += 1
        cands = self.by_shape.get(image_bgr.shape[:2], [])
        kept = [d for d in cands if d.score >= self.config.threshold_for(d.category)]
        return sorted(kept, key=lambda d: -d.score)[: self.config.max_detections]


class _Head:
    def detect(self, image_bgr, long_px=None):
        return []


def _d(cat, x, score):
    return Detection(category=cat, bbox_xyxy=(x, 10.0, x + 30.0, 60.0), score=score)


UPRIGHT = [_d("cup", 10, 0.9), _d("bottle", 60, 0.3), _d("bowl", 110, 0.08)]
TURNED = [_d("bottle", 10, 0.8), _d("spoon", 50, 0.2)]


def _union(cfg, upright=UPRIGHT, turned=TURNED, ssd_cfg=None):
    from visgrasp.detect.multipass import MarkerGatedUnion

    ssd = _Ssd(ssd_cfg or cfg, {(100, 200): list(upright), (200, 100): list(turned)})
    det = MarkerGatedUnion(ssd, _Head(), cfg)
    det.photo_check._classifier = _NoClass()
    return det, ssd


class _NoClass:
    def probs(self, rgb):
        p = np.zeros((len(rgb), 1000))
        p[:, 0] = 1.0  # tench: no category's class, nothing confirmed
        return p


CFG = DetectorConfig(learned_zoom_passes=[], tta_rotations_deg=[90, 270])


@pytest.mark.parametrize(
    "upright",
    [UPRIGHT, [_d("bottle", 60, 0.3)], []],  # a kept box upright; none (the turns run); nothing
    ids=["kept-upright", "weak-only", "empty"],
)
@pytest.mark.parametrize(
    "cfg",
    [
        CFG,
        CFG.model_copy(update={"tta_when": "always"}),
        CFG.model_copy(update={"class_thresholds": {"bottle": 0.25}}),
        CFG.model_copy(update={"tta_rotations_deg": []}),
    ],
    ids=["empty-turns", "always", "class-threshold", "no-turns"],
)
def test_the_ssd_passes_from_the_weak_ones_are_the_ssd_passes(cfg, upright):
    img = np.zeros((100, 200, 3), np.uint8)
    det, ssd = _union(cfg, upright)
    assert det.derive_alone
    derived = det.detect(img)
    passes = list(det.last_passes)
    calls = ssd.calls[0]
    det.derive_alone = False
    ran = det.detect(img)
    assert derived == ran and passes == det.last_passes
    assert calls == 1 + len(cfg.tta_rotations_deg)  # the weak passes alone
    assert ssd.calls[0] > 2 * calls - 1  # the weak passes, then at least the upright pass again


def test_an_ssd_stricter_than_the_union_keeps_its_own_thresholds():
    # the SSD built with 0.95 keeps neither the cup (0.9) nor the turned bottle (0.8)
    strict = CFG.model_copy(update={"score_threshold": 0.95})
    det, _ = _union(CFG, ssd_cfg=strict)
    img = np.zeros((100, 200, 3), np.uint8)
    assert det.derive_alone and det.detect(img) == []
    assert det.last_passes[:3] == ["full@0", "full@90", "full@270"]


def test_a_weak_pass_cut_at_max_detections_runs_the_ssd():
    # five weak bottles fill the weak pass's five places; the cup the SSD keeps (its threshold
    # 0.055) scores below them, so the weak pass lost it at its cut
    many = [_d("bottle", 1 + k, 0.06 + 0.001 * k) for k in range(5)] + [_d("cup", 150, 0.055)]
    cfg = CFG.model_copy(update={"max_detections": 5, "class_thresholds": {"cup": 0.055}})
    det, ssd = _union(cfg, many, turned=[])
    img = np.zeros((100, 200, 3), np.uint8)
    out = det.detect(img)
    assert [d.category for d in out] == ["cup"]
    assert ssd.calls[0] == 3 + 1  # the weak passes, then the SSD's own upright pass


def test_an_ssd_with_other_settings_or_higher_weak_thresholds_is_run():
    from visgrasp.detect.multipass import MarkerGatedUnion

    other = _Ssd(CFG.model_copy(update={"nms_iou": 0.3}), {})
    assert not MarkerGatedUnion(other, _Head(), CFG).derive_alone
    low = _Ssd(CFG.model_copy(update={"score_threshold": 0.0}), {})  # keeps what weak drops
    assert not MarkerGatedUnion(low, _Head(), CFG).derive_alone
    assert MarkerGatedUnion(_Ssd(CFG, {}), _Head(), CFG).derive_alone
    off = MarkerGatedUnion(_Ssd(CFG, {}), _Head(), CFG.model_copy(update={"photo_check": "off"}))
    assert not off.derive_alone


@pytest.mark.parametrize(
    "name",
    [
        "coffee",
        "materials-real/glass/trashnet_glass219.jpg",
        "materials-real/plastic/trashnet_plastic8.jpg",
    ],
)
def test_real_photos_give_the_same_detections_either_way(name):
    import cv2

    from visgrasp.detect.detector import build_detector

    if name == "coffee":
        skd = pytest.importorskip("skimage.data")
        img = np.ascontiguousarray(skd.coffee()[:, :, ::-1])
    else:
        path = SHARED / name
        if not path.is_file():
            pytest.skip(f"{path} absent (../shared/data is not part of a fresh clone)")
        img = cv2.imread(str(path))
    det = build_detector(DetectorConfig())
    assert det.derive_alone
    derived = det.detect(img)
    det.derive_alone = False
    assert det.detect(img) == derived
