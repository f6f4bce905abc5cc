"""``bottom.fsc_pairs_cached`` / ``certify_fsc(cache=...)``: the upper check through a
:class:`PairCache` (rows of unchanged nodes re-used) must give exactly the full check's
chain and verdict, for controllers that grow and get re-pointed between checks."""

from __future__ import annotations

import random
import sys
from fractions import Fraction as F
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from surecost.grammar.explicit import make_problem, tabular
from surecost.grammar.properties import Property
from surecost.symbolic import bottom as BT
from surecost.symbolic.bounds import _Model, certify_upper

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_bottom import _controller  # noqa: E402
from test_bounds_core import _win, check_fsc  # noqa: E402
from test_solve_core import grid, small_pomdps  # noqa: E402


def _init_pairs(problem, init):
    out = []
    for _, bel in problem.initial_beliefs:
        z = problem.obs[bel[0][0]]
        if z in init:
            out.extend((init[z], s) for s, _ in bel)
    return out


def _rows(keys, src, dst, q):
    """The chain as a set of (pair key, successor key, D·δ) with multiplicity."""
    return sorted(zip(keys[src].tolist(), keys[dst].tolist(), [int(v) for v in q]))


def _same_chain(kit, nodes, init, cache):
    ip = _init_pairs(kit.problem, init)
    full = BT.fsc_pairs(kit, nodes, ip, None, qint=True)
    inc = BT.fsc_pairs_cached(kit, nodes, ip, None, cache)
    assert (full is None) == (inc is None)
    if full is None:
        return
    keys, si, dst, qi, _, exitp, _ = full
    k2, s2, d2, q2, e2, _ = inc
    assert np.array_equal(keys, k2)
    assert np.all(np.diff(s2) >= 0)  # rows sorted by source
    assert _rows(keys, si, dst, qi) == _rows(k2, s2, d2, q2)
    assert np.array_equal(exitp, e2)


def _mutate(rng: random.Random, problem, nodes: list, alpha: list, init: dict):
    """One random change: re-point a next entry, change an action, add a node (copy
    with one entry re-pointed), drop a next entry, or move the initial node."""
    by_z: dict = {}
    for i, (z, _, _) in enumerate(nodes):
        by_z.setdefault(z, []).append(i)
    i = rng.randrange(len(nodes))
    z, a, nxt = nodes[i]
    op = rng.choice(["point", "point", "point", "act", "add", "add", "drop", "init"])
    if op == "point" and nxt:
        z2 = rng.choice(sorted(nxt))
        if z2 in by_z:
            nodes[i] = (z, a, {**nxt, z2: rng.choice(by_z[z2])})
    elif op == "act":
        nodes[i] = (z, rng.randrange(len(problem.actions)), dict(nxt))
    elif op == "add":
        nx2 = dict(nxt)
        if nx2:
            z2 = rng.choice(sorted(nx2))
            if z2 in by_z:
                nx2[z2] = rng.choice(by_z[z2])
        nodes.append((z, a, nx2))
        alpha.append(alpha[i])
    elif op == "drop" and nxt and rng.random() < 0.3:
        nx2 = dict(nxt)
        nx2.pop(rng.choice(sorted(nx2)))
        nodes[i] = (z, a, nx2)
    elif op == "init" and init:
        z0 = rng.choice(sorted(init))
        if by_z.get(z0):
            init[z0] = rng.choice(by_z[z0])


def _walk(problem, seed: int, steps: int = 12, hyp: bool = False):
    win = _win(problem)
    ok = all(u in win.win for u in win.initial)
    if hyp:
        assume(ok)
    m, up, init, full = _controller(problem, win)
    if hyp:
        assume(full)
    kit = BT.kit_of(m)
    if not kit.intok:
        return 0
    rng = random.Random(seed)
    nodes = [(z, a, dict(nx)) for z, a, nx in up.nodes]
    alpha = list(up.alpha)
    init = dict(init)
    cache = BT.PairCache()
    accepted = 0
    for _ in range(steps):
        _same_chain(kit, nodes, init, BT.PairCache() if rng.random() < 0.2 else cache)
        got_inc = BT.certify_fsc(problem, m, nodes, alpha, init, cache=cache)
        got_full = BT.certify_fsc(problem, m, nodes, alpha, init)
        assert got_inc == got_full
        if isinstance(got_inc, dict):
            accepted += 1
            fsc = certify_upper(problem, nodes, alpha, init, m, cache=cache)
            assert check_fsc(problem, fsc) == fsc.upper(problem)
        for _ in range(rng.randrange(1, 4)):
            _mutate(rng, problem, nodes, alpha, init)
    return accepted


def test_grid_walks_agree_with_the_full_check():
    problem = grid()
    acc = sum(_walk(problem, seed) for seed in range(6))
    assert acc > 0  # some controllers on the way pass (the check is not vacuous)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.filter_too_much])
@given(small_pomdps(), st.integers(0, 10**6))
def test_random_walks_agree_with_the_full_check(problem, seed):
    _walk(problem, seed, steps=8, hyp=True)


def _loop_model():
    """State 0 (observation z0) loops under "a" (cost 1) or exits to the target 1 under "b"."""
    tr = {(0, "a"): {0: F(1)}, (0, "b"): {1: F(1)}, (1, "a"): {1: F(1)}, (1, "b"): {1: F(1)}}
    loop = make_problem(tabular(tr, [0, 1], {0: F(1)}, costs={(0, "a"): 1, (0, "b"): 1}),
                        Property("rmin", frozenset({1})))
    return loop, _Model(loop, _win(loop))


def test_repointed_nodes_are_caught():
    loop, lm = _loop_model()
    a, b = loop.model.actions.index("a"), loop.model.actions.index("b")
    z0 = loop.obs[0]
    kit = BT.kit_of(lm)
    alpha = [(np.array([2.0]), np.array([False])), (np.array([1.0]), np.array([False])),
             (np.array([5.0]), np.array([False]))]
    # node 0 waits one step, node 1 exits, node 2 loops forever
    nodes = [(z0, a, {z0: 1}), (z0, b, {}), (z0, a, {z0: 2})]
    cache = BT.PairCache()
    got = BT.certify_fsc(loop, lm, nodes, alpha, {z0: 0}, cache=cache)
    assert got == BT.certify_fsc(loop, lm, nodes, alpha, {z0: 0})
    assert set(got) == {(0, 0), (1, 0)} and got[(0, 0)] >= 2 and got[(1, 0)] >= 1
    # 1. the initial node re-pointed into the loop: must be rejected (the cached row of
    #    node 0 went to node 1)
    bad = [(z0, a, {z0: 2}), nodes[1], nodes[2]]
    assert BT.certify_fsc(loop, lm, bad, alpha, {z0: 0}, cache=cache) is False
    assert cache.stats["incremental"] == 1
    # 2. back, then the successor's node re-pointed (node 0 unchanged, its successor pair
    #    (1, 0) must be expanded again)
    assert isinstance(BT.certify_fsc(loop, lm, nodes, alpha, {z0: 0}, cache=cache), dict)
    bad = [nodes[0], (z0, a, {z0: 2}), nodes[2]]
    assert BT.certify_fsc(loop, lm, bad, alpha, {z0: 0}, cache=cache) is False
    # 3. a cheaper successor: the values are re-checked (too-low values repaired up)
    low = [(np.array([1.5]), np.array([False]))] + alpha[1:]
    got3 = BT.certify_fsc(loop, lm, nodes, low, {z0: 0}, cache=cache)
    assert got3 == BT.certify_fsc(loop, lm, nodes, low, {z0: 0}) and got3[(0, 0)] >= 2
    # 4. growth: a new node 3 (exit) as node 0's successor
    grown = [(z0, a, {z0: 3}), nodes[1], nodes[2], (z0, b, {})]
    got4 = BT.certify_fsc(loop, lm, grown, alpha + [alpha[1]], {z0: 0}, cache=cache)
    assert got4 == BT.certify_fsc(loop, lm, grown, alpha + [alpha[1]], {z0: 0})
    assert set(got4) == {(0, 0), (3, 0)}
    assert cache.stats["incremental"] >= 4


def test_pair_search_with_a_set_of_keys_matches_the_flat_mask(monkeypatch):
    """fsc_pairs keeps visited pairs in a set when the flat mask would be too large
    (``_DENSE``, e.g. RockSample[7,8]); both give the same chain."""
    problem = grid()
    win = _win(problem)
    m, up, init, _ = _controller(problem, win)
    kit = BT.kit_of(m)
    nodes = [(z, a, dict(nx)) for z, a, nx in up.nodes]
    ip = _init_pairs(problem, init)
    dense = BT.fsc_pairs(kit, nodes, ip, None, qint=True)
    monkeypatch.setattr(BT, "_DENSE", 0)
    sparse = BT.fsc_pairs(kit, nodes, ip, None, qint=True)
    assert dense is not None and sparse is not None
    assert np.array_equal(dense[0], sparse[0]) and len(dense[0]) > 10
    assert _rows(dense[0], dense[1], dense[2], dense[3]) == \
        _rows(sparse[0], sparse[1], sparse[2], sparse[3])
