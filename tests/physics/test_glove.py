"""Glove kinematics and vocabulary: one description read by records, physics and control."""

import numpy as np
import pytest

from visgrasp.control import controller, sim
from visgrasp.errors import ConfigError
from visgrasp.glove import CONTACT_FINGERS, THUMB_LEVER_MM, GloveModel, default_glove
from visgrasp.physics.force import ForcePlanner
from visgrasp.records import GraspType


def test_one_vocabulary():
    g = default_glove()
    assert sim.CONTACT_FINGERS is CONTACT_FINGERS and controller.CONTACT_FINGERS is CONTACT_FINGERS
    assert sim.THUMB_LEVER_MM == THUMB_LEVER_MM == g.thumb_lever_mm == 42.0
    assert controller.ControllerConfig().lever_mm == THUMB_LEVER_MM
    for gt in GraspType:
        assert (
            tuple(g.contact_frames(gt)) == CONTACT_FINGERS[gt] == ("thumb", *g.opposed_fingers(gt))
        )


def test_forward_kinematics_of_a_straight_and_a_curled_finger():
    g = default_glove()
    spec = g.fingers["index"]
    pos, r = g.fingertip_frame("index", (0.0, 0.0, 0.0))
    assert pos == pytest.approx(np.asarray(spec.base_mm) + [sum(spec.links_mm), 0, 0])
    assert r[:, 2] == pytest.approx([0, 0, -1])  # the pad faces the palm side
    pos, r = g.fingertip_frame("index", (90.0, 0.0, 0.0))
    assert pos == pytest.approx(np.asarray(spec.base_mm) + [0, 0, -sum(spec.links_mm)])
    assert r[:, 2] == pytest.approx([-1, 0, 0])  # curled: the pad faces the wrist
    assert np.allclose(r.T @ r, np.eye(3))


def test_default_postures_oppose_the_thumb():
    g = default_glove()
    for gt in (GraspType.CYLINDER, GraspType.TIP, GraspType.TRIPOD):
        n = {f: g.contact_normal(gt, f) for f in g.contact_fingers(gt)}
        for f in g.opposed_fingers(gt):
            assert n["thumb"] @ n[f] == pytest.approx(-1.0)


def test_coupled_motion_option():
    g = default_glove()
    c = g.model_copy(update={"coupled": True})
    for gt in GraspType:
        for f in c.contact_fingers(gt):
            q = c.joint_angles(gt, f)
            s = c.grasps[gt].drive_deg[f]
            assert q == pytest.approx(tuple(k * s for k in c.coupling_ratios))
    # the default drive angles give the same total flexion, hence the same pad normals
    assert c.contact_normal("cylinder", "index") == pytest.approx(
        g.contact_normal("cylinder", "index")
    )


def test_another_glove_from_a_file(tmp_path):
    from importlib.resources import files

    text = (files("visgrasp") / "data" / "glove.toml").read_text()
    f = tmp_path / "gripper.toml"
    f.write_text(text.replace("thumb_lever_mm = 42.0", "thumb_lever_mm = 30.0"))
    glove = GloveModel.load(f)
    planner = ForcePlanner(glove=glove)
    from visgrasp.records import WeightEstimate

    p = planner.plan("spoon", WeightEstimate(grams=30, lower_g=30, upper_g=30, rule="t"), "metal")
    assert p.thumb_torque_nmm == pytest.approx(30.0 * p.finger_forces_n["thumb"])
    f.write_text(text.replace("links_mm = [45.0, 25.0, 20.0]", "links_mm = [45.0, -25.0, 20.0]"))
    with pytest.raises(ConfigError, match="fingers.index"):
        GloveModel.load(f)
    f.write_text(
        text.replace('contact_fingers = ["thumb", "index"]', 'contact_fingers = ["thumb", "pinky"]')
    )
    with pytest.raises(ConfigError, match="grasps.tip"):
        GloveModel.load(f)
