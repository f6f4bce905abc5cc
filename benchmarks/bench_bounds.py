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
        return load_model(EXTERNAL / spec[1], None, target=spec[2])  # as the CLI reads it
    if kind == "teach":
        import tempfile

        from surecost.teach import lower_bound

        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / f"f{spec[1]}.prism"
            path.write_text(lower_bound(spec[1], path.name))
            return load_model(path, None)
    raise ValueError(kind)


def run_row(row, verify: bool, jobs: int = 1) -> dict:
    from surecost import api

    key, label, spec, prop, eps, limit, _ = row
    w0, c0 = time.perf_counter(), time.process_time()
    model = load(spec)
    w1 = time.perf_counter()
    res = api.solve(model, prop, epsilon=Fraction(eps), mode="mult", method="bounds",
                    time_limit=limit, jobs=jobs)
    wall, cpu = time.perf_counter() - w1, time.process_time() - c0
    workers = (getattr(getattr(res, "bounds", None), "stats", None) or {}).get("workers", [])
    if isinstance(workers, list):
        cpu += sum(w.get("cpu") or 0.0 for w in workers)  # the worker processes' CPU (--jobs)
    lo, hi = res.lower, res.upper
    gap = (float(hi) - float(lo)) / float(lo) if lo and hi != float("inf") else float("inf")
    out = {"key": key, "label": label, "states": res.problem.n_states,
           "observations": res.problem.n_obs, "lower": float(lo), "upper": float(hi),
           "gap": gap, "certified": res.certified, "reason": res.reason,
           "epsilon": eps, "limit": limit, "wall": wall, "cpu": cpu,
           "load": w1 - w0, "points": len(res.subsolution.points) if res.subsolution else 0,
           "lattice": len(getattr(res.subsolution, "lattice", None).points)
           if getattr(res.subsolution, "lattice", None) is not None else 0,
           "nodes": len(res.fsc.actions) if res.fsc else 0, "verified": None, "jobs": jobs}
    if verify and res.fsc is not None and out["points"] <= 400 and res.problem.n_states <= 200:
        sys.path.insert(0, str(REPO / "tests"))
        from test_bounds_core import check_fsc, check_subsolution

        ok_u = check_fsc(res.problem, res.fsc) == res.upper
        ok_l = check_subsolution(res.problem, res.win, res.subsolution) == res.lower
        out["verified"] = ok_u and ok_l
    return out


def _pts(r) -> str:
    """Sawtooth points, with the lattice's after a + (symbolic/lattice.py)."""
    return f"{r['points']} + {r['lattice']} lattice" if r.get("lattice") else str(r["points"])


def table(rows: list[dict]) -> str:
    head = ("| model | states | ε | limit s | certified lower | certified upper | gap | "
            "ε met | wall s | CPU s | points | FSC nodes | jobs |")
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        gap = "∞" if r["gap"] == float("inf") else f"{100 * r['gap']:.2f} %"
        lines.append(
            f"| {r['label']} | {r['states']} | {r['epsilon']} | {r['limit']} | "
            f"{r['lower']:.6g} | {r['upper']:.6g} | {gap} | "
            f"{'yes' if r['certified'] else 'no (' + r['reason'] + ')'} | {r['wall']:.1f} | "
            f"{r['cpu']:.1f} | {_pts(r)} | {r['nodes']} | {r.get('jobs', 1)} |")
    return "\n".join(lines)


def write_section(text: str) -> None:
    _write_block(BEGIN, END, f"{BEGIN}\n{text}\n{END}", RESULTS)


SECTION_HEAD = """## Certified bounds beyond the paper (`solve --method bounds`)

`benchmarks/bench_bounds.py` (machine: 2 cores shared with other jobs; wall-clock limit per
row, mode mult). Lower = exact sawtooth sub-solution value at b0, upper = exact value of a
finite-state controller on its product chain; both re-checked exactly before being reported.
Gap = (upper − lower)/lower. Wall time excludes parsing; CPU includes it. Jobs: the
processes of the search (`--jobs`; CPU then sums all of them)."""


NOTES = """Notes (2026-12-23; each row one run). Noisy Hallway was re-run in session 9 at ea778e4
(cheaper anchor rounds, 120 000 anchor pairs from a 100 s hard share), noisy Hallway2 in
session 10 at 7f5b497 (anchor rounds ~30 % cheaper, the same controller), each alone on the
machine (load average 0.6–1.3 at their start), with `--jobs 2` (one worker process searching
lower points, both cores busy); the RockSample rows in session 11 (below); the short rows at
28d075e with jobs 1, except F(3) (session 8, 2ad4ecc).
- Fig. 3, the cheese maze and F(3) have a finite reachable belief MDP: the paper's exact
  closure gives the values, which pass the sub-solution check, so lower = upper exactly
  (F(3): 3·2^30 − 2, now 0.4 s CPU: the float value iteration that seeds the exact policy
  iteration stops once its greedy policy is stable; it used to run 600 000 sweeps, 15 s).
- Grid 4×3 (unit): certified gap 0.28 % in 5.3 s CPU (ε = 2 %; the search stops once the
  gap is below ε/2, so it goes on past 2 %). The paper's Algorithm 1 stalls at [3.26, 9.22]
  after 40 s; Storm: lower 3.80, no upper bound.
- Lower bounds: the sawtooth over the points sits on max(corners, L_FIB), the fast informed
  bound (one exact α-vector per action, checked by the obligation `subsolution-fib`;
  soundness in `symbolic/evidence.py`). At the roots alone FIB lifts Hallway2 13.67 → 15.90
  and Hallway 11.31 → 12.87; it helps RockSample little (11.0 → 11.53 on [5,5]: from one
  known state the observation after a move is uninformative, so FIB ≈ the MDP there).
- Noisy Hallway / Hallway2 (the file's start, goal absorbing, cost 1 per step including the
  initial step). Upper bounds: the belief-anchor controller (`bottom.anchor_controller`,
  anchors from simulated plays from the roots, most-likely-state actions, nearest-anchor
  transitions, improvement rounds that go on while a round gains ≥ 1 %), then the search's
  nodes, certified on their product chain. Hallway meets 10 % at 158 s (8.26 %, [14.35,
  15.53]; session 8: 9.04 % at 132 s). Hallway2 is at 47.4 % ([19.82, 29.20], session 10; session 9 47.5 %, session 8:
  55 %, [19.96, 31.03]): its upper bound is the weak side (a simulated one-step-lookahead
  policy averages 27.5 ± 1.1, so optCost ≤ about 27.5). Session 9 found where its controller
  loses: along simulated plays the node it is in is worse than the best node of its class at
  the actual belief by 0.04 (steps 0–5), 0.69 (10–20), 1.66 (40–80), so it is belief
  tracking deep in the plays, not the actions (details next to `ANCHOR_OPTS`). The anchor
  rounds now make one backup product per successor class (60 000 pairs: 34.4 → 22.8 CPU s,
  the same controller), so the 120 000-pair stage (`ANCHOR_LONG` = 100 s of hard share) fits
  the time: 31.03 → 29.20 at 600 s. The upper check re-uses the chain rows of unchanged
  nodes (`bottom.PairCache`): ~1.7× faster, 13 s at 6 000 nodes.
- Can noisy Hallway2 reach 10 %? (session 11, measured, not built; details above `class
  _Lower` in `symbolic/bounds.py`.) An 1800 s run (jobs 1, loaded machine: 660 CPU s) ends
  at [19.27, 29.22] (51.7 %): the lower bound gains ~0.3–0.4 per doubling of time, the upper
  stays at the anchor controller's 29.3. On the 2 679 points of a 240 s search, point-backup
  sweeps lift the float root 18.00 → 18.15 (single-point sawtooth, 4 sweeps), → 19.00 with
  FIB on the residual (λ_j·v_j + min_a α_a·(b − λ_j·b_j)), → 18.94 with the LP hull (2
  sweeps, ~540 CPU s each). A relaxation does more: Hallway2's observation rows depend only
  on a clean observation of the next state (15 distinct rows, the same for every action), so
  a noisy agent is a garbled clean one and optCost_noisy ≥ optCost_clean; the clean model
  (`observations=most-likely`, file start) is certified [22.69, 25.90] (checked VERIFIED),
  so by that argument (not in a certificate) the noisy optimum is ≥ 22.69. Even that lower
  bound leaves 28 % against the upper 29.2: 10 % needs an upper bound ≤ ~25.5, and the best
  simulated policy averages 27.5 ± 1.1.
- RockSample (session 11, one row each at 426e34d, load average 0.4–2.9 at their start):
  **all four meet 10 %**, each stopping at the criterion: [4,4] [15.0, 15.0000016] in 4.7 s,
  [5,5] [18.443, 19.134] 3.74 % at 35 s, [5,7] [20.572, 21.538] 4.69 % at 32 s, [7,8]
  [28.713, 30.574] 6.48 % at 147 s (jobs 1, max RSS 4.9 GB). Session 10 (2e9f826, loaded
  machine): 18 s, 4.48 % at 85 s, 6.88 % at 186 s, 7.38 % at 319 s. Since session 11 the
  search makes no lower trials, and `--jobs` starts no lower-point workers, while the
  lattice's bound is above the sawtooth's at the roots: that time goes to the upper side
  ([5,7], 150 s limit, jobs 1, A/B twice: criterion met at 27 and 29 s against 55 and 47 s,
  upper 21.58 against 21.88). The lower bound is
  the product lattice's (`symbolic/lattice.py`, the certificate's `lattice` block, obligation
  `subsolution-lattice`): RockSample's beliefs are products of the rocks' marginals, and the
  lattice interpolates one rock at a time between the levels {0, 1/2, 1} ([5,7], [7,8]) or
  {0, 1/20, 1/2, 19/20, 1} ([4,4], [5,5]: the finer set when the whole lattice has ≤ 400 000
  points) over every lattice belief reachable from the start, valued by float value
  iteration and then made exact on integers. The lattice's cost, idle machine: [5,7] 109 350
  points in ~20 s, [7,8] 642 978 points in ~120–150 s and 4.7 GB (session 11: the exact
  check multiplies its Python integers 2^21 terms at a time; 6.6 GB before, the same
  values). When the finer levels would not fit the time, the coarse ones are tried
  ([5,5] at 50 s: 12 150 points, 17.24, where it used to skip the lattice: 15.36). Before (sessions 7–8, the
  sawtooth alone at 600 s): [5,5] 17.51, [5,7] 18.13, [7,8] 23.99; a sawtooth point helps
  only beliefs whose marginals all nearly match its own, and [5,7]'s grew about 0.2 per
  doubling of search (a 54-minute session-6 run reached 17.78). Certificates of CLI runs
  (`solve --cert`, then `check`, session 10), all VERIFIED: [5,5] [18.443, 19.134] 18.7 MB,
  solve 37 s, check 90 s, 0.5 GB; [5,7] (jobs 2) [20.572, 22.332] 19.6 MB, 63 s, 75 s,
  0.56 GB; [7,8] [28.713, 31.573] 115 MB, 195 s (6.7 GB), 564 s, 2.0 GB. The check was
  slower than the solve then: the checker recomputed every lattice point's belief updates
  one by one. Since session 11 it batches too (`checker/bounds.py` `_lat_batch`: all points
  of a base and one action at once, exactly, where the action's transitions factorise over
  the rocks; per point otherwise), CPU s of `check`, loaded machine, old against new:
  [5,7] 85.8 → 11.0 s (medians of 2, 558 → 261 MB), a five-level [5,5] (156 250 points)
  125.5 → 8.3 s, [7,8]'s 115 MB certificate 695 → 51 s (1.96 → 1.08 GB).
  Session 5's CLI run of [5,5] with `--cert` gave [17.3962, 19.1336]; its 131 MB certificate
  checked VERIFIED in 100 s with 8.1 GB of memory, before the checker kept its caches per
  point and support (4× less memory on the 12 and 25 MB certificates measured since).
- Several points per belief (issue 7, session 9, before the lattice; measured, not built). Since optCost is
  concave, any packing Σ_i λ_i·b_i ≤ b of points is sound (Lc(b) + Σ_i λ_i·δ_i). On the
  13 420 points of a 120 s [5,7] search (jobs 1, float lower 17.006), at the 2 676
  successors of 150 sampled points, the gain over the single-point sawtooth is 0.0074 on
  average (max 0.51; 24 % gain anything) for a greedy second point on the residual
  b − λ_1·b_1, 0.0078 with three, and 0.028 (max 0.60; 39 %) for the LP hull (HiGHS, 3.9
  ms an evaluation). Point backups on that fixed set lift the root 17.006 → 17.0220 in 4
  sweeps (single point), → 17.0240 (greedy, 3 points), → 17.0223 after one LP sweep
  (single: 17.0115 after one). A float search with the greedy term (120 s, two searches at
  once): 16.36 against 16.55, fewer points (its extra term took 26 % of the time).
  Why greedy adds little: the residual is 0 at the state of the first point's minimum
  ratio, which lies in most points' supports (median λ_2 = 0; median λ_1 = 0.52, 10 %
  below 0.008). The coverage of the points, not their interpolation, holds the bound.
- Which side of [5,7] was weak (session 9, before the lattice; 120 s, jobs 1): the certified controller (47
  nodes, 21.49) simulates at 21.38 ± 0.21 (2 000 plays); one-step lookahead on its own
  values at 21.34 ± 0.42, so no value is lost in its belief tracking (unlike Hallway2's).
  Lookahead on the certified lower bound (15 822 points, sawtooth + FIB) loops forever in
  a third of 100 plays and averages 21.6 on the others. Nothing found below ~21.4: the
  lower bound (17.08 at 120 s) is the side to move.
- The long rows' certificates are written and checked in the `check-rows` section (at 50 s;
  session 6, re-checked with the FIB block in session 7).
- CPU s includes parsing; wall s does not."""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--long", action="store_true", help="include the 10-minute rows")
    ap.add_argument("--only", default=None, help="comma-separated row keys")
    ap.add_argument("--write", action="store_true", help="update benchmarks/RESULTS.md")
    ap.add_argument("--merge", default=None, help="JSON lines file of earlier rows to include")
    ap.add_argument("--json", default=None, help="append each row as a JSON line here")
    ap.add_argument("--limit", type=float, default=None,
                    help="override the wall-clock limit (s) of the 10-minute rows (shown in the table)")
    ap.add_argument("--jobs", type=int, default=1,
                    help="processes per solve (solve --jobs; shown in the jobs column)")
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
        r = run_row(row, verify=True, jobs=args.jobs)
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
