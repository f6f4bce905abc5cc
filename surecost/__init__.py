"""surecost: certified bounds for optimal-cost almost-sure reachability in POMDPs.

Public API (small; the CLI uses it too)::

    import surecost
    model = surecost.load("models/fig3.prism", constants={"N": "4"})
    result = surecost.solve(model, 'Rmin=? [F "goal"]', epsilon=0.1, mode="mult")
    result.lower, result.upper          # exact Fractions (or math.inf)
"""

import os

# The solvers multiply many small dense matrices; OpenBLAS threads spin-wait on a busy
# machine and made these products 2-20x slower on 2 shared cores (measured: a 1500x32 by
# 32x64 product 0.27 ms single-threaded, 5.7 ms with 2 threads under load). Single-threaded
# unless the user chose otherwise; no effect when numpy was imported before surecost.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"

__all__ = ["__version__", "load", "solve", "winning"]


def load(path, constants=None, **options):
    """Parse and build a model file exactly; see :func:`surecost.grammar.load_model`."""
    from surecost.grammar.loader import load_model

    return load_model(path, constants, **options)


def __getattr__(name):
    if name in ("solve", "winning"):
        from surecost import api

        return getattr(api, name)
    raise AttributeError(name)
