"""Load a model file of any supported format into an :class:`ExplicitPOMDP`."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

from .errors import ModelError
from .explicit import ExplicitPOMDP, gc_paused

PRISM_SUFFIXES = (".prism", ".nm", ".pm", ".pomdp.prism")
CASSANDRA_SUFFIXES = (".pomdp", ".pomdp.gz")
DRN_SUFFIXES = (".drn", ".drn.gz")


def parse_constants(text: str | None) -> dict[str, str]:
    """Split ``N=4,sl=1/10`` into ``{"N": "4", "sl": "1/10"}`` (values typed later)."""
    out: dict[str, str] = {}
    if not text:
        return out
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        name, eq, value = item.partition("=")
        name, value = name.strip(), value.strip()
        if not eq or not name or not value:
            raise ModelError(f"bad constant override {item!r}: expected NAME=VALUE", "-c")
        if name in out:
            raise ModelError(f"constant {name} given twice in -c", "-c")
        out[name] = value
    return out


def load_model(path: str | Path, constants: dict[str, str] | str | None = None,
               **options) -> ExplicitPOMDP:
    """Parse and build the model at ``path`` exactly: PRISM language, Cassandra, or Storm's
    DRN (by suffix ``.drn``, or by content — a first line ``@type:`` — for other names
    that are not PRISM or Cassandra suffixes, e.g. PAYNT's ``sketch.templ``).
    ``progress=callable`` hears the PRISM builder's progress (``semantics.build_file``)."""
    if isinstance(constants, str) or constants is None:
        constants = parse_constants(constants)
    with gc_paused(freeze=True):  # the model lives as long as the run: never scan it
        return _load(path, constants, options)


def _load(path: str | Path, constants: dict, options: dict) -> ExplicitPOMDP:
    progress = options.pop("progress", None)  # the PRISM builder's (the others take ~1 s)
    p = Path(path)
    if not p.exists():
        raise ModelError("no such file", str(path))
    name = p.name.lower()
    if name.endswith(CASSANDRA_SUFFIXES):
        from .cassandra import load_cassandra

        return load_cassandra(p, constants=constants, **options)
    if is_drn(p):
        from .drn import load_drn

        return load_drn(p, constants)
    from .semantics import build_file

    return build_file(p, constants, progress=progress, **options)


def is_drn(path: str | Path) -> bool:
    """A Storm DRN file: suffix ``.drn``, or (any name but a PRISM or Cassandra suffix) a
    first line ``@type:``."""
    p = Path(path)
    name = p.name.lower()
    if name.endswith(DRN_SUFFIXES):
        return True
    if name.endswith(PRISM_SUFFIXES + CASSANDRA_SUFFIXES):
        return False
    from .drn import looks_like_drn

    try:
        with open(p, "rb") as f:
            head = f.read(4096)
    except OSError:
        return False
    return looks_like_drn(head.decode("utf-8", "replace"))


def as_fraction(text: str) -> Fraction:
    """Read a decimal or ``p/q`` literal exactly."""
    try:
        return Fraction(text)
    except (ValueError, ZeroDivisionError) as e:
        raise ModelError(f"not a number: {text!r}") from e
