"""``solve --method bounds --jobs N`` (symbolic/parallel.py): worker processes that search
for lower points and share them. The certificates must still verify, the bounds must
contain the optimum, a dying worker must not break the main process, and Ctrl-C must
leave certified bounds and no orphan process."""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import time
from fractions import Fraction as F
from pathlib import Path

import pytest

from surecost.symbolic.bounds import bounds

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_solve_core import grid  # noqa: E402
from test_bounds_core import _win  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MODELS = REPO / "models"
GRID = str(MODELS / "grid4x3.prism")
GRID_PROP = 'R{"unit"}min=? [F "goal"]'


def test_jobs2_certificate_verifies_and_contains_the_jobs1_bounds(tmp_path):
    """jobs=2 on grid4x3: the certificate VERIFIES, workers did send points that the main
    took, and the interval overlaps the jobs=1 one (both contain optCost)."""
    from surecost.cli import main

    p = grid()
    win = _win(p)
    r1 = bounds(p, win, F(1, 10**6), "mult", time_limit=2.5, closure=False)
    r2 = bounds(p, win, F(1, 10**6), "mult", time_limit=4, closure=False, jobs=2)
    assert r2.lower <= r2.upper and r1.lower <= r2.upper and r2.lower <= r1.upper
    ws = r2.stats["workers"]
    assert len(ws) == 1 and ws[0]["state"] in ("done", "stopped")
    assert ws[0]["trials"] > 0 and ws[0]["taken"] > 0
    assert not multiprocessing.active_children()
    cert = tmp_path / "g.json"
    code = main(["solve", GRID, "--prop", GRID_PROP, "--method", "bounds", "--jobs", "2",
                 "--epsilon", "0.000001", "--time-limit", "2.5", "--quiet",
                 "--cert", str(cert)])
    assert code == 3  # a time limit, with certified bounds
    assert main(["check", GRID, str(cert), "--quiet"]) == 0  # VERIFIED
    assert not multiprocessing.active_children()


def test_closed_model_jobs2_is_exact():
    """cheese_small: with the closure off the search itself must find bounds around the
    exact optimum (the closure's value)."""
    from surecost.grammar.loader import load_model
    from surecost.api import problem_of

    p = problem_of(load_model(str(MODELS / "cheese_small.prism"), None),
                   'R{"unit"}min=? [F "goal"]')
    win = _win(p)
    exact = bounds(p, win, F(1, 1000), "mult", time_limit=5)
    assert exact.lower == exact.upper
    r = bounds(p, win, F(1, 10**6), "mult", time_limit=2, closure=False, jobs=2)
    assert r.lower <= exact.lower <= r.upper


def test_a_killed_worker_does_not_break_the_main():
    p = grid()
    win = _win(p)
    killed = []

    def prog(step):
        if not killed:
            for c in multiprocessing.active_children():
                os.kill(c.pid, signal.SIGKILL)
                killed.append(c.pid)

    r = bounds(p, win, F(1, 10**6), "mult", time_limit=2.5, closure=False, jobs=2,
               progress=prog)
    assert killed
    assert r.lower <= r.upper and r.lower > F(37, 10)
    assert r.stats["workers"][0]["state"] == "dead"
    assert not multiprocessing.active_children()


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        txt = (task / "children").read_text().split()
        out += [int(t) for t in txt]
    return out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_exits_with_bounds_and_no_orphan(sig):
    """Ctrl-C, and SIGTERM (what `timeout` and batch schedulers send), print the bounds
    certified so far, exit 3 and leave no worker behind."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "surecost", "solve", GRID, "--prop", GRID_PROP,
         "--method", "bounds", "--jobs", "2", "--epsilon", "0.000001", "--time-limit", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=env)
    kids: list[int] = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30 and not kids:  # wait for the worker
        time.sleep(0.2)
        kids = _children(proc.pid)
    assert kids, "no worker process started"
    time.sleep(1.0)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 3, (out, err)
    assert "[" in out and "interrupted" in (out + err).lower(), (out, err)
    time.sleep(0.2)
    for k in kids:
        try:
            st = Path(f"/proc/{k}/stat").read_text().split()[2]
        except FileNotFoundError:
            continue
        assert st == "Z", f"worker {k} still running"


def test_jobs_needs_method_bounds():
    out = subprocess.run([sys.executable, "-m", "surecost", "solve", GRID, "--prop", GRID_PROP,
                          "--jobs", "2", "--max-k", "2"], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert "--jobs 2 needs --method bounds" in out.stderr and "Traceback" not in out.stderr
    out = subprocess.run([sys.executable, "-m", "surecost", "solve", GRID, "--prop", GRID_PROP,
                          "--method", "bounds", "--jobs", "0"], capture_output=True, text=True,
                         cwd=REPO)
    assert out.returncode == 2 and "positive integer" in out.stderr, out.stderr
