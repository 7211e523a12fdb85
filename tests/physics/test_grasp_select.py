"""Grasp type from MagicHand's features, and the user's taught overrides file."""

import json

import pytest

from visgrasp.config import DEFAULT_GRASP_TYPES, ForceConfig
from visgrasp.errors import ConfigError, PlanningError
from visgrasp.physics.force import ForcePlanner
from visgrasp.physics.grasp_select import GraspFeatures, GraspOverrides, GraspSelector
from visgrasp.physics.uncertainty import UncertaintyPlanner
from visgrasp.records import GraspType, MaterialEstimate, ObjectSize

CASES = [
    # category, w, h, mass, material -> grasp of the paper's table
    ("bottle", 7.0, 20.0, 500, "plastic", GraspType.CYLINDER),
    ("wine glass", 8.0, 18.0, 190, "glass", GraspType.CYLINDER),
    ("cup", 8.0, 9.0, 300, "ceramic", GraspType.CYLINDER),
    ("spoon", 16.0, 3.5, 40, "metal", GraspType.TIP),
    ("fork", 18.0, 2.5, 4, "plastic", GraspType.TIP),
    ("apple", 8.0, 8.0, 180, "wood", GraspType.SPHERICAL),
    ("cell phone", 7.0, 15.0, 190, "plastic", GraspType.TRIPOD),
    ("bowl", 16.0, 7.0, 300, "ceramic", GraspType.TRIPOD),  # wider than the wrap: the rim
]


@pytest.mark.parametrize("cat,w,h,m,mat,expected", CASES)
def test_features_agree_with_the_category_table(cat, w, h, m, mat, expected):
    f = GraspFeatures.from_estimates(
        cat, w, h, m, mat, depth_cm=0.8 if cat == "cell phone" else None
    )
    gt, reason = GraspSelector().select(f)
    assert gt is expected and reason
    assert DEFAULT_GRASP_TYPES[cat] is expected


def test_features_decide_what_the_category_cannot():
    s = GraspSelector()
    assert (
        s.select(GraspFeatures(3, 3, 3, 10, "sphere", "rigid", "glass"))[0] is GraspType.TRIPOD
    )  # a marble
    assert (
        s.select(GraspFeatures(25, 2, 0.5, 600, "thin", "rigid", "metal"))[0] is GraspType.CYLINDER
    )  # a pan handle
    assert (
        s.select(GraspFeatures(12, 8, 5, 100, "box", "soft", "plastic"))[0] is GraspType.CYLINDER
    )  # soft box
    with pytest.raises(PlanningError, match="positive"):
        GraspFeatures(0, 1, 1, 1, "box", "rigid", "wood")


def test_features_drive_the_planner_when_configured():
    u = UncertaintyPlanner(ForcePlanner(ForceConfig(grasp_selection="features")))
    size = ObjectSize(width_cm=12, height_cm=11, width_std_cm=0.3, height_std_cm=0.3)
    p = u.plan("cup", size, MaterialEstimate(label="ceramic", probabilities={"ceramic": 1.0}))
    assert p.grasp_type is GraspType.TRIPOD  # an 11 cm wide pot of a "cup" is pinched at the rim
    assert (
        UncertaintyPlanner().plan("cup", size, MaterialEstimate(label="ceramic")).grasp_type
        is GraspType.CYLINDER
    )


def test_taught_override_persists_and_wins(tmp_path):
    f = tmp_path / "taught" / "grasps.json"
    GraspOverrides.load(f).teach("bottle", "tripod")
    assert json.loads(f.read_text()) == {"bottle": "tripod"}
    planner = ForcePlanner(ForceConfig(grasp_overrides_file=f, grasp_selection="features"))
    assert planner.grasp_type("bottle") is GraspType.TRIPOD
    assert planner.grasp_type("cup") is GraspType.CYLINDER
    o = GraspOverrides.load(f)
    o.forget("bottle")
    assert GraspOverrides.load(f).table == {}


def test_bad_overrides_file(tmp_path):
    f = tmp_path / "g.json"
    f.write_text('{"cup": "lasso"}')
    with pytest.raises(ConfigError, match="'cup': unknown grasp type 'lasso'"):
        GraspOverrides.load(f)
    f.write_text("[1, 2]")
    with pytest.raises(ConfigError, match="must hold an object"):
        GraspOverrides.load(f)
    with pytest.raises(ConfigError, match="unknown grasp type"):
        GraspOverrides(f).teach("cup", "lasso")
