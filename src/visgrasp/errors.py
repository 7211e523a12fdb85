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
