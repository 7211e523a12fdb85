"""camera.py's shared geometry: the world-up convention and rays meeting a plane."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from visgrasp.camera import (
    Camera,
    pixels_at_depth_in_frame,
    pixels_to_plane_frame,
    world_up_in_camera,
)
from visgrasp.sim.geometry import level_camera_up
from visgrasp.sim.render import world_up


@pytest.mark.parametrize(
    "pitch, roll", [(0.0, 0.0), (35.0, 0.0), (90.0, 0.0), (35.0, 10.0), (20.0, -30.0)]
)
def test_world_up_is_one_convention(pitch, roll):
    up = world_up_in_camera(pitch, roll)
    assert np.linalg.norm(up) == pytest.approx(1.0)
    p = math.radians(pitch)
    assert up[2] == pytest.approx(-math.sin(p))  # pitched down: up leans towards the camera
    assert np.array_equal(up, level_camera_up(pitch, roll))
    if roll == 0.0:
        assert np.array_equal(up, world_up(pitch))
        assert up[0] == 0.0 and up[1] == pytest.approx(-math.cos(p))  # image y grows downwards
    else:
        assert math.degrees(math.atan2(up[0], -up[1])) == pytest.approx(roll)


def test_rays_meet_the_plane_of_a_pose():
    cam = Camera.paper_default()
    rvec = np.array([2.6, 0.3, -0.2])
    tvec = np.array([3.0, -2.0, 45.0])
    pts_plane = np.array([[0.0, 0.0, 0.0], [4.0, 1.0, 0.0], [-3.0, 5.0, 0.0], [2.0, -6.0, 0.0]])
    px, _ = cv2.projectPoints(pts_plane, rvec, tvec, cam.K, cam.dist)
    back = pixels_to_plane_frame(px.reshape(-1, 2), rvec, tvec, cam)
    assert np.allclose(back, pts_plane, atol=1e-6)
    # the paper's Eq. 6-8: the marker origin's own pixel lands on the origin at its depth
    origin = pixels_at_depth_in_frame(px.reshape(-1, 2)[:1], rvec, tvec, cam)
    assert np.allclose(origin, 0.0, atol=1e-6)
