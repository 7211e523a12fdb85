"""MockBackend.object_status: the simulated object's ground truth through a public accessor."""

from __future__ import annotations

from visgrasp.control.mock import MockBackend
from visgrasp.control.sim import OBJECTS, WorldStatus
from visgrasp.control.types import Command, CommandMode, Phase


def test_object_status_before_and_after_configure():
    g = MockBackend(OBJECTS["wine glass"])
    assert g.object_status() is None  # nothing simulated yet
    with g:
        status = g.object_status()
        assert isinstance(status, WorldStatus) and status is g.world.status
        g.write(Command(CommandMode.EFFORT, (1.0,) * g.capabilities.n_actuators, Phase.HOLD))
        g.read()
        assert g.object_status() is status
