"""The control package: public names, floors (no detect/material/pipeline, pyserial not at import)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import visgrasp.control as control

from helpers import fresh_python


@pytest.mark.parametrize("name", control.__all__)
def test_every_exported_name_resolves(name):
    assert getattr(control, name) is not None


def test_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'Robot'"):
        control.Robot  # noqa: B018


FORBIDDEN = (
    "visgrasp.detect",
    "visgrasp.material",
    "visgrasp.pipeline",
    "visgrasp.physics",
    "cv2",
    "torch",
)
CONTROL = Path(control.__file__).parent


@pytest.mark.parametrize("path", sorted(CONTROL.glob("*.py")), ids=lambda p: p.name)
def test_control_modules_import_no_pixels(path):
    """Static check of every import in control/: the hardware side knows no pixels (floors rule)."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against visgrasp.control
                parts = ["visgrasp", "control"][: max(0, 2 - (node.level - 1))]
                base = ".".join(parts + ([base] if base else []))
            names = [base]
        else:
            continue
        for n in names:
            assert not n.startswith(FORBIDDEN), f"{path.name} imports {n}"


def test_pyserial_is_not_imported_by_importing_control():
    code = (
        "import sys\n"
        "import visgrasp.cli.emulate, visgrasp.control.controller, visgrasp.control.serial_backend\n"
        "import visgrasp.control.emulator, visgrasp.control.mock\n"
        "assert 'serial' not in sys.modules, 'pyserial imported at module level'\n"
    )
    fresh_python(code, timeout_s=60)
