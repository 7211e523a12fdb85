"""Crop policy of the material stage: square at the target centre, clamped, kept inside the image.
Pure numpy, no torch."""

from __future__ import annotations

import numpy as np
import pytest

from visgrasp.errors import ImageError
from visgrasp.material.crop import check_image, crop, crop_box, is_blank


@pytest.mark.parametrize(
    "hw, bbox, expected",
    [
        ((720, 1280), (600, 300, 700, 420), (590, 300, 710, 420)),  # box side used
        ((720, 1280), (630, 350, 650, 370), (592, 312, 688, 408)),  # tiny box widened to 96
        ((720, 1280), (0, 0, 1280, 720), (459, 179, 821, 541)),  # huge box capped at 362
        (
            (720, 1280),
            (1200, 650, 1280, 720),
            (1184, 624, 1280, 720),
        ),  # shifted, not cut, at the border
        ((50, 80), (0, 0, 80, 50), (15, 0, 65, 50)),  # image smaller than the crop: largest square
    ],
)
def test_crop_box(hw, bbox, expected):
    box = crop_box(hw, bbox)
    assert box == expected
    x0, y0, x1, y1 = box
    assert x1 - x0 == y1 - y0 and 0 <= x0 and 0 <= y0 and x1 <= hw[1] and y1 <= hw[0]


def test_crop_refuses_tiny_images():
    img = np.zeros((10, 12, 3), np.uint8)
    with pytest.raises(ImageError, match="too small"):
        crop(img, crop_box(img.shape[:2], (0, 0, 12, 10)))


@pytest.mark.parametrize(
    "img, msg",
    [
        ([[1, 2]], "numpy array"),
        (np.zeros((4, 4, 2), np.uint8), "HxWx3"),
        (np.zeros((4, 4, 3), np.float32), "uint8"),
        (np.zeros((0, 4, 3), np.uint8), "empty"),
    ],
)
def test_check_image_errors(img, msg):
    with pytest.raises(ImageError, match=msg):
        check_image(img)


def test_check_image_accepts_grey_and_bgra():
    assert check_image(np.zeros((5, 6), np.uint8)).shape == (5, 6, 3)
    assert check_image(np.zeros((5, 6, 4), np.uint8)).shape == (5, 6, 3)


def test_is_blank():
    rng = np.random.default_rng(0)
    assert is_blank(np.full((40, 40, 3), 90, np.uint8))
    assert not is_blank(rng.integers(0, 255, (40, 40, 3), dtype=np.uint8))
