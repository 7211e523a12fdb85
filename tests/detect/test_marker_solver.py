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
        got = det._level_residual(x, img_pts, cam, imu, r_wm)
        assert np.array_equal(got, det._level_residual(x, img_pts, cam, imu))
        # the residual as it was written before (np.linalg.norm, roll from camera_roll_pitch_deg)
        cfg = det.config
        proj, _ = cv2.projectPoints(det._object_points, x[:3], x[3:], cam.K, cam.dist)
        r_px = (proj.reshape(-1, 2) - img_pts).ravel() / max(cfg.corner_noise_px, 1e-3)
        up = imu.rotation_world_from_glove() @ M.marker_in_glove(cfg.marker_mount_yaw_deg)
        up = (up @ cv2.Rodrigues(x[:3])[0].T).T @ np.array([0.0, 0.0, 1.0])
        up = up / np.linalg.norm(up)
        roll = M.camera_roll_pitch_deg(up)[0]
        assert np.array_equal(got, np.append(r_px, roll / cfg.camera_roll_std_deg))
        assert M._norm(up) == np.linalg.norm(up) and M._norm(x) == np.linalg.norm(x)


def _refine_corners_by_edges_before(gray, corners, iterations=2):
    """refine_corners_by_edges as it was written before its per-row loop was vectorised."""
    img = gray.astype(np.float32)
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2).copy()
    offsets = np.arange(-3.0, 3.0001, 0.25)
    for _ in range(iterations):
        lines = []
        for k in range(4):
            a, b = c[k], c[(k + 1) % 4]
            d = b - a
            length = float(np.linalg.norm(d))
            if length < 8:
                return np.asarray(corners, dtype=np.float64).reshape(4, 2)
            d /= length
            n = np.array([-d[1], d[0]])
            ts = np.linspace(0.12, 0.88, max(8, int(length // 3)))
            pts = a[None] + ts[:, None] * (b - a)[None]
            samp = pts[:, None, :] + offsets[None, :, None] * n[None, None, :]
            prof = cv2.remap(
                img,
                samp[..., 0].astype(np.float32),
                samp[..., 1].astype(np.float32),
                interpolation=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            )
            grad = np.abs(np.diff(prof, axis=1))
            edge_pts = []
            centers = offsets[:-1] + 0.125
            for i in range(grad.shape[0]):
                g = grad[i]
                j = int(np.argmax(g))
                if g[j] < 4.0 or j == 0 or j == g.size - 1:
                    continue
                lo, hi = j, j
                while lo > 0 and g[lo - 1] > 0.2 * g[j]:
                    lo -= 1
                while hi < g.size - 1 and g[hi + 1] > 0.2 * g[j]:
                    hi += 1
                w = g[lo : hi + 1]
                s_off = float(np.sum(w * centers[lo : hi + 1]) / np.sum(w))
                edge_pts.append(pts[i] + s_off * n)
            if len(edge_pts) < 4:
                return np.asarray(corners, dtype=np.float64).reshape(4, 2)
            e = np.asarray(edge_pts)
            mu = e.mean(axis=0)
            _, _, vt = np.linalg.svd(e - mu)
            lines.append((mu, vt[0]))
        new = np.empty_like(c)
        for k in range(4):
            (p1, d1), (p2, d2) = lines[k - 1], lines[k]
            m = np.column_stack([d1, -d2])
            if abs(np.linalg.det(m)) < 1e-6:
                return np.asarray(corners, dtype=np.float64).reshape(4, 2)
            st = np.linalg.solve(m, p2 - p1)
            new[k] = p1 + st[0] * d1
        if np.max(np.abs(new - c)) > 3.0:
            return np.asarray(corners, dtype=np.float64).reshape(4, 2)
        c = new
    return c


def test_edge_refined_corners_are_the_per_row_loops_bit_for_bit():
    """The vectorised peak search of refine_corners_by_edges against the loop it replaced: random
    dark quadrilaterals on light noise (blurred, some faint, some tiny, some off the frame's
    edge), started from corners a pixel or two off, and the demo frame's marker."""
    rng = np.random.default_rng(5)
    refined = 0
    for k in range(60):
        h, w = 240, 320
        img = np.full((h, w), rng.uniform(120, 250), np.float64)
        cx, cy = rng.uniform(-10, w + 10), rng.uniform(-10, h + 10)
        side = rng.uniform(5, 90)
        ang = rng.uniform(0, np.pi / 2)
        quad = np.array(
            [
                [cx + side * np.cos(ang + q * np.pi / 2), cy + side * np.sin(ang + q * np.pi / 2)]
                for q in range(4)
            ]
        ) * rng.uniform(0.85, 1.0, (4, 1)) + rng.uniform(-3, 3, (1, 2))
        cv2.fillConvexPoly(img, np.round(quad * 16).astype(np.int32), rng.uniform(0, 110), 16, 4)
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.3, 2.0)) + rng.normal(0, 3, img.shape)
        gray = np.clip(img, 0, 255).astype(np.uint8)
        start = quad + rng.normal(0, 1.0, quad.shape)
        got = M.refine_corners_by_edges(gray, start)
        ref = _refine_corners_by_edges_before(gray, start)
        assert np.array_equal(got, ref), k
        refined += not np.array_equal(got, start)
    assert refined >= 10  # most refine (the rest fall back, as the loop did)
    img = cv2.imread(str(DATA / "demo_fpv.jpg"))
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    corners = np.array(M.MarkerDetector().detect_marker(img).corners_px)
    for start in (corners, corners + rng.normal(0, 0.7, corners.shape)):
        got = M.refine_corners_by_edges(gray, start)
        assert np.array_equal(got, _refine_corners_by_edges_before(gray, start))
        assert not np.array_equal(got, start)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_a_row_sum_adds_in_the_order_of_a_sum_of_the_row_alone(dtype):
    """What refine_corners_by_edges relies on to sum peaks of equal length together: numpy's sum
    over the last axis of an (R, L) array gives each row's own np.sum, bit for bit."""
    rng = np.random.default_rng(int(np.dtype(dtype).itemsize))
    for length in range(1, 25):
        a = (rng.random((40, length)) * rng.uniform(0.1, 100.0, (40, 1))).astype(dtype)
        rows = np.sum(a, axis=1)
        alone = np.array([np.sum(r) for r in a], dtype)
        assert np.array_equal(rows.view(np.uint8), alone.view(np.uint8)), length
