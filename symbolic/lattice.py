"""The product-lattice lower bound: interpolating beliefs one hidden variable at a time.

Why: in models whose hidden part is a set of independent boolean variables (RockSample's
rocks: each check observes one rock, sampling sets it to bad), the beliefs met are products
of the variables' marginals. A sawtooth point (``bounds._Lower``) lifts a belief b by
λ·δ with λ = min_s b(s)/b_i(s), which for products is a product of one ratio per variable:
with seven rocks a point helps only beliefs whose seven marginals all nearly match its own,
and RockSample[5,7]'s sawtooth bound grew by about 0.2 per doubling of search (session 6).
The lattice interpolates each variable's marginal between fixed *levels* instead, so a
belief leans on the 2^j lattice beliefs around it (j = the marginals strictly between two
levels; j ≤ 1 for the successors of a lattice belief in RockSample).

The rule (the certificate's ``subsolution.lattice`` block; checked by the obligation
``subsolution-lattice`` of checker/bounds.py). Factor variables V = (r_1..r_k), boolean;
levels 0 = l_0 < … < l_m = 1. A lattice belief (β, ℓ): the states t agreeing with β off V,
with t_r = 0 where l_{ℓ_r} = 0, t_r = 1 where it is 1, free otherwise; b(t) = Π_r (l_{ℓ_r}
if t_r else 1 − l_{ℓ_r}). For a belief b that is such a product with marginals μ_r, μ_r =
w·l_i + (1 − w)·l_{i+1} per variable gives b = Σ_ℓ (Π_r w_r)·b_{β,ℓ} exactly, with supports
inside supp b; so L_lat(b) = Σ_ℓ (Π_r w_r)·val(β, ℓ) (val = the point's value, the corner
bound Lc where none is listed) is, like the sawtooth, a convex combination of point values.
If every point satisfies v ≤ (B_A L)(b_{β,ℓ}), B_A L ≥ L_lat everywhere (B_A L is concave
within a support, A(supp b) ⊆ A(supp b') for supp b' ⊆ supp b): the argument of
``evidence.py`` for sawtooth points, with this convex combination in place of λ·b_i + rest.

Here the points are the lattice beliefs reachable from the initial beliefs through the
decompositions of their successors (each base's whole lattice at once where it is small,
within a budget of points and time), valued by float value iteration from the corner bound
(each iterate is a lower bound), then made exact: rounded down with a relative margin and
checked exactly against their own rows on integers, a failing point lowered to its exact
backup and, past a few rounds, dropped (valued by Lc), all rows re-checked each round, so
what is returned passes the check.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from fractions import Fraction
from math import lcm

import numpy as np

# A float point value v is certified as v·(1 − MARGIN) rounded down (all RockSample costs
# are ≥ 1, so the shrink leaves slack ≥ MARGIN·v − residual at every row).
MARGIN = 1e-9
FULL_BASE = 1 << 16  # a base's whole lattice is listed at its first point if no larger
MAX_POINTS = 800_000  # lattice beliefs expanded at most (RockSample[7,8] with 3 levels: 642 978)
MAX_CELL = 1 << 22  # level vectors of one base at most (its dense table; 3 levels: 13 variables)
FINE_POINTS = 400_000  # the finer levels of :func:`initial_lattice` up to this lattice size
SEC_PER_POINT = 2e-4  # build + iterate + check, one core (RockSample[5,7]: 109 350 points ~20 s)
TICK = 1.0  # seconds between progress messages


@dataclass
class Lattice:
    """Exact lattice points: ``points[(base, ell)] = value``. ``base`` is a valuation with
    the factor variables set to 0; ``ell`` the level index of each factor variable."""

    problem: object
    variables: tuple[int, ...]  # indices into model.variables
    levels: tuple[Fraction, ...]
    points: dict = field(default_factory=dict)
    _index: dict | None = None  # valuation -> state

    def index(self) -> dict:
        if self._index is None:
            self._index = {v: s for s, v in enumerate(self.problem.model.valuations)}
        return self._index

    def representatives(self) -> dict:
        """{base: a state with that base} (the certificate names a base by a state)."""
        got = {}
        for s in range(self.problem.n_states):
            got.setdefault(self.base_of(s), s)
        return got

    def base_of(self, s: int) -> tuple:
        val = list(self.problem.model.valuations[s])
        for r in self.variables:
            val[r] = 0
        return tuple(val)

    def belief(self, base: tuple, ell: tuple) -> dict[int, Fraction] | None:
        """The lattice belief (β, ℓ) as {state: probability}, None if a state is missing."""
        idx = self.index()
        out = {base: Fraction(1)}
        for r, li in zip(self.variables, ell):
            lv = self.levels[li]
            nxt = {}
            for val, p in out.items():
                for bit, q in ((0, 1 - lv), (1, lv)):
                    if q:
                        v2 = list(val)
                        v2[r] = bit
                        nxt[tuple(v2)] = p * q
            out = nxt
        got = {}
        for val, p in out.items():
            s = idx.get(val)
            if s is None:
                return None
            got[s] = p
        return got

    def decompose(self, belief: dict) -> tuple[tuple, list] | None:
        """Return (base, [(weight, ell), ...]) with b = Σ weight·b_{base,ell} exactly, or
        None when b is not a product over the factor variables with one base."""
        return decompose(self, belief)

    def value(self, belief: dict, lc) -> Fraction | None:
        """L_lat(b) (exact), ``lc(b)`` valuing unlisted lattice beliefs; None if n/a."""
        dec = self.decompose(belief)
        if dec is None:
            return None
        base, parts = dec
        tot = Fraction(0)
        for wt, ell in parts:
            v = self.points.get((base, ell))
            if v is None:
                v = lc(self.belief(base, ell))
            tot += wt * v
        return tot


def decompose(lat: Lattice, belief: dict):
    """:func:`_decompose_int` of an exact belief {state: probability} (as integer weights)."""
    den = lcm(*(Fraction(p).denominator for p in belief.values()))
    u = {s: int(Fraction(p) * den) for s, p in belief.items() if p}
    return _decompose_int(lat, u, sum(u.values()), lat.problem.model.valuations,
                          lat.variables, lat.levels, lat.index())


def _brackets(levels, m):
    """[(level index, weight)] with m = Σ weight·levels[index] (1 or 2 entries)."""
    for i, lv in enumerate(levels):
        if m == lv:
            return [(i, 1)]
        if m < lv:
            lo = levels[i - 1]
            w = (lv - m) / (lv - lo)
            return [(i - 1, w), (i, 1 - w)]
    raise ValueError(m)  # pragma: no cover - marginals are in [0, 1]


def _corners(levels, marg) -> list:
    parts = [(1, ())]
    for m in marg:
        br = _brackets(levels, m)
        parts = [(w * w2, ell + (i,)) for w, ell in parts for i, w2 in br]
    return parts


# ---------------------------------------------------------------------------------------
# Finding the factor variables and building the point graph (integers: weights over D).

def factor_variables(problem) -> tuple[int, ...]:
    """Boolean variables that some observation class does not determine (hidden ones)."""
    model = getattr(problem, "model", None)
    variables = getattr(model, "variables", None)
    if not variables or len(variables) < 2:
        return ()
    vals = model.valuations
    first: dict[int, tuple] = {}
    hidden = set()
    for s in range(problem.n_states):
        z = problem.obs[s]
        f = first.get(z)
        if f is None:
            first[z] = vals[s]
            continue
        v = vals[s]
        for i, var in enumerate(variables):
            if var.is_bool and v[i] != f[i]:
                hidden.add(i)
    return tuple(sorted(hidden))


def count_bases(problem, V) -> int:
    """The number of bases (valuations off V) of the non-target states."""
    vals = np.asarray(problem.model.valuations, dtype=np.int64)
    keep = np.ones(len(vals), dtype=bool)
    keep[list(problem.target)] = False
    off = [i for i in range(vals.shape[1]) if i not in set(V)]
    if not keep.any():
        return 0
    if not off:
        return 1
    return len(np.unique(vals[keep][:, off], axis=0))


def initial_lattice(problem, V, nbases: int | None = None) -> list | None:
    """Candidate lattices, finest first: [(levels, initial points), ...] with levels
    {0, 1} ∪ the initial beliefs' marginals (the last candidate) and, first, the same with
    finer levels when that lattice has at most FINE_POINTS points; None when an initial
    belief is not a product over V. ``nbases``: :func:`count_bases` (computed if None)."""
    lat = Lattice(problem, V, (Fraction(0), Fraction(1)))
    marg = set()
    for _, b in problem.initial_beliefs:
        d = dict(b)
        items = list(d.items())
        base = lat.base_of(items[0][0])
        if any(lat.base_of(s) != base for s, _ in items):
            return None
        vals = problem.model.valuations
        for r in V:
            marg.add(sum((p for s, p in items if vals[s][r]), Fraction(0)))
    # and, when the start knows every factor variable, the marginals one step later (an
    # initial step that draws the hidden variables, as in rocksample_*_step.prism; with
    # uncertain starts the next marginals are left to the interpolation: RockSample[5,7]'s
    # 14 one-check marginals would make 17 levels, 17^7 lattice beliefs a cell)
    for _, b in problem.initial_beliefs if marg <= {Fraction(0), Fraction(1)} else ():
        for a in sorted(set.intersection(*(set(problem.succ[s]) for s, _ in b))):
            post: dict[int, dict[int, Fraction]] = {}
            for s, p in b:
                for t, pr in problem.succ[s][a]:
                    if t not in problem.target:
                        post.setdefault(problem.obs[t], {})
                        post[problem.obs[t]][t] = post[problem.obs[t]].get(t, 0) + p * pr
            for u in post.values():
                tot = sum(u.values())
                for r in V:
                    marg.add(sum((x for t, x in u.items() if vals[t][r]), Fraction(0)) / tot)
    levels = tuple(sorted(marg | {Fraction(0), Fraction(1)}))
    # finer levels where the whole lattice stays small: m/10 and 1 − (1 − m)/10 next to
    # each inner level m (RockSample's checks are 93–98 % accurate: one check moves a
    # marginal 1/2 to about 0.95). RockSample[5,5] (float): {0, 1/2, 1} 17.24, with
    # 1/20 and 19/20 18.44; the certified sawtooth alone reaches 17.51 in 600 s.
    inner = [m for m in levels if 0 < m < 1]
    fine = tuple(sorted(set(levels) | {m / 10 for m in inner} | {1 - (1 - m) / 10 for m in inner}))
    nb = count_bases(problem, V) if nbases is None else nbases
    cands = [levels]
    if len(fine) > len(levels) and nb * len(fine) ** len(V) <= FINE_POINTS:
        cands.insert(0, fine)
    out = []
    for lv in cands:
        lat.levels = lv
        roots = []
        for _, b in problem.initial_beliefs:
            dec = lat.decompose(dict(b))
            if dec is None or len(dec[1]) != 1:
                return None
            roots.append((dec[0], dec[1][0][1]))
        out.append((lv, roots))
    return out


def _decompose_int(lat, u: dict, n: int, vals, V, levels, idx_of):
    """:func:`decompose` for integer weights u (total n), by pairs: the base check, the
    marginals n_r, and u(t^1)·(n − n_r) = u(t^0)·n_r for every state t^0 with r = 0 (its
    partner t^1, r flipped, must exist and be in supp u when 0 < n_r < n). Equal ratios
    along every coordinate make u a product; the support count confirms it is the full
    product set."""
    s0 = next(iter(u))
    v0 = vals[s0]
    vset = set(V)
    off = [i for i in range(len(v0)) if i not in vset]
    for t in u:
        vt = vals[t]
        for i in off:
            if vt[i] != v0[i]:
                return None
    nr = [0] * len(V)
    for t, x in u.items():
        vt = vals[t]
        for k, r in enumerate(V):
            if vt[r]:
                nr[k] += x
    for k, r in enumerate(V):
        m = nr[k]
        if m == 0 or m == n:
            continue
        for t, x in u.items():
            vt = vals[t]
            if vt[r]:
                continue
            v2 = list(vt)
            v2[r] = 1
            t1 = idx_of.get(tuple(v2))
            x1 = u.get(t1) if t1 is not None else None
            if x1 is None or x1 * (n - m) != x * m:
                return None
    free = sum(1 for m in nr if 0 < m < n)
    if len(u) != 1 << free:
        return None
    base = list(v0)
    for r in V:
        base[r] = 0
    return tuple(base), _corners(levels, [Fraction(m, n) for m in nr])


class _Build:
    """The point graph, built one base at a time with integer numpy arrays (module doc).

    Per base β (a valuation off V) the pending level vectors ℓ form a batch: weights W
    (rows: points, columns: the states S_β of that base; w(t) = Π_r p_r or q_r − p_r for
    a level p_r/q_r), then per action u = W·Pint (Pint = D·δ, ``bottom.Kit``) split by
    observation, and per child the base check, the marginals n_r, the product check by
    pairs and the brackets of n_r/N among the levels — all exact integer operations
    (int64 under a checked bound; the batch goes to :func:`_decompose_int` otherwise).

    Rows: one per (point, action): ``cost·den`` with den = Q·D·Σw, and terms (child,
    coefficient·den) with coefficient = P(z)·Π_r weight_r; Q (``self.Q``) clears the level
    denominators: for l_i < μ = n/N < l_{i+1}, weight_lo·N·g_i = l_{i+1}·N − n and
    weight_hi·N·g_i = n − l_i·N with g_i = l_{i+1} − l_i. A child that is not a lattice
    combination (or has ≥ 2 marginals between levels) keeps P(z)·Lc(child) as a constant
    (exact, floored onto the row's integer scale).
    """

    def __init__(self, problem, win, lat: Lattice, corners: dict):
        from .bottom import kit_of

        self.problem, self.win, self.lat = problem, win, lat
        self.kit = kit = kit_of(problem)
        self.D = kit.D
        model = problem.model
        self.vals = np.asarray(model.valuations, dtype=np.int64)
        V = self.V = list(lat.variables)
        k = self.k = len(V)
        nv = self.vals.shape[1]
        self.off = [i for i in range(nv) if i not in set(V)]
        levels = lat.levels
        self.m1 = len(levels)
        self.lp = np.array([x.numerator for x in levels], dtype=np.int64)
        self.lq = np.array([x.denominator for x in levels], dtype=np.int64)
        # brackets: a_i = l_{i+1}/g_i, b_i = 1/g_i, c_i = l_i/g_i over one denominator Q
        fr = []
        for i in range(len(levels) - 1):
            g = levels[i + 1] - levels[i]
            fr.append((levels[i + 1] / g, 1 / g, levels[i] / g))
        self.Q = lcm(1, *(x.denominator for t in fr for x in t))
        self.ba = [int(a * self.Q) for a, _, _ in fr]
        self.bb = [int(b * self.Q) for _, b, _ in fr]
        self.bc = [int(c * self.Q) for _, _, c in fr]
        # bases: valuation off V -> id; per base its states and their bit codes
        offv = self.vals[:, self.off] if self.off else np.zeros((len(self.vals), 0), np.int64)
        keys = {}
        bid = np.empty(len(self.vals), dtype=np.int64)
        for s, row in enumerate(map(tuple, offv.tolist())):
            bid[s] = keys.setdefault(row, len(keys))
        self.bid = bid
        self.bkeys = list(keys)
        bits = self.vals[:, V]
        self.code = (bits << np.arange(k, dtype=np.int64)).sum(1)
        order = np.lexsort((self.code, bid))
        self.bstates: list = [None] * len(keys)
        splits = np.flatnonzero(np.diff(bid[order])) + 1
        for grp in np.split(order, splits):
            if len(grp):
                self.bstates[int(bid[grp[0]])] = grp
        self.target = np.zeros(len(self.vals), dtype=bool)
        for s in problem.target:
            self.target[s] = True
        self.obs = np.asarray(problem.obs, dtype=np.int64)
        # corners as integers over 2^CB (dyadic corners; H integer)
        cd = lcm(1, *(v.denominator for v in corners.values()))
        self.cden = cd
        self.cint = np.zeros(len(self.vals), dtype=object)
        for st, v in corners.items():
            self.cint[st] = v.numerator * (cd // v.denominator)
        self.corners = corners
        self.mpow = self.m1 ** np.arange(k, dtype=np.int64)
        self.keys: list = []  # point -> (base id, ℓ tuple)
        self.pending: dict = {}  # base id -> [point, ...] not yet expanded
        self.queue: list = []  # bases with pending points, FIFO
        # output
        self.lc_num: list = []  # point -> Σ_s w(s)·cint(s) (Lc = lc_num / (Σw·cden))
        self.sw: list = []  # point -> Σw (None: not a lattice belief of the model)
        self.nrows = 0
        self.c_pt: list = []  # chunks: row -> point
        self.c_cost: list = []  # chunks: row -> cost·den (exact int)
        self.rows_const: dict = {}  # row -> Σ P(z)·Lc(child) of its non-lattice children
        self.c_trow: list = []  # chunks of terms: row, child point, coefficient·den
        self.c_tchild: list = []
        self.c_tcoef: list = []
        self.tables: dict = {}  # base id -> dense ℓ code -> point (-1: none), small k
        self.expanded = 0

    def bkeys_full(self, b: int) -> tuple:
        """The Lattice key of base id b: a valuation with the factor variables at 0."""
        return self.lat.base_of(int(self.bstates[b][0]))

    def point(self, b: int, ell) -> int:
        return int(self.points_of(int(b), np.asarray(ell, dtype=np.int64)[None, :])[0])

    def points_of(self, b: int, E: np.ndarray) -> np.ndarray:
        """The point indices of base b's level vectors E (rows), new ones created (and
        queued for expansion) in the order they first appear."""
        n_asked = len(E)
        tab = self.tables.get(b)
        if tab is None:
            tab = self.tables[b] = np.full(self.m1 ** self.k, -1, dtype=np.int64)
            if self.m1 ** self.k <= FULL_BASE:
                # the whole lattice of a base at once: one batch per base instead of one
                # per breadth-first wave (RockSample: every level vector is reached anyway)
                full = (np.arange(self.m1 ** self.k)[:, None] // self.mpow) % self.m1
                E = np.concatenate([E, full])
        codes = E @ self.mpow
        got = tab[codes]
        miss = got < 0
        if miss.any():
            new, first = np.unique(codes[miss], return_index=True)
            new = new[np.argsort(first)]  # first-appearance order (deterministic)
            ids = np.arange(len(self.keys), len(self.keys) + len(new))
            tab[new] = ids
            rows = E[miss][np.sort(first)]
            self.keys.extend((b, tuple(r)) for r in rows.tolist())
            self.lc_num.extend([None] * len(new))
            self.sw.extend([None] * len(new))
            if b not in self.pending:
                self.pending[b] = []
                self.queue.append(b)
            self.pending[b].extend(ids.tolist())
            got = tab[codes]
        return got[:n_asked]

    def run(self, deadline=None, max_points: int = MAX_POINTS, tick=None) -> None:
        qi = 0
        while qi < len(self.queue):
            if tick is not None:
                tick(lambda: f"lattice: {len(self.keys)} points, {self.expanded} expanded")
            if len(self.keys) > max_points or (deadline is not None
                                                and time.monotonic() > deadline):
                return
            b = self.queue[qi]
            qi += 1
            pts = self.pending.pop(b)
            self._batch(b, pts)
            self.expanded += len(pts)  # (points of b found now: b is queued again)

    def _batch(self, b: int, pts: list) -> None:
        import scipy.sparse as sp
        from .lowercert import point_actions

        S = self.bstates[b]
        bits = (self.code[S][:, None] >> np.arange(self.k)) & 1  # |S| × k
        E = np.array([self.keys[j][1] for j in pts], dtype=np.int64)  # n × k
        p, q = self.lp[E], self.lq[E]  # n × k
        # w(t) = Π_r (p_r if bit else q_r − p_r)
        W = np.ones((len(pts), len(S)), dtype=object if self.k > 20 else np.int64)
        for r in range(self.k):
            W = W * np.where(bits[:, r][None, :] == 1, p[:, r][:, None], (q - p)[:, r][:, None])
        need = np.prod(np.where((p > 0) & (p < q), 2, 1), axis=1)
        pos = W > 0
        cnt = pos.sum(1)
        sw = W.sum(1)
        so = self.obs[S]
        st = self.target[S]
        groups: dict = {}
        for row, j in enumerate(pts):
            sup = S[pos[row]]
            if cnt[row] != need[row] or st[pos[row]].any() or len(set(so[pos[row]].tolist())) != 1:
                continue  # not a lattice belief of the model: valued by its (absent) Lc
            self.sw[j] = int(sw[row])
            self.lc_num[j] = sum(int(x) * c for x, c in zip(W[row, pos[row]].tolist(),
                                                          self.cint[sup].tolist()))
            acts = point_actions(self.problem, self.win, frozenset(sup.tolist()))
            groups.setdefault(acts, []).append(row)
        for acts, rows in groups.items():
            rows = np.array(rows)
            Wr = W[rows]
            Ws = sp.csr_matrix(Wr.astype(np.int64))
            for a in acts:
                self._action(b, S, [pts[i] for i in rows], Wr, Ws, a, sp)

    def _action(self, b, S, pts, Wr, Ws, a, sp) -> None:
        kit = self.kit
        P = kit.P[a]
        Qa = kit.Q[a]
        lo = P.indptr[S]
        hi = P.indptr[S + 1]
        rr, cc, vv = [], [], []
        for i, (x, y) in enumerate(zip(lo.tolist(), hi.tolist())):
            rr.extend([i] * (y - x))
            cc.extend(P.indices[x:y].tolist())
            vv.extend(Qa[x:y].tolist())
        cols = np.unique(np.array(cc, dtype=np.int64))
        where = {c: i for i, c in enumerate(cols.tolist())}
        Pm = sp.csr_matrix((np.array(vv, dtype=np.int64), ([*rr], [where[c] for c in cc])),
                           shape=(len(S), len(cols)))
        if int(Wr.sum(1).max()) * self.D < (1 << 62):
            U = (Ws @ Pm).tocsc()  # n × cols, sparse int64 (every entry ≤ Σw·D)
        else:  # pragma: no cover - huge weights or denominators: Python integers
            U = Wr.astype(object) @ Pm.toarray().astype(object)
        if kit.cint[a] is not None and int(Wr.sum(1).max()) * kit.maxc < (1 << 62):
            cost = (Wr @ kit.cint[a][S]) * self.Q  # cost·den, den = Q·D·Σw (D·c = cint)
        else:
            cost = (Wr.astype(object) @ kit.cobj[a][S]) * self.Q
        n0 = self.nrows
        self.nrows += len(pts)
        self.c_pt.append(np.asarray(pts, dtype=np.int64))
        self.c_cost.append(np.asarray(cost))
        live = ~self.target[cols]
        zs = self.obs[cols]
        for z in np.unique(zs[live]).tolist():
            sel = np.flatnonzero(live & (zs == z))
            self._children(n0, pts, U[:, sel] if U.dtype == object else U[:, sel].tocsr(),
                           cols[sel])

    def _children(self, n0, pts, U, cols) -> None:
        """The children u|z (rows of U: sparse int64 CSR, or dense Python integers when
        they would not fit) of the rows ``n0 + i`` (point ``pts[i]``) into rows' terms."""
        dense = U.dtype == object
        if not dense:
            U.sort_indices()
        N = U.sum(1) if dense else np.asarray(U.sum(1)).ravel().astype(np.int64)
        has = N > 0
        if not has.any():
            return
        k = self.k
        cb = self.bid[cols]
        one_base = (cb == cb[0]).all()
        codes = self.code[cols]
        cbits = (codes[:, None] >> np.arange(k)) & 1  # cols × k
        nrows = U.shape[0]
        if dense:
            nr = np.stack([U[:, cbits[:, r] == 1].sum(1) for r in range(k)], axis=1)
        else:
            nr = np.asarray(U @ cbits).astype(np.int64)  # n × k (exact: int64 sparse)
        ok = has.copy()
        if dense or not one_base:
            ok[:] = False  # rare: Python-int path per row below
        else:
            big = int(U.data.max(initial=0)) * int(N.max(initial=0)) >= (1 << 62)
            # product check on the nonzeros: for each free r and each nonzero u(row, t),
            # with (x0, x1) the values at t with r = 0 / 1 (the partner t ^ r, 0 when it
            # is not a column): x1·(N − n_r) = x0·n_r
            where = np.full(1 << k, -1, dtype=np.int64)
            where[codes] = np.arange(len(codes))
            rz = np.repeat(np.arange(nrows), np.diff(U.indptr))
            cz = U.indices.astype(np.int64)
            xz = U.data
            ncol = len(cols)
            keys = rz * ncol + cz  # ascending (rows, then sorted columns)
            NN, NR = N, nr
            if big:  # products past int64 (fine levels): the same test on Python integers
                xz = xz.astype(object)
                NN, NR = N.astype(object), nr.astype(object)
            for r in range(k):
                nrr = NR[:, r]
                free = (nr[:, r] > 0) & (nr[:, r] < N)
                if not free[rz].any():
                    continue
                pc = where[codes[cz] ^ (1 << r)]
                pk = rz * ncol + np.maximum(pc, 0)
                at = np.minimum(np.searchsorted(keys, pk), len(keys) - 1)
                y = np.where((pc >= 0) & (keys[at] == pk), xz[at], 0)
                if big:
                    y = y.astype(object)
                one = cbits[cz, r] == 1
                x0 = np.where(one, y, xz)
                x1 = np.where(one, xz, y)
                good = x1 * (NN - nrr)[rz] == x0 * nrr[rz]
                bad = free[rz] & ~good
                if bad.any():
                    ok[rz[bad]] = False
        # brackets: exact level (eq) or the index i with l_i < μ < l_{i+1}
        lvl = np.full((nrows, k), -1, dtype=np.int64)
        br = np.full((nrows, k), -1, dtype=np.int64)
        for i in range(self.m1):
            d = nr * self.lq[i] - self.lp[i] * N[:, None]  # sign of μ − l_i
            lvl[d == 0] = i
            br[d > 0] = i  # the last level strictly below μ
        off = (lvl < 0)
        nof = off.sum(1)
        base_of = int(cb[0])
        ell = np.where(off, br, lvl)
        rows = np.arange(nrows)
        z0 = has & ok & (nof == 0)
        if z0.any():
            self._terms(n0 + rows[z0], self.points_of(base_of, ell[z0]), self.Q * N[z0])
        z1 = has & ok & (nof == 1)
        if z1.any():
            r = np.argmax(off[z1], axis=1)
            e1 = ell[z1]
            i = e1[np.arange(len(r)), r]
            e2 = e1.copy()
            e2[np.arange(len(r)), r] = i + 1
            n_ = nr[z1][np.arange(len(r)), r]
            N_ = N[z1]
            ba, bb, bc = (np.array(x, dtype=np.int64) for x in (self.ba, self.bb, self.bc))
            ridx = n0 + rows[z1]
            self._terms(ridx, self.points_of(base_of, e1), ba[i] * N_ - bb[i] * n_)
            self._terms(ridx, self.points_of(base_of, e2), bb[i] * n_ - bc[i] * N_)
        for row in np.flatnonzero(has & ~(ok & (nof <= 1))).tolist():
            r_idx = n0 + row
            # the general path: exact Python decomposition, else P(z)·Lc(child) constant
            if dense:
                u = {int(t): int(x) for t, x in zip(cols.tolist(), U[row].tolist()) if x}
            else:
                lo, hi = U.indptr[row], U.indptr[row + 1]
                u = {int(cols[c]): int(x) for c, x in zip(U.indices[lo:hi].tolist(),
                                                          U.data[lo:hi].tolist()) if x}
            n = sum(u.values())
            j = pts[row]
            lat = self.lat
            dec = _decompose_int(lat, u, n, lat.problem.model.valuations, lat.variables,
                                 lat.levels, lat.index())
            den = self.Q * self.D * self.sw[j]
            pz = Fraction(n, self.D * self.sw[j])
            if dec is None:
                lc = sum((Fraction(x, n) * self.corners.get(t, Fraction(0))
                          for t, x in u.items()), Fraction(0))
                self.rows_const[r_idx] = self.rows_const.get(r_idx, 0) + pz * lc
                continue
            cbase, parts = dec
            bb = int(self.bid[next(iter(u))])
            for wt, e in parts:
                co = pz * wt * den  # an integer when wt's denominator divides Q·N, else
                # floored (a smaller coefficient of a value ≥ 0: a stronger check)
                self._terms(np.array([r_idx]), np.array([self.point(bb, e)]),
                            np.array([co.numerator // co.denominator], dtype=object))

    def _terms(self, rows, children, coefs) -> None:
        self.c_trow.append(np.asarray(rows, dtype=np.int64))
        self.c_tchild.append(np.asarray(children, dtype=np.int64))
        self.c_tcoef.append(np.asarray(coefs))

    def drop_chunks(self) -> None:
        """Free the row chunks once :meth:`arrays` has concatenated them."""
        self.c_pt, self.c_cost, self.c_trow, self.c_tchild, self.c_tcoef = [], [], [], [], []

    def arrays(self):
        """(row point, row cost·den, term row, term child, term coefficient·den)."""
        cat = lambda cs, dt: np.concatenate(cs) if cs else np.zeros(0, dtype=dt)  # noqa: E731
        cost = cat(self.c_cost, np.int64)
        coef = cat(self.c_tcoef, np.int64)
        return (cat(self.c_pt, np.int64), cost, cat(self.c_trow, np.int64),
                cat(self.c_tchild, np.int64), coef)


def _solve(bd: _Build, arrays, deadline=None, tol: float = 1e-10, max_iter: int = 100_000,
           tick=None):
    """Float value iteration on the rows, from the corner bound (each iterate is a lower
    bound of optCost at the points, up to rounding). Returns (v, arrays for the check)."""
    import scipy.sparse as sp

    n = len(bd.keys)
    sw = np.array([x if x is not None else 0 for x in bd.sw], dtype=float)
    lcf = np.array([float(Fraction(x, s * bd.cden)) if x is not None and s else 0.0
                    for x, s in zip(bd.lc_num, bd.sw)])
    rp, cost, tr, tc, tco = arrays
    nr = len(rp)
    if nr == 0:
        return lcf, None
    den = bd.Q * bd.D * sw[rp]
    rc = cost.astype(float) / den
    for r, c in bd.rows_const.items():
        rc[r] += float(c)
    tv = tco.astype(float) / den[tr]
    M = sp.csr_matrix((tv, (tr, tc)), shape=(nr, n))
    order = np.argsort(rp, kind="stable")
    if (np.diff(rp) < 0).any():  # rows are appended per point batch: sort by point
        M = M[order]
        rc = rc[order]
        rp = rp[order]
    starts = np.flatnonzero(np.r_[True, rp[1:] != rp[:-1]])
    pts = rp[starts]
    v = lcf.copy()
    d = math.inf
    for it in range(max_iter):
        if tick is not None:
            tick(lambda: f"lattice: value iteration, {len(pts)} points, sweep {it}, "
                         f"root {v[0]:.8g}, change {d:.2g}")
        best = np.minimum.reduceat(rc + M @ v, starts)
        new = v.copy()
        new[pts] = np.maximum(lcf[pts], best)
        d = float(np.max(np.abs(new - v)))
        v = new
        if d < tol * (1 + float(np.max(np.abs(v)))):
            break
        if deadline is not None and time.monotonic() > deadline:
            break
    return v, lcf


SHIFT = 40  # certified values are multiples of 2^-SHIFT
CHUNK = 1 << 21  # terms multiplied at once in the exact check


def _certify(bd: _Build, arrays, v: np.ndarray, lcf, passes: int = 8, tick=None) -> dict:
    """Exact: {point: V} (value V/2^SHIFT) such that every listed point passes all its
    rows, V·den ≤ cost·den·2^S + const·den·2^S + Σ coef·den·V_child, unlisted children
    valued by ⌊Lc·2^S⌋ ≤ Lc. Failing points are lowered to their exact backup (floored),
    and dropped (unlisted) once that is not above Lc or after ``passes`` lowerings."""
    tick = tick or (lambda msg: None)
    n = len(bd.keys)
    sc = 1 << SHIFT
    lcV = [None if x is None or not s else (x * sc) // (s * bd.cden)
           for x, s in zip(bd.lc_num, bd.sw)]
    floorlc = np.array([x if x is not None else 0 for x in lcV], dtype=object)
    expanded = np.zeros(n, dtype=bool)
    rp0, cost0, tr0, tc0, tco0 = arrays
    expanded[rp0] = True
    V = floorlc.copy()
    listed = np.zeros(n, dtype=bool)
    for j in range(n):
        if expanded[j] and lcV[j] is not None and v[j] > lcf[j]:
            x = int(math.floor(float(v[j]) * (1 - MARGIN) * sc))
            if x > lcV[j]:
                V[j] = x
                listed[j] = True
    rp = rp0
    order = np.argsort(rp, kind="stable")
    rp = rp[order]
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    starts = np.flatnonzero(np.r_[True, rp[1:] != rp[:-1]])
    pts = rp[starts]
    den = np.array([bd.Q * bd.D * bd.sw[j] for j in rp.tolist()], dtype=object)
    base = cost0[order].astype(object) * sc
    for o, k in bd.rows_const.items():
        i = int(inv[o])
        x = k * den[i] * sc
        base[i] += x.numerator // x.denominator
    tr = inv[tr0]
    tord = np.argsort(tr, kind="stable")
    tr, tc, tco = tr[tord], tc0[tord], tco0[tord]  # (tco stays int64 where it is)
    del tord
    tries = np.zeros(n, dtype=np.int64)
    lowered = 0
    for it in range(passes + 50):
        tick(lambda: f"lattice: exact check, pass {it}, {lowered} values lowered")
        rhs = base.copy()
        # Σ coef·V_child per row, in chunks of terms: the Python-integer products of all
        # terms at once took ~1.5 GB on RockSample[7,8] (~17 M terms); a row cut by a chunk
        # boundary gets its two partial sums added one after the other
        for a in range(0, len(tr), CHUNK):
            trc = tr[a:a + CHUNK]
            prod = tco[a:a + CHUNK].astype(object) * V[tc[a:a + CHUNK]]
            seg = np.flatnonzero(np.r_[True, trc[1:] != trc[:-1]])
            rhs[trc[seg]] += np.add.reduceat(prod, seg)
            del prod
        # per point: min over rows of rhs // den (the largest V passing every row)
        cap = np.array([x // d for x, d in zip(rhs.tolist(), den.tolist())], dtype=object)
        best = np.minimum.reduceat(cap, starts)
        bad = listed[pts] & (V[pts] > best)
        if not bad.any():
            break
        lowered += int(bad.sum())
        for j, bj in zip(pts[bad].tolist(), best[bad].tolist()):
            tries[j] += 1
            if tries[j] > passes or bj <= floorlc[j]:
                listed[j] = False
                V[j] = floorlc[j]
            else:
                V[j] = bj
    else:  # pragma: no cover - did not settle: list nothing
        return {}
    return {j: int(V[j]) for j in np.flatnonzero(listed).tolist()}


class _Ticker:
    """``progress(msg)`` at most once per TICK seconds (``msg`` a callable: built only then)."""

    def __init__(self, progress):
        self.progress = progress
        self.next = time.monotonic() + TICK

    def __call__(self, msg) -> None:
        if self.progress is not None and time.monotonic() >= self.next:
            self.progress(msg())
            self.next = time.monotonic() + TICK


def lattice_bound(problem, win, corners: dict, deadline=None, max_points: int = MAX_POINTS,
                  progress=None):
    """Return (Lattice with exact points, stats), or (None, reason) when it does not apply.
    ``progress(msg)``: a one-line message about the stage, at most once a second.

    The finest candidate lattice (:func:`initial_lattice`) that passes the size guards and
    whose predicted time fits before ``deadline`` is built; when none does, none is
    (RockSample[5,5] at 50 s: its 5-level lattice, 156 250 points, is predicted too slow
    for the share, the 3-level one, 12 150 points, is not)."""
    t0 = time.monotonic()
    V = factor_variables(problem)
    if not V:
        return None, "no hidden boolean variables"
    nb = count_bases(problem, V)
    cands = initial_lattice(problem, V, nb)
    if cands is None:
        return None, "an initial belief is not a product over the hidden variables"
    why = ""
    for levels, roots in cands:
        size = nb * len(levels) ** len(V)
        if len(levels) ** len(V) > MAX_CELL or size > MAX_POINTS:
            # (the per-base tables are dense over the level vectors and the bit codes)
            why = f"the lattice ({size} points, {len(V)} variables) is too large"
        elif deadline is not None and size * SEC_PER_POINT > deadline - time.monotonic():
            # it would not finish: a partial lattice values its frontier by 0 and rarely
            # beats the corner bound, and the time is the search's (RockSample[7,8] at 50 s)
            why = f"the lattice ({size} points) would not fit the time"
        else:
            break
    else:
        return None, why
    tick = _Ticker(progress)
    lat = Lattice(problem, V, levels)
    bd = _Build(problem, win, lat, corners)
    for (_, b0), (_, ell) in zip(problem.initial_beliefs, roots):
        bd.point(int(bd.bid[b0[0][0]]), ell)
    bd.run(deadline, max_points, tick)
    t1 = time.monotonic()
    arrays = bd.arrays()  # (once: the concatenation is large, RockSample[7,8] ~17 M terms)
    bd.drop_chunks()
    v, lcf = _solve(bd, arrays, deadline, tick=tick)
    t2 = time.monotonic()
    if lcf is None:
        return None, "no rows"
    exact = _certify(bd, arrays, v, lcf, tick=tick)
    t3 = time.monotonic()
    sc = 1 << SHIFT
    lat.points = {(bd.bkeys_full(b), ell): Fraction(x, sc)
                  for j, x in exact.items() for b, ell in (bd.keys[j],)}
    stats = {"variables": len(V), "levels": [str(x) for x in levels], "points": len(bd.keys),
             "expanded": bd.expanded, "listed": len(lat.points), "float_root": float(v[0]),
             "seconds": [round(t1 - t0, 2), round(t2 - t1, 2), round(t3 - t2, 2)]}
    return lat, stats
