"""Benchmark ``--method paper`` against ``--method bounds`` on every small model we have.

    /tmp/venv/bin/python benchmarks/bench_methods.py               # about 5 min
    /tmp/venv/bin/python benchmarks/bench_methods.py --limit 10 --write

Issue 7 makes ``bounds`` the default "once it dominates ``paper`` everywhere" (it is the
CLI default since session 8: paper tighter on no row, mixed on one where paper is not
certified). This runs
both on each model of ``models/`` (every reward structure without negative costs) and on
the external PRISM-language and DRN models that have a goal (``../shared``, never
copied), with the same wall-clock limit and ε = 0.1 (mult), and prints per row: both
intervals, whether each is certified, CPU seconds, and which one is tighter. *tighter*:
``bounds`` when its interval lies inside ``paper``'s and is strictly smaller, ``paper``
the other way round, ``=`` when they are equal, ``mixed`` otherwise. ``--write`` replaces
the ``methods`` section of ``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

from results_md import write_section

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
EXTERNAL = REPO.parent / "shared" / "benchmarks" / "external"
BEGIN, END = "<!-- methods:begin -->", "<!-- methods:end -->"

# external rows: (path under external/, constants, property)
EXTERNAL_ROWS = [
    ("storm/maze2.prism", "sl=0", 'Rmin=? [F "goal"]'),
    ("storm/maze2.prism", "sl=1/10", 'Rmin=? [F "goal"]'),
    ("stormpy/maze_2.prism", "", 'Rmin=? [F "goal"]'),
    ("stormpy/3x3grid.prism", "", 'Rmin=? [F "goal"]'),
    ("stormpy/maze-concise.prism", "", 'R{"steps"}min=? [F "goal"]'),
    ("prism/prism-examples/pomdps/gridworld/4x4grid.prism", "", 'Rmin=? [F "target"]'),
    ("prism/prism-examples/pomdps/simple/maze.prism", "", 'Rmin=? [F "target"]'),
    ("storm/maze2_sl0.drn", "", 'R{"rew"}min=? [F "goal"]'),
    ("paynt/models/pomdp/other/hallway-0/sketch.templ", "", 'R{"rew0"}min=? [F "target"]'),
    ("paynt/models/pomdp/maze/slip/sketch.templ", "", 'R{"steps"}min=? [F goal]'),
    ("paynt/models/pomdp/maze/tiny/sketch.templ", "", 'R{"steps"}min=? [F goal]'),
    ("paynt/models/pomdp/grid/obstacle/sketch.templ", "", 'R{"steps"}min=? [ F "goal" ]'),
    ("paynt/models/pomdp/grid/simple/utest/sketch.templ", "", 'R{"steps"}min=? [F "goal"]'),
]


def rows():
    from surecost.grammar.loader import load_model

    for f in sorted((REPO / "models").glob("*.prism")):
        m = load_model(f)
        if "goal" not in m.labels:
            continue
        for r in m.rewards:
            if any(v < 0 for v in r.state) or any(v < 0 for d in r.action for v in d.values()):
                continue
            yield f"models/{f.name}", "", f'R{{"{r.name}"}}min=? [F "goal"]', m
    for path, const, prop in EXTERNAL_ROWS:
        yield path, const, prop, load_model(EXTERNAL / path, const or None)


def run(model, prop, method, limit):
    from surecost.api import solve

    t0 = time.process_time()
    r = solve(model, prop, method=method, time_limit=limit)
    return {"lower": float(r.lower), "upper": float(r.upper), "certified": bool(r.certified),
            "exact": r.lower == r.upper, "reason": r.reason,
            "cpu": round(time.process_time() - t0, 3)}


def tighter(p, b) -> str:
    if (p["lower"], p["upper"]) == (b["lower"], b["upper"]):
        return "="
    if b["lower"] >= p["lower"] and b["upper"] <= p["upper"]:
        return "bounds"
    if p["lower"] >= b["lower"] and p["upper"] <= b["upper"]:
        return "paper"
    return "mixed"


def _iv(r) -> str:
    def f(x):
        return "∞" if x == math.inf else f"{x:.6g}"
    tag = "" if r["certified"] else " (not certified)"
    if r["exact"]:
        return f"{f(r['lower'])} exact{tag}"
    return f"[{f(r['lower'])}, {f(r['upper'])}]{tag}"


def table(out, limit) -> str:
    lines = [
        "## `--method paper` vs `--method bounds` (`benchmarks/bench_methods.py`)",
        "",
        f"Every model of `models/` (each reward structure without negative costs) and the "
        f"external PRISM/DRN models with a goal; ε = 0.1 (mult), {limit:g} s wall-clock limit "
        "per solve, one run each on 2 shared cores, CPU seconds of the solve (model building "
        "excluded). *tighter*: whose interval lies inside the other's (`=`: equal).",
        "",
        "| model | property | paper | CPU s | bounds | CPU s | tighter |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in out:
        name = r["model"] + (f" ({r['const']})" if r["const"] else "")
        lines.append(f"| {name} | `{r['prop']}` | {_iv(r['paper'])} | {r['paper']['cpu']:.2f} | "
                     f"{_iv(r['bounds'])} | {r['bounds']['cpu']:.2f} | {r['tighter']} |")
    n = len(out)
    count = {k: sum(r["tighter"] == k for r in out) for k in ("=", "bounds", "paper", "mixed")}
    unc = {m: sum(not r[m]["certified"] for r in out) for m in ("paper", "bounds")}
    lines += ["", f"{n} rows: equal {count['='] }, bounds tighter {count['bounds']}, paper "
              f"tighter {count['paper']}, mixed {count['mixed']}; not certified: paper "
              f"{unc['paper']}, bounds {unc['bounds']}."]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--limit", type=float, default=30.0, help="wall-clock limit per solve (s)")
    ap.add_argument("--write", action="store_true", help="update benchmarks/RESULTS.md")
    args = ap.parse_args(argv)
    out = []
    for path, const, prop, model in rows():
        r = {"model": path, "const": const, "prop": prop,
             "paper": run(model, prop, "paper", args.limit),
             "bounds": run(model, prop, "bounds", args.limit)}
        r["tighter"] = tighter(r["paper"], r["bounds"])
        out.append(r)
        print(json.dumps(r), flush=True)
    text = table(out, args.limit)
    print(text)
    if args.write:
        write_section(BEGIN, END, f"{BEGIN}\n{text}\n{END}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
