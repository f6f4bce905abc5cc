"""Evaluate a fixed finite-memory strategy exactly: P(reach T) and the expected total cost.

A strategy σ with finite memory M (``start``, ``act``, ``update``) turns the POMDP into a
finite Markov chain on pairs (s, m) — the product G×σ. Target states absorb ("reached");
a strategy may also *stop* (a finite word ends: the play is over). On the reachable
part of the product, with c(s, m) = Σ_a σ(a|m)·c(s, a):

* P(reach T) from (s, m): y = 1 on reached pairs, 0 on stopped pairs and on pairs that
  cannot reach T in the graph, y = Σ P·y' elsewhere (a nonsingular system);
* the expected cost accumulated until the play is absorbed (T reached or stopped):
  x = c + Σ P·x' — defined when every reachable pair can be absorbed (else the play can
  run forever without an end, and the cost is reported as undefined).

The *value* in the sense of ``Rmin=? [F φ]`` (DESIGN §1) is the cost when P(reach T) = 1
and ∞ otherwise. Costs may be any rationals, negative too (the paper's §3: that is where
optimisation is undecidable, evaluation is not). Everything is exact: each strongly
connected component of the product is solved with an exact rational linear solve.

Strategies: :class:`WordStrategy` (a word of actions, played blindly: action i at step
i; ``(…)^k`` repeats, a final ``(…)^omega`` loops forever) and :class:`JsonStrategy`
(the ``surecost-strategy/1`` format written by ``solve --strategy``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from fractions import Fraction

from surecost.grammar.errors import ModelError

STOP = "stop"


@dataclass
class Evaluation:
    """Exact results of one strategy (``cost`` None: the play may never end)."""

    probability: Fraction
    cost: Fraction | None
    value: Fraction | float
    pairs: int  # reachable (state, memory) pairs of the product chain
    stops: bool  # whether the strategy can stop (a finite word)


# ---------------------------------------------------------------------------- words

_TOKEN = re.compile(r"\s*(?:(\()|(\))(?:\^(\d+|omega|w|\*))?|([^\s()^]+))")


@dataclass
class WordStrategy:
    """Play ``prefix`` then ``loop`` forever (or stop after ``prefix`` if ``loop`` is empty)."""

    prefix: tuple[int, ...]
    loop: tuple[int, ...]
    text: str = ""

    @property
    def length(self) -> int:
        return len(self.prefix) + len(self.loop)

    def start(self, s):
        return 0 if self.length else STOP

    def act(self, m):
        i = m
        a = self.prefix[i] if i < len(self.prefix) else self.loop[i - len(self.prefix)]
        return ((a, Fraction(1)),)

    def update(self, m, a, z, t):
        nxt = m + 1
        if nxt < self.length:
            return nxt
        return len(self.prefix) if self.loop else STOP

    def describe(self) -> str:
        def n(k):
            return f"{k} action" + ("" if k == 1 else "s")

        if self.loop:
            return f"a word of {n(len(self.prefix))}, then a loop of {n(len(self.loop))} forever"
        return f"a word of {n(len(self.prefix))}, played once (then the play stops)"


def parse_word(text: str, actions: tuple[str, ...]) -> WordStrategy:
    """Read ``a b (c d)^3 (e)^omega`` into a :class:`WordStrategy` over ``actions``.

    Letters are action labels separated by spaces; ``( … )^k`` repeats k times (nested
    groups are fine); one final ``( … )^omega`` (also ``^w`` or ``^*``) loops forever.
    """
    index = {a: i for i, a in enumerate(actions) if a}
    stack: list[list] = [[]]
    loop = None
    pos = 0
    text = text.strip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m or m.end() == pos:
            raise ModelError(f"cannot read the word at {text[pos:pos + 10]!r}", "STRATEGY",
                             1, pos + 1)
        col = m.start() + 1 + (len(m.group(0)) - len(m.group(0).lstrip()))
        pos = m.end()
        if loop is not None:
            raise ModelError("nothing may follow the final (...)^omega loop", "STRATEGY",
                             1, col)
        if m.group(1):
            stack.append([])
        elif m.group(2):
            if len(stack) == 1:
                raise ModelError("')' without '('", "STRATEGY", 1, col)
            group = stack.pop()
            rep = m.group(3) or "1"
            if rep in ("omega", "w", "*"):
                if len(stack) != 1:
                    raise ModelError("an ^omega loop must be at the top level", "STRATEGY",
                                     1, col)
                if not group:
                    raise ModelError("an ^omega loop needs at least one action", "STRATEGY",
                                     1, col)
                loop = group
            else:
                stack[-1].extend(group * int(rep))
        else:
            name = m.group(4)
            if name not in index:
                known = " ".join(a for a in actions if a)
                raise ModelError(f"unknown action {name!r} (the model's actions: {known})",
                                 "STRATEGY", 1, col)
            stack[-1].append(index[name])
    if len(stack) != 1:
        raise ModelError("'(' without ')'", "STRATEGY", 1, len(text) + 1)
    return WordStrategy(tuple(stack[0]), tuple(loop or ()), text)


# ---------------------------------------------------------------------- JSON (solve)

@dataclass
class JsonStrategy:
    """The ``surecost-strategy/1`` strategy of ``solve --strategy`` on ``problem``.

    Memory: a node id, or ``("allow", U)`` once the strategy has switched to σ_allow
    (uniform over Allow(U), U the current belief support, updated by observations).
    """

    problem: object
    data: dict

    def __post_init__(self):
        p, d = self.problem, self.data
        if not isinstance(d, dict) or d.get("format") != "surecost-strategy/1":
            raise ModelError("not a surecost-strategy/1 JSON strategy", "STRATEGY")
        names = p.model.state_index()
        aid = {a or "(unlabelled)": i for i, a in enumerate(p.actions)}
        zid = {z: i for i, z in enumerate(p.obs_names)}

        def state(n):
            if n not in names:
                raise ModelError(f"the strategy names a state {n!r} the model does not have",
                                 "STRATEGY")
            return names[n]

        try:
            self.root = {}
            for r in d["roots"]:
                for n in r["belief"]:
                    self.root[state(n)] = self._next(r["node"], r["belief"], state)
            self.nodes = {}
            for nd in d["nodes"]:
                if nd["action"] not in aid:
                    raise ModelError(f"unknown action {nd['action']!r} in node {nd['id']}",
                                     "STRATEGY")
                kids = {}
                for ch in nd["children"]:
                    if ch["observation"] not in zid:
                        raise ModelError(f"unknown observation {ch['observation']!r}",
                                         "STRATEGY")
                    kids[zid[ch["observation"]]] = self._next(ch["next"], ch.get("belief"),
                                                              state)
                self.nodes[nd["id"]] = (aid[nd["action"]], kids)
            self.allow = {}
            for e in d.get("sigma_allow", []):
                u = frozenset(state(n) for n in e["support"])
                acts = []
                for a in e["actions"]:
                    if a not in aid:
                        raise ModelError(f"unknown action {a!r} in sigma_allow", "STRATEGY")
                    acts.append(aid[a])
                self.allow[u] = tuple(acts)
        except (KeyError, TypeError) as e:
            raise ModelError(f"malformed strategy JSON ({e!r})", "STRATEGY") from e

    @staticmethod
    def _next(nxt, belief, state):
        if nxt == "target":
            return "target"
        if nxt == "sigma_allow":
            if not belief:
                raise ModelError("a \"sigma_allow\" child needs its belief", "STRATEGY")
            return ("allow", frozenset(state(n) for n in belief))
        return nxt

    def start(self, s):
        if s not in self.root:
            raise ModelError(f"the strategy has no root for initial state "
                             f"({self.problem.state_name(s)})", "STRATEGY")
        return self.root[s]

    def act(self, m):
        if m == "target":
            # only met in target states, which absorb before act is called
            raise ModelError("the strategy says 'target' outside the target", "STRATEGY")
        if isinstance(m, tuple):
            acts = self.allow.get(m[1])
            if not acts:
                names = ", ".join(self.problem.state_name(s) for s in sorted(m[1]))
                raise ModelError(f"sigma_allow has no actions for the support {{{names}}}",
                                 "STRATEGY")
            q = Fraction(1, len(acts))
            return tuple((a, q) for a in acts)
        return ((self.nodes[m][0], Fraction(1)),)

    def update(self, m, a, z, t):
        if isinstance(m, tuple):
            u = frozenset(v for s in m[1] for v, _ in self.problem.succ[s].get(a, ())
                          if self.problem.obs[v] == z)
            return ("allow", u)
        kids = self.nodes[m][1]
        if z not in kids:
            raise ModelError(f"node {m} has no child for observation "
                             f"{self.problem.obs_names[z]!r}", "STRATEGY")
        return kids[z]

    def describe(self) -> str:
        k = self.data.get("k")
        return (f"a JSON strategy ({self.data.get('kind', '?')}, {len(self.nodes)} nodes"
                + ("" if k is None else f", k={k}") + ")")


# ------------------------------------------------------------------- the product chain

def evaluate(problem, strategy, max_pairs: int = 200_000) -> Evaluation:
    """Return the exact :class:`Evaluation` of ``strategy`` on ``problem`` (see module doc)."""
    target = problem.target
    index: dict = {}
    pairs: list = []
    edges: list[list[tuple[int, Fraction]]] = []
    costs: list[Fraction] = []
    kind: list[str] = []  # "live" | "reached" | "stopped"

    def node(s, m) -> int:
        key = (s, m) if s not in target else (s, "target")
        i = index.get(key)
        if i is None:
            i = index[key] = len(pairs)
            if len(pairs) >= max_pairs:
                raise ModelError(f"the product of model and strategy exceeds {max_pairs} "
                                 "pairs", "STRATEGY")
            pairs.append(key)
            edges.append([])
            costs.append(Fraction(0))
            kind.append("reached" if s in target else ("stopped" if m == STOP else "live"))
        return i

    init = []
    for ps, b in problem.initial_beliefs:
        for s, p in b:
            init.append((node(s, strategy.start(s) if s not in target else STOP), ps * p))
    i = 0
    while i < len(pairs):
        s, m = pairs[i]
        if kind[i] == "live":
            out: dict[int, Fraction] = {}
            c = Fraction(0)
            for a, pa in strategy.act(m):
                if a not in problem.succ[s]:
                    raise ModelError(
                        f"action [{problem.actions[a]}] is not enabled in state "
                        f"({problem.state_name(s)})", "STRATEGY")
                c += pa * problem.cost[s][a]
                for t, q in problem.succ[s][a]:
                    j = node(t, strategy.update(m, a, problem.obs[t], t)
                             if t not in target else STOP)
                    out[j] = out.get(j, Fraction(0)) + pa * q
            edges[i] = sorted(out.items())
            costs[i] = c
        i += 1

    n = len(pairs)
    # which pairs can reach T, which can be absorbed at all (graph search backwards)
    rev: list[list[int]] = [[] for _ in range(n)]
    for u in range(n):
        for v, _ in edges[u]:
            rev[v].append(u)
    can_reach = _backward(rev, [u for u in range(n) if kind[u] == "reached"])
    can_end = _backward(rev, [u for u in range(n) if kind[u] != "live"])

    one = {u: Fraction(1) for u in range(n) if kind[u] == "reached"}
    y = _solve(edges, [u for u in range(n) if kind[u] == "live" and u in can_reach],
               lambda u: Fraction(0), one)
    prob = sum((p * y.get(u, Fraction(0)) for u, p in init), Fraction(0))
    if all(u in can_end for u in range(n)):
        zero = {u: Fraction(0) for u in range(n) if kind[u] != "live"}
        x = _solve(edges, [u for u in range(n) if kind[u] == "live"], costs.__getitem__, zero)
        cost = sum((p * x[u] for u, p in init), Fraction(0))
    else:
        cost = None
    value = cost if prob == 1 and cost is not None else math.inf
    return Evaluation(prob, cost, value, n, any(k == "stopped" for k in kind))


def _backward(rev, seeds) -> set[int]:
    seen = set(seeds)
    todo = list(seeds)
    while todo:
        v = todo.pop()
        for u in rev[v]:
            if u not in seen:
                seen.add(u)
                todo.append(u)
    return seen


def _solve(edges, unknown, rhs, known) -> dict[int, Fraction]:
    """Solve v = rhs + Σ P·v on ``unknown`` (others: ``known``, missing = 0), exactly.

    Strongly connected components in reverse topological order; each one by an exact
    rational solve (python-flint ``fmpq_mat``), singletons directly.
    """
    val = dict(known)
    unk = set(unknown)
    for comp in _sccs(edges, unknown):
        cs = set(comp)
        if len(comp) == 1:
            (u,) = comp
            loop = Fraction(0)
            b = rhs(u)
            for v, p in edges[u]:
                if v == u:
                    loop += p
                else:
                    b += p * val.get(v, Fraction(0))
            val[u] = b / (1 - loop)
            continue
        pos = {u: k for k, u in enumerate(comp)}
        from flint import fmpq, fmpq_mat

        size = len(comp)
        a = fmpq_mat(size, size)
        b = fmpq_mat(size, 1)
        for u in comp:
            r = pos[u]
            a[r, r] = fmpq(1)
            acc = rhs(u)
            for v, p in edges[u]:
                if v in cs:
                    a[r, pos[v]] -= fmpq(p.numerator, p.denominator)
                elif v in unk or v in val:
                    acc += p * val.get(v, Fraction(0))
            b[r, 0] = fmpq(acc.numerator, acc.denominator)
        sol = a.solve(b)
        for u in comp:
            q = sol[pos[u], 0]
            val[u] = Fraction(int(q.p), int(q.q))
    return val


def _sccs(edges, nodes) -> list[list[int]]:
    """Return the SCCs of the subgraph on ``nodes``, successors first (``chain._sccs``)."""
    from surecost.symbolic.chain import _sccs as tarjan

    inside = set(nodes)
    return tarjan(list(nodes), lambda u: [v for v, _ in edges[u] if v in inside])
