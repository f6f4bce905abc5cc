"""Check a surecost certificate by replay, exactly; never search (DESIGN §7, STYLE 9).

The certificate format is documented in ``docs/certificate.md`` and fixed by
``checker/schema.json``. The checker rebuilds the explicit model through
``surecost.grammar`` (the only code it shares with the solver), then checks each named
obligation with ``Fraction``/integer arithmetic. Each obligation's docstring names the
lemma that makes it sufficient. One verdict value drives both the ``s …`` line and the
exit code (STYLE 10): VERIFIED → 0, NOT VERIFIED → 1, UNKNOWN (bad input) → 2.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from itertools import chain
from fractions import Fraction
from functools import lru_cache
from typing import Callable
from math import gcd, lcm
from operator import mul
from pathlib import Path

from surecost.grammar.explicit import gc_paused  # reading and checking make no cycles, and
# each collection would re-scan a large certificate (≈ 20–30 % of the time on a 10 MB DAG)

from .errors import Failed
from .statewin import NAMES as STATEWIN_NAMES
from .statewin import StateWinMixin

VERIFIED, NOT_VERIFIED, UNKNOWN = "VERIFIED", "NOT VERIFIED", "UNKNOWN"
EXIT = {VERIFIED: 0, NOT_VERIFIED: 1, UNKNOWN: 2}
INF = "inf"


class BadInput(Exception):
    """The certificate or the model cannot be read at all (verdict UNKNOWN)."""


@dataclass
class Report:
    """The obligations in order as ``(name, status, why)`` and the one verdict."""

    obligations: list[tuple[str, str, str]] = field(default_factory=list)
    verdict: str = UNKNOWN
    error: str = ""
    # Called with each obligation's line as soon as it is decided (``surecost check`` prints
    # them as it goes: a large certificate takes minutes).
    echo: Callable[[str], None] | None = field(default=None, repr=False, compare=False)

    def add(self, item: tuple[str, str, str]) -> None:
        self.obligations.append(item)
        if self.echo is not None:
            self.echo(self._line(*item))

    @staticmethod
    def _line(name: str, status: str, why: str) -> str:
        return f"c {name}: {status}" + (f": {why}" if why else "")

    @property
    def exit_code(self) -> int:
        return EXIT[self.verdict]

    def lines(self) -> list[str]:
        out = []
        for item in self.obligations:
            out.append(self._line(*item))
        if self.error:
            out.append(f"c error: {self.error}")
        return out + [f"s {self.verdict}"]

    def as_json(self) -> dict:
        return {"verdict": self.verdict, "exit": self.exit_code, "error": self.error or None,
                "obligations": [{"name": n, "status": s, "why": w or None}
                                for n, s, w in self.obligations]}


@lru_cache(maxsize=1)
def _schema() -> dict:
    """Return ``schema.json`` with its ``$ref``s inlined (they are not recursive;
    inlining makes the pure-Python validator several times faster)."""
    schema = json.loads((Path(__file__).with_name("schema.json")).read_text())
    defs = schema.pop("$defs")

    def inline(x):
        if isinstance(x, dict):
            if set(x) == {"$ref"}:
                return inline(defs[x["$ref"].rsplit("/", 1)[1]])
            return {k: inline(v) for k, v in x.items()}
        return [inline(v) for v in x] if isinstance(x, list) else x

    return inline(schema)


@lru_cache(maxsize=1)
def _fast():
    """Return the Rust validator (jsonschema-rs) when installed, else None."""
    try:
        import jsonschema_rs
    except ImportError:
        return None
    return jsonschema_rs.Draft202012Validator(_schema())


def validate(cert) -> str | None:
    """Return the first schema error of ``cert`` (None when it conforms).

    jsonschema-rs answers valid/invalid fast; the message comes from ``jsonschema``
    (the reference implementation), which also decides when the fast one is missing.
    """
    fast = _fast()
    if fast is not None and fast.is_valid(cert):
        return None
    import jsonschema

    err = jsonschema.exceptions.best_match(
        jsonschema.Draft202012Validator(_schema()).iter_errors(cert))
    if err is None:
        return None
    where = "/".join(str(p) for p in err.absolute_path) or "(top)"
    return f"schema: at {where}: {err.message}"


def value(text: str):
    """Read ``"p/q"``, ``"n"`` or ``"inf"`` exactly."""
    return INF if text == INF else Fraction(text)


def check_files(model_path, cert_path, constants: str | None = None, echo=None) -> Report:
    """Check the certificate at ``cert_path`` against the model file at ``model_path``
    (``echo``: called with each obligation's line when it is decided)."""
    try:
        with gc_paused():
            cert = json.loads(Path(cert_path).read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        return Report(error=f"cannot read certificate {cert_path}: {e}")
    try:
        data = Path(model_path).read_bytes()
    except OSError as e:
        return Report(error=f"cannot read model {model_path}: {e}")

    def build(consts: dict):
        from surecost.grammar import load_model, make_problem
        from surecost.grammar.properties import parse_property

        model = load_model(model_path, consts)
        return make_problem(model, parse_property(cert["property"]))

    from surecost.grammar.loader import parse_constants

    try:
        given = parse_constants(constants)
    except Exception as e:  # ModelError: a bad -c is bad input
        return Report(error=str(e))
    return check(cert, data, build, given, echo=echo)


def check(cert, model_bytes: bytes, build, given_constants: dict | None = None,
          echo=None) -> Report:
    """Check ``cert`` (parsed JSON) for the model whose file content is ``model_bytes``.

    ``build(constants)`` returns the :class:`Problem` (load_model + make_problem); it may
    raise ModelError (bad input → UNKNOWN).
    """
    err = validate(cert)
    if err:
        return Report(error=err)
    with gc_paused():
        bounds = "subsolution" in cert or "fsc" in cert
        cls = _bounds_checker() if bounds else _PaperChecker
        checker = cls(cert, model_bytes, build, given_constants or {})
        checker.report.echo = echo
        return checker.run()


class _PaperChecker(StateWinMixin):
    """The obligations of the paper's evidence (supports, chain, DAGs, claim)."""

    FAILED: tuple[type[Exception], ...] = (Failed,)

    def __init__(self, cert, model_bytes, build, given):
        self.cert, self.model_bytes, self.build, self.given = cert, model_bytes, build, given
        self.report = Report()

    # -- driver -------------------------------------------------------------------------
    def run(self) -> Report:
        cert = self.cert
        names = ["model_hash", "constants", "model_build", "states", "initial", "reachable",
                 "allow", "winning", "losing", "almost_sure"]
        if cert["kind"] == "bounds":
            sub, fsc = "subsolution" in cert, "fsc" in cert
            claim = cert["claim"]  # no controller found: the trivial upper ∞ needs no evidence
            dag = "upper_dag" in cert or not (fsc or claim["almost_sure"] and claim["upper"] == INF)
            fib = sub and "fib" in cert["subsolution"]
            lat = sub and "lattice" in cert["subsolution"]
            names += ["chain"] + ["subsolution-corners"] * sub + ["subsolution-fib"] * fib
            names += ["subsolution-lattice"] * lat
            names += ["subsolution-points"] * sub
            names += ["lower_dag"] * ("lower_dag" in cert or not sub)
            names += ["subsolution-lower"] * sub + ["strategy_allowed"] * dag
            names += ["fsc-actions", "fsc-inductive", "fsc-reaches-target"] * fsc
            names += ["upper_dag"] * dag + ["fsc-upper"] * fsc + ["bounds", "criterion"]
        if "state_win" in cert:  # Win decided on states, no support graph (checker/statewin.py)
            # A bounds certificate keeps its sub-solution and FSC obligations (the schema
            # rules out chain and DAGs, which name supports): checker/bounds.py takes A(V)
            # from W (``_acts``), the FSC needs no supports at all.
            extra = [n for n in names[10:] if n not in
                     ("chain", "lower_dag", "strategy_allowed", "upper_dag")]
            names = names[:5] + STATEWIN_NAMES + ["almost_sure"] + extra
        failed = False
        for name in names:
            if failed:
                self.report.add((name, "skipped", "an earlier obligation failed"))
                continue
            try:
                getattr(self, "ob_" + name.replace("-", "_"))()
                self.report.add((name, "ok", ""))
            except self.FAILED as e:
                self.report.add((name, "FAILED", str(e)))
                failed = True
            except BadInput as e:
                self.report.add((name, "FAILED", str(e)))
                self.report.error = str(e)
                self.report.verdict = UNKNOWN
                return self._finish(names, len(self.report.obligations))
            except (KeyError, IndexError, ValueError, TypeError, ZeroDivisionError) as e:
                # Fail closed: a dangling reference is a malformed claim, never VERIFIED.
                self.report.add(
                    (name, "FAILED", f"malformed evidence ({type(e).__name__}: {e})"))
                failed = True
        self.report.verdict = NOT_VERIFIED if failed else VERIFIED
        return self.report

    def _finish(self, names, done):
        for name in names[done:]:
            self.report.add((name, "skipped", "bad input"))
        return self.report

    def sname(self, s: int) -> str:
        return self.problem.state_name(s)

    def uname(self, u: int) -> str:
        sts = sorted(self.sup[u])
        text = ", ".join(self.sname(s) for s in sts[:4]) + (", …" if len(sts) > 4 else "")
        return f"support #{u} {{{text}}}"

    # -- identity of the model ----------------------------------------------------------
    def ob_model_hash(self):
        """The model file is the one the certificate was written for (SHA-256)."""
        got = hashlib.sha256(self.model_bytes).hexdigest()
        if got != self.cert["model"]["sha256"]:
            raise Failed(f"model file has SHA-256 {got}, certificate records "
                         f"{self.cert['model']['sha256']}")

    def ob_constants(self):
        """Constants given with -c (if any) equal the recorded ones."""
        rec = {k: _norm(v) for k, v in self.cert["model"]["constants"].items()}
        giv = {k: _norm(v) for k, v in self.given.items()}
        if giv and giv != rec:
            raise Failed(f"constants {giv} given, certificate records {rec}")

    def ob_model_build(self):
        """Rebuild the explicit model and the Problem through grammar/ (make_problem)."""
        from surecost.grammar.errors import ModelError

        try:
            p = self.build(dict(self.cert["model"]["constants"]))
        except ModelError as e:
            raise BadInput(f"model or property does not build: {e}") from e
        self.problem = p
        self.enabled = [p.enabled(s) for s in range(p.n_states)]
        self.act_id = {name: a for a, name in enumerate(p.actions)}
        self.target = p.target

    def ob_states(self):
        """Every state name in the certificate names exactly one state of the model."""
        index = self.problem.model.state_index()
        table = self.cert["states"]
        if len(set(table)) != len(table):
            raise Failed("duplicate state names in the state table")
        missing = [n for n in table if n not in index]
        if missing:
            raise Failed(f"no state ({missing[0]}) in the model")
        self.st = [index[n] for n in table]
        self.index = index
        self._references()
        p = self.problem
        self.sup, self.win, self.sid = [], [], {}
        for i, entry in enumerate(self.cert["supports"]):
            u = frozenset(self.st[j] for j in entry["states"])
            if len(u) != len(entry["states"]) or entry["states"] != sorted(entry["states"]):
                raise Failed(f"support #{i}: states not strictly ascending")
            if len({p.obs[s] for s in u}) != 1:
                raise Failed(f"support #{i} mixes observations")
            if u in self.sid:
                raise Failed(f"support #{i} is listed twice (also #{self.sid[u]})")
            self.sid[u] = i
            self.sup.append(u)
            self.win.append(entry["win"])

    def _references(self):
        """Every index in the certificate points at a listed state, support or node."""
        cert, ns, nu = self.cert, len(self.cert["states"]), len(self.cert["supports"])

        def within(xs, n, what):
            bad = [x for x in xs if x >= n]
            if bad:
                raise Failed(f"{what} refers to #{bad[0]}, but only {n} are listed")

        for i, e in enumerate(cert["supports"]):
            within(e["states"] + e.get("trapped", []), ns, f"support #{i}")
        within(cert["initial"], nu, "initial")
        within([r[0] for r in cert.get("chain", [])], nu, "chain")
        within([r[1] for r in cert.get("chain", [])], ns, "chain")
        for name in ("lower_dag", "upper_dag"):
            dag = cert.get(name)
            if dag is None:
                continue
            nn = len(dag["nodes"])
            within(dag["roots"], nn, f"{name} roots")
            if len(dag["roots"]) != len(self.problem.initial_beliefs):
                raise Failed(f"{name}: {len(dag['roots'])} roots for "
                             f"{len(self.problem.initial_beliefs)} initial beliefs")
            nodes = dag["nodes"]
            if nodes and max(map(max, (nd["belief"] for nd in nodes)))[0] >= ns:
                for i, nd in enumerate(nodes):  # (max of [state, weight] pairs: largest state)
                    within([j for j, _ in nd["belief"]], ns, f"{name} node #{i}")
            for i, nd in enumerate(nodes):
                kids = nd.get("succ", ())
                if kids and max(chain.from_iterable(kids.values()) if isinstance(kids, dict)
                                else kids, default=0) >= nn:
                    kids = [c for cs in kids.values() for c in cs] if isinstance(kids, dict) \
                        else kids
                    within(kids, nn, f"{name} node #{i}")

    def ob_initial(self):
        """The initial supports are those of the initial beliefs split by observation."""
        want = [frozenset(s for s, _ in b) for _, b in self.problem.initial_beliefs]
        got = [self.sup[u] for u in self.cert["initial"]]
        if got != want:
            raise Failed("initial supports differ from the model's initial distribution")

    def ob_reachable(self):
        """The listed supports are exactly the reachable belief supports (replayed BFS).

        Update(U,z,a) = (∪_{s∈U} supp δ(s,a)) ∩ O⁻¹(z) (paper §4.2, belief updates).
        """
        p = self.problem
        self.succ: list[dict[int, dict[int, int]]] = []
        for u, sts in enumerate(self.sup):
            row = {}
            for a in self.enabled[next(iter(sts))]:
                post: dict[int, set[int]] = {}
                for s in sts:
                    for t, _ in p.succ[s][a]:
                        post.setdefault(p.obs[t], set()).add(t)
                row[a] = {}
                for z, vs in post.items():
                    v = self.sid.get(frozenset(vs))
                    if v is None:
                        raise Failed(f"successor {{{', '.join(self.sname(t) for t in sorted(vs))}}}"
                                     f" of {self.uname(u)} under [{p.actions[a]}] is not listed")
                    row[a][z] = v
            self.succ.append(row)
        seen = set(self.cert["initial"])
        todo = list(seen)
        while todo:
            u = todo.pop()
            for row in self.succ[u].values():
                for v in row.values():
                    if v not in seen:
                        seen.add(v)
                        todo.append(v)
        if len(seen) != len(self.sup):
            u = min(set(range(len(self.sup))) - seen)
            raise Failed(f"{self.uname(u)} is listed but not reachable")

    def ob_allow(self):
        """Allow(U) = {a | every successor support of U under a is claimed winning}, ≠ ∅.

        Definition of Allow (paper §4.2); Corollary "Allow(U) ≠ ∅" for winning U.
        """
        self.allow: dict[int, tuple[int, ...]] = {}
        for u, entry in enumerate(self.cert["supports"]):
            if not entry["win"]:
                continue
            want = {a for a, row in self.succ[u].items() if all(self.win[v] for v in row.values())}
            got = set()
            for name in entry["allow"]:
                if name not in self.act_id:
                    raise Failed(f"{self.uname(u)}: unknown action [{name}]")
                got.add(self.act_id[name])
            if got != want or len(got) != len(entry["allow"]):
                raise Failed(f"{self.uname(u)}: Allow is {sorted(self._an(want))}, "
                             f"certificate says {sorted(entry['allow'])}")
            if not got:
                raise Failed(f"{self.uname(u)} is claimed winning but has no allowed action")
            self.allow[u] = tuple(sorted(got))

    def _an(self, acts):
        return [self.problem.actions[a] for a in acts]

    def ob_winning(self):
        """Every pair (s,U), U claimed winning, s ∈ U, has a rank path to the target.

        rank(s,U) = 0 iff s ∈ T; otherwise some a ∈ Allow(U) and t ∈ supp δ(s,a) give
        rank(t, Update(U,O(t),a)) < rank(s,U). With Allow closed in Win (obligation
        ``allow``) the chain G↾σ_allow has a path to T from every pair, so σ_allow wins
        almost surely (paper Lemma "σ_allow is almost-sure winning", Markov chain
        Property 1): every claimed winning support is winning.
        """
        p = self.problem
        self.rank: dict[int, dict[int, int]] = {}
        for u, entry in enumerate(self.cert["supports"]):
            if entry["win"]:
                if len(entry["rank"]) != len(entry["states"]):
                    raise Failed(f"{self.uname(u)}: {len(entry['rank'])} ranks for "
                                 f"{len(entry['states'])} states")
                self.rank[u] = {self.st[j]: r for j, r in zip(entry["states"], entry["rank"])}
        for u, ranks in self.rank.items():
            for s, r in ranks.items():
                if (s in self.target) != (r == 0):
                    raise Failed(f"{self.uname(u)}: state ({self.sname(s)}) has rank {r}")
                if r == 0:
                    continue
                if not any(self.rank[self.succ[u][a][p.obs[t]]][t] < r
                           for a in self.allow[u] for t, _ in p.succ[s][a]):
                    raise Failed(f"{self.uname(u)}: no allowed move from ({self.sname(s)}) "
                                 f"lowers its rank {r}")

    def ob_losing(self):
        """Every listed support not claimed winning is losing (replayed removal rounds).

        W_0 = listed supports, W_{i+1} = W_i minus the supports of round i. The pairs
        ``trapped`` in round i avoid T and are closed under every move of an action of
        Allow_{W_i}. Any set X of winning supports is a post-fixpoint of
        F(X) = {U | every (s,U) reaches T using Allow_X within X} (paper Lemma "a.s.
        strategies play only allowed actions" and the path argument of Lemma
        "σ_allow is almost-sure winning"), so X ⊆ W_i implies X ⊆ W_{i+1}: a trapped
        pair cannot reach T. Hence Win ⊆ claimed winning (DESIGN §6, §7).
        """
        p = self.problem
        rnd, trapped = {}, {}
        for u, entry in enumerate(self.cert["supports"]):
            if not entry["win"]:
                rnd[u] = entry["round"]
                trapped[u] = {self.st[j] for j in entry["trapped"]}
                if not trapped[u] <= self.sup[u]:
                    raise Failed(f"{self.uname(u)}: trapped states outside the support")
        for u, i in rnd.items():
            in_w = lambda v: self.win[v] or rnd[v] >= i  # noqa: E731  (v ∈ W_i)
            acts = [a for a, row in self.succ[u].items() if all(in_w(v) for v in row.values())]
            for s in trapped[u]:
                if s in self.target:
                    raise Failed(f"{self.uname(u)}: trapped state ({self.sname(s)}) is a target")
                for a in acts:
                    for t, _ in p.succ[s][a]:
                        v = self.succ[u][a][p.obs[t]]
                        if self.win[v] or rnd[v] != i or t not in trapped[v]:
                            raise Failed(
                                f"{self.uname(u)}, round {i}: [{p.actions[a]}] leads from "
                                f"({self.sname(s)}) to ({self.sname(t)}) in {self.uname(v)}, "
                                "outside the trap")

    def ob_almost_sure(self):
        """The claim ``almost_sure`` holds iff every initial support is winning."""
        truth = all(self.win[u] for u in self.cert["initial"])
        if truth != self.cert["claim"]["almost_sure"]:
            raise Failed(f"claim almost_sure={self.cert['claim']['almost_sure']}, "
                         f"but the initial supports are {'all' if truth else 'not all'} winning")

    # -- quantitative part ----------------------------------------------------------------
    def ob_chain(self):
        """x solves the equations of G↾σ_allow on the pairs reachable from the start.

        x(s,U) = 0 for s ∈ T; otherwise x(s,U) = Σ_{a∈Allow(U)} 1/|Allow(U)| ·
        (c(s,a) + Σ_t δ(s,a)(t)·x(t, Update(U,O(t),a))), x ≥ 0. Since σ_allow reaches T
        almost surely (obligation ``winning``), x is its expected cost T_allow
        (a non-negative solution of x ≥ c + Px bounds it from above: DESIGN §6, first
        item; paper §4.4 "Bound U_allow").
        """
        p = self.problem
        self.x: dict[tuple[int, int], Fraction] = {}
        chain = self.cert.get("chain")
        if not self.cert["claim"]["almost_sure"]:
            if chain:
                raise Failed("chain values given for a claim that is not almost sure")
            return
        if chain is None:  # optional: only σ_allow leaves of upper_dag use it
            return
        for u, j, v in chain:
            if not self.win[u]:
                raise Failed(f"chain pair in {self.uname(u)}, which is not winning")
            s = self.st[j]
            if s not in self.sup[u] or (s, u) in self.x:
                raise Failed(f"chain pair ({self.sname(s)}) in {self.uname(u)}: "
                             "not in the support or listed twice")
            self.x[(s, u)] = Fraction(v)
        for (s, u), xv in self.x.items():
            if xv < 0 or (s in self.target and xv != 0):
                raise Failed(f"x({self.sname(s)}, #{u}) = {xv}")
            if s in self.target:
                continue
            acts = self.allow[u]
            rhs = Fraction(0)
            for a in acts:
                rhs += p.cost[s][a]
                for t, pr in p.succ[s][a]:
                    key = (t, self.succ[u][a][p.obs[t]])
                    if key not in self.x:
                        raise Failed(f"chain not closed: ({self.sname(t)}) in "
                                     f"{self.uname(key[1])} follows ({self.sname(s)}) "
                                     f"in {self.uname(u)}")
                    rhs += pr * self.x[key]
            rhs /= len(acts)
            if rhs != xv:
                raise Failed(f"x({self.sname(s)}, #{u}) = {xv} but c + Px = {rhs}")
        # Exactly the pairs reachable from the initial pairs (every move was checked
        # to stay among the listed pairs above): nothing unused, nothing missing.
        seen = {(s, u) for u in self.cert["initial"] for s in self.sup[u]}
        todo = list(seen)
        while todo:
            s, u = todo.pop()
            if s in self.target:
                continue
            for a in self.allow[u]:
                for t, _ in p.succ[s][a]:
                    key = (t, self.succ[u][a][p.obs[t]])
                    if key not in seen:
                        seen.add(key)
                        todo.append(key)
        if seen != set(self.x):
            s, u = next(iter(seen ^ set(self.x)))
            raise Failed(f"chain pairs are not those reachable from the initial pairs: "
                         f"({self.sname(s)}) in {self.uname(u)}")

    def _prepare_dags(self):
        """Scale the model to integers: δ = P/D, c = C/L (P, C integers)."""
        if hasattr(self, "D"):
            return
        p = self.problem
        probs = [pr for row in p.succ for d in row.values() for _, pr in d]
        costs = [c for row in p.cost for c in row.values()]
        self.D = D = lcm(1, *(pr.denominator for pr in probs))
        self.L = L = lcm(1, *(c.denominator for c in costs))
        self.pint = [{a: [(t, pr.numerator * (D // pr.denominator)) for t, pr in d]
                      for a, d in row.items()} for row in p.succ]
        self.cint = [{a: c.numerator * (L // c.denominator) for a, c in row.items()}
                     for row in p.cost]
        self.dpow = [1]
        self.updates: dict = {}
        self.jof = {s: j for j, s in enumerate(self.st)}  # model state -> state-table index
        self.plans: dict = {}
        self.expanded: dict = {}
        self.in_t: dict = {}
        self.steps: dict = {}
        self.bplans: dict = {}  # (model states, action) -> update plan (bounds._bplan)

    def _nodes(self, name: str):
        """Read the nodes of DAG ``name``: canonical beliefs with winning supports.

        A belief is kept as its flat key ``(j0, w0, j1, w1, …)`` in state-table indices
        (ascending, weights coprime: equal beliefs have equal keys). Return the DAG, the
        keys, the support of each node and its weight sum Σw.
        """
        dag = self.cert[name]
        self.closed = dag["horizon"] is None
        ns, st = len(self.st), self.st
        keys, sups, tots, steps = [], [], [], []
        by_js: dict[tuple, int] = {}  # state indices -> support (few supports, many nodes)
        for i, nd in enumerate(dag["nodes"]):
            key = tuple(chain.from_iterable(nd["belief"]))
            js = key[0::2]
            u = by_js.get(js)
            if u is None:
                if any(a >= b for a, b in zip(js, js[1:])) or js[-1] >= ns:
                    raise Failed(f"{name} node #{i}: belief not canonical")
                u = self.sid.get(frozenset(st[j] for j in js))
                if u is None or not self.win[u]:
                    raise Failed(f"{name} node #{i}: its support is not a listed winning "
                                 "support")
                by_js[js] = u
            ws = key[1::2]
            if gcd(*ws) != 1:
                raise Failed(f"{name} node #{i}: belief not canonical")
            keys.append(key)
            sups.append(u)
            tots.append(sum(ws))
            steps.append(nd.get("steps"))
        self.steps[name] = steps
        self.in_t[name] = [self.sup[u] <= self.target for u in sups]
        want = []
        for _, b in self.problem.initial_beliefs:
            pairs = _canon(dict(b))
            if any(s not in self.jof for s, _ in pairs):
                raise Failed(f"{name}: an initial state is not in the state table")
            want.append(tuple(chain.from_iterable(sorted((self.jof[s], k) for s, k in pairs))))
        if [keys[r] for r in dag["roots"]] != want:
            raise Failed(f"{name}: root beliefs differ from the initial beliefs")
        if not self.closed and any(dag["nodes"][r].get("steps", dag["horizon"]) != dag["horizon"]
                                   for r in dag["roots"]):
            raise Failed(f"{name}: a root does not have `horizon` steps left")
        return dag, keys, sups, tots

    def _pairs(self, key: tuple):
        """Return the (model state, weight) pairs of a flat belief key."""
        return zip([self.st[j] for j in key[0::2]], key[1::2])

    def _plan(self, js: tuple, a: int):
        """Return the update plan of the states ``js`` (state-table indices) under ``a``.

        ``(costs, groups)``: costs[i] = C(js[i], a); one group per observation z that can
        follow, ``(ts, rows)``: its successor states (state-table indices, ascending) and
        for each the row of P(js[i], a, t) over i, so u(t) = Σ_i w[i]·row[i]. Cached per
        (support, action).
        """
        plan = self.plans.get((js, a))
        if plan is None:
            obs, st, into = self.problem.obs, self.st, {}
            for i, j in enumerate(js):
                for t, pr in self.pint[st[j]][a]:
                    into.setdefault(t, [0] * len(js))[i] += pr
            groups: dict[int, list] = {}
            for t, row in into.items():
                if t not in self.jof:
                    raise Failed(f"a belief update under [{self.problem.actions[a]}] reaches "
                                 f"({self.sname(t)}), which is not in the state table")
                groups.setdefault(obs[t], []).append((self.jof[t], tuple(row)))
            plan = (tuple(self.cint[st[j]][a] for j in js),
                    tuple((tuple(j for j, _ in g), tuple(r for _, r in g))
                          for g in (sorted(g) for g in groups.values())))
            self.plans[(js, a)] = plan
        return plan

    def _expand(self, key: tuple, a: int) -> tuple[int, dict[tuple, tuple[int, int]]]:
        """Return (C(w,a), {child key: (g_z, Σ_{t∈z} u(t))}) for the belief w = key under a.

        u(t) = Σ_s w(s)·P(s,a,t), split by observation z; the child is u|z / g_z with
        g_z = gcd(u|z) (paper §4.3, belief update; P(z|b,a) = Σ_{t∈z} u(t) / (D·Σw));
        C(w,a) = Σ_s w(s)·C(s,a). Cached per (belief, action): each distinct belief is
        expanded once, however many nodes (steps left) carry it.
        """
        got = self.expanded.get((key, a))
        if got is None:
            costs, groups = self._plan(key[0::2], a)
            ws = key[1::2]
            want = {}
            for ts, rows in groups:
                vals = [sum(map(mul, ws, row)) for row in rows]
                g = gcd(*vals)
                if g != 1:
                    vals = [v // g for v in vals]
                want[tuple(chain.from_iterable(zip(ts, vals)))] = (g, g * sum(vals))
            got = self.expanded[(key, a)] = (sum(map(mul, ws, costs)), want)
        return got

    def _leaf(self, name, i, nd, u) -> bool:
        """Return whether node i is a leaf: support in T, or 0 steps left (finite DAGs)."""
        if self.sup[u] <= self.target:
            return True
        if self.closed:
            if "steps" in nd:
                raise Failed(f"{name} node #{i}: steps in a closed belief MDP")
            return False
        if "steps" not in nd:
            raise Failed(f"{name} node #{i}: no steps")
        return nd["steps"] == 0

    def _children(self, name, keys, i, a, listed) -> tuple[int, list[tuple[int, int, int]]]:
        """Check that ``listed`` are the belief updates of node i under a (one step less).

        Beliefs are integer vectors w (b = w/Σw, gcd 1): u(t) = Σ_s w(s)·P(s,a,t) and the
        child for observation z is w_z = u|z / g_z, g_z = gcd(u|z); so
        P(z|b,a) = Σ_{t∈z} u(t) / (D·Σw) (paper §4.3, information-state update).
        Return ``(C(w,a), [(g_z, Σ_{t∈z} u(t), child)])``.
        """
        c, want = self._expand(keys[i], a)
        got = {keys[k]: k for k in listed}
        if len(got) != len(listed) or got.keys() != want.keys():
            raise Failed(f"{name} node #{i}: children under [{self.problem.actions[a]}] are "
                         "not its belief updates")
        if not self.closed:
            tg, steps = self.in_t[name], self.steps[name]
            r = steps[i] - 1
            for k in listed:
                if steps[k] != r and not tg[k]:
                    raise Failed(f"{name} node #{i}: child #{k} is not one step shorter")
        return c, [want[key] + (k,) for key, k in got.items()]

    def _scaled(self, name, dag, tots, sups, m: int) -> tuple[list[int], list[Fraction], int]:
        """Return the node values as integers Y_i, the root values, and the closed-mode scale.

        Finite horizon: Y_i = V_i·D^r·L·m·Σw_i with r the steps left (an integer for the
        true values, whose denominators divide D^r·L·m·Σw). Closed: Y_i = V_i·M with M
        the lcm of the value denominators.
        """
        nodes = dag["nodes"]
        vals = []
        for nd in nodes:
            num, _, den = nd["value"].partition("/")
            vals.append((int(num), int(den or 1)))
        big_m = lcm(1, *(q for _, q in vals)) if self.closed else 1
        top = max((r for r in self.steps[name] if r is not None), default=0)
        while len(self.dpow) <= top:
            self.dpow.append(self.dpow[-1] * self.D)
        ys = []
        scale, dpow, tgt, steps = self.L * m, self.dpow, self.in_t[name], self.steps[name]
        for i, (num, den) in enumerate(vals):
            f = big_m if self.closed else dpow[steps[i] or 0] * scale * tots[i]
            y, rest = divmod(num * f, den)
            if rest or (y and tgt[i]):
                raise Failed(f"{name} node #{i}: value {nodes[i]['value']} cannot be its "
                             "Bellman value (denominator or target)")
            ys.append(y)
        return ys, [Fraction(*vals[r]) for r in dag["roots"]], big_m

    def _rhs(self, i, nd, tot, c, kids, ys, m, big_m) -> tuple[int, int]:
        """Return (lhs, rhs) of the scaled equation V(b) = c(b,a) + Σ_z P(z)·V(b_z).

        Finite: Y = D^r·m·C(w,a) + Σ_z g_z·Y_z. Closed: L·D·Σw·Y = D·M·C(w,a) +
        L·Σ_z (Σ_{t∈z} u(t))·Y_z, where C(w,a) = Σ_s w(s)·C(s,a).
        """
        if self.closed:
            return (self.L * self.D * tot * ys[i],
                    self.D * big_m * c + self.L * sum(sz * ys[j] for _, sz, j in kids))
        return ys[i], self.dpow[nd["steps"]] * m * c + sum(g * ys[j] for g, _, j in kids)

    def ob_lower_dag(self):
        """Node values satisfy V(b) = min_{a∈Allow(supp b)} [c(b,a) + Σ_z P(z)·V(b_z)],
        V = 0 on target supports and at 0 steps left, children of every allowed action
        listed. Finite horizon k: the root values are T_k ≤ optCost (paper §4.3 value
        iteration restricted to Allow, Lemmas "σ^FO_k optimal among a.s. strategies"
        and upper3(1)). Closed belief MDP (``horizon`` null, every node expanded): V ≤ B V
        with V bounded gives V ≤ Val(σ) for every a.s. σ, which only plays allowed
        actions (Lemma play_allow), so V ≤ optCost (DESIGN §6, sub-solutions).
        With ``leaves: "corners"`` the 0-step leaves are Lc(b) = Σ_s b(s)·corners[s]
        instead: Lc ≤ L_saw ≤ optCost (obligations ``subsolution-*``), and B_Allow is
        monotone with B_Allow optCost ≤ optCost, so the roots B^k(Lc) ≤ optCost.
        """
        if not self.cert["claim"]["almost_sure"]:
            if "lower_dag" in self.cert or "upper_dag" in self.cert:
                raise Failed("belief DAGs given for a claim that is not almost sure")
            return
        if "lower_dag" not in self.cert:
            raise Failed("no lower_dag")
        self._prepare_dags()
        dag, keys, sups, tots = self._nodes("lower_dag")
        corners = dag.get("leaves", "zero") == "corners"
        if corners and "subsolution" not in self.cert:
            raise Failed("lower_dag leaves are valued by corners, but there is no subsolution")
        m = self.cm if corners else 1
        ys, roots, big_m = self._scaled("lower_dag", dag, tots, sups, m)
        names = self.problem.actions
        allowed = {u: (set(self._an(self.allow[u])), self.allow[u]) for u in set(sups)}
        for i, nd in enumerate(dag["nodes"]):
            u = sups[i]
            if self._leaf("lower_dag", i, nd, u):
                want = 0  # Y = Lc(b)·L·m·Σw at 0 steps left (m: lcm of the corners)
                if corners and not self.sup[u] <= self.target:
                    want = self.L * sum(k * self.cint_c.get(s, 0) for s, k in self._pairs(keys[i]))
                if nd.get("succ") or ys[i] != want:
                    raise Failed(f"lower_dag node #{i} is a leaf: value "
                                 f"{'Lc(b)' if want else '0'}, no children")
                continue
            succ = nd.get("succ", {})
            an, acts = allowed[u]
            if not isinstance(succ, dict) or succ.keys() != an:
                raise Failed(f"lower_dag node #{i}: children must be listed for every "
                             f"action of Allow = {sorted(an)}")
            best = None
            for a in acts:
                c, kids = self._children("lower_dag", keys, i, a, succ[names[a]])
                lhs, rhs = self._rhs(i, nd, tots[i], c, kids, ys, m, big_m)
                best = rhs if best is None or rhs < best else best
            if lhs != best:
                raise Failed(f"lower_dag node #{i}: value {nd['value']} is not the minimum "
                             "over Allow of the Bellman right-hand sides")
        self.lower = sum((pz * v for (pz, _), v in zip(self.problem.initial_beliefs, roots)),
                         Fraction(0))

    def ob_strategy_allowed(self):
        """The strategy plays only allowed actions (paper Lemma play_allow; Lemma
        "σ*_k is almost-sure winning")."""
        if not self.cert["claim"]["almost_sure"]:
            return
        if "upper_dag" not in self.cert:
            raise Failed("no upper_dag")
        self._prepare_dags()
        dag, self.ukeys, self.usup, self.utot = self._nodes("upper_dag")
        self.uw = [dict(self._pairs(key)) for key in self.ukeys]  # {state: weight}
        self.uact, self.conts = [], []
        for i, nd in enumerate(dag["nodes"]):
            if self._leaf("upper_dag", i, nd, self.usup[i]):
                if "succ" in nd or "action" in nd:
                    raise Failed(f"upper_dag node #{i} is a leaf but has an action")
                if "continue" in nd:
                    if "fsc" not in self.cert or self.sup[self.usup[i]] <= self.target:
                        raise Failed(f"upper_dag leaf #{i} continues in an FSC node, but "
                                     "there is no fsc or the leaf is a target")
                    self.conts.append((i, nd["continue"]))
                self.uact.append(None)
                continue
            if "continue" in nd:
                raise Failed(f"upper_dag node #{i} is not a leaf but has `continue`")
            a = self.act_id.get(nd.get("action"))
            if a not in self.allow[self.usup[i]]:
                raise Failed(f"upper_dag node #{i}: action [{nd.get('action')}] is not "
                             f"allowed in {self.uname(self.usup[i])}")
            self.uact.append(a)

    def ob_upper_dag(self):
        """Node values are the cost of the recorded strategy: c(b,a) + Σ_z P(z)·V(b_z)
        for its action a; 0 on target supports; Σ_s b(s)·x(s, supp b) at 0 steps left,
        where σ_allow takes over (obligations ``chain``, ``winning``), or Σ_s b(s)·x(n, s)
        where the leaf says ``continue: n`` and the FSC takes over in node n (obligations
        ``fsc-*``: its value from (n, s) is at most x(n, s)). So the root
        values are Val(σ*_j) of an almost-sure strategy, ≥ optCost (paper Lemmas
        "σ*_k is almost-sure winning" and upper2; DESIGN §6). A closed belief MDP plays
        its action forever: ``rank`` must decrease along some child to a target node
        (Property 1 of Markov chains: the policy reaches T almost surely, and its value
        is then the unique solution of these equations).
        """
        if not self.cert["claim"]["almost_sure"]:
            return
        dag = self.cert["upper_dag"]
        nodes = dag["nodes"]
        fx = getattr(self, "fx", {})
        m = lcm(1, *(x.denominator for x in list(self.x.values()) + list(fx.values())))
        xint = {k: x.numerator * (m // x.denominator) for k, x in self.x.items()}
        fint = {k: x.numerator * (m // x.denominator) for k, x in fx.items()}
        cont = dict(self.conts)
        ys, roots, big_m = self._scaled("upper_dag", dag, self.utot, self.usup, m)
        kids = []
        for i, nd in enumerate(nodes):
            u, a = self.usup[i], self.uact[i]
            if a is not None:
                c, ks = self._children("upper_dag", self.ukeys, i, a, nd.get("succ", []))
                kids.append(ks)
                lhs, rhs = self._rhs(i, nd, self.utot[i], c, ks, ys, m, big_m)
            else:
                kids.append([])
                lhs, rhs = ys[i], 0
                if i in cont:
                    rhs = self.L * sum(k * fint[(cont[i], s)] for s, k in self.uw[i].items())
                elif not self.sup[u] <= self.target:
                    for s, k in self.uw[i].items():
                        if (s, u) not in xint:
                            raise Failed(f"upper_dag leaf #{i}: no chain value for "
                                         f"({self.sname(s)}) in {self.uname(u)}")
                        rhs += self.L * k * xint[(s, u)]
            if lhs != rhs:
                raise Failed(f"upper_dag node #{i}: value {nd['value']} is not the "
                             "strategy's value")
        if self.closed:
            for i, nd in enumerate(nodes):
                r = nd.get("rank")
                if r is None or (r == 0) != (self.uact[i] is None) or (
                        r > 0 and not any(nodes[c].get("rank", r) < r for _, _, c in kids[i])):
                    raise Failed(f"upper_dag node #{i}: rank {r} does not lead to the target")
        self.upper = sum((pz * v for (pz, _), v in zip(self.problem.initial_beliefs, roots)),
                         Fraction(0))

    def ob_bounds(self):
        """The claimed [lower, upper] are the best certified values, lower ≤ upper.

        lower = the larger of Σ_z P(z)·V(b_z) of ``lower_dag`` and Σ_z P(z)·L(b_z) of
        ``subsolution`` (L = max(L_saw, L_FIB, L_lat), checker/bounds.py); upper = the
        smaller of Σ_z P(z)·Val(σ from b_z) of ``upper_dag`` and the FSC's
        Σ_z P(z)·Σ_s b_z(s)·x(initial[z], s) (initial beliefs split by
        observation, DESIGN §1); ``"inf"`` when there is no upper-bound evidence.
        A weaker claim needs weaker evidence. Not almost
        sure: both are ∞ (optCost = ∞ by definition; paper Remark on almost-sure
        strategies).
        """
        claim = self.cert["claim"]
        lo, hi = value(claim["lower"]), value(claim["upper"])
        if not claim["almost_sure"]:
            if lo != INF or hi != INF:
                raise Failed(f"not almost sure, so both bounds are inf; claimed [{lo}, {hi}]")
            return
        lows = [v for v in (getattr(self, "lower", None), getattr(self, "sub_lower", None))
                if v is not None]
        ups = [v for v in (getattr(self, "upper", None), getattr(self, "fsc_upper", None))
               if v is not None]
        if not ups and hi == INF:
            ups = [INF]  # a run that found no controller claims the trivial upper bound
        if not lows or not ups:
            raise Failed("no evidence for the " + ("lower" if not lows else "upper") + " bound")
        if lo == INF or lo != max(lows) or hi != min(ups, key=lambda v: (v == INF, v)):
            raise Failed(f"claimed [{lo}, {hi}], the evidence gives [{max(lows)}, {min(ups)}]")
        if hi != INF and not lo <= hi:
            raise Failed(f"lower {lo} > upper {hi}")

    def ob_criterion(self):
        """``certified`` is true iff upper − lower ≤ ε·lower (mult) or ≤ ε (add), ε ≥ 0
        (paper Algorithm 1, stopping criteria: then optCost ≤ upper ≤ (1+ε)·lower)."""
        eps = Fraction(self.cert["epsilon"])
        if eps < 0:
            raise Failed(f"epsilon {eps} is negative")
        claim = self.cert["claim"]
        lo, hi = value(claim["lower"]), value(claim["upper"])
        if lo == INF or hi == INF:
            holds = lo == hi
        else:
            holds = hi - lo <= (eps * lo if self.cert["mode"] == "mult" else eps)
        if holds != claim["certified"]:
            raise Failed(f"certified={claim['certified']}, but the {self.cert['mode']} "
                         f"criterion with epsilon {eps} {'holds' if holds else 'fails'}")


@lru_cache(maxsize=1)
def _bounds_checker():
    """Return the checker with the ``fsc-*``/``subsolution-*`` obligations of
    ``checker/bounds.py`` (imported here: it needs numpy, which paper certificates do not)."""
    from . import bounds

    class _Checker(_PaperChecker, bounds.BoundsMixin):
        FAILED = (Failed, bounds.Failed)

    return _Checker


def __getattr__(name):  # ``_Checker``: the full checker (tests build it directly)
    if name == "_Checker":
        return _bounds_checker()
    raise AttributeError(name)


def _norm(v: str) -> str:
    try:
        return str(Fraction(v.strip()))
    except (ValueError, ZeroDivisionError):
        return v.strip()


def _canon(b: dict) -> tuple:
    den = lcm(*(Fraction(pr).denominator for pr in b.values()))
    ints = {s: int(Fraction(pr) * den) for s, pr in b.items() if pr}
    g = gcd(*ints.values())
    return tuple(sorted((s, k // g) for s, k in ints.items()))


def _item(line: str) -> dict:
    """``Report.as_json``'s form of an echoed line ``c name: status[: why]``."""
    name, status, *why = line[2:].split(": ", 2)
    return {"name": name, "status": status, "why": why[0] if why else None}


def main(model: str, cert: str, constants: str | None, as_json: bool) -> int:
    """Print the report (lines or JSON) and return the exit code of its verdict.

    Ctrl-C (or SIGTERM, which ``surecost.cli`` turns into it) ends the check with the
    verdict UNKNOWN (exit 2) after the obligations decided so far: an interrupted check
    has proven nothing, and CI must not read its silence as a pass."""
    done: list[str] = []

    def echo(line: str) -> None:
        done.append(line)
        if not as_json:
            print(line, flush=True)

    try:
        rep = check_files(model, cert, constants, echo=echo)
    except KeyboardInterrupt:
        why = "interrupted before every obligation was checked"
        if as_json:
            print(json.dumps({"verdict": UNKNOWN, "exit": EXIT[UNKNOWN], "error": why,
                              "obligations": [_item(x) for x in done]}, indent=2))
        else:
            print(f"c error: {why}\ns {UNKNOWN}", flush=True)
        return EXIT[UNKNOWN]
    if as_json:
        print(json.dumps(rep.as_json(), indent=2))
        return rep.exit_code
    print("\n".join(rep.lines()[len(rep.obligations):]))
    return rep.exit_code
