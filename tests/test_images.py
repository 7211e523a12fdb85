"""Image input: conversions that are said, rejections that name the problem."""

import cv2
import numpy as np
import pytest

from visgrasp.errors import ImageError
from visgrasp.images import load_image


@pytest.mark.parametrize(
    "arr, note",
    [
        (np.zeros((100, 100), np.uint8), "grayscale"),
        (np.zeros((100, 100, 1), np.uint8), "grayscale"),
        (np.zeros((100, 100, 4), np.uint8), "alpha"),
        (np.zeros((100, 100, 3), np.uint16), "16-bit"),
        (np.full((100, 100, 3), 0.5, np.float32), "float image in [0, 1]"),
    ],
)
def test_converted_with_a_note(arr, note):
    img, notes = load_image(arr)
    assert img.shape == (100, 100, 3) and img.dtype == np.uint8
    assert any(note in n for n in notes)


def test_plain_bgr_has_no_note():
    img, notes = load_image(np.zeros((80, 90, 3), np.uint8))
    assert notes == [] and img.shape == (80, 90, 3)


@pytest.mark.parametrize(
    "arr, match",
    [
        (np.zeros((0, 0, 3), np.uint8), "empty"),
        (np.zeros((1, 1, 3), np.uint8), "at least"),
        (np.zeros((100, 100, 2), np.uint8), "expected shape"),
        (np.full((100, 100, 3), 7.0, np.float32), r"expected \[0, 1\]"),
        (np.full((100, 100, 3), np.nan, np.float32), "NaN"),
        (np.zeros((100, 100, 3), np.int64), "unsupported pixel type"),
        ([[1, 2], [3, 4]], "numpy array"),
    ],
)
def test_rejected(arr, match):
    with pytest.raises(ImageError, match=match):
        load_image(arr)


def test_files(tmp_path):
    with pytest.raises(ImageError, match="not found"):
        load_image(tmp_path / "missing.jpg")
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"this is not a jpeg")
    with pytest.raises(ImageError, match="cannot decode"):
        load_image(bad)
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    with pytest.raises(ImageError, match="cannot decode"):
        load_image(empty)
    gray = tmp_path / "g.png"
    cv2.imwrite(str(gray), np.full((120, 130), 50, np.uint8))
    img, notes = load_image(gray)
    assert img.shape == (120, 130, 3) and any("grayscale" in n for n in notes)
