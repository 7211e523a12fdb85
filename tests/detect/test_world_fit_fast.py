"""The world fit's fast paths give the reference paths' numbers: the stacked disc test (one
array per coordinate block, a per-cell table deciding most samples) against the one-coordinate-at-
a-time test, the axis search's early-stopping comparisons against finished bisections, and whole
fits with both on against both off, on hand-made silhouettes (a cup with a handle: the axis search
runs) and on a GrabCut mask of a committed FPV photo."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

import visgrasp.detect.world_fit as WF
from visgrasp.camera import Camera
from visgrasp.detect.world_fit import _Level, _SignedDistance, fit_upright, prepare_mask
from visgrasp.detect.world_geometry import DiscBatch, mask_box
from visgrasp.sim.geometry import lathe_silhouette

from helpers import upright_scene

CAM = Camera.paper_default()
CUP = np.array([[0, 0], [3.0, 0], [4.0, 9.0], [0, 9.0]])
BOTTLE = np.array([[0, 0], [3.5, 0], [3.5, 12.0], [1.2, 16.0], [1.2, 20.0], [0, 20.0]])


def _with_handle(mask: np.ndarray) -> np.ndarray:
    """A cup's silhouette with a handle on its right: a ring drawn beside the body."""
    x0, y0, x1, y1 = mask_box(mask)
    out = mask.astype(np.uint8).copy()
    centre = (x1 + (x1 - x0) // 8, (y0 + y1) // 2)
    axes = (max(4, (x1 - x0) // 4), max(6, (y1 - y0) // 4))
    cv2.ellipse(out, centre, axes, 0, 0, 360, 1, thickness=max(3, (x1 - x0) // 14))
    return out.astype(bool)


def _cases():
    up, marker, base = upright_scene(30.0, 9.0)
    cup = lathe_silhouette(CUP, base, up, CAM)
    up2, marker2, base2 = upright_scene(45.0, 6.0, range_cm=35.0)
    bottle = lathe_silhouette(BOTTLE, base2, up2, CAM)
    return {
        "cup": (cup, up, marker),
        "cup with a handle": (_with_handle(cup), up, marker),
        "bottle": (bottle, up2, marker2),
    }


def test_mask_box_is_the_box_of_the_pixels():
    rng = np.random.default_rng(3)
    for _ in range(20):
        m = np.zeros((90, 120), bool)
        pts = rng.integers(0, (90, 120), size=(int(rng.integers(1, 6)), 2))
        m[pts[:, 0], pts[:, 1]] = True
        rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
        assert mask_box(m) == (cols[0], rows[0], cols[-1] + 1, rows[-1] + 1)


def test_the_stacked_disc_test_decides_as_the_reference():
    mask, up, marker = _cases()["cup with a handle"]
    lv, sdf = _Level(up, marker), _SignedDistance(mask)
    rng = np.random.default_rng(0)
    alphas = np.array([0.1, 0.15, 0.2, 0.25])
    batch = DiscBatch(
        sdf, CAM, lv.e_u, lv.e1, lv.e2, alphas, lv.marker_range_cm / np.cos(alphas), 0.6
    )
    single = DiscBatch(sdf, CAM, lv.e_u, lv.e1, lv.e2, alphas[:1], batch.D[:1], 0.6)
    assert batch.stacked and single.stacked
    n = 600
    z = rng.uniform(-40.0, 5.0, n)
    # radii from inside the cup to far beyond the sampled crop, and a few past the camera
    r = np.concatenate([rng.uniform(0.0, 6.0, n - 40), rng.uniform(30.0, 80.0, 40)])
    axis = rng.integers(0, len(alphas), n)
    arc = rng.random((n, 48)) < 0.7
    for b, ax in ((batch, axis), (single, np.zeros(n, np.intp))):
        for a in (None, arc):
            fast = b._inside_at_stacked(ax, z, r, a)
            ref = b._inside_at_reference(ax, z, r, a)
            np.testing.assert_array_equal(fast, ref)
            assert 0 < fast.sum() < n  # both answers occur: the comparison is not of one kind


def test_the_cell_table_decides_as_the_bilinear_samples():
    mask, _, _ = _cases()["bottle"]
    sdf = _SignedDistance(mask)
    rng = np.random.default_rng(1)
    h, w = sdf.sdf.shape
    uv = np.stack(
        [
            rng.uniform(sdf.x0 - 5, sdf.x0 + w + 5, (300, 48)),
            rng.uniform(sdf.y0 - 5, sdf.y0 + h + 5, (300, 48)),
        ],
        axis=1,
    )
    # rows of points close together, so that whole rows lie inside or cross the outline
    uv = uv[:, :, :1] + 0.05 * (uv - uv[:, :, :1])
    uv[7, 0, 3] = np.nan
    valid = rng.random((300, 48)) < 0.97
    arc = rng.random((300, 48)) < 0.8
    for thr in (-0.6, 0.0, 2.5):
        for va, ar in ((None, None), (valid, None), (None, arc), (valid, arc)):
            s = sdf.at_uv(uv)
            if va is not None:
                s = np.where(va, s, -1e3)
            if ar is not None:
                s = np.where(ar, s, np.inf)
            ref = s.min(axis=-1) >= thr
            got = sdf.all_at_least(uv, thr, va, ar)
            np.testing.assert_array_equal(got, ref)
            assert 0 < ref.sum() < len(ref)
    # at_uv is `at` on the same points
    np.testing.assert_array_equal(sdf.at_uv(uv), sdf.at(uv[:, 0], uv[:, 1]))


def test_the_cell_table_decides_as_the_bilinear_samples_inside_the_crop():
    """The usual case, every point inside the sampled crop (no point is replaced, a path the test
    above never takes): points on pixel edges and centres, at zero (and -0.0), on the crop's last
    usable coordinate and just past it."""
    mask, _, _ = _cases()["cup with a handle"]
    sdf = _SignedDistance(mask)
    rng = np.random.default_rng(7)
    h, w = sdf.sdf.shape
    u = rng.uniform(0.0, w - 1.001, (200, 48))
    v = rng.uniform(0.0, h - 1.001, (200, 48))
    # rows near one point: some lie inside, some outside, some cross the outline
    u, v = u[:, :1] + 0.04 * (u - u[:, :1]), v[:, :1] + 0.04 * (v - v[:, :1])
    u[::3] = np.floor(u[::3] * 2.0) / 2.0  # pixel edges and centres of the crop
    v[1::3] = np.floor(v[1::3])
    u[5, :4], v[5, :4] = 0.0, -0.0  # the crop's first corner (and a negative zero)
    u[6, :4], v[6, :4] = w - 1.001, h - 1.001  # its last usable point
    assert u.min() >= 0 and v.min() >= 0 and u.max() <= w - 1.001 and v.max() <= h - 1.001
    uv = np.stack([u + sdf.x0, v + sdf.y0], axis=1)
    edge = uv.copy()
    edge[9, 0, 2] = sdf.x0 + w - 1.0005  # just past it: that row counts as outside
    for pts in (uv, edge):
        for thr in (-0.6, 0.0, 1.5):
            arc = rng.random((200, 48)) < 0.7
            for ar in (None, arc):
                s = sdf.at_uv(pts)
                if ar is not None:
                    s = np.where(ar, s, np.inf)
                ref = s.min(axis=-1) >= thr
                np.testing.assert_array_equal(sdf.all_at_least(pts, thr, None, ar), ref)
                assert 0 < ref.sum() < len(ref)
    assert not sdf.all_at_least(edge, -1e2)[9] and sdf.all_at_least(uv, -1e2)[9]


def test_the_corner_table_holds_the_four_samples_bilinear_takes():
    mask, _, _ = _cases()["bottle"]
    sdf = _SignedDistance(mask)
    h, w = sdf.sdf.shape
    q, s = sdf._corners(), sdf.sdf.ravel()
    assert q.shape == (h * w, 4) and q.dtype == s.dtype
    i = np.arange(h * w - w - 1)  # every cell a sample in the crop can fall in, and more
    for k, step in enumerate((0, 1, w, w + 1)):
        np.testing.assert_array_equal(q[i, k], s[i + step])
    assert sdf._corners() is q  # made once per mask


def test_the_cell_table_is_the_corners_range_against_thr_in_float64():
    """`_SignedDistance._state` (float32 corners against float64 limits, no int64 temporaries)
    against the formula it replaced, at thresholds on and between the corners' own values."""
    mask, _, _ = _cases()["cup with a handle"]
    sdf = _SignedDistance(mask)
    q = sdf.sdf
    a, b, c, d = q[:-1, :-1], q[:-1, 1:], q[1:, :-1], q[1:, 1:]
    lo = np.minimum(np.minimum(a, b), np.minimum(c, d)).astype(np.float64)
    hi = np.maximum(np.maximum(a, b), np.maximum(c, d)).astype(np.float64)
    m = sdf.STATE_MARGIN_PX
    for thr in (-0.6, 0.0, 1.5, float(q[5, 7]), float(q[5, 7]) - m, float(q[9, 3]) + m):
        ref = np.zeros(q.shape, np.int8)
        ref[:-1, :-1] = np.where(lo >= thr + m, 1, np.where(hi < thr - m, -1, 0))
        got = sdf._state(thr)
        np.testing.assert_array_equal(got, ref.ravel())
        assert {-1, 0, 1} <= set(np.unique(got).tolist())


def test_the_prepared_masks_centroid_is_the_mean_of_its_pixels():
    from visgrasp.detect.world_geometry import PreparedMask

    rng = np.random.default_rng(4)
    masks = [case[0] for case in _cases().values()]
    for _ in range(40):  # ragged blobs, some on the frame's edges
        m = np.zeros((int(rng.integers(30, 400)), int(rng.integers(30, 600))), bool)
        y, x = int(rng.integers(0, m.shape[0])), int(rng.integers(0, m.shape[1]))
        m[max(0, y - 80) : y + 60, max(0, x - 50) : x + 90] = True
        masks.append(m & (rng.random(m.shape) < 0.8))
    for m in masks:
        pm = PreparedMask(m, CAM, CAM)
        x0, y0, x1, y1 = pm.bbox
        ys, xs = np.nonzero(m[y0:y1, x0:x1])
        assert pm.n_pixels == len(xs) == int(m.sum())
        ref = np.array([(xs + x0).mean(), (ys + y0).mean()])
        np.testing.assert_array_equal(pm.centroid_px, ref)


def test_the_crop_check_per_coordinate_is_the_one_over_both_axes():
    """`_SignedDistance._all_in_crop` (a reduction per coordinate) against the reduction over
    axes (0, 2) it replaced, on points in and around the crop, on its edges and with nan."""
    mask, _, _ = _cases()["cup"]
    sdf = _SignedDistance(mask)
    h, w = sdf.sdf.shape
    rng = np.random.default_rng(11)

    def before(d):
        lo, hi = d.min(axis=(0, 2)), d.max(axis=(0, 2))
        return bool(lo[0] >= 0 and lo[1] >= 0 and hi[0] <= w - 1.001 and hi[1] <= h - 1.001)

    seen = set()
    for k in range(400):
        m, n = int(rng.integers(1, 40)), int(rng.integers(1, 50))
        d = np.stack([rng.uniform(0, w - 1.001, (m, n)), rng.uniform(0, h - 1.001, (m, n))], axis=1)
        i, c, j = rng.integers(0, m), rng.integers(0, 2), rng.integers(0, n)
        d[i, c, j] = [0.0, -0.0, -1e-9, w - 1.001, h - 1.001, w - 1.0, h - 1.0, np.nan][k % 8]
        seen.add(before(d))
        assert sdf._all_in_crop(d) == before(d)
    assert seen == {True, False}


@pytest.mark.parametrize("lookahead", [2, 4, 5])
def test_largest_tests_several_bisection_steps_at_once_with_the_same_answer(lookahead, monkeypatch):
    mask, up, marker = _cases()["cup with a handle"]
    lv, sdf = _Level(up, marker), _SignedDistance(mask)
    one = DiscBatch(sdf, CAM, lv.e_u, lv.e1, lv.e2, np.array([0.16]), np.array([40.0]), 0.6)
    back = np.cos(np.linspace(0, 2 * np.pi, 48, endpoint=False)) >= 0.25
    problems = [
        ([lambda r, y=y: -y * (40.0 + r) for y in (0.3, 0.4, 0.55)], [back, None, ~back]),
        ([lambda r: -0.45 * (40.0 - r)], [None]),
    ]
    got, ref = [], []
    for z_of_r, arcs in problems:
        for r_hi in (2.0, 5.0, 9.0):
            monkeypatch.setattr(DiscBatch, "LOOKAHEAD", lookahead)
            got.append(one.largest(z_of_r, r_hi, arcs))
            monkeypatch.setattr(DiscBatch, "LOOKAHEAD", 1)
            ref.append(one.largest(z_of_r, r_hi, arcs))
    assert got == ref
    flat = [v for row in ref for v in row]
    assert any(0 < v < 9.0 for v in flat) and len(set(flat)) > 3  # bisected, not all the edges


def _widest_problem(mask, up, marker, alphas):
    pm = prepare_mask(mask, CAM)
    lv, sdf = _Level(up, marker), _SignedDistance(pm.mask, bbox=pm.bbox)
    alphas = np.asarray(alphas, float)
    dist = lv.marker_range_cm / np.cos(alphas)
    zs = np.stack([np.linspace(-35.0, 0.0, 24)] * len(alphas))
    batch = DiscBatch(sdf, CAM, lv.e_u, lv.e1, lv.e2, alphas, dist, 0.6)
    r_hi = dist * 0.25
    return batch.widest(zs, r_hi, 10), lambda d: batch.widest_bounds(zs, r_hi, 10, d)


def test_the_axis_search_comparisons_give_the_finished_bisections_answers():
    mask, up, marker = _cases()["cup with a handle"]
    rng = np.random.default_rng(2)
    lv = _Level(up, marker)
    # the silhouette's azimuth range, roughly: candidates across it and beyond (where none fit)
    centre = math.atan2(float(marker @ lv.e2), float(marker @ lv.e1)) + 0.2
    seen = {"ge": set(), "below": set()}
    for _ in range(12):
        cands = centre + rng.uniform(-0.35, 0.35, 13)
        vals, bounds = _widest_problem(mask, up, marker, cands)
        assert WF._widest_argmax(bounds) == int(np.argmax(vals))
        for i in range(0, 12, 3):
            pair = cands[[i, i + 1]]
            v, b = _widest_problem(mask, up, marker, pair)
            got = WF._widest_first_at_least_second(b)
            assert got == bool(v[0] >= v[1])
            seen["ge"].add(got)
            # the same axis twice: equal values, decided only by finishing the bisection
            v2, b2 = _widest_problem(mask, up, marker, pair[[0, 0]])
            assert WF._widest_first_at_least_second(b2) is True and v2[0] == v2[1]
        v1, b1 = _widest_problem(mask, up, marker, cands[:1])
        for thr in (v1[0] - 0.3, v1[0], v1[0] + 1e-9, v1[0] + 0.3, -0.5):
            got = WF._widest_below(b1, float(thr))
            assert got == bool(v1[0] < thr)
            seen["below"].add(got)
    assert seen == {"ge": {True, False}, "below": {True, False}}


@pytest.mark.parametrize("case", ["cup", "cup with a handle", "bottle"])
def test_fit_upright_fast_equals_the_reference_fit(case, monkeypatch):
    mask, up, marker = _cases()[case]
    calls = []
    argmax = WF._widest_argmax
    monkeypatch.setattr(WF, "_widest_argmax", lambda b: calls.append(1) or argmax(b))
    fast = fit_upright(mask, CAM, up, marker)
    searched = bool(calls)
    monkeypatch.setattr(DiscBatch, "use_stacked", False)
    monkeypatch.setattr(DiscBatch, "LOOKAHEAD", 1)
    monkeypatch.setattr(WF, "AXIS_SEARCH_STOPS_EARLY", False)
    ref = fit_upright(mask, CAM, up, marker)
    assert fast == ref
    assert searched == (case == "cup with a handle")  # the handle makes the axis search run


def test_a_photos_grabcut_mask_is_sized_alike_on_both_paths(monkeypatch):
    import visgrasp.detect.sizing as S
    from visgrasp.detect.sizing import ArucoSizer, refine_mask_in_box
    from visgrasp.eval.dataset import load_dataset
    from visgrasp.records import Detection

    ds = load_dataset(Path(__file__).resolve().parents[1] / "data" / "fpv")
    sizer = ArucoSizer(camera=ds.camera)
    done, scanned = 0, []
    anns = list(ds)
    upright = [a for a in anns if WF.WORLD_SHAPES.get(a.target.category) == "upright"]
    # the first two upright targets, and frame 12: the package's demo photo (data/demo_fpv.jpg)
    assert anns[12] in upright and anns[12] not in upright[:2]
    for ann in upright[:2] + [anns[12]]:
        img = ds.load_image(ann)
        marker = sizer.detect_marker(img)
        det = Detection(category=ann.target.category, bbox_xyxy=ann.target.bbox_xyxy)
        mask = refine_mask_in_box(img, det.bbox_xyxy)
        for source in ("config", "imu"):  # up from the config's pitch; from an IMU: a pitch scan
            mk = marker.model_copy(update={"world_up_source": source})
            with monkeypatch.context() as mp:
                fits: list[int] = []
                mp.setattr(
                    S, "fit_upright", lambda *a, f=fits, **k: f.append(1) or fit_upright(*a, **k)
                )
                fast = sizer.measure(det, mk, mask=mask, camera=ds.camera)
                scanned.append(source == "imu" and len(fits) >= 3)  # the centre and either side
                mp.setattr(DiscBatch, "use_stacked", False)
                mp.setattr(DiscBatch, "LOOKAHEAD", 1)
                mp.setattr(WF, "AXIS_SEARCH_STOPS_EARLY", False)
                ref = sizer.measure(det, mk, mask=mask, camera=ds.camera)
            assert fast == ref
        done += 1
    assert done == 3 and any(scanned)  # a face-on marker's pitch scan ran at least once


def test_contours_on_the_masks_box_are_the_whole_frames():
    rng = np.random.default_rng(5)
    for k in range(12):
        m = np.zeros((60, 80), np.uint8)
        for _ in range(3):  # blobs, some touching the frame's edge, one with a hole
            c = (int(rng.integers(0, 80)), int(rng.integers(0, 60)))
            cv2.ellipse(
                m, c, (int(rng.integers(3, 15)), int(rng.integers(3, 15))), 0, 0, 360, 1, -1
            )
        if k % 3 == 0:
            m[25:28, 35:38] = 0
        if not m.any():
            continue
        full, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        got = WF._contours(m.astype(bool))[0]
        assert len(got) == len(full)
        for a, b in zip(got, full, strict=True):
            np.testing.assert_array_equal(a, b)
