"""The builder's state loop (semantics.py, session 10): packed state codes, plans shared by
situations, per-plan memos, remembered observations and rewards. Every test builds with
the memos on, nearly off and off (``MEMO_LIMIT`` 2^16, 2, 0) and asserts the same model,
or the same first error, each time."""

from __future__ import annotations

from fractions import Fraction as F

import pytest

from surecost.grammar import semantics
from surecost.grammar.errors import ModelError
from surecost.grammar.semantics import build_text

LIMITS = (1 << 16, 2, 0)


def outcome(text, **kw):
    try:
        m = build_text(text, {}, source="t.prism", **kw)
    except ModelError as e:
        return "error: " + str(e)
    return (m.valuations, m.actions, m.transitions, m.observations, m.observation_names,
            m.initial, sorted((k, sorted(v)) for k, v in m.labels.items()),
            repr(m.rewards), m.warnings)


def same_under_all_limits(monkeypatch, text, **kw):
    got = []
    for limit in LIMITS:
        monkeypatch.setattr(semantics, "MEMO_LIMIT", limit)
        got.append(outcome(text, **kw))
    assert got[0] == got[1] == got[2], (got[0], got[1], got[2])
    return got[0]


PACKED = """
pomdp
observables x, b endobservables
global g : [-3..-1] init -2;
module m
  x : [-5..5] init -5;
  k : [7..7] init 7;
  b : bool init false;
  [a] x < 5 -> 1/3 : (x'=x+1) & (b'=!b) + 1/3 : (g'=-1) + 1/3 : true;
  [c] x > 0 -> (x'=x-2) & (g'=-3);
  [never] x > 9 -> true;
endmodule
rewards "r" [a] true : 1; [c] b : 1/2; endrewards
"""


def test_packed_codes_negative_constant_and_bool_ranges(monkeypatch):
    """Negative bounds, a one-value range (no bits) and bools intern states exactly; the
    valuations hold ints (bools as 0/1); an action never enabled gets no id."""
    got = same_under_all_limits(monkeypatch, PACKED)
    vals, actions, trans = got[0], got[1], got[2]
    assert vals[0] == (-2, -5, 7, 0) and all(type(x) is int for v in vals for x in v)
    assert len(set(vals)) == len(vals) > 20
    assert actions == ("a", "c")  # [never] is never enabled, "" never used
    t0 = trans[0][0]
    assert [p for _, p in t0] == [F(1, 3)] * 3 and [s for s, _ in t0] == sorted(s for s, _ in t0)


def test_deadlocks_renumber_actions_and_keep_order(monkeypatch):
    text = PACKED.replace("[a] x < 5", "[a] x < 2").replace("[c] x > 0", "[c] x > 3")
    got = same_under_all_limits(monkeypatch, text)
    assert got[1][0] == "" and any("deadlock" in w for w in got[8])


PLANS = """
mdp
module m
  x : [0..6] init 0;
  y : [0..2] init 0;
  [a] x < 6 -> 1/2 : (x'=x+1) + 1/2 : (y'=mod(y+1, 3));
  [a] x = 4 & y = 2 -> (x'=0);
  [b] y = 1 -> 1/(x+1) : (x'=0) + 1 - 1/(x+1) : true;
endmodule
module n
  z : bool init false;
  [b] true -> (z'=!z);
  [] z & x = 6 -> (z'=false);
  [] z & x = 6 & y = 2 -> true;
endmodule
"""


def test_plan_errors_come_at_the_same_state(monkeypatch):
    """Errors a plan carries (two [a] commands, two unlabelled commands) and errors met
    while computing a plan's distributions: the same first state and message whatever
    was remembered before."""
    err = same_under_all_limits(monkeypatch, PLANS)
    assert err.startswith("error: ") and "two [a] commands" in err and "x=4,y=2" in err
    ok = PLANS.replace("[a] x = 4 & y = 2 -> (x'=0);", "")
    err = same_under_all_limits(monkeypatch, ok)
    assert "two unlabelled commands" in err, err
    ok = ok.replace("[] z & x = 6 & y = 2 -> true;", "")
    got = same_under_all_limits(monkeypatch, ok)
    assert not isinstance(got, str) and len(got[0]) > 20
    bad = ok.replace("1/(x+1)", "(x-3)/((x-3)*(x+1))")
    err = same_under_all_limits(monkeypatch, bad)
    assert "division by zero" in err and "x=3" in err, err


def test_normalised_products_count_once_per_state(monkeypatch):
    text = PLANS.replace("[a] x = 4 & y = 2 -> (x'=0);", "").replace(
        "[] z & x = 6 & y = 2 -> true;", "").replace("1 - 1/(x+1) : true", "1/2 : true")
    got = same_under_all_limits(monkeypatch, text, normalize=True)
    assert any("normalised" in w for w in got[8]), got[8]


OBS = """
pomdp
observables y endobservables
observable "far" = x > 2;
observable "q" = 6/(x - K);
const int K;
module m
  x : [0..5] init 0;
  y : [0..1] init 0;
  [go] x < 5 -> 1/2 : (x'=x+1) + 1/2 : (y'=1-y);
  [go] x = 5 -> true;
endmodule
label "l" = 2/(x - L) > 0;
const int L;
"""


def test_observations_and_labels_fail_at_the_same_state(monkeypatch):
    got = same_under_all_limits(monkeypatch, OBS.replace("const int K;", "const int K = 9;")
                                .replace("const int L;", "const int L = 9;"))
    assert "far" in dict(got[6]) and len(set(got[3])) == len(got[4]) > 6
    err = same_under_all_limits(monkeypatch, OBS.replace("const int K;", "const int K = 4;")
                                .replace("const int L;", "const int L = 9;"))
    assert "division by zero" in err and 'observable "q"' in err and "x=4" in err, err
    err = same_under_all_limits(monkeypatch, OBS.replace("const int K;", "const int K = 9;")
                                .replace("const int L;", "const int L = 3;"))
    assert "division by zero" in err and 'label "l"' in err and "x=3" in err, err


def test_rewards_remembered_by_plan(monkeypatch):
    text = PLANS.replace("[a] x = 4 & y = 2 -> (x'=0);", "").replace(
        "[] z & x = 6 & y = 2 -> true;", "") + """
rewards "r"
  [a] true : x/2;
  [b] z : 1;
  y = 1 : 1/3;
  [] true : 5;
endrewards
"""
    got = same_under_all_limits(monkeypatch, text)
    assert "Fraction(1, 3)" in got[7] and "Fraction(5, 1)" in got[7]


@pytest.mark.parametrize("lo,hi", [(0, 0), (-1, 0), (0, 1), (-(1 << 40), 1 << 40)])
def test_wide_and_narrow_ranges(monkeypatch, lo, hi):
    text = f"""mdp
module m
  x : [{lo}..{hi}] init {lo};
  c : [0..3] init 0;
  [a] c < 3 -> 1/2 : (x'={hi}) & (c'=c+1) + 1/2 : (x'={lo}) & (c'=c+1);
endmodule"""
    got = same_under_all_limits(monkeypatch, text)
    assert {v[0] for v in got[0]} == {lo, hi}
