"""From a model's class ids to visgrasp detections: label maps, the category mapping, per-class
score thresholds and class-aware NMS, shared by the YOLO, Darknet and torchvision backends.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, cast

import cv2
import numpy as np

from ..config import DetectorConfig
from ..errors import ConfigError
from ..records import Detection

# TF Object Detection API COCO label map: class id -> name (ids 1..90 with gaps).
COCO_TF_LABELS: dict[int, str] = {
    1: "person",
    2: "bicycle",
    3: "car",
    4: "motorcycle",
    5: "airplane",
    6: "bus",
    7: "train",
    8: "truck",
    9: "boat",
    10: "traffic light",
    11: "fire hydrant",
    13: "stop sign",
    14: "parking meter",
    15: "bench",
    16: "bird",
    17: "cat",
    18: "dog",
    19: "horse",
    20: "sheep",
    21: "cow",
    22: "elephant",
    23: "bear",
    24: "zebra",
    25: "giraffe",
    27: "backpack",
    28: "umbrella",
    31: "handbag",
    32: "tie",
    33: "suitcase",
    34: "frisbee",
    35: "skis",
    36: "snowboard",
    37: "sports ball",
    38: "kite",
    39: "baseball bat",
    40: "baseball glove",
    41: "skateboard",
    42: "surfboard",
    43: "tennis racket",
    44: "bottle",
    46: "wine glass",
    47: "cup",
    48: "fork",
    49: "knife",
    50: "spoon",
    51: "bowl",
    52: "banana",
    53: "apple",
    54: "sandwich",
    55: "orange",
    56: "broccoli",
    57: "carrot",
    58: "hot dog",
    59: "pizza",
    60: "donut",
    61: "cake",
    62: "chair",
    63: "couch",
    64: "potted plant",
    65: "bed",
    67: "dining table",
    70: "toilet",
    72: "tv",
    73: "laptop",
    74: "mouse",
    75: "remote",
    76: "keyboard",
    77: "cell phone",
    78: "microwave",
    79: "oven",
    80: "toaster",
    81: "sink",
    82: "refrigerator",
    84: "book",
    85: "clock",
    86: "vase",
    87: "scissors",
    88: "teddy bear",
    89: "hair drier",
    90: "toothbrush",
}

OTHER = "other"
"""Category given to a model class that maps to no graspable category, when configured to keep it."""

# The 80 COCO classes in the order YOLO models (Darknet coco.names, Ultralytics) number them, 0..79.
COCO80: tuple[str, ...] = (
    "person",
    "bicycle",
    "car",
    "motorcycle",
    "airplane",
    "bus",
    "train",
    "truck",
    "boat",
    "traffic light",
    "fire hydrant",
    "stop sign",
    "parking meter",
    "bench",
    "bird",
    "cat",
    "dog",
    "horse",
    "sheep",
    "cow",
    "elephant",
    "bear",
    "zebra",
    "giraffe",
    "backpack",
    "umbrella",
    "handbag",
    "tie",
    "suitcase",
    "frisbee",
    "skis",
    "snowboard",
    "sports ball",
    "kite",
    "baseball bat",
    "baseball glove",
    "skateboard",
    "surfboard",
    "tennis racket",
    "bottle",
    "wine glass",
    "cup",
    "fork",
    "knife",
    "spoon",
    "bowl",
    "banana",
    "apple",
    "sandwich",
    "orange",
    "broccoli",
    "carrot",
    "hot dog",
    "pizza",
    "donut",
    "cake",
    "chair",
    "couch",
    "potted plant",
    "bed",
    "dining table",
    "toilet",
    "tv",
    "laptop",
    "mouse",
    "remote",
    "keyboard",
    "cell phone",
    "microwave",
    "oven",
    "toaster",
    "sink",
    "refrigerator",
    "book",
    "clock",
    "vase",
    "scissors",
    "teddy bear",
    "hair drier",
    "toothbrush",
)

# Names other label files use for these classes (Darknet's coco.names, VOC-style exports, custom sets).
COCO_ALIASES: dict[str, str] = {
    "tvmonitor": "tv",
    "motorbike": "motorcycle",
    "aeroplane": "airplane",
    "sofa": "couch",
    "pottedplant": "potted plant",
    "diningtable": "dining table",
    "mobile phone": "cell phone",
    "cellphone": "cell phone",
    "wineglass": "wine glass",
    "mug": "cup",
}


def label_map(
    labels: Sequence[str] | Mapping[int, str] | None, default: Mapping[int, str]
) -> dict[int, str]:
    """Class id -> model class name: a list (index = id), a mapping, or the default map."""
    if labels is None:
        return dict(default)
    if isinstance(labels, Mapping):
        return {int(k): str(v) for k, v in labels.items()}
    return {i: str(n) for i, n in enumerate(labels)}


class CategoryMapper:
    """Maps a model's class ids to visgrasp categories and their score thresholds.

    A class's name (or its id, as a string) is looked up in ``detector.user_model.category_map``
    first, then among the COCO aliases; the result must be one of ``detector.categories``.
    Anything else is unknown: dropped, or kept as ``"other"`` (``user_model.unknown``).

    >>> from visgrasp.config import DetectorConfig
    >>> cfg = DetectorConfig(categories=["cup"], user_model={"category_map": {"mug": "cup", "7": "cup"}})
    >>> m = CategoryMapper(cfg, {0: "mug", 7: "jar", 9: "cup", 3: "person"})
    >>> [m.category(i) for i in (0, 7, 9, 3)]
    ['cup', 'cup', 'cup', None]
    """

    def __init__(self, cfg: DetectorConfig, labels: Mapping[int, str]):
        self.config = cfg
        self.labels = dict(labels)
        um = cfg.user_model
        for key, target in um.category_map.items():
            if target not in cfg.categories and target != OTHER:
                raise ConfigError(
                    f"detector.user_model.category_map['{key}'] = '{target}' is not one of "
                    f"detector.categories {sorted(cfg.categories)}"
                )
        for cat in um.class_thresholds:
            if cat not in cfg.categories and cat != OTHER:
                raise ConfigError(
                    f"detector.user_model.class_thresholds names '{cat}', which is not one of "
                    f"detector.categories {sorted(cfg.categories)}"
                )
        self._cache: dict[int, str | None] = {}

    def category(self, class_id: int) -> str | None:
        """The visgrasp category of a class id, ``"other"``, or None (dropped)."""
        if class_id in self._cache:
            return self._cache[class_id]
        um, cats = self.config.user_model, self.config.categories
        name = self.labels.get(class_id)
        cat = um.category_map.get(str(class_id))
        if cat is None and name is not None:
            cat = um.category_map.get(name)
            if cat is None:
                cat = name if name in cats else COCO_ALIASES.get(name.lower().strip())
        if cat is not None and cat not in cats and cat != OTHER:
            cat = None
        if cat is None and um.unknown == "other":
            cat = OTHER
        self._cache[class_id] = cat
        return cat

    def threshold(self, category: str) -> float:
        """Score threshold of a category: the user model's own if configured, else the detector's
        (``detector.class_thresholds``, then ``detector.score_threshold``)."""
        return float(self.config.threshold_for(category))

    def to_detections(
        self,
        boxes_xyxy: np.ndarray,
        scores: np.ndarray,
        class_ids: np.ndarray,
        image_wh: tuple[int, int],
        source: str,
    ) -> list[Detection]:
        """Map classes, apply per-class thresholds, clip to the image, class-aware NMS (on the
        visgrasp categories, so two model classes mapped to one category suppress each other),
        highest score first, at most ``max_detections``."""
        boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        class_ids = np.asarray(class_ids).reshape(-1).astype(np.int64)
        if not (len(boxes) == len(scores) == len(class_ids)):
            raise ValueError(
                f"boxes {boxes.shape}, scores {scores.shape}, classes {class_ids.shape} differ in length"
            )
        if len(boxes) == 0:
            return []
        # per distinct class id, not per row: a YOLO head has thousands of rows and a few classes
        uniq, inverse = np.unique(class_ids, return_inverse=True)
        cats = [self.category(int(c)) for c in uniq]
        names = sorted({c for c in cats if c is not None})
        cat_index = {n: i for i, n in enumerate(names)}
        idx = np.array([cat_index[c] if c is not None else -1 for c in cats], dtype=np.int64)[
            inverse.reshape(-1)
        ]
        thr = np.array([self.threshold(n) for n in names] + [np.inf])[idx]  # idx -1 -> inf: dropped
        w, h = image_wh
        boxes = boxes.copy()
        boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0.0, float(w))
        boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0.0, float(h))
        ok = (
            (idx >= 0)
            & (scores >= thr)
            & np.isfinite(boxes).all(axis=1)
            & (boxes[:, 2] - boxes[:, 0] >= 1.0)
            & (boxes[:, 3] - boxes[:, 1] >= 1.0)
        )
        boxes, scores, idx = boxes[ok], scores[ok], idx[ok]
        keep = nms_batched(boxes, scores, idx, self.config.nms_iou)
        keep = keep[: self.config.max_detections]
        return [
            Detection(
                category=names[idx[k]],
                bbox_xyxy=tuple(float(v) for v in boxes[k]),
                score=float(np.clip(scores[k], 0.0, 1.0)),
                source=source,
            )
            for k in keep
        ]


def nms_batched(
    boxes_xyxy: np.ndarray, scores: np.ndarray, class_ids: np.ndarray, iou: float
) -> np.ndarray:
    """Indices kept by class-aware NMS (``cv2.dnn.NMSBoxesBatched``), highest score first.

    A box is suppressed by a higher-scoring box of the same class whose IoU with it exceeds ``iou``.

    >>> b = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [0, 0, 10, 10.]])
    >>> nms_batched(b, np.array([0.9, 0.8, 0.7]), np.array([0, 0, 1]), 0.5).tolist()
    [0, 2]
    """
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    xywh = boxes.copy()
    xywh[:, 2:] -= xywh[:, :2]
    # cv2's stubs ask for Sequence arguments; the binding takes (and converts) numpy arrays too
    nms = cast(Callable[..., Any], cv2.dnn.NMSBoxesBatched)
    kept_raw = nms(
        xywh, np.asarray(scores, np.float32), np.asarray(class_ids, np.int32), -np.inf, float(iou)
    )
    kept = np.asarray(kept_raw, dtype=np.int64).reshape(-1)
    order = np.argsort(-np.asarray(scores, np.float64)[kept], kind="stable")
    return kept[order]
