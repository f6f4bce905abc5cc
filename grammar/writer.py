"""Write an :class:`ExplicitPOMDP` as a PRISM-language ``pomdp`` file.

The text has one module with the model's variables (ranges kept) and one command per
action and class of states with the same choices (the guard names the class, usually
just the state's valuation; the product states ``(s, z)`` of a compiled Cassandra file
share the commands of ``s``); updates assign every variable, with exact rational
probabilities (``17857/1000000``). Observations
are written as ``observables v1, ... endobservables`` when some set of variables
determines them exactly on the reachable states (always the case for imported
Cassandra files: ``o``); otherwise as one ``observable "obs" = ...;`` expression.
Labels, one ``rewards`` block per reward structure and the initial distribution follow
(``init`` values for a single initial state, ``init ... endinit`` for a uniform
distribution over several). A non-uniform initial distribution cannot be written in
the language and is a :class:`ModelError` (import Cassandra files with the initial
step, ``initial="step"``, the default).

The built-in labels ``"init"`` and ``"deadlock"`` are not written (PRISM defines them;
a deadlock state's self-loop becomes an explicit command). Building the written text
gives the same explicit model: the same states (valuations),
transitions, costs, observation partition and initial distribution (tested with
``grammar.semantics.build_text``). Formulas that only have to be right on reachable
states (guards, labels, rewards, the observation expression) are abbreviated by the
first variable's values where that is exact on the reachable states: the builder only
evaluates them there.
"""

from __future__ import annotations

import re
from fractions import Fraction
from itertools import combinations

from .errors import ModelError
from .explicit import ExplicitPOMDP

KEYWORDS = frozenset("""
A bool clock const ctmc C double dtmc E endinit endinvariant endmodule endobservables
endrewards endsystem false formula filter func F global G init invariant I int label
log max mdp min mod module X nondeterministic observable observables of Pmax Pmin P
pomdp popta pow probabilistic prob pta rate rewards Rmax Rmin R S stochastic system true
U W ceil floor
""".split())
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def prism_identifier(name: str, taken: set[str]) -> str:
    """Return a valid, unused PRISM identifier close to ``name`` (and reserve it)."""
    ident = re.sub(r"[^A-Za-z0-9_]", "_", name) or "a"
    if not _IDENT.match(ident):
        ident = "a_" + ident
    if ident in KEYWORDS:
        ident = ident + "_"
    base, k = ident, 1
    while ident in taken:
        k += 1
        ident = f"{base}_{k}"
    taken.add(ident)
    return ident


def _num(p: Fraction) -> str:
    return str(p.numerator) if p.denominator == 1 else f"{p.numerator}/{p.denominator}"


class _Formatter:
    """Guards and state-set formulas over the model's variables."""

    def __init__(self, model: ExplicitPOMDP):
        self.model = model
        self.vars = model.variables
        # reachable states per value of the first variable (for exact abbreviations)
        self.by_first: dict[int, set[int]] = {}
        for s, val in enumerate(model.valuations):
            self.by_first.setdefault(val[0], set()).add(s)

    def atom(self, i: int, value: int) -> str:
        v = self.vars[i]
        if v.is_bool:
            return v.name if value else f"!{v.name}"
        return f"{v.name}={value}"

    def guard(self, s: int) -> str:
        return "&".join(self.atom(i, x) for i, x in enumerate(self.model.valuations[s]))

    def update(self, t: int) -> str:
        parts = []
        for v, x in zip(self.vars, self.model.valuations[t]):
            shown = ("true" if x else "false") if v.is_bool else str(x)
            parts.append(f"({v.name}'={shown})")
        return "&".join(parts)

    def states(self, members) -> str:
        """A formula true on exactly ``members`` among the reachable states."""
        members = set(members)
        if not members:
            return "false"
        if len(members) == self.model.n_states:
            return "true"
        whole: list[int] = []
        rest: list[int] = []
        firsts: dict[int, list[int]] = {}
        vals = self.model.valuations
        for s in members:
            firsts.setdefault(vals[s][0], []).append(s)
        for x in sorted(firsts):
            inside = firsts[x]
            if len(inside) == len(self.by_first[x]):
                whole.append(x)
            else:
                rest.extend(sorted(inside))
        terms = []
        v0 = self.vars[0]
        for lo, hi in _runs(whole):
            if v0.is_bool or lo == hi:
                terms.append(self.atom(0, lo))
            else:
                terms.append(f"({v0.name}>={lo}&{v0.name}<={hi})")
        terms.extend(f"({self.guard(s)})" if len(self.vars) > 1 else self.guard(s) for s in rest)
        return "|".join(terms)

    def exact_states(self, members) -> str:
        """A formula true on exactly ``members`` among *all* valuations (for ``init``)."""
        return "|".join(f"({self.guard(s)})" for s in sorted(members))


def _runs(xs: list[int]) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    for x in xs:
        if out and out[-1][1] == x - 1:
            out[-1] = (out[-1][0], x)
        else:
            out.append((x, x))
    return out


def observable_variables(model: ExplicitPOMDP) -> tuple[int, ...] | None:
    """Return the smallest set of variable indices whose values give the observation."""
    n = len(model.variables)
    obs = model.observations
    for size in range(0, min(n, 12) + 1):
        for combo in combinations(range(n), size):
            seen: dict[tuple, int] = {}
            back: dict[int, tuple] = {}
            ok = True
            for s, val in enumerate(model.valuations):
                key = tuple(val[i] for i in combo)
                z = obs[s]
                if seen.setdefault(key, z) != z or back.setdefault(z, key) != key:
                    ok = False
                    break
            if ok:
                return combo
    return None


def action_identifiers(model: ExplicitPOMDP) -> list[str]:
    """The PRISM action label :func:`write_prism` gives each of ``model.actions`` (names
    that are keywords, e.g. ``init``, or not identifiers are changed)."""
    taken: set[str] = {v.name for v in model.variables}
    return ["" if a == "" else prism_identifier(a, taken) for a in model.actions]


def write_prism(model: ExplicitPOMDP, header: str | None = None) -> str:
    """Return PRISM-language text whose built model is ``model`` (see the module doc)."""
    if not model.variables:
        raise ModelError("cannot write a model without variables", model.source)
    f = _Formatter(model)
    out: list[str] = []
    w = out.append
    act_names = action_identifiers(model)
    renamed = [f"{a} -> {n}" for a, n in zip(model.actions, act_names) if a != n]
    if header:
        for line in header.splitlines():
            w(f"// {line}" if line else "//")
    if renamed:
        w("// actions renamed to PRISM identifiers: " + ", ".join(renamed))
    if header or renamed:
        w("")
    w(model.kind if model.kind in ("pomdp", "mdp") else "pomdp")
    w("")

    # observations
    if model.kind == "pomdp":
        combo = observable_variables(model)
        if combo is not None and combo:
            w("observables " + ", ".join(model.variables[i].name for i in combo)
              + " endobservables")
        else:
            classes: dict[int, list[int]] = {}
            for s, z in enumerate(model.observations):
                classes.setdefault(z, []).append(s)
            zs = sorted(classes)
            expr = _ternary(f, classes, zs) if len(zs) >= 2 else "0"
            w(f'observable "obs" = {expr};')
        w("")

    # initial distribution
    init = [(s, p) for s, p in model.initial if p]
    if not init:
        raise ModelError("the model has no initial state", model.source)
    single = len(init) == 1
    if not single and len({p for _, p in init}) != 1:
        raise ModelError(
            "the initial distribution is not uniform over its support, which the PRISM "
            "language cannot express (import Cassandra files with the initial step)",
            model.source,
        )

    w("module M")
    for i, v in enumerate(model.variables):
        typ = "bool" if v.is_bool else f"[{v.lo}..{v.hi}]"
        if single:
            x = model.valuations[init[0][0]][i]
            shown = ("true" if x else "false") if v.is_bool else str(x)
            w(f"  {v.name} : {typ} init {shown};")
        else:
            w(f"  {v.name} : {typ};")
    w("")
    # states with the same choices share one command per action (e.g. the product
    # states (s, z) of a compiled Cassandra file: they move like s, whatever z)
    groups: dict[tuple, list[int]] = {}
    for s in range(model.n_states):
        groups.setdefault(tuple(sorted(model.transitions[s].items())), []).append(s)
    for sig, members in groups.items():
        g = f.guard(members[0]) if len(members) == 1 else f.states(members)
        for a, dist in sig:
            if len(dist) == 1:
                rhs = f.update(dist[0][0])
            else:
                rhs = " + ".join(f"{_num(p)}:{f.update(t)}" for t, p in dist)
            w(f"  [{act_names[a]}] {g} -> {rhs};")
    w("endmodule")
    w("")

    if not single:
        w("init")
        w("  " + f.exact_states(s for s, _ in init))
        w("endinit")
        w("")

    for name, members in model.labels.items():
        if name in ("init", "deadlock"):
            continue
        w(f'label "{name}" = {f.states(members)};')
    if model.labels:
        w("")

    for rs in model.rewards:
        w(f'rewards "{rs.name}"' if rs.name else "rewards")
        by_value: dict[Fraction, list[int]] = {}
        for s, v in enumerate(rs.state):
            if v:
                by_value.setdefault(v, []).append(s)
        for v, members in sorted(by_value.items()):
            w(f"  {f.states(members)} : {_num(v)};")
        for a in range(len(model.actions)):
            groups: dict[Fraction, list[int]] = {}
            for s in range(model.n_states):
                v = rs.action[s].get(a)
                if v:
                    groups.setdefault(v, []).append(s)
            if not groups:
                continue
            common = max(groups, key=lambda v: (len(groups[v]), v))
            members = groups.pop(common)
            w(f"  [{act_names[a]}] {f.states(members)} : {_num(common)};")
            for v, others in sorted(groups.items()):
                w(f"  [{act_names[a]}] {f.states(others)} : {_num(v)};")
        w("endrewards")
        w("")
    return "\n".join(out).rstrip("\n") + "\n"


def _ternary(f: _Formatter, classes: dict[int, list[int]], zs: list[int]) -> str:
    """``(C0) ? 0 : ((C1) ? 1 : ... k)`` with the last class as the default."""
    expr = str(len(zs) - 1)
    for j in range(len(zs) - 2, -1, -1):
        expr = f"({f.states(classes[zs[j]])}) ? {j} : ({expr})"
    return expr
