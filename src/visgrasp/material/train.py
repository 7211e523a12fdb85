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
    views: int = 2  # augmented views cached per training image
    val_fraction: float = 0.15  # used only when DATA_DIR has no val/ folder
    test_fraction: float = 0.15  # used only when DATA_DIR has no split folders at all
    seed: int = 0
    half: bool = True  # store floating tensors as float16
    threads: int | None = None
    data_description: str = ""
    progress: bool = True
    max_steps: int | None = None  # stop after this many optimiser steps (tests, smoke runs)
    log: list = field(default_factory=list)


# ---------------------------------------------------------------------------------- data
def discover(data_dir: str | Path, cfg: TrainConfig) -> tuple[list[str], dict[str, list[tuple[Path, int]]]]:
    """Classes and (path, class index) lists per split from an ImageFolder tree.

    Layouts: ``DIR/{train,val,test}/CLASS/*.png`` (given splits; missing val/ is cut from train),
    or ``DIR/CLASS/*.png`` (stratified random split by ``val_fraction``/``test_fraction``).
    """
    root = Path(data_dir)
    if not root.is_dir():
        raise DatasetError(f"training data folder not found: {root}")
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
        raise DatasetError(f"{root}: no training images for classes {absent} (folders found: {names})")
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
                splits["train"] = [(f, y) for f, y in splits["train"] if not (y == ci and f in
                                   {files[i] for i in pick})]
        else:
            files = trees["all"][c]
            order = rng.permutation(len(files))
            n_val = max(1, int(round(len(files) * cfg.val_fraction)))
            n_test = int(round(len(files) * cfg.test_fraction))
            splits["val"] += [(files[i], ci) for i in order[:n_val]]
            splits["test"] += [(files[i], ci) for i in order[n_val:n_val + n_test]]
            splits["train"] += [(files[i], ci) for i in order[n_val + n_test:]]
    if not splits["train"] or not splits["val"]:
        raise DatasetError(f"{root}: the train and val splits must both hold images")
    return classes, splits


def read_bgr(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DatasetError(f"cannot read image {path}")
    return img


def augment(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Photometric + geometric augmentation of one BGR uint8 image (kept material-preserving)."""
    import cv2

    h, w = img.shape[:2]
    # random resized crop: 35-100% of the area, aspect 0.8-1.25 (close-view zoom changes)
    for _ in range(10):
        area = rng.uniform(0.35, 1.0) * h * w
        ar = math.exp(rng.uniform(math.log(0.8), math.log(1.25)))
        cw, ch = int(round(math.sqrt(area * ar))), int(round(math.sqrt(area / ar)))
        if 8 <= cw <= w and 8 <= ch <= h:
            x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
            img = img[y0:y0 + ch, x0:x0 + cw]
            break
    if rng.random() < 0.5:
        img = img[:, ::-1]
    if rng.random() < 0.2:
        img = img[::-1]
    if rng.random() < 0.25:
        img = np.rot90(img, int(rng.integers(1, 4)))
    x = np.ascontiguousarray(img).astype(np.float32)
    # brightness, contrast, gamma, mild saturation; no hue shift (colour is evidence of material)
    x = (x - x.mean()) * rng.uniform(0.75, 1.3) + x.mean() * rng.uniform(0.7, 1.3)
    x = np.clip(x, 0, 255)
    x = 255.0 * (x / 255.0) ** rng.uniform(0.8, 1.25)
    grey = x.mean(axis=2, keepdims=True)
    x = grey + (x - grey) * rng.uniform(0.7, 1.3)
    if rng.random() < 0.3:
        x = x + rng.normal(0, rng.uniform(1, 6), x.shape)
    x = np.clip(x, 0, 255).astype(np.uint8)
    if rng.random() < 0.2:
        k = int(rng.choice([3, 5]))
        x = cv2.GaussianBlur(x, (k, k), 0)
    if rng.random() < 0.3:
        ok, enc = cv2.imencode(".jpg", x, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(40, 95))])
        if ok:
            x = cv2.imdecode(enc, cv2.IMREAD_COLOR)
    return x


# ---------------------------------------------------------------------------------- metrics
def confusion(y_true: np.ndarray, y_pred: np.ndarray, k: int) -> np.ndarray:
    m = np.zeros((k, k), dtype=np.int64)
    np.add.at(m, (y_true, y_pred), 1)
    return m


def metrics(probs: np.ndarray, y: np.ndarray, classes: list[str]) -> dict:
    """Accuracy, per-class precision/recall, NLL, ECE (15 bins) and the confusion matrix."""
    k = len(classes)
    pred = probs.argmax(1)
    cm = confusion(y, pred, k)
    out = {"n": int(len(y)), "accuracy": float((pred == y).mean()) if len(y) else float("nan"),
           "nll": float(-np.log(np.clip(probs[np.arange(len(y)), y], 1e-12, 1)).mean()) if len(y) else float("nan"),
           "per_class": {}, "confusion": cm.tolist()}
    for i, c in enumerate(classes):
        tp = cm[i, i]
        out["per_class"][c] = {
            "precision": float(tp / cm[:, i].sum()) if cm[:, i].sum() else float("nan"),
            "recall": float(tp / cm[i].sum()) if cm[i].sum() else float("nan"),
            "n": int(cm[i].sum()),
        }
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
            cv2.putText(img, txt, (x0 + 8, y0 + cell // 2 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (0, 0, 0) if v < 0.6 else (255, 255, 255), 1, cv2.LINE_AA)
        cv2.putText(img, classes[i][:12], (4, top + i * cell + cell // 2 + 5), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, classes[i][:8], (left + i * cell + 2, top - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, (title or "confusion (rows: true, cols: predicted)")[:60], (4, 20),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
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
        if cfg.backbone == "efficientnet_lite0" and not cfg.imagenet_weights:
            rec = W.EFFICIENTNET_LITE0_IMAGENET
            return net, rec.name, rec.sha256, 0
        return net, "", "", -1
    # a previous material checkpoint: the paper's ImageNet -> MINC -> close-view chain
    state, meta = ckpt.load(cfg.init)
    if meta.backbone != cfg.backbone:
        raise MaterialError(f"--init checkpoint {cfg.init} is a '{meta.backbone}' network, not '{cfg.backbone}'")
    if meta.input_size != size:
        meta.input_size = size  # weights are size-agnostic; only Lite0's static padding is rebuilt
    prev = build_net(state, meta, cfg.init)
    stages = {k: v for k, v in prev.state_dict().items() if k.startswith("stages.")}
    B.load_backbone_state(net, stages, f"checkpoint {cfg.init}")
    if meta.classes == classes:
        net.fc.load_state_dict(prev.fc.state_dict())
    return net, meta.base, meta.base_sha256, meta.trained_stages if meta.base else -1


def train(data_dir: str | Path, out: str | Path, cfg: TrainConfig | None = None) -> dict:
    """Train, calibrate, evaluate and save a material checkpoint; returns the metrics dict.

    Writes ``out`` (checkpoint), ``out`` with suffix ``.confusion.png`` and ``.metrics.json``.
    """
    cfg = cfg or TrainConfig()
    torch = require("torch", "material", "training the material classifier")
    from . import backbones as B
    from . import checkpoint as ckpt
    from .classifier import MaterialClassifier

    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    t_start = time.perf_counter()
    classes, splits = discover(data_dir, cfg)
    size = int(cfg.input_size or B.DEFAULT_INPUT.get(cfg.backbone, 224))
    mean, std = B.DEFAULT_NORM[cfg.backbone]
    net, base, base_sha, base_trained = _initial_net(cfg, classes, size)
    n_stages = len(net.stages)
    trained = n_stages if cfg.train_stages < 0 else min(int(cfg.train_stages), n_stages)
    split = n_stages - trained
    _say(cfg, f"classes {classes}; images train {len(splits['train'])}, val {len(splits['val'])}, "
              f"test {len(splits['test'])}; backbone {cfg.backbone} @ {size}px, training the last "
              f"{trained} of {n_stages} stages + head")
    for i, stage in enumerate(net.stages):
        for p in stage.parameters():
            p.requires_grad_(i >= split)

    meta = ckpt.CheckpointMeta(backbone=cfg.backbone, classes=classes, input_size=size, mean=list(mean),
                               std=list(std))
    clf = MaterialClassifier(net, meta)  # reuse the inference preprocessing exactly

    def encode(items, views: int, desc: str):
        feats, ys = [], []
        net.eval()
        total = len(items) * views
        work = ((v, f, y) for v in range(views) for f, y in items)
        batch, by = [], []
        with torch.inference_mode():
            for v, f, y in _bar(work, cfg, total, desc):
                img = read_bgr(f)
                if views > 1 or desc == "train":
                    img = augment(img, rng)
                batch.append(clf.preprocess(img))
                by.append(y)
                if len(batch) == 8:  # larger batches thrash the allocator on CPU
                    feats.append(_prefix(torch.cat(batch)))
                    ys += by
                    batch, by = [], []
            if batch:
                feats.append(_prefix(torch.cat(batch)))
                ys += by
        return torch.cat(feats), torch.tensor(ys, dtype=torch.long)

    def _prefix(x):
        m = net.feature_maps(x, 0) if split == n_stages else _run(x, 0, split)
        if split == n_stages:
            m = m.mean(dim=(2, 3), keepdim=True)  # head only: cache the pooled vector
        return m.half()

    def _run(x, a, b):
        for stage in net.stages[a:b]:
            x = stage(x)
        return x

    def suffix_logits(f):
        return net(f.float(), start=split) if split < n_stages else net.head(f.float())

    t0 = time.perf_counter()
    xtr, ytr = encode(splits["train"], max(1, cfg.views), "train")
    xva, yva = encode(splits["val"], 1, "val")
    xte, yte = encode(splits["test"], 1, "test") if splits["test"] else (None, None)
    _say(cfg, f"cached frozen features {tuple(xtr.shape)} in {time.perf_counter() - t0:.0f} s")

    head_params = list(net.fc.parameters())
    body_params = [p for s in net.stages[split:] for p in s.parameters()]
    groups = [{"params": head_params, "lr": cfg.lr}]
    if body_params:
        groups.append({"params": body_params, "lr": cfg.lr_backbone})
    opt = torch.optim.AdamW(groups, weight_decay=cfg.weight_decay)
    lossf = torch.nn.CrossEntropyLoss()

    def evaluate(x, y):
        net.eval()
        with torch.inference_mode():
            z = torch.cat([suffix_logits(x[i:i + 256]) for i in range(0, len(x), 256)])
            return float(lossf(z, y)), z.numpy().astype(np.float64)

    best = (float("inf"), None, -1)
    history, steps, since = [], 0, 0
    for epoch in range(1, cfg.epochs + 1):
        net.train()
        for s in net.stages[:split]:
            s.eval()
        perm = torch.randperm(len(xtr))
        tot, correct, n = 0.0, 0, 0
        nb = math.ceil(len(perm) / cfg.batch_size)
        for bi in _bar(range(nb), cfg, nb, f"epoch {epoch}"):
            idx = perm[bi * cfg.batch_size:(bi + 1) * cfg.batch_size]
            z = suffix_logits(xtr[idx])
            loss = lossf(z, ytr[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            steps += 1
            tot += loss.item() * len(idx)
            correct += int((z.argmax(1) == ytr[idx]).sum())
            n += len(idx)
            if cfg.max_steps and steps >= cfg.max_steps:
                break
        vloss, vz = evaluate(xva, yva)
        vacc = float((vz.argmax(1) == yva.numpy()).mean())
        rec = {"epoch": epoch, "train_loss": tot / max(n, 1), "train_acc": correct / max(n, 1),
               "val_loss": vloss, "val_acc": vacc}
        history.append(rec)
        improved = vloss < best[0] - 1e-6
        if improved:
            best = (vloss, {k: v.detach().clone() for k, v in net.state_dict().items()}, epoch)
            since = 0
        else:
            since += 1
        _say(cfg, f"epoch {epoch:3d}  train loss {rec['train_loss']:.4f} acc {rec['train_acc']:.3f}  "
                  f"val loss {vloss:.4f} acc {vacc:.3f}{'  *' if improved else ''}")
        if since >= cfg.patience:
            _say(cfg, f"early stop: no val-loss improvement for {cfg.patience} epochs (best epoch {best[2]})")
            break
        if cfg.max_steps and steps >= cfg.max_steps:
            break
    net.load_state_dict(best[1])
    _, vz = evaluate(xva, yva)
    temperature = fit_temperature(vz, yva.numpy())
    result = {"classes": classes, "best_epoch": best[2], "epochs_run": len(history), "temperature": temperature,
              "history": history, "val": metrics(softmax(vz / temperature), yva.numpy(), classes),
              "train_seconds": round(time.perf_counter() - t_start, 1), "steps": steps}
    if xte is not None:
        _, tz = evaluate(xte, yte)
        result["test"] = metrics(softmax(tz / temperature), yte.numpy(), classes)
        result["test_uncalibrated_ece"] = metrics(softmax(tz), yte.numpy(), classes)["ece"]
    _say(cfg, f"temperature {temperature:.3f}; val acc {result['val']['accuracy']:.3f}"
              + (f"; test acc {result['test']['accuracy']:.3f}" if "test" in result else ""))

    # Overlay on the base weights when the frozen prefix is exactly the base's (small file).
    state = net.state_dict()
    overlay = bool(base) and split > 0 and (base_trained <= trained)
    if overlay:
        keep = tuple(f"stages.{i}." for i in range(split, n_stages)) + ("fc.",)
        state = {k: v for k, v in state.items() if k.startswith(keep)}
    out = Path(out)
    summary = {k: result[k] for k in ("best_epoch", "epochs_run", "temperature", "train_seconds")}
    summary["val_accuracy"] = result["val"]["accuracy"]
    if "test" in result:
        summary["test_accuracy"] = result["test"]["accuracy"]
    meta = ckpt.CheckpointMeta(
        backbone=cfg.backbone, classes=classes, input_size=size, mean=list(mean), std=list(std),
        temperature=temperature, base=base if overlay else "", base_sha256=base_sha if overlay else "",
        trained_stages=trained if trained < n_stages else -1,
        data=cfg.data_description or f"ImageFolder {Path(data_dir).name}: " + ", ".join(
            f"{s} {len(v)}" for s, v in splits.items()),
        command=" ".join(sys.argv) if sys.argv and "visgrasp" in sys.argv[0] else "",
        metrics=summary)
    sha = ckpt.save(out, state, meta, half=cfg.half)
    result["sha256"] = sha
    result["checkpoint"] = str(out)
    result["overlay_on"] = base if overlay else ""
    cm = np.array(result.get("test", result["val"])["confusion"])
    confusion_png(cm, classes, out.with_suffix(".confusion.png"),
                  f"{'test' if 'test' in result else 'val'} acc {result.get('test', result['val'])['accuracy']:.3f}")
    out.with_suffix(".metrics.json").write_text(json.dumps({**result, "config": {
        k: v for k, v in asdict(cfg).items() if k != "log"}}, indent=2, default=str))
    _say(cfg, f"wrote {out} (sha256 {sha}), {out.with_suffix('.confusion.png')}")
    return result
