"""YOLO detectors a user brings: Ultralytics ONNX exports (v5-style and v8/v11-style heads) through
cv2.dnn or onnxruntime, and Darknet .cfg + .weights (the paper's YOLOv4) through cv2.dnn.

Decoding is vectorised numpy; the input is letterboxed (or plainly resized) by a transform that
maps the boxes back to the frame exactly; NMS is class-aware (`cv2.dnn.NMSBoxesBatched`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..config import DetectorConfig
from ..errors import ConfigError, DetectionError
from ..records import Detection
from .categories import COCO80, CategoryMapper, label_map

YOLO_DEFAULT_INPUT = (640, 640)
"""Input size of Ultralytics exports when `detector.input_size` is not set."""


# ------------------------------------------------------------------------------------ letterbox
@dataclass(frozen=True)
class LetterboxTransform:
    """Frame -> network input: scale by (sx, sy), then shift by (left, top) px of padding.

    Box edges are continuous coordinates, so a frame point x lands at ``x * sx + left`` (that is
    also where `cv2.resize` puts pixel edges) and ``to_frame`` inverts it exactly.

    >>> t = LetterboxTransform.fit(1280, 720, (640, 640))
    >>> (t.sx, t.sy, t.left, t.top, t.new_w, t.new_h)
    (0.5, 0.5, 0, 140, 640, 360)
    >>> t.to_frame(np.array([[0.0, 140.0, 640.0, 500.0]])).tolist()
    [[0.0, 0.0, 1280.0, 720.0]]
    """

    sx: float
    sy: float
    left: int
    top: int
    new_w: int
    new_h: int
    input_w: int
    input_h: int

    @classmethod
    def fit(
        cls, w: int, h: int, input_wh: tuple[int, int], letterbox: bool = True
    ) -> LetterboxTransform:
        iw, ih = int(input_wh[0]), int(input_wh[1])
        if w <= 0 or h <= 0 or iw <= 0 or ih <= 0:
            raise DetectionError(f"cannot fit a {w}x{h} frame into a {iw}x{ih} network input")
        if not letterbox:
            return cls(iw / w, ih / h, 0, 0, iw, ih, iw, ih)
        r = min(iw / w, ih / h)
        nw, nh = max(1, int(round(w * r))), max(1, int(round(h * r)))
        # the rounded size sets the scale, so that the inverse is exact for the pixels drawn
        return cls(nw / w, nh / h, (iw - nw) // 2, (ih - nh) // 2, nw, nh, iw, ih)

    def apply(self, image: np.ndarray, pad_value: int = 114) -> np.ndarray:
        """The network input image: resized, then padded to the input size."""
        h, w = image.shape[:2]
        interp = cv2.INTER_AREA if self.new_w < w else cv2.INTER_LINEAR
        resized = cv2.resize(image, (self.new_w, self.new_h), interpolation=interp)
        if (self.new_w, self.new_h) == (self.input_w, self.input_h):
            return resized
        right = self.input_w - self.new_w - self.left
        bottom = self.input_h - self.new_h - self.top
        return cv2.copyMakeBorder(
            resized, self.top, bottom, self.left, right, cv2.BORDER_CONSTANT, value=(pad_value,) * 3
        )

    def to_input(self, boxes_xyxy: np.ndarray) -> np.ndarray:
        b = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4).copy()
        b[:, [0, 2]] = b[:, [0, 2]] * self.sx + self.left
        b[:, [1, 3]] = b[:, [1, 3]] * self.sy + self.top
        return b

    def to_frame(self, boxes_xyxy: np.ndarray) -> np.ndarray:
        b = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4).copy()
        b[:, [0, 2]] = (b[:, [0, 2]] - self.left) / self.sx
        b[:, [1, 3]] = (b[:, [1, 3]] - self.top) / self.sy
        return b


# ------------------------------------------------------------------------------------- decoding
def detect_head(shape: tuple[int, ...], num_classes: int | None = None) -> str:
    """``"v5"`` for (1, N, 5 + C) rows with objectness, ``"v8"`` for the transposed (1, 4 + C, N)
    of v8/v11 exports (no objectness); from the shape, checked against C when it is known.

    >>> detect_head((1, 25200, 85)), detect_head((1, 84, 8400)), detect_head((1, 6, 4), 2)
    ('v5', 'v8', 'v8')
    """
    if len(shape) == 2:
        shape = (1, *shape)
    if len(shape) != 3 or shape[0] != 1:
        raise DetectionError(
            f"a YOLO output must be (1, N, 5+C) or (1, 4+C, N), got shape {tuple(shape)}"
        )
    a, b = int(shape[1]), int(shape[2])
    if num_classes is None and (a == 4 + len(COCO80)) != (b == 5 + len(COCO80)):
        return "v8" if a == 4 + len(COCO80) else "v5"  # the default labels: COCO's 80 classes
    if num_classes is not None:
        fits = [h for h, ok in (("v8", a == 4 + num_classes), ("v5", b == 5 + num_classes)) if ok]
        if len(fits) == 1:
            return fits[0]
        if not fits:
            raise DetectionError(
                f"YOLO output shape {tuple(shape)} fits neither (1, N, 5+{num_classes}) nor "
                f"(1, 4+{num_classes}, N) for the {num_classes} configured labels"
            )
    # the box count (thousands) dwarfs the attribute count (tens) in either layout
    return "v8" if a < b else "v5"


def decode(
    out: np.ndarray, head: str, input_wh: tuple[int, int], num_classes: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One YOLO output -> (boxes x0 y0 x1 y1 in network-input px, scores, class ids), vectorised.

    ``head``: ``"v5"`` (score = objectness x class score), ``"v8"`` (score = class score),
    ``"darknet"`` (cv2.dnn's region layer rows: normalised boxes, class scores that already include
    the objectness), or ``"auto"``. Box centres and sizes of ONNX exports are in input pixels;
    normalised ones (all within [0, 2]) are scaled by the input size.
    """
    arr = np.asarray(out, dtype=np.float32)
    if head == "auto":
        head = detect_head(arr.shape, num_classes)
    if head == "darknet":
        rows = arr.reshape(-1, arr.shape[-1])
        first_cls, normalised = 5, True
    elif head in ("v5", "v8"):
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[0] != 1:
            raise DetectionError(
                f"a YOLO {head} output must be 3-D with batch 1, got shape {arr.shape}"
            )
        rows = arr[0].T if head == "v8" else arr[0]
        first_cls, normalised = (4 if head == "v8" else 5), None
    else:
        raise ConfigError(f"YOLO head must be auto, v5, v8 or darknet, got '{head}'")
    if num_classes is not None and rows.shape[1] - first_cls != num_classes:
        raise DetectionError(
            f"YOLO {head} output {tuple(arr.shape)} has {rows.shape[1] - first_cls} classes but "
            f"{num_classes} labels are configured"
        )
    if rows.shape[1] <= first_cls:
        raise DetectionError(
            f"YOLO {head} output rows have {rows.shape[1]} values: no class scores"
        )
    cls_scores = rows[:, first_cls:]
    class_ids = np.argmax(cls_scores, axis=1)
    scores = cls_scores[np.arange(len(rows)), class_ids].astype(np.float64)
    if head == "v5":
        scores = scores * rows[:, 4]
    cxcywh = rows[:, :4].astype(np.float64)
    if normalised is None:
        normalised = bool(len(rows)) and float(np.nanmax(np.abs(cxcywh))) <= 2.0
    if normalised:
        cxcywh = cxcywh * np.array(
            [input_wh[0], input_wh[1], input_wh[0], input_wh[1]], dtype=np.float64
        )
    half = cxcywh[:, 2:] / 2.0
    boxes = np.concatenate([cxcywh[:, :2] - half, cxcywh[:, :2] + half], axis=1)
    return boxes, scores, class_ids


def decode_outputs(
    outs: list[np.ndarray], head: str, input_wh: tuple[int, int], num_classes: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All outputs of a net (Darknet has one per YOLO layer) decoded and concatenated."""
    parts = [decode(o, head, input_wh, num_classes) for o in outs]
    if not parts:
        return np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64)
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))  # type: ignore[return-value]


# ------------------------------------------------------------------------------------- backends
def check_model_file(cfg: DetectorConfig, what: str) -> Path:
    """The model file a config names (a path, or a registry name), sha256-checked when given."""
    um = cfg.user_model
    if um.weights is not None:
        from ..weights import (
            KNOWN,
            load_manifest,
            locate,
        )  # checks the sha256, names how to get the file

        if um.weights_manifest is not None and um.weights not in KNOWN:
            load_manifest(um.weights_manifest)
        return locate(um.weights)
    if cfg.model_path is None:
        raise DetectionError(
            f"{what} needs detector.model_path (or detector.user_model.weights, a registry name)"
        )
    path = Path(cfg.model_path)
    if not path.is_file():
        raise DetectionError(f"detector model file not found: {path}")
    if um.sha256:
        from ..weights import verify

        verify(path, um.sha256, path.name)
    return path


class _YoloBase:
    """Shared detect(): letterbox, forward, decode, map back, categories, thresholds, NMS."""

    head = "auto"
    letterbox_default = True
    default_labels: dict[int, str] = dict(enumerate(COCO80))

    def __init__(self, cfg: DetectorConfig, input_wh: tuple[int, int]):
        self.config = cfg
        self.input_wh = (int(input_wh[0]), int(input_wh[1]))
        self.labels = label_map(cfg.labels, self.default_labels)
        self.mapper = CategoryMapper(cfg, self.labels)
        lb = cfg.user_model.letterbox
        self.letterbox = self.letterbox_default if lb is None else lb
        self.num_classes = len(cfg.labels) if cfg.labels else None

    def transform(self, w: int, h: int) -> LetterboxTransform:
        return LetterboxTransform.fit(w, h, self.input_wh, self.letterbox)

    def blob(self, image_bgr: np.ndarray) -> tuple[np.ndarray, LetterboxTransform]:
        if not isinstance(image_bgr, np.ndarray) or image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
            raise DetectionError(
                f"detector input must be an HxWx3 BGR image, got {getattr(image_bgr, 'shape', type(image_bgr))}"
            )
        h, w = image_bgr.shape[:2]
        t = self.transform(w, h)
        img = t.apply(image_bgr, self.config.user_model.pad_value)
        blob = cv2.dnn.blobFromImage(img, 1 / 255.0, swapRB=self.config.swap_rb, crop=False)
        return blob, t

    def forward(self, blob: np.ndarray) -> list[np.ndarray]:  # pragma: no cover - overridden
        raise NotImplementedError

    def detect(self, image_bgr: np.ndarray) -> list[Detection]:
        blob, t = self.blob(image_bgr)
        outs = self.forward(blob)
        boxes, scores, class_ids = decode_outputs(outs, self.head, self.input_wh, self.num_classes)
        h, w = image_bgr.shape[:2]
        return self.mapper.to_detections(
            t.to_frame(boxes), scores, class_ids, (w, h), type(self).__name__
        )


def _cv2_forward(net, blob: np.ndarray) -> list[np.ndarray]:
    net.setInput(blob)
    try:
        outs = net.forward(net.getUnconnectedOutLayersNames())
    except cv2.error as exc:
        raise DetectionError(f"detector forward pass failed: {getattr(exc, 'msg', exc)}") from None
    return list(outs) if isinstance(outs, (list, tuple)) else [outs]


class YoloOnnxDetector(_YoloBase):
    """An Ultralytics-style YOLO ONNX export (v5-style or v8/v11-style head, from the output shape
    or `user_model.yolo_head`), letterboxed, through cv2.dnn or onnxruntime (`user_model.runtime`).

    `labels` names the classes (index 0 first); COCO's 80 classes when not given.
    `input_size` defaults to 640x640 when the config does not set it. Detection exports only:
    the first output is decoded (a -seg or -pose export's extra channels are not class scores).
    """

    def __init__(self, cfg: DetectorConfig):
        path = check_model_file(cfg, "the yolo-onnx backend")
        input_wh = cfg.input_size if "input_size" in cfg.model_fields_set else YOLO_DEFAULT_INPUT
        super().__init__(cfg, input_wh)
        self.head = cfg.user_model.yolo_head
        self.runtime = cfg.user_model.runtime
        self.path = path
        if self.runtime == "onnxruntime":
            from ..errors import require

            ort = require("onnxruntime", "onnx", "the onnxruntime YOLO runtime")
            try:
                self.session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
            except Exception as exc:  # onnxruntime raises its own untyped errors on a bad file
                raise DetectionError(
                    f"onnxruntime cannot read {path}: {str(exc).splitlines()[0]}"
                ) from None
            self.input_name = self.session.get_inputs()[0].name
        else:
            try:
                self.net = cv2.dnn.readNetFromONNX(str(path))
            except cv2.error as exc:
                raise DetectionError(
                    f"cv2.dnn cannot read the ONNX model {path}: {getattr(exc, 'msg', exc)}"
                ) from None

    def forward(self, blob: np.ndarray) -> list[np.ndarray]:
        if self.runtime == "onnxruntime":
            try:
                return [np.asarray(self.session.run(None, {self.input_name: blob})[0])]
            except Exception as exc:
                raise DetectionError(
                    f"detector forward pass failed: {str(exc).splitlines()[0]}"
                ) from None
        return _cv2_forward(self.net, blob)[:1]


def darknet_input_size(cfg_path: str | Path) -> tuple[int, int]:
    """``width`` and ``height`` of a Darknet .cfg's [net] section.

    >>> import tempfile, os
    >>> p = os.path.join(tempfile.mkdtemp(), "a.cfg")
    >>> _ = open(p, "w").write("[net]\\nwidth=416 # comment\\nheight = 320\\n[convolutional]\\nwidth=3\\n")
    >>> darknet_input_size(p)
    (416, 320)
    """
    sections = _darknet_sections(Path(cfg_path).read_text(encoding="utf-8", errors="replace"))
    if not sections or sections[0][0] not in ("net", "network"):
        raise DetectionError(f"Darknet cfg {cfg_path} does not start with a [net] section")
    net = sections[0][1]
    vals = {}
    for key in ("width", "height"):
        if not net.get(key, "").isdigit():
            raise DetectionError(f"Darknet cfg {cfg_path} has no '{key}' in its [net] section")
        vals[key] = int(net[key])
    return vals["width"], vals["height"]


def _darknet_sections(text: str) -> list[tuple[str, dict[str, str]]]:
    sections: list[tuple[str, dict[str, str]]] = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].split(";", 1)[0].strip()
        if not line:
            continue
        if line.startswith("[") and line.endswith("]"):
            sections.append((line[1:-1].strip().lower(), {}))
        elif "=" in line and sections:
            k, v = line.split("=", 1)
            sections[-1][1][k.strip()] = v.strip()
    return sections


_DARKNET_NO_WEIGHTS = (
    "maxpool",
    "upsample",
    "shortcut",
    "yolo",
    "region",
    "dropout",
    "avgpool",
    "softmax",
    "scale_channels",
    "sam",
)  # layers that keep the channel count and read nothing from the .weights file


def darknet_weight_count(cfg_path: str | Path) -> int | None:
    """How many float32 values a .weights file must hold for this .cfg (convolutional layers:
    biases, batch-norm scales/means/variances, kernels), or None for layer types not counted.

    cv2.dnn reads a short .weights file without complaint and runs with whatever it got; this count
    lets a truncated file fail loudly instead.
    """
    sections = _darknet_sections(Path(cfg_path).read_text(encoding="utf-8", errors="replace"))
    if not sections or sections[0][0] not in ("net", "network"):
        raise DetectionError(f"Darknet cfg {cfg_path} does not start with a [net] section")
    channels: list[int] = []  # output channels of each layer after [net]
    prev = int(sections[0][1].get("channels", 3))
    total = 0
    for kind, opts in sections[1:]:
        if kind == "convolutional":
            filters, size = int(opts.get("filters", 1)), int(opts.get("size", 1))
            groups = int(opts.get("groups", 1))
            bn = int(opts.get("batch_normalize", 0))
            total += filters * (prev // groups) * size * size + filters * (4 if bn else 1)
            prev = filters
        elif kind == "route":
            idx = [int(v) for v in opts.get("layers", "").split(",") if v.strip()]
            refs = [channels[i] if i >= 0 else channels[len(channels) + i] for i in idx]
            prev = sum(refs) // int(opts.get("groups", 1))
        elif kind not in _DARKNET_NO_WEIGHTS:
            return None  # a layer with weights this count does not know (connected, local, ...)
        channels.append(prev)
    return total


class DarknetDetector(_YoloBase):
    """Darknet `.cfg` + `.weights` (e.g. the paper's COCO YOLOv4) through `cv2.dnn.readNetFromDarknet`.

    The input size is the cfg's [net] width x height unless `input_size` is set; frames are resized
    without letterboxing, as AlexeyAB's Darknet does by default (`user_model.letterbox` to change).
    """

    head = "darknet"
    letterbox_default = False

    def __init__(self, cfg: DetectorConfig):
        weights = check_model_file(cfg, "the darknet backend")
        if cfg.config_path is None:
            raise DetectionError(
                "the darknet backend needs detector.config_path (the model's .cfg file)"
            )
        cfg_path = Path(cfg.config_path)
        if not cfg_path.is_file():
            raise DetectionError(f"Darknet cfg file not found: {cfg_path}")
        input_wh = (
            cfg.input_size if "input_size" in cfg.model_fields_set else darknet_input_size(cfg_path)
        )
        super().__init__(cfg, input_wh)
        need = darknet_weight_count(cfg_path)
        if need is not None:
            raw = weights.stat().st_size
            header = np.fromfile(weights, dtype=np.int32, count=3)
            hdr = (
                20
                if len(header) == 3 and header[0] * 10 + header[1] >= 2 and header[0] < 1000
                else 16
            )
            have = (raw - hdr) // 4
            if have < need:
                raise DetectionError(
                    f"Darknet weights {weights} are truncated or do not fit {cfg_path}: {raw} bytes hold "
                    f"{max(have, 0)} values, the cfg needs {need}"
                )
        try:
            self.net = cv2.dnn.readNetFromDarknet(str(cfg_path), str(weights))
        except cv2.error as exc:
            raise DetectionError(
                f"cv2.dnn cannot read the Darknet model {cfg_path} + {weights}: {getattr(exc, 'msg', exc)}"
            ) from None
        if self.net.empty():
            raise DetectionError(f"cv2.dnn read an empty network from {cfg_path} + {weights}")

    def forward(self, blob: np.ndarray) -> list[np.ndarray]:
        return _cv2_forward(self.net, blob)
