"""Render FPV scenes whose targets are Table 3's containers, as the end-to-end trials render them,
for the material classifier's synthetic set (`python -m visgrasp.sim.material_set --fpv DIR:SPLIT`).

  python scripts/render_material_fpv.py OUT_DIR --n 400 --seed 5000000 [--texture-split train] [--random]

Scene k (render seed SEED + k) holds the Table 3 object ROWS[k % len(ROWS)], built by
`sim.catalog.paper_instance` as `sim.e2e_trials.trial_targets` builds a trial's target, and
rendered by `sim.render.render_scene` with the trials' scene sampler (default SceneConfig: lighting,
distractors, pose ranges) except the textures: `--texture-split train` (the default), so no test-split
texture (the trials') is ever trained on. The default rows balance the four container materials:
ceramic cup and bowl, plastic cup and bottles, two metal cups, glass cup and wine glass.
`--random` draws each target instead as a random catalogue container of RANDOM_ROWS[k % 12]'s
category and material (`sim.catalog.random_instance`: random size and fill), so the renders are not
only the trials' fifteen shapes (docs/material.md, mat9's candidate: seeds 6000000-6000239).
Render seeds must stay disjoint from the trials' (S * 100000 + i, S 0-9, i < 128): refused if not.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

ROWS = (
    "ceramic cup",
    "ceramic bowl",
    "plastic cup",
    "plastic bottle A",
    "metal cup",
    "metal cup",
    "glass cup",
    "wine glass",
    "ceramic cup",
    "ceramic bowl",
    "plastic cup",
    "plastic bottle B",
    "metal cup",
    "metal cup",
    "glass cup",
    "wine glass",
)

# (category, material) of the --random targets: four container materials, three rows each
RANDOM_ROWS = (
    ("cup", "ceramic"),
    ("bowl", "ceramic"),
    ("cup", "ceramic"),
    ("cup", "plastic"),
    ("bottle", "plastic"),
    ("bowl", "plastic"),
    ("cup", "metal"),
    ("bottle", "metal"),
    ("bowl", "metal"),
    ("cup", "glass"),
    ("bottle", "glass"),
    ("wine glass", "glass"),
)


def is_trial_seed(s: int) -> bool:
    return 0 <= s < 10 * 100_000 and s % 100_000 < 128


def target(k: int, s: int, rows=ROWS, random: bool = False):
    """Scene k's target (render seed s): Table 3's rows[k % len(rows)], or with `random` a random
    catalogue instance of RANDOM_ROWS[k % 12]'s category and material."""
    from visgrasp.sim.catalog import paper_instance, random_instance

    rng = np.random.default_rng([20263, s])
    if random:
        category, material = RANDOM_ROWS[k % len(RANDOM_ROWS)]
        return random_instance(category, rng, material=material)
    return paper_instance(rows[k % len(rows)], rng)


def render(out_dir: str, n: int, seed: int, split: str, rows=ROWS, random: bool = False) -> str:
    from visgrasp.eval.dataset import DatasetWriter, MarkerInfo
    from visgrasp.sim.render import SceneConfig, render_scene, write_scene

    seeds = range(seed, seed + n)
    bad = [s for s in seeds if is_trial_seed(s)]
    if bad:
        raise SystemExit(f"render seeds {bad[0]}... are end-to-end trial seeds: choose others")
    cfg = SceneConfig(texture_split=split)
    writer = DatasetWriter(
        out_dir,
        cfg.camera(),
        MarkerInfo(dictionary=cfg.dictionary, marker_id=cfg.marker_id, side_cm=cfg.marker_side_cm),
        description=(
            f"{'random catalogue' if random else 'Table 3'} container targets, {n} scenes from "
            f"seed {seed}, {split} textures"
        ),
        jpeg_quality=cfg.jpeg_quality,
    )
    for k, s in enumerate(seeds):
        inst = target(k, s, rows, random)
        write_scene(writer, render_scene(s, cfg, target=inst), f"{s:07d}.jpg")
        if (k + 1) % 50 == 0:
            print(f"{k + 1}/{n}", flush=True)
    return str(writer.close())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir")
    ap.add_argument("--n", type=int, required=True)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--texture-split", default="train", choices=("train", "val", "test"))
    ap.add_argument(
        "--random", action="store_true", help="random catalogue containers (RANDOM_ROWS)"
    )
    a = ap.parse_args(argv)
    print(render(a.out_dir, a.n, a.seed, a.texture_split, random=a.random))
    return 0


if __name__ == "__main__":
    sys.exit(main())
