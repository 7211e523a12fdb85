"""Video mode: a stream of frames (+ IMU readings) -> one StreamFrame record per frame, with the
marker found every frame, the target tracked between full detections and its size fused over views.

A full detection is `Pipeline.run` on that frame (so its result equals `run`'s); between them the
target box follows a normalised cross-correlation template search, at a reduced scale, and
the plan is rebuilt from the fused size, the last material and the current IMU reading (weight and
planning cost about a millisecond). Bad frames (dropped, corrupt, no marker, no target) give a
record with a status and a one-line message, and the stream goes on.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import Field, ValidationError

from .detect.occlusion import box_iou
from .errors import (
    ConfigError,
    ImageError,
    MarkerError,
    NoTargetError,
    PlanningError,
    VisgraspError,
    from_validation,
)
from .images import load_image
from .records import (
    Detection,
    GraspPlan,
    GraspResult,
    ImuReading,
    MarkerPose,
    MaterialEstimate,
    NonNeg,
    ObjectSize,
    Record,
    WeightEstimate,
)

if TYPE_CHECKING:  # pragma: no cover
    from .pipeline import Pipeline

Status = Literal["ok", "dropped", "corrupt", "no-marker", "no-target", "error"]


class StreamFrame(Record):
    """What the stream knows after one frame.

    ``mode`` is "detect" when the frame ran the whole pipeline (``result`` then holds exactly what
    `Pipeline.run` returns for it), "track" when the target box was carried over from the previous
    frame, "none" when the frame could not be used (see ``status`` and ``message``). ``size`` and
    ``weight`` are the estimates fused over ``size_views`` full detections of the current track;
    (the weight is estimated from the fused size, so its bounds narrow with it);
    ``plan`` is the latest plan (rebuilt every usable frame from the fused size, the last material
    and this frame's IMU reading) and ``plan_age_frames`` / ``plan_age_s`` say how old the vision
    evidence behind it (the last full detection) is.
    """

    index: int = Field(ge=0)
    status: Status
    mode: Literal["detect", "track", "none"]
    message: str | None = None
    refresh_reason: str | None = None
    marker: MarkerPose | None = None
    track_id: int | None = None
    target: Detection | None = None
    track_score: float | None = None
    size: ObjectSize | None = None
    size_views: int = Field(0, ge=0)
    weight: WeightEstimate | None = None
    material: MaterialEstimate | None = None
    plan: GraspPlan | None = None
    plan_age_frames: int | None = None
    plan_age_s: NonNeg | None = None
    result: GraspResult | None = None
    result_index: int | None = None
    timings_ms: dict[str, NonNeg] = Field(default_factory=dict)
    warnings: list[str] = Field(default_factory=list)


@dataclass
class StreamOptions:
    """How often and when the stream reruns the full pipeline, and how the tracker works."""

    detect_every: int = 15  # frames between full detections (0: only when the scene changes)
    track_scale: float = 0.5  # the tracker matches at most at this scale (less for large boxes)
    min_track_score: float = (
        0.6  # normalised correlation below this: the target is lost, detect again
    )
    search_margin: float = (
        0.5  # search window = the box grown by this fraction of its size per side
    )
    max_marker_shift_sides: float = (
        3.0  # the hand moved this many marker sides since the last detection
    )
    same_track_iou: float = (
        0.3  # a new detection overlapping the tracked box this much keeps its identity
    )
    # a detection of another category overlapping the tracked box this much is the same object
    # relabelled (the COCO SSD calls the demo's bottle a vase on 5 of 90 frames of the demo-like
    # stream): it keeps the identity, and the track's category is the one its detections scored
    # highest in total
    relabel_iou: float = 0.7
    # periodic and hand-moved refreshes run in a worker thread while the stream goes on tracking;
    # their result arrives a few frames later (``result_index`` says which frame it is of). A lost
    # target is always detected again at once.
    background_detection: bool = False

    def __post_init__(self) -> None:
        if self.detect_every < 0:
            raise ConfigError(f"detect_every must be >= 0 frames, got {self.detect_every}")
        if not 0.05 <= self.track_scale <= 1.0:
            raise ConfigError(f"track_scale must be in [0.05, 1], got {self.track_scale}")
        if not 0.0 < self.min_track_score < 1.0:
            raise ConfigError(f"min_track_score must be in (0, 1), got {self.min_track_score}")
        if (
            self.search_margin <= 0
            or self.max_marker_shift_sides <= 0
            or not 0 < self.same_track_iou <= 1
            or not 0 < self.relabel_iou <= 1
        ):
            raise ConfigError(
                "search_margin and max_marker_shift_sides must be > 0, same_track_iou and "
                "relabel_iou in (0, 1]"
            )


class SizeFusion:
    """Inverse-variance fusion of per-view sizes (width and height separately).

    Each view's 1-sigma (floored at 0.5 % of the size, so a view claiming no error cannot take
    over) weighs it by 1/sigma^2; the fused sigma is 1/sqrt(sum of weights), so it falls as
    1/sqrt(n) for views of equal quality. That treats the views' errors as independent: the part
    of the sizing model's error that repeats from one view to the next does not average out.
    """

    def __init__(self) -> None:
        self.views: list[ObjectSize] = []

    def add(self, size: ObjectSize, notes: list[str] | None = None) -> ObjectSize:
        """Add a view; one that disagrees with the fused size by more than 3 sigma (of both) in
        either dimension starts the fusion again from it (the earlier views measured something else)."""
        if self.views:
            cur = self.fused()
            for dim in ("width", "height"):
                a, b = getattr(size, f"{dim}_cm"), getattr(cur, f"{dim}_cm")
                sa, sb = getattr(size, f"{dim}_std_cm"), getattr(cur, f"{dim}_std_cm")
                if abs(a - b) > 3.0 * math.hypot(max(sa, 0.005 * a), max(sb, 0.005 * b)):
                    if notes is not None:
                        notes.append(
                            f"target {dim} {a:.1f} cm disagrees with the {len(self.views)} earlier "
                            f"view(s) ({b:.1f} +- {sb:.1f} cm): size fusion restarted"
                        )
                    self.views = []
                    break
        self.views.append(size)
        return self.fused()

    def fused(self) -> ObjectSize:
        if not self.views:
            raise ValueError("no views to fuse")
        last = self.views[-1]
        if len(self.views) == 1:
            return last
        out = {}
        for dim in ("width", "height"):
            vals = np.array([getattr(s, f"{dim}_cm") for s in self.views])
            std = np.array(
                [
                    max(getattr(s, f"{dim}_std_cm"), 0.005 * getattr(s, f"{dim}_cm"))
                    for s in self.views
                ]
            )
            w = 1.0 / std**2
            out[f"{dim}_cm"] = float((w * vals).sum() / w.sum())
            out[f"{dim}_std_cm"] = float(1.0 / math.sqrt(w.sum()))
        depths = [s.depth_cm for s in self.views if s.depth_cm is not None]
        return last.model_copy(
            update={**out, "depth_cm": float(np.mean(depths)) if depths else None}
        )


class _Track:
    """The target being followed: identity, box, keyframe template, fused size, material."""

    def __init__(
        self, track_id: int, result: GraspResult, grey: np.ndarray, opt: StreamOptions, index: int
    ):
        self.id = track_id
        self.fusion = SizeFusion()
        self.votes: dict[str, float] = {}  # summed detection scores per category
        self.update(result, grey, opt, index)

    def same_object(self, target: Detection, box_then, opt: StreamOptions) -> bool:
        """Whether a detection is of this track's object: the same category overlapping the box
        the track had on that frame (``box_then``) by ``same_track_iou``, or any category
        overlapping it by ``relabel_iou`` (the detector relabelling the same object)."""
        overlap = box_iou(target.bbox_xyxy, box_then)
        if target.category == self.category:
            return overlap >= opt.same_track_iou
        return overlap >= opt.relabel_iou

    def update(
        self,
        result: GraspResult,
        grey: np.ndarray,
        opt: StreamOptions,
        index: int,
        notes: list[str] | None = None,
        key_time: float | None = None,
    ) -> None:
        assert result.target is not None and result.size is not None and result.marker is not None
        cat = result.target.category
        self.votes[cat] = self.votes.get(cat, 0.0) + float(result.target.score)
        # the category its detections scored highest in total (the first seen of equal ones)
        self.category = max(self.votes, key=lambda c: self.votes[c])
        self.box = np.array(result.target.bbox_xyxy, float)
        # the template is matched at a scale that makes it at most TEMPLATE_SIDE_PX long: the
        # search costs template x window pixels, and a large box needs no fine scale to be found
        side = max(self.box[2] - self.box[0], self.box[3] - self.box[1], 1.0)
        self.scale = float(min(opt.track_scale, max(0.05, TEMPLATE_SIDE_PX / side)))
        self.template = _scaled_crop(grey, self.box, self.scale)[0]
        self.size = self.fusion.add(result.size, notes)
        self.material = result.material
        self.occluded = bool(result.occlusion is not None and result.occlusion.occluded)
        self.key_index = index
        self.key_time = key_time if key_time is not None else time.perf_counter()
        self.key_marker_center = np.array(result.marker.center_px, float)
        self.failed_refresh_index = -1


TEMPLATE_SIDE_PX = 64


def _scaled_crop(grey: np.ndarray, box, scale: float) -> tuple[np.ndarray, int, int, float, float]:
    """The integer-pixel crop of ``box`` (full-resolution pixels) resized by about ``scale``: the
    crop, its origin, and the exact x and y scales (the resized sides are whole pixels)."""
    import cv2

    h, w = grey.shape[:2]
    x0, y0 = int(max(0, math.floor(box[0]))), int(max(0, math.floor(box[1])))
    x1, y1 = int(min(w, math.ceil(box[2]))), int(min(h, math.ceil(box[3])))
    crop = grey[y0:y1, x0:x1]
    if crop.size == 0 or scale == 1.0:
        return crop, x0, y0, 1.0, 1.0
    ch, cw = crop.shape[:2]
    sw, sh = max(1, round(cw * scale)), max(1, round(ch * scale))
    small = cv2.resize(crop, (sw, sh), interpolation=cv2.INTER_AREA)
    return small, x0, y0, sw / cw, sh / ch


def _subpixel_peak(res: np.ndarray, loc: tuple[int, int]) -> tuple[float, float]:
    """The correlation peak refined by a parabola through it and its two neighbours on each axis."""
    x, y = int(loc[0]), int(loc[1])

    def offset(lo: float, mid: float, hi: float) -> float:
        den = lo - 2.0 * mid + hi
        return float(np.clip(0.5 * (lo - hi) / den, -0.5, 0.5)) if den < 0 else 0.0

    dx = offset(res[y, x - 1], res[y, x], res[y, x + 1]) if 0 < x < res.shape[1] - 1 else 0.0
    dy = offset(res[y - 1, x], res[y, x], res[y + 1, x]) if 0 < y < res.shape[0] - 1 else 0.0
    return x + dx, y + dy


def _track_box(track: _Track, grey: np.ndarray, margin: float) -> tuple[np.ndarray, float]:
    """Search the keyframe template around the last box; (new box in full-res pixels, NCC score)."""
    import cv2

    tpl, s = track.template, track.scale
    th, tw = tpl.shape[:2]
    if th < 4 or tw < 4:
        return track.box, 0.0
    b = track.box
    bw, bh = b[2] - b[0], b[3] - b[1]
    mx, my = margin * bw + 4 / s, margin * bh + 4 / s
    win, wx0, wy0, sx, sy = _scaled_crop(grey, (b[0] - mx, b[1] - my, b[2] + mx, b[3] + my), s)
    if win.shape[0] < th or win.shape[1] < tw:
        return track.box, 0.0
    res = cv2.matchTemplate(win, tpl, cv2.TM_CCOEFF_NORMED)
    _, score, _, loc = cv2.minMaxLoc(res)
    if not math.isfinite(score):  # a flat template or window
        return track.box, 0.0
    px, py = _subpixel_peak(res, loc)  # one template pixel is 1/s image pixels: refine the peak
    # the template was cut at the keyframe box's integer pixels: keep the box's sub-pixel offset
    ox, oy = b[0] - math.floor(max(0.0, b[0])), b[1] - math.floor(max(0.0, b[1]))
    nx0, ny0 = wx0 + px / sx + ox, wy0 + py / sy + oy
    return np.array([nx0, ny0, nx0 + bw, ny0 + bh]), float(score)


def _as_imu(imu: Any, index: int) -> ImuReading | None:
    if imu is None or isinstance(imu, ImuReading):
        return imu
    if isinstance(imu, dict):
        return ImuReading.parse_input(imu, f"IMU reading of frame {index}")
    from .errors import ImuError

    raise ImuError(
        f"IMU reading of frame {index} must be an ImuReading or a dict, got {type(imu).__name__}"
    )


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


class Streamer:
    """Runs a Pipeline over a sequence of frames; `Pipeline.stream` is the usual way in."""

    def __init__(
        self, pipeline: Pipeline, options: StreamOptions | None = None, material: str | None = None
    ):
        self.pipe = pipeline
        self.opt = options or StreamOptions()
        self.material = material
        self.track: _Track | None = None
        self._next_id = 0
        self._need_detect = "first frame"
        self.plan: GraspPlan | None = None
        self.weight: WeightEstimate | None = None
        # the last tracked-frame planning: its inputs and (material, weight, plan); between
        # detections the fused size and material stay put, so an unchanged IMU reading needs no
        # second Monte Carlo plan
        self._planned: tuple[tuple, tuple] | None = None
        self._last_marker: MarkerPose | None = None
        self._pending: tuple | None = None  # (future, frame index, grey frame, box then, time then)
        self._executor = None
        self._sizer = (
            None  # the tracking frames' own marker finder, so they never wait for the worker
        )
        if self.opt.background_detection:
            from concurrent.futures import ThreadPoolExecutor

            from .detect.marker import MarkerDetector
            from .detect.sizing import ArucoSizer

            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="visgrasp-detect")
            if type(pipeline.marker_detector) in (MarkerDetector, ArucoSizer):
                md = pipeline.marker_detector
                self._sizer = MarkerDetector(md.config, md.camera)

    # ------------------------------------------------------------------------------------ api
    def frames(
        self, frames: Iterable[Any], imu_stream: Iterable[Any] | None = None
    ) -> Iterator[StreamFrame]:
        imus = iter(imu_stream) if imu_stream is not None else None
        try:
            for index, frame in enumerate(frames):
                imu_raw = next(imus, None) if imus is not None else None
                yield self.step(index, frame, imu_raw)
        finally:
            self.close()

    def wait(self) -> None:
        """Wait for a background detection in flight (its result is taken in at the next frame)."""
        if self._pending is not None:
            self._pending[0].exception()

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)
            self._executor = None

    def step(self, index: int, frame: Any, imu_raw: Any = None) -> StreamFrame:
        t0 = time.perf_counter()
        base: dict[str, Any] = {"index": index, "timings_ms": {}, "warnings": []}
        if frame is None:
            return self._bad(base, "dropped", "frame dropped (no image from the source)", t0)
        try:
            imu = _as_imu(imu_raw, index)
        except VisgraspError as exc:
            return self._bad(base, "error", _one_line(exc), t0)
        try:
            img, notes = load_image(frame)
        except ImageError as exc:
            return self._bad(base, "corrupt", _one_line(exc), t0)
        base["warnings"].extend(notes)
        base["timings_ms"]["load"] = (time.perf_counter() - t0) * 1000.0
        if self._need_detect:
            return self._detect(base, img, imu, self._need_detect, t0)
        return self._follow(base, img, imu, t0)

    # ------------------------------------------------------------------------------ helpers
    def _detect(
        self, base: dict, img: np.ndarray, imu: ImuReading | None, reason: str, t0: float
    ) -> StreamFrame:
        try:
            result = self.pipe.run(img, imu, material=self.material)
        except VisgraspError as exc:
            partial = getattr(exc, "partial", None)
            status: Status = (
                "no-marker"
                if isinstance(exc, MarkerError)
                else ("no-target" if isinstance(exc, NoTargetError) else "error")
            )
            self._need_detect = reason if status != "no-marker" else "after the marker was lost"
            if status == "no-marker":
                self.track = None  # the marker defines the plane the size is measured in
            extra = {"marker": partial.marker, "result": partial} if partial is not None else {}
            return self._bad({**base, **extra}, status, _one_line(exc), t0)
        grey = _grey(img)
        if self.track is not None and self.track.same_object(
            result.target, self.track.box, self.opt
        ):
            self.track.update(result, grey, self.opt, base["index"], base["warnings"])
        else:
            self.track = _Track(self._next_id, result, grey, self.opt, base["index"])
            self._next_id += 1
        self._need_detect = ""
        self._last_marker = result.marker
        base["warnings"].extend(result.warnings)
        return self._finish(
            base, "detect", reason, result.marker, imu, t0, result=result, score=1.0
        )

    def _follow(
        self, base: dict, img: np.ndarray, imu: ImuReading | None, t0: float
    ) -> StreamFrame:
        pipe, track = self.pipe, self.track
        assert track is not None
        h, w = img.shape[:2]
        t = time.perf_counter()
        grey = _grey(img)  # once, for the marker search and the tracker
        try:
            camera = pipe.camera_for(w, h, base["warnings"])
            # searched next to where it was (then the whole frame); with the stream's own finder
            # (background detection) it never waits for the pipeline's lock
            marker = pipe.find_marker(
                grey, imu, camera, roi=self._marker_roi(w, h), finder=self._sizer
            )
            base["warnings"].extend(pipe.marker_detector.marker_warnings(marker))
        except MarkerError as exc:
            self.track, self._need_detect, self._last_marker = (
                None,
                "after the marker was lost",
                None,
            )
            return self._bad(base, "no-marker", _one_line(exc), t0)
        except VisgraspError as exc:
            return self._bad(base, "error", _one_line(exc), t0)
        base["timings_ms"]["marker"] = (time.perf_counter() - t) * 1000.0
        self._last_marker = marker
        merged = self._take_background(base)
        track = self.track
        assert track is not None
        t = time.perf_counter()
        box, score = _track_box(track, grey, self.opt.search_margin)
        base["timings_ms"]["track"] = (time.perf_counter() - t) * 1000.0
        side = float(np.linalg.norm(np.subtract(marker.corners_px[0], marker.corners_px[1])))
        shift = float(np.linalg.norm(np.asarray(marker.center_px) - track.key_marker_center))
        reason = ""
        # after a refresh that found nothing while the tracker held on, wait a period (5 frames
        # when there is none) before the next one rather than detecting again every frame
        since = base["index"] - max(track.key_index, track.failed_refresh_index)
        backoff = track.failed_refresh_index > track.key_index and since < (
            self.opt.detect_every or 5
        )
        if score < self.opt.min_track_score:
            reason = (
                f"target lost by the tracker (match {score:.2f} < {self.opt.min_track_score:.2f})"
            )
        elif shift > self.opt.max_marker_shift_sides * side and not backoff:
            reason = "the hand moved since the last detection"
        elif self.opt.detect_every and since >= self.opt.detect_every:
            reason = f"period ({self.opt.detect_every} frames)"
        box = np.clip(box, [0, 0, 0, 0], [w, h, w, h])
        if not reason and (box[2] - box[0] < 1 or box[3] - box[1] < 1):
            reason = "target left the frame"
        elif score >= self.opt.min_track_score:
            track.box = box  # where the new detection is matched against
        if reason and self._executor is not None and score >= self.opt.min_track_score:
            if self._pending is None:  # a refresh in the background; this frame is tracked
                self._pending = (
                    self._executor.submit(self.pipe.run, img, imu, self.material),
                    base["index"],
                    grey,
                    box.copy(),
                    t0,
                )
            reason = ""
        if reason and score >= self.opt.min_track_score:
            rec = self._detect(base, img, imu, reason, t0)
            if rec.status != "no-target" or self.track is not track:
                return rec
            # the detector missed what the tracker still holds: keep the tracked target
            self._need_detect = ""
            track.failed_refresh_index = base["index"]
            base["warnings"].append(
                f"{reason}: the detection found no target ({rec.message}); "
                "the tracked target is kept"
            )
            reason = ""
        if reason:
            return self._detect(base, img, imu, reason, t0)
        return self._finish(
            base,
            "track",
            None,
            marker,
            imu,
            t0,
            score=score,
            result=merged[0] if merged else None,
            result_index=merged[1] if merged else None,
        )

    def _take_background(self, base: dict) -> tuple[GraspResult, int] | None:
        """Take in a finished background detection: the track's template, size and material
        now come from that frame."""
        if self._pending is None or not self._pending[0].done():
            return None
        future, k, grey_k, box_k, t_k = self._pending
        self._pending = None
        try:
            result = future.result()
        except VisgraspError as exc:
            base["warnings"].append(f"background detection of frame {k} failed: {_one_line(exc)}")
            if self.track is not None:
                self.track.failed_refresh_index = k
            return None
        track = self.track
        if track is None or k < track.key_index:  # a detection since then is newer
            return None
        if track.same_object(result.target, box_k, self.opt):
            track.update(result, grey_k, self.opt, k, base["warnings"], key_time=t_k)
        else:
            self.track = _Track(self._next_id, result, grey_k, self.opt, k)
            self.track.key_time = t_k
            self._next_id += 1
        base["warnings"].extend(f"frame {k}: {w}" for w in result.warnings)
        return result, k

    def _marker_roi(self, w: int, h: int) -> tuple[int, int, int, int] | None:
        """The region of the last marker, grown by two of its sides for the motion between frames."""
        m = self._last_marker
        if m is None:
            return None
        pts = np.asarray(m.corners_px)
        grow = max(48.0, 2.0 * float(np.linalg.norm(pts[0] - pts[1])))
        x0, y0 = pts.min(axis=0) - grow
        x1, y1 = pts.max(axis=0) + grow
        return int(max(0, x0)), int(max(0, y0)), int(min(w, x1 + 1)), int(min(h, y1 + 1))

    def _finish(
        self,
        base: dict,
        mode: str,
        reason: str | None,
        marker: MarkerPose,
        imu: ImuReading | None,
        t0: float,
        result: GraspResult | None = None,
        score: float | None = None,
        result_index: int | None = None,
    ) -> StreamFrame:
        track = self.track
        assert track is not None
        t = time.perf_counter()
        if result is not None and result_index is None:
            result_index = base["index"]
        if result is not None and result_index == base["index"] and len(track.fusion.views) == 1:
            weight, plan, material = result.weight, result.plan, result.material  # exactly run's
        else:
            try:
                material, weight, plan = self._plan(track, imu)
            except (
                ValidationError
            ) as exc:  # a record its own checks refuse: no plan rather than a wrong one
                err = from_validation(
                    exc, "stream planning produced an invalid record", PlanningError
                )
                return self._bad(base, "error", _one_line(err), t0)
            except VisgraspError as exc:
                return self._bad(base, "error", _one_line(exc), t0)
        self.weight, self.plan = weight, plan
        base["timings_ms"]["plan"] = (time.perf_counter() - t) * 1000.0
        base["timings_ms"]["total"] = (time.perf_counter() - t0) * 1000.0
        fresh = result is not None and mode == "detect"
        target = Detection(
            category=track.category,
            bbox_xyxy=tuple(float(v) for v in track.box),
            score=result.target.score if fresh else 1.0,
            source="detector" if fresh else "tracker",
        )
        return StreamFrame(
            **base,
            status="ok",
            mode=mode,
            refresh_reason=reason,
            marker=marker,
            track_id=track.id,
            target=target,
            track_score=score,
            size=track.size,
            size_views=len(track.fusion.views),
            weight=weight,
            material=material,
            plan=plan,
            plan_age_frames=base["index"] - track.key_index,
            plan_age_s=time.perf_counter() - track.key_time,
            result=result,
            result_index=result_index,
        )

    def _plan(self, track: _Track, imu: ImuReading | None):
        """Weight and plan from the fused size, the track's material and this frame's IMU reading,
        by the pipeline's own weight and plan policy (the quantile planner by default)."""
        mat = track.material
        assert mat is not None
        key = (track.category, track.size, mat, imu, track.occluded)
        if self._planned is not None and self._planned[0] == key:
            return self._planned[1]
        mat, weight, plan, _ = self.pipe.plan_for(
            track.category, track.size, mat, imu, occluded=track.occluded
        )
        self._planned = (key, (mat, weight, plan))
        return mat, weight, plan

    def _bad(self, base: dict, status: Status, message: str, t0: float) -> StreamFrame:
        base["timings_ms"]["total"] = (time.perf_counter() - t0) * 1000.0
        track = self.track
        extra: dict[str, Any] = {}
        if track is not None:  # the last plan stays available, with its age
            extra = dict(
                track_id=track.id,
                size=track.size,
                size_views=len(track.fusion.views),
                weight=self.weight,
                material=track.material,
                plan=self.plan,
                plan_age_frames=base["index"] - track.key_index,
                plan_age_s=time.perf_counter() - track.key_time,
            )
        return StreamFrame(**base, **extra, status=status, mode="none", message=message)


def stream(
    pipeline: Pipeline,
    frames: Iterable[Any],
    imu_stream: Iterable[Any] | None = None,
    options: StreamOptions | None = None,
    material: str | None = None,
) -> Iterator[StreamFrame]:
    """Yield one StreamFrame per frame (see `Pipeline.stream`)."""
    return Streamer(pipeline, options, material).frames(frames, imu_stream)


def video_frames(source: str) -> Iterator[np.ndarray | None]:
    """Frames of a video file or a camera (a device index such as "0") through cv2.VideoCapture.

    A read that fails inside a file that says it has more frames yields None (a dropped frame);
    the end of the file or the camera closing ends the iteration.
    """
    import cv2

    dev = source.isdigit()
    if not dev and not Path(source).is_file():
        raise ImageError(f"video file not found: {source}")
    cap = cv2.VideoCapture(int(source) if dev else source)
    if not cap.isOpened():
        raise ImageError(f"cannot open {'camera device' if dev else 'video'} {source}")
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if not dev else -1
    misses, read = 0, 0
    try:
        while True:
            ok, frame = cap.read()
            if ok and frame is not None:
                misses, read = 0, read + 1
                yield frame
                continue
            misses += 1
            if (not dev and (total <= 0 or read + misses > total)) or misses > 30:
                return
            read += 1
            yield None
    finally:
        cap.release()


def _grey(img: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
