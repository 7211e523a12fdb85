"""One glove vocabulary: every floor reads the same names and facts from the ground floor."""

from __future__ import annotations

import visgrasp.records as records
from visgrasp import vocabulary
from visgrasp.config import ForceConfig, PipelineConfig, WeightConfig, known_materials
from visgrasp.eval import runner
from visgrasp.glove import G_MPS2, THUMB_LEVER_MM, default_glove
from visgrasp.physics.weight import WeightModel


def test_records_speak_the_vocabulary():
    assert records.FINGERS is vocabulary.FINGERS
    assert records.MATERIALS is vocabulary.MATERIALS
    assert records.GraspType is vocabulary.GraspType


def test_one_list_of_containers_for_the_weight_model_and_the_evaluation():
    assert WeightModel.CONTAINERS is vocabulary.CONTAINERS is runner.CONTAINERS
    assert "vase" in vocabulary.CONTAINERS  # filled like a bottle by the weight model
    # every container has a weight rule that adds a fluid
    assert set(vocabulary.CONTAINERS) <= set(WeightModel().categories)


def test_known_materials_need_a_density_and_a_friction():
    assert known_materials(WeightConfig(), ForceConfig()) == tuple(ForceConfig().friction)
    wood_unknown = WeightConfig(densities={m: 1.0 for m in vocabulary.MATERIALS if m != "wood"})
    assert "wood" not in known_materials(wood_unknown, ForceConfig())
    assert PipelineConfig().known_materials() == known_materials(WeightConfig(), ForceConfig())


def test_the_glove_facts_come_from_the_glove_file():
    g = default_glove()
    assert (G_MPS2, THUMB_LEVER_MM) == (g.gravity_mps2, g.thumb_lever_mm)
    from visgrasp.control.types import GloveState

    state = GloveState(timestamp_s=0.0, efforts=(), joint_deg=(), fsr_n=())
    assert state.accel_mps2 == (0.0, 0.0, G_MPS2)
