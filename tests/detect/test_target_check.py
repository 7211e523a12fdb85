"""The photo check of the head's boxes only where it can change the target
(detect/target_check.py, ``detector.photo_check_head_scope`` "target")."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from visgrasp.config import ArucoConfig, DetectorConfig
from visgrasp.detect.multipass import cross_class_suppress, drop_cup_handles, merge_detections
from visgrasp.detect.photo_check import IMAGENET_CLASSES
from visgrasp.detect.target import drop_marker_only, select_target, target_rank
from visgrasp.detect.target_check import UNCHECKED, check_for_target, overlap_groups
from visgrasp.errors import NoTargetError
from visgrasp.records import Detection

from helpers import square_marker

IMG = np.zeros((480, 640, 3), np.uint8)
CATS = ["cup", "bowl", "bottle", "spoon", "sports ball", "fork"]  # fork: no ImageNet class


def _det(cat, box, score=0.8, source="head"):
    return Detection(category=cat, bbox_xyxy=box, score=score, source=source)


def _marker(cx=320.0, cy=240.0, s=8.0):
    return square_marker(cx, cy, s)


class _Relabel:
    """A photo check that gives each box of a category with ImageNet classes (as
    `PhotoCheck.relabel`) the category ``table`` names for its box, and records which boxes it
    was asked about."""

    def __init__(self, table):
        self.table, self.asked = table, []

    def __call__(self, image, dets):
        self.asked += [d.bbox_xyxy for d in dets]
        out = []
        for d in dets:
            cat = self.table.get(d.bbox_xyxy)
            if d.category in IMAGENET_CLASSES and cat is not None and cat != d.category:
                d = d.model_copy(update={"category": cat, "source": f"{d.source}+PhotoCheck"})
            out.append(d)
        return out


def _finish(nms_iou=0.5, cross=0.3, share=0.5, cap=50):
    def finish(dets, head):
        out = merge_detections([dets, head], nms_iou, cap)
        out = cross_class_suppress(out, cross) if cross is not None else out
        return drop_cup_handles(out, share)

    return finish


def _target(dets, marker):
    try:
        t = select_target(drop_marker_only(dets, marker), marker).target
    except NoTargetError:
        return None
    return (t.category, t.bbox_xyxy, t.score, t.source)


def test_overlap_groups_join_boxes_that_touch_directly_or_through_others():
    boxes = [(0, 0, 10, 10), (9, 9, 20, 20), (19, 0, 30, 9.5), (50, 50, 60, 60), (61.5, 50, 70, 60)]
    assert overlap_groups(boxes) == [0, 0, 0, 3, 3]  # 1.5 px apart: within the 1 px margins
    assert overlap_groups(boxes, touch_px=0.0) == [0, 0, 0, 3, 4]
    assert overlap_groups([]) == []


def test_far_head_boxes_are_not_classified_and_say_so():
    m = _marker()
    near = _det("sports ball", (300.0, 250.0, 340.0, 290.0), 0.8)  # below the marker: the target
    far = _det("cup", (520.0, 20.0, 600.0, 100.0), 0.9)  # up and to the right, far away
    rel = _Relabel({near.bbox_xyxy: "bowl", far.bbox_xyxy: "bottle"})
    out, checked = check_for_target(IMG, [], [near, far], rel, _finish(), target_rank(m), 50)
    assert checked == 1 and rel.asked == [near.bbox_xyxy]
    by_box = {d.bbox_xyxy: d for d in out}
    assert by_box[near.bbox_xyxy].category == "bowl"
    assert by_box[near.bbox_xyxy].source == "head+PhotoCheck"
    assert by_box[far.bbox_xyxy].category == "cup"  # not what the check would have said
    assert by_box[far.bbox_xyxy].source == "head" + UNCHECKED


def test_an_ssd_box_nearer_than_every_head_box_settles_the_target_alone():
    m = _marker()
    ssd = _det("cup", (300.0, 250.0, 340.0, 290.0), 0.9, "ssd")
    head = [_det("bowl", (100.0, 300.0, 160.0, 360.0)), _det("spoon", (450.0, 100.0, 480.0, 200.0))]
    rel = _Relabel({h.bbox_xyxy: "cup" for h in head})
    out, checked = check_for_target(IMG, [ssd], head, rel, _finish(), target_rank(m), 50)
    assert checked == 0 and rel.asked == []
    assert _target(out, m) == ("cup", ssd.bbox_xyxy, 0.9, "ssd")


def test_a_head_box_overlapping_the_target_is_checked_even_when_far_in_rank():
    # the head's wide box overlaps the SSD's cup: relabelled a cup with a higher score it takes
    # the cup's place in class-aware NMS, so the target would change without its check
    m = _marker()
    ssd = _det("cup", (300.0, 250.0, 340.0, 290.0), 0.6, "ssd")
    wide = _det("bowl", (295.0, 245.0, 350.0, 300.0), 0.9)  # IoU 0.53, ranked behind the cup
    rel = _Relabel({wide.bbox_xyxy: "cup"})
    finish = _finish(cross=None)
    out, checked = check_for_target(IMG, [ssd], [wide], rel, finish, target_rank(m), 50)
    full = finish([ssd], rel(IMG, [wide]))
    assert checked == 1 and _target(out, m) == _target(full, m)
    assert _target(out, m)[1] == wide.bbox_xyxy


def test_a_head_box_tied_in_rank_with_the_best_is_checked():
    # Eq. 4 gives both 15 (centres 30 px below, 30 px left of the marker); the tie goes to the
    # higher score, the head's box, whose category only the check tells
    m = _marker()
    ssd = _det("cup", (315.0, 265.0, 325.0, 275.0), 0.5, "ssd")
    head = _det("bowl", (285.0, 235.0, 295.0, 245.0), 0.9)
    assert list(target_rank(m)([ssd, head])) == [15.0, 15.0]
    rel = _Relabel({head.bbox_xyxy: "cup"})
    out, checked = check_for_target(IMG, [ssd], [head], rel, _finish(), target_rank(m), 50)
    assert checked == 1 and _target(out, m) == ("cup", head.bbox_xyxy, 0.9, "head+PhotoCheck")


def test_more_boxes_than_the_merge_keeps_checks_them_all():
    m = _marker()
    head = [_det("bowl", (10.0 * k, 10.0, 10.0 * k + 5, 15.0)) for k in range(1, 5)]
    rel = _Relabel({})
    _, checked = check_for_target(IMG, [], head, rel, _finish(cap=3), target_rank(m), 3)
    assert checked == 4 and len(rel.asked) == 4


def test_without_checkable_head_boxes_nothing_is_classified():
    m = _marker()
    rel = _Relabel({})
    fork = _det("fork", (300.0, 250.0, 320.0, 300.0))
    out, checked = check_for_target(IMG, [], [fork], rel, _finish(), target_rank(m), 50)
    assert checked == 0 and rel.asked == [] and out == [fork]


def test_target_rank_is_eq4_with_marker_only_boxes_last():
    m = _marker()
    marker_box = _det("cell phone", (310.0, 230.0, 330.0, 250.0))  # the printed marker itself
    cup = _det("cup", (300.0, 250.0, 340.0, 290.0))
    r = target_rank(m)([marker_box, cup])
    assert r[0] == float("inf") and r[1] == pytest.approx(15.0)  # 0.5 * 0 + 0.5 * -30 + 30
    keep = target_rank(m, drop_config=ArucoConfig(marker_only_max_sides=None))([marker_box])
    assert keep[0] < float("inf")


_box = st.tuples(
    st.integers(0, 600), st.integers(0, 440), st.integers(8, 200), st.integers(8, 200)
).map(lambda t: (float(t[0]), float(t[1]), float(t[0] + t[2]), float(t[1] + t[3])))
_dets = st.lists(
    st.tuples(st.sampled_from(CATS), _box, st.integers(1, 100), st.sampled_from(CATS)),
    max_size=9,
)


@settings(max_examples=300, deadline=None)
@given(_dets, _dets, st.integers(0, 640), st.integers(0, 480), st.booleans())
def test_the_target_is_the_full_checks_whatever_the_boxes(ssd_raw, head_raw, mx, my, cross):
    m = _marker(float(mx), float(my))
    ssd = [_det(c, b, s / 100, "ssd") for c, b, s, _ in ssd_raw]
    head = [_det(c, b, s / 100) for c, b, s, _ in head_raw]
    rel = _Relabel({b: new for _, b, _, new in head_raw})
    finish = _finish(cross=0.3 if cross else None)
    full = finish(ssd, rel(IMG, head))
    rel.asked = []
    out, checked = check_for_target(IMG, ssd, head, rel, finish, target_rank(m), 50)
    assert _target(out, m) == _target(full, m)
    assert checked == len(rel.asked) <= sum(h.category != "fork" for h in head)
    # the boxes checked are those of the full check; the others keep the head's category
    assert {d.bbox_xyxy for d in out} <= {d.bbox_xyxy for d in [*ssd, *head]}


class _Fixed:
    """A base detector that answers ``dets`` on the whole upright frame, nothing on others."""

    def __init__(self, dets):
        self.dets = dets

    def detect(self, image_bgr, long_px=None):
        return list(self.dets) if image_bgr.shape == IMG.shape else []


class _CountingClassifier:
    """ImageNet probabilities that put 0.9 on a bowl class, counting the views it is shown."""

    def __init__(self):
        self.views = 0

    def probs(self, rgb):
        from visgrasp.detect.photo_check import IMAGENET_CLASSES

        self.views += len(rgb)
        p = np.zeros((len(rgb), 1000))
        p[:, 0] = 0.1
        p[:, next(iter(IMAGENET_CLASSES["bowl"]))] = 0.9
        return p


def test_union_checks_for_the_target_only_when_handed_the_rule():
    from visgrasp.detect.multipass import MarkerGatedUnion, detect_with_marker

    near = _det("sports ball", (300.0, 250.0, 340.0, 290.0), 0.8)
    far = _det("cup", (520.0, 20.0, 600.0, 100.0), 0.85)
    cfg = DetectorConfig(  # the marker's ROI is the whole frame: one pass each
        roi_marker_sides=100.0,
        learned_roi_marker_sides=None,
        learned_zoom_passes=[],
        tta_rotations_deg=[],
    )
    m = _marker()
    outs = {}
    for scope in ("all", "target"):
        det = MarkerGatedUnion(
            _Fixed([]),
            _Fixed([near, far]),
            cfg.model_copy(update={"photo_check_head_scope": scope}),
        )
        clf = _CountingClassifier()
        det.photo_check._classifier = clf
        out = detect_with_marker(det, IMG, m.corners_px, target_rank(m))
        outs[scope] = (out, clf.views, det.last_checked)
        plain = det.detect(IMG, marker_corners_px=m.corners_px)  # no rule: every box checked
        assert sorted(d.category for d in plain) == ["bowl", "bowl"]
    assert outs["all"][1:] == (4, 2) and outs["target"][1:] == (2, 1)
    assert _target(outs["all"][0], m) == _target(outs["target"][0], m)
    assert {(d.category, d.source) for d in outs["target"][0]} == {
        ("bowl", "head+PhotoCheck"),
        ("cup", "head" + UNCHECKED),
    }


def test_a_subclass_whose_detect_takes_no_rule_is_called_without_it():
    from visgrasp.detect.multipass import MarkerGatedUnion, detect_with_marker

    class Old(MarkerGatedUnion):
        def detect(self, image_bgr, marker_corners_px=None):
            return super().detect(image_bgr, marker_corners_px=marker_corners_px)

    cfg = DetectorConfig(learned_zoom_passes=[], tta_rotations_deg=[])
    old = Old(_Fixed([]), _Fixed([]), cfg)
    m = _marker()
    assert detect_with_marker(old, IMG, m.corners_px, target_rank(m)) == []


def test_pipeline_hands_the_rule_only_for_eq4_selectors():
    from visgrasp.detect.target import TargetSelector
    from visgrasp.pipeline import Pipeline

    pipe = Pipeline(load_default_material_classifier=False)
    assert pipe._target_rank(_marker()) is not None  # the ArucoSizer's own Eq. 4-5

    class Other(TargetSelector):
        def select_target(self, detections, marker):
            return super().select_target(detections[::-1], marker)

    other = Pipeline(load_default_material_classifier=False, target_selector=Other())
    assert other._target_rank(_marker()) is None


def test_onnx_classifier_gives_each_view_the_same_probabilities_in_any_batch():
    # check_for_target classifies a frame's boxes in several batches: exact only if a view's
    # probabilities do not depend on the batch it is in
    pytest.importorskip("onnxruntime")
    from visgrasp.detect.photo_check import ImageNetClassifier

    clf = ImageNetClassifier()
    rgb = np.random.default_rng(3).integers(0, 256, (4, 224, 224, 3), dtype=np.uint8)
    whole = clf.probs(rgb)
    parts = np.concatenate([clf.probs(rgb[:1]), clf.probs(rgb[1:3]), clf.probs(rgb[3:])])
    assert np.array_equal(whole, parts)
