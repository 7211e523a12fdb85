"""Size prior study (issue 10): the world fit's size MAPE with the per-category size prior
(`sizing.size_prior`, visgrasp/data/size_prior.toml) off and on at several weights, on
benchmarks/world_size.py's exact families and on a rendered set / the committed FPV set through
`visgrasp eval --detector oracle` (mask sizing). Prints only: it writes nothing to
docs/benchmarks.md (the lead re-runs benchmarks/world_size.py for the reported figures).

Choose on validation seeds only (world_size.py's seed 6000; its seed 5000 is the reported one).

Usage: python benchmarks/size_prior_study.py [--n-exact 120] [--seed 6000] [--weights 0.5,1,2]
       [--n-render 40] [--cache DIR] [--committed]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

import world_size  # noqa: E402

import visgrasp.config as vconfig  # noqa: E402
from visgrasp.config import SizingConfig  # noqa: E402

FAMILIES = (
    ("table 1.5-5 cm", world_size.TABLE_ON, 0),
    ("table free 0-15 cm", world_size.TABLE_FREE, 1),
    ("table free 0-30 cm", world_size.TABLE_FREE_30, 2),
)


def _configs(weights: list[float]) -> dict[str, SizingConfig]:
    out = {"prior off": SizingConfig(size_prior="off")}
    for w in weights:
        out[f"prior on, weight {w:g}"] = SizingConfig(size_prior="on", size_prior_weight=w)
    return out


def _eval_with(ds, size_prior: str, weight: float) -> dict:
    """`evaluate` (oracle, mask) with the sizing config's size prior set: evaluate builds its own
    SizingConfig, so the class it finds in visgrasp.config is swapped for the call."""
    from visgrasp.eval.runner import evaluate

    class _Sizing(SizingConfig):
        def __init__(self, **kw):
            kw.setdefault("size_prior", size_prior)
            kw.setdefault("size_prior_weight", weight)
            super().__init__(**kw)

    orig = vconfig.SizingConfig
    vconfig.SizingConfig = _Sizing  # type: ignore[misc]
    try:
        return evaluate(ds, "oracle", "mask", material="given")
    finally:
        vconfig.SizingConfig = orig  # type: ignore[misc]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-exact", type=int, default=120)
    ap.add_argument("--seed", type=int, default=6000)
    ap.add_argument("--weights", default="0.5,1,2")
    ap.add_argument("--n-render", type=int, default=0)
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--committed", action="store_true", help="also the committed FPV set")
    args = ap.parse_args()
    weights = [float(v) for v in args.weights.split(",") if v]
    print(f"niceness {os.nice(0)}, load {os.getloadavg()}", flush=True)
    if args.n_exact > 0:
        for family, table, stream in FAMILIES:
            got = world_size.run_exact(
                args.n_exact, args.seed, table, _configs(weights), stream=stream
            )
            for k, r in got.items():
                pc = ", ".join(f"{c} {v:.1f}" for c, (_, v) in r["per_cat"].items())
                print(
                    f"{family} | {k} | MAPE {r['mape']:.2f}% median {r['median']:.2f}% "
                    f"(n={r['n'] - r['fails']}) | true depth {r['mape_true_depth']:.2f}% | {pc}",
                    flush=True,
                )
    sets = []
    if args.n_render > 0:
        from visgrasp.eval.dataset import load_dataset
        from visgrasp.sim.render import render_dataset

        cache = args.cache or Path(tempfile.mkdtemp(prefix="visgrasp-sizeprior-"))
        out = cache / f"render-{args.seed}-{args.n_render}"
        if not (out / "annotations.json").exists():
            render_dataset(out, args.n_render, args.seed)
        sets.append((f"rendered seed {args.seed} n={args.n_render}", load_dataset(out)))
    if args.committed:
        from visgrasp.eval.dataset import load_dataset

        sets.append(("committed FPV", load_dataset(ROOT / "tests" / "data" / "fpv")))
    for name, ds in sets:
        for label, sp, w in [("prior off", "off", 1.0)] + [
            (f"prior on, weight {w:g}", "on", w) for w in weights
        ]:
            r = _eval_with(ds, sp, w)
            pc = ", ".join(f"{k} {v:.1f}" for k, v in r["size_mape_pct_per_category"].items())
            print(
                f"{name} | {label} | size MAPE {r['size_mape_pct']:.2f}% (n={r['n_sized']}) | "
                f"weight MAPE {r['weight_mape_pct']:.1f}% | {pc}",
                flush=True,
            )
    print(f"load at the end {os.getloadavg()}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
