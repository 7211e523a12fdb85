"""Helpers the tests share (not part of the package): finding the rectangle of a synthetic board,
posing the board in front of the camera, exporting a constant ONNX model, and running code in a
fresh Python process (for what a new process imports or finds in a cache).

The tests import this as `helpers` (pyproject's pytest `pythonpath` puts tests/ on the path).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

SRC = Path(__file__).resolve().parents[1] / "src"


def fresh_python(code: str, *, timeout_s: float = 300.0, **env: str) -> subprocess.CompletedProcess:
    """Run `code` with `python -c` in a new process that imports visgrasp from this checkout's src/
    (extra environment variables as keywords); output captured as text. A non-zero exit raises
    `subprocess.CalledProcessError` with the child's stderr attached, so a failure says why."""
    try:
        return subprocess.run(
            [sys.executable, "-c", code],
            capture_output=True,
            text=True,
            check=True,
            timeout=timeout_s,
            env={**os.environ, "PYTHONPATH": str(SRC), **env},
        )
    except subprocess.CalledProcessError as exc:
        exc.add_note(f"stderr of the child process:\n{(exc.stderr or '')[-2000:]}")
        raise


def rect_bbox(img):
    """Axis-aligned box of the rendered rectangle (its distinct blue-ish colour)."""
    m = (img[..., 2] > 130) & (img[..., 0] < 80)
    ys, xs = np.nonzero(m)
    return float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)


def pose_looking_at(tilt_x_deg: float, tilt_y_deg: float, distance_cm: float, offset_cm=(0.0, 0.0)):
    """Board pose: facing the camera, then rotated about its own x (pitch) and y (yaw) axes."""
    flip = cv2.Rodrigues(np.array([np.pi, 0.0, 0.0]))[0]  # board z towards the camera, y up
    rx = cv2.Rodrigues(np.array([np.radians(tilt_x_deg), 0.0, 0.0]))[0]
    ry = cv2.Rodrigues(np.array([0.0, np.radians(tilt_y_deg), 0.0]))[0]
    R = flip @ rx @ ry
    rvec = cv2.Rodrigues(R)[0].ravel()
    return rvec, np.array([offset_cm[0], offset_cm[1], distance_cm])


def export_constant_onnx(path, output: np.ndarray, size=(640, 640)) -> None:
    """A torch model whose output is ``output`` whatever the image, exported to ONNX with the input
    and output names of an Ultralytics export (skips the test when torch or onnx is missing)."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")

    class Head(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer("out", torch.from_numpy(output.copy()))

        def forward(self, x):
            # keep the input in the graph (a model must read its image) without changing the values
            return self.out + 0.0 * x.mean()

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            Head(),
            torch.zeros(1, 3, size[1], size[0]),
            str(path),
            dynamo=False,
            input_names=["images"],
            output_names=["output0"],
            opset_version=13,
        )


def upright_scene(
    pitch_deg: float, lateral_cm: float, roll_deg: float = 0.0, range_cm: float = 40.0
):
    """World up, the marker's centre (camera frame) and a base point 4 cm below it, beside it on its
    left, at the marker's horizontal range."""
    from visgrasp.sim.geometry import level_camera_up

    up = level_camera_up(pitch_deg, roll_deg)
    fwd = np.array([0.0, 0.0, 1.0]) - up * up[2]
    fwd /= np.linalg.norm(fwd)
    left = np.cross(up, fwd)
    marker = fwd * range_cm - left * 3.0 - up * range_cm * math.tan(math.radians(pitch_deg + 4.0))
    e1 = marker - (marker @ up) * up
    d_m = np.linalg.norm(e1)
    e1 /= d_m
    e2 = np.cross(up, e1)
    base = e1 * d_m + e2 * lateral_cm + up * (marker @ up - 4.0)
    return up, marker, base


def marker_record(cam, rvec, tvec, tilt_deg: float = 20.0, **kw):
    """A MarkerPose of a 2 cm marker at the pose (rvec, tvec cm) as ``cam`` sees it, exact corners."""
    from visgrasp.records import MarkerPose

    R = cv2.Rodrigues(np.asarray(rvec, float))[0]
    c = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], float) @ R.T + np.asarray(tvec)
    px = cam.project(c)
    return MarkerPose(
        marker_id=0,
        dictionary="DICT_4X4_50",
        side_cm=2.0,
        corners_px=[tuple(p) for p in px],
        center_px=tuple(px.mean(0)),
        rvec=tuple(map(float, rvec)),
        tvec_cm=tuple(map(float, tvec)),
        reprojection_error_px=0.0,
        tilt_deg=tilt_deg,
        **kw,
    )


def marker_at_corners(corners, *, rvec=(0.0, 0.0, 0.0), z_cm=30.0, reprojection_error_px=0.0):
    """A MarkerPose of a 2 cm marker at the image corners ``corners`` (4 x (x, y) px), for tests
    of the image-plane rules (target choice, the union's nearness rules); its pose fields are
    placeholders."""
    from visgrasp.records import MarkerPose

    c = np.asarray(corners, dtype=float).reshape(4, 2)
    cx, cy = c.mean(axis=0)
    return MarkerPose(
        marker_id=0,
        dictionary="DICT_4X4_50",
        side_cm=2.0,
        corners_px=tuple(map(tuple, c)),
        center_px=(float(cx), float(cy)),
        rvec=tuple(rvec),
        tvec_cm=(0.0, 0.0, z_cm),
        reprojection_error_px=reprojection_error_px,
        tilt_deg=0.0,
    )


def square_marker(
    cx: float,
    cy: float,
    half_side_px: float,
    *,
    rvec=(0.0, 0.0, 0.0),
    z_cm=30.0,
    reprojection_error_px=0.0,
):
    """`marker_at_corners` for an axis-aligned square centred at (cx, cy) px."""
    h = half_side_px
    corners = ((cx - h, cy - h), (cx + h, cy - h), (cx + h, cy + h), (cx - h, cy + h))
    return marker_at_corners(
        corners, rvec=rvec, z_cm=z_cm, reprojection_error_px=reprojection_error_px
    )
