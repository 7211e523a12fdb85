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
