"""The glove's ArUco marker: detection, pose (IPPE with the planar ambiguity resolved), target
selection (Eq. 4-5) and the target's size in the marker plane (Eq. 6-9), with uncertainty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Camera
from ..config import ArucoConfig, SizingConfig
from ..errors import (
    ConfigError,
    MarkerError,
    MultipleMarkersError,
    NoMarkerError,
    NoTargetError,
    SizingError,
)
from ..records import Detection, ImuReading, MarkerPose, ObjectSize, TargetSelection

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


def world_up_in_camera(camera_pitch_down_deg: float) -> np.ndarray:
    """World 'up' in the OpenCV camera frame for glasses with no roll, pitched down by the angle."""
    p = math.radians(camera_pitch_down_deg)
    return np.array([0.0, -math.cos(p), -math.sin(p)])


def marker_in_glove(mount_yaw_deg: float) -> np.ndarray:
    """Rotation marker frame -> glove frame: the marker turned about the common z by the angle."""
    a = math.radians(mount_yaw_deg)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def camera_up_from_imu(rmat_cam_marker: np.ndarray, imu: ImuReading, mount_yaw_deg: float) -> np.ndarray:
    """World up in the camera frame from a marker pose and the glove's IMU.

    R_world_cam = R_world_glove . R_glove_marker . R_marker_cam, so up_cam = R_world_cam^T e_z.
    """
    r_world_cam = imu.rotation_world_from_glove() @ marker_in_glove(mount_yaw_deg) @ np.asarray(rmat_cam_marker).T
    up = r_world_cam.T @ np.array([0.0, 0.0, 1.0])
    return up / np.linalg.norm(up)


def camera_roll_pitch_deg(up_cam: np.ndarray) -> tuple[float, float]:
    """(roll, pitch down) of glasses whose camera sees world up as ``up_cam`` (OpenCV frame)."""
    u = np.asarray(up_cam, float) / np.linalg.norm(up_cam)
    return math.degrees(math.atan2(u[0], -u[1])), math.degrees(math.asin(float(np.clip(-u[2], -1.0, 1.0))))


def camera_up_from_normal(n_cam: np.ndarray, up_cosine: float, pitch_hint_deg: float) -> np.ndarray | None:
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


def refine_corners_by_edges(gray: np.ndarray, corners: np.ndarray, iterations: int = 2) -> np.ndarray:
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
                img, samp[..., 0].astype(np.float32), samp[..., 1].astype(np.float32),
                interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE,
            )
            grad = np.abs(np.diff(prof, axis=1))
            edge_pts = []
            centers = offsets[:-1] + 0.125  # position of each finite difference
            for i in range(grad.shape[0]):
                g = grad[i]
                j = int(np.argmax(g))
                if g[j] < 4.0 or j == 0 or j == g.size - 1:
                    continue
                # centroid of the gradient peak: unbiased for blurred and for hard steps alike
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
            (p1, d1), (p2, d2) = lines[k - 1], lines[k]  # side k-1 ends at corner k, side k starts there
            m = np.column_stack([d1, -d2])
            if abs(np.linalg.det(m)) < 1e-6:
                return np.asarray(corners, dtype=np.float64).reshape(4, 2)
            st = np.linalg.solve(m, p2 - p1)
            new[k] = p1 + st[0] * d1
        if np.max(np.abs(new - c)) > 3.0:  # a refinement that jumps this far has locked onto clutter
            return np.asarray(corners, dtype=np.float64).reshape(4, 2)
        c = new
    return c


@dataclass(frozen=True)
class _PoseCandidate:
    rvec: np.ndarray
    tvec: np.ndarray
    error_px: float


def pixels_to_marker_plane(pts_px: np.ndarray, marker: MarkerPose, camera: Camera) -> np.ndarray:
    """Intersect the viewing rays of pixel points (N,2) with the marker plane.

    Returns the points in the marker frame (N,3), cm; z is ~0 by construction.
    """
    return _to_marker_plane(
        np.asarray(pts_px, dtype=np.float64).reshape(-1, 2),
        np.asarray(marker.rvec, dtype=np.float64),
        np.asarray(marker.tvec_cm, dtype=np.float64),
        camera,
    )


def _to_marker_plane(pts_px: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, camera: Camera) -> np.ndarray:
    rmat, _ = cv2.Rodrigues(rvec)
    pc = camera.backproject_to_plane(pts_px, tvec, rmat[:, 2])
    return (pc - tvec) @ rmat  # p_m = R^T (p_c - t), Eq. 8


def _fronto_to_marker(pts_px: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, camera: Camera) -> np.ndarray:
    """The paper's Eq. 6-8 literally: back-project at the marker depth d_z, then into the marker frame."""
    rmat, _ = cv2.Rodrigues(rvec)
    pc = camera.backproject_at_depth(pts_px, float(tvec[2]))
    return (pc - tvec) @ rmat


WORLD_POSE_MARGIN = 0.004  # unexplained share of the mask by which one IPPE pose must beat the other


def _box_mask(bbox_xyxy, camera: Camera) -> np.ndarray:
    """A detector box as a filled silhouette, for the world fits."""
    x0, y0, x1, y1 = (float(v) for v in bbox_xyxy)
    m = np.zeros((camera.height, camera.width), bool)
    m[max(0, int(round(y0))) : int(round(y1)), max(0, int(round(x0))) : int(round(x1))] = True
    return m


class ArucoSizer:
    """Finds the glove's marker, picks the target next to it and measures the target in cm.

    >>> from visgrasp.config import ArucoConfig
    >>> sizer = ArucoSizer(ArucoConfig(), Camera.paper_default())
    >>> sizer.config.side_cm
    2.0
    """

    def __init__(
        self,
        config: ArucoConfig | None = None,
        camera: Camera | None = None,
        sizing: SizingConfig | None = None,
    ) -> None:
        self.config = config or ArucoConfig()
        self.camera = camera or Camera.paper_default()
        self.sizing = sizing or SizingConfig()
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 4
        params.cornerRefinementMinAccuracy = 0.01
        self._dictionary = aruco_dictionary(self.config.dictionary)
        self._detector = cv2.aruco.ArucoDetector(self._dictionary, params)
        self._object_points = marker_object_points(self.config.side_cm)

    # ------------------------------------------------------------------------------- marker
    def detect_marker(
        self, image_bgr: np.ndarray, imu: ImuReading | None = None, camera: Camera | None = None,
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
            corners, ids, _ = self._detector.detectMarkers(np.ascontiguousarray(gray[ry0:int(roi_xyxy[3]), rx0:int(roi_xyxy[2])]))
            corners = tuple(c + np.float32([rx0, ry0]) for c in corners)
        if ids is None or len(ids) == 0:
            raise NoMarkerError(
                f"no ArUco marker of {self.config.dictionary} found in the image "
                "(is the glove's marker in view and well lit?)"
            )
        ids = ids.ravel().tolist()
        found = list(zip(ids, corners))
        if self.config.marker_id is not None:
            found = [(i, c) for i, c in found if i == self.config.marker_id]
            if not found:
                raise NoMarkerError(
                    f"marker id {self.config.marker_id} not found; visible {self.config.dictionary} ids: {sorted(ids)}"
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

    def find_marker_roi(self, gray: np.ndarray, scale: float = 0.5, margin_px: int = 48) -> tuple[int, int, int, int] | None:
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
        return int(max(0, x0)), int(max(0, y0)), int(min(gray.shape[1], x1 + 1)), int(min(gray.shape[0], y1 + 1))

    def _solve(self, img_pts: np.ndarray, cam: Camera) -> list[_PoseCandidate]:
        ok, rvecs, tvecs, errs = cv2.solvePnPGeneric(
            self._object_points, img_pts.reshape(-1, 1, 2), cam.K, cam.dist,
            flags=cv2.SOLVEPNP_IPPE_SQUARE,
        )
        if not ok or len(rvecs) == 0:
            raise MarkerError("marker pose could not be solved (degenerate corners)")
        cands = [
            _PoseCandidate(np.asarray(r, float).ravel(), np.asarray(t, float).ravel(), float(np.ravel(e)[0]))
            for r, t, e in zip(rvecs, tvecs, errs)
        ]
        if min(p.error_px for p in cands) > 1.0:
            # IPPE degenerates for an exactly fronto-parallel, centred square; SQPnP does not.
            ok2, r2, t2 = cv2.solvePnP(
                self._object_points, img_pts.reshape(-1, 1, 2), cam.K, cam.dist, flags=cv2.SOLVEPNP_SQPNP
            )
            if ok2:
                proj, _ = cv2.projectPoints(self._object_points, r2, t2, cam.K, cam.dist)
                err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img_pts) ** 2, axis=1))))
                cands.append(_PoseCandidate(r2.ravel(), t2.ravel(), err))
        # Poses that put the marker behind the camera or facing away from it are not physical.
        cands = [p for p in cands if p.tvec[2] > 0 and cv2.Rodrigues(p.rvec)[0][:, 2] @ p.tvec < 0] or cands
        return sorted(cands, key=lambda p: p.error_px)

    @staticmethod
    def expected_up_cosine(imu: ImuReading) -> float:
        """cos of the angle between the marker normal and world up implied by the IMU (1: facing up)."""
        n_world = imu.rotation_world_from_glove() @ MARKER_NORMAL_GLOVE
        return float(n_world[2])

    def pose_from_corners(
        self, img_pts: np.ndarray, marker_id: int, imu: ImuReading | None = None, camera: Camera | None = None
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
                ups[id(p)] = camera_up_from_imu(cv2.Rodrigues(p.rvec)[0], imu, cfg.marker_mount_yaw_deg)
        if alt is not None:
            separated = alt.error_px > max(cfg.ambiguity_error_ratio * best.error_px, cfg.ambiguity_min_error_px)
            if not separated and not (cfg.use_orientation_prior and imu is not None):
                ambiguous, choice = True, "ambiguous-lowest-reprojection"
            elif not separated:
                # each pose, with the glove's full orientation, implies where the glasses look:
                # the one with level, plausibly pitched glasses wins
                s_best, s_alt = self._implausibility(ups[id(best)]), self._implausibility(ups[id(alt)])
                if min(s_best, s_alt) > cfg.max_camera_roll_deg:
                    # neither makes sense (the mounting is not the configured one): fall back on
                    # what does not depend on it, the marker normal's elevation, seen by level
                    # glasses pitched as configured
                    up_cfg, want = world_up_in_camera(cfg.camera_pitch_down_deg), self.expected_up_cosine(imu)
                    s_best, s_alt = (abs(float(cv2.Rodrigues(p.rvec)[0][:, 2] @ up_cfg) - want) for p in (best, alt))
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
        if imu is not None and cfg.refine_below_tilt_deg > 0 and _tilt_deg(best.rvec, best.tvec) < cfg.refine_below_tilt_deg:
            best = self._refine_level(best, img_pts, cam, imu)
            ups[id(best)] = camera_up_from_imu(cv2.Rodrigues(best.rvec)[0], imu, cfg.marker_mount_yaw_deg)
        up_best = ups.get(id(best)) if imu is not None else None
        up_alt = ups.get(id(alt)) if (imu is not None and alt is not None) else None
        if up_best is not None and abs(camera_roll_pitch_deg(up_best)[0]) > cfg.max_camera_roll_deg:
            # the full orientation says the glasses are rolled far over: more likely the marker's
            # mounting differs from the config. Keep only what does not depend on it: the marker
            # normal is the glove's z axis, whose elevation the IMU knows.
            c = self.expected_up_cosine(imu)
            fb = [camera_up_from_normal(cv2.Rodrigues(p.rvec)[0][:, 2], c, cfg.camera_pitch_down_deg)
                  if p is not None else None for p in (best, alt)]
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

    def _refine_level(self, cand: _PoseCandidate, img_pts: np.ndarray, cam: Camera, imu: ImuReading) -> _PoseCandidate:
        """The pose that fits the corners (to corner_noise_px) with the least camera roll implied
        by it and the IMU (to camera_roll_std_deg): a nearly face-on marker's tilt is poorly fixed
        by its corners, and level glasses are the likelier explanation within that freedom."""
        from scipy.optimize import least_squares

        cfg = self.config
        sig_px = max(cfg.corner_noise_px, 1e-3)

        def resid(x):
            proj, _ = cv2.projectPoints(self._object_points, x[:3], x[3:], cam.K, cam.dist)
            r_px = (proj.reshape(-1, 2) - img_pts).ravel() / sig_px
            up = camera_up_from_imu(cv2.Rodrigues(x[:3])[0], imu, cfg.marker_mount_yaw_deg)
            return np.append(r_px, camera_roll_pitch_deg(up)[0] / cfg.camera_roll_std_deg)

        x0 = np.concatenate([cand.rvec, cand.tvec])
        sol = least_squares(resid, x0, method="lm", x_scale=np.array([0.01, 0.01, 0.01, 0.1, 0.1, 1.0]))
        if not sol.success:
            return cand
        proj, _ = cv2.projectPoints(self._object_points, sol.x[:3], sol.x[3:], cam.K, cam.dist)
        err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img_pts) ** 2, axis=1))))
        return _PoseCandidate(sol.x[:3].copy(), sol.x[3:].copy(), err)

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

    # ------------------------------------------------------------------------------- target
    def selection_distances(self, detections: list[Detection], marker: MarkerPose) -> list[float]:
        """Eq. 4 with the signs made penalties (docs/decisions.md):

        d_n = w0 * s * (x_s - x_m) + w1 * (y_m - y_s) + ||s_n - s_m||, where s = +1 for a
        right-handed glove (objects right of the marker, on the thumb side, are penalised) and
        -1 for a left-handed one; image y grows downwards, so y_m - y_s > 0 means 'above'.
        """
        xm, ym = marker.center_px
        side = 1.0 if self.config.handedness == "right" else -1.0
        out = []
        for det in detections:
            xs, ys = det.center
            dist = math.hypot(xs - xm, ys - ym)
            out.append(self.config.w0 * side * (xs - xm) + self.config.w1 * (ym - ys) + dist)
        return out

    def select_target(self, detections: list[Detection], marker: MarkerPose) -> TargetSelection:
        """Eq. 5: the detection with the smallest weighted distance; ties go to the higher score."""
        if not detections:
            raise NoTargetError("marker found but no graspable object was detected in the image")
        dists = self.selection_distances(detections, marker)
        order = sorted(range(len(detections)), key=lambda i: (round(dists[i], 6), -detections[i].score, i))
        idx = order[0]
        limit = self.config.max_target_distance_px
        if limit is not None:
            xs, ys = detections[idx].center
            if math.hypot(xs - marker.center_px[0], ys - marker.center_px[1]) > limit:
                raise NoTargetError(
                    f"no object within {limit:.0f} px of the marker (nearest is farther away)"
                )
        return TargetSelection(
            index=idx, target=detections[idx], distances=dists,
            w0=self.config.w0, w1=self.config.w1, handedness=self.config.handedness,
        )

    # ------------------------------------------------------------------------------- size
    def measure(
        self,
        target: Detection,
        marker: MarkerPose,
        mask: np.ndarray | None = None,
        camera: Camera | None = None,
        plane: str | None = None,
        n_samples: int = 48,
        seed: int = 0,
    ) -> ObjectSize:
        """Width and height of the target, cm, with a 1-sigma uncertainty.

        With the mask method (and ``sizing.world_fit_boxes`` for boxes), a category of
        `mask_sizing.WORLD_SHAPES` and no plane asked for, this is `measure_world`: the object's own
        dimensions. Otherwise the target is measured in a plane: ``plane`` (default: the sizing config's) is ``"fronto"`` for the paper's Eq. 6-9 as
        printed (corners at the marker depth, in a plane facing the camera) or ``"marker"`` to
        intersect the box corners' rays with the marker's own plane. With the bbox method the
        box is a quadrilateral in the plane, and each dimension is the shorter of its two opposite
        edges: for an object lying in a tilted plane the bbox touches the object only on its near
        edge, the far edge of the quadrilateral is too long. The uncertainty propagates marker
        corner noise and box-edge noise by Monte Carlo, and adds both IPPE poses when ambiguous.
        """
        cam = camera or self.camera
        explicit_plane = plane or self.sizing.plane
        plane = explicit_plane or ("marker" if self.sizing.method == "mask" else "fronto")
        if plane not in ("marker", "fronto"):
            raise ConfigError(f"plane must be 'marker' or 'fronto', got '{plane}'")
        if self.sizing.world == "on" and explicit_plane is None:  # a plane asked for is measured in
            from .mask_sizing import WORLD_SHAPES

            if target.category in WORLD_SHAPES:
                m = None
                if self.sizing.method == "mask" and (mask is not None or target.mask is not None):
                    m = mask if mask is not None else target.mask.decode()
                elif self.sizing.world_fit_boxes:
                    m = _box_mask(target.bbox_xyxy, cam)
                if m is not None:
                    return self.measure_world(m, target.category, marker, cam)
        if self.sizing.method == "mask" and (mask is not None or target.mask is not None):
            from .mask_sizing import measure_mask

            m = mask if mask is not None else target.mask.decode()
            if plane == "fronto":  # the plane z = d_z facing the camera, as a pose: Eq. 6-7 exactly
                marker = marker.model_copy(update={"rvec": (math.pi, 0.0, 0.0), "ambiguous": False})
            size = measure_mask(m, marker, cam, category=target.category)
            # the marker's scale is known to about corner noise / side length (4 corners averaged)
            c = np.asarray(marker.corners_px, float)
            side_px = float(np.mean(np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1)))
            rel = math.hypot(self.config.corner_noise_px / (side_px * math.sqrt(2.0)), self.sizing.mask_model_rel_std)
            w_std = math.hypot(size.width_std_cm, rel * size.width_cm)
            h_std = math.hypot(size.height_std_cm, rel * size.height_cm)
            if marker.ambiguous and marker.alternative_rvec is not None:
                alt = marker.model_copy(update={"rvec": marker.alternative_rvec, "tvec_cm": marker.alternative_tvec_cm})
                try:
                    other = measure_mask(m, alt, cam, category=target.category)
                    w_std = math.hypot(w_std, (other.width_cm - size.width_cm) / 2.0)
                    h_std = math.hypot(h_std, (other.height_cm - size.height_cm) / 2.0)
                except SizingError:
                    pass
            return size.model_copy(update={"width_std_cm": w_std, "height_std_cm": h_std})
        x0, y0, x1, y1 = target.bbox_xyxy
        if x1 - x0 < 1 or y1 - y0 < 1:
            raise SizingError(f"target box {target.bbox_xyxy} is smaller than one pixel")
        box = np.array([[x0, y1], [x1, y1], [x1, y0], [x0, y0]], dtype=np.float64)  # e, f, g, h
        rvec = np.asarray(marker.rvec, float)
        tvec = np.asarray(marker.tvec_cm, float)
        w, h, corners_m = self._box_size(box, rvec, tvec, cam, plane)

        rmat = cv2.Rodrigues(rvec)[0]
        rng = np.random.default_rng(seed)
        corners_px = np.asarray(marker.corners_px, float)
        samples = []
        for _ in range(n_samples):
            noisy_c = corners_px + rng.normal(0.0, self.config.corner_noise_px, corners_px.shape)
            noisy_b = box + rng.normal(0.0, self.sizing.box_noise_px, box.shape)
            try:
                cand = self._solve(noisy_c, cam)
            except MarkerError:
                continue
            # keep the sample on the same branch of the ambiguity as the chosen pose
            pick = min(cand, key=lambda p: np.linalg.norm(cv2.Rodrigues(p.rvec)[0] - rmat))
            try:
                sw, sh, _ = self._box_size(noisy_b, pick.rvec, pick.tvec, cam, plane)
            except SizingError:
                continue
            samples.append((sw, sh))
        sd = np.std(np.asarray(samples), axis=0) if len(samples) >= 2 else np.array([0.0, 0.0])
        w_std, h_std = float(sd[0]), float(sd[1])
        if marker.ambiguous and marker.alternative_rvec is not None:
            try:
                aw, ah, _ = self._box_size(
                    box, np.asarray(marker.alternative_rvec, float),
                    np.asarray(marker.alternative_tvec_cm, float), cam, plane,
                )
                w_std = math.hypot(w_std, (aw - w) / 2.0)
                h_std = math.hypot(h_std, (ah - h) / 2.0)
            except SizingError:
                pass
        return ObjectSize(
            width_cm=w, height_cm=h, width_std_cm=w_std, height_std_cm=h_std, method="bbox",
            depth_cm=float(tvec[2]), corners_marker_cm=[tuple(map(float, p)) for p in corners_m],
        )

    def measure_world(self, mask: np.ndarray, category: str, marker: MarkerPose, camera: Camera | None = None) -> ObjectSize:
        """The object's own w x h (cm) from its mask, the world's up and the marker (docs/decisions.md).

        Upright categories are fitted as solids of revolution about world up (a silhouette no
        upright solid explains falls back to the lying path, with a note), balls as spheres, flat
        ones in a horizontal support plane; the object stands at the marker's horizontal range.
        The 1-sigma uncertainty combines the fit's residual and hidden parts, the depth bound
        (uniform +-sizing.object_depth_bound_cm), the marker's scale, the world-up source (the
        config's pitch without an IMU: refitted at +-no_imu_pitch_std_deg) and both IPPE poses
        when ambiguous.
        """
        from .mask_sizing import (
            FLAT_THICKNESS_CM,
            ROUNDED_BASE,
            WORLD_SHAPES,
            fit_lying,
            fit_round,
            fit_upright,
            prepare_mask,
        )

        cam = camera or self.camera
        sz = self.sizing
        shape = WORLD_SHAPES[category]
        notes: list[str] = []
        mask = prepare_mask(mask, cam)  # checked once; its outline and signed distance are shared
        fits: dict[tuple, object] = {}

        def fit(up, t):
            # the same world up and marker give the same fit: the pose choice and the uncertainty
            # ask for some twice
            key = (tuple(np.asarray(up, float).tolist()), tuple(np.asarray(t, float).tolist()))
            if key not in fits:
                fits[key] = fit_once(up, t)
            return fits[key]

        def fit_once(up, t):
            if shape == "round":
                return fit_round(mask, cam, up, t)
            if shape == "lying":
                return fit_lying(mask, cam, up, t, plane="horizontal", thickness_cm=FLAT_THICKNESS_CM.get(category, 0.0))
            f = fit_upright(mask, cam, up, t, rounded_base=category in ROUNDED_BASE)
            if f.coverage >= sz.upright_min_coverage and f.height_cm > 0:
                return f
            # a rough mask (GrabCut, a handle, a shadow) also leaves some of itself unexplained;
            # a lying solid leaves the widest upright disc far narrower than the silhouette is wide
            if f.height_cm > 0 and f.details["r_body_cm"] >= 0.7 * f.width_cm / 2:
                return f
            return fit_lying(mask, cam, up, t, plane="vertical")

        up = np.asarray(marker.world_up_cam if marker.world_up_cam is not None
                        else world_up_in_camera(self.config.camera_pitch_down_deg), float)
        up = up / np.linalg.norm(up)
        t = np.asarray(marker.tvec_cm, float)

        def placed(up_v, t_v):
            """The fit at the depth both bounds allow: (fit, 1-sigma of the depth, note or None)."""
            f0 = fit(up_v, t_v)
            d0, b = f0.depth_cm, sz.object_depth_bound_cm
            lo, hi = d0 - b, d0 + b
            note = None
            if sz.support_below_marker_cm is not None and f0.base_height_cm < -1e-3:
                zm = float(t_v @ up_v)
                s_lo, s_hi = sz.support_below_marker_cm
                # the lowest point at depth d is at base * d / d0; it must lie on the support
                p_lo, p_hi = sorted(((zm - s_lo) * d0 / f0.base_height_cm, (zm - s_hi) * d0 / f0.base_height_cm))
                if p_lo <= hi and p_hi >= lo:
                    lo, hi = max(lo, p_lo), min(hi, p_hi)
                else:
                    note = (f"the support plane ({s_lo:g}-{s_hi:g} cm below the marker) puts the object "
                            f"{0.5 * (p_lo + p_hi) - d0:+.0f} cm off the marker's range, beyond the "
                            f"{b:g} cm bound: the support is ignored")
            d = 0.5 * (lo + hi)
            return f0.scaled(d / d0), (hi - lo) / math.sqrt(12.0), note

        res, depth_sd, note = placed(up, t)
        ambiguous = marker.ambiguous and marker.alternative_tvec_cm is not None
        up_alt = np.asarray(marker.alternative_world_up_cam if marker.alternative_world_up_cam is not None else up, float)
        t_alt = np.asarray(marker.alternative_tvec_cm, float) if marker.alternative_tvec_cm is not None else t
        if ambiguous and res.model == "upright":
            # the scene's consistency: under the wrong pose world up is off, and no solid standing
            # upright explains the silhouette as well (measured: 0.995-1.0 of the mask explained
            # under the true pose, 0.69-0.99 under the other on rendered scenes)
            try:
                other, o_sd, o_note = placed(up_alt, t_alt)
            except SizingError:
                other = None
            if other is not None and other.model == "upright":
                miss, o_miss = 1.0 - res.coverage, 1.0 - other.coverage
                if max(miss, o_miss) - min(miss, o_miss) > WORLD_POSE_MARGIN and max(miss, o_miss) > 2 * min(miss, o_miss):
                    if o_miss < miss:
                        res, depth_sd, note, up, t = other, o_sd, o_note, up_alt, t_alt
                        notes.append("the other IPPE pose explains the silhouette as an upright solid better: sized with it")
                    ambiguous = False
        if (res.model == "upright" and marker.world_up_source == "imu" and self.config.refine_below_tilt_deg > 0
                and marker.tilt_deg < self.config.refine_below_tilt_deg):
            # a marker seen nearly face-on leaves the glasses' pitch uncertain by degrees; the
            # upright solid's silhouette fixes it (the misfit grows ~0.5-1% of the mask per degree)
            from .mask_sizing import _Level

            axis = _Level(up, t).e2
            deltas = np.arange(-10.0, 10.01, 2.5)
            centre = len(deltas) // 2
            misfit = [math.inf] * len(deltas)  # inf: not fitted
            misfit[centre] = 1.0 - res.coverage

            def scan(i: int) -> float:
                u2 = cv2.Rodrigues(axis * math.radians(float(deltas[i])))[0] @ up
                try:
                    return 1.0 - fit(u2, t).coverage
                except SizingError:
                    return 1.0

            if misfit[centre] > WORLD_POSE_MARGIN:  # else no pitch can beat it by the margin
                # downhill from the centre on either side, stopping where the misfit rises: the
                # scan's minimum whenever the misfit has one valley per side (each fit is costly)
                for step in (-1, 1):
                    i = centre + step
                    misfit[i] = scan(i)
                    while 0 < i < len(deltas) - 1 and misfit[i] < misfit[i - step]:
                        i += step
                        misfit[i] = scan(i)
            k = int(np.argmin(misfit))
            # a minimum on the edge of the scan is no minimum: the silhouette is not telling
            if 0 < k < len(deltas) - 1 and misfit[k] < misfit[len(deltas) // 2] - WORLD_POSE_MARGIN:
                dlt = float(deltas[k])
                if 0 < k < len(deltas) - 1:  # the parabola through the three best
                    a, b, c = misfit[k - 1], misfit[k], misfit[k + 1]
                    den = a - 2 * b + c
                    if den > 1e-12:
                        dlt += 2.5 * 0.5 * (a - c) / den
                u2 = cv2.Rodrigues(axis * math.radians(dlt))[0] @ up
                r2 = placed(u2, t)
                if r2[0].model == "upright":
                    up, (res, depth_sd, note) = u2, r2
                    notes.append(f"world up turned {dlt:+.1f} deg in pitch to fit the upright silhouette (marker seen nearly face-on)")
        if note:
            notes.append(note)
        if res.model == "upright" and res.coverage < sz.upright_min_coverage:
            notes.append(f"the upright fit explains only {res.coverage:.0%} of the {category}'s mask (a rough mask?)")
        if shape == "upright" and res.model == "lying":
            notes.append(f"the {category}'s silhouette fits no upright solid (lying?): measured in a vertical plane at the marker's range")
        w, h = res.width_cm, res.height_cm
        var_w, var_h = res.fit_std_cm[0] ** 2, res.fit_std_cm[1] ** 2
        # scale: the depth bounds, the marker's own scale, the model error
        c = np.asarray(marker.corners_px, float)
        side_px = float(np.mean(np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1)))
        rel = math.sqrt((depth_sd / max(res.depth_cm, 1e-6)) ** 2
                        + (self.config.corner_noise_px / (side_px * math.sqrt(2.0))) ** 2
                        + sz.world_model_rel_std**2)
        var_w += (rel * w) ** 2
        var_h += (rel * h) ** 2
        if marker.world_up_source == "config" and sz.no_imu_pitch_std_deg > 0:
            notes.append("world up from the configured glasses pitch (no IMU): size uncertainty widened")
            for sgn in (-1.0, 1.0):
                rx = cv2.Rodrigues(np.array([sgn * math.radians(sz.no_imu_pitch_std_deg), 0.0, 0.0]))[0]
                try:
                    o = placed(rx @ up, t)[0]
                except SizingError:
                    continue
                var_w += 0.5 * (o.width_cm - w) ** 2
                var_h += 0.5 * (o.height_cm - h) ** 2
        if ambiguous:
            try:
                o = placed(up_alt, t_alt)[0]
                var_w += ((o.width_cm - w) / 2.0) ** 2
                var_h += ((o.height_cm - h) / 2.0) ** 2
            except SizingError:
                pass
        return ObjectSize(
            width_cm=float(w), height_cm=float(h), width_std_cm=math.sqrt(var_w), height_std_cm=math.sqrt(var_h),
            method="mask", depth_cm=float(res.depth_cm), model=res.model, notes=notes,
            world_up_cam=tuple(map(float, up)),
        )

    def _box_size(self, box: np.ndarray, rvec, tvec, cam: Camera, plane: str):
        try:
            pts = (_to_marker_plane if plane == "marker" else _fronto_to_marker)(box, rvec, tvec, cam)
        except Exception as exc:  # ray parallel to the plane, or a point behind the camera
            raise SizingError(f"cannot map the target box into the marker plane: {exc}") from None
        if plane == "marker":
            depth = (pts @ cv2.Rodrigues(rvec)[0].T + tvec)[:, 2]
            if np.any(depth <= 0):
                raise SizingError("target box maps behind the camera in the marker plane (marker pose wrong?)")
        e, f, g, hh = pts
        if plane == "fronto":  # paper: width |e - f|, height |f - g|
            w, h = float(np.linalg.norm(e - f)), float(np.linalg.norm(f - g))
        else:
            w = float(min(np.linalg.norm(e - f), np.linalg.norm(hh - g)))
            h = float(min(np.linalg.norm(f - g), np.linalg.norm(e - hh)))
        if not (w > 0 and h > 0 and math.isfinite(w) and math.isfinite(h)):
            raise SizingError(f"degenerate target size {w} x {h} cm")
        return w, h, pts
