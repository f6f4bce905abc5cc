"""The upper side of the point-based search: batched upper backups, upper sweeps, upper
trials, and the adaptive time split (``bounds._Search``).

* ``best_backups`` (one product per observation class) must give the same backup as the
  one-belief loop over actions and children with ``_Upper.best``.
* ``sweep_upper`` never raises U at any stored belief or root, every node it adds is its
  own one-step backup, and repeated sweeps at least halve the largest improvement a one-step
  backup still offers at a stored belief a hundredfold (they back up every stored belief).
* upper trials (exploring or not) never raise U at the roots, and the controller with
  the nodes they add still passes the exact FSC check (independent ``check_fsc``) with a
  value ≤ the float one; on random small POMDPs the certified upper of an upper-only
  search stays ≥ the paper's certified lower bound.
* ``upper_work_share`` stays within its bounds and follows the recent gains of the
  upper trials and sweeps against the lower trials'.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, assume, given, settings

from surecost import api
from surecost.symbolic import bounds as B

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_bounds_core import _win, check_fsc  # noqa: E402
from test_improve_fsc import _setup as _search_setup  # noqa: E402
from test_solve_core import grid, small_pomdps  # noqa: E402


def _setup(p, win, seconds=0.0, trials=0):
    return _search_setup(p, win, seconds, trials, max_depth=30)


def _cert(p, m, upper, search):
    init = {b.z: upper.best(b)[1] for _, b in search.roots}
    return B.certify_upper(p, upper.nodes, upper.alpha, init, m, None)


def _loop_backup(search, b):
    """The one-belief reference: min over actions of c + Σ P(z)·U.best(child)."""
    best = None
    for a in search.win.allow[b.u]:
        c, kids = B._succ(search.m, b, a)
        q = c
        for p, k in kids:
            v, j = search.U.best(k)
            if j < 0 or not math.isfinite(v):
                q = math.inf
                break
            q += p * v
        if math.isfinite(q) and (best is None or q < best[0]):
            best = (q, a)
    return best


def test_batched_backups_match_the_loop():
    p = grid()
    m, upper, search = _setup(p, _win(p), trials=6)
    bs = search.ustored + [b for _, b in search.roots]
    assert len(bs) > 3, "the trials stored no upper beliefs"
    got = search.best_backups(bs)
    for b, g in zip(bs, got):
        ref = _loop_backup(search, b)
        assert (g is None) == (ref is None)
        if g is not None:
            assert abs(g[0] - ref[0]) <= 1e-9 * (1 + abs(ref[0]))
    assert np.allclose(search.uppers(bs), [upper(b) for b in bs], rtol=1e-12, atol=0)


def test_sweep_never_raises_and_reaches_a_fixpoint():
    p = grid()
    win = _win(p)
    m, upper, search = _setup(p, win, trials=4)
    bs = search.ustored + [b for _, b in search.roots]
    before = [upper(b) for b in bs]

    def residual():  # the largest improvement a one-step backup offers at a stored belief
        return max([0.0] + [upper(b) - g[0] for b, g in
                            zip(search.ustored, search.best_backups(search.ustored)) if g])

    r0 = residual()
    assert r0 > 1e-3, "nothing to sweep: the test would prove nothing"
    n0 = len(upper.nodes)
    added = 0
    for _ in range(40):
        k = search.sweep_upper()
        added += k
        if not k:
            break
    assert added > 0
    after = [upper(b) for b in bs]
    assert all(a <= b0 + 1e-12 * (1 + abs(b0)) for a, b0 in zip(after, before))
    assert sum(after) < sum(before)
    assert len(upper.nodes) == n0 + added
    for i in range(n0, len(upper.nodes)):  # a new node is its own one-step backup
        z, a, nxt = upper.nodes[i]
        al, bad = upper.alpha[i]
        al2, bad2 = upper.alpha_of(z, a, nxt)
        assert (bad == bad2).all() and np.allclose(al, al2, rtol=1e-12, atol=1e-12)
    assert residual() <= 0.5 * r0  # the sweeps converge (slowly: self-loops) to a fixpoint
    fsc = _cert(p, m, upper, search)
    assert fsc is not None
    hi = check_fsc(p, fsc)
    assert float(hi) <= sum(q * upper(b) for q, b in search.roots) * (1 + 1e-6) + 1e-6


def test_upper_trials_keep_the_controller_certified():
    p = grid()
    m, upper, search = _setup(p, _win(p), trials=1)
    root = sum(q * upper(b) for q, b in search.roots)
    n0 = len(upper.nodes)
    for explore in (0.0, 0.5, 1.0):
        for _ in range(10):
            for _, b in search.roots:
                search.upper_trial(b, 1e-4, explore)
            now = sum(q * upper(b) for q, b in search.roots)
            assert now <= root + 1e-12 * (1 + abs(root))
            root = now
    assert len(upper.nodes) > n0 and search.upper_trials == 30 * len(search.roots)
    fsc = _cert(p, m, upper, search)
    assert fsc is not None
    assert float(check_fsc(p, fsc)) <= root * (1 + 1e-6) + 1e-6


def test_upper_work_share_follows_the_gains():
    p = grid()
    _, _, search = _setup(p, _win(p))
    lo, hi = search.bounds()
    gap = hi - lo
    assert gap > 0
    assert search.upper_work_share() == 1.0  # nothing measured yet
    search._credit("L", 1e-4 * gap, 1.0)
    assert search.upper_work_share() == 1.0  # upper trials and sweeps not measured yet
    search._credit("W", 0.0, 1.0)
    assert search.upper_work_share() == 0.1  # they gained nothing: a tenth of their time
    search._credit("W", 10.0 * gap, 0.01)  # counted as a tenth of the gap
    assert search.upper_work_share() == 1.0
    for _ in range(200):  # their gain is forgotten as they keep failing
        search._credit("W", 0.0, 1.0)
    assert search.upper_work_share() == 0.1


@settings(max_examples=15, deadline=None,
          suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(small_pomdps())
def test_random_upper_only_search_stays_sound(problem):
    win = _win(problem)
    assume(win.almost_sure)
    m, upper, search = _setup(problem, win)
    search.upper_only = True
    search.run(time.monotonic() + 0.2)
    search.sweep_upper()
    assert search.lower_trials == 0
    if len(search.roots) and all(upper.best(b)[1] >= 0 for _, b in search.roots):
        fsc = _cert(problem, m, upper, search)
        if fsc is not None:
            hi = check_fsc(problem, fsc)
            paper = api.solve(problem, epsilon=0, max_k=5)
            assert paper.lower <= hi
