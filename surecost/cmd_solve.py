"""``surecost solve``: certified [lower, upper] on the optimal cost.

Method. ``--method bounds`` (the default, ``symbolic/bounds.py``) or ``--method paper``
(the paper's Algorithm 1 alone; the default when ``--max-k`` or ``--max-beliefs``, its
limits, is given: with ``bounds`` they are an error, not silently ignored).

Output. One line per property, e.g. ``Rmin=? [F "goal"] = 23/5 ≈ 4.6 (certified: …)``
or ``… ∈ [lower, upper] ≈ [..] (certified: criterion, 78 trials)`` (paper: ``k=…``, the
horizon), or ``(gap not within ε: time limit; the bounds are still sound)`` when a
limit stopped it first (exit 3; JSON ``"certified": false``). ``-v`` adds, for paper,
the table of k, T_k, α_k, the paper's bound T_k + α_k·U_allow and the exact value of
σ*_k, for bounds the table of the certified steps and the size of the evidence.
Progress goes to stderr (one line per k or per second; ``--quiet`` silences it).
``--json`` prints one JSON object (DESIGN §8: ``lower``, ``upper`` exact as
``"p/q"``/``"n"``/``"inf"``, the floats ``lower_float``/``upper_float`` (the string
``"inf"`` when infinite: strict JSON), ``almost_sure``, ``certified``, ``epsilon``,
``mode``, ``iterations``, ``seconds``, ``states``, ``observations``, ``supports``,
``winning_supports``, ``upper_paper``, ``history``…); with ``--props`` it prints
``{"results": [one object per property]}``.
A ``Pmax`` property is answered as a probability: ``Pmax=? [F "goal"] = 1`` or ``< 1``,
``Pmax>=1 [F "goal"]: true`` or ``false`` (whether the initial belief support is winning;
the JSON adds ``"answer"``: ``"1"``/``"<1"`` or true/false, null when a limit stopped
the analysis; ``lower``/``upper`` are then the zero-cost bounds, 0 or ``"inf"``).

Exit codes: 0 every property answered (also when the value is infinite), 2 bad input,
3 a limit (time, beliefs, horizon, Ctrl-C or SIGTERM) stopped some property — the best certified
bounds so far are printed first.

``--strategy FILE`` writes σ*_k as JSON (``iteration.Strategy.to_json``)::

    {"format": "surecost-strategy/1",
     "kind": "finite-then-allow" | "stationary",
     "k": k,
     "roots": [{"probability": "p/q", "belief": {state: "p/q"}, "node": id | "target" | "sigma_allow"}],
     "nodes": [{"id": n, "depth": d (null if stationary), "belief": {state: "p/q"},
                "action": "east",
                "children": [{"observation": name, "belief": {...},
                              "next": id | "target" | "sigma_allow"}]}],
     "sigma_allow": [{"support": [state, ...], "actions": [name, ...]}]}

Play it by starting at the root of the observed initial observation, playing the node's
action and following the child of the observation seen. ``"sigma_allow"`` means: from
now on play uniformly among ``sigma_allow[support].actions`` of the current belief
support (updating the support with each observation). A ``"stationary"`` strategy (the
reachable belief MDP was finite and solved exactly) never leaves the node graph.
With ``--method bounds`` the strategy is the one behind the upper bound: usually the
finite-state controller (``"kind": "fsc"``, ``iteration.FscStrategy``: nodes without
beliefs, ``"depth": null``, every child a node id, plus ``"upper"``, the certified value),
else σ*_k as above; ``surecost evaluate`` plays either exactly.
With ``--props`` the i-th property's strategy goes to ``FILE`` with ``.i`` before the
suffix.
"""

from __future__ import annotations

import json
import math
import sys
from fractions import Fraction
from pathlib import Path

from surecost.cli import EXIT_LIMIT, EXIT_OK
from surecost.fileio import write_atomically
from surecost.grammar.errors import ModelError
from surecost.progress import ProgressLine


def _props(args) -> list:
    """The properties to solve: ``--prop`` (a string), or every one of ``--props FILE``,
    all parsed before the first solve (grammar.properties.parse_properties_file: errors
    carry file:line:col)."""
    if getattr(args, "props", None):
        from surecost.grammar.properties import parse_properties_file

        return parse_properties_file(args.props)
    if args.prop is not None:  # its syntax now, not after a model build of minutes
        from surecost.grammar.properties import parse_property

        parse_property(args.prop)
    return [args.prop]


def _show(x) -> str:
    if x == math.inf:
        return "inf"
    x = Fraction(x)
    return str(x.numerator) if x.denominator == 1 else f"{x.numerator}/{x.denominator}"


def _short(x, width: int = 40) -> str:
    s = _show(x)
    return s if len(s) <= width else f"{float(x):.10g}"


def _approx(x) -> str:
    return "inf" if x == math.inf else f"{float(x):.6g}"


def _is_pmax(res) -> bool:
    return getattr(res.problem.prop, "kind", "rmin") == "pmax1"


def _pmax_answer(res):
    """The answer to a ``Pmax`` property (kind ``pmax1``): for ``Pmax>=1`` True/False, for
    ``Pmax=?`` "1" or "<1" (surecost decides only whether the maximum is 1, DESIGN §3);
    None when undecided (a limit stopped the almost-sure analysis). Not a ``Pmax``: None."""
    if not _is_pmax(res) or not (res.almost_sure or res.certified):
        return None
    if not res.problem.prop.query:
        return bool(res.almost_sure)
    return "1" if res.almost_sure else "<1"


def _line(text: str, res) -> str:
    if _is_pmax(res):  # a probability, not a cost
        ans = _pmax_answer(res)
        why = ("the initial belief support is winning: a strategy reaches the target "
               "almost surely" if res.almost_sure else "the initial belief support is not "
               "winning: no strategy reaches the target almost surely")
        if ans is None:
            return f"{text}: unknown ({res.reason})"
        if isinstance(ans, bool):
            return f"{text}: {'true' if ans else 'false'} (certified: {why})"
        return f"{text} {'=' if ans == '1' else '<'} 1 (certified: {why})"
    if res.certified:
        tag = f"certified: {res.criterion}" if res.criterion else "certified"
    else:  # the criterion is not met; what is printed is still proven (--cert checks it)
        tag = f"gap not within ε: {res.reason}; the bounds are still sound"
    if res.method == "paper":
        tag += f", k={res.k}"
    elif res.k:
        tag += f", {res.k} trial{'s' if res.k != 1 else ''}"
    if res.lower == res.upper:
        return f"{text} = {_short(res.lower)} ≈ {_approx(res.lower)} ({tag})"
    return (f"{text} ∈ [{_short(res.lower)}, {_short(res.upper)}] ≈ "
            f"[{_approx(res.lower)}, {_approx(res.upper)}] ({tag})")


def _table(res) -> str:
    rows = [("k", "T_k", "alpha_k", "T_k+alpha_k*U_allow", "Val(sigma*_k)", "beliefs", "s")]
    for st in res.history:
        rows.append((str(st.k), f"{float(st.T):.10g}", f"{float(st.alpha):.6g}",
                     f"{float(st.upper_paper):.10g}", f"{float(st.upper_exact):.10g}",
                     str(st.beliefs), f"{st.seconds:.3f}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    if res.chain is not None:
        lines.append(f"U_allow = {_approx(res.chain.u_allow)} over {len(res.chain.pairs)} "
                     f"chain states; sigma_allow analysis {res.seconds_win:.4f}s, "
                     f"chain {res.seconds_chain:.4f}s")
    return "\n".join(lines)


def _bounds_table(res) -> str:
    """``-v`` with --method bounds: the certified steps (the search's float steps are on
    the progress line only), then the sizes of the evidence behind the bounds."""
    rows = [("trials", "lower", "upper", "gap %", "points", "nodes", "s")]
    for st in res.history:
        if not st.certified:
            continue
        rel = f"{100 * st.gap / st.lower:.3g}" if st.lower > 0 else "inf"
        rows.append((str(st.k), f"{st.lower:.10g}", f"{st.upper:.10g}", rel, str(st.points),
                     str(st.nodes), f"{st.seconds:.3f}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    ev = res.evidence()
    lat = ev["lattice_points"]
    lines.append(f"evidence: {ev['points']} sub-solution points"
                 f"{' + FIB' if ev['fib'] else ''}"
                 f"{f' + {lat} lattice points' if lat else ''}, "
                 f"{ev['controller_nodes']} controller nodes; "
                 f"almost-sure analysis {res.seconds_win:.4f}s")
    return "\n".join(lines)


class _Progress(ProgressLine):

    def note(self, msg: str) -> None:
        """A one-off message (e.g. what Ctrl-C does now), shown even with progress off."""
        self.done()
        print(f"surecost: {msg}", file=sys.stderr, flush=True)

    def __call__(self, st) -> None:
        if not self.enabled:
            return
        if getattr(st, "stage", ""):  # a stage of --method bounds with its own message
            got = "".join(f" {n}={x:.8g}" for n, x in (("lower", st.lower), ("upper", st.upper))
                          if 0 < x < float("inf"))
            msg = f"{st.stage};{' certified' + got if got else ''} {st.seconds:.2f}s"
        elif hasattr(st, "gap"):  # --method bounds (symbolic/bounds.py)
            rel = st.gap / st.lower if st.lower > 0 else float("inf")
            msg = (f"trials={st.k} lower={st.lower:.8g} upper={st.upper:.8g} "
                   f"gap={st.gap:.4g} ({100 * rel:.3g}%) points={st.points} "
                   f"nodes={st.nodes} {'certified' if st.certified else 'search'} "
                   f"{st.seconds:.2f}s")
        else:
            msg = (f"k={st.k} T_k={float(st.T):.8g} alpha_k={float(st.alpha):.4g} "
                   f"upper={float(st.upper_exact):.8g} (paper {float(st.upper_paper):.6g}) "
                   f"beliefs={st.beliefs} {st.seconds:.2f}s")
        self.show(msg)


def _strategy_path(base: str, i: int, n: int) -> Path:
    p = Path(base)
    return p if n == 1 else p.with_name(f"{p.stem}.{i}{p.suffix}")


def _method(args) -> str:
    """``--method``, by default ``bounds``; ``paper`` when Algorithm 1's own limits
    (``--max-k``, ``--max-beliefs``) are given (api.solve refuses them with bounds)."""
    if args.method is None:
        return "paper" if args.max_k is not None or args.max_beliefs is not None else "bounds"
    return args.method


def run(args) -> int:
    from surecost import api
    from surecost.progress import load_shown

    if args.epsilon is not None and args.epsilon < 0:
        raise ModelError(f"--epsilon must be non-negative, got {args.epsilon}", "--epsilon")
    method = _method(args)
    props = _props(args)
    model = load_shown(args.model, args.const, not args.quiet)
    # Every property is fixed on the model before the first solve, so an unknown label or
    # reward structure in the third property is reported before minutes go into the first.
    todo = ([(api.problem_of(model, t), None) for t in props] if len(props) > 1
            else [(model, props[0])])
    quiet = args.quiet
    results = []
    code = EXIT_OK
    for i, (text, (what, prop)) in enumerate(zip(props, todo)):
        prog = _Progress(not quiet)
        try:
            res = api.solve(what, prop, epsilon=args.epsilon, mode=args.mode,
                            method=method, time_limit=args.time_limit,
                            max_beliefs=args.max_beliefs, max_k=args.max_k, progress=prog,
                            jobs=getattr(args, "jobs", 1))
        finally:
            prog.done()
        results.append(res)
        if not res.certified:
            code = EXIT_LIMIT
        shown = getattr(res.problem.prop, "text", "") or (text or "Rmin=? [F \"goal\"]")
        if args.strategy and res.strategy is not None:
            path = _strategy_path(args.strategy, i, len(props))
            write_atomically(path, json.dumps(res.strategy.to_json(), indent=1), "\n")
        elif args.strategy:  # asked for, but nothing achieves a finite upper bound here
            print(f"surecost: warning: no strategy written for {shown}: "
                  + ("no strategy reaches the target almost surely" if res.upper == math.inf
                     else "the upper bound's strategy has no JSON form"), file=sys.stderr)
        if getattr(args, "cert", None):
            from surecost.symbolic import certificate

            certificate.write(res, args.cert if len(props) == 1
                              else str(_strategy_path(args.cert, i, len(props))), args)
        if not args.json:
            print(_line(shown, res))
            if args.verbose and res.almost_sure:
                print(_table(res) if res.method == "paper" else _bounds_table(res))
            for w in res.problem.warnings:
                if not quiet:
                    print(f"surecost: warning: {w}", file=sys.stderr)
            sys.stdout.flush()
        if res.reason == "interrupted":
            break
    if args.json:
        objs = [r.to_json() for r in results]
        for r, o in zip(results, objs):
            if _is_pmax(r):
                o["answer"] = _pmax_answer(r)  # the probability's answer (lower/upper: costs 0)
        print(json.dumps(objs[0] if len(props) == 1 else {"results": objs}, indent=1))
    return code
