"""Fragility table: the fingertip force at which an object of a (material, category) fails, as a
log-normal with its own spread; read by the force planner and by the mock glove alike.

Ground floor: imports only `errors`. Default values: `visgrasp/data/fragility.toml` (docs/physics.md).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from functools import lru_cache
from importlib.resources import files
from pathlib import Path
from statistics import NormalDist

from .errors import ConfigError, read_toml

_STD_NORMAL = NormalDist()


@dataclass(frozen=True)
class Fragility:
    """Failure force per contact: log-normal with median `median_n` and log-sd `log_sigma`."""

    median_n: float
    log_sigma: float
    mode: str = "crush"  # crush | squeeze-out
    source: str = ""

    def quantile(self, q: float) -> float:
        """Force below which a fraction q of such objects have failed."""
        if not 0.0 < q < 1.0:
            raise ConfigError(f"fragility quantile must be in (0, 1), got {q}")
        return self.median_n * math.exp(self.log_sigma * _STD_NORMAL.inv_cdf(q))

    def p_fail(self, force_n: float) -> float:
        """Probability that an object of this kind fails at `force_n` per contact."""
        if force_n <= 0:
            return 0.0
        if self.log_sigma == 0:
            return 1.0 if force_n >= self.median_n else 0.0
        return _STD_NORMAL.cdf(math.log(force_n / self.median_n) / self.log_sigma)


class FragilityTable:
    """(material, category) -> Fragility, most specific entry first.

    >>> t = default_fragility()
    >>> t.lookup("plastic", "cup").median_n, t.lookup("glass", "spoon").mode
    (3.0, 'squeeze-out')
    """

    def __init__(self, entries: dict[tuple[str, str], Fragility], origin: str = "fragility table"):
        if ("*", "*") not in entries:
            raise ConfigError(f"{origin}: needs a '*/*' default entry")
        self.entries = dict(entries)
        self.origin = origin

    def lookup(self, material: str, category: str) -> Fragility:
        for key in ((material, category), ("*", category), (material, "*"), ("*", "*")):
            if key in self.entries:
                return self.entries[key]
        raise AssertionError("unreachable: '*/*' is required")

    @classmethod
    def from_dict(cls, data: dict, origin: str = "fragility table") -> FragilityTable:
        entries = {}
        for key, val in data.items():
            if key.count("/") != 1 or not isinstance(val, dict):
                raise ConfigError(
                    f"{origin}: entry '{key}' must be a table named 'material/category'"
                )
            mat, cat = key.split("/")
            unknown = set(val) - {"median_n", "log_sigma", "mode", "source"}
            if unknown:
                raise ConfigError(f"{origin}: '{key}': unknown field(s) {sorted(unknown)}")
            try:
                med, sig = float(val["median_n"]), float(val.get("log_sigma", 0.0))
            except KeyError:
                raise ConfigError(f"{origin}: '{key}.median_n' is missing") from None
            except (TypeError, ValueError):
                raise ConfigError(
                    f"{origin}: '{key}': median_n and log_sigma must be numbers"
                ) from None
            if not (med > 0 and math.isfinite(med)):
                raise ConfigError(f"{origin}: '{key}.median_n' must be > 0, got {med}")
            if not (0 <= sig < 3):
                raise ConfigError(f"{origin}: '{key}.log_sigma' must be in [0, 3), got {sig}")
            mode = str(val.get("mode", "crush"))
            if mode not in ("crush", "squeeze-out"):
                raise ConfigError(
                    f"{origin}: '{key}.mode' must be 'crush' or 'squeeze-out', got '{mode}'"
                )
            entries[(mat, cat)] = Fragility(med, sig, mode, str(val.get("source", "")))
        return cls(entries, origin)

    @classmethod
    def load(cls, path: str | Path) -> FragilityTable:
        return cls.from_dict(read_toml(path, "fragility"), origin=str(Path(path)))


@lru_cache(maxsize=1)
def default_fragility() -> FragilityTable:
    text = (files("visgrasp") / "data" / "fragility.toml").read_text(encoding="utf-8")
    return FragilityTable.from_dict(tomllib.loads(text), origin="visgrasp/data/fragility.toml")
