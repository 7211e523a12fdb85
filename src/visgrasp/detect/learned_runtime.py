"""ONNX Runtime backend of the learned FPV detector: trunk + head exported once as one graph
(image -> heat probabilities, log size, offset; any H and W) into the user cache, run without torch.

Why: on the default detector a cold `visgrasp run` otherwise imports torch for this head alone.
The entry's JSON carries the head's meta (classes, input size, Platt a/b, width), so a cache hit
needs no torch at all; the export itself needs torch, once per head and trunk file.
"""

from __future__ import annotations

import hashlib
import logging
import threading
from pathlib import Path
from typing import Any

import numpy as np

from .. import onnx_cache as C
from ..errors import DetectionError, MissingDependencyError, require

log = logging.getLogger(__name__)

BACKENDS = ("auto", "torch", "onnxruntime")
EXPORT_VERSION = 1  # bump when the graph, its names or the validation change: old entries then miss
OPSET = 17
SUBDIR = "detector"  # beside the material exports, evicted separately
# The export is used only if ORT reproduces torch this closely on the probe inputs (all three
# outputs, heat after its sigmoid); measured ~1e-6.
MAX_DIFF = 1e-4
PURPOSE = "the ONNX Runtime backend of the learned FPV detector"
OUTPUTS = ("heat", "size_log", "offset")
META_KEYS = ("classes", "input_long_px", "platt_a", "platt_b", "width")

_export_lock = threading.Lock()


def cache_key(head_path: Path, backbone_sha256: str) -> str:
    """Key of an export: the head file's content, the trunk weights' sha256, the export version."""
    h = hashlib.sha256(f"visgrasp-detector-onnx/{EXPORT_VERSION}/opset{OPSET}".encode())
    h.update(C.file_sha256(head_path).encode())
    h.update(backbone_sha256.encode())
    return h.hexdigest()[:32]


def cached(key: str) -> tuple[Path, dict] | None:
    """The ONNX file and head meta of a complete cache entry, or None."""
    entry = C.read_entry(C.cache_dir(SUBDIR), key)
    if entry is None:
        return None
    onnx_path, info = entry
    meta = info.get("meta")
    if not isinstance(meta, dict) or any(k not in meta for k in META_KEYS):
        return None
    return onnx_path, meta


def probe_inputs() -> list[np.ndarray]:
    """Inputs the export is checked on: noise at two shapes (both orientations, so the dynamic
    H and W are exercised) and a smooth ramp, all in the trunk's [-1, 1] range."""
    rng = np.random.default_rng(0)
    noise = rng.uniform(-1.0, 1.0, (1, 3, 96, 160)).astype(np.float32)
    ramp = np.linspace(-1.0, 1.0, 128, dtype=np.float32)
    smooth = np.stack(
        [np.add.outer(ramp[:64], ramp) / 2, np.outer(ramp[:64], ramp), -noise[0, 0, :64, :128]]
    )
    return [
        noise,
        smooth[None].astype(np.float32),
        np.ascontiguousarray(noise.transpose(0, 1, 3, 2)),
    ]


def export(trunk, head, meta: dict, key: str) -> Path:
    """Export torch `trunk` + `head` as one graph to the cache, check it against torch, and write
    the entry (ONNX file, then the JSON whose presence marks it complete). Returns the ONNX path."""
    torch = require("torch", "material", PURPOSE)
    folder = C.cache_dir(SUBDIR)

    module_base: Any = torch.nn.Module  # torch is imported at run time (no stubs to check)

    class Whole(module_base):
        def __init__(self):
            super().__init__()
            self.trunk, self.head = trunk, head

        def forward(self, x):
            heat, size, off = self.head(*self.trunk(x))
            return torch.sigmoid(heat), size, off

    net = Whole().eval()
    dyn = {0: "batch", 2: "h", 3: "w"}
    with C.staged_onnx(folder, key) as tmp:
        C.torch_export(
            torch,
            net,
            torch.zeros(1, 3, 224, 384),
            tmp,
            OPSET,
            ["image"],
            list(OUTPUTS),
            {"image": dyn, **{n: dyn for n in OUTPUTS}},
        )
        sess = C.session(tmp, purpose=PURPOSE)
        diff = 0.0
        for x in probe_inputs():
            with torch.inference_mode():
                ref = [t.numpy() for t in net(torch.from_numpy(x))]
            got = sess.run(None, {"image": x})
            for r, g in zip(ref, got, strict=True):
                if r.shape != g.shape:
                    raise DetectionError(f"the ONNX export gives shape {g.shape}, torch {r.shape}")
                diff = max(diff, float(np.abs(r.astype(np.float64) - g).max()))
        if not diff <= MAX_DIFF:
            raise DetectionError(
                f"the ONNX export of the detector differs from torch by {diff:.2g}"
            )
    info = {"meta": {k: meta[k] for k in META_KEYS}, "max_diff": diff}
    return C.finish_entry(folder, key, info, torch.__version__)


def available(backend: str) -> bool:
    """Whether ONNX Runtime can be used: raises for "onnxruntime" when it is missing, False for
    "auto", and DetectionError for a backend name that is not one of BACKENDS."""
    if backend not in BACKENDS:
        raise DetectionError(
            f"learned detector backend must be one of {', '.join(BACKENDS)}, got '{backend}'"
        )
    if backend == "torch":
        return False
    try:
        C.ort(PURPOSE)
    except MissingDependencyError:
        if backend == "onnxruntime":
            raise
        log.debug("onnxruntime not installed: the learned detector runs on torch")
        return False
    return True


def export_locked(trunk, head, meta: dict, key: str) -> Path:
    """`export` once per process even when two pipelines build the detector at the same time."""
    with _export_lock:
        hit = cached(key)
        if hit is not None:
            return hit[0]
        log.info("exporting the learned detector to ONNX (once) in %s", C.cache_dir(SUBDIR))
        return export(trunk, head, meta, key)
