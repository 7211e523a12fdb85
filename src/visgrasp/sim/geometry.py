"""Synthetic scene geometry with exact ground truth: a planar board carrying the glove's marker and
a rectangle of known size, the glove IMU reading that agrees with a marker pose, and exact
silhouettes of solids of revolution and spheres. Used by the renderer, the benchmarks and the tests.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..camera import Camera, world_up_in_camera
from ..records import ImuReading

PX_PER_CM = 40  # board texture resolution


def board_texture(
    marker_id: int = 0,
    side_cm: float = 2.0,
    rect_cm=(6.0, 10.0),
    rect_offset_cm=(-6.0, 0.0),
    board_cm=(24.0, 18.0),
    dictionary=cv2.aruco.DICT_4X4_50,
):
    """Board (texture, origin) with the marker centred at the board origin and a dark rectangle
    centred at rect_offset_cm (board x right, y up, cm)."""
    bw, bh = board_cm
    tex = np.full((int(bh * PX_PER_CM), int(bw * PX_PER_CM), 3), 235, np.uint8)
    d = cv2.aruco.getPredefinedDictionary(dictionary)
    # marker image with a one-cell white quiet zone drawn by the board background
    side_px = int(side_cm * PX_PER_CM)
    mk = cv2.aruco.generateImageMarker(d, marker_id, side_px)

    def to_px(x, y):
        return int(round((x + bw / 2) * PX_PER_CM)), int(round((bh / 2 - y) * PX_PER_CM))

    u0, v0 = to_px(-side_cm / 2, side_cm / 2)
    tex[v0 : v0 + side_px, u0 : u0 + side_px] = mk[..., None]
    rw, rh = rect_cm
    cx, cy = rect_offset_cm
    a = to_px(cx - rw / 2, cy + rh / 2)
    b = to_px(cx + rw / 2, cy - rh / 2)
    cv2.rectangle(tex, a, (b[0] - 1, b[1] - 1), (40, 60, 160), thickness=-1)
    return tex, board_cm


def render_board(
    tex,
    board_cm,
    rvec,
    tvec_cm,
    camera: Camera,
    background=90,
    supersample=4,
    blur_sigma=0.0,
    noise_sigma=0.0,
    seed=0,
):
    """Project the board texture (plane z=0 of the board frame) into the camera image, anti-aliased
    by rendering at `supersample` x the resolution and area-averaging down; optional blur and noise."""
    bw, bh = board_cm
    R, _ = cv2.Rodrigues(np.asarray(rvec, float))
    t = np.asarray(tvec_cm, float).reshape(3)
    # texture pixel (u, v) -> board point (x, y, 0) -> image
    # texture pixel centres sit at (u + 0.5) / PX_PER_CM from the board edge
    S = np.array(
        [
            [1 / PX_PER_CM, 0, 0.5 / PX_PER_CM - bw / 2],
            [0, -1 / PX_PER_CM, bh / 2 - 0.5 / PX_PER_CM],
            [0, 0, 1],
        ]
    )
    k = supersample
    # pixel-centre convention: big pixel centre (x) <-> small pixel centre k*x + (k-1)/2
    up = np.array([[k, 0, (k - 1) / 2], [0, k, (k - 1) / 2], [0, 0, 1]])
    H = up @ camera.K @ np.column_stack([R[:, 0], R[:, 1], t]) @ S
    size = (camera.width * k, camera.height * k)
    big = np.full((size[1], size[0], 3), background, np.uint8)
    warped = cv2.warpPerspective(tex, H, size, flags=cv2.INTER_LINEAR)
    mask = cv2.warpPerspective(
        np.full(tex.shape[:2], 255, np.uint8), H, size, flags=cv2.INTER_NEAREST
    )
    big[mask > 0] = warped[mask > 0]
    img = cv2.resize(big, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    if noise_sigma > 0:
        rng = np.random.default_rng(seed)
        img = np.clip(img + rng.normal(0, noise_sigma, img.shape), 0, 255).astype(np.uint8)
    return img


def camera_from_world(pitch_down_deg: float) -> np.ndarray:
    """Rows: the camera's x (right), y (down), z (forward) axes in world coordinates (z up), for
    glasses with no roll pitched down by the angle."""
    p = math.radians(pitch_down_deg)
    return np.stack(
        [[0.0, -1.0, 0.0], [-math.sin(p), 0.0, -math.cos(p)], [math.cos(p), 0.0, -math.sin(p)]]
    )


def imu_for_marker(
    rvec, pitch_down_deg: float, mount_yaw_deg: float = 180.0, roll_deg: float = 0.0
) -> ImuReading:
    """The glove IMU reading consistent with a marker pose seen by glasses pitched down by
    `pitch_down_deg` (and rolled by `roll_deg`): the glove's full orientation, with the marker
    mounted on it turned by `mount_yaw_deg` about the common z axis (`aruco.marker_mount_yaw_deg`).

    R_world_glove = R_world_cam . R_cam_marker . R_marker_glove."""
    r_cam_marker = cv2.Rodrigues(np.asarray(rvec, float))[0]
    up = level_camera_up(pitch_down_deg, roll_deg)
    # camera axes in the world (z up): x right, y down, z forward, with forward along world x
    fwd = np.array([0.0, 0.0, 1.0]) - up * up[2]
    fwd /= np.linalg.norm(fwd)
    left = np.cross(up, fwd)
    r_cam_world = np.column_stack([fwd, left, up])  # world basis vectors in the camera frame
    a = math.radians(mount_yaw_deg)
    r_glove_marker = np.array(
        [[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]]
    )
    r = r_cam_world.T @ r_cam_marker @ r_glove_marker.T  # world_from_glove
    if abs(r[2, 0]) > 0.999:  # gimbal lock of Z-Y-X angles: give the quaternion
        from scipy.spatial.transform import Rotation

        x, y, z, w = Rotation.from_matrix(r).as_quat()
        return ImuReading(quaternion_wxyz=(float(w), float(x), float(y), float(z)))
    pitch = math.degrees(math.asin(-r[2, 0]))
    roll = math.degrees(math.atan2(r[2, 1], r[2, 2]))
    yaw = math.degrees(math.atan2(r[1, 0], r[0, 0]))
    return ImuReading(roll_deg=round(roll, 3), pitch_deg=round(pitch, 3), yaw_deg=round(yaw, 3))


def level_camera_up(pitch_down_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """World up in the OpenCV camera frame for glasses pitched down by the angle and rolled (right
    side down for positive roll): `camera.world_up_in_camera`."""
    return world_up_in_camera(pitch_down_deg, roll_deg)


def lathe_silhouette(
    profile_rz, base_cam, up_cam, camera: Camera, supersample: int = 4, n_theta: int = 180
) -> np.ndarray:
    """Exact silhouette (H, W bool) of a solid of revolution about ``up_cam`` standing with its
    base centre at ``base_cam`` (camera frame, cm); ``profile_rz`` (N, 2) lists (radius, height)
    from the base up. Each slab between two profile rings is a convex frustum, whose projection is
    the convex hull of its two projected rings; the union of the slabs is drawn at ``supersample``
    times the resolution and area-averaged (a pixel is in when more than half of it is covered)."""
    prof = np.asarray(profile_rz, float)
    u = np.asarray(up_cam, float) / np.linalg.norm(up_cam)
    a = np.cross(u, [1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.cross(u, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(u, a)
    th = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
    ring = np.outer(np.cos(th), a) + np.outer(np.sin(th), b)
    base = np.asarray(base_cam, float)
    k = supersample
    big = np.zeros((camera.height * k, camera.width * k), np.uint8)
    rings = [camera.project(base + z * u + r * ring) for r, z in prof]
    for p0, p1 in zip(rings[:-1], rings[1:], strict=True):
        hull = cv2.convexHull(
            np.round((np.concatenate([p0, p1]) * k + (k - 1) / 2) * 16).astype(np.int32)
        )
        cv2.fillConvexPoly(big, hull, 255, lineType=cv2.LINE_8, shift=4)
    return cv2.resize(big, (camera.width, camera.height), interpolation=cv2.INTER_AREA) > 127


def sphere_silhouette(
    centre_cam, radius_cm: float, camera: Camera, supersample: int = 4
) -> np.ndarray:
    """Exact silhouette of a sphere: the pixels whose ray passes within ``radius_cm`` of the centre."""
    k = supersample
    ys, xs = np.mgrid[0 : camera.height * k, 0 : camera.width * k].astype(np.float64)
    pts = np.stack([(xs.ravel() - (k - 1) / 2) / k, (ys.ravel() - (k - 1) / 2) / k], 1)
    c = np.asarray(centre_cam, float)
    out = np.zeros(len(pts), bool)
    # only rays near the centre's image can hit it: test a box around it
    cu, cv_ = camera.project(c.reshape(1, 3))[0]
    ext = 1.5 * radius_cm / c[2] * max(camera.fx, camera.fy) + 4
    sel = (np.abs(pts[:, 0] - cu) < ext) & (np.abs(pts[:, 1] - cv_) < ext)
    r = camera.rays(pts[sel])
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    d2 = (c @ c) - (r @ c) ** 2
    out[sel] = d2 < radius_cm**2
    big = out.reshape(camera.height * k, camera.width * k).astype(np.float32)
    return cv2.resize(big, (camera.width, camera.height), interpolation=cv2.INTER_AREA) > 0.5
