"""Configuration loading and the camera model."""

import json

import numpy as np
import pytest

from visgrasp.camera import Camera
from visgrasp.config import CameraConfig, PipelineConfig
from visgrasp.errors import CalibrationError, ConfigError


def test_paper_defaults():
    cfg = PipelineConfig()
    assert (cfg.camera.fx, cfg.camera.fy, cfg.camera.cx, cfg.camera.cy) == (1184, 1249, 640, 360)
    assert cfg.detector.score_threshold == 0.75 and cfg.aruco.side_cm == 2.0
    assert cfg.weight.densities["metal"] == 7.85


def test_load_toml_and_json(tmp_path):
    t = tmp_path / "c.toml"
    t.write_text('[aruco]\nw0 = 0.2\nhandedness = "left"\n[force]\nsafety_factor = 2.0\n')
    cfg = PipelineConfig.load(t)
    assert cfg.aruco.w0 == 0.2 and cfg.aruco.handedness == "left" and cfg.force.safety_factor == 2.0
    j = tmp_path / "c.json"
    j.write_text(json.dumps({"detector": {"score_threshold": 0.5}}))
    assert PipelineConfig.load(j).detector.score_threshold == 0.5


@pytest.mark.parametrize(
    "text, match",
    [
        ("[aruco]\nbogus = 1\n", "aruco.bogus"),
        ("[force]\nsafety_factor = 0.5\n", "force.safety_factor"),
        ("[force]\nfriction = { glass = -1.0 }\n", "friction coefficient of 'glass'"),
        ("not toml ===", "cannot parse"),
    ],
)
def test_bad_config_names_the_field(tmp_path, text, match):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        PipelineConfig.load(p)


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        PipelineConfig.load(tmp_path / "nope.toml")


def test_camera_scaling_and_backprojection():
    cam = Camera.paper_default()
    half = cam.scaled_to(640, 360)
    assert (half.fx, half.cx) == (592, 320)
    p = np.array([[3.0, -2.0, 50.0]])
    uv = cam.project(p)
    assert np.allclose(cam.backproject_at_depth(uv, 50.0), p, atol=1e-9)


def test_camera_distortion_round_trip():
    cam = Camera(1184, 1249, 640, 360, 1280, 720, np.array([-0.2, 0.05, 0, 0, 0]))
    p = np.array([[10.0, 6.0, 40.0], [-12.0, -5.0, 40.0]])
    uv = cam.project(p)
    assert np.allclose(cam.backproject_at_depth(uv, 40.0), p, atol=1e-3)


def test_calibration_files(tmp_path):
    cam = Camera(1000, 1010, 630, 350, 1280, 720, np.array([0.1, -0.01, 0, 0, 0]))
    cam.save_json(tmp_path / "cal.json")
    again = Camera.load(tmp_path / "cal.json")
    assert np.allclose(again.K, cam.K) and np.allclose(again.dist, cam.dist)
    import cv2

    fs = cv2.FileStorage(str(tmp_path / "cal.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", cam.K)
    fs.write("distortion_coefficients", cam.dist.reshape(1, -1))
    fs.write("image_width", 1280)
    fs.write("image_height", 720)
    fs.release()
    assert np.allclose(Camera.load(tmp_path / "cal.yml").K, cam.K)
    assert Camera.from_config(CameraConfig(calibration_file=tmp_path / "cal.json")).fx == 1000


@pytest.mark.parametrize(
    "content, match",
    [
        ('{"camera_matrix": [[1, 0], [0, 1]]}', "3x3"),
        ('{"fx": 1}', "missing field"),
        ('{"fx": -1, "fy": 1, "cx": 0, "cy": 0, "width": 10, "height": 10}', "positive"),
    ],
)
def test_bad_calibration(tmp_path, content, match):
    p = tmp_path / "c.json"
    p.write_text(content)
    with pytest.raises(CalibrationError, match=match):
        Camera.load(p)
    with pytest.raises(CalibrationError, match="not found"):
        Camera.load(tmp_path / "none.json")
