"""Obligations for the bounds beyond the paper: FSC upper, sub-solution lower (DESIGN §6).

The evidence types and their soundness arguments are those of ``symbolic/evidence.py``
(read there, restated in each docstring here so the checker reads on its own; nothing is
imported from the solver). Arithmetic is exact: probabilities are integers P over the
common denominator D, costs integers C over L (``_prepare_dags``), beliefs integer weight
vectors w (b = w/Σw), sawtooth values homogeneous of degree 1 in w.

States in these blocks are named by valuation, observations by ``Problem.obs_names``.
"""

from __future__ import annotations

from fractions import Fraction
from itertools import product
from math import gcd, lcm
from types import SimpleNamespace

import numpy as np

_SMALL = 8  # up to this many points of one support are all evaluated exactly
_FIB = -1  # a witness "fib": the successor is valued by max(Lc, L_FIB)


class Failed(Exception):
    """An obligation does not hold (the message says why)."""


def _rat(text: str) -> Fraction:
    return Fraction(text)


class BoundsMixin:
    """The ``fsc-*`` and ``subsolution-*`` obligations of :class:`check._Checker`."""

    # -- shared helpers -------------------------------------------------------------------
    def _update(self, key: tuple, w: dict[int, int], a: int) -> dict[tuple, tuple[int, int]]:
        """Return {child key: (g_z, Σ_{t∈z} u(t))} for the belief w under action a.

        u(t) = Σ_s w(s)·P(s,a,t), split by observation z; the child is u|z / g_z with
        g_z = gcd(u|z) (paper §4.3, belief update; P(z|b,a) = Σ_{t∈z} u(t) / (D·Σw)).
        Cached per (belief, action): each distinct belief is expanded once.
        """
        want = self.updates.get((key, a))
        if want is None:
            ws = list(w.values())
            want = {}
            for ts, rows in self._bplan(tuple(w), a):
                u = [sum(ws[i] * pr for i, pr in row) for row in rows]
                g = gcd(*u)
                want[tuple((t, x // g) for t, x in zip(ts, u))] = (g, sum(u))
            self.updates[(key, a)] = want
        return want

    def _bplan(self, states: tuple[int, ...], a: int) -> list:
        """Return [(ts, rows)] per observation z following supp b = states under a: ts the
        successor states in z (ascending), rows[k] = ((i, P(states[i], a, ts[k])), ...),
        so u(ts[k]) = Σ_i w(states[i])·P. Cached per (support, action)."""
        got = self.bplans.get((states, a))
        if got is None:
            obs = self.problem.obs
            into: dict[int, list] = {}
            for i, s in enumerate(states):
                for t, pr in self.pint[s][a]:
                    into.setdefault(t, []).append((i, pr))
            groups: dict[int, tuple[list, list]] = {}
            for t in sorted(into):
                ts, rows = groups.setdefault(obs[t], ([], []))
                ts.append(t)
                rows.append(into[t])
            got = self.bplans[(states, a)] = list(groups.values())
        return got

    def _obs_ids(self) -> dict[str, int]:
        names = self.problem.obs_names
        ids = {n: z for z, n in enumerate(names)}
        if len(ids) != len(names):
            raise Failed("the model's observation names are not unique; observations "
                         "cannot be named")
        return ids

    def _state(self, name: str, what: str) -> int:
        s = self.index.get(name)
        if s is None:
            raise Failed(f"{what}: no state ({name}) in the model")
        return s

    # -- sub-solution (lower bound) ---------------------------------------------------------
    def _read_subsolution(self):
        """Read corners and points; index the points for the sawtooth."""
        if not self.cert["claim"]["almost_sure"]:
            raise Failed("a sub-solution given for a claim that is not almost sure")
        self._prepare_dags()
        sub = self.cert["subsolution"]
        corners = {self._state(n, "corner"): _rat(v) for n, v in sub["corners"].items()}
        self.cm = cm = lcm(1, *(v.denominator for v in corners.values()))
        self.cint_c = {s: v.numerator * (cm // v.denominator) for s, v in corners.items()}
        self.points = []
        self.pdelta: list[tuple[int, int]] = []  # δ̂_i = Σw_i·(v_i − Lc(b_i)) as (p, q)
        self.pwit: list[dict | None] = []  # {(action, observation): point} or None
        self.pgroup: dict[frozenset, list] = {}  # support -> [(w_i, δ̂_i)] with δ̂_i > 0
        self.pbucket: dict[int, list[frozenset]] = {}  # least state -> those supports
        self.ptable: dict[frozenset, tuple] = {}  # support -> (cols, table, rf), lazily
        index = self.index
        st, ns = self.st, len(self.st)
        for i, pt in enumerate(sub["points"]):
            if isinstance(pt["belief"], list):  # canonical vector over the state table
                w = self._vector(i, pt["belief"], st, ns)
            else:
                w = self._named(i, pt["belief"], index)
            v = _rat(pt["value"])
            # δ̂ = Σw·(v − Lc(b_i)): the point lifts the sawtooth only where δ̂ > 0.
            d = sum(w.values()) * v - self._lc(w)
            self.points.append((w, tuple(w.items()), v))
            self.pdelta.append((d.numerator, d.denominator))
            self.pwit.append(None if "witness" not in pt else self._read_witness(i, pt))
            if d > 0:
                sup = frozenset(w)
                if sup not in self.pgroup:
                    self.pgroup[sup] = []
                    self.pbucket.setdefault(min(sup), []).append(sup)
                self.pgroup[sup].append((w, d))
        self._read_fib(sub.get("fib"))
        self._read_lattice(sub.get("lattice"))
        for i, wit in enumerate(self.pwit):
            for j in (wit or {}).values():
                if j == _FIB and self.fib is None:
                    raise Failed(f"point #{i}: a witness \"fib\", but no fib is given")
                if j >= len(self.points):
                    raise Failed(f"point #{i}: witness point #{j}, but only "
                                 f"{len(self.points)} points exist")
        self.saw: dict[tuple, Fraction] = {}
        self.acts_of: dict[frozenset, tuple] = {}
        self.has_losing: dict[frozenset, bool] = {}
        self.lbucket: dict[int, list[frozenset]] = {}
        for u, sts in enumerate(self.sup):
            if not self.win[u]:
                self.lbucket.setdefault(min(sts), []).append(sts)

    def _read_fib(self, block) -> None:
        """Read the fast informed bound: ``self.fib`` = {state: {action: integer}} over the
        common denominator ``self.fm`` (also a multiple of the corners' cm), None without.
        A listed state must be non-target and keyed by exactly its enabled actions."""
        self.fib = None
        if block is None:
            return
        vals = {}
        for n, row in block.items():
            s = self._state(n, "fib")
            if s in self.target:
                raise Failed(f"fib: target state ({n}) is listed (α is 0 there)")
            r = {}
            for an, v in row.items():
                a = self.act_id.get(an)
                if a is None:
                    raise Failed(f"fib: unknown action [{an}] at ({n})")
                r[a] = _rat(v)
            if tuple(sorted(r)) != tuple(sorted(self.enabled[s])):
                raise Failed(f"fib: the actions listed at ({n}) are not those enabled there")
            vals[s] = r
        self.fm = fm = lcm(self.cm, *(v.denominator for r in vals.values() for v in r.values()))
        self.fib = {s: {a: v.numerator * (fm // v.denominator) for a, v in r.items()}
                    for s, r in vals.items()}
        self.fcorner = {s: k * (fm // self.cm) for s, k in self.cint_c.items()}

    def _alpha(self, t: int, a: int) -> int:
        """fm·α_a(t): the listed value, else fm·corner(t) (0 where none: targets)."""
        row = self.fib.get(t)
        return row[a] if row is not None else self.fcorner.get(t, 0)

    def _fib_hat(self, w: dict[int, int]) -> Fraction | None:
        """Σw·L_FIB(w/Σw) = min_{a ∈ En(b)} Σ_t w(t)·α_a(t) (homogeneous), None without fib."""
        if self.fib is None:
            return None
        acts = self.enabled[next(iter(w))]  # the same on the observation class of b
        best = min(sum(k * self._alpha(t, a) for t, k in w.items()) for a in acts)
        return Fraction(best, self.fm)

    # -- lattice: product beliefs over boolean variables ----------------------------------
    def _read_lattice(self, block) -> None:
        """Read the lattice block: ``self.lat`` None without one, else a namespace with
        the levels l_0..l_m as integers ``lv`` over ``M``, per model state its non-V
        valuation (as a small integer ``nvid``) and its V bits, the state of each
        (non-V valuation, V bits), and the points as {(nvid, ℓ): δ_ℓ}, δ_ℓ = v − Lc(b_{β,ℓ}).

        V must name distinct boolean variables; the levels ascend strictly from 0 to 1;
        a point's base is a state, ℓ has one index in 0..m per variable, no (non-V part,
        ℓ) is listed twice and every valuation of S(β, ℓ) is a state (``_lat_belief``).
        """
        self.lat = None
        if block is None:
            return
        model = self.problem.model
        pos = {v.name: i for i, v in enumerate(model.variables)}
        vs = []
        for n in block["variables"]:
            if n not in pos:
                raise Failed(f"lattice: no variable {n} in the model")
            if not model.variables[pos[n]].is_bool:
                raise Failed(f"lattice: variable {n} is not boolean")
            vs.append(pos[n])
        if len(set(vs)) != len(vs):
            raise Failed("lattice: a variable is listed twice")
        levels = [_rat(x) for x in block["levels"]]
        if levels[0] != 0 or levels[-1] != 1 or any(a >= b for a, b in zip(levels, levels[1:])):
            raise Failed(f"lattice: levels {block['levels']} do not ascend strictly from 0 to 1")
        big_m = lcm(*(x.denominator for x in levels))
        rest = [i for i in range(len(model.variables)) if i not in set(vs)]
        ids: dict[tuple, int] = {}
        nvid, bits, where = [], [], {}
        for s, val in enumerate(model.valuations):
            a = ids.setdefault(tuple(val[i] for i in rest), len(ids))
            b = tuple(val[i] for i in vs)
            nvid.append(a)
            bits.append(b)
            where[(a, b)] = s
        self.lat = lat = SimpleNamespace(
            block=block, names=block["variables"], k=len(vs), M=big_m,
            lv=[int(x * big_m) for x in levels], nvid=nvid, bits=bits, where=where, points={})
        m = len(levels) - 1
        by_base: dict[int, list] = {}
        for i, (name, ell, text) in enumerate(block["points"]):
            key = (nvid[self._state(name, f"lattice point #{i}")], tuple(ell))
            if len(ell) != lat.k or max(ell) > m:
                raise Failed(f"lattice point #{i} ({name}): level indices {ell} are not "
                             f"{lat.k} indices in 0..{m}")
            if key in lat.points:
                raise Failed(f"lattice point #{i} ({name}, {ell}) is listed twice (the same "
                             f"valuation outside {', '.join(lat.names)} and levels)")
            lat.points[key] = None
            by_base.setdefault(key[0], []).append((i, name, key, text))
        # δ = v − Lc(b_{β,ℓ}); on a base whose valuations of V are all states, Lc of every
        # ℓ at once: Σ_x w_ℓ(x)·corner(βx) (w_ℓ unnormalised, Σw_ℓ = M^k; ``_lat_batch``)
        # is the table of corners with one mode product per variable, and every S(β, ℓ)
        # exists.
        den = self.cm * big_m ** lat.k
        for nid, items in by_base.items():
            lcs = self._lat_lcs(nid)
            for i, name, key, text in items:
                if lcs is None:
                    w = self._lat_belief(i, name, key)
                    lat.points[key] = _rat(text) - self._lc(w) / sum(w.values())
                else:
                    lat.points[key] = _rat(text) - Fraction(lcs[key[1]], den)

    def _lat_belief(self, i: int, name: str, key: tuple) -> dict[int, int]:
        """Return the canonical weights (gcd 1, ascending states) of the lattice belief
        b_{β,ℓ}, key = (non-V valuation of β, ℓ): w(t) = Π_r (a_r if t_r else M − a_r) with
        μ_r = a_r/M, over S(β, ℓ) (t_r = 0 where μ_r = 0, 1 where μ_r = 1, else both)."""
        lat = self.lat
        nid, ell = key
        big_m, lv = lat.M, lat.lv
        pick = [(0,) if lv[j] == 0 else (1,) if lv[j] == big_m else (0, 1) for j in ell]
        w = {}
        for b in product(*pick):
            s = lat.where.get((nid, b))
            if s is None:
                vals = ",".join(f"{n}={'true' if x else 'false'}" for n, x in zip(lat.names, b))
                raise Failed(f"lattice point #{i} ({name}, {list(ell)}): its belief needs the "
                             f"state with {vals}, which is not in the model")
            x = 1
            for bit, j in zip(b, ell):
                x *= lv[j] if bit else big_m - lv[j]
            w[s] = x
        g = gcd(*w.values())
        return {s: x // g for s, x in sorted(w.items())}

    def _lat_lcs(self, nid: int) -> np.ndarray | None:
        """cm·Σ_x w_ℓ(x)·corner(βx) over all ℓ (w_ℓ unnormalised: f_{ℓ_r}(x_r) per variable,
        ``_lat_batch``) for base nid, None when some valuation of V is not a state of nid
        or the table would be large."""
        lat = self.lat
        k, m1 = lat.k, len(lat.lv)
        if not 0 < k <= 10 or m1 ** k > 1 << 20:
            return None
        grid = self._lat_grid(nid)
        if grid is None:
            return None
        ci = self.cint_c
        t = np.array([ci.get(s, 0) for s in grid], dtype=object).reshape((2,) * k)
        fmat = [[lat.M - a, a] for a in lat.lv]
        for r in range(k):
            t = _mode(t, fmat, r)
        return t

    def _lat_hat(self, w: dict[int, int], lc: Fraction | None = None) -> Fraction | None:
        """Return Σw·L_lat(w/Σw) (homogeneous), None when the rule does not apply
        (``lc``: Σw·Lc(w/Σw) when the caller has it).

        b = w/Σw must have one non-V valuation on its support and be the product of its
        marginals μ_r = n_r/Σw exactly: w(t)·(Σw)^(k−1) = Π_r (n_r if t_r else Σw − n_r) on
        supp b, and |supp b| = 2^#{r : 0 < μ_r < 1} (equality on supp b suffices, the
        product weights being positive on the product set and summing to 1 there). Each
        μ_r splits between the levels around it (one corner with weight 1 on a level), so
        b = Σ_ℓ (Π_r weight_r)·b_{β,ℓ}. L_lat(b) = Σ_ℓ (Π_r weight_r)·val(β, ℓ) with val = v
        where listed, Lc(b_{β,ℓ}) otherwise; Lc is linear and b is that mixture, so
        L_lat(b) = Lc(b) + Σ_{ℓ listed} (Π_r weight_r)·δ_ℓ, δ_ℓ = v − Lc(b_{β,ℓ}): only
        listed corners are looked up.
        """
        lat = self.lat
        if lat is None:
            return None
        nvid, bits, k = lat.nvid, lat.bits, lat.k
        it = iter(w)
        nid = nvid[next(it)]
        if any(nvid[s] != nid for s in it):
            return None
        tot = sum(w.values())
        n = [0] * k
        for s, x in w.items():
            for r, b in enumerate(bits[s]):
                if b:
                    n[r] += x
        if len(w) != 1 << sum(1 for x in n if 0 < x < tot):
            return None
        if len(w) > 1:
            wk = tot ** (k - 1)
            for s, x in w.items():
                p = 1
                for nr, b in zip(n, bits[s]):
                    p *= nr if b else tot - nr
                if x * wk != p:
                    return None
        big_m, lv = lat.M, lat.lv
        # per r: the corners [(level index, integer weight)] over the denominator g_r,
        # μ_r = n_r/tot = x/(M·tot) against l_i = lv[i]/M
        corners, den, split = [], 1, False
        for nr in n:
            x = nr * big_m
            i = 0
            while i + 1 < len(lv) - 1 and lv[i + 1] * tot <= x:
                i += 1
            if lv[i] * tot == x:
                corners.append(((i, 1),))
            elif lv[i + 1] * tot == x:
                corners.append(((i + 1, 1),))
            else:
                corners.append(((i, lv[i + 1] * tot - x), (i + 1, x - lv[i] * tot)))
                den *= (lv[i + 1] - lv[i]) * tot
                split = True
        pts = lat.points
        acc = 0
        if not split:  # b is itself a lattice belief: one lookup
            acc = pts.get((nid, tuple(c[0][0] for c in corners)), 0)
        else:
            for combo in product(*corners):
                d = pts.get((nid, tuple(j for j, _ in combo)))
                if d is not None:
                    x = 1
                    for _, y in combo:
                        x *= y
                    acc += d * x
        lc = self._lc(w) if lc is None else lc
        return lc + acc * tot / den if acc else lc

    def _lat_or_lc(self, key: tuple) -> Fraction:
        """Return Σw·max(Lc, L_lat)(w/Σw), a lower bound of ``_lhat`` (no sawtooth, no
        fib): the obligation's first try. Cached in ``self.latc`` (bounded by the caller):
        successors repeat across points (RockSample[4,4], 2 592 points: 33 264 successors,
        5 813 distinct; moves of one ℓ meet, o is overwritten, a check at μ ∈ {0, 1} or a
        sample stays on the lattice)."""
        got = self.latc.get(key)
        if got is None:
            w = dict(key)
            got = lc = self._lc(w)
            f = self._lat_hat(w, lc)
            if f is not None and f > lc:
                got = f
            self.latc[key] = got
        return got

    def _vector(self, i: int, vec: list, st: list[int], ns: int) -> dict[int, int]:
        """Return {model state: weight} of a point given as [[table index, weight], …]:
        indices within ``states`` and strictly ascending, weights (positive by the schema)
        with gcd 1 — the canonical form, so b = w/Σw is a distribution by construction."""
        js = [j for j, _ in vec]
        if max(js) >= ns:
            raise Failed(f"point #{i} refers to state #{max(js)}, but only {ns} are listed")
        if any(a >= b for a, b in zip(js, js[1:])) or gcd(*(k for _, k in vec)) != 1:
            raise Failed(f"point #{i}: belief not canonical")
        return {s: k for s, k in sorted((st[j], k) for j, k in vec)}

    def _named(self, i: int, named: dict, index: dict) -> dict[int, int]:
        """Return {model state: weight} (gcd 1) of a point given as {state name: "p"}; the
        probabilities must be positive and sum to 1."""
        b = {}
        for name, text in named.items():
            num, _, den = text.partition("/")  # the schema's rational: p or p/q, q > 0
            num, den = int(num), int(den or 1)
            if num <= 0:
                raise Failed(f"point #{i}: probability {text} of ({name}) is not positive")
            s = index.get(name)
            b[self._state(name, f"point #{i}") if s is None else s] = (num, den)
        den = lcm(*(d for _, d in b.values()))
        w = {s: k * (den // d) for s, (k, d) in b.items()}
        if sum(w.values()) != den:
            raise Failed(f"point #{i}: probabilities sum to "
                         f"{Fraction(sum(w.values()), den)}, not 1")
        g = gcd(*w.values())
        return {s: k // g for s, k in sorted(w.items())}

    def _read_witness(self, i: int, pt: dict) -> dict[tuple[int, int], int]:
        """Return {(action, observation): j} of point #i (names checked, j range later)."""
        ids = self._obs_ids()
        out = {}
        for an, by in pt["witness"].items():
            a = self.act_id.get(an)
            if a is None:
                raise Failed(f"point #{i}: witness for unknown action [{an}]")
            for zn, j in by.items():
                z = ids.get(zn)
                if z is None:
                    raise Failed(f"point #{i}: witness for unknown observation {zn!r}")
                out[(a, z)] = _FIB if j == "fib" else j
        return out

    def _lift(self, w: dict[int, int], j: int | None) -> tuple[int, int]:
        """Return (p, q): p/q = max(0, Σw·λ_j(b)·(v_j − Lc(b_j))), point j's sawtooth term.

        L_j(b) = Lc(b) + max(0, λ_j(b)·(v_j − Lc(b_j))) is one term of the max in L_saw
        (symbolic/evidence.py), so L_j ≤ L_saw; homogeneously the term is
        min_{t∈supp b_j} (w(t)/w_j(t))·δ̂_j, and 0 when supp b_j ⊄ supp b. j = None: 0.
        """
        if j is None:
            return 0, 1
        if j == _FIB:  # max(0, Σw·(L_FIB − Lc)(b)): L_j = max(Lc, L_FIB) ≤ max(L_saw, L_FIB)
            d = self._fib_hat(w) - self._lc(w)
            return (d.numerator, d.denominator) if d > 0 else (0, 1)
        dn, dd = self.pdelta[j]
        if dn <= 0:
            return 0, 1
        num = den = None
        for t, k in self.points[j][1]:  # min_t w(t)/w_j(t) by cross-multiplying
            x = w.get(t)
            if x is None:
                return 0, 1
            if num is None or x * den < num * k:
                num, den = x, k
        return num * dn, den * dd

    def _passes_wit(self, key: tuple, w: dict[int, int], v: Fraction, wit: dict) -> bool:
        """Whether D·Σw·v ≤ D·C(w,a)/L + Σ_z g_z·Σw_z·L_j(b^{a,z}) for every a ∈ A(supp b).

        The same sums as :meth:`_backup` with ``wit``, in integers: the corner part over
        the fixed denominator L·cm, the lifts accumulated as one fraction p/q.
        """
        obs, cm, ci, D, L = self.problem.obs, self.cm, self.cint_c, self.D, self.L
        lhs_n, lhs_d = D * sum(w.values()) * v.numerator, v.denominator
        for a in self._acts(key, w):
            c = sum(k * self.cint[s][a] for s, k in w.items())
            p1 = D * c * cm  # over L·cm
            n2, d2 = 0, 1
            for ck, (g, _) in self._update(key, w, a).items():
                cw = dict(ck)
                p1 += L * g * sum(k * ci.get(t, 0) for t, k in ck)
                ln, ld = self._lift(cw, wit.get((a, obs[ck[0][0]])))
                if ln:
                    n2, d2 = n2 * ld + g * ln * d2, d2 * ld
            # lhs_n/lhs_d ≤ p1/(L·cm) + n2/d2
            if lhs_n * L * cm * d2 > lhs_d * (p1 * d2 + n2 * L * cm):
                return False
        return True

    def _passes_lat(self, key: tuple, w: dict[int, int], v: Fraction) -> bool:
        """Whether D·Σw·v ≤ D·C(w,a)/L + Σ_z g_z·L̂(child_z) for every a ∈ A(supp b), L̂ =
        ``_lat_or_lc`` ≤ ``_lhat``: the sums of :meth:`_backup`, as integer fractions n/d
        left unreduced (a few successors per action). Passing implies the full check."""
        D, L = self.D, self.L
        lhs_n, lhs_d = D * sum(w.values()) * v.numerator, v.denominator
        for a in self._acts(key, w):
            n, d = D * sum(k * self.cint[s][a] for s, k in w.items()), L
            for ck, (g, _) in self._update(key, w, a).items():
                f = self._lat_or_lc(ck)
                n, d = n * f.denominator + g * f.numerator * d, d * f.denominator
            if lhs_n * d > n * lhs_d:
                return False
        return True

    def _lc(self, w: dict[int, int]) -> Fraction:
        """Return Σ_s w(s)·corners[s] (Lc, homogeneous; missing corners are 0)."""
        ci = self.cint_c
        return Fraction(sum(k * ci.get(s, 0) for s, k in w.items()), self.cm)

    def _lhat(self, key: tuple) -> Fraction:
        """Return Σw·L(w/Σw), L = max(L_saw, L_FIB, L_lat), for a canonical belief key
        (cached; L_FIB without a fib and L_lat without a lattice are left out).

        L_saw(b) = Lc(b) + max(0, max_i λ_i(b)·(v_i − Lc(b_i))), λ_i(b) = min_{s∈supp b_i}
        b(s)/b_i(s) (symbolic/evidence.py). Homogeneously, with w_i the point's weights:
        Σw·λ_i(b)·(v_i − Lc(b_i)) = min_s (w(s)/w_i(s))·δ̂_i, δ̂_i = Σw_i·(v_i − Lc(b_i));
        only points with supp b_i ⊆ supp b and δ̂_i > 0 contribute, with the value
        min_{t∈P} w(t)·R_i(t), R_i(t) = δ̂_i/w_i(t), P = supp b_i.

        Many points of one support: floats *choose* which points to evaluate exactly,
        never decide. Each float value is f_i = t_i·(1+e)/max(w), |e| ≤ 3.1·2^-53 (three
        correctly rounded operations: w(t)/max(w), R_i(t), the product; min is exact), so
        the true maximiser i* has f_{i*} ≥ max_i f_i·(1 − 7·2^-53): every point with
        f_i ≥ max f·(1 − 10^-12) is evaluated exactly and the maximiser is among them.
        Non-finite or tiny (max f < 10^-250 or a weight ratio < 10^-300, where underflow
        would void the bound) float values fall back to evaluating every point exactly.
        """
        got = self.saw.get(key)
        if got is not None:
            return got
        w = dict(key)
        sup = w.keys()
        bn, bd = 0, 1
        bn, bd = 0, 1  # the best lift so far, bn/bd
        for s in w:
            for ps in self.pbucket.get(s, ()):
                if not ps <= sup:
                    continue
                cols, table, rf = self._table(ps)
                ws = [w[t] for t in cols]
                cand = range(len(table))
                if rf is not None:
                    top = max(ws)
                    wf = np.array([x / top for x in ws])
                    vals = (rf * wf).min(axis=1)
                    fmax = vals.max()
                    if np.isfinite(fmax) and fmax >= 1e-250 and wf.min() >= 1e-300:
                        cand = np.flatnonzero(vals >= fmax * (1 - 1e-12)).tolist()
                for i in cand:  # exact: min_t w(t)/w_i(t) by cross-multiplying, then ·δ̂_i
                    wi, dn, dd = table[i]
                    num, den = ws[0], wi[0]
                    for x, k in zip(ws, wi):
                        if x * den < num * k:
                            num, den = x, k
                    if num * dn * bd > bn * den * dd:
                        bn, bd = num * dn, den * dd
        got = self._lc(w) + Fraction(bn, bd)
        f = self._fib_hat(w)
        if f is not None and f > got:  # max(L_saw, L_FIB) with a fib (symbolic/evidence.py)
            got = f
        f = self._lat_hat(w)
        if f is not None and f > got:  # max(L_saw, L_FIB, L_lat) with a lattice
            got = f
        self.saw[key] = got
        return got

    def _table(self, sup: frozenset) -> tuple:
        """Return (columns t ∈ P, rows (w_i on P, δ̂_i as p, q), float R_i(t) = δ̂_i/w_i(t))
        for the points of support P (floats None for few points or when they do not fit:
        every point evaluated exactly). Built on first use."""
        got = self.ptable.get(sup)
        if got is None:
            rows = self.pgroup[sup]
            cols = tuple(sorted(sup))
            table = [(tuple(wi[t] for t in cols), d.numerator, d.denominator) for wi, d in rows]
            try:
                rf = np.array([[float(d / wi[t]) for t in cols] for wi, d in rows]) \
                    if len(table) > _SMALL else None
            except OverflowError:
                rf = None
            got = self.ptable[sup] = (cols, table, rf)
        return got

    def _superset_of_losing(self, sup: frozenset) -> bool:
        """Whether ``sup`` contains a listed support proven losing (so it is losing too)."""
        got = self.has_losing.get(sup)
        if got is None:
            got = any(lo <= sup for s in sup for lo in self.lbucket.get(s, ()))
            self.has_losing[sup] = got
        return got

    def _acts(self, key: tuple, w: dict[int, int]) -> tuple[int, ...]:
        """Return A(supp b) ⊇ Allow(supp b) (symbolic/evidence.py).

        A listed support: its verified Allow (empty if proven losing). Any other support V:
        the actions enabled in all of V minus those with a successor support that contains
        a proven-losing listed support. Then A(V) ⊆ A(V') whenever V' ⊆ V: successor
        supports grow with V, and a superset of a losing support is losing.
        On a state-level Win (``state_win``, Win ⊆ {U ⊆ W} by ``state_win-losing``):
        A(V) = {a enabled in V | post(V, a) ⊆ W} for V ⊆ W, ∅ otherwise
        (``StateWinMixin.sw_allow``); it contains Allow(V) and shrinks as V grows as well.
        """
        sup = frozenset(w)
        u = self.sid.get(sup)
        if u is not None:
            return self.allow.get(u, ())
        got = self.acts_of.get(sup)
        if got is None and "state_win" in self.cert:  # Win = {U ⊆ W} (checker/statewin.py)
            got = self.acts_of[sup] = self.sw_allow(sup)
        if got is None:
            en = set.intersection(*(set(self.enabled[s]) for s in sup))
            got = tuple(a for a in sorted(en) if not any(
                self._superset_of_losing(frozenset(t for t, _ in ck))
                for ck in self._update(key, w, a)))
            self.acts_of[sup] = got
        return got

    def _backup(self, key: tuple, w: dict[int, int], wit: dict | None = None
                ) -> Fraction | None:
        """Return D·Σw·min_{a∈A(supp b)} [c(b,a) + Σ_z P(z|b,a)·L(b^{a,z})].

        L = max(L_saw, L_FIB, L_lat) (``_lhat``) without witnesses; with ``wit`` =
        {(a, z): j}, L = L_j (``_lift``: point j alone, the corners alone where no entry is
        given), a lower bound of L_saw, so the value returned is ≤ the one with ``_lhat``.
        None when A = ∅. Homogeneous form: D·C(w,a)/L + Σ_z g_z·L̂(child_z).
        """
        obs = self.problem.obs
        best = None
        for a in self._acts(key, w):
            c = sum(k * self.cint[s][a] for s, k in w.items())
            kids = self._update(key, w, a).items()
            if wit is None:
                r = sum((g * self._lhat(ck) for ck, (g, _) in kids), Fraction(0))
            else:
                r = Fraction(0)
                for ck, (g, _) in kids:
                    cw = dict(ck)
                    r += g * (self._lc(cw) + Fraction(*self._lift(cw, wit.get((a, obs[ck[0][0]])))))
            r += Fraction(self.D * c, self.L)
            if best is None or r < best:
                best = r
        return best

    def ob_subsolution_corners(self):
        """Corners are 0 on target states, and every corner e_s of a state s in a listed
        winning support satisfies corners[s] ≤ min_{a∈A({s})} [c(s,a) + Σ_z P(z|s,a)·
        L_saw(e_s^{a,z})].

        With ``subsolution-points`` this is the condition of symbolic/evidence.py at the
        corners: every belief b reachable under an almost-sure strategy has a listed winning
        support, and the concave hull L at b only uses points and corners e_s with supports
        inside supp b, so only these corners matter (DESIGN §6, "lower bound = a
        sub-solution"). On a state-level Win every state of W \\ T is checked: each {s} ⊆ W
        is winning (checker/statewin.py).

        Each corner is first tried with Lc alone at the successors, D·L·corner[s] ≤
        D·cm·C(s,a) + L·Σ_t P(s,a,t)·corner[t] (integers, cm the corners' denominator):
        Lc ≤ L_saw, so passing that implies the check; only where it fails is the
        sawtooth evaluated.
        """
        self._read_subsolution()
        for s, k in self.cint_c.items():
            if s in self.target and k != 0:
                raise Failed(f"corner of target state ({self.sname(s)}) is "
                             f"{Fraction(k, self.cm)}, not 0")
        if "state_win" in self.cert:  # every {s} ⊆ W is winning (checker/statewin.py)
            states = sorted(self.sw_w)
        else:
            states = sorted({s for u, sts in enumerate(self.sup) if self.win[u] for s in sts})
        ci, cm, D, L = self.cint_c, self.cm, self.D, self.L
        for s in states:
            if s in self.target:
                continue
            key = ((s, 1),)
            lhs = D * L * ci.get(s, 0)
            if all(lhs <= D * cm * self.cint[s][a] + L * sum(pr * ci.get(t, 0)
                                                            for t, pr in self.pint[s][a])
                   for a in self._acts(key, {s: 1})):
                continue  # passes with Lc ≤ L_saw at every successor
            rhs = self._backup(key, {s: 1})
            lhs = self.D * Fraction(self.cint_c.get(s, 0), self.cm)
            if rhs is not None and lhs > rhs:
                raise Failed(f"corner of ({self.sname(s)}) is {lhs / self.D}, above its backup "
                             f"{rhs / self.D}")

    def ob_subsolution_fib(self):
        """The fast informed bound's α-vectors satisfy, at every non-target state s of a
        listed winning support and every a ∈ A({s}),

            α_a(s) ≤ c(s,a) + Σ_z min_{a' ∈ En(z)} Σ_{t∈z, t∉T} P(s,a,t)·α_{a'}(t)

        (α_a(t) = fib[t][a] where listed, else corners[t]; integers over fm, costs over L,
        probabilities over D). symbolic/evidence.py: summing over s ∈ supp y with weights
        y(s), L_FIB(y) ≤ y·α_a ≤ c(y,a) + Σ_z P(z|y,a)·L_FIB(y^{a,z}) for every belief y
        inside a winning support and a ∈ A(supp y) ⊆ A({s}); so the concave hull of the
        points, corners and L_FIB is a bounded sub-solution, 0 on target beliefs, and the
        point check and the lower bound may use max(L_saw, L_FIB).
        """
        if self.fib is None:
            return
        obs = self.problem.obs
        if "state_win" in self.cert:
            states = sorted(self.sw_w)
        else:
            states = sorted({s for u, sts in enumerate(self.sup) if self.win[u] for s in sts})
        D, L, fm = self.D, self.L, self.fm
        for s in states:
            if s in self.target:
                continue
            for a in self._acts(((s, 1),), {s: 1}):
                groups: dict[int, list] = {}
                for t, pr in self.pint[s][a]:
                    if t not in self.target:
                        groups.setdefault(obs[t], []).append((t, pr))
                rhs = D * fm * self.cint[s][a]
                for ts in groups.values():
                    acts = self.enabled[ts[0][0]]
                    rhs += L * min(sum(pr * self._alpha(t, b) for t, pr in ts) for b in acts)
                lhs = D * L * self._alpha(s, a)
                if lhs > rhs:
                    raise Failed(f"fib: α[{self.problem.actions[a]}] at ({self.sname(s)}) is "
                                 f"{Fraction(self._alpha(s, a), fm)}, above its backup "
                                 f"{Fraction(rhs, D * L * fm)}")

    def ob_subsolution_lattice(self):
        """Every lattice point (β, ℓ, v) has a belief b = b_{β,ℓ} whose support S(β, ℓ)
        lies in one observation and avoids T, and

            v ≤ min_{a∈A(supp b)} [c(b,a) + Σ_z P(z|b,a)·L(b^{a,z})]   (none if A = ∅)

        with L = max(L_saw, L_FIB, L_lat) (``_lhat``) and A as everywhere (``_acts``).

        symbolic/evidence.py: a belief b to which L_lat applies is exactly the mixture
        b = Σ_ℓ (Π_r weight_r)·b_{β,ℓ} (a product of per-variable mixtures), and supp
        b_{β,ℓ} ⊆ supp b. B_A L is concave within a support (homogeneous extension
        superadditive) and A(supp b) ⊆ A(supp b_{β,ℓ}), so (B_A L)(b) ≥ Σ_ℓ (Π_r weight_r)·
        (B_A L)(b_{β,ℓ}) ≥ L_lat(b): at a listed lattice belief by this check, at any other
        since Lc ≤ B_A L (the corners, by the same concavity). With the corner, fib and
        point obligations L ≤ B_A L at every belief with a winning support; L is bounded
        and 0 on target beliefs (no listed lattice belief meets T, corners are 0 there), so
        L ≤ optCost (DESIGN §6), exactly as for a sawtooth point.

        Each point is first tried with max(Lc, L_lat) ≤ L at the successors (no sawtooth
        search); passing that implies the check. Only where it fails is the full L
        evaluated (``_backup``). The first try runs batched, one base β at a time
        (``_lat_batch``: every point of β and action a at once, exactly, in integers);
        where the batch does not apply (a base whose valuations of V are not all states,
        an action whose transitions from β do not factorise over V, too many level
        vectors) the point is tried alone (``_lat_point``: ``_passes_lat``, whose
        successors are looked up one by one in ``_lat_or_lc``). Both tries compute the
        same sums (tests/test_cert_lattice.py compares them point by point). On a
        state-level Win the per-point checks and A(supp b) of a full base are pooled
        from per-state tables (``_lat_pooled``), and the reading computes the δ of a full
        base at once (``_lat_lcs``); elsewhere each point's belief is built
        (``_lat_belief``). The per-point path stays: the batch does not cover models whose
        transitions correlate the variables (tests/test_cert_lattice.py, [swap]).

        Speed (session 10, per point only; levels {0, 1/2, 1}, values from a float
        lattice iteration): RockSample[4,4] 2 592 points 0.9 s CPU, [5,5] 12 150 points
        4.2 s, [5,7] 109 350 points 77 s (under a profiler: 45 % belief updates
        ``_update``/``_bplan``, 30 % ``_lat_hat`` at 356 000 distinct successors). A
        zip/math.prod product check did not measurably help (5.3 s against 5.3 s, noisy).
        Session 11, batched: ``_lat_batch``.
        """
        lat = self.lat
        obs, index = self.problem.obs, self.index
        pts = lat.block["points"]
        self.latc: dict[tuple, Fraction] = {}
        by_base: dict[int, list[int]] = {}
        for i, (name, _, _) in enumerate(pts):
            by_base.setdefault(lat.nvid[index[name]], []).append(i)
        # how the points went: passed batched, batched then the full L, tried alone
        self.lat_stats = stats = {"batch": 0, "full": 0, "alone": 0}
        for nid in sorted(by_base):
            members = by_base[nid]
            ws, acts = None, self._lat_pooled(nid, members)
            if acts is None:  # per point: its belief, the checks on it, its A
                ws, acts = [], []
                for i in members:
                    name, ell, _ = pts[i]
                    w = self._lat_belief(i, name, (nid, tuple(ell)))
                    what = f"lattice point #{i} ({name}, {ell})"
                    if any(s in self.target for s in w):
                        raise Failed(f"{what}: its belief's support meets the target")
                    if len({obs[s] for s in w}) != 1:
                        raise Failed(f"{what}: its belief's support mixes observations")
                    ws.append(w)
                    acts.append(self._lat_acts(w))
            verdict = self._lat_batch(nid, members, acts)
            for j, (i, ok) in enumerate(zip(members, verdict)):
                stats["batch" if ok else "alone" if ok is None else "full"] += 1
                if ok is not True:  # None: not batched, tried alone; False: the full L
                    w = ws[j] if ws is not None else self._lat_belief(
                        i, pts[i][0], (nid, tuple(pts[i][1])))
                    self._lat_point(i, w, tried=ok is False)

    def _lat_pooled(self, nid: int, members: list[int]) -> list[tuple] | None:
        """The per-point checks of ``ob_subsolution_lattice`` for the points of base nid
        (support avoids T, lies in one observation) and their A(supp b), from per-state
        tables pooled over the supports; None (per point then) unless Win is state-level
        and every valuation of V is a state of nid.

        S(β, ℓ) is the set of grid states x with x_r = 0 where l_{ℓ_r} = 0, x_r = 1 where
        l_{ℓ_r} = 1 (free elsewhere), so pooling a table over x along each variable (take
        x_r = 0, take x_r = 1, or combine both) gives its OR / min / max / AND over
        S(β, ℓ) for every ℓ at once. A: a listed support keeps its verified Allow (as in
        ``_acts``; a listed support is some S(β, ℓ) iff its states have one non-V part, its
        values of V follow a pattern 0/1/both per variable and it has 2^#both states);
        any other is sw_allow(V) = ∩_{s∈V} sw_allow({s}) (``_lat_acts``), an AND of
        per-state action bitmasks.
        """
        lat = self.lat
        k, m1, lv, big_m = lat.k, len(lat.lv), lat.lv, lat.M
        n_act = len(self.problem.actions)
        if "state_win" not in self.cert or not 0 < k <= 10 or m1 ** k > 1 << 20 or n_act > 62:
            return None
        grid = self._lat_grid(nid)
        if grid is None:
            return None
        obs, shape = self.problem.obs, (2,) * k
        one = self.__dict__.setdefault("lat_one", {})
        masks = []
        for s in grid:
            a = one.get(s)
            if a is None:
                a = one[s] = frozenset(self.sw_allow(frozenset((s,))))
            masks.append(sum(1 << x for x in a))
        meets = _pool(np.array([s in self.target for s in grid]).reshape(shape), lv,
                      np.logical_or)
        ob = np.array([obs[s] for s in grid], dtype=np.int64).reshape(shape)
        lo, hi = _pool(ob, lv, np.minimum), _pool(ob, lv, np.maximum)
        allowed = _pool(np.array(masks, dtype=np.int64).reshape(shape), lv, np.bitwise_and)
        listed = self._lat_listed()
        pts, out, of_mask = self.lat.block["points"], [], {}
        for i in members:
            name, ell, _ = pts[i]
            at = tuple(ell)
            if meets[at] or lo[at] != hi[at]:
                what = f"lattice point #{i} ({name}, {ell})"
                raise Failed(f"{what}: its belief's support meets the target" if meets[at]
                             else f"{what}: its belief's support mixes observations")
            u = listed.get((nid, tuple(0 if lv[j] == 0 else 1 if lv[j] == big_m else 2
                                       for j in at)))
            if u is not None:
                out.append(self.allow.get(u, ()))
                continue
            mask = int(allowed[at])
            got = of_mask.get(mask)
            if got is None:
                got = of_mask[mask] = tuple(a for a in range(n_act) if mask >> a & 1)
            out.append(got)
        return out

    def _lat_listed(self) -> dict[tuple, int]:
        """{(non-V part, pattern): listed support u} for the listed supports that are some
        S(β, ℓ): one non-V part, per variable the values {0} / {1} / {0, 1} (pattern 0 / 1
        / 2), and 2^#{pattern 2} states (then V is the whole product set)."""
        got = getattr(self, "lat_listed", None)
        if got is None:
            lat, got = self.lat, {}
            for u, sts in enumerate(self.sup):
                nids = {lat.nvid[s] for s in sts}
                if len(nids) != 1:
                    continue
                pat = []
                for r in range(lat.k):
                    vals = {bool(lat.bits[s][r]) for s in sts}
                    pat.append(2 if len(vals) == 2 else int(vals.pop()))
                if len(sts) == 1 << pat.count(2):
                    got[(nids.pop(), tuple(pat))] = u
            self.lat_listed = got
        return got

    def _lat_acts(self, w: dict[int, int]) -> tuple[int, ...]:
        """A(supp b) of a lattice belief: ``_acts``, except on a state-level Win for a
        support that is not listed, where sw_allow(V) = {a enabled in V | post(V, a) ⊆ W}
        (V ⊆ W, else ∅) is the intersection over s ∈ V of sw_allow({s}) (both conditions
        are per state), computed from cached singletons."""
        sup = frozenset(w)
        if "state_win" not in self.cert or sup in self.sid:
            key = tuple(w.items())
            self.updates.clear()  # a point's updates serve only its own check
            return self._acts(key, w)
        one = self.__dict__.setdefault("lat_one", {})
        got = None
        for s in sup:
            a = one.get(s)
            if a is None:
                a = one[s] = frozenset(self.sw_allow(frozenset((s,))))
            got = a if got is None else got & a
            if not got:
                break
        return tuple(sorted(got))

    def _lat_point(self, i: int, w: dict[int, int], tried: bool = False) -> None:
        """Check lattice point #i (belief w) alone: ``_passes_lat`` (skipped when the batch
        already found it fails), then the full backup with ``_lhat``."""
        name, ell, text = self.lat.block["points"][i]
        if len(self.latc) > 200_000:  # memory: keep the cache local
            self.latc.clear()
        key = tuple(w.items())
        self.updates.clear()  # one point's updates and plans serve only its own check
        self.bplans.clear()  # (each ℓ has its own support)
        v = _rat(text)
        if not tried and self._passes_lat(key, w, v):
            return
        tot = sum(w.values())
        lhs, rhs = self.D * tot * v, self._backup(key, w)
        if rhs is not None and lhs > rhs:
            raise Failed(f"lattice point #{i} ({name}, {ell}): value {text} is above its "
                         f"backup {rhs / (self.D * tot)}")

    # -- the batched first try ------------------------------------------------------------
    def _lat_batch(self, nid: int, members: list[int], acts: list[tuple]) -> list:
        """The first try of ``ob_subsolution_lattice`` for the points ``members`` of base
        nid (A(supp b) of each in ``acts``), all level vectors ℓ at once. Returns per point
        True (passes: D·Σw·v ≤ D·C(w,a)/L + Σ_z L̂(u_z) with L̂ = max(Lc, L_lat) for every
        a ∈ A), False (fails that for some a: the full L decides) or None (not batched).

        Exactness. Write G = {0,1}^V for the valuations of V (all states of β, else None
        for every point), f_i(1) = a_i, f_i(0) = M − a_i for level l_i = a_i/M, so the
        unnormalised lattice belief is w_ℓ(x) = Π_r f_{ℓ_r}(x_r) on G (0 off S(β, ℓ); the
        check is homogeneous of degree 1 in w, so w_ℓ need not be canonical), Σw_ℓ = M^k.
        For an action a and observation z let A(x, y) = P(β x, a, β' y) (integers over D)
        over the successors in z, all of one non-V part β' (else None for a). If A is a
        product, A(x, y) = c·Π_r K_r(x_r, y_r), then the successor u_z of w_ℓ is
        u_z(y) = c·Π_r g_r(ℓ_r, y_r), g_r(i, y) = Σ_x f_i(x)·K_r(x, y): a product of its
        marginals μ_r = g_r(ℓ_r, 1)/T_r(ℓ_r), T_r = g_r(·, 0) + g_r(·, 1), so L_lat
        applies to it (zero when some T_r(ℓ_r) = 0: z does not follow b under a) and, as
        in ``_lat_hat``, Σu_z·(L_lat − Lc)(u_z) = c·Σ_ℓ' Π_r E_r(ℓ_r, ℓ'_r)·δ(β', ℓ')/Λ^k
        with E_r(i, j) = Λ·T_r(i)·weight_j(μ) (Λ = lcm of the level gaps, so E_r is an
        integer matrix with at most two entries per row): one mode product per variable
        on the dense table of δ·Q (Q: a common denominator, 0 where unlisted). The linear
        part D·C(w_ℓ, a)/L + Lc(u) = Σ_x w_ℓ(x)·q(x)/(L·cm) is the same mode products
        with the matrix f on q(x) = D·cm·C(βx, a) + L·Σ_t P(βx, a, t)·corner(t).
        Everything is then Python integers (numpy object arrays), compared exactly.

        A is a product iff each unfolding along one pair (x_r, y_r) has rank ≤ 1: with A0
        = A(p0) > 0 the largest entry, A(p)·A0 = A(p with r at p0)·A(p0 with r at p) for
        all p and r gives, applied mode by mode, A(p)·A0^(k−1) = Π_r K_r(p_r) where K_r is
        the fibre through p0 (int64: entries ≤ A0 and A0² < 2^62, else None).

        Speed (session 11; whole ``surecost check``, CPU s user+sys, A/B back to back on
        a loaded 2-core machine): RockSample[5,7] (109 350 points, levels {0, 1/2, 1}, all
        batched) 90.2 / 81.3 s per point against 10.6 / 11.4 s batched, max RSS 558 MB
        against 261 MB; RockSample[5,5] (156 250 points, five levels) 125.5 s against
        8.3 s; RockSample[7,8] (115 MB certificate, one run each) 694.7 s and 1.96 GB
        per point against 51.0 s and 1.08 GB batched. What is left is mostly the
        object-array mode products (``_mode``) and Python set-up per (base, action).
        """
        lat = self.lat
        k, m1 = lat.k, len(lat.lv)
        none = [None] * len(members)
        if k == 0 or k > 10 or m1 ** k > 1 << 20:
            return none
        grid = self._lat_grid(nid)
        if grid is None:
            return none
        pts, M, D, L, cm = lat.block["points"], lat.M, self.D, self.L, self.cm
        pos = [np.ravel_multi_index(tuple(pts[i][1]), (m1,) * k) for i in members]
        vs = [_rat(pts[i][2]) for i in members]
        vn = np.array([v.numerator for v in vs], dtype=object)
        vd = np.array([v.denominator for v in vs], dtype=object)
        lam, q = self._lat_consts()
        lamk = lam ** k
        fmat = [[M - a, a] for a in lat.lv]  # f_i(0), f_i(1)
        ok: dict[int, np.ndarray | None] = {}
        for a in sorted(set().union(*acts)):
            ok[a] = self._lat_action(grid, a, fmat, lam, q)
            if ok[a] is None:
                continue
            lin, kids, cd = ok[a]
            lin, kids = lin.flat[pos], kids.flat[pos]
            # D·M^k·v ≤ lin/(L·cm) + kids/(cd·Λ^k·Q), times L·cm·cd·Λ^k·Q·vd
            lhs = (D * M ** k * L * cm * cd * lamk * q) * vn
            rhs = vd * (lin * (cd * lamk * q) + kids * (L * cm))
            ok[a] = lhs <= rhs
        out = []
        for j, need in enumerate(acts):
            if any(ok[a] is None for a in need):
                out.append(None)
            else:
                out.append(all(ok[a][j] for a in need))
        return out

    def _lat_grid(self, nid: int) -> list[int] | None:
        """The states of base nid by valuation of V (index Σ_r x_r·2^(k−1−r)), None when
        some valuation is not a state."""
        lat = self.lat
        out = []
        for b in product((0, 1), repeat=lat.k):
            s = lat.where.get((nid, b))
            if s is None:
                return None
            out.append(s)
        return out

    def _lat_consts(self) -> tuple[int, int]:
        """(Λ, Q): Λ the lcm of the level gaps (over M), Q the lcm of the δ denominators;
        on first use also ``lat_delta``: per base the dense table δ(β, ℓ)·Q over all ℓ
        (0 where unlisted; no entry for a base without listed points)."""
        got = getattr(self, "lat_consts", None)
        if got is None:
            lat = self.lat
            k, m1 = lat.k, len(lat.lv)
            lam = lcm(*(b - a for a, b in zip(lat.lv, lat.lv[1:])))
            q = lcm(1, *(d.denominator for d in lat.points.values()))
            got = self.lat_consts = (lam, q)
            self.lat_delta: dict[int, np.ndarray] = {}
            for (b, ell), d in lat.points.items():
                tab = self.lat_delta.get(b)
                if tab is None:
                    tab = self.lat_delta[b] = np.zeros((m1,) * k, dtype=object)
                tab[ell] = d.numerator * (q // d.denominator)
        return got

    def _lat_action(self, grid: list[int], a: int, fmat: list, lam: int, q: int):
        """For action a from the base with states ``grid``: (lin, kids, cd) as dense tables
        over ℓ (``_lat_batch``: lin over L·cm, kids = cd·Σ_z c_z·max(0, X_z) over
        cd·Λ^k·Q), or None when the batch does not apply."""
        lat = self.lat
        k, nvid, bits = lat.k, lat.nvid, lat.bits
        obs, ci, D, L, cm = self.problem.obs, self.cint_c, self.D, self.L, self.cm
        n = len(grid)
        qv = np.zeros(n, dtype=object)
        by_z: dict[int, tuple[int, np.ndarray]] = {}
        for x, s in enumerate(grid):
            row = self.pint[s].get(a)
            if row is None:
                continue  # a is not enabled at s: not in A of any support holding s
            qv[x] = D * cm * self.cint[s][a] + L * sum(pr * ci.get(t, 0) for t, pr in row)
            for t, pr in row:
                z = obs[t]
                got = by_z.get(z)
                if got is None:
                    got = by_z[z] = (nvid[t], np.zeros((n, n), dtype=np.int64))
                elif got[0] != nvid[t]:
                    return None  # two non-V parts in one observation
                y = 0
                for bit in bits[t]:
                    y = 2 * y + (1 if bit else 0)
                if pr >= 1 << 31:
                    return None
                got[1][x, y] += pr
        lin = qv.reshape((2,) * k)
        for r in range(k):
            lin = _mode(lin, fmat, r)
        kids, cd, terms = 0, 1, []
        for z, (nz, amat) in by_z.items():
            fac = _factor(amat, k)
            if fac is None:
                return None
            c, ks = fac
            delta = self.lat_delta.get(nz)
            if delta is None:
                continue  # no listed point on β': L_lat = Lc there
            x = delta
            for r, kr in enumerate(ks):
                x = _mode(x, _emat(kr, fmat, lat.lv, lam), r)
            terms.append((c, np.where(x > 0, x, 0)))
            cd = lcm(cd, c.denominator)
        for c, x in terms:
            kids = kids + x * (c.numerator * (cd // c.denominator))
        if isinstance(kids, int):
            kids = np.zeros(lin.shape, dtype=object)
        return lin, kids, cd

    def ob_subsolution_points(self):
        """Every point (b, v) has a support inside one observation avoiding T, and
        v ≤ min_{a∈A(supp b)} [c(b,a) + Σ_z P(z|b,a)·L(b^{a,z})], L = max(L_saw, L_FIB,
        L_lat) (``_lhat``; the fib and the lattice where given).

        symbolic/evidence.py: since L_saw ≤ L (the concave hull of points and corners) this
        gives v ≤ (B_A L)(b); B_A L is concave within a support (homogeneous extension
        superadditive) and A(supp b) ⊆ A(supp b_j) for supp b_j ⊆ supp b, so L ≤ B_A L at
        every belief with a winning support; L is bounded and 0 on target beliefs, hence
        L ≤ optCost (DESIGN §6).

        A point with a ``witness`` map is checked with L_j(b^{a,z}) (witness j of (a, z);
        Lc where none is given) in place of L_saw: L_j ≤ L_saw, so passing that (stronger)
        check implies the one above, with one interpolation per successor (linear time).
        """
        obs = self.problem.obs
        # Memory: the belief updates of a point serve only its own check (its A(supp b), the
        # witness pass, the fallback backup), and the update plans only the points of one
        # support; so points go support by support and both caches are per point / support
        # (kept for all, they took most of the memory: 8 GB on a 131 MB certificate).
        order = sorted(range(len(self.points)), key=lambda i: tuple(self.points[i][0]))
        last = None
        for i in order:
            w, key, v = self.points[i]
            self.updates.clear()
            if tuple(w) != last:
                last = tuple(w)
                self.bplans.clear()
            if any(s in self.target for s in w):
                raise Failed(f"point #{i}: its support meets the target")
            if len({obs[s] for s in w}) != 1:
                raise Failed(f"point #{i}: its support mixes observations")
            if self.pwit[i] is not None and self._passes_wit(key, w, v, self.pwit[i]):
                continue
            rhs = self._backup(key, w, self.pwit[i])
            lhs = self.D * sum(w.values()) * v
            if rhs is not None and lhs > rhs:
                tot = self.D * sum(w.values())
                raise Failed(f"point #{i}: value {v} is above its backup {rhs / tot}")

    def ob_subsolution_lower(self):
        """The claimed lower bound is ≤ Σ_z P(z)·L(b_z) over the initial beliefs, L =
        max(L_saw, L_FIB, L_lat) (``_lhat``), or ≤ the ``lower_dag`` roots' value, when that
        is larger.

        L ≤ optCost (the obligations above, symbolic/evidence.py); the initial
        distribution splits by observation, so optCost = Σ_z P(z)·optCost(b_z) (DESIGN §1).
        """
        total = Fraction(0)
        for pz, b in self.problem.initial_beliefs:
            den = lcm(*(Fraction(pr).denominator for _, pr in b))
            w = {s: int(pr * den) for s, pr in b}
            g = gcd(*w.values())
            key = tuple(sorted((s, k // g) for s, k in w.items()))
            total += pz * self._lhat(key) / sum(k for _, k in key)
        self.sub_lower = total
        best = max(total, getattr(self, "lower", total))  # lower_dag's B^k value, if any
        lo = self.cert["claim"]["lower"]
        if lo == "inf" or Fraction(lo) > best:
            raise Failed(f"claimed lower {lo} is above the sub-solution's value {total}"
                         + (f" and the lower_dag's {self.lower}" if best != total else ""))

    # -- finite-state controller (upper bound) --------------------------------------------
    def ob_fsc_actions(self):
        """Every pair (n, s) of the product chain reachable from the initial pairs (and from
        the ``continue`` leaves of ``upper_dag``) outside T has its node's action enabled in
        s, and ``next[n][O(t)]`` is defined for every successor t; every node is used.

        Then the FSC is a strategy and G×σ a finite Markov chain on these pairs
        (symbolic/evidence.py, "upper bound = a finite-state controller"; DESIGN §6).
        """
        if not self.cert["claim"]["almost_sure"]:
            raise Failed("an FSC given for a claim that is not almost sure")
        self._prepare_dags()
        p, fsc = self.problem, self.cert["fsc"]
        nodes, ids = fsc["nodes"], self._obs_ids()
        self.fact, self.fnext = [], []
        for i, nd in enumerate(nodes):
            a = self.act_id.get(nd["action"])
            if a is None:
                raise Failed(f"fsc node #{i}: unknown action [{nd['action']}]")
            nxt = {}
            for zn, j in nd["next"].items():
                if zn not in ids:
                    raise Failed(f"fsc node #{i}: unknown observation {zn!r}")
                if j >= len(nodes):
                    raise Failed(f"fsc node #{i}: next node #{j}, but only {len(nodes)} exist")
                nxt[ids[zn]] = j
            self.fact.append(a)
            self.fnext.append(nxt)
        starts = []
        init = fsc.get("initial")
        if init is not None:
            want = {p.obs_names[p.obs[b[0][0]]]: b for _, b in p.initial_beliefs}
            if set(init) != set(want):
                raise Failed(f"fsc initial nodes are given for {sorted(init)}, the initial "
                             f"observations are {sorted(want)}")
            for zn, b in want.items():
                if init[zn] >= len(nodes):
                    raise Failed(f"fsc initial node #{init[zn]}, but only {len(nodes)} exist")
                starts += [(init[zn], s) for s, _ in b]
        for i, n in getattr(self, "conts", []):
            if n >= len(nodes):
                raise Failed(f"upper_dag leaf #{i} continues in fsc node #{n}, but only "
                             f"{len(nodes)} exist")
            starts += [(n, s) for s in self.uw[i]]
        self.fedges: dict[tuple[int, int], list] = {}
        todo = list(dict.fromkeys(starts))
        seen = set(todo)
        while todo:
            n, s = todo.pop()
            if s in self.target:
                self.fedges[(n, s)] = []
                continue
            a = self.fact[n]
            if a not in p.succ[s]:
                raise Failed(f"fsc node #{n} plays [{p.actions[a]}], not enabled in "
                             f"({self.sname(s)})")
            out = []
            for t, pr in self.pint[s][a]:
                m = self.fnext[n].get(p.obs[t])
                if m is None:
                    raise Failed(f"fsc node #{n}: no next node for observation "
                                 f"{p.obs_names[p.obs[t]]!r}, which follows ({self.sname(s)}) "
                                 f"under [{p.actions[a]}]")
                out.append((m, t, pr))
                if (m, t) not in seen:
                    seen.add((m, t))
                    todo.append((m, t))
            self.fedges[(n, s)] = out
        used = {n for n, _ in seen}
        if len(used) != len(nodes):
            raise Failed(f"fsc node #{min(set(range(len(nodes))) - used)} is never reached")
        if not starts:
            raise Failed("the fsc has no initial nodes and no upper_dag leaf continues in it")

    def ob_fsc_inductive(self):
        """Values are given exactly on the reachable pairs; x = 0 on target pairs and
        x(n,s) ≥ c(s,a_n) + Σ_t δ(s,a_n)(t)·x(next[n][O(t)], t) exactly elsewhere.

        With ``fsc-reaches-target`` (σ reaches T almost surely): x ≥ c + P x with x = 0 on T
        bounds the chain's expected cost to T from above, Val(σ)(n, s) ≤ x(n, s)
        (symbolic/evidence.py; DESIGN §6, "upper bound = any finite-memory a.s. strategy").
        Scaled by D·L·M (M: lcm of the value denominators) the check is on integers.
        """
        x: dict[tuple[int, int], Fraction] = {}
        for n, nd in enumerate(self.cert["fsc"]["nodes"]):
            for name, v in nd["values"].items():
                x[(n, self._state(name, f"fsc node #{n} values"))] = _rat(v)
        if set(x) != set(self.fedges):
            n, s = min(set(x) ^ set(self.fedges))
            raise Failed(f"fsc values must be given exactly on the reachable pairs: "
                         f"({self.sname(s)}) at node #{n} is "
                         f"{'missing' if (n, s) in self.fedges else 'not reachable'}")
        self.fx = x
        big_m = lcm(1, *(v.denominator for v in x.values()))
        xi = {k: v.numerator * (big_m // v.denominator) for k, v in x.items()}
        dl, dm, el = self.D * self.L, self.D * big_m, self.L
        for (n, s), out in self.fedges.items():
            if s in self.target:
                if xi[(n, s)] != 0:
                    raise Failed(f"x({self.sname(s)}, node #{n}) = {x[(n, s)]} on a target state")
                continue
            rhs = dm * self.cint[s][self.fact[n]] + el * sum(pr * xi[(m, t)] for m, t, pr in out)
            if dl * xi[(n, s)] < rhs:
                raise Failed(f"x({self.sname(s)}, node #{n}) = {x[(n, s)]} is below "
                             f"c + Px = {Fraction(rhs, dl * big_m)}")

    def ob_fsc_reaches_target(self):
        """From every reachable pair some path of the product chain reaches a target pair.

        A finite Markov chain in which T is reachable from every state reaches T almost
        surely (paper, Markov chain Property 1), so σ is almost-sure winning and its value
        is bounded by x (symbolic/evidence.py, graph check).
        """
        pred: dict[tuple[int, int], list] = {}
        for pr, out in self.fedges.items():
            for m, t, _ in out:
                pred.setdefault((m, t), []).append(pr)
        done = {pr for pr in self.fedges if pr[1] in self.target}
        todo = list(done)
        while todo:
            for r in pred.get(todo.pop(), ()):
                if r not in done:
                    done.add(r)
                    todo.append(r)
        if len(done) != len(self.fedges):
            n, s = min(set(self.fedges) - done)
            raise Failed(f"from ({self.sname(s)}) at fsc node #{n} the target is unreachable")

    def ob_fsc_upper(self):
        """The claimed upper bound is ≥ Σ_z P(z)·Σ_s b_z(s)·x(initial[z], s) (or ≥ the
        ``upper_dag`` roots' value, when that is smaller).

        Val(σ)(b_z) = Σ_s b_z(s)·Val(σ)(initial[z], s) ≤ Σ_s b_z(s)·x(initial[z], s), and
        optCost ≤ Val(σ) for the almost-sure σ (symbolic/evidence.py, FSC.upper).
        Without ``initial`` the FSC only continues ``upper_dag`` leaves and bounds nothing.
        """
        init = self.cert["fsc"].get("initial")
        if init is None:
            self.fsc_upper = None
            return
        p = self.problem
        self.fsc_upper = sum((pz * sum((pr * self.fx[(init[p.obs_names[p.obs[b[0][0]]]], s)]
                                        for s, pr in b), Fraction(0))
                              for pz, b in p.initial_beliefs), Fraction(0))
        best = min(self.fsc_upper, getattr(self, "upper", self.fsc_upper))  # upper_dag's
        hi = self.cert["claim"]["upper"]
        if hi != "inf" and Fraction(hi) < best:
            raise Failed(f"claimed upper {hi} is below the FSC's value {self.fsc_upper}"
                         + (f" and the upper_dag's {self.upper}" if best != self.fsc_upper
                            else ""))


def _mode(t: np.ndarray, e: list, r: int) -> np.ndarray:
    """Return the mode-r product t ×_r e: out[.., i, ..] = Σ_j e[i][j]·t[.., j, ..]
    (object arrays of Python integers; zero entries of e skipped)."""
    tm = np.moveaxis(t, r, 0)
    out = np.empty((len(e),) + tm.shape[1:], dtype=object)
    for i, row in enumerate(e):
        acc = None
        for j, x in enumerate(row):
            if x:
                acc = tm[j] * x if acc is None else acc + tm[j] * x
        out[i] = 0 if acc is None else acc
    return np.moveaxis(out, 0, r)


def _factor(amat: np.ndarray, k: int) -> tuple[Fraction, list] | None:
    """Return (c, [K_r]) with amat[x, y] = c·Π_r K_r[x_r][y_r] exactly (x, y bit vectors
    of length k, bit r the r-th from the top; K_r 2×2 integer matrices with gcd 1), or
    None when amat (non-negative int64, not all 0) is no such product
    (``BoundsMixin._lat_batch``: the rank-1 test of each unfolding)."""
    t = amat.reshape((2,) * (2 * k))
    t = t.transpose([ax for r in range(k) for ax in (r, k + r)]).reshape((4,) * k)
    flat = int(np.argmax(t))
    a0 = int(t.flat[flat])
    if a0 <= 0 or a0 >= 1 << 31:  # A0² < 2^62: the products below fit in int64
        return None
    ref = np.unravel_index(flat, t.shape)
    c_num, ks = 1, []
    for r in range(k):
        tm = np.moveaxis(t, r, 0).reshape(4, -1)
        rest = tuple(int(ref[j]) for j in range(k) if j != r)
        col = int(np.ravel_multi_index(rest, (4,) * (k - 1))) if rest else 0
        fib, row = tm[:, col], tm[int(ref[r])]
        if not np.array_equal(tm * a0, np.multiply.outer(fib, row)):
            return None
        h = gcd(*(int(x) for x in fib))
        c_num *= h
        ks.append([[int(fib[0]) // h, int(fib[1]) // h], [int(fib[2]) // h, int(fib[3]) // h]])
    return Fraction(c_num, a0 ** (k - 1)), ks


def _emat(kr: list, fmat: list, lv: list[int], lam: int) -> list:
    """E_r of ``BoundsMixin._lat_batch``: row i = Λ·T·(weights of the levels around
    μ = g(i, 1)/T), g(i, y) = Σ_x f_i(x)·K_r[x][y], T = g(i, 0) + g(i, 1); a zero row
    where T = 0. The levels are located as in ``_lat_hat``."""
    big_m = lv[-1]
    out = []
    for f0, f1 in fmat:
        g0 = f0 * kr[0][0] + f1 * kr[1][0]
        g1 = f0 * kr[0][1] + f1 * kr[1][1]
        tot = g0 + g1
        row = [0] * len(lv)
        out.append(row)
        if tot == 0:
            continue
        x = g1 * big_m
        i = 0
        while i + 1 < len(lv) - 1 and lv[i + 1] * tot <= x:
            i += 1
        if lv[i] * tot == x:
            row[i] = lam * tot
        elif lv[i + 1] * tot == x:
            row[i + 1] = lam * tot
        else:
            u = lam // (lv[i + 1] - lv[i])
            row[i] = u * (lv[i + 1] * tot - x)
            row[i + 1] = u * (x - lv[i] * tot)
    return out


def _pool(t: np.ndarray, lv: list[int], op) -> np.ndarray:
    """Pool the table t over {0,1}^k into one over the level vectors: along each axis r,
    level a gives t at x_r = 0 (a = 0), at x_r = 1 (a = M) or op of both (between)."""
    big = lv[-1]
    for r in range(t.ndim):
        t0, t1 = np.take(t, 0, axis=r), np.take(t, 1, axis=r)
        both = op(t0, t1)
        t = np.stack([t0 if a == 0 else t1 if a == big else both for a in lv], axis=r)
    return t
