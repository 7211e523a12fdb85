"""The learned FPV head on ONNX Runtime: the same detections as torch on committed FPV frames, a
cache entry that a fresh process loads without torch, and torch kept when the export fails."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("onnxruntime")
pytest.importorskip("efficientnet_lite_pytorch")

from visgrasp import onnx_cache as C  # noqa: E402
from visgrasp.config import DetectorConfig  # noqa: E402
from visgrasp.detect import learned_runtime as R  # noqa: E402
from visgrasp.detect.learned import LearnedFpvDetector  # noqa: E402
from visgrasp.errors import DetectionError  # noqa: E402

from helpers import fresh_python

ROOT = Path(__file__).resolve().parents[2]
FPV = ROOT / "tests" / "data" / "fpv"
FRAMES = ("000000.jpg", "000002.jpg", "000005.jpg", "000011.jpg")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    d = tmp_path_factory.mktemp("ortdet") / "cache"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(C.ENV_CACHE, str(d))
        yield d


@pytest.fixture(scope="module")
def pair(cache):
    cfg = dict(learned_threshold=0.3)  # low, so that the comparison covers more boxes
    ort_det = LearnedFpvDetector(DetectorConfig(**cfg, learned_backend="onnxruntime"))
    torch_det = LearnedFpvDetector(DetectorConfig(**cfg, learned_backend="torch"))
    return torch_det, ort_det


def test_the_onnx_head_gives_torchs_detections_on_committed_frames(pair):
    import cv2

    torch_det, ort_det = pair
    assert (torch_det.backend, ort_det.backend) == ("torch", "onnxruntime")
    n = 0
    for name in FRAMES:
        img = cv2.imread(str(FPV / name))
        for ref, got in zip(torch_det.raw(img)[1:], ort_det.raw(img)[1:], strict=True):
            assert ref.shape == got.shape
            assert np.abs(ref - got).max() < 1e-4
        a, b = torch_det.detect(img), ort_det.detect(img)
        assert [d.category for d in a] == [d.category for d in b], name
        for x, y in zip(a, b, strict=True):
            assert np.abs(np.subtract(x.bbox_xyxy, y.bbox_xyxy)).max() < 0.5
            assert abs(x.score - y.score) < 1e-3
        n += len(a)
    assert n >= len(FRAMES)  # the comparison saw detections, not only empty lists


def test_the_onnx_head_runs_any_input_shape(pair):
    _, ort_det = pair
    tf, heat, size, off = ort_det.raw(np.full((300, 170, 3), 90, np.uint8))  # tall crop
    assert heat.shape == (len(ort_det.classes), tf.input_h // 8, tf.input_w // 8)
    assert size.shape == off.shape == (2, tf.input_h // 8, tf.input_w // 8)


def test_a_cache_hit_in_a_fresh_process_imports_no_torch(pair, cache):
    code = (
        "import sys; from visgrasp.config import DetectorConfig; "
        "from visgrasp.detect.learned import LearnedFpvDetector as L; import numpy as np; "
        "d = L(DetectorConfig(learned_backend='onnxruntime')); "
        "d.detect(np.zeros((240, 320, 3), np.uint8)); "
        "print(d.backend, 'torch' in sys.modules)"
    )
    out = fresh_python(code, **{C.ENV_CACHE: str(cache)})
    assert out.stdout.strip() == "onnxruntime False"


def test_a_damaged_entry_is_exported_again(tmp_path, monkeypatch):
    monkeypatch.setenv(C.ENV_CACHE, str(tmp_path))
    first = LearnedFpvDetector(DetectorConfig())
    assert first.backend == "onnxruntime"
    first.onnx_path.write_bytes(b"broken")
    again = LearnedFpvDetector(DetectorConfig())
    assert again.backend == "onnxruntime" and again.onnx_path.stat().st_size > 1000


def test_auto_stays_on_torch_when_the_export_fails_and_onnxruntime_raises(tmp_path, monkeypatch):
    monkeypatch.setenv(C.ENV_CACHE, str(tmp_path))

    def broken(*_a, **_k):
        raise DetectionError("export refused")

    monkeypatch.setattr(R, "export", broken)
    det = LearnedFpvDetector(DetectorConfig(learned_threshold=0.5))
    assert det.backend == "torch" and det.session is None
    assert isinstance(det.detect(np.zeros((120, 160, 3), np.uint8)), list)
    with pytest.raises(DetectionError, match="onnxruntime backend unavailable.*export refused"):
        LearnedFpvDetector(DetectorConfig(learned_backend="onnxruntime"))
    assert not list(tmp_path.rglob("*.onnx"))  # nothing half-written left behind


def test_a_backend_name_that_does_not_exist_is_refused():
    with pytest.raises(DetectionError, match="must be one of auto, torch, onnxruntime"):
        R.available("tensorrt")
