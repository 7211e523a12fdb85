"""Turns an evaluation dict into Markdown (Table 3 and Table 6 layouts), JSON and PNG plots.

Plots need matplotlib (extra `eval`); without it the Markdown and JSON are still written.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

STAGE_ORDER = ("load", "marker", "detect", "target", "size", "material", "weight", "plan", "total")


def _f(v, nd: int = 1, suffix: str = "") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    return f"{v:.{nd}f}{suffix}"


def summary_json(report: dict[str, Any]) -> dict[str, Any]:
    """The report without the per-image rows (what `--json` prints)."""
    return {k: v for k, v in report.items() if k != "images"}


def strict_json_ready(value):
    """The report with every NaN/inf replaced by None and numpy scalars by Python numbers, so that
    it serialises as strict JSON (``allow_nan=False``): a measure that could not be computed is null."""
    import numpy as np

    if isinstance(value, dict):
        return {str(k): strict_json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [strict_json_ready(v) for v in value]
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return str(value)


def dumps_strict(value, indent: int | None = None) -> str:
    """Strict JSON text of a report (no NaN, no Infinity)."""
    return json.dumps(strict_json_ready(value), indent=indent, allow_nan=False)


_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f]")


def md_text(value) -> str:
    """Text from a dataset (names, paths, error messages) made safe for Markdown and a terminal:
    control characters (NUL, ESC of ANSI sequences, ...) become visible escapes, newlines and
    table pipes cannot break the layout."""
    s = str(value)
    s = _CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}", s)
    return s.replace("\r", " ").replace("\n", " ").replace("|", "\\|")


def to_markdown(report: dict[str, Any], title: str = "FPV evaluation") -> str:
    r = report
    oc = r["outcomes"]
    dataset = md_text(r["dataset"]).replace("`", "'")
    lines = [
        f"# {title}",
        "",
        f"Dataset `{dataset}`: {r['n_images']} images; detector **{r['detector']}**, sizing "
        f"**{r['sizing']}**, material {r['material_mode']}.",
        "",
        "| measure | value |",
        "|---|---|",
        f"| R_s = (TP - FP)/n | {_f(r['r_s'] * 100 if r['r_s'] is not None else None, 1, '%')} "
        f"(TP {oc.get('tp', 0)}, FP {oc.get('fp', 0)}, miss {oc.get('miss', 0)}) |",
        f"| mAP@0.5 (strict one-to-one) | {_f(r['map50'], 3)}"
        f"{' (oracle boxes: 1 by construction)' if r['detector'] == 'oracle' else ''} |",
        f"| size MAPE (w*h area), {r['n_sized']} targets | {_f(r['size_mape_pct'], 1, '%')} |",
        f"| weight MAPE / mean abs. difference, {r['n_weighed']} targets | "
        f"{_f(r['weight_mape_pct'], 1, '%')} / {_f(r['weight_mad_g'], 1, ' g')} |",
        f"| weight MAPE, containers only | {_f(r['weight_mape_pct_containers'], 1, '%')} |",
        f"| weight MAPE with the true fill level given (all / containers) | "
        f"{_f(r.get('weight_mape_pct_fill_given'), 1, '%')} / "
        f"{_f(r.get('weight_mape_pct_fill_given_containers'), 1, '%')} |",
        f"| weight MAPE, paper's protocol: containers full (all / containers) | "
        f"{_f(r.get('weight_mape_pct_full'), 1, '%')} / "
        f"{_f(r.get('weight_mape_pct_full_containers'), 1, '%')} |",
        "| material accuracy | "
        f"{_f(r['material_accuracy'] * 100 if r['material_accuracy'] is not None else None, 1, '%')}"
        f"{' (material given from ground truth: not measured)' if r['material_accuracy'] is None else ''} |",
        f"| latency per image (total) | {_f(r['latency_ms'].get('total'), 0, ' ms')} |",
    ]
    if r["failure_reasons"]:
        lines += [
            "",
            "Non-TP images by reason: "
            + ", ".join(f"{md_text(k or 'other')}: {v}" for k, v in r["failure_reasons"].items()),
        ]
    lines += [
        "",
        "## Size per object (Table 3 layout)",
        "",
        "| object | n | actual w x h (cm) | predicted w x h (cm) | diff % of area | true g | predicted g |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in r["size_table"]:
        lines.append(
            f"| {md_text(row['object'])} | {row['n']} | {row['true_w_cm']:.1f} x {row['true_h_cm']:.1f} | "
            f"{row['pred_w_cm']:.1f} x {row['pred_h_cm']:.1f} | {row['area_ape_pct']:.1f} | "
            f"{_f(row['weight_true_g'])} | {_f(row['weight_pred_g'])} |"
        )
    if r["size_mape_pct_per_category"]:
        lines += [
            "",
            "Size MAPE per category: "
            + ", ".join(
                f"{md_text(k)} {v:.1f}%" for k, v in r["size_mape_pct_per_category"].items()
            ),
        ]
    lines += [
        "",
        "## Latency per stage (Table 6 layout)",
        "",
        "| stage | mean ms | images |",
        "|---|---|---|",
    ]
    for k in sorted(
        r["latency_ms"], key=lambda s: STAGE_ORDER.index(s) if s in STAGE_ORDER else 99
    ):
        lines.append(f"| {md_text(k)} | {r['latency_ms'][k]:.1f} | {r['latency_n'][k]} |")
    if r.get("material_confusion"):
        cls = r["material_classes"]
        lines += [
            "",
            "## Material confusion (rows: true, columns: predicted)",
            "",
            "| | " + " | ".join(cls) + " |",
            "|---" * (len(cls) + 1) + "|",
        ]
        for c, row in zip(cls, r["material_confusion"], strict=True):
            lines.append(f"| {c} | " + " | ".join(str(v) for v in row) + " |")
    if r["ap50_per_category"]:
        lines += [
            "",
            "AP@0.5 per category: "
            + ", ".join(f"{md_text(k)} {_f(v, 2)}" for k, v in r["ap50_per_category"].items()),
        ]
    return "\n".join(lines) + "\n"


def write_plots(report: dict[str, Any], out_dir: Path) -> list[Path]:
    """PNG plots: size error per object, true vs predicted weight, latency per stage, confusion."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    out: list[Path] = []
    rows = report["size_table"]
    if rows:
        fig, ax = plt.subplots(figsize=(8, 0.35 * len(rows) + 1.5))
        ax.barh(
            [md_text(x["object"]) for x in rows],
            [x["area_ape_pct"] for x in rows],
            color="tab:blue",
        )
        ax.set_xlabel("size error, % of w*h area")
        ax.set_title(
            f"size MAPE {report['size_mape_pct']:.1f}% ({report['sizing']}, {report['detector']})"
        )
        fig.tight_layout()
        out.append(out_dir / "size_error.png")
        fig.savefig(out[-1], dpi=90)
        plt.close(fig)
    pts = [
        (i["weight_true_g"], i["weight_pred_g"])
        for i in report["images"]
        if i["weight_pred_g"] is not None
    ]
    if pts:
        fig, ax = plt.subplots(figsize=(5, 5))
        t, p = zip(*pts, strict=True)
        ax.loglog(t, p, "o", alpha=0.7)
        lo, hi = min(min(t), min(p)) * 0.8, max(max(t), max(p)) * 1.25
        ax.plot([lo, hi], [lo, hi], "k--", lw=1)
        ax.set_xlabel("true mass (g)")
        ax.set_ylabel("estimated mass (g)")
        ax.set_title(f"weight MAPE {report['weight_mape_pct']:.1f}%")
        fig.tight_layout()
        out.append(out_dir / "weight.png")
        fig.savefig(out[-1], dpi=90)
        plt.close(fig)
    lat = {k: v for k, v in report["latency_ms"].items() if k != "total"}
    if lat:
        fig, ax = plt.subplots(figsize=(6, 3))
        ax.bar(list(lat), list(lat.values()), color="tab:orange")
        ax.set_ylabel("mean ms per image")
        ax.set_title(f"latency, total {report['latency_ms'].get('total', float('nan')):.0f} ms")
        fig.tight_layout()
        out.append(out_dir / "latency.png")
        fig.savefig(out[-1], dpi=90)
        plt.close(fig)
    if report.get("material_confusion"):
        import numpy as np

        cm = np.asarray(report["material_confusion"])
        fig, ax = plt.subplots(figsize=(4.5, 4))
        ax.imshow(cm, cmap="Blues")
        cls = report["material_classes"]
        ax.set_xticks(range(len(cls)), cls, rotation=45)
        ax.set_yticks(range(len(cls)), cls)
        for (i, j), v in np.ndenumerate(cm):
            ax.text(j, i, str(v), ha="center", va="center")
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
        fig.tight_layout()
        out.append(out_dir / "material_confusion.png")
        fig.savefig(out[-1], dpi=90)
        plt.close(fig)
    return out


def write_report(report: dict[str, Any], out_dir: str | Path) -> list[Path]:
    """Write report.md, report.json (with per-image rows) and the PNG plots into ``out_dir``."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    (d / "report.md").write_text(to_markdown(report), encoding="utf-8")
    (d / "report.json").write_text(dumps_strict(report, indent=1), encoding="utf-8")
    return [d / "report.md", d / "report.json", *write_plots(report, d)]
