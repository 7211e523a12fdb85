"""Runs the pipeline over an FPV set and scores every stage against the ground truth: R_s, mAP@0.5,
size and weight errors (Table 3 layout), material accuracy and confusion, per-stage latency.
"""

from __future__ import annotations

import math
import time
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..errors import ConfigError, MarkerError, NoTargetError, VisgraspError
from ..records import MATERIALS, Detection
from ..vocabulary import CONTAINERS
from .dataset import FpvDataset, ImageAnn
from .metrics import (
    Box,
    confusion_matrix,
    iou,
    mad,
    mape_pct,
    mean_average_precision,
    size_area_ape_pct,
)

DETECTORS = ("oracle", "default")
SIZINGS = ("bbox", "mask")
MATERIAL_MODES = ("auto", "given", "classifier")
IOU_THRESHOLD = 0.5


@dataclass
class ImageResult:
    """What the pipeline did on one image and how it compares with the truth."""

    file: str
    outcome: str  # "tp", "fp" or "miss" (Eq. 23)
    reason: str = ""
    target_name: str | None = None
    category: str | None = None
    predicted_category: str | None = None
    target_iou: float | None = None
    material_true: str | None = None
    material_pred: str | None = None
    material_source: str | None = None
    size_true_cm: tuple[float, float] | None = None
    size_pred_cm: tuple[float, float] | None = None
    size_ape_pct: float | None = None
    weight_true_g: float | None = None
    weight_pred_g: float | None = None
    weight_ape_pct: float | None = None
    weight_fill_given_g: float | None = (
        None  # the same shape x density model at the true fill level
    )
    weight_full_g: float | None = None  # the paper's protocol: every container full
    timings_ms: dict[str, float] = field(default_factory=dict)
    error: str | None = None


class _OracleDetector:
    """The ground-truth boxes (and masks) of the current image, as detections with score 1."""

    def __init__(self, with_masks: bool):
        self.with_masks = with_masks
        self.current: list[Detection] = []

    def set_image(self, ds: FpvDataset, ann: ImageAnn) -> None:
        dets = []
        for o in ann.objects:
            mask = None
            if self.with_masks:
                m = ds.object_mask(ann, o)
                if m is not None:
                    from ..records import MaskRLE

                    mask = o.mask_rle or MaskRLE.encode(m)
            dets.append(
                Detection(
                    category=o.category,
                    bbox_xyxy=o.bbox_xyxy,
                    score=1.0,
                    mask=mask,
                    source="oracle",
                )
            )
        self.current = dets

    def detect(self, image_bgr: np.ndarray) -> list[Detection]:
        return list(self.current)


def _pipeline(
    ds: FpvDataset,
    detector: str,
    sizing: str,
    material: str,
    score_threshold: float | None = None,
    world: str = "on",
    detector_config=None,
):
    from ..config import ArucoConfig, CameraConfig, PipelineConfig, SizingConfig
    from ..detect.sizing import ArucoSizer
    from ..pipeline import Pipeline

    cam = ds.annotations.camera
    cfg = PipelineConfig(
        camera=CameraConfig(
            width=cam.width,
            height=cam.height,
            fx=cam.fx,
            fy=cam.fy,
            cx=cam.cx,
            cy=cam.cy,
            dist=list(cam.dist),
        ),
        aruco=ArucoConfig(
            dictionary=ds.marker.dictionary,
            marker_id=ds.marker.marker_id,
            side_cm=ds.marker.side_cm,
        ),
        sizing=SizingConfig(method=sizing, world=world),
    )
    if detector_config is not None:
        cfg.detector = detector_config
    if score_threshold is not None:
        if not 0.0 <= score_threshold <= 1.0:
            raise ConfigError(f"score threshold must be in [0, 1], got {score_threshold}")
        cfg.detector = cfg.detector.model_copy(update={"score_threshold": score_threshold})
    oracle = _OracleDetector(with_masks=sizing == "mask") if detector == "oracle" else None
    # the pipeline itself runs GrabCut inside the box when the mask method has no detector mask
    sizer = ArucoSizer(cfg.aruco, ds.camera, cfg.sizing)
    pipe = Pipeline(
        cfg, detector=oracle, sizer=sizer, load_default_material_classifier=material != "given"
    )
    if material == "classifier" and pipe.material_classifier is None:
        raise ConfigError(
            "--material classifier: no material classifier is available "
            f"({pipe.material_load_note})"
        )
    return pipe, oracle, sizer


def _material_label(est) -> str | None:
    if est is None:
        return None
    if est.source == "conservative" and est.probabilities:
        return max(est.probabilities, key=est.probabilities.get)  # the classifier's own top class
    return est.label


def evaluate(
    ds: FpvDataset,
    detector: str = "oracle",
    sizing: str | None = None,
    material: str = "auto",
    progress: bool = False,
    limit: int | None = None,
    score_threshold: float | None = None,
    world: str = "on",
    detector_config=None,
    default_detector=None,
) -> dict[str, Any]:
    """Evaluate the pipeline on ``ds``; returns the report as a JSON-ready dict.

    ``score_threshold`` overrides the default detector's (the paper's 0.75; the learned FPV head
    keeps its own ``detector.learned_threshold``, which ``detector_config`` sets); ``detector_config``
    replaces the whole DetectorConfig of the "default" detector, and ``default_detector`` an
    already built detector for it (benchmarks share one loaded model across variants). Sizes are
    scored against each target's ``size_cm``, the object's own w x h; ``sizing`` None is the
    pipeline's own method (`SizingConfig.method`); ``world`` "off" measures
    masks in the marker plane instead of fitting them in the world (`SizingConfig.world`), for comparison.
    """
    if detector not in DETECTORS:
        raise ConfigError(f"unknown detector '{detector}'; choose from {DETECTORS}")
    if sizing is None:  # what the pipeline itself does
        from ..config import SizingConfig

        sizing = SizingConfig().method
    if sizing not in SIZINGS:
        raise ConfigError(f"unknown sizing '{sizing}'; choose from {SIZINGS}")
    if material not in MATERIAL_MODES:
        raise ConfigError(f"unknown material mode '{material}'; choose from {MATERIAL_MODES}")
    pipe, oracle, sizer = _pipeline(
        ds, detector, sizing, material, score_threshold, world, detector_config
    )
    if detector == "default" and default_detector is not None:
        pipe._detector = default_detector
    use_given = material == "given" or (material == "auto" and pipe.material_classifier is None)
    known_materials = set(pipe.config.known_materials())

    images = list(ds)[: limit or None]
    it = images
    if progress:
        try:
            from tqdm import tqdm

            it = tqdm(images, desc=f"eval {detector}/{sizing}", unit="img")
        except ImportError:  # the progress bar is optional
            pass
    results: list[ImageResult] = []
    gt_boxes: list[Box] = []
    det_boxes: list[Box] = []
    t_start = time.perf_counter()
    for k, ann in enumerate(it):
        img = ds.load_image(ann)
        if oracle is not None:
            oracle.set_image(ds, ann)
        tgt = ann.target
        given = (
            tgt.material
            if (use_given and tgt is not None and tgt.material in known_materials)
            else None
        )
        res = ImageResult(file=ann.file, outcome="miss")
        if tgt is not None:
            res.target_name, res.category = tgt.name or tgt.category, tgt.category
            res.material_true, res.size_true_cm, res.weight_true_g = (
                tgt.material,
                tgt.size_cm,
                tgt.weight_g,
            )
        out = None
        try:
            out = pipe.run(img, ann.imu, material=given)
        except (MarkerError, NoTargetError) as exc:
            res.reason = type(exc).__name__
            res.error = str(exc)
            out = getattr(exc, "partial", None)
        except VisgraspError as exc:  # a later stage failed: the detection is still scored
            res.error = f"{type(exc).__name__}: {exc}"
            out = getattr(exc, "partial", None)
        if out is not None:
            res.timings_ms = {k2: float(v) for k2, v in out.timings_ms.items()}
        dets = list(out.detections) if out is not None and out.detections else []
        if out is None or out.marker is None:  # for mAP only: the pipeline stopped before detection
            dets = oracle.detect(img) if oracle is not None else pipe.detector.detect(img)
        for o in ann.objects:
            gt_boxes.append(Box(k, o.category, o.bbox_xyxy))
        for d in dets:
            det_boxes.append(Box(k, d.category, d.bbox_xyxy, d.score))
        _score(res, out, ann, ds)
        if res.outcome == "tp" and out is not None:
            if out.size is not None and tgt is not None and tgt.size_cm is not None:
                res.size_pred_cm = (out.size.width_cm, out.size.height_cm)
                res.size_ape_pct = size_area_ape_pct(tgt.size_cm, res.size_pred_cm)
            if out.weight is not None and tgt is not None and tgt.weight_g is not None:
                res.weight_pred_g = out.weight.grams
                res.weight_ape_pct = abs(out.weight.grams - tgt.weight_g) / tgt.weight_g * 100.0
                if out.size is not None and out.material is not None:
                    label = out.target.category if out.target is not None else res.category
                    mat = out.material.label
                    try:
                        res.weight_fill_given_g = pipe.weight_model.estimate(
                            label, out.size, mat, fill_fraction=tgt.fill_fraction
                        ).grams
                        res.weight_full_g = pipe.weight_model.estimate(
                            label, out.size, mat, fill_fraction=1.0
                        ).grams
                    except VisgraspError:
                        pass
            if out.material is not None:
                res.material_pred, res.material_source = (
                    _material_label(out.material),
                    out.material.source,
                )
        results.append(res)
    wall_s = time.perf_counter() - t_start
    rep = _summarise(results, gt_boxes, det_boxes, ds, detector, sizing, use_given, wall_s)
    rep["score_threshold"] = None if detector == "oracle" else pipe.config.detector.score_threshold
    return rep


def _score(res: ImageResult, out, ann: ImageAnn, ds: FpvDataset) -> None:
    """Eq. 23 outcome: tp = right marker and the true target selected; fp = wrong marker or target."""
    if out is None or out.marker is None:
        res.outcome = "miss"
        res.reason = res.reason or "no marker"
        return
    mk = out.marker
    if ann.marker is None:
        res.outcome, res.reason = "fp", "marker reported where there is none"
        return
    true_c = np.mean(np.asarray(ann.marker.corners_px), axis=0)
    side = float(np.linalg.norm(np.subtract(ann.marker.corners_px[0], ann.marker.corners_px[1])))
    if mk.marker_id != ds.marker.marker_id or math.dist(mk.center_px, true_c) > max(
        5.0, 0.5 * side
    ):
        res.outcome, res.reason = "fp", "wrong marker"
        return
    if out.target is None:
        res.outcome = "miss"
        res.reason = res.reason or "no target"
        return
    tgt = ann.target
    res.predicted_category = out.target.category
    if tgt is None:
        res.outcome, res.reason = "fp", "target reported where there is none"
        return
    v = iou(out.target.bbox_xyxy, tgt.bbox_xyxy)
    res.target_iou = v
    if v >= IOU_THRESHOLD and out.target.category == tgt.category:
        res.outcome = "tp"
    else:
        res.outcome = "fp"
        res.reason = "wrong category" if v >= IOU_THRESHOLD else "wrong object"


def _mean(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def _weight_protocols(weighed: list[ImageResult], cont: list[ImageResult]) -> dict[str, Any]:
    """Weight MAPE with the true fill level given (isolates the shape x density model from the
    unknowable fill) and under the paper's protocol (containers full)."""
    out: dict[str, Any] = {}
    for key, attr in (("fill_given", "weight_fill_given_g"), ("full", "weight_full_g")):
        for suffix, rows in (("", weighed), ("_containers", cont)):
            rs = [r for r in rows if getattr(r, attr) is not None]
            out[f"weight_mape_pct_{key}{suffix}"] = (
                mape_pct([r.weight_true_g for r in rs], [getattr(r, attr) for r in rs])
                if rs
                else None
            )
    return out


def _summarise(
    results: list[ImageResult],
    gt_boxes,
    det_boxes,
    ds: FpvDataset,
    detector: str,
    sizing: str,
    use_given: bool,
    wall_s: float,
) -> dict[str, Any]:
    from .metrics import detection_rate

    n = len(results)
    outcomes = [r.outcome for r in results]
    m50, ap = (
        mean_average_precision(gt_boxes, det_boxes, IOU_THRESHOLD)
        if gt_boxes
        else (float("nan"), {})
    )
    tp = [r for r in results if r.outcome == "tp"]
    sized = [r for r in tp if r.size_ape_pct is not None]
    weighed = [r for r in tp if r.weight_ape_pct is not None]
    cont = [r for r in weighed if r.category in CONTAINERS]

    by_obj: dict[str, list[ImageResult]] = defaultdict(list)
    for r in sized:
        by_obj[r.target_name or "?"].append(r)
    table = []
    for name in sorted(by_obj):
        rs = by_obj[name]
        tw, th = np.mean([r.size_true_cm for r in rs], axis=0)
        pw, ph = np.mean([r.size_pred_cm for r in rs], axis=0)
        table.append(
            {
                "object": name,
                "n": len(rs),
                "true_w_cm": float(tw),
                "true_h_cm": float(th),
                "pred_w_cm": float(pw),
                "pred_h_cm": float(ph),
                "area_ape_pct": float(np.mean([r.size_ape_pct for r in rs])),
                "weight_true_g": _mean([r.weight_true_g for r in rs]),
                "weight_pred_g": _mean([r.weight_pred_g for r in rs]),
            }
        )
    by_cat = defaultdict(list)
    for r in sized:
        by_cat[r.category].append(r.size_ape_pct)

    mat_rows = [
        r
        for r in tp
        if r.material_pred is not None and r.material_source in ("classifier", "conservative")
    ]
    classes = list(MATERIALS)
    mat_rows = [r for r in mat_rows if r.material_true in classes and r.material_pred in classes]
    if use_given or not mat_rows:
        mat_acc, cm = None, None
    else:
        mat_acc = float(np.mean([r.material_true == r.material_pred for r in mat_rows]))
        cm = confusion_matrix(
            [r.material_true for r in mat_rows], [r.material_pred for r in mat_rows], classes
        ).tolist()

    stages: dict[str, list[float]] = defaultdict(list)
    for r in results:
        for k, v in r.timings_ms.items():
            stages[k].append(v)
    latency = {k: float(np.mean(v)) for k, v in stages.items()}
    latency_n = {k: len(v) for k, v in stages.items()}

    return {
        "dataset": str(ds.root),
        "n_images": n,
        "detector": detector,
        "sizing": sizing,
        "material_mode": "given from ground truth" if use_given else "classifier",
        "r_s": detection_rate(outcomes) if n else float("nan"),
        "outcomes": dict(Counter(outcomes)),
        "failure_reasons": dict(Counter(r.reason for r in results if r.outcome != "tp")),
        "map50": m50,
        "ap50_per_category": ap,
        "n_sized": len(sized),
        "size_mape_pct": _mean([r.size_ape_pct for r in sized]),
        "size_mape_pct_per_category": {k: float(np.mean(v)) for k, v in sorted(by_cat.items())},
        "size_table": table,
        "n_weighed": len(weighed),
        "weight_mape_pct": mape_pct(
            [r.weight_true_g for r in weighed], [r.weight_pred_g for r in weighed]
        )
        if weighed
        else None,
        "weight_mad_g": mad([r.weight_true_g for r in weighed], [r.weight_pred_g for r in weighed])
        if weighed
        else None,
        "weight_mape_pct_containers": mape_pct(
            [r.weight_true_g for r in cont], [r.weight_pred_g for r in cont]
        )
        if cont
        else None,
        **_weight_protocols(weighed, cont),
        "material_accuracy": mat_acc,
        "material_classes": classes,
        "material_confusion": cm,
        "n_material": len(mat_rows),
        "latency_ms": latency,
        "latency_n": latency_n,
        "wall_s": wall_s,
        "images": [asdict(r) for r in results],
    }
