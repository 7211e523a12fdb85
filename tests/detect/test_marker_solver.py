"""The marker pose's own Levenberg-Marquardt solver: the minimum scipy's MINPACK `lm` finds (on a
test function and on the demo frame's level-prior refinement), and no scipy.optimize import in
the marker stage.
"""

from __future__ import annotations

from importlib import resources

import cv2
import numpy as np
import pytest

from visgrasp.detect import marker as M
from visgrasp.records import ImuReading

from helpers import fresh_python

DATA = resources.files("visgrasp") / "data"


def test_levenberg_marquardt_finds_the_least_squares_minimum():
    least_squares = pytest.importorskip("scipy.optimize").least_squares
    t = np.linspace(0.0, 3.0, 25)
    y = 2.5 * np.exp(-1.3 * t) + 0.4 + 0.01 * np.sin(7 * t)  # not an exact fit: a residual remains

    def resid(p):
        return p[0] * np.exp(-p[1] * t) + p[2] - y

    x0 = np.array([1.0, 0.5, 0.0])
    got = M.levenberg_marquardt(resid, x0, np.array([1.0, 1.0, 1.0]))
    ref = least_squares(resid, x0, method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14).x
    assert got is not None
    assert got == pytest.approx(ref, abs=1e-7)
    assert float(resid(got) @ resid(got)) > 1e-5  # the minimum, not a zero


def test_levenberg_marquardt_says_when_it_cannot_start():
    assert M.levenberg_marquardt(lambda x: np.array([np.nan]), np.zeros(2), np.ones(2)) is None


def test_the_demo_marker_pose_is_scipys_to_a_micrometre():
    least_squares = pytest.importorskip("scipy.optimize").least_squares
    img = cv2.imread(str(DATA / "demo_fpv.jpg"))
    imu = ImuReading.model_validate_json((DATA / "demo_imu.json").read_text())
    det = M.MarkerDetector()
    seen = []
    own = M.MarkerDetector._refine_level

    def with_scipy(self, cand, img_pts, cam, imu):
        # the refinement before the solver was written here: the same residual through MINPACK
        cfg = self.config

        def resid(x):
            proj, _ = cv2.projectPoints(self._object_points, x[:3], x[3:], cam.K, cam.dist)
            r_px = (proj.reshape(-1, 2) - img_pts).ravel() / max(cfg.corner_noise_px, 1e-3)
            up = M.camera_up_from_imu(cv2.Rodrigues(x[:3])[0], imu, cfg.marker_mount_yaw_deg)
            return np.append(r_px, M.camera_roll_pitch_deg(up)[0] / cfg.camera_roll_std_deg)

        x0 = np.concatenate([cand.rvec, cand.tvec])
        x = least_squares(resid, x0, method="lm", x_scale=[0.01, 0.01, 0.01, 0.1, 0.1, 1.0]).x
        seen.append(own(self, cand, img_pts, cam, imu))
        return M._PoseCandidate(x[:3], x[3:], seen[-1].error_px)

    mp = pytest.MonkeyPatch()
    mp.setattr(M.MarkerDetector, "_refine_level", with_scipy)
    try:
        ref = det.detect_marker(img, imu=imu)
    finally:
        mp.undo()
    got = det.detect_marker(img, imu=imu)
    assert seen  # the refinement ran on this frame
    assert np.allclose(got.rvec, ref.rvec, atol=1e-5)
    assert np.allclose(got.tvec_cm, ref.tvec_cm, atol=1e-4)  # cm: a micrometre
    assert got.pose_choice == ref.pose_choice and got.world_up_source == ref.world_up_source


def test_the_marker_stage_does_not_import_scipy_optimize():
    code = (
        "import sys, cv2; from visgrasp.detect.marker import MarkerDetector; "
        "from visgrasp.records import ImuReading; from importlib import resources; "
        "d = resources.files('visgrasp') / 'data'; "
        "imu = ImuReading.model_validate_json((d / 'demo_imu.json').read_text()); "
        "m = MarkerDetector().detect_marker(cv2.imread(str(d / 'demo_fpv.jpg')), imu=imu); "
        "print(m.world_up_source, 'scipy.optimize' in sys.modules)"
    )
    out = fresh_python(code)
    source, imported = out.stdout.split()
    assert source == "imu" and imported == "False"


def test_the_residual_with_the_imu_rotation_made_once_is_the_same_bit_for_bit():
    """_refine_level makes `marker_in_world` once per refinement; the residual and the camera up
    at any pose are those of the IMU and the mount yaw given each time."""
    rng = np.random.default_rng(7)
    det = M.MarkerDetector()
    cam = det.camera
    img_pts = rng.uniform(200, 900, (4, 2))
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        imu = ImuReading(quaternion_wxyz=tuple(float(v) for v in q))
        x = np.concatenate([rng.normal(0, 1.0, 3), rng.uniform(-10, 10, 2), rng.uniform(20, 60, 1)])
        yaw = float(rng.uniform(-180, 180))
        rmat = cv2.Rodrigues(x[:3])[0]
        # camera_up_from_imu as it was written before (one product of three)
        r_world_cam = imu.rotation_world_from_glove() @ M.marker_in_glove(yaw) @ rmat.T
        ref = r_world_cam.T @ np.array([0.0, 0.0, 1.0])
        ref = ref / np.linalg.norm(ref)
        assert np.array_equal(M.camera_up_from_imu(rmat, imu, yaw), ref)
        r_wm = M.marker_in_world(imu, det.config.marker_mount_yaw_deg)
        assert np.array_equal(
            det._level_residual(x, img_pts, cam, imu, r_wm),
            det._level_residual(x, img_pts, cam, imu),
        )
