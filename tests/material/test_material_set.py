"""The close-view material set generator: ImageFolder layout, disjoint texture seeds, determinism.

Tiny images (32 px) and two seeds per split keep it fast.
"""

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
