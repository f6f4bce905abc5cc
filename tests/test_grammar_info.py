"""``surecost info``: text and JSON summaries; exit 2 with a positioned message on a broken model."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from surecost.cli import main

EXTERNAL = Path(__file__).resolve().parents[2] / "shared" / "benchmarks" / "external"
MAZE2 = EXTERNAL / "storm" / "maze2.prism"


def test_info_json_maze2(capsys):
    assert main(["info", str(MAZE2), "-c", "sl=0", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["states"], info["choices"], info["observations"]) == (15, 54, 8)
    assert info["actions"] == ["", "done", "east", "north", "south", "west"]
    assert info["labels"] == {"bad": 2, "deadlock": 0, "goal": 1, "init": 1}
    assert info["rewards"] == [None]
    assert info["reward_ranges"] == {"": {"min": "0", "max": "1/7"}}
    assert info["initial"] == ["s=-1,o=0"]
    assert info["warnings"] == []
    assert info["constants"] == {"sl": "0"}


def test_info_text_refuel(capsys):
    assert main(["info", str(EXTERNAL / "storm" / "refuel.prism"), "-c", "N=4"]) == 0
    out = capsys.readouterr().out
    assert "states:       63" in out and "choices:      141" in out and "observations: 30" in out
    assert '"costs" cost in [0, 3]' in out
    assert "warning:      1 deadlock state(s)" in out


def test_info_missing_constant_exits_2_with_position(capsys):
    assert main(["info", str(MAZE2)]) == 2
    err = capsys.readouterr().err
    assert "maze2.prism:33:14: constant sl has no value: give it with -c sl=..." in err, err
    assert "Traceback" not in err


def test_info_unknown_override_exits_2(capsys):
    assert main(["info", str(MAZE2), "-c", "sl=0,zz=1"]) == 2
    err = capsys.readouterr().err
    assert "error: -c: the model has no constant zz" in err  # once "-c: -c zz=...:"


def test_info_broken_model_subprocess(tmp_path):
    bad = tmp_path / "bad.prism"
    bad.write_text("pomdp\nobservables x endobservables\nmodule m\n  x : [0..1]\n"
                   "  [a] x=0 -> (x'=1);\nendmodule\n")
    r = subprocess.run([sys.executable, "-m", "surecost", "info", str(bad)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "bad.prism:4:13: syntax error: missing ';' at the end of line 4" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert r.stdout == ""


def test_info_unreadable_inputs_exit_2(tmp_path, capsys):
    assert main(["info", str(tmp_path)]) == 2
    assert "cannot read the file" in capsys.readouterr().err
    f = tmp_path / "bin.prism"
    f.write_bytes(b"pomdp\n\xff\n")
    assert main(["info", str(f)]) == 2
    assert "not a UTF-8 text file" in capsys.readouterr().err
    assert main(["info", str(tmp_path / "nope.prism")]) == 2
    assert "no such file" in capsys.readouterr().err
