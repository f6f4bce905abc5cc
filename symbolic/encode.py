"""Encode a :class:`~surecost.grammar.explicit.Problem` with BDDs (DESIGN §4).

* Every model variable ``v ∈ [lo..hi]`` becomes ``w = bitlen(hi-lo)`` bits ``v@0..v@w-1``
  (most significant first) holding ``v - lo``; its range constraint ``v - lo ≤ hi - lo``
  is conjoined into :attr:`Encoding.domain` (padding admits values outside the range).
* Next-state bits are primed, ``v@i'``, and interleaved with the current bits in the
  variable order (``v@0 v@0' v@1 v@1' …``), which keeps T_a(x, x') small for updates
  that copy most bits.
* ``T_a(x, x') = ∨_{s, t ∈ supp δ(s,a)} [x = s] ∧ [x' = t]`` (support only), built per
  *update shape*: a pair (s, t) is described by which variables keep their value and
  the new value of the others, so ``T_a = ∨_shape Src_shape(x) ∧ Keep(x,x') ∧ [x'_changed = c]``
  with one disjunction of state cubes per shape (the PRISM form of an update).
* ``O_z(x)`` for the refined observations ``problem.obs``, the target, avoid and the
  initial supports are disjunctions of state cubes.

When the valuations do not identify states (or there are no variables) the encoder uses
one synthetic variable ``_s`` holding the state index.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from .bdd import BDDOps, Node, open_bdd


@dataclass
class _Var:
    name: str
    lo: int
    hi: int
    bits: tuple[str, ...]  # current-state bit names, most significant first

    @property
    def primed(self) -> tuple[str, ...]:
        return tuple(prime(b) for b in self.bits)


def prime(name: str) -> str:
    """Return the next-state name of a current-state bit."""
    return name + "'"


@dataclass
class Encoding:
    """The BDD picture of one problem; states are indices ``0..n-1`` of ``problem``."""

    problem: object
    bdd: BDDOps
    variables: list[_Var]
    xbits: list[str]  # current-state bits in order
    pbits: list[str]  # next-state bits, pbits[i] = prime(xbits[i])
    to_next: dict[str, str]  # x -> x'
    to_current: dict[str, str]  # x' -> x
    codes: list[int]  # codes[s]: the bits of s as an integer (xbits[0] most significant)
    state_of_code: dict[int, int]
    domain: Node  # range constraints over x
    states: Node  # all states of the problem, over x
    trans: dict[int, Node]  # action -> T_a(x, x')
    zbits: list[str]  # observation bits z (top of the order), z = refined observation index
    trans_obs: dict[int, Node]  # action -> T_a(x, x') ∧ [z = obs(x')]
    obs: dict[int, Node]  # refined observation z -> O_z(x)
    target: Node
    avoid: Node
    initial: list[Node]  # one support per initial belief
    level_bit: dict[int, int] = field(default_factory=dict)  # BDD level -> index in xbits
    level_bit_next: dict[int, int] = field(default_factory=dict)  # same for pbits
    obs_next: dict[int, Node] = field(default_factory=dict)  # O_z(x')
    split_on_top: bool = True  # trans_obs is small enough: split images along the z levels
    seconds: dict[str, float] = field(default_factory=dict)
    _cubes: list[Node] = field(default_factory=list)
    _states_memo: dict = field(default_factory=dict)

    # -- states <-> BDDs -------------------------------------------------------------

    def cube(self, s: int) -> Node:
        """Return the cube [x = s] over the current-state bits."""
        return self._cubes[s]

    def support_bdd(self, states) -> Node:
        """Return the BDD over x of a set of state indices."""
        return disjoin(self.bdd, [self._cubes[s] for s in states])

    def states_of(self, u: Node) -> frozenset[int]:
        """Return the state indices of a BDD over x (the inverse of :meth:`support_bdd`)."""
        return frozenset(self.state_of_code[c] for c in self._codes(u, 0))

    def some_state(self, u: Node, primed: bool = False) -> int:
        """Return one state of a non-empty BDD over x (or x'): follow the leftmost true path."""
        b, nbits = self.bdd, len(self.xbits)
        level_bit = self.level_bit_next if primed else self.level_bit
        code, bit = 0, 0
        while not b.is_terminal(u):
            lvl, low, high = b.children(u)
            i = level_bit[lvl]
            code <<= i - bit
            if low != b.false:
                code <<= 1
                u = low
            else:
                code = (code << 1) | 1
                u = high
            bit = i + 1
        code <<= nbits - bit
        if u == b.false:
            raise ValueError("some_state of the empty set")
        return self.state_of_code[code]

    def _codes(self, u: Node, bit: int) -> list[int]:
        """Return the codes of ``u`` over bits ``bit..`` (relative, free bits expanded)."""
        b = self.bdd
        nbits = len(self.xbits)
        if u == b.false:
            return []
        if u == b.true:
            i = nbits
            low_codes = [0]
            top = i
        else:
            key = u
            got = self._states_memo.get(key)
            if got is None:
                lvl, low, high = b.children(u)
                top = self.level_bit[lvl]
                lo = self._codes(low, top + 1)
                hi = self._codes(high, top + 1)
                off = 1 << (nbits - top - 1)
                got = (top, lo + [off | c for c in hi])
                self._states_memo[key] = got
            top, low_codes = got
        # bits bit..top-1 are free in u
        free = top - bit
        if free == 0:
            return low_codes
        out = []
        span = nbits - top
        for prefix in range(1 << free):
            base = prefix << span
            out.extend(base | c for c in low_codes)
        return out



def disjoin(bdd: BDDOps, nodes: list[Node]) -> Node:
    """Return the disjunction of ``nodes`` by balanced pairing (keeps operands small)."""
    if not nodes:
        return bdd.false
    nodes = list(nodes)
    while len(nodes) > 1:
        nxt = [nodes[i] | nodes[i + 1] for i in range(0, len(nodes) - 1, 2)]
        if len(nodes) % 2:
            nxt.append(nodes[-1])
        nodes = nxt
    return nodes[0]


def _leq(bdd: BDDOps, bits: tuple[str, ...], c: int) -> Node:
    """Return [bits ≤ c] for an unsigned number ``bits`` (most significant first)."""
    w = len(bits)
    if c >= (1 << w) - 1:
        return bdd.true
    u = bdd.true  # comparing the empty suffix: equal, so ≤ holds
    for i in reversed(range(w)):
        x = bdd.var(bits[i])
        if (c >> (w - 1 - i)) & 1:
            u = ~x | u  # bit of c is 1: x=0 makes it smaller, x=1 ties
        else:
            u = ~x & u  # bit of c is 0: x must be 0 and the rest ≤
    return u


def encode(problem, backend: str | None = None, bdd: BDDOps | None = None) -> Encoding:
    """Bit-blast ``problem`` and build T_a, O_z, target, avoid and initial supports."""
    t0 = time.perf_counter()
    b = bdd if bdd is not None else open_bdd(backend)
    model = problem.model
    n = problem.n_states
    valuations = [tuple(v) for v in model.valuations]
    mvars = list(model.variables)
    if not mvars or len(set(valuations)) != n:
        from surecost.grammar.explicit import Variable

        mvars = [Variable("_s", 0, max(n - 1, 0))]
        valuations = [(s,) for s in range(n)]

    variables: list[_Var] = []
    for v in mvars:
        width = (v.hi - v.lo).bit_length()
        variables.append(_Var(v.name, v.lo, v.hi, tuple(f"{v.name}@{i}" for i in range(width))))
    xbits = [x for v in variables for x in v.bits]
    pbits = [prime(x) for x in xbits]
    nz = (max(problem.obs, default=0)).bit_length()
    zbits = [f"obs@{i}" for i in range(nz)]
    order = zbits + [name for x in xbits for name in (x, prime(x))]
    b.declare(*order)
    to_next = dict(zip(xbits, pbits))
    to_current = dict(zip(pbits, xbits))
    level_bit = {}
    for i, x in enumerate(xbits):
        level_bit[b.level(x)] = i
    level_bit_next = {b.level(prime(x)): i for i, x in enumerate(xbits)}

    domain = b.true
    for v in variables:
        domain &= _leq(b, v.bits, v.hi - v.lo)

    # Codes and cubes of states.
    codes = []
    cubes = []
    for val in valuations:
        code = 0
        assign = {}
        for v, x in zip(variables, val):
            w = len(v.bits)
            c = x - v.lo
            code = (code << w) | c
            for i, bit in enumerate(v.bits):
                assign[bit] = bool((c >> (w - 1 - i)) & 1)
        codes.append(code)
        cubes.append(b.cube(assign))
    state_of_code = {c: s for s, c in enumerate(codes)}
    t1 = time.perf_counter()

    # T_a by update shape.
    nact = len(problem.actions)
    shapes: list[dict[tuple, list[int]]] = [dict() for _ in range(nact)]
    for s in range(n):
        vs = valuations[s]
        for a, dist in problem.succ[s].items():
            groups = shapes[a]
            for t, _ in dist:
                vt = valuations[t]
                key = tuple(None if x == y else y for x, y in zip(vs, vt))
                groups.setdefault(key, []).append(s)
    keep_bits = []
    for v in variables:
        k = b.true
        for x in reversed(v.bits):
            k &= b.var(x).equiv(b.var(prime(x)))
        keep_bits.append(k)
    trans: dict[int, Node] = {}
    for a in range(nact):
        parts = []
        for key, srcs in shapes[a].items():
            src = disjoin(b, [cubes[s] for s in srcs])
            rel = src
            assign = {}
            for v, k, new in zip(variables, keep_bits, key):
                if new is None:
                    rel &= k
                else:
                    c, w = new - v.lo, len(v.bits)
                    for i, bit in enumerate(v.bits):
                        assign[prime(bit)] = bool((c >> (w - 1 - i)) & 1)
            if assign:
                rel &= b.cube(assign)
            parts.append(rel)
        trans[a] = disjoin(b, parts)
    t2 = time.perf_counter()

    by_obs: dict[int, list[Node]] = {}
    for s in range(n):
        by_obs.setdefault(problem.obs[s], []).append(cubes[s])
    obs = {z: disjoin(b, cs) for z, cs in by_obs.items()}
    states = disjoin(b, list(obs.values()))
    target = disjoin(b, [cubes[s] for s in sorted(problem.target)])
    avoid = disjoin(b, [cubes[s] for s in sorted(problem.avoid)])
    initial = [disjoin(b, [cubes[s] for s, _ in belief]) for _, belief in problem.initial_beliefs]
    # [z = obs(x')]: with z on top, the image of a support splits by observation along
    # its top levels (no conjunction per observation needed).
    obs_next = {z: b.rename(o, to_next) for z, o in obs.items()}
    z_next = disjoin(b, [
        o & b.cube({bit: bool((z >> (nz - 1 - i)) & 1) for i, bit in enumerate(zbits)})
        for z, o in obs_next.items()
    ])
    trans_obs = {a: t & z_next for a, t in trans.items()}
    # With many observations [z = obs(x')] on top of the order blows T_a up (rocks-12:
    # 1645 observations, 16k nodes instead of 140); then split by picking states instead.
    split_on_top = sum(len(t) for t in trans_obs.values()) <= 8 * sum(len(t) for t in trans.values())
    t3 = time.perf_counter()
    return Encoding(
        problem=problem,
        bdd=b,
        variables=variables,
        xbits=xbits,
        pbits=pbits,
        to_next=to_next,
        to_current=to_current,
        codes=codes,
        state_of_code=state_of_code,
        domain=domain,
        states=states,
        trans=trans,
        zbits=zbits,
        trans_obs=trans_obs,
        obs=obs,
        target=target,
        avoid=avoid,
        initial=initial,
        level_bit=level_bit,
        level_bit_next=level_bit_next,
        obs_next=obs_next,
        split_on_top=split_on_top,
        seconds={"cubes": t1 - t0, "transitions": t2 - t1, "sets": t3 - t2},
        _cubes=cubes,
    )
