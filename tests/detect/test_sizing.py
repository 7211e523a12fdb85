"""Mask sizing in the marker plane: angled spoons, rotated phones, and GrabCut inside a box.

Masks are drawn by projecting known outlines through the paper's camera, so no renderer is needed.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from visgrasp.camera import Camera
from visgrasp.detect.sizing import measure_mask, refine_mask_in_box
from visgrasp.errors import SizingError
from visgrasp.records import MarkerPose

from helpers import marker_record

CAM = Camera.paper_default()


def _marker(rvec=(0.35, -0.2, 0.05), tvec=(4.0, 3.0, 40.0)) -> MarkerPose:
    return marker_record(CAM, rvec, tvec)


def _draw(outline_xy_cm: np.ndarray, marker: MarkerPose) -> np.ndarray:
    """Fill an outline given in the marker plane (cm) as it appears in the image (8x supersampled)."""
    R = marker.rotation()
    pts = np.column_stack([outline_xy_cm, np.zeros(len(outline_xy_cm))]) @ R.T + np.asarray(
        marker.tvec_cm
    )
    px = CAM.project(pts)
    big = np.zeros((CAM.height * 4, CAM.width * 4), np.uint8)
    cv2.fillPoly(
        big, [np.round((px + 0.5) * 4 * 8).astype(np.int32)], 255, lineType=cv2.LINE_8, shift=3
    )
    return cv2.resize(big, (CAM.width, CAM.height), interpolation=cv2.INTER_AREA) > 127


def _rotated(outline: np.ndarray, deg: float, centre=(-12.0, 0.0)) -> np.ndarray:
    a = math.radians(deg)
    r = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return outline @ r.T + np.asarray(centre)


def _bbox_size(mask: np.ndarray, marker: MarkerPose) -> tuple[float, float]:
    """The paper's bounding-box method (Eq. 6-9): box corners into the marker plane, w = |e-f|, h = |f-g|."""
    ys, xs = np.nonzero(mask)
    e, f, g = np.array(
        [[xs.min(), ys.max() + 1], [xs.max() + 1, ys.max() + 1], [xs.max() + 1, ys.min()]], float
    )
    R = marker.rotation()
    t = np.asarray(marker.tvec_cm)
    pm = (CAM.backproject_to_plane(np.array([e, f, g]), t, R[:, 2]) - t) @ R
    return float(np.linalg.norm(pm[0] - pm[1])), float(np.linalg.norm(pm[1] - pm[2]))


def _spoon(length=16.0, width=3.6) -> np.ndarray:
    from visgrasp.sim.meshes import spoon_outline

    return spoon_outline(length, width, 1.2)


@pytest.mark.parametrize("angle", [25.0, 40.0, -55.0])
def test_angled_spoon_mask_beats_bbox(angle):
    mk = _marker()
    spoon = _spoon()
    mask = _draw(_rotated(spoon, angle), mk)
    size = measure_mask(mask, mk, CAM)
    assert size.method == "mask"
    true_area = 16.0 * 3.6
    mask_err = abs(size.area_cm2 - true_area) / true_area
    bw, bh = _bbox_size(mask, mk)
    bbox_err = abs(bw * bh - true_area) / true_area
    # w is the extent along the axis nearer the marker's x axis: the length up to 45 degrees
    length, width = (
        (size.width_cm, size.height_cm) if abs(angle) < 45 else (size.height_cm, size.width_cm)
    )
    assert length == pytest.approx(16.0, rel=0.02)
    assert width == pytest.approx(3.6, rel=0.05)
    assert mask_err < 0.06
    assert bbox_err > 3 * mask_err


@pytest.mark.parametrize(
    ("angle", "w", "h"), [(0.0, 15.0, 7.5), (30.0, 15.0, 7.5), (80.0, 7.5, 15.0)]
)
def test_rotated_phone_within_1p5_percent(angle, w, h):
    mk = _marker(rvec=(0.1, 0.3, 0.0), tvec=(-3.0, 2.0, 45.0))
    rect = np.array([[-7.5, -3.75], [7.5, -3.75], [7.5, 3.75], [-7.5, 3.75]])
    size = measure_mask(_draw(_rotated(rect, angle), mk), mk, CAM)
    assert size.width_cm == pytest.approx(w, rel=0.015)
    assert size.height_cm == pytest.approx(h, rel=0.015)
    assert size.width_std_cm > 0 and len(size.corners_marker_cm) == 4


@pytest.mark.parametrize(
    "mask",
    [
        np.zeros((720, 1280), bool),
        np.ones((10, 10, 2), bool),
        np.pad(np.ones((3, 3), bool), ((0, 717), (0, 1277))),
    ],
)
def test_bad_masks_raise(mask):
    with pytest.raises(SizingError):
        measure_mask(mask, _marker(), CAM)


def _ellipse_on_noise(
    seed: int, hw: tuple[int, int], axes: tuple[int, int], angle: float, pad: int
):
    """A red ellipse at the centre of a blurred grey noise image: the image, its true mask and
    its box padded by `pad` px."""
    h, w = hw
    img = (np.random.default_rng(seed).normal(120, 25, (h, w, 3))).clip(0, 255).astype(np.uint8)
    img = cv2.GaussianBlur(img, (0, 0), 2)
    truth = np.zeros((h, w), np.uint8)
    cv2.ellipse(truth, (w // 2, h // 2), axes, angle, 0, 360, 255, -1)
    img[truth > 0] = (30, 60, 200)
    ys, xs = np.nonzero(truth)
    box = (xs.min() - pad, ys.min() - pad, xs.max() + pad + 1, ys.max() + pad + 1)
    return img, truth > 0, box


def test_grabcut_recovers_object_in_box():
    img, t, box = _ellipse_on_noise(0, (240, 320), (70, 25), 30, pad=3)
    m = refine_mask_in_box(img, box)
    iou = (m & t).sum() / (m | t).sum()
    assert m.shape == t.shape and iou > 0.9
    with pytest.raises(SizingError):
        refine_mask_in_box(img, (500, 500, 600, 600))
    with pytest.raises(SizingError):
        refine_mask_in_box(img[..., 0], box)


def test_category_prior_flat_and_unknown():
    mk = _marker()
    rect = np.array([[-7.5, -3.75], [7.5, -3.75], [7.5, 3.75], [-7.5, 3.75]])
    mask = _draw(_rotated(rect, 10.0), mk)
    plain = measure_mask(mask, mk, CAM)
    unknown = measure_mask(mask, mk, CAM, category="teapot")
    phone = measure_mask(mask, mk, CAM, category="cell phone")
    assert (unknown.width_cm, unknown.height_cm) == (plain.width_cm, plain.height_cm)
    # a phone's thickness is taken off along the ray's drift, never more than that
    assert plain.width_cm - 0.8 <= phone.width_cm < plain.width_cm
    assert plain.height_cm - 0.8 <= phone.height_cm < plain.height_cm


def test_grabcut_losing_the_object_falls_back_to_the_box():
    """On a grey frame GrabCut's colour models degenerate: on frame 000002 of the committed FPV
    set the bottle's grey mask spans 9% x 53% of its box. A mask spanning under 70% of the box
    both ways is refused and the box measured; the colour frame's mask is kept."""
    import json
    from pathlib import Path

    fpv = Path(__file__).resolve().parent.parent / "data" / "fpv"
    ann = next(
        im
        for im in json.loads((fpv / "annotations.json").read_text())["images"]
        if im["file"] == "000002.jpg"
    )
    box = next(o["bbox_xyxy"] for o in ann["objects"] if o["is_target"])  # the bottle's box
    x0, y0, x1, y1 = (int(v) for v in box)
    bgr = cv2.imread(str(fpv / "000002.jpg"))
    grey = cv2.cvtColor(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
    notes: list[str] = []
    m = refine_mask_in_box(grey, box, notes=notes)
    assert (
        m.sum() == (x1 - x0) * (y1 - y0)
        and m[y0:y1, x0:x1].all()
        and "box itself was measured" in notes[0]
    )
    notes.clear()
    m = refine_mask_in_box(bgr, box, notes=notes)
    ys, xs = np.nonzero(m)
    assert (
        not notes
        and (ys.max() - ys.min()) > 0.9 * (y1 - y0)
        and m.sum() < 0.8 * (x1 - x0) * (y1 - y0)
    )


def test_coarse_to_fine_grabcut_finds_the_object_and_is_off_by_default():
    img, t, box = _ellipse_on_noise(1, (480, 640), (150, 60), 20, pad=4)
    default = refine_mask_in_box(img, box)
    # a coarse side at least the working size's: no coarse pass, the default's mask exactly
    assert np.array_equal(refine_mask_in_box(img, box, coarse_side_px=200), default)
    m = refine_mask_in_box(img, box, iterations=1, coarse_side_px=100, coarse_iterations=2)
    assert m.shape == t.shape and (m & t).sum() / (m | t).sum() > 0.9
    assert not np.array_equal(m, default)  # the coarse pass ran: another mask


def test_the_size_stage_runs_grabcut_for_the_configured_iterations(monkeypatch):
    """``sizing.grabcut_iterations`` is what `segment_target` hands `refine_mask_in_box` (3 by
    default), and the count is validated."""
    import visgrasp.detect.sizing as S
    from visgrasp.config import SizingConfig
    from visgrasp.records import Detection

    img, _, box = _ellipse_on_noise(3, (240, 320), (80, 30), 20, pad=12)
    target = Detection(category="cup", bbox_xyxy=box, score=0.9)
    seen: list[int] = []
    real = S.refine_mask_in_box

    def spy(*a, iterations=3, **k):
        seen.append(iterations)
        return real(*a, iterations=iterations, **k)

    monkeypatch.setattr(S, "refine_mask_in_box", spy)
    for cfg in (SizingConfig(), SizingConfig(grabcut_iterations=2)):
        m = S.segment_target(img, target, cfg, False, [])
        assert m is not None and np.array_equal(m, real(img, box, iterations=seen[-1]))
    assert seen == [3, 2]
    with pytest.raises(ValueError):
        SizingConfig(grabcut_iterations=0)


def test_a_coarse_mask_without_foreground_starts_grabcut_from_the_rectangle():
    """On a flat noisy frame the coarse pass (``coarse_side_px``) finds no foreground, which
    GrabCut's mask start cannot take (OpenCV asserted on it): the fine pass starts from the box's
    rectangle instead, exactly as without the coarse pass; the sizing config passes it through."""
    import visgrasp.detect.sizing as S
    from visgrasp.config import SizingConfig
    from visgrasp.records import Detection

    rng = np.random.default_rng(0)
    img = np.clip(rng.normal(120, 3, (400, 600, 3)), 0, 255).astype(np.uint8)
    box = (100, 80, 375, 314)
    m = refine_mask_in_box(img, box, iterations=1, coarse_side_px=128, coarse_iterations=2)
    assert np.array_equal(m, refine_mask_in_box(img, box, iterations=1))
    cfg = SizingConfig(
        grabcut_iterations=1, grabcut_coarse_side_px=128, grabcut_coarse_iterations=2
    )
    target = Detection(category="cup", bbox_xyxy=box, score=0.9)
    assert np.array_equal(S.segment_target(img, target, cfg, False, []), m)
    assert SizingConfig().grabcut_coarse_side_px is None
