"""Mutation test: no single mutant of a valid certificate verifies, none crashes the checker.

Operators (each makes one change the claim cannot survive): a rational ± 1/1000 (claim,
chain, node values), ε below the achieved ratio (or negative when the gap is 0), the mode
flipped where that changes the criterion, an action swapped (strategy, Allow, DAG keys),
a support dropped or added, a rank lowered by one (ranks are BFS distances, so a lower
one has no successor below it), a removal round moved earlier, a reaching state added to
a trap, a flag flipped, a belief weight, child, chain pair, state name, initial index,
horizon or step count changed, one character of the model file edited, and malformed
JSON (required key deleted, wrong type). Raising ε, or raising a rank, can give another
*valid* certificate (an equivalent mutant), so those are not generated.
"""

from __future__ import annotations

import copy
import json
import random
from collections import Counter
from fractions import Fraction

from test_cert_bounds import point_belief
from test_cert_roundtrip import certify, model_path, recheck

import jsonschema

from surecost.checker.check import NOT_VERIFIED, UNKNOWN, _fast, _schema

BASES = [("fig3", True, "bounds"), ("fig3", False, "bounds"), ("cheese_small", True, "bounds"),
         ("robot_ran", False, "bounds"), ("robot_det", True, "bounds"),
         ("hidden_target", False, "bounds"), ("rounds_half", True, "bounds"),
         ("rounds_inf", True, "bounds"), ("cheese_small", True, "winning"),
         ("rounds_inf", True, "winning"), ("stuck", True, "winning"), ("stuck", True, "bounds")]
PER_BASE = 70
D = Fraction(1, 1000)


def _q(x: Fraction) -> str:
    return str(x.numerator) if x.denominator == 1 else f"{x.numerator}/{x.denominator}"


def _rationals(c):
    """Yield (container, key) of every rational string in the certificate."""
    cl = c["claim"]
    for k in ("lower", "upper"):
        if cl.get(k, "inf") != "inf":
            yield cl, k
    for row in c.get("chain", []):
        yield row, 2
    for dag in ("lower_dag", "upper_dag"):
        for nd in c.get(dag, {}).get("nodes", []):
            yield nd, "value"


def _gap_ratio(c):
    cl = c["claim"]
    if cl.get("lower", "inf") == "inf":
        return None
    lo, hi = Fraction(cl["lower"]), Fraction(cl["upper"])
    return hi - lo, lo


def mutate(c, model: bytes, rng: random.Random, actions: list[str], ops=None):
    """Return (operator, certificate, model bytes) of one mutant, or None if n/a."""
    c = copy.deepcopy(c)
    op = rng.choice(ops or OPS)
    sups = c["supports"]
    wins = [s for s in sups if s["win"]]
    loses = [s for s in sups if not s["win"]]
    if op == "rational":
        spots = list(_rationals(c))
        if not spots:
            return None
        box, k = rng.choice(spots)
        box[k] = _q(Fraction(box[k]) + rng.choice((D, -D)))
    elif op == "epsilon":
        g = _gap_ratio(c)
        if c["kind"] != "bounds" or g is None:
            return None
        gap, lo = g
        if gap == 0:
            c["epsilon"] = "-1/10"
        else:
            c["epsilon"] = _q((gap / lo if c["mode"] == "mult" else gap) / 2)
    elif op == "mode":
        g = _gap_ratio(c)
        if c["kind"] != "bounds" or g is None:
            return None
        gap, lo = g
        eps = Fraction(c["epsilon"])
        new = "add" if c["mode"] == "mult" else "mult"
        if (gap <= (eps * lo if new == "mult" else eps)) == c["claim"]["certified"]:
            return None  # equivalent: the other criterion holds as well
        c["mode"] = new
    elif op == "strategy_action":
        nodes = [n for n in c.get("upper_dag", {}).get("nodes", []) if "action" in n]
        if not nodes:
            return None
        nd = rng.choice(nodes)
        nd["action"] = rng.choice([a for a in actions if a != nd["action"]])
    elif op == "allow":
        s = rng.choice(wins)
        others = [a for a in actions if a not in s["allow"]]
        if others and (rng.random() < 0.5 or len(s["allow"]) == 1):
            s["allow"].append(rng.choice(others))
        else:
            s["allow"].remove(rng.choice(s["allow"]))
    elif op == "dag_key":
        nodes = [n for n in c.get("lower_dag", {}).get("nodes", []) if n.get("succ")]
        if not nodes:
            return None
        nd = rng.choice(nodes)
        k = rng.choice(sorted(nd["succ"]))
        others = [a for a in actions if a not in nd["succ"]]
        if others:
            nd["succ"][rng.choice(others)] = nd["succ"].pop(k)
        else:
            del nd["succ"][k]
    elif op == "drop_support":
        del sups[rng.randrange(len(sups))]
    elif op == "add_support":
        n = len(c["states"])
        sts = sorted(rng.sample(range(n), rng.randint(1, min(3, n))))
        sups.append({"states": sts, "win": False, "round": 0, "trapped": sts[:1]})
    elif op == "rank":
        s = rng.choice(wins)
        i = rng.randrange(len(s["rank"]))
        s["rank"][i] = s["rank"][i] - 1 if s["rank"][i] > 0 else 1
    elif op == "round":
        later = [s for s in loses if s["round"] > 0]
        if not later:
            return None
        rng.choice(later)["round"] -= 1
    elif op == "trap":
        s = [s for s in loses if len(s["trapped"]) < len(s["states"])]
        if not s:
            return None
        s = rng.choice(s)
        s["trapped"] = sorted(set(s["trapped"]) | {rng.choice(
            [j for j in s["states"] if j not in s["trapped"]])})
    elif op == "flag":
        key = rng.choice(["almost_sure", "certified"] if c["kind"] == "bounds" else
                         ["almost_sure"])
        c["claim"][key] = not c["claim"][key]
    elif op == "weight":
        nodes = c.get("lower_dag", {}).get("nodes", []) + c.get("upper_dag", {}).get("nodes", [])
        if not nodes:
            return None
        nd = rng.choice(nodes)
        rng.choice(nd["belief"])[1] += 1
    elif op == "child":
        nodes = [n for n in c.get("upper_dag", {}).get("nodes", []) if n.get("succ")]
        if not nodes:
            return None
        nd = rng.choice(nodes)
        i = rng.randrange(len(nd["succ"]))
        if rng.random() < 0.5:
            del nd["succ"][i]
        else:
            nd["succ"][i] = (nd["succ"][i] + 1) % len(c["upper_dag"]["nodes"])
    elif op == "chain_pair":
        if not c.get("chain"):
            return None
        del c["chain"][rng.randrange(len(c["chain"]))]
    elif op == "state_name":
        i = rng.randrange(len(c["states"]))
        c["states"][i] = c["states"][i] + "0"
    elif op == "initial":
        c["initial"][0] = (c["initial"][0] + 1) % len(sups)
    elif op == "horizon":
        dag = c.get(rng.choice(["lower_dag", "upper_dag"]))
        if not dag:
            return None
        dag["horizon"] = 1 if dag["horizon"] is None else dag["horizon"] + rng.choice((1, -1))
        if dag["horizon"] < 0:
            dag["horizon"] = 2
    elif op == "steps":
        nodes = [n for n in c.get("lower_dag", {}).get("nodes", []) if "steps" in n]
        if not nodes:
            return None
        nd = rng.choice(nodes)
        nd["steps"] = nd["steps"] + 1 if nd["steps"] == 0 else nd["steps"] - 1
    elif op == "model_char":
        i = rng.randrange(len(model))
        model = model[:i] + bytes([(model[i] + 1) % 128 or 65]) + model[i + 1:]
    elif op == "malformed":
        k = rng.choice(["claim", "states", "supports", "initial", "model"])
        if rng.random() < 0.5:
            del c[k]
        else:
            c[k] = 7
    return op, c, model


OPS = ["rational", "rational", "rational", "epsilon", "mode", "strategy_action", "allow",
       "dag_key", "drop_support", "add_support", "rank", "rank", "round", "trap", "flag",
       "weight", "child", "chain_pair", "state_name", "initial", "horizon", "steps",
       "model_char", "malformed"]


def test_mutants_are_all_killed():
    rng = random.Random(20261213)
    killed, unknown, per_op = 0, 0, Counter()
    total = 0
    for name, closure, kind in BASES:
        prop = 'Pmax>=1 [F "goal"]' if kind == "winning" else 'R{"unit"}min=? [F "goal"]'
        cert, problem = certify(name, prop, closure, kind)
        model = model_path(name).read_bytes()
        actions = [a for a in problem.actions if a] or ["zz"]
        assert recheck(cert, name, problem, model).verdict == "VERIFIED"
        made = 0
        while made < PER_BASE:
            m = mutate(cert, model, rng, actions + ["zz"])
            if m is None:
                continue
            op, mc, mb = m
            rep = recheck(mc, name, problem, mb)
            assert rep.verdict in (NOT_VERIFIED, UNKNOWN), (name, op, rep.lines())
            assert not any("malformed evidence" in why for _, _, why in rep.obligations), (
                name, op, rep.lines())  # a dangling reference must be caught by name
            if rep.verdict == UNKNOWN:
                assert rep.error.startswith("schema:"), (name, op, rep.error)
                unknown += 1
            else:
                killed += 1
            if total % 5 == 0 and _fast() is not None:  # the two validators agree
                ref = jsonschema.Draft202012Validator(_schema()).is_valid(mc)
                assert _fast().is_valid(mc) == ref, (name, op)
            per_op[op] += 1
            made += 1
            total += 1
    assert total >= 500, total
    assert killed + unknown == total, (killed, unknown, total)
    print(f"\nmutants: {total}, NOT VERIFIED {killed}, UNKNOWN (schema) {unknown}; "
          f"per operator: {dict(sorted(per_op.items()))}")


# -- the bounds beyond the paper: fsc and subsolution blocks (tests/test_cert_bounds.py) ---
# Exact evidence is tight (x = c + Px at every pair, v = B L_saw at every point), so an FSC
# value lowered, a point raised, a corner far above optCost (its state is winning), a target
# corner ≠ 0, a target state in a point, a broken probability sum, an unknown name, a
# missing next / value / initial entry, a leaf flag flipped or a dangling `continue` are
# all caught. Raising an FSC value or lowering a point can leave a valid (weaker) witness,
# and an action swap is only generated where the new action is worse at some pair.
BOUNDS_BASES = ["fig3", "cheese_small", "robot_ran", "rounds_half", "trap0", "leaves",
                "witness", "named", "fib"]
BOUNDS_PER_BASE = 20


def _bounds_base(name):
    from test_cert_bounds import bounds_cert, valued_leaves_cert

    if name == "leaves":
        cert, problem, _, _ = valued_leaves_cert()
        return cert, problem, "robot_ran"
    if name == "fib":  # the search's own evidence with a fib block and "fib" witnesses
        from test_cert_bounds import fib_cert

        cert, problem = fib_cert("cheese_large")
        return cert, problem, "cheese_large"
    if name in ("witness", "named"):  # every point names one witness point per successor
        from test_cert_bounds import named_points, witness_cert

        cert, problem = witness_cert("cheese_small")
        if name == "named":  # points as {state name: probability}, the other belief form
            cert = named_points(cert)
        return cert, problem, "cheese_small"
    cert, problem = bounds_cert(name)
    return cert, problem, name


def _swap_is_worse(c, problem, nd_i, new):
    """Whether playing ``new`` in FSC node nd_i breaks x ≥ c + Px at one of its pairs."""
    nodes = c["fsc"]["nodes"]
    index = problem.model.state_index()
    obs_id = {n: z for z, n in enumerate(problem.obs_names)}
    nd = nodes[nd_i]
    nxt = {obs_id[z]: j for z, j in nd["next"].items()}
    a = problem.actions.index(new)
    for name, v in nd["values"].items():
        s = index[name]
        if s in problem.target:
            continue
        if a not in problem.succ[s]:
            return True
        rhs = problem.cost[s][a]
        for t, pr in problem.succ[s][a]:
            j = nxt.get(problem.obs[t])
            tv = None if j is None else nodes[j]["values"].get(problem.state_name(t))
            if tv is None:
                return True
            rhs += pr * Fraction(tv)
        if rhs > Fraction(v):
            return True
    return False


WITNESS_OPS = ["witness_range", "witness_name", "witness_drop"]
# the fib block (symbolic/evidence.py, "Fast informed bound"): an α far above its backup
# (its state is winning), an α on a target state, a listed state missing one of its enabled
# actions or naming an unknown one, the block dropped under "fib" witnesses. Applied to the
# fib base only: the search's points are not tight (values rounded down, L grown since),
# so the operators that rely on tight evidence (point_up, witness_drop) do not apply there.
FIB_OPS = ["fib_up", "fib_target", "fib_action", "fib_drop"]


def mutate_bounds(c, problem, rng: random.Random, ops=None):
    """Return (operator, certificate) of one mutant of the new blocks, or None if n/a."""
    c = copy.deepcopy(c)
    op = rng.choice(ops or BOUNDS_OPS)
    sub, fsc = c.get("subsolution"), c.get("fsc")
    target = sorted(problem.state_name(s) for s in problem.target)
    if op in ("point_up", "point_target", "point_sum", "point_state"):
        if not sub or not sub["points"]:
            return None
        pt = rng.choice(sub["points"])
        if op == "point_up":
            pt["value"] = _q(Fraction(pt["value"]) + D)
        elif isinstance(pt["belief"], list):  # [[state-table index, weight], …]
            vec = pt["belief"]
            if op == "point_target":  # a target state of the table joins the support
                tj = [j for j, n in enumerate(c["states"]) if n in target]
                if not tj:
                    return None
                pt["belief"] = sorted(vec + [[rng.choice(tj), 1]])
            elif op == "point_sum":  # the same belief, not canonical (gcd 2)
                pt["belief"] = [[j, 2 * k] for j, k in vec]
            else:  # point_state: an index past the state table
                rng.choice(vec)[0] = len(c["states"]) + rng.randrange(3)
        elif op == "point_target":
            k = next(iter(pt["belief"]))
            pt["belief"][k] = _q(Fraction(pt["belief"][k]) / 2)
            pt["belief"][rng.choice(target)] = _q(Fraction(pt["belief"][k]))
        elif op == "point_sum":
            k = rng.choice(sorted(pt["belief"]))
            pt["belief"][k] = _q(Fraction(pt["belief"][k]) * rng.choice((2, Fraction(1, 2))))
        else:
            k = rng.choice(sorted(pt["belief"]))
            pt["belief"][k + "0"] = pt["belief"].pop(k)
    elif op in ("witness_range", "witness_name", "witness_drop"):
        # a witness naming no point or an unknown action/observation is malformed; dropping
        # every witness of a point whose every allowed action has one values all its
        # successors by the corners (0 here), strictly below the tight exact backup
        allow = {frozenset(c["states"][j] for j in u["states"]): u.get("allow", [])
                 for u in c["supports"]}
        pts = [pt for pt in (sub or {}).get("points", []) if pt.get("witness")]
        if op == "witness_drop":
            pts = [pt for pt in pts if set(allow.get(frozenset(point_belief(c, pt)), [None]))
                   <= set(pt["witness"])]
        if not pts:
            return None
        pt = rng.choice(pts)
        an = rng.choice(sorted(pt["witness"]))
        zn = rng.choice(sorted(pt["witness"][an]))
        if op == "witness_range":
            pt["witness"][an][zn] = len(sub["points"]) + rng.randrange(3)
        elif op == "witness_name":
            if rng.random() < 0.5:
                pt["witness"][an + "0"] = pt["witness"].pop(an)
            else:
                pt["witness"][an][zn + "0"] = pt["witness"][an].pop(zn)
        else:
            pt["witness"] = {}
    elif op in FIB_OPS:
        fib = (sub or {}).get("fib")
        if not fib:
            return None
        sn = rng.choice(sorted(fib))
        if op == "fib_up":
            an = rng.choice(sorted(fib[sn]))
            fib[sn][an] = _q(Fraction(fib[sn][an]) + 10**6)
        elif op == "fib_target":
            fib[rng.choice(target)] = dict(fib[sn])
        elif op == "fib_action":
            if len(fib[sn]) > 1 and rng.random() < 0.5:
                del fib[sn][rng.choice(sorted(fib[sn]))]
            else:
                fib[sn][rng.choice(sorted(fib[sn])) + "0"] = "0"
        else:
            if not any(j == "fib" for pt in sub["points"] for by in pt.get("witness", {}).values()
                       for j in by.values()):
                return None
            del sub["fib"]
    elif op == "corner_target":
        if not sub:
            return None
        sub["corners"][rng.choice(target)] = rng.choice(("1/2", "-1", "3"))
    elif op == "corner_high":
        if not sub:
            return None
        winning = sorted({c["states"][j] for s in c["supports"] if s["win"]
                          for j in s["states"]} - set(target))
        sub["corners"][rng.choice(winning)] = "1000000"
    elif op in ("fsc_down", "fsc_value_drop"):
        if not fsc:
            return None
        nd = rng.choice([n for n in fsc["nodes"] if n["values"]])
        k = rng.choice(sorted(nd["values"]))
        if op == "fsc_down":
            nd["values"][k] = _q(Fraction(nd["values"][k]) - D)
        else:
            del nd["values"][k]
    elif op == "fsc_next_drop":
        nodes = [n for n in (fsc or {}).get("nodes", []) if n["next"]]
        if not nodes:
            return None
        nd = rng.choice(nodes)
        del nd["next"][rng.choice(sorted(nd["next"]))]
    elif op == "fsc_action":
        if not fsc:
            return None
        i = rng.randrange(len(fsc["nodes"]))
        new = rng.choice([a for a in problem.actions if a != fsc["nodes"][i]["action"]])
        if not _swap_is_worse(c, problem, i, new):
            return None
        fsc["nodes"][i]["action"] = new
    elif op == "fsc_initial":
        if not fsc or "initial" not in fsc:
            return None
        if rng.random() < 0.5:
            del fsc["initial"][rng.choice(sorted(fsc["initial"]))]
        else:
            fsc["initial"]["nowhere"] = 0
    elif op == "leaves":
        if c.get("lower_dag", {}).get("leaves") != "corners":
            return None
        c["lower_dag"]["leaves"] = "zero"
    elif op == "continue":
        leaves = [n for n in c.get("upper_dag", {}).get("nodes", []) if "continue" in n]
        if not leaves:
            return None
        rng.choice(leaves)["continue"] = len(fsc["nodes"]) + rng.randrange(3)
    return op, c


BOUNDS_OPS = ["point_up", "point_up", "point_target", "point_sum", "point_state",
              "corner_target", "corner_high", "fsc_down", "fsc_down", "fsc_value_drop",
              "fsc_next_drop", "fsc_action", "fsc_initial", "leaves", "continue"]


def _assert_rejected(rep, base, op) -> None:
    """A bounds mutant is NOT VERIFIED by an obligation (not by a crash caught as malformed
    evidence), or UNKNOWN by the schema."""
    assert rep.verdict in (NOT_VERIFIED, UNKNOWN), (base, op, rep.lines())
    assert not any("malformed evidence" in why for _, _, why in rep.obligations), (
        base, op, rep.lines())
    if rep.verdict == UNKNOWN:
        assert rep.error.startswith("schema:"), (base, op, rep.error)


def test_bounds_mutants_are_all_killed():
    rng = random.Random(20261214)
    total, per_op = 0, Counter()
    for base in BOUNDS_BASES:
        cert, problem, name = _bounds_base(base)
        model = model_path(name).read_bytes()
        actions = [a for a in problem.actions if a] or ["zz"]
        assert recheck(cert, name, problem, model).verdict == "VERIFIED", base
        made = 0
        # each operator once where it applies (the fib base: the fib operators only)
        first = list(FIB_OPS if base == "fib" else BOUNDS_OPS + WITNESS_OPS)
        while made < BOUNDS_PER_BASE or first:
            if first:
                m = mutate_bounds(cert, problem, rng, [first.pop()])
                m = m and (m[0], m[1], model)
            elif rng.random() < 0.75:  # the witness bases: mostly the witness operators
                ops = WITNESS_OPS if base in ("witness", "named") and rng.random() < 0.6 \
                    else None
                if base == "fib":
                    ops = FIB_OPS
                m = mutate_bounds(cert, problem, rng, ops)
                m = m and (m[0], m[1], model)
            else:  # the old operators on the new certificates
                m = mutate(cert, model, rng, actions + ["zz"])
            if m is None:
                continue
            op, mc, mb = m
            rep = recheck(mc, name, problem, mb)
            _assert_rejected(rep, base, op)
            per_op[op] += 1
            made += 1
            total += 1
    assert total >= 100, total
    assert all(per_op[op] for op in BOUNDS_OPS + WITNESS_OPS + FIB_OPS), [
        op for op in BOUNDS_OPS + WITNESS_OPS + FIB_OPS if not per_op[op]]
    print(f"\nbounds mutants: {total}, none VERIFIED; per operator: "
          f"{dict(sorted(per_op.items()))}")


# -- bounds certificates on a state-level Win (tests/test_cert_statewin.py) ----------------
# The `state_win` block next to `subsolution`/`fsc`: the new obligations are the state_win
# ones, the corners of W outside the listed supports, and the schema's rule that no chain or
# DAG goes with `state_win`. The old operators that stay meaningful there (the listed
# supports are the initial ones only, and their ranks are informative) and the sub-solution
# and FSC operators are applied as well. RockSample[4,4] is the model of the issue.
STATEWIN_BASES = [("fig3", 16), ("robot_ran", 16), ("hidden_target", 16), ("rs44", 5)]
STATEWIN_OPS = ["sw_corner_high", "sw_removed", "sw_rank", "sw_actions", "sw_paper_block",
                "sw_drop_block"]
SAFE_OLD_OPS = ["rational", "epsilon", "mode", "allow", "flag", "state_name", "model_char",
                "malformed", "drop_support"]


def mutate_statewin(c, problem, rng: random.Random):
    """Return (operator, certificate) of one mutant of the state-level parts, or None."""
    c = copy.deepcopy(c)
    op = rng.choice(STATEWIN_OPS)
    blk = c["state_win"]
    listed = {j for u in c["supports"] for j in u["states"]}
    inner = [j for j, _, tau in blk["winning"] if tau > 0]  # W minus T
    if op == "sw_corner_high":  # a corner of W far above its backup, off the listed supports
        spots = [j for j in inner if j not in listed] or inner
        if not spots or "subsolution" not in c:
            return None
        c["subsolution"]["corners"][c["states"][rng.choice(spots)]] = "1000000"
    elif op == "sw_removed":  # a state of W claimed removed in round 0
        i = rng.randrange(len(blk["winning"]))
        j = blk["winning"].pop(i)[0]
        blk["removed"].append([j, 0])
    elif op == "sw_rank":  # a non-target state with τ-rank or MDP rank 0
        rows = [r for r in blk["winning"] if r[2] > 0]
        if not rows:
            return None
        rng.choice(rows)[rng.choice((1, 2))] = 0
    elif op == "sw_actions":  # A(z) emptied for one observation
        rng.choice(blk["actions"])[1] = []
    elif op == "sw_paper_block":  # the paper's evidence next to state_win: schema error
        if rng.random() < 0.5:
            c["chain"] = []
        else:
            c["lower_dag"] = {"horizon": None, "roots": [0],
                              "nodes": [{"belief": [[0, 1]], "value": "0"}]}
    else:  # sw_drop_block: without state_win the listed supports are not all reachable ones
        del c["state_win"]
    return op, c


def test_state_win_bounds_mutants_are_all_killed():
    from test_cert_statewin import recheck as sw_recheck
    from test_cert_statewin import statewin_bounds_cert

    rng = random.Random(20261215)
    total, per_op = 0, Counter()
    for base, per in STATEWIN_BASES:
        cert, problem, _, path = statewin_bounds_cert(base)
        model = path.read_bytes()
        actions = [a for a in problem.actions if a] or ["zz"]
        assert sw_recheck(cert, problem, path).verdict == "VERIFIED", base
        certified = cert["claim"]["certified"]
        made = 0
        while made < per:
            r = rng.random()
            if r < 0.5:
                m = mutate_statewin(cert, problem, rng)
                m = m and (m[0], m[1], model)
            elif r < 0.75:
                m = mutate_bounds(cert, problem, rng,
                                  [o for o in BOUNDS_OPS if o not in ("leaves", "continue")])
                m = m and (m[0], m[1], model)
            else:
                ops = [o for o in SAFE_OLD_OPS if certified or o != "epsilon"]
                m = mutate(cert, model, rng, actions + ["zz"], ops)
            if m is None:
                continue
            op, mc, mb = m
            rep = sw_recheck(mc, problem, path, mb)
            _assert_rejected(rep, base, op)
            per_op[op] += 1
            made += 1
            total += 1
    assert all(per_op[op] for op in STATEWIN_OPS), [op for op in STATEWIN_OPS if not per_op[op]]
    print(f"\nstate-level bounds mutants: {total}, none VERIFIED; per operator: "
          f"{dict(sorted(per_op.items()))}")


# -- the lattice block (tests/test_cert_lattice.py) -----------------------------------------
# On a complete lattice (every base and level vector of the model listed) each of these
# kills: a value far above any backup, a changed level index (a duplicate, or out of range),
# a base moved to another listed non-lattice part (a duplicate), a lattice variable renamed
# to another model variable or to none, two interior levels swapped, the claim above the
# lattice's value, a schema breach, and one point inside its base (neither first nor last)
# set 10⁻⁹ above its exact backup (the checker's batched first try handles a base's points
# at once: this is the point it must not lose). (Lowering a value or nudging a level can
# give a valid certificate, so those are not generated.)
LATTICE_OPS = ["lat_value_high", "lat_index", "lat_index_range", "lat_base", "lat_variable",
               "lat_level_order", "lat_claim_high", "lat_schema", "lat_value_mid"]


def mutate_lattice(c, rng: random.Random):
    c = copy.deepcopy(c)
    op = rng.choice(LATTICE_OPS)
    blk = c["subsolution"]["lattice"]
    pts, m = blk["points"], len(blk["levels"]) - 1
    p = rng.choice(pts)
    if op == "lat_value_high":
        p[2] = _q(Fraction(p[2]) + 1000)
    elif op == "lat_index":
        r = rng.randrange(len(p[1]))
        p[1][r] = rng.choice([j for j in range(m + 1) if j != p[1][r]])
    elif op == "lat_index_range":
        p[1][rng.randrange(len(p[1]))] = m + rng.randint(1, 5)
    elif op == "lat_base":
        part = p[0].split(",r0=")[0]
        p[0] = rng.choice([n for n, _, _ in pts if n.split(",r0=")[0] != part])
    elif op == "lat_variable":
        blk["variables"][rng.randrange(len(blk["variables"]))] = rng.choice(
            ["x", "o", "done", "zz"])
    elif op == "lat_level_order":
        i = rng.randrange(1, m - 1)
        blk["levels"][i], blk["levels"][i + 1] = blk["levels"][i + 1], blk["levels"][i]
    elif op == "lat_claim_high":
        c["claim"]["lower"] = _q(Fraction(c["claim"]["lower"]) + D)
    elif op == "lat_value_mid":
        from test_cert_lattice import lattice_backup

        part = {}
        for j, (name, _, _) in enumerate(pts):
            part.setdefault(name.split(",r0=")[0], []).append(j)
        js = rng.choice([js for js in part.values() if len(js) > 2])
        i = rng.choice(js[1:-1])
        pts[i][2] = _q(lattice_backup("rocks2", c, i) + Fraction(1, 10**9))
    else:
        rng.choice([lambda: p.pop(), lambda: p[1].append(-1), lambda: blk.pop("levels"),
                    lambda: blk.__setitem__("variables", ["r0", "r0"])])()
    return op, c


def test_lattice_mutants_are_all_killed():
    from test_cert_lattice import _good
    from test_cert_lattice import recheck as lat_recheck

    good = json.loads(_good())
    assert lat_recheck("rocks2", good).verdict == "VERIFIED"
    rng = random.Random(20261223)
    per_op = Counter()
    for _ in range(48):  # (32 until lat_value_mid: with it 32 drew no lat_base)
        op, mc = mutate_lattice(good, rng)
        _assert_rejected(lat_recheck("rocks2", mc), "rocks2", op)
        per_op[op] += 1
    assert all(per_op[op] for op in LATTICE_OPS), per_op
