"""The user cache of ONNX exports and the ONNX Runtime sessions that run them: the pieces the
material classifier and the learned detector head share (ground floor: stdlib, numpy, errors).

An export is made once per weights file (keyed by its sha256) by the stage that owns the network;
this module only knows where entries live, how they are written safely and how they are run.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .errors import WeightsFileError, require
from .weights import sha256_of

ENV_CACHE = "VISGRASP_CACHE_DIR"
"""Environment variable naming the folder of cached exports (default: ~/.cache/visgrasp)."""

MAX_CACHED = 8  # exports kept per folder; the least recently used beyond this are removed
# One intra-op thread: measured faster than two for these networks on 2 shared cores, and it
# leaves a core to the marker / detector work beside it (docs/benchmarks.md, pipeline-latency).
DEFAULT_THREADS = 1


def cache_dir(sub: str = "") -> Path:
    """Where exports are kept: $VISGRASP_CACHE_DIR, else $XDG_CACHE_HOME/visgrasp, else
    ~/.cache/visgrasp (plus `sub`, a folder per kind of network, when given)."""
    if os.environ.get(ENV_CACHE):
        root = Path(os.environ[ENV_CACHE])
    else:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        root = Path(base) / "visgrasp"
    return root / sub if sub else root


file_sha256 = sha256_of
"""Hex sha256 of a file (`visgrasp.weights.sha256_of`): what the entries key exports by."""


@contextmanager
def staged_onnx(folder: Path, key: str) -> Iterator[str]:
    """A temporary file in `folder` for the export of `key`. When the block ends without an error
    it becomes `folder/key.onnx` in one step (readable like any file of the user's cache);
    otherwise it is removed and the error goes on. A reader sees no file or the whole one."""
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{key}.", suffix=".onnx", dir=folder)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o644)  # mkstemp makes it private; the cache is an ordinary user folder
        os.replace(tmp, folder / f"{key}.onnx")
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def torch_export(
    torch: Any,
    module: Any,
    example: Any,
    path: str,
    opset: int,
    input_names: list[str],
    output_names: list[str],
    dynamic_axes: dict | None = None,
) -> None:
    """`torch.onnx.export` of `module` on `example` to `path` with the TorchScript exporter (no
    grad; its deprecation notes silenced). `torch` is the caller's module: this floor never
    imports it."""
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            example,
            path,
            dynamo=False,
            opset_version=opset,
            input_names=input_names,
            output_names=output_names,
            dynamic_axes=dynamic_axes,
        )


def finish_entry(folder: Path, key: str, info: dict, torch_version: str) -> Path:
    """Complete the entry of `folder/key.onnx`: its JSON is `info` plus the file's sha256 and size
    and the torch that exported it, written last (its presence marks the entry complete); then
    the least recently used entries beyond MAX_CACHED go. Returns the ONNX path."""
    onnx_path = folder / f"{key}.onnx"
    data = {
        **info,
        "onnx_sha256": file_sha256(onnx_path),
        "onnx_bytes": onnx_path.stat().st_size,
        "torch": torch_version,
    }
    write_json_atomic(folder / f"{key}.json", data)
    evict(folder)
    return onnx_path


def write_json_atomic(path: Path, data: dict) -> None:
    """Write `data` to `path` so that a reader sees the old file or the whole new one."""
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.json")
    tmp.write_text(json.dumps(data, indent=1), encoding="utf-8")
    os.replace(tmp, path)


def evict(folder: Path, keep: int = MAX_CACHED) -> None:
    """Remove all but the `keep` most recently used entries (`key.json` + `key.onnx`)."""
    entries = sorted(folder.glob("*.json"), key=lambda p: p.stat().st_mtime, reverse=True)
    for old in entries[keep:]:
        old.with_suffix(".onnx").unlink(missing_ok=True)
        old.unlink(missing_ok=True)


def read_entry(folder: Path, key: str) -> tuple[Path, dict] | None:
    """The ONNX file and JSON info of a complete, intact entry `key`, or None (missing, partly
    written, or its ONNX file no longer matches the sha256 recorded beside it)."""
    onnx_path, meta_path = folder / f"{key}.onnx", folder / f"{key}.json"
    try:
        info = json.loads(meta_path.read_text(encoding="utf-8"))
        if (
            onnx_path.stat().st_size != info["onnx_bytes"]
            or file_sha256(onnx_path) != info["onnx_sha256"]
        ):
            return None
        os.utime(meta_path)  # recently used: kept by evict
        return onnx_path, info
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def ort(purpose: str = "an ONNX Runtime backend"):
    """The onnxruntime module (extra ``onnx``), with its graph-optimiser chatter silenced."""
    mod = require("onnxruntime", "onnx", purpose)
    mod.set_default_logger_severity(3)
    return mod


def session(onnx_path: str | Path, threads: int | None = None, purpose: str = ""):
    """An ONNX Runtime CPU session with `threads` intra-op threads that sleep while they wait
    (spinning threads steal the core a control loop or the detector needs)."""
    rt = ort(purpose or "an ONNX Runtime backend")
    so = rt.SessionOptions()
    so.intra_op_num_threads = int(threads or DEFAULT_THREADS)
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.add_session_config_entry("session.inter_op.allow_spinning", "0")
    try:
        return rt.InferenceSession(str(onnx_path), so, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types for unreadable models
        raise WeightsFileError(
            f"ONNX Runtime cannot load {onnx_path}: {type(exc).__name__}: {exc}"
        ) from None
