"""Check the state-level evidence ``state_win`` of a winning certificate, exactly, by replay.

A certificate may decide Win on states instead of listing belief supports (the solver's
``symbolic/statewin.py``). The block names a set W of states with two ranks each, the
removal round of every other state, and a set of actions A(z) per observation of W:

    "state_win": {"winning": [[state, mdp_rank, tau_rank], ...],
                  "removed": [[state, round], ...],
                  "actions": [[state, [action, ...]], ...]}    (state: a state of obs z)

Obligations (integers and sets only, no search):

* ``state_win-losing``: every model state is in W or removed, not both. A state removed
  in round i is no target, and every action whose successors all lie in
  W_i = W ∪ {rounds ≥ i} keeps it among the round-i states. By induction no removed state
  is almost-sure winning even with full observation (the almost-sure winning states
  are closed under the actions of a winning strategy; a round-i trap never meets T), so
  a belief support holding a removed state is losing: Win ⊆ {U ⊆ W}.
* ``state_win-mdp``: the MDP ranks decrease along some action that keeps post(s,a) ⊆ W
  (0 exactly on T): W is almost-sure winning in the fully observable MDP (consistency
  of the two parts; the next obligation is the one the Win claim rests on).
* ``state_win-strategy``: A(z) ≠ ∅ for every observation z of W; every a ∈ A(z) is enabled
  and keeps post(s,a) ⊆ W for every s ∈ W with O(s) = z; the τ-ranks are 0 exactly on T and
  every other state of W has an a ∈ A(O(s)) and t ∈ post(s,a) of smaller rank. Then the
  observation-based memoryless τ (uniform on A(z)) induces a finite chain closed on W in
  which every state has a path to T, so it reaches T almost surely (Markov chain
  Property 1) from every belief whose support is ⊆ W: {U ⊆ W} ⊆ Win.
* ``state_win-supports``: each listed support is claimed winning iff U ⊆ W, and a winning
  one lists Allow(U) = {a | post(U,a) ⊆ W}: a successor support is winning iff it is ⊆ W,
  and all of them are iff post(U,a) ⊆ W (definition of Allow, paper §4.2).

In a ``bounds`` certificate the block goes with ``subsolution``/``fsc`` only. The
sub-solution checks (``checker/bounds.py``) then take A(V) = {a enabled in V | post(V, a)
⊆ W} for V ⊆ W and ∅ otherwise (``sw_allow``): it contains Allow(V) because Win ⊆ {U ⊆ W}
(first obligation: a successor support of an allowed action is winning, so inside W), and
it shrinks as V grows — the two properties the sub-solution argument needs
(docs/certificate.md, *State-level Win*).

Reference: paper §4.2 (Win, Allow); solver side ``symbolic/statewin.py``.
"""

from __future__ import annotations

from .errors import Failed

NAMES = ["state_win-losing", "state_win-mdp", "state_win-strategy", "state_win-supports"]


class StateWinMixin:
    """Obligations for the ``state_win`` block (mixed into the checker)."""

    def _post(self, s: int, a: int) -> list[int]:
        return [t for t, _ in self.problem.succ[s][a]]

    def ob_state_win_losing(self):
        """Every state is in W or removed; round-i states form a trap under W_i-safe actions."""
        p, blk = self.problem, self.cert["state_win"]
        self.sw_mdp, self.sw_tau, self.sw_round = {}, {}, {}
        for j, r_mdp, r_tau in blk["winning"]:
            s = self.st[j]
            if s in self.sw_mdp:
                raise Failed(f"state ({self.sname(s)}) listed twice in state_win.winning")
            self.sw_mdp[s], self.sw_tau[s] = r_mdp, r_tau
        for j, rnd in blk["removed"]:
            s = self.st[j]
            if s in self.sw_mdp or s in self.sw_round:
                raise Failed(f"state ({self.sname(s)}) listed twice in state_win")
            self.sw_round[s] = rnd
        missing = [s for s in range(p.n_states) if s not in self.sw_mdp and s not in self.sw_round]
        if missing:
            raise Failed(f"state ({self.sname(missing[0])}) is neither winning nor removed")
        self.sw_w = frozenset(self.sw_mdp)
        self.sw_safe_of: dict[tuple[int, int], bool] = {}
        big = max(self.sw_round.values(), default=0) + 1
        level = {s: self.sw_round.get(s, big) for s in range(p.n_states)}
        for s, i in self.sw_round.items():
            if s in self.target:
                raise Failed(f"removed state ({self.sname(s)}) is a target")
            for a in self.enabled[s]:
                post = self._post(s, a)
                if all(level[t] >= i for t in post) and any(level[t] != i for t in post):
                    t = next(t for t in post if level[t] != i)
                    raise Failed(f"round {i}: [{p.actions[a]}] stays in W_{i} but leads from "
                                 f"({self.sname(s)}) to ({self.sname(t)}), outside the trap")

    def ob_state_win_mdp(self):
        """MDP ranks: 0 on T; else some action inside W reaches a smaller rank."""
        w, rank = self.sw_w, self.sw_mdp
        for s, r in rank.items():
            if (s in self.target) != (r == 0):
                raise Failed(f"state ({self.sname(s)}) has MDP rank {r}")
            if r and not any(all(t in w for t in post) and any(rank[t] < r for t in post)
                             for post in (self._post(s, a) for a in self.enabled[s])):
                raise Failed(f"no action inside W lowers the MDP rank {r} of ({self.sname(s)})")

    def ob_state_win_strategy(self):
        """A(z) is safe for all of W ∩ O⁻¹(z) and τ-ranks decrease along A: τ wins on W."""
        p, w, rank = self.problem, self.sw_w, self.sw_tau
        acts: dict[int, set[int]] = {}
        for j, names in self.cert["state_win"]["actions"]:
            z = p.obs[self.st[j]]
            if z in acts:
                raise Failed(f"observation {p.obs_names[z]} has two action sets")
            got = set()
            for name in names:
                if name not in self.act_id:
                    raise Failed(f"unknown action [{name}]")
                got.add(self.act_id[name])
            acts[z] = got
        for s in sorted(w):
            az = acts.get(p.obs[s])
            if not az:
                raise Failed(f"no action set for the observation of ({self.sname(s)})")
            for a in az:
                if a not in self.enabled[s]:
                    raise Failed(f"[{p.actions[a]}] is not enabled in ({self.sname(s)})")
                if not all(t in w for t in self._post(s, a)):
                    raise Failed(f"[{p.actions[a]}] leaves W from ({self.sname(s)})")
            r = rank[s]
            if (s in self.target) != (r == 0):
                raise Failed(f"state ({self.sname(s)}) has τ-rank {r}")
            if r and not any(rank[t] < r for a in az for t in self._post(s, a)):
                raise Failed(f"no action of A(z) lowers the τ-rank {r} of ({self.sname(s)})")

    def ob_state_win_supports(self):
        """Listed supports: winning iff ⊆ W; Allow(U) = {a | post(U, a) ⊆ W} ≠ ∅."""
        w = self.sw_w
        self.allow: dict[int, tuple[int, ...]] = {}  # (bounds obligations read it)
        for u, entry in enumerate(self.cert["supports"]):
            sts = self.sup[u]
            if entry["win"] != (sts <= w):
                raise Failed(f"{self.uname(u)}: claimed win={entry['win']}, but it is "
                             f"{'' if sts <= w else 'not '}inside W")
            if not entry["win"]:
                continue
            want = {a for a in self.enabled[next(iter(sts))]
                    if all(t in w for s in sts for t in self._post(s, a))}
            got = {self.act_id.get(name, -1) for name in entry["allow"]}
            if got != want or len(got) != len(entry["allow"]) or not got:
                raise Failed(f"{self.uname(u)}: Allow is {sorted(self._an(want))}, "
                             f"certificate says {sorted(entry['allow'])}")
            self.allow[u] = tuple(sorted(got))

    def sw_safe(self, s: int, a: int) -> bool:
        """Whether post(s, a) ⊆ W (cached; W from ``state_win-losing``)."""
        key = (s, a)
        got = self.sw_safe_of.get(key)
        if got is None:
            got = self.sw_safe_of[key] = all(t in self.sw_w for t in self._post(s, a))
        return got

    def sw_allow(self, sup: frozenset) -> tuple[int, ...]:
        """A(V) of the sub-solution check on a state-level Win (docs/certificate.md):
        {a enabled in V | post(V, a) ⊆ W} for V ⊆ W, else ∅ (V holds a removed state, so
        it is losing: ``state_win-losing``)."""
        if not sup <= self.sw_w:
            return ()
        en = set.intersection(*(set(self.enabled[s]) for s in sup))
        return tuple(a for a in sorted(en) if all(self.sw_safe(s, a) for s in sup))
