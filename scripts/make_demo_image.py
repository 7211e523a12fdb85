"""Picks the demo FPV frame shipped in src/visgrasp/data from the committed rendered set
(tests/data/fpv, made by `visgrasp render`), and writes an IMU reading consistent with it: the
glove orientation whose dorsal axis (the marker's normal) matches the rendered marker pose, seen
by glasses pitched down as in the scene. The frame is one where the default COCO detector finds
the target (a metal bottle).

Run: .venv/bin/python scripts/make_demo_image.py
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np

from visgrasp.records import ImuReading

ROOT = Path(__file__).resolve().parent.parent
FPV = ROOT / "tests" / "data" / "fpv"
OUT = ROOT / "src" / "visgrasp" / "data"
FRAME = "000029.jpg"


def camera_from_world(pitch_down_deg: float) -> np.ndarray:
    """Rows: the camera's x (right), y (down), z (forward) axes in world coordinates (z up)."""
    p = math.radians(pitch_down_deg)
    return np.stack([[0.0, -1.0, 0.0], [-math.sin(p), 0.0, -math.cos(p)], [math.cos(p), 0.0, -math.sin(p)]])


def imu_for_marker(rvec, pitch_down_deg: float) -> ImuReading:
    """Roll/pitch/yaw (Z-Y-X) of a glove whose z axis is the marker normal and whose x axis
    (the fingers) is as close to world-forward as that allows."""
    n_cam = cv2.Rodrigues(np.asarray(rvec, float))[0][:, 2]
    z = camera_from_world(pitch_down_deg).T @ n_cam
    fwd = np.array([1.0, 0.0, 0.0])
    x = fwd - (fwd @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.column_stack([x, y, z])  # world_from_glove
    pitch = math.degrees(math.asin(-r[2, 0]))
    roll = math.degrees(math.atan2(r[2, 1], r[2, 2]))
    yaw = math.degrees(math.atan2(r[1, 0], r[0, 0]))
    imu = ImuReading(roll_deg=round(roll, 2), pitch_deg=round(pitch, 2), yaw_deg=round(yaw, 2))
    assert np.allclose(imu.rotation_world_from_glove()[:, 2], z, atol=1e-3)
    return imu


def main() -> None:
    ann = json.loads((FPV / "annotations.json").read_text())
    image = next(im for im in ann["images"] if im["file"] == FRAME)
    imu = imu_for_marker(image["marker"]["rvec"], image["scene"]["camera_pitch_deg"])
    OUT.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(FPV / FRAME, OUT / "demo_fpv.jpg")
    (OUT / "demo_imu.json").write_text(imu.model_dump_json(indent=2, exclude_none=True) + "\n")
    target = next(o for o in image["objects"] if o["is_target"])
    print(f"demo frame {FRAME}: {target['name']}, true {target['size_cm'][0]:.1f} x {target['size_cm'][1]:.1f} cm, "
          f"{target['weight_g']:.0f} g; IMU {imu.roll_deg}, {imu.pitch_deg}, {imu.yaw_deg}")


if __name__ == "__main__":
    main()
