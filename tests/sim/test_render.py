"""The pybullet FPV renderer: pinhole agreement, determinism, exact ground truth, readable marker.

Skipped without the `sim` extra; images are rendered at half resolution to keep the suite fast.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

pytest.importorskip("pybullet")

from visgrasp.camera import Camera  # noqa: E402
from visgrasp.detect.world_fit import fit_lying, fit_upright  # noqa: E402
from visgrasp.eval.dataset import load_dataset  # noqa: E402
from visgrasp.sim import meshes as mk  # noqa: E402
from visgrasp.sim.catalog import Instance  # noqa: E402
from visgrasp.sim.render import (  # noqa: E402
    SceneConfig,
    render_dataset,
    render_points_probe,
    render_scene,
    world_up,
)

HALF = dict(width=640, height=360, fx=592.0, fy=624.5, cx=320.0, cy=180.0)


@pytest.mark.parametrize("cam", [Camera.paper_default(), Camera(1184, 1249, 600, 330, 1280, 720)])
def test_known_points_project_where_the_pinhole_model_says(cam):
    pts = np.array([[0, 0, 40.0], [10, -5, 50], [-15, 8, 60], [-20, -10, 45]])
    got = np.array(render_points_probe(pts, cam))
    assert np.abs(got - cam.project(pts)).max() < 0.25


def test_same_seed_same_scene():
    cfg = SceneConfig(**HALF)
    a, b = render_scene(11, cfg), render_scene(11, cfg)
    assert np.array_equal(a.image_bgr, b.image_bgr)
    assert a.objects == b.objects and a.scene == b.scene
    c = render_scene(12, cfg)
    assert not np.array_equal(a.image_bgr, c.image_bgr)


def test_ground_truth_size_matches_mesh_within_1_percent():
    cfg = SceneConfig(n_distractors=(0, 0))
    phone = Instance(mk.phone(15.0, 7.5, 0.02, 190.0), "flat")  # a thin plate: no side walls to see
    sc = render_scene(3, cfg, target=phone, target_pose={"roll_deg": 0.0, "depth_offset_cm": 0.0})
    (target,) = [o for o in sc.objects if o["is_target"]]
    w, h = target["size_cm"]  # its own size: across its long axis x along it
    assert (w, h) == (pytest.approx(7.5, rel=0.01), pytest.approx(15.0, rel=0.01))
    # and the rendered pixels agree: the mask measured on the table, at the marker's range
    mask = sc.masks[[o["is_target"] for o in sc.objects].index(True)]
    fit = fit_lying(mask, cfg.camera(), world_up(sc.scene["camera_pitch_deg"]), sc.marker_tvec_cm)
    assert fit.width_cm == pytest.approx(7.5, rel=0.015)
    assert fit.height_cm == pytest.approx(15.0, rel=0.015)


def test_upright_bottle_truth_is_diameter_by_height():
    cfg = SceneConfig(**HALF, n_distractors=(0, 0))
    b = Instance(mk.bottle(7.0, 20.0, 0.04, 0.5, 1.38, "plastic"), "upright")
    sc = render_scene(4, cfg, target=b, target_pose={"tilt_deg": 0.0})
    (target,) = [o for o in sc.objects if o["is_target"]]
    assert target["size_cm"] == (pytest.approx(7.0, rel=0.01), pytest.approx(20.0, rel=0.01))
    assert target["weight_g"] == pytest.approx(b.model.mass_g)


def test_marker_is_readable_and_at_its_true_corners():
    cfg = SceneConfig()
    sc = render_scene(2, cfg)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    corners, ids, _ = det.detectMarkers(sc.image_bgr)
    assert ids is not None and ids.ravel().tolist() == [0]
    assert np.abs(corners[0].reshape(4, 2) - sc.marker_corners_px).max() < 1.5


def test_masks_boxes_and_one_target():
    sc = render_scene(5, SceneConfig(**HALF))
    assert sum(o["is_target"] for o in sc.objects) == 1
    for o, m in zip(sc.objects, sc.masks, strict=True):
        ys, xs = np.nonzero(m)
        assert o["bbox_xyxy"] == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        assert o["weight_g"] > 0


def test_render_dataset_roundtrip(tmp_path):
    render_dataset(tmp_path / "set", 2, seed=40, cfg=SceneConfig(**HALF))
    ds = load_dataset(tmp_path / "set")
    assert len(ds) == 2 and all(im.target is not None for im in ds)
    assert ds.load_image(0).shape == (360, 640, 3)
    im = ds[0]
    t = im.target
    assert ds.object_mask(im, t).sum() > 0
    # the IMU reading is consistent with the marker: the glove's z axis is the marker normal
    import cv2

    pitch = float(im.scene["camera_pitch_deg"])
    p = np.radians(pitch)
    cam_from_world = np.stack([[0, -1, 0], [-np.sin(p), 0, -np.cos(p)], [np.cos(p), 0, -np.sin(p)]])
    n_cam = cv2.Rodrigues(np.asarray(im.marker.rvec, float))[0][:, 2]
    assert np.allclose(
        im.imu.rotation_world_from_glove()[:, 2], cam_from_world.T @ n_cam, atol=2e-3
    )
    # and it is the glove's full orientation: the marker's x is the glove's -x (aruco.marker_mount_yaw_deg)
    x_cam = cv2.Rodrigues(np.asarray(im.marker.rvec, float))[0][:, 0]
    assert np.allclose(
        im.imu.rotation_world_from_glove()[:, 0], -(cam_from_world.T @ x_cam), atol=2e-3
    )


def test_distortion_is_applied():
    cfg = SceneConfig(**HALF, dist=[-0.3, 0.1, 0.0, 0.0, 0.0], n_distractors=(0, 0))
    sc = render_scene(6, cfg)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    corners, ids, _ = det.detectMarkers(sc.image_bgr)
    assert ids is not None
    # the true corners are projected with the distortion model, and the image agrees with them
    assert np.abs(corners[0].reshape(4, 2) - sc.marker_corners_px).max() < 1.5


@pytest.mark.parametrize("pitch", [20.0, 45.0])
def test_world_fit_recovers_a_rendered_upright_bottle(pitch):
    cfg = SceneConfig(**HALF, n_distractors=(0, 0), camera_pitch_deg=(pitch, pitch))
    b = Instance(mk.bottle(7.0, 20.0, 0.04, 0.5, 1.38, "plastic"), "upright")
    sc = render_scene(8, cfg, target=b, target_pose={"tilt_deg": 0.0, "depth_offset_cm": 0.0})
    i = [o["is_target"] for o in sc.objects].index(True)
    fit = fit_upright(sc.masks[i], cfg.camera(), world_up(pitch), sc.marker_tvec_cm)
    # at half resolution one pixel is ~0.07 cm: within 3% of the bottle's own 7 x 20 cm
    assert fit.width_cm == pytest.approx(7.0, rel=0.03) and fit.height_cm == pytest.approx(
        20.0, rel=0.03
    )


def test_rendered_targets_stand_on_the_table_beside_the_glove():
    cfg = SceneConfig(**HALF, n_distractors=(0, 0))
    for seed in (20, 21, 22):
        sc = render_scene(seed, cfg)
        up = world_up(sc.scene["camera_pitch_deg"])
        assert 15.0 <= sc.scene["camera_pitch_deg"] <= 50.0
        assert abs(sc.scene["depth_offset_cm"]) <= 5.0
        assert isinstance(sc.scene["marker_facing"], bool)
        # the target's lowest point is below the marker (the table is under the glove's plate)
        (t,) = [o for o in sc.objects if o["is_target"]]
        assert "size_marker_plane_cm" in t and len(t["size_cm"]) == 2
        n_cam = cv2.Rodrigues(sc.marker_rvec)[0][:, 2]
        if sc.scene["marker_facing"]:  # normal turned to the glasses (within the yaw/pitch ranges)
            assert n_cam @ (-sc.marker_tvec_cm / np.linalg.norm(sc.marker_tvec_cm)) > np.cos(
                np.radians(23)
            )
        else:  # upright: normal horizontal within the pitch range
            assert abs(n_cam @ up) < np.sin(np.radians(10.5))


def test_cli_render_then_eval(tmp_path, capsys):
    from visgrasp.cli import main

    out = tmp_path / "set"
    assert main(["render", str(out), "--n", "1", "--seed", "77", "--no-progress"]) == 0
    assert len(load_dataset(out)) == 1
    assert main(["render", str(out), "--n", "1"]) != 0  # never overwrites a set
    assert "already holds an FPV set" in capsys.readouterr().err
    assert main(["render", str(tmp_path / "bad"), "--n", "0", "--no-progress"]) != 0
    assert (
        main(
            [
                "eval",
                str(out),
                "--detector",
                "oracle",
                "--material",
                "given",
                "--json",
                "--no-progress",
            ]
        )
        == 0
    )
