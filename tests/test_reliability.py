"""Reliability corpus: every bad input to `visgrasp run`, `Pipeline.run` and `visgrasp eval` gets one
clear line naming the problem (a VisgraspError subclass), never a traceback nor a silent wrong plan.

Each table row is (case id, input, expected error class, message fragment). The inputs rebuild
the reproducers of issue 8 plus adversarial ones of our own; grey frames and shared pipelines,
which must plan rather than fail, are checked against the colour / sequential plans.
"""

from __future__ import annotations

import json
import shutil
import threading
from importlib import resources
from pathlib import Path

import cv2
import numpy as np
import pytest

from visgrasp.cli import main
from visgrasp.config import PipelineConfig
from visgrasp.errors import (
    CalibrationError,
    ConfigError,
    DatasetError,
    ImageError,
    ImuError,
    InputError,
    VisgraspError,
)
from visgrasp.pipeline import Pipeline
from visgrasp.records import ImuReading

DATA = resources.files("visgrasp") / "data"
DEMO = str(DATA / "demo_fpv.jpg")
DEMO_IMU = str(DATA / "demo_imu.json")
FPV = Path(__file__).resolve().parent / "data" / "fpv"
BIG = "9" * 400


# ------------------------------------------------------------------------------------------ files


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, str]:
    """Every bad file of the corpus, written once: name -> path."""
    return write_corpus_files(tmp_path_factory.mktemp("bad"))


def write_corpus_files(d: Path) -> dict[str, str]:
    """Write every bad file of the corpus into folder ``d``; returns name -> path
    (benchmarks/reliability_corpus.py uses it too)."""
    d.mkdir(parents=True, exist_ok=True)
    out: dict[str, str] = {}

    def put(name: str, content: str | bytes) -> None:
        p = d / name
        p.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
        out[name] = str(p)

    demo = Path(DEMO).read_bytes()
    put("truncated.jpg", demo[: len(demo) // 2])
    put("truncated_tail.jpg", demo[:-2])
    put("text.jpg", "not an image")
    put("empty.jpg", b"")
    ok, png = cv2.imencode(".png", cv2.imread(DEMO))
    put("truncated.png", png.tobytes()[:-20])
    (d / "folder.jpg").mkdir()
    out["folder.jpg"] = str(d / "folder.jpg")
    # IMU files
    for name, text in {
        "imu_empty.json": "{}",
        "imu_bool.json": '{"roll_deg": true}',
        "imu_both.json": '{"roll_deg": -40, "quaternion_wxyz": [1, 0, 0, 0]}',
        "imu_big.json": '{"roll_deg": ' + BIG + "}",
        "imu_big_accel.json": '{"roll_deg": 0, "accel_mps2": [0, 0, ' + BIG + "]}",
        "imu_nan.json": '{"roll_deg": NaN}',
        "imu_inf.json": '{"pitch_deg": 1e999}',
        "imu_list.json": "[1, 2, 3]",
        "imu_text.json": "level",
        "imu_null.json": '{"roll_deg": null}',
        "imu_str.json": '{"roll_deg": "flat"}',
        "imu_range.json": '{"roll_deg": 400}',
        "imu_zero_q.json": '{"quaternion_wxyz": [0, 0, 0, 0]}',
        "imu_short_q.json": '{"quaternion_wxyz": [1, 0, 0]}',
        "imu_bogus.json": '{"roll_deg": 0, "bogus": 1}',
    }.items():
        put(name, text)
    put("imu_latin1.json", b'{"roll_deg": 1, "x": "\xe9"}')
    # configurations
    for name, text in {
        "cfg_width.toml": "[camera]\nwidth = 9223372036854775807\n",
        "cfg_width_bool.toml": "[camera]\nwidth = true\n",
        "cfg_cx_nan.toml": "[camera]\ncx = nan\n",
        "cfg_cx_outside.toml": "[camera]\ncx = 5000.0\n",
        "cfg_fx_inf.toml": "[camera]\nfx = inf\n",
        "cfg_fx_tiny.toml": "[camera]\nfx = 1e-300\n",
        "cfg_dist.toml": "[camera]\ndist = [0.0, 0.0, 0.0]\n",
        "cfg_dist_nan.toml": "[camera]\ndist = [0.0, nan, 0.0, 0.0, 0.0]\n",
        "cfg_side_inf.toml": "[aruco]\nside_cm = inf\n",
        "cfg_side_tiny.toml": "[aruco]\nside_cm = 1e-300\n",
        "cfg_safety_nan.toml": "[force]\nsafety_factor = nan\n",
        "cfg_safety_huge.toml": "[force]\nsafety_factor = 1e300\n",
        "cfg_gravity_inf.toml": "[force]\ngravity_mps2 = inf\n",
        "cfg_lift_nan.toml": "[force]\nlift_acceleration_mps2 = nan\n",
        "cfg_friction_nan.toml": "[force]\nfriction = { glass = nan }\n",
        "cfg_cap_inf.toml": "[force]\nhardware_max_force_n = inf\n",
        "cfg_score_bool.toml": "[detector]\nscore_threshold = true\n",
        "cfg_unknown.toml": "[camera]\nfocal = 3\n",
        "cfg_bad.toml": "this is = = not toml",
        "cfg_nan.json": '{"force": {"safety_factor": NaN}}',
        "cfg_list.json": "[1]",
        "cfg.yaml": "camera: {}\n",
        "cfg_range.toml": "[weight]\ncategory_range_g = { apple = [300, 100] }\n",
        "cfg_tilt.toml": "[aruco]\nexpected_tilt_deg = [80, 10]\n",
        "cfg_ball.toml": "[weight]\nball_grams = [-1, 0, 1]\n",
        "cfg_density.toml": "[weight]\ndensities = { metal = 1e308 }\n",
        "cfg_input_size.toml": "[detector]\ninput_size = [" + BIG + ", 300]\n",
    }.items():
        put(name, text)
    put("cfg_latin1.toml", b"# \xe9\n")
    put("garbage.pt", b"not a checkpoint")
    put("garbage.onnx", b"not a network")
    put("cfg_checkpoint.toml", f'[material]\ncheckpoint = "{d / "garbage.pt"}"\n')
    put(
        "cfg_detector.toml",
        f'[detector]\nbackend = "opencv-dnn"\nmodel_path = "{d / "garbage.onnx"}"\n',
    )
    put("cfg_calibration.toml", f'[camera]\ncalibration_file = "{d / "cal_garbage.yml"}"\n')
    # calibrations
    for name, text in {
        "cal_garbage.yml": "%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n  rows: 3\n  cols: [\n",
        "cal_garbage.xml": '<?xml version="1.0"?>\n<opencv_storage><camera_matrix type_id="opencv-matrix"><rows>3',
        "cal_text.yaml": "just some words\n",
        "cal_fx_inf.json": '{"fx": Infinity, "fy": 1249, "cx": 640, "cy": 360, "width": 1280, "height": 720}',
        "cal_cx_nan.json": '{"fx": 1184, "fy": 1249, "cx": NaN, "cy": 360, "width": 1280, "height": 720}',
        "cal_fx_str.json": '{"fx": "wide", "fy": 1249, "cx": 640, "cy": 360, "width": 1280, "height": 720}',
        "cal_width_big.json": '{"fx": 1184, "fy": 1249, "cx": 640, "cy": 360, "width": 1e400, "height": 720}',
        "cal_dist.json": '{"camera_matrix": [[1184, 0, 640], [0, 1249, 360], [0, 0, 1]], "image_width": 1280, '
        '"image_height": 720, "distortion_coefficients": [0, 0, 0]}',
        "cal_skew.json": '{"camera_matrix": [[1184, 5, 640], [0, 1249, 360], [1, 0, 1]], "image_width": 1280, '
        '"image_height": 720}',
        "cal_list.json": "[1, 2]",
        "cal.txt": "fx 1184",
    }.items():
        put(name, text)
    return out


# ------------------------------------------------------------------------------- visgrasp run

RUN_CASES = [
    # images
    ("image missing", ["run", "{d}/none.jpg"], ImageError, "not found"),
    ("image is a folder", ["run", "{folder.jpg}"], ImageError, "not found"),
    ("image truncated JPEG", ["run", "{truncated.jpg}"], ImageError, "truncated"),
    ("image JPEG without its last bytes", ["run", "{truncated_tail.jpg}"], ImageError, "truncated"),
    ("image truncated PNG", ["run", "{truncated.png}"], ImageError, "truncated"),
    ("image not an image", ["run", "{text.jpg}"], ImageError, "cannot decode"),
    ("image empty file", ["run", "{empty.jpg}"], ImageError, "empty"),
    # IMU
    ("imu {}", ["run", DEMO, "--imu", "{imu_empty.json}"], ImuError, "no orientation"),
    ("imu boolean", ["run", DEMO, "--imu", "{imu_bool.json}"], ImuError, "boolean"),
    (
        "imu angles and quaternion",
        ["run", DEMO, "--imu", "{imu_both.json}"],
        ImuError,
        "both Euler angles",
    ),
    ("imu 400-digit angle", ["run", DEMO, "--imu", "{imu_big.json}"], ImuError, "roll_deg"),
    ("imu 400-digit accel", ["run", DEMO, "--imu", "{imu_big_accel.json}"], ImuError, "accel_mps2"),
    ("imu NaN", ["run", DEMO, "--imu", "{imu_nan.json}"], ImuError, "not finite"),
    ("imu 1e999", ["run", DEMO, "--imu", "{imu_inf.json}"], ImuError, "pitch_deg"),
    ("imu a list", ["run", DEMO, "--imu", "{imu_list.json}"], ImuError, "object"),
    ("imu not JSON", ["run", DEMO, "--imu", "{imu_text.json}"], ImuError, "Invalid JSON"),
    ("imu null angle", ["run", DEMO, "--imu", "{imu_null.json}"], ImuError, "no orientation"),
    ("imu text angle", ["run", DEMO, "--imu", "{imu_str.json}"], ImuError, "roll_deg"),
    ("imu out of range", ["run", DEMO, "--imu", "{imu_range.json}"], ImuError, "outside"),
    (
        "imu zero quaternion",
        ["run", DEMO, "--imu", "{imu_zero_q.json}"],
        ImuError,
        "unit quaternion",
    ),
    (
        "imu short quaternion",
        ["run", DEMO, "--imu", "{imu_short_q.json}"],
        ImuError,
        "quaternion_wxyz",
    ),
    ("imu unknown field", ["run", DEMO, "--imu", "{imu_bogus.json}"], ImuError, "bogus"),
    ("imu not UTF-8", ["run", DEMO, "--imu", "{imu_latin1.json}"], ImuError, "imu_latin1.json"),
    ("imu missing", ["run", DEMO, "--imu", "{d}/none.json"], ImuError, "not found"),
    # configuration
    (
        "config width 2**63-1",
        ["run", DEMO, "--config", "{cfg_width.toml}"],
        ConfigError,
        "camera.width",
    ),
    (
        "config width true",
        ["run", DEMO, "--config", "{cfg_width_bool.toml}"],
        ConfigError,
        "boolean",
    ),
    ("config cx nan", ["run", DEMO, "--config", "{cfg_cx_nan.toml}"], ConfigError, "camera.cx"),
    (
        "config cx outside",
        ["run", DEMO, "--config", "{cfg_cx_outside.toml}"],
        CalibrationError,
        "cx",
    ),
    ("config fx inf", ["run", DEMO, "--config", "{cfg_fx_inf.toml}"], ConfigError, "camera.fx"),
    ("config fx 1e-300", ["run", DEMO, "--config", "{cfg_fx_tiny.toml}"], CalibrationError, "fx"),
    ("config dist length", ["run", DEMO, "--config", "{cfg_dist.toml}"], ConfigError, "dist"),
    (
        "config dist nan",
        ["run", DEMO, "--config", "{cfg_dist_nan.toml}"],
        ConfigError,
        "camera.dist[1]",
    ),
    (
        "config side_cm inf",
        ["run", DEMO, "--config", "{cfg_side_inf.toml}"],
        ConfigError,
        "aruco.side_cm",
    ),
    (
        "config side_cm 1e-300",
        ["run", DEMO, "--config", "{cfg_side_tiny.toml}"],
        ConfigError,
        "aruco.side_cm",
    ),
    (
        "config safety nan",
        ["run", DEMO, "--config", "{cfg_safety_nan.toml}"],
        ConfigError,
        "force.safety_factor",
    ),
    (
        "config safety 1e300",
        ["run", DEMO, "--config", "{cfg_safety_huge.toml}"],
        ConfigError,
        "force.safety_factor",
    ),
    (
        "config gravity inf",
        ["run", DEMO, "--config", "{cfg_gravity_inf.toml}"],
        ConfigError,
        "force.gravity_mps2",
    ),
    (
        "config lift nan",
        ["run", DEMO, "--config", "{cfg_lift_nan.toml}"],
        ConfigError,
        "force.lift_acceleration_mps2",
    ),
    (
        "config friction nan",
        ["run", DEMO, "--config", "{cfg_friction_nan.toml}"],
        ConfigError,
        "force.friction.glass",
    ),
    (
        "config force cap inf",
        ["run", DEMO, "--config", "{cfg_cap_inf.toml}"],
        ConfigError,
        "hardware_max_force_n",
    ),
    (
        "config score true",
        ["run", DEMO, "--config", "{cfg_score_bool.toml}"],
        ConfigError,
        "detector.score_threshold",
    ),
    (
        "config unknown key",
        ["run", DEMO, "--config", "{cfg_unknown.toml}"],
        ConfigError,
        "camera.focal",
    ),
    ("config not TOML", ["run", DEMO, "--config", "{cfg_bad.toml}"], ConfigError, "cannot parse"),
    (
        "config JSON NaN",
        ["run", DEMO, "--config", "{cfg_nan.json}"],
        ConfigError,
        "force.safety_factor",
    ),
    (
        "config JSON list",
        ["run", DEMO, "--config", "{cfg_list.json}"],
        ConfigError,
        "cfg_list.json",
    ),
    ("config suffix", ["run", DEMO, "--config", "{cfg.yaml}"], ConfigError, ".toml or .json"),
    (
        "config not UTF-8",
        ["run", DEMO, "--config", "{cfg_latin1.toml}"],
        ConfigError,
        "cannot parse",
    ),
    ("config missing", ["run", DEMO, "--config", "{d}/none.toml"], ConfigError, "not found"),
    (
        "config range inverted",
        ["run", DEMO, "--config", "{cfg_range.toml}"],
        ConfigError,
        "category_range_g",
    ),
    (
        "config tilt inverted",
        ["run", DEMO, "--config", "{cfg_tilt.toml}"],
        ConfigError,
        "aruco.expected_tilt_deg",
    ),
    ("config ball grams", ["run", DEMO, "--config", "{cfg_ball.toml}"], ConfigError, "ball_grams"),
    (
        "config density 1e308",
        ["run", DEMO, "--config", "{cfg_density.toml}"],
        ConfigError,
        "density of 'metal'",
    ),
    (
        "config input size 400 digits",
        ["run", DEMO, "--config", "{cfg_input_size.toml}"],
        ConfigError,
        "detector.input_size[0]",
    ),
    (
        "config garbage checkpoint",
        ["run", DEMO, "--config", "{cfg_checkpoint.toml}"],
        VisgraspError,
        "garbage.pt",
    ),
    (
        "config garbage detector model",
        ["run", DEMO, "--config", "{cfg_detector.toml}"],
        VisgraspError,
        "garbage.onnx",
    ),
    (
        "config garbage calibration",
        ["run", DEMO, "--config", "{cfg_calibration.toml}"],
        CalibrationError,
        "cal_garbage.yml",
    ),
    # calibration
    (
        "calibration garbage YAML",
        ["run", DEMO, "--calibration", "{cal_garbage.yml}"],
        CalibrationError,
        "cal_garbage.yml",
    ),
    (
        "calibration garbage XML",
        ["run", DEMO, "--calibration", "{cal_garbage.xml}"],
        CalibrationError,
        "cal_garbage.xml",
    ),
    (
        "calibration words",
        ["run", DEMO, "--calibration", "{cal_text.yaml}"],
        CalibrationError,
        "cal_text.yaml",
    ),
    (
        "calibration fx inf",
        ["run", DEMO, "--calibration", "{cal_fx_inf.json}"],
        CalibrationError,
        "fx",
    ),
    (
        "calibration cx NaN",
        ["run", DEMO, "--calibration", "{cal_cx_nan.json}"],
        CalibrationError,
        "cx",
    ),
    (
        "calibration fx text",
        ["run", DEMO, "--calibration", "{cal_fx_str.json}"],
        CalibrationError,
        "fx",
    ),
    (
        "calibration width 1e400",
        ["run", DEMO, "--calibration", "{cal_width_big.json}"],
        CalibrationError,
        "width",
    ),
    (
        "calibration dist length",
        ["run", DEMO, "--calibration", "{cal_dist.json}"],
        CalibrationError,
        "distortion",
    ),
    (
        "calibration not a pinhole matrix",
        ["run", DEMO, "--calibration", "{cal_skew.json}"],
        CalibrationError,
        "camera_matrix",
    ),
    (
        "calibration a list",
        ["run", DEMO, "--calibration", "{cal_list.json}"],
        CalibrationError,
        "JSON object",
    ),
    (
        "calibration suffix",
        ["run", DEMO, "--calibration", "{cal.txt}"],
        CalibrationError,
        ".json, .yml",
    ),
    (
        "calibration missing",
        ["run", DEMO, "--calibration", "{d}/none.yml"],
        CalibrationError,
        "not found",
    ),
    # other options
    ("overlay extension", ["run", DEMO, "--overlay", "{d}/out.xyz"], InputError, "'.xyz'"),
    ("overlay no extension", ["run", DEMO, "--overlay", "{d}/out"], InputError, "extension"),
    ("overlay a folder", ["run", DEMO, "--overlay", "{folder.jpg}"], InputError, "folder"),
    ("material unknown", ["run", DEMO, "--material", "marble"], ConfigError, "unknown material"),
    ("material empty", ["run", DEMO, "--material", ""], ConfigError, "unknown material"),
]


def _argv(template: list[str], files: dict[str, str]) -> list[str]:
    """Fill a case's argv: ``{name.ext}`` is a file of the corpus, ``{d}`` the corpus folder."""
    d = str(Path(files["text.jpg"]).parent)
    return [
        files[a[1:-1]]
        if a.startswith("{") and a.endswith("}") and a[1:-1] in files
        else a.replace("{d}", d)
        for a in template
    ]


def _one_line_error(capsys, argv) -> str:
    code = main(argv)
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert code != 0, f"exit 0 for {argv}: {captured.out[:300]}"
    assert len(err.splitlines()) == 1, err
    assert err.startswith("visgrasp: error:"), err  # not "internal error": that is a bug
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("case, template, cls, fragment", RUN_CASES, ids=[c[0] for c in RUN_CASES])
def test_run_bad_input_gets_one_line(capsys, files, case, template, cls, fragment):
    argv = _argv(template, files)
    err = _one_line_error(capsys, argv)
    assert fragment in err, err
    with pytest.raises(cls):  # the class, seen through --debug
        main(["--debug", *argv])
    capsys.readouterr()


def test_overlay_checked_before_the_pipeline_runs(capsys, files, monkeypatch):
    ran = []
    monkeypatch.setattr(Pipeline, "run", lambda *a, **k: ran.append(1))
    _one_line_error(capsys, _argv(["run", DEMO, "--overlay", "{d}/out.xyz"], files))
    assert not ran


# ------------------------------------------------------------------------------- Pipeline.run


@pytest.fixture(scope="module")
def pipe():
    return Pipeline.default()


@pytest.fixture(scope="module")
def demo_bgr():
    return cv2.imread(DEMO)


def _arrays(demo):
    return {
        "None": None,
        "a list": [[0, 1], [2, 3]],
        "2x2": np.zeros((2, 2, 3), np.uint8),
        "empty": np.zeros((0, 0, 3), np.uint8),
        "5 channels": np.zeros((100, 100, 5), np.uint8),
        "4-D": np.zeros((1, 100, 100, 3), np.uint8),
        "bool pixels": np.zeros((100, 100, 3), bool),
        "complex pixels": np.zeros((100, 100, 3), np.complex64),
        "int64 pixels": np.zeros((100, 100, 3), np.int64),
        "float NaN": np.full((100, 100, 3), np.nan, np.float32),
        "float 0..255": demo.astype(np.float32),
    }


PIPELINE_CASES = [
    # (case, image key or "demo", imu, material, error class, fragment)
    ("image None", "None", None, None, ImageError, "numpy array"),
    ("image list", "a list", None, None, ImageError, "numpy array"),
    ("image 2x2", "2x2", None, None, ImageError, "at least"),
    ("image empty", "empty", None, None, ImageError, "empty"),
    ("image 5 channels", "5 channels", None, None, ImageError, "HxWx4"),
    ("image 4-D", "4-D", None, None, ImageError, "shape"),
    ("image bool", "bool pixels", None, None, ImageError, "pixel type"),
    ("image complex", "complex pixels", None, None, ImageError, "pixel type"),
    ("image int64", "int64 pixels", None, None, ImageError, "pixel type"),
    ("image float NaN", "float NaN", None, None, ImageError, "NaN"),
    ("image float 0..255", "float 0..255", None, None, ImageError, "[0, 1]"),
    ("imu {}", "demo", {}, None, ImuError, "no orientation"),
    ("imu True", "demo", {"roll_deg": True}, None, ImuError, "boolean"),
    ("imu 400 digits", "demo", {"roll_deg": int(BIG)}, None, ImuError, "roll_deg"),
    (
        "imu angles + quaternion",
        "demo",
        {"yaw_deg": 30.0, "quaternion_wxyz": (1, 0, 0, 0)},
        None,
        ImuError,
        "both Euler angles",
    ),
    (
        "imu NaN gyro",
        "demo",
        {"roll_deg": 0.0, "gyro_dps": [0, float("nan"), 0]},
        None,
        ImuError,
        "gyro_dps",
    ),
    ("imu a string", "demo", "level", None, ImuError, "ImuReading or a dict"),
    ("imu a list", "demo", [0, 0, 0], None, ImuError, "ImuReading or a dict"),
    ("imu text angle", "demo", {"roll_deg": "flat"}, None, ImuError, "roll_deg"),
    ("material a number", "demo", None, 5, ConfigError, "material must be a name"),
    ("material unknown", "demo", None, "marble", ConfigError, "unknown material"),
]


@pytest.mark.parametrize(
    "case, image, imu, material, cls, fragment", PIPELINE_CASES, ids=[c[0] for c in PIPELINE_CASES]
)
def test_pipeline_bad_input_raises_named_error(
    pipe, demo_bgr, case, image, imu, material, cls, fragment
):
    img = demo_bgr if image == "demo" else _arrays(demo_bgr)[image]
    with pytest.raises(cls) as exc:
        pipe.run(img, imu, material=material)
    msg = str(exc.value)
    assert fragment in msg and "\n" not in msg, msg


CONFIG_CASES = [
    ("camera width 2**63-1", {"camera": {"width": 2**63 - 1}}, ConfigError, "camera.width"),
    ("camera height 0", {"camera": {"height": 0}}, ConfigError, "camera.height"),
    ("camera cx NaN", {"camera": {"cx": float("nan")}}, ConfigError, "camera.cx"),
    ("camera fy True", {"camera": {"fy": True}}, ConfigError, "camera.fy"),
    ("aruco side_cm 1e-300", {"aruco": {"side_cm": 1e-300}}, ConfigError, "aruco.side_cm"),
    (
        "weight density inf",
        {"weight": {"densities": {"glass": float("inf")}}},
        ConfigError,
        "weight.densities.glass",
    ),
    (
        "force gravity NaN",
        {"force": {"gravity_mps2": float("nan")}},
        ConfigError,
        "force.gravity_mps2",
    ),
    (
        "force cap 400 digits",
        {"force": {"material_cap_n": {"glass": int(BIG)}}},
        ConfigError,
        "material_cap_n",
    ),
    ("material crop True", {"material": {"crop_size": True}}, ConfigError, "material.crop_size"),
]


@pytest.mark.parametrize(
    "case, data, cls, fragment", CONFIG_CASES, ids=[c[0] for c in CONFIG_CASES]
)
def test_config_rejects_absurd_values(case, data, cls, fragment):
    with pytest.raises(cls) as exc:
        PipelineConfig.from_dict(data)
    assert fragment in str(exc.value) and "\n" not in str(exc.value)


def test_assignment_is_validated_too():
    cfg = PipelineConfig()
    with pytest.raises(Exception) as exc:
        cfg.camera.width = 2**63 - 1
    assert "width" in str(exc.value)


def test_quaternion_reading_round_trips_and_keeps_its_angles():
    q = ImuReading(quaternion_wxyz=(0.9553, 0.1773, 0.2364, 0.0))
    again = ImuReading.model_validate_json(q.to_json())  # carries both forms, consistent
    assert np.allclose(again.rotation_world_from_glove(), q.rotation_world_from_glove())
    euler = ImuReading(roll_deg=q.roll_deg, pitch_deg=q.pitch_deg, yaw_deg=q.yaw_deg)
    assert np.allclose(euler.rotation_world_from_glove(), q.rotation_world_from_glove(), atol=1e-9)


# ------------------------------------------------------------------------ no silent wrong plan


def _grey_variants(bgr):
    g = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    ok, enc = cv2.imencode(".jpg", cv2.cvtColor(g, cv2.COLOR_GRAY2BGR))
    return {
        "2-D": g,
        "HxWx1": g[:, :, None],
        "grey in 3 channels": cv2.cvtColor(g, cv2.COLOR_GRAY2BGR),
        "grey JPEG in 3 channels": cv2.imdecode(enc, cv2.IMREAD_COLOR),
    }


@pytest.mark.parametrize(
    "variant", ["2-D", "HxWx1", "grey in 3 channels", "grey JPEG in 3 channels"]
)
def test_grey_frame_never_plans_less_than_the_colour_frame(pipe, demo_bgr, variant):
    imu = ImuReading.from_file(DEMO_IMU)
    colour = pipe.run(demo_bgr, imu)
    grey = pipe.run(_grey_variants(demo_bgr)[variant], imu)
    assert any(w.startswith("GRAYSCALE IMAGE") for w in grey.warnings), grey.warnings
    assert grey.material.source == "conservative"
    # GrabCut separates by colour: on a grey frame the box is measured (a grey mask of the demo
    # bottle passed the span check as a sliver, fitted as lying: 2.9 x 21.1 cm)
    assert any("box itself was measured" in w for w in grey.warnings), grey.warnings
    # the reproducer measured 1.0 x 0.2 cm and planned 1.2 N / 0.30 N against 15 N / 4.41 N
    assert (
        grey.size.width_cm > 0.8 * colour.size.width_cm
        and grey.size.height_cm > 0.8 * colour.size.height_cm
    )
    # grey plans at least the colour frame's force, unless the conservative plan already stands at
    # the fragility cap of the most fragile plausible material (then it says so in its warnings)
    at_cap = max(grey.plan.finger_forces_n.values()) >= 0.99 * grey.plan.force_cap_n
    if at_cap:
        assert any("conservative material" in w for w in grey.warnings), grey.warnings
    else:
        for finger, f in colour.plan.finger_forces_n.items():
            assert grey.plan.finger_forces_n[finger] >= 0.95 * f, (
                finger,
                grey.plan.finger_forces_n,
                f,
            )
    assert max(grey.plan.finger_forces_n.values()) > 0.5 * max(colour.plan.finger_forces_n.values())


def test_colour_photo_of_a_grey_scene_is_not_called_grayscale(demo_bgr):
    from visgrasp.images import is_colourless

    assert not is_colourless(demo_bgr)
    assert is_colourless(_grey_variants(demo_bgr)["grey JPEG in 3 channels"])


def test_grey_cli_run_says_so(capsys):
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "grey.png"
        cv2.imwrite(str(p), cv2.cvtColor(cv2.imread(DEMO), cv2.COLOR_BGR2GRAY))
        assert main(["run", str(p), "--imu", DEMO_IMU, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["material"]["source"] == "conservative"
    assert any(w.startswith("GRAYSCALE IMAGE") for w in data["warnings"])


# ------------------------------------------------------------------------------ visgrasp eval


def _fpv_copy(root: Path, n: int = 2) -> Path:
    ann = json.loads((FPV / "annotations.json").read_text())
    ann["images"] = ann["images"][:n]
    root.mkdir(parents=True, exist_ok=True)
    for im in ann["images"]:
        shutil.copy(FPV / im["file"], root / im["file"])
    (root / "annotations.json").write_text(json.dumps(ann))
    return root


def _edit_text(root: Path, old: str, new: str) -> None:
    p = root / "annotations.json"
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))


def _edit(fn):
    def apply(root: Path) -> None:
        p = root / "annotations.json"
        d = json.loads(p.read_text())
        fn(d)
        p.write_text(json.dumps(d))

    return apply


def _truncate_first(root: Path) -> None:
    p = root / "000000.jpg"
    p.write_bytes(p.read_bytes()[:20000])


def _resize_first(root: Path) -> None:
    p = root / "000000.jpg"
    cv2.imwrite(str(p), cv2.resize(cv2.imread(str(p)), (640, 360)))


def _symlink_outside(root: Path) -> None:
    outside = root.parent / f"{root.name}_outside.jpg"
    shutil.copy(root / "000000.jpg", outside)
    (root / "000000.jpg").unlink()
    (root / "000000.jpg").symlink_to(outside)


def _obj0(d):
    return d["images"][0]["objects"][0]


EVAL_CASES = [
    (
        "weight_g Infinity",
        lambda r: _edit_text(r, '"weight_g": ', '"weight_g": Infinity, "x_": '),
        "images[0].objects",
    ),
    ("weight_g NaN", _edit(lambda d: _obj0(d).update(weight_g=float("nan"))), "weight_g"),
    ("weight_g true", _edit(lambda d: _obj0(d).update(weight_g=True)), "weight_g"),
    (
        "NaN truth corner",
        _edit(lambda d: d["images"][0]["marker"]["corners_px"][0].__setitem__(0, float("nan"))),
        "images[0].marker.corners_px[0][0]",
    ),
    (
        "inf truth tvec",
        _edit(lambda d: d["images"][1]["marker"]["tvec_cm"].__setitem__(2, float("inf"))),
        "images[1].marker.tvec_cm[2]",
    ),
    ("NaN box", _edit(lambda d: _obj0(d)["bbox_xyxy"].__setitem__(1, float("nan"))), "bbox_xyxy"),
    (
        "image path ..",
        _edit(lambda d: d["images"][0].update(file="../000000.jpg")),
        "leaves the dataset folder",
    ),
    (
        "image path absolute",
        _edit(lambda d: d["images"][0].update(file="/etc/passwd")),
        "leaves the dataset folder",
    ),
    ("image symlink outside", _symlink_outside, "resolves outside"),
    (
        "mask path ..",
        _edit(lambda d: _obj0(d).update(mask_png="../../m.png")),
        "leaves the dataset folder",
    ),
    ("truncated JPEG", _truncate_first, "truncated"),
    ("camera dist length", _edit(lambda d: d["camera"].update(dist=[0.0, 0.0, 0.0])), "distortion"),
    ("camera cx NaN", _edit(lambda d: d["camera"].update(cx=float("nan"))), "camera.cx"),
    ("camera fx inf", _edit(lambda d: d["camera"].update(fx=float("inf"))), "camera.fx"),
    ("camera fx 1e-300", _edit(lambda d: d["camera"].update(fx=1e-300)), "fx"),
    ("camera width 2**63-1", _edit(lambda d: d["camera"].update(width=2**63 - 1)), "camera"),
    (
        "marker side_cm 1e-300",
        _edit(lambda d: d["marker"].update(side_cm=1e-300)),
        "marker.side_cm",
    ),
    (
        "marker side_cm inf",
        _edit(lambda d: d["marker"].update(side_cm=float("inf"))),
        "marker.side_cm",
    ),
    (
        "imu 400 digits",
        lambda r: _edit_text(r, '"roll_deg": ', '"roll_deg": ' + BIG + ', "x_": '),
        "images[0].imu' (000000.jpg)",
    ),
    ("imu {}", _edit(lambda d: d["images"][1].update(imu={})), "images[1].imu' (000001.jpg)"),
    ("imu boolean", _edit(lambda d: d["images"][1]["imu"].update(pitch_deg=True)), "images[1].imu"),
    (
        "imu both forms",
        _edit(lambda d: d["images"][0]["imu"].update(quaternion_wxyz=[1, 0, 0, 0])),
        "images[0].imu",
    ),
    ("image size differs", _resize_first, "annotations.json says 1280x720"),
]


@pytest.mark.parametrize("case, corrupt, fragment", EVAL_CASES, ids=[c[0] for c in EVAL_CASES])
def test_eval_bad_set_gets_one_line(capsys, tmp_path, case, corrupt, fragment):
    root = _fpv_copy(tmp_path / "set")
    corrupt(root)
    argv = [
        "eval",
        str(root),
        "--detector",
        "oracle",
        "--material",
        "given",
        "--limit",
        "1",
        "--no-progress",
    ]
    err = _one_line_error(capsys, argv)
    assert fragment in err, err
    with pytest.raises(DatasetError):
        main(["--debug", *argv])
    capsys.readouterr()


def test_eval_limit_must_be_positive(capsys, tmp_path):
    root = _fpv_copy(tmp_path / "set")
    assert "--limit" in _one_line_error(capsys, ["eval", str(root), "--limit", "0"])


def _reject_constant(name):
    raise ValueError(f"not strict JSON: {name}")


def test_eval_json_is_strict_json(capsys, tmp_path):
    root = _fpv_copy(tmp_path / "set", n=1)
    # a set whose only image has no objects: mAP cannot be computed (NaN inside the report)
    _edit(lambda d: d["images"][0].update(objects=[]))(root)
    assert (
        main(
            [
                "eval",
                str(root),
                "--detector",
                "oracle",
                "--material",
                "given",
                "--no-progress",
                "--json",
                "--out",
                str(tmp_path / "rep"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    data = json.loads(out, parse_constant=_reject_constant)
    assert data["map50"] is None  # NaN became null
    json.loads((tmp_path / "rep" / "report.json").read_text(), parse_constant=_reject_constant)


def test_eval_report_escapes_control_characters(capsys, tmp_path):
    root = _fpv_copy(tmp_path / "set", n=1)
    _edit(lambda d: _obj0(d).update(name="evil\x00\x1b[2J\x1b[31mname|x\nrow"))(root)
    assert (
        main(
            [
                "eval",
                str(root),
                "--detector",
                "oracle",
                "--material",
                "given",
                "--no-progress",
                "--out",
                str(tmp_path / "rep"),
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    md = (tmp_path / "rep" / "report.md").read_text()
    for text in (printed, md):
        assert "\x00" not in text and "\x1b" not in text
        assert "evil\\x00\\x1b[2J\\x1b[31mname\\|x row" in text


# ------------------------------------------------------------------------------------- threads


def _outcome(pipe, path, imu):
    """What one run gives: the records that make the plan, or the error's class and text."""
    try:
        r = pipe.run(path, imu)
    except Exception as exc:  # noqa: BLE001 - compared with the sequential outcome
        return ("error", type(exc).__name__, str(exc))
    return ("plan", r.target, r.size, r.material, r.weight, r.plan)


@pytest.mark.slow
def test_one_pipeline_shared_by_four_threads_plans_as_sequential(pipe, fpv_set):
    """The contract in the README: Pipeline.run is thread-safe (the stateful stages run under a lock)."""
    jobs = [(DEMO, ImuReading.from_file(DEMO_IMU))]
    expected = [_outcome(pipe, *jobs[0])]
    for a in list(fpv_set)[
        :12
    ]:  # the first frames that plan, and the first that does not, in set order
        job = (str(fpv_set.image_path(a)), a.imu)
        out = _outcome(pipe, *job)
        n_plan, n_err = (
            sum(e[0] == "plan" for e in expected),
            sum(e[0] == "error" for e in expected),
        )
        if (out[0] == "plan" and n_plan < 2) or (out[0] == "error" and n_err < 1):
            jobs.append(job)
            expected.append(out)
        if len(jobs) == 4:
            break
    assert sum(e[0] == "plan" for e in expected) >= 2, expected  # the test must compare real plans
    assert all(e[0] == "plan" or e[1].endswith(("TargetError", "MarkerError")) for e in expected), (
        expected
    )
    results: dict[tuple[int, int], tuple] = {}
    start = threading.Barrier(4)

    def worker(t: int) -> None:
        start.wait()
        for rep in range(2):
            for j, (path, imu) in enumerate(
                jobs[::-1] if (t + rep) % 2 else jobs
            ):  # different orders
                k = len(jobs) - 1 - j if (t + rep) % 2 else j
                results[(t, rep * len(jobs) + k)] = _outcome(pipe, path, imu)

    threads = [threading.Thread(target=worker, args=(t,)) for t in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(results) == 4 * 2 * len(jobs)
    for (t, k), got in results.items():
        assert got == expected[k % len(jobs)], (t, k, got[:2])


def test_corpus_is_large():
    """Keep the corpus from shrinking unnoticed (issue 8 found 112 + 67 + 82 bad inputs)."""
    assert len(RUN_CASES) + len(PIPELINE_CASES) + len(CONFIG_CASES) + len(EVAL_CASES) >= 110


# ------------------------------------------------------------------------- generated inputs

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_json_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
)
_json_values = st.recursive(
    _json_scalars,
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)


def _config_fields() -> list[tuple[str, str]]:
    cfg = PipelineConfig()
    return [
        (section, name)
        for section in PipelineConfig.model_fields
        for name in type(getattr(cfg, section)).model_fields
    ]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(field=st.sampled_from(_config_fields()), value=_json_values)
def test_any_value_in_any_config_field_is_accepted_or_named(field, value):
    section, name = field
    try:
        cfg = PipelineConfig.from_dict({section: {name: value}})
    except ConfigError as exc:
        assert "\n" not in str(exc) and (name in str(exc) or section in str(exc)), str(exc)
        return
    # accepted: then it is a usable camera (every number finite, sides bounded)
    from visgrasp.camera import Camera

    if section == "camera" and name != "calibration_file":
        try:
            Camera.from_config(cfg.camera)
        except CalibrationError:
            pass


_imu_keys = st.sampled_from(
    [
        "roll_deg",
        "pitch_deg",
        "yaw_deg",
        "quaternion_wxyz",
        "accel_mps2",
        "gyro_dps",
        "timestamp_s",
        "other",
    ]
)


@settings(max_examples=400, deadline=None)
@given(st.dictionaries(_imu_keys, _json_values, max_size=4))
def test_any_imu_mapping_is_a_reading_or_an_imu_error(data):
    try:
        r = ImuReading.parse_input(data, "IMU reading")
    except ImuError as exc:
        assert "\n" not in str(exc)
        return
    rot = r.rotation_world_from_glove()
    assert np.all(np.isfinite(rot)) and np.allclose(rot @ rot.T, np.eye(3), atol=1e-6)


def test_a_stage_building_an_invalid_record_is_a_planning_error():
    """A weight that overflowed (or any record a stage builds and its own checks refuse) ends the
    run with a PlanningError naming the stage and field, never a plan and never a raw ValidationError."""
    from visgrasp.detect.detector import GivenBoxesDetector
    from visgrasp.errors import PlanningError
    from visgrasp.records import WeightEstimate

    class OverflowingWeight:
        def estimate(self, category, size, material):
            return WeightEstimate(
                grams=float("inf"), lower_g=1.0, upper_g=float("inf"), rule="overflow"
            )

    demo = ImuReading.from_file(DEMO_IMU)
    boxes = (
        Pipeline(load_default_material_classifier=False)
        .run(DEMO, demo, material="glass")
        .detections
    )
    p = Pipeline(
        detector=GivenBoxesDetector(boxes),
        weight_model=OverflowingWeight(),
        load_default_material_classifier=False,
    )
    with pytest.raises(PlanningError, match="stage 'weight'.*grams") as exc:
        p.run(DEMO, demo, material="glass")
    assert exc.value.partial.plan is None and exc.value.partial.size is not None
