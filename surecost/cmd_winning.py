"""``surecost winning MODEL [--prop P] [--json] [--dot FILE] [--engine] [--time-limit S]``.

Runs the almost-sure analysis (DESIGN §4, paper §4.2): is the initial belief support in
Win, how many supports were explored and are winning, and Allow at the initial support.
Exit 0 when answered (winning or not), 2 on bad input, 3 when the time limit stopped the
exploration (the partial counts are printed; unexplored supports count as losing, so a
"winning" verdict under a limit is still sound, a "not winning" one is not final).
Models over 2000 states first try the exact state-level rule (``symbolic/statewin.py``):
when it applies no supports are enumerated (``"state_level": true`` in the JSON).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from typing import Callable, Hashable

from surecost.cli import EXIT_LIMIT, EXIT_OK
from surecost.progress import ProgressLine

DEFAULT_PROP = 'Pmax>=1 [F "goal"]'


@dataclass
class _View:
    """Engine-independent view of a result (support ids for BDDs, frozensets otherwise)."""

    supports: list[Hashable]
    initial: list[Hashable]
    win: set
    allow: dict
    succ: Callable[[Hashable], dict]
    states_of: Callable[[Hashable], frozenset]
    explored: int
    complete: bool


def _view_bdd(sw) -> _View:
    g = sw.graph
    return _View(list(range(len(g.nodes))), list(g.initial), sw.win, sw.allow,
                 lambda u: g.succ[u] if u < g.explored else {},
                 lambda u: g.enc.states_of(g.nodes[u]), g.explored, g.complete)


def _view_sets(r) -> _View:
    return _View(list(r.supports), list(r.initial), r.win, r.allow,
                 lambda u: r.succ.get(u, {}), lambda u: u, len(r.succ), r.complete)


class _Progress(ProgressLine):

    def __call__(self, explored: int, found: int, seconds: float) -> None:
        if not self.enabled or seconds < 1.0:
            return
        msg = f"exploring belief supports: {explored} explored, {found} found, {seconds:.1f}s"
        self.show(msg)


def _label(problem, states: frozenset, limit: int = 4) -> str:
    """Name a support compactly: its states' valuations, or per-variable value sets."""
    model = problem.model
    if len(states) <= limit:
        return "\\n".join(problem.state_name(s) for s in sorted(states))
    parts = []
    for k, v in enumerate(model.variables):
        vals = sorted({model.valuations[s][k] for s in states})
        if len(vals) == 1:
            parts.append(f"{v.name}={v.show(vals[0])}")
        elif vals == list(range(vals[0], vals[-1] + 1)):
            parts.append(f"{v.name}∈{vals[0]}..{vals[-1]}")
        elif len(vals) <= 4:
            parts.append(f"{v.name}∈{{{','.join(v.show(x) for x in vals)}}}")
        else:
            parts.append(f"{v.name}: {len(vals)} values")
    return "\\n".join(parts) + f"\\n({len(states)} states)"


def _dot(problem, view: _View, path: str) -> int:
    """Write the winning part reachable from the initial supports under Allow."""
    names = problem.actions
    seen, order = set(), []
    todo = [u for u in view.initial if u in view.win]
    while todo:
        u = todo.pop()
        if u in seen:
            continue
        seen.add(u)
        order.append(u)
        row = view.succ(u)
        for a in view.allow.get(u, ()):
            todo.extend(v for v in row.get(a, ()) if v not in seen)
    num = {u: i for i, u in enumerate(order)}
    target = problem.target
    lines = ["digraph winning {", "  rankdir=LR;", '  node [shape=box, fontsize=10];']
    for u in order:
        states = view.states_of(u)
        attrs = ', style=filled, fillcolor="#c8f0c8"' if states <= target else ""
        if u in view.initial:
            attrs += ", penwidth=2"
        lines.append(f'  n{num[u]} [label="{_label(problem, states)}"{attrs}];')
    for u in order:
        row = view.succ(u)
        for a in view.allow.get(u, ()):
            for v in row.get(a, ()):
                lab = names[a] or "τ"
                lines.append(f'  n{num[u]} -> n{num[v]} [label="{lab}"];')
    lines.append("}")
    from surecost.fileio import write_atomically

    write_atomically(path, "\n".join(lines), "\n")
    return len(order)


def run(args) -> int:
    from surecost.grammar.explicit import make_problem
    from surecost.grammar.properties import parse_property
    from surecost.progress import load_shown

    t0 = time.perf_counter()
    model = load_shown(args.model, args.const, not args.quiet and not args.json)
    prop = parse_property(args.prop or DEFAULT_PROP)
    problem = make_problem(model, prop)
    progress = _Progress(not args.quiet and not args.json)
    t1 = time.perf_counter()
    if args.engine == "explicit":
        from surecost.symbolic.explicit_win import solve_win

        result = solve_win(problem)
        view = _view_sets(result)
    else:
        from surecost.symbolic.winning import STATEWIN_MIN_STATES, solve_symbolic, to_result

        result = None
        if problem.n_states > STATEWIN_MIN_STATES:  # exact state-level rule (statewin.py)
            from surecost.symbolic.statewin import state_win

            result = state_win(problem)
        if result is not None:
            view = _View(list(result.supports), list(result.initial), result.win,
                         result.allow, result.succ.__getitem__, lambda u: u,
                         len(result.supports), True)
        else:
            sw = solve_symbolic(problem, args.time_limit, progress)
            view, result = _view_bdd(sw), (lambda: to_result(sw))
    progress.done()
    seconds = time.perf_counter() - t1
    limit_hit = not view.complete

    init_win = [u for u in view.initial if u in view.win]
    almost_sure = len(init_win) == len(view.initial)
    names = problem.actions
    allowed_sets = [sorted(names[a] for a in view.allow[u]) for u in init_win]
    allowed_initial = sorted(set().union(*map(set, allowed_sets))) if allowed_sets else []
    if getattr(args, "cert", None):  # the qualitative certificate (docs/certificate.md)
        from surecost.symbolic.certificate import write_certificate

        write_certificate(args.cert, problem, args.model, args.const,
                          result() if callable(result) else result)
    dot_nodes = _dot(problem, view, args.dot) if args.dot else None

    out = {
        "model": str(args.model),
        "property": prop.text or (args.prop or DEFAULT_PROP),
        "engine": args.engine,
        "almost_sure": almost_sure,
        "allowed_initial": allowed_initial,
        "initial_supports": len(view.initial),
        "supports": len(view.supports),
        "explored": view.explored,
        "winning_supports": len(view.win),
        "states": problem.n_states,
        "observations": problem.n_obs,
        "seconds": round(seconds, 6),
        "seconds_total": round(time.perf_counter() - t0, 6),
        "complete": view.complete,
    }
    state_level = getattr(result, "state_level", False)
    if state_level:
        out["state_level"] = True  # Win = {U ⊆ W_MDP}: supports not enumerated
        out["winning_states"] = len(result.w_states)
    if len(allowed_sets) > 1:
        out["allowed_by_initial_support"] = allowed_sets
    if dot_nodes is not None:
        out["dot"] = {"file": args.dot, "supports": dot_nodes}
    if args.json:
        print(json.dumps(out))
    else:
        verdict = "yes" if almost_sure else "no"
        if limit_hit and not almost_sure:
            verdict = "unknown (time limit: unexplored supports counted as losing)"
        print(f"{out['property']}: initial support almost-sure winning: {verdict}")
        if state_level:
            print(f"  belief supports: not enumerated (state-level rule: Win = all supports "
                  f"inside the {len(result.w_states)} almost-sure winning MDP states)")
        else:
            print(f"  belief supports: {view.explored} explored of {len(view.supports)} "
                  f"found, {len(view.win)} winning")
        shown = " ".join(f"[{a}]" for a in allowed_initial) if allowed_initial else "(none)"
        print(f"  Allow(initial) = {shown}")
        print(f"  {problem.n_states} states, {problem.n_obs} observations (target-refined), "
              f"{seconds:.3f}s ({args.engine})")
        for w in problem.warnings:
            print(f"  warning: {w}", file=sys.stderr)
        if dot_nodes is not None:
            print(f"  wrote {args.dot} ({dot_nodes} winning supports)")
    if limit_hit:
        if not args.json:
            print("surecost: time limit reached, exploration incomplete", file=sys.stderr)
        return EXIT_LIMIT
    return EXIT_OK
