"""The explicit POMDP (the language semantics) and the analysis problem built from it.

Two layers, both exact (``Fraction`` everywhere):

* :class:`ExplicitPOMDP` is what a model file *means*: reachable states with their
  variable valuations, per-state action distributions, observations, labels, reward
  structures and the initial distribution. PRISM files (``semantics.py``) and Cassandra
  files (``cassandra.py``) both produce it; ``surecost info`` prints it.
* :class:`Problem` is what the solver and the checker work on: one property fixed, the
  target ``T`` and avoid set made absorbing with cost 0, costs ``c(s, a)`` taken from a
  reward structure, and the *target refinement* of DESIGN §1 — every state gets the
  observation ``(O(s), s in T)`` so that "belief support ⊆ T" is an exact target test.

Both the solver (``symbolic/``) and the independent checker (``checker/``) build the
:class:`Problem` through :func:`make_problem`, so the two agree on what was asked.
"""

from __future__ import annotations

import gc
from contextlib import contextmanager
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Mapping

from .errors import ModelError

Dist = tuple[tuple[int, Fraction], ...]
"""A sparse distribution: ``((state, probability), ...)`` sorted by state, no zeros."""


@dataclass(frozen=True)
class Variable:
    """A bounded model variable; booleans are ``lo=0, hi=1, is_bool=True``."""

    name: str
    lo: int
    hi: int
    is_bool: bool = False

    def show(self, value: int) -> str:
        if self.is_bool:
            return "true" if value else "false"
        return str(value)


@dataclass(frozen=True, eq=False)
class RewardStructure:
    """Rewards of one ``rewards "name" … endrewards`` block (or a Cassandra cost table).

    ``state[s]`` is the state reward of ``s``; ``action[s]`` maps an action index to the
    transition reward of taking it in ``s``. Their sum is the cost ``c(s, a)``.
    """

    name: str | None
    state: tuple[Fraction, ...]
    action: tuple[Mapping[int, Fraction], ...]

    def cost(self, s: int, a: int) -> Fraction:
        c = self.state[s]
        r = self.action[s].get(a)
        return c if r is None else r if not c.numerator else c + r


@dataclass(frozen=True, eq=False)
class ExplicitPOMDP:
    """An explicit, exact POMDP: the meaning of a model file (DESIGN §3).

    States are ``0..n-1`` in the order the builder discovered them; ``valuations[s]``
    gives each variable's value (booleans as 0/1) in the order of ``variables``.
    ``transitions[s]`` maps each action index enabled in ``s`` to a :data:`Dist`.
    ``observations[s]`` is an index into ``observation_names``.
    """

    kind: str  # "pomdp" or "mdp"
    source: str  # path of the model file (for messages)
    variables: tuple[Variable, ...]
    valuations: tuple[tuple[int, ...], ...]
    actions: tuple[str, ...]  # action labels; "" for unlabelled commands
    transitions: tuple[Mapping[int, Dist], ...]
    observations: tuple[int, ...]
    observation_names: tuple[str, ...]
    initial: Dist
    labels: Mapping[str, frozenset[int]]
    rewards: tuple[RewardStructure, ...]
    constants: Mapping[str, object] = field(default_factory=dict)
    formulas: Mapping[str, object] = field(default_factory=dict)  # name -> AST expression
    warnings: tuple[str, ...] = ()

    @property
    def n_states(self) -> int:
        return len(self.valuations)

    @property
    def n_choices(self) -> int:
        return sum(len(t) for t in self.transitions)

    @property
    def n_observations(self) -> int:
        return len(set(self.observations))

    def state_name(self, s: int) -> str:
        """Return the valuation of ``s`` as ``x=1,y=true`` (stable across tools)."""
        return ",".join(
            f"{v.name}={v.show(val)}" for v, val in zip(self.variables, self.valuations[s])
        )

    def state_index(self) -> dict[str, int]:
        """Return the map from :meth:`state_name` to state index."""
        return {self.state_name(s): s for s in range(self.n_states)}

    def reward(self, name: str | None) -> RewardStructure:
        """Return the reward structure ``name`` (the only one when ``name`` is None)."""
        if name is None:
            if len(self.rewards) == 1:
                return self.rewards[0]
            if not self.rewards:
                raise ModelError("the model has no reward structure, so no costs", self.source)
            names = ", ".join(f'"{r.name}"' if r.name else "(unnamed)" for r in self.rewards)
            raise ModelError(
                f"the model has {len(self.rewards)} reward structures ({names}); "
                'choose one with R{"name"}min=? [F ...]',
                self.source,
            )
        for r in self.rewards:
            if r.name == name:
                return r
        names = ", ".join(f'"{r.name}"' for r in self.rewards if r.name) or "none"
        raise ModelError(f'no reward structure "{name}" (the model has: {names})', self.source)


@dataclass(frozen=True, eq=False)
class Problem:
    """One property on one model, ready for analysis (DESIGN §1).

    * ``target`` and ``avoid`` are absorbing: every enabled action loops with cost 0.
    * ``obs[s]`` is the *refined* observation: states of ``target`` never share an
      observation with states outside it. ``obs_names[z]`` describes observation ``z``.
    * ``cost[s][a]`` is the cost of action ``a`` in ``s`` (0 in target and avoid states).
    * ``initial_beliefs`` splits the initial distribution by refined observation:
      ``((P(z), belief_z), ...)``; almost always a single entry with probability 1.
    """

    model: ExplicitPOMDP
    prop: object  # grammar.properties.Property
    target: frozenset[int]
    avoid: frozenset[int]
    succ: tuple[Mapping[int, Dist], ...]
    cost: tuple[Mapping[int, Fraction], ...]
    obs: tuple[int, ...]
    obs_names: tuple[str, ...]
    initial_beliefs: tuple[tuple[Fraction, Dist], ...]
    warnings: tuple[str, ...] = ()

    @property
    def n_states(self) -> int:
        return len(self.succ)

    @property
    def n_obs(self) -> int:
        return len(self.obs_names)

    @property
    def actions(self) -> tuple[str, ...]:
        return self.model.actions

    def enabled(self, s: int) -> tuple[int, ...]:
        """Return the sorted action indices enabled in ``s`` (the same for all of ``obs[s]``)."""
        return tuple(sorted(self.succ[s]))

    @property
    def initial_support(self) -> frozenset[int]:
        return frozenset(s for _, b in self.initial_beliefs for s, _ in b)

    def state_name(self, s: int) -> str:
        return self.model.state_name(s)


@contextmanager
def gc_paused(freeze: bool = False):
    """Pause the cyclic garbage collector while building: readers and builders make
    millions of small tuples and Fractions and no reference cycles, and each collection
    re-scanned all of them (RockSample[7,8]: about a quarter of the build). Memory is
    still freed by reference counting.

    ``freeze``: on success, move everything alive into the collector's permanent
    generation (``gc.freeze``) before enabling it again. The first collection after a
    large build would otherwise scan all of it (PAYNT's rocks-4-20: 5 M objects, 1.6 s),
    and every later full collection during the solve again. Only the outermost pause
    freezes, and not after an error (whose traceback may hold cycles)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    except BaseException:
        if was:
            gc.enable()
        raise
    if was:
        if freeze:
            gc.freeze()
        gc.enable()


def make_problem(model: ExplicitPOMDP, prop, *, allow_negative: bool = False) -> Problem:
    """Fix ``prop`` on ``model``: target/avoid sets, costs, target refinement (DESIGN §1).

    Raises :class:`ModelError` for negative costs (the paper's Theorem 1: approximating
    the optimal cost is undecidable with integer costs) unless ``allow_negative`` (used by
    ``evaluate``, which never optimises).
    """
    with gc_paused():
        return _make_problem(model, prop, allow_negative)


def _make_problem(model: ExplicitPOMDP, prop, allow_negative: bool) -> Problem:
    from .properties import states_satisfying

    try:
        target = states_satisfying(model, prop.target)
        avoid = (states_satisfying(model, prop.avoid) - target if prop.avoid is not None
                 else frozenset())
    except ModelError as e:  # positions within the property, not the model file
        raise prop.relocate(e) if hasattr(prop, "relocate") else e from None
    warnings = list(model.warnings)

    try:
        rew = model.reward(prop.reward) if prop.kind == "rmin" else None
    except ModelError as e:  # an unknown or missing reward name: point at the property
        if not (hasattr(prop, "relocate") and prop.text):
            raise
        shown = prop.display or prop.text
        named = shown.find('{"') if prop.reward is not None else -1
        first = len(shown) - len(shown.lstrip())
        e.line = 1  # relocate adds the property's indent to the column
        e.column = (named + 3 if named >= 0 else first + 1) - prop.indent
        raise prop.relocate(e) from None
    succ: list[Mapping[int, Dist]] = []
    cost: list[Mapping[int, Fraction]] = []
    zero_cost = []
    for s in range(model.n_states):
        acts = model.transitions[s]
        if s in target or s in avoid:
            succ.append({a: ((s, Fraction(1)),) for a in acts})
            cost.append({a: Fraction(0) for a in acts})
            continue
        succ.append(dict(acts))
        cs = {}
        for a in acts:
            c = rew.cost(s, a) if rew is not None else Fraction(0)
            if c.numerator < 0 and not allow_negative:  # (numerator: Fraction compares are slow)
                raise ModelError(
                    f"negative cost {c} for action [{model.actions[a]}] in state "
                    f"({model.state_name(s)}): with negative costs approximating the optimal "
                    "cost is undecidable (paper, Theorem 1); use `surecost evaluate` for a "
                    "fixed strategy",
                    model.source,
                )
            if not c.numerator and rew is not None:
                zero_cost.append((s, a))
            cs[a] = c
        cost.append(cs)
    if zero_cost:
        s, a = zero_cost[0]
        warnings.append(
            f"{len(zero_cost)} state-action pair(s) outside the target have cost 0 "
            f"(e.g. [{model.actions[a]}] in ({model.state_name(s)})): bounds stay sound, "
            "but the paper's termination guarantee (alpha_k <= optCost/k) is lost"
        )

    # Target refinement: observation (O(s), s in T), renumbered densely.
    ids: dict[tuple[int, bool], int] = {}
    names: list[str] = []
    obs = []
    for s in range(model.n_states):
        key = (model.observations[s], s in target)
        if key not in ids:
            ids[key] = len(names)
            base = model.observation_names[key[0]]
            names.append(base + (" [target]" if key[1] and _mixed(model, target, key[0]) else ""))
        obs.append(ids[key])

    by_obs: dict[int, list[tuple[int, Fraction]]] = {}
    for s, p in model.initial:
        by_obs.setdefault(obs[s], []).append((s, p))
    beliefs = []
    for z in sorted(by_obs):
        part = by_obs[z]
        mass = sum(p for _, p in part)
        beliefs.append((mass, tuple((s, p / mass) for s, p in part)))
    return Problem(
        model=model,
        prop=prop,
        target=target,
        avoid=avoid,
        succ=tuple(succ),
        cost=tuple(cost),
        obs=tuple(obs),
        obs_names=tuple(names),
        initial_beliefs=tuple(beliefs),
        warnings=tuple(warnings),
    )


def _mixed(model: ExplicitPOMDP, target: frozenset[int], z: int) -> bool:
    """Whether observation ``z`` holds both target and non-target states."""
    kinds = {s in target for s in range(model.n_states) if model.observations[s] == z}
    return len(kinds) == 2


def tabular(
    transitions: Mapping[tuple[int, str], Mapping[int, object]],
    observations: list[int] | tuple[int, ...],
    initial: Mapping[int, object],
    labels: Mapping[str, set[int] | frozenset[int]] | None = None,
    costs: Mapping[tuple[int, str], object] | None = None,
    source: str = "<tabular>",
) -> ExplicitPOMDP:
    """Build an :class:`ExplicitPOMDP` from tables (tests, importers, teaching).

    ``transitions[(s, "a")] = {t: p}`` (probabilities as anything ``Fraction`` accepts);
    one variable ``s`` in ``[0..n-1]``; ``costs[(s, "a")]`` becomes the single reward
    structure ``"cost"`` (missing pairs cost 0).
    """
    n = len(observations)
    actions = tuple(sorted({a for _, a in transitions}))
    aid = {a: i for i, a in enumerate(actions)}
    trans: list[dict[int, Dist]] = [{} for _ in range(n)]
    for (s, a), dist in transitions.items():
        d = tuple(sorted((t, Fraction(p)) for t, p in dist.items() if Fraction(p) != 0))
        trans[s][aid[a]] = d
    act_rew: list[dict[int, Fraction]] = [{} for _ in range(n)]
    for (s, a), c in (costs or {}).items():
        act_rew[s][aid[a]] = Fraction(c)
    obs_ids = sorted(set(observations))
    rewards = (
        (RewardStructure("cost", tuple(Fraction(0) for _ in range(n)), tuple(act_rew)),)
        if costs is not None
        else ()
    )
    return ExplicitPOMDP(
        kind="pomdp",
        source=source,
        variables=(Variable("s", 0, max(n - 1, 0)),),
        valuations=tuple((s,) for s in range(n)),
        actions=actions,
        transitions=tuple(trans),
        observations=tuple(obs_ids.index(o) for o in observations),
        observation_names=tuple(f"o={o}" for o in obs_ids),
        initial=tuple(sorted((s, Fraction(p)) for s, p in initial.items())),
        labels={k: frozenset(v) for k, v in (labels or {}).items()},
        rewards=rewards,
    )
