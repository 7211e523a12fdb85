"""Planning under uncertainty: Monte Carlo over size, material, density, fill level and friction to
the mass and the required fingertip force; plan at a quantile, never past the crush quantile.

Where the required-force quantile lies above the crush-force quantile (the two distributions
overlap), the plan takes the force that maximises the predicted P(hold and no failure) and warns;
the slip controller closes the rest up to the crush quantile. docs/physics.md has the model.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..config import known_materials
from ..errors import WeightError
from ..records import GraspPlan, GraspType, ImuReading, MaterialEstimate, ObjectSize
from .force import ForcePlanner, support_direction_in_glove
from .weight import WeightModel

_MU_GRID = np.geomspace(0.05, 2.0, 14)
# Material unknown: the worst-case plan (capped at the most fragile material's failure quantile)
# is the safety policy and stands while it is at least as likely to hold as not; below that it
# protects nothing on balance, and the P(hold) optimum over the classifier's materials is planned.
WORST_CASE_STANDS_P = 0.5
# ... and the mixture's optimum replaces it only if that holds with at least this probability
MIXTURE_REPLACES_P = 0.0
# how the planning note of a plan that set the worst-case cap aside begins
CAP_SET_ASIDE_NOTE = "material unknown: the most fragile plausible material's cap"
_CURVE_CACHE_SIZE = 256


@dataclass(frozen=True)
class ForceSamples:
    """Monte Carlo draws: mass (g), material index, friction, and the largest contact force (N)
    each draw needs (no safety factor: the quantile is the margin)."""

    grams: np.ndarray
    material_idx: np.ndarray
    materials: tuple[str, ...]
    mu: np.ndarray
    required_n: np.ndarray


def _p_fail(fr, forces: np.ndarray) -> np.ndarray:
    """Fragility.p_fail on an array of forces (log-normal CDF)."""
    from scipy.special import ndtr

    f = np.asarray(forces, dtype=float)
    out = np.zeros(f.shape)
    pos = f > 0
    if fr.log_sigma == 0:
        out[pos] = (f[pos] >= fr.median_n).astype(float)
    else:
        out[pos] = ndtr(np.log(f[pos] / fr.median_n) / fr.log_sigma)
    return out


class UncertaintyPlanner:
    """ForcePlanner + WeightModel under uncertainty (`ForceConfig.planning = "quantile"`).

    >>> from visgrasp.records import ObjectSize, MaterialEstimate
    >>> up = UncertaintyPlanner()
    >>> p = up.plan("bottle", ObjectSize(width_cm=7, height_cm=20, width_std_cm=0.3, height_std_cm=0.5),
    ...             MaterialEstimate(label="plastic", probabilities={"plastic": 1.0}))
    >>> p.planning, p.force_quantile, 0.0 < p.p_hold <= 1.0
    ('quantile', 0.95, True)
    """

    def __init__(
        self, planner: ForcePlanner | None = None, weight_model: WeightModel | None = None
    ):
        self.planner = planner or ForcePlanner()
        self.weight_model = weight_model or WeightModel()
        # kept on the ForcePlanner: the pipeline makes one UncertaintyPlanner per frame
        self._curves: dict[tuple, tuple[np.ndarray, np.ndarray | None]] = self.planner.curve_cache

    # ------------------------------------------------------------------ force per unit load
    def unit_curve(
        self,
        gtype: GraspType,
        direction: np.ndarray | None,
        mu_range: tuple[float, float] | None = None,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Largest contact force per newton of load on the mu grid, along `direction` (None: the
        worst direction at the middle of the grid). Linear in the load (no minimum force). With
        `mu_range`, only the grid points bracketing it are solved (NaN: not solved yet; the rest
        are solved when asked for): interpolation inside the range needs no others."""
        key = (gtype, None if direction is None else tuple(np.round(direction, 6)))
        if key not in self._curves:
            d = direction
            if d is None:
                worst = self.planner.solve(gtype, 0.35, 1.0, None, min_force_n=0.0)
                if worst is None:  # some orientation cannot be held: every draw is infeasible
                    self._curves[key] = (np.full(_MU_GRID.size, np.inf), None)
                    return self._curves[key]
                d = worst.load_n / np.linalg.norm(worst.load_n)
            if len(self._curves) >= _CURVE_CACHE_SIZE:  # a moving hand: every frame a new direction
                self._curves.pop(next(iter(self._curves)))
            self._curves[key] = (np.full(_MU_GRID.size, np.nan), d)
        vals, d = self._curves[key]
        if d is None:
            return vals, d
        lo, hi = 0, _MU_GRID.size - 1
        if mu_range is not None:
            lo = max(int(np.searchsorted(_MU_GRID, mu_range[0], side="right")) - 1, 0)
            hi = min(int(np.searchsorted(_MU_GRID, mu_range[1], side="left")), _MU_GRID.size - 1)
        self._solve_grid(gtype, d, vals, range(lo, hi + 1))
        if not np.all(np.isfinite(vals[lo : hi + 1])):  # infeasible somewhere: the whole grid
            self._solve_grid(gtype, d, vals, range(_MU_GRID.size))
        return vals, d

    def _solve_grid(self, gtype: GraspType, d: np.ndarray, vals: np.ndarray, indices) -> None:
        for i in indices:
            if np.isnan(vals[i]):
                sol = self.planner.solve(gtype, float(_MU_GRID[i]), 1.0, d, min_force_n=0.0)
                vals[i] = np.inf if sol is None else float(sol.normal_n.max())

    def force_per_newton(
        self, gtype: GraspType, direction: np.ndarray | None, mu: np.ndarray
    ) -> np.ndarray:
        mu = np.clip(np.asarray(mu, dtype=float), _MU_GRID[0], _MU_GRID[-1])
        rng = (float(mu.min()), float(mu.max())) if mu.size else None
        vals, _ = self.unit_curve(gtype, direction, rng)
        finite = np.isfinite(vals)  # NaN (not solved) and inf (infeasible) both left out
        if not finite.any():
            return np.full_like(mu, np.inf)
        lv = np.interp(np.log(mu), np.log(_MU_GRID[finite]), np.log(vals[finite]))
        return np.exp(lv)

    # ------------------------------------------------------------------ sampling
    def _materials(self, material: MaterialEstimate) -> tuple[tuple[str, ...], np.ndarray]:
        known = known_materials(self.weight_model.config, self.planner.config)
        probs = {m: p for m, p in material.probabilities.items() if m in known and p > 0}
        if not probs:
            probs = {material.label: 1.0} if material.label in known else {m: 1.0 for m in known}
        names = tuple(sorted(probs))
        p = np.array([probs[m] for m in names], dtype=float)
        return names, p / p.sum()

    def sample_mass(
        self,
        category: str,
        size: ObjectSize,
        materials: tuple[str, ...],
        probs: np.ndarray,
        rng: np.random.Generator,
        n: int,
        fill_fraction: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Mass draws (g) and material indices from the size, material, density and fill spread."""
        wm, cfg = self.weight_model, self.planner.config
        idx = rng.choice(len(materials), size=n, p=probs)
        wcfg = wm.config
        if category in wcfg.category_average_g:
            g = wcfg.category_average_g[category]
            lo, hi = wcfg.category_range_g.get(category, (0.5 * g, 1.5 * g))
            sigma = max(math.log(hi / lo) / 4.0, 1e-3)  # the range as +-2 sigma
            return g * np.exp(sigma * rng.standard_normal(n)), idx
        rule = wm._rules.get(category)
        if rule is None:
            raise WeightError(f"no weight rule for category '{category}'; known: {wm.categories}")
        w = np.clip(
            size.width_cm + size.width_std_cm * rng.standard_normal(n), 0.3 * size.width_cm, None
        )
        h = np.clip(
            size.height_cm + size.height_std_cm * rng.standard_normal(n), 0.3 * size.height_cm, None
        )
        rho = np.array([wm.density(m) for m in materials])[idx]
        rho = rho * np.exp(cfg.density_log_sigma * rng.standard_normal(n))
        if category in wm.CONTAINERS:
            fill = np.full(n, fill_fraction) if fill_fraction is not None else self._fill(rng, n)
        else:
            fill = np.full(n, wcfg.fill_fraction)
        grams = np.empty(n)
        for i, m in enumerate(materials):  # one vectorised rule per material (its wall, its shape)
            sel = idx == i
            if sel.any():
                grams[sel] = wm.grams_array(category, w[sel], h[sel], rho[sel], fill[sel], m)
        return np.clip(grams, 1e-3, None), idx

    def _fill(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Draws of an unknown fill level: Beta(`fill_beta`), uniform at (1, 1)."""
        a, b = self.planner.config.fill_beta
        if a == 1.0 and b == 1.0:
            return rng.uniform(0.0, 1.0, n)
        return rng.beta(a, b, n)

    def required(
        self,
        gtype: GraspType,
        grams: np.ndarray,
        idx: np.ndarray,
        materials: tuple[str, ...],
        direction: np.ndarray | None,
        rng: np.random.Generator,
    ) -> ForceSamples:
        cfg, planner = self.planner.config, self.planner
        mu0 = np.array([planner.friction(m) for m in materials])[idx]
        mu = mu0 * np.exp(cfg.friction_log_sigma * rng.standard_normal(len(grams)))
        load = planner.load_magnitude_n(1.0) * grams  # N: M (g + a_lift), no safety factor
        f = load * self.force_per_newton(gtype, direction, mu)
        n_opp = len(planner.glove.opposed_fingers(gtype))
        f = np.maximum(f, cfg.min_contact_force_n * (n_opp if cfg.share_equally else 1))
        return ForceSamples(grams, idx, materials, mu, f)

    # ------------------------------------------------------------------ the plan
    def crush_quantile(
        self, category: str, materials: tuple[str, ...], probs: np.ndarray, q: float
    ) -> float:
        """Force at which a fraction q of the plausible objects (mixture over materials) fail."""
        frs = [self.planner.fragility(category, m) for m in materials]
        lo, hi = 1e-3, 1e4
        for _ in range(80):
            mid = math.sqrt(lo * hi)
            p = sum(w * fr.p_fail(mid) for w, fr in zip(probs, frs))
            lo, hi = (mid, hi) if p < q else (lo, mid)
        return math.sqrt(lo * hi)

    def plan(
        self,
        category: str,
        size: ObjectSize,
        material: MaterialEstimate,
        imu: ImuReading | None = None,
        *,
        fill_fraction: float | None = None,
    ) -> GraspPlan:
        """A plan at `force_quantile` from the perception records (Monte Carlo, fixed seed)."""
        cfg = self.planner.config
        rng = np.random.default_rng(cfg.mc_seed)
        materials, probs = self._materials(material)
        if material.source == "conservative" and not material.probabilities:
            # no ranking at all (no classifier, a grey frame): every known material is plausible,
            # as in the deterministic path (physics/conservative.py)
            materials = tuple(sorted(known_materials(self.weight_model.config, cfg)))
            probs = np.full(len(materials), 1.0 / len(materials))
        grams, idx = self.sample_mass(
            category, size, materials, probs, rng, cfg.mc_samples, fill_fraction
        )
        label = material.label if material.label in materials else materials[int(np.argmax(probs))]
        gtype = None
        if cfg.grasp_selection == "features":
            from .grasp_select import GraspFeatures

            feats = GraspFeatures.from_estimates(
                category,
                size.width_cm,
                size.height_cm,
                float(np.median(grams)),
                label,
                size.depth_cm,
            )
            gtype = self.planner.grasp_type(category, feats)
        if material.source != "conservative":
            return self.plan_from_samples(
                category, grams, idx, materials, probs, imu, label, rng, grasp_type=gtype
            )
        # Material unknown: plan for the worst plausible material on both sides, as the
        # deterministic path does: the force the most demanding one needs, the most fragile one's cap.
        plausible = [m for m, p in zip(materials, probs) if p >= 0.05] or list(materials)
        known = known_materials(self.weight_model.config, cfg)
        cap = min(
            self.crush_quantile(category, (m,), np.ones(1), cfg.crush_quantile) for m in known
        )
        plans = []
        for m in plausible:
            r = np.random.default_rng(cfg.mc_seed)
            g, i = self.sample_mass(
                category, size, (m,), np.ones(1), r, cfg.mc_samples, fill_fraction
            )
            plans.append(
                self.plan_from_samples(
                    category, g, i, (m,), np.ones(1), imu, m, r, cap_n=cap, grasp_type=gtype
                )
            )
        worst = max(plans, key=lambda p: (p.required_total_normal_n, p.material))
        # The worst-case plan presses at most the most fragile known material's cap (a cup: a
        # thin plastic cup's 2.2 N). For a heavy object that cap can hold none of the plausible
        # objects (a full ceramic mug needs ~15 N): a certain drop protects nothing. Both plans are
        # priced by the same P(hold) over the classifier's materials (each with its mass, friction
        # and failure force): the worst-case plan stands unless it holds with P < 0.5 and the
        # mixture's optimum holds more.
        return self._unless_mixture_holds_more(
            worst, category, grams, idx, materials, probs, imu, label, gtype
        )

    def _unless_mixture_holds_more(
        self,
        worst: GraspPlan,
        category: str,
        grams: np.ndarray,
        idx: np.ndarray,
        materials: tuple[str, ...],
        probs: np.ndarray,
        imu: ImuReading | None,
        label: str,
        gtype: GraspType | None,
    ) -> GraspPlan:
        """`worst` (the conservative plan), or, when that holds with P < WORST_CASE_STANDS_P,
        the plan maximising P(hold) over the material mixture if it holds more: both evaluated
        on the same mixture draws."""
        cfg = self.planner.config
        if len(materials) < 2:
            return worst
        rng = np.random.default_rng(cfg.mc_seed + 1)
        # the label is what the classifier was unsure of: the search is not bounded by its cap
        mixture, curve = self._plan_and_curve(
            category,
            grams,
            idx,
            materials,
            probs,
            imu,
            label,
            rng,
            grasp_type=gtype,
            overlap_search="hardware",
        )
        # the worst-case plan priced on the very draws the mixture's plan was made from
        at_worst = float(curve(np.array([max(worst.finger_forces_n.values())]))[0])
        if (
            at_worst >= WORST_CASE_STANDS_P
            or mixture.p_hold is None
            or not mixture.p_hold > at_worst
            or mixture.p_hold < MIXTURE_REPLACES_P
        ):
            return worst
        note = (
            f"{CAP_SET_ASIDE_NOTE} ({worst.force_cap_n:.2f} N) "
            f"holds P = {at_worst:.0%} over the classifier's materials; planned "
            f"{max(mixture.finger_forces_n.values()):.2f} N, P(hold) = {mixture.p_hold:.0%}"
        )
        if mixture.planning_note:
            note += f" ({mixture.planning_note})"
        return mixture.model_copy(update={"planning_note": note})

    def mixture_p_hold(
        self,
        category: str,
        grams: np.ndarray,
        idx: np.ndarray,
        materials: tuple[str, ...],
        imu: ImuReading | None,
        rng: np.random.Generator,
        force_n: float,
        grasp_type: GraspType | None = None,
    ) -> float:
        """Predicted P(hold and no failure) at the largest contact force `force_n` over the draws."""
        gtype = grasp_type or self.planner.grasp_type(category)
        direction = None if imu is None else support_direction_in_glove(imu)
        s = self.required(
            gtype, np.asarray(grams, float), np.asarray(idx), materials, direction, rng
        )
        return float(self._p_hold_curve(category, materials, s)(np.array([float(force_n)]))[0])

    def _p_hold_curve(self, category: str, materials: tuple[str, ...], s):
        """P(hold at F) over the draws ``s`` (`required`), for a whole array of forces F at once:
        the sum over materials m of P(m and F_req <= F) x (1 - P_fail,m(F)). Sorted required
        forces per material make the first factor a search."""
        frs = [self.planner.fragility(category, m) for m in materials]
        by_mat = [np.sort(s.required_n[s.material_idx == i]) for i in range(len(materials))]
        n_draws = s.required_n.size

        def p_hold_grid(forces: np.ndarray) -> np.ndarray:
            out = np.zeros(forces.shape)
            for fr, req in zip(frs, by_mat):
                if req.size:
                    held = np.searchsorted(req, forces, side="right") / n_draws
                    out += held * (1.0 - _p_fail(fr, forces))
            return out

        return p_hold_grid

    def plan_from_samples(
        self,
        category: str,
        grams: np.ndarray,
        idx: np.ndarray,
        materials: tuple[str, ...],
        probs: np.ndarray,
        imu: ImuReading | None,
        label: str,
        rng: np.random.Generator | None = None,
        cap_n: float | None = None,
        grasp_type: GraspType | None = None,
        overlap_search: str | None = None,
    ) -> GraspPlan:
        """The plan for Monte Carlo draws (`overlap_search`: the config's unless given)."""
        return self._plan_and_curve(
            category,
            grams,
            idx,
            materials,
            probs,
            imu,
            label,
            rng,
            cap_n=cap_n,
            grasp_type=grasp_type,
            overlap_search=overlap_search,
        )[0]

    def _plan_and_curve(
        self,
        category: str,
        grams: np.ndarray,
        idx: np.ndarray,
        materials: tuple[str, ...],
        probs: np.ndarray,
        imu: ImuReading | None,
        label: str,
        rng: np.random.Generator | None = None,
        cap_n: float | None = None,
        grasp_type: GraspType | None = None,
        overlap_search: str | None = None,
    ) -> tuple[GraspPlan, Callable[[np.ndarray], np.ndarray]]:
        """`plan_from_samples`'s plan and the P(hold at F) curve of its draws (`_p_hold_curve`),
        so that a caller can price another force on the same draws without drawing again."""
        planner, cfg = self.planner, self.planner.config
        search = overlap_search or cfg.overlap_search
        rng = rng or np.random.default_rng(cfg.mc_seed)
        gtype = grasp_type or planner.grasp_type(category)
        direction = None if imu is None else support_direction_in_glove(imu)
        s = self.required(
            gtype, np.asarray(grams, float), np.asarray(idx), materials, direction, rng
        )
        p_hold_grid = self._p_hold_curve(category, materials, s)
        cap_hw = planner.hardware_cap()
        extra = [cfg.material_cap_n[m] for m in materials if m in cfg.material_cap_n]
        if category in cfg.category_cap_n:
            extra.append(cfg.category_cap_n[category])
        crush_q = self.crush_quantile(category, materials, probs, cfg.crush_quantile)
        if cap_n is not None:
            extra.append(cap_n)
        cap = float(min([cap_hw, crush_q, *extra]))
        finite = s.required_n[np.isfinite(s.required_n)]
        if (
            finite.size == 0
        ):  # the geometry cannot hold it: the planner's infeasible result says why
            infeasible = planner.plan_from_load(
                gtype,
                category,
                label,
                planner.friction(label),
                planner.load_magnitude_n(float(np.median(grams))),
                direction,
                cap,
                mass_g=float(np.median(grams)),
                planning="quantile",
                force_quantile=cfg.force_quantile,
                crush_quantile_n=crush_q,
                p_hold=0.0,
            )
            return infeasible, p_hold_grid
        f_q = (
            float(np.quantile(s.required_n, cfg.force_quantile))
            if finite.size == s.required_n.size
            else math.inf
        )

        def p_hold(force: float) -> float:
            return float(p_hold_grid(np.array([force]))[0])

        overlap = not f_q <= cap
        if overlap and search != "mixture" and len(materials) > 1:
            # P(hold) already prices in every material's failure side: search up to the most
            # probable material's own crush quantile ("label") or the hardware ("hardware"), so
            # that a minority material's failure force (a cup read 7% thin plastic) does not cap
            # a plan that the likelier materials need far more than
            wider = cap_hw
            if search == "label":
                top = (materials[int(np.argmax(probs))],)
                wider = self.crush_quantile(category, top, np.ones(1), cfg.crush_quantile)
            cap = max(cap, float(min([cap_hw, wider, *extra])))
        if overlap:
            grid = np.linspace(min(float(finite.min()), cap) * 0.5, cap, 240)
            ph = p_hold_grid(grid)
            # no force up to the cap holds any draw (a heavy container under a fragile material's
            # cap): press at the cap, the best effort, rather than at the grid's first point
            force = float(grid[int(np.argmax(ph))]) if ph.max() > 0 else cap
        else:
            force = f_q
        quantiles = {
            f"q{int(round(q * 100)):02d}": float(np.quantile(s.required_n, q))
            for q in (0.05, 0.5, 0.95)
        }
        quantiles[f"q{cfg.force_quantile * 100:g}"] = (
            f_q if math.isfinite(f_q) else float(finite.max())
        )
        mu_label = planner.friction(label)
        median_load = planner.load_magnitude_n(float(np.median(grams)))
        plan = planner.plan_from_load(
            gtype,
            category,
            label,
            mu_label,
            median_load,
            direction,
            cap,
            mass_g=float(np.quantile(grams, cfg.force_quantile)),
            scale_to_n=force,
            required_max_n=f_q if math.isfinite(f_q) else float(finite.max()),
            planning="quantile",
            force_quantile=cfg.force_quantile,
            required_force_quantiles_n=quantiles,
            crush_quantile_n=crush_q,
            p_hold=min(1.0, max(0.0, p_hold(force))),
        )
        if overlap:
            plan = plan.model_copy(
                update={
                    "planning_note": (
                        f"required force ({cfg.force_quantile:.0%} quantile {f_q:.2f} N) and failure force "
                        f"({cfg.crush_quantile:.0%} quantile {crush_q:.2f} N) overlap: planned {force:.2f} N, "
                        f"the most likely to hold (P = {plan.p_hold:.0%}); slip control closes the rest"
                    ),
                }
            )
        return plan, p_hold_grid

    def warnings(self, plan: GraspPlan) -> list[str]:
        out = self.planner.plan_warnings(plan)
        if plan.planning_note:
            out.append(f"force plan: {plan.planning_note}")
        return out
