"""Checking vs solving time on every certificate the test models produce.

    /tmp/venv/bin/python benchmarks/bench_check.py [--runs 3] [--cli-runs 3] [--no-write]
                                                   [--no-bounds]
    /tmp/venv/bin/python benchmarks/bench_check.py --bounds-rows [--long-limit 60]
                                                   [--only rs44,hallway] [--no-write]

Two tables: the paper's method (``solve`` default) and ``solve --method bounds`` (FSC and
sub-solution certificates; one solve run each, as several are time-limited). For each case: ``solve`` = load the model + ``surecost.solve`` (what ``solve --cert``
does before writing); ``check`` = ``checker.check.check_files`` on the written
certificate (reads it, validates the schema, rebuilds the model through grammar/, checks
every obligation); ``front`` = load_model + make_problem alone, the part both need.
Median of ``--runs`` runs, in-process (no interpreter start-up). *CLI*: the same two
steps end to end as the user runs them, ``surecost solve MODEL … --cert C`` and
``surecost check MODEL C`` as subprocesses (interpreter start-up, imports, reading the
files; median of ``--cli-runs`` runs, wall and CPU of the child). Writes the section ``check``
of benchmarks/RESULTS.md.

``--bounds-rows``: one table only, every row of ``bench_bounds.py`` (its ε and limit; the
long rows at ``--long-limit``): solve, write the certificate, check it — verdict, write
and check time, size (section ``check-rows``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

from results_md import write_section as _write_block

REPO = Path(__file__).resolve().parents[1]
EXT = REPO.parent / "shared" / "benchmarks" / "external"
sys.path.insert(0, str(REPO / "tests"))

UNIT = 'R{"unit"}min=? [F "goal"]'
CASES = [  # (label, path, constants, property, solve options)
    ("fig3", REPO / "models/fig3.prism", "", UNIT, {}),
    ("cheese_small", REPO / "models/cheese_small.prism", "", UNIT, {}),
    ("cheese_large", REPO / "models/cheese_large.prism", "", UNIT, {}),
    ("hidden_target", REPO / "models/hidden_target.prism", "", UNIT, {}),
    ("lower_bound_1", REPO / "models/lower_bound_1.prism", "", UNIT, {}),
    ("lower_bound_2", REPO / "models/lower_bound_2.prism", "", UNIT, {}),
    ("lower_bound_2, Algorithm 1 only", REPO / "models/lower_bound_2.prism", "", UNIT,
     {"exact_closure": False}),
    ("robot_det", REPO / "models/robot_det.prism", "", UNIT, {}),
    ("robot_ran", REPO / "models/robot_ran.prism", "", UNIT, {}),
    ("robot_ran, Algorithm 1 only", REPO / "models/robot_ran.prism", "", UNIT,
     {"exact_closure": False}),
    ("grid4x3, k ≤ 6", REPO / "models/grid4x3.prism", "", UNIT, {"max_k": 6}),
    ("grid4x3 narrow, k ≤ 9", REPO / "models/grid4x3.prism", "",
     'R{"narrow"}min=? [F "goal"]', {"max_k": 9}),
    ("PRISM maze", EXT / "prism/prism-examples/pomdps/simple/maze.prism", "",
     "Rmin=? [F s=10]", {}),
    ("PRISM maze2", EXT / "prism/prism-tests/functionality/verify/pomdps/maze2.prism", "",
     "Rmin=? [F s=13]", {}),
    ("Storm maze2 sl=0", EXT / "storm/maze2.prism", "sl=0", 'Rmin=? [F "goal"]', {}),
    ("Storm maze2 sl=0.075", EXT / "storm/maze2.prism", "sl=0.075", 'Rmin=? [F "goal"]', {}),
    ("Storm simple slippery=0", EXT / "storm/simple.prism", "slippery=0", "Rmin=? [F s>4]", {}),
    ("Storm simple slippery=0.4", EXT / "storm/simple.prism", "slippery=0.4",
     "Rmin=? [F s>4]", {}),
    ("PRISM guess-multi N=2", EXT / "prism/prism-examples/pomdps/simple/guess-multi.prism",
     "N=2", 'R{"guesses"}min=? [F "correct"]', {}),
    ("PRISM guess-multi N=4", EXT / "prism/prism-examples/pomdps/simple/guess-multi.prism",
     "N=4", 'R{"guesses"}min=? [F "correct"]', {}),
    ("stormpy maze_2", EXT / "stormpy/maze_2.prism", "", 'Rmin=? [F "goal"]', {}),
    ("stormpy 3x3grid", EXT / "stormpy/3x3grid.prism", "", 'Rmin=? [F "goal"]', {}),
    ("pomdp-solve cheese.95", EXT / "pomdp-solve/cheese.95.POMDP", "target=10",
     'Rmin=? [F "goal"]', {}),
    ("pomdp-solve tiger.95", EXT / "pomdp-solve/tiger.95.POMDP", "target=0",
     'Rmin=? [F "goal"]', {}),
]


HALLWAY = EXT / "sarsop/Hallway.pomdp"
RS44 = REPO / "benchmarks/models/rocksample_4_4.prism"
B = {"method": "bounds"}
BOUNDS_CASES = [  # (label, path, constants, property, solve options): --method bounds
    ("fig3", REPO / "models/fig3.prism", "", UNIT, B),
    ("cheese_small", REPO / "models/cheese_small.prism", "", UNIT, B),
    ("robot_ran", REPO / "models/robot_ran.prism", "", UNIT, B),
    ("lower_bound_2", REPO / "models/lower_bound_2.prism", "", UNIT, B),
    ("Storm maze2 sl=0.075", EXT / "storm/maze2.prism", "sl=0.075", 'Rmin=? [F "goal"]', B),
    ("grid4x3", REPO / "models/grid4x3.prism", "", UNIT, B),
    ("grid4x3, ε = 0.02", REPO / "models/grid4x3.prism", "", UNIT, dict(B, epsilon=0.02)),
    ("Hallway (most likely obs.)", HALLWAY, "target=56..59,start=0..55,observations=most-likely",
     'Rmin=? [F "goal"]', B),
    ("Hallway (noisy), 60 s", HALLWAY, "target=56..59,start=0..55", 'Rmin=? [F "goal"]',
     dict(B, time_limit=60)),
    ("RockSample[4,4], 60 s", RS44, "", 'R{"cost"}min=? [F "goal"]', dict(B, time_limit=60)),
]


def _median(f, runs):
    times, out = [], None
    for _ in range(runs):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def _cli() -> list[str]:
    """The ``surecost`` console script of this interpreter (else ``python -m surecost``)."""
    exe = Path(sys.executable).with_name("surecost")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "surecost"]


_FLAGS = {"max_k": "--max-k", "method": "--method", "epsilon": "--epsilon",
          "time_limit": "--time-limit"}


def cli_args(path, consts, prop, opts) -> list[str] | None:
    """Return the ``solve`` arguments of a case, or None if an option has no CLI flag."""
    if any(k not in _FLAGS for k in opts):
        return None  # e.g. exact_closure=False (Algorithm 1 only) is an API option
    out = [str(path), "--prop", prop, "-q"] + (["-c", consts] if consts else [])
    opts = {"method": "paper", **opts}  # api.solve's default (the CLI's is bounds)
    for k, v in opts.items():
        out += [_FLAGS[k], str(v)]
    return out


def _run_cli(args: list[str], ok=(0, 1, 3)) -> tuple[float, float]:
    """Return (wall, CPU) seconds of one ``surecost`` subprocess."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    out = subprocess.run(_cli() + args, capture_output=True, text=True,
                         env=dict(os.environ, PYTHONHASHSEED="0"))
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.returncode not in ok:
        raise RuntimeError(f"surecost {' '.join(args)}: exit {out.returncode}: {out.stderr}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def cli_times(path, consts, prop, opts, runs, solve_runs, tmp: Path) -> dict:
    """Median (wall, CPU) of ``surecost solve … --cert`` and ``surecost check``."""
    args = cli_args(path, consts, prop, opts)
    if args is None:
        return {}
    cert = tmp / "cli.json"
    solves = [_run_cli(["solve"] + args + ["--cert", str(cert)]) for _ in range(solve_runs)]
    check = ["check", str(path), str(cert)] + (["-c", consts] if consts else [])
    _run_cli(check, ok=(0,))  # the certificate verifies (exit 0), else this raises
    checks = [_run_cli(check, ok=(0,)) for _ in range(runs)]
    return dict(cli_solve=statistics.median(w for w, _ in solves),
                cli_solve_cpu=statistics.median(c for _, c in solves),
                cli_check=statistics.median(w for w, _ in checks),
                cli_check_cpu=statistics.median(c for _, c in checks))


def bench(runs: int, cases=CASES, solve_runs=None, cli_runs: int = 3):
    from surecost import api
    from surecost.checker.check import check_files
    from surecost.grammar import load_model, make_problem
    from surecost.grammar.properties import parse_property
    from surecost.symbolic.certificate import write_certificate

    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="bench-check-"))
    _load()
    _run_cli(["check", "--help"])  # warm the OS file cache for the CLI
    if solve_runs is not None:  # one warm-up for all (imports, grammar, numpy)
        _, path, consts, prop, opts = cases[0]
        api.solve(load_model(path, consts), prop, **opts)
    for label, path, consts, prop, opts in cases:
        if not path.exists():
            rows.append((label, None))
            continue

        def solve():
            return api.solve(load_model(path, consts), prop, **opts)

        def front():
            return make_problem(load_model(path, consts), parse_property(prop))

        if solve_runs is None:
            solve()  # warm-up (lark grammar, imports)
        t_solve, res = _median(solve, solve_runs or runs)
        t_front, _ = _median(front, runs)
        cert = tmp / "c.json"
        write_certificate(cert, res.problem, path, consts, res)
        check_files(path, cert, consts)
        t_check, rep = _median(lambda: check_files(path, cert, consts), runs)
        c = json.loads(cert.read_text())
        cli = cli_times(path, consts, prop, opts, cli_runs, solve_runs or cli_runs, tmp)
        rows.append((label, dict(solve=t_solve, check=t_check, front=t_front, **cli,
                                 verdict=rep.verdict, kb=cert.stat().st_size / 1024,
                                 lower=res.lower, upper=res.upper, certified=res.certified,
                                 points=len(c.get("subsolution", {}).get("points", [])),
                                 nodes=len(c.get("fsc", {}).get("nodes", [])),
                                 pairs=sum(len(n["values"])
                                           for n in c.get("fsc", {}).get("nodes", [])))))
        print(label, rows[-1][1], file=sys.stderr)
        _load()
    return rows


def _fmt(x) -> str:
    from fractions import Fraction

    if x == float("inf"):
        return "∞"
    x = Fraction(x)
    s = str(x)
    return s if len(s) <= 14 else f"{float(x):.6g}"


def _ratio(a, b) -> str:
    return f"{a / b:.1f}×" if b > 0 else "—"


def _cli_cells(r) -> str:
    """`| CLI solve | CLI check | CLI ratio` cells: wall s (CPU s)."""
    if "cli_solve" not in r:
        return " n/a | n/a | — |"
    return (f" {r['cli_solve']:.3f} ({r['cli_solve_cpu']:.3f}) | {r['cli_check']:.3f} "
            f"({r['cli_check_cpu']:.3f}) | {_ratio(r['cli_solve'], r['cli_check'])} |")


def _counts(rows) -> tuple[int, int, int, int]:
    """(in-process ≥ 5×, rows, CLI ≥ 5×, CLI rows)."""
    done = [r for _, r in rows if r is not None]
    cli = [r for r in done if "cli_solve" in r]
    return (sum(r["solve"] >= 5 * r["check"] for r in done), len(done),
            sum(r["cli_solve"] >= 5 * r["cli_check"] for r in cli), len(cli))


LOAD: list[float] = []  # 1-minute load averages seen during the run


def _load() -> None:
    LOAD.append(os.getloadavg()[0])


def table(rows, runs, cli_runs=3) -> str:
    load = f" (1-minute load average {min(LOAD):.1f}–{max(LOAD):.1f} during the run)" \
        if LOAD else ""
    out = ["## Checking vs solving (`benchmarks/bench_check.py`)", "",
           f"Median of {runs} in-process / {cli_runs} CLI runs after a warm-up, wall time in "
           "seconds on a 2-core machine "
           f"shared with other jobs{load}. *solve*: load the model + `surecost.solve` in-process "
           "(default options unless stated). *check*: `surecost check` in-process on the "
           "written certificate (read, schema, rebuild through grammar/, all obligations). "
           "*front*: load_model + make_problem, which both must do. *core* ratio = "
           "(solve − front) / (check − front) (—: a time within the noise of front). "
           "*CLI*: the user's commands end to end as subprocesses, "
           "`surecost solve MODEL --prop P [-c …] --method M [--max-k K] --cert C -q` and "
           "`surecost check MODEL C`, wall (CPU of the child in parentheses), interpreter "
           "start-up and imports included; the LALR tables of the grammar come from lark's "
           "on-disk cache (`grammar/parser.py`). *n/a*: the case uses an API option with no "
           "CLI flag (`exact_closure=False`).", "",
           "| case | [lower, upper] | cert KiB | verdict | solve s | check s | front s "
           "| solve/check | core ratio | CLI solve s | CLI check s | CLI solve/check |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, r in rows:
        if r is None:
            out.append(f"| {label} | (model not found) |" + " |" * 10)
            continue
        core = _ratio(r["solve"] - r["front"], r["check"] - r["front"]) \
            if min(r["solve"], r["check"]) > r["front"] else "—"  # else: below the noise
        out.append(f"| {label} | [{_fmt(r['lower'])}, {_fmt(r['upper'])}]"
                   f"{'' if r['certified'] else ' (limit)'} | {r['kb']:.1f} | {r['verdict']} | "
                   f"{r['solve']:.4f} | {r['check']:.4f} | {r['front']:.4f} | "
                   f"{_ratio(r['solve'], r['check'])} | {core} |" + _cli_cells(r))
    fast, n, cfast, cn = _counts(rows)
    out += ["", f"Checking is at least 5× faster than solving on **{fast} of {n}** certificates "
            f"in-process and on **{cfast} of {cn}** end to end (CLI); the target of issue 5 is "
            f"all of them: {'met' if fast == n and cfast == cn else '**not met**'}.", "",
            NOTES]
    return "\n".join(out)


NOTES = """Why the target is not met (cProfile and per-phase timers): on the
small models solving takes milliseconds and the shared front end (lark parsing, building the
explicit model) is most of both in-process times, so solve/check stays near 1 whatever the
checker does; even the *core* ratio, front end removed, is below 5× on most of them, since
the solver's own work there is a few milliseconds too. End to end both commands pay the same
≈ 0.15–0.2 s of interpreter start-up and imports (lark, grammar/; `check` loads neither numpy
nor the solver, `solve` of the paper's method adds python-flint), so the CLI ratio of a small
model is ≈ 1–2×. A finite-horizon certificate (Algorithm 1's belief DAG: every (belief,
steps-left) node within k steps under Allow) makes the checker re-derive the belief update of
every node for every allowed action — the lower bound is a minimum over all of them — which
is the expansion work the solver does as well, plus reading a JSON file of up to 10 MB; those
rows stay at 0.3–2×. The checker wins where the solver searches (sub-solution and FSC
searches, many horizons, policy iteration): the bounds table and the *core* column."""


def bounds_table(rows) -> str:
    out = ["### `solve --method bounds` certificates", "",
           "One solve run per case (several stop at a time limit; CLI solve also one run), "
           "check = median of the runs as above"
           + (f"; load average {min(LOAD):.1f}–{max(LOAD):.1f} during the whole run"
              if LOAD else "")
           + ". *points*: sub-solution points written (those that lift "
           "the sawtooth); *nodes*/*pairs*: FSC nodes and (node, state) pairs of "
           "its reachable product chain.",
           "", "| case | [lower, upper] | gap | points | nodes | pairs | cert KiB | verdict "
           "| solve s | check s | front s | solve/check | core ratio | CLI solve s | "
           "CLI check s | CLI solve/check |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, r in rows:
        if r is None:
            out.append(f"| {label} | (model not found) |" + " |" * 14)
            continue
        core = _ratio(r["solve"] - r["front"], r["check"] - r["front"]) \
            if min(r["solve"], r["check"]) > r["front"] else "—"  # else: below the noise
        gap = "∞" if r["upper"] == float("inf") else \
            f"{float((r['upper'] - r['lower']) / r['lower']):.2%}" if r["lower"] else "—"
        out.append(f"| {label} | [{_fmt(r['lower'])}, {_fmt(r['upper'])}]"
                   f"{'' if r['certified'] else ' (limit)'} | {gap} | {r['points']} | "
                   f"{r['nodes']} | {r['pairs']} | {r['kb']:.1f} | {r['verdict']} | "
                   f"{r['solve']:.3f} | {r['check']:.3f} | {r['front']:.3f} | "
                   f"{_ratio(r['solve'], r['check'])} | {core} |" + _cli_cells(r))
    fast, n, cfast, cn = _counts(rows)
    out += ["", f"With `--method bounds`, checking is at least 5× faster than solving on "
            f"**{fast} of {n}** certificates in-process and on **{cfast} of {cn}** end to end. "
            "The sub-solution and FSC obligations are local (one backup per point and corner, "
            "one inequality per product pair) while the search that finds them runs trials, "
            "float backups and exact re-certification rounds; where the belief MDP is finite "
            "and small both are dominated by the front end and the exact closure, as in the "
            "first table. Hallway (noisy) had been left out as its CLI run overshot a 60 s "
            "limit by minutes; part of that was writing the certificate (128 s in one run; "
            "98 s wall, 47 s CPU on another run's result, where the writer now takes 1.3 s: "
            "it had rebuilt the whole pair graph for the ranks and removal rounds)."]
    return "\n".join(out)


def write_section(text: str) -> None:
    begin, end = "<!-- check:begin -->", "<!-- check:end -->"
    _write_block(begin, end, f"{begin}\n{text}\n{end}", REPO / "benchmarks" / "RESULTS.md")


# -- mode --bounds-rows: every row of bench_bounds.py, solve --cert then check ------------

ROWS_BEGIN, ROWS_END = "<!-- check-rows:begin -->", "<!-- check-rows:end -->"


def _row_model(spec, tmp: Path) -> tuple[Path, str | None]:
    """Return (model file, constants) of a bench_bounds row as the CLI would take them."""
    kind = spec[0]
    if kind == "prism":
        return REPO / spec[1], None
    if kind == "cassandra":
        return EXT / spec[1], f"target={spec[2]}"
    if kind == "teach":  # the generated PRISM file, kept for the checker
        from surecost.teach import lower_bound

        path = tmp / f"f{spec[1]}.prism"
        path.write_text(lower_bound(spec[1], path.name))
        return path, None
    raise ValueError(kind)


def bounds_rows(long_limit: float, keys=None, json_out=None) -> list[dict]:
    """Per bench_bounds row: ``api.solve(method="bounds")`` at the row's ε and limit (long
    rows: ``long_limit``), ``write_certificate`` and ``check_files`` on it, each timed
    (wall and CPU of this process; one run each)."""
    from fractions import Fraction

    from bench_bounds import ROWS as BROWS

    from surecost import api
    from surecost.checker.check import check_files
    from surecost.grammar import load_model
    from surecost.symbolic.certificate import write_certificate

    tmp = Path(tempfile.mkdtemp(prefix="bench-check-rows-"))
    out = []
    for key, label, spec, prop, eps, limit, long in BROWS:
        if keys is not None and key not in keys:
            continue
        if long:
            limit = long_limit
        path, consts = _row_model(spec, tmp)
        if not path.exists():
            continue
        _load()
        w0, c0 = time.perf_counter(), time.process_time()
        res = api.solve(load_model(path, consts), prop, epsilon=Fraction(eps), mode="mult",
                        method="bounds", time_limit=limit)
        w1, c1 = time.perf_counter(), time.process_time()
        cert = tmp / f"{key}.cert"
        r = dict(key=key, label=label, states=res.problem.n_states, limit=limit, epsilon=eps,
                 state_level=bool(getattr(res.win, "state_level", False)),
                 lower=str(res.lower), upper=str(res.upper), certified=bool(res.certified),
                 solve=w1 - w0, solve_cpu=c1 - c0)
        try:
            c = write_certificate(cert, res.problem, path, consts, res)
        except Exception as e:  # noqa: BLE001  (reported in the table, not hidden)
            r.update(error=f"{type(e).__name__}: {e}")
            out.append(r)
            print(json.dumps(r), flush=True)
            continue
        w2, c2 = time.perf_counter(), time.process_time()
        rep = check_files(path, cert, consts)
        w3, c3 = time.perf_counter(), time.process_time()
        r.update(write=w2 - w1, write_cpu=c2 - c1, check=w3 - w2, check_cpu=c3 - c2,
                 verdict=rep.verdict, kb=cert.stat().st_size / 1024,
                 check_mib=_check_memory(path, cert, consts),
                 blocks=sorted(k for k in c if k in ("state_win", "chain", "lower_dag",
                                                       "upper_dag", "subsolution", "fsc")))
        if rep.verdict != "VERIFIED":
            r["failed"] = [f"{n}: {why}" for n, st, why in rep.obligations if st == "FAILED"]
        out.append(r)
        print(json.dumps(r), flush=True)
        if json_out:
            with open(json_out, "a") as f:
                f.write(json.dumps(r) + "\n")
        cert.unlink()
    return out


def _check_memory(path: Path, cert: Path, consts) -> float | None:
    """Peak resident memory (MiB) of ``check_files`` alone, in a fresh interpreter (the
    in-process check shares its process with the solve): what ``surecost check`` needs."""
    # VmHWM, not ru_maxrss: Linux carries a parent's maxrss over fork and exec, so the
    # child's ru_maxrss would report this (solving) process's peak
    code = ("import sys\n"
            "from surecost.checker.check import check_files\n"
            "rep = check_files(sys.argv[1], sys.argv[2], sys.argv[3] or None)\n"
            "kb = [l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')]\n"
            "print(rep.verdict, kb[0] if kb else '')\n")
    out = subprocess.run([sys.executable, "-c", code, str(path), str(cert), consts or ""],
                         capture_output=True, text=True)
    try:
        return int(out.stdout.split()[-1]) / 1024
    except (IndexError, ValueError):
        return None


def rows_table(rows: list[dict], long_limit: float) -> str:
    load = f"; 1-minute load average {min(LOAD):.1f}–{max(LOAD):.1f}" if LOAD else ""
    head = ["## Certificates of every `bench_bounds.py` row (`bench_check.py --bounds-rows`)",
            "",
            "`api.solve(..., method=\"bounds\")` at the row's ε (mode mult) and time limit "
            f"(the long rows at {long_limit:g} s instead of 600 s), then `write_certificate` "
            "(what `solve --cert` adds) and `check_files` (`surecost check` in-process: "
            "read, schema, rebuild, every obligation) on it; one run each, wall s (CPU s in "
            f"parentheses){load}; *solve s* includes building the model from its file "
            "(RockSample[7,8]: about 7 s), the time limit does not. *Win*: `state` where Win "
            "came from the state-level rule "
            "(`state_win` block, docs/certificate.md), else the listed supports. *blocks*: "
            "the evidence written. *check MiB*: peak resident memory of the check alone, "
            "in its own interpreter (what `surecost check` needs).", "",
            "| model | states | limit s | Win | [lower, upper] | ε met | solve s | write s | "
            "check s | cert KiB | check MiB | blocks | verdict |", "|" + "---|" * 13]
    for r in rows:
        lo, hi = (float("inf") if x == "inf" else Fraction(x) for x in (r["lower"], r["upper"]))
        cells = (f"| {r['label']} | {r['states']} | {r['limit']:g} | "
                 f"{'state' if r['state_level'] else 'supports'} | "
                 f"[{_fmt(lo)}, {_fmt(hi)}] | {'yes' if r['certified'] else 'no'} | "
                 f"{r['solve']:.1f} ({r['solve_cpu']:.1f}) | ")
        if "error" in r:
            head.append(cells + f"— | — | — | — | — | not written: {r['error'][:80]} |")
            continue
        head.append(cells + f"{r['write']:.2f} ({r['write_cpu']:.2f}) | {r['check']:.2f} "
                    f"({r['check_cpu']:.2f}) | {r['kb']:.0f} | "
                    f"{'—' if r.get('check_mib') is None else format(r['check_mib'], '.0f')} | "
                    f"{', '.join(r['blocks'])} | "
                    f"{r['verdict']} |")
    ok = sum(r.get("verdict") == "VERIFIED" for r in rows)
    head += ["", f"**{ok} of {len(rows)}** rows get a certificate that checks VERIFIED."]
    return "\n".join(head)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3, help="in-process runs per case")
    ap.add_argument("--cli-runs", type=int, default=3, help="CLI subprocess runs per case")
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--no-bounds", action="store_true")
    ap.add_argument("--bounds-rows", action="store_true",
                    help="only: certificates of every bench_bounds.py row (own section)")
    ap.add_argument("--long-limit", type=float, default=60,
                    help="time limit (s) of bench_bounds' long rows in --bounds-rows (60)")
    ap.add_argument("--only", default=None, help="--bounds-rows: comma-separated row keys")
    ap.add_argument("--json", default=None, help="--bounds-rows: append rows as JSON lines")
    args = ap.parse_args()
    if args.bounds_rows:
        keys = set(args.only.split(",")) if args.only else None
        text = rows_table(bounds_rows(args.long_limit, keys, args.json), args.long_limit)
        print(text)
        if not args.no_write:
            _write_block(ROWS_BEGIN, ROWS_END, f"{ROWS_BEGIN}\n{text}\n{ROWS_END}",
                         REPO / "benchmarks" / "RESULTS.md")
        return
    rows = bench(args.runs, cli_runs=args.cli_runs)
    text = table(rows, args.runs, args.cli_runs)
    if not args.no_bounds:
        brows = bench(args.runs, BOUNDS_CASES, solve_runs=1, cli_runs=args.cli_runs)
        text += "\n\n" + bounds_table(brows)
        rows += [(f"bounds: {label}", r) for label, r in brows]
    print(text)
    if not args.no_write:
        write_section(text)
    print(json.dumps({label: r and {k: v for k, v in r.items() if isinstance(v, float)}
                      for label, r in rows}), file=sys.stderr)


if __name__ == "__main__":
    main()
