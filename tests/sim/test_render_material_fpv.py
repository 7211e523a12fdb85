"""scripts/render_material_fpv.py: container renders for the material classifier's training set
must never reuse an end-to-end trial's render seed, and its default rows balance the materials."""

import importlib.util
from collections import Counter
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "render_material_fpv.py"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("render_material_fpv", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize(
    "seed, trial",
    [
        (0, True),
        (127, True),
        (128, False),
        (300_005, True),
        (900_127, True),
        (900_128, False),
        (1_000_000, False),
        (5_000_000, False),
        (10_000, False),
    ],
)
def test_trial_seeds_are_recognised(script, seed, trial):
    assert script.is_trial_seed(seed) is trial


def test_trial_seeds_are_refused_before_rendering(script, tmp_path):
    with pytest.raises(SystemExit, match="end-to-end trial seeds"):
        script.render(str(tmp_path / "out"), n=3, seed=200_126, split="train")
    assert not (tmp_path / "out").exists()


def test_default_rows_balance_the_container_materials(script):
    from visgrasp.eval.metrics import PAPER_TABLE3

    known = {r[0] for r in PAPER_TABLE3}
    assert set(script.ROWS) <= known
    mats = Counter("glass" if r == "wine glass" else r.split()[0] for r in script.ROWS)
    assert set(mats) == {"ceramic", "plastic", "metal", "glass"}
    assert len(set(mats.values())) == 1


def test_random_rows_balance_the_materials_and_draw_catalogue_instances(script):
    """--random: the targets are random catalogue containers of each row's category and material,
    the same draw for the same render seed, and the four materials come equally often."""
    from visgrasp.sim.catalog import random_instance

    mats = Counter(m for _, m in script.RANDOM_ROWS)
    assert set(mats) == {"ceramic", "plastic", "metal", "glass"} and len(set(mats.values())) == 1
    for k, s in [(0, 6_000_000), (4, 6_000_004), (11, 6_000_011)]:
        got = script.target(k, s, random=True)
        category, material = script.RANDOM_ROWS[k]
        assert got.model.category == category and got.model.material == material
        import numpy as np

        again = random_instance(category, np.random.default_rng([20263, s]), material=material)
        for name in (
            "name",
            "density_g_cm3",
            "shell_volume_cm3",
            "fluid_volume_cm3",
            "fill_fraction",
        ):
            assert getattr(got.model, name) == getattr(again.model, name)
        assert got.orientation == again.orientation
