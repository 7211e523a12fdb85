"""Dense CRF: output is a per-pixel distribution, cleans a noisy unary, honours the object mask.
Small images keep each case under a second."""

from __future__ import annotations

import numpy as np
import pytest

from visgrasp.errors import InputError

pytest.importorskip("pydensecrf")
from visgrasp.material.crf import CrfParams, refine  # noqa: E402


def two_regions(h=60, w=80, flip=0.3, seed=0):
    rng = np.random.default_rng(seed)
    truth = np.zeros((h, w), int)
    truth[:, w // 2 :] = 1
    img = np.where(truth[:, :, None] == 1, 200, 50).astype(np.float32)
    img = np.clip(img + rng.normal(0, 5, (h, w, 3)), 0, 255).astype(np.uint8)
    noisy = truth.copy()
    wrong = rng.random((h, w)) < flip
    noisy[wrong] = 1 - noisy[wrong]
    probs = np.where(noisy[:, :, None] == np.arange(2), 0.65, 0.35).astype(np.float32)
    return img, truth, probs


@pytest.mark.parametrize("k", [2, 5])
@pytest.mark.parametrize("with_mask", [False, True])
def test_output_is_probability_map(k, with_mask):
    rng = np.random.default_rng(k)
    probs = rng.dirichlet(np.ones(k), size=(30, 40)).astype(np.float32)
    img = rng.integers(0, 255, (30, 40, 3), dtype=np.uint8)
    mask = None
    if with_mask:
        mask = np.zeros((30, 40), bool)
        mask[5:25, 10:30] = True
    q = refine(probs, img, mask)
    assert q.shape == (30, 40, k) and q.dtype == np.float32
    assert np.all(q >= 0)
    np.testing.assert_allclose(q.sum(axis=2), 1.0, atol=1e-4)
    if with_mask:
        np.testing.assert_allclose(q[~mask], 1.0 / k, atol=1e-6)  # outside: no vote


def test_recovers_two_regions_from_noisy_unary():
    img, truth, probs = two_regions()
    before = (probs.argmax(2) == truth).mean()
    after = (refine(probs, img).argmax(2) == truth).mean()
    assert before < 0.75
    assert after > 0.98


def test_paper_appearance_only_kernel_also_recovers():
    img, truth, probs = two_regions(seed=3)
    q = refine(probs, img, params=CrfParams(smoothness_compat=0.0, appearance_compat=10.0))
    assert (q.argmax(2) == truth).mean() > 0.95


def test_pixels_outside_the_mask_do_not_vote():
    # A weakly "class 0" object in a strongly "class 1" surround of the same colour: without the
    # mask the surround wins by message passing, with it the object keeps its own evidence.
    h, w = 60, 60
    img = np.full((h, w, 3), 128, np.uint8)
    mask = np.zeros((h, w), bool)
    mask[25:35, 25:35] = True
    probs = np.zeros((h, w, 2), np.float32)
    probs[..., 0], probs[..., 1] = 0.02, 0.98
    probs[mask] = (0.6, 0.4)
    free = refine(probs, img).argmax(2)[mask]
    masked = refine(probs, img, mask).argmax(2)[mask]
    assert (free == 1).mean() > 0.9
    assert (masked == 0).mean() > 0.9


@pytest.mark.parametrize(
    "probs, img, mask, msg",
    [
        (np.ones((4, 4)), np.zeros((4, 4, 3), np.uint8), None, "(H, W, K>=2)"),
        (np.ones((4, 4, 2)), np.zeros((4, 5, 3), np.uint8), None, "CRF image"),
        (np.ones((4, 4, 2)), np.zeros((4, 4, 3), np.float32), None, "uint8"),
        (np.full((4, 4, 2), np.nan), np.zeros((4, 4, 3), np.uint8), None, "finite"),
        (
            np.ones((4, 4, 2)),
            np.zeros((4, 4, 3), np.uint8),
            np.ones((3, 3), bool),
            "mask must have",
        ),
        (
            np.ones((4, 4, 2)),
            np.zeros((4, 4, 3), np.uint8),
            np.zeros((4, 4), bool),
            "mask is empty",
        ),
    ],
)
def test_bad_inputs_raise(probs, img, mask, msg):
    with pytest.raises(InputError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        refine(probs, img, mask)
