"""YOLO backends: ONNX exports with v5- and v8-style heads (cv2.dnn and onnxruntime), a one-layer
Darknet model, the letterbox and its inverse, class-aware NMS, and the old OpenCvDnnDetector path.

Every model here is built by the test itself and emits outputs of known values, so the expected
boxes, scores and classes are worked out by hand.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from visgrasp.config import DetectorConfig
from visgrasp.detect.categories import COCO80, CategoryMapper, nms_batched
from visgrasp.detect.detector import OpenCvDnnDetector, _nms, build_detector
from visgrasp.detect.yolo import (
    DarknetDetector,
    LetterboxTransform,
    YoloOnnxDetector,
    decode,
    detect_head,
)
from visgrasp.errors import ConfigError, DetectionError, WeightsFileError
from visgrasp.records import Detection

from helpers import export_constant_onnx

LABELS = ["bottle", "cup", "bowl"]
FRAME = np.zeros((720, 1280, 3), np.uint8)  # 16:9, letterboxed into 640x640: scale 0.5, 140 px bars


# Rows in network-input pixels (640x640): cx, cy, w, h, then the class scores.
V8_ROWS = np.array(
    [
        [320, 320, 100, 50, 0.10, 0.90, 0.20],  # cup 0.9
        [322, 320, 100, 50, 0.10, 0.80, 0.20],  # cup 0.8 on the same place: NMS removes it
        [320, 320, 100, 50, 0.10, 0.20, 0.85],  # bowl 0.85 on the same place: other class, kept
        [100, 200, 40, 40, 0.30, 0.10, 0.10],  # below the threshold
        [500, 400, 60, 120, 0.95, 0.10, 0.00],  # bottle 0.95
    ],
    dtype=np.float32,
)
# Frame boxes for the kept rows: x = (x_in - 0) / 0.5, y = (y_in - 140) / 0.5.
EXPECTED = [
    ("bottle", (940.0, 400.0, 1060.0, 640.0), 0.95),
    ("cup", (540.0, 310.0, 740.0, 410.0), 0.90),
    ("bowl", (540.0, 310.0, 740.0, 410.0), 0.85),
]


def v5_rows() -> np.ndarray:
    """The same detections as a v5 head: objectness x class score gives the same scores."""
    obj = np.array([1.0, 1.0, 1.0, 0.5, 0.95], np.float32)
    cls = V8_ROWS[:, 4:] / obj[:, None]
    cls[4] = [1.0, 0.1 / 0.95, 0.0]
    return np.concatenate([V8_ROWS[:, :4], obj[:, None], cls], axis=1).astype(np.float32)


def check_expected(dets: list[Detection], expected=EXPECTED) -> None:
    assert [d.category for d in dets] == [e[0] for e in expected]
    for d, (_, box, score) in zip(dets, expected):
        assert d.bbox_xyxy == pytest.approx(box, abs=1e-4)
        assert d.score == pytest.approx(score, abs=1e-6)


def yolo_cfg(path, **user_model) -> DetectorConfig:
    return DetectorConfig(
        backend="yolo-onnx",
        model_path=path,
        labels=LABELS,
        score_threshold=0.5,
        user_model=user_model,
    )


@pytest.fixture(scope="module")
def v8_onnx(tmp_path_factory):
    p = tmp_path_factory.mktemp("yolo") / "v8.onnx"
    export_constant_onnx(p, np.ascontiguousarray(V8_ROWS.T[None]))  # (1, 4 + C, N)
    return p


@pytest.fixture(scope="module")
def v5_onnx(tmp_path_factory):
    p = tmp_path_factory.mktemp("yolo") / "v5.onnx"
    export_constant_onnx(p, v5_rows()[None])  # (1, N, 5 + C)
    return p


# ------------------------------------------------------------------------------- ONNX heads
@pytest.mark.parametrize("runtime", ["opencv", "onnxruntime"])
@pytest.mark.parametrize("which", ["v8", "v5"])
def test_onnx_export_decodes_to_the_known_boxes(which, runtime, v8_onnx, v5_onnx):
    if runtime == "onnxruntime":
        pytest.importorskip("onnxruntime")
    path = v8_onnx if which == "v8" else v5_onnx
    det = build_detector(yolo_cfg(path, runtime=runtime))
    assert isinstance(det, YoloOnnxDetector) and det.input_wh == (640, 640)
    check_expected(det.detect(FRAME))
    # naming the head gives the same; naming the wrong one is caught by the label count
    check_expected(build_detector(yolo_cfg(path, runtime=runtime, yolo_head=which)).detect(FRAME))


def test_wrong_head_or_label_count_is_named(v8_onnx):
    with pytest.raises(DetectionError, match="3 labels are configured"):
        build_detector(yolo_cfg(v8_onnx, yolo_head="v5")).detect(FRAME)
    cfg = DetectorConfig(backend="yolo-onnx", model_path=v8_onnx, labels=["a", "b"])
    with pytest.raises(DetectionError, match="fits neither"):
        build_detector(cfg).detect(FRAME)


def test_onnx_without_letterbox_stretches_back(v8_onnx):
    dets = build_detector(yolo_cfg(v8_onnx, letterbox=False)).detect(FRAME)
    # plain resize: x / 0.5, y / (640 / 720)
    sy = 640 / 720
    assert dets[1].category == "cup"
    assert dets[1].bbox_xyxy == pytest.approx((540.0, 295 / sy, 740.0, 345 / sy), abs=1e-4)


def test_default_labels_are_coco80_and_unknowns_follow_the_config(tmp_path):
    rows = np.zeros((2, 4 + 80), np.float32)
    rows[0, :4] = [320, 320, 64, 64]
    rows[0, 4 + COCO80.index("cup")] = 0.9
    rows[1, :4] = [100, 320, 64, 64]
    rows[1, 4 + COCO80.index("person")] = 0.8
    p = tmp_path / "coco.onnx"
    export_constant_onnx(p, np.ascontiguousarray(rows.T[None]))
    dets = build_detector(DetectorConfig(backend="yolo-onnx", model_path=p)).detect(FRAME)
    assert [(d.category, round(d.score, 3)) for d in dets] == [("cup", 0.9)]
    keep = DetectorConfig(backend="yolo-onnx", model_path=p, user_model={"unknown": "other"})
    assert [d.category for d in build_detector(keep).detect(FRAME)] == ["cup", "other"]
    remap = DetectorConfig(
        backend="yolo-onnx",
        model_path=p,
        score_threshold=0.5,
        user_model={"category_map": {"cup": "bowl"}, "class_thresholds": {"bowl": 0.95}},
    )
    assert build_detector(remap).detect(FRAME) == []  # mapped to bowl, then bowl's own threshold


def test_model_file_errors_are_one_line(tmp_path, v8_onnx):
    with pytest.raises(DetectionError, match="needs detector.model_path"):
        YoloOnnxDetector(DetectorConfig(backend="yolo-onnx"))
    with pytest.raises(DetectionError, match="not found"):
        YoloOnnxDetector(DetectorConfig(backend="yolo-onnx", model_path=tmp_path / "none.onnx"))
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(DetectionError, match="cannot read the ONNX model"):
        YoloOnnxDetector(DetectorConfig(backend="yolo-onnx", model_path=bad))
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        pass
    else:
        with pytest.raises(DetectionError, match="onnxruntime cannot read"):
            YoloOnnxDetector(
                DetectorConfig(
                    backend="yolo-onnx", model_path=bad, user_model={"runtime": "onnxruntime"}
                )
            )
    with pytest.raises(WeightsFileError, match="has sha256"):
        YoloOnnxDetector(yolo_cfg(v8_onnx, sha256="0" * 64))
    with pytest.raises(DetectionError, match="HxWx3"):
        YoloOnnxDetector(yolo_cfg(v8_onnx)).detect(np.zeros((10, 10), np.uint8))


# ---------------------------------------------------------------------------------- decoding
@pytest.mark.parametrize(
    "shape, n_cls, head",
    [
        ((1, 25200, 85), None, "v5"),
        ((1, 84, 8400), None, "v8"),
        ((1, 7, 5), 3, "v8"),
        ((1, 5, 8), 3, "v5"),
        ((25200, 85), None, "v5"),
    ],
)
def test_head_from_shape(shape, n_cls, head):
    assert detect_head(shape, n_cls) == head


def test_head_from_a_bad_shape_is_named():
    with pytest.raises(DetectionError, match=r"\(1, N, 5\+C\)"):
        detect_head((2, 3, 4, 5))
    with pytest.raises(ConfigError, match="head must be"):
        decode(np.zeros((1, 5, 7)), "v9", (640, 640))


def test_decode_normalised_rows_scales_by_the_input():
    rows = np.array(
        [[[0.5, 0.25, 0.1, 0.2, 0.9, 0.1]]], np.float32
    )  # v8 layout after .T: (1, 6, 1)
    boxes, scores, cls = decode(np.ascontiguousarray(rows.transpose(0, 2, 1)), "v8", (640, 320), 2)
    assert boxes[0] == pytest.approx([288, 48, 352, 112]) and cls.tolist() == [0]
    assert scores[0] == pytest.approx(0.9)


def test_decode_is_vectorised_on_a_full_size_head():
    rng = np.random.default_rng(0)
    out = (
        rng.random((1, 84, 8400), dtype=np.float32)
        * np.array([640] * 4 + [1] * 80, np.float32)[None, :, None]
    )
    boxes, scores, cls = decode(out, "auto", (640, 640))
    k = 1234
    row = out[0, :, k]
    assert cls[k] == int(np.argmax(row[4:])) and scores[k] == pytest.approx(row[4:].max())
    assert boxes[k] == pytest.approx(
        [row[0] - row[2] / 2, row[1] - row[3] / 2, row[0] + row[2] / 2, row[1] + row[3] / 2]
    )


# --------------------------------------------------------------------------------- letterbox
@pytest.mark.parametrize(
    "wh, inp", [((1280, 720), (640, 640)), ((600, 400), (416, 416)), ((333, 777), (320, 640))]
)
@pytest.mark.parametrize("lb", [True, False])
def test_letterbox_inverse_is_exact(wh, inp, lb):
    t = LetterboxTransform.fit(*wh, inp, letterbox=lb)
    boxes = np.array([[0, 0, wh[0], wh[1]], [10.25, 20.5, 200.75, 300.125]])
    assert np.allclose(t.to_frame(t.to_input(boxes)), boxes, atol=1e-9)
    if lb:  # the resized frame fits and is centred
        assert t.new_w <= inp[0] and t.new_h <= inp[1] and (t.new_w == inp[0] or t.new_h == inp[1])
        assert (
            abs(t.left - (inp[0] - t.new_w - t.left)) <= 1
            and abs(t.top - (inp[1] - t.new_h - t.top)) <= 1
        )


def test_letterboxed_image_puts_a_drawn_box_where_the_transform_says():
    img = np.zeros((720, 1280, 3), np.uint8)
    cv2.rectangle(
        img, (200, 100), (599, 399), (255, 255, 255), thickness=-1
    )  # pixels 200..599 x 100..399
    t = LetterboxTransform.fit(1280, 720, (640, 640))
    lb = t.apply(img, pad_value=114)
    assert lb.shape == (640, 640, 3)
    assert (lb[:140] == 114).all() and (lb[500:] == 114).all()  # grey bars above and below
    ys, xs = np.nonzero(lb[:, :, 0] > 200)
    found = np.array([[xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]], float)
    assert t.to_frame(found)[0] == pytest.approx([200, 100, 600, 400], abs=2.0)


# ------------------------------------------------------------------------------------- NMS
def iou_pair(iou: float) -> np.ndarray:
    """Two 10x10 boxes shifted along x so that their IoU is ``iou``."""
    d = 10 * (1 - iou) / (1 + iou)
    return np.array([[0, 0, 10, 10], [d, 0, d + 10, 10]], float)


@pytest.mark.parametrize("iou, kept", [(0.7, [0]), (0.3, [0, 1])])
def test_nms_suppresses_above_the_iou_only(iou, kept):
    assert nms_batched(iou_pair(iou), np.array([0.9, 0.8]), np.array([0, 0]), 0.5).tolist() == kept
    # another class is never suppressed
    assert nms_batched(iou_pair(iou), np.array([0.9, 0.8]), np.array([0, 1]), 0.5).tolist() == [
        0,
        1,
    ]


def test_nms_orders_by_score_and_handles_empty():
    b = np.array([[0, 0, 10, 10], [50, 50, 60, 60], [100, 0, 110, 10]], float)
    assert nms_batched(b, np.array([0.2, 0.9, 0.5]), np.zeros(3, int), 0.5).tolist() == [1, 2, 0]
    assert nms_batched(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int), 0.5).tolist() == []


def test_old_per_category_nms():
    def det(cat, x, s):
        return Detection(category=cat, bbox_xyxy=(x, 0, x + 10, 10), score=s)

    dets = [det("cup", 0, 0.9), det("cup", 1, 0.8), det("bowl", 0, 0.7), det("cup", 30, 0.6)]
    assert [(d.category, d.score) for d in _nms(dets, 0.5)] == [
        ("cup", 0.9),
        ("bowl", 0.7),
        ("cup", 0.6),
    ]
    assert _nms([], 0.5) == []


def test_category_mapper_merges_mapped_classes_for_nms():
    cfg = DetectorConfig(score_threshold=0.1, user_model={"category_map": {"mug": "cup"}})
    m = CategoryMapper(cfg, {0: "cup", 1: "mug"})
    b = np.array([[0, 0, 10, 10], [0.5, 0, 10.5, 10]])
    dets = m.to_detections(b, np.array([0.6, 0.7]), np.array([0, 1]), (100, 100), "t")
    assert [(d.category, d.score) for d in dets] == [
        ("cup", 0.7)
    ]  # one object, two names: one detection
    with pytest.raises(ConfigError, match="not one of detector.categories"):
        CategoryMapper(DetectorConfig(user_model={"category_map": {"mug": "teapot"}}), {})


def test_boxes_are_clipped_and_degenerate_ones_dropped():
    m = CategoryMapper(DetectorConfig(score_threshold=0.1), {0: "cup"})
    b = np.array([[-20, -5, 50, 30], [95, 95, 130, 130], [120, 0, 140, 10]])
    dets = m.to_detections(b, np.array([0.9, 0.8, 0.7]), np.zeros(3, int), (100, 100), "t")
    assert [d.bbox_xyxy for d in dets] == [(0.0, 0.0, 50.0, 30.0), (95.0, 95.0, 100.0, 100.0)]


# ----------------------------------------------------------------------------- old backend
def test_opencv_dnn_detector_decodes_yolo_onnx_with_plain_resize(v8_onnx):
    cfg = DetectorConfig(
        backend="opencv-dnn",
        model_path=v8_onnx,
        labels=LABELS,
        score_threshold=0.5,
        input_size=(640, 640),
    )
    dets = OpenCvDnnDetector(cfg).detect(FRAME)
    sy = 640 / 720
    assert [d.category for d in dets] == ["bottle", "cup", "bowl"]
    assert dets[1].bbox_xyxy == pytest.approx((540.0, 295 / sy, 740.0, 345 / sy), abs=1e-4)


# ------------------------------------------------------------------------------------ Darknet
def sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


DARKNET_CFG = """[net]
width=64
height=64
channels=3

[convolutional]
size=1
stride=32
pad=0
filters=14
activation=linear

[yolo]
mask=0,1
anchors=16,24, 40,20
classes=2
num=2
"""
# Per anchor: tx, ty, tw, th, objectness, class 0, class 1 (the conv's biases; its weights are 0).
DARKNET_BIAS = [[0.0, 0.5, 0.2, -0.3, 2.0, -1.0, 1.5], [0.3, -0.2, -0.5, 0.1, -3.0, 0.5, -0.5]]


def write_darknet(tmp_path):
    cfg = tmp_path / "one.cfg"
    cfg.write_text(DARKNET_CFG)
    weights = tmp_path / "one.weights"
    with open(weights, "wb") as fh:
        np.array([0, 2, 0], np.int32).tofile(fh)  # major, minor, revision
        np.array([0], np.int64).tofile(fh)  # images seen
        np.array(DARKNET_BIAS, np.float32).ravel().tofile(fh)  # biases (no batch norm)
        np.zeros(14 * 3, np.float32).tofile(fh)  # 1x1 kernels: 14 filters x 3 channels
    return cfg, weights


def test_one_layer_darknet_decodes_to_the_yolo_formula(tmp_path):
    cfg_path, weights = write_darknet(tmp_path)
    cfg = DetectorConfig(
        backend="darknet",
        model_path=weights,
        config_path=cfg_path,
        labels=["cup", "bowl"],
        score_threshold=0.5,
        nms_iou=0.5,
    )
    det = build_detector(cfg)
    assert isinstance(det, DarknetDetector) and det.input_wh == (64, 64) and not det.letterbox
    dets = det.detect(np.zeros((128, 256, 3), np.uint8))  # 2x2 grid, resized 4x / 2x
    # Anchor 0 in each of the 4 cells: box centre ((col + s(tx)) / 2, (row + s(ty)) / 2) of the
    # input, size exp(tw) * 16 / 64 by exp(th) * 24 / 64; class 1 at s(obj) * s(c1) = 0.72.
    # Anchor 1 scores below the threshold. No two cells' boxes overlap: 4 detections.
    tx, ty, tw, th, to, c0, c1 = DARKNET_BIAS[0]
    bw, bh = math.exp(tw) * 16 / 64 * 256, math.exp(th) * 24 / 64 * 128
    score = sigmoid(to) * sigmoid(c1)
    expected = []
    for row in (0, 1):
        for col in (0, 1):
            cx, cy = (col + sigmoid(tx)) / 2 * 256, (row + sigmoid(ty)) / 2 * 128
            expected.append((cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2))
    assert len(dets) == 4 and all(d.category == "bowl" for d in dets)
    assert all(d.score == pytest.approx(score, abs=1e-5) for d in dets)
    got = sorted(d.bbox_xyxy for d in dets)
    for g, e in zip(got, sorted(expected)):
        assert g == pytest.approx(e, abs=1e-3)


def test_darknet_errors_name_the_file(tmp_path):
    cfg_path, weights = write_darknet(tmp_path)
    with pytest.raises(DetectionError, match="needs detector.config_path"):
        DarknetDetector(DetectorConfig(backend="darknet", model_path=weights))
    with pytest.raises(DetectionError, match="cfg file not found"):
        DarknetDetector(
            DetectorConfig(backend="darknet", model_path=weights, config_path=tmp_path / "x.cfg")
        )
    nonet = tmp_path / "noname.cfg"
    nonet.write_text("[net]\nchannels=3\n")
    with pytest.raises(DetectionError, match="no 'width'"):
        DarknetDetector(DetectorConfig(backend="darknet", model_path=weights, config_path=nonet))
    short = tmp_path / "short.weights"
    short.write_bytes(weights.read_bytes()[:40])
    with pytest.raises(DetectionError, match="truncated or do not fit"):
        DarknetDetector(DetectorConfig(backend="darknet", model_path=short, config_path=cfg_path))


BRANCHY_CFG = """[net]
width=64
height=64
channels=3

[convolutional]
batch_normalize=1
filters=8
size=3
stride=1
pad=1
activation=leaky

[maxpool]
size=2
stride=2

[convolutional]
batch_normalize=1
filters=16
size=3
stride=1
pad=1
activation=mish

[convolutional]
filters=16
size=1
stride=1
pad=1
groups=2
activation=leaky

[shortcut]
from=-2
activation=linear

[route]
layers=-1,2

[convolutional]
batch_normalize=1
filters=8
size=1
stride=2
pad=1
activation=leaky

[upsample]
stride=2

[route]
layers = -1, 3

[convolutional]
size=1
stride=1
pad=1
filters=14
activation=linear

[yolo]
mask=0,1
anchors=16,24, 40,20
classes=2
num=2
"""


def test_darknet_weight_count_matches_what_cv2_loads(tmp_path):
    """Channels through route (relative and absolute), shortcut, maxpool, upsample, groups and
    batch norm: the count equals the tensors cv2.dnn builds, and a file that holds them runs."""
    from visgrasp.detect.yolo import darknet_weight_count

    cfg_path = tmp_path / "branchy.cfg"
    cfg_path.write_text(BRANCHY_CFG)
    n = darknet_weight_count(cfg_path)
    weights = tmp_path / "branchy.weights"
    with open(weights, "wb") as fh:
        np.array([0, 2, 0], np.int32).tofile(fh)
        np.array([0], np.int64).tofile(fh)
        np.random.default_rng(0).normal(0, 0.1, n).astype(np.float32).tofile(fh)
    net = cv2.dnn.readNetFromDarknet(str(cfg_path), str(weights))
    loaded = 0
    for name in net.getLayerNames():
        layer = net.getLayer(name)
        if layer.type == "Convolution":
            loaded += layer.blobs[0].size + layer.blobs[0].shape[0]  # kernels + biases
        elif layer.type == "BatchNorm":
            loaded += (
                3 * layer.blobs[0].size
            )  # scale, mean, variance (the bias went to the conv count)
    assert n == loaded
    det = DarknetDetector(
        DetectorConfig(
            backend="darknet", model_path=weights, config_path=cfg_path, labels=["cup", "bowl"]
        )
    )
    assert isinstance(det.detect(np.zeros((64, 64, 3), np.uint8)), list)


def test_opencv_dnn_detector_reads_the_same_darknet_model(tmp_path):
    cfg_path, weights = write_darknet(tmp_path)
    common = dict(
        model_path=weights, config_path=cfg_path, labels=["cup", "bowl"], score_threshold=0.5
    )
    old = OpenCvDnnDetector(DetectorConfig(backend="opencv-dnn", input_size=(64, 64), **common))
    new = DarknetDetector(DetectorConfig(backend="darknet", **common))
    img = np.zeros((128, 256, 3), np.uint8)
    a, b = old.detect(img), new.detect(img)
    assert len(a) == len(b) == 4 and [d.category for d in a] == [d.category for d in b]
    for x, y in zip(sorted(d.bbox_xyxy for d in a), sorted(d.bbox_xyxy for d in b)):
        assert x == pytest.approx(y, abs=1e-4)


def test_missing_onnxruntime_names_the_extra(v8_onnx, monkeypatch):
    import sys

    from visgrasp.errors import MissingDependencyError

    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # as if not installed
    with pytest.raises(MissingDependencyError, match=r"visgrasp\[onnx\]"):
        YoloOnnxDetector(yolo_cfg(v8_onnx, runtime="onnxruntime"))


def test_the_config_examples_of_docs_detectors_md_validate():
    import re
    import tomllib
    from pathlib import Path

    from visgrasp.config import PipelineConfig

    doc = Path(__file__).resolve().parents[2] / "docs" / "detectors.md"
    blocks = re.findall(r"```toml\n(.*?)```", doc.read_text(encoding="utf-8"), flags=re.S)
    configs = [b for b in blocks if b.lstrip().startswith("[detector]")]
    assert len(configs) >= 4
    for b in configs:
        cfg = PipelineConfig.from_dict(tomllib.loads(b), origin="docs/detectors.md")
        assert cfg.detector.backend in ("yolo-onnx", "darknet", "torchvision")
    manifests = [b for b in blocks if "[[weights]]" in b]
    assert manifests and all("sha256" in b and "how_to_get" in b for b in manifests)
