"""Real-photo folders (CLASS/SOURCE_*.jpg): grouping of near-duplicates and a deterministic split.
Pure Python: the split depends only on file names, so every run and every machine agrees on it."""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

from ..errors import DatasetError

SHARED_DATA_ENV = "VISGRASP_SHARED_DATA"
"""Environment variable naming the folder of real photos (default: ``<repo root>/../shared/data``)."""

# Name tokens of the wood-board photos that name a shop or a sub-crop, not the board's species.
_WOOD_NOISE = {"cs", "rockler", "home", "depot", "sub"}


def shared_data_dir() -> Path:
    """``$VISGRASP_SHARED_DATA`` or the checkout's ``../shared/data`` (may not exist)."""
    env = os.environ.get(SHARED_DATA_ENV)
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[3].parent / "shared" / "data"


def source_of(path: str | Path) -> str:
    """The photo's source: the file-name prefix before the first '_' ('' when there is none)."""
    stem = Path(path).stem
    return stem.split("_", 1)[0] if "_" in stem else ""


def group_of(path: str | Path) -> str:
    """Photos that show the same physical object share a group; a split never cuts a group.

    - TrashNet numbers its photos in shooting order and photographs an object several times in a
      row, so consecutive numbers are blocked by tens (``trashnet_glass13`` -> ``trashnet_glass/1``).
    - The wood boards were shot a few seconds apart per board (and re-cropped as ``*_sub``): the
      group is the species (``woodentify_rockler_cherry__2017..`` -> ``woodentify/cherry``).
    - Anything else (FMD, MINC-2500 patches, unknown sources): each file is its own group.
    """
    stem = Path(path).stem
    src = source_of(path)
    if src == "trashnet":
        m = re.fullmatch(r"trashnet_([a-z]+?)(\d+)", stem)
        if m:
            return f"trashnet_{m.group(1)}/{int(m.group(2)) // 10}"
    if src == "woodentify":
        body = stem[len("woodentify_") :].split("__", 1)[0]
        tokens = [t for t in body.split("_") if t and t not in _WOOD_NOISE]
        if tokens:
            return f"woodentify/{tokens[0]}"
    return stem


def _rank(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def grouped_split(
    files: list[Path], val_fraction: float, test_fraction: float
) -> dict[str, list[Path]]:
    """Split one class's files into train/val/test, stratified by source and grouped by object.

    Within each source, groups are ordered by the sha256 of their key and dealt to test until it
    holds ``round(n * test_fraction)`` files, then to val (``round(n * val_fraction)``, at least
    one group when the source has two or more), the rest to train. A source with a single group
    goes to train only.
    """
    out: dict[str, list[Path]] = {"train": [], "val": [], "test": []}
    by_source: dict[str, dict[str, list[Path]]] = {}
    for f in files:
        by_source.setdefault(source_of(f), {}).setdefault(group_of(f), []).append(f)
    for src in sorted(by_source):
        groups = by_source[src]
        n = sum(len(v) for v in groups.values())
        order = sorted(groups, key=_rank)
        want_test = int(round(n * test_fraction))
        want_val = (
            max(1, int(round(n * val_fraction))) if len(order) > 1 and val_fraction > 0 else 0
        )
        got_test = got_val = 0
        for g in order:
            members = sorted(groups[g])
            left = len(order) - order.index(g)
            if got_test < want_test and left > 1:
                out["test"] += members
                got_test += len(members)
            elif got_val < want_val and left > 1:
                out["val"] += members
                got_val += len(members)
            else:
                out["train"] += members
    return out


def check_folder(root: str | Path) -> Path:
    """``root`` as a Path, or DatasetError naming it when it is missing or not a folder."""
    p = Path(root)
    if not p.exists():
        raise DatasetError(f"training data folder not found: {p}")
    if not p.is_dir():
        raise DatasetError(f"training data path is not a folder: {p}")
    return p
