"""One exception hierarchy for visgrasp.

Every error a user can cause or meet carries a message that names the problem; the CLI prints
that message on one line and exits non-zero. Nothing here imports the rest of visgrasp.
"""

from __future__ import annotations


class VisgraspError(Exception):
    """Base of every error visgrasp raises on purpose."""

    exit_code: int = 2


class ConfigError(VisgraspError):
    """A configuration value or file is missing, malformed or out of range."""


class InputError(VisgraspError):
    """An input (image, IMU reading, file) cannot be used as given."""


class ImageError(InputError):
    """The image is unreadable, empty, too small or of an unsupported type."""


class ImuError(InputError):
    """The IMU reading holds NaN/inf or out-of-range values."""


class CalibrationError(InputError):
    """A camera calibration file is missing, malformed or inconsistent with the image."""


class DetectionError(VisgraspError):
    """The detector could not run (model missing, backend failure)."""


class MarkerError(VisgraspError):
    """The glove's ArUco marker is missing, ambiguous or its pose is unreliable."""


class NoMarkerError(MarkerError):
    """No ArUco marker of the configured dictionary/id is visible."""


class MultipleMarkersError(MarkerError):
    """Several candidate markers are visible and none is configured to disambiguate."""


class NoTargetError(VisgraspError):
    """The marker was found but no graspable object is near it."""


class SizingError(VisgraspError):
    """The target's size cannot be measured (degenerate geometry, box outside the image)."""


class WeightError(VisgraspError):
    """The weight model has no rule or no valid input for the target."""


class PlanningError(VisgraspError):
    """No safe force plan can be made from the inputs."""


class MaterialError(VisgraspError):
    """The material classifier could not run or its checkpoint is unusable."""


class WeightsFileError(VisgraspError):
    """A model weight file is missing, corrupt, or does not match its recorded sha256/shape."""


class MissingDependencyError(VisgraspError):
    """An optional dependency is not installed; the message names the pip extra."""

    def __init__(self, package: str, extra: str, purpose: str = "") -> None:
        why = f" (needed for {purpose})" if purpose else ""
        super().__init__(
            f"optional dependency '{package}' is not installed{why}; "
            f"install it with: pip install 'visgrasp[{extra}]'"
        )
        self.package = package
        self.extra = extra


class DatasetError(VisgraspError):
    """An FPV dataset folder or its annotations file is malformed; the message names file and field."""


class HardwareError(VisgraspError):
    """A hardware backend failed; the backend is in its safe state when this is raised."""


def read_toml(path, what: str) -> dict:
    """The table in the TOML file at ``path``; a missing file or one that does not parse raises
    ConfigError naming ``what`` (e.g. "glove") and the path."""
    import tomllib
    from pathlib import Path

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{what} file not found: {p}")
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot parse {what} file {p}: {exc}") from None


def require(package: str, extra: str, purpose: str = ""):
    """Import an optional dependency or raise MissingDependencyError naming the extra.

    >>> require("math", "none").sqrt(4.0)
    2.0
    """
    import importlib

    try:
        return importlib.import_module(package)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError(package, extra, purpose) from exc


def _field_path(loc) -> str:
    """``('images', 3, 'imu', 'roll_deg')`` -> ``images[3].imu.roll_deg``; pydantic's own
    schema steps (``function-after[...]``, ``tuple[float, ...]``) are dropped."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
            continue
        part = str(part)
        if "[" in part or part in ("function-after", "function-before", "function-wrap", "union"):
            continue
        out += ("." if out else "") + part
    return out or "(root)"


def _shown(value) -> str:
    """A short, escaped rendering of an offending scalar (never a 400-digit number in full)."""
    if isinstance(value, bool) or value is None:
        return repr(value)
    if isinstance(value, int):
        if abs(value) < 10**40:
            return repr(value)
        return f"an integer of about {int(value.bit_length() * 0.30103) + 1} digits"
    if isinstance(value, (float, str)):
        s = repr(value)
        return s if len(s) <= 60 else s[:57] + "..."
    return ""


_WORDING = "{origin}: field '{field}': {msg}{got}"


def from_validation(
    exc, origin: str, cls: type[VisgraspError] | None = None, *, wording: str = _WORDING
) -> VisgraspError:
    """One line naming ``origin`` and the first offending field of a pydantic ValidationError.

    The caller raises it ``from None``: ``raise from_validation(exc, "config x.toml", ConfigError) from None``.
    Works on anything with pydantic's ``errors()`` method, so this module needs no pydantic import.
    ``wording`` may rearrange the parts (``{origin}``, ``{field}``, ``{msg}``, ``{got}``: empty or
    `` (got X)``) for a message whose wording callers rely on.

    >>> class Fake:
    ...     def errors(self):
    ...         return [{"loc": ("camera", "cx"), "msg": "Input should be a finite number", "input": float("nan")}]
    >>> str(from_validation(Fake(), "cfg.toml", ConfigError))
    "cfg.toml: field 'camera.cx': Input should be a finite number (got nan)"
    """
    cls = cls or InputError
    errors = exc.errors()
    if not errors:
        return cls(f"{origin}: invalid value")
    first = errors[0]
    got = _shown(first.get("input")) if "input" in first else ""
    if got and first.get("type") in ("missing", "extra_forbidden"):
        got = ""
    suffix = f" (got {got})" if got else ""
    field = _field_path(first.get("loc", ()))
    msg = first.get("msg", "invalid value")
    return cls(wording.format(origin=origin, field=field, msg=msg, got=suffix))
