"""Camera intrinsics, distortion, projection and back-projection onto a plane; the world-up
convention and the ray-plane geometry every stage shares.

Defaults are the paper's SVWSUN glasses (fx 1184, fy 1249, cx 640, cy 360 at 1280x720). A
calibration file may be OpenCV YAML/XML (`camera_matrix`, `distortion_coefficients`) or JSON.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import MAX_IMAGE_SIDE_PX, CameraConfig
from .errors import CalibrationError


@dataclass(frozen=True)
class Camera:
    """A pinhole camera with OpenCV distortion coefficients, for images of ``width`` x ``height``."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise CalibrationError(f"camera {name} must be a number, got {v!r}")
            if not math.isfinite(float(v)):
                raise CalibrationError(f"camera {name} must be finite, got {v}")
            object.__setattr__(self, name, float(v))
        for name in ("width", "height"):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, np.integer))
                or not 0 < v <= MAX_IMAGE_SIDE_PX
            ):
                raise CalibrationError(
                    f"camera image {name} must be an integer in 1..{MAX_IMAGE_SIDE_PX} px, got {v!r}"
                )
            object.__setattr__(self, name, int(v))
        if not (self.fx > 0 and self.fy > 0):
            raise CalibrationError(
                f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}"
            )
        # A pinhole lens sees between ~1 and ~170 degrees: beyond that fx is a typo (or a unit error)
        for name, f, side in (("fx", self.fx, self.width), ("fy", self.fy, self.height)):
            if not 0.04 * side <= f <= 100.0 * side:
                raise CalibrationError(
                    f"camera {name} = {f:g} px is implausible for a {side} px wide image "
                    f"(expected {0.04 * side:g}..{100.0 * side:g} px)"
                )
        for name, c, side in (("cx", self.cx, self.width), ("cy", self.cy, self.height)):
            if not 0.0 <= c <= side:
                raise CalibrationError(
                    f"camera principal point {name} = {c:g} px lies outside the image (0..{side} px)"
                )
        try:
            d = np.asarray(self.dist, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            raise CalibrationError(
                f"distortion coefficients must be numbers, got {self.dist!r}"
            ) from None
        if d.size not in (4, 5, 8, 12, 14):
            raise CalibrationError(
                f"distortion coefficients: expected 4, 5, 8, 12 or 14 values, got {d.size}"
            )
        if not np.all(np.isfinite(d)):
            raise CalibrationError("distortion coefficients must be finite")
        if np.any(np.abs(d) > 1e4):
            raise CalibrationError(f"distortion coefficients are implausibly large: {d.tolist()}")
        object.__setattr__(self, "dist", d)

    # ---------------------------------------------------------------- construction
    @classmethod
    def paper_default(cls) -> Camera:
        return cls.from_config(CameraConfig())

    @classmethod
    def from_config(cls, cfg: CameraConfig) -> Camera:
        if cfg.calibration_file is not None:
            return cls.load(cfg.calibration_file)
        return cls(
            cfg.fx, cfg.fy, cfg.cx, cfg.cy, cfg.width, cfg.height, np.asarray(cfg.dist, float)
        )

    @classmethod
    def load(cls, path: str | Path) -> Camera:
        """Read a calibration: OpenCV FileStorage (.yml/.yaml/.xml) or JSON with the same keys.

        JSON keys: ``camera_matrix`` (3x3 list), ``distortion_coefficients`` (list),
        ``image_width``, ``image_height``; or flat ``fx, fy, cx, cy, width, height, dist``.
        """
        p = Path(path)
        if not p.is_file():
            raise CalibrationError(f"calibration file not found: {p}")
        suffix = p.suffix.lower()
        if suffix not in (".json", ".yml", ".yaml", ".xml"):
            raise CalibrationError(f"calibration file must be .json, .yml, .yaml or .xml: {p}")
        try:
            if suffix == ".json":
                data = json.loads(p.read_text(encoding="utf-8"))
                if not isinstance(data, dict):
                    raise CalibrationError(f"expected a JSON object, got {type(data).__name__}")
                return cls._from_mapping(data, str(p))
            return cls._from_filestorage(p)
        except CalibrationError as exc:
            msg = str(exc)
            raise CalibrationError(
                msg if str(p) in msg else f"calibration file {p}: {msg}"
            ) from None
        except (ValueError, KeyError, TypeError, OverflowError, UnicodeDecodeError) as exc:
            raise CalibrationError(f"malformed calibration file {p}: {exc}") from None

    @classmethod
    def _from_mapping(cls, data: dict, origin: str) -> Camera:
        if "camera_matrix" in data:
            k = np.asarray(data["camera_matrix"], dtype=np.float64)
            if k.shape != (3, 3):
                raise CalibrationError(f"{origin}: camera_matrix must be 3x3, got shape {k.shape}")
            w = data.get("image_width", data.get("width"))
            h = data.get("image_height", data.get("height"))
            dist = data.get("distortion_coefficients", data.get("dist", [0, 0, 0, 0, 0]))
            if w is None or h is None:
                raise CalibrationError(f"{origin}: image_width and image_height are required")
            if k[0, 1] != 0 or np.any(k[2] != (0, 0, 1)) or k[1, 0] != 0:
                raise CalibrationError(
                    f"{origin}: camera_matrix must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]"
                )
            return cls(
                k[0, 0],
                k[1, 1],
                k[0, 2],
                k[1, 2],
                _whole(w, "image_width"),
                _whole(h, "image_height"),
                np.asarray(dist, float),
            )
        missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in data]
        if missing:
            raise CalibrationError(f"{origin}: missing field(s) {missing}")
        return cls(
            _number(data["fx"], "fx"),
            _number(data["fy"], "fy"),
            _number(data["cx"], "cx"),
            _number(data["cy"], "cy"),
            _whole(data["width"], "width"),
            _whole(data["height"], "height"),
            np.asarray(data.get("dist", [0] * 5), float),
        )

    @classmethod
    def _from_filestorage(cls, p: Path) -> Camera:
        import cv2

        # OpenCV's parser reports garbage as cv2.error or SystemError from deep inside; either
        # way the file is not a calibration
        try:
            fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
        except (cv2.error, SystemError) as exc:
            raise CalibrationError(
                f"calibration file {p} is not valid OpenCV YAML/XML ({_first_line(exc)})"
            ) from None
        if not fs.isOpened():
            raise CalibrationError(f"cannot open calibration file {p}")
        try:
            k = fs.getNode("camera_matrix").mat()
            d = fs.getNode("distortion_coefficients").mat()
            w = fs.getNode("image_width").real()
            h = fs.getNode("image_height").real()
        except (cv2.error, SystemError) as exc:
            raise CalibrationError(
                f"calibration file {p}: unreadable node ({_first_line(exc)})"
            ) from None
        finally:
            fs.release()
        if k is None or k.shape != (3, 3):
            raise CalibrationError(f"{p}: 'camera_matrix' missing or not 3x3")
        if not (math.isfinite(w) and math.isfinite(h) and w > 0 and h > 0):
            raise CalibrationError(f"{p}: 'image_width'/'image_height' missing")
        d = np.zeros(5) if d is None else d.ravel()
        return cls(
            k[0, 0],
            k[1, 1],
            k[0, 2],
            k[1, 2],
            _whole(w, "image_width"),
            _whole(h, "image_height"),
            d,
        )

    def save_json(self, path: str | Path) -> None:
        Path(path).write_text(
            json.dumps(
                {
                    "camera_matrix": self.K.tolist(),
                    "distortion_coefficients": self.dist.tolist(),
                    "image_width": self.width,
                    "image_height": self.height,
                },
                indent=2,
            ),
            encoding="utf-8",
        )

    # ---------------------------------------------------------------- use
    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled_to(self, width: int, height: int) -> Camera:
        """Intrinsics for the same lens at another resolution (same aspect assumed per axis)."""
        if (width, height) == (self.width, self.height):
            return self
        sx, sy = width / self.width, height / self.height
        return Camera(
            self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, width, height, self.dist
        )

    def undistort_points(self, pts_px: np.ndarray) -> np.ndarray:
        """Pixel points (N,2) -> undistorted pixel points (N,2) in the same camera matrix."""
        import cv2

        pts = np.asarray(pts_px, dtype=np.float64).reshape(-1, 1, 2)
        if not np.any(self.dist):
            return pts.reshape(-1, 2)
        out = cv2.undistortPoints(pts, self.K, self.dist, P=self.K)
        return out.reshape(-1, 2)

    def undistort_image(self, image: np.ndarray) -> np.ndarray:
        import cv2

        if not np.any(self.dist):
            return image
        return cv2.undistort(image, self.K, self.dist)

    def project(self, pts_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (N,3) -> distorted pixel points (N,2)."""
        import cv2

        pts = np.ascontiguousarray(np.asarray(pts_cam, dtype=np.float64).reshape(-1, 3))
        if not np.any(
            self.dist
        ):  # pinhole: the same numbers without cv2's per-call overhead (hot in sizing)
            k = self.K
            with np.errstate(
                divide="ignore", invalid="ignore"
            ):  # as cv2: a point at z = 0 is not finite
                x, y = pts[:, 0] / pts[:, 2], pts[:, 1] / pts[:, 2]
            return np.stack([k[0, 0] * x + k[0, 1] * y + k[0, 2], k[1, 1] * y + k[1, 2]], axis=1)
        out, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.K, self.dist)
        return out.reshape(-1, 2)

    def rays(self, pts_px: np.ndarray) -> np.ndarray:
        """Pixel points (N,2) -> viewing rays (N,3) with z = 1 (distortion removed)."""
        und = self.undistort_points(pts_px)
        x = (und[:, 0] - self.cx) / self.fx
        y = (und[:, 1] - self.cy) / self.fy
        return np.stack([x, y, np.ones_like(x)], axis=1)

    def backproject_at_depth(self, pts_px: np.ndarray, depth: float) -> np.ndarray:
        """Eq. 6-7 of the paper: x_c = (u - s_x)/f_x * d_z, y_c = (v - s_y)/f_y * d_z."""
        return self.rays(pts_px) * float(depth)

    def backproject_to_plane(
        self, pts_px: np.ndarray, plane_point: np.ndarray, plane_normal: np.ndarray
    ) -> np.ndarray:
        """Intersect the viewing rays of pixel points with a plane (camera frame). Returns (N,3)."""
        rays = self.rays(pts_px)
        n = np.asarray(plane_normal, dtype=np.float64)
        p0 = np.asarray(plane_point, dtype=np.float64)
        denom = rays @ n
        if np.any(np.abs(denom) < 1e-9):
            raise CalibrationError("a viewing ray is parallel to the marker plane")
        s = (p0 @ n) / denom
        return rays * s[:, None]


def _number(v, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise CalibrationError(f"'{name}' must be a number, got {v!r}")
    try:
        return float(v)
    except OverflowError:
        raise CalibrationError(f"'{name}' is out of range") from None


def _whole(v, name: str) -> int:
    """An image side from a file: a whole number in range (4.5 px or 1e300 px is not a side)."""
    f = _number(v, name)
    if not (math.isfinite(f) and f == int(f) and 0 < f <= MAX_IMAGE_SIDE_PX):
        raise CalibrationError(
            f"'{name}' must be a whole number of pixels in 1..{MAX_IMAGE_SIDE_PX}, got {v!r}"
        )
    return int(f)


def _first_line(exc: BaseException) -> str:
    inner = exc.__cause__ or exc.__context__  # the SystemError wraps OpenCV's own message
    text = str(inner if inner is not None else exc).strip().splitlines()
    line = text[-1] if text else type(exc).__name__
    if (
        "error: " in line
    ):  # "OpenCV(4.x) /path/file.cpp:681: error: (-212:Parsing error) ... in function"
        line = line.split("error: ", 1)[1].split(" in function")[0]
    return line[:120]


# ------------------------------------------------------------------------ world and plane geometry
# The one convention for "up": world z up; the OpenCV camera frame has x right, y down, z forward.
# Detection, sizing, the renderer and the synthetic scenes all take world up from here.


def world_up_in_camera(pitch_down_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """World up in the OpenCV camera frame for glasses pitched down by ``pitch_down_deg`` and
    rolled by ``roll_deg`` (right side down for positive roll; 0: level glasses)."""
    p = math.radians(pitch_down_deg)
    up = np.array([0.0, -math.cos(p), -math.sin(p)])
    if roll_deg == 0.0:
        return up
    r = math.radians(roll_deg)
    c, s = math.cos(r), math.sin(r)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ up


def pixels_to_plane_frame(pts_px: np.ndarray, rvec, tvec, camera: Camera) -> np.ndarray:
    """Intersect the viewing rays of pixel points (N,2) with the z = 0 plane of the frame whose
    pose in the camera is (rvec, tvec); returns the points in that frame (N,3), z ~ 0."""
    import cv2

    rvec = np.asarray(rvec, dtype=np.float64)
    tvec = np.asarray(tvec, dtype=np.float64)
    rmat, _ = cv2.Rodrigues(rvec)
    pc = camera.backproject_to_plane(pts_px, tvec, rmat[:, 2])
    return (pc - tvec) @ rmat  # p_m = R^T (p_c - t), Eq. 8


def pixels_at_depth_in_frame(pts_px: np.ndarray, rvec, tvec, camera: Camera) -> np.ndarray:
    """The paper's Eq. 6-8 literally: back-project at the frame origin's depth d_z (a plane
    facing the camera), then express the points in the frame (rvec, tvec)."""
    import cv2

    rvec = np.asarray(rvec, dtype=np.float64)
    tvec = np.asarray(tvec, dtype=np.float64)
    rmat, _ = cv2.Rodrigues(rvec)
    pc = camera.backproject_at_depth(pts_px, float(tvec[2]))
    return (pc - tvec) @ rmat


def pixels_to_marker_plane(pts_px: np.ndarray, marker, camera: Camera) -> np.ndarray:
    """Intersect the viewing rays of pixel points (N,2) with the plane of a marker pose (anything
    with ``rvec`` and ``tvec_cm``, e.g. a `records.MarkerPose`). Returns marker-frame points
    (N,3), cm; z is ~0 by construction.
    """
    return pixels_to_plane_frame(
        np.asarray(pts_px, dtype=np.float64).reshape(-1, 2), marker.rvec, marker.tvec_cm, camera
    )
