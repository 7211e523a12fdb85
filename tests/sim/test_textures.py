"""Tests of the procedural material textures: shape, determinism, variety, and the seed split.

A tiny colour/gradient classifier trained on train seeds must beat chance on test seeds.
"""

from __future__ import annotations

import numpy as np
import pytest

from visgrasp.errors import ConfigError
from visgrasp.sim.textures import (
    FAMILIES,
    MATERIAL_CLASSES,
    render_texture,
    split_seeds,
    texture_family,
    texture_split,
)


@pytest.mark.parametrize("material", MATERIAL_CLASSES)
@pytest.mark.parametrize("size", [(256, 256), (40, 72), (8, 8)])
def test_shape_dtype(material, size):
    img = render_texture(material, 5, size)
    assert img.shape == (*size, 3)
    assert img.dtype == np.uint8


@pytest.mark.parametrize("material", MATERIAL_CLASSES)
def test_deterministic_and_seed_dependent(material):
    a = render_texture(material, 11, (64, 64))
    b = render_texture(material, 11, (64, 64))
    c = render_texture(material, 12, (64, 64))
    assert np.array_equal(a, b)
    assert np.abs(a.astype(int) - c.astype(int)).mean() > 2.0


@pytest.mark.parametrize("material", MATERIAL_CLASSES)
def test_every_family_is_drawn(material):
    seen = {texture_family(material, s) for s in range(200)}
    assert seen == set(FAMILIES[material])


def test_split_proportions_and_disjoint():
    counts = {k: 0 for k in ("train", "val", "test")}
    for s in range(2000):
        counts[texture_split(s)] += 1
    assert counts == {"train": 1400, "val": 300, "test": 300}
    tr, va, te = (set(split_seeds(k, 50)) for k in ("train", "val", "test"))
    assert not (tr & va or tr & te or va & te)
    assert all(texture_split(s) == "test" for s in te)


@pytest.mark.parametrize(
    "call",
    [
        lambda: render_texture("stone", 0),
        lambda: render_texture("wood", -1),
        lambda: render_texture("wood", 0, (4, 4)),
        lambda: render_texture("wood", 0, (64,)),
        lambda: texture_split(-3),
        lambda: split_seeds("holdout", 3),
    ],
)
def test_bad_inputs_raise(call):
    with pytest.raises(ConfigError):
        call()


def _features(img: np.ndarray) -> np.ndarray:
    f = img.astype(np.float32) / 255.0
    hsv_s = f.max(axis=2) - f.min(axis=2)
    gy, gx = np.gradient(f.mean(axis=2))
    mag = np.hypot(gx, gy)
    return np.array(
        [
            *f.mean(axis=(0, 1)),
            *f.std(axis=(0, 1)),
            hsv_s.mean(),
            mag.mean() * 10,
            np.abs(gx).mean() / (np.abs(gy).mean() + 1e-6) / 5,
            (f.mean(axis=2) > 0.9).mean(),
        ]
    )


def test_classes_separable_on_unseen_seeds():
    # Nearest class centroid on simple features: a weak check that the classes differ in a way
    # that generalises from train seeds to test seeds (chance is 20%).
    train = {
        m: np.stack([_features(render_texture(m, s, (64, 64))) for s in split_seeds("train", 30)])
        for m in MATERIAL_CLASSES
    }
    mu = {m: v.mean(0) for m, v in train.items()}
    sd = np.concatenate(list(train.values())).std(0) + 1e-6
    correct = total = 0
    for m in MATERIAL_CLASSES:
        for s in split_seeds("test", 12):
            f = _features(render_texture(m, s, (64, 64)))
            pred = min(mu, key=lambda k: np.linalg.norm((f - mu[k]) / sd))
            correct += pred == m
            total += 1
    assert correct / total > 0.5
