"""The weight stage under quantile planning: the conservative material, its weight and cap chosen
without a plan per material (`physics.conservative.conservative_choice`), and the same result as
when every material was planned first (`plan_conservative`): over many material rankings, on the
demo frame, and on the committed FPV set.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import cv2
import numpy as np
import pytest

import visgrasp.pipeline as P
from visgrasp.config import ArucoConfig, CameraConfig, PipelineConfig
from visgrasp.detect.detector import GivenBoxesDetector
from visgrasp.detect.sizing import ArucoSizer
from visgrasp.errors import DetectionError, MissingDependencyError
from visgrasp.physics.conservative import conservative_choice, plan_conservative
from visgrasp.physics.force import ForcePlanner
from visgrasp.physics.weight import WeightModel
from visgrasp.records import Detection, ImuReading, MaterialEstimate, ObjectSize

DATA = resources.files("visgrasp") / "data"
FPV = Path(__file__).resolve().parent / "data" / "fpv"


def _planned_all(*args, **kw):
    """The weight stage's choice as it was made before: a plan per material, the plan dropped."""
    mat, weight, plan = plan_conservative(*args, **kw)
    return mat, weight, plan.force_cap_n


def _same(a, b) -> None:
    assert a.model_copy(update={"timings_ms": {}}) == b.model_copy(update={"timings_ms": {}})


@pytest.mark.parametrize("category", ["bottle", "cup", "cell phone", "wine glass", "bowl"])
def test_the_choice_is_plan_conservatives_over_many_material_rankings(category):
    wm, fp = WeightModel(), ForcePlanner()
    imu = ImuReading.model_validate_json((DATA / "demo_imu.json").read_text())
    rng = np.random.default_rng(14)
    known = sorted(PipelineConfig().known_materials())
    chosen = set()
    for i in range(40):
        size = ObjectSize(
            width_cm=float(rng.uniform(3, 15)),
            height_cm=float(rng.uniform(4, 30)),
            width_std_cm=0.3,
            height_std_cm=0.5,
        )
        p = rng.dirichlet(np.full(len(known), 0.4))
        est = MaterialEstimate(
            label=known[int(np.argmax(p))],
            probabilities=dict(zip(known, map(float, p))) if i % 5 else {},
            source="conservative",
            confidence=float(p.max()),
        )
        for reading in (imu, None):
            got = conservative_choice(category, size, est, reading, wm, fp, known)
            ref = _planned_all(category, size, est, reading, wm, fp, known)
            assert got == ref
            chosen.add(got[0].label)
    assert len(chosen) >= 2  # the rankings reach different worst materials


class _Unsure:
    """A material classifier below min_confidence: the pipeline plans conservatively."""

    def classify(self, img, target):
        return MaterialEstimate(
            label="glass",
            probabilities={"glass": 0.45, "plastic": 0.35, "metal": 0.12, "ceramic": 0.08},
            source="classifier",
            confidence=0.45,
        )


def _both(pipe, img, imu, monkeypatch):
    new = pipe.run(img, imu)
    with monkeypatch.context() as mp:
        mp.setattr(P, "conservative_choice", _planned_all)
        old = pipe.run(img, imu)
    return new, old


def test_the_demo_frame_result_is_unchanged(monkeypatch):
    img = cv2.imread(str(DATA / "demo_fpv.jpg"))
    imu = ImuReading.model_validate_json((DATA / "demo_imu.json").read_text())
    pipe = P.Pipeline(material_classifier=_Unsure())
    try:
        new, old = _both(pipe, img, imu, monkeypatch)
    except (
        MissingDependencyError,
        DetectionError,
    ) as exc:  # the default detector's model is an optional extra
        pytest.skip(f"default detector unavailable: {exc}")
    assert new.material.source == "conservative" and new.plan is not None
    assert any(w.startswith("conservative material for planning") for w in new.warnings)
    _same(new, old)


def test_the_fpv_set_results_are_unchanged(monkeypatch):
    from visgrasp.eval.dataset import load_dataset

    ds = load_dataset(FPV)
    c = ds.annotations.camera
    cfg = PipelineConfig(
        camera=CameraConfig(
            width=c.width, height=c.height, fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy, dist=list(c.dist)
        ),
        aruco=ArucoConfig(
            dictionary=ds.marker.dictionary,
            marker_id=ds.marker.marker_id,
            side_cm=ds.marker.side_cm,
        ),
    )
    compared = 0
    for ann in ds:
        t = ann.target
        det = GivenBoxesDetector([Detection(category=t.category, bbox_xyxy=t.bbox_xyxy, score=0.9)])
        pipe = P.Pipeline(
            cfg,
            detector=det,
            sizer=ArucoSizer(cfg.aruco, ds.camera, cfg.sizing),
            material_classifier=_Unsure(),
        )
        try:
            new, old = _both(pipe, ds.load_image(ann), ann.imu, monkeypatch)
        except P.VisgraspError as exc:  # a frame the pipeline refuses refuses both ways
            with monkeypatch.context() as mp, pytest.raises(type(exc)):
                mp.setattr(P, "conservative_choice", _planned_all)
                pipe.run(ds.load_image(ann), ann.imu)
            continue
        _same(new, old)
        compared += 1
    assert compared >= 20


def _unsure_cup_plan(probs, width_cm=9.0, height_cm=10.0):
    """The weight and plan stages (as `run` applies them) on a cup (a 9 x 10 cm mug by default)
    whose material the classifier is unsure of."""
    pipe = P.Pipeline(config=PipelineConfig())
    mug = ObjectSize(width_cm=width_cm, height_cm=height_cm, width_std_cm=0.3, height_std_cm=0.3)
    est = MaterialEstimate(
        label="ceramic", probabilities=probs, source="conservative", confidence=0.4
    )
    return pipe.plan_for("cup", mug, est, ImuReading(roll_deg=-90))


def test_the_warning_does_not_name_a_cap_the_plan_set_aside():
    """A mug read 30% plastic: the plan sets the thin plastic cup's cap aside (it would drop most
    such mugs), and the weight stage's warning says so instead of naming that cap."""
    _, _, plan, warnings = _unsure_cup_plan({"ceramic": 0.5, "metal": 0.2, "plastic": 0.3})
    note = [w for w in warnings if w.startswith("conservative material for planning")]
    assert len(note) == 1 and "capped at" not in note[0] and "set aside" in note[0]
    assert plan.planning_note is not None and "material unknown" in plan.planning_note


def test_the_warning_names_the_cap_the_plan_keeps():
    """A small cup the classifier thinks is plastic: the worst-case cap holds most such cups, so
    it stands and the warning names it."""
    _, _, plan, warnings = _unsure_cup_plan({"plastic": 0.9, "ceramic": 0.1}, 5.0, 6.0)
    note = [w for w in warnings if w.startswith("conservative material for planning")]
    assert len(note) == 1 and "capped at" in note[0]
    assert "material unknown" not in (plan.planning_note or "")
