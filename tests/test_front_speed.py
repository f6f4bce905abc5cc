"""The speed measures of the front end and the checker keep their results.

* ``grammar/parser.py`` swaps lark's position wrapper for a start-only one: every node
  of every model starts where lark's own wrapper says.
* The LALR tables are cached on disk (``$SURECOST_CACHE_DIR``): a fresh, a warm, a
  corrupt and a disabled cache all parse the same.
* ``surecost check`` of a paper certificate loads none of the solver's heavy libraries.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from lark import Lark

from surecost.grammar.parser import grammar

REPO = Path(__file__).resolve().parents[1]
EXT = REPO.parent / "shared" / "benchmarks" / "external"
MODELS = sorted(REPO.glob("models/*.prism")) + [
    p for p in (EXT / "storm/maze2.prism", EXT / "prism/prism-examples/pomdps/simple/maze.prism",
                EXT / "stormpy/3x3grid.prism") if p.exists()]


def _starts(tree):
    return [(t.data, getattr(t.meta, "line", None), getattr(t.meta, "column", None),
             getattr(t.meta, "start_pos", None)) for t in tree.iter_subtrees()]


@pytest.mark.parametrize("which", ["prism", "props"])
def test_start_positions_are_larks(which):
    ref = Lark.open(f"{which}.lark", rel_to=str(REPO / "grammar" / "parser.py"), parser="lalr",
                    propagate_positions=True)
    if which == "prism":
        texts = [p.read_text() for p in MODELS]
    else:
        texts = ['R{"unit"}min=? [F "goal"]', "Pmax>=1 [F (x=1 & (y<2 | !z)) ]",
                 'Rmin=? [ F s=10 ]', 'R{"guesses"}min=? [F "correct"]']
    assert texts
    for text in texts:
        mine, theirs = grammar(which).parse(text), ref.parse(text)
        assert mine == theirs
        assert _starts(mine) == _starts(theirs)


def _run(code: str, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=dict(os.environ, **env), cwd=REPO, timeout=120)


_PARSE = ("from surecost.grammar.parser import parse_model_file as p\n"
          "m = p('models/fig3.prism')\n"
          "print(len(m.items))\n")


def test_grammar_cache_fresh_warm_corrupt_disabled(tmp_path):
    env = {"SURECOST_CACHE_DIR": str(tmp_path / "c")}
    outs = [_run(_PARSE, env)]  # fresh: builds and writes the tables
    files = sorted((tmp_path / "c").glob("grammar-prism*"))
    assert len(files) == 1 and files[0].stat().st_size > 1000
    outs.append(_run(_PARSE, env))  # warm: reads them
    files[0].write_bytes(files[0].read_bytes()[:500])  # corrupt: rebuilt silently
    outs.append(_run(_PARSE, env))
    assert files[0].stat().st_size > 1000
    outs.append(_run(_PARSE, {"SURECOST_CACHE_DIR": ""}))  # disabled
    for o in outs:
        assert o.returncode == 0 and o.stderr == "", o.stderr
    assert len({o.stdout for o in outs}) == 1


def test_cli_check_loads_no_heavy_library(tmp_path):
    from surecost import api
    from surecost.grammar import load_model
    from surecost.symbolic.certificate import write_certificate

    model = REPO / "models" / "cheese_small.prism"
    prop = 'R{"unit"}min=? [F "goal"]'
    res = api.solve(load_model(model), prop)
    assert "lower_dag" in write_certificate(tmp_path / "c.json", res.problem, model, None, res)
    code = ("import sys\n"
            "from surecost.cli import main\n"
            f"code = main(['check', {str(model)!r}, {str(tmp_path / 'c.json')!r}])\n"
            "heavy = ('numpy', 'scipy', 'sympy', 'flint', 'dd', 'jsonschema', 'rich')\n"
            "print(code, sorted({m.split('.')[0] for m in sys.modules} & set(heavy)))\n")
    out = _run(code, {})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "0 []", out.stdout


def test_bounds_evidence_still_checked_with_bounds_module(tmp_path):
    """A certificate with an FSC goes through checker/bounds.py (its Failed is caught)."""
    from surecost import api
    from surecost.checker.check import NOT_VERIFIED, VERIFIED, check_files
    from surecost.grammar import load_model
    from surecost.symbolic.certificate import write_certificate

    model = REPO / "models" / "fig3.prism"
    res = api.solve(load_model(model), 'R{"unit"}min=? [F "goal"]', method="bounds")
    cert = write_certificate(tmp_path / "c.json", res.problem, model, None, res)
    assert "fsc" in cert
    assert check_files(model, tmp_path / "c.json").verdict == VERIFIED
    node, s = next((n, s) for n in cert["fsc"]["nodes"] for s, v in n["values"].items()
                   if v != "0")
    node["values"][s] = "0"  # below its backup c + P·x: fsc-inductive fails in bounds.py
    (tmp_path / "c.json").write_text(json.dumps(cert))
    rep = check_files(model, tmp_path / "c.json")
    assert rep.verdict == NOT_VERIFIED
    assert any(st == "FAILED" and n.startswith("fsc") for n, st, _ in rep.obligations)


def _finite_cert(tmp_path):
    from surecost import api
    from surecost.grammar import load_model
    from surecost.symbolic.certificate import write_certificate

    model = REPO / "models" / "robot_ran.prism"
    res = api.solve(load_model(model), 'R{"unit"}min=? [F "goal"]', exact_closure=False)
    cert = write_certificate(tmp_path / "c.json", res.problem, model, None, res)
    assert cert["lower_dag"]["horizon"] >= 2
    return model, cert


def _recheck(tmp_path, model, cert):
    from surecost.checker.check import check_files

    (tmp_path / "m.json").write_text(json.dumps(cert))
    rep = check_files(model, tmp_path / "m.json")
    failed = [(n, w) for n, st, w in rep.obligations if st == "FAILED"]
    return rep.verdict, failed[0] if failed else None


def test_dag_fast_paths_keep_every_check(tmp_path):
    """The per-support plans, flat belief keys and cached updates reject what the plain
    replay rejected: a belief or child index out of range (at ``states``), a child listed
    twice or missing, a child with the wrong steps, a non-canonical belief."""
    import copy

    model, cert = _finite_cert(tmp_path)
    assert _recheck(tmp_path, model, cert) == ("VERIFIED", None)
    nodes = cert["lower_dag"]["nodes"]
    inner = next(i for i, nd in enumerate(nodes) if nd.get("succ")
                 and any(len(cs) >= 2 for cs in nd["succ"].values()))
    act = next(a for a, cs in nodes[inner]["succ"].items() if len(cs) >= 2)

    def mutant(f):
        c = copy.deepcopy(cert)
        f(c["lower_dag"]["nodes"])
        return _recheck(tmp_path, model, c)

    def far_state(ns):
        ns[0]["belief"][-1][0] = len(cert["states"])

    def far_child(ns):
        ns[inner]["succ"][act][0] = len(ns)

    def twice(ns):
        cs = ns[inner]["succ"][act]
        cs[1] = cs[0]

    def missing(ns):
        ns[inner]["succ"][act].pop()

    def scaled(ns):
        for pair in ns[inner]["belief"]:
            pair[1] *= 2

    v, (name, _) = mutant(far_state)
    assert (v, name) == ("NOT VERIFIED", "states")
    v, (name, _) = mutant(far_child)
    assert (v, name) == ("NOT VERIFIED", "states")
    for f in (twice, missing, scaled):
        v, (name, why) = mutant(f)
        assert (v, name) == ("NOT VERIFIED", "lower_dag"), (f.__name__, why)
    # a child of another depth: same belief, the steps of its parent
    c = copy.deepcopy(cert)
    ns = c["lower_dag"]["nodes"]
    kid = ns[inner]["succ"][act][0]
    if "steps" in ns[kid]:
        ns[kid]["steps"] = ns[inner]["steps"]
        v, (name, why) = _recheck(tmp_path, model, c)
        assert v == "NOT VERIFIED", why
