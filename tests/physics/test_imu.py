"""Raw IMU: EKF on a known rotation, RLS magnetometer calibration, gyro bias, bad input."""

import json

import numpy as np
import pytest

from visgrasp.errors import ImuError
from visgrasp.physics.imu import (
    calibrate_magnetometer,
    gyro_bias,
    orientation_from_window,
    synthetic_window,
)
from visgrasp.records import ImuCalibration, ImuWindow


def _err(a, b):
    return abs(((a - b + 180.0) % 360.0) - 180.0)


@pytest.mark.parametrize("method", ["visgrasp", "ahrs"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ekf_recovers_a_known_rotation(seed, method):
    if method == "ahrs":
        pytest.importorskip("ahrs", reason="extra 'imu' not installed")
    win, (roll, pitch, yaw) = synthetic_window(seed=seed)
    bias = gyro_bias(ImuWindow(samples=win.samples[:40]))  # the first 0.4 s are still
    r = orientation_from_window(win, ImuCalibration(gyro_bias_rps=tuple(bias)), method=method)
    assert _err(r.roll_deg, roll) < 1.0 and _err(r.pitch_deg, pitch) < 1.0
    assert _err(r.yaw_deg, yaw) < 3.0
    assert r.quaternion_wxyz is not None


def test_gyro_bias_is_recovered_at_rest():
    win, _ = synthetic_window(seed=4, gyro_bias_rps=(0.02, -0.01, 0.03))
    b = gyro_bias(ImuWindow(samples=win.samples[:40]))
    assert np.allclose(b, (0.02, -0.01, 0.03), atol=2e-3)
    with pytest.raises(ImuError, match="held still"):
        gyro_bias(win)  # the whole window rotates


def test_rls_recovers_hard_and_soft_iron():
    rng = np.random.default_rng(0)
    soft = np.array(
        [[1.2, 0.1, -0.05], [0.1, 0.9, 0.08], [-0.05, 0.08, 1.05]]
    )  # symmetric distortion
    hard = np.array([12.0, -7.0, 20.0])
    dirs = rng.standard_normal((600, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    raw = (soft @ (48.0 * dirs).T).T + hard + rng.normal(0, 0.05, (600, 3))
    h, s, field = calibrate_magnetometer(raw, field_ut=48.0)
    assert np.allclose(h, hard, atol=0.2)
    assert np.allclose(s, np.linalg.inv(soft), atol=0.01)
    cal = (s @ (raw - h).T).T
    assert np.allclose(np.linalg.norm(cal, axis=1), 48.0, rtol=0.01)


@pytest.mark.parametrize("method", ["visgrasp", "auto"])
def test_ekf_with_calibrated_magnetometer(method):
    soft = np.array([[1.1, 0.05, 0.0], [0.05, 0.95, 0.0], [0.0, 0.0, 1.0]])
    hard = (10.0, -5.0, 3.0)
    win, (roll, pitch, yaw) = synthetic_window(seed=5, hard_iron_ut=hard, soft_iron=soft)
    rng = np.random.default_rng(1)
    dirs = rng.standard_normal((300, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    h, s, _ = calibrate_magnetometer((soft @ (48 * dirs).T).T + hard)
    bias = gyro_bias(ImuWindow(samples=win.samples[:40]))
    cal = ImuCalibration(
        gyro_bias_rps=tuple(bias), mag_hard_iron_ut=tuple(h), mag_soft_iron=tuple(map(tuple, s))
    )
    r = orientation_from_window(win, cal, method=method)
    assert (
        _err(r.roll_deg, roll) < 1.0
        and _err(r.pitch_deg, pitch) < 1.0
        and _err(r.yaw_deg, yaw) < 3.0
    )


def test_bad_raw_window_names_the_field():
    good = {
        "samples": [
            {"timestamp_s": 0.0, "accel_mps2": [0, 0, 9.8], "gyro_rps": [0, 0, 0]},
            {"timestamp_s": 0.01, "accel_mps2": [0, 0, 9.8], "gyro_rps": [0, 0, 0]},
        ]
    }
    ImuWindow.parse(good)
    bad = json.loads(json.dumps(good))
    bad["samples"][1]["gyro_rps"] = [0, 0]
    with pytest.raises(ImuError, match=r"samples\[1\]\.gyro_rps"):
        ImuWindow.parse(bad)
    bad = json.loads(json.dumps(good))
    bad["samples"][1]["timestamp_s"] = 0.0
    with pytest.raises(ImuError, match="timestamp_s"):
        ImuWindow.parse(bad)
    bad = json.loads(json.dumps(good))
    bad["samples"][0]["accel_mps2"] = [float("nan"), 0, 9.8]
    with pytest.raises(ImuError, match=r"samples\[0\]\.accel_mps2"):
        ImuWindow.parse(bad)
    with pytest.raises(ImuError, match="samples"):
        ImuWindow.parse({"samples": []})
    for e in (ImuError,):
        try:
            ImuWindow.parse(bad)
        except e as exc:
            assert "\n" not in str(exc)


def test_bad_calibration_file_names_the_field(tmp_path):
    f = tmp_path / "cal.json"
    f.write_text(json.dumps({"gyro_bias_rps": [0, 0]}))
    with pytest.raises(ImuError, match="gyro_bias_rps"):
        ImuCalibration.from_file(f)
    f.write_text(json.dumps({"mag_soft_iron": [[0, 0, 0], [0, 1, 0], [0, 0, 1]]}))
    with pytest.raises(ImuError, match="mag_soft_iron"):
        ImuCalibration.from_file(f)
    with pytest.raises(ImuError, match="not found"):
        ImuCalibration.from_file(tmp_path / "none.json")
    good = ImuCalibration(gyro_bias_rps=(0.01, 0, 0))
    f.write_text(good.to_json())
    assert ImuCalibration.from_file(f) == good


def test_pipeline_accepts_a_raw_window(monkeypatch):
    from visgrasp.detect.detector import GivenBoxesDetector
    from visgrasp.errors import NoMarkerError
    from visgrasp.pipeline import Pipeline

    win, (roll, pitch, _) = synthetic_window(seed=2, gyro_bias_rps=(0.0, 0.0, 0.0))
    pipe = Pipeline(detector=GivenBoxesDetector([]), load_default_material_classifier=False)
    with pytest.raises(
        NoMarkerError
    ) as info:  # a blank frame: fails at the marker, after fusing the IMU
        pipe.run(np.zeros((720, 1280, 3), np.uint8), win.model_dump())
    imu = info.value.partial.imu
    assert _err(imu.roll_deg, roll) < 1.0 and _err(imu.pitch_deg, pitch) < 1.0
    with pytest.raises(ImuError, match=r"samples\[0\]"):
        pipe.run(
            np.zeros((720, 1280, 3), np.uint8),
            {"samples": [{"timestamp_s": 0}, {"timestamp_s": 1}]},
        )


def test_pipeline_reads_an_imu_calibration_file(tmp_path):
    from visgrasp.detect.detector import GivenBoxesDetector
    from visgrasp.pipeline import Pipeline

    f = tmp_path / "imu_cal.json"
    cal = ImuCalibration(gyro_bias_rps=(0.01, -0.02, 0.015))
    f.write_text(cal.to_json())
    pipe = Pipeline(
        detector=GivenBoxesDetector([]), load_default_material_classifier=False, imu_calibration=f
    )
    assert pipe.imu_calibration == cal
    f.write_text('{"mag_hard_iron_ut": "north"}')
    with pytest.raises(ImuError, match="mag_hard_iron_ut"):
        Pipeline(
            detector=GivenBoxesDetector([]),
            load_default_material_classifier=False,
            imu_calibration=f,
        )
