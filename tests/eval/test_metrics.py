"""Golden cases of the paper's measures: R_s (Eq. 23), mAP@0.5 with one-to-one matching, MAPE.

Table 3 of the paper must give its printed mean of 26.86%.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from visgrasp.errors import VisgraspError
from visgrasp.eval.metrics import (
    PAPER_TABLE3,
    Box,
    confusion_matrix,
    detection_rate,
    iou,
    mad,
    mape_pct,
    match_one_to_one,
    mean_average_precision,
    size_area_ape_pct,
)


def test_table3_mape_is_26_86():
    apes = [size_area_ape_pct((tw, th), (pw, ph)) for _, tw, th, pw, ph in PAPER_TABLE3]
    assert len(apes) == 15
    assert round(float(np.mean(apes)), 2) == 26.86


@pytest.mark.parametrize(
    ("row", "printed"),
    [
        (r, p)
        for r, p in zip(
            PAPER_TABLE3,
            [45.4, 20, 5.8, 12.5, 28.3, 5.6, 49.9, 60, 12.7, 30, 15.9, 28.7, 30.8, 44.5, 12.5],
            strict=True,
        )
    ],
)
def test_table3_rows(row, printed):
    _, tw, th, pw, ph = row
    assert size_area_ape_pct((tw, th), (pw, ph)) == pytest.approx(printed, abs=0.06)


@pytest.mark.parametrize(
    ("outcomes", "expected"),
    [
        (["tp"] * 30, 1.0),
        (["tp"] * 29 + ["fp"], (29 - 1) / 30),
        (["tp"] * 29 + ["miss"], 29 / 30),
        (["fp"] * 2, -1.0),
        (["tp", "fp", "miss", "miss"], 0.0),
    ],
)
def test_detection_rate(outcomes, expected):
    assert detection_rate(outcomes) == pytest.approx(expected)


def test_detection_rate_rejects_unknown_outcome_and_empty():
    with pytest.raises(VisgraspError):
        detection_rate(["tp", "hit"])
    assert math.isnan(detection_rate([]))


@pytest.mark.parametrize(
    ("a", "b", "expected"),
    [
        ((0, 0, 2, 2), (0, 0, 2, 2), 1.0),
        ((0, 0, 2, 2), (2, 0, 4, 2), 0.0),
        ((0, 0, 2, 2), (1, 1, 3, 3), 1 / 7),
    ],
)
def test_iou(a, b, expected):
    assert iou(a, b) == pytest.approx(expected)


def test_strict_one_to_one_matching():
    gt = [Box(0, "cup", (0, 0, 10, 10))]
    det = [
        Box(0, "cup", (0, 0, 10, 10), 0.9),
        Box(0, "cup", (0, 0, 10, 9.5), 0.8),
        Box(0, "bowl", (0, 0, 10, 10), 0.95),
    ]
    # the duplicate is a false positive, the wrong class never matches
    assert match_one_to_one(gt, det) == [0, None, None]


def test_map_perfect_and_with_errors():
    gt = [
        Box(0, "cup", (0, 0, 10, 10)),
        Box(1, "cup", (0, 0, 10, 10)),
        Box(1, "spoon", (20, 20, 30, 40)),
    ]
    perfect = [Box(b.image, b.category, b.bbox, 0.9) for b in gt]
    m, per = mean_average_precision(gt, perfect)
    assert m == 1.0 and per == {"cup": 1.0, "spoon": 1.0}
    # a high-scoring false positive of "cup" first: precision 0 at rank 1, then 1/2, 2/3
    fp = [*perfect, Box(0, "cup", (50, 50, 60, 60), 0.99)]
    m2, per2 = mean_average_precision(gt, fp)
    assert per2["cup"] == pytest.approx(0.5 * (2 / 3) + 0.5 * (2 / 3))
    assert per2["spoon"] == 1.0
    # a missed spoon: AP 0 for spoon
    m3, per3 = mean_average_precision(gt, perfect[:2])
    assert per3["spoon"] == 0.0 and m3 == pytest.approx(0.5)


def test_mape_and_mad():
    assert mape_pct([100, 200], [110, 150]) == pytest.approx((10 + 25) / 2)
    assert mad([100, 200], [110, 150]) == pytest.approx(30)
    assert math.isnan(mape_pct([], []))
    with pytest.raises(VisgraspError):
        mape_pct([0.0], [1.0])
    with pytest.raises(VisgraspError):
        mad([1.0], [])


def test_confusion_matrix():
    cm = confusion_matrix(
        ["glass", "glass", "metal"], ["glass", "metal", "metal"], ["glass", "metal"]
    )
    assert cm.tolist() == [[1, 1], [0, 1]]
    with pytest.raises(VisgraspError):
        confusion_matrix(["stone"], ["glass"], ["glass"])
