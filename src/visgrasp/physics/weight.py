"""Weight model of Sec. 6: shape rules per category from the measured size and the material's
density, with lower/upper bounds from the size uncertainty and the unknown fluid level.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..config import WeightConfig
from ..errors import WeightError
from ..records import ObjectSize, WeightEstimate
from ..vocabulary import CONTAINERS as VESSELS


@dataclass(frozen=True)
class _Mass:
    """Grams and volumes of one rule: floats, or arrays when the rule is given arrays (the Monte
    Carlo of physics.uncertainty evaluates every draw at once; each rule is elementwise)."""

    grams: float | np.ndarray
    shell_cm3: float | np.ndarray | None = None
    fluid_cm3: float | np.ndarray | None = None


def _hollow_cylinder(w, h, wall, inner_h, cone):
    """(shell volume, inner volume) of Eq. 16/18: cone * (pi (w/2)^2 h - pi (w/2 - wall)^2 inner_h)."""
    r_out = w / 2.0
    r_in = np.maximum(r_out - wall, 0.0)
    inner_h = np.maximum(inner_h, 0.0)
    outer = math.pi * r_out**2 * h
    inner = math.pi * r_in**2 * inner_h
    return cone * (outer - inner), inner


class WeightModel:
    """Mass of the target from its category, size (cm) and material (Sec. 6 of the paper).

    >>> from visgrasp.records import ObjectSize
    >>> m = WeightModel()
    >>> round(m.estimate("fork", ObjectSize(width_cm=12, height_cm=6), "metal").grams, 1)
    45.2
    """

    CONTAINERS = VESSELS  # the shared list (visgrasp.vocabulary.CONTAINERS)
    CUTLERY = ("spoon", "fork", "knife")

    def __init__(self, config: WeightConfig | None = None):
        self.config = config or WeightConfig()
        self._rules: dict[str, Callable[..., _Mass]] = {
            "sports ball": self._ball,
            "spoon": self._cutlery,
            "fork": self._cutlery,
            "knife": self._cutlery,
            "bottle": self._bottle,
            "vase": self._bottle,
            "cup": self._cup,
            "wine glass": self._wine_glass,
            "bowl": self._bowl,
        }

    @property
    def categories(self) -> list[str]:
        return sorted(set(self._rules) | set(self.config.category_average_g))

    def wall(self, category: str, material: str) -> float:
        """Wall thickness (cm) of a (category, material): the table, else the paper's 0.2 cm. For
        cutlery: the flat plate's effective thickness (the table, else the paper's 0.1 cm)."""
        key = f"{category}/{material}"
        if category in self.CUTLERY:
            plates = self.config.cutlery_thickness_cm_by_kind
            return float(plates.get(key, self.config.cutlery_thickness_cm))
        return float(self.config.wall_cm_by_kind.get(key, self.config.wall_cm))

    def shape_factor(self, category: str, material: str) -> float:
        """Volume of a container / that of its bounding cylinder: the table by (category,
        material), else the paper's 2/3 (its truncated cone)."""
        key = f"{category}/{material}"
        return float(self.config.cone_factor_by_kind.get(key, self.config.cone_factor))

    def density(self, material: str) -> float:
        try:
            return self.config.densities[material]
        except KeyError:
            raise WeightError(
                f"no density for material '{material}'; known: {sorted(self.config.densities)}"
            ) from None

    # ------------------------------------------------------------------ rules (w, h in cm)
    def _ball(
        self,
        w: float,
        h: float,
        rho: float,
        fill: float,
        wall: float | None = None,
        cone: float | None = None,
    ) -> _Mass:
        d = (w + h) / 2.0
        if self.config.ball_rule == "shell":  # a hollow ball: outer sphere minus inner sphere
            t = np.minimum(wall or self.config.wall_cm, d / 2.0)
            shell = math.pi / 6.0 * (d**3 - (d - 2 * t) ** 3)
            return _Mass(shell * rho, shell_cm3=shell)
        small, large = self.config.ball_diameter_limits_cm
        g_small, g_mid, g_large = self.config.ball_grams
        return _Mass(np.where(d < small, g_small, np.where(d <= large, g_mid, g_large)) + 0.0 * rho)

    def _cutlery(
        self,
        w: float,
        h: float,
        rho: float,
        fill: float,
        wall: float | None = None,
        cone: float | None = None,
    ) -> _Mass:
        v = (wall or self.config.cutlery_thickness_cm) * w * h  # Eq. 14: a plate (paper: 0.1 cm)
        return _Mass(v * rho, shell_cm3=v)  # Eq. 15

    def _fluid(self, inner, fill, capacity: float = 1.0, cone: float | None = None):
        if not self.config.cone_factor_applies_to_fluid:
            cone = 1.0
        elif cone is None:
            cone = self.config.cone_factor
        return cone * inner * capacity * fill

    def _bottle(
        self,
        w: float,
        h: float,
        rho: float,
        fill: float,
        wall: float | None = None,
        cone: float | None = None,
    ) -> _Mass:
        w, h = self._upright(w, h)
        t = wall or self.config.wall_cm
        k = self.config.cone_factor if cone is None else cone
        shell, inner = _hollow_cylinder(w, h, t, h - 2 * t, k)  # Eq. 16
        fluid = self._fluid(inner, fill, cone=k)
        return _Mass(shell * rho + fluid * self.config.fluid_density, shell, fluid)  # Eq. 17

    def _upright(self, w, h):
        """A bottle or glass seen wider than tall lies on its side: swap to (diameter, length)."""
        if not self.config.lying_containers:
            return w, h
        lying = w > h
        return np.where(lying, h, w), np.where(lying, w, h)

    def _cup_body(self, w, h, wall: float | None = None, cone: float | None = None):
        t = wall or self.config.wall_cm
        # a handle widens the box: the body is (1 - handle) of the width (Eq. 19)
        w = np.where(w >= h, (1.0 - self.config.cup_handle_fraction) * w, w)
        k = self.config.cone_factor if cone is None else cone
        return _hollow_cylinder(w, h, t, h - t, k)  # Eq. 18-19: open top

    def _cup(
        self,
        w: float,
        h: float,
        rho: float,
        fill: float,
        wall: float | None = None,
        cone: float | None = None,
    ) -> _Mass:
        shell, inner = self._cup_body(w, h, wall, cone)
        fluid = self._fluid(inner, fill, cone=cone)
        return _Mass(shell * rho + fluid * self.config.fluid_density, shell, fluid)  # Eq. 20

    def _wine_glass(
        self,
        w: float,
        h: float,
        rho: float,
        fill: float,
        wall: float | None = None,
        cone: float | None = None,
    ) -> _Mass:
        w, h = self._upright(w, h)
        t = wall or self.config.wall_cm
        k = self.config.cone_factor if cone is None else cone
        cfg = self.config
        if cfg.wine_glass_rule == "paper":  # Eq. 21: a cup's shell, half a cup's capacity
            shell, inner = _hollow_cylinder(w, h, t, h - t, k)  # no handle
            fluid = self._fluid(inner, fill, cfg.wine_glass_capacity_fraction, cone=k)
            return _Mass(shell * rho + fluid * cfg.fluid_density, shell, fluid)
        # Stemware: an open bowl over the top `wine_glass_bowl_fraction` of the height, a solid
        # stem and a foot disc (0.75 of the bowl's radius); the capacity is the bowl's.
        bowl_h = cfg.wine_glass_bowl_fraction * h
        bowl_shell, inner = _hollow_cylinder(w, bowl_h, t, bowl_h - t, k)
        foot_r = 0.75 * w / 2.0
        foot = math.pi * foot_r**2 * cfg.wine_glass_foot_cm
        stem_h = np.maximum(h - bowl_h - cfg.wine_glass_foot_cm, 0.0)
        stem = math.pi * cfg.wine_glass_stem_radius_cm**2 * stem_h
        shell = bowl_shell + stem + foot
        fluid = self._fluid(inner, fill, cone=k)
        return _Mass(shell * rho + fluid * cfg.fluid_density, shell, fluid)

    def _bowl(
        self,
        w: float,
        h: float,
        rho: float,
        fill: float,
        wall: float | None = None,
        cone: float | None = None,
    ) -> _Mass:
        """Not in the paper. A spherical-cap shell of rim radius w/2 and depth d; seen from the
        side d = h, seen from above (h close to w) d = bowl_depth_fraction * w."""
        a = w / 2.0
        d = np.where(h < 0.6 * w, h, self.config.bowl_depth_fraction * w)
        t = wall or self.config.wall_cm
        area = math.pi * (a * a + d * d)  # outer surface of the cap
        shell = area * t
        d_in = np.maximum(d - t, 0.0)
        a_in = np.maximum(a - t, 0.0)
        inner = math.pi * d_in * (3 * a_in * a_in + d_in * d_in) / 6.0
        fluid = inner * fill * self.config.bowl_fill_fraction
        return _Mass(shell * rho + fluid * self.config.fluid_density, shell, fluid)

    # ------------------------------------------------------------------ public
    def grams_array(
        self,
        category: str,
        w: np.ndarray,
        h: np.ndarray,
        rho: np.ndarray,
        fill: np.ndarray,
        material: str,
    ) -> np.ndarray:
        """The shape rule of `category` on arrays of sizes (cm), densities and fill levels of one
        material (its wall and shape factor): the same formulas as `estimate`, every draw of a
        Monte Carlo at once."""
        rule = self._rules.get(category)
        if rule is None:
            raise WeightError(f"no weight rule for category '{category}'; known: {self.categories}")
        arrays = [np.asarray(x, float) for x in (w, h, rho, fill)]
        out = rule(*arrays, self.wall(category, material), self.shape_factor(category, material))
        return np.broadcast_to(np.asarray(out.grams, dtype=float), np.shape(w)).copy()

    def estimate(
        self, category: str, size: ObjectSize, material: str, fill_fraction: float | None = None
    ) -> WeightEstimate:
        """Weight of the target with bounds. Containers: `grams` at the expected fill level (or at
        `fill_fraction` when it is known, e.g. from annotations), `planning_g` at the planning fill
        level (full, as the paper assumes), lower bound empty at -k sigma size, upper bound full at
        +k sigma size."""
        cfg = self.config
        if fill_fraction is not None and not 0.0 <= fill_fraction <= 1.0:
            raise WeightError(f"fill_fraction must be in [0, 1], got {fill_fraction}")
        if category in cfg.category_average_g:
            g = cfg.category_average_g[category]
            lo, hi = cfg.category_range_g.get(category, (0.5 * g, 1.5 * g))
            return WeightEstimate(
                grams=g,
                lower_g=min(lo, g),
                upper_g=max(hi, g),
                rule=f"category average ({category})",
                assumptions=[f"{category}: weight hardly depends on size; category average used"],
            )
        rule = self._rules.get(category)
        if rule is None:
            raise WeightError(f"no weight rule for category '{category}'; known: {self.categories}")
        rho = self.density(material)
        t = self.wall(category, material)
        shape = self.shape_factor(category, material)
        w, h = size.width_cm, size.height_cm
        fill = cfg.fill_fraction if fill_fraction is None else float(fill_fraction)
        nominal = rule(w, h, rho, fill, t, shape)
        k = cfg.bounds_size_sigma
        lo_w, lo_h = (
            max(w - k * size.width_std_cm, 0.05 * w),
            max(h - k * size.height_std_cm, 0.05 * h),
        )
        hi_w, hi_h = w + k * size.width_std_cm, h + k * size.height_std_cm
        container = category in self.CONTAINERS
        corners = [(a, b) for a in (lo_w, w, hi_w) for b in (lo_h, h, hi_h)]
        lo_fill, hi_fill = (0.0, 1.0) if container else (fill, fill)
        lows = [float(rule(a, b, rho, lo_fill, t, shape).grams) for a, b in corners]
        highs = [float(rule(a, b, rho, hi_fill, t, shape).grams) for a, b in corners]
        grams = float(nominal.grams)
        planning = grams
        if container:
            planning = float(rule(w, h, rho, cfg.plan_fill_fraction, t, shape).grams)
        if not (grams > 0 and math.isfinite(grams)):
            raise WeightError(
                f"weight rule for '{category}' gave {grams} g from size {w:.2f} x {h:.2f} cm"
            )
        assumptions = []
        if container:
            known = "given" if fill_fraction is not None else "unknown"
            assumptions.append(
                f"fluid level {known}: weight estimated {fill:.0%} full, force planned "
                f"{cfg.plan_fill_fraction:.0%} full (fluid density {cfg.fluid_density} g/cm^3; bounds empty..full)"
            )
        if category == "cup" and w >= h:
            assumptions.append(
                f"cup wider than tall: handle taken as {cfg.cup_handle_fraction:.0%} of the width"
            )
        if category == "bowl":
            assumptions.append(
                "bowl: spherical-cap shell (no rule in the paper; docs/decisions.md)"
            )
        return WeightEstimate(
            grams=grams,
            lower_g=max(min(min(lows), grams, planning), 1e-3),
            upper_g=max(max(highs), grams, planning),
            rule=category,
            planning_g=planning,
            density_g_cm3=rho,
            shell_volume_cm3=None if nominal.shell_cm3 is None else float(nominal.shell_cm3),
            fluid_volume_cm3=None if nominal.fluid_cm3 is None else float(nominal.fluid_cm3),
            assumptions=assumptions,
        )
