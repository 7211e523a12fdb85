"""A light learned detector for first-person views: a CenterNet-style head (class centre heatmaps,
box size, sub-cell offset) on frozen ImageNet EfficientNet-Lite0 features at strides 8 and 16.

The backbone is never trained, so training caches its features once per image
(``benchmarks/train_detector.py``); the head is a few small convolutions. Decoding is numpy and
maps every box back to the frame exactly through the resize it was given (``InputTransform``).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import DetectorConfig
from ..errors import DetectionError, WeightsFileError, require
from ..records import Detection

log = logging.getLogger(__name__)

CLASSES: tuple[str, ...] = (
    "bottle",
    "cup",
    "wine glass",
    "bowl",
    "spoon",
    "fork",
    "sports ball",
    "cell phone",
    "apple",
)
"""What the shipped head detects: the renderer's target categories and its apple distractors."""

STRIDE = 8  # output cells of the head, in input pixels
ALIGN = 32  # input sides are multiples of the trunk's total stride, so 'same' padding is exact
LAST_BLOCK = 10  # Lite0 MBConv blocks 0..10: stride 8 after block 4 (40 ch), 16 after 10 (112 ch)
C8, C16 = 40, 112
MEAN, STD = 0.5, 0.5  # Lite0 takes RGB scaled to [-1, 1]

# Spinning OpenMP waits make torch many times slower on a shared CPU (see visgrasp.material);
# must be set before torch is first imported, and a user's own setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


@dataclass(frozen=True)
class InputTransform:
    """How a W x H image becomes the network's input: resized (no padding) so that its long side is
    ``long_px``, each side rounded to a multiple of ``ALIGN``. Boxes map back by the two scales."""

    image_w: int
    image_h: int
    input_w: int
    input_h: int

    @classmethod
    def fit(cls, image_w: int, image_h: int, long_px: int) -> InputTransform:
        if image_w < 1 or image_h < 1:
            raise DetectionError(f"image size must be positive, got {image_w}x{image_h}")
        s = long_px / max(image_w, image_h)

        def side(v: int) -> int:
            return max(ALIGN, round(v * s / ALIGN) * ALIGN)

        return cls(int(image_w), int(image_h), side(image_w), side(image_h))

    @property
    def scale_xy(self) -> tuple[float, float]:
        """Image pixels per input pixel along x and y."""
        return self.image_w / self.input_w, self.image_h / self.input_h

    def to_image(self, boxes_in: np.ndarray) -> np.ndarray:
        """Boxes (N, 4) in input pixels -> image pixels (continuous coordinates, pixel edges)."""
        sx, sy = self.scale_xy
        return np.asarray(boxes_in, dtype=np.float64).reshape(-1, 4) * np.array([sx, sy, sx, sy])


# The input value of each uint8 level, made with `preprocess_reference`'s float32 operations (an
# elementwise map: looking it up gives the same numbers bit for bit, in one pass per channel)
_LEVELS = (np.arange(256, dtype=np.float32) / 255.0 - MEAN) / STD


def preprocess(image_bgr: np.ndarray, tf: InputTransform) -> np.ndarray:
    """(1, 3, H_in, W_in) float32 RGB in [-1, 1]: `preprocess_reference`'s array, its values
    looked up per channel (tests/detect/test_learned.py compares the two)."""
    img = _resized(image_bgr, tf)
    if img.dtype != np.uint8:
        return _scaled(img)
    out = np.empty((1, 3, *img.shape[:2]), np.float32)
    for c in range(3):  # RGB planes from BGR
        np.take(_LEVELS, img[..., 2 - c], out=out[0, c])
    return out


def preprocess_reference(image_bgr: np.ndarray, tf: InputTransform) -> np.ndarray:
    """`preprocess` as arithmetic on the whole array (the reference; any dtype)."""
    return _scaled(_resized(image_bgr, tf))


def _scaled(img: np.ndarray) -> np.ndarray:
    x = img[..., ::-1].astype(np.float32) / 255.0
    x = (x - MEAN) / STD
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None])


def _resized(image_bgr: np.ndarray, tf: InputTransform) -> np.ndarray:
    import cv2

    if (tf.input_w, tf.input_h) == (tf.image_w, tf.image_h):
        return image_bgr
    interp = cv2.INTER_AREA if tf.input_w < tf.image_w else cv2.INTER_LINEAR
    return cv2.resize(image_bgr, (tf.input_w, tf.input_h), interpolation=interp)


def decode(
    heat: np.ndarray,
    size_log: np.ndarray,
    offset: np.ndarray,
    threshold: float,
    max_det: int = 100,
    stride: int = STRIDE,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes (input pixels), scores and class indices from one image's head outputs.

    ``heat`` (K, h, w) class probabilities; a cell is a peak when it is the maximum of its 3x3
    neighbourhood in its class. A peak at cell (i, j) with offset (ox, oy) and size_log (lw, lh)
    is the box centred at ((j + ox) * stride, (i + oy) * stride), exp(lw) * stride wide and
    exp(lh) * stride high.
    """
    heat = np.asarray(heat, dtype=np.float32)
    if (
        heat.ndim != 3
        or size_log.shape != (2, *heat.shape[1:])
        or offset.shape != (2, *heat.shape[1:])
    ):
        raise DetectionError(
            f"head outputs do not fit: heatmap {heat.shape}, size {size_log.shape}, "
            f"offset {offset.shape}"
        )
    _, h, w = heat.shape
    padded = np.pad(heat, ((0, 0), (1, 1), (1, 1)), constant_values=-np.inf)
    local_max = np.max(
        np.stack([padded[:, dy : dy + h, dx : dx + w] for dy in range(3) for dx in range(3)]),
        axis=0,
    )
    peaks = (heat >= local_max) & (heat >= threshold)
    cls, ii, jj = np.nonzero(peaks)
    scores = heat[cls, ii, jj]
    order = np.argsort(-scores, kind="stable")[:max_det]
    cls, ii, jj, scores = cls[order], ii[order], jj[order], scores[order]
    cx = (jj + offset[0, ii, jj]) * stride
    cy = (ii + offset[1, ii, jj]) * stride
    bw = np.exp(np.clip(size_log[0, ii, jj], -10, 10)) * stride
    bh = np.exp(np.clip(size_log[1, ii, jj], -10, 10)) * stride
    boxes = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1).astype(
        np.float64
    )
    return boxes.reshape(-1, 4), scores.astype(np.float64), cls.astype(np.int64)


def calibrate(raw: np.ndarray, a: float, b: float) -> np.ndarray:
    """Platt scaling of peak heights: sigmoid(a * logit(raw) + b), fitted on validation renders
    so that a score is the chance that the detection is right (the paper's 0.75 then means 75%)."""
    p = np.clip(np.asarray(raw, dtype=np.float64), 1e-6, 1 - 1e-6)
    return 1.0 / (1.0 + np.exp(-(a * np.log(p / (1 - p)) + b)))


def merge_groups(
    boxes: np.ndarray,
    scores: np.ndarray,
    cls: np.ndarray,
    classes: Sequence[str],
    groups: Sequence[Sequence[str]],
    min_iou: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Peaks of categories the head tells apart poorly, made one detection per object.

    Highest score first, a peak of a group absorbs every lower peak of another category of the
    same group whose box overlaps its own by ``min_iou`` (IoU) or more: it keeps its category and
    box and takes the sum of their scores, capped at 1. The scores are calibrated chances that
    the box holds an object of that category, and an object is one of them at most, so the sum
    estimates the chance that an object of the group is there. Peaks of other categories, and
    of the same category (NMS's business), are left as they are.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float64).copy()
    cls = np.asarray(cls, dtype=np.int64)
    group_of = {classes.index(c): g for g, grp in enumerate(groups) for c in grp if c in classes}
    if len(scores) < 2 or not group_of:
        return boxes, scores, cls
    grp = np.array([group_of.get(int(c), -1) for c in cls], dtype=np.int64)
    order = np.argsort(-scores, kind="stable")
    order = order[grp[order] >= 0]  # only group members absorb or are absorbed
    absorbed = np.zeros(len(scores), bool)
    for pos, i in enumerate(order):
        if absorbed[i]:
            continue
        rest = order[pos + 1 :]
        rest = rest[~absorbed[rest] & (grp[rest] == grp[i]) & (cls[rest] != cls[i])]
        if len(rest):
            hit = rest[_box_iou(boxes[i], boxes[rest]) >= min_iou]
            absorbed[hit] = True
            scores[i] += scores[hit].sum()
    keep = ~absorbed
    return boxes[keep], np.minimum(scores[keep], 1.0), cls[keep]


def _box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of box ``a`` (4,) with each of ``b`` (N, 4)."""
    iw = np.clip(np.minimum(a[2], b[:, 2]) - np.maximum(a[0], b[:, 0]), 0.0, None)
    ih = np.clip(np.minimum(a[3], b[:, 3]) - np.maximum(a[1], b[:, 1]), 0.0, None)
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


# the calibrated score down to which peaks are decoded when categories are merged in groups: a
# peak under every threshold can still add to a group member's score
GROUP_FLOOR = 0.05


def _torch():
    return require("torch", "material", "the learned FPV detector")


def build_trunk(weights_path: str | Path | None = None):
    """Frozen EfficientNet-Lite0 stem + MBConv blocks 0..10 with ImageNet weights, in eval mode.
    ``trunk(x)`` returns the stride-8 (40 ch) and stride-16 (112 ch) maps."""
    torch = _torch()
    lite = require("efficientnet_lite_pytorch", "material", "the EfficientNet-Lite0 backbone")
    from .. import weights as W

    # 'same' padding is fixed at build time; for inputs that are multiples of 32 it is the same
    # for every size, so one build serves every input shape.
    net = lite.EfficientNet.from_name("efficientnet-lite0", image_size=256)
    p = Path(weights_path) if weights_path else W.locate(W.EFFICIENTNET_LITE0_IMAGENET)
    try:
        state = torch.load(p, map_location="cpu", weights_only=True)
        net.load_state_dict(state)
    except Exception as exc:  # noqa: BLE001 - corrupt file, wrong tensors
        raise WeightsFileError(
            f"cannot load EfficientNet-Lite0 weights {p}: {type(exc).__name__}: {exc}"
        ) from None

    module_base: Any = torch.nn.Module  # torch is imported at run time (no stubs to check)

    class Trunk(module_base):
        def __init__(self):
            super().__init__()
            self.stem = torch.nn.Sequential(net._conv_stem, net._bn0, torch.nn.ReLU6())
            self.blocks = torch.nn.ModuleList(net._blocks[: LAST_BLOCK + 1])

        def forward(self, x):
            x = self.stem(x)
            f8 = None
            for i, blk in enumerate(self.blocks):
                x = blk(x, drop_connect_rate=None)
                if i == 4:
                    f8 = x
            return f8, x

    trunk = Trunk().eval()
    for prm in trunk.parameters():
        prm.requires_grad_(False)
    return trunk


def build_head(n_classes: int = len(CLASSES), width: int = 64):
    """The trained part: lateral 1x1 convs, stride-16 upsampled onto stride 8, two 3x3 conv layers,
    then three 3x3 conv outputs (heatmap logits, log size in cells, offset in cells)."""
    torch = _torch()
    nn = torch.nn
    module_base: Any = nn.Module  # torch is imported at run time (no stubs to check)

    class CenterHead(module_base):
        def __init__(self):
            super().__init__()
            self.lat8 = nn.Conv2d(C8, width, 1)
            self.lat16 = nn.Conv2d(C16, width, 1)
            self.body = nn.Sequential(
                nn.Conv2d(width, width, 3, padding=1),
                nn.BatchNorm2d(width),
                nn.ReLU(),
                nn.Conv2d(width, width, 3, padding=2, dilation=2),
                nn.BatchNorm2d(width),
                nn.ReLU(),
                nn.Conv2d(width, width, 3, padding=1),
                nn.BatchNorm2d(width),
                nn.ReLU(),
            )
            self.heat = nn.Conv2d(width, n_classes, 3, padding=1)
            self.size = nn.Conv2d(width, 2, 3, padding=1)
            self.offset = nn.Conv2d(width, 2, 3, padding=1)
            nn.init.constant_(
                self.heat.bias, -math.log((1 - 0.01) / 0.01)
            )  # CenterNet's prior 0.01

        def forward(self, f8, f16):
            up = nn.functional.interpolate(self.lat16(f16), size=f8.shape[-2:], mode="nearest")
            x = self.body(self.lat8(f8) + up)
            return self.heat(x), self.size(x), torch.sigmoid(self.offset(x))

    return CenterHead()


class LearnedFpvDetector:
    """The learned FPV detector as a visgrasp `Detector`: image -> trunk -> head -> peaks -> boxes
    in the image's pixels, calibrated scores, per-class thresholds, class-aware NMS (config)"""

    learned_head = True  # thresholded at detector.learned_threshold, in any wrapper too

    def __init__(
        self,
        cfg: DetectorConfig | None = None,
        weights_path: str | Path | None = None,
        backbone_path: str | Path | None = None,
    ):
        from .. import weights as W
        from . import learned_runtime as R

        # the head thresholds its calibrated scores at detector.learned_threshold
        self.config = (cfg or DetectorConfig()).head_config()
        self.session = None  # an ONNX Runtime session of trunk + head, when that backend runs
        self.backend = "torch"
        self.head = self.trunk = None  # the torch modules; never built on an ONNX cache hit
        p = Path(weights_path) if weights_path else W.locate(W.DETECTOR_DEFAULT)
        self.weights_path = p
        want = self.config.learned_backend
        key = None
        own_trunk = Path(backbone_path) if backbone_path else None
        if R.available(want) and p.is_file() and (own_trunk is None or own_trunk.is_file()):
            trunk_sha = (
                R.C.file_sha256(own_trunk) if own_trunk else W.EFFICIENTNET_LITE0_IMAGENET.sha256
            )
            key = R.cache_key(p, trunk_sha)
            hit = R.cached(key)
            if hit is not None:
                if self._use_onnx(*hit, strict=want != "auto"):
                    return  # no torch in this process
                key = None  # the cached export cannot run here: torch, without exporting again
        torch = _torch()
        try:
            ckpt = torch.load(p, map_location="cpu", weights_only=True)
            meta = ckpt["meta"]
            self.classes = tuple(meta["classes"])
            self.long_px = int(meta["input_long_px"])
            self.platt = (float(meta["platt_a"]), float(meta["platt_b"]))
            self.head = build_head(len(self.classes), int(meta["width"]))
            self.head.load_state_dict({k: v.float() for k, v in ckpt["head"].items()})
        except WeightsFileError:
            raise
        except Exception as exc:  # noqa: BLE001 - not our checkpoint, missing keys, shapes
            raise WeightsFileError(
                f"cannot load detector head {p}: {type(exc).__name__}: {exc}"
            ) from None
        self.head.eval()
        self.trunk = build_trunk(backbone_path)
        if key is None:
            return
        try:
            onnx_path = R.export_locked(self.trunk, self.head, dict(meta), key)
            hit = R.cached(key)
            if hit is None:
                raise DetectionError(f"the ONNX export {onnx_path} cannot be read back")
        except Exception as exc:  # noqa: BLE001 - a failed export leaves torch working
            if want != "auto":
                raise DetectionError(
                    f"onnxruntime backend unavailable for detector head {p}: {exc}"
                ) from None
            log.warning("learned detector stays on torch (%s: %s)", type(exc).__name__, exc)
            return
        self._use_onnx(*hit, strict=want != "auto")

    def _use_onnx(self, onnx_path: Path, meta: dict, strict: bool) -> bool:
        """Switch to an ONNX Runtime session on a cached export; False (torch stays) when the
        session cannot be made and the backend is "auto"."""
        from .. import onnx_cache as C
        from .learned_runtime import PURPOSE

        try:
            sess = C.session(onnx_path, purpose=PURPOSE)
        except WeightsFileError as exc:
            if strict:
                raise
            log.warning("learned detector stays on torch: %s", exc)
            return False
        self.session, self.backend = sess, "onnxruntime"
        self.classes = tuple(meta["classes"])
        self.long_px = int(meta["input_long_px"])
        self.platt = (float(meta["platt_a"]), float(meta["platt_b"]))
        self.onnx_path = onnx_path
        return True

    def raw(
        self, image_bgr: np.ndarray, long_px: int | None = None
    ) -> tuple[InputTransform, np.ndarray, np.ndarray, np.ndarray]:
        """The input transform and the head's outputs (heat probabilities, log size, offset).

        ``long_px`` resizes the image to that long side instead of the head's own (its
        checkpoint's ``input_long_px``): a supersampled pass for thin and small objects."""
        if not isinstance(image_bgr, np.ndarray) or image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
            raise DetectionError("detector input must be an HxWx3 image array")
        if long_px is not None and not ALIGN <= long_px <= 4096:
            raise DetectionError(f"head input long side must be {ALIGN}-4096 px, got {long_px}")
        h, w = image_bgr.shape[:2]
        tf = InputTransform.fit(w, h, long_px or self.long_px)
        if self.session is not None:
            try:
                heat, size, off = self.session.run(None, {"image": preprocess(image_bgr, tf)})
            except Exception as exc:  # an ONNX Runtime failure is a detector failure, not a crash
                raise DetectionError(
                    f"ONNX Runtime detector forward failed: {type(exc).__name__}: {exc}"
                ) from None
            return tf, heat[0], size[0], off[0]
        torch = _torch()
        if self.trunk is None or self.head is None:  # only an ONNX cache hit leaves them unbuilt
            raise DetectionError("the learned detector has neither an ONNX session nor its network")
        with torch.inference_mode():
            f8, f16 = self.trunk(torch.from_numpy(preprocess(image_bgr, tf)))
            heat, size, off = self.head(f8, f16)
        return tf, torch.sigmoid(heat)[0].numpy(), size[0].numpy(), off[0].numpy()

    def detect(self, image_bgr: np.ndarray, long_px: int | None = None) -> list[Detection]:
        from .categories import CategoryMapper

        tf, heat, size, off = self.raw(image_bgr, long_px)
        groups = self.config.learned_merge_groups
        floor = self._raw_floor(GROUP_FLOOR if groups else None)
        boxes, raw, cls = decode(heat, size, off, floor)
        boxes = tf.to_image(boxes)
        scores = calibrate(raw, *self.platt)
        if groups:
            boxes, scores, cls = merge_groups(
                boxes, scores, cls, self.classes, groups, self.config.nms_iou
            )
        mapper = CategoryMapper(self.config, dict(enumerate(self.classes)))
        return mapper.to_detections(
            boxes, scores, cls, (tf.image_w, tf.image_h), type(self).__name__
        )

    def _raw_floor(self, lowest: float | None = None) -> float:
        """The peak height whose calibrated score is the lowest threshold any category needs
        (or ``lowest``, when lower)."""
        a, b = self.platt
        t = self.config.lowest_threshold()
        t = min(max(t if lowest is None else min(t, lowest), 1e-6), 1 - 1e-6)
        if a <= 0:
            return 1e-3
        z = (math.log(t / (1 - t)) - b) / a
        return float(min(max(1.0 / (1.0 + math.exp(-z)), 1e-3), 1.0))


class UnionDetector:
    """Several detectors on the same image, their detections pooled by class-aware NMS
    (the learned FPV head beside the COCO SSD: each finds what the other misses)."""

    def __init__(self, detectors: Sequence, cfg: DetectorConfig | None = None):
        if not detectors:
            raise DetectionError("UnionDetector needs at least one detector")
        self.detectors = list(detectors)
        self.config = cfg or DetectorConfig()

    def detect(self, image_bgr: np.ndarray) -> list[Detection]:
        from .nms import merge_detections

        passes = [d.detect(image_bgr) for d in self.detectors]
        return merge_detections(passes, self.config.nms_iou, self.config.max_detections)
