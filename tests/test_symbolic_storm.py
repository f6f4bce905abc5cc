""""Initial support almost-sure winning" on the external PRISM models agrees with Storm.

For every external PRISM model with a reachability or reach-avoid target (the targets of
its own property files), ``Pmax>=1 [...]`` from surecost's BDD engine is compared with
Storm's qualitative analysis (STORM-NOTES.md: the winning region of the iterative policy
search contains the initial state) — live when ``stormpy`` imports, otherwise with the
values recorded in ``tests/golden/storm_winning.json`` by

    python tests/test_symbolic_storm.py --record

A case whose model surecost rejects (ModelError) is recorded as such and must keep being
rejected; the test asserts how many cases it compared, so none is skipped silently.
PAYNT's ``rocks-4-20`` (215k states) is left to the benchmarks here (its build, about 3 s
since session 10, is checked against Storm's counts in test_grammar_external.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
EXTERNAL = HERE.parents[1] / "shared" / "benchmarks" / "external"
GOLDEN = HERE / "golden" / "storm_winning.json"

PX = "prism/prism-examples/pomdps"
PT = "prism/prism-tests/functionality/verify/pomdps"
PAYNT = "paynt/models"
# (model path under external/, constants, path formula of Pmax>=1 [...])
CASES: list[tuple[str, str, str]] = [
    *((f"{PX}/crypt/crypt{n}.prism", "", "F correct=1") for n in (3, 4, 5)),
    (f"{PX}/gridworld/3x3grid.prism", "", "F target"),
    (f"{PX}/gridworld/4x4grid.prism", "", "F target"),
    (f"{PX}/network/network2.prism", "K=2,T=3", "F sched=0 & t=T-1 & k=K-1"),
    (f"{PX}/network/network2_noidle.prism", "K=2,T=3", "F sched=0 & t=T-1 & k=K-1"),
    (f"{PX}/network/network2_priorities.prism", "K=2,T=3", "F sched=0 & t=T-1 & k=K-1"),
    (f"{PX}/simple/guess.prism", "", 'F "correct"'),
    *((f"{PX}/simple/guess-multi.prism", f"N={n}", 'F "correct"') for n in (1, 2, 3, 4)),
    (f"{PX}/simple/maze.prism", "", 'F "target"'),  # an observable, not a label: refused
    (f"{PX}/simple/maze.prism", "", "F s=10"),
    (f"{PX}/simple/maze2.prism", "", "F s=13"),
    (f"{PT}/3x3grid.prism", "", "F o=2"),
    (f"{PT}/mdp_simple.prism", "", "F t=1"),
    (f"{PT}/mdp_simple.prism", "", "s<=2 U t=1"),
    (f"{PT}/nonobs-target.prism", "", "F o=2"),
    (f"{PT}/nonobs-target.prism", "", "F o>=2&s=2"),
    (f"{PT}/maze2.prism", "", "F s=13"),
    ("storm/maze2.prism", "sl=0", 'F "goal"'),
    ("storm/maze2.prism", "sl=0", '!"bad" U "goal"'),
    ("storm/maze2.prism", "sl=0.075", 'F "goal"'),
    ("storm/maze2.prism", "sl=0.075", '!"bad" U "goal"'),
    ("storm/refuel.prism", "N=4", '"notbad" U "goal"'),
    ("storm/refuel.prism", "N=4", 'F "goal"'),
    ("storm/simple.prism", "slippery=0", 'F "goal"'),
    ("storm/simple.prism", "slippery=0", "F s>4"),
    ("storm/simple.prism", "slippery=0.4", 'F "goal"'),
    ("storm/simple.prism", "slippery=0.4", "F s>4"),
    ("storm/simple2.prism", "", 'F "goal"'),
    ("stormpy/3x3grid.prism", "", 'F "goal"'),
    ("stormpy/maze-concise.prism", "", "F ((x = 2) & (y = 0))"),
    ("stormpy/maze_2.prism", "", 'F "goal"'),
    ("stormpy/maze_2.prism", "", '!"bad" U "goal"'),
    (f"{PAYNT}/pomdp/maze/cheese/sketch.templ", "", "F goal"),
    (f"{PAYNT}/pomdp/maze/slip/sketch.templ", "", "F goal"),
    (f"{PAYNT}/pomdp/maze/tiny/sketch.templ", "", "F goal"),
    (f"{PAYNT}/archive/cav23-saynt/maze-alex/sketch.templ", "", "F goal"),
    (f"{PAYNT}/archive/cav23-saynt/rocks-12/sketch.templ", "", 'F "goal"'),
    (f"{PAYNT}/pomdp/grid/avoid/sketch.templ", "", '!"bad" U "goal"'),
    (f"{PAYNT}/pomdp/grid/evade/sketch.templ", "", '"notbad" U "goal"'),
    (f"{PAYNT}/pomdp/grid/intercept/sketch.templ", "", 'F "goal"'),
    (f"{PAYNT}/pomdp/grid/obstacle/sketch.templ", "", 'F "goal"'),
    (f"{PAYNT}/pomdp/grid/simple/4x4/sketch.templ", "", "F goal"),
    (f"{PAYNT}/pomdp/grid/simple/utest/sketch.templ", "", "!trap U goal"),
]


def case_id(case) -> str:
    path, consts, formula = case
    return f"{path}[{consts}] {formula}"


def ours(case, engine: str = "bdd"):
    """Return True/False (initial support winning) or the ModelError message."""
    from surecost.grammar.errors import ModelError
    from surecost.grammar.explicit import make_problem
    from surecost.grammar.loader import load_model
    from surecost.grammar.properties import parse_property
    from surecost.symbolic.winning import analyze

    path, consts, formula = case
    try:
        model = load_model(EXTERNAL / path, consts or None)
        problem = make_problem(model, parse_property(f"Pmax>=1 [{formula}]"))
    except ModelError as e:  # the message names the file: record it relative to external/
        return "rejected: " + str(e).replace(str(EXTERNAL) + "/", "")
    return analyze(problem, engine=engine).almost_sure


STORM_TIMEOUT = 60.0


def storm(case, timeout: float = STORM_TIMEOUT):
    """Return Storm's verdict (True/False) or why there is none, and Storm's seconds.

    Storm runs in a subprocess: its qualitative search has no time limit of its own.
    """
    path, consts, formula = case
    t = time.perf_counter()
    try:
        out = subprocess.run([sys.executable, __file__, "--storm", str(EXTERNAL / path),
                              consts, formula], capture_output=True, text=True,
                             timeout=timeout)
    except subprocess.TimeoutExpired:
        return f"storm timeout ({timeout:.0f}s)", time.perf_counter() - t
    lines = out.stdout.strip().splitlines()
    verdict = lines[-1] if lines else f"storm failed: {out.stderr.strip()[-200:]}"
    if verdict in ("True", "False"):
        verdict = verdict == "True"
    return verdict, time.perf_counter() - t


def _storm_main(path: str, consts: str, formula: str) -> None:
    """Storm's qualitative analysis (STORM-NOTES.md); prints True/False or the refusal."""
    import stormpy
    import stormpy.pomdp

    try:
        prog = stormpy.parse_prism_program(path)
        props = stormpy.parse_properties(f"Pmax=? [{formula}]", prog)
        if consts:
            prog, props = stormpy.instantiate_constants(prog, consts, props)
        opts = stormpy.BuilderOptions([p.get_raw_formula() for p in props])
        opts.set_build_choice_labels()
        model = stormpy.build_model(prog, options=opts)
        if not model.is_partially_observable:
            # an MDP is a fully observable POMDP: Pmax = 1 on the initial state
            res = stormpy.model_checking(model, props[0])
            print(abs(res.at(model.initial_states[0]) - 1) < 1e-9)
            return
        canon = stormpy.pomdp.make_canonic(model)
        prep = stormpy.pomdp.prepare_for_qualitative_search(canon, props[0])
        search = stormpy.pomdp.create_iterative_policy_search(prep, props[0])
        search.compute_winning_region(10)
        qi = stormpy.pomdp.WinningRegionQueryInterface(prep, search.last_winning_region)
        bv = stormpy.developer.storage.BitVector(prep.nr_states, [prep.initial_states[0]])
        print(bool(qi.is_in_winning_region(bv)))
    except Exception as e:  # noqa: BLE001 - Storm raises RuntimeErrors of all kinds
        print(f"storm refused: {type(e).__name__}: {str(e).splitlines()[0][:200]}")


def _golden() -> dict:
    return json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}


def test_all_cases_recorded():
    golden = _golden()
    missing = [case_id(c) for c in CASES if case_id(c) not in golden]
    assert not missing, missing
    compared = [c for c in CASES if isinstance(golden[case_id(c)]["storm"], bool)
                and isinstance(golden[case_id(c)]["surecost"], bool)]
    assert len(compared) == golden["_meta"]["compared"], (len(compared), golden["_meta"])


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_agrees_with_storm(case):
    rec = _golden()[case_id(case)]
    got = ours(case)
    assert got == rec["surecost"], (got, rec)  # our own answer is stable
    want = rec["storm"]
    if isinstance(want, bool) and isinstance(got, bool):
        assert got == want, (got, want)


LIVE = 4  # live Storm runs per test session: the fastest recorded cases


@pytest.mark.parametrize("rank", range(LIVE))
def test_agrees_with_storm_live(rank):
    """Re-run Storm now on the fastest recorded cases (the rest: recorded values)."""
    if not _stormpy():
        pytest.skip("stormpy not installed: compared with recorded values only")
    golden = _golden()
    fast = sorted((golden[case_id(c)]["storm_seconds"], case_id(c), c) for c in CASES
                  if isinstance(golden[case_id(c)]["storm"], bool))
    _, _, case = fast[rank]
    want, _ = storm(case)
    assert want == golden[case_id(case)]["storm"], (want, golden[case_id(case)])
    assert ours(case) == want, case


def test_guess_multi():
    """PRISM's guess-multi: Pmax = 0.6, 0.9, 1, 1 for N = 1..4 (so winning iff N >= 3)."""
    got = [ours((f"{PX}/simple/guess-multi.prism", f"N={n}", 'F "correct"')) for n in (1, 2, 3, 4)]
    assert got == [False, False, True, True], got


def test_bdd_and_explicit_agree_on_externals():
    for case in CASES[:12]:
        got, want = ours(case, "bdd"), ours(case, "explicit")
        assert got == want, (case, got, want)


def _stormpy() -> bool:
    try:
        import stormpy.pomdp  # noqa: F401
    except ImportError:
        return False
    return True


def record(reuse: str | None = None) -> None:
    """Recompute our verdicts and Storm's; Storm timeouts recorded before are kept."""
    prev = json.loads(Path(reuse).read_text()) if reuse else _golden()
    out = {}
    compared = agree = 0
    for case in CASES:
        old = prev.get(case_id(case), {}).get("storm")
        if isinstance(old, str) and old.startswith("storm timeout"):
            s, sec = old, prev[case_id(case)].get("storm_seconds", STORM_TIMEOUT)
        else:
            s, sec = storm(case)
        o = ours(case)
        out[case_id(case)] = {"surecost": o, "storm": s, "storm_seconds": round(sec, 3)}
        if isinstance(o, bool) and isinstance(s, bool):
            compared += 1
            agree += o == s
        print(f"{case_id(case)}: surecost={o} storm={s}", flush=True)
    import stormpy

    out["_meta"] = {"compared": compared, "agree": agree,
                    "stormpy": getattr(stormpy, "__version__", "?"),
                    "how": "python tests/test_symbolic_storm.py --record"}
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    print(f"compared {compared}, agree {agree}")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--storm"]:
        _storm_main(*sys.argv[2:5])
    elif "--record" in sys.argv:
        record(sys.argv[sys.argv.index("--reuse") + 1] if "--reuse" in sys.argv else None)
