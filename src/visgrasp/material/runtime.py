"""ONNX Runtime backend of the material classifier: the checkpoint's network exported once to ONNX
into a user cache folder (keyed by the checkpoint's sha256), then run without torch.

Why: importing torch and building the network is most of a cold `visgrasp run` (1.5-2.5 s here),
and ONNX Runtime runs EfficientNet-Lite0 several times faster than torch on 2 cores
(docs/benchmarks.md, pipeline-latency). The export needs torch, once per checkpoint; every later
process loads the cached file. Nothing is downloaded. The torch network is still built, lazily,
for what only it does (CAM / Grad-CAM maps, training).
"""

from __future__ import annotations

import hashlib
import logging
import threading
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .. import onnx_cache as C
from ..config import MaterialConfig
from ..errors import MaterialError, MissingDependencyError, WeightsFileError
from .checkpoint import CheckpointMeta
from .classifier import BACKEND_LOADERS, MaterialClassifier

log = logging.getLogger(__name__)

BACKENDS = ("auto", "torch", "onnxruntime", "opencv")
"""``auto``: ONNX Runtime when it is installed (extra ``onnx``) and the export works, else torch;
``opencv``: the same ONNX export through cv2.dnn (nothing to import beyond OpenCV)."""

ENV_CACHE = C.ENV_CACHE

EXPORT_VERSION = 1  # bump when the export (opset, names, validation) changes: old entries then miss
OPSET = 17
MAX_CACHED = C.MAX_CACHED
# An export is used only if ONNX Runtime reproduces torch's calibrated probabilities this closely
# on a few inputs (measured: ~1e-6); otherwise the classifier stays on torch.
MAX_PROB_DIFF = 1e-4
DEFAULT_THREADS = C.DEFAULT_THREADS
AUTO_BACKEND = "onnxruntime"  # what "auto" runs (docs/benchmarks.md, pipeline-latency)

_export_lock = threading.Lock()


cache_dir = C.cache_dir
_file_sha256 = C.file_sha256


def cache_key(checkpoint: str | Path) -> str:
    """Key of a checkpoint's export: its file content, the ImageNet bases an overlay checkpoint
    is completed from (their registered sha256), and the export version."""
    from .. import weights as W

    h = hashlib.sha256(f"visgrasp-material-onnx/{EXPORT_VERSION}/opset{OPSET}".encode())
    h.update(_file_sha256(Path(checkpoint)).encode())
    for rec in (W.EFFICIENTNET_LITE0_IMAGENET, W.MOBILENETV2_IMAGENET):
        h.update(rec.sha256.encode())
    return h.hexdigest()[:32]


def _ort():
    return C.ort("the ONNX Runtime material backend")


def session(onnx_path: str | Path, threads: int | None = None):
    """An ONNX Runtime CPU session (1 thread by default, no spinning: onnx_cache.session)."""
    return C.session(onnx_path, threads, "the ONNX Runtime material backend")


class OpenCvSession:
    """cv2.dnn on an ONNX file, behind ONNX Runtime's `run(outputs, feeds)` call. Not re-entrant:
    the pipeline calls its classifier under its lock."""

    def __init__(self, onnx_path: str | Path):
        import cv2

        try:
            self.net = cv2.dnn.readNetFromONNX(str(onnx_path))
        except cv2.error as exc:
            raise WeightsFileError(f"cv2.dnn cannot load {onnx_path}: {exc}") from None

    def run(self, _outputs, feeds: dict) -> list[np.ndarray]:
        self.net.setInput(feeds["input"])
        return [self.net.forward()]


def make_session(backend: str, onnx_path: str | Path, threads: int | None = None):
    """The runner of `backend` ("onnxruntime" or "opencv") on an exported file."""
    return OpenCvSession(onnx_path) if backend == "opencv" else session(onnx_path, threads)


def _probe_inputs(size: int) -> np.ndarray:
    """Inputs the export is validated on: noise and a smooth image, normalised like real crops."""
    rng = np.random.default_rng(0)
    noise = rng.uniform(-1.0, 1.0, (1, 3, size, size))
    ramp = np.linspace(-1.0, 1.0, size)
    smooth = np.stack(
        [np.add.outer(ramp, ramp) / 2, np.outer(ramp, ramp), -np.add.outer(ramp, ramp) / 2]
    )
    return np.concatenate([noise, smooth[None]]).astype(np.float32)


def _softmax(z: np.ndarray) -> np.ndarray:
    e = np.exp(z - z.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def export(
    clf: MaterialClassifier,
    out_dir: Path,
    key: str,
    threads: int | None = None,
    backend: str = "onnxruntime",
) -> Path:
    """Export a torch classifier's network to `out_dir/key.onnx` (+ `key.json` with its meta),
    check that ONNX Runtime gives torch's probabilities, and return the ONNX path."""
    torch = clf.torch
    size = clf.input_size
    with C.staged_onnx(out_dir, key) as tmp:
        C.torch_export(
            torch,
            clf.net.eval(),
            torch.zeros(1, 3, size, size),
            tmp,
            OPSET,
            ["input"],
            ["logits"],
            {"input": {0: "batch"}, "logits": {0: "batch"}},
        )
        x = _probe_inputs(size)
        with torch.inference_mode():
            ref = clf.net(torch.from_numpy(x)).numpy().astype(np.float64)
        got = make_session(backend, tmp, threads).run(None, {"input": x})[0].astype(np.float64)
        diff = float(
            np.abs(_softmax(ref / clf.temperature) - _softmax(got / clf.temperature)).max()
        )
        if not diff <= MAX_PROB_DIFF:
            raise MaterialError(f"the ONNX export differs from torch by {diff:.2g} in probability")
    info = {"meta": asdict(clf.meta), "source": clf.source, "max_prob_diff": diff}
    return C.finish_entry(out_dir, key, info, torch.__version__)


def _cached(folder: Path, key: str) -> tuple[Path, CheckpointMeta] | None:
    """The complete, intact cache entry of `key` (its ONNX file and checkpoint meta), or None."""
    import dataclasses

    entry = C.read_entry(folder, key)
    if entry is None:
        if (folder / f"{key}.json").is_file():
            log.warning("cached material export %s is damaged; exporting again", folder / key)
        return None
    onnx_path, info = entry
    try:
        names = {f.name for f in dataclasses.fields(CheckpointMeta)}
        meta = CheckpointMeta(**{k: v for k, v in info["meta"].items() if k in names})
    except (KeyError, TypeError, AttributeError):
        return None
    return onnx_path, meta


class OnnxMaterialClassifier(MaterialClassifier):
    """A MaterialClassifier whose forward passes run on an ONNX export, in ONNX Runtime or cv2.dnn
    (same crops, same probabilities within 1e-4 of torch). CAM / Grad-CAM maps build the torch
    network on first use."""

    def __init__(
        self,
        sess,
        meta: CheckpointMeta,
        config: MaterialConfig | None = None,
        crf=None,
        source: str = "",
        checkpoint: str | Path | None = None,
        onnx_path: Path | None = None,
        backend: str = "onnxruntime",
    ):
        from .crf import CrfParams

        # no super().__init__: it imports torch, which this backend exists to avoid
        self.session = sess
        self.backend = backend
        self.meta = meta
        self.config = config or MaterialConfig(classes=list(meta.classes))
        self.crf = crf or CrfParams()
        self.source = source
        self.checkpoint = checkpoint
        self.onnx_path = onnx_path
        self.classes = list(meta.classes)
        self.input_size = int(meta.input_size)
        self.temperature = float(meta.temperature)
        self._mean_np = np.asarray(meta.mean, np.float32)[:, None, None]
        self._std_np = np.asarray(meta.std, np.float32)[:, None, None]
        self._twin: MaterialClassifier | None = None
        self._twin_lock = threading.Lock()

    # --------------------------------------------------------------- torch, on demand
    def _torch_twin(self) -> MaterialClassifier:
        with self._twin_lock:
            if self._twin is None:
                if self.checkpoint is None:
                    raise MaterialError(
                        "this ONNX material classifier has no checkpoint to build torch maps from"
                    )
                self._twin = MaterialClassifier.from_checkpoint(
                    self.checkpoint, self.config, self.crf, backend="torch"
                )
            return self._twin

    @property
    def torch(self):
        return self._torch_twin().torch

    @property
    def net(self):
        return self._torch_twin().net

    @property
    def _mean(self):
        return self._torch_twin()._mean

    @property
    def _std(self):
        return self._torch_twin()._std

    # --------------------------------------------------------------- inference
    def preprocess_np(self, crop_bgr: np.ndarray) -> np.ndarray:
        """BGR uint8 crop -> normalised (1, 3, S, S) float32 array (torch's preprocess in numpy)."""
        import cv2

        s = self.input_size
        interp = cv2.INTER_AREA if min(crop_bgr.shape[:2]) > s else cv2.INTER_LINEAR
        rgb = cv2.cvtColor(cv2.resize(crop_bgr, (s, s), interpolation=interp), cv2.COLOR_BGR2RGB)
        x = rgb.transpose(2, 0, 1).astype(np.float32) / np.float32(255.0)
        return ((x - self._mean_np) / self._std_np)[None]

    def _run(self, x: np.ndarray) -> np.ndarray:
        try:
            return self.session.run(None, {"input": x})[0].astype(np.float64)
        except Exception as exc:  # an ONNX Runtime failure is a classifier failure, not a crash
            raise MaterialError(
                f"{self.backend} material forward failed: {type(exc).__name__}: {exc}"
            ) from None

    def logits(self, crop_bgr: np.ndarray) -> np.ndarray:
        return self._run(self.preprocess_np(crop_bgr))[0]

    def batch_probabilities(self, crops_bgr: list[np.ndarray]) -> np.ndarray:
        """Temperature-calibrated probabilities (N, K) of several crops in ONE forward pass."""
        from ..errors import InputError

        if not crops_bgr:
            raise InputError("batch_probabilities needs at least one crop")
        z = self._run(np.concatenate([self.preprocess_np(c) for c in crops_bgr])) / self.temperature
        return _softmax(z)


def load(
    path: str | Path,
    config: MaterialConfig | None = None,
    crf=None,
    backend: str = "auto",
    threads: int | None = None,
) -> MaterialClassifier | None:
    """The classifier of checkpoint `path` on an ONNX export, exported first if the cache misses.

    ``backend="auto"`` runs AUTO_BACKEND, or returns None (the caller uses torch) when it is not
    installed, or returns the torch classifier when the export cannot be made or checked;
    ``"onnxruntime"`` and ``"opencv"`` raise instead.
    """
    if backend not in BACKENDS or backend == "torch":
        raise MaterialError(
            f"material backend must be one of {', '.join(BACKENDS)}, got '{backend}'"
        )
    strict = backend != "auto"
    run_on = AUTO_BACKEND if backend == "auto" else backend
    path = Path(path)
    if not path.is_file():
        return None  # the torch loader names the missing file
    if run_on == "onnxruntime":
        try:
            _ort()
        except MissingDependencyError:
            if strict:
                raise
            log.debug("onnxruntime not installed: the material classifier runs on torch")
            return None
    folder, key = cache_dir(), cache_key(path)
    hit = _cached(folder, key)
    if hit is None:
        with _export_lock:  # two pipelines in one process export once
            hit = _cached(folder, key)
            if hit is None:
                # the checkpoint's own errors (corrupt, wrong classes) are the user's: raised as is
                torch_clf = MaterialClassifier.from_checkpoint(path, config, crf, backend="torch")
                log.info("exporting material classifier %s to ONNX (once) in %s", path, folder)
                try:
                    export(torch_clf, folder, key, threads, run_on)
                    hit = _cached(folder, key)
                    if hit is None:
                        raise MaterialError(f"the ONNX export in {folder} cannot be read back")
                except Exception as exc:  # noqa: BLE001 - any failed export leaves torch working
                    if strict:
                        raise MaterialError(
                            f"{run_on} backend unavailable for {path}: {exc}"
                        ) from None
                    log.warning(
                        "material classifier stays on torch (%s: %s)", type(exc).__name__, exc
                    )
                    return torch_clf
    onnx_path, meta = hit
    if config is not None and list(config.classes) != meta.classes:
        raise MaterialError(
            f"material checkpoint {path} was trained for classes {meta.classes}, but the "
            f"configuration asks for {list(config.classes)}; retrain, or set material.classes to "
            "match"
        )
    try:
        sess = make_session(run_on, onnx_path, threads)
    except WeightsFileError as exc:
        if strict:
            raise
        log.warning("material classifier stays on torch: %s", exc)
        return None
    clf = OnnxMaterialClassifier(
        sess,
        meta,
        config,
        crf,
        source=str(path),
        checkpoint=path,
        onnx_path=onnx_path,
        backend=run_on,
    )
    blank = np.zeros((clf.input_size, clf.input_size, 3), np.uint8)
    clf.batch_probabilities([blank])  # the runtime's first-run set-up, here rather than on a frame
    return clf


BACKEND_LOADERS.append(load)  # MaterialClassifier.from_checkpoint's non-torch backends
