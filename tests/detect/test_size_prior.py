"""The per-category size prior in the world fit's depth posterior (`detect.size_prior`,
`sizing.size_prior`): it moves an ambiguous depth towards the category's typical size, leaves a
clear support cue in charge, applies only to categories with a row, and refuses a bad file naming
the row."""

from __future__ import annotations

import math
import re

import cv2
import numpy as np
import pytest

from visgrasp.camera import Camera
from visgrasp.config import ArucoConfig, SizingConfig
from visgrasp.detect.size_prior import SizePrior, SizePriorTable, load_size_priors
from visgrasp.detect.sizing import ArucoSizer, SupportPrior, depth_from_support
from visgrasp.detect.world_fit import WORLD_SHAPES
from visgrasp.errors import ConfigError
from visgrasp.records import MarkerPose
from visgrasp.sim.geometry import lathe_silhouette

from helpers import marker_record, upright_scene

CAM = Camera.paper_default()
DEFAULT_WEIGHT = SizingConfig().size_prior_weight


def _log_prior(category: str, w0: float, h0: float, weight: float = DEFAULT_WEIGHT):
    prior = load_size_priors().get(category)
    assert prior is not None
    return lambda s: weight * prior.log_density(s, w0, h0)


def _support(weight=0.75, other=(0.0, 30.0)):
    return SupportPrior((1.5, 5.0), other, weight)


def _below(d, d0=40.0, base=-30.0, marker_up=-25.0):
    return marker_up - base * d / d0


def test_every_world_category_has_a_sourced_row_with_a_wide_enough_spread():
    table = load_size_priors()
    for cat in sorted(set(WORLD_SHAPES) - {"book"}):
        p = table.get(cat)
        assert p is not None and p.source, cat
        assert p.width_log_sigma >= 0.25 and (p.height_log_sigma or 0.25) >= 0.25, cat
    assert table.get("book") is None  # no row: no prior


@pytest.mark.parametrize(
    ("w0", "h0", "direction"),
    [(14.0, 15.0, -1), (5.0, 6.0, +1)],  # a cup fitted too big / too small at the marker's range
)
def test_an_ambiguous_depth_moves_towards_the_categorys_typical_size(w0, h0, direction):
    # no support cue: the bound alone says 40 +- 5 cm; the prior says a cup is ~9 x 10 cm
    d_off, sd_off, _ = depth_from_support(40.0, -30.0, -25.0, 5.0, None)
    d_on, sd_on, note = depth_from_support(
        40.0, -30.0, -25.0, 5.0, None, log_size_prior=_log_prior("cup", w0, h0)
    )
    assert d_off == 40.0 and note is None
    assert direction * (d_on - 40.0) > 0.5
    assert 35.0 <= d_on <= 45.0  # never beyond the bound
    # the 1-sigma is the posterior's, the prior's effect included: narrower than the bound's
    assert sd_on < sd_off
    # with the table anywhere 0-30 cm below (the other range covering the whole bound) likewise
    d_amb, _, _ = depth_from_support(
        40.0, -30.0, -25.0, 5.0, _support(0.0), log_size_prior=_log_prior("cup", w0, h0)
    )
    assert direction * (d_amb - 40.0) > 0.5


def test_a_weight_of_zero_or_a_typical_object_leaves_the_depth_alone():
    base = depth_from_support(40.0, -30.0, -25.0, 5.0, _support())
    flat = depth_from_support(
        40.0, -30.0, -25.0, 5.0, _support(), log_size_prior=_log_prior("cup", 14.0, 15.0, 0.0)
    )
    assert flat[0] == pytest.approx(base[0]) and flat[1] == pytest.approx(base[1])
    # a cup of the prior's own median size is pulled neither way (against a flat posterior's
    # depth: the area's loss alone puts that a little nearer than 40 cm)
    flat_d, _, _ = depth_from_support(40.0, -30.0, -25.0, 5.0, None, log_size_prior=lambda s: 0 * s)
    d, _, _ = depth_from_support(
        40.0, -30.0, -25.0, 5.0, None, log_size_prior=_log_prior("cup", 9.0, 10.0)
    )
    assert d == pytest.approx(flat_d, abs=0.3)


@pytest.mark.parametrize(
    ("category", "w0", "h0"),
    [("bowl", 20.0, 8.0), ("cup", 4.0, 4.5), ("bottle", 4.0, 9.0), ("sports ball", 24.0, 24.0)],
)
def test_an_unusual_object_stays_where_a_clear_support_cue_puts_it(category, w0, h0):
    # the table 5 cm below the marker at d0: the resting range 1.5-5 cm is d in [35.3, 40]; an
    # unusually big bowl / small cup there must stay there, the prior only reweighing inside it
    without, _, _ = depth_from_support(40.0, -30.0, -25.0, 5.0, _support())
    d, sd, note = depth_from_support(
        40.0, -30.0, -25.0, 5.0, _support(), log_size_prior=_log_prior(category, w0, h0)
    )
    assert note is None
    assert 1.5 <= _below(d) <= 5.0, (category, d)
    # how far the prior pulls: under 1.5 cm of depth (under 4% of the size) at 40 cm
    assert abs(d - without) < 1.5
    assert sd < 10 / math.sqrt(12)


def _marker(tvec, up) -> MarkerPose:
    fwd = np.asarray(tvec, float) - (np.asarray(tvec) @ up) * up
    z = -fwd / np.linalg.norm(fwd)
    x = np.cross(up, z)
    rvec = cv2.Rodrigues(np.column_stack([x, np.cross(z, x), z]))[0].ravel()
    return marker_record(
        CAM, rvec, tvec, 40.0, world_up_cam=tuple(map(float, up)), world_up_source="imu"
    )


def _big_cup_scene():
    # a 16 cm wide cup beside the marker, its base 4 cm below it
    prof = np.array([[0, 0], [7.0, 0], [8.0, 11.0], [0, 11.0]])
    up, marker, base = upright_scene(35.0, 12.0, range_cm=55.0)
    return lathe_silhouette(prof, base, up, CAM), _marker(marker, up)


def test_measure_world_with_the_prior_on_an_ambiguous_scene_and_only_with_a_row(tmp_path):
    mask, mk = _big_cup_scene()
    no_cue = {"support_below_marker_cm": None}
    off = ArucoSizer(ArucoConfig(), CAM, SizingConfig(size_prior="off", **no_cue)).measure_world(
        mask, "cup", mk
    )
    on = ArucoSizer(ArucoConfig(), CAM, SizingConfig(size_prior="on", **no_cue)).measure_world(
        mask, "cup", mk
    )
    assert off.width_cm == pytest.approx(16.0, rel=0.05)
    assert on.width_cm < off.width_cm - 0.3  # pulled towards a cup's ~9 cm, within the bound
    assert on.width_cm > off.width_cm * (1 - 5.0 / off.depth_cm) - 0.05
    assert on.width_std_cm < off.width_std_cm  # the prior narrowed the depth's spread
    # a file without a cup row: no prior for cups, the same size as with the prior off
    f = tmp_path / "priors.toml"
    f.write_text('[bowl]\nwidth_cm = 15.0\nwidth_log_sigma = 0.3\nsource = "test"\n')
    sizer = ArucoSizer(
        ArucoConfig(), CAM, SizingConfig(size_prior="on", size_prior_file=str(f), **no_cue)
    )
    assert sizer.size_prior_for("cup") is None and sizer.size_prior_for("bowl") is not None
    same = sizer.measure_world(mask, "cup", mk)
    assert same.width_cm == pytest.approx(off.width_cm) and same.depth_cm == off.depth_cm
    # off: no table read at all
    assert ArucoSizer(ArucoConfig(), CAM, SizingConfig(size_prior="off")).size_priors is None


@pytest.mark.parametrize(
    ("row", "needle"),
    [
        ('["wine glass"]\nwidth_cm = -7.5\nwidth_log_sigma = 0.3\n', "'wine glass'"),
        ("[cup]\nwidth_cm = 9.0\n", "'cup' needs width_cm and width_log_sigma"),
        ("[cup]\nwidth_cm = 9.0\nwidth_log_sigma = 0.01\n", "'cup': width_log_sigma"),
        ('[cup]\nwidth_cm = "big"\nwidth_log_sigma = 0.3\n', "'cup': width_cm must be a number"),
        ("[cup]\nwidth_cm = 9.0\nwidth_log_sigma = 0.3\nheight_cm = 10.0\n", "'cup'"),
        ("[cup]\nwidth_cm = 9.0\nwidth_log_sigma = 0.3\ndiameter = 3\n", "unknown field"),
        ("cup = 3\n", "'cup' must be a table"),
        ("[cup\n", "cannot parse"),
    ],
)
def test_a_bad_prior_file_is_refused_naming_the_row(tmp_path, row, needle):
    f = tmp_path / "bad.toml"
    f.write_text(row)
    with pytest.raises(ConfigError, match=re.escape(needle)):
        SizePriorTable.load(f)
    with pytest.raises(ConfigError, match=re.escape(needle)):  # at the sizer's construction
        ArucoSizer(ArucoConfig(), CAM, SizingConfig(size_prior="on", size_prior_file=str(f)))


def test_a_missing_prior_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        SizePriorTable.load(tmp_path / "none.toml")


def test_the_log_density_counts_width_and_height_and_peaks_at_the_medians():
    p = SizePrior(9.0, 0.3, 10.0, 0.3)
    s = np.array([0.5, 1.0, 2.0])
    lp = p.log_density(s, 18.0, 20.0)  # twice the medians: the peak at scale 0.5
    assert int(np.argmax(lp)) == 0 and lp[0] == pytest.approx(0.0)
    only_w = SizePrior(9.0, 0.3)
    assert only_w.log_density(np.array([1.0]), 18.0, 20.0)[0] == pytest.approx(
        -0.5 * (math.log(2) / 0.3) ** 2
    )
