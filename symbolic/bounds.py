"""Tight certified two-sided bounds beyond the paper (``solve --method bounds``, DESIGN §6).

Three stages, the first two in floats (numpy), the last one exact:

1. **Start.** Corners: the optimal costs of the fully observable MDP on the states of
   winning supports (value iteration from 0, so every iterate is a sub-solution); states
   outside every winning support get one large corner H (their beliefs only occur after
   non-allowed actions, so H only makes such actions unattractive). Continuation: the
   bottom nodes of the controller, built with array operations (``bottom.py``): the
   *class controller* (nodes per observation class, product chain on states; used when
   every non-target state is winning) and the *support controller* (nodes per winning
   support reachable under Allow, next = the support update; one action per support,
   ranked by the corner values or by the uniform σ_allow's values, cycling through
   Allow(U) where no single action keeps the pair chain proper; then greedy improvement
   rounds). When the class controller exists, the *belief-anchor controller*
   (``bottom.anchor_controller``: nodes = anchor beliefs per class met in simulated plays
   from the roots, most-likely-state actions, nearest-anchor transitions, improvement
   rounds; falls back to the class nodes; options ``ANCHOR_OPTS``) is added when it is
   better at the roots. Each stage has its own share of the time limit.
2. **Point-based search** (HSVI / Goal-HSVI, reversed for costs). The lower bound is
   max(L_saw, L_FIB): the sawtooth L_saw over belief points with the corners, and the fast
   informed bound L_FIB(b) = min_a b·α_a (``FIB``; α by value iteration from 0 over the
   winning states, ``_float_fib``, rounded down and repaired exactly by
   ``lowercert.exact_fib`` before the search; exactly :meth:`evidence.SubSolution.value`);
   the upper bound is min_n b·α_n over the nodes of a finite-state controller. A point
   backup at b adds the point (b, min_a Q_L(b, a)) and a
   node (a*, next[z] = the best existing node for b^{a*,z}) with
   α(s) = c(s, a*) + Σ_t δ(s, a*, t)·α_{next[O(t)]}(t). Trials from b0: action by the lower
   bound (optimistic), observation by the largest weighted gap P(z)·(U − L), down to the
   belief whose path-weighted gap w·(U − L) (w = probability of the chosen observations)
   is below the threshold; a trial that changes nothing lowers the threshold for the
   next one (and makes the next one sample its observations). Until the gap at b0 meets ε
   or the time runs out. Between HSVI trials, measured in CPU time (``_Search.run``):
   *upper trials* (the controller's own best backup as action, ε-exploration among the
   actions whose lower Q is below U; observations sampled by P(z)·(U − L)) and *upper
   sweeps* (batched re-backups of every belief a node was added at; a node is added only
   where it lowers U) get up to half of HSVI's time, scaled by their recent gain per CPU
   second against the lower side's; *lower trials* (RTDP-Bel: Q_L-greedy action, sampled
   observation) get four times HSVI's time, a quarter of it for lower sweeps (every point
   backed up again, resuming where the last sweep stopped). Points are stored at pruned
   beliefs (``_prune``), raised in place, and a query only evaluates the points whose
   support lies inside the belief's (the others have λ = 0).
3. **Exact certification.** Upper: the controller's product chain on the reachable
   (node, state) pairs; the float values rounded up to dyadic rationals must satisfy
   x(n, s) ≥ c(s, a_n) + Σ_t δ(s, a_n, t)·x(next_n[O(t)], t) exactly (vectorised over
   integers scaled by the common denominator, ``bottom.certify_fsc``; else a few exact
   upward sweeps, else — small chains only — the exact linear solve), plus the graph
   check (every reachable pair reaches T); between checks, the chain's rows of the nodes
   whose action and next did not change are re-used (``bottom.PairCache``).
   Lower (``lowercert.py``): corners and point
   values rounded down to the 2^-30 grid, beliefs to integer weights with 31 significant
   bits per entry (support kept), then v ≤ min_{a ∈ Allow} [c(b, a) + Σ_z P(z|b,a)·L_j(b^{a,z})]
   checked in integers, where L_j is the corners plus the sawtooth term of one
   float-chosen *witness* point j, or max(Lc, L_FIB) (witness FIB) where that is larger
   (both ≤ max(L_saw, L_FIB), so passing implies the full check);
   failing points are dropped until a fixpoint (dropping lowers those terms). The
   witnesses go into the certificate, so the checker does one interpolation per successor.
   The first choice of witness is the point the search used for that successor when it
   computed v; a point that passed the last check and has not been raised (nor any of
   its witnesses lowered) passes again without work (``lowercert``'s memo).

Schedule under a time limit (stages 2 and 3 alternate: search chunk, exact checks). The
checks are all-or-nothing and the lower one costs time per point added or raised since
the last check, so every check's time is measured; the first search chunk is short (a
fifth of what is left, or less when a guess of 20 ms a point says its check would pass
the deadline), later chunks stop when the predicted cost of certifying their changes (the
last check's seconds per change, ×2) would pass the deadline. After the last lower check
the remaining time goes to the upper side alone (``upper_only``: no lower trials, upper
work twice HSVI's time), until the predicted check of the grown controller would pass the
deadline; that check is made alone. Every check
gets the deadline itself, so the solve returns within about a second of the limit.

When the reachable belief MDP under Allow is finite (cheese maze, F(n)), the paper's exact
closure (``iteration.solve_closed``) gives the optimal values; they become the candidate
sub-solution and the stationary policy the controller: lower = upper exactly once both
pass the checks. When it is not finite, the values of that short Algorithm 1 run (the
optimal k-step costs B^j(0) at every expanded belief) become sub-solution points with
their successors as witnesses (``_from_dag``, checked exactly), so the lower bound is
never below T_k and the run stops at once where Algorithm 1 is exact (α_k = 0); the
upper bound takes the exact value of σ*_k when it is better (its evidence: the DAG and
the σ_allow chain).

Soundness of the evidence: ``evidence.py`` (FSC and SubSolution docstrings).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from .evidence import FSC, SubSolution

SCALE_BITS = 30  # dyadic grid of rounded values and beliefs
ANCHOR = True  # build the belief-anchor bottom controller (stage 1); False: A/B runs
# its options: most-likely-state actions, anchors from simulated plays (noisy Hallway2 at
# 20 s: QMDP actions on breadth-first anchors 282, these 37; QMDP actions loop there)
# keep_gain: rounds go on past the soft deadline while each gains ≥ 1 % at the roots (noisy
# Hallway2 at 120 s: 5 % stopped at 36.7 after 23 s, the rounds settle at ~31.5; the upper
# search from 36.7 got to 35.3 in the remaining 95 s)
ANCHOR_OPTS = {"action": "mls", "explore": "sim", "delta": 0.3, "rounds": 40, "keep_gain": 0.01}
# Where the noisy Hallway2 controller loses (session 9, 120 s run, 2144 nodes, certified
# 31.57): simulated it costs 31.40 ± 1.0; the one-step lookahead on its own values (V(b) = min
# over the nodes of α·b) 27.23 ± 1.4. Along its plays the node it is in is worse than the
# best node of the class at the actual belief by 0.04 (steps 0–5), 0.25 (5–10), 0.69 (10–20),
# 1.25 (20–40), 1.66 (40–80) on average (median 0.006, > 1 at 15 % of the steps), the
# lookahead gains only 0.05–0.4 over that best node: the loss is belief tracking deep in
# the plays (the 60 000-pair anchors come from 55 simulated plays), not the actions. Tried,
# not kept: anchors from 300 lookahead plays instead (pass 2: 32.44 against 31.40, same
# budget); those added to the first anchors (90 000 pairs: 3 rounds in 68 s, 38.3); new
# nodes at the mean belief entering each simulated edge (parent, z') with the one-step
# backup, edge re-pointed: root worse (the first-order gain is lost to changed occupancy),
# and kept only where better at every pair of the parent: 31.83 → 31.74 in 150 s (4
# rounds), no faster than the search.
# seconds of the anchor stage's hard share from which it gets 120 000 pairs instead of 60 000.
# Was off: at 300 s on the loaded machine (hard share 119 s) the 120 000 rounds were cut at
# 31.95 (60 000: 31.60, converged), [17.53, 31.62] against [18.18, 31.36]; at 600 s (jobs 1,
# session 8, ANCHOR_LONG = 200) [18.98, 30.75] against [19.18, 30.99]: the anchor stage
# took 118 s instead of 50 s (settled at 31.19, not 29.63), the same gap (62 %).
# On since session 9's cheaper rounds (``bottom._backup_next``: 7.3 → 3.5 s a round at
# 120 000 pairs, 35 rounds to converge in 118 CPU s): noisy Hallway2 at 300 s (jobs 1, off,
# on, on, off back to back) on [18.97, 30.02], [18.72, 30.01] against off [18.95, 31.06],
# [19.02, 31.05] (gap 58–60 % against 63–64 %); noisy Hallway at 120 s (share below 100 s:
# 60 000 pairs) [14.22, 15.68] as before the change. Not measured at 600 s with it on.
# Session 10 (bottom.SCREEN, the trial chains' rows re-used, reachability on P's CSR): the
# same controller bit for bit, 35 rounds at 120 000 pairs in 79.5 and 74.2 CPU s against
# 109.2 and 107.3 (old/new/new/old, ~5 s of it the first solve): ~2.05 s a round, was
# ~2.95. The 300 s rows were too load-bound to show it (the job got 45–95 % of a core).
ANCHOR_LONG = 100
_BIG = 1e300
FIB_HINT = None  # ``_Lower.hint`` value "L_FIB won at this successor" (rows are ≥ 0; parallel.py
# sends peer rows as negative numbers, and SubSolution.FIB is -1, so neither can be the marker)
IMPROVE_SHARE = 0.5  # policy iteration after a search chunk: this share of its time


@dataclass
class BoundsStep:
    """One progress report: certified-or-float bounds after ``k`` trials."""

    k: int
    lower: float
    upper: float
    seconds: float
    points: int = 0
    nodes: int = 0
    certified: bool = False  # the bounds are exact certified values (else search floats)
    stage: str = ""  # a stage's own progress message (e.g. the lattice's); bounds unchanged

    @property
    def gap(self) -> float:
        return self.upper - self.lower

    # Aliases so that code written for ``iteration.Step`` keeps working.
    @property
    def T(self) -> float:
        return self.lower

    @property
    def upper_exact(self) -> float:
        return self.upper

    @property
    def beliefs(self) -> int:
        return self.points

    def as_dict(self) -> dict:
        return {"k": self.k, "lower_float": self.lower, "upper_float": self.upper,
                "gap_float": self.gap, "points": self.points, "nodes": self.nodes,
                "certified": self.certified, "seconds": round(self.seconds, 6)}


@dataclass
class BoundsResult:
    """Outcome of :func:`bounds`: exact certified ``lower``/``upper`` with their evidence."""

    lower: Fraction
    upper: Fraction | float
    fsc: FSC | None
    subsolution: SubSolution
    history: list
    certified: bool
    criterion: str | None
    reason: str
    trials: int = 0
    stats: dict = field(default_factory=dict)


class _Stop(Exception):
    pass


# ---------------------------------------------------------------------------------------
# The float model: states grouped by refined observation (beliefs live in one class).

class _Model:
    def __init__(self, problem, win):
        import scipy.sparse as sp

        self.problem = problem
        self.win = win
        n = problem.n_states
        self.n = n
        obs = problem.obs
        self.obs = obs
        self.target = problem.target
        classes: dict[int, list[int]] = {}
        for s in range(n):
            classes.setdefault(obs[s], []).append(s)
        self.cls = {z: np.array(v, dtype=np.int64) for z, v in classes.items()}
        self.pos = np.zeros(n, dtype=np.int64)
        for z, v in classes.items():
            for i, s in enumerate(v):
                self.pos[s] = i
        self.tobs = {z for z, v in classes.items() if v[0] in problem.target}
        self.enabled = {z: problem.enabled(v[0]) for z, v in classes.items()}
        self._blocks: dict = {}
        self._sp = sp
        self._upd: dict = {}
        self._supports: dict = {}  # interned supports (:meth:`support`)
        self._plans: dict = {}  # (support, action) -> successor supports (:meth:`plan`)
        self._acts: dict = {}  # support -> the actions of _Search.acts
        self.plan_bytes = 0
        self._cached: list = []  # beliefs with a successor cache, oldest first
        self.cache_bytes = 0  # their estimated size
        self.evictions = 0

    def blocks(self, z: int, a: int):
        """Return (cost vector, {z': (M, M^T, Mbool)}) for class z under a (non-target z')."""
        key = (z, a)
        got = self._blocks.get(key)
        if got is not None:
            return got
        sp = self._sp
        p = self.problem
        states = self.cls[z]
        cost = np.array([float(p.cost[s].get(a, 0)) for s in states])
        rows: dict[int, tuple[list, list, list]] = {}
        for i, s in enumerate(states):
            for t, q in p.succ[s].get(a, ()):
                z2 = self.obs[t]
                if z2 in self.tobs:
                    continue
                r = rows.setdefault(z2, ([], [], []))
                r[0].append(i)
                r[1].append(int(self.pos[t]))
                r[2].append(float(q))
        out = {}
        for z2, (ri, ci, pv) in rows.items():
            m = sp.csr_matrix((pv, (ri, ci)), shape=(len(states), len(self.cls[z2])))
            mb = sp.csr_matrix((np.ones(len(pv)), (ri, ci)), shape=m.shape)
            out[z2] = (m, m.T.tocsr(), mb)
        got = self._blocks[key] = (cost, out)
        return got

    def stacked(self, z: int, a: int):
        """Return (z's, offsets, M^T stacked, reach^T stacked) of :meth:`blocks` (z, a): one
        sparse product gives every successor class's unnormalised belief (and support)."""
        key = (z, a)
        got = self._stk.get(key) if hasattr(self, "_stk") else None
        if got is not None:
            return got
        sp = self._sp
        _, blocks = self.blocks(z, a)
        zs = list(blocks)
        offs = [0]
        for z2 in zs:
            offs.append(offs[-1] + len(self.cls[z2]))
        if zs:
            mt = sp.vstack([blocks[z2][1] for z2 in zs]).tocsr()
            rb = sp.vstack([blocks[z2][2].T for z2 in zs]).tocsr()
        else:
            mt = rb = sp.csr_matrix((0, len(self.cls[z])))
        got = (zs, offs, mt, rb)
        self.__dict__.setdefault("_stk", {})[key] = got
        return got

    def update(self, u: frozenset, a: int) -> dict:
        """Return {z: Update(U, z, a)} (exact supports)."""
        key = (u, a)
        got = self._upd.get(key)
        if got is None:
            from .bottom import kit_of

            ss = kit_of(self).succsets[a]
            post: dict[int, list] = {}
            obs = self.obs
            for t in frozenset().union(*[ss[s] for s in u]):
                post.setdefault(obs[t], []).append(t)
            got = self._upd[key] = {z: frozenset(v) for z, v in post.items()}
        return got

    # The successor caches (``_Belief.succ``) hold every belief met, with a dense vector
    # over its class: a 10-minute RockSample[7,8] search grew by 45 MB/s and was killed at
    # 14 GB. Past this many bytes the oldest half of the caches is dropped (a belief's
    # successors are recomputed when asked for again; caches are pure functions of b).
    SUCC_CACHE_BYTES = 1_000_000_000

    def note_cached(self, b, kids) -> None:
        """Record that b's successor cache starts now (its first action's ``kids``), and
        evict the oldest half of the caches once their estimated size passes the budget."""
        q = self._cached
        size = 200 + sum(k.x.nbytes + k.idx.nbytes + 300 for _, k in kids)
        q.append(b)
        self.cache_bytes += size * max(1, len(self.enabled[b.z]))
        if self.cache_bytes > self.SUCC_CACHE_BYTES:
            half = len(q) // 2
            for old in q[:half]:
                old.succ = {}
            del q[:half]
            self.cache_bytes //= 2
            self._supports = {}  # the intern table too (noisy Hallway: 85 000 supports at 80 s)
            self._plans = {}
            self._acts = {}
            self.plan_bytes = 0
            self.evictions += 1

    def plan(self, z: int, u: frozenset, idx: np.ndarray, a: int):
        """Return (M^T stacked, [(z', positions in M^T·x, |class z'|, support, local
        index array), ...]) for the successors of a belief of class z on support u
        (local positions ``idx``) under a: the successor supports depend on (u, a) only,
        so :func:`_succ` does one sparse product per belief. Cached, within a budget
        (cleared with the support intern table)."""
        key = (u, a)
        got = self._plans.get(key)
        if got is not None:
            return got
        zs, offs, mt, rb = self.stacked(z, a)
        plan = []
        if zs:
            ind = np.zeros(len(self.cls[z]))
            ind[idx] = 1.0
            reach = rb @ ind  # > 0 exactly on the successor supports (no underflow)
            for k, z2 in enumerate(zs):
                lo, hi = offs[k], offs[k + 1]
                sub = np.flatnonzero(reach[lo:hi] > 0)
                if len(sub):
                    u2, sub = self.support(z2, sub)
                    plan.append((z2, lo + sub, hi - lo, u2, sub))
        self.plan_bytes += 300 + sum(200 + 8 * len(p[1]) for p in plan)
        if self.plan_bytes > self.SUCC_CACHE_BYTES // 8:
            self._plans = {}
            self._acts = {}
            self.plan_bytes = 0
        got = self._plans[key] = (mt, plan)
        return got

    def support(self, z: int, idx: np.ndarray) -> tuple[frozenset, np.ndarray]:
        """Return the interned (support, local index array) of class z's entries ``idx``.

        Beliefs share few supports, and a frozenset of 256 states takes about 10 KB (more
        than the belief's vector): one copy of each, shared by every belief on it (the
        index arrays are never written to)."""
        key = (z, idx.tobytes())
        got = self._supports.get(key)
        if got is None:
            got = self._supports[key] = (frozenset(self.cls[z][idx].tolist()), idx)
        return got

    def local(self, z: int, u: frozenset) -> np.ndarray:
        return np.array(sorted(int(self.pos[s]) for s in u), dtype=np.int64)


class _Belief:
    __slots__ = ("z", "u", "x", "idx", "succ", "lo", "pr")

    def __init__(self, z, u, x, idx):
        self.z, self.u, self.x, self.idx = z, u, x, idx
        self.succ = {}
        self.lo = None  # _Lower's cache
        self.pr = None  # _prune's cache


PRUNE_MASS = 1e-4


def _prune(m: "_Model", b: _Belief, mass: float | None = None) -> _Belief:
    """Return b without its smallest entries of total mass ≤ ``mass``, renormalised (b
    itself when nothing goes; cached). Lower points are stored at pruned beliefs.

    Why: the sawtooth weight λ_j(b) = min_{s ∈ supp b_j} b(s)/b_j(s) is ruled by the
    smallest entries of b_j; in noisy models entries decay geometrically along a play
    (1e-300 after a few hundred steps, below float range), so a point at the full belief
    lifts almost no other belief, and its float value need not pass the exact check.
    Pruned, every kept entry is > mass/|supp b|, and a belief b the point came from
    still gets λ ≥ 1 − mass. Any belief may be a point (its check uses its own exact
    successors and the actions of ``lowercert.point_actions`` on its support), so this
    costs no soundness.
    """
    got = b.pr
    if got is not None:
        return got
    if mass is None:
        mass = PRUNE_MASS
    xs = b.x[b.idx]
    order = np.argsort(xs, kind="stable")
    k = int(np.searchsorted(np.cumsum(xs[order]), mass, side="right"))
    if k == 0 or k >= len(xs):
        b.pr = b
        return b
    keep = np.sort(b.idx[order[k:]])
    x = np.zeros(len(b.x))
    x[keep] = b.x[keep] / b.x[keep].sum()
    u, keep = m.support(b.z, keep)
    nb = _Belief(b.z, u, x, keep)
    nb.pr = nb
    b.pr = nb
    return nb


def _bkey(b: _Belief):
    return (b.u, tuple(np.round(b.x[b.idx], 9)))


def _succ(m: _Model, b: _Belief, a: int):
    """Return (expected cost, [(P(z), child belief), ...]) for non-target z (cached)."""
    got = b.succ.get(a)
    if got is not None:
        return got
    cost, _ = m.blocks(b.z, a)
    c = float(cost @ b.x)
    kids = []
    mt, plan = m.plan(b.z, b.u, b.idx, a)
    if plan:
        y = mt @ b.x
        for z2, pos, n2, u2, idx in plan:
            vals = np.maximum(y[pos], 1e-300)
            pz = float(vals.sum())
            x = np.zeros(n2)
            x[idx] = vals / pz
            kids.append((pz, _Belief(z2, u2, x, idx)))
    if not b.succ:
        m.note_cached(b, kids)
    got = b.succ[a] = (c, kids)
    return got


# ---------------------------------------------------------------------------------------
# Growable row stores (one per observation class).

class _Rows:
    def __init__(self, d: int):
        self.d = d
        self.n = 0
        self.cap = 16
        self.a = np.zeros((self.cap, d))

    def add(self, row) -> int:
        if self.n == self.cap:
            self.cap *= 2
            b = np.zeros((self.cap, self.d))
            b[: self.n] = self.a[: self.n]
            self.a = b
        self.a[self.n] = row
        self.n += 1
        return self.n - 1

    @property
    def view(self):
        return self.a[: self.n]


FILTER_MIN = 1024  # below this many (belief, row) pairs a query skips the bound pruning
SMALL_PAIRS = 192  # up to this many (belief, row) pairs: the plain kernel over all states
TOP_K = 2  # entries per row in its cheap upper bound on λ (_PointRows.lifts)


class _Scratch:
    """Preallocated temporaries of :meth:`_PointRows.lifts` (one per :class:`_Lower`)."""

    SIZE = 1 << 14  # elements of the (states x beliefs x rows) chunk: 128 KB

    __slots__ = ("a", "g")

    def __init__(self, dmax: int):
        self.a = np.empty(max(self.SIZE, dmax))
        self.g = np.empty(max(self.SIZE, dmax))


class _PointRows:
    """The rows of one observation class's points: row r is point r (raised in place).

    Stored by column: ``invt[s, r]`` = 1/x_r(s) on the support of point r and +inf off
    it, so the sawtooth weight of a belief b is λ_r(b) = fmin_s b(s)·invt[s, r] (NaN
    where b(s) = 0 = x_r(s) is ignored by fmin; b(s) = 0 < x_r(s) gives 0): the same
    products as min over supp x_r of b(s)/x_r(s), in two passes over a (states x beliefs
    x rows) temporary, reduced over its first axis (contiguous slabs). ``top`` /
    ``topv`` are each row's TOP_K largest entries (positions, 1/x there): their products
    are a subset of λ's, so they bound λ from above exactly in floats, and a large query
    evaluates in full only the rows whose bound can beat the best lift found
    (:meth:`lifts`).

    ``log`` lists the rows in the order they were added or raised: a belief that has seen
    the first k entries only needs the rows of ``log[k:]``.
    """

    __slots__ = ("d", "w", "n", "cap", "invt", "top", "topv", "mask", "delta", "log", "nlog")

    def __init__(self, d: int):
        self.d = d
        self.w = (d + 63) // 64
        self.mask = np.zeros((0, self.w), dtype=np.uint64)
        self.n = 0
        self.cap = 0
        self.invt = np.zeros((d, 0))
        self.top = np.zeros((TOP_K, 0), dtype=np.int64)
        self.topv = np.zeros((TOP_K, 0))
        self.delta = np.zeros(0)
        self.log = np.zeros(16, dtype=np.int64)
        self.nlog = 0

    def _grow(self) -> None:
        cap = max(16, 2 * self.cap)
        for name in ("invt", "top", "topv"):
            old = getattr(self, name)
            new = np.zeros(old.shape[:1] + (cap,), dtype=old.dtype)
            new[:, : self.n] = old[:, : self.n]
            setattr(self, name, new)
        delta = np.zeros(cap)
        delta[: self.n] = self.delta[: self.n]
        self.delta = delta
        mask = np.zeros((cap, self.w), dtype=np.uint64)
        mask[: self.n] = self.mask[: self.n]
        self.mask = mask
        self.cap = cap

    def _logged(self, r: int) -> None:
        if self.nlog == len(self.log):
            self.log = np.concatenate([self.log, np.zeros(len(self.log), dtype=np.int64)])
        self.log[self.nlog] = r
        self.nlog += 1

    def add(self, x: np.ndarray, idx: np.ndarray, delta: float) -> int:
        if self.n == self.cap:
            self._grow()
        r = self.n
        self.n += 1
        pos = x > 0
        col = np.where(pos, 1.0 / np.where(pos, x, 1.0), np.inf)
        self.invt[:, r] = col
        s = np.flatnonzero(pos)
        s = s[np.argsort(-x[s], kind="stable")[:TOP_K]]
        if len(s) < TOP_K:
            s = np.concatenate([s, np.full(TOP_K - len(s), s[0])])
        self.top[:, r] = s
        self.topv[:, r] = col[s]
        self.mask[r] = support_bits(idx, self.w)
        self.delta[r] = delta
        self._logged(r)
        return r

    def raise_(self, r: int, delta: float) -> None:
        self.delta[r] = delta
        self._logged(r)

    def since(self, k: int):
        """The rows a belief that has seen ``k`` log entries must evaluate: None for all
        rows (when that is no more work), else an index array."""
        if k == 0 or self.nlog - k >= self.n:
            return None
        return self.log[k:self.nlog]

    def within(self, rr, nms: np.ndarray) -> np.ndarray:
        """Those of the rows rr (None: all) whose support lies inside the support of at
        least one of the beliefs with complement bits ``nms`` (one row of words each);
        the others have λ = 0 for all of them."""
        mk = self.mask[: self.n] if rr is None else self.mask[rr]
        # the bits of a row off a belief's support, OR-ed word by word (2-D temporaries
        # only: a (beliefs x rows x words) one reduced by .any was ~15 % of the search)
        if len(nms) == 1:
            nm = nms[0]
            bad = mk[:, 0] & nm[0]
            for k in range(1, self.w):
                bad |= mk[:, k] & nm[k]
        else:
            bad = mk[None, :, 0] & nms[:, :1]
            for k in range(1, self.w):
                bad |= mk[None, :, k] & nms[:, k:k + 1]
            bad = bad.min(axis=0)  # 0 where the row lies inside some belief's support
        ok = bad == 0
        return np.flatnonzero(ok) if rr is None else rr[ok]

    def _full(self, X: np.ndarray, S: np.ndarray, rr: np.ndarray, buf: "_Scratch"):
        """The lifts λ_r(b)·δ_r of beliefs X (one per row) at rows rr, whose supports lie
        in S (the union of the beliefs' supports: the states off S add nothing), in
        chunks whose temporary fits in ``buf`` (no fresh pages, stays in cache)."""
        nb = len(X)
        nr = len(rr)
        m = len(S)
        out = np.empty((nb, nr))
        XS = X[:, S].T[:, :, None]
        Sc = S[:, None]
        step = max(1, _Scratch.SIZE // (m * nb))
        for c in range(0, nr, step):
            e = min(nr, c + step)
            w = e - c
            G = self.invt[Sc, rr[c:e]]
            T = buf.a[: m * nb * w].reshape(m, nb, w)
            np.multiply(XS, G[:, None, :], out=T)
            np.fmin.reduce(T, axis=0, out=out[:, c:e])
        out *= self.delta[rr]
        return out

    def small(self, X: np.ndarray, rr):
        """:meth:`lifts` for few (belief, row) pairs (≤ SMALL_PAIRS, at least one row):
        over all states without the support filter (0·x_r(s) = 0 where b(s) = 0 <
        x_r(s), NaN where both are 0, ignored by fmin); exact for every belief."""
        nb = len(X)
        if rr is None:
            G, dl = self.invt[:, : self.n], self.delta[: self.n]
        else:
            G, dl = self.invt.take(rr, axis=1), self.delta[rr]
        if nb == 1:
            lift = np.fmin.reduce(X[0][:, None] * G, axis=0)
            lift *= dl
            j = lift.argmax()
            return lift[j:j + 1], (np.array([j]) if rr is None else rr[j:j + 1])
        lift = np.fmin.reduce(X.T[:, :, None] * G[:, None, :], axis=0)
        lift *= dl
        arg = lift.argmax(axis=1)
        return lift[np.arange(nb), arg], (arg if rr is None else rr[arg])

    def lifts(self, X: np.ndarray, S: np.ndarray, nms: np.ndarray, rr, cur: np.ndarray,
              buf: "_Scratch"):
        """Return (best, row): per belief of X (one per row; all of this class, supports
        with union S and complement bits ``nms``) the largest lift over the rows rr (None:
        all rows) and its first row in rr's order (-1 when none), exact wherever it
        exceeds ``cur`` (elsewhere only known to be ≤ cur). Call under
        ``np.errstate(invalid="ignore")`` (0·inf where a belief is 0 on S)."""
        nb = len(X)
        rr = self.within(rr, nms)
        nr = len(rr)
        if nr == 0:
            return np.full(nb, -np.inf), np.full(nb, -1)
        ar = np.arange(nb)
        if nb * nr <= FILTER_MIN:
            lift = self._full(X, S, rr, buf)
            arg = lift.argmax(axis=1)
            return lift[ar, arg], rr[arg]
        t, tv = self.top[:, rr], self.topv[:, rr]
        ub = X[:, t[0]] * tv[0]
        for k in range(1, TOP_K):
            np.minimum(ub, X[:, t[k]] * tv[k], out=ub)
        ub *= self.delta[rr]
        # one exact lift per belief (its row of the largest bound), then only the rows
        # whose bound reaches max(that lift, cur) can hold the first maximum above cur
        r0 = rr[ub.argmax(axis=1)]
        l0 = np.fmin.reduce(X * self.invt[:, r0].T, axis=1) * self.delta[r0]
        thr = np.maximum(l0, cur)[:, None]
        cand = (ub >= thr) & (ub > cur[:, None])
        cols = np.flatnonzero(cand[0] if nb == 1 else cand.any(axis=0))
        if not len(cols):
            return np.full(nb, -np.inf), np.full(nb, -1)
        sub = rr[cols]
        lift = self._full(X, S, sub, buf)
        arg = lift.argmax(axis=1)
        return lift[ar, arg], sub[arg]


def support_bits(idx: np.ndarray, w: int) -> np.ndarray:
    """The positions ``idx`` as bits of w 64-bit words."""
    bits = 0
    for i in idx.tolist():
        bits |= 1 << i
    if w == 1:
        return np.array([bits], dtype=np.uint64)
    return np.array([(bits >> (64 * k)) & 0xFFFFFFFFFFFFFFFF for k in range(w)],
                    dtype=np.uint64)


# Stronger lower bounds on noisy Hallway2 (session 11, measured with drivers outside the
# solver, nothing built; float values). On the 2 679 points of a 240 s search (jobs 1,
# loaded machine: 93 CPU s; float root 17.996), at the 12 000 successors of 150 sampled
# points, against the single-point sawtooth (max'ed with FIB): a greedy second/third
# point on the residual +0.047/+0.055 on average (18 % gain anything), the LP hull (max
# Σλ_j·δ_j s.t. Σλ_j·b_j ≤ b, HiGHS, 2.7 ms) +0.108 (23 %): little at one successor.
# (RockSample[5,7]'s LP sweep gained 0.016; Hallway2's gains more, below.) Our own ideas:
# (1) FIB on the residual: λ_j·v_j + min_a α_a·(b − λ_j·b_j) instead of Lc(b) + λ_j·δ_j
#     (sound with the hull G of evidence.SubSolution: a convex combination of the point
#     and the FIB generator (b − λ_j b_j)/(1 − λ_j); one min over actions per point):
#     +0.215 on average at those successors (69 % gain), single point; +0.307 with the LP.
#     Point backups on the fixed set, 4 sweeps: root 18.00 → 18.09, 18.13, 18.15, 18.15
#     (plain sawtooth, 20 CPU s a sweep) against 18.68, 18.91, 18.98, 19.00 (FIB residual,
#     28 s a sweep); the LP hull (corners only) 18.03 → 18.78, 18.94 after two sweeps, but
#     ~540 CPU s a sweep (one linprog per successor). The solve's own certified lower gains ~0.3 from
#     272 s to 759 s. Compounded over backups these gains are larger than at one
#     successor; per CPU second the FIB residual is the one worth building (it needs a
#     witness kind "point j + FIB on the residual" in lowercert and the checker).
# (2) The clean-observation relaxation. Hallway2's O(z | s', a) = C(z | y(s')) exactly:
#     15 distinct rows, one per argmax, the same for every action, so the most-likely
#     model (``observations=most-likely``) is the clean model and a noisy agent is a
#     garbled clean one: optCost_noisy(b) ≥ Σ_y P(y | b)·optCost_clean(b_y) (the clean
#     agent simulates the noise). A certified clean sub-solution (its concave hull G_c)
#     gives the generator b ↦ Σ_y P(y|b)·G_c(b_y), itself ≤ B_noisy of itself (concavity
#     of G_c; z is independent of s' given y), so it can join G like the FIB. The clean
#     model's own solve (file start, ε 1/1000, 240 s) is certified [22.69, 25.90]
#     (checker: VERIFIED; a 300 s solve: [22.73, 23.18]) against noisy [19.27, 29.22]
#     at 1800 s. As the base of the noisy sawtooth (float lower-trial search, clean
#     points of a 240 s clean search, float 22.706): root 22.706 → 22.742 in 41 CPU s,
#     22.747 in 207 (plain base: 15.89 → 18.72 in 121 CPU s); one sweep on the noisy set
#     above 22.12 → 22.17 (a 90 s clean set). Not built: it needs the clean model and a
#     new witness kind in the certificate and the checker. The relaxation alone cannot
#     pass optCost_clean ≤ 23.19 (the noisy points add ~0.04 above it), so ε = 10 % also
#     needs an upper bound ≤ ~25.5 (the search's is 29.2; simulated lookahead policies
#     27.5 ± 1.1).
class _Lower:
    """Sawtooth lower bound: corners plus points per observation class (floats).

    A point's value raised later overwrites its row (:class:`_PointRows`, which logs the
    change). So L only grows, and each belief caches ``b.lo`` = [log entries seen, best
    lift, corner value, self, row of the best lift, L.rows and (q, a) of
    :meth:`_Search.q_lower`]: a query evaluates only the rows logged since its last
    query, and of those in full only the rows whose cheap bound can beat the best lift
    (:meth:`_PointRows.lifts`). The values are exactly those of the full max over all
    points.
    """

    def __init__(self, m: _Model, corner: np.ndarray, fib: np.ndarray | None = None):
        self.m = m
        self.corner = corner
        self.cz = {z: corner[st] for z, st in m.cls.items()}
        # the fast informed bound (``_float_fib``: actions x states, or None): per class the
        # rows of its enabled actions, L_FIB(b) = min over them of row·b
        self.fib = fib
        self.fz = {}
        if fib is not None:
            for z, st in m.cls.items():
                acts = list(m.enabled[z])
                if acts and z not in m.tobs:
                    f = fib[np.ix_(acts, st)]
                    self.fz[z] = np.where(np.isfinite(f), f, 1e300)
        self.pts = {z: _PointRows(len(st)) for z, st in m.cls.items()}
        self.beliefs: dict[int, list] = {z: [] for z in m.cls}  # (u, x) of every point
        self.value: dict[int, list] = {z: [] for z in m.cls}
        # per point, the rows that gave the successors' lifts when its value was computed:
        # {(action, class): row}, the exact check's first choice of witness (lowercert.py);
        # FIB_HINT (None) where L_FIB gave the successor's value (the check takes the FIB
        # term there instead of hunting for a witness point)
        self.hint: dict[int, list] = {z: [] for z in m.cls}
        self.index: dict = {}
        self.count = 0
        self._nm: dict = {}  # support -> complement of its bits (_PointRows.within)
        self._buf = _Scratch(max((len(st) for st in m.cls.values()), default=1))

    rows = 0  # rows added or raised so far (any class): the version of L
    fib_exact = None  # the exact FIB α {state: {action: Fraction}} behind ``fib`` (or None)

    def base(self, b: _Belief) -> float:
        return float(self.cz[b.z] @ b.x)

    def _cache(self, b: _Belief) -> list:
        got = b.lo
        if got is None or got[3] is not self:
            nm = self._nm.get(b.u)
            if nm is None:
                if len(self._nm) > 200_000:
                    self._nm = {}
                nm = self._nm[b.u] = ~support_bits(b.idx, self.pts[b.z].w)
            base = float(self.cz[b.z] @ b.x)
            f = self.fz.get(b.z)
            fb = base if f is None else max(base, float((f @ b.x).min()))
            got = b.lo = [0, 0.0, base, self, -1, -1, None, nm, fb]
        return got

    def __call__(self, b: _Belief) -> float:
        got = b.lo
        if got is None or got[3] is not self:
            got = self._cache(b)
        pr = self.pts[b.z]
        if got[0] < pr.nlog:
            rr = pr.since(got[0])
            with np.errstate(invalid="ignore"):
                if (pr.n if rr is None else len(rr)) <= SMALL_PAIRS:
                    v, r = pr.small(b.x[None, :], rr)
                else:
                    v, r = pr.lifts(b.x[None, :], b.idx, got[7][None, :], rr,
                                    np.array([got[1]]), self._buf)
            if v[0] > got[1]:
                got[1] = float(v[0])
                got[4] = int(r[0])
            got[0] = pr.nlog
        v = got[2] + got[1]
        return v if v >= got[8] else got[8]

    def many(self, bs: list) -> list[float]:
        """Return [L(b) for b in bs], the rows new to the beliefs of one observation class
        evaluated in one array operation (same values and caches as ``__call__``): over
        the union of the beliefs' rows, where the extra rows of a belief are already
        counted in its cached best."""
        out = [0.0] * len(bs)
        groups: dict[int, list[int]] = {}
        pts = self.pts
        for i, b in enumerate(bs):
            got = b.lo
            if got is None or got[3] is not self:
                got = self._cache(b)
            if got[0] < pts[b.z].nlog:
                g = groups.get(b.z)
                if g is None:
                    groups[b.z] = [i]
                else:
                    g.append(i)
            else:
                out[i] = max(got[2] + got[1], got[8])
        if not groups:
            return out
        with np.errstate(invalid="ignore"):
            for z, ii in groups.items():
                pr = pts[z]
                gs = [bs[i].lo for i in ii]
                if len(ii) == 1:
                    b = bs[ii[0]]
                    X = b.x[None, :]
                    rr = pr.since(gs[0][0])
                else:
                    X = np.array([bs[i].x for i in ii])
                    rr = pr.since(min(g[0] for g in gs))
                if len(ii) * (pr.n if rr is None else len(rr)) <= SMALL_PAIRS:
                    v, r = pr.small(X, rr)
                else:
                    if len(ii) == 1:
                        S, nms = b.idx, gs[0][7][None, :]
                    else:
                        S = np.flatnonzero((X > 0).any(axis=0))
                        nms = np.array([g[7] for g in gs])
                    v, r = pr.lifts(X, S, nms, rr, np.array([g[1] for g in gs]), self._buf)
                n = pr.nlog
                for i, g, vv, rv in zip(ii, gs, v.tolist(), r.tolist()):
                    if vv > g[1]:
                        g[1] = vv
                        g[4] = rv
                    g[0] = n
                    out[i] = max(g[2] + g[1], g[8])
        return out

    def witness(self, b: _Belief) -> int:
        """The row (point of b's class) of b's best lift at its last query, or -1."""
        got = b.lo
        return -1 if got is None or got[3] is not self else got[4]

    def witness_hint(self, b: _Belief):
        """The check's hint for successor b at its last query: ``FIB_HINT`` when L_FIB
        gave its value (above the corners and the sawtooth), else :meth:`witness`."""
        got = b.lo
        if got is None or got[3] is not self:
            return -1
        if got[8] > got[2] + got[1] and got[8] > got[2]:
            return FIB_HINT
        return got[4]

    @staticmethod
    def key(b: _Belief) -> tuple:
        """The key of b's point in ``index`` (support and exact float entries)."""
        return (b.u, b.x[b.idx].tobytes())

    def add(self, b: _Belief, v: float, hint: dict | None = None) -> bool:
        """Add the point (b, v) or raise b's value to v; True when b is a new point.
        ``hint``: {(action, class): row or FIB_HINT} of the witnesses behind v (see
        ``self.hint``)."""
        z = b.z
        x = b.x
        # the exact float belief: a key rounded to 9 decimals would merge beliefs that
        # differ in tiny entries, and store the value of one at the other's x (λ depends
        # on the ratios of tiny entries, so such a point need not pass the check)
        key = self.key(b)
        row = self.index.get(key)
        if row is not None:
            if v > self.value[z][row]:
                self.rows += 1
                self.value[z][row] = v
                self.hint[z][row] = hint
                self.pts[z].raise_(row, v - float(self.cz[z] @ self.beliefs[z][row][1]))
            return False
        self.rows += 1
        self.index[key] = self.pts[z].add(x, b.idx, v - float(self.cz[z] @ x))
        self.beliefs[z].append((b.u, x.copy()))
        self.value[z].append(v)
        self.hint[z].append(hint)
        self.count += 1
        return True


class _Upper:
    """Controller nodes with float alpha vectors per observation class."""

    def __init__(self, m: _Model):
        self.m = m
        self.val = {z: _Rows(len(st)) for z, st in m.cls.items()}
        self.bad = {z: _Rows(len(st)) for z, st in m.cls.items()}
        self.ids: dict[int, list[int]] = {z: [] for z in m.cls}
        self.nodes: list[tuple] = []  # (z, action, next{z': node}) ; next of target z' = -1
        self.alpha: list[tuple[np.ndarray, np.ndarray]] = []
        self.born: dict[int, _Belief] = {}  # search node -> the belief it was backed up at

    def add_node(self, z, a, nxt, alpha, bad, belief=None) -> int:
        i = len(self.nodes)
        self.nodes.append((z, a, nxt))
        self.alpha.append((alpha, bad))
        self.val[z].add(np.where(bad, 0.0, alpha))
        self.bad[z].add(bad.astype(float))
        self.ids[z].append(i)
        if belief is not None:
            self.born[i] = belief
        return i

    def set_alpha(self, i: int, alpha: np.ndarray, bad: np.ndarray) -> None:
        """Replace node i's alpha vector (after :func:`improve_fsc` re-evaluated it)."""
        z = self.nodes[i][0]
        row = self.row_of(i)
        self.alpha[i] = (alpha, bad)
        self.val[z].a[row] = np.where(bad, 0.0, alpha)
        self.bad[z].a[row] = bad.astype(float)

    def row_of(self, i: int) -> int:
        rows = getattr(self, "_rows", None)
        if rows is None or len(rows) != len(self.nodes):
            rows = self._rows = {}
            for ids in self.ids.values():
                for r, j in enumerate(ids):
                    rows[j] = r
        return rows[i]

    bottom = None

    def best(self, b: _Belief) -> tuple[float, int]:
        z = b.z
        if not self.val[z].n:
            return math.inf, -1
        vals = self.val[z].view @ b.x
        badm = self.bad[z].view[:, b.idx].sum(axis=1) > 0
        vals = np.where(badm, np.inf, vals)
        j = int(np.argmin(vals))
        return float(vals[j]), self.ids[z][j]

    def __call__(self, b: _Belief) -> float:
        return self.best(b)[0]

    def alpha_of(self, z: int, a: int, nxt: dict) -> tuple[np.ndarray, np.ndarray]:
        """Return the node's alpha vector and invalid mask over class z (one exact step)."""
        cost, blocks = self.m.blocks(z, a)
        alpha = cost.copy()
        bad = np.zeros(len(alpha), dtype=bool)
        for z2, (mm, _, mb) in blocks.items():
            j = nxt.get(z2)
            if j is None:
                bad |= np.asarray(mb.sum(axis=1)).ravel() > 0
                continue
            av, ab = self.alpha[j]
            alpha += mm @ np.where(ab, 0.0, av)
            bad |= (mb @ ab.astype(float)) > 0
        return alpha, bad


# ---------------------------------------------------------------------------------------
# Stage 1: corners and the support-based continuation.

def _winning_states(win, target) -> set[int]:
    if getattr(win, "state_level", False):  # statewin.py: Win = {U ⊆ W_MDP}, never listed
        return set(win.w_states) - set(target)
    out = set()
    for u in win.win:
        out |= u
    return out - set(target)


def _win_size(win) -> int:
    """Σ|U| over Win; a state-level Win (statewin.py, not listed) counts |W_MDP|²."""
    if getattr(win, "state_level", False):
        return len(win.w_states) ** 2
    return sum(len(u) for u in win.win)


def _float_corners(problem, good: set[int], budget_s: float = 5.0) -> np.ndarray:
    """Value iteration from 0 on the fully observable MDP over ``good`` states (floats)."""
    n = problem.n_states
    target = problem.target
    srcs, dsts, ps, costs = [], [], [], {}
    pairs = []
    for s in sorted(good):
        for a, dist in problem.succ[s].items():
            if all(t in good or t in target for t, _ in dist):
                k = len(pairs)
                pairs.append((s, a))
                costs[k] = float(problem.cost[s][a])
                for t, q in dist:
                    if t not in target:
                        srcs.append(k)
                        dsts.append(t)
                        ps.append(float(q))
    v = np.zeros(n)
    if not pairs:
        return v
    src = np.array(srcs, dtype=np.int64)
    dst = np.array(dsts, dtype=np.int64)
    pr = np.array(ps)
    cvec = np.array([costs[k] for k in range(len(pairs))])
    owner = np.array([s for s, _ in pairs], dtype=np.int64)
    t0 = time.monotonic()
    for it in range(200000):
        q = cvec + np.bincount(src, weights=pr * v[dst], minlength=len(pairs))
        nv = np.full(n, np.inf)
        np.minimum.at(nv, owner, q)
        nv[~np.isfinite(nv)] = 0.0
        diff = float(np.max(np.abs(nv - v)))
        v = nv
        if diff <= 1e-12 * (1.0 + float(v.max())):
            break
        if it % 256 == 0 and time.monotonic() - t0 > budget_s:
            break
    return v


FIB = True  # the lower bound is max(sawtooth, fast informed bound) (A/B runs: False)
# The product lattice (symbolic/lattice.py) for models with hidden boolean variables, within
# this share of the time limit: RockSample[5,7]'s certified lower bound 18.13 (sawtooth,
# 600 s) -> 20.57 (lattice, 3 levels, ~20 s). False: A/B runs.
LATTICE = True
LATTICE_SHARE = 0.6


def _fib_plan(problem, good) -> list:
    """Per action a: (a, good states enabling a, their costs, R, pair_s) with R the sparse
    (pairs (s, z) x states) matrix of δ(s, a, t) for non-target t in z, pair_s the pair's
    row in the states (the FIB operator's data, :func:`_fib_apply`)."""
    import scipy.sparse as sp

    n = problem.n_states
    target = problem.target
    obs = problem.obs
    gl = sorted(good)
    per = []
    for a in range(len(problem.actions)):
        keys: dict = {}
        ri, ci, pv, own, cost = [], [], [], [], []
        for s in gl:
            dist = problem.succ[s].get(a)
            if dist is None:
                continue
            cost.append(float(problem.cost[s][a]))
            own.append(s)
            k0 = len(own) - 1
            for t, q in dist:
                if t in target:
                    continue
                key = (k0, obs[t])
                r = keys.get(key)
                if r is None:
                    r = keys[key] = len(keys)
                ri.append(r)
                ci.append(t)
                pv.append(float(q))
        if not own:
            continue
        pair_s = np.zeros(len(keys), dtype=np.int64)
        for (k0, _), r in keys.items():
            pair_s[r] = k0
        R = sp.csr_matrix((pv, (ri, ci)), shape=(len(keys), n))
        per.append((a, np.array(own, dtype=np.int64), np.array(cost), R, pair_s))
    return per


def _fib_apply(per: list, cur: np.ndarray) -> np.ndarray:
    """One application of the FIB operator to ``cur`` (actions x states, +inf where not
    enabled) on the rows of ``per``; the other entries are copied."""
    X = np.where(np.isfinite(cur), cur, 1e300).T  # n x A
    new = cur.copy()
    for a, own, cost, R, pair_s in per:
        mz = (R @ X).min(axis=1)
        new[a, own] = cost + np.bincount(pair_s, weights=mz, minlength=len(own))
    return new


def _float_fib(problem, good: set[int], fv: np.ndarray, budget_s: float = 5.0,
               tol: float = 1e-9, per: list | None = None) -> np.ndarray:
    """The fast informed bound's α-vectors (floats, one row per action, over all states).

    α_a(s) = c(s, a) + Σ_z min_{a'} Σ_{t: O(t) = z} δ(s, a, t)·α_{a'}(t) on the ``good``
    (winning, non-target) states for their enabled actions, by value iteration from 0 (so
    every iterate is a sub-solution of that operator); α = 0 on target states and α = fv
    (the corners' H) on the other states; α_a(s) = +inf where a is not enabled in s.
    ``per``: the operator's data (:func:`_fib_plan` of ``good``) when already built.
    """
    n = problem.n_states
    A = len(problem.actions)
    target = problem.target
    base = np.array([0.0 if s in target else (np.inf if s in good else float(fv[s]))
                     for s in range(n)])
    if not good:
        return np.tile(base, (A, 1))
    if per is None:
        per = _fib_plan(problem, good)
    cur = np.tile(base, (A, 1))
    for a, own, _, _, _ in per:
        cur[a, own] = 0.0  # iterate 0 on the enabled (good s, a)
    t0 = time.monotonic()
    for it in range(100000):
        new = _fib_apply(per, cur)
        fin = np.isfinite(new)
        diff = float(np.max(np.abs(new[fin] - cur[fin]))) if fin.any() else 0.0
        cur = new
        top = float(np.max(cur[fin])) if fin.any() else 0.0
        if diff <= tol * (1.0 + top):
            break
        if it % 16 == 0 and time.monotonic() - t0 > budget_s:
            break
    return cur


def _fib(problem, win, m: "_Model", fv: np.ndarray, corners: dict, budget_s: float):
    """Return (exact α {state: {action: Fraction}}, their floats actions x states) of the
    fast informed bound (``_float_fib``, then ``lowercert.exact_fib``), or None."""
    from .lowercert import exact_fib

    t0 = time.monotonic()
    good = _winning_states(win, problem.target)
    per = _fib_plan(problem, good) if good else None  # built once for both (~1 s on RS[7,8])
    fa = _float_fib(problem, good, fv, 0.5 * budget_s, per=per)
    ex = exact_fib(problem, win, m, fa, corners, per=per,
                   deadline=time.monotonic() + max(0.5 * budget_s, 2 * (time.monotonic() - t0)))
    if ex is None:
        return None
    out = np.full(fa.shape, np.inf)
    for s in range(problem.n_states):
        row = ex.get(s)
        if row is not None:
            for a, v in row.items():
                out[a, s] = float(v)
        elif s in problem.target:
            out[:, s] = 0.0
        else:
            out[list(problem.enabled(s)), s] = fv[s]
    return ex, out


def _dyadic_down(x: float, rel: float = 1e-9) -> Fraction:
    if x <= 0:
        return Fraction(0)
    y = x * (1 - rel)
    return Fraction(math.floor(y * (1 << SCALE_BITS)), 1 << SCALE_BITS)


def _dyadic_up(x: float, rel: float = 1e-9) -> Fraction:
    y = x * (1 + rel) + rel
    return Fraction(math.ceil(y * (1 << SCALE_BITS)), 1 << SCALE_BITS)


def exact_corners(problem, win, fv: np.ndarray) -> tuple[dict[int, Fraction], Fraction]:
    """Round float corners down and repair them until corner(s) ≤ c(s,a) + Σ δ·corner exactly.

    Checked for every state of a winning support and *every* enabled action (so the
    check holds for any A(V) ⊆ enabled the checker uses); the states outside winning
    supports get H ≥ max corner / min probability, which makes actions reaching them
    satisfy the inequality. Returns (corners, H).
    """
    from .bottom import corners_arrays

    target = problem.target
    good = _winning_states(win, target)
    sc = 1 << SCALE_BITS
    # vectorised repair in integers (bottom.corners_arrays; Gauss-Seidel in Fractions was
    # 8 s on RockSample[7,8])
    K, h, ok = corners_arrays(problem, good, fv, SCALE_BITS)
    if not ok:  # pragma: no cover - repair did not converge: fall back to zero corners
        return {}, Fraction(0)
    out = {s: Fraction(int(K[s]), sc) for s in sorted(good) if K[s]}
    if h:
        for s in range(problem.n_states):
            if s not in good and s not in target:
                out[s] = Fraction(h)
    return out, Fraction(h)


def _allowed_supports(m: _Model, win, deadline: float | None = None) -> list | None:
    """Return the non-target winning supports reachable from the initial ones under Allow (BFS).

    None once ``deadline`` (monotonic) passes.
    """
    target = m.problem.target
    sup = list(dict.fromkeys(u for u in win.initial if u in win.win and not u <= target))
    seen = set(sup)
    i = 0
    while i < len(sup):
        if deadline is not None and (i & 255) == 0 and time.monotonic() > deadline:
            return None
        u = sup[i]
        i += 1
        for a in win.allow[u]:
            for v in m.update(u, a).values():
                if v not in seen and not v <= target:
                    seen.add(v)
                    sup.append(v)
    return sup


class _Bottom:
    """The support-based bottom nodes (filled by ``bottom.preload_arrays``).

    ``pol[U]`` is the action of the node (U, 0), ``node_of[U]`` its index in the controller.
    Supports outside the bottom controller get no node: beliefs on them are only valued
    through nodes the search adds (upper = ∞ until then).
    """

    def __init__(self, m: _Model, win, upper: _Upper, corner: np.ndarray):
        self.m, self.win, self.upper, self.corner = m, win, upper, corner
        self.pol: dict = {}
        self.node_of: dict = {}
        self.preloaded = False

    def ensure(self, u0) -> None:
        """Nothing to build lazily: the bottom controller is complete once preloaded."""


# ---------------------------------------------------------------------------------------
# Stage 2: the search.

SWEEP_RESUME = True  # a sweep cut by its deadline resumes there next time (A/B runs)


class _Search:
    def __init__(self, problem, win, m: _Model, lower: _Lower, upper: _Upper, eps: float,
                 mode: str, max_depth: int = 250):
        self.problem = problem
        self.win = win
        self.m = m
        self.L = lower
        self.U = upper
        self.eps = eps
        self.mode = mode
        self.max_depth = max_depth
        self.roots = []
        for pz, bel in problem.initial_beliefs:
            z = problem.obs[bel[0][0]]
            if z in m.tobs:
                continue
            u = frozenset(s for s, _ in bel)
            x = np.zeros(len(m.cls[z]))
            for s, p in bel:
                x[m.pos[s]] = float(p)
            self.roots.append((float(pz), _Belief(z, u, x, m.local(z, u))))
        self.trials = 0
        self.deadline = None
        self.scale = 1.0  # threshold multiplier, lowered when trials stop changing anything
        self.rng = np.random.default_rng(0)
        self.lower_trials = 0
        self.sample = False  # HSVI trials sample observations (after one changed nothing)
        self.stored: list[_Belief] = []  # the beliefs of the lower points (for sweeps)
        self.t_hsvi = 0.0  # CPU seconds in HSVI trials / in lower trials (time sharing)
        self.t_low = 0.0
        self.t_sweep = 0.0
        self.ustored: list[_Belief] = []  # the beliefs nodes were added at (upper sweeps)
        self.ukeys: set = set()
        self.upper_trials = 0
        self.upper_sweeps = 0
        self.t_up = 0.0  # CPU seconds in upper trials and upper sweeps
        self.t_usweep = 0.0  # (of which in upper sweeps)
        self.upper_only = False  # the lower points will not be checked again: upper side only
        self.explore = 0.1  # per-step probability of an exploring action in upper trials
        self.rate: dict = {}  # side -> (decayed gain, decayed CPU seconds)
        self.poll = None  # called between iterations of run (--jobs: parallel.Pool.exchange)

    lo_floor = 0.0  # a certified lower bound from elsewhere (the product lattice's)

    def floor_dominates(self) -> bool:
        """The bound from elsewhere (``lo_floor``, the lattice's) is above the sawtooth's
        at the roots: lower points cannot move the reported lower bound now."""
        return self.lo_floor > sum(p * self.L(b) for p, b in self.roots)

    def bounds(self) -> tuple[float, float]:
        lo = max(self.lo_floor, sum(p * self.L(b) for p, b in self.roots))
        hi = sum(p * self.U(b) for p, b in self.roots)
        return lo, hi

    def target_gap(self, lo: float) -> float:
        return self.eps * lo if self.mode == "mult" else self.eps

    def acts(self, u) -> tuple[int, ...]:
        """Allow(u), or for a pruned support the actions ``lowercert.point_actions`` checks
        (cached per support on the model, cleared with its intern table)."""
        got = self.m._acts.get(u)
        if got is None:
            from .lowercert import point_actions

            got = self.m._acts[u] = point_actions(self.problem, self.win, u)
        return got

    def q_lower(self, b: _Belief):
        """Return (min_a Q_L(b, a), argmin) over Allow(supp b); cached until L changes."""
        L = self.L
        got = b.lo
        if got is not None and got[3] is L and got[5] == L.rows:
            return got[6]
        best = None
        m = self.m
        per = [(a, *_succ(m, b, a)) for a in self.acts(b.u)]
        vals = L.many([k for _, _, kids in per for _, k in kids])
        r = 0
        for a, c, kids in per:
            q = c
            for p, _ in kids:
                q += p * vals[r]
                r += 1
            if best is None or q < best[0]:
                best = (q, a)
        got = L._cache(b)
        got[5] = L.rows
        got[6] = best
        return best

    def backup_lower(self, b: _Belief) -> None:
        """Add the point (b', min_a Q_L(b', a)) at b' = the pruned b (:func:`_prune`)."""
        b = _prune(self.m, b)
        q, _ = self.q_lower(b)
        L = self.L
        if q > L(b) + 1e-9 * (1 + abs(q)):
            hint = {}
            for a in self.acts(b.u):
                for _, k in _succ(self.m, b, a)[1]:
                    j = L.witness_hint(k)  # q_lower has just brought k's cache up to date
                    if j is FIB_HINT or j >= 0:
                        hint[(a, k.z)] = j
            if L.add(b, q, hint):
                self.stored.append(b)

    sweep_at = 0  # where the last sweep was cut (SWEEP_RESUME)

    def sweep(self, deadline: float | None = None) -> int:
        """Back up every stored point once, newest first (PBVI-style: lifts found deep
        in one trial reach the points of other trials). Returns the number raised."""
        n = 0
        rows = self.L.rows
        top = len(self.stored)
        if SWEEP_RESUME and 0 < self.sweep_at < top:
            top = self.sweep_at  # resume the pass a deadline cut (older points get their turn)
        for i in range(top - 1, -1, -1):
            if deadline is not None and (i & 31) == 0 and time.monotonic() > deadline:
                self.sweep_at = i + 1
                return n
            self.backup_lower(self.stored[i])
            if self.L.rows != rows:
                rows = self.L.rows
                n += 1
        self.sweep_at = 0
        return n

    def best_backups(self, bs: list) -> list:
        """Return, for each belief b of ``bs``, (q, a, next) minimising the one-step upper
        backup q = c(b, a) + Σ_z P(z)·U(b^{a,z}) over Allow(supp b), next[z] the best node
        at b^{a,z} (None when no action has a finite q). All children of all beliefs and
        actions are valued in one product per observation class (:func:`_batch_best`)."""
        per_z: dict[int, tuple[list, list]] = {}
        items = []
        for bi, b in enumerate(bs):
            for a in self.win.allow[b.u]:
                c, kids = _succ(self.m, b, a)
                rows = []
                for p, k in kids:
                    xs, rs = per_z.setdefault(k.z, ([], []))
                    rows.append((p, k.z, len(xs)))
                    xs.append(k.x)
                    rs.append(k.x > 0)
                items.append((bi, a, c, rows))
        best_z = {z: _batch_best(self.U, z, np.array(xs), np.array(rs))
                  for z, (xs, rs) in per_z.items()}
        out: list = [None] * len(bs)
        for bi, a, c, rows in items:
            q = c
            nxt = {}
            for p, z2, r in rows:
                j = int(best_z[z2][1][r])
                if j < 0:
                    q = math.inf
                    break
                q += p * float(best_z[z2][0][r])
                nxt[z2] = j
            if math.isfinite(q) and (out[bi] is None or q < out[bi][0]):
                out[bi] = (q, a, nxt)
        return out

    def uppers(self, bs: list) -> list[float]:
        """Return [U(b) for b in bs] (one product per observation class)."""
        per_z: dict[int, list[int]] = {}
        for i, b in enumerate(bs):
            per_z.setdefault(b.z, []).append(i)
        out = [math.inf] * len(bs)
        for z, ii in per_z.items():
            X = np.array([bs[i].x for i in ii])
            v, _ = _batch_best(self.U, z, X, X > 0)
            for r, i in enumerate(ii):
                out[i] = float(v[r])
        return out

    def _add_upper(self, b: _Belief, got, cur: float) -> bool:
        """Add the node of the backup ``got`` = (q, a, next) at b when it improves U(b)."""
        if got is None or not got[0] < cur - 1e-7 * (1 + abs(cur)):
            return False
        alpha, bad = self.U.alpha_of(b.z, got[1], got[2])
        self.U.add_node(b.z, got[1], got[2], alpha, bad, b)
        key = _bkey(b)
        if key not in self.ukeys:
            self.ukeys.add(key)
            self.ustored.append(b)
        return True

    def backup_upper(self, b: _Belief) -> bool:
        """Add a node at b for the best one-step backup when it improves U(b)."""
        return self._add_upper(b, self.best_backups([b])[0], self.U(b))

    def sweep_upper(self, deadline: float | None = None, chunk: int = 128) -> int:
        """Back up the upper bound once at every belief a node was added at, newest first,
        in batches of ``chunk`` beliefs (PBVI-style, like :meth:`sweep` for the lower side:
        a node found deep in one trial improves the nodes of beliefs that lead there).
        A new node only joins when it lowers U at its belief, so U never rises. Returns
        the number of nodes added."""
        n = 0
        bs = self.ustored
        for hi in range(len(bs), 0, -chunk):
            if deadline is not None and time.monotonic() > deadline:
                break
            part = bs[max(0, hi - chunk):hi]
            got = self.best_backups(part)
            cur = self.uppers(part)
            for b, g, c in zip(part, got, cur):
                n += self._add_upper(b, g, c)
        return n

    def _pick(self, a: int, b: _Belief, onpath: set):
        """Return (weighted gap, P(z), child) of the child of (b, a) off the path with the
        largest P(z)·(U − L), or None when there is none with a positive gap."""
        _, kids = _succ(self.m, b, a)
        best = None
        cand = []
        for p, k in kids:
            if _bkey(k) in onpath:
                continue
            g = p * (self.U(k) - self.L(k))
            if g > 0:
                cand.append((g, p, k))
            if best is None or g > best[0]:
                best = (g, p, k)
        if best is None or best[0] <= 0:
            return None
        if self.sample and len(cand) > 1 and all(math.isfinite(c[0]) for c in cand):
            # the last trial changed nothing: the argmax would repeat its path; sample
            # the observation by its weighted gap instead
            tot = sum(c[0] for c in cand)
            r = self.rng.random() * tot
            for c in cand:
                r -= c[0]
                if r < 0:
                    return c
        return best

    def trial(self, b: _Belief, thresh: float) -> None:
        """One trial from b: descend while the path-weighted gap w·(U − L) exceeds thresh.

        w is the probability of the observations chosen so far (Goal-HSVI's excess gap for
        total costs): deep beliefs reached with small probability stop the trial early.
        """
        path = []
        onpath = set()
        w = 1.0
        before = (self.L.count, len(self.U.nodes))
        for _ in range(self.max_depth):
            onpath.add(_bkey(b))
            lo, hi = self.L(b), self.U(b)
            if w * (hi - lo) <= thresh:
                path.append(b)  # the frontier belief is backed up too
                break
            _, a = self.q_lower(b)
            self.backup_lower(b)
            path.append(b)
            best = self._pick(a, b, onpath)
            if best is None:
                # the lower-greedy action only loops back onto the path (e.g. a belief that
                # an action leaves unchanged): descend along the next action by Q_L instead
                qs = sorted((c + sum(p * self.L(k) for p, k in kids), aa)
                            for aa in self.win.allow[b.u] if aa != a
                            for c, kids in (_succ(self.m, b, aa),))
                for _, aa in qs:
                    best = self._pick(aa, b, onpath)
                    if best is not None:
                        break
            if best is None:
                break
            w *= best[1]
            b = best[2]
            if self.deadline is not None and time.monotonic() > self.deadline:
                break
        for bb in reversed(path):
            self.backup_upper(bb)
            self.backup_lower(bb)
        self.trials += 1
        return (self.L.count, len(self.U.nodes)) != before

    def lower_trial(self, b: _Belief) -> bool:
        """One trial for the lower bound only (RTDP-Bel): the action greedy for Q_L, the
        next belief *sampled* by its probability P(z | b, a) (reaching T ends the trial),
        then lower backups back up the path. Unlike the HSVI trial it needs no upper bound
        (useless when U ≫ L) and, being random, does not repeat one path once that path
        is consistent. Returns whether L changed."""
        rows0 = self.L.rows
        path = []
        for _ in range(self.max_depth):
            b = _prune(self.m, b)
            _, a = self.q_lower(b)
            self.backup_lower(b)
            path.append(b)
            _, kids = _succ(self.m, b, a)
            r = self.rng.random()
            nxt = None
            for p, k in kids:
                r -= p
                if r < 0:
                    nxt = k
                    break
            if nxt is None:
                break
            b = nxt
            if self.deadline is not None and time.monotonic() > self.deadline:
                break
        for bb in reversed(path):
            self.backup_lower(bb)
        self.lower_trials += 1
        return self.L.rows != rows0

    EXPLORE_TEMP = 0.05  # softmin temperature, relative to U(b), of exploring actions

    def _explore_action(self, b: _Belief, a: int) -> int:
        """An action other than ``a`` for an exploring step of :meth:`upper_trial`: one
        whose lower Q is below U(b) (it may be better), drawn with weight
        exp(−(Q_U(b, a') − U(b)) / (EXPLORE_TEMP·U(b))) (near-best actions by the upper
        backup first: their children are only valued by nodes made for other beliefs, and
        backing up the subtree below may make them the best); ``a`` when there is none."""
        hb = self.U(b)
        per = [(aa, *_succ(self.m, b, aa)) for aa in self.win.allow[b.u] if aa != a]
        ks = [k for _, _, kids in per for _, k in kids]
        lv = self.L.many(ks)
        uv = self.uppers(ks)
        opts, r = [], 0
        for aa, c, kids in per:
            ql = qu = c
            for pk, _ in kids:
                ql += pk * lv[r]
                qu += pk * uv[r]
                r += 1
            if ql < hb - 1e-9 * (1 + abs(hb)):
                opts.append((qu, aa))
        if not opts or not math.isfinite(hb):
            return a
        temp = max(1e-9, self.EXPLORE_TEMP * abs(hb))
        ws = [math.exp(-min(50.0, max(0.0, qu - hb) / temp)) if math.isfinite(qu) else 0.0
              for qu, _ in opts]
        tot = sum(ws)
        if tot <= 0:
            return a
        x = self.rng.random() * tot
        for wt, (_, aa) in zip(ws, opts):
            x -= wt
            if x < 0:
                return aa
        return opts[-1][1]

    def upper_trial(self, b: _Belief, thresh: float, explore: float = 0.0) -> bool:
        """One trial for the upper bound: the action greedy for the upper backup (the one
        the controller takes at b after a backup), the next belief sampled by the weighted
        gap P(z)·(U − L) (an infinite gap: by P(z) among those), down to a path-weighted
        gap ≤ thresh; then upper backups back up the path. HSVI's trials follow the lower
        bound's action, so the beliefs the controller itself reaches are not backed up
        unless the two agree. Returns whether a node was added."""
        n0 = len(self.U.nodes)
        path = []
        onpath = set()
        w = 1.0
        for _ in range(self.max_depth):
            onpath.add(_bkey(b))
            path.append(b)
            if w * (self.U(b) - self.L(b)) <= thresh:
                break
            got = self.best_backups([b])[0]
            if got is None:
                break
            a = got[1]
            if explore > 0 and self.rng.random() < explore:
                a = self._explore_action(b, a)
            _, kids = _succ(self.m, b, a)
            cand = [(p * (self.U(k) - self.L(k)), p, k) for p, k in kids
                    if _bkey(k) not in onpath]
            cand = [c for c in cand if c[0] > 0]
            if not cand:
                break
            inf = [c for c in cand if not math.isfinite(c[0])]
            ws = [c[1] for c in inf] if inf else [c[0] for c in cand]
            pool = inf or cand
            r = self.rng.random() * sum(ws)
            pick = pool[-1]
            for c, wt in zip(pool, ws):
                r -= wt
                if r < 0:
                    pick = c
                    break
            w *= pick[1]
            b = pick[2]
            if self.deadline is not None and time.monotonic() > self.deadline:
                break
        for bb in reversed(path):
            self.backup_upper(bb)
        self.upper_trials += 1
        return len(self.U.nodes) != n0

    RATE_TAU = 5.0  # CPU seconds: the memory of the sides' gain rates
    LOWER_SHARE = 4.0  # lower trials: this times HSVI's CPU time
    UPPER_WORK = 0.5  # upper trials and sweeps: at most this times HSVI's time (2 when upper_only)

    def _credit(self, side: str, gain: float, dt: float) -> None:
        """Book ``dt`` CPU seconds and the bound's ``gain`` (≥ 0) to ``side`` ('L' lower
        trials, 'W' upper trials and sweeps): the side's rate, decayed by its own time, for
        :meth:`upper_work_share`."""
        f = math.exp(-dt / self.RATE_TAU)
        g, t = self.rate.get(side, (0.0, 0.0))
        lo, hi = self.bounds()
        # one step counts at most a tenth of the gap it leaves: the first drop from the
        # bottom controller's value (125 → 21 on RockSample[5,5]) would rule for minutes
        cap = 0.1 * (hi - lo) if math.isfinite(hi - lo) else 1.0
        self.rate[side] = (g * f + min(cap, max(0.0, gain)), t * f + dt)

    def _rate(self, side: str) -> float:
        g, t = self.rate.get(side, (0.0, 0.0))
        return g / t if t > 0 else math.inf

    def upper_work_share(self) -> float:
        """The factor (in [0.1, 1]) on UPPER_WORK: the square of half the ratio of the
        recent gains per CPU second of the upper trials and sweeps and of the lower trials
        (1 until both are measured; all only at twice the lower's rate, squared: on the
        noisy Hallway both gain about alike, and the lower bound needs the time): once
        the controller is at a local optimum they give their time back to the lower side
        (on the Hallways the lower side must keep its time to pass Storm's bounds)."""
        rw, rl = self._rate("W"), self._rate("L")
        if math.isinf(rw) or math.isinf(rl) or rl <= 0:
            return 1.0
        return min(1.0, max(0.1, (0.5 * rw / rl) ** 2))

    def run(self, deadline: float, progress=None, t_start: float = 0.0,
            goal: float = 0.5) -> None:
        self.deadline = deadline
        last = time.monotonic()
        while True:
            lo, hi = self.bounds()
            tgt = self.target_gap(lo) * goal
            if hi - lo <= tgt or time.monotonic() > deadline:
                return
            p, b = max(self.roots, key=lambda r: r[0] * (self.U(r[1]) - self.L(r[1])))
            # a trial that does not narrow the gap at the roots would repeat itself (points
            # added at shallow beliefs that do not lift b0): go deeper next time
            c0 = time.process_time()
            changed = self.trial(b, tgt * 0.5 * self.scale)
            self.sample = not changed
            dt = time.process_time() - c0
            self.t_hsvi += dt
            lo2, hi2 = self.bounds()
            if (hi2 - lo2) < (hi - lo) - 1e-9 * (1 + abs(hi - lo)):
                self.scale = min(1.0, self.scale * 2.0)
            else:
                self.scale = max(1e-3, self.scale * 0.25)
            # the upper side's own work (up to half of HSVI's time, by its recent gains:
            # upper_work_share): trials along the controller's actions, and sweeps over the
            # upper beliefs with half of that time; all of it once upper_only
            du = 0.0
            # while a bound from elsewhere (the product lattice) is above the sawtooth's at
            # the roots, lower trials cannot move the reported bound: the time they would
            # take goes to the upper side, as with upper_only (RockSample: every certified
            # lower bound of session 10 was the lattice's, with 0 sawtooth points)
            dom = self.floor_dominates()
            work = 2.0 if self.upper_only or dom else self.UPPER_WORK * self.upper_work_share()
            while self.t_up < work * self.t_hsvi and time.monotonic() <= deadline:
                c0 = time.process_time()
                self.upper_trial(b, tgt * 0.5 * self.scale, self.explore)
                if self.t_usweep < 0.5 * self.t_up:
                    c1 = time.process_time()
                    self.sweep_upper(deadline)
                    self.upper_sweeps += 1
                    self.t_usweep += time.process_time() - c1
                d = time.process_time() - c0
                self.t_up += d
                du += d
            if du > 0:
                hi3 = self.bounds()[1]
                self._credit("W", (hi2 - hi3) if math.isfinite(hi2) else 1.0, du)
            # the lower bound's sampled trials (HSVI's gap-driven choices chase the upper
            # bound, and an HSVI trial that added nothing repeats one consistent path) get
            # four times the CPU time HSVI has had so far (this lifted the Hallway lower
            # bounds above Storm's at 50 s; a split by the two sides' recent gains gave the
            # noisy Hallway's lower bound about 3x, and 0.1 less at 50 s)
            while not self.upper_only and not dom \
                    and self.t_low < self.LOWER_SHARE * self.t_hsvi \
                    and time.monotonic() <= deadline:
                rb = self.sample_root()
                l0 = self.bounds()[0]
                c0 = time.process_time()
                self.lower_trial(rb)
                c1 = time.process_time()
                self.t_low += c1 - c0
                self._credit("L", self.bounds()[0] - l0, c1 - c0)
                if self.t_sweep < 0.25 * self.t_low:  # a quarter of that for sweeps
                    self.sweep(deadline)
                    self.t_sweep += time.process_time() - c1
                last = self._progress(progress, last, t_start)
                if self.poll is not None:
                    self.poll()
            last = self._progress(progress, last, t_start)
            if self.poll is not None:
                self.poll()

    def sample_root(self) -> _Belief:
        """A root belief drawn by its probability (the lower trials' start)."""
        r = self.rng.random() * sum(p for p, _ in self.roots)
        for p, rb in self.roots:
            r -= p
            if r < 0:
                return rb
        return self.roots[-1][1]

    def cpu_stats(self) -> dict:
        """CPU seconds per kind of search work, trial counts and the current time split."""
        return {"hsvi": round(self.t_hsvi, 2), "upper": round(self.t_up, 2),
                "lower": round(self.t_low, 2), "sweep": round(self.t_sweep, 2),
                "trials": self.trials, "upper_trials": self.upper_trials,
                "lower_trials": self.lower_trials, "upper_sweeps": self.upper_sweeps,
                "work": round(self.upper_work_share(), 3)}

    def _progress(self, progress, last: float, t_start: float) -> float:
        """Report the float bounds when a second has passed since ``last``; return the new
        time of the last report."""
        now = time.monotonic()
        if progress is None or now - last <= 1.0:
            return last
        lo, hi = self.bounds()
        progress(BoundsStep(self.trials, lo, hi, now - t_start, self.L.count,
                            len(self.U.nodes)))
        return now


# ---------------------------------------------------------------------------------------
# Stage 2b: controller improvement with cycles (policy iteration on the search nodes).

def _batch_best(U: _Upper, z: int, X: np.ndarray, R: np.ndarray, chunk: int = 4096):
    """Return (values, node ids) of the best node of class z for each row of X (beliefs),
    among the nodes defined (not bad) on every state of the matching row of the mask R."""
    val, badm, ids = U.val[z].view, U.bad[z].view, np.asarray(U.ids[z], dtype=np.int64)
    vals = np.full(len(X), np.inf)
    who = np.full(len(X), -1, dtype=np.int64)
    if not len(ids):
        return vals, who
    for k in range(0, len(X), chunk):
        xb = X[k:k + chunk]
        v = xb @ val.T
        v[(R[k:k + chunk].astype(float) @ badm.T) > 0] = np.inf
        j = np.argmin(v, axis=1)
        vals[k:k + chunk] = v[np.arange(len(xb)), j]
        who[k:k + chunk] = np.where(np.isfinite(vals[k:k + chunk]), ids[j], -1)
    return vals, who


def _evaluate(m: _Model, U: _Upper, nodes: dict):
    """Exact-in-floats values of the search nodes ``nodes`` {i: (z, a, next)} on the product
    chain (all class states), the other nodes' alphas held fixed. Returns {i: (alpha, bad)}:
    bad = a missing next node, a bad fixed entry reachable, or a pair that cannot reach an
    exit (improper); the rest solve (I − P) x = c + (fixed part) by a sparse LU."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    from .bottom import _reach_back

    order = sorted(nodes)
    off, tot = {}, 0
    for i in order:
        off[i] = tot
        tot += len(m.cls[nodes[i][0]])
    const = np.zeros(tot)
    bad0 = np.zeros(tot, dtype=bool)
    x0 = np.zeros(tot)
    for i in order:
        x0[off[i]:off[i] + len(m.cls[nodes[i][0]])] = U.alpha[i][0]
    rs, cs, ps = [], [], []
    coo = m.__dict__.setdefault("_coo", {})
    for i in order:
        z, a, nxt = nodes[i]
        cost, blocks = m.blocks(z, a)
        o = off[i]
        d = len(cost)
        const[o:o + d] += cost
        for z2, (mm, _, mb) in blocks.items():
            j = nxt.get(z2)
            if j is None:
                bad0[o:o + d] |= np.asarray(mb.sum(axis=1)).ravel() > 0
            elif j in off:
                c = coo.get((z, a, z2))
                if c is None:
                    c = coo[(z, a, z2)] = mm.tocoo()
                rs.append(c.row + o)
                cs.append(c.col + off[j])
                ps.append(c.data)
            else:
                av, ab = U.alpha[j]
                const[o:o + d] += mm @ np.where(ab, 0.0, av)
                bad0[o:o + d] |= (mb @ ab.astype(float)) > 0
    cat = (lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dtype=dt))
    src, dst, pr = cat(rs, np.int64), cat(cs, np.int64), cat(ps, float)
    out_mass = np.bincount(src, weights=pr, minlength=tot)
    exitp = out_mass < 1.0 - 1e-12  # mass to T or to a fixed node
    bad = _reach_back(tot, src, dst, bad0)
    keep = ~bad[src] & ~bad[dst]
    ok = _reach_back(tot, src[keep], dst[keep], exitp & ~bad)
    bad = _reach_back(tot, src, dst, bad | ~ok)
    good = np.nonzero(~bad)[0]
    x = np.full(tot, np.inf)
    if len(good):
        gi = np.full(tot, -1, dtype=np.int64)
        gi[good] = np.arange(len(good))
        e = ~bad[src] & ~bad[dst]
        P = sp.csr_matrix((pr[e], (gi[src[e]], gi[dst[e]])), shape=(len(good), len(good)))
        A = (sp.identity(len(good), format="csr") - P).tocsr()
        rhs = const[good]
        sol = None
        if x0 is not None:  # Krylov solve from the previous values (a sparse LU is slow)
            from scipy.sparse.linalg import bicgstab

            with np.errstate(all="ignore"):
                try:
                    sol, info = bicgstab(A, rhs, x0=x0[good], rtol=1e-13, atol=0.0,
                                         maxiter=5000)
                except TypeError:  # older scipy: tol instead of rtol
                    sol, info = bicgstab(A, rhs, x0=x0[good], tol=1e-13, maxiter=5000)
            res = np.abs(A @ sol - rhs) if info == 0 else None
            if res is None or not np.isfinite(sol).all() or res.max() > 1e-9 * (
                    1 + float(np.abs(sol).max())):
                sol = None
        if sol is None:
            with np.errstate(all="ignore"):
                sol = np.asarray(spsolve(A.tocsc(), rhs)).ravel()
        if not np.isfinite(sol).all() or (sol < -1e-9).any():
            return None
        x[good] = sol
    res = {}
    for i in order:
        d = len(m.cls[nodes[i][0]])
        xs, bs = x[off[i]:off[i] + d].copy(), bad[off[i]:off[i] + d].copy()
        xs[bs] = 0.0
        res[i] = (xs, bs)
    return res


def improve_fsc(m: _Model, win, U: _Upper, roots: list, deadline: float | None = None,
                rounds: int = 5) -> dict:
    """Policy iteration on the search nodes (cycles allowed), floats only.

    Every search node n (created at belief b_n) is re-pointed to the best action a and next
    nodes for b_n among ALL nodes (newer ones too): next[z] minimises α·b_n^{a,z} among the
    nodes defined on every state that n's defined states G_n reach under a with
    observation z (so the new controller stays defined wherever the old one was: no
    missing next node is reachable from a defined pair). The controller is then evaluated
    on its product chain (:func:`_evaluate`); nodes that became undefined (improper) or
    worse at their own belief are reverted until none is; the round is kept only when the
    value at the roots does not get worse. :func:`certify_upper` re-checks the result
    exactly, so soundness does not rest on any of this.
    """
    stats = {"rounds": 0, "changed": 0, "before": None, "after": None}
    born = U.born

    def root_value():
        return sum(p * U(b) for p, b in roots)

    stats["before"] = root_value()
    for _ in range(rounds):
        if deadline is not None and time.monotonic() > deadline:
            break
        ids = sorted(born)
        if not ids:
            break
        # candidate (node, action): one row per reached observation class, batched per class
        items = []  # (node, action, cost, [(p or 0, z, row)])
        per_z: dict[int, tuple[list, list]] = {}
        for n_i, i in enumerate(ids):
            if deadline is not None and (n_i & 63) == 0 and time.monotonic() > deadline:
                stats["after"] = root_value()
                return stats  # out of time: this round changed nothing yet
            b = born[i]
            z = b.z
            good = (~U.alpha[i][1]).astype(float)
            for a in win.allow[b.u]:
                c, kids = _succ(m, b, a)
                kx = {k.z: (p, k.x) for p, k in kids}
                rows = []
                for z2, (_, mt, _) in m.blocks(z, a)[1].items():
                    reach = (mt @ good) > 0  # probabilities are positive
                    if not reach.any():
                        continue
                    p, x = kx.get(z2, (0.0, None))
                    if x is None:
                        x = reach / reach.sum()
                    xs, rs = per_z.setdefault(z2, ([], []))
                    rows.append((p, z2, len(xs)))
                    xs.append(x)
                    rs.append(reach | (x > 0))
                items.append((i, a, c, rows))
        best_z = {z: _batch_best(U, z, np.array(xs), np.array(rs)) for z, (xs, rs) in
                  per_z.items()}
        cand: dict[int, tuple] = {}
        for i, a, c, rows in items:
            q = c
            nxt = {}
            for p, z2, r in rows:
                v, j = best_z[z2][0][r], best_z[z2][1][r]
                if j < 0:
                    q = math.inf
                    break
                q += p * v
                nxt[z2] = int(j)
            if math.isfinite(q) and (i not in cand or q < cand[i][0]):
                cand[i] = (q, a, nxt)
        old = {i: (U.nodes[i], U.alpha[i]) for i in ids}
        own_old = {i: float(U.alpha[i][0] @ born[i].x) if not U.alpha[i][1][born[i].idx].any()
                   else math.inf for i in ids}
        new = {}
        for i in ids:
            z, a, nxt = U.nodes[i]
            if i in cand:
                q, a2, nx2 = cand[i]
                if q < own_old[i] - 1e-9 * (1 + abs(own_old[i])) and (a2, nx2) != (a, nxt):
                    new[i] = (z, a2, nx2)
                    continue
            new[i] = (z, a, nxt)
        got = None
        for _fix in range(8):  # revert the nodes that got undefined or worse at their belief
            if not any(new[i] != old[i][0] for i in ids) or (
                    deadline is not None and time.monotonic() > deadline):
                got = None
                break
            got = _evaluate(m, U, new)
            if got is None:
                break
            worse = [i for i in ids if new[i] != old[i][0] and (
                got[i][1][born[i].idx].any() or float(got[i][0] @ born[i].x)
                > own_old[i] + 1e-9 * (1 + abs(own_old[i])))]
            if not worse:
                break
            for i in worse:
                new[i] = old[i][0]
            got = None
        if got is None:
            break
        nchg = sum(1 for i in ids if new[i] != old[i][0])
        before = root_value()
        for i in ids:
            U.nodes[i] = new[i]
            U.set_alpha(i, *got[i])
        after = root_value()
        stats["rounds"] += 1
        if not after <= before + 1e-9 * (1 + abs(before)):
            for i in ids:  # worse at the roots: undo the round
                U.nodes[i] = old[i][0]
                U.set_alpha(i, *old[i][1])
            break
        stats["changed"] += nchg
    stats["after"] = root_value()
    return stats


# ---------------------------------------------------------------------------------------
# Stage 3: exact certification.

def certify_upper(problem, nodes: list[tuple], alpha: list, init: dict[int, int],
                  m: _Model | None = None, deadline: float | None = None, cache=None):
    """Return an exact :class:`FSC` (values on reachable pairs) or None.

    ``nodes[i] = (z, a, next)`` (next over non-target observations), ``alpha[i]`` the
    float values over class z; ``init[z0]`` the initial node. With the float model ``m``
    the check runs vectorised in int64 (``bottom.certify_fsc``) and falls back to the
    Fraction path below only when that check cannot decide; past ``deadline`` (monotonic)
    the vectorised check returns None (bounded work per call). ``cache``: a
    ``bottom.PairCache`` kept between the checks of one search (the chain's rows of the
    nodes that did not change are re-used; the check itself is the full one).
    """
    from .chain import solve_rows

    target = problem.target
    obs = problem.obs
    fast = None
    if m is not None:
        from .bottom import Timeout, certify_fsc

        try:
            fast = certify_fsc(problem, m, nodes, alpha, init, deadline, cache=cache)
        except Timeout:
            return None
        if fast is False:
            return None  # improper or incomplete: the Fraction path would reject it too
        if isinstance(fast, dict):
            return _fsc_from_values(problem, nodes, init, fast)
        if fast > 20000 or (deadline is not None and time.monotonic() > deadline):
            return None  # undecided in int64 and too large for the Fraction path
    pairs = []
    seen = set()
    roots = []
    for pz, bel in problem.initial_beliefs:
        z = obs[bel[0][0]]
        if z in init:
            n = init[z]
            for s, _ in bel:
                q = (n, s)
                if q not in seen:
                    seen.add(q)
                    pairs.append(q)
            roots.append(z)
    i = 0
    rows = {}
    def late():
        return deadline is not None and time.monotonic() > deadline

    while i < len(pairs):
        n, s = pairs[i]
        i += 1
        if (i & 1023) == 0 and late():
            return None
        if s in target:
            continue
        _, a, nxt = nodes[n]
        if a not in problem.succ[s]:
            return None
        dist = []
        for t, q in problem.succ[s][a]:
            if t in target:
                continue
            j = nxt.get(obs[t])
            if j is None:
                return None
            dist.append(((j, t), q))
            if (j, t) not in seen:
                seen.add((j, t))
                pairs.append((j, t))
        rows[(n, s)] = (problem.cost[s][a], tuple(dist))
    # graph check: every reachable non-target pair reaches a target exit
    exits = {p for p, (_, d) in rows.items() if sum(q for _, q in d) < 1}
    pred: dict = {}
    for p, (_, d) in rows.items():
        for r, _ in d:
            pred.setdefault(r, []).append(p)
    ok = set(exits)
    todo = list(exits)
    while todo:
        r = todo.pop()
        for p in pred.get(r, ()):
            if p not in ok:
                ok.add(p)
                todo.append(p)
    if len(ok) != len(rows):
        return None
    # float values rounded up, then checked exactly (integers on a dyadic grid)
    x = {}
    for (n, s) in rows:
        av = alpha[n][0][_pos(problem, s)]
        if not math.isfinite(av):
            x = None
            break
        x[(n, s)] = _dyadic_up(float(av), 1e-7)
    if x is not None:
        for _ in range(20):
            if late():
                return None
            viol = []
            for p, (c, d) in rows.items():
                r = c + sum(q * x[w] for w, q in d)
                if x[p] < r:
                    viol.append((p, r))
            if not viol:
                break
            for p, r in viol:
                x[p] = Fraction(math.ceil(r * (1 << SCALE_BITS) * (1 + Fraction(1, 10**9))),
                                1 << SCALE_BITS)
        else:
            x = None
    if x is None:
        if len(rows) > 3000 or late():  # an exact dense solve of large components is out of reach
            return None
        try:
            x, _ = solve_rows(rows, list(rows))
        except ArithmeticError:
            return None
    return _fsc_from_values(problem, nodes, init,
                            {(n, s): (Fraction(0) if s in target else x[(n, s)])
                             for (n, s) in pairs})


def _fsc_from_values(problem, nodes: list[tuple], init: dict[int, int], xv: dict):
    """Return the :class:`FSC` of the nodes reachable from ``init`` with pair values ``xv``.

    Nodes are renumbered in the order of ``xv``'s pairs (then of discovery); target
    observations get one absorbing node each, with value 0 on their class.
    """
    target = problem.target
    obs = problem.obs
    tnode: dict[int, int] = {}
    fnodes: list = []
    remap: dict[int, int] = {}

    def node_id(i):
        j = remap.get(i)
        if j is None:
            j = remap[i] = len(fnodes)
            fnodes.append(None)
        return j

    roots = [obs[bel[0][0]] for _, bel in problem.initial_beliefs if obs[bel[0][0]] in init]
    values = {}
    for (n, s), v in xv.items():
        values[(node_id(n), s)] = v
    for z in roots:
        node_id(init[z])
    # build the node list (reachable nodes only); target observations to absorbing nodes
    order = list(remap)
    k = 0
    while k < len(order):
        n = order[k]
        k += 1
        _, _, nxt = nodes[n]
        for j in nxt.values():
            if j not in remap:
                node_id(j)
                order.append(j)
    acts = [0] * len(fnodes)
    nexts: list[dict[int, int]] = [dict() for _ in fnodes]
    for n, j in list(remap.items()):
        z, a, nxt = nodes[n]
        acts[j] = a
        nexts[j] = {zz: remap[m] for zz, m in nxt.items()}
    # target observations reachable from each node's action: absorbing nodes
    texits: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for n, j in list(remap.items()):
        z, a, nxt = nodes[n]
        got = texits.get((z, a))
        if got is None:
            seen_t: dict[int, int] = {}
            for s in _class(problem, z):
                for t, _ in problem.succ[s].get(a, ()):
                    if t in target and obs[t] not in seen_t:
                        seen_t[obs[t]] = t
            got = texits[(z, a)] = list(seen_t.items())
        for zt, t in got:
            if zt not in nexts[j]:
                if zt not in tnode:
                    tnode[zt] = len(acts)
                    en = problem.enabled(t)
                    acts.append(en[0] if en else 0)
                    nexts.append({zt: tnode[zt]})
                nexts[j][zt] = tnode[zt]
    for zt, j in tnode.items():
        for t in _class(problem, zt):
            values[(j, t)] = Fraction(0)
    initial = {z: remap[init[z]] for z in roots}
    for _, bel in problem.initial_beliefs:  # initial beliefs inside the target
        zt = obs[bel[0][0]]
        if bel[0][0] in target and zt not in initial:
            if zt not in tnode:
                tnode[zt] = len(acts)
                en = problem.enabled(bel[0][0])
                acts.append(en[0] if en else 0)
                nexts.append({zt: tnode[zt]})
            initial[zt] = tnode[zt]
            for t in _class(problem, zt):
                values[(tnode[zt], t)] = Fraction(0)
    return FSC(actions=acts, next=nexts, initial=initial, values=values)


_CLASS_CACHE: dict = {}


def _class(problem, z):
    key = id(problem)
    got = _CLASS_CACHE.get(key)
    if got is None or got[0] is not problem:
        cl: dict[int, list[int]] = {}
        for s in range(problem.n_states):
            cl.setdefault(problem.obs[s], []).append(s)
        got = _CLASS_CACHE[key] = (problem, cl)
    return got[1][z]


def _pos(problem, s):
    return _class(problem, problem.obs[s]).index(s)


def certify_lower(problem, win, m: _Model, corners: dict[int, Fraction], lower: _Lower,
                  deadline: float | None = None):
    """Return an exact :class:`SubSolution` with witnesses (failing points dropped), or None.

    Integer check with one witness point per successor (``lowercert.py``, whose docstring
    gives the argument): each successor is valued by one sawtooth term of a float-chosen
    point, which is ≤ L_saw, so passing implies the check with the full sawtooth. Dropping
    a point lowers those terms, so the points that used it are checked again, until a
    fixpoint. None when the deadline passes first.
    """
    from .lowercert import certify_lower as run

    return run(problem, win, m, corners, lower, deadline)


# ---------------------------------------------------------------------------------------
# The exact closure: a finite belief MDP gives lower = upper.

def _from_closed(problem, win, it, corners):
    """Return (SubSolution, FSC) from the paper's exact closure (``it.closed``) or None."""
    from .beliefs import as_fractions
    from .chain import solve_rows

    dag, cl = it.dag, it.closed
    target = problem.target
    points = []
    for i, v in cl.value.items():
        points.append((as_fractions(dag.nodes[i]), v))
    sub = SubSolution(corners=dict(corners), points=points)
    # the stationary policy as a controller: node = belief
    nodes = sorted(cl.value)
    nid = {i: k for k, i in enumerate(nodes)}
    acts, nexts = [], []
    tnode: dict[int, int] = {}
    for i in nodes:
        a = cl.policy[i]
        nx = {}
        for act, _, live, tgt in dag.edges[i]:
            if act == a:
                for _, j in live:
                    nx[problem.obs[dag.nodes[j][0]]] = nid[j]
                for _, j in tgt:
                    zt = problem.obs[dag.nodes[j][0]]
                    nx[zt] = -1 - zt
        acts.append(a)
        nexts.append(nx)
    for k, nx in enumerate(nexts):
        for zt, j in list(nx.items()):
            if j < 0:
                if zt not in tnode:
                    tnode[zt] = len(acts)
                    s0 = _class(problem, zt)[0]
                    en = problem.enabled(s0)
                    acts.append(en[0] if en else 0)
                    nexts.append({zt: len(acts) - 1})
                nx[zt] = tnode[zt]
    initial = {}
    pairs = []
    seen = set()
    for pz, b in problem.initial_beliefs:
        z = problem.obs[b[0][0]]
        from .beliefs import canonical

        i = dag.index.get(canonical(b))
        if i is None or i not in nid:
            if z in {problem.obs[t] for t in target}:
                continue
            return None
        initial[z] = nid[i]
        for s, _ in b:
            if (nid[i], s) not in seen:
                seen.add((nid[i], s))
                pairs.append((nid[i], s))
    rows = {}
    k = 0
    while k < len(pairs):
        n, s = pairs[k]
        k += 1
        if s in target:
            continue
        a = acts[n]
        if a not in problem.succ[s]:
            return None
        dist = []
        for t, q in problem.succ[s][a]:
            if t in target:
                continue
            j = nexts[n].get(problem.obs[t])
            if j is None:
                return None
            dist.append(((j, t), q))
            if (j, t) not in seen:
                seen.add((j, t))
                pairs.append((j, t))
        rows[(n, s)] = (problem.cost[s][a], tuple(dist))
    try:
        x, _ = solve_rows(rows, list(rows))
    except ArithmeticError:
        return None
    values = {(n, s): (Fraction(0) if s in target else x[(n, s)]) for n, s in pairs}
    for zt, j in tnode.items():
        for t in _class(problem, zt):
            values[(j, t)] = Fraction(0)
    fsc = FSC(actions=acts, next=nexts, initial=initial, values=values)
    return sub, fsc


def _from_dag(problem, it, corners) -> SubSolution | None:
    """Return Algorithm 1's finite-horizon values as a verified sub-solution, or None.

    Each expanded non-target node b of the DAG becomes the point (b, V_r(b)) with r its
    largest remaining horizon (its smallest depth d, r = k − d). V_r = min_a [c + Σ_z P(z)·
    V_{r−1}(b^{a,z})] and V is non-decreasing in r (V_0 = 0, B monotone, costs ≥ 0), so every
    child's own point (horizon ≥ r − 1), or Lc ≥ 0 = V_0 for a leaf, values it at least as
    high: the point passes the check with its children as witnesses. The check is made
    exactly anyway (:func:`_check_points`; failing points dropped to a fixpoint), so the
    claim never rests on the monotonicity argument. The certificate then needs no DAG
    (and the state-level Win, which cannot carry one, gets T_k too). None when the
    values do not beat the corners at the roots.
    """
    from .beliefs import as_fractions

    dag = it.dag
    if it.terminal != "zero" or dag.k == 0:
        return None
    D, L, k = dag.D, dag.L, dag.k
    tot = {}
    val: dict[int, Fraction] = {}
    for d in range(k):  # layers 0..k−1 are expanded; the first depth has the largest r
        r = k - d
        vr = dag.vals[r]
        for i in dag.layers[d]:
            if i not in val:
                w = tot[i] = sum(dag.nodes[i][1::2])
                val[i] = Fraction(vr[i][0], D ** r * L * w)
    keep = _check_points(problem, dag, val, tot, corners)
    if not keep:
        return None
    ids = {i: n for n, i in enumerate(sorted(keep))}
    points, wit = [], []
    for i in sorted(keep):
        points.append((as_fractions(dag.nodes[i]), keep[i]))
        wi = {}
        for a, _c, live, _t in dag.edges[i]:
            for _g, j in live:
                if j in ids:
                    wi[(a, problem.obs[dag.nodes[j][0]])] = ids[j]
        wit.append(wi)
    return SubSolution(corners=dict(corners), points=points, witness=wit)


def _check_points(problem, dag, val: dict, tot: dict, corners) -> dict:
    """Return the points {node: value} of ``val`` that pass v ≤ min_a [c(b,a) + Σ_z P(z)·
    max(Lc(b'), v')] exactly (v' the successor's own point, absent: Lc), dropping failing
    points and points not above Lc until none fails."""
    D, L = dag.D, dag.L

    def lc(i):
        key = dag.nodes[i]
        return Fraction(sum(x * corners.get(s, 0) for s, x in zip(key[0::2], key[1::2])),
                        sum(key[1::2]))

    base = {i: lc(i) for i in val}  # Lc of every belief met (leaves added as they come)
    keep = {i: v for i, v in val.items() if v > base[i]}
    changed = True
    while changed:
        changed = False
        for i in list(keep):
            v, w = keep[i], tot[i]
            for _a, c, live, _t in dag.edges[i]:
                rhs = Fraction(c, L * w)
                for g, j in live:
                    vj = keep.get(j)
                    if vj is None:
                        vj = base.get(j)
                    if vj is None:  # a leaf (depth k): first met here
                        vj = base[j] = lc(j)
                    rhs += Fraction(g * sum(dag.nodes[j][1::2]), D * w) * vj
                if rhs < v:
                    del keep[i]
                    changed = True
                    break
    return keep


def _verify_closed(problem, it, sub: SubSolution) -> bool:
    """Check the closure's sub-solution exactly, each successor valued by its own point.

    Every successor b' of a closed belief is itself a point with value v', so
    L_saw(b') ≥ max(Lc(b'), v') (λ = 1 for its own point); v ≤ min_a [c + Σ P·that]
    implies the sub-solution inequality with the full sawtooth. O(edges).
    """
    dag, cl = it.dag, it.closed
    D, L = dag.D, dag.L
    corners = sub.corners
    val = {}
    for i, v in cl.value.items():
        key = dag.nodes[i]
        w = sum(key[1::2])
        lc = Fraction(sum(x * corners.get(s, 0) for s, x in zip(key[0::2], key[1::2])), w)
        val[i] = max(lc, v)
    for i, v in cl.value.items():
        w = sum(dag.nodes[i][1::2])
        for _a, c, live, _t in dag.edges[i]:
            rhs = Fraction(c, L * w)
            for g, j in live:
                if j not in val:
                    return False
                rhs += Fraction(g * sum(dag.nodes[j][1::2]), D * w) * val[j]
            if rhs < v:
                return False
    return True


def verify_fib(problem, win, sub: SubSolution) -> bool:
    """Whether ``sub.fib`` passes the FIB check of ``evidence.py`` (Fractions, every
    enabled action at every non-target state of a winning support; listed states keyed
    by exactly their enabled actions, none of them a target)."""
    fib = sub.fib or {}
    target = problem.target
    if any(s in target or tuple(sorted(r)) != problem.enabled(s) for s, r in fib.items()):
        return False

    def alpha(t, a):
        r = fib.get(t)
        return r[a] if r is not None else Fraction(sub.corners.get(t, 0))

    for s in _winning_states(win, target):
        for a in problem.enabled(s):
            groups: dict = {}
            for t, p in problem.succ[s][a]:
                if t not in target:
                    groups.setdefault(problem.obs[t], []).append((t, p))
            rhs = Fraction(problem.cost[s][a])
            for z, ts in groups.items():
                rhs += min(sum((p * alpha(t, b) for t, p in ts), Fraction(0))
                           for b in problem.enabled(ts[0][0]))
            if alpha(s, a) > rhs:
                return False
    return True


def verify_subsolution(problem, win, sub: SubSolution) -> list[int]:
    """Return the indices of points failing v ≤ min_{a∈Allow} [c + Σ P·L_saw] (exact, full
    L_saw; with ``sub.fib``: max(L_saw, L_FIB), and -1 first when the FIB check fails)."""
    from .beliefs import IntModel, canonical

    im = IntModel(problem)
    bad = [] if not sub.fib or verify_fib(problem, win, sub) else [-1]
    for i, (bel, v) in enumerate(sub.points):
        key = canonical(bel.items())
        u = frozenset(bel)
        tot = sum(key[1::2])
        for a in win.allow[u]:
            c, live, _ = im.compiled(key[0::2], a)(key)
            rhs = Fraction(c, im.L * tot)
            for g, ck in live:
                from .beliefs import as_fractions

                rhs += Fraction(g * sum(ck[1::2]), im.D * tot) * sub.value(as_fractions(ck))
            if rhs < v:
                bad.append(i)
                break
    return bad


# ---------------------------------------------------------------------------------------

def _crit(eps: Fraction, mode: str, lo, hi) -> str | None:
    if hi == math.inf:
        return None
    if lo == hi:
        return "lower = upper"
    if mode == "add" and hi - lo <= eps:
        return "upper − lower ≤ ε (add)"
    if mode == "mult" and hi - lo <= eps * lo:
        return "upper − lower ≤ ε·lower (mult)"
    return None


def _anchor_bottom(m: _Model, bottom: _Bottom, fv: np.ndarray, roots: list, stats: dict,
                   adead: float | None, hard: float | None = None) -> None:
    """Add the belief-anchor bottom controller (``bottom.anchor_controller``) when it is
    built in time; its fixed (fallback) nodes are the class controller's full-class nodes."""
    from .bottom import anchor_controller, preload_anchor

    t0 = time.monotonic()
    up = bottom.upper
    fixed = {}
    for u, i in bottom.node_of.items():
        z, _, _ = up.nodes[i]
        al, bad = up.alpha[i]
        if len(u) == len(m.cls[z]) and not bad.any() and z not in fixed:
            fixed[z] = (i, al)
    # the pair budget: larger anchor sets track beliefs better but fit fewer improvement
    # rounds in the share (Hallway2 at 150 s: 120 000 pairs gave 236, 60 000 at 50 s 112;
    # noisy Hallway2, file start, rounds to the end: 60 000 pairs settle at 31.40 after
    # 31 CPU s, 120 000 at 29.63 after 197 CPU s at d1e9058^), so the larger one from ANCHOR_LONG
    # seconds of hard share on (none by default)
    budget = 60_000
    if (hard is None and math.isfinite(ANCHOR_LONG)) or (
            hard is not None and hard - time.monotonic() >= ANCHOR_LONG):
        budget = 120_000
    try:
        ctl = anchor_controller(m, fv, adead, fixed, [(b.z, b.x) for _, b in roots],
                                max_pairs=budget, hard=hard, **ANCHOR_OPTS)
    except RuntimeError:
        ctl = None
    before = sum(up.best(b)[0] for _, b in roots)
    if ctl is not None and ctl.stats.get("root", math.inf) >= before:
        stats["bottom"].append({"kind": "anchor (unused: not better at the roots)",
                                "root": ctl.stats.get("root"), "before": before,
                                "seconds": round(time.monotonic() - t0, 3)})
    elif ctl is not None:
        preload_anchor(bottom, ctl)
        stats["bottom"].append({"kind": "anchor", "nodes": ctl.nnode, "budget": budget,
                                "seconds": round(time.monotonic() - t0, 3),
                                **{k: v for k, v in ctl.stats.items() if k != "seconds"}})


def _improve_share(share: float, ist: dict) -> float:
    """The next share of a chunk's time for ``improve_fsc`` after a call with stats
    ``ist``: a call that took over a second and changed no node gives the next one a
    quarter of its share (down to IMPROVE_SHARE/64; on RockSample[5,7] every call changed
    nothing, 11 % of a 120 s run); one that changed nodes restores IMPROVE_SHARE."""
    if ist.get("changed"):
        return IMPROVE_SHARE
    if ist.get("seconds", 0.0) > 1.0:
        return max(IMPROVE_SHARE / 64, 0.25 * share)
    return share


def bounds(problem, win, epsilon: Fraction, mode: str = "mult", time_limit: float | None = None,
           progress=None, start: float | None = None, closure: bool = True,
           closure_beliefs: int = 20000, max_depth: int = 250, jobs: int = 1) -> BoundsResult:
    """Compute certified [lower, upper] on optCost with the point-based search (module doc).

    ``jobs`` > 1: stage 2 forks jobs − 1 processes that search for lower points only and
    exchange points with this one about once a second (``parallel.py``)."""
    from .iteration import algorithm1

    start = time.monotonic() if start is None else start
    deadline = None if time_limit is None else start + time_limit
    history: list = []
    stats: dict = {}

    def stage(msg: str, lo=0.0, hi=math.inf) -> None:
        """A stage's progress message with the certified bounds so far (no new bounds)."""
        if progress is not None:
            progress(BoundsStep(0, float(lo), float(hi), time.monotonic() - start,
                                certified=True, stage=msg))

    m = _Model(problem, win)
    good = _winning_states(win, problem.target)
    stage("corners: the fully observable values")
    fv = _float_corners(problem, good, 5.0 if deadline is None else
                        max(0.1, min(5.0, 0.1 * (deadline - time.monotonic()))))
    corners, _h = exact_corners(problem, win, fv)
    stats["t_corners"] = round(time.monotonic() - start, 3)
    fv = np.array([float(corners.get(s, 0)) for s in range(problem.n_states)])
    stage("lower: the fast informed bound")
    fib = _fib(problem, win, m, fv, corners, 5.0 if deadline is None else max(
        0.1, min(5.0, 0.1 * (deadline - time.monotonic())))) if FIB else None
    stats["t_fib"] = round(time.monotonic() - start, 3)
    base_sub = SubSolution(corners=dict(corners), points=[], fib=fib[0] if fib else None)
    best_lower = sum((pz * base_sub.value(dict(b)) for pz, b in problem.initial_beliefs),
                     Fraction(0))
    best_sub = base_sub
    best_upper: Fraction | float = math.inf
    best_fsc = None
    reason = "criterion met"

    def report(k, lo, hi, cert, npts=0, nn=0):
        st = BoundsStep(k, float(lo), float(hi) if hi != math.inf else math.inf,
                        time.monotonic() - start, npts, nn, cert)
        history.append(st)
        if progress is not None:
            progress(st)

    # The product lattice (symbolic/lattice.py), where it applies: a lower bound of its own.
    lattice = None
    if LATTICE:
        from .lattice import lattice_bound

        ldl = None if deadline is None else time.monotonic() + LATTICE_SHARE * max(
            0.0, deadline - time.monotonic())
        try:
            lattice, lst = lattice_bound(problem, win, corners, ldl, progress=lambda msg:
                                         stage(msg, best_lower, best_upper))
            stats["lattice"] = lst
        except KeyboardInterrupt:
            reason = "interrupted"  # (the corner bound stands; nothing else is searched)
        if lattice is not None and lattice.points:
            base_sub.lattice = lattice
            best_lower = max(best_lower, sum((pz * base_sub.value(dict(b))
                                              for pz, b in problem.initial_beliefs), Fraction(0)))
            report(0, best_lower, best_upper, True)
        else:
            lattice = None
    stats["t_lattice"] = round(time.monotonic() - start, 3)

    # Exact closure when the belief MDP is finite and small.
    try:
        if not closure or _win_size(win) > 5000 or reason == "interrupted":
            raise _Stop  # the exact σ_allow chain (needed by Algorithm 1) would be too big
        from .chain import solve_chain

        cdl = None if deadline is None else time.monotonic() + 0.1 * max(
            0.0, deadline - time.monotonic())
        try:
            chain = solve_chain(problem, win, deadline=cdl)
        except TimeoutError:
            raise _Stop from None
        budget = 10.0 if deadline is None else max(
            0.1, min(10.0, 0.1 * (deadline - time.monotonic())))
        it = algorithm1(problem, win, chain, Fraction(0), mode, time_limit=budget,
                        max_beliefs=closure_beliefs, start=time.monotonic())
        stats["closure_k"] = it.history[-1].k if it.history else 0
        if it.upper < best_upper:
            best_upper = it.upper  # σ*_k's exact value: its evidence is the DAG + chain
            stats["sigma_k"] = (it, chain)
        if it.closed is not None:
            got = _from_closed(problem, win, it, corners)
            if got is not None:
                sub, fsc = got
                sub.lattice = lattice
                if _verify_closed(problem, it, sub):
                    lo = sum((pz * sub.value(dict(b)) for pz, b in problem.initial_beliefs),
                             Fraction(0))
                    hi = fsc.upper(problem)
                    if lo > best_lower:
                        best_lower, best_sub = lo, sub
                    if hi <= best_upper:
                        best_upper, best_fsc = hi, fsc
                    report(0, best_lower, best_upper, True, len(sub.points), len(fsc.actions))
                    if best_lower == best_upper:
                        return BoundsResult(best_lower, best_upper, best_fsc, best_sub,
                                            history, True,
                                            "finite belief MDP solved exactly: lower = upper",
                                            "exact", 0, stats)
        # (after the closure: a closed DAG can be large, and its exact solution is better)
        tk = it.history[-1].T if it.history else Fraction(0)  # (it.lower: maybe closed)
        if tk > best_lower:
            sub = _from_dag(problem, it, corners)  # T_k's DAG as points (no DAG in the cert)
            if sub is not None:
                sub.fib = base_sub.fib
                sub.lattice = lattice
                lo = sum((pz * sub.value(dict(b)) for pz, b in problem.initial_beliefs),
                         Fraction(0))
                if lo > best_lower:
                    best_lower, best_sub = lo, sub
        if stats.get("sigma_k") or best_sub is not base_sub:  # Algorithm 1 may meet ε
            report(0, best_lower, best_upper, True)
            crit = _crit(epsilon, mode, best_lower, best_upper)
            if crit is not None:
                return BoundsResult(best_lower, best_upper, best_fsc, best_sub, history,
                                    True, crit, "exact" if best_lower == best_upper
                                    else "criterion met", 0, stats)
    except KeyboardInterrupt:
        reason = "interrupted"
    except (RuntimeError, _Stop):
        pass
    # The support-based continuation (bottom nodes): a proper support controller over the
    # supports reachable under Allow (vectorised, bottom.py), else built lazily per support.
    # Two bottom controllers when they apply: the class controller (one node cycle per
    # observation class, product chain on states: cheap) and the support controller
    # (nodes per winning support reachable under Allow: better values, bounded time).
    from .bottom import class_supports, preload_arrays, support_controller

    def left():
        return math.inf if deadline is None else max(0.0, deadline - time.monotonic())

    stats["t_closure"] = round(time.monotonic() - start, 3)
    upper = _Upper(m)
    bottom = _Bottom(m, win, upper, fv)
    upper.bottom = bottom
    stats["bottom"] = []
    lower = _Lower(m, fv, fib[1] if fib else None)
    lower.fib_exact = fib[0] if fib else None  # the lower check's FIB (lowercert.py)
    search = _Search(problem, win, m, lower, upper, float(epsilon), mode, max_depth)
    search.lo_floor = float(best_lower)  # (the lattice's, when it beats the sawtooth)
    # class controller, then the belief-anchor controller (bottom.anchor_controller: follows
    # the belief through anchors, falls back to the class controller's nodes; only when the
    # class controller exists), then the support controller — with a short share once the
    # anchor controller is in (on the noisy Hallway its ~4000 support nodes are worth ~700
    # against the anchors' ~17 and took 15 s of a 50 s limit before the search could start)
    def kind_of(kind: str, share: float) -> bool:
        """Build the class or support controller within ``share`` seconds; True if it came."""
        stage(f"upper: the {kind} controller", best_lower, best_upper)
        t_sup = time.monotonic()
        sdead = None if deadline is None else t_sup + share
        try:
            if kind == "class":
                sup = class_supports(m, win)
            elif getattr(win, "state_level", False) and stats["bottom"]:
                sup = None  # state-level Win: supports are not listed; the class one suffices
            else:
                sup = _allowed_supports(m, win, sdead)
            got = None if sup is None else support_controller(m, win, sup, fv, sdead)
        except RuntimeError:
            got = None
        if got is None:
            return False
        preload_arrays(bottom, *got)
        stats["bottom"].append({
            "kind": kind, "supports": len(got[0].sup), "nodes": got[1].nnode,
            "pairs": got[1].npair, "cycling": int(sum(1 for c in got[1].ctrl if len(c) > 1)),
            "seconds": round(time.monotonic() - t_sup, 3)})
        return True

    anchored = False
    if kind_of("class", min(0.2 * left(), max(0.05 * left(), 5.0))) and ANCHOR:
        now = time.monotonic()
        stage("upper: the belief-anchor controller"
              + ("" if deadline is None else f" (at most {0.4 * left():.0f} s)"),
              best_lower, best_upper)
        _anchor_bottom(m, bottom, fv, search.roots, stats,
                       None if deadline is None else now + 0.2 * left(),
                       None if deadline is None else now + 0.4 * left())
        anchored = any(b["kind"] == "anchor" for b in stats["bottom"])
    kind_of("support", min(0.05 * left(), 3.0) if anchored
            else min(0.2 * left(), 10.0 + 0.05 * left()))
    stats["t_bottom"] = round(time.monotonic() - start, 3)

    # the measured cost of the exact checks: "upper": (s, nodes), "lower": [(s, points)]
    # of the checks with points, "lower0": s with no points. With a time limit the search
    # stops when the predicted cost of certifying what it has would reach the deadline.
    ccost: dict = {"lower": []}
    rows_checked = 0  # lower.rows at the last lower check
    from .bottom import PairCache

    ucache = PairCache()  # the upper checks' chain rows, re-used for unchanged nodes

    def est_upper() -> float:
        t_u, n_u = ccost.get("upper", (0.0, 0))
        return 1.3 * t_u * max(1.0, len(upper.nodes) / max(1, n_u)) + 0.25

    def est_lower() -> float:
        """Predicted seconds of the lower check for the current points. A check re-checks
        only the points added or raised since the last one (``lowercert``'s memo; the
        others cost ~20 µs each), so: the changes since the last check (``lower.rows``
        counts them) at the last check's seconds per change, ×2, plus the fixed part."""
        t0l = ccost.get("lower0", 0.0)
        ms = ccost["lower"]
        n = lower.count
        if not ms:
            return 1.3 * (t0l + 0.02 * n)  # no measurement yet: a guess of 20 ms a point
        t2, w2 = ms[-1]
        per = max(0.0, t2 - t0l) / max(1, w2)
        # the changes cost ``per`` each, doubled (a check that misses the deadline
        # certifies nothing: on the loaded 2-core machine the ×1.3 margin lost the whole
        # last check of a noisy-Hallway run)
        return 1.2 * t0l + 2.0 * per * max(0, lower.rows - rows_checked) + 4e-5 * n + 0.5

    def certify(udead, ldead, with_lower=True):
        """Certify the current controller (until ``udead``) and, unless ``with_lower`` is
        False, the points (until ``ldead``)."""
        nonlocal best_lower, best_upper, best_fsc, best_sub, rows_checked
        init = {}
        for _, b in search.roots:
            v, j = upper.best(b)
            if j >= 0:
                init[b.z] = j
        t0 = time.monotonic()
        nn, npts, rows = len(upper.nodes), lower.count, lower.rows
        if len(init) == len(search.roots):
            fsc = certify_upper(problem, upper.nodes, upper.alpha, init, m, udead, ucache)
            if fsc is not None:
                hi = fsc.upper(problem)
                if hi < best_upper:
                    best_upper, best_fsc = hi, fsc
        t1 = time.monotonic()
        ccost["upper"] = (t1 - t0, nn)
        sub = None
        if with_lower:
            sub = certify_lower(problem, win, m, corners, lower, ldead)
            if sub is not None:
                sub.lattice = lattice
            t2 = time.monotonic()
            if npts == 0:
                ccost["lower0"] = t2 - t1
            else:  # (a timed-out check: its time is a lower bound on the cost)
                ccost["lower"].append((t2 - t1, rows - rows_checked))
            if sub is not None:  # (a check that timed out leaves no memo)
                rows_checked = rows
        t2 = time.monotonic()
        stats.setdefault("certify", []).append((round(t1 - t0, 3), round(t2 - t1, 3),
                                                npts if with_lower else 0, nn))
        stats["upper_rows"] = dict(ucache.stats)
        if sub is not None:
            lo = sum((pz * sub.value(dict(b)) for pz, b in problem.initial_beliefs), Fraction(0))
            if lo > best_lower:
                best_lower, best_sub = lo, sub
        report(search.trials, best_lower, best_upper, True, len(best_sub.points),
               len(best_fsc.actions) if best_fsc else 0)

    # first certification: the bottom controller's upper bound, before any search. The
    # lower check without points gives the corner bound (already best_lower); it is made
    # for its fixed cost (building the integer model), measured for the schedule, unless
    # less than 2 s are left
    if deadline is None:
        certify(None, None)
    else:
        certify(time.monotonic() + 0.5 * left(), deadline, left() > 2.0)
    stats["t_first_trial"] = round(time.monotonic() - start, 3)
    pool = None
    if jobs > 1 and search.floor_dominates():
        # the workers search lower points only, and the lattice's bound is above the
        # sawtooth's: their points would not move the bound but cost lower checks
        stats["workers"] = "not started: the lattice's lower bound is above the sawtooth's"
    elif jobs > 1 and (deadline is None or left() > 1.0):
        from .parallel import Pool

        try:
            pool = Pool(search, jobs, deadline)
            search.poll = pool.exchange
        except (ValueError, OSError) as e:  # no 'fork' on this platform, or out of processes
            stats["workers"] = f"not started: {e}"

    def stop_pool(drain: bool = True) -> None:
        """Take the workers' last points (``drain``), stop and join them (once)."""
        nonlocal pool
        if pool is None:
            return
        p, pool = pool, None
        search.poll = None
        try:
            p.stop() if drain else p.close()
        finally:
            stats["workers"] = p.stats()

    goal = 0.5
    chunk = 20.0
    imp_share = IMPROVE_SHARE  # of a chunk's time for improve_fsc after it
    lower_done = False  # with a time limit: the last lower check has been made
    try:
        while True:
            crit = _crit(epsilon, mode, best_lower, best_upper)
            if crit is not None:
                return BoundsResult(best_lower, best_upper, best_fsc, best_sub, history, True,
                                    crit, "criterion met", search.trials, stats)
            if reason == "interrupted":
                break
            now = time.monotonic()
            if deadline is not None and now + (est_upper() if lower_done else
                                               est_upper() + est_lower()) + 0.5 > deadline:
                if lower_done or now + est_upper() + 1.0 > deadline:
                    reason = "time limit"
                    break
                lower_done = True  # no time for another lower check: improve the upper one
                search.upper_only = True
                stop_pool(False)
            # search in growing chunks, certifying after each (anytime certified bounds).
            # With a time limit: the first chunk is short (a fifth of what is left, so the
            # first check measures the cost of certifying), and a chunk stops once the
            # predicted cost of certifying its points would pass the deadline (that
            # chunk's lower check is the last one; the time left after it goes to the
            # search for the upper bound, checked alone)
            if deadline is None:
                sdl = now + chunk
            elif lower_done:
                sdl = deadline - est_upper() - 0.5
            elif not ccost["lower"]:
                sdl = min(now + chunk, now + 0.2 * (deadline - now))
            else:
                sdl = min(now + chunk, now + 0.75 * (deadline - now))
            chunk *= 2
            t0 = search.trials
            last = False
            while True:
                t_run = time.monotonic()
                step = sdl if deadline is None else min(
                    sdl, t_run + max(0.25, min(2.0, 0.05 * (deadline - t_run))))
                search.run(step, progress, start, goal)
                now2 = time.monotonic()
                if deadline is not None and not lower_done and (
                        now2 + est_upper() + est_lower() + 0.5 > deadline):
                    # measured cost: this is the last lower check; a guess only: end the
                    # chunk and measure (the check may still use up to the deadline)
                    last = bool(ccost["lower"])
                    if last:
                        stop_pool()  # their last points go into this last lower check
                    break
                if now2 >= sdl or now2 < step:  # chunk over, or the float goal is met
                    break
                if deadline is not None and lower_done and now2 + est_upper() + 0.5 > deadline:
                    break  # the nodes added since sdl was set make the upper check longer
            # policy iteration on the search nodes: half the chunk's time, and at most
            # half of what is left once the certification is paid for
            t1 = time.monotonic()
            idl = t1 + imp_share * max(0.0, sdl - now)
            if deadline is not None:
                idl = min(idl, t1 + 0.5 * max(0.0, deadline - t1 - est_upper() - (
                    0.0 if lower_done else est_lower())))
            ist = improve_fsc(m, win, upper, search.roots, idl)
            ist["seconds"] = round(time.monotonic() - t1, 3)
            stats.setdefault("improve", []).append(ist)
            imp_share = _improve_share(imp_share, ist)
            if deadline is None:
                t2 = time.monotonic()
                cd = t2 + max(30.0, chunk / 2)
                certify(t2 + 0.5 * (cd - t2), max(cd, t2 + 30))  # the lower check: its own 30 s
            else:
                certify(deadline, deadline, not lower_done)
            if last:
                lower_done = search.upper_only = True
            stats["search_cpu"] = search.cpu_stats()
            if search.trials == t0 and (deadline is None or time.monotonic() < sdl):
                goal *= 0.5  # float target met but the exact one not: tighten
                if goal < 1e-6:
                    reason = "no progress"
                    break
    except KeyboardInterrupt:
        reason = "interrupted"
        _certify_on_interrupt(progress, stop_pool, certify)
    finally:
        stop_pool(False)
    crit = _crit(epsilon, mode, best_lower, best_upper)
    return BoundsResult(best_lower, best_upper, best_fsc, best_sub, history, crit is not None,
                        crit, reason if crit is None else "criterion met", search.trials, stats)


INTERRUPT_CHECK_S = 60.0  # Ctrl-C: the exact checks of what was found get this long


def _certify_on_interrupt(progress, stop_pool, certify) -> None:
    """Ctrl-C during the search: certify what it found since the last check (a chunk
    without a time limit can be minutes of search), within INTERRUPT_CHECK_S seconds; a
    second Ctrl-C stops at once. The checks are exact, so whatever state the interrupt
    left the float search in, only what passes them is claimed; a check that fails to
    run leaves the bounds certified before."""
    note = getattr(progress, "note", None)
    try:
        if note is not None:
            note("interrupted: certifying the bounds found so far "
                 f"(at most {INTERRUPT_CHECK_S:g} s; Ctrl-C again to stop now)")
        stop_pool(True)
        t = time.monotonic()
        certify(t + INTERRUPT_CHECK_S / 3, t + INTERRUPT_CHECK_S)
    except KeyboardInterrupt:
        pass
    except Exception:  # noqa: BLE001  (an interrupted search may be mid-update: keep the last bounds)
        pass


def solve_result(result_cls, problem, win, eps: Fraction, mode: str, time_limit, progress,
                 start: float, base: dict, jobs: int = 1):
    """Run :func:`bounds` and wrap it as ``api.SolveResult`` (plus ``fsc``, ``subsolution``)."""
    res = bounds(problem, win, eps, mode, time_limit=time_limit, progress=progress,
                 start=start, jobs=jobs)
    out = result_cls(lower=res.lower, upper=res.upper, almost_sure=True,
                     certified=res.certified, reason=res.reason, criterion=res.criterion,
                     history=res.history, seconds=time.monotonic() - start, **base)
    out.fsc = res.fsc
    out.subsolution = res.subsolution
    out.bounds = res
    if "sigma_k" in res.stats:  # an upper bound from σ*_k is proven by upper_dag + chain
        out.iteration, out.chain = res.stats.pop("sigma_k")
    return out
