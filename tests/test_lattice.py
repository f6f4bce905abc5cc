"""The product-lattice lower bound (symbolic/lattice.py): the rule, the points, the bound.

Every listed point is re-checked here by a plain implementation (Fractions over
``problem.succ``, no numpy), the decomposition is compared with the belief it claims to
split, and the bound is compared with upper bounds (certified controllers) and with the
corner bound it must not fall below.
"""

from __future__ import annotations

from fractions import Fraction
from itertools import product
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from surecost import api
from surecost.grammar.loader import load_model
from surecost.symbolic import bounds as B
from surecost.symbolic import lattice as LT
from surecost.symbolic.evidence import SubSolution

REPO = Path(__file__).resolve().parents[1]


def tiny_rocks(acc0="9/10", acc1="4/5", bad=10, left=10) -> str:
    """A 1×3 RockSample: rocks at x=0 and x=2, start x=1, noisy checks, exit east of x=2."""
    a0, a1 = Fraction(acc0), Fraction(acc1)
    lines = [
        "pomdp",
        "observables x, o, done endobservables",
        "module m",
        "  x : [0..2];",
        "  o : [0..1];",
        "  done : bool;",
        "  r0 : bool;",
        "  r1 : bool;",
        "  [west] !done & x>0 -> (x'=x-1)&(o'=0);",
        "  [west] !done & x=0 -> (done'=true)&(x'=0)&(o'=0)&(r0'=false)&(r1'=false);",
        "  [east] !done & x<2 -> (x'=x+1)&(o'=0);",
        "  [east] !done & x=2 -> (done'=true)&(x'=0)&(o'=0)&(r0'=false)&(r1'=false);",
        "  [sample] !done & x=0 -> (r0'=false)&(o'=0);",
        "  [sample] !done & x=2 -> (r1'=false)&(o'=0);",
        "  [sample] !done & x=1 -> (done'=true)&(x'=0)&(o'=0)&(r0'=false)&(r1'=false);",
    ]
    for r, (rx, acc) in enumerate(((0, a0), (2, a1))):
        for x in range(3):
            q = Fraction(1) if x == rx else acc if abs(x - rx) == 1 else (acc + 1) / 2 - Fraction(1, 4)
            if q == 1:
                lines.append(f"  [check{r}] !done & x={x} & r{r} -> (o'=0);")
                lines.append(f"  [check{r}] !done & x={x} & !r{r} -> (o'=1);")
            else:
                lines.append(f"  [check{r}] !done & x={x} & r{r} -> {q}:(o'=0) + {1 - q}:(o'=1);")
                lines.append(f"  [check{r}] !done & x={x} & !r{r} -> {1 - q}:(o'=0) + {q}:(o'=1);")
    lines += ["  [west] done -> true;", "  [east] done -> true;", "  [sample] done -> true;",
              "endmodule",
              "init !done & x=1 & o=0 endinit",
              'label "goal" = done;',
              'rewards "cost"',
              "  [west] !done & x>0 : 1;",
              f"  [west] !done & x=0 : 100 + {left}*((r0?1:0)+(r1?1:0));",
              "  [east] !done & x<2 : 1;",
              f"  [east] !done & x=2 : 1 + {left}*((r0?1:0)+(r1?1:0));",
              f"  [sample] !done & x=0 : r0 ? 1 : {bad};",
              f"  [sample] !done & x=2 : r1 ? 1 : {bad};",
              f"  [sample] !done & x=1 : 100 + {left}*((r0?1:0)+(r1?1:0));",
              "  [check0] !done : 1;", "  [check1] !done : 1;",
              "endrewards"]
    return "\n".join(lines) + "\n"


def setup(text: str):
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "tiny.prism"
        path.write_text(text)
        model = load_model(path)
    return _prepare(model)


def _prepare(model):
    """(problem, Win, exact corners) as ``bounds.bounds`` makes them."""
    problem = api.problem_of(model, None)
    win = api._bounds_state_win(problem, "auto") or api._win(problem, "auto")
    good = B._winning_states(win, problem.target)
    fv = B._float_corners(problem, good, 5.0)
    corners, _ = B.exact_corners(problem, win, fv)
    return problem, win, corners


def plain_check(problem, win, lat, corners) -> int:
    """Check every listed point with Fractions: v ≤ min_a [c(b,a) + Σ_z P(z)·L_lat(b^{a,z})]
    (L_lat from the rule itself, unlisted lattice beliefs valued by their corner bound,
    non-lattice successors by theirs). Returns the number of points checked."""
    from surecost.symbolic.lowercert import point_actions

    def lc(b):
        return sum((p * corners.get(s, Fraction(0)) for s, p in b.items()), Fraction(0))

    def L(b):
        got = lat.value(b, lc)
        return lc(b) if got is None else got

    n = 0
    for (base, ell), v in lat.points.items():
        b = lat.belief(base, ell)
        assert b is not None and abs(sum(b.values()) - 1) == 0
        assert len({problem.obs[s] for s in b}) == 1 and not set(b) & problem.target
        best = None
        for a in point_actions(problem, win, frozenset(b)):
            c = sum((p * problem.cost[s][a] for s, p in b.items()), Fraction(0))
            post: dict[int, dict[int, Fraction]] = {}
            for s, p in b.items():
                for t, pr in problem.succ[s][a]:
                    if t not in problem.target:
                        post.setdefault(problem.obs[t], {})
                        post[problem.obs[t]][t] = post[problem.obs[t]].get(t, 0) + p * pr
            for u in post.values():
                pz = sum(u.values())
                c += pz * L({t: x / pz for t, x in u.items()})
            best = c if best is None or c < best else best
        assert v <= best, f"point {base, ell}: {v} > backup {best}"
        n += 1
    return n


def test_factor_variables_are_the_hidden_booleans():
    problem, _, _ = setup(tiny_rocks())
    names = [problem.model.variables[i].name for i in LT.factor_variables(problem)]
    assert names == ["r0", "r1"]
    fig3 = api.problem_of(load_model(REPO / "models" / "fig3.prism"), None)
    assert LT.factor_variables(fig3) == ()


def test_tiny_rocks_points_pass_a_plain_check_and_bound_lies_below_upper():
    problem, win, corners = setup(tiny_rocks())
    lat, st_ = LT.lattice_bound(problem, win, corners)
    assert lat is not None and st_["levels"] == ["0", "1/20", "1/2", "19/20", "1"]
    assert plain_check(problem, win, lat, corners) == len(lat.points) > 0
    sub = SubSolution(corners=dict(corners), points=[], lattice=lat)
    lo = sum(pz * sub.value(dict(b)) for pz, b in problem.initial_beliefs)
    lc = sum(pz * sub.corner_value(dict(b)) for pz, b in problem.initial_beliefs)
    assert lo > lc  # the lattice lifts the corner bound
    res = api.solve(problem, None, epsilon=Fraction(1, 1000), method="bounds", time_limit=20)
    assert res.upper != float("inf") and lo <= res.upper
    assert res.lower >= lo  # the solve reports at least the lattice's value


@settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.sampled_from(["3/5", "7/10", "9/10", "19/20"]),
       st.sampled_from(["3/5", "4/5", "99/100"]), st.integers(2, 12), st.integers(0, 12))
def test_random_tiny_rocks_lattice_is_sound(acc0, acc1, bad, left):
    problem, win, corners = setup(tiny_rocks(acc0, acc1, bad, left))
    lat, _ = LT.lattice_bound(problem, win, corners)
    if lat is None:
        return
    plain_check(problem, win, lat, corners)
    sub = SubSolution(corners=dict(corners), points=[], lattice=lat)
    lo = sum(pz * sub.value(dict(b)) for pz, b in problem.initial_beliefs)
    res = api.solve(problem, None, epsilon=Fraction(1, 100), method="bounds", time_limit=5)
    assert lo <= res.upper


@settings(max_examples=60, deadline=None)
@given(st.lists(st.fractions(0, 1, max_denominator=8), min_size=2, max_size=2),
       st.booleans(), st.integers(0, 3))
def test_decompose_splits_products_exactly_and_refuses_others(marg, perturb, which):
    problem, _, _ = setup(tiny_rocks())
    V = LT.factor_variables(problem)
    lat = LT.Lattice(problem, V, (Fraction(0), Fraction(1, 2), Fraction(1)))
    base = next(lat.base_of(s) for s in range(problem.n_states)
                if not problem.model.valuations[s][problem.model.variables.index(
                    next(v for v in problem.model.variables if v.name == "done"))])
    idx = lat.index()
    b = {}
    for bits in product((0, 1), repeat=2):
        val = list(base)
        p = Fraction(1)
        for r, bit, m in zip(V, bits, marg):
            val[r] = bit
            p *= m if bit else 1 - m
        if p:
            b[idx[tuple(val)]] = p
    if perturb and len(b) >= 2:
        ks = sorted(b)
        s0, s1 = ks[which % len(ks)], ks[(which + 1) % len(ks)]
        d = min(b[s0], b[s1]) / 3
        b[s0] += d
        b[s1] -= d
    got = lat.decompose(b)
    # the product test: b is a product of its marginals iff decompose accepts it
    ms = [sum((p for s, p in b.items() if problem.model.valuations[s][r]), Fraction(0))
          for r in V]
    is_product = all(p == Fraction(1) * _prod(problem, V, s, ms) for s, p in b.items())
    assert (got is not None) == is_product
    if got is not None:
        _, parts = got
        assert sum(w for w, _ in parts) == 1
        mix: dict[int, Fraction] = {}
        for w, ell in parts:
            for s, p in lat.belief(base, ell).items():
                mix[s] = mix.get(s, 0) + w * p
        assert {s: p for s, p in mix.items() if p} == b


def _prod(problem, V, s, ms):
    out = Fraction(1)
    for r, m in zip(V, ms):
        out *= m if problem.model.valuations[s][r] else 1 - m
    return out


def test_rocksample_4_4_lattice_bound_and_solve():
    problem, win, corners = _rs44()
    lat, st_ = LT.lattice_bound(problem, win, corners)
    # 4 rocks, 16 cells × 2 sensor outputs: 32 bases × 5^4 level vectors (fine levels)
    assert st_["variables"] == 4 and st_["listed"] == st_["points"] == 20000
    sub = SubSolution(corners=dict(corners), points=[], lattice=lat)
    lo = sum(pz * sub.value(dict(b)) for pz, b in problem.initial_beliefs)
    assert Fraction(14999, 1000) < lo <= 15  # the certified upper bound is 15.000002


def _rs44():
    return _prepare(load_model(REPO / "benchmarks" / "models" / "rocksample_4_4.prism"))


def test_lattice_off_gives_the_sawtooth_only(monkeypatch):
    problem, win, corners = setup(tiny_rocks())
    monkeypatch.setattr(B, "LATTICE", False)
    off = api.solve(problem, None, epsilon=Fraction(1, 1000), method="bounds", time_limit=3)
    monkeypatch.setattr(B, "LATTICE", True)
    on = api.solve(problem, None, epsilon=Fraction(1, 1000), method="bounds", time_limit=3)
    assert on.bounds.stats.get("lattice") and "lattice" not in off.bounds.stats
    assert on.lower >= off.lower or on.lower == on.upper


def _cert_and_check(text: str, tmp_path, limit: float = 10):
    import json

    from surecost.checker.check import check
    from surecost.grammar import make_problem
    from surecost.grammar.properties import parse_property
    from surecost.symbolic.certificate import build_certificate

    path = tmp_path / "m.prism"
    path.write_text(text)
    model = load_model(path)
    res = api.solve(model, None, epsilon=Fraction(1, 1000), method="bounds", time_limit=limit)
    cert = json.loads(json.dumps(build_certificate(res.problem, path, {}, res)))

    def run(c):
        def build(consts):
            return make_problem(load_model(path, consts), parse_property(c["property"]))
        return check(c, path.read_bytes(), build)

    return res, cert, run


def test_lattice_certificate_verifies_and_mutants_do_not(tmp_path):
    from surecost.checker.check import NOT_VERIFIED, VERIFIED

    res, cert, run = _cert_and_check(tiny_rocks(), tmp_path)
    lat = cert["subsolution"].get("lattice")
    assert lat and lat["variables"] == ["r0", "r1"] and lat["points"]
    rep = run(cert)
    assert rep.verdict == VERIFIED, rep
    assert ("subsolution-lattice", "ok", "") in rep.obligations
    import copy

    # where the claimed lower is the lattice's, the certificate needs the block
    sub = res.bounds.subsolution
    assert sub.lattice is not None
    lat_root = sum(pz * sub.lattice.value(dict(b), sub.corner_value)
                   for pz, b in res.problem.initial_beliefs)
    if lat_root == res.lower:
        bad = copy.deepcopy(cert)
        del bad["subsolution"]["lattice"]
        assert run(bad).verdict == NOT_VERIFIED
    # a point raised by 1 is above its backup
    bad = copy.deepcopy(cert)
    top = max(range(len(lat["points"])), key=lambda i: Fraction(lat["points"][i][2]))
    bad["subsolution"]["lattice"]["points"][top][2] = str(Fraction(lat["points"][top][2]) + 1)
    assert run(bad).verdict == NOT_VERIFIED


def test_ctrl_c_during_the_lattice_keeps_the_certified_start(monkeypatch):
    problem, win, _ = setup(tiny_rocks())

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(LT, "lattice_bound", interrupted)
    res = B.bounds(problem, win, Fraction(1, 100), time_limit=20)
    assert res.reason == "interrupted" and res.lower <= res.upper
    assert res.lower > 0  # the corner (or FIB) bound, certified


def test_a_lattice_that_would_not_fit_the_time_is_not_built():
    problem, win, corners = _rs44()
    import time

    # even the coarse lattice (32 bases × 3^4 = 2 592 points, ~0.5 s predicted) does not fit
    lat, why = LT.lattice_bound(problem, win, corners, deadline=time.monotonic() + 0.2)
    assert lat is None and "would not fit" in why


def test_the_coarse_lattice_is_built_when_the_fine_one_would_not_fit(monkeypatch):
    problem, win, corners = _rs44()
    import time

    cands = LT.initial_lattice(problem, LT.factor_variables(problem))
    assert [[str(x) for x in lv] for lv, _ in cands] == [
        ["0", "1/20", "1/2", "19/20", "1"], ["0", "1/2", "1"]]
    assert LT.count_bases(problem, LT.factor_variables(problem)) == 32
    # at 0.01 s a point the fine lattice (20 000 points) is predicted at 200 s, the coarse
    # one at 26 s (a prediction, so the test does not depend on the machine's speed)
    monkeypatch.setattr(LT, "SEC_PER_POINT", 0.01)
    lat, st_ = LT.lattice_bound(problem, win, corners, deadline=time.monotonic() + 100)
    assert lat is not None and st_["levels"] == ["0", "1/2", "1"], st_
    assert st_["points"] == 2592
    assert plain_check(problem, win, lat, corners) == len(lat.points) > 0
    sub = SubSolution(corners=dict(corners), points=[], lattice=lat)
    lo = sum(pz * sub.value(dict(b)) for pz, b in problem.initial_beliefs)
    lc = sum(pz * sub.corner_value(dict(b)) for pz, b in problem.initial_beliefs)
    assert lc < lo <= 15


def test_the_exact_check_in_chunks_gives_the_same_values(monkeypatch):
    """Rows cut by a chunk boundary of the terms get both partial sums."""
    problem, win, corners = setup(tiny_rocks())
    lat, _ = LT.lattice_bound(problem, win, corners)
    for chunk in (1, 7, 64):
        monkeypatch.setattr(LT, "CHUNK", chunk)
        lat2, _ = LT.lattice_bound(problem, win, corners)
        assert lat2.points == lat.points


def test_the_lattice_reports_its_progress(monkeypatch):
    problem, win, corners = setup(tiny_rocks())
    monkeypatch.setattr(LT, "TICK", 0.0)
    msgs = []
    LT.lattice_bound(problem, win, corners, progress=msgs.append)
    assert any(m.startswith("lattice: ") and "points" in m for m in msgs), msgs
    assert any("value iteration" in m for m in msgs) and any("exact check" in m for m in msgs)
    # through the solve and the CLI's progress line: the stage's message and the certified
    # lower bound so far (the corners' or FIB's)
    steps = []
    res = B.bounds(problem, win, Fraction(1, 100), time_limit=20, progress=steps.append)
    assert not any(h.stage for h in res.history)  # messages only, not bounds
    assert [s.stage for s in steps if s.stage][:2] == [
        "corners: the fully observable values", "lower: the fast informed bound"]
    staged = [s for s in steps if s.stage.startswith("lattice: ")]
    assert staged and all(s.certified and s.k == 0 for s in staged)
    from surecost.cmd_solve import _Progress

    shown = []
    line = _Progress(True)
    line.show = shown.append
    line(staged[0])
    assert shown[0].startswith("lattice: ") and "certified lower=" in shown[0], shown


def test_cli_rocksample_4_4_with_the_lattice_certifies_and_checks(tmp_path, capsys):
    from surecost.cli import main

    cert = tmp_path / "rs44.cert"
    path = REPO / "benchmarks" / "models" / "rocksample_4_4.prism"
    assert main(["solve", str(path), "--time-limit", "60", "-q", "--cert", str(cert)]) == 0
    out = capsys.readouterr().out
    assert "≈ [15, 15" in out, out  # the lattice's 14.99999998 at the root
    assert main(["check", str(path), str(cert)]) == 0
    out = capsys.readouterr().out
    assert "c subsolution-lattice: ok" in out and out.strip().endswith("s VERIFIED"), out


def test_an_initial_step_that_draws_the_rocks_still_gets_the_lattice():
    """rocksample_4_4_step.prism starts in one state and draws the rocks in a first step:
    the levels come from the marginals one step later too."""
    problem, win, corners = _prepare(load_model(REPO / "benchmarks" / "models"
                                                / "rocksample_4_4_step.prism"))
    lat, st_ = LT.lattice_bound(problem, win, corners)
    assert "1/2" in st_["levels"]
    sub = SubSolution(corners=dict(corners), points=[], lattice=lat)
    lo = sum(pz * sub.value(dict(b)) for pz, b in problem.initial_beliefs)
    assert Fraction(14999, 1000) < lo <= 15


def test_a_lattice_too_large_for_its_tables_is_not_built(monkeypatch):
    problem, win, corners = setup(tiny_rocks())
    monkeypatch.setattr(LT, "MAX_CELL", 8)  # tiny_rocks: 5 levels, 2 variables = 25 a base
    lat, why = LT.lattice_bound(problem, win, corners)
    assert lat is None and "too large" in why


def test_no_lower_trials_while_the_lattice_is_above_the_sawtooth(monkeypatch):
    """RockSample[4,4] with ε small enough to search: the lattice's 14.99999998 at the root
    is above anything the sawtooth reaches, so the search makes no lower trials (their
    time goes to the upper side); without the lattice it does."""
    problem, win, _ = _rs44()
    res = B.bounds(problem, win, Fraction(1, 10**9), time_limit=8)
    cpu = res.stats["search_cpu"]
    assert res.stats["lattice"]["listed"] > 0 and cpu["trials"] > 0
    assert cpu["lower_trials"] == 0 and cpu["lower"] == 0, cpu
    # nor lower-point workers with --jobs 2
    res = B.bounds(problem, win, Fraction(1, 10**9), time_limit=5, jobs=2)
    assert res.stats["workers"].startswith("not started: the lattice"), res.stats["workers"]
    assert res.lower >= Fraction(14999, 1000)
    monkeypatch.setattr(B, "LATTICE", False)
    res = B.bounds(problem, win, Fraction(1, 10**9), time_limit=8)
    assert res.stats["search_cpu"]["lower_trials"] > 0, res.stats["search_cpu"]


def test_the_evidence_names_the_lattice_in_json_and_verbose_output():
    problem, win, _ = setup(tiny_rocks())
    res = api.solve(problem, None, epsilon=Fraction(1, 1000), method="bounds", time_limit=20)
    ev = res.to_json()["evidence"]
    assert ev["lattice_points"] == len(res.subsolution.lattice.points) > 0, ev
    # (tiny_rocks' upper bound may come from the exact closure: no controller then)
    assert ev["controller_nodes"] == (len(res.fsc.actions) if res.fsc else 0)
    assert ev["fib"] == bool(res.subsolution.fib)
    from surecost.cmd_solve import _bounds_table

    assert f"+ {ev['lattice_points']} lattice points" in _bounds_table(res)
    paper = api.solve(problem, None, epsilon=Fraction(1, 10), method="paper", max_k=3)
    assert paper.to_json()["evidence"] is None
