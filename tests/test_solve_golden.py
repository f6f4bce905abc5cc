"""Exact optimal costs of public models (PRISM, Storm) and the ``surecost solve`` CLI."""

from __future__ import annotations

import json
import math
from fractions import Fraction
from pathlib import Path

import pytest

from surecost import api, cli
from surecost.grammar.loader import load_model

REPO = Path(__file__).resolve().parents[1]
EXTERNAL = REPO.parent / "shared" / "benchmarks" / "external"
PRISM_SIMPLE = EXTERNAL / "prism" / "prism-examples" / "pomdps" / "simple"
PRISM_TESTS = EXTERNAL / "prism" / "prism-tests" / "functionality" / "verify" / "pomdps"

# (file, constants, property, exact optCost) — both bounds must equal it (ε = 0 runs
# until the reachable belief MDP is closed and solved exactly, or α_k = 0).
GOLDEN = [
    # PRISM's maze.prism.props: Rmin=? [F "target"] = 4.3; "target" is an observable
    # (s=10), written here as the state formula.
    (PRISM_SIMPLE / "maze.prism", "", "Rmin=? [F s=10]", Fraction(43, 10)),
    # PRISM's maze2.prism.props: [5.69230763076923, 5.692307692307692] = 74/13 (s=13).
    (PRISM_TESTS / "maze2.prism", "", "Rmin=? [F s=13]", Fraction(74, 13)),
    # Storm's maze2.prism, sl=0: 74/91 (rewards 1/7 per move).
    (EXTERNAL / "storm" / "maze2.prism", "sl=0", 'Rmin=? [F "goal"]', Fraction(74, 91)),
    # Storm's simple.prism, slippery=0: 19/50 (zero-cost steps).
    (EXTERNAL / "storm" / "simple.prism", "slippery=0", "Rmin=? [F s>4]", Fraction(19, 50)),
    # PRISM's guess-multi.prism.props: Infinity, Infinity, 1.5, 1.5 for N = 1..4.
    (PRISM_SIMPLE / "guess-multi.prism", "N=1", 'R{"guesses"}min=? [F "correct"]', math.inf),
    (PRISM_SIMPLE / "guess-multi.prism", "N=2", 'R{"guesses"}min=? [F "correct"]', math.inf),
    (PRISM_SIMPLE / "guess-multi.prism", "N=3", 'R{"guesses"}min=? [F "correct"]',
     Fraction(3, 2)),
    (PRISM_SIMPLE / "guess-multi.prism", "N=4", 'R{"guesses"}min=? [F "correct"]',
     Fraction(3, 2)),
]

# Certified intervals only (the belief MDP is infinite): the known value must lie inside.
BRACKETS = [
    (EXTERNAL / "storm" / "maze2.prism", "sl=0.075", 'Rmin=? [F "goal"]', Fraction(80, 91)),
    (EXTERNAL / "storm" / "simple.prism", "slippery=0.4", "Rmin=? [F s>4]", Fraction(19, 30)),
]


def test_collected():
    assert len(GOLDEN) == 8 and len(BRACKETS) == 2
    for path, *_ in GOLDEN + BRACKETS:
        assert path.exists(), path


@pytest.mark.parametrize("path,consts,prop,value", GOLDEN,
                         ids=[f"{p.name}[{c}]" for p, c, _, _ in GOLDEN])
def test_golden_exact(path, consts, prop, value):
    res = api.solve(load_model(path, consts), prop, epsilon=0, max_k=40, time_limit=60)
    assert res.certified, res.reason
    assert res.lower == res.upper == value, (res.lower, res.upper, value)
    # The default ε = 0.1 run brackets the value too.
    res = api.solve(load_model(path, consts), prop, time_limit=60)
    assert res.certified and res.lower <= value <= res.upper, (res.lower, res.upper)
    if value == math.inf:
        assert not res.almost_sure


@pytest.mark.parametrize("path,consts,prop,value", BRACKETS,
                         ids=[f"{p.name}[{c}]" for p, c, _, _ in BRACKETS])
def test_bracket(path, consts, prop, value):
    res = api.solve(load_model(path, consts), prop, time_limit=60)
    assert res.certified, res.reason
    assert res.lower <= value <= res.upper, (float(res.lower), float(value), float(res.upper))
    gap = res.upper - res.lower
    assert gap <= Fraction(1, 10) * res.lower, gap
    h = res.history
    assert all(a.T <= b.T for a, b in zip(h, h[1:]))
    assert all(s.T <= s.upper_exact <= s.upper_paper for s in h)


def _cli(capsys, *argv):
    code = cli.main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


MAZE = str(PRISM_SIMPLE / "maze.prism")


def test_cli_json(capsys):
    code, out, _ = _cli(capsys, "solve", MAZE, "--prop", "Rmin=? [F s=10]", "--json", "-q")
    assert code == 0
    j = json.loads(out)
    assert j["lower"] == j["upper"] == "43/10" and j["certified"] and j["almost_sure"]
    for key in ("lower_float", "upper_float", "epsilon", "mode", "iterations", "seconds",
                "states", "observations", "supports", "winning_supports", "upper_paper",
                "history"):
        assert key in j, key
    assert j["mode"] == "mult" and j["epsilon"] == 0.1


def test_cli_human_verbose_and_strategy(capsys, tmp_path):
    strat = tmp_path / "s.json"
    code, out, err = _cli(capsys, "solve", MAZE, "--prop", "Rmin=? [F s=10]", "-v",
                          "--method", "paper", "--strategy", str(strat))
    assert code == 0
    assert out.splitlines()[0].startswith("Rmin=? [F s=10] = 43/10"), out
    assert "T_k" in out and "alpha_k" in out
    assert "k=1" in err  # progress on stderr
    s = json.loads(strat.read_text())
    assert s["format"] == "surecost-strategy/1" and s["nodes"] and s["roots"]
    ids = {n["id"] for n in s["nodes"]}
    for n in s["nodes"]:
        for c in n["children"]:
            assert c["next"] in ids or c["next"] in ("target", "sigma_allow"), c


def test_cli_infinite_is_answered(capsys):
    path = str(PRISM_SIMPLE / "guess-multi.prism")
    code, out, _ = _cli(capsys, "solve", path, "-c", "N=2", "--prop",
                        'R{"guesses"}min=? [F "correct"]', "--json", "-q")
    assert code == 0
    j = json.loads(out)
    assert j["lower"] == j["upper"] == "inf" and not j["almost_sure"] and j["certified"]
    assert j["upper_float"] == "inf" and "Infinity" not in out  # strict JSON


def test_cli_limit_exits_3_with_bounds(capsys):
    path = str(EXTERNAL / "storm" / "maze2.prism")
    code, out, _ = _cli(capsys, "solve", path, "-c", "sl=0.075", "--max-k", "2", "--json",
                        "-q")
    assert code == 3
    j = json.loads(out)
    assert not j["certified"] and j["iterations"] == 2
    assert Fraction(j["lower"]) <= Fraction(80, 91) <= Fraction(j["upper"])


def test_cli_props_file(capsys, tmp_path):
    props = tmp_path / "p.props"
    props.write_text("// two queries\nRmin=? [F s=10]\n\nRmin=? [F s=5]\n")
    code, out, _ = _cli(capsys, "solve", MAZE, "--props", str(props), "--json", "-q")
    j = json.loads(out)
    assert [r["upper"] for r in j["results"]][0] == "43/10"
    assert len(j["results"]) == 2 and code in (0, 3)


def test_cli_method_bounds_agrees_with_paper(capsys):
    """`--method bounds` on PRISM's maze: an interval containing the exact 43/10."""
    code, out, _ = _cli(capsys, "solve", MAZE, "--prop", "Rmin=? [F s=10]", "--method", "bounds",
                        "--json", "-q")
    assert code == 0, out
    j = json.loads(out)
    assert Fraction(j["lower"]) <= Fraction(43, 10) <= Fraction(j["upper"]), j


def test_cli_time_limit_exits_3(capsys):
    grid = str(REPO / "models" / "grid4x3.prism")
    code, out, _ = _cli(capsys, "solve", grid, "--prop", 'R{"unit"}min=? [F "goal"]',
                        "--time-limit", "0.3", "--max-k", "14", "--json", "-q")
    assert code == 3
    j = json.loads(out)
    assert not j["certified"] and j["reason"] in ("time limit", "horizon limit"), j["reason"]
    assert Fraction(j["lower"]) <= Fraction(j["upper"])


def test_epsilon_is_read_as_an_exact_rational(capsys):
    """--epsilon takes p/q or decimal text exactly (1/3 has no float), and bad text is a
    usage error naming the accepted forms."""
    import json
    from fractions import Fraction
    from pathlib import Path

    from surecost.cli import build_parser, main

    cheese = str(Path(__file__).resolve().parents[1] / "models" / "cheese_small.prism")
    args = build_parser().parse_args(["solve", cheese, "--epsilon", "1/3"])
    assert args.epsilon == Fraction(1, 3)
    assert build_parser().parse_args(["solve", cheese]).epsilon == Fraction(1, 10)
    assert main(["solve", cheese, "--prop", 'R{"unit"}min=? [F "goal"]', "--epsilon", "1e-3",
                 "-q", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["epsilon"] == 0.001
    with pytest.raises(SystemExit) as e:
        main(["solve", cheese, "--epsilon", "abc"])
    assert e.value.code == 2 and "not a rational number" in capsys.readouterr().err


def test_cli_default_method_is_bounds_and_paper_limits_select_paper(capsys):
    """Without --method, solve runs --method bounds; Algorithm 1's own limits (--max-k,
    --max-beliefs) select the paper's method, and go with --method bounds only as an error."""
    code, out, err = _cli(capsys, "solve", MAZE, "--prop", "Rmin=? [F s=10]", "--json", "-q")
    assert code == 0 and json.loads(out)["method"] == "bounds"
    assert json.loads(out)["lower"] == json.loads(out)["upper"] == "43/10"
    code, out, err = _cli(capsys, "solve", MAZE, "--prop", "Rmin=? [F s=10]", "-v", "-q")
    assert code == 0 and "trials" in out.splitlines()[1] and "evidence:" in out, out
    for flag in ("--max-k", "--max-beliefs"):
        code, out, err = _cli(capsys, "solve", MAZE, "--prop", "Rmin=? [F s=10]", flag, "50",
                              "--json", "-q")
        assert code == 0 and json.loads(out)["method"] == "paper", flag
        code, out, err = _cli(capsys, "solve", MAZE, "--prop", "Rmin=? [F s=10]", flag, "50",
                              "--method", "bounds", "-q")
        assert code == 2 and f"{flag}: this limit is Algorithm 1's" in err, err
        assert "Traceback" not in err
