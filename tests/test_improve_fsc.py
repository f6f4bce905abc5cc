"""``bounds.improve_fsc``: policy iteration on the search nodes (cycles allowed).

After the search has built nodes on the paper's Grid 4×3, one improvement call must not
make the float value at the roots worse, every re-evaluated search node must be a fixed
point of its own one-step backup (α_n = c + Σ M α_next on its defined states), and the
improved controller must still pass the exact FSC check with a value ≤ the float one.
"""

from __future__ import annotations

import sys
import time
from fractions import Fraction as F
from pathlib import Path

import numpy as np

from surecost.symbolic import bounds as B
from surecost.symbolic.bottom import class_supports, preload_arrays, support_controller

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_bounds_core import _win, check_fsc  # noqa: E402
from test_solve_core import grid  # noqa: E402


def _setup(p, win, seconds=1.0, trials=0, **search_options):
    """The search state of ``bounds()`` after stage 1 (class + support controllers), then
    ``trials`` HSVI trials from each root and ``seconds`` of ``_Search.run``."""
    m = B._Model(p, win)
    fv = B._float_corners(p, B._winning_states(win, p.target))
    corners, _ = B.exact_corners(p, win, fv)
    fv = np.array([float(corners.get(s, 0)) for s in range(p.n_states)])
    upper = B._Upper(m)
    bottom = B._Bottom(m, win, upper, fv)
    upper.bottom = bottom
    for sup in (class_supports(m, win), B._allowed_supports(m, win)):
        got = None if sup is None else support_controller(m, win, sup, fv, None)
        if got is not None:
            preload_arrays(bottom, *got)
    search = B._Search(p, win, m, B._Lower(m, fv), upper, 0.001, "mult", **search_options)
    for _ in range(trials):
        for _, b in search.roots:
            search.trial(b, 1e-3)
    if seconds:
        search.run(time.monotonic() + seconds)
    return m, upper, search


def _cert(p, m, upper, search):
    init = {b.z: upper.best(b)[1] for _, b in search.roots}
    return B.certify_upper(p, upper.nodes, upper.alpha, init, m, None)


def test_improve_grid_fixed_point_and_exact_check():
    p = grid()
    win = _win(p)
    m, upper, search = _setup(p, win)
    assert upper.born, "the search made no nodes"
    before = sum(q * upper(b) for q, b in search.roots)
    st = B.improve_fsc(m, win, upper, search.roots, None, rounds=3)
    after = sum(q * upper(b) for q, b in search.roots)
    assert st["before"] == before and abs(st["after"] - after) <= 1e-12
    assert after <= before + 1e-9 * (1 + before)
    for i in upper.born:  # each search node's alpha is its own one-step backup
        z, a, nxt = upper.nodes[i]
        al, bad = upper.alpha[i]
        al2, bad2 = upper.alpha_of(z, a, nxt)
        ok = ~bad
        assert not (bad2 & ok).any()
        assert np.allclose(al[ok], al2[ok], rtol=1e-9, atol=1e-9)
    fsc = _cert(p, m, upper, search)
    assert fsc is not None
    hi = check_fsc(p, fsc)
    assert hi == fsc.upper(p)
    assert float(hi) <= after * (1 + 1e-6) + 1e-6


def test_evaluate_same_pointers_reproduces_alphas():
    p = grid()
    win = _win(p)
    m, upper, _ = _setup(p, win, 0.5)
    ids = sorted(upper.born)
    got = B._evaluate(m, upper, {i: upper.nodes[i] for i in ids})
    for i in ids:
        al, bad = upper.alpha[i]
        assert (got[i][1] == bad).all()
        assert np.allclose(got[i][0][~bad], al[~bad], rtol=1e-9, atol=1e-9)


def test_bounds_grid_with_improvement_still_checks():
    p = grid()
    win = _win(p)
    r = B.bounds(p, win, F(1, 50), "mult", time_limit=4, closure=False)
    assert r.fsc is not None and check_fsc(p, r.fsc) == r.upper


def test_improve_share_backs_off_after_fruitless_calls_and_recovers():
    """bounds' budget for improve_fsc: a fruitless call of over a second quarters the next
    share (floor IMPROVE_SHARE/64), a short fruitless one keeps it, a fruitful one resets."""
    s0 = B.IMPROVE_SHARE
    s = B._improve_share(s0, {"changed": 0, "seconds": 3.0})
    assert s == 0.25 * s0
    assert B._improve_share(s, {"changed": 0, "seconds": 0.2}) == s
    for _ in range(10):
        s = B._improve_share(s, {"changed": 0, "seconds": 2.0})
    assert s == s0 / 64
    assert B._improve_share(s, {"changed": 3, "seconds": 2.0}) == s0
