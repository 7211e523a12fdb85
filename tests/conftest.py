"""Shared pytest fixtures: the committed FPV set (tests/data/fpv) and one sample image from it.

Loading the set needs no renderer: pybullet is only needed to render new sets.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

FPV_DIR = Path(__file__).resolve().parent / "data" / "fpv"


@dataclass(frozen=True)
class FpvSample:
    """One image of the committed set with its annotation, target, camera and marker truth."""

    image_bgr: np.ndarray
    annotation: object  # visgrasp.eval.dataset.ImageAnn
    path: Path

    @property
    def target(self):
        return self.annotation.target

    @property
    def target_mask(self) -> np.ndarray:
        return self.annotation.target.mask_rle.decode()


@pytest.fixture(scope="session")
def fpv_set():
    """The committed 30-image FPV set, validated (a `visgrasp.eval.dataset.FpvDataset`)."""
    from visgrasp.eval.dataset import load_dataset

    return load_dataset(FPV_DIR)


@pytest.fixture(scope="session")
def fpv_sample(fpv_set) -> FpvSample:
    """The first image of the committed set, loaded (BGR uint8) with its annotation."""
    ann = fpv_set[0]
    return FpvSample(
        image_bgr=fpv_set.load_image(ann), annotation=ann, path=fpv_set.image_path(ann)
    )
