"""Material benchmark: real held-out photos, object-level fusion, synthetic held-out set, FPV, latency.
Writes sections "material" and "real-photos-material" of docs/benchmarks.md: python benchmarks/material.py."""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from _report import stamp, write_section  # noqa: E402

# scikit-image's coffee.png (400 x 600): hand-drawn boxes of the visible materials.
COFFEE_BOXES = [
    ("cup, detector-style box (centre = coffee)", "ceramic", (175, 15, 410, 290)),
    ("cup wall (red glaze)", "ceramic", (200, 165, 330, 235)),
    ("saucer rim", "ceramic", (100, 260, 200, 340)),
    ("spoon bowl", "metal", (325, 235, 395, 325)),
    ("table, right", "wood", (450, 250, 590, 390)),
    ("table, left", "wood", (0, 60, 100, 200)),
]


def _table(rows: list[list[str]], head: list[str]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def held_out(clf, data: Path) -> tuple[str, dict]:
    import cv2

    from visgrasp.material.train import metrics

    files, ys = [], []
    for ci, c in enumerate(clf.classes):
        for f in sorted((data / "test" / c).glob("*.png")):
            files.append(f)
            ys.append(ci)
    if not files:
        raise SystemExit(f"no test images under {data / 'test'}")
    probs = np.stack([clf.probabilities(cv2.imread(str(f))) for f in files])
    y = np.array(ys)
    m = metrics(probs, y, clf.classes)
    kinds = {}
    for kind in ("patch", "object"):
        sel = np.array([kind in f.name for f in files])
        if sel.any():
            kinds[kind] = float((probs[sel].argmax(1) == y[sel]).mean())
    rows = [
        [c, f"{v['precision']:.3f}", f"{v['recall']:.3f}", str(v["n"])]
        for c, v in m["per_class"].items()
    ]
    cm = m["confusion"]
    cm_rows = [[clf.classes[i], *[str(x) for x in cm[i]]] for i in range(len(cm))]
    md = (
        f"**Held-out test split** ({len(files)} images of `{data}`: texture seeds that never appear in "
        f"training): accuracy **{m['accuracy']:.3f}** (full-frame patches "
        f"{kinds.get('patch', float('nan')):.3f}, object crops {kinds.get('object', float('nan')):.3f}); "
        f"NLL {m['nll']:.3f}, ECE {m['ece']:.3f} after temperature scaling (T = {clf.temperature:.3f}).\n\n"
        + _table(rows, ["class", "precision", "recall", "n"])
        + "\n\nConfusion (rows true, columns predicted):\n\n"
        + _table(cm_rows, ["true \\ pred", *clf.classes])
    )
    return md, m


def latency(clf, crf_repeats: int = 5) -> str:
    import cv2

    from visgrasp.material.crf import refine
    from visgrasp.records import Detection
    from visgrasp.sim.textures import render_texture

    tex = cv2.cvtColor(render_texture("wood", 17, (720, 1280)), cv2.COLOR_RGB2BGR)
    target = Detection(category="cup", bbox_xyxy=(400, 150, 800, 550))  # -> a 362 px crop
    for _ in range(5):
        clf.classify(tex, target)
    ts = []
    for _ in range(40):
        t0 = time.perf_counter()
        clf.classify(tex, target)
        ts.append((time.perf_counter() - t0) * 1000)
    box = clf.target_box(tex, target)
    crop = tex[box[1] : box[3], box[0] : box[2]]
    unary = clf.pixel_probabilities(clf.cam(crop), crop.shape[0])
    rgb = np.ascontiguousarray(crop[:, :, ::-1])
    cs = []
    for _ in range(crf_repeats):
        t0 = time.perf_counter()
        refine(unary, rgb, params=clf.crf)
        cs.append((time.perf_counter() - t0) * 1000)
    ss = []
    for _ in range(crf_repeats):
        t0 = time.perf_counter()
        clf.segment(tex, target)
        ss.append((time.perf_counter() - t0) * 1000)

    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    return (
        f"**Latency** (1280x720 image, 362x362 crop resized to {clf.input_size} px, torch threads "
        f"{_threads()}, load average {load} while measuring): classify median **{statistics.median(ts):.1f} ms** per crop "
        f"(p90 {np.percentile(ts, 90):.1f} ms, 40 runs; paper 228 ms on an E5-1260); dense CRF "
        f"({clf.crf.iterations} iterations, {len(clf.classes)} labels) on the {crop.shape[0]}x{crop.shape[1]} "
        f"crop median **{statistics.median(cs):.0f} ms**; full segment() (CAM + bicubic + CRF + overlay) "
        f"median {statistics.median(ss):.0f} ms."
    )


def _threads() -> int:
    import torch

    return torch.get_num_threads()


def coffee(clf) -> str:
    import cv2
    from skimage import data as skdata

    from visgrasp.records import Detection

    img = cv2.cvtColor(skdata.coffee(), cv2.COLOR_RGB2BGR)
    rows, right = [], 0
    for name, truth, box in COFFEE_BOXES:
        est = clf.classify(img, Detection(category="cup", bbox_xyxy=box))
        top = sorted(est.probabilities.items(), key=lambda kv: -kv[1])[:2]
        ok = est.label == truth
        right += ok
        rows.append(
            [
                name,
                truth,
                est.label,
                f"{est.confidence:.2f}",
                ", ".join(f"{k} {v:.2f}" for k, v in top),
                "yes" if ok else "no",
            ]
        )
    return (
        f"**Real photo** (scikit-image `coffee.png`, hand-drawn boxes, never trained on): "
        f"{right}/{len(rows)} correct.\n\n"
        + _table(rows, ["region", "truth", "predicted", "confidence", "top-2", "correct"])
    )


def fpv(clf, folder: Path) -> str:
    from visgrasp.eval.dataset import load_dataset
    from visgrasp.records import Detection

    ds = load_dataset(folder)
    counts = {
        "centre": [0, 0, 0, 0, 0],
        "tiles": [0, 0, 0, 0, 0],
    }  # tgt ok, tgt n, all ok, all n, low
    for im in ds:
        img = ds.load_image(im)
        for obj in im.objects:
            if not obj.material or obj.material not in clf.classes:
                continue
            mask = ds.object_mask(im, obj)
            det = Detection(category=obj.category, bbox_xyxy=obj.bbox_xyxy)
            for mode, est in (
                ("centre", clf.classify(img, det, mask=mask)),
                ("tiles", clf.classify_object(img, det, mask=mask)),
            ):
                c = counts[mode]
                ok = est.label == obj.material
                c[2] += ok
                c[3] += 1
                if obj.is_target:
                    c[0] += ok
                    c[1] += 1
                    c[4] += not clf.is_confident(est)
    if not counts["centre"][3]:
        return f"**FPV set** `{folder}`: no annotated objects with a material."
    shown = folder.resolve().relative_to(ROOT) if folder.resolve().is_relative_to(ROOT) else folder
    rows = [
        [
            mode,
            f"{c[0]}/{c[1]} = {c[0] / max(c[1], 1):.3f}",
            f"{c[2]}/{c[3]} = {c[2] / c[3]:.3f}",
            str(c[4]),
        ]
        for mode, c in counts.items()
    ]
    return (
        f"**FPV set** (`{shown}`, rendered scenes whose objects wear test-split textures; paper 96%). "
        "Crops use the run-time policy with the annotated object masks (an off-object box centre moves "
        "onto the object; tiles must lie 60% on the mask).\n\n"
        + _table(
            rows,
            [
                "decision",
                "targets",
                "all annotated objects",
                f"targets below min_confidence {clf.config.min_confidence}",
            ],
        )
    )


def _fg_box(img) -> tuple[int, int, int, int]:
    """A detector-like box of the object on a plain board (TrashNet): the pixels that differ from
    the border's median colour, cleaned by opening; the whole image when nothing stands out."""
    import cv2

    h, w = img.shape[:2]
    lab = cv2.cvtColor(cv2.GaussianBlur(img, (5, 5), 0), cv2.COLOR_BGR2LAB).astype(np.float32)
    border = np.concatenate(
        [
            lab[:4].reshape(-1, 3),
            lab[-4:].reshape(-1, 3),
            lab[:, :4].reshape(-1, 3),
            lab[:, -4:].reshape(-1, 3),
        ]
    )
    d = np.linalg.norm(lab - np.median(border, axis=0), axis=2)
    fg = cv2.morphologyEx((d > 18).astype(np.uint8), cv2.MORPH_OPEN, np.ones((7, 7), np.uint8))
    ys, xs = np.nonzero(fg)
    if len(xs) < 0.01 * h * w:
        return 0, 0, w, h
    x0, x1 = np.percentile(xs, [1, 99])
    y0, y1 = np.percentile(ys, [1, 99])
    return int(x0), int(y0), int(x1) + 1, int(y1) + 1


def real_split(clf, root: Path, split: str = "test"):
    """The held-out (test) split of materials-real: the training command's deterministic split."""
    from visgrasp.material.train import TrainConfig, discover

    classes, splits = discover(root, TrainConfig(classes=list(clf.classes)))
    return splits[split]


def whole_image_probs(clf, items) -> tuple[np.ndarray, np.ndarray]:
    """Probabilities (rows in `clf.classes` order) and labels of (file, class index) items, each
    photo seen as the pipeline sees a target whose box is the whole image."""
    import cv2

    from visgrasp.records import Detection

    probs, ys = [], []
    for f, y in items:
        img = cv2.imread(str(f))
        h, w = img.shape[:2]
        est = clf.classify(img, Detection(category="object", bbox_xyxy=(0, 0, w, h)))
        probs.append([est.probabilities[c] for c in clf.classes])
        ys.append(y)
    return np.array(probs), np.array(ys)


def val_splits(clf, root: Path, synth: Path | None) -> str:
    """The validation figures `visgrasp train material` chooses on, for any checkpoint through the
    run-time crop (box = the image): the real val split (312 photos) and a synthetic set's val/.
    The real val loss is the class-balanced NLL of the uncalibrated logits (T * log p)."""
    from visgrasp.material.train import balanced_nll, metrics

    lines = []
    sets = [("real val", real_split(clf, root, "val"))]
    if synth is not None:
        sets.append(
            (
                "synthetic val",
                [
                    (f, ci)
                    for ci, c in enumerate(clf.classes)
                    for f in sorted((synth / "val" / c).glob("*.png"))
                ],
            )
        )
    for name, items in sets:
        p, y = whole_image_probs(clf, items)
        m = metrics(p, y, clf.classes)
        loss = balanced_nll(clf.temperature * np.log(np.clip(p, 1e-12, None)), y)
        per = " ".join(f"{c} {v['recall']:.2f}" for c, v in m["per_class"].items())
        lines.append(
            f"{name} ({len(y)}): loss {loss:.3f} mean per-class {m['mean_class_accuracy']:.3f} "
            f"acc {m['accuracy']:.3f} ECE {m['ece']:.3f} NLL {m['nll']:.3f} ({per})"
        )
    return "\n".join(lines)


def real_heldout(clf, root: Path, label: str = "", dump: str | None = None) -> tuple[str, dict]:
    """Whole held-out photos through the run-time crop policy (box = the image)."""
    from visgrasp.material.realdata import source_of
    from visgrasp.material.train import metrics

    items = real_split(clf, root)
    probs, y = whole_image_probs(clf, items)
    srcs = np.array([source_of(f) for f, _ in items])
    if dump:
        import json

        Path(dump).write_text(
            json.dumps(
                {
                    f"{f.parent.name}/{f.name}": [float(v) for v in p]
                    for (f, _), p in zip(items, probs)
                },
                indent=0,
            )
        )
    m = metrics(probs, y, clf.classes)
    pred = probs.argmax(1)
    rows = [
        [c, f"{v['recall']:.3f}", f"{v['precision']:.3f}", str(v["n"])]
        for c, v in m["per_class"].items()
    ]
    src_rows = []
    for src in sorted(set(srcs)):
        for ci, c in enumerate(clf.classes):
            sel = (srcs == src) & (y == ci)
            if sel.any():
                src_rows.append([src, c, f"{(pred[sel] == ci).mean():.3f}", str(int(sel.sum()))])
    cm = m["confusion"]
    cm_rows = [[clf.classes[i], *[str(x) for x in cm[i]]] for i in range(len(cm))]
    md = (
        f"**Held-out real photos{label}** ({len(items)} photos of `materials-real`, the test split of the "
        "training command's deterministic split by class, source and object group; never used for any "
        f"choice): mean per-class accuracy **{m['mean_class_accuracy']:.3f}**, accuracy {m['accuracy']:.3f}, "
        f"ECE **{m['ece']:.3f}** (15 bins, T = {clf.temperature:.3f}), NLL {m['nll']:.3f}. Each photo is "
        "classified as the pipeline would, with the box = the whole photo (the run-time centre crop).\n\n"
        + _table(rows, ["class", "recall (accuracy)", "precision", "n"])
        + "\n\nPer source:\n\n"
        + _table(src_rows, ["source", "class", "accuracy", "n"])
        + "\n\nConfusion (rows true, columns "
        "predicted):\n\n" + _table(cm_rows, ["true \\ pred", *clf.classes])
    )
    return md, m


def fusion(clf, root: Path, per_class: int = 40) -> str:
    """Centre crop vs the object-level decision on held-out photos of whole objects (at most
    ``per_class`` per class, the first by file name, to bound the run time)."""
    import cv2

    from visgrasp.material.classifier import fuse
    from visgrasp.material.realdata import source_of
    from visgrasp.material.train import metrics
    from visgrasp.records import Detection

    items = [
        (f, y)
        for f, y in real_split(clf, root)
        if source_of(f) == "trashnet" or "_object_" in f.name
    ]
    items = [
        it for c in range(len(clf.classes)) for it in [x for x in items if x[1] == c][:per_class]
    ]
    res = {"centre": [], "tiles, mean": [], "tiles, log-mean": []}
    ys = []
    for f, y in items:
        img = cv2.imread(str(f))
        h, w = img.shape[:2]
        box = _fg_box(img) if source_of(f) == "trashnet" else (0, 0, w, h)
        det = Detection(category="object", bbox_xyxy=box)
        boxes = clf.object_boxes(img, det)
        crops = [img[b[1] : b[3], b[0] : b[2]] for b in boxes]
        p = clf.batch_probabilities(crops)
        res["centre"].append(p[0])
        res["tiles, mean"].append(fuse(p, "mean"))
        res["tiles, log-mean"].append(fuse(p, "logmean"))
        ys.append(y)
    y = np.array(ys)
    rows = []
    for name, ps in res.items():
        m = metrics(np.array(ps), y, clf.classes)
        low = float((np.array(ps).max(1) < clf.config.min_confidence).mean())
        rows.append(
            [
                name,
                f"{m['mean_class_accuracy']:.3f}",
                f"{m['accuracy']:.3f}",
                f"{m['ece']:.3f}",
                f"{low:.1%}",
            ]
        )
    # latency of one centre crop vs one batch of centre + tiles
    img = cv2.imread(str(items[0][0]))
    det = Detection(category="object", bbox_xyxy=_fg_box(img))
    t1, t5 = [], []
    for _ in range(3):
        clf.classify(img, det), clf.classify_object(img, det)
    for _ in range(20):
        t0 = time.perf_counter()
        clf.classify(img, det)
        t1.append((time.perf_counter() - t0) * 1000)
        t0 = time.perf_counter()
        clf.classify_object(img, det)
        t5.append((time.perf_counter() - t0) * 1000)
    n_crops = len(clf.object_boxes(img, det))
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    classes = sorted({clf.classes[v] for v in y})
    return (
        f"**Object-level decision** ({len(items)} held-out photos of whole objects: TrashNet with a "
        "box around the object on its board, FMD 'object' photos with the whole photo as the box; "
        f"classes {', '.join(classes)}): the centre crop alone against the centre plus up to "
        f"{clf.config.tiles} tiles inside the box, fused. 'Fallback' is the share under min_confidence "
        f"{clf.config.min_confidence}, where the pipeline plans for the conservative material.\n\n"
        + _table(rows, ["decision", "mean per-class accuracy", "accuracy", "ECE", "fallback"])
        + f"\n\nLatency on one such photo: centre crop median {statistics.median(t1):.1f} ms, centre + "
        f"tiles ({n_crops} crops in one batch) median {statistics.median(t5):.1f} ms (torch threads "
        f"{_threads()}, load average {load} while measuring)."
    )


def onnx_latency(checkpoints: list[tuple[str, Path]], threads: int, rounds: int = 30) -> str:
    """ONNX Runtime ms per crop of each checkpoint (one 224-px crop, ``batch_probabilities``),
    measured interleaved (A, B, A, B, ...) so that the machine's load hits every file alike."""
    import cv2

    from visgrasp.material import runtime
    from visgrasp.sim.textures import render_texture

    crop = cv2.cvtColor(render_texture("wood", 17, (362, 362)), cv2.COLOR_RGB2BGR)
    clfs = []
    for name, path in checkpoints:
        clf = runtime.load(path, backend="onnxruntime", threads=threads)
        for _ in range(5):
            clf.batch_probabilities([crop])
        clfs.append((name, clf))
    times: dict[str, list[float]] = {name: [] for name, _ in clfs}
    for _ in range(rounds):
        for name, clf in clfs:
            t0 = time.perf_counter()
            clf.batch_probabilities([crop])
            times[name].append((time.perf_counter() - t0) * 1000)
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    rows = [
        [
            f"`{name}`",
            clf.meta.backbone,
            f"{clf.input_size}",
            f"{statistics.median(times[name]):.1f}",
        ]
        for name, clf in clfs
    ]
    return (
        "ONNX Runtime, one crop, interleaved over the files:\n\n"
        + _table(rows, ["checkpoint", "backbone", "input px", "median ms per crop"])
        + f"\n\n({rounds} rounds, ONNX Runtime threads {threads}, load average {load} while "
        "measuring.)"
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--data", help="material set folder with test/ (default: generate the test split)"
    )
    p.add_argument("--checkpoint", help="checkpoint to measure (default: the shipped weights)")
    p.add_argument("--fpv", default=str(ROOT / "tests" / "data" / "fpv"))
    p.add_argument("--threads", type=int, default=2)
    p.add_argument(
        "--real",
        default=None,
        help="materials-real folder (default: ../shared/data/materials-real)",
    )
    p.add_argument(
        "--compare",
        action="append",
        default=[],
        metavar="CKPT",
        help="only time the measured checkpoint and these on ONNX Runtime, interleaved, and "
        "write section material-backbone-latency (repeatable)",
    )
    p.add_argument("--no-write", action="store_true", help="print only")
    p.add_argument(
        "--only-real",
        action="store_true",
        help="only the held-out real photos (implies --no-write)",
    )
    p.add_argument(
        "--dump", default=None, help="write per-photo probabilities of the real held-out split here"
    )
    p.add_argument(
        "--val-splits",
        nargs="?",
        const="",
        default=None,
        metavar="SYNTH_DIR",
        help="only the validation figures: real val split, and SYNTH_DIR/val when given "
        "(implies --no-write)",
    )
    a = p.parse_args(argv)
    import torch

    torch.set_num_threads(a.threads)
    from visgrasp.material.classifier import MaterialClassifier

    clf = (
        MaterialClassifier.from_checkpoint(a.checkpoint)
        if a.checkpoint
        else MaterialClassifier.default()
    )
    if a.compare:
        from visgrasp import weights as W

        main_ck = Path(a.checkpoint) if a.checkpoint else W.locate(W.MATERIAL_DEFAULT)
        table = onnx_latency(
            [(main_ck.name, main_ck)] + [(Path(c).name, Path(c)) for c in a.compare], a.threads
        )
        text = (
            "## Material classifier: backbones on ONNX Runtime (`benchmarks/material.py "
            "--compare`)\n\n" + stamp() + "\n\n" + table + "\n"
        )
        print(text)
        if not a.no_write:
            write_section("material-backbone-latency", text)
        return 0
    if a.val_splits is not None:
        from visgrasp.material.realdata import shared_data_dir

        real = Path(a.real) if a.real else shared_data_dir() / "materials-real"
        print(val_splits(clf, real, Path(a.val_splits) if a.val_splits else None))
        return 0
    if a.only_real:
        from visgrasp.material.realdata import shared_data_dir

        real = Path(a.real) if a.real else shared_data_dir() / "materials-real"
        print(real_heldout(clf, real, dump=a.dump)[0])
        return 0
    if a.data:
        data = Path(a.data)
    else:
        from visgrasp.sim.material_set import MaterialSetRecipe, generate

        data = Path(tempfile.mkdtemp(prefix="material_set_")) / "set"
        generate(data, MaterialSetRecipe(train_seeds=0, val_seeds=0, test_seeds=60))
    parts = [
        stamp(),
        f"Checkpoint: `{a.checkpoint or 'shipped default (weights/README.md)'}`, backbone "
        f"{clf.meta.backbone}, trained on: {clf.meta.data}",
    ]
    md, _ = held_out(clf, data)
    parts.append(md)
    parts.append(latency(clf))
    parts.append(coffee(clf))
    if (Path(a.fpv) / "annotations.json").is_file():
        parts.append(fpv(clf, Path(a.fpv)))
    else:
        parts.append(f"**FPV set**: `{a.fpv}` has no annotations.json; not measured.")
    text = "## Material recognition (`benchmarks/material.py`)\n\n" + "\n\n".join(parts) + "\n"
    print(text)
    from visgrasp.material.realdata import shared_data_dir

    real = Path(a.real) if a.real else shared_data_dir() / "materials-real"
    if real.is_dir():
        rparts = [
            stamp(),
            f"Checkpoint: `{a.checkpoint or 'shipped default (weights/README.md)'}`.",
        ]
        rparts.append(real_heldout(clf, real, dump=a.dump)[0])
        rparts.append(fusion(clf, real))
        rtext = (
            "## Real photos: material (`benchmarks/material.py`)\n\n" + "\n\n".join(rparts) + "\n"
        )
        print(rtext)
    else:
        rtext = None
        print(f"{real} not found: real-photo figures not measured")
    if not a.no_write:
        write_section("material", text)
        if rtext:
            write_section("real-photos-material", rtext)
    return 0


if __name__ == "__main__":
    sys.exit(main())
