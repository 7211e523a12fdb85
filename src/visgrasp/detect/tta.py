"""Rotation test-time augmentation: the image turned by a multiple of 90 degrees, and the boxes
found on it mapped back to the original frame exactly (a quarter turn permutes pixels, nothing is resampled).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import DetectionError
from ..records import Detection, MaskRLE

ANGLES_DEG = (0, 90, 180, 270)


def _turns(angle_deg: int) -> int:
    if angle_deg not in ANGLES_DEG:
        raise DetectionError(f"rotation must be one of {ANGLES_DEG} degrees, got {angle_deg}")
    return angle_deg // 90


def rotate_image(image: np.ndarray, angle_deg: int) -> np.ndarray:
    """The image turned counter-clockwise by `angle_deg` (as it appears on screen), contiguous:
    `rotate_image_reference`'s pixels, by cv2.rotate for a uint8 frame (one pass, several
    times faster than numpy's strided copy; tests/detect/test_multipass.py compares the two)."""
    k = _turns(angle_deg)
    if k and image.dtype == np.uint8 and image.ndim in (2, 3) and image.size:
        import cv2

        code = (cv2.ROTATE_90_COUNTERCLOCKWISE, cv2.ROTATE_180, cv2.ROTATE_90_CLOCKWISE)[k - 1]
        return cv2.rotate(image, code)
    return rotate_image_reference(image, angle_deg)


def rotate_image_reference(image: np.ndarray, angle_deg: int) -> np.ndarray:
    """`rotate_image` by numpy (any dtype and shape)."""
    return np.ascontiguousarray(np.rot90(image, _turns(angle_deg)))


def box_to_original(
    box_xyxy: Sequence[float], angle_deg: int, image_wh: tuple[int, int]
) -> tuple[float, float, float, float]:
    """A box found on `rotate_image(img, angle_deg)`, in the pixel frame of `img` (size `image_wh`).

    Coordinates are continuous (pixel edges): a counter-clockwise quarter turn sends a point
    (x, y) of a W-wide image to (y, W - x), so a point (x', y') of the turned image came from (W - y', x').
    """
    w, h = image_wh
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    k = _turns(angle_deg)
    if k == 0:
        return (x0, y0, x1, y1)
    if k == 1:
        return (w - y1, x0, w - y0, x1)
    if k == 2:
        return (w - x1, h - y1, w - x0, h - y0)
    return (y0, h - x1, y1, h - x0)


def detections_to_original(
    dets: Sequence[Detection], angle_deg: int, image_wh: tuple[int, int]
) -> list[Detection]:
    """`box_to_original` for each detection (and its mask, turned back)."""
    k = _turns(angle_deg)
    out = []
    for d in dets:
        update: dict = {"bbox_xyxy": box_to_original(d.bbox_xyxy, angle_deg, image_wh)}
        if d.mask is not None and k:
            update["mask"] = MaskRLE.encode(np.rot90(d.mask.decode(), -k))
        out.append(d.model_copy(update=update))
    return out
