"""Object-level material decision: tiles inside the object, one batch, fused probabilities.
Hand-made cases on the red/blue network of conftest.py, whose right answers are known."""

from __future__ import annotations

import numpy as np
import pytest

from visgrasp.config import MaterialConfig
from visgrasp.errors import MaterialError
from visgrasp.material import crop as C
from visgrasp.material.classifier import MaterialClassifier, fuse
from visgrasp.records import Detection

from .conftest import red_blue_meta, red_blue_net

pytest.importorskip("torch")


def _clf(fusion="tiles", min_confidence=0.6):
    return MaterialClassifier(
        red_blue_net(),
        red_blue_meta(),
        MaterialConfig(classes=["red", "blue"], min_confidence=min_confidence, fusion=fusion),
    )


def _image(h=400, w=400):
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = (230, 20, 20)  # BGR blue background
    return img


def _noisy(img, seed=0):
    """A little sensor noise, so that no tile counts as blank."""
    rng = np.random.default_rng(seed)
    return np.clip(img + rng.normal(0, 4, img.shape), 0, 255).astype(np.uint8)


@pytest.mark.parametrize(
    "probs, rule, expected",
    [
        ([[0.9, 0.1], [0.5, 0.5]], "mean", [0.7, 0.3]),
        ([[0.8, 0.2], [0.8, 0.2]], "mean", [0.8, 0.2]),
        ([[0.8, 0.2], [0.8, 0.2]], "logmean", [0.8, 0.2]),
        ([[0.9, 0.1], [0.1, 0.9]], "logmean", [0.5, 0.5]),
        ([[0.6, 0.3, 0.1], [0.2, 0.3, 0.5]], "mean", [0.4, 0.3, 0.3]),
    ],
)
def test_fuse_hand_made(probs, rule, expected):
    assert fuse(np.array(probs), rule) == pytest.approx(expected, abs=1e-9)


def test_fuse_refuses_bad_input():
    with pytest.raises(MaterialError, match="unknown fusion rule"):
        fuse(np.array([[0.5, 0.5]]), "max")
    with pytest.raises(MaterialError, match=r"\(N, K\)"):
        fuse(np.array([0.5, 0.5]))
    with pytest.raises(MaterialError, match=r"\(N, K\)"):
        fuse(np.array([[np.nan, 0.5]]))


def test_tiles_lie_inside_box_and_image():
    for box in [(100, 100, 300, 300), (0, 0, 1280, 720), (1200, 650, 1300, 760), (50, 40, 90, 400)]:
        for b in C.tile_boxes((720, 1280), box):
            assert 0 <= b[0] < b[2] <= 1280 and 0 <= b[1] < b[3] <= 720
            assert b[2] - b[0] == b[3] - b[1]


def test_tiles_follow_the_long_axis():
    tiles = C.tile_boxes((720, 1280), (600, 100, 660, 600), n=3)
    xs = {(b[0] + b[2]) / 2 for b in tiles}
    ys = [(b[1] + b[3]) / 2 for b in tiles]
    assert xs == {630.0} and ys == sorted(ys) and len(tiles) == 3


def test_tiles_off_the_mask_are_dropped():
    mask = np.zeros((400, 400), bool)
    mask[100:300, 100:200] = True  # the left half of the box only
    tiles = C.tile_boxes((400, 400), (100, 100, 300, 300), mask)
    assert tiles and all(b[2] <= 225 for b in tiles)
    assert C.tile_boxes(
        (400, 400), (100, 100, 300, 300), np.zeros((400, 400), bool)
    ) == C.tile_boxes((400, 400), (100, 100, 300, 300))  # an empty mask is no information


def test_tiles_outvote_a_misleading_centre():
    # A large red object whose centre shows a blue label: the 362 px centre crop is mostly label
    # and says blue; the four tiles (500 px, 30% label each) say red, and outvote it.
    img = _image(1200, 1200)
    img[100:1100, 100:1100] = (20, 20, 230)
    img[450:750, 450:750] = (230, 20, 20)
    det = Detection(category="cup", bbox_xyxy=(100, 100, 1100, 1100))
    clf = _clf()
    img = _noisy(img)
    centre = clf.classify(img, det)
    obj = clf.classify_object(img, det)
    assert centre.label == "blue" and obj.label == "red"
    assert obj.probabilities["red"] > centre.probabilities["red"]
    assert sum(obj.probabilities.values()) == pytest.approx(1.0)


def test_disagreeing_crops_lower_the_confidence_below_the_fallback():
    # Left half red, right half blue: the tiles split 2:2 and the fused answer is unsure.
    img = _image()
    img[100:300, 100:200] = (20, 20, 230)
    det = Detection(category="bowl", bbox_xyxy=(100, 100, 300, 300))
    clf = _clf(min_confidence=0.8)
    est = clf.classify_object(_noisy(img), det)
    assert est.confidence < 0.8 and not clf.is_confident(est)


def test_one_forward_pass_for_all_crops(monkeypatch):
    clf = _clf()
    calls = []
    forward = clf.net.forward

    def counting(x, start=0):
        calls.append(x.shape[0])
        return forward(x, start)

    monkeypatch.setattr(clf.net, "forward", counting)
    img = _image()
    img[100:300, 100:300] = (20, 20, 230)
    clf.classify_object(_noisy(img), Detection(category="cup", bbox_xyxy=(100, 100, 300, 300)))
    assert calls == [5]  # centre + 4 tiles, one batch


def test_estimate_follows_the_configured_fusion():
    img = _image()
    img[100:300, 100:300] = (20, 20, 230)
    img[170:230, 170:230] = (230, 20, 20)
    det = Detection(category="cup", bbox_xyxy=(100, 100, 300, 300))
    img = _noisy(img)
    assert _clf("centre").estimate(img, det) == _clf("centre").classify(img, det)
    assert _clf("tiles").estimate(img, det) == _clf("tiles").classify_object(img, det)


def test_blank_object_still_falls_back():
    img = np.full((300, 300, 3), 128, np.uint8)
    est = _clf().classify_object(img, Detection(category="cup", bbox_xyxy=(50, 50, 250, 250)))
    assert est.confidence == pytest.approx(0.5)
