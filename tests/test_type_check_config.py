"""The type check's own configuration: what pyproject.toml's mypy section silences is real.

A module on the `ignore_errors` override list that no longer exists (renamed, split) silences
nothing and hides that the list is stale; the list is meant to shrink, so each entry must be live.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"


def silenced_modules(pyproject: dict) -> list[str]:
    """The module names of every mypy override that sets ``ignore_errors = true``."""
    out: list[str] = []
    for override in pyproject.get("tool", {}).get("mypy", {}).get("overrides", []):
        if override.get("ignore_errors"):
            mods = override.get("module", [])
            out.extend([mods] if isinstance(mods, str) else mods)
    return out


def module_exists(name: str) -> bool:
    """Whether ``visgrasp.a.b`` is a module or package under src/."""
    base = SRC.joinpath(*name.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def test_helpers_see_a_stale_entry():
    overrides = [
        {"module": ["visgrasp.pipeline", "visgrasp.detect.retired_module"], "ignore_errors": True},
        {"module": "visgrasp.viz", "ignore_errors": True},
        {"module": "visgrasp.records", "disallow_untyped_defs": True},
    ]
    cfg = {"tool": {"mypy": {"overrides": overrides}}}
    assert silenced_modules(cfg) == [
        "visgrasp.pipeline",
        "visgrasp.detect.retired_module",
        "visgrasp.viz",
    ]
    assert [m for m in silenced_modules(cfg) if not module_exists(m)] == [
        "visgrasp.detect.retired_module"
    ]


def test_every_silenced_module_exists():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    stale = [m for m in silenced_modules(cfg) if not module_exists(m)]
    assert not stale, f"mypy overrides name modules that do not exist: {stale}"
