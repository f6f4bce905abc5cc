"""Parse PRISM model and property text into the frozen AST of :mod:`grammar.ast`.

Two separate, testable steps (STYLE.md 7): :func:`parse_tree` (text -> lark tree, the
grammar files ``prism.lark``/``props.lark`` loaded once, lazily) and :func:`to_model`
(tree -> AST). :func:`parse_model` composes them behind the one error boundary
(STYLE.md 6): lark's ``UnexpectedInput`` becomes a :class:`ModelError` with path, line,
column and a caret line; common mistakes get a label and a plain message (missing
``;``, missing ``endmodule``, ``=`` instead of ``'=`` in an update, a stray character);
``VisitError`` is unwrapped to the ``ModelError`` raised inside the transformer.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from lark import Lark, Token, Transformer, Tree, v_args
from lark.exceptions import UnexpectedCharacters, UnexpectedEOF, UnexpectedInput, UnexpectedToken, VisitError

from . import ast
from .errors import ModelError


def caret_context(text: str, line: int, column: int) -> str:
    """Return line ``line`` of ``text`` and a caret under ``column``.

    Lines are counted at ``\n`` only, as lark counts them (``str.splitlines`` would also
    split at ``\r``, form feeds and other separators and so point at the wrong line).
    """
    lines = text.split("\n")
    if not 1 <= line <= len(lines):
        return ""
    src = lines[line - 1].rstrip("\r").expandtabs(1)
    src = "".join(ch if ch.isprintable() or ch == " " else " " for ch in src)
    return f"  {src}\n  {' ' * max(column - 1, 0)}^"


@lru_cache(maxsize=None)
def grammar(name: str = "prism") -> Lark:
    """Return the LALR parser of ``grammar/<name>.lark`` (built once per process).

    The LALR analysis (~0.1 s per grammar, most of a short ``surecost check``) is cached
    on disk by lark itself (``cache=`` file, keyed by the SHA-256 of the grammar text,
    the options, lark's and Python's versions; a stale or unreadable file is rebuilt), in
    :func:`cache_dir`. Without a usable cache folder the grammar is analysed every time.
    """
    opts = dict(rel_to=__file__, parser="lalr", propagate_positions=True)
    where = cache_dir()
    if where is not None:
        opts.update(cache=str(where / f"grammar-{name}.lark-cache"), cache_grammar=True)
    return _start_positions_only(Lark.open(f"{name}.lark", **opts))


class _StartPositions:
    """lark's ``propagate_positions`` wrapper, start only (line, column, start_pos).

    The AST keeps only where a construct starts (:func:`_p`); lark's own wrapper also
    computes the end of every node, about a third of the parse time. The start follows
    lark's rule exactly: a node starts at the start of its first child's *container* (the
    text of a rule inlined into it, e.g. ``(`` of ``"(" expr ")"``).
    tests/test_front_speed.py compares every node's start with lark's on all models.
    """

    __slots__ = ("node_builder",)

    def __init__(self, node_builder):
        self.node_builder = node_builder

    def __call__(self, children):
        res = self.node_builder(children)
        if len(children) == 1 and children[0] is res:
            return res  # a `?rule` passing its only child on: lark's rule changes nothing
        if isinstance(res, Tree):
            for c in children:
                if isinstance(c, Tree):
                    m = c.meta
                    if m.empty:
                        continue
                    line = getattr(m, "container_line", m.line)
                    col = getattr(m, "container_column", m.column)
                    pos = getattr(m, "container_start_pos", m.start_pos)
                elif isinstance(c, Token):
                    line, col, pos = c.line, c.column, c.start_pos
                else:
                    continue
                m = res.meta
                if not hasattr(m, "line"):  # a fresh node (an inlined one keeps its own)
                    m.line, m.column, m.start_pos, m.empty = line, col, pos, False
                m.container_line, m.container_column, m.container_start_pos = line, col, pos
                break
        return res


def _start_positions_only(g: Lark) -> Lark:
    """Swap lark's position wrapper in ``g``'s LALR callbacks for :class:`_StartPositions`
    (left as it is if this lark version lays its parser out differently)."""
    from lark.parse_tree_builder import PropagatePositions

    try:
        callbacks = g.parser.parser.parser.callbacks
    except AttributeError:
        return g
    for rule, cb in callbacks.items():
        if type(cb) is PropagatePositions and cb.node_filter is None:
            callbacks[rule] = _StartPositions(cb.node_builder)
    return g


def cache_dir() -> Path | None:
    """Return the folder for cached grammar tables, or None to build them every time.

    ``$SURECOST_CACHE_DIR`` (empty: no cache), else ``$XDG_CACHE_HOME/surecost``, else
    ``~/.cache/surecost``; created (mode 0700) on first use. lark stores the tables as a
    pickle, so the folder must be one only the user can write.
    """
    import os

    env = os.environ.get("SURECOST_CACHE_DIR")
    if env is not None:
        where = Path(env) if env else None
    else:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        where = Path(base) / "surecost"
    if where is None:
        return None
    try:
        where.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError:
        return None
    return where if os.access(where, os.W_OK | os.R_OK) else None


# ----------------------------------------------------------------- text -> tree


def parse_tree(text: str, source: str = "<input>", which: str = "prism") -> Tree:
    """Parse ``text`` with grammar ``which`` into a lark tree, or raise a positioned ModelError."""
    try:
        return grammar(which).parse(text)
    except UnexpectedInput as e:
        raise _syntax_error(e, text, source, which) from None


_PRETTY = {
    "SEMICOLON": "';'", "COLON": "':'", "COMMA": "','", "LPAR": "'('", "RPAR": "')'",
    "LSQB": "'['", "RSQB": "']'", "LBRACE": "'{'", "RBRACE": "'}'", "EQUAL": "'='",
    "NAME": "a name", "PRIMED": "a primed variable (x')", "INT": "an integer",
    "DOUBLE": "a number", "STRING": 'a "string"', "$END": "end of file",
    "__ANON_0": "'->'", "RELOP": "a comparison",
}


def _tok_name(name: str, which: str = "prism") -> str:
    if name in _PRETTY:
        return _PRETTY[name]
    try:
        pattern = grammar(which).get_terminal(name).pattern
    except KeyError:
        return name
    if pattern.type == "str":
        return f"'{pattern.value}'"
    return name.lower()


def _syntax_error(e: UnexpectedInput, text: str, source: str, which: str) -> ModelError:
    lines = text.split("\n")
    line = getattr(e, "line", None)
    col = getattr(e, "column", None)
    if not isinstance(line, int) or line < 1:
        line = len(lines)
        col = len(lines[-1]) + 1
    if not isinstance(col, int) or col < 1:
        col = 1
    label, message = None, None
    if isinstance(e, UnexpectedCharacters):
        ch = text[e.pos_in_stream] if 0 <= e.pos_in_stream < len(text) else "?"
        label, message = "bad-character", f"unexpected character {ch!r}"
    elif isinstance(e, (UnexpectedToken, UnexpectedEOF)):
        expected = set(getattr(e, "expected", ()) or ())
        tok = getattr(e, "token", None)
        tname = getattr(tok, "type", "$END") if tok is not None else "$END"
        tval = str(tok) if tok is not None and tname != "$END" else ""
        ptok = _previous_token(e)
        prev = (ptok.end_line, ptok.end_column) if ptok is not None and ptok.end_line else None
        if tname == "$END":  # point just after the last token, not at trailing blank lines
            line, col = prev if prev is not None else (len(lines), len(lines[-1]) + 1)
        keyword_as_name = (ptok is not None and str(ptok) in _ITEM_KEYWORDS
                           and getattr(ptok, "type", "") == "NAME")
        if keyword_as_name and "COLON" in expected:
            # `module n` inside a module: the contextual lexer read `module` as a name
            opened = _last_module_start(text, ptok.start_pos)
            where = f" (module opened at line {opened})" if opened else ""
            label, message = "missing-endmodule", f"missing 'endmodule'{where}"
            line, col = ptok.line, ptok.column
        elif "ENDMODULE" in expected and tname in ("$END", "MODULE", "REWARDS", "LABEL", "FORMULA",
                                                 "CONST", "OBSERVABLES", "OBSERVABLE", "INIT",
                                                 "GLOBAL"):
            opened = _last_module_start(text, getattr(tok, "start_pos", None) or len(text))
            where = f" (module opened at line {opened})" if opened else ""
            label, message = "missing-endmodule", f"missing 'endmodule'{where}"
        elif "ENDREWARDS" in expected and tname in ("$END", "MODULE", "REWARDS", "LABEL",
                                                    "FORMULA", "CONST"):
            label, message = "missing-endrewards", "missing 'endrewards'"
        elif "PRIMED" in expected and tname == "NAME":
            label = "missing-prime"
            message = (f"an update assigns the next value with a prime: write ({tval}'=...), "
                       f"not ({tval}=...)")
        elif "SEMICOLON" in expected and prev is not None and prev[0] < line:
            label = "missing-semicolon"
            message = f"missing ';' at the end of line {prev[0]}"
            line, col = prev
        elif "SEMICOLON" in expected and tname in ("MODULE", "ENDMODULE", "LSQB", "ENDREWARDS",
                                                   "$END", "CONST", "FORMULA", "LABEL"):
            label, message = "missing-semicolon", "missing ';'"
            if prev is not None:
                line, col = prev
        else:
            shown = f"'{tval}'" if tval else _tok_name(tname, which)
            names = sorted(_tok_name(x, which) for x in expected)
            if len(names) > 8:
                names = names[:8] + ["..."]
            label = "unexpected-token"
            message = f"unexpected {shown}" + (f"; expected {', '.join(names)}" if names else "")
    else:  # pragma: no cover - lark has no other UnexpectedInput subclasses
        label, message = "syntax", str(e).splitlines()[0]
    what = "property" if which == "props" else "syntax"
    return ModelError(f"{what} error: {message}", source, line, col,
                      caret_context(text, line, col), label=label)


_ITEM_KEYWORDS = {"module", "rewards", "label", "formula", "const", "observables",
                  "observable", "global", "init", "endrewards"}


def _previous_token(e):
    """Return the last token the parser accepted before the error, if known."""
    hist = getattr(e, "token_history", None)
    if hist:
        return hist[-1]
    ip = getattr(e, "interactive_parser", None)
    stack = getattr(getattr(ip, "parser_state", None), "value_stack", None) or []
    for item in reversed(stack):
        tok = _last_token(item)
        if tok is not None:
            return tok
    return None


def _last_token(item):
    if isinstance(item, Token):
        return item
    if isinstance(item, Tree):
        for child in reversed(item.children):
            t = _last_token(child)
            if t is not None:
                return t
    return None


def _last_module_start(text: str, offset: int) -> int | None:
    """Return the line of the last ``module`` keyword before ``offset``."""
    import re

    starts = [m.start(1) for m in re.finditer(r"(?m)^\s*(module)\b", text[:offset])]
    return text.count("\n", 0, starts[-1]) + 1 if starts else None


# ----------------------------------------------------------------- tree -> AST


def _p(meta_or_tok):
    return {"line": getattr(meta_or_tok, "line", 0) or 0,
            "column": getattr(meta_or_tok, "column", 0) or 0}


def _unquote(tok: Token) -> str:
    return str(tok)[1:-1]


class _ToAST(Transformer):
    """Build :mod:`grammar.ast` nodes bottom-up (positions from lark's meta)."""

    def __init__(self, source: str):
        super().__init__()
        self.source = source

    # expressions
    def int_lit(self, c):
        return ast.IntLit(int(c[0]), **_p(c[0]))

    def double_lit(self, c):
        return ast.DoubleLit(str(c[0]), **_p(c[0]))

    @v_args(meta=True)
    def true_lit(self, meta, c):
        return ast.BoolLit(True, **_p(meta))

    @v_args(meta=True)
    def false_lit(self, meta, c):
        return ast.BoolLit(False, **_p(meta))

    def ident(self, c):
        return ast.Ident(str(c[0]), **_p(c[0]))

    def label_ref(self, c):
        return ast.LabelRef(_unquote(c[0]), **_p(c[0]))

    @v_args(meta=True)
    def neg(self, meta, c):
        return ast.Unary("-", c[0], **_p(meta))

    @v_args(meta=True)
    def not_(self, meta, c):
        return ast.Unary("!", c[0], **_p(meta))

    def _bin(op):  # noqa: N805 - a factory used in the class body
        @v_args(meta=True)
        def f(self, meta, c):
            return ast.Binary(op, c[0], c[1], **_p(meta))

        return f

    iff, imp, or_, and_ = _bin("<=>"), _bin("=>"), _bin("|"), _bin("&")
    eq, ne, lt, le, gt, ge = _bin("="), _bin("!="), _bin("<"), _bin("<="), _bin(">"), _bin(">=")
    add, sub, mul, div = _bin("+"), _bin("-"), _bin("*"), _bin("/")
    del _bin

    @v_args(meta=True)
    def ite(self, meta, c):
        return ast.Ite(c[0], c[1], c[2], **_p(meta))

    def func(self, c):
        return str(c[0])

    @v_args(meta=True)
    def call(self, meta, c):
        name, args = c[0], tuple(c[1:])
        arity = {"floor": 1, "ceil": 1, "pow": 2, "mod": 2}
        if name in arity and len(args) != arity[name]:
            raise ModelError(f"{name}() takes {arity[name]} argument(s), got {len(args)}",
                             self.source, **_p(meta))
        if name in ("min", "max") and len(args) < 2:
            raise ModelError(f"{name}() takes at least 2 arguments", self.source, **_p(meta))
        if name == "log" and len(args) != 2:
            raise ModelError("log() takes 2 arguments: log(x, base)", self.source, **_p(meta))
        return ast.Call(name, args, **_p(meta))

    # model items
    @v_args(meta=True)
    def model_type(self, meta, c):
        return ast.ModelType(str(c[0]), **_p(meta))

    def ctype(self, c):
        return str(c[0])

    @v_args(meta=True)
    def constant(self, meta, c):
        ctype = None
        rest = list(c)
        if isinstance(rest[0], str) and not isinstance(rest[0], Token):
            ctype = rest.pop(0)
        name = rest.pop(0)
        value = rest[0] if rest else None
        return ast.Constant(str(name), ctype, value, **_p(name))

    @v_args(meta=True)
    def formula(self, meta, c):
        return ast.Formula(str(c[0]), c[1], **_p(c[0]))

    @v_args(meta=True)
    def label(self, meta, c):
        return ast.Label(_unquote(c[0]), c[1], **_p(meta))

    def var_init(self, c):
        return ("init", c[0])

    @v_args(meta=True)
    def int_var(self, meta, c):
        init = c[3][1] if len(c) > 3 else None
        return ast.VarDecl(str(c[0]), "int", c[1], c[2], init, **_p(c[0]))

    @v_args(meta=True)
    def bool_var(self, meta, c):
        init = c[1][1] if len(c) > 1 else None
        return ast.VarDecl(str(c[0]), "bool", None, None, init, **_p(c[0]))

    def global_var(self, c):
        return ast.GlobalVar(c[0], line=c[0].line, column=c[0].column)

    @v_args(meta=True)
    def module(self, meta, c):
        name = c[0]
        vs = tuple(x for x in c[1:] if isinstance(x, ast.VarDecl))
        cmds = tuple(x for x in c[1:] if isinstance(x, ast.Command))
        return ast.Module(str(name), vs, cmds, **_p(meta))

    def rename(self, c):
        return (str(c[0]), str(c[1]))

    @v_args(meta=True)
    def renamed_module(self, meta, c):
        return ast.RenamedModule(str(c[0]), str(c[1]), tuple(c[2:]), **_p(meta))

    @v_args(meta=True)
    def assign(self, meta, c):
        return ast.Assign(str(c[0])[:-1], c[1], **_p(c[0]))

    def update_body(self, c):
        return tuple(c)

    def skip_update(self, c):
        return ()

    @v_args(meta=True)
    def prob_branch(self, meta, c):
        return ast.Update(c[0], c[1], **_p(meta))

    @v_args(meta=True)
    def plain_branch(self, meta, c):
        return ast.Update(None, tuple(c), **_p(meta))

    @v_args(meta=True)
    def bare_branch(self, meta, c):
        e = c[0]
        if isinstance(e, ast.BoolLit) and e.value:
            return ast.Update(None, (), **_p(meta))
        name = _unprimed_assignment(e)
        if name is not None:
            raise ModelError(
                f"an update assigns the next value with a prime: write ({name}'=...), "
                f"not ({name}=...)",
                self.source, **_p(meta), label="missing-prime")
        raise ModelError("expected an update such as (x'=e) & (y'=f), or true",
                         self.source, **_p(meta), label="bad-update")

    def updates(self, c):
        return tuple(c)

    @v_args(meta=True)
    def command(self, meta, c):
        action = ""
        rest = list(c)
        if isinstance(rest[0], Token) and rest[0].type == "NAME":
            action = str(rest.pop(0))
        return ast.Command(action, rest[0], rest[1], **_p(meta))

    @v_args(meta=True)
    def init_block(self, meta, c):
        return ast.InitBlock(c[0], **_p(meta))

    @v_args(meta=True)
    def observables(self, meta, c):
        return ast.Observables(tuple(str(x) for x in c), **_p(meta))

    @v_args(meta=True)
    def observable(self, meta, c):
        return ast.ObservableItem(_unquote(c[0]), c[1], **_p(meta))

    @v_args(meta=True)
    def state_reward(self, meta, c):
        return ast.RewardItem(None, c[0], c[1], **_p(meta))

    @v_args(meta=True)
    def trans_reward(self, meta, c):
        if len(c) == 3:
            return ast.RewardItem(str(c[0]), c[1], c[2], **_p(meta))
        return ast.RewardItem("", c[0], c[1], **_p(meta))

    @v_args(meta=True)
    def rewards(self, meta, c):
        name = None
        items = list(c)
        if items and isinstance(items[0], Token):
            name = _unquote(items.pop(0))
        return ast.Rewards(name, tuple(items), **_p(meta))

    def start(self, c):
        return list(c)


def _unprimed_assignment(e) -> str | None:
    """Return x when ``e`` looks like ``(x=e)`` or ``(x=e) & (y=f)`` (a forgotten prime)."""
    if isinstance(e, ast.Binary) and e.op == "=" and isinstance(e.left, ast.Ident):
        return e.left.name
    if isinstance(e, ast.Binary) and e.op == "&":
        return _unprimed_assignment(e.left) or _unprimed_assignment(e.right)
    return None


class _deep_recursion:
    """Allow long left-deep expression chains (a | b | ... with hundreds of terms)."""

    def __enter__(self):
        import sys

        self.old = sys.getrecursionlimit()
        sys.setrecursionlimit(max(self.old, 20000))

    def __exit__(self, *exc):
        import sys

        sys.setrecursionlimit(self.old)
        return False


def to_model(tree: Tree, source: str = "<input>") -> ast.Model:
    """Turn a lark tree of ``prism.lark`` into an :class:`ast.Model`."""
    try:
        with _deep_recursion():
            items = _ToAST(source).transform(tree)
    except VisitError as e:
        if isinstance(e.orig_exc, ModelError):
            raise e.orig_exc from None
        raise
    return ast.Model(tuple(items), source=source)


def parse_model(text: str, source: str = "<input>") -> ast.Model:
    """Parse PRISM model text into an AST (syntax only; meaning is in semantics.py)."""
    _TEXTS.pop(source, None)
    _TEXTS[source] = text  # for caret contexts of later (semantic) errors
    while len(_TEXTS) > 64:  # keep the most recent texts only
        del _TEXTS[next(iter(_TEXTS))]
    try:
        return to_model(parse_tree(text, source, "prism"), source)
    except ModelError as e:
        raise with_context(e, text) from None
    except RecursionError:
        raise ModelError("the model is nested too deeply to parse", source) from None


def with_context(e: ModelError, text: str | None = None) -> ModelError:
    """Fill in the caret context of ``e`` from its source text when it has none."""
    if e.context is None and e.line:
        text = text if text is not None else _TEXTS.get(e.path or "")
        if text is not None:
            e.context = caret_context(text, e.line, e.column or 1) or None
    return e


def read_text_file(path: str | Path) -> str:
    """Return the UTF-8 text of ``path``; an unreadable file is a :class:`ModelError`."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ModelError("no such file", str(path)) from None
    except UnicodeDecodeError as e:
        raise ModelError(f"not a UTF-8 text file ({e.reason})", str(path)) from None
    except OSError as e:
        raise ModelError(f"cannot read the file ({e.strerror or e})", str(path)) from None


def parse_model_file(path: str | Path) -> ast.Model:
    """Read and parse the PRISM model file at ``path``."""
    return parse_model(read_text_file(path), str(path))


_TEXTS: dict[str, str] = {}


def source_context(source: str, line: int, column: int) -> str | None:
    """Return the caret context of ``source`` at ``line:column`` if its text is known."""
    text = _TEXTS.get(source)
    if text is None or not line:
        return None
    return caret_context(text, line, column) or None


# ----------------------------------------------------------------- properties


class _PropAST(_ToAST):
    def reward_name(self, c):
        return ("reward", _unquote(c[0]))

    def minmax(self, c):
        return ("minmax", str(c[0]))

    def query(self, c):
        return ("bound", None)

    def threshold(self, c):
        if len(c) == 1:
            return ("bound", ("=", str(c[0])))
        return ("bound", (str(c[0]), str(c[1])))

    def time(self, c):
        return ("time", True)

    def eventually(self, c):
        return ("path", "F", None, c[-1], len(c) == 3)

    def globally(self, c):
        return ("path", "G", None, c[-1], len(c) == 3)

    def next(self, c):
        return ("path", "X", None, c[-1], False)

    def until(self, c):
        return ("path", "U", c[0], c[-1], len(c) == 4)

    def cumulative(self, c):
        return ("path", "C", None, None, len(c) == 2)

    def instantaneous(self, c):
        return ("path", "I", None, c[-1], True)

    def steady(self, c):
        return ("path", "S", None, None, False)

    @v_args(meta=True)
    def reward_op(self, meta, c):
        return self._op("R", meta, c)

    @v_args(meta=True)
    def prob_op(self, meta, c):
        return self._op("P", meta, c)

    @v_args(meta=True)
    def multi_op(self, meta, c):
        return ast.PropertyAST(str(c[0]).split("(")[0].strip(), None, None, None, "multi",
                               None, None, **_p(meta))

    def _op(self, op, meta, c):
        d = {"reward": None, "minmax": None, "bound": None}
        path = None
        for x in c:
            if isinstance(x, tuple):
                if x[0] == "path":
                    path = x
                else:
                    d[x[0]] = x[1]
        return ast.PropertyAST(op, d["reward"], d["minmax"], d["bound"], path[1], path[2],
                               path[3], path[4], **_p(meta))

    def start(self, c):
        if len(c) == 2:
            return ast.PropertyAST(**{**c[1].__dict__, "name": _unquote(c[0])})
        return c[0]


def parse_property_ast(text: str, source: str = "--prop") -> ast.PropertyAST:
    """Parse one property (PRISM/Storm syntax) into a :class:`ast.PropertyAST`."""
    tree = parse_tree(text, source, "props")
    try:
        return _PropAST(source).transform(tree)
    except RecursionError:
        raise ModelError("the property is nested too deeply to parse", source) from None
    except VisitError as e:
        if isinstance(e.orig_exc, ModelError):
            raise with_context(e.orig_exc, text) from None
        raise
