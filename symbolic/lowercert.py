"""Exact certification of the point-based lower bound in integers, with witnesses (DESIGN §6).

``bounds.certify_lower`` delegates here. Input: the corners (exact, already repaired by
``bounds.exact_corners``) and the float points of the search (``bounds._Lower``). Output:
an exact :class:`evidence.SubSolution` whose points all pass

    v ≤ min_{a ∈ Allow(supp b)} [ c(b, a) + Σ_z P(z | b, a) · L_j(b^{a,z}) ]          (*)

where L_j(b') = Lc(b') + max(0, λ_j(b')·(v_j − Lc(b_j))) is the sawtooth term of one
*witness* point j per successor (λ_j(b') = min_{s ∈ supp b_j} b'(s)/b_j(s)). Since
L_j ≤ L_saw (one term of the max), (*) implies the sub-solution condition of
``evidence.SubSolution`` with the full sawtooth, hence L ≤ optCost (DESIGN §6). The
witness j of every (point, action, observation) is recorded in ``SubSolution.witness``;
the checker (``checker/bounds.py``) then evaluates one interpolation per successor.

Arithmetic. Beliefs are canonical integer vectors w (``beliefs.py``, b = w/Σw); corner
and point values are integers over one common denominator Q (values are on the 2^-30
grid, corners too or integers), so with δ̂_j = Σw_j·v_j − Σ_s w_j(s)·corner(s) (times Q),
the homogeneous sawtooth term of a successor w' is

    Σw'·L_j(w'/Σw') · Q = Σ_s w'(s)·Q·corner(s) + max(0, (n/d)·δ̂_j),   n/d = min_s w'(s)/w_j(s)

(the minimum found by integer cross-multiplication). Checking (*) at a point w, scaled
by D·L·Q·Σw (probabilities P/D, costs C/L, ``beliefs.IntModel``), reads

    L·D·Σw·V  ≤  Q·D·C(w, a) + Σ_z L·g_z·(Σ_s w'_z(s)·Qcorner(s)) + ⌊L·g_z·n_z·δ̂_z / d_z⌋,

with u|z = g_z·w'_z the unnormalised successor. Rounding each last term down only
lowers the right-hand side, so passing the integer check implies (*) exactly. No
Fraction appears in the loop; floats only *choose* the witness: first the point whose
float lift the search used for that successor when it computed v (``bounds._Lower.hint``,
one exact λ; where the hint says L_FIB gave that value, the FIB term alone), else (or
when the check fails with those) the float-best λ·(v − Lc) over the live points of the
successor's class whose support lies inside the successor's
(support bits; the others have λ = 0), top few evaluated exactly. The cost and corner
terms of an action are summed from the point's own weights (Σ_s w(s)·[Q·D·C(s, a) +
L·Σ_{t ∉ T} P(s, a, t)·Qcorner(t)], the same integer as over the successors), so an
action that passes on them needs no successor beliefs.

Fast informed bound (``lower.fib_exact``, from :func:`exact_fib`): each successor's term is
the larger of its witness term and max(0, Q·(L_FIB − Lc)) (homogeneous, integers: Q·α are
integers; witness ``SubSolution.FIB``), so (*) is checked with max(L_j, L_FIB) ≤
max(L_saw, L_FIB) (``evidence.SubSolution``'s FIB argument; the α check itself is
:func:`exact_fib`'s and the checker's ``subsolution-fib``).

Before any successor belief, an action also passes on the FIB's own backup: with witness
FIB at each successor, c(b, a) + Σ_z P(z)·max(Lc, L_FIB)(b^{a,z}) ≥ Σ_s b(s)·α_a(s) (the
min over a' of a sum over s is ≥ the sum of the mins, then :func:`exact_fib`'s condition
at each s), so v ≤ Σ_s b(s)·α_a(s) in integers suffices (noisy Hallway2: −15 % check time).

Dropping a failing point can only lower the witness terms of points that used it, so
those are checked again until a fixpoint (the surviving points pass with surviving
witnesses only).

Memo. The last check's result stays on ``lower`` (same corners): a point at the same
integer belief whose value is not above the one that passed, and whose witnesses are
candidates again with values not below theirs then, passes with the same witnesses
(λ_j depends on the beliefs only, δ̂_j grows with v_j, the left side did not grow). It is
registered as a user of those witnesses, so it is checked again if one is dropped. A
check therefore costs time per point added or raised since the last one.
"""

from __future__ import annotations

import math
import time
from fractions import Fraction
from math import gcd, lcm
from operator import mul

import numpy as np

from .evidence import SubSolution

SCALE_BITS = 30
FIBW = SubSolution.FIB  # the witness "valued by L_FIB"
COMPILE_AT = 40  # compile a (support, action) update from its 40th use (see ``step``)


def _weights(xs) -> list[int]:
    """Integer weights proportional to the positive floats ``xs``, each to 31 bits.

    Relative (not absolute) rounding: x = m·2^e (frexp) becomes ⌊m·2^31⌋·2^(e − e_min),
    so tiny belief entries keep their ratios to the other points' entries, on which the
    sawtooth's λ = min_s b'(s)/b_j(s) depends (an absolute 2^-30 grid turns an entry of
    1e-20 into 2^-30 and λ into nearly 0 at every belief with such small entries).
    """
    fr = [math.frexp(float(x)) for x in xs]
    emin = min(e for _, e in fr)
    return [int(mm * (1 << 31)) << (e - emin) for mm, e in fr]


def _floats(ws) -> np.ndarray:
    """Float copy of integer weights divided by the largest (tiny ones may become 0)."""
    top = max(ws).bit_length()
    if top > 1000:
        sh = top - 1000
        ws = [w >> sh for w in ws]
    f = np.array(ws, dtype=float)
    return f / f.max()


def point_actions(problem, win, u) -> tuple[int, ...]:
    """The actions checked at a point of support ``u``: Allow(u) for a listed winning
    support, else (a point whose support the search pruned, ``bounds._prune``) every
    action enabled in all of u. The latter contains the checker's A(u) for an unlisted
    support (enabled in all of u minus actions reaching a losing support), so a point
    that passes here passes there too."""
    try:
        return win.allow[u]
    except (KeyError, TypeError):
        pass
    cache = win.__dict__.setdefault("_point_actions", {})
    got = cache.get(u)
    if got is None:
        en = None
        for s in u:
            e = set(problem.enabled(s))
            en = e if en is None else en & e
        got = cache[u] = tuple(sorted(en or ()))
    return got


def _direct(im, key: tuple, a: int):
    """``(C, live, tgt)`` of ``IntModel.compiled`` without generating code: the same
    integers (u(t) = Σ_s w(s)·P[s][a][t], per observation divided by its gcd), for
    supports met once or twice (pruned points have their own supports, and compiling
    one function costs ~10 ms)."""
    trans, obs, target, cost = im.trans, im.obs, im.target, im.cost
    c = 0
    acc: dict[int, int] = {}
    for s, w in zip(key[0::2], key[1::2]):
        c += w * cost[s][a]
        for t, p, _ in trans[s][a]:
            acc[t] = acc.get(t, 0) + w * p
    groups: dict[int, list[int]] = {}
    for t in sorted(acc):
        groups.setdefault(obs[t], []).append(t)
    live, tgt = [], []
    for z in sorted(groups):
        ts = groups[z]
        vals = [acc[t] for t in ts]
        g = gcd(*vals)
        flat = []
        for t, v in zip(ts, vals):
            flat.append(t)
            flat.append(v // g)
        (tgt if ts[0] in target else live).append((g, tuple(flat)))
    return c, tuple(live), tuple(tgt)


def _intmodel(m):
    im = getattr(m, "_intmodel", None)
    if im is None:
        from .beliefs import IntModel

        im = m._intmodel = IntModel(m.problem)
    return im


class _ClassPoints:
    """Float selection data of the points of one observation class (rows = points)."""

    __slots__ = ("ids", "inv", "pad", "dl", "live", "mask", "w")

    def __init__(self, ids, xs, dl, d):
        from .bounds import support_bits

        n = len(ids)
        self.ids = np.array(ids, dtype=np.int64)
        x = np.zeros((n, d))
        self.w = (d + 63) // 64
        self.mask = np.zeros((n, self.w), dtype=np.uint64)
        for r, (pos, vals) in enumerate(xs):
            x[r, pos] = vals
            self.mask[r] = support_bits(np.asarray(pos, dtype=np.int64), self.w)
        posm = x > 0
        self.inv = np.where(posm, 1.0 / np.where(posm, np.maximum(x, 1e-300), 1.0), 0.0)
        self.pad = np.where(posm, 0.0, np.inf)
        self.dl = np.array(dl)
        self.live = self.dl.copy()

    def within(self, pz: np.ndarray) -> np.ndarray:
        """The rows whose support lies inside the positions ``pz`` (the others have λ = 0)."""
        from .bounds import support_bits

        nm = ~support_bits(pz, self.w)
        bad = self.mask[:, 0] & nm[0]
        for k in range(1, self.w):
            bad |= self.mask[:, k] & nm[k]
        return np.flatnonzero(bad == 0)


def certify_lower(problem, win, m, corners: dict[int, Fraction], lower,
                  deadline: float | None = None, max_points: int | None = None,
                  ties: int = 4):
    """Return an exact :class:`SubSolution` with witnesses (failing points dropped), or None.

    None when the deadline passes first. See the module docstring for the check. Every
    point is a candidate unless ``max_points`` is given (then the largest lifts v − Lc;
    a cap drops points whose parents rely on them, so it costs far more than it saves).
    Per successor, the points whose float term is within 10^-9 of the float best (at
    most ``ties``) are evaluated exactly and the exact best becomes the witness.
    """
    im = _intmodel(m)
    D, Lsc = im.D, im.L
    obs = problem.obs
    sc = 1 << SCALE_BITS
    Q = lcm(sc, *(Fraction(v).denominator for v in corners.values()))
    qc = [0] * problem.n_states
    for s, v in corners.items():
        v = Fraction(v)
        qc[s] = v.numerator * (Q // v.denominator)
    cz = {z: np.array([qc[int(s)] / Q for s in st]) for z, st in m.cls.items()}
    # the fast informed bound (evidence.SubSolution.fib): Q·α per listed state, or None
    fib = getattr(lower, "fib_exact", None)
    fq = None if not fib else {
        s: {a: int(v * Q) for a, v in row.items()} for s, row in fib.items()}
    fib_cache: dict = {}
    fmat: dict = {}  # class -> (actions, Q·α / Q as floats: actions x class positions)

    def fib_floats(z):
        got = fmat.get(z)
        if got is None:
            st = m.cls[z].tolist()
            acts = next((tuple(fq[t]) for t in st if t in fq), None)
            mat = None if acts is None else np.array(
                [[fq[t][a] / Q if t in fq else qc[t] / Q for t in st] for a in acts])
            got = fmat[z] = (acts, mat)
        return got

    ffl_cache: dict = {}  # successor key -> (float gain of L_FIB over Lc, candidate actions)

    def fterm(ck, num: int = 0, den: int = 1) -> int:
        """max(0, Q·(L_FIB − Lc)) at the successor with weights ck (homogeneous), or a
        smaller non-negative integer (0 where floats show no gain; always sound: a lower
        successor term only lowers the right-hand side). Floats choose the candidate
        actions of the min (within 10^-6 of the float minimum); the value is exact over
        them (the exact minimum is among them: float errors are ~10^-15 relative).
        ``num/den``: the witness term it is compared with (same units); 0 without the
        exact sums where the float gain is below it by a relative 10^-6 (the caller takes
        the larger, so that 0 changes nothing)."""
        got = fib_cache.get(ck)
        if got is not None:
            return got
        fl = ffl_cache.get(ck)
        sts, ws = ck[0::2], ck[1::2]
        if fl is None:
            acts, mat = fib_floats(obs[sts[0]])
            fl = (0.0, None)
            if acts is not None:
                pz = pos_cache.get(sts)
                if pz is None:
                    pz = pos_cache[sts] = pos[list(sts)]
                xf = _floats(ws)
                vals = mat[:, pz] @ xf
                basef = float(cz[obs[sts[0]]][pz] @ xf)
                fmin = float(vals.min())
                if np.isfinite(fmin) and fmin > basef * (1 + 1e-9) + 1e-300:
                    fl = (fmin - basef, [a for a, v in zip(acts, vals.tolist())
                                         if v <= fmin * (1 + 1e-6) + 1e-300])
            ffl_cache[ck] = fl
            if fl[1] is None:
                fib_cache[ck] = 0
                return 0
        if fl[1] is None:
            return 0
        if num > 0 and fl[0] < num / (den * Q * max(ws)) * (1 - 1e-6):
            return 0  # (not cached: a smaller witness term may ask again)
        base = sum(w * qc[t] for t, w in zip(sts, ws))
        f = min(sum(w * (fq[t][a] if t in fq else qc[t])
                    for t, w in zip(sts, ws)) for a in fl[1])
        got = fib_cache[ck] = max(0, f - base)
        return got
    pts = []
    hints = getattr(lower, "hint", None)
    for z in m.cls:
        hz = hints.get(z) if hints is not None else None
        for r, ((u, x), v) in enumerate(zip(lower.beliefs[z], lower.value[z])):
            pts.append((z, u, x, v, r, hz[r] if hz is not None else None))
    if max_points is not None and len(pts) > max_points:
        pts.sort(key=lambda p: -(p[3] - float(cz[p[0]] @ p[2])))
        pts = pts[:max_points]
    # P[i] = (z, u, key, W, Vq, delta, {s: w}) ; delta = W·Vq − Σ w·qc  (> 0)
    P = []
    seen: dict = {}
    of_row: dict = {}  # (class, row of lower) -> index in P
    hint = []  # per P entry: the search's witnesses {(action, class): row of lower}
    qs = Q >> SCALE_BITS
    # the integer form of each float point and its exact output, kept on ``lower`` for the
    # next check (same corners): (class, row) -> (v, entry), key -> (vq, output point)
    prep = getattr(lower, "_prep", None)
    if prep is None or prep[0] != Q or prep[1] != qc:
        prep = (Q, qc, {}, {})
    for z, u, x, v, row, h in pts:
        got = prep[2].get((z, row))
        if got is not None and got[0] == v:
            ent = got[1]
        else:
            idx = m.local(z, u)
            st = m.cls[z][idx]
            ws = _weights(x[idx])
            g = 0
            for w in ws:
                g = gcd(g, w)
            if g > 1:
                ws = [w // g for w in ws]
            sts = [int(s) for s in st]
            key = tuple(y for pair in zip(sts, ws) for y in pair)
            W = sum(ws)
            y = v * (1 - 1e-7)
            vq = (math.floor(y * sc) if y > 0 else 0) * qs
            delta = W * vq - sum(w * qc[s] for s, w in zip(sts, ws))
            ent = (key, W, vq, delta, dict(zip(sts, ws))) if delta > 0 else None
            prep[2][(z, row)] = (v, ent)
        if ent is None:
            continue
        key, W, vq, delta, wd = ent
        k0 = seen.get(key)
        if k0 is not None:  # float points that round to one belief: keep the largest value
            of_row[(z, row)] = k0
            if vq > P[k0][4]:
                P[k0] = (z, u, key, W, vq, delta, P[k0][6])
                hint[k0] = h
            continue
        seen[key] = of_row[(z, row)] = len(P)
        P.append((z, u, key, W, vq, delta, wd))
        hint.append(h)
    n = len(P)
    alive = [True] * n
    # float selection data per observation class, built when a witness is first looked
    # up there (with the reused results and the search's witnesses, often never)
    members: dict[int, list] = {}
    for i, e in enumerate(P):
        members.setdefault(e[0], []).append(i)
    pos = m.pos
    cls: dict = {}
    row_of: dict = {}

    def cls_of(z):
        cp = cls.get(z, 0)
        if cp != 0:
            return cp
        ids = members.get(z)
        if not ids:
            cp = cls[z] = None
            return cp
        xs, dl = [], []
        for i in ids:
            _, _, key, W, _, delta, _ = P[i]
            f = _floats(key[1::2])
            xs.append((pos[list(key[0::2])], f / f.sum()))
            dl.append(delta / (W * Q))
        cp = cls[z] = _ClassPoints(ids, xs, dl, len(m.cls[z]))
        for r, i in enumerate(ids):
            row_of[i] = (cp, r)
            if not alive[i]:
                cp.live[r] = -1.0
        return cp

    pos_cache: dict = {}
    best_cache: dict = {}  # successor key -> (j, lift numerator, lift denominator)

    def best(ck):
        """Return (j, num, den) with num/den = λ_j(ck)·δ̂_j (homogeneous) maximal, or j = -1."""
        got = best_cache.get(ck)
        if got is not None and (got[0] < 0 or alive[got[0]]):
            return got
        sts = ck[0::2]
        cp = cls_of(obs[sts[0]])
        if cp is None:
            got = best_cache[ck] = (-1, 0, 1)
            return got
        pz = pos_cache.get(sts)
        if pz is None:
            pz = pos_cache[sts] = pos[list(sts)]
        ws = ck[1::2]
        bj, bn, bd = -1, 0, 1
        rr = cp.within(pz)
        if not len(rr):
            got = best_cache[ck] = (bj, bn, bd)
            return got
        xv = np.zeros(cp.inv.shape[1])
        xv[pz] = _floats(ws)
        lam = (xv * cp.inv[rr] + cp.pad[rr]).min(axis=1) * cp.live[rr]
        r0 = int(lam.argmax())
        top = lam[r0]
        if not top > 0:
            got = best_cache[ck] = (bj, bn, bd)
            return got
        part = rr[np.flatnonzero(lam >= top * (1 - 1e-9))[:ties]] if len(lam) > 1 else rr[:1]
        cd = dict(zip(sts, ws))
        for r in part:
            j = int(cp.ids[r])
            got = lift(j, cd)
            if got is not None and got[0] * bd > bn * got[1]:
                bj, (bn, bd) = j, got
        got = best_cache[ck] = (bj, bn, bd)
        return got

    def lift(j, cd):
        """(num, den): the exact homogeneous lift λ_j·δ̂_j at the successor with weights
        cd = {s: w}, or None when supp b_j is not inside it."""
        num = den = None
        for s, k in P[j][6].items():
            x = cd.get(s)
            if x is None:
                return None
            if num is None or x * den < num * k:
                num, den = x, k
        return num * P[j][5], den

    users: dict[int, set] = {}
    wit: list = [None] * n
    # (support, action) -> uses, over every check of this model: generating and compiling
    # one update function costs ~0.36 ms, a call saves ~9 µs over ``_direct`` (RockSample
    # [5,5]: 17 000 of 25 000 supports × actions are met once in a check), so compile
    # from the COMPILE_AT-th use only
    uses: dict = im.__dict__.setdefault("_uses", {})
    target = problem.target
    succ_corner: dict = {}  # (s, a) -> Q·D·C(s, a) + L·Σ_{t ∉ T} P(s, a, t)·Q·corner(t)

    def corner_row(s, a):
        got = succ_corner.get((s, a))
        if got is None:
            acc = 0
            for t, p, _ in im.trans[s][a]:
                if t not in target:
                    acc += p * qc[t]
            got = succ_corner[(s, a)] = Q * D * im.cost[s][a] + Lsc * acc
        return got

    # per (class, action): corner_row over the class's states by position, so a point's
    # corner term is one C-level sum of products (a Python loop with a call per state was
    # ~13 % of a check on RockSample[5,7]); kept on ``lower`` for the next check (same Q, qc)
    cvs = getattr(lower, "_cvecs", None)
    if cvs is None or cvs[0] != Q or cvs[1] != qc:
        cvs = (Q, qc, {})
    cvec = cvs[2]
    trans = im.trans

    def corner_vec(z, a):
        got = cvec.get((z, a))
        if got is None:
            got = cvec[(z, a)] = [corner_row(s, a) if a in trans[s] else 0
                                  for s in m.cls[z].tolist()]
        return got

    ppos: dict = {}  # point -> positions of its states in its class
    fvecs: dict = {}  # (class, action) -> [L·D·Q·α_a(s)] by position (None: some s unlisted)

    def fib_vec(z, a):
        k = (z, a)
        if k not in fvecs:
            out = []
            for s in m.cls[z].tolist():
                row = fq.get(s)
                if row is None or a not in row:
                    out.append(None)
                else:
                    out.append(Lsc * D * row[a])
            fvecs[k] = None if all(v is None for v in out) else out
        got = fvecs[k]
        if got is not None and any(got[p] is None for p in ps_now[0]):
            return None
        return got

    ps_now = [None]
    nfib = [0]  # actions passed on the FIB backup alone
    sobs: dict = {}  # (support, action) -> the non-target observations that can follow

    def succ_obs(sts, a):
        k = (sts, a)
        got = sobs.get(k)
        if got is None:
            got = sobs[k] = sorted({zz for s in sts for t, _, zz in trans[s][a]
                                    if t not in target})
        return got

    def step(sts, a, key):
        k = (sts, a)
        f = im._compiled.get(k)
        if f is not None:
            return f(key)
        c = uses[k] = uses.get(k, 0) + 1
        if c >= COMPILE_AT:
            return im.compiled(sts, a)(key)
        return _direct(im, key, a)

    def check(i) -> bool:
        z, u, key, W, vq, delta, wd = P[i]
        lhs = Lsc * D * W * vq
        sts = key[0::2]
        mine = {}
        hi = hint[i] or {}
        ps = ppos.get(i)
        if ps is None:
            ps = ppos[i] = pos[list(sts)].tolist()
        ps_now[0] = ps
        ws = key[1::2]
        for a in point_actions(problem, win, u):
            # the cost and corner terms first, straight from the point's weights:
            # Σ_z L·g_z·Σ_s w'_z(s)·Qcorner(s) = L·Σ_{t ∉ T} u(t)·Qcorner(t) with
            # u(t) = Σ_s w(s)·P(s, a, t); often enough for actions other than the best
            # one, which then need no successor beliefs. Else witness lifts, most
            # probable successor first, until it passes
            cv = corner_vec(z, a)
            rhs = sum(map(mul, ws, [cv[p] for p in ps]))
            if rhs >= lhs:
                continue
            if fq is not None:
                # the FIB's own backup: with witness FIB at every successor of a, the
                # right-hand side is ≥ Σ_s w(s)·L·D·Q·α_a(s) (exact_fib's condition at each
                # s, and the min over a' of a sum ≥ the sum of the mins), so a point whose
                # value is below that passes for a without successor beliefs
                fv = fib_vec(z, a)
                if fv is not None and sum(map(mul, ws, [fv[p] for p in ps])) >= lhs:
                    for zz in succ_obs(sts, a):
                        mine[(a, zz)] = FIBW
                    nfib[0] += 1
                    continue
            _, live, _ = step(sts, a, key)
            gs = [(g * sum(ck[1::2]), g, ck) for g, ck in live]
            gs.sort(key=lambda r: -r[0])
            # witnesses: the search's (the points behind its value; one exact λ each),
            # else the float-best live point; if that fails, the float-best everywhere
            rhs0 = rhs
            ok = False
            for tries in ((True, False) if hi else (False,)):
                rhs, got = rhs0, {}
                for _, g, ck in gs:
                    z2 = obs[ck[0]]
                    w = None
                    if tries:
                        j = hi.get((a, z2), -1)
                        if j is None:  # bounds.FIB_HINT: L_FIB gave the search's value
                            ft = Lsc * g * fterm(ck) if fq is not None else 0
                            if ft > 0:
                                rhs += ft
                                got[(a, z2)] = FIBW
                                if rhs >= lhs:
                                    ok = True
                                    break
                                continue
                            j = -1
                        if j >= 0:
                            j = of_row.get((z2, j))
                        if j is not None and j >= 0 and alive[j]:
                            lf = lift(j, dict(zip(ck[0::2], ck[1::2])))
                            if lf is not None:
                                w = (j, *lf)
                    if w is None:
                        w = best(ck)
                    j, bn, bd = w
                    lt = (Lsc * g * bn) // bd if j >= 0 else 0
                    # with the FIB: the larger of that term and L_FIB − Lc (witness FIB),
                    # max(L_j, L_FIB) ≤ max(L_saw, L_FIB)
                    ft = (Lsc * g * fterm(ck, bn if j >= 0 else 0, bd)
                          if fq is not None else 0)
                    if ft > lt:
                        rhs += ft
                        got[(a, z2)] = FIBW
                    elif j >= 0:
                        rhs += lt
                        got[(a, z2)] = j
                    if (j >= 0 or ft > 0) and rhs >= lhs:
                        ok = True
                        break
                if ok:
                    mine.update(got)
                    break
            if not ok:
                return False
        wit[i] = mine
        for j in set(mine.values()):
            if j != FIBW:
                users.setdefault(j, set()).add(i)
        return True

    # the last check on this ``lower`` (same corners): key -> (vq, {(a, z): witness key}).
    # A point at the same belief with a value not above the one that passed, whose
    # witnesses are candidates again with values not below theirs then, passes with the
    # same witnesses: every lift λ_j·δ̂_j only grew (λ_j depends on the beliefs only, δ̂_j
    # grows with v_j) and the left side did not. It is marked a user of its witnesses, so
    # it is checked again if one of them is dropped now.
    memo = getattr(lower, "_checked", None)
    if memo is None or memo[0] != Q or memo[1] != qc or memo[3] is not fib:
        memo = None
    dirty = []
    reused = 0
    for i in range(n):
        old = None if memo is None else memo[2].get(P[i][2])
        if old is not None and P[i][4] <= old[0]:
            ws = {}
            for k, kj in old[1].items():
                if kj is None:  # valued by L_FIB (unchanged with the same fib)
                    ws[k] = FIBW
                    continue
                j, oj = seen.get(kj), memo[2].get(kj)
                if j is None or oj is None or P[j][4] < oj[0]:
                    ws = None
                    break
                ws[k] = j
            if ws is not None:
                wit[i] = ws
                for j in set(ws.values()):
                    if j != FIBW:
                        users.setdefault(j, set()).add(i)
                reused += 1
                continue
        dirty.append(i)
    rounds = 0
    while dirty:
        rounds += 1
        dropped = []
        for i in dirty:
            if not alive[i]:
                continue
            if deadline is not None and time.monotonic() > deadline:
                return None
            if not check(i):
                alive[i] = False
                got = row_of.get(i)
                if got is not None:
                    got[0].live[got[1]] = -1.0
                dropped.append(i)
        if not dropped:
            break
        todo = set()
        for j in dropped:
            todo |= users.pop(j, set())
        dirty = sorted(i for i in todo if alive[i])
    keep = [i for i in range(n) if alive[i]]
    new = {i: k for k, i in enumerate(keep)}
    points, witness = [], []
    for i in keep:
        z, u, key, W, vq, delta, wd = P[i]
        got = prep[3].get(key)
        if got is None or got[0] != vq:
            got = prep[3][key] = (vq, ({s: Fraction(w, W) for s, w in wd.items()},
                                       Fraction(vq, Q)))
        points.append(got[1])
        witness.append({k: (FIBW if j == FIBW else new[j]) for k, j in wit[i].items()
                        if j == FIBW or alive[j]})
    sub = SubSolution(corners=dict(corners), points=points, witness=witness,
                      fib=dict(fib) if fib else None)
    sub.stats = {"candidates": n, "kept": len(points), "rounds": rounds, "reused": reused,
                 "fib_actions": nfib[0]}
    try:
        lower._prep = prep
        lower._cvecs = cvs
        lower._checked = (Q, qc, {P[i][2]: (P[i][4], {
            k: (None if j == FIBW else P[j][2]) for k, j in wit[i].items()}) for i in keep}, fib)
    except AttributeError:  # a read-only stand-in for _Lower: no memo
        pass
    return sub


def exact_fib(problem, win, m, fa: np.ndarray, corners: dict[int, Fraction],
              max_rounds: int = 200, deadline: float | None = None, per: list | None = None):
    """Round the float FIB α-vectors (``bounds._float_fib``: actions x states) down to the
    2^-30 grid and repair them in integers until, at every non-target state s of a winning
    support and every action a enabled in s,

        α_a(s) ≤ c(s, a) + Σ_z min_{a' ∈ En(z)} Σ_{t ∈ z, t ∉ T} δ(s, a, t)·α_{a'}(t)

    holds exactly (``evidence.SubSolution``'s FIB check, for A({s}) = all enabled actions),
    with α_a(t) = corners[t] at the other non-target states (rows screened in floats,
    the doubtful ones checked in integers, see the loop). Repair: α_a(s) ← the floor of
    its right-hand side where it is above it, until nothing changes (the values only go
    down and stay ≥ 0, so the loop ends; ``max_rounds`` caps it). Returns
    {state: {action: Fraction}} or None (no convergence, or the deadline passed).
    ``per``: ``bounds._fib_plan`` of the winning states, when already built.
    """
    from .bounds import _fib_apply, _fib_plan, _winning_states

    im = _intmodel(m)
    D, Lsc = im.D, im.L
    sc = 1 << SCALE_BITS
    target = problem.target
    good = sorted(_winning_states(win, target))
    qc = {}
    for s, v in corners.items():
        v = Fraction(v) * sc
        if v.denominator != 1:  # corners are on the 2^-30 grid or integers (exact_corners)
            return None
        qc[s] = int(v)
    nA = len(problem.actions)
    # the float copy of the current α (actions x states, +inf where not enabled): the
    # screen below; targets 0, states outside ``good`` their corners
    F = np.full((nA, problem.n_states), np.inf)
    F[:, sorted(target)] = 0.0
    gset = set(good)
    for s in range(problem.n_states):
        if s not in gset and s not in target:
            F[list(problem.enabled(s)), s] = qc.get(s, 0) / sc
    A: dict[int, dict[int, int]] = {}
    for s in good:
        row = {}
        for a in problem.enabled(s):
            x = float(fa[a, s])
            y = x * (1 - 1e-8)  # (slack for the float screen: ~10^-8·c relative)
            row[a] = math.floor(y * sc) if math.isfinite(y) and y > 0 else 0
            F[a, s] = row[a] / sc
        A[s] = row
    if per is None:  # (``bounds._fib`` passes the one its float iteration used)
        per = _fib_plan(problem, gset)
    obs = problem.obs
    en: dict[int, tuple] = {}
    for s in range(problem.n_states):
        en.setdefault(obs[s], problem.enabled(s))
    # per (s, a), built when first checked: cost term and the successor groups
    # [(z's actions, [(t, p)])]
    plans: dict = {}

    def plan_of(s, a):
        got = plans.get((s, a))
        if got is None:
            groups: dict[int, list] = {}
            for t, p, z in im.trans[s][a]:
                if t not in target:
                    groups.setdefault(z, []).append((t, p))
            got = plans[(s, a)] = (D * sc * im.cost[s][a],
                                   [(en[z], ts) for z, ts in groups.items()])
        return got

    def val(t, a):
        row = A.get(t)
        return row[a] if row is not None else qc.get(t, 0)

    for _ in range(max_rounds):
        if deadline is not None and time.monotonic() > deadline:
            return None
        # floats choose which rows to check exactly: a row whose float backup is above
        # its value by a relative 10^-11 (float errors of these sums of non-negative
        # terms are ~10^-15) holds exactly; the others are checked (and repaired) in
        # integers. A round that changes nothing has screened or checked every row on the
        # final values (the checker, bounds.verify_fib and the tests re-check exactly).
        new = _fib_apply(per, F)
        sus = (F > 0) & ~(new >= F * (1 + 1e-11))
        changed = False
        for k, s in enumerate(good):
            if deadline is not None and (k & 255) == 0 and time.monotonic() > deadline:
                return None
            row = A[s]
            for a, cur in row.items():
                if not sus[a, s]:
                    continue
                c, groups = plan_of(s, a)
                rhs = c
                for acts, ts in groups:
                    rhs += Lsc * min(sum(p * val(t, b) for t, p in ts) for b in acts)
                if Lsc * D * cur > rhs:
                    row[a] = rhs // (Lsc * D)
                    F[a, s] = row[a] / sc
                    changed = True
        if not changed:
            return {s: {a: Fraction(v, sc) for a, v in row.items()} for s, row in A.items()}
    return None
