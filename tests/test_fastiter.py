"""The numpy engine (fastiter.FastDAG) against the reference BeliefDAG: identical everything.

Steps, bounds, criteria, strategies (JSON), the exact closure, and the DAG itself (node
ids and keys, target flags, edges, layers, every value (R, A, E, a*) at every remaining
horizon) must be the same; so must certificates written from the DAG. The int64 guards
and the hash re-check are exercised by shrinking the int64 limit and by a constant hash,
which make the fast engine use object arrays or hand over to the reference engine.
"""

from __future__ import annotations

import dataclasses
import sys
from fractions import Fraction as F
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings

sys.path.insert(0, str(Path(__file__).parent))
from test_solve_core import fig3, grid, small_pomdps  # noqa: E402

from surecost import api  # noqa: E402
from surecost.grammar.explicit import make_problem  # noqa: E402
from surecost.grammar.loader import load_model  # noqa: E402
from surecost.grammar.properties import parse_property  # noqa: E402
from surecost.symbolic import fastiter, iteration  # noqa: E402
from surecost.symbolic.chain import solve_chain, sound_win  # noqa: E402
from surecost.symbolic.explicit_win import solve_win  # noqa: E402
from surecost.symbolic.iteration import algorithm1  # noqa: E402

MODELS = Path(__file__).resolve().parents[1] / "models"


def _prep(problem):
    win = sound_win(problem, solve_win(problem))
    return win, (solve_chain(problem, win) if win.almost_sure else None)


def _dag_state(dag) -> dict:
    dag = getattr(dag, "_dag", dag)  # terminal="mdp" results wrap their DAG
    n = len(dag.nodes)
    return {
        "nodes": list(dag.nodes), "target": [bool(x) for x in dag.is_target],
        "edges": [dag.edges[i] for i in range(n)], "layers": [list(x) for x in dag.layers],
        "vals": [{i: tuple(dag.vals[r][i]) for i in dag.layers[dag.k - r]}
                 for r in range(dag.k + 1)],
        "roots": dag.roots, "k": dag.k, "n": dag.n_beliefs,
        "index": [dag.index.get(key) for key in dag.nodes],
    }


def _summary(res) -> dict:
    out = {
        "history": [{k: v for k, v in s.as_dict().items() if k != "seconds"}
                    for s in res.history],
        "bounds": (res.lower, res.upper, res.upper_paper, res.certified, res.criterion,
                   res.reason, res.upper_k),
        "strategy": res.strategy.to_json(),
        "choices": res.strategy.choices,
        "closed": None if res.closed is None else (res.closed.value, res.closed.policy,
                                                   res.closed.rounds),
    }
    return out


def both(problem, win=None, chain=None, dag=True, guards=True, **kw):
    """Run the reference engine, the fast one from the start and the fast one taking over
    from the reference one at small layers; assert identical results; return the second."""
    if win is None:
        win, chain = _prep(problem)
    eps = kw.pop("eps", F(1, 10))
    ref = algorithm1(problem, win, chain, eps, engine="reference", **kw)
    saved = iteration.FAST_FROM
    out = []
    try:
        for start in (0, 3):
            iteration.FAST_FROM = start
            fast = algorithm1(problem, win, chain, eps, engine="fast", **kw)
            assert _summary(fast) == _summary(ref)
            if dag:
                assert _dag_state(fast.dag) == _dag_state(ref.dag)
            out.append(fast)
            # Unless an int64 bound or the hash fails (``guards=False``), the fast engine
            # is really used: from the start, or once a frontier layer has 3 beliefs.
            rd, fd = getattr(ref.dag, "_dag", ref.dag), getattr(fast.dag, "_dag", fast.dag)
            switched = start == 0 or any(len(x) >= 3 for x in rd.layers[:-1])
            big = max(w for key in rd.nodes for w in key[1::2])
            small = big * rd.D * max(1, rd.im.L) * 1000 < fastiter.LIM
            if guards and ref.history and switched and small:
                assert isinstance(fd, fastiter.FastDAG)
    finally:
        iteration.FAST_FROM = saved
    return out[0]


@settings(max_examples=50, deadline=None,
          suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(small_pomdps())
def test_random_pomdps_identical(problem):
    win, chain = _prep(problem)
    assume(win.almost_sure)
    both(problem, win, chain, max_k=4, exact_closure=False)
    both(problem, win, chain, eps=F(0), max_k=6)


def _model(name, reward):
    return make_problem(load_model(MODELS / f"{name}.prism"),
                        parse_property(f'R{{"{reward}"}}min=? [F "goal"]'))


MODEL_ROWS = [("fig3", "unit", 40), ("cheese_small", "unit", 40),
              ("cheese_small", "baseline2", 40), ("cheese_large", "unit", 40),
              ("cheese_large", "baseline2", 40), ("hidden_target", "unit", 40),
              ("lower_bound_1", "unit", 12), ("lower_bound_2", "unit", 12),
              ("robot_det", "unit", 40), ("robot_det", "turn2", 40),
              ("robot_ran", "unit", 40), ("robot_ran", "turn2", 40),
              ("grid4x3", "unit", 6), ("grid4x3", "narrow", 6)]


def test_every_model_is_listed():
    names = {p.stem for p in MODELS.glob("*.prism")}
    assert names - {n for n, _, _ in MODEL_ROWS} == {"pfa_example"}  # negative costs


@pytest.mark.parametrize("name,reward,k", MODEL_ROWS)
def test_models_identical(name, reward, k):
    problem = _model(name, reward)
    win, chain = _prep(problem)
    if not win.almost_sure:
        pytest.skip("not almost surely reachable: Algorithm 1 does not run")
    both(problem, win, chain, max_k=k, exact_closure=False)
    both(problem, win, chain, max_k=k)


def test_grid_fast_path_really_used():
    p = grid(True)
    res = algorithm1(p, *_prep(p), F(1, 10), max_k=7)
    assert isinstance(res.dag, fastiter.FastDAG)
    assert res.history[5].T == F(51639924, 9765625)
    assert [len(x) for x in res.dag.layers] == [1, 3, 7, 24, 85, 331, 1330, 5373]


@pytest.mark.parametrize("lim", [2 ** 12, 2 ** 24, 2 ** 40])
def test_small_int64_limit(monkeypatch, lim):
    """Object arrays where the bounds exceed the limit, hand-over where the update would."""
    monkeypatch.setattr(fastiter, "LIM", lim)
    for problem, k, over in [(grid(True), 5, True), (grid(), 4, True), (fig3(), 8, False)]:
        res = both(problem, max_k=k, exact_closure=False, guards=False)
        if lim == 2 ** 12:  # 50^2 > 2^12 / 2: the grid hands over at k = 2
            assert isinstance(res.dag, iteration.BeliefDAG) == over


def test_hash_collisions_hand_over(monkeypatch):
    def constant(rows, keys):
        import numpy as np

        return np.zeros(len(rows), dtype=np.uint64)

    monkeypatch.setattr(fastiter, "_hash", constant)
    res = both(grid(True), max_k=4, exact_closure=False, guards=False)
    assert isinstance(res.dag, iteration.BeliefDAG)


def test_belief_limit_and_not_winning():
    p = grid()
    win, chain = _prep(p)
    both(p, win, chain, max_beliefs=200, dag=False)
    # A support outside Allow is refused with the reference engine's message.
    root = frozenset(s for _, b in p.initial_beliefs for s, _ in b)
    bad = dataclasses.replace(win, allow={u: a for u, a in win.allow.items() if u != root})
    for engine in ("reference", "fast"):
        with pytest.raises(RuntimeError, match="not winning"):
            algorithm1(p, bad, chain, F(1, 10), max_k=2, engine=engine)


@pytest.mark.parametrize("name,reward,closure", [("cheese_small", "unit", True),
                                                 ("robot_det", "turn2", False),
                                                 ("grid4x3", "narrow", False)])
def test_certificates_identical(monkeypatch, name, reward, closure):
    from surecost.symbolic.certificate import build_certificate

    path = MODELS / f"{name}.prism"
    prop = f'R{{"{reward}"}}min=? [F "goal"]'
    certs = []
    monkeypatch.setattr(iteration, "FAST_FROM", 0)
    for engine in ("reference", "fast"):
        monkeypatch.setattr(iteration, "ENGINE", engine)
        res = api.solve(load_model(path), prop, exact_closure=closure, max_k=4)
        certs.append(build_certificate(res.problem, path, None, res))
    assert certs[0] == certs[1]


def test_large_tables_hand_over(monkeypatch):
    monkeypatch.setattr(fastiter, "MAX_TABLE", 200)
    res = both(grid(True), max_k=5, exact_closure=False, guards=False)
    assert isinstance(res.dag, iteration.BeliefDAG)


def test_split_initial_belief(tmp_path):
    """Target refinement splits the initial distribution: a target root and a live one."""
    from test_cert_roundtrip import ROUNDS

    path = tmp_path / "rounds.prism"
    path.write_text(ROUNDS.replace("INIT", "s=0 | s=3"))
    problem = make_problem(load_model(path), parse_property('R{"unit"}min=? [F "goal"]'))
    assert len(problem.initial_beliefs) == 2
    win, chain = _prep(problem)
    assert win.almost_sure
    both(problem, win, chain, max_k=5, exact_closure=False)
    assert both(problem, win, chain, max_k=5).lower == F(1, 2)


def test_hand_over_respects_the_deadline():
    """The conversion to the reference engine takes seconds on a large DAG: past the
    deadline it raises LimitReached and leaves the fast DAG as it was (still usable)."""
    import time

    p = grid(True)
    res = algorithm1(p, *_prep(p), F(1, 10), max_k=7)
    dag = res.dag
    assert isinstance(dag, fastiter.FastDAG)
    with pytest.raises(iteration.LimitReached, match="time limit"):
        dag.to_reference(deadline=time.monotonic() - 1)
    ref = dag.to_reference(deadline=time.monotonic() + 600)
    assert ref.root_values() == dag.root_values()
    assert len(ref.nodes) == len(dag.nodes) and ref.layers == [list(x) for x in dag.layers]
