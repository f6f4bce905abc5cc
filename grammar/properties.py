"""Properties: ``Rmin=? [F φ]``, ``R{"r"}min=? [F φ]``, ``Pmax>=1 [F φ]``, ``Pmax>=1 [!ψ U φ]``.

A :class:`Property` names what :func:`grammar.explicit.make_problem` needs: the kind
(``"rmin"``: optimal expected cost of reaching φ almost surely; ``"pmax1"``: is φ
reachable almost surely), the reward structure, the target formula φ and the formula of
states to avoid (ψ in ``!ψ U φ``; for a general ``ψ U φ`` it is ``!ψ``).

``target`` and ``avoid`` are AST expressions of the model language, or already resolved
``frozenset``s of state indices (used by importers and tests).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

DEFAULT_PROPERTY = 'Rmin=? [F "goal"]'


@dataclass(frozen=True)
class Property:
    """One query; ``text`` is how the user wrote it (for messages and certificates)."""

    kind: str  # "rmin" | "pmax1"
    target: object  # Expr | frozenset[int]
    avoid: object = None  # Expr | frozenset[int] | None
    reward: str | None = None
    query: bool = True  # "=?" (True) or ">=1" (False)
    text: str = ""
    # Where the user wrote it, for messages about its formulas once a model resolves them
    # (unknown label, not boolean): file (or "--prop"), line, the line as written, and the
    # column offset of the parsed text within that line.
    source: str = field(default="--prop", compare=False)
    line: int = field(default=1, compare=False)
    display: str = field(default="", compare=False)
    indent: int = field(default=0, compare=False)

    def relocate(self, e):
        """Return the ModelError ``e`` raised on this property's formulas (positions in
        ``text`` as parsed) placed where the user wrote the property."""
        from .parser import caret_context

        if e.line is None:
            return e
        e.path, e.line = self.source, self.line
        e.column = (e.column or 1) + self.indent
        e.context = caret_context(self.display, 1, e.column) or None
        return e


def states_satisfying(model, expr) -> frozenset[int]:
    """Return the states of ``model`` where the state formula ``expr`` holds."""
    if isinstance(expr, frozenset):
        return expr
    from .expressions import states_where  # the language's evaluator

    return states_where(model, expr)


SUPPORTED_FORMS = ('Rmin=? [F φ], R{"name"}min=? [F φ], Pmax>=1 [F φ], Pmax=? [F φ], '
                   'Pmax>=1 [ψ U φ], Pmax=? [ψ U φ]')


def parse_property(text: str, source: str = "--prop") -> Property:
    """Parse one property and check that surecost answers it.

    ``R{"r"}min=? [F φ]`` is the optimal expected cost of reaching φ almost surely
    (DESIGN §1; ∞ when no strategy reaches φ with probability 1). ``Pmax>=1 [F φ]`` asks
    whether φ is reached almost surely; ``Pmax=? [F φ]`` is answered as 1 or "not 1".
    For ``ψ U φ`` the states to avoid are those of ``!ψ``.
    """
    from . import ast
    from .errors import ModelError
    from .parser import parse_property_ast, with_context

    p = parse_property_ast(text, source)

    def unsupported(why: str) -> ModelError:
        e = ModelError(f"unsupported property ({why}); surecost answers {SUPPORTED_FORMS}",
                       source, p.line or 1, p.column or 1, label="unsupported-property")
        return with_context(e, text)

    if p.path == "multi":
        return _raise(unsupported(f"{p.operator}(...) queries are not supported"))
    if p.path not in ("F", "U"):
        names = {"G": "G (always)", "X": "X (next)", "C": "C (cumulative)",
                 "I": "I=k (instantaneous)", "S": "S (steady state)"}
        return _raise(unsupported(f"the path operator {names.get(p.path, p.path)}"))
    if p.time_bounded:
        return _raise(unsupported("a time-bounded path formula"))
    if p.operator == "R":
        if p.minmax != "min":
            return _raise(unsupported("Rmax: maximal expected reward" if p.minmax == "max" else
                                      "R without min: write Rmin=?"))
        if p.bound is not None:
            return _raise(unsupported("a bound on the expected reward: write Rmin=? [F ...]"))
        if p.path != "F":
            return _raise(unsupported("R[... U ...]: an expected reward needs F"))
        kind, query = "rmin", True
    else:
        if p.minmax != "max":
            return _raise(unsupported("Pmin: minimal probability" if p.minmax == "min" else
                                      "P without max: write Pmax"))
        if p.bound is not None and p.bound not in ((">=", "1"), (">=", "1.0")):
            op, val = p.bound
            return _raise(unsupported(f"the probability bound {op}{val}: only Pmax>=1 "
                                      "(almost-sure reachability) or Pmax=?"))
        kind, query = "pmax1", p.bound is None
    avoid = None
    if p.path == "U":
        left = p.left
        if isinstance(left, ast.BoolLit) and left.value:
            avoid = None
        elif isinstance(left, ast.Unary) and left.op == "!":
            avoid = left.arg
        else:
            avoid = ast.Unary("!", left, line=getattr(left, "line", 0),
                              column=getattr(left, "column", 0))
    return Property(kind=kind, target=p.right, avoid=avoid,
                    reward=p.reward if kind == "rmin" else None, query=query,
                    text=text.strip().rstrip(";").rstrip(), source=source,
                    display=text.split("\n", 1)[0])


def _raise(e):
    raise e


def parse_properties_file(path) -> list[Property]:
    """Parse a properties file: one property per line; ``//`` comments (and lines starting
    with ``#``), blank lines and ``const`` declarations (PRISM ``.props`` style) are
    skipped; a trailing ``;`` is allowed.
    """
    from .errors import ModelError
    from .parser import caret_context, read_text_file

    text = read_text_file(path)
    out = []
    for n, raw in enumerate(text.split("\n"), start=1):
        line = raw.split("//", 1)[0].strip()
        if not line or line.startswith("const ") or line.startswith("#"):
            continue
        indent = len(raw) - len(raw.lstrip())
        try:
            prop = parse_property(line, str(path))
            out.append(replace(prop, line=n, display=raw, indent=indent))
        except ModelError as e:
            col = e.column or 1
            e.line, e.column = n, col + indent
            e.context = caret_context(text, n, e.column) or None
            raise
    if not out:
        raise ModelError("the properties file contains no property", str(path))
    return out
