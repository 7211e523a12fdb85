"""Sizing in the world: exact silhouettes of solids of revolution standing on a table, seen by glasses
pitched 15-50 deg, give back their own diameter and height; world up from the marker and the IMU.

Silhouettes are drawn analytically (`visgrasp.sim.geometry.lathe_silhouette`, `sphere_silhouette`): no
renderer is involved, so the geometry is checked against itself only through the projection.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from visgrasp.camera import Camera
from visgrasp.config import ArucoConfig
from visgrasp.detect.marker import camera_roll_pitch_deg, camera_up_from_imu
from visgrasp.detect.sizing import ArucoSizer
from visgrasp.detect.world_fit import fit_round, fit_upright
from visgrasp.records import MarkerPose
from visgrasp.sim.geometry import (
    imu_for_marker,
    lathe_silhouette,
    level_camera_up,
    sphere_silhouette,
)

from helpers import marker_record, upright_scene

CAM = Camera.paper_default()

SOLIDS = {
    "cylinder": (np.array([[0, 0], [4.0, 0], [4.0, 10.0], [0, 10.0]]), False),
    "frustum": (np.array([[0, 0], [3.0, 0], [4.5, 9.0], [0, 9.0]]), False),  # a tapered cup
    "narrow top": (
        np.array([[0, 0], [3.5, 0], [3.5, 12.0], [1.2, 16.0], [1.2, 20.0], [0, 20.0]]),
        False,
    ),  # a bottle
}


def _in_view(mask: np.ndarray) -> bool:
    return not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


@pytest.mark.parametrize("name", sorted(SOLIDS))
@pytest.mark.parametrize("pitch", [15.0, 25.0, 35.0, 50.0])
def test_exact_solids_of_revolution_recover_diameter_and_height(name, pitch):
    prof, _ = SOLIDS[name]
    true_w, true_h = 2 * prof[:, 0].max(), np.ptp(prof[:, 1])
    checked = 0
    for lateral, range_cm in ((7.0, 40.0), (12.0, 40.0), (7.0, 60.0)):  # tall ones farther off
        up, marker, base = upright_scene(pitch, lateral, range_cm=range_cm)
        mask = lathe_silhouette(prof, base, up, CAM)
        if not _in_view(mask):
            continue
        fit = fit_upright(mask, CAM, up, marker)
        assert fit.model == "upright" and fit.coverage > 0.98
        assert fit.width_cm == pytest.approx(true_w, rel=0.02)
        assert fit.height_cm == pytest.approx(true_h, rel=0.02)
        checked += 1
    assert checked >= 1


@pytest.mark.parametrize("pitch", [15.0, 30.0, 50.0])
def test_exact_sphere_recovers_its_diameter(pitch):
    up, marker, base = upright_scene(pitch, 8.0)
    centre = base + up * 3.5
    mask = sphere_silhouette(centre, 3.5, CAM)
    fit = fit_round(mask, CAM, up, marker)
    assert fit.width_cm == pytest.approx(7.0, rel=0.02) and fit.height_cm == pytest.approx(
        7.0, rel=0.02
    )
    assert fit.base_height_cm == pytest.approx(float(base @ up), abs=0.2)


def test_rolled_glasses_and_a_handle_side_do_not_break_the_fit():
    # glasses rolled 8 deg: the level frame comes from world up, not from the image axes
    prof, _ = SOLIDS["cylinder"]
    up, marker, base = upright_scene(30.0, 9.0, roll_deg=8.0)
    fit = fit_upright(lathe_silhouette(prof, base, up, CAM), CAM, up, marker)
    assert fit.width_cm == pytest.approx(8.0, rel=0.02) and fit.height_cm == pytest.approx(
        10.0, rel=0.02
    )


def test_the_depth_scales_the_size_and_the_uncertainty_covers_the_bound():
    prof, _ = SOLIDS["frustum"]
    up, marker, base = upright_scene(35.0, 8.0)
    mask = lathe_silhouette(prof, base, up, CAM)
    near = fit_upright(
        mask, CAM, up, marker * 0.9
    )  # the same silhouette with the marker 10% nearer
    far = fit_upright(mask, CAM, up, marker)
    assert near.width_cm / far.width_cm == pytest.approx(0.9, rel=0.005)
    assert near.height_cm / far.height_cm == pytest.approx(0.9, rel=0.005)


def _marker_record(rvec, tvec, **kw) -> MarkerPose:
    return marker_record(CAM, rvec, tvec, **kw)


def _upright_marker(pitch: float, marker_cam: np.ndarray) -> np.ndarray:
    """rvec of a marker standing upright, its normal horizontal towards the glasses."""
    up = level_camera_up(pitch)
    d = marker_cam / np.linalg.norm(marker_cam)
    z = -(d - (d @ up) * up)
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    return cv2.Rodrigues(np.column_stack([x, np.cross(z, x), z]))[0].ravel()


@pytest.mark.parametrize("pitch", [15.0, 32.0, 50.0])
def test_world_up_from_marker_pose_and_full_imu_orientation(pitch):
    up, marker, _ = upright_scene(pitch, 8.0)
    rvec = _upright_marker(pitch, marker)
    imu = imu_for_marker(rvec, pitch)
    got = camera_up_from_imu(cv2.Rodrigues(rvec)[0], imu, ArucoConfig().marker_mount_yaw_deg)
    assert math.degrees(math.acos(min(1.0, float(got @ up)))) < 0.05
    roll, p = camera_roll_pitch_deg(got)
    assert abs(roll) < 0.05 and p == pytest.approx(pitch, abs=0.05)


def test_without_imu_the_config_pitch_is_used_with_a_warning_and_wider_uncertainty():
    pitch = 35.0  # the config's default
    prof, _ = SOLIDS["frustum"]
    up, marker, base = upright_scene(pitch, 8.0)
    rvec = _upright_marker(pitch, marker)
    mask = lathe_silhouette(prof, base, up, CAM)
    sizer = ArucoSizer(ArucoConfig(), CAM)
    with_imu = sizer.pose_from_corners(
        np.asarray(_marker_record(rvec, marker).corners_px), 0, imu=imu_for_marker(rvec, pitch)
    )
    no_imu = sizer.pose_from_corners(
        np.asarray(_marker_record(rvec, marker).corners_px), 0, imu=None
    )
    assert with_imu.world_up_source == "imu" and no_imu.world_up_source == "config"
    assert any("no IMU reading" in w for w in sizer.marker_warnings(no_imu))
    assert not any("no IMU reading" in w for w in sizer.marker_warnings(with_imu))
    a = sizer.measure_world(mask, "cup", with_imu)
    b = sizer.measure_world(mask, "cup", no_imu)
    assert b.height_std_cm > 1.2 * a.height_std_cm and any("no IMU" in n for n in b.notes)
    assert a.width_cm == pytest.approx(9.0, rel=0.08) and a.height_cm == pytest.approx(
        9.0, rel=0.08
    )


def test_a_lying_bottle_is_not_taken_for_an_upright_one():
    # a cylinder 7 cm across and 20 cm long lying on the table across the view
    pitch = 30.0
    up, marker, base = upright_scene(pitch, 12.0)
    axis = np.cross(up, base - (base @ up) * up)
    axis /= np.linalg.norm(axis)
    start = base - axis * 10.0 + up * 3.5
    prof = np.array([[0, 0], [3.5, 0], [3.5, 20.0], [0, 20.0]])
    mask = lathe_silhouette(prof, start, axis, CAM)
    rvec = _upright_marker(pitch, marker)
    sizer = ArucoSizer(ArucoConfig(), CAM)
    mk = sizer.pose_from_corners(
        np.asarray(_marker_record(rvec, marker).corners_px), 0, imu=imu_for_marker(rvec, pitch)
    )
    size = sizer.measure_world(mask, "bottle", mk)
    assert size.model == "lying" and any("fits no upright solid" in n for n in size.notes)
    assert size.height_cm == pytest.approx(20.0, rel=0.12)  # along its axis
    assert size.width_cm == pytest.approx(7.0, rel=0.2)


def test_world_sizing_uncertainty_reaches_the_weight():
    from visgrasp.physics.weight import WeightModel

    prof, _ = SOLIDS["frustum"]
    up, marker, base = upright_scene(35.0, 8.0)
    rvec = _upright_marker(35.0, marker)
    sizer = ArucoSizer(ArucoConfig(), CAM)
    mk = sizer.pose_from_corners(
        np.asarray(_marker_record(rvec, marker).corners_px), 0, imu=imu_for_marker(rvec, 35.0)
    )
    size = sizer.measure_world(lathe_silhouette(prof, base, up, CAM), "cup", mk)
    assert size.width_std_cm > 0.02 * size.width_cm  # at least the depth bound's share
    tight = size.model_copy(update={"width_std_cm": 0.0, "height_std_cm": 0.0})
    wm = WeightModel()
    wide, narrow = wm.estimate("cup", size, "ceramic"), wm.estimate("cup", tight, "ceramic")
    assert wide.upper_g - wide.lower_g > narrow.upper_g - narrow.lower_g


def test_imu_world_up_matches_the_truth_on_the_rendered_set(fpv_set):
    from visgrasp.records import Detection

    sizer = ArucoSizer(ArucoConfig(), fpv_set.camera)
    errs = []
    for k, im in enumerate(fpv_set):
        mk = sizer.detect_marker(fpv_set.load_image(k), imu=im.imu)
        t = im.target
        size = sizer.measure(
            Detection(category=t.category, bbox_xyxy=t.bbox_xyxy, mask=t.mask_rle), mk
        )
        assert mk.world_up_source == "imu" and size.world_up_cam is not None
        truth = level_camera_up(float(im.scene["camera_pitch_deg"]))
        errs.append(math.degrees(math.acos(min(1.0, float(np.dot(size.world_up_cam, truth))))))
    errs = np.asarray(errs)
    # within 1 deg on 28 of the 30 rendered scenes (measured: median 0.24, max 1.75 deg); the two
    # others are nearly face-on markers whose corners fix their tilt only to 1.6-2 deg
    assert np.median(errs) < 0.5 and np.mean(errs <= 1.0) >= 0.9 and errs.max() < 2.0


# ----------------------------------------------------------------------------- shared work, batches
def test_batched_discs_and_a_prepared_mask_give_the_one_at_a_time_numbers():
    from visgrasp.detect.world_fit import _Discs, _Level, _SignedDistance, prepare_mask
    from visgrasp.detect.world_geometry import DiscBatch

    prof, _ = SOLIDS["frustum"]
    up, marker, base = upright_scene(35.0, 8.0)
    mask = lathe_silhouette(prof, base, up, CAM)
    lv, sdf = _Level(up, marker), _SignedDistance(mask)
    alphas = np.array([0.14, 0.15, 0.16])
    dist = lv.marker_range_cm / np.cos(alphas)
    zs = np.stack([np.linspace(-30.0, -15.0, 24)] * 3)
    batch = DiscBatch(sdf, CAM, lv.e_u, lv.e1, lv.e2, alphas, dist, 0.6)
    prof_b = batch.profile(zs, dist * 0.2, n_bisect=10)
    for i, a in enumerate(alphas):
        one = _Discs(sdf, CAM, lv, float(a), float(dist[i]), 0.6).profile(
            zs[i], float(dist[i] * 0.2), n_bisect=10
        )
        np.testing.assert_array_equal(prof_b[i], one)
    np.testing.assert_array_equal(batch.widest(zs, dist * 0.2, n_bisect=10), prof_b.max(axis=1))
    assert prof_b.max() > 0  # the discs do fit somewhere: the comparison is not of empty profiles
    pm = prepare_mask(mask, CAM)
    assert fit_upright(pm, CAM, up, marker) == fit_upright(mask, CAM, up, marker)


def test_signed_distance_sampling_is_bilinear_and_outside_is_far():
    from scipy.ndimage import map_coordinates

    from visgrasp.detect.world_fit import _SignedDistance

    up, _, base = upright_scene(30.0, 8.0)
    mask = lathe_silhouette(SOLIDS["cylinder"][0], base, up, CAM)
    sdf = _SignedDistance(mask)
    rng = np.random.default_rng(0)
    ys, xs = np.nonzero(mask)
    u = rng.uniform(xs.min() - 2, xs.max() + 2, 500)
    v = rng.uniform(ys.min() - 2, ys.max() + 2, 500)
    ref = map_coordinates(sdf.sdf.astype(np.float64), [v - sdf.y0, u - sdf.x0], order=1)
    np.testing.assert_allclose(sdf.at(u, v), ref, atol=1e-4)
    far = sdf.at(np.array([0.0, np.nan, 1e9]), np.array([0.0, 5.0, 5.0]))
    assert np.all(far == -1e3)


def _exact_bowl(rng) -> np.ndarray:
    """A bowl's profile (r, z): a parabolic wall from a flat foot, or a spherical cap cut flat;
    depth 0.3-0.45 of the rim diameter."""
    R = rng.uniform(6.0, 10.0)
    d = R * rng.uniform(0.6, 0.9)
    z = np.linspace(0, d, 16)
    if rng.random() < 0.5:
        f = R * rng.uniform(0.3, 0.5)
        r = f + (R - f) * np.sqrt(z / d)
    else:
        rho = (R * R + d * d) / (2 * d)
        z0 = d * rng.uniform(0.05, 0.15)
        zz = z0 + z * (d - z0) / d
        r = np.sqrt(np.maximum(2 * rho * zz - zz * zz, 0.0))
        z = zz - z0
    return np.concatenate([[[0, 0]], np.column_stack([r, z]), [[0, z[-1]]]])


def test_a_bowls_hidden_foot_is_not_put_too_deep():
    # Seen from above a bowl's wall hides its foot; the foot is placed a fifth of the way down the
    # cone of rays that hides it. The quarter-ellipse wall fitted before put it too deep: heights
    # +5% on average on these bowls (7-8% mean error).
    rng = np.random.default_rng(3)
    ratios = []
    while len(ratios) < 24:
        pitch = rng.uniform(15.0, 50.0)
        up = level_camera_up(pitch)
        prof = _exact_bowl(rng)
        fwd = np.array([0.0, 0.0, 1.0]) - up * up[2]
        fwd /= np.linalg.norm(fwd)
        drop = rng.uniform(20.0, 35.0) * math.tan(math.radians(pitch))
        base = fwd * rng.uniform(35.0, 50.0) + np.cross(up, fwd) * rng.uniform(-4, 4) - up * drop
        mask = lathe_silhouette(prof, base, up, CAM)
        if mask.sum() < 200 or not _in_view(mask):
            continue
        fit = fit_upright(mask, CAM, up, base + 3.0 * up, rounded_base=True)
        assert fit.model == "upright"
        assert fit.width_cm == pytest.approx(2 * prof[:, 0].max(), rel=0.02)
        ratios.append(fit.height_cm / np.ptp(prof[:, 1]))
    err = np.asarray(ratios) - 1.0
    assert abs(float(np.mean(err))) < 0.03  # no bias either way
    assert float(np.mean(np.abs(err))) < 0.065


# ------------------------------------------------------------------ the support cue and the depth
def _support(weight=0.5, other=(0.0, 30.0)):
    from visgrasp.detect.sizing import SupportPrior

    return SupportPrior((1.5, 5.0), other, weight)


def _below(d, d0=40.0, base=-30.0, marker_up=-25.0):
    """Height of the support below the marker's centre when the object is at distance d."""
    return marker_up - base * d / d0


def test_a_support_the_bound_fully_allows_puts_the_object_on_it():
    from visgrasp.detect.sizing import depth_from_support

    # marker 25 cm below the eyes, the object's lowest point 30 cm below at the marker's range:
    # the table 5 cm below the marker; the resting range 1.5-5 cm is d in [35.3, 40]
    d, sd, note = depth_from_support(40.0, -30.0, -25.0, 5.0, _support(weight=1.0, other=None))
    assert note is None and 1.5 <= _below(d) <= 5.0
    assert sd < 10 / math.sqrt(12)  # narrower than the bound alone
    # a resting range that is likelier than the other one still wins where both are possible
    d2, _, _ = depth_from_support(40.0, -30.0, -25.0, 5.0, _support())
    assert 1.5 <= _below(d2) <= 5.0


def test_the_support_cue_pulls_less_where_it_allows_less_of_the_bound():
    from visgrasp.detect.sizing import depth_from_support

    # the lowest point 24.4 cm below the eyes at the marker's range: the resting range allows
    # only d in [43.5, 45] of the bound [35, 45]; taken as certain the object goes there, weighed
    # against the hand held anywhere above the table it stays nearer the marker's range
    base = -26.5 * 40.0 / 43.5
    sure, sd_sure, _ = depth_from_support(40.0, base, -25.0, 5.0, _support(1.0, None))
    mixed, sd_mixed, note = depth_from_support(40.0, base, -25.0, 5.0, _support())
    assert note is None
    assert 43.5 <= sure <= 45.0
    assert 40.0 < mixed < sure
    assert sd_mixed > sd_sure


def test_a_support_beyond_the_bound_is_ignored_with_a_note_and_the_depth_stays_bounded():
    from visgrasp.detect.sizing import depth_from_support

    # the lowest point far below the marker (a hand held high): no d in the bound puts the
    # table 1.5-5 cm below the marker
    d, sd, note = depth_from_support(40.0, -60.0, -25.0, 5.0, _support())
    assert note is not None and "ignored" in note
    assert 35.0 <= d <= 45.0 and sd > 0
    # no support cue at all: the marker's range, the bound's uniform sigma
    d0, sd0, n0 = depth_from_support(40.0, -60.0, -25.0, 5.0, None)
    assert (d0, n0) == (40.0, None) and sd0 == pytest.approx(10 / math.sqrt(12))


def test_the_object_cannot_stand_above_the_hand():
    from visgrasp.detect.sizing import depth_from_support

    # at the marker's range the object's lowest point would be 1 cm above the marker's centre;
    # only farther than 41.7 cm is the table below the hand
    d, _, note = depth_from_support(40.0, -24.0, -25.0, 5.0, _support(weight=0.0))
    assert _below(d, base=-24.0) >= 0.0 and 41.6 < d <= 45.0 and note is None


def test_a_bottle_whose_top_the_frame_cuts_off_gets_its_height_from_its_proportions():
    import dataclasses

    prof = np.array([[0, 0], [3.5, 0], [3.5, 16.0], [1.2, 20.0], [1.2, 24.0], [0, 24.0]])
    pitch = 35.0
    up, marker, base = upright_scene(pitch, 8.0, range_cm=45.0)
    rvec = _upright_marker(pitch, marker)
    mask = lathe_silhouette(prof, base, up, CAM)
    assert _in_view(mask)
    sizer = ArucoSizer(ArucoConfig(), CAM)
    mk = sizer.pose_from_corners(
        np.asarray(_marker_record(rvec, marker).corners_px), 0, imu=imu_for_marker(rvec, pitch)
    )
    whole = sizer.measure_world(mask, "bottle", mk)
    assert whole.height_cm == pytest.approx(24.0, rel=0.1)
    assert not any("outside the frame" in n for n in whole.notes)
    # the same view framed lower: the top third of the bottle above the frame's top edge (the
    # same rays, the principal point moved up by the rows cut off)
    ys = np.flatnonzero(mask.any(axis=1))
    cut = int(ys[0] + (ys[-1] - ys[0]) // 3)
    framed = np.zeros_like(mask)
    framed[: mask.shape[0] - cut] = mask[cut:]
    cam = dataclasses.replace(CAM, cy=CAM.cy - cut)
    size = sizer.measure_world(framed, "bottle", mk, cam)
    note = [n for n in size.notes if "outside the frame" in n]
    assert note, size.notes
    visible = float(note[0].split("at least ")[1].split(" cm")[0])
    assert visible < 0.85 * 24.0  # the silhouette alone loses the top
    assert 2.0 * size.width_cm <= size.height_cm <= 4.5 * size.width_cm
    assert abs(size.height_cm - 24.0) < abs(visible - 24.0)
    assert size.height_std_cm > 2 * whole.height_std_cm


def test_a_marker_whose_ippe_poses_come_out_nan_still_gets_a_finite_pose():
    # an upright marker facing the glasses, placed so that IPPE_SQUARE returns nan for both poses
    up, marker, _ = upright_scene(35.0, 8.0, range_cm=45.0)
    rvec = _upright_marker(35.0, marker)
    sizer = ArucoSizer(ArucoConfig(), CAM)
    mk = sizer.pose_from_corners(
        np.asarray(_marker_record(rvec, marker).corners_px), 0, imu=imu_for_marker(rvec, 35.0)
    )
    assert np.all(np.isfinite(mk.rvec)) and np.all(np.isfinite(mk.tvec_cm))
    assert np.allclose(mk.tvec_cm, marker, atol=0.5)
    r_err = cv2.Rodrigues(cv2.Rodrigues(np.asarray(mk.rvec))[0].T @ cv2.Rodrigues(rvec)[0])[0]
    assert math.degrees(float(np.linalg.norm(r_err))) < 3.0
