"""Checkpoint round trip and refusal of corrupt, tampered or mismatched files with clear messages.
Uses the tiny backbone (and one offline ResNet-50), so the file runs in seconds."""

from __future__ import annotations

import numpy as np
import pytest

from visgrasp.config import MaterialConfig
from visgrasp.errors import MaterialError, WeightsFileError
from visgrasp.material import checkpoint as ckpt
from visgrasp.material.backbones import build
from visgrasp.material.classifier import MaterialClassifier

from .conftest import half_image, torch

CLASSES = ["ceramic", "glass", "metal", "plastic", "wood"]


def meta(classes=CLASSES, **kw):
    return ckpt.CheckpointMeta(
        backbone="tiny",
        classes=list(classes),
        input_size=64,
        mean=[0.5] * 3,
        std=[0.5] * 3,
        temperature=1.7,
        data="unit test",
        **kw,
    )


@pytest.fixture
def saved(tmp_path):
    torch.manual_seed(0)
    net = build("tiny", len(CLASSES)).eval()
    path = tmp_path / "m.pt"
    sha = ckpt.save(path, net.state_dict(), meta(metrics={"test_accuracy": 0.5}))
    return net, path, sha


@pytest.mark.parametrize("half", [False, True])
def test_round_trip_gives_the_same_predictions(tmp_path, half):
    torch.manual_seed(0)
    net = build("tiny", len(CLASSES)).eval()
    path = tmp_path / "m.pt"
    ckpt.save(path, net.state_dict(), meta(), half=half)
    clf = MaterialClassifier.from_checkpoint(path)
    assert clf.classes == CLASSES and clf.temperature == pytest.approx(1.7)
    assert clf.meta.data == "unit test"
    img = half_image(64, 64)
    with torch.no_grad():
        ref = net(clf.preprocess(img))[0].numpy()
    np.testing.assert_allclose(clf.logits(img), ref, atol=2e-2 if half else 1e-5)


def test_sha256_matches_the_file(saved):
    from visgrasp.weights import sha256_of

    _, path, sha = saved
    assert sha == sha256_of(path)
    assert ckpt.load(path)[1].metrics == {"test_accuracy": 0.5}


def test_mismatched_classes_are_refused(saved):
    _, path, _ = saved
    with pytest.raises(MaterialError, match="trained for classes"):
        MaterialClassifier.from_checkpoint(path, MaterialConfig(classes=["wood", "metal"]))


def test_head_shape_not_matching_the_classes_is_refused(tmp_path):
    net = build("tiny", 3)
    path = tmp_path / "bad.pt"
    ckpt.save(path, net.state_dict(), meta())  # 3-class head, 5 class names
    with pytest.raises(MaterialError, match="fc.weight"):
        MaterialClassifier.from_checkpoint(path)


def test_missing_tensor_is_refused(tmp_path):
    state = build("tiny", 5).state_dict()
    state.pop("stages.0.0.weight")
    path = tmp_path / "bad.pt"
    ckpt.save(path, state, meta())
    with pytest.raises(MaterialError, match="missing"):
        MaterialClassifier.from_checkpoint(path)


def test_tampered_tensor_is_refused(tmp_path, saved):
    _, path, _ = saved
    obj = torch.load(path, weights_only=True)
    obj["state_dict"]["fc.bias"] += 1.0
    torch.save(obj, path)
    with pytest.raises(WeightsFileError, match="content sha256"):
        ckpt.load(path)


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_corrupt_file_is_refused(saved, damage):
    _, path, _ = saved
    data = path.read_bytes()
    path.write_bytes(
        {"truncate": data[: len(data) // 2], "garbage": b"not a checkpoint" * 10, "empty": b""}[
            damage
        ]
    )
    with pytest.raises(WeightsFileError, match="corrupt"):
        ckpt.load(path)


def test_arbitrary_pickled_objects_are_not_unpickled(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"format": ckpt.FORMAT, "payload": MaterialConfig()}, path)
    with pytest.raises(WeightsFileError, match="cannot read"):
        ckpt.load(path)


def test_plain_state_dict_is_not_a_material_checkpoint(tmp_path):
    path = tmp_path / "plain.pt"
    torch.save(build("tiny", 5).state_dict(), path)
    with pytest.raises(WeightsFileError, match="not a visgrasp material checkpoint"):
        ckpt.load(path)


def test_missing_file(tmp_path):
    with pytest.raises(WeightsFileError, match="not found"):
        MaterialClassifier.from_checkpoint(tmp_path / "nope.pt")


def test_unknown_backbone(tmp_path):
    path = tmp_path / "m.pt"
    m = meta()
    m.backbone = "vgg99"
    ckpt.save(path, build("tiny", 5).state_dict(), m)
    with pytest.raises(MaterialError, match="unknown backbone"):
        MaterialClassifier.from_checkpoint(path)


def test_resnet50_builds_offline_and_loads_a_torchvision_state_dict(tmp_path):
    tvm = pytest.importorskip("torchvision.models")
    from visgrasp.material.backbones import imagenet_state, load_backbone_state

    src = tvm.resnet50(weights=None)
    path = tmp_path / "resnet50-user.pth"
    torch.save(src.state_dict(), path)
    net = build("resnet50", 5)
    load_backbone_state(net, imagenet_state("resnet50", path=path), str(path))
    torch.testing.assert_close(net.stages[4][2].conv3.weight, src.layer4[2].conv3.weight)
    with torch.no_grad():
        assert net.feature_maps(torch.zeros(1, 3, 362, 362)).shape == (
            1,
            2048,
            12,
            12,
        )  # the paper's grid
    with pytest.raises(WeightsFileError, match="no ImageNet ResNet-50"):
        imagenet_state("resnet50")
