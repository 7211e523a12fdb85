"""torchvision detectors: built with random weights, saved as a state dict, reloaded through the
backend (weights_only=True); the backend must give exactly the model's own boxes, scores and
classes, mapped to visgrasp categories, for a batch of images.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads: no spinning on a busy CPU
torch = pytest.importorskip("torch")
pytest.importorskip("torchvision")

from visgrasp.config import DetectorConfig  # noqa: E402
from visgrasp.detect.detector import build_detector  # noqa: E402
from visgrasp.detect.torchvision_models import TorchvisionDetector, build_model, read_checkpoint  # noqa: E402
from visgrasp.errors import ConfigError, DetectionError, WeightsFileError  # noqa: E402

# label id -> name as the model outputs it; 0 is the background of the R-CNN / SSD families
LABELS = ["__background__", "cup", "bottle", "person"]


def boost_class(model, family: str, class_id: int, num_classes: int) -> None:
    """Make random weights confident in one class, so that the model has detections to compare."""
    with torch.no_grad():
        if family == "rcnn":
            model.roi_heads.box_predictor.cls_score.bias[class_id] += 8.0
        elif family in ("retinanet", "fcos"):
            bias = model.head.classification_head.cls_logits.bias
            bias.view(-1, num_classes)[:, class_id] += 8.0  # (anchors x classes) per location
        else:  # ssd: one conv per feature map, anchors x classes channels
            for conv in model.head.classification_head.module_list:
                last = conv[-1] if isinstance(conv, torch.nn.Sequential) else conv
                last.bias.view(-1, num_classes)[:, class_id] += 8.0


def images() -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    return [
        rng.integers(0, 255, (90, 160, 3), dtype=np.uint8),
        rng.integers(0, 255, (120, 100, 3), dtype=np.uint8),
    ]


def direct(model, imgs: list[np.ndarray]):
    """The model's own outputs on the same inputs (RGB, [0, 1], CHW)."""
    with torch.inference_mode():
        return model(
            [
                torch.from_numpy(np.ascontiguousarray(im[:, :, ::-1]).transpose(2, 0, 1)).float()
                / 255
                for im in imgs
            ]
        )


ARCHS = [
    pytest.param(
        "fasterrcnn_mobilenet_v3_large_320_fpn",
        "rcnn",
        {"min_size": 96, "max_size": 160},
        id="faster-rcnn",
    ),
    pytest.param("ssdlite320_mobilenet_v3_large", "ssd", {}, id="ssdlite"),
    pytest.param(
        "retinanet_resnet50_fpn",
        "retinanet",
        {"min_size": 96, "max_size": 160},
        id="retinanet",
        marks=pytest.mark.slow,
    ),
    pytest.param(
        "fcos_resnet50_fpn",
        "fcos",
        {"min_size": 96, "max_size": 160},
        id="fcos",
        marks=pytest.mark.slow,
    ),
]


@pytest.mark.parametrize("arch, family, sizes", ARCHS)
def test_saved_random_detector_reloads_and_gives_its_own_outputs(tmp_path, arch, family, sizes):
    torch.manual_seed(0)
    threshold = 0.3
    model = build_model(
        arch,
        len(LABELS),
        sizes.get("min_size"),
        sizes.get("max_size"),
        score_thresh=threshold,
        detections_per_img=100,
    )
    boost_class(model, family, 1, len(LABELS))
    model.eval()
    ckpt = tmp_path / "det.pt"
    torch.save({"state_dict": model.state_dict(), "architecture": arch, "categories": LABELS}, ckpt)

    cfg = DetectorConfig(
        backend="torchvision",
        model_path=ckpt,
        score_threshold=threshold,
        nms_iou=1.0,
        max_detections=100,
        categories=["bottle", "cup"],
        user_model={"batch_size": 2, **sizes},
    )
    det = build_detector(cfg)
    assert isinstance(det, TorchvisionDetector) and det.architecture == arch
    imgs = images()
    got = det.detect_batch(imgs)
    want = direct(model, imgs)
    assert any(len(g) for g in got), "the boosted class should give detections"
    for g, w, im in zip(got, want, imgs):
        names = [LABELS[i] for i in w["labels"].tolist()]
        size = (w["boxes"][:, 2:] - w["boxes"][:, :2]).min(dim=1).values.tolist()
        # graspable names over the threshold, at least a pixel wide and high (visgrasp drops the rest)
        keep = [
            k
            for k, n in enumerate(names)
            if n in ("cup", "bottle") and float(w["scores"][k]) >= threshold and size[k] >= 1.0
        ]
        keep.sort(key=lambda k: -float(w["scores"][k]))
        assert [d.category for d in g] == [names[k] for k in keep]
        for d, k in zip(g, keep):
            assert d.bbox_xyxy == pytest.approx(tuple(w["boxes"][k].tolist()), abs=1e-4)
            assert d.score == pytest.approx(float(w["scores"][k]), abs=1e-6)
            assert d.bbox_xyxy[2] <= im.shape[1] and d.bbox_xyxy[3] <= im.shape[0]
    # one image alone (a batch pads its images to one size, which moves an R-CNN's boxes a little)
    single = det.detect(imgs[1])
    alone = direct(model, imgs[1:])[0]
    sizes = (alone["boxes"][:, 2:] - alone["boxes"][:, :2]).min(dim=1).values.tolist()
    n_alone = sum(
        LABELS[int(c)] in ("cup", "bottle") and float(s) >= threshold and m >= 1.0
        for c, s, m in zip(alone["labels"], alone["scores"], sizes)
    )
    assert len(single) == n_alone


def test_bare_state_dict_with_labels_from_the_config_and_a_category_map(tmp_path):
    torch.manual_seed(1)
    arch = "fasterrcnn_mobilenet_v3_large_320_fpn"
    labels = ["__background__", "mug", "spoon"]
    model = build_model(arch, 3, 96, 160, score_thresh=0.2)
    boost_class(model, "rcnn", 1, 3)
    ckpt = tmp_path / "bare.pth"
    torch.save(model.state_dict(), ckpt)
    cfg = DetectorConfig(
        backend="torchvision",
        model_path=ckpt,
        labels=labels,
        score_threshold=0.2,
        nms_iou=1.0,
        user_model={
            "architecture": arch,
            "min_size": 96,
            "max_size": 160,
            "category_map": {"mug": "cup"},
        },
    )
    dets = build_detector(cfg).detect(images()[0])
    assert dets and {d.category for d in dets} <= {"cup", "spoon"}
    assert "cup" in {d.category for d in dets}
    state, meta = read_checkpoint(ckpt)
    assert meta == {} and "roi_heads.box_predictor.cls_score.weight" in state


def test_checkpoint_errors_are_named(tmp_path):
    arch = "ssdlite320_mobilenet_v3_large"
    with pytest.raises(DetectionError, match="needs detector.model_path"):
        TorchvisionDetector(DetectorConfig(backend="torchvision"))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(DetectionError, match="cannot read the torchvision checkpoint"):
        TorchvisionDetector(
            DetectorConfig(
                backend="torchvision", model_path=junk, user_model={"architecture": arch}
            )
        )
    listed = tmp_path / "list.pt"
    torch.save([1, 2, 3], listed)
    with pytest.raises(DetectionError, match="expected a state dict"):
        TorchvisionDetector(
            DetectorConfig(
                backend="torchvision", model_path=listed, user_model={"architecture": arch}
            )
        )
    small = tmp_path / "small.pt"
    torch.save({"state_dict": {"w": torch.zeros(2)}}, small)
    with pytest.raises(DetectionError, match="needs detector.user_model.architecture"):
        TorchvisionDetector(DetectorConfig(backend="torchvision", model_path=small))
    with pytest.raises(DetectionError, match="does not fit ssdlite320_mobilenet_v3_large"):
        TorchvisionDetector(
            DetectorConfig(
                backend="torchvision", model_path=small, user_model={"architecture": arch}
            )
        )
    with pytest.raises(ConfigError, match="unknown torchvision detector 'yolo'"):
        TorchvisionDetector(
            DetectorConfig(
                backend="torchvision", model_path=small, user_model={"architecture": "yolo"}
            )
        )
    with pytest.raises(ConfigError, match="fixed input size"):
        build_model(arch, 3, min_size=100)
    with pytest.raises(WeightsFileError, match="has sha256"):
        TorchvisionDetector(
            DetectorConfig(backend="torchvision", model_path=small, user_model={"sha256": "f" * 64})
        )
