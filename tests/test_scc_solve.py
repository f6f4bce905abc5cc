"""``bottom.scc_solve`` (large chains, one strongly connected component at a time) against
one sparse LU of the whole chain, on random absorbing chains with cycles, self-loops,
singletons and components at several depths."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl
from hypothesis import given, settings
from hypothesis import strategies as st

from surecost.symbolic.bottom import scc_solve


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 60), st.integers(0, 2**32 - 1), st.floats(0.05, 0.6))
def test_scc_solve_equals_one_lu(n, seed, leave):
    rng = np.random.default_rng(seed)
    rows, cols, vals = [], [], []
    for i in range(n):
        k = int(rng.integers(1, 4))
        to = rng.integers(0, n, size=k)
        w = rng.random(k)
        w = (1 - leave) * w / w.sum()  # every pair exits with probability `leave`
        rows += [i] * k
        cols += to.tolist()
        vals += w.tolist()
    P = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
    c = rng.random(n) + 0.1
    want = np.atleast_1d(spl.spsolve((sp.identity(n, format="csc") - P).tocsc(), c))
    got = scc_solve(P, c)
    assert np.allclose(got, want, rtol=1e-9, atol=1e-12), np.abs(got - want).max()


def test_scc_solve_on_a_chain_of_components():
    """Two 2-cycles feeding a singleton with a self-loop, feeding the exit."""
    P = sp.csr_matrix(np.array([
        [0.0, 0.5, 0.5, 0.0, 0.0],
        [0.5, 0.0, 0.0, 0.0, 0.5],
        [0.0, 0.0, 0.0, 0.9, 0.0],
        [0.0, 0.0, 0.9, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.5],
    ]))
    c = np.ones(5)
    x = scc_solve(P, c)
    assert np.allclose(x, c + P @ x) and np.isclose(x[4], 2.0)
