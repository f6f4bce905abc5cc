"""Certificates round trip: solve/winning write them, the independent checker verifies them.

Also the helpers the other ``test_cert_*`` modules use (``certify``, ``recheck``).
"""

from __future__ import annotations

import json
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import pytest

from surecost import api
from surecost.checker.check import EXIT, NOT_VERIFIED, UNKNOWN, VERIFIED, check, check_files
from surecost.grammar import load_model, make_problem
from surecost.grammar.properties import parse_property
from surecost.symbolic.certificate import build_certificate, write_certificate
from surecost.symbolic.explicit_win import solve_win

REPO = Path(__file__).resolve().parents[1]
MODELS = REPO / "models"
UNIT = 'R{"unit"}min=? [F "goal"]'

# Every PRISM model of models/ with what its certificate must claim (lower == upper when
# the run is exact). grid4x3 needs minutes (its golden value is T_6 only); pfa_example has
# negative costs, which solve refuses (paper Theorem 1).
MODEL_CASES = {
    "fig3": "2", "cheese_small": "23/5", "cheese_large": "44/7", "hidden_target": "2",
    "lower_bound_1": "10", "lower_bound_2": "190", "robot_det": "7", "robot_ran": "29/4",
}
NOT_CERTIFIED_HERE = {"grid4x3": "minutes to solve", "pfa_example": "negative costs"}

# Written to tmp files: removal rounds 0, 1, 2; the target shares the initial observation,
# so target refinement splits the initial distribution into two beliefs.
ROUNDS = """pomdp
observable "o" = (s=0 | s=2 | s=3) ? 0 : s;
module m
  s : [0..4];
  [x] s=0 -> (s'=1);
  [y] s=0 -> (s'=3);
  [x] s=1 -> 1/2:(s'=3) + 1/2:(s'=4);
  [y] s=1 -> 1/2:(s'=3) + 1/2:(s'=4);
  [x] s=2 -> 1/2:(s'=0) + 1/2:(s'=1);
  [y] s=2 -> 1/2:(s'=0) + 1/2:(s'=1);
  [x] s>2 -> (s'=s);
  [y] s>2 -> (s'=s);
endmodule
init INIT endinit
label "goal" = s=3;
rewards "unit" s<3 : 1; endrewards
"""
# s=0 keeps looping with the same support {0,1} while s=1 reaches the goal: not almost sure.
STUCK = """pomdp
observable "done" = s=2;
module m
  s : [0..2];
  [a] s=0 -> (s'=0);
  [a] s=1 -> 1/2:(s'=1) + 1/2:(s'=2);
  [a] s=2 -> (s'=2);
endmodule
init s<2 endinit
label "goal" = s=2;
rewards "unit" s<2 : 1; endrewards
"""
TMP_MODELS = {
    "rounds_inf": (ROUNDS.replace("INIT", "s=0 | s=2"), "inf"),
    "rounds_half": (ROUNDS.replace("INIT", "s=0 | s=3"), "1/2"),
    "stuck": (STUCK, "inf"),
}


def tmp_model(name: str) -> Path:
    """Write the named test model once (a stable folder per test session)."""
    folder = Path(_tmpdir())
    path = folder / f"{name}.prism"
    if not path.exists():
        path.write_text(TMP_MODELS[name][0])
    return path


@lru_cache(maxsize=1)
def _tmpdir() -> str:
    import atexit
    import shutil
    import tempfile

    d = tempfile.mkdtemp(prefix="surecost-cert-")
    atexit.register(shutil.rmtree, d, True)
    return d


def model_path(name: str) -> Path:
    return MODELS / f"{name}.prism" if name in MODEL_CASES else tmp_model(name)


@lru_cache(maxsize=None)
def certify(name: str, prop: str = UNIT, closure: bool = True, kind: str = "bounds"):
    """Return (certificate as parsed JSON, problem) for a model by name (cached)."""
    path = model_path(name)
    model = load_model(path)
    if kind == "winning":
        problem = make_problem(model, parse_property(prop))
        result = solve_win(problem)
    else:
        result = api.solve(model, prop, exact_closure=closure)
        problem = result.problem
    cert = json.loads(json.dumps(build_certificate(problem, path, {}, result)))
    return cert, problem


def recheck(cert, name: str, problem=None, model_bytes: bytes | None = None):
    """Check ``cert`` in-process against the model ``name`` (reusing ``problem``)."""
    path = model_path(name)
    data = path.read_bytes() if model_bytes is None else model_bytes

    def build(consts):
        if problem is not None and not consts:
            return problem
        return make_problem(load_model(path, consts), parse_property(cert["property"]))

    return check(cert, data, build)


ALL = [(n, True) for n in MODEL_CASES] + [(n, False) for n in MODEL_CASES] + \
      [(n, True) for n in TMP_MODELS]


def test_cases_cover_models_folder():
    names = sorted(p.stem for p in MODELS.glob("*.prism"))
    assert sorted(set(MODEL_CASES) | set(NOT_CERTIFIED_HERE)) == names, names
    assert len(ALL) == 19, len(ALL)


@pytest.mark.parametrize("name,closure", ALL)
def test_solve_certificate_verifies(name, closure):
    cert, problem = certify(name, closure=closure)
    rep = recheck(cert, name, problem)
    assert rep.verdict == VERIFIED, rep.lines()
    want = MODEL_CASES.get(name) or TMP_MODELS[name][1]
    if closure or want == "inf":
        assert (cert["claim"]["lower"], cert["claim"]["upper"]) == (want, want), cert["claim"]
    names = [n for n, _, _ in rep.obligations]
    assert names[-2:] == ["bounds", "criterion"], names


def test_finite_horizon_dag_is_exercised():
    cert, _ = certify("robot_ran", closure=False)
    assert cert["lower_dag"]["horizon"] >= 1 and cert["upper_dag"]["horizon"] >= 1
    cert, _ = certify("fig3", closure=False)  # upper from σ_allow alone: horizon 0
    assert cert["upper_dag"]["horizon"] == 0, cert["upper_dag"]["horizon"]


def test_removal_rounds_and_two_roots():
    cert, _ = certify("rounds_inf")
    rounds = sorted(s["round"] for s in cert["supports"] if not s["win"])
    assert rounds == [0, 1, 2], rounds
    assert len(cert["initial"]) == 1 and not cert["claim"]["almost_sure"]
    cert, _ = certify("rounds_half")
    assert len(cert["lower_dag"]["roots"]) == 2, cert["lower_dag"]


@pytest.mark.parametrize("name", ["cheese_small", "rounds_inf", "stuck"])
def test_winning_certificate_verifies(name):
    cert, problem = certify(name, 'Pmax>=1 [F "goal"]', kind="winning")
    assert cert["kind"] == "winning" and "lower_dag" not in cert
    rep = recheck(cert, name, problem)
    assert rep.verdict == VERIFIED, rep.lines()


def test_support_level_win_is_rejected():
    """The support-level progress test (old DESIGN §4) claims {s0, s1} winning in STUCK;
    the pair ranks of the checker refuse it (s0 never reaches the goal)."""
    path = tmp_model("stuck")
    problem = make_problem(load_model(path), parse_property('Pmax>=1 [F "goal"]'))
    res = solve_win(problem)
    (u0,) = res.initial
    assert u0 not in res.win
    res.win.add(u0)
    res.allow[u0] = tuple(problem.enabled(min(u0)))
    cert = json.loads(json.dumps(build_certificate(problem, path, {}, res)))
    assert cert["claim"]["almost_sure"]
    rep = recheck(cert, "stuck", problem)
    assert rep.verdict == NOT_VERIFIED, rep.lines()
    assert ("winning", "FAILED") == rep.obligations[7][:2], rep.obligations[7]


def test_cli_solve_cert_check(tmp_path):
    cert = tmp_path / "fig3.cert.json"
    model = MODELS / "fig3.prism"
    run = [sys.executable, "-m", "surecost"]
    out = subprocess.run(run + ["solve", str(model), "-q", "--cert", str(cert)],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert not [p for p in tmp_path.iterdir() if p.name != cert.name]  # atomic, no leftovers
    out = subprocess.run(run + ["check", str(model), str(cert)], capture_output=True, text=True)
    assert out.returncode == 0, (out.stdout, out.stderr)
    lines = out.stdout.splitlines()
    assert lines[-1] == "s VERIFIED" and lines[0] == "c model_hash: ok", lines
    out = subprocess.run(run + ["check", str(model), str(cert), "--json", "-c", "N=3"],
                         capture_output=True, text=True)
    rep = json.loads(out.stdout)
    assert (out.returncode, rep["verdict"], rep["exit"]) == (1, NOT_VERIFIED, 1), rep


def test_winning_cli_cert(tmp_path):
    cert = tmp_path / "w.json"
    model = MODELS / "cheese_small.prism"
    out = subprocess.run([sys.executable, "-m", "surecost", "winning", str(model), "--cert",
                          str(cert)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    rep = check_files(model, cert)
    assert rep.verdict == VERIFIED, rep.lines()


def test_malformed_is_unknown_with_schema_error(tmp_path):
    cert, problem = certify("fig3")
    bad = dict(cert)
    bad["claim"] = dict(cert["claim"], lower=2.0)
    rep = recheck(bad, "fig3", problem)
    assert (rep.verdict, rep.exit_code) == (UNKNOWN, 2), rep.lines()
    assert rep.error.startswith("schema:"), rep.error
    path = tmp_path / "c.json"
    path.write_text("{not json")
    rep = check_files(MODELS / "fig3.prism", path)
    assert (rep.verdict, rep.exit_code, rep.lines()[-1]) == (UNKNOWN, 2, "s UNKNOWN")


def test_verdict_drives_exit_code():
    assert EXIT == {VERIFIED: 0, NOT_VERIFIED: 1, UNKNOWN: 2}, EXIT


def test_write_replaces_atomically(tmp_path):
    path = tmp_path / "c.json"
    path.write_text("old")
    problem = make_problem(load_model(MODELS / "fig3.prism"), parse_property(UNIT))
    write_certificate(path, problem, MODELS / "fig3.prism", None, solve_win(problem))
    assert json.loads(path.read_text())["kind"] == "winning"
    assert [p.name for p in tmp_path.iterdir()] == ["c.json"]


@pytest.mark.parametrize("name", ["cheese_small", "rounds_half"])
def test_writer_takes_the_solver_ranks_only_when_they_pass_the_local_test(name):
    """``pair_ranks`` reuses ``win.pair_rank`` when every non-target pair has a decreasing
    allowed move, and otherwise falls back to BFS distances; both certificates verify."""
    import copy

    from surecost.symbolic.certificate import _ranks_decrease, pair_ranks

    path = model_path(name)
    res = api.solve(load_model(path), UNIT)
    win, p = res.win, res.problem
    assert win.pair_rank and _ranks_decrease(p, win, win.pair_rank)
    assert pair_ranks(p, win) is win.pair_rank
    bad = copy.copy(win)
    bad.pair_rank = {k: 1 + (v > 0) for k, v in win.pair_rank.items()}  # no way down, 0 ≠ T
    assert not _ranks_decrease(p, bad, bad.pair_rank)
    bfs = pair_ranks(p, bad)
    assert bfs is not bad.pair_rank and _ranks_decrease(p, win, bfs)
    for w in (win, bad):
        res.win = w
        cert = json.loads(json.dumps(build_certificate(p, path, {}, res)))
        assert recheck(cert, name, p).verdict == VERIFIED


@pytest.mark.parametrize("as_json", [False, True])
def test_interrupted_check_says_unknown_with_exit_2(tmp_path, capsys, monkeypatch, as_json):
    """Ctrl-C (or SIGTERM) during `surecost check`: the obligations decided so far, then
    the verdict UNKNOWN, exit 2 — never a silent exit that CI could misread."""
    import surecost.checker.check as C
    from surecost import cli

    cert = tmp_path / "c.json"
    model = MODELS / "fig3.prism"
    assert cli.main(["solve", str(model), "-q", "--cert", str(cert)]) == 0
    real = C.check

    def interrupted(cert_obj, data, build, given=None, echo=None):
        def stop_after_two(line, seen=[]):  # noqa: B006  (one check per call)
            echo(line)
            seen.append(line)
            if len(seen) == 2:
                raise KeyboardInterrupt
        return real(cert_obj, data, build, given, echo=stop_after_two)

    monkeypatch.setattr(C, "check", interrupted)
    capsys.readouterr()
    code = cli.main(["check", str(model), str(cert)] + (["--json"] if as_json else []))
    out = capsys.readouterr().out
    assert code == EXIT[UNKNOWN] == 2
    if as_json:
        rep = json.loads(out)
        assert rep["verdict"] == UNKNOWN and rep["exit"] == 2 and "interrupted" in rep["error"]
        assert [o["status"] for o in rep["obligations"]] == ["ok", "ok"]
    else:
        lines = out.splitlines()
        assert lines[0].startswith("c model_hash: ok") and len(lines) == 4, out
        assert lines[-2].startswith("c error: interrupted") and lines[-1] == "s UNKNOWN"
