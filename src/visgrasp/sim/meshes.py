"""Object meshes built by visgrasp itself: lathe profiles (bottles, cups, glasses, bowls, balls, apples)
and extruded outlines (spoons, forks, phones), with UVs, exact volumes, and OBJ export.

Lengths are centimetres in the object's own frame: lathe objects stand on z = 0 with their axis
along +z; flat objects lie in the x-y plane (length along x) and are extruded along z.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError


@dataclass
class Mesh:
    """Triangle mesh: vertices (N,3) cm, uvs (N,2) in [0,1], faces (M,3) counter-clockwise outward."""

    vertices: np.ndarray
    uvs: np.ndarray
    faces: np.ndarray

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, np.float64).reshape(-1, 3)
        self.uvs = np.asarray(self.uvs, np.float64).reshape(-1, 2)
        self.faces = np.asarray(self.faces, np.int64).reshape(-1, 3)
        if len(self.uvs) != len(self.vertices):
            raise ConfigError(f"mesh has {len(self.vertices)} vertices but {len(self.uvs)} uvs")
        if len(self.faces) and (self.faces.min() < 0 or self.faces.max() >= len(self.vertices)):
            raise ConfigError("mesh face index out of range")

    def volume_cm3(self) -> float:
        """Enclosed volume by the divergence theorem (closed, outward-oriented surfaces)."""
        a, b, c = (self.vertices[self.faces[:, k]] for k in range(3))
        return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)

    @staticmethod
    def concat(parts: list[Mesh]) -> Mesh:
        off, vs, us, fs = 0, [], [], []
        for m in parts:
            vs.append(m.vertices)
            us.append(m.uvs)
            fs.append(m.faces + off)
            off += len(m.vertices)
        return Mesh(np.concatenate(vs), np.concatenate(us), np.concatenate(fs))

    def write_obj(self, path: str | Path, scale: float = 0.01) -> Path:
        """Write a Wavefront OBJ with UVs; ``scale`` converts cm to the file's units (m by default)."""
        path = Path(path)
        lines = ["# visgrasp procedural mesh"]
        lines += [f"v {x * scale:.6f} {y * scale:.6f} {z * scale:.6f}" for x, y, z in self.vertices]
        lines += [f"vt {u:.5f} {v:.5f}" for u, v in self.uvs]
        lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in self.faces]
        path.write_text("\n".join(lines) + "\n", encoding="ascii")
        return path


def lathe(profile: np.ndarray, segments: int = 48) -> Mesh:
    """Revolve a profile [(r, z), ...] about the z axis.

    A closed solid needs a profile that starts and ends on the axis (r = 0) and runs
    counter-clockwise in the (r, z) half plane (outer wall upwards, inner wall downwards).
    """
    prof = np.asarray(profile, np.float64)
    if prof.ndim != 2 or prof.shape[1] != 2 or len(prof) < 2 or np.any(prof[:, 0] < 0):
        raise ConfigError("lathe profile must be (N>=2, 2) with r >= 0")
    n = len(prof)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(prof, axis=0), axis=1))])
    vcoord = arc / max(arc[-1], 1e-9)
    ang = np.linspace(0.0, 2 * np.pi, segments + 1)
    r, z = prof[:, 0][:, None], prof[:, 1][:, None]
    verts = np.stack(
        [r * np.cos(ang)[None], r * np.sin(ang)[None], np.repeat(z, segments + 1, 1)], -1
    )
    uvs = np.stack(
        [np.repeat((ang / (2 * np.pi))[None], n, 0), np.repeat(vcoord[:, None], segments + 1, 1)],
        -1,
    )
    idx = np.arange(n * (segments + 1)).reshape(n, segments + 1)
    a, b = idx[:-1, :-1], idx[:-1, 1:]
    c, d = idx[1:, :-1], idx[1:, 1:]
    # profile runs upwards on the outside: (i, j) -> (i, j+1) -> (i+1, j+1) faces outwards
    f1 = np.stack([a, b, d], -1).reshape(-1, 3)
    f2 = np.stack([a, d, c], -1).reshape(-1, 3)
    return Mesh(verts.reshape(-1, 3), uvs.reshape(-1, 2), np.concatenate([f1, f2]))


def tube(path_pts: np.ndarray, radius: float, sides: int = 12) -> Mesh:
    """A closed tube of ``radius`` along a polyline (N,3), with flat end caps (used for cup handles)."""
    pts = np.asarray(path_pts, np.float64)
    n = len(pts)
    tang = np.gradient(pts, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    ref = np.array([0.0, 1.0, 0.0]) if abs(tang[0] @ [0, 1, 0]) < 0.9 else np.array([1.0, 0.0, 0.0])
    rings, uvs = [], []
    for i in range(n):
        nrm = np.cross(tang[i], ref)
        nrm /= np.linalg.norm(nrm)
        bin_ = np.cross(tang[i], nrm)
        th = np.linspace(0, 2 * np.pi, sides + 1)
        rings.append(pts[i] + radius * (np.cos(th)[:, None] * nrm + np.sin(th)[:, None] * bin_))
        uvs.append(np.stack([th / (2 * np.pi), np.full(sides + 1, i / (n - 1))], -1))
    verts = np.concatenate(rings)
    uv = np.concatenate(uvs)
    idx = np.arange(n * (sides + 1)).reshape(n, sides + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = [np.stack([a, c, d], -1).reshape(-1, 3), np.stack([a, d, b], -1).reshape(-1, 3)]
    # end caps as fans around the path end points
    verts = np.concatenate([verts, pts[[0, -1]]])
    uv = np.concatenate([uv, [[0.5, 0.0], [0.5, 1.0]]])
    c0, c1 = len(verts) - 2, len(verts) - 1
    faces.append(np.stack([np.full(sides, c0), idx[0, 1:], idx[0, :-1]], -1))
    faces.append(np.stack([np.full(sides, c1), idx[-1, :-1], idx[-1, 1:]], -1))
    m = Mesh(verts, uv, np.concatenate(faces))
    if m.volume_cm3() < 0:
        m.faces = m.faces[:, ::-1].copy()
    return m


def _ear_clip(poly: np.ndarray) -> list[tuple[int, int, int]]:
    """Triangulate a simple polygon (N,2), counter-clockwise, by ear clipping."""
    idx = list(range(len(poly)))
    tris = []

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    guard = 0
    while len(idx) > 3 and guard < 10 * len(poly) ** 2:
        guard += 1
        found = False
        for k in range(len(idx)):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            a, b, c = poly[i0], poly[i1], poly[i2]
            if cross(a, b, c) <= 1e-12:
                continue
            inside = False
            for j in idx:
                if j in (i0, i1, i2):
                    continue
                p = poly[j]
                if cross(a, b, p) >= 0 and cross(b, c, p) >= 0 and cross(c, a, p) >= 0:
                    inside = True
                    break
            if not inside:
                tris.append((i0, i1, i2))
                idx.pop(k)
                found = True
                break
        if not found:
            raise ConfigError("outline is not a simple counter-clockwise polygon")
    if len(idx) != 3:  # fewer than 3 points, or the guard ran out before the last ear
        raise ConfigError("outline is not a simple counter-clockwise polygon")
    tris.append((idx[0], idx[1], idx[2]))
    return tris


def extrude(outline: np.ndarray, thickness: float) -> Mesh:
    """Extrude a simple polygon outline (N,2) in x-y along z from -t/2 to +t/2, planar UVs."""
    poly = np.asarray(outline, np.float64)
    area2 = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    if area2 < 0:
        poly = poly[::-1]
    n = len(poly)
    lo, hi = poly.min(0), poly.max(0)
    span = max(hi - lo)
    uv = (poly - lo) / span
    tris = np.asarray(_ear_clip(poly))
    h = thickness / 2.0
    top = np.column_stack([poly, np.full(n, h)])
    bot = np.column_stack([poly, np.full(n, -h)])
    verts = np.concatenate([top, bot, top, bot])  # caps, then sides with their own uvs
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))]) / span
    uvs = np.concatenate(
        [uv, uv, np.column_stack([arc, np.ones(n)]), np.column_stack([arc, np.zeros(n)])]
    )
    faces = [tris, tris[:, ::-1] + n]
    i = np.arange(n)
    j = (i + 1) % n
    s_top, s_bot = 2 * n, 3 * n
    faces.append(np.stack([s_bot + i, s_bot + j, s_top + j], -1))
    faces.append(np.stack([s_bot + i, s_top + j, s_top + i], -1))
    return Mesh(verts, uvs, np.concatenate(faces))


def polygon_area(outline: np.ndarray) -> float:
    p = np.asarray(outline, np.float64)
    return float(abs(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])) / 2)


# ------------------------------------------------------------------------------------------
# Object generators


@dataclass
class ObjectModel:
    """One object instance: mesh (cm, object frame), category, material, true mass and its parts."""

    name: str
    category: str  # COCO name
    material: str
    mesh: Mesh
    kind: str  # "lathe" (axis = local z) or "flat" (length = local x, faces along local z)
    density_g_cm3: float
    shell_volume_cm3: float
    fluid_volume_cm3: float = 0.0
    fill_fraction: float | None = None
    fixed_mass_g: float | None = None  # objects whose mass is not density x volume (phone, apple)
    params: dict = field(default_factory=dict)

    @property
    def mass_g(self) -> float:
        if self.fixed_mass_g is not None:
            return self.fixed_mass_g
        return self.shell_volume_cm3 * self.density_g_cm3 + self.fluid_volume_cm3 * 1.0

    def cache_key(self) -> str:
        h = hashlib.sha1(self.mesh.vertices.tobytes() + self.mesh.faces.tobytes()).hexdigest()
        return h[:16]


def _frustum_volume(profile_rz: np.ndarray, z_top: float) -> float:
    """Volume of revolution of r(z) (monotone z, cavity profile) from its lowest z up to ``z_top``."""
    pts = [tuple(map(float, t)) for t in profile_rz]
    zs = [z for _, z in pts]
    # a point on the axis that shares its z with a wall point only closes the profile: drop it
    pts = [(r, z) for r, z in pts if r > 0 or zs.count(z) == 1]
    p = np.asarray(sorted(pts, key=lambda t: t[1]), np.float64)
    vol = 0.0
    for (r1, z1), (r2, z2) in zip(p[:-1], p[1:], strict=True):
        if z1 >= z_top:
            break
        if z2 > z_top:
            r2 = r1 + (r2 - r1) * (z_top - z1) / (z2 - z1)
            z2 = z_top
        vol += math.pi / 3 * (z2 - z1) * (r1 * r1 + r1 * r2 + r2 * r2)
    return vol


def _fill(inner: np.ndarray, fill: float) -> float:
    z0, z1 = inner[:, 1].min(), inner[:, 1].max()
    return _frustum_volume(inner, z0 + fill * (z1 - z0))


def _arc(r0: float, r1: float, z0: float, z1: float, n: int, power: float = 1.0) -> np.ndarray:
    t = np.linspace(0, 1, n)
    return np.column_stack([r0 + (r1 - r0) * np.sin(t * np.pi / 2) ** power, z0 + (z1 - z0) * t])


def bottle(
    diameter: float,
    height: float,
    wall: float,
    fill: float,
    density: float,
    material: str,
    name: str = "bottle",
) -> ObjectModel:
    R, H = diameter / 2, height
    neck = max(0.9, 0.3 * R)
    body = 0.62 * H
    shoulder = 0.22 * H
    t = np.linspace(0, 1, 10)
    sh_r = R - (R - neck) * (1 - np.cos(t * np.pi)) / 2
    outer = np.concatenate(
        [
            [[0, 0], [R * 0.92, 0], [R, 0.04 * H]],
            [[R, body]],
            np.column_stack([sh_r, body + t * shoulder])[1:],
            [[neck, H - 0.02], [neck * 0.95, H], [0, H]],
        ]
    )
    inner = np.concatenate(
        [
            [[0, H - wall * 2]],
            [[neck - wall, H - wall * 2]],
            np.column_stack([sh_r - wall, body + t * shoulder])[::-1],
            [[R - wall, wall * 2], [0, wall * 2]],
        ]
    )
    mesh = lathe(np.concatenate([outer, inner]))
    shell = mesh.volume_cm3()
    fluid = _fill(inner, fill)
    return ObjectModel(
        name,
        "bottle",
        material,
        mesh,
        "lathe",
        density,
        shell,
        fluid,
        fill,
        params={"diameter": diameter, "height": height, "wall": wall},
    )


def cup(
    diameter: float,
    height: float,
    wall: float,
    fill: float,
    density: float,
    material: str,
    handle: bool = True,
    taper: float = 0.85,
    name: str = "cup",
) -> ObjectModel:
    Rt, H = diameter / 2, height
    Rb = Rt * taper
    outer = np.array([[0, 0], [Rb, 0], [Rt, H]])
    inner = np.array([[Rt - wall, H], [Rb - wall, wall * 1.5], [0, wall * 1.5]])
    body = lathe(np.concatenate([outer, inner]), segments=48)
    parts = [body]
    handle_vol = 0.0
    if handle:
        # a D-shaped handle on +x, its ends buried 0.2 cm in the wall
        hr = max(0.3, 0.5 * wall + 0.25)
        reach = 0.28 * diameter  # the handle sticks out ~28% of the rim diameter
        zc, span = 0.52 * H, 0.32 * H
        th = np.linspace(-np.pi / 2, np.pi / 2, 16)
        rz = zc + span * np.sin(th)
        wall_r = Rb + (Rt - Rb) * (rz / H)
        x = wall_r - 0.2 + (reach + 0.2) * np.cos(th)
        path = np.column_stack([x, np.zeros_like(x), rz])
        hm = tube(path, hr)
        parts.append(hm)
        handle_vol = hm.volume_cm3() - 2 * math.pi * hr * hr * 0.2 * 0.5
    mesh = Mesh.concat(parts)
    shell = body.volume_cm3() + handle_vol
    return ObjectModel(
        name,
        "cup",
        material,
        mesh,
        "lathe",
        density,
        shell,
        _fill(inner, fill),
        fill,
        params={"diameter": diameter, "height": height, "wall": wall, "handle": handle},
    )


def wine_glass(
    bowl_diameter: float,
    height: float,
    wall: float,
    fill: float,
    density: float,
    material: str = "glass",
    name: str = "wine glass",
) -> ObjectModel:
    R, H = bowl_diameter / 2, height
    foot_r, foot_t = 0.75 * R, 0.3
    stem_r = 0.35
    stem_top = 0.45 * H
    bowl_h = H - stem_top
    t = np.linspace(0, 1, 14)
    # bowl: round bottom widening to R at 55% of its height, slightly closing to the rim
    br = (
        R
        * np.sin(np.clip(t / 0.55, 0, 1) * np.pi / 2)
        * np.where(t > 0.55, 1 - 0.12 * (t - 0.55) / 0.45, 1)
    )
    bz = stem_top + t * bowl_h
    outer = np.concatenate(
        [
            [
                [0, 0],
                [foot_r, 0],
                [foot_r, foot_t * 0.6],
                [stem_r * 2, foot_t],
                [stem_r, foot_t + 0.4],
            ],
            [[stem_r, stem_top - 0.3]],
            np.column_stack([np.maximum(br, stem_r), bz])[1:],
        ]
    )
    ib = np.column_stack([np.maximum(br - wall, 0.0), bz])[::-1]
    ib = ib[ib[:, 1] > stem_top + wall * 1.5]
    inner = np.concatenate([ib, [[0, stem_top + wall * 1.5]]])
    mesh = lathe(np.concatenate([outer, inner]))
    return ObjectModel(
        name,
        "wine glass",
        material,
        mesh,
        "lathe",
        density,
        mesh.volume_cm3(),
        _fill(inner, fill),
        fill,
        params={"bowl_diameter": bowl_diameter, "height": height},
    )


def bowl(
    diameter: float,
    depth: float,
    wall: float,
    fill: float,
    density: float,
    material: str,
    name: str = "bowl",
) -> ObjectModel:
    R, D = diameter / 2, depth
    foot = 0.4 * R
    t = np.linspace(0, 1, 14)
    orr = foot + (R - foot) * np.sin(t * np.pi / 2)
    oz = D * (1 - np.cos(t * np.pi / 2)) ** 0.9
    outer = np.concatenate([[[0, 0]], np.column_stack([orr, oz])])
    inner = np.concatenate(
        [np.column_stack([np.maximum(orr - wall, 0), np.maximum(oz, wall)])[::-1], [[0, wall]]]
    )
    mesh = lathe(np.concatenate([outer, inner]))
    return ObjectModel(
        name,
        "bowl",
        material,
        mesh,
        "lathe",
        density,
        mesh.volume_cm3(),
        _fill(inner, fill),
        fill,
        params={"diameter": diameter, "depth": depth},
    )


def ball(
    diameter: float, wall: float | None, density: float, material: str, name: str = "ball"
) -> ObjectModel:
    R = diameter / 2
    th = np.linspace(-np.pi / 2, np.pi / 2, 24)
    outer = np.column_stack([R * np.cos(th), R + R * np.sin(th)])
    outer[[0, -1], 0] = 0.0
    prof = outer
    if wall is not None:
        ri = R - wall
        inner = np.column_stack([ri * np.cos(th[::-1]), R + ri * np.sin(th[::-1])])
        inner[[0, -1], 0] = 0.0
        prof = np.concatenate([outer, inner])
    mesh = lathe(prof, segments=40)
    return ObjectModel(
        name,
        "sports ball",
        material,
        mesh,
        "lathe",
        density,
        mesh.volume_cm3(),
        params={"diameter": diameter},
    )


def apple(diameter: float, rng: np.random.Generator, name: str = "apple") -> ObjectModel:
    R = diameter / 2
    th = np.linspace(-np.pi / 2, np.pi / 2, 28)
    r = R * np.cos(th) * (1 + 0.08 * np.sin(th))
    z = R * 0.9 * (1 + np.sin(th))
    dimple = 0.12 * R * np.exp(-((th - np.pi / 2) ** 2) / 0.08) + 0.06 * R * np.exp(
        -((th + np.pi / 2) ** 2) / 0.08
    )
    prof = np.column_stack([r, z - dimple * np.sign(th)])
    prof[[0, -1], 0] = 0.0
    mesh = lathe(prof, segments=40)
    vol = mesh.volume_cm3()
    density = float(rng.uniform(0.78, 0.88))
    return ObjectModel(
        name, "apple", "organic", mesh, "lathe", density, vol, params={"diameter": diameter}
    )


def _rounded_rect(length: float, width: float, radius: float, n: int = 6) -> np.ndarray:
    pts = []
    hx, hy = length / 2 - radius, width / 2 - radius
    for cx, cy, a0 in ((hx, hy, 0), (-hx, hy, 90), (-hx, -hy, 180), (hx, -hy, 270)):
        for a in np.linspace(a0, a0 + 90, n):
            pts.append(
                (cx + radius * math.cos(math.radians(a)), cy + radius * math.sin(math.radians(a)))
            )
    return np.asarray(pts)


def spoon_outline(
    length: float, bowl_width: float, handle_width: float, bowl_frac: float = 0.32
) -> np.ndarray:
    """Counter-clockwise outline of a spoon lying along x, centred on its bounding box."""
    L, bw, hw = length, bowl_width, handle_width
    bl = bowl_frac * L
    th = np.linspace(np.pi / 2, 3 * np.pi / 2, 20)
    # bowl: an ellipse on the left end; handle: widening to a rounded end on the right
    bowl_pts = np.column_stack([bl / 2 + bl / 2 * np.cos(th), bw / 2 * np.sin(th)])
    neck_x = bl
    xs = np.linspace(neck_x + 0.6, L - hw * 0.6, 10)
    half = hw / 2 * (0.55 + 0.45 * (xs - xs[0]) / (xs[-1] - xs[0]))
    end_th = np.linspace(-np.pi / 2, np.pi / 2, 9)
    end = np.column_stack([L - hw * 0.6 + hw * 0.6 * np.cos(end_th), hw / 2 * np.sin(end_th)])
    lower = np.column_stack([xs, -half])
    upper = np.column_stack([xs[::-1], half[::-1]])
    neck = np.array([[bl * 0.98, -hw * 0.22], [neck_x + 0.3, -hw * 0.26]])
    neck_up = np.array([[neck_x + 0.3, hw * 0.26], [bl * 0.98, hw * 0.22]])
    pts = np.concatenate([bowl_pts, neck, lower, end[1:-1], upper, neck_up])
    pts = pts - (pts.min(0) + pts.max(0)) / 2
    return pts


def fork_outline(
    length: float, head_width: float, handle_width: float, tines: int = 4
) -> np.ndarray:
    """Counter-clockwise outline of a fork along x (tines at the left end), centred on its box."""
    L, hw, w = length, head_width, handle_width
    head_l = 0.3 * L
    tine_l = 0.55 * head_l
    gap = hw / (2 * tines - 1)
    y0 = -hw / 2
    ring = [(0.0, y0), (head_l * 0.5, y0), (head_l, -w * 0.3), (L - w * 0.5, -w / 2)]
    th = np.linspace(-np.pi / 2, np.pi / 2, 7)[1:-1]
    ring += [(L - w * 0.5 + w * 0.5 * math.cos(t), w / 2 * math.sin(t)) for t in th]
    ring += [(L - w * 0.5, w / 2), (head_l, w * 0.3), (head_l * 0.5, hw / 2), (0.0, hw / 2)]
    for k in range(tines - 1, 0, -1):
        y_lo, y_slot = y0 + 2 * k * gap, y0 + (2 * k - 1) * gap
        ring += [(0.0, y_lo), (tine_l, y_lo), (tine_l, y_slot), (0.0, y_slot)]
    p = np.asarray(ring)
    return p - (p.min(0) + p.max(0)) / 2


def flat_object(
    category: str,
    outline: np.ndarray,
    thickness: float,
    density: float,
    material: str,
    name: str,
    fixed_mass_g: float | None = None,
) -> ObjectModel:
    mesh = extrude(outline, thickness)
    return ObjectModel(
        name,
        category,
        material,
        mesh,
        "flat",
        density,
        mesh.volume_cm3(),
        fixed_mass_g=fixed_mass_g,
        params={
            "length": float(np.ptp(outline[:, 0])),
            "width": float(np.ptp(outline[:, 1])),
            "thickness": thickness,
        },
    )


def phone(
    length: float,
    width: float,
    thickness: float,
    mass_g: float,
    material: str = "plastic",
    name: str = "cell phone",
) -> ObjectModel:
    out = _rounded_rect(length, width, min(1.0, width * 0.12))
    vol = extrude(out, thickness).volume_cm3()
    return flat_object(
        "cell phone", out, thickness, mass_g / vol, material, name, fixed_mass_g=mass_g
    )
