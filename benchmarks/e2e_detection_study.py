"""Study of the end-to-end trials' detection failures (docs/detectors.md, "The e2e validation
trials' detection failures, on four seeds"): prints only, never writes docs/benchmarks.md.

The paper protocol's scenes of the given seeds are rendered once and cached (pickle, in --cache);
the detector's SSD and head forwards are memoized by input crop (the same cache), so that a
detector config variant (DetectorConfig fields as JSON) re-runs only the union's rules, the target
choice and what follows. A variant's `learned_head_path` selects the head file the forwards run
(the default: the shipped head); the head's memo entries are keyed by that file's sha256, so two
heads never share them. Use validation seeds (3 and up), never the reported seeds 0-2.

  trials  VARIANT          the vision_slip and oracle_slip arms of `run_trials` on the cached
                           scenes; per seed successes and failure causes, then the detection
                           failures with their detections (--sizing: SizingConfig fields too)
  replay  VARIANT ...      detection and the target choice only: a trial is right when the target's
                           box has IoU >= 0.5 with the true one and its category is the true one;
                           the trials each variant flips against the first
  detection VARIANT        benchmarks/detection.py --learned's figures for the ssd+learned-fpv row
                           alone (R_s on the committed and fresh FPV sets, real scenes with a
                           marker beside each object) and the target Eq. 4-5 picks there
                           (--rank: the real scenes' detector gets the target rule's rank)

Run: nice -n 10 env PYTHONPATH=src .venv/bin/python benchmarks/e2e_detection_study.py trials '{}'
     [--seed 3 4 5 6] [--cache DIR]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import pickle
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from visgrasp.config import DetectorConfig, PipelineConfig  # noqa: E402
from visgrasp.sim import e2e_trials as E  # noqa: E402


class Memo:
    """A base detector whose `detect` answers from `store` for an input it saw before."""

    def __init__(self, inner, tag: str, store: dict):
        self.inner, self.tag, self.store = inner, tag, store
        for a in ("classes", "learned_head", "config", "long_px"):
            if hasattr(inner, a):
                setattr(self, a, getattr(inner, a))

    def detect(self, image_bgr, long_px=None):
        h = hashlib.sha1(np.ascontiguousarray(image_bgr).tobytes()).hexdigest()
        k = (self.tag, long_px, image_bgr.shape, h)
        if k not in self.store:
            self.store[k] = (
                self.inner.detect(image_bgr, long_px=long_px)
                if long_px is not None
                else self.inner.detect(image_bgr)
            )
        return self.store[k]


class Study:
    def __init__(self, cache: Path):
        self.cache = cache
        cache.mkdir(parents=True, exist_ok=True)
        self.store_file = cache / "detstore.pkl"
        self.store = pickle.loads(self.store_file.read_bytes()) if self.store_file.exists() else {}

    def save(self) -> None:
        self.store_file.write_bytes(pickle.dumps(self.store))

    def scenes(self, seed: int) -> list:
        """(index, render seed, instance, true object, lift, sensor seed, redraws, scene) of each
        paper trial of `seed`, as `run_trials` draws them."""
        f = self.cache / f"scenes_{seed}.pkl"
        if f.exists():
            return pickle.loads(f.read_bytes())
        from visgrasp.sim.render import render_scene

        cfg, out = E.scene_config(1.0), []
        for i, rseed, inst, rng in E.trial_targets("paper", E.PAPER_TRIALS_PER_ARM, seed):
            obj, lift = E.true_object(inst.model, rng, inst.paper_row)
            inst, obj, redraws = E.holdable_fill(inst, obj, lift, seed, i)
            sensor = int(rng.integers(1 << 30))
            out.append(
                (i, rseed, inst, obj, lift, sensor, redraws, render_scene(rseed, cfg, target=inst))
            )
        f.write_bytes(pickle.dumps(out))
        return out

    def bases(self, tag: str, cfg: DetectorConfig, variant: dict | None = None):
        """The memoized SSD (built with ``cfg``) and head (``cfg`` with ``variant``'s fields: its
        floor is the variant's, lower when the variant's zoom gate is under the fallback)."""
        from visgrasp.detect.detector import SsdMobileNetDetector
        from visgrasp.detect.learned import LearnedFpvDetector
        from visgrasp.detect.multipass import floored, head_floor

        hcfg = cfg.model_copy(update=variant or {})
        fb = head_floor(hcfg)
        head = LearnedFpvDetector(
            floored(hcfg, fb) if fb is not None else hcfg, hcfg.learned_head_path
        )
        # the head's detections down to another floor are other entries of the store
        floor = "" if fb == hcfg.learned_fallback_threshold else f"@{fb}"
        return (
            Memo(SsdMobileNetDetector(cfg), f"{tag}ssd", self.store),
            Memo(head, f"{tag}head@{head_key(hcfg.learned_head_path)}{floor}", self.store),
        )

    def pipeline(self, variant: dict, sizing: dict | None = None):
        """The default Pipeline with `variant`'s detector fields (and `sizing`'s SizingConfig
        fields), on memoized base detectors (built with the default config, so that variants share
        the store)."""
        from visgrasp.detect.multipass import MarkerGatedUnion
        from visgrasp.pipeline import Pipeline

        pc = PipelineConfig()
        pc = pc.model_copy(update={"detector": pc.detector.model_copy(update=variant)})
        if sizing:
            pc = pc.model_copy(update={"sizing": pc.sizing.model_copy(update=sizing)})
        # the variant's head file (learned_head_path) and floor select the head's memo entries
        ssd, head = self.bases("", PipelineConfig().detector, variant)
        return Pipeline(pc, detector=MarkerGatedUnion(ssd, head, pc.detector))


def head_key(path) -> str:
    """The first 16 hex digits of the sha256 of the head file `path` (None: the shipped head's
    file), the part of a memo key that tells two heads' forwards apart."""
    from visgrasp import weights as W

    return W.sha256_of(Path(path) if path else W.locate(W.DETECTOR_DEFAULT))[:16]


def _fmt(d) -> tuple:
    return (d.category, round(d.score, 2), tuple(round(v) for v in d.bbox_xyxy))


def trials(study: Study, variant: dict, seeds: list[int], sizing: dict | None = None) -> None:
    pipe = study.pipeline(variant, sizing)
    last: dict = {}
    inner = pipe.detector.detect

    zoom = [0, 0]  # detections with a marker that ran the head's zoom passes, of all such

    def recording(img, marker_corners_px=None, **kw):  # kw: the pipeline's target_rank
        dets = inner(img, marker_corners_px=marker_corners_px, **kw)
        last["dets"] = [_fmt(d) for d in dets]
        if marker_corners_px is not None:
            zoom[0] += bool(getattr(pipe.detector, "zoom_ran", True))
            zoom[1] += 1
        return dets

    pipe.detector.detect = recording  # type: ignore[method-assign]
    total: dict = {}
    for seed in seeds:
        scenes = {row[1]: row[7] for row in study.scenes(seed)}
        seen: dict = {}

        def perceive(rseed, inst, cfg, pipeline, obj, scenes=scenes, seen=seen):
            last.clear()
            plan, info = E._perceive_scene(scenes[rseed], pipeline)
            seen[rseed] = last.get("dets")
            return plan, info

        def oracle(rseed, inst, cfg, pipeline, obj, scenes=scenes):
            return E._perceive_scene(scenes[rseed], pipeline, oracle=cfg)

        settings = E.TrialSettings(protocol="paper", seed=seed, arms=("vision_slip", "oracle_slip"))
        ts = E.run_trials(settings, pipeline=pipe, perceive=perceive, perceive_oracle=oracle)
        summary = E.summarize(ts)
        for arm, s in summary["arms"].items():
            print(f"seed {seed} {arm}: {s['successes']}/{s['trials']} {s['failures']}", flush=True)
            t = total.setdefault(arm, [0, 0, {}])
            t[0], t[1] = t[0] + s["successes"], t[1] + s["trials"]
            for c, n in s["failures"].items():
                t[2][c] = t[2].get(c, 0) + n
        for t in ts:
            if t.arms["vision_slip"].cause == "detection":
                print(f"  detection: trial {t.index} ({t.seed}) {t.object}: {t.perceived_category}")
                print(f"    detections {seen.get(t.seed)}")
        study.save()
    for arm, (k, n, f) in total.items():
        print(f"all seeds {arm}: {k}/{n} {dict(sorted(f.items()))}")
    print(f"the head's zoom passes ran on {zoom[0]} of {zoom[1]} detections with a marker")


def replay(study: Study, variant: dict, seeds: list[int]) -> dict:
    from visgrasp.detect.occlusion import box_iou
    from visgrasp.errors import VisgraspError
    from visgrasp.sim.geometry import imu_for_marker

    pipe = study.pipeline(variant)
    out = {}
    for seed in seeds:
        for _i, rseed, _inst, obj, *_rest, sc in study.scenes(seed):
            imu = imu_for_marker(
                sc.marker_rvec,
                float(sc.scene["camera_pitch_deg"]),
                pipe.config.aruco.marker_mount_yaw_deg,
            )
            truth = next((o for o in sc.objects if o["is_target"]), None)
            rec: dict = {"category": obj.category, "ok": False, "target": None}
            try:
                for name, r in pipe.step_through(sc.image_bgr, imu):
                    if name == "target":
                        box = r.target.bbox_xyxy
                        near = truth is not None and box_iou(box, truth["bbox_xyxy"]) >= 0.5
                        rec.update(
                            target=_fmt(r.target), ok=near and r.target.category == obj.category
                        )
                        break
            except VisgraspError as exc:
                rec["target"] = f"{type(exc).__name__}"
            out[rseed] = rec
    study.save()
    return out


def detection(study: Study, variant: dict, args) -> None:
    import cv2
    import detection as B

    from visgrasp.eval.dataset import load_dataset

    raw = DetectorConfig(score_threshold=0.0)
    ssd, head = study.bases("bench-", raw, variant)  # the variant's head file and floor
    gated = B._Gated(ssd, head, extra=variant)
    passes = B.default_passes()
    args.n, args.seed = 60, 2000  # benchmarks/detection.py's fresh render
    for name, ds in (
        ("committed FPV set", load_dataset(ROOT / "tests" / "data" / "fpv")),
        ("fresh render (seeds 2000-2059)", B._fresh(args)),
    ):
        r = B.fpv_rs(ds, gated, passes)
        oc = r["outcomes"]
        print(
            f"{name}: R_s {100 * r['r_s']:.1f}% ({oc.get('tp', 0)}/{oc.get('fp', 0)}/{oc.get('miss', 0)})"
        )
    data = B.shared_data(args.shared_data)
    if data is None:
        print("real scenes: shared data not found")
        study.save()
        return
    labels = json.loads(B.LABELS.read_text())
    photo = {"tta_rotations_deg": [90, 270], "tta_when": "empty", "roi": "only"}
    det = B._multipass(gated, photo, B.THRESHOLD)
    n = found = right = n_det = fp = 0
    for f, objs in labels["scenes"].items():
        img = cv2.imread(str(data / f))
        for o in objs:  # as scene_recall_marker: a 17 px marker 50 px right of the object
            x, y = o["point_xy"]
            mx, s = x + 50.0, 8.5
            corners = [(mx - s, y - s), (mx + s, y - s), (mx + s, y + s), (mx - s, y + s)]
            if args.rank:  # the target rule's rank, as the pipeline hands it (Eq. 4-5 below)
                dets = det.detect(img, marker_corners_px=corners, target_rank=_rank(corners))
            else:
                dets = det.detect(img, marker_corners_px=corners)
            n += 1
            found += any(B._hits(q, o) for q in dets)
            n_det += len(dets)
            fp += sum(not any(B._hits(q, p) for p in objs) for q in dets)
            # the target Eq. 4-5 picks (w0 = w1 = 0.5, right hand), marker-only boxes left out
            cand = [
                q
                for q in dets
                if not (
                    q.bbox_xyxy[0] <= mx <= q.bbox_xyxy[2]
                    and q.bbox_xyxy[1] <= y <= q.bbox_xyxy[3]
                    and max(q.bbox_xyxy[2] - q.bbox_xyxy[0], q.bbox_xyxy[3] - q.bbox_xyxy[1])
                    < 4 * s
                )
            ]
            if cand:
                dist = [
                    0.5 * (q.center[0] - mx)
                    + 0.5 * (y - q.center[1])
                    + math.hypot(q.center[0] - mx, q.center[1] - y)
                    for q in cand
                ]
                best = min(range(len(cand)), key=lambda i: (round(dist[i], 6), -cand[i].score, i))
                right += B._hits(cand[best], o)
    print(f"real scenes, a marker beside each object: found {found}/{n}, unmatched {fp}/{n_det}")
    print(f"  target Eq. 4-5 picks right: {right}/{n}")
    study.save()


def image_marker(corners):
    """A MarkerPose at the image corners ``corners`` for the image-plane rules only (target
    choice, the union's nearness rules): its pose fields are placeholders."""
    from visgrasp.records import MarkerPose

    c = np.asarray(corners, dtype=float).reshape(4, 2)
    cx, cy = c.mean(axis=0)
    return MarkerPose(
        marker_id=0,
        dictionary="DICT_4X4_50",
        side_cm=2.0,
        corners_px=tuple(map(tuple, c)),
        center_px=(float(cx), float(cy)),
        rvec=(3.14159, 0.0, 0.0),
        tvec_cm=(0.0, 0.0, 40.0),
        reprojection_error_px=0.1,
        tilt_deg=0.0,
    )


def _rank(corners):
    """`detect.target.target_rank` for a marker at ``corners`` with the default ArucoConfig
    (w0 = w1 = 0.5, right hand, marker-only boxes of 2 sides), the rule the picks below apply."""
    from visgrasp.detect.target import target_rank

    return target_rank(image_marker(corners))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("trials", "replay", "detection"))
    ap.add_argument("variants", nargs="+", help="DetectorConfig fields as JSON, e.g. '{}'")
    ap.add_argument("--seed", type=int, nargs="+", default=[3, 4, 5, 6])
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "visgrasp-e2e-study"))
    ap.add_argument("--shared-data", default=None)
    ap.add_argument(
        "--rank",
        action="store_true",
        help="detection: hand the detector the target rule's rank on the real scenes, as the "
        "pipeline does (the FPV sets' R_s runs the pipeline, which always does)",
    )
    ap.add_argument("--sizing", default="{}", help="SizingConfig fields as JSON (trials only)")
    args = ap.parse_args()
    if any(s in (0, 1, 2) for s in args.seed):
        ap.error("seeds 0-2 are the reported held-out trials: study on 3 and up")
    study = Study(Path(args.cache))
    variants = [json.loads(v) for v in args.variants]
    if args.what == "trials":
        trials(study, variants[0], args.seed, json.loads(args.sizing))
    elif args.what == "detection":
        args.cache = str(Path(tempfile.gettempdir()) / "visgrasp-detect-bench")
        detection(study, variants[0], args)
    else:
        runs = [replay(study, v, args.seed) for v in variants]
        for v, r in zip(args.variants, runs, strict=True):
            print(f"{v}: {sum(x['ok'] for x in r.values())}/{len(r)} targets right")
        for v, r in zip(args.variants[1:], runs[1:], strict=True):
            for k, x in runs[0].items():
                if x["ok"] != r[k]["ok"]:
                    print(f"  {v}: {k} {x['category']} {x['target']} -> {r[k]['target']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
