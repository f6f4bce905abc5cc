"""The PRISM writer: text shape, and write_prism + build_text giving back the same model."""

from __future__ import annotations

import json
from fractions import Fraction as F

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from surecost import cli
from surecost.grammar.cassandra import load_cassandra, loads_cassandra
from surecost.grammar.errors import ModelError
from surecost.grammar.explicit import ExplicitPOMDP, tabular
from surecost.grammar.writer import prism_identifier, write_prism

from test_cassandra_spec import DET, TIGER


def build(text: str) -> ExplicitPOMDP:
    from surecost.grammar.semantics import build_text

    return build_text(text, {}, "written.prism")


def assert_same_model(m: ExplicitPOMDP, b: ExplicitPOMDP) -> None:
    """Same states (by valuation), transitions, costs, observation partition, initial, labels."""
    assert [v.name for v in b.variables] == [v.name for v in m.variables]
    assert (b.n_states, b.n_choices, b.n_observations) == (m.n_states, m.n_choices,
                                                           m.n_observations)
    index = b.state_index()
    to_b = [index[m.state_name(s)] for s in range(m.n_states)]
    taken = {v.name for v in m.variables}
    names = ["" if a == "" else prism_identifier(a, taken) for a in m.actions]
    b_act = {a: i for i, a in enumerate(b.actions)}
    act = [b_act[n] for n in names]
    for s in range(m.n_states):
        t = to_b[s]
        assert {act[a] for a in m.transitions[s]} == set(b.transitions[t]), s
        for a, dist in m.transitions[s].items():
            got = dict(b.transitions[t][act[a]])
            assert got == {to_b[u]: p for u, p in dist}, (m.state_name(s), m.actions[a])
    # observations: the same partition of the states
    pairs = {(m.observations[s], b.observations[to_b[s]]) for s in range(m.n_states)}
    assert len(pairs) == len({z for z, _ in pairs}) == len({z for _, z in pairs})
    assert dict(b.initial) == {to_b[s]: p for s, p in m.initial}
    for name, members in m.labels.items():
        if name in ("init", "deadlock"):  # built in; deadlock loops are explicit once written
            continue
        assert b.labels[name] == {to_b[s] for s in members}, name
    assert [r.name for r in b.rewards] == [r.name for r in m.rewards]
    for rm, rb in zip(m.rewards, b.rewards):
        for s in range(m.n_states):
            for a in m.transitions[s]:
                assert rb.cost(to_b[s], act[a]) == rm.cost(s, a), (s, a)


# ------------------------------------------------------------------ text shape (no parser)


def test_written_text_shape():
    m = loads_cassandra(TIGER, target="right")
    text = write_prism(m, header="tiger\n\nfrom a test")
    lines = text.splitlines()
    assert lines[:3] == ["// tiger", "//", "// from a test"]
    assert "pomdp" in lines and "observables o endobservables" in lines
    assert "  s : [0..2] init 2;" in lines and "  o : [0..2] init 2;" in lines
    assert ("  [listen] s=2&o=2 -> 17/40:(s'=0)&(o'=0) + 3/40:(s'=0)&(o'=1) + "
            "3/40:(s'=1)&(o'=0) + 17/40:(s'=1)&(o'=1);") in lines
    assert "  [open] s=1&o=0 -> (s'=1)&(o'=0);" in lines  # the absorbing target
    # (0, hl) and (0, hr) move alike: one command for both
    assert ("  [open] s=0 -> 1/4:(s'=0)&(o'=0) + 1/4:(s'=0)&(o'=1) + 1/4:(s'=1)&(o'=0) + "
            "1/4:(s'=1)&(o'=1);") in lines
    assert 'label "goal" = s=1;' in lines
    assert '  [listen] s=0|s=2 : 1;' in lines
    assert text.count("endrewards") == 1 and text.endswith("endrewards\n")


def test_identifiers_are_valid_and_unique():
    taken = {"s", "o"}
    got = [prism_identifier(n, taken) for n in ["open-left", "open_left", "2go", "init", "s", ""]]
    assert got == ["open_left", "open_left_2", "a_2go", "init_", "s_2", "a"]


def test_non_uniform_initial_distribution_is_refused():
    m = tabular({(0, "a"): {0: 1}, (1, "a"): {1: 1}}, [0, 0], {0: F(1, 3), 1: F(2, 3)})
    with pytest.raises(ModelError) as e:
        write_prism(m)
    assert "not uniform" in e.value.message


# ------------------------------------------------------------------ round trips


@pytest.mark.parametrize("text, opts", [
    (TIGER, {"target": "right"}),
    (TIGER, {"target": "right", "initial": "belief"}),
    (DET, {"target": "obs:goal", "cost": "3/2"}),
    (DET, {"target": "3", "start": "0,2", "initial": "belief"}),
])
def test_round_trip_inline(text, opts):
    m = loads_cassandra(text, **opts)
    assert_same_model(m, build(write_prism(m)))


ROUND_TRIP_FILES = [
    ("pomdp-solve/cheese.95.POMDP", "10", {}),
    ("pomdp-solve/4x3.95.POMDP", "3", {}),
    ("pomdp-solve/tiger.95.POMDP", "1", {}),
    ("zmdp-2005/mini-hall2.pomdp", "12", {"initial": "belief", "start": "0..11"}),
    ("pomdp-solve/bridge-repair.POMDP", "4", {"cost": "file"}),
    ("zmdp-generated/RockSample_4_4.pomdp", "st", {}),  # ~5 s: the builder's share
]


@pytest.mark.parametrize("rel, target, opts", ROUND_TRIP_FILES, ids=[r[0] for r in ROUND_TRIP_FILES])
def test_round_trip_files(external, rel, target, opts):
    m = load_cassandra(external / rel, target=target, **opts)
    assert_same_model(m, build(write_prism(m)))


@st.composite
def small_pomdps(draw):
    n = draw(st.integers(1, 5))
    acts = draw(st.sampled_from([("a",), ("a", "b"), ("go-on", "stay")]))
    probs = st.sampled_from([F(1, 2), F(1, 3), F(1, 4), F(2, 5), F(1)])
    trans = {}
    for s in range(n):
        for i, a in enumerate(acts):
            succ = {}
            if i == 0 and s + 1 < n:  # keeps every state reachable from 0
                succ[s + 1] = draw(probs)
            rest = 1 - sum(succ.values())
            if rest:
                t = draw(st.integers(0, n - 1))
                succ[t] = succ.get(t, 0) + rest
            trans[(s, a)] = succ
    obs = [draw(st.integers(0, 2)) for _ in range(n)]
    starts = [s for s in range(n) if obs[s] == obs[0] and draw(st.booleans())] or [0]
    init = {s: F(1, len(starts)) for s in set(starts) | {0}} if 0 in starts else {0: 1}
    costs = {k: draw(st.sampled_from([0, 1, F(3, 7)])) for k in trans}
    goal = {s for s in range(n) if draw(st.booleans())}
    return tabular(trans, obs, init, labels={"goal": goal}, costs=costs)


@settings(max_examples=40, deadline=None)
@given(small_pomdps())
def test_round_trip_random_tables(m):
    init = dict(m.initial)
    if len(set(init.values())) != 1:
        return
    assert_same_model(m, build(write_prism(m)))


# ------------------------------------------------------------------ surecost import


def test_cli_import_writes_atomically_and_summarises(external, tmp_path, capsys):
    out = tmp_path / "cheese.prism"
    rc = cli.main(["import", str(external / "pomdp-solve/cheese.95.POMDP"), "--target", "10",
                   "-o", str(out)])
    assert rc == 0
    said = capsys.readouterr().out
    assert "12 states, 48 choices, 8 observations, 1 target state(s)" in said, said
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cheese.prism"]  # no temp file left
    import os

    mask = os.umask(0)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~mask
    text = out.read_text()
    assert text.startswith("// Imported by `surecost import` from cheese.95.POMDP")
    assert_same_model(load_cassandra(external / "pomdp-solve/cheese.95.POMDP", target="10"),
                      build(text))


def test_cli_import_json_and_errors(external, tmp_path, capsys):
    out = tmp_path / "t.prism"
    rc = cli.main(["import", str(external / "sarsop/Tiger.pomdp"), "--target", "1",
                   "--cost", "2", "--json", "-o", str(out)])
    assert rc == 0
    got = json.loads(capsys.readouterr().out)
    assert (got["states"], got["choices"], got["observations"]) == (5, 15, 3)
    assert cli.main(["import", str(external / "sarsop/Tiger.pomdp"), "--target", "9",
                     "-o", str(out)]) == 2
    assert "out of range" in capsys.readouterr().err
    rc = cli.main(["import", str(external / "pomdp-solve/ejs7.POMDP"), "--target", "1",
                   "-o", str(tmp_path / "e.prism")])
    err = capsys.readouterr().err
    assert rc == 2 and "ejs7.POMDP:20:1:" in err and "Traceback" not in err
    assert not (tmp_path / "e.prism").exists()
    assert cli.main(["import", str(external / "sarsop/Tiger.pomdp"), "--target", "1",
                     "-o", str(tmp_path / "no" / "such" / "dir.prism")]) == 2


def test_storm_builds_the_written_models_with_the_same_counts(external, tmp_path):
    """With stormpy: live; the counts asserted in test_cassandra_files are Storm's."""
    stormpy = pytest.importorskip("stormpy", reason="the storm extra is not installed")
    for rel, target in [("pomdp-solve/cheese.95.POMDP", "10"),
                        ("zmdp-generated/RockSample_4_4.pomdp", "st"),
                        ("sarsop/Hallway.pomdp", "56..59")]:  # Storm's 839/4195/22
        m = load_cassandra(external / rel, target=target)
        path = tmp_path / "m.prism"
        path.write_text(write_prism(m))
        prog = stormpy.parse_prism_program(str(path))
        props = stormpy.parse_properties('Rmin=? [F "goal"]', prog)
        built = stormpy.build_model(prog, props)
        assert (built.nr_states, built.nr_choices, built.nr_observations) == (
            m.n_states, m.n_choices, m.n_observations), rel


def test_belief_start_from_a_rounded_row_cannot_be_written(external):
    """mini-hall2's start row is 0.083337 + 11 x 0.083333: not uniform, so only the step."""
    m = load_cassandra(external / "zmdp-2005/mini-hall2.pomdp", target="12", initial="belief")
    with pytest.raises(ModelError) as e:
        write_prism(m)
    assert "not uniform" in e.value.message


PRISM_MODELS = [
    ("storm/maze2.prism", "sl=1/10"), ("storm/simple.prism", "slippery=2/5"),
    ("storm/refuel.prism", "N=3"), ("prism/prism-examples/pomdps/simple/maze.prism", None),
    ("prism/prism-examples/pomdps/gridworld/3x3grid.prism", None),
]


def test_round_trip_prism_models(external):
    """The writer is not Cassandra-specific: PRISM models (ours and external) come back too."""
    from conftest import MODELS
    from surecost.grammar.loader import load_model

    paths = sorted(MODELS.glob("*.prism"))
    assert len(paths) >= 10
    for path, consts in [(p, None) for p in paths] + [(external / r, c) for r, c in PRISM_MODELS]:
        m = load_model(path, consts)
        assert_same_model(m, build(write_prism(m)))


KEYWORD_ACTIONS = """discount: 0.95
values: reward
states: a b goal
actions: module init go
observations: o1 o2
start: uniform
T: go
identity
T: module
identity
T: init
0 0 1
0 1 0
0 0 1
O: *
uniform
R: * : * : * : * -1
"""


def test_import_says_which_actions_it_renamed(tmp_path, capsys):
    """Cassandra actions named like PRISM keywords get new labels; the written file's
    header, the stderr note and --json's ``renamed_actions`` all say so."""
    import json

    src = tmp_path / "kw.POMDP"
    src.write_text(KEYWORD_ACTIONS)
    out = tmp_path / "kw.prism"
    assert cli.main(["import", str(src), "--target", "goal", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "actions renamed to PRISM identifiers" in err and "init -> init_" in err, err
    text = out.read_text()
    assert "// actions renamed to PRISM identifiers: module -> module_, init -> init_" in text
    assert sorted(build(text).actions) == ["go", "init_", "module_"]
    assert cli.main(["import", str(src), "--target", "goal", "-o", str(out), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["renamed_actions"] == {"module": "module_", "init": "init_"}
    plain = tmp_path / "plain.POMDP"
    plain.write_text(KEYWORD_ACTIONS.replace("module init go", "left right go")
                     .replace("T: module", "T: left").replace("T: init", "T: right"))
    assert cli.main(["import", str(plain), "--target", "goal", "-o",
                     str(tmp_path / "plain.prism"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["renamed_actions"] == {}
    assert "renamed" not in (tmp_path / "plain.prism").read_text()


def test_import_of_a_prism_file_says_so(tmp_path, capsys):
    """A PRISM file given to import was parsed as Cassandra and refused with "unexpected
    '//' in the preamble" at 1:1, which reads as a broken file, not a wrong command."""
    src = tmp_path / "m.prism"
    src.write_text("pomdp\nmodule m x : [0..1] init 0; [a] true -> (x'=1); endmodule\n")
    assert cli.main(["import", str(src), "--target", "1", "-o", str(tmp_path / "o.prism"),
                     "--json"]) == 2
    out = capsys.readouterr()
    assert "already in the PRISM language" in out.err
    assert "PRISM language" in json.loads(out.out)["error"]
    assert not (tmp_path / "o.prism").exists()


def test_solve_of_cassandra_without_target_says_how_to_give_one(tmp_path, capsys):
    """Without -c target=..., solve failed with 'unknown label "goal" (the model has:
    none)' and no word of the option; info's warning about it was never shown."""
    src = tmp_path / "tiger.POMDP"
    src.write_text(TIGER)
    assert cli.main(["solve", str(src), "-q"]) == 2
    assert "from -c target=STATES" in capsys.readouterr().err
    assert cli.main(["solve", str(src), "-q", "-c", "target=0", "--prop",
                     'Rmin=? [F "nolabel"]']) == 2
    assert "target=STATES" not in capsys.readouterr().err
