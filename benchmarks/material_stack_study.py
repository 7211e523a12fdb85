"""Study: a stacked second opinion for material from EfficientNet-Lite0's frozen ImageNet classifier.

Issue 9, task mat13. Two steps, figures printed only (docs/benchmarks.md is never written):

  features  every photo of materials-real (the training command's deterministic split) through
            the run-time centre crop (box = the whole photo): the material net's logits on the crop
            and on its mirror image, and the frozen ImageNet classifier's pooled 1280-d features and
            1000 log-probabilities on the same crop; for the whole-object photos of the test split
            (benchmarks/material.py's object-level table) the same on its centre crop. -> one .npz
  fit       the variants, fitted on the train split, chosen (L2, weights) and temperature-calibrated
            on the val split; the val table; ``--heldout VARIANT`` adds the single look at the
            held-out test split and the whole-object photos for the one pre-registered variant.

    python benchmarks/material_stack_study.py features --out /tmp/mat13/feats.npz
    python benchmarks/material_stack_study.py fit /tmp/mat13/feats.npz [--heldout NAME]

Multinomial logistic regression with class-balanced weights and an L2 penalty (scipy L-BFGS); the
package has no scikit-learn.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

IMAGENET_PX = 224


# ------------------------------------------------------------------------------ features
def _imagenet_net(threads: int):
    import torch

    from visgrasp import weights as W
    from visgrasp.errors import require

    lite = require("efficientnet_lite_pytorch", "material", "the EfficientNet-Lite0 classifier")
    net = lite.EfficientNet.from_name("efficientnet-lite0", image_size=IMAGENET_PX)
    path = W.locate(W.EFFICIENTNET_LITE0_IMAGENET)
    net.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
    torch.set_num_threads(threads)
    return net.eval()


def imagenet_features(net, crops_bgr: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Pooled features (N, 1280) and ImageNet log-probabilities (N, 1000) of BGR crops, each
    resized to 224 square (INTER_AREA), RGB scaled to [-1, 1] as the photo check does."""
    import cv2
    import torch

    xs = []
    for c in crops_bgr:
        interp = cv2.INTER_AREA if min(c.shape[:2]) > IMAGENET_PX else cv2.INTER_LINEAR
        rgb = cv2.resize(c, (IMAGENET_PX, IMAGENET_PX), interpolation=interp)[:, :, ::-1]
        xs.append(((rgb.astype(np.float32) / 255.0 - 0.5) / 0.5).transpose(2, 0, 1))
    x = torch.from_numpy(np.ascontiguousarray(np.stack(xs)))
    with torch.no_grad():
        maps = net.extract_features(x)
        pooled = net._avg_pooling(maps).flatten(1)
        logp = torch.log_softmax(net._fc(pooled), dim=1)
    return pooled.numpy().astype(np.float32), logp.numpy().astype(np.float32)


def material_logits(clf, crops_bgr: list[np.ndarray]) -> np.ndarray:
    """Logits (N, K) up to a per-row constant (T * log p), which is all a softmax sees."""
    p = clf.batch_probabilities(crops_bgr)
    return (clf.temperature * np.log(np.clip(p, 1e-30, None))).astype(np.float64)


def cmd_features(a) -> int:
    import cv2
    from material import _fg_box  # benchmarks/material.py: the object-level table's boxes

    from visgrasp.material import crop as C
    from visgrasp.material.classifier import MaterialClassifier
    from visgrasp.material.realdata import shared_data_dir, source_of
    from visgrasp.material.train import TrainConfig, discover
    from visgrasp.records import Detection

    clf = MaterialClassifier.default()
    net = _imagenet_net(a.threads)
    real = Path(a.real) if a.real else shared_data_dir() / "materials-real"
    classes, splits = discover(real, TrainConfig(classes=list(clf.classes)))
    out: dict[str, np.ndarray] = {"classes": np.array(classes)}
    t0 = time.time()
    for split in ("train", "val", "test"):
        items = splits[split]
        zs, zf, feats, logps, blank, names = [], [], [], [], [], []
        for f, _ in items:
            img = cv2.imread(str(f))
            h, w = img.shape[:2]
            _, _, _, crop = clf._inputs(
                img, Detection(category="object", bbox_xyxy=(0, 0, w, h)), None
            )
            z = material_logits(clf, [crop, np.ascontiguousarray(crop[:, ::-1])])
            pf, lp = imagenet_features(net, [crop])
            zs.append(z[0])
            zf.append(z[1])
            feats.append(pf[0])
            logps.append(lp[0])
            blank.append(C.is_blank(crop))
            names.append(f"{f.parent.name}/{f.name}")
        out[f"{split}_z"] = np.array(zs)
        out[f"{split}_zflip"] = np.array(zf)
        out[f"{split}_feat"] = np.array(feats)
        out[f"{split}_logp"] = np.array(logps)
        out[f"{split}_y"] = np.array([y for _, y in items])
        out[f"{split}_blank"] = np.array(blank)
        out[f"{split}_names"] = np.array(names)
        print(f"{split}: {len(items)} photos, {time.time() - t0:.0f} s", flush=True)
    # the object-level table's photos (benchmarks/material.py fusion): centre crop of its box
    obj = [(f, y) for f, y in splits["test"] if source_of(f) == "trashnet" or "_object_" in f.name]
    obj = [it for c in range(len(classes)) for it in [x for x in obj if x[1] == c][:40]]
    zs, zf, feats, logps, ys = [], [], [], [], []
    for f, y in obj:
        img = cv2.imread(str(f))
        h, w = img.shape[:2]
        box = _fg_box(img) if source_of(f) == "trashnet" else (0, 0, w, h)
        b = clf.object_boxes(img, Detection(category="object", bbox_xyxy=box))[0]
        crop = img[b[1] : b[3], b[0] : b[2]]
        z = material_logits(clf, [crop, np.ascontiguousarray(crop[:, ::-1])])
        pf, lp = imagenet_features(net, [crop])
        zs.append(z[0])
        zf.append(z[1])
        feats.append(pf[0])
        logps.append(lp[0])
        ys.append(y)
    out.update(
        object_z=np.array(zs),
        object_zflip=np.array(zf),
        object_feat=np.array(feats),
        object_logp=np.array(logps),
        object_y=np.array(ys),
        object_blank=np.zeros(len(ys), bool),
    )
    print(f"object photos: {len(obj)}, {time.time() - t0:.0f} s", flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(a.out, **out)
    print(f"wrote {a.out}")
    return 0


# ------------------------------------------------------------------------------ models
def softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(1, keepdims=True)


def fit_logreg(x: np.ndarray, y: np.ndarray, k: int, l2: float) -> tuple[np.ndarray, np.ndarray]:
    """Class-balanced multinomial logistic regression: W (D, K), b (K,). Loss = mean over the
    classes of each class's mean NLL + l2 * |W|^2 / 2 (the bias is not penalised)."""
    from scipy.optimize import minimize

    n, d = x.shape
    counts = np.bincount(y, minlength=k).astype(np.float64)
    wts = 1.0 / (counts[y] * (counts > 0).sum())  # sums to 1
    onehot = np.eye(k)[y]

    def f(theta):
        w = theta[: d * k].reshape(d, k)
        b = theta[d * k :]
        z = x @ w + b
        p = softmax(z)
        lse = np.log(np.exp(z - z.max(1, keepdims=True)).sum(1)) + z.max(1)
        loss = float((wts * (lse - z[np.arange(n), y])).sum()) + 0.5 * l2 * float((w * w).sum())
        g = (p - onehot) * wts[:, None]
        gw = x.T @ g + l2 * w
        gb = g.sum(0)
        return loss, np.concatenate([gw.ravel(), gb])

    theta0 = np.zeros(d * k + k)
    r = minimize(f, theta0, jac=True, method="L-BFGS-B", options={"maxiter": 2000})
    return r.x[: d * k].reshape(d, k), r.x[d * k :]


class Scaler:
    """Standardise features with the train split's mean and std."""

    def __init__(self, x: np.ndarray):
        self.mu = x.mean(0)
        self.sd = x.std(0) + 1e-6

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mu) / self.sd


def fit_temperature(z: np.ndarray, y: np.ndarray) -> float:
    from visgrasp.material.train import fit_temperature as ft

    return ft(z, y)


def report(name: str, p: np.ndarray, y: np.ndarray, classes: list[str], extra: str = "") -> dict:
    from visgrasp.material.train import metrics

    m = metrics(p, y, classes)
    per = " ".join(f"{c[:4]} {v['recall']:.3f}" for c, v in m["per_class"].items())
    print(
        f"{name:46s} mean/class {m['mean_class_accuracy']:.3f} acc {m['accuracy']:.3f} "
        f"ECE {m['ece']:.3f} NLL {m['nll']:.3f} | {per} {extra}"
    )
    return m


def _blank_uniform(p: np.ndarray, blank: np.ndarray) -> np.ndarray:
    p = p.copy()
    p[blank] = 1.0 / p.shape[1]
    return p


L2_GRID = [1e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0]
W_GRID = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0, 1.25, 1.5, 2.0]


def build_variants(d: dict, T_ship: float):
    """Each variant: a function split -> uncalibrated logits (N, K), and its chosen settings.
    Settings are chosen on val by mean per-class accuracy (ties: lower NLL); then T on val."""
    from visgrasp.material.train import metrics

    classes = [str(c) for c in d["classes"]]
    k = len(classes)
    ytr, yva = d["train_y"], d["val_y"]

    def score(z):
        p = softmax(z)
        m = metrics(p, yva, classes)
        return (m["mean_class_accuracy"], -m["nll"])

    variants: dict[str, dict] = {}
    variants["shipped alone"] = {"z": lambda s: d[f"{s}_z"] / T_ship, "note": f"T {T_ship:.3f}"}
    variants["shipped + hflip TTA (mean logits)"] = {
        "z": lambda s: (d[f"{s}_z"] + d[f"{s}_zflip"]) / (2 * T_ship),
        "note": "",
    }
    # linear probes on the ImageNet features alone
    probes = {}
    for feat in ("feat", "logp"):
        sc = Scaler(d[f"train_{feat}"])
        best = None
        for l2 in L2_GRID:
            w, b = fit_logreg(sc(d[f"train_{feat}"]), ytr, k, l2)
            s_ = score(sc(d[f"val_{feat}"]) @ w + b)
            if best is None or s_ > best[0]:
                best = (s_, l2, w, b)
        _, l2, w, b = best
        probes[feat] = (sc, w, b)
        variants[f"probe: ImageNet {'pooled 1280' if feat == 'feat' else 'log-probs 1000'}"] = {
            "z": (lambda s, sc=sc, w=w, b=b, feat=feat: sc(d[f"{s}_{feat}"]) @ w + b),
            "note": f"L2 {l2:g}",
        }
    # stacked: logit sum, material logits / T + weight * probe logits
    for feat in ("feat", "logp"):
        sc, w, b = probes[feat]
        zp = {s: sc(d[f"{s}_{feat}"]) @ w + b for s in ("train", "val", "test", "object")}
        best = None
        for wt in W_GRID:
            s_ = score(d["val_z"] / T_ship + wt * zp["val"])
            if best is None or s_ > best[0]:
                best = (s_, wt)
        wt = best[1]
        variants[f"stack: logit sum, probe on {feat}"] = {
            "z": (lambda s, wt=wt, zp=zp: d[f"{s}_z"] / T_ship + wt * zp[s]),
            "note": f"weight {wt:g}",
        }
    # stacked: logistic regression on [material logits, ImageNet features]
    for feat in ("feat", "logp"):
        xtr = np.concatenate([d["train_z"] / T_ship, d[f"train_{feat}"]], 1)
        sc = Scaler(xtr)
        sc.mu[:k] = 0.0
        sc.sd[:k] = 1.0  # the logits stay in their own units
        best = None
        for l2 in L2_GRID:
            w, b = fit_logreg(sc(xtr), ytr, k, l2)
            xva = np.concatenate([d["val_z"] / T_ship, d[f"val_{feat}"]], 1)
            s_ = score(sc(xva) @ w + b)
            if best is None or s_ > best[0]:
                best = (s_, l2, w, b)
        _, l2, w, b = best
        variants[f"stack: logreg on [logits, {feat}]"] = {
            "z": (
                lambda s, sc=sc, w=w, b=b, feat=feat: (
                    sc(np.concatenate([d[f"{s}_z"] / T_ship, d[f"{s}_{feat}"]], 1)) @ w + b
                )
            ),
            "note": f"L2 {l2:g}",
        }
    for v in variants.values():
        v["T"] = fit_temperature(v["z"]("val"), yva)
    return classes, variants


def cmd_fit(a) -> int:
    from visgrasp.material.classifier import MaterialClassifier

    d = dict(np.load(a.features, allow_pickle=False))
    T_ship = MaterialClassifier.default().temperature
    classes, variants = build_variants(d, T_ship)
    print(f"val split ({len(d['val_y'])} photos), fitted on train ({len(d['train_y'])}):")
    ranking = []
    for name, v in variants.items():
        z = v["z"]("val")
        for cal, t in (("", 1.0), (", T on val", v["T"])):
            p = _blank_uniform(softmax(z / t), d["val_blank"])
            m = report(name + cal, p, d["val_y"], classes, f"({v['note']}, T {t:.3f})")
            if cal:
                ranking.append((m["mean_class_accuracy"], -m["nll"], name))
    if a.train_fit:
        print("train split (fit data, for the record):")
        for name, v in variants.items():
            report(name, softmax(v["z"]("train") / v["T"]), d["train_y"], classes)
    ranking.sort(reverse=True)
    pick = ranking[0][2]
    print(f"pre-registered pick (val mean per-class, ties lower val NLL): {pick}")
    if a.heldout:
        if a.heldout not in variants:
            raise SystemExit(f"unknown variant {a.heldout!r}; one of {list(variants)}")
        names = [a.heldout] if a.heldout == "shipped alone" else ["shipped alone", a.heldout]
        for name in names:
            v = variants[name]
            t = 1.0 if name == "shipped alone" else v["T"]
            p = _blank_uniform(softmax(v["z"]("test") / t), d["test_blank"])
            report(f"HELD-OUT test: {name}", p, d["test_y"], classes, f"(T {t:.3f})")
            po = softmax(v["z"]("object") / t)
            report(f"HELD-OUT whole-object, centre: {name}", po, d["object_y"], classes)
            if a.dump:
                np.save(f"{a.dump}-{name.split(':')[0].replace(' ', '_')}.npy", p)
        if a.heldout != "shipped alone":
            changes(d, variants, a.heldout, "test", classes)
    changes(d, variants, pick, "val", classes)
    return 0


def changes(d: dict, variants: dict, name: str, split: str, classes: list[str]) -> None:
    """Photos of a split that ``name`` reads right and the shipped file wrong (fixed), and the
    reverse (broken), by file-name source and true class."""
    from collections import Counter

    from visgrasp.material.realdata import source_of

    if name == "shipped alone":
        return
    y = d[f"{split}_y"]
    a = softmax(variants["shipped alone"]["z"](split)).argmax(1) == y
    b = softmax(variants[name]["z"](split)).argmax(1) == y
    for what, sel in (("fixed", b & ~a), ("broken", a & ~b)):
        c = Counter(
            f"{source_of(n.split('/')[1])} {classes[t]}"
            for n, t in zip(d[f"{split}_names"][sel], y[sel])
        )
        print(f"{split} {what} by {name}: {int(sel.sum())} {dict(sorted(c.items()))}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("features")
    f.add_argument("--out", required=True)
    f.add_argument("--real", default=None)
    f.add_argument("--threads", type=int, default=1)
    g = sub.add_parser("fit")
    g.add_argument("features")
    g.add_argument("--heldout", default=None, metavar="VARIANT")
    g.add_argument("--train-fit", action="store_true")
    g.add_argument("--dump", default=None)
    a = p.parse_args(argv)
    return cmd_features(a) if a.cmd == "features" else cmd_fit(a)


if __name__ == "__main__":
    sys.exit(main())
