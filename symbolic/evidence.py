"""Evidence for the bounds beyond the paper (DESIGN §6): an FSC for upper, a sub-solution for lower.

Both are plain data, exact (``Fraction``), produced by the search (``symbolic/bounds.py``)
and written into certificates by ``symbolic/certificate.py``; ``checker/`` re-checks them
from the JSON alone. States and observations are indices of the :class:`Problem`
(refined observations); the writer turns them into valuation/observation names.

**Upper bound = a finite-state controller (FSC).** Node ``n`` plays ``actions[n]``; after
observing ``z`` it moves to ``next[n][z]``; the play starts in ``initial[z0]`` for the
initial refined observation ``z0``. The product G×σ is a finite Markov chain on pairs
``(n, s)``. If ``x ≥ 0`` satisfies, on every pair reachable from the initial pairs,

    x(n, s) = 0                                             if s ∈ T
    x(n, s) ≥ c(s, a_n) + Σ_t δ(s, a_n)(t) · x(next[n][O(t)], t)   otherwise,

and from every reachable pair some path reaches T (graph check; implied when all costs
outside T are ≥ 1), then σ reaches T almost surely and Val(σ)(b0) ≤ Σ_s b0(s) x(n0, s):
``upper``. Every action must be enabled in the pair's state, and ``next[n][z]`` must exist
for every observation that can follow.

**Lower bound = a sub-solution.** ``corners[s]`` (missing: 0; must be 0 on target states)
give the linear function Lc(b) = Σ_s b(s)·corners[s]; ``points`` are pairs (b_i, v_i) whose
supports avoid T. Let L be the *concave hull* of the points and corners,

    L(b) = max { Σ_j μ_j v_j  :  Σ_j μ_j b_j = b, μ ≥ 0 }      (j over points and corners e_s),

and L_saw ≤ L its cheap sawtooth under-approximation (one point plus corners):

    L_saw(b) = max( Lc(b), max_i  Lc(b) + λ_i(b) · (v_i − Lc(b_i)) ),  λ_i(b) = min_{s∈supp b_i} b(s)/b_i(s).

The check, at every point and at every corner e_s of a state in a winning support:

    v ≤ min_{a ∈ A(supp b)} [ c(b, a) + Σ_z P(z | b, a) · L_saw(b^{a,z}) ]

where A(V) ⊇ Allow(V) (exact for reachable supports, whose Win status the certificate
proves; for other supports, drop only actions leading to a superset of a proven-losing
support). Since L_saw ≤ L this gives v ≤ (B_A L)(b). L is concave and its homogeneous
extension superadditive, and A(supp b) ⊆ A(supp b_j) whenever supp b_j ⊆ supp b, so
L ≤ B_A L holds everywhere. L is bounded and 0 on target beliefs, so for an optimal
almost-sure σ* (which plays only allowed actions, paper §4.2): L ≤ B^n L ≤
E_σ*[cost of n steps] + max(v)·P_σ*(T not reached in n steps) → optCost. Hence
``lower`` = L_saw(b0) ≤ L(b0) ≤ optCost. (A sawtooth L itself is not concave, which is
why the argument goes through the hull.)

**Fast informed bound (optional ``fib``).** ``fib[s][a]`` = α_a(s) for some non-target
states s, keyed by exactly the actions En(s) enabled in s; every other non-target state
has α_a(s) = corners[s] for all a, target states α = 0. L_FIB(b) = min_{a ∈ En(b)} b·α_a
(En is the same on an observation class, where every belief lives). The check, at every
state s of a winning support and every a ∈ A({s}):

    α_a(s) ≤ c(s, a) + Σ_z min_{a' ∈ En(z)} Σ_{t ∈ z, t ∉ T} δ(s, a, t)·α_{a'}(t).

With it, L is redefined as the concave hull G of the points, the corners and the graph of
L_FIB (generators (y, L_FIB(y)) for every belief y), and the point check may value a
successor by max(L_saw, L_FIB) ≤ G. G ≤ B_A G at every belief b with a winning support:
b = Σ μ_j b_j over generators with supp b_j ⊆ supp b (so only states of winning supports,
Win being closed under subsets); points and corners as before; an FIB generator y and
any a ∈ A(supp y) ⊆ A({s}) (s ∈ supp y) give, summing the check over s with weights y(s)
and moving the min outside the sum,
L_FIB(y) ≤ y·α_a ≤ c(y, a) + Σ_z min_{a'} Σ_s y(s)·Σ_{t∈z} δ(s,a,t)·α_{a'}(t)
= c(y, a) + Σ_z P(z | y, a)·L_FIB(y^{a,z}) ≤ (B_A G)(y) before the min over a. States
outside winning supports keep whatever α they have (H from the corners): they occur
only in right-hand sides, where a larger value is harmless, and G stays bounded (every
α is finite) and 0 on target beliefs. Hence ``lower`` = max(L_saw, L_FIB)(b0) ≤ optCost.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction


@dataclass
class FSC:
    """A deterministic finite-state controller with an exact value vector on its product chain."""

    actions: list[int]  # node -> action index
    next: list[dict[int, int]]  # node -> {refined observation: node}
    initial: dict[int, int]  # initial refined observation -> node
    values: dict[tuple[int, int], Fraction] = field(default_factory=dict)  # (node, state) -> x

    def upper(self, problem) -> Fraction:
        """Return Σ_z P(z) Σ_s b_z(s) x(initial[z], s) (the claimed upper bound)."""
        total = Fraction(0)
        for mass, belief in problem.initial_beliefs:
            z = problem.obs[belief[0][0]]
            n = self.initial[z]
            total += mass * sum(p * self.values[(n, s)] for s, p in belief)
        return total


@dataclass
class SubSolution:
    """Corner values and belief points whose sawtooth interpolation is a sub-solution.

    ``witness[i][(a, z)] = j`` names the one point whose sawtooth term values the
    successor b_i^{a,z} in the check at point i: L_j(b') = Lc(b') + max(0, λ_j(b')·(v_j −
    Lc(b_j))) ≤ L_saw(b'). A missing entry values that successor by Lc(b') ≤ L_saw(b').
    Both are lower bounds of L_saw, so a point that passes with them passes the check of
    the module docstring; the checker then needs one interpolation per successor.
    """

    corners: dict[int, Fraction]  # state -> corner value (missing: 0)
    points: list[tuple[dict[int, Fraction], Fraction]]  # (belief, value)
    # Optional, aligned with points: {(action, refined observation): point index j} (see
    # the class docstring); None: every successor is valued by the full sawtooth.
    witness: list[dict[tuple[int, int], int]] | None = None
    # Optional fast informed bound (module docstring): {state: {action: α_a(s)}}; a
    # witness entry FIB (= -1) values its successor by max(Lc, L_FIB) ≤ max(L_saw, L_FIB).
    fib: dict[int, dict[int, Fraction]] | None = None
    # Optional product lattice (symbolic/lattice.py): L = max(L_saw, L_FIB, L_lat), each a
    # convex combination of checked points and corners.
    lattice: object | None = None

    FIB = -1  # the witness of a successor valued by L_FIB

    def fib_value(self, belief: dict[int, Fraction]) -> Fraction | None:
        """Return L_FIB(b) = min_{a ∈ En(b)} Σ_s b(s)·α_a(s), or None without ``fib``."""
        if not self.fib:
            return None
        acts = None
        for s in belief:
            got = self.fib.get(s)
            if got is not None:
                acts = tuple(got)
                break
        if acts is None:
            return self.corner_value(belief)
        best = None
        for a in acts:
            v = Fraction(0)
            for s, p in belief.items():
                row = self.fib.get(s)
                v += p * (row[a] if row is not None else self.corners.get(s, Fraction(0)))
            if best is None or v < best:
                best = v
        return best

    def corner_value(self, belief: dict[int, Fraction]) -> Fraction:
        return sum((p * self.corners.get(s, Fraction(0)) for s, p in belief.items()), Fraction(0))

    def value(self, belief: dict[int, Fraction]) -> Fraction:
        """Return the sawtooth L_saw(b), max'ed with L_FIB(b) with ``fib`` and with L_lat(b)
        with ``lattice`` (exact)."""
        base = self.corner_value(belief)
        best = base
        for bi, vi in self.points:
            lam = None
            for s, p in bi.items():
                r = belief.get(s, Fraction(0)) / p
                if lam is None or r < lam:
                    lam = r
                    if lam == 0:
                        break
            if lam:
                cand = base + lam * (vi - self.corner_value(bi))
                if cand > best:
                    best = cand
        f = self.fib_value(belief)
        if f is not None and f > best:
            best = f
        if self.lattice is not None:
            x = self.lattice.value(belief, self.corner_value)
            if x is not None and x > best:
                best = x
        return best
