"""Vectorised helpers of ``solve --method bounds``: the bottom controllers and the exact FSC check.

The pieces, all on numpy/scipy arrays built once per model (:class:`Kit`):

* :func:`support_controller` — a proper support-based bottom controller (stage 1 of
  ``bounds.py``). Node (U, j) plays ``ctrl[U][j]`` and moves to (U', (j+1) mod |ctrl[U']|)
  for the successor support U' (lists of length one are plain support-based actions,
  longer lists cycle through Allow(U)). Start: the greedy single action for the corner
  values on every support; supports with a pair that cannot reach T (graph check on the
  pair chain, vectorised) switch to cycling until the chain is proper; then greedy
  improvement rounds (a support switches to one action when that lowers Σ_s Q and the
  chain stays proper). Floats only: the controller's value is re-checked exactly by
  :func:`certify_fsc`.
* :func:`anchor_controller` — a belief-anchor bottom controller on whole observation
  classes (point anchors alone: a most-likely-state controller; plus beliefs met from the
  roots, breadth first or in simulated plays): QMDP action (or the most likely state's
  best action), next = the anchor nearest to the updated anchor belief; evaluated
  on its (node, state) pair chain in floats, improper nodes repaired (next QMDP action,
  then the class controller's nodes), then occupancy-weighted policy-improvement rounds.
  Floats only, like the others: the search keeps what helps, :func:`certify_fsc` checks.
* :func:`certify_fsc` — the exact check of a finite-state controller (stage 3): the
  product chain on the reachable (node, state) pairs is built with array operations, the
  graph check (every reachable pair reaches T) is a backward BFS, and the float values
  rounded up to the dyadic grid X/2^B are checked exactly in int64 arithmetic,

      D·X(n, s) ≥ Cd(s, a_n)·2^B + Σ_t Qd(s, a_n, t)·X(next_n[O(t)], t),

  with D the common denominator of all probabilities and costs, Qd = D·δ and Cd = D·c
  integers (the bound D·max X + max Cd·2^B < 2^62 is checked first, so no product or sum
  overflows; otherwise the caller falls back to Fractions). A few exact upward sweeps
  repair violated rows; the result is the same evidence as ``bounds.certify_upper``'s.
"""

from __future__ import annotations

import math
import time
import weakref
from fractions import Fraction

import numpy as np

_LIM = 1 << 62
_DEBUG = False
_DENSE = 40_000_000  # entries of a dense int64 lookup table (320 MB at most)
# anchor improvement: the shares of changes tried in a round (0.01: on the noisy Hallway2
# one more round, 31.59 -> 31.40, after 0.2 and 0.05 both made the root worse)
FRACS = (1.0, 0.5, 0.2, 0.05, 0.01)
# anchor improvement: a trial's solve stops as soon as its iterate's root value is above the
# current one by more than the iterate's error bound (``_AnchorChain.err_bound``); it
# would be rejected. False: every trial solved to the end (A/B runs). The same controller
# bit for bit; noisy Hallway2 at 120 000 pairs, 35 rounds to the end (session 10, loaded
# machine): 24 of the 56 trials stopped early, 106.6 CPU s against 117.9 and 114.2 off.
SCREEN = True
# anchor improvement: a trial's chain re-uses the rows of the current chain's unchanged
# nodes (``_AnchorChain(base=...)``; the same chain). False: built in full (A/B runs).
# Noisy Hallway2, 12 rounds at 120 000 pairs: chain builds 2.2 CPU s (P included) against
# 3.3 s plus ~1.6 s of P builds for the reachability; the same controller bit for bit.
INCREMENTAL_CHAIN = True


class Kit:
    """Per-action sparse float and integer transition matrices of a problem (cached).

    Built in one pass over ``problem.succ`` into flat (state, successor, numerator,
    denominator) lists per action; the common denominator D and the scaled integers
    D·δ, D·c are computed on int64 arrays when they fit (else on Python integers).
    """

    def __init__(self, problem):
        import scipy.sparse as sp

        self.problem = problem
        n = self.n = problem.n_states
        self.na = len(problem.actions)
        na = self.na
        self.obs = np.asarray(problem.obs, dtype=np.int64)
        self.tmask = np.zeros(n, dtype=bool)
        for s in problem.target:
            self.tmask[s] = True
        rows = [[] for _ in range(na)]  # per action: source state of each entry
        cols = [[] for _ in range(na)]
        qnum = [[] for _ in range(na)]
        qden = [[] for _ in range(na)]
        cst = [[] for _ in range(na)]  # per action: (state, cost) of enabled states
        qs = [[] for _ in range(na)]
        for s, row in enumerate(problem.succ):
            crow = problem.cost[s]
            for a, dist in row.items():
                cst[a].append((s, _frac(crow[a])))
                ts, ps = zip(*dist)
                rows[a].extend([s] * len(ts))
                cols[a].extend(ts)
                qs[a].extend(ps)
        for a in range(na):
            try:  # Fractions (or ints): read the two integers directly
                qnum[a] = [q.numerator for q in qs[a]]
                qden[a] = [q.denominator for q in qs[a]]
            except AttributeError:
                fr = [_frac(q) for q in qs[a]]
                qnum[a] = [q.numerator for q in fr]
                qden[a] = [q.denominator for q in fr]
        del qs
        dens = set()
        for a in range(na):
            dens.update(qden[a])
            dens.update(c.denominator for _, c in cst[a])
        den = 1
        for d in dens:
            if den % d:
                den = den * d // math.gcd(den, d)
        self.D = den
        self.intok = den < _LIM
        self.P, self.Q, self.Qobj, self.cost, self.cint, self.cobj, self.en = \
            [], [], [], [], [], [], []
        cint_ok = self.intok
        maxc = 0
        for a in range(na):
            en = np.zeros(n, dtype=bool)
            st = np.array([s for s, _ in cst[a]], dtype=np.int64)
            en[st] = True
            cf = np.zeros(n)
            cf[st] = [float(c) for _, c in cst[a]]
            cd = [c.numerator * (den // c.denominator) for _, c in cst[a]]
            co = np.zeros(n, dtype=object)
            co[st] = cd
            maxc = max([maxc] + cd)
            src = np.array(rows[a], dtype=np.int64)
            ptr = np.zeros(n + 1, dtype=np.int64)
            np.cumsum(np.bincount(src, minlength=n), out=ptr[1:])
            ci = np.array(cols[a], dtype=np.int64)
            qv = [x * (den // d) for x, d in zip(qnum[a], qden[a])]
            qo = np.empty(len(qv), dtype=object)
            qo[:] = qv
            if self.intok:
                qi = np.array(qv, dtype=np.int64)
                pv = qi / float(den) if den < (1 << 53) else np.array([x / den for x in qv])
            else:
                qi = None
                pv = np.array([x / den for x in qv], dtype=float)
            self.P.append(sp.csr_matrix((pv.astype(float), ci, ptr), shape=(n, n)))
            self.Qobj.append(qo)
            self.Q.append(qi)
            self.cobj.append(co)
            self.cost.append(cf)
            self.en.append(en)
            self.cint.append(co)  # replaced by int64 arrays below when they fit
        self.maxc = maxc
        cint_ok = cint_ok and maxc < _LIM
        self.cint = [c.astype(np.int64) if cint_ok else None for c in self.cint]
        self.succsets = _SuccSets(self)


class _SuccSets:
    """``kit.succsets[a][s]`` = frozenset of the successors of s under a, built per action
    on first use (the vectorised code reads ``P[a]`` instead)."""

    def __init__(self, kit: Kit):
        self.kit = kit
        self.per: dict = {}

    def __getitem__(self, a):
        got = self.per.get(a)
        if got is None:
            P = self.kit.P[a]
            ip, ix = P.indptr.tolist(), P.indices.tolist()
            got = self.per[a] = [frozenset(ix[ip[s]:ip[s + 1]]) for s in range(self.kit.n)]
        return got


def _frac(x) -> Fraction:
    return x if isinstance(x, Fraction) else Fraction(x)


_KITS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def kit_of(m) -> Kit:
    """The :class:`Kit` of ``m.problem`` (or of ``m`` itself when it is a problem), built
    once per problem (so ``bounds.exact_corners`` and stage 1 share it)."""
    problem = getattr(m, "problem", m)
    k = _KITS.get(problem)
    if k is None:
        k = _KITS[problem] = Kit(problem)
    return k


def _expand(csr, rows: np.ndarray, with_idx: bool = False):
    """Return (entry owner index into ``rows``, column, data[, entry index]) of CSR rows."""
    ip = csr.indptr
    starts = ip[rows]
    lens = ip[rows + 1] - starts
    tot = int(lens.sum())
    if tot == 0:
        e = np.zeros(0, dtype=np.int64)
        return (e, e, csr.data[:0], e) if with_idx else (e, e, csr.data[:0])
    owner = np.repeat(np.arange(len(rows), dtype=np.int64), lens)
    first = np.cumsum(lens) - lens
    idx = np.arange(tot, dtype=np.int64) - np.repeat(first, lens) + np.repeat(starts, lens)
    if with_idx:
        return owner, csr.indices[idx].astype(np.int64), csr.data[idx], idx
    return owner, csr.indices[idx].astype(np.int64), csr.data[idx]


def _rowsum(src: np.ndarray, w: np.ndarray, n: int, dt=object) -> np.ndarray:
    """Return Σ_{e: src[e] = i} w[e] for i < n, exact (object or int64 arrays)."""
    out = np.zeros(n, dtype=dt)
    if not len(src):
        return out
    perm = np.argsort(src, kind="stable")
    ss, ww = src[perm], w[perm]
    starts = np.concatenate([[0], np.nonzero(np.diff(ss))[0] + 1])
    out[ss[starts]] = np.add.reduceat(ww, starts)
    return out


def _reach_back(n: int, src: np.ndarray, dst: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Return the mask of vertices with a path (edges src→dst) into the ``start`` mask."""
    import scipy.sparse as sp

    from scipy.sparse.csgraph import breadth_first_order

    seeds = np.nonzero(start)[0]
    reach = np.zeros(n, dtype=bool)
    if not len(seeds):
        return reach
    # one breadth-first search (in C) on the reversed edges from an extra vertex n with an
    # edge to every start vertex (a frontier loop with np.unique took a fifth of the anchor
    # controller's time on the noisy Hallway2)
    rows = np.concatenate([np.asarray(dst, dtype=np.int64), np.full(len(seeds), n, dtype=np.int64)])
    cols = np.concatenate([np.asarray(src, dtype=np.int64), seeds])
    back = sp.csr_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n + 1, n + 1))
    got = breadth_first_order(back, n, directed=True, return_predecessors=False)
    reach[got[got < n]] = True
    return reach


# ---------------------------------------------------------------------------------------
# The support controller.

def _reach_back_csr(P, start: np.ndarray) -> np.ndarray:
    """:func:`_reach_back` on the edges of the CSR matrix ``P`` (its stored entries): the
    reversed graph is P's transpose (a linear-time conversion, no sort) plus a vertex n
    with an edge to every start vertex (noisy Hallway2, 6.8 M edges: 0.05 s against
    0.17 s to build the reversed graph from the edge lists)."""
    from scipy.sparse.csgraph import breadth_first_order

    n = P.shape[0]
    seeds = np.nonzero(start)[0]
    reach = np.zeros(n, dtype=bool)
    if not len(seeds):
        return reach
    import scipy.sparse as sp

    PT = P.T.tocsr()
    indptr = np.concatenate([PT.indptr.astype(np.int64), [PT.indptr[-1] + len(seeds)]])
    indices = np.concatenate([PT.indices.astype(np.int64), seeds])
    back = sp.csr_matrix((np.ones(len(indices)), indices, indptr), shape=(n + 1, n + 1))
    got = breadth_first_order(back, n, directed=True, return_predecessors=False)
    reach[got[got < n]] = True
    return reach


def _merge_rows(Pold, Pnew, off: np.ndarray, todo: np.ndarray):
    """The CSR matrix with the rows off[k]..off[k+1] of the nodes k in ``todo`` (sorted)
    from ``Pnew`` and all other rows from ``Pold`` (both canonical CSR of one shape)."""
    import scipy.sparse as sp

    ipo, ipn = Pold.indptr, Pnew.indptr
    inds, data = [], []
    prev = 0
    for k in todo.tolist():
        r0, r1 = int(off[k]), int(off[k + 1])
        inds += [Pold.indices[ipo[prev]:ipo[r0]], Pnew.indices[ipn[r0]:ipn[r1]]]
        data += [Pold.data[ipo[prev]:ipo[r0]], Pnew.data[ipn[r0]:ipn[r1]]]
        prev = r1
    inds.append(Pold.indices[ipo[prev]:])
    data.append(Pold.data[ipo[prev]:])
    n = Pold.shape[0]
    rmask = np.zeros(n, dtype=bool)
    for k in todo.tolist():
        rmask[off[k]:off[k + 1]] = True
    L = np.where(rmask, np.diff(ipn), np.diff(ipo))
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(L, out=indptr[1:])
    ind = np.concatenate(inds)
    if indptr[-1] < (1 << 31) - 1:
        indptr, ind = indptr.astype(np.int32), ind.astype(np.int32, copy=False)
    P = sp.csr_matrix((np.concatenate(data), ind, indptr), shape=Pold.shape)
    P.has_canonical_format = True
    return P


def _lookup(k: np.ndarray, dense, keys: np.ndarray, vals, missing: str) -> np.ndarray:
    """Map the integer keys k through a dense table (entries < 0: absent) when there is
    one, else through the sorted ``keys`` (values ``vals``, or the key's index when None);
    RuntimeError(missing) when a key is absent."""
    if dense is not None:
        v = dense[k]
        if len(v) and v.min() < 0:
            raise RuntimeError(missing)
        return v
    i = np.searchsorted(keys, k)
    if len(k) and (i.max() >= len(keys) or (keys[i] != k).any()):
        raise RuntimeError(missing)
    return i if vals is None else vals[i]


class _Supports:
    """Controller supports (node sets) with their states laid out contiguously.

    Support mode: the winning supports reachable under Allow, ``update`` = the support
    update, ``allow`` = Allow(U). Class mode: the whole non-target observation classes,
    ``update(U, a)`` = the classes reached, ``allow`` = the enabled actions.
    """

    def __init__(self, m, win, sup: list, allow: list | None = None, update=None):
        self.m, self.win, self.sup = m, win, sup
        self.allow = allow if allow is not None else [tuple(win.allow[u]) for u in sup]
        self.update = update if update is not None else m.update
        n = m.n
        self.sid = {u: i for i, u in enumerate(sup)}
        st = [np.array(sorted(u), dtype=np.int64) for u in sup]
        self.size = np.array([len(x) for x in st], dtype=np.int64)
        self.off = np.concatenate([[0], np.cumsum(self.size)]).astype(np.int64)
        self.states = np.concatenate(st) if st else np.zeros(0, dtype=np.int64)
        self.owner = np.repeat(np.arange(len(sup), dtype=np.int64), self.size)
        self.gkey = self.owner * n + self.states  # sorted: supports in order, states sorted
        # successor support ids per (U, a, z): key (uid * na + a) * nobs + z -> uid'
        na, nz = len(m.problem.actions), m.problem.n_obs
        keys, vals = [], []
        for i, u in enumerate(sup):
            for a in self.allow[i]:
                for z, u2 in self.update(u, a).items():
                    if z in m.tobs:
                        continue
                    j = self.sid.get(u2)
                    if j is None:
                        raise RuntimeError("successor support outside the allowed supports")
                    keys.append((i * na + a) * nz + z)
                    vals.append(j)
        order = np.argsort(np.array(keys, dtype=np.int64), kind="stable")
        self.ukeys = np.array(keys, dtype=np.int64)[order]
        self.uvals = np.array(vals, dtype=np.int64)[order]
        self.na, self.nz = na, nz
        K = len(sup)
        # dense lookup tables where they fit (else binary search on the sorted keys)
        self.udense = None
        if K * na * nz <= _DENSE:
            self.udense = np.full(K * na * nz, -1, dtype=np.int64)
            self.udense[self.ukeys] = self.uvals
        self.pdense = None
        if K * n <= _DENSE:
            self.pdense = np.full(K * n, -1, dtype=np.int64)
            self.pdense[self.gkey] = np.arange(len(self.gkey), dtype=np.int64)

    def next_support(self, uid: np.ndarray, a, z: np.ndarray) -> np.ndarray:
        k = (uid * self.na + a) * self.nz + z
        return _lookup(k, self.udense, self.ukeys, self.uvals, "missing support update")

    def pos(self, uid: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Index of (t, U_uid) in the contiguous support-state layout."""
        k = uid * self.m.n + t
        return _lookup(k, self.pdense, self.gkey, None, "state outside its support")


class _Chain:
    """The pair chain of a controller ``ctrl`` {uid: [actions]} (floats)."""

    def __init__(self, S: _Supports, kit: Kit, ctrl: list):
        self.ctrl = ctrl
        K = len(S.sup)
        nlen = np.array([len(c) for c in ctrl], dtype=np.int64)
        self.first = np.concatenate([[0], np.cumsum(nlen)]).astype(np.int64)  # node of (U, 0)
        nnode = int(self.first[-1])
        node_sup = np.repeat(np.arange(K, dtype=np.int64), nlen)
        node_j = np.arange(nnode, dtype=np.int64) - self.first[node_sup]
        node_act = np.array([a for c in ctrl for a in c], dtype=np.int64)
        psize = S.size[node_sup]
        self.poff = np.concatenate([[0], np.cumsum(psize)]).astype(np.int64)  # pair offset of node
        npair = int(self.poff[-1])
        pnode = np.repeat(np.arange(nnode, dtype=np.int64), psize)
        # state position within its support
        local = np.arange(npair, dtype=np.int64) - self.poff[pnode]
        pstate = S.states[S.off[node_sup[pnode]] + local]
        self.nnode, self.npair = nnode, npair
        self.node_sup, self.node_j, self.node_act = node_sup, node_j, node_act
        self.pnode, self.pstate, self.local = pnode, pstate, local
        self.nlen = nlen
        c = np.zeros(npair)
        exitp = np.zeros(npair, dtype=bool)
        src, dst, pr = [], [], []
        pact = node_act[pnode]
        for a in np.unique(pact):
            sel = np.nonzero(pact == a)[0]
            c[sel] = kit.cost[a][pstate[sel]]
            own, t, q = _expand(kit.P[a], pstate[sel])
            s_pair = sel[own]
            tg = kit.tmask[t]
            exitp[s_pair[tg]] = True
            s_pair, t, q = s_pair[~tg], t[~tg], q[~tg]
            nd = pnode[s_pair]
            u2 = S.next_support(node_sup[nd], int(a), kit.obs[t])
            j2 = (node_j[nd] + 1) % nlen[u2]
            d_node = self.first[u2] + j2
            d_pair = self.poff[d_node] + (S.pos(u2, t) - S.off[u2])
            src.append(s_pair)
            dst.append(d_pair)
            pr.append(q)
        self.src = np.concatenate(src) if src else np.zeros(0, dtype=np.int64)
        self.dst = np.concatenate(dst) if dst else np.zeros(0, dtype=np.int64)
        self.pr = np.concatenate(pr) if pr else np.zeros(0)
        self.c, self.exitp = c, exitp

    def proper(self) -> np.ndarray:
        return _reach_back(self.npair, self.src, self.dst, self.exitp)

    def solve(self) -> np.ndarray:
        import scipy.sparse as sp
        import scipy.sparse.linalg as spl

        n = self.npair
        if n > SCC_SOLVE:
            return scc_solve(sp.csr_matrix((self.pr, (self.src, self.dst)), shape=(n, n)),
                             self.c)
        mat = sp.csc_matrix((self.pr, (self.src, self.dst)), shape=(n, n))
        a = sp.identity(n, format="csc") - mat
        return np.atleast_1d(spl.spsolve(a, self.c) if n > 1 else self.c / a.toarray()[0, 0])


# Chains with more pairs than this are solved block by block (:func:`scc_solve`). PAYNT's
# rocks-4-20 (215 041 states): its class controller's chain has 459 521 pairs in 154 129
# strongly connected components, 16 of them with 19 088 pairs each; one spsolve took 82 s
# on a loaded machine, the blocks 37 s (the same values up to 1e-10; one LU of the whole
# chain with the MMD ordering: 156 s). Smaller chains keep the single spsolve.
SCC_SOLVE = 100_000


def scc_solve(P, c: np.ndarray) -> np.ndarray:
    """x = c + P·x for a chain whose every pair reaches an exit (I − P nonsingular), one
    strongly connected component at a time: components by depth in the condensation
    (depth 0: no successor outside; an edge between components goes to a smaller depth),
    so each depth's components see only solved values; singletons by division, larger
    components by a sparse LU each (minimum-degree ordering on AᵀA + A: a third less time
    than the default on rocks-4-20's components)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl
    from scipy.sparse.csgraph import connected_components

    n = P.shape[0]
    k, lab = connected_components(P, directed=True, connection="strong")
    coo = P.tocoo()
    a, b = lab[coo.row], lab[coo.col]
    cross = a != b
    e = np.unique(a[cross].astype(np.int64) * k + b[cross])
    ea, eb = e // k, e % k  # condensation edges ea -> eb
    rem = np.bincount(ea, minlength=k)  # successors not yet given a depth
    order = np.argsort(eb, kind="stable")
    pa = ea[order]
    start = np.searchsorted(eb[order], np.arange(k + 1))
    depth = np.zeros(k, dtype=np.int64)
    front, d = np.flatnonzero(rem == 0), 0
    while len(front):
        depth[front] = d
        preds = pa[np.concatenate([np.arange(start[f], start[f + 1]) for f in front.tolist()])]
        np.subtract.at(rem, preds, 1)
        u = np.unique(preds)
        front, d = u[rem[u] == 0], d + 1
    sizes = np.bincount(lab, minlength=k)
    lev = depth[lab]
    by = np.argsort(lev, kind="stable")
    cut = np.searchsorted(lev[by], np.arange(d + 1))
    x = np.zeros(n)
    for i in range(d):
        idx = by[cut[i]:cut[i + 1]]
        R = P[idx]
        rhs = c[idx] + R @ x  # x is 0 on this depth: only solved successors count
        B = R[:, idx]
        li = lab[idx]
        one = sizes[li] == 1
        if one.any():
            j = np.flatnonzero(one)
            x[idx[j]] = rhs[j] / (1.0 - B.diagonal()[j])
        for comp in np.unique(li[~one]).tolist():
            j = np.flatnonzero(li == comp)
            A = (sp.identity(len(j), format="csc") - B[j][:, j]).tocsc()
            x[idx[j]] = spl.splu(A, permc_spec="MMD_AT_PLUS_A").solve(rhs[j])
    return x


def _q_all(S: _Supports, kit: Kit, ch: _Chain, x: np.ndarray, acts: dict) -> dict:
    """Return {a: array over supports of Σ_{s∈U} Q(s, U, a)} (nan where a ∉ Allow(U)).

    The successors are valued at the nodes (U', 1 mod |ctrl[U']|), as after one step of
    the current controller.
    """
    K = len(S.sup)
    out = {}
    for a, uids in acts.items():
        uids = np.asarray(uids, dtype=np.int64)
        if not len(uids):
            continue
        rows = np.concatenate([np.arange(S.off[u], S.off[u + 1]) for u in uids])
        rsup = S.owner[rows]
        st = S.states[rows]
        tot = kit.cost[a][st].copy()
        own, t, q = _expand(kit.P[a], st)
        keep = ~kit.tmask[t]
        own, t, q = own[keep], t[keep], q[keep]
        u2 = S.next_support(rsup[own], a, kit.obs[t])
        d_node = ch.first[u2] + (1 % ch.nlen[u2])
        d_pair = ch.poff[d_node] + (S.pos(u2, t) - S.off[u2])
        tot += np.bincount(own, weights=q * x[d_pair], minlength=len(rows))
        v = np.full(K, np.nan)
        v[uids] = np.bincount(rsup, weights=tot, minlength=K)[uids]
        out[a] = v
    return out


def class_supports(m, win):
    """Return the class-mode :class:`_Supports` (one support per non-target observation
    class) when every non-target state is winning, else None."""
    from .bounds import _winning_states

    p = m.problem
    good = _winning_states(win, p.target)
    if len(good) + len(p.target) < p.n_states:
        return None
    cls = {z: frozenset(int(s) for s in st) for z, st in m.cls.items() if z not in m.tobs}
    sup = [cls[z] for z in sorted(cls)]
    allow = [tuple(p.enabled(min(u))) for u in sup]
    kit = kit_of(m)
    zof = {u: z for z, u in cls.items()}

    def update(u, a):
        t = _expand(kit.P[a], m.cls[zof[u]])[1]
        return {z: cls[z] for z in np.unique(kit.obs[t]).tolist() if z in cls}

    return _Supports(m, win, sup, allow, update)


def _uniform_values(S: _Supports, kit: Kit, ch1: _Chain, acts: dict, allow: list):
    """Float values of the uniform σ_allow on the support chain (pairs (s, U)), or None.

    ``ch1`` is any single-action chain (its layout: one node per support). None when the
    chain does not reach T from every pair (then it has no finite value).
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl

    K = len(S.sup)
    share = np.array([1.0 / len(al) for al in allow])
    n = ch1.npair
    c = np.zeros(n)
    src, dst, pr = [], [], []
    exitp = np.zeros(n, dtype=bool)
    for a, uids in acts.items():
        uids = np.asarray(uids, dtype=np.int64)
        rows = np.concatenate([np.arange(S.off[u], S.off[u + 1]) for u in uids])
        rsup = S.owner[rows]
        st = S.states[rows]
        c[rows] += share[rsup] * kit.cost[a][st]
        own, t, q = _expand(kit.P[a], st)
        tg = kit.tmask[t]
        exitp[rows[own[tg]]] = True
        own, t, q = own[~tg], t[~tg], q[~tg]
        u2 = S.next_support(rsup[own], a, kit.obs[t])
        src.append(rows[own])
        dst.append(ch1.poff[ch1.first[u2]] + (S.pos(u2, t) - S.off[u2]))
        pr.append(q * share[rsup[own]])
    src = np.concatenate(src) if src else np.zeros(0, dtype=np.int64)
    dst = np.concatenate(dst) if dst else np.zeros(0, dtype=np.int64)
    pr = np.concatenate(pr) if pr else np.zeros(0)
    if not _reach_back(n, src, dst, exitp).all():
        return None
    mat = sp.csc_matrix((pr, (src, dst)), shape=(n, n))
    a_ = sp.identity(n, format="csc") - mat
    del K
    return np.atleast_1d(spl.spsolve(a_, c) if n > 1 else c / a_.toarray()[0, 0])


def support_controller(m, win, sup, corner: np.ndarray, deadline: float | None,
                       rounds: int = 30, min_gain: float = 1e-3):
    """Return (supports, chain, x) of a proper support controller (see the module docstring).

    ``sup``: the list of supports, or a ready :class:`_Supports` (class mode). ``None``
    when even cycling through Allow everywhere is not proper (or the deadline passed
    before a proper controller was found).
    """
    kit = kit_of(m)
    S = sup if isinstance(sup, _Supports) else _Supports(m, win, sup)
    sup = S.sup
    K = len(sup)
    allow = S.allow
    acts: dict[int, list[int]] = {}
    for i, al in enumerate(allow):
        for a in al:
            acts.setdefault(a, []).append(i)
    # the actions of each support ranked by Σ_s Q for the corner values (one-step
    # look-ahead), else for the values of the uniform σ_allow on the support chain
    # (policy iteration's first step); improper supports move down their ranking, then
    # cycle through Allow
    ch = None
    for how in ("corner", "uniform"):
        qc = np.full((K, kit.na), np.inf)
        if how == "corner":
            cv = np.where(kit.tmask, 0.0, corner)
            for a, uids in acts.items():
                g = kit.cost[a] + kit.P[a] @ cv
                gs = np.add.reduceat(g[S.states], S.off[:-1]) if K else np.zeros(0)
                uids = np.asarray(uids)
                qc[uids, a] = gs[uids]
        else:
            ch1 = _Chain(S, kit, [[allow[i][0]] for i in range(K)])  # one node per support
            xu = _uniform_values(S, kit, ch1, acts, allow)
            if xu is None:
                return None
            for a, v in _q_all(S, kit, ch1, xu, acts).items():
                ok = ~np.isnan(v)
                qc[ok, a] = v[ok]
        rank = np.argsort(qc, axis=1, kind="stable")
        ctrl = [[int(rank[i, 0])] for i in range(K)]
        tries = np.zeros(K, dtype=np.int64)
        cycling = np.zeros(K, dtype=bool)
        while True:
            ch = _Chain(S, kit, ctrl)
            reach = ch.proper()
            if reach.all():
                break
            bad = np.unique(ch.node_sup[ch.pnode[~reach]])
            new = bad[~cycling[bad]]
            if _DEBUG:
                print("bottom proper", how, len(bad), len(new), ch.npair, flush=True)
            if deadline is not None and time.monotonic() > deadline:
                return None
            if not len(new):
                ch = None
                break
            for i in new.tolist():
                tries[i] += 1
                if tries[i] < len(allow[i]):
                    ctrl[i] = [int(rank[i, tries[i]])]
                else:
                    ctrl[i] = list(allow[i])
                    cycling[i] = True
        if ch is not None:
            break
    if ch is None:
        return None
    x = ch.solve()
    init = sorted({S.sid.get(u, -1) for u in win.initial} - {-1})
    if not init:  # class mode: the classes of the initial supports
        z0 = {int(kit.obs[min(u)]) for u in win.initial}
        init = [i for i, u in enumerate(sup) if int(kit.obs[min(u)]) in z0]
    v_init = float(sum(x[ch.poff[ch.first[k]]:ch.poff[ch.first[k] + 1]].sum() for k in init))
    for _rnd in range(rounds):
        if deadline is not None and time.monotonic() > deadline:
            break
        q = _q_all(S, kit, ch, x, acts)
        # current value per support: min over its nodes of Σ_s x
        nodesum = np.add.reduceat(x, ch.poff[:-1]) if ch.nnode else np.zeros(0)
        cur = np.full(K, np.inf)
        np.minimum.at(cur, ch.node_sup, nodesum)
        bestq = cur.copy()
        choice = np.full(K, -1, dtype=np.int64)
        for a, v in q.items():
            better = np.nan_to_num(v, nan=np.inf) < bestq - 1e-9 * (1 + np.abs(bestq))
            bestq[better] = v[better]
            choice[better] = a
        changed = np.nonzero(choice >= 0)[0]
        if not len(changed):
            break
        trial = list(ctrl)
        for i in changed.tolist():
            trial[i] = [int(choice[i])]
        ch2 = _Chain(S, kit, trial)
        reach = ch2.proper()
        if not reach.all():
            badsup = set(np.unique(ch2.node_sup[ch2.pnode[~reach]]).tolist())
            keep = [i for i in changed.tolist() if i not in badsup]
            if not keep:
                break
            trial = list(ctrl)
            for i in keep:
                trial[i] = [int(choice[i])]
            ch2 = _Chain(S, kit, trial)
            if not ch2.proper().all():
                break
        ctrl, ch = trial, ch2
        x = ch.solve()
        v = float(sum(x[ch.poff[ch.first[k]]:ch.poff[ch.first[k] + 1]].sum() for k in init))
        if v > v_init * (1 - min_gain):
            break  # the initial supports' value no longer improves: leave the rest to search
        v_init = v
        if _DEBUG:
            print("bottom round", _rnd, len(changed), ch.npair, float(x[0]), flush=True)
    return S, ch, x


def preload_arrays(bottom, S: _Supports, ch: _Chain, x: np.ndarray) -> None:
    """Add the controller's nodes to ``bottom.upper`` (the fast form of ``_Bottom.preload``)."""
    m, up = bottom.m, bottom.upper
    base = len(up.nodes)
    kit = kit_of(m)
    for nd in range(ch.nnode):
        k = int(ch.node_sup[nd])
        u = S.sup[k]
        z = int(kit.obs[S.states[S.off[k]]])
        alpha = np.zeros(len(m.cls[z]))
        bad = np.ones(len(m.cls[z]), dtype=bool)
        st = S.states[S.off[k]:S.off[k + 1]]
        ps = m.pos[st]
        alpha[ps] = x[ch.poff[nd]:ch.poff[nd + 1]]
        bad[ps] = False
        a = int(ch.node_act[nd])
        nxt = {}
        j2 = (int(ch.node_j[nd]) + 1)
        for z2, u2 in S.update(u, a).items():
            if z2 not in m.tobs:
                k2 = S.sid[u2]
                nxt[z2] = base + int(ch.first[k2]) + j2 % int(ch.nlen[k2])
        up.nodes.append((z, a, nxt))
        up.alpha.append((alpha, bad))
        up.val[z].add(np.where(bad, 0.0, alpha))
        up.bad[z].add(bad.astype(float))
        up.ids[z].append(base + nd)
        if ch.node_j[nd] == 0 and u not in bottom.node_of:
            bottom.node_of[u] = base + nd
            bottom.pol[u] = a
    bottom.preloaded = True


# ---------------------------------------------------------------------------------------
# Exact check of a finite-state controller.

class _Screened(Exception):
    """An anchor trial's solve stopped: its root value is worse than the bound."""


class Timeout(Exception):
    pass


class _Stepper:
    """The rows of given pairs of a controller's product chain (:func:`fsc_pairs`):
    ``step(keys, want_q)`` = (row owner index into keys, successor state, successor node,
    D·δ (int64 with ``qint``, else Python integers) or None, float δ), or None when an
    action is not enabled or a successor observation has no next node."""

    def __init__(self, kit: Kit, nodes: list, node_act: np.ndarray, qint: bool = True):
        self.kit, self.node_act, self.qint = kit, node_act, qint and kit.intok
        nz = self.nz = kit.problem.n_obs
        nk, nv = [], []
        for i, (_, _, nxt) in enumerate(nodes):
            for z, j in nxt.items():
                nk.append(i * nz + z)
                nv.append(j)
        nk = np.array(nk, dtype=np.int64)
        order = np.argsort(nk, kind="stable")
        self.nk, self.nv = nk[order], np.array(nv, dtype=np.int64)[order]

    def __call__(self, keys, want_q=True):
        kit, nk, nv, nz, qint = self.kit, self.nk, self.nv, self.nz, self.qint
        n = kit.n
        nd, st = keys // n, keys % n
        out_src, out_t, out_nd2, out_q, out_qf = [], [], [], [], []
        act = self.node_act[nd]
        for a in np.unique(act):
            sel = np.nonzero(act == a)[0]
            if not kit.en[a][st[sel]].all():
                return None
            own, t, qf, ei = _expand(kit.P[a], st[sel], True)
            s_idx = sel[own]
            tg = kit.tmask[t]
            s_idx, t, qf, ei = s_idx[~tg], t[~tg], qf[~tg], ei[~tg]
            qi = (kit.Q[a] if qint else kit.Qobj[a])[ei] if want_q else ei
            k = nd[s_idx] * nz + kit.obs[t]
            pos = np.searchsorted(nk, k)
            if len(k) and (pos.max() >= len(nk) or (nk[np.minimum(pos, len(nk) - 1)] != k).any()):
                return None
            out_src.append(s_idx)
            out_t.append(t)
            out_nd2.append(nv[pos])
            out_q.append(qi)
            out_qf.append(qf)
        cat = (lambda xs, dt: np.concatenate(xs) if xs else np.zeros(0, dtype=dt))
        return (cat(out_src, np.int64), cat(out_t, np.int64), cat(out_nd2, np.int64),
                cat(out_q, np.int64 if qint else object) if want_q else None,
                cat(out_qf, np.float64))


def _search_pairs(step, frontier: np.ndarray, n: int, deadline, fresh,
                  out: list | None = None) -> bool:
    """Breadth-first search of the product pairs (key node·n + state) from ``frontier``
    (already marked visited); ``fresh(cand)`` returns the candidates not visited yet and
    marks them (:func:`_fresh_mask`, :func:`_fresh_set`); each new layer is appended to
    ``out``. False when ``step`` finds a bad pair (the caller gives up)."""
    while len(frontier):
        if deadline is not None and time.monotonic() > deadline:
            raise Timeout
        got = step(frontier, False)
        if got is None:
            return False
        _, t, nd2, _, _ = got
        frontier = fresh(np.unique(nd2 * n + t))
        if out is not None:
            out.append(frontier)
    return True


def _fresh_mask(mask: np.ndarray):
    """Visited pairs as a flat boolean mask over node·n + state."""
    def fresh(cand):
        new = cand[~mask[cand]]
        mask[new] = True
        return new
    return fresh


def _fresh_set(seen: set):
    """Visited pairs as a set of keys (when the flat mask would be too large)."""
    def fresh(cand):
        new = cand[np.fromiter((k not in seen for k in cand.tolist()), dtype=bool,
                               count=len(cand))]
        seen.update(new.tolist())
        return new
    return fresh


def fsc_pairs(kit: Kit, nodes: list, init_pairs: list, deadline: float | None,
              qint: bool = False):
    """Reachable (node, state) pairs of the product chain and its rows (arrays).

    Returns (keys sorted, src, dst, qint, qf, exit mask, node_act) or None when an
    action is not enabled or a successor observation has no next node. The integer
    probabilities D·δ are Python integers (object arrays), or int64 with ``qint``
    (only when ``kit.intok``: D < 2^62, so they and their row sums ≤ D fit).
    """
    qint = qint and kit.intok
    n = kit.n
    node_act = np.array([a for _, a, _ in nodes], dtype=np.int64)
    step = _Stepper(kit, nodes, node_act, qint)

    start = np.unique(np.array([nd * n + s for nd, s in init_pairs if not kit.tmask[s]],
                               dtype=np.int64))
    dense = len(nodes) * n <= _DENSE
    if dense:  # visited pairs as a flat mask (else a set of keys)
        mask = np.zeros(len(nodes) * n, dtype=bool)
        mask[start] = True
    else:
        seen = set(start.tolist())
    if not _search_pairs(step, start, n, deadline,
                         _fresh_mask(mask) if dense else _fresh_set(seen)):
        return None
    keys = np.nonzero(mask)[0].astype(np.int64) if dense else np.array(sorted(seen),
                                                                       dtype=np.int64)
    got = step(keys)
    if got is None:
        return None
    si, t, nd2, qi, qf = got
    dst = np.searchsorted(keys, nd2 * n + t)
    qsum = _rowsum(si, qi, len(keys), np.int64 if qint else object)
    exitp = (qsum < kit.D).astype(bool)
    return keys, si, dst, qi, qf, exitp, node_act


class PairCache:
    """The reachable pairs and rows of the last controller :func:`fsc_pairs_cached` built
    (for the next check of a grown or re-pointed controller).

    ``sig[i]`` = (z, a, sorted next items) of node i when the rows were built; ``keys``
    the reachable pair keys (sorted), ``ptr`` the row starts (rows sorted by source),
    ``dst`` (indices into ``keys``) and ``q`` (int64 D·δ) the entries. A pair's row is a
    function of its state and its node's (a, next) alone (and of the kit), so a pair whose
    node has the same signature has the same row."""

    def __init__(self):
        self.kit = None
        self.sig: list = []
        self.keys = None
        self.ptr = None
        self.dst = None
        self.q = None
        self.stats = {"full": 0, "incremental": 0, "expanded": 0, "kept": 0}


INCREMENTAL = True  # certify_fsc with a PairCache re-uses the rows of unchanged nodes (A/B)
# Memory (session 10, noisy Hallway2 300 s jobs 1, RSS sampled every 0.1 s by phase): the
# run's peak, 5.8 GB, is in the last upper checks' fsc_pairs_cached (2223 nodes): RSS
# climbs 3.5 → 5.7 GB within it in 8 s over a search state of ~3.0 GB (the whole
# bounds() outside the checks: 3.15 GB); the anchor stage peaks at 0.93 GB, the FIB at
# 0.14 GB. The expansion's per-entry temporaries (``_Stepper``/``_expand``: int64 owner,
# column, index and data arrays per action; then the int64 concatenations and the
# stable argsort of the merge) are the candidates; not reduced yet. Session 11: merging
# the two sorted runs by insertion positions (no concatenations, permutation or permuted
# copies; the same arrays) did not lower the peak of a 300 s noisy Hallway2 solve (max RSS
# 4.46 GB without, 4.51 GB with, run side by side), so it was not kept.


def _node_sig(nodes: list) -> list:
    return [(z, a, tuple(sorted(nxt.items()))) for z, a, nxt in nodes]


def fsc_pairs_cached(kit: Kit, nodes: list, init_pairs: list, deadline: float | None,
                     cache: PairCache):
    """:func:`fsc_pairs` (with int64 probabilities) through ``cache``: the same reachable
    pairs and rows, with the rows sorted by source, computed from the rows cached for the
    pairs whose node kept its signature; only the other pairs are expanded.

    S = kept ∪ expanded is closed under successors: a kept pair's successors are the same
    pairs as before (in the cached reachable set: kept, or seeds of the expansion), an
    expanded pair's are marked or expanded. The reachable pairs are then found from the
    initial pairs by a forward search on S's rows, so the result is exactly
    :func:`fsc_pairs`'s (tests/test_bottom_incremental.py). Returns (keys, src, dst, q,
    exit mask, node_act) or None (as :func:`fsc_pairs`); ``cache`` is updated only on
    success."""
    n = kit.n
    sig = _node_sig(nodes)
    nn = len(nodes)
    node_act = np.array([a for _, a, _ in nodes], dtype=np.int64)
    start = np.unique(np.array([nd * n + s for nd, s in init_pairs if not kit.tmask[s]],
                               dtype=np.int64))
    got = None
    if cache.kit is kit and cache.keys is not None and nn * n <= _DENSE:
        got = _pairs_from_cache(kit, nodes, sig, node_act, start, deadline, cache)
    if got is None:  # no cache, or S met a bad pair (maybe unreachable): the full search
        got = fsc_pairs(kit, nodes, init_pairs, deadline, qint=True)
        if got is None:
            return None
        keys, si, dst, qi, _, exitp, node_act = got
        perm = np.argsort(si, kind="stable")
        src, dst, q = si[perm], dst[perm], qi[perm]
        cache.stats["full"] += 1
    else:
        keys, src, dst, q, exitp = got
        cache.stats["incremental"] += 1
    ptr = np.zeros(len(keys) + 1, dtype=np.int64)
    if len(src):
        np.cumsum(np.bincount(src, minlength=len(keys)), out=ptr[1:])
    cache.kit, cache.sig, cache.keys, cache.ptr = kit, sig, keys, ptr
    cache.dst = dst.astype(np.int32) if len(keys) < (1 << 31) else dst
    cache.q = q
    return keys, src, dst, q, exitp, node_act


def _pairs_from_cache(kit: Kit, nodes: list, sig: list, node_act, start, deadline,
                      cache: PairCache):
    """The incremental part of :func:`fsc_pairs_cached`: (keys, src, dst, q, exit mask),
    or None when an expanded pair is bad (then the caller runs the full search: the
    pair may be unreachable)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import breadth_first_order

    n = kit.n
    nn = len(nodes)
    osig, okeys, optr, odst, oq = cache.sig, cache.keys, cache.ptr, cache.dst, cache.q
    changed = np.ones(nn, dtype=bool)
    for i in range(min(nn, len(osig))):
        changed[i] = osig[i] != sig[i]
    ond = okeys // n
    kept = np.zeros(len(okeys), dtype=bool)
    ok_nd = ond < nn
    kept[ok_nd] = ~changed[ond[ok_nd]]
    cnt = np.diff(optr)
    krow = np.repeat(kept, cnt)
    kd = odst[krow]
    hit = np.zeros(len(okeys), dtype=bool)
    hit[kd] = True  # successors of kept pairs: kept, or seeds of the expansion
    seeds = okeys[hit & ~kept]
    mask = np.zeros(nn * n, dtype=bool)
    kkeys = okeys[kept]
    mask[kkeys] = True
    frontier = np.unique(np.concatenate([start, seeds]))
    frontier = frontier[~mask[frontier]]
    mask[frontier] = True
    exp = [frontier]
    # expansion of the new and re-pointed pairs (fsc_pairs' search, kept pairs marked)
    step = _Stepper(kit, nodes, node_act, True)
    if not _search_pairs(step, frontier, n, deadline, _fresh_mask(mask), exp):
        return None
    ekeys = np.sort(np.concatenate(exp))
    got = step(ekeys, True) if len(ekeys) else None
    if len(ekeys) and got is None:
        return None
    skeys = np.nonzero(mask)[0].astype(np.int64)  # S = kept ∪ expanded, sorted
    NS = len(skeys)
    # kept rows: cached, re-indexed into S (monotone: stays sorted by source)
    pos_old = np.searchsorted(skeys, okeys)  # valid where kept or expanded
    kidx = pos_old[kept]
    ksrc = np.repeat(kidx, cnt[kept])
    kdst = pos_old[kd]
    kq = oq[krow]
    del kd
    if got is not None:
        si, t, nd2, qi, _ = got
        perm = np.argsort(si, kind="stable")
        esrc = np.searchsorted(skeys, ekeys)[si[perm]]
        edst = np.searchsorted(skeys, nd2[perm] * n + t[perm])
        eq = qi[perm].astype(np.int64)
    else:
        esrc = edst = np.zeros(0, dtype=np.int64)
        eq = np.zeros(0, dtype=np.int64)
    # S's rows sorted by source (two sorted runs: a merge), then the reachable part of S:
    # one forward search from an extra vertex NS with an edge to every initial pair
    ssrc = np.concatenate([ksrc, esrc])
    perm = np.argsort(ssrc, kind="stable")
    ssrc = ssrc[perm]
    sdst = np.concatenate([kdst, edst])[perm]
    sq = np.concatenate([kq, eq])[perm]
    del perm, ksrc, kdst, kq
    sidx = np.searchsorted(skeys, start)
    sptr = np.zeros(NS + 2, dtype=np.int64)
    np.cumsum(np.bincount(ssrc, minlength=NS), out=sptr[1:NS + 1])
    sptr[NS + 1] = sptr[NS] + len(sidx)
    fw = sp.csr_matrix((np.ones(len(ssrc) + len(sidx), dtype=np.int8),
                        np.concatenate([sdst, sidx]), sptr), shape=(NS + 1, NS + 1))
    got = breadth_first_order(fw, NS, directed=True, return_predecessors=False)
    del fw
    reach = np.zeros(NS, dtype=bool)
    reach[got[got < NS]] = True
    if reach.all():
        keys, src, dst, q = skeys, ssrc, sdst, sq
    else:  # (filtering keeps the rows sorted: the renumbering is monotone)
        keep_e = reach[ssrc]
        newidx = np.cumsum(reach) - 1
        keys = skeys[reach]
        src, dst, q = newidx[ssrc[keep_e]], newidx[sdst[keep_e]], sq[keep_e]
    qsum = np.zeros(len(keys), dtype=np.int64)
    if len(src):
        starts = np.concatenate([[0], np.nonzero(np.diff(src))[0] + 1])
        qsum[src[starts]] = np.add.reduceat(q, starts)
    exitp = qsum < kit.D
    cache.stats["expanded"] += int(len(ekeys))
    cache.stats["kept"] += int(kept.sum())
    return keys, src, dst, q, exitp


_WRAP = True  # certify_fsc: the int64-residue check when D·X does not fit int64 (A/B, tests)


def certify_fsc(problem, m, nodes: list, alpha: list, init: dict, deadline: float | None = None,
                bits: int = 30, sweeps: int = 50, cache: "PairCache | None" = None):
    """Return {(node, state): Fraction} on the reachable non-target pairs, or a verdict.

    ``False`` when the controller is rejected outright (an action not enabled, a missing
    next node, or a reachable pair that cannot reach T); the number of reachable pairs
    (an int) when the check cannot decide (non-finite float values, or the repair
    sweeps do not converge) — the caller may then try the Fraction path. Raises
    :class:`Timeout` past ``deadline``.

    The check D·X(p) ≥ D·c(p)·2^B + Σ_e q_e·X(dst_e) (X the values on the 2^-B grid, q
    the integers D·δ) runs in int64 when every term fits; when only the inputs fit (a
    large D: 10^12 on Hallway2, whose products reach 2^80) it runs on int64 *residues*
    (:func:`_wrap_sweep`: exact modulo 2^64, the float value decides which integer
    the residue is); else on Python integers.

    With a :class:`PairCache` (int64 models only) the pairs and rows come from
    :func:`fsc_pairs_cached` (the same chain; only the pairs of new or re-pointed nodes
    are expanded); everything after that — the graph check, the rounding of the float
    values, the sweeps — is the same full check on every reachable pair.
    """
    kit = kit_of(m)
    n = kit.n
    init_pairs = []
    for _, bel in problem.initial_beliefs:
        z = problem.obs[bel[0][0]]
        if z in init:
            init_pairs.extend((init[z], s) for s, _ in bel)
    wrap_ok = _WRAP and kit.intok and kit.cint[0] is not None
    sorted_rows = cache is not None and INCREMENTAL and wrap_ok
    if sorted_rows:
        got = fsc_pairs_cached(kit, nodes, init_pairs, deadline, cache)
        if got is None:
            return False
        keys, src, dst, qi, exitp, node_act = got
    else:
        got = fsc_pairs(kit, nodes, init_pairs, deadline, qint=wrap_ok)
        if got is None:
            return False
        keys, src, dst, qi, qf, exitp, node_act = got
    N = len(keys)
    if not _reach_back(N, src, dst, exitp).all():
        return False
    if deadline is not None and time.monotonic() > deadline:
        raise Timeout
    nd, st = keys // n, keys % n
    af = np.empty(N)
    bnd = np.nonzero(np.diff(nd))[0] + 1
    starts = np.concatenate([[0], bnd])
    ends = np.concatenate([bnd, [N]])
    for b, e in zip(starts.tolist(), ends.tolist()):
        av = alpha[int(nd[b])][0]
        af[b:e] = av[m.pos[st[b:e]]]
    if N and not np.isfinite(af).all():
        return N
    top = float(af.max()) if N else 0.0
    act = node_act[nd]
    D = kit.D
    b = bits
    # int64 when D·max X + max Cd·2^B stays well below 2^62, else int64 residues when X
    # fits 2^52 (_wrap_sweep), else Python integers
    fits = top * (1 << b) < 2.0 ** 52
    small = (kit.intok and (D * (math.ceil(top * 1.01 + 2) << b) + (kit.maxc << b)) < _LIM // 4
             and fits)
    wrap = wrap_ok and fits and not small
    dt = np.int64 if small or wrap else object
    if (small or wrap) != (qi.dtype == np.int64):
        qi = qi.astype(dt)
    cint = np.zeros(N, dtype=dt)
    for a in np.unique(act):
        sel = act == a
        cint[sel] = (kit.cint[a] if small or wrap else kit.cobj[a])[st[sel]]
    Xf = np.ceil((af * (1 + 1e-7) + 1e-7) * float(1 << b))
    if small or wrap:
        X = Xf.astype(np.int64)
        q = qi.astype(np.int64)
    else:
        X = np.empty(N, dtype=object)
        X[:] = [int(v) for v in Xf.tolist()]
        q = qi
    if sorted_rows:
        s_src, s_dst, s_q = src, dst, q
    else:
        perm = np.argsort(src, kind="stable")
        s_src, s_dst, s_q = src[perm], dst[perm], q[perm]
    if wrap:
        X = _wrap_sweep(s_src, s_dst, s_q, cint, X, D, b, sweeps, deadline)
        if X is None:
            return N
    else:
        cb = cint * (1 << b)
        for _ in range(sweeps):
            if deadline is not None and time.monotonic() > deadline:
                raise Timeout
            rhs = cb + _rowsum(s_src, s_q * X[s_dst], N, dt)
            viol = np.asarray(D * X < rhs, dtype=bool)
            if not viol.any():
                break
            X[viol] = -((-rhs[viol]) // D)
            if small and int(X.max()) * D + (kit.maxc << b) >= _LIM // 2:
                return N
        else:
            return N
    den = 1 << b
    vals = {}
    for k, xv in zip(keys.tolist(), X.tolist()):
        vals[(k // n, k % n)] = Fraction(xv, den)
    return vals


def _wrap_sweep(s_src, s_dst, s_q, cint, X, D: int, b: int, sweeps: int, deadline):
    """The repair sweeps of :func:`certify_fsc` on int64 residues: X (int64, < 2^52) is
    raised until D·X(p) ≥ rhs(p) = cint(p)·2^b + Σ_{e: src_e = p} q_e·X(dst_e) holds at
    every pair p exactly; returns X, or None when the sweeps do not converge or the values
    leave the range.

    Exact although the terms exceed int64: the int64 arithmetic (wrapping) gives
    d = D·X − rhs exactly modulo 2^64, and the same sum in float64 gives d up to an error
    ε ≤ (k + 8)·2^-50·M, M = D·X + rhs (every term ≥ 0; k the most terms of a row; each
    product and sum rounds by at most 2^-53 relative). With ε < 2^61: when the float
    |d̃| < 2^61, |d| < 2^62, so d is the residue read as a signed int64; else d has the
    sign of d̃. Violated pairs are raised to ⌈rhs/D⌉ = X − ⌊d/D⌋ (d exact), or, for d
    known only by its sign, by Python-integer arithmetic on their rows."""
    N = len(X)
    if N == 0:
        return X
    cnt = np.bincount(s_src, minlength=N)
    k = int(cnt.max()) if len(cnt) else 0
    has = np.nonzero(cnt)[0]
    st = np.concatenate([[0], np.cumsum(cnt[has])[:-1]]).astype(np.int64)
    qf = s_q.astype(np.float64)
    cbf = cint.astype(np.float64) * float(1 << b)
    with np.errstate(over="ignore"):
        cb = cint * np.int64(1 << b)  # (wraps: residues)
    Df = float(D)
    big = 2.0 ** 61
    for _ in range(sweeps):
        if deadline is not None and time.monotonic() > deadline:
            raise Timeout
        Xd = X[s_dst]
        S = np.zeros(N, dtype=np.int64)
        Sf = np.zeros(N)
        with np.errstate(over="ignore"):
            if len(s_src):
                S[has] = np.add.reduceat(s_q * Xd, st)
                Sf[has] = np.add.reduceat(qf * Xd.astype(np.float64), st)
            d = np.int64(D) * X - cb - S
        Xf = X.astype(np.float64)
        df = Df * Xf - cbf - Sf
        M = Df * Xf + cbf + Sf
        if not (float(M.max()) * (k + 8) * 2.0 ** -50 < big):
            return None  # the float value could not tell the residue's integer
        known = np.abs(df) < big
        viol = np.where(known, d < 0, df < 0)
        if not viol.any():
            return X
        kn = np.nonzero(viol & known)[0]
        X[kn] = X[kn] - (d[kn] // np.int64(D))
        far = np.nonzero(viol & ~known)[0]
        for p in far.tolist():  # rows far below: exact Python integers
            lo = int(np.searchsorted(s_src, p))
            hi = lo + int(cnt[p])
            r = int(cint[p]) << b
            r += sum(int(qq) * int(xx) for qq, xx in zip(s_q[lo:hi].tolist(),
                                                         X[s_dst[lo:hi]].tolist()))
            X[p] = -((-r) // D)
        if int(X.max()) >= 1 << 52:
            return None
    return None


# ---------------------------------------------------------------------------------------
# Exact corners (stage 1), vectorised.

def corners_arrays(problem, good, fv: np.ndarray, bits: int = 30, sweeps: int = 1000):
    """Return (K, h, ok): integer corners K (value K/2^bits, 0 off ``good``) and H.

    The float corners ``fv`` rounded down to the 2^-bits grid (as ``bounds._dyadic_down``)
    and repaired until, exactly, for every state s of ``good`` and every enabled action a,

        D·K(s) ≤ Cd(s, a)·2^B + Σ_t Qd(s, a, t)·V(t),   V = K on good, H·2^B elsewhere, 0 on T

    (D, Qd = D·δ, Cd = D·c integers of :class:`Kit`): that is corner(s) ≤ c(s, a) +
    Σ δ·corner. A violated row gets K(s) = ⌊min_a rhs / D⌋ (all violated rows at once per
    sweep; values only go down, so a passing sweep is a fixpoint). H = ⌈max corner / p_min⌉ + 1
    with p_min the least transition probability. ``ok`` is False when ``sweeps`` sweeps do
    not reach a fixpoint (the caller then falls back to zero corners).
    """
    kit = kit_of(problem)
    n = kit.n
    sc = 1 << bits
    gmask = np.zeros(n, dtype=bool)
    if good:
        gmask[np.fromiter(good, dtype=np.int64, count=len(good))] = True
    gmask &= ~kit.tmask
    badmask = ~gmask & ~kit.tmask
    y = np.where(gmask, np.asarray(fv, dtype=float), 0.0)
    y = np.where(y > 0, np.floor(y * (1 - 1e-9) * float(sc)), 0.0)
    Kl = [int(v) for v in y.tolist()]
    kmax = max(Kl, default=0)
    qmin = min((int(q.min()) for q in (kit.Q if kit.intok else kit.Qobj) if len(q)), default=0)
    D = kit.D
    if qmin <= 0:  # no transitions at all: p_min = 1 by convention
        qmin, dq = 1, 1
    else:
        dq = D
    # h = ⌈top / p_min⌉ + 1 with top = kmax / sc and p_min = qmin / dq
    h = -((-kmax * dq) // (sc * qmin)) + 1
    hs = h * sc
    maxv = max(kmax, hs)
    small = kit.intok and kit.cint[0] is not None if kit.na else False
    small = small and (kit.maxc * sc + D * maxv * 2) < _LIM // 4 and D * maxv < _LIM // 4
    dt = np.int64 if small else object
    if small:
        V = np.array(Kl, dtype=np.int64)
        V[badmask] = hs
    else:
        V = np.empty(n, dtype=object)
        V[:] = Kl
        V[badmask] = hs
        V[kit.tmask] = 0
    gid = np.nonzero(gmask)[0]
    per_a = []
    for a in range(kit.na):
        rows = gid[kit.en[a][gid]]
        if not len(rows):
            continue
        own, t, _, idx = _expand(kit.P[a], rows, True)
        q = kit.Q[a][idx] if small else kit.Qobj[a][idx]
        lens = np.bincount(own, minlength=len(rows))
        starts = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
        cb = (kit.cint[a] if small else kit.cobj[a])[rows] * sc
        per_a.append((rows, t, q, starts, cb))
    for _ in range(sweeps):
        best = np.full(n, -1, dtype=dt) if small else np.full(n, None, dtype=object)
        has = np.zeros(n, dtype=bool)
        for rows, t, q, starts, cb in per_a:
            rhs = cb + np.add.reduceat(q * V[t], starts)
            cur = best[rows]
            take = ~has[rows] | (rhs < np.where(has[rows], cur, rhs))
            best[rows[take]] = rhs[take]
            has[rows] = True
        viol = has & gmask
        sel = np.nonzero(viol)[0]
        sel = sel[(V[sel] * D) > best[sel]]
        if not len(sel):
            out = V.copy()
            out[~gmask] = 0
            return out, h, True
        V[sel] = best[sel] // D
    return None, h, False


# ---------------------------------------------------------------------------------------
# The belief-anchor controller (a most-likely-state controller when every anchor is a
# point belief).

class AnchorCtl:
    """A belief-anchor controller on full observation classes (floats; see
    :func:`anchor_controller`).

    Node k < K is anchor k: class ``z[k]``, belief ``bel[k]`` over the class states,
    action ``act[k]``, successor ``nxt[k, z']`` (an anchor, or ``K + f`` for the fixed
    node ``fixed_ids[f]`` of another controller; -1 where z' cannot follow), values
    ``alpha[k]`` over the class states (``bad[k]``: no finite value).
    """

    def __init__(self, z, bel, act, nxt, alpha, bad, fixed_ids, stats):
        self.z, self.bel, self.act, self.nxt = z, bel, act, nxt
        self.alpha, self.bad, self.fixed_ids, self.stats = alpha, bad, fixed_ids, stats

    @property
    def nnode(self) -> int:
        return len(self.z)


class _AnchorChain:
    """Pair chain (anchor node, class state) of an anchor controller; fixed nodes are
    exits valued by their alpha vectors. With ``base`` (a chain of the same anchors) only
    the rows of the nodes whose action or next nodes differ from base's are built; the
    others are base's (noisy Hallway2 at 120 000 pairs: a trial changing 68 of the 1365
    nodes builds its chain in ~0.05 s instead of ~0.3 s). P is kept in CSR form only."""

    def __init__(self, m, K, zk, act, nxt, fixed_alpha, dims, base=None):
        import scipy.sparse as sp

        self.K = K
        self.act, self.nxt = np.array(act, copy=True), np.array(nxt, copy=True)
        if base is None:
            size = np.array([dims[int(z)] for z in zk], dtype=np.int64)
            self.off = np.concatenate([[0], np.cumsum(size)]).astype(np.int64)
            todo = np.arange(K)
        else:
            self.off = base.off
            todo = np.nonzero((self.act != base.act) | (self.nxt != base.nxt).any(axis=1))[0]
        N = self.N = int(self.off[-1])
        # pair indices in int32 when they fit (the CSR matrices use int32 then anyway): the
        # edge lists are 6.8 M long on noisy Hallway2 at 120 000 pairs (55 MB each in int64)
        idt = np.int32 if N < (1 << 31) - 1 else np.int64
        offi = self.off.astype(idt)
        c = np.zeros(N)
        const = np.zeros(N)
        src, dst, pr = [], [], []
        key = zk.astype(np.int64) * (1 + int(act.max(initial=0))) + act
        ktodo = key[todo]
        for g in np.unique(ktodo).tolist():
            G = todo[ktodo == g]
            z, a = int(zk[G[0]]), int(act[G[0]])
            cost, blocks = m.blocks(z, a)
            d = len(cost)
            rows = (self.off[G][:, None] + np.arange(d)[None, :]).ravel()
            c[rows] = np.tile(cost, len(G))
            coo = m.__dict__.setdefault("_coo", {})
            for z2, (mm, _, _) in blocks.items():
                cc = coo.get((z, a, z2))
                if cc is None:
                    cc = coo[(z, a, z2)] = mm.tocoo()
                dest = nxt[G, z2]
                if (dest < 0).any():
                    raise RuntimeError("anchor controller: missing next node")
                ia = dest < K
                if ia.any():
                    Ga, da = G[ia], dest[ia]
                    src.append((offi[Ga][:, None] + cc.row.astype(idt)[None, :]).ravel())
                    dst.append((offi[da][:, None] + cc.col.astype(idt)[None, :]).ravel())
                    pr.append(np.tile(cc.data, len(Ga)))
                for k, f in zip(G[~ia].tolist(), (dest[~ia] - K).tolist()):
                    const[self.off[k]:self.off[k] + d] += mm @ fixed_alpha[f]
            del d
        cat = (lambda xs, dt: np.concatenate(xs).astype(dt, copy=False) if xs
               else np.zeros(0, dtype=dt))
        src, dst, pr = cat(src, idt), cat(dst, idt), cat(pr, float)
        out = np.bincount(src, weights=pr, minlength=N)
        # (a pair's row: the same entries in the same order as in a full build, so the
        # same sums; P in canonical CSR — sorted columns, no duplicates — is a function of
        # its entries alone, so the merged P is the full build's)
        Pn = sp.csr_matrix((pr, (src, dst)), shape=(N, N))
        del src, dst, pr
        if base is None:
            self.c = c + const
            self.exitp = out < 1.0 - 1e-12
            self._P = Pn
            return
        rmask = np.zeros(N, dtype=bool)
        for k in todo.tolist():
            rmask[self.off[k]:self.off[k + 1]] = True
        self.c = base.c.copy()
        self.c[rmask] = (c + const)[rmask]
        self.exitp = base.exitp.copy()
        self.exitp[rmask] = out[rmask] < 1.0 - 1e-12
        self._P = _merge_rows(base._P, Pn, self.off, todo)

    def full(self):
        """P over all pairs (canonical CSR)."""
        return self._P

    def core(self) -> np.ndarray:
        """Pairs that cannot reach T (nor a fixed node)."""
        return ~_reach_back_csr(self.full(), self.exitp)

    def bad(self) -> np.ndarray:
        """Pairs without a finite value: those that can reach a pair that cannot reach T."""
        ok = _reach_back_csr(self.full(), self.exitp)
        if ok.all():
            return ~ok
        return _reach_back_csr(self.full(), ~ok)

    def matrix(self, bad: np.ndarray):
        """(good pair indices, I − P on the good pairs) — a good pair only reaches good ones.
        Kept for the last ``bad``: the improvement round's occupancy solve is on the chain
        whose values its trial just solved."""
        import scipy.sparse as sp

        memo = self.__dict__.get("_matrix")
        if memo is not None and np.array_equal(memo[0], bad):
            return memo[1]
        N = self.N
        good = np.nonzero(~bad)[0]
        if len(good) == N:  # all pairs (the improvement's trials): the same P, no re-indexing
            P = self.full()
        else:
            gi = np.full(N, -1, dtype=np.int64)
            gi[good] = np.arange(len(good))
            Pc = self.full().tocoo()
            e = ~bad[Pc.row] & ~bad[Pc.col]  # (a good pair only reaches good ones)
            P = sp.csr_matrix((Pc.data[e], (gi[Pc.row[e]], gi[Pc.col[e]])),
                              shape=(len(good), len(good)))
        got = good, (sp.identity(len(good), format="csr") - P).tocsr()
        self._matrix = (bad.copy(), got)
        return got

    def solve(self, bad: np.ndarray, x0=None, deadline=None, maxiter: int = 5000,
              check=None):
        """Float values of the good pairs (inf on bad ones), or None. ``check(x, r)`` is
        called on BiCGSTAB's iterates (good pairs) and their residuals; it may raise."""
        good, A = self.matrix(bad)
        x = np.full(self.N, np.inf)
        if not len(good):
            return x
        x0 = x0[good] if x0 is not None and np.isfinite(x0[good]).all() else None
        sol = _lin_solve(A, self.c[good], x0, deadline, maxiter, check=check)
        if sol is None or (sol < -1e-9).any():
            return None
        x[good] = sol
        return x

    def err_bound(self, bad: np.ndarray, x: np.ndarray) -> float:
        """A bound on max |x − x*| over the good pairs (x* the exact values) from the
        residual ρ = ‖c − A x‖∞: x* = A⁻¹c ≥ c_min·A⁻¹1 (A⁻¹ = Σ Pⁿ ≥ 0, c ≥ 0), so
        |x − x*| ≤ ρ·A⁻¹1 ≤ ρ·max x*/c_min ≤ ρ·(max x + err)/c_min, i.e. err ≤ ρ·max x /
        (c_min − ρ); inf when c_min ≤ ρ (real arithmetic: a screen, not a certificate)."""
        good, A = self.matrix(bad)
        if not len(good):
            return 0.0
        c = self.c[good]
        xg = x[good]
        rho = float(np.abs(c - A @ xg).max())
        cmin = float(c.min())
        if not cmin > rho:
            return math.inf
        return rho * float(np.abs(xg).max()) / (cmin - rho) * (1.0 + 1e-6) + 1e-12

    def occupancy(self, bad: np.ndarray, start: np.ndarray, deadline=None, y0=None):
        """Expected visits of every pair from the start distribution (zeros on bad pairs),
        to relative accuracy ~1e-7 (they only weight the improvement's beliefs), from the
        guess ``y0`` (the last round's visits) when given."""
        good, A = self.matrix(bad)
        y = np.zeros(self.N)
        if len(good):
            x0 = None if y0 is None or len(y0) != self.N else y0[good]
            sol = _lin_solve(A.T.tocsr(), start[good], x0, deadline, rtol=1e-7)
            if sol is None:
                return None
            y[good] = np.maximum(sol, 0.0)
        return y


def _dot(u: np.ndarray, v: np.ndarray) -> float:
    # not np.dot: a threaded BLAS dot on a loaded machine is 100× slower than this
    return float(np.add.reduce(u * v))


def _bicgstab(A, b: np.ndarray, x0, deadline, rtol: float = 1e-12, maxiter: int = 5000,
              check=None):
    """Unpreconditioned BiCGSTAB (van der Vorst) on sparse A; None on breakdown or no
    convergence. Raises :class:`Timeout` past the deadline. ``check(x, r)`` (iterate and
    its recursive residual) is called every other iteration (it may raise)."""
    x = np.zeros_like(b) if x0 is None else np.array(x0, dtype=float)
    r = b - A @ x
    bn = math.sqrt(_dot(b, b)) or 1.0
    rng = np.random.default_rng(0)
    rh = r + 1e-3 * (math.sqrt(_dot(r, r) / max(1, len(r)))) * rng.standard_normal(len(r))
    rho = alpha = omega = 1.0
    v = np.zeros_like(b)
    p = np.zeros_like(b)
    for it in range(maxiter):
        if math.sqrt(_dot(r, r)) <= rtol * bn:
            if _DEBUG:
                print("bicgstab iterations", it, len(b), flush=True)
            return x
        if (it & 15) == 15 and deadline is not None and time.monotonic() > deadline:
            raise Timeout
        rho1 = _dot(rh, r)
        if rho1 == 0.0 or omega == 0.0:
            return None
        beta = (rho1 / rho) * (alpha / omega)
        p = r + beta * (p - omega * v)
        v = A @ p
        den = _dot(rh, v)
        if den == 0.0:
            return None
        alpha = rho1 / den
        s = r - alpha * v
        if math.sqrt(_dot(s, s)) <= rtol * bn:
            return x + alpha * p
        t = A @ s
        tt = _dot(t, t)
        if tt == 0.0:
            return None
        omega = _dot(t, s) / tt
        x = x + alpha * p + omega * s
        r = s - omega * t
        rho = rho1
        if check is not None and (it & 1):
            check(x, r)
    return None


def _lin_solve(A, rhs: np.ndarray, x0, deadline, maxiter: int = 5000,
               rtol: float = 1e-12, check=None) -> np.ndarray | None:
    """Solve A x = rhs for A = I − P, P a proper substochastic matrix: BiCGSTAB from x0
    (to ‖r‖ ≤ rtol·‖rhs‖), else the iteration x ← rhs + P x (converges), else (small
    systems) a sparse LU. Raises :class:`Timeout` past the deadline."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl

    sol = _bicgstab(A, rhs, x0, deadline, rtol=rtol, maxiter=maxiter, check=check)
    tol = 1e-8 * (1 + float(np.abs(sol).max())) if sol is not None else 0.0
    if rtol > 1e-12 and sol is not None:  # a loose solve: its own accuracy
        tol = max(tol, 10.0 * rtol * (1.0 + math.sqrt(_dot(rhs, rhs))))
    if sol is not None and np.isfinite(sol).all() and np.abs(A @ sol - rhs).max() <= tol:
        return sol
    if _DEBUG:
        print("anchor solve: bicgstab failed", flush=True)
    if maxiter < 5000:
        return None  # a bounded attempt
    P = (sp.identity(A.shape[0], format="csr") - A).tocsr()
    x = rhs.copy() if x0 is None else np.asarray(x0, dtype=float).copy()
    for it in range(20000):
        xn = rhs + P @ x
        diff = float(np.abs(xn - x).max())
        x = xn
        if diff <= 1e-13 * (1 + float(np.abs(x).max())):
            return x
        if (it & 63) == 63 and deadline is not None and time.monotonic() > deadline:
            raise Timeout
    if A.shape[0] > 20000:
        return None
    with np.errstate(all="ignore"):
        sol = np.atleast_1d(np.asarray(spl.spsolve(A.tocsc(), rhs)).ravel())
    return sol if np.isfinite(sol).all() else None


def _nearest(Y: np.ndarray, A: np.ndarray, An: np.ndarray, am: np.ndarray | None = None,
             chunk: int = 2048) -> np.ndarray:
    """Index of the row of A nearest (L2) to each row of Y (An = squared row norms of A);
    with ``am`` (the most likely state of every row of A) the nearest among the rows with
    the same most likely state as the row of Y, where there is one."""
    out = np.zeros(len(Y), dtype=np.int64)
    for k in range(0, len(Y), chunk):
        S = Y[k:k + chunk] @ A.T
        D = An[None, :] - 2.0 * S
        if am is not None:
            same = am[None, :] == np.argmax(Y[k:k + chunk], axis=1)[:, None]
            D = D + 4.0 * ~same  # squared L2 distances are below 2: a different ML loses
        out[k:k + chunk] = np.argmin(D, axis=1)
    return out


def _backup_plan(m, zs: list) -> dict:
    """{z': [(z, a, M_a^T block z → z')]}: the successor blocks of every class and enabled
    action grouped by the successor class, so that :func:`_backup_next` multiplies each
    successor class's candidates once with all the updated beliefs that reach it."""
    plan: dict = {}
    for z in zs:
        for a in m.enabled[z]:
            for z2, (_, mt, _) in m.blocks(z, a)[1].items():
                plan.setdefault(z2, []).append((z, a, mt))
    return plan


def _backup_next(plan: dict, W: dict, cand: dict, first: dict, fidx: dict, K: int) -> dict:
    """{(z, a, z'): (min_j P(z'|b, a)·b'·cand_j, next node of that j)} for the rows b of
    W[z] (beliefs of class z) and the candidates ``cand[z']`` (anchor alphas of class z',
    then its fixed node's). One product per successor class over the stacked updates
    instead of one per (z, a, z'): on noisy Hallway2 (1365 anchors, 16 classes of 88
    states, every observation possible) the 1360 small products per round cost 1–9 s on
    the loaded 2-core machine, the 16 large ones a fraction of that."""
    out = {}
    for z2, items in plan.items():
        C = cand[z2]
        nrow = sum(len(W[z]) for z, _, _ in items)
        Y = np.empty((nrow, C.shape[1]))
        r = 0
        for z, _, mt in items:
            n = len(W[z])
            Y[r:r + n] = (mt @ W[z].T).T  # unnormalised: P(z'|b, a)·b'
            r += n
        V = Y @ C.T
        j = np.argmin(V, axis=1)
        vmin = np.take_along_axis(V, j[:, None], axis=1)[:, 0]
        nxt_j = np.where(j < len(C) - (1 if z2 in fidx else 0), first[z2] + j,
                         K + fidx.get(z2, 0))
        r = 0
        for z, a, _ in items:
            n = len(W[z])
            out[(z, a, z2)] = (vmin[r:r + n], nxt_j[r:r + n])
            r += n
    return out


def _keep_going(now: float, soft: float | None, last_gain: float, keep_gain: float) -> bool:
    """Whether the anchor improvement rounds go on at ``now``: before the ``soft`` deadline
    always, after it while the last kept round gained at least ``keep_gain`` (relative, at
    the roots). (The ``hard`` deadline of :func:`anchor_controller` stops them anyway.)"""
    return soft is None or now <= soft or last_gain >= keep_gain


def anchor_controller(m, corner: np.ndarray, deadline: float | None, fixed: dict | None = None,
                      roots: list = (), max_pairs: int = 60_000, delta: float = 0.15,
                      mix: float = 1e-3, rounds: int = 10, occupancy: bool = True,
                      lam: float = 0.05, points: bool | None = None,
                      start: str = "auto", hard: float | None = None, action: str = "qmdp",
                      explore: str = "bfs", plays: int = 2000, seed: int = 0,
                      same_ml: bool = False, keep_gain: float = 0.05) -> AnchorCtl | None:
    """Return a proper belief-anchor controller on the non-target observation classes.

    Anchors: the point belief of every non-target state (alone, this is a
    *most-likely-state* controller) plus the beliefs met by following the controller from
    the ``roots`` [(z, belief over class z)] — a belief farther than ``delta`` (L1) from
    every anchor of its class becomes an anchor, within ``max_pairs`` Σ|class| and the
    deadline (``explore="sim"``: the beliefs met in ``plays`` simulated plays from the
    roots instead — exact belief updates, observations sampled, the controller's own
    actions — so the budget goes to likely beliefs at every depth rather than to all
    beliefs of the first few steps). Anchor b plays the QMDP action argmin_a b·(c_a +
    P_a·corner) (``action="mls"``: the best corner action of its most likely state; on the
    noisy Hallway2 QMDP actions loop, the most likely state's do not; ``same_ml``: next
    anchors with the same most likely state preferred) and moves,
    on z', to the anchor nearest (L2) to the update of b_mix = (1 − mix)·b + mix·uniform
    (so every observation the class can produce has a successor, and point anchors follow
    the most likely successor state). The controller is evaluated on its pair chain
    (node, state) over whole classes; nodes with pairs that cannot reach T switch to
    their next QMDP action, then (when ``fixed`` {z: (node id, alpha over class z)} gives a
    proper controller's nodes, e.g. the class controller) send every observation to the
    fixed node. Then policy-improvement rounds at the anchors (the backup at b_mix over
    all anchors and fixed nodes), kept while the value at the roots does not get worse
    (a round tries all changes, then the shares ``FRACS`` that gain most, starting from
    the share the last round kept). Rounds stop at ``deadline`` once the last one gained
    less than ``keep_gain`` (relative) at the roots, and at ``hard`` in any case.
    Floats only: :func:`certify_fsc` re-checks whatever the search keeps.
    """
    t0 = time.monotonic()
    zs = sorted(z for z in m.cls if z not in m.tobs)
    if not zs:
        return None
    dims = {z: len(m.cls[z]) for z in m.cls}
    nz = m.problem.n_obs
    fixed = fixed or {}
    fz = sorted(fixed)
    fixed_ids = [fixed[z][0] for z in fz]
    fixed_alpha = [np.asarray(fixed[z][1], dtype=float) for z in fz]
    fidx = {z: i for i, z in enumerate(fz)}
    if sum(dims[z] for z in zs) + sum(dims.get(z, 0) for z, _ in roots) > max_pairs:
        return None  # not even one anchor per class fits
    # QMDP vectors Q[z] (d_z × na, a huge finite value where not enabled: inf would give
    # 0·inf = nan in the belief products, and these are only rankings)
    na = len(m.problem.actions)
    Q = {}
    cz = {z: np.where(np.isin(m.cls[z], list(m.target)), 0.0, corner[m.cls[z]]) for z in m.cls}
    for z in zs:
        q = np.full((dims[z], na), 1e200)
        for a in m.enabled[z]:
            cost, blocks = m.blocks(z, a)
            v = cost.copy()
            for z2, (mm, _, _) in blocks.items():
                v += mm @ cz[z2]
            q[:, a] = v
        Q[z] = q
    # anchors: point beliefs, then exploration from the roots
    if points is None:
        points = sum(dims[z] ** 2 for z in zs) <= 0.8 * max_pairs
    if points:
        rows = {z: list(np.eye(dims[z])) for z in zs}
        pairs = sum(dims[z] ** 2 for z in zs)
    else:  # one anchor per class to start with: the uniform belief
        rows = {z: [np.full(dims[z], 1.0 / dims[z])] for z in zs}
        pairs = sum(dims[z] for z in zs)
    if pairs > max_pairs:
        return None
    def ranking(z, B):
        """Actions of the beliefs B (rows, class z) best first: by the QMDP value b·Q, or
        (``action="mls"``) by the Q row of the most likely state (ties: QMDP)."""
        V = B @ Q[z]
        if action == "mls":
            V = Q[z][np.argmax(B, axis=1)] + 1e-9 * V / (1.0 + np.abs(V).max(axis=1,
                                                                          keepdims=True))
        return np.argsort(V, axis=1, kind="stable")

    queue = []
    for z, x in roots:
        if z in rows:
            rows[z].append(np.asarray(x, dtype=float))
            queue.append((z, len(rows[z]) - 1))
            pairs += dims[z]
    mats = {z: np.array(rows[z]) for z in zs}
    head = 0
    if explore == "sim":  # anchors from simulated plays (exact beliefs, sampled observations)
        rng = np.random.default_rng(seed)
        starts = [(z, np.asarray(x, dtype=float)) for z, x in roots if z in rows]
        play = idle = 0
        while starts and play < plays and pairs < max_pairs and idle < 50:
            if deadline is not None and (play & 7) == 0 and time.monotonic() > deadline:
                break
            z, b = starts[play % len(starts)]
            play += 1
            idle += 1  # plays in a row that added no anchor
            for _step in range(500):
                a = int(ranking(z, b[None, :])[0, 0])
                _, blocks = m.blocks(z, a)
                zl = list(blocks)
                if not zl:
                    break
                ys = [blocks[z2][1] @ b for z2 in zl]
                ps = np.array([float(y.sum()) for y in ys])
                if ps.sum() < 1e-12:
                    break
                j = int(rng.choice(len(zl), p=ps / ps.sum()))
                z, b = zl[j], ys[j] / ps[j]
                A = mats[z]
                if np.abs(A - b[None, :]).sum(axis=1).min() > delta:
                    if pairs + dims[z] > max_pairs:
                        break
                    rows[z].append(b)
                    mats[z] = np.vstack([A, b[None, :]])
                    pairs += dims[z]
                    idle = 0
        head = play
        queue = []
    while head < len(queue) and pairs < max_pairs:
        if deadline is not None and (head & 31) == 0 and time.monotonic() > deadline:
            break
        z, i = queue[head]
        head += 1
        b = rows[z][i]
        a = int(ranking(z, b[None, :])[0, 0])
        _, blocks = m.blocks(z, a)
        for z2, (_, mt, _) in blocks.items():
            y = mt @ b
            p = float(y.sum())
            if p < 1e-9:
                continue
            y = y / p
            A = mats[z2]
            if np.abs(A - y[None, :]).sum(axis=1).min() > delta and pairs + dims[z2] <= max_pairs:
                rows[z2].append(y)
                mats[z2] = np.vstack([A, y[None, :]])
                queue.append((z2, len(rows[z2]) - 1))
                pairs += dims[z2]
    # node layout: anchors grouped by class
    zk = np.concatenate([np.full(len(rows[z]), z, dtype=np.int64) for z in zs])
    first = {}
    k = 0
    for z in zs:
        first[z] = k
        k += len(rows[z])
    K = k
    bel = [r for z in zs for r in rows[z]]
    norms = {z: (mats[z] ** 2).sum(axis=1) for z in zs}
    bmix = {z: (1 - mix) * mats[z] + mix / dims[z] for z in zs}
    am = {z: np.argmax(mats[z], axis=1) for z in zs}

    def qmdp_rank():
        out = np.zeros((K, na), dtype=np.int64)
        for z in zs:
            out[first[z]:first[z] + len(rows[z])] = ranking(z, mats[z])
        return out

    rank = qmdp_rank()
    act = rank[:, 0].copy()
    nxt = np.full((K, nz), -1, dtype=np.int64)

    def set_next(nodes: np.ndarray) -> None:
        """nxt of ``nodes`` for their current actions: the nearest anchor to b_mix's update."""
        nodes = np.asarray(nodes, dtype=np.int64)
        nxt[nodes] = -1
        key = zk[nodes] * na + act[nodes]
        for g in np.unique(key).tolist():
            G = nodes[key == g]
            z, a = int(zk[G[0]]), int(act[G[0]])
            B = bmix[z][G - first[z]]
            for z2, (_, mt, _) in m.blocks(z, a)[1].items():
                Y = (mt @ B.T).T
                Y /= Y.sum(axis=1, keepdims=True)
                if action == "mls" and same_ml:  # nearest among the same most likely state
                    nxt[G, z2] = first[z2] + _nearest(Y, mats[z2], norms[z2], am[z2])
                else:
                    nxt[G, z2] = first[z2] + _nearest(Y, mats[z2], norms[z2])

    set_next(np.arange(K))
    qmdp_nxt = nxt.copy()
    stats = {"anchors": K, "points": sum(dims[z] for z in zs) if points else 0, "pairs": pairs,
             "explored": head, "repaired": 0, "fallback": 0, "rounds": 0}
    nen = np.array([len(m.enabled[int(z)]) for z in zk], dtype=np.int64)

    def repair():
        """Make the pair chain proper: improper nodes move down their QMDP ranking, then
        send every observation to the fixed nodes. Returns (chain, bad) or None."""
        tries = np.zeros(K, dtype=np.int64)
        while True:
            ch = _AnchorChain(m, K, zk, act, nxt, fixed_alpha, dims)
            bad = ch.bad()
            if not bad.any():
                return ch, bad
            owner = np.repeat(np.arange(K), np.diff(ch.off))
            bn = np.unique(owner[bad])
            if deadline is not None and time.monotonic() > deadline:
                return None
            tries[bn] += 1
            mv = bn[tries[bn] < nen[bn]]
            fb = bn[tries[bn] >= nen[bn]]
            stats["repaired"] += len(mv)
            if len(mv):
                act[mv] = rank[mv, tries[mv]]
                set_next(mv)
            if len(fb):
                fbz = [k for k in fb.tolist() if all(z2 in fidx for z2 in
                                                     m.blocks(int(zk[k]), int(act[k]))[1])]
                if len(fbz) < len(fb) and not len(mv):
                    return None  # improper without a fixed node to fall back to
                for k in fbz:
                    for z2 in m.blocks(int(zk[k]), int(act[k]))[1]:
                        nxt[k, z2] = K + fidx[z2]
                    tries[k] = -10 ** 9  # stays on the fixed nodes
                stats["fallback"] += len(fbz)

    x = None
    can_fix = all(z in fidx for z in zs)
    if start in ("qmdp", "auto") or not can_fix:
        # the QMDP controller (nearest-anchor transitions); under "auto" only when its
        # chain converges fast (a slow one has huge values: start from the fixed nodes)
        got = repair()
        if got is not None:
            ch, bad = got
            try:  # under "auto" a bounded attempt: a slowly converging chain has huge values
                x = ch.solve(bad, None, deadline, maxiter=150 if start == "auto" and can_fix
                             else 5000)
            except Timeout:
                x = None
        stats["start"] = "qmdp"
        if x is not None and start == "auto" and can_fix and roots:
            # keep it unless the fixed nodes are better at the roots
            vq = vf = 0.0
            for z, r in roots:
                if z in first:
                    lo, n = first[z], len(rows[z])
                    vq += float((x[ch.off[lo]:ch.off[lo + n]].reshape(n, dims[z]) @ r).min())
                if z in fidx:
                    vf += float(fixed_alpha[fidx[z]] @ r)
            if vq > vf:
                x = None
                stats["qmdp_root"] = vq
    if x is None and can_fix:
        # the one-step controller: QMDP action, then the fixed nodes (no solve needed);
        # the improvement rounds bring the anchors in
        act[:] = rank[:, 0]
        nxt[:] = qmdp_nxt
        sel = nxt >= 0
        nxt[sel] = K + np.array([fidx.get(int(z2), 0) for z2 in range(nz)],
                                dtype=np.int64)[np.nonzero(sel)[1]]
        ch = _AnchorChain(m, K, zk, act, nxt, fixed_alpha, dims)
        bad = ch.bad()
        try:
            x = ch.solve(bad, None, deadline)
        except Timeout:
            x = None
        stats["start"] = "fixed"
    if x is None:
        return None
    ch0 = ch
    stats["seconds_first"] = round(time.monotonic() - t0, 3)

    def root_value(x, ch=None):
        ch = ch if ch is not None else ch0
        v = 0.0
        for z, r in roots:
            if z not in first:
                continue
            lo = first[z]
            n = len(rows[z])
            al = x[ch.off[lo]:ch.off[lo + n]].reshape(n, dims[z])
            v += float((al @ r).min())  # the anchors' own value (the fixed nodes aside)
        return v

    stats["root_first"] = root_value(x)
    cur = stats["root_first"]
    new_act = new_nxt = None

    rootw = sum(float(np.abs(r).sum()) for z, r in roots if z in first)

    def _trial(ids, bound=None):
        """The controller with the candidate changes of ``ids`` (minus the nodes left on
        pairs that cannot reach T), evaluated: (act, nxt, chain, x, bad, #changed) or None.
        With ``bound`` (and ``SCREEN``): None as well as soon as an iterate of its solve
        has a root value above ``bound`` by more than the iterate's error bound — the
        trial would be rejected; the kept trials are solved as without it."""
        t_act, t_nxt = act.copy(), nxt.copy()
        t_act[ids] = new_act[ids]
        t_nxt[ids] = new_nxt[ids]
        on = np.zeros(K, dtype=bool)
        on[ids] = True
        for _fix in range(30):  # revert the changed nodes on pairs that cannot reach T
            ch2 = _AnchorChain(m, K, zk, t_act, t_nxt, fixed_alpha, dims,
                               base=ch if INCREMENTAL_CHAIN else None)
            core = ch2.core()
            if not core.any():
                break
            owner = np.repeat(np.arange(K), np.diff(ch2.off))
            bn = np.unique(owner[core])
            rv = bn[on[bn]]
            if not len(rv):
                return None
            t_act[rv] = act[rv]
            t_nxt[rv] = nxt[rv]
            on[rv] = False
        else:
            return None
        if not on.any():
            return None
        bad2 = core  # no pair left that cannot reach T: none without a finite value
        check = None
        if bound is not None and SCREEN and not bad2.any():
            cmin = float(ch2.c.min())

            def check(xg, r):
                """Raise _Screened once x's root value minus its error is above bound."""
                rho = float(np.abs(r).max())  # (the recursive residual: then checked)
                if not cmin > 2.0 * rho:
                    return
                err = 2.0 * rho * float(np.abs(xg).max()) / cmin * rootw
                v = root_value(xg, ch2)
                if v - err > bound and v - ch2.err_bound(bad2, xg) * rootw > bound:
                    stats["screened"] = stats.get("screened", 0) + 1
                    if _DEBUG:
                        print("anchor screen", v, err, bound, flush=True)
                    raise _Screened
        try:
            x2 = ch2.solve(bad2, x, deadline, check=check)
        except (Timeout, _Screened):
            return None
        if x2 is None:
            return None
        return t_act, t_nxt, ch2, x2, bad2, int(on.sum())
    soft, deadline = deadline, (hard if hard is not None else deadline)
    plan = _backup_plan(m, zs)
    last_gain = 1.0
    f0 = 0  # the first share of FRACS tried in a round
    last_dur = 0.0  # seconds of the last accepted round
    occ_last = None  # the last round's occupancy (the next one's start)
    for _ in range(rounds):
        now = time.monotonic()
        if deadline is not None and now > deadline:
            break
        if not _keep_going(now + 0.5 * last_dur, soft, last_gain, keep_gain):
            break  # (about) past the soft deadline: go on only while rounds gain ≥ keep_gain
        t_round = now
        # the backup of every anchor over all anchors and fixed nodes, at the distribution
        # of the states the controller visits the node with from the roots (occupancy),
        # mixed with the anchor's own b_mix (b_mix alone at nodes not visited)
        al = {z: x[ch.off[first[z]]:ch.off[first[z] + len(rows[z])]].reshape(
            len(rows[z]), dims[z]) for z in zs}
        cand = {z: (np.vstack([al[z]] + ([fixed_alpha[fidx[z]][None, :]] if z in fidx else [])))
                for z in zs}
        W = dict(bmix)
        mass = np.zeros(K)
        if occupancy and roots:
            st0 = np.zeros(ch.N)
            for z, r in roots:
                if z in first:
                    k0 = first[z] + int(np.argmin(al[z] @ r))
                    st0[ch.off[k0]:ch.off[k0 + 1]] += r
            try:
                occ = ch.occupancy(bad, st0, deadline, occ_last)
            except Timeout:
                break
            occ_last = occ
            if occ is not None:
                for z in zs:
                    o = occ[ch.off[first[z]]:ch.off[first[z] + len(rows[z])]].reshape(
                        len(rows[z]), dims[z])
                    tot = o.sum(axis=1, keepdims=True)
                    mass[first[z]:first[z] + len(rows[z])] = tot[:, 0]
                    vis = tot > 1e-9
                    W[z] = np.where(vis, (1 - lam) * o / np.where(vis, tot, 1.0) + lam * bmix[z],
                                    bmix[z])
        best_q = np.concatenate([(W[z] * al[z]).sum(axis=1) for z in zs])
        best_q0 = best_q.copy()
        new_act = act.copy()
        new_nxt = nxt.copy()
        changed = np.zeros(K, dtype=bool)
        best_next = _backup_next(plan, W, cand, first, fidx, K)
        for z in zs:
            lo, n = first[z], len(rows[z])
            B = W[z]
            for a in m.enabled[z]:
                cost, blocks = m.blocks(z, a)
                q = B @ cost
                choice = {}
                for z2 in blocks:
                    vmin, choice[z2] = best_next[(z, a, z2)]
                    q = q + vmin
                better = q < best_q[lo:lo + n] - 1e-9 * (1 + np.abs(best_q[lo:lo + n]))
                if better.any():
                    idx = lo + np.nonzero(better)[0]
                    best_q[idx] = q[better]
                    new_act[idx] = a
                    new_nxt[idx] = -1
                    for z2, ch2 in choice.items():
                        new_nxt[idx, z2] = ch2[better]
                    changed[idx] = True
        if _DEBUG:
            print("anchor round: candidates", int(changed.sum()), flush=True)
        if not changed.any():
            break
        gain = (best_q0 - best_q) * (mass + 1e-12)
        accepted = False
        for fi in range(f0, len(FRACS)):  # all the changes; when worse, those that gain most
            frac = FRACS[fi]
            now = time.monotonic()
            if deadline is not None and now > deadline:
                break
            if stats["rounds"] and not _keep_going(now, soft, last_gain, keep_gain):
                break  # past the soft deadline with a round kept: no more trials
            ids = np.nonzero(changed)[0]
            if frac < 1.0:
                ids = ids[np.argsort(-gain[ids], kind="stable")[:max(1, int(frac * len(ids)))]]
            got = _trial(ids, cur + 1e-9 * (1 + abs(cur)))
            if got is None:
                continue
            t_act, t_nxt, ch2, x2, bad2, nchg = got
            v2 = root_value(x2, ch2)
            if _DEBUG:
                print("anchor round", stats["rounds"], frac, nchg, cur, v2, flush=True)
            if v2 <= cur + 1e-9 * (1 + abs(cur)):
                accepted = True
                break
        if not accepted:
            break
        # the next round starts from the share accepted now (one step larger when it was
        # the first one tried): the shares that failed would mostly fail again
        f0 = max(0, fi - 1) if fi == f0 else fi
        act, nxt, ch, x, bad = t_act, t_nxt, ch2, x2, bad2
        stats["rounds"] += 1
        done = v2 > cur * (1 - 1e-4)
        last_gain = (cur - v2) / max(cur, 1e-300)
        cur = v2
        last_dur = time.monotonic() - t_round
        if done:
            break
    stats["root"] = cur
    stats["seconds"] = round(time.monotonic() - t0, 3)
    alpha = [x[ch.off[k]:ch.off[k + 1]].copy() for k in range(K)]
    badm = [bad[ch.off[k]:ch.off[k + 1]].copy() for k in range(K)]
    return AnchorCtl(zk, bel, act, nxt, alpha, badm, fixed_ids, stats)


def preload_anchor(bottom, ctl: AnchorCtl) -> None:
    """Add an anchor controller's nodes to ``bottom.upper`` (bottom nodes)."""
    up = bottom.upper
    base = len(up.nodes)
    K = ctl.nnode
    for k in range(K):
        z = int(ctl.z[k])
        nx = {}
        for z2 in np.nonzero(ctl.nxt[k] >= 0)[0].tolist():
            j = int(ctl.nxt[k, z2])
            nx[int(z2)] = base + j if j < K else int(ctl.fixed_ids[j - K])
        alpha, bad = ctl.alpha[k], ctl.bad[k]
        up.nodes.append((z, int(ctl.act[k]), nx))
        up.alpha.append((np.where(bad, 0.0, alpha), bad))
        up.val[z].add(np.where(bad, 0.0, alpha))
        up.bad[z].add(bad.astype(float))
        up.ids[z].append(base + k)
    bottom.preloaded = True
