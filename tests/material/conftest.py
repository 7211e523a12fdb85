"""Fixtures of the material tests: tiny hand-made networks whose right answers are known.
Nothing here loads ImageNet weights; every network runs in milliseconds."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")


def red_blue_net():
    """A MaterialNet whose two feature maps are the red and blue channels pooled 8x8.

    Its CAM for "red" is high where the image is red and its CAM for "blue" where it is blue.
    """
    from visgrasp.material.backbones import MaterialNet

    conv = torch.nn.Conv2d(3, 2, 1, bias=False)
    with torch.no_grad():
        conv.weight.zero_()
        conv.weight[0, 0] = 4.0  # input tensors are RGB: channel 0 is red
        conv.weight[1, 2] = 4.0  # channel 2 is blue
    net = MaterialNet([conv, torch.nn.AvgPool2d(8)], channels=2, n_classes=2, dropout=0.0)
    with torch.no_grad():
        net.fc.weight.copy_(torch.eye(2))
        net.fc.bias.zero_()
    return net.eval()


def red_blue_meta():
    from visgrasp.material.checkpoint import CheckpointMeta

    return CheckpointMeta(
        backbone="tiny", classes=["red", "blue"], input_size=64, mean=[0.5] * 3, std=[0.5] * 3
    )


@pytest.fixture
def red_blue():
    from visgrasp.config import MaterialConfig
    from visgrasp.material.classifier import MaterialClassifier

    return MaterialClassifier(
        red_blue_net(), red_blue_meta(), MaterialConfig(classes=["red", "blue"], min_confidence=0.6)
    )


def half_image(h: int = 200, w: int = 200, seed: int = 0) -> np.ndarray:
    """BGR image: left half red, right half blue, with a little noise."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w, 3), np.float32)
    img[:, : w // 2] = (20, 20, 230)  # BGR red
    img[:, w // 2 :] = (230, 20, 20)  # BGR blue
    img += rng.normal(0, 4, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.fixture
def tiny_folder(tmp_path):
    """An ImageFolder with train/val/test of two texture-like classes (stripes vs. blobs), 32 px."""
    import cv2

    rng = np.random.default_rng(1)
    yy, xx = np.mgrid[0:32, 0:32]
    for split, n in (("train", 24), ("val", 8), ("test", 8)):
        for cls in ("stripes", "blobs"):
            d = tmp_path / "data" / split / cls
            d.mkdir(parents=True)
            for i in range(n):
                if cls == "stripes":
                    f = rng.uniform(0.4, 0.9)
                    g = 127 + 100 * np.sin(f * (xx + rng.uniform(0, 6)))
                    img = np.repeat(g[:, :, None], 3, 2)
                else:
                    small = rng.uniform(0, 255, (4, 4, 3))
                    img = cv2.resize(small, (32, 32), interpolation=cv2.INTER_CUBIC)
                img = np.clip(img + rng.normal(0, 5, img.shape), 0, 255).astype(np.uint8)
                cv2.imwrite(str(d / f"{i}.png"), img)
    return tmp_path / "data"
