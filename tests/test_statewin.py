"""The state-level shortcut for Win (symbolic/statewin.py) against the support exploration."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings

from surecost.grammar.explicit import make_problem, tabular
from surecost.grammar.properties import Property
from surecost.symbolic import winning
from surecost.symbolic.explicit_win import solve_win
from surecost.symbolic.statewin import state_win

from test_symbolic_winning import fig3, random_problems

S = frozenset
MODELS = Path(__file__).resolve().parents[1] / "benchmarks" / "models"


def _agrees(got, want):
    """Win/Allow/successors of the shortcut equal the exploration's on every reachable support."""
    assert got.initial == want.initial
    assert got.almost_sure == want.almost_sure
    for u in want.supports:
        assert (u in got.win) == (u in want.win), (sorted(u), sorted(got.w_states))
        if u in want.win:
            assert got.allow[u] == tuple(want.allow[u]), (sorted(u), got.allow[u], want.allow[u])
        if u in want.succ:
            assert got.succ[u] == want.succ[u]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problem=random_problems())
def test_shortcut_matches_exploration_when_it_applies(problem):
    got = state_win(problem)
    if got is not None:
        _agrees(got, solve_win(problem))


def test_counterexample_models_agree():
    """The two hand-made pair-level examples: the shortcut applies and agrees exactly."""
    t = {(0, "a"): {0: 1}, (1, "a"): {1: "1/2", 2: "1/2"}, (2, "a"): {2: 1}}
    m = tabular(t, [0, 0, 1], {0: "1/2", 1: "1/2"}, {"goal": {2}}, {(0, "a"): 1, (1, "a"): 1})
    for p in (make_problem(m, Property("rmin", S({2}))), fig3(), fig3(False)):
        got = state_win(p)
        want = solve_win(p)
        if got is not None:
            _agrees(got, want)


def _two_needs():
    """s0 needs a, s1 needs b, one observation: no action is safe for both (A(z) = ∅)."""
    t = {(0, "a"): {2: 1}, (0, "b"): {3: 1}, (1, "a"): {3: 1}, (1, "b"): {2: 1},
         (2, "a"): {2: 1}, (2, "b"): {2: 1}, (3, "a"): {3: 1}, (3, "b"): {3: 1}}
    m = tabular(t, [0, 0, 1, 2], {0: "1/2", 1: "1/2"}, {"goal": {2}})
    return make_problem(m, Property("pmax1", S({2})))


def _trap_loop():
    """s0: a → T, b → s0, c → trap; s1 (same obs): a → trap, b → s1, c → T.

    Both win in the MDP, but only b is safe for both: τ plays b and loops forever.
    """
    t = {(0, "a"): {2: 1}, (0, "b"): {0: 1}, (0, "c"): {3: 1},
         (1, "a"): {3: 1}, (1, "b"): {1: 1}, (1, "c"): {2: 1}}
    for s in (2, 3):
        for a in "abc":
            t[(s, a)] = {s: 1}
    m = tabular(t, [0, 0, 1, 2], {0: 1}, {"goal": {2}})
    return make_problem(m, Property("pmax1", S({2})))


@pytest.mark.parametrize("make", [_two_needs, _trap_loop])
def test_refuses_when_one_strategy_cannot_win_everywhere(make):
    p = make()
    assert state_win(p) is None
    # the engine falls back to the exploration, which still answers
    monkey = winning.STATEWIN_MIN_STATES
    try:
        winning.STATEWIN_MIN_STATES = 0
        r = winning.analyze(p)
    finally:
        winning.STATEWIN_MIN_STATES = monkey
    assert not getattr(r, "state_level", False)
    want = solve_win(p)
    assert r.win == want.win and r.almost_sure == want.almost_sure


def test_trap_loop_win_is_the_exploration_s():
    want = solve_win(_trap_loop())
    assert want.almost_sure  # {s0} alone wins by a; the shortcut just cannot see it


def test_lazy_result_refuses_losing_supports():
    p = fig3(False)
    r = state_win(p)
    assert r is not None
    assert S({0, 2}) not in r.win and S({0}) in r.win
    with pytest.raises(KeyError):
        r.allow[S({0, 2})]
    assert r.allow.get(S({0, 2}), ()) == ()
    ev = r.evidence()
    assert set(ev["winning"]) == {0, 1} and ev["removed"] == {2: 0}


@pytest.fixture(scope="module")
def rocksample44():
    from surecost.grammar.loader import load_model
    from surecost.grammar.properties import parse_property

    m = load_model(MODELS / "rocksample_4_4.prism", None)
    return make_problem(m, parse_property('Pmax>=1 [F "goal"]'))


def test_rocksample_4_4_matches_exploration(rocksample44):
    got = state_win(rocksample44)
    assert got is not None
    _agrees(got, solve_win(rocksample44))


def test_rocksample_4_4_state_win_certificate_verifies(rocksample44):
    import json

    from surecost.checker.check import check
    from surecost.symbolic.certificate import build_certificate

    path = MODELS / "rocksample_4_4.prism"
    cert = json.loads(json.dumps(build_certificate(rocksample44, path, None,
                                                   state_win(rocksample44))))
    rep = check(cert, path.read_bytes(), lambda consts: rocksample44)
    assert rep.verdict == "VERIFIED", rep.lines()
    assert len(cert["state_win"]["winning"]) == rocksample44.n_states


def test_mixed_enabled_actions_are_a_model_error():
    from surecost.grammar.errors import ModelError

    t = {(0, "a"): {1: 1}, (0, "b"): {1: 1}, (1, "a"): {1: 1}, (2, "a"): {1: 1}}
    m = tabular(t, [0, 1, 0], {0: 1}, {"goal": {1}})
    with pytest.raises(ModelError, match="enable different actions"):
        state_win(make_problem(m, Property("pmax1", S({1}))))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problem=random_problems())
def test_solve_through_the_shortcut_gives_the_same_bounds(problem):
    """solve() with the lazy Win (chain, iteration) equals solve() on the explored one."""
    from dataclasses import replace

    from surecost.api import solve

    if state_win(problem) is None:
        return
    costs = tuple({a: Fraction(1) if s not in problem.target | problem.avoid else Fraction(0)
                   for a in row} for s, row in enumerate(problem.cost))
    problem = replace(problem, cost=costs)
    want = solve(problem, epsilon=0, max_k=3, engine="explicit")
    old = winning.STATEWIN_MIN_STATES
    try:
        winning.STATEWIN_MIN_STATES = 0
        got = solve(problem, epsilon=0, max_k=3, engine="bdd")
    finally:
        winning.STATEWIN_MIN_STATES = old
    assert getattr(got.win, "state_level", False)
    assert (got.lower, got.upper, got.almost_sure) == (want.lower, want.upper, want.almost_sure)


# -- certificates -------------------------------------------------------------------------

REPO = Path(__file__).resolve().parents[1]


STUCK = """pomdp
observable "done" = s=2;
module m
  s : [0..2];
  [a] s=0 -> (s'=0);
  [a] s=1 -> 1/2:(s'=1) + 1/2:(s'=2);
  [a] s=2 -> (s'=2);
endmodule
init s<2 endinit
label "goal" = s=2;
"""


def _state_cert(name, prop: str = 'Pmax>=1 [F "goal"]'):
    from surecost.grammar.loader import load_model
    from surecost.grammar.properties import parse_property
    from surecost.symbolic.certificate import build_certificate

    path = name if isinstance(name, Path) else REPO / "models" / f"{name}.prism"
    prop = parse_property(prop)
    p = make_problem(load_model(path, None), prop)
    r = state_win(p)
    assert r is not None
    cert = build_certificate(p, path, None, r)

    def build(consts):
        return make_problem(load_model(path, consts or None), prop)

    return cert, path, build


def _verdict(cert, path, build):
    from surecost.checker.check import check

    return check(cert, path.read_bytes(), build)


@pytest.mark.parametrize("name", ["fig3", "robot_det", "robot_ran", "hidden_target"])
def test_state_win_certificate_verifies(name):
    import json

    cert, path, build = _state_cert(name)
    cert = json.loads(json.dumps(cert))
    rep = _verdict(cert, path, build)
    assert rep.verdict == "VERIFIED", rep.lines()
    assert [n for n, _, _ in rep.obligations if n.startswith("state_win")] == [
        "state_win-losing", "state_win-mdp", "state_win-strategy", "state_win-supports"]
    assert len(cert["supports"]) == len(cert["initial"])


def _mutations(cert):
    import copy

    blk = cert["state_win"]
    if blk["removed"]:
        c = copy.deepcopy(cert)  # a removed state claimed winning
        s, _ = c["state_win"]["removed"].pop()
        c["state_win"]["winning"].append([s, 1, 1])
        yield "removed state claimed winning", c
    for k in (1, 2):  # a non-target state with MDP rank 0 / τ-rank 0
        c = copy.deepcopy(cert)
        for row in c["state_win"]["winning"]:
            if row[k] > 0:
                row[k] = 0
                yield f"rank {k}", c
                break
    c = copy.deepcopy(cert)  # every τ-rank equal: no decrease anywhere
    for row in c["state_win"]["winning"]:
        row[2] = min(row[2], 1)
    if c != cert:  # some state needed rank ≥ 2: now the rank-1 states have no way down
        yield "flat τ-ranks", c
    c = copy.deepcopy(cert)  # an action set made empty
    c["state_win"]["actions"][0][1] = []
    yield "empty A(z)", c
    c = copy.deepcopy(cert)  # Allow of the initial support shortened
    for e in c["supports"]:
        if e["win"] and len(e["allow"]) > 1:
            e["allow"] = e["allow"][:1]
            yield "allow", c
            break
    c = copy.deepcopy(cert)  # the claim flipped
    c["claim"]["almost_sure"] = not c["claim"]["almost_sure"]
    yield "claim", c


@pytest.mark.parametrize("name", ["fig3", "robot_ran"])
def test_state_win_certificate_mutations_fail(name):
    cert, path, build = _state_cert(name)
    for what, bad in _mutations(cert):
        rep = _verdict(bad, path, build)
        assert rep.verdict != "VERIFIED", (what, rep.lines())


def test_state_win_certificate_of_a_losing_start(tmp_path):
    """The initial support {s0, s1} holds s0 ∉ W_MDP: not almost sure, and verified."""
    path = tmp_path / "stuck.prism"
    path.write_text(STUCK)
    cert, path, build = _state_cert(path)
    assert cert["claim"]["almost_sure"] is False
    assert cert["supports"][0]["trapped"] == [0]
    rep = _verdict(cert, path, build)
    assert rep.verdict == "VERIFIED", rep.lines()
    for what, bad in _mutations(cert):
        assert _verdict(bad, path, build).verdict != "VERIFIED", what


def test_bounds_certificate_refused_for_state_level_win():
    from surecost.grammar.errors import ModelError
    from surecost.grammar.loader import load_model
    from surecost.grammar.properties import parse_property
    from surecost.symbolic.certificate import build_certificate

    path = REPO / "models" / "fig3.prism"
    p = make_problem(load_model(path, None), parse_property('Rmin=? [F "goal"]'))

    class _Solved:  # what build_certificate sees of a SolveResult
        win, iteration = state_win(p), None

    with pytest.raises(ModelError, match="state-level"):
        build_certificate(p, path, None, _Solved())


@pytest.mark.parametrize("method", ["paper", "bounds"])
@pytest.mark.parametrize("name", ["fig3", "robot_ran", "hidden_target"])
def test_solve_methods_on_a_state_level_win(name, method):
    """Both solve methods give the explicit run's bounds when Win comes from statewin.py."""
    from surecost.api import solve

    path = REPO / "models" / f"{name}.prism"
    prop = 'R{"unit"}min=? [F "goal"]'
    want = solve(path, prop, epsilon=0.01, method=method, engine="explicit", time_limit=20)
    old = winning.STATEWIN_MIN_STATES
    try:
        winning.STATEWIN_MIN_STATES = 0
        got = solve(path, prop, epsilon=0.01, method=method, engine="bdd", time_limit=20)
    finally:
        winning.STATEWIN_MIN_STATES = old
    assert getattr(got.win, "state_level", False)
    assert got.lower <= got.upper
    assert (got.lower, got.upper) == (want.lower, want.upper)


def test_lazy_win_cannot_be_iterated():
    r = state_win(fig3(False))
    with pytest.raises(TypeError, match="state-level"):
        list(r.win)
    with pytest.raises(TypeError, match="state-level"):
        dict(r.allow)


def test_winning_cli_takes_the_rule_and_writes_a_checkable_certificate(
        capsys, monkeypatch, tmp_path):
    import json

    from surecost.checker.check import check_files
    from surecost.cli import main

    monkeypatch.setattr(winning, "STATEWIN_MIN_STATES", 0)
    model = REPO / "models" / "robot_ran.prism"
    cert = tmp_path / "c.json"
    code = main(["winning", str(model), "--json", "--cert", str(cert)])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["state_level"] and out["almost_sure"]
    assert out["winning_states"] == 14
    assert check_files(model, cert).verdict == "VERIFIED"
    main(["winning", str(model)])
    assert "not enumerated" in capsys.readouterr().out
    data = json.loads(cert.read_text())
    data.update(kind="bounds", epsilon="0", mode="add")
    data["claim"].update(lower="1", upper="1", certified=True)
    cert.write_text(json.dumps(data))
    rep = check_files(model, cert)  # a bounds claim on state_win needs its own evidence
    assert rep.verdict == "NOT VERIFIED", rep.lines()
    assert [(n, why) for n, st, why in rep.obligations if st == "FAILED"] == [
        ("bounds", "no evidence for the lower bound")]


def test_chain_respects_a_deadline():
    """solve() no longer stops at the (now fast) Win: the σ_allow chain keeps the limit."""
    import time

    from surecost.symbolic.chain import solve_chain

    p = fig3(False)
    r = state_win(p)
    with pytest.raises(TimeoutError):
        solve_chain(p, r, deadline=time.monotonic() - 1)
    assert solve_chain(p, r, deadline=time.monotonic() + 60).u_allow == solve_chain(p, r).u_allow
