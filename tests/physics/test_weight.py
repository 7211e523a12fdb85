"""WeightModel: each Sec. 6 rule on hand-computed cases, the paper's golden figure, bounds."""

import math

import pytest

from visgrasp.config import WeightConfig
from visgrasp.errors import WeightError
from visgrasp.physics.weight import WeightModel
from visgrasp.records import ObjectSize

PI = math.pi

# The paper's Sec. 6 as printed: one 0.2 cm wall, the ball buckets, no lying containers.
PAPER = WeightConfig(
    wall_cm_by_kind={},
    ball_rule="paper",
    lying_containers=False,
    cone_factor_by_kind={},
    cutlery_thickness_cm_by_kind={},
    wine_glass_rule="paper",
)


def S(w, h, sw=0.0, sh=0.0):
    return ObjectSize(width_cm=w, height_cm=h, width_std_cm=sw, height_std_cm=sh)


def test_paper_golden_metal_fork_12x6():
    # 0.1 * 12 * 6 * 7.85 = 56.52 g (paper: 22 g actual + 35 g error = 57 g)
    est = WeightModel(PAPER).estimate("fork", S(12, 6), "metal")
    assert est.grams == pytest.approx(56.52)


@pytest.mark.parametrize(
    "d, grams",
    [(4.0, 20), (4.99, 20), (5.0, 100), (7.0, 100), (10.0, 100), (10.01, 250), (22.0, 250)],
)
def test_ball_bins(d, grams):
    assert WeightModel(PAPER).estimate("sports ball", S(d, d), "plastic").grams == grams


def test_bottle_eq16_17_full_of_water():
    w, h = 7.0, 20.0
    shell = 2 / 3 * (PI * 3.5**2 * 20 - PI * 3.3**2 * 19.6)
    fluid = 2 / 3 * PI * 3.3**2 * 19.6  # decided: the 2/3 cone factor applies to the inside too
    est = WeightModel(PAPER).estimate("bottle", S(w, h), "plastic")
    assert est.planning_g == pytest.approx(shell * 0.92 + fluid * 1.0)  # the paper's: full
    assert est.grams == pytest.approx(shell * 0.92 + 0.5 * fluid)  # expected: half full
    assert est.shell_volume_cm3 == pytest.approx(shell)
    assert est.fluid_volume_cm3 == pytest.approx(0.5 * fluid)


def test_bottle_without_cone_factor_on_fluid():
    cfg = PAPER.model_copy(update={"cone_factor_applies_to_fluid": False})
    est = WeightModel(cfg).estimate("bottle", S(7, 20), "plastic")
    assert est.fluid_volume_cm3 == pytest.approx(0.5 * PI * 3.3**2 * 19.6)


def test_cup_taller_than_wide_eq18_20():
    w, h = 8.0, 10.0
    shell = 2 / 3 * (PI * 4**2 * 10 - PI * 3.8**2 * 9.8)
    fluid = 2 / 3 * PI * 3.8**2 * 9.8
    est = WeightModel(PAPER).estimate("cup", S(w, h), "glass")
    assert est.planning_g == pytest.approx(shell * 2.7 + fluid)
    assert est.grams == pytest.approx(shell * 2.7 + 0.5 * fluid)


def test_cup_wider_than_tall_uses_70pct_width_for_the_handle():
    w, h = 12.0, 10.0
    r = 0.7 * 12 / 2
    shell = 2 / 3 * (PI * r**2 * 10 - PI * (r - 0.2) ** 2 * 9.8)
    fluid = 2 / 3 * PI * (r - 0.2) ** 2 * 9.8
    est = WeightModel(PAPER).estimate("cup", S(w, h), "ceramic")
    assert est.planning_g == pytest.approx(shell * 2.4 + fluid)
    assert any("handle" in a for a in est.assumptions)


def test_wine_glass_eq21_half_capacity():
    w, h = 5.5, 20.0
    shell = 2 / 3 * (PI * 2.75**2 * 20 - PI * 2.55**2 * 19.8)
    fluid = 2 / 3 * PI * 2.55**2 * 19.8
    est = WeightModel(PAPER).estimate("wine glass", S(w, h), "glass")
    assert est.planning_g == pytest.approx(shell * 2.7 + 0.5 * fluid)


def test_paper_ceramic_density_is_available():
    cfg = PAPER.model_copy(update={"densities": {**WeightConfig().densities, "ceramic": 6.0}})
    a = WeightModel(cfg).estimate("spoon", S(10, 4), "ceramic").grams
    assert a == pytest.approx(0.1 * 10 * 4 * 6.0)


def test_bowl_side_view_spherical_cap():
    w, h = 16.0, 7.0
    a, d, t = 8.0, 7.0, 0.2
    shell = PI * (a * a + d * d) * t
    inner = PI * (d - t) * (3 * (a - t) ** 2 + (d - t) ** 2) / 6
    est = WeightModel(PAPER).estimate("bowl", S(w, h), "ceramic")
    assert est.planning_g == pytest.approx(shell * 2.4 + 0.5 * inner)
    assert est.grams == pytest.approx(shell * 2.4 + 0.25 * inner)


def test_bowl_top_view_uses_depth_fraction():
    top = WeightModel(PAPER).estimate("bowl", S(17.5, 17.5), "ceramic")
    side = WeightModel(PAPER).estimate("bowl", S(17.5, 0.45 * 17.5), "ceramic")
    assert top.grams == pytest.approx(side.grams)


@pytest.mark.parametrize("cat, grams", [("apple", 182.0), ("cell phone", 190.0)])
def test_category_average(cat, grams):
    est = WeightModel(PAPER).estimate(cat, S(7, 8), "plastic")
    assert est.grams == grams and est.lower_g < grams < est.upper_g


def test_bounds_cover_empty_to_full_and_size_uncertainty():
    m = WeightModel(PAPER)
    est = m.estimate("bottle", S(7, 20, 0.5, 1.0), "plastic")
    empty = m.estimate("bottle", S(7, 20), "plastic").shell_volume_cm3 * 0.92
    assert est.lower_g < empty < est.grams < est.planning_g < est.upper_g
    bigger = m.estimate("bottle", S(8, 22), "plastic").planning_g
    assert est.upper_g == pytest.approx(bigger)


def test_force_plan_uses_the_full_container():
    from visgrasp.physics.force import ForcePlanner

    est = WeightModel(PAPER).estimate("bottle", S(7, 20), "plastic")
    assert ForcePlanner().plan("bottle", est, "plastic").mass_g == pytest.approx(est.planning_g)
    assert est.planning_g > est.grams


def test_weight_grows_with_size_and_density():
    m = WeightModel(PAPER)
    assert (
        m.estimate("cup", S(8, 10), "plastic").grams < m.estimate("cup", S(9, 11), "plastic").grams
    )
    assert (
        m.estimate("spoon", S(15, 4), "wood").grams < m.estimate("spoon", S(15, 4), "metal").grams
    )


def test_unknown_category_and_material():
    with pytest.raises(WeightError, match="no weight rule for category 'chair'"):
        WeightModel(PAPER).estimate("chair", S(40, 80), "wood")
    with pytest.raises(WeightError, match="no density for material 'marble'"):
        WeightModel(PAPER).estimate("cup", S(8, 10), "marble")


def test_real_walls_lying_containers_and_hollow_balls():
    m = WeightModel()
    assert (
        m.wall("bottle", "plastic") == 0.05
        and m.wall("cup", "ceramic") == 0.45
        and m.wall("vase", "glass") == 0.2
    )
    # a PET bottle's shell weighs grams, not tens of grams
    assert m.estimate("bottle", S(7, 20), "plastic", fill_fraction=0.0).grams < 25
    # a wine glass lying on its side (wider than tall) weighs what it weighs standing
    up = m.estimate("wine glass", S(7, 20), "glass", fill_fraction=0.3).grams
    assert m.estimate("wine glass", S(20, 7), "glass", fill_fraction=0.3).grams == pytest.approx(up)
    # a hollow plastic ball of 6.7 cm with a 2 mm wall: about 25 g
    assert 20 < m.estimate("sports ball", S(6.7, 6.7), "plastic").grams < 30


def test_known_fill_fraction():
    m = WeightModel()
    full = m.estimate("bottle", S(7, 20), "glass", fill_fraction=1.0).grams
    empty = m.estimate("bottle", S(7, 20), "glass", fill_fraction=0.0).grams
    half = m.estimate("bottle", S(7, 20), "glass", fill_fraction=0.5).grams
    assert empty < half < full and half == pytest.approx((empty + full) / 2)
    with pytest.raises(WeightError, match="fill_fraction"):
        m.estimate("bottle", S(7, 20), "glass", fill_fraction=1.5)


@pytest.mark.parametrize(
    "category", ["bottle", "cup", "wine glass", "bowl", "spoon", "fork", "sports ball"]
)
def test_vectorised_rules_are_the_estimate(category):
    """The Monte Carlo's array path (WeightModel.grams_array) is estimate()'s grams, draw by
    draw."""
    import numpy as np

    from visgrasp.records import ObjectSize

    m = WeightModel()
    rng = np.random.default_rng(3)
    w, h = rng.uniform(1.0, 22.0, 40), rng.uniform(1.0, 22.0, 40)
    fill = rng.uniform(0.0, 1.0, 40)
    for mat in ("plastic", "glass", "wood"):
        rho = np.full(40, m.density(mat))
        got = m.grams_array(category, w, h, rho, fill, mat)
        want = [
            m.estimate(category, ObjectSize(width_cm=a, height_cm=b), mat, fill_fraction=f).grams
            for a, b, f in zip(w, h, fill)
        ]
        assert np.allclose(got, want, rtol=1e-12)


def test_stemware_counts_glass_in_the_bowl_stem_and_foot_not_a_full_height_cup():
    cfg = WeightConfig()
    w, h, t = 7.0, 20.0, cfg.wall_cm_by_kind["wine glass/glass"]
    bowl_h = cfg.wine_glass_bowl_fraction * h
    k = cfg.cone_factor
    bowl = k * (PI * 3.5**2 * bowl_h - PI * (3.5 - t) ** 2 * (bowl_h - t))
    stem = PI * cfg.wine_glass_stem_radius_cm**2 * (h - bowl_h - cfg.wine_glass_foot_cm)
    foot = PI * (0.75 * 3.5) ** 2 * cfg.wine_glass_foot_cm
    est = WeightModel(cfg).estimate("wine glass", S(w, h), "glass", fill_fraction=0.0)
    assert est.shell_volume_cm3 == pytest.approx(bowl + stem + foot)
    paper_cfg = cfg.model_copy(update={"wine_glass_rule": "paper"})
    paper = WeightModel(paper_cfg).estimate("wine glass", S(w, h), "glass", fill_fraction=0.0)
    assert est.grams < paper.grams  # the paper's Eq. 21 counts a cup's wall down the stem
    full = WeightModel(cfg).estimate("wine glass", S(w, h), "glass", fill_fraction=1.0)
    # the bowl holds the contents
    assert full.fluid_volume_cm3 == pytest.approx(k * PI * (3.5 - t) ** 2 * (bowl_h - t))


def test_shape_factor_and_cutlery_plate_by_kind():
    m = WeightModel()
    assert m.shape_factor("cup", "plastic") == pytest.approx(0.67)
    assert m.shape_factor("cup", "ceramic") > m.shape_factor("cup", "plastic")
    # not listed: the paper's truncated cone and the paper's plate
    assert m.shape_factor("vase", "glass") == pytest.approx(2 / 3)
    assert m.wall("fork", "metal") == 0.08 and m.wall("fork", "wood") == 0.1
    with pytest.raises(ValueError, match="cone_factor_by_kind"):
        WeightConfig(cone_factor_by_kind={"cup/glass": 1.5})
