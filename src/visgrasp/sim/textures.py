"""Procedural surface textures for the five material classes: wood, metal, ceramic, plastic, glass.

Every texture is a pure function of (material, seed, size); `texture_split(seed)` says which split
(train/val/test) a seed belongs to, so a material classifier can be tested on textures it never saw.

Split rule (stable API, relied on by the material training set):
    ``seed % 20`` in 0..13 -> "train" (70%), 14..16 -> "val" (15%), 17..19 -> "test" (15%).
Each seed draws its own variant family and continuous parameters (colours, grain frequency,
highlight layout, ...) from ``numpy.random.default_rng([material_index, seed])``, so no two seeds
share a texture and the test seeds are unseen instances of every family. A classifier that must
also generalise across families can hold out whole families with ``texture_family(material, seed)``.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable

import numpy as np

from ..errors import ConfigError

MATERIAL_CLASSES: tuple[str, ...] = ("ceramic", "glass", "metal", "plastic", "wood")

SPLITS: tuple[str, ...] = ("train", "val", "test")

# Variant families per class; the family of a seed is drawn from the seed's generator.
FAMILIES: dict[str, tuple[str, ...]] = {
    "ceramic": ("plain-glaze", "banded", "dotted", "crackle", "speckled-stoneware"),
    "glass": ("clear", "tinted", "frosted", "bottle-green", "amber"),
    "metal": ("brushed", "polished", "hammered", "anodized", "satin-steel"),
    "plastic": ("glossy", "matte", "two-tone", "speckled", "translucent"),
    "wood": ("straight-grain", "end-rings", "plywood-planks", "burl", "painted-worn"),
}


def texture_split(seed: int) -> str:
    """The split a texture seed belongs to: "train" (70%), "val" (15%) or "test" (15%).

    >>> [texture_split(s) for s in (0, 13, 14, 16, 17, 19, 20)]
    ['train', 'train', 'val', 'val', 'test', 'test', 'train']
    """
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"texture seed must be a non-negative integer, got {seed!r}")
    r = int(seed) % 20
    if r < 14:
        return "train"
    if r < 17:
        return "val"
    return "test"


def split_seeds(split: str, n: int, start: int = 0) -> list[int]:
    """The first ``n`` seeds >= ``start`` that belong to ``split``.

    >>> split_seeds("test", 4)
    [17, 18, 19, 37]
    """
    if split not in SPLITS:
        raise ConfigError(f"unknown split '{split}'; expected one of {SPLITS}")
    if n < 0:
        raise ConfigError(f"n must be >= 0, got {n}")
    out: list[int] = []
    s = max(0, int(start))
    while len(out) < n:
        if texture_split(s) == split:
            out.append(s)
        s += 1
    return out


def _rng(material: str, seed: int, salt: str = "") -> np.random.Generator:
    key = zlib.crc32(f"{material}/{salt}".encode())
    return np.random.default_rng([key, int(seed)])


def texture_family(material: str, seed: int) -> str:
    """The variant family (e.g. "brushed" metal) that ``render_texture(material, seed)`` draws."""
    _check_material(material)
    fams = FAMILIES[material]
    return fams[int(_rng(material, seed, "family").integers(len(fams)))]


def _check_material(material: str) -> None:
    if material not in MATERIAL_CLASSES:
        raise ConfigError(f"unknown material '{material}'; expected one of {MATERIAL_CLASSES}")


# ------------------------------------------------------------------------------------------
# Noise primitives (all return float32 arrays in roughly [0, 1])


def _value_noise(rng: np.random.Generator, h: int, w: int, cells: float) -> np.ndarray:
    import cv2

    s = float(max(h, w))
    gh = max(2, int(round(cells * h / s)))
    gw = max(2, int(round(cells * w / s)))
    grid = rng.random((gh + 1, gw + 1)).astype(np.float32)
    return cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC).clip(0, 1)


def _fbm(
    rng: np.random.Generator, h: int, w: int, cells: float = 4, octaves: int = 4
) -> np.ndarray:
    acc = np.zeros((h, w), np.float32)
    amp, tot = 1.0, 0.0
    for o in range(octaves):
        acc += amp * _value_noise(rng, h, w, cells * 2**o)
        tot += amp
        amp *= 0.5
    return acc / tot


def _grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    s = float(max(h, w))
    return x / s, y / s


def _mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    t = t[..., None] if t.ndim == 2 else t
    return a * (1 - t) + b * t


def _color(c) -> np.ndarray:
    return np.asarray(c, np.float32).reshape(1, 1, 3)


def _hsv(rng: np.random.Generator, h_range, s_range, v_range) -> np.ndarray:
    import colorsys

    hue = rng.uniform(*h_range) % 1.0
    return np.asarray(
        colorsys.hsv_to_rgb(hue, rng.uniform(*s_range), rng.uniform(*v_range)), np.float32
    )


def _highlights(
    rng: np.random.Generator, h: int, w: int, n: int, sharp: float, elong: float = 1.0
) -> np.ndarray:
    """Soft specular blobs (elongated along a random axis), in [0, 1]."""
    x, y = _grid(h, w)
    out = np.zeros((h, w), np.float32)
    for _ in range(n):
        cx, cy = rng.uniform(0.05, 0.95), rng.uniform(0.05, 0.95) * h / max(h, w)
        ang = rng.uniform(0, np.pi)
        dx, dy = x - cx, y - cy
        u = dx * np.cos(ang) + dy * np.sin(ang)
        v = -dx * np.sin(ang) + dy * np.cos(ang)
        r2 = (u / elong) ** 2 + v**2
        size = rng.uniform(0.02, 0.08)
        out = np.maximum(out, np.exp(-r2 / (2 * (size / sharp) ** 2)))
    return out


def _lighting(rng: np.random.Generator, h: int, w: int, strength: float) -> np.ndarray:
    """A smooth illumination gradient + vignette multiplier around 1."""
    x, y = _grid(h, w)
    ang = rng.uniform(0, 2 * np.pi)
    grad = (x - 0.5) * np.cos(ang) + (y - 0.5 * h / max(h, w)) * np.sin(ang)
    vign = (x - 0.5) ** 2 + (y - 0.5 * h / max(h, w)) ** 2
    return (1.0 + strength * grad - 0.6 * strength * vign).astype(np.float32)


# ------------------------------------------------------------------------------------------
# Wood


def _wood(rng: np.random.Generator, family: str, h: int, w: int) -> np.ndarray:
    x, y = _grid(h, w)
    light = _hsv(rng, (0.05, 0.11), (0.35, 0.65), (0.55, 0.92))
    dark = light * rng.uniform(0.35, 0.65)
    warp = _fbm(rng, h, w, cells=rng.uniform(2, 5))
    ang = rng.uniform(-0.25, 0.25) + (np.pi / 2 if rng.random() < 0.5 else 0.0)
    u = x * np.cos(ang) + y * np.sin(ang)
    v = -x * np.sin(ang) + y * np.cos(ang)
    freq = rng.uniform(18, 55)
    if family == "end-rings":
        cx, cy = rng.uniform(-0.3, 1.3), rng.uniform(-0.3, 1.3)
        r = np.sqrt((x - cx) ** 2 + ((y - cy) * rng.uniform(0.6, 1.4)) ** 2)
        phase = r * freq + warp * rng.uniform(2, 6)
    elif family == "burl":
        phase = (v * freq * 0.5) + _fbm(rng, h, w, cells=rng.uniform(5, 9)) * rng.uniform(12, 25)
    else:
        phase = v * freq + warp * rng.uniform(3, 9)
    rings = 0.5 + 0.5 * np.sin(2 * np.pi * phase)
    rings = rings ** rng.uniform(1.5, 4.0)  # late wood is narrow and dark
    fibre = _value_noise(rng, h, w, cells=rng.uniform(60, 120))
    t = np.clip(0.75 * rings + 0.25 * fibre, 0, 1)
    img = _mix(_color(light), _color(dark), t)
    if family == "plywood-planks":
        n_planks = int(rng.integers(3, 7))
        seam = (u * n_planks) % 1.0
        plank_id = np.floor(u * n_planks)
        shade = 0.85 + 0.3 * ((plank_id * 0.618) % 1.0)
        img = img * shade[..., None]
        img = img * np.where(seam < 0.015, 0.45, 1.0)[..., None]
    if family in ("straight-grain", "plywood-planks") and rng.random() < 0.6:
        # a knot: dark ellipse with rings bending around it
        kx, ky = rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8) * h / max(h, w)
        kr = np.sqrt(((x - kx) / 0.05) ** 2 + ((y - ky) / 0.03) ** 2)
        img = img * (1 - 0.5 * np.exp(-(kr**2)))[..., None]
    if family == "painted-worn":
        paint = _hsv(rng, (0, 1), (0.3, 0.7), (0.5, 0.9))
        wear = _fbm(rng, h, w, cells=6) > rng.uniform(0.45, 0.6)
        img = np.where(wear[..., None], img, _color(paint) * (0.9 + 0.1 * fibre[..., None]))
    return img * _lighting(rng, h, w, 0.25)[..., None]


# ------------------------------------------------------------------------------------------
# Metal


def _environment(rng: np.random.Generator, h: int, w: int, bands: int) -> np.ndarray:
    """A blurred studio-like reflection: bright and dark bands of a mirror surface, in [0, 1]."""
    x, y = _grid(h, w)
    ang = rng.uniform(0, np.pi)
    u = x * np.cos(ang) + y * np.sin(ang)
    env = np.zeros((h, w), np.float32)
    for _ in range(bands):
        c = rng.uniform(-0.2, 1.2)
        wdt = rng.uniform(0.02, 0.15)
        env += rng.uniform(0.4, 1.0) * np.exp(-((u - c) ** 2) / (2 * wdt**2))
    env += 0.25 * _fbm(rng, h, w, cells=2, octaves=2)
    return np.clip(env / max(1e-6, env.max()), 0, 1)


def _metal(rng: np.random.Generator, family: str, h: int, w: int) -> np.ndarray:
    import cv2

    tint = np.asarray([1.0, 1.0, 1.0], np.float32) * rng.uniform(0.55, 0.85)
    tint = tint * (1 + rng.uniform(-0.06, 0.06, 3)).astype(np.float32)  # steel, aluminium, chrome
    if family == "anodized":
        tint = _hsv(rng, (0, 1), (0.45, 0.8), (0.45, 0.85))
    env = _environment(rng, h, w, bands=int(rng.integers(2, 6)))
    if family in ("brushed", "satin-steel", "anodized"):
        streak = rng.random((h, w)).astype(np.float32)
        k = int(rng.integers(25, 80)) | 1
        ang = rng.uniform(0, 180)
        kernel = np.zeros((k, k), np.float32)
        kernel[k // 2, :] = 1.0 / k
        rot = cv2.getRotationMatrix2D((k / 2 - 0.5, k / 2 - 0.5), ang, 1.0)
        kernel = cv2.warpAffine(kernel, rot, (k, k))
        kernel /= max(1e-6, kernel.sum())
        streak = cv2.filter2D(streak, -1, kernel, borderType=cv2.BORDER_REFLECT)
        streak = (streak - streak.mean()) / (streak.std() + 1e-6)
        amp = 0.09 if family == "brushed" else 0.05
        base = 0.35 + 0.45 * env + amp * streak
        if family == "satin-steel":
            base = cv2.GaussianBlur(base, (0, 0), 1.5)
    elif family == "hammered":
        dents = _value_noise(rng, h, w, cells=rng.uniform(10, 22))
        gy, gx = np.gradient(dents)
        a = rng.uniform(0, 2 * np.pi)
        facet = gx * np.cos(a) + gy * np.sin(a)
        facet = facet / (np.abs(facet).max() + 1e-6)  # dents lit from one side
        base = 0.3 + 0.5 * env + 0.18 * facet
    else:  # polished: mirror, strong contrast, crisp highlights
        base = 0.12 + 0.85 * env**1.6
    spec = _highlights(
        rng, h, w, int(rng.integers(1, 4)), sharp=3.0 if family == "polished" else 1.2, elong=4.0
    )
    img = np.clip(base, 0, 1)[..., None] * _color(tint) + 0.8 * spec[..., None]
    return img * _lighting(rng, h, w, 0.15)[..., None]


# ------------------------------------------------------------------------------------------
# Ceramic


def _ceramic(rng: np.random.Generator, family: str, h: int, w: int) -> np.ndarray:
    import cv2

    x, y = _grid(h, w)
    if rng.random() < 0.5:
        glaze = _hsv(rng, (0.05, 0.15), (0.0, 0.15), (0.82, 0.98))  # white / cream
    else:
        glaze = _hsv(rng, (0, 1), (0.25, 0.7), (0.45, 0.9))
    img = np.ones((h, w, 3), np.float32) * _color(glaze)
    img *= (0.96 + 0.04 * _fbm(rng, h, w, cells=8))[..., None]
    accent = _hsv(rng, (0, 1), (0.4, 0.9), (0.2, 0.7))
    if family == "banded":
        ang = rng.choice([0.0, np.pi / 2]) + rng.uniform(-0.1, 0.1)
        v = -x * np.sin(ang) + y * np.cos(ang)
        n = int(rng.integers(1, 4))
        band = np.zeros((h, w), np.float32)
        for _ in range(n):
            c, wd = rng.uniform(0.1, 0.9), rng.uniform(0.01, 0.06)
            band = np.maximum(band, (np.abs(v - c) < wd).astype(np.float32))
        img = _mix(img, _color(accent), cv2.GaussianBlur(band, (0, 0), 0.8))
    elif family == "dotted":
        pitch = rng.uniform(0.05, 0.12)
        rad = pitch * rng.uniform(0.15, 0.35)
        dx = (x % pitch) - pitch / 2
        dy = ((y + (np.floor(x / pitch) % 2) * pitch / 2) % pitch) - pitch / 2
        dots = (dx**2 + dy**2 < rad**2).astype(np.float32)
        img = _mix(img, _color(accent), cv2.GaussianBlur(dots, (0, 0), 0.7))
    elif family == "crackle":
        # thin dark cracks along the ridges of a cellular pattern
        n = int(rng.integers(25, 70))
        pts = rng.random((n, 2)).astype(np.float32)
        pts[:, 1] *= h / max(h, w)
        d = np.sqrt((x[..., None] - pts[:, 0]) ** 2 + (y[..., None] - pts[:, 1]) ** 2)
        d.sort(axis=2)
        edge = np.clip(1 - (d[..., 1] - d[..., 0]) / 0.006, 0, 1)
        img = img * (1 - 0.35 * edge)[..., None]
    elif family == "speckled-stoneware":
        speck = (rng.random((h, w)) < rng.uniform(0.005, 0.02)).astype(np.float32)
        speck = cv2.GaussianBlur(speck, (0, 0), 0.8) * 3
        img = img * (1 - 0.5 * np.clip(speck, 0, 1))[..., None]
        img *= (0.9 + 0.1 * _fbm(rng, h, w, cells=5))[..., None]
    # glossy glaze: broad soft reflection + a few sharp window highlights
    soft = _highlights(rng, h, w, 1, sharp=0.5, elong=2.0)
    sharp = _highlights(rng, h, w, int(rng.integers(1, 4)), sharp=2.5, elong=rng.uniform(1, 3))
    img = img * (0.85 + 0.15 * soft[..., None]) + 0.9 * sharp[..., None]
    return img * _lighting(rng, h, w, 0.2)[..., None]


# ------------------------------------------------------------------------------------------
# Plastic


def _plastic(rng: np.random.Generator, family: str, h: int, w: int) -> np.ndarray:
    import cv2

    x, y = _grid(h, w)
    col = _hsv(rng, (0, 1), (0.55, 1.0), (0.5, 1.0))
    if rng.random() < 0.15:
        col = _hsv(rng, (0, 1), (0.0, 0.08), (0.1, 0.95))  # black/white/grey plastic
    img = np.ones((h, w, 3), np.float32) * _color(col)
    if family == "two-tone":
        col2 = _hsv(rng, (0, 1), (0.5, 1.0), (0.5, 1.0))
        ang = rng.uniform(0, np.pi)
        u = x * np.cos(ang) + y * np.sin(ang)
        img = _mix(img, _color(col2), (u > rng.uniform(0.3, 0.7)).astype(np.float32))
    elif family == "speckled":
        speck = rng.random((h, w)) < rng.uniform(0.01, 0.04)
        scol = _hsv(rng, (0, 1), (0.0, 1.0), (0.2, 1.0))
        img = np.where(speck[..., None], _color(scol), img)
    elif family == "translucent":
        behind = _fbm(rng, h, w, cells=3, octaves=2)
        img = img * (0.7 + 0.45 * behind)[..., None]
    # smooth body shading (moulded curvature) and a mould ripple
    shade = 0.85 + 0.25 * _fbm(rng, h, w, cells=1.5, octaves=1)
    img = img * shade[..., None]
    if family == "matte":
        img *= (0.97 + 0.06 * _value_noise(rng, h, w, cells=90))[..., None]
        spec = _highlights(rng, h, w, 1, sharp=0.6) * 0.25
    else:
        spec = (
            _highlights(rng, h, w, int(rng.integers(1, 3)), sharp=1.5, elong=rng.uniform(1, 4))
            * 0.7
        )
    img = img + spec[..., None]
    img = cv2.GaussianBlur(img, (0, 0), 0.6)
    return img * _lighting(rng, h, w, 0.2)[..., None]


# ------------------------------------------------------------------------------------------
# Glass


def _glass(rng: np.random.Generator, family: str, h: int, w: int) -> np.ndarray:
    import cv2

    x, y = _grid(h, w)
    # the scene behind the glass: blurred blobs and edges of a table and a wall
    back = np.zeros((h, w, 3), np.float32)
    base = _hsv(rng, (0, 1), (0.05, 0.4), (0.35, 0.8))
    back += _color(base)
    for _ in range(int(rng.integers(3, 8))):
        c = _hsv(rng, (0, 1), (0.1, 0.7), (0.2, 0.95))
        cx, cy = rng.uniform(0, 1), rng.uniform(0, 1) * h / max(h, w)
        r = rng.uniform(0.05, 0.3)
        m = (((x - cx) ** 2 + (y - cy) ** 2) < r**2).astype(np.float32)
        back = _mix(back, _color(c), m)
    # refraction through a curved wall: horizontal squeeze + ripple
    k = rng.uniform(0.05, 0.25)
    ripple = rng.uniform(0.002, 0.02) * np.sin(2 * np.pi * (y * rng.uniform(5, 20)))
    xs = (0.5 + (x - 0.5) * (1 + k * np.cos(np.pi * (x - 0.5)))) + ripple
    map_x = (xs * max(h, w)).astype(np.float32)
    map_y = (y * max(h, w)).astype(np.float32)
    back = cv2.remap(back, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    blur = 1.0 if family != "frosted" else rng.uniform(5, 10)
    back = cv2.GaussianBlur(back, (0, 0), blur)
    tints = {
        "clear": _hsv(rng, (0.45, 0.6), (0.0, 0.08), (0.9, 1.0)),
        "tinted": _hsv(rng, (0, 1), (0.2, 0.5), (0.75, 0.95)),
        "frosted": _hsv(rng, (0.5, 0.6), (0.0, 0.1), (0.9, 1.0)),
        "bottle-green": _hsv(rng, (0.28, 0.4), (0.5, 0.85), (0.45, 0.75)),
        "amber": _hsv(rng, (0.06, 0.1), (0.6, 0.9), (0.5, 0.8)),
    }
    tint = tints[family]
    img = back * _color(tint) * rng.uniform(0.75, 0.95)
    if family == "frosted":
        img = img * 0.7 + 0.3 * _color(tint) * 0.9
    # Fresnel: walls seen edge-on (image sides) are darker and reflect more
    edge = np.abs(x - 0.5) * 2
    img = img * (1 - 0.35 * edge**3)[..., None] + 0.15 * (edge**4)[..., None]
    # long vertical window reflections + small sharp glints
    u = x
    streak = np.zeros((h, w), np.float32)
    for _ in range(int(rng.integers(1, 4))):
        c, wd = rng.uniform(0.1, 0.9), rng.uniform(0.005, 0.03)
        streak = np.maximum(streak, np.exp(-((u - c) ** 2) / (2 * wd**2)) * rng.uniform(0.5, 1.0))
    streak *= 0.6 + 0.4 * _value_noise(rng, h, w, cells=3)
    glints = _highlights(rng, h, w, int(rng.integers(1, 4)), sharp=4.0)
    img = img + 0.8 * streak[..., None] + 0.9 * glints[..., None]
    return img


_RENDERERS: dict[str, Callable[[np.random.Generator, str, int, int], np.ndarray]] = {
    "wood": _wood,
    "metal": _metal,
    "ceramic": _ceramic,
    "plastic": _plastic,
    "glass": _glass,
}


def render_texture(material: str, seed: int, size: tuple[int, int] = (256, 256)) -> np.ndarray:
    """A procedural texture of ``material``: an (H, W, 3) uint8 RGB image, ``size = (H, W)``.

    Deterministic: the same (material, seed, size) always gives the same pixels. The seed's split
    is ``texture_split(seed)``; its variant family is ``texture_family(material, seed)``.

    >>> render_texture("wood", 3, (32, 48)).shape
    (32, 48, 3)
    """
    _check_material(material)
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"texture seed must be a non-negative integer, got {seed!r}")
    if (
        not isinstance(size, (tuple, list))
        or len(size) != 2
        or not all(isinstance(s, (int, np.integer)) and 8 <= s <= 4096 for s in size)
    ):
        raise ConfigError(
            f"texture size must be (height, width) with 8 <= each <= 4096, got {size!r}"
        )
    h, w = int(size[0]), int(size[1])
    family = texture_family(material, seed)
    rng = _rng(material, seed, "pixels")
    img = _RENDERERS[material](rng, family, h, w)
    # sensor noise, so that no class is identified by perfectly flat regions alone
    img = img + rng.normal(0.0, 0.012, img.shape).astype(np.float32)
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
