"""Study: run-time material variants on the end-to-end trials, without re-rendering.

Step 1 (`cache`): run the paper-protocol trials of the given seeds once (every arm, as
benchmarks/e2e_trials.py does) and keep, per trial, the rendered image, the scene's true target
mask, and for the vision and oracle perceptions the pipeline's records up to the material stage
(target, size, occlusion, IMU), the GrabCut mask and the plan; plus the true object, its lift and
the sensor seed. Step 2 (`replay`, or `replay_trial` from Python): re-run only material + weight +
plan + grasp with a material variant (another crop policy, a prior, a threshold) and count the
arms' outcomes with the same cause rules as `visgrasp.sim.e2e_trials.run_trials`.

Writes nothing to docs/. Use validation seeds only (3 and up), never 0-2.

Run (the study of docs/material.md, "Tried on 2026-12-22: run-time material changes"):
     nice -n 10 env PYTHONPATH=src .venv/bin/python benchmarks/material_e2e_study.py STEP \
         --seed 3 4 5 6 --cache /tmp/mat7cache
with STEP, in order: `cache` (renders and runs the trials, ~2.5 min per seed), `probs` (every
crop policy's probabilities), `replay` (check: re-planned from the cached estimates, the same
outcomes as run_trials), `study [--labels-only] [--only NAME ...]` (the variants' label figures
and grasp outcomes), `crops` (PNGs of the crops of cups, bowls and misread targets), `photos`
(the crop variants on the real held-out and whole-object photos; no --seed needed). `weights
--weights shipped CKPT ...` replays the trials with other material checkpoints (docs/material.md,
"Tried on 2026-12-22 (fourth session)").
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

REPLAY_ARMS = ("vision_slip", "vision_only", "oracle_slip")


def cache(seeds: list[int], out: Path, limit: int | None = None) -> None:
    import cv2

    import visgrasp.pipeline as P
    import visgrasp.sim.e2e_trials as E
    import visgrasp.sim.render as R

    out.mkdir(parents=True, exist_ok=True)
    rec: dict = {}
    real_run, real_seg, real_exec, real_render = (
        P.Pipeline.run,
        P.segment_target,
        E.execute,
        R.render_scene,
    )

    def render(*a, **k):
        scene = real_render(*a, **k)
        ti = next(i for i, o in enumerate(scene.objects) if o["is_target"])
        rec["scene"] = scene
        rec["true_mask"] = np.asarray(scene.masks[ti], bool)
        rec["perc"] = []
        rec["exec"] = {}
        return scene

    def seg(*a, **k):
        m = real_seg(*a, **k)
        rec["perc"][-1]["grabcut"] = None if m is None else np.asarray(m, bool)
        return m

    def run(self, image, imu=None, material=None):
        entry = {"oracle": not isinstance(self.sizer, P.ArucoSizer), "grabcut": None}
        rec["perc"].append(entry)
        try:
            res = real_run(self, image, imu, material)
        except Exception as exc:
            entry["result"] = getattr(exc, "partial", None)
            entry["error"] = repr(exc)[:200]
            raise
        entry["result"], entry["error"] = res, None
        entry["imu"] = res.imu
        return res

    def execute(obj, plan, arm, *, seed=0, lift=None):
        rec["exec"][arm] = (obj, seed, lift)
        return real_exec(obj, plan, arm, seed=seed, lift=lift)

    P.Pipeline.run, P.segment_target, E.execute, R.render_scene = run, seg, execute, render
    try:
        pipe = P.Pipeline.default()
        orig_targets = E.trial_targets
        for s in seeds:
            t0 = time.time()
            items = []
            settings = E.TrialSettings(protocol="paper", seed=s, arms=E.ALL_ARMS, limit=limit)

            # one trial at a time, to keep its records: run_trials on a one-trial window
            n = settings.limit or E.PAPER_TRIALS_PER_ARM
            all_trials = []

            def one(protocol, n_, seed, _k=None):
                for item in orig_targets(protocol, n_, seed):
                    if item[0] == _k:
                        yield item

            for k in range(n):
                E.trial_targets = lambda p, n_, sd, _k=k: one(p, n_, sd, _k)
                try:
                    (trial,) = E.run_trials(settings, pipeline=pipe)
                finally:
                    E.trial_targets = orig_targets
                all_trials.append(trial)
                vis = [e for e in rec["perc"] if not e["oracle"]]
                orc = [e for e in rec["perc"] if e["oracle"]]
                obj, sseed, lift = next(iter(rec["exec"].values()))
                ok, png = cv2.imencode(".png", rec["scene"].image_bgr)
                items.append(
                    {
                        "seed": s,
                        "index": k,
                        "png": png.tobytes(),
                        "true_mask": np.packbits(rec["true_mask"]),
                        "shape": rec["true_mask"].shape,
                        "vision": vis[0] if vis else None,
                        "oracle": orc[0] if orc else None,
                        "obj": obj,
                        "sensor_seed": sseed,
                        "lift": lift,
                        "trial": trial,
                    }
                )
            (out / f"seed{s}.pkl").write_bytes(pickle.dumps(items))
            summ = E.summarize(all_trials)
            print(
                f"seed {s}: {time.time() - t0:.0f} s; "
                + "; ".join(
                    f"{a} {v['successes']}/{v['trials']} {v['failures']}"
                    for a, v in summ["arms"].items()
                ),
                flush=True,
            )
    finally:
        P.Pipeline.run, P.segment_target, E.execute, R.render_scene = (
            real_run,
            real_seg,
            real_exec,
            real_render,
        )


def load(cache_dir: Path, seeds: list[int]) -> list[dict]:
    items = []
    for s in seeds:
        items += pickle.loads((cache_dir / f"seed{s}.pkl").read_bytes())
    return items


def image(item: dict) -> np.ndarray:
    import cv2

    return cv2.imdecode(np.frombuffer(item["png"], np.uint8), cv2.IMREAD_COLOR)


def true_mask(item: dict) -> np.ndarray:
    h, w = item["shape"]
    return np.unpackbits(item["true_mask"])[: h * w].reshape(h, w).astype(bool)


def replay_trial(pipe, item: dict, arm: str, material_fn=None):
    """(ArmOutcome, MaterialEstimate or None) of `arm` on the cached trial, the material from
    `material_fn(item, perception entry) -> MaterialEstimate (before the confidence policy)`, or
    the cached one when None."""
    import visgrasp.sim.e2e_trials as E

    perc = item["oracle"] if arm == E.ORACLE_ARM else item["vision"]
    base = item["trial"].arms[arm]
    res = perc["result"] if perc is not None else None
    if perc is None or perc["error"] is not None or res is None or res.plan is None:
        return base, None
    obj = item["obj"]
    if material_fn is None:
        mat, plan = res.material, res.plan
    else:
        est = pipe.material_policy(material_fn(item, perc))
        occluded = bool(res.occlusion.occluded) if res.occlusion is not None else False
        mat, _, plan, _ = pipe.plan_for(res.target.category, res.size, est, res.imu, occluded)
    out = E.execute(obj, plan, arm, seed=item["sensor_seed"], lift=item["lift"])
    ok = E.box_iou(res.target.bbox_xyxy, _truth_box(item)) >= 0.5
    return E.blame_perception(out, arm, obj, ok, res.target.category, mat.label), mat


def _truth_box(item: dict):
    """The true target's box, from its rendered mask (run_trials uses the scene's box; the replay
    check gives the same outcomes)."""
    m = true_mask(item)
    ys, xs = np.nonzero(m)
    return (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))


def tally(pipe, items: list[dict], material_fn=None, arms=REPLAY_ARMS) -> dict:
    out: dict = {}
    for arm in arms:
        fails: Counter = Counter()
        ok = 0
        for it in items:
            o, _ = replay_trial(pipe, it, arm, material_fn)
            ok += int(o.success)
            if not o.success:
                fails[o.cause] += 1
        out[arm] = (ok, len(items), dict(sorted(fails.items())))
    return out


# ------------------------------------------------------------------------------------------
# Per-crop probabilities of each cached perception, for several crop policies


def _square(hw, cx, cy, side):
    h, w = hw
    side = int(max(1, min(round(side), h, w)))
    left = min(max(int(round(cx - side / 2.0)), 0), w - side)
    top = min(max(int(round(cy - side / 2.0)), 0), h - side)
    return (left, top, left + side, top + side)


def _interior_box(hw, mask):
    """The square on the mask's most interior pixel, side twice its inner radius (>= 48 px)."""
    import cv2

    dist = cv2.distanceTransform(np.pad(mask, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
    py, px = np.unravel_index(int(np.argmax(dist)), dist.shape)
    r = float(dist[py, px])
    return _square(hw, px, py, max(48.0, 2 * r))


def crop_sets(clf, img, target, grabcut, truemask) -> dict[str, list]:
    """Named lists of boxes (x0, y0, x1, y1) for one target."""
    from visgrasp.material import crop as C

    hw = img.shape[:2]
    x0, y0, x1, y1 = target.bbox_xyxy
    bw, bh = x1 - x0, y1 - y0
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    sets = {
        "centre": [clf.target_box(img, target, None)],
        "tiles_box": C.tile_boxes(hw, target.bbox_xyxy, None, n=4),
        "inner50": [_square(hw, cx, cy, max(48.0, 0.5 * min(bw, bh)))],
        "inner75": [_square(hw, cx, cy, max(48.0, 0.75 * min(bw, bh)))],
    }
    for name, m in (("gc", grabcut), ("true", truemask)):
        if m is None or not m.any():
            continue
        sets[f"centre_{name}"] = [clf.target_box(img, target, m)]
        sets[f"tiles_{name}"] = C.tile_boxes(hw, target.bbox_xyxy, m, n=4)
        sets[f"interior_{name}"] = [_interior_box(hw, m)]
    return sets


def crop_probs(clf, img, boxes) -> np.ndarray:
    """(N, K) probabilities of the usable crops among `boxes` (blank or tiny ones dropped)."""
    from visgrasp.material import crop as C

    crops = [img[b[1] : b[3], b[0] : b[2]] for b in boxes]
    crops = [c for c in crops if min(c.shape[:2]) >= C.MIN_CROP_PX and not C.is_blank(c)]
    if not crops:
        return np.zeros((0, len(clf.classes)))
    return clf.batch_probabilities(crops)


def probs_step(cache_dir: Path, seeds: list[int]) -> None:
    from visgrasp.pipeline import Pipeline

    pipe = Pipeline.default()
    clf = pipe.material_classifier
    for s in seeds:
        t0 = time.time()
        items = load(cache_dir, [s])
        out = []
        for it in items:
            img, tm = image(it), true_mask(it)
            rec = {}
            for key in ("vision", "oracle"):
                perc = it[key]
                res = perc["result"] if perc is not None else None
                if res is None or res.target is None:
                    continue
                sets = crop_sets(clf, img, res.target, perc.get("grabcut"), tm)
                rec[key] = {
                    "boxes": sets,
                    "probs": {k: crop_probs(clf, img, b) for k, b in sets.items()},
                }
            out.append(rec)
        (cache_dir / f"probs{s}.pkl").write_bytes(pickle.dumps(out))
        print(f"probs seed {s}: {time.time() - t0:.0f} s", flush=True)


# ------------------------------------------------------------------------------------------
# Variants: a vector of probabilities from the cached per-crop ones


def estimate_from(p: np.ndarray, classes: list[str]):
    from visgrasp.records import MaterialEstimate

    p = np.clip(np.asarray(p, float), 0.0, None)
    p = p / p.sum()
    return MaterialEstimate(
        label=classes[int(np.argmax(p))],
        probabilities={c: float(np.clip(v, 0.0, 1.0)) for c, v in zip(classes, p)},
        source="classifier",
        confidence=float(np.clip(p.max(), 0.0, 1.0)),
    )


def same_estimate(a, b) -> bool:
    if a is None or b is None or a.source != b.source or a.label != b.label:
        return False
    return all(abs(a.probabilities.get(k, 0) - v) < 1e-6 for k, v in b.probabilities.items())


def evaluate(pipe, items, probs, vector_fn, arms=REPLAY_ARMS, min_conf=None, grasp=True):
    """Outcomes of `arms` with the material vector `vector_fn(rec of one perception, category)`
    (None: that perception's cached estimate); only trials whose estimate changes are re-planned
    and re-grasped. Also label accuracy against the true material on the trials whose target is
    the true one (category right, IoU >= 0.5)."""
    import visgrasp.sim.e2e_trials as E

    classes = list(pipe.material_classifier.classes)
    mcfg = pipe.config.material
    if min_conf is not None:
        pipe.config.material = mcfg.model_copy(update={"min_confidence": min_conf})
    try:
        res: dict = {}
        for arm in arms:
            key = "oracle" if arm == E.ORACLE_ARM else "vision"
            ok, fails, right, n_lab, unsure, changed, nll = 0, Counter(), 0, 0, 0, 0, 0.0
            rows = []
            for it, pr in zip(items, probs):
                perc, base = it[key], it["trial"].arms[arm]
                r = perc["result"] if perc is not None else None
                if r is None or r.plan is None or key not in pr:
                    ok += int(base.success)
                    if not base.success:
                        fails[base.cause] += 1
                    continue
                v = vector_fn(pr[key], r.target.category)
                est = pipe.material_policy(estimate_from(v, classes))
                obj = it["obj"]
                true_target = r.target.category == obj.category and (
                    E.box_iou(r.target.bbox_xyxy, _truth_box(it)) >= 0.5
                )
                if true_target and obj.material in classes:
                    n_lab += 1
                    right += int(est.label == obj.material)
                    unsure += int(est.source == "conservative")
                    nll -= float(np.log(max(est.probabilities[obj.material], 1e-6)))
                if same_estimate(est, r.material) or not grasp:
                    out = base
                else:
                    changed += 1
                    out, _ = replay_trial(pipe, it, arm, lambda _i, _p, e=est: e)
                ok += int(out.success)
                if not out.success:
                    fails[out.cause] += 1
                if out.success != base.success:
                    rows.append(
                        (
                            it["seed"],
                            it["index"],
                            obj.name,
                            base.cause,
                            out.cause,
                            est.label,
                            round(est.confidence, 2),
                        )
                    )
            res[arm] = {
                "ok": ok,
                "n": len(items),
                "fails": dict(sorted(fails.items())),
                "label_acc": right / max(n_lab, 1),
                "n_lab": n_lab,
                "unsure": unsure,
                "nll": nll / max(n_lab, 1),
                "changed": changed,
                "flips": rows,
            }
        return res
    finally:
        pipe.config.material = mcfg


def load_probs(cache_dir: Path, seeds: list[int]) -> list[dict]:
    out = []
    for s in seeds:
        out += pickle.loads((cache_dir / f"probs{s}.pkl").read_bytes())
    return out


def _mean_of(*names, centre_weight=None, rule="mean"):
    """A vector function: the fused probabilities of the named crop sets (the first set's first
    crop is the centre when `centre_weight` is given: w * centre + (1 - w) * mean(the rest))."""
    from visgrasp.material.classifier import fuse

    def fn(rec, _cat):
        ps = [rec["probs"][n] for n in names if n in rec["probs"]]
        ps = [p for p in ps if len(p)]
        if not ps:
            return rec["probs"]["centre"][0]
        if centre_weight is not None:
            rest = np.concatenate(ps[1:]) if len(ps) > 1 else np.zeros((0, ps[0].shape[1]))
            if not len(rest):
                return ps[0][0]
            return centre_weight * ps[0][0] + (1 - centre_weight) * rest.mean(0)
        return fuse(np.concatenate(ps), rule)

    return fn


def _with_prior(base_fn, prior: dict, classes: list[str], tau: float):
    def fn(rec, cat):
        p = np.asarray(base_fn(rec, cat), float)
        pr = prior.get(cat)
        if pr is None:
            return p
        q = np.array([max(pr.get(c, 0.0), 1e-3) for c in classes]) ** tau
        out = p * q
        return out / out.sum()

    return fn


# Table 3's objects by COCO category (visgrasp.sim.catalog.paper_instance): a DIAGNOSTIC prior
# only. The paper-protocol trials are drawn from these very rows, so a prior from them is the test
# distribution itself; it is measured to see what a category prior could at most do there.
TABLE3_COUNTS = {
    "bottle": {"plastic": 2},
    "spoon": {"plastic": 1, "metal": 1, "wood": 1},
    "fork": {"plastic": 1, "metal": 1},
    "cup": {"plastic": 1, "metal": 1, "glass": 1, "ceramic": 1},
    "sports ball": {"plastic": 1},
    "wine glass": {"glass": 1},
    "bowl": {"ceramic": 1},
    "cell phone": {"plastic": 1},
}


def table3_prior(classes, alpha: float = 0.5) -> dict:
    out = {}
    for cat, cnt in TABLE3_COUNTS.items():
        tot = sum(cnt.values()) + alpha * len(classes)
        out[cat] = {c: (cnt.get(c, 0) + alpha) / tot for c in classes}
    return out


def variants(classes):
    v = {
        "centre (shipped)": _mean_of("centre"),
        "centre + tiles (box), mean": _mean_of("centre", "tiles_box"),
        "centre + tiles (GrabCut), mean": _mean_of("centre", "tiles_gc"),
        "centre + tiles (GrabCut), log-mean": _mean_of("centre", "tiles_gc", rule="logmean"),
        "tiles (GrabCut) only": _mean_of("tiles_gc"),
        "centre 0.5 + tiles (GrabCut) 0.5": _mean_of("centre", "tiles_gc", centre_weight=0.5),
        "centre 0.75 + tiles (GrabCut) 0.25": _mean_of("centre", "tiles_gc", centre_weight=0.75),
        "centre 0.75 + tiles (box) 0.25": _mean_of("centre", "tiles_box", centre_weight=0.75),
        "centre on GrabCut interior": _mean_of("interior_gc"),
        "centre_gc (moved when off the mask)": _mean_of("centre_gc"),
        "inner square 0.5 x short side": _mean_of("inner50"),
        "inner square 0.75 x short side": _mean_of("inner75"),
        "centre + inner75": _mean_of("centre", "inner75"),
        "centre + tiles (true mask), mean [diagnostic]": _mean_of("centre", "tiles_true"),
        "true-mask interior [diagnostic]": _mean_of("interior_true"),
    }
    for tau in (0.5, 1.0):
        v[f"centre x Table 3 prior^{tau} [diagnostic, circular]"] = _with_prior(
            _mean_of("centre"), table3_prior(classes), classes, tau
        )
    return v


def study(
    cache_dir: Path, seeds: list[int], only: list[str] | None = None, grasp: bool = True
) -> None:
    from visgrasp.pipeline import Pipeline

    pipe = Pipeline.default()
    items, probs = load(cache_dir, seeds), load_probs(cache_dir, seeds)
    classes = list(pipe.material_classifier.classes)
    runs = [(k, f, None) for k, f in variants(classes).items()]
    runs += [(f"centre, min_confidence {c}", _mean_of("centre"), c) for c in (0.5, 0.7, 0.8, 0.9)]
    for name, fn, mc in runs:
        if only and not any(o in name for o in only):
            continue
        t0 = time.time()
        r = evaluate(pipe, items, probs, fn, min_conf=mc, grasp=grasp)
        cells = []
        for arm, v in r.items():
            cells.append(
                f"{arm} {v['ok']}/{v['n']} {v['fails']} acc {v['label_acc']:.3f} "
                f"nll {v['nll']:.3f} unsure {v['unsure']}/{v['n_lab']} replayed {v['changed']}"
            )
        print(f"## {name} ({time.time() - t0:.0f} s)\n  " + "\n  ".join(cells), flush=True)
        for arm, v in r.items():
            for row in v["flips"]:
                print(f"    flip {arm}: {row}", flush=True)


def weights_step(cache_dir: Path, seeds: list[int], paths: list[str]) -> None:
    """Replay material -> policy -> plan -> grasp with other weight files (`--weights`; the word
    `shipped` is the default file), centre crop as the pipeline's default `estimate`; only trials
    whose estimate changes against the cached one are re-grasped. With the shipped file nothing
    changes (the check). Also the label figures and the readings of the containers."""
    from visgrasp.material.classifier import MaterialClassifier
    from visgrasp.pipeline import Pipeline

    pipe = Pipeline.default()
    items = load(cache_dir, seeds)
    classes = list(pipe.material_classifier.classes)
    containers = ("cup", "bowl", "bottle", "wine glass")
    for path in paths:
        t0 = time.time()
        clf = (
            pipe.material_classifier
            if path == "shipped"
            else MaterialClassifier.from_checkpoint(path, pipe.config.material)
        )
        if list(clf.classes) != classes:
            raise SystemExit(f"{path}: classes {clf.classes} differ from {classes}")
        recs = []
        for it in items:
            img, rec = image(it), {}
            for key in ("vision", "oracle"):
                r = it[key]["result"] if it[key] is not None else None
                if r is None or r.target is None:
                    continue
                est = clf.estimate(img, r.target)
                rec[key] = np.array([est.probabilities[c] for c in classes])
            recs.append(rec)
        r = evaluate(pipe, items, recs, lambda v, _cat: v)
        print(f"## weights {path} ({time.time() - t0:.0f} s)", flush=True)
        for arm, v in r.items():
            print(
                f"  {arm} {v['ok']}/{v['n']} {v['fails']} acc {v['label_acc']:.3f} "
                f"nll {v['nll']:.3f} unsure {v['unsure']}/{v['n_lab']} replayed {v['changed']}",
                flush=True,
            )
        for arm, v in r.items():
            for row in v["flips"]:
                print(f"    flip {arm}: {row}", flush=True)
        # the oracle arm's containers (true boxes): how each material is read
        tab: dict = {}
        for it, rec in zip(items, recs):
            obj = it["obj"]
            if "oracle" not in rec or obj.category not in containers:
                continue
            p = rec["oracle"]
            got = classes[int(np.argmax(p))]
            got = got if p.max() >= pipe.config.material.min_confidence else "unsure"
            tab.setdefault(obj.material, Counter())[got] += 1
        for m, c in sorted(tab.items()):
            print(f"  oracle containers, true {m}: {dict(sorted(c.items()))}", flush=True)


def dump_crops(cache_dir: Path, seeds: list[int], out: Path) -> None:
    """For every trial whose target is a cup or bowl, or whose material label is wrong: the
    target's region with the centre crop (red), the box tiles (blue), the GrabCut tiles (green)
    and the GrabCut mask outline, one PNG per perception, with each crop's top class."""
    import cv2

    items, probs = load(cache_dir, seeds), load_probs(cache_dir, seeds)
    out.mkdir(parents=True, exist_ok=True)
    classes = ["ceramic", "glass", "metal", "plastic", "wood"]
    for it, pr in zip(items, probs):
        obj = it["obj"]
        for key in ("vision", "oracle"):
            if key not in pr:
                continue
            res = it[key]["result"]
            c = pr[key]["probs"]["centre"][0]
            wrong = classes[int(np.argmax(c))] != obj.material
            if not wrong and obj.category not in ("cup", "bowl"):
                continue
            img = image(it).copy()
            gc = it[key].get("grabcut")
            if gc is not None:
                cnts, _ = cv2.findContours(gc.astype(np.uint8), cv2.RETR_EXTERNAL, 2)
                cv2.drawContours(img, cnts, -1, (0, 255, 255), 1)
            for name, col in (
                ("centre", (0, 0, 255)),
                ("tiles_box", (255, 0, 0)),
                ("tiles_gc", (0, 255, 0)),
            ):
                for b in pr[key]["boxes"].get(name, []):
                    cv2.rectangle(img, b[:2], b[2:], col, 1)
            x0, y0, x1, y1 = (int(v) for v in res.target.bbox_xyxy)
            m = 40
            sub = img[max(0, y0 - m) : y1 + m, max(0, x0 - m) : x1 + m]
            tag = "WRONG" if wrong else "ok"
            name = f"s{it['seed']}_{it['index']:02d}_{key}_{obj.name.replace(' ', '_')}_{tag}"
            cv2.imwrite(str(out / f"{name}.png"), sub)
            with (out / "index.txt").open("a") as fh:
                ps = {k: np.round(v, 2).tolist() for k, v in pr[key]["probs"].items()}
                fh.write(f"{name} true {obj.material} {ps}\n")


def photos(root: Path) -> None:
    """The crop variants on real photos: the 413 held-out photos (box = the photo) and the
    whole-object photos of benchmarks/material.py's `fusion` (TrashNet: a box on the board)."""
    import cv2

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from material import _fg_box, real_split

    from visgrasp.material import crop as C
    from visgrasp.material.realdata import source_of
    from visgrasp.material.train import metrics
    from visgrasp.pipeline import Pipeline
    from visgrasp.records import Detection

    clf = Pipeline.default().material_classifier
    split = real_split(clf, root)
    whole = [(f, y) for f, y in split if source_of(f) == "trashnet" or "_object_" in f.name]
    whole = [it for c in range(len(clf.classes)) for it in [x for x in whole if x[1] == c][:40]]
    for name, items, fg in (("held-out (413)", split, False), ("whole-object", whole, True)):
        res: dict = {"centre": [], "centre + inner75": [], "centre 0.75 + tiles (box) 0.25": []}
        ys = []
        for f, y in items:
            img = cv2.imread(str(f))
            h, w = img.shape[:2]
            box = _fg_box(img) if fg and source_of(f) == "trashnet" else (0, 0, w, h)
            det = Detection(category="object", bbox_xyxy=box)
            bw, bh = box[2] - box[0], box[3] - box[1]
            cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
            cen = clf.target_box(img, det)
            inner = _square(img.shape[:2], cx, cy, max(48.0, 0.75 * min(bw, bh)))
            tiles = C.tile_boxes(img.shape[:2], box, None, n=4)
            p = crop_probs(clf, img, [cen, inner])
            pt = crop_probs(clf, img, tiles)
            res["centre"].append(p[0])
            res["centre + inner75"].append(p.mean(0))
            res["centre 0.75 + tiles (box) 0.25"].append(
                0.75 * p[0] + 0.25 * pt.mean(0) if len(pt) else p[0]
            )
            ys.append(y)
        y = np.array(ys)
        for k, ps in res.items():
            m = metrics(np.array(ps), y, clf.classes)
            low = float((np.array(ps).max(1) < clf.config.min_confidence).mean())
            print(
                f"{name} {k}: mean per-class {m['mean_class_accuracy']:.3f} acc "
                f"{m['accuracy']:.3f} ECE {m['ece']:.3f} NLL {m['nll']:.3f} "
                f"below min_confidence {low:.1%} (n {len(y)})",
                flush=True,
            )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "step", choices=("cache", "probs", "replay", "study", "crops", "photos", "weights")
    )
    ap.add_argument("--seed", type=int, nargs="+", default=[3, 4, 5, 6])
    ap.add_argument("--out", "--cache", dest="cache", default="/tmp/mat7cache")
    ap.add_argument("--limit", type=int)
    ap.add_argument("--labels-only", action="store_true", help="study: label figures, no grasps")
    ap.add_argument(
        "--only", nargs="*", help="study: the variants whose name contains one of these"
    )
    ap.add_argument(
        "--weights",
        nargs="+",
        default=["shipped"],
        help="weights: material checkpoints to replay (`shipped`: the default file)",
    )
    a = ap.parse_args(argv)
    if any(s in (0, 1, 2) for s in a.seed):
        raise SystemExit("seeds 0-2 are the held-out figures: study on seeds 3 and up")
    if a.step == "cache":
        cache(a.seed, Path(a.cache), a.limit)
        return 0
    if a.step == "probs":
        probs_step(Path(a.cache), a.seed)
        return 0
    if a.step == "photos":
        from visgrasp.material.realdata import shared_data_dir

        photos(shared_data_dir() / "materials-real")
        return 0
    if a.step == "crops":
        dump_crops(Path(a.cache), a.seed, Path(a.cache) / "crops")
        return 0
    if a.step == "weights":
        weights_step(Path(a.cache), a.seed, a.weights)
        return 0
    if a.step == "study":
        study(Path(a.cache), a.seed, a.only, grasp=not a.labels_only)
        return 0
    from visgrasp.pipeline import Pipeline

    pipe = Pipeline.default()
    items = load(Path(a.cache), a.seed)
    for arm, (ok, n, fails) in tally(pipe, items).items():
        print(f"cached plans  {arm}: {ok}/{n} {fails}")
    # the check of the replay: re-planned from the cached material, the same outcomes
    replanned = tally(pipe, items, material_fn=lambda _it, perc: perc["result"].material)
    for arm, (ok, n, fails) in replanned.items():
        print(f"re-planned    {arm}: {ok}/{n} {fails}")
    for arm in REPLAY_ARMS:
        base = Counter(
            it["trial"].arms[arm].cause for it in items if not it["trial"].arms[arm].success
        )
        print(f"run_trials    {arm}: {len(items) - sum(base.values())}/{len(items)} {dict(base)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
