"""MaterialClassifier on hand-made networks: CAM (Eq. 10), Grad-CAM, segment, edge-case crops.
The red/blue network of conftest.py has known answers, so these tests check the plumbing exactly."""

from __future__ import annotations

import numpy as np
import pytest

from visgrasp.errors import ImageError, InputError, MaterialError
from visgrasp.records import Detection, MaskRLE, MaterialEstimate

from .conftest import half_image, torch
from helpers import fresh_python

BOX = Detection(category="cup", bbox_xyxy=(10, 10, 190, 190))


def test_cam_shape_and_peak_on_the_class_region(red_blue):
    crop = half_image()
    cam = red_blue.cam(crop)
    assert cam.shape == (2, 8, 8)  # 64 px input / stride 8
    red, blue = cam
    assert np.unravel_index(red.argmax(), red.shape)[1] < 4  # left half
    assert np.unravel_index(blue.argmax(), blue.shape)[1] >= 4  # right half
    assert red[:, :4].mean() > red[:, 4:].mean() + 1.0
    assert blue[:, 4:].mean() > blue[:, :4].mean() + 1.0


def test_logits_are_the_spatial_mean_of_the_cam():
    from visgrasp.material.backbones import build

    net = build("tiny", 3).eval()
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        maps = net.feature_maps(x)
        np.testing.assert_allclose(
            net(x).numpy(), net.cam(maps).mean(dim=(2, 3)).numpy(), atol=1e-5
        )


def test_gradcam_equals_relu_of_bias_free_cam_for_a_gap_network(red_blue):
    crop = half_image()
    gc = red_blue.gradcam(crop)
    cam = red_blue.cam(crop) - red_blue.net.fc.bias.detach().numpy()[:, None, None]
    hw = cam.shape[1] * cam.shape[2]  # d logit / d M = W / (h w) for global average pooling
    np.testing.assert_allclose(gc, np.maximum(cam, 0) / hw, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("method", ["cam", "gradcam"])
def test_segment_labels_both_halves(red_blue, method):
    img = half_image()
    seg = red_blue.segment(img, BOX, method=method)
    side = seg.box[2] - seg.box[0]
    assert seg.probs.shape == (side, side, 2) and seg.labels.shape == (side, side)
    np.testing.assert_allclose(seg.probs.sum(2), 1.0, atol=1e-4)
    left = seg.labels[:, : side // 2 - 10]
    right = seg.labels[:, side // 2 + 10 :]
    assert (left == 0).mean() > 0.95 and (right == 1).mean() > 0.95
    assert seg.overlay_bgr.shape == (side, side, 3) and seg.overlay_bgr.dtype == np.uint8
    assert isinstance(seg.estimate.mask, MaskRLE) and seg.estimate.mask.height == img.shape[0]


def test_segment_with_mask_marks_outside_pixels(red_blue):
    img = half_image()
    mask = np.zeros(img.shape[:2], bool)
    mask[50:150, 20:90] = True  # inside the red half
    seg = red_blue.segment(img, BOX, mask=mask)
    x0, y0, x1, y1 = seg.box
    inside = mask[y0:y1, x0:x1]
    assert np.all(seg.labels[~inside] == -1)
    assert (seg.labels[inside] == 0).mean() > 0.95
    with pytest.raises(MaterialError, match="'cam' or 'gradcam'"):
        red_blue.segment(img, BOX, method="grad")


def test_classify_returns_calibrated_probabilities(red_blue):
    img = half_image()
    left = Detection(category="cup", bbox_xyxy=(5, 50, 95, 150))
    est = red_blue.classify(img, left)
    assert isinstance(est, MaterialEstimate) and est.source == "classifier"
    assert set(est.probabilities) == {"red", "blue"}
    assert abs(sum(est.probabilities.values()) - 1) < 1e-6
    assert est.label == "red" and est.confidence == max(est.probabilities.values())
    assert red_blue.is_confident(est) and red_blue.warnings_for(est) == []


def test_temperature_softens_probabilities(red_blue):
    img = half_image()
    left = Detection(category="cup", bbox_xyxy=(5, 50, 95, 150))
    p1 = red_blue.classify(img, left).confidence
    red_blue.temperature = 50.0
    p50 = red_blue.classify(img, left).confidence
    assert 0.5 < p50 < p1


def test_blank_crop_is_uniform_and_not_confident(red_blue):
    img = np.full((200, 200, 3), 128, np.uint8)
    est = red_blue.classify(img, BOX)
    assert est.probabilities == {"red": 0.5, "blue": 0.5} and est.confidence == 0.5
    assert not red_blue.is_confident(est)
    assert "min_confidence" in red_blue.warnings_for(est)[0]


def test_tiny_image_raises_and_huge_image_is_capped(red_blue):
    with pytest.raises(ImageError, match="too small"):
        red_blue.classify(
            np.zeros((10, 10, 3), np.uint8), Detection(category="cup", bbox_xyxy=(0, 0, 9, 9))
        )
    huge = np.zeros((3000, 4000, 3), np.uint8)
    huge[:, :, 2] = 230  # all red
    target = Detection(category="cup", bbox_xyxy=(0, 0, 4000, 3000))
    box = red_blue.target_box(huge, target)
    assert box[2] - box[0] == 362  # MaterialConfig.crop_size
    assert red_blue.classify(huge, target).label == "red"


def test_box_partly_outside_the_image_is_clipped(red_blue):
    img = half_image()
    est = red_blue.classify(img, Detection(category="cup", bbox_xyxy=(-50, -50, 60, 60)))
    assert est.label == "red"


def test_mask_moves_the_crop_onto_the_object(red_blue):
    img = half_image(200, 400)
    img[:, :] = (230, 20, 20)  # all blue ...
    img[:, 300:] = (20, 20, 230)  # ... but the object (red) is at the right
    mask = np.zeros(img.shape[:2], bool)
    mask[:, 300:] = True
    target = Detection(
        category="fork", bbox_xyxy=(100, 0, 400, 200)
    )  # centre x 250 is off the object
    assert red_blue.classify(img, target).label == "blue"
    assert red_blue.classify(img, target, mask=mask).label == "red"


@pytest.mark.parametrize(
    "image, mask, err",
    [
        (np.zeros((100, 100, 3), np.float32), None, ImageError),
        (np.zeros((100, 100, 2), np.uint8), None, ImageError),
        (np.zeros((100, 100, 3), np.uint8), np.ones((50, 50), bool), InputError),
    ],
)
def test_bad_inputs(red_blue, image, mask, err):
    with pytest.raises(err):
        red_blue.classify(image, BOX, mask=mask)


def test_importing_visgrasp_and_the_material_modules_does_not_import_torch():
    code = (
        "import sys, visgrasp, visgrasp.cli, visgrasp.material.classifier, visgrasp.material.crf, "
        "visgrasp.material.crop, visgrasp.cli.train, visgrasp.weights; "
        "visgrasp.cli.build_parser(); "
        "assert 'torch' not in sys.modules and 'pydensecrf' not in sys.modules, 'heavy import'"
    )
    fresh_python(code)
