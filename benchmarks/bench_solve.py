"""Run the paper's Table 1 rows we have models for and write our section of RESULTS.md.

    python benchmarks/bench_solve.py [--repeat 3] [--grid-k 10] [--only NAME]
                                     [--engine fast|reference] [--no-write]

For every row (model in ``models/``, reward structure = the paper's cost setting):

* ``surecost`` — ``--method paper``, the API's default (Algorithm 1 plus the exact
  solution of the belief MDP once it turns out finite): exact [lower, upper], the
  horizon k reached, median time of
  ``--repeat`` runs (wall and CPU; model parsing excluded, one warm-up run first);
* ``paper rule`` — Algorithm 1 alone (``exact_closure=False``), stopped by the paper's
  multiplicative rule with ε = 0.1, or at the paper's iteration count when the rule does
  not fire by then (the grid: α_k·U_allow stays ≫ ε·T_k, DESIGN §1); its k, bounds and time;
* ``σ_allow`` — time of the almost-sure analysis (explicit sets) plus the σ_allow chain.

Paper numbers are Table 1 of the paper (exact method, ε = 0.1). ``--engine`` picks the
belief-DAG engine of Algorithm 1 (``symbolic/iteration.py``: ``fast``, the default, is
``symbolic/fastiter.py`` once a layer is large; ``reference`` the pure-Python one; both give
identical results). ``--only`` and ``--no-write`` print the table instead of writing it.
Writes the part of ``benchmarks/RESULTS.md`` between ``<!-- solve:begin -->`` and
``<!-- solve:end -->`` (creating the file or the markers if missing).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from fractions import Fraction
from pathlib import Path

from results_md import write_section as _write_block

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "RESULTS.md"
BEGIN, END = "<!-- solve:begin -->", "<!-- solve:end -->"

# (label, model file, reward, paper costs, paper |S|,|A|,|Z|, paper σ_allow time,
#  paper iterations, paper time [s], paper value)
ROWS = [
    ("Cheese maze - small", "cheese_small", "unit", "{1}", "12, 4, 8", "0.27e-3", 7, 0.54, "4.6"),
    ("Cheese maze - small", "cheese_small", "baseline2", "{1,2}", "12, 4, 8", "0.27e-3", 8, 0.62,
     "7.2"),
    ("Cheese maze - large", "cheese_large", "unit", "{1}", "16, 4, 8", "0.57e-3", 9, 12.18, "6.4"),
    ("Cheese maze - large", "cheese_large", "baseline2", "{1,2}", "16, 4, 8", "0.57e-3", 12,
     16.55, "10.8"),
    ("Grid 4x3", "grid4x3", "unit", "{1}", "11, 4, 6", "0.47e-3", 6, 0.33, "3.18"),
    ("Grid 4x3", "grid4x3", "narrow", "{1,2}", "11, 4, 6", "0.47e-3", 10, 4.21, "5.37"),
    ("Robot - det.", "robot_det", "unit", "{1}", "15, 3, 11", "0.43e-3", 9, 5.67, "7.0"),
    ("Robot - det.", "robot_det", "turn2", "{1,2}", "15, 3, 11", "0.43e-3", 8, 5.01, "10.0"),
    ("Robot - ran.", "robot_ran", "unit", "{1}", "15, 3, 11", "0.52e-3", 10, 6.64, "7.25"),
    ("Robot - ran.", "robot_ran", "turn2", "{1,2}", "15, 3, 11", "0.52e-3", 10, 6.65, "10.35"),
]


def _fmt(x) -> str:
    if x == float("inf"):
        return "∞"
    x = Fraction(x)
    s = str(x.numerator) if x.denominator == 1 else f"{x.numerator}/{x.denominator}"
    return s if len(s) <= 12 else f"{float(x):.6g}"


def _timed(fn, repeat: int):
    fn()  # warm-up: imports, parser tables, flint
    walls, cpus, res = [], [], None
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        res = fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return res, statistics.median(walls), statistics.median(cpus)


def run(repeat: int, grid_k: int | None, only: str | None, engine: str = "fast"):
    from surecost import api
    from surecost.symbolic import iteration

    iteration.ENGINE = engine
    from surecost.grammar.explicit import make_problem
    from surecost.grammar.loader import load_model
    from surecost.grammar.properties import parse_property

    out = []
    for label, name, reward, costs, psize, pallow, pk, ptime, pval in ROWS:
        if only and only not in name:
            continue
        model = load_model(REPO / "models" / f"{name}.prism")
        prop = parse_property(f'R{{"{reward}"}}min=? [F "goal"]')
        problem = make_problem(model, prop)
        max_k = pk if name == "grid4x3" else 40
        if name == "grid4x3" and grid_k:
            max_k = grid_k
        best, wall, cpu = _timed(lambda: api.solve(problem, engine="explicit", max_k=max_k,
                                                   time_limit=120), repeat)

        def paper():
            return api.solve(problem, engine="explicit", exact_closure=False, max_k=max_k,
                             time_limit=120)

        pres, pwall, pcpu = _timed(paper, repeat)
        out.append({
            "label": label, "costs": costs, "reward": reward,
            "size": f"{problem.n_states}, {len(problem.actions)}, {problem.n_obs}",
            "psize": psize, "pallow": pallow, "pk": pk, "ptime": ptime, "pval": pval,
            "allow": best.seconds_win + best.seconds_chain,
            "k": best.k, "lower": best.lower, "upper": best.upper, "wall": wall, "cpu": cpu,
            "criterion": best.criterion, "cert": best.certified,
            "pk_ours": pres.k, "plower": pres.lower, "pupper": pres.upper,
            "pupper_paper": pres.upper_paper, "pcert": pres.certified, "pwall": pwall,
            "pcpu": pcpu, "u_allow": best.u_allow,
        })
        print(f"{label:20s} {costs:6s} k={best.k} [{_fmt(best.lower)}, {_fmt(best.upper)}] "
              f"{wall:.4f}s | paper rule k={pres.k} [{_fmt(pres.lower)}, {_fmt(pres.upper)}]"
              f"{'' if pres.certified else ' (rule not met)'} {pwall:.4f}s", file=sys.stderr)
    return out


def section(rows, repeat: int, engine: str = "fast") -> str:
    lines = [
        BEGIN,
        "## `surecost solve` on the paper's Table 1 rows (`benchmarks/bench_solve.py`)",
        "",
        f"Median of {repeat} runs after a warm-up, model parsing excluded; wall time (CPU "
        "time in parentheses) on a 2-core machine shared with other jobs, Python "
        f"{platform.python_version()}, belief-DAG engine `{engine}`. Bounds are exact "
        "rationals (shown as decimals when "
        "long). *surecost*: `--method paper`, the API's default (Algorithm 1, plus the "
        "exact solution of the "
        "belief MDP restricted to Allow once it turns out finite, which gives lower = upper). "
        "*paper rule*: Algorithm 1 alone, stopped by α_k·U_allow ≤ 0.1·T_k; on the grid the "
        "rule does not fire for a long time (α_k·U_allow ≈ 8 at k = 10), so it runs to the "
        "paper's iteration count and the interval shown is not ε-tight. σ_allow: almost-sure "
        "analysis + σ_allow chain (exact T_allow), seconds. Paper: Table 1, exact method, "
        "ε = 0.1 (iterations, time, value).",
        "",
        "| Example | Costs | \\|S\\|,\\|A\\|,\\|Z\\| (paper) | σ_allow s (paper) | surecost k | "
        "surecost [lower, upper] | surecost time s | paper-rule k | paper-rule [T_k, Val(σ*_k)] "
        "| paper-rule T_k+α_k·U_allow | paper-rule time s | paper k | paper time s | paper val | "
        "speed-up |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        speed = r["ptime"] / r["cpu"] if r["cpu"] > 0 else float("inf")
        note = "" if r["pcert"] else " (rule not met)"
        lines.append(
            f"| {r['label']} | {r['costs']} | {r['size']} ({r['psize']}) | "
            f"{r['allow']:.4f} ({r['pallow']}) | {r['k']}"
            f"{'' if r['cert'] else ' (stopped at the paper k, not ε-tight)'} | "
            f"[{_fmt(r['lower'])}, {_fmt(r['upper'])}] | {r['wall']:.4f} ({r['cpu']:.4f}) | "
            f"{r['pk_ours']}{note} | [{_fmt(r['plower'])}, {_fmt(r['pupper'])}] | "
            f"{_fmt(r['pupper_paper'])} | {r['pwall']:.4f} ({r['pcpu']:.4f}) | "
            f"{r['pk']} | {r['ptime']} | {r['pval']} | {speed:.1f}× |")
    lines += [
        "",
        "Speed-up = paper time / surecost CPU time (`--method paper`; CPU time because "
        "the machine is shared — wall time is in the same column). On the grid rows the "
        "time is for k = 1..6 and 1..10 (the paper's iteration counts), where the paper's "
        "rule has not fired for us: the exact belief DAG grows about 4× per step (466k "
        "beliefs at k = 10); from a frontier of 1000 beliefs on, Algorithm 1 expands and "
        "evaluates a whole layer at once in numpy (`symbolic/fastiter.py`, exact int64 "
        "with a-priori overflow bounds, Python integers where they fail). Our |S| counts "
        "the model's reachable states and |Z| the target-refined observations.",
        END,
    ]
    return "\n".join(lines)


def write(text: str) -> None:
    _write_block(BEGIN, END, text, RESULTS)



def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--grid-k", type=int, default=None,
                    help="horizon of the grid rows (default: the paper's k, 6 and 10)")
    ap.add_argument("--only", help="only rows whose model name contains this")
    ap.add_argument("--engine", choices=("fast", "reference"), default="fast",
                    help="belief-DAG engine of Algorithm 1 (identical results)")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    rows = run(args.repeat, args.grid_k, args.only, args.engine)
    text = section(rows, args.repeat, args.engine)
    if args.no_write or args.only or args.engine != "fast":
        print(text)
    else:
        write(text)
        print(f"wrote {RESULTS.relative_to(REPO)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
