"""The lower check's shortcuts with the fast informed bound (lowercert.py): FIB hints from
the search, and actions that pass on the FIB's own backup Σ_s w(s)·α_a(s) without successor
beliefs (every successor's witness "fib"). On noisy Hallway the second one occurs, and the
certificate must still verify with the independent checker."""

import json
from fractions import Fraction
from types import SimpleNamespace

from surecost import api
from surecost.checker.check import VERIFIED, check
from surecost.grammar.cassandra import load_cassandra
from surecost.symbolic import bounds as B
from surecost.symbolic.certificate import build_certificate
from surecost.symbolic.statewin import state_win


def test_fib_backup_shortcut_fires_and_certificate_verifies(external):
    path = external / "sarsop" / "Hallway.pomdp"
    problem = api.problem_of(load_cassandra(path, target="56..59"), None)
    win = state_win(problem)
    r = B.bounds(problem, win, Fraction(1, 10**6), "mult", time_limit=8, closure=False)
    st = getattr(r.subsolution, "stats", {})  # (set by lowercert.certify_lower)
    assert st.get("kept", 0) > 0 and st.get("fib_actions", 0) > 0, st
    assert 0 < r.lower <= r.upper
    res = SimpleNamespace(problem=problem, win=win, chain=None, iteration=None, fsc=r.fsc,
                          subsolution=r.subsolution, lower=r.lower, upper=r.upper,
                          epsilon=Fraction(1, 10**6), mode="mult", certified=r.certified)
    cert = json.loads(json.dumps(build_certificate(problem, path, {}, res)))
    rep = check(cert, path.read_bytes(), lambda consts: problem)
    assert rep.verdict == VERIFIED, rep.lines()
