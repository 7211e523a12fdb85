"""The names every floor shares: fingers, grasp types, material classes, which categories are
containers. Ground floor, imports nothing of visgrasp: records, glove, physics and control read it.

The glove's own facts (which fingers touch in each grasp type, the thumb's lever, g) come from its
description file and live in `visgrasp.glove`, which builds on these names.
"""

from __future__ import annotations

from enum import Enum

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")
"""Fingertip names in the order of Eq. 22 of the paper."""

MATERIALS: tuple[str, ...] = ("ceramic", "glass", "metal", "plastic", "wood")
"""The paper's five material classes (the classifier may be configured with others)."""

CONTAINERS: tuple[str, ...] = ("bottle", "vase", "cup", "wine glass", "bowl")
"""Categories that are hollow vessels and may hold a fluid of unknown level: the weight model adds
the fluid (full for the plan, half full for the estimate) and the evaluation's "containers only"
figures count exactly these. A vase is one: it is a bottle-shaped shell that holds water, and
the weight model sizes it with the bottle's rule, fluid included."""


class GraspType(str, Enum):
    """Grasp types the glove can form: the paper's cylinder and tip grasps, and MagicHand's."""

    CYLINDER = "cylinder"  # power wrap: thumb against index..little (bottle, cup, glass)
    TIP = "tip"  # precision pinch: thumb against index (spoon, fork, knife)
    SPHERICAL = "spherical"  # power circular: thumb against four fingers (apple, ball)
    TRIPOD = "tripod"  # precision prismatic: thumb against index + middle (phone, bowl rim)
