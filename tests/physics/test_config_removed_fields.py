"""ForceConfig fields removed by issue 12 (gravity_mps2, thumb_lever_mm, grasp_axes): an old file
at the old defaults still loads with a DeprecationWarning; any other value is one ConfigError
line."""

from __future__ import annotations

import pytest

from visgrasp.config import ForceConfig, PipelineConfig
from visgrasp.errors import ConfigError

OLD_AXES = """
[force.grasp_axes]
cylinder = ["wrap", [0, 1, 0]]
tip = ["pinch", [0, 1, 0]]
tripod = ["pinch", [0, 1, 0]]
spherical = ["full", [0, 0, 1]]
"""


def test_old_defaults_load_with_a_deprecation_warning(tmp_path):
    p = tmp_path / "old.toml"
    p.write_text(
        "[force]\ngravity_mps2 = 9.81\nthumb_lever_mm = 42\nsafety_factor = 2.0\n" + OLD_AXES
    )
    with pytest.warns(DeprecationWarning) as rec:
        cfg = PipelineConfig.load(p)
    names = " ".join(str(w.message) for w in rec)
    assert "gravity_mps2" in names and "thumb_lever_mm" in names and "grasp_axes" in names
    assert "glove" in names  # says where the value lives now
    assert cfg.force.safety_factor == 2.0 and cfg.force == ForceConfig(safety_factor=2.0)


@pytest.mark.parametrize(
    "text, field",
    [
        ("gravity_mps2 = 9.7", "gravity_mps2"),
        ("thumb_lever_mm = 50.0", "thumb_lever_mm"),
        ("thumb_lever_mm = 'long'", "thumb_lever_mm"),
        ("grasp_axes = {cylinder = ['pinch', [1, 0, 0]]}", "grasp_axes"),
    ],
)
def test_other_values_are_refused_naming_the_field_and_its_replacement(tmp_path, text, field):
    p = tmp_path / "old.toml"
    p.write_text(f"[force]\n{text}\n")
    with pytest.raises(ConfigError) as ei:
        PipelineConfig.load(p)
    msg = str(ei.value)
    assert (
        "\n" not in msg and field in msg and "removed" in msg and "glove" in msg and str(p) in msg
    )


def test_direct_construction_refuses_a_changed_removed_field():
    with pytest.raises(ValueError, match="thumb_lever_mm"):
        ForceConfig(thumb_lever_mm=30.0)
    with pytest.warns(DeprecationWarning, match="gravity_mps2"):
        assert ForceConfig(gravity_mps2=9.81) == ForceConfig()
