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


def _fill_draws(**kw):
    u = up(**kw)
    g, _ = u.sample_mass("cup", CUP, ("glass",), np.ones(1), np.random.default_rng(0), 4000)
    return g


def test_the_uniform_fill_prior_draws_as_before():
    # Beta(1, 1) is the uniform prior, drawn with the same generator calls as before the option
    u = up()
    rng = np.random.default_rng(3)
    assert np.array_equal(u._fill(rng, 50), np.random.default_rng(3).uniform(0.0, 1.0, 50))


def test_a_fill_prior_towards_empty_lowers_the_mass_draws_of_a_container():
    uniform, empty = _fill_draws(), _fill_draws(fill_beta=(1.0, 3.0))
    assert np.median(empty) < np.median(uniform)
    # the empty-glass end of the draws is the same object either way: only the fluid moves
    assert np.quantile(empty, 0.01) == pytest.approx(np.quantile(uniform, 0.01), rel=0.15)
    # not a container: the fill prior changes nothing
    u3 = up(fill_beta=(1.0, 3.0))
    args = ("apple", CUP, ("plastic",), np.ones(1))
    a, _ = u3.sample_mass(*args, np.random.default_rng(0), 100)
    b, _ = up().sample_mass(*args, np.random.default_rng(0), 100)
    assert np.array_equal(a, b)


@pytest.mark.parametrize("beta", [(0.0, 1.0), (1.0, -2.0), (1.0, 500.0)])
def test_fill_beta_out_of_range_is_refused(beta):
    with pytest.raises(Exception, match="fill_beta"):
        ForceConfig(fill_beta=beta)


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


BIG_CUP = ObjectSize(width_cm=14.0, height_cm=11.5, width_std_cm=0.4, height_std_cm=0.4)
MOSTLY_CERAMIC = MaterialEstimate(label="ceramic", probabilities={"ceramic": 0.93, "plastic": 0.07})


def test_a_minority_material_does_not_cap_the_plan_at_its_crush_quantile():
    # a large cup read 93% ceramic, 7% thin plastic (3 N failure force): the mixture's 5% crush
    # quantile is a few newtons, far below what a ceramic cup of water needs
    imu = ImuReading(roll_deg=-90)
    label = up().plan("cup", BIG_CUP, MOSTLY_CERAMIC, imu)
    mixture = up(overlap_search="mixture").plan("cup", BIG_CUP, MOSTLY_CERAMIC, imu)
    ceramic_cap = up().crush_quantile("cup", ("ceramic",), np.ones(1), ForceConfig().crush_quantile)
    assert max(mixture.finger_forces_n.values()) <= mixture.crush_quantile_n + 1e-9
    worst = max(label.finger_forces_n.values())
    assert mixture.crush_quantile_n < worst <= ceramic_cap + 1e-9  # never past the label's own
    assert label.p_hold > mixture.p_hold  # the mixture's P(hold), higher at the wider search
    assert label.force_cap_n <= ceramic_cap + 1e-9


def test_a_single_material_plan_keeps_the_crush_quantile_under_every_search():
    for search in ("mixture", "label", "hardware"):
        plan = up(overlap_search=search).plan("cup", CUP, mat("plastic"))
        assert max(plan.finger_forces_n.values()) <= plan.crush_quantile_n + 1e-9


def test_when_no_force_under_the_cap_holds_anything_the_plan_presses_at_the_cap():
    heavy = ObjectSize(width_cm=14.0, height_cm=11.5, width_std_cm=0.1, height_std_cm=0.1)
    plan = up(overlap_search="mixture").plan(
        "cup",
        heavy,
        MaterialEstimate(label="plastic", probabilities={"plastic": 1.0}),
        fill_fraction=1.0,  # a full 14 cm cup of water under a thin plastic cup's few newtons
    )
    assert plan.p_hold == pytest.approx(0.0, abs=1e-6)
    assert max(plan.finger_forces_n.values()) == pytest.approx(plan.force_cap_n, rel=1e-6)


# -- material unknown (source "conservative"): the worst-case cap against P(hold) --------------

MUG = ObjectSize(width_cm=9.0, height_cm=10.0, width_std_cm=0.3, height_std_cm=0.3)
LEVEL = ImuReading(roll_deg=-90)


def unsure(probs):
    return MaterialEstimate(
        label="ceramic", probabilities=probs, source="conservative", confidence=0.4
    )


def test_unknown_material_heavy_mug_is_not_capped_at_a_plastic_cups_failure_force():
    """A full 9 x 10 cm mug read 30% plastic: the plastic cup's 5% failure quantile (~2.2 N) holds
    almost none of the plausible mugs; the plan takes the force that holds the most of them."""
    planner = up()
    est = unsure({"ceramic": 0.5, "metal": 0.2, "plastic": 0.3})
    plan = planner.plan("cup", MUG, est, LEVEL)
    plastic_cap = planner.crush_quantile("cup", ("plastic",), np.ones(1), 0.05)
    assert max(plan.finger_forces_n.values()) > 3 * plastic_cap
    assert plan.p_hold > 0.5
    assert "material unknown" in plan.planning_note
    # the worst-case plan, priced on the same draws, holds far less
    at_cap = float(plan.planning_note.split("holds P = ")[1].split("%")[0]) / 100
    assert at_cap < plan.p_hold - 0.3
    # never past the hardware
    assert max(plan.finger_forces_n.values()) <= planner.planner.hardware_cap() + 1e-9


def test_a_mixture_plan_below_mixture_replaces_p_keeps_the_worst_case_plan(monkeypatch):
    """MIXTURE_REPLACES_P (0 by default: off; 0.5 was tried on 2026-12-22, docs/physics.md): the
    mixture's optimum replaces the worst-case plan only if it holds at least that likely."""
    import visgrasp.physics.uncertainty as U

    est = unsure({"ceramic": 0.5, "metal": 0.2, "plastic": 0.3})
    default = up().plan("cup", MUG, est, LEVEL)
    assert "material unknown" in default.planning_note and default.p_hold < 0.99
    monkeypatch.setattr(U, "MIXTURE_REPLACES_P", 0.99)
    kept = up().plan("cup", MUG, est, LEVEL)
    assert kept.planning_note is None or "material unknown" not in kept.planning_note
    assert max(kept.finger_forces_n.values()) < max(default.finger_forces_n.values())


def test_unknown_material_light_cup_keeps_the_worst_case_plan():
    """A small cup the classifier thinks is plastic: the worst-case plan (at the plastic cup's
    failure quantile) holds most of the plausible cups, so it stands (the guarantee), even where
    the mixture's optimum would hold a few more."""
    from visgrasp.physics.uncertainty import WORST_CASE_STANDS_P

    planner = up()
    small = ObjectSize(width_cm=5.0, height_cm=6.0, width_std_cm=0.2, height_std_cm=0.2)
    plan = planner.plan("cup", small, unsure({"plastic": 0.9, "ceramic": 0.1}), LEVEL)
    plastic_cap = planner.crush_quantile("cup", ("plastic",), np.ones(1), 0.05)
    assert max(plan.finger_forces_n.values()) <= plastic_cap + 1e-9
    assert "material unknown" not in (plan.planning_note or "")
    # priced over the mixture, that worst-case plan is at least as likely to hold as not
    grams, idx = planner.sample_mass(
        "cup",
        small,
        ("ceramic", "plastic"),
        np.array([0.1, 0.9]),
        np.random.default_rng(0),
        2000,
    )
    p = planner.mixture_p_hold(
        "cup",
        grams,
        idx,
        ("ceramic", "plastic"),
        LEVEL,
        np.random.default_rng(1),
        max(plan.finger_forces_n.values()),
    )
    assert p >= WORST_CASE_STANDS_P


def test_unknown_material_without_any_ranking_plans_over_every_known_material():
    """No probabilities at all (no classifier): every known material is plausible, as in the
    deterministic conservative path, not only the label it was given."""
    planner = up()
    plan = planner.plan("cup", MUG, unsure({}), LEVEL)
    assert plan.p_hold > 0.3 and max(plan.finger_forces_n.values()) > 5.0


def test_the_worst_case_plan_is_priced_on_the_mixture_plans_own_draws(monkeypatch):
    """Material unknown: the worst-case plan's P(hold) over the mixture comes from the draws the
    mixture's plan was made from (one draw of the required forces, not a second from the same
    seed)."""
    planner = up()
    est = unsure({"ceramic": 0.5, "metal": 0.2, "plastic": 0.3})
    calls = []
    real = UncertaintyPlanner.required

    def counting(self, *a, **kw):
        calls.append(1)
        return real(self, *a, **kw)

    monkeypatch.setattr(UncertaintyPlanner, "required", counting)
    plan = planner.plan("cup", MUG, est, LEVEL)
    # one per plausible material's worst-case plan, one for the mixture: none repeated
    plausible = sum(1 for p in est.probabilities.values() if p >= 0.05)
    assert len(calls) == plausible + 1
    at_cap = float(plan.planning_note.split("holds P = ")[1].split("%")[0]) / 100
    assert 0.0 <= at_cap < plan.p_hold
