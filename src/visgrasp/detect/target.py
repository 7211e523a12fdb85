"""The target next to the glove: the marker-only filter and Eq. 4-5's choice among the detections
(the signs made penalties, docs/decisions.md "Target selection").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from ..config import ArucoConfig
from ..errors import NoTargetError
from ..records import Detection, MarkerPose, TargetSelection


def covers_marker_only(det: Detection, marker: MarkerPose, max_sides: float = 2.0) -> bool:
    """A detection no larger than ``max_sides`` marker widths centred on the marker is the marker
    itself (COCO models sometimes call a printed square a 'cell phone')."""
    corners = np.asarray(marker.corners_px)
    side = float(np.linalg.norm(corners[0] - corners[1]))
    x0, y0, x1, y1 = det.bbox_xyxy
    cx, cy = marker.center_px
    inside = x0 <= cx <= x1 and y0 <= cy <= y1
    return inside and (x1 - x0) < max_sides * side and (y1 - y0) < max_sides * side


def drop_marker_only(
    detections: list[Detection], marker: MarkerPose, config: ArucoConfig | None = None
) -> list[Detection]:
    """The detections without those that are only the glove's marker (`covers_marker_only` at
    ``aruco.marker_only_max_sides``; None keeps them all)."""
    max_sides = (config or ArucoConfig()).marker_only_max_sides
    if max_sides is None:
        return list(detections)
    return [d for d in detections if not covers_marker_only(d, marker, max_sides)]


def selection_distances(
    detections: list[Detection], marker: MarkerPose, config: ArucoConfig | None = None
) -> list[float]:
    """Eq. 4 with the signs made penalties (docs/decisions.md):

    d_n = w0 * s * (x_s - x_m) + w1 * (y_m - y_s) + ||s_n - s_m||, where s = +1 for a
    right-handed glove (objects right of the marker, on the thumb side, are penalised) and
    -1 for a left-handed one; image y grows downwards, so y_m - y_s > 0 means 'above'.
    """
    cfg = config or ArucoConfig()
    xm, ym = marker.center_px
    side = 1.0 if cfg.handedness == "right" else -1.0
    out = []
    for det in detections:
        xs, ys = det.center
        dist = math.hypot(xs - xm, ys - ym)
        out.append(cfg.w0 * side * (xs - xm) + cfg.w1 * (ym - ys) + dist)
    return out


def _tie_key(distance: float) -> float:
    """Eq. 5's comparison key of a weighted distance: rounded so that distances equal but for
    float noise tie (and the tie goes to the score, then the list order)."""
    return round(distance, 6)


def select_target(
    detections: list[Detection], marker: MarkerPose, config: ArucoConfig | None = None
) -> TargetSelection:
    """Eq. 5: the detection with the smallest weighted distance; ties go to the higher score,
    then to the earlier detection. ``aruco.max_target_distance_px`` rejects far ones."""
    cfg = config or ArucoConfig()
    if not detections:
        raise NoTargetError("marker found but no graspable object was detected in the image")
    dists = selection_distances(detections, marker, cfg)
    order = sorted(
        range(len(detections)), key=lambda i: (_tie_key(dists[i]), -detections[i].score, i)
    )
    idx = order[0]
    limit = cfg.max_target_distance_px
    if limit is not None:
        xs, ys = detections[idx].center
        if math.hypot(xs - marker.center_px[0], ys - marker.center_px[1]) > limit:
            raise NoTargetError(
                f"no object within {limit:.0f} px of the marker (nearest is farther away)"
            )
    return TargetSelection(
        index=idx,
        target=detections[idx],
        distances=dists,
        w0=cfg.w0,
        w1=cfg.w1,
        handedness=cfg.handedness,
    )


def target_rank(
    marker: MarkerPose, config: ArucoConfig | None = None, drop_config: ArucoConfig | None = None
) -> Callable[[list[Detection]], Sequence[float]]:
    """The order in which `select_target` (with ``config``) after `drop_marker_only` (with
    ``drop_config``, default ``config``) prefers detections, as a rank per detection (smaller
    first): Eq. 4's distance as `select_target` compares it (rounded: equal ranks tie), inf
    for a box `drop_marker_only` drops. A detector that takes it
    (``takes_target_rank``) may skip work on boxes that cannot be the target
    (detect/target_check.py)."""
    cfg = config or ArucoConfig()
    max_sides = (drop_config or cfg).marker_only_max_sides

    def rank(detections: list[Detection]) -> list[float]:
        dists = selection_distances(detections, marker, cfg)
        return [
            math.inf
            if max_sides is not None and covers_marker_only(d, marker, max_sides)
            else _tie_key(r)
            for d, r in zip(detections, dists)
        ]

    return rank


class TargetSelector:
    """The target stage's object: `select_target` with a marker config (Eq. 4-5's weights, the
    handedness, the distance limit)."""

    def __init__(self, config: ArucoConfig | None = None) -> None:
        self.config = config or ArucoConfig()

    def selection_distances(self, detections: list[Detection], marker: MarkerPose) -> list[float]:
        return selection_distances(detections, marker, self.config)

    def select_target(self, detections: list[Detection], marker: MarkerPose) -> TargetSelection:
        return select_target(detections, marker, self.config)
