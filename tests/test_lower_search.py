"""The lower side of ``solve --method bounds``: sampled lower trials, pruned points, sweeps,
batched sawtooth queries, and the integer certification of what they produce.

Every certified sub-solution is re-checked with the independent exact verifiers of
``test_bounds_core`` (full sawtooth over all points, every corner).
"""

from __future__ import annotations

import sys
from fractions import Fraction as F
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as hst

from surecost import api
from surecost.symbolic import bounds as B
from surecost.symbolic import lowercert as LC

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_bounds_core import _win, check_subsolution, check_witnesses  # noqa: E402
from test_solve_core import grid, make_problem, Property, small_pomdps, tabular  # noqa: E402,I001


def _setup(problem):
    win = _win(problem)
    m = B._Model(problem, win)
    fv = B._float_corners(problem, B._winning_states(win, problem.target))
    corners, _ = B.exact_corners(problem, win, fv)
    fv = np.array([float(corners.get(s, 0)) for s in range(problem.n_states)])
    lower = B._Lower(m, fv)
    search = B._Search(problem, win, m, lower, B._Upper(m), 1e-6, "mult", max_depth=60)
    return win, m, corners, lower, search


def _root_lower(problem, sub) -> F:
    return sum((pz * sub.value(dict(b)) for pz, b in problem.initial_beliefs), F(0))


@settings(max_examples=80, deadline=None)
@given(hst.lists(hst.floats(1e-12, 1.0), min_size=1, max_size=8),
       hst.sampled_from([1e-4, 1e-2, 0.3]))
def test_prune_drops_little_mass_and_keeps_entries_large(xs, mass):
    problem = grid()
    m = B._Model(problem, _win(problem))
    z = max(m.cls, key=lambda z: len(m.cls[z]))
    d = len(m.cls[z])
    xs = xs[:d]
    idx = np.arange(len(xs))
    x = np.zeros(d)
    x[idx] = np.array(xs) / sum(xs)
    u = frozenset(int(s) for s in m.cls[z][idx])
    b = B._Belief(z, u, x, idx)
    p = B._prune(m, b, mass)
    assert B._prune(m, b, mass) is p  # cached
    assert p.u <= b.u and p.z == b.z and abs(p.x.sum() - 1) < 1e-12
    assert (p.x[p.idx] > 0).all() and set(p.idx.tolist()) <= set(idx.tolist())
    assert x[p.idx].sum() >= 1 - mass - 1e-12  # λ_p(b) ≥ 1 − mass
    if p is not b:
        assert p.x[p.idx].min() > mass / len(xs) - 1e-15
    else:
        assert x[idx].min() > mass or len(xs) == 1 or np.sort(x[idx])[0] > mass - 1e-15


def test_lower_trials_raise_the_grid_bound_and_certify_fully():
    p = grid()
    win, m, corners, lower, search = _setup(p)
    base = _root_lower(p, LC.certify_lower(p, win, m, corners, lower))
    for _ in range(60):
        search.lower_trial(search.roots[0][1])
    search.sweep()
    sub = LC.certify_lower(p, win, m, corners, lower)
    assert sub.stats["kept"] == sub.stats["candidates"] > 10
    lo = _root_lower(p, sub)
    assert lo > base + F(1, 10)  # the corner bound is 3.7..., the trials lift it
    assert check_subsolution(p, win, sub) == lo
    check_witnesses(p, win, sub)
    assert lo < F(44, 10)  # below the grid's certified upper bound (test_bounds_core)


def _rotating():
    """States 0, 1, 2 share one observation; "a" moves to s+1 (mod 3) w.p. 0.96 (0.01 to
    each state, 0.02 to the target 3), "b" reaches 3 w.p. ½ from 0, 0.05 elsewhere (cost
    2). Win lists only the support {0, 1, 2} (and {3})."""
    tr, cost = {}, {}
    for s in range(3):
        d = {t: F(1, 100) for t in range(3)}
        d[(s + 1) % 3] = F(96, 100)
        d[3] = F(2, 100)
        tr[(s, "a")] = d
        cost[(s, "a")] = 1
        tr[(s, "b")] = ({3: F(1, 2), 0: F(3, 10), 1: F(1, 10), 2: F(1, 10)} if s == 0 else
                        {3: F(5, 100), 0: F(35, 100), 1: F(3, 10), 2: F(3, 10)})
        cost[(s, "b")] = 2
    tr[(3, "a")] = {3: 1}
    tr[(3, "b")] = {3: 1}
    m = tabular(tr, [0, 0, 0, 1], {0: F(8, 10), 1: F(15, 100), 2: F(5, 100)}, costs=cost)
    return make_problem(m, Property("rmin", frozenset({3})))


def test_pruned_points_have_unlisted_supports_and_still_check(monkeypatch):
    """With a large pruning mass some points get supports Win does not list: they are
    checked against every action enabled on them (lowercert.point_actions)."""
    p = _rotating()
    win, m, corners, lower, search = _setup(p)
    monkeypatch.setattr(B._prune, "__defaults__", (0.06,))
    for _ in range(40):
        search.lower_trial(search.roots[0][1])
    assert any(u not in win.allow for z in lower.beliefs for u, _ in lower.beliefs[z])
    sub = LC.certify_lower(p, win, m, corners, lower)
    assert sub.stats["kept"] == sub.stats["candidates"] > 0
    assert any(frozenset(b) not in win.allow for b, _ in sub.points)
    lo = check_subsolution(p, win, sub)
    check_witnesses(p, win, sub)
    assert lo == _root_lower(p, sub)
    paper = api.solve(p, epsilon=0, max_k=8)
    assert lo <= paper.upper


def test_inflated_pruned_points_are_dropped():
    p = grid()
    win, m, corners, lower, search = _setup(p)
    for _ in range(60):
        search.lower_trial(search.roots[0][1])
    z = max(lower.value, key=lambda z: len(lower.value[z]))
    lower.value[z][-1] *= 1.5  # one point that cannot pass (and those relying on it)
    sub = LC.certify_lower(p, win, m, corners, lower)
    assert sub.stats["kept"] < sub.stats["candidates"]
    assert check_subsolution(p, win, sub) < F(44, 10)
    check_witnesses(p, win, sub)


def test_batched_sawtooth_equals_one_by_one():
    p = grid()
    win, m, corners, lower, search = _setup(p)
    for _ in range(20):
        search.lower_trial(search.roots[0][1])
    kids = []
    for a in search.acts(search.roots[0][1].u):
        for _, k in B._succ(m, search.roots[0][1], a)[1]:
            for a2 in search.acts(k.u):
                kids += [kk for _, kk in B._succ(m, k, a2)[1]]
    assert len(kids) > 10
    got = lower.many(kids)
    for k in kids:
        k.lo = None  # forget the caches: evaluate every row again, one belief at a time
    want = [lower(k) for k in kids]
    assert np.allclose(got, want, rtol=1e-12, atol=1e-12)


def test_successor_supports_match_the_exact_update():
    p = grid()
    win, m, corners, lower, search = _setup(p)
    for _ in range(10):
        search.lower_trial(search.roots[0][1])
    seen = 0
    todo = [search.roots[0][1]]
    while todo and seen < 200:
        b = todo.pop()
        for a, (_, kids) in list(b.succ.items()):
            exact = {z: u for z, u in m.update(b.u, a).items() if z not in m.tobs}
            assert {k.z: k.u for _, k in kids} == exact
            seen += 1
            todo += [k for _, k in kids]
        if b.pr is not None and b.pr is not b:
            todo.append(b.pr)
    assert seen > 5


@settings(max_examples=40, deadline=None)
@given(hst.data())
def test_direct_update_equals_the_compiled_one(data):
    p = grid()
    im = LC._intmodel(B._Model(p, _win(p)))
    states = sorted(data.draw(hst.sets(hst.integers(0, p.n_states - 1), min_size=1, max_size=5)))
    states = [s for s in states if s not in p.target] or [0]
    ws = [data.draw(hst.integers(1, 2 ** 60)) for _ in states]
    key = tuple(y for pair in zip(states, ws) for y in pair)
    en = set.intersection(*(set(p.enabled(s)) for s in states))
    for a in en:
        assert LC._direct(im, key, a) == im.compiled(tuple(states), a)(key)


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(small_pomdps(), hst.sampled_from([1e-4, 0.2]))
def test_random_pomdps_certified_lower_is_below_the_optimum(problem, mass):
    win = _win(problem)
    assume(win.almost_sure)
    _, m, corners, lower, search = _setup(problem)
    old = B._prune.__defaults__
    B._prune.__defaults__ = (mass,)
    try:
        for _ in range(15):
            for _, rb in search.roots:
                search.lower_trial(rb)
        search.sweep()
    finally:
        B._prune.__defaults__ = old
    sub = LC.certify_lower(problem, win, m, corners, lower)
    lo = check_subsolution(problem, win, sub)
    check_witnesses(problem, win, sub)
    paper = api.solve(problem, epsilon=0, max_k=6)
    assert lo <= paper.upper
    if paper.iteration.closed is not None:  # exact optimum known
        assert lo <= paper.lower


def _sawtooth_by_hand(lower, b) -> float:
    """max(0, max_j λ_j(b)·(v_j − Lc(b_j))) + Lc(b) over every point, from the point lists."""
    cz = lower.cz[b.z]
    best = 0.0
    for (u, x), v in zip(lower.beliefs[b.z], lower.value[b.z]):
        pos = x > 0
        if not (b.x[pos] > 0).all():
            continue
        best = max(best, float((b.x[pos] / x[pos]).min()) * (v - float(cz @ x)))
    return float(cz @ b.x) + best


def _kids_of(m, search, depth=2):
    out, todo = [], [search.roots[0][1]]
    for _ in range(depth):
        nxt = []
        for b in todo:
            for a in search.acts(b.u):
                nxt += [k for _, k in B._succ(m, b, a)[1]]
        out += nxt
        todo = nxt
    return out


def test_support_filtered_queries_equal_the_full_sawtooth(monkeypatch):
    """The support bits only skip rows with λ = 0: with the filter forced on every query
    (and off), L(b) is the full max over all points, computed by hand; raised points
    overwrite their rows and cached beliefs see the raise."""
    p = grid()
    win, m, corners, lower, search = _setup(p)
    for _ in range(60):
        search.lower_trial(search.roots[0][1])
    kids = _kids_of(m, search) + [B._Belief(b.z, b.u, b.x, b.idx) for b in search.stored]
    assert len(kids) > 10
    for fmin, small in ((0, 0), (10 ** 9, 0), (10 ** 9, 10 ** 9), (B.FILTER_MIN, B.SMALL_PAIRS)):
        monkeypatch.setattr(B, "FILTER_MIN", fmin)  # bound pruning on every query / never
        monkeypatch.setattr(B, "SMALL_PAIRS", small)  # plain kernel on every query / never
        for k in kids:
            k.lo = None
        got = lower.many(kids)
        want = [_sawtooth_by_hand(lower, k) for k in kids]
        assert np.allclose(got, want, rtol=1e-12, atol=1e-12)
        assert any(g > lower.base(k) + 1e-9 for g, k in zip(got, kids))
        for k in kids:
            k.lo = None
        assert np.allclose([lower(k) for k in kids], want, rtol=1e-12, atol=1e-12)
    # raise the point behind some belief's lift: the cached belief sees the new value
    k = next(k for g, k in zip(got, kids) if g > lower.base(k) + 1e-9)
    j = lower.witness(k)
    z = k.z
    u, x = lower.beliefs[z][j]
    pb = B._Belief(z, u, x, m.local(z, u))
    n0, v0 = lower.count, lower.value[z][j]
    assert not lower.add(pb, v0 + 1.0)  # a raise, not a new point
    assert lower.count == n0 and lower.pts[z].n == len(lower.value[z])
    assert lower(k) == pytest.approx(_sawtooth_by_hand(lower, k), rel=1e-12)
    assert lower(k) > got[kids.index(k)]


def test_check_memo_reuses_passed_points_and_rechecks_raised_ones():
    """A second check on the same lower bound re-checks nothing (same sub-solution); an
    inflated point is not taken from the memo: it fails and its users are re-checked;
    every result passes the independent checks."""
    p = grid()
    win, m, corners, lower, search = _setup(p)
    for _ in range(60):
        search.lower_trial(search.roots[0][1])
    s1 = LC.certify_lower(p, win, m, corners, lower)
    assert s1.stats["reused"] == 0 and s1.stats["kept"] == s1.stats["candidates"] > 10
    s2 = LC.certify_lower(p, win, m, corners, lower)
    assert s2.stats["reused"] == s2.stats["candidates"] == s1.stats["candidates"]
    assert s2.points == s1.points and s2.witness == s1.witness
    lo = check_subsolution(p, win, s2)
    check_witnesses(p, win, s2)
    # more search: new and raised points are checked, the rest reused
    for _ in range(20):
        search.lower_trial(search.roots[0][1])
    s3 = LC.certify_lower(p, win, m, corners, lower)
    assert 0 < s3.stats["reused"] < s3.stats["candidates"]
    assert check_subsolution(p, win, s3) >= lo
    check_witnesses(p, win, s3)
    # an inflated value: the memo must not pass it (its value is above the one checked)
    used = {}
    for w in s3.witness:
        for j in w.values():
            used[j] = used.get(j, 0) + 1
    assert used
    z = max(lower.value, key=lambda z: len(lower.value[z]))
    lower.value[z][-1] *= 1.5
    s4 = LC.certify_lower(p, win, m, corners, lower)
    assert s4.stats["kept"] < s4.stats["candidates"]
    assert s4.stats["reused"] < s3.stats["candidates"]
    check_subsolution(p, win, s4)
    check_witnesses(p, win, s4)


def test_search_witness_hints_certify_the_same_points():
    """The search's recorded witnesses are only a first choice: with and without them the
    check keeps every point, and the hinted sub-solution passes the independent checks."""
    p = grid()
    win, m, corners, lower, search = _setup(p)
    for _ in range(60):
        search.lower_trial(search.roots[0][1])
    search.sweep()
    assert any(h for hz in lower.hint.values() for h in hz)

    class Bare:  # the same points without hints (and no memo)
        beliefs, value = lower.beliefs, lower.value

    with_h = LC.certify_lower(p, win, m, corners, lower)
    without = LC.certify_lower(p, win, m, corners, Bare())
    assert with_h.stats["kept"] == without.stats["kept"] == without.stats["candidates"]
    assert check_subsolution(p, win, with_h) == check_subsolution(p, win, without)
    check_witnesses(p, win, with_h)


def test_a_cut_sweep_resumes_where_it_stopped(monkeypatch):
    """A sweep cut by its deadline records where; the next one backs up the older points
    from there (not the newest again), and a full pass starts over at the newest."""
    p = grid()
    win, m, corners, lower, search = _setup(p)
    for _ in range(60):
        search.lower_trial(search.roots[0][1])
    n = len(search.stored)
    assert n > 40
    seen = []
    monkeypatch.setattr(search, "backup_lower", lambda b: seen.append(search.stored.index(b)))
    clock = iter([0.0] + [1e18] * 10 ** 6)  # the clock is read at i = 64, 32, 0 (i & 31 == 0)
    monkeypatch.setattr(B.time, "monotonic", lambda: next(clock))
    search.sweep(deadline=1.0)  # cut at the second reading
    cut = search.sweep_at
    assert 0 < cut < n and seen == list(range(n - 1, cut - 1, -1))
    seen.clear()
    search.sweep()
    assert seen == list(range(cut - 1, -1, -1)) and search.sweep_at == 0
    seen.clear()
    search.sweep()
    assert seen == list(range(n - 1, -1, -1))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(hst.integers(1, 70), hst.integers(1, 40), hst.sampled_from([1, 1, 2, 5]),
       hst.integers(0, 2 ** 31),
       hst.sampled_from([(0, 0), (10 ** 9, 0), (10 ** 9, 10 ** 9)]))
def test_point_rows_lifts_equal_the_brute_force_sawtooth(d, n, nb, seed, thr):
    """``_PointRows.small`` / ``lifts`` (plain kernel; support-restricted kernel, bound pruning) give
    the brute-force max_r λ_r(b)·δ_r and its first row, wherever that exceeds ``cur``:
    random rows and beliefs with random supports (zeros, tiny entries, equal rows)."""
    rng = np.random.default_rng(seed)
    B.FILTER_MIN, B.SMALL_PAIRS = thr
    try:
        pr = B._PointRows(d)
        rows = []
        for r in range(n):
            if rows and rng.random() < 0.1:
                x = rows[int(rng.integers(len(rows)))].copy()  # a duplicate: ties
            else:
                x = rng.random(d) * (rng.random(d) < rng.random())
                if rng.random() < 0.3:
                    x *= 10.0 ** -rng.integers(0, 200, d)
                if not (x > 0).any():
                    x[int(rng.integers(d))] = 1.0
                x /= x.sum()
            rows.append(x)
            pr.add(x, np.flatnonzero(x > 0), float(rng.random() * 3 + 1e-3))
        X = np.zeros((nb, d))
        for i in range(nb):
            if rng.random() < 0.5:
                X[i] = rows[int(rng.integers(n))] * (rng.random(d) < 0.9)
            else:
                X[i] = rng.random(d) * (rng.random(d) < rng.random())
            if not (X[i] > 0).any():
                X[i, int(rng.integers(d))] = 1.0
            X[i] /= X[i].sum()
        cur = np.where(rng.random(nb) < 0.5, 0.0, rng.random(nb))
        rr = None if rng.random() < 0.5 else np.sort(rng.choice(n, int(rng.integers(0, n + 1)),
                                                                replace=False))
        nms = np.array([~B.support_bits(np.flatnonzero(x > 0), pr.w) for x in X])
        S = np.flatnonzero((X > 0).any(axis=0))
        nr = n if rr is None else len(rr)
        with np.errstate(invalid="ignore"):
            if 0 < nb * nr <= B.SMALL_PAIRS:  # what _Lower calls for few pairs
                v, j = pr.small(X, rr)
            else:
                v, j = pr.lifts(X, S, nms, rr, cur, B._Scratch(d))
        cand = list(range(n)) if rr is None else rr.tolist()
        for i in range(nb):
            lifts = []
            for r in cand:
                pos = rows[r] > 0
                lam = float((X[i][pos] / rows[r][pos]).min()) if (X[i][pos] > 0).all() else 0.0
                lifts.append(lam * pr.delta[r])
            if not lifts or max(lifts) <= cur[i]:
                assert not v[i] > cur[i] * (1 + 1e-12) + 1e-300
                continue
            best = max(lifts)
            assert v[i] == pytest.approx(best, rel=1e-12)
            # the first row of the max (ties up to rounding: the exact-quotient brute force)
            assert lifts[cand.index(int(j[i]))] == pytest.approx(best, rel=1e-12)
    finally:
        B.FILTER_MIN, B.SMALL_PAIRS = 1024, 192


def test_successor_plan_cache_gives_the_uncached_children():
    """``_succ`` through the per-(support, action) plan gives the children of the direct
    computation (reach product, supports, normalised vectors), also after the plans are
    cleared, and shares the plan between beliefs on one support."""
    p = grid()
    win, m, corners, lower, search = _setup(p)
    for _ in range(20):
        search.lower_trial(search.roots[0][1])
    beliefs = _kids_of(m, search) + list(search.stored)
    assert len(beliefs) > 10
    for b in beliefs:
        for a in search.acts(b.u):
            zs, offs, mt, rb = m.stacked(b.z, a)
            want = []
            if zs:
                y = mt @ b.x
                ind = np.zeros(len(b.x))
                ind[b.idx] = 1.0
                reach = rb @ ind
                for k, z2 in enumerate(zs):
                    lo, hi = offs[k], offs[k + 1]
                    idx = np.flatnonzero(reach[lo:hi] > 0)
                    if len(idx):
                        vals = np.maximum(y[lo:hi][idx], 1e-300)
                        x = np.zeros(hi - lo)
                        x[idx] = vals / vals.sum()
                        want.append((float(vals.sum()), z2, idx, x))
            for fresh in (False, True):
                if fresh:
                    m._plans = {}
                c = B._Belief(b.z, b.u, b.x, b.idx)
                cost, kids = B._succ(m, c, a)
                assert cost == float(m.blocks(b.z, a)[0] @ b.x)
                assert len(kids) == len(want)
                for (pz, k), (pw, z2, idx, x) in zip(kids, want):
                    assert pz == pw and k.z == z2 and np.array_equal(k.idx, idx)
                    assert np.array_equal(k.x, x)
                    assert k.u == frozenset(m.cls[z2][idx].tolist())
            assert m.plan(b.z, b.u, b.idx, a) is m.plan(b.z, b.u, b.idx.copy(), a)


@settings(max_examples=60, deadline=None)
@given(hst.sampled_from([5, 64, 70, 150]), hst.integers(1, 40), hst.integers(1, 6),
       hst.integers(0, 2**32 - 1), hst.booleans())
def test_within_keeps_exactly_the_rows_inside_some_support(d, nrows, nb, seed, sub):
    """_PointRows.within / lowercert's within (word-by-word masks, several words when
    d > 64) against the set definition: row r is kept iff supp(r) ⊆ supp(b) for some b."""
    rng = np.random.default_rng(seed)
    pr = B._PointRows(d)
    supps = []
    for _ in range(nrows):
        idx = np.flatnonzero(rng.random(d) < rng.choice([0.05, 0.3, 0.9]))
        if not len(idx):
            idx = np.array([int(rng.integers(d))])
        x = np.zeros(d)
        x[idx] = rng.random(len(idx)) + 0.1
        x /= x.sum()
        pr.add(x, idx, 1.0)
        supps.append(set(idx.tolist()))
    bels = []
    for _ in range(nb):
        if supps and rng.random() < 0.5:  # often a superset of some row
            s = set(supps[int(rng.integers(nrows))]) | set(
                np.flatnonzero(rng.random(d) < 0.3).tolist())
        else:
            s = set(np.flatnonzero(rng.random(d) < 0.7).tolist()) or {0}
        bels.append(s)
    nms = np.array([~B.support_bits(np.array(sorted(s)), pr.w) for s in bels])
    rr = np.sort(rng.choice(nrows, size=max(1, nrows // 2), replace=False)) if sub else None
    cand = range(nrows) if rr is None else rr.tolist()
    want = [r for r in cand if any(supps[r] <= s for s in bels)]
    assert pr.within(rr, nms).tolist() == want
    cp = LC._ClassPoints(list(range(nrows)), [(sorted(s), [1.0] * len(s)) for s in supps],
                         [1.0] * nrows, d)
    for s in bels:
        assert cp.within(np.array(sorted(s))).tolist() == [
            r for r in range(nrows) if supps[r] <= s]
