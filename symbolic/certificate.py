"""Write proof certificates for ``winning --cert`` and ``solve --cert`` (DESIGN §7).

The format is documented in ``docs/certificate.md`` and fixed by
``checker/schema.json``; ``surecost check`` verifies it without trusting anything here.
This module only *collects* evidence the solver already has (Win, Allow, the σ_allow
chain values, the finite-horizon belief DAG and the strategy; the FSC and sub-solution of
``--method bounds``; on a state-level Win the ``state_win`` block instead of the support
list) and computes the cheap parts the solver does not keep:

* ranks of pairs (s, U) on the chain of σ_allow (backward BFS from the target pairs);
* the removal rounds that show the other reachable supports losing: W_0 = all reachable
  supports; in round i the pairs of W_i that cannot reach T using Allow_{W_i} form a
  closed trap, and their supports leave W_{i+1} (the product form of the fixpoint
  νW.μR of DESIGN §4; paper §4.2);
* the value of the recorded strategy at every node (paper Lemma upper2, DESIGN §6).

Files are written atomically (temporary file in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import hashlib
import json
from collections import deque
from fractions import Fraction
from math import gcd, lcm
from pathlib import Path

from surecost import __version__
from surecost.grammar.errors import ModelError
from surecost.grammar.properties import DEFAULT_PROPERTY

FIB_WITNESS = -1  # evidence.SubSolution.FIB: a witness entry "valued by L_FIB"

Pair = tuple[int, frozenset]


def q(x) -> str:
    """Return the exact JSON form of a rational (``"n"``, ``"p/q"``) or ``"inf"``."""
    if isinstance(x, float):
        if x == float("inf"):
            return "inf"
        raise ValueError(f"not exact: {x!r}")
    x = Fraction(x)
    return str(x.numerator) if x.denominator == 1 else f"{x.numerator}/{x.denominator}"


def _updates(problem, win, u: frozenset, a: int) -> dict[int, frozenset]:
    """Return {z: Update(U, z, a)} from the explored support graph."""
    return {problem.obs[next(iter(v))]: v for v in win.succ[u][a]}


def pair_ranks(problem, win) -> dict[Pair, int]:
    """Return ranks of the pairs of σ_allow's chain: 0 on T, else some allowed move lowers it.

    The solver's own ``win.pair_rank`` (the μR layers of the fixpoint) is taken when it
    covers every winning pair and passes that local test (one decreasing move per pair,
    found by an early-exit scan: the checker's ``winning`` obligation); otherwise BFS
    distances on the pair graph (moves of Allow(U) only), built in full.
    """
    got = getattr(win, "pair_rank", None)
    if got and _ranks_decrease(problem, win, got):
        return got
    pred: dict[Pair, list[Pair]] = {}
    start = []
    for u in win.win:
        if u not in win.succ:
            continue
        for s in u:
            if s in problem.target:
                start.append((s, u))
                continue
            for a in win.allow.get(u, ()):
                upd = _updates(problem, win, u, a)
                for t, _ in problem.succ[s][a]:
                    pred.setdefault((t, upd[problem.obs[t]]), []).append((s, u))
    return _bfs(start, pred)


def _ranks_decrease(problem, win, rank: dict) -> bool:
    """Whether ``rank`` is 0 exactly on target pairs and every other winning pair (s, U)
    has a ∈ Allow(U), t ∈ post(s, a) with a smaller rank at (t, Update(U, O(t), a))."""
    target, obs, succ = problem.target, problem.obs, problem.succ
    for u in win.win:
        if u not in win.succ:
            continue
        upd: dict = {}
        acts = win.allow.get(u, ())
        for s in u:
            r = rank.get((s, u))
            if r is None or (s in target) != (r == 0):
                return False
            if r == 0:
                continue
            for a in acts:
                m = upd.get(a)
                if m is None:
                    m = upd[a] = _updates(problem, win, u, a)
                if any(rank.get((t, m[obs[t]]), r) < r for t, _ in succ[s][a]):
                    break
            else:
                return False
    return True


def _bfs(start, pred) -> dict:
    dist = {p: 0 for p in start}
    todo = deque(start)
    while todo:
        p = todo.popleft()
        for r in pred.get(p, ()):
            if r not in dist:
                dist[r] = dist[p] + 1
                todo.append(r)
    return dist


def removal_rounds(problem, win) -> dict[frozenset, tuple[int, set[int]]]:
    """Return {U: (round, trapped states)} for the supports the fixpoint removes.

    Round i keeps W_i = Win ∪ (losing supports not yet removed) and removes the supports
    with a pair that cannot reach T using Allow_{W_i} within W_i. Pairs of Win always can
    (Allow_Win ⊆ Allow_{W_i}; the pair ranks lead them to T), so the backward search runs
    on the pairs of the losing supports only, with every move into Win as a start.
    """
    target, obs, psucc = problem.target, problem.obs, problem.succ
    won = set(win.win)
    alive = {u for u in win.supports if u not in won}
    out: dict[frozenset, tuple[int, set[int]]] = {}
    rnd = 0
    while True:
        pred: dict[Pair, list[Pair]] = {}
        start, pairs = [], []
        for u in alive:
            for a, vs in win.succ.get(u, {}).items():
                if not all(v in alive or v in won for v in vs):
                    continue
                upd = {obs[next(iter(v))]: v for v in vs}
                for s in u:
                    if s in target:
                        continue
                    for t, _ in psucc[s][a]:
                        v = upd[obs[t]]
                        if v in won:
                            start.append((s, u))
                        else:
                            pred.setdefault((t, v), []).append((s, u))
            for s in u:
                pairs.append((s, u))
                if s in target:
                    start.append((s, u))
        reach = _bfs(list(dict.fromkeys(start)), pred)
        gone: dict[frozenset, set[int]] = {}
        for s, u in pairs:
            if (s, u) not in reach:
                gone.setdefault(u, set()).add(s)
        if not gone:
            return out
        for u, ss in gone.items():
            out[u] = (rnd, ss)
        alive -= set(gone)
        rnd += 1


class _Writer:
    def __init__(self, problem, win):
        if getattr(win, "state_level", False):
            raise ModelError("cannot write a certificate: Win was decided by the state-level "
                             "rule (symbolic/statewin.py), whose evidence block this "
                             "certificate format does not carry yet")
        if not win.complete:
            raise ModelError("cannot write a certificate: the belief-support exploration "
                             "stopped at a limit (the reachable supports are not all known)")
        self.p, self.win = problem, win
        states = sorted({s for u in win.supports for s in u})
        self.cidx = {s: i for i, s in enumerate(states)}
        self.states = [problem.state_name(s) for s in states]
        self.sid = {u: i for i, u in enumerate(win.supports)}

    def support_list(self) -> list[dict]:
        p, win = self.p, self.win
        ranks = pair_ranks(p, win)
        big = max(ranks.values(), default=0) + 1
        rounds = removal_rounds(p, win)
        last = max((r for r, _ in rounds.values()), default=-1) + 1
        out = []
        for u in win.supports:
            sts = sorted(u)
            entry: dict = {"states": [self.cidx[s] for s in sts], "win": u in win.win}
            if u in win.win:
                entry["allow"] = [p.actions[a] for a in sorted(win.allow.get(u, ()))]
                entry["rank"] = [ranks.get((s, u), big) for s in sts]
            else:  # a solver that lost a winning support gets a trap the checker rejects
                r, trapped = rounds.get(u, (last, {s for s in u if s not in p.target} or set(u)))
                entry["round"] = r
                entry["trapped"] = [self.cidx[s] for s in sorted(trapped)]
            out.append(entry)
        return out

    def belief(self, key) -> list[list[int]]:
        return [[self.cidx[s], w] for s, w in zip(key[0::2], key[1::2])]


def _header(problem, model_path, constants, kind: str) -> dict:
    data = Path(model_path).read_bytes()
    if isinstance(constants, str) or constants is None:
        from surecost.grammar.loader import parse_constants

        constants = parse_constants(constants)
    return {"format": "surecost-certificate", "version": 1, "tool": f"surecost {__version__}",
            "kind": kind,
            "model": {"file": Path(model_path).name, "sha256": hashlib.sha256(data).hexdigest(),
                      "constants": {k: str(v) for k, v in constants.items()}},
            "property": getattr(problem.prop, "text", "") or DEFAULT_PROPERTY}


def build_certificate(problem, model_path, constants, result, epsilon=None, mode=None) -> dict:
    """Return the certificate (a JSON-ready dict) for a WinResult or a SolveResult."""
    solve = hasattr(result, "iteration")
    win = result.win if solve else result
    if getattr(win, "state_level", False):  # Win = {U ⊆ W_MDP}: no support list
        return state_win_certificate(problem, model_path, constants, win,
                                     result if solve else None, epsilon, mode)
    w = _Writer(problem, win)
    cert = _header(problem, model_path, constants, "bounds" if solve else "winning")
    cert["claim"] = {"almost_sure": bool(win.almost_sure)}
    cert["states"] = w.states
    cert["initial"] = [w.sid[u] for u in win.initial]
    cert["supports"] = w.support_list()
    if not solve:
        return cert
    _claim(cert, result, epsilon, mode)
    if not win.almost_sure:
        return cert
    it = result.iteration
    sub, fsc = getattr(result, "subsolution", None), getattr(result, "fsc", None)
    paper = sub is None and fsc is None
    # The closure stage's DAGs go in only where the sub-solution / FSC does not prove the
    # claimed bound by itself (the checker wants the claim to be the best bound of the
    # evidence given, and a DAG can be megabytes); the chain only serves upper_dag leaves.
    need_lo, need_up = _needs_dags(problem, result, sub, fsc)
    if it is not None and getattr(it, "dag", None) is not None and (need_lo or need_up):
        lo, up = _dags(w, it, result.chain.value)
        if need_lo:
            cert["lower_dag"] = lo
        if need_up:
            cert["upper_dag"] = up
    if result.chain is not None and (paper or "upper_dag" in cert):
        cert["chain"] = [[w.sid[u], w.cidx[s], q(v)] for (s, u), v in result.chain.value.items()]
    if sub is not None:
        cert["subsolution"] = subsolution_block(problem, sub, w.cidx)
    if fsc is not None:
        cert["fsc"] = fsc_block(problem, fsc)
    return cert


def _needs_dags(problem, result, sub, fsc) -> tuple[bool, bool]:
    """Return whether the claimed lower / upper bound needs more evidence than the
    sub-solution (Σ_z P(z)·L_saw(b_z)) / the FSC (Σ_z P(z)·Σ_s b_z(s)·x(n_z, s)) give."""
    lo = sub is None or sum((pz * sub.value(dict(b)) for pz, b in problem.initial_beliefs),
                            Fraction(0)) < result.lower
    up = result.upper != float("inf") and (fsc is None or fsc.upper(problem) > result.upper)
    return lo, up


def _claim(cert: dict, result, epsilon, mode) -> None:
    """Add ε, the mode and the claimed bounds of a SolveResult to ``cert``."""
    eps = result.epsilon if epsilon is None else epsilon
    eps = Fraction(str(eps)) if isinstance(eps, float) else Fraction(eps)
    cert["epsilon"] = q(eps)
    cert["mode"] = mode or result.mode
    cert["claim"].update(lower=q(result.lower), upper=q(result.upper),
                         certified=bool(result.certified))


def state_win_certificate(problem, model_path, constants, win, result=None, epsilon=None,
                          mode=None) -> dict:
    """Return a certificate whose Win rests on the ``state_win`` block.

    Lists every state, the initial supports only, and ``state_win`` (W_MDP with MDP and
    τ-ranks, removal rounds of the other states, A(z) by a representative state), which
    ``checker/statewin.py`` replays (see ``symbolic/statewin.py`` for the math). With a
    SolveResult of ``--method bounds`` (``result``) it is a bounds certificate carrying the
    ``subsolution`` and ``fsc`` evidence: their checks need Allow only through A(V), which
    the checker derives from W (docs/certificate.md, *State-level Win*). The paper's
    evidence (σ_allow chain, belief DAGs) names supports and cannot be written here.
    """
    solve = result is not None
    sub = getattr(result, "subsolution", None)
    if solve and win.almost_sure and (sub is None or any(_needs_dags(
            problem, result, sub, getattr(result, "fsc", None)))):
        raise ModelError("cannot write a bounds certificate: Win was decided by the "
                         "state-level rule (symbolic/statewin.py), the belief supports were "
                         "not enumerated, and only the evidence of `--method bounds` "
                         "(sub-solution, FSC) can go with it; use `solve --method bounds` "
                         "or `surecost winning --cert` to certify Win")
    n = problem.n_states
    cert = _header(problem, model_path, constants, "bounds" if solve else "winning")
    cert["claim"] = {"almost_sure": bool(win.almost_sure)}
    if solve:
        _claim(cert, result, epsilon, mode)
    cert["states"] = [problem.state_name(s) for s in range(n)]
    cert["initial"] = [win.supports.index(u) for u in win.initial]
    ev = win.evidence()
    sups = []
    for u in win.supports:
        entry: dict = {"states": sorted(u), "win": u in win.win}
        if entry["win"]:
            entry["allow"] = [problem.actions[a] for a in win.allow[u]]
            entry["rank"] = [ev["tau_rank"][s] for s in sorted(u)]
        else:
            out = sorted(s for s in u if s not in win.w_states)
            entry["round"] = min(ev["removed"][s] for s in out)
            entry["trapped"] = out
        sups.append(entry)
    cert["supports"] = sups
    rep = {}
    for s in ev["winning"]:
        rep.setdefault(problem.obs[s], s)
    cert["state_win"] = {
        "winning": [[s, ev["mdp_rank"][s], ev["tau_rank"][s]] for s in ev["winning"]],
        "removed": [[s, r] for s, r in sorted(ev["removed"].items())],
        "actions": [[rep[z], [problem.actions[a] for a in acts]]
                    for z, acts in ev["actions"].items() if z in rep],
    }
    if solve and win.almost_sure:
        cert["subsolution"] = subsolution_block(problem, result.subsolution,
                                                {s: s for s in range(n)})
        if getattr(result, "fsc", None) is not None:
            cert["fsc"] = fsc_block(problem, result.fsc)
    return cert


def _int_weights(b: dict) -> dict[int, int]:
    """Return {state: w(s)} with gcd 1 and b = w/Σw (integers, no Fraction arithmetic)."""
    fs = [(s, Fraction(p)) for s, p in b.items() if p]
    den = lcm(*(p.denominator for _, p in fs))
    ws = {s: p.numerator * (den // p.denominator) for s, p in fs}
    g = gcd(*ws.values())
    return {s: k // g for s, k in ws.items()} if g != 1 else ws


def _table_vector(ws: dict[int, int], cidx: dict[int, int]) -> list[list[int]]:
    """Return the canonical vector [[state-table index, weight], …] of the integer
    weights ``ws`` (:func:`_int_weights`) of a belief."""
    return sorted([cidx[s], k] for s, k in ws.items())


def subsolution_block(problem, sub, cidx: dict[int, int] | None = None) -> dict:
    """Return the ``subsolution`` block of an ``evidence.SubSolution``.

    A point's belief is the canonical integer vector over the ``states`` table when all
    its states are listed there (``cidx``: model state -> table index), else a map from
    state names to probabilities (docs/certificate.md); corners are named.
    """
    name = problem.state_name
    cidx = cidx or {}
    # A point with v ≤ Lc(b) never lifts the sawtooth: dropping it changes nothing else
    # (a witness naming it values its successor by Lc, which that point's term cannot beat).
    # In integers: b = w/Σw, corners c(s) = ci(s)/cm, so v > Lc(b) iff v·Σw·cm > Σ w·ci.
    cm = lcm(1, *(Fraction(v).denominator for v in sub.corners.values()))
    ci = {s: int(Fraction(v) * cm) for s, v in sub.corners.items()}
    weights, keep = {}, []
    for i, (b, v) in enumerate(sub.points):
        w = _int_weights(b)
        v = Fraction(v)
        if v.numerator * sum(w.values()) * cm > v.denominator * sum(
                k * ci.get(s, 0) for s, k in w.items()):
            keep.append(i)
            weights[i] = w
    new = {i: k for k, i in enumerate(keep)}
    wit = getattr(sub, "witness", None)
    out = []
    for i in keep:
        b, v = sub.points[i]
        if all(s in cidx for s, pr in b.items() if pr):
            pt = {"belief": _table_vector(weights[i], cidx), "value": q(v)}
        else:
            pt = {"belief": {name(s): q(pr) for s, pr in sorted(b.items()) if pr},
                  "value": q(v)}
        if wit is not None:
            w: dict[str, dict[str, int]] = {}
            for (a, z), j in sorted(wit[i].items()):
                if j == FIB_WITNESS:  # valued by L_FIB
                    w.setdefault(problem.actions[a], {})[problem.obs_names[z]] = "fib"
                elif j in new:
                    w.setdefault(problem.actions[a], {})[problem.obs_names[z]] = new[j]
            pt["witness"] = w
        out.append(pt)
    block = {"corners": {name(s): q(v) for s, v in sorted(sub.corners.items())},
             "points": out}
    fib = getattr(sub, "fib", None)
    if fib:  # the fast informed bound: state -> action -> α_a(s) (evidence.SubSolution)
        acts = problem.actions
        block["fib"] = {name(s): {acts[a]: q(v) for a, v in sorted(row.items())}
                        for s, row in sorted(fib.items())}
    lat = getattr(sub, "lattice", None)
    if lat is not None and lat.points:  # the product lattice (symbolic/lattice.py)
        block["lattice"] = lattice_block(problem, lat)
    return block


def lattice_block(problem, lat) -> dict:
    """The ``lattice`` block: factor variables by name, levels, and the points as [base
    state name, level indices, value] (docs/certificate.md), in a deterministic order."""
    model = problem.model
    rep = lat.representatives()
    pts = [[model.state_name(rep[base]), list(ell), q(v)]
           for (base, ell), v in sorted(lat.points.items())]
    return {"variables": [model.variables[i].name for i in lat.variables],
            "levels": [q(x) for x in lat.levels], "points": pts}


def fsc_block(problem, fsc, starts=()) -> dict:
    """Return the ``fsc`` block of an ``evidence.FSC`` (see :func:`fsc_block_ids`)."""
    return fsc_block_ids(problem, fsc, starts)[0]


def fsc_block_ids(problem, fsc, starts=()) -> tuple[dict, dict[int, int]]:
    """Return the ``fsc`` block cut to the reachable product chain, and the node numbering.

    Pairs (n, s) are explored from the initial pairs (and ``starts``, pairs where a DAG
    hands over); nodes are renumbered in discovery order, ``next`` keeps only observations
    that can follow, values are written on exactly the reachable pairs (0 on T).
    """
    p = problem
    pairs = [(fsc.initial[p.obs[b[0][0]]], s) for _, b in p.initial_beliefs for s, _ in b
             ] if fsc.initial else []
    pairs += list(starts)
    seen = set(pairs)
    todo = list(pairs)
    used: dict[int, set[int]] = {n: set() for n, _ in pairs}
    while todo:
        n, s = todo.pop()
        if s in p.target:
            continue
        for t, _ in p.succ[s].get(fsc.actions[n], ()):  # (not enabled: the checker says so)
            z = p.obs[t]
            m = fsc.next[n].get(z)
            if m is None:
                continue
            used.setdefault(n, set()).add(z)
            used.setdefault(m, set())
            if (m, t) not in seen:
                seen.add((m, t))
                todo.append((m, t))
    order = sorted(used)
    ids = {n: i for i, n in enumerate(order)}
    at: dict[int, list[int]] = {}
    for n, s in sorted(seen):
        at.setdefault(n, []).append(s)
    nodes = []
    for n in order:
        vals = {s: fsc.values.get((n, s), Fraction(0) if s in p.target else None)
                for s in at[n]}
        nodes.append({"action": p.actions[fsc.actions[n]],
                      "next": {p.obs_names[z]: ids[fsc.next[n][z]] for z in sorted(used[n])
                               if z in fsc.next[n]},
                      "values": {p.state_name(s): q(v) for s, v in vals.items()
                                 if v is not None}})
    out = {"nodes": nodes}
    if fsc.initial:
        out["initial"] = {p.obs_names[p.obs[b[0][0]]]: ids[fsc.initial[p.obs[b[0][0]]]]
                          for _, b in p.initial_beliefs}
    return out, ids


def _dags(w: _Writer, it, x) -> tuple[dict, dict]:
    """Return (lower_dag, upper_dag) from H4's BeliefDAG, strategy and closed solution."""
    dag = it.dag
    p = w.p
    tot = [sum(key[1::2]) for key in dag.nodes]

    def val_of_edge(i, edge, vals):  # c(b,a) + Σ_z P(z) V(child)
        _, c, live, _ = edge
        v = Fraction(c, dag.L * tot[i])
        for g, j in live:
            v += Fraction(g * tot[j], dag.D * tot[i]) * vals[j]
        return v

    def edge(i, a):
        return next(e for e in dag.edges[i] if e[0] == a)

    if it.closed is not None:
        value, policy = it.closed.value, it.closed.policy
        ids, order = {}, []
        todo = [i for _, i in dag.roots]
        while todo:
            i = todo.pop()
            if i in ids:
                continue
            ids[i] = len(order)
            order.append(i)
            if not dag.is_target[i]:
                for _, _, live, tgt in dag.edges[i]:
                    todo.extend(j for _, j in live + tgt)
        lo_nodes, up_nodes = [], []
        kids = {}
        for i in order:
            nd = {"belief": w.belief(dag.nodes[i]),
                  "value": "0" if dag.is_target[i] else q(value[i])}
            un = dict(nd)
            if not dag.is_target[i]:
                nd["succ"] = {p.actions[a]: [ids[j] for _, j in live + tgt]
                              for a, _, live, tgt in dag.edges[i]}
                un["action"] = p.actions[policy[i]]
                _, _, live, tgt = edge(i, policy[i])
                un["succ"] = kids[i] = [ids[j] for _, j in live + tgt]
            lo_nodes.append(nd)
            up_nodes.append(un)
        pred: dict[int, list[int]] = {}
        for i, cs in kids.items():
            for c in cs:
                pred.setdefault(c, []).append(ids[i])
        rank = _bfs([ids[i] for i in order if dag.is_target[i]], pred)
        for n, un in enumerate(up_nodes):
            un["rank"] = rank.get(n, len(order) + 1)
        roots = [ids[i] for _, i in dag.roots]
        return ({"horizon": None, "roots": roots, "nodes": lo_nodes},
                {"horizon": None, "roots": roots, "nodes": up_nodes})

    # Finite horizon k: lower values at every (depth, node) of the layers.
    k = dag.k
    lo_ids: dict = {}
    lo_nodes: list[dict] = []

    def lo_node(key, i, steps, value, succ=None):
        lo_ids[key] = len(lo_nodes)
        nd = {"belief": w.belief(dag.nodes[i]), "value": value}
        if steps is not None:
            nd["steps"] = steps
        lo_nodes.append(nd)
        return nd

    targets = set()
    for d in range(k + 1):
        for i in dag.layers[d]:
            r = k - d
            rv = dag.vals[r][i][0]
            lo_node((d, i), i, r, q(Fraction(rv, dag.D ** r * dag.L * tot[i])))
            if d < k:
                for _, _, _, tgt in dag.edges[i]:
                    targets.update(j for _, j in tgt)
    targets.update(i for _, i in dag.roots if dag.is_target[i])
    for j in sorted(targets):
        lo_node(("T", j), j, None, "0")
    for d in range(k):
        for i in dag.layers[d]:
            lo_nodes[lo_ids[(d, i)]]["succ"] = {
                p.actions[a]: [lo_ids[(d + 1, j)] for _, j in live] + [lo_ids[("T", j)]
                                                                       for _, j in tgt]
                for a, _, live, tgt in dag.edges[i]}
    lo_roots = [lo_ids[("T", i)] if dag.is_target[i] else lo_ids[(0, i)] for _, i in dag.roots]

    # Upper: the strategy σ*_j (choices per depth), leaves at depth j valued by x.
    st = it.strategy
    j = st.k
    up_nodes: list[dict] = []
    up_ids: dict = {}
    values: dict = {}

    def leaf_value(i):
        u = frozenset(dag.nodes[i][0::2])
        key = dag.nodes[i]
        return sum((Fraction(wt, tot[i]) * x[(s, u)] for s, wt in zip(key[0::2], key[1::2])),
                   Fraction(0))

    frontier = {i for _, i in dag.roots if not dag.is_target[i]}
    # Evaluate bottom-up: depth j leaves, then depth j-1 … 0.
    last = set()
    for d in range(j):
        for i, a in st.choices[d].items():
            _, _, live, _ = edge(i, a)
            if d + 1 == j:
                last.update(jj for _, jj in live)
    if j == 0:
        last = frontier
    for i in last:
        values[(j, i)] = leaf_value(i)
    for d in range(j - 1, -1, -1):
        for i, a in st.choices[d].items():
            e = edge(i, a)
            _, c, live, _ = e
            v = Fraction(c, dag.L * tot[i])
            for g, jj in live:
                v += Fraction(g * tot[jj], dag.D * tot[i]) * values[(d + 1, jj)]
            values[(d, i)] = v

    def up_node(key, i, steps, value):
        up_ids[key] = len(up_nodes)
        nd = {"belief": w.belief(dag.nodes[i]), "value": value}
        if steps is not None:
            nd["steps"] = steps
        up_nodes.append(nd)

    for (d, i), v in sorted(values.items()):
        up_node((d, i), i, j - d, q(v))
    utargets = {i for _, i in dag.roots if dag.is_target[i]}
    for d in range(j):
        for i, a in st.choices[d].items():
            utargets.update(jj for _, jj in edge(i, a)[3])
    for t in sorted(utargets):
        up_node(("T", t), t, None, "0")
    for d in range(j):
        for i, a in st.choices[d].items():
            _, _, live, tgt = edge(i, a)
            nd = up_nodes[up_ids[(d, i)]]
            nd["action"] = p.actions[a]
            nd["succ"] = [up_ids[(d + 1, jj)] for _, jj in live] + [up_ids[("T", t)]
                                                                    for _, t in tgt]
    up_roots = [up_ids[("T", i)] if dag.is_target[i] else up_ids[(0, i)] for _, i in dag.roots]
    return ({"horizon": k, "roots": lo_roots, "nodes": lo_nodes},
            {"horizon": j, "roots": up_roots, "nodes": up_nodes})


def write_certificate(path, problem, model_path, constants, result, epsilon=None,
                      mode=None) -> dict:
    """Build the certificate and write it to ``path`` atomically; return it."""
    cert = build_certificate(problem, model_path, constants, result, epsilon, mode)
    from surecost.fileio import write_atomically

    # json.dumps, not json.dump: dump streams through the pure-Python encoder, dumps uses
    # the C one (4x faster on a large certificate; the text is its size in memory).
    write_atomically(path, json.dumps(cert, separators=(",", ":"), ensure_ascii=False), "\n")
    return cert


def write(result, path, args) -> dict:
    """Write the certificate of ``result`` for the CLI (``args``: model, const, …)."""
    problem = result.problem if hasattr(result, "problem") else None
    if problem is None:
        raise TypeError("write() needs a SolveResult; use write_certificate for a WinResult")
    return write_certificate(path, problem, args.model, getattr(args, "const", None), result)
