"""Certificates for the bounds beyond the paper: FSC (upper) and sub-solution (lower).

Evidence is made by hand from exact solutions of small models (the closed belief MDPs of
models/): the optimal stationary belief policy as an FSC with its exact product-chain
values, the exact values at the reachable beliefs as sub-solution points. It verifies;
wrong evidence fails with the named obligation (symbolic/evidence.py, DESIGN §6).
"""

from __future__ import annotations

import copy
import json
from fractions import Fraction
from functools import lru_cache
from math import gcd, lcm
from types import SimpleNamespace

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_cert_roundtrip import certify, recheck, tmp_model, TMP_MODELS

from surecost import api
from surecost.checker.check import NOT_VERIFIED, VERIFIED
from surecost.grammar import load_model
from surecost.symbolic.certificate import build_certificate, fsc_block_ids, q
from surecost.symbolic.evidence import FSC, SubSolution

# s0 --a--> 1/2 s1, 1/2 s0;  s0 --b--> s3 (a zero-cost trap);  s1 --c--> goal s2.
# Only [c] is enabled in s1, s2, s3. optCost = 3 (a, then c).
TRAP = """pomdp
observable "o" = s;
module m
  s : [0..3];
  [a] s=0 -> 1/2:(s'=1) + 1/2:(s'=0);
  [b] s=0 -> (s'=3);
  [c] s>0 -> (s'=s=1 ? 2 : s);
endmodule
init s=0 endinit
label "goal" = s=2;
rewards "unit" s<2 : 1; endrewards
"""
TMP_MODELS.setdefault("trap0", (TRAP, "3"))


def _belief(cert, problem, nd) -> dict[int, Fraction]:
    index = problem.model.state_index()
    tot = sum(k for _, k in nd["belief"])
    return {index[cert["states"][j]]: Fraction(k, tot) for j, k in nd["belief"]}


def _solve(rows: dict, const: dict) -> dict:
    """Solve x = const + Σ rows·x exactly (Gauss-Jordan on Fractions; small systems)."""
    keys = sorted(rows)
    ix = {k: i for i, k in enumerate(keys)}
    n = len(keys)
    m = [[Fraction(0)] * (n + 1) for _ in range(n)]
    for k in keys:
        i = ix[k]
        m[i][i] += 1
        for j, pr in rows[k]:
            m[i][ix[j]] -= pr
        m[i][n] = const[k]
    for c in range(n):
        r = next(r for r in range(c, n) if m[r][c] != 0)
        m[c], m[r] = m[r], m[c]
        piv = m[c][c]
        m[c] = [v / piv for v in m[c]]
        for r in range(n):
            if r != c and m[r][c] != 0:
                f = m[r][c]
                m[r] = [a - f * b for a, b in zip(m[r], m[c])]
    return {k: m[ix[k]][n] for k in keys}


def fsc_values(problem, actions, nxt, starts) -> dict:
    """Return the exact expected cost x(n, s) on the product chain reachable from starts."""
    seen, todo, rows, const = set(starts), list(starts), {}, {}
    while todo:
        n, s = todo.pop()
        if s in problem.target:
            rows[(n, s)], const[(n, s)] = [], Fraction(0)
            continue
        a = actions[n]
        rows[(n, s)] = [((nxt[n][problem.obs[t]], t), pr) for t, pr in problem.succ[s][a]]
        const[(n, s)] = problem.cost[s][a]
        for pair, _ in rows[(n, s)]:
            if pair not in seen:
                seen.add(pair)
                todo.append(pair)
    return _solve(rows, const)


@lru_cache(maxsize=None)
def evidence(name: str):
    """Return (FSC, SubSolution, exact value, paper result) from an exact lower_dag.

    The FSC has one node per belief node, playing the action that attains the minimum
    (lower = upper, so it is optimal); the points are the node values.
    """
    cert, problem = certify(name)  # closure: the exact solution of the belief MDP
    res = api.solve(load_model(_path(name)), 'R{"unit"}min=? [F "goal"]')
    assert cert["claim"]["lower"] == cert["claim"]["upper"]
    lo = cert["lower_dag"]
    beliefs = [_belief(cert, problem, nd) for nd in lo["nodes"]]
    vals = [Fraction(nd["value"]) for nd in lo["nodes"]]
    actions, nxt = [], []
    for nd, b, v in zip(lo["nodes"], beliefs, vals):
        act, succ = problem.enabled(min(b))[0], {}
        for an, kids in nd.get("succ", {}).items():
            a = problem.actions.index(an)
            byb = {tuple(sorted(beliefs[c].items())): c for c in kids}
            r = sum(b[s] * problem.cost[s][a] for s in b) + sum(
                pz * vals[byb[tuple(sorted(bz.items()))]] for pz, bz in _update(problem, b, a))
            if r == v:
                act, succ = a, {problem.obs[min(beliefs[c])]: c for c in kids}
                break
        else:
            assert all(s in problem.target for s in b), "a leaf that is not a target"
        actions.append(act)
        nxt.append(succ)
    initial = {problem.obs[min(beliefs[r])]: r for r in lo["roots"]}
    starts = [(r, s) for r in lo["roots"] for s in beliefs[r]]
    fsc = FSC(actions, nxt, initial, fsc_values(problem, actions, nxt, starts))
    points = [(b, v) for b, v in zip(beliefs, vals) if not all(s in problem.target for s in b)]
    return fsc, SubSolution({}, points), Fraction(cert["claim"]["lower"]), res


def with_witnesses(problem, win, sub) -> SubSolution:
    """Return ``sub`` with witness[i][(a, z)] = the point with the largest sawtooth term at
    b_i^{a,z} (evidence.py; in a closed belief MDP the successor itself, λ = 1)."""
    def lc(b):
        return sum((p * sub.corners.get(s, Fraction(0)) for s, p in b.items()), Fraction(0))

    def term(j, b):
        bj, vj = sub.points[j]
        return min(b.get(s, Fraction(0)) / p for s, p in bj.items()) * (vj - lc(bj))

    wit = []
    for bi, _ in sub.points:
        mine = {}
        for a in win.allow[frozenset(bi)]:
            for _, b in _update(problem, bi, a):
                if min(b) in problem.target:
                    continue
                j = max(range(len(sub.points)), key=lambda j: term(j, b))
                if term(j, b) > 0:
                    mine[(a, problem.obs[min(b)])] = j
        wit.append(mine)
    return SubSolution(sub.corners, sub.points, wit)


def witness_cert(name: str = "cheese_small"):
    """The exact evidence of ``name`` with witnesses (one point per successor)."""
    _, sub, _, res = evidence(name)
    return bounds_cert(name, sub=with_witnesses(res.problem, res.win, sub))


def _path(name):
    from test_cert_roundtrip import model_path

    return model_path(name)


def bounds_cert(name: str, fsc=None, sub=None, lower=None, upper=None, keep_dags=False):
    """Write a certificate through the writer for a result carrying fsc/subsolution."""
    f, s, v, res = evidence(name)
    fsc = f if fsc is None else fsc
    sub = s if sub is None else sub
    lower = (sub.value(dict(res.problem.initial_beliefs[0][1])) if len(
        res.problem.initial_beliefs) == 1 else v) if lower is None else lower
    upper = (fsc.upper(res.problem)) if upper is None else upper
    result = SimpleNamespace(problem=res.problem, win=res.win, chain=res.chain,
                             iteration=res.iteration if keep_dags else None, fsc=fsc,
                             subsolution=sub, lower=lower, upper=upper, epsilon=res.epsilon,
                             mode=res.mode, certified=upper - lower <= res.epsilon * lower)
    return json.loads(json.dumps(build_certificate(res.problem, _path(name), {}, result))), \
        res.problem


def status(rep) -> dict[str, str]:
    return {n: s for n, s, _ in rep.obligations}


def failed(rep) -> str:
    return next(n for n, s, _ in rep.obligations if s == "FAILED")


CASES = ["fig3", "cheese_small", "robot_ran", "hidden_target", "rounds_half", "trap0"]


@pytest.mark.parametrize("name", CASES)
def test_exact_evidence_verifies(name):
    cert, problem = bounds_cert(name)
    rep = recheck(cert, name, problem)
    assert rep.verdict == VERIFIED, rep.lines()
    _, _, v, _ = evidence(name)
    assert Fraction(cert["claim"]["lower"]) == v == Fraction(cert["claim"]["upper"])
    names = [n for n, _, _ in rep.obligations]
    assert "lower_dag" not in names and "upper_dag" not in names, names
    for ob in ("subsolution-corners", "subsolution-points", "subsolution-lower",
               "fsc-actions", "fsc-inductive", "fsc-reaches-target", "fsc-upper"):
        assert status(rep)[ob] == "ok", ob


def test_dags_are_dropped_where_the_fsc_and_subsolution_prove_the_claim():
    """The closure stage's DAGs (and the σ_allow chain their leaves use) are left out when
    the sub-solution and the FSC already give the claimed bounds: the claim is still the
    best bound of the evidence given."""
    cert, problem = bounds_cert("robot_ran", keep_dags=True)
    assert "fsc" in cert and "subsolution" in cert
    assert not {"lower_dag", "upper_dag", "chain"} & set(cert), sorted(cert)
    assert recheck(cert, "robot_ran", problem).verdict == VERIFIED
    bad = copy.deepcopy(cert)
    bad["claim"]["lower"] = "7"  # true but weaker than the evidence: not the claim it proves
    assert failed(recheck(bad, "robot_ran", problem)) == "bounds"


def test_witness_certificate_verifies_and_each_wrong_witness_fails():
    cert, problem = witness_cert()
    assert recheck(cert, "cheese_small", problem).verdict == VERIFIED
    pts = cert["subsolution"]["points"]
    assert all("witness" in pt for pt in pts) and any(pt["witness"] for pt in pts)
    i = next(i for i, pt in enumerate(pts) if pt["witness"])
    an, by = next(iter(pts[i]["witness"].items()))
    zn = next(iter(by))
    for change in ("range", "action", "observation"):
        bad = copy.deepcopy(cert)
        w = bad["subsolution"]["points"][i]["witness"]
        if change == "range":
            w[an][zn] = len(pts)
        elif change == "action":
            w["no such action"] = w.pop(an)
        else:
            w[an]["no such observation"] = w[an].pop(zn)
        rep = recheck(bad, "cheese_small", problem)
        assert failed(rep) == "subsolution-corners", rep.lines()  # read with the corners
    # Exact evidence is tight: with no witness at all, some point's backup falls below v
    # (its successors valued by the corners, which are 0 here).
    bad = copy.deepcopy(cert)
    for pt in bad["subsolution"]["points"]:
        pt["witness"] = {}
    assert failed(recheck(bad, "cheese_small", problem)) == "subsolution-points"
    # without the field every successor gets the full sawtooth again
    for pt in bad["subsolution"]["points"]:
        del pt["witness"]
    assert recheck(bad, "cheese_small", problem).verdict == VERIFIED


def _mut(name, fn):
    cert, problem = bounds_cert(name)
    cert = copy.deepcopy(cert)
    fn(cert, problem)
    rep = recheck(cert, name, problem)
    assert rep.verdict == NOT_VERIFIED, rep.lines()
    return failed(rep), rep


def _bump(x: str, d: Fraction) -> str:
    return q(Fraction(x) + d)


def test_point_value_too_high():
    def f(c, p):
        c["subsolution"]["points"][0]["value"] = _bump(c["subsolution"]["points"][0]["value"],
                                                       Fraction(1, 1000))
    assert _mut("cheese_small", f)[0] == "subsolution-points"


def test_point_on_target_belief():
    def f(c, p):
        t = min(p.target)
        c["subsolution"]["points"].append({"belief": {p.state_name(t): "1"}, "value": "0"})
    assert _mut("cheese_small", f)[0] == "subsolution-points"


def test_target_corner_not_zero():
    def f(c, p):
        c["subsolution"]["corners"][p.state_name(min(p.target))] = "1/2"
    assert _mut("fig3", f)[0] == "subsolution-corners"


def test_corner_too_high():
    def f(c, p):
        c["subsolution"]["corners"][p.state_name(0)] = "1000"
    assert _mut("cheese_small", f)[0] == "subsolution-corners"


def test_claimed_lower_above_sawtooth():
    def f(c, p):
        c["claim"]["lower"] = _bump(c["claim"]["lower"], Fraction(1, 1000))
    assert _mut("robot_ran", f)[0] == "subsolution-lower"


def test_fsc_value_too_low():
    def f(c, p):
        nd = next(n for n in c["fsc"]["nodes"] if any(v != "0" for v in n["values"].values()))
        k = next(k for k, v in nd["values"].items() if v != "0")
        nd["values"][k] = _bump(nd["values"][k], Fraction(-1, 1000))
    assert _mut("robot_ran", f)[0] == "fsc-inductive"


def test_claimed_upper_below_fsc():
    def f(c, p):
        c["claim"]["upper"] = _bump(c["claim"]["upper"], Fraction(-1, 1000))
    assert _mut("cheese_small", f)[0] == "fsc-upper"


def test_missing_next():
    def f(c, p):
        nd = next(n for n in c["fsc"]["nodes"] if n["next"])
        del nd["next"][sorted(nd["next"])[0]]
    assert _mut("cheese_small", f)[0] == "fsc-actions"


def test_node_plays_an_action_not_enabled():
    def f(c, p):
        nd = next(n for n in c["fsc"]["nodes"] if n["action"] == "c" and n["next"])
        nd["action"] = "a"
    which, rep = _mut("trap0", f)
    assert which == "fsc-actions" and "not enabled" in dict(
        (n, w) for n, _, w in rep.obligations)["fsc-actions"], rep.lines()


def test_trap_with_zero_cost_needs_the_graph_check():
    """Playing b leads to a zero-cost trap: x = 1 at s0, 0 in the trap satisfies x ≥ c + Px,
    but the goal is never reached; only the graph check refuses the upper bound 1 < 3."""
    _, sub, _, res = evidence("trap0")
    p = res.problem
    s0, s3 = (p.model.state_index()[f"s={i}"] for i in (0, 3))
    acts = [p.actions.index("b"), p.actions.index("c")]
    nxt = [{p.obs[s3]: 1}, {p.obs[s3]: 1}]
    fsc = FSC(acts, nxt, {p.obs[s0]: 0}, {(0, s0): Fraction(1), (1, s3): Fraction(0)})
    cert, problem = bounds_cert("trap0", fsc=fsc, upper=Fraction(1), lower=Fraction(1))
    rep = recheck(cert, "trap0", problem)
    assert failed(rep) == "fsc-reaches-target", rep.lines()
    assert status(rep)["fsc-inductive"] == "ok"


def test_point_on_a_losing_support_is_unconstrained():
    """{s0, B} in fig3 is losing: A = ∅ there (both actions reach a superset of the proven
    losing {B}), so any value passes and it never lifts L at winning beliefs."""
    fsc, sub, _, res = evidence("fig3")
    p = res.problem
    s0, b = (p.model.state_index()[f"s={i}"] for i in (0, 2))
    big = SubSolution({}, sub.points + [({s0: Fraction(1, 2), b: Fraction(1, 2)},
                                         Fraction(1000))])
    cert, problem = bounds_cert("fig3", sub=big)
    assert recheck(cert, "fig3", problem).verdict == VERIFIED


def test_unlisted_support_keeps_only_allowed_successors():
    """A point on an unreachable belief is checked against A(V): cheese_small's
    corners at MDP values (a valid lower bound) pass at every unlisted singleton."""
    fsc, sub, _, res = evidence("cheese_small")
    p = res.problem
    # fully observable values by exact value iteration to the fixpoint (small maze)
    v = {s: Fraction(0) for s in range(p.n_states)}
    for _ in range(60):
        v = {s: Fraction(0) if s in p.target else min(
            p.cost[s][a] + sum(pr * v[t] for t, pr in p.succ[s][a]) for a in p.succ[s])
             for s in range(p.n_states)}
    corners = {s: x for s, x in v.items() if s not in p.target}
    cert, problem = bounds_cert("cheese_small", sub=SubSolution(corners, sub.points))
    assert recheck(cert, "cheese_small", problem).verdict == VERIFIED
    corners[min(corners)] += 1
    cert, problem = bounds_cert("cheese_small", sub=SubSolution(corners, sub.points))
    assert failed(recheck(cert, "cheese_small", problem)) == "subsolution-corners"


def test_states_are_named_and_unknown_names_fail():
    cert, problem = bounds_cert("fig3")
    assert set(cert["fsc"]["initial"]) == {"at_goal=false"}
    assert all(set(n["values"]) <= set(cert["states"]) for n in cert["fsc"]["nodes"])
    bad = copy.deepcopy(cert)
    bad["subsolution"]["points"][0]["belief"] = {"s=7": "1"}
    assert failed(recheck(bad, "fig3", problem)) == "subsolution-corners"
    bad = copy.deepcopy(cert)
    bad["fsc"]["nodes"][0]["next"]["nowhere"] = 0
    assert failed(recheck(bad, "fig3", problem)) == "fsc-actions"


# -- finite-horizon DAGs with valued leaves ------------------------------------------------
def _update(problem, b, a):
    u: dict[int, Fraction] = {}
    for s, pr in b.items():
        for t, q_ in problem.succ[s][a]:
            u[t] = u.get(t, Fraction(0)) + pr * q_
    out = {}
    for t, m in u.items():
        out.setdefault(problem.obs[t], {})[t] = m
    return [(sum(d.values()), {t: m / sum(d.values()) for t, m in d.items()})
            for d in out.values()]


def revalue(cert, problem, name, leaf):
    """Recompute the values of a finite-horizon DAG bottom-up with leaf(i, b) at 0 steps."""
    dag = cert[name]
    nodes = dag["nodes"]
    bs = [_belief(cert, problem, nd) for nd in nodes]
    order = sorted(range(len(nodes)), key=lambda i: nodes[i].get("steps", -1))
    val: dict[int, Fraction] = {}
    for i in order:
        nd, b = nodes[i], bs[i]
        if all(s in problem.target for s in b):
            val[i] = Fraction(0)
        elif nd["steps"] == 0:
            val[i] = leaf(i, b)
        else:
            succ = nd["succ"] if isinstance(nd["succ"], dict) else {nd["action"]: nd["succ"]}
            best = None
            for an, kids in succ.items():
                a = problem.actions.index(an)
                byb = {tuple(sorted(bs[c].items())): c for c in kids}
                r = sum(b[s] * problem.cost[s][a] for s in b) + sum(
                    pz * val[byb[tuple(sorted(bz.items()))]] for pz, bz in _update(problem, b, a))
                best = r if best is None or r < best else best
            val[i] = best
        nd["value"] = q(val[i])
    return sum(pz * val[r] for (pz, _), r in zip(problem.initial_beliefs, dag["roots"]))


@lru_cache(maxsize=None)
def valued_leaves_cert(name: str = "robot_ran"):
    """robot_ran at a finite horizon: lower leaves Lc with corners c_s = min_a c(s,a), upper
    leaves continued by the closed optimal FSC in the node of the leaf's belief."""
    cert, problem = certify(name, closure=False)
    cert = copy.deepcopy(cert)
    fsc, sub, v, res = evidence(name)
    corners = {s: min(problem.cost[s].values()) for s in range(problem.n_states)
               if s not in problem.target}
    cert["subsolution"] = {"corners": {problem.state_name(s): q(x) for s, x in corners.items()},
                           "points": []}
    cert["lower_dag"]["leaves"] = "corners"
    lower = revalue(cert, problem, "lower_dag",
                    lambda i, b: sum(pr * corners[s] for s, pr in b.items()))
    # FSC node per belief of the closed solution; leaves continue in the matching node.
    closed, _ = certify(name)
    node_of = {tuple(sorted(_belief(closed, problem, nd).items())): i
               for i, nd in enumerate(closed["upper_dag"]["nodes"])}
    ups = cert["upper_dag"]["nodes"]
    leaves = {i: node_of[tuple(sorted(_belief(cert, problem, nd).items()))]
              for i, nd in enumerate(ups) if nd.get("steps") == 0
              and not all(s in problem.target for s in _belief(cert, problem, nd))}
    starts = [(n, s) for i, n in leaves.items() for s in _belief(cert, problem, ups[i])]
    x = fsc_values(problem, fsc.actions, fsc.next, starts)
    cfsc = FSC(fsc.actions, fsc.next, {}, x)
    block, ids = fsc_block_ids(problem, cfsc, starts)
    cert["fsc"] = block
    for i, n in leaves.items():
        ups[i]["continue"] = ids[n]
    upper = revalue(cert, problem, "upper_dag",
                    lambda i, b: sum(pr * x[(leaves[i], s)] for s, pr in b.items()))
    eps = Fraction(cert["epsilon"])
    cert["claim"].update(lower=q(lower), upper=q(upper), certified=upper - lower <= eps * lower)
    return cert, problem, lower, upper


def test_dag_leaves_valued_by_corners_and_continuation():
    cert, problem, lower, upper = valued_leaves_cert()
    old, _ = certify("robot_ran", closure=False)
    assert Fraction(old["claim"]["lower"]) < lower <= Fraction(29, 4) <= upper < Fraction(
        old["claim"]["upper"])
    assert "initial" not in cert["fsc"]
    rep = recheck(cert, "robot_ran", problem)
    assert rep.verdict == VERIFIED, rep.lines()
    assert status(rep)["fsc-upper"] == "ok" and status(rep)["lower_dag"] == "ok"


def test_dag_leaf_mutants_fail():
    cert, problem, _, _ = valued_leaves_cert()
    bad = copy.deepcopy(cert)
    bad["lower_dag"]["leaves"] = "zero"
    assert failed(recheck(bad, "robot_ran", problem)) == "lower_dag"
    bad = copy.deepcopy(cert)
    del bad["subsolution"]
    assert failed(recheck(bad, "robot_ran", problem)) == "lower_dag"
    bad = copy.deepcopy(cert)
    leaf = next(nd for nd in bad["upper_dag"]["nodes"] if "continue" in nd)
    del leaf["continue"]  # σ_allow's chain takes over: another value
    assert failed(recheck(bad, "robot_ran", problem)) in ("fsc-actions", "upper_dag")
    bad = copy.deepcopy(cert)
    nd = next(nd for nd in bad["fsc"]["nodes"] if any(v != "0" for v in nd["values"].values()))
    k = next(k for k, v in nd["values"].items() if v != "0")
    nd["values"][k] = _bump(nd["values"][k], Fraction(1, 1000))
    assert failed(recheck(bad, "robot_ran", problem)) in ("fsc-inductive", "upper_dag")


def test_not_almost_sure_claims_take_no_bounds_evidence():
    cert, problem = certify("stuck")
    bad = copy.deepcopy(cert)
    bad["subsolution"] = {"corners": {}, "points": []}
    assert failed(recheck(bad, "stuck", problem)) == "subsolution-corners"
    assert tmp_model("stuck").exists()


def test_upper_inf_without_a_controller():
    cert, problem = bounds_cert("fig3")
    bare = copy.deepcopy(cert)
    del bare["fsc"]
    bare["claim"].update(upper="inf", certified=False)
    rep = recheck(bare, "fig3", problem)
    assert rep.verdict == VERIFIED, rep.lines()
    bad = copy.deepcopy(cert)
    bad["claim"].update(upper="inf", certified=False)  # the FSC proves more than claimed
    assert failed(recheck(bad, "fig3", problem)) == "bounds"
    bare["claim"]["certified"] = True
    assert failed(recheck(bare, "fig3", problem)) == "criterion"


# -- round trip: solve --method bounds --cert, then check -----------------------------------
@pytest.mark.parametrize("name,limit", [("fig3", None), ("cheese_small", None),
                                        ("robot_ran", None),
                                        ("rounds_half", None),
                                        ("trap0", None), ("grid4x3", 1.0)])
def test_method_bounds_certificates_verify(name, limit):
    from test_cert_roundtrip import MODELS

    path = MODELS / "grid4x3.prism" if name == "grid4x3" else _path(name)
    res = api.solve(load_model(path), 'R{"unit"}min=? [F "goal"]', method="bounds",
                    time_limit=limit)
    cert = json.loads(json.dumps(build_certificate(res.problem, path, {}, res)))
    assert "subsolution" in cert
    assert "fsc" in cert or "upper_dag" in cert or cert["claim"]["upper"] == "inf", cert.keys()
    from surecost.checker.check import check

    rep = check(cert, path.read_bytes(), lambda consts: res.problem)
    assert rep.verdict == VERIFIED, rep.lines()
    assert (Fraction(cert["claim"]["lower"]), cert["claim"]["upper"]) == (
        res.lower, q(res.upper))
    if name == "rounds_half":  # two initial beliefs: no exact closure, a tight interval
        lo, up = Fraction(cert["claim"]["lower"]), Fraction(cert["claim"]["upper"])
        assert lo <= Fraction(1, 2) <= up and up - lo < Fraction(1, 10**6), (lo, up)
    elif limit is None:
        assert cert["claim"]["lower"] == cert["claim"]["upper"] == TMP_MODELS.get(
            name, (None, cert["claim"]["lower"]))[1] or name not in TMP_MODELS


def test_cli_method_bounds_cert_check(tmp_path):
    import subprocess
    import sys

    from test_cert_roundtrip import MODELS

    model, cert = MODELS / "cheese_small.prism", tmp_path / "c.json"
    run = [sys.executable, "-m", "surecost"]
    out = subprocess.run(run + ["solve", str(model), "--prop", 'R{"unit"}min=? [F "goal"]',
                                "--method", "bounds", "-q", "--cert", str(cert)],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    out = subprocess.run(run + ["check", str(model), str(cert)], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.splitlines()[-1] == "s VERIFIED", out.stdout
    assert "c fsc-reaches-target: ok" in out.stdout and "c subsolution-points: ok" in out.stdout


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_sawtooth_of_the_checker_is_the_exact_one(data):
    """The checker's L̂ (integer weights, float preselection among many points of one
    support) equals Σw·SubSolution.value (plain exact evaluation) on random beliefs."""
    from surecost.checker.check import _Checker

    cert, problem = bounds_cert("cheese_large")
    by_obs: dict[int, list[int]] = {}
    for s in range(problem.n_states):
        if s not in problem.target:
            by_obs.setdefault(problem.obs[s], []).append(s)
    cls = max(by_obs.values(), key=len)
    assert len(cls) >= 3
    weights = st.integers(1, 40)

    def belief(sup):
        ws = [data.draw(weights) for _ in sup]
        return {s: Fraction(w, sum(ws)) for s, w in zip(sup, ws)}

    sup = data.draw(st.lists(st.sampled_from(cls), min_size=2, max_size=3, unique=True))
    corners = {s: Fraction(data.draw(st.integers(0, 5))) for s in cls}
    points = [(belief(sup), Fraction(data.draw(st.integers(42, 300)), 7))  # above corners
              for _ in range(data.draw(st.integers(9, 30)))]
    points += [(belief([s]), Fraction(data.draw(st.integers(0, 9)))) for s in cls[:2]]
    sub = SubSolution(corners, points)
    c = copy.deepcopy(cert)
    c["subsolution"] = {"corners": {problem.state_name(s): q(v) for s, v in corners.items()},
                        "points": [{"belief": {problem.state_name(s): q(p) for s, p in b.items()},
                                    "value": q(v)} for b, v in points]}
    ck = _Checker(c, b"", lambda consts: problem, {})
    for ob in ("model_build", "states", "initial", "reachable", "allow", "winning", "losing"):
        getattr(ck, "ob_" + ob)()
    ck._read_subsolution()
    assert any(len(rows) > 8 for rows in ck.pgroup.values())  # the float preselection runs
    for _ in range(5):
        b = belief(data.draw(st.lists(st.sampled_from(cls), min_size=1, max_size=4, unique=True)))
        den = lcm(*(p.denominator for p in b.values()))
        w = {s: int(p * den) for s, p in b.items()}
        key = tuple(sorted((s, k // gcd(*w.values())) for s, k in w.items()))
        assert ck._lhat(key) == sum(k for _, k in key) * sub.value(b)


def test_upper_from_the_paper_dag_next_to_a_subsolution():
    """An upper bound that is σ*_k's exact value is proven by the paper's upper_dag (and the
    σ_allow chain): the writer keeps the DAG whose bound is the claim and drops the other."""
    from surecost.symbolic.chain import solve_chain
    from surecost.symbolic.iteration import algorithm1

    _, sub, v, res = evidence("rounds_half")
    p = res.problem
    chain = solve_chain(p, res.win)
    it = algorithm1(p, res.win, chain, Fraction(0), "mult", max_beliefs=1000)
    sub = SubSolution({}, [(b, x - Fraction(1, 2 ** 30)) for b, x in sub.points])  # rounded
    low = sum((pz * sub.value(dict(b)) for pz, b in p.initial_beliefs), Fraction(0))
    assert low < it.lower == v == it.upper
    result = SimpleNamespace(problem=p, win=res.win, chain=chain, iteration=it, fsc=None,
                             subsolution=sub, lower=low, upper=it.upper, epsilon=res.epsilon,
                             mode=res.mode, certified=True)
    cert = json.loads(json.dumps(build_certificate(p, _path("rounds_half"), {}, result)))
    assert "upper_dag" in cert and "lower_dag" not in cert and "fsc" not in cert
    assert "chain" in cert  # σ_allow's values at the upper_dag's leaves
    rep = recheck(cert, "rounds_half", p)
    assert rep.verdict == VERIFIED, rep.lines()
    # claiming the DAG's lower bound, above the rounded sub-solution's: lower_dag goes in
    result.lower = it.lower
    cert = json.loads(json.dumps(build_certificate(p, _path("rounds_half"), {}, result)))
    assert "lower_dag" in cert and "upper_dag" in cert
    rep = recheck(cert, "rounds_half", p)
    assert rep.verdict == VERIFIED, rep.lines()


def point_belief(cert, pt) -> dict[str, Fraction]:
    """Return {state name: probability} of a written point (either belief form)."""
    b = pt["belief"]
    if isinstance(b, dict):
        return {n: Fraction(p) for n, p in b.items()}
    tot = sum(k for _, k in b)
    return {cert["states"][j]: Fraction(k, tot) for j, k in b}


def named_points(cert) -> dict:
    """Return a copy of ``cert`` whose points name their states (the other belief form)."""
    out = copy.deepcopy(cert)
    for pt in out.get("subsolution", {}).get("points", []):
        pt["belief"] = {n: q(p) for n, p in sorted(point_belief(cert, pt).items())}
    return out


def test_both_point_forms_verify_and_agree():
    """The writer names a point's states by the state table when it can (an integer vector,
    several times smaller); the named form checks the same."""
    cert, problem = witness_cert("cheese_small")
    assert all(isinstance(pt["belief"], list) for pt in cert["subsolution"]["points"])
    a, b = recheck(cert, "cheese_small", problem), recheck(named_points(cert), "cheese_small",
                                                           problem)
    assert a.verdict == b.verdict == VERIFIED, (a.lines(), b.lines())
    bad = copy.deepcopy(cert)
    pt = bad["subsolution"]["points"][0]
    pt["belief"] = [[j, 2 * k] for j, k in pt["belief"]]  # same belief, not canonical
    assert "not canonical" in dict((n, w) for n, _, w in recheck(bad, "cheese_small",
                                                                 problem).obligations)[
        "subsolution-corners"]


def test_corner_checked_with_the_sawtooth_where_the_corners_alone_do_not_pass():
    """A corner equal to the exact value of its state passes only with the points at its
    successors (the quick test with Lc alone fails there): the checker falls back to
    L_saw, and one more 1/1000 fails."""
    from surecost.checker.check import _bounds_checker

    cert, problem = bounds_cert("cheese_small")
    singles = [pt for pt in cert["subsolution"]["points"] if len(pt["belief"]) == 1]
    assert singles
    good = copy.deepcopy(cert)
    for pt in singles:
        good["subsolution"]["corners"][next(iter(point_belief(cert, pt)))] = pt["value"]
    calls, phase = [], []
    ck = _bounds_checker()(good, _path("cheese_small").read_bytes(), lambda c: problem, {})
    backup, corners = ck._backup, ck.ob_subsolution_corners
    ck._backup = lambda *a, **k: calls.append(phase == ["corners"]) or backup(*a, **k)
    ck.ob_subsolution_corners = lambda: phase.append("corners") or corners() or phase.append(0)
    assert ck.run().verdict == VERIFIED, ck.report.lines()
    assert any(calls)  # some corner needed the sawtooth
    bad = copy.deepcopy(good)
    name = next(iter(point_belief(cert, singles[0])))
    bad["subsolution"]["corners"][name] = _bump(singles[0]["value"], Fraction(1, 1000))
    assert failed(recheck(bad, "cheese_small", problem)) == "subsolution-corners"


def test_point_check_keeps_caches_per_point_and_support():
    """Memory: ``subsolution-points`` keeps the belief updates of one point and the update
    plans of one support at a time (kept for all points they took most of the checker's
    memory, 8 GB on a 131 MB certificate), and still verifies."""
    from surecost.checker.check import _bounds_checker

    cert, problem = bounds_cert("robot_ran")
    supports = {tuple(sorted(point_belief(cert, pt))) for pt in cert["subsolution"]["points"]}
    assert len(supports) > 5, len(supports)  # enough supports for the bound to mean something
    ck = _bounds_checker()(cert, _path("robot_ran").read_bytes(), lambda c: problem, {})
    sizes = []
    points = ck.ob_subsolution_points
    ck.ob_subsolution_points = lambda: points() or sizes.append((len(ck.updates),
                                                                  len(ck.bplans)))
    assert ck.run().verdict == VERIFIED, ck.report.lines()
    n_act = len(problem.actions)
    assert sizes and sizes[0][0] <= n_act and sizes[0][1] <= n_act, (sizes, n_act)


def test_check_prints_each_obligation_as_it_is_decided(tmp_path, capsys):
    """``surecost check`` prints an obligation's line when it is decided (a large
    certificate takes minutes), each line once, then the verdict; --json is one object."""
    from surecost.checker.check import check_files, main

    cert, problem = bounds_cert("robot_ran")
    path = tmp_path / "c.json"
    path.write_text(json.dumps(cert))
    seen = []
    rep = check_files(_path("robot_ran"), path, None, echo=seen.append)
    assert rep.verdict == VERIFIED and seen == rep.lines()[:-1] and len(seen) > 5, seen
    bad = copy.deepcopy(cert)
    bad["claim"]["lower"] = _bump(cert["claim"]["lower"], Fraction(1, 10))
    path.write_text(json.dumps(bad))
    assert main(str(_path("robot_ran")), str(path), None, False) == 1
    out = capsys.readouterr().out.splitlines()
    rep = check_files(_path("robot_ran"), path, None)
    assert out == rep.lines() and out[-1] == "s NOT VERIFIED", out
    assert main(str(_path("robot_ran")), str(path), None, True) == 1
    assert json.loads(capsys.readouterr().out)["verdict"] == "NOT VERIFIED"


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.dictionaries(st.integers(0, 5), st.integers(1, 9), min_size=1),
                          st.fractions(0, 20, max_denominator=50)), min_size=1, max_size=8),
       st.dictionaries(st.integers(0, 5), st.fractions(0, 20, max_denominator=50)))
def test_written_points_are_those_above_the_corners(raw, corners):
    """The writer keeps exactly the points with v > Lc(b) (its integer test against the
    exact Fraction one), and writes each belief as its canonical weight vector."""
    from surecost.symbolic.certificate import subsolution_block

    points = []
    for w, v in raw:
        tot = sum(w.values())
        points.append(({s: Fraction(k, tot) for s, k in w.items()}, v))
    sub = SubSolution(corners=corners, points=points)
    problem = SimpleNamespace(state_name=lambda s: f"s{s}", actions=[], obs_names=[])
    got = subsolution_block(problem, sub, {s: s for s in range(6)})["points"]
    want = [(b, v) for b, v in points if v > sub.corner_value(b)]
    assert [Fraction(p["value"]) for p in got] == [v for _, v in want], (got, want)
    for p, (b, _) in zip(got, want):
        tot = sum(k for _, k in p["belief"])
        assert {j: Fraction(k, tot) for j, k in p["belief"]} == b
        assert gcd(*(k for _, k in p["belief"])) == 1


# -- the fast informed bound (symbolic/evidence.py, "Fast informed bound") ---------------

@lru_cache(maxsize=None)
def fib_cert(name: str = "cheese_large"):
    """The search's own evidence (no closure) with the FIB: a ``fib`` block and points
    whose witnesses name "fib" for some successors (cheese_large: 3 points, 2 such)."""
    from test_bounds_core import _win

    from surecost.symbolic import bounds as B

    problem = api.problem_of(load_model(_path(name)), 'R{"unit"}min=? [F "goal"]')
    win = _win(problem)
    r = B.bounds(problem, win, Fraction(1, 10**6), "mult", time_limit=3, closure=False)
    res = SimpleNamespace(problem=problem, win=win, chain=None, iteration=None, fsc=r.fsc,
                          subsolution=r.subsolution, lower=r.lower, upper=r.upper,
                          epsilon=Fraction(1, 10**6), mode="mult", certified=r.certified)
    cert = json.loads(json.dumps(build_certificate(problem, _path(name), {}, res)))
    return cert, problem


def _fib_witnesses(cert) -> int:
    return sum(1 for pt in cert["subsolution"]["points"]
               for by in pt.get("witness", {}).values() for j in by.values() if j == "fib")


def test_fib_certificate_verifies_and_wrong_alpha_fails():
    cert, problem = fib_cert()
    rep = recheck(cert, "cheese_large", problem)
    assert rep.verdict == VERIFIED, rep.lines()
    assert status(rep)["subsolution-fib"] == "ok"
    assert "fib" in cert["subsolution"] and _fib_witnesses(cert) > 0
    fib = cert["subsolution"]["fib"]
    s0 = sorted(fib)[0]
    a0 = sorted(fib[s0])[0]
    bad = copy.deepcopy(cert)  # one α far above its backup
    bad["subsolution"]["fib"][s0][a0] = "1000000"
    assert failed(recheck(bad, "cheese_large", problem)) == "subsolution-fib"
    bad = copy.deepcopy(cert)  # a listed state must carry exactly its enabled actions
    del bad["subsolution"]["fib"][s0][a0]
    if not bad["subsolution"]["fib"][s0]:
        del bad["subsolution"]["fib"][s0]
        bad["subsolution"]["fib"][problem.state_name(min(problem.target))] = {a0: "0"}
    assert recheck(bad, "cheese_large", problem).verdict == NOT_VERIFIED
    bad = copy.deepcopy(cert)  # α on a target state
    bad["subsolution"]["fib"][problem.state_name(min(problem.target))] = dict(fib[s0])
    assert failed(recheck(bad, "cheese_large", problem)) == "subsolution-corners"  # read there
    bad = copy.deepcopy(cert)  # "fib" witnesses without the block
    del bad["subsolution"]["fib"]
    assert failed(recheck(bad, "cheese_large", problem)) == "subsolution-corners"
    # the old format: no fib block, no "fib" witness, no new obligation
    old, _ = bounds_cert("cheese_small")
    rep = recheck(old, "cheese_small", problem=None)
    assert rep.verdict == VERIFIED and "subsolution-fib" not in status(rep)


def test_fib_lower_is_sound_and_above_the_corners():
    """L_FIB ≤ the exact optimum at the root, ≥ the corner bound (up to rounding),
    and every α passes the independent Fraction check (bounds.verify_fib)."""
    from test_bounds_core import _win, check_fib

    from surecost.symbolic import bounds as B

    for name, opt in (("cheese_large", Fraction(44, 7)), ("cheese_small", Fraction(23, 5)),
                      ("robot_ran", Fraction(29, 4))):
        problem = api.problem_of(load_model(_path(name)), 'R{"unit"}min=? [F "goal"]')
        win = _win(problem)
        m = B._Model(problem, win)
        good = B._winning_states(win, problem.target)
        corners, _ = B.exact_corners(problem, win, B._float_corners(problem, good))
        fv = [float(corners.get(s, 0)) for s in range(problem.n_states)]
        ex, fa = B._fib(problem, win, m, __import__("numpy").array(fv), corners, 5.0)
        sub = SubSolution(corners, [], fib=ex)
        check_fib(problem, win, sub)
        assert B.verify_fib(problem, win, sub)
        b0 = dict(problem.initial_beliefs[0][1])
        # (at a point belief both are the MDP value, up to the 10^-9 rounding of each)
        assert sub.corner_value(b0) * (1 - Fraction(1, 10**7)) <= sub.fib_value(b0) <= opt, name
        # a raised α is caught by the verifier
        s, row = next(iter(ex.items()))
        worse = {k: dict(v) for k, v in ex.items()}
        worse[s][next(iter(row))] += 1000
        assert not B.verify_fib(problem, win, SubSolution(corners, [], fib=worse))
