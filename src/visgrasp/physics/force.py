"""Initial grasp forces from Eq. 22 in full: the object's weight and lift acceleration in the glove
frame from the IMU, friction cones at the glove's fingertip contacts, minimal normal forces by LP.

Model (docs/physics.md): each contact i pushes along its pad normal n_i (the glove's forward
kinematics, visgrasp.glove) with normal force F_i and friction inside the cone |f_t| <= mu F_i,
approximated by an inscribed polyhedral cone (conservative; one edge along the load so that the
paper's closed forms are exact). The contacts together must supply SF * M (g + a_lift) against
gravity, expressed in the glove frame by the IMU's rotation wR_e. HiGHS minimises the sum of the
normal forces; the opposed fingers press equally (one target per grasp) unless configured otherwise.
With the load tangential to every pad (upright cylinder, tip grasp) this is `sum mu F_i = SF M g`.
Thumb torque = the glove's thumb lever x thumb force (42 mm: Table 5's 42 / 168 mm ratios).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from ..config import ForceConfig
from ..errors import PlanningError
from ..fragility import Fragility, FragilityTable, default_fragility
from ..glove import GloveModel, default_glove
from ..records import FINGERS, GraspPlan, GraspType, ImuReading, WeightEstimate

_MAX_SOLVE_N = 1.0e4  # an LP bound only: "any force at all" for the geometry test


def _cube_directions() -> list[np.ndarray]:
    dirs = []
    for v in itertools.product((-1.0, 0.0, 1.0), repeat=3):
        if any(v):
            a = np.asarray(v)
            dirs.append(a / np.linalg.norm(a))
    return dirs


_CUBE = _cube_directions()


@dataclass(frozen=True)
class ContactSolution:
    """Normal forces (N) per contact finger and the full contact force vectors (glove frame)."""

    fingers: tuple[str, ...]
    normal_n: np.ndarray
    force_vectors: np.ndarray  # (k, 3): normal + friction at each contact
    normals: np.ndarray  # (k, 3) unit pad normals
    load_n: np.ndarray  # (3,) the force the contacts supply, glove frame

    @property
    def total_n(self) -> float:
        return float(self.normal_n.sum())


def solve_contact_forces(
    normals: np.ndarray,
    load_n: np.ndarray,
    mu: float,
    *,
    edges: int = 8,
    equal_groups: list[list[int]] | None = None,
    min_force_n: float = 0.0,
    max_force_n: float | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Minimal normal forces F_i >= 0 with sum_i (F_i n_i + f_i) = load_n, |f_i| inside the
    inscribed polyhedral cone of `edges` generators. Returns (F, contact force vectors), or None
    when no solution exists within [min_force_n, max_force_n]. Opposed pads (the thumb against
    fingers whose normals are its opposite, pressing equally) have the LP's optimum in closed
    form."""
    n = np.asarray(normals, dtype=float)
    k = n.shape[0]
    load = np.asarray(load_n, dtype=float)
    closed = _opposed_closed_form(n, load, mu, equal_groups, min_force_n, max_force_n)
    if closed is not _NOT_OPPOSED:
        return closed
    from scipy.optimize import linprog

    gens = np.empty((k, edges, 3))
    for i in range(k):
        ni = n[i] / np.linalg.norm(n[i])
        t = load - (load @ ni) * ni  # first edge along the tangential load: exact closed forms
        if np.linalg.norm(t) < 1e-9 * max(1.0, np.linalg.norm(load)):
            t = np.cross(ni, [1.0, 0.0, 0.0])
            if np.linalg.norm(t) < 1e-6:
                t = np.cross(ni, [0.0, 1.0, 0.0])
        t1 = t / np.linalg.norm(t)
        t2 = np.cross(ni, t1)
        for j in range(edges):
            phi = 2.0 * math.pi * j / edges
            gens[i, j] = ni + mu * (math.cos(phi) * t1 + math.sin(phi) * t2)
    nv = k * edges
    a_eq = [gens[:, :, d].reshape(nv) for d in range(3)]
    b_eq = list(load)
    for group in equal_groups or []:
        for other in group[1:]:
            row = np.zeros(nv)
            row[group[0] * edges : (group[0] + 1) * edges] = 1.0
            row[other * edges : (other + 1) * edges] = -1.0
            a_eq.append(row)
            b_eq.append(0.0)
    a_ub, b_ub = [], []
    for i in range(k):
        row = np.zeros(nv)
        row[i * edges : (i + 1) * edges] = 1.0
        if min_force_n > 0:
            a_ub.append(-row)
            b_ub.append(-min_force_n)
        if max_force_n is not None:
            a_ub.append(row)
            b_ub.append(max_force_n)
    res = linprog(
        np.ones(nv),
        A_ub=np.array(a_ub) if a_ub else None,
        b_ub=np.array(b_ub) if b_ub else None,
        A_eq=np.array(a_eq),
        b_eq=np.array(b_eq),
        bounds=(0, None),
        method="highs",
    )
    if res.status != 0:
        return None
    lam = np.clip(res.x.reshape(k, edges), 0.0, None)
    forces = lam.sum(axis=1)
    vectors = np.einsum("ij,ijd->id", lam, gens)
    return forces, vectors


_NOT_OPPOSED = object()


def _opposed_closed_form(
    n: np.ndarray,
    load: np.ndarray,
    mu: float,
    equal_groups: list[list[int]] | None,
    min_force_n: float,
    max_force_n: float | None,
):
    """The LP's optimum when pad 0 (the thumb) faces k pads of exactly opposite normal that press
    equally (k = 1, or one equal group of them all): the normal forces then only differ along n_0,
    F_0 - k F_f = load . n_0, and friction carries the tangential load, |load_t| <= mu (F_0 + k F_f)
    (exact: every cone has an edge along load_t). The least sum S = F_0 + k F_f is
    max(|load_t| / mu, 2 F_min - d, 2 k F_min + d) with d = load . n_0; F_0 = (S + d) / 2,
    F_f = (S - d) / 2k. Returns _NOT_OPPOSED when the geometry is not this one (then: the LP)."""
    k = n.shape[0] - 1
    if k < 1 or not (k == 1 or equal_groups == [list(range(1, k + 1))]):
        return _NOT_OPPOSED
    unit = n / np.linalg.norm(n, axis=1, keepdims=True)
    n0 = unit[0]
    if not np.all(unit[1:] @ n0 < -1.0 + 1e-9):
        return _NOT_OPPOSED
    d = float(load @ n0)
    tang = load - d * n0
    t_mag = float(np.linalg.norm(tang))
    fmin = max(0.0, float(min_force_n))
    total = max(t_mag / mu, 2.0 * fmin - d, 2.0 * k * fmin + d, 0.0)
    f0, ff = (total + d) / 2.0, (total - d) / (2.0 * k)
    f0, ff = max(f0, 0.0), max(ff, 0.0)  # rounding only: both are >= F_min by construction
    if max_force_n is not None and max(f0, ff) > max_force_n * (1.0 + 1e-9):
        return None
    forces = np.array([f0] + [ff] * k)
    # each pad takes its share of the friction: |f_i| = F_i |load_t| / S <= mu F_i
    share = tang / total if total > 0 else np.zeros(3)
    vectors = forces[:, None] * (unit + share[None, :])
    return forces, vectors


def support_direction_in_glove(imu: ImuReading) -> np.ndarray:
    """Unit vector of world 'up' in the glove frame: the contacts hold the object up against g."""
    r = imu.rotation_world_from_glove()
    return r.T @ np.array([0.0, 0.0, 1.0])


class ForcePlanner:
    """Weight + material + orientation -> GraspPlan by Eq. 22 (LP over friction cones).

    >>> from visgrasp.records import WeightEstimate
    >>> p = ForcePlanner().plan("spoon", WeightEstimate(grams=48, lower_g=40, upper_g=60, rule="spoon"), "metal")
    >>> p.grasp_type.value, p.contact_fingers
    ('tip', ['thumb', 'index'])
    """

    def __init__(
        self,
        config: ForceConfig | None = None,
        glove: GloveModel | None = None,
        fragility: FragilityTable | None = None,
    ):
        self.config = config or ForceConfig()
        cfg = self.config
        self.glove = glove or (
            GloveModel.load(cfg.glove_file) if cfg.glove_file else default_glove()
        )
        self.fragility_table = fragility or (
            FragilityTable.load(cfg.fragility_file) if cfg.fragility_file else default_fragility()
        )
        self.overrides: dict[str, GraspType] = {}
        if cfg.grasp_overrides_file is not None:
            from .grasp_select import GraspOverrides

            self.overrides = GraspOverrides.load(cfg.grasp_overrides_file).table
        self._normals: dict[GraspType, np.ndarray] = {}
        self._worst: dict[tuple, np.ndarray | None] = {}
        # physics.uncertainty's force-per-newton curves: (grasp, load direction) -> its mu grid
        self.curve_cache: dict[tuple, tuple[np.ndarray, np.ndarray | None]] = {}

    # ------------------------------------------------------------------ lookups
    def grasp_type(self, category: str, features=None) -> GraspType:
        """The user's taught override, else (grasp_selection = "features" and features given)
        the feature rules, else the category table."""
        if category in self.overrides:
            return self.overrides[category]
        if features is not None and self.config.grasp_selection == "features":
            from .grasp_select import GraspSelector

            return GraspSelector().select(features)[0]
        try:
            return self.config.grasp_types[category]
        except KeyError:
            raise PlanningError(
                f"no grasp type for category '{category}'; known: {sorted(self.config.grasp_types)}"
            ) from None

    def friction(self, material: str) -> float:
        try:
            return self.config.friction[material]
        except KeyError:
            raise PlanningError(
                f"no friction coefficient for material '{material}'; known: {sorted(self.config.friction)}"
            ) from None

    def fragility(self, category: str, material: str) -> Fragility:
        return self.fragility_table.lookup(material, category)

    def hardware_cap(self) -> float:
        cfg = self.config
        return float(
            min(
                cfg.hardware_max_force_n,
                cfg.hardware_max_thumb_torque_nmm / self.glove.thumb_lever_mm,
            )
        )

    def force_cap(self, category: str, material: str) -> float:
        """Largest force any single contact may apply: the crush quantile of the fragility table,
        any extra configured cap, and the hardware (fingertip force, thumb torque / lever)."""
        cfg = self.config
        caps = [
            self.hardware_cap(),
            self.fragility(category, material).quantile(cfg.crush_quantile),
        ]
        if material in cfg.material_cap_n:
            caps.append(cfg.material_cap_n[material])
        if category in cfg.category_cap_n:
            caps.append(cfg.category_cap_n[category])
        return float(min(caps))

    def normals(self, gtype: GraspType) -> np.ndarray:
        if gtype not in self._normals:
            frames = self.glove.contact_frames(gtype)
            self._normals[gtype] = np.array(
                [frames[f][1][:, 2] for f in self.glove.contact_fingers(gtype)]
            )
        return self._normals[gtype]

    # ------------------------------------------------------------------ Eq. 22
    def solve(
        self,
        gtype: GraspType,
        mu: float,
        load_mag_n: float,
        direction: np.ndarray | None,
        *,
        min_force_n: float | None = None,
        max_force_n: float | None = None,
    ) -> ContactSolution | None:
        """Minimal contact forces holding `load_mag_n` along `direction` (glove frame; None: the
        worst direction over a set of candidates). None when no solution exists."""
        cfg = self.config
        fingers = self.glove.contact_fingers(gtype)
        nrm = self.normals(gtype)
        groups = [list(range(1, len(fingers)))] if cfg.share_equally and len(fingers) > 2 else None
        fmin = cfg.min_contact_force_n if min_force_n is None else min_force_n
        if direction is not None:
            dirs = [np.asarray(direction, dtype=float) / np.linalg.norm(direction)]
        else:
            key = (gtype, round(float(mu), 9))
            if key not in self._worst:
                self._worst[key] = self._worst_direction(gtype, mu, nrm, groups)
            if self._worst[key] is None:
                return None
            dirs = [self._worst[key]]
        best: ContactSolution | None = None
        for d in dirs:
            load = load_mag_n * d
            sol = solve_contact_forces(
                nrm,
                load,
                mu,
                edges=cfg.friction_cone_edges,
                equal_groups=groups,
                min_force_n=fmin,
                max_force_n=max_force_n,
            )
            if sol is None:  # some orientation it cannot hold: so not the worst case either
                return None
            cs = ContactSolution(fingers, sol[0], sol[1], nrm, load)
            if best is None or cs.total_n > best.total_n + 1e-12:
                best = cs
        return best

    def _worst_direction(
        self, gtype: GraspType, mu: float, nrm: np.ndarray, groups
    ) -> np.ndarray | None:
        """The load direction needing the most total normal force, over the 26 directions of a
        cube and four tangential to the thumb's pad; None if some direction cannot be held. Found
        without the minimum contact force (the LP is then linear in the load, so the direction
        does not depend on the mass) and cached per (grasp, mu)."""
        dirs = list(_CUBE)
        for v in nrm[:1]:  # directions tangential to the thumb's pad: the friction-only worst case
            t1 = np.cross(v, [0.0, 1.0, 0.0])
            t1 = t1 / np.linalg.norm(t1) if np.linalg.norm(t1) > 1e-6 else np.array([1.0, 0.0, 0.0])
            dirs += [t1, -t1, np.cross(v, t1), -np.cross(v, t1)]
        best, best_total = None, -1.0
        for d in dirs:
            sol = solve_contact_forces(
                nrm, d, mu, edges=self.config.friction_cone_edges, equal_groups=groups
            )
            if sol is None:  # some orientation it cannot hold: so not the worst case either
                return None
            if sol[0].sum() > best_total + 1e-12:
                best, best_total = d, float(sol[0].sum())
        return best

    def load_magnitude_n(self, mass_g: float, safety_factor: float = 1.0) -> float:
        return (
            safety_factor
            * mass_g
            / 1000.0
            * (self.glove.gravity_mps2 + self.config.lift_acceleration_mps2)
        )

    def plan(
        self,
        category: str,
        weight: WeightEstimate,
        material: str,
        imu: ImuReading | None = None,
        cap_n: float | None = None,
    ) -> GraspPlan:
        """Fingertip forces (N) and thumb torque (N*mm) for an initial grasp, with the safety
        factor on the planning mass (`planning = "safety-factor"`; physics.uncertainty plans at a
        quantile instead). ``cap_n`` lowers the per-contact cap further (never raises it)."""
        cfg = self.config
        gtype = self.grasp_type(category)
        mu = self.friction(material)
        cap = self.force_cap(category, material)
        if cap_n is not None:
            if not (cap_n > 0 and math.isfinite(cap_n)):
                raise PlanningError(f"force cap must be a positive finite number, got {cap_n}")
            cap = min(cap, float(cap_n))
        mass_g = weight.plan_g
        if not (mass_g > 0 and math.isfinite(mass_g)):
            raise PlanningError(f"mass must be a positive finite number, got {mass_g}")
        load = self.load_magnitude_n(mass_g, cfg.safety_factor)
        direction = None if imu is None else support_direction_in_glove(imu)
        return self.plan_from_load(
            gtype,
            category,
            material,
            mu,
            load,
            direction,
            cap,
            mass_g=mass_g,
            safety_factor=cfg.safety_factor,
        )

    def plan_from_load(
        self,
        gtype: GraspType,
        category: str,
        material: str,
        mu: float,
        load_n: float,
        direction: np.ndarray | None,
        cap: float,
        *,
        mass_g: float,
        safety_factor: float = 1.0,
        scale_to_n: float | None = None,
        required_max_n: float | None = None,
        **extra,
    ) -> GraspPlan:
        """A GraspPlan from the LP at `load_n`; forces scaled so the largest is `scale_to_n` if
        given; capped at `cap` per contact, infeasibility reported with the reason."""
        sol = self.solve(gtype, mu, load_n, direction)
        feasible, reason = True, None
        if sol is None:
            # no force at all holds it at this orientation: press at the cap and say so
            fingers = self.glove.contact_fingers(gtype)
            forces = np.full(len(fingers), cap)
            forces[1:] = cap / max(1, len(fingers) - 1)
            feasible = False
            reason = (
                f"the {gtype.value} grasp cannot hold the object at this orientation "
                f"(mu = {mu:.2f}): no contact forces balance the load"
            )
            required_total = float("inf")
            sol_fingers = fingers
        else:
            forces = sol.normal_n.copy()
            required_total = sol.total_n
            sol_fingers = sol.fingers
            if required_max_n is not None and forces.max() > 0:  # what the object needs, uncapped
                required_total = float(forces.sum() * required_max_n / forces.max())
            if scale_to_n is not None and forces.max() > 0:
                forces = forces * (scale_to_n / forces.max())
        worst = float(forces.max())
        capped = worst > cap + 1e-12
        if capped:
            forces = forces * (cap / worst)
            if sol is not None and scale_to_n is None:
                feasible = False
                reason = (
                    f"the grasp needs {worst:.2f} N at one contact, past the cap of {cap:.2f} N "
                    f"(fragility / hardware)"
                )
        out = {f: 0.0 for f in FINGERS}
        for f, v in zip(sol_fingers, forces):
            out[f] = float(v)
        torque = min(
            out["thumb"] * self.glove.thumb_lever_mm, self.config.hardware_max_thumb_torque_nmm
        )
        g_glove = None if direction is None else tuple(float(-x) for x in direction)
        return GraspPlan(
            grasp_type=gtype,
            finger_forces_n=out,
            thumb_torque_nmm=torque,
            friction_coefficient=mu,
            mass_g=mass_g,
            material=material,
            safety_factor=max(1.0, safety_factor),
            required_total_normal_n=required_total if math.isfinite(required_total) else 0.0,
            force_cap_n=cap,
            capped=capped,
            contact_fingers=list(sol_fingers),
            gravity_in_glove=g_glove,
            feasible=feasible,
            infeasible_reason=reason,
            **extra,
        )

    def plan_warnings(self, plan: GraspPlan) -> list[str]:
        out = []
        if not plan.feasible and plan.infeasible_reason:
            out.append(
                f"infeasible grasp: {plan.infeasible_reason}; the plan presses at the cap and the slip "
                "controller must close the rest"
            )
        elif plan.capped:
            planned = sum(plan.finger_forces_n.values())
            out.append(
                f"force capped at {plan.force_cap_n:.1f} N per contact (fragility/hardware limit): the plan "
                f"applies {planned:.2f} N of the {plan.required_total_normal_n:.2f} N total normal force "
                "that friction equilibrium asks for; the object may slip"
            )
        return out
