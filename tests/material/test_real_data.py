"""Real-photo folders: the deterministic grouped split, training on real + synthetic end to end,
and one-line errors for missing or corrupt data folders. Tiny images and the tiny backbone."""

from __future__ import annotations

import json

import numpy as np
import pytest

from visgrasp.cli import main
from visgrasp.material import train as T
from visgrasp.material.realdata import group_of, grouped_split, source_of

pytest.importorskip("torch")

CLASSES = ("ceramic", "glass", "metal", "plastic", "wood")


@pytest.mark.parametrize(
    "name, source, group",
    [
        ("trashnet_glass13.jpg", "trashnet", "trashnet_glass/1"),
        ("trashnet_glass19.jpg", "trashnet", "trashnet_glass/1"),
        ("trashnet_glass20.jpg", "trashnet", "trashnet_glass/2"),
        ("woodentify_rockler_cherry__20170923_162840.jpg", "woodentify", "woodentify/cherry"),
        ("woodentify_red_oak_sub__20170920_202743.jpg", "woodentify", "woodentify/red"),
        ("woodentify_red_oak_home_depot__20170920_202743.jpg", "woodentify", "woodentify/red"),
        ("fmd_glass_object_012_new.jpg", "fmd", "fmd_glass_object_012_new"),
        ("minc2500_ceramic_000002.jpg", "minc2500", "minc2500_ceramic_000002"),
        ("plain.png", "", "plain"),
    ],
)
def test_source_and_group(name, source, group):
    assert source_of(name) == source and group_of(name) == group


def _names():
    from pathlib import Path

    files = [Path(f"trashnet_metal{i}.jpg") for i in range(1, 101)]
    files += [Path(f"fmd_metal_moderate_{i:03d}_new.jpg") for i in range(40)]
    return files


def test_grouped_split_is_deterministic_disjoint_and_keeps_groups():
    files = _names()
    a = grouped_split(files, 0.15, 0.2)
    b = grouped_split(list(reversed(files)), 0.15, 0.2)
    assert a == b  # depends on the names only, not their order
    sets = [set(a[s]) for s in ("train", "val", "test")]
    assert sum(len(x) for x in sets) == len(files) and not (
        sets[0] & sets[1] | sets[0] & sets[2] | sets[1] & sets[2]
    )
    for s in ("train", "val", "test"):
        srcs = {source_of(f) for f in a[s]}
        assert srcs == {"trashnet", "fmd"}  # every source in every split
    where = {f: s for s in a for f in a[s]}
    for f in files:  # a TrashNet block of ten never straddles two splits
        assert len({where[g] for g in files if group_of(g) == group_of(f)}) == 1
    assert len(a["test"]) == pytest.approx(0.2 * len(files), abs=10)


def test_a_single_group_stays_in_train():
    from pathlib import Path

    files = [Path(f"woodentify_cs_sycamore__2017_{i}.jpg") for i in range(5)]
    assert grouped_split(files, 0.2, 0.2) == {"train": sorted(files), "val": [], "test": []}


def _write_real(root, n=12, size=40, corrupt=False):
    """A flat <class>/SOURCE_*.jpg folder of textures that differ per class."""
    import cv2

    from visgrasp.sim.textures import render_texture

    for c in CLASSES:
        d = root / c
        d.mkdir(parents=True)
        for i in range(n):
            img = cv2.cvtColor(render_texture(c, 1000 + i, (size, size)), cv2.COLOR_RGB2BGR)
            src = "woodentify" if c == "wood" else ("minc2500" if c == "ceramic" else "fmd")
            name = f"{src}_{c}_{i:03d}.jpg" if c != "wood" else f"woodentify_b{i % 4}__{i}.jpg"
            cv2.imwrite(str(d / name), img)
    if corrupt:
        (root / "glass" / "fmd_glass_999.jpg").write_bytes(b"not a jpeg at all")
    return root


@pytest.fixture
def real_and_synthetic(tmp_path):
    pytest.importorskip("visgrasp.sim.textures")
    from visgrasp.sim.material_set import MaterialSetRecipe, generate

    real = _write_real(tmp_path / "real")
    generate(
        tmp_path / "synth", MaterialSetRecipe(train_seeds=2, val_seeds=1, test_seeds=0, size=32)
    )
    return real, tmp_path / "synth"


def test_train_command_end_to_end_on_real_plus_synthetic(real_and_synthetic, tmp_path, capsys):
    real, synth = real_and_synthetic
    out = tmp_path / "m.pt"
    rc = main(
        [
            "train",
            "material",
            str(real),
            "--synthetic",
            str(synth),
            "--out",
            str(out),
            "--backbone",
            "tiny",
            "--init",
            "none",
            "--train-stages",
            "-1",
            "--epochs",
            "1",
            "--views",
            "1",
            "--max-views",
            "3",
            "--cache-dir",
            str(tmp_path / "cache"),
        ]
    )
    assert rc == 0 and out.is_file()
    captured = capsys.readouterr()
    assert "epoch   1" in captured.err  # progress lines
    assert "mean per class" in captured.out and "sha256" in captured.out
    res = json.loads(out.with_suffix(".metrics.json").read_text())
    assert set(res["split"]) == {"train", "val", "test"}
    assert res["views_per_class"]["wood"] >= res["views_per_class"]["glass"]
    assert set(res["test_per_source"]) <= {"fmd", "minc2500", "woodentify"}
    assert "synthetic_val" in res and res["synthetic_val"]["n"] == 10
    assert list((tmp_path / "cache").glob("features-*.pt"))  # the frozen-trunk cache was kept


def test_training_reuses_the_cache_with_frozen_stages_in_between(real_and_synthetic, tmp_path):
    real, synth = real_and_synthetic
    cfg = dict(
        backbone="tiny",
        init="none",
        epochs=2,
        views=1,
        synthetic=[str(synth)],
        progress=False,
        half=False,
        cache_stages=2,
        cache_dir=str(tmp_path / "c"),
    )
    a = T.train(real, tmp_path / "a.pt", T.TrainConfig(train_stages=0, **cfg))
    first = sorted((tmp_path / "c").glob("*.pt"))
    # one file per part: real train, synthetic train, real val, synthetic val, real test
    assert sorted(f.name.split("-")[1] for f in first) == ["r", "s", "sv", "te", "va"]
    b_cfg = T.TrainConfig(train_stages=1, **cfg)
    b = T.train(real, tmp_path / "b.pt", b_cfg)
    assert sorted((tmp_path / "c").glob("*.pt")) == first  # the second run used the same cache
    assert sum("from the cache" in m for m in b_cfg.log) == 5
    assert a["history"] and b["history"]
    assert b["sha256"] != a["sha256"]


def test_sample_weights_balance_classes_and_domains():
    y = np.array([0] * 90 + [1] * 10 + [1] * 100)
    real = np.array([True] * 100 + [False] * 100)
    w = T.sample_weights(y, real, 2, real_share=0.5)
    assert w[y == 0].sum() == pytest.approx(0.5) and w[y == 1].sum() == pytest.approx(0.5)
    assert w[(y == 1) & real].sum() == pytest.approx(0.25)


def test_views_per_class_favour_the_scarce_class():
    items = [(None, 0)] * 100 + [(None, 1)] * 100 + [(None, 2)] * 10
    assert T._views_per_class(items, 3, 2, 12) == [2, 2, 12]
    assert T._views_per_class(items, 3, 2, 2) == [2, 2, 2]


@pytest.mark.parametrize(
    "make, msg",
    [
        (lambda r: r / "missing", "training data folder not found"),
        (lambda r: (r / "f.txt").write_text("x") and r / "f.txt", "is not a folder"),
        (lambda r: (r / "e").mkdir() or r / "e", "at least 2 class folders"),
    ],
)
def test_cli_bad_data_folder_is_one_line(tmp_path, capsys, make, msg):
    path = make(tmp_path)
    rc = main(
        [
            "train",
            "material",
            str(path),
            "--out",
            str(tmp_path / "x.pt"),
            "--backbone",
            "tiny",
            "--init",
            "none",
            "--quiet",
        ]
    )
    err = capsys.readouterr().err.strip()
    assert rc == 2 and msg in err and str(path) in err and len(err.splitlines()) == 1


def test_cli_corrupt_photo_is_one_line_naming_it(tmp_path, capsys):
    real = _write_real(tmp_path / "real", n=6, corrupt=True)
    rc = main(
        [
            "train",
            "material",
            str(real),
            "--out",
            str(tmp_path / "x.pt"),
            "--backbone",
            "tiny",
            "--init",
            "none",
            "--train-stages",
            "-1",
            "--epochs",
            "1",
            "--views",
            "1",
            "--quiet",
        ]
    )
    err = capsys.readouterr().err.strip()
    assert (
        rc == 2
        and "cannot read image" in err
        and "fmd_glass_999.jpg" in err
        and len(err.splitlines()) == 1
    )


def test_cli_bad_synthetic_folder_is_one_line(tmp_path, capsys):
    real = _write_real(tmp_path / "real", n=6)
    (tmp_path / "s").mkdir()
    rc = main(
        [
            "train",
            "material",
            str(real),
            "--synthetic",
            str(tmp_path / "s"),
            "--out",
            str(tmp_path / "x.pt"),
            "--backbone",
            "tiny",
            "--init",
            "none",
            "--quiet",
        ]
    )
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "has no train/ folder" in err and len(err.splitlines()) == 1
