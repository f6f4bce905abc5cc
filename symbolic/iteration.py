"""Exact finite-horizon value iteration restricted to Allow (the paper's Algorithm 1).

The belief DAG. Layer 0 holds the initial beliefs (one per refined initial observation);
layer d+1 holds every belief reachable from a layer-d belief b by an action
a ∈ Allow(supp b) and an observation. Beliefs inside the target (supp b ⊆ T; with the
target refinement a belief is inside T or disjoint from it) are terminal and never
enter a layer: their value and non-reach probability are 0. Within a layer equal beliefs
are one node, so at horizon k all nodes of layer d have remaining horizon k − d and are
merged exactly as the memoised recursion would merge them. Layers, node expansions
(costs and successors) and values at equal remaining horizon are kept across k, so going
from k to k+1 expands only layer k and evaluates only nodes not evaluated before at that
remaining horizon.

Values (exact integers, see ``beliefs.py`` for the scaling). For a canonical vector w
(Σw = W) and remaining horizon r, with u|z = g_z · w_z the successors under a:

    R_r(w) = min_{a ∈ Allow(supp w)} [ D^r · C(w, a) + Σ_z g_z · R_{r-1}(w_z) ],  R_0 = 0,

so V_r(b) = R_r(w) / (D^r · L · W) is the paper's V*_r restricted to allowed actions
(§4.3). Along the chosen action a*:

    A_r(w) = Σ_z g_z · A_{r-1}(w_z),  A_0(w) = W (w outside T):  P(not in T within r) = A_r/(D^r W),
    E_r(w) = Σ_z g_z · E_{r-1}(w_z),  E_0(w) = Σ_s w(s) · M·T_allow(s, supp w),

where E_r/(D^r · M · W) is the expected cost *after* r steps when σ_allow takes over at
the leaves (M: common denominator of the T_allow values). Hence at the root

    T_k = Σ_z P(z) V_k(b_z),   α_k = Σ_z P(z) A_k/(D^k W),
    Val(σ*_k) = T_k + Σ_z P(z) E_k/(D^k M W)  ≤  T_k + α_k · U_allow.

Which strategy σ^FO_k. The paper lets σ_n((b, n)) pick *any* minimiser. We pick, among
the minimisers of R_r, the one with the smallest A_r (probability of missing T within the
remaining horizon), then the smallest E_r (cost of the σ_allow continuation), then the
lowest action index. The lexicographic order is compatible with the sums above, so the
choice is the lexicographic optimum over all allowed strategies — still an optimal
finite-horizon strategy of the paper, with the smallest α_k among them.

Engines. :class:`BeliefDAG` below is the reference implementation (Python integers,
one belief at a time). ``fastiter.FastDAG`` builds the same DAG a layer at a time in
numpy (int64 under a-priori overflow bounds, exact hash re-checks) and takes over in
:func:`algorithm1` once a layer has :data:`FAST_FROM` beliefs; whenever it cannot stay
exact it hands its state back to :class:`BeliefDAG`. Both give the same node ids, edges,
values and strategies (``tests/test_fastiter.py``).

Reference: paper §4.3 (σ^FO_k, σ*_k, Lemma "σ*_k is almost-sure winning") and §4.4
(Lemma: E[Total] ≤ E[Total_k] + α_k·U_allow; Algorithm 1).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from fractions import Fraction
from math import lcm
from operator import mul

from .beliefs import IntModel, Key, as_fractions, canonical
from .fastiter import FastDAG, NeedReference


ENGINE = "fast"
"""Default engine of :func:`algorithm1`: ``"fast"`` (fastiter.FastDAG) or ``"reference"``."""
FAST_FROM = 1000
"""With the fast engine, the reference one runs while the frontier layer has fewer
beliefs than this (numpy's per-call overhead dominates on small layers)."""


class LimitReached(Exception):
    """A time or size limit was hit inside an iteration step (state stays consistent)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass
class Step:
    """One iteration k of Algorithm 1 (exact values; ``seconds`` since the start)."""

    k: int
    T: Fraction  # T_k = optimal k-step cost restricted to Allow (a lower bound)
    alpha: Fraction  # α_k = P(target not reached within k steps) under σ^FO_k
    upper_paper: Fraction  # T_k + α_k · U_allow (paper, Lemma upper2)
    upper_exact: Fraction  # exact Val(σ*_k): σ^FO_k for k steps, then σ_allow
    beliefs: int  # (depth, belief) nodes of the DAG up to depth k
    distinct: int  # distinct beliefs met so far (incl. target beliefs)
    seconds: float

    def as_dict(self) -> dict:
        return {
            "k": self.k,
            "T": _q(self.T),
            "alpha": _q(self.alpha),
            "upper_paper": _q(self.upper_paper),
            "upper_exact": _q(self.upper_exact),
            "T_float": float(self.T),
            "alpha_float": float(self.alpha),
            "upper_paper_float": float(self.upper_paper),
            "upper_exact_float": float(self.upper_exact),
            "beliefs": self.beliefs,
            "distinct_beliefs": self.distinct,
            "seconds": round(self.seconds, 6),
        }


def _q(x) -> str:
    if isinstance(x, float):
        return "inf"
    x = Fraction(x)
    return str(x.numerator) if x.denominator == 1 else f"{x.numerator}/{x.denominator}"


class BeliefDAG:
    """The layered finite-horizon belief DAG with values at every remaining horizon.

    Fields (kept for certificates and strategy export):

    * ``nodes[i]``: canonical belief key of node ``i`` (``beliefs.Key``);
      ``is_target[i]``: supp ⊆ T.
    * ``layers[d]``: node ids at depth ``d`` (non-target), ``d = 0..k``.
    * ``roots``: ``((P(z), i), ...)`` the initial beliefs (``i`` may be a target node).
    * ``edges[i]``: ``((a, C, live, tgt), ...)`` for every a ∈ Allow(supp nodes[i]) in
      increasing action order; C = Σ_s w(s)·C[s][a]; ``live``/``tgt`` are
      ``((g_z, j), ...)`` for the non-target / target successors (u|z = g_z·nodes[j]).
      ``None`` until the node is expanded.
    * ``vals[r][i]`` = ``(R, A, E, a*)`` for the nodes of layer ``k − r`` (scaled
      integers, see the module docstring; a* = −1 at r = 0).
    * ``D``, ``L``, ``M``: the scalings of probabilities, costs and T_allow values.
    """

    def __init__(self, problem, win, chain, corners: dict | None = None):
        self.problem = problem
        self.im = IntModel(problem)
        # terminal="mdp": leaves valued L0(b) = Σ b(s)·corners[s] (see algorithm1)
        self.corners = corners
        self.Mc = lcm(1, *(v.denominator for v in corners.values())) if corners else 1
        self._cint = None if corners is None else {
            s: v.numerator * (self.Mc // v.denominator) for s, v in corners.items()}
        self.D, self.L = self.im.D, self.im.L
        self.allow = win.allow
        self.chain = chain
        self.M = lcm(1, *(v.denominator for v in chain.value.values()))
        self._tint = {p: v.numerator * (self.M // v.denominator) for p, v in chain.value.items()}
        self._acts: dict = {}
        self._tvec: dict = {}
        self.nodes: list[Key] = []
        self.index: dict[Key, int] = {}
        self.is_target: list[bool] = []
        self.edges: list[tuple | None] = []
        self.k = 0
        roots = []
        for pz, b in problem.initial_beliefs:
            roots.append((Fraction(pz), self._node(canonical(b))))
        self.roots = tuple(roots)
        self.layers: list[list[int]] = [sorted({i for _, i in roots if not self.is_target[i]})]
        self.vals: list[dict[int, tuple]] = [{}]
        self._dpow = [1]
        self._fill_leaves(self.layers[0], self.vals[0])

    # -- structure -------------------------------------------------------------------
    def _node(self, key: Key) -> int:
        i = self.index.get(key)
        if i is None:
            i = len(self.nodes)
            self.index[key] = i
            self.nodes.append(key)
            self.is_target.append(key[0] in self.im.target)
            self.edges.append(None)
        return i

    def _actions(self, states: tuple[int, ...]) -> list:
        """Return ``[(a, update function), ...]`` for a ∈ Allow(states) (cached)."""
        got = self._acts.get(states)
        if got is None:
            u = frozenset(states)
            acts = self.allow.get(u)
            if acts is None:
                raise RuntimeError(f"belief support {sorted(u)} is not winning: "
                                   "Allow is undefined")
            got = self._acts[states] = [(a, self.im.compiled(states, a)) for a in sorted(acts)]
        return got

    def _expand(self, i: int) -> tuple:
        key = self.nodes[i]
        out = []
        index, nodes, is_t, edges = self.index, self.nodes, self.is_target, self.edges
        get = index.get
        for a, f in self._actions(key[0::2]):
            c, lv, tg = f(key)
            live = []
            for g, ck in lv:
                j = get(ck)
                if j is None:
                    j = index[ck] = len(nodes)
                    nodes.append(ck)
                    is_t.append(False)
                    edges.append(None)
                live.append((g, j))
            tgt = []
            for g, ck in tg:
                j = get(ck)
                if j is None:
                    j = index[ck] = len(nodes)
                    nodes.append(ck)
                    is_t.append(True)
                    edges.append(None)
                tgt.append((g, j))
            out.append((a, c, tuple(live), tuple(tgt)))
        e = edges[i] = tuple(out)
        return e

    @property
    def n_beliefs(self) -> int:
        return sum(len(layer) for layer in self.layers)

    def _fill_leaves(self, layer, leaf) -> None:
        tvecs, nodes, tint = self._tvec, self.nodes, self._tint
        for i in layer:
            if i in leaf:
                continue
            key = nodes[i]
            states, ws = key[0::2], key[1::2]
            tv = tvecs.get(states)
            if tv is None:
                u = frozenset(states)
                tv = tvecs[states] = tuple(tint[(s, u)] for s in states)
            if self._cint is None:
                leaf[i] = (0, sum(ws), sum(map(mul, ws, tv)), -1)
            else:  # (L·F, W, E, -1, F), F = Σ w(s)·Mc·corner(s)
                f = sum(w * self._cint.get(s, 0) for s, w in zip(states, ws))
                leaf[i] = (self.L * f, sum(ws), sum(map(mul, ws, tv)), -1, f)

    # -- one step --------------------------------------------------------------------
    def advance(self, deadline: float | None = None, max_beliefs: int | None = None) -> None:
        """Go from horizon k to k+1: expand layer k, add layer k+1, evaluate (exact)."""
        k = self.k
        edges = self.edges
        new: dict[int, None] = {}
        count = 0
        for i in self.layers[k]:
            e = edges[i] if edges[i] is not None else self._expand(i)
            for _, _, live, _ in e:
                for _, j in live:
                    new[j] = None
            count += 1
            if deadline is not None and count & 1023 == 0 and time.monotonic() > deadline:
                raise LimitReached("time limit")
        layer = sorted(new)
        if max_beliefs is not None and self.n_beliefs + len(layer) > max_beliefs:
            raise LimitReached("belief limit")
        layers = self.layers + [layer]
        kk = k + 1
        dpow = self._dpow
        while len(dpow) <= kk:
            dpow.append(dpow[-1] * self.D)
        vals = self.vals + [{}] if len(self.vals) <= kk else self.vals
        # vals[r] must hold layer kk - r; r = 0 are the leaves (layer kk).
        self._fill_leaves(layer, vals[0])
        count = 0
        for r in range(1, kk + 1):
            cur, prev, dr = vals[r], vals[r - 1], dpow[r]
            for i in layers[kk - r]:
                if i in cur:
                    continue
                e = edges[i] if edges[i] is not None else self._expand(i)
                if self._cint is None:
                    cur[i] = self._best(e, prev, dr)
                else:  # costs scaled by Mc too; F along the chosen action
                    got = self._best(e, prev, dr * self.Mc)
                    live = next(lv for a, _, lv, _ in e if a == got[3])
                    cur[i] = got + (sum(g * prev[j][4] for g, j in live),)
                count += 1
                if deadline is not None and count & 1023 == 0 and time.monotonic() > deadline:
                    raise LimitReached("time limit")
        # Commit; keep only what this horizon uses (later horizons reuse a node's value
        # at remaining horizon r only if it sits again in layer k - r).
        for r in range(kk + 1):
            keep = layers[kk - r]
            d = vals[r]
            if len(d) != len(keep):
                vals[r] = {i: d[i] for i in keep}
        self.layers, self.vals, self.k = layers, vals, kk

    @staticmethod
    def _best(edges, prev, dr):
        """Return the lexicographic (R, A, E, lowest a) optimum over the allowed actions."""
        best_r = None
        tied = []
        for a, c, live, _ in edges:
            r = dr * c
            for g, j in live:
                r += g * prev[j][0]
            if best_r is None or r < best_r:
                best_r, tied = r, [(a, live)]
            elif r == best_r:
                tied.append((a, live))
        if len(tied) == 1:
            a, live = tied[0]
            av = ev = 0
            for g, j in live:
                p = prev[j]
                av += g * p[1]
                ev += g * p[2]
            return (best_r, av, ev, a)
        best = None
        for a, live in tied:
            av = ev = 0
            for g, j in live:
                p = prev[j]
                av += g * p[1]
                ev += g * p[2]
            if best is None or (av, ev) < best[:2]:
                best = (av, ev, a)
        return (best_r, best[0], best[1], best[2])

    # -- results ---------------------------------------------------------------------
    def root_values(self) -> tuple[Fraction, Fraction, Fraction]:
        """Return (T_k, α_k, leaf continuation Σ P(leaf)·Σ b(s)·T_allow(s, supp b))."""
        k = self.k
        dk = self._dpow[k] if k < len(self._dpow) else self.D ** k
        top = self.vals[k]
        t = alpha = cont = Fraction(0)
        for pz, i in self.roots:
            if self.is_target[i]:
                continue
            r, a, e = top[i][:3]
            w = sum(self.nodes[i][1::2])
            t += pz * Fraction(r, dk * self.L * self.Mc * w)
            alpha += pz * Fraction(a, dk * w)
            cont += pz * Fraction(e, dk * self.M * w)
        return t, alpha, cont

    def value(self, d: int, i: int) -> tuple[Fraction, Fraction, int]:
        """Return (V_{k-d}(b), P(miss T within k-d), chosen action) of node ``i`` at depth ``d``."""
        r = self.k - d
        rv, av, _, a = self.vals[r][i][:4]
        w = sum(self.nodes[i][1::2])
        dr = self.D ** r
        return Fraction(rv, dr * self.L * self.Mc * w), Fraction(av, dr * w), a

    def root_leaf_lower(self) -> Fraction:
        """Σ_z P(z)·E[L0(leaf)] along σ^FO_k (0 unless terminal="mdp"): the part of T_k
        that the leaves contribute, so T_k − this is the k-step cost of σ^FO_k."""
        if self._cint is None:
            return Fraction(0)
        dk = self.D ** self.k
        out = Fraction(0)
        for pz, i in self.roots:
            if not self.is_target[i]:
                out += pz * Fraction(self.vals[self.k][i][4],
                                     dk * self.Mc * sum(self.nodes[i][1::2]))
        return out

    def strategy_choices(self) -> list[dict[int, int]]:
        """Return, per depth d < k, {node: chosen action} over the nodes σ^FO_k reaches."""
        k = self.k
        out: list[dict[int, int]] = []
        frontier = [i for _, i in self.roots if not self.is_target[i]]
        for d in range(k):
            vr = self.vals[k - d]
            level: dict[int, int] = {}
            nxt: dict[int, None] = {}
            for i in frontier:
                a = vr[i][3]
                level[i] = a
                for act, _, live, _ in self.edges[i]:
                    if act == a:
                        for _, j in live:
                            nxt[j] = None
                        break
            out.append(level)
            frontier = list(nxt)
        return out


@dataclass
class ClosedSolution:
    """The belief MDP reachable under Allow is finite and solved exactly.

    ``value[i]`` = V*(b_i) (Fraction) and ``policy[i]`` = the chosen action for every
    non-target node ``i`` of the DAG (any depth: the policy is stationary); ``rounds``
    counts the exact policy-improvement rounds.
    """

    value: dict[int, Fraction]
    policy: dict[int, int]
    rounds: int


def closed(dag: BeliefDAG) -> bool:
    """Return whether every reachable belief has been expanded (the belief MDP is finite).

    Every node of layers 0..k−1 is expanded; a node first created as a child of a layer-d
    node sits in layer d+1. So if every node of layer k is expanded as well, all
    successors of all reachable beliefs are among the nodes: the belief MDP restricted
    to Allow is finite and fully known.
    """
    if hasattr(dag, "is_closed"):
        return dag.is_closed()
    return all(dag.edges[i] is not None for i in dag.layers[dag.k])


def solve_closed(dag: BeliefDAG, max_nodes: int = 200_000, max_rounds: int = 50
                 ) -> ClosedSolution | None:
    """Solve the finite belief MDP (restricted to Allow) exactly, or return None.

    When the reachable belief MDP is finite, optCost is the optimal value V* of that MDP
    over strategies reaching T almost surely, restricted to allowed actions (every
    almost-sure strategy plays only allowed actions, paper Lemma play_allow). If no cycle
    of non-target beliefs has cost 0, every strategy missing T has infinite cost, so B
    (the Bellman operator) has a unique fixed point V* and any x with x = B x is V*.
    Policy iteration in exact arithmetic, started from the greedy policy of a float value
    iteration, finds a proper policy π whose exact value x (linear solve) satisfies
    x ≤ c + P_a x for every allowed a; then x = B x = V* ≤ optCost ≤ Val(π) = x.
    None when the DAG is not closed, too large, has a zero-cost cycle, or π is improper.
    """
    from .chain import _sccs

    if not closed(dag):
        return None
    nodes = sorted({i for layer in dag.layers for i in layer})
    if len(nodes) > max_nodes:
        return None
    D, L = dag.D, dag.L
    tot = {i: sum(dag.nodes[i][1::2]) for i in nodes}
    # Exact one-step model of the belief MDP: q[i] = [(a, cost, ((j, p), ...)), ...].
    q: dict[int, list] = {}
    zero: dict[int, list[int]] = {}
    for i in nodes:
        w = tot[i]
        row = []
        for a, c, live, _ in dag.edges[i]:
            dist = tuple((j, Fraction(g * tot[j], D * w)) for g, j in live)
            cost = Fraction(c, L * w)
            row.append((a, cost, dist))
            if cost == 0:
                zero.setdefault(i, []).extend(j for j, _ in dist)
        q[i] = row
    if zero:
        for comp in _sccs(list(zero), lambda i: zero.get(i, ())):
            if len(comp) > 1 or comp[0] in zero.get(comp[0], ()):
                return None
    # Float value iteration (Gauss-Seidel) for a starting policy. It stops early once the
    # greedy policy has not changed for as many sweeps as it took to settle (at least
    # STABLE_SWEEPS): on F(3) the values need ~2^30 sweeps to converge, the policy none,
    # and the full budget was 600 000 sweeps (14 s). Exact policy iteration decides
    # anyway; if it fails from an early policy, the iteration resumes to its budget.
    fq = {i: [(a, float(c), [(j, float(p)) for j, p in dist]) for a, c, dist in row]
          for i, row in q.items()}
    v = dict.fromkeys(nodes, 0.0)
    budget = max(50, 20_000_000 // (1 + sum(len(r) for r in fq.values())))

    def greedy() -> dict:
        return {i: min(fq[i], key=lambda e: e[1] + sum(p * v[j] for j, p in e[2]))[0]
                for i in nodes}

    sweeps, last, since, early = 0, None, 0, True
    while sweeps < budget:
        delta = 0.0
        for i in nodes:
            best = min(c + sum(p * v[j] for j, p in dist) for _, c, dist in fq[i])
            d = abs(best - v[i])
            if d > delta:
                delta = d
            v[i] = best
        sweeps += 1
        if delta <= 1e-12 * (1.0 + max(v.values(), default=0.0)):
            break
        if early and sweeps % 64 == 0:
            pol = greedy()
            if pol != last:
                last, since = pol, sweeps
            elif sweeps - since >= max(STABLE_SWEEPS, since):
                got = _policy_iteration(q, nodes, pol, max_rounds)
                if got is not None:
                    return got
                early = False  # resume the value iteration to its budget
    return _policy_iteration(q, nodes, greedy(), max_rounds)


STABLE_SWEEPS = 1024  # solve_closed: the greedy policy unchanged this long stops the VI


def _policy_iteration(q: dict, nodes: list, policy: dict, max_rounds: int
                      ) -> ClosedSolution | None:
    """Exact policy iteration from ``policy`` (see :func:`solve_closed`), or None."""
    from .chain import solve_rows

    for rounds in range(1, max_rounds + 1):
        rows = {}
        for i in nodes:
            for a, c, dist in q[i]:
                if a == policy[i]:
                    rows[i] = (c, dist)
                    break
        try:
            x, _ = solve_rows(rows, nodes)
        except ArithmeticError:
            return None
        changed = False
        for i in nodes:
            xi = x[i]
            best_a, best_v = None, xi
            for a, c, dist in q[i]:
                val = c + sum(p * x[j] for j, p in dist)
                if val < best_v:
                    best_a, best_v = a, val
            if best_a is not None:
                policy[i] = best_a
                changed = True
        if not changed:
            return ClosedSolution({i: x[i] for i in nodes}, policy, rounds)
    return None


@dataclass
class Strategy:
    """σ*_k: the finite DAG of σ^FO_k (``choices[d][node] = action``), then σ_allow.

    ``dag`` holds the node beliefs and edges; ``choices`` has one dict per depth
    ``0..k-1``; after depth k the strategy plays σ_allow, uniform over
    ``allow[supp b]``. When ``stationary`` is set (the finite belief MDP was solved
    exactly) the strategy plays ``stationary[node]`` at every depth instead and never
    switches to σ_allow.
    """

    k: int
    choices: list[dict[int, int]]
    dag: BeliefDAG = field(repr=False)
    allow: dict = field(repr=False)
    stationary: dict[int, int] | None = None

    def to_json(self) -> dict:
        """Return the JSON form (documented in ``surecost.cmd_solve``)."""
        problem = self.dag.problem
        dag = self.dag
        names = problem.actions
        if self.stationary is not None:
            levels = [self._reachable_stationary()]
        else:
            levels = self.choices
        ids: dict[tuple[int, int], int] = {}
        for d, level in enumerate(levels):
            for i in level:
                ids[(d, i)] = len(ids)
        nodes = []
        for d, level in enumerate(levels):
            for i, a in level.items():
                children = []
                for act, _, live, tgt in dag.edges[i]:
                    if act != a:
                        continue
                    for g, j in live + tgt:
                        key = dag.nodes[j]
                        z = problem.obs[key[0]]
                        if dag.is_target[j]:
                            child = "target"
                        elif self.stationary is not None:
                            child = ids[(0, j)]
                        elif d + 1 < self.k:
                            child = ids[(d + 1, j)]
                        else:
                            child = "sigma_allow"
                        children.append({"observation": problem.obs_names[z], "next": child,
                                         "belief": _belief_json(problem, key)})
                nodes.append({
                    "id": ids[(d, i)], "depth": None if self.stationary is not None else d,
                    "belief": _belief_json(problem, dag.nodes[i]),
                    "action": names[a] or "(unlabelled)",
                    "children": children,
                })
        roots = []
        for pz, i in dag.roots:
            if dag.is_target[i]:
                node = "target"
            elif self.stationary is None and self.k == 0:
                node = "sigma_allow"
            else:
                node = ids[(0, i)]
            roots.append({"probability": _q(pz), "belief": _belief_json(problem, dag.nodes[i]),
                          "node": node})
        allow = []
        for u, acts in sorted(self.allow.items(), key=lambda kv: (len(kv[0]), sorted(kv[0]))):
            allow.append({"support": [problem.state_name(s) for s in sorted(u)],
                          "actions": [names[a] or "(unlabelled)" for a in acts]})
        return {"format": "surecost-strategy/1",
                "kind": "stationary" if self.stationary is not None else "finite-then-allow",
                "k": self.k, "roots": roots, "nodes": nodes, "sigma_allow": allow}

    def _reachable_stationary(self) -> dict[int, int]:
        dag, pol = self.dag, self.stationary
        out: dict[int, int] = {}
        todo = [i for _, i in dag.roots if not dag.is_target[i]]
        while todo:
            i = todo.pop()
            if i in out:
                continue
            out[i] = a = pol[i]
            for act, _, live, _ in dag.edges[i]:
                if act == a:
                    todo.extend(j for _, j in live if j not in out)
        return out


@dataclass
class FscStrategy:
    """An FSC as a ``surecost-strategy/1`` strategy (``solve --method bounds --strategy``).

    Kind ``"fsc"``: ``nodes`` as in ``iteration.Strategy.to_json`` but without beliefs
    (a node is a memory state, not a belief) and ``"depth": null``; ``roots`` per initial
    observation. ``surecost evaluate`` plays it on the product chain, whose value is the
    FSC's upper bound.
    """

    problem: object
    fsc: object  # evidence.FSC

    def to_json(self) -> dict:
        p, f = self.problem, self.fsc
        act = [a or "(unlabelled)" for a in p.actions]
        target = p.target
        roots = []
        for mass, belief in p.initial_beliefs:
            z = p.obs[belief[0][0]]
            done = all(s in target for s, _ in belief)
            roots.append({"probability": _q(mass),
                          "belief": {p.state_name(s): _q(pr) for s, pr in belief},
                          "node": "target" if done else f.initial[z]})
        nodes = [{"id": n, "depth": None, "belief": None, "action": act[a],
                  "children": [{"observation": p.obs_names[z], "next": m}
                               for z, m in sorted(f.next[n].items())]}
                 for n, a in enumerate(f.actions)]
        return {"format": "surecost-strategy/1", "kind": "fsc", "k": None,
                "upper": _q(f.upper(p)), "roots": roots, "nodes": nodes, "sigma_allow": []}


def _belief_json(problem, key: Key) -> dict:
    return {problem.state_name(s): _q(p) for s, p in as_fractions(key).items()}


@dataclass
class IterationResult:
    """Outcome of Algorithm 1 with the best certified bounds reached.

    ``lower`` = T_k of the last completed k; ``upper`` = the best exact Val(σ*_j) over
    j ≤ k (``upper_k`` says which j; j = 0 is σ_allow alone), never above the paper's
    ``upper_paper`` = T_k + α_k·U_allow. ``criterion`` names the stopping rule that
    fired (None when a limit stopped the run; ``reason`` says which).
    """

    lower: Fraction
    upper: Fraction
    upper_paper: Fraction | None
    history: list[Step]
    certified: bool
    criterion: str | None
    reason: str
    strategy: Strategy
    upper_k: int
    dag: BeliefDAG = field(repr=False)
    closed: ClosedSolution | None = None
    terminal: str = "zero"


def _criterion(eps: Fraction, mode: str, t: Fraction, gap_paper: Fraction,
               gap_exact: Fraction) -> str | None:
    bound = eps if mode == "add" else eps * t
    rel = "ε" if mode == "add" else "ε·T_k"
    if gap_paper <= bound:
        return f"paper: α_k·U_allow ≤ {rel} ({mode})"
    if gap_exact <= bound:
        return f"exact: Val(σ*_k) − T_k ≤ {rel} ({mode})"
    return None


def algorithm1(problem, win, chain, epsilon: Fraction, mode: str = "mult",
               time_limit: float | None = None, max_beliefs: int | None = None,
               max_k: int | None = None, progress=None, start: float | None = None,
               exact_closure: bool = True, engine: str | None = None,
               terminal: str = "zero") -> IterationResult:
    """Run the paper's Algorithm 1 exactly (k = 1, 2, … until a criterion or a limit).

    Stops when α_k·U_allow ≤ ε (``mode="add"``) or ≤ ε·T_k (``"mult"``) — the paper's
    rule — or when the exact value of σ*_k meets the same rule against T_k (sound: T_k ≤
    optCost ≤ Val(σ*_k)). Limits stop with the best bounds so far (``certified`` False).
    KeyboardInterrupt is turned into such a stop. With ``exact_closure``, once the
    belief MDP reachable under Allow turns out finite it is solved exactly
    (:func:`solve_closed`), which gives lower = upper. Paper: §4.4, Algorithm 1.

    ``engine``: ``"fast"`` (the default, :data:`ENGINE`) starts with :class:`BeliefDAG`
    and moves to ``fastiter.FastDAG`` (numpy, a layer at a time) once the frontier layer
    reaches :data:`FAST_FROM` beliefs; the fast engine hands back to the reference one
    for good whenever an int64 bound or a hash check fails. ``"reference"``: only
    :class:`BeliefDAG`. Both give identical node ids, steps, values, strategies and
    certificates.

    ``terminal``: ``"zero"`` (the paper: V_0 = 0, so T_k = B^k(0)) or ``"mdp"``: the
    leaves get L0(b) = Σ_s b(s)·V̲(s) with V̲ the exact corner values of
    ``bounds.exact_corners`` (a sub-solution of the fully observable MDP, V̲ ≤ V_MDP), so
    the lower bound is B^k(L0) ≥ B^k(0) = T_k, still ≤ optCost (B restricted to Allow is
    monotone and B optCost ≤ optCost; L0 ≤ optCost). The strategy σ*_k is then optimal
    for B^k(L0); its upper bounds use its own k-step cost (``Step.T`` − the leaf part).
    Certificates are not written for it (the writer knows only zero leaves: reading
    ``dag`` of the result raises).
    """
    if terminal not in ("zero", "mdp"):
        raise ValueError(f"unknown terminal {terminal!r} (zero, mdp)")
    start = time.monotonic() if start is None else start
    deadline = None if time_limit is None else start + time_limit
    engine = ENGINE if engine is None else engine
    if engine not in ("fast", "reference"):
        raise ValueError(f"unknown engine {engine!r} (fast, reference)")
    dag = None
    corners = None
    fast = engine == "fast"  # False once the fast engine handed over for good
    if terminal == "mdp":
        from .bounds import _float_corners, _winning_states, exact_corners

        good = _winning_states(win, problem.target)
        corners, _ = exact_corners(problem, win, _float_corners(problem, good))
    if fast and FAST_FROM <= 0:
        try:
            dag = FastDAG(problem, win, chain, corners)
        except NeedReference:
            fast = False
    if dag is None:
        dag = BeliefDAG(problem, win, chain, corners)
    u_allow = chain.u_allow
    _, _, cont0 = dag.root_values()
    best_upper, best_k = cont0, 0
    best_strategy = Strategy(0, [], dag, win.allow)
    history: list[Step] = []
    lower = Fraction(0)
    upper_paper = None
    criterion = None
    reason = ""
    certified = False
    closed_sol = None
    tried_closure = not exact_closure
    if not dag.layers[0]:  # every initial belief is inside the target
        certified, criterion, reason = True, "initial beliefs inside the target", "exact"
        best_upper = Fraction(0)
    while not certified:
        if max_k is not None and dag.k >= max_k:
            reason = "horizon limit"
            break
        if fast and isinstance(dag, BeliefDAG) and len(dag.layers[dag.k]) >= FAST_FROM:
            try:
                dag = FastDAG.from_reference(dag)
            except NeedReference:
                fast = False
        try:
            try:
                dag.advance(deadline, max_beliefs)
            except NeedReference:  # the fast engine hands over to the reference one
                dag, fast = dag.to_reference(deadline), False
                dag.advance(deadline, max_beliefs)
        except LimitReached as e:
            reason = e.reason
            break
        except KeyboardInterrupt:  # advance commits atomically: the last k stays valid
            reason = "interrupted"
            break
        try:
            t, alpha, cont = dag.root_values()
            kcost = t - dag.root_leaf_lower()  # k-step cost of σ^FO_k (= t when "zero")
            exact = kcost + cont
            paper = kcost + alpha * u_allow
            step = Step(dag.k, t, alpha, paper, exact, dag.n_beliefs, len(dag.nodes),
                        time.monotonic() - start)
            if exact < best_upper:
                strat = Strategy(dag.k, dag.strategy_choices(), dag, win.allow)
                best_upper, best_k, best_strategy = exact, dag.k, strat
            lower, upper_paper = t, paper
            history.append(step)
            if progress is not None:
                progress(step)
            if alpha == 0:
                certified, criterion, reason = True, "α_k = 0: exact", "exact"
                break
            if not tried_closure and closed(dag):
                tried_closure = True
                closed_sol = solve_closed(dag)
                if closed_sol is not None:
                    x = sum((pz * closed_sol.value[i] for pz, i in dag.roots
                             if not dag.is_target[i]), Fraction(0))
                    strat = Strategy(dag.k, [], dag, win.allow, closed_sol.policy)
                    lower, best_upper, best_k, best_strategy = x, x, dag.k, strat
                    certified, reason = True, "exact"
                    criterion = "finite belief MDP solved exactly (policy iteration)"
                    break
            criterion = _criterion(epsilon, mode, t, alpha * u_allow, exact - t)
            if criterion is not None:
                certified, reason = True, "criterion met"
                break
        except KeyboardInterrupt:  # each bound assigned so far is sound on its own
            reason = "interrupted"
            break
        if deadline is not None and time.monotonic() > deadline:
            reason = "time limit"
            break
    if best_upper == lower:
        certified = True
        criterion = criterion or "lower = upper"
    if corners is not None:
        dag = _NoCertificate(dag)
    return IterationResult(lower, best_upper, upper_paper, history, certified, criterion,
                           reason, best_strategy, best_k, dag, closed_sol, terminal)


class _NoCertificate:
    """The DAG of a terminal="mdp" run: its R values include the leaves' L0, which the
    certificate writer and checker do not know (only zero leaves); refuse clearly."""

    def __init__(self, dag):
        self._dag = dag

    def __getattr__(self, name):
        raise RuntimeError("no certificate for terminal='mdp': the certificate format "
                           "has zero leaves only (run with terminal='zero' to certify)")
