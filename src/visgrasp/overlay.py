"""Human-facing output of a GraspResult: a short text summary and an annotated overlay image
(marker axes, every detection, the target with its size, material, weight and forces).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .camera import Camera
from .errors import VisgraspError
from .images import load_image
from .records import GraspResult


def summary(result: GraspResult) -> str:
    lines = []
    if result.target is not None:
        lines.append(f"target      {result.target.category} (score {result.target.score:.2f}) at {tuple(round(v) for v in result.target.bbox_xyxy)}")
    if result.marker is not None:
        t = result.marker.tvec_cm
        lines.append(f"marker      id {result.marker.marker_id} at {t[2]:.1f} cm, tilt {result.marker.tilt_deg:.0f} deg ({result.marker.pose_choice})")
    if result.size is not None:
        s = result.size
        lines.append(f"size        {s.width_cm:.1f} x {s.height_cm:.1f} cm (+-{s.width_std_cm:.1f} / {s.height_std_cm:.1f}, {s.method})")
    if result.material is not None:
        m = result.material
        lines.append(f"material    {m.label} ({m.source}, confidence {m.confidence:.2f})")
    if result.weight is not None:
        w = result.weight
        lines.append(f"weight      {w.grams:.0f} g (bounds {w.lower_g:.0f}-{w.upper_g:.0f} g, rule {w.rule})")
    if result.plan is not None:
        p = result.plan
        forces = ", ".join(f"{k} {v:.2f}" for k, v in p.finger_forces_n.items() if v > 0)
        lines.append(f"grasp       {p.grasp_type.value}: {forces} N; thumb torque {p.thumb_torque_nmm:.0f} N*mm (mu {p.friction_coefficient}, cap {p.force_cap_n:.1f} N{', CAPPED' if p.capped else ''})")
    if result.timings_ms:
        lines.append("timings ms  " + ", ".join(f"{k} {v:.0f}" for k, v in result.timings_ms.items()))
    for w in result.warnings:
        lines.append(f"warning     {w}")
    return "\n".join(lines)


def _label_block(img: np.ndarray, lines: list[str], x: int, y_top_of_box: int, scale: int) -> None:
    """Text lines on a dark band just above the box (inside it when there is no room above)."""
    font, fs, th = cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale, scale
    lh = int(16 * scale)
    width = max(cv2.getTextSize(t, font, fs, th)[0][0] for t in lines) + 8
    height = lh * len(lines) + 6
    top = y_top_of_box - height - 2
    if top < 0:
        top = y_top_of_box + 2
    x = int(min(max(0, x), max(0, img.shape[1] - width)))
    sub = img[top : top + height, x : x + width]
    sub[:] = (sub * 0.35).astype(img.dtype)
    for i, text in enumerate(lines):
        cv2.putText(img, text, (x + 4, top + lh * (i + 1) - 2), font, fs, (60, 230, 60), th, cv2.LINE_AA)


def draw_overlay(image_bgr: np.ndarray, result: GraspResult, camera: Camera | None = None) -> np.ndarray:
    img = image_bgr.copy()
    scale = max(1, round(img.shape[1] / 640))
    for d in result.detections:
        x0, y0, x1, y1 = (int(round(v)) for v in d.bbox_xyxy)
        cv2.rectangle(img, (x0, y0), (x1, y1), (160, 160, 160), scale)
        cv2.putText(img, f"{d.category} {d.score:.2f}", (x0, max(12, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.4 * scale, (160, 160, 160), scale)
    if result.marker is not None:
        pts = np.asarray(result.marker.corners_px, dtype=np.int32)
        cv2.polylines(img, [pts], True, (0, 255, 255), scale)
        if camera is not None:
            cv2.drawFrameAxes(img, camera.K, camera.dist, np.asarray(result.marker.rvec), np.asarray(result.marker.tvec_cm), result.marker.side_cm, scale)
    if result.target is not None:
        x0, y0, x1, y1 = (int(round(v)) for v in result.target.bbox_xyxy)
        cv2.rectangle(img, (x0, y0), (x1, y1), (0, 200, 0), 2 * scale)
        label = [result.target.category]
        if result.size is not None:
            label.append(f"{result.size.width_cm:.1f}x{result.size.height_cm:.1f} cm")
        if result.material is not None:
            m = result.material
            label.append(m.label if m.source == "classifier" else f"{m.label} ({m.source})")
        if result.weight is not None:
            label.append(f"{result.weight.grams:.0f} g")
        if result.plan is not None:
            label.append(f"idx {result.plan.finger_forces_n['index']:.2f} N, thumb {result.plan.thumb_torque_nmm:.0f} Nmm")
        _label_block(img, label, x0, y0, scale)
    return img


def write_overlay(image, result: GraspResult, out: str | Path, camera: Camera | None = None) -> Path:
    img, _ = load_image(image)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if camera is None and result.image_size != (0, 0):
        camera = Camera.paper_default().scaled_to(*result.image_size)
    if not cv2.imwrite(str(out), draw_overlay(img, result, camera)):
        raise VisgraspError(f"cannot write overlay image {out}")
    return out
