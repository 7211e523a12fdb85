"""Floors of the whole package (docs/architecture.md): no module imports a higher floor, a stage
imports only the ground floor and its own folder, nothing imports cli, and no two modules import
each other, not even lazily inside a function. A static check of every import statement in src.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

import visgrasp

SRC = Path(visgrasp.__file__).resolve().parent.parent

GROUND = {
    "errors",
    "vocabulary",
    "records",
    "config",
    "camera",
    "glove",
    "fragility",
    "weights",
    "images",
    "onnx_cache",
}
STAGES = {"detect", "material", "physics", "control"}
COMPOSITION = {"pipeline", "stream"}
TOP = {"cli", "eval", "sim", "viz"}
FLOOR_NAMES = ("ground", "stage", "composition", "top")
# the two modules the ground floor rests on: they import nothing of visgrasp
BASE = {"visgrasp.errors", "visgrasp.vocabulary"}
# optional extras: imported inside the function that needs them (errors.require names the extra)
HEAVY = (
    "torch",
    "torchvision",
    "pybullet",
    "pydensecrf",
    "serial",
    "onnxruntime",
    "matplotlib",
    "ahrs",
)


def room(module: str) -> str:
    """'visgrasp.detect.aruco' -> 'detect'; 'visgrasp.records' -> 'records'; the root -> ''."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def floor(module: str) -> int:
    r = room(module)
    for level, rooms in enumerate((GROUND, STAGES, COMPOSITION, TOP)):
        if r in rooms:
            return level
    raise AssertionError(
        f"{module}: room '{r}' is on no floor; add it to tests/test_floors.py and "
        "docs/architecture.md"
    )


@cache
def modules() -> dict[str, tuple[Path, bool]]:
    """Every module of the package: dotted name -> (file, is a package's __init__)."""
    out = {}
    for path in sorted((SRC / "visgrasp").rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        out[".".join(parts[:-1] if is_pkg else parts)] = (path, is_pkg)
    return out


def _type_checking_only(tree: ast.Module) -> set[int]:
    """ids of the statements under `if TYPE_CHECKING:` (annotations only, never executed)."""
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for sub in node.body:
                skip |= {id(n) for n in ast.walk(sub)}
    return skip


def _owner(name: str) -> str | None:
    """The module of the package that `import name` loads last (a name inside it is dropped)."""
    mods = modules()
    while name not in mods and "." in name:
        name = name.rsplit(".", 1)[0]
    return name if name in mods else None


@cache
def imports(module: str) -> tuple[tuple[str, int], ...]:
    """(imported name, line) of every import in `module`, at module level or inside a function;
    relative imports resolved, `from pkg import sub` counted as importing the submodule."""
    path, is_pkg = modules()[module]
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _type_checking_only(tree)
    here = module.split(".") if is_pkg else module.split(".")[:-1]
    out = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(
                    here[: len(here) - (node.level - 1)] + ([node.module] if node.module else [])
                )
            else:
                base = node.module or ""
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.append((sub if sub in modules() else base, node.lineno))
    return tuple(out)


@cache
def graph() -> dict[str, set[str]]:
    """Module -> the package's modules it imports (itself and its own package's __init__ left out:
    importing a submodule always runs its package first)."""
    g: dict[str, set[str]] = {}
    for m in modules():
        deps = {_owner(name) for name, _ in imports(m) if name.split(".")[0] == "visgrasp"}
        g[m] = {d for d in deps if d is not None and d != m and d != "visgrasp"}
    return g


def cycles() -> list[frozenset[str]]:
    """Strongly connected components of more than one module (Tarjan's algorithm)."""
    g, index, low, stack, on, out = graph(), {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(frozenset(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


# the root is the public face: it re-exports names of every floor
CHECKED = sorted(m for m in modules() if m != "visgrasp")


@pytest.mark.parametrize("module", CHECKED)
def test_no_module_imports_a_higher_floor(module):
    here = floor(module)
    for dep in sorted(graph()[module]):
        assert floor(dep) <= here, (
            f"{module} ({FLOOR_NAMES[here]} floor) imports {dep} ({FLOOR_NAMES[floor(dep)]} floor)"
        )


@pytest.mark.parametrize("module", [m for m in CHECKED if room(m) in STAGES])
def test_a_stage_imports_the_ground_floor_and_its_own_folder_only(module):
    for dep in sorted(graph()[module]):
        assert floor(dep) == 0 or room(dep) == room(module), f"{module} imports {dep}"


def test_nothing_imports_cli():
    users = {
        m for m, deps in graph().items() if room(m) != "cli" and any(room(d) == "cli" for d in deps)
    }
    assert not users, f"{sorted(users)} import visgrasp.cli"


def test_the_base_of_the_ground_floor_imports_nothing_of_visgrasp():
    for m in sorted(BASE):
        assert graph()[m] == set(), f"{m} imports {sorted(graph()[m])}"


@pytest.mark.parametrize("module", CHECKED)
def test_optional_extras_are_imported_inside_functions(module):
    path, _ = modules()[module]
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _type_checking_only(tree)
    for node in tree.body:  # module level only: a function may import them
        if id(node) in skip or not isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        names = (
            [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
        )
        for n in names:
            assert n.split(".")[0] not in HEAVY, (
                f"{module}:{node.lineno} imports {n} at module level"
            )


def test_no_import_circles():
    found = cycles()
    assert not found, "import circles: " + "; ".join(" <-> ".join(sorted(c)) for c in found)


def test_the_checker_sees_imports_and_circles():
    """The rules above can fail: the checker finds a known import, resolves relative ones, and
    finds a circle in a made-up graph."""
    assert "visgrasp.records" in graph()["visgrasp.config"]  # `from .records import ...`
    assert "visgrasp.glove" in graph()["visgrasp.control.controller"]  # `from ..glove import ...`
    assert "visgrasp.weights" in graph()["visgrasp.material.classifier"]  # `from .. import weights`
    assert "visgrasp.pipeline" not in graph()["visgrasp.stream"]  # only under TYPE_CHECKING
    saved = dict(graph())
    try:
        graph()["visgrasp.records"] = saved["visgrasp.records"] | {"visgrasp.config"}
        assert frozenset({"visgrasp.records", "visgrasp.config"}) in cycles()
    finally:
        graph()["visgrasp.records"] = saved["visgrasp.records"]
    with pytest.raises(AssertionError, match="no floor"):
        floor("visgrasp.somewhere")
