"""Two exact savings in the photo check's detector, each against the way it was: prints only,
never writes docs/benchmarks.md (docs/detectors.md has the figures).

With a marker, the check of the head's boxes on every head-only box against only where it can
change the target (``detector.photo_check_head_scope`` "all" / "target", detect/target_check.py):

  frames   MarkerGatedUnion.detect with the target rule (`detect.target.target_rank`, default
           ArucoConfig) under both scopes, interleaved per frame, alternating which runs first:
           the committed FPV set (frames with a marker; detect CPU ms, process_time, and wall ms,
           the forwards not memoized; --reps passes over it), then the labelled real scenes with a 17 px
           marker 50 px right of each labelled object (as e2e_detection_study.py detection:
           found, unmatched, the target right, and whether both scopes pick the same target)
  replay   the default Pipeline under both scopes on the cached e2e paper scenes of --seed
           (validation seeds 3 and up, never 0-2; e2e_detection_study.py's cache and memoized
           SSD and head forwards; the photo check's forwards are not memoized): the targets
           (category, score, box, source) of both, the detection lists, detect CPU ms

Without a marker, the SSD's own passes run, or taken from the weak passes' detections
(MarkerGatedUnion.derive_alone False / True, the factory's detector for DetectorConfig()):
  photos   the labelled TrashNet photos and the 9 real scenes (shared data), and coffee.png:
           whether the detections are identical, TrashNet true category found, real-scene
           objects found, detect CPU ms; interleaved per photo, alternating which runs first

Run: nice -n 10 env PYTHONPATH=src .venv/bin/python benchmarks/photo_check_cost.py frames
     nice -n 10 env PYTHONPATH=src .venv/bin/python benchmarks/photo_check_cost.py replay \
         --seed 3 4 5 6 --cache DIR
     nice -n 10 env PYTHONPATH=src .venv/bin/python benchmarks/photo_check_cost.py photos
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

SCOPES = ("all", "target")


def _pose(corners):
    import e2e_detection_study as S

    return S.image_marker(corners)


def _target(dets, marker):
    from visgrasp.detect.target import drop_marker_only, select_target
    from visgrasp.errors import NoTargetError

    try:
        t = select_target(drop_marker_only(dets, marker), marker).target
    except NoTargetError:
        return None
    return t


def _key(t):
    return None if t is None else (t.category, t.score, t.bbox_xyxy, t.source)


def _timed(det, scope, img, marker):
    from visgrasp.detect.target import target_rank

    t0, c0 = time.perf_counter(), time.process_time()
    if scope == "target":
        out = det.detect(img, marker_corners_px=marker.corners_px, target_rank=target_rank(marker))
    else:
        out = det.detect(img, marker_corners_px=marker.corners_px)
    cpu, wall = (time.process_time() - c0) * 1000.0, (time.perf_counter() - t0) * 1000.0
    return out, cpu, wall, det.last_checked


def _summary(xs):
    s = sorted(xs)
    return f"mean {sum(xs) / len(xs):.1f}, median {s[len(s) // 2]:.1f}"


def frames(args) -> None:
    import cv2
    import detection as B

    from visgrasp.config import DetectorConfig
    from visgrasp.detect.detector import SsdMobileNetDetector
    from visgrasp.detect.learned import LearnedFpvDetector
    from visgrasp.detect.multipass import floored, head_floor
    from visgrasp.eval.dataset import load_dataset

    raw = DetectorConfig(score_threshold=0.0)
    fb = head_floor(raw)
    head = LearnedFpvDetector(floored(raw, fb) if fb is not None else raw, None)
    gated = B._Gated(SsdMobileNetDetector(raw), head)  # benchmarks/detection.py --learned's
    ds = load_dataset(ROOT / "tests" / "data" / "fpv")
    dets = {s: B._multipass(gated, B.default_passes()) for s in SCOPES}
    st = {s: {"cpu": [], "wall": [], "checked": 0} for s in SCOPES}
    same = n = 0
    for rep in range(args.reps):
        for k, ann in enumerate(ds):
            if ann.marker is None:
                continue
            img = ds.load_image(ann)
            m = _pose(ann.marker.corners_px)
            got = {}
            for s in SCOPES if (k + rep) % 2 else SCOPES[::-1]:
                out, cpu, wall, checked = _timed(dets[s], s, img, m)
                got[s] = _key(_target(out, m))
                st[s]["cpu"].append(cpu)
                st[s]["wall"].append(wall)
                st[s]["checked"] += checked
            n += 1
            same += got["all"] == got["target"]
            if got["all"] != got["target"]:
                print(f"  committed FPV frame {k}: {got}")
    for s in SCOPES:
        r = st[s]
        print(
            f"committed FPV set, scope {s}: {len(r['cpu'])} detections, detect CPU ms "
            f"{_summary(r['cpu'])}; wall ms {_summary(r['wall'])}; head boxes checked "
            f"{r['checked']}"
        )
    print(f"committed FPV set: the same target {same}/{n}")
    data = B.shared_data(args.shared_data)
    if data is None:
        print("real scenes: shared data not found")
        return
    labels = json.loads(B.LABELS.read_text())
    photo = {"tta_rotations_deg": [90, 270], "tta_when": "empty", "roi": "only"}
    dets = {s: B._multipass(gated, photo, B.THRESHOLD) for s in SCOPES}
    res = {s: {"found": 0, "right": 0, "n": 0, "fp": 0, "checked": 0, "cpu": []} for s in SCOPES}
    same = n = 0
    for f, objs in labels["scenes"].items():
        img = cv2.imread(str(data / f))
        for o in objs:  # as e2e_detection_study.py detection: a 17 px marker 50 px right
            x, y = o["point_xy"]
            mx, h = x + 50.0, 8.5
            m = _pose([(mx - h, y - h), (mx + h, y - h), (mx + h, y + h), (mx - h, y + h)])
            got = {}
            for s in SCOPES if n % 2 else SCOPES[::-1]:
                out, cpu, _, checked = _timed(dets[s], s, img, m)
                r = res[s]
                r["found"] += any(B._hits(q, o) for q in out)
                r["n"] += len(out)
                r["fp"] += sum(not any(B._hits(q, p) for p in objs) for q in out)
                r["checked"] += checked
                r["cpu"].append(cpu)
                t = _target(out, m)
                got[s] = _key(t)
                if t is not None:
                    r["right"] += B._hits(t, o)
            n += 1
            same += got["all"] == got["target"]
            if got["all"] != got["target"]:
                print(f"  real scene {f} {o}: {got}")
    for s in SCOPES:
        r = res[s]
        print(
            f"real scenes with a marker, scope {s}: found {r['found']}/{n}, unmatched "
            f"{r['fp']}/{r['n']}, the target right {r['right']}/{n}, head boxes checked "
            f"{r['checked']}, detect CPU ms {_summary(r['cpu'])}"
        )
    print(f"real scenes with a marker: the same target {same}/{n}")


def replay(args) -> None:
    import e2e_detection_study as S

    from visgrasp.errors import VisgraspError
    from visgrasp.sim.geometry import imu_for_marker

    study = S.Study(Path(args.cache))
    pipes = {s: study.pipeline({"photo_check_head_scope": s}) for s in SCOPES}
    st = {s: {"cpu": [], "checked": 0} for s in SCOPES}
    for s, pipe in pipes.items():
        det = pipe.detector
        inner = det.detect

        def timed(img, marker_corners_px=None, inner=inner, r=st[s], det=det, **kw):
            c0 = time.process_time()
            out = inner(img, marker_corners_px=marker_corners_px, **kw)
            r["cpu"].append((time.process_time() - c0) * 1000.0)
            r["checked"] += det.last_checked
            return out

        det.detect = timed
    same = same_lists = n = 0
    for seed in args.seed:
        for _i, rseed, _inst, _obj, *_rest, sc in study.scenes(seed):
            yaw = pipes["all"].config.aruco.marker_mount_yaw_deg
            imu = imu_for_marker(sc.marker_rvec, float(sc.scene["camera_pitch_deg"]), yaw)
            got = {}
            for s in SCOPES if rseed % 2 else SCOPES[::-1]:
                target, listed = None, None
                try:
                    for name, r in pipes[s].step_through(sc.image_bgr, imu):
                        if name == "detect":
                            listed = [S._fmt(d) for d in r]
                        if name == "target":
                            target = _key(r.target)
                            break
                except VisgraspError as exc:
                    target = type(exc).__name__
                got[s] = (target, listed)
            n += 1
            same += got["all"][0] == got["target"][0]
            same_lists += got["all"][1] == got["target"][1]
            if got["all"][0] != got["target"][0]:
                print(f"  seed {seed} scene {rseed}: {got['all'][0]} -> {got['target'][0]}")
        print(
            f"up to seed {seed}: the same target {same}/{n}, the same detections {same_lists}/{n}"
        )
    study.save()
    for s in SCOPES:
        r = st[s]
        print(
            f"scope {s}: {len(r['cpu'])} detections, detect CPU ms {_summary(r['cpu'])} "
            f"(memoized SSD and head forwards), head boxes checked {r['checked']}"
        )


def photos(args) -> None:
    import cv2
    import detection as B

    from visgrasp.config import DetectorConfig
    from visgrasp.detect.detector import build_detector

    det = build_detector(DetectorConfig())
    if not getattr(det, "derive_alone", False):
        print("the default detector does not take its SSD passes from the weak ones")
        return
    data = B.shared_data(args.shared_data)
    labels = json.loads(B.LABELS.read_text())
    todo = [("coffee.png", None, None)]
    if data is not None:
        todo += [(p["file"], "photo", p) for p in labels["photos"]]
        todo += [(f, "scene", objs) for f, objs in labels["scenes"].items()]
    cpu: dict[bool, list[float]] = {True: [], False: []}
    found = {True: [0, 0], False: [0, 0]}  # TrashNet true category found, scene objects found
    n_photo = n_obj = same = 0
    for k, (f, kind, lab) in enumerate(todo):
        if kind is None:
            from skimage import data as skd

            img = np.ascontiguousarray(skd.coffee()[:, :, ::-1])
        else:
            img = cv2.imread(str(data / f))
        got = {}
        for derive in (True, False) if k % 2 else (False, True):
            det.derive_alone = derive
            c0 = time.process_time()
            got[derive] = det.detect(img)
            cpu[derive].append((time.process_time() - c0) * 1000.0)
            cats = {d.category for d in got[derive]}
            if kind == "photo" and lab["category"] != "can":
                found[derive][0] += lab["category"] in cats
            if kind == "scene":
                found[derive][1] += sum(any(B._hits(q, o) for q in got[derive]) for o in lab)
        n_photo += kind == "photo" and lab["category"] != "can"
        n_obj += len(lab) if kind == "scene" else 0
        same += got[True] == got[False]
        if got[True] != got[False]:
            print(f"  {f}: {got[False]} -> {got[True]}")
    print(f"identical detections on {same}/{len(todo)} photos (coffee.png, TrashNet, scenes)")
    for derive in (False, True):
        name = "from the weak passes" if derive else "its own passes"
        print(
            f"the SSD {name}: TrashNet found {found[derive][0]}/{n_photo}, real-scene objects "
            f"found {found[derive][1]}/{n_obj}, detect CPU ms {_summary(cpu[derive])}"
        )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("frames", "replay", "photos"))
    ap.add_argument("--reps", type=int, default=1, help="passes over the committed FPV set")
    ap.add_argument("--seed", type=int, nargs="+", default=[3, 4])
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "visgrasp-e2e-study"))
    ap.add_argument("--shared-data", default=None)
    args = ap.parse_args()
    if any(s < 3 for s in args.seed):
        ap.error("seeds 0-2 are the reported held-out trials: use validation seeds (3 and up)")
    {"frames": frames, "replay": replay, "photos": photos}[args.what](args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
