"""A second look at weak SSD boxes on photos without a marker, by an ImageNet classifier.

The COCO SSD misses most real whole-object photos at the paper's 0.75 (a bottle lying down, seen
from above, or crushed), yet it often puts a weaker box on the object (0.1-0.7, sometimes of
another category: a bottle it calls a vase or a spoon). The learned FPV head cannot help there:
it was trained on renders and fires wrongly on real photos. EfficientNet-Lite0's own ImageNet
classifier was trained on real photos, and ImageNet has classes for most grasp categories (beer,
wine, pop and water bottles; coffee mug; goblet; mixing and soup bowl; ...). So each weak box is
cropped (with a margin), classified upright and turned by 90 degrees (ImageNet's bottles stand),
and the probabilities of each category's ImageNet classes are summed; a box whose best category
sum reaches ``photo_check_threshold`` becomes a detection of that category, scored by that sum.

Only detections are added, never removed, and only on frames without a marker (the pipeline's
frames with a marker keep the passes chosen on first-person renders). Thresholds were chosen on
real TrashNet photos that are not among the benchmark's labelled ones (docs/detectors.md).
"""

from __future__ import annotations

import hashlib
import os
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import onnx_cache as C
from ..config import DetectorConfig
from ..errors import DetectionError, MissingDependencyError, WeightsFileError, require
from ..records import Detection
from .occlusion import box_iou
from .tta import rotate_image

# set before torch is first imported (see visgrasp.material); a user's own setting wins
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

INPUT_PX = 224  # the ImageNet classifier's input side
MARGIN = 0.1  # of the box's width and height, added on each side of the crop
MEAN, STD = 0.5, 0.5  # Lite0 takes RGB scaled to [-1, 1]
SAME_PLACE_IOU = 0.7  # weak boxes overlapping this much (any categories) are cropped once
PART_SHARE = 0.7  # a confirmed box this much inside a larger one of its category is a part of it
SUBDIR = "photo-check"  # its ONNX export, beside the material and detector exports
EXPORT_VERSION = 1  # bump when the graph or its check change: old entries then miss
OPSET = 17
MAX_DIFF = 1e-4  # largest probability change against torch on the probe inputs
PURPOSE = "the detector's photo check"
_export_lock = threading.Lock()

# visgrasp category -> ImageNet-1k class indices (name) whose probabilities are summed.
# Categories without an ImageNet class (fork, knife) are not checked. Vase is left out: the SSD
# calls many bottles vases, and ImageNet's vase class would repeat that mistake.
IMAGENET_CLASSES: dict[str, dict[int, str]] = {
    "bottle": {
        440: "beer bottle",
        907: "wine bottle",
        737: "pop bottle",
        898: "water bottle",
        720: "pill bottle",
        899: "water jug",
        901: "whiskey jug",
        680: "nipple",
        711: "perfume",
        631: "lotion",
        804: "soap dispenser",
    },
    "cup": {504: "coffee mug", 968: "cup", 441: "beer glass", 647: "measuring cup"},
    "wine glass": {572: "goblet", 966: "red wine"},
    "bowl": {659: "mixing bowl", 809: "soup bowl"},
    "spoon": {910: "wooden spoon", 618: "ladle"},
    "cell phone": {487: "cellular telephone", 605: "iPod"},
    "sports ball": {
        805: "soccer ball",
        852: "tennis ball",
        430: "basketball",
        890: "volleyball",
        574: "golf ball",
        722: "ping-pong ball",
        429: "baseball",
        768: "rugby ball",
    },
    "apple": {948: "Granny Smith"},
    "banana": {954: "banana"},
    "orange": {950: "orange"},
}


def crop_views(image_bgr: np.ndarray, box: Sequence[float]) -> list[np.ndarray]:
    """The box with its margin, as the classifier's two RGB inputs (upright and turned by 90
    degrees clockwise), each resized to INPUT_PX square; an empty crop gives no views."""
    import cv2

    h, w = image_bgr.shape[:2]
    x0, y0, x1, y1 = (float(v) for v in box)
    mx, my = MARGIN * (x1 - x0), MARGIN * (y1 - y0)
    c0, c1 = max(0, int(x0 - mx)), min(w, int(x1 + mx))
    r0, r1 = max(0, int(y0 - my)), min(h, int(y1 + my))
    if c1 - c0 < 2 or r1 - r0 < 2:
        return []
    crop = image_bgr[r0:r1, c0:c1]
    views = []
    for turned in (crop, rotate_image(crop, 270)):  # 270 counter-clockwise: a clockwise quarter
        x = cv2.resize(turned, (INPUT_PX, INPUT_PX), interpolation=cv2.INTER_AREA)
        views.append(np.ascontiguousarray(x[:, :, ::-1]))
    return views


def category_sums(probs: np.ndarray, categories: Sequence[str]) -> dict[str, float]:
    """ImageNet probabilities (1000,) -> the sum over each category's classes."""
    return {
        c: float(sum(probs[i] for i in IMAGENET_CLASSES[c]))
        for c in categories
        if c in IMAGENET_CLASSES
    }


class ImageNetClassifier:
    """EfficientNet-Lite0 with its ImageNet-1k classifier (the shipped package's weights, or a
    user's own copy of the same file); ``probs(rgb_batch)`` -> softmax (N, 1000).

    With onnxruntime installed (``backend`` "auto") it runs an ONNX export kept in the user cache
    (made once per weights file, with torch, and used only if it reproduces torch on probe
    inputs); a cache hit needs no torch. "torch" always runs the torch network."""

    def __init__(
        self, weights_path: str | Path | None = None, threads: int = 1, backend: str = "auto"
    ):
        from .. import weights as W

        if backend not in ("auto", "torch", "onnxruntime"):
            raise DetectionError(
                f"photo check backend must be auto, torch or onnxruntime, got '{backend}'"
            )
        self.path = Path(weights_path) if weights_path else W.locate(W.EFFICIENTNET_LITE0_IMAGENET)
        self.threads = int(threads)
        self.session: Any = None
        self.net: Any = None
        self._torch: Any = None
        if backend != "torch" and self._ort_usable(backend):
            # the shipped file was verified against the registry's sha256 by locate: not hashed again
            sha = W.EFFICIENTNET_LITE0_IMAGENET.sha256 if not weights_path else None
            key = _export_key(self.path, sha)
            entry = C.read_entry(C.cache_dir(SUBDIR), key)
            onnx_path = entry[0] if entry is not None else self._export(key)
            self.session = C.session(onnx_path, threads=self.threads, purpose=PURPOSE)
            self.runtime = "onnxruntime"
        else:
            self._build_torch()
            self.runtime = "torch"

    @staticmethod
    def _ort_usable(backend: str) -> bool:
        try:
            C.ort(PURPOSE)
        except MissingDependencyError:
            if backend == "onnxruntime":
                raise
            return False
        return True

    def _build_torch(self) -> None:
        if self.net is not None:
            return
        torch = require("torch", "material", PURPOSE)
        lite = require("efficientnet_lite_pytorch", "material", "the EfficientNet-Lite0 classifier")
        net = lite.EfficientNet.from_name("efficientnet-lite0", image_size=INPUT_PX)
        try:
            net.load_state_dict(torch.load(self.path, map_location="cpu", weights_only=True))
        except Exception as exc:  # noqa: BLE001 - corrupt file, wrong tensors
            raise WeightsFileError(
                f"cannot load EfficientNet-Lite0 ImageNet weights {self.path}: "
                f"{type(exc).__name__}: {exc}"
            ) from None
        self._torch = torch
        self.net = net.eval()

    def _torch_probs(self, x: np.ndarray) -> np.ndarray:
        torch = self._torch
        before = torch.get_num_threads()
        torch.set_num_threads(self.threads)
        try:
            with torch.no_grad():
                return torch.softmax(self.net(torch.from_numpy(x)), dim=1).numpy()
        finally:
            torch.set_num_threads(before)

    def _export(self, key: str) -> Path:
        """Export the torch network once into the user cache and check it on probe inputs."""
        with _export_lock:
            entry = C.read_entry(C.cache_dir(SUBDIR), key)
            if entry is not None:
                return entry[0]
            self._build_torch()
            torch = self._torch
            folder = C.cache_dir(SUBDIR)
            module_base: Any = torch.nn.Module

            class Softmax(module_base):
                def __init__(self, net):
                    super().__init__()
                    self.net = net

                def forward(self, x):
                    return torch.softmax(self.net(x), dim=1)

            whole = Softmax(self.net).eval()
            with C.staged_onnx(folder, key) as tmp:
                example = torch.zeros(1, 3, INPUT_PX, INPUT_PX)
                C.torch_export(
                    torch, whole, example, tmp, OPSET, ["image"], ["probs"], {"image": {0: "n"}}
                )
                sess = C.session(tmp, purpose=PURPOSE)
                rng = np.random.default_rng(0)
                probe = rng.uniform(-1.0, 1.0, (2, 3, INPUT_PX, INPUT_PX)).astype(np.float32)
                ref = self._torch_probs(probe)
                got = sess.run(None, {"image": probe})[0]
                diff = float(np.abs(ref - got).max())
                if not diff <= MAX_DIFF:
                    raise DetectionError(
                        f"the ONNX export of the ImageNet classifier differs from torch by {diff:.2g}"
                    )
            return C.finish_entry(folder, key, {"max_diff": diff}, torch.__version__)

    def probs(self, rgb: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(
            ((rgb.astype(np.float32) / 255.0 - MEAN) / STD).transpose(0, 3, 1, 2)
        )
        if self.session is not None:
            return np.asarray(self.session.run(None, {"image": x})[0])
        return self._torch_probs(x)


def _export_key(weights: Path, weights_sha256: str | None = None) -> str:
    """Key of an export: the weights file's content (its sha256, computed unless given) and the
    export version."""
    h = hashlib.sha256(f"visgrasp-photo-check-onnx/{EXPORT_VERSION}/opset{OPSET}".encode())
    h.update((weights_sha256 or C.file_sha256(weights)).encode())
    return h.hexdigest()[:32]


class PhotoCheck:
    """Adds the detections the classifier confirms among a frame's weak SSD boxes."""

    def __init__(self, cfg: DetectorConfig, classifier: ImageNetClassifier | None = None):
        self.config = cfg
        self._classifier = classifier
        self.categories = [c for c in cfg.categories if c in IMAGENET_CLASSES]

    @property
    def classifier(self) -> ImageNetClassifier:
        if self._classifier is None:  # loaded on the first frame that needs it
            self._classifier = ImageNetClassifier()
        return self._classifier

    def confirm(
        self, image_bgr: np.ndarray, weak: Sequence[Detection], kept: Sequence[Detection] = ()
    ) -> list[Detection]:
        """Detections for the boxes of ``weak`` (at most ``photo_check_max_boxes``, highest
        score first; one per place) whose best category sum reaches ``photo_check_threshold``,
        without those that are parts of a larger one or of a ``kept`` detection (`drop_parts`)."""
        cfg = self.config
        boxes: list[Detection] = []
        for d in sorted(weak, key=lambda d: -d.score):  # one crop per place, whatever its label
            if len(boxes) == cfg.photo_check_max_boxes:
                break
            if all(box_iou(d.bbox_xyxy, b.bbox_xyxy) < SAME_PLACE_IOU for b in boxes):
                boxes.append(d)
        best = self.best_sums(image_bgr, boxes)
        confirmed = []
        for k, sums in best.items():
            cat = max(sums, key=lambda c: sums[c])
            if sums[cat] >= cfg.photo_check_threshold:
                confirmed.append(
                    Detection(
                        category=cat,
                        bbox_xyxy=boxes[k].bbox_xyxy,
                        score=min(1.0, sums[cat]),
                        source="PhotoCheck",
                    )
                )
        return drop_parts(confirmed, kept)

    def best_sums(
        self, image_bgr: np.ndarray, boxes: Sequence[Detection]
    ) -> dict[int, dict[str, float]]:
        """Per box (by index; boxes without a crop are left out), each category's ImageNet sum,
        the higher of its two views; one batched forward for all of them."""
        views, owner = [], []
        for k, d in enumerate(boxes):
            v = crop_views(image_bgr, d.bbox_xyxy)
            views += v
            owner += [k] * len(v)
        best: dict[int, dict[str, float]] = {}
        if not views or not self.categories:
            return best
        for k, p in zip(owner, self.classifier.probs(np.stack(views))):
            seen = best.setdefault(k, {})
            for c, val in category_sums(p, self.categories).items():
                seen[c] = max(seen.get(c, 0.0), val)
        return best

    def relabel(self, image_bgr: np.ndarray, dets: Sequence[Detection]) -> list[Detection]:
        """``dets`` with the category of each box the classifier gives to another category: that
        category's sum reaches ``photo_check_threshold`` and exceeds the box's own category's sum
        (both with ImageNet classes; box and score stay). For the head's boxes on frames with a
        marker (``photo_check_head``)."""
        out = list(dets)
        where = [k for k, d in enumerate(dets) if d.category in IMAGENET_CLASSES]
        for j, sums in self.best_sums(image_bgr, [dets[k] for k in where]).items():
            k = where[j]
            own = dets[k].category
            cat = max(sums, key=lambda c: sums[c])
            if (
                cat != own
                and sums[cat] >= self.config.photo_check_threshold
                and sums[cat] > sums.get(own, 0.0)
            ):
                out[k] = dets[k].model_copy(
                    update={"category": cat, "source": f"{dets[k].source}+PhotoCheck"}
                )
        return out


def _area(b: Sequence[float]) -> float:
    return max(0.0, b[2] - b[0]) * max(0.0, b[3] - b[1])


def _share_inside(a: Sequence[float], b: Sequence[float]) -> float:
    """The share of box a's area inside box b."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    return max(0.0, w) * max(0.0, h) / max(_area(a), 1e-9)


def drop_parts(confirmed: Sequence[Detection], kept: Sequence[Detection]) -> list[Detection]:
    """The confirmed boxes, largest first, without one lying mostly (PART_SHARE of its area) inside
    a larger confirmed box or a kept detection of its category: a weak box on part of an object
    (a bottle's neck) that the classifier also calls the object's category."""
    out: list[Detection] = []
    for d in sorted(confirmed, key=lambda d: -_area(d.bbox_xyxy)):
        wider = [*out, *(k for k in kept if k.category == d.category)]
        if not any(
            o.category == d.category and _share_inside(d.bbox_xyxy, o.bbox_xyxy) >= PART_SHARE
            for o in wider
        ):
            out.append(d)
    return out
