"""The COCO SSD-MobileNetV2 (or a user's TF OD API SSD in the same text-graph form) on ONNX Runtime,
without TensorFlow: the network is rebuilt in torch from what cv2.dnn reads, exported once to ONNX
into the user cache, checked against cv2.dnn before use, and run by ONNX Runtime.

How: the .pbtxt text graph (the one cv2.dnn needs beside the frozen graph) gives the topology, the
strides and the padding; the weights are the blobs cv2.dnn loaded from the frozen graph
(``net.getLayer(name).blobs``, read before any forward pass, so before cv2's own layer fusion);
the preprocessing constants and the prior boxes are cv2's own outputs for the configured input
size. Batch norms are folded into their convolutions (float64). The ONNX graph maps the input blob
(what ``cv2.dnn.blobFromImage`` makes) to decoded boxes (the DetectionOutput layer's CENTER_SIZE
decoding, on cv2's priors) and class scores; the per-class NMS and the top-k steps of the
DetectionOutput layer run in numpy (`detection_output`), on the candidates above the detector's
lowest threshold only: which candidates above it survive does not depend on the ones below it.

The export is used only if ONNX Runtime reproduces cv2.dnn on probe frames (the shipped demo
frame and two synthetic ones): boxes and scores to MAX_DIFF, and the same detection rows.
Otherwise ``ssd_runtime = "auto"`` stays on cv2.dnn (with a warning) and ``"onnxruntime"`` raises.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
import threading
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import onnx_cache as C
from ..errors import DetectionError, MissingDependencyError, require

log = logging.getLogger(__name__)

RUNTIMES = ("auto", "cv2", "onnxruntime")
"""``auto``: ONNX Runtime when onnxruntime is installed and the export is verified, else cv2.dnn."""

EXPORT_VERSION = 1  # bump when the graph, its names or the validation change: old entries then miss
OPSET = 17
SUBDIR = "ssd"  # beside the material and learned-head exports, evicted separately
PURPOSE = "the ONNX Runtime backend of the COCO SSD detector"
# Boxes (normalised to the input) and scores must match cv2.dnn's this closely on the probe
# frames (measured ~1e-5: float32 convolutions summed in another order)
MAX_DIFF = 1e-3
# the probe rows compared: DetectionOutput rows scored at least this (lower ones can cross cv2's
# 0.01 confidence threshold by a rounding)
PROBE_MIN_SCORE = 0.05
DEFAULT_THREADS = 2  # the SSD runs alone on the main thread (docs/benchmarks.md, pipeline-latency)

_export_lock = threading.Lock()


# ------------------------------------------------------------------------------ the text graph
_TOKEN = re.compile(r'\s*(?:(#[^\n]*)|([{}:])|"((?:[^"\\]|\\.)*)"|([^\s{}:"#]+))')


def parse_pbtxt(text: str, source: str = "the text graph") -> dict[str, list]:
    """A protobuf text-format message (a GraphDef .pbtxt) as nested dicts of lists: every field is
    a list of values (str for scalars and strings, dict for messages). Raises DetectionError
    naming the place where the text stops being well-formed."""
    tokens: list[tuple[str, str, int]] = []
    pos = 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None or m.end() == pos:
            if not text[pos:].strip():
                break
            line = text.count("\n", 0, pos) + 1
            raise DetectionError(f"{source} is malformed near line {line}: not protobuf text")
        pos = m.end()
        if m.group(1) is not None:
            continue
        if m.group(2) is not None:
            tokens.append(("p", m.group(2), pos))
        elif m.group(3) is not None:
            tokens.append(("s", m.group(3), pos))
        elif m.group(4) is not None:
            tokens.append(("w", m.group(4), pos))

    i = 0

    def fail(msg: str) -> DetectionError:
        at = tokens[min(i, len(tokens) - 1)][2] if tokens else 0
        line = text.count("\n", 0, at) + 1
        return DetectionError(f"{source} is malformed near line {line}: {msg}")

    def message(depth: int) -> dict[str, list]:
        nonlocal i
        out: dict[str, list] = {}
        while i < len(tokens):
            kind, val, _ = tokens[i]
            if kind == "p" and val == "}":
                if depth == 0:
                    raise fail("unbalanced '}'")
                return out
            if kind != "w":
                raise fail(f"a field name expected, found {val!r}")
            i += 1
            if i < len(tokens) and tokens[i][1] == ":" and tokens[i][0] == "p":
                i += 1
                if i >= len(tokens) or tokens[i][0] == "p":
                    if i < len(tokens) and tokens[i][1] == "{":
                        continue  # `key: { ... }` is allowed too: the brace opens below
                    raise fail(f"no value after '{val}:'")
                out.setdefault(val, []).append(tokens[i][1])
                i += 1
            elif i < len(tokens) and tokens[i][1] == "{" and tokens[i][0] == "p":
                i += 1
                out.setdefault(val, []).append(message(depth + 1))
                if i >= len(tokens) or tokens[i][1] != "}":
                    raise fail(f"'{val} {{' is not closed")
                i += 1
            else:
                raise fail(f"':' or '{{' expected after '{val}'")
        if depth:
            raise fail("the text ends inside a message")
        return out

    return message(0)


def _attr(node: dict, key: str) -> dict | None:
    for a in node.get("attr", []):
        if a.get("key", [None])[0] == key:
            return a.get("value", [{}])[0]
    return None


def _attr_scalar(node: dict, key: str, kind: str, default: Any) -> Any:
    v = _attr(node, key)
    if v is None or kind not in v:
        return default
    raw = v[kind][0]
    if kind == "i":
        return int(raw)
    if kind == "f":
        return float(raw)
    if kind == "b":
        return raw == "true"
    return raw


@dataclass(frozen=True)
class DetectionOutputParams:
    """The DetectionOutput layer's settings (the text graph's last node)."""

    num_classes: int
    background_label_id: int
    confidence_threshold: float
    nms_threshold: float
    top_k: int
    keep_top_k: int


@dataclass
class _Step:
    op: str  # affine | conv | relu6 | add | flatten | concat | sigmoid | same
    name: str
    inputs: list[str]
    param: Any = None


class GraphSpec:
    """The text graph's nodes the SSD needs: from the input placeholder to the box and class
    predictions that feed its DetectionOutput node."""

    SUPPORTED = frozenset(
        {
            "Placeholder",
            "Mul",
            "Sub",
            "Add",
            "AddV2",
            "Conv2D",
            "DepthwiseConv2dNative",
            "BiasAdd",
            "FusedBatchNorm",
            "FusedBatchNormV3",
            "Relu6",
            "Identity",
            "Flatten",
            "ConcatV2",
            "Sigmoid",
            "Const",
            "PriorBox",
            "DetectionOutput",
        }
    )

    def __init__(self, pbtxt: str | Path):
        path = Path(pbtxt)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise DetectionError(f"cannot read the SSD text graph {path}: {exc}") from None
        graph = parse_pbtxt(text, f"the SSD text graph {path}")
        nodes = graph.get("node", [])
        if not nodes:
            raise DetectionError(f"the SSD text graph {path} has no nodes")
        self.nodes: dict[str, dict] = {}
        for n in nodes:
            if not isinstance(n, dict) or not n.get("name") or not n.get("op"):
                raise DetectionError(f"the SSD text graph {path} has a node without name or op")
            self.nodes[n["name"][0]] = n
        outs = [n for n in nodes if n["op"][0] == "DetectionOutput"]
        if len(outs) != 1 or len(outs[0].get("input", [])) != 3:
            raise DetectionError(
                f"the SSD text graph {path} needs one DetectionOutput node with 3 inputs "
                "(box encodings, class scores, prior boxes)"
            )
        det = outs[0]
        self.loc_name, self.conf_name, self.prior_name = det["input"]
        for name in det["input"]:
            if name not in self.nodes:
                raise DetectionError(f"the SSD text graph {path} has no node '{name}'")
        if _attr_scalar(det, "code_type", "s", "CENTER_SIZE").upper() != "CENTER_SIZE":
            raise DetectionError("only CENTER_SIZE box coding is supported on ONNX Runtime")
        if not _attr_scalar(det, "share_location", "b", True):
            raise DetectionError("only share_location = true is supported on ONNX Runtime")
        for flag in ("loc_pred_transposed", "variance_encoded_in_target", "clip"):
            if _attr_scalar(det, flag, "b", False):
                raise DetectionError(f"DetectionOutput with {flag} = true is not supported here")
        if not _attr_scalar(det, "normalized_bbox", "b", True):
            raise DetectionError("DetectionOutput with normalized_bbox = false is not supported")
        try:
            self.params = DetectionOutputParams(
                num_classes=_attr_scalar(det, "num_classes", "i", 0),
                background_label_id=_attr_scalar(det, "background_label_id", "i", 0),
                confidence_threshold=_attr_scalar(det, "confidence_threshold", "f", -math.inf),
                nms_threshold=_attr_scalar(det, "nms_threshold", "f", 0.0),
                top_k=_attr_scalar(det, "top_k", "i", -1),
                keep_top_k=_attr_scalar(det, "keep_top_k", "i", -1),
            )
        except ValueError as exc:
            raise DetectionError(f"DetectionOutput in {path} has a bad value: {exc}") from None
        if self.params.num_classes < 2 or not self.params.nms_threshold > 0:
            raise DetectionError(f"DetectionOutput in {path} needs num_classes and nms_threshold")
        # the nodes the two predictions need, in the graph's (topological) order
        needed: set[str] = set()
        stack = [self.loc_name, self.conf_name]
        while stack:
            name = stack.pop()
            if name in needed:
                continue
            node = self.nodes.get(name)
            if node is None:
                continue  # a weight or constant of the frozen graph (not in the text graph)
            op = node["op"][0]
            if op not in self.SUPPORTED:
                raise DetectionError(
                    f"the SSD text graph {path} has a {op} node ('{name}'), which the ONNX "
                    "Runtime rebuild does not support"
                )
            needed.add(name)
            stack.extend(i.split(":")[0].lstrip("^") for i in node.get("input", []))
        self.order = [n["name"][0] for n in nodes if n["name"][0] in needed]
        self.consumers: dict[str, int] = {}
        for name in self.order:
            for i in self.nodes[name].get("input", []):
                key = i.split(":")[0]
                self.consumers[key] = self.consumers.get(key, 0) + 1


# ------------------------------------------------------------------------------ the rebuild
def _same_pads(size: int, k: int, s: int) -> tuple[int, int]:
    """TensorFlow's SAME padding of one axis (the larger half after: 300 -> 150 pads 0 and 1)."""
    out = -(-size // s)
    total = max((out - 1) * s + k - size, 0)
    return total // 2, total - total // 2


def _blobs(net, name: str) -> list[np.ndarray]:
    try:
        layer = net.getLayer(name)
    except Exception:  # noqa: BLE001 - cv2 raises cv2.error for a name it does not know
        raise DetectionError(f"cv2.dnn has no layer '{name}' for the text graph's node") from None
    return [np.asarray(b, np.float64) for b in layer.blobs]


def _probe_affine(net, name: str, in_wh: tuple[int, int]) -> tuple[float, float]:
    """cv2's elementwise preprocessing layer `name` as y = a x + b, measured at x = 0, 1, 2."""
    w, h = in_wh
    ys = []
    for v in (0.0, 1.0, 2.0):
        net.setInput(np.full((1, 3, h, w), v, np.float32))
        ys.append(float(np.asarray(net.forward(name)).ravel()[0]))
    a, b = ys[1] - ys[0], ys[0]
    if abs(ys[2] - (2 * a + b)) > 1e-5 * max(1.0, abs(ys[2])):
        raise DetectionError(f"the preprocessing layer '{name}' is not affine")
    return a, b


def build_program(spec: GraphSpec, net, in_wh: tuple[int, int]) -> list[_Step]:
    """The SSD as a list of steps with float64 weights (batch norms folded into convolutions).
    `net` is cv2.dnn's net of the same graph, not yet run (its blobs unfused)."""
    steps: list[_Step] = []
    alias: dict[str, str] = {}  # node -> the step whose output it is (Identity, folded BN, ...)
    convs: dict[str, _Step] = {}
    from_input: set[str] = set()  # the placeholder and the elementwise steps right after it
    placeholder = None
    # every layer's weights first: cv2 may fuse layers on the first forward pass (the probes)
    blobs = {
        n: _blobs(net, n)
        for n in spec.order
        if spec.nodes[n]["op"][0]
        in ("Conv2D", "DepthwiseConv2dNative", "FusedBatchNorm", "FusedBatchNormV3")
    }

    def src(name: str) -> str:
        name = name.split(":")[0]
        return alias.get(name, name)

    done: set[str] = set()
    for name in spec.order:
        node = spec.nodes[name]
        op = node["op"][0]
        ins = [i.split(":")[0] for i in node.get("input", []) if not i.startswith("^")]
        known = [src(i) for i in ins if src(i) in done]
        if op == "Placeholder":
            if placeholder is not None:
                raise DetectionError("the SSD text graph has more than one input placeholder")
            placeholder = name
            steps.append(_Step("input", name, []))
            from_input.add(name)
        elif op in ("Add", "AddV2") and len(known) == 2:
            steps.append(_Step("add", name, known))
        elif op in ("Mul", "Sub", "Add", "AddV2"):
            # one tensor and a constant: cv2 makes it a Power layer; its a and b are measured
            # from the net's input, so only such layers right after the input are supported
            if len(known) != 1 or known[0] not in from_input or placeholder is None:
                raise DetectionError(f"the SSD text graph's node '{name}' ({op}) is not supported")
            # the measured a, b map the net's input to this layer's output (the whole chain)
            steps.append(_Step("affine", name, [placeholder], _probe_affine(net, name, in_wh)))
            from_input.add(name)
        elif op in ("Conv2D", "DepthwiseConv2dNative"):
            wb = blobs[name]
            if not wb or wb[0].ndim != 4:
                raise DetectionError(f"cv2.dnn's layer '{name}' has no 4-d weights")
            weight = wb[0]
            bias = wb[1].ravel() if len(wb) > 1 else np.zeros(weight.shape[0])
            strides = _attr(node, "strides")
            s = [int(v) for v in strides["list"][0]["i"]] if strides else [1, 1, 1, 1]
            dil = _attr(node, "dilations")
            if dil and any(int(v) != 1 for v in dil["list"][0]["i"]):
                raise DetectionError(f"dilated convolution '{name}' is not supported")
            padding = _attr_scalar(node, "padding", "s", "SAME").upper()
            if padding not in ("SAME", "VALID"):
                raise DetectionError(f"convolution '{name}' has padding {padding}")
            groups = weight.shape[0] if op == "DepthwiseConv2dNative" else 1
            if not known or known[0] != src(ins[0]):
                raise DetectionError(f"convolution '{name}' has no input tensor in the graph")
            step = _Step(
                "conv",
                name,
                [src(ins[0])],
                {
                    "weight": weight,
                    "bias": bias,
                    "stride": (s[1], s[2]),
                    "same": padding == "SAME",
                    "groups": groups,
                },
            )
            steps.append(step)
            convs[name] = step
        elif op == "BiasAdd":
            # cv2 merges a BiasAdd into the convolution before it (its second blob)
            prev = src(ins[0])
            if prev not in convs:
                raise DetectionError(f"BiasAdd '{name}' does not follow a convolution")
            alias[name] = prev
        elif op in ("FusedBatchNorm", "FusedBatchNormV3"):
            wb = blobs[name]
            if len(wb) != 4:
                raise DetectionError(f"cv2.dnn's batch norm '{name}' has {len(wb)} blobs, not 4")
            mean, var, scale, offset = (x.ravel() for x in wb)
            eps = _attr_scalar(node, "epsilon", "f", 1e-3)
            k = scale / np.sqrt(var + eps)
            prev = src(ins[0])
            conv = convs.get(prev)
            if conv is not None and spec.consumers.get(ins[0], 0) == 1 and prev == steps[-1].name:
                p = conv.param
                p["weight"] = p["weight"] * k[:, None, None, None]
                p["bias"] = (p["bias"] - mean) * k + offset
                alias[name] = prev
            else:
                raise DetectionError(f"batch norm '{name}' does not follow a convolution")
        elif op == "Relu6":
            steps.append(_Step("relu6", name, [src(ins[0])]))
        elif op == "Sigmoid":
            steps.append(_Step("sigmoid", name, [src(ins[0])]))
        elif op == "Identity":
            alias[name] = src(ins[0])
        elif op == "Flatten":
            steps.append(_Step("flatten", name, [src(ins[0])]))
        elif op == "ConcatV2":
            parts = [src(i) for i in ins if spec.nodes.get(i, {}).get("op", [""])[0] != "Const"]
            steps.append(_Step("concat", name, parts))
        elif op == "Const":
            continue
        else:
            raise DetectionError(f"the SSD text graph's node '{name}' ({op}) is not supported")
        done.add(name)
    if placeholder is None:
        raise DetectionError("the SSD text graph has no input placeholder")
    # the graph's two outputs, under their own names
    steps.append(_Step("same", "loc", [src(spec.loc_name)]))
    steps.append(_Step("same", "conf", [src(spec.conf_name)]))
    return steps


def select_classes(steps: list[_Step], num_classes: int, class_ids: list[int]) -> None:
    """Cut the class predictors to the scores of `class_ids` (in place): each predictor
    convolution feeding the class-score concat holds anchors x num_classes output channels, and
    only the selected ones are kept (the other classes' scores are never looked at)."""
    by_name = {st.name: st for st in steps}
    st = by_name[steps[-1].inputs[0]]  # "conf": sigmoid / concat
    while st.op in ("sigmoid", "same"):
        st = by_name[st.inputs[0]]
    if st.op != "concat":
        raise DetectionError("the class scores do not come from one concat: classes not selected")
    for name in st.inputs:
        flat = by_name[name]
        conv = by_name.get(flat.inputs[0]) if flat.op == "flatten" else None
        if conv is None or conv.op != "conv" or conv.param["groups"] != 1:
            raise DetectionError(f"the class scores' input '{name}' is not a flattened convolution")
        out = conv.param["weight"].shape[0]
        if out % num_classes:
            raise DetectionError(f"'{conv.name}' has {out} outputs, not anchors x {num_classes}")
        keep = [a * num_classes + c for a in range(out // num_classes) for c in class_ids]
        conv.param["weight"] = conv.param["weight"][keep]
        conv.param["bias"] = conv.param["bias"][keep]


def _torch_module(steps: list[_Step], priors: np.ndarray, num_classes: int):
    """A torch module running `steps` on the input blob, then decoding the boxes on `priors`
    ((2, N, 4): boxes, variances). Outputs boxes (1, N, 4) and scores (1, N, num_classes)."""
    torch = require("torch", "material", PURPOSE)
    F = torch.nn.functional
    module_base: Any = torch.nn.Module  # torch is imported at run time (no stubs to check)

    class Ssd(module_base):
        def __init__(self):
            super().__init__()
            self.steps = steps
            self.weights = torch.nn.ParameterList()
            self.index: dict[str, int] = {}
            for s in steps:
                if s.op == "conv":
                    self.index[s.name] = len(self.weights)
                    p = s.param
                    self.weights.append(torch.nn.Parameter(torch.tensor(p["weight"]).float()))
                    self.weights.append(torch.nn.Parameter(torch.tensor(p["bias"]).float()))
            box, var = priors[0].astype(np.float32), priors[1].astype(np.float32)
            pw, ph = box[:, 2] - box[:, 0], box[:, 3] - box[:, 1]
            self.register_buffer("pwh", torch.tensor(np.stack([pw, ph], 1)))
            self.register_buffer(
                "pc", torch.tensor(np.stack([box[:, 0] + box[:, 2], box[:, 1] + box[:, 3]], 1) / 2)
            )
            self.register_buffer("var", torch.tensor(var))
            self.num_classes = num_classes

        def forward(self, x):
            vals = {}
            for s in self.steps:
                if s.op == "input":
                    v = x
                elif s.op == "affine":
                    a, b = s.param
                    v = vals[s.inputs[0]] * a + b
                elif s.op == "conv":
                    p = s.param
                    v = vals[s.inputs[0]]
                    k = self.index[s.name]
                    w, bias = self.weights[k], self.weights[k + 1]
                    if p["same"]:
                        h_, w_ = v.shape[2], v.shape[3]
                        kh, kw = w.shape[2], w.shape[3]
                        t, bo = _same_pads(int(h_), int(kh), p["stride"][0])
                        le, r = _same_pads(int(w_), int(kw), p["stride"][1])
                        if t or bo or le or r:
                            v = F.pad(v, (le, r, t, bo))
                    v = F.conv2d(v, w, bias, stride=p["stride"], groups=p["groups"])
                elif s.op == "relu6":
                    v = torch.clamp(vals[s.inputs[0]], 0.0, 6.0)
                elif s.op == "sigmoid":
                    v = torch.sigmoid(vals[s.inputs[0]])
                elif s.op == "add":
                    v = vals[s.inputs[0]] + vals[s.inputs[1]]
                elif s.op == "flatten":
                    v = vals[s.inputs[0]].permute(0, 2, 3, 1).reshape(1, -1)
                elif s.op == "concat":
                    v = torch.cat([vals[i] for i in s.inputs], 1)
                else:  # same
                    v = vals[s.inputs[0]]
                vals[s.name] = v
            loc = vals["loc"].reshape(1, -1, 4)
            conf = vals["conf"].reshape(1, -1, self.num_classes)
            c = loc[..., :2] * self.var[:, :2] * self.pwh + self.pc
            wh = torch.exp(loc[..., 2:] * self.var[:, 2:]) * self.pwh
            boxes = torch.cat([c - wh * 0.5, c + wh * 0.5], -1)
            return boxes, conf

    return Ssd().eval()


# ------------------------------------------------------------------------------ DetectionOutput
def _box_area(b: np.ndarray) -> np.ndarray:
    w, h = b[..., 2] - b[..., 0], b[..., 3] - b[..., 1]
    return np.where((w < 0) | (h < 0), 0.0, w * h)


def _nms_fast(boxes: np.ndarray, scores: np.ndarray, thr: float, top_k: int) -> list[int]:
    """cv2's NMSFast_ (eta 1): candidates by descending score (stable), at most top_k, each kept
    unless it overlaps a kept box by more than `thr` (IoU of normalised boxes)."""
    order = np.argsort(-scores, kind="stable")
    if top_k > -1:
        order = order[:top_k]
    b = boxes[order]
    area = _box_area(b)
    kept: list[int] = []
    for j in range(len(order)):
        if kept:
            k = np.asarray(kept)
            ix = np.minimum(b[k, 2], b[j, 2]) - np.maximum(b[k, 0], b[j, 0])
            iy = np.minimum(b[k, 3], b[j, 3]) - np.maximum(b[k, 1], b[j, 1])
            inter = np.where((ix > 0) & (iy > 0), ix * iy, 0.0)
            iou = inter / (area[k] + area[j] - inter)
            if np.any(iou > thr):
                continue
        kept.append(j)
    return [int(order[j]) for j in kept]


def detection_output(
    boxes: np.ndarray,
    scores: np.ndarray,
    p: DetectionOutputParams,
    floor: float = 0.0,
    class_ids: list[int] | None = None,
) -> np.ndarray:
    """cv2.dnn's DetectionOutput rows (1, 1, K, 7: image, label, score, x0, y0, x1, y1) of decoded
    `boxes` (N, 4) and `scores` (N, C), from the candidates scored `floor` or more only: the same
    rows from `floor` up as the layer's (a candidate is suppressed only by higher ones).
    `class_ids` names the class of each score column (None: column c is class c); a row's label is
    its class id."""
    bg = p.background_label_id
    labels = list(range(scores.shape[1])) if class_ids is None else list(class_ids)
    rows: list[tuple[float, int, int]] = []
    cand_p, cand_c = np.nonzero((scores > p.confidence_threshold) & (scores >= floor))
    for c in np.unique(cand_c):
        if labels[c] == bg:
            continue
        idx = cand_p[cand_c == c]
        for k in _nms_fast(boxes[idx], scores[idx, c], p.nms_threshold, p.top_k):
            rows.append((float(scores[idx[k], c]), int(labels[c]), int(idx[k])))
    rows.sort(key=lambda r: -r[0])
    if p.keep_top_k > -1:
        rows = rows[: p.keep_top_k]
    out = np.zeros((1, 1, max(len(rows), 1), 7), np.float32)
    for j, (s, c, i) in enumerate(rows):
        out[0, 0, j] = (0, c, s, *boxes[i])
    if not rows:
        out[0, 0, 0, 1] = -1  # cv2's empty output: one row, score 0
    return out


def _class_ids(class_ids, num_classes: int) -> list[int]:
    """The sorted, distinct class ids asked for (None: every class, the background included)."""
    if class_ids is None:
        return list(range(num_classes))
    ids = sorted({int(c) for c in class_ids})
    if not ids or ids[0] < 0 or ids[-1] >= num_classes:
        raise DetectionError(f"SSD class ids must be in 0..{num_classes - 1}, got {class_ids}")
    return ids


def only_classes(rows: np.ndarray, class_ids: list[int]) -> np.ndarray:
    """The DetectionOutput rows (1, 1, K, 7) whose label is one of `class_ids`."""
    r = rows.reshape(-1, 7)
    return r[np.isin(r[:, 1], class_ids)].reshape(1, 1, -1, 7)


def match_rows(
    ref: np.ndarray, got: np.ndarray, min_score: float, tol: float = MAX_DIFF
) -> str | None:
    """None when `got` has `ref`'s detection rows scored `min_score` or more (same labels, scores
    and normalised boxes within `tol`) and no other such row; otherwise what differs."""
    a, b = ref.reshape(-1, 7), got.reshape(-1, 7)
    for x, y, what in ((a, b, "missing"), (b, a, "extra")):
        for row in x[x[:, 2] >= min_score + tol]:
            same = y[(y[:, 1] == row[1]) & (np.abs(y[:, 2] - row[2]) <= tol)]
            if not len(same) or np.abs(same[:, 3:] - row[3:]).max(1).min() > tol:
                return f"{what} row: label {int(row[1])} score {row[2]:.4f} box {row[3:]}"
    return None


# ------------------------------------------------------------------------------ export and cache
SHA_INDEX = "hashes/index.json"  # model file -> [size, mtime_ns, sha256], under the SUBDIR folder


def _sha(path: Path) -> str:
    """The sha256 of a model file, remembered in the cache folder by its path, size and mtime:
    hashing the 70 MB frozen graph costs ~0.1 s of every cold start otherwise. A file rewritten
    in place keeps neither its mtime nor (mostly) its size, and is hashed again."""
    path = Path(path).resolve()
    st = path.stat()
    stamp = [st.st_size, st.st_mtime_ns]
    index_path = C.cache_dir(SUBDIR) / SHA_INDEX
    try:
        index = json.loads(index_path.read_text(encoding="utf-8"))
        rec = index.get(str(path))
        if isinstance(rec, list) and rec[:2] == stamp and isinstance(rec[2], str):
            return rec[2]
    except (OSError, ValueError, AttributeError, IndexError):
        index = {}
    sha = C.file_sha256(path)
    try:
        index_path.parent.mkdir(parents=True, exist_ok=True)
        index = {k: v for k, v in index.items() if Path(k).exists()} if len(index) > 16 else index
        index[str(path)] = [*stamp, sha]
        C.write_json_atomic(index_path, index)
    except OSError:
        pass  # a read-only cache: hashed again next time
    return sha


def cache_key(
    graph: Path, pbtxt: Path, in_wh: tuple[int, int], class_ids: list[int] | None = None
) -> str:
    """Key of an export: both model files' content, the input size, the classes it scores, the
    export version."""
    h = hashlib.sha256(f"visgrasp-ssd-onnx/{EXPORT_VERSION}/opset{OPSET}/{in_wh}".encode())
    h.update(("all" if class_ids is None else ",".join(map(str, class_ids))).encode())
    h.update(_sha(graph).encode())
    h.update(_sha(pbtxt).encode())
    return h.hexdigest()[:32]


def _blob(image_bgr: np.ndarray, in_wh: tuple[int, int], swap_rb: bool) -> np.ndarray:
    import cv2

    return cv2.dnn.blobFromImage(image_bgr, 1.0, in_wh, (0.0, 0.0, 0.0), swap_rb, False)


def probe_images() -> list[np.ndarray]:
    """Frames the export is checked on: the shipped demo frame (a real first-person photo with a
    bottle and the glove), a noise image and a smooth ramp."""
    import cv2

    out = []
    demo = Path(__file__).resolve().parents[1] / "data" / "demo_fpv.jpg"
    img = cv2.imread(str(demo))
    if img is not None:
        out.append(img)
    rng = np.random.default_rng(0)
    out.append(rng.integers(0, 256, (240, 320, 3), dtype=np.uint8))
    ramp = np.linspace(0.0, 255.0, 320)
    ys = np.linspace(0.0, 1.0, 240)[:, None]
    smooth = np.stack(
        [ramp * ys, 255.0 - ramp + 0 * ys, np.add.outer(ys[:, 0] * 255, ramp) / 2], -1
    )
    out.append(smooth.astype(np.uint8))
    return out


def _read_net(graph: Path, pbtxt: Path):
    import cv2

    try:
        return cv2.dnn.readNetFromTensorflow(str(graph), str(pbtxt))
    except cv2.error as exc:
        raise DetectionError(f"cannot load the SSD graph {graph}: {exc}") from None


def export(
    graph: Path,
    pbtxt: Path,
    in_wh: tuple[int, int],
    swap_rb: bool,
    key: str,
    class_ids: list[int] | None = None,
) -> Path:
    """Rebuild the graph in torch (the class scores of `class_ids` only; None: every class),
    export it to the cache, check ONNX Runtime against cv2.dnn on the probe frames, and write the
    entry (ONNX file, then the JSON marking it complete)."""
    torch = require("torch", "material", PURPOSE)
    spec = GraphSpec(pbtxt)
    net = _read_net(graph, pbtxt)
    steps = build_program(spec, net, in_wh)  # before any forward but the affine probes
    w, h = in_wh
    net.setInput(np.zeros((1, 3, h, w), np.float32))
    priors = np.asarray(net.forward(spec.prior_name), np.float64).reshape(2, -1, 4)
    n_cls = spec.params.num_classes
    ids = _class_ids(class_ids, n_cls)
    if len(ids) < n_cls:
        select_classes(steps, n_cls, ids)
    module = _torch_module(steps, priors, len(ids))
    out_name = net.getUnconnectedOutLayersNames()[0]
    folder = C.cache_dir(SUBDIR)
    with C.staged_onnx(folder, key) as tmp:
        C.torch_export(
            torch, module, torch.zeros(1, 3, h, w), tmp, OPSET, ["blob"], ["boxes", "scores"]
        )
        sess = C.session(tmp, DEFAULT_THREADS, PURPOSE)
        diff = 0.0
        for img in probe_images():
            blob = _blob(img, in_wh, swap_rb)
            net.setInput(blob)
            ref_loc, ref_conf, ref_rows = net.forward([spec.loc_name, spec.conf_name, out_name])
            with torch.no_grad():
                ref_boxes, _ = module(torch.from_numpy(blob))
            boxes, scores = sess.run(None, {"blob": blob})
            ref_conf = np.asarray(ref_conf).reshape(-1, n_cls)[None][..., ids]
            # the rebuild's decoding, run on cv2's own box encodings: the decode check
            loc = np.asarray(ref_loc, np.float64).reshape(-1, 4)
            cv_boxes = _decode_np(loc, priors)
            diff = max(
                diff,
                float(np.abs(boxes[0] - cv_boxes).max()),
                float(np.abs(scores - ref_conf).max()),
                float(np.abs(ref_boxes.numpy()[0] - cv_boxes).max()),
            )
            if not diff <= MAX_DIFF:
                raise DetectionError(
                    f"the ONNX export of the SSD differs from cv2.dnn by {diff:.2g}"
                )
            rows = detection_output(
                boxes[0], scores[0], spec.params, PROBE_MIN_SCORE - MAX_DIFF, ids
            )
            bad = match_rows(only_classes(np.asarray(ref_rows), ids), rows, PROBE_MIN_SCORE)
            if bad is not None:
                raise DetectionError(f"the ONNX export of the SSD gives other detections: {bad}")
    info = {
        "params": asdict(spec.params),
        "class_ids": ids,
        "input_wh": list(in_wh),
        "swap_rb": swap_rb,
        "source": str(graph),
        "max_diff": diff,
    }
    return C.finish_entry(folder, key, info, torch.__version__)


def _decode_np(loc: np.ndarray, priors: np.ndarray) -> np.ndarray:
    """DetectionOutput's CENTER_SIZE decoding of box encodings (N, 4) on priors (2, N, 4)."""
    box, var = priors
    pwh = box[:, 2:] - box[:, :2]
    pc = (box[:, :2] + box[:, 2:]) / 2
    c = loc[:, :2] * var[:, :2] * pwh + pc
    wh = np.exp(loc[:, 2:] * var[:, 2:]) * pwh
    return np.concatenate([c - wh / 2, c + wh / 2], 1)


def cached(key: str) -> tuple[Path, DetectionOutputParams, list[int]] | None:
    """The ONNX file, DetectionOutput settings and scored class ids of a complete cache entry."""
    entry = C.read_entry(C.cache_dir(SUBDIR), key)
    if entry is None:
        return None
    onnx_path, info = entry
    try:
        ids = [int(c) for c in info["class_ids"]]
        return onnx_path, DetectionOutputParams(**info["params"]), ids
    except (KeyError, TypeError, ValueError):
        return None


def _runtimes() -> dict[str, str]:
    import cv2

    return {"cv2": cv2.__version__, "onnxruntime": C.ort(PURPOSE).__version__}


def _failed(key: str) -> str | None:
    """Why the export of `key` failed with the installed cv2 and onnxruntime, or None."""
    path = C.cache_dir(SUBDIR) / f"{key}.failed"
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
        if rec.get("runtimes") == _runtimes():
            return str(rec.get("reason", "unknown"))
    except (OSError, ValueError, AttributeError):
        pass
    return None


def _remember_failure(key: str, reason: str) -> None:
    try:
        folder = C.cache_dir(SUBDIR)
        folder.mkdir(parents=True, exist_ok=True)
        C.write_json_atomic(folder / f"{key}.failed", {"reason": reason, "runtimes": _runtimes()})
    except OSError:
        pass


class OrtSsd:
    """The SSD's ONNX export on ONNX Runtime: `rows(image, floor)` gives cv2.dnn's DetectionOutput
    rows above `floor` for a BGR frame."""

    runtime = "onnxruntime"

    def __init__(
        self,
        sess,
        params: DetectionOutputParams,
        in_wh: tuple[int, int],
        swap_rb: bool,
        onnx_path: Path | None = None,
        class_ids: list[int] | None = None,
    ):
        self.session = sess
        self.params = params
        self.class_ids = class_ids  # the class of each score column (None: column c is class c)
        self.input_wh = in_wh
        self.swap_rb = swap_rb
        self.onnx_path = onnx_path

    def raw(self, image_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Decoded boxes (N, 4, normalised) and class scores (N, len(class_ids)) of a frame."""
        blob = _blob(image_bgr, self.input_wh, self.swap_rb)
        try:
            boxes, scores = self.session.run(None, {"blob": blob})
        except Exception as exc:  # an ONNX Runtime failure is a detector failure, not a crash
            raise DetectionError(
                f"SSD forward pass failed on ONNX Runtime: {type(exc).__name__}: {exc}"
            ) from None
        return boxes[0], scores[0]

    def rows(self, image_bgr: np.ndarray, floor: float = 0.0) -> np.ndarray:
        boxes, scores = self.raw(image_bgr)
        return detection_output(boxes, scores, self.params, floor, self.class_ids)


def load(
    graph: str | Path,
    pbtxt: str | Path,
    in_wh: tuple[int, int] = (300, 300),
    swap_rb: bool = True,
    runtime: str = "auto",
    threads: int | None = None,
    class_ids: list[int] | None = None,
) -> OrtSsd | None:
    """The SSD of `graph` + `pbtxt` on ONNX Runtime, exported first if the cache misses; None for
    "cv2", and for "auto" when onnxruntime (or torch, for a first export) is missing or the export
    fails its check (logged); "onnxruntime" raises instead. With `class_ids` the export scores
    only those classes (the class predictors are most of the network's work: the COCO SSD's
    91 classes against the 13 the grasp categories use); its rows are the full network's rows of
    those classes unless more than keep_top_k (100) candidates of all classes pass the NMS above
    the floor."""
    if runtime not in RUNTIMES:
        raise DetectionError(f"ssd_runtime must be one of {', '.join(RUNTIMES)}, got '{runtime}'")
    if runtime == "cv2":
        return None
    strict = runtime == "onnxruntime"
    graph, pbtxt = Path(graph), Path(pbtxt)
    in_wh = (int(in_wh[0]), int(in_wh[1]))
    try:
        C.ort(PURPOSE)
    except MissingDependencyError:
        if strict:
            raise
        log.debug("onnxruntime not installed: the SSD runs on cv2.dnn")
        return None
    if class_ids is not None:
        class_ids = sorted({int(c) for c in class_ids})
    try:
        key = cache_key(graph, pbtxt, in_wh, class_ids)
    except OSError as exc:
        raise DetectionError(f"cannot read the SSD model files: {exc}") from None
    hit = cached(key)
    if hit is None:
        with _export_lock:  # two pipelines in one process export once
            hit = cached(key)
            failed = _failed(key)
            if hit is None and failed is not None:
                # this graph's export failed its check with these runtimes before: not again
                # (it costs tens of seconds); a new cv2 or onnxruntime version tries again
                if strict:
                    raise DetectionError(f"the SSD cannot run on ONNX Runtime: {failed}")
                log.warning("the SSD stays on cv2.dnn (its ONNX export failed before: %s)", failed)
                return None
            if hit is None:
                log.info("exporting the SSD to ONNX (once) in %s", C.cache_dir(SUBDIR))
                try:
                    export(graph, pbtxt, in_wh, swap_rb, key, class_ids)
                    hit = cached(key)
                    if hit is None:
                        raise DetectionError("the SSD's ONNX export cannot be read back")
                except Exception as exc:  # noqa: BLE001 - any failed export leaves cv2 working
                    if isinstance(exc, DetectionError):  # the graph or the check: remembered
                        _remember_failure(key, str(exc))
                    if strict:
                        if isinstance(exc, (DetectionError, MissingDependencyError)):
                            raise
                        raise DetectionError(
                            f"the SSD cannot run on ONNX Runtime: {type(exc).__name__}: {exc}"
                        ) from None
                    # no torch for the one-off export (extra "material"): not a fault, said quietly
                    say = log.info if isinstance(exc, MissingDependencyError) else log.warning
                    say("the SSD stays on cv2.dnn (%s: %s)", type(exc).__name__, exc)
                    return None
    onnx_path, params, ids = hit
    try:
        sess = C.session(onnx_path, threads or DEFAULT_THREADS, PURPOSE)
    except Exception as exc:  # noqa: BLE001
        if strict:
            raise DetectionError(f"ONNX Runtime cannot load the SSD export: {exc}") from None
        log.warning("the SSD stays on cv2.dnn: %s", exc)
        return None
    return OrtSsd(sess, params, in_wh, swap_rb, onnx_path, ids)


def info(onnx_path: Path) -> dict:
    """The JSON beside an export (its check's measured difference, its source)."""
    return json.loads(onnx_path.with_suffix(".json").read_text(encoding="utf-8"))
