"""Storm's explicit format (DRN, ``storm --exportbuild model.drn``), read exactly.

A DRN file is a header and a list of states::

    // comments
    @type: POMDP                      (or MDP: fully observable)
    @value_type: double               (or rational; intervals and parameters are refused)
    @parameters
                                      (the next line: must be empty)
    @reward_models
    steps cost                        (reward column names; unnamed: rew0, rew1, …)
    @nr_states
    15
    @nr_choices
    54
    @model
    state 0 {6} [0, 1] init goal      (id, observation class, state rewards, labels)
        action east [1, 0]            (action name, action rewards)
            2 : 0.5                   (successor : probability)
            3 : 1/2

What a DRN file means here (the same as in Storm, with surecost's exactness):

* **Values** are read exactly as written (``0.07692307692`` is that decimal, ``1/13`` that
  fraction). A choice whose probabilities sum to 1 only within ``TOLERANCE`` (Storm exports
  doubles rounded to ~10 digits, so ``13 × 0.07692307692 ≠ 1``) is *normalised exactly*
  (each entry divided by the exact sum) and a warning reports how many and the largest
  deviation; a larger deviation is an error at the choice's line.
* **States** are ``0 … n−1`` in file order (ids must be in order without gaps, as Storm
  requires); the variable ``s`` is the id, so a property can say ``F s=14``.
* **Observations** are the ``{k}`` classes (``@type: MDP``: every state its own). States of
  one class must offer the same action names, and all initial states must share one class
  (as for PRISM models, DESIGN §3). A name used twice in one state (Storm's
  ``__NOLABEL__`` for unlabelled choices) is numbered by position: ``__NOLABEL__``,
  ``__NOLABEL__#2``, …
* **Labels** are the words after the rewards (``"quoted labels"`` may contain spaces);
  ``init`` marks the initial states, which get the uniform distribution.
* **Rewards**: column i of the state rewards and of the action rewards form reward
  structure i, named by ``@reward_models`` or ``rew<i>`` (Storm's names); the cost of
  choosing ``a`` in ``s`` is the state reward of ``s`` plus the action reward.
* A state without actions gets a self-loop with the unlabelled action and the label
  ``"deadlock"`` (the PRISM-language rule), with a warning.

Every error names ``file:line:column`` with the line and a caret.
"""

from __future__ import annotations

import re
from fractions import Fraction
from pathlib import Path

from .cassandra import TOLERANCE, read_text  # rows summing to 1 within it: as for Cassandra
from .errors import ModelError
from .explicit import ExplicitPOMDP, RewardStructure, Variable
from .parser import caret_context

_ZERO, _ONE = Fraction(0), Fraction(1)
_LABEL = re.compile(r'"([^"]+)"|(\S+)')
_KINDS = {"pomdp": "pomdp", "mdp": "mdp"}


def looks_like_drn(text: str) -> bool:
    """True when the first line that is neither blank nor a ``//`` comment is ``@type:``."""
    for line in text.split("\n", 200)[:200]:
        s = line.strip()
        if s and not s.startswith("//"):
            return s.startswith("@type:")
    return False


class _Lines:
    """The file's lines with their numbers, for errors with a caret."""

    def __init__(self, text: str, source: str):
        self.text, self.source = text, source
        self.lines = text.split("\n")
        self.i = 0  # index of the next line

    def error(self, msg: str, line: int, column: int = 1) -> ModelError:
        return ModelError(msg, self.source, line, column,
                          caret_context(self.text, line, column) or None)

    def next(self):
        """Return (line number, raw line) of the next line that is not blank or a comment."""
        while self.i < len(self.lines):
            raw = self.lines[self.i].rstrip("\r")
            self.i += 1
            if raw.strip() and not raw.lstrip().startswith("//"):
                return self.i, raw
        return None

    def raw_next(self):
        """Return (line number, raw line) of the very next line (blank allowed), or None."""
        if self.i >= len(self.lines):
            return None
        self.i += 1
        return self.i, self.lines[self.i - 1].rstrip("\r")


def _number(L: _Lines, text: str, line: int, col: int, what: str) -> Fraction:
    t = text.strip()
    try:
        return Fraction(t)
    except (ValueError, ZeroDivisionError):
        if t.startswith("$"):
            raise L.error(f"placeholder {t} in {what}: DRN placeholders are not supported",
                          line, col) from None
        raise L.error(f"{what}: expected a number (decimal or p/q), got {t!r}",
                      line, col) from None


def _count(L: _Lines, what: str) -> int:
    got = L.next()
    if got is None:
        raise L.error(f"the file ends after @{what}", len(L.lines))
    n, raw = got
    try:
        v = int(raw.strip())
    except ValueError:
        raise L.error(f"@{what}: expected a number, got {raw.strip()!r}", n,
                      len(raw) - len(raw.lstrip()) + 1) from None
    if v < 0:
        raise L.error(f"@{what} must not be negative", n)
    return v


def _header(L: _Lines) -> dict:
    head: dict = {"rewards": [], "states": None, "choices": None, "kind": None}
    while True:
        got = L.next()
        if got is None:
            raise L.error("the file ends before @model", len(L.lines))
        n, raw = got
        line = raw.strip()
        if line.startswith("@type:"):
            t = line[6:].strip()
            kind = _KINDS.get(t.lower())
            if kind is None:
                raise L.error(f"model type {t}: surecost reads POMDP (and MDP, fully "
                              "observable) DRN files", n,
                              raw.index(t, raw.index("@type:") + 6) + 1)
            head["kind"] = kind
        elif line.startswith("@value_type:"):
            t = line[12:].strip()
            if t not in ("double", "rational"):
                raise L.error(f"value type {t}: surecost reads exact numbers (double or "
                              "rational), not intervals or parameters", n,
                              raw.index(t, raw.index("@value_type:") + 12) + 1)
        elif line == "@parameters":
            nxt = L.raw_next()
            if nxt is not None and nxt[1].strip() and not nxt[1].strip().startswith("@"):
                raise L.error(f"parametric model (parameters {nxt[1].strip()}): surecost "
                              "needs numbers", nxt[0])
            if nxt is not None and nxt[1].strip().startswith("@"):
                L.i -= 1  # an empty parameter list written without its blank line
        elif line == "@placeholders":
            raise L.error("DRN placeholders ($name) are not supported", n)
        elif line == "@reward_models":
            nxt = L.raw_next()
            if nxt is not None and nxt[1].strip().startswith("@"):
                L.i -= 1
            elif nxt is not None:
                head["rewards"] = nxt[1].split()
        elif line == "@nr_states":
            head["states"] = _count(L, "nr_states")
            head["states_line"] = L.i
        elif line == "@nr_choices":
            head["choices"] = _count(L, "nr_choices")
            head["choices_line"] = L.i
        elif line == "@model":
            if head["kind"] is None:
                raise L.error("@model before @type: the model type must come first", n)
            if head["states"] is None:
                raise L.error("@model before @nr_states", n)
            return head
        else:
            col = len(raw) - len(raw.lstrip()) + 1
            raise L.error(f"unexpected line {line!r} in the DRN header (expected @type, "
                          "@value_type, @parameters, @reward_models, @nr_states, "
                          "@nr_choices or @model)", n, col)


def _rewards(L: _Lines, rest: str, n: int, col: int, what: str) -> tuple[list, str, int]:
    """Parse ``[r0, r1, …]`` at the start of ``rest``; return (values, what follows, col)."""
    end = rest.find("]")
    if end < 0:
        raise L.error(f"{what}: ']' missing", n, col)
    vals = []
    off = col + 1
    for part in rest[1:end].split(","):
        vals.append(_number(L, part, n, off, what))  # negative: refused by make_problem
        off += len(part) + 1
    after = rest[end + 1:]
    return vals, after.lstrip(), col + end + 1 + (len(after) - len(after.lstrip()))


def parse_drn(text: str, source: str = "<input>") -> ExplicitPOMDP:
    """Read a DRN file exactly into an :class:`ExplicitPOMDP` (see the module docstring)."""
    L = _Lines(text, source)
    head = _header(L)
    N = head["states"]
    kind = head["kind"]
    obs: list[int | None] = []
    labels: dict[str, set[int]] = {}
    srew: list[list[Fraction]] = []
    choices: list[list] = []  # per state: [name, rewards, {succ: p}, line]
    where: list[int] = []  # line of each state
    cur = None
    total_choices = 0
    while True:
        got = L.next()
        if got is None:
            break
        n, raw = got
        body = raw.lstrip()
        col = len(raw) - len(body) + 1
        if body.startswith("state ") or body == "state":
            parts = body[6:]
            m = re.match(r"\s*(\S+)", parts)
            if not m:
                raise L.error("state without an id", n, col)
            try:
                sid = int(m.group(1))
            except ValueError:
                raise L.error(f"state id {m.group(1)!r} is not a number", n,
                              col + 6 + m.start(1)) from None
            if sid != len(obs):
                raise L.error(f"state ids must be in order without gaps: expected "
                              f"{len(obs)}, got {sid}", n, col + 6 + m.start(1))
            if sid >= N:
                raise L.error(f"more states than @nr_states = {N}", n, col)
            rest = parts[m.end():].lstrip()
            c = col + 6 + m.end() + (len(parts[m.end():]) - len(rest))
            z = None
            if rest.startswith("{"):
                end = rest.find("}")
                if end < 0:
                    raise L.error("'}' missing after the observation", n, c)
                try:
                    z = int(rest[1:end])
                except ValueError:
                    raise L.error(f"observation {rest[1:end]!r} is not a number", n,
                                  c + 1) from None
                after = rest[end + 1:]
                rest = after.lstrip()
                c += end + 1 + len(after) - len(rest)
            elif kind == "pomdp":
                raise L.error(f"state {sid} has no observation {{k}} (a POMDP gives every "
                              "state one)", n, c)
            rw: list[Fraction] = []
            if rest.startswith("["):
                rw, rest, c = _rewards(L, rest, n, c, f"the rewards of state {sid}")
            for mm in _LABEL.finditer(rest):
                labels.setdefault(mm.group(1) or mm.group(2), set()).add(sid)
            obs.append(z)
            srew.append(rw)
            choices.append([])
            where.append(n)
            cur = sid
        elif body.startswith("action ") or body == "action":
            if cur is None:
                raise L.error("an action before the first state", n, col)
            parts = body[7:]
            m = re.match(r"\s*(\S+)", parts)
            if not m:
                raise L.error("action without a name", n, col)
            name = m.group(1)
            rest = parts[m.end():].lstrip()
            c = col + 7 + m.end() + (len(parts[m.end():]) - len(rest))
            rw = []
            if rest.startswith("["):
                rw, rest, c = _rewards(L, rest, n, c,
                                       f"the rewards of action {name} in state {cur}")
            if rest:
                raise L.error(f"unexpected text {rest!r} after the action", n, c)
            choices[cur].append([name, rw, {}, (n, col)])
            total_choices += 1
        else:
            if cur is None or not choices[cur]:
                raise L.error("a transition before any action (expected 'state', "
                              "'action' or 'successor : probability')", n, col)
            left, colon, right = body.partition(":")
            if not colon:
                raise L.error("expected 'successor : probability'", n, col)
            try:
                t = int(left)
            except ValueError:
                raise L.error(f"successor {left.strip()!r} is not a state id", n, col) from None
            if not 0 <= t < N:
                raise L.error(f"successor {t} is not a state (0..{N - 1})", n, col)
            p = _number(L, right, n, col + len(left) + 1 + (len(right) - len(right.lstrip())),
                        "a probability")
            if p < 0:
                raise L.error(f"negative probability {p}", n, col + len(left) + 2)
            dist = choices[cur][-1][2]
            dist[t] = dist.get(t, _ZERO) + p
    if len(obs) != N:
        raise L.error(f"@nr_states says {N} states, the file has {len(obs)}",
                      head["states_line"])
    if head["choices"] is not None and head["choices"] != total_choices:
        raise L.error(f"@nr_choices says {head['choices']} choices, the file has "
                      f"{total_choices}", head["choices_line"])
    return _build(L, head, kind, obs, labels, srew, choices, where)


def _build(L, head, kind, obs, labels, srew, choices, where) -> ExplicitPOMDP:
    N = len(obs)
    warnings: list[str] = []
    fixed, worst = 0, (_ZERO, "")
    names: list[str] = []
    index: dict[str, int] = {}
    transitions = []
    arew: list[dict[int, list]] = []
    deadlocks = []
    for s in range(N):
        seen: dict[str, int] = {}
        acts: dict[int, tuple] = {}
        rws: dict[int, list] = {}
        if not choices[s]:
            deadlocks.append(s)
            choices[s] = [["", [], {s: _ONE}, (where[s], 1)]]
        for name, rw, dist, n in choices[s]:
            k = seen[name] = seen.get(name, 0) + 1
            label = name if k == 1 else f"{name}#{k}"
            total = sum(dist.values(), _ZERO)
            if total != 1:
                dev = abs(total - 1)
                if total == 0 or dev > TOLERANCE:
                    raise L.error(f"the probabilities of action {name} in state {s} sum to "
                                  f"{float(total):.9g}, not 1 (tolerance "
                                  f"{float(TOLERANCE):g})", *n)
                dist = {t: p / total for t, p in dist.items()}
                fixed += 1
                if dev > worst[0]:
                    worst = (dev, f"action {name} of state {s} (line {n[0]})")
            a = index.get(label)
            if a is None:
                a = index[label] = len(names)
                names.append(label)
            acts[a] = tuple(sorted((t, p) for t, p in dist.items() if p))
            rws[a] = rw
        transitions.append(acts)
        arew.append(rws)
    if fixed:
        warnings.append(f"normalised {fixed} choice(s) whose probabilities summed to 1 only "
                        f"within {float(TOLERANCE):g}; largest deviation {float(worst[0]):.3g}"
                        f" in {worst[1]}")
    if deadlocks:
        labels.setdefault("deadlock", set()).update(deadlocks)
        warnings.append(f"{len(deadlocks)} state(s) without actions (e.g. state "
                        f"{deadlocks[0]}) got a self-loop and the label \"deadlock\"")
    # observations: the {k} classes (MDP: each state its own)
    if kind == "mdp":
        observations = tuple(range(N))
        obs_names = tuple(f"s={s}" for s in range(N))
    else:
        ids: dict[int, int] = {}
        observations = tuple(ids.setdefault(z, len(ids)) for z in obs)
        obs_names = tuple(str(z) for z in ids)
        first: dict[int, int] = {}
        for s, z in enumerate(observations):
            t = first.setdefault(z, s)
            if set(transitions[t]) != set(transitions[s]):
                def show(x):
                    return "{" + ", ".join(names[a] for a in sorted(x)) + "}"
                raise L.error(
                    f"states {t} and {s} share the observation {{{obs_names[z]}}} but offer "
                    f"different actions, {show(transitions[t])} and {show(transitions[s])}: "
                    "a strategy could tell them apart", where[s])
    init = sorted(labels.get("init", ()))
    if not init:
        raise ModelError('no initial state: no state has the label "init"', L.source)
    if len({observations[s] for s in init}) > 1:
        s1, s2 = init[0], next(s for s in init if observations[s] != observations[init[0]])
        raise L.error(f"the initial states {s1} and {s2} have different observations; all "
                      "initial states must look alike (add an initial step that chooses "
                      "among them)", where[s2])
    p0 = Fraction(1, len(init))
    # reward structures: column i of state and action rewards
    width = max([len(r) for r in srew] + [len(r) for rw in arew for r in rw.values()] + [0])
    rewards = []
    for i in range(width):
        name = head["rewards"][i] if i < len(head["rewards"]) else f"rew{i}"
        state = tuple(r[i] if i < len(r) else _ZERO for r in srew)
        action = tuple({a: r[i] for a, r in rw.items() if i < len(r) and r[i]} for rw in arew)
        rewards.append(RewardStructure(name, state, action))
    return ExplicitPOMDP(
        kind=kind,
        source=L.source,
        variables=(Variable("s", 0, max(N - 1, 0)),),
        valuations=tuple((s,) for s in range(N)),
        actions=tuple(names),
        transitions=tuple(transitions),
        observations=observations,
        observation_names=obs_names,
        initial=tuple((s, p0) for s in init),
        labels={k: frozenset(v) for k, v in labels.items()},
        rewards=tuple(rewards),
        warnings=tuple(warnings),
    )


def load_drn(path: str | Path, constants=None) -> ExplicitPOMDP:
    """Read the DRN file at ``path`` (``.gz`` allowed)."""
    if constants:
        raise ModelError(f"a DRN file has no constants to set ({', '.join(constants)})", "-c")
    return parse_drn(read_text(path), str(path))
