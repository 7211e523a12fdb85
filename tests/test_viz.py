"""visgrasp.viz on real pipeline results: each picture keeps the input's size, draws where its
record says and nowhere else, and still draws when optional parts of a record are missing."""

from __future__ import annotations

from importlib import resources

import cv2
import numpy as np
import pytest

from visgrasp import viz
from visgrasp.errors import InputError, NoMarkerError, VisgraspError
from visgrasp.pipeline import Pipeline
from visgrasp.records import (
    Detection,
    GraspResult,
    GraspType,
    ImuReading,
    MaterialEstimate,
    ObjectSize,
    TargetSelection,
)

DATA = resources.files("visgrasp") / "data"


@pytest.fixture(scope="module")
def demo():
    img = cv2.imread(str(DATA / "demo_fpv.jpg"))
    imu = ImuReading.model_validate_json((DATA / "demo_imu.json").read_text())
    return img, imu


@pytest.fixture(scope="module")
def pipe():
    return Pipeline.default()


@pytest.fixture(scope="module")
def run(pipe, demo):
    """The default pipeline's result on the demo frame, plus its step_through records."""
    img, imu = demo
    stages = list(pipe.step_through(img, imu))
    return stages[-1][1], stages


@pytest.fixture(scope="module")
def mapped(pipe, demo, run):
    """The result with the classifier's CAM/CRF material map in its material record."""
    result, _ = run
    seg = pipe.material_classifier.segment(demo[0], result.target)
    return result.model_copy(update={"material": seg.estimate})


def changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.any(a != b, axis=2)


def rects(shape, *boxes) -> np.ndarray:
    """Mask of the union of (x0, y0, x1, y1) rectangles, clipped to the image."""
    m = np.zeros(shape[:2], bool)
    for x0, y0, x1, y1 in boxes:
        m[max(0, int(y0)) : max(0, int(y1)), max(0, int(x0)) : max(0, int(x1))] = True
    return m


def border(shape, box, width: int = 2) -> np.ndarray:
    x0, y0, x1, y1 = (int(round(v)) for v in box)
    outer = rects(shape, (x0 - width, y0 - width, x1 + width + 1, y1 + width + 1))
    inner = rects(shape, (x0 + width + 1, y0 + width + 1, x1 - width, y1 - width))
    return outer & ~inner


def check_draws(img, out, allowed: np.ndarray, must: np.ndarray, min_fraction: float = 0.5):
    """Same size and type; the input untouched; drawn over most of `must`, nothing outside `allowed`."""
    assert out.shape == img.shape and out.dtype == np.uint8
    diff = changed(img, out)
    assert diff[must].mean() >= min_fraction, (
        f"only {diff[must].mean():.0%} of where it should draw changed"
    )
    stray = diff & ~allowed
    if stray.any():
        ys, xs = np.nonzero(stray)
        raise AssertionError(
            f"{int(stray.sum())} pixels changed outside the drawing's region, within "
            f"x {xs.min()}..{xs.max()}, y {ys.min()}..{ys.max()}"
        )


LABEL_ABOVE = (-40, -150, 560, 0)  # label bands: from the element's top-left, up to 150 px above


def label_band(box):
    x0, y0 = box[0], box[1]
    if (
        y0 < -LABEL_ABOVE[1]
    ):  # maybe no room above for a tall block: viz then puts it just below the top
        return (x0 + LABEL_ABOVE[0], y0 + LABEL_ABOVE[1], x0 + LABEL_ABOVE[2], y0 - LABEL_ABOVE[1])
    return (x0 + LABEL_ABOVE[0], y0 + LABEL_ABOVE[1], x0 + LABEL_ABOVE[2], y0 + LABEL_ABOVE[3] + 12)


def text_scale(img) -> float:
    """viz's line and text scale: 1 at 640 px wide, 2 on the 1280 px demo frame."""
    return max(1.0, img.shape[1] / 640.0)


# a dimension line sits 12 s px outside its edge and its label 19 s px further, the label's band
# reaching a few px below its baseline: everything within 40 s px of the edge
DIM_REACH = 40


def grow(box, px):
    return (box[0] - px, box[1] - px, box[2] + px, box[3] + px)


# ------------------------------------------------------------------------ each stage's picture
def test_detections_draw_boxes_and_target(demo, run):
    img, _ = demo
    result, _ = run
    before = img.copy()
    out = viz.draw_detections(img, result)
    assert np.array_equal(img, before), "the input image must not be modified"
    # the target's label above its box, the others' below theirs (baseline 16 s px under the box,
    # its band reaching a few px lower)
    below = 26 * text_scale(img)
    allowed = rects(
        img.shape,
        *[grow(d.bbox_xyxy, 6) for d in result.detections],
        label_band(result.target.bbox_xyxy),
        *[
            (d.bbox_xyxy[0] - 40, d.bbox_xyxy[3], d.bbox_xyxy[0] + 560, d.bbox_xyxy[3] + below)
            for d in result.detections
        ],
    )
    check_draws(img, out, allowed, border(img.shape, result.target.bbox_xyxy, 1), 0.9)


def test_marker_draws_outline_axes_and_label(demo, run):
    img, _ = demo
    result, _ = run
    corners = np.asarray(result.marker.corners_px)
    mbox = (*corners.min(0), *corners.max(0))
    out = viz.draw_marker(img, result)
    # the label sits in the rows just above the marker (shifted left when it would leave the image)
    allowed = rects(img.shape, grow(mbox, 120), (0, mbox[1] - 130, img.shape[1], mbox[1]))
    outline = np.zeros(img.shape[:2], np.uint8)
    cv2.polylines(outline, [np.round(corners).astype(np.int32)], True, 1, 1)
    check_draws(img, out, allowed, outline.astype(bool), 0.8)


def test_marker_draws_both_ippe_poses_when_ambiguous(demo, run):
    img, _ = demo
    result, _ = run
    assert result.marker.alternative_rvec is not None
    ambiguous = result.marker.model_copy(update={"ambiguous": True})
    one = viz.draw_marker(img, ambiguous, both_poses=False)
    both = viz.draw_marker(img, ambiguous)  # default: both when ambiguous
    assert changed(one, both).sum() > 30, "the second IPPE pose was not drawn"
    assert np.array_equal(
        viz.draw_marker(img, result.marker), viz.draw_marker(img, result.marker, both_poses=False)
    )


def test_selection_draws_eq4_distances_from_the_marker(demo, run):
    img, _ = demo
    result, _ = run
    m = np.asarray(result.marker.center_px)
    pts = [m] + [np.asarray(d.center) for d in result.detections]
    lo, hi = np.min(pts, 0), np.max(pts, 0)
    mids = [(m + p) / 2 for p in pts[1:]]
    allowed = rects(
        img.shape,
        (lo[0] - 40, lo[1] - 40, hi[0] + 40, hi[1] + 40),
        (m[0] - 20, m[1] - 20, m[0] + 700, m[1] + 70),
        *[(p[0] - 10, p[1] - 50, p[0] + 320, p[1] + 10) for p in mids],
    )
    out = viz.draw_selection(img, result)
    t = np.asarray(result.target.center)
    line = np.zeros(img.shape[:2], np.uint8)
    cv2.line(line, tuple(np.round(m).astype(int)), tuple(np.round(t).astype(int)), 1, 1)
    check_draws(img, out, allowed, line.astype(bool), 0.6)


def test_size_draws_dimension_lines_along_the_measured_axes(demo, run):
    img, _ = demo
    result, _ = run
    out = viz.draw_size(img, result)
    diff = changed(img, out)
    ys, xs = np.nonzero(diff)
    x0, y0, x1, y1 = result.target.bbox_xyxy
    # the drawing hugs the target: the measured outline and its dimension labels
    reach = DIM_REACH * text_scale(img)
    allowed = rects(img.shape, (x0 - 250, y0 - reach, x1 + 400, y1 + reach))
    check_draws(
        img, out, allowed, border(img.shape, (xs.min(), ys.min(), xs.max(), ys.max()), 0), 0.02
    )
    assert diff[int(y0) : int(y1), int(x0) : int(x1)].any()
    assert not diff[:, : int(x0) - 250].any()


def test_size_draws_the_box_for_the_bbox_method(demo, run):
    img, _ = demo
    result, _ = run
    size = result.size.model_copy(update={"method": "bbox"})
    out = viz.draw_size(img, result.model_copy(update={"size": size}))
    b = result.target.bbox_xyxy
    reach = DIM_REACH * text_scale(img)
    check_draws(
        img,
        out,
        rects(img.shape, (b[0] - 250, b[1] - reach, b[2] + 400, b[3] + reach)),
        border(img.shape, b, 1),
        0.8,
    )


def test_size_draws_a_world_fit_along_the_target_box(demo, run):
    """A world fit measures the object itself and has no plane corners: its dimensions go on the
    target's box, not into a corner label block (they did, off the target, after issue 10)."""
    img, _ = demo
    result, _ = run
    assert result.size.model == "upright" and not result.size.corners_marker_cm
    out = viz.draw_size(img, result)
    b = result.target.bbox_xyxy
    reach = DIM_REACH * text_scale(img)
    check_draws(
        img,
        out,
        rects(img.shape, (b[0] - 250, b[1] - reach, b[2] + 400, b[3] + reach)),
        border(img.shape, b, 1),
        0.8,
    )
    # lying, h is the longer extent: on a wide box h goes under it, upright the box's width is w
    wide = result.target.model_copy(
        update={"bbox_xyxy": (b[0] - 150, b[1] + 150, b[2] + 150, b[3] - 50)}
    )
    s = text_scale(img)
    for model, first in (("upright", "w"), ("lying", "h")):
        size = result.size.model_copy(update={"model": model})
        out2 = viz.draw_size(img, size, result.marker, wide)
        x0, _, x1, y1 = wide.bbox_xyxy
        # the label's dark band, centred under the box: the run of changed columns through its middle
        cols = changed(img, out2)[int(y1 + 26 * s) : int(y1 + reach)].any(axis=0)
        mid = int((x0 + x1) / 2)
        lo, hi = mid, mid
        while cols[lo - 1]:
            lo -= 1
        while cols[hi + 1]:
            hi += 1
        xs = np.array([lo, hi])
        label = (
            f"w {size.width_cm:.1f} +- {size.width_std_cm:.1f} cm ({model})"
            if first == "w"
            else f"h {size.height_cm:.1f} +- {size.height_std_cm:.1f} cm"
        )
        tw = cv2.getTextSize(label, viz.FONT, 0.42 * s, max(1, round(s)))[0][0]
        assert abs((xs.max() - xs.min() + 1) - (tw + 4)) <= 4, (model, xs.max() - xs.min() + 1, tw)
    # without a target to place it on, the numbers alone
    alone = viz.draw_size(img, result.size)
    assert changed(img, alone)[: int(reach * 2), : img.shape[1] // 3].any()


def test_material_map_and_probabilities(demo, mapped):
    img, _ = demo
    mat = mapped.material
    assert mat.region_masks, "segment() should record the CAM/CRF map"
    masks = [rle.decode() for rle in mat.region_masks.values()]
    region = np.any(masks, axis=0)
    # without an object mask the CRF labels every crop pixel with exactly one class
    assert np.array_equal(np.sum(masks, axis=0), region.astype(int))
    ys, xs = np.nonzero(region)
    assert region.sum() == (xs.max() - xs.min() + 1) * (ys.max() - ys.min() + 1)
    assert np.array_equal(mat.region_masks[mat.label].decode(), mat.mask.decode())
    x0, y0, x1, y1 = mapped.target.bbox_xyxy
    bars = (
        (x1, y0 - 4, x1 + 520, y0 + 220)
        if x1 + 420 < img.shape[1]
        else (x0 - 520, y0 - 4, x0, y0 + 220)
    )
    out = viz.draw_material(img, mapped)
    check_draws(img, out, region | rects(img.shape, bars), region, 0.7)
    # the map alone, without probabilities or a target to place bars against, still draws
    bare = MaterialEstimate(label=mat.label, region_masks=mat.region_masks)
    out2 = viz.draw_material(img, bare)
    assert changed(img, out2)[region].mean() > 0.7


def test_weight_label_above_the_target(demo, run):
    img, _ = demo
    result, _ = run
    b = result.target.bbox_xyxy
    out = viz.draw_weight(img, result)
    check_draws(img, out, rects(img.shape, grow(b, 4), label_band(b)), border(img.shape, b, 0), 0.8)


def test_plan_inset_is_the_hand_diagram(demo, run):
    img, _ = demo
    result, _ = run
    h, w = img.shape[:2]
    out = viz.draw_plan(img, result, corner="top-right", fraction=0.4)
    hd = viz.hand_diagram(result.plan, height_px=int(h * 0.4))
    inset = (w - hd.shape[1] - 4, 4, w - 4, 4 + hd.shape[0])
    check_draws(img, out, rects(img.shape, inset), rects(img.shape, inset), 0.9)
    assert np.array_equal(out[4 : 4 + hd.shape[0], w - hd.shape[1] - 4 : w - 4], hd)


def test_hand_diagram_shows_force_in_contact_fingers_only(run):
    result, _ = run
    plan = result.plan
    tip = plan.model_copy(
        update={
            "grasp_type": GraspType.TIP,
            "contact_fingers": ["thumb", "index"],
            "finger_forces_n": {
                **{f: 0.0 for f in plan.finger_forces_n},
                "thumb": 2.0,
                "index": 2.0,
            },
        }
    )
    a, b = viz.hand_diagram(plan), viz.hand_diagram(tip)
    assert a.shape == b.shape == (320, 560, 3)
    # the middle..little discs go from filled to hollow: the area right of the index differs
    assert changed(a, b).sum() > 500
    with pytest.raises(InputError, match="height_px"):
        viz.hand_diagram(plan, height_px=10)
    with pytest.raises(InputError, match="no grasp plan"):
        viz.hand_diagram(GraspResult(image_size=(1280, 720)))


def test_overlay_composes_the_stages(demo, run, tmp_path):
    img, _ = demo
    result, _ = run
    out = viz.draw_overlay(img, result)
    assert out.shape == img.shape
    diff = changed(img, out)
    assert diff.any() and not diff[650:, :300].any()  # the empty floor, bottom left, is left alone
    path = viz.write_overlay(img, result, tmp_path / "sub" / "o.png")
    assert np.array_equal(cv2.imread(str(path)), out)
    with pytest.raises(VisgraspError, match="cannot write image"):
        viz.write_overlay(img, result, tmp_path / "o.unknown-suffix")


# ------------------------------------------------------- records of every origin draw the same
def test_json_round_trip_draws_identically(demo, mapped):
    img, _ = demo
    loaded = GraspResult.from_json(mapped.to_json())
    for f in (
        viz.draw_detections,
        viz.draw_marker,
        viz.draw_selection,
        viz.draw_size,
        viz.draw_material,
        viz.draw_weight,
        viz.draw_plan,
        viz.draw_overlay,
    ):
        assert np.array_equal(f(img, mapped), f(img, loaded)), f.__name__


def test_every_step_through_record_draws(demo, run):
    img, _ = demo
    result, stages = run
    seen = {}
    names = []
    for stage, record in stages:
        out = viz.draw_stage(img, stage, record, seen)
        assert out.shape == img.shape and changed(img, out).sum() > 100, stage
        seen[stage] = record
        names.append(stage)
    assert names == ["marker", "detect", "target", "size", "material", "weight", "plan", "result"]
    # a stage record drawn with its context is the same picture as the whole result's
    assert np.array_equal(
        viz.draw_stage(img, "size", seen["size"], seen), viz.draw_size(img, result)
    )
    assert np.array_equal(
        viz.draw_stage(img, "target", seen["target"], seen), viz.draw_selection(img, result)
    )
    with pytest.raises(InputError, match="unknown stage"):
        viz.draw_stage(img, "bogus", None)


# ----------------------------------------------------------------- optional parts missing
def test_result_without_imu_or_mask_still_draws(pipe, demo):
    img, _ = demo
    result = pipe.run(img, None)  # no IMU: the pose falls back, the plan assumes the worst case
    assert result.imu is None and result.target.mask is None and result.material.mask is None
    for f in (
        viz.draw_detections,
        viz.draw_marker,
        viz.draw_selection,
        viz.draw_size,
        viz.draw_material,
        viz.draw_weight,
        viz.draw_plan,
        viz.draw_overlay,
    ):
        assert changed(img, f(img, result)).sum() > 100, f.__name__


def test_records_without_context_still_draw(demo, run):
    img, _ = demo
    result, _ = run
    # a selection without marker or detection list: the target's distance at its centre
    sel = TargetSelection.model_validate(result.selection.model_dump())
    assert changed(img, viz.draw_selection(img, sel)).any()
    # a size without corners or marker: the numbers alone
    size = ObjectSize(width_cm=7.0, height_cm=20.0, method="given")
    out = viz.draw_size(img, size)
    assert changed(img, out)[:120, :400].any() and not changed(img, out)[200:].any()
    # a given material: no probabilities to speak of, no map
    given = MaterialEstimate(label="glass", probabilities={"glass": 1.0}, source="given")
    assert changed(img, viz.draw_material(img, given)).any()
    # a marker without the second IPPE pose, asked for both: one pose drawn, no error
    single = result.marker.model_copy(
        update={
            "alternative_rvec": None,
            "alternative_tvec_cm": None,
            "alternative_reprojection_error_px": None,
            "ambiguous": True,
        }
    )
    assert changed(img, viz.draw_marker(img, single)).any()
    # a weight without density or planning mass, and a detection list without a target
    w = result.weight.model_copy(update={"planning_g": None, "density_g_cm3": None})
    assert changed(img, viz.draw_weight(img, w)).any()
    dets = [Detection(category="cup", bbox_xyxy=(10, 100, 200, 300), score=0.5)]
    out = viz.draw_detections(img, dets)
    assert changed(img, out)[95:305, 5:205].any() and not changed(img, out)[:, 600:].any()


def test_partial_result_of_a_failed_run_draws(pipe):
    photo = np.full((400, 600, 3), 128, np.uint8)
    with pytest.raises(NoMarkerError) as exc:
        pipe.run(photo)
    partial = exc.value.partial
    out = viz.draw_overlay(photo, partial)  # nothing found: nothing drawn, no error
    assert out.shape == photo.shape and np.array_equal(out, photo)


def test_bad_inputs_are_named(demo, run):
    img, _ = demo
    result, _ = run
    with pytest.raises(InputError, match="record was made on a 1280x720 image"):
        viz.draw_marker(cv2.resize(img, (640, 360)), result)
    with pytest.raises(InputError, match="expected a GraspResult or a MarkerPose"):
        viz.draw_marker(img, result.size)
    with pytest.raises(InputError, match="list of Detection"):
        viz.draw_detections(img, [1, 2])
    with pytest.raises(InputError, match="corner"):
        viz.draw_plan(img, result, corner="middle")


# ---------------------------------------------------------------------------- grasp trace
def test_force_trace_plots_the_grasp_log(run):
    pytest.importorskip("matplotlib")
    from visgrasp.cli.grasp import make_backend, simulated_object
    from visgrasp.control.controller import ControllerConfig, SlipController
    from visgrasp.control.log import GraspLog

    result, _ = run
    with make_backend("mock", simulated_object(None, result.plan)) as backend:
        log = SlipController(backend, ControllerConfig()).run(
            result.plan, grasp_type=result.plan.grasp_type
        )
    fig = viz.force_trace(log)
    ax_f, ax_t = fig.axes[:2]
    measured = {ln.get_label(): ln for ln in ax_f.get_lines()}
    for f in log.contact_fingers:
        y = measured[f].get_ydata()
        assert np.allclose(measured[f"_{f} command"].get_ydata(), log.column(f, "command"))
        assert np.allclose(y, [np.nan if v is None else v for v in log.column(f)], equal_nan=True)
    torque = [np.nan if v is None else v for v in log.column("thumb_rotation")]
    assert np.allclose(ax_t.get_lines()[0].get_ydata(), torque, equal_nan=True)
    assert np.allclose(ax_t.get_lines()[1].get_ydata(), log.column("thumb_rotation", "command"))
    pic = viz.figure_to_image(fig)
    assert pic.ndim == 3 and pic.shape[2] == 3 and pic.std() > 5
    empty = GraspLog.model_validate(
        {
            **log.model_dump(),
            "t_s": [],
            "phase": [],
            "slip": [],
            "command": [],
            "effort": [],
            "fsr": [],
        }
    )
    with pytest.raises(InputError, match="no samples"):
        viz.force_trace(empty)
    with pytest.raises(InputError, match="needs a GraspLog"):
        viz.force_trace(result)


# ------------------------------------------------------------------------- README pictures
@pytest.mark.slow
def test_readme_pictures_come_from_the_script(tmp_path):
    """The committed docs/img pictures are what scripts/make_readme_figures.py draws today."""
    import importlib.util
    from pathlib import Path

    pytest.importorskip("PIL")
    root = Path(__file__).resolve().parent.parent
    readme = (root / "README.md").read_text(encoding="utf-8")
    spec = importlib.util.spec_from_file_location(
        "make_readme_figures", root / "scripts" / "make_readme_figures.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    written = mod.make(tmp_path)
    assert [p.name for p in written] == ["overlay.png", "stages.png"]
    for p in written:
        committed = root / "docs" / "img" / p.name
        assert f"docs/img/{p.name}" in readme and committed.stat().st_size < 400_000
        new, old = cv2.imread(str(p)), cv2.imread(str(committed))
        assert new.shape == old.shape
        # a few pixels may move with another torch or OpenCV build; a changed drawing moves many
        assert np.mean(np.abs(new.astype(int) - old.astype(int))) < 2.0, (
            f"re-run the script: {p.name} is stale"
        )
