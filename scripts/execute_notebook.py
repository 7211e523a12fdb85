"""Execute docs/quickstart.ipynb in place, so that the saved notebook carries fresh outputs.

Usage: python scripts/execute_notebook.py [NOTEBOOK] (needs the dev extra: nbclient, ipykernel).
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = ROOT / "docs" / "quickstart.ipynb"


def execute(path: Path, out: Path | None = None, timeout_s: int = 300) -> Path:
    """Run every cell of `path` with the notebook's folder as working directory; write to `out`."""
    import os

    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    # the kernel imports this checkout's visgrasp, installed or not
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(ROOT / "src"), env.get("PYTHONPATH", "")) if p
    )
    NotebookClient(
        nb,
        timeout=timeout_s,
        kernel_name="python3",
        record_timing=False,
        resources={"metadata": {"path": str(path.parent)}},
    ).execute(env=env)
    out = out or path
    nbformat.write(nb, out)
    return out


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT
    print(f"executed and saved {execute(target)}")
