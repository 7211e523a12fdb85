"""The command line: run, schema, one-line errors with non-zero exit."""

import json
import subprocess
import sys
from importlib import resources

import numpy as np
import pytest

from visgrasp.cli import main

DATA = resources.files("visgrasp") / "data"
DEMO = str(DATA / "demo_fpv.jpg")
IMU = str(DATA / "demo_imu.json")


def test_run_json_contract(capsys, tmp_path):
    overlay = tmp_path / "o.png"
    assert (
        main(
            ["run", DEMO, "--imu", IMU, "--material", "glass", "--json", "--overlay", str(overlay)]
        )
        == 0
    )
    data = json.loads(capsys.readouterr().out)
    assert data["target"]["category"] == "bottle"
    assert len(data["target"]["bbox_xyxy"]) == 4
    for key in ("width_cm", "height_cm"):
        assert data["size"][key] > 0
    assert data["material"]["label"] == "glass" and "probabilities" in data["material"]
    assert data["weight"]["grams"] > 0
    assert data["plan"]["grasp_type"] == "cylinder"
    assert set(data["plan"]["finger_forces_n"]) == {"thumb", "index", "middle", "ring", "little"}
    assert data["plan"]["thumb_torque_nmm"] > 0
    assert "total" in data["timings_ms"] and isinstance(data["warnings"], list)
    assert overlay.stat().st_size > 1000


def test_run_text_summary(capsys):
    assert main(["run", DEMO, "--material", "plastic"]) == 0
    out = capsys.readouterr().out
    assert "target      bottle" in out and "grasp       cylinder" in out


def _err(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code != 0
    assert len(err.splitlines()) == 1 and err.startswith("visgrasp: error:"), err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda p: None, "not found"),
        (lambda p: p.write_bytes(b"nope"), "cannot decode"),
    ],
)
def test_unreadable_image(capsys, tmp_path, make, match):
    p = tmp_path / "x.jpg"
    make(p)
    assert match in _err(capsys, ["run", str(p)])


def test_no_marker_and_bad_imu(capsys, tmp_path):
    import cv2

    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((720, 1280, 3), 90, np.uint8))
    assert "no ArUco marker" in _err(capsys, ["run", str(blank)])
    imu = tmp_path / "imu.json"
    imu.write_text('{"roll_deg": NaN}')
    assert "IMU" in _err(capsys, ["run", DEMO, "--imu", str(imu)])
    imu.write_text('{"roll_deg": "flat"}')
    assert "roll_deg" in _err(capsys, ["run", DEMO, "--imu", str(imu)])
    assert "unknown material" in _err(capsys, ["run", DEMO, "--material", "marble"])
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.zeros((1, 1, 3), np.uint8))
    assert "at least" in _err(capsys, ["run", str(tiny)])


def test_schema(capsys):
    assert main(["schema", "GraspPlan"]) == 0
    assert json.loads(capsys.readouterr().out)["title"] == "GraspPlan"
    assert "unknown record" in _err(capsys, ["schema", "Nope"])


def test_console_script_entry_point():
    out = subprocess.run(
        [sys.executable, "-m", "visgrasp.cli", "--version"], capture_output=True, text=True
    )
    assert out.returncode == 0 and "visgrasp" in out.stdout
