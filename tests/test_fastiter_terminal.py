"""terminal="mdp": Algorithm 1 with leaves valued by exact fully observable corner values.

B^k(L0) must lie between T_k = B^k(0) and optCost (the exact closure when the belief MDP is
finite), grow with k, and the upper bounds must stay exact values of the strategy played.
"""

from __future__ import annotations

import sys
from fractions import Fraction as F
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings

sys.path.insert(0, str(Path(__file__).parent))
from test_fastiter import both  # noqa: E402
from test_solve_core import evaluate_strategy_json, grid, small_pomdps  # noqa: E402

from surecost import api  # noqa: E402
from surecost.symbolic.chain import solve_chain, sound_win  # noqa: E402
from surecost.symbolic.explicit_win import solve_win  # noqa: E402
from surecost.symbolic.iteration import algorithm1  # noqa: E402


def _runs(problem, k):
    win = sound_win(problem, solve_win(problem))
    if not win.almost_sure:
        return None
    chain = solve_chain(problem, win)
    zero = algorithm1(problem, win, chain, F(0), max_k=k, exact_closure=False)
    mdp = algorithm1(problem, win, chain, F(0), max_k=k, exact_closure=False, terminal="mdp")
    return win, chain, zero, mdp


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(small_pomdps())
def test_random_pomdps_mdp_leaves(problem):
    got = _runs(problem, 4)
    assume(got is not None)
    _, chain, zero, mdp = got
    assert mdp.terminal == "mdp" and zero.terminal == "zero"
    prev = F(0)
    for sz, sm in zip(zero.history, mdp.history):
        assert sz.T <= sm.T, (sz.k, sz.T, sm.T)  # B^k(L0) ≥ B^k(0)
        assert prev <= sm.T  # B(L0) ≥ L0: monotone in k
        prev = sm.T
        assert sm.T <= sm.upper_exact <= sm.upper_paper, sm
    assert evaluate_strategy_json(problem, mdp.strategy.to_json(), chain) == mdp.upper
    both(problem, max_k=4, exact_closure=False, terminal="mdp")  # engines agree
    exact = api.solve(problem, epsilon=0, max_k=10)
    if exact.iteration.closed is not None:  # optCost known exactly
        assert mdp.lower <= exact.lower == exact.upper <= mdp.upper


def test_grid_unit_numbers():
    _, _, zero, mdp = _runs(grid(), 6)
    assert [s.T for s in zero.history][5] == F(3183000576, 10 ** 9)
    ts = [s.T for s in mdp.history]
    assert ts == sorted(ts) and ts[0] > 3 * zero.history[0].T
    # Storm's belief-discretization lower bound is 3.7986 (model header); ours must not
    # claim more than the upper bound, and is far above T_6 = 3.183.
    assert 3.7 < float(ts[5]) < float(mdp.upper)


def test_grid_engines_agree():
    res = both(grid(True), max_k=6, exact_closure=False, terminal="mdp")
    assert res.terminal == "mdp"
    both(grid(), max_k=5, terminal="mdp")


def test_no_certificate_and_method_checks():
    from surecost.symbolic.certificate import build_certificate

    from surecost.grammar.loader import load_model

    path = Path(__file__).resolve().parents[1] / "models" / "grid4x3.prism"
    res = api.solve(load_model(path), 'R{"unit"}min=? [F "goal"]', max_k=2,
                    exact_closure=False, terminal="mdp")
    with pytest.raises(RuntimeError, match="terminal='mdp'"):
        build_certificate(res.problem, path, None, res)
    with pytest.raises(Exception, match="terminal"):
        api.solve(grid(), method="bounds", terminal="mdp")
    with pytest.raises(Exception, match="terminal"):
        api.solve(grid(), max_k=2, terminal="one")
