"""A detector run several times per frame (full frame, the marker's region of interest, the image
turned by quarter turns), each pass's boxes mapped back to the frame and merged by class-aware NMS.
"""

from __future__ import annotations

import copy
import inspect
import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np

from ..config import DetectorConfig
from ..errors import ConfigError, DetectionError
from ..records import Detection
from .nms import merge_detections
from .occlusion import box_iou
from .roi import boxes_to_frame, is_cut, marker_roi
from .tta import detections_to_original, rotate_image

if TYPE_CHECKING:  # annotations only: detector.py builds these wrappers in its factory
    from .detector import Detector


class MultiPassDetector:
    """Wraps any `Detector`. `detect(image, marker_corners_px)` runs the passes the config names.

    roi = "add": full frame + the marker ROI; "only": the ROI alone (the full frame when no marker
    is given); "off": the full frame. Each of `tta_rotations_deg` adds the same passes on the turned
    image (with tta_when = "empty" only while the passes so far found nothing).
    """

    uses_marker = True  # the pipeline hands it the glove marker's corners

    def __init__(self, base: Detector, cfg: DetectorConfig | None = None, drop_cut: bool = True):
        self.base = base
        cfg = cfg or DetectorConfig()
        # the learned head's passes keep the head's own threshold (detector.learned_threshold)
        self.config = cfg.head_config() if getattr(base, "learned_head", False) else cfg
        self.drop_cut = drop_cut
        self.last_passes: list[
            str
        ] = []  # names of the passes the last call ran, for benchmarks and tests
        # boxes (above threshold) the last call dropped because an ROI cut them, in frame pixels
        self.last_cut_boxes: list[Detection] = []
        self.last_pass_dets: list[list[Detection]] = []

    @property
    def last_cut(self) -> int:
        """How many boxes (above threshold) the last call dropped because an ROI cut them."""
        return len(self.last_cut_boxes)

    def detect(
        self, image_bgr: np.ndarray, marker_corners_px: Sequence[Sequence[float]] | None = None
    ) -> list[Detection]:
        if not isinstance(image_bgr, np.ndarray) or image_bgr.ndim != 3:
            raise DetectionError("detector input must be an HxWx3 image array")
        h, w = image_bgr.shape[:2]
        cfg = self.config
        roi = None
        if cfg.roi != "off" and marker_corners_px is not None:
            roi = marker_roi(marker_corners_px, (w, h), cfg.roi_marker_sides)
            if roi == (0, 0, w, h):
                roi = None  # the ROI is the whole frame: one pass does both
        full = roi is None or cfg.roi == "add"
        passes: list[list[Detection]] = []
        self.last_passes = []
        self.last_cut_boxes = []
        for angle in (0, *cfg.tta_rotations_deg):
            if angle and cfg.tta_when == "empty" and any(self._kept(p) for p in passes):
                break
            if full:
                dets = self.base.detect(rotate_image(image_bgr, angle) if angle else image_bgr)
                passes.append(detections_to_original(dets, angle, (w, h)))
                self.last_passes.append(f"full@{angle}")
            if roi is not None:
                x0, y0, x1, y1 = roi
                crop = image_bgr[y0:y1, x0:x1]
                dets = self.base.detect(
                    rotate_image(crop, angle) if angle else np.ascontiguousarray(crop)
                )
                dets = detections_to_original(dets, angle, (x1 - x0, y1 - y0))
                whole = boxes_to_frame(dets, roi, (w, h), drop_cut=False)
                cut = [self.drop_cut and is_cut(d.bbox_xyxy, roi, (w, h)) for d in dets]
                self.last_cut_boxes += self._kept([f for f, c in zip(whole, cut) if c])
                passes.append([f for f, c in zip(whole, cut) if not c])
                self.last_passes.append(f"roi@{angle}")
        self.last_pass_dets = passes  # each pass's detections in frame pixels, before _kept
        return merge_detections([self._kept(p) for p in passes], cfg.nms_iou, cfg.max_detections)

    def _kept(self, dets: list[Detection]) -> list[Detection]:
        # the wrapped detector thresholds with its own config; this one's thresholds apply on top
        return [d for d in dets if d.score >= self.config.threshold_for(d.category)]


class _UsesMarker(Protocol):
    """A detector that says ``uses_marker = True`` takes the marker's corners as well."""

    def detect(self, image_bgr: np.ndarray, marker_corners_px=None) -> list[Detection]: ...


def detect_with_marker(
    detector: Detector, image_bgr: np.ndarray, marker_corners_px, target_rank=None
) -> list[Detection]:
    """Run `detector` on the frame, handing it the marker's corners when it can use them, and
    ``target_rank`` (the target rule's rank of detections) when it takes one
    (``takes_target_rank``)."""
    if getattr(detector, "uses_marker", False):
        aware = cast(_UsesMarker, detector)
        if (
            target_rank is not None
            and getattr(detector, "takes_target_rank", False)
            and _takes_keyword(detector.detect, "target_rank")
        ):
            return cast(Any, detector).detect(
                image_bgr, marker_corners_px=marker_corners_px, target_rank=target_rank
            )
        return aware.detect(image_bgr, marker_corners_px=marker_corners_px)
    return detector.detect(image_bgr)


def wrap_for_config(base: Detector, cfg: DetectorConfig) -> Detector:
    """`base` wrapped in a MultiPassDetector when the config asks for an ROI or rotations."""
    if (cfg.roi == "off" and not cfg.tta_rotations_deg) or getattr(base, "uses_marker", False):
        return base  # no passes asked for, or a detector that runs its own
    return MultiPassDetector(base, cfg)


class MarkerGatedUnion:
    """The SSD with its own passes, plus the learned head on the marker's region of interest only.

    The head was trained on first-person renders beside the glove's marker; on photos without a
    marker (and on the whole frame) it added wrong boxes and, pooled in every pass, stopped the
    SSD's rotation passes from running (benchmarks/detection.py --learned). So without a marker
    this is the SSD's multi-pass detector, plus (``photo_check`` "no-marker") its weak boxes that
    an ImageNet classifier confirms (detect/photo_check.py); with one, the head's ROI pass (upright, no
    rotations) is pooled with the SSD's passes by class-aware NMS (``learned_policy`` "union"; a
    head box on an object the SSD also found gives way to the SSD's box),
    or stands alone when it keeps a detection ("head-first": the SSD runs only when it keeps none).
    """

    uses_marker = True
    takes_target_rank = True  # detect_with_marker hands it the caller's target rule

    def __init__(self, ssd, learned, cfg: DetectorConfig | None = None):
        self.config = cfg or DetectorConfig()
        self.ssd = MultiPassDetector(ssd, self.config)
        # the head's pass keeps the head's own threshold (detector.learned_threshold)
        head_cfg = self.config.head_config().model_copy(
            update={"roi": "only", "tta_rotations_deg": []}
        )
        if self.config.learned_roi_marker_sides is not None:
            head_cfg = head_cfg.model_copy(
                update={"roi_marker_sides": self.config.learned_roi_marker_sides}
            )
        # the head's thresholds; its passes keep detections down to the fallback threshold
        self.head_keep = head_cfg
        fallback = self.config.learned_fallback_threshold
        if fallback is not None:
            head_cfg = floored(head_cfg, fallback)
        self.head_low_cfg = head_cfg  # what the last resort may take of the head's passes
        # the ROI pass keeps detections down to the zoom gate too, when it is lower (the gate
        # looks at them; every other use takes only those that pass head_low_cfg)
        gate = self.config.learned_zoom_gate
        roi_cfg = head_cfg
        if gate is not None and self.config.learned_zoom_passes:
            roi_cfg = floored(head_cfg, gate)
        px = self.config.learned_input_long_px
        if (px or self.config.learned_zoom_passes) and not _takes_long_px(learned):
            raise ConfigError(
                "detector.learned_input_long_px / detector.learned_zoom_passes run the head at "
                f"another input size, but {type(learned).__name__}.detect takes no long_px; "
                "set learned_zoom_passes = [] and learned_input_long_px = None for this head"
            )
        self.learned = MultiPassDetector(HeadAtScale(learned, px) if px else learned, roi_cfg)
        # supersampled head passes (marker sides, input long side), pooled with the one above
        self.zooms = [
            MultiPassDetector(
                HeadAtScale(learned, zpx), head_cfg.model_copy(update={"roi_marker_sides": sides})
            )
            for sides, zpx in self.config.learned_zoom_passes
        ]
        # the whole frame, for learned_fallback_full_frame (the SSD with its rotations)
        self.ssd_full = MultiPassDetector(ssd, self.config.model_copy(update={"roi": "off"}))
        self.head_full = MultiPassDetector(
            HeadAtScale(learned, px) if px else learned, head_cfg.model_copy(update={"roi": "off"})
        )
        # the categories the head knows (None: unknown, so no SSD label is taken over)
        classes = getattr(learned, "classes", None)
        self.head_classes = frozenset(classes) if classes is not None else None
        self.last_passes: list[str] = []  # the SSD's passes, then the head's ("head:roi@0")
        self._pool: ThreadPoolExecutor | None = None  # the zoom passes' worker, made on first use
        # photos without a marker: the SSD's weak boxes (every rotation), for the photo check
        self.ssd_weak: MultiPassDetector | None = None
        self.photo_check = None
        if self.config.photo_check == "no-marker" or self.config.photo_check_head:
            from .photo_check import PhotoCheck

            self.photo_check = PhotoCheck(self.config)
        if self.config.photo_check == "no-marker":
            weak_cfg = floored(self.config, self.config.photo_check_min_score).model_copy(
                update={"roi": "off", "tta_when": "always"}
            )
            self.ssd_weak = MultiPassDetector(_with_config(ssd, weak_cfg), weak_cfg)
        self.zoom_ran = False  # whether the last call ran the zoom passes (learned_zoom_gate)
        # photos without a marker: the SSD's own passes taken from the weak passes' detections
        # (_alone_from_weak) when its network runs them with the same settings but thresholds
        self.derive_alone = self.ssd_weak is not None and _same_but_thresholds(
            getattr(ssd, "config", None), self.ssd_weak.base
        )
        self.last_checked = 0  # how many head boxes the last call's photo check classified

    def detect(
        self, image_bgr: np.ndarray, marker_corners_px=None, target_rank=None
    ) -> list[Detection]:
        """The union's detections. ``target_rank`` (the caller's target rule as a rank per
        detection, smaller first: `detect.target.target_rank`) limits the photo check of the
        head's boxes, under ``photo_check_head_scope`` "target", to those that can be the target;
        the boxes it skips say UNCHECKED in their source (detect/target_check.py)."""
        self.last_checked = 0
        if marker_corners_px is None:
            if self.ssd_weak is None or self.photo_check is None:
                alone = self.ssd.detect(image_bgr, marker_corners_px=None)
                self.last_passes = list(self.ssd.last_passes)
                return alone
            weak = self.ssd_weak.detect(image_bgr, marker_corners_px=None)
            derived = self._alone_from_weak() if self.derive_alone else None
            if derived is None:
                alone = self.ssd.detect(image_bgr, marker_corners_px=None)
                self.last_passes = list(self.ssd.last_passes)
            else:
                alone, self.last_passes = derived
            self.last_passes += [f"weak:{p}" for p in self.ssd_weak.last_passes] + ["photo-check"]
            added = self.photo_check.confirm(image_bgr, weak, alone)
            if not added:
                return alone
            return merge_detections([alone, added], self.config.nms_iou, self.config.max_detections)
        # with config.learned_policy "head-first" the head's ROI pass runs first, and the SSD's
        # passes (the rotated ones cost most) only when the head keeps no detection there
        # The zoom passes depend on nothing the other passes find, so under "union" they run in
        # a worker thread beside the head's ROI pass and the SSD (ONNX Runtime and cv2.dnn release
        # the GIL; each pass keeps its own state); their results are pooled exactly as in turn.
        # With learned_zoom_gate set the zoom passes run only when the ROI pass saw a zoom
        # category at that score or more, or when no other pass keeps a detection (the last
        # resort takes the zoom passes' detections): they start after the ROI pass.
        union = self.config.learned_policy == "union"
        gate = self.config.learned_zoom_gate
        beside = bool(self.zooms) and union and self.config.parallel_passes
        pending = None
        if beside and gate is None:
            pending = self._worker().submit(self._zoom_raw, image_bgr, marker_corners_px)
        roi_low = self.learned.detect(image_bgr, marker_corners_px=marker_corners_px)
        head_low = self._head_low(roi_low)
        head = self._head_kept(head_low)
        head_passes = [f"head:{p}" for p in self.learned.last_passes]
        zoom_on = bool(self.zooms) and (gate is None or self._zoom_wanted(roi_low, gate))
        if beside and gate is not None and zoom_on:
            pending = self._worker().submit(self._zoom_raw, image_bgr, marker_corners_px)
        dets: list[Detection] | None = None
        if pending is not None:
            dets = self.ssd.detect(image_bgr, marker_corners_px=marker_corners_px)
        if self.zooms and not zoom_on and not head:
            # gated off, but the ROI pass kept nothing: if the SSD keeps nothing either, the
            # zoom passes run after all (the full-frame fallback and the last resort see them)
            if dets is None:
                dets = self.ssd.detect(image_bgr, marker_corners_px=marker_corners_px)
            zoom_on = not dets
        self.zoom_ran = zoom_on
        raw: list[list[Detection]] = []
        if zoom_on:
            raw = (
                pending.result()
                if pending is not None
                else self._zoom_raw(image_bgr, marker_corners_px)
            )
            head = self._with_zooms(head, [self._head_kept(zd) for zd in raw])
            if self.config.learned_fallback_threshold is not None:
                head_low = self._with_zooms(head_low, raw)
            head_passes += [
                f"head-zoom{k}:{p}" for k, z in enumerate(self.zooms) for p in z.last_passes
            ]
        if self.config.learned_policy == "head-first" and head:
            self.last_passes = head_passes
            return head
        if dets is None:
            dets = self.ssd.detect(image_bgr, marker_corners_px=marker_corners_px)
        self.last_passes = list(self.ssd.last_passes) + head_passes
        whole = self.config.learned_fallback_full_frame
        cut = len(self._head_low(self.learned.last_cut_boxes))
        cut += self.ssd.last_cut + sum(z.last_cut for z in self._ran())
        ran_full = False
        if (whole == "empty" and not dets and not head) or (
            whole == "cut" and (cut or not (dets or head))
        ):
            ran_full = True
            n = self.config.nms_iou, self.config.max_detections
            dets = merge_detections([dets, self.ssd_full.detect(image_bgr)], *n)
            full_low = self.head_full.detect(image_bgr)
            head = merge_detections([head, self._head_kept(full_low)], *n)
            head_low = head_low + full_low
            self.last_passes += [f"fallback:{p}" for p in self.ssd_full.last_passes]
            self.last_passes += [f"fallback:head:{p}" for p in self.head_full.last_passes]
        recover = self.config.learned_recover_cut
        if recover != "off" and not ran_full and (dets or head):
            rank = target_rank if self.config.learned_recover_cut_by == "target" else None
            near = self._cut_boxes(
                dets + head, marker_corners_px if recover == "nearer" else None, rank
            )
            if near:
                # the whole frame's boxes of the cut objects only (not its other objects)
                n = self.config.nms_iou, self.config.max_detections
                full = _covering(self.ssd_full.detect(image_bgr), near)
                dets = merge_detections([dets, full], *n)
                full_head = _covering(self._head_kept(self.head_full.detect(image_bgr)), near)
                head = merge_detections([head, full_head], *n)
                self.last_passes += [f"recover-cut:{p}" for p in self.ssd_full.last_passes]
                self.last_passes += [f"recover-cut:head:{p}" for p in self.head_full.last_passes]
        if not dets and not head and self.config.learned_fallback_threshold is not None:
            # nothing kept anywhere: the head's best guesses, down to the fallback threshold
            self.last_passes.append("head:fallback")
            pool = [head_low]
            if self.config.learned_fallback_zoom_all:
                pool.append([d for zd in raw for d in self._head_kept(zd)])
            return merge_detections(pool, self.config.nms_iou, self.config.max_detections)
        if self.config.learned_relabel_unknown and self.head_classes is not None:
            dets = relabel_unknown(dets, head, self.head_classes, self.config.nms_iou)
        known_iou = self.config.learned_relabel_known_iou
        if known_iou is not None and self.head_classes is not None:
            dets = relabel_known(dets, head, self.head_classes, known_iou)
        # where both see the same object the SSD's box stays, whatever the scores: the head's
        # boxes are a little tight on real objects, and GrabCut sizing needs the whole object
        head = [h for h in head if not any(_same_object(h, d, self.config.nms_iou) for d in dets)]
        if self.config.photo_check_head and self.photo_check is not None and head:
            if target_rank is not None and self.config.photo_check_head_scope == "target":
                out = self._check_for_target(image_bgr, dets, head, target_rank)
                return self._near_cutlery(out, roi_low, marker_corners_px, target_rank)
            from .photo_check import IMAGENET_CLASSES

            self.last_checked = sum(h.category in IMAGENET_CLASSES for h in head)
            head = self.photo_check.relabel(image_bgr, head)
            self.last_passes.append("photo-check:head")
        return self._near_cutlery(self._finish(dets, head), roi_low, marker_corners_px, target_rank)

    def _near_cutlery(
        self, out: list[Detection], roi_low: list[Detection], marker_corners_px, target_rank=None
    ) -> list[Detection]:
        """``learned_near_cutlery_floor``: a weak spoon or fork of the ROI pass next to the glove
        added to the final detections (after the rules of `_finish`, so a cup's handle dropped
        there does not count as a detection nearer the marker). It compares boxes far apart, so
        it runs after the photo check, never inside it (detect/target_check.py's groups).
        "Nearer" is the target rule's rank under ``learned_near_cutlery_by`` "target" when
        ``target_rank`` is given, the centres' pixel distance otherwise."""
        floor = self.config.learned_near_cutlery_floor
        if floor is None:
            return out
        rank = target_rank if self.config.learned_near_cutlery_by == "target" else None
        # the ROI pass's boxes only: the zoom passes do not run on every frame (the gate)
        return add_nearer_weak(out, self._zoom_categories(roi_low), marker_corners_px, floor, rank)

    def _finish(self, dets: list[Detection], head: list[Detection]) -> list[Detection]:
        """The SSD's and the head's detections pooled (class-aware NMS), then the union's rules
        that drop a box for another one it overlaps."""
        out = merge_detections([dets, head], self.config.nms_iou, self.config.max_detections)
        if self.config.cross_class_iou is not None:
            out = cross_class_suppress(out, self.config.cross_class_iou)
        if self.config.cutlery_in_cup_share is not None:
            out = drop_cup_handles(out, self.config.cutlery_in_cup_share)
        return out

    def _check_for_target(self, image_bgr, dets, head, target_rank) -> list[Detection]:
        """The photo check on the head boxes that can decide the target (detect/target_check.py)."""
        from .photo_check import PhotoCheck
        from .target_check import check_for_target

        check = cast(PhotoCheck, self.photo_check)  # detect calls this only when there is one
        out, self.last_checked = check_for_target(
            image_bgr,
            dets,
            head,
            check.relabel,
            self._finish,
            target_rank,
            self.config.max_detections,
        )
        self.last_passes.append(f"photo-check:head:target ({self.last_checked})")
        return out

    def _alone_from_weak(self) -> tuple[list[Detection], list[str]] | None:
        """What ``self.ssd.detect`` gives on the frame the weak passes just ran on, and its pass
        names, from their detections; None when it cannot be told exactly.

        Both run the same network on the same inputs (the frame and its quarter turns; without
        a marker no ROI), and their configs differ only in thresholds. The SSD's greedy NMS and
        its DetectionOutput layer suppress a candidate only for a higher-scored one, so its
        boxes above the SSD's own thresholds (none under the weak ones: `_same_but_thresholds`)
        are the weak pass's boxes above them, unless the weak pass was cut at
        ``max_detections`` (a per-category threshold then makes the cut differ): then None, and
        the caller runs the SSD."""
        ssd_cfg: DetectorConfig = getattr(self.ssd.base, "config")  # noqa: B009 - a Detector
        cfg = self.ssd.config
        weak = self.ssd_weak.last_pass_dets if self.ssd_weak is not None else []
        if any(len(p) >= ssd_cfg.max_detections for p in weak):
            return None
        passes: list[list[Detection]] = []
        names: list[str] = []
        for k, angle in enumerate((0, *cfg.tta_rotations_deg)):
            if angle and cfg.tta_when == "empty" and any(self.ssd._kept(q) for q in passes):
                break
            if k >= len(weak):
                return None  # the weak passes ran fewer turns than the SSD would
            passes.append([d for d in weak[k] if d.score >= ssd_cfg.threshold_for(d.category)])
            names.append(f"full@{angle}")
        kept = [self.ssd._kept(p) for p in passes]
        return merge_detections(kept, cfg.nms_iou, cfg.max_detections), names

    def _cut_boxes(
        self, kept: list[Detection], marker_corners_px=None, target_rank=None
    ) -> list[Detection]:
        """The boxes the passes' ROIs cut (at their passes' thresholds); with the marker's
        corners, only those nearer the marker than every detection in ``kept`` (`nearness`:
        ``target_rank`` when given, else the centres' pixel distance)."""
        cut = list(self.ssd.last_cut_boxes) + self._head_kept(self.learned.last_cut_boxes)
        for z in self._ran():
            cut += self._zoom_categories(self._head_kept(z.last_cut_boxes))
        if not cut or marker_corners_px is None:
            return cut
        keys = nearness([*kept, *cut], marker_corners_px, target_rank)
        nearest = min(keys[: len(kept)], default=math.inf)
        return [c for c, k in zip(cut, keys[len(kept) :]) if k < nearest]

    def _ran(self) -> list[MultiPassDetector]:
        """The zoom passes, when the last call ran them (their cut boxes are that call's)."""
        return self.zooms if self.zoom_ran else []

    def _zoom_wanted(self, roi_low: list[Detection], gate: float) -> bool:
        """Whether the ROI pass saw one of the zoom categories scored ``gate`` or more (among
        its detections and the boxes its ROI cut)."""
        seen = self._zoom_categories(roi_low + list(self.learned.last_cut_boxes))
        return any(d.score >= gate for d in seen)

    def _head_low(self, dets: list[Detection]) -> list[Detection]:
        """The ROI pass's detections that its other uses take (down to the fallback threshold;
        the pass keeps lower ones for the zoom gate)."""
        return [d for d in dets if d.score >= self.head_low_cfg.threshold_for(d.category)]

    def _head_kept(self, dets: list[Detection]) -> list[Detection]:
        """The head's detections that pass its own thresholds (its passes may keep lower ones,
        for the fallback)."""
        return [d for d in dets if d.score >= self.head_keep.threshold_for(d.category)]

    def _zoom_categories(self, dets: list[Detection]) -> list[Detection]:
        """The detections of the categories the zoom passes may add (``learned_zoom_categories``;
        every category when it is empty)."""
        only = self.config.learned_zoom_categories
        return [d for d in dets if not only or d.category in only]

    def _with_zooms(self, head: list[Detection], zooms: list[list[Detection]]) -> list[Detection]:
        """The ROI pass's detections pooled with the zoom passes' (class-aware NMS): only
        ``learned_zoom_categories``, and none mostly inside one the ROI pass found."""
        # what the ROI pass already found: a zoom box mostly inside one of these is that object
        # again, often only a part of it (a spoon's bowl)
        seen = self._zoom_categories(head)
        pooled = [head]
        for zd in zooms:
            zd = self._zoom_categories(zd)
            pooled.append([d for d in zd if not any(_inside(d, s) for s in seen)])
        return merge_detections(pooled, self.config.nms_iou, self.config.max_detections)

    def _zoom_raw(self, image_bgr: np.ndarray, marker_corners_px) -> list[list[Detection]]:
        """Each zoom pass's detections, in the order of ``learned_zoom_passes``."""
        return [z.detect(image_bgr, marker_corners_px=marker_corners_px) for z in self.zooms]

    def _worker(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="visgrasp-zoom")
        return self._pool


CUTLERY = frozenset({"spoon", "fork", "knife"})


def drop_cup_handles(dets: list[Detection], share: float) -> list[Detection]:
    """``dets`` without each spoon, fork or knife that is a cup's handle: ``share`` of its box's
    area or more inside the box of a higher-scored cup, and its top not above the cup's (a spoon
    standing in a cup reaches above the rim). Order is kept."""
    cups = [d for d in dets if d.category == "cup"]
    return [
        d
        for d in dets
        if d.category not in CUTLERY
        or not any(
            c.score > d.score and d.bbox_xyxy[1] >= c.bbox_xyxy[1] and _inside(d, c, share)
            for c in cups
        )
    ]


def nearness(dets: list[Detection], marker_corners_px, target_rank=None) -> list[float]:
    """How near the marker each detection is, smaller nearer: ``target_rank(dets)`` (the target
    rule's rank, `detect.target.target_rank`: Eq. 4-5's distance as `select_target` compares
    it, inf for a box the rule drops) when given; else the box centre's pixel distance to the
    marker's centre (the detector alone knows neither Eq. 4's weights nor the hand)."""
    if target_rank is not None:
        return [float(k) for k in target_rank(dets)]
    mx, my = np.asarray(marker_corners_px, dtype=float).reshape(4, 2).mean(axis=0)
    return [float(np.hypot(d.center[0] - mx, d.center[1] - my)) for d in dets]


def add_nearer_weak(
    dets: list[Detection],
    weak: list[Detection],
    marker_corners_px,
    floor: float,
    target_rank=None,
) -> list[Detection]:
    """``dets`` with the highest-scored box of ``weak`` scored ``floor`` or more that is nearer
    the marker than every box of ``dets`` (`nearness`: the target rule's rank when
    ``target_rank`` is given, else the centres' pixel distance) and which overlaps none of them
    (its source gains "+near"); ``dets`` unchanged when there is none."""
    keys = nearness([*dets, *weak], marker_corners_px, target_rank)
    nearest = min(keys[: len(dets)], default=math.inf)
    cand = [
        w
        for w, k in zip(weak, keys[len(dets) :])
        if w.score >= floor and k < nearest and not any(_iou(w, d) > 0 for d in dets)
    ]
    if not cand:
        return dets
    best = max(cand, key=lambda w: w.score)
    return [*dets, best.model_copy(update={"source": f"{best.source}+near"})]


def _covering(dets: list[Detection], cut: list[Detection], share: float = 0.5) -> list[Detection]:
    """The detections of ``dets`` that are one of the ``cut`` boxes' objects, whole: the same
    category, and ``share`` of the cut box's area or more inside."""
    return [d for d in dets if any(c.category == d.category and _inside(c, d, share) for c in cut)]


def cross_class_suppress(dets: list[Detection], min_iou: float) -> list[Detection]:
    """``dets`` without each detection that overlaps a higher-scored one of another category by
    ``min_iou`` (IoU) or more: one object with two labels keeps its more confident one (ties go
    to the earlier detection). Order is kept."""
    order = sorted(range(len(dets)), key=lambda i: -dets[i].score)
    kept: list[int] = []
    for i in order:
        if not any(
            dets[k].category != dets[i].category and _iou(dets[k], dets[i]) >= min_iou for k in kept
        ):
            kept.append(i)
    return [dets[i] for i in sorted(kept)]


def _takes_long_px(head) -> bool:
    """Whether ``head.detect`` accepts the ``long_px`` keyword (LearnedFpvDetector's does)."""
    return _takes_keyword(getattr(head, "detect", None), "long_px")


def _takes_keyword(fn, name: str) -> bool:
    """Whether the callable ``fn`` accepts the keyword argument ``name``."""
    try:
        params = inspect.signature(fn).parameters
    except (AttributeError, TypeError, ValueError):
        return False
    return name in params or any(p.kind is p.VAR_KEYWORD for p in params.values())


class HeadAtScale:
    """The learned head run at an input long side of its own (``LearnedFpvDetector.detect``'s
    ``long_px``) in place of its checkpoint's: a wrapper any pass detector can call."""

    learned_head = True  # thresholded at detector.learned_threshold, like the head itself

    def __init__(self, head, long_px: int):
        self.head, self.long_px = head, int(long_px)

    def detect(self, image_bgr: np.ndarray) -> list[Detection]:
        return self.head.detect(image_bgr, long_px=self.long_px)


def relabel_unknown(
    dets: list[Detection], head: list[Detection], head_classes: frozenset[str], min_iou: float
) -> list[Detection]:
    """The SSD's detections, each of a category the head does not know (COCO's vase, knife, ...)
    that the head sees as one of its own (a head box overlapping by ``min_iou`` IoU or more; the
    highest-scored one) given the head's category; box and score stay the SSD's.

    On first-person views of the renderer's objects the SSD calls bottles and wine glasses
    "vase" where the head, which has no vase class, sees them for what they are (the
    validation renders, docs/detectors.md); a category the head knows is never overruled."""
    out = []
    for d in dets:
        if d.category not in head_classes:
            seen = [h for h in head if h.category in head_classes and _iou(h, d) >= min_iou]
            if seen:
                best = max(seen, key=lambda h: h.score)
                d = d.model_copy(update={"category": best.category})
        out.append(d)
    return out


def relabel_known(
    dets: list[Detection], head: list[Detection], head_classes: frozenset[str], min_iou: float
) -> list[Detection]:
    """The SSD's detections, each of a category the head knows that the head sees, with a
    higher score, as another of its own categories (a head box overlapping by ``min_iou`` IoU or
    more; the highest-scored one) given the head's category; box and score stay the SSD's.

    On first-person views the SSD calls rendered bowls cups or sports balls where the head,
    trained on such views, is surer that they are bowls (docs/detectors.md)."""
    out = []
    for d in dets:
        if d.category in head_classes:
            rivals = [
                h
                for h in head
                if h.category in head_classes
                and h.category != d.category
                and h.score > d.score
                and _iou(h, d) >= min_iou
            ]
            if rivals:
                best = max(rivals, key=lambda h: h.score)
                d = d.model_copy(update={"category": best.category})
        out.append(d)
    return out


def _with_config(base, cfg: DetectorConfig):
    """``base`` (a detector that filters with its ``config``) as a shallow copy filtering with
    ``cfg``: the same loaded network, other thresholds. One without a config is used as is."""
    if not hasattr(base, "config"):
        return base
    twin = copy.copy(base)
    twin.config = cfg
    return twin


def _same_but_thresholds(cfg: DetectorConfig | None, twin) -> bool:
    """Whether ``twin`` (the weak passes' SSD) is the SSD with ``cfg`` save its thresholds (and
    the pass fields, which a base detector does not read), none of them above ``cfg``'s: then
    every box the SSD keeps is among the twin's."""
    other = getattr(twin, "config", None)
    if cfg is None or other is None:
        return False
    if any(other.threshold_for(c) > cfg.threshold_for(c) for c in cfg.categories):
        return False
    skip = {
        "score_threshold",
        "learned_threshold",
        "class_thresholds",
        "learned_class_thresholds",
        "roi",
        "tta_when",
    }
    return cfg.model_dump(exclude=skip) == other.model_dump(exclude=skip)


def head_floor(cfg: DetectorConfig) -> float | None:
    """The score down to which the union's head passes need the head's detections: the fallback
    threshold, or the zoom gate when that is lower (None: the head's own thresholds)."""
    gate = cfg.learned_zoom_gate if cfg.learned_zoom_passes else None
    low = [v for v in (cfg.learned_fallback_threshold, gate) if v is not None]
    return min(low) if low else None


def floored(cfg: DetectorConfig, floor: float) -> DetectorConfig:
    """``cfg`` with every threshold the head applies lowered to ``floor`` at most."""
    low = cfg.learned_threshold if cfg.learned_threshold is not None else cfg.score_threshold
    return cfg.model_copy(
        update={
            "score_threshold": min(cfg.score_threshold, floor),
            "learned_threshold": min(low, floor),
            "class_thresholds": {k: min(v, floor) for k, v in cfg.class_thresholds.items()},
            "learned_class_thresholds": {
                k: min(v, floor) for k, v in cfg.learned_class_thresholds.items()
            },
        }
    )


def _inside(a: Detection, b: Detection, share: float = 0.5) -> bool:
    """At least ``share`` of box ``a``'s area lies inside box ``b``."""
    ax0, ay0, ax1, ay1 = a.bbox_xyxy
    bx0, by0, bx1, by1 = b.bbox_xyxy
    inter = max(0.0, min(ax1, bx1) - max(ax0, bx0)) * max(0.0, min(ay1, by1) - max(ay0, by0))
    area = (ax1 - ax0) * (ay1 - ay0)
    return area > 0 and inter >= share * area


def _same_object(a: Detection, b: Detection, min_iou: float) -> bool:
    """Same category and boxes overlapping by at least ``min_iou`` (IoU)."""
    return a.category == b.category and _iou(a, b) >= min_iou


def _iou(a: Detection, b: Detection) -> float:
    return box_iou(a.bbox_xyxy, b.bbox_xyxy)
