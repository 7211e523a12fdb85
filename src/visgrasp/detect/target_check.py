"""The photo check of the head's boxes (``detector.photo_check_head``) only where it can change the
grasp target: ``detector.photo_check_head_scope`` "target".

The check changes a head box's category, never its box or score, and the target rule (Eq. 4-5,
`detect.target.select_target`) ranks detections by their box centres (ties: score, then list
order). A category change can still move which boxes survive the union's last steps (class-aware
NMS, ``cross_class_iou``, ``cutlery_in_cup_share``), but each of those compares overlapping boxes
only. So the pooled boxes fall into groups that overlap one another (connected components of
"the boxes intersect"), and what survives of a group depends on that group alone (while the
merge's ``max_detections`` cap cuts nothing: with more boxes than that everything is checked).

A group whose checkable head boxes are all checked (or that has none) is settled: its survivors
are those of the full check. Groups are checked nearest first (by the smallest rank of any of
their boxes) while that rank could still reach the best survivor of the settled groups (rounded
as `select_target` rounds, ties checked); the groups left over hold only boxes ranked strictly
worse than a survivor, so none of them can be the target, whatever the check would have called
them. The target (its box, category and score) is then the one the full check gives; the other
detections' categories may differ, and those left unchecked say so in ``source`` (UNCHECKED).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from ..records import Detection
from .photo_check import IMAGENET_CLASSES

UNCHECKED = "+unchecked"  # appended to the source of a head box the check skipped
# boxes nearer than this (px) count as overlapping: a margin over cv2's own IoU arithmetic
TOUCH_PX = 1.0

Rank = Callable[[list[Detection]], Sequence[float]]
Relabel = Callable[[np.ndarray, list[Detection]], list[Detection]]
Finish = Callable[[list[Detection], list[Detection]], list[Detection]]


def overlap_groups(boxes: Sequence[Sequence[float]], touch_px: float = TOUCH_PX) -> list[int]:
    """A group label per box: boxes that intersect (grown by ``touch_px`` on each side), directly
    or through others, share one; labels are the smallest index of their group."""
    n = len(boxes)
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    b = np.asarray(boxes, dtype=float).reshape(n, 4)
    for i in range(n):
        for j in range(i + 1, n):
            across = min(b[i, 2], b[j, 2]) + 2 * touch_px - max(b[i, 0], b[j, 0])
            down = min(b[i, 3], b[j, 3]) + 2 * touch_px - max(b[i, 1], b[j, 1])
            if across > 0 and down > 0:
                ri, rj = root(i), root(j)
                parent[max(ri, rj)] = min(ri, rj)
    return [root(i) for i in range(n)]


def check_for_target(
    image_bgr: np.ndarray,
    dets: list[Detection],
    head: list[Detection],
    relabel: Relabel,
    finish: Finish,
    rank: Rank,
    max_detections: int | None,
) -> tuple[list[Detection], int]:
    """``finish(dets, head)`` with ``relabel`` (the photo check) applied to the head boxes that
    can decide the target ranked by ``rank`` (smaller is nearer; inf for a box the caller drops);
    the others keep their category and get UNCHECKED in their source. Returns the detections and
    how many head boxes were checked."""
    todo = [k for k, h in enumerate(head) if h.category in IMAGENET_CLASSES]
    if not todo:
        return finish(dets, head), 0
    pooled = [*dets, *head]
    if max_detections and len(pooled) > max_detections:  # the cap couples far boxes
        return finish(dets, relabel(image_bgr, head)), len(todo)
    group = overlap_groups([d.bbox_xyxy for d in pooled])
    keys = [float(k) for k in rank(pooled)]  # as select_target compares them (target_rank)
    n = len(dets)
    bound: dict[int, float] = {}
    for g, k in zip(group, keys):
        bound[g] = min(bound.get(g, math.inf), k)
    pending = {group[n + k] for k in todo}
    cur = list(head)
    checked = 0
    while True:
        out = finish(dets, cur)
        at = {id(x): i for i, x in enumerate([*dets, *cur])}
        best = min(
            (keys[at[id(o)]] for o in out if group[at[id(o)]] not in pending), default=math.inf
        )
        near = [g for g in pending if bound[g] <= best]
        if not near:
            break
        g = min(near, key=lambda g: (bound[g], g))
        ks = [k for k in todo if group[n + k] == g]
        for k, d in zip(ks, relabel(image_bgr, [head[k] for k in ks])):
            cur[k] = d
        checked += len(ks)
        pending.discard(g)
    left = {id(cur[k]) for k in todo if group[n + k] in pending}
    marked = [
        o.model_copy(update={"source": o.source + UNCHECKED}) if id(o) in left else o for o in out
    ]
    return marked, checked
