"""Run every command of docs/teaching.md and compare with the output shown there.

``console`` blocks: lines ``$ CMD`` are run with bash (stdout and stderr together) in one
scratch folder that holds a link to the project's ``models/``; the lines up to the next
``$`` are the expected output. A ``python`` block followed by a ``text`` block is run
with this interpreter and compared likewise. Timings (``0.250s``) are not compared.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path


REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "teaching.md"
FENCE = re.compile(r"^```(\w*)\n(.*?)^```\n", re.M | re.S)
TIME = re.compile(r"\b\d+\.\d+s\b")


def _steps() -> list[tuple[str, str, str]]:
    """Return (kind, code, expected output) in document order."""
    blocks = FENCE.findall(DOC.read_text())
    out = []
    for i, (lang, body) in enumerate(blocks):
        if lang == "console":
            cmd, expect = None, []
            for line in body.splitlines():
                if line.startswith("$ "):
                    if cmd is not None:
                        out.append(("sh", cmd, "\n".join(expect)))
                    cmd, expect = line[2:], []
                else:
                    expect.append(line)
            if cmd is not None:
                out.append(("sh", cmd, "\n".join(expect)))
        elif lang == "python":
            nxt = blocks[i + 1] if i + 1 < len(blocks) else ("", "")
            assert nxt[0] == "text", "a python block must be followed by its text output"
            out.append(("py", body, nxt[1].rstrip("\n")))
    return out


def _norm(text: str) -> str:
    return TIME.sub("<t>s", text.rstrip("\n"))


def test_doc_has_the_walkthrough():
    kinds = [k for k, _, _ in _steps()]
    assert kinds.count("sh") == 21 and kinds.count("py") == 1, kinds


def test_doc_commands_print_what_the_doc_shows(tmp_path):
    (tmp_path / "models").symlink_to(REPO / "models")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    wrapper = bin_dir / "surecost"
    wrapper.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m surecost "$@"\n')
    wrapper.chmod(0o755)
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}")
    for kind, code, want in _steps():
        if kind == "sh":
            r = subprocess.run(["bash", "-c", code], cwd=tmp_path, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               timeout=120)
        else:
            r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               timeout=120)
        assert _norm(r.stdout) == _norm(want), (code, r.stdout, want)
