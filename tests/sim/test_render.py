"""The pybullet FPV renderer: pinhole agreement, determinism, exact ground truth, readable marker.

Skipped without the `sim` extra; images are rendered at half resolution to keep the suite fast.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

pytest.importorskip("pybullet")

from visgrasp.camera import Camera  # noqa: E402
from visgrasp.detect.mask_sizing import measure_mask  # noqa: E402
from visgrasp.eval.dataset import load_dataset  # noqa: E402
from visgrasp.records import MarkerPose  # noqa: E402
from visgrasp.sim import meshes as mk  # noqa: E402
from visgrasp.sim.catalog import Instance  # noqa: E402
from visgrasp.sim.render import SceneConfig, render_dataset, render_points_probe, render_scene  # noqa: E402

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


def _marker_record(sc, cfg) -> MarkerPose:
    return MarkerPose(marker_id=0, dictionary=cfg.dictionary, side_cm=cfg.marker_side_cm,
                      corners_px=[tuple(c) for c in sc.marker_corners_px], center_px=tuple(sc.marker_corners_px.mean(0)),
                      rvec=tuple(sc.marker_rvec), tvec_cm=tuple(sc.marker_tvec_cm), reprojection_error_px=0.0,
                      tilt_deg=0.0)


def test_ground_truth_size_matches_mesh_within_1_percent():
    cfg = SceneConfig(n_distractors=(0, 0))
    phone = Instance(mk.phone(15.0, 7.5, 0.02, 190.0), "flat")  # a thin plate: no side walls to see
    sc = render_scene(3, cfg, target=phone, target_pose={"roll_deg": 0.0, "tilt_deg": 0.0, "depth_offset_cm": 0.0})
    (target,) = [o for o in sc.objects if o["is_target"]]
    w, h = target["size_cm"]
    assert (w, h) == (pytest.approx(15.0, rel=0.01), pytest.approx(7.5, rel=0.01))
    # and the rendered pixels agree: the mask measured in the true marker plane
    mask = sc.masks[[o["is_target"] for o in sc.objects].index(True)]
    size = measure_mask(mask, _marker_record(sc, cfg), cfg.camera())
    assert size.width_cm == pytest.approx(15.0, rel=0.01)
    assert size.height_cm == pytest.approx(7.5, rel=0.01)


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
    assert np.allclose(im.imu.rotation_world_from_glove()[:, 2], cam_from_world.T @ n_cam, atol=2e-3)


def test_distortion_is_applied():
    cfg = SceneConfig(**HALF, dist=[-0.3, 0.1, 0.0, 0.0, 0.0], n_distractors=(0, 0))
    sc = render_scene(6, cfg)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    corners, ids, _ = det.detectMarkers(sc.image_bgr)
    assert ids is not None
    # the true corners are projected with the distortion model, and the image agrees with them
    assert np.abs(corners[0].reshape(4, 2) - sc.marker_corners_px).max() < 1.5


def test_depth_prior_corrects_an_obliquely_seen_bottle():
    cfg = SceneConfig(**HALF, n_distractors=(0, 0), camera_pitch_deg=(35.0, 35.0), marker_pitch_deg=(0.0, 0.0))
    b = Instance(mk.bottle(7.0, 20.0, 0.04, 0.5, 1.38, "plastic"), "upright")
    true_area = 7.0 * 20.0
    plain_err, prior_err = [], []
    for seed in (8, 9, 10):
        sc = render_scene(seed, cfg, target=b, target_pose={"tilt_deg": 0.0, "depth_offset_cm": 0.0})
        i = [o["is_target"] for o in sc.objects].index(True)
        marker = _marker_record(sc, cfg)
        plain = measure_mask(sc.masks[i], marker, cfg.camera())
        prior = measure_mask(sc.masks[i], marker, cfg.camera(), category="bottle")
        plain_err.append(abs(plain.area_cm2 - true_area) / true_area)
        prior_err.append(abs(prior.area_cm2 - true_area) / true_area)
    # the silhouette of a solid seen from above is too long; the prior takes most of that off
    assert np.mean(plain_err) > 0.10
    assert np.mean(prior_err) < 0.35 * np.mean(plain_err) and max(prior_err) < 0.2


def test_cli_render_then_eval(tmp_path, capsys):
    from visgrasp.cli import main

    out = tmp_path / "set"
    assert main(["render", str(out), "--n", "1", "--seed", "77", "--no-progress"]) == 0
    assert len(load_dataset(out)) == 1
    assert main(["render", str(out), "--n", "1"]) != 0  # never overwrites a set
    assert "already holds an FPV set" in capsys.readouterr().err
    assert main(["render", str(tmp_path / "bad"), "--n", "0", "--no-progress"]) != 0
    assert main(["eval", str(out), "--detector", "oracle", "--material", "given", "--json", "--no-progress"]) == 0
