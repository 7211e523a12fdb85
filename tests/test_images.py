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


def test_truncation_is_seen_from_the_end_marker():
    import cv2

    from visgrasp.images import truncation

    img = np.random.default_rng(0).integers(0, 255, (80, 90, 3), np.uint8)
    jpg = cv2.imencode(".jpg", img)[1].tobytes()
    png = cv2.imencode(".png", img)[1].tobytes()
    assert truncation(jpg) is None and truncation(png) is None
    assert truncation(jpg + b"\x00" * 16) is None  # padding after EOI is fine
    assert "JPEG" in truncation(jpg[:-1]) and "JPEG" in truncation(jpg[: len(jpg) // 2])
    assert "PNG" in truncation(png[:-4])
    assert truncation(b"BM" + b"\x00" * 100) is None  # other formats: the decoder decides


@pytest.mark.parametrize("shape", [(720, 1280, 3), (37, 53, 3), (40, 60, 4), (40, 60, 2)])
def test_channel_spread_is_the_reduction_over_the_channels(shape):
    from visgrasp.images import channel_spread

    rng = np.random.default_rng(shape[0])
    img = rng.integers(0, 256, shape, dtype=np.uint8)
    img[: shape[0] // 2] //= 60  # darker, nearly grey rows too
    sub = img[::4, ::4, :3].astype(np.int16)
    ref = sub.max(axis=2) - sub.min(axis=2)
    got = channel_spread(img)
    assert got.dtype == ref.dtype and np.array_equal(got, ref)
    assert np.percentile(got, 99.5) == np.percentile(ref, 99.5)


def test_colourless_frames():
    import cv2

    from visgrasp.images import is_colourless

    rng = np.random.default_rng(1)
    colour = rng.integers(0, 255, (100, 120, 3), np.uint8)
    grey = cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY)
    assert not is_colourless(colour)
    assert is_colourless(grey) and is_colourless(grey[:, :, None])
    assert is_colourless(cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
    nearly = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    nearly[:30, :40, 2] = 255  # one red patch: a colour photo of a mostly grey scene
    assert not is_colourless(nearly)
