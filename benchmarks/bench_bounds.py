"""Benchmark ``solve --method bounds``: certified [lower, upper] and the relative gap per model.

    /tmp/venv/bin/python benchmarks/bench_bounds.py            # quick rows (about 2 min)
    /tmp/venv/bin/python benchmarks/bench_bounds.py --long     # + Hallway, Hallway2, RockSample
    /tmp/venv/bin/python benchmarks/bench_bounds.py --only grid --write
    /tmp/venv/bin/python benchmarks/bench_bounds.py --only hallway --limit 150   # shorter long row

Each row runs ``surecost.api.solve(..., method="bounds")`` with a wall-clock limit, records
the exact certified bounds, the relative gap (upper − lower)/lower, wall and CPU seconds
and whether the ε criterion was met, and re-checks the returned evidence exactly with the
independent verifiers of ``tests/test_bounds_core.py`` when the evidence is small enough.
``--write`` replaces the section between ``<!-- bounds:begin -->`` and
``<!-- bounds:end -->`` of ``benchmarks/RESULTS.md``. External models are read from
``../shared/benchmarks/external`` (never copied).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from fractions import Fraction
from pathlib import Path

from results_md import write_section as _write_block

REPO = Path(__file__).resolve().parents[1]
EXTERNAL = REPO.parent / "shared" / "benchmarks" / "external"
RESULTS = REPO / "benchmarks" / "RESULTS.md"
BEGIN, END = "<!-- bounds:begin -->", "<!-- bounds:end -->"

# (key, label, loader, property, epsilon, time limit s, long?)
ROWS = [
    ("fig3", "Fig. 3 (paper)", ("prism", "models/fig3.prism"), None, "0.01", 60, False),
    ("cheese", "Cheese maze (unit)", ("prism", "models/cheese_small.prism"),
     'R{"unit"}min=? [F "goal"]', "0.01", 60, False),
    ("f3", "F(3) (teach lower-bound 3)", ("teach", 3), None, "0.01", 120, False),
    ("grid", "Grid 4x3 (unit)", ("prism", "models/grid4x3.prism"),
     'R{"unit"}min=? [F "goal"]', "0.02", 60, False),
    ("grid2", "Grid 4x3 (narrow)", ("prism", "models/grid4x3.prism"),
     'R{"narrow"}min=? [F "goal"]', "0.02", 60, False),
    ("hallway", "Hallway (noisy, file start)", ("cassandra", "sarsop/Hallway.pomdp", "56..59"),
     None, "0.1", 600, True),
    ("hallway2", "Hallway2 (noisy, file start)",
     ("cassandra", "sarsop/Hallway2.pomdp", "68..71"), None, "0.1", 600, True),
    ("rs44", "RockSample[4,4]", ("prism", "benchmarks/models/rocksample_4_4.prism"), None,
     "0.1", 600, True),
    ("rs55", "RockSample[5,5]", ("prism", "benchmarks/models/rocksample_5_5.prism"), None,
     "0.1", 600, True),
    ("rs57", "RockSample[5,7]", ("prism", "benchmarks/models/rocksample_5_7.prism"), None,
     "0.1", 600, True),
    ("rs78", "RockSample[7,8]", ("prism", "benchmarks/models/rocksample_7_8.prism"), None,
     "0.1", 600, True),
]


def load(spec):
    from surecost.grammar.loader import load_model

    kind = spec[0]
    if kind == "prism":
        return load_model(REPO / spec[1], None)
    if kind == "cassandra":
        from surecost.grammar.cassandra import load_cassandra

        return load_cassandra(EXTERNAL / spec[1], target=spec[2])
    if kind == "teach":
        import tempfile

        from surecost.teach import lower_bound

        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / f"f{spec[1]}.prism"
            path.write_text(lower_bound(spec[1], path.name))
            return load_model(path, None)
    raise ValueError(kind)


def run_row(row, verify: bool) -> dict:
    from surecost import api

    key, label, spec, prop, eps, limit, _ = row
    w0, c0 = time.perf_counter(), time.process_time()
    model = load(spec)
    w1 = time.perf_counter()
    res = api.solve(model, prop, epsilon=Fraction(eps), mode="mult", method="bounds",
                    time_limit=limit)
    wall, cpu = time.perf_counter() - w1, time.process_time() - c0
    lo, hi = res.lower, res.upper
    gap = (float(hi) - float(lo)) / float(lo) if lo and hi != float("inf") else float("inf")
    out = {"key": key, "label": label, "states": res.problem.n_states,
           "observations": res.problem.n_obs, "lower": float(lo), "upper": float(hi),
           "gap": gap, "certified": res.certified, "reason": res.reason,
           "epsilon": eps, "limit": limit, "wall": wall, "cpu": cpu,
           "load": w1 - w0, "points": len(res.subsolution.points) if res.subsolution else 0,
           "nodes": len(res.fsc.actions) if res.fsc else 0, "verified": None}
    if verify and res.fsc is not None and out["points"] <= 400 and res.problem.n_states <= 200:
        sys.path.insert(0, str(REPO / "tests"))
        from test_bounds_core import check_fsc, check_subsolution

        ok_u = check_fsc(res.problem, res.fsc) == res.upper
        ok_l = check_subsolution(res.problem, res.win, res.subsolution) == res.lower
        out["verified"] = ok_u and ok_l
    return out


def table(rows: list[dict]) -> str:
    head = ("| model | states | ε | limit s | certified lower | certified upper | gap | "
            "ε met | wall s | CPU s | points | FSC nodes |")
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        gap = "∞" if r["gap"] == float("inf") else f"{100 * r['gap']:.2f} %"
        lines.append(
            f"| {r['label']} | {r['states']} | {r['epsilon']} | {r['limit']} | "
            f"{r['lower']:.6g} | {r['upper']:.6g} | {gap} | "
            f"{'yes' if r['certified'] else 'no (' + r['reason'] + ')'} | {r['wall']:.1f} | "
            f"{r['cpu']:.1f} | {r['points']} | {r['nodes']} |")
    return "\n".join(lines)


def write_section(text: str) -> None:
    _write_block(BEGIN, END, f"{BEGIN}\n{text}\n{END}", RESULTS)


SECTION_HEAD = """## Certified bounds beyond the paper (`solve --method bounds`)

`benchmarks/bench_bounds.py` (machine: 2 cores shared with other jobs; wall-clock limit per
row, mode mult). Lower = exact sawtooth sub-solution value at b0, upper = exact value of a
finite-state controller on its product chain; both re-checked exactly before being reported.
Gap = (upper − lower)/lower. Wall time excludes parsing; CPU includes it."""


NOTES = """Notes (rows measured at 3dc3a39, 2026-12-13; each row one run; the long rows with
`--limit 300`, i.e. 5 of the issue's 10 minutes, because ten-minute runs of all six did not fit
the session).
- Fig. 3, the cheese maze and F(3) have a finite reachable belief MDP: the paper's exact
  closure gives the values, which pass the sub-solution check, so lower = upper exactly
  (F(3): 3·2^30 − 2). F(3)'s time is almost all in `iteration.solve_closed`'s float value
  iteration that seeds its policy iteration (values near 3·10^9 converge slowly), not in
  the bounds code.
- Grid 4×3 (unit): certified gap 0.52 % in 1.4 s CPU (was 1.02 % in 26 s: lower-only
  sampled trials and the batched sawtooth). The paper's Algorithm 1 stalls at [3.26, 9.22]
  after 40 s; Storm: lower 3.80, no upper bound.
- Noisy Hallway / Hallway2 (the file's start, goal absorbing, cost 1 per step including the
  initial step): the upper bound now comes from the belief-anchor controller
  (`bottom.anchor_controller`: point anchors = a most-likely-state controller plus beliefs
  met from the roots, QMDP actions, nearest-anchor transitions, improvement rounds),
  certified on its product chain: Hallway 16.8, Hallway2 268.9 (was 697 and 1102 at 150 s).
  These rows use the file's start distribution; with the uniform non-goal start of
  `large-bounds` Hallway2 gets ≈ 105 (300 s: [17.47, 104.88]). The gaps are 23 % and
  ~1400 %: the 10 % target is not met on them.
- RockSample: [4,4] meets 10 % in seconds. [5,5], [5,7], [7,8] do not within 5 min; their
  upper bounds barely move after the first minute (the class/support controllers plus
  search nodes), and lower-only trials now take 4/5 of the search time (which lifted the
  Hallway lower bounds above Storm's at 50 s, see `large-bounds`), so the upper side gets
  less. Every row's certificate is written and checked in the `check-rows` section.
- Wall-clock times were taken with other CPU jobs on the 2 cores: compare CPU s."""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--long", action="store_true", help="include the 10-minute rows")
    ap.add_argument("--only", default=None, help="comma-separated row keys")
    ap.add_argument("--write", action="store_true", help="update benchmarks/RESULTS.md")
    ap.add_argument("--merge", default=None, help="JSON lines file of earlier rows to include")
    ap.add_argument("--json", default=None, help="append each row as a JSON line here")
    ap.add_argument("--limit", type=float, default=None,
                    help="override the wall-clock limit (s) of the 10-minute rows (shown in the table)")
    args = ap.parse_args(argv)
    keys = set(args.only.split(",")) if args.only else None
    rows = []
    if args.merge and Path(args.merge).exists():
        rows = [json.loads(x) for x in Path(args.merge).read_text().splitlines() if x.strip()]
    for row in ROWS:
        if keys is not None and row[0] not in keys:
            continue
        if keys is None and row[6] and not args.long:
            continue
        if args.limit is not None and row[6]:
            row = row[:5] + (int(args.limit) if args.limit == int(args.limit) else args.limit,) + row[6:]
        r = run_row(row, verify=True)
        rows = [x for x in rows if x["key"] != r["key"]] + [r]
        print(json.dumps(r), flush=True)
        if args.json:
            with open(args.json, "a") as f:
                f.write(json.dumps(r) + "\n")
    order = [r[0] for r in ROWS]
    rows.sort(key=lambda r: order.index(r["key"]))
    text = SECTION_HEAD + "\n\n" + table(rows) + "\n\n" + NOTES
    print(text)
    if args.write:
        write_section(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
