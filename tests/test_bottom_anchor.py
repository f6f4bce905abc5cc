"""``bottom.anchor_controller``: the belief-anchor (most-likely-state) bottom controller.

Its controller is checked like every other one: the nodes go through the exact product
chain check (``certify_upper``), and the resulting FSC is re-verified with the
independent verifier ``check_fsc`` of ``test_bounds_core`` (written from ``evidence.py``).
A certified controller value is an upper bound on the optimum, so it can never be below
the paper's certified lower bound.
"""

from __future__ import annotations

import math
import sys
from fractions import Fraction as F
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as hst

from surecost import api
from surecost.grammar.explicit import make_problem, tabular
from surecost.grammar.properties import Property
from surecost.symbolic import bottom as BT
from surecost.symbolic.bounds import (_Bottom, _Lower, _Model, _Search, _Upper, bounds,
                                      _float_corners, _winning_states, certify_upper)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_bounds_core import _win, check_fsc  # noqa: E402
from test_solve_core import small_pomdps  # noqa: E402


def noisy_tiger(p_right: str = "17/20", wrong: int = 20):
    """Tiger behind the left (L) or right (R) door; ``listen`` (cost 1) hears the correct
    side with probability ``p_right``; opening the tiger's door costs ``wrong`` and keeps
    the tiger; opening the other one reaches T. Observations are refined onto states:
    0 start, 1 (L, heard L), 2 (L, heard R), 3 (R, heard L), 4 (R, heard R), 5 T."""
    q = F(p_right)
    hear_l = {1: q, 2: 1 - q}
    hear_r = {3: 1 - q, 4: q}
    tr, cost = {}, {}
    for a in ("listen", "openL", "openR"):
        tr[(0, a)] = {t: p / 2 for d in (hear_l, hear_r) for t, p in d.items()}
        cost[(0, a)] = 1
        tr[(5, a)] = {5: 1}
        for s, hear, good in ((1, hear_l, "openR"), (2, hear_l, "openR"),
                              (3, hear_r, "openL"), (4, hear_r, "openL")):
            tr[(s, a)] = hear if a != good else {5: 1}
            cost[(s, a)] = 1 if a != ("openL" if good == "openR" else "openR") else wrong
    obs = [0, 1, 2, 1, 2, 3]
    return make_problem(tabular(tr, obs, {0: 1}, costs=cost), Property("rmin", frozenset({5})))


def _setup(problem, win):
    m = _Model(problem, win)
    fv = _float_corners(problem, _winning_states(win, problem.target))
    up = _Upper(m)
    bot = _Bottom(m, win, up, fv)
    up.bottom = bot
    sup = BT.class_supports(m, win)
    if sup is None:
        return None
    got = BT.support_controller(m, win, sup, fv, None)
    if got is None:
        return None
    BT.preload_arrays(bot, *got)
    search = _Search(problem, win, m, _Lower(m, fv), up, 0.1, "mult")
    fixed = {}
    for u, i in bot.node_of.items():
        z = up.nodes[i][0]
        al, bad = up.alpha[i]
        if not bad.any():
            fixed[z] = (i, al)
    return m, fv, up, bot, search, fixed


def _anchor_fsc(problem, win, with_fixed: bool, **kw):
    """(controller, FSC started at the best anchor node or None, setup)."""
    got = _setup(problem, win)
    if got is None:
        return None
    m, fv, up, bot, search, fixed = got
    roots = [(b.z, b.x) for _, b in search.roots]
    ctl = BT.anchor_controller(m, fv, None, fixed if with_fixed else {}, roots, **kw)
    if ctl is None:
        return None
    base = len(up.nodes)
    BT.preload_anchor(bot, ctl)
    init = {}
    for _, b in search.roots:  # the best anchor node (not a fixed one) at each root
        ids = [i for i in up.ids[b.z] if i >= base]
        vals = [float(up.alpha[i][0] @ b.x) if not up.alpha[i][1][b.idx].any() else math.inf
                for i in ids]
        if not ids or not math.isfinite(min(vals)):
            return ctl, None, got
        init[b.z] = ids[int(np.argmin(vals))]
    return ctl, certify_upper(problem, up.nodes, up.alpha, init, m), got


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(small_pomdps(), hst.booleans(), hst.sampled_from(["auto", "qmdp", "fixed"]),
       hst.booleans(), hst.sampled_from(["qmdp", "mls"]), hst.sampled_from(["bfs", "sim"]),
       hst.booleans())
def test_random_anchor_controllers_are_sound(problem, with_fixed, start, points, action,
                                             explore, same_ml):
    win = _win(problem)
    assume(win.almost_sure)
    got = _anchor_fsc(problem, win, with_fixed, start=start, points=points, delta=0.2,
                      action=action, explore=explore, same_ml=same_ml, plays=20)
    assume(got is not None)
    ctl, fsc, _ = got
    # every pair of the float controller has a finite value (properness repaired)
    assert all(not b.any() for b in ctl.bad)
    assert fsc is not None
    up = fsc.upper(problem)
    assert check_fsc(problem, fsc) == up
    paper = api.solve(problem, epsilon=0, max_k=6)
    assert paper.lower <= up
    if paper.iteration.closed is not None:  # the exact optimum is known
        assert paper.upper <= up


def test_anchor_beats_the_class_controller_on_the_noisy_tiger():
    problem = noisy_tiger()
    win = _win(problem)
    ctl, fsc, (m, fv, up, bot, search, fixed) = _anchor_fsc(problem, win, True)
    class_root = min(float(fixed[b.z][1] @ b.x) for _, b in search.roots)
    assert fsc is not None and check_fsc(problem, fsc) == fsc.upper(problem)
    assert float(fsc.upper(problem)) < class_root - 0.5
    assert ctl.stats["root"] == ctl.stats["root"]  # a number
    assert abs(float(fsc.upper(problem)) - ctl.stats["root"]) < 1e-4 * (1 + ctl.stats["root"])
    # and bounds() uses it: the kind is listed, the certified upper is at most the anchors'
    r = bounds(problem, win, F(1, 1000), "mult", time_limit=10, closure=False)
    kinds = [b["kind"] for b in r.stats["bottom"]]
    assert "anchor" in kinds
    assert r.upper <= fsc.upper(problem)
    assert check_fsc(problem, r.fsc) == r.upper


def test_mutated_anchor_controller_is_rejected():
    """Anchor nodes that only listen never reach T: the exact check rejects them (graph
    check, or a next node missing for an observation the new action produces), whatever
    their float values."""
    problem = noisy_tiger()
    win = _win(problem)
    ctl, fsc, (m, fv, up, bot, search, fixed) = _anchor_fsc(problem, win, False)
    assert fsc is not None
    listen = problem.actions.index("listen")
    nodes = [(z, listen, dict(nx)) for z, a, nx in up.nodes]
    init = {b.z: up.best(b)[1] for _, b in search.roots}
    assert certify_upper(problem, nodes, up.alpha, init, m) is None
    assert BT.certify_fsc(problem, m, nodes, up.alpha, init) is False


def test_improper_qmdp_anchors_are_repaired():
    """With a weak ear and a costly wrong door, QMDP listens forever at some anchors (the
    nearest-anchor beliefs never get sure enough): those nodes move down their QMDP
    ranking until the pair chain is proper, and the result certifies."""
    problem = noisy_tiger("3/5", 1000)
    win = _win(problem)
    ctl, fsc, _ = _anchor_fsc(problem, win, False, start="qmdp")
    assert ctl.stats["repaired"] > 0
    assert all(not b.any() for b in ctl.bad)
    assert fsc is not None and check_fsc(problem, fsc) == fsc.upper(problem)
    paper = api.solve(problem, epsilon=0, max_k=6)
    assert paper.lower <= fsc.upper(problem)


def _root_node(ctl, z, x):
    ks = [k for k in range(ctl.nnode) if int(ctl.z[k]) == z and np.allclose(ctl.bel[k], x)]
    assert ks
    return ks[-1]


def test_mls_anchors_act_for_the_most_likely_state():
    """An unsure belief (55 % tiger left, having heard left): QMDP listens (opening the
    right door costs 45 % of a wrong door), the most-likely-state ranking opens the right
    door (the best action of the state 'tiger left')."""
    problem = noisy_tiger()
    win = _win(problem)
    m, fv, up, bot, search, fixed = _setup(problem, win)
    z = problem.obs[1]
    x = np.zeros(len(m.cls[z]))
    x[int(m.pos[1])], x[int(m.pos[3])] = 0.55, 0.45
    acts = {}
    for action in ("qmdp", "mls"):
        ctl = BT.anchor_controller(m, fv, None, fixed, [(z, x)], rounds=0, start="qmdp",
                                   action=action)
        assert ctl is not None and ctl.stats["repaired"] == 0
        acts[action] = problem.actions[int(ctl.act[_root_node(ctl, z, x)])]
    assert acts == {"qmdp": "listen", "mls": "openR"}


def test_simulated_anchors_are_new_beliefs():
    """explore="sim": the anchors added by the plays are beliefs of their class at L1
    distance more than delta from every anchor before them, and the plays add some."""
    problem = noisy_tiger("3/5", 1000)
    win = _win(problem)
    m, fv, up, bot, search, fixed = _setup(problem, win)
    roots = [(b.z, b.x) for _, b in search.roots]
    delta = 0.1
    ctl = BT.anchor_controller(m, fv, None, fixed, roots, points=False, explore="sim",
                               action="mls", delta=delta, rounds=0, plays=50)
    assert ctl is not None
    nclass = len({int(z) for z in ctl.z})
    assert ctl.nnode > nclass + len(roots)
    for z in set(int(z) for z in ctl.z):
        ks = [k for k in range(ctl.nnode) if int(ctl.z[k]) == z]
        fixed_rows = 1 + sum(1 for zr, _ in roots if zr == z)  # the uniform one, the roots
        for j in ks[fixed_rows:]:
            b = ctl.bel[j]
            assert abs(b.sum() - 1) < 1e-9 and (b >= 0).all()
            assert min(np.abs(ctl.bel[i] - b).sum() for i in ks if i < j) > delta


def test_nearest_with_the_same_most_likely_state():
    A = np.array([[0.6, 0.4, 0.0], [0.4, 0.6, 0.0], [0.3, 0.0, 0.7]])
    An = (A ** 2).sum(axis=1)
    am = np.argmax(A, axis=1)
    Y = np.array([[0.45, 0.55, 0.0], [0.55, 0.45, 0.0], [0.2, 0.1, 0.7]])
    assert BT._nearest(Y, A, An).tolist() == [1, 0, 2]
    assert BT._nearest(Y, A, An, am).tolist() == [1, 0, 2]
    y = np.array([[0.52, 0.0, 0.48]])  # nearest to row 2, most likely state 0 like row 0
    assert BT._nearest(y, A, An).tolist() == [2]
    assert BT._nearest(y, A, An, am).tolist() == [0]
    y = np.array([[0.0, 0.2, 0.8]])  # most likely state 2: row 2
    assert BT._nearest(y, A, An, am).tolist() == [2]
    y = np.array([[0.0, 0.9, 0.1]])  # most likely state 1: row 1 even though row 0 is close
    assert BT._nearest(y, A, An, am).tolist() == [1]


def test_rounds_past_the_soft_deadline_need_the_kept_gain():
    # before the soft deadline always; after it only while the last round gained enough
    assert BT._keep_going(5.0, 10.0, 0.0, 0.01)
    assert BT._keep_going(5.0, None, 0.0, 0.01)
    assert BT._keep_going(11.0, 10.0, 0.02, 0.01)
    assert not BT._keep_going(11.0, 10.0, 0.009, 0.01)
    assert not BT._keep_going(11.0, 10.0, 0.02, 0.05)  # the session-6 rule stopped here


def test_anchor_pair_budget_grows_with_the_hard_share(monkeypatch):
    import time

    from surecost.symbolic import bounds as BD
    from surecost.symbolic.bounds import _anchor_bottom

    problem = noisy_tiger()
    win = _win(problem)
    for long_, hard, want in ((math.inf, None, 60_000), (math.inf, 1e6, 60_000),
                              (100.0, None, 120_000), (100.0, 60.0, 60_000),
                              (100.0, 160.0, 120_000)):
        monkeypatch.setattr(BD, "ANCHOR_LONG", long_)
        m, fv, up, bot, search, fixed = _setup(problem, win)
        stats = {"bottom": []}
        now = time.monotonic()
        _anchor_bottom(m, bot, fv, search.roots, stats, None if hard is None else now + 30.0,
                       None if hard is None else now + hard)
        got = [b for b in stats["bottom"] if b["kind"] == "anchor"]
        assert got and got[0]["budget"] == want


@settings(max_examples=30, deadline=None,
          suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(small_pomdps(), hst.integers(0, 2 ** 31 - 1), hst.booleans())
def test_batched_backup_is_the_per_block_backup(problem, seed, with_fixed):
    """``_backup_next`` (one product per successor class over the stacked updates) gives
    what the improvement round computed before it, block by block: for every class z,
    enabled action a and successor class z', min_j (M_a^T b)·cand_j over the candidates of
    z' and the node of the minimising j (an anchor of z', or z's fixed node)."""
    win = _win(problem)
    assume(win.almost_sure)
    m = _Model(problem, win)
    zs = sorted(z for z in m.cls if z not in m.tobs)
    assume(zs)
    rng = np.random.default_rng(seed)
    dims = {z: len(m.cls[z]) for z in m.cls}
    nrows = {z: int(rng.integers(1, 5)) for z in zs}
    first, k = {}, 0
    for z in zs:
        first[z] = k
        k += nrows[z]
    K = k
    fidx = {z: i for i, z in enumerate(zs)} if with_fixed else {}
    W = {z: rng.dirichlet(np.ones(dims[z]), size=nrows[z]) for z in zs}
    cand = {z: rng.random((nrows[z] + (1 if z in fidx else 0), dims[z])) * 10 for z in zs}
    got = BT._backup_next(BT._backup_plan(m, zs), W, cand, first, fidx, K)
    seen = set()
    for z in zs:
        for a in m.enabled[z]:
            for z2, (_, mt, _) in m.blocks(z, a)[1].items():
                V = (mt @ W[z].T).T @ cand[z2].T
                j = np.argmin(V, axis=1)
                want = np.where(j < nrows[z2], first[z2] + j, K + fidx.get(z2, 0))
                vmin, nx = got[(z, a, z2)]
                assert np.allclose(vmin, V.min(axis=1), rtol=1e-12, atol=1e-12)
                assert nx.tolist() == want.tolist()
                seen.add((z, a, z2))
    assert seen == set(got)


def test_chain_matrix_is_kept_for_the_same_bad_pairs_only():
    problem = noisy_tiger()
    win = _win(problem)
    m, fv, up, bot, search, fixed = _setup(problem, win)
    roots = [(b.z, b.x) for _, b in search.roots]
    ctl = BT.anchor_controller(m, fv, None, fixed, roots, rounds=0)
    zs = sorted(z for z in m.cls if z not in m.tobs)
    fz = sorted(fixed)
    fa = [np.asarray(fixed[z][1], dtype=float) for z in fz]
    ch = BT._AnchorChain(m, ctl.nnode, np.asarray(ctl.z), ctl.act, ctl.nxt, fa,
                         {z: len(m.cls[z]) for z in m.cls})
    assert zs
    bad = ch.bad()
    g1, A1 = ch.matrix(bad)
    assert ch.matrix(bad.copy())[1] is A1  # the same bad pairs: the kept matrix
    bad2 = bad.copy()
    bad2[0] = True
    g2, A2 = ch.matrix(bad2)
    assert A2 is not A1 and len(g2) == len(g1) - 1 and A2.shape[0] == A1.shape[0] - 1
    bad2[0] = bad[0] = False  # the kept bad pairs are a copy: the caller's array changed
    assert ch.matrix(bad2)[1] is not A2


def test_err_bound_covers_the_distance_to_the_exact_values():
    """``_AnchorChain.err_bound`` (from the residual) bounds max |x − x*| on the good
    pairs for perturbed values x of a proper anchor chain (x* by a sparse LU)."""
    import scipy.sparse.linalg as spl

    problem = noisy_tiger()
    win = _win(problem)
    m, fv, up, bot, search, fixed = _setup(problem, win)
    roots = [(b.z, b.x) for _, b in search.roots]
    ctl = BT.anchor_controller(m, fv, None, fixed, roots, rounds=0)
    fz = sorted(fixed)
    fa = [np.asarray(fixed[z][1], dtype=float) for z in fz]
    ch = BT._AnchorChain(m, ctl.nnode, np.asarray(ctl.z), ctl.act, ctl.nxt, fa,
                         {z: len(m.cls[z]) for z in m.cls})
    bad = ch.bad()
    good, A = ch.matrix(bad)
    assert len(good)
    xs = np.asarray(spl.spsolve(A.tocsc(), ch.c[good])).ravel()
    rng = np.random.default_rng(1)
    for scale in (1e-9, 1e-6, 1e-3, 1e-1):
        x = np.full(ch.N, np.inf)
        x[good] = xs + scale * rng.standard_normal(len(good))
        err = ch.err_bound(bad, x)
        assert np.abs(x[good] - xs).max() <= err


@settings(max_examples=30, deadline=None,
          suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(small_pomdps(), hst.booleans())
def test_screened_trials_keep_the_rounds(problem, with_fixed):
    """Screening trials (``SCREEN``: a solve stops once its iterate is provably worse at
    the roots) drops only trials that the full solve rejects too: the same controller,
    bit for bit."""
    win = _win(problem)
    assume(win.almost_sure)
    got = _setup(problem, win)
    assume(got is not None)
    m, fv, up, bot, search, fixed = got
    roots = [(b.z, b.x) for _, b in search.roots]
    old = BT.SCREEN
    try:
        out = []
        for rt in (False, True):
            BT.SCREEN = rt
            out.append(BT.anchor_controller(m, fv, None, fixed if with_fixed else {}, roots,
                                            delta=0.2, rounds=10))
    finally:
        BT.SCREEN = old
    a, b = out
    assume(a is not None)
    assert b is not None
    assert a.stats["rounds"] == b.stats["rounds"]
    assert a.act.tolist() == b.act.tolist() and a.nxt.tolist() == b.nxt.tolist()
    assert a.stats["root"] == b.stats["root"]
    assert all(np.array_equal(u, v) for u, v in zip(a.alpha, b.alpha))


@settings(max_examples=60, deadline=None)
@given(hst.integers(1, 30), hst.integers(0, 2 ** 31 - 1))
def test_reach_back_on_the_csr_is_the_edge_list_one(n, seed):
    import scipy.sparse as sp

    rng = np.random.default_rng(seed)
    ne = int(rng.integers(0, 3 * n))
    src, dst = rng.integers(0, n, ne), rng.integers(0, n, ne)
    start = rng.random(n) < 0.2
    P = sp.csr_matrix((rng.random(ne), (src, dst)), shape=(n, n))
    assert BT._reach_back_csr(P, start).tolist() == BT._reach_back(n, src, dst, start).tolist()


def _tiger_chain():
    problem = noisy_tiger()
    win = _win(problem)
    m, fv, up, bot, search, fixed = _setup(problem, win)
    roots = [(b.z, b.x) for _, b in search.roots]
    ctl = BT.anchor_controller(m, fv, None, fixed, roots, rounds=0)
    fa = [np.asarray(fixed[z][1], dtype=float) for z in sorted(fixed)]
    ch = BT._AnchorChain(m, ctl.nnode, np.asarray(ctl.z), ctl.act, ctl.nxt, fa,
                         {z: len(m.cls[z]) for z in m.cls})
    return m, ctl, fa, ch, sorted(fixed)


def test_all_good_chain_matrix_is_the_reindexed_one():
    """With no bad pair ``matrix`` builds I − P from the kept P; with bad pairs from the
    re-indexed good part: the same CSR arrays either way."""
    import scipy.sparse as sp

    m, ctl, fa, ch, _ = _tiger_chain()
    bad = ch.bad()
    assert not bad.any()
    assert not ch.core().any()
    good, A = ch.matrix(bad)
    N = ch.N
    P = ch.full()
    B = (sp.identity(N, format="csr") - P).tocsr()
    assert good.tolist() == list(range(N))
    assert np.array_equal(A.indptr, B.indptr) and np.array_equal(A.indices, B.indices)
    assert np.array_equal(A.data, B.data)
    bad2 = np.zeros(N, dtype=bool)
    bad2[:3] = True
    good2, A2 = ch.matrix(bad2)
    Pd = P.toarray()[np.ix_(good2, good2)]
    assert np.array_equal(A2.toarray(), np.eye(len(good2)) - Pd)


def _same_chain(a, b):
    assert a.N == b.N and np.array_equal(a.off, b.off)
    assert np.array_equal(a.c, b.c) and np.array_equal(a.exitp, b.exitp)
    Pa, Pb = a.full(), b.full()
    assert np.array_equal(Pa.indptr, Pb.indptr) and np.array_equal(Pa.indices, Pb.indices)
    assert np.array_equal(Pa.data, Pb.data)


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(small_pomdps(), hst.integers(0, 2 ** 31 - 1), hst.booleans())
def test_incremental_chain_is_the_full_build(problem, seed, with_fixed):
    """``_AnchorChain(base=...)`` (rows of the changed nodes only, the rest from base) is
    the full build bit for bit — P, costs and exits — for random changes of actions and
    next nodes (anchors, or the fixed node of the class)."""
    win = _win(problem)
    assume(win.almost_sure)
    got = _setup(problem, win)
    assume(got is not None)
    m, fv, up, bot, search, fixed = got
    fixed = fixed if with_fixed else {}
    roots = [(b.z, b.x) for _, b in search.roots]
    ctl = BT.anchor_controller(m, fv, None, fixed, roots, rounds=0, delta=0.2)
    assume(ctl is not None)
    fz = sorted(fixed)
    fa = [np.asarray(fixed[z][1], dtype=float) for z in fz]
    fidx = {z: i for i, z in enumerate(fz)}
    dims = {z: len(m.cls[z]) for z in m.cls}
    zk = np.asarray(ctl.z)
    K = ctl.nnode
    rng = np.random.default_rng(seed)
    base = BT._AnchorChain(m, K, zk, ctl.act, ctl.nxt, fa, dims)
    act, nxt = ctl.act.copy(), ctl.nxt.copy()
    for _ in range(3):
        for k in np.nonzero(rng.random(K) < 0.4)[0].tolist():
            z = int(zk[k])
            a = int(rng.choice(list(m.enabled[z])))
            act[k] = a
            nxt[k] = -1
            for z2 in m.blocks(z, a)[1]:
                opts = np.nonzero(zk == z2)[0].tolist() + ([K + fidx[z2]] if z2 in fidx else [])
                if not opts:
                    break
                nxt[k, z2] = int(rng.choice(opts))
            else:
                continue
            act[k], nxt[k] = base.act[k], base.nxt[k]  # no next node to go to: unchanged
        inc = BT._AnchorChain(m, K, zk, act, nxt, fa, dims, base=base)
        _same_chain(inc, BT._AnchorChain(m, K, zk, act, nxt, fa, dims))
        base = inc


def test_incremental_chain_on_the_tiger_rounds(monkeypatch):
    """The anchor rounds with incremental trial chains give the same controller as with
    full builds (noisy tiger, rounds that change nodes)."""
    problem = noisy_tiger("7/10", 50)
    win = _win(problem)
    m, fv, up, bot, search, fixed = _setup(problem, win)
    roots = [(b.z, b.x) for _, b in search.roots]
    out = []
    for on in (False, True):
        monkeypatch.setattr(BT, "INCREMENTAL_CHAIN", on)
        out.append(BT.anchor_controller(m, fv, None, fixed, roots, rounds=40, delta=0.05))
    a, b = out
    assert a.stats["rounds"] == b.stats["rounds"] > 0
    assert a.act.tolist() == b.act.tolist() and a.nxt.tolist() == b.nxt.tolist()
    assert a.stats["root"] == b.stats["root"]
    assert all(np.array_equal(u, v) for u, v in zip(a.alpha, b.alpha))
