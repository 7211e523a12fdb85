"""Per-class score thresholds: one rule (DetectorConfig.threshold_for) for every detector
and wrapper."""

from __future__ import annotations

import numpy as np

from visgrasp.config import DetectorConfig
from visgrasp.detect.categories import CategoryMapper
from visgrasp.detect.detector import GivenBoxesDetector
from visgrasp.detect.multipass import MultiPassDetector
from visgrasp.records import Detection


def test_a_user_models_own_thresholds_come_first():
    cfg = DetectorConfig(
        score_threshold=0.75,
        class_thresholds={"bowl": 0.5, "cup": 0.6},
        user_model={"class_thresholds": {"bowl": 0.3}},
    )
    assert cfg.threshold_for("bowl") == 0.3 and cfg.threshold_for("cup") == 0.6
    assert cfg.threshold_for("fork") == 0.75
    assert cfg.lowest_threshold() == 0.3
    mapper = CategoryMapper(cfg, {0: "bowl", 1: "cup"})
    assert [mapper.threshold(c) for c in ("bowl", "cup", "fork")] == [0.3, 0.6, 0.75]


def test_the_wrapper_keeps_what_the_user_models_threshold_keeps():
    # a user model's bowl at 0.4 passes its own 0.3; the multi-pass wrapper applies the same rule
    dets = [
        Detection(category="bowl", bbox_xyxy=(0, 0, 10, 10), score=0.4),
        Detection(category="cup", bbox_xyxy=(20, 0, 30, 10), score=0.4),
    ]
    cfg = DetectorConfig(
        roi="off", tta_rotations_deg=[90], user_model={"class_thresholds": {"bowl": 0.3}}
    )
    out = MultiPassDetector(GivenBoxesDetector(dets), cfg).detect(np.zeros((50, 50, 3), np.uint8))
    assert [d.category for d in out] == ["bowl"]
