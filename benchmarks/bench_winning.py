"""Benchmark the almost-sure analysis (Win, Allow): BDD engine, explicit sets, and Storm.

    python benchmarks/bench_winning.py [--runs 3] [--only NAME ...] [--time-limit S]
                                       [--no-storm] [--write]

Models: every ``models/*.prism`` (property ``Pmax>=1 [F "goal"]``) and the zmdp RockSample
files (imported from Cassandra format, target = the terminal state ``st``, the last
state; position known, rocks unknown: the file's start distribution). Times are medians
of ``--runs`` runs, loading excluded; "bdd" includes encoding. Storm: its qualitative
analysis (STORM-NOTES.md) on the PRISM file, for RockSample on the PRISM file that
``grammar.writer.write_prism`` produces, model building excluded.

``--write`` replaces the section between ``<!-- winning:begin -->`` and
``<!-- winning:end -->`` of ``benchmarks/RESULTS.md`` (creating the file if missing).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results_md import write_section as _write_block

REPO = Path(__file__).resolve().parents[1]
EXTERNAL = REPO.parent / "shared" / "benchmarks" / "external"
ROCKS = {"RockSample[4,4]": "RockSample_4_4.pomdp", "RockSample[5,5]": "RockSample_5_5.pomdp",
         "RockSample[5,7]": "RockSample_5_7.pomdp.gz", "RockSample[7,8]": "RockSample_7_8.pomdp.gz"}
BEGIN, END = "<!-- winning:begin -->", "<!-- winning:end -->"


def load(name: str):
    from surecost.grammar.explicit import make_problem
    from surecost.grammar.loader import load_model
    from surecost.grammar.properties import parse_property

    if name in ROCKS:
        path = EXTERNAL / "zmdp-generated" / ROCKS[name]
        from surecost.grammar.cassandra import parse_cassandra, read_text

        last = parse_cassandra(read_text(path), str(path)).n_states - 1
        model = load_model(path, None, target=str(last))
    else:
        path = REPO / "models" / f"{name}.prism"
        model = load_model(path, None)
    return path, model, make_problem(model, parse_property('Pmax>=1 [F "goal"]'))


def run_bdd(problem, time_limit):
    from surecost.symbolic.winning import solve_symbolic

    t = time.perf_counter()
    sw = solve_symbolic(problem, time_limit=time_limit)
    dt = time.perf_counter() - t
    g = sw.graph
    return dt, {"supports": len(g.nodes), "explored": g.explored, "win": len(sw.win),
                "almost_sure": all(i in sw.win for i in g.initial) and g.complete,
                "complete": g.complete, "split": sw.seconds}


def run_explicit(problem, limit=None):
    from surecost.symbolic.explicit_win import solve_win

    t = time.perf_counter()
    r = solve_win(problem, limit)
    dt = time.perf_counter() - t
    return dt, {"supports": len(r.supports), "win": len(r.win), "almost_sure": r.almost_sure,
                "complete": r.complete}


STORM_SCRIPT = r"""
import sys, time, stormpy, stormpy.pomdp
prog = stormpy.parse_prism_program(sys.argv[1])
prop = stormpy.parse_properties('Pmax=? [F "goal"]', prog)[0]
opts = stormpy.BuilderOptions([prop.get_raw_formula()]); opts.set_build_choice_labels()
m = stormpy.build_model(prog, options=opts)
t = time.perf_counter()
canon = stormpy.pomdp.make_canonic(m)
prep = stormpy.pomdp.prepare_for_qualitative_search(canon, prop)
s = stormpy.pomdp.create_iterative_policy_search(prep, prop)
s.compute_winning_region(10)
qi = stormpy.pomdp.WinningRegionQueryInterface(prep, s.last_winning_region)
ok = qi.is_in_winning_region(stormpy.developer.storage.BitVector(prep.nr_states, [prep.initial_states[0]]))
print(time.perf_counter() - t, bool(ok), m.nr_states)
"""


def run_storm(prism_path: Path, timeout: float):
    """Storm's qualitative analysis in a subprocess: (seconds, verdict) or (None, reason)."""
    try:
        out = subprocess.run([sys.executable, "-c", STORM_SCRIPT, str(prism_path)],
                             capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, f"timeout {timeout:.0f}s"
    if out.returncode != 0:
        return None, (out.stderr.strip().splitlines() or ["failed"])[-1][:80]
    sec, ok, _ = out.stdout.split()
    return float(sec), ok == "True"


def prism_file(name: str, model, tmp: Path) -> Path | None:
    if name not in ROCKS:
        return REPO / "models" / f"{name}.prism"
    try:
        from surecost.grammar.writer import write_prism
    except ImportError:
        return None
    path = tmp / f"{name.replace('[', '_').replace(',', '_').rstrip(']')}.prism"
    text = write_prism(model)
    path.write_text(text if isinstance(text, str) else "")
    return path


def fmt(x):
    return "—" if x is None else (f"{x:.3f}" if x < 100 else f"{x:.1f}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--only", nargs="*")
    ap.add_argument("--time-limit", type=float, default=600.0)
    ap.add_argument("--no-storm", action="store_true")
    ap.add_argument("--storm-timeout", type=float, default=600.0)
    ap.add_argument("--rows", metavar="FILE.json",
                    help="merge this run's rows into FILE (by model) and tabulate all of them")
    ap.add_argument("--no-explicit", action="store_true")
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    names = sorted(p.stem for p in (REPO / "models").glob("*.prism")) + list(ROCKS)
    if args.only:
        names = [n for n in names if n in args.only]
    try:
        import stormpy  # noqa: F401

        storm_ok = not args.no_storm
    except ImportError:
        storm_ok = False
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="bench_winning_"))
    for name in names:
        t = time.perf_counter()
        path, model, problem = load(name)
        load_s = time.perf_counter() - t
        bdd = [run_bdd(problem, args.time_limit) for _ in range(args.runs)]
        info = bdd[-1][1]
        b_med = statistics.median(d for d, _ in bdd)
        e_med = e_info = None
        if not args.no_explicit and info["complete"]:
            ex = [run_explicit(problem) for _ in range(args.runs)]
            e_med, e_info = statistics.median(d for d, _ in ex), ex[-1][1]
            if e_info["win"] != info["win"] or e_info["supports"] != info["supports"]:
                print(f"!! {name}: engines disagree {info} {e_info}", file=sys.stderr)
        s_med = s_note = None
        if storm_ok:
            pf = prism_file(name, model, tmp)
            if pf is not None:
                st = []
                for _ in range(args.runs):  # a timeout or a run over 60 s is not repeated
                    st.append(run_storm(pf, args.storm_timeout))
                    if st[-1][0] is None or st[-1][0] > 60:
                        break
                if all(s is not None for s, _ in st):
                    s_med = statistics.median(s for s, _ in st)
                    s_note = st[-1][1]
                else:
                    s_note = st[-1][1]
        row = dict(name=name, states=problem.n_states, actions=len(problem.actions),
                   obs=problem.n_obs, load=load_s, bdd=b_med, explicit=e_med, storm=s_med,
                   storm_note=s_note, **info)
        rows.append(row)
        print(f"{name:18} |S|={row['states']:6} supports={info['supports']:7} "
              f"win={info['win']:7} as={info['almost_sure']!s:5} bdd={fmt(b_med)}s "
              f"explicit={fmt(e_med)}s storm={fmt(s_med)}s ({s_note}) "
              f"complete={info['complete']} split={ {k: round(v, 3) for k, v in info['split'].items()} }",
              flush=True)
    if args.rows:
        import json

        rp = Path(args.rows)
        old = json.loads(rp.read_text()) if rp.exists() else []
        mine = {r["name"] for r in rows}
        rows = [r for r in old if r["name"] not in mine] + rows
        order = {n: i for i, n in enumerate(sorted(p.stem for p in (REPO / "models").glob("*.prism"))
                                           + list(ROCKS))}
        rows.sort(key=lambda r: order.get(r["name"], 99))
        rp.write_text(json.dumps(rows, indent=1, default=str))
    table = render(rows, args)
    print(table)
    if args.write:
        write_section(table)


def render(rows, args) -> str:
    cpu = platform.processor() or platform.machine()
    lines = [
        BEGIN,
        "## Almost-sure analysis (Win, Allow) — `benchmarks/bench_winning.py`",
        "",
        f"Medians of {args.runs} runs (Storm: one run when it takes over 60 s), seconds, model loading excluded; {os.cpu_count()} cores "
        f"({cpu}), Python {platform.python_version()}. `bdd` = encode + explore + fixpoint "
        "(dd.cudd); `explicit` = `symbolic/explicit_win.py`; Storm = its qualitative "
        "analysis (iterative policy search, lookahead 10) after model building. Property "
        '`Pmax>=1 [F "goal"]`; RockSample: target = terminal state, start = the file\'s '
        "(position known, rocks unknown), observations compiled into states.",
        "",
        "| model | states | actions | obs (refined) | supports | winning | initial wins | "
        "bdd s | (encode / explore / fixpoint) | explicit s | Storm s | bdd/Storm |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        sp = r["split"]
        ratio = (f"{r['bdd'] / r['storm']:.2f}" if r["storm"] else "—")
        storm = fmt(r["storm"]) if r["storm"] is not None else f"— ({r['storm_note']})" \
            if r["storm_note"] else "—"
        sup = f"{r['supports']}" + ("" if r["complete"] else f" (explored {r['explored']}, "
                                    "time limit)")
        lines.append(
            f"| {r['name']} | {r['states']} | {r['actions']} | {r['obs']} | {sup} | {r['win']} | "
            f"{'yes' if r['almost_sure'] else 'no' if r['complete'] else 'unknown (limit)'} | "
            f"{fmt(r['bdd'])} | "
            f"{sp['encode']:.2f} / {sp['explore']:.2f} / {sp['fixpoint']:.2f} | "
            f"{fmt(r['explicit'])} | {storm} | {ratio} |")
    lines.append("")
    lines.append(END)
    return "\n".join(lines)


def write_section(section: str) -> None:
    _write_block(BEGIN, END, section, REPO / "benchmarks" / "RESULTS.md")


if __name__ == "__main__":
    main()
