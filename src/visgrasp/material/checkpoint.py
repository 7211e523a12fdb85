"""Material checkpoints: a dict of tensors + metadata, read with torch.load(weights_only=True).
Loading checks a content sha256 and refuses mismatched classes or shapes with a clear message."""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import MaterialError, WeightsFileError, require

FORMAT = "visgrasp-material-checkpoint"
VERSION = 1
REQUIRED = (
    "format",
    "version",
    "backbone",
    "classes",
    "input_size",
    "mean",
    "std",
    "temperature",
    "state_dict",
    "tensors_sha256",
)


@dataclass
class CheckpointMeta:
    """Everything a checkpoint carries besides its tensors (torchvision's weights-record idea)."""

    backbone: str
    classes: list[str]
    input_size: int
    mean: list[float]
    std: list[float]
    temperature: float = 1.0
    base: str = ""  # name of a weights.KNOWN record the state dict overlays ("" = self-contained)
    base_sha256: str = ""
    trained_stages: int = -1  # how many trailing backbone stages were trained (-1: all)
    data: str = ""  # description of the training data
    command: str = ""
    metrics: dict = field(default_factory=dict)
    created_utc: str = ""


def tensors_sha256(state: dict) -> str:
    """sha256 over the sorted keys, dtypes, shapes and raw bytes of a state dict."""
    torch = require("torch", "material")
    h = hashlib.sha256()
    for k in sorted(state):
        t = state[k].detach().cpu().contiguous()
        h.update(k.encode())
        h.update(str(t.dtype).encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def save(path: str | Path, state: dict, meta: CheckpointMeta, half: bool = False) -> str:
    """Write a checkpoint; floating tensors stored as float16 when ``half``. Returns the file sha256."""
    torch = require("torch", "material")
    from ..weights import sha256_of

    out_state = {}
    for k, v in state.items():
        v = v.detach().cpu().clone()
        if half and v.is_floating_point():
            v = v.half()
        out_state[k] = v
    obj = {
        "format": FORMAT,
        "version": VERSION,
        "backbone": meta.backbone,
        "classes": list(meta.classes),
        "input_size": int(meta.input_size),
        "mean": [float(x) for x in meta.mean],
        "std": [float(x) for x in meta.std],
        "temperature": float(meta.temperature),
        "base": meta.base,
        "base_sha256": meta.base_sha256,
        "trained_stages": int(meta.trained_stages),
        "data": meta.data,
        "command": meta.command,
        "metrics_json": json.dumps(meta.metrics),
        "created_utc": meta.created_utc or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "state_dict": out_state,
        "tensors_sha256": tensors_sha256(out_state),
    }
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    torch.save(obj, p)
    return sha256_of(p)


def load(
    path: str | Path, expected_classes: list[str] | None = None
) -> tuple[dict, CheckpointMeta]:
    """Read and validate a checkpoint -> (state dict, meta). Raises WeightsFileError/MaterialError."""
    torch = require("torch", "material")
    p = Path(path)
    if not p.is_file():
        raise WeightsFileError(f"material checkpoint not found: {p}")
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:
        first = (str(exc).splitlines() or [""])[0][:200]
        raise WeightsFileError(
            f"cannot read material checkpoint {p} ({type(exc).__name__}: {first}); "
            "the file is corrupt, truncated or not a visgrasp checkpoint"
        ) from None
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise WeightsFileError(f"{p} is not a visgrasp material checkpoint (no format '{FORMAT}')")
    missing = [k for k in REQUIRED if k not in obj]
    if missing:
        raise WeightsFileError(f"material checkpoint {p} lacks the fields {missing}")
    if int(obj["version"]) > VERSION:
        raise WeightsFileError(
            f"{p} has checkpoint version {obj['version']}; this visgrasp reads <= {VERSION}"
        )
    state = obj["state_dict"]
    if not isinstance(state, dict) or not all(hasattr(v, "shape") for v in state.values()):
        raise WeightsFileError(f"material checkpoint {p}: 'state_dict' is not a dict of tensors")
    got = tensors_sha256(state)
    if got != obj["tensors_sha256"]:
        raise WeightsFileError(
            f"material checkpoint {p}: tensor content sha256 {got[:16]}... does not match the recorded "
            f"{str(obj['tensors_sha256'])[:16]}...; the file was modified or corrupted"
        )
    meta = CheckpointMeta(
        backbone=str(obj["backbone"]),
        classes=[str(c) for c in obj["classes"]],
        input_size=int(obj["input_size"]),
        mean=[float(x) for x in obj["mean"]],
        std=[float(x) for x in obj["std"]],
        temperature=float(obj["temperature"]),
        base=str(obj.get("base", "")),
        base_sha256=str(obj.get("base_sha256", "")),
        trained_stages=int(obj.get("trained_stages", -1)),
        data=str(obj.get("data", "")),
        command=str(obj.get("command", "")),
        metrics=json.loads(obj.get("metrics_json", "{}") or "{}"),
        created_utc=str(obj.get("created_utc", "")),
    )
    if len(meta.mean) != 3 or len(meta.std) != 3 or min(meta.std) <= 0:
        raise WeightsFileError(
            f"material checkpoint {p}: bad normalisation mean={meta.mean} std={meta.std}"
        )
    if not meta.temperature > 0:
        raise WeightsFileError(
            f"material checkpoint {p}: temperature must be > 0, got {meta.temperature}"
        )
    if len(set(meta.classes)) != len(meta.classes) or len(meta.classes) < 2:
        raise WeightsFileError(
            f"material checkpoint {p}: classes must be >= 2 distinct names, got {meta.classes}"
        )
    if expected_classes is not None and list(expected_classes) != meta.classes:
        raise MaterialError(
            f"material checkpoint {p} was trained for classes {meta.classes}, but the configuration "
            f"asks for {list(expected_classes)}; retrain, or set material.classes to match"
        )
    return state, meta
