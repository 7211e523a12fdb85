"""Video mode: identity kept and size fused over a rendered moving-camera sequence, bad frames
reported per frame without ending the stream, detection frames equal to `Pipeline.run`, the CLI.

The sequence is one half-resolution render (a known phone in the marker plane beside two other
phones) seen by a camera that pans and tilts: a pure camera rotation moves every image point by
the homography K R K^-1, so each frame is the render warped by it, with fresh sensor noise, and
the true boxes are the warped true masks' boxes.
"""

from __future__ import annotations

import json
from importlib import resources

import cv2
import numpy as np
import pytest

from visgrasp.detect.occlusion import box_iou as iou
from visgrasp.errors import ConfigError
from visgrasp.pipeline import Pipeline
from visgrasp.records import Detection, ImuReading, ObjectSize
from visgrasp.stream import SizeFusion, StreamFrame, StreamOptions

from helpers import fresh_python

HALF = dict(width=640, height=360, fx=592.0, fy=624.5, cx=320.0, cy=180.0)
N_FRAMES = 8


class FrameOracle:
    """A detector that knows the true boxes of each frame it is shown (looked up by the pixels)."""

    def __init__(self):
        self.boxes: dict[bytes, list[Detection]] = {}
        self.calls = 0

    def detect(self, image_bgr):
        self.calls += 1
        return list(self.boxes.get(image_bgr.tobytes(), []))


@pytest.fixture(scope="module")
def video():
    pytest.importorskip("pybullet")
    from visgrasp.sim import meshes as mk
    from visgrasp.sim.catalog import Instance
    from visgrasp.sim.render import SceneConfig, render_scene

    cfg = SceneConfig(
        **HALF, n_distractors=(2, 2), distractor_categories=("cell phone",), noise_sigma=0.0
    )
    # a known phone lying in the marker plane (the sizing is then unbiased: see tests/sim/test_render.py)
    phone = Instance(mk.phone(15.0, 7.5, 0.6, 190.0), "flat")
    sc = render_scene(
        3, cfg, target=phone, target_pose={"roll_deg": 0.0, "tilt_deg": 0.0, "depth_offset_cm": 0.0}
    )
    assert [o["category"] for o in sc.objects].count(
        "cell phone"
    ) == 3  # distractors of the same category
    k = np.array([[cfg.fx, 0, cfg.cx], [0, cfg.fy, cfg.cy], [0, 0, 1.0]])
    rng = np.random.default_rng(14)
    oracle, frames, truth_boxes = FrameOracle(), [], []
    for i in range(N_FRAMES):
        r = cv2.Rodrigues(np.array([-0.3 * i, 0.6 * i, 0.1 * i]) * np.pi / 180)[0]
        h = k @ r @ np.linalg.inv(k)
        img = cv2.warpPerspective(sc.image_bgr, h, (cfg.width, cfg.height), flags=cv2.INTER_LINEAR)
        img = np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
        dets = []
        for obj, mask in zip(sc.objects, sc.masks, strict=True):
            ys, xs = np.nonzero(
                cv2.warpPerspective(
                    mask.astype(np.uint8), h, (cfg.width, cfg.height), flags=cv2.INTER_NEAREST
                )
            )
            box = (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))
            dets.append(Detection(category=obj["category"], bbox_xyxy=box, score=0.9))
            if obj["is_target"]:
                truth_boxes.append(box)
        oracle.boxes[img.tobytes()] = dets
        frames.append(img)
    (target,) = [o for o in sc.objects if o["is_target"]]
    return frames, truth_boxes, oracle, target["size_cm"]


def _pipe(oracle):
    return Pipeline(detector=oracle, load_default_material_classifier=False)


def test_rendered_video_keeps_identity_and_size_uncertainty_falls_with_views(video):
    frames, truth_boxes, oracle, (true_w, true_h) = video
    recs = list(
        _pipe(oracle).stream(frames, options=StreamOptions(detect_every=2), material="plastic")
    )
    assert [r.status for r in recs] == ["ok"] * N_FRAMES
    assert [r.mode for r in recs] == ["detect", "track"] * (N_FRAMES // 2)
    assert {r.track_id for r in recs} == {0}  # the same phone all the way, not another one
    for r, truth in zip(recs, truth_boxes, strict=True):  # tracked boxes follow the camera's motion
        assert iou(r.target.bbox_xyxy, truth) > 0.8, (r.index, r.mode, r.target.bbox_xyxy, truth)
    detects = [r for r in recs if r.mode == "detect"]
    assert [r.size_views for r in detects] == [1, 2, 3, 4]
    w_std = [r.size.width_std_cm for r in detects]
    h_std = [r.size.height_std_cm for r in detects]
    assert all(a > b for a, b in zip(w_std, w_std[1:])) and all(
        a > b for a, b in zip(h_std, h_std[1:])
    )
    single = detects[0].result.size
    fused = recs[-1].size
    assert abs(fused.width_cm - true_w) <= single.width_std_cm
    assert abs(fused.height_cm - true_h) <= single.height_std_cm
    # the plan is there on every frame, its age counted from the last full detection
    assert all(r.plan is not None for r in recs)
    assert [r.plan_age_frames for r in recs] == [0, 1] * (N_FRAMES // 2)
    assert all(r.weight.plan_g > 0 for r in recs)
    assert StreamFrame.from_json(recs[-1].to_json()) == recs[-1]


def test_detection_frames_equal_run(video):
    frames, _, oracle, _ = video
    pipe = _pipe(oracle)
    recs = list(pipe.stream(frames[:4], options=StreamOptions(detect_every=2)))
    detects = [r for r in recs if r.mode == "detect"]
    assert len(detects) == 2
    for r in detects:
        alone = pipe.run(frames[r.index])
        assert r.result.model_copy(update={"timings_ms": {}}) == alone.model_copy(
            update={"timings_ms": {}}
        )
    first = detects[0]  # one view: the stream's plan is run's plan
    assert first.plan == first.result.plan and first.size == first.result.size


def test_tracked_frames_are_planned_by_the_pipelines_own_planner(video):
    """A tracked frame's plan comes from the same weight and plan policy as `run` (the quantile
    planner by default), on the fused size: not from a second, less cautious rule."""
    frames, _, oracle, _ = video
    pipe = _pipe(oracle)
    assert pipe.config.force.planning == "quantile"
    recs = list(pipe.stream(frames[:4], options=StreamOptions(detect_every=2), material="glass"))
    tracked = [r for r in recs if r.mode == "track"]
    assert tracked and all(r.plan is not None for r in tracked)
    for r in tracked:
        assert r.plan.planning == "quantile" and r.plan.p_hold is not None
        _, weight, plan, _ = pipe.plan_for(r.target.category, r.size, r.material, None)
        assert plan == r.plan and weight == r.weight


def test_demo_frame_stream_equals_run():
    data = resources.files("visgrasp") / "data"
    imu = ImuReading.model_validate_json((data / "demo_imu.json").read_text())
    img = cv2.imread(str(data / "demo_fpv.jpg"))
    pipe = Pipeline(load_default_material_classifier=False)
    try:
        alone = pipe.run(img, imu, material="metal")
    except Exception as exc:  # the default detector's model is an optional extra
        pytest.skip(f"default detector unavailable: {exc}")
    recs = list(
        pipe.stream(
            [img, img.copy(), img.copy()],
            [imu] * 3,
            options=StreamOptions(detect_every=2),
            material="metal",
        )
    )
    assert [r.mode for r in recs] == ["detect", "track", "detect"]
    for r in (recs[0], recs[2]):
        assert r.result.model_copy(update={"timings_ms": {}}) == alone.model_copy(
            update={"timings_ms": {}}
        )
    assert recs[1].track_score > 0.95 and recs[1].target.bbox_xyxy == pytest.approx(
        alone.target.bbox_xyxy, abs=2.5
    )


def test_bad_frames_are_reported_and_the_stream_goes_on(video, tmp_path):
    frames, truth_boxes, oracle, _ = video
    cut = tmp_path / "cut.jpg"
    cut.write_bytes(cv2.imencode(".jpg", frames[2])[1].tobytes()[:5000])
    no_marker = np.full_like(frames[0], 128)
    seq = [
        frames[0],
        None,
        frames[1],
        no_marker,
        frames[2],
        cut,
        np.zeros((5,), np.uint8),
        frames[3],
        frames[4],
    ]
    recs = list(_pipe(oracle).stream(seq, options=StreamOptions(detect_every=0)))
    assert [r.status for r in recs] == [
        "ok",
        "dropped",
        "ok",
        "no-marker",
        "ok",
        "corrupt",
        "corrupt",
        "ok",
        "ok",
    ]
    assert [r.mode for r in recs] == [
        "detect",
        "none",
        "track",
        "none",
        "detect",
        "none",
        "none",
        "track",
        "track",
    ]
    for r in recs:
        assert (r.message is None) == (r.status == "ok")
        if r.message:
            assert "\n" not in r.message
    assert "dropped" in recs[1].message and "marker" in recs[3].message
    assert "cut.jpg" in recs[5].message and "shape" in recs[6].message
    assert recs[4].refresh_reason == "after the marker was lost"
    # a dropped or corrupt frame keeps the last plan, with its age; losing the marker drops the track
    assert recs[1].plan is not None and recs[1].plan_age_frames == 1
    assert recs[3].plan is None and recs[3].track_id is None
    assert recs[6].plan is not None and recs[6].plan_age_frames == 2
    assert (
        recs[4].track_id == 1 and recs[-1].track_id == 1
    )  # a new track after the marker came back
    assert iou(recs[-1].target.bbox_xyxy, truth_boxes[4]) > 0.8


def test_a_bad_imu_reading_is_reported_per_frame(video):
    frames, _, oracle, _ = video
    recs = list(_pipe(oracle).stream(frames[:3], [{"roll_deg": 0.0}, {"roll_deg": True}, None]))
    assert [r.status for r in recs] == ["ok", "error", "ok"]
    assert "frame 1" in recs[1].message and "boolean" in recs[1].message


def test_size_fusion_is_inverse_variance():
    a = ObjectSize(width_cm=10.0, height_cm=20.0, width_std_cm=1.0, height_std_cm=2.0)
    b = ObjectSize(width_cm=12.0, height_cm=20.0, width_std_cm=2.0, height_std_cm=2.0)
    f = SizeFusion()
    assert f.add(a) == a
    got = f.add(b)
    assert got.width_cm == pytest.approx((10 / 1 + 12 / 4) / (1 + 1 / 4))
    assert got.width_std_cm == pytest.approx((1 + 1 / 4) ** -0.5)
    assert got.height_cm == pytest.approx(20.0) and got.height_std_cm == pytest.approx(2 / 2**0.5)


@pytest.mark.parametrize(
    "kw",
    [
        dict(detect_every=-1),
        dict(track_scale=0.0),
        dict(min_track_score=1.5),
        dict(same_track_iou=0.0),
        dict(relabel_iou=1.5),
    ],
)
def test_stream_options_are_checked(kw):
    with pytest.raises(ConfigError):
        StreamOptions(**kw)


def test_cli_stream_prints_one_json_line_per_frame(video, tmp_path, capsys):
    from visgrasp.cli import main

    frames = video[0][:4]
    path = tmp_path / "clip.avi"
    out = cv2.VideoWriter(
        str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (HALF["width"], HALF["height"])
    )
    if not out.isOpened():
        pytest.skip("OpenCV here cannot write MJPG video")
    for f in frames:
        out.write(f)
    out.release()
    cfg = tmp_path / "given.toml"
    cfg.write_text('[detector]\nbackend = "given"\n')
    assert (
        main(
            [
                "run",
                str(path),
                "--stream",
                "--jsonl",
                "--config",
                str(cfg),
                "--material",
                "plastic",
                "--background-detect",
            ]
        )
        == 0
    )
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(frames)
    recs = [StreamFrame.model_validate(json.loads(line)) for line in lines]
    assert [r.index for r in recs] == list(range(len(frames)))
    assert recs[0].status == "no-target"  # the given-boxes detector has no boxes: said per frame
    assert recs[0].marker is not None


@pytest.mark.parametrize(
    "argv, text",
    [
        (["run", "missing.mp4", "--stream"], "video file not found"),
        (["run", "x.jpg", "--jsonl"], "--jsonl is for --stream"),
    ],
)
def test_cli_stream_errors_are_one_line(argv, text, capsys):
    from visgrasp.cli import main

    assert main(argv) != 0
    err = capsys.readouterr().err
    assert text in err and len(err.strip().splitlines()) == 1


def test_import_and_command_line_stay_light():
    """`import visgrasp` and building the command line load neither torch, cv2 nor the renderer."""
    code = (
        "import sys, visgrasp; from visgrasp.cli import build_parser; build_parser(); "
        "heavy = [m for m in ('torch', 'cv2', 'pybullet', 'torchvision', 'scipy', 'matplotlib') if m in sys.modules]; "
        "assert not heavy, heavy"
    )
    fresh_python(code)


def test_material_classifier_loaded_in_the_background_gives_the_same_result():
    data = resources.files("visgrasp") / "data"
    img = cv2.imread(str(data / "demo_fpv.jpg"))
    now = Pipeline()
    if now.material_classifier is None:
        pytest.skip(f"no shipped material classifier here: {now.material_load_note}")
    try:
        ref = now.run(img)
    except Exception as exc:
        pytest.skip(f"default detector unavailable: {exc}")
    later = Pipeline(load_in_background=True)
    got = later.run(img)
    assert later.material_classifier is not None
    assert got.model_copy(update={"timings_ms": {}}) == ref.model_copy(update={"timings_ms": {}})


def test_a_view_that_disagrees_restarts_the_size_fusion():
    f, notes = SizeFusion(), []
    for _ in range(3):
        f.add(ObjectSize(width_cm=7.0, height_cm=20.0, width_std_cm=0.3, height_std_cm=0.8), notes)
    assert len(f.views) == 3 and not notes
    got = f.add(
        ObjectSize(width_cm=12.0, height_cm=20.0, width_std_cm=0.3, height_std_cm=0.8), notes
    )
    assert len(f.views) == 1 and got.width_cm == 12.0 and "restarted" in notes[0]


def test_a_scene_change_under_the_target_calls_a_full_detection(video):
    frames, truth_boxes, oracle, _ = video
    changed = frames[2].copy()
    x0, y0, x1, y1 = (int(v) for v in truth_boxes[2])
    changed[y0:y1, x0:x1] = np.random.default_rng(1).integers(
        0, 255, (y1 - y0, x1 - x0, 3), dtype=np.uint8
    )
    recs = list(
        _pipe(oracle).stream(
            [frames[0], frames[1], changed, frames[3]], options=StreamOptions(detect_every=0)
        )
    )
    assert [r.mode for r in recs] == ["detect", "track", "none", "detect"]
    assert recs[2].status == "no-target" and recs[2].refresh_reason is None
    assert recs[2].plan is not None  # the last plan stays available meanwhile
    assert recs[3].refresh_reason.startswith("target lost by the tracker")
    assert recs[3].track_id == recs[0].track_id  # the same object when it is seen again


def test_background_detection_keeps_tracking_and_takes_results_in_later(video):
    from visgrasp.stream import Streamer

    frames, truth_boxes, oracle, _ = video
    pipe = _pipe(oracle)
    st = Streamer(
        pipe, StreamOptions(detect_every=2, background_detection=True), material="plastic"
    )
    recs = []
    for i, f in enumerate(frames):
        recs.append(st.step(i, f))
        st.wait()  # the test waits for each detection, so that it is taken in at the next frame
    st.close()
    assert [r.status for r in recs] == ["ok"] * N_FRAMES
    assert [r.mode for r in recs] == ["detect"] + ["track"] * (
        N_FRAMES - 1
    )  # never stopped to detect
    assert {r.track_id for r in recs} == {0}
    merged = [r for r in recs if r.result is not None and r.mode == "track"]
    assert [r.result_index for r in merged] == [2, 4, 6] and [r.index for r in merged] == [3, 5, 7]
    for r in merged:  # each one is run's result on the frame it is of
        alone = pipe.run(frames[r.result_index], material="plastic")
        assert r.result.model_copy(update={"timings_ms": {}}) == alone.model_copy(
            update={"timings_ms": {}}
        )
        assert r.plan_age_frames == 1
    assert recs[-1].size_views == 4
    for r, truth in zip(recs, truth_boxes, strict=True):
        assert iou(r.target.bbox_xyxy, truth) > 0.8


def test_a_periodic_detection_that_misses_keeps_the_tracked_target(video):
    frames, truth_boxes, oracle, _ = video
    blind = FrameOracle()
    blind.boxes = dict(oracle.boxes)
    blind.boxes[frames[2].tobytes()] = []  # the detector misses the target in frame 2 only
    recs = list(
        _pipe(blind).stream(frames[:6], options=StreamOptions(detect_every=2), material="plastic")
    )
    assert [r.status for r in recs] == ["ok"] * 6
    assert [r.mode for r in recs] == ["detect", "track", "track", "track", "detect", "track"]
    assert any("found no target" in w and "tracked target is kept" in w for w in recs[2].warnings)
    assert recs[3].plan_age_frames == 3 and recs[4].plan_age_frames == 0
    assert {r.track_id for r in recs} == {0}
    assert iou(recs[3].target.bbox_xyxy, truth_boxes[3]) > 0.8


def test_a_planning_failure_on_a_tracked_frame_is_reported_not_raised(video):
    from visgrasp.errors import WeightError
    from visgrasp.physics.weight import WeightModel

    class FailsAfterFirst(WeightModel):
        calls = 0

        def estimate(self, *a, **k):
            FailsAfterFirst.calls += 1
            if FailsAfterFirst.calls > 1:
                raise WeightError("weight out of range")
            return super().estimate(*a, **k)

    frames, _, oracle, _ = video
    pipe = Pipeline(
        detector=oracle, weight_model=FailsAfterFirst(), load_default_material_classifier=False
    )
    recs = list(pipe.stream(frames[:3], options=StreamOptions(detect_every=0), material="plastic"))
    assert [r.status for r in recs] == ["ok", "error", "error"]
    assert "weight out of range" in recs[1].message
    assert (
        recs[1].plan is not None and recs[1].plan == recs[0].plan
    )  # the last good plan, with its age


def test_schema_command_knows_the_stream_record(capsys):
    from visgrasp.cli import main

    assert main(["schema", "StreamFrame"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert {"index", "status", "mode", "plan", "plan_age_frames", "size_views"} <= set(
        schema["properties"]
    )


def test_a_relabelled_detection_keeps_the_identity_and_the_voted_category(video):
    # the COCO SSD calls the demo's bottle a vase on a few frames: a background refresh landing on
    # one of them started a new identity (3 on the demo-like stream); the same box relabelled is
    # the same object, and the track keeps the category its detections scored highest
    frames, truth_boxes, oracle, _ = video
    relabel = FrameOracle()
    relabel.boxes = dict(oracle.boxes)
    key = frames[2].tobytes()
    relabel.boxes[key] = [
        d.model_copy(update={"category": "knife", "score": 0.6})
        if tuple(d.bbox_xyxy) == tuple(truth_boxes[2])
        else d
        for d in oracle.boxes[key]
    ]
    recs = list(
        _pipe(relabel).stream(frames[:6], options=StreamOptions(detect_every=2), material="plastic")
    )
    assert [r.status for r in recs] == ["ok"] * 6, [r.message for r in recs]
    assert [r.mode for r in recs] == ["detect", "track"] * 3
    assert recs[2].result.target.category == "knife"  # run's own result on that frame
    assert {r.track_id for r in recs} == {0}
    assert {r.target.category for r in recs} == {"cell phone"}  # 0.9 + 0.9 against 0.6
    assert recs[-1].size_views == 3  # the relabelled view is fused with the others


def test_only_a_close_overlap_lets_another_category_keep_the_identity():
    from visgrasp.stream import _Track

    opt = StreamOptions()
    track = _Track.__new__(_Track)
    track.category = "bottle"
    box = (100.0, 100.0, 200.0, 300.0)
    shifted = (130.0, 100.0, 230.0, 300.0)  # IoU 0.54 with box
    assert 0.3 < iou(box, shifted) < 0.7
    same = Detection(category="bottle", bbox_xyxy=shifted)
    other = Detection(category="vase", bbox_xyxy=shifted)
    close = Detection(category="vase", bbox_xyxy=(102.0, 98.0, 203.0, 301.0))
    assert track.same_object(same, box, opt)
    assert not track.same_object(other, box, opt)
    assert track.same_object(close, box, opt)
