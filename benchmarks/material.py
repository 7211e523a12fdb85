"""Material benchmark: held-out accuracy, per-class precision/recall, latency, real photos, FPV.
Writes section "material" of docs/benchmarks.md: python benchmarks/material.py [--data DIR]."""

from __future__ import annotations

import argparse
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
    rows = [[c, f"{v['precision']:.3f}", f"{v['recall']:.3f}", str(v["n"])] for c, v in m["per_class"].items()]
    cm = m["confusion"]
    cm_rows = [[clf.classes[i], *[str(x) for x in cm[i]]] for i in range(len(cm))]
    md = (f"**Held-out test split** ({len(files)} images of `{data}`: texture seeds that never appear in "
          f"training): accuracy **{m['accuracy']:.3f}** (full-frame patches "
          f"{kinds.get('patch', float('nan')):.3f}, object crops {kinds.get('object', float('nan')):.3f}); "
          f"NLL {m['nll']:.3f}, ECE {m['ece']:.3f} after temperature scaling (T = {clf.temperature:.3f}).\n\n"
          + _table(rows, ["class", "precision", "recall", "n"]) + "\n\nConfusion (rows true, columns predicted):\n\n"
          + _table(cm_rows, ["true \\ pred", *clf.classes]))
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
    crop = tex[box[1]:box[3], box[0]:box[2]]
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
    return (f"**Latency** (1280x720 image, 362x362 crop resized to {clf.input_size} px, torch threads "
            f"{_threads()}): classify median **{statistics.median(ts):.1f} ms** per crop "
            f"(p90 {np.percentile(ts, 90):.1f} ms, 40 runs; paper 228 ms on an E5-1260); dense CRF "
            f"({clf.crf.iterations} iterations, {len(clf.classes)} labels) on the {crop.shape[0]}x{crop.shape[1]} "
            f"crop median **{statistics.median(cs):.0f} ms**; full segment() (CAM + bicubic + CRF + overlay) "
            f"median {statistics.median(ss):.0f} ms.")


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
        rows.append([name, truth, est.label, f"{est.confidence:.2f}", ", ".join(f"{k} {v:.2f}" for k, v in top),
                     "yes" if ok else "no"])
    return (f"**Real photo** (scikit-image `coffee.png`, hand-drawn boxes; a synthetic-only training set "
            f"meets a real photo here): {right}/{len(rows)} correct.\n\n"
            + _table(rows, ["region", "truth", "predicted", "confidence", "top-2", "correct"]))


def fpv(clf, folder: Path) -> str:
    from visgrasp.eval.dataset import load_dataset
    from visgrasp.records import Detection

    ds = load_dataset(folder)
    tgt_ok = tgt_n = all_ok = all_n = 0
    low = 0
    for im in ds:
        img = ds.load_image(im)
        for obj in im.objects:
            if not obj.material or obj.material not in clf.classes:
                continue
            mask = ds.object_mask(im, obj)
            est = clf.classify(img, Detection(category=obj.category, bbox_xyxy=obj.bbox_xyxy), mask=mask)
            ok = est.label == obj.material
            all_ok += ok
            all_n += 1
            if obj.is_target:
                tgt_ok += ok
                tgt_n += 1
                low += not clf.is_confident(est)
    if not all_n:
        return f"**FPV set** `{folder}`: no annotated objects with a material."
    shown = folder.resolve().relative_to(ROOT) if folder.resolve().is_relative_to(ROOT) else folder
    return (f"**FPV set** (`{shown}`, rendered scenes whose objects wear test-split textures): targets "
            f"**{tgt_ok}/{tgt_n} = {tgt_ok / max(tgt_n, 1):.3f}** (paper 96%), all annotated objects "
            f"{all_ok}/{all_n} = {all_ok / all_n:.3f}; {low} targets below min_confidence "
            f"{clf.config.min_confidence} (the pipeline falls back to the conservative material there). "
            "Crops use the run-time policy with the annotated object masks (an off-object box centre moves "
            "onto the object).")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", help="material set folder with test/ (default: generate the test split)")
    p.add_argument("--checkpoint", help="checkpoint to measure (default: the shipped weights)")
    p.add_argument("--fpv", default=str(ROOT / "tests" / "data" / "fpv"))
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--no-write", action="store_true", help="print only")
    a = p.parse_args(argv)
    import torch

    torch.set_num_threads(a.threads)
    from visgrasp.material.classifier import MaterialClassifier

    clf = MaterialClassifier.from_checkpoint(a.checkpoint) if a.checkpoint else MaterialClassifier.default()
    if a.data:
        data = Path(a.data)
    else:
        from visgrasp.sim.material_set import MaterialSetRecipe, generate

        data = Path(tempfile.mkdtemp(prefix="material_set_")) / "set"
        generate(data, MaterialSetRecipe(train_seeds=0, val_seeds=0, test_seeds=60))
    parts = [stamp(), f"Checkpoint: `{a.checkpoint or 'shipped default (weights/README.md)'}`, backbone "
             f"{clf.meta.backbone}, trained on: {clf.meta.data}"]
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
    if not a.no_write:
        write_section("material", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
