"""The default detector (COCO SSD with the marker ROI and rotation TTA) on real photos: coffee.png,
and the real tabletop scenes of ../shared/data (skipped with a reason where that folder is absent)."""

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from visgrasp.config import DetectorConfig
from visgrasp.detect.detector import build_detector
from visgrasp.detect.multipass import MultiPassDetector, wrap_for_config

ROOT = Path(__file__).resolve().parents[2]
LABELS = json.loads((ROOT / "tests" / "data" / "real_photo_labels.json").read_text())


def _shared_data() -> Path | None:
    for p in (os.environ.get("VISGRASP_SHARED_DATA"), ROOT.parent / "shared" / "data"):
        if p and (Path(p) / "real-scenes").is_dir():
            return Path(p)
    return None


SHARED = _shared_data()
needs_shared = pytest.mark.skipif(
    SHARED is None, reason="real photos not present (../shared/data or VISGRASP_SHARED_DATA)"
)


@pytest.fixture(scope="module")
def default_detector():
    cfg = DetectorConfig()
    det = wrap_for_config(build_detector(cfg), cfg)
    assert isinstance(det, MultiPassDetector) or det.uses_marker  # SSD passes (+ the learned head)
    return det


def _finds(dets, category, point) -> bool:
    x, y = point
    return any(
        d.category == category
        and d.bbox_xyxy[0] <= x <= d.bbox_xyxy[2]
        and d.bbox_xyxy[1] <= y <= d.bbox_xyxy[3]
        for d in dets
    )


def _marker_beside(point, side_px=17.0, offset_px=50.0):
    """Corners of a glove marker (2 cm at these scenes' scale) just right of the object, as in a grasp."""
    mx, y, s = point[0] + offset_px, point[1], side_px / 2
    return [(mx - s, y - s), (mx + s, y - s), (mx + s, y + s), (mx - s, y + s)]


def test_coffee_png_cup_found_by_the_default_detector(default_detector):
    skdata = pytest.importorskip("skimage.data")
    img = cv2.cvtColor(skdata.coffee(), cv2.COLOR_RGB2BGR)
    cups = [d for d in default_detector.detect(img) if d.category == "cup"]
    assert cups and cups[0].score >= 0.75
    x0, y0, x1, y1 = cups[0].bbox_xyxy
    assert (
        100 < (x0 + x1) / 2 < 400 and (y0 + y1) / 2 < 250
    )  # the cup in the upper middle of the photo
    # with the glove's marker beside the cup the ROI pass still finds it
    near = default_detector.detect(
        img, marker_corners_px=_marker_beside(((x0 + x1) / 2, (y0 + y1) / 2), 40, 150)
    )
    assert any(d.category == "cup" for d in near)


@needs_shared
def test_real_scenes_mugs_and_bowls_found_with_the_marker_beside_them(default_detector):
    """Each mug, cup and bowl of the real scenes, with the glove's marker placed beside it as the
    pipeline would see it (measured rates: docs/benchmarks.md, "detection"). The marker ROI is what
    finds them: the full frame alone, at the same threshold, finds far fewer."""
    hits: dict[str, list[bool]] = {"cup": [], "bowl": []}
    full = []
    for scene, objs in LABELS["scenes"].items():
        img = cv2.imread(str(SHARED / scene))
        assert img is not None, scene
        whole = default_detector.detect(img)  # no marker: the full frame
        for o in objs:
            if o["category"] in hits:
                dets = default_detector.detect(img, marker_corners_px=_marker_beside(o["point_xy"]))
                hits[o["category"]].append(_finds(dets, o["category"], o["point_xy"]))
                full.append(_finds(whole, o["category"], o["point_xy"]))
    every = hits["cup"] + hits["bowl"]
    assert np.mean(hits["bowl"]) >= 0.85, hits
    assert np.mean(every) >= 0.75, f"{sum(every)}/{len(every)} mugs, cups and bowls found"
    assert sum(every) >= sum(full) + len(every) // 3, (sum(every), sum(full))


@needs_shared
def test_rotation_tta_finds_sideways_bottles_the_upright_pass_misses(default_detector):
    """TrashNet bottles lying on their side: the rotated passes find more than the upright one."""
    # the SSD's passes alone on both sides (the photo check is tests/detect/test_photo_check.py's)
    upright_cfg = DetectorConfig(tta_rotations_deg=[], photo_check="off")
    upright = wrap_for_config(build_detector(upright_cfg), upright_cfg)
    tta_cfg = DetectorConfig(photo_check="off")
    tta = wrap_for_config(build_detector(tta_cfg), tta_cfg)
    bottles = [p["file"] for p in LABELS["photos"] if p["category"] == "bottle"][:20]
    n_up = n_tta = 0
    for f in bottles:
        img = cv2.imread(str(SHARED / f))
        n_up += any(d.category == "bottle" for d in upright.detect(img))
        n_tta += any(d.category == "bottle" for d in tta.detect(img))
    assert n_tta >= n_up + 3, (n_up, n_tta)
