"""Train the learned FPV detector's head (visgrasp.detect.learned) in two steps with cache files;
the logic is visgrasp.eval.detector_train (`visgrasp train detector` runs both steps at once).

  python scripts/train_detector.py features SET_DIR [SET_DIR ...] --out CACHE.pt [--views 4]
  python scripts/train_detector.py train --train CACHE.pt [...] --val VAL.pt --out HEAD.pt
  python scripts/train_detector.py rs VAL_SET_DIR [...] --head HEAD.pt [...]   # R_s on val sets
Views per rendered frame: the marker ROI the pipeline cuts (18 marker sides), the whole frame, a
zoom on one random object, then jittered marker ROIs; each flipped left-right at random.
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from visgrasp.errors import VisgraspError  # noqa: E402
from visgrasp.eval import detector_train as T  # noqa: E402


def cmd_features(args) -> int:
    items = T.cache_features(
        args.sets,
        args.views,
        args.seed,
        args.threads,
        not args.quiet,
        full_view=not args.no_full_view,
    )
    T.save_features(items, args.out)
    print(f"features: {len(items)} views -> {args.out}")
    return 0


def cmd_train(args) -> int:
    cfg = T.DetectorTrainConfig(
        epochs=args.epochs,
        batch=args.batch,
        lr=args.lr,
        width=args.width,
        size_weight=args.size_weight,
        schedule=args.schedule,
        init=args.init,
        seed=args.seed,
        threads=args.threads,
        progress=not args.quiet,
    )
    drop = set(args.drop_views)
    ranges = [tuple(int(v) for v in r.split("-")) for r in args.exclude_seeds]

    def kept(it) -> bool:  # frames rendered from an excluded seed (the file is named by it) go
        stem = it["file"].rsplit("/", 1)[-1].split(".")[0]
        seed = int(stem) if stem.isdigit() else None
        return seed is None or not any(lo <= seed <= hi for lo, hi in ranges)

    items = [
        it for p in args.train for it in T.load_features(p) if it["view"] not in drop and kept(it)
    ]
    val = [it for p in args.val for it in T.load_features(p) if kept(it)]
    data = {
        "train_caches": list(args.train),
        "val_caches": list(args.val),
        "dropped_train_views": sorted(drop),
        "excluded_seeds": list(args.exclude_seeds),
    }
    meta = T.train_head(items, val, args.out, cfg, data)
    print(meta)
    return 0


def cmd_rs(args) -> int:
    """R_s (Eq. 23) through the whole pipeline on validation sets, per head, backend and
    threshold: what a head and threshold are chosen by (never the benchmark's sets)."""
    import json

    from visgrasp.config import DetectorConfig
    from visgrasp.eval.dataset import load_dataset
    from visgrasp.eval.runner import evaluate

    sets = [load_dataset(d) for d in args.sets]
    for head in args.head:
        for backend in args.backend:
            backend, _, policy = backend.partition(":")
            grid = [
                (t, lt, n)
                for t in args.thresholds
                for lt in args.learned_thresholds
                for n in args.head_roi_sides
            ]
            for thr, lthr, sides in grid:
                own: dict = {} if sides is None else {"learned_roi_marker_sides": sides}
                if lthr is not None:  # else the config's default head threshold
                    own["learned_threshold"] = None if lthr < 0 else lthr
                cfg = DetectorConfig(
                    **own,
                    backend=backend,
                    learned_head_path=head,
                    score_threshold=thr,
                    learned_policy=policy or "union",
                )
                tot: dict[str, int] = {}
                for ds in sets:
                    r = evaluate(ds, "default", "bbox", material="given", detector_config=cfg)
                    for k, v in r["outcomes"].items():
                        tot[k] = tot.get(k, 0) + v
                n = sum(tot.values())
                rs = (tot.get("tp", 0) - tot.get("fp", 0)) / max(n, 1)
                row = {"head": head, "backend": backend, "policy": cfg.learned_policy}
                row.update({"threshold": thr, "learned_threshold": cfg.learned_threshold})
                row.update({"head_roi_sides": cfg.learned_roi_marker_sides})
                row.update({"r_s": rs, **tot})
                print(json.dumps(row), flush=True)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("features")
    f.add_argument("sets", nargs="+")
    f.add_argument("--out", required=True)
    f.add_argument("--views", type=int, default=4)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--threads", type=int, default=2)
    f.add_argument("--no-full-view", action="store_true", help="no whole-frame view")
    f.add_argument("--quiet", action="store_true")
    t = sub.add_parser("train")
    t.add_argument("--train", nargs="+", required=True)
    t.add_argument("--val", nargs="+", required=True)
    t.add_argument("--out", required=True)
    d = T.DetectorTrainConfig()
    t.add_argument("--epochs", type=int, default=d.epochs)
    t.add_argument("--batch", type=int, default=d.batch)
    t.add_argument("--lr", type=float, default=d.lr)
    t.add_argument("--width", type=int, default=d.width)
    t.add_argument("--size-weight", type=float, default=d.size_weight)
    t.add_argument("--schedule", default=d.schedule, choices=("cosine", "onecycle"))
    t.add_argument("--init", default=None, help="start from this head checkpoint")
    t.add_argument("--drop-views", nargs="*", default=[], help="view kinds left out of training")
    t.add_argument(
        "--exclude-seeds",
        nargs="*",
        default=[],
        metavar="LO-HI",
        help="leave out frames rendered from these seeds (e.g. another benchmark's)",
    )
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--quiet", action="store_true")
    r = sub.add_parser("rs")
    r.add_argument("sets", nargs="+")
    r.add_argument("--head", nargs="+", required=True)
    r.add_argument(
        "--backend",
        nargs="+",
        default=["ssd+learned-fpv"],
        help='detector backends; "ssd+learned-fpv:head-first" sets detector.learned_policy',
    )
    r.add_argument("--thresholds", nargs="+", type=float, default=[0.75])
    r.add_argument(
        "--learned-thresholds",
        nargs="+",
        type=float,
        default=[None],
        help="the head's own thresholds (detector.learned_threshold; -1: the SSD's)",
    )
    r.add_argument("--head-roi-sides", nargs="+", type=float, default=[None])
    args = ap.parse_args()
    cmds = {"features": cmd_features, "train": cmd_train, "rs": cmd_rs}
    try:
        return cmds[args.cmd](args)
    except VisgraspError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
