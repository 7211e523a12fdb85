"""Image input: read a path or take an array, and turn it into the HxWx3 uint8 BGR every stage
expects, converting what can be converted (and saying so) and rejecting the rest by name.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import ImageError

MIN_SIDE_PX = 64


def load_image(image: np.ndarray | str | Path) -> tuple[np.ndarray, list[str]]:
    """Return (BGR uint8 image, notes on any conversion). Raises ImageError naming the problem."""
    notes: list[str] = []
    if isinstance(image, (str, Path)):
        import cv2

        p = Path(image)
        arr = read_image_file(p, cv2.IMREAD_UNCHANGED)
        # OpenCV decodes colour files to BGR(A) already
        return ensure_bgr_uint8(arr, notes, channels_are="bgr", origin=str(p)), notes
    return ensure_bgr_uint8(image, notes, channels_are="bgr", origin="image array"), notes


_JPEG_SOI, _JPEG_EOI = b"\xff\xd8", b"\xff\xd9"
_PNG_SIGNATURE, _PNG_IEND = b"\x89PNG\r\n\x1a\n", b"IEND\xaeB`\x82"


def truncation(data: bytes) -> str | None:
    """Why a JPEG or PNG file's bytes are cut short, or None when they end as the format requires.

    libjpeg decodes a truncated JPEG without an error (the missing rows come out grey), so the
    file's own end marker is checked: EOI for JPEG, the IEND chunk for PNG. Padding after the end
    marker (zeros, whitespace) is tolerated; other formats are left to the decoder.
    """
    end = data.rstrip(b"\x00\r\n\t ")
    if data[:2] == _JPEG_SOI and not end.endswith(_JPEG_EOI):
        return "JPEG without its end-of-image marker"
    if data[:8] == _PNG_SIGNATURE and not end.endswith(_PNG_IEND):
        return "PNG without its IEND chunk"
    return None


def read_image_file(path: str | Path, flags: int | None = None) -> np.ndarray:
    """Decode an image file whole (never a truncated file in part); ImageError names the file."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise ImageError(f"image file not found: {p}")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ImageError(f"cannot read image file {p}: {exc.strerror or exc}") from None
    if not data:
        raise ImageError(f"cannot decode image file {p}: the file is empty")
    cut = truncation(data)
    if cut is not None:
        raise ImageError(f"image file {p} is truncated ({cut})")
    try:
        arr = cv2.imdecode(
            np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED if flags is None else flags
        )
    except cv2.error:
        arr = None
    if arr is None:
        raise ImageError(f"cannot decode image file {p} (not an image, or corrupt)")
    return arr


def is_colourless(image_bgr: np.ndarray, tolerance: int = 3) -> bool:
    """True when an HxWx3 image carries no colour: a grayscale frame, possibly stored in 3 channels.

    JPEG round-trips of a grey frame leave the channels within a level or two of each other; a
    colour photo of a grey scene still has a few coloured pixels (the tolerance is on the 99.5th
    percentile of the channel spread, on every 4th pixel).
    """
    img = np.asarray(image_bgr)
    if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
        return True
    return float(np.percentile(channel_spread(img), 99.5)) <= tolerance


def channel_spread(image: np.ndarray) -> np.ndarray:
    """Max minus min over the (first three) channels on every 4th pixel (int16): `is_colourless`'s
    statistic. Three channels are compared plane by plane (a reduction over a last axis of 3 costs
    ten times more; the same integers)."""
    sub = image[::4, ::4, :3].astype(np.int16)
    if sub.shape[2] != 3:
        return sub.max(axis=2) - sub.min(axis=2)
    b, g, r = sub[..., 0], sub[..., 1], sub[..., 2]
    return np.maximum(np.maximum(b, g), r) - np.minimum(np.minimum(b, g), r)


def ensure_bgr_uint8(
    arr, notes: list[str], channels_are: str = "bgr", origin: str = "image"
) -> np.ndarray:
    """Validate and convert an array to HxWx3 uint8 BGR; conversions are appended to `notes`."""
    import cv2

    if not isinstance(arr, np.ndarray):
        raise ImageError(f"{origin}: expected a numpy array or a path, got {type(arr).__name__}")
    if arr.size == 0:
        raise ImageError(f"{origin}: the image is empty (shape {arr.shape})")
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (1, 3, 4)):
        raise ImageError(f"{origin}: expected shape HxW, HxWx1, HxWx3 or HxWx4, got {arr.shape}")
    h, w = arr.shape[:2]
    if min(h, w) < MIN_SIDE_PX:
        raise ImageError(
            f"{origin}: image is {w}x{h} px; at least {MIN_SIDE_PX}x{MIN_SIDE_PX} px is needed"
        )
    if arr.dtype == np.uint8:
        out = arr
    elif arr.dtype == np.uint16:
        out = (arr / 257.0).round().astype(np.uint8)
        notes.append(f"{origin}: 16-bit image converted to 8-bit")
    elif np.issubdtype(arr.dtype, np.floating):
        if not np.all(np.isfinite(arr)):
            raise ImageError(f"{origin}: float image holds NaN or inf values")
        lo, hi = float(arr.min()), float(arr.max())
        if lo < 0.0 or hi > 1.0:
            raise ImageError(
                f"{origin}: float image values span [{lo:.3g}, {hi:.3g}]; expected [0, 1] "
                "(or pass uint8 0-255)"
            )
        out = (arr * 255.0).round().astype(np.uint8)
        notes.append(f"{origin}: float image in [0, 1] converted to uint8")
    else:
        raise ImageError(
            f"{origin}: unsupported pixel type {arr.dtype}; use uint8 (or float in [0, 1])"
        )
    if out.ndim == 2 or out.shape[2] == 1:
        out = cv2.cvtColor(out.reshape(h, w), cv2.COLOR_GRAY2BGR)
        notes.append(f"{origin}: grayscale image converted to 3-channel BGR")
    elif out.shape[2] == 4:
        out = cv2.cvtColor(out, cv2.COLOR_BGRA2BGR if channels_are == "bgr" else cv2.COLOR_RGBA2BGR)
        notes.append(f"{origin}: alpha channel dropped (4-channel image converted to BGR)")
    return np.ascontiguousarray(out)
