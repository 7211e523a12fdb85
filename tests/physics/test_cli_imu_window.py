"""`visgrasp run --imu` takes a raw IMU window as well as an orientation: fused before the models
load, with an optional calibration file; a malformed window or calibration is one line naming it."""

from __future__ import annotations

import json
from importlib import resources

import pytest

from visgrasp.cli import load_imu, main
from visgrasp.errors import ImuError
from visgrasp.physics.imu import synthetic_window
from visgrasp.records import ImuCalibration

DEMO = str(resources.files("visgrasp") / "data" / "demo_fpv.jpg")


def _angle_err(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


@pytest.fixture(scope="module")
def window_and_truth():
    win, truth = synthetic_window(3, hard_iron_ut=(12.0, -8.0, 5.0))
    return win, truth


def test_raw_window_file_is_fused_with_its_calibration(tmp_path, window_and_truth):
    win, (roll, pitch, yaw) = window_and_truth
    wfile = tmp_path / "window.json"
    wfile.write_text(win.to_json())
    cal = tmp_path / "cal.json"
    cal.write_text(
        ImuCalibration(
            gyro_bias_rps=(0.01, -0.02, 0.015), mag_hard_iron_ut=(12.0, -8.0, 5.0)
        ).to_json()
    )
    got = load_imu(str(wfile), str(cal))
    assert _angle_err(got.roll_deg, roll) < 1.5 and _angle_err(got.pitch_deg, pitch) < 1.5
    assert _angle_err(got.yaw_deg, yaw) < 4.0


def test_run_with_a_raw_window(capsys, tmp_path, window_and_truth):
    win, (roll, pitch, _) = window_and_truth
    wfile = tmp_path / "window.json"
    wfile.write_text(win.to_json())
    cal = tmp_path / "cal.json"
    cal.write_text(
        ImuCalibration(
            gyro_bias_rps=(0.01, -0.02, 0.015), mag_hard_iron_ut=(12.0, -8.0, 5.0)
        ).to_json()
    )
    argv = [
        "run",
        DEMO,
        "--imu",
        str(wfile),
        "--imu-calibration",
        str(cal),
        "--material",
        "glass",
        "--json",
    ]
    assert main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    assert (
        _angle_err(data["imu"]["roll_deg"], roll) < 1.5
        and _angle_err(data["imu"]["pitch_deg"], pitch) < 1.5
    )
    assert data["plan"]["gravity_in_glove"] is not None  # the plan used the fused orientation


def _err(capsys, argv) -> str:
    assert main(argv) != 0
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    return err


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d["samples"][3].update(gyro_rps=[0.0, "fast", 0.0]), "samples[3].gyro_rps"),
        (lambda d: d["samples"][2].update(timestamp_s=-1.0), "samples[2].timestamp_s"),
        (lambda d: d["samples"][5].pop("accel_mps2"), "samples[5].accel_mps2"),
        (lambda d: d.update(samples=d["samples"][:1]), "samples"),
    ],
)
def test_malformed_window_is_one_line_naming_the_field(
    capsys, tmp_path, window_and_truth, mutate, field
):
    data = json.loads(window_and_truth[0].to_json())
    mutate(data)
    wfile = tmp_path / "window.json"
    wfile.write_text(json.dumps(data))
    err = _err(capsys, ["run", DEMO, "--imu", str(wfile)])
    assert field in err and str(wfile) in err


def test_bad_files_are_one_line(capsys, tmp_path, window_and_truth):
    wfile = tmp_path / "window.json"
    wfile.write_text(window_and_truth[0].to_json())
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"mag_soft_iron": [[1, 0, 0], [0, 1, 0], [0, 0, 0]]}))
    err = _err(capsys, ["run", DEMO, "--imu", str(wfile), "--imu-calibration", str(cal)])
    assert "mag_soft_iron" in err and str(cal) in err
    bad = tmp_path / "bad.json"
    bad.write_text('{"samples": [')
    assert "Invalid JSON" in _err(capsys, ["run", DEMO, "--imu", str(bad)])
    ori = tmp_path / "ori.json"
    ori.write_text('{"roll_deg": 0, "pitch_deg": 0, "yaw_deg": 0}')
    cal.write_text("{}")
    assert "not a raw window" in _err(
        capsys, ["run", DEMO, "--imu", str(ori), "--imu-calibration", str(cal)]
    )
    with pytest.raises(ImuError, match="give --imu"):
        load_imu(None, str(cal))


def test_grasp_takes_a_raw_window_and_its_calibration(capsys, tmp_path, window_and_truth):
    win, (roll, pitch, _) = window_and_truth
    wfile = tmp_path / "window.json"
    wfile.write_text(win.to_json())
    cal = tmp_path / "cal.json"
    cal.write_text(
        ImuCalibration(
            gyro_bias_rps=(0.01, -0.02, 0.015), mag_hard_iron_ut=(12.0, -8.0, 5.0)
        ).to_json()
    )
    argv = ["grasp", DEMO, "--imu", str(wfile), "--imu-calibration", str(cal)]
    from visgrasp.cli.grasp import EXIT_HELD, EXIT_NOT_HELD

    # the grasp runs (whether the mock's object is held at this tilt is not the point here)
    assert main([*argv, "--material", "glass", "--json"]) in (EXIT_HELD, EXIT_NOT_HELD)
    data = json.loads(capsys.readouterr().out)
    assert data["plan"]["gravity_in_glove"] is not None  # planned with the fused orientation
    # a malformed window is one line naming the field, before any model loads
    bad = json.loads(win.to_json())
    bad["samples"][2]["timestamp_s"] = -1.0
    wfile.write_text(json.dumps(bad))
    err = _err(capsys, argv)
    assert "samples[2].timestamp_s" in err and str(wfile) in err


def test_grasp_refuses_an_imu_with_a_plan(capsys, tmp_path):
    plan = tmp_path / "plan.json"
    plan.write_text("{}")
    cal = tmp_path / "cal.json"
    cal.write_text("{}")
    assert "apply to an IMAGE" in _err(
        capsys, ["grasp", "--plan", str(plan), "--imu-calibration", str(cal)]
    )
