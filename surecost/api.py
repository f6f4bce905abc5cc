"""The Python API: solve a property on a model, or run the almost-sure analysis alone.

    import surecost
    model = surecost.load("models/cheese_small.prism")
    res = surecost.solve(model, 'Rmin=? [F "goal"]', epsilon=0.1, mode="mult")
    res.lower, res.upper        # exact Fractions, or math.inf
    res.history[-1].alpha       # α_k of the last horizon, exact
    res.strategy.to_json()      # σ*_k (finite DAG, then σ_allow by support)

The CLI (``surecost solve``) is a thin layer over :func:`solve`.

What is certified. ``lower ≤ optCost ≤ upper`` always holds for the returned values
(exact rationals): lower is T_k (paper Lemma upper3(1)), upper the exact value of an
almost-sure winning strategy (σ*_k, or the stationary optimum when the reachable belief
MDP is finite and solved exactly). ``certified`` says the stopping criterion was met
(or lower = upper); on a limit the bounds are still sound, only wider.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

from surecost.grammar.errors import ModelError
from surecost.grammar.explicit import ExplicitPOMDP, Problem, make_problem
from surecost.grammar.properties import DEFAULT_PROPERTY, Property, parse_property


def _as_property(prop, model=None):
    if prop is None:
        prop = DEFAULT_PROPERTY
    if isinstance(prop, Property):
        return prop
    if isinstance(prop, str):
        return parse_property(prop)
    raise TypeError(f"prop must be a string or a Property, not {type(prop).__name__}")


def problem_of(model_or_problem, prop=None, constants=None) -> Problem:
    """Return the :class:`Problem` for a Problem, an ExplicitPOMDP or a model path."""
    if isinstance(model_or_problem, Problem):
        if prop is not None:
            return make_problem(model_or_problem.model, _as_property(prop))
        return model_or_problem
    if isinstance(model_or_problem, (str, Path)):
        from surecost.grammar.loader import load_model

        model_or_problem = load_model(model_or_problem, constants)
    if isinstance(model_or_problem, ExplicitPOMDP):
        return make_problem(model_or_problem, _as_property(prop))
    raise TypeError(f"cannot solve a {type(model_or_problem).__name__}")


def winning(model_or_problem, prop=None, engine: str = "auto", time_limit=None):
    """Return the almost-sure analysis (a ``WinResult``: Win, Allow, ranks) of the property.

    ``engine``: ``"bdd"`` (H3's symbolic engine), ``"explicit"`` (plain sets) or
    ``"auto"`` (explicit sets for small models, where they are faster; else BDDs).
    On models over 2000 states ``bdd``/``auto`` first try the exact state-level rule
    (``symbolic/statewin.py``): then Win is lazy (``U in win``, ``win.allow[U]``), not listed.
    """
    problem = problem_of(model_or_problem, prop)
    return _win(problem, engine, time_limit)


def _win(problem: Problem, engine: str, time_limit=None):
    if engine == "auto":
        # explicit sets win on tiny models; BDDs from a few hundred states (Hallway, 839
        # states: 61 s explicit vs 6.6 s BDD, benchmarks/RESULTS.md)
        engine = "explicit" if problem.n_states <= 200 else "bdd"
    if engine == "bdd":
        try:
            from surecost.symbolic.winning import analyze
        except ImportError:
            engine = "explicit"
        else:
            return analyze(problem, engine="bdd", time_limit=time_limit)
    if engine != "explicit":
        raise ValueError(f"unknown engine {engine!r} (auto, bdd, explicit)")
    from surecost.symbolic.explicit_win import solve_win

    return solve_win(problem)


def _bounds_state_win(problem: Problem, engine: str):
    """The state-level Win (``statewin.py``) for ``--method bounds`` on models the BDD
    engine would explore, when every non-target state is winning: then no support needs
    to be listed (the class and anchor controllers work on full observation classes, and
    bounds certificates carry the ``state_win`` block). Noisy Hallway: 0.1 s instead of
    about 5 s of support exploration inside the time limit. None otherwise."""
    from surecost.symbolic import winning

    if engine == "explicit" or problem.n_states <= 200 or \
            problem.n_states > winning.STATEWIN_MIN_STATES:
        return None  # tiny models: supports are cheap; big ones: analyze() tries it anyway
    from surecost.symbolic.statewin import state_win

    got = state_win(problem)
    if got is None or not set(range(problem.n_states)) - set(problem.target) <= got.w_states:
        return None
    return got


def _f(x):
    """Float for JSON; ∞ as the string "inf" (strict JSON has no Infinity)."""
    return "inf" if x == math.inf else float(x)


def _q(x) -> str:
    if x == math.inf:
        return "inf"
    x = Fraction(x)
    return str(x.numerator) if x.denominator == 1 else f"{x.numerator}/{x.denominator}"


@dataclass
class SolveResult:
    """Certified bounds on optCost for one property (exact; ``math.inf`` when infinite).

    * ``lower``/``upper``: the bounds; ``upper_paper``: the paper's T_k + α_k·U_allow
      at the last k (None when no iteration ran).
    * ``history``: one ``iteration.Step`` per k (T_k, α_k, both upper bounds, beliefs,
      seconds).
    * ``strategy``: ``iteration.Strategy`` achieving ``upper`` (None when infinite).
    * ``win``: the ``WinResult``; ``chain``: ``chain.ChainResult`` (T_allow per pair,
      U_allow); ``iteration``: ``iteration.IterationResult`` (its ``dag`` is the
      finite-horizon belief DAG with chosen actions and values, its ``closed`` the exact
      solution of a finite belief MDP) — what certificates are built from.
    * ``certified``: the stopping criterion held (or lower = upper); ``criterion``
      which one; ``reason``: why the run ended ("criterion met", "exact",
      "not almost surely reachable", "time limit", "belief limit", "horizon limit",
      "interrupted").
    """

    problem: Problem
    lower: Fraction | float
    upper: Fraction | float
    almost_sure: bool
    certified: bool
    reason: str
    criterion: str | None
    epsilon: Fraction
    mode: str
    method: str
    history: list = field(default_factory=list)
    strategy: object = None
    win: object = None
    chain: object = None
    iteration: object = None
    upper_paper: Fraction | None = None
    seconds: float = 0.0
    seconds_win: float = 0.0
    seconds_chain: float = 0.0

    @property
    def k(self) -> int:
        return self.history[-1].k if self.history else 0

    @property
    def u_allow(self):
        return None if self.chain is None else self.chain.u_allow

    @property
    def limit_hit(self) -> bool:
        return not self.certified

    def to_json(self) -> dict:
        """Return the ``solve --json`` object (DESIGN §8)."""
        p = self.problem
        win = self.win
        return {
            "property": getattr(p.prop, "text", "") or "",
            "lower": _q(self.lower),
            "upper": _q(self.upper),
            "lower_float": _f(self.lower),
            "upper_float": _f(self.upper),
            "upper_paper": None if self.upper_paper is None else _q(self.upper_paper),
            "upper_paper_float": None if self.upper_paper is None else float(self.upper_paper),
            "u_allow": None if self.chain is None else _q(self.chain.u_allow),
            "u_allow_float": None if self.chain is None else float(self.chain.u_allow),
            "almost_sure": self.almost_sure,
            "certified": self.certified,
            "criterion": self.criterion,
            "reason": self.reason,
            "epsilon": float(self.epsilon),
            "mode": self.mode,
            "method": self.method,
            "iterations": self.k,
            "seconds": round(self.seconds, 6),
            "seconds_win": round(self.seconds_win, 6),
            "seconds_chain": round(self.seconds_chain, 6),
            "states": p.n_states,
            "actions": len(p.actions),
            "observations": p.n_obs,
            "supports": len(win.supports) if win is not None else 0,
            "winning_supports": len(win.win) if win is not None else 0,
            "beliefs": self.history[-1].beliefs if self.history else 0,
            "history": [s.as_dict() for s in self.history],
            "evidence": self.evidence(),
        }

    def evidence(self) -> dict | None:
        """What backs the bounds of ``--method bounds`` (None for ``paper``): sawtooth
        points, whether a FIB block is there, product-lattice points, controller nodes."""
        sub, fsc = getattr(self, "subsolution", None), getattr(self, "fsc", None)
        if self.method != "bounds":
            return None
        lat = getattr(sub, "lattice", None)
        return {"points": len(sub.points) if sub is not None else 0,
                "fib": bool(sub is not None and sub.fib),
                "lattice_points": len(lat.points) if lat is not None else 0,
                "controller_nodes": len(fsc.actions) if fsc is not None else 0}


def _eps(epsilon) -> Fraction:
    e = Fraction(str(epsilon)) if isinstance(epsilon, float) else Fraction(epsilon)
    if e < 0:
        raise ModelError(f"epsilon must be non-negative, got {epsilon}", "--epsilon")
    return e


def _consistent(res: SolveResult) -> SolveResult:
    """Refuse to report a crossed interval: lower > upper means a solver bug, not a result."""
    if res.lower > res.upper:
        raise RuntimeError(f"internal error: lower {res.lower} > upper {res.upper}; "
                           "please report this model")
    return res


def _bounds_strategy(res):
    """The strategy achieving a ``--method bounds`` upper bound: the FSC, or σ*_k when the
    upper bound is its value (None when the upper bound is ∞)."""
    from surecost.symbolic.iteration import FscStrategy

    fsc = getattr(res, "fsc", None)
    if fsc is not None and res.upper != math.inf and fsc.upper(res.problem) == res.upper:
        return FscStrategy(res.problem, fsc)
    it = res.iteration
    if it is not None and getattr(it, "upper", None) == res.upper:
        return it.strategy
    return None


def solve(model_or_problem, prop=None, epsilon=0.1, mode: str = "mult",
          method: str = "paper", time_limit: float | None = None,
          max_beliefs: int | None = None, max_k: int | None = None, progress=None,
          engine: str = "auto", constants=None, exact_closure: bool = True,
          terminal: str = "zero", jobs: int = 1) -> SolveResult:
    """Bound optCost of ``prop`` on a model with the paper's Algorithm 1, exactly.

    1. Almost-sure analysis: Win, Allow (paper §4.2). If an initial support is not in
       Win, optCost = ∞ (lower = upper = ∞, certified).
    2. The chain G↾σ_allow: T_allow(s, U) and U_allow by exact linear solves (§4.4).
    3. k = 1, 2, …: T_k, α_k, σ*_k (§4.3) until α_k·U_allow ≤ ε (mode "add") or
       ≤ ε·T_k ("mult"), the exact Val(σ*_k) meets the same rule, the belief MDP turns
       out finite and is solved exactly, or a limit (time, beliefs, k, Ctrl-C) is hit.

    ``progress(step)`` is called after every k with an ``iteration.Step``.
    ``jobs`` (method "bounds" only): processes for the point search; the jobs − 1 extra
    ones search for lower-bound points only and share them (``symbolic/parallel.py``);
    1 (default): one process. More than the machine's cores does not help.
    ``terminal="mdp"`` (method "paper" only) values the horizon-k leaves by exact
    fully observable corner values instead of 0 (``iteration.algorithm1``): a higher
    lower bound, no certificate.
    """
    from surecost.symbolic.chain import ChainTooLarge, solve_chain
    from surecost.symbolic.iteration import algorithm1

    if mode not in ("mult", "add"):
        raise ModelError(f"unknown mode {mode!r} (mult, add)", "--mode")
    if method not in ("paper", "bounds"):
        raise ModelError(f"unknown method {method!r} (paper, bounds)", "--method")
    if not isinstance(jobs, int) or jobs < 1:
        raise ModelError(f"jobs must be a positive integer, not {jobs!r}", "--jobs")
    if jobs > 1 and method != "bounds":
        raise ModelError(f"--jobs {jobs} needs --method bounds (the paper's iteration runs "
                         "in one process)", "--jobs")
    if method == "bounds" and (max_k is not None or max_beliefs is not None):
        flag = "--max-k" if max_k is not None else "--max-beliefs"
        raise ModelError("this limit is Algorithm 1's (--method paper); --method bounds stops "
                         "by --epsilon and --time-limit", flag)
    if terminal not in ("zero", "mdp") or (terminal != "zero" and method != "paper"):
        raise ModelError(f"terminal {terminal!r}: 'zero', or 'mdp' with method 'paper'",
                         "terminal")
    eps = _eps(epsilon)
    start = time.monotonic()
    problem = problem_of(model_or_problem, prop, constants)
    t0 = time.monotonic()
    win = _bounds_state_win(problem, engine) if method == "bounds" else None
    if win is None:
        win = _win(problem, engine, time_limit)
    t_win = time.monotonic() - t0
    base = dict(problem=problem, epsilon=eps, mode=mode, method=method, win=win,
                seconds_win=t_win)
    if not win.almost_sure:
        if not win.complete:
            return SolveResult(lower=Fraction(0), upper=math.inf, almost_sure=False,
                               certified=False, reason="time limit",
                               criterion=None, seconds=time.monotonic() - start, **base)
        return SolveResult(lower=math.inf, upper=math.inf, almost_sure=False,
                           certified=True, reason="not almost surely reachable",
                           criterion="initial support not in Win: optCost = ∞",
                           seconds=time.monotonic() - start, **base)
    if method == "bounds":  # point-based search with FSC / sub-solution evidence (H8)
        from surecost.symbolic.bounds import solve_result

        res = solve_result(SolveResult, problem, win, eps, mode, time_limit, progress, start,
                           base, jobs=jobs)
        res.strategy = _bounds_strategy(res)
        return _consistent(res)
    t0 = time.monotonic()
    try:  # a state-level Win (statewin.py) comes fast; the pair chain may be huge
        chain = solve_chain(problem, win,
                            deadline=None if time_limit is None else start + time_limit)
    except (TimeoutError, KeyboardInterrupt, ChainTooLarge) as e:
        reason = ("time limit" if isinstance(e, TimeoutError) else
                  "interrupted" if isinstance(e, KeyboardInterrupt) else str(e))
        return SolveResult(lower=Fraction(0), upper=math.inf, almost_sure=True,
                           certified=False, reason=reason, criterion=None,
                           seconds=time.monotonic() - start,
                           seconds_chain=time.monotonic() - t0, **base)
    t_chain = time.monotonic() - t0
    it = algorithm1(problem, win, chain, eps, mode, time_limit=time_limit,
                    max_beliefs=max_beliefs, max_k=max_k, progress=progress, start=start,
                    exact_closure=exact_closure, terminal=terminal)
    return SolveResult(lower=it.lower, upper=it.upper, almost_sure=True,
                       certified=it.certified, reason=it.reason, criterion=it.criterion,
                       history=it.history, strategy=it.strategy, chain=chain,
                       iteration=it, upper_paper=it.upper_paper,
                       seconds=time.monotonic() - start, seconds_chain=t_chain, **base)
