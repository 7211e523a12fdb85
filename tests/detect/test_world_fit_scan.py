"""The world fit's step counts (`world_fit.FitQuality`) and the pitch scan at a cheaper quality:
the default quality is today's fit bit for bit, and on the committed FPV photos a cheaper scan's
sizes stay within 0.5% of the full-quality scan's with the same turns (benchmarks/world_fit_scan.py
measures the same on more scenes, where no cheaper scan holds on every scene: not the default)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import visgrasp.detect.sizing as S
import visgrasp.detect.world_fit as WF
from visgrasp.camera import Camera
from visgrasp.detect.world_fit import FULL_QUALITY, SCAN_QUALITY, FitQuality, fit_upright
from visgrasp.sim.geometry import lathe_silhouette

from helpers import upright_scene

CAM = Camera.paper_default()
CUP = np.array([[0, 0], [3.0, 0], [4.0, 9.0], [0, 9.0]])


def test_the_default_quality_is_the_full_fit_and_a_cheaper_one_differs():
    up, marker, base = upright_scene(30.0, 9.0)
    mask = lathe_silhouette(CUP, base, up, CAM)
    full = fit_upright(mask, CAM, up, marker)
    assert fit_upright(mask, CAM, up, marker, quality=FULL_QUALITY) == full
    assert FitQuality() == FULL_QUALITY
    cheap = fit_upright(mask, CAM, up, marker, quality=FitQuality(profile_bisect=6))
    assert cheap.coverage != full.coverage  # the step counts reach the searches
    assert cheap.width_cm == pytest.approx(full.width_cm, rel=0.02)


def test_a_cheaper_pitch_scan_keeps_the_sizes_within_half_a_percent(monkeypatch):
    from visgrasp.detect.sizing import ArucoSizer, refine_mask_in_box
    from visgrasp.eval.dataset import load_dataset
    from visgrasp.records import Detection

    ds = load_dataset(Path(__file__).resolve().parents[1] / "data" / "fpv")
    sizer = ArucoSizer(camera=ds.camera)
    qualities: list = []
    real_fit = S.fit_upright
    monkeypatch.setattr(
        S, "fit_upright", lambda *a, **k: qualities.append(k.get("quality")) or real_fit(*a, **k)
    )
    turned = done = scanned = 0
    for ann in ds:
        if WF.WORLD_SHAPES.get(ann.target.category) != "upright":
            continue
        img = ds.load_image(ann)
        marker = sizer.detect_marker(img, imu=ann.imu)
        if marker.world_up_source != "imu" or marker.tilt_deg >= sizer.config.refine_below_tilt_deg:
            continue  # no pitch scan
        det = Detection(category=ann.target.category, bbox_xyxy=ann.target.bbox_xyxy)
        mask = refine_mask_in_box(img, det.bbox_xyxy)
        sizes = {}
        for q in (None, SCAN_QUALITY):
            monkeypatch.setattr(S, "PITCH_SCAN_QUALITY", q)
            qualities.clear()
            sizes[q] = sizer.measure(det, marker, mask=mask, camera=ds.camera)
            if q is not None and q in qualities:  # the scan ran at the quality given
                assert qualities[0] is None  # the centre: a full fit
                if any("deg in pitch" in n for n in sizes[q].notes):  # and the pitch it turned to
                    assert None in qualities[qualities.index(q) :]
                scanned += 1
        full, cheap = sizes[None], sizes[SCAN_QUALITY]
        assert cheap.width_cm == pytest.approx(full.width_cm, rel=0.005)
        assert cheap.height_cm == pytest.approx(full.height_cm, rel=0.005)
        assert [n[:12] for n in cheap.notes] == [n[:12] for n in full.notes]  # the same turn
        turned += any("deg in pitch" in n for n in full.notes)
        done += 1
    assert done >= 4 and scanned >= 2 and turned >= 1
