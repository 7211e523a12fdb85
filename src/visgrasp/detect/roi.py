"""Marker-guided region of interest: the square around the glove's marker where the target sits,
cut out so the detector sees it at a higher effective resolution, and its boxes put back in the frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import DetectionError
from ..records import Detection, MaskRLE

# A box edge this close (px) to a crop edge that is not a frame edge was cut by the crop.
CUT_MARGIN_PX = 2.0


def marker_side_px(corners_px: Sequence[Sequence[float]] | np.ndarray) -> float:
    """Mean length of the marker's four edges in pixels."""
    c = np.asarray(corners_px, dtype=float)
    if c.shape != (4, 2) or not np.all(np.isfinite(c)):
        raise DetectionError(f"marker corners must be 4 finite (x, y) points, got shape {c.shape}")
    return float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))


def marker_roi(
    corners_px: Sequence[Sequence[float]], image_wh: tuple[int, int], sides: float
) -> tuple[int, int, int, int]:
    """Integer crop (x0, y0, x1, y1) of `sides` marker sides square around the marker centre.

    The square is moved, not shrunk, to stay inside the frame where it fits (a square keeps the
    detector's square input undistorted); a side longer than the frame is clipped to the frame.
    """
    w, h = int(image_wh[0]), int(image_wh[1])
    if w <= 0 or h <= 0:
        raise DetectionError(f"image size must be positive, got {w}x{h}")
    if not sides > 0:
        raise DetectionError(f"ROI size must be a positive number of marker sides, got {sides}")
    c = np.asarray(corners_px, dtype=float)
    span = sides * marker_side_px(c)
    cx, cy = c.mean(axis=0)

    def _axis(centre: float, length: int) -> tuple[int, int]:
        size = int(round(min(span, length)))
        lo = int(round(centre - size / 2.0))
        lo = min(max(lo, 0), length - size)
        return lo, lo + size

    x0, x1 = _axis(cx, w)
    y0, y1 = _axis(cy, h)
    if x1 - x0 < 1 or y1 - y0 < 1:
        raise DetectionError(f"marker ROI is empty ({x0}, {y0}, {x1}, {y1}) in a {w}x{h} image")
    return x0, y0, x1, y1


def is_cut(
    box_xyxy: Sequence[float], roi_xyxy: tuple[int, int, int, int], image_wh: tuple[int, int]
) -> bool:
    """Whether a box in the crop's pixels touches an edge of crop `roi_xyxy` that is not also an
    edge of the frame (within CUT_MARGIN_PX): the crop cut that object."""
    x0, y0, x1, y1 = roi_xyxy
    w, h = image_wh
    bx0, by0, bx1, by1 = box_xyxy
    return (
        (x0 > 0 and bx0 <= CUT_MARGIN_PX)
        or (y0 > 0 and by0 <= CUT_MARGIN_PX)
        or (x1 < w and bx1 >= x1 - x0 - CUT_MARGIN_PX)
        or (y1 < h and by1 >= y1 - y0 - CUT_MARGIN_PX)
    )


def boxes_to_frame(
    dets: Sequence[Detection],
    roi_xyxy: tuple[int, int, int, int],
    image_wh: tuple[int, int],
    drop_cut: bool = True,
) -> list[Detection]:
    """Detections made on the crop `roi_xyxy`, in frame pixels (an exact shift by the crop's origin).

    With `drop_cut`, a box touching a crop edge that is not also a frame edge is dropped: the crop
    cut that object, so its box is too small, and the full-frame pass sees the whole of it.
    """
    x0, y0, x1, y1 = roi_xyxy
    w, h = image_wh
    cw, ch = x1 - x0, y1 - y0
    out = []
    for d in dets:
        bx0, by0, bx1, by1 = d.bbox_xyxy
        if drop_cut and is_cut(d.bbox_xyxy, roi_xyxy, image_wh):
            continue
        update: dict = {"bbox_xyxy": (bx0 + x0, by0 + y0, bx1 + x0, by1 + y0)}
        if d.mask is not None:
            m = d.mask.decode()
            if m.shape != (ch, cw):
                raise DetectionError(
                    f"detector mask is {m.shape[1]}x{m.shape[0]}, expected the crop's {cw}x{ch}"
                )
            full = np.zeros((h, w), dtype=bool)
            full[y0:y1, x0:x1] = m
            update["mask"] = MaskRLE.encode(full)
        out.append(d.model_copy(update=update))
    return out
