"""The object catalogue of the FPV scenes: the paper's 15 objects (Table 3) and random instances of
the same categories, each with a material, realistic true density, wall thickness and fluid level.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from . import meshes as mk
from .meshes import Mesh, ObjectModel

# How an object is held relative to the marker frame (x right, y up, z towards the camera):
#   upright: lathe axis along y;  lying: lathe axis along x;  facing: lathe axis along z (opening to
#   the camera);  flat: a flat object with its length along x and its face towards the camera.
ORIENTATIONS = ("upright", "lying", "facing", "flat")

TARGET_CATEGORIES: tuple[str, ...] = (
    "bottle",
    "cup",
    "wine glass",
    "bowl",
    "spoon",
    "fork",
    "sports ball",
    "cell phone",
)

# True densities, g/cm^3 (ranges of real materials: PP/PS/PET, steel, soda-lime glass, porcelain/stoneware, hardwoods).
DENSITY_RANGE: dict[str, tuple[float, float]] = {
    "plastic": (0.9, 1.4),
    "metal": (7.75, 8.0),
    "glass": (2.4, 2.6),
    "ceramic": (2.2, 2.5),
    "wood": (0.55, 0.85),
}

# Which materials each category comes in.
CATEGORY_MATERIALS: dict[str, tuple[str, ...]] = {
    "bottle": ("plastic", "glass", "metal"),
    "cup": ("ceramic", "plastic", "metal", "glass"),
    "wine glass": ("glass",),
    "bowl": ("ceramic", "plastic", "wood", "metal"),
    "spoon": ("metal", "plastic", "wood"),
    "fork": ("metal", "plastic"),
    "sports ball": ("plastic",),
    "cell phone": ("plastic", "metal", "glass"),
}


@dataclass
class Instance:
    """An object model plus how it is held (orientation) and its display name."""

    model: ObjectModel
    orientation: str
    paper_row: str | None = None  # the Table 3 row it reproduces, if any


def _density(material: str, rng: np.random.Generator) -> float:
    lo, hi = DENSITY_RANGE[material]
    return float(rng.uniform(lo, hi))


def _wall(category: str, material: str, rng: np.random.Generator) -> float:
    table = {
        ("bottle", "plastic"): (0.03, 0.06),
        ("bottle", "glass"): (0.25, 0.4),
        ("bottle", "metal"): (0.05, 0.08),
        ("cup", "ceramic"): (0.35, 0.5),
        ("cup", "plastic"): (0.1, 0.2),
        ("cup", "metal"): (0.05, 0.1),
        ("cup", "glass"): (0.2, 0.35),
        ("bowl", "ceramic"): (0.4, 0.6),
        ("bowl", "plastic"): (0.15, 0.25),
        ("bowl", "wood"): (0.5, 0.8),
        ("bowl", "metal"): (0.08, 0.12),
        ("wine glass", "glass"): (0.1, 0.2),
    }
    lo, hi = table[(category, material)]
    return float(rng.uniform(lo, hi))


def random_instance(
    category: str, rng: np.random.Generator, material: str | None = None
) -> Instance:
    """A random object of ``category`` with a random material of that category (or ``material``)."""
    if category == "apple":
        return Instance(mk.apple(float(rng.uniform(6.5, 9.0)), rng), "upright")
    if category not in CATEGORY_MATERIALS:
        raise ConfigError(
            f"no generator for category '{category}'; choose from {sorted(CATEGORY_MATERIALS)} or 'apple'"
        )
    mats = CATEGORY_MATERIALS[category]
    mat = material or mats[int(rng.integers(len(mats)))]
    if mat not in mats:
        raise ConfigError(f"category '{category}' comes in {mats}, not '{mat}'")
    rho = _density(mat, rng)
    u = rng.uniform
    fill = float(u(0.0, 1.0))
    name = f"{mat} {category}"
    if category == "bottle":
        m = mk.bottle(u(5.5, 9.0), u(15.0, 28.0), _wall(category, mat, rng), fill, rho, mat, name)
        return Instance(m, "upright")
    if category == "cup":
        handle = mat != "glass" and rng.random() < 0.75
        m = mk.cup(
            u(7.0, 10.0),
            u(8.0, 12.0),
            _wall(category, mat, rng),
            fill,
            rho,
            mat,
            handle,
            taper=u(0.75, 1.0),
            name=name,
        )
        return Instance(m, "upright")
    if category == "wine glass":
        m = mk.wine_glass(
            u(6.0, 9.0), u(15.0, 22.0), _wall(category, mat, rng), fill, rho, mat, name
        )
        return Instance(m, "upright")
    if category == "bowl":
        d = u(12.0, 20.0)
        m = mk.bowl(
            d, d * u(0.3, 0.45), _wall(category, mat, rng), float(u(0.0, 0.6)), rho, mat, name
        )
        return Instance(m, "upright" if rng.random() < 0.6 else "facing")
    if category == "spoon":
        t = {"metal": (0.15, 0.25), "plastic": (0.12, 0.2), "wood": (0.4, 0.7)}[mat]
        out = mk.spoon_outline(u(13.0, 19.0), u(3.0, 4.5), u(0.9, 1.5))
        return Instance(mk.flat_object("spoon", out, u(*t), rho, mat, name), "flat")
    if category == "fork":
        t = {"metal": (0.15, 0.25), "plastic": (0.15, 0.25)}[mat]
        out = mk.fork_outline(u(14.0, 20.0), u(2.2, 3.0), u(0.8, 1.3))
        return Instance(mk.flat_object("fork", out, u(*t), rho, mat, name), "flat")
    if category == "sports ball":
        d = u(5.0, 12.0)
        return Instance(mk.ball(d, u(0.15, 0.3), rho, mat, name), "upright")
    # cell phone
    m = mk.phone(u(13.0, 16.5), u(6.5, 8.0), u(0.7, 0.9), u(140.0, 230.0), mat, name)
    return Instance(m, "flat")


def _scaled(model: ObjectModel, sx: float, sy: float, sz: float) -> ObjectModel:
    mesh = Mesh(model.mesh.vertices * np.array([sx, sy, sz]), model.mesh.uvs, model.mesh.faces)
    k = sx * sy * sz
    model.mesh = mesh
    model.shell_volume_cm3 *= k
    model.fluid_volume_cm3 *= k
    return model


def _fit(model: ObjectModel, orientation: str, w: float, h: float) -> ObjectModel:
    """Scale a model so that its marker-plane projection in ``orientation`` is exactly w x h cm."""
    ext = np.ptp(model.mesh.vertices, axis=0)
    if orientation == "upright":  # x -> w, z -> h (y follows x for roundness)
        return _scaled(model, w / ext[0], w / ext[0], h / ext[2])
    if orientation == "lying":  # z -> w (axis horizontal), x/y -> h
        return _scaled(model, h / ext[0], h / ext[1], w / ext[2])
    if orientation == "facing":  # x -> w, y -> h
        return _scaled(model, w / ext[0], h / ext[1], 1.0)
    return _scaled(model, w / ext[0], h / ext[1], 1.0)  # flat


# The fill level each Table 3 container is drawn with: U(0, 1), the bowl U(0, 0.6).
PAPER_FILL_MAX: dict[str, float] = {"ceramic bowl": 0.6}


def paper_fill_range(row: str) -> tuple[float, float]:
    """The (low, high) of the uniform fill level `paper_instance` draws for a Table 3 row."""
    return 0.0, PAPER_FILL_MAX.get(row, 1.0)


def paper_instance(row: str, rng: np.random.Generator, fill: float | None = None) -> Instance:
    """One of the paper's 15 objects, built to its Table 3 true w x h (fill level random, or
    `fill`: the same random draws are made either way, so only the fluid changes)."""
    from ..eval.metrics import PAPER_TABLE3

    rows = {r[0]: (r[1], r[2]) for r in PAPER_TABLE3}
    if row not in rows:
        raise ConfigError(f"unknown Table 3 object '{row}'; choose from {sorted(rows)}")
    if fill is not None and not 0.0 <= fill <= 1.0:
        raise ConfigError(f"fill level must be in [0, 1], got {fill}")
    w, h = rows[row]
    mat = row.split()[0]  # the rows that use it (cups, spoons, forks) start with their material
    given = fill
    drawn = float(rng.uniform(0, 1))  # drawn even when given: the later draws stay the same
    fill = drawn if given is None else float(given)
    if row.startswith("plastic bottle"):
        m, o = mk.bottle(w, h, 0.045, fill, 1.38, "plastic", row), "upright"
    elif row in ("plastic cup", "metal cup", "ceramic cup"):
        wall = {"plastic": 0.15, "metal": 0.07, "ceramic": 0.45}[mat]
        m, o = mk.cup(w * 0.75, h, wall, fill, _density(mat, rng), mat, True, 0.85, row), "upright"
    elif row == "glass cup":
        m, o = mk.cup(w, h, 0.3, fill, 2.5, "glass", False, 0.9, row), "upright"
    elif row == "wine glass":
        m, o = mk.wine_glass(h, w, 0.15, fill, 2.5, "glass", row), "lying"
    elif row == "ceramic bowl":
        bowl_fill = float(rng.uniform(*paper_fill_range(row)))
        bowl_fill = bowl_fill if given is None else float(given)
        m, o = mk.bowl(w, 0.4 * w, 0.5, bowl_fill, 2.4, "ceramic", row), "facing"
    elif row == "plastic ball":
        m, o = mk.ball(w, 0.2, 1.2, "plastic", row), "upright"
    elif row == "cell phone":
        m, o = mk.phone(w, h, 0.8, 190.0, "plastic", row), "flat"
    elif "spoon" in row:
        t = {"metal": 0.2, "plastic": 0.15, "wood": 0.5}[mat]
        m, o = (
            mk.flat_object(
                "spoon", mk.spoon_outline(w, h, h * 0.32), t, _density(mat, rng), mat, row
            ),
            "flat",
        )
    else:  # forks
        m, o = (
            mk.flat_object(
                "fork", mk.fork_outline(w, h, h * 0.4), 0.2, _density(mat, rng), mat, row
            ),
            "flat",
        )
    return Instance(_fit(m, o, w, h), o, paper_row=row)
