"""Camera intrinsics, distortion, projection and back-projection onto a plane.

Defaults are the paper's SVWSUN glasses (fx 1184, fy 1249, cx 640, cy 360 at 1280x720). A
calibration file may be OpenCV YAML/XML (`camera_matrix`, `distortion_coefficients`) or JSON.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import CameraConfig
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
        if not (self.fx > 0 and self.fy > 0):
            raise CalibrationError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if self.width <= 0 or self.height <= 0:
            raise CalibrationError(f"image size must be positive, got {self.width}x{self.height}")
        d = np.asarray(self.dist, dtype=np.float64).ravel()
        if not np.all(np.isfinite(d)):
            raise CalibrationError("distortion coefficients must be finite")
        object.__setattr__(self, "dist", d)

    # ---------------------------------------------------------------- construction
    @classmethod
    def paper_default(cls) -> Camera:
        return cls.from_config(CameraConfig())

    @classmethod
    def from_config(cls, cfg: CameraConfig) -> Camera:
        if cfg.calibration_file is not None:
            return cls.load(cfg.calibration_file)
        return cls(cfg.fx, cfg.fy, cfg.cx, cfg.cy, cfg.width, cfg.height, np.asarray(cfg.dist, float))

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
        try:
            if suffix == ".json":
                data = json.loads(p.read_text(encoding="utf-8"))
                return cls._from_mapping(data, str(p))
            if suffix in (".yml", ".yaml", ".xml"):
                return cls._from_filestorage(p)
        except CalibrationError:
            raise
        except (ValueError, KeyError, TypeError) as exc:
            raise CalibrationError(f"malformed calibration file {p}: {exc}") from None
        raise CalibrationError(f"calibration file must be .json, .yml, .yaml or .xml: {p}")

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
            return cls(k[0, 0], k[1, 1], k[0, 2], k[1, 2], int(w), int(h), np.asarray(dist, float))
        missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in data]
        if missing:
            raise CalibrationError(f"{origin}: missing field(s) {missing}")
        return cls(
            float(data["fx"]), float(data["fy"]), float(data["cx"]), float(data["cy"]),
            int(data["width"]), int(data["height"]), np.asarray(data.get("dist", [0] * 5), float),
        )

    @classmethod
    def _from_filestorage(cls, p: Path) -> Camera:
        import cv2

        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
        if not fs.isOpened():
            raise CalibrationError(f"cannot open calibration file {p}")
        try:
            k = fs.getNode("camera_matrix").mat()
            d = fs.getNode("distortion_coefficients").mat()
            w = fs.getNode("image_width").real()
            h = fs.getNode("image_height").real()
        finally:
            fs.release()
        if k is None or k.shape != (3, 3):
            raise CalibrationError(f"{p}: 'camera_matrix' missing or not 3x3")
        if not (w > 0 and h > 0):
            raise CalibrationError(f"{p}: 'image_width'/'image_height' missing")
        d = np.zeros(5) if d is None else d.ravel()
        return cls(k[0, 0], k[1, 1], k[0, 2], k[1, 2], int(w), int(h), d)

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
        return Camera(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, width, height, self.dist)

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
