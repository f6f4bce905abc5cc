"""``surecost evaluate MODEL STRATEGY``: exact P(reach target) and expected cost of a strategy.

STRATEGY is either a JSON file written by ``solve --strategy`` (``surecost-strategy/1``)
or a word of actions played blindly, one action per step: ``"dollar a dollar b hash"``;
``( … )^k`` repeats a group k times, a final ``( … )^omega`` repeats it forever. A word
without such a loop is played once, and then the play is over: the cost counts the
steps until the target is reached or the word ends, the probability is that of reaching
the target within the word. The value (as in ``Rmin=? [F φ]``) is the cost when that
probability is 1, else ∞. Costs may be negative (that is the point of the paper's §3);
everything is exact (:mod:`surecost.evaluate`).

Output: three lines (``P(reach "goal")``, ``expected cost``, ``value``), or with
``--json`` one object with ``probability``, ``cost``, ``value`` (exact strings, ``"inf"``,
or null for a cost that is undefined because the play may never end), their floats,
``pairs`` (size of the product chain) and ``strategy``.
"""

from __future__ import annotations

import json
import math
from fractions import Fraction
from pathlib import Path

from surecost.cli import EXIT_OK
from surecost.grammar.errors import ModelError


def _q(x) -> str:
    if x is None:
        return "undefined"
    if x == math.inf:
        return "inf"
    x = Fraction(x)
    return str(x.numerator) if x.denominator == 1 else f"{x.numerator}/{x.denominator}"


def _approx(x) -> str:
    if x is None or x == math.inf or Fraction(x).denominator == 1:
        return ""
    return f"  (≈ {float(x):.6g})"


def _property(model, text):
    from surecost.grammar.properties import DEFAULT_PROPERTY, Property

    if text:
        from surecost.api import _as_property

        return _as_property(text, model)
    if "goal" not in model.labels:
        raise ModelError('the model has no label "goal": give --prop', model.source)
    return Property("rmin", frozenset(model.labels["goal"]), text=DEFAULT_PROPERTY)


def run(args) -> int:
    from surecost.evaluate import JsonStrategy, evaluate, parse_word
    from surecost.grammar.explicit import make_problem
    from surecost.progress import load_shown

    model = load_shown(args.model, args.const, not args.quiet and not args.json)
    prop = _property(model, args.prop)
    problem = make_problem(model, prop, allow_negative=True)
    text = args.strategy
    path = Path(text)
    # A file (any name: `solve --strategy` writes where it is told) or inline JSON is a
    # JSON strategy; anything else is a word of actions.
    is_file = path.is_file()
    if path.is_dir():  # else read as a word: "unknown action '/tmp'"
        raise ModelError("is a directory, not a strategy file", text)
    if is_file or text.lower().endswith(".json") or text.strip().startswith("{"):
        if text.strip().startswith("{") and not is_file:
            raw = text
        elif is_file:
            raw = path.read_text()
        else:
            raise ModelError("no such file", text)
        try:
            data = json.loads(raw)
        except json.JSONDecodeError as e:
            raise ModelError(f"not JSON: {e.msg}", text, e.lineno, e.colno) from e
        strat = JsonStrategy(problem, data)
    else:
        strat = parse_word(text, problem.actions)
    res = evaluate(problem, strat)
    label = prop.text or 'Rmin=? [F "goal"]'
    target = label[label.index("[") + 1:label.rindex("]")].strip() if "[" in label else label
    if args.json:
        print(json.dumps({
            "property": prop.text,
            "strategy": strat.describe(),
            "probability": _q(res.probability),
            "cost": None if res.cost is None else _q(res.cost),
            "value": _q(res.value),
            "probability_float": float(res.probability),
            "cost_float": None if res.cost is None else float(res.cost),
            "value_float": None if res.value == math.inf else float(res.value),
            "pairs": res.pairs,
        }))
        return EXIT_OK
    print(f"strategy:      {strat.describe()}")
    print(f"P({target}):{' ' * max(1, 10 - len(target))}{_q(res.probability)}"
          f"{_approx(res.probability)}")
    print(f"expected cost: {_q(res.cost)}{_approx(res.cost)}")
    print(f"value:         {_q(res.value)}{_approx(res.value)}   "
          f"({label}: the cost if P = 1, else inf)")
    return EXIT_OK
