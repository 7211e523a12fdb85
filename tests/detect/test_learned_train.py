"""`visgrasp train detector`: end to end on a few committed FPV frames (1 epoch), views and their
boxes, old feature caches, and one-line errors for a missing or corrupt set folder."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from visgrasp.cli import main

FPV = Path(__file__).resolve().parents[1] / "data" / "fpv"


def _subset(dst: Path, indices: list[int]) -> Path:
    """An FPV set folder with a few of the committed frames."""
    data = json.loads((FPV / "annotations.json").read_text())
    data["images"] = [data["images"][i] for i in indices]
    dst.mkdir(parents=True)
    for im in data["images"]:
        shutil.copy(FPV / im["file"], dst / im["file"])
    (dst / "annotations.json").write_text(json.dumps(data))
    return dst


def test_views_keep_the_objects_inside_each_crop():
    from visgrasp.eval.dataset import load_dataset
    from visgrasp.eval.detector_train import make_views

    ds = load_dataset(FPV)
    ann = ds[0]
    img = ds.load_image(ann)
    views = make_views(img, ann, np.random.default_rng(0), 5)
    assert [k for _, _, k in views] == ["roi", "full", "zoom", "roi_jitter", "roi_jitter"]
    no_full = make_views(img, ann, np.random.default_rng(0), 3, full_view=False)
    assert [k for _, _, k in no_full] == ["roi", "zoom", "roi_jitter"]
    for crop, boxes, _ in views:
        h, w = crop.shape[:2]
        for _, (x0, y0, x1, y1) in boxes:
            assert 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h
    # the whole frame (flipped or not) keeps every annotated object of the head's classes
    from visgrasp.detect.learned import CLASSES

    assert len(views[1][1]) == sum(o.category in CLASSES for o in ann.objects)


@pytest.mark.slow
def test_train_detector_end_to_end_on_a_tiny_set(tmp_path, capsys, monkeypatch):
    pytest.importorskip("torch")
    pytest.importorskip("efficientnet_lite_pytorch")
    monkeypatch.setenv("VISGRASP_CACHE_DIR", str(tmp_path / "cache"))
    tr = _subset(tmp_path / "train", [0, 1])
    va = _subset(tmp_path / "val", [2])
    out = tmp_path / "head.pt"
    argv = ["train", "detector", str(tr), "--val", str(va), "--out", str(out)]
    argv += ["--epochs", "1", "--batch", "2", "--views", "2", "--quiet"]
    assert main([*argv, "--cache-dir", str(tmp_path / "feats")]) == 0
    assert "validation views 2" in capsys.readouterr().out
    metrics = json.loads(out.with_suffix(".metrics.json").read_text())
    assert metrics["meta"]["n_train_views"] == 4 and len(metrics["history"]) == 1
    assert len(list((tmp_path / "feats").glob("feat_*.pt"))) == 2  # features kept for a rerun

    # the head it wrote runs as the pipeline's learned detector
    from visgrasp.config import DetectorConfig
    from visgrasp.detect.learned import LearnedFpvDetector
    from visgrasp.eval.dataset import load_dataset

    det = LearnedFpvDetector(
        DetectorConfig(learned_threshold=0.0, learned_backend="torch"), weights_path=out
    )
    dets = det.detect(load_dataset(va).load_image(0))
    assert all(0.0 <= d.score <= 1.0 for d in dets)

    # a second run starts from the first head and reuses the cached features
    out2 = tmp_path / "head2.pt"
    argv2 = [a if a != str(out) else str(out2) for a in argv]
    assert main([*argv2, "--init", str(out), "--cache-dir", str(tmp_path / "feats")]) == 0
    assert json.loads(out2.with_suffix(".metrics.json").read_text())["meta"]["init"] == "head.pt"


def test_missing_set_folder_is_one_line_naming_it(tmp_path, capsys):
    missing = tmp_path / "nope"
    code = main(["train", "detector", str(missing), "--val", str(missing), "--out", "x.pt"])
    err = capsys.readouterr().err.strip()
    assert code != 0
    assert len(err.splitlines()) == 1 and str(missing) in err and "not found" in err


def test_corrupt_set_folder_is_one_line_naming_it(tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "annotations.json").write_text("{not json")
    good = _subset(tmp_path / "good", [0])
    code = main(["train", "detector", str(good), "--val", str(bad), "--out", "x.pt"])
    err = capsys.readouterr().err.strip()
    assert code != 0
    assert len(err.splitlines()) == 1 and "annotations.json" in err and str(bad) in err


def test_old_feature_caches_get_their_view_kinds(tmp_path):
    torch = pytest.importorskip("torch")
    from visgrasp.detect.learned import CLASSES
    from visgrasp.eval.detector_train import load_features

    def item(f):
        return {"f8": torch.zeros(1), "f16": torch.zeros(1), "file": f}

    p = tmp_path / "old.pt"
    items = [item("a"), item("a"), item("a"), item("b"), item("b")]
    torch.save({"items": items, "classes": list(CLASSES)}, p)
    assert [it["view"] for it in load_features(p)] == ["roi", "full", "zoom", "roi", "full"]
    (tmp_path / "junk.pt").write_bytes(b"junk")
    from visgrasp.errors import DatasetError

    with pytest.raises(DatasetError, match="junk.pt"):
        load_features(tmp_path / "junk.pt")
