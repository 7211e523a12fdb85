"""Transfer learning of the material classifier on an ImageFolder tree (paper Sec. 5).
The frozen backbone runs once per augmented view (cached); each epoch runs only the trained tail."""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DatasetError, MaterialError, require

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".webp")
SPLITS = ("train", "val", "test")


@dataclass
class TrainConfig:
    """Options of ``visgrasp train material``; the shipped weights' exact commands: weights/README.md."""

    backbone: str = "efficientnet_lite0"
    input_size: int | None = None  # None: the backbone's default (Lite0 256, ResNet-50 362)
    train_stages: int = 1  # trailing backbone stages trained; 0 = linear head only; -1 = all
    init: str = "imagenet"  # "imagenet" | "none" | path of a previous material checkpoint
    imagenet_weights: str | None = None  # a torchvision resnet50 state dict for ResNet-50
    classes: list[str] | None = None  # default: sorted folder names
    epochs: int = 60
    patience: int = 10  # early stop after this many epochs without val-loss improvement
    batch_size: int = 32
    lr: float = 1e-3  # linear head
    lr_backbone: float = 3e-4  # trained backbone stages
    weight_decay: float = 1e-4
    label_smoothing: float = 0.0  # training targets (1 - e) one-hot + e / K; val NLL is unsmoothed
    mixup: float = 0.0  # Beta(a, a) mixup of cached features and targets per batch; 0 = off
    epoch_views: int | None = None  # views drawn per epoch (None: as many as cached)
    views: int = 2  # augmented views cached per training image
    max_views: int = 2  # scarce classes get up to this many views per image (balances the cache)
    class_views: dict[str, int] = field(default_factory=dict)  # views per image of named classes
    glare: float = 0.2  # probability of a specular highlight per augmented view
    freeze_bn: bool = False  # keep the BN statistics of trained stages (only their affine learns)
    average_with: list[str] = field(default_factory=list)  # checkpoints whose tails are averaged in
    synthetic: list[str] = field(default_factory=list)  # material_set folders (train/ val/ [test/])
    synthetic_views: int = 1  # augmented views per synthetic training image
    real_share: float = (
        0.5  # within a class, sampling share of DATA_DIR images when both kinds exist
    )
    balanced: bool = True  # sample training views so that every class weighs the same
    cache_stages: int = (
        0  # trailing stages run per epoch (frozen ones too): runs then share a cache
    )
    cache_dir: str | None = (
        None  # reuse frozen-trunk features across runs (keyed by data + options)
    )
    skip_test: bool = False  # do not encode the test split (benchmarks/material.py measures it)
    val_fraction: float = 0.15  # used only when DATA_DIR has no val/ folder
    test_fraction: float = 0.2  # used only when DATA_DIR has no split folders at all
    seed: int = 0
    half: bool = True  # store floating tensors as float16
    threads: int | None = None
    data_description: str = ""
    calibration: str = "temperature"  # or "vector", or "auto": lower cross-validated val NLL
    progress: bool = True
    encode_parts: tuple[str, ...] | None = None  # only fill the cache of these parts, then return
    max_steps: int | None = None  # stop after this many optimiser steps (tests, smoke runs)
    log: list = field(default_factory=list)


# ---------------------------------------------------------------------------------- data
def discover(
    data_dir: str | Path, cfg: TrainConfig
) -> tuple[list[str], dict[str, list[tuple[Path, int]]]]:
    """Classes and (path, class index) lists per split from an ImageFolder tree.

    Layouts: ``DIR/{train,val,test}/CLASS/*.png`` (given splits; missing val/ is cut from train),
    or ``DIR/CLASS/*.jpg`` (the deterministic split of :func:`realdata.grouped_split`: per class
    and file-name source, grouped so that photos of one object stay together).
    """
    from .realdata import check_folder, grouped_split

    root = check_folder(data_dir)
    given = {s: root / s for s in SPLITS if (root / s).is_dir()}
    if given and "train" not in given:
        raise DatasetError(f"{root} has {sorted(given)} folders but no train/ folder")

    def scan(folder: Path) -> dict[str, list[Path]]:
        out = {}
        for d in sorted(p for p in folder.iterdir() if p.is_dir()):
            files = sorted(f for f in d.rglob("*") if f.suffix.lower() in IMAGE_SUFFIXES)
            if files:
                out[d.name] = files
        return out

    trees = {s: scan(p) for s, p in given.items()} if given else {"all": scan(root)}
    names = sorted(set().union(*[set(t) for t in trees.values()]))
    classes = list(cfg.classes) if cfg.classes else names
    if len(classes) < 2:
        raise DatasetError(f"{root}: need at least 2 class folders with images, found {names}")
    first = trees.get("train", trees.get("all"))
    absent = [c for c in classes if c not in first]
    if absent:
        raise DatasetError(
            f"{root}: no training images for classes {absent} (folders found: {names})"
        )
    rng = np.random.default_rng(cfg.seed)
    splits: dict[str, list[tuple[Path, int]]] = {s: [] for s in SPLITS}
    for ci, c in enumerate(classes):
        if given:
            for s in given:
                splits[s] += [(f, ci) for f in trees[s].get(c, [])]
            if "val" not in given:
                files = [f for f, y in splits["train"] if y == ci]
                n_val = max(1, int(round(len(files) * cfg.val_fraction)))
                pick = set(rng.permutation(len(files))[:n_val].tolist())
                splits["val"] += [(files[i], ci) for i in sorted(pick)]
                splits["train"] = [
                    (f, y)
                    for f, y in splits["train"]
                    if not (y == ci and f in {files[i] for i in pick})
                ]
        else:
            parts = grouped_split(trees["all"][c], cfg.val_fraction, cfg.test_fraction)
            for s in SPLITS:
                splits[s] += [(f, ci) for f in parts[s]]
    if not splits["train"] or not splits["val"]:
        raise DatasetError(f"{root}: the train and val splits must both hold images")
    return classes, splits


def read_bgr(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DatasetError(f"cannot read image {path}")
    return img


AUGMENT_VERSION = 2
"""Bumped whenever :func:`augment` changes, so that cached features are not reused across versions."""


def whole_view(img: np.ndarray, crop_size: int = 362) -> np.ndarray:
    """What the run-time crop policy cuts from a photo whose box is the whole image: the centre
    square (side min(H, W), at most ``crop_size``). Validation and test images are seen this way."""
    from .crop import crop_box

    h, w = img.shape[:2]
    x0, y0, x1, y1 = crop_box((h, w), (0, 0, w, h), crop_size)
    return img[y0:y1, x0:x1]


def _rotate_inside(img: np.ndarray, angle_deg: float) -> np.ndarray:
    """Rotate about the centre and keep the largest axis-aligned rectangle with no empty corners."""
    import cv2

    h, w = img.shape[:2]
    a = math.radians(abs(angle_deg) % 180)
    if a > math.pi / 2:
        a = math.pi - a
    sin, cos = math.sin(a), math.cos(a)
    # largest inscribed rectangle of a w x h rectangle rotated by a
    side_long, side_short = max(w, h), min(w, h)
    if side_short <= 2 * sin * cos * side_long or abs(sin - cos) < 1e-10:
        x = 0.5 * side_short
        wr, hr = (x / sin, x / cos) if w >= h else (x / cos, x / sin)
    else:
        cos2 = cos * cos - sin * sin
        wr, hr = (w * cos - h * sin) / cos2, (h * cos - w * sin) / cos2
    m = cv2.getRotationMatrix2D((w / 2.0, h / 2.0), angle_deg, 1.0)
    rot = cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    wr, hr = int(max(8, min(w, wr))), int(max(8, min(h, hr)))
    x0, y0 = (w - wr) // 2, (h - hr) // 2
    return rot[y0 : y0 + hr, x0 : x0 + wr]


def _glare(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Add a soft specular highlight (an elongated bright ellipse), as lamps leave on glossy objects."""
    import cv2

    h, w = x.shape[:2]
    m = np.zeros((h, w), np.float32)
    c = (int(rng.uniform(0.1, 0.9) * w), int(rng.uniform(0.1, 0.9) * h))
    axes = (max(2, int(rng.uniform(0.03, 0.2) * w)), max(2, int(rng.uniform(0.01, 0.08) * h)))
    cv2.ellipse(m, c, axes, float(rng.uniform(0, 180)), 0, 360, 1.0, -1)
    k = int(2 * round(rng.uniform(0.01, 0.05) * max(h, w)) + 1)
    m = cv2.GaussianBlur(m, (k, k), 0)
    return x + (255.0 - x) * (m * rng.uniform(0.4, 0.95))[:, :, None]


def augment(img: np.ndarray, rng: np.random.Generator, glare: float = 0.2) -> np.ndarray:
    """Material-preserving augmentation of one BGR uint8 image, as real views of a surface vary.

    Geometry: random resized crop (20-100% of the area, aspect 3:4-4:3, i.e. distance and framing),
    any in-plane rotation (tilted head or hand), flips, a resolution drop (far objects). Photometry:
    white balance (per-channel gains), brightness/contrast/gamma/saturation, noise, Gaussian or
    motion blur, glare (probability ``glare``), JPEG. No hue rotation: colour is evidence of the
    material.
    """
    import cv2

    h, w = img.shape[:2]
    if rng.random() < 0.4:
        img = _rotate_inside(img, float(rng.uniform(-180, 180)))
        h, w = img.shape[:2]
    for _ in range(10):
        area = rng.uniform(0.2, 1.0) * h * w
        ar = math.exp(rng.uniform(math.log(0.75), math.log(4 / 3)))
        cw, ch = int(round(math.sqrt(area * ar))), int(round(math.sqrt(area / ar)))
        if 8 <= cw <= w and 8 <= ch <= h:
            x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
            img = img[y0 : y0 + ch, x0 : x0 + cw]
            break
    if rng.random() < 0.5:
        img = img[:, ::-1]
    if rng.random() < 0.2:
        img = img[::-1]
    if rng.random() < 0.25:
        img = np.rot90(img, int(rng.integers(1, 4)))
    img = np.ascontiguousarray(img)
    if rng.random() < 0.25 and min(img.shape[:2]) >= 32:  # seen from further away
        f = rng.uniform(0.3, 0.7)
        hh, ww = img.shape[:2]
        small = cv2.resize(
            img, (max(8, int(ww * f)), max(8, int(hh * f))), interpolation=cv2.INTER_AREA
        )
        img = cv2.resize(small, (ww, hh), interpolation=cv2.INTER_LINEAR)
    x = img.astype(np.float32)
    x = x * rng.uniform(0.85, 1.15, 3)[None, None, :]  # white balance
    x = (x - x.mean()) * rng.uniform(0.7, 1.3) + x.mean() * rng.uniform(0.65, 1.35)
    x = np.clip(x, 0, 255)
    x = 255.0 * (x / 255.0) ** rng.uniform(0.75, 1.3)
    grey = x.mean(axis=2, keepdims=True)
    x = grey + (x - grey) * rng.uniform(0.6, 1.35)
    if rng.random() < glare:
        x = _glare(x, rng)
    if rng.random() < 0.3:
        x = x + rng.normal(0, rng.uniform(1, 8), x.shape)
    x = np.clip(x, 0, 255).astype(np.uint8)
    r = rng.random()
    if r < 0.15:
        k = int(rng.choice([3, 5, 7]))
        x = cv2.GaussianBlur(x, (k, k), 0)
    elif r < 0.25:  # motion blur along a random direction (head movement)
        k = int(rng.choice([5, 7, 9]))
        kern = np.zeros((k, k), np.float32)
        kern[k // 2, :] = 1.0 / k
        kern = cv2.warpAffine(
            kern,
            cv2.getRotationMatrix2D((k / 2 - 0.5, k / 2 - 0.5), float(rng.uniform(0, 180)), 1.0),
            (k, k),
        )
        x = cv2.filter2D(x, -1, kern / max(kern.sum(), 1e-6))
    if rng.random() < 0.4:
        ok, enc = cv2.imencode(".jpg", x, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(30, 95))])
        if ok:
            x = cv2.imdecode(enc, cv2.IMREAD_COLOR)
    return x


# ---------------------------------------------------------------------------------- metrics
def confusion(y_true: np.ndarray, y_pred: np.ndarray, k: int) -> np.ndarray:
    m = np.zeros((k, k), dtype=np.int64)
    np.add.at(m, (y_true, y_pred), 1)
    return m


def metrics(probs: np.ndarray, y: np.ndarray, classes: list[str]) -> dict:
    """Accuracy, mean per-class accuracy (mean recall), per-class precision/recall, NLL, ECE
    (15 equal-width confidence bins) and the confusion matrix."""
    k = len(classes)
    pred = probs.argmax(1)
    cm = confusion(y, pred, k)
    out = {
        "n": int(len(y)),
        "accuracy": float((pred == y).mean()) if len(y) else float("nan"),
        "nll": float(-np.log(np.clip(probs[np.arange(len(y)), y], 1e-12, 1)).mean())
        if len(y)
        else float("nan"),
        "per_class": {},
        "confusion": cm.tolist(),
    }
    for i, c in enumerate(classes):
        tp = cm[i, i]
        out["per_class"][c] = {
            "precision": float(tp / cm[:, i].sum()) if cm[:, i].sum() else float("nan"),
            "recall": float(tp / cm[i].sum()) if cm[i].sum() else float("nan"),
            "n": int(cm[i].sum()),
        }
    recalls = [v["recall"] for v in out["per_class"].values() if v["n"]]
    out["mean_class_accuracy"] = float(np.mean(recalls)) if recalls else float("nan")
    conf = probs.max(1)
    bins = np.linspace(0, 1, 16)
    ece = 0.0
    for lo, hi in zip(bins[:-1], bins[1:]):
        sel = (conf > lo) & (conf <= hi)
        if sel.any():
            ece += sel.mean() * abs((pred[sel] == y[sel]).mean() - conf[sel].mean())
    out["ece"] = float(ece)
    return out


def fit_temperature(logits: np.ndarray, y: np.ndarray) -> float:
    """Temperature T > 0 minimising the NLL of softmax(logits / T) on the validation split."""

    def nll(t: float) -> float:
        z = logits / t
        z = z - z.max(1, keepdims=True)
        lse = np.log(np.exp(z).sum(1))
        return float((lse - z[np.arange(len(y)), y]).mean())

    grid = np.exp(np.linspace(math.log(0.05), math.log(20.0), 400))
    losses = [nll(t) for t in grid]
    return float(grid[int(np.argmin(losses))])


def softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(1, keepdims=True)


def _nll(z: np.ndarray, y: np.ndarray) -> float:
    return float(-np.log(np.clip(softmax(z)[np.arange(len(y)), y], 1e-12, 1)).mean())


def fit_vector_scaling(
    logits: np.ndarray, y: np.ndarray, steps: int = 2000, l2: float = 1e-3
) -> tuple[np.ndarray, np.ndarray]:
    """Per-class scale ``w`` and bias ``b`` minimising the NLL of softmax(logits * w + b) on the
    validation split (Guo et al.'s vector scaling), started from the fitted temperature.

    A small L2 pull towards (1/T, 0) keeps a class with few validation images from running away.
    Full-batch gradient descent with Adam steps: K scales and K biases, a few hundred rows.
    """
    z = np.asarray(logits, np.float64)
    y = np.asarray(y)
    n, k = z.shape
    t = fit_temperature(z, y)
    w0 = np.full(k, 1.0 / t)
    w, b = w0.copy(), np.zeros(k)
    onehot = np.eye(k)[y]
    m = np.zeros(2 * k)
    v = np.zeros(2 * k)
    lr, b1, b2 = 0.01, 0.9, 0.999
    for i in range(1, steps + 1):
        p = softmax(z * w + b)
        g = (p - onehot) / n  # d NLL / d logits'
        grad = np.concatenate([(g * z).sum(0) + 2 * l2 * (w - w0), g.sum(0) + 2 * l2 * b])
        m = b1 * m + (1 - b1) * grad
        v = b2 * v + (1 - b2) * grad * grad
        step = lr * (m / (1 - b1**i)) / (np.sqrt(v / (1 - b2**i)) + 1e-12)
        w, b = w - step[:k], b - step[k:]
    return w, b


def choose_calibration(logits: np.ndarray, y: np.ndarray, folds: int = 2) -> dict:
    """Held-out NLL and ECE of temperature and vector scaling by ``folds``-fold cross-validation
    on the validation split (each fold fitted on the others, rows dealt per class in order), so
    that the choice between them is not made on the rows they were fitted on."""
    z, y = np.asarray(logits, np.float64), np.asarray(y)
    fold = np.zeros(len(y), np.int64)
    for c in np.unique(y):
        idx = np.flatnonzero(y == c)
        fold[idx] = np.arange(len(idx)) % folds
    out: dict = {}
    for name in ("temperature", "vector"):
        zc = np.zeros_like(z)
        for f in range(folds):
            fit, held = fold != f, fold == f
            if name == "temperature":
                zc[held] = z[held] / fit_temperature(z[fit], y[fit])
            else:
                w, b = fit_vector_scaling(z[fit], y[fit])
                zc[held] = z[held] * w + b
        p = softmax(zc)
        pred = p.argmax(1)
        recalls = [float((pred[y == c] == c).mean()) for c in np.unique(y)]
        bins = np.linspace(0, 1, 16)
        conf, ece = p.max(1), 0.0
        for lo, hi in zip(bins[:-1], bins[1:]):
            sel = (conf > lo) & (conf <= hi)
            if sel.any():
                ece += sel.mean() * abs((pred[sel] == y[sel]).mean() - conf[sel].mean())
        out[name] = {
            "cv_nll": _nll(zc, y),
            "cv_ece": float(ece),
            "cv_mean_class_accuracy": float(np.mean(recalls)),
        }
    out["choice"] = min(("temperature", "vector"), key=lambda n: out[n]["cv_nll"])
    return out


def confusion_png(cm: np.ndarray, classes: list[str], path: Path, title: str = "") -> None:
    """Draw a row-normalised confusion matrix (rows true, columns predicted) with counts, via OpenCV."""
    import cv2

    k = len(classes)
    cell, left, top = 64, 110, 60
    img = np.full((top + cell * k + 40, left + cell * k + 20, 3), 255, np.uint8)
    rows = cm / np.maximum(cm.sum(1, keepdims=True), 1)
    for i in range(k):
        for j in range(k):
            v = rows[i, j]
            colour = tuple(int(255 - v * c) for c in (40, 200, 255))
            x0, y0 = left + j * cell, top + i * cell
            cv2.rectangle(img, (x0, y0), (x0 + cell, y0 + cell), colour, -1)
            cv2.rectangle(img, (x0, y0), (x0 + cell, y0 + cell), (120, 120, 120), 1)
            txt = str(int(cm[i, j]))
            cv2.putText(
                img,
                txt,
                (x0 + 8, y0 + cell // 2 + 5),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.5,
                (0, 0, 0) if v < 0.6 else (255, 255, 255),
                1,
                cv2.LINE_AA,
            )
        cv2.putText(
            img,
            classes[i][:12],
            (4, top + i * cell + cell // 2 + 5),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
        cv2.putText(
            img,
            classes[i][:8],
            (left + i * cell + 2, top - 8),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    cv2.putText(
        img,
        (title or "confusion (rows: true, cols: predicted)")[:60],
        (4, 20),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (0, 0, 0),
        1,
        cv2.LINE_AA,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise MaterialError(f"cannot write confusion matrix image {path}")


# ---------------------------------------------------------------------------------- training
def _say(cfg: TrainConfig, msg: str) -> None:
    cfg.log.append(msg)
    if cfg.progress:
        print(msg, file=sys.stderr, flush=True)


def _bar(iterable, cfg: TrainConfig, total: int, desc: str):
    if not cfg.progress:
        return iterable
    try:
        from tqdm import tqdm
    except ImportError:
        return iterable
    return tqdm(iterable, total=total, desc=desc, leave=False, file=sys.stderr)


def _initial_net(cfg: TrainConfig, classes: list[str], size: int):
    """Network with its starting weights, plus (base name, base sha, prefix-is-base) for overlays."""
    from .. import weights as W
    from . import backbones as B
    from . import checkpoint as ckpt
    from .classifier import build_net

    net = B.build(cfg.backbone, len(classes), size)
    n_blocks = len(net.stages) - 2
    if cfg.init == "none":
        return net, "", "", -1
    if cfg.init == "imagenet":
        state = B.imagenet_state(cfg.backbone, n_blocks, cfg.imagenet_weights)
        B.load_backbone_state(net, state, f"ImageNet weights of {cfg.backbone}")
        bases = {
            "efficientnet_lite0": W.EFFICIENTNET_LITE0_IMAGENET,
            "mobilenet_v2": W.MOBILENETV2_IMAGENET,
        }
        if cfg.backbone in bases and not cfg.imagenet_weights:
            rec = bases[cfg.backbone]
            return net, rec.name, rec.sha256, 0
        return net, "", "", -1
    # a previous material checkpoint: the paper's ImageNet -> MINC -> close-view chain
    state, meta = ckpt.load(cfg.init)
    if meta.backbone != cfg.backbone:
        raise MaterialError(
            f"--init checkpoint {cfg.init} is a '{meta.backbone}' network, not '{cfg.backbone}'"
        )
    if meta.input_size != size:
        meta.input_size = size  # weights are size-agnostic; only Lite0's static padding is rebuilt
    prev = build_net(state, meta, cfg.init)
    stages = {k: v for k, v in prev.state_dict().items() if k.startswith("stages.")}
    B.load_backbone_state(net, stages, f"checkpoint {cfg.init}")
    if meta.classes == classes:
        net.fc.load_state_dict(prev.fc.state_dict())
    return net, meta.base, meta.base_sha256, meta.trained_stages if meta.base else -1


def _synthetic_splits(
    folder: str | Path, classes: list[str], cfg: TrainConfig
) -> dict[str, list[tuple[Path, int]]]:
    """train/val lists of a synthetic material set (``sim.material_set`` layout); its test split
    is left to the benchmarks. Classes the set lacks are allowed; folders of other classes not."""
    from .realdata import check_folder

    root = check_folder(folder)
    if not (root / "train").is_dir():
        raise DatasetError(
            f"synthetic set {root} has no train/ folder (make one with "
            "python -m visgrasp.sim.material_set)"
        )
    out: dict[str, list[tuple[Path, int]]] = {"train": [], "val": []}
    for s in out:
        d = root / s
        if not d.is_dir():
            continue
        for cdir in sorted(p for p in d.iterdir() if p.is_dir()):
            if cdir.name not in classes:
                raise DatasetError(
                    f"synthetic set {root}: class folder '{cdir.name}' is not one of {classes}"
                )
            ci = classes.index(cdir.name)
            out[s] += [
                (f, ci) for f in sorted(cdir.rglob("*")) if f.suffix.lower() in IMAGE_SUFFIXES
            ]
    if not out["train"]:
        raise DatasetError(f"synthetic set {root}: no images under train/")
    return out


def _views_per_class(
    items: list[tuple[Path, int]], k: int, views: int, max_views: int
) -> list[int]:
    """Augmented views per image of each class: scarce classes get more, up to ``max_views``, so
    that each class has about as many cached views as the median class."""
    counts = np.bincount([y for _, y in items], minlength=k)
    present = counts[counts > 0]
    median = float(np.median(present)) if len(present) else 0.0
    out = []
    for n in counts:
        v = views if n == 0 else int(math.ceil(views * median / n))
        out.append(int(min(max(views, max_views), max(views, v))))
    return out


def sample_weights(y: np.ndarray, real: np.ndarray, k: int, real_share: float) -> np.ndarray:
    """Per-view sampling probabilities: every class the same mass; inside a class, DATA_DIR views
    (``real``) share ``real_share`` of it when synthetic views of that class exist too."""
    w = np.zeros(len(y), np.float64)
    present = [c for c in range(k) if (y == c).any()]
    for c in present:
        sel = y == c
        r, s = sel & real, sel & ~real
        if r.any() and s.any():
            w[r] = real_share / r.sum()
            w[s] = (1 - real_share) / s.sum()
        else:
            w[sel] = 1.0 / sel.sum()
    return w / w.sum()


def balanced_nll(logits: np.ndarray, y: np.ndarray) -> float:
    """Mean over the classes present of each class's mean NLL (so a scarce class counts fully)."""
    p = softmax(logits)
    nll = -np.log(np.clip(p[np.arange(len(y)), y], 1e-12, 1))
    return float(np.mean([nll[y == c].mean() for c in np.unique(y)]))


def _cache_key(parts: dict) -> str:
    import hashlib

    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:20]


def average_tails(net, paths: list[str], split: int, backbone: str, classes: list[str], size: int):
    """Uniform weight average ("model soup", Wortsman et al. 2022) of ``net``'s trained tail
    (stages ``split:`` and the linear head, BN statistics included) with the same tensors of the
    checkpoints ``paths``, in place; returns [(path, sha256)].

    Averaging weights only makes sense between fine-tunes of the same starting network: each
    checkpoint must have the same backbone, classes and input size, and its frozen prefix (stages
    ``:split``) must equal ``net``'s (to float16 rounding), else MaterialError names the
    difference. The run time is unchanged: the result is one network.
    """
    from .. import weights as W
    from . import checkpoint as ckpt
    from .classifier import build_net

    torch = require("torch", "material", "averaging material checkpoints")
    own = net.state_dict()
    tail = tuple(f"stages.{i}." for i in range(split, len(net.stages))) + ("fc.",)
    sums = {
        k: v.detach().double().clone()
        for k, v in own.items()
        if k.startswith(tail) and v.is_floating_point()
    }
    done = []
    for path in paths:
        state, meta = ckpt.load(path)
        if meta.backbone != backbone or list(meta.classes) != list(classes):
            raise MaterialError(
                f"cannot average with {path}: it is a '{meta.backbone}' network for classes "
                f"{list(meta.classes)}, this run trains '{backbone}' for {list(classes)}"
            )
        if int(meta.input_size) != int(size):
            raise MaterialError(
                f"cannot average with {path}: input size {meta.input_size} px, this run {size} px"
            )
        other = build_net(state, meta, str(path)).state_dict()
        for k, v in own.items():
            if k.startswith(tail) or not v.is_floating_point():
                continue
            if not torch.allclose(other[k].float(), v.float(), rtol=2e-3, atol=1e-4):
                raise MaterialError(
                    f"cannot average with {path}: its frozen tensor '{k}' differs from this run's "
                    "(it was trained deeper or from other starting weights; average only fine-tunes "
                    "of the same trained stages from the same start)"
                )
        for k in sums:
            sums[k] += other[k].double()
        done.append((str(path), W.sha256_of(path)))
    n = len(done) + 1
    net.load_state_dict({**own, **{k: (v / n).to(own[k].dtype) for k, v in sums.items()}})
    return done


def train(data_dir: str | Path, out: str | Path, cfg: TrainConfig | None = None) -> dict:
    """Train, calibrate, evaluate and save a material checkpoint; returns the metrics dict.

    DATA_DIR is the primary data (real photos): its val split chooses the epoch and calibrates the
    temperature, its test split is reported. ``cfg.synthetic`` folders add their train split to
    training and their val split to a reported secondary validation. Writes ``out`` (checkpoint),
    ``out`` with suffix ``.confusion.png`` and ``.metrics.json`` (history, metrics and the split).
    """
    cfg = cfg or TrainConfig()
    torch = require("torch", "material", "training the material classifier")
    from . import backbones as B
    from . import checkpoint as ckpt
    from .classifier import MaterialClassifier
    from .realdata import source_of

    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    if not 0.0 <= cfg.real_share <= 1.0:
        raise MaterialError(f"real_share must be in [0, 1], got {cfg.real_share}")
    if cfg.calibration not in ("temperature", "vector", "auto"):
        raise MaterialError(
            f"calibration must be 'temperature', 'vector' or 'auto', got '{cfg.calibration}'"
        )
    torch.manual_seed(cfg.seed)
    t_start = time.perf_counter()
    classes, splits = discover(data_dir, cfg)
    synth = {"train": [], "val": []}
    for folder in cfg.synthetic:
        part = _synthetic_splits(folder, classes, cfg)
        for s in synth:
            synth[s] += part[s]
    size = int(cfg.input_size or B.DEFAULT_INPUT.get(cfg.backbone, 224))
    mean, std = B.DEFAULT_NORM[cfg.backbone]
    net, base, base_sha, base_trained = _initial_net(cfg, classes, size)
    n_stages = len(net.stages)
    trained = n_stages if cfg.train_stages < 0 else min(int(cfg.train_stages), n_stages)
    split = n_stages - trained
    boundary = max(0, n_stages - max(trained, int(cfg.cache_stages)))
    k = len(classes)
    _say(
        cfg,
        f"classes {classes}; images train {len(splits['train'])}, val {len(splits['val'])}, "
        f"test {len(splits['test'])}; synthetic train {len(synth['train'])}, val {len(synth['val'])}; "
        f"backbone {cfg.backbone} @ {size}px, training the last {trained} of {n_stages} stages + head",
    )
    for i, stage in enumerate(net.stages):
        for p in stage.parameters():
            p.requires_grad_(i >= split)

    meta = ckpt.CheckpointMeta(
        backbone=cfg.backbone, classes=classes, input_size=size, mean=list(mean), std=list(std)
    )
    clf = MaterialClassifier(net, meta)  # reuse the inference preprocessing exactly

    def _prefix(x):
        for stage in net.stages[:boundary]:
            x = stage(x)
        if boundary == n_stages:
            x = x.mean(dim=(2, 3), keepdim=True)  # head only: cache the pooled vector
        return x.half()

    def encode(items, views: list[int] | int, desc: str, aug: bool, rng: np.random.Generator):
        """Frozen-trunk features of every (image, view); ``views`` per item or per class."""
        feats, ys = [], []
        net.eval()
        per = [views if isinstance(views, int) else views[y] for _, y in items]
        work = [
            (f, y) for v in range(max(per, default=0)) for (f, y), n in zip(items, per) if v < n
        ]
        batch, by = [], []
        with torch.inference_mode():
            for f, y in _bar(work, cfg, len(work), desc):
                img = read_bgr(f)
                img = augment(img, rng, cfg.glare) if aug else whole_view(img)
                batch.append(clf.preprocess(img))
                by.append(y)
                if len(batch) == 16:
                    feats.append(_prefix(torch.cat(batch)))
                    ys += by
                    batch, by = [], []
            if batch:
                feats.append(_prefix(torch.cat(batch)))
                ys += by
        if not feats:
            return None, None
        return torch.cat(feats), torch.tensor(ys, dtype=torch.long)

    real_views = _views_per_class(splits["train"], k, max(1, cfg.views), cfg.max_views)
    for name, n_views in cfg.class_views.items():
        if name not in classes:
            raise MaterialError(f"class_views names '{name}', not one of the classes {classes}")
        if int(n_views) < 1:
            raise MaterialError(f"class_views['{name}'] must be >= 1, got {n_views}")
        real_views[classes.index(name)] = int(n_views)
    # Each part has its own augmentation stream and cache file (keyed by its files and options),
    # so that runs which change one part (e.g. the synthetic set) reuse the others.
    common = {
        "v": AUGMENT_VERSION,
        "backbone": cfg.backbone,
        "size": size,
        "boundary": boundary,
        "init": cfg.init,
        "seed": cfg.seed,
        "glare": cfg.glare,
        "classes": classes,
    }
    parts = [  # name, items, views, augmented
        ("r", splits["train"], real_views, True),
        ("s", synth["train"], max(1, cfg.synthetic_views), True),
        ("va", splits["val"], 1, False),
        ("sv", synth["val"], 1, False),
    ]
    if not cfg.skip_test:
        parts.append(("te", splits["test"], 1, False))
    t0 = time.perf_counter()
    cached: dict = {}
    for index, (name, items, views, aug) in enumerate(parts):
        if cfg.encode_parts is not None and name not in cfg.encode_parts:
            continue  # another process fills it (cache building in parallel)
        cache_file = None
        if cfg.cache_dir:
            key = _cache_key(
                {
                    **common,
                    "part": name,
                    "views": views,
                    "files": [(str(f), f.stat().st_size, y) for f, y in items],
                }
            )
            cache_file = Path(cfg.cache_dir) / f"features-{name}-{key}.pt"
        if cache_file is not None and cache_file.is_file():
            got = torch.load(cache_file, map_location="cpu", weights_only=True)
            _say(cfg, f"frozen features ({name}) from the cache {cache_file}")
        else:
            desc = {"r": "train", "s": "synthetic", "va": "val", "sv": "synthetic val"}
            rng = np.random.default_rng([cfg.seed, index])
            x, y = encode(items, views, desc.get(name, "test"), aug, rng)
            got = {} if x is None else {"x": x, "y": y}
            if cache_file is not None:
                cache_file.parent.mkdir(parents=True, exist_ok=True)
                part_file = cache_file.with_suffix(".part")
                torch.save(got, part_file)
                part_file.replace(cache_file)  # whole files only, for readers in parallel
        if got:
            cached["x" + name], cached["y" + name] = got["x"], got["y"]
    if cfg.encode_parts is not None:
        return {"encoded": sorted(cached), "seconds": round(time.perf_counter() - t0, 1)}
    parts_x = [cached[n] for n in ("xr", "xs") if n in cached]
    parts_y = [cached[n] for n in ("yr", "ys") if n in cached]
    xtr, ytr = torch.cat(parts_x), torch.cat(parts_y)
    is_real = np.concatenate(
        [np.full(len(cached["yr"]), True)]
        + ([np.full(len(cached["ys"]), False)] if "ys" in cached else [])
    )
    xva, yva = cached["xva"], cached["yva"]
    xte, yte = cached.get("xte"), cached.get("yte")
    xsv, ysv = cached.get("xsv"), cached.get("ysv")
    start = boundary
    if boundary < split:
        # Stages between the cache and the trained tail are frozen: run them once, not per epoch.
        def advance(x):
            if x is None:
                return None
            out = []
            net.eval()
            with torch.inference_mode():
                for i in range(0, len(x), 64):
                    f = x[i : i + 64].float()
                    for stage in net.stages[boundary:split]:
                        f = stage(f)
                    if split == n_stages:
                        f = f.mean(dim=(2, 3), keepdim=True)
                    out.append(f.half())
            return torch.cat(out)

        xtr, xva, xte, xsv = advance(xtr), advance(xva), advance(xte), advance(xsv)
        start = split
    _say(
        cfg,
        f"frozen features {tuple(xtr.shape)} ({int(is_real.sum())} real views, per-class views "
        f"{real_views}) in {time.perf_counter() - t0:.0f} s",
    )

    head_params = list(net.fc.parameters())
    body_params = [p for s in net.stages[split:] for p in s.parameters()]
    groups = [{"params": head_params, "lr": cfg.lr}]
    if body_params:
        groups.append({"params": body_params, "lr": cfg.lr_backbone})
    opt = torch.optim.AdamW(groups, weight_decay=cfg.weight_decay)
    lossf = torch.nn.CrossEntropyLoss()
    train_lossf = torch.nn.CrossEntropyLoss(label_smoothing=float(cfg.label_smoothing))
    beta = torch.distributions.Beta(float(cfg.mixup), float(cfg.mixup)) if cfg.mixup > 0 else None

    def suffix_logits(f):
        f = f.float()
        if start == n_stages:
            return net.head(f)
        return net(f, start=start)

    def evaluate(x, y):
        net.eval()
        with torch.inference_mode():
            z = torch.cat([suffix_logits(x[i : i + 128]) for i in range(0, len(x), 128)])
            return float(lossf(z, y)), z.numpy().astype(np.float64)

    weights = (
        torch.from_numpy(sample_weights(ytr.numpy(), is_real, k, cfg.real_share))
        if cfg.balanced
        else None
    )
    gen = torch.Generator().manual_seed(cfg.seed)
    n_draw = min(len(xtr), int(cfg.epoch_views)) if cfg.epoch_views else len(xtr)
    best = (float("inf"), None, -1)
    history, steps, since = [], 0, 0
    for epoch in range(1, cfg.epochs + 1):
        net.train()
        for s in net.stages[:split]:
            s.eval()
        if cfg.freeze_bn:
            for mod in net.modules():
                if isinstance(mod, torch.nn.modules.batchnorm._BatchNorm):
                    mod.eval()
        if weights is not None:
            perm = torch.multinomial(weights, n_draw, replacement=True, generator=gen)
        else:
            perm = torch.randperm(len(xtr), generator=gen)[:n_draw]
        tot, correct, n = 0.0, 0, 0
        nb = math.ceil(len(perm) / cfg.batch_size)
        for bi in _bar(range(nb), cfg, nb, f"epoch {epoch}"):
            idx = perm[bi * cfg.batch_size : (bi + 1) * cfg.batch_size]
            if beta is None:
                z = suffix_logits(xtr[idx])
                loss = train_lossf(z, ytr[idx])
            else:  # mixup on the cached features: the tail sees blends of two views
                lam = float(beta.sample())
                other = idx[torch.randperm(len(idx), generator=gen)]
                z = suffix_logits(lam * xtr[idx].float() + (1 - lam) * xtr[other].float())
                loss = lam * train_lossf(z, ytr[idx]) + (1 - lam) * train_lossf(z, ytr[other])
            opt.zero_grad()
            loss.backward()
            opt.step()
            steps += 1
            tot += loss.item() * len(idx)
            correct += int((z.argmax(1) == ytr[idx]).sum())
            n += len(idx)
            if cfg.max_steps and steps >= cfg.max_steps:
                break
        _, vz = evaluate(xva, yva)
        vloss = balanced_nll(vz, yva.numpy())
        vm = metrics(softmax(vz), yva.numpy(), classes)
        rec = {
            "epoch": epoch,
            "train_loss": tot / max(n, 1),
            "train_acc": correct / max(n, 1),
            "val_loss": vloss,
            "val_acc": vm["accuracy"],
            "val_mean_class_acc": vm["mean_class_accuracy"],
        }
        if xsv is not None:
            _, sz = evaluate(xsv, ysv)
            rec["synthetic_val_acc"] = float((sz.argmax(1) == ysv.numpy()).mean())
        history.append(rec)
        improved = vloss < best[0] - 1e-6
        if improved:
            best = (vloss, {kk: v.detach().clone() for kk, v in net.state_dict().items()}, epoch)
            since = 0
        else:
            since += 1
        _say(
            cfg,
            f"epoch {epoch:3d}  train loss {rec['train_loss']:.4f} acc {rec['train_acc']:.3f}  "
            f"val loss {vloss:.4f} acc {vm['accuracy']:.3f} mean-class {vm['mean_class_accuracy']:.3f}"
            + (
                f"  synthetic val acc {rec['synthetic_val_acc']:.3f}"
                if "synthetic_val_acc" in rec
                else ""
            )
            + ("  *" if improved else ""),
        )
        if since >= cfg.patience:
            _say(
                cfg,
                f"early stop: no val-loss improvement for {cfg.patience} epochs (best epoch {best[2]})",
            )
            break
        if cfg.max_steps and steps >= cfg.max_steps:
            break
    net.load_state_dict(best[1])
    _, vz = evaluate(xva, yva)
    averaged: dict = {}
    if cfg.average_with:
        before = balanced_nll(vz, yva.numpy())
        pairs = average_tails(net, list(cfg.average_with), split, cfg.backbone, classes, size)
        _, vz = evaluate(xva, yva)
        averaged = {
            "with": [{"path": p, "sha256": h} for p, h in pairs],
            "val_loss_before": before,
            "val_loss_after": balanced_nll(vz, yva.numpy()),
        }
        _say(
            cfg,
            f"averaged the trained tail with {len(pairs)} checkpoint(s): val loss "
            f"{before:.4f} -> {averaged['val_loss_after']:.4f}",
        )
    calib = choose_calibration(vz, yva.numpy())
    method = calib["choice"] if cfg.calibration == "auto" else cfg.calibration
    calib["used"] = method
    if method == "vector":
        # Fold the per-class affine map into the linear head: logits and CAM stay one linear map
        # of the features (Eq. 10 exact), and the run time needs no extra step (temperature 1).
        vw, vb = fit_vector_scaling(vz, yva.numpy())
        with torch.no_grad():
            fw = torch.as_tensor(vw, dtype=net.fc.weight.dtype)
            net.fc.bias.copy_(net.fc.bias * fw + torch.as_tensor(vb, dtype=net.fc.bias.dtype))
            net.fc.weight.mul_(fw[:, None])
        calib["scale"], calib["bias"] = vw.tolist(), vb.tolist()
        _, vz = evaluate(xva, yva)
        temperature = 1.0
    else:
        temperature = fit_temperature(vz, yva.numpy())
    _say(
        cfg,
        "calibration on val (2-fold cross-validated NLL): temperature "
        f"{calib['temperature']['cv_nll']:.4f}, vector scaling {calib['vector']['cv_nll']:.4f}; "
        f"using {method}",
    )
    result = {
        "classes": classes,
        "best_epoch": best[2],
        "epochs_run": len(history),
        "temperature": temperature,
        "calibration": calib,
        "averaged": averaged,
        "history": history,
        "val": metrics(softmax(vz / temperature), yva.numpy(), classes),
        "train_seconds": round(time.perf_counter() - t_start, 1),
        "steps": steps,
        "views_per_class": dict(zip(classes, real_views)),
    }
    if xsv is not None:
        _, sz = evaluate(xsv, ysv)
        result["synthetic_val"] = metrics(softmax(sz / temperature), ysv.numpy(), classes)
    if xte is not None:
        _, tz = evaluate(xte, yte)
        tp = softmax(tz / temperature)
        result["test"] = metrics(tp, yte.numpy(), classes)
        result["test_uncalibrated_ece"] = metrics(softmax(tz), yte.numpy(), classes)["ece"]
        srcs = np.array([source_of(f) for f, _ in splits["test"]])
        result["test_per_source"] = {
            src: {
                "n": int((srcs == src).sum()),
                "accuracy": float((tp[srcs == src].argmax(1) == yte.numpy()[srcs == src]).mean()),
            }
            for src in sorted(set(srcs))
        }
    _say(
        cfg,
        f"temperature {temperature:.3f}; val acc {result['val']['accuracy']:.3f} mean-class "
        f"{result['val']['mean_class_accuracy']:.3f}"
        + (
            f"; test acc {result['test']['accuracy']:.3f} mean-class "
            f"{result['test']['mean_class_accuracy']:.3f}"
            if "test" in result
            else ""
        ),
    )

    # Overlay on the base weights when the frozen prefix is exactly the base's (small file).
    state = net.state_dict()
    overlay = bool(base) and split > 0 and (base_trained <= trained)
    if overlay:
        keep = tuple(f"stages.{i}." for i in range(split, n_stages)) + ("fc.",)
        state = {kk: v for kk, v in state.items() if kk.startswith(keep)}
    out = Path(out)
    summary = {
        kk: result[kk] for kk in ("best_epoch", "epochs_run", "temperature", "train_seconds")
    }
    summary["val_accuracy"] = result["val"]["accuracy"]
    summary["val_mean_class_accuracy"] = result["val"]["mean_class_accuracy"]
    if "test" in result:
        summary["test_accuracy"] = result["test"]["accuracy"]
        summary["test_mean_class_accuracy"] = result["test"]["mean_class_accuracy"]
    desc = cfg.data_description or (
        f"ImageFolder {Path(data_dir).name}: "
        + ", ".join(f"{s} {len(v)}" for s, v in splits.items())
        + "".join(f"; synthetic {Path(f).name}" for f in cfg.synthetic)
    )
    desc += "".join(f"; tail averaged with sha256 {a['sha256']}" for a in averaged.get("with", []))
    meta = ckpt.CheckpointMeta(
        backbone=cfg.backbone,
        classes=classes,
        input_size=size,
        mean=list(mean),
        std=list(std),
        temperature=temperature,
        base=base if overlay else "",
        base_sha256=base_sha if overlay else "",
        trained_stages=trained if trained < n_stages else -1,
        data=desc,
        command=" ".join(sys.argv) if sys.argv and "visgrasp" in sys.argv[0] else "",
        metrics=summary,
    )
    sha = ckpt.save(out, state, meta, half=cfg.half)
    result["sha256"] = sha
    result["checkpoint"] = str(out)
    result["overlay_on"] = base if overlay else ""
    result["split"] = {
        s: [f"{Path(f).parent.name}/{Path(f).name}" for f, _ in v] for s, v in splits.items()
    }
    cm = np.array(result.get("test", result["val"])["confusion"])
    confusion_png(
        cm,
        classes,
        out.with_suffix(".confusion.png"),
        f"{'test' if 'test' in result else 'val'} acc {result.get('test', result['val'])['accuracy']:.3f}",
    )
    out.with_suffix(".metrics.json").write_text(
        json.dumps(
            {**result, "config": {kk: v for kk, v in asdict(cfg).items() if kk != "log"}},
            indent=2,
            default=str,
        )
    )
    _say(cfg, f"wrote {out} (sha256 {sha}), {out.with_suffix('.confusion.png')}")
    return result
