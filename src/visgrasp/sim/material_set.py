"""Generator of the close-view material set: ImageFolder of texture patches and object crops.
Splits follow sim.textures.texture_split; run `python -m visgrasp.sim.material_set OUT_DIR`."""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError, DatasetError
from ..material.crop import object_crop_box
from ..records import MaskRLE
from .textures import MATERIAL_CLASSES, render_texture, split_seeds, texture_family


@dataclass
class MaterialSetRecipe:
    """How many texture seeds per class and split, and what each seed yields."""

    train_seeds: int = 200
    val_seeds: int = 40
    test_seeds: int = 60
    size: int = 256  # side of every output image, px
    patches_per_seed: int = 1  # full-frame close-ups of the texture
    objects_per_seed: int = 1  # the texture on a shaded object silhouette over a background
    seed: int = 0  # drives layout, background and photometric choices (not the textures)
    fpv: list[str] = field(
        default_factory=list
    )  # "DIR:SPLIT": crops of an FPV set's objects go to SPLIT
    min_visible: float = 0.3  # FPV objects less visible than this (occluded, cut) are skipped


def _smooth_field(rng: np.random.Generator, size: int, cells: int, channels: int = 3) -> np.ndarray:
    import cv2

    small = rng.random((cells, cells, channels)).astype(np.float32)
    return cv2.resize(small, (size, size), interpolation=cv2.INTER_CUBIC)


def _background(rng: np.random.Generator, size: int) -> np.ndarray:
    """A table / wall / cloth-like background in RGB float [0, 1], never a material texture."""
    base = rng.uniform(0.15, 0.9, 3) * rng.uniform(0.6, 1.0)
    if rng.random() < 0.5:  # near-grey surfaces are common
        base = np.full(3, base.mean()) + rng.normal(0, 0.04, 3)
    cells = int(rng.integers(2, 6))
    grey = _smooth_field(rng, size, cells, 1)[:, :, None]
    tint = _smooth_field(rng, size, cells) - 0.5
    img = base[None, None, :] * (0.8 + 0.4 * grey + 0.08 * tint)
    img *= np.linspace(rng.uniform(0.7, 1.0), rng.uniform(0.9, 1.15), size)[None, :, None]
    return np.clip(img + rng.normal(0, 0.015, img.shape), 0, 1).astype(np.float32)


def _silhouette(rng: np.random.Generator, size: int) -> tuple[np.ndarray, float]:
    """A soft object mask covering the image centre: cup/bottle body, ball/bowl or a spoon/handle."""
    import cv2

    m = np.zeros((size, size), np.float32)
    c = size / 2 + rng.normal(0, size * 0.04, 2)
    kind = rng.choice(["body", "round", "handle"], p=[0.45, 0.35, 0.2])
    angle = rng.uniform(-25, 25)
    if kind == "body":
        w, h = rng.uniform(0.45, 0.85) * size, rng.uniform(0.7, 1.3) * size
    elif kind == "round":
        w = h = rng.uniform(0.55, 0.95) * size
    else:
        w, h = rng.uniform(0.8, 1.4) * size, rng.uniform(0.25, 0.45) * size
        angle = rng.uniform(-60, 60)
    if kind == "round":
        cv2.ellipse(
            m, (int(c[0]), int(c[1])), (int(w / 2), int(h / 2)), angle, 0, 360, 1.0, -1, cv2.LINE_AA
        )
    else:
        box = cv2.boxPoints(((float(c[0]), float(c[1])), (float(w), float(h)), float(angle)))
        cv2.fillConvexPoly(m, box.astype(np.int32), 1.0, cv2.LINE_AA)
    k = int(rng.choice([3, 5, 7]))
    return cv2.GaussianBlur(m, (k, k), 0), angle


def _texture_view(material: str, tseed: int, rng: np.random.Generator, size: int) -> np.ndarray:
    """The texture at a random zoom (1x-1.6x), RGB float [0, 1]."""
    import cv2

    big = int(size * rng.uniform(1.0, 1.6))
    tex = render_texture(material, int(tseed), (big, big)).astype(np.float32) / 255.0
    x0, y0 = (int(rng.integers(0, big - size + 1)) for _ in range(2))
    out: np.ndarray = tex[y0 : y0 + size, x0 : x0 + size]
    if rng.random() < 0.5:
        out = cv2.resize(tex, (size, size), interpolation=cv2.INTER_AREA)
    return out


def patch_image(material: str, tseed: int, rng: np.random.Generator, size: int) -> np.ndarray:
    """A full-frame close-up of a texture under a random light gradient (RGB uint8)."""
    img = _texture_view(material, tseed, rng, size)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    a = rng.uniform(0, 2 * math.pi)
    light = 1 + rng.uniform(0, 0.25) * ((xx - 0.5) * math.cos(a) + (yy - 0.5) * math.sin(a))
    img = img * light[:, :, None] * rng.uniform(0.8, 1.15)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def object_image(material: str, tseed: int, rng: np.random.Generator, size: int) -> np.ndarray:
    """The texture on a cylinder-shaded object silhouette over a plain background (RGB uint8).

    Glass is see-through: the background shows through it (alpha 0.35-0.7).
    """
    mask, angle = _silhouette(rng, size)
    tex = _texture_view(material, tseed, rng, size)
    bg = _background(rng, size)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    t = math.radians(angle)
    u = ((xx - size / 2) * math.cos(t) + (yy - size / 2) * math.sin(t)) / (size / 2)
    shade = 0.7 + 0.35 * np.cos(np.clip(u, -1.2, 1.2) * rng.uniform(0.6, 1.2))
    obj = tex * shade[:, :, None]
    alpha = mask * (rng.uniform(0.35, 0.7) if material == "glass" else 1.0)
    # a soft shadow on the background beside the object
    import cv2

    sh = cv2.GaussianBlur(np.roll(mask, (int(size * 0.04), int(size * 0.05)), (0, 1)), (31, 31), 0)
    bg = bg * (1 - 0.35 * sh[:, :, None])
    img = alpha[:, :, None] * obj + (1 - alpha[:, :, None]) * bg
    if material == "glass":  # refraction-ish: the background seen through is blurred and shifted
        img = img + 0.1 * mask[:, :, None] * np.roll(cv2.GaussianBlur(bg, (9, 9), 0), 6, 1)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def fpv_crops(
    fpv_dir: str | Path, size: int, min_visible: float = 0.0
) -> list[tuple[str, np.ndarray]]:
    """(material, RGB crop) for every annotated object of an FPV dataset folder, cut as at run time."""
    import cv2

    root = Path(fpv_dir)
    ann_path = root / "annotations.json"
    if not ann_path.is_file():
        raise DatasetError(f"no annotations.json in FPV folder {root}")
    ann = json.loads(ann_path.read_text(encoding="utf-8"))
    out = []
    for im in ann.get("images", []):
        path = root / im.get("file_name", im.get("file", ""))
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise DatasetError(f"{ann_path}: cannot read image {path}")
        for obj in im.get("objects", []):
            mat, bbox = obj.get("material"), obj.get("bbox_xyxy")
            if mat not in MATERIAL_CLASSES or not bbox:
                continue
            if (obj.get("visible_fraction") or 1.0) < min_visible:
                continue
            rle = obj.get("mask_rle")
            mask = MaskRLE.model_validate(rle).decode() if rle else None
            x0, y0, x1, y1 = object_crop_box(img.shape[:2], bbox, mask)
            c = cv2.resize(img[y0:y1, x0:x1], (size, size), interpolation=cv2.INTER_AREA)
            out.append((mat, cv2.cvtColor(c, cv2.COLOR_BGR2RGB)))
    return out


def generate(
    out_dir: str | Path,
    recipe: MaterialSetRecipe | None = None,
    classes: tuple[str, ...] = MATERIAL_CLASSES,
) -> dict:
    """Write OUT/{train,val,test}/CLASS/*.png and OUT/recipe.json; returns counts per split/class."""
    import cv2

    r = recipe or MaterialSetRecipe()
    if r.size < 32:
        raise ConfigError(f"material set image size must be >= 32 px, got {r.size}")
    out = Path(out_dir)
    counts: dict[str, dict[str, int]] = {}
    families: dict[str, dict[str, list[str]]] = {}
    for split, n in (("train", r.train_seeds), ("val", r.val_seeds), ("test", r.test_seeds)):
        counts[split] = {}
        families[split] = {}
        for ci, m in enumerate(classes):
            d = out / split / m
            d.mkdir(parents=True, exist_ok=True)
            k = 0
            fams = set()
            for tseed in split_seeds(split, n):
                rng = np.random.default_rng([r.seed, ci, tseed])
                fams.add(texture_family(m, tseed))
                for j in range(r.patches_per_seed):
                    img = patch_image(m, tseed, rng, r.size)
                    cv2.imwrite(
                        str(d / f"{m}_t{tseed:05d}_patch{j}.png"),
                        cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                    )
                    k += 1
                for j in range(r.objects_per_seed):
                    img = object_image(m, tseed, rng, r.size)
                    cv2.imwrite(
                        str(d / f"{m}_t{tseed:05d}_object{j}.png"),
                        cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                    )
                    k += 1
            counts[split][m] = k
            families[split][m] = sorted(fams)
    for entry in r.fpv:
        fdir, _, split = str(entry).rpartition(":")
        if split not in ("train", "val", "test") or not fdir:
            raise ConfigError(f"FPV entry must be 'DIR:train|val|test', got '{entry}'")
        tag = Path(fdir).name
        for i, (m, img) in enumerate(fpv_crops(fdir, r.size, r.min_visible)):
            if m in classes:
                d = out / split / m
                d.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(
                    str(d / f"{m}_fpv-{tag}-{i:05d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
                )
                counts[split][m] = counts[split].get(m, 0) + 1
    (out / "recipe.json").write_text(
        json.dumps(
            {"recipe": asdict(r), "classes": list(classes), "counts": counts, "families": families},
            indent=2,
        )
    )
    return counts


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m visgrasp.sim.material_set", description=__doc__.splitlines()[0]
    )
    p.add_argument("out_dir")
    d = MaterialSetRecipe()
    for f in (
        "train_seeds",
        "val_seeds",
        "test_seeds",
        "size",
        "patches_per_seed",
        "objects_per_seed",
        "seed",
    ):
        p.add_argument("--" + f.replace("_", "-"), type=int, default=getattr(d, f))
    p.add_argument(
        "--fpv",
        action="append",
        default=[],
        metavar="DIR:SPLIT",
        help="add crops of an FPV set's annotated objects to SPLIT (repeatable)",
    )
    p.add_argument("--min-visible", type=float, default=d.min_visible)
    a = p.parse_args(argv)
    recipe = MaterialSetRecipe(**{k: getattr(a, k) for k in asdict(d)})
    counts = generate(a.out_dir, recipe)
    print(json.dumps(counts))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
