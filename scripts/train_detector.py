"""Train the learned FPV detector's head (visgrasp.detect.learned) on rendered FPV sets: frozen
Lite0 features cached once per view, then the CenterNet-style head, then Platt calibration on val.

  python scripts/train_detector.py features SET_DIR [SET_DIR ...] --out CACHE.pt [--views 3]
  python scripts/train_detector.py train --train CACHE.pt [...] --val VAL.pt --out HEAD.pt
Views per rendered frame: the marker ROI the pipeline cuts (18 marker sides), the whole frame, and
a zoom on one random object (30-80% of the crop's long side); each flipped left-right at random.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
import torch

from visgrasp.detect.learned import (
    CLASSES,
    STRIDE,
    InputTransform,
    build_head,
    build_trunk,
    calibrate,
    decode,
    preprocess,
)
from visgrasp.detect.roi import marker_roi
from visgrasp.eval.dataset import load_dataset
from visgrasp.eval.metrics import iou

LONG_PX = 384
ROI_SIDES = 18.0
MIN_VISIBLE = 0.5  # an object cut by a view keeps its (clipped) box when this much of it is inside


def _views(
    img: np.ndarray, ann, rng: np.random.Generator, n_views: int
) -> list[tuple[np.ndarray, list]]:
    """(crop image, [(class index, box in crop px)]) per view."""
    h, w = img.shape[:2]
    objs = [(CLASSES.index(o.category), o.bbox_xyxy) for o in ann.objects if o.category in CLASSES]
    crops = []
    if ann.marker is not None:
        crops.append(marker_roi(ann.marker.corners_px, (w, h), ROI_SIDES))
    crops.append((0, 0, w, h))
    while len(crops) < n_views and objs:
        _, (x0, y0, x1, y1) = objs[int(rng.integers(len(objs)))]
        long_side = max(x1 - x0, y1 - y0) / rng.uniform(0.3, 0.8)
        aspect = rng.uniform(0.75, 1.33)
        cw, ch = min(w, long_side * math.sqrt(aspect)), min(h, long_side / math.sqrt(aspect))
        cx = (x0 + x1) / 2 + rng.uniform(-0.25, 0.25) * cw
        cy = (y0 + y1) / 2 + rng.uniform(-0.25, 0.25) * ch
        ox = round(min(max(cx - cw / 2, 0), w - cw))
        oy = round(min(max(cy - ch / 2, 0), h - ch))
        crops.append((ox, oy, ox + round(cw), oy + round(ch)))
    out = []
    for cx0, cy0, cx1, cy1 in crops[:n_views]:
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
        out.append((np.ascontiguousarray(crop), boxes))
    return out


def cmd_features(args) -> int:
    torch.set_num_threads(args.threads)
    trunk = build_trunk()
    rng = np.random.default_rng(args.seed)
    items = []
    t0 = time.perf_counter()
    n_img = 0
    for d in args.sets:
        ds = load_dataset(d)
        for ann in ds:
            img = ds.load_image(ann)
            for crop, boxes in _views(img, ann, rng, args.views):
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
                    }
                )
            n_img += 1
            if n_img % 50 == 0:
                print(
                    f"features: {n_img} frames, {len(items)} views, "
                    f"{time.perf_counter() - t0:.0f} s",
                    flush=True,
                )
    torch.save({"items": items, "long_px": LONG_PX, "classes": list(CLASSES)}, args.out)
    print(
        f"features: {n_img} frames, {len(items)} views -> {args.out} "
        f"in {time.perf_counter() - t0:.0f} s"
    )
    return 0


def targets(item, n_cls: int):
    """Heatmap (K, h, w) with an elliptic Gaussian per object, and per-object centre cell, log size
    and offset (CenterNet's training targets)."""
    _, h, w = item["f8"].shape
    heat = np.zeros((n_cls, h, w), np.float32)
    ys, xs = np.mgrid[0:h, 0:w]
    cells, sizes, offs, ks = [], [], [], []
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
        ks.append(k)
    return heat, cells, sizes, offs


def _batches(items, batch: int, rng: np.random.Generator):
    by_shape: dict[tuple, list[int]] = {}
    for n, it in enumerate(items):
        by_shape.setdefault(tuple(it["f8"].shape), []).append(n)
    chunks = []
    for idx in by_shape.values():
        idx = list(rng.permutation(idx))
        chunks += [idx[i : i + batch] for i in range(0, len(idx), batch)]
    rng.shuffle(chunks)
    return chunks


def _loss(head, items, idx, n_cls, prepared):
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


def _match(boxes, scores, cls, item, thr_iou=0.5):
    """Per detection: whether it matches an unmatched true box of its class (IoU >= 0.5)."""
    gt = list(zip(item["cls"].tolist(), item["boxes"].tolist(), strict=True))
    used = set()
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


def evaluate_items(head, items, floor=0.05):
    """Raw peaks on every item: (raw scores, hit flags), and recall at several raw thresholds."""
    head.eval()
    raws, hits, n_gt = [], [], 0
    with torch.inference_mode():
        for it in items:
            hl, s, o = head(it["f8"][None].float(), it["f16"][None].float())
            boxes, sc, cl = decode(torch.sigmoid(hl)[0].numpy(), s[0].numpy(), o[0].numpy(), floor)
            h, n = _match(boxes, sc, cl, it)
            raws += sc.tolist()
            hits += h
            n_gt += n
    return np.asarray(raws), np.asarray(hits, bool), n_gt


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


def cmd_train(args) -> int:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    items = []
    for p in args.train:
        items += torch.load(p, weights_only=False)["items"]
    val = []
    for p in args.val:
        val += torch.load(p, weights_only=False)["items"]
    n_cls = len(CLASSES)
    print(f"train views {len(items)}, val views {len(val)}", flush=True)
    prepared = [targets(it, n_cls) for it in items]
    head = build_head(n_cls, args.width)
    opt = torch.optim.AdamW(head.parameters(), lr=args.lr, weight_decay=1e-4)
    steps = args.epochs * len(_batches(items, args.batch, np.random.default_rng(0)))
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=args.lr, total_steps=steps, pct_start=0.1
    )
    history = []
    t0 = time.perf_counter()
    for ep in range(args.epochs):
        head.train()
        tot = np.zeros(3)
        nb = 0
        for idx in _batches(items, args.batch, rng):
            lh, ls, lo = _loss(head, items, idx, n_cls, prepared)
            loss = lh + args.size_weight * ls + lo
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            tot += [lh.item(), ls.item(), lo.item()]
            nb += 1
        raw, hit, n_gt = evaluate_items(head, val)
        rec30 = hit[raw >= 0.3].sum() / max(n_gt, 1)
        prec30 = hit[raw >= 0.3].mean() if (raw >= 0.3).any() else float("nan")
        row = {
            "epoch": ep + 1,
            "heat": tot[0] / nb,
            "size": tot[1] / nb,
            "off": tot[2] / nb,
            "val_recall@0.3": float(rec30),
            "val_precision@0.3": float(prec30),
            "s": round(time.perf_counter() - t0),
        }
        history.append(row)
        print(json.dumps(row), flush=True)
    raw, hit, n_gt = evaluate_items(head, val)
    a, b = fit_platt(raw, hit)
    cal = calibrate(raw, a, b)
    rec75 = hit[cal >= 0.75].sum() / max(n_gt, 1)
    prec75 = hit[cal >= 0.75].mean() if (cal >= 0.75).any() else float("nan")
    meta = {
        "classes": list(CLASSES),
        "input_long_px": LONG_PX,
        "width": args.width,
        "stride": STRIDE,
        "platt_a": a,
        "platt_b": b,
        "val_recall@cal0.75": float(rec75),
        "val_precision@cal0.75": float(prec75),
        "n_train_views": len(items),
        "n_val_views": len(val),
        "epochs": args.epochs,
        "lr": args.lr,
        "batch": args.batch,
        "seed": args.seed,
    }
    state = {k: v.half() if v.is_floating_point() else v for k, v in head.state_dict().items()}
    torch.save({"meta": meta, "head": state}, args.out)
    Path(args.out).with_suffix(".metrics.json").write_text(
        json.dumps({"meta": meta, "history": history}, indent=1)
    )
    print(json.dumps(meta))
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("features")
    f.add_argument("sets", nargs="+")
    f.add_argument("--out", required=True)
    f.add_argument("--views", type=int, default=3)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--threads", type=int, default=2)
    t = sub.add_parser("train")
    t.add_argument("--train", nargs="+", required=True)
    t.add_argument("--val", nargs="+", required=True)
    t.add_argument("--out", required=True)
    t.add_argument("--epochs", type=int, default=20)
    t.add_argument("--batch", type=int, default=16)
    t.add_argument("--lr", type=float, default=3e-3)
    t.add_argument("--width", type=int, default=64)
    t.add_argument("--size-weight", type=float, default=1.0)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    return cmd_features(args) if args.cmd == "features" else cmd_train(args)


if __name__ == "__main__":
    sys.exit(main())
