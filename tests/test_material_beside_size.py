"""The material classifier run in a worker thread beside the size stage: the same result, warnings
in the same order and the same errors as one stage after the other.
"""

from __future__ import annotations

import threading
from importlib import resources

import cv2
import pytest

from visgrasp.errors import ConfigError, DetectionError, InputError, MissingDependencyError
from visgrasp.pipeline import Pipeline
from visgrasp.records import ImuReading, MaterialEstimate

DATA = resources.files("visgrasp") / "data"


@pytest.fixture(scope="module")
def demo():
    img = cv2.imread(str(DATA / "demo_fpv.jpg"))
    return img, ImuReading.model_validate_json((DATA / "demo_imu.json").read_text())


class Recording:
    """A classifier that says which thread it ran in (and can fail as told)."""

    def __init__(self, fail: Exception | None = None):
        self.threads: list[str] = []
        self.fail = fail

    def classify(self, img, target):
        self.threads.append(threading.current_thread().name)
        if self.fail is not None:
            raise self.fail
        return MaterialEstimate(
            label="plastic",
            probabilities={"plastic": 0.55, "glass": 0.45},
            source="classifier",
            confidence=0.55,
        )


def _both(clf, img, imu):
    pipe = Pipeline(material_classifier=clf)
    try:
        beside = pipe.run(img, imu)
    except (
        MissingDependencyError,
        DetectionError,
    ) as exc:  # the default detector's model is an optional extra
        pytest.skip(f"default detector unavailable: {exc}")
    pipe.material_beside_size = False
    after = pipe.run(img, imu)
    return beside, after


def _same(a, b) -> None:
    assert a.model_copy(update={"timings_ms": {}}) == b.model_copy(update={"timings_ms": {}})


def test_the_result_and_its_warnings_are_the_same(demo):
    clf = Recording()
    beside, after = _both(clf, *demo)
    _same(beside, after)
    assert clf.threads[0].startswith("visgrasp-material")  # it did run beside the size stage
    assert clf.threads[1] == threading.current_thread().name
    assert any("material classifier unsure" in w for w in beside.warnings)


def test_the_shipped_classifier_gives_the_same_result(demo):
    pipe = Pipeline()
    if pipe.material_classifier is None:
        pytest.skip(f"no shipped classifier here: {pipe.material_load_note}")
    try:
        beside = pipe.run(*demo)
    except (MissingDependencyError, DetectionError) as exc:
        pytest.skip(f"default detector unavailable: {exc}")
    pipe.material_beside_size = False
    _same(beside, pipe.run(*demo))


def test_a_classifier_that_cannot_run_is_the_same_note_in_the_same_place(demo):
    beside, after = _both(Recording(fail=InputError("target crop too small")), *demo)
    _same(beside, after)
    assert any("could not run (target crop too small)" in w for w in beside.warnings)


@pytest.mark.parametrize("beside", [True, False])
def test_a_classifier_error_is_raised_at_the_material_stage(demo, beside):
    pipe = Pipeline(material_classifier=Recording(fail=ConfigError("classifier misconfigured")))
    pipe.material_beside_size = beside
    stages = []
    with pytest.raises(ConfigError, match="classifier misconfigured") as info:
        for name, _ in pipe.step_through(*demo):
            stages.append(name)
    assert stages[-1] == "size"  # the size stage finished; the error is the material stage's
    assert info.value.partial.size is not None and info.value.partial.material is None


def test_given_material_and_no_classifier_start_no_thread(demo):
    clf = Recording()
    pipe = Pipeline(material_classifier=clf)
    r = pipe.run(*demo, material="metal")
    assert clf.threads == [] and r.material.source == "given"
    none = Pipeline(load_default_material_classifier=False)
    r = none.run(*demo)
    assert none._material_pool is None and r.material.source == "conservative"
