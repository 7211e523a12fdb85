"""Grasp type from the object's features [length, height, width, mass, shape, rigidity, material]
(MagicHand's feature vector, seed 004), and the user's taught category -> grasp overrides (a file).

MagicHand learns the mapping with a small network on a dataset visgrasp does not have; these are
explicit rules over the same features, each returning its reason (docs/physics.md, "Grasp type").
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from ..errors import ConfigError, PlanningError
from ..records import GraspType

Shape = Literal["cylinder", "sphere", "box", "thin", "dish"]
Rigidity = Literal["rigid", "soft"]

# MagicHand Table I: rigidity by material (plastic soft; wood, glass, ceramic, steel rigid).
RIGIDITY: dict[str, Rigidity] = {
    "plastic": "soft",
    "wood": "rigid",
    "glass": "rigid",
    "ceramic": "rigid",
    "metal": "rigid",
}
# The shape a category usually has (COCO categories of visgrasp).
SHAPE: dict[str, Shape] = {
    "bottle": "cylinder",
    "cup": "cylinder",
    "wine glass": "cylinder",
    "vase": "cylinder",
    "banana": "cylinder",
    "bowl": "dish",
    "apple": "sphere",
    "orange": "sphere",
    "sports ball": "sphere",
    "cell phone": "box",
    "spoon": "thin",
    "fork": "thin",
    "knife": "thin",
}


@dataclass(frozen=True)
class GraspFeatures:
    """l >= h >= w in cm (sorted on construction), mass in g, shape, rigidity, material."""

    length_cm: float
    height_cm: float
    width_cm: float
    mass_g: float
    shape: Shape
    rigidity: Rigidity
    material: str

    def __post_init__(self) -> None:
        dims = sorted((self.length_cm, self.height_cm, self.width_cm), reverse=True)
        if not all(d > 0 for d in dims) or not self.mass_g > 0:
            raise PlanningError(
                f"grasp features need positive dimensions and mass, got {dims} cm, {self.mass_g} g"
            )
        object.__setattr__(self, "length_cm", dims[0])
        object.__setattr__(self, "height_cm", dims[1])
        object.__setattr__(self, "width_cm", dims[2])

    @classmethod
    def from_estimates(
        cls,
        category: str,
        width_cm: float,
        height_cm: float,
        mass_g: float,
        material: str,
        depth_cm: float | None = None,
    ) -> GraspFeatures:
        """Features from the pipeline's records: the unseen depth is taken as the width for round
        shapes and a tenth of it for thin ones."""
        shape = SHAPE.get(category, "box")
        if depth_cm is None:
            depth_cm = {"thin": 0.1 * min(width_cm, height_cm)}.get(shape, min(width_cm, height_cm))
        return cls(
            width_cm, height_cm, depth_cm, mass_g, shape, RIGIDITY.get(material, "rigid"), material
        )


class GraspSelector:
    """Rules over MagicHand's features.

    >>> s = GraspSelector()
    >>> s.select(GraspFeatures(20, 7, 7, 500, "cylinder", "soft", "plastic"))[0].value
    'cylinder'
    >>> s.select(GraspFeatures(16, 3, 0.3, 40, "thin", "rigid", "metal"))[0].value
    'tip'
    """

    def __init__(
        self, max_aperture_cm: float = 10.0, precision_max_g: float = 150.0, small_cm: float = 4.5
    ):
        self.max_aperture_cm = max_aperture_cm  # widest object the glove's power wrap closes around
        self.precision_max_g = precision_max_g  # a fingertip grasp holds up to about this much
        self.small_cm = small_cm  # below this a ball or box is held in the fingertips

    def select(self, f: GraspFeatures) -> tuple[GraspType, str]:
        if f.shape == "thin" or f.width_cm < 0.5:
            if f.mass_g <= self.precision_max_g:
                return GraspType.TIP, f"thin ({f.width_cm:.1f} cm) and light: a fingertip pinch"
            return GraspType.CYLINDER, f"thin but {f.mass_g:.0f} g: wrap the handle"
        if f.shape == "sphere":
            if f.length_cm <= self.small_cm and f.mass_g <= self.precision_max_g:
                return GraspType.TRIPOD, "small ball: precision circular (thumb, index, middle)"
            if f.width_cm > self.max_aperture_cm:
                return (
                    GraspType.TRIPOD,
                    f"wider than the glove's {self.max_aperture_cm:g} cm wrap: pinch it",
                )
            return GraspType.SPHERICAL, "ball: power circular"
        if f.shape == "dish" or f.width_cm > self.max_aperture_cm:
            return GraspType.TRIPOD, "open dish or wider than the glove's wrap: pinch the rim"
        if f.shape == "cylinder":
            if f.length_cm <= self.small_cm and f.mass_g <= self.precision_max_g:
                return GraspType.TRIPOD, "short small cylinder: precision prismatic"
            return GraspType.CYLINDER, "cylinder within the wrap: power wrap"
        # boxes: thin and light ones in the fingertips; heavy or soft ones in a power wrap, which
        # spreads the force over four fingers (MagicHand: soft objects need gentle, many-contact grasps)
        if f.mass_g > 2 * self.precision_max_g or (f.rigidity == "soft" and f.width_cm >= 3.0):
            return GraspType.CYLINDER, "heavy or soft box: power prismatic wrap"
        return GraspType.TRIPOD, "light box: precision prismatic"


class GraspOverrides:
    """Category -> grasp type that the user taught, persisted as JSON `{"category": "grasp"}`.

    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "grasps.json"
    >>> o = GraspOverrides(p); o.teach("cup", "tripod"); GraspOverrides.load(p).table["cup"].value
    'tripod'
    """

    def __init__(self, path: str | Path, table: dict[str, GraspType] | None = None):
        self.path = Path(path)
        self.table: dict[str, GraspType] = dict(table or {})

    @classmethod
    def load(cls, path: str | Path) -> GraspOverrides:
        p = Path(path)
        if not p.exists():
            return cls(p)  # nothing taught yet
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"grasp overrides file {p} is not JSON: {exc}") from None
        if not isinstance(data, dict):
            raise ConfigError(
                f"grasp overrides file {p} must hold an object {{category: grasp type}}"
            )
        table = {}
        for cat, g in data.items():
            try:
                table[str(cat)] = GraspType(g)
            except ValueError:
                raise ConfigError(
                    f"grasp overrides file {p}: '{cat}': unknown grasp type {g!r}; "
                    f"choose from {[t.value for t in GraspType]}"
                ) from None
        return cls(p, table)

    def teach(self, category: str, grasp: GraspType | str) -> None:
        """Remember `grasp` for `category` and write the file at once."""
        try:
            self.table[category] = GraspType(grasp)
        except ValueError:
            raise ConfigError(
                f"unknown grasp type {grasp!r}; choose from {[t.value for t in GraspType]}"
            ) from None
        self._write()

    def forget(self, category: str) -> None:
        """Drop what was taught for `category` (the table or the feature rules decide again)."""
        self.table.pop(category, None)
        self._write()

    def _write(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(self.path.suffix + ".tmp")  # never leave a half-written file
        tmp.write_text(
            json.dumps({k: v.value for k, v in sorted(self.table.items())}, indent=2),
            encoding="utf-8",
        )
        tmp.replace(self.path)
