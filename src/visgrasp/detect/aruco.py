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
        cands = self._solve(img_pts, cam)
        best = cands[0]
        alt = cands[1] if len(cands) > 1 else None
        choice, ambiguous = "lowest-reprojection", False
        if alt is not None:
            cfg = self.config
            separated = alt.error_px > max(cfg.ambiguity_error_ratio * best.error_px, cfg.ambiguity_min_error_px)
            if not separated and not (cfg.use_orientation_prior and imu is not None):
                ambiguous, choice = True, "ambiguous-lowest-reprojection"
            elif not separated:
                up = world_up_in_camera(cfg.camera_pitch_down_deg)
                want = self.expected_up_cosine(imu)

                def mismatch(p: _PoseCandidate) -> float:
                    n = cv2.Rodrigues(p.rvec)[0][:, 2]
                    return abs(float(n @ up) - want)

                m_best, m_alt = mismatch(best), mismatch(alt)
                if abs(m_best - m_alt) > cfg.ambiguity_prior_margin:
                    if m_alt < m_best:
                        best, alt = alt, best
                    choice = "orientation-prior"
                else:
                    ambiguous = True
                    choice = "ambiguous-lowest-reprojection"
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
        )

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
        """Width and height of the target in the marker plane, cm, with a 1-sigma uncertainty.

        ``plane`` (default: the sizing config's) is ``"fronto"`` for the paper's Eq. 6-9 as
        printed (corners at the marker depth, in a plane facing the camera) or ``"marker"`` to
        intersect the box corners' rays with the marker's own plane. With the bbox method the
        box is a quadrilateral in the plane, and each dimension is the shorter of its two opposite
        edges: for an object lying in a tilted plane the bbox touches the object only on its near
        edge, the far edge of the quadrilateral is too long. The uncertainty propagates marker
        corner noise and box-edge noise by Monte Carlo, and adds both IPPE poses when ambiguous.
        """
        cam = camera or self.camera
        plane = plane or self.sizing.plane or ("marker" if self.sizing.method == "mask" else "fronto")
        if plane not in ("marker", "fronto"):
            raise ConfigError(f"plane must be 'marker' or 'fronto', got '{plane}'")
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
