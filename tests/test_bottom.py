"""``symbolic/bottom.py``: the vectorised bottom controllers and the exact FSC check.

Every controller the fast check accepts is re-verified with the independent exact
verifier of ``test_bounds_core`` (``check_fsc``, written from ``evidence.py``); mutated
controllers (missing next node, disabled action, values far too low, a pair that never
reaches T) must be rejected or repaired into valid evidence.
"""

from __future__ import annotations

import sys
from fractions import Fraction as F
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from surecost.grammar.explicit import make_problem, tabular
from surecost.grammar.properties import Property
from surecost.symbolic import bottom as BT
from surecost.symbolic.bounds import (_Bottom, _Lower, _Model, _Search, _Upper,
                                      _allowed_supports, _float_corners, _winning_states,
                                      certify_upper)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_bounds_core import _win, check_fsc  # noqa: E402
from test_solve_core import grid, small_pomdps  # noqa: E402


def _controller(problem, win):
    """Return (model, upper, init) with the class and support bottom controllers loaded."""
    m = _Model(problem, win)
    fv = _float_corners(problem, _winning_states(win, problem.target))
    up = _Upper(m)
    bot = _Bottom(m, win, up, fv)
    for sup in (BT.class_supports(m, win), _allowed_supports(m, win)):
        if sup is None:
            continue
        got = BT.support_controller(m, win, sup, fv, None)
        if got is not None:
            BT.preload_arrays(bot, *got)
    search = _Search(problem, win, m, _Lower(m, fv), up, 0.1, "mult")
    init = {}
    for _, b in search.roots:
        v, j = up.best(b)
        if j >= 0:
            init[b.z] = j
    return m, up, init, len(init) == len(search.roots)


def _agree(problem, hyp: bool = False):
    win = _win(problem)
    ok = all(u in win.win for u in win.initial)
    if hyp:
        assume(ok)
    assert ok
    m, up, init, full = _controller(problem, win)
    if not full:
        return None
    fast = certify_upper(problem, up.nodes, up.alpha, init, m)
    slow = certify_upper(problem, up.nodes, up.alpha, init)
    assert (fast is None) == (slow is None)
    if fast is not None:
        assert check_fsc(problem, fast) == fast.upper(problem)
        assert check_fsc(problem, slow) == slow.upper(problem)
    return m, up, init, fast


def test_grid_fast_check_matches_fraction_path():
    got = _agree(grid())
    assert got is not None and got[3] is not None
    m, up, init, fast = got
    # int64 and Python-integer arithmetic give the same exact values
    grid_problem = m.problem
    vals = BT.certify_fsc(grid_problem, m, up.nodes, up.alpha, init)
    lim, wrap = BT._LIM, BT._WRAP
    try:
        BT._LIM = 4  # D·X no longer "fits": the int64-residue path (_wrap_sweep)
        vals_wrap = BT.certify_fsc(grid_problem, m, up.nodes, up.alpha, init)
        BT._WRAP = False  # forces the object (Python int) path
        vals_obj = BT.certify_fsc(grid_problem, m, up.nodes, up.alpha, init)
    finally:
        BT._LIM, BT._WRAP = lim, wrap
    assert isinstance(vals, dict) and vals == vals_obj == vals_wrap


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.filter_too_much])
@given(small_pomdps())
def test_random_fast_check_matches_fraction_path(problem):
    _agree(problem, hyp=True)


def test_mutated_controllers_are_rejected_or_repaired():
    problem = grid()
    win = _win(problem)
    m, up, init, full = _controller(problem, win)
    assert full
    root = next(iter(init.values()))
    # 1. a missing next node on a reachable pair
    nodes = [(z, a, dict(nx)) for z, a, nx in up.nodes]
    z, a, nx = nodes[root]
    assert nx
    nx.pop(next(iter(nx)))
    assert BT.certify_fsc(problem, m, nodes, up.alpha, init) is False
    # 2. an action that is not enabled (an index past every action)
    nodes = [(z, a, dict(nx)) for z, a, nx in up.nodes]
    z, a, nx = nodes[root]
    bad_a = len(problem.actions)
    kit = BT.kit_of(m)
    kit.en.append(np.zeros(problem.n_states, dtype=bool))  # the unknown action: nowhere enabled
    try:
        nodes[root] = (z, bad_a, nx)
        assert BT.certify_fsc(problem, m, nodes, up.alpha, init) is False
    finally:
        kit.en.pop()
    # 3. values far too low: repaired upwards into valid evidence, or undecided
    low = [(np.zeros_like(al), bad) for al, bad in up.alpha]
    got = BT.certify_fsc(problem, m, up.nodes, low, init, sweeps=400)
    if isinstance(got, dict):
        fsc = certify_upper(problem, up.nodes, low, init, m)
        assert check_fsc(problem, fsc) == fsc.upper(problem)
    else:
        assert got is not False
    # 4. a pair that never reaches T: every node loops to the root's class node forever
    #    on a target-free self-loop (built on a two-state model)
    tr = {(0, "a"): {0: F(1)}, (0, "b"): {1: F(1)}, (1, "a"): {1: F(1)}, (1, "b"): {1: F(1)}}
    loop = make_problem(tabular(tr, [0, 1], {0: F(1)}, costs={(0, "a"): 1, (0, "b"): 1}),
                        Property("rmin", frozenset({1})))
    lw = _win(loop)
    lm = _Model(loop, lw)
    a_loop = loop.model.actions.index("a")
    z0 = loop.obs[0]
    nodes = [(z0, a_loop, {z0: 0})]
    alpha = [(np.array([5.0]), np.array([False]))]
    assert BT.certify_fsc(loop, lm, nodes, alpha, {z0: 0}) is False
    assert certify_upper(loop, nodes, alpha, {z0: 0}, lm) is None
    a_exit = loop.model.actions.index("b")
    nodes = [(z0, a_exit, {})]
    fsc = certify_upper(loop, nodes, [(np.array([1.0]), np.array([False]))], {z0: 0}, lm)
    assert fsc is not None and check_fsc(loop, fsc) == fsc.upper(loop)
    assert 1 <= fsc.upper(loop) < F(1001, 1000)  # the float value 1, rounded up
    # values below the exact value 1 are repaired up to it (one exact sweep)
    fsc = certify_upper(loop, nodes, [(np.array([0.5]), np.array([False]))], {z0: 0}, lm)
    assert fsc is not None and check_fsc(loop, fsc) == fsc.upper(loop) == 1


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 40), st.integers(0, 2 ** 31), st.sampled_from([10 ** 12, 2 ** 61 - 1, 999]))
def test_wrap_sweep_decides_exactly(n, seed, D):
    """``_wrap_sweep`` (int64 residues + a float locator) against Python integers: rows made
    tight to within less than 2^b (far below float resolution of terms near 2^100) pass
    unchanged; one unit more cost is a violation, repaired to exactly ⌈rhs/D⌉."""
    rng = np.random.default_rng(seed)
    b = 30
    deg = rng.integers(0, 6, size=n)
    src = np.repeat(np.arange(n), deg).astype(np.int64)
    dst = rng.integers(0, n, size=len(src)).astype(np.int64)
    q = np.zeros(len(src), dtype=np.int64)
    for p in range(n):  # integer probabilities D·δ of row p, summing to at most D
        sel = np.nonzero(src == p)[0]
        if len(sel):
            w = rng.random(len(sel) + 1)
            q[sel] = [int(x) for x in (w[:-1] / w.sum() * D)]
    X = rng.integers(1 << 38, 1 << 43, size=n).astype(np.int64)

    def gap(p, X, cint):  # D·X(p) − rhs(p), exact
        r = (int(cint[p]) << b) + sum(int(q[e]) * int(X[dst[e]]) for e in np.nonzero(src == p)[0])
        return D * int(X[p]) - r

    cint = np.array([min(1 << 60, max(0, gap(p, X, np.zeros(n, dtype=np.int64)) >> b))
                     for p in range(n)], dtype=np.int64)
    ok = [gap(p, X, cint) >= 0 for p in range(n)]
    got = BT._wrap_sweep(src, dst, q, cint, X.copy(), D, b, 50, None)
    if all(ok):
        assert got is not None and (got == X).all()
    # one more unit of cost at a row that is then violated
    p0 = int(rng.integers(0, n))
    c2 = cint.copy()
    c2[p0] += 1
    if gap(p0, X, c2) < 0:
        got = BT._wrap_sweep(src, dst, q, c2, X.copy(), D, b, 1, None)
        assert got is None  # one sweep repairs but cannot confirm
        got = BT._wrap_sweep(src, dst, q, c2, X.copy(), D, b, 200, None)
        if got is not None:
            assert all(gap(p, got, c2) >= 0 for p in range(n)) and (got >= X).all()
            assert got[p0] > X[p0]


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 30), st.lists(st.tuples(st.integers(0, 29), st.integers(0, 29)),
                                    max_size=80), st.sets(st.integers(0, 29), max_size=6))
def test_reach_back_is_backward_reachability(n, edges, start):
    from surecost.symbolic.bottom import _reach_back

    edges = [(a % n, b % n) for a, b in edges]
    src = np.array([a for a, _ in edges], dtype=np.int64)
    dst = np.array([b for _, b in edges], dtype=np.int64)
    st = np.zeros(n, dtype=bool)
    st[[s % n for s in start]] = True
    want = {s % n for s in start}  # fixpoint: a vertex with an edge into the set joins it
    grow = True
    while grow:
        new = {a for a, b in edges if b in want} - want
        grow = bool(new)
        want |= new
    got = _reach_back(n, src, dst, st)
    assert set(np.nonzero(got)[0].tolist()) == want
