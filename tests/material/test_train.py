"""Training on a tiny generated ImageFolder: the loss falls, outputs are written, errors are clear.
Uses the tiny backbone from scratch at 64 px, so a run takes a few seconds on 2 cores."""

from __future__ import annotations

import json

import numpy as np
import pytest

from visgrasp.cli import main
from visgrasp.errors import DatasetError, MaterialError
from visgrasp.material import train as T
from visgrasp.material.classifier import MaterialClassifier

pytest.importorskip("torch")


def tiny_cfg(**kw):
    base = dict(
        backbone="tiny",
        init="none",
        train_stages=-1,
        epochs=6,
        views=2,
        batch_size=16,
        lr=3e-3,
        lr_backbone=3e-3,
        progress=False,
        half=False,
    )
    base.update(kw)
    return T.TrainConfig(**base)


def test_a_few_epochs_lower_the_loss_and_write_outputs(tiny_folder, tmp_path):
    out = tmp_path / "tiny.pt"
    res = T.train(tiny_folder, out, tiny_cfg())
    hist = res["history"]
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]
    assert min(h["val_loss"] for h in hist) < hist[0]["val_loss"]
    assert res["test"]["accuracy"] > 0.7  # stripes vs. blobs is easy
    assert set(res["test"]["per_class"]) == {"blobs", "stripes"}
    assert res["temperature"] > 0
    assert out.is_file() and out.with_suffix(".confusion.png").is_file()
    saved = json.loads(out.with_suffix(".metrics.json").read_text())
    assert saved["sha256"] == res["sha256"]
    clf = MaterialClassifier.from_checkpoint(out)
    assert clf.classes == ["blobs", "stripes"] and clf.temperature == pytest.approx(
        res["temperature"]
    )


def test_transfer_from_a_previous_checkpoint(tiny_folder, tmp_path):
    first = tmp_path / "a.pt"
    T.train(tiny_folder, first, tiny_cfg(epochs=2))
    res = T.train(
        tiny_folder, tmp_path / "b.pt", tiny_cfg(epochs=1, init=str(first), train_stages=0)
    )
    assert res["history"][0]["val_loss"] < 0.69  # starts from trained weights, not from chance


def test_early_stopping_after_patience(tiny_folder, tmp_path):
    res = T.train(
        tiny_folder, tmp_path / "c.pt", tiny_cfg(epochs=50, patience=1, lr=0.0, lr_backbone=0.0)
    )
    assert res["epochs_run"] == 2  # no change in val loss -> stop one epoch after the first


def test_label_smoothing_mixup_and_short_epochs_still_learn(tiny_folder, tmp_path):
    res = T.train(
        tiny_folder,
        tmp_path / "m.pt",
        tiny_cfg(epochs=8, label_smoothing=0.1, mixup=0.4, epoch_views=32),
    )
    hist = res["history"]
    assert res["steps"] <= 8 * 2  # 32 views a batch of 16 -> two steps per epoch
    assert min(h["val_loss"] for h in hist) < hist[0]["val_loss"]
    assert res["test"]["accuracy"] > 0.7


def test_flat_folder_is_split_stratified(tiny_folder):
    classes, splits = T.discover(
        tiny_folder / "train", tiny_cfg(val_fraction=0.25, test_fraction=0.25)
    )
    assert classes == ["blobs", "stripes"]
    assert [len(splits[s]) for s in ("train", "val", "test")] == [24, 12, 12]
    paths = [set(p for p, _ in splits[s]) for s in ("train", "val", "test")]
    assert not (paths[0] & paths[1]) and not (paths[0] & paths[2]) and not (paths[1] & paths[2])


@pytest.mark.parametrize(
    "make, msg",
    [
        (lambda r: r / "missing", "not found"),
        (lambda r: (r / "x").mkdir() or r / "x", "at least 2 class"),
        (lambda r: ((r / "y" / "val" / "a").mkdir(parents=True)) or r / "y", "no train/ folder"),
    ],
)
def test_dataset_errors(tmp_path, make, msg):
    with pytest.raises(DatasetError, match=msg):
        T.discover(make(tmp_path), tiny_cfg())


def test_fit_temperature_recovers_a_known_scale():
    rng = np.random.default_rng(0)
    true_logits = rng.normal(0, 2, (4000, 4))
    y = np.array([rng.choice(4, p=p) for p in T.softmax(true_logits)])
    assert T.fit_temperature(true_logits * 3.0, y) == pytest.approx(3.0, rel=0.1)


def test_vector_scaling_recovers_per_class_scales_and_biases():
    rng = np.random.default_rng(1)
    true_logits = rng.normal(0, 2, (3000, 4))
    y = np.array([rng.choice(4, p=p) for p in T.softmax(true_logits)])
    seen = true_logits * np.array([3.0, 1.0, 2.0, 1.0]) + np.array([2.0, 0.0, -1.0, 0.0])
    w, b = T.fit_vector_scaling(seen, y)
    fixed = seen * w + b
    # the fitted map undoes the distortion up to a common shift of the logits
    assert np.allclose(w, [1 / 3, 1.0, 0.5, 1.0], rtol=0.15)
    assert np.allclose(T.softmax(fixed), T.softmax(true_logits), atol=0.05)
    assert T._nll(fixed, y) < T._nll(seen / T.fit_temperature(seen, y), y) - 0.05
    choice = T.choose_calibration(seen, y)
    assert choice["choice"] == "vector"
    assert choice["vector"]["cv_nll"] < choice["temperature"]["cv_nll"]


def test_cross_validation_keeps_temperature_when_one_scale_is_the_truth():
    rng = np.random.default_rng(2)
    true_logits = rng.normal(0, 2, (120, 5))
    y = np.array([rng.choice(5, p=p) for p in T.softmax(true_logits)])
    out = T.choose_calibration(true_logits * 2.0, y)
    # few rows: the ten-parameter map cannot beat one temperature on held-out rows
    assert out["choice"] == "temperature"
    assert set(out["temperature"]) == {"cv_nll", "cv_ece", "cv_mean_class_accuracy"}


def test_vector_calibration_is_folded_into_the_head(tiny_folder, tmp_path):
    res_t = T.train(tiny_folder, tmp_path / "t.pt", tiny_cfg(epochs=2))
    res_v = T.train(tiny_folder, tmp_path / "v.pt", tiny_cfg(epochs=2, calibration="vector"))
    assert res_t["calibration"]["used"] == "temperature" and res_t["temperature"] != 1.0
    assert res_v["calibration"]["used"] == "vector" and res_v["temperature"] == 1.0
    assert len(res_v["calibration"]["scale"]) == len(res_v["calibration"]["bias"]) == 2
    # same training (same seed), so the two differ only in the calibration of the val logits
    assert res_v["val"]["nll"] <= res_t["val"]["nll"] + 1e-3
    clf = MaterialClassifier.from_checkpoint(tmp_path / "v.pt")
    assert clf.temperature == 1.0
    with pytest.raises(Exception, match="calibration must be"):
        T.train(tiny_folder, tmp_path / "x.pt", tiny_cfg(epochs=1, calibration="platt"))


def test_metrics_per_class():
    probs = np.array([[0.9, 0.1], [0.2, 0.8], [0.6, 0.4], [0.3, 0.7]])
    m = T.metrics(probs, np.array([0, 1, 1, 1]), ["a", "b"])
    assert m["accuracy"] == 0.75 and m["confusion"] == [[1, 0], [1, 2]]
    assert m["per_class"]["a"]["precision"] == 0.5 and m["per_class"]["b"][
        "recall"
    ] == pytest.approx(2 / 3)


def test_cli_train_material(tiny_folder, tmp_path, capsys):
    out = tmp_path / "cli.pt"
    rc = main(
        [
            "train",
            "material",
            str(tiny_folder),
            "--out",
            str(out),
            "--backbone",
            "tiny",
            "--init",
            "none",
            "--train-stages",
            "-1",
            "--epochs",
            "2",
            "--views",
            "1",
            "--quiet",
        ]
    )
    assert rc == 0 and out.is_file()
    assert "sha256" in capsys.readouterr().out


@pytest.mark.parametrize(
    "extra, msg",
    [
        (["--epochs", "0"], "--epochs must be >= 1"),
        (["--init", "nope.pt"], "--init must be"),
        (["--label-smoothing", "1.0"], "--label-smoothing must be in [0, 1)"),
        (["--mixup", "-1"], "--mixup must be >= 0"),
        (["--epoch-views", "0"], "--epoch-views must be >= 1"),
        (["--glare", "1.5"], "--glare must be in [0, 1]"),
        (["--class-views", "blobs"], "--class-views takes CLASS=N"),
        (["--class-views", "blobs=0"], "--class-views takes CLASS=N"),
        (["--average-with", "nope.pt"], "--average-with: no checkpoint file 'nope.pt'"),
    ],
)
def test_cli_user_errors_are_one_line(tiny_folder, tmp_path, capsys, extra, msg):
    rc = main(["train", "material", str(tiny_folder), "--out", str(tmp_path / "x.pt"), *extra])
    assert rc == 2 and msg in capsys.readouterr().err


def test_cli_missing_data_dir(tmp_path, capsys):
    rc = main(
        [
            "train",
            "material",
            str(tmp_path / "none"),
            "--out",
            str(tmp_path / "x.pt"),
            "--backbone",
            "tiny",
            "--init",
            "none",
            "--quiet",
        ]
    )
    assert rc == 2 and "training data folder not found" in capsys.readouterr().err


def test_class_views_override_the_views_of_a_named_class(tiny_folder, tmp_path):
    res = T.train(
        tiny_folder, tmp_path / "cv.pt", tiny_cfg(epochs=1, views=1, class_views={"blobs": 3})
    )
    assert res["views_per_class"] == {"blobs": 3, "stripes": 1}
    with pytest.raises(MaterialError, match="'wood', not one of the classes"):
        T.train(tiny_folder, tmp_path / "x.pt", tiny_cfg(epochs=1, class_views={"wood": 2}))


def _bn_stats(path):
    from visgrasp.material import checkpoint as ckpt

    state, _ = ckpt.load(path)
    return {k: v.float() for k, v in state.items() if k.endswith(("running_mean", "running_var"))}


def test_freeze_bn_keeps_the_batch_norm_statistics(tiny_folder, tmp_path):
    import torch

    T.train(tiny_folder, tmp_path / "f.pt", tiny_cfg(epochs=2, freeze_bn=True))
    T.train(tiny_folder, tmp_path / "m.pt", tiny_cfg(epochs=2))
    frozen, moved = _bn_stats(tmp_path / "f.pt"), _bn_stats(tmp_path / "m.pt")
    assert frozen and set(frozen) == set(moved)
    for k, v in frozen.items():  # init="none": BN starts at mean 0, variance 1
        assert torch.equal(v, torch.zeros_like(v) if "mean" in k else torch.ones_like(v)), k
    assert any(not torch.equal(moved[k], frozen[k]) for k in frozen)


def test_glare_probability_brightens_dark_views():
    dark = np.full((96, 96, 3), 30, np.uint8)
    means = {
        g: sum(float(T.augment(dark, np.random.default_rng(s), glare=g).mean()) for s in range(20))
        for g in (0.0, 1.0)
    }
    assert means[1.0] > means[0.0] + 20 * 1.0


def test_cache_parts_are_reused_and_can_be_filled_separately(tiny_folder, tmp_path):
    cache = tmp_path / "cache"
    res = T.train(
        tiny_folder, tmp_path / "e.pt", tiny_cfg(cache_dir=str(cache), encode_parts=("va",))
    )
    assert res["encoded"] == ["xva", "yva"] and len(list(cache.glob("features-va-*.pt"))) == 1
    cfg = tiny_cfg(epochs=1, cache_dir=str(cache))
    T.train(tiny_folder, tmp_path / "a.pt", cfg)
    assert any("(va) from the cache" in m for m in cfg.log)
    assert not any("(r) from the cache" in m for m in cfg.log)
    again = tiny_cfg(epochs=1, cache_dir=str(cache))
    T.train(tiny_folder, tmp_path / "b.pt", again)
    assert all(any(f"({p}) from the cache" in m for m in again.log) for p in ("r", "va", "te"))
    glare = tiny_cfg(epochs=1, cache_dir=str(cache), glare=0.9)
    T.train(tiny_folder, tmp_path / "c.pt", glare)
    assert not any("from the cache" in m for m in glare.log)  # another augmentation: new keys


def test_average_with_makes_the_mean_of_two_tails_and_refuses_other_starts(tiny_folder, tmp_path):
    import torch

    from visgrasp.material import checkpoint as ckpt

    one = dict(train_stages=1, epochs=2)
    a = T.train(tiny_folder, tmp_path / "a.pt", tiny_cfg(lr=1e-2, lr_backbone=1e-2, **one))
    T.train(tiny_folder, tmp_path / "b.pt", tiny_cfg(**one))
    res = T.train(
        tiny_folder, tmp_path / "ab.pt", tiny_cfg(average_with=[str(tmp_path / "a.pt")], **one)
    )
    assert res["averaged"]["with"][0]["sha256"] == a["sha256"]
    assert set(res["averaged"]) == {"with", "val_loss_before", "val_loss_after"}
    sa, sb, sab = (ckpt.load(tmp_path / f"{n}.pt")[0] for n in ("a", "b", "ab"))
    tail = [k for k in sab if k.startswith(("stages.2.", "fc.")) and sab[k].is_floating_point()]
    assert tail and any(not torch.allclose(sa[k], sb[k]) for k in tail)  # two different tails
    for k in tail:
        assert torch.allclose(sab[k], (sa[k] + sb[k]) / 2, atol=1e-6), k
    for k in sab:  # the frozen prefix is untouched
        if not k.startswith(("stages.2.", "fc.")):
            assert torch.equal(sab[k], sb[k]), k
    assert "tail averaged with sha256 " + a["sha256"] in ckpt.load(tmp_path / "ab.pt")[1].data
    # a network trained deeper (its prefix moved) is not a fine-tune of the same start
    T.train(tiny_folder, tmp_path / "deep.pt", tiny_cfg(epochs=1))
    with pytest.raises(MaterialError, match="frozen tensor 'stages.0"):
        T.train(
            tiny_folder,
            tmp_path / "x.pt",
            tiny_cfg(average_with=[str(tmp_path / "deep.pt")], **one),
        )
