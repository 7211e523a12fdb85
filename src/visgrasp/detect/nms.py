"""Class-aware non-maximum suppression, and the merge of several detection passes (frame, marker
ROI, rotations, a second detector) into one list: shared by every detector in this folder.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from ..records import Detection


def class_nms(dets: list[Detection], iou: float) -> list[Detection]:
    """Per-category non-maximum suppression, highest score first."""
    kept: list[Detection] = []
    for cat in sorted({d.category for d in dets}):
        group = [d for d in dets if d.category == cat]
        boxes = [
            [
                d.bbox_xyxy[0],
                d.bbox_xyxy[1],
                d.bbox_xyxy[2] - d.bbox_xyxy[0],
                d.bbox_xyxy[3] - d.bbox_xyxy[1],
            ]
            for d in group
        ]
        idx = cv2.dnn.NMSBoxes(boxes, [d.score for d in group], 0.0, iou)
        kept.extend(group[i] for i in np.asarray(idx).ravel().tolist())
    return sorted(kept, key=lambda d: -d.score)


def merge_detections(
    passes: Sequence[Sequence[Detection]], nms_iou: float, max_detections: int | None = None
) -> list[Detection]:
    """All passes' detections (already in frame pixels) after per-category NMS, best score first."""
    pooled = [d for p in passes for d in p]
    kept = class_nms(pooled, nms_iou) if pooled else []
    return kept[:max_detections] if max_detections else kept
