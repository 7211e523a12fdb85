"""MaterialClassifier: target centre crop -> calibrated material probabilities, CAM + CRF maps.
torch loads when a classifier is built; the default weights ship as sha256-checked package data."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import MaterialConfig
from ..errors import InputError, MaterialError, WeightsFileError, require
from ..records import Detection, MaskRLE, MaterialEstimate
from . import crop as C
from .crf import CrfParams, refine

log = logging.getLogger(__name__)

PALETTE_BGR = [
    (60, 60, 220),
    (220, 160, 40),
    (170, 170, 170),
    (60, 200, 60),
    (40, 110, 170),
    (200, 60, 200),
    (40, 200, 220),
    (120, 40, 120),
    (0, 128, 255),
    (128, 255, 0),
]


# Loaders of the inference backends other than torch, (path, config, crf, backend, threads) ->
# classifier or None (None: use torch). material/runtime.py registers its ONNX loader on import,
# and the package's __init__ imports it: the runtime builds on this module, not the reverse.
BACKEND_LOADERS: list[Callable[..., MaterialClassifier | None]] = []


@dataclass
class MaterialSegmentation:
    """Output of :meth:`MaterialClassifier.segment`, all arrays in crop pixels.

    ``cam`` (K, h, w) is Eq. 10 (or Grad-CAM) on the feature grid; ``unary`` (S, S, K) its bicubic
    upsampling turned into probabilities; ``probs`` (S, S, K) the CRF output; ``labels`` (S, S)
    class indices, -1 outside the object mask; ``overlay_bgr`` the crop with labels blended in.
    """

    box: tuple[int, int, int, int]
    classes: list[str]
    cam: np.ndarray
    unary: np.ndarray
    probs: np.ndarray
    labels: np.ndarray
    overlay_bgr: np.ndarray
    centre_label: str
    estimate: MaterialEstimate
    method: str


class MaterialClassifier:
    """Classify the surface material at a target's centre (paper Sec. 5).

    Build with :meth:`default` (shipped weights) or :meth:`from_checkpoint`. :meth:`classify`
    returns a MaterialEstimate whose ``confidence`` is the calibrated top probability; it never
    substitutes a fallback itself: the caller compares ``confidence`` with
    ``MaterialConfig.min_confidence`` (see :meth:`is_confident` and :meth:`warnings_for`).
    """

    backend = "torch"  # where forward passes run (material/runtime.py has the others)

    def __init__(
        self,
        net,
        meta,
        config: MaterialConfig | None = None,
        crf: CrfParams | None = None,
        source: str = "",
    ):
        self.torch = require("torch", "material", "the material classifier")
        self.net = net.eval()
        self.meta = meta
        self.config = config or MaterialConfig(classes=list(meta.classes))
        self.crf = crf or CrfParams()
        self.source = source
        self.classes: list[str] = list(meta.classes)
        self.input_size = int(meta.input_size)
        self.temperature = float(meta.temperature)
        t = self.torch
        self._mean = t.tensor(meta.mean, dtype=t.float32)[None, :, None, None]
        self._std = t.tensor(meta.std, dtype=t.float32)[None, :, None, None]

    # ------------------------------------------------------------------ construction
    @classmethod
    def default(cls, config: MaterialConfig | None = None) -> MaterialClassifier:
        """The shipped EfficientNet-Lite0 classifier (or ``config.checkpoint`` when set)."""
        config = config or MaterialConfig()
        if config.checkpoint is not None:
            return cls.from_checkpoint(config.checkpoint, config)
        from .. import weights as W

        try:
            path = W.locate(W.MATERIAL_DEFAULT)
        except WeightsFileError as exc:
            raise MaterialError(f"default material weights unavailable: {exc}") from None
        return cls.from_checkpoint(path, config)

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        config: MaterialConfig | None = None,
        crf: CrfParams | None = None,
        backend: str | None = None,
    ) -> MaterialClassifier:
        """Load a checkpoint written by ``visgrasp train material`` (or :func:`checkpoint.save`).

        With ``config``, its ``classes`` must equal the checkpoint's, in order. ``backend``
        (default ``config.backend``, "auto") picks torch or ONNX Runtime (material/runtime.py).
        """
        backend = backend or (config.backend if config is not None else "auto")
        if backend != "torch":
            if not BACKEND_LOADERS:  # registered by material/runtime.py, which the package imports
                raise MaterialError(f"material backend '{backend}' has no loader registered")
            threads = config.threads if config is not None else None
            fast = BACKEND_LOADERS[0](path, config, crf, backend, threads)
            if fast is not None:
                return fast
        from . import checkpoint as ckpt

        state, meta = ckpt.load(path, expected_classes=config.classes if config else None)
        net = build_net(state, meta, str(path))
        return cls(net, meta, config, crf, source=str(path))

    # ------------------------------------------------------------------ inference
    def preprocess(self, crop_bgr: np.ndarray):
        """BGR uint8 crop -> normalised (1, 3, S, S) float tensor at the network's input size."""
        import cv2

        s = self.input_size
        interp = cv2.INTER_AREA if min(crop_bgr.shape[:2]) > s else cv2.INTER_LINEAR
        rgb = cv2.cvtColor(cv2.resize(crop_bgr, (s, s), interpolation=interp), cv2.COLOR_BGR2RGB)
        x = self.torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float() / 255.0
        return (x - self._mean) / self._std

    def logits(self, crop_bgr: np.ndarray) -> np.ndarray:
        with self.torch.inference_mode():
            return self.net(self.preprocess(crop_bgr))[0].numpy().astype(np.float64)

    def probabilities(self, crop_bgr: np.ndarray) -> np.ndarray:
        """Temperature-calibrated class probabilities (K,) of one crop."""
        z = self.logits(crop_bgr) / self.temperature
        e = np.exp(z - z.max())
        return e / e.sum()

    def target_box(
        self, image_bgr: np.ndarray, target: Detection, mask: np.ndarray | None = None
    ) -> tuple[int, int, int, int]:
        """The crop square of ``target`` (see crop.object_crop_box and :meth:`classify`)."""
        return C.object_crop_box(image_bgr.shape[:2], target.bbox_xyxy, mask, self.config.crop_size)

    def _inputs(self, image_bgr, target, mask):
        image_bgr = C.check_image(image_bgr, "image_bgr")
        if not isinstance(target, Detection):
            raise InputError(f"target must be a Detection, got {type(target).__name__}")
        h, w = image_bgr.shape[:2]
        if mask is None and target.mask is not None:
            mask = target.mask.decode()
        if mask is not None:
            mask = np.asarray(mask).astype(bool)
            if mask.shape != (h, w):
                raise InputError(
                    f"object mask must have the image's shape {(h, w)}, got {mask.shape}"
                )
        box = self.target_box(image_bgr, target, mask)
        return image_bgr, mask, box, C.crop(image_bgr, box)

    def classify(
        self, image_bgr: np.ndarray, target: Detection, mask: np.ndarray | None = None
    ) -> MaterialEstimate:
        """Material of ``target``: label, calibrated probabilities of every class, confidence.

        Crop: a square at the target's centre, side = the box's longer side clamped to
        [96, ``config.crop_size``] px (362 by default), resized to the network input. A blank crop
        (luminance std < 2 grey levels) carries no texture: probabilities are uniform and
        confidence is 1/K, so any ``min_confidence`` above that hands over to the fallback. An
        image smaller than 16 px raises ImageError. ``mask`` (H, W) bool (or ``target.mask``)
        only moves the crop onto the object when the box centre misses it.
        """
        _, _, _, crop = self._inputs(image_bgr, target, mask)
        return self._estimate(crop)

    def batch_probabilities(self, crops_bgr: list[np.ndarray]) -> np.ndarray:
        """Temperature-calibrated probabilities (N, K) of several crops in ONE forward pass."""
        if not crops_bgr:
            raise InputError("batch_probabilities needs at least one crop")
        x = self.torch.cat([self.preprocess(c) for c in crops_bgr])
        with self.torch.inference_mode():
            z = self.net(x).numpy().astype(np.float64) / self.temperature
        e = np.exp(z - z.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    def object_boxes(
        self, image_bgr: np.ndarray, target: Detection, mask: np.ndarray | None = None
    ) -> list[tuple[int, int, int, int]]:
        """The centre crop square followed by the tiles inside the object (crop.tile_boxes)."""
        centre = self.target_box(image_bgr, target, mask)
        tiles = C.tile_boxes(image_bgr.shape[:2], target.bbox_xyxy, mask, n=self.config.tiles)
        return [centre] + [b for b in tiles if b != centre]

    def classify_object(
        self, image_bgr: np.ndarray, target: Detection, mask: np.ndarray | None = None
    ) -> MaterialEstimate:
        """Object-level material: the centre crop plus tiles inside the box (or mask), fused.

        All crops go through the network as one batch. Fusion is the mean of the calibrated
        probabilities (each crop one vote of equal weight), which stays calibrated when the
        crops agree and lowers the confidence when they disagree, so that the pipeline's
        ``min_confidence`` fallback takes over. Blank tiles are skipped (a blank centre alone
        gives the uniform answer of :meth:`classify`).
        """
        image_bgr, mask, _, _ = self._inputs(image_bgr, target, mask)
        boxes = self.object_boxes(image_bgr, target, mask)
        crops = [C.crop(image_bgr, boxes[0])] + [
            image_bgr[b[1] : b[3], b[0] : b[2]] for b in boxes[1:]
        ]
        crops = [crops[0]] + [
            c for c in crops[1:] if min(c.shape[:2]) >= C.MIN_CROP_PX and not C.is_blank(c)
        ]
        if len(crops) == 1:
            return self._estimate(crops[0])
        p = fuse(self.batch_probabilities(crops))
        return MaterialEstimate(
            label=self.classes[int(np.argmax(p))],
            probabilities={c: float(np.clip(v, 0.0, 1.0)) for c, v in zip(self.classes, p)},
            source="classifier",
            confidence=float(np.clip(p.max(), 0.0, 1.0)),
        )

    def estimate(
        self, image_bgr: np.ndarray, target: Detection, mask: np.ndarray | None = None
    ) -> MaterialEstimate:
        """What the pipeline calls: :meth:`classify_object` when ``config.fusion == "tiles"``,
        else :meth:`classify` (the centre crop)."""
        if self.config.fusion == "tiles":
            return self.classify_object(image_bgr, target, mask)
        return self.classify(image_bgr, target, mask)

    def _estimate(self, crop_bgr: np.ndarray, mask_rle: MaskRLE | None = None) -> MaterialEstimate:
        p = self.probabilities(crop_bgr)
        label = self.classes[int(np.argmax(p))]
        if C.is_blank(crop_bgr):
            p = np.full(len(self.classes), 1.0 / len(self.classes))
            log.info("material crop is blank; returning uniform probabilities")
        probs = {c: float(np.clip(v, 0.0, 1.0)) for c, v in zip(self.classes, p)}
        return MaterialEstimate(
            label=label,
            probabilities=probs,
            source="classifier",
            confidence=float(np.clip(p.max(), 0.0, 1.0)),
            mask=mask_rle,
        )

    def is_confident(self, estimate: MaterialEstimate) -> bool:
        """True when the top probability reaches ``config.min_confidence``."""
        return self.config.is_confident(estimate)

    def warnings_for(self, estimate: MaterialEstimate) -> list[str]:
        """Human-readable warnings for the pipeline's GraspResult (empty when confident)."""
        if self.is_confident(estimate):
            return []
        return [self.config.unsure_note(estimate)]

    # ------------------------------------------------------------------ maps
    def cam(self, crop_bgr: np.ndarray) -> np.ndarray:
        """Eq. 10 class activation maps (K, h, w) of one crop, in logit units."""
        with self.torch.inference_mode():
            maps = self.net.feature_maps(self.preprocess(crop_bgr))
            return self.net.cam(maps)[0].numpy().astype(np.float32)

    def gradcam(self, crop_bgr: np.ndarray) -> np.ndarray:
        """True Grad-CAM (Selvaraju et al.): ReLU(sum_n mean(d y_k / d M_n) * M_n), (K, h, w)."""
        t = self.torch
        with t.enable_grad():
            maps = self.net.feature_maps(self.preprocess(crop_bgr)).detach().requires_grad_(True)
            logits = self.net.head(maps)[0]
            out = []
            for k in range(logits.shape[0]):
                (g,) = t.autograd.grad(logits[k], maps, retain_graph=True)
                alpha = g.mean(dim=(2, 3), keepdim=True)
                out.append(t.relu((alpha * maps).sum(dim=1))[0])
            return t.stack(out).detach().numpy().astype(np.float32)

    def pixel_probabilities(
        self,
        maps: np.ndarray,
        size: int,
        method: str = "cam",
        class_probs: np.ndarray | None = None,
    ) -> np.ndarray:
        """Bicubic upsampling of (K, h, w) maps to (size, size, K) probabilities.

        CAM maps are logits: softmax(CAM / T). Grad-CAM maps are non-negative evidence: each map
        is scaled to [0, 1], weighted by its class probability and normalised per pixel.
        """
        t = self.torch
        m = t.from_numpy(np.ascontiguousarray(maps, dtype=np.float32))[None]
        up = t.nn.functional.interpolate(m, size=(size, size), mode="bicubic", align_corners=False)[
            0
        ]
        if method == "cam":
            p = t.softmax(up / self.temperature, dim=0)
        else:
            up = up.clamp(min=0)
            up = up / up.flatten(1).amax(dim=1).clamp(min=1e-6)[:, None, None]
            w = t.from_numpy(np.asarray(class_probs, dtype=np.float32))[:, None, None]
            p = w * (up + 1e-3)
            p = p / p.sum(dim=0, keepdim=True)
        return p.permute(1, 2, 0).numpy().astype(np.float32)

    def segment(
        self,
        image_bgr: np.ndarray,
        target: Detection,
        mask: np.ndarray | None = None,
        method: str = "cam",
        crf: CrfParams | None = None,
    ) -> MaterialSegmentation:
        """CAM (or Grad-CAM) -> bicubic upsampling to the crop -> dense CRF -> per-pixel materials.

        The estimate's label is the classifier's (as in :meth:`classify`); ``centre_label`` is the
        CRF label at the crop centre (the paper's "material at the object's centre"); the estimate
        carries the image-sized mask of the pixels the CRF gives the estimate's label.
        """
        if method not in ("cam", "gradcam"):
            raise MaterialError(f"segment method must be 'cam' or 'gradcam', got '{method}'")
        image_bgr, mask, box, crop = self._inputs(image_bgr, target, mask)
        import cv2

        maps = self.cam(crop) if method == "cam" else self.gradcam(crop)
        side = crop.shape[0]
        est = self._estimate(crop)
        cls_p = np.array([est.probabilities[c] for c in self.classes])
        unary = self.pixel_probabilities(maps, side, method, cls_p)
        x0, y0, x1, y1 = box
        crop_mask = mask[y0:y1, x0:x1] if mask is not None else None
        if crop_mask is not None and not crop_mask.any():
            crop_mask = None  # the object does not reach the crop: nothing to exclude
        rgb = np.ascontiguousarray(cv2.cvtColor(crop, cv2.COLOR_BGR2RGB))
        probs = refine(unary, rgb, crop_mask, crf or self.crf)
        labels = probs.argmax(axis=2).astype(np.int16)
        if crop_mask is not None:
            labels[~crop_mask] = -1
        centre = labels[side // 2, side // 2]
        centre_label = self.classes[int(centre)] if centre >= 0 else est.label
        full = np.zeros(image_bgr.shape[:2], bool)
        full[y0:y1, x0:x1] = labels == self.classes.index(est.label)
        est = est.model_copy(update={"mask": MaskRLE.encode(full)})
        est = est.model_copy(
            update={"region_masks": _region_masks(labels, box, image_bgr.shape[:2], self.classes)}
        )
        return MaterialSegmentation(
            box=box,
            classes=list(self.classes),
            cam=maps,
            unary=unary,
            probs=probs,
            labels=labels,
            overlay_bgr=self.overlay(crop, labels),
            centre_label=centre_label,
            estimate=est,
            method=method,
        )

    def overlay(self, crop_bgr: np.ndarray, labels: np.ndarray, alpha: float = 0.5) -> np.ndarray:
        """The crop with one colour per class blended in (outside the mask: greyed) and a legend."""
        import cv2

        colour = np.zeros_like(crop_bgr)
        for k in range(len(self.classes)):
            colour[labels == k] = PALETTE_BGR[k % len(PALETTE_BGR)]
        out = crop_bgr.copy()
        inside = labels >= 0
        out[inside] = (alpha * colour[inside] + (1 - alpha) * crop_bgr[inside]).astype(np.uint8)
        out[~inside] = (0.35 * crop_bgr[~inside]).astype(np.uint8)
        for k, name in enumerate(self.classes):
            y = 14 + 14 * k
            cv2.rectangle(out, (4, y - 10), (14, y), PALETTE_BGR[k % len(PALETTE_BGR)], -1)
            cv2.putText(
                out, name, (18, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA
            )
        return out


def _region_masks(labels: np.ndarray, box, shape_hw, classes) -> dict[str, MaskRLE]:
    """Image-sized masks of the crop pixels the CRF gives each class (classes it never gives: absent)."""
    x0, y0, x1, y1 = box
    out = {}
    for k, name in enumerate(classes):
        if (labels == k).any():
            full = np.zeros(shape_hw, bool)
            full[y0:y1, x0:x1] = labels == k
            out[name] = MaskRLE.encode(full)
    return out


def fuse(probs: np.ndarray, rule: str = "mean") -> np.ndarray:
    """Fuse per-crop class probabilities (N, K) into one distribution (K,).

    ``mean``: the average of the probabilities. ``logmean``: the normalised geometric mean (mean
    of log-probabilities), a product of experts that is sharper when the crops agree.

    >>> fuse(np.array([[0.9, 0.1], [0.5, 0.5]])).round(2).tolist()
    [0.7, 0.3]
    """
    p = np.asarray(probs, dtype=np.float64)
    if p.ndim != 2 or len(p) == 0 or not np.isfinite(p).all() or (p < 0).any():
        raise MaterialError(f"fuse needs an (N, K) array of probabilities, got shape {p.shape}")
    if rule == "mean":
        out = p.mean(axis=0)
    elif rule == "logmean":
        lp = np.log(np.clip(p, 1e-12, 1.0)).mean(axis=0)
        out = np.exp(lp - lp.max())
    else:
        raise MaterialError(f"unknown fusion rule '{rule}'; use 'mean' or 'logmean'")
    return out / out.sum()


def build_net(state: dict, meta, source: str):
    """MaterialNet for a checkpoint's state dict (self-contained, or an overlay on its base)."""
    from . import backbones as B

    net = B.build(meta.backbone, len(meta.classes), meta.input_size)
    own = net.state_dict()
    fc = state.get("fc.weight")
    if fc is not None and tuple(fc.shape) != tuple(own["fc.weight"].shape):
        raise MaterialError(
            f"checkpoint {source}: head 'fc.weight' has shape {tuple(fc.shape)} but {len(meta.classes)} "
            f"classes on backbone '{meta.backbone}' need {tuple(own['fc.weight'].shape)}"
        )
    full: dict = {}
    if meta.base:
        from .. import weights as W

        rec = W.KNOWN.get(meta.base)
        if rec is None:
            raise WeightsFileError(
                f"checkpoint {source} overlays unknown base weights '{meta.base}'"
            )
        if meta.base_sha256 and rec.sha256 and meta.base_sha256 != rec.sha256:
            raise WeightsFileError(
                f"checkpoint {source} was trained on base '{meta.base}' with sha256 "
                f"{meta.base_sha256[:16]}..., this install knows {rec.sha256[:16]}..."
            )
        full.update(B.imagenet_state(meta.backbone, n_blocks=len(net.stages) - 2))
    full.update(state)
    missing = sorted(set(own) - set(full))
    unexpected = sorted(set(full) - set(own))
    if missing or unexpected:
        raise MaterialError(
            f"checkpoint {source} does not fit backbone '{meta.backbone}': missing {missing[:3]}"
            f"{'...' if len(missing) > 3 else ''}, unexpected {unexpected[:3]}"
            f"{'...' if len(unexpected) > 3 else ''}"
        )
    for k, v in full.items():
        if tuple(v.shape) != tuple(own[k].shape):
            raise MaterialError(
                f"checkpoint {source}: tensor '{k}' has shape {tuple(v.shape)}, backbone "
                f"'{meta.backbone}' expects {tuple(own[k].shape)}"
            )
    net.load_state_dict({k: v.to(own[k].dtype) for k, v in full.items()})
    return net.eval()
