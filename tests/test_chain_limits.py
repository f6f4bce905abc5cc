"""The σ_allow chain's exact solve under limits (symbolic/chain.py): large components are
solved in a child process that a deadline stops, and too large ones are refused at once."""

from __future__ import annotations

import os
import random
import time
from fractions import Fraction

import pytest

from surecost.symbolic import chain


def _rows(n: int, seed: int = 1) -> dict:
    """One strongly connected component of n pairs (a ring plus random edges), each row
    leaving the component with probability 1/10 (so the system is regular)."""
    rnd = random.Random(seed)
    rows = {}
    for i in range(n):
        succ = {(i + 1) % n: Fraction(1, 2)}
        for _ in range(3):
            j = rnd.randrange(n)
            succ[j] = succ.get(j, Fraction(0)) + Fraction(2, 15)
        rows[i] = (Fraction(rnd.randint(1, 3)), tuple(succ.items()))  # mass 9/10 inside
    return rows


def _residual_ok(rows, x) -> bool:
    return all(x[v] == c + sum(p * x[w] for w, p in dist) for v, (c, dist) in rows.items())


def test_child_solve_equals_the_direct_one(monkeypatch):
    rows = _rows(60)
    direct, _ = chain.solve_rows(rows)
    monkeypatch.setattr(chain, "FORK_MIN", 10)
    forked, _ = chain.solve_rows(rows)
    assert forked == direct and _residual_ok(rows, forked)


def test_deadline_stops_the_child_and_leaves_no_process(monkeypatch):
    monkeypatch.setattr(chain, "FORK_MIN", 10)
    rows = _rows(1500)
    before = _children()
    t0 = time.monotonic()
    with pytest.raises(TimeoutError):
        chain.solve_rows(rows, deadline=time.monotonic() + 0.5)
    assert time.monotonic() - t0 < 10
    assert _children() <= before  # the child was killed and reaped (no zombie either)


def _children() -> set[int]:
    out = set()
    for task in os.scandir(f"/proc/{os.getpid()}/task"):
        with open(os.path.join(task.path, "children")) as f:
            out.update(int(t) for t in f.read().split())
    return out


def test_too_large_a_component_is_refused_at_once(monkeypatch):
    monkeypatch.setattr(chain, "DENSE_MAX", 100)
    t0 = time.monotonic()
    with pytest.raises(chain.ChainTooLarge, match="component of 150 pairs"):
        chain.solve_rows(_rows(150))
    assert time.monotonic() - t0 < 5


def test_solve_reports_the_refusal_as_not_certified(external):
    from surecost.api import solve
    from surecost.grammar import load_model

    m = load_model(external / "paynt/models/pomdp/grid/obstacle/sketch.templ")
    t0 = time.monotonic()
    res = solve(m, 'R{"steps"}min=? [ F "goal" ]', time_limit=60)
    assert time.monotonic() - t0 < 30
    assert not res.certified and "component of 6647 pairs" in res.reason, res.reason
    assert res.lower == 0 and res.upper == float("inf")
