"""The paper's measures: R_s (Eq. 23), mAP@0.5 with strict one-to-one matching, size and weight errors.

Pure functions of numbers and boxes, no I/O; `visgrasp eval` and the benchmark scripts build on them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..detect.occlusion import box_iou
from ..errors import VisgraspError

# Table 3 of the paper: (object, true w, true h, predicted w, predicted h), cm. Golden MAPE 26.86%.
PAPER_TABLE3: tuple[tuple[str, float, float, float, float], ...] = (
    ("plastic bottle A", 6.5, 11, 8, 13),
    ("plastic bottle B", 7, 20, 8, 21),
    ("plastic spoon", 13, 4, 14, 3.5),
    ("plastic fork", 14, 4, 14, 3.5),
    ("plastic cup", 12, 10, 14, 11),
    ("plastic ball", 7, 7, 6.8, 6.8),
    ("metal spoon", 18, 3.5, 14.1, 6.7),
    ("metal fork", 18, 2.5, 12, 6),
    ("metal cup", 14, 9, 13.4, 10.6),
    ("wood spoon", 16.5, 4, 11, 7.8),
    ("glass cup", 12, 14, 12.9, 15.1),
    ("wine glass", 20, 5.5, 19.4, 7.3),
    ("ceramic cup", 19, 11.5, 18.8, 15.2),
    ("ceramic bowl", 17.5, 17.5, 17, 10),
    ("cell phone", 15, 7.5, 12, 8.2),
)


iou = box_iou  # the detect stage's box IoU, under the name the metrics have always used


def ape_pct(true: float, pred: float) -> float:
    """Absolute percentage error |pred - true| / true * 100."""
    if not true > 0:
        raise VisgraspError(f"true value must be > 0 for a percentage error, got {true}")
    return abs(pred - true) / true * 100.0


def size_area_ape_pct(true_wh: Sequence[float], pred_wh: Sequence[float]) -> float:
    """Table 3's "diff": the absolute percentage error of the area w*h.

    >>> round(size_area_ape_pct((6.5, 11), (8, 13)), 1)
    45.5
    """
    return ape_pct(true_wh[0] * true_wh[1], pred_wh[0] * pred_wh[1])


def mape_pct(true: Sequence[float], pred: Sequence[float]) -> float:
    """Mean absolute percentage error over pairs; NaN for no pairs."""
    if len(true) != len(pred):
        raise VisgraspError(f"mape: {len(true)} true values but {len(pred)} predictions")
    if not len(true):
        return float("nan")
    return float(np.mean([ape_pct(t, p) for t, p in zip(true, pred, strict=True)]))


def mad(true: Sequence[float], pred: Sequence[float]) -> float:
    """Mean absolute difference; NaN for no pairs."""
    if len(true) != len(pred):
        raise VisgraspError(f"mad: {len(true)} true values but {len(pred)} predictions")
    if not len(true):
        return float("nan")
    return float(np.mean(np.abs(np.asarray(pred, float) - np.asarray(true, float))))


def detection_rate(outcomes: Sequence[str]) -> float:
    """Eq. 23: R_s = (TP - FP) / n over per-image outcomes "tp", "fp" or "miss".

    TP: the right marker is found and the selected target is the true target; FP: a wrong marker
    or a wrong target object; miss: nothing selected (no marker or no object near it).

    >>> detection_rate(["tp"] * 9 + ["fp"])
    0.8
    """
    bad = set(outcomes) - {"tp", "fp", "miss"}
    if bad:
        raise VisgraspError(f"outcomes must be 'tp', 'fp' or 'miss', got {sorted(bad)}")
    n = len(outcomes)
    if n == 0:
        return float("nan")
    tp = sum(o == "tp" for o in outcomes)
    fp = sum(o == "fp" for o in outcomes)
    return (tp - fp) / n


@dataclass(frozen=True)
class Box:
    """A box of one image for mAP: category, (x0, y0, x1, y1), score (1 for ground truth)."""

    image: int
    category: str
    bbox: tuple[float, float, float, float]
    score: float = 1.0


def match_one_to_one(
    gt: Sequence[Box], det: Sequence[Box], iou_thr: float = 0.5
) -> list[int | None]:
    """Strict matching in one image: detections by descending score each take the unmatched
    ground-truth box of the same category with the highest IoU >= ``iou_thr``.

    Returns, per detection (in the given order), the index of its ground truth or None (a false positive).
    """
    order = sorted(range(len(det)), key=lambda i: -det[i].score)
    taken: set[int] = set()
    out: list[int | None] = [None] * len(det)
    for i in order:
        best, best_iou = None, iou_thr
        for j, g in enumerate(gt):
            if j in taken or g.category != det[i].category:
                continue
            v = iou(g.bbox, det[i].bbox)
            if v >= best_iou:
                best, best_iou = j, v
        if best is not None:
            taken.add(best)
            out[i] = best
    return out


def average_precision(recall: np.ndarray, precision: np.ndarray) -> float:
    """Area under the interpolated precision-recall curve (all points, VOC 2010+ / COCO style)."""
    r = np.concatenate([[0.0], recall, [1.0]])
    p = np.concatenate([[0.0], precision, [0.0]])
    for i in range(len(p) - 2, -1, -1):
        p[i] = max(p[i], p[i + 1])
    idx = np.flatnonzero(r[1:] != r[:-1])
    return float(np.sum((r[idx + 1] - r[idx]) * p[idx + 1]))


def mean_average_precision(
    gt: Sequence[Box], det: Sequence[Box], iou_thr: float = 0.5
) -> tuple[float, dict[str, float]]:
    """mAP over the categories that have ground truth; returns (mAP, AP per category).

    >>> g = [Box(0, "cup", (0, 0, 10, 10))]
    >>> mean_average_precision(g, [Box(0, "cup", (0, 0, 10, 10), 0.9)])[0]
    1.0
    """
    images = sorted({b.image for b in gt} | {b.image for b in det})
    tp_flags: list[tuple[float, str, bool]] = []
    for im in images:
        g = [b for b in gt if b.image == im]
        d = [b for b in det if b.image == im]
        m = match_one_to_one(g, d, iou_thr)
        tp_flags += [(d[i].score, d[i].category, m[i] is not None) for i in range(len(d))]
    per_cat: dict[str, float] = {}
    for cat in sorted({b.category for b in gt}):
        n_gt = sum(b.category == cat for b in gt)
        rows = sorted((t for t in tp_flags if t[1] == cat), key=lambda t: -t[0])
        if not rows:
            per_cat[cat] = 0.0
            continue
        tp = np.cumsum([t[2] for t in rows], dtype=float)
        fp = np.cumsum([not t[2] for t in rows], dtype=float)
        per_cat[cat] = average_precision(tp / n_gt, tp / (tp + fp))
    m = float(np.mean(list(per_cat.values()))) if per_cat else float("nan")
    return m, per_cat


def confusion_matrix(
    true: Sequence[str], pred: Sequence[str], classes: Sequence[str]
) -> np.ndarray:
    """Counts [i, j] of true class i predicted as j; labels outside ``classes`` are an error."""
    idx = {c: i for i, c in enumerate(classes)}
    cm = np.zeros((len(classes), len(classes)), dtype=int)
    for t, p in zip(true, pred, strict=True):
        if t not in idx or p not in idx:
            raise VisgraspError(f"label '{t if t not in idx else p}' is not one of {list(classes)}")
        cm[idx[t], idx[p]] += 1
    return cm
