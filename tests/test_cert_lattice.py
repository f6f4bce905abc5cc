"""The lattice block of a bounds certificate (checker/bounds.py, ``subsolution-lattice``).

Small RockSample-like models with hidden boolean rocks are solved with ``method="bounds"``;
a lattice block (levels {0, 1/2, 1}) is added by a float value iteration over the lattice
beliefs here, each value shrunk by the factor 1 − 10⁻⁶ and rounded down (all costs are ≥ 1,
so that leaves slack for the float error). The checker verifies it, may claim the lattice
value at the initial belief, and rejects wrong values, levels, bases, variables, indices.
"""

from __future__ import annotations

import copy
import json
from fractions import Fraction
from functools import lru_cache
from itertools import product
from math import floor, prod
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from surecost import api
from surecost.checker.check import NOT_VERIFIED, UNKNOWN, VERIFIED, check
from surecost.grammar import load_model
from surecost.symbolic.certificate import build_certificate, q

PROP = 'R{"cost"}min=? [F "goal"]'

# A 1×3 corridor, rocks at x=0 and x=1, exit east of x=2 (10 per good rock left). Checks
# are noisy (0.9 on the rock, 0.7 elsewhere); sampling a bad rock costs 10.
ROCKS2 = """pomdp

observables x, o, done endobservables

formula live = !done;
formula good = (r0 ? 1 : 0) + (r1 ? 1 : 0);

module rover
  x : [0..2];
  o : [0..1];
  done : bool;
  r0 : bool;
  r1 : bool;

  [east] live & x<2 -> (x'=x+1)&(o'=0);
  [east] live & x=2 -> (done'=true)&(x'=0)&(o'=0)&(r0'=false)&(r1'=false);
  [west] live & x>0 -> (x'=x-1)&(o'=0);
  [sample] live & x=0 -> (r0'=false)&(o'=0);
  [sample] live & x=1 -> (r1'=false)&(o'=0);
  [check0] live & r0 -> (x=0 ? 0.9 : 0.7):(o'=0) + (x=0 ? 0.1 : 0.3):(o'=1);
  [check0] live & !r0 -> (x=0 ? 0.1 : 0.3):(o'=0) + (x=0 ? 0.9 : 0.7):(o'=1);
  [check1] live & r1 -> (x=1 ? 0.9 : 0.7):(o'=0) + (x=1 ? 0.1 : 0.3):(o'=1);
  [check1] live & !r1 -> (x=1 ? 0.1 : 0.3):(o'=0) + (x=1 ? 0.9 : 0.7):(o'=1);
  [east] done -> true;
endmodule

init live & x=0 & o=0 endinit

label "goal" = done;

rewards "cost"
  [east] live & x<2 : 1;
  [east] live & x=2 : 1 + 10 * good;
  [west] live : 1;
  [sample] live & x=0 & r0 : 1;
  [sample] live & x=0 & !r0 : 10;
  [sample] live & x=1 & r1 : 1;
  [sample] live & x=1 & !r1 : 10;
  [check0] live : 1;
  [check1] live : 1;
endrewards
"""

# One rock at x=0 in a 1×2 corridor (for the brute-force comparison).
ROCK1 = """pomdp

observables x, o, done endobservables

module rover
  x : [0..1];
  o : [0..1];
  done : bool;
  r0 : bool;

  [east] !done & x<1 -> (x'=x+1)&(o'=0);
  [east] !done & x=1 -> (done'=true)&(x'=0)&(o'=0)&(r0'=false);
  [west] !done & x>0 -> (x'=x-1)&(o'=0);
  [sample] !done & x=0 -> (r0'=false)&(o'=0);
  [check0] !done & r0 -> (x=0 ? 0.8 : 0.6):(o'=0) + (x=0 ? 0.2 : 0.4):(o'=1);
  [check0] !done & !r0 -> (x=0 ? 0.2 : 0.4):(o'=0) + (x=0 ? 0.8 : 0.6):(o'=1);
  [east] done -> true;
endmodule

init !done & x=1 & o=0 endinit

label "goal" = done;

rewards "cost"
  [east] !done & x<1 : 1;
  [east] !done & x=1 : 1 + (r0 ? 12 : 0);
  [west] !done : 1;
  [sample] !done & r0 : 1;
  [sample] !done & !r0 : 8;
  [check0] !done : 1;
endrewards
"""

# A hidden non-boolean variable k (0..2) next to the rock: its beliefs are never lattice
# beliefs (k is not in V and varies on the support), so only k's fixed values are.
HIDDEN_INT = """pomdp

observables x, o, done endobservables

module rover
  x : [0..1];
  o : [0..1];
  done : bool;
  r0 : bool;
  k : [0..2];

  [east] !done & x<1 -> (x'=x+1)&(o'=0);
  [east] !done & x=1 -> (done'=true)&(x'=0)&(o'=0)&(r0'=false)&(k'=0);
  [west] !done & x>0 -> (x'=x-1)&(o'=0);
  [sample] !done & x=0 -> (r0'=false)&(o'=0);
  [check0] !done & r0 -> 0.8:(o'=0) + 0.2:(o'=1);
  [check0] !done & !r0 -> 0.2:(o'=0) + 0.8:(o'=1);
  [east] done -> true;
endmodule

init !done & x=1 & o=0 endinit

label "goal" = done;

rewards "cost"
  [east] !done & x<1 : 1;
  [east] !done & x=1 : 1 + (r0 ? 6 + 3 * k : 0);
  [west] !done : 1;
  [sample] !done & r0 : 1;
  [sample] !done & !r0 : 8;
  [check0] !done : 1;
endrewards
"""
# ROCKS2 with a [swap] at x=1 that exchanges the rocks: its transitions do not factorise
# over V (the batched first try of the checker does not apply; the per-point one does).
ROCKS2_SWAP = ROCKS2.replace(
    "  [east] done -> true;\n",
    "  [swap] live & x=1 -> (r0'=r1)&(r1'=r0)&(o'=0);\n  [east] done -> true;\n").replace(
    "  [check1] live : 1;\n", "  [check1] live : 1;\n  [swap] live : 1;\n")
MODELS = {"rocks2": ROCKS2, "rock1": ROCK1, "hidden_int": HIDDEN_INT, "rocks2_swap": ROCKS2_SWAP}
LEVELS = (Fraction(0), Fraction(1, 2), Fraction(1))


@lru_cache(maxsize=1)
def _folder() -> Path:
    import atexit
    import shutil
    import tempfile

    d = Path(tempfile.mkdtemp(prefix="surecost-lattice-"))
    atexit.register(shutil.rmtree, d, True)
    return d


def _path(name: str) -> Path:
    path = _folder() / f"{name}.prism"
    if not path.exists():
        path.write_text(MODELS[name])
    return path


@lru_cache(maxsize=None)
def _solved(name: str):
    """Return (certificate JSON text, problem, result) of ``solve --method bounds``."""
    path = _path(name)
    res = api.solve(load_model(path), PROP, method="bounds")
    cert = build_certificate(res.problem, path, {}, res)
    return json.dumps(cert), res.problem, res


def recheck(name: str, cert: dict):
    _, problem, _ = _solved(name)
    return check(cert, _path(name).read_bytes(), lambda consts: problem)


def failed(rep) -> str:
    return next(n for n, s, _ in rep.obligations if s == "FAILED")


# -- the test side's lattice: float value iteration, then an exact shrink -------------------
def lattice_values(problem, corners: dict[int, Fraction], names, levels=LEVELS,
                   sweeps: int = 20000, tol: float = 1e-12) -> dict:
    """Return {(base state, ℓ): float value} over the lattice beliefs of ``names``.

    Gauss-Seidel value iteration from 0 on v(β, ℓ) = min over the enabled actions of
    c(b,a) + Σ_z P(z|b,a)·L(b^{a,z}), L the lattice interpolation of the current values
    (unlisted corners and non-lattice successors valued by the corners). Only lattice
    beliefs whose states all exist and avoid the target are listed.
    """
    model = problem.model
    pos = [next(i for i, v in enumerate(model.variables) if v.name == n) for n in names]
    rest = [i for i in range(len(model.variables)) if i not in pos]
    nv = [tuple(val[i] for i in rest) for val in model.valuations]
    bits = [tuple(val[i] for i in pos) for val in model.valuations]
    where = {(nv[s], bits[s]): s for s in range(problem.n_states)}
    lf = [float(x) for x in levels]
    cf = {s: float(v) for s, v in corners.items()}

    def belief(base, ell):
        pick = [(0,) if lf[j] == 0 else (1,) if lf[j] == 1 else (0, 1) for j in ell]
        b = {}
        for bs in product(*pick):
            s = where.get((base, bs))
            if s is None:
                return None
            b[s] = prod(lf[j] if x else 1 - lf[j] for x, j in zip(bs, ell))
        return b

    pts, beliefs = {}, {}
    for base in sorted({nv[s] for s in range(problem.n_states) if s not in problem.target}):
        for ell in product(range(len(levels)), repeat=len(pos)):
            b = belief(base, ell)
            if b is not None and not any(s in problem.target for s in b):
                pts[(base, ell)] = len(beliefs)
                beliefs[(base, ell)] = b

    def lc(b):
        return sum(p * cf.get(s, 0.0) for s, p in b.items())

    def interp(b):
        """Return (constant, [(point index, weight)]) of the interpolation at b."""
        base = nv[next(iter(b))]
        mu = [sum(p for s, p in b.items() if bits[s][r]) for r in range(len(pos))]
        frac = sum(1 for m in mu if 1e-12 < m < 1 - 1e-12)
        ok = all(nv[s] == base for s in b) and len(b) == 2 ** frac and all(
            abs(p - prod(m if x else 1 - m for m, x in zip(mu, bits[s]))) < 1e-12
            for s, p in b.items())
        if not ok:
            return lc(b), []
        per = []
        for m in mu:
            i = max(j for j in range(len(lf) - 1) if lf[j] <= m + 1e-12)
            lo, hi = lf[i], lf[i + 1]
            t = min(max((m - lo) / (hi - lo), 0.0), 1.0)
            per.append([(i, 1 - t), (i + 1, t)] if 1e-12 < t < 1 - 1e-12
                       else [(i + (t > 0.5), 1.0)])
        const, lin = 0.0, []
        for combo in product(*per):
            wt = prod(x for _, x in combo)
            key = (base, tuple(j for j, _ in combo))
            if key in pts:
                lin.append((pts[key], wt))
            else:
                const += wt * lc(belief(base, key[1]) or {})
        return const, lin

    plans = []  # per point: [(cost, [(P(z), const, lin)])] per enabled action
    for key, b in beliefs.items():
        acts = []
        for a in problem.enabled(next(iter(b))):
            c = sum(p * float(problem.cost[s][a]) for s, p in b.items())
            groups: dict[int, dict[int, float]] = {}
            for s, p in b.items():
                for t, pr in problem.succ[s][a]:
                    g = groups.setdefault(problem.obs[t], {})
                    g[t] = g.get(t, 0.0) + p * float(pr)
            kids = []
            for g in groups.values():
                pz = sum(g.values())
                kids.append((pz, *interp({t: x / pz for t, x in g.items()})))
            acts.append((c, kids))
        plans.append(acts)
    v = [0.0] * len(plans)
    for _ in range(sweeps):
        change = 0.0
        for i, acts in enumerate(plans):
            new = min(c + sum(pz * (const + sum(wt * v[j] for j, wt in lin))
                              for pz, const, lin in kids) for c, kids in acts)
            change = max(change, abs(new - v[i]))
            v[i] = new
        if change < tol:
            break
    return {key: v[i] for key, i in pts.items()}, beliefs


def lattice_block(problem, cert: dict, names=("r0", "r1"), levels=LEVELS) -> dict:
    """Return a lattice block for ``cert``'s model: values v·(1 − 10⁻⁶) rounded down."""
    index = problem.model.state_index()
    corners = {index[n]: Fraction(v) for n, v in cert["subsolution"]["corners"].items()}
    vals, beliefs = lattice_values(problem, corners, list(names), levels)
    points = []
    for key, x in vals.items():
        base = min(beliefs[key])
        points.append([problem.state_name(base), list(key[1]),
                       q(Fraction(floor(x * (1 - 1e-6) * 10**9), 10**9))])
    return {"variables": list(names), "levels": [q(x) for x in levels], "points": points}


def _with_lattice(name: str, n: int = 10, names=("r0", "r1")):
    """Return (certificate with a lattice of levels i/n, problem, result, value at b0)."""
    text, problem, res = _solved(name)
    cert = json.loads(text)
    levels = tuple(Fraction(i, n) for i in range(n + 1))
    cert["subsolution"]["lattice"] = lattice_block(problem, cert, names, levels)
    return cert, problem, res


def _claim(cert, lower: Fraction) -> None:
    """Claim ``lower`` (and ``certified`` as the criterion then has it)."""
    cl = cert["claim"]
    cl["lower"] = q(lower)
    gap, eps = Fraction(cl["upper"]) - lower, Fraction(cert["epsilon"])
    cl["certified"] = gap <= (eps * lower if cert["mode"] == "mult" else eps)


def _checker(name: str, cert: dict):
    """A checker run up to the sub-solution's reading (for evaluating L directly)."""
    from surecost.checker.check import _Checker

    _, problem, _ = _solved(name)
    ck = _Checker(cert, b"", lambda consts: problem, {})
    for ob in ("model_build", "states", "initial", "reachable", "allow", "winning", "losing"):
        getattr(ck, "ob_" + ob)()
    ck._read_subsolution()
    return ck


def _initial_key(problem) -> tuple:
    (pz, b), = problem.initial_beliefs
    den = max(p.denominator for _, p in b)
    return tuple(sorted((s, int(p * den)) for s, p in b))


def _point(cert, problem, state_key: tuple, ell: list) -> list:
    """The lattice point of the (non-lattice part of the) initial belief with levels ell."""
    names = {problem.state_name(s) for s, _ in state_key}
    return next(p for p in cert["subsolution"]["lattice"]["points"]
                if p[0] in names and p[1] == ell)


def test_lattice_verifies_with_coarse_levels():
    """Levels {0, 1/2, 1}: the lattice value at b0 is below the sawtooth's, the claim
    stays, and the certificate with the block verifies."""
    cert, problem, res = _with_lattice("rocks2", 2)
    assert len(cert["subsolution"]["lattice"]["points"]) == 54  # 6 bases × 3²
    rep = recheck("rocks2", cert)
    assert rep.verdict == VERIFIED, rep.lines()
    names = [n for n, _, _ in rep.obligations]
    assert names.index("subsolution-fib") + 1 == names.index("subsolution-lattice") \
        == names.index("subsolution-points") - 1
    v0 = Fraction(_point(cert, problem, _initial_key(problem), [1, 1])[2])
    assert v0 < res.lower


def test_lattice_raises_the_claimed_lower():
    """Levels i/10: the lattice value at b0 (μ = (1/2, 1/2), a lattice belief) is above
    the sawtooth's lower bound; claiming it verifies, claiming more does not, and keeping
    the old claim fails ``bounds`` (the claim must be the best the evidence gives)."""
    cert, problem, res = _with_lattice("rocks2", 10)
    v0 = Fraction(_point(cert, problem, _initial_key(problem), [5, 5])[2])
    assert res.lower < v0 <= res.upper
    assert failed(recheck("rocks2", cert)) == "bounds"
    _claim(cert, v0)
    rep = recheck("rocks2", cert)
    assert rep.verdict == VERIFIED, rep.lines()
    assert cert["claim"]["certified"]  # [7.8999921, 7.9000009]: within ε = 10⁻³
    bad = copy.deepcopy(cert)
    _claim(bad, v0 + Fraction(1, 10**9))
    assert failed(recheck("rocks2", bad)) == "subsolution-lower"
    # without the sawtooth points and fib the lattice alone carries the claim
    bare = copy.deepcopy(cert)
    bare["subsolution"]["points"] = []
    del bare["subsolution"]["fib"]
    rep = recheck("rocks2", bare)
    assert rep.verdict == VERIFIED, rep.lines()
    assert "subsolution-fib" not in [n for n, _, _ in rep.obligations]


@lru_cache(maxsize=None)
def _good() -> str:
    cert, problem, _ = _with_lattice("rocks2", 10)
    _claim(cert, Fraction(_point(cert, problem, _initial_key(problem), [5, 5])[2]))
    return json.dumps(cert)


def _mutant(edit):
    c = json.loads(_good())
    edit(c["subsolution"]["lattice"], c)
    return recheck("rocks2", c)


def _message(rep) -> str:
    return next(m for _, s, m in rep.obligations if s == "FAILED")


def _at(blk, base: str, ell: list) -> list:
    """The point with ``base``'s values outside r0, r1 and levels ``ell``."""
    part = base.split(",r0=")[0]
    return next(p for p in blk["points"] if p[0].split(",r0=")[0] == part and p[1] == ell)


B0 = "x=0,o=0,done=false,r0=false,r1=false"


@pytest.mark.parametrize("what", ["b0+1/1000", "b0+1", "far+100", "every+1/10"])
def test_lattice_value_above_its_backup_fails(what):
    def edit(blk, c):
        if what.startswith("b0"):
            p = _at(blk, B0, [5, 5])
            p[2] = q(Fraction(p[2]) + Fraction(what[3:]))
        elif what == "far+100":
            p = _at(blk, "x=2,o=1,done=false,r0=false,r1=false", [3, 8])
            p[2] = q(Fraction(p[2]) + 100)
        else:
            for p in blk["points"]:
                p[2] = q(Fraction(p[2]) + Fraction(1, 10))

    rep = _mutant(edit)
    assert rep.verdict == NOT_VERIFIED
    assert failed(rep) == "subsolution-lattice", rep.lines()
    assert "above its backup" in _message(rep) and "lattice point #" in _message(rep)


def _set_level(blk, i, text):
    blk["levels"][i] = text


MALFORMED = {  # edit -> (failing obligation, words of its message)
    "level 1/10 -> 1/9": (lambda b, c: _set_level(b, 1, "1/9"),
                          ("subsolution-lattice", "above its backup")),
    "level 5/10 -> 51/100": (lambda b, c: _set_level(b, 5, "51/100"),  # b0 interpolated
                             ("subsolution-lower", "above the sub-solution's value")),
    "levels not ascending": (lambda b, c: _set_level(b, 3, "1/10"),
                             ("subsolution-corners", "do not ascend")),
    "last level not 1": (lambda b, c: _set_level(b, 10, "9/10"),
                         ("subsolution-corners", "do not ascend")),
    "base x=0 -> x=1": (lambda b, c: _at(b, B0, [5, 5]).__setitem__(
        0, B0.replace("x=0", "x=1")), ("subsolution-corners", "listed twice")),
    "base not a state": (lambda b, c: _at(b, B0, [5, 5]).__setitem__(
        0, B0.replace("done=false", "done=true")), ("subsolution-corners", "is not in the")),
    "base unknown": (lambda b, c: _at(b, B0, [5, 5]).__setitem__(0, "x=7"),
                     ("subsolution-corners", "no state")),
    "variable r1 -> done": (lambda b, c: b["variables"].__setitem__(1, "done"),
                            ("subsolution-corners", "is not in the model")),
    "variable r1 -> x": (lambda b, c: b["variables"].__setitem__(1, "x"),
                         ("subsolution-corners", "not boolean")),
    "variable unknown": (lambda b, c: b["variables"].__setitem__(1, "r9"),
                         ("subsolution-corners", "no variable r9")),
    "variables swapped": (lambda b, c: b["variables"].reverse(),
                          ("subsolution-lattice", "above its backup")),
    "index 5 -> 4": (lambda b, c: _at(b, B0, [5, 5])[1].__setitem__(0, 4),
                     ("subsolution-corners", "listed twice")),
    "index out of range": (lambda b, c: _at(b, B0, [5, 5])[1].__setitem__(0, 11),
                           ("subsolution-corners", "indices in 0..10")),
    "index vector short": (lambda b, c: _at(b, B0, [5, 5])[1].pop(),
                           ("subsolution-corners", "indices in 0..10")),
    "values of two points swapped": (
        lambda b, c: (lambda p, r: (p.__setitem__(2, r[2]), r.__setitem__(2, "0")))(
            _at(b, B0, [5, 5]), _at(b, B0, [0, 10])),
        ("subsolution-lattice", "above its backup")),
}


@pytest.mark.parametrize("what", sorted(MALFORMED))
def test_lattice_mutant_fails(what):
    edit, (ob, words) = MALFORMED[what]
    rep = _mutant(edit)
    assert rep.verdict == NOT_VERIFIED, rep.lines()
    assert failed(rep) == ob and words in _message(rep), rep.lines()


SCHEMA = {
    "variables repeated": lambda b: b["variables"].__setitem__(1, "r0"),
    "no variables": lambda b: b.__setitem__("variables", []),
    "one level": lambda b: b.__setitem__("levels", ["0"]),
    "level not rational": lambda b: _set_level(b, 1, "0.1"),
    "point of two items": lambda b: b["points"][0].pop(),
    "negative index": lambda b: b["points"][0][1].__setitem__(0, -1),
    "value not rational": lambda b: b["points"][0].__setitem__(2, 1.5),
    "unknown key": lambda b: b.__setitem__("extra", 1),
    "no points key": lambda b: b.pop("points"),
}


@pytest.mark.parametrize("what", sorted(SCHEMA))
def test_malformed_lattice_is_a_schema_error(what):
    c = json.loads(_good())
    SCHEMA[what](c["subsolution"]["lattice"])
    rep = recheck("rocks2", c)
    assert rep.verdict == UNKNOWN and rep.error.startswith("schema:"), rep.error


def _reference_lat(ck, problem, w: dict[int, int], vals: dict, levels) -> Fraction | None:
    """L_lat(w/Σw) straight from the spec (every corner combination, listed value or
    Lc(b_{β,ℓ}) of the enumerated product), for comparison with the checker's."""
    model = problem.model
    vs = [i for i, v in enumerate(model.variables) if v.name in ("r0", "r1")]
    tot = sum(w.values())
    b = {s: Fraction(k, tot) for s, k in w.items()}
    rest = lambda s: tuple(x for i, x in enumerate(model.valuations[s]) if i not in vs)
    if len({rest(s) for s in b}) != 1:
        return None
    mu = [sum(p for s, p in b.items() if model.valuations[s][i]) for i in vs]
    for s, p in b.items():
        if p != prod((m if model.valuations[s][i] else 1 - m) for m, i in zip(mu, vs)):
            return None
    per = []
    for m in mu:
        if m in levels:
            per.append([(levels.index(m), Fraction(1))])
        else:
            i = max(j for j, x in enumerate(levels) if x < m)
            lo, hi = levels[i], levels[i + 1]
            per.append([(i, (hi - m) / (hi - lo)), (i + 1, (m - lo) / (hi - lo))])
    index = {(rest(s), tuple(model.valuations[s][i] for i in vs)): s
             for s in range(problem.n_states)}
    base = rest(next(iter(b)))
    out = Fraction(0)
    for combo in product(*per):
        ell = tuple(j for j, _ in combo)
        wt = prod(x for _, x in combo)
        if (base, ell) in vals:
            out += wt * vals[(base, ell)]
            continue
        lc = Fraction(0)
        for bits in product((0, 1), repeat=len(vs)):
            pr = prod(levels[j] if x else 1 - levels[j] for x, j in zip(bits, ell))
            if pr:
                t = index[(base, bits)]
                lc += pr * Fraction(ck.cint_c.get(t, 0), ck.cm)
        out += wt * lc
    return out * tot


def test_lattice_interpolation_is_the_specified_one():
    """The checker's Σw·L_lat (Lc(b) plus the listed corners' δ) equals the spec's sum over
    all corner combinations, on product beliefs with marginals between and on the levels,
    with some points dropped (their corners valued by Lc); non-products give None."""
    import random

    cert = json.loads(_good())
    _, problem, _ = _solved("rocks2")
    blk = cert["subsolution"]["lattice"]
    rng = random.Random(7)
    blk["points"] = [p for p in blk["points"] if rng.random() < 0.7]
    ck = _checker("rocks2", cert)
    levels = [Fraction(x) for x in blk["levels"]]
    model = problem.model
    index = model.state_index()
    vals = {}
    for name, ell, v in blk["points"]:
        s = index[name]
        vals[(tuple(model.valuations[s][:3]), tuple(ell))] = Fraction(v)
    bases = sorted({n.rsplit(",r0=", 1)[0] for n, _, _ in blk["points"]})
    for _ in range(300):
        base = rng.choice(bases)
        mu = [rng.choice([Fraction(0), Fraction(1), Fraction(1, 2), Fraction(3, 10),
                          Fraction(rng.randint(1, 99), 100), Fraction(rng.randint(1, 6), 7)])
              for _ in range(2)]
        w = {}
        for r0, r1 in product((0, 1), repeat=2):
            p = (mu[0] if r0 else 1 - mu[0]) * (mu[1] if r1 else 1 - mu[1])
            name = f"{base},r0={'true' if r0 else 'false'},r1={'true' if r1 else 'false'}"
            if p:
                w[index[name]] = p
        den = max(p.denominator for p in w.values())
        w = {s: int(p * den) for s, p in w.items()}
        assert ck._lat_hat(w) == _reference_lat(ck, problem, w, vals, levels)
        if len(w) > 1:  # perturbed weights: on four states no product any more
            s = max(w)
            w2 = {**w, s: w[s] + 1}
            got = ck._lat_hat(w2)
            assert got == _reference_lat(ck, problem, w2, vals, levels)
            assert (got is None) == (len(w) == 4)
    # two non-lattice parts in one support (x differs): the rule does not apply
    mixed = {index[B0]: 1, index[B0.replace("x=0", "x=1")]: 1}
    assert ck._lat_hat(mixed) is None


def test_hidden_non_boolean_variable():
    """k : [0..2] is hidden next to the rock: a lattice over r0 verifies, but the initial
    belief (k uniform on its support) is no lattice belief, so L_lat does not apply there
    and the claimed lower is unchanged; k itself cannot be a lattice variable."""
    cert, problem, res = _with_lattice("hidden_int", 2, ("r0",))
    rep = recheck("hidden_int", cert)
    assert rep.verdict == VERIFIED, rep.lines()
    ck = _checker("hidden_int", cert)
    key = _initial_key(problem)
    assert len(key) == 6 and ck._lat_hat(dict(key)) is None
    one_k = {s: k for s, k in key if problem.state_name(s).endswith("k=1")}
    assert len(one_k) == 2 and ck._lat_hat(one_k) is not None
    bad = copy.deepcopy(cert)
    bad["subsolution"]["lattice"]["variables"] = ["k"]
    assert failed(recheck("hidden_int", bad)) == "subsolution-corners"
    assert "not boolean" in _message(recheck("hidden_int", bad))


def _rock1_upper(horizon: int) -> Fraction:
    """An exact upper bound of optCost(b0) for ROCK1: the best policy that plans
    ``horizon`` steps over the beliefs (μ = P(r0), exact Fractions) and then walks east
    and exits (expectimin with that policy's cost at the leaves)."""
    acc = {0: (Fraction(8, 10), Fraction(2, 10)), 1: (Fraction(6, 10), Fraction(4, 10))}

    @lru_cache(maxsize=None)
    def best(x: int, mu: Fraction, h: int) -> Fraction:
        leave = (1 - x) + 1 + 12 * mu  # east until the exit
        if h == 0:
            return leave
        opts = [leave if x == 1 else 1 + best(1, mu, h - 1)]  # east
        if x > 0:
            opts.append(1 + best(x - 1, mu, h - 1))  # west
        if x == 0:
            opts.append(mu * 1 + (1 - mu) * 8 + best(0, Fraction(0), h - 1))  # sample
        good, bad = acc[x]
        p0 = mu * good + (1 - mu) * bad  # check0: o = 0 with good·μ + bad·(1 − μ)
        if 0 < mu < 1:
            opts.append(1 + p0 * best(x, mu * good / p0, h - 1)
                        + (1 - p0) * best(x, mu * bad / (1 - p0), h - 1))
        return min(opts)

    return best(1, Fraction(1, 2), horizon)


def test_lattice_value_is_below_a_brute_force_optimum():
    """ROCK1 with levels i/4 and i/10: the lattice value at b0 verifies and is ≤ an exact
    upper bound of the optimum from a 12-step exhaustive belief search (and ≤ the FSC's)."""
    up = _rock1_upper(12)
    assert up <= _rock1_upper(6)
    for n in (4, 10):
        cert, problem, res = _with_lattice("rock1", n, ("r0",))
        v0 = Fraction(_point(cert, problem, _initial_key(problem), [n // 2])[2])
        if v0 > res.lower:
            _claim(cert, v0)
        rep = recheck("rock1", cert)
        assert rep.verdict == VERIFIED, rep.lines()
        assert v0 <= up and v0 <= res.upper, (float(v0), float(up), float(res.upper))


def test_lattice_point_may_lean_on_the_sawtooth():
    """Coarse levels: the lattice point at b0 given the sawtooth's value there fails the
    first try (max(Lc, L_lat) at the successors) and passes with the full L."""
    cert, problem, res = _with_lattice("rocks2", 2)
    p = _point(cert, problem, _initial_key(problem), [1, 1])
    p[2] = cert["claim"]["lower"]  # 309/40 > the lattice's own 6.5
    rep = recheck("rocks2", cert)
    assert rep.verdict == VERIFIED, rep.lines()
    ck = _checker("rocks2", cert)
    ck.latc = {}
    key = _initial_key(problem)
    assert not ck._passes_lat(key, dict(key), Fraction(p[2]))
    p[2] = q(Fraction(p[2]) + Fraction(1, 10))  # above optCost = 7.9
    assert failed(recheck("rocks2", cert)) == "subsolution-lattice"


def test_sawtooth_point_may_lean_on_the_lattice():
    """A sawtooth point at b0 with the lattice's value (above what the sawtooth alone
    gives) verifies with the lattice and fails without it."""
    cert = json.loads(_good())
    _, problem, _ = _solved("rocks2")
    (_, b0), = problem.initial_beliefs
    v0 = cert["claim"]["lower"]
    cert["subsolution"]["points"].append(
        {"belief": {problem.state_name(s): q(p) for s, p in b0}, "value": v0})
    rep = recheck("rocks2", cert)
    assert rep.verdict == VERIFIED, rep.lines()
    del cert["subsolution"]["lattice"]
    assert failed(recheck("rocks2", cert)) == "subsolution-points"


# -- the batched first try (checker/bounds.py ``_lat_batch``) against the per-point one ----
@lru_cache(maxsize=None)
def _lattice_text(name: str, n: int, names=("r0", "r1")) -> str:
    cert, _, _ = _with_lattice(name, n, names)
    return json.dumps(cert)


def _tries(name: str, cert: dict) -> tuple[dict, int, int, int]:
    """Return ({point index: batched verdict}, agreements, points not batched, points
    failing) where the batched verdict of each point (True/False/None) is compared with
    ``_passes_lat`` on the same point."""
    ck = _checker(name, cert)
    ck.latc = {}
    lat, pts = ck.lat, cert["subsolution"]["lattice"]["points"]
    by: dict[int, list[int]] = {}
    for i, (base, _, _) in enumerate(pts):
        by.setdefault(lat.nvid[ck.index[base]], []).append(i)
    got, agree, alone, fails = {}, 0, 0, 0
    for nid, members in by.items():
        ws = [ck._lat_belief(i, pts[i][0], (nid, tuple(pts[i][1]))) for i in members]
        verdict = ck._lat_batch(nid, members, [ck._lat_acts(w) for w in ws])
        for i, w, ok in zip(members, ws, verdict):
            ck.updates.clear()
            ck.bplans.clear()
            old = ck._passes_lat(tuple(w.items()), w, Fraction(pts[i][2]))
            got[i] = ok
            fails += not old
            if ok is None:
                alone += 1
            else:
                assert ok == old, (name, i, pts[i], ok, old)
                agree += 1
    return got, agree, alone, fails


_NUDGE = st.sampled_from([Fraction(1, 10**9), Fraction(1, 1000), Fraction(1, 10), 1,
                          -Fraction(1, 1000), -1])


@settings(max_examples=20, deadline=None, suppress_health_check=list(HealthCheck))
@given(name=st.sampled_from(["rocks2", "rocks2_swap", "rock1", "hidden_int"]),
       n=st.sampled_from([2, 4, 10]), seed=st.integers(0, 2**32 - 1),
       nudges=st.lists(st.tuples(st.floats(0, 1), _NUDGE), max_size=12),
       drop=st.lists(st.floats(0, 1), max_size=6))
def test_batched_first_try_agrees_with_the_per_point_one(name, n, seed, nudges, drop):
    """Point by point, the batched verdict equals ``_passes_lat``'s, with values raised and
    lowered (some points then fail) and points left out (valued by their corner bound)."""
    names = ("r0",) if name in ("rock1", "hidden_int") else ("r0", "r1")
    cert = json.loads(_lattice_text(name, n, names))
    pts = cert["subsolution"]["lattice"]["points"]
    for u, d in nudges:
        p = pts[min(int(u * len(pts)), len(pts) - 1)]
        p[2] = q(Fraction(p[2]) + d)
    for u in drop:
        if len(pts) > 1:
            pts.pop(min(int(u * len(pts)), len(pts) - 1))
    got, agree, alone, _ = _tries(name, cert)
    assert agree + alone == len(pts)
    if name == "rocks2_swap":  # [swap] at x=1: those points are tried alone, the rest not
        assert alone and agree
    else:
        assert not alone


def test_batched_first_try_covers_the_rocksample_like_models():
    """On the unchanged certificates every point passes the batched first try, except on
    rocks2_swap at x=1, whose [swap] does not factorise (tried alone there); the obligation
    holds."""
    for name, names in (("rocks2", ("r0", "r1")), ("rock1", ("r0",)),
                        ("hidden_int", ("r0",)), ("rocks2_swap", ("r0", "r1"))):
        cert = json.loads(_lattice_text(name, 10, names))
        got, _, alone, fails = _tries(name, cert)
        assert fails == 0 and all(ok is not False for ok in got.values())
        pts = cert["subsolution"]["lattice"]["points"]
        swap = {i for i, p in enumerate(pts) if p[0].startswith("x=1,")}
        assert {i for i, ok in got.items() if ok is None} == (swap if name == "rocks2_swap"
                                                              else set())
        rep = recheck(name, cert)  # (the claim may now be below the evidence: "bounds")
        assert ("subsolution-lattice", "ok", "") in rep.obligations, rep.lines()


def lattice_backup(name: str, cert: dict, i: int) -> Fraction:
    """The exact backup of lattice point #i (min over A of c + Σ_z P(z)·L(b^{a,z}), the
    full L) by the checker's per-point code."""
    ck = _checker(name, cert)
    ck.latc = {}
    base, ell, _ = cert["subsolution"]["lattice"]["points"][i]
    w = ck._lat_belief(i, base, (ck.lat.nvid[ck.index[base]], tuple(ell)))
    return ck._backup(tuple(w.items()), w) / (ck.D * sum(w.values()))


@pytest.mark.parametrize("ell", [[5, 4], [3, 7], [9, 1]])
def test_point_in_the_middle_of_a_base_at_and_above_its_backup(ell):
    """One point in the middle of base B0 (neither first nor last of its base) set to its
    exact backup verifies; 10⁻⁹ above it fails, naming that point (the batch must not
    lose a point's position in its base's table)."""
    cert = json.loads(_good())
    pts = cert["subsolution"]["lattice"]["points"]
    p = _at(cert["subsolution"]["lattice"], B0, ell)
    i = pts.index(p)
    part = B0.split(",r0=")[0]
    mine = [j for j, r in enumerate(pts) if r[0].split(",r0=")[0] == part]
    assert mine[0] < i < mine[-1]
    top = lattice_backup("rocks2", cert, i)
    assert top > Fraction(p[2])
    p[2] = q(top)
    rep = recheck("rocks2", cert)
    assert rep.verdict == VERIFIED, rep.lines()
    p[2] = q(top + Fraction(1, 10**9))
    rep = recheck("rocks2", cert)
    assert rep.verdict == NOT_VERIFIED and failed(rep) == "subsolution-lattice", rep.lines()
    assert _message(rep).startswith(f"lattice point #{i} "), _message(rep)


@lru_cache(maxsize=1)
def _rs44() -> tuple[str, object]:
    """RockSample[4,4] (benchmarks/models): certificate text and problem; its Win is
    state-level (``state_win``), where ``_lat_pooled`` applies."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "models" / "rocksample_4_4.prism"
    res = api.solve(load_model(path), None, method="bounds", time_limit=60)
    cert = build_certificate(res.problem, path, {}, res)
    assert "state_win" in cert and "lattice" in cert["subsolution"]
    return json.dumps(cert), res.problem


def test_pooled_checks_agree_with_the_per_point_ones_on_a_state_level_win():
    """RockSample[4,4] (20 000 points, levels 0, 1/20, 1/2, 19/20, 1): per base, the
    pooled A(supp b) equals ``_lat_acts`` of each point's belief, the batched verdict
    equals ``_passes_lat`` on a few bases (some values raised), and a point whose support
    meets the target or mixes observations is refused by the pooled check too."""
    from surecost.checker.bounds import Failed
    from surecost.checker.check import _Checker

    text, problem = _rs44()
    cert = json.loads(text)
    pts = cert["subsolution"]["lattice"]["points"]
    for j in range(0, len(pts), 97):
        pts[j][2] = q(Fraction(pts[j][2]) + Fraction(1, 10 ** (j % 4 + 1)))
    ck = _Checker(cert, b"", lambda consts: problem, {})
    for ob in ("model_build", "states", "initial", "state_win_losing", "state_win_mdp",
               "state_win_strategy", "state_win_supports"):
        getattr(ck, "ob_" + ob)()
    ck._read_subsolution()
    ck.latc = {}
    lat = ck.lat
    by: dict[int, list[int]] = {}
    for i, (base, _, _) in enumerate(pts):
        by.setdefault(lat.nvid[ck.index[base]], []).append(i)
    fails = 0
    for n, (nid, members) in enumerate(sorted(by.items())):
        ws = [ck._lat_belief(i, pts[i][0], (nid, tuple(pts[i][1]))) for i in members]
        pooled = ck._lat_pooled(nid, members)
        assert pooled == [ck._lat_acts(w) for w in ws]
        if n % 8:
            continue
        verdict = ck._lat_batch(nid, members, pooled)
        for i, w, ok in zip(members, ws, verdict):
            ck.updates.clear()
            ck.bplans.clear()
            assert ok is ck._passes_lat(tuple(w.items()), w, Fraction(pts[i][2])), i
            fails += not ok
    assert fails
    # the pooled per-point checks refuse what the per-point ones refuse
    ck.target = set(ck.target) | {min(ck._lat_belief(0, pts[0][0], (
        lat.nvid[ck.index[pts[0][0]]], tuple(pts[0][1]))))}
    with pytest.raises(Failed, match=r"lattice point #0 .*meets the target"):
        ck._lat_pooled(lat.nvid[ck.index[pts[0][0]]], [0])
