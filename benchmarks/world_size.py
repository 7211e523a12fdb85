"""World sizing benchmark: size MAPE (w*h area) of the object's own size with oracle masks, on exact
synthetic projections made here (not by visgrasp's renderer) and on a freshly rendered FPV set;
writes the "world-size" section of docs/benchmarks.md.

Exact set: solids of revolution whose profiles are defined below (cups as frusta, bottles with a
shoulder and neck, wine glasses with foot, stem and bowl, parabolic and spherical-cap bowls,
balls), standing on a table beside the marker at their own depth (+-5 cm along the line of
sight), glasses pitched 15-50 deg, the marker upright or turned to the glasses (+-20 deg yaw,
+-10 deg pitch), drawn analytically with cv2 (`visgrasp.sim.geometry.lathe_silhouette`), the marker's
corners projected with 0.2 px noise and the glove IMU exact (`visgrasp.sim.geometry.imu_for_marker`).
Variants "table free": the table anywhere 0-15 cm (or 0-30 cm) below the marker, which breaks the
glove-resting assumption (`sizing.support_below_marker_cm` = 1.5-5 cm); each family is sized
with the support cue weighed (the default, with the size prior `sizing.size_prior`), the same
without the size prior, with the resting range taken as certain (as before) and with no support
cue, on the same scenes. Each exact row also gives
the MAPE with every size rescaled to the object's true depth (shape error alone), and the cost of
`measure_world` per mask. A second rendered set holds bowls only (the category whose foot the
view hides).

Usage: python benchmarks/world_size.py [--n-exact 80] [--n-render 40] [--n-bowls 20] [--seed 5000]
       [--cache DIR]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from _report import stamp, write_section  # noqa: E402

from visgrasp.camera import Camera  # noqa: E402
from visgrasp.config import ArucoConfig, SizingConfig  # noqa: E402
from visgrasp.detect.sizing import ArucoSizer  # noqa: E402
from visgrasp.errors import VisgraspError  # noqa: E402
from visgrasp.sim.geometry import (
    imu_for_marker,
    lathe_silhouette,
    level_camera_up,
    sphere_silhouette,
)  # noqa: E402

CAM = Camera.paper_default()


# ----------------------------------------------------------------------------- exact profiles
def _cup(rng):
    rb, rt, h = rng.uniform(2.8, 3.8), rng.uniform(3.5, 4.8), rng.uniform(7.0, 12.0)
    return "cup", np.array([[0, 0], [rb, 0], [rt, h], [0, h]])


def _bottle(rng):
    r, h = rng.uniform(2.8, 4.5), rng.uniform(14.0, 28.0)
    neck = rng.uniform(1.0, 1.5)
    t = np.linspace(0, 1, 12)
    sh = np.column_stack([r - (r - neck) * np.sin(t * np.pi / 2) ** 2, 0.6 * h + t * 0.22 * h])
    return "bottle", np.concatenate([[[0, 0], [r, 0]], sh, [[neck, h], [0, h]]])


def _wine_glass(rng):
    rf, rb, h = rng.uniform(2.8, 3.6), rng.uniform(3.2, 4.5), rng.uniform(14.0, 22.0)
    stem = 0.42 * h
    t = np.linspace(0, 1, 16)
    bowl = np.column_stack(
        [
            0.4
            + (rb - 0.4)
            * np.sin(np.minimum(t / 0.7, 1) * np.pi / 2)
            * (1 - 0.08 * np.maximum(t - 0.7, 0) / 0.3),
            stem + t * (h - stem),
        ]
    )
    return "wine glass", np.concatenate(
        [[[0, 0], [rf, 0], [rf, 0.3], [0.4, 0.6], [0.4, stem]], bowl[1:], [[0, h]]]
    )


def _bowl(rng):
    R = rng.uniform(6.0, 10.0)
    d = R * rng.uniform(0.6, 0.9)  # depth 0.3-0.45 of the rim diameter
    z = np.linspace(0, d, 16)
    if rng.random() < 0.5:  # parabolic wall from a foot
        f = R * rng.uniform(0.3, 0.5)
        r = f + (R - f) * np.sqrt(z / d)
    else:  # a spherical cap cut flat at the bottom
        rho = (R * R + d * d) / (2 * d)
        z0 = d * rng.uniform(0.05, 0.15)
        zz = z0 + z * (d - z0) / d
        r = np.sqrt(np.maximum(2 * rho * zz - zz * zz, 0.0))
        z = zz - z0
    return "bowl", np.concatenate([[[0, 0]], np.column_stack([r, z]), [[0, z[-1]]]])


SHAPES = (_cup, _bottle, _wine_glass, _bowl)


def _exact_scene(rng, table_below_cm: tuple[float, float]):
    """(category, mask, true (w, h), marker corners, rvec, tvec, imu, world up, true horizontal
    distance camera -> object axis, table below the marker's centre) of one exact scene, or None.
    The table lies uniformly ``table_below_cm`` below the marker's centre."""
    pitch = rng.uniform(15.0, 50.0)
    up = level_camera_up(pitch)
    mu, mv = rng.uniform(0.55, 0.72) * CAM.width, rng.uniform(0.5, 0.68) * CAM.height
    t_m = CAM.rays(np.array([[mu, mv]]))[0] * rng.uniform(30.0, 50.0)
    d = t_m / np.linalg.norm(t_m)
    e1 = d - (d @ up) * up
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    z = -d if rng.random() < 0.5 else -e1  # facing the glasses, or upright
    yaw = math.radians(rng.uniform(-20, 20))
    z = math.cos(yaw) * z + math.sin(yaw) * np.cross(up, z) + (1 - math.cos(yaw)) * (up @ z) * up
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    R = cv2.Rodrigues(x * math.radians(rng.uniform(-10, 10)))[0] @ R
    rvec = cv2.Rodrigues(R)[0].ravel()
    below = rng.uniform(*table_below_cm)
    table = float(t_m @ up) - below
    if rng.random() < 0.2:
        cat, r = "sports ball", rng.uniform(3.0, 6.0)
        half, true = r, (2 * r, 2 * r)
    else:
        cat, prof = SHAPES[int(rng.integers(len(SHAPES)))](rng)
        half, true = (
            float(prof[:, 0].max()),
            (2 * float(prof[:, 0].max()), float(np.ptp(prof[:, 1]))),
        )
    lateral = float(t_m @ e2) + 1.6 + rng.uniform(1.0, 3.0) + half
    along = float(t_m @ e1) + rng.uniform(-5.0, 5.0)
    base = along * e1 + lateral * e2 + table * up
    mask = (
        sphere_silhouette(base + up * half, half, CAM)
        if cat == "sports ball"
        else lathe_silhouette(prof, base, up, CAM)
    )
    if mask.sum() < 200 or mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any():
        return None
    corners = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], float) @ R.T + t_m
    px = CAM.project(corners) + rng.normal(0.0, 0.2, (4, 2))
    axis_cm = float(np.hypot(along, lateral))  # the axis (a ball's centre) from the camera, level
    return cat, mask, true, px, rvec, t_m, imu_for_marker(rvec, pitch), up, axis_cm, below


TABLE_ON = (1.5, 5.0)  # the glove resting on or hovering just above the table
TABLE_FREE = (0.0, 15.0)
TABLE_FREE_30 = (0.0, 30.0)  # the hand held higher


def run_exact(
    n: int,
    seed: int,
    table_below_cm: tuple[float, float] = TABLE_ON,
    sizing: SizingConfig | dict[str, SizingConfig] | None = None,
    stream: int | None = None,
) -> dict:
    """The exact rows' figures on ``n`` scenes; ``stream`` picks the random stream (default: 0 for
    the table at TABLE_ON, 1 otherwise, the streams the two families have always used).
    ``sizing`` a dict: every config sized on the same scenes, {label: figures}."""
    if stream is None:
        stream = 0 if tuple(table_below_cm) == TABLE_ON else 1
    rng = np.random.default_rng([seed, stream])
    many = isinstance(sizing, dict)
    configs = sizing if isinstance(sizing, dict) else {"": sizing or SizingConfig()}
    sizers = {k: ArucoSizer(ArucoConfig(), CAM, c) for k, c in configs.items()}
    acc = {
        k: {"ape": [], "by_cat": defaultdict(list), "up": [], "td": [], "t": [], "fails": 0}
        for k in configs
    }
    pose_bad = amb = 0
    done = 0
    while done < n:
        sc = _exact_scene(rng, table_below_cm)
        if sc is None:
            continue
        cat, mask, true, px, rvec, t_m, imu, up, axis_cm, _below = sc
        done += 1
        mk = None
        for k, sizer in sizers.items():
            r = acc[k]
            try:
                if mk is None:  # the marker stage does not depend on the sizing config
                    mk = sizer.pose_from_corners(px, 0, imu=imu)
                    r_err = cv2.Rodrigues(
                        cv2.Rodrigues(np.asarray(mk.rvec))[0].T @ cv2.Rodrigues(rvec)[0]
                    )[0]
                    pose_bad += math.degrees(float(np.linalg.norm(r_err))) > 5.0
                    amb += mk.ambiguous
                t0 = time.perf_counter()
                size = sizer.measure_world(mask, cat, mk)
            except VisgraspError:
                r["fails"] += 1
                continue
            r["t"].append(time.perf_counter() - t0)
            r["up"].append(math.degrees(math.acos(min(1.0, float(np.dot(size.world_up_cam, up))))))
            a = abs(size.width_cm * size.height_cm / (true[0] * true[1]) - 1) * 100
            r["ape"].append(a)
            r["by_cat"][cat].append(a)
            kd = axis_cm / size.depth_cm  # the same silhouette at the true depth: sizes scale
            r["td"].append(
                abs(kd * kd * size.width_cm * size.height_cm / (true[0] * true[1]) - 1) * 100
            )
    out = {
        k: {
            "n": done,
            "mape": float(np.mean(r["ape"])),
            "median": float(np.median(r["ape"])),
            "mape_true_depth": float(np.mean(r["td"])),
            "fails": r["fails"],
            "per_cat": {c: (len(v), float(np.mean(v))) for c, v in sorted(r["by_cat"].items())},
            "up_err_median": float(np.median(r["up"])),
            "up_err_p95": float(np.percentile(r["up"], 95)),
            "pose_bad": pose_bad,
            "ambiguous": amb,
            "ms": 1000 * float(np.mean(r["t"])),
            "ms_p95": 1000 * float(np.percentile(r["t"], 95)),
        }
        for k, r in acc.items()
    }
    return out if many else out[""]


def run_render(
    n: int, seed: int, cache: Path | None, categories: list[str] | None = None, all_methods=True
) -> dict:
    from visgrasp.eval.dataset import load_dataset
    from visgrasp.eval.runner import evaluate
    from visgrasp.sim.render import SceneConfig, render_dataset

    tag = "-".join(categories) if categories else "all"
    out = (cache or Path(tempfile.mkdtemp(prefix="visgrasp-world-"))) / f"render-{seed}-{n}"
    if categories:
        out = out.with_name(out.name + "-" + tag.replace(" ", "_"))
    if not (out / "annotations.json").exists():
        t0 = time.perf_counter()
        # only the categories asked for: no Table 3 objects either
        cfg = SceneConfig(categories=categories, paper_object_fraction=0.0) if categories else None
        render_dataset(out, n, seed, cfg=cfg)
        print(f"rendered {n} scenes ({tag}) in {time.perf_counter() - t0:.0f} s", flush=True)
    ds = load_dataset(out)
    res = {}
    methods = (
        ("mask, world fit", "mask", "on"),
        ("mask, marker plane + shape priors", "mask", "off"),
        ("bbox (Eq. 6-9, fronto)", "bbox", "on"),
    )
    for label, sizing, world in methods if all_methods else methods[:1]:
        res[label] = evaluate(ds, "oracle", sizing, material="given", world=world)
    return {"n": len(ds), "results": res, "path": out}


def _fmt_cat(pc: dict) -> str:
    return ", ".join(f"{k} {v:.1f}% (n={m})" for k, (m, v) in pc.items())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-exact", type=int, default=80)
    ap.add_argument("--n-render", type=int, default=40)
    ap.add_argument("--n-bowls", type=int, default=20, help="rendered bowl-only scenes (0: none)")
    ap.add_argument("--seed", type=int, default=5000)
    ap.add_argument("--cache", type=Path, default=None, help="keep the rendered set here")
    args = ap.parse_args()
    load = [os.getloadavg()]
    niceness = os.nice(0)

    ex = {}
    resting_only = SizingConfig(support_other_below_marker_cm=None, support_weight=1.0)
    cue_off = SizingConfig(support_below_marker_cm=None)
    for family, table in (
        ("table 1.5-5 cm below the marker", TABLE_ON),
        ("table free (0-15 cm below)", TABLE_FREE),
        ("table free (0-30 cm below)", TABLE_FREE_30),
    ):
        stream = {TABLE_ON: 0, TABLE_FREE: 1, TABLE_FREE_30: 2}[table]
        got = run_exact(
            args.n_exact,
            args.seed,
            table,
            {
                "support cue weighed (default)": SizingConfig(),
                "support cue weighed, size prior off": SizingConfig(size_prior="off"),
                "resting range only (as before)": resting_only,
                "support cue off": cue_off,
            },
            stream=stream,
        )
        for k, r in got.items():
            ex[f"{family}, {k}"] = r
            print(family, k, r, flush=True)
    rd = run_render(args.n_render, args.seed, args.cache)
    for k, r in rd["results"].items():
        print(k, r["size_mape_pct"], r["size_mape_pct_per_category"], flush=True)
    bw = None
    if args.n_bowls > 0:
        bw = run_render(args.n_bowls, args.seed + 3000, args.cache, ["bowl"], all_methods=False)
        r = bw["results"]["mask, world fit"]
        print("bowls", r["size_mape_pct"], flush=True)
    load.append(os.getloadavg())

    lines = [
        "## World sizing: the object's own size (issue 10)",
        "",
        stamp(),
        f"Run at niceness {niceness}; load average (1/5/15 min) {load[0][0]:.1f}/{load[0][1]:.1f}/"
        f"{load[0][2]:.1f} at the start, {load[-1][0]:.1f}/{load[-1][1]:.1f}/{load[-1][2]:.1f} at "
        "the end (2 cores shared): the ms figures are under that load.",
        "",
        "Size MAPE is on the w*h area against the object's own size (widest extent across its axis x "
        "extent along it), with oracle masks. The world fit is `ArucoSizer.measure_world` "
        '(docs/decisions.md, "Size in the world").',
        "",
        f"**Exact synthetic projections** ({args.n_exact} scenes each, seed {args.seed}; made by "
        "`benchmarks/world_size.py`, not by visgrasp's renderer: lathe profiles and spheres drawn "
        "analytically with cv2, glasses pitched 15-50 deg, marker upright or facing the glasses with "
        "+-20 deg yaw / +-10 deg pitch and 0.2 px corner noise, exact full IMU orientation, objects "
        "on the table beside the glove with depth offsets +-5 cm):",
        "",
        "| scenes | size MAPE | median | at the true depth | per category | world up error median / 95th pct | poses > 5 deg off | ambiguous | ms per mask (mean / 95th pct) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, r in ex.items():
        lines.append(
            f"| {label} | {r['mape']:.1f}% (n={r['n'] - r['fails']}) | {r['median']:.1f}% "
            f"| {r['mape_true_depth']:.1f}% | {_fmt_cat(r['per_cat'])} "
            f"| {r['up_err_median']:.2f} / {r['up_err_p95']:.2f} deg | {r['pose_bad']} | {r['ambiguous']} "
            f"| {r['ms']:.0f} / {r['ms_p95']:.0f} |"
        )
    lines += [
        "",
        f"**Rendered FPV set** (`visgrasp render`, {rd['n']} scenes from seed {args.seed}, the "
        "renderer's default geometry: targets standing on the table at +-5 cm depth offsets, pitch "
        "15-50 deg, marker upright or facing; scored by `visgrasp eval --detector oracle`):",
        "",
        "| method | size MAPE | per category | weight MAPE |",
        "|---|---|---|---|",
    ]
    for label, r in rd["results"].items():
        pc = ", ".join(f"{k} {v:.1f}%" for k, v in r["size_mape_pct_per_category"].items())
        lines.append(
            f"| {label} | {r['size_mape_pct']:.1f}% (n={r['n_sized']}) | {pc} | {r['weight_mape_pct']:.1f}% |"
        )
    if bw is not None:
        r = bw["results"]["mask, world fit"]
        pc = ", ".join(f"{k} {v:.1f}%" for k, v in r["size_mape_pct_per_category"].items())
        lines += [
            "",
            f"**Rendered bowls only** ({bw['n']} scenes from seed {args.seed + 3000}, otherwise the "
            f"same geometry): mask, world fit {r['size_mape_pct']:.1f}% (n={r['n_sized']}; {pc}), "
            f"weight MAPE {r['weight_mape_pct']:.1f}%.",
        ]
    lines += [
        "",
        "The support-plane cue: the table 1.5-5 cm below the marker's centre when the glove rests "
        "on or hovers just above it, else anywhere 0-30 cm below (the hand held above it), 3 to 1 "
        "(`sizing.support_weight` = 0.75); the object's lowest point on that table gives a "
        "posterior over its depth within the marker's +-5 cm bound, and the depth minimising the "
        'expected area error is taken (`detect.sizing.depth_from_support`). "Resting range only" '
        "is the cue as it was: the resting range taken as certain wherever it overlaps the bound. "
        "The weight and the other range were chosen on seed 6000 of the three families, not on "
        "these scenes. The size prior (`sizing.size_prior`, on by default; visgrasp/data/"
        "size_prior.toml: per category a log-normal over the object's own width and height, "
        "written from the paper's Table 3 and everyday dimensions with a source per row) "
        "multiplies that posterior, so a depth that makes the object an unusual size for its "
        'category loses weight; "size prior off" is the cue alone, and the other rows have the '
        "prior on (its weight, 1, was chosen on seed 6000: docs/decisions.md). "
        '"At the true depth" rescales each size to the object\'s '
        "true distance: what is left is the fit's own error (shape, world up, a bowl's hidden "
        "foot). A silhouette with a known world up fixes the object only up to a scale about the "
        "camera (every image cue, the rim ellipse's eccentricity and the base's contact with a "
        "hypothesised plane included, is the same for the object twice as big twice as far), so "
        "no image test can tell a right support cue from a wrong one: the weight trades the "
        "tabletop family against the free ones, and the gap between the two columns is the depth.",
    ]
    write_section("world-size", "\n".join(lines))
    print("wrote the world-size section of docs/benchmarks.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
