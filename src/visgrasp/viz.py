"""Pictures of what each stage saw, drawn from the records alone (a Pipeline.run result, a
step_through record or a JSON-loaded one); top floor, beside cli and eval.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .camera import Camera
from .errors import InputError, VisgraspError, require
from .images import load_image
from .records import (
    FINGERS,
    MATERIALS,
    Detection,
    GraspPlan,
    GraspResult,
    MarkerPose,
    MaterialEstimate,
    ObjectSize,
    TargetSelection,
    WeightEstimate,
)

# Every draw_* function takes the image (a path or an HxWx3 uint8 BGR array) and either the whole
# GraspResult or the one record step_through yields for its stage, and returns a new BGR image of
# the same size, leaving the input untouched. Parts a record lacks (no mask, no IMU, no second
# pose) are left out rather than guessed. force_trace returns a matplotlib figure (extra "eval").

# Colours (BGR). Axes follow the usual x red, y green, z blue.
GREY = (170, 170, 170)
TARGET = (0, 200, 0)
MARKER = (0, 255, 255)
SIZE = (255, 160, 0)
TEXT = (60, 230, 60)
AXES = ((0, 0, 255), (0, 200, 0), (255, 0, 0))
MATERIAL_BGR = {
    "ceramic": (60, 60, 220),
    "glass": (220, 160, 40),
    "metal": (170, 170, 170),
    "plastic": (60, 200, 60),
    "wood": (40, 110, 170),
}
_EXTRA_BGR = [(200, 60, 200), (40, 200, 220), (120, 40, 120), (0, 128, 255), (128, 255, 0)]
FONT = cv2.FONT_HERSHEY_SIMPLEX


def material_colour(name: str, classes: Sequence[str] = MATERIALS) -> tuple[int, int, int]:
    """A fixed colour per material (the paper's five, then a palette by position)."""
    if name in MATERIAL_BGR:
        return MATERIAL_BGR[name]
    others = [c for c in classes if c not in MATERIAL_BGR]
    k = others.index(name) if name in others else sum(map(ord, name))
    return _EXTRA_BGR[k % len(_EXTRA_BGR)]


# ------------------------------------------------------------------------------------ helpers
def _canvas(image, result: GraspResult | None = None) -> np.ndarray:
    img, _ = load_image(image)
    if result is not None and result.image_size != (0, 0):
        w, h = result.image_size
        if (img.shape[1], img.shape[0]) != (w, h):
            raise InputError(
                f"image is {img.shape[1]}x{img.shape[0]} px but the record was made on a {w}x{h} image"
            )
    return img.copy()  # load_image may hand back the caller's own array


def _scale(img: np.ndarray) -> float:
    """Line and text scale: 1 at 640 px wide, growing with the image."""
    return max(1.0, img.shape[1] / 640.0)


def _text(img, text: str, org, colour=TEXT, scale: float = 1.0, band: bool = True) -> None:
    """Text at ``org`` (left, baseline), on a dark band so that it reads on any background."""
    fs, th = 0.42 * scale, max(1, round(scale))
    (tw, tht), base = cv2.getTextSize(text, FONT, fs, th)
    x = int(min(max(0, org[0]), max(0, img.shape[1] - tw - 4)))
    y = int(min(max(tht + 3, org[1]), img.shape[0] - base - 2))
    if band:
        sub = img[max(0, y - tht - 3) : y + base + 2, max(0, x - 2) : x + tw + 2]
        sub[:] = (sub * 0.35).astype(img.dtype)
    cv2.putText(img, text, (x, y), FONT, fs, colour, th, cv2.LINE_AA)


def _label_block(img: np.ndarray, lines: list[str], x: float, y_top: float, scale: float) -> None:
    """Text lines on a dark band just above y_top (below it when there is no room above)."""
    fs, th = 0.45 * scale, max(1, round(scale))
    lh = int(16 * scale)
    width = max(cv2.getTextSize(t, FONT, fs, th)[0][0] for t in lines) + 8
    height = lh * len(lines) + 6
    top = int(y_top) - height - 2
    if top < 0:
        top = int(y_top) + 2
    top = min(top, max(0, img.shape[0] - height))
    x = int(min(max(0, x), max(0, img.shape[1] - width)))
    sub = img[top : top + height, x : x + width]
    sub[:] = (sub * 0.35).astype(img.dtype)
    for i, text in enumerate(lines):
        cv2.putText(img, text, (x + 4, top + lh * (i + 1) - 2), FONT, fs, TEXT, th, cv2.LINE_AA)


def _pt(p) -> tuple[int, int]:
    return int(round(float(p[0]))), int(round(float(p[1])))


def _box(img, bbox, colour, thickness: int) -> None:
    x0, y0, x1, y1 = bbox
    cv2.rectangle(img, _pt((x0, y0)), _pt((x1, y1)), colour, thickness)


def _dashed(img, p0, p1, colour, thickness: int, dash_px: float = 6.0) -> None:
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    n = max(1, int(np.linalg.norm(p1 - p0) / dash_px))
    for k in range(0, n, 2):
        a = p0 + (p1 - p0) * (k / n)
        b = p0 + (p1 - p0) * (min(k + 1, n) / n)
        cv2.line(img, _pt(a), _pt(b), colour, thickness, cv2.LINE_AA)


def _camera(img: np.ndarray, camera: Camera | None) -> Camera:
    """The given camera at this image's size, or the paper's glasses rescaled to it."""
    h, w = img.shape[:2]
    cam = camera or Camera.paper_default()
    return cam if (cam.width, cam.height) == (w, h) else cam.scaled_to(w, h)


def _project(points_marker_cm, rvec, tvec_cm, cam: Camera) -> np.ndarray | None:
    """Marker-frame points (N,3) to pixels (N,2); None when any is behind the camera."""
    rmat = cv2.Rodrigues(np.asarray(rvec, np.float64))[0]
    pc = np.asarray(points_marker_cm, np.float64).reshape(-1, 3) @ rmat.T + np.asarray(
        tvec_cm, np.float64
    )
    if np.any(pc[:, 2] <= 1e-6):
        return None
    return cam.project(pc)


def _parts(record, kind: type):
    """(the stage record of `kind`, the GraspResult or None) from either of them."""
    if isinstance(record, GraspResult):
        stages: dict[type, object] = {
            Detection: record.target,
            MarkerPose: record.marker,
            TargetSelection: record.selection,
            ObjectSize: record.size,
            MaterialEstimate: record.material,
            WeightEstimate: record.weight,
            GraspPlan: record.plan,
        }
        return stages[kind], record
    if record is None or isinstance(record, kind):
        return record, None
    raise InputError(f"expected a GraspResult or a {kind.__name__}, got {type(record).__name__}")


# --------------------------------------------------------------------------------- detections
def draw_detections(
    image, record: GraspResult | Sequence[Detection], target: Detection | None = None
) -> np.ndarray:
    """Every detection with its category and score (grey), the chosen target (green, thick)."""
    if isinstance(record, GraspResult):
        img, dets = _canvas(image, record), list(record.detections)
        target = target or record.target
    elif isinstance(record, Sequence) and all(isinstance(d, Detection) for d in record):
        img, dets = _canvas(image), list(record)
    else:
        raise InputError(
            f"expected a GraspResult or a list of Detection, got {type(record).__name__}"
        )
    s = _scale(img)
    th = max(1, round(s))
    for d in dets:
        if target is not None and d == target:
            continue
        _box(img, d.bbox_xyxy, GREY, th)
        # under the box: the target's label takes the space above, and boxes often overlap
        _text(
            img,
            f"{d.category} {d.score:.2f}",
            (d.bbox_xyxy[0] + 2, d.bbox_xyxy[3] + 16 * s),
            GREY,
            s,
        )
    if target is not None:
        _box(img, target.bbox_xyxy, TARGET, 2 * th)
        _text(
            img,
            f"target: {target.category} {target.score:.2f}",
            (target.bbox_xyxy[0] + 2, target.bbox_xyxy[1] - 4),
            TARGET,
            s,
        )
    return img


# ------------------------------------------------------------------------------------- marker
def draw_marker(
    image,
    record: GraspResult | MarkerPose,
    camera: Camera | None = None,
    both_poses: bool | None = None,
) -> np.ndarray:
    """The marker outline, id and axes of the chosen pose; with ``both_poses`` (default: when the
    pose is ambiguous) the other IPPE solution's axes too, dashed, with both reprojection errors."""
    marker, result = _parts(record, MarkerPose)
    img = _canvas(image, result)
    if marker is None:
        return img
    cam = _camera(img, camera)
    s = _scale(img)
    th = max(1, round(s))
    corners = np.asarray(marker.corners_px, np.float64)
    cv2.polylines(img, [np.round(corners).astype(np.int32)], True, MARKER, th, cv2.LINE_AA)
    cv2.circle(img, _pt(corners[0]), 2 * th, MARKER, -1)  # corner 0 fixes the marker's orientation
    length = 1.5 * marker.side_cm
    axes_m = np.array([[0, 0, 0], [length, 0, 0], [0, length, 0], [0, 0, length]], np.float64)
    show_alt = marker.ambiguous if both_poses is None else both_poses
    if show_alt and marker.alternative_rvec is not None and marker.alternative_tvec_cm is not None:
        alt = _project(axes_m, marker.alternative_rvec, marker.alternative_tvec_cm, cam)
        if alt is not None:
            for k in range(3):
                _dashed(img, alt[0], alt[k + 1], AXES[k], th)
    main = _project(axes_m, marker.rvec, marker.tvec_cm, cam)
    if main is not None:
        for k in range(3):
            cv2.arrowedLine(
                img, _pt(main[0]), _pt(main[k + 1]), AXES[k], 2 * th, cv2.LINE_AA, tipLength=0.15
            )
    lines = [
        f"marker {marker.marker_id}: {marker.tvec_cm[2]:.1f} cm away, tilt {marker.tilt_deg:.0f} deg",
        f"pose {marker.pose_choice}, error {marker.reprojection_error_px:.2f} px",
    ]
    if marker.alternative_reprojection_error_px is not None:
        lines[-1] += f" (other {marker.alternative_reprojection_error_px:.2f} px)"
    if marker.ambiguous:
        lines.append("AMBIGUOUS: other pose dashed")
    x0, y0 = corners.min(axis=0)
    _label_block(img, lines, x0 - 20 * s, y0 - 8 * s, s * 0.8)
    return img


# ------------------------------------------------------------------------------ Eq. 4 selection
def draw_selection(
    image,
    record: GraspResult | TargetSelection,
    marker: MarkerPose | None = None,
    detections: Sequence[Detection] | None = None,
) -> np.ndarray:
    """Eq. 4: a line from the marker to each candidate labelled with its distance d_n; the chosen
    one (smallest d_n) green. Without the marker the distances sit at the boxes' centres; without
    the detection list only the target's is drawn."""
    sel, result = _parts(record, TargetSelection)
    img = _canvas(image, result)
    if result is not None:
        marker = marker or result.marker
        detections = detections if detections is not None else result.detections
    if sel is None:
        return img
    s = _scale(img)
    th = max(1, round(s))
    if detections is not None and len(detections) == len(sel.distances):
        cands = list(enumerate(detections))
    else:
        cands = [(sel.index, sel.target)]
    m = None if marker is None else np.asarray(marker.center_px, float)
    for i, det in sorted(cands, key=lambda c: c[0] == sel.index):  # the target last, on top
        chosen = i == sel.index
        colour = TARGET if chosen else GREY
        c = np.asarray(det.center, float)
        if m is not None:
            cv2.line(img, _pt(m), _pt(c), colour, (2 if chosen else 1) * th, cv2.LINE_AA)
            at = (m + c) / 2.0
        else:
            at = c
        cv2.circle(img, _pt(c), 3 * th, colour, -1)
        _text(img, f"d{i} = {sel.distances[i]:.0f} px", (at[0] + 6 * s, at[1] - 4 * s), colour, s)
    if m is not None:
        cv2.drawMarker(img, _pt(m), MARKER, cv2.MARKER_CROSS, int(14 * s), th)
        _text(
            img,
            f"Eq. 4: w0 {sel.w0:g}, w1 {sel.w1:g}, {sel.handedness} hand",
            (m[0] + 10 * s, m[1] + 22 * s),
            MARKER,
            s,
        )
    return img


# ------------------------------------------------------------------------------------- size
def _size_quad(
    size: ObjectSize, marker: MarkerPose | None, target: Detection | None, cam: Camera
) -> np.ndarray | None:
    """The measured quadrilateral in pixels, corners in the order of ``corners_marker_cm``.

    A world fit (``size.model`` set) measures the object itself, not an outline in a plane: it
    has no plane corners, and its dimensions are drawn along the target's box."""
    if (size.method == "bbox" or _world_fit(size)) and target is not None:
        x0, y0, x1, y1 = target.bbox_xyxy  # e, f, g, h of Eq. 6 by construction
        return np.array([[x0, y1], [x1, y1], [x1, y0], [x0, y0]], float)
    if marker is None or len(size.corners_marker_cm) != 4:
        return None
    # The corners are in the plane the size was measured in: the marker's own, or (the paper's
    # Eq. 6-9) the plane at the marker's depth facing the camera. Take whichever lands on the target.
    quads = [
        q
        for q in (
            _project(size.corners_marker_cm, marker.rvec, marker.tvec_cm, cam),
            _project(size.corners_marker_cm, (math.pi, 0.0, 0.0), marker.tvec_cm, cam),
        )
        if q is not None and np.all(np.isfinite(q))
    ]
    if not quads:
        return None
    if target is None:
        return quads[0]
    centre = np.asarray(target.center, float)
    return min(quads, key=lambda q: float(np.linalg.norm(q.mean(axis=0) - centre)))


def _world_fit(size: ObjectSize) -> bool:
    return size.model is not None and len(size.corners_marker_cm) != 4


def _dimension(img, a, b, outward, label: str, rel_std: float, s: float) -> None:
    """A dimension line parallel to edge a-b, offset outward, with a +-1 sigma bracket at its end."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    th = max(1, round(s))
    off = outward * 12 * s
    pa, pb = a + off, b + off
    tip = min(0.5, 10 * s / max(1.0, float(np.linalg.norm(pb - pa))))  # arrow heads ~10 px long
    cv2.arrowedLine(img, _pt(pa), _pt(pb), SIZE, th, cv2.LINE_AA, tipLength=tip)
    cv2.arrowedLine(img, _pt(pb), _pt(pa), SIZE, th, cv2.LINE_AA, tipLength=tip)
    for p, q in ((a, pa), (b, pb)):
        cv2.line(img, _pt(p), _pt(q + outward * 3 * s), SIZE, 1, cv2.LINE_AA)
    along = (pb - pa) / max(1e-9, np.linalg.norm(pb - pa))
    sig = rel_std * np.linalg.norm(pb - pa)  # 1 sigma of the length, in pixels along the edge
    if sig >= 0.5:
        lo, hi = pb - along * sig + outward * 5 * s, pb + along * sig + outward * 5 * s
        cv2.line(img, _pt(lo), _pt(hi), SIZE, th, cv2.LINE_AA)
        for p in (lo, hi):
            cv2.line(img, _pt(p - outward * 3 * s), _pt(p + outward * 3 * s), SIZE, th, cv2.LINE_AA)
    # a label along a steep edge sits near its upper end, clear of the hand below the target
    steep = abs(along[1]) > abs(along[0])
    upper, lower = (pa, pb) if pa[1] <= pb[1] else (pb, pa)
    mid = (upper + 0.2 * (lower - upper) if steep else (pa + pb) / 2.0) + outward * 14 * s
    tw = cv2.getTextSize(label, FONT, 0.42 * s, max(1, round(s)))[0][0]
    x = (
        mid[0] - tw / 2
        if abs(outward[1]) >= abs(outward[0])
        else (mid[0] if outward[0] > 0 else mid[0] - tw)
    )
    _text(img, label, (x, mid[1] + 5 * s), SIZE, s)


def draw_size(
    image,
    record: GraspResult | ObjectSize,
    marker: MarkerPose | None = None,
    target: Detection | None = None,
    camera: Camera | None = None,
) -> np.ndarray:
    """The measured width and height (cm, +-1 sigma) as dimension lines along the measured axes:
    the box edges (bbox method) or the mask's principal axes (mask method), projected from the
    marker plane with the marker pose. A world fit's own dimensions (no plane corners) are drawn
    along the target's box, the width label naming the fit's model."""
    size, result = _parts(record, ObjectSize)
    img = _canvas(image, result)
    if result is not None:
        marker, target = marker or result.marker, target or result.target
    if size is None:
        return img
    s = _scale(img)
    label_w = f"w {size.width_cm:.1f} +- {size.width_std_cm:.1f} cm"
    if size.model is not None:
        label_w += f" ({size.model})"
    label_h = f"h {size.height_cm:.1f} +- {size.height_std_cm:.1f} cm"
    quad = _size_quad(size, marker, target, _camera(img, camera))
    if quad is None:  # nothing to place it on: the numbers alone
        _label_block(img, [f"size ({size.method})", label_w, label_h], 4, 4, s)
        return img
    cv2.polylines(img, [np.round(quad).astype(np.int32)], True, SIZE, max(1, round(s)), cv2.LINE_AA)
    # which edge is the width: e-f for the box; for a mask the axis nearer the marker's x axis
    width_edge = 0
    if _world_fit(size) and target is not None and size.model == "lying":
        # lying: w is the shorter extent, h the longer: put h along the box's longer side
        x0, y0, x1, y1 = target.bbox_xyxy
        width_edge = 1 if (x1 - x0) > (y1 - y0) else 0
    elif size.method != "bbox" and len(size.corners_marker_cm) == 4:
        cm = np.asarray(size.corners_marker_cm, float)[:, :2]
        e01, e12 = cm[1] - cm[0], cm[2] - cm[1]
        if abs(e12[0]) / max(1e-9, np.linalg.norm(e12)) > abs(e01[0]) / max(
            1e-9, np.linalg.norm(e01)
        ):
            width_edge = 1
    centre = quad.mean(axis=0)
    for k, (label, val, std) in enumerate(
        ((label_w, size.width_cm, size.width_std_cm), (label_h, size.height_cm, size.height_std_cm))
    ):
        i = (
            width_edge + k
        ) % 2  # edge i-(i+1) and the edge opposite it: take the nearer the image bottom/right
        edges = [(i, i + 1), (i + 2, (i + 3) % 4)]
        a, b = max(edges, key=lambda e: float((quad[e[0]] + quad[e[1]]).sum()))
        mid = (quad[a] + quad[b]) / 2.0
        out = mid - centre
        out = out / max(1e-9, np.linalg.norm(out))
        _dimension(img, quad[a], quad[b], out, label, std / val, s)
    return img


# ---------------------------------------------------------------------------------- material
def _region_paint(img: np.ndarray, mask: np.ndarray, colour, alpha: float = 0.45) -> None:
    if mask.shape != img.shape[:2]:
        raise InputError(
            f"material mask is {mask.shape[1]}x{mask.shape[0]} px, the image "
            f"{img.shape[1]}x{img.shape[0]}"
        )
    img[mask] = (alpha * np.asarray(colour, float) + (1 - alpha) * img[mask]).astype(np.uint8)


def _bars(
    img, probs: Mapping[str, float], label: str, x: float, y: float, s: float, title: str
) -> None:
    """Horizontal probability bars, the estimate's label marked, top-left at (x, y)."""
    names = list(probs)
    lh, bar_w = int(15 * s), int(90 * s)
    name_w = max(cv2.getTextSize(n, FONT, 0.4 * s, 1)[0][0] for n in names + [title[:14]])
    width, height = name_w + bar_w + int(60 * s), lh * (len(names) + 1) + 6
    x = int(min(max(0, x), max(0, img.shape[1] - width)))
    y = int(min(max(0, y), max(0, img.shape[0] - height)))
    sub = img[y : y + height, x : x + width]
    sub[:] = (sub * 0.3).astype(img.dtype)
    th = max(1, round(s))
    cv2.putText(img, title, (x + 4, y + lh - 2), FONT, 0.4 * s, TEXT, th, cv2.LINE_AA)
    for k, n in enumerate(names):
        yy = y + lh * (k + 2) - 2
        p = float(probs[n])
        colour = material_colour(n, names)
        cv2.putText(
            img,
            n,
            (x + 4, yy),
            FONT,
            0.4 * s,
            (255, 255, 255) if n == label else GREY,
            th,
            cv2.LINE_AA,
        )
        bx = x + name_w + 10
        cv2.rectangle(img, (bx, yy - lh + 5), (bx + max(1, int(bar_w * p)), yy), colour, -1)
        cv2.putText(img, f"{p:.0%}", (bx + bar_w + 4, yy), FONT, 0.4 * s, TEXT, th, cv2.LINE_AA)


def draw_material(
    image,
    record: GraspResult | MaterialEstimate,
    target: Detection | None = None,
    alpha: float = 0.45,
) -> np.ndarray:
    """The CAM/CRF material map blended in (``region_masks``; else the label's ``mask``), and the
    class probabilities as bars beside the target."""
    mat, result = _parts(record, MaterialEstimate)
    img = _canvas(image, result)
    if result is not None:
        target = target or result.target
    if mat is None:
        return img
    s = _scale(img)
    classes = list(mat.probabilities) or [mat.label]
    if mat.region_masks:
        for name, rle in mat.region_masks.items():
            _region_paint(img, rle.decode(), material_colour(name, classes), alpha)
    elif mat.mask is not None:
        _region_paint(img, mat.mask.decode(), material_colour(mat.label, classes), alpha)
    if (
        mat.source == "conservative"
    ):  # the label is the worst case planned for, not the classifier's
        title = f"unsure: planned as {mat.label}"
    else:
        title = f"{mat.label} ({mat.source}, {mat.confidence:.0%})"
    probs = mat.probabilities or {mat.label: mat.confidence}
    if target is not None:
        x0, y0, x1, _ = target.bbox_xyxy
        width = int(200 * s)
        x = x1 + 8 * s if x1 + 8 * s + width <= img.shape[1] else x0 - width - 8 * s
        _bars(img, probs, mat.label, x, y0, s, title)
    else:
        _bars(img, probs, mat.label, 4, 4, s, title)
    return img


# ------------------------------------------------------------------------------------ weight
def draw_weight(
    image, record: GraspResult | WeightEstimate, target: Detection | None = None
) -> np.ndarray:
    """The estimated mass with its bounds, the mass the plan uses and the rule, above the target."""
    weight, result = _parts(record, WeightEstimate)
    img = _canvas(image, result)
    if result is not None:
        target = target or result.target
    if weight is None:
        return img
    s = _scale(img)
    lines = [f"{weight.grams:.0f} g ({weight.lower_g:.0f} - {weight.upper_g:.0f} g)"]
    if weight.planning_g is not None and abs(weight.planning_g - weight.grams) > 0.5:
        lines.append(f"plan for {weight.planning_g:.0f} g")
    lines.append(f"rule: {weight.rule}")
    if weight.density_g_cm3 is not None:
        lines.append(f"density {weight.density_g_cm3:g} g/cm3")
    if target is not None:
        x0, y0, x1, y1 = target.bbox_xyxy
        cv2.rectangle(img, _pt((x0, y0)), _pt((x1, y1)), TARGET, max(1, round(s)))
        _label_block(img, lines, x0, y0, s)
    else:
        _label_block(img, lines, 4, 4, s)
    return img


# ------------------------------------------------------------------------------- hand diagram
# Finger bases and tip offsets of a right hand seen from its back, thumb on the left, in a unit
# square (x right, y down).
_FINGER_GEOMETRY = {
    "thumb": ((0.30, 0.70), (-0.20, -0.17)),
    "index": ((0.37, 0.52), (-0.04, -0.30)),
    "middle": ((0.49, 0.50), (0.0, -0.33)),
    "ring": ((0.61, 0.52), (0.04, -0.30)),
    "little": ((0.72, 0.56), (0.07, -0.23)),
}


def hand_diagram(record: GraspResult | GraspPlan, height_px: int = 320) -> np.ndarray:
    """The planned fingertip normal forces (N) and thumb torque (N*mm) on a sketch of the hand:
    each contacting fingertip a disc whose size and colour grow with its force up to the cap
    (green to red), with the numbers in a table beside it."""
    plan, _ = _parts(record, GraspPlan)
    if plan is None:
        raise InputError("the record holds no grasp plan to draw")
    if not (isinstance(height_px, int) and 120 <= height_px <= 4000):
        raise InputError(f"height_px must be an int in 120..4000, got {height_px!r}")
    H = height_px
    W = int(H * 1.75)
    img = np.full((H, W, 3), 32, np.uint8)
    s = H / 320.0
    th = max(1, round(2 * s))
    ox, oy, U = int(0.02 * H), 0, 0.98 * H  # where the unit square of the geometry sits

    def px(p):
        return int(ox + p[0] * U), int(oy + p[1] * U)

    palm = np.array(
        [px((0.32, 0.50)), px((0.78, 0.54)), px((0.74, 0.97)), px((0.38, 0.97))], np.int32
    )
    cv2.fillPoly(img, [palm], (70, 70, 70))
    cv2.polylines(img, [palm], True, (140, 140, 140), th, cv2.LINE_AA)
    cap = plan.force_cap_n
    rows = []
    for f in FINGERS:
        base, d = _FINGER_GEOMETRY[f]
        tip = px((base[0] + d[0], base[1] + d[1]))
        cv2.line(img, px(base), tip, (150, 150, 150), int(14 * s), cv2.LINE_AA)
        force = plan.finger_forces_n.get(f, 0.0)
        contact = f in plan.contact_fingers and force > 0
        if contact:
            frac = min(1.0, force / cap)
            colour = (
                0,
                int(220 * (1 - frac)),
                int(80 + 175 * frac),
            )  # green (light) to red (at the cap)
            cv2.circle(img, tip, int((6 + 14 * math.sqrt(frac)) * s), colour, -1, cv2.LINE_AA)
            _text(
                img,
                f"{force:.1f}",
                (tip[0] - int(12 * s), tip[1] - int(24 * s)),
                (255, 255, 255),
                0.9 * s,
            )
        else:
            colour = (110, 110, 110)
            cv2.circle(img, tip, int(6 * s), colour, max(1, round(s)), cv2.LINE_AA)
        rows.append((f, f"{force:.2f} N" if contact else "no contact", colour))
    # thumb torque: an arc arrow around the thumb's base
    c = px(_FINGER_GEOMETRY["thumb"][0])
    r = int(28 * s)
    cv2.ellipse(img, c, (r, r), 0, 100, 260, (255, 200, 0), th, cv2.LINE_AA)
    end = (int(c[0] + r * math.cos(math.radians(260))), int(c[1] + r * math.sin(math.radians(260))))
    cv2.arrowedLine(
        img,
        (end[0] - int(9 * s), end[1] + int(2 * s)),
        end,
        (255, 200, 0),
        th,
        cv2.LINE_AA,
        tipLength=1.0,
    )
    # the table
    x, lh = int(0.86 * H), int(24 * s)
    fs, tth = 0.5 * s, max(1, round(s))
    y = int(30 * s)
    cv2.putText(
        img,
        f"{plan.grasp_type.value} grasp",
        (x, y),
        FONT,
        0.6 * s,
        (255, 255, 255),
        tth,
        cv2.LINE_AA,
    )
    y += int(8 * s)
    for f, v, colour in rows:
        y += lh
        cv2.circle(img, (x + int(6 * s), y - int(5 * s)), int(5 * s), colour, -1, cv2.LINE_AA)
        cv2.putText(img, f, (x + int(18 * s), y), FONT, fs, GREY, tth, cv2.LINE_AA)
        cv2.putText(img, v, (x + int(90 * s), y), FONT, fs, (255, 255, 255), tth, cv2.LINE_AA)
    y += lh
    cv2.putText(
        img, "thumb torque", (x + int(18 * s), y), FONT, fs, (255, 200, 0), tth, cv2.LINE_AA
    )
    cv2.putText(
        img,
        f"{plan.thumb_torque_nmm:.0f} N*mm",
        (x + int(150 * s), y),
        FONT,
        fs,
        (255, 200, 0),
        tth,
        cv2.LINE_AA,
    )
    for line, colour in (
        (f"{plan.material}, {plan.mass_g:.0f} g, mu {plan.friction_coefficient:g}", GREY),
        (
            f"cap {cap:.1f} N{' - CAPPED' if plan.capped else ''}",
            (60, 60, 255) if plan.capped else GREY,
        ),
    ):
        y += int(lh * 1.1)
        cv2.putText(img, line, (x, y), FONT, fs * 0.9, colour, tth, cv2.LINE_AA)
    return img


def draw_plan(
    image, record: GraspResult | GraspPlan, corner: str = "top-right", fraction: float = 0.42
) -> np.ndarray:
    """The hand diagram as an inset in a corner of the image (``fraction`` of its height)."""
    plan, result = _parts(record, GraspPlan)
    img = _canvas(image, result)
    if plan is None:
        return img
    if corner not in ("top-right", "top-left", "bottom-right", "bottom-left"):
        raise InputError(
            f"corner must be top-right, top-left, bottom-right or bottom-left, got '{corner}'"
        )
    if not 0.1 <= fraction <= 1.0:
        raise InputError(f"fraction must be in [0.1, 1], got {fraction}")
    h, w = img.shape[:2]
    hd = hand_diagram(plan, height_px=max(120, int(h * fraction)))
    if hd.shape[1] > w - 8 or hd.shape[0] > h - 8:
        k = min((w - 8) / hd.shape[1], (h - 8) / hd.shape[0])
        hd = cv2.resize(
            hd,
            (max(1, int(hd.shape[1] * k)), max(1, int(hd.shape[0] * k))),
            interpolation=cv2.INTER_AREA,
        )
    ih, iw = hd.shape[:2]
    y = 4 if corner.startswith("top") else h - ih - 4
    x = w - iw - 4 if corner.endswith("right") else 4
    img[y : y + ih, x : x + iw] = hd
    return img


# ---------------------------------------------------------------------------------- composites
def draw_overlay(image, result: GraspResult, camera: Camera | None = None) -> np.ndarray:
    """One picture of the whole result (the CLI's ``--overlay``): detections, marker axes, the
    target's size, a label with material, weight and forces, and the hand diagram inset."""
    if not isinstance(result, GraspResult):
        raise InputError(f"draw_overlay needs a GraspResult, got {type(result).__name__}")
    img = draw_detections(image, result)
    img = draw_marker(img, result, camera)
    img = draw_size(img, result, camera=camera)
    if result.target is not None:
        label = []
        if result.material is not None:
            m = result.material
            label.append(
                f"{m.label} {m.confidence:.0%}"
                if m.source == "classifier"
                else f"{m.label} ({m.source})"
            )
        if result.weight is not None:
            label.append(f"{result.weight.grams:.0f} g")
        x0, y0, _, _ = result.target.bbox_xyxy
        if label:
            _label_block(img, label, x0, y0 - 16 * _scale(img), _scale(img))
    if result.plan is not None:
        img = draw_plan(img, result.plan, fraction=0.36)
    return img


def draw_stage(
    image,
    stage: str,
    record: Any,
    earlier: Mapping[str, Any] | None = None,
    camera: Camera | None = None,
) -> np.ndarray:
    """The picture of one ``step_through`` stage; ``earlier`` maps the stages already seen to
    their records (it supplies the marker and detections a later stage is drawn against)."""
    e = dict(earlier or {})
    sel = e.get("target")
    target = sel.target if isinstance(sel, TargetSelection) else None
    if stage == "marker":
        return draw_marker(image, record, camera)
    if stage == "detect":
        return draw_detections(image, record, target)
    if stage == "target":
        return draw_selection(image, record, e.get("marker"), e.get("detect"))
    if stage == "size":
        return draw_size(image, record, e.get("marker"), target, camera)
    if stage == "material":
        return draw_material(image, record, target)
    if stage == "weight":
        return draw_weight(image, record, target)
    if stage == "plan":
        return draw_plan(image, record)
    if stage == "result":
        return draw_overlay(image, record, camera)
    raise InputError(
        f"unknown stage '{stage}'; expected marker, detect, target, size, material, weight, plan or result"
    )


# ------------------------------------------------------------------------------- grasp trace
def force_trace(log, fingers: Sequence[str] | None = None, figsize=(7.5, 4.2)):
    """Force-time plot of a grasp log (``visgrasp.control.log.GraspLog``): commanded and measured
    fingertip forces (N) and thumb torque (N*mm), phases shaded, slips and force steps marked."""
    mfig = require("matplotlib.figure", "eval", "grasp plots")
    for name in ("t_s", "phase", "command", "effort", "actuator_names", "actuator_units", "events"):
        if not hasattr(log, name):
            raise InputError(f"force_trace needs a GraspLog, got {type(log).__name__}")
    if len(log.t_s) == 0:
        raise InputError("the grasp log has no samples to plot")
    t = np.asarray(log.t_s, float)
    names = list(log.actuator_names)
    cmd = np.asarray(log.command, float)
    eff = np.array([[np.nan if v is None else v for v in row] for row in log.effort], float)
    fig = mfig.Figure(figsize=figsize, dpi=100, layout="constrained")
    ax_f, ax_t = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    wanted = (
        list(fingers) if fingers is not None else [f for f in log.contact_fingers if f in names]
    )
    for k, f in enumerate(wanted):
        if f not in names:
            raise InputError(f"no actuator '{f}' in this log; it has {names}")
        i = names.index(f)
        colour = f"C{k}"
        ax_f.plot(t, eff[:, i], color=colour, lw=1.2, label=f)
        ax_f.plot(t, cmd[:, i], color=colour, lw=0.9, ls="--", label=f"_{f} command")
    ax_f.plot([], [], color="0.4", lw=0.9, ls="--", label="command (dashed)")
    if log.plan is not None:
        ax_f.axhline(log.plan.force_cap_n, color="red", lw=0.8, ls=":", label="plan cap")
    ax_f.set_ylabel("fingertip force (N)")
    torque = [
        i for i, u in enumerate(log.actuator_units) if u.replace(" ", "").lower() in ("n*mm", "nmm")
    ]
    if torque:  # the first torque actuator is the thumb rotation, whose torque the plan sets
        i = torque[0]
        ax_t.plot(t, eff[:, i], color="C7", lw=1.2, label=names[i])
        ax_t.plot(t, cmd[:, i], color="C7", lw=0.9, ls="--", label=f"_{names[i]} command")
    ax_t.set_ylabel("torque (N*mm)")
    ax_t.set_xlabel("time (s)")
    # phases as alternating bands, named once at the top
    phases = list(log.phase)
    start, band = 0, 0
    for k in range(1, len(phases) + 1):
        if k == len(phases) or phases[k] != phases[start]:
            end = t[min(k, len(t) - 1)]
            for ax in (ax_f, ax_t):
                ax.axvspan(t[start], end, color=("0.88", "0.95")[band % 2], lw=0, zorder=0)
            ax_f.text(
                (t[start] + end) / 2,
                1.01,
                phases[start].lower(),
                transform=ax_f.get_xaxis_transform(),
                ha="center",
                va="bottom",
                fontsize=7,
                color="0.3",
            )
            start, band = k, band + 1
    slips = [e.t_s for e in log.events if e.kind == "slip"] or [
        t[k] for k in range(1, len(t)) if log.slip[k] and not log.slip[k - 1]
    ]
    for ts in slips:
        for ax in (ax_f, ax_t):
            ax.axvline(ts, color="red", lw=0.8, alpha=0.6)
    steps = [e.t_s for e in log.events if e.kind == "force-step"]
    if steps:
        ax_f.plot(
            steps,
            [ax_f.get_ylim()[1] * 0.97] * len(steps),
            "v",
            color="red",
            ms=4,
            label="force step",
        )
    ax_f.legend(fontsize=6, ncol=2, loc="upper right")
    ax_t.legend(fontsize=6, loc="upper right")
    fig.suptitle(
        f"{log.mode} grasp ({log.grasp_type}): {log.outcome}, {log.slip_events} slip(s), "
        f"{log.force_steps} force step(s)",
        fontsize=9,
    )
    return fig


def figure_to_image(fig, dpi: int = 100) -> np.ndarray:
    """A matplotlib figure rendered to an HxWx3 uint8 BGR array."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    arr = cv2.imdecode(np.frombuffer(buf.getvalue(), np.uint8), cv2.IMREAD_COLOR)
    if arr is None:  # pragma: no cover - matplotlib always writes a PNG
        raise VisgraspError("could not render the figure")
    return arr


# ------------------------------------------------------------------------------------- output
def summary(result: GraspResult) -> str:
    """The result as a few lines of text (what `visgrasp run` prints without --json)."""
    lines = []
    if result.target is not None:
        lines.append(
            f"target      {result.target.category} (score {result.target.score:.2f}) "
            f"at {tuple(round(v) for v in result.target.bbox_xyxy)}"
        )
    if result.marker is not None:
        t = result.marker.tvec_cm
        lines.append(
            f"marker      id {result.marker.marker_id} at {t[2]:.1f} cm, "
            f"tilt {result.marker.tilt_deg:.0f} deg ({result.marker.pose_choice})"
        )
    if result.size is not None:
        s = result.size
        lines.append(
            f"size        {s.width_cm:.1f} x {s.height_cm:.1f} cm "
            f"(+-{s.width_std_cm:.1f} / {s.height_std_cm:.1f}, {s.method})"
        )
    if result.material is not None:
        m = result.material
        lines.append(f"material    {m.label} ({m.source}, confidence {m.confidence:.2f})")
    if result.weight is not None:
        w = result.weight
        lines.append(
            f"weight      {w.grams:.0f} g (bounds {w.lower_g:.0f}-{w.upper_g:.0f} g, rule {w.rule})"
        )
    if result.plan is not None:
        p = result.plan
        forces = ", ".join(f"{k} {v:.2f}" for k, v in p.finger_forces_n.items() if v > 0)
        lines.append(
            f"grasp       {p.grasp_type.value}: {forces} N; thumb torque "
            f"{p.thumb_torque_nmm:.0f} N*mm (mu {p.friction_coefficient}, "
            f"cap {p.force_cap_n:.1f} N{', CAPPED' if p.capped else ''})"
        )
    if result.timings_ms:
        lines.append(
            "timings ms  " + ", ".join(f"{k} {v:.0f}" for k, v in result.timings_ms.items())
        )
    for warning in result.warnings:
        lines.append(f"warning     {warning}")
    return "\n".join(lines)


def write_image(img: np.ndarray, out: str | Path) -> Path:
    """Write a BGR image (PNG/JPEG by the suffix), creating the folder; errors name the file."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        ok = cv2.imwrite(str(out), img)
    except cv2.error:
        ok = False
    if not ok:
        raise VisgraspError(f"cannot write image {out} (unsupported suffix or unwritable folder)")
    return out


def write_overlay(
    image, result: GraspResult, out: str | Path, camera: Camera | None = None
) -> Path:
    """:func:`draw_overlay` written to ``out``."""
    return write_image(draw_overlay(image, result, camera), out)
