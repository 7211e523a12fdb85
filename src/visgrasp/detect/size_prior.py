"""A per-category prior over an object's own size, for the world fit's depth posterior.

A silhouette fixes the object only up to a scale about the camera (docs/decisions.md, "Size in the
world"): at the fit's depth d0 it is w0 x h0, at depth d it is (w0 x h0) * d / d0. Objects of a
category have typical sizes, so each depth also has a prior density through the size it implies:
a log-normal on the width and (optionally) on the height, per category
(`visgrasp/data/size_prior.toml`, a source per row). Categories without a row get no prior.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from functools import lru_cache
from importlib.resources import files
from pathlib import Path

import numpy as np

from ..errors import ConfigError, read_toml

_FIELDS = {"width_cm", "width_log_sigma", "height_cm", "height_log_sigma", "source"}
# the spread below which a row is refused: a prior that tight would swamp the image's cues
MIN_LOG_SIGMA = 0.05


@dataclass(frozen=True)
class SizePrior:
    """Log-normal priors on the world fit's ``width_cm`` and, if given, its ``height_cm``
    (medians in cm, spreads as the sigma of the natural log)."""

    width_cm: float
    width_log_sigma: float
    height_cm: float | None = None
    height_log_sigma: float | None = None
    source: str = ""

    def log_density(self, scale, width_cm: float, height_cm: float) -> np.ndarray:
        """The prior's log density (up to a constant) of the sizes ``scale`` * (w, h), for the
        fit's w x h at its own depth and an array of scales (d / d0)."""
        s = np.log(np.asarray(scale, float))
        z = (s + math.log(width_cm / self.width_cm)) / self.width_log_sigma
        out = -0.5 * z * z
        if self.height_cm is not None and self.height_log_sigma is not None and height_cm > 0:
            z = (s + math.log(height_cm / self.height_cm)) / self.height_log_sigma
            out = out - 0.5 * z * z
        return out


class SizePriorTable:
    """The rows of a size-prior file, by COCO category."""

    def __init__(self, entries: dict[str, SizePrior], origin: str = "size prior table"):
        self.entries = dict(entries)
        self.origin = origin

    def get(self, category: str) -> SizePrior | None:
        """The category's prior, or None (no row: no prior)."""
        return self.entries.get(category)

    @classmethod
    def from_dict(cls, data: dict, origin: str = "size prior table") -> SizePriorTable:
        entries = {}
        for key, val in data.items():
            if not isinstance(val, dict):
                raise ConfigError(f"{origin}: row '{key}' must be a table ([\"{key}\"])")
            unknown = set(val) - _FIELDS
            if unknown:
                raise ConfigError(f"{origin}: row '{key}': unknown field(s) {sorted(unknown)}")
            if "width_cm" not in val or "width_log_sigma" not in val:
                raise ConfigError(f"{origin}: row '{key}' needs width_cm and width_log_sigma")
            if ("height_cm" in val) != ("height_log_sigma" in val):
                raise ConfigError(
                    f"{origin}: row '{key}': height_cm and height_log_sigma go together"
                )
            nums = {}
            for f in ("width_cm", "width_log_sigma", "height_cm", "height_log_sigma"):
                if f not in val:
                    continue
                v = val[f]
                if isinstance(v, bool) or not isinstance(v, int | float):
                    raise ConfigError(f"{origin}: row '{key}': {f} must be a number, got {v!r}")
                v = float(v)
                if not math.isfinite(v) or v <= 0:
                    raise ConfigError(f"{origin}: row '{key}': {f} must be > 0, got {v}")
                if f.endswith("log_sigma") and not MIN_LOG_SIGMA <= v < 3:
                    raise ConfigError(
                        f"{origin}: row '{key}': {f} must be in [{MIN_LOG_SIGMA}, 3), got {v}"
                    )
                nums[f] = v
            entries[str(key)] = SizePrior(
                nums["width_cm"],
                nums["width_log_sigma"],
                nums.get("height_cm"),
                nums.get("height_log_sigma"),
                str(val.get("source", "")),
            )
        return cls(entries, origin)

    @classmethod
    def load(cls, path: str | Path) -> SizePriorTable:
        return cls.from_dict(read_toml(path, "size prior"), origin=str(Path(path)))


@lru_cache(maxsize=8)
def load_size_priors(path: str | None = None) -> SizePriorTable:
    """The size priors in ``path`` (None: the packaged `visgrasp/data/size_prior.toml`)."""
    if path is not None:
        return SizePriorTable.load(path)
    text = (files("visgrasp") / "data" / "size_prior.toml").read_text(encoding="utf-8")
    return SizePriorTable.from_dict(tomllib.loads(text), origin="visgrasp/data/size_prior.toml")
