"""Occlusion awareness (after MetaGraspNetV2): is the target overlapped by another detection or cut
by the image border? Then its measured size is a lower bound and its weight unreliable.

`assess_occlusion` makes the `Occlusion` record; `widen_size` and `plan_for_upper_bound` carry the
flag into the size uncertainty and the weight the force plan uses.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..config import OcclusionConfig
from ..errors import InputError
from ..records import Detection, ObjectSize, Occlusion, WeightEstimate


def box_iou(a: Sequence[float], b: Sequence[float]) -> float:
    """Intersection over union of two x0 y0 x1 y1 boxes.

    >>> box_iou((0, 0, 10, 10), (5, 0, 15, 10))
    0.3333333333333333
    """
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _union_area_in(box: Sequence[float], others: list[Sequence[float]]) -> float:
    """Exact area of the union of ``others`` clipped to ``box`` (coordinate compression)."""
    x0, y0, x1, y1 = box
    clipped = []
    for o in others:
        c = (max(x0, o[0]), max(y0, o[1]), min(x1, o[2]), min(y1, o[3]))
        if c[2] > c[0] and c[3] > c[1]:
            clipped.append(c)
    if not clipped:
        return 0.0
    arr = np.asarray(clipped, dtype=np.float64)
    xs = np.unique(arr[:, [0, 2]])
    ys = np.unique(arr[:, [1, 3]])
    cx = (xs[:-1] + xs[1:]) / 2.0
    cy = (ys[:-1] + ys[1:]) / 2.0
    gx, gy = np.meshgrid(cx, cy)  # a cell is covered when its centre lies in any clipped box
    covered = np.zeros(gx.shape, dtype=bool)
    for c in arr:
        covered |= (gx > c[0]) & (gx < c[2]) & (gy > c[1]) & (gy < c[3])
    areas = np.outer(np.diff(ys), np.diff(xs))
    return float(areas[covered].sum())


def _region(det: Detection, h: int, w: int) -> np.ndarray:
    """A detection's pixels: its mask, or its box rasterised by pixel centres."""
    if det.mask is not None:
        m = det.mask.decode()
        if m.shape != (h, w):
            raise InputError(
                f"detection mask is {m.shape[1]}x{m.shape[0]} but the image is {w}x{h}"
            )
        return m
    x0, y0, x1, y1 = det.bbox_xyxy
    cols = (np.arange(w) + 0.5 > x0) & (np.arange(w) + 0.5 < x1)
    rows = (np.arange(h) + 0.5 > y0) & (np.arange(h) + 0.5 < y1)
    return rows[:, None] & cols[None, :]


def assess_occlusion(
    target_index: int,
    detections: Sequence[Detection],
    image_wh: tuple[int, int],
    cfg: OcclusionConfig | None = None,
) -> Occlusion:
    """Flag the target ``detections[target_index]`` when other detections cover more than
    ``cfg.max_overlap`` of it, or when its box touches the image border.

    Another detection whose box has IoU >= ``cfg.duplicate_iou`` with the target's is a second
    label on the same object, not an occluder. Without masks the covered share is exact box
    geometry; with a mask on the target or an overlapping detection it is counted in pixels.
    Depth is not known, so an object behind the target counts too: the flag means "may be hidden".

    >>> a = Detection(category="cup", bbox_xyxy=(100, 100, 200, 200))
    >>> b = Detection(category="bottle", bbox_xyxy=(150, 100, 260, 200))
    >>> assess_occlusion(0, [a, b], (640, 480)).overlap_fraction
    0.5
    """
    cfg = cfg or OcclusionConfig()
    if not 0 <= target_index < len(detections):
        raise InputError(f"target index {target_index} is outside the {len(detections)} detections")
    w, h = int(image_wh[0]), int(image_wh[1])
    target = detections[target_index]
    tb = target.bbox_xyxy
    occluders = [
        i
        for i, d in enumerate(detections)
        if i != target_index and 0.0 < box_iou(tb, d.bbox_xyxy) < cfg.duplicate_iou
    ]
    use_mask = target.mask is not None or any(detections[i].mask is not None for i in occluders)
    if not occluders:
        frac = 0.0
    elif use_mask:
        region = _region(target, h, w)
        area = int(region.sum())
        cover = np.zeros_like(region)
        for i in occluders:
            cover |= _region(detections[i], h, w)
        frac = float((region & cover).sum()) / area if area else 0.0
    else:
        box_area = (tb[2] - tb[0]) * (tb[3] - tb[1])
        frac = _union_area_in(tb, [detections[i].bbox_xyxy for i in occluders]) / box_area
    frac = min(max(frac, 0.0), 1.0)
    m = cfg.border_margin_px
    cut = [
        side
        for side, touches in (
            ("left", tb[0] <= m),
            ("top", tb[1] <= m),
            ("right", tb[2] >= w - m),
            ("bottom", tb[3] >= h - m),
        )
        if touches
    ]
    overlapped = frac > cfg.max_overlap
    return Occlusion(
        occluded=overlapped or bool(cut),
        overlap_fraction=frac,
        occluders=occluders if overlapped else [],
        cut_sides=cut,
        method="mask" if use_mask else "box",
    )


def occlusion_warning(occ: Occlusion, detections: Sequence[Detection] = ()) -> str | None:
    """The warning for an occluded target, or None."""
    if not occ.occluded:
        return None
    parts = []
    if occ.occluders:
        names = sorted({detections[i].category for i in occ.occluders if i < len(detections)})
        by = f" by {', '.join(names)}" if names else ""
        parts.append(f"{occ.overlap_fraction:.0%} of its {occ.method} overlapped{by}")
    if occ.cut_sides:
        parts.append(f"cut by the image border ({', '.join(occ.cut_sides)})")
    return (
        f"target may be occluded: {' and '.join(parts)}; its size is a lower bound, the weight "
        "unreliable (force planned for the weight's upper bound)"
    )


def widen_size(size: ObjectSize, occ: Occlusion, cfg: OcclusionConfig | None = None) -> ObjectSize:
    """The size with ``cfg.size_rel_std`` (relative, 1-sigma) added in quadrature to each dimension
    the occlusion affects: both when overlapped; width for a left/right cut and height for a
    top/bottom cut of a box measurement (both for a mask, whose axes are not the image's)."""
    cfg = cfg or OcclusionConfig()
    if not occ.occluded or cfg.size_rel_std == 0.0:
        return size
    horiz = bool({"left", "right"} & set(occ.cut_sides))
    vert = bool({"top", "bottom"} & set(occ.cut_sides))
    overlapped = bool(occ.occluders)
    by_axis = size.method == "bbox"
    widen_w = overlapped or (horiz if by_axis else horiz or vert)
    widen_h = overlapped or (vert if by_axis else horiz or vert)
    r = cfg.size_rel_std
    w_std = math.hypot(size.width_std_cm, r * size.width_cm) if widen_w else size.width_std_cm
    h_std = math.hypot(size.height_std_cm, r * size.height_cm) if widen_h else size.height_std_cm
    return size.model_copy(update={"width_std_cm": w_std, "height_std_cm": h_std})


def plan_for_upper_bound(weight: WeightEstimate) -> WeightEstimate:
    """The weight with the force plan moved to its upper bound (an occluded target may be larger
    and heavier than it looks; the plan's force caps still bound the result)."""
    note = f"target occluded: force planned for the upper weight bound {weight.upper_g:.0f} g"
    return weight.model_copy(
        update={"planning_g": weight.upper_g, "assumptions": [*weight.assumptions, note]}
    )
