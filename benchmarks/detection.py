"""Detection benchmark: recall, precision and R_s of the default detector with and without the
marker ROI and rotation TTA, on FPV renders and on real photos, plus latency; writes "detection".

Usage: python benchmarks/detection.py [--n 60] [--seed 2000] [--cache DIR] [--shared-data DIR]
       python benchmarks/detection.py --learned   # the learned FPV head beside / instead of the
                                                  # COCO SSD: writes section "detection-learned"
Real photos come from ../shared/data (or VISGRASP_SHARED_DATA), labelled in tests/data/real_photo_labels.json;
without that folder those rows are left out and the section says so.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from _report import stamp, write_section  # noqa: E402

from visgrasp.config import DetectorConfig  # noqa: E402
from visgrasp.detect.detector import SsdMobileNetDetector  # noqa: E402
from visgrasp.detect.multipass import MultiPassDetector  # noqa: E402
from visgrasp.eval.dataset import load_dataset  # noqa: E402
from visgrasp.eval.metrics import iou  # noqa: E402
from visgrasp.eval.runner import evaluate  # noqa: E402

LABELS = ROOT / "tests" / "data" / "real_photo_labels.json"
THRESHOLD = 0.75  # the paper's
NO_ZOOM = {"learned_zoom_passes": []}  # the union as it was before the head's zoom passes
# the union as it was before its fallbacks (full frame, the head's lower threshold) and the
# head's label on an SSD box of another known category
NO_FALLBACK = {
    "learned_relabel_known_iou": None,
    "learned_fallback_full_frame": "off",
    "learned_fallback_threshold": None,
}
# the union as it was before the rules for the e2e validation trials' detection failures: a cup's
# handle dropped, a cut box nearer the marker than all kept recovered from the whole frame, and
# the zoom passes' every category in the last resort
NO_RECOVER = {
    "cutlery_in_cup_share": None,
    "learned_recover_cut": "off",
    "learned_fallback_zoom_all": False,
}
# as before the photo check: photos without a marker get the SSD's passes alone, and the head's
# boxes on frames with a marker keep the head's category
NO_PHOTO_CHECK = {"photo_check": "off", "photo_check_head": False}


def variants(sides: float) -> dict[str, dict]:
    """Name -> DetectorConfig fields of every variant compared on the FPV sets."""
    tta = {"tta_rotations_deg": [90, 270]}
    return {
        "full frame (before)": {"roi": "off", "tta_rotations_deg": []},
        f"full + ROI {sides:g} sides": {
            "roi": "add",
            "roi_marker_sides": sides,
            "tta_rotations_deg": [],
        },
        f"ROI {sides:g} sides only": {
            "roi": "only",
            "roi_marker_sides": sides,
            "tta_rotations_deg": [],
        },
        "full + TTA 90/270 always": {"roi": "off", **tta, "tta_when": "always"},
        f"full + ROI {sides:g} + TTA 90/270 always": {
            "roi": "add",
            "roi_marker_sides": sides,
            **tta,
            "tta_when": "always",
        },
        f"ROI {sides:g} only + TTA 90/270 when empty": {
            "roi": "only",
            "roi_marker_sides": sides,
            **tta,
            "tta_when": "empty",
        },
        f"ROI {sides:g} only + TTA when empty, bowl/cup >= 0.5": {
            "roi": "only",
            "roi_marker_sides": sides,
            **tta,
            "tta_when": "empty",
            "class_thresholds": {"bowl": 0.5, "cup": 0.5},
        },
    }


def shared_data(arg: str | None) -> Path | None:
    for p in (arg, os.environ.get("VISGRASP_SHARED_DATA"), ROOT.parent / "shared" / "data"):
        if p and Path(p).is_dir():
            return Path(p)
    return None


def _multipass(base, fields: dict, threshold: float = THRESHOLD):
    cfg = DetectorConfig(score_threshold=threshold, **fields)
    if hasattr(base, "with_config"):  # a detector that runs its own passes
        return base.with_config(cfg)
    return MultiPassDetector(base, cfg)


def default_passes() -> dict:
    """The default config's pass fields (ROI, its size, the rotations and when they run)."""
    d = DetectorConfig()
    return {
        "roi": d.roi,
        "roi_marker_sides": d.roi_marker_sides,
        "tta_rotations_deg": list(d.tta_rotations_deg),
        "tta_when": d.tta_when,
    }


class _Gated:
    """The `ssd+learned-fpv` backend's detector, built for each benchmark config."""

    def __init__(self, ssd, learned, policy: str = "union", extra: dict | None = None):
        self.ssd, self.learned, self.policy = ssd, learned, policy
        self.extra = dict(extra or {})  # more DetectorConfig fields for this row

    def with_config(self, cfg: DetectorConfig):
        from visgrasp.detect.multipass import MarkerGatedUnion

        cfg = DetectorConfig(**{**cfg.model_dump(), "learned_policy": self.policy, **self.extra})
        return MarkerGatedUnion(self.ssd, self.learned, cfg)


def fpv_detection(ds, base, fields: dict) -> dict:
    """Object-level recall / precision over every annotated object (IoU >= 0.5, same category), target
    recall, and detect ms per frame; the ROI is placed on the annotated marker corners."""
    det = _multipass(base, fields)
    n_obj = n_found = n_det = n_tp = n_tgt = n_tgt_found = 0
    ms = []
    for ann in ds:
        img = ds.load_image(ann)
        corners = ann.marker.corners_px if ann.marker is not None else None
        t = time.perf_counter()
        dets = det.detect(img, marker_corners_px=corners)
        ms.append((time.perf_counter() - t) * 1000.0)
        used = set()
        for o in ann.objects:
            hit = None
            for j, d in enumerate(dets):
                if (
                    j not in used
                    and d.category == o.category
                    and iou(d.bbox_xyxy, o.bbox_xyxy) >= 0.5
                ):
                    hit = j
                    break
            n_obj += 1
            if hit is not None:
                used.add(hit)
                n_found += 1
            if o.is_target:
                n_tgt += 1
                n_tgt_found += hit is not None
        n_det += len(dets)
        n_tp += len(used)
    return {
        "recall": n_found / max(n_obj, 1),
        "precision": n_tp / n_det if n_det else float("nan"),
        "n_obj": n_obj,
        "n_det": n_det,
        "target_recall": n_tgt_found / max(n_tgt, 1),
        "detect_ms": float(np.median(ms)),
    }


def fpv_rs(ds, base, fields: dict) -> dict:
    r = evaluate(
        ds,
        "default",
        "bbox",
        material="given",
        detector_config=DetectorConfig(score_threshold=THRESHOLD, **fields),
        default_detector=_multipass(base, fields),
    )
    return {"r_s": r["r_s"], "outcomes": r["outcomes"]}


def photo_recall(data: Path, labels: dict, base, fields: dict, threshold: float) -> dict:
    """TrashNet whole-object photos: share whose true category is among the detections, share with a
    detection of another category, and what the detector calls the cans (no COCO category)."""
    det = _multipass(base, fields, threshold)
    found = wrong = n = 0
    cans: dict[str, int] = {}
    ms = []
    for p in labels["photos"]:
        img = cv2.imread(str(data / p["file"]))
        if img is None:
            raise SystemExit(f"cannot read {data / p['file']}")
        t0 = time.perf_counter()
        cats = {d.category for d in det.detect(img)}
        ms.append((time.perf_counter() - t0) * 1000.0)
        if p["category"] == "can":
            for c in cats or {"nothing"}:
                cans[c] = cans.get(c, 0) + 1
            continue
        n += 1
        found += p["category"] in cats
        wrong += bool(cats - {p["category"]})
    return {"n": n, "found": found, "wrong": wrong, "cans": cans, "ms": float(np.median(ms))}


def _hits(d, o) -> bool:
    """A detection of the object's category whose box holds the object's labelled point."""
    x, y = o["point_xy"]
    return (
        d.category == o["category"]
        and d.bbox_xyxy[0] <= x <= d.bbox_xyxy[2]
        and d.bbox_xyxy[1] <= y <= d.bbox_xyxy[3]
    )


def _count_object(o, dets, by_cat: dict[str, list[int]]) -> bool:
    ok = any(_hits(d, o) for d in dets)
    by_cat.setdefault(o["category"], [0, 0])
    by_cat[o["category"]][0] += ok
    by_cat[o["category"]][1] += 1
    return ok


def _count_false_positives(dets, objs, tally: dict[str, int]) -> None:
    for d in dets:
        tally["n_det"] += 1
        tally["fp"] += not any(_hits(d, o) for o in objs)


def scene_recall(data: Path, labels: dict, base, fields: dict, threshold: float) -> dict:
    """real-scenes: a labelled object is found when a detection of its category contains its point;
    a detection containing no labelled point of its category is counted as a false positive."""
    det = _multipass(base, fields, threshold)
    tally = {"n": 0, "found": 0, "n_det": 0, "fp": 0}
    by_cat: dict[str, list[int]] = {}
    for f, objs in labels["scenes"].items():
        img = cv2.imread(str(data / f))
        dets = det.detect(img)
        for o in objs:
            tally["found"] += _count_object(o, dets, by_cat)
            tally["n"] += 1
        _count_false_positives(dets, objs, tally)
    return {**tally, "by_cat": by_cat}


def scene_recall_marker(
    data: Path,
    labels: dict,
    base,
    fields: dict,
    threshold: float,
    side_px: float = 17.0,
    offset_px: float = 50.0,
) -> dict:
    """real-scenes as the pipeline would see them with the glove beside each labelled object: the
    marker's corners (no marker is drawn) a square of `side_px` (a 2 cm marker at these scenes' scale)
    `offset_px` (about 6 cm) right of the object's point. Same counting as `scene_recall`, per object."""
    det = _multipass(base, fields, threshold)
    tally = {"n": 0, "found": 0, "n_det": 0, "fp": 0}
    by_cat: dict[str, list[int]] = {}
    for f, objs in labels["scenes"].items():
        img = cv2.imread(str(data / f))
        for o in objs:
            x, y = o["point_xy"]
            mx, s = x + offset_px, side_px / 2.0
            dets = det.detect(
                img,
                marker_corners_px=[
                    (mx - s, y - s),
                    (mx + s, y - s),
                    (mx + s, y + s),
                    (mx - s, y + s),
                ],
            )
            tally["found"] += _count_object(o, dets, by_cat)
            tally["n"] += 1
            _count_false_positives(dets, objs, tally)
    return {**tally, "by_cat": by_cat}


def coffee(base, fields: dict, threshold: float) -> str:
    from skimage import data as skdata

    img = cv2.cvtColor(skdata.coffee(), cv2.COLOR_RGB2BGR)
    cups = [d for d in _multipass(base, fields, threshold).detect(img) if d.category == "cup"]
    return f"cup {max(d.score for d in cups):.2f}" if cups else "no cup"


def pipeline_latency(fields: dict, runs: int = 20, backend: str | None = None) -> dict:
    """Warm per-frame total of the whole pipeline on the shipped demo frame (median, ms)."""
    from importlib.resources import files

    from visgrasp.config import PipelineConfig
    from visgrasp.pipeline import Pipeline
    from visgrasp.records import ImuReading

    data = files("visgrasp") / "data"
    img = cv2.imread(str(data / "demo_fpv.jpg"))
    imu = ImuReading.from_file(data / "demo_imu.json")
    cfg = PipelineConfig()
    cfg.detector = DetectorConfig(**fields, **({"backend": backend} if backend else {}))
    pipe = Pipeline(cfg)
    pipe.run(img, imu)
    tot, det = [], []
    for _ in range(runs):
        r = pipe.run(img, imu)
        tot.append(r.timings_ms["total"])
        det.append(r.timings_ms["detect"])
    return {
        "total": float(np.median(tot)),
        "detect": float(np.median(det)),
        "target": r.target.category if r.target else None,
    }


def _pct(a, b) -> str:
    return f"{100.0 * a / b:.1f}% ({a}/{b})" if b else "n/a"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=60, help="images in the fresh rendered set")
    ap.add_argument(
        "--seed", type=int, default=2000, help="its first seed (the committed set uses 0-29)"
    )
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "visgrasp-detect-bench"))
    ap.add_argument("--shared-data", default=None)
    ap.add_argument("--roi-sides", type=float, default=DetectorConfig().roi_marker_sides)
    ap.add_argument(
        "--sweep", action="store_true", help="also sweep the ROI size on the committed set"
    )
    ap.add_argument(
        "--learned",
        action="store_true",
        help="compare the learned FPV head with the SSD (section detection-learned)",
    )
    args = ap.parse_args()
    if args.learned:
        return learned_main(args)

    base = SsdMobileNetDetector(
        DetectorConfig(score_threshold=0.0)
    )  # variants threshold themselves
    var = variants(args.roi_sides)

    committed = load_dataset(ROOT / "tests" / "data" / "fpv")
    cache = Path(args.cache) / f"seed{args.seed}_n{args.n}"
    render_s = None
    if not (cache / "annotations.json").exists():
        from visgrasp.sim.render import render_dataset

        t = time.perf_counter()
        render_dataset(cache, args.n, args.seed, progress=False)
        render_s = (time.perf_counter() - t) / args.n
    rendered = load_dataset(cache)

    lines = [
        "## Detection: marker ROI and rotation TTA (`benchmarks/detection.py`)",
        "",
        stamp(),
        "",
        f"Detector: COCO SSD-MobileNetV2 (cv2.dnn, 300x300 input) at the paper's threshold {THRESHOLD}. "
        "R_s is Eq. 23 through the whole pipeline (marker, target selection; material given); TP/FP/miss in brackets. "
        "Object recall / precision count every annotated object (IoU >= 0.5 and the same category); the ROI is "
        "placed on the annotated marker corners there. Detect ms is the median per frame of the detect step alone.",
        "",
    ]
    default_cfg = DetectorConfig()
    lines.append(
        f"Default now: roi = {default_cfg.roi!r}, roi_marker_sides = {default_cfg.roi_marker_sides:g}, "
        f"tta_rotations_deg = {default_cfg.tta_rotations_deg}."
    )
    lines.append("")
    for label, ds in (
        (f"committed set (tests/data/fpv, {len(committed)})", committed),
        (f"fresh render (seeds {args.seed}-{args.seed + args.n - 1}, {len(rendered)})", rendered),
    ):
        lines += [
            f"**FPV {label}**",
            "",
            "| variant | R_s | object recall | object precision | target recall | detect ms |",
            "|---|---|---|---|---|---|",
        ]
        for name, fields in var.items():
            d = fpv_detection(ds, base, fields)
            r = fpv_rs(ds, base, fields)
            oc = r["outcomes"]
            lines.append(
                f"| {name} | {100 * r['r_s']:.1f}% ({oc.get('tp', 0)}/{oc.get('fp', 0)}/{oc.get('miss', 0)}) "
                f"| {100 * d['recall']:.1f}% | {100 * d['precision']:.1f}% (n={d['n_det']}) "
                f"| {100 * d['target_recall']:.1f}% | {d['detect_ms']:.0f} |"
            )
            print(label, name, r, d, file=sys.stderr)
        lines.append("")
    if render_s is not None:
        lines += [f"The fresh render took {render_s:.2f} s per image.", ""]

    if args.sweep:
        lines += [
            "**ROI size sweep** (committed set, ROI only, no TTA)",
            "",
            "| marker sides | R_s | object recall | object precision |",
            "|---|---|---|---|",
        ]
        for s in (12, 15, 18, 22):
            f = {"roi": "only", "roi_marker_sides": float(s), "tta_rotations_deg": []}
            d, r = fpv_detection(committed, base, f), fpv_rs(committed, base, f)
            lines.append(
                f"| {s} | {100 * r['r_s']:.1f}% | {100 * d['recall']:.1f}% | {100 * d['precision']:.1f}% |"
            )
        lines.append("")

    data = shared_data(args.shared_data)
    labels = json.loads(LABELS.read_text())
    photo_vars = {
        "full frame (before)": {"tta_rotations_deg": []},
        "full + TTA 90/270 always": {"tta_rotations_deg": [90, 270], "tta_when": "always"},
        "full + TTA 90/270 when empty": {"tta_rotations_deg": [90, 270], "tta_when": "empty"},
        "full + TTA 90/180/270 when empty": {
            "tta_rotations_deg": [90, 180, 270],
            "tta_when": "empty",
        },
        "full + TTA 90/270 when empty, bowl/cup >= 0.5": {
            "tta_rotations_deg": [90, 270],
            "tta_when": "empty",
            "class_thresholds": {"bowl": 0.5, "cup": 0.5},
        },
    }
    if data is None:
        lines += ["Real photos: ../shared/data not found, rows left out.", ""]
    else:
        lines += [
            "**Real photos** (no marker in them, so no ROI). TrashNet whole-object photos of bottles and wine "
            "glasses (hand-labelled in `tests/data/real_photo_labels.json`): photos whose true category is among the "
            "detections, and photos with a detection of another category. real-scenes: labelled mugs, cups, bowls "
            "and bottles found (a detection of the category containing the object's labelled point), and detections "
            'that contain no labelled object of their category. "Marker beside each object": the same scenes as the '
            "pipeline would run them with the glove next to each labelled object in turn: ROI only (18 sides) around "
            "a 17 px marker square (2 cm at these scenes' scale) 50 px right of the object (the corners are given; no "
            "marker is drawn); counted per object.",
            "",
            "| variant | threshold | TrashNet: true category found | TrashNet: another category | real-scenes: found | real-scenes: unmatched detections | real-scenes, marker beside each object (ROI only + the row's TTA): found | unmatched | coffee.png |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        can_notes = []
        for thr in (THRESHOLD, 0.5):
            for name, fields in photo_vars.items():
                if thr != THRESHOLD and "bowl/cup" in name:
                    continue
                p = photo_recall(data, labels, base, fields, thr)
                s = scene_recall(data, labels, base, fields, thr)
                m = scene_recall_marker(data, labels, base, {**fields, "roi": "only"}, thr)
                cats = ", ".join(f"{c} {f}/{t}" for c, (f, t) in sorted(s["by_cat"].items()))
                mcats = ", ".join(f"{c} {f}/{t}" for c, (f, t) in sorted(m["by_cat"].items()))
                lines.append(
                    f"| {name} | {thr:g} | {_pct(p['found'], p['n'])} | {_pct(p['wrong'], p['n'])} "
                    f"| {_pct(s['found'], s['n'])} ({cats}) | {_pct(s['fp'], s['n_det'])} "
                    f"| {_pct(m['found'], m['n'])} ({mcats}) | {_pct(m['fp'], m['n_det'])} | {coffee(base, fields, thr)} |"
                )
                can_notes.append(
                    f"{name} @ {thr:g}: "
                    + ", ".join(f"{k} {v}" for k, v in sorted(p["cans"].items()))
                )
                print(name, thr, p, s, file=sys.stderr)
        lines += [
            "",
            "What it calls the 4 whole cans (no COCO category; not in the recall): "
            + "; ".join(can_notes)
            + ".",
            "",
        ]

    load0 = os.getloadavg()[0]
    rows = []
    for name, fields in var.items():
        lat = pipeline_latency(fields)
        rows.append(f"| {name} | {lat['detect']:.0f} | {lat['total']:.0f} | {lat['target']} |")
    lines += [
        "**Latency**: warm pipeline total on the shipped demo frame (median of 20 runs, shipped material "
        "classifier, ms). Before this work: full frame only. The machine's 1-minute load average was "
        f"{load0:.1f} before and {os.getloadavg()[0]:.1f} after these runs (other jobs share its cores), so compare "
        "the rows with each other; the `pipeline-latency` section has the figures of a quiet machine.",
        "",
        "| variant | detect ms | total ms | target |",
        "|---|---|---|---|",
        *rows,
    ]
    write_section("detection", "\n".join(lines))
    print("\n".join(lines))
    return 0


def _fresh(args) -> object:
    cache = Path(args.cache) / f"seed{args.seed}_n{args.n}"
    if not (cache / "annotations.json").exists():
        from visgrasp.sim.render import render_dataset

        render_dataset(cache, args.n, args.seed, progress=False)
    return load_dataset(cache)


def _fmt_thr(t: float | None) -> str:
    return f"{THRESHOLD} (the SSD's)" if t is None else f"{t:g}"


def learned_main(args) -> int:
    """SSD alone (today's default passes), the learned FPV head alone, and both pooled by
    class-aware NMS: committed and fresh renders, real photos, the demo frame's latency."""
    from visgrasp.detect.learned import LearnedFpvDetector, UnionDetector
    from visgrasp.detect.multipass import floored, head_floor
    from visgrasp.weights import DETECTOR_DEFAULT, locate, sha256_of

    raw_cfg = DetectorConfig(score_threshold=0.0)
    ssd = SsdMobileNetDetector(raw_cfg)
    # the head keeps detections down to the union's fallback threshold and its zoom gate (the
    # lower of the two), as the factory builds it: with the fallback's floor alone the gate
    # never sees the ROI pass's spoons and forks under 0.2
    fb = head_floor(raw_cfg)
    learned = LearnedFpvDetector(floored(raw_cfg, fb) if fb is not None else raw_cfg)
    bases = {
        "COCO SSD (before)": (ssd, "ssd-mobilenet-v2"),
        "learned FPV head": (learned, "learned-fpv"),
        "SSD + learned head, pooled in every pass": (UnionDetector([ssd, learned], raw_cfg), None),
        "SSD + learned head in the marker ROI (`ssd+learned-fpv`)": (
            _Gated(ssd, learned),
            "ssd+learned-fpv",
        ),
        'the same, head first: the SSD only where the head keeps nothing (`"head-first"`)': (
            _Gated(ssd, learned, "head-first"),
            "ssd+learned-fpv:head-first",
        ),
        "`ssd+learned-fpv` without the head's zoom passes (before)": (
            _Gated(ssd, learned, extra=NO_ZOOM),
            "ssd+learned-fpv:union:no-zoom",
        ),
        "`ssd+learned-fpv` without the fallbacks and the known-category relabel (before)": (
            _Gated(ssd, learned, extra=NO_FALLBACK),
            "ssd+learned-fpv:union:no-fallback",
        ),
        "`ssd+learned-fpv` without the cup-handle, cut-recovery and zoom last-resort rules "
        "(before)": (
            _Gated(ssd, learned, extra=NO_RECOVER),
            "ssd+learned-fpv:union:no-recover",
        ),
        "`ssd+learned-fpv` without the photo check (before)": (
            _Gated(ssd, learned, extra=NO_PHOTO_CHECK),
            "ssd+learned-fpv:union:no-photo-check",
        ),
    }
    default = DetectorConfig()
    passes = default_passes()
    head = locate(DETECTOR_DEFAULT, check=False)
    committed = load_dataset(ROOT / "tests" / "data" / "fpv")
    rendered = _fresh(args)
    lines = [
        "## Detection: the learned FPV head (`benchmarks/detection.py --learned`)",
        "",
        stamp(),
        "",
        f"Head: `{head.name}` (sha256 `{sha256_of(head)[:16]}...`, weights/README.md), a "
        "CenterNet-style head on frozen EfficientNet-Lite0 features, trained on renders of other "
        "seeds (never the sets below). Every detector runs the default passes "
        f"(roi = {passes['roi']!r}, {passes['roi_marker_sides']:g} marker sides, TTA "
        f"{passes['tta_rotations_deg']} when empty) at the paper's threshold {THRESHOLD}, except "
        "the learned head wherever it runs alone or in the marker ROI: its own "
        f"`detector.learned_threshold` = {_fmt_thr(default.learned_threshold)} (chosen by R_s on "
        "the head's validation renders, weights/README.md), with its own per-class exceptions "
        f"`detector.learned_class_thresholds` = {default.learned_class_thresholds}; the head's "
        "scores are Platt-calibrated on validation renders, and its overlapping peaks of "
        f"`detector.learned_merge_groups` = {default.learned_merge_groups} are one detection "
        "scored by their sum (docs/detectors.md). Columns as in the section "
        'above. "Pooled in every pass": both detectors on every pass (full frame, ROI, '
        f'rotations), boxes pooled by class-aware NMS, both at {THRESHOLD}. "In the marker ROI": '
        "the SSD with its own "
        "passes, plus the head on the marker ROI only (upright), pooled the same way; without a "
        'marker it is the SSD alone. "Head first" (`detector.learned_policy`): the head\'s ROI '
        "pass alone when it keeps a detection, else the SSD's passes pooled with it. In these "
        "two the head's ROI is `detector.learned_roi_marker_sides` = "
        f"{default.learned_roi_marker_sides:g} marker sides, and an SSD box of a category the "
        "head lacks (vase) that the head sees as one of its own takes the head's category "
        f"(`detector.learned_relabel_unknown` = {default.learned_relabel_unknown}). "
        "The head's zoom passes (`detector.learned_zoom_passes` = "
        f"{[list(z) for z in default.learned_zoom_passes]}: marker sides, input long side px) "
        "run the head again on the marker ROI at a larger input and add only "
        f"{default.learned_zoom_categories or 'any category'} that the ROI pass did not find "
        "(docs/detectors.md). Where the head sees, surer, another of its categories on an SSD "
        "box (IoU >= `detector.learned_relabel_known_iou` = "
        f"{default.learned_relabel_known_iou}), the SSD box takes it; when no pass keeps "
        "anything, the SSD's passes and the head's run on the whole frame "
        f"(`detector.learned_fallback_full_frame` = {default.learned_fallback_full_frame!r}), "
        "then the head's detections down to `detector.learned_fallback_threshold` = "
        f"{default.learned_fallback_threshold} are kept, together with the zoom passes' "
        "detections of every category "
        f"(`detector.learned_fallback_zoom_all` = {default.learned_fallback_zoom_all}). A spoon, "
        "fork or knife box mostly inside a higher-scored cup's box and not above its top is "
        "the cup's handle and is dropped (`detector.cutlery_in_cup_share` = "
        f"{default.cutlery_in_cup_share}); where an ROI cut a box nearer the marker than every "
        "detection kept, the whole frame's boxes of that object are added "
        f"(`detector.learned_recover_cut` = {default.learned_recover_cut!r}). On photos "
        f"without a marker (`detector.photo_check` = {default.photo_check!r}) the SSD's boxes "
        f"of {default.photo_check_min_score} or more (every rotation) are cropped and "
        "classified by EfficientNet-Lite0's ImageNet classifier, and a box whose category's "
        "ImageNet classes sum to "
        f"`detector.photo_check_threshold` = {default.photo_check_threshold} or more is added "
        "as that category (detect/photo_check.py; frames with a marker never run it). The last "
        "four rows are the union without the zoom passes, without these fallbacks and that "
        "relabel, without the last three rules, and without the photo check (each row leaves "
        "the other rules on).",
        "",
    ]
    sets = (
        (f"committed set (tests/data/fpv, {len(committed)})", committed),
        (f"fresh render (seeds {args.seed}-{args.seed + args.n - 1}, {len(rendered)})", rendered),
    )
    for label, ds in sets:
        lines += [
            f"**FPV {label}**",
            "",
            "| detector | R_s | object recall | object precision | target recall | detect ms |",
            "|---|---|---|---|---|---|",
        ]
        for name, (base, _) in bases.items():
            d = fpv_detection(ds, base, passes)
            r = fpv_rs(ds, base, passes)
            oc = r["outcomes"]
            counts = f"{oc.get('tp', 0)}/{oc.get('fp', 0)}/{oc.get('miss', 0)}"
            lines.append(
                f"| {name} | {100 * r['r_s']:.1f}% ({counts}) | {100 * d['recall']:.1f}% "
                f"| {100 * d['precision']:.1f}% (n={d['n_det']}) "
                f"| {100 * d['target_recall']:.1f}% | {d['detect_ms']:.0f} |"
            )
            print(label, name, r, d, file=sys.stderr, flush=True)
        lines.append("")
    data = shared_data(args.shared_data)
    labels = json.loads(LABELS.read_text())
    if data is None:
        lines += ["Real photos: ../shared/data not found, rows left out.", ""]
    else:
        photo = {"tta_rotations_deg": [90, 270], "tta_when": "empty"}
        lines += [
            "**Real photos** (counted as in the section above; full frame + TTA 90/270 when "
            "empty; the marker-beside-each-object run with ROI only)",
            "",
            "| detector | TrashNet: true category found | TrashNet: another category "
            "| real-scenes: found | unmatched | marker beside each object: found | unmatched "
            "| coffee.png | TrashNet: detect ms per photo (median) |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for name, (base, _) in bases.items():
            p = photo_recall(data, labels, base, photo, THRESHOLD)
            s = scene_recall(data, labels, base, photo, THRESHOLD)
            m = scene_recall_marker(data, labels, base, {**photo, "roi": "only"}, THRESHOLD)
            cats = ", ".join(f"{c} {f}/{t}" for c, (f, t) in sorted(s["by_cat"].items()))
            mcats = ", ".join(f"{c} {f}/{t}" for c, (f, t) in sorted(m["by_cat"].items()))
            lines.append(
                f"| {name} | {_pct(p['found'], p['n'])} | {_pct(p['wrong'], p['n'])} "
                f"| {_pct(s['found'], s['n'])} ({cats}) | {_pct(s['fp'], s['n_det'])} "
                f"| {_pct(m['found'], m['n'])} ({mcats}) | {_pct(m['fp'], m['n_det'])} "
                f"| {coffee(base, photo, THRESHOLD)} | {p['ms']:.0f} |"
            )
            print(name, p, s, m, file=sys.stderr, flush=True)
        lines.append("")
    load0 = os.getloadavg()[0]
    rows = []
    for name, (_, backend) in bases.items():
        if backend is None:
            continue  # no backend builds it; its cost is the sum of both detectors per pass
        backend, _, policy = backend.partition(":")
        policy, _, zoom = policy.partition(":")
        extra = {"learned_policy": policy} if policy else {}
        extra.update(
            {
                "no-zoom": NO_ZOOM,
                "no-fallback": NO_FALLBACK,
                "no-recover": NO_RECOVER,
                "no-photo-check": NO_PHOTO_CHECK,
            }.get(zoom, {})
        )
        lat = pipeline_latency({**passes, **extra}, backend=backend)
        rows.append(f"| {name} | {lat['detect']:.0f} | {lat['total']:.0f} | {lat['target']} |")
    lines += [
        "**Latency**: warm pipeline on the shipped demo frame (median of 20 runs, ms; 1-minute "
        f"load average {load0:.1f} before, {os.getloadavg()[0]:.1f} after: compare rows with each "
        "other).",
        "",
        "| detector | detect ms | total ms | target |",
        "|---|---|---|---|",
        *rows,
    ]
    write_section("detection-learned", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
