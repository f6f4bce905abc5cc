"""Vectorised helpers of ``solve --method bounds``: the bottom controller and the exact FSC check.

Two pieces, both on numpy/scipy arrays built once per model (:class:`Kit`):

* :func:`support_controller` — a proper support-based bottom controller (stage 1 of
  ``bounds.py``). Node (U, j) plays ``ctrl[U][j]`` and moves to (U', (j+1) mod |ctrl[U']|)
  for the successor support U' (lists of length one are plain support-based actions,
  longer lists cycle through Allow(U)). Start: the greedy single action for the corner
  values on every support; supports with a pair that cannot reach T (graph check on the
  pair chain, vectorised) switch to cycling until the chain is proper; then greedy
  improvement rounds (a support switches to one action when that lowers Σ_s Q and the
  chain stays proper). Floats only: the controller's value is re-checked exactly by
  :func:`certify_fsc`.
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

    back = sp.csr_matrix((np.ones(len(src), dtype=np.int8), (dst, src)), shape=(n, n))
    reach = start.copy()
    frontier = np.nonzero(reach)[0]
    while len(frontier):
        nxt = np.unique(_expand(back, frontier)[1])
        nxt = nxt[~reach[nxt]]
        reach[nxt] = True
        frontier = nxt
    return reach


# ---------------------------------------------------------------------------------------
# The support controller.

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
        mat = sp.csc_matrix((self.pr, (self.src, self.dst)), shape=(n, n))
        a = sp.identity(n, format="csc") - mat
        return np.atleast_1d(spl.spsolve(a, self.c) if n > 1 else self.c / a.toarray()[0, 0])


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

class Timeout(Exception):
    pass


def fsc_pairs(kit: Kit, nodes: list, init_pairs: list, deadline: float | None):
    """Reachable (node, state) pairs of the product chain and its rows (arrays).

    Returns (keys sorted, src, dst, qint, qf, exit mask, node_act) or None when an
    action is not enabled or a successor observation has no next node.
    """
    n = kit.n
    nz = kit.problem.n_obs
    nn = len(nodes)
    node_act = np.array([a for _, a, _ in nodes], dtype=np.int64)
    nk, nv = [], []
    for i, (_, _, nxt) in enumerate(nodes):
        for z, j in nxt.items():
            nk.append(i * nz + z)
            nv.append(j)
    nk = np.array(nk, dtype=np.int64)
    order = np.argsort(nk, kind="stable")
    nk, nv = nk[order], np.array(nv, dtype=np.int64)[order]
    del nn

    def step(keys, want_q=True):
        nd, st = keys // n, keys % n
        out_src, out_t, out_nd2, out_q, out_qf = [], [], [], [], []
        act = node_act[nd]
        for a in np.unique(act):
            sel = np.nonzero(act == a)[0]
            if not kit.en[a][st[sel]].all():
                return None
            own, t, qf, ei = _expand(kit.P[a], st[sel], True)
            s_idx = sel[own]
            tg = kit.tmask[t]
            s_idx, t, qf, ei = s_idx[~tg], t[~tg], qf[~tg], ei[~tg]
            qi = kit.Qobj[a][ei] if want_q else ei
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
                cat(out_q, object) if want_q else None, cat(out_qf, np.float64))

    start = np.unique(np.array([nd * n + s for nd, s in init_pairs if not kit.tmask[s]],
                               dtype=np.int64))
    dense = len(nodes) * n <= _DENSE
    if dense:  # visited pairs as a flat mask (else a set of keys)
        mask = np.zeros(len(nodes) * n, dtype=bool)
        mask[start] = True
    else:
        seen = set(start.tolist())
    frontier = start
    while len(frontier):
        if deadline is not None and time.monotonic() > deadline:
            raise Timeout
        got = step(frontier, False)
        if got is None:
            return None
        _, t, nd2, _, _ = got
        cand = np.unique(nd2 * n + t)
        if dense:
            frontier = cand[~mask[cand]]
            mask[frontier] = True
        else:
            fresh = np.fromiter((k not in seen for k in cand.tolist()), dtype=bool,
                                count=len(cand))
            frontier = cand[fresh]
            seen.update(frontier.tolist())
    keys = np.nonzero(mask)[0].astype(np.int64) if dense else np.array(sorted(seen),
                                                                       dtype=np.int64)
    got = step(keys)
    if got is None:
        return None
    si, t, nd2, qi, qf = got
    dst = np.searchsorted(keys, nd2 * n + t)
    qsum = _rowsum(si, qi, len(keys))
    exitp = (qsum < kit.D).astype(bool)
    return keys, si, dst, qi, qf, exitp, node_act


def certify_fsc(problem, m, nodes: list, alpha: list, init: dict, deadline: float | None = None,
                bits: int = 30, sweeps: int = 50):
    """Return {(node, state): Fraction} on the reachable non-target pairs, or a verdict.

    ``False`` when the controller is rejected outright (an action not enabled, a missing
    next node, or a reachable pair that cannot reach T); the number of reachable pairs
    (an int) when the check cannot decide (non-finite float values, or the repair
    sweeps do not converge) — the caller may then try the Fraction path. Raises
    :class:`Timeout` past ``deadline``.
    """
    kit = kit_of(m)
    n = kit.n
    init_pairs = []
    for _, bel in problem.initial_beliefs:
        z = problem.obs[bel[0][0]]
        if z in init:
            init_pairs.extend((init[z], s) for s, _ in bel)
    got = fsc_pairs(kit, nodes, init_pairs, deadline)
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
    # int64 when D·max X + max Cd·2^B stays well below 2^62, else Python integers
    small = (kit.intok and (D * (math.ceil(top * 1.01 + 2) << b) + (kit.maxc << b)) < _LIM // 4
             and top * (1 << b) < 2.0 ** 52)
    dt = np.int64 if small else object
    cint = np.zeros(N, dtype=dt)
    for a in np.unique(act):
        sel = act == a
        cint[sel] = (kit.cint[a] if small else kit.cobj[a])[st[sel]]
    Xf = np.ceil((af * (1 + 1e-7) + 1e-7) * float(1 << b))
    if small:
        X = Xf.astype(np.int64)
        q = qi.astype(np.int64)
    else:
        X = np.empty(N, dtype=object)
        X[:] = [int(v) for v in Xf.tolist()]
        q = qi
    perm = np.argsort(src, kind="stable")
    s_src, s_dst, s_q = src[perm], dst[perm], q[perm]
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
