"""Storm's DRN format (grammar/drn.py): the shared DRN files, against the PRISM-language
model they were exported from, against Storm's own reader (stormpy, when installed),
errors with file:line:col, and ``surecost import`` of a DRN file."""

from __future__ import annotations

from fractions import Fraction

import pytest

from surecost.api import solve
from surecost.cli import main
from surecost.grammar import load_model, make_problem
from surecost.grammar.drn import parse_drn
from surecost.grammar.errors import ModelError
from surecost.grammar.properties import parse_property
from surecost.grammar.semantics import build_file

DRN_FILES = ["storm/maze2_sl0.drn", "storm/maze2_sl0_no_rew.drn", "stormpy/maze.drn",
             "paynt/models/pomdp/other/hallway-0/sketch.templ",
             "paynt/models/pomdp/other/cheese/sketch.templ",
             "paynt/models/archive/cav23-saynt/hallway/sketch.templ",
             "paynt/models/archive/cav23-saynt/mini-hall2/sketch.templ",
             "paynt/models/archive/cav23-saynt/4x3-95/sketch.templ"]

SMALL = """// a hand-written DRN file
@type: POMDP
@value_type: double
@parameters

@reward_models
steps penalty
@nr_states
4
@nr_choices
6
@model
state 0 {0} [0, 0] init
\taction go [1, 0]
\t\t1 : 0.3333333333
\t\t2 : 0.6666666667
state 1 {1} [0, 2]
\taction left [1]
\t\t3 : 1
\taction right [1, 5]
\t\t0 : 1/2
\t\t3 : 1/2
state 2 {1} "far away"
\taction left
\t\t3 : 1
\taction right
\t\t2 : 1
state 3 {2} goal
\taction stay
\t\t3 : 1
"""


def test_a_small_file_exactly():
    m = parse_drn(SMALL, "small.drn")
    assert (m.kind, m.n_states, m.n_choices, m.n_observations) == ("pomdp", 4, 6, 3)
    assert m.initial == ((0, Fraction(1)),)
    go = m.actions.index("go")
    # 0.3333333333 + 0.6666666667 = 1 exactly: no normalisation, the decimals as written
    assert dict(m.transitions[0][go]) == {1: Fraction("0.3333333333"),
                                          2: Fraction("0.6666666667")}
    assert not m.warnings
    assert m.labels["far away"] == {2} and m.labels["goal"] == {3} and m.labels["init"] == {0}
    steps, penalty = m.reward("steps"), m.reward("penalty")
    right = m.actions.index("right")
    assert steps.cost(1, right) == 1 and penalty.cost(1, right) == 2 + 5
    assert penalty.cost(0, go) == 0 and steps.cost(2, right) == 0
    # states 1 and 2 share observation 1 and both offer left/right
    assert m.observations[1] == m.observations[2] != m.observations[0]
    res = solve(m, 'R{"steps"}min=? [F "goal"]')
    # from 0: cost 1, then in {1,2} (belief 1/3, 2/3): "left" reaches the goal for cost 1
    # in state 1 and 0 in state 2: 1 + 1/3
    assert res.certified and res.lower == res.upper == 1 + Fraction("0.3333333333")


def test_the_export_of_maze2_means_the_prism_model(external):
    """storm/maze2_sl0.drn is maze2.prism (sl = 0) exported by Storm, with 1/7 rounded to
    0.1428571429: same structure, and the exact value scales with that rounding."""
    drn = load_model(external / "storm/maze2_sl0.drn")
    prism = build_file(external / "storm/maze2.prism", {"sl": "0"})
    assert (drn.n_states, drn.n_choices, drn.n_observations) == (15, 54, 8)
    assert (prism.n_states, prism.n_choices, prism.n_observations) == (15, 54, 8)
    assert any("normalised 1 choice" in w for w in drn.warnings)  # 13 × 0.07692307692
    assert dict(drn.transitions[0][drn.actions.index("init")]) == {
        t: Fraction(1, 13) for t in range(1, 14)}
    a = solve(drn, 'R{"rew"}min=? [F "goal"]')
    b = solve(prism, 'Rmin=? [F "goal"]')
    assert a.certified and b.certified and a.lower == a.upper and b.lower == b.upper
    assert b.lower == Fraction(74, 91)
    assert a.lower == b.lower * 7 * Fraction("0.1428571429")


@pytest.mark.parametrize("path", DRN_FILES)
def test_every_shared_drn_file_loads(external, path):
    m = load_model(external / path)
    assert m.n_states > 0 and m.initial and "init" in m.labels
    assert sum(len(t) for t in m.transitions) == m.n_choices


@pytest.mark.parametrize("path", DRN_FILES)
def test_same_model_as_storms_reader(external, path):
    stormpy = pytest.importorskip("stormpy")
    ours = load_model(external / path)
    theirs = stormpy.build_model_from_drn(str(external / path))
    assert (theirs.nr_states, theirs.nr_choices) == (ours.n_states, ours.n_choices)
    zs = [theirs.get_observation(s) for s in range(theirs.nr_states)]
    # the same partition of the states into observations
    assert len(set(zip(zs, ours.observations))) == len(set(zs)) == ours.n_observations
    for s, state in enumerate(theirs.states):
        rows = sorted(sorted((t.column, t.value) for t in a.transitions) for a in state.actions)
        mine = sorted(sorted((t, float(p)) for t, p in d) for d in ours.transitions[s].values())
        assert len(rows) == len(mine), s
        for r, q in zip(rows, mine):
            assert [t for t, _ in r] == [t for t, _ in q], s
            assert all(abs(x - y) < 1e-9 for (_, x), (_, y) in zip(r, q)), s
    assert sorted(theirs.reward_models) == sorted(r.name for r in ours.rewards)


def test_hallway0_sketch_with_its_props_file(external, capsys):
    d = external / "paynt/models/pomdp/other/hallway-0"
    code = main(["solve", str(d / "sketch.templ"), "--props", str(d / "sketch.props"),
                 "--method", "bounds", "--time-limit", "4", "-q"])
    out = capsys.readouterr().out
    assert code in (0, 3) and out.startswith('R{"rew0"}min=? [F "target"]'), out


def _err(text: str) -> ModelError:
    with pytest.raises(ModelError) as e:
        parse_drn(text, "bad.drn")
    return e.value


@pytest.mark.parametrize("old,new,where,words", [
    ("@type: POMDP", "@type: CTMC", (2, 8), "model type CTMC"),
    ("@value_type: double", "@value_type: parametric", (3, 14), "value type parametric"),
    ("@parameters\n\n", "@parameters\np q\n", (5, 1), "parametric"),
    ("state 2 {1}", "state 5 {1}", (23, 7), "expected 2, got 5"),
    ("state 3 {2} goal", "state 3 goal", (28, 9), "no observation"),
    ("\t\t3 : 1/2", "\t\t3 : half", (22, 7), "expected a number"),
    ("\t\t3 : 1/2", "\t\t9 : 1/2", (22, 3), "successor 9 is not a state"),
    ("\t\t3 : 1/2", "\t\t3 : 1/3", (20, 2), "sum to 0.833333333"),
    ("\t\t3 : 1/2", "\t\t3 1/2", (22, 3), "successor : probability"),
    ("state 2 {1} \"far away\"\n\taction left\n\t\t3 : 1\n",
     "state 2 {1} \"far away\"\n\taction up\n\t\t3 : 1\n", (23, 1), "different actions"),
    ("@nr_choices\n6", "@nr_choices\n7", (11, 1), "says 7 choices, the file has 6"),
    ("state 3 {2} goal", "state 3 {2} [1 goal", (28, 13), "']' missing"),
    ("[0, 0] init", "[0, 0]", (None, None), "no initial state"),
    ("@nr_states\n4", "@nr_states\n5", (9, 1), "says 5 states, the file has 4"),
])
def test_errors_name_line_and_column(old, new, where, words):
    assert old in SMALL
    e = _err(SMALL.replace(old, new, 1))
    assert (e.path, e.line, e.column) == ("bad.drn", *where), str(e)
    assert words in e.message, e.message
    if e.line is not None:
        assert e.context and "^" in e.context


def test_duplicate_action_names_are_numbered():
    text = SMALL.replace("\taction right [1, 5]", "\taction left [1, 5]").replace(
        "\taction right\n", "\taction left\n")
    m = parse_drn(text)
    assert "left#2" in m.actions and "right" not in m.actions


def test_negative_rewards_load_but_are_refused_for_optimisation(external):
    m = load_model(external / "paynt/models/archive/cav23-saynt/4x3-95/sketch.templ")
    with pytest.raises(ModelError, match="negative cost"):
        make_problem(m, parse_property('R{"reward"}min=? [F "discount_sink"]'))


def test_import_writes_a_prism_model_that_means_the_same(external, tmp_path, capsys):
    out = tmp_path / "maze2.prism"
    assert main(["import", str(external / "storm/maze2_sl0.drn"), "-o", str(out), "-q"]) == 0
    drn = load_model(external / "storm/maze2_sl0.drn")
    back = load_model(out)
    assert (back.n_states, back.n_choices, back.n_observations) == (15, 54, 8)
    assert solve(back, 'R{"rew"}min=? [F "goal"]').lower == \
        solve(drn, 'R{"rew"}min=? [F "goal"]').lower
    assert main(["import", str(external / "storm/maze2_sl0.drn"), "-o", str(out),
                 "--target", "3"]) == 2
    assert "only for Cassandra files" in capsys.readouterr().err


def test_a_certificate_on_a_drn_model_checks(external, tmp_path, capsys):
    model = str(external / "storm/maze2_sl0.drn")
    cert = tmp_path / "c.json"
    assert main(["solve", model, "--prop", 'R{"rew"}min=? [F "goal"]', "--method", "bounds",
                 "--cert", str(cert), "-q"]) == 0
    capsys.readouterr()
    assert main(["check", model, str(cert)]) == 0
    assert "s VERIFIED" in capsys.readouterr().out
