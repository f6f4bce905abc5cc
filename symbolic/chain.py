"""The Markov chain G↾σ_allow on pairs (s, U) and its exact expected costs T_allow.

σ_allow plays Allow(U) uniformly. Its chain has the pairs (s, U) with U a winning belief
support and s ∈ U; from (s, U) it plays a ∈ Allow(U) with probability 1/|Allow(U)|,
pays c(s, a), moves to t with probability δ(s,a)(t) and to the support
U' = Update(U, O(t), a). T_allow(s, U) is the expected total cost until U ⊆ T:

    x(s,U) = 0                                    if U ⊆ T,
    x(s,U) = Σ_a 1/|A_U| · (c(s,a) + Σ_t δ(s,a)(t) · x(t, Update(U,O(t),a)))  otherwise,

solved exactly over the rationals, one strongly connected component at a time in
reverse topological order (python-flint ``fmpq_mat``). The system has a unique solution
because σ_allow reaches T almost surely from every winning support (paper, Lemma 4.x
"σ_allow is almost-sure winning").

Which pairs. The paper sets U_allow = max over U ∈ Win, s ∈ U of T_allow(s, U). Its
Lemma (upper bound T_k + α_k·U_allow) only uses T_allow at the pairs that σ*_k can reach
after k steps; every such pair is reachable in the chain from an initial pair (σ^FO_k
plays allowed actions only, and σ_allow plays each of them with positive probability).
So the default ``scope="reachable"`` takes the pairs reachable from the initial pairs
(s, U0), s ∈ U0 — sound, and never larger than the paper's maximum; ``scope="win"``
starts from every winning support the analysis found (the paper's literal definition
over the explored part of Win).

Limits. A dense exact solve costs about n³ operations on growing rationals for a
component of n pairs, in one C call that neither a deadline nor Ctrl-C can interrupt. So a
component over ``FORK_MIN`` pairs is solved in a forked child that the parent waits for
(deadline and Ctrl-C/SIGTERM kill it), and one over ``DENSE_MAX`` pairs is refused at once
(:class:`ChainTooLarge`: PAYNT's 26-state obstacle grid has one of 6647 pairs — hours and
gigabytes exactly — where ``--method bounds`` needs under a second).

Reference: paper §4.4, "Bound U_allow", and Remark on computing σ_allow.
"""

from __future__ import annotations

import os
import pickle
import select
import signal
import time
from dataclasses import dataclass, field
from fractions import Fraction

Pair = tuple[int, frozenset]
FORK_MIN = 300  # components larger than this are solved in a child process (see above)
DENSE_MAX = 3000  # components larger than this are refused (ChainTooLarge)


class ChainTooLarge(RuntimeError):
    """A strongly connected component of the σ_allow chain is too large to solve exactly."""


@dataclass
class ChainResult:
    """Exact expected costs of σ_allow.

    ``value[(s, U)]`` = T_allow(s, U) (Fraction); ``u_allow`` = the maximum over
    ``value`` (Fraction, 0 when every pair is in the target); ``pairs`` lists the pairs
    in discovery order; ``succ[(s, U)]`` = ``(cost, (((t, U'), prob), ...))`` is the
    chain row (expected one-step cost and successor distribution; absent for target
    pairs); ``sccs`` is the number of components solved.
    """

    pairs: list[Pair]
    value: dict[Pair, Fraction]
    u_allow: Fraction
    succ: dict[Pair, tuple[Fraction, tuple[tuple[Pair, Fraction], ...]]] = field(repr=False)
    sccs: int = 0
    scope: str = "reachable"


def _update_map(problem, u: frozenset, a: int) -> dict[int, frozenset]:
    """Return {z: Update(U, z, a)} for the observations z that can follow."""
    post: dict[int, set[int]] = {}
    for s in u:
        for t, _ in problem.succ[s][a]:
            post.setdefault(problem.obs[t], set()).add(t)
    return {z: frozenset(v) for z, v in post.items()}


def sound_win(problem, win):
    """Return ``win`` with Win shrunk to the supports from which σ_allow really wins.

    The support-level fixpoint νW.μR.(T ∪ {U | ∃a: Update(U,a) ⊆ W ∧ Update(U,a) ∩ R ≠ ∅})
    over-approximates Win: with s0 looping on itself and s1 moving to {s0, s1, T}
    under one observation, {s0, s1} → {s0, s1} | {T} passes the support test although
    nothing ever leaves s0. Almost-sure winning is a property of every *state* of U. The
    largest correct W is the greatest fixpoint of

        W ↦ {U ∈ W | Allow_W(U) ≠ ∅ and every pair (s, U), s ∈ U, reaches a target
             pair with positive probability in the chain of σ_allow (uniform on Allow_W)},

    Allow_W(U) = {a | Update(U, a) ⊆ W}: a finite Markov chain that reaches T with positive
    probability from every state reaches it almost surely, so σ_allow wins from every U
    of the fixpoint; conversely a support that loses under uniform Allow_W loses under
    every strategy confined to W (paper §4.2: almost-sure strategies play only allowed
    actions, and uniform play has the largest support). Returns a new ``WinResult``
    (``allow`` recomputed, ``rank`` restricted) with two extra attributes:
    ``removed`` (supports dropped here) and ``pair_rank`` ({(s, U): distance to the
    target in the σ_allow chain}, the evidence a checker can replay).
    """
    from .explicit_win import WinResult, backward_ranks

    target = problem.target
    w = {u for u in win.win}
    upd: dict[tuple[frozenset, int], dict[int, frozenset]] = {}

    def update(u, a):
        got = upd.get((u, a))
        if got is None:
            got = upd[(u, a)] = _update_map(problem, u, a)
        return got

    while True:
        allow = {}
        for u in w:
            if u <= target:
                allow[u] = tuple(problem.enabled(min(u)))
                continue
            allow[u] = tuple(a for a in problem.enabled(min(u))
                             if all(v in w for v in update(u, a).values()))
        empty = {u for u, acts in allow.items() if not acts}
        if empty:
            w -= empty
            continue
        # Backward reachability to the target pairs in the chain of σ_allow on W.
        pred: dict[Pair, list[Pair]] = {}
        pairs = [(s, u) for u in w for s in u]
        for s, u in pairs:
            if u <= target:
                continue
            for a in allow[u]:
                m = update(u, a)
                for t, _ in problem.succ[s][a]:
                    pred.setdefault((t, m[problem.obs[t]]), []).append((s, u))
        rank = backward_ranks(pred, {(s, u): 0 for s, u in pairs if u <= target})
        bad = {u for s, u in pairs if (s, u) not in rank}
        if not bad:
            break
        w -= bad
    removed = set(win.win) - w
    out = WinResult(win.initial, win.supports, win.succ, w, allow,
                    {u: k for u, k in win.rank.items() if u in w},
                    set(win.target_supports), win.complete)
    out.removed = removed
    out.pair_rank = rank
    return out


def build_chain(problem, win, scope: str = "reachable", deadline: float | None = None):
    """Return the rows of G↾σ_allow over the pairs reachable from the start pairs.

    Raises ``TimeoutError`` once ``time.monotonic()`` passes ``deadline``.
    """
    target = problem.target
    if scope == "reachable":
        starts = [u for u in win.initial if u in win.win]
    elif scope == "win":
        starts = sorted(win.win, key=lambda u: (len(u), sorted(u)))
    else:
        raise ValueError(f"unknown scope {scope!r}")
    pairs: list[Pair] = []
    seen: set[Pair] = set()
    for u in starts:
        for s in sorted(u):
            if (s, u) not in seen:
                seen.add((s, u))
                pairs.append((s, u))
    rows: dict[Pair, tuple[Fraction, tuple[tuple[Pair, Fraction], ...]]] = {}
    upd_cache: dict[tuple[frozenset, int], dict[int, frozenset]] = {}
    i = 0
    while i < len(pairs):
        s, u = pairs[i]
        i += 1
        if deadline is not None and (i & 1023) == 0 and time.monotonic() > deadline:
            raise TimeoutError(f"σ_allow chain: time limit after {len(pairs)} pairs")
        if u <= target:
            continue
        acts = win.allow[u]
        if not acts:
            raise RuntimeError(f"winning support without allowed actions: {sorted(u)}")
        share = Fraction(1, len(acts))
        cost = Fraction(0)
        dist: dict[Pair, Fraction] = {}
        for a in acts:
            key = (u, a)
            upd = upd_cache.get(key)
            if upd is None:
                upd = upd_cache[key] = _update_map(problem, u, a)
            cost += share * problem.cost[s][a]
            for t, p in problem.succ[s][a]:
                v = (t, upd[problem.obs[t]])
                dist[v] = dist.get(v, Fraction(0)) + share * p
                if v not in seen:
                    seen.add(v)
                    pairs.append(v)
        rows[(s, u)] = (cost, tuple(dist.items()))
    return pairs, rows


def _sccs(nodes: list, edges) -> list[list]:
    """Return the SCCs of the graph in reverse topological order (Tarjan, iterative)."""
    index: dict = {}
    low: dict = {}
    on: set = set()
    stack: list = []
    out: list[list] = []
    counter = 0
    for root in nodes:
        if root in index:
            continue
        work = [(root, iter(edges(root)))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            advanced = False
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(edges(w))))
                    advanced = True
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                out.append(comp)
    return out


def solve_rows(rows: dict, order: list | None = None,
               deadline: float | None = None) -> tuple[dict, int]:
    """Solve x = c + P·x exactly; ``rows[v] = (c, ((w, p), ...))``, x(w) = 0 off ``rows``.

    Returns ``(x, number of components)``.
    One strongly connected component at a time, in reverse topological order, so each
    dense solve (``flint.fmpq_mat``) only sees one component. Raises ``ArithmeticError``
    when a component cannot be left (the chain does not reach the terminal part a.s.).
    """
    import flint

    value: dict = {}

    def edges(p):
        return [q for q, _ in rows[p][1] if q in rows]

    comps = _sccs(list(rows) if order is None else [p for p in order if p in rows], edges)
    big = max((len(c) for c in comps), default=0)
    if big > DENSE_MAX:
        raise ChainTooLarge(
            f"the σ_allow chain has a strongly connected component of {big} pairs: too "
            f"large for the exact dense solve (limit {DENSE_MAX}); --method bounds does "
            "not need it")
    for comp in comps:
        if deadline is not None and time.monotonic() > deadline:
            raise TimeoutError("σ_allow chain: time limit while solving")
        if len(comp) == 1:
            p = comp[0]
            cost, dist = rows[p]
            loop = Fraction(0)
            rhs = Fraction(cost)
            for q, pr in dist:
                if q == p:
                    loop += pr
                elif q in rows:
                    rhs += pr * value[q]
            if loop == 1:
                raise ArithmeticError(f"{p!r} never leaves its component")
            value[p] = rhs / (1 - loop)
            continue
        members = set(comp)
        n = len(comp)
        pos = {p: i for i, p in enumerate(comp)}
        mat = flint.fmpq_mat(n, n)
        vec = flint.fmpq_mat(n, 1)
        for i, p in enumerate(comp):
            cost, dist = rows[p]
            rhs = Fraction(cost)
            mat[i, i] = 1
            for q, pr in dist:
                if q in members:
                    j = pos[q]
                    mat[i, j] = mat[i, j] - flint.fmpq(pr.numerator, pr.denominator)
                elif q in rows:
                    rhs += pr * value[q]
            vec[i, 0] = flint.fmpq(rhs.numerator, rhs.denominator)
        try:
            if n > FORK_MIN and hasattr(os, "fork"):
                xs = _solve_in_child(mat, vec, n, deadline)
            else:
                sol = mat.solve(vec)
                xs = [(int(sol[i, 0].p), int(sol[i, 0].q)) for i in range(n)]
        except ZeroDivisionError as e:
            raise ArithmeticError("a component never leaves (singular system)") from e
        for p, (num, den) in zip(comp, xs):
            value[p] = Fraction(num, den)
    return value, len(comps)


def _solve_in_child(mat, vec, n: int, deadline: float | None) -> list[tuple[int, int]]:
    """``mat.solve(vec)`` in a forked child, as (numerator, denominator) pairs; the parent
    waits in short slices, so the deadline (``TimeoutError``) and Ctrl-C/SIGTERM
    (``KeyboardInterrupt``) stop it, and kills the child then."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: solve, send, exit without running the parent's cleanup
        code = 0
        try:
            os.close(r)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            try:
                sol = mat.solve(vec)
                data = pickle.dumps([(int(sol[i, 0].p), int(sol[i, 0].q)) for i in range(n)])
            except ZeroDivisionError:
                data, code = b"", 3
            view = memoryview(data)
            while view:
                view = view[os.write(w, view):]
        except BaseException:
            code = 4
        finally:
            os._exit(code)
    os.close(w)
    chunks = []
    try:
        while True:
            wait = 0.5 if deadline is None else max(0.0, min(0.5, deadline - time.monotonic()))
            ready, _, _ = select.select([r], [], [], wait)
            if ready:
                chunk = os.read(r, 1 << 20)
                if not chunk:
                    break
                chunks.append(chunk)
            elif deadline is not None and time.monotonic() > deadline:
                raise TimeoutError("σ_allow chain: time limit while solving")
    except BaseException:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        raise
    finally:
        os.close(r)
    _, status = os.waitpid(pid, 0)
    code = os.waitstatus_to_exitcode(status)
    if code == 3:
        raise ZeroDivisionError("singular system")
    if code != 0:
        raise RuntimeError(f"the exact solve's child process failed (exit {code})")
    return pickle.loads(b"".join(chunks))


def solve_chain(problem, win, scope: str = "reachable",
                deadline: float | None = None) -> ChainResult:
    """Compute T_allow(s, U) exactly on the chain G↾σ_allow and U_allow (paper §4.4).

    ``deadline`` (``time.monotonic()``): raise ``TimeoutError`` past it.
    """
    pairs, rows = build_chain(problem, win, scope, deadline)
    try:
        sol, sccs = solve_rows(rows, pairs, deadline)
    except ArithmeticError as e:
        raise RuntimeError("σ_allow does not reach the target almost surely") from e
    value = {p: sol.get(p, Fraction(0)) for p in pairs}
    u_allow = max(value.values(), default=Fraction(0))
    return ChainResult(pairs, value, u_allow, rows, sccs, scope)
