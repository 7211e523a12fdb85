"""Initial grasp forces from friction equilibrium (Eq. 22) and the glove's orientation, capped by
the object's fragility and the glove's limits.

Model (docs/decisions.md): the thumb opposes the contacting fingers, so its normal force equals
their sum; friction at every contact carries the part of the load the grasp geometry cannot
(`ForceConfig.grasp_axes`: along a wrap's axis, across a pinch's), `mu * (F_thumb + sum F_f) >=
SF * M (g + a_lift) * that fraction`; the rest presses on one side and is added there. Thumb torque = lever x thumb force
(42 mm per Table 5, which is why torque/index force is 42 mm for a tip grasp and 168 mm for a
four-finger cylinder grasp).
"""

from __future__ import annotations

import math

import numpy as np

from ..config import ForceConfig
from ..errors import PlanningError
from ..records import FINGERS, GraspPlan, GraspType, ImuReading, WeightEstimate

CONTACTS: dict[GraspType, tuple[str, ...]] = {
    GraspType.CYLINDER: ("index", "middle", "ring", "little"),
    GraspType.SPHERICAL: ("index", "middle", "ring", "little"),
    GraspType.TRIPOD: ("index", "middle"),
    GraspType.TIP: ("index",),
}
"""Fingers that oppose the thumb in each grasp type."""


class ForcePlanner:
    """Weight + material + orientation -> GraspPlan.

    >>> from visgrasp.records import WeightEstimate
    >>> p = ForcePlanner().plan("spoon", WeightEstimate(grams=48, lower_g=40, upper_g=60, rule="spoon"), "metal")
    >>> p.grasp_type.value, p.contact_fingers
    ('tip', ['thumb', 'index'])
    """

    def __init__(self, config: ForceConfig | None = None):
        self.config = config or ForceConfig()

    def grasp_type(self, category: str) -> GraspType:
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

    def force_cap(self, category: str, material: str) -> float:
        """Largest force any single contact may apply: fragility, thin-object and hardware caps."""
        cfg = self.config
        caps = [cfg.hardware_max_force_n, cfg.hardware_max_thumb_torque_nmm / cfg.thumb_lever_mm]
        if material in cfg.material_cap_n:
            caps.append(cfg.material_cap_n[material])
        if category in cfg.category_cap_n:
            caps.append(cfg.category_cap_n[category])
        return float(min(caps))

    def load_split(
        self, imu: ImuReading | None, load_n: float, grasp_type: GraspType
    ) -> tuple[float, float, np.ndarray | None]:
        """(friction, pressing, gravity-in-glove): the part of the load friction must carry and the
        signed part that presses along the opposition axis (> 0: onto the fingers' side)."""
        if imu is None:  # orientation unknown: the worst case, all the load carried by friction
            return load_n, 0.0, None
        r = imu.rotation_world_from_glove()
        g_glove = r.T @ np.array([0.0, 0.0, -1.0])
        mode, axis = self.config.grasp_axes[grasp_type]
        a = np.asarray(axis, dtype=float)
        a = a / np.linalg.norm(a)
        c = float(np.clip(g_glove @ a, -1.0, 1.0))
        along, across = load_n * abs(c), load_n * math.sqrt(max(0.0, 1.0 - c * c))
        if mode == "wrap":  # friction along the object's axis, the cage presses the fingers
            return along, across, g_glove
        if mode == "pinch":  # friction across the pinch axis, the rest presses one side
            return across, load_n * c, g_glove
        return load_n, 0.0, g_glove

    def plan(
        self,
        category: str,
        weight: WeightEstimate,
        material: str,
        imu: ImuReading | None = None,
        cap_n: float | None = None,
    ) -> GraspPlan:
        """Fingertip forces (N) and thumb torque (N*mm) for an initial grasp.

        ``cap_n`` lowers the per-contact cap further (never raises it), e.g. to the most fragile
        of several plausible materials when the material is unknown.
        """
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
        load = mass_g / 1000.0 * (cfg.gravity_mps2 + cfg.lift_acceleration_mps2)
        tangential, axial, g_glove = self.load_split(imu, load, gtype)
        fingers = CONTACTS[gtype]
        # Friction at all contacts: mu * (N_thumb + N_fingers) >= SF * tangential load, with the
        # lighter side at N_low and the side the load presses on at N_low + |axial|.
        n_low = cfg.safety_factor * tangential / (2.0 * mu)
        n_low = max(n_low, cfg.min_contact_force_n * len(fingers))
        n_thumb, n_fingers = n_low, n_low
        if axial > 0:  # the load presses on the fingers' side
            n_fingers += axial
        else:
            n_thumb += -axial
        per_finger = n_fingers / len(fingers)
        required_total = n_thumb + n_fingers
        forces = {f: 0.0 for f in FINGERS}
        forces["thumb"] = n_thumb
        for f in fingers:
            forces[f] = per_finger
        worst = max(forces.values())
        capped = worst > cap
        if capped:
            scale = cap / worst
            forces = {f: v * scale for f, v in forces.items()}
        torque = forces["thumb"] * cfg.thumb_lever_mm
        torque = min(torque, cfg.hardware_max_thumb_torque_nmm)
        return GraspPlan(
            grasp_type=gtype,
            finger_forces_n=forces,
            thumb_torque_nmm=torque,
            friction_coefficient=mu,
            mass_g=mass_g,
            material=material,
            safety_factor=cfg.safety_factor,
            required_total_normal_n=required_total,
            force_cap_n=cap,
            capped=capped,
            contact_fingers=["thumb", *fingers],
            gravity_in_glove=None if g_glove is None else tuple(float(x) for x in g_glove),
        )

    def plan_warnings(self, plan: GraspPlan) -> list[str]:
        if not plan.capped:
            return []
        planned = sum(plan.finger_forces_n.values())
        return [
            f"force capped at {plan.force_cap_n:.1f} N per contact (fragility/hardware limit): the plan "
            f"applies {planned:.2f} N of the {plan.required_total_normal_n:.2f} N total normal force "
            "that friction equilibrium asks for; the object may slip"
        ]
