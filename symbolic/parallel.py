"""Parallel lower-bound search for ``solve --method bounds --jobs N`` (``bounds.bounds``).

With N > 1, stage 2 forks N − 1 worker processes once the search state exists. Each
inherits the ``_Search`` (copy on write) and does lower-only work: ``lower_trial`` from a
root drawn by its probability (its own rng seed) and a quarter of that time in ``sweep``
over the points it found itself, until the deadline or a stop message. The main process
does everything it does with N = 1 (HSVI, upper side, its own lower trials, the exact
checks, progress) and calls :meth:`Pool.exchange` between search iterations.

Exchange (about once a second, one Pipe per worker, strict alternation so two large
messages never block each other): the worker sends the points it added or raised since
its last message — per row of ``_PointRows.log``: (class z, local support indices, x on
them, value, witness hints) — and waits for nothing; the main adds them with ``_Lower.add``
(the hints translated to its own rows where it has the witness, so ``lowercert`` tries them
first, as for local points: without them the exact check of received points took ~3x as
long) and replies with its own new points (those
from other workers included, but none whose value is the one received from that worker:
no echo). The worker sends again only after the reply has arrived.

Soundness: every point is the float backup of a belief at the sender's L; the receiver's L
is at least as high (the union of points only raises the sawtooth), so the point is just as
valid there — and the main process's exact check (``lowercert``) re-checks every point
anyway, so nothing the workers send can make a certificate wrong.

Robustness: workers ignore SIGINT and die on SIGTERM (Ctrl-C, and SIGTERM to the CLI, go
to the main, which stops them and returns its best certified bounds), exit when their
parent is gone or the deadline passes, and a worker that dies or breaks its pipe is
dropped (the main goes on alone). :meth:`Pool.stop` drains
the last points, sends the stop message, waits a little, then terminates and joins.
"""

from __future__ import annotations

import os
import signal
import sys
import time

import numpy as np

EXCHANGE_S = 1.0  # seconds between a worker's messages
STOP_WAIT_S = 2.0  # how long stop() waits for a worker's last message before terminate()


class Link:
    """One side's bookkeeping of one peer: the values received per row (no echo), and the
    row numbers of the points that came from the peer, both ways (to translate the
    witness hints of ``_Lower.hint``, which are row numbers of the sender's L)."""

    __slots__ = ("recv", "mine_of", "peer_of", "sent", "n0")

    def __init__(self, L):
        self.recv: dict = {}  # (z, local row) -> value received from the peer
        self.mine_of: dict = {}  # (z, peer's row) -> local row
        self.peer_of: dict = {}  # (z, local row) -> peer's row
        self.sent = {z: pr.nlog for z, pr in L.pts.items()}  # log positions sent so far
        self.n0 = {z: pr.n for z, pr in L.pts.items()}  # rows from before the fork: shared


def collect(L, link: Link) -> list:
    """The points of ``L`` added or raised since the last send to ``link``'s peer, as
    (z, row, idx, x[idx], v, hint), leaving out rows whose value is the one received from
    that peer. In ``hint`` a witness row j of ours is j, a row that came from the peer is
    −1 − (the peer's row number), and ``bounds.FIB_HINT`` (None) stays None."""
    out = []
    peer_of = link.peer_of
    for z, pr in L.pts.items():
        k = link.sent.get(z, 0)
        if pr.nlog <= k:
            continue
        rows = np.unique(pr.log[k:pr.nlog])
        link.sent[z] = pr.nlog
        vals = L.value[z]
        for r in rows.tolist():
            v = vals[r]
            if link.recv.get((z, r)) == v:
                continue
            u, x = L.beliefs[z][r]
            idx = np.flatnonzero(x > 0)
            h = L.hint[z][r]
            if h:
                h = {key: (-1 - peer_of[(key[1], j)]) if (key[1], j) in peer_of else j
                     for key, j in h.items()}
            out.append((z, r, idx, x[idx], v, h))
    return out


def take(search, pts: list, link: Link) -> int:
    """Add the received points to ``search.L`` (with their witness hints translated to
    our rows; a witness we cannot place is left out: ``lowercert`` then searches), and
    note them in ``link``. Returns how many changed L."""
    from .bounds import _Belief

    L, m = search.L, search.m
    changed = []
    for z, rs, idx, xs, v, h in pts:
        u, idx = m.support(z, np.asarray(idx, dtype=np.int64))
        x = np.zeros(len(m.cls[z]))
        x[idx] = xs
        rows = L.rows
        b = _Belief(z, u, x, idx)
        L.add(b, float(v), None)
        row = L.index[L.key(b)]
        link.mine_of[(z, rs)] = row
        link.peer_of[(z, row)] = rs
        if L.rows != rows:
            link.recv[(z, row)] = L.value[z][row]
            changed.append((z, row, h))
    for z, row, h in changed:  # after the whole message: its own rows can be witnesses
        if h:
            got = {}
            for key, j in h.items():
                if j is None:  # bounds.FIB_HINT: L_FIB won there (no row to translate)
                    got[key] = j
                    continue
                j = -1 - j if j < 0 else (j if j < link.n0[key[1]]
                                          else link.mine_of.get((key[1], j)))
                if j is not None:
                    got[key] = j
            L.hint[z][row] = got or None
    return len(changed)


def _worker(search, conn, wid: int, deadline, cache_bytes: int, ppid: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # the CLI's SIGTERM-as-Ctrl-C is the main's
    search.m.SUCC_CACHE_BYTES = cache_bytes
    search.rng = np.random.default_rng(1000 + wid)
    search.deadline = deadline
    search.lower_trials = 0
    search.t_low = search.t_sweep = 0.0
    search.stored = []  # sweeps: this worker's own points (the main sweeps its own)
    search.sweep_at = 0
    L = search.L
    link = Link(L)  # the main has all points up to now
    st = {"trials": 0, "sent": 0, "received": 0, "taken": 0}
    awaiting = False
    last = time.monotonic()

    def stats():
        st["trials"] = search.lower_trials
        st["points"] = L.count
        st["cpu"] = round(time.process_time(), 2)
        return dict(st)

    try:
        while True:
            now = time.monotonic()
            if (deadline is not None and now > deadline) or os.getppid() != ppid:
                break
            if conn.poll(0):
                msg = conn.recv()
                if msg is None:
                    break
                st["received"] += len(msg)
                st["taken"] += take(search, msg, link)
                awaiting = False
            if not awaiting and now - last >= EXCHANGE_S:
                pts = collect(L, link)
                st["sent"] += len(pts)
                conn.send(("pts", pts, stats()))
                awaiting = True
                last = now
            rb = search.sample_root()
            c0 = time.process_time()
            search.lower_trial(rb)
            c1 = time.process_time()
            search.t_low += c1 - c0
            if search.t_sweep < 0.25 * search.t_low:
                search.sweep(time.monotonic() + 0.5)
                search.t_sweep += time.process_time() - c1
        pts = collect(L, link)
        st["sent"] += len(pts)
        conn.send(("end", pts, stats()))
    except (EOFError, OSError):
        pass
    finally:
        try:
            conn.close()
        except OSError:
            pass


class Pool:
    """The main process's side: N − 1 workers forked from the current search state."""

    def __init__(self, search, jobs: int, deadline):
        import multiprocessing as mp

        from .bounds import _Model

        ctx = mp.get_context("fork")
        self.search = search
        self.cpu = 0.0  # the main's CPU seconds in exchange()
        share = max(1, _Model.SUCC_CACHE_BYTES // jobs)
        search.m.SUCC_CACHE_BYTES = share
        self.workers = []  # state: live, done (sent its last message), dead, stopped
        sys.stdout.flush()  # (a forked child would flush the parent's buffered output again)
        sys.stderr.flush()
        try:
            for wid in range(1, jobs):
                self._start(ctx, wid, deadline, share)
        except BaseException:
            self.close()  # the ones already started
            raise

    def _start(self, ctx, wid: int, deadline, share: int) -> None:
        L = self.search.L
        a, b = ctx.Pipe(duplex=True)
        p = ctx.Process(target=_worker, args=(self.search, b, wid, deadline, share,
                                              os.getpid()), daemon=True)
        try:
            p.start()
        finally:
            b.close()
        self.workers.append({"proc": p, "conn": a, "link": Link(L), "stats": {},
                             "state": "live", "received": 0, "taken": 0})

    def _handle(self, w, msg, reply: bool) -> None:
        kind, pts, st = msg
        w["stats"] = st
        w["received"] += len(pts)
        w["taken"] += take(self.search, pts, w["link"])
        if kind == "end":
            w["state"] = "done"
        elif reply:
            w["conn"].send(collect(self.search.L, w["link"]))

    def exchange(self) -> None:
        """Take the workers' waiting messages and reply to each with the main's new points."""
        c0 = time.process_time()
        try:
            self._exchange()
        finally:
            self.cpu += time.process_time() - c0

    def _exchange(self) -> None:
        for w in self.workers:
            if w["state"] != "live":
                continue
            try:
                while w["state"] == "live" and w["conn"].poll(0):
                    self._handle(w, w["conn"].recv(), True)
            except (EOFError, OSError, ValueError):
                w["state"] = "dead"
            if w["state"] == "live" and not w["proc"].is_alive():
                w["state"] = "dead"

    def stop(self, wait: float = STOP_WAIT_S) -> None:
        """Drain the workers' last points, stop them, join (terminate after ``wait`` s)."""
        for w in self.workers:
            if w["state"] == "live":
                try:
                    w["conn"].send(None)
                except (OSError, ValueError):
                    w["state"] = "dead"
        end = time.monotonic() + wait
        for w in self.workers:
            try:
                while w["state"] == "live":
                    left = end - time.monotonic()
                    if left <= 0 or not w["conn"].poll(left):
                        break
                    self._handle(w, w["conn"].recv(), False)
            except (EOFError, OSError, ValueError):
                w["state"] = "dead"
        self.close()

    def close(self) -> None:
        """Terminate and join every worker (no message exchange)."""
        for w in self.workers:
            p = w["proc"]
            p.join(0.2 if w["state"] == "done" else 0)
            if p.is_alive():
                p.terminate()
                p.join(1.0)
            if p.is_alive():
                p.kill()
                p.join(1.0)
            try:
                w["conn"].close()
            except OSError:
                pass
            if w["state"] == "live":
                w["state"] = "stopped"

    def stats(self) -> list:
        """Per worker: its state, lower trials, points (its L), points it sent / the main
        took (changed the main's L), points it got from the main, its CPU seconds."""
        return [{"state": w["state"], "trials": w["stats"].get("trials"),
                 "points": w["stats"].get("points"), "sent": w["received"],
                 "taken": w["taken"], "got": w["stats"].get("received"),
                 "cpu": w["stats"].get("cpu"), "main_exchange_cpu": round(self.cpu, 2)}
                for w in self.workers]
