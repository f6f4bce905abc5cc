"""``solve --method bounds``: certified two-sided bounds with FSC / sub-solution evidence.

The evidence is re-checked here with small exact verifiers written from the conditions in
``symbolic/evidence.py`` (not from ``symbolic/bounds.py``): the product-chain inequality
and graph check of the controller, and the sub-solution inequality at every point and
corner with the *full* sawtooth over all points.
"""

from __future__ import annotations

import sys
from fractions import Fraction as F
from pathlib import Path

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as hst

from surecost import api
from surecost.grammar.loader import load_model
from surecost.symbolic import bounds as B
from surecost.symbolic.bounds import bounds
from surecost.symbolic.chain import sound_win
from surecost.symbolic.explicit_win import solve_win

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_solve_core import fig3, grid, small_pomdps  # noqa: E402

MODELS = Path(__file__).resolve().parents[1] / "models"


# -- independent exact verifiers --------------------------------------------------------

def check_fsc(problem, fsc) -> F:
    """Verify the FSC conditions of evidence.py exactly; return Σ b0·x (the upper bound)."""
    target, obs = problem.target, problem.obs
    todo, seen = [], set()
    for _, b in problem.initial_beliefs:
        n = fsc.initial[obs[b[0][0]]]
        for s, _ in b:
            if (n, s) not in seen:
                seen.add((n, s))
                todo.append((n, s))
    succ = {}
    while todo:
        n, s = todo.pop()
        x = fsc.values[(n, s)]
        assert x >= 0
        if s in target:
            assert x == 0
            continue
        a = fsc.actions[n]
        assert a in problem.succ[s], "action not enabled"
        rhs = problem.cost[s][a]
        succ[(n, s)] = []
        for t, q in problem.succ[s][a]:
            m = fsc.next[n][obs[t]]
            rhs += q * fsc.values[(m, t)]
            succ[(n, s)].append((m, t))
            if (m, t) not in seen:
                seen.add((m, t))
                todo.append((m, t))
        assert x >= rhs, ((n, s), x, rhs)
    # graph check: every reachable pair reaches a target pair
    good = {p for p in seen if p[1] in target}
    changed = True
    while changed:
        changed = False
        for p, nxt in succ.items():
            if p not in good and any(q in good for q in nxt):
                good.add(p)
                changed = True
    assert good == seen, "some reachable pair never reaches the target"
    return sum((pz * sum(p * fsc.values[(fsc.initial[obs[b[0][0]]], s)] for s, p in b)
                for pz, b in problem.initial_beliefs), F(0))


def fib_alpha(sub, t: int, a: int) -> F:
    """α_a(t) of evidence.py: the listed value, else the corner (0 on targets)."""
    row = (sub.fib or {}).get(t)
    return row[a] if row is not None else sub.corners.get(t, F(0))


def fib_value(problem, sub, b: dict) -> F | None:
    """L_FIB(b) = min over the actions enabled in b of Σ b(s)·α_a(s); None without fib."""
    if not getattr(sub, "fib", None):
        return None
    acts = set.intersection(*(set(problem.enabled(s)) for s in b))
    return min(sum((p * fib_alpha(sub, s, a) for s, p in b.items()), F(0)) for a in acts)


def check_fib(problem, win, sub) -> None:
    """The FIB check of evidence.py at every state of a winning support, every enabled
    action: α_a(s) ≤ c(s,a) + Σ_z min_{a'} Σ_{t∈z∖T} δ(s,a,t)·α_{a'}(t)."""
    if not getattr(sub, "fib", None):
        return
    for s, row in sub.fib.items():
        assert s not in problem.target and tuple(sorted(row)) == problem.enabled(s)
    states = (set(win.w_states) if getattr(win, "state_level", False)
              else set().union(*win.win))
    for s in states - problem.target:
        for a in problem.enabled(s):
            parts: dict = {}
            for t, q in problem.succ[s][a]:
                if t not in problem.target:
                    parts.setdefault(problem.obs[t], []).append((t, q))
            rhs = problem.cost[s][a] + sum(
                min(sum(q * fib_alpha(sub, t, a2) for t, q in ts) for a2 in problem.enabled(ts[0][0]))
                for ts in parts.values())
            assert fib_alpha(sub, s, a) <= rhs, (s, a)


def saw(sub, b: dict, problem=None) -> F:
    """L_saw(b) from the formula in evidence.py (every point); with ``problem`` and a
    ``fib``: max(L_saw, L_FIB)(b)."""
    def lc(bel):
        return sum((p * sub.corners.get(s, F(0)) for s, p in bel.items()), F(0))

    base = lc(b)
    best = base
    for bi, vi in sub.points:
        lam = min(b.get(s, F(0)) / p for s, p in bi.items())
        best = max(best, base + lam * (vi - lc(bi)))
    f = None if problem is None else fib_value(problem, sub, b)
    return best if f is None else max(best, f)


def successors(problem, b: dict, a: int):
    cost = sum(p * problem.cost[s][a] for s, p in b.items())
    parts: dict[int, dict[int, F]] = {}
    for s, p in b.items():
        for t, q in problem.succ[s][a]:
            if t in problem.target:
                continue
            part = parts.setdefault(problem.obs[t], {})
            part[t] = part.get(t, F(0)) + p * q
    return cost, [(sum(part.values()), {t: x / sum(part.values()) for t, x in part.items()})
                  for part in parts.values()]


def point_acts(problem, win, u):
    """A(u) of evidence.py as the search checks it: Allow(u) for a listed support, else
    (a pruned point's support) every action enabled in all of u (⊇ the checker's A)."""
    if u in win.allow:
        return win.allow[u]
    return sorted(set.intersection(*(set(problem.enabled(s)) for s in u)))


def check_subsolution(problem, win, sub) -> F:
    """Verify v ≤ min_a [c + Σ P·L_saw(b^{a,z})] at points and corners (max(L_saw, L_FIB)
    and the FIB check with a ``fib``); return that value at b0."""
    check_fib(problem, win, sub)
    for s in problem.target:
        assert sub.corners.get(s, 0) == 0
    for bi, vi in sub.points:
        u = frozenset(bi)
        assert not u & problem.target and sum(bi.values()) == 1
        for a in point_acts(problem, win, u):
            c, kids = successors(problem, bi, a)
            assert vi <= c + sum(p * saw(sub, k, problem) for p, k in kids), (bi, vi, a)
    states = set().union(*win.win) - problem.target
    for s in states:
        for a in problem.enabled(s):  # every enabled action: stronger than any A ⊇ Allow
            c, kids = successors(problem, {s: F(1)}, a)
            assert sub.corners.get(s, F(0)) <= c + sum(p * saw(sub, k, problem) for p, k in kids)
    return sum((pz * saw(sub, dict(b), problem) for pz, b in problem.initial_beliefs), F(0))


def check_witnesses(problem, win, sub) -> int:
    """Verify v ≤ c + Σ P·L_j(b^{a,z}) at every point with the recorded witness j of (a, z)
    (L_j = Lc plus point j's sawtooth term, Lc alone without an entry; evidence.py).
    Return the number of successors valued by a witness point (or by L_FIB: j = -1)."""
    check_fib(problem, win, sub)
    if not sub.points:
        return 0
    assert sub.witness is not None and len(sub.witness) == len(sub.points)

    def lc(bel):
        return sum((p * sub.corners.get(s, F(0)) for s, p in bel.items()), F(0))

    used = 0
    for (bi, vi), wit in zip(sub.points, sub.witness):
        for a in point_acts(problem, win, frozenset(bi)):
            c, kids = successors(problem, bi, a)
            rhs = c
            for pz, k in kids:
                val = lc(k)
                j = wit.get((a, problem.obs[min(k)]))
                if j == -1:  # valued by L_FIB (SubSolution.FIB)
                    val = max(val, fib_value(problem, sub, k))
                    used += 1
                elif j is not None:
                    bj, vj = sub.points[j]
                    lam = min(k.get(s, F(0)) / p for s, p in bj.items())
                    val += max(F(0), lam * (vj - lc(bj)))
                    used += 1
                rhs += pz * val
            assert vi <= rhs, (bi, vi, a)
    return used


def _win(problem):
    return sound_win(problem, solve_win(problem))


# -- tests ------------------------------------------------------------------------------

def test_fig3_exact_both_ways():
    p = fig3()
    for closure in (True, False):
        r = bounds(p, _win(p), F(1, 100), "mult", time_limit=20, closure=closure)
        assert r.lower <= 2 <= r.upper and r.certified
        assert check_fsc(p, r.fsc) == r.upper
        assert check_subsolution(p, _win(p), r.subsolution) == r.lower


def test_grid_search_evidence_checks():
    p = grid()
    win = _win(p)
    r = bounds(p, win, F(1, 5), "mult", time_limit=30, closure=False)
    assert r.fsc is not None
    assert check_fsc(p, r.fsc) == r.upper
    # T_6 of the paper is a lower bound too; ours must not be below the MDP corner bound
    assert F(37, 10) < r.lower <= r.upper < F(44, 10)
    assert check_subsolution(p, win, r.subsolution) == r.lower
    check_witnesses(p, win, r.subsolution)
    assert r.certified == (r.upper - r.lower <= r.lower / 5)


def test_api_golden_models():
    for path, prop, gold in [
        ("fig3.prism", None, F(2)),
        ("cheese_small.prism", 'R{"unit"}min=? [F "goal"]', F(23, 5)),
        ("cheese_small.prism", 'R{"baseline2"}min=? [F "goal"]', F(36, 5)),
    ]:
        model = load_model(MODELS / path, None)
        res = api.solve(model, prop, epsilon=F(1, 100), method="bounds", time_limit=30)
        assert res.lower <= gold <= res.upper, (path, res.lower, res.upper)
        assert res.certified and res.method == "bounds"
        assert res.to_json()["method"] == "bounds"
        assert check_fsc(res.problem, res.fsc) == res.upper


def test_cheese_without_closure_contains_golden():
    model = load_model(MODELS / "cheese_small.prism", None)
    p = api.problem_of(model, 'R{"unit"}min=? [F "goal"]')
    win = _win(p)
    r = bounds(p, win, F(1, 100), "mult", time_limit=20, closure=False)
    assert r.lower <= F(23, 5) <= r.upper
    assert check_fsc(p, r.fsc) == r.upper


# 1 s searches: the exact Fraction re-check below is quadratic in the points, and 5 s of
# the faster search gave one CI draw so many points that the check ran for over 15 minutes
@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(small_pomdps())
def test_random_pomdps_bounds_and_paper_intersect(problem):
    win = _win(problem)
    assume(win.almost_sure)
    paper = api.solve(problem, epsilon=0, max_k=6)
    r = bounds(problem, win, F(1, 1000), "mult", time_limit=1, closure=False)
    assert r.lower <= r.upper
    assert max(r.lower, paper.lower) <= min(r.upper, paper.upper)
    if paper.iteration.closed is not None:  # exact optimum known
        assert r.lower <= paper.lower <= r.upper
    if r.fsc is not None:
        assert check_fsc(problem, r.fsc) == r.upper
    assert check_subsolution(problem, win, r.subsolution) == r.lower
    if r.subsolution.witness is not None:
        check_witnesses(problem, win, r.subsolution)
    full = api.solve(problem, epsilon=F(1, 1000), method="bounds", time_limit=1)
    assert max(full.lower, paper.lower) <= min(full.upper, paper.upper)


def test_time_limit_keeps_sound_bounds_and_cli_exit_3(tmp_path, capsys):
    p = grid()
    win = _win(p)
    r = bounds(p, win, F(1, 10**6), "mult", time_limit=2, closure=False)
    assert not r.certified and r.reason in ("time limit", "no progress")
    assert F(37, 10) < r.lower <= r.upper
    assert check_fsc(p, r.fsc) == r.upper
    assert r.history and all(h.lower <= h.upper for h in r.history)
    from surecost.cli import main

    code = main(["solve", str(MODELS / "grid4x3.prism"), "--prop", 'R{"unit"}min=? [F "goal"]',
                 "--method", "bounds", "--epsilon", "0.000001", "--time-limit", "2",
                 "--quiet"])
    assert code == 3
    line = capsys.readouterr().out.strip()  # a limit: not within ε, but nothing unproven
    assert "(gap not within ε: time limit; the bounds are still sound" in line, line


# -- the integer lower certification (symbolic/lowercert.py) -----------------------------

@settings(max_examples=60, deadline=None)
@given(hst.lists(hst.floats(1e-300, 1.0), min_size=1, max_size=6))
def test_belief_weights_keep_relative_precision(xs):
    """Rounding is relative per entry, so tiny entries keep their ratios (λ depends on them)."""
    from surecost.symbolic.lowercert import _weights

    ws = _weights(xs)
    assert all(w > 0 for w in ws)
    for i in range(len(xs)):
        for j in range(len(xs)):
            r = F(ws[i], ws[j]) / (F(xs[i]) / F(xs[j]))
            assert abs(r - 1) < F(1, 2 ** 29), (xs, i, j)


def _searched(problem, trials=30, depth=10):
    """A float search state (fixed number of short trials) and the exact corners."""
    import numpy as np

    from surecost.symbolic import bounds as B

    win = _win(problem)
    m = B._Model(problem, win)
    fv = B._float_corners(problem, B._winning_states(win, problem.target))
    corners, _ = B.exact_corners(problem, win, fv)
    fv = np.array([float(corners.get(s, 0)) for s in range(problem.n_states)])
    upper = B._Upper(m)
    upper.bottom = B._Bottom(m, win, upper, fv)
    from surecost.symbolic.bottom import class_supports, preload_arrays, support_controller

    got = support_controller(m, win, B._allowed_supports(m, win, None), fv, None)
    if got is None:
        got = support_controller(m, win, class_supports(m, win), fv, None)
    preload_arrays(upper.bottom, *got)
    lower = B._Lower(m, fv)
    search = B._Search(problem, win, m, lower, upper, 1e-6, "mult", max_depth=depth)
    for _ in range(trials):
        search.trial(search.roots[0][1], 1e-7)
    return win, m, corners, lower, search


def test_certified_lower_follows_the_float_lower():
    from surecost.symbolic.bounds import certify_lower

    p = grid()
    win, m, corners, lower, search = _searched(p)
    sub = certify_lower(p, win, m, corners, lower)
    assert sub.stats["kept"] == sub.stats["candidates"] > 20
    lo = sum((pz * sub.value(dict(b)) for pz, b in p.initial_beliefs), F(0))
    fl, _ = search.bounds()
    assert fl * (1 - 1e-6) <= lo <= fl  # rounded down by ~1e-7 only
    assert check_witnesses(p, win, sub) > 0
    assert check_subsolution(p, win, sub) == lo


def test_inflated_points_are_dropped_and_the_rest_still_checks():
    from surecost.symbolic.bounds import certify_lower

    p = grid()
    win, m, corners, lower, search = _searched(p)
    for z in lower.value:  # raise every other point by 30 %: those cannot pass
        for k in range(0, len(lower.value[z]), 2):
            lower.value[z][k] *= 1.3
    sub = certify_lower(p, win, m, corners, lower)
    assert 0 < sub.stats["kept"] < sub.stats["candidates"]
    check_witnesses(p, win, sub)
    lo = check_subsolution(p, win, sub)
    assert lo <= F(44, 10)  # still below the optimum's upper bound


def test_successor_caches_evicted_under_a_tiny_budget_keep_the_bounds_sound(monkeypatch):
    """With a 20 kB budget the search drops its successor caches (and the support intern
    table) again and again; the bounds stay certified around the cheese maze's 23/5."""
    monkeypatch.setattr(B._Model, "SUCC_CACHE_BYTES", 20_000)
    monkeypatch.setattr(B, "FIB", False)  # the FIB alone meets ε here: no search to evict
    seen = []
    real = B._Model.note_cached

    def spy(self, b, kids):
        real(self, b, kids)
        seen.append(self.evictions)

    monkeypatch.setattr(B._Model, "note_cached", spy)
    model = load_model(MODELS / "cheese_small.prism", None)
    p = api.problem_of(model, 'R{"unit"}min=? [F "goal"]')
    r = bounds(p, _win(p), F(1, 1000), "mult", time_limit=3, closure=False)
    assert seen and seen[-1] >= 3
    assert r.lower <= F(23, 5) <= r.upper < F(23, 5) * F(11, 10)
    assert check_fsc(p, r.fsc) == r.upper


# -- Algorithm 1's finite-horizon values as points (bounds._from_dag) --------------------

@settings(max_examples=30, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(small_pomdps(), hst.integers(1, 6))
def test_dag_values_are_a_sub_solution_at_least_t_k(problem, k):
    from surecost.symbolic.chain import solve_chain
    from surecost.symbolic.iteration import algorithm1

    win = _win(problem)
    assume(win.almost_sure)
    good = B._winning_states(win, problem.target)
    corners, _ = B.exact_corners(problem, win, B._float_corners(problem, good))
    it = algorithm1(problem, win, solve_chain(problem, win), F(0), max_k=k)
    sub = B._from_dag(problem, it, corners)
    tk = it.history[-1].T if it.history else F(0)  # it.lower is the closure's when closed
    if sub is None:  # only when T_k does not beat the corners at the roots
        lc = sum((pz * sum((p * corners.get(s, 0) for s, p in b), F(0))
                  for pz, b in problem.initial_beliefs), F(0))
        assert tk <= lc
        return
    assert check_subsolution(problem, win, sub) >= tk
    check_witnesses(problem, win, sub)


def test_bounds_meets_algorithm1_exact_values(tmp_path):
    """Where Algorithm 1 is exact (α_k = 0), ``bounds`` claims the exact value too, with a
    sub-solution (no DAG) that the checker accepts."""
    import json

    from surecost.checker.check import check_files
    from surecost.symbolic.certificate import build_certificate

    ext = Path(__file__).resolve().parents[2] / "shared" / "benchmarks" / "external"
    for path, prop, gold in [
        (ext / "stormpy" / "3x3grid.prism", 'Rmin=? [F "goal"]', F(23, 8)),
        (ext / "prism" / "prism-examples" / "pomdps" / "gridworld" / "4x4grid.prism",
         'Rmin=? [F "target"]', F(62, 15)),
    ]:
        model = load_model(path, None)
        res = api.solve(model, prop, method="bounds", time_limit=30)
        assert res.lower == gold == res.upper and res.certified, (path, res.lower, res.upper)
        cert = build_certificate(res.problem, str(path), None, res)
        assert "lower_dag" not in cert and cert["subsolution"]["points"]
        (tmp_path / "c.json").write_text(json.dumps(cert))
        assert check_files(path, tmp_path / "c.json").verdict == "VERIFIED", path
