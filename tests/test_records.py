"""Records: validation, JSON round trip, masks, schema export."""

import json
import math

import numpy as np
import pytest
from pydantic import ValidationError

from visgrasp.errors import ImuError
from visgrasp.records import (
    RECORD_TYPES,
    Detection,
    GraspPlan,
    GraspResult,
    GraspType,
    ImuReading,
    MaskRLE,
    WeightEstimate,
)


def test_mask_rle_round_trip_and_area():
    rng = np.random.default_rng(0)
    for shape in [(1, 1), (5, 7), (40, 30)]:
        m = rng.random(shape) > 0.6
        rle = MaskRLE.encode(m)
        assert np.array_equal(rle.decode(), m)
        assert rle.area() == int(m.sum())
        assert MaskRLE.from_json(rle.to_json()) == rle
    full = MaskRLE.encode(np.ones((3, 3), bool))
    assert full.counts[0] == 0 and full.area() == 9


def test_mask_rle_rejects_bad_counts():
    with pytest.raises(ValidationError, match="sum to"):
        MaskRLE(height=2, width=2, counts=[1, 1])


@pytest.mark.parametrize(
    "bad", [{"roll_deg": math.nan}, {"pitch_deg": math.inf}, {"accel_mps2": [0, math.nan, 9.8]}]
)
def test_imu_rejects_non_finite(bad):
    with pytest.raises(ImuError, match="not finite"):
        ImuReading(**bad)


def test_imu_ranges_and_quaternion():
    with pytest.raises(ImuError, match="outside"):
        ImuReading(roll_deg=400)
    with pytest.raises(ImuError, match="unit quaternion"):
        ImuReading(quaternion_wxyz=(2, 0, 0, 0))
    # 90 deg about x as a quaternion equals roll 90
    q = ImuReading(quaternion_wxyz=(math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0))
    assert np.allclose(
        q.rotation_world_from_glove(), ImuReading(roll_deg=90).rotation_world_from_glove()
    )
    r = ImuReading(roll_deg=10, pitch_deg=-20, yaw_deg=30).rotation_world_from_glove()
    assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)


def test_detection_box_order():
    with pytest.raises(ValidationError, match="x1 > x0"):
        Detection(category="cup", bbox_xyxy=(10, 10, 5, 20))
    assert Detection(category="cup", bbox_xyxy=(0, 0, 10, 20)).center == (5.0, 10.0)


def test_weight_bounds_order():
    with pytest.raises(ValidationError, match="lower <= grams <= upper"):
        WeightEstimate(grams=10, lower_g=20, upper_g=30, rule="x")


def _plan(**kw):
    base = dict(
        grasp_type=GraspType.TIP,
        finger_forces_n={"thumb": 1.0, "index": 1.0},
        thumb_torque_nmm=42.0,
        friction_coefficient=0.3,
        mass_g=10,
        material="metal",
        safety_factor=1.5,
        required_total_normal_n=2.0,
        force_cap_n=3.0,
        contact_fingers=["thumb", "index"],
    )
    base.update(kw)
    return GraspPlan(**base)


def test_grasp_plan_fills_fingers_and_rejects_over_cap_or_nan():
    p = _plan()
    assert set(p.finger_forces_n) == {"thumb", "index", "middle", "ring", "little"}
    with pytest.raises(ValidationError, match="exceeds the plan's cap"):
        _plan(finger_forces_n={"thumb": 5.0})
    with pytest.raises(ValidationError):
        _plan(finger_forces_n={"thumb": math.nan})
    with pytest.raises(ValidationError, match="unknown finger"):
        _plan(finger_forces_n={"pinky": 1.0})
    with pytest.raises(ValidationError):
        _plan(thumb_torque_nmm=-1.0)


def test_result_json_round_trip_and_contract_keys():
    r = GraspResult(image_size=(1280, 720), plan=_plan(), warnings=["w"], timings_ms={"total": 1.0})
    again = GraspResult.from_json(r.to_json())
    assert again == r
    data = json.loads(r.to_json())
    assert data["plan"]["finger_forces_n"]["thumb"] == 1.0 and data["plan"]["grasp_type"] == "tip"


@pytest.mark.parametrize("name", sorted(RECORD_TYPES))
def test_every_record_exports_a_json_schema(name):
    schema = RECORD_TYPES[name].model_json_schema()
    assert schema["type"] == "object" and "properties" in schema


def test_records_are_frozen():
    d = Detection(category="cup", bbox_xyxy=(0, 0, 1, 1))
    with pytest.raises(ValidationError):
        d.category = "bottle"
