"""The crop policy of the material stage: a square region at the target's centre (paper Sec. 5).
Pure numpy, shared by the classifier and the training-set generator so both cut crops alike."""

from __future__ import annotations

import numpy as np

from ..errors import ImageError

MIN_CROP_PX = 16
"""A crop smaller than this on a side (image too small) is refused: there is no texture to read."""

MIN_SIDE_PX = 96
"""Small boxes are widened to this side so that some surface is visible around the centre."""


def check_image(image: np.ndarray, name: str = "image") -> np.ndarray:
    """Return an HxWx3 uint8 view of ``image`` or raise ImageError naming the problem."""
    if not isinstance(image, np.ndarray):
        raise ImageError(f"{name} must be a numpy array, got {type(image).__name__}")
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ImageError(f"{name} must be HxWx3 (BGR), got shape {image.shape}")
    if image.shape[2] == 4:
        image = image[:, :, :3]
    if image.dtype != np.uint8:
        raise ImageError(f"{name} must be uint8, got {image.dtype}")
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise ImageError(f"{name} is empty: shape {image.shape}")
    return image


def crop_box(
    image_hw: tuple[int, int], bbox_xyxy, crop_size: int = 362, min_side: int = MIN_SIDE_PX
) -> tuple[int, int, int, int]:
    """Integer square (x0, y0, x1, y1) centred on the box centre, inside the image.

    Side = the box's longer side clamped to [min_side, crop_size] px (362 by default, the paper's
    input), then shrunk to fit the image; the square is shifted, not cut, at the image border.

    >>> crop_box((720, 1280), (600, 300, 700, 420))
    (590, 300, 710, 420)
    >>> crop_box((720, 1280), (0, 0, 1280, 720))
    (459, 179, 821, 541)
    """
    h, w = int(image_hw[0]), int(image_hw[1])
    x0, y0, x1, y1 = (float(v) for v in bbox_xyxy)
    side = int(round(min(max(max(x1 - x0, y1 - y0), min_side), crop_size)))
    side = max(1, min(side, h, w))
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    left = int(round(cx - side / 2.0))
    top = int(round(cy - side / 2.0))
    left = min(max(left, 0), w - side)
    top = min(max(top, 0), h - side)
    return left, top, left + side, top + side


def object_crop_box(
    image_hw: tuple[int, int], bbox_xyxy, mask: np.ndarray | None = None, crop_size: int = 362
) -> tuple[int, int, int, int]:
    """crop_box, except that when ``mask`` is given and the box centre misses the object (a fork,
    a wine glass) the square is centred on the object's most interior pixel and sized to twice its
    inner radius (at least ``MIN_SIDE_PX``), so that it shows the object's surface."""
    h, w = int(image_hw[0]), int(image_hw[1])
    box = tuple(float(v) for v in bbox_xyxy)
    if mask is not None and mask.any():
        cx, cy = (box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0
        ix, iy = int(np.clip(round(cx), 0, w - 1)), int(np.clip(round(cy), 0, h - 1))
        if not mask[iy, ix]:
            import cv2

            dist = cv2.distanceTransform(np.pad(mask, 1).astype(np.uint8), cv2.DIST_L2, 5)[
                1:-1, 1:-1
            ]
            py, px = np.unravel_index(int(np.argmax(dist)), dist.shape)
            r = float(dist[py, px])
            box = (px - r, py - r, px + r, py + r)
    return crop_box((h, w), box, crop_size)


def crop(image: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    x0, y0, x1, y1 = box
    out = image[y0:y1, x0:x1]
    if min(out.shape[:2]) < MIN_CROP_PX:
        raise ImageError(
            f"material crop is {out.shape[1]}x{out.shape[0]} px, smaller than {MIN_CROP_PX} px: "
            "the image is too small to read a surface material"
        )
    return out


def is_blank(crop_bgr: np.ndarray, min_std: float = 2.0) -> bool:
    """True when the crop has (almost) no texture: luminance std below ``min_std`` grey levels."""
    grey = crop_bgr.astype(np.float32) @ np.array([0.114, 0.587, 0.299], np.float32)
    return float(grey.std()) < min_std


def tile_boxes(
    image_hw: tuple[int, int],
    bbox_xyxy,
    mask: np.ndarray | None = None,
    n: int = 4,
    min_inside: float = 0.6,
    min_side: int = 48,
) -> list[tuple[int, int, int, int]]:
    """Up to ``n`` square tiles inside the object, for the object-level decision.

    The tiles sit on the object's long axis (a bottle, a spoon) or on a 2x2 grid (a round or
    square box), each of side ``0.5 * min(box w, box h)`` (at least ``min_side``) so that they
    show the object's surface rather than its outline. With ``mask`` (H, W) bool, a tile is kept
    only when at least ``min_inside`` of its pixels are on the object.

    >>> tile_boxes((720, 1280), (100, 100, 300, 300))
    [(125, 125, 225, 225), (175, 125, 275, 225), (125, 175, 225, 275), (175, 175, 275, 275)]
    >>> tile_boxes((720, 1280), (100, 100, 160, 400), n=3)
    [(106, 151, 154, 199), (106, 226, 154, 274), (106, 301, 154, 349)]
    """
    h, w = int(image_hw[0]), int(image_hw[1])
    x0, y0, x1, y1 = (float(v) for v in bbox_xyxy)
    x0, y0, x1, y1 = max(0.0, x0), max(0.0, y0), min(float(w), x1), min(float(h), y1)
    bw, bh = x1 - x0, y1 - y0
    if n < 1 or bw < 1 or bh < 1:
        return []
    side = int(round(max(min_side, 0.5 * min(bw, bh))))
    side = max(1, min(side, h, w))
    if max(bw, bh) >= 1.8 * min(bw, bh):  # elongated: tiles along the long axis
        ts = [(i + 1) / (n + 1) for i in range(n)]
        centres = [
            (x0 + bw / 2, y0 + t * bh) if bh >= bw else (x0 + t * bw, y0 + bh / 2) for t in ts
        ]
    else:
        grid = [(0.375, 0.375), (0.625, 0.375), (0.375, 0.625), (0.625, 0.625)]
        centres = [(x0 + fx * bw, y0 + fy * bh) for fx, fy in grid[:n]]
    out = []
    for cx, cy in centres:
        left = min(max(int(round(cx - side / 2.0)), 0), w - side)
        top = min(max(int(round(cy - side / 2.0)), 0), h - side)
        box = (left, top, left + side, top + side)
        if mask is not None and mask.any():
            inside = float(mask[box[1] : box[3], box[0] : box[2]].mean())
            if inside < min_inside:
                continue
        if box not in out:
            out.append(box)
    return out
