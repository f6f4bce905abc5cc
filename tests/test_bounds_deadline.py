"""``solve --method bounds`` on a state-level Win, and its time limit.

* RockSample[4,4] (step start) with the state-level Win forced (``statewin.py``: Win =
  {U ⊆ W_MDP}, no support listed): stage 1 must give the class bottom controller, so the
  certified upper bound is finite within a few seconds; the controller passes the
  independent exact FSC check of ``test_bounds_core`` and the sub-solution its check.
* With certification made slow on purpose (a lower check costing time per point, giving
  up at its deadline like the real one), ``bounds()`` must still return within its time
  limit plus a small slack, with sound certified bounds (the old schedule gave the lower
  check "its own 30 s" past the limit).
* The vectorised exact corners satisfy corner(s) ≤ c(s, a) + Σ δ·corner for every
  winning state and enabled action, in Fractions, on both integer paths.
"""

from __future__ import annotations

import sys
import time
from fractions import Fraction as F
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings

from surecost.grammar.loader import load_model
from surecost.grammar.properties import parse_property
from surecost.grammar.explicit import make_problem
from surecost.symbolic import bottom as BT
from surecost.symbolic import bounds as B
from surecost.symbolic import winning
from surecost.symbolic.statewin import state_win

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_bounds_core import _win, check_fsc, check_witnesses  # noqa: E402
from test_solve_core import grid, small_pomdps  # noqa: E402

MODELS = Path(__file__).resolve().parents[1] / "benchmarks" / "models"


@pytest.fixture(scope="module")
def rs44():
    m = load_model(MODELS / "rocksample_4_4_step.prism", None)
    p = make_problem(m, parse_property('Rmin=? [F "goal"]'))
    w = state_win(p)
    assert w is not None and w.state_level
    return p, w


def test_state_level_win_gets_a_finite_certified_upper_bound(rs44, monkeypatch):
    p, w = rs44
    # the upper bound's test: without the lattice, which at 3 s now fits with its coarse
    # levels (about 1 s) and leaves the upper search less time (20.03 was measured)
    monkeypatch.setattr(B, "LATTICE", False)
    t0 = time.monotonic()
    r = B.bounds(p, w, F(1, 1000), "mult", time_limit=3.0)
    took = time.monotonic() - t0
    assert took < 3.0 + 3.0
    assert [b["kind"] for b in r.stats["bottom"]][:1] == ["class"]
    assert r.upper != float("inf") and r.fsc is not None
    assert check_fsc(p, r.fsc) == r.upper
    # optCost ≈ 15 on this model; 3 s leave the search little time on a loaded machine
    # (20.6 was seen at load average 5)
    assert r.lower <= r.upper < 25
    _lower_holds(p, w, r)


def test_solve_uses_the_class_controller_on_a_state_level_win():
    m = load_model(MODELS / "rocksample_4_4_step.prism", None)
    from surecost.api import solve

    old = winning.STATEWIN_MIN_STATES
    try:
        winning.STATEWIN_MIN_STATES = 0
        res = solve(m, None, epsilon=F(1, 1000), method="bounds", time_limit=3.0,
                    engine="bdd")
    finally:
        winning.STATEWIN_MIN_STATES = old
    assert getattr(res.win, "state_level", False)
    assert res.upper != float("inf") and res.seconds < 3.0 + 3.0


def test_slow_certification_still_ends_by_the_time_limit(rs44, monkeypatch):
    p, w = rs44
    real = B.certify_lower
    calls = []

    def slow(problem, win, m, corners, lower, deadline=None):
        # 2 ms per point plus 0.2 s; gives up (None) at its deadline, as lowercert does
        need = 0.2 + 0.002 * lower.count
        calls.append((lower.count, deadline))
        now = time.monotonic()
        if deadline is not None and now + need > deadline:
            time.sleep(max(0.0, deadline - now))
            return None
        time.sleep(need)
        return real(problem, win, m, corners, lower, deadline)

    monkeypatch.setattr(B, "certify_lower", slow)
    limit = 4.0
    t0 = time.monotonic()
    r = B.bounds(p, w, F(1, 10**6), "mult", time_limit=limit)
    took = time.monotonic() - t0
    assert took < limit + 2.0, (took, calls, r.stats.get("certify"))
    assert len(calls) >= 2  # the first check and at least one after a search chunk
    assert all(d is not None and d <= t0 + limit + 0.5 for _, d in calls)
    _lower_holds(p, w, r)
    if r.fsc is not None:
        assert check_fsc(p, r.fsc) == r.upper
    # the lower check ran on points found by the search, not only on the corners
    assert any(n > 0 for n, _ in calls)


def test_ctrl_c_in_the_search_certifies_what_it_found(rs44, monkeypatch):
    """Ctrl-C inside a search chunk (no time limit: the first chunk is 20 s) certifies the
    points and nodes found since the last check instead of dropping them; the bounds are
    sound (exact checks) and a note says what is happening. (The product lattice is off:
    with it RockSample[4,4] meets even this ε once the interrupted chunk is certified.)"""
    monkeypatch.setattr(B, "LATTICE", False)
    p, w = rs44
    seen, notes = [], []

    class Prog:
        def __call__(self, st):
            seen.append(st)
            if not st.certified and st.seconds > 2.0:
                raise KeyboardInterrupt  # as if Ctrl-C came in the search

        def note(self, msg):
            notes.append(msg)

    r = B.bounds(p, w, F(1, 10**6), "mult", progress=Prog())
    assert r.reason == "interrupted" and notes and "certifying" in notes[0], (r.reason, notes)
    first = max(st.lower for st in seen if st.certified and st.seconds < 2.0)
    assert r.lower > first, (r.lower, first)  # the interrupted chunk's points count
    _lower_holds(p, w, r)
    if r.fsc is not None:
        assert check_fsc(p, r.fsc) == r.upper


def _lower_holds(problem, win, r):
    """The certified lower bound's evidence: witness checks at the points (linear, exact;
    the full sawtooth check is quadratic in the points) and the corner inequalities."""
    sub = r.subsolution
    check_witnesses(problem, win, sub)
    _corners_hold(problem, win, sub.corners)
    assert sum((pz * sub.value(dict(b)) for pz, b in problem.initial_beliefs), F(0)) == r.lower


def _corners_hold(problem, win, corners):
    target = problem.target
    good = B._winning_states(win, target)
    for s in good:
        for a, dist in problem.succ[s].items():
            rhs = problem.cost[s][a] + sum(q * corners.get(t, 0) for t, q in dist
                                           if t not in target)
            assert corners.get(s, 0) <= rhs, (s, a)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.filter_too_much])
@given(small_pomdps())
def test_vectorised_corners_are_a_sub_solution(problem):
    win = _win(problem)
    fv = B._float_corners(problem, B._winning_states(win, problem.target))
    for lim in (BT._LIM, 4):  # int64, then Python integers
        old = BT._LIM
        try:
            BT._LIM = lim
            BT._KITS.pop(problem, None)
            corners, h = B.exact_corners(problem, win, fv)
            _corners_hold(problem, win, corners)
            # inflated float corners are repaired down to a sub-solution too
            corners2, _ = B.exact_corners(problem, win, fv * 3 + 5)
            _corners_hold(problem, win, corners2)
        finally:
            BT._LIM = old
            BT._KITS.pop(problem, None)
    # the corners are the float ones rounded down where those already pass
    good = sorted(B._winning_states(win, problem.target))
    for s in good:
        assert corners.get(s, 0) <= F(fv[s])


def test_grid_corners_match_the_fraction_repair():
    p = grid()
    win = _win(p)
    fv = B._float_corners(p, B._winning_states(win, p.target))
    corners, h = B.exact_corners(p, win, fv)
    _corners_hold(p, win, corners)
    # the float corners of Grid are exact up to rounding: each is within 1e-6 of it
    for s, v in corners.items():
        if s in B._winning_states(win, p.target):
            assert abs(float(v) - fv[s]) < 1e-6
