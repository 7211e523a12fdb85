"""Training of the learned FPV detector's head (`visgrasp.detect.learned`) on rendered FPV sets:
frozen Lite0 features cached once per view, then the CenterNet-style head, then Platt calibration.

`visgrasp train detector SET_DIR ... --val VAL_DIR --out HEAD.pt` runs all three; the module also
backs `scripts/train_detector.py` (features and training as separate steps, with cache files).
Views per rendered frame: the marker ROI the pipeline cuts (18 marker sides), the whole frame, a
zoom on one random object, then (``views`` > 3) the marker ROI again with its size and centre
jittered as the run-time ROI varies with the marker found; each view flipped left-right at random.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..detect.learned import (
    CLASSES,
    STRIDE,
    InputTransform,
    build_head,
    build_trunk,
    calibrate,
    decode,
    preprocess,
)
from ..detect.roi import marker_roi, marker_side_px
from ..errors import ConfigError, DatasetError, require
from .dataset import load_dataset
from .metrics import iou

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # see visgrasp.detect.learned

LONG_PX = 384
ROI_SIDES = 18.0
ROI_JITTER_SIDES = (13.0, 24.0)  # the jittered ROI views' size, in marker sides
ROI_JITTER_SHIFT = 0.15  # and their centre's shift, as a fraction of that size
MIN_VISIBLE = 0.5  # an object cut by a view keeps its (clipped) box when this much of it is inside
FEATURES_FORMAT = 2


def _torch():
    return require("torch", "material", "training the learned FPV detector")


@dataclass
class DetectorTrainConfig:
    """How the head is trained (defaults: the shipped head's recipe, weights/README.md)."""

    epochs: int = 24
    batch: int = 32
    lr: float = 3e-3
    width: int = 64
    size_weight: float = 1.0
    schedule: str = "cosine"  # "cosine" (5% linear warm-up) or "onecycle"
    views: int = 4
    full_view: bool = True  # cache the whole frame as a view (the head's run-time pass is the ROI)
    init: str | None = None  # start from this head checkpoint instead of random weights
    seed: int = 0
    threads: int = 2
    progress: bool = True
    log: list[str] = field(default_factory=list)

    def check(self) -> None:
        for name in ("epochs", "batch", "width", "views", "threads"):
            if getattr(self, name) < 1:
                raise ConfigError(f"--{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ConfigError(f"--lr must be > 0, got {self.lr}")
        if self.init is not None and not Path(self.init).is_file():
            raise ConfigError(f"--init: head checkpoint {self.init} not found")
        if self.schedule not in ("cosine", "onecycle"):
            raise ConfigError(f"--schedule must be 'cosine' or 'onecycle', got {self.schedule!r}")


def _say(cfg: DetectorTrainConfig, msg: str) -> None:
    cfg.log.append(msg)
    if cfg.progress:
        print(msg, file=sys.stderr, flush=True)


def _bar(iterable: Iterable, progress: bool, total: int, desc: str) -> Iterable:
    if not progress:
        return iterable
    try:
        from tqdm import tqdm
    except ImportError:  # the progress bar is optional
        return iterable
    return tqdm(iterable, total=total, desc=desc, leave=False, file=sys.stderr)


# ------------------------------------------------------------------------------------- views
def _jittered_roi(corners, wh: tuple[int, int], rng: np.random.Generator) -> tuple:
    """A marker ROI of a random size with its centre moved, kept inside the frame."""
    w, h = wh
    side = marker_side_px(corners)
    span = min(rng.uniform(*ROI_JITTER_SIDES) * side, w, h)
    c = np.asarray(corners, float).mean(axis=0) + rng.uniform(-1, 1, 2) * ROI_JITTER_SHIFT * span
    x0 = int(round(min(max(c[0] - span / 2, 0), w - span)))
    y0 = int(round(min(max(c[1] - span / 2, 0), h - span)))
    return x0, y0, x0 + int(round(span)), y0 + int(round(span)), "roi_jitter"


def _zoom(objs, wh: tuple[int, int], rng: np.random.Generator) -> tuple:
    """A crop around one random object, which fills 30-80% of the crop's long side."""
    w, h = wh
    _, (x0, y0, x1, y1) = objs[int(rng.integers(len(objs)))]
    long_side = max(x1 - x0, y1 - y0) / rng.uniform(0.3, 0.8)
    aspect = rng.uniform(0.75, 1.33)
    cw, ch = min(w, long_side * math.sqrt(aspect)), min(h, long_side / math.sqrt(aspect))
    cx = (x0 + x1) / 2 + rng.uniform(-0.25, 0.25) * cw
    cy = (y0 + y1) / 2 + rng.uniform(-0.25, 0.25) * ch
    ox = round(min(max(cx - cw / 2, 0), w - cw))
    oy = round(min(max(cy - ch / 2, 0), h - ch))
    return ox, oy, ox + round(cw), oy + round(ch), "zoom"


def make_views(
    img: np.ndarray, ann, rng: np.random.Generator, n_views: int, full_view: bool = True
) -> list[tuple[np.ndarray, list, str]]:
    """(crop image, [(class index, box in crop px)], view kind) per view of one annotated frame.
    Kinds in order: "roi" (the run-time marker ROI), "full" (unless ``full_view`` is False; always
    without a marker), "zoom", then "roi_jitter" (or more zooms without a marker)."""
    h, w = img.shape[:2]
    objs = [(CLASSES.index(o.category), o.bbox_xyxy) for o in ann.objects if o.category in CLASSES]
    corners = ann.marker.corners_px if ann.marker is not None else None
    crops: list[tuple] = []
    if corners is not None:
        crops.append((*marker_roi(corners, (w, h), ROI_SIDES), "roi"))
    if full_view or corners is None:
        crops.append((0, 0, w, h, "full"))
    if objs and len(crops) < n_views:
        crops.append(_zoom(objs, (w, h), rng))
    while len(crops) < n_views:
        if corners is not None:
            crops.append(_jittered_roi(corners, (w, h), rng))
        elif objs:
            crops.append(_zoom(objs, (w, h), rng))
        else:
            break
    out = []
    for cx0, cy0, cx1, cy1, kind in crops[:n_views]:
        crop = img[cy0:cy1, cx0:cx1]
        boxes = []
        for k, (x0, y0, x1, y1) in objs:
            ix0, iy0, ix1, iy1 = max(x0, cx0), max(y0, cy0), min(x1, cx1), min(y1, cy1)
            if ix1 <= ix0 or iy1 <= iy0:
                continue
            if (ix1 - ix0) * (iy1 - iy0) < MIN_VISIBLE * (x1 - x0) * (y1 - y0):
                continue
            boxes.append((k, (ix0 - cx0, iy0 - cy0, ix1 - cx0, iy1 - cy0)))
        if rng.random() < 0.5:
            cw = cx1 - cx0
            crop = crop[:, ::-1]
            boxes = [(k, (cw - b[2], b[1], cw - b[0], b[3])) for k, b in boxes]
        out.append((np.ascontiguousarray(crop), boxes, kind))
    return out


def cache_features(
    sets: Sequence[str | Path],
    views: int = 4,
    seed: int = 0,
    threads: int = 2,
    progress: bool = True,
    trunk=None,
    full_view: bool = True,
) -> list[dict]:
    """The frozen trunk's stride-8 / stride-16 maps (fp16) of every view of every frame, with the
    view's boxes in input pixels. A missing or corrupt set is a one-line DatasetError."""
    torch = _torch()
    torch.set_num_threads(threads)
    datasets = [load_dataset(d) for d in sets]  # every folder checked before any work
    trunk = trunk if trunk is not None else build_trunk()
    rng = np.random.default_rng(seed)
    items = []
    total = sum(len(ds) for ds in datasets)
    frames = ((d, ds, ann) for d, ds in zip(sets, datasets, strict=True) for ann in ds)
    for d, ds, ann in _bar(frames, progress, total, "features"):
        img = ds.load_image(ann)
        for crop, boxes, kind in make_views(img, ann, rng, views, full_view):
            tf = InputTransform.fit(crop.shape[1], crop.shape[0], LONG_PX)
            with torch.inference_mode():
                f8, f16 = trunk(torch.from_numpy(preprocess(crop, tf)))
            sx, sy = tf.scale_xy
            items.append(
                {
                    "f8": f8[0].half().clone(),
                    "f16": f16[0].half().clone(),
                    "cls": torch.tensor([k for k, _ in boxes], dtype=torch.int64),
                    "boxes": torch.tensor(
                        [[b[0] / sx, b[1] / sy, b[2] / sx, b[3] / sy] for _, b in boxes],
                        dtype=torch.float32,
                    ).reshape(-1, 4),
                    "file": f"{d}/{ann.file}",
                    "view": kind,
                }
            )
    return items


def save_features(items: list[dict], path: str | Path) -> None:
    torch = _torch()
    torch.save(
        {"items": items, "long_px": LONG_PX, "classes": list(CLASSES), "format": FEATURES_FORMAT},
        path,
    )


def load_features(path: str | Path) -> list[dict]:
    """Items of a features cache file; a missing or unreadable one is a one-line DatasetError."""
    torch = _torch()
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: features cache not found")
    try:
        data = torch.load(p, weights_only=False)
        items = data["items"]
        if list(data["classes"]) != list(CLASSES):
            raise ValueError(f"classes {data['classes']} are not the head's {list(CLASSES)}")
    except Exception as exc:  # noqa: BLE001 - truncated file, not a cache
        raise DatasetError(
            f"{p}: not a detector features cache ({type(exc).__name__}: {exc})"
        ) from None
    if data.get("format", 1) < 2:  # format 1 held 3 views per frame: roi, full, zoom, unnamed
        kinds = ("roi", "full", "zoom")
        prev, n = None, 0
        for it in items:
            n = n + 1 if it["file"] == prev else 0
            prev = it["file"]
            it["view"] = kinds[n] if n < len(kinds) else "zoom"
    return items


# ---------------------------------------------------------------------------------- training
def targets(item, n_cls: int):
    """Heatmap (K, h, w) with an elliptic Gaussian per object, and per-object centre cell, log size
    and offset (CenterNet's training targets)."""
    _, h, w = item["f8"].shape
    heat = np.zeros((n_cls, h, w), np.float32)
    ys, xs = np.mgrid[0:h, 0:w]
    cells, sizes, offs = [], [], []
    for k, (x0, y0, x1, y1) in zip(item["cls"].tolist(), item["boxes"].tolist(), strict=True):
        cx, cy = (x0 + x1) / 2 / STRIDE, (y0 + y1) / 2 / STRIDE
        bw, bh = max((x1 - x0) / STRIDE, 0.25), max((y1 - y0) / STRIDE, 0.25)
        j, i = min(int(cx), w - 1), min(int(cy), h - 1)
        sx, sy = max(bw / 6, 0.5), max(bh / 6, 0.5)
        g = np.exp(-((xs - j) ** 2 / (2 * sx * sx) + (ys - i) ** 2 / (2 * sy * sy)))
        heat[k] = np.maximum(heat[k], g)
        cells.append(i * w + j)
        sizes.append((math.log(bw), math.log(bh)))
        offs.append((cx - j, cy - i))
    return heat, cells, sizes, offs


def _batches(items, batch: int, rng: np.random.Generator) -> list[list[int]]:
    by_shape: dict[tuple, list[int]] = {}
    for n, it in enumerate(items):
        by_shape.setdefault(tuple(it["f8"].shape), []).append(n)
    chunks = []
    for idx in by_shape.values():
        idx = list(rng.permutation(idx))
        chunks += [idx[i : i + batch] for i in range(0, len(idx), batch)]
    rng.shuffle(chunks)
    return chunks


def _loss(head, items, idx, prepared):
    torch = _torch()
    f8 = torch.stack([items[i]["f8"] for i in idx]).float()
    f16 = torch.stack([items[i]["f16"] for i in idx]).float()
    heat_logit, size, off = head(f8, f16)
    hm = torch.from_numpy(np.stack([prepared[i][0] for i in idx]))
    p = torch.sigmoid(heat_logit).clamp(1e-4, 1 - 1e-4)
    pos = hm.eq(1.0).float()
    neg = 1 - pos
    pos_loss = (torch.log(p) * (1 - p) ** 2 * pos).sum()
    neg_loss = (torch.log(1 - p) * p**2 * (1 - hm) ** 4 * neg).sum()
    n_pos = max(pos.sum().item(), 1.0)
    l_heat = -(pos_loss + neg_loss) / n_pos
    l_size = l_off = torch.zeros(())
    b_ix, c_ix, s_t, o_t = [], [], [], []
    for b, i in enumerate(idx):
        _, cells, sizes, offs = prepared[i]
        b_ix += [b] * len(cells)
        c_ix += cells
        s_t += sizes
        o_t += offs
    if b_ix:
        B = size.shape[0]
        s_pred = size.reshape(B, 2, -1)[b_ix, :, c_ix]
        o_pred = off.reshape(B, 2, -1)[b_ix, :, c_ix]
        l_size = torch.nn.functional.l1_loss(s_pred, torch.tensor(s_t, dtype=torch.float32))
        l_off = torch.nn.functional.l1_loss(o_pred, torch.tensor(o_t, dtype=torch.float32))
    return l_heat, l_size, l_off


def _match(boxes, cls, item, thr_iou: float = 0.5) -> tuple[list[bool], int]:
    """Per detection: whether it matches an unmatched true box of its class (IoU >= 0.5)."""
    gt = list(zip(item["cls"].tolist(), item["boxes"].tolist(), strict=True))
    used: set[int] = set()
    hits = []
    for b, k in zip(boxes, cls, strict=True):
        best, best_j = thr_iou, None
        for j, (gk, gb) in enumerate(gt):
            if j in used or gk != k:
                continue
            v = iou(tuple(b), tuple(gb))
            if v >= best:
                best, best_j = v, j
        if best_j is not None:
            used.add(best_j)
        hits.append(best_j is not None)
    return hits, len(gt)


def evaluate_items(head, items, floor: float = 0.05):
    """Raw peaks on every item: (raw scores, hit flags, view kind per peak, true boxes per kind)."""
    torch = _torch()
    head.eval()
    raws: list[float] = []
    hits: list[bool] = []
    kinds: list[str] = []
    n_gt: dict[str, int] = {}
    with torch.inference_mode():
        for it in items:
            hl, s, o = head(it["f8"][None].float(), it["f16"][None].float())
            boxes, sc, cl = decode(torch.sigmoid(hl)[0].numpy(), s[0].numpy(), o[0].numpy(), floor)
            h, n = _match(boxes, cl, it)
            kind = it.get("view", "any")
            raws += sc.tolist()
            hits += h
            kinds += [kind] * len(h)
            n_gt[kind] = n_gt.get(kind, 0) + n
    return np.asarray(raws), np.asarray(hits, bool), np.asarray(kinds), n_gt


def _pr(score, hit, kinds, n_gt, thr: float, kind: str | None = None) -> tuple[float, float]:
    sel = score >= thr
    n = sum(n_gt.values())
    if kind is not None:
        sel &= kinds == kind
        n = n_gt.get(kind, 0)
    rec = hit[sel].sum() / max(n, 1)
    prec = hit[sel].mean() if sel.any() else float("nan")
    return float(rec), float(prec)


def fit_platt(raw: np.ndarray, hit: np.ndarray) -> tuple[float, float]:
    """Logistic regression of hit on logit(raw) (Newton steps, a little ridge)."""
    p = np.clip(raw, 1e-6, 1 - 1e-6)
    x = np.log(p / (1 - p))
    X = np.stack([x, np.ones_like(x)], 1)
    wv = np.array([1.0, 0.0])
    y = hit.astype(float)
    for _ in range(50):
        q = 1 / (1 + np.exp(-X @ wv))
        g = X.T @ (q - y) + 1e-3 * wv
        H = (X * (q * (1 - q))[:, None]).T @ X + 1e-3 * np.eye(2)
        wv -= np.linalg.solve(H, g)
    return float(wv[0]), float(wv[1])


def _lr_lambda(schedule: str, steps: int):
    warm = max(1, int(0.05 * steps))

    def cosine(step: int) -> float:
        if step < warm:
            return (step + 1) / warm
        t = min((step - warm) / max(steps - warm, 1), 1.0)
        return 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * t))

    return cosine


def train_head(
    items: list[dict], val: list[dict], out: str | Path, cfg: DetectorTrainConfig, data: Any = None
) -> dict:
    """Train the head on cached features, fit the calibration on ``val``, save ``out`` (fp16 dict
    {"meta", "head"}) and ``out`` with suffix .metrics.json; returns the metadata."""
    torch = _torch()
    cfg.check()
    if not items:
        raise DatasetError("no training views: the training sets hold no frames")
    if not val:
        raise DatasetError("no validation views: the validation sets hold no frames")
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    n_cls = len(CLASSES)
    _say(cfg, f"train views {len(items)}, val views {len(val)}")
    prepared = [targets(it, n_cls) for it in items]
    head = build_head(n_cls, cfg.width)
    if cfg.init is not None:
        try:
            ckpt = torch.load(cfg.init, map_location="cpu", weights_only=True)
            if int(ckpt["meta"]["width"]) != cfg.width or list(ckpt["meta"]["classes"]) != list(
                CLASSES
            ):
                raise ValueError("its width or classes differ from this run's")
            head.load_state_dict({k: v.float() for k, v in ckpt["head"].items()})
        except Exception as exc:  # noqa: BLE001 - not a head checkpoint
            raise ConfigError(
                f"--init {cfg.init}: cannot start from it ({type(exc).__name__}: {exc})"
            ) from None
        _say(cfg, f"starting from {cfg.init}")
    opt = torch.optim.AdamW(head.parameters(), lr=cfg.lr, weight_decay=1e-4)
    per_epoch = len(_batches(items, cfg.batch, np.random.default_rng(0)))
    steps = cfg.epochs * per_epoch
    if cfg.schedule == "onecycle":
        sched = torch.optim.lr_scheduler.OneCycleLR(
            opt, max_lr=cfg.lr, total_steps=steps, pct_start=0.1
        )
    else:
        sched = torch.optim.lr_scheduler.LambdaLR(opt, _lr_lambda(cfg.schedule, steps))
    history = []
    t0 = time.perf_counter()
    for ep in range(cfg.epochs):
        head.train()
        tot = np.zeros(3)
        nb = 0
        batches = _batches(items, cfg.batch, rng)
        for idx in _bar(batches, cfg.progress, len(batches), f"epoch {ep + 1}/{cfg.epochs}"):
            lh, ls, lo = _loss(head, items, idx, prepared)
            loss = lh + cfg.size_weight * ls + lo
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            tot += [lh.item(), ls.item(), lo.item()]
            nb += 1
        raw, hit, kinds, n_gt = evaluate_items(head, val)
        rec30, prec30 = _pr(raw, hit, kinds, n_gt, 0.3)
        roi30 = _pr(raw, hit, kinds, n_gt, 0.3, "roi")
        row = {
            "epoch": ep + 1,
            "heat": tot[0] / nb,
            "size": tot[1] / nb,
            "off": tot[2] / nb,
            "val_recall@0.3": rec30,
            "val_precision@0.3": prec30,
            "val_roi_recall@0.3": roi30[0],
            "val_roi_precision@0.3": roi30[1],
            "s": round(time.perf_counter() - t0),
        }
        history.append(row)
        _say(cfg, json.dumps(row))
    raw, hit, kinds, n_gt = evaluate_items(head, val)
    a, b = fit_platt(raw, hit)
    cal = calibrate(raw, a, b)
    rec75, prec75 = _pr(cal, hit, kinds, n_gt, 0.75)
    roi75 = _pr(cal, hit, kinds, n_gt, 0.75, "roi")
    meta = {
        "classes": list(CLASSES),
        "input_long_px": LONG_PX,
        "width": cfg.width,
        "stride": STRIDE,
        "platt_a": a,
        "platt_b": b,
        "val_recall@cal0.75": rec75,
        "val_precision@cal0.75": prec75,
        "val_roi_recall@cal0.75": roi75[0],
        "val_roi_precision@cal0.75": roi75[1],
        "n_train_views": len(items),
        "n_val_views": len(val),
        "epochs": cfg.epochs,
        "lr": cfg.lr,
        "batch": cfg.batch,
        "schedule": cfg.schedule,
        "init": Path(cfg.init).name if cfg.init else None,
        "seed": cfg.seed,
    }
    state = {k: v.half() if v.is_floating_point() else v for k, v in head.state_dict().items()}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"meta": meta, "head": state}, out)
    record = {"meta": meta, "history": history}
    if data is not None:
        record["data"] = data
    out.with_suffix(".metrics.json").write_text(json.dumps(record, indent=1))
    return meta


def _cache_path(cache_dir: Path, set_dir: str | Path, views: int, seed: int, full: bool) -> Path:
    ann = Path(set_dir) / "annotations.json"
    digest = hashlib.sha256(ann.read_bytes()).hexdigest()[:16]
    tag = "" if full else "_nofull"
    return cache_dir / f"feat_{Path(set_dir).name}_{digest}_v{views}{tag}_s{seed}.pt"


def train_detector(
    sets: Sequence[str | Path],
    val_sets: Sequence[str | Path],
    out: str | Path,
    cfg: DetectorTrainConfig | None = None,
    cache_dir: str | Path | None = None,
) -> dict:
    """Features of every set (kept in ``cache_dir`` when given, keyed by the set's annotations),
    then the head; the same seed per set index makes a rerun reproduce the views."""
    cfg = cfg or DetectorTrainConfig()
    cfg.check()
    if not sets:
        raise ConfigError("give at least one training set folder")
    if not val_sets:
        raise ConfigError("give at least one validation set folder (--val)")
    for d in (*sets, *val_sets):
        load_dataset(d)  # a missing or corrupt folder fails here, before hours of work
    cdir = Path(cache_dir) if cache_dir else None
    if cdir is not None:
        cdir.mkdir(parents=True, exist_ok=True)
    trunk = build_trunk()

    def feats(d, seed: int) -> list[dict]:
        if cdir is not None:
            p = _cache_path(cdir, d, cfg.views, seed, cfg.full_view)
            if p.is_file():
                _say(cfg, f"features of {d}: cached {p}")
                return load_features(p)
        items = cache_features(
            [d], cfg.views, seed, cfg.threads, cfg.progress, trunk, cfg.full_view
        )
        if cdir is not None:
            save_features(items, p)
        _say(cfg, f"features of {d}: {len(items)} views")
        return items

    items: list[dict] = []
    for n, d in enumerate(sets):
        items += feats(d, cfg.seed + 1 + n)
    val: list[dict] = []
    for n, d in enumerate(val_sets):
        val += feats(d, cfg.seed + 1001 + n)
    data = {
        "train_sets": [str(d) for d in sets],
        "val_sets": [str(d) for d in val_sets],
        "config": {k: v for k, v in asdict(cfg).items() if k != "log"},
    }
    return train_head(items, val, out, cfg, data)
