"""Shared helper of the benchmark scripts: each script owns one section of docs/benchmarks.md.

A section sits between `<!-- begin:NAME -->` and `<!-- end:NAME -->`; rerunning a script replaces
only its own section, so figures from different scripts never overwrite each other.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import re
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
HEADER = (
    "# visgrasp benchmarks\n\n"
    "Every figure on this page is written by a script under `benchmarks/`; rerun it to refresh its\n"
    "section. Each section names the machine and date it was measured on.\n"
)


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()}"


def stamp() -> str:
    return f"Measured {_dt.datetime.now().strftime('%Y-%m-%d %H:%M')} on {machine()}."


def write_section(name: str, markdown: str, doc: Path = DOC) -> None:
    """Replace (or append) section `name` of docs/benchmarks.md with `markdown`."""
    text = doc.read_text(encoding="utf-8") if doc.exists() else HEADER
    block = f"<!-- begin:{name} -->\n{markdown.rstrip()}\n<!-- end:{name} -->"
    pattern = re.compile(
        rf"<!-- begin:{re.escape(name)} -->.*?<!-- end:{re.escape(name)} -->", re.S
    )
    text = (
        pattern.sub(lambda _m: block, text)
        if pattern.search(text)
        else text.rstrip() + "\n\n" + block + "\n"
    )
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text(text, encoding="utf-8")
