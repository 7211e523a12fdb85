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
        if not p.is_file():
            raise ImageError(f"image file not found: {p}")
        data = np.fromfile(str(p), dtype=np.uint8)
        arr = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if arr is None:
            raise ImageError(f"cannot decode image file {p} (not an image, or truncated)")
        # OpenCV decodes colour files to BGR(A) already
        return ensure_bgr_uint8(arr, notes, channels_are="bgr", origin=str(p)), notes
    return ensure_bgr_uint8(image, notes, channels_are="bgr", origin="image array"), notes


def ensure_bgr_uint8(arr, notes: list[str], channels_are: str = "bgr", origin: str = "image") -> np.ndarray:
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
        raise ImageError(f"{origin}: image is {w}x{h} px; at least {MIN_SIDE_PX}x{MIN_SIDE_PX} px is needed")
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
        raise ImageError(f"{origin}: unsupported pixel type {arr.dtype}; use uint8 (or float in [0, 1])")
    if out.ndim == 2 or out.shape[2] == 1:
        out = cv2.cvtColor(out.reshape(h, w), cv2.COLOR_GRAY2BGR)
        notes.append(f"{origin}: grayscale image converted to 3-channel BGR")
    elif out.shape[2] == 4:
        out = cv2.cvtColor(out, cv2.COLOR_BGRA2BGR if channels_are == "bgr" else cv2.COLOR_RGBA2BGR)
        notes.append(f"{origin}: alpha channel dropped (4-channel image converted to BGR)")
    return np.ascontiguousarray(out)
