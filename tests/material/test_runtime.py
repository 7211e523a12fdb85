"""The ONNX backends of the material classifier (ONNX Runtime, cv2.dnn): same answers as torch, a
cache that is used, checked and repaired, and a cold load that imports no torch."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import fresh_python

torch = pytest.importorskip("torch")
pytest.importorskip("onnxruntime")

from visgrasp.config import MaterialConfig  # noqa: E402
from visgrasp.errors import MaterialError  # noqa: E402
from visgrasp.material import runtime as R  # noqa: E402
from visgrasp.material.classifier import MaterialClassifier  # noqa: E402
from visgrasp.records import Detection  # noqa: E402

CLASSES = ["ceramic", "glass", "metal", "plastic", "wood"]


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv(R.ENV_CACHE, str(d))
    return d


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A self-contained checkpoint of the small CNN backbone with seeded random weights."""
    from visgrasp.material import backbones as B
    from visgrasp.material.checkpoint import CheckpointMeta, save

    torch.manual_seed(3)
    net = B.build("tiny", len(CLASSES), 64)
    with torch.no_grad():  # non-trivial batch-norm statistics, so that folding them is tested too
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 2.0)
    meta = CheckpointMeta(
        backbone="tiny",
        classes=CLASSES,
        input_size=64,
        mean=[0.5] * 3,
        std=[0.5] * 3,
        temperature=1.7,
    )
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save(path, net.state_dict(), meta)
    return path


def _crops(n=4, seed=0):
    rng = np.random.default_rng(seed)
    out = [rng.integers(0, 255, (90 + 20 * k, 120, 3), dtype=np.uint8) for k in range(n)]
    out.append(np.full((100, 100, 3), (30, 120, 200), np.uint8))  # flat colour
    return out


@pytest.mark.parametrize("backend", ["onnxruntime", "opencv"])
def test_onnx_backends_give_torch_probabilities(tiny_checkpoint, cache, backend):
    ref = MaterialClassifier.from_checkpoint(tiny_checkpoint, backend="torch")
    fast = MaterialClassifier.from_checkpoint(tiny_checkpoint, backend=backend)
    assert ref.backend == "torch" and fast.backend == backend
    crops = _crops()
    for c in crops:
        p, q = ref.probabilities(c), fast.probabilities(c)
        assert np.argmax(p) == np.argmax(q)
        np.testing.assert_allclose(q, p, atol=1e-3)
    np.testing.assert_allclose(
        fast.batch_probabilities(crops), ref.batch_probabilities(crops), atol=1e-3
    )


def test_classify_and_object_fusion_agree_with_torch(tiny_checkpoint, cache):
    img = np.random.default_rng(1).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    target = Detection(category="cup", bbox_xyxy=(60.0, 40.0, 220.0, 200.0), score=0.9)
    cfg = MaterialConfig(classes=CLASSES, fusion="tiles")
    ref = MaterialClassifier.from_checkpoint(tiny_checkpoint, cfg, backend="torch")
    fast = MaterialClassifier.from_checkpoint(tiny_checkpoint, cfg, backend="auto")
    assert fast.backend == "onnxruntime"
    for how in ("classify", "estimate"):
        a, b = getattr(ref, how)(img, target), getattr(fast, how)(img, target)
        assert a.label == b.label
        assert all(abs(a.probabilities[k] - b.probabilities[k]) < 1e-3 for k in CLASSES)


def test_cam_maps_build_the_torch_network_on_demand(tiny_checkpoint, cache):
    fast = MaterialClassifier.from_checkpoint(tiny_checkpoint, backend="onnxruntime")
    ref = MaterialClassifier.from_checkpoint(tiny_checkpoint, backend="torch")
    crop = _crops(1)[0]
    assert fast._twin is None
    np.testing.assert_allclose(fast.cam(crop), ref.cam(crop), atol=1e-4)
    assert fast._twin is not None


def test_second_load_uses_the_cache_and_a_damaged_entry_is_exported_again(
    tiny_checkpoint, cache, monkeypatch
):
    MaterialClassifier.from_checkpoint(tiny_checkpoint, backend="onnxruntime")
    (onnx_file,) = cache.glob("*.onnx")
    exports = []
    real_export = R.export
    monkeypatch.setattr(R, "export", lambda *a, **k: exports.append(1) or real_export(*a, **k))
    MaterialClassifier.from_checkpoint(tiny_checkpoint, backend="onnxruntime")
    assert exports == []  # a hit: nothing exported
    data = bytearray(onnx_file.read_bytes())
    data[len(data) // 2] ^= 0xFF
    onnx_file.write_bytes(bytes(data))
    clf = MaterialClassifier.from_checkpoint(tiny_checkpoint, backend="onnxruntime")
    assert exports == [1] and clf.backend == "onnxruntime"


def test_a_changed_checkpoint_gets_its_own_export(tiny_checkpoint, cache, tmp_path):
    from visgrasp.material.checkpoint import load, save

    state, meta = load(tiny_checkpoint)
    state = {k: (v * 0.5 if k == "fc.weight" else v) for k, v in state.items()}
    other = tmp_path / "other.pt"
    save(other, state, meta)
    a = MaterialClassifier.from_checkpoint(tiny_checkpoint, backend="onnxruntime")
    b = MaterialClassifier.from_checkpoint(other, backend="onnxruntime")
    assert a.onnx_path != b.onnx_path
    crop = _crops(1)[0]
    ref = MaterialClassifier.from_checkpoint(other, backend="torch")
    np.testing.assert_allclose(b.probabilities(crop), ref.probabilities(crop), atol=1e-3)


def test_class_mismatch_is_refused_on_a_cache_hit_too(tiny_checkpoint, cache):
    MaterialClassifier.from_checkpoint(tiny_checkpoint, backend="onnxruntime")
    with pytest.raises(MaterialError, match="trained for classes"):
        MaterialClassifier.from_checkpoint(
            tiny_checkpoint, MaterialConfig(classes=["wood", "metal"]), backend="onnxruntime"
        )


def test_auto_falls_back_to_torch_when_the_export_fails(tiny_checkpoint, cache, monkeypatch):
    def broken(*a, **k):
        raise MaterialError("the ONNX export differs from torch by 0.3 in probability")

    monkeypatch.setattr(R, "export", broken)
    assert MaterialClassifier.from_checkpoint(tiny_checkpoint, backend="auto").backend == "torch"
    with pytest.raises(MaterialError, match="onnxruntime backend unavailable"):
        MaterialClassifier.from_checkpoint(tiny_checkpoint, backend="onnxruntime")


def test_a_runtime_failure_is_a_material_error(tiny_checkpoint, cache):
    fast = MaterialClassifier.from_checkpoint(tiny_checkpoint, backend="onnxruntime")

    class Broken:
        def run(self, *a, **k):
            raise RuntimeError("[ONNXRuntimeError] : 6 : RUNTIME_EXCEPTION")

    fast.session = Broken()
    with pytest.raises(MaterialError, match="onnxruntime material forward failed"):
        fast.probabilities(_crops(1)[0])


def test_an_unwritable_cache_keeps_torch(tiny_checkpoint, tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv(R.ENV_CACHE, str(blocker / "cache"))
    assert MaterialClassifier.from_checkpoint(tiny_checkpoint).backend == "torch"


def test_a_cached_load_imports_no_torch(tiny_checkpoint, cache):
    MaterialClassifier.from_checkpoint(tiny_checkpoint, backend="onnxruntime")  # fills the cache
    code = (
        "import sys; from visgrasp.material.classifier import MaterialClassifier; "
        f"c = MaterialClassifier.from_checkpoint({str(tiny_checkpoint)!r}); "
        "import numpy as np; p = c.probabilities(np.full((80, 80, 3), 90, np.uint8)); "
        "print(c.backend, 'torch' in sys.modules, round(float(p.sum()), 6))"
    )
    out = fresh_python(code, **{R.ENV_CACHE: str(cache)})
    assert out.stdout.split() == ["onnxruntime", "False", "1.0"]


@pytest.mark.slow
def test_shipped_classifier_on_onnx_runtime_matches_torch(cache, fpv_set):
    from visgrasp.errors import VisgraspError

    try:
        ref = MaterialClassifier.default(MaterialConfig(backend="torch"))
    except VisgraspError as exc:
        pytest.skip(f"no shipped material classifier here: {exc}")
    fast = MaterialClassifier.default(MaterialConfig(backend="onnxruntime"))
    for ann in list(fpv_set)[:4]:
        img = fpv_set.load_image(ann)
        det = Detection(category=ann.target.category, bbox_xyxy=ann.target.bbox_xyxy)
        a, b = ref.classify(img, det), fast.classify(img, det)
        assert a.label == b.label
        assert max(abs(a.probabilities[k] - b.probabilities[k]) for k in a.probabilities) < 1e-3
