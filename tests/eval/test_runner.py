"""`visgrasp eval` end to end on the committed FPV set and on hand-built cases: outcomes, measures, CLI.

The oracle detector isolates sizing and weight; a tampered target box must turn a TP into an FP.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from visgrasp.cli import main
from visgrasp.eval.dataset import load_dataset
from visgrasp.eval.runner import evaluate


def test_fixtures(fpv_set, fpv_sample):
    assert len(fpv_set) == 30
    assert fpv_sample.image_bgr.shape == (720, 1280, 3)
    assert fpv_sample.target is not None and fpv_sample.target_mask.sum() > 100
    assert all(im.target is not None and im.marker is not None for im in fpv_set)


@pytest.fixture(scope="module")
def small_set(fpv_set, tmp_path_factory):
    """The first 6 images of the committed set as their own folder."""
    import shutil

    root = tmp_path_factory.mktemp("fpv6")
    ann = fpv_set.annotations.model_copy(update={"images": fpv_set.annotations.images[:6]})
    for im in ann.images:
        shutil.copy(fpv_set.image_path(im), root / im.file)
    (root / "annotations.json").write_text(ann.model_dump_json(exclude_none=True))
    return load_dataset(root)


@pytest.mark.parametrize("sizing", ["bbox", "mask"])
def test_oracle_eval(small_set, sizing):
    r = evaluate(small_set, "oracle", sizing, material="given")
    assert r["n_images"] == 6
    assert r["map50"] == 1.0  # the oracle's boxes are the truth
    assert r["material_accuracy"] is None and r["material_mode"] == "given from ground truth"
    n_tp = r["outcomes"].get("tp", 0)
    assert r["r_s"] == pytest.approx((n_tp - r["outcomes"].get("fp", 0)) / 6)
    assert n_tp >= 5  # every image has a readable marker and the target beside it
    assert r["size_mape_pct"] is not None and r["weight_mape_pct"] is not None
    assert set(r["latency_ms"]) >= {"marker", "detect", "target", "size", "weight", "total"}
    rows = [i for i in r["images"] if i["size_ape_pct"] is not None]
    assert r["size_mape_pct"] == pytest.approx(np.mean([i["size_ape_pct"] for i in rows]))


def test_mask_sizing_beats_bbox_on_committed_set(small_set):
    bbox = evaluate(small_set, "oracle", "bbox", material="given")
    mask = evaluate(small_set, "oracle", "mask", material="given")
    assert mask["size_mape_pct"] < bbox["size_mape_pct"]


def test_wrong_target_is_a_false_positive(small_set, tmp_path):
    """Declare a distractor the target: the pipeline still picks the object beside the marker,
    which is now the wrong one, so the image is a false positive and R_s = (0 - 1)/1."""
    import shutil

    ann = small_set.annotations
    im0 = next(im for im in ann.images if len(im.objects) >= 2)
    t = im0.target_index
    other = next(j for j in range(len(im0.objects)) if j != t)
    objs = list(im0.objects)
    objs[t] = objs[t].model_copy(update={"is_target": False})
    objs[other] = objs[other].model_copy(update={"is_target": True, "size_cm": (5.0, 5.0)})
    images = [im0.model_copy(update={"objects": objs})]
    shutil.copy(small_set.image_path(im0), tmp_path / im0.file)
    (tmp_path / "annotations.json").write_text(
        ann.model_copy(update={"images": images}).model_dump_json()
    )
    r = evaluate(load_dataset(tmp_path), "oracle", "bbox", material="given")
    assert r["outcomes"] == {"fp": 1} and r["r_s"] == -1.0
    assert r["images"][0]["reason"] == "wrong object"
    untouched = evaluate(load_dataset(small_set.root), "oracle", "bbox", material="given")
    row = next(i for i in untouched["images"] if i["file"] == im0.file)
    assert row["outcome"] == "tp"


def test_cli_eval_json_and_report(small_set, tmp_path, capsys):
    out = tmp_path / "report"
    code = main(
        [
            "eval",
            str(small_set.root),
            "--detector",
            "oracle",
            "--sizing",
            "mask",
            "--material",
            "given",
            "--json",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    for key in (
        "n_images",
        "r_s",
        "map50",
        "size_mape_pct",
        "weight_mape_pct",
        "weight_mad_g",
        "material_accuracy",
        "latency_ms",
    ):
        assert key in data
    assert "total" in data["latency_ms"] and data["n_images"] == 6
    assert (out / "report.md").read_text().startswith("# FPV evaluation")
    assert json.loads((out / "report.json").read_text())["n_images"] == 6
    assert any(p.suffix == ".png" for p in out.iterdir())


def test_cli_eval_sizes_as_the_pipeline_does_by_default(small_set, tmp_path, capsys):
    from visgrasp.config import SizingConfig

    out = tmp_path / "report"
    assert (
        main(
            [
                "eval",
                str(small_set.root),
                "--detector",
                "oracle",
                "--material",
                "given",
                "--limit",
                "1",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    report = json.loads((out / "report.json").read_text())
    assert report["sizing"] == SizingConfig().method == "mask"


def test_cli_eval_corrupt_set_names_file_and_field(small_set, tmp_path, capsys):
    import shutil

    for p in small_set.root.iterdir():
        shutil.copy(p, tmp_path / p.name)
    d = json.loads((tmp_path / "annotations.json").read_text())
    del d["images"][2]["objects"][0]["category"]
    (tmp_path / "annotations.json").write_text(json.dumps(d))
    assert main(["eval", str(tmp_path), "--no-progress"]) != 0
    err = capsys.readouterr().err
    assert "annotations.json" in err and "images[2].objects[0].category" in err
    (tmp_path / d["images"][4]["file"]).unlink()
    d["images"][2]["objects"][0]["category"] = "cup"
    (tmp_path / "annotations.json").write_text(json.dumps(d))
    assert main(["eval", str(tmp_path), "--no-progress"]) != 0
    assert "images[4].file" in capsys.readouterr().err


def test_eval_rejects_unknown_options(small_set):
    from visgrasp.errors import ConfigError

    with pytest.raises(ConfigError):
        evaluate(small_set, "yolo")
    with pytest.raises(ConfigError):
        evaluate(small_set, "oracle", "hull")
    assert math.isfinite(evaluate(small_set, "oracle", "bbox", material="given", limit=1)["r_s"])


def test_cli_export_coco(small_set, tmp_path):
    out = tmp_path / "coco.json"
    assert main(["eval", str(small_set.root), "--export-coco", str(out)]) == 0
    coco = json.loads(out.read_text())
    assert len(coco["images"]) == 6
    assert sum(len(im.objects) for im in small_set) == len(coco["annotations"])
    assert all("segmentation" in a for a in coco["annotations"])
