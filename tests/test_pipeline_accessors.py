"""The Pipeline's public accessors the stream mode uses (`camera_for`, `find_marker`): the same
answers as the marker stage, the pipeline's lock held around its own marker detector, and the
stream going through them (not through the pipeline's private names).
"""

from __future__ import annotations

import threading
from importlib import resources

import cv2
import numpy as np
import pytest

from visgrasp.config import PipelineConfig
from visgrasp.detect.detector import GivenBoxesDetector
from visgrasp.detect.marker import MarkerDetector
from visgrasp.errors import ConfigError, DetectionError, MissingDependencyError
from visgrasp.pipeline import Pipeline
from visgrasp.stream import StreamOptions

DATA = resources.files("visgrasp") / "data"


@pytest.fixture(scope="module")
def demo():
    return cv2.imread(str(DATA / "demo_fpv.jpg"))


def _pipe(**kw) -> Pipeline:
    return Pipeline(detector=GivenBoxesDetector([]), load_default_material_classifier=False, **kw)


def test_camera_for_is_the_configured_camera_or_its_rescaled_intrinsics():
    pipe = _pipe()
    notes: list[str] = []
    assert pipe.camera_for(pipe.camera.width, pipe.camera.height, notes) is pipe.camera
    assert notes == []
    half = pipe.camera_for(pipe.camera.width // 2, pipe.camera.height // 2, notes)
    assert (half.width, half.height) == (pipe.camera.width // 2, pipe.camera.height // 2)
    assert half.K[0, 0] == pytest.approx(pipe.camera.K[0, 0] / 2)
    assert len(notes) == 1 and "rescaled" in notes[0]
    assert pipe.camera_for(640, 360).width == 640  # the notes are optional
    cfg = PipelineConfig()
    cfg.camera.scale_to_image = False
    with pytest.raises(ConfigError, match="calibrated for"):
        _pipe(config=cfg).camera_for(640, 360)


def test_find_marker_is_the_marker_stage_and_holds_the_pipeline_lock(demo):
    seen: list[bool] = []

    class Watching(MarkerDetector):
        """Records, from another thread, whether the pipeline's lock is free during the search."""

        def detect_marker(self, *a, **kw):
            got: list[bool] = []

            def try_lock() -> None:
                got.append(pipe._lock.acquire(blocking=False))
                if got[0]:
                    pipe._lock.release()

            t = threading.Thread(target=try_lock)
            t.start()
            t.join()
            seen.append(not got[0])
            return super().detect_marker(*a, **kw)

    pipe = _pipe()
    pipe.marker_detector = Watching(pipe.config.aruco, pipe.camera)
    cam = pipe.camera_for(demo.shape[1], demo.shape[0])
    marker = pipe.find_marker(demo, None, cam)
    assert seen and all(seen)  # held for the pipeline's own detector
    name, stage = next(iter(pipe.step_through(demo)))  # the marker stage runs first
    assert name == "marker"
    assert np.allclose(marker.corners_px, stage.corners_px)
    assert marker.tvec_cm == pytest.approx(stage.tvec_cm)
    seen.clear()
    own = Watching(pipe.config.aruco, pipe.camera)
    roi = tuple(
        int(v) for v in (*np.min(marker.corners_px, 0) - 40, *np.max(marker.corners_px, 0) + 40)
    )
    again = pipe.find_marker(demo, None, cam, roi=roi, finder=own)
    assert seen and not any(seen)  # a caller's own finder does not wait for the lock
    assert np.allclose(again.corners_px, marker.corners_px, atol=0.05)


def test_the_stream_tracks_through_the_public_accessors(demo):
    calls: list[str] = []

    class Counting(Pipeline):
        def camera_for(self, width, height, warnings=None):
            calls.append("camera_for")
            return super().camera_for(width, height, warnings)

        def find_marker(self, *a, **kw):
            calls.append("find_marker")
            return super().find_marker(*a, **kw)

    pipe = Counting(load_default_material_classifier=False)
    try:
        recs = list(
            pipe.stream(
                [demo, demo.copy()], options=StreamOptions(detect_every=5), material="metal"
            )
        )
    except (
        MissingDependencyError,
        DetectionError,
    ) as exc:  # the default detector's model is an optional extra
        pytest.skip(f"default detector unavailable: {exc}")
    assert [r.mode for r in recs] == ["detect", "track"]
    assert [r.status for r in recs] == ["ok", "ok"]
    # the detection frame (Pipeline.run) and the tracking frame both go through them
    assert calls.count("camera_for") == 2 and calls.count("find_marker") == 2
