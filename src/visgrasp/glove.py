"""The glove vocabulary every floor reads: fingers in contact per grasp type, the thumb's lever, g,
and a forward-kinematic model of the five distal links (joint angles -> fingertip frame and normal).

Ground floor: imports only `vocabulary` and `errors`. Parameters live in a TOML file
(`visgrasp/data/glove.toml` by default), so another glove or gripper is a different file.
"""

from __future__ import annotations

import math
import tomllib
from functools import lru_cache
from importlib.resources import files
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .errors import ConfigError, from_validation, read_toml
from .vocabulary import FINGERS, GraspType

_DEFAULT_FILE = "glove.toml"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class FingerSpec(_Strict):
    """One finger: base (MCP, or CMC for the thumb) in the glove frame, base orientation, links."""

    base_mm: tuple[float, float, float]
    base_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    links_mm: tuple[float, float, float] = Field(
        description="proximal, middle, distal link lengths"
    )

    @model_validator(mode="after")
    def _links(self) -> FingerSpec:
        if not all(v > 0 and math.isfinite(v) for v in self.links_mm):
            raise ValueError(f"links_mm must be positive, got {self.links_mm}")
        return self


class GraspPosture(_Strict):
    """Which fingers touch the object in a grasp type, and at which joint angles."""

    contact_fingers: tuple[str, ...]
    joints_deg: dict[str, tuple[float, float, float]] = Field(default_factory=dict)
    drive_deg: dict[str, float] = Field(default_factory=dict)  # used when the glove is coupled
    abduction_deg: dict[str, float] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _fingers(self) -> GraspPosture:
        unknown = (set(self.contact_fingers) | set(self.joints_deg) | set(self.drive_deg)) - set(
            FINGERS
        )
        if unknown:
            raise ValueError(f"unknown finger name(s) {sorted(unknown)}; expected {list(FINGERS)}")
        if "thumb" not in self.contact_fingers or len(self.contact_fingers) < 2:
            raise ValueError("contact_fingers must hold the thumb and at least one opposed finger")
        return self


class GloveModel(_Strict):
    """Kinematic and actuation parameters of a glove (docs/physics.md, "Glove kinematics").

    >>> g = default_glove()
    >>> g.contact_fingers("tip"), g.thumb_lever_mm
    (('thumb', 'index'), 42.0)
    >>> [round(float(v), 3) for v in g.contact_normal("tip", "index")]
    [-0.985, 0.0, 0.174]
    """

    name: str = "glove"
    gravity_mps2: float = Field(9.81, gt=0)
    thumb_lever_mm: float = Field(42.0, gt=0)
    coupled: bool = False
    coupling_ratios: tuple[float, float, float] = (0.9, 1.0, 0.6)
    fingers: dict[str, FingerSpec]
    grasps: dict[GraspType, GraspPosture]

    @model_validator(mode="after")
    def _complete(self) -> GloveModel:
        missing = set(FINGERS) - set(self.fingers)
        if missing:
            raise ValueError(f"fingers lacks {sorted(missing)}")
        lacking = set(GraspType) - set(self.grasps)
        if lacking:
            raise ValueError(f"grasps lacks {sorted(g.value for g in lacking)}")
        for gt, post in self.grasps.items():
            table = post.drive_deg if self.coupled else post.joints_deg
            absent = [f for f in post.contact_fingers if f not in table]
            if absent:
                key = "drive_deg" if self.coupled else "joints_deg"
                raise ValueError(f"grasps.{gt.value}.{key} lacks the contact finger(s) {absent}")
        return self

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, path: str | Path) -> GloveModel:
        """Read a glove description from TOML; errors name the file and the field."""
        return cls.from_dict(read_toml(path, "glove"), origin=str(Path(path)))

    @classmethod
    def from_dict(cls, data: dict, origin: str = "glove") -> GloveModel:
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise from_validation(exc, origin, ConfigError) from None

    # ------------------------------------------------------------------ vocabulary
    def contact_fingers(self, grasp_type: GraspType | str) -> tuple[str, ...]:
        """Fingertips touching the object in this grasp type, thumb first."""
        post = self.grasps[GraspType(grasp_type)]
        rest = tuple(f for f in post.contact_fingers if f != "thumb")
        return ("thumb", *rest)

    def opposed_fingers(self, grasp_type: GraspType | str) -> tuple[str, ...]:
        return self.contact_fingers(grasp_type)[1:]

    # ------------------------------------------------------------------ kinematics
    def joint_angles(self, grasp_type: GraspType | str, finger: str) -> tuple[float, float, float]:
        """(MCP, PIP, DIP) flexion in degrees of `finger` in the posture of `grasp_type`."""
        post = self.grasps[GraspType(grasp_type)]
        if self.coupled:
            s = post.drive_deg[finger]
            a, b, c = self.coupling_ratios
            return (a * s, b * s, c * s)
        return post.joints_deg[finger]

    def fingertip_frame(
        self, finger: str, joints_deg: tuple[float, float, float], abduction_deg: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics of one finger: (tip position in mm, rotation eR_i) in the glove frame.

        The columns of eR_i are the distal link's direction, the flexion axis, and the pad's
        normal (pointing out of the pad, into the object): Eq. 22 takes the contact force along it.
        """
        spec = self.fingers[finger]
        base = rotation_zyx(*spec.base_rpy_deg) @ rotation_zyx(0.0, 0.0, abduction_deg)
        pos = np.zeros(3)
        theta = 0.0
        for q, length in zip(joints_deg, spec.links_mm):
            theta += math.radians(q)
            pos += length * np.array([math.cos(theta), 0.0, -math.sin(theta)])
        link = np.array([math.cos(theta), 0.0, -math.sin(theta)])
        axis = np.array([0.0, 1.0, 0.0])
        normal = np.array([-math.sin(theta), 0.0, -math.cos(theta)])
        r_local = np.column_stack([link, axis, normal])
        return np.asarray(spec.base_mm, dtype=float) + base @ pos, base @ r_local

    def contact_frames(
        self, grasp_type: GraspType | str
    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Fingertip frames of every contact finger in the posture of `grasp_type`."""
        gt = GraspType(grasp_type)
        post = self.grasps[gt]
        return {
            f: self.fingertip_frame(f, self.joint_angles(gt, f), post.abduction_deg.get(f, 0.0))
            for f in self.contact_fingers(gt)
        }

    def contact_normal(self, grasp_type: GraspType | str, finger: str) -> np.ndarray:
        """Unit normal of `finger`'s pad in the glove frame (the direction it pushes the object)."""
        return self.contact_frames(grasp_type)[finger][1][:, 2]


def rotation_zyx(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """Rz(yaw) Ry(pitch) Rx(roll), the convention of ImuReading."""
    r, p, y = (math.radians(a) for a in (roll_deg, pitch_deg, yaw_deg))
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


@lru_cache(maxsize=1)
def default_glove() -> GloveModel:
    """The glove of the shipped `data/glove.toml` (the paper's glove, planar opposition model)."""
    text = (files("visgrasp") / "data" / _DEFAULT_FILE).read_text(encoding="utf-8")
    return GloveModel.from_dict(tomllib.loads(text), origin=f"visgrasp/data/{_DEFAULT_FILE}")


_G = default_glove()
G_MPS2: float = _G.gravity_mps2
THUMB_LEVER_MM: float = _G.thumb_lever_mm
CONTACT_FINGERS: dict[GraspType, tuple[str, ...]] = {gt: _G.contact_fingers(gt) for gt in GraspType}
"""Fingertips touching the object in each grasp type (thumb first; it opposes all the others)."""
