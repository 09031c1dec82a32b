"""Rewrite one section of ``benchmarks/RESULTS.md`` in place (atomically), leaving the others alone.

Each benchmark owns a section between ``<!-- BEGIN name -->`` and ``<!-- END name -->``;
``update_section("read_throughput", markdown)`` replaces that section's body (appending the
section when it does not exist yet). Every body is stamped with the date and the machine.
"""

from __future__ import annotations

import datetime
import os
import platform
import re
from pathlib import Path

from vico.datasets.fileio import atomic_write_text

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"
_HEADER = "# vico benchmark results\n\nWritten by the scripts in `benchmarks/` (`make bench` runs them all).\n"


def machine() -> str:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, load {load:.2f}"


def update_section(name: str, body: str, *, path: Path = RESULTS) -> None:
    """Replace (or append) the section ``name`` with ``body``, stamped with date and machine."""
    stamp = f"_{datetime.date.today().isoformat()}, {machine()}_\n\n"
    block = f"<!-- BEGIN {name} -->\n{stamp}{body.rstrip()}\n<!-- END {name} -->"
    text = path.read_text(encoding="utf-8") if path.exists() else _HEADER
    pattern = re.compile(
        rf"<!-- BEGIN {re.escape(name)} -->.*?<!-- END {re.escape(name)} -->", re.DOTALL
    )
    if pattern.search(text):
        text = pattern.sub(lambda _: block, text)
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    atomic_write_text(path, text)


def section_rows(name: str, *, path: Path = RESULTS) -> dict[str, str]:
    """The table rows of section ``name`` keyed by their first cell (``{}`` when absent): a
    benchmark run on a subset keeps the rows it did not measure from the last full run."""
    text = path.read_text(encoding="utf-8") if path.exists() else ""
    found = re.search(
        rf"<!-- BEGIN {re.escape(name)} -->(.*?)<!-- END {re.escape(name)} -->", text, re.DOTALL
    )
    rows: dict[str, str] = {}
    for line in (found.group(1) if found else "").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and len(cells) > 1 and not set(cells[0]) <= set("-: "):
            rows.setdefault(cells[0], line)
    return rows


def section_body(name: str, *, path: Path = RESULTS) -> str:
    """The body of section ``name`` without its date stamp (``""`` when absent)."""
    text = path.read_text(encoding="utf-8") if path.exists() else ""
    found = re.search(
        rf"<!-- BEGIN {re.escape(name)} -->\n(?:_[^\n]*_\n\n)?(.*?)<!-- END {re.escape(name)} -->",
        text,
        re.DOTALL,
    )
    return found.group(1).rstrip() if found else ""
