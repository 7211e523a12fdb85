"""visgrasp: one first-person image and one IMU reading -> a safe initial grasp for an exoskeleton glove.

The public face: `Pipeline`, the records of `visgrasp.records`, and the stage classes. Heavy parts
(detector models, torch) load only when first used.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING

from .errors import VisgraspError
from .records import (
    Detection,
    GraspPlan,
    GraspResult,
    GraspType,
    ImuReading,
    MarkerPose,
    MaterialEstimate,
    ObjectSize,
    TargetSelection,
    WeightEstimate,
)

__version__ = "0.1.0"

_LAZY = {
    "Pipeline": "visgrasp.pipeline",
    "StreamFrame": "visgrasp.stream",
    "StreamOptions": "visgrasp.stream",
    "PipelineConfig": "visgrasp.config",
    "Camera": "visgrasp.camera",
    "SsdMobileNetDetector": "visgrasp.detect.detector",
    "OpenCvDnnDetector": "visgrasp.detect.detector",
    "GivenBoxesDetector": "visgrasp.detect.detector",
    "ArucoSizer": "visgrasp.detect.sizing",
    "WeightModel": "visgrasp.physics.weight",
    "ForcePlanner": "visgrasp.physics.force",
    "MaterialClassifier": "visgrasp.material.classifier",
    "SlipController": "visgrasp.control.controller",
    "MockBackend": "visgrasp.control.mock",
    "SerialBackend": "visgrasp.control.serial_backend",
}

__all__ = [
    "VisgraspError",
    "Detection",
    "GraspPlan",
    "GraspResult",
    "GraspType",
    "ImuReading",
    "MarkerPose",
    "MaterialEstimate",
    "ObjectSize",
    "TargetSelection",
    "WeightEstimate",
    *_LAZY,
]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'visgrasp' has no attribute {name!r}")


if TYPE_CHECKING:  # pragma: no cover
    from .camera import Camera as Camera
    from .config import PipelineConfig as PipelineConfig
    from .pipeline import Pipeline as Pipeline
