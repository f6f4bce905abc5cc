"""``surecost winning``: JSON keys, exit codes, the time limit and the DOT drawing."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from surecost.cli import main

MODELS = Path(__file__).resolve().parents[1] / "models"
FIG3 = str(MODELS / "fig3.prism")


def _json(capsys, *argv):
    code = main(["winning", *argv, "--json"])
    return code, json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("engine", ["bdd", "explicit"])
def test_fig3_json(capsys, engine):
    code, out = _json(capsys, FIG3, "--engine", engine)
    assert code == 0, code
    for key in ("almost_sure", "allowed_initial", "supports", "winning_supports", "seconds",
                "complete"):
        assert key in out, (key, out)
    assert out["almost_sure"] is True
    assert out["allowed_initial"] == ["b"], out
    assert (out["supports"], out["winning_supports"], out["complete"]) == (3, 2, True), out


def test_reach_avoid_property(capsys):
    code, out = _json(capsys, FIG3, "--prop", 'Pmax>=1 [!"trap" U "goal"]')
    assert code == 0 and out["almost_sure"] is True, out
    code, out = _json(capsys, FIG3, "--prop", 'Pmax>=1 [F "trap"]')
    assert code == 0 and out["almost_sure"] is False and out["allowed_initial"] == [], out


def test_time_limit_exits_3_with_partial_counts(capsys):
    code, out = _json(capsys, FIG3, "--time-limit", "0")
    assert code == 3, code
    assert out["complete"] is False and out["supports"] == 3, out
    assert out["explored"] == 1, out


def test_text_and_dot(capsys, tmp_path):
    dot = tmp_path / "w.dot"
    code = main(["winning", FIG3, "--dot", str(dot), "-q"])
    text = capsys.readouterr().out
    assert code == 0
    assert "almost-sure winning: yes" in text and "Allow(initial) = [b]" in text, text
    g = dot.read_text()
    assert g.startswith("digraph winning {"), g
    assert '[label="s=0", penwidth=2]' in g and '[label="b"]' in g, g
    assert '[label="a"]' not in g.split("n1 ")[0], g  # a is not allowed in {s0}


def test_bad_property_is_a_model_error(capsys):
    code = main(["winning", FIG3, "--prop", 'Pmax>=1 [F "nosuchlabel"]'])
    err = capsys.readouterr().err
    assert code == 2, code
    assert "nosuchlabel" in err, err


def test_solve_answers_pmax_properties_as_probabilities(capsys):
    """`solve` on a Pmax property answers the probability (1 / < 1, true / false), not the
    zero-cost bounds it computes on the way (those read "= 0" or "= inf")."""
    for prop, line in [('Pmax=? [!"trap" U "goal"]', "= 1 (certified"),
                       ('Pmax>=1 [!"trap" U "goal"]', ": true (certified"),
                       ('Pmax=? [F "trap"]', "< 1 (certified"),
                       ('Pmax>=1 [F "trap"]', ": false (certified")]:
        assert main(["solve", FIG3, "--prop", prop, "-q"]) == 0
        out = capsys.readouterr().out
        assert out.startswith(prop + " " if line[0] != ":" else prop) and line in out, out
        assert "inf" not in out and "= 0" not in out, out
    assert main(["solve", FIG3, "--prop", 'Pmax=? [F "trap"]', "--json", "-q"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["answer"] == "<1" and obj["almost_sure"] is False, obj
    assert main(["solve", FIG3, "--prop", 'Pmax>=1 [F "goal"]', "--json", "-q"]) == 0
    assert json.loads(capsys.readouterr().out)["answer"] is True
    assert main(["solve", FIG3, "--prop", 'Rmin=? [F "goal"]', "--json", "-q"]) == 0
    assert "answer" not in json.loads(capsys.readouterr().out)


def test_output_files_get_the_usual_permissions(tmp_path, capsys):
    """Certificates, strategies and DOT files are written atomically (temporary file, then
    a rename) with mode 0666 less the umask, not mkstemp's 0600."""
    import os

    cert, strat, dot = tmp_path / "c.json", tmp_path / "s.json", tmp_path / "w.dot"
    assert main(["solve", FIG3, "--prop", 'Rmin=? [F "goal"]', "--cert", str(cert),
                 "--strategy", str(strat), "-q"]) == 0
    assert main(["winning", FIG3, "--dot", str(dot), "-q"]) == 0
    capsys.readouterr()
    mask = os.umask(0)
    os.umask(mask)
    for f in (cert, strat, dot):
        assert f.stat().st_mode & 0o777 == 0o666 & ~mask, (f, oct(f.stat().st_mode))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert json.loads(strat.read_text())["format"] == "surecost-strategy/1"


@pytest.mark.parametrize("argv", [
    ["info", "no-such-model.prism"],
    ["winning", FIG3, "--prop", 'Pmax>=1 [F "nosuchlabel"]'],
    ["solve", FIG3, "--prop", 'Rmin=? [F "goal"'],
    ["solve", FIG3, "-c", "Q=1"],
])
def test_json_user_error_is_one_json_object(capsys, argv):
    """--json promises one JSON object on stdout: a user error used to print nothing there,
    so a script reading stdout got a decode error instead of the message."""
    assert main([*argv, "--json", "-q"]) == 2
    out = json.loads(capsys.readouterr().out)
    assert out["exit"] == 2 and out["error"]


@pytest.mark.parametrize("opt,value", [("--time-limit", "nan"), ("--time-limit", "-1"),
                                       ("--max-k", "-1"), ("--max-beliefs", "-2")])
def test_bad_limits_are_usage_errors(capsys, opt, value):
    """``--time-limit nan`` made every deadline comparison false (the run never stopped);
    negative limits were accepted silently."""
    with pytest.raises(SystemExit) as e:
        main(["solve", FIG3, opt, value, "-q", "--json"])
    assert e.value.code == 2
    out = capsys.readouterr()
    assert "non-negative" in out.err
    assert "non-negative" in json.loads(out.out)["error"]  # --json: even a usage error


def test_time_limit_inf_means_none(capsys):
    assert main(["solve", FIG3, "--time-limit", "inf", "-q"]) == 0


@pytest.mark.parametrize("cmd,opt", [("solve", "--cert"), ("solve", "--strategy"),
                                     ("winning", "--cert"), ("winning", "--dot")])
def test_unwritable_output_is_refused_before_solving(capsys, tmp_path, cmd, opt):
    """An output path that is a directory or lies in a missing folder used to surface as an
    OSError traceback (exit 1) after the whole solve; now exit 2 before any work."""
    for path in (tmp_path, tmp_path / "missing" / "out.json"):
        assert main([cmd, FIG3, opt, str(path), "-q"]) == 2
        err = capsys.readouterr().err
        assert "Traceback" not in err and f"{opt}: cannot write {path}" in err


def test_write_failure_is_a_user_error(tmp_path):
    """A write that fails only when it happens (disk full, a folder that vanished) is a
    ModelError naming the file, not a traceback."""
    from surecost.fileio import write_atomically
    from surecost.grammar.errors import ModelError

    with pytest.raises(ModelError, match="cannot write the file"):
        write_atomically(tmp_path / "gone" / "c.json", "{}")
    (tmp_path / "d").mkdir()
    with pytest.raises(ModelError, match="cannot write the file"):
        write_atomically(tmp_path / "d", "{}")


def test_check_usage_error_json_keeps_the_report_shape(capsys):
    with pytest.raises(SystemExit) as e:
        main(["check", FIG3, "--json"])  # CERT missing
    assert e.value.code == 2
    out = json.loads(capsys.readouterr().out)
    assert out["verdict"] == "UNKNOWN" and out["exit"] == 2 and out["obligations"] == []


def test_evaluate_strategy_is_an_input_not_an_output(capsys, tmp_path):
    """evaluate's STRATEGY is read: the output-path check must leave it to evaluate."""
    assert main(["evaluate", FIG3, str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "cannot write" not in err and "is a directory, not a strategy file" in err


def test_check_cert_is_an_input_not_an_output(capsys, tmp_path):
    """check's CERT is read: the output-path check must leave it to the checker, whose
    verdict for an unreadable certificate is UNKNOWN in its own report shape."""
    assert main(["check", FIG3, str(tmp_path), "--json"]) == 2
    captured = capsys.readouterr()
    assert "cannot write" not in captured.err
    out = json.loads(captured.out)
    assert out["verdict"] == "UNKNOWN" and "cannot read certificate" in out["error"]


def test_a_property_syntax_error_comes_before_the_model_is_built(capsys, monkeypatch):
    """`--prop` is parsed first: a typo costs no model build (rocks-4-20: 5 s)."""
    import surecost.progress as prog

    def no_build(*a, **k):
        raise AssertionError("the model was built before the property was parsed")

    monkeypatch.setattr(prog, "load_shown", no_build)
    code = main(["solve", FIG3, "--prop", "Rmin=? [F x = ]"])
    err = capsys.readouterr().err
    assert code == 2 and "--prop:1:15" in err and "Traceback" not in err, err
