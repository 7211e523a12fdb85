"""First-person grasp scenes rendered with pybullet's TinyRenderer: the paper's camera, a right-handed
glove proxy carrying a 2 cm ArUco marker, the target beside it, distractors, table, wall and lights.

Everything is placed in the OpenCV camera frame (x right, y down, z forward, cm); pybullet gets the
same frame through a view matrix that flips y and z, and a projection matrix built from fx, fy, cx, cy.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydantic import Field

from ..camera import Camera, world_up_in_camera
from ..config import CameraIntrinsics
from ..errors import ConfigError, require
from ..records import MaskRLE
from . import meshes as mk
from .catalog import TARGET_CATEGORIES, Instance, paper_instance, random_instance
from .geometry import imu_for_marker
from .meshes import Mesh
from .textures import MATERIAL_CLASSES, render_texture, split_seeds

NEAR_M, FAR_M = 0.05, 10.0
PIXEL_SHIFT = (0.0, 1.0)  # measured: TinyRenderer rows sit one pixel off the GL convention


class SceneConfig(CameraIntrinsics):
    """What a rendered FPV scene may contain; every range is sampled uniformly per scene. The camera
    is CameraIntrinsics' fields (the distortion `dist`, k1 k2 p1 p2 k3, is applied after rendering)."""

    dictionary: str = "DICT_4X4_50"
    marker_id: int = Field(0, ge=0)
    marker_side_cm: float = Field(2.0, gt=0)
    marker_depth_cm: tuple[float, float] = (30.0, 50.0)
    camera_pitch_deg: tuple[float, float] = (15.0, 50.0)  # glasses looking down at the table
    # the marker is held upright (its normal horizontal, towards the glasses) or turned towards the
    # glasses (normal along the line of sight); then turned by yaw (about world up) and pitch
    marker_facing_fraction: float = Field(0.5, ge=0, le=1)
    marker_yaw_deg: tuple[float, float] = (-20.0, 20.0)
    marker_pitch_deg: tuple[float, float] = (-10.0, 10.0)
    hand_clearance_cm: tuple[float, float] = (0.5, 3.0)  # glove plate above the table
    # the target stands on the table beside the glove, its axis this far behind (+) or in front of
    # the vertical plane through the marker that faces the glasses (along the line of sight)
    target_depth_offset_cm: tuple[float, float] = (-5.0, 5.0)
    target_tilt_deg: tuple[float, float] = (0.0, 0.0)  # an upright target's axis off world up
    cutlery_roll_deg: tuple[float, float] = (
        -50.0,
        50.0,
    )  # angle of spoons, forks, phones on the table
    target_gap_cm: tuple[float, float] = (1.0, 3.0)  # marker edge to target edge
    n_distractors: tuple[int, int] = (1, 3)
    # categories the distractors are drawn from; None: any target category or an apple
    distractor_categories: tuple[str, ...] | None = None
    categories: list[str] = Field(default_factory=lambda: list(TARGET_CATEGORIES))
    paper_object_fraction: float = Field(0.3, ge=0, le=1)  # share of targets built from Table 3
    texture_split: str = "test"  # which split of sim.textures seeds the objects wear
    shadows: bool = True
    noise_sigma: float = Field(2.0, ge=0)  # sensor noise, grey levels
    jpeg_quality: int = Field(90, ge=10, le=100)
    # Real-photo textures (training renders): a folder of <material>/*.jpg (e.g. materials-real);
    # objects (and the wall) wear a photo from the TRAIN split of the material classifier's rule
    # with this probability. Off by default: the committed and benchmark sets never use it.
    photo_texture_dir: str | None = None
    photo_texture_fraction: float = Field(0.0, ge=0, le=1)

    def camera(self) -> Camera:
        return Camera(
            self.fx,
            self.fy,
            self.cx,
            self.cy,
            self.width,
            self.height,
            np.asarray(self.dist, float),
        )


@dataclass
class PlacedObject:
    """An instance in the scene: rotation object->camera, position of the object origin (cm)."""

    instance: Instance
    R: np.ndarray
    t_cm: np.ndarray
    texture_rgb: np.ndarray
    is_target: bool = False
    body: int = -1

    def vertices_cam(self) -> np.ndarray:
        return self.instance.model.mesh.vertices @ self.R.T + self.t_cm


@dataclass
class RenderedScene:
    """One rendered image with its exact ground truth."""

    image_bgr: np.ndarray
    marker_rvec: np.ndarray
    marker_tvec_cm: np.ndarray
    marker_corners_px: np.ndarray
    objects: list[dict]
    masks: list[np.ndarray]
    scene: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------------
# Geometry helpers


def rot(axis: np.ndarray, deg: float) -> np.ndarray:
    """Rotation matrix about a unit axis (Rodrigues), degrees."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    th = math.radians(deg)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(th) * k + (1 - math.cos(th)) * (k @ k)


def world_up(pitch_deg: float) -> np.ndarray:
    """World up in the camera frame of level glasses pitched down by the angle
    (`camera.world_up_in_camera`)."""
    return world_up_in_camera(pitch_deg)


def base_rotation(orientation: str) -> np.ndarray:
    """Object frame -> marker frame for the named orientation (columns: images of local x, y, z)."""
    if orientation == "upright":  # local z -> y, local x -> x
        return np.column_stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]]).astype(float)
    if orientation == "lying":  # local z -> x
        return np.column_stack([[0, 1, 0], [0, 0, 1], [1, 0, 0]]).astype(float)
    if orientation in ("facing", "flat"):  # local z -> z (towards the camera)
        return np.eye(3)
    raise ConfigError(f"unknown orientation '{orientation}'")


def main_axis_local(instance: Instance) -> np.ndarray:
    """The object's own long axis in its frame: the lathe axis, or the length of a flat object."""
    if instance.model.kind == "flat":
        return np.array([1.0, 0.0, 0.0])
    return np.array([0.0, 0.0, 1.0])


def size_in_marker_plane(verts_marker: np.ndarray, axis_marker: np.ndarray) -> tuple[float, float]:
    """True w x h (cm): the orthographic projection onto the marker plane (drop z), measured along
    the object's own axis projected into the plane and its perpendicular; the extent along the
    direction nearer the marker's x axis is w."""
    xy = np.asarray(verts_marker, float)[:, :2]
    a = np.asarray(axis_marker, float)[:2]
    if np.linalg.norm(a) < 1e-6:  # axis along the view: any in-plane pair, take marker x/y
        a = np.array([1.0, 0.0])
    a = a / np.linalg.norm(a)
    b = np.array([-a[1], a[0]])
    ea = float(np.ptp(xy @ a))
    eb = float(np.ptp(xy @ b))
    return (ea, eb) if abs(a[0]) >= abs(b[0]) else (eb, ea)


def own_size(verts: np.ndarray, axis: np.ndarray, n_dirs: int = 180) -> tuple[float, float]:
    """The object's own w x h (cm): its widest extent across its axis x its extent along it
    (Table 3's actual size), from its vertices (N, 3) and axis (3,) in any common frame."""
    v = np.asarray(verts, float)
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    h = float(np.ptp(v @ a))
    b = np.cross(a, [1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.cross(a, [0.0, 1.0, 0.0])
    b /= np.linalg.norm(b)
    c = np.cross(a, b)
    th = np.linspace(0.0, np.pi, n_dirs, endpoint=False)
    dirs = np.outer(np.cos(th), b) + np.outer(np.sin(th), c)
    w = float(np.ptp(v @ dirs.T, axis=0).max())
    return w, h


def marker_texture(dictionary: str, marker_id: int, cells_px: int = 32) -> np.ndarray:
    """RGB texture of the marker with one white cell of quiet zone around it."""
    import cv2

    code = getattr(cv2.aruco, dictionary, None)
    if not isinstance(code, int):
        raise ConfigError(f"unknown ArUco dictionary '{dictionary}'")
    d = cv2.aruco.getPredefinedDictionary(code)
    n_cells = d.markerSize + 2
    img = cv2.aruco.generateImageMarker(d, marker_id, n_cells * cells_px, borderBits=1)
    out = np.full(((n_cells + 2) * cells_px,) * 2, 255, np.uint8)
    out[cells_px:-cells_px, cells_px:-cells_px] = img
    return np.repeat(out[..., None], 3, axis=2), (n_cells + 2) / n_cells


def _quad(half_w: float, half_h: float, u_rep: float = 1.0, v_rep: float = 1.0) -> Mesh:
    v = np.array(
        [[-half_w, -half_h, 0], [half_w, -half_h, 0], [half_w, half_h, 0], [-half_w, half_h, 0]]
    )
    uv = np.array([[0, 0], [u_rep, 0], [u_rep, v_rep], [0, v_rep]])
    return Mesh(v, uv, np.array([[0, 1, 2], [0, 2, 3]]))


def _box(sx: float, sy: float, sz: float) -> Mesh:
    out = np.array([[-sx / 2, -sy / 2], [sx / 2, -sy / 2], [sx / 2, sy / 2], [-sx / 2, sy / 2]])
    return mk.extrude(out, sz)


# ------------------------------------------------------------------------------------------
# pybullet plumbing


class _Bullet:
    """One DIRECT pybullet client per process, with OBJ and texture caches on disk."""

    def __init__(self) -> None:
        self.p = require("pybullet", "sim", "rendering FPV scenes")
        self.cid = self.p.connect(self.p.DIRECT)
        self.dir = Path(tempfile.mkdtemp(prefix="visgrasp-sim-"))
        self._n = 0

    def reset(self) -> None:
        self.p.resetSimulation(physicsClientId=self.cid)

    def _file(self, stem: str, suffix: str) -> Path:
        self._n += 1
        return self.dir / f"{stem}-{self._n}{suffix}"

    def add(
        self,
        mesh: Mesh,
        R: np.ndarray,
        t_cm: np.ndarray,
        texture_rgb: np.ndarray | None,
        rgba=(1, 1, 1, 1),
        specular=(0.3, 0.3, 0.3),
    ) -> int:
        import cv2
        from scipy.spatial.transform import Rotation

        p = self.p
        obj = mesh.write_obj(self._file("mesh", ".obj"))
        vis = p.createVisualShape(
            p.GEOM_MESH,
            fileName=str(obj),
            rgbaColor=list(rgba),
            specularColor=list(specular),
            physicsClientId=self.cid,
        )
        if vis < 0:
            raise ConfigError(f"pybullet could not load mesh {obj}")
        q = Rotation.from_matrix(R).as_quat()  # x, y, z, w as pybullet expects
        body = p.createMultiBody(
            baseMass=0,
            baseVisualShapeIndex=vis,
            basePosition=list(np.asarray(t_cm) / 100.0),
            baseOrientation=list(q),
            physicsClientId=self.cid,
        )
        if texture_rgb is not None:
            png = self._file("tex", ".png")
            cv2.imwrite(
                str(png), np.ascontiguousarray(texture_rgb[:, :, ::-1])
            )  # pybullet: image row 0 at v = 0
            tex = p.loadTexture(str(png), physicsClientId=self.cid)
            p.changeVisualShape(body, -1, textureUniqueId=tex, physicsClientId=self.cid)
        return body

    def render(
        self, cam: Camera, light_dir, light_color, ambient, diffuse, specular, shadows: bool
    ):
        p = self.p
        view = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera frame -> OpenGL eye frame
        proj = projection_matrix(cam)
        w, h, rgba, depth, seg = p.getCameraImage(
            cam.width,
            cam.height,
            viewMatrix=view.T.ravel().tolist(),
            projectionMatrix=proj.T.ravel().tolist(),
            lightDirection=list(light_dir),
            lightColor=list(light_color),
            lightDistance=3.0,
            shadow=int(shadows),
            lightAmbientCoeff=ambient,
            lightDiffuseCoeff=diffuse,
            lightSpecularCoeff=specular,
            renderer=p.ER_TINY_RENDERER,
            physicsClientId=self.cid,
        )
        rgba = np.asarray(rgba, np.uint8).reshape(h, w, 4)
        seg = np.asarray(seg, np.int64).reshape(h, w)
        return rgba[..., :3], seg

    def close(self) -> None:
        import shutil

        try:
            self.p.disconnect(physicsClientId=self.cid)
        finally:
            shutil.rmtree(self.dir, ignore_errors=True)


_BULLET: _Bullet | None = None


def _bullet() -> _Bullet:
    global _BULLET
    if _BULLET is None:
        _BULLET = _Bullet()
    return _BULLET


def projection_matrix(cam: Camera, near_m: float = NEAR_M, far_m: float = FAR_M) -> np.ndarray:
    """OpenGL projection (row-major 4x4) that maps the OpenGL eye frame to the pinhole pixels.

    Pixel u (OpenCV convention, pixel centres at integers) = fx * X/Z + cx; the GL viewport puts
    pixel centres at i + 0.5, hence the half-pixel shift of the principal point.
    """
    W, H = cam.width, cam.height
    cx, cy = cam.cx + PIXEL_SHIFT[0], cam.cy + PIXEL_SHIFT[1]
    n, f = near_m, far_m
    return np.array(
        [
            [2 * cam.fx / W, 0.0, (W - 2 * cx) / W, 0.0],
            [0.0, 2 * cam.fy / H, (2 * cy - H) / H, 0.0],
            [0.0, 0.0, -(f + n) / (f - n), -2 * f * n / (f - n)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )


def render_points_probe(
    points_cm: np.ndarray, cam: Camera, radius_cm: float = 0.3
) -> list[tuple[float, float]]:
    """Render small spheres at camera-frame points; return each one's mask centroid (u, v) in pixels.

    Used to test that the renderer agrees with the pinhole model of `Camera.project`.
    """
    b = _bullet()
    b.reset()
    bodies = []
    for pt in np.asarray(points_cm, float).reshape(-1, 3):
        sphere = mk.ball(2 * radius_cm, None, 1.0, "plastic")
        verts = sphere.mesh.vertices - np.array([0, 0, radius_cm])
        bodies.append(b.add(Mesh(verts, sphere.mesh.uvs, sphere.mesh.faces), np.eye(3), pt, None))
    _, seg = b.render(cam, (0, -1, -1), (1, 1, 1), 0.6, 0.4, 0.0, False)
    out = []
    for body in bodies:
        ys, xs = np.nonzero(seg == body)
        out.append((float(xs.mean()), float(ys.mean())) if len(xs) else (math.nan, math.nan))
    return out


# ------------------------------------------------------------------------------------------
# Scene sampling


def _sample_target(cfg: SceneConfig, rng: np.random.Generator) -> Instance:
    from ..eval.metrics import PAPER_TABLE3

    if rng.random() < cfg.paper_object_fraction:
        rows = [r[0] for r in PAPER_TABLE3]
        return paper_instance(rows[int(rng.integers(len(rows)))], rng)
    cats = cfg.categories
    return random_instance(cats[int(rng.integers(len(cats)))], rng)


_PHOTO_CACHE: dict[tuple[str, str], list[Path]] = {}


def _photo_files(root: str, material: str) -> list[Path]:
    """Train-split photos of one material class (the material classifier's split, so a photo it
    validates or tests on never textures a training render)."""
    key = (root, material)
    if key not in _PHOTO_CACHE:
        from ..material.realdata import grouped_split

        files = sorted(
            p
            for p in (Path(root) / material).glob("*")
            if p.suffix.lower() in (".jpg", ".jpeg", ".png")
        )
        _PHOTO_CACHE[key] = grouped_split(files, 0.15, 0.2)["train"] if files else []
    return _PHOTO_CACHE[key]


def _photo_texture(
    root: str, material: str, rng: np.random.Generator, size: int = 256
) -> np.ndarray | None:
    """A random square crop of a random train-split photo of ``material``, RGB, ``size`` px."""
    import cv2

    files = _photo_files(root, material)
    if not files:
        return None
    img = cv2.imread(str(files[int(rng.integers(len(files)))]))
    if img is None:
        return None
    h, w = img.shape[:2]
    side = int(min(h, w) * rng.uniform(0.5, 1.0))
    y0, x0 = int(rng.integers(0, h - side + 1)), int(rng.integers(0, w - side + 1))
    crop = cv2.resize(
        img[y0 : y0 + side, x0 : x0 + side], (size, size), interpolation=cv2.INTER_AREA
    )
    return np.ascontiguousarray(crop[..., ::-1])


def _texture_for(
    instance: Instance, rng: np.random.Generator, split: str, cfg: SceneConfig | None = None
) -> np.ndarray:
    mat = instance.model.material
    photo = cfg is not None and cfg.photo_texture_dir and mat in MATERIAL_CLASSES
    if photo and rng.random() < cfg.photo_texture_fraction:
        tex = _photo_texture(cfg.photo_texture_dir, mat, rng)
        if tex is not None:
            return tex
    if mat not in MATERIAL_CLASSES:  # apples: red/green skin with speckles
        base = np.array([rng.uniform(0.55, 0.85), rng.uniform(0.1, 0.6), rng.uniform(0.05, 0.2)])
        tex = np.ones((64, 64, 3)) * base
        tex *= 0.85 + 0.15 * rng.random((64, 64, 1))
        return (np.clip(tex, 0, 1) * 255).astype(np.uint8)
    seed = split_seeds(split, 1, start=int(rng.integers(0, 10**6)))[0]
    return render_texture(mat, seed, (256, 256))


def _pose_target(
    inst: Instance,
    up: np.ndarray,
    e1: np.ndarray,
    t_m: np.ndarray,
    x_m: np.ndarray,
    table_h: float,
    cfg: SceneConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Rotation object->camera and origin (cm) of the target standing (or lying) on the table at
    height ``table_h`` (along ``up``), on the glove's left, near the marker's range along ``e1``."""
    u = rng.uniform
    e2 = np.cross(up, e1)  # horizontal, to the left in the image
    xh = x_m - (x_m @ up) * up
    xh = xh / np.linalg.norm(xh) if np.linalg.norm(xh) > 1e-6 else -e2
    tilt = u(*cfg.target_tilt_deg)
    roll = 0.0
    if inst.orientation == "flat":  # on the table, face up, turned in the table plane
        roll = u(*cfg.cutlery_roll_deg)
        R_w = rot(up, roll) @ np.column_stack([xh, np.cross(up, xh), up])
    elif inst.orientation == "lying":  # axis (local z) horizontal, roughly across the view
        roll = u(-20, 20)
        ax = rot(up, roll) @ xh
        R_w = np.column_stack([np.cross(up, ax), up, ax]) @ rot([0, 0, 1], u(0, 360))
    else:  # upright and facing (bowls) stand on their base: local z up, turned about it
        yaw = u(-30, 30)
        R_w = rot(e2, tilt) @ np.column_stack([xh, np.cross(up, xh), up]) @ rot([0, 0, 1], yaw)
        roll = yaw
    v = inst.model.mesh.vertices @ R_w.T
    lat = v @ e2
    gap = u(*cfg.target_gap_cm)
    dz = u(*cfg.target_depth_offset_cm)
    # horizontal place: left of the marker (its half side, the plate's margin and the gap), at the
    # marker's range along the line of sight plus the offset; the lowest point on the table
    along = (t_m @ e1) + dz - ((v @ e1).max() + (v @ e1).min()) / 2
    side = (t_m @ e2) + cfg.marker_side_cm / 2 + 0.6 + gap - lat.min()
    height = table_h - (v @ up).min()
    origin = along * e1 + side * e2 + height * up
    return R_w, origin, {"roll_deg": roll, "tilt_deg": tilt, "depth_offset_cm": dz, "gap_cm": gap}


def _glove_parts() -> list[tuple[Mesh, np.ndarray]]:
    """Glove proxy in the marker frame: linkage plate under the marker, index finger, palm,
    the other fingers, thumb and forearm, reaching in from the lower right (right hand)."""
    parts: list[tuple[Mesh, np.ndarray]] = []
    plate = _box(3.4, 3.4, 0.5)
    parts.append((plate, np.array([0.0, 0.0, -0.27])))
    parts.append(
        (
            mk.tube(np.array([[1.5, 0.2, -1.0], [-0.4, 0.3, -1.3], [-1.6, 0.1, -1.8]]), 0.85),
            np.zeros(3),
        )
    )
    for k, dy in enumerate((-2.0, -3.8, -5.4)):
        pts = np.array([[4.0, dy, -1.5], [1.5, dy - 0.2, -2.0], [0.0, dy - 0.5, -3.0]])
        parts.append((mk.tube(pts, 0.8 - 0.06 * k), np.zeros(3)))
    palm = _box(6.0, 7.5, 2.8)
    parts.append((palm, np.array([6.5, -3.0, -2.2])))
    parts.append(
        (
            mk.tube(np.array([[5.0, -6.5, -1.0], [2.5, -7.8, 0.0], [0.5, -7.5, 0.2]]), 0.9),
            np.zeros(3),
        )
    )
    parts.append(
        (
            mk.tube(np.array([[9.0, -4.0, -2.0], [16.0, -12.0, 4.0], [24.0, -20.0, 10.0]]), 3.2),
            np.zeros(3),
        )
    )
    return parts


def _table_texture(rng: np.random.Generator) -> np.ndarray:
    kind = rng.random()
    if kind < 0.5:
        return render_texture("wood", int(rng.integers(0, 10**6)), (256, 256))
    col = rng.uniform(0.25, 0.9, 3)
    tex = np.ones((128, 128, 3)) * col
    if kind < 0.75:  # checked cloth
        yy, xx = np.mgrid[0:128, 0:128]
        tex *= (0.8 + 0.2 * (((xx // 16) + (yy // 16)) % 2))[..., None]
    tex *= 0.92 + 0.08 * rng.random((128, 128, 1))
    return (np.clip(tex, 0, 1) * 255).astype(np.uint8)


def _wall_texture(rng: np.random.Generator) -> np.ndarray:
    mats = list(MATERIAL_CLASSES)
    t = render_texture(
        mats[int(rng.integers(len(mats)))], int(rng.integers(0, 10**6)), (128, 128)
    ).astype(float)
    grey = np.full_like(t, 255 * rng.uniform(0.4, 0.9))
    return (0.35 * t + 0.65 * grey).astype(np.uint8)


def _selection_score(box, mu: float, mv: float) -> float:
    """Eq. 4 with the default ArucoConfig weights and signs (objects right of / above the marker
    penalised for a right-handed glove): scenes keep distractors well behind the target on it."""
    from ..config import ArucoConfig

    c = ArucoConfig()
    xs, ys = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    side = 1.0 if c.handedness == "right" else -1.0
    return c.w0 * side * (xs - mu) + c.w1 * (mv - ys) + math.hypot(xs - mu, ys - mv)


def _bbox(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return None
    return (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))


def _apply_distortion(
    img: np.ndarray, seg: np.ndarray, cam: Camera
) -> tuple[np.ndarray, np.ndarray]:
    """Warp an ideal pinhole rendering to the lens model of ``cam`` (image and segmentation)."""
    import cv2

    if not np.any(cam.dist):
        return img, seg
    ys, xs = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float32)
    pts = np.stack([xs.ravel(), ys.ravel()], 1).reshape(-1, 1, 2)
    und = cv2.undistortPoints(pts, cam.K, cam.dist, P=cam.K).reshape(cam.height, cam.width, 2)
    mx, my = und[..., 0].astype(np.float32), und[..., 1].astype(np.float32)
    img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    seg = cv2.remap(
        seg.astype(np.float32), mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE
    )
    return img, seg.astype(np.int64)


def render_scene(
    seed: int,
    cfg: SceneConfig | None = None,
    target: Instance | None = None,
    target_pose: dict | None = None,
) -> RenderedScene:
    """Render one FPV grasp scene; the same (seed, cfg) always gives the same image and truth.

    ``target`` replaces the sampled grasp target; ``target_pose`` may fix any of roll_deg,
    tilt_deg, depth_offset_cm (tests use it to place a known object exactly in the marker plane).
    """
    import cv2

    cfg = cfg or SceneConfig()
    cam = cfg.camera()
    pin = Camera(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
    rng = np.random.default_rng([20260, int(seed)])
    u = rng.uniform

    inst = target or _sample_target(cfg, rng)
    sub = cfg
    if target_pose:
        if "roll_deg" in target_pose and inst.orientation != "flat":
            raise ConfigError("target_pose roll_deg is only for flat objects")
        sub = SceneConfig(
            **{
                **cfg.model_dump(),
                **{
                    k2: (target_pose[k1], target_pose[k1])
                    for k1, k2 in (
                        ("roll_deg", "cutlery_roll_deg"),
                        ("tilt_deg", "target_tilt_deg"),
                        ("depth_offset_cm", "target_depth_offset_cm"),
                        ("gap_cm", "target_gap_cm"),
                    )
                    if k1 in target_pose
                },
            }
        )
    pose_rng = np.random.default_rng([20261, int(seed)])
    for _attempt in range(
        40
    ):  # camera, marker and target pose; retried until the target is in view
        pitch = u(*cfg.camera_pitch_deg)
        up = world_up(pitch)
        mu, mv = u(0.55, 0.72) * cfg.width, u(0.5, 0.68) * cfg.height
        depth = u(*cfg.marker_depth_cm)
        t_m = pin.rays(np.array([[mu, mv]]))[0] * depth
        d = t_m / np.linalg.norm(t_m)
        d_h = d - (d @ up) * up
        e1 = d_h / np.linalg.norm(d_h)  # horizontal line of sight to the marker
        facing = u(0, 1) < cfg.marker_facing_fraction
        z_m = -d if facing else -e1
        z_m = rot(up, u(*cfg.marker_yaw_deg)) @ z_m
        x_m = np.cross(up, z_m)
        x_m /= np.linalg.norm(x_m)
        R_cm = rot(x_m, u(*cfg.marker_pitch_deg)) @ np.column_stack([x_m, np.cross(z_m, x_m), z_m])
        # the table just under the glove's plate (the hand hovers over it), the target on it
        plate = np.array(
            [[-1.7, -1.7, -0.52], [1.7, -1.7, -0.52], [-1.7, 1.7, -0.52], [1.7, 1.7, -0.52]]
        )
        table_h = float(((plate @ R_cm.T + t_m) @ up).min() - u(*sub.hand_clearance_cm))
        R_t, t_t, pose = _pose_target(inst, up, e1, t_m, R_cm[:, 0], table_h, sub, pose_rng)
        v_px = pin.project(inst.model.mesh.vertices @ R_t.T + t_t)
        if (
            v_px.min() >= 8
            and v_px[:, 0].max() <= cfg.width - 8
            and v_px[:, 1].max() <= cfg.height - 8
        ):
            break
    pose["marker_facing"] = bool(facing)
    rvec = cv2.Rodrigues(R_cm)[0].ravel()
    tex = _texture_for(inst, rng, cfg.texture_split, cfg)
    placed = [PlacedObject(inst, R_t, t_t, tex, is_target=True)]
    v_t = placed[0].vertices_cam()
    n_dis = int(rng.integers(cfg.n_distractors[0], cfg.n_distractors[1] + 1))
    target_px = pin.project(v_t)
    tb = (*target_px.min(0), *target_px.max(0))
    score_target = _selection_score(tb, mu, mv)
    for _ in range(n_dis):
        pool = cfg.distractor_categories or (*TARGET_CATEGORIES, "apple")
        cat = pool[int(rng.integers(len(pool)))]
        dinst = random_instance(cat, rng)
        for _try in range(25):
            pu, pv = u(0.05, 0.95) * cfg.width, u(0.35, 0.95) * cfg.height
            ray = pin.rays(np.array([[pu, pv]]))[0]
            denom = ray @ up
            if denom > -1e-3:
                continue
            s = table_h / denom
            if not 25.0 < s * ray[2] < 150.0:
                continue
            base_pt = ray * s
            if dinst.model.kind == "flat":
                xd = np.cross(up, z_m) / np.linalg.norm(np.cross(up, z_m))
                R_d = np.column_stack([xd, np.cross(up, xd), up])  # lying flat on the table
                R_d = R_d @ rot([0, 0, 1], u(0, 360))
                lift = dinst.model.params.get("thickness", 0.5) / 2
            else:
                R_d = np.column_stack([x_m, np.cross(up, x_m), up]) @ rot([0, 0, 1], u(0, 360))
                lift = 0.0
            t_d = base_pt + up * lift
            pd = PlacedObject(dinst, R_d, t_d, np.zeros((1, 1, 3), np.uint8))
            px = pin.project(pd.vertices_cam())
            db = (*px.min(0), *px.max(0))
            ix = max(0, min(db[2], tb[2] + 15) - max(db[0], tb[0] - 15))
            iy = max(0, min(db[3], tb[3] + 15) - max(db[1], tb[1] - 15))
            inside = db[0] >= 0 and db[1] >= 0 and db[2] <= cfg.width and db[3] <= cfg.height
            on_hand = db[0] < mu + 300 and db[2] > mu - 60 and db[3] > mv - 60
            # the target must stay the clear choice of Eq. 4 (the distractor is a distractor)
            if (
                ix * iy > 0
                or not inside
                or on_hand
                or _selection_score(db, mu, mv) < 1.5 * score_target + 40
            ):
                continue
            pd.texture_rgb = _texture_for(dinst, rng, cfg.texture_split, cfg)
            placed.append(pd)
            break

    # lights and rendering
    b = _bullet()
    b.reset()
    table_R = np.column_stack([np.cross(up, z_m), np.cross(up, np.cross(up, z_m)), up])
    if np.linalg.det(table_R) < 0:
        table_R[:, 1] *= -1
    table_c = up * table_h + np.array([0, 0, depth]) - up * (up @ np.array([0, 0, depth]))
    b.add(_quad(150, 150, 4, 4), table_R, table_c, _table_texture(rng), specular=(0.1, 0.1, 0.1))
    wall_d = u(110, 250)
    wall = _wall_texture(rng)
    if cfg.photo_texture_dir and rng.random() < cfg.photo_texture_fraction:
        mats = list(MATERIAL_CLASSES)
        photo = _photo_texture(cfg.photo_texture_dir, mats[int(rng.integers(len(mats)))], rng, 128)
        wall = wall if photo is None else photo
    b.add(
        _quad(400, 300, 3, 3),
        np.diag([1.0, -1.0, -1.0]),
        np.array([0, 0, wall_d]),
        wall,
        specular=(0, 0, 0),
    )
    glove_rgb = rng.uniform(0.05, 0.35, 3)
    glove_tex = (
        (np.ones((32, 32, 3)) * glove_rgb * (0.85 + 0.3 * rng.random((32, 32, 1))) * 255)
        .clip(0, 255)
        .astype(np.uint8)
    )
    for mesh, off in _glove_parts():
        b.add(mesh, R_cm, t_m + R_cm @ off, glove_tex, specular=(0.05, 0.05, 0.05))
    mtex, ratio = marker_texture(cfg.dictionary, cfg.marker_id)
    half = cfg.marker_side_cm * ratio / 2
    b.add(_quad(half, half), R_cm, t_m, mtex, specular=(0.05, 0.05, 0.05))
    for pobj in placed:
        spec = {"metal": 0.9, "glass": 0.8, "ceramic": 0.6, "plastic": 0.4}.get(
            pobj.instance.model.material, 0.1
        )
        pobj.body = b.add(
            pobj.instance.model.mesh, pobj.R, pobj.t_cm, pobj.texture_rgb, specular=(spec,) * 3
        )
    light = -up * u(0.6, 1.0) + np.array([u(-0.7, 0.7), 0, u(-0.8, 0.2)])
    light = light / np.linalg.norm(light)
    light_gl = light * np.array([1, -1, -1])  # to the GL frame pybullet lights in
    warm = u(0.85, 1.0, 3)
    ambient, diffuse, specular = u(0.45, 0.7), u(0.35, 0.6), u(0.1, 0.5)
    rgb, seg = b.render(pin, light_gl, warm, ambient, diffuse, specular, cfg.shadows)
    img = rgb[..., ::-1].astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), 0.6)
    img = img * u(0.85, 1.1) + rng.normal(0, cfg.noise_sigma, img.shape)
    img = np.clip(img, 0, 255).astype(np.uint8)
    img, seg = _apply_distortion(img, seg, cam)

    # ground truth
    corners_m = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]]) * cfg.marker_side_cm / 2
    corners_px = cam.project(corners_m @ R_cm.T + t_m)
    objects, masks = [], []
    for pobj in placed:
        mask = seg == pobj.body
        box = _bbox(mask)
        if box is None or mask.sum() < 30:
            continue
        m = pobj.instance.model
        rec = {
            "category": m.category,
            "material": m.material,
            "bbox_xyxy": box,
            "weight_g": m.mass_g,
            "is_target": pobj.is_target,
            "name": m.name,
            "fill_fraction": m.fill_fraction,
        }
        if pobj.is_target:
            axis_c = pobj.R @ main_axis_local(pobj.instance)
            rec["size_cm"] = own_size(pobj.vertices_cam(), axis_c)
            v_m = (pobj.vertices_cam() - t_m) @ R_cm  # camera -> marker frame
            rec["size_marker_plane_cm"] = size_in_marker_plane(v_m, R_cm.T @ axis_c)
        objects.append(rec)
        masks.append(mask)
    scene = {
        "seed": int(seed),
        "camera_pitch_deg": pitch,
        "marker_depth_cm": depth,
        "target_paper_row": inst.paper_row or "",
        **pose,
    }
    return RenderedScene(img, rvec, t_m.copy(), corners_px, objects, masks, scene)


def to_annotation_objects(scene: RenderedScene) -> list:
    """The scene's objects as `eval.dataset.ObjectAnn` records (masks as RLE)."""
    from ..eval.dataset import ObjectAnn

    out = []
    for rec, mask in zip(scene.objects, scene.masks, strict=True):
        out.append(ObjectAnn(mask_rle=MaskRLE.encode(mask), **rec))
    return out


def write_scene(writer, sc: RenderedScene, file: str) -> None:
    """Add one rendered scene to an FPV set (`eval.dataset.DatasetWriter`) as `file`: the image,
    every object's annotation, the marker's true pose, the scene's parameters and the glove IMU
    consistent with the rendered marker (its normal is the glove's dorsal axis)."""
    from ..eval.dataset import MarkerTruth

    marker = MarkerTruth(
        rvec=tuple(map(float, sc.marker_rvec)),
        tvec_cm=tuple(map(float, sc.marker_tvec_cm)),
        corners_px=tuple(tuple(map(float, c)) for c in sc.marker_corners_px),
    )
    scene = {k: v for k, v in sc.scene.items() if v is not None}
    imu = imu_for_marker(sc.marker_rvec, float(scene["camera_pitch_deg"]))
    writer.add(sc.image_bgr, to_annotation_objects(sc), marker, scene=scene, file=file, imu=imu)


def render_dataset(
    out_dir,
    n: int,
    seed: int = 0,
    cfg: SceneConfig | None = None,
    progress: bool = False,
    description: str = "",
) -> Path:
    """Render ``n`` scenes (seeds ``seed .. seed+n-1``) into an FPV set folder; returns annotations.json."""
    from ..eval.dataset import DatasetWriter, MarkerInfo

    if n < 1:
        raise ConfigError(f"--n must be >= 1, got {n}")
    cfg = cfg or SceneConfig()
    writer = DatasetWriter(
        out_dir,
        cfg.camera(),
        MarkerInfo(dictionary=cfg.dictionary, marker_id=cfg.marker_id, side_cm=cfg.marker_side_cm),
        description=description
        or f"visgrasp synthetic FPV set: {n} scenes from seed {seed} (pybullet TinyRenderer)",
        jpeg_quality=cfg.jpeg_quality,
    )
    seeds = range(int(seed), int(seed) + int(n))
    it = seeds
    if progress:
        try:
            from tqdm import tqdm

            it = tqdm(seeds, desc="render", unit="img")
        except ImportError:  # the progress bar is optional
            pass
    for s in it:
        write_scene(writer, render_scene(s, cfg), f"{s:06d}.jpg")
    return writer.close()
