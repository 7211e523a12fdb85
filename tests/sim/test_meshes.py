"""Procedural meshes and the object catalogue: volumes, outlines, Table 3 sizes, masses, OBJ export.

No renderer needed: these are pure geometry.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from visgrasp.errors import ConfigError
from visgrasp.eval.metrics import PAPER_TABLE3
from visgrasp.sim import meshes as mk
from visgrasp.sim.catalog import CATEGORY_MATERIALS, paper_instance, random_instance
from visgrasp.sim.render import base_rotation, main_axis_local, size_in_marker_plane


def test_solid_ball_volume():
    m = mk.ball(10.0, None, 1.0, "plastic")
    assert m.shell_volume_cm3 == pytest.approx(4 / 3 * math.pi * 125, rel=0.01)


def test_hollow_ball_is_difference_of_spheres():
    m = mk.ball(10.0, 0.5, 1.0, "plastic")
    assert m.shell_volume_cm3 == pytest.approx(4 / 3 * math.pi * (125 - 4.5**3), rel=0.02)


def test_lathe_cylinder_volume_and_extrude_volume():
    cyl = mk.lathe(np.array([[0, 0], [3, 0], [3, 10], [0, 10]]), segments=256)
    assert cyl.volume_cm3() == pytest.approx(math.pi * 9 * 10, rel=1e-3)
    out = mk.spoon_outline(16, 3.5, 1.2)
    plate = mk.extrude(out, 0.2)
    assert plate.volume_cm3() == pytest.approx(mk.polygon_area(out) * 0.2, rel=1e-9)


def test_extrude_refuses_an_outline_of_fewer_than_three_points():
    # ear clipping has no triangle to give: a clear ConfigError, not numpy's shape error later
    with pytest.raises(ConfigError, match="simple counter-clockwise polygon"):
        mk.extrude(np.array([[0.0, 0.0], [1.0, 0.0]]), 0.2)


def test_fork_outline_is_simple_and_sized():
    out = mk.fork_outline(18, 2.5, 1.0)
    assert np.ptp(out[:, 0]) == pytest.approx(18) and np.ptp(out[:, 1]) == pytest.approx(2.5)
    f = mk.flat_object("fork", out, 0.2, 7.85, "metal", "fork")
    assert 10 < f.mass_g < 60  # metal forks weigh tens of grams


def test_fill_level_adds_water():
    empty = mk.cup(8, 10, 0.3, 0.0, 2.4, "ceramic", handle=False)
    full = mk.cup(8, 10, 0.3, 1.0, 2.4, "ceramic", handle=False)
    half = mk.cup(8, 10, 0.3, 0.5, 2.4, "ceramic", handle=False)
    assert empty.fluid_volume_cm3 == 0.0
    assert (
        0.35 < half.fluid_volume_cm3 / full.fluid_volume_cm3 < 0.5
    )  # tapered: narrower at the bottom
    assert full.mass_g - empty.mass_g == pytest.approx(full.fluid_volume_cm3)
    # the cavity fits inside the outer shape
    assert full.fluid_volume_cm3 + full.shell_volume_cm3 < math.pi * 16 * 10


@pytest.mark.parametrize("row", [r[0] for r in PAPER_TABLE3])
def test_paper_objects_match_table3(row):
    inst = paper_instance(row, np.random.default_rng(0))
    R = base_rotation(inst.orientation)
    v = inst.model.mesh.vertices @ R.T
    w, h = size_in_marker_plane(v, R @ main_axis_local(inst))
    tw, th = next((r[1], r[2]) for r in PAPER_TABLE3 if r[0] == row)
    assert (w, h) == (pytest.approx(tw, rel=0.01), pytest.approx(th, rel=0.01))
    assert inst.model.mass_g > 0


@pytest.mark.parametrize("category", [*CATEGORY_MATERIALS, "apple"])
def test_random_instances(category):
    rng = np.random.default_rng(3)
    for _ in range(3):
        inst = random_instance(category, rng)
        assert inst.model.category == category
        assert inst.model.shell_volume_cm3 > 0 and inst.model.mass_g > 0


def test_known_masses():
    # a full 7 x 20 cm PET bottle holds about half a litre (the paper's water bottle: 512 g)
    b = mk.bottle(7, 20, 0.04, 1.0, 1.38, "plastic")
    assert 450 < b.mass_g < 650
    spoon = mk.flat_object("spoon", mk.spoon_outline(13, 4, 1.2), 0.15, 1.05, "plastic", "spoon")
    assert 2 < spoon.mass_g < 8  # the paper's plastic spoon: 3 g


def test_unknown_category_and_material():
    with pytest.raises(ConfigError):
        random_instance("teapot", np.random.default_rng(0))
    with pytest.raises(ConfigError):
        random_instance("wine glass", np.random.default_rng(0), material="wood")
    with pytest.raises(ConfigError):
        paper_instance("golden spoon", np.random.default_rng(0))


def test_obj_export(tmp_path):
    m = mk.cup(8, 10, 0.3, 0.5, 2.4, "ceramic").mesh
    p = m.write_obj(tmp_path / "cup.obj")
    lines = p.read_text().splitlines()
    assert sum(ln.startswith("v ") for ln in lines) == len(m.vertices)
    assert sum(ln.startswith("vt ") for ln in lines) == len(m.vertices)
    assert sum(ln.startswith("f ") for ln in lines) == len(m.faces)


def test_size_in_marker_plane_rotated_rectangle():
    rect = np.array([[-5, -1, 0], [5, -1, 0], [5, 1, 0], [-5, 1, 0]], float)
    a = math.radians(30)
    R = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    w, h = size_in_marker_plane(rect @ R.T, R @ [1, 0, 0])
    assert (w, h) == (pytest.approx(10), pytest.approx(2))
