"""Replace one script's section of ``benchmarks/RESULTS.md`` (shared by the bench scripts).

Each script owns the text between its ``<!-- name:begin -->`` and ``<!-- name:end -->``
markers; other sections are left alone. The file is replaced atomically.
"""

from __future__ import annotations

from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"
HEAD = "# Benchmark results\n\nEach section is written by its script in `benchmarks/`.\n"


def write_section(begin: str, end: str, block: str, path: Path = RESULTS) -> None:
    """Replace the text from ``begin`` to ``end`` (markers included) by ``block``, which
    carries the markers itself; append ``block`` when the markers are missing."""
    old = path.read_text() if path.exists() else HEAD
    a = old.find(begin)
    b = old.find(end, a) if a >= 0 else -1
    if a >= 0 and b >= 0:
        new = old[:a] + block + old[b + len(end):]
    else:
        new = old.rstrip("\n") + "\n\n" + block + "\n"
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(new)
    tmp.replace(path)
