"""Builds the demo FPV frame shipped in src/visgrasp/data: a real photo of a cup (scikit-image's
coffee.png, CC0) composited into a 1280x720 first-person frame beside a glove proxy carrying a
2 cm ArUco marker (DICT_4X4_50 id 0), whose pose is consistent with the IMU reading written next
to it (glasses pitched down 35 deg, glove rolled so its back faces the eyes).

Run: .venv/bin/python scripts/make_demo_image.py
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
from skimage import data

from visgrasp.camera import Camera
from visgrasp.records import ImuReading

OUT = Path(__file__).resolve().parent.parent / "src" / "visgrasp" / "data"
PITCH_DOWN_DEG = 35.0
IMU = ImuReading(roll_deg=-40.0, pitch_deg=0.0, yaw_deg=0.0)
MARKER_DEPTH_CM = 35.0
PHOTO_SCALE = 1.3  # the espresso cup, handle included, about 9 cm wide at the marker's depth


def camera_from_world(pitch_down_deg: float) -> np.ndarray:
    p = math.radians(pitch_down_deg)
    x_cam = np.array([0.0, -1.0, 0.0])
    y_cam = np.array([-math.sin(p), 0.0, -math.cos(p)])
    z_cam = np.array([math.cos(p), 0.0, -math.sin(p)])
    return np.stack([x_cam, y_cam, z_cam])  # rows: camera axes in world coordinates


def main() -> None:
    cam = Camera.paper_default()
    rng = np.random.default_rng(7)
    # table and wall background
    h, w = cam.height, cam.width
    yy = np.linspace(0, 1, h)[:, None, None]
    frame = (np.array([150, 170, 185]) * (1 - yy) + np.array([90, 110, 140]) * yy).astype(np.float32)
    frame = np.repeat(frame, w, axis=1)
    frame += rng.normal(0, 3, frame.shape)
    # the cup photo, scaled so the cup is about life-size at the marker's depth
    photo = cv2.cvtColor(data.coffee(), cv2.COLOR_RGB2BGR)
    ph = cv2.resize(photo, None, fx=PHOTO_SCALE, fy=PHOTO_SCALE, interpolation=cv2.INTER_AREA)
    y0, x0 = 170, 260
    frame[y0:y0 + ph.shape[0], x0:x0 + ph.shape[1]] = ph
    # glove proxy: dark fabric hand shape to the right of the cup
    glove = np.zeros((h, w), np.uint8)
    cv2.ellipse(glove, (1010, 560), (200, 150), -25, 0, 360, 255, -1)
    cv2.rectangle(glove, (780, 330), (980, 420), 255, -1)  # index linkage
    frame[glove > 0] = (45, 45, 50)
    # the marker on the index linkage, posed from the IMU orientation
    r_cw = camera_from_world(PITCH_DOWN_DEG)
    r_cm = r_cw @ IMU.rotation_world_from_glove()
    center = np.array([880.0, 375.0])
    ray = np.array([(center[0] - cam.cx) / cam.fx, (center[1] - cam.cy) / cam.fy, 1.0])
    t = ray * MARKER_DEPTH_CM
    k = 3.0  # 2 cm marker + 0.5 cm white quiet zone each side, rendered as a 3 cm square
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    tex = np.full((300, 300), 255, np.uint8)
    tex[50:250, 50:250] = cv2.aruco.generateImageMarker(dictionary, 0, 200)
    src = np.array([[0, 0], [299, 0], [299, 299], [0, 299]], np.float32)
    half = k / 2
    obj = np.array([[-half, half, 0], [half, half, 0], [half, -half, 0], [-half, -half, 0]])
    dst = cam.project(obj @ r_cm.T + t).astype(np.float32)
    H = cv2.getPerspectiveTransform(src, dst)
    warped = cv2.warpPerspective(tex, H, (w, h), flags=cv2.INTER_LINEAR)
    mask = cv2.warpPerspective(np.full_like(tex, 255), H, (w, h), flags=cv2.INTER_LINEAR)
    alpha = (mask.astype(np.float32) / 255.0)[..., None]
    frame = frame * (1 - alpha) + warped[..., None].astype(np.float32) * alpha
    frame = cv2.GaussianBlur(np.clip(frame, 0, 255).astype(np.uint8), (0, 0), 0.6)
    OUT.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(OUT / "demo_fpv.jpg"), frame, [cv2.IMWRITE_JPEG_QUALITY, 92])
    (OUT / "demo_imu.json").write_text(IMU.model_dump_json(indent=2, exclude_none=True) + "\n")
    print(f"wrote {OUT / 'demo_fpv.jpg'} and demo_imu.json; marker normal in camera {r_cm[:, 2].round(3)}")


if __name__ == "__main__":
    main()
