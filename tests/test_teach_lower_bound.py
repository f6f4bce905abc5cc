"""F(N) of §4.1: sizes, belief supports, and optCost = 3·2^{p*} − 2 (F(1) = 10, F(2) = 190)."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import pytest

from surecost import api, teach
from surecost.evaluate import evaluate
from surecost.grammar.explicit import make_problem
from surecost.grammar.loader import load_model
from surecost.grammar.properties import Property

MODELS = Path(__file__).resolve().parents[1] / "models"


def _model(n, tmp_path):
    path = tmp_path / f"lower_bound_{n}.prism"
    path.write_text(teach.lower_bound(n))
    return load_model(path)


def _prop(model):
    return Property("rmin", frozenset(model.labels["goal"]), text='Rmin=? [F "goal"]')


def test_primes_and_values():
    assert teach.primes(5) == [2, 3, 5, 7, 11]
    assert [teach.lower_bound_value(n) for n in (1, 2)] == [10, 190]
    assert teach.lower_bound_value(3) == 3 * 2**30 - 2


@pytest.mark.parametrize("n,states,pstar", [(1, 5, 2), (2, 8, 6), (3, 13, 30), (4, 20, 210)])
def test_sizes_and_winning_supports(tmp_path, n, states, pstar):
    model = _model(n, tmp_path)
    assert (model.n_states, model.n_choices, model.n_observations) == (states, 2 * states, 4)
    win = api.winning(model, _prop(model))
    assert win.almost_sure
    # {s0}, {T}, {bad} and the p* loop supports; all but {bad} winning
    assert (len(win.supports), len(win.win)) == (pstar + 3, pstar + 2)


@pytest.mark.parametrize("n,value", [(1, 10), (2, 190)])
def test_solve_reproduces_the_optimum(tmp_path, n, value):
    model = _model(n, tmp_path)
    res = api.solve(model, _prop(model), epsilon=Fraction(1, 10))
    assert res.certified and res.lower <= value <= res.upper, (res.lower, res.upper)


def test_f3_is_solved_exactly_by_both_methods_and_its_certificate_checks(tmp_path):
    """F(3): optCost = 3·2^30 − 2 exactly (Algorithm 1 alone would need ~2^30 steps). The
    finite belief MDP's solution starts policy iteration from a value iteration that stops
    once its greedy policy is stable (the values converge only after ~2^30 sweeps)."""
    from surecost import cli
    from surecost.checker.check import check_files

    path = tmp_path / "f3.prism"
    path.write_text(teach.lower_bound(3))
    model = load_model(path)
    for method in ("paper", "bounds"):
        res = api.solve(model, _prop(model), method=method, time_limit=60)
        assert res.certified and res.lower == res.upper == 3 * 2**30 - 2, method
    cert = tmp_path / "f3.json"
    assert cli.main(["solve", str(path), "-q", "--cert", str(cert)]) == 0
    assert check_files(path, cert).verdict == "VERIFIED"


@pytest.mark.parametrize("n,value,k", [(1, 10, 26), (2, 190, 565)])
def test_algorithm1_alone_brackets_the_optimum(tmp_path, n, value, k):
    """The paper's loop without the exact closure of the finite belief MDP."""
    model = _model(n, tmp_path)
    res = api.solve(model, _prop(model), epsilon=Fraction(1, 10), exact_closure=False)
    assert res.certified and res.lower <= value <= res.upper, (res.lower, res.upper)
    assert res.k == k, res.k


class _Canonical:
    """# in s0; then a while fewer than p*−1 a's were played in a row; then #."""

    def __init__(self, problem, pstar):
        self.p, self.pstar = problem, pstar
        self.a = problem.actions.index("a")
        self.h = problem.actions.index("hash")
        self.s0 = next(s for s, _ in problem.initial_beliefs[0][1])

    def start(self, s):
        return -1  # at s0

    def act(self, m):
        return ((self.h if m in (-1, self.pstar - 1) else self.a, Fraction(1)),)

    def update(self, m, a, z, t):
        return -1 if t == self.s0 else m + 1


@pytest.mark.parametrize("n", [1, 2, 3])
def test_canonical_strategy_costs_3_times_2_to_pstar_minus_2(tmp_path, n):
    model = _model(n, tmp_path)
    problem = make_problem(model, _prop(model))
    pstar = 1
    for p in teach.primes(n):
        pstar *= p
    res = evaluate(problem, _Canonical(problem, pstar))
    assert res.probability == 1
    assert res.value == 3 * 2**pstar - 2, res.value


def test_paper_estimate_exceeds_the_optimum():
    # the paper's displayed p*·2·2^{p*} is above optCost: 16 > 10, 768 > 190
    for n, pstar in ((1, 2), (2, 6)):
        assert pstar * 2 * 2**pstar > teach.lower_bound_value(n)


@pytest.mark.parametrize("n", [1, 2])
def test_models_folder_holds_the_generated_files(n):
    assert (MODELS / f"lower_bound_{n}.prism").read_text() == teach.lower_bound(n)


def test_models_folder_pfa_example_is_generated():
    pfa = teach.read_pfa(MODELS / "pfa_example.json")
    text = teach.pfa_reduction(pfa, "pfa_example.prism", source="pfa_example.json")
    assert (MODELS / "pfa_example.prism").read_text() == text


@pytest.mark.parametrize("n", [1, 2, 3])
def test_cli_strategy_file_evaluates_to_the_optimum(tmp_path, n):
    import json
    import subprocess
    import sys

    model, strat = tmp_path / "f.prism", tmp_path / "f.json"
    r = subprocess.run([sys.executable, "-m", "surecost", "teach", "lower-bound", str(n),
                        "-o", str(model), "--strategy", str(strat)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "surecost", "evaluate", str(model), str(strat),
                        "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert (d["probability"], d["value"]) == ("1", str(teach.lower_bound_value(n))), d


def test_closed_solution_resumes_value_iteration_when_the_early_policy_fails(tmp_path,
                                                                             monkeypatch):
    """If policy iteration fails from the early-stopped value iteration's policy, the value
    iteration goes on to its budget and policy iteration runs again (same exact value)."""
    from surecost.symbolic import iteration as I

    model = _model(2, tmp_path)
    real, calls = I._policy_iteration, []

    def first_fails(q, nodes, policy, max_rounds):
        calls.append(dict(policy))
        return None if len(calls) == 1 else real(q, nodes, policy, max_rounds)

    monkeypatch.setattr(I, "_policy_iteration", first_fails)
    res = api.solve(model, _prop(model), method="paper")
    assert res.lower == res.upper == 190 and len(calls) == 2
