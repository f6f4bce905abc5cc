"""``--method bounds`` takes the state-level Win (statewin.py) on mid-sized models whose
non-target states all win (noisy Hallway: no support exploration inside the time limit),
and keeps the listed supports elsewhere."""

from __future__ import annotations

import pytest

from surecost import api
from surecost.grammar.loader import load_model

from conftest import EXTERNAL, REPO

HALLWAY = EXTERNAL / "sarsop" / "Hallway.pomdp"


@pytest.mark.skipif(not HALLWAY.exists(), reason="shared external models not present")
def test_noisy_hallway_gets_the_state_level_win():
    from surecost.grammar.cassandra import load_cassandra

    p = api.problem_of(load_cassandra(HALLWAY, target="56..59", start="0..55"), None, None)
    assert 200 < p.n_states <= 2000
    w = api._bounds_state_win(p, "auto")
    assert w is not None and getattr(w, "state_level", False)
    assert set(range(p.n_states)) - set(p.target) <= w.w_states
    assert api._bounds_state_win(p, "explicit") is None  # the reference engine is kept


def test_small_models_keep_their_supports():
    m = load_model(REPO / "models" / "grid4x3.prism", None)
    p = api.problem_of(m, 'R{"unit"}min=? [F "goal"]', None)
    assert p.n_states <= 200 and api._bounds_state_win(p, "auto") is None
