"""FPV dataset writer, reader and COCO export; corrupt or partial folders fail naming file and field.

Each corruption case edits a freshly written set and checks the DatasetError message.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from visgrasp.camera import Camera
from visgrasp.errors import DatasetError
from visgrasp.eval.dataset import (
    ANNOTATIONS,
    DatasetWriter,
    MarkerTruth,
    ObjectAnn,
    load_dataset,
    to_coco,
)
from visgrasp.records import MaskRLE

W, H = 64, 48


def _write(root, n=2):
    cam = Camera(60.0, 60.0, 32.0, 24.0, W, H)
    wr = DatasetWriter(root, cam)
    for i in range(n):
        img = np.full((H, W, 3), 40 * i, np.uint8)
        m = np.zeros((H, W), bool)
        m[10:20, 5:25] = True
        objs = [
            ObjectAnn(
                category="cup",
                material="glass",
                bbox_xyxy=(5, 10, 25, 20),
                mask_rle=MaskRLE.encode(m),
                size_cm=(8.0, 10.0),
                weight_g=250.0,
                is_target=True,
            ),
            ObjectAnn(category="spoon", material="metal", bbox_xyxy=(40, 5, 60, 12)),
        ]
        marker = MarkerTruth(
            rvec=(0, 0, 0), tvec_cm=(1, 2, 40), corners_px=((30, 20), (34, 20), (34, 24), (30, 24))
        )
        wr.add(img, objs, marker, scene={"seed": i})
    wr.close()
    return root


def test_roundtrip(tmp_path):
    ds = load_dataset(_write(tmp_path / "set"))
    assert len(ds) == 2
    im = ds[1]
    assert im.target.category == "cup" and im.target_index == 0
    assert ds.load_image(im).shape == (H, W, 3)
    assert ds.object_mask(im, im.objects[0]).sum() == 200
    assert ds.object_mask(im, im.objects[1]) is None
    assert ds.camera.fx == 60.0 and ds.marker.side_cm == 2.0


def test_coco_export(tmp_path):
    coco = to_coco(load_dataset(_write(tmp_path / "set")))
    assert [c["name"] for c in coco["categories"]] == ["cup", "spoon"]
    a = coco["annotations"][0]
    assert a["bbox"] == [5, 10, 20, 10] and a["area"] == 200
    assert sum(a["segmentation"]["counts"]) == W * H
    assert len(coco["images"]) == 2 and len(coco["annotations"]) == 4


def _edit(root, fn):
    p = root / ANNOTATIONS
    d = json.loads(p.read_text())
    fn(d)
    p.write_text(json.dumps(d))


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda d: d["images"][1]["objects"][0].pop("bbox_xyxy"), "images[1].objects[0].bbox_xyxy"),
        (
            lambda d: d["images"][0]["objects"][1].update(bbox_xyxy=[5, 5, 1, 9]),
            "images[0].objects[1].bbox_xyxy",
        ),
        (
            lambda d: d["images"][0]["objects"][0].update(weight_g=-3),
            "images[0].objects[0].weight_g",
        ),
        (lambda d: d["images"][0]["objects"][0].pop("size_cm"), "has no size_cm"),
        (lambda d: d["images"][0]["objects"][1].update(is_target=True), "at most one object"),
        (lambda d: d["images"][1].update(file="missing.jpg"), "images[1].file"),
        (
            lambda d: d["images"][0].update(width=100),
            "images[0]': Value error, objects[0].mask_rle is 48x64",
        ),
        (
            lambda d: (
                [o.pop("mask_rle", None) for o in d["images"][0]["objects"]]
                and d["images"][0].update(width=100)
            ),
            "images[0].width",
        ),
        (lambda d: d.pop("camera"), "'camera'"),
        (lambda d: d["camera"].update(fx="wide"), "camera.fx"),
        (
            lambda d: d["images"][0]["objects"][0].update(colour="red"),
            "images[0].objects[0].colour",
        ),
        (
            lambda d: d["images"][0]["objects"][0]["mask_rle"].update(height=10),
            "images[0].objects[0].mask_rle",
        ),
    ],
)
def test_corrupt_fields_named(tmp_path, edit, needle):
    root = _write(tmp_path / "set")
    _edit(root, edit)
    with pytest.raises(DatasetError) as exc:
        load_dataset(root)
    msg = str(exc.value)
    assert ANNOTATIONS in msg and needle in msg


def test_missing_folder_file_and_bad_json(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        load_dataset(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="annotations.json: file not found"):
        load_dataset(tmp_path / "empty")
    root = _write(tmp_path / "set")
    (root / ANNOTATIONS).write_text('{"images": [')
    with pytest.raises(DatasetError, match="annotations.json: not valid JSON"):
        load_dataset(root)


def test_unreadable_image_named(tmp_path):
    root = _write(tmp_path / "set")
    (root / "000001.jpg").write_bytes(b"not a jpeg")
    ds = load_dataset(root)
    with pytest.raises(DatasetError, match="000001.jpg"):
        ds.load_image(1)


def test_writer_rejects_bad_image(tmp_path):
    wr = DatasetWriter(tmp_path / "w", Camera(60.0, 60.0, 32.0, 24.0, W, H))
    with pytest.raises(DatasetError, match="HxWx3 uint8"):
        wr.add(np.zeros((H, W), np.uint8), [], None)
