"""The glove's ArUco marker: detection, sub-pixel edge refinement, pose (IPPE with the planar
ambiguity resolved by the IMU's orientation prior) and the marker's own warnings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Camera, world_up_in_camera
from ..config import ArucoConfig
from ..errors import (
    ConfigError,
    MarkerError,
    MultipleMarkersError,
    NoMarkerError,
)
from ..records import ImuReading, MarkerPose

# Unit normal of the marker in the glove frame (x along the fingers, y towards the thumb, z out of
# the back of the hand). The marker is glued flat on the dorsal side of the index linkage.
MARKER_NORMAL_GLOVE = np.array([0.0, 0.0, 1.0])


def marker_object_points(side_cm: float) -> np.ndarray:
    """Marker corners in the marker frame (x right, y up, z out of the marker), in detection order
    top-left, top-right, bottom-right, bottom-left, as SOLVEPNP_IPPE_SQUARE requires."""
    h = side_cm / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]], dtype=np.float64)


def aruco_dictionary(name: str):
    """cv2.aruco predefined dictionary by name (e.g. 'DICT_4X4_50'); ConfigError if unknown."""
    code = getattr(cv2.aruco, name, None)
    if not name.startswith("DICT_") or not isinstance(code, int):
        raise ConfigError(f"unknown ArUco dictionary '{name}' (expected e.g. DICT_4X4_50)")
    return cv2.aruco.getPredefinedDictionary(code)


def _tilt_deg(rvec: np.ndarray, tvec: np.ndarray) -> float:
    """Angle between the marker normal and the direction from the marker to the camera."""
    rmat, _ = cv2.Rodrigues(rvec)
    n = rmat[:, 2]
    to_cam = -tvec / np.linalg.norm(tvec)
    return math.degrees(math.acos(float(np.clip(abs(n @ to_cam), -1.0, 1.0))))


def marker_in_glove(mount_yaw_deg: float) -> np.ndarray:
    """Rotation marker frame -> glove frame: the marker turned about the common z by the angle."""
    a = math.radians(mount_yaw_deg)
    return np.array(
        [[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]]
    )


def camera_up_from_imu(
    rmat_cam_marker: np.ndarray, imu: ImuReading, mount_yaw_deg: float
) -> np.ndarray:
    """World up in the camera frame from a marker pose and the glove's IMU.

    R_world_cam = R_world_glove . R_glove_marker . R_marker_cam, so up_cam = R_world_cam^T e_z.
    """
    return camera_up_from_marker_in_world(rmat_cam_marker, marker_in_world(imu, mount_yaw_deg))


def marker_in_world(imu: ImuReading, mount_yaw_deg: float) -> np.ndarray:
    """R_world_marker = R_world_glove . R_glove_marker: the part of `camera_up_from_imu` that does
    not depend on the marker's pose (a pose search makes it once for all its poses)."""
    return imu.rotation_world_from_glove() @ marker_in_glove(mount_yaw_deg)


def camera_up_from_marker_in_world(
    rmat_cam_marker: np.ndarray, r_world_marker: np.ndarray
) -> np.ndarray:
    """`camera_up_from_imu` from `marker_in_world`'s rotation (the same products in the same
    order: the same numbers)."""
    r_world_cam = r_world_marker @ np.asarray(rmat_cam_marker).T
    up = r_world_cam.T @ np.array([0.0, 0.0, 1.0])
    return up / _norm(up)


def _norm(v: np.ndarray) -> float:
    """np.linalg.norm of a float64 vector, by its own arithmetic (sqrt of v.v), without its
    argument handling (the marker's pose refinement calls it a few hundred times a frame)."""
    return math.sqrt(float(v.dot(v)))


def camera_roll_pitch_deg(up_cam: np.ndarray) -> tuple[float, float]:
    """(roll, pitch down) of glasses whose camera sees world up as ``up_cam`` (OpenCV frame)."""
    u = np.asarray(up_cam, float) / np.linalg.norm(up_cam)
    return math.degrees(math.atan2(u[0], -u[1])), math.degrees(
        math.asin(float(np.clip(-u[2], -1.0, 1.0)))
    )


def _camera_roll_deg(up_cam: np.ndarray) -> float:
    """`camera_roll_pitch_deg`'s roll alone, of a float64 vector (the same numbers)."""
    u = up_cam / _norm(up_cam)
    return math.degrees(math.atan2(u[0], -u[1]))


def camera_up_from_normal(
    n_cam: np.ndarray, up_cosine: float, pitch_hint_deg: float
) -> np.ndarray | None:
    """World up for level glasses (no roll) such that the marker normal ``n_cam`` makes the given
    cosine with it: -n_y cos p - n_z sin p = c. Of the two pitches the one nearer the hint; None if
    no level camera agrees."""
    a, b = -float(n_cam[1]), -float(n_cam[2])
    rho = math.hypot(a, b)
    if rho < 1e-9 or abs(up_cosine) > rho:
        return None
    base, off = math.atan2(b, a), math.acos(up_cosine / rho)
    cands = [math.degrees(base + off), math.degrees(base - off)]
    cands = [((p + 180.0) % 360.0) - 180.0 for p in cands]
    p = min(cands, key=lambda q: abs(q - pitch_hint_deg))
    return world_up_in_camera(p)


def refine_corners_by_edges(
    gray: np.ndarray, corners: np.ndarray, iterations: int = 2
) -> np.ndarray:
    """Sub-pixel marker corners from straight-line fits to the marker's four outer edges.

    OpenCV's corner refinement treats the marker's outer corners like chessboard saddles and
    leaves an inward bias of about 0.3 px on a 50 px marker, which is 0.6% of its apparent size
    and so of every length measured from it. Edges locate far better: along each side, the
    gradient peak across the edge is found to sub-pixel accuracy (parabola through the three
    largest samples), a line is fitted through those points, and adjacent lines are intersected.
    Falls back to the input where an edge is too faint or too short.
    """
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
            centers = offsets[:-1] + 0.125  # position of each finite difference
            last = grad.shape[1] - 1
            # per sample row: the gradient's peak, and whether it is one (strong, not at an end)
            peak_at = np.argmax(grad, axis=1)
            peak = grad[np.arange(len(grad)), peak_at]
            keep = ~(peak < 4.0) & (peak_at != 0) & (peak_at != last)
            # the peak's extent: the run of differences above a fifth of it (float32, as the
            # scalar comparisons g[k] > 0.2 * g[j] made it), walked in plain Python floats
            above = (grad > (0.2 * peak)[:, None]).tolist()
            rows = np.flatnonzero(keep)
            if len(rows) < 4:
                return np.asarray(corners, dtype=np.float64).reshape(4, 2)
            los, runs = [], []
            for i in rows.tolist():
                up_i, j = above[i], int(peak_at[i])
                lo, hi = j, j
                while lo > 0 and up_i[lo - 1]:
                    lo -= 1
                while hi < last and up_i[hi + 1]:
                    hi += 1
                los.append(lo)
                runs.append(hi + 1 - lo)
            # centroid of the gradient peak: unbiased for blurred and for hard steps alike; the
            # rows whose peaks are equally long summed together (a row sum over the last axis
            # adds in the order a sum of the row alone does: tests/detect/test_marker_solver.py)
            lo_a, run_a = np.array(los), np.array(runs)
            s_off = np.empty(len(rows))
            for length in np.unique(run_a).tolist():
                sel = np.flatnonzero(run_a == length)
                cols = lo_a[sel, None] + np.arange(length)
                w = grad[rows[sel, None], cols]
                s_off[sel] = np.sum(w * centers[cols], axis=1) / np.sum(w, axis=1)
            e = pts[rows] + s_off[:, None] * n[None, :]
            mu = e.mean(axis=0)
            _, _, vt = np.linalg.svd(e - mu)
            lines.append((mu, vt[0]))
        new = np.empty_like(c)
        for k in range(4):
            (p1, d1), (p2, d2) = (
                lines[k - 1],
                lines[k],
            )  # side k-1 ends at corner k, side k starts there
            m = np.column_stack([d1, -d2])
            if abs(np.linalg.det(m)) < 1e-6:
                return np.asarray(corners, dtype=np.float64).reshape(4, 2)
            st = np.linalg.solve(m, p2 - p1)
            new[k] = p1 + st[0] * d1
        if (
            np.max(np.abs(new - c)) > 3.0
        ):  # a refinement that jumps this far has locked onto clutter
            return np.asarray(corners, dtype=np.float64).reshape(4, 2)
        c = new
    return c


def levenberg_marquardt(
    fun, x0: np.ndarray, scale: np.ndarray, max_iter: int = 100, tol: float = 1e-10
) -> np.ndarray | None:
    """The x near ``x0`` minimising ``|fun(x)|^2`` (a small dense problem: the marker pose's six
    parameters), by Levenberg-Marquardt in the variables scaled by ``scale``, with central
    difference Jacobians; None when it does not converge. Written here rather than taken from
    scipy.optimize, whose import costs more than a cold `visgrasp run`'s whole marker stage."""
    x = np.asarray(x0, dtype=float).copy()
    scale = np.asarray(scale, dtype=float)
    r = np.asarray(fun(x), dtype=float)
    cost = float(r @ r)
    if not math.isfinite(cost):
        return None
    damping = 1e-3
    for _ in range(max_iter):
        jac = np.empty((r.size, x.size))
        for j in range(x.size):  # central differences, in the scaled variables
            step = np.zeros_like(x)
            step[j] = 1e-6 * scale[j]
            diff = np.asarray(fun(x + step), dtype=float) - np.asarray(fun(x - step), dtype=float)
            jac[:, j] = diff / 2e-6
        grad = jac.T @ r
        if float(np.max(np.abs(grad))) <= tol * max(1.0, cost):
            return x
        normal = jac.T @ jac
        diag = np.maximum(np.diag(normal), 1e-12)
        while True:
            try:
                dz = np.linalg.solve(normal + damping * np.diag(diag), -grad)
            except np.linalg.LinAlgError:
                return None
            x_new = x + scale * dz
            r_new = np.asarray(fun(x_new), dtype=float)
            cost_new = float(r_new @ r_new)
            if math.isfinite(cost_new) and cost_new <= cost:
                break
            damping *= 10.0
            if damping > 1e12:  # no downhill step left: x is the minimum to this precision
                return x
        done = cost - cost_new <= tol * cost or float(np.max(np.abs(dz))) <= tol
        x, r, cost = x_new, r_new, cost_new
        damping = max(damping / 10.0, 1e-12)
        if done:
            return x
    return None


# Two IPPE poses refined towards level glasses (`MarkerDetector._refine_level`) that end within
# this many degrees of each other are one pose; otherwise the one whose refined cost
# (`_level_cost`, -2 log likelihood) is lower by more than the margin wins (a likelihood ratio of
# e^(margin / 2) = 20).
AMBIGUITY_MERGE_DEG = 1.0
AMBIGUITY_COST_MARGIN = 6.0


def _rotation_deg(rvec_a, rvec_b) -> float:
    """The angle (deg) of the rotation between two poses' orientations."""
    ra = cv2.Rodrigues(np.asarray(rvec_a, float))[0]
    rb = cv2.Rodrigues(np.asarray(rvec_b, float))[0]
    c = (float(np.trace(ra.T @ rb)) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(c, -1.0, 1.0))))


@dataclass(frozen=True)
class _PoseCandidate:
    rvec: np.ndarray
    tvec: np.ndarray
    error_px: float


class MarkerDetector:
    """Finds the glove's marker and estimates its pose (the marker stage).

    >>> from visgrasp.config import ArucoConfig
    >>> MarkerDetector(ArucoConfig(), Camera.paper_default()).config.side_cm
    2.0
    """

    def __init__(self, config: ArucoConfig | None = None, camera: Camera | None = None) -> None:
        self.config = config or ArucoConfig()
        self.camera = camera or Camera.paper_default()
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 4
        params.cornerRefinementMinAccuracy = 0.01
        self._dictionary = aruco_dictionary(self.config.dictionary)
        self._detector = cv2.aruco.ArucoDetector(self._dictionary, params)
        self._object_points = marker_object_points(self.config.side_cm)

    # ------------------------------------------------------------------------------- marker
    def detect_marker(
        self,
        image_bgr: np.ndarray,
        imu: ImuReading | None = None,
        camera: Camera | None = None,
        roi_xyxy: tuple[int, int, int, int] | None = None,
    ) -> MarkerPose:
        """Find the configured marker and estimate its pose; raises NoMarker/MultipleMarkers/MarkerError.

        ``roi_xyxy`` searches only that region of the image (corners are still full-image pixels;
        ArUco's search is local, so a marker well inside the region gets the same corners).
        """
        cam = camera or self.camera
        gray = image_bgr if image_bgr.ndim == 2 else cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY)
        if roi_xyxy is None:
            corners, ids, _ = self._detector.detectMarkers(gray)
        else:
            rx0, ry0 = max(0, int(roi_xyxy[0])), max(0, int(roi_xyxy[1]))
            corners, ids, _ = self._detector.detectMarkers(
                np.ascontiguousarray(gray[ry0 : int(roi_xyxy[3]), rx0 : int(roi_xyxy[2])])
            )
            offset = np.array([rx0, ry0], dtype=np.float32)
            corners = tuple(np.asarray(c) + offset for c in corners)
        if ids is None or len(ids) == 0:
            raise NoMarkerError(
                f"no ArUco marker of {self.config.dictionary} found in the image "
                "(is the glove's marker in view and well lit?)"
            )
        visible_ids = ids.ravel().tolist()
        found = list(zip(visible_ids, corners))
        if self.config.marker_id is not None:
            found = [(i, c) for i, c in found if i == self.config.marker_id]
            if not found:
                raise NoMarkerError(
                    f"marker id {self.config.marker_id} not found; visible "
                    f"{self.config.dictionary} ids: {sorted(visible_ids)}"
                )
        if len(found) > 1:
            which = sorted(i for i, _ in found)
            raise MultipleMarkersError(
                f"{len(found)} markers visible (ids {which}); set aruco.marker_id to the glove's marker"
            )
        marker_id, c = found[0]
        img_pts = c.reshape(4, 2).astype(np.float64)
        if self.config.corner_refinement == "edges":
            img_pts = refine_corners_by_edges(gray, img_pts)
        side_px = float(np.mean(np.linalg.norm(img_pts - np.roll(img_pts, 1, axis=0), axis=1)))
        if side_px < self.config.min_marker_side_px:
            raise MarkerError(
                f"marker {marker_id} is only {side_px:.1f} px wide (minimum "
                f"{self.config.min_marker_side_px} px): too far or too small for a reliable pose"
            )
        return self.pose_from_corners(img_pts, int(marker_id), imu=imu, camera=cam)

    def find_marker_roi(
        self, gray: np.ndarray, scale: float = 0.5, margin_px: int = 48
    ) -> tuple[int, int, int, int] | None:
        """Where the one marker is, from a search on the frame downscaled by ``scale``: a full-resolution
        region around it, or None when that search does not find exactly one marker (then search it all)."""
        small = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        corners, ids, _ = self._detector.detectMarkers(small)
        if ids is None or len(ids) != 1:
            return None
        pts = corners[0].reshape(4, 2) / scale
        side = float(np.linalg.norm(pts[0] - pts[1]))
        m = max(margin_px, side)
        x0, y0 = pts.min(axis=0) - m
        x1, y1 = pts.max(axis=0) + m
        return (
            int(max(0, x0)),
            int(max(0, y0)),
            int(min(gray.shape[1], x1 + 1)),
            int(min(gray.shape[0], y1 + 1)),
        )

    def _solve(self, img_pts: np.ndarray, cam: Camera) -> list[_PoseCandidate]:
        ok, rvecs, tvecs, errs = cv2.solvePnPGeneric(
            self._object_points,
            img_pts.reshape(-1, 1, 2),
            cam.K,
            cam.dist,
            flags=cv2.SOLVEPNP_IPPE_SQUARE,
        )
        if not ok or len(rvecs) == 0:
            raise MarkerError("marker pose could not be solved (degenerate corners)")
        cands = [
            _PoseCandidate(
                np.asarray(r, float).ravel(), np.asarray(t, float).ravel(), float(np.ravel(e)[0])
            )
            for r, t, e in zip(rvecs, tvecs, errs)
        ]
        # IPPE can return nan for an exactly symmetric view (seen at a marker facing the glasses)
        cands = [
            p
            for p in cands
            if np.all(np.isfinite(p.rvec))
            and np.all(np.isfinite(p.tvec))
            and np.isfinite(p.error_px)
        ]
        if not cands or min(p.error_px for p in cands) > 1.0:
            # IPPE degenerates for an exactly fronto-parallel, centred square; SQPnP does not.
            ok2, r2, t2 = cv2.solvePnP(
                self._object_points,
                img_pts.reshape(-1, 1, 2),
                cam.K,
                cam.dist,
                flags=cv2.SOLVEPNP_SQPNP,
            )
            if ok2:
                proj, _ = cv2.projectPoints(self._object_points, r2, t2, cam.K, cam.dist)
                err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img_pts) ** 2, axis=1))))
                cands.append(_PoseCandidate(r2.ravel(), t2.ravel(), err))
        if not cands:
            raise MarkerError("marker pose could not be solved (degenerate corners)")
        # Poses that put the marker behind the camera or facing away from it are not physical.
        cands = [
            p for p in cands if p.tvec[2] > 0 and cv2.Rodrigues(p.rvec)[0][:, 2] @ p.tvec < 0
        ] or cands
        return sorted(cands, key=lambda p: p.error_px)

    @staticmethod
    def expected_up_cosine(imu: ImuReading) -> float:
        """cos of the angle between the marker normal and world up implied by the IMU (1: facing up)."""
        n_world = imu.rotation_world_from_glove() @ MARKER_NORMAL_GLOVE
        return float(n_world[2])

    def pose_from_corners(
        self,
        img_pts: np.ndarray,
        marker_id: int,
        imu: ImuReading | None = None,
        camera: Camera | None = None,
    ) -> MarkerPose:
        """Pose from four detected corners, resolving the IPPE ambiguity with an orientation prior.

        Both IPPE solutions often reproject within a fraction of a pixel, and the lower error is
        not reliably the true pose for small markers. When the errors do not separate clearly and an
        IMU reading is given, the pose whose normal points as far 'up' in the world as the glove's
        orientation says wins; otherwise the lower error is kept and the pose is flagged ambiguous,
        which widens the size uncertainty to cover both solutions.
        """
        cam = camera or self.camera
        cfg = self.config
        cands = self._solve(img_pts, cam)
        best = cands[0]
        alt = cands[1] if len(cands) > 1 else None
        choice, ambiguous = "lowest-reprojection", False
        ups = {}
        source = "config"
        if imu is not None:
            source = "imu"
            for p in cands[:2]:
                ups[id(p)] = camera_up_from_imu(
                    cv2.Rodrigues(p.rvec)[0], imu, cfg.marker_mount_yaw_deg
                )
        if alt is not None:
            separated = alt.error_px > max(
                cfg.ambiguity_error_ratio * best.error_px, cfg.ambiguity_min_error_px
            )
            if not separated and not (cfg.use_orientation_prior and imu is not None):
                ambiguous, choice = True, "ambiguous-lowest-reprojection"
            elif not separated and imu is not None:  # (the branch above took imu None)
                # each pose, with the glove's full orientation, implies where the glasses look:
                # the one with level, plausibly pitched glasses wins
                s_best, s_alt = (
                    self._implausibility(ups[id(best)]),
                    self._implausibility(ups[id(alt)]),
                )
                if min(s_best, s_alt) > cfg.max_camera_roll_deg:
                    # neither makes sense (the mounting is not the configured one): fall back on
                    # what does not depend on it, the marker normal's elevation, seen by level
                    # glasses pitched as configured
                    up_cfg, want = (
                        world_up_in_camera(cfg.camera_pitch_down_deg),
                        self.expected_up_cosine(imu),
                    )
                    s_best, s_alt = (
                        abs(float(cv2.Rodrigues(p.rvec)[0][:, 2] @ up_cfg) - want)
                        for p in (best, alt)
                    )
                    margin = cfg.ambiguity_prior_margin
                else:
                    margin = cfg.ambiguity_prior_margin_deg
                if abs(s_best - s_alt) > margin:
                    if s_alt < s_best:
                        best, alt = alt, best
                    choice = "orientation-prior"
                else:
                    ambiguous = True
                    choice = "ambiguous-lowest-reprojection"
        if (
            imu is not None
            and cfg.refine_below_tilt_deg > 0
            and _tilt_deg(best.rvec, best.tvec) < cfg.refine_below_tilt_deg
        ):
            best = self._refine_level(best, img_pts, cam, imu)
            ups[id(best)] = camera_up_from_imu(
                cv2.Rodrigues(best.rvec)[0], imu, cfg.marker_mount_yaw_deg
            )
            if ambiguous and alt is not None:
                # the glove's full orientation and level glasses, refined from either IPPE pose:
                # when both end in the same pose (a marker seen nearly face-on, whose two IPPE
                # poses are two guesses at one poorly fixed tilt) or one fits the corners and the
                # level-glasses prior clearly better, the ambiguity is settled
                alt_r = self._refine_level(alt, img_pts, cam, imu)
                apart = _rotation_deg(best.rvec, alt_r.rvec)
                c_best, c_alt = (self._level_cost(p, img_pts, cam, imu) for p in (best, alt_r))
                if apart < AMBIGUITY_MERGE_DEG or abs(c_best - c_alt) > AMBIGUITY_COST_MARGIN:
                    if apart >= AMBIGUITY_MERGE_DEG and c_alt < c_best:
                        best, alt = alt_r, best
                        ups[id(best)] = camera_up_from_imu(
                            cv2.Rodrigues(best.rvec)[0], imu, cfg.marker_mount_yaw_deg
                        )
                    ambiguous, choice = False, "orientation-prior-refined"
        up_best = ups.get(id(best)) if imu is not None else None
        up_alt = ups.get(id(alt)) if (imu is not None and alt is not None) else None
        if (
            imu is not None
            and up_best is not None
            and (  # (up_best is None whenever imu is)
                abs(camera_roll_pitch_deg(up_best)[0]) > cfg.max_camera_roll_deg
            )
        ):
            # the full orientation says the glasses are rolled far over: more likely the marker's
            # mounting differs from the config. Keep only what does not depend on it: the marker
            # normal is the glove's z axis, whose elevation the IMU knows.
            c = self.expected_up_cosine(imu)
            fb = [
                camera_up_from_normal(cv2.Rodrigues(p.rvec)[0][:, 2], c, cfg.camera_pitch_down_deg)
                if p is not None
                else None
                for p in (best, alt)
            ]
            up_best, up_alt = fb
            source = "imu-normal" if up_best is not None else "config"
        if up_best is None:
            up_best = world_up_in_camera(cfg.camera_pitch_down_deg)
        if up_alt is None and alt is not None:
            up_alt = up_best
        if best.error_px > self.config.max_reprojection_px:
            raise MarkerError(
                f"marker pose reprojection error {best.error_px:.2f} px exceeds "
                f"{self.config.max_reprojection_px} px: corners are unreliable (blur, occlusion?)"
            )
        center = img_pts.mean(axis=0)
        return MarkerPose(
            marker_id=marker_id,
            dictionary=self.config.dictionary,
            side_cm=self.config.side_cm,
            corners_px=tuple(tuple(map(float, p)) for p in img_pts),
            center_px=(float(center[0]), float(center[1])),
            rvec=tuple(map(float, best.rvec)),
            tvec_cm=tuple(map(float, best.tvec)),
            reprojection_error_px=best.error_px,
            tilt_deg=_tilt_deg(best.rvec, best.tvec),
            alternative_rvec=None if alt is None else tuple(map(float, alt.rvec)),
            alternative_tvec_cm=None if alt is None else tuple(map(float, alt.tvec)),
            alternative_reprojection_error_px=None if alt is None else alt.error_px,
            ambiguous=ambiguous,
            pose_choice=choice,
            world_up_cam=tuple(map(float, up_best)),
            alternative_world_up_cam=None if up_alt is None else tuple(map(float, up_alt)),
            world_up_source=source,
        )

    def _level_residual(
        self,
        x: np.ndarray,
        img_pts: np.ndarray,
        cam: Camera,
        imu: ImuReading,
        r_world_marker: np.ndarray | None = None,
    ) -> np.ndarray:
        """The residuals of pose ``x`` (rvec, tvec) that `_refine_level` minimises: the corners'
        (over corner_noise_px) and the camera roll it implies with the IMU (over
        camera_roll_std_deg). ``r_world_marker``: `marker_in_world` of the IMU, if made already."""
        cfg = self.config
        proj, _ = cv2.projectPoints(self._object_points, x[:3], x[3:], cam.K, cam.dist)
        r_px = (proj.reshape(-1, 2) - img_pts).ravel() / max(cfg.corner_noise_px, 1e-3)
        if r_world_marker is None:
            r_world_marker = marker_in_world(imu, cfg.marker_mount_yaw_deg)
        up = camera_up_from_marker_in_world(cv2.Rodrigues(x[:3])[0], r_world_marker)
        return np.append(r_px, _camera_roll_deg(up) / cfg.camera_roll_std_deg)

    def _refine_level(
        self, cand: _PoseCandidate, img_pts: np.ndarray, cam: Camera, imu: ImuReading
    ) -> _PoseCandidate:
        """The pose that fits the corners (to corner_noise_px) with the least camera roll implied
        by it and the IMU (to camera_roll_std_deg): a nearly face-on marker's tilt is poorly fixed
        by its corners, and level glasses are the likelier explanation within that freedom."""
        x0 = np.concatenate([cand.rvec, cand.tvec])
        r_wm = marker_in_world(imu, self.config.marker_mount_yaw_deg)  # the same at every pose
        x = levenberg_marquardt(
            lambda x: self._level_residual(x, img_pts, cam, imu, r_wm),
            x0,
            np.array([0.01, 0.01, 0.01, 0.1, 0.1, 1.0]),
        )
        if x is None:
            return cand
        proj, _ = cv2.projectPoints(self._object_points, x[:3], x[3:], cam.K, cam.dist)
        err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img_pts) ** 2, axis=1))))
        return _PoseCandidate(x[:3].copy(), x[3:].copy(), err)

    def _level_cost(
        self, cand: _PoseCandidate, img_pts: np.ndarray, cam: Camera, imu: ImuReading
    ) -> float:
        """`_refine_level`'s objective at a pose: its squared residuals summed (-2 log of the
        likelihood, up to a constant)."""
        r = self._level_residual(np.concatenate([cand.rvec, cand.tvec]), img_pts, cam, imu)
        return float(r @ r)

    def _implausibility(self, up_cam: np.ndarray) -> float:
        """Degrees by which glasses seeing world up as ``up_cam`` are rolled or pitched out of range."""
        roll, pitch = camera_roll_pitch_deg(up_cam)
        lo, hi = self.config.camera_pitch_range_deg
        return math.hypot(roll, max(0.0, lo - pitch, pitch - hi))

    def marker_warnings(self, marker: MarkerPose) -> list[str]:
        out = []
        lo, hi = self.config.expected_tilt_deg
        if not lo <= marker.tilt_deg <= hi:
            out.append(
                f"marker tilt {marker.tilt_deg:.0f} deg is outside the expected {lo:.0f}-{hi:.0f} deg: size may be off"
            )
        if marker.ambiguous:
            out.append(
                "marker pose is ambiguous (two IPPE solutions fit equally well and the orientation "
                "prior cannot tell them apart); the size uncertainty includes both"
            )
        if marker.world_up_source == "config":
            out.append(
                f"no IMU reading: world up assumed from glasses level in roll and pitched down "
                f"{self.config.camera_pitch_down_deg:.0f} deg (aruco.camera_pitch_down_deg); "
                "the size uncertainty is wider"
            )
        elif marker.world_up_source == "imu-normal":
            out.append(
                "the glove orientation and the marker pose imply glasses rolled more than "
                f"{self.config.max_camera_roll_deg:.0f} deg (is aruco.marker_mount_yaw_deg right?); "
                "world up taken from the marker normal's elevation with level glasses"
            )
        return out


def locate_marker(
    finder,
    img: np.ndarray,
    imu: ImuReading | None,
    camera: Camera,
    coarse_scale: float | None = 0.5,
    roi: tuple[int, int, int, int] | None = None,
) -> MarkerPose:
    """The marker stage's search: first on the frame downscaled by ``coarse_scale`` (the same
    corners as a full-frame search at a fraction of its cost: docs/benchmarks.md), then read at
    full resolution in the region found; or in ``roi`` when given. Whatever the region misses,
    the full-frame search decides, with its own error. ``finder`` is a `MarkerDetector` or any
    object with ``detect_marker`` (``find_marker_roi`` optional)."""
    if roi is None and coarse_scale is not None and hasattr(finder, "find_marker_roi"):
        gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        roi = finder.find_marker_roi(gray, coarse_scale)
        img = gray
    if roi is not None:
        try:
            return finder.detect_marker(img, imu=imu, camera=camera, roi_xyxy=roi)
        except MarkerError:
            pass  # not (only) there: the full-frame search decides, with its own error
    return finder.detect_marker(img, imu=imu, camera=camera)
