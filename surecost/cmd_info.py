"""``surecost info MODEL``: what a model file means, in numbers (DESIGN §3, §8).

Prints states, choices (state-action pairs), observations (before target refinement),
action labels, labels with their number of states, reward structures with their cost
range min/max over all state-action pairs c(s, a) = state reward + transition reward,
the support of the initial distribution, the variables, and the builder's warnings.
The counts are Storm's: reachable states, choices, distinct observations.

``--json`` prints one object with the keys ``model``, ``kind``, ``states``, ``choices``,
``observations``, ``actions`` (sorted labels; ``""`` is the unlabelled action),
``labels`` (name -> number of states), ``rewards`` (names; ``null`` for an unnamed
structure), ``reward_ranges`` (name or ``""`` -> ``{"min", "max"}`` exact as ``"p/q"``),
``initial`` (state names), ``variables``, ``constants`` and ``warnings``.
Works for PRISM-language and Cassandra files alike (``grammar.loader.load_model``);
a broken model exits 2 with a positioned message (the CLI prints the ModelError).
"""

from __future__ import annotations

import json
from fractions import Fraction

from surecost.grammar.loader import parse_constants
from surecost.progress import load_shown


def _q(x: Fraction) -> str:
    x = Fraction(x)
    return str(x.numerator) if x.denominator == 1 else f"{x.numerator}/{x.denominator}"


def _show_const(x) -> str:
    if type(x) is bool:
        return "true" if x else "false"
    return _q(x) if isinstance(x, Fraction) else str(x)


def summary(model) -> dict:
    """Return the JSON-ready summary of an ExplicitPOMDP."""
    ranges = {}
    for r in model.rewards:
        costs = [r.cost(s, a) for s in range(model.n_states) for a in model.transitions[s]]
        ranges[r.name or ""] = ({"min": _q(min(costs)), "max": _q(max(costs))} if costs
                                else {"min": None, "max": None})
    return {
        "model": model.source,
        "kind": model.kind,
        "states": model.n_states,
        "choices": model.n_choices,
        "observations": model.n_observations,
        "actions": sorted(model.actions),
        "labels": {name: len(states) for name, states in sorted(model.labels.items())},
        "rewards": [r.name for r in model.rewards],
        "reward_ranges": ranges,
        "initial": [model.state_name(s) for s, _ in model.initial],
        "variables": [
            {"name": v.name, "type": "bool" if v.is_bool else "int", "lo": v.lo, "hi": v.hi}
            for v in model.variables
        ],
        "constants": {k: _show_const(v) for k, v in sorted(model.constants.items())},
        "warnings": list(model.warnings),
    }


def render(info: dict) -> str:
    """Return the human-readable summary."""
    lines = [
        f"model:        {info['model']} ({info['kind']})",
        f"states:       {info['states']}",
        f"choices:      {info['choices']}",
        f"observations: {info['observations']}",
        "actions:      " + (" ".join(f"[{a}]" for a in info["actions"]) or "(none)"),
    ]
    if info["variables"]:
        lines.append("variables:    " + ", ".join(
            f"{v['name']} : bool" if v["type"] == "bool" else f"{v['name']} : [{v['lo']}..{v['hi']}]"
            for v in info["variables"]))
    if info["constants"]:
        lines.append("constants:    " + ", ".join(f"{k}={v}" for k, v in info["constants"].items()))
    lines.append("labels:       " + (", ".join(
        f'"{k}" ({n} state{"s" if n != 1 else ""})' for k, n in info["labels"].items()) or "(none)"))
    if info["rewards"]:
        parts = []
        for name in info["rewards"]:
            rg = info["reward_ranges"][name or ""]
            shown = f'"{name}"' if name else "(unnamed)"
            parts.append(f"{shown} cost in [{rg['min']}, {rg['max']}]")
        lines.append("rewards:      " + "; ".join(parts))
    else:
        lines.append("rewards:      (none)")
    init = info["initial"]
    shown = ", ".join(f"({s})" for s in init[:5]) + (f", ... ({len(init)} in all)" if len(init) > 5 else "")
    lines.append(f"initial:      {'uniform over ' if len(init) > 1 else ''}{shown}")
    for w in info["warnings"]:
        lines.append(f"warning:      {w}")
    return "\n".join(lines)


def run(args) -> int:
    """Load the model and print its summary (exit 0; ModelError -> exit 2 in the CLI)."""
    model = load_shown(args.model, parse_constants(args.const), not args.quiet and not args.json)
    info = summary(model)
    if args.json:
        print(json.dumps(info, indent=1))
    else:
        print(render(info))
    return 0
