"""The property language: supported forms, refused forms (named), properties files."""

from __future__ import annotations

import pytest

from surecost.grammar import ast
from surecost.grammar.errors import ModelError
from surecost.grammar.properties import DEFAULT_PROPERTY, parse_properties_file, parse_property


def test_supported_forms():
    p = parse_property(DEFAULT_PROPERTY)
    assert (p.kind, p.target, p.avoid, p.reward, p.query) == ("rmin", ast.LabelRef("goal"), None, None, True)
    p = parse_property('R{"steps"}min=? [F (x = 2) & (y = 0)]')
    assert p.reward == "steps" and p.target.op == "&"
    p = parse_property('Pmax>=1 [F "goal"]')
    assert (p.kind, p.query, p.avoid) == ("pmax1", False, None)
    p = parse_property('Pmax=? [F x>4]')
    assert (p.kind, p.query) == ("pmax1", True)
    assert p.target == ast.Binary(">", ast.Ident("x"), ast.IntLit(4))
    p = parse_property('Pmax>=1 [!"bad" U "goal"]')
    assert p.avoid == ast.LabelRef("bad") and p.target == ast.LabelRef("goal")
    p = parse_property('Pmax>=1 ["notbad" U "goal"]')
    assert p.avoid == ast.Unary("!", ast.LabelRef("notbad"))
    p = parse_property('Pmax=? [true U "goal"]')
    assert p.avoid is None
    p = parse_property('"named": Rmin=? [F "goal"];')
    assert p.kind == "rmin" and p.text == '"named": Rmin=? [F "goal"]'


@pytest.mark.parametrize("text, words", [
    ('Rmax=? [F "goal"]', "Rmax"),
    ('Pmin=? [F "goal"]', "Pmin"),
    ('P>=1 [F "goal"]', "P without max"),
    ('Pmax>0.5 [F "goal"]', "the probability bound >0.5"),
    ('Pmax=? [F<=10 "goal"]', "time-bounded"),
    ('Pmax=? [G "safe"]', "G (always)"),
    ('R{"r"}min=? [C<=5]', "C (cumulative)"),
    ('Rmin<=4 [F "goal"]', "a bound on the expected reward"),
    ('multi(Pmax=? [F "a"], Pmax=? [F "b"])', "multi(...)"),
])
def test_refused_forms_name_the_supported_ones(text, words):
    with pytest.raises(ModelError) as e:
        parse_property(text)
    assert e.value.label == "unsupported-property"
    assert words in e.value.message and "surecost answers Rmin=? [F φ]" in e.value.message, e.value.message


def test_syntax_errors_are_positioned():
    with pytest.raises(ModelError) as e:
        parse_property('Rmin=? [F x = ]', "--prop")
    assert (e.value.path, e.value.line, e.value.column) == ("--prop", 1, 15), str(e.value)


def test_properties_file(tmp_path):
    f = tmp_path / "p.props"
    f.write_text('// results\nconst int k = 2;\n\nRmin=? [F "goal"];\n  Pmax>=1 [F x=1] // why\n')
    props = parse_properties_file(f)
    assert [p.kind for p in props] == ["rmin", "pmax1"]
    f.write_text('Rmin=? [F "goal"]\n  Rmax=? [F "goal"]\n')
    with pytest.raises(ModelError) as e:
        parse_properties_file(f)
    assert (e.value.line, e.value.column) == (2, 3) and "Rmax" in e.value.message, str(e.value)
    f.write_text("// nothing\n")
    with pytest.raises(ModelError, match="no property"):
        parse_properties_file(f)


def test_model_errors_in_a_property_point_into_the_property(tmp_path, capsys):
    """An unknown label or a non-boolean formula is found only once the model resolves the
    property; the message names where the property was written (--prop or file:line:col,
    with its caret), not the model file."""
    from pathlib import Path

    from surecost.cli import main
    from surecost.grammar import load_model, make_problem

    cheese = Path(__file__).resolve().parents[1] / "models" / "cheese_small.prism"
    model = load_model(cheese)
    with pytest.raises(ModelError) as e:
        make_problem(model, parse_property('Rmin=? [F "nogoal"]'))
    assert (e.value.path, e.value.line, e.value.column) == ("--prop", 1, 11), str(e.value)
    assert e.value.context.splitlines()[1].index("^") == 2 + 10, e.value.context
    f = tmp_path / "p.props"
    f.write_text('R{"unit"}min=? [F "goal"]\n// two\n   Pmax>=1 [F x+1]\n')
    bad = parse_properties_file(f)[1]
    with pytest.raises(ModelError) as e:
        make_problem(model, bad)
    assert (e.value.path, e.value.line, e.value.column) == (str(f), 3, 15), str(e.value)
    assert "not boolean" in e.value.message
    assert main(["solve", str(cheese), "--props", str(f), "-q"]) == 2
    out, err = capsys.readouterr()
    assert f"{f}:3:15:" in err and "Traceback" not in err, err
    assert out == "", out  # nothing solved before the mistake was found


def test_reward_name_errors_point_at_the_name(tmp_path, capsys):
    """An unknown reward structure (or none named where the model has several) is the
    property's mistake: its position is the name in the property, and ``solve --props``
    reports it before solving any property."""
    from pathlib import Path

    from surecost.cli import main
    from surecost.grammar import load_model, make_problem

    cheese = Path(__file__).resolve().parents[1] / "models" / "cheese_small.prism"
    model = load_model(cheese)
    with pytest.raises(ModelError) as e:
        make_problem(model, parse_property('  R{"nope"}min=? [F "goal"]'))
    assert (e.value.path, e.value.line, e.value.column) == ("--prop", 1, 6), str(e.value)
    assert 'no reward structure "nope"' in e.value.message
    with pytest.raises(ModelError) as e:
        make_problem(model, parse_property('Rmin=? [F "goal"]'))
    assert (e.value.path, e.value.column) == ("--prop", 1) and "2 reward structures" in str(e.value)
    f = tmp_path / "p.props"
    f.write_text('R{"unit"}min=? [F "goal"]\n\n   R{"nope"}min=? [F "goal"]\n')
    assert main(["solve", str(cheese), "--props", str(f), "-q"]) == 2
    out, err = capsys.readouterr()
    assert f"{f}:3:7: no reward structure" in err and out == "", (out, err)


def test_the_text_shown_drops_the_terminating_semicolon():
    assert parse_property('Rmin=? [F "goal"];').text == 'Rmin=? [F "goal"]'
    assert parse_property('  Pmax>=1 [F "goal"] ; ').text == 'Pmax>=1 [F "goal"]'
