"""The close-view material set generator: ImageFolder layout, disjoint texture seeds, FPV crops.
Tiny images (32 px) and a few seeds per split keep it fast."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

textures = pytest.importorskip("visgrasp.sim.textures")
from visgrasp.sim.material_set import MaterialSetRecipe, generate, object_image  # noqa: E402


def test_layout_and_disjoint_seeds(tmp_path):
    r = MaterialSetRecipe(train_seeds=2, val_seeds=1, test_seeds=2, size=32)
    counts = generate(tmp_path, r)
    assert counts["train"] == {m: 4 for m in textures.MATERIAL_CLASSES}
    seeds = {}
    for split in ("train", "val", "test"):
        files = sorted((tmp_path / split).rglob("*.png"))
        assert len(files) == sum(counts[split].values())
        seeds[split] = {int(re.search(r"_t(\d+)_", f.name).group(1)) for f in files}
        assert all(textures.texture_split(s) == split for s in seeds[split])
    assert not seeds["train"] & seeds["test"]
    recipe = json.loads((tmp_path / "recipe.json").read_text())
    assert recipe["recipe"]["size"] == 32 and recipe["counts"] == counts


def test_object_images_are_deterministic():
    a = object_image("glass", 5, np.random.default_rng(1), 48)
    b = object_image("glass", 5, np.random.default_rng(1), 48)
    assert a.shape == (48, 48, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)


def test_fpv_crops_are_added_to_the_named_split(tmp_path):
    from pathlib import Path

    fpv = Path(__file__).resolve().parents[1] / "data" / "fpv"
    if not (fpv / "annotations.json").is_file():
        pytest.skip("no FPV set committed")
    r = MaterialSetRecipe(train_seeds=0, val_seeds=0, test_seeds=0, size=32, fpv=[f"{fpv}:val"])
    counts = generate(tmp_path, r)
    assert sum(counts["val"].values()) > 10 and not any(counts["train"].values())
    assert all("_fpv-fpv-" in f.name for f in (tmp_path / "val").rglob("*.png"))
    with pytest.raises(Exception, match="DIR:train"):
        generate(
            tmp_path,
            MaterialSetRecipe(train_seeds=0, val_seeds=0, test_seeds=0, fpv=[f"{fpv}:dev"]),
        )
