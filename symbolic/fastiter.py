"""Algorithm 1 layer by layer in numpy: the same exact DAG and values as ``iteration.py``.

:class:`FastDAG` builds the belief DAG of :class:`iteration.BeliefDAG` (same node ids,
layers, edges, values R_r, A_r, E_r and chosen actions, see that module's docstring) but
expands and evaluates a whole layer at once:

* Nodes are stored per refined observation class z as int64 rows of canonical weights
  over the states of z (0 outside the support). Beliefs never leave their class, so
  equal beliefs are equal rows of one class.
* Expanding a layer: for every class z, action a and successor class z', the
  unnormalised successors are ``rows_z @ P_a[z, z']`` (integer matrix product), the
  canonical child is the row divided by its gcd (``np.gcd``, seeded with a multiple of
  it: a gcd of the support's maximal transition minors), and children are merged
  with the existing nodes of z' by a 64-bit row hash, every hash match re-checked by an
  exact row comparison (a collision hands over to the reference engine). New node ids
  follow the reference engine's discovery order (layer order, then actions ascending,
  then live successors by z, then target successors by z), so every id, layer and edge is
  the reference one.
* Evaluating a layer: padded tables ``G`` (g_z), ``J`` (child) per (slot, node), one slot
  per (action, successor class); R and A for all actions by gathers and sums, the
  lexicographic (R, A, E, lowest action) choice by masked minima. R and A are int64 when
  the a-priori bounds ``R ≤ D^r·W·(r·Cmax·Mc + L·max Mc·corner)`` and ``A ≤ D^r·W`` (W
  the layer's largest Σw; Mc = 1 and no corners unless terminal="mdp") stay below 2^62,
  else Python-int object arrays; E (and F, the leaves' L0 part with terminal="mdp") are
  Python-int object arrays, computed top-down-needed only: along the chosen actions from
  the roots and along (R, A)-tied actions where E breaks the tie (``_resolve``); every
  node on demand (``_complete``, for ``vals``).
* Forward guard: every expansion needs D·Σw < 2^62 and Cmax·Σw < 2^62 on the layer (so
  the products and sums of the update cannot overflow), class widths ≤ 62 (support
  bitmasks) and slot tables of at most ``MAX_TABLE`` entries; otherwise
  :class:`NeedReference` is raised before any change and ``algorithm1`` continues on
  :meth:`FastDAG.to_reference`, the reference engine. (Models with a large probability
  denominator D, e.g. RockSample's D = 10^6, outgrow int64 after a few steps and stay on
  the reference engine.)

The fields ``nodes``, ``index``, ``is_target``, ``edges``, ``layers`` and ``vals`` are lazy
views with the reference types (tuples and Python ints) for the certificate writer, the
strategy export and the exact closure.
"""

from __future__ import annotations

import itertools
import time
from fractions import Fraction
from math import gcd, lcm

import numpy as np

from .beliefs import IntModel, Key, canonical

LIM = 1 << 62
MAX_TABLE = 12_000_000  # entries of one layer's (slot × node) tables (G, GW, J, Jpos)
_MIX2 = np.uint64(0xBF58476D1CE4E5B9)


class NeedReference(Exception):
    """The fast engine cannot continue exactly (int64 bound, hash collision, size)."""


def _hash(rows: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Return a 64-bit hash per row (wrapping arithmetic; collisions are re-checked)."""
    with np.errstate(over="ignore"):
        h = rows.view(np.uint64) @ keys if rows.shape[1] else np.zeros(len(rows), np.uint64)
        h = h ^ (h >> np.uint64(31))
        h = h * _MIX2
        h = h ^ (h >> np.uint64(29))
    return h


def _same_rows(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool((a == b).all())


def _argsort_small(x: np.ndarray) -> np.ndarray:
    """Stable argsort of small non-negative int64 values: sort (value << b | index)."""
    n = len(x)
    b = max(1, int(n).bit_length())
    top = int(x.max()) if n else 0
    if n < 64 or top >= 1 << (62 - b):
        return np.argsort(x, kind="stable")
    key = (x << b) | np.arange(n, dtype=np.int64)
    key.sort()
    return key & ((1 << b) - 1)


def _argsort_u64(h: np.ndarray) -> np.ndarray:
    """argsort of uint64 values by a plain sort of (high bits | index) keys.

    np.sort is several times faster than np.argsort here. Values equal in their high
    64 − b bits come out in index order; if that leaves the values unsorted (two
    different values with the same high bits, rare), fall back to np.argsort.
    """
    n = len(h)
    b = max(1, int(n).bit_length())
    if n < 64 or b > 40:
        return np.argsort(h)
    mask = np.uint64((1 << b) - 1)
    key = (h & ~mask) | np.arange(n, dtype=np.uint64)
    key.sort()
    o = (key & mask).astype(np.int64)
    hs = np.take(h, o)
    if not np.all(hs[1:] >= hs[:-1]):
        return np.argsort(h)
    return o


def _uniq(x: np.ndarray) -> np.ndarray:
    """Sorted distinct values (sort based; np.unique's hash path is slow here)."""
    s = np.sort(x)
    if len(s) < 2:
        return s
    keep = np.empty(len(s), dtype=bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]


def _group(x: np.ndarray):
    """Return (sorted distinct values, inverse, index of the first occurrence of each)."""
    o = np.argsort(x, kind="stable")
    s = x[o]
    keep = np.empty(len(s), dtype=bool)
    if len(s):
        keep[0] = True
        np.not_equal(s[1:], s[:-1], out=keep[1:])
    grp = np.cumsum(keep) - 1
    inv = np.empty(len(x), dtype=np.int64)
    inv[o] = grp
    return s[keep], inv, o[keep]


def _det(m: list[list[int]]) -> int:
    """Exact determinant of a small integer matrix (Bareiss, fraction-free)."""
    a = [row[:] for row in m]
    n = len(a)
    sign, prev = 1, 1
    for k in range(n - 1):
        if a[k][k] == 0:
            for i in range(k + 1, n):
                if a[i][k]:
                    a[k], a[i] = a[i], a[k]
                    sign = -sign
                    break
            else:
                return 0
        for i in range(k + 1, n):
            for j in range(k + 1, n):
                a[i][j] = (a[i][j] * a[k][k] - a[i][k] * a[k][j]) // prev
        prev = a[k][k]
    return sign * a[n - 1][n - 1] if n else 1


def _gcd_rows(block: np.ndarray) -> np.ndarray:
    g = block[:, 0].copy()
    for c in range(1, block.shape[1]):
        np.gcd(g, block[:, c], out=g)
    return g


class _Layer:
    """One layer: node ids (sorted); after expansion its slot tables."""

    __slots__ = ("ids", "W", "maxW", "slot_a", "slot_live", "lcols", "acols", "C", "valid",
                 "G", "J", "Jpos", "acts", "GW")

    def __init__(self, ids: np.ndarray, W: np.ndarray):
        self.ids = ids
        self.W = W
        self.maxW = int(W.max()) if len(W) else 0
        self.J = None


class _Vals:
    """Values of one layer at the current horizon: R, A (int64 or object), E, a*."""

    __slots__ = ("R", "A", "E", "act", "leaf", "have", "cand", "multi", "F")

    def __init__(self, R, A, E, act, leaf=False):
        self.R, self.A, self.E, self.act, self.leaf = R, A, E, act, leaf
        self.have = np.zeros(len(E), dtype=bool) if leaf else None
        self.cand = self.multi = self.F = None


class FastDAG:
    """Drop-in replacement of :class:`iteration.BeliefDAG` (see the module docstring)."""

    def __init__(self, problem, win, chain, corners: dict | None = None):
        self.problem = problem
        im = self.im = IntModel(problem)
        self.D, self.L = im.D, im.L
        self.allow = win.allow
        self.chain = chain
        self.M = lcm(1, *(v.denominator for v in chain.value.values()))
        self._tint = {p: v.numerator * (self.M // v.denominator) for p, v in chain.value.items()}
        n = problem.n_states
        self.nA = len(problem.actions)
        obs = problem.obs
        target = problem.target
        ncls = max(obs) + 1 if n else 0
        members: list[list[int]] = [[] for _ in range(ncls)]
        for s in range(n):
            members[obs[s]].append(s)
        self._cstates = [np.array(m, dtype=np.int64) for m in members]
        self._ctarget = [bool(m) and m[0] in target for m in members]
        if any(len(m) > 62 for m in members):
            raise NeedReference("observation class wider than 62 states")
        self._cpos = np.zeros(n, dtype=np.int64)
        for m in members:
            for j, s in enumerate(m):
                self._cpos[s] = j
        self._cmax = max((c for row in im.cost for c in row.values()), default=0)
        # terminal="mdp" (see BeliefDAG): leaves valued Σ w(s)·Mc·corner(s), kept as F
        self.corners = corners
        self.Mc = lcm(1, *(v.denominator for v in corners.values())) if corners else 1
        cint = {} if corners is None else {
            s: v.numerator * (self.Mc // v.denominator) for s, v in corners.items()}
        self._cvec = None if corners is None else [
            np.array([cint.get(st, 0) for st in m], dtype=object) for m in members]
        self._cmaxc = max(cint.values(), default=0)
        if self._cmax >= LIM or self.D >= LIM:
            raise NeedReference("scaled costs or probabilities too large")
        rng = np.random.default_rng(0x5EC0)
        self._hkeys = [rng.integers(1, 1 << 63, size=len(m), dtype=np.uint64) | np.uint64(1)
                       for m in members]
        self._plans: dict = {}
        self._gbound: dict = {}
        # node store
        self._rows = [np.zeros((0, len(m)), dtype=np.int64) for m in members]
        self._cgid = [np.zeros(0, dtype=np.int64) for _ in members]
        self._chash: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in members]
        self._cls = np.zeros(0, dtype=np.int64)
        self._loc = np.zeros(0, dtype=np.int64)
        self._sid = np.zeros(0, dtype=np.int64)
        self._first = np.zeros(0, dtype=np.int64)  # first layer holding the node, -1: none
        self._tgt = np.zeros(0, dtype=bool)
        self._Wn = np.zeros(0, dtype=np.int64)
        # supports
        self._sup: dict[tuple[int, int], int] = {}
        self._sup_states: list[tuple[int, ...]] = []
        self._sup_allow: list[tuple[int, ...] | None] = []
        self._sup_tv: list = []
        self._sup_amask = np.zeros((0, self.nA), dtype=bool)
        self.k = 0
        self._edge_cache: dict[int, tuple] = {}
        self._vals_views = None
        self._keys: list | None = None
        self._layer_lists: dict[int, list[int]] = {}
        roots = []
        for pz, b in problem.initial_beliefs:
            roots.append((Fraction(pz), self._node_of_key(canonical(b), create=True)))
        self.roots = tuple(roots)
        first = sorted({i for _, i in roots if not self._tgt[i]})
        ids = np.array(first, dtype=np.int64)
        self._first[ids] = 0
        self._layers = [_Layer(ids, self._totals(ids))]
        self._vals = [self._leaf_vals(self._layers[0])]
        self._dpow = [1]
        self.nodes = _NodesView(self)
        self.index = _IndexView(self)
        self.is_target = _TargetView(self)
        self.edges = _EdgesView(self)

    # -- store -----------------------------------------------------------------------
    def _support_ids(self, z: int, rows: np.ndarray) -> np.ndarray:
        w = rows.shape[1]
        bits = (rows > 0).astype(np.int64) @ (np.int64(1) << np.arange(w, dtype=np.int64))
        ub = _uniq(bits)
        inv = np.searchsorted(ub, bits)
        out = np.empty(len(ub), dtype=np.int64)
        cs = self._cstates[z]
        for j, b in enumerate(ub.tolist()):
            sid = self._sup.get((z, b))
            if sid is None:
                sid = self._sup[(z, b)] = len(self._sup_states)
                st = tuple(int(cs[c]) for c in range(w) if b >> c & 1)
                self._sup_states.append(st)
                acts = None if self._ctarget[z] else self.allow.get(frozenset(st))
                self._sup_allow.append(None if acts is None else tuple(sorted(acts)))
                self._sup_tv.append(None)
                mask = np.zeros((1, self.nA), dtype=bool)
                if acts is not None:
                    mask[0, list(acts)] = True
                self._sup_amask = np.concatenate([self._sup_amask, mask])
            out[j] = sid
        return out[inv]

    def _grow(self, nn: int) -> None:
        """Extend the per-node arrays to ``nn`` nodes."""
        grow = nn - len(self._cls)
        if grow <= 0:
            return
        if nn >= 1 << 31:
            raise NeedReference("more than 2^31 nodes")
        self._cls = np.concatenate([self._cls, np.full(grow, -1, dtype=np.int64)])
        self._loc = np.concatenate([self._loc, np.zeros(grow, dtype=np.int64)])
        self._sid = np.concatenate([self._sid, np.full(grow, -1, dtype=np.int64)])
        self._first = np.concatenate([self._first, np.full(grow, -1, dtype=np.int64)])
        self._tgt = np.concatenate([self._tgt, np.zeros(grow, dtype=bool)])
        self._Wn = np.concatenate([self._Wn, np.zeros(grow, dtype=np.int64)])

    def _append(self, z: int, rows: np.ndarray, hashes: np.ndarray, ids: np.ndarray) -> None:
        """Add the new nodes ``ids`` of class z (rows, hashes aligned with ids)."""
        base = len(self._rows[z])
        self._rows[z] = np.concatenate([self._rows[z], rows])
        self._cgid[z] = np.concatenate([self._cgid[z], ids])
        hs, hi = hashes, ids
        if len(hs) > 1 and not np.all(hs[1:] > hs[:-1]):
            o = np.argsort(hs)
            hs, hi = hs[o], hi[o]
        self._chash[z].append((hs, hi))  # merged by the next lookup
        self._grow(int(ids.max()) + 1 if len(ids) else 0)
        self._cls[ids] = z
        self._loc[ids] = base + np.arange(len(ids), dtype=np.int64)
        self._tgt[ids] = self._ctarget[z]
        self._Wn[ids] = rows @ np.ones(rows.shape[1], dtype=np.int64)

    def _sids(self, ids: np.ndarray) -> np.ndarray:
        """Support ids of nodes (computed on first use)."""
        sid = self._sid[ids]
        miss = sid < 0
        if miss.any():
            mi = ids[miss]
            cls = self._cls[mi]
            for z in _uniq(cls).tolist():
                sel = mi[cls == z]
                self._sid[sel] = self._support_ids(z, self._rows[z][self._loc[sel]])
            sid = self._sid[ids]
        return sid

    def _lookup(self, z: int, rows: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Return the node id of every row of class z (-1 when new); exact re-check
        (the caller's when ``rows`` is None).

        ``h`` (the rows' hashes) should be sorted for speed (cache-friendly searches).
        """
        jid = np.full(len(h), -1, dtype=np.int64)
        ch = self._chash[z]
        while len(ch) > 1:  # one sorted array per class
            hs, hi = ch[0]
            h2, i2 = ch.pop()
            at = np.searchsorted(hs, h2)
            ch[0] = (np.insert(hs, at, h2), np.insert(hi, at, i2))
        for hs, hid in ch:
            p = np.searchsorted(hs, h)
            np.minimum(p, len(hs) - 1, out=p)
            m = np.take(hs, p) == h
            f = np.nonzero(m)[0]
            np.put(jid, f, np.take(hid, np.take(p, f)))
        if rows is not None:
            f = np.nonzero(jid >= 0)[0]
            if len(f) and not np.array_equal(self._rows[z][self._loc[jid[f]]], rows[f]):
                raise NeedReference("hash collision")
        return jid

    def _node_of_key(self, key: Key, create: bool = False) -> int | None:
        s0 = key[0]
        z = self.problem.obs[s0]
        cs = self._cstates[z]
        row = np.zeros((1, len(cs)), dtype=np.int64)
        for s, w in zip(key[0::2], key[1::2]):
            if self.problem.obs[s] != z:
                return None
            if w >= LIM:
                if create:
                    raise NeedReference("initial weights too large")
                return None
            row[0, self._cpos[s]] = w
        h = _hash(row, self._hkeys[z])
        j = int(self._lookup(z, row, h)[0])
        if j >= 0 or not create:
            return None if j < 0 else j
        j = len(self._cls)
        self._append(z, row, h, np.array([j], dtype=np.int64))
        return j

    def _key(self, i: int) -> Key:
        z = int(self._cls[i])
        row = self._rows[z][self._loc[i]].tolist()
        cs = self._cstates[z].tolist()
        out: list[int] = []
        for s, w in zip(cs, row):
            if w:
                out.append(s)
                out.append(w)
        return tuple(out)

    def _totals(self, ids: np.ndarray) -> np.ndarray:
        return self._Wn[ids]

    def _plan(self, z: int, a: int):
        """Return ``[(z', cols of z', P block (|z| × |z'|)), ...]`` for class z under a."""
        key = (z, a)
        got = self._plans.get(key)
        if got is not None:
            return got
        cs = self._cstates[z].tolist()
        obs = self.problem.obs
        into: dict[int, dict[int, int]] = {}
        for j, s in enumerate(cs):
            for t, p, _ in self.im.trans[s].get(a, ()):
                d = into.setdefault(obs[t], {})
                d[(j, t)] = d.get((j, t), 0) + p
        out = []
        for z2 in sorted(into):
            blk = np.zeros((len(cs), len(self._cstates[z2])), dtype=np.int64)
            for (j, t), p in into[z2].items():
                blk[j, self._cpos[t]] += p
            out.append((z2, blk))
        cost = np.array([self.im.cost[s].get(a, 0) for s in cs], dtype=np.int64)
        got = self._plans[key] = (out, cost)
        return got

    def _gcd_bound(self, sid: int, z: int, a: int, z2: int, blk: np.ndarray
                   ) -> tuple[bool, int]:
        """Return (z2 reachable, d) for beliefs with support ``sid`` in class z under a:
        gcd(u) | d for every update u = w·B of a canonical w (d = 0: no bound).

        B = the rows of ``blk`` for the support's states. For a |S|×|S| minor M of B,
        det(M)·w = u_M·adj(M), so gcd(u) divides det(M)·gcd(w) = det(M) (w is coprime).
        d = gcd of the first nonzero maximal minors; 0 (no bound: plain Euclid) when none
        is found among the first few or d does not fit in int64.
        """
        key = (sid, a, z2)
        got = self._gbound.get(key)
        if got is not None:
            return got
        cs = self._cpos[list(self._sup_states[sid])].tolist()
        B = blk[cs].tolist()
        n = len(B)
        cols = [c for c in range(len(B[0])) if any(r[c] for r in B)]
        if not cols:
            got = self._gbound[key] = (False, 0)
            return got
        d = 0
        tried = 0
        for pick in itertools.combinations(cols, n):
            det = _det([[r[c] for c in pick] for r in B])
            if det:
                d = gcd(d, det)
                if d == 1:
                    break
            tried += 1
            if tried >= 24:
                break
        if d >= LIM:
            d = 0
        got = self._gbound[key] = (True, d)
        return got

    # -- expansion -------------------------------------------------------------------
    def _expand(self, lay: _Layer):
        """Expand a layer: return (tables, new nodes, next layer) without committing."""
        ids = lay.ids
        m = len(ids)
        if lay.maxW and (self.D * lay.maxW >= LIM or self._cmax * lay.maxW >= LIM):
            raise NeedReference("weights too large for int64")
        nA = self.nA
        cls = self._cls[ids]
        sid = self._sids(ids)
        amask = self._sup_amask[sid]
        bad = np.nonzero(~amask.any(axis=1))[0]
        if len(bad):
            u = frozenset(self._sup_states[int(sid[bad[0]])])
            raise RuntimeError(f"belief support {sorted(u)} is not winning: Allow is undefined")
        C = np.zeros((m, nA), dtype=np.int64)
        blocks = []  # (a, z2, positions, g, canon rows)
        for z in np.unique(cls).tolist():
            sel = np.nonzero(cls == z)[0]
            rows = np.take(self._rows[z], np.take(self._loc, np.take(ids, sel)), axis=0)
            am = np.take(amask, sel, axis=0)
            sz = np.take(sid, sel)
            us = _uniq(sz)
            spos = np.searchsorted(us, sz)
            for a in np.nonzero(am.any(axis=0))[0].tolist():
                plan, cost = self._plan(z, a)
                ok = am[:, a]
                if ok.all():
                    pa, ra, sa = sel, rows, spos
                else:
                    pa, ra, sa = (np.compress(ok, sel), np.compress(ok, rows, axis=0),
                                  np.compress(ok, spos))
                np.put(C, pa * nA + a, ra @ cost)
                for z2, blk in plan:
                    info = [self._gcd_bound(s_, z, a, z2, blk) for s_ in us.tolist()]
                    rv = np.array([r_ for r_, _ in info], dtype=bool)
                    if not rv.any():
                        continue
                    pa2, ra2, sa2 = pa, ra, sa
                    if not rv.all():  # supports that cannot reach z2
                        keep = np.take(rv, sa)
                        pa2, ra2, sa2 = (np.compress(keep, pa), np.compress(keep, ra, axis=0),
                                         np.compress(keep, sa))
                    u = ra2 @ blk
                    gw = u @ np.ones(u.shape[1], dtype=np.int64)  # g·Σw of the child
                    if u.shape[1] > 1:  # gcd(d, u...) with d a multiple of gcd(u) (or 0)
                        g = np.take(np.array([d_ for _, d_ in info], dtype=np.int64), sa2)
                        for c in range(u.shape[1]):
                            np.gcd(g, u[:, c], out=g)
                        u = u // g[:, None]
                    else:
                        g = u[:, 0].copy()
                        u = np.ones_like(u)
                    if len(pa2):
                        blocks.append((a, z2, pa2, g, u, gw))
        # slots, in the reference's order within a node: action, live before target, z
        skeys = sorted({(a, self._ctarget[z2], z2) for a, z2, *_ in blocks})
        sidx = {(a, z2): j for j, (a, _, z2) in enumerate(skeys)}
        S = len(skeys)
        if S * m > MAX_TABLE:
            raise NeedReference("slot tables too large")
        G = np.zeros((S, m), dtype=np.int64)
        J = np.full((S, m), -1, dtype=np.int32)  # node ids < 2^31 (see _grow)
        byz: dict[int, list] = {}
        GW = np.zeros((S, m), dtype=np.int64)
        for a, z2, pa, g, u, gw in blocks:
            j = sidx[(a, z2)]
            np.put(G[j], pa, g)
            np.put(GW[j], pa, gw)
            byz.setdefault(z2, []).append((j, pa, u))
        n0 = len(self._cls)
        newc = []  # (z2, rows, hashes, minrank, occurrence rows, inverse)
        for z2, lst in byz.items():
            pos = np.concatenate([pa for _, pa, _ in lst])
            slot = np.concatenate([np.full(len(pa), j, dtype=np.int64) for j, pa, _ in lst])
            if len(self._cstates[z2]) == 1:  # one possible belief: the point mass
                one = np.ones((1, 1), dtype=np.int64)
                h1 = _hash(one, self._hkeys[z2])
                j1 = int(self._lookup(z2, one, h1)[0])
                if j1 >= 0:
                    np.put(J, slot * m + pos, j1)
                else:
                    jid = np.full(len(pos), -1, dtype=np.int64)
                    newc.append((z2, one, h1, np.array([(pos * S + slot).min()]),
                                 np.arange(len(pos)), np.zeros(len(pos), dtype=np.int64),
                                 jid, pos, slot))
                continue
            rows = np.concatenate([u for _, _, u in lst])
            h = _hash(rows, self._hkeys[z2])
            o = _argsort_u64(h)
            hs = np.take(h, o)
            jid_s = self._lookup(z2, None, hs)
            isnew = jid_s < 0
            f = np.nonzero(~isnew)[0]
            if len(f) and not _same_rows(
                    np.take(self._rows[z2], np.take(self._loc, np.take(jid_s, f)), axis=0),
                    np.take(rows, np.take(o, f), axis=0)):
                raise NeedReference("hash collision")
            new = np.nonzero(isnew)[0]
            pos_s, slot_s = np.take(pos, o), np.take(slot, o)
            if len(new):
                on = np.take(o, new)
                rank = np.take(pos_s, new) * S + np.take(slot_s, new)
                hn, rn = np.take(hs, new), np.take(rows, on, axis=0)
                start = np.empty(len(hn), dtype=bool)
                start[0] = True
                np.not_equal(hn[1:], hn[:-1], out=start[1:])
                st = np.nonzero(start)[0]
                inv = np.cumsum(start) - 1
                reps = np.take(rn, st, axis=0)
                if not _same_rows(np.take(reps, inv, axis=0), rn):
                    raise NeedReference("hash collision")
                newc.append((z2, reps, np.take(hn, st), np.minimum.reduceat(rank, st), new, inv,
                             jid_s, pos_s, slot_s))
            else:
                np.put(J, slot_s * m + pos_s, jid_s)
        # global ids of the new nodes: discovery order = smallest rank
        if newc:
            allrank = np.concatenate([c[3] for c in newc])
            order = _argsort_small(allrank)
            gid = np.empty(len(allrank), dtype=np.int64)
            gid[order] = n0 + np.arange(len(allrank), dtype=np.int64)
            off = 0
            adds = []
            for z2, reps, uh, _, newo, inv, jid, pos, slot in newc:
                g_ids = gid[off:off + len(reps)]
                off += len(reps)
                np.put(jid, newo, np.take(g_ids, inv))
                np.put(J, slot * m + pos, jid)
                adds.append((z2, reps, uh, g_ids))
        else:
            adds = []
        tab = (skeys, C, amask, G, J, GW)
        return tab, adds

    def _commit_tables(self, lay: _Layer, tab) -> None:
        skeys, C, amask, G, J, GW = tab
        lay.slot_a = np.array([a for a, _, _ in skeys], dtype=np.int64)
        lay.slot_live = np.array([not t for _, t, _ in skeys], dtype=bool)
        lay.C, lay.valid, lay.G, lay.J, lay.GW = C, amask, G, J, GW
        lay.acts = np.nonzero(amask.any(axis=0))[0].tolist()
        lay.lcols = {a: np.nonzero((lay.slot_a == a) & lay.slot_live)[0] for a in lay.acts}
        lay.acols = {}

    # -- values ----------------------------------------------------------------------
    def _leaf_vals(self, lay: _Layer) -> _Vals:
        m = len(lay.ids)
        E = np.zeros(m + 1, dtype=object)
        R = np.zeros(m + 1, dtype=np.int64)
        F = None
        if self._cvec is not None:  # F_0 = Σ w(s)·Mc·corner(s), R_0 = L·F_0
            F = np.zeros(m + 1, dtype=object)
            cls = self._cls[lay.ids]
            for z in _uniq(cls).tolist():
                sel = np.nonzero(cls == z)[0]
                rows = np.take(self._rows[z], np.take(self._loc, lay.ids[sel]), axis=0)
                F[sel] = (rows.astype(object) * self._cvec[z][None, :]).sum(axis=1)
            R = F * self.L
        v = _Vals(R, np.append(lay.W, 0), E, np.full(m, -1, dtype=np.int64), True)
        v.F = F
        v.have[m] = True
        return v

    def _leaf_E(self, lay: _Layer, vals: _Vals, pos: np.ndarray) -> None:
        """Fill E_0 = Σ w(s)·M·T_allow(s, supp) at the given leaf positions (if missing)."""
        E = vals.E
        pos = _uniq(pos)
        pos = pos[pos < len(lay.ids)]
        pos = pos[~vals.have[pos]]
        if not len(pos):
            return
        vals.have[pos] = True
        ids = lay.ids[pos]
        cls = self._cls[ids]
        for z in np.unique(cls).tolist():
            sel = np.nonzero(cls == z)[0]
            nid = ids[sel]
            rows = self._rows[z][self._loc[nid]].astype(object)
            sids = self._sids(nid)
            us = _uniq(sids).tolist()
            tv = np.empty((len(us), rows.shape[1]), dtype=object)
            for j, s in enumerate(us):
                t = self._sup_tv[s]
                if t is None:
                    st = self._sup_states[s]
                    u = frozenset(st)
                    t = [0] * rows.shape[1]
                    for x in st:
                        t[self._cpos[x]] = self._tint[(x, u)]
                    self._sup_tv[s] = t
                tv[j] = t
            tix = np.searchsorted(np.array(us, dtype=np.int64), sids)
            E[pos[sel]] = (rows * tv[tix]).sum(axis=1)

    def _evaluate(self, d: int, r: int, nxt: _Vals) -> _Vals:
        """R and A of layer d (remaining horizon r) and its (R, A)-optimal actions."""
        lay = self._layers[d]
        m = len(lay.ids)
        dr = self._dpow[r]
        br = dr * lay.maxW * (self._cmax * self.Mc * r + self.L * self._cmaxc)
        ba = dr * lay.maxW
        objr, obja = br >= LIM, ba >= LIM
        Rn, An = nxt.R, nxt.A
        Rn = Rn.astype(object) if objr else Rn.astype(np.int64)
        An = An.astype(object) if obja else An.astype(np.int64)
        G, Jp = lay.G, lay.Jpos
        Gr = G.astype(object) if objr else G
        Ga = G.astype(object) if obja else G
        sent_r, sent_a = br + 1, ba + 1
        nA = self.nA
        R = np.full((nA, m), sent_r, dtype=object if objr else np.int64)
        for a in lay.acts:
            c = lay.lcols[a]
            v = (lay.C[:, a].astype(object) if objr else lay.C[:, a]) * (dr * self.Mc)
            if nxt.leaf and self._cvec is None:  # R_0 = 0
                pass
            elif len(c) == 1:
                v = v + Gr[c[0]] * np.take(Rn, Jp[c[0]])
            elif len(c):
                v = v + (Gr[c] * np.take(Rn, Jp[c])).sum(axis=0)
            R[a] = np.where(lay.valid[:, a], v, sent_r)
        best = R.min(axis=0)
        cand = R == best[None, :]
        A = np.full((nA, m), sent_a, dtype=object if obja else np.int64)
        for a in lay.acts:
            c = lay.lcols[a]
            if nxt.leaf and not obja:  # A_0 = Σw: g·A_0(child) = Σ u, kept by the expansion
                v = lay.GW[c].sum(axis=0) if len(c) else np.zeros(m, dtype=np.int64)
            elif len(c) == 1:
                v = Ga[c[0]] * np.take(An, Jp[c[0]])
            elif len(c):
                v = (Ga[c] * np.take(An, Jp[c])).sum(axis=0)
            else:
                v = np.zeros(m, dtype=object if obja else np.int64)
            A[a] = np.where(cand[a], v, sent_a)
        besta = A.min(axis=0)
        cand2 = A == besta[None, :]
        act = cand2.argmax(axis=0)
        multi = cand2.sum(axis=0) > 1
        v = _Vals(np.append(best, 0), np.append(besta, 0), np.zeros(m + 1, dtype=object), act)
        v.have = np.zeros(m + 1, dtype=bool)
        v.have[m] = True
        v.cand = cand2 if multi.any() else None
        v.multi = multi
        if self._cvec is not None:
            v.F = np.zeros(m + 1, dtype=object)
        return v

    def _fill_E(self, d: int, pos: np.ndarray) -> None:
        """Compute E (and the E tie-break of a*) at layer-d positions ``pos``.

        The children's E along every (R, A)-optimal action must be available (or the
        children are leaves, filled here on demand).
        """
        vals = self._vals[d]
        if vals.leaf:
            self._leaf_E(self._layers[d], vals, pos)
            return
        pos = pos[~vals.have[pos]]
        if not len(pos):
            return
        lay, nxt = self._layers[d], self._vals[d + 1]
        act = vals.act
        if vals.cand is not None:
            mp = pos[vals.multi[pos]]
            if len(mp):
                best_e = [None] * len(mp)
                best_a = act[mp].copy()
                for a in lay.acts:
                    rows = np.nonzero(vals.cand[a, mp])[0]
                    if not len(rows):
                        continue
                    e = self._E_sum(d, nxt, mp[rows], a)
                    for j, x in zip(rows.tolist(), e.tolist()):
                        if best_e[j] is None or x < best_e[j]:
                            best_e[j], best_a[j] = x, a
                act[mp] = best_a
        pa = act[pos]
        for a in lay.acts:
            rows = pos[pa == a]
            if len(rows):
                vals.E[rows] = self._E_sum(d, nxt, rows, a)
                if vals.F is not None:
                    c = lay.lcols[a]
                    if len(c):
                        p = lay.Jpos[np.ix_(c, rows)]
                        vals.F[rows] = (lay.G[np.ix_(c, rows)].astype(object)
                                        * nxt.F[p]).sum(axis=0)
        vals.have[pos] = True

    def _children(self, d: int, pos: np.ndarray, every: bool) -> np.ndarray:
        """Positions in layer d+1 of the live children of ``pos`` along a* (with
        ``every``: along every (R, A)-optimal action, as long as a* is undecided)."""
        lay, vals = self._layers[d], self._vals[d]
        Jp = lay.Jpos[:, pos]
        if every and vals.cand is not None:
            ok = vals.cand[:, pos][lay.slot_a]
            und = ~vals.have[pos] & vals.multi[pos]
            ok &= und[None, :] | (lay.slot_a[:, None] == vals.act[pos][None, :])
        else:
            ok = lay.slot_a[:, None] == vals.act[pos][None, :]
        ok &= lay.slot_live[:, None]
        ch = _uniq(Jp[ok])
        return ch[ch < len(self._layers[d + 1].ids)]

    def _resolve(self, pos0: np.ndarray, d0: int = 0) -> None:
        """E (and a*) on the part of the DAG below ``pos0`` (layer d0) that they depend on."""
        need = [pos0]
        for d in range(d0, self.k):
            need.append(self._children(d, need[-1], True))
        for d in range(self.k, d0 - 1, -1):
            self._fill_E(d, need[d - d0])

    def _complete(self) -> None:
        """E and a* at every node (on demand: certificates, ``vals``, ``to_reference``)."""
        for d in range(self.k, -1, -1):
            self._fill_E(d, np.arange(len(self._layers[d].ids), dtype=np.int64))

    def _E_sum(self, d: int, nxt: _Vals, rows: np.ndarray, a: int) -> np.ndarray:
        lay = self._layers[d]
        c = lay.lcols[a]
        if not len(c):
            return np.zeros(len(rows), dtype=object)
        p = lay.Jpos[np.ix_(c, rows)]
        if nxt.leaf:
            self._leaf_E(self._layers[d + 1], nxt, p.reshape(-1))
        elif not nxt.have[p].all():
            raise AssertionError("E of a child used before it was computed")
        e = nxt.E[p]
        return (lay.G[np.ix_(c, rows)].astype(object) * e).sum(axis=0)

    # -- one step --------------------------------------------------------------------
    def advance(self, deadline: float | None = None, max_beliefs: int | None = None) -> None:
        """Go from horizon k to k+1 (same contract as ``BeliefDAG.advance``)."""
        from .iteration import LimitReached

        k = self.k
        lay = self._layers[k]
        tab, adds = self._expand(lay)
        skeys, J = tab[0], tab[4]
        live = np.array([not t for _, t, _ in skeys], dtype=bool)
        mark = np.zeros(len(self._cls) + sum(len(a[3]) for a in adds) + 1, dtype=bool)
        np.put(mark, np.compress(live, J, axis=0), True)  # -1: the last (spare) entry
        mark[-1] = False
        nxt_ids = np.nonzero(mark)[0]
        if deadline is not None and time.monotonic() > deadline:
            raise LimitReached("time limit")
        if max_beliefs is not None and self.n_beliefs + len(nxt_ids) > max_beliefs:
            raise LimitReached("belief limit")
        # commit the structure
        self._grow(len(self._cls) + sum(len(a[3]) for a in adds))
        for z2, reps, uh, g_ids in adds:
            self._append(z2, reps, uh, g_ids)
        self._commit_tables(lay, tab)
        self._set_jpos(lay, nxt_ids)
        fresh = nxt_ids[self._first[nxt_ids] < 0]
        self._first[fresh] = k + 1
        nlay = _Layer(nxt_ids, self._totals(nxt_ids))
        kk = k + 1
        while len(self._dpow) <= kk:
            self._dpow.append(self._dpow[-1] * self.D)
        old_layers = self._layers
        self._layers = self._layers + [nlay]
        try:
            vals = self._evaluate_all(kk, deadline)
        except BaseException:
            self._layers = old_layers
            raise
        self._vals = vals
        self.k = kk
        self._resolve_roots()

    @classmethod
    def from_reference(cls, ref) -> "FastDAG":
        """Return a FastDAG with the state of the reference ``BeliefDAG`` ``ref``.

        Same node ids (inserted in id order), layers and values; the expansion tables
        of layers 0..k−1 are recomputed (every child must already exist). Raises
        :class:`NeedReference` when the fast engine cannot represent the state.
        """

        class _Allow:
            allow = ref.allow

        front = ref.layers[ref.k]
        if front and ref.D * max(max(ref.nodes[i][1::2]) for i in front) >= LIM:
            raise NeedReference("weights too large for int64")
        fd = cls(ref.problem, _Allow, ref.chain, ref.corners)
        if fd.roots != tuple(ref.roots):
            raise NeedReference("roots differ")
        n0, nodes = len(fd._cls), ref.nodes
        obs = fd.problem.obs
        byz: dict[int, tuple[list, list]] = {}
        for i in range(n0, len(nodes)):
            key = nodes[i]
            z = obs[key[0]]
            row = [0] * len(fd._cstates[z])
            for s_, w in zip(key[0::2], key[1::2]):
                if w >= LIM:
                    raise NeedReference("weights too large for int64")
                row[int(fd._cpos[s_])] = w
            got = byz.setdefault(z, ([], []))
            got[0].append(i)
            got[1].append(row)
        fd._grow(len(nodes))
        for z, (ids, rows) in byz.items():
            ids = np.array(ids, dtype=np.int64)
            rows = np.array(rows, dtype=np.int64).reshape(len(ids), len(fd._cstates[z]))
            h = _hash(rows, fd._hkeys[z])
            o = np.argsort(h)
            hs = h[o]
            dup = len(hs) > 1 and not np.all(hs[1:] > hs[:-1])
            if dup or (fd._lookup(z, None, hs) >= 0).any():
                raise NeedReference("hash collision")
            fd._append(z, rows, h, ids)
        k = ref.k
        fd._layers = []
        for d in range(k + 1):
            ids = np.array(ref.layers[d], dtype=np.int64)
            fresh = ids[fd._first[ids] < 0]
            fd._first[fresh] = d
            fd._layers.append(_Layer(ids, fd._totals(ids)))
        for d in range(k):
            lay = fd._layers[d]
            tab, adds = fd._expand(lay)
            if adds:
                raise NeedReference("reference DAG without every child")
            fd._commit_tables(lay, tab)
            fd._set_jpos(lay, fd._layers[d + 1].ids)
        while len(fd._dpow) <= k:
            fd._dpow.append(fd._dpow[-1] * fd.D)
        fd._vals = fd._evaluate_all(k)
        fd.k = k
        fd._resolve_roots()
        return fd

    def _set_jpos(self, lay: _Layer, nxt_ids: np.ndarray) -> None:
        pmap = np.full(len(self._cls) + 1, len(nxt_ids), dtype=np.int32)
        pmap[nxt_ids] = np.arange(len(nxt_ids), dtype=np.int32)
        lay.Jpos = np.take(pmap, lay.J)  # target children and missing slots: the spare position

    def _evaluate_all(self, kk: int, deadline: float | None = None) -> list:
        from .iteration import LimitReached

        vals: list = [None] * (kk + 1)
        vals[kk] = self._leaf_vals(self._layers[kk])
        for d in range(kk - 1, -1, -1):
            vals[d] = self._evaluate(d, kk - d, vals[d + 1])
            if deadline is not None and time.monotonic() > deadline:
                raise LimitReached("time limit")
        return vals

    def _resolve_roots(self) -> None:
        roots = [i for _, i in self.roots if not self._tgt[i]]
        self._resolve(np.searchsorted(self._layers[0].ids, np.array(roots, dtype=np.int64)))

    # -- reference interface ---------------------------------------------------------
    @property
    def n_beliefs(self) -> int:
        return sum(len(lay.ids) for lay in self._layers[:self.k + 1])

    @property
    def layers(self) -> list[list[int]]:
        out = []
        for d in range(self.k + 1):
            got = self._layer_lists.get(d)
            if got is None:
                got = self._layer_lists[d] = self._layers[d].ids.tolist()
            out.append(got)
        return out

    @property
    def vals(self) -> list:
        got = self._vals_views
        if got is None or got[0] != self.k or got[1] is not self._vals:
            got = self._vals_views = (self.k, self._vals,
                                      [_ValsView(self, self.k - r) for r in range(self.k + 1)])
        return got[2]

    def _layer_map(self, d: int) -> dict:
        """{node: (R, A, E, a*)} of layer d at the current horizon (bulk, for readers of
        every node such as the certificate writer)."""
        v = self._vals[d]
        if not v.have[:-1].all():
            self._complete()
        m = len(self._layers[d].ids)
        cols = [v.R[:m].tolist(), v.A[:m].tolist(), v.E[:m].tolist(), v.act.tolist()]
        if v.F is not None:
            cols.append(v.F[:m].tolist())
        return dict(zip(self._layers[d].ids.tolist(), zip(*cols)))

    def _all_keys(self, deadline: float | None = None) -> list:
        """Every node's key (built once per node count, in bulk); past ``deadline`` (checked
        every 4096 keys) ``LimitReached`` and nothing cached."""
        n = len(self._cls)
        if self._keys is not None and len(self._keys) == n:
            return self._keys
        keys: list = [None] * n
        for z, rows in enumerate(self._rows):
            if not len(rows):
                continue
            cs = self._cstates[z].tolist()
            for i, row in zip(self._cgid[z].tolist(), rows.tolist()):
                if not i & 4095 and deadline is not None and time.monotonic() > deadline:
                    from .iteration import LimitReached

                    raise LimitReached("time limit")
                out = []
                for st, w in zip(cs, row):
                    if w:
                        out.append(st)
                        out.append(w)
                keys[i] = tuple(out)
        self._keys = keys
        return keys

    def is_closed(self) -> bool:
        ids = self._layers[self.k].ids
        f = self._first[ids]
        return bool(np.all((f >= 0) & (f < self.k)))

    def _val(self, d: int, pos: int) -> tuple:
        v = self._vals[d]
        if not v.have[pos]:
            self._complete()
        out = (int(v.R[pos]), int(v.A[pos]), int(v.E[pos]), int(v.act[pos]))
        return out if v.F is None else out + (int(v.F[pos]),)

    def _pos(self, d: int, i: int) -> int:
        ids = self._layers[d].ids
        p = int(np.searchsorted(ids, i))
        if p >= len(ids) or ids[p] != i:
            raise KeyError(i)
        return p

    def root_values(self) -> tuple[Fraction, Fraction, Fraction]:
        """Return (T_k, α_k, leaf continuation), as ``BeliefDAG.root_values``."""
        dk = self._dpow[self.k]
        t = alpha = cont = Fraction(0)
        for pz, i in self.roots:
            if self._tgt[i]:
                continue
            r, a, e = self._val(0, self._pos(0, i))[:3]
            w = int(self._layers[0].W[self._pos(0, i)])
            t += pz * Fraction(r, dk * self.L * self.Mc * w)
            alpha += pz * Fraction(a, dk * w)
            cont += pz * Fraction(e, dk * self.M * w)
        return t, alpha, cont

    def root_leaf_lower(self) -> Fraction:
        """As ``BeliefDAG.root_leaf_lower`` (0 unless terminal="mdp")."""
        if self._cvec is None:
            return Fraction(0)
        dk = self._dpow[self.k]
        out = Fraction(0)
        for pz, i in self.roots:
            if not self._tgt[i]:
                p = self._pos(0, i)
                out += pz * Fraction(self._val(0, p)[4],
                                     dk * self.Mc * int(self._layers[0].W[p]))
        return out

    def value(self, d: int, i: int) -> tuple[Fraction, Fraction, int]:
        r = self.k - d
        p = self._pos(d, i)
        rv, av, _, a = self._val(d, p)[:4]
        w = int(self._layers[d].W[p])
        dr = self.D ** r
        return Fraction(rv, dr * self.L * self.Mc * w), Fraction(av, dr * w), a

    def strategy_choices(self) -> list[dict[int, int]]:
        """Per depth d < k, {node: chosen action} over the nodes σ^FO_k reaches."""
        out: list[dict[int, int]] = []
        frontier = np.array([i for _, i in self.roots if not self._tgt[i]], dtype=np.int64)
        for d in range(self.k):
            lay = self._layers[d]
            pos = np.searchsorted(lay.ids, frontier)
            a = self._vals[d].act[pos]
            out.append(dict(zip(frontier.tolist(), a.tolist())))
            Jf = lay.J[:, pos].T
            mask = (lay.slot_live[None, :] & (lay.slot_a[None, :] == a[:, None]) & (Jf >= 0))
            ch = Jf[mask]
            _, _, first = _group(ch)
            frontier = ch[np.sort(first)]
        return out

    def _edges_of(self, i: int):
        got = self._edge_cache.get(i)
        if got is not None:
            return got
        if i >= len(self._first) or self._tgt[i]:
            return None
        f = int(self._first[i])
        if f < 0 or f >= self.k or self._layers[f].J is None:
            return None
        lay = self._layers[f]
        p = self._pos(f, i)
        G, J = lay.G[:, p].tolist(), lay.J[:, p].tolist()
        sl = lay.slot_live.tolist()
        valid, C = lay.valid[p].tolist(), lay.C[p].tolist()
        out = []
        for a in lay.acts:
            if not valid[a]:
                continue
            cs = self._slots_of(lay, a)
            live = tuple((G[s], J[s]) for s in cs if sl[s] and J[s] >= 0)
            tgt = tuple((G[s], J[s]) for s in cs if not sl[s] and J[s] >= 0)
            out.append((a, C[a], live, tgt))
        got = self._edge_cache[i] = tuple(out)
        return got

    @staticmethod
    def _slots_of(lay: _Layer, a: int) -> list:
        got = lay.acols.get(a)
        if got is None:
            got = lay.acols[a] = np.nonzero(lay.slot_a == a)[0].tolist()
        return got

    def to_reference(self, deadline: float | None = None):
        """Return a ``BeliefDAG`` with the same state (for the exact fallback and tests).

        On a large DAG this takes seconds, so it checks ``deadline`` every 4096 nodes and
        raises ``LimitReached("time limit")`` past it (this DAG is left as it was)."""
        from .iteration import BeliefDAG, LimitReached

        def edges():
            out = []
            for i in range(len(self.nodes)):
                if not i & 4095 and deadline is not None and time.monotonic() > deadline:
                    raise LimitReached("time limit")
                out.append(self._edges_of(i))
            return out

        ref = BeliefDAG.__new__(BeliefDAG)
        ref.problem, ref.im, ref.D, ref.L = self.problem, IntModel(self.problem), self.D, self.L
        ref.allow, ref.chain, ref.M, ref._tint = self.allow, self.chain, self.M, self._tint
        ref._acts, ref._tvec = {}, {}
        ref.corners, ref.Mc = self.corners, self.Mc
        ref._cint = None if self.corners is None else {
            s: v.numerator * (self.Mc // v.denominator) for s, v in self.corners.items()}
        ref.nodes = list(self._all_keys(deadline))
        ref.index = {key: i for i, key in enumerate(ref.nodes)}
        ref.is_target = [bool(x) for x in self._tgt]
        ref.edges = edges()
        ref.k = self.k
        ref.roots = self.roots
        ref.layers = [list(x) for x in self.layers]
        ref.vals = []
        for r in range(self.k + 1):
            if deadline is not None and time.monotonic() > deadline:
                raise LimitReached("time limit")
            ref.vals.append({i: self._val(self.k - r, p)
                             for p, i in enumerate(ref.layers[self.k - r])})
        ref._dpow = list(self._dpow)
        return ref


class _NodesView:
    def __init__(self, dag: FastDAG):
        self._dag = dag
        self._hits = 0

    def __len__(self) -> int:
        return len(self._dag._cls)

    def __getitem__(self, i: int) -> Key:
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(i)
        keys = self._dag._keys
        if keys is not None and i < len(keys):
            return keys[i]
        self._hits += 1
        if self._hits > 64:
            return self._dag._all_keys()[i]
        return self._dag._key(i)

    def __iter__(self):
        return iter(self._dag._all_keys())


class _TargetView:
    def __init__(self, dag: FastDAG):
        self._dag = dag

    def __len__(self) -> int:
        return len(self._dag._tgt)

    def __getitem__(self, i: int) -> bool:
        return bool(self._dag._tgt[i])

    def __iter__(self):
        return iter(self._dag._tgt.tolist())


class _EdgesView:
    def __init__(self, dag: FastDAG):
        self._dag = dag

    def __len__(self) -> int:
        return len(self._dag._cls)

    def __getitem__(self, i: int):
        if not 0 <= i < len(self):
            raise IndexError(i)
        return self._dag._edges_of(i)

    def __iter__(self):
        for i in range(len(self)):
            yield self._dag._edges_of(i)


class _IndexView:
    def __init__(self, dag: FastDAG):
        self._dag = dag

    def get(self, key, default=None):
        try:
            j = self._dag._node_of_key(tuple(key))
        except (IndexError, KeyError, TypeError):
            return default
        return default if j is None else j

    def __getitem__(self, key) -> int:
        j = self.get(key)
        if j is None:
            raise KeyError(key)
        return j

    def __contains__(self, key) -> bool:
        return self.get(key) is not None

    def __len__(self) -> int:
        return len(self._dag._cls)


class _ValsView:
    """``vals[r]`` of the reference: {node of layer k − r: (R, A, E, a*)}."""

    def __init__(self, dag: FastDAG, d: int):
        self._dag, self._d = dag, d
        self._map: dict | None = None
        self._hits = 0

    def __getitem__(self, i: int) -> tuple:
        if self._map is not None:
            return self._map[i]
        self._hits += 1
        if self._hits > 64:  # many reads: one bulk conversion
            self._map = self._dag._layer_map(self._d)
            return self._map[i]
        return self._dag._val(self._d, self._dag._pos(self._d, i))

    def __contains__(self, i) -> bool:
        try:
            self._dag._pos(self._d, i)
        except (KeyError, TypeError):
            return False
        return True

    def __len__(self) -> int:
        return len(self._dag._layers[self._d].ids)

    def __iter__(self):
        return iter(self._dag._layers[self._d].ids.tolist())

    def keys(self):
        return list(self)

    def items(self):
        return [(i, self[i]) for i in self]
