"""Time model building and write our section of RESULTS.md.

    python benchmarks/bench_build.py [--repeat 3] [--prism-repeat 3] [--storm] [--no-write]

* Cassandra files (``grammar.cassandra``): RockSample 4_4 … 7_8 (zmdp-generated, the
  larger two gzipped) and Hallway / Hallway2, imported with the default initial step and
  cost 1 (target: the terminal state ``st`` / the goal states). Times: reading and
  parsing the text (exact rows, normalisation), compiling observations into states, and
  ``write_prism`` of the result. Acceptance (issue 2): RockSample_7_8 builds in < 20 s.
* The largest external PRISM-language models (``grammar.semantics.build_file``), found by
  Storm's state counts in ``tests/golden/storm_counts.json``.
* ``--storm``: build the *written* PRISM files of Hallway, Hallway2 and RockSample_4_4
  with stormpy and show Storm's counts next to ours (STORM-NOTES: 839/4195/22), and time
  Storm building the largest external PRISM models too.

Medians of ``--repeat`` runs, wall time (CPU in parentheses). Writes the part of
``benchmarks/RESULTS.md`` between ``<!-- build:begin -->`` and ``<!-- build:end -->``
(creating the file or the markers if missing); other sections are left alone.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from results_md import write_section as _write_block

REPO = Path(__file__).resolve().parents[1]
EXTERNAL = REPO.parent / "shared" / "benchmarks" / "external"
RESULTS = REPO / "benchmarks" / "RESULTS.md"
BEGIN, END = "<!-- build:begin -->", "<!-- build:end -->"

CASSANDRA = [
    ("RockSample[4,4]", "zmdp-generated/RockSample_4_4.pomdp", "st"),
    ("RockSample[5,5]", "zmdp-generated/RockSample_5_5.pomdp", "st"),
    ("RockSample[5,7]", "zmdp-generated/RockSample_5_7.pomdp.gz", "3200"),
    ("RockSample[7,8]", "zmdp-generated/RockSample_7_8.pomdp.gz", "12544"),
    ("Hallway", "sarsop/Hallway.pomdp", "56..59"),
    ("Hallway2", "sarsop/Hallway2.pomdp", "68..71"),
]
N_PRISM = 2  # the largest external PRISM models, by Storm's state count
STORM = ["sarsop/Hallway.pomdp", "sarsop/Hallway2.pomdp", "zmdp-generated/RockSample_4_4.pomdp"]


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def med(xs):
    return statistics.median(xs)


def fmt(wall: list[float], cpu: list[float]) -> str:
    return f"{med(wall):.2f} ({med(cpu):.2f})"


def bench_cassandra(repeat: int):
    from surecost.grammar.cassandra import compile_pomdp, parse_cassandra, read_text
    from surecost.grammar.explicit import gc_paused
    from surecost.grammar.writer import write_prism

    rows = []
    for label, rel, target in CASSANDRA:
        path = EXTERNAL / rel
        parse_w, parse_c, comp_w, comp_c, tot_w, tot_c, wr_w, wr_c = ([] for _ in range(8))
        for _ in range(repeat):
            with gc_paused():  # as load_model runs them
                cf, w1, c1 = timed(lambda: parse_cassandra(read_text(path), str(path)))
                m, w2, c2 = timed(lambda: compile_pomdp(cf, target=target))
            parse_w.append(w1), parse_c.append(c1), comp_w.append(w2), comp_c.append(c2)
            tot_w.append(w1 + w2), tot_c.append(c1 + c2)
            cf = None  # free the parse before the next run
        text, w3, c3 = timed(lambda: write_prism(m))
        wr_w.append(w3), wr_c.append(c3)
        cf = parse_cassandra(read_text(path), str(path))
        rows.append({
            "label": label, "file": rel,
            "sAZ": f"{cf.n_states}, {len(cf.actions)}, {len(cf.observations)}",
            "built": f"{m.n_states}, {m.n_choices}, {m.n_observations}",
            "parse": fmt(parse_w, parse_c), "compile": fmt(comp_w, comp_c),
            "total": fmt(tot_w, tot_c), "total_wall": med(tot_w), "total_cpu": med(tot_c),
            "write": fmt(wr_w, wr_c), "mb": f"{len(text) / 1e6:.1f}",
        })
        print(f"{label}: {rows[-1]}", file=sys.stderr)
        m = text = cf = None
    return rows


def storm_build(path: Path, constants: str, repeat: int) -> str:
    """Storm's parse + build of the same file, with what ours builds too: all labels and
    reward models, state valuations and choice labels. Median wall (CPU) seconds."""
    import stormpy

    walls, cpus = [], []
    for _ in range(repeat):
        def build():
            prog = stormpy.parse_prism_program(str(path))
            if constants:
                prog, _ = stormpy.instantiate_constants(prog, constants, [])
            opts = stormpy.BuilderOptions([])
            opts.set_build_all_labels()
            opts.set_build_all_reward_models()
            opts.set_build_state_valuations()
            opts.set_build_choice_labels()
            return stormpy.build_model(prog, options=opts)
        _, w, c = timed(build)
        walls.append(w), cpus.append(c)
    return fmt(walls, cpus)


def bench_prism(repeat: int, storm: bool = False):
    from surecost.grammar.explicit import gc_paused
    from surecost.grammar.semantics import build_file

    golden = json.loads((REPO / "tests" / "golden" / "storm_counts.json").read_text())["models"]
    largest = sorted(golden.items(), key=lambda kv: -kv[1]["states"])[:N_PRISM]
    rows = []
    for rel, gold in largest:
        consts = {}
        for item in (gold.get("constants") or "").split(","):
            if "=" in item:
                k, v = item.split("=", 1)
                consts[k.strip()] = v.strip()
        walls, cpus = [], []
        m = None
        for _ in range(repeat):
            m = None  # free the previous run's model before this one
            # as load_model runs it: with the cyclic GC paused from the parse on (else the
            # parse of every run after the first paid a full collection over the previous
            # run's model, about 1 s for rocks-4-20)
            with gc_paused():
                m, w, c = timed(lambda: build_file(EXTERNAL / rel, consts))
            walls.append(w), cpus.append(c)
        same = (m.n_states, m.n_choices, m.n_observations) == (
            gold["states"], gold["choices"], gold["observations"])
        rows.append({
            "file": rel, "built": f"{m.n_states}, {m.n_choices}, {m.n_observations}",
            "storm": f"{gold['states']}, {gold['choices']}, {gold['observations']}"
                     + ("" if same else " (differs!)"),
            "time": fmt(walls, cpus), "runs": repeat,
            "storm_time": storm_build(EXTERNAL / rel, gold.get("constants") or "", repeat)
                          if storm else None,
        })
        print(f"{rel}: {rows[-1]}", file=sys.stderr)
        del m
    return rows


def bench_storm():
    import stormpy

    from surecost.grammar.cassandra import load_cassandra
    from surecost.grammar.writer import write_prism

    targets = {rel: t for _, rel, t in CASSANDRA}
    rows = []
    for rel in STORM:
        m = load_cassandra(EXTERNAL / rel, target=targets[rel])
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "m.prism"
            path.write_text(write_prism(m))
            t0 = time.perf_counter()
            prog = stormpy.parse_prism_program(str(path))
            props = stormpy.parse_properties('Rmin=? [F "goal"]', prog)
            built = stormpy.build_model(prog, props)
            secs = time.perf_counter() - t0
        rows.append({"file": rel, "ours": f"{m.n_states}, {m.n_choices}, {m.n_observations}",
                     "storm": f"{built.nr_states}, {built.nr_choices}, {built.nr_observations}",
                     "secs": f"{secs:.1f}"})
        print(f"storm {rel}: {rows[-1]}", file=sys.stderr)
    return rows


def section(cas, prism, storm, repeat) -> str:
    out = [BEGIN, "## Model building (`benchmarks/bench_build.py`)", ""]
    out.append(
        f"Median of {repeat} runs, wall time in seconds (CPU time in parentheses), on a "
        f"2-core machine shared with other jobs, Python {platform.python_version()}. "
        "Cassandra files: imported with the default initial step, cost 1, target = the "
        "terminal state (RockSample) or the goal states (Hallway 56..59, Hallway2 68..71); "
        "*parse* = read (gunzip) + exact reading of every row (normalisation included), "
        "*compile* = observations compiled into (state, last observation) product states "
        "(paper, Remark 1.2), *write* = `write_prism` of the result (one run)."
    )
    out.append("")
    out.append("| Model | file | Cassandra \\|S\\|, \\|A\\|, \\|Z\\| | built states, choices, "
               "observations | parse s | compile s | total s | write s | PRISM text MB |")
    out.append("|---|---|---|---|---|---|---|---|---|")
    for r in cas:
        out.append(f"| {r['label']} | `{r['file']}` | {r['sAZ']} | {r['built']} | {r['parse']} "
                   f"| {r['compile']} | **{r['total']}** | {r['write']} | {r['mb']} |")
    big = [r for r in cas if r["label"] == "RockSample[7,8]"]
    if big:
        ok = big[0]["total_wall"] < 20
        out.append("")
        out.append(f"Acceptance (issue 2): RockSample[7,8] builds from its `.POMDP` file in "
                   f"{big[0]['total_wall']:.1f} s wall ({big[0]['total_cpu']:.1f} s CPU) — "
                   f"{'met' if ok else 'NOT met'} (< 20 s).")
    if prism:
        out.append("")
        out.append("Explicit PRISM builder (`grammar.semantics.build_file`) on the largest "
                   "external PRISM-language models (by Storm's state count):")
        out.append("")
        with_storm = any(r.get("storm_time") for r in prism)
        out.append("| file | built states, choices, observations | Storm's | build s | runs |"
                   + (" Storm build s |" if with_storm else ""))
        out.append("|---|---|---|---|---|" + ("---|" if with_storm else ""))
        for r in prism:
            out.append(f"| `{r['file']}` | {r['built']} | {r['storm']} | **{r['time']}** "
                       f"| {r['runs']} |" + (f" {r['storm_time']} |" if with_storm else ""))
        if with_storm:
            out.append("")
            out.append("Storm build s: stormpy's parse + `build_model` of the same file and "
                       "constants with what ours builds too (all labels and reward models, "
                       "state valuations, choice labels), same number of runs.")
    if storm:
        out.append("")
        out.append("Written PRISM files built by Storm (stormpy, `build_model`): the same counts "
                   "as ours (STORM-NOTES: Hallway product 839/4195/22).")
        out.append("")
        out.append("| file | ours | Storm on the written file | Storm parse+build s |")
        out.append("|---|---|---|---|")
        for r in storm:
            out.append(f"| `{r['file']}` | {r['ours']} | {r['storm']} | {r['secs']} |")
    out.append(END)
    return "\n".join(out)


def write_section(text: str) -> None:
    _write_block(BEGIN, END, text, RESULTS)



def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--prism-repeat", type=int, default=None,
                    help="runs for the PRISM models (default: --repeat)")
    ap.add_argument("--no-prism", action="store_true", help="skip the PRISM models")
    ap.add_argument("--storm", action="store_true",
                    help="also build the written files and the PRISM models in Storm")
    ap.add_argument("--no-write", action="store_true", help="print only, leave RESULTS.md")
    args = ap.parse_args(argv)
    cas = bench_cassandra(args.repeat)
    prism = [] if args.no_prism else bench_prism(args.prism_repeat or args.repeat, args.storm)
    storm = bench_storm() if args.storm else []
    text = section(cas, prism, storm, args.repeat)
    print(text)
    if not args.no_write:
        write_section(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
