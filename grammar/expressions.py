"""Exact evaluation of PRISM expressions, compiled once to Python closures.

Values: ``int`` for integers, :class:`fractions.Fraction` for doubles (a literal such as
``0.1`` is read from its decimal text, so it is exactly 1/10), ``bool`` for booleans.
PRISM semantics: ``/`` is always rational division (``5/2`` is 5/2, never 2);
``floor``/``ceil`` return integers; ``pow(i, j)`` is an integer for integers with
``j >= 0`` and a rational otherwise; ``mod(i, n)`` is the integer remainder in ``[0, n)``
for ``n > 0``; ``min``/``max`` take two or more arguments. ``log`` is refused (it is
not rational in general). Division or ``mod`` by zero is an error.

An expression is translated into the text of a Python lambda over the valuation tuple
``v`` (and the state index ``s`` for label references), with constants folded in and
formulas expanded; the text is compiled once, so building a model evaluates guards and
updates at Python speed instead of walking the AST per state. Identifiers become
``v[i]``; the generated text contains nothing from the model but indices and numbers.
"""

from __future__ import annotations

import functools
import math
import operator
import re
from fractions import Fraction
from typing import Callable, Mapping

from . import ast
from .errors import ModelError


class EvalError(ModelError):
    """An expression that cannot be evaluated (division by zero, ...); callers add the position."""


def _div(a, b):
    if b == 0:
        raise EvalError("division by zero")
    return Fraction(a) / Fraction(b)


def _pow(a, b):
    if isinstance(b, Fraction):
        if b.denominator != 1:
            raise EvalError(f"pow({a}, {b}) is not rational (non-integer exponent)")
        b = int(b)
    if abs(b) > MAX_EXPONENT or (abs(a) > 1 and abs(b) * max(abs(a), 2).bit_length() > 1 << 20):
        raise EvalError(f"pow(_, {b}): the exponent is too large to evaluate exactly")
    if type(a) is int and b >= 0:
        return a**b
    if a == 0 and b < 0:
        raise EvalError("pow(0, negative) is a division by zero")
    return Fraction(a) ** b


MAX_EXPONENT = 100_000


def _mod(a, b):
    if type(a) is not int or type(b) is not int:
        raise EvalError(f"mod({a}, {b}) needs integer arguments")
    if b == 0:
        raise EvalError("mod(_, 0) is a division by zero")
    return a % b


def _floor(a):
    return math.floor(a)


def _ceil(a):
    return math.ceil(a)


def _log(a, b):
    raise EvalError("log() is not supported: its value is not rational in general")


def _to_bool(a):
    if type(a) is not bool:
        raise EvalError(f"expected a boolean, got {show_value(a)}")
    return a


_HELPERS = {"_div": _div, "_pow": _pow, "_mod": _mod, "_floor": _floor, "_ceil": _ceil,
            "_log": _log, "_min": min, "_max": max, "Fraction": Fraction, "_b": _to_bool}


def show_value(x) -> str:
    """Print a value as PRISM would write it (``true``, ``3``, ``1/10``)."""
    if type(x) is bool:
        return "true" if x else "false"
    return str(x)


def literal_value(e: ast.Expr):
    """Return the exact value of a literal node."""
    if isinstance(e, ast.IntLit):
        return e.value
    if isinstance(e, ast.DoubleLit):
        return Fraction(e.text)
    if isinstance(e, ast.BoolLit):
        return e.value
    raise TypeError(e)


_CHAIN = ("&", "|", "+", "-", "*")
_BOOLEAN = ("=>", "<=>", "=", "!=", "<", "<=", ">", ">=")  # binary operators with bool values
_ARITH = {"+": operator.add, "-": operator.sub, "*": operator.mul}
_BINARY = {
    "=>": lambda a, b: (not _to_bool(a)) or _to_bool(b),
    "<=>": lambda a, b: _to_bool(a) == _to_bool(b),
    "=": operator.eq, "!=": operator.ne, "<": operator.lt, "<=": operator.le,
    ">": operator.gt, ">=": operator.ge, "/": _div,
    "+": operator.add, "-": operator.sub, "*": operator.mul,
}


class Compiler:
    """Translate expressions over one model's names into Python code and functions.

    ``variables`` maps a variable name to its index in the valuation; ``constants`` to
    its (already evaluated) value; ``formulas`` to an AST that is expanded in place;
    ``labels`` (properties only) to the frozenset of states where the label holds;
    ``bools`` names the variables whose values are always bools (their uses need no check).
    """

    def __init__(self, source: str, variables: Mapping[str, int] | None = None,
                 constants: Mapping[str, object] | None = None,
                 formulas: Mapping[str, ast.Expr] | None = None,
                 labels: Mapping[str, frozenset[int]] | None = None,
                 context: Callable[[int, int], str | None] | None = None,
                 bools: frozenset[str] = frozenset()):
        self.source = source
        self.bools = bools  # variables whose values are Python bools in every valuation
        self.variables = dict(variables or {})
        self.constants = dict(constants or {})
        self.formulas = dict(formulas or {})
        self.labels = labels
        self.context = context
        self.pool: dict[str, object] = {}
        self._pool_ids: dict[object, str] = {}
        self._formula_code: dict[str, str] = {}
        self._expanding: list[str] = []
        self._values: dict[str, object] = {}
        self._bool: set[str] = set()  # texts whose value is a bool by construction

    def _bt(self, text: str) -> str:
        """``text`` as a checked boolean: ``_b(text)`` unless it is a bool by construction
        (a comparison, a connective, a label, a literal), which saves the call per state."""
        return text if text in self._bool else f"_b({text})"

    def _boolean(self, text: str) -> str:
        self._bool.add(text)
        return text

    def error(self, message: str, node, label: str | None = None) -> ModelError:
        line, col = getattr(node, "line", 0) or None, getattr(node, "column", 0) or None
        ctx = self.context(line, col) if (self.context and line) else None
        return ModelError(message, self.source, line, col, ctx, label=label)

    def _const(self, value) -> str:
        if type(value) is bool:
            text = "True" if value else "False"
            self._bool.add(text)
        elif type(value) is int:
            text = f"({value})"
        else:
            key = ("q", value)
            if key not in self._pool_ids:
                name = f"_q{len(self._pool_ids)}"
                self._pool_ids[key] = name
                self.pool[name] = value
            text = self._pool_ids[key]
        self._values[text] = value
        return text

    def _fold(self, fn, texts, default: str) -> str:
        """Return a constant for ``fn(*values)`` when every text is a known constant.

        Closed subexpressions are thus evaluated once, bottom-up, so that ``3249/40000``
        is not divided again in every state. When the evaluation fails (``1/0``) the text
        is kept: the error then surfaces where, and only if, it is evaluated.
        """
        try:
            vals = [self._values[t] for t in texts]
        except KeyError:
            return default
        try:
            r = fn(*vals)
        except Exception:  # noqa: BLE001 - folding is optional; the runtime reports errors
            return default
        return self._const(r) if type(r) in (int, bool, Fraction) else default

    def code(self, e: ast.Expr) -> str:
        """Return the Python expression text computing ``e`` from ``v`` (and ``s``)."""
        if isinstance(e, (ast.IntLit, ast.DoubleLit, ast.BoolLit)):
            return self._const(literal_value(e))
        if isinstance(e, ast.Ident):
            return self._ident(e)
        if isinstance(e, ast.LabelRef):
            if self.labels is None:
                raise self.error(f'label "{e.name}" can only be used in properties', e)
            if e.name not in self.labels:
                known = ", ".join(f'"{n}"' for n in sorted(self.labels)) or "none"
                raise self.error(f'unknown label "{e.name}" (the model has: {known})', e,
                                 label="unknown-label")
            key = ("L", e.name)
            if key not in self._pool_ids:
                name = f"_L{len(self._pool_ids)}"
                self._pool_ids[key] = name
                self.pool[name] = self.labels[e.name]
            return self._boolean(f"(s in {self._pool_ids[key]})")
        if isinstance(e, ast.Unary):
            a = self.code(e.arg)
            if e.op == "!":
                return self._boolean(self._fold(lambda x: not _to_bool(x), [a],
                                                f"(not {self._bt(a)})"))
            return self._fold(operator.neg, [a], f"(-{a})")
        if isinstance(e, ast.Binary) and e.op in _CHAIN:
            # a left-leaning chain a | b | c ... becomes one flat Python expression, so that
            # long disjunctions do not hit Python's nesting limit
            terms, x = [], e
            while isinstance(x, ast.Binary) and x.op == e.op:
                terms.append(x.right)
                x = x.left
            terms.append(x)
            terms.reverse()
            texts = [self.code(t) for t in terms]
            if e.op in ("&", "|"):
                glue = " and " if e.op == "&" else " or "
                fn = ((lambda *xs: all(map(_to_bool, xs))) if e.op == "&"
                      else (lambda *xs: any(map(_to_bool, xs))))
                return self._boolean(self._fold(fn, texts,
                                                "(" + glue.join(map(self._bt, texts)) + ")"))
            opf = _ARITH[e.op]
            return self._fold(lambda *xs: functools.reduce(opf, xs), texts,
                              "(" + f" {e.op} ".join(texts) + ")")
        if isinstance(e, ast.Binary):
            a, b = self.code(e.left), self.code(e.right)
            op = e.op
            if op == "=>":
                text = f"((not {self._bt(a)}) or {self._bt(b)})"
            elif op == "<=>":
                text = f"({self._bt(a)} == {self._bt(b)})"
            elif op == "=":
                text = f"({a} == {b})"
            elif op == "/":
                text = f"_div({a}, {b})"
            else:
                text = f"({a} {op} {b})"
            text = self._fold(_BINARY[op], [a, b], text)
            return self._boolean(text) if op in _BOOLEAN else text
        if isinstance(e, ast.Ite):
            c, t, o = self.code(e.cond), self.code(e.then), self.code(e.other)
            return self._fold(lambda x, y, z: y if _to_bool(x) else z, [c, t, o],
                              f"({t} if {self._bt(c)} else {o})")
        if isinstance(e, ast.Call):
            texts = [self.code(x) for x in e.args]
            return self._fold(_HELPERS["_" + e.func], texts, f"_{e.func}({', '.join(texts)})")
        raise self.error(f"not an expression: {e!r}", e)  # pragma: no cover

    def _ident(self, e: ast.Ident) -> str:
        n = e.name
        if n in self.variables:
            text = f"v[{self.variables[n]}]"
            return self._boolean(text) if n in self.bools else text
        if n in self.constants:
            return self._const(self.constants[n])
        if n in self.formulas:
            if n in self._expanding:
                cycle = " -> ".join(self._expanding[self._expanding.index(n):] + [n])
                raise self.error(f"formula {n} is defined in terms of itself ({cycle})", e)
            if n not in self._formula_code:
                self._expanding.append(n)
                try:
                    self._formula_code[n] = self.code(self.formulas[n])
                finally:
                    self._expanding.pop()
            return self._formula_code[n]
        raise self.error(f"unknown identifier '{n}'", e, label="unknown-identifier")

    def function(self, e: ast.Expr) -> Callable:
        """Return ``f(v, s=-1)`` computing ``e``; exceptions are :class:`EvalError`."""
        try:
            text = self.code(e)
            if text in self._values:  # a constant: no need to compile anything
                value = self._values[text]
                return lambda v, s=-1: value
            env = dict(_HELPERS)
            env.update(self.pool)
            return eval(f"lambda v, s=-1: {text}", env)  # noqa: S307 - text built from the AST only
        except (SyntaxError, RecursionError, MemoryError):
            raise self.error("expression too deeply nested to evaluate", e) from None

    def reads(self, e: ast.Expr) -> tuple[int, ...] | None:
        """The positions of the variables ``e`` reads (formulas expanded), sorted; None
        when it reads the state index ``s`` (then its value is not a function of them)."""
        text = self.code(e)
        if re.search(r"\bs\b", text):
            return None
        return tuple(sorted({int(i) for i in re.findall(r"\bv\[(\d+)\]", text)}))

    def memo_function(self, e: ast.Expr, limit: int = 1 << 16) -> Callable:
        """:meth:`function`, remembering results by the values of the variables ``e``
        reads (``v[i]`` is the only way generated code reads the state), for expressions
        evaluated in every state of a large model: a command's probability often depends
        on two or three variables and costs tens of Fraction operations per state. At most
        ``limit`` results are kept (then it just computes); errors are not remembered."""
        f = self.function(e)
        idx = self.reads(e)
        if not idx:  # constant, or reads the state index
            return f
        return remembered(f, state_key(idx), limit)

    def value(self, e: ast.Expr):
        """Evaluate a closed expression (no variables) exactly."""
        try:
            return self.function(e)(())
        except EvalError as err:
            raise self.error(err.message, e) from None
        except IndexError:
            raise self.error("a constant expression may not use variables", e) from None
        except TypeError as err:
            raise self.error(f"type error: {err}", e) from None


def remembered(f: Callable, key: Callable, limit: int) -> Callable:
    """``f(v, *rest)`` remembered by ``key(v)`` (the values of the variables f reads): at
    most ``limit`` results are kept, then it just computes; errors are not remembered."""
    memo: dict = {}

    def g(v, *rest):
        k = key(v)
        r = memo.get(k, memo)
        if r is memo:
            r = f(v, *rest)
            if len(memo) < limit:
                memo[k] = r
        return r
    return g


def state_key(idx: tuple[int, ...]) -> Callable:
    """``v -> the values of v at positions idx`` (hashable; the bare value for one)."""
    if not idx:
        return lambda v: ()
    return operator.itemgetter(*idx)


def states_where(model, expr) -> frozenset[int]:
    """Return the states of ``model`` (an ExplicitPOMDP) where the state formula holds.

    Names resolve as in the model: variables (``model.variables``/``valuations``),
    constants (``model.constants``), formulas (``model.formulas``); ``"label"`` uses
    ``model.labels``.
    """
    comp = Compiler(model.source, {v.name: i for i, v in enumerate(model.variables)},
                    model.constants, model.formulas, model.labels,
                    bools=frozenset(v.name for v in model.variables if v.is_bool))
    f = comp.function(expr)
    bools = [v.is_bool for v in model.variables]
    out = []
    for s, val in enumerate(model.valuations):
        vv = tuple(bool(x) if b else x for x, b in zip(val, bools))
        try:
            r = f(vv, s)
        except EvalError as err:
            raise comp.error(f"{err.message} in state ({model.state_name(s)})", expr) from None
        except TypeError as err:
            raise comp.error(f"type error: {err}", expr) from None
        if type(r) is not bool:
            raise comp.error(f"the property's state formula is not boolean (value {show_value(r)}"
                             f" in state ({model.state_name(s)}))", expr)
        if r:
            out.append(s)
    return frozenset(out)
