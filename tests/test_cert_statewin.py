"""Bounds certificates on a state-level Win (``state_win`` + ``subsolution`` + ``fsc``).

When Win comes from ``symbolic/statewin.py`` (Win = {U ⊆ W_MDP}, supports not listed),
``solve --method bounds --cert`` writes the ``state_win`` block with the sub-solution and
controller evidence; the checker derives A(V) = {a | post(V, a) ⊆ W} for the supports it
meets (docs/certificate.md, *State-level Win*). Round trip on RockSample[4,4] (the rule
forced below its 2000-state threshold) through the CLI, agreement of the checker's A(V)
with the solver's Allow, and the helpers of the mutation test (``statewin_bounds_cert``).
"""

from __future__ import annotations

import json
from fractions import Fraction
from functools import lru_cache
from pathlib import Path

import pytest

from surecost.checker.check import VERIFIED, check
from surecost.grammar import load_model
from surecost.symbolic import winning

REPO = Path(__file__).resolve().parents[1]
RS44 = REPO / "benchmarks" / "models" / "rocksample_4_4.prism"
UNIT = 'R{"unit"}min=? [F "goal"]'


class _Forced:
    """Take the state-level rule on every model (threshold 2000 states lowered to 0)."""

    def __enter__(self):
        self.old = winning.STATEWIN_MIN_STATES
        winning.STATEWIN_MIN_STATES = 0

    def __exit__(self, *exc):
        winning.STATEWIN_MIN_STATES = self.old


@lru_cache(maxsize=None)
def statewin_bounds_cert(name: str):
    """Return (certificate as JSON, problem, result, model path) of ``solve --method
    bounds`` on a state-level Win (``name``: a model of models/ or ``"rs44"``)."""
    from surecost import api
    from surecost.symbolic.certificate import build_certificate

    path = RS44 if name == "rs44" else REPO / "models" / f"{name}.prism"
    prop = None if name == "rs44" else UNIT
    with _Forced():
        res = api.solve(load_model(path), prop, method="bounds", engine="bdd",
                        time_limit=20, epsilon=Fraction(1, 10))
    assert getattr(res.win, "state_level", False), name
    cert = json.loads(json.dumps(build_certificate(res.problem, path, {}, res)))
    return cert, res.problem, res, path


def recheck(cert, problem, path, model_bytes=None):
    return check(cert, path.read_bytes() if model_bytes is None else model_bytes,
                 lambda consts: problem)


@pytest.fixture(scope="module")
def rs44_cli(tmp_path_factory):
    """``surecost solve rocksample_4_4.prism --method bounds --cert C`` (state-level rule)."""
    from surecost.cli import main

    from surecost.symbolic import bounds

    cert = tmp_path_factory.mktemp("rs44") / "rs44.cert"
    # the sawtooth path (points on many supports): with the product lattice RockSample[4,4]
    # meets ε at once and the certificate has few sawtooth points (tests/test_lattice.py
    # checks the lattice's certificate on it)
    was, bounds.LATTICE = bounds.LATTICE, False
    try:
        with _Forced():
            code = main(["solve", str(RS44), "--method", "bounds", "--time-limit", "20", "-q",
                         "--cert", str(cert)])
    finally:
        bounds.LATTICE = was
    return code, cert


def test_cli_rocksample_4_4_solve_bounds_cert_then_check(rs44_cli, capsys):
    from surecost.cli import main

    code, cert = rs44_cli
    assert code == 0
    data = json.loads(cert.read_text())
    assert data["kind"] == "bounds" and "state_win" in data
    assert {"subsolution", "fsc"} <= set(data) and not {"chain", "lower_dag", "upper_dag"} & set(data)
    assert len(data["supports"]) == len(data["initial"])
    capsys.readouterr()
    assert main(["check", str(RS44), str(cert)]) == 0
    out = capsys.readouterr().out
    assert out.strip().endswith("s VERIFIED"), out
    for name in ("state_win-supports", "subsolution-points", "fsc-inductive", "bounds"):
        assert f"c {name}: ok" in out, out


@pytest.mark.parametrize("name", ["fig3", "robot_ran", "hidden_target"])
def test_small_state_level_bounds_certificates_verify(name):
    cert, problem, res, path = statewin_bounds_cert(name)
    rep = recheck(cert, problem, path)
    assert rep.verdict == VERIFIED, rep.lines()
    assert Fraction(cert["claim"]["lower"]) == res.lower
    assert Fraction(cert["claim"]["upper"]) == res.upper


def test_checker_allow_is_the_solvers_allow_on_the_supports_it_meets(rs44_cli):
    """A(V) of the checker (from the replayed W) = the solver's Allow(V) = {a | post ⊆ W}."""
    from surecost.checker.check import _bounds_checker
    from surecost.grammar import make_problem
    from surecost.grammar.properties import parse_property
    from surecost.symbolic.statewin import state_win

    _, path = rs44_cli
    cert = json.loads(path.read_text())
    problem = make_problem(load_model(RS44), parse_property(cert["property"]))
    win = state_win(problem)
    ck = _bounds_checker()(cert, RS44.read_bytes(), lambda consts: problem, {})
    assert ck.run().verdict == VERIFIED
    met = [frozenset(w) for w, _, _ in ck.points]  # point supports and their successors
    met += [frozenset(t for t, _ in kid) for kids in list(ck.updates.values())[:300]
            for kid in kids]
    assert len(set(met)) > 50
    for v in set(met):
        if not v <= win.w_states:
            assert ck.sw_allow(v) == ()
            continue
        assert ck.sw_allow(v) == tuple(win.allow[v]), sorted(v)
        assert ck._acts(tuple(sorted((s, 1) for s in v)), {s: 1 for s in v}) == \
            tuple(win.allow[v])


def test_paper_method_on_a_state_level_win_is_refused():
    from surecost import api
    from surecost.grammar.errors import ModelError
    from surecost.symbolic.certificate import build_certificate

    path = REPO / "models" / "fig3.prism"
    with _Forced():
        res = api.solve(load_model(path), UNIT, engine="bdd")
    assert getattr(res.win, "state_level", False)
    with pytest.raises(ModelError, match="--method bounds"):
        build_certificate(res.problem, path, {}, res)
