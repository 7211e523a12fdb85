"""FPV benchmark: `visgrasp eval` on the committed 30-image set and on a larger rendered set, written
to the "fpv-*" sections of docs/benchmarks.md (size MAPE bbox vs mask, weight, R_s, mAP@0.5, latency).

Usage: python benchmarks/fpv_eval.py [--n 150] [--seed 1000] [--cache DIR]
       python benchmarks/fpv_eval.py --weight-only [--n 60] [--seed 5000]   # section "fpv-weight" only
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from _report import stamp, write_section  # noqa: E402

from visgrasp.eval.dataset import load_dataset  # noqa: E402
from visgrasp.eval.report import STAGE_ORDER  # noqa: E402
from visgrasp.eval.runner import evaluate  # noqa: E402

RUNS = (
    ("oracle", "bbox", None),
    ("oracle", "mask", None),
    ("default", "bbox", None),
    ("default", "mask", None),
    ("default", "bbox", 0.3),
)


def _pct(v) -> str:
    return "n/a" if v is None else f"{v:.1f}%"


def _grams(v) -> str:
    return "n/a" if v is None else f"{v:.0f} g"


def _table(name: str, results: dict) -> str:
    lines = [
        f"| {name} | R_s | mAP@0.5 | size MAPE | weight MAPE | weight MAD | weight MAPE containers | material | ms/image |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (det, siz, thr), r in results.items():
        oc = r["outcomes"]
        mat = (
            "given (GT)"
            if r["material_accuracy"] is None
            else f"{100 * r['material_accuracy']:.1f}%"
        )
        lines.append(
            f"| {det} boxes{'' if thr is None else f' (score >= {thr})'}, {siz} sizing | {100 * r['r_s']:.1f}% ({oc.get('tp', 0)}/{oc.get('fp', 0)}/{oc.get('miss', 0)}) "
            f"| {r['map50']:.3f}{' (oracle)' if det == 'oracle' else ''} | {_pct(r['size_mape_pct'])} (n={r['n_sized']}) "
            f"| {_pct(r['weight_mape_pct'])} | {_grams(r['weight_mad_g'])} "
            f"| {_pct(r['weight_mape_pct_containers'])} | {mat} | {r['latency_ms'].get('total', float('nan')):.0f} |"
        )
    return "\n".join(lines)


def _per_object(bbox: dict, mask: dict) -> str:
    rows_b = {r["object"]: r for r in bbox["size_table"]}
    rows_m = {r["object"]: r for r in mask["size_table"]}
    lines = [
        "| object | n | actual w x h (cm) | bbox: predicted (diff % area) | mask: predicted (diff % area) |",
        "|---|---|---|---|---|",
    ]
    for name in sorted(set(rows_b) | set(rows_m)):
        b, m = rows_b.get(name), rows_m.get(name)
        ref = b or m
        fb = (
            f"{b['pred_w_cm']:.1f} x {b['pred_h_cm']:.1f} ({b['area_ape_pct']:.1f})" if b else "n/a"
        )
        fm = (
            f"{m['pred_w_cm']:.1f} x {m['pred_h_cm']:.1f} ({m['area_ape_pct']:.1f})" if m else "n/a"
        )
        lines.append(
            f"| {name} | {ref['n']} | {ref['true_w_cm']:.1f} x {ref['true_h_cm']:.1f} | {fb} | {fm} |"
        )
    return "\n".join(lines)


def _latency(r: dict) -> str:
    keys = sorted(r["latency_ms"], key=lambda s: STAGE_ORDER.index(s) if s in STAGE_ORDER else 99)
    lines = [
        "| stage | " + " | ".join(keys) + " |",
        "|---" * (len(keys) + 1) + "|",
        "| mean ms | " + " | ".join(f"{r['latency_ms'][k]:.1f}" for k in keys) + " |",
    ]
    return "\n".join(lines)


def _run_all(ds, label: str) -> dict:
    out = {}
    for det, siz, thr in RUNS:
        t = time.perf_counter()
        out[(det, siz, thr)] = evaluate(
            ds, det, siz, material="auto", progress=True, score_threshold=thr
        )
        print(f"{label} {det}/{siz}: {time.perf_counter() - t:.0f} s", file=sys.stderr)
    return out


def _weight_table(results: dict) -> str:
    lines = [
        "| set, sizing | targets | weight MAPE, fill unknown (half full) | fill given (all / containers) "
        "| paper's protocol, containers full (all / containers) | size MAPE |",
        "|---|---|---|---|---|---|",
    ]
    for (set_name, siz), r in results.items():
        lines.append(
            f"| {set_name}, oracle boxes, {siz} sizing | {r['n_weighed']} | {_pct(r['weight_mape_pct'])} "
            f"| {_pct(r['weight_mape_pct_fill_given'])} / {_pct(r['weight_mape_pct_fill_given_containers'])} "
            f"| {_pct(r['weight_mape_pct_full'])} / {_pct(r['weight_mape_pct_full_containers'])} "
            f"| {_pct(r['size_mape_pct'])} |"
        )
    return "\n".join(lines)


def weight_only(args) -> int:
    """Weight MAPE three ways (fill unknown, fill given, containers full) with oracle boxes and the
    true material, on the committed set and a fresh render: isolates the shape x density model."""
    committed = load_dataset(ROOT / "tests" / "data" / "fpv")
    cache = Path(args.cache) / f"seed{args.seed}_n{args.n}"
    if not (cache / "annotations.json").exists():
        from visgrasp.sim.render import render_dataset

        render_dataset(cache, args.n, args.seed, progress=True)
    rendered = load_dataset(cache)
    res = {}
    for name, ds in (
        ("committed (30)", committed),
        (f"rendered ({args.n}, seeds {args.seed}-{args.seed + args.n - 1})", rendered),
    ):
        for siz in ("bbox", "mask"):
            res[(name, siz)] = evaluate(ds, "oracle", siz, material="given", progress=False)
    text = (
        "## FPV: weight with the fill level given (`benchmarks/fpv_eval.py --weight-only`)\n\n"
        + stamp()
        + "\n\n"
        "Oracle boxes (and masks), material given from the ground truth, so that only sizing and the weight "
        "model remain. The same WeightModel (visgrasp defaults: walls by category/material, lying bottles and "
        "glasses, hollow balls; docs/physics.md) three ways: containers half full (the fill cannot be seen), "
        "at the annotated `fill_fraction` (isolates the shape x density model from the unknowable fill), and "
        "full (the paper's protocol). True masses are the rendered objects' own.\n\n"
        + _weight_table(res)
    )
    print(text)
    write_section("fpv-weight", text)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--weight-only",
        action="store_true",
        help="only the weight section (oracle boxes, material given)",
    )
    ap.add_argument("--n", type=int, default=150, help="images in the rendered set")
    ap.add_argument(
        "--seed",
        type=int,
        default=1000,
        help="first seed of the rendered set (the committed set uses 0-29)",
    )
    ap.add_argument(
        "--cache",
        default=str(Path(tempfile.gettempdir()) / "visgrasp-fpv-bench"),
        help="where the rendered set goes (reused when present)",
    )
    args = ap.parse_args()
    if args.weight_only:
        return weight_only(args)

    committed = load_dataset(ROOT / "tests" / "data" / "fpv")
    res_c = _run_all(committed, "committed")

    cache = Path(args.cache) / f"seed{args.seed}_n{args.n}"
    render_s = None
    if not (cache / "annotations.json").exists():
        from visgrasp.sim.render import render_dataset

        t = time.perf_counter()
        render_dataset(cache, args.n, args.seed, progress=True)
        render_s = (time.perf_counter() - t) / args.n
    rendered = load_dataset(cache)
    res_r = _run_all(rendered, "rendered")

    note = (
        "Oracle boxes are the ground-truth boxes (and masks): they isolate sizing and weight, and their "
        "mAP is 1 by construction. Columns R_s give (TP/FP/miss). Size MAPE is on the w*h area over the "
        "TP images; the ground truth is the object's own size (widest extent across its axis x extent "
        "along it, Table 3's actual size). The bbox method is visgrasp's ArucoSizer (the paper's Eq. 6-9, "
        "fronto plane); the mask method is `ArucoSizer.measure_world` (solids standing on the table about "
        "world up from the marker pose and the glove IMU, docs/decisions.md; GrabCut inside the box when "
        "the detector gives no mask). Weight uses visgrasp's WeightModel (containers "
        "estimated half full; the force plan assumes them full) against true masses at random fill levels. Material: "
        f"{res_c[('oracle', 'bbox', None)]['material_mode']}."
    )
    write_section(
        "fpv-committed",
        "## FPV: committed set (tests/data/fpv, 30 images)\n\n"
        + stamp()
        + "\n\n"
        + note
        + "\n\n"
        + _table("committed set", res_c)
        + "\n\nPer object, oracle boxes (Table 3 layout):\n\n"
        + _per_object(res_c[("oracle", "bbox", None)], res_c[("oracle", "mask", None)]),
    )
    r_note = f"Rendered with `visgrasp render` (seeds {args.seed}-{args.seed + args.n - 1})"
    if render_s is not None:
        r_note += f" at {render_s:.2f} s per 1280x720 image"
    write_section(
        "fpv-rendered",
        f"## FPV: rendered set ({args.n} images)\n\n"
        + stamp()
        + "\n\n"
        + r_note
        + ". "
        + note
        + "\n\n"
        + _table("rendered set", res_r)
        + "\n\nPer object, oracle boxes (Table 3 layout):\n\n"
        + _per_object(res_r[("oracle", "bbox", None)], res_r[("oracle", "mask", None)]),
    )
    write_section(
        "fpv-latency",
        "## FPV: latency per stage (Table 6 layout)\n\n" + stamp() + "\n\n"
        f"Default detector, bbox sizing, mean over the {args.n} rendered images (model loading excluded "
        "from total; `model_load` is once per process):\n\n"
        + _latency(res_r[("default", "bbox", None)])
        + "\n\nDefault detector, mask sizing (GrabCut inside the box):\n\n"
        + _latency(res_r[("default", "mask", None)]),
    )
    for name, res in (("committed", res_c), ("rendered", res_r)):
        for k, r in res.items():
            print(
                name,
                k,
                {
                    x: r[x]
                    for x in ("r_s", "map50", "size_mape_pct", "weight_mape_pct", "weight_mad_g")
                },
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
