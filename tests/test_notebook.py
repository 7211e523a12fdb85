"""docs/quickstart.ipynb executes without error, and the saved copy carries its outputs (pictures
embedded, small enough to read on a repository page)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOK = ROOT / "docs" / "quickstart.ipynb"
MAX_BYTES = 2_000_000


def _saved():
    nbformat = pytest.importorskip("nbformat")
    return nbformat.read(NOTEBOOK, as_version=4)


def test_saved_notebook_has_outputs_and_is_small():
    nb = _saved()
    assert NOTEBOOK.stat().st_size < MAX_BYTES
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.execution_count for c in code), "the notebook should be saved executed"
    assert all(c.outputs for c in code), "every code cell should be saved with its output"
    assert not [o for c in code for o in c.outputs if o.output_type == "error"], (
        "saved with an error output"
    )
    images = [
        o for c in code for o in c.outputs if any(k.startswith("image/") for k in o.get("data", {}))
    ]
    assert len(images) >= 12, f"expected a picture per stage and the plots, found {len(images)}"
    text = "".join(o.get("text", "") for c in code for o in c.outputs)
    assert str(ROOT) not in text and "/tmp" not in text, (
        "outputs must not name this machine's folders"
    )


@pytest.mark.slow
def test_notebook_executes(tmp_path):
    pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    spec = importlib.util.spec_from_file_location(
        "execute_notebook", ROOT / "scripts" / "execute_notebook.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    saved = NOTEBOOK.read_bytes()
    out = mod.execute(NOTEBOOK, tmp_path / "run.ipynb", timeout_s=240)  # a failing cell raises
    import nbformat

    ran = nbformat.read(out, as_version=4)
    code = [c for c in ran.cells if c.cell_type == "code"]
    assert code and all(c.execution_count for c in code)
    assert not [o for c in code for o in c.outputs if o.output_type == "error"]
    assert NOTEBOOK.read_bytes() == saved, "the test must not rewrite the saved notebook"
