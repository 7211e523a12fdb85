"""Fully connected CRF over a per-pixel class probability map (Eqs. 11-13, Kraehenbuehl & Koltun).
pydensecrf (package pydensecrf2) loads on first call; a mask keeps outside pixels from voting."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, require

EPS = 1e-6


@dataclass(frozen=True)
class CrfParams:
    """Kernel parameters. The paper uses only the appearance kernel (s_p=60, s_c=10)."""

    appearance_sxy: float = 60.0  # s_p, pixels
    appearance_srgb: float = 10.0  # s_c, colour levels
    appearance_compat: float = 5.0
    smoothness_sxy: float = (
        3.0  # the usual small Gaussian kernel; compat 0 disables it (paper-only)
    )
    smoothness_compat: float = 3.0
    iterations: int = 5


def refine(
    probs: np.ndarray,
    image_rgb: np.ndarray,
    mask: np.ndarray | None = None,
    params: CrfParams = CrfParams(),
) -> np.ndarray:
    """Mean-field CRF inference -> (H, W, K) float32 probabilities summing to 1 per pixel.

    ``probs`` (H, W, K) are the unary probabilities (unary energy -log p, Eq. 12); ``image_rgb``
    (H, W, 3) uint8 feeds the appearance kernel (Eq. 13). With ``mask`` (H, W) bool, pixels outside
    it take an extra "outside" label, so they pull their neighbours towards no material; their
    returned distribution is uniform and carries no vote.
    """
    dcrf = require("pydensecrf.densecrf", "material", "the dense CRF")
    p = np.asarray(probs, dtype=np.float32)
    if p.ndim != 3 or p.shape[2] < 2:
        raise InputError(f"CRF probabilities must be (H, W, K>=2), got shape {p.shape}")
    h, w, k = p.shape
    img = np.asarray(image_rgb)
    if img.shape != (h, w, 3) or img.dtype != np.uint8:
        raise InputError(
            f"CRF image must be uint8 of shape {(h, w, 3)}, got {img.dtype} {img.shape}"
        )
    if not np.all(np.isfinite(p)) or p.min() < 0:
        raise InputError("CRF probabilities must be finite and non-negative")
    p = p / np.maximum(p.sum(axis=2, keepdims=True), EPS)
    inside = None
    labels = k
    if mask is not None:
        inside = np.asarray(mask).astype(bool)
        if inside.shape != (h, w):
            raise InputError(f"CRF mask must have shape {(h, w)}, got {inside.shape}")
        if not inside.any():
            raise InputError("CRF mask is empty: no object pixel to segment")
        outside_p = (~inside).astype(np.float32)[:, :, None]
        p = np.concatenate([p * (1 - outside_p), outside_p], axis=2)
        labels = k + 1
    p = np.clip(p, EPS, 1.0)
    unary = np.ascontiguousarray(
        (-np.log(p)).transpose(2, 0, 1).reshape(labels, -1), dtype=np.float32
    )
    d = dcrf.DenseCRF2D(w, h, labels)
    d.setUnaryEnergy(unary)
    if params.smoothness_compat > 0:
        d.addPairwiseGaussian(sxy=params.smoothness_sxy, compat=params.smoothness_compat)
    if params.appearance_compat > 0:
        d.addPairwiseBilateral(
            sxy=params.appearance_sxy,
            srgb=params.appearance_srgb,
            rgbim=np.ascontiguousarray(img),
            compat=params.appearance_compat,
        )
    q = np.asarray(d.inference(int(params.iterations)), dtype=np.float32).reshape(labels, h, w)
    q = q.transpose(1, 2, 0)
    if inside is not None:
        q = q[:, :, :k]
        q = q / np.maximum(q.sum(axis=2, keepdims=True), EPS)
        q[~inside] = 1.0 / k
    else:
        q = q / np.maximum(q.sum(axis=2, keepdims=True), EPS)
    return np.ascontiguousarray(q, dtype=np.float32)
