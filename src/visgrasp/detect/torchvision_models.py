"""torchvision detectors a user brings: Faster R-CNN, RetinaNet, FCOS and SSD/SSDlite, built with
no pretrained weights and loaded from a state-dict file (`weights_only=True`), run in batches.

Nothing is downloaded: the builders get ``weights=None, weights_backbone=None`` and the tensors
come from the user's file only.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..config import DetectorConfig
from ..errors import ConfigError, DetectionError, require
from ..records import Detection
from .categories import COCO_TF_LABELS, CategoryMapper, label_map
from .yolo import check_model_file

# Spinning OpenMP waits make torch crawl on a busy CPU (see visgrasp.material); set before torch loads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

# builder name -> (family, name of the builder's score-threshold and detections-per-image kwargs)
ARCHITECTURES: dict[str, tuple[str, str, str]] = {
    "fasterrcnn_resnet50_fpn": ("rcnn", "box_score_thresh", "box_detections_per_img"),
    "fasterrcnn_resnet50_fpn_v2": ("rcnn", "box_score_thresh", "box_detections_per_img"),
    "fasterrcnn_mobilenet_v3_large_fpn": ("rcnn", "box_score_thresh", "box_detections_per_img"),
    "fasterrcnn_mobilenet_v3_large_320_fpn": ("rcnn", "box_score_thresh", "box_detections_per_img"),
    "retinanet_resnet50_fpn": ("retinanet", "score_thresh", "detections_per_img"),
    "retinanet_resnet50_fpn_v2": ("retinanet", "score_thresh", "detections_per_img"),
    "fcos_resnet50_fpn": ("fcos", "score_thresh", "detections_per_img"),
    "ssdlite320_mobilenet_v3_large": ("ssd", "score_thresh", "detections_per_img"),
    "ssd300_vgg16": ("ssd", "score_thresh", "detections_per_img"),
}

COCO_NUM_CLASSES = 91
"""torchvision's COCO detectors number their classes by COCO category id (0 = background, 1..90)."""


def build_model(
    architecture: str,
    num_classes: int,
    min_size: int | None = None,
    max_size: int | None = None,
    score_thresh: float | None = None,
    detections_per_img: int | None = None,
):
    """An untrained torchvision detector of the named architecture; never downloads."""
    if architecture not in ARCHITECTURES:
        raise ConfigError(
            f"unknown torchvision detector '{architecture}'; known: {', '.join(ARCHITECTURES)}"
        )
    family, thresh_kw, per_img_kw = ARCHITECTURES[architecture]
    detection = require("torchvision.models.detection", "torch", "torchvision detectors")
    kwargs: dict = {}
    if min_size is not None or max_size is not None:
        if family == "ssd":
            raise ConfigError(
                f"{architecture} has a fixed input size: leave user_model.min_size/max_size unset"
            )
        if min_size is not None:
            kwargs["min_size"] = int(min_size)
        if max_size is not None:
            kwargs["max_size"] = int(max_size)
    if score_thresh is not None:
        kwargs[thresh_kw] = float(score_thresh)
    if detections_per_img is not None:
        kwargs[per_img_kw] = int(detections_per_img)
    builder = getattr(detection, architecture)
    # weights=None and weights_backbone=None: the builder must not fetch anything
    return builder(weights=None, weights_backbone=None, num_classes=int(num_classes), **kwargs)


def read_checkpoint(path: str | Path) -> tuple[dict, dict]:
    """(state dict, meta) of a checkpoint: a bare state dict, or a dict with ``state_dict`` (or
    ``model``) and optional ``architecture``, ``num_classes``, ``categories`` (or ``labels``)."""
    torch = require("torch", "torch", "torchvision detectors")
    try:
        obj = torch.load(Path(path), map_location="cpu", weights_only=True)
    except (
        Exception
    ) as exc:  # unpickling errors come in many types; name the file and the first line
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DetectionError(
            f"cannot read the torchvision checkpoint {path} (weights_only=True): {msg}"
        ) from None
    if not isinstance(obj, dict):
        raise DetectionError(
            f"torchvision checkpoint {path} holds a {type(obj).__name__}, expected a state dict"
        )
    for key in ("state_dict", "model"):
        if isinstance(obj.get(key), dict):
            meta = {k: v for k, v in obj.items() if k != key}
            return obj[key], meta
    if not all(hasattr(v, "shape") for v in obj.values()):
        raise DetectionError(
            f"torchvision checkpoint {path} is neither a state dict nor holds 'state_dict'"
        )
    return obj, {}


class TorchvisionDetector:
    """A torchvision detector from a state-dict file, batched under ``torch.inference_mode()``.

    Architecture: ``user_model.architecture`` or the checkpoint's ``architecture``. Labels (label id
    -> name, as the model outputs them: include the background entry at 0 where the model has one):
    the config's ``labels``, else the checkpoint's ``categories``/``labels``, else COCO by id.
    """

    def __init__(self, cfg: DetectorConfig):

        self.config = cfg
        self.torch = require("torch", "torch", "torchvision detectors")
        path = check_model_file(cfg, "the torchvision backend")
        state, meta = read_checkpoint(path)
        um = cfg.user_model
        arch = um.architecture or meta.get("architecture")
        if not arch:
            raise DetectionError(
                f"the torchvision backend needs detector.user_model.architecture (one of "
                f"{', '.join(ARCHITECTURES)}); {path} does not name one"
            )
        ckpt_labels = meta.get("categories", meta.get("labels"))
        if ckpt_labels is not None and not isinstance(ckpt_labels, (list, tuple, dict)):
            raise DetectionError(
                f"torchvision checkpoint {path}: 'categories' must be a list of names"
            )
        labels_src = cfg.labels if cfg.labels is not None else ckpt_labels
        if isinstance(labels_src, dict):
            n_labels = max(int(k) for k in labels_src) + 1 if labels_src else None
        else:
            n_labels = len(labels_src) if labels_src is not None else None
        num_classes = um.num_classes or meta.get("num_classes") or n_labels or COCO_NUM_CLASSES
        self.labels = label_map(labels_src, COCO_TF_LABELS)
        self.mapper = CategoryMapper(cfg, self.labels)
        lowest = cfg.lowest_threshold()
        self.model = build_model(
            str(arch),
            int(num_classes),
            um.min_size,
            um.max_size,
            score_thresh=lowest,
            detections_per_img=max(cfg.max_detections, 100),
        )
        result = self.model.load_state_dict(state, strict=False)
        if result.missing_keys or result.unexpected_keys:
            missing, unexpected = list(result.missing_keys), list(result.unexpected_keys)
            raise DetectionError(
                f"torchvision checkpoint {path} does not fit {arch} with {num_classes} classes: "
                f"{len(missing)} missing keys (e.g. {missing[:2]}), "
                f"{len(unexpected)} unexpected (e.g. {unexpected[:2]})"
            )
        self.model.eval()
        self.architecture = str(arch)
        self.path = path

    def _tensor(self, image_bgr: np.ndarray):
        if not isinstance(image_bgr, np.ndarray) or image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
            raise DetectionError(
                f"detector input must be an HxWx3 BGR image, got {getattr(image_bgr, 'shape', type(image_bgr))}"
            )
        rgb = image_bgr[:, :, ::-1] if self.config.swap_rb else image_bgr
        # torchvision detectors normalise inside (GeneralizedRCNNTransform): they take [0, 1] RGB
        return (
            self.torch.from_numpy(np.ascontiguousarray(rgb).transpose(2, 0, 1)).float().div_(255.0)
        )

    def detect_batch(self, images_bgr: Sequence[np.ndarray]) -> list[list[Detection]]:
        """Detections of each image, run ``user_model.batch_size`` images at a time."""
        out: list[list[Detection]] = []
        bs = self.config.user_model.batch_size
        name = type(self).__name__
        with self.torch.inference_mode():
            for start in range(0, len(images_bgr), bs):
                chunk = list(images_bgr[start : start + bs])
                tensors = [self._tensor(im) for im in chunk]
                try:
                    preds = self.model(tensors)
                except RuntimeError as exc:
                    raise DetectionError(
                        f"torchvision detector forward pass failed: {str(exc).splitlines()[0]}"
                    ) from None
                for im, p in zip(chunk, preds):
                    h, w = im.shape[:2]
                    out.append(
                        self.mapper.to_detections(
                            p["boxes"].numpy(),
                            p["scores"].numpy(),
                            p["labels"].numpy(),
                            (w, h),
                            name,
                        )
                    )
        return out

    def detect(self, image_bgr: np.ndarray) -> list[Detection]:
        return self.detect_batch([image_bgr])[0]
