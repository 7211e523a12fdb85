"""Real-photo textures for training renders: off by default (the committed and benchmark sets are
unchanged), and drawn only from the material classifier's train split when on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from visgrasp.material.realdata import grouped_split, shared_data_dir
from visgrasp.sim import render as R
from visgrasp.sim.catalog import random_instance

REAL = shared_data_dir() / "materials-real"


def test_photo_textures_off_by_default_leave_the_draws_unchanged():
    inst = random_instance("cup", np.random.default_rng(0), material="ceramic")
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    t1 = R._texture_for(inst, a, "test")
    t2 = R._texture_for(inst, b, "test", R.SceneConfig())
    np.testing.assert_array_equal(t1, t2)
    assert a.random() == b.random()  # the same number of draws


@pytest.mark.skipif(not REAL.is_dir(), reason=f"real photos not found at {REAL}")
def test_photo_textures_come_from_the_train_split_only():
    files = sorted(
        p for p in (REAL / "wood").glob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png")
    )
    split = grouped_split(files, 0.15, 0.2)
    chosen = R._photo_files(str(REAL), "wood")
    assert chosen == split["train"] and not set(chosen) & set(split["val"] + split["test"])
    cfg = R.SceneConfig(photo_texture_dir=str(REAL), photo_texture_fraction=1.0)
    inst = random_instance("bowl", np.random.default_rng(1), material="wood")
    tex = R._texture_for(inst, np.random.default_rng(2), "train", cfg)
    assert tex.shape == (256, 256, 3) and tex.dtype == np.uint8 and tex.std() > 1.0


def test_a_folder_without_photos_falls_back_to_procedural(tmp_path: Path):
    cfg = R.SceneConfig(photo_texture_dir=str(tmp_path), photo_texture_fraction=1.0)
    inst = random_instance("cup", np.random.default_rng(0), material="ceramic")
    tex = R._texture_for(inst, np.random.default_rng(3), "train", cfg)
    assert tex.shape == (256, 256, 3)
