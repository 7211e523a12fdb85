"""Planning under uncertainty: quantile vs median, the crush quantile as a ceiling, overlap, the
fragility table shared with the mock glove."""

import numpy as np
import pytest

from visgrasp.config import ForceConfig
from visgrasp.control.sim import OBJECTS
from visgrasp.errors import ConfigError
from visgrasp.fragility import FragilityTable, default_fragility
from visgrasp.physics.force import ForcePlanner
from visgrasp.physics.uncertainty import UncertaintyPlanner
from visgrasp.records import ImuReading, MaterialEstimate, ObjectSize

BOTTLE = ObjectSize(width_cm=7.0, height_cm=20.0, width_std_cm=0.3, height_std_cm=0.6)
CUP = ObjectSize(width_cm=7.0, height_cm=9.0, width_std_cm=0.3, height_std_cm=0.3)


def up(**kw):
    return UncertaintyPlanner(ForcePlanner(ForceConfig(**kw)))


def mat(label, p=1.0):
    return MaterialEstimate(label=label, probabilities={label: p})


def test_quantile_plan_exceeds_median_plan_and_stays_under_the_crush_quantile():
    hi = up(force_quantile=0.95).plan("cup", CUP, mat("ceramic"), ImuReading(roll_deg=-90))
    med = up(force_quantile=0.51).plan("cup", CUP, mat("ceramic"), ImuReading(roll_deg=-90))
    assert max(hi.finger_forces_n.values()) > max(med.finger_forces_n.values())
    for p in (hi, med):
        assert max(p.finger_forces_n.values()) <= p.crush_quantile_n + 1e-9
        assert p.planning == "quantile" and 0 < p.p_hold <= 1
    assert (
        hi.required_force_quantiles_n["q05"]
        < hi.required_force_quantiles_n["q50"]
        < hi.required_force_quantiles_n["q95"]
    )
    # the planned force is the required force's quantile when nothing overlaps
    assert max(hi.finger_forces_n.values()) == pytest.approx(
        hi.required_force_quantiles_n["q95"], rel=1e-6
    )
    assert hi.p_hold == pytest.approx(0.95, abs=0.02)


def test_overlap_maximises_p_hold_and_warns():
    u = up()
    plan = u.plan(
        "cup", CUP, mat("plastic")
    )  # a thin plastic cup of water: needs about what crushes it
    fq = plan.required_force_quantiles_n["q95"]
    assert fq > plan.crush_quantile_n
    assert max(plan.finger_forces_n.values()) <= plan.crush_quantile_n + 1e-9
    assert any("overlap" in w for w in u.warnings(plan)) and "overlap" in plan.planning_note
    assert plan.feasible and plan.p_hold < 0.95


def test_fill_given_narrows_the_distribution():
    u = up()
    free = u.plan("bottle", BOTTLE, mat("glass"), ImuReading(roll_deg=-90))
    half = u.plan("bottle", BOTTLE, mat("glass"), ImuReading(roll_deg=-90), fill_fraction=0.5)
    spread = lambda p: p.required_force_quantiles_n["q95"] - p.required_force_quantiles_n["q05"]  # noqa: E731
    assert spread(half) < spread(free)


def test_fixed_seed_is_reproducible():
    a = up().plan("bottle", BOTTLE, mat("plastic"))
    b = up().plan("bottle", BOTTLE, mat("plastic"))
    assert a == b


def test_mock_glove_failure_forces_are_the_fragility_table():
    table = default_fragility()
    for obj in OBJECTS.values():
        fr = table.lookup(obj.material, obj.category)
        assert obj.crush_force_n == fr.median_n and obj.failure_mode == fr.mode


def test_fragility_file_errors_name_the_field(tmp_path):
    f = tmp_path / "f.toml"
    f.write_text('["*/*"]\nmedian_n = 10\n["glass/cup"]\nmedian_n = -1\n')
    with pytest.raises(ConfigError, match="glass/cup.median_n"):
        FragilityTable.load(f)
    f.write_text('["glass/cup"]\nmedian_n = 10\n')
    with pytest.raises(ConfigError, match=r"\*/\*"):
        FragilityTable.load(f)


def test_fragility_quantiles_are_ordered():
    fr = default_fragility().lookup("glass", "wine glass")
    assert fr.quantile(0.05) < fr.median_n < fr.quantile(0.95)
    assert fr.p_fail(fr.quantile(0.05)) == pytest.approx(0.05, abs=1e-9)
    assert np.isclose(fr.p_fail(fr.median_n), 0.5)
