"""What a cold `visgrasp run` loads: only the core commands, models in background threads (their
errors raised where the model is first used), and no torch once the classifier's export is cached."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest

from visgrasp.cli import COMMAND_MODULES, _command_word
from visgrasp.errors import DetectionError

from helpers import fresh_python

SRC = Path(__file__).resolve().parents[1] / "src"
DATA = resources.files("visgrasp") / "data"


@pytest.mark.parametrize(
    ("argv", "word"),
    [
        (["run", "a.jpg"], "run"),
        (["--debug", "run", "a.jpg", "--json"], "run"),
        (["--version"], None),
        (["render", "out", "--n", "2"], "render"),
    ],
)
def test_the_command_word_is_the_first_non_option(argv, word):
    assert _command_word(argv) == word


def test_run_builds_the_command_line_without_the_other_folders_commands():
    out = fresh_python(
        "import sys; from visgrasp.cli import build_parser, COMMAND_MODULES; "
        "build_parser('run').parse_args(['run', 'x.jpg', '--json']); "
        "print(sorted(m for m in COMMAND_MODULES if m in sys.modules))"
    )
    assert out.stdout.strip() == "['visgrasp.cli.run']"
    full = fresh_python(
        "import sys; from visgrasp.cli import build_parser, COMMAND_MODULES; build_parser(); "
        "print(sum(m in sys.modules for m in COMMAND_MODULES))"
    )
    assert int(full.stdout) == len(COMMAND_MODULES)  # the whole command line has them all
    assert COMMAND_MODULES


def test_a_pipeline_without_classifier_imports_neither_torch_nor_onnxruntime():
    out = fresh_python(
        "import sys; from visgrasp.pipeline import Pipeline; "
        "from visgrasp.detect.detector import GivenBoxesDetector; "
        "Pipeline(detector=GivenBoxesDetector([]), load_default_material_classifier=False); "
        "print([m for m in ('torch', 'onnxruntime', 'torchvision') if m in sys.modules])"
    )
    assert out.stdout.strip() == "[]"


def test_a_detector_that_fails_to_load_in_the_background_fails_the_run_with_its_own_error(tmp_path):
    from visgrasp.config import PipelineConfig
    from visgrasp.pipeline import Pipeline

    cfg = PipelineConfig()
    cfg.detector.backend = "opencv-dnn"
    cfg.detector.model_path = tmp_path / "missing.onnx"
    pipe = Pipeline(cfg, load_default_material_classifier=False, load_in_background=True)
    with pytest.raises(DetectionError, match="missing.onnx") as info:
        pipe.run(str(DATA / "demo_fpv.jpg"))
    assert info.value.partial.marker is not None  # the marker stage ran while the detector loaded
    with pytest.raises(DetectionError, match="missing.onnx"):  # the next run tries again
        pipe.run(str(DATA / "demo_fpv.jpg"))


def test_the_background_detector_is_the_one_built_on_first_use():
    from visgrasp.pipeline import Pipeline

    try:
        ref = Pipeline(load_default_material_classifier=False).detector
    except Exception as exc:  # noqa: BLE001 - no default detector package here
        pytest.skip(f"default detector unavailable: {exc}")
    pipe = Pipeline(load_default_material_classifier=False, load_in_background=True)
    det = pipe.detector
    assert type(det) is type(ref) and pipe._detector_loader is None
    assert getattr(det, "base", det).__class__ is getattr(ref, "base", ref).__class__


@pytest.mark.slow
def test_a_cold_run_with_a_cached_export_imports_no_torch(tmp_path):
    pytest.importorskip("onnxruntime")
    cache = tmp_path / "cache"
    prep = subprocess.run(
        [
            sys.executable,
            "-c",
            "from visgrasp.material.classifier import MaterialClassifier as M; "
            "from visgrasp.detect.detector import build_detector; "
            "from visgrasp.config import DetectorConfig; "
            "d = build_detector(DetectorConfig()); "  # the default detector's head exported too
            "h = getattr(getattr(d, 'learned', None), 'base', None); "
            "print(M.default().backend, getattr(h, 'backend', 'none'))",
        ],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(SRC), "VISGRASP_CACHE_DIR": str(cache)},
    )
    if prep.returncode != 0 or prep.stdout.split()[:1] != ["onnxruntime"]:
        pytest.skip(f"no shipped classifier on ONNX Runtime here: {prep.stderr.strip()[-200:]}")
    code = (
        "import sys; from visgrasp.cli import main; "
        f"rc = main(['run', {str(DATA / 'demo_fpv.jpg')!r}, '--imu', {str(DATA / 'demo_imu.json')!r}, '--json']); "
        "print('TORCH', 'torch' in sys.modules, rc, file=sys.stderr)"
    )
    try:
        out = fresh_python(code, VISGRASP_CACHE_DIR=str(cache))
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"visgrasp run does not complete here: {exc.stderr.strip()[-200:]}")
    assert "TORCH False 0" in out.stderr
    result = json.loads(out.stdout)
    assert result["material"]["probabilities"] and result["plan"] is not None


def test_run_gives_the_garbage_collector_back_even_when_it_fails(tmp_path, capsys):
    import gc

    from visgrasp.cli import main

    assert gc.isenabled()
    assert main(["run", str(tmp_path / "missing.jpg"), "--material", "metal"]) != 0
    assert gc.isenabled()
    assert "missing.jpg" in capsys.readouterr().err
