"""``evaluate``: exact value of fixed strategies (words, solve's JSON) against other methods."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st

from surecost import api
from surecost.evaluate import JsonStrategy, evaluate, parse_word
from surecost.grammar.errors import ModelError
from surecost.grammar.explicit import make_problem, tabular
from surecost.grammar.loader import load_model
from surecost.grammar.properties import Property

MODELS = Path(__file__).resolve().parents[1] / "models"


def _problem(name, reward=None):
    model = load_model(MODELS / name)
    return make_problem(model, Property("rmin", frozenset(model.labels["goal"]), reward=reward),
                        allow_negative=True)


def test_word_syntax():
    acts = ("a", "b", "c")
    w = parse_word("a (b (c)^2)^2 (a b)^omega", acts)
    assert (w.prefix, w.loop) == ((0, 1, 2, 2, 1, 2, 2), (0, 1))
    assert parse_word("", acts).length == 0
    assert parse_word("(a)^*", acts).loop == (0,)
    for bad, match in [("a d", "unknown action 'd'"), ("(a", "without '\\)'"),
                       ("a)", "without '\\('"), ("(a)^omega b", "nothing may follow"),
                       ("((a)^omega)", "top level")]:
        with pytest.raises(ModelError, match=match):
            parse_word(bad, acts)


def test_unknown_action_error_has_a_column():
    with pytest.raises(ModelError) as e:
        parse_word("a  zz", ("a",))
    assert (e.value.line, e.value.column) == (1, 4), (e.value.line, e.value.column)


def test_fig3_words():
    p = _problem("fig3.prism")
    b_forever = evaluate(p, parse_word("(b)^omega", p.actions))
    assert (b_forever.probability, b_forever.value) == (1, 2)
    a_forever = evaluate(p, parse_word("(a)^omega", p.actions))
    assert a_forever.probability == Fraction(1, 2) and a_forever.value == math.inf
    assert a_forever.cost is None  # B loops forever: the play never ends
    bbb = evaluate(p, parse_word("b b b", p.actions))
    assert (bbb.probability, bbb.cost, bbb.value) == (Fraction(7, 8), Fraction(7, 4), math.inf)


@pytest.mark.parametrize("name,reward,max_k", [
    ("cheese_small.prism", "unit", None),     # stationary: the finite belief MDP solved
    ("robot_ran.prism", "turn2", None),
    ("grid4x3.prism", "unit", 3),             # finite DAG, then sigma_allow
    ("cheese_large.prism", "baseline2", 2),
])
def test_solve_strategy_json_evaluates_to_solve_upper(name, reward, max_k):
    model = load_model(MODELS / name)
    prop = Property("rmin", frozenset(model.labels["goal"]), reward=reward)
    res = api.solve(model, prop, epsilon=Fraction(1, 10), max_k=max_k)
    data = json.loads(json.dumps(res.strategy.to_json()))
    problem = make_problem(model, prop)
    ev = evaluate(problem, JsonStrategy(problem, data))
    assert ev.probability == 1
    assert ev.value == res.upper, (ev.value, res.upper)


@pytest.mark.parametrize("name,reward,limit", [
    ("cheese_small.prism", "unit", None),     # finite belief MDP: the exact stationary FSC
    ("grid4x3.prism", "unit", 2.0),           # a searched FSC, value rounded up to dyadics
    ("robot_ran.prism", "turn2", None),
])
def test_bounds_strategy_is_the_fsc_and_evaluates_within_the_bounds(name, reward, limit):
    """--method bounds --strategy writes the controller behind the upper bound: played on
    the product chain its exact value lies in [lower, upper] (= upper when exact)."""
    model = load_model(MODELS / name)
    prop = Property("rmin", frozenset(model.labels["goal"]), reward=reward)
    res = api.solve(model, prop, epsilon=Fraction(1, 100), method="bounds", time_limit=limit)
    assert res.strategy is not None
    data = json.loads(json.dumps(res.strategy.to_json()))
    problem = make_problem(model, prop)
    ev = evaluate(problem, JsonStrategy(problem, data))
    assert ev.probability == 1
    assert res.lower <= ev.value <= res.upper, (res.lower, ev.value, res.upper)
    if res.lower == res.upper:
        assert ev.value == res.upper
    if data["kind"] == "fsc":
        assert Fraction(data["upper"]) == res.upper


def test_cli_bounds_strategy_file_any_name(tmp_path):
    """``solve --strategy S`` writes the FSC whatever S is called, and ``evaluate`` reads a
    file of any name as a JSON strategy."""
    path, strat = MODELS / "cheese_small.prism", tmp_path / "s.strat"
    run = [sys.executable, "-m", "surecost"]
    prop = ["--prop", 'R{"unit"}min=? [F "goal"]']
    r = subprocess.run(run + ["solve", str(path), *prop, "--method", "bounds", "-q", "--json",
                              "--strategy", str(strat)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    upper = json.loads(r.stdout)["upper"]
    r = subprocess.run(run + ["evaluate", str(path), str(strat), *prop, "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["value"] == upper, (r.stdout, upper)


def test_cli_word_and_json(tmp_path):
    path = MODELS / "fig3.prism"
    r = subprocess.run([sys.executable, "-m", "surecost", "evaluate", str(path), "(b)^omega",
                        "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert (d["probability"], d["cost"], d["value"]) == ("1", "2", "2"), d
    r = subprocess.run([sys.executable, "-m", "surecost", "evaluate", str(path), "a q"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "unknown action 'q'" in r.stderr, r.stderr


# ----- random POMDPs: the product-chain solve against forward propagation of the word

@st.composite
def small_pomdps(draw):
    n = draw(st.integers(2, 4))
    acts = ["x", "y"]
    trans, costs = {}, {}
    for s in range(n):
        for a in acts:
            w = draw(st.lists(st.integers(0, 2), min_size=n, max_size=n)
                     .filter(lambda w: sum(w) > 0))
            trans[(s, a)] = {t: Fraction(v, sum(w)) for t, v in enumerate(w) if v}
            costs[(s, a)] = draw(st.integers(-2, 3))
    obs = [0] * n
    word = draw(st.lists(st.sampled_from(acts), max_size=6))
    return tabular(trans, obs, {0: 1}, {"goal": {n - 1}}, costs), word


def _forward(problem, word):
    dist = dict(problem.initial_beliefs[0][1])
    cost = Fraction(0)
    for a in word:
        ai = problem.actions.index(a)
        nxt: dict[int, Fraction] = {}
        for s, p in dist.items():
            if s in problem.target:
                nxt[s] = nxt.get(s, Fraction(0)) + p
                continue
            cost += p * problem.cost[s][ai]
            for t, q in problem.succ[s][ai]:
                nxt[t] = nxt.get(t, Fraction(0)) + p * q
        dist = nxt
    return sum((p for s, p in dist.items() if s in problem.target), Fraction(0)), cost


@settings(max_examples=40, deadline=None)
@given(small_pomdps())
def test_finite_words_match_forward_propagation(case):
    model, word = case
    problem = make_problem(model, Property("rmin", frozenset(model.labels["goal"])),
                           allow_negative=True)
    res = evaluate(problem, parse_word(" ".join(word), problem.actions))
    prob, cost = _forward(problem, word)
    assert (res.probability, res.cost) == (prob, cost)
    assert res.value == (cost if prob == 1 else math.inf)


@settings(max_examples=30, deadline=None)
@given(small_pomdps(), st.integers(1, 3))
def test_omega_loop_is_the_limit_of_its_unrollings(case, reps):
    """P((w)^omega reaches T) is the limit of P(w^k); check monotone and bounded by it."""
    model, word = case
    if not word:
        return
    problem = make_problem(model, Property("rmin", frozenset(model.labels["goal"])),
                           allow_negative=True)
    text = " ".join(word)
    inf = evaluate(problem, parse_word(f"({text})^omega", problem.actions))
    prev = Fraction(0)
    for k in range(reps, reps + 3):
        p, _ = _forward(problem, word * k)
        assert prev <= p <= inf.probability, (prev, p, inf.probability)
        prev = p
