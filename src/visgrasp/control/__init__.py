"""visgrasp.control: the hardware side - glove backends (mock, serial), wire protocol, emulator,
slip-grasp controller and its safety layer. Knows no pixels: it takes a GraspPlan.

Names are loaded on first use so that `visgrasp` subcommands start fast (and pyserial is only
imported when a SerialBackend opens a port).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "HardwareBackend": "backend",
    "check_command": "backend",
    "MockBackend": "mock",
    "SerialBackend": "serial_backend",
    "SlipController": "controller",
    "ControllerConfig": "controller",
    "GraspLog": "log",
    "LogEvent": "log",
    "SafetyGate": "safety",
    "Watchdog": "safety",
    "targets_from_plan": "safety",
    "SimObject": "sim",
    "OBJECTS": "sim",
    "GloveWorld": "sim",
    "CONTACT_FINGERS": "sim",
    "EmulatorProcess": "emulator",
    "GloveDevice": "emulator",
    "ActuatorSpec": "types",
    "ActuatorKind": "types",
    "Capabilities": "types",
    "Command": "types",
    "CommandMode": "types",
    "GloveState": "types",
    "Fault": "types",
    "Lifecycle": "types",
    "Phase": "types",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'visgrasp.control' has no attribute '{name}'")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
