"""Build the explicit, exact POMDP that a PRISM-language model means (DESIGN §3).

The language semantics, decided here and checked with a positioned :class:`ModelError`:

* Model type ``pomdp`` or ``mdp`` (an MDP is fully observable: the observation is the
  whole state). ``dtmc``, ``ctmc`` and the rest are refused.
* Constants are typed (``int``, ``double``, ``bool``; an untyped ``const N = e`` takes
  the type of its value, an integral number being an ``int``). ``-c N=4,sl=1/10``
  sets undefined constants and overrides defined ones; an override naming no constant,
  an ill-typed override and an undefined constant left unset are errors.
* Doubles are exact rationals read from their decimal text; ``/`` is rational division.
* States are the valuations reachable from the initial states (``init`` of each
  variable, default the lower bound / ``false``; or an ``init … endinit`` predicate).
  State order: the initial states sorted by valuation, then breadth-first discovery.
  The initial distribution is uniform over the initial states.
* Choices: an action label ``a`` is enabled in a state when every module with ``a`` in
  its alphabet has an enabled ``[a]`` command; the distributions of the modules'
  commands multiply and their updates combine (PRISM synchronisation). Every
  unlabelled command is a choice of its own, labelled ``""``. Within a state each label
  yields one distribution, so two enabled ``[a]`` commands of one module, or two enabled
  unlabelled commands, are refused (Storm refuses them for POMDPs too; PRISM would make
  them nondeterministic choices that a POMDP strategy could not tell apart).
* Every command's probabilities sum to exactly 1 in every reachable state where it is
  enabled (``normalize=True`` rescales instead and records a warning); zero-probability
  branches are dropped; negative probabilities are errors; every updated value must lie
  in its variable's range; two modules may not assign one variable in one transition.
* **Deadlocks** follow Storm's and PRISM's default: a reachable state with no enabled
  command gets a self-loop with the unlabelled action ``""`` and is in the built-in
  label ``"deadlock"``; a warning says how many states were fixed. Since the target of a
  property is made absorbing anyway, this only matters for deadlocks outside the target
  (the self-loop makes reaching the target from there impossible, as in Storm).
* Observations (``pomdp``): the values of the variables listed in ``observables …
  endobservables`` together with the values of the ``observable "name" = e;``
  expressions (Storm's semantics; names such as ``o=3,west=true``). A ``pomdp`` with
  neither is refused: Storm would make everything unobservable, while "everything
  observable" would make it an MDP — the model should say which (declare it ``mdp``).
  Observables must name declared variables. States with one observation must enable the
  same action labels, and all initial states must share one observation.
* Labels: the ``label`` definitions plus the built-in ``"init"`` and ``"deadlock"``
  (as in Storm, whose label counts these match), plus every boolean
  ``observable "name" = e;`` not shadowed by a label (PRISM lets properties use them:
  its ``maze.props`` asks ``Rmin=? [F "target"]`` where ``"target"`` is an observable).
* Reward structures: state items ``g : e;`` and transition items ``[a] g : e;``
  (``[] g : e;`` rewards unlabelled choices); several matching items add up. Values
  are exact; negative values are rejected later, by ``make_problem``.

Speed: a module's enabled commands, a command's distribution, a synchronised product and
a reward item are remembered by the values of the variables they read (``MEMO_LIMIT``):
PRISM modules read few variables, so large models have far fewer local situations than
states. The state loop (session 10) goes further: a *plan* (one per distinct combination
of the modules' enabled commands) lists a state's choices and remembers all of their
distributions by the values they read together, so a state costs one look-up for its
plan (by the values every guard reads) and one for its distributions; states are
interned by packed integer codes (a successor is ``(code & keep) | bits``), rows are built
sorted in the loop, and observations and rewards are remembered by plan and read values.
Errors are never remembered, so the first failing state and its message are those of the
plain computation. Measured in session 10 (CPU s, 2 cores shared with other jobs): PAYNT
rocks-4-20 13.3 -> 3.8 (``load_model`` in fresh processes, old/new/new/old, medians of
6, machine loaded; about 2.4 when quiet), peak memory 938 -> 542 MB; crypt6 0.61 -> 0.35.
``bench_build.py --storm``: rocks-4-20 2.84 against Storm's 3.70, crypt6 0.26 against
0.21. The 56 external PRISM models build identically (hashes of every part).
"""

from __future__ import annotations

import itertools
import operator
import re
import time
from dataclasses import replace
from fractions import Fraction

from . import ast
from .errors import ModelError
from .explicit import ExplicitPOMDP, RewardStructure, Variable, gc_paused
from .expressions import Compiler, EvalError, remembered, show_value, state_key
from .parser import parse_model, parse_model_file, source_context

MAX_INIT_COMBINATIONS = 1_000_000
_ZERO, _ONE = Fraction(0), Fraction(1)
_NOKEY = object()
_first = operator.itemgetter(0)
# Per module (enabled commands), command (distribution), synchronised product and reward
# item: at most this many results are remembered by the values of the variables they read
# (then the builder just computes). PRISM modules read few variables each, so a model of 10^5
# states has far fewer distinct local situations than states.
MEMO_LIMIT = 1 << 16
PROGRESS_EVERY = 1.0  # seconds between the builder's progress messages (the first after one)


def _union(exprs, cc: Compiler) -> tuple[int, ...] | None:
    """The variables (positions) any of ``exprs`` reads; None if one reads the state index."""
    out: set[int] = set()
    for e in exprs:
        r = cc.reads(e)
        if r is None:
            return None
        out.update(r)
    return tuple(sorted(out))


def build_file(path, constants: dict[str, str] | None = None, normalize: bool = False,
               progress=None, **_ignored) -> ExplicitPOMDP:
    """Parse and build the PRISM model file at ``path`` (exact, Storm-compatible counts).
    ``progress(msg)``, if given, hears about the exploration about once a second after
    the first second (large models take seconds to build)."""
    return build_model(parse_model_file(path), constants, normalize=normalize,
                       progress=progress)


def build_text(text: str, constants: dict[str, str] | None = None, source: str = "<input>",
               normalize: bool = False, progress=None) -> ExplicitPOMDP:
    """Parse and build PRISM model text (``source`` names it in messages)."""
    return build_model(parse_model(text, source), constants, normalize=normalize,
                       progress=progress)


def build_model(model: ast.Model, constants: dict[str, str] | None = None,
                normalize: bool = False, progress=None) -> ExplicitPOMDP:
    """Build the explicit POMDP of a parsed model (see the module docstring; the garbage
    collector is paused meanwhile, ``explicit.gc_paused``); ``progress``: see
    :func:`build_file`."""
    with gc_paused():
        return _Builder(model, dict(constants or {}), normalize, progress).build()


# ------------------------------------------------------------------ helpers


def free_idents(e) -> set[str]:
    """Return the identifier names used in expression ``e``."""
    out: set[str] = set()
    stack = [e]
    while stack:
        x = stack.pop()
        if isinstance(x, ast.Ident):
            out.add(x.name)
        elif isinstance(x, ast.Unary):
            stack.append(x.arg)
        elif isinstance(x, ast.Binary):
            stack += [x.left, x.right]
        elif isinstance(x, ast.Ite):
            stack += [x.cond, x.then, x.other]
        elif isinstance(x, ast.Call):
            stack += list(x.args)
    return out


def rename_expr(e, m: dict[str, str]):
    """Return ``e`` with identifiers renamed by ``m`` (module renaming)."""
    if isinstance(e, ast.Ident):
        return replace(e, name=m[e.name]) if e.name in m else e
    if isinstance(e, ast.Unary):
        return replace(e, arg=rename_expr(e.arg, m))
    if isinstance(e, ast.Binary):
        return replace(e, left=rename_expr(e.left, m), right=rename_expr(e.right, m))
    if isinstance(e, ast.Ite):
        return replace(e, cond=rename_expr(e.cond, m), then=rename_expr(e.then, m),
                       other=rename_expr(e.other, m))
    if isinstance(e, ast.Call):
        return replace(e, args=tuple(rename_expr(a, m) for a in e.args))
    return e


def _rename_module(base: ast.Module, r: ast.RenamedModule, source: str) -> ast.Module:
    m: dict[str, str] = {}
    for old, new in r.renames:
        if old in m:
            raise ModelError(f"module {r.name} renames {old} twice", source, r.line, r.column)
        m[old] = new
    for v in base.variables:
        if v.name not in m:
            raise ModelError(
                f"module {r.name} = {base.name}[...] must rename the local variable {v.name} "
                "(otherwise both modules would declare it)", source, r.line, r.column)

    def rv(v: ast.VarDecl) -> ast.VarDecl:
        return replace(v, name=m.get(v.name, v.name),
                       lo=rename_expr(v.lo, m) if v.lo is not None else None,
                       hi=rename_expr(v.hi, m) if v.hi is not None else None,
                       init=rename_expr(v.init, m) if v.init is not None else None)

    def rc(c: ast.Command) -> ast.Command:
        ups = tuple(replace(u, prob=rename_expr(u.prob, m) if u.prob is not None else None,
                            assigns=tuple(replace(a, var=m.get(a.var, a.var),
                                                  expr=rename_expr(a.expr, m))
                                          for a in u.assigns))
                    for u in c.updates)
        return replace(c, action=m.get(c.action, c.action) if c.action else "",
                       guard=rename_expr(c.guard, m), updates=ups)

    return ast.Module(r.name, tuple(rv(v) for v in base.variables),
                      tuple(rc(c) for c in base.commands), line=r.line, column=r.column)


_INT_RE = re.compile(r"[-+]?[0-9]+")


def _typed_override(name: str, ctype: str | None, text: str):
    t = text.strip()
    if ctype == "bool":
        if t in ("true", "false"):
            return t == "true"
        raise ModelError(f"constant {name} is a bool; -c {name}={text} is not true or false", "-c")
    if ctype == "int":
        if _INT_RE.fullmatch(t):
            return int(t)
        raise ModelError(f"constant {name} is an int; -c {name}={text} is not an integer", "-c")
    try:
        q = Fraction(t)
    except (ValueError, ZeroDivisionError):
        if ctype is None and t in ("true", "false"):
            return t == "true"
        raise ModelError(f"constant {name} is a {ctype or 'number'}; -c {name}={text} is not a "
                         "number (write 0.1 or 1/10)", "-c") from None
    if ctype is None and q.denominator == 1:
        return int(q)
    return q


class _Builder:
    def __init__(self, model: ast.Model, overrides: dict[str, str], normalize: bool,
                 progress=None):
        self.m = model
        self.progress = progress
        self.src = model.source
        self.overrides = overrides
        self.normalize = normalize
        self.warnings: list[str] = []

    def err(self, message: str, node=None, label: str | None = None) -> ModelError:
        line = getattr(node, "line", 0) or None
        col = getattr(node, "column", 0) or None
        ctx = source_context(self.src, line, col) if line else None
        return ModelError(message, self.src, line, col, ctx, label=label)

    def compiler(self, variables=None, formulas=True) -> Compiler:
        # bool variables hold Python bools in every valuation (_check_value enforces it)
        bools = frozenset(v.name for v in getattr(self, "vars", ()) if v.is_bool)
        return Compiler(self.src, variables or {}, self.constants,
                        self.formulas if formulas else {}, None,
                        context=lambda l, c: source_context(self.src, l, c), bools=bools)

    # -------------------------------------------------------------- declarations

    def model_type(self) -> str:
        kinds = self.m.of(ast.ModelType)
        if not kinds:
            raise self.err("the model does not say its type: start it with `pomdp` (or `mdp`)",
                           label="no-model-type")
        if len(kinds) > 1:
            raise self.err("the model type is given twice", kinds[1])
        k = kinds[0]
        if k.kind not in ("pomdp", "mdp"):
            raise self.err(f"surecost reads `pomdp` and `mdp` models, not `{k.kind}` "
                           "(a model without nondeterministic choices has nothing to optimise)",
                           k, label="model-type")
        return k.kind

    def eval_constants(self) -> None:
        decls: dict[str, ast.Constant] = {}
        for c in self.m.of(ast.Constant):
            if c.name in decls:
                raise self.err(f"constant {c.name} is declared twice (first at line "
                               f"{decls[c.name].line})", c)
            decls[c.name] = c
        for name in self.overrides:
            if name not in decls:
                known = ", ".join(sorted(decls)) or "none"
                raise ModelError(f"the model has no constant {name} "
                                 f"(its constants: {known})", "-c")
        self.constants: dict[str, object] = {}
        self.formulas = {}
        state: dict[str, int] = {}

        def ev(name: str, chain: list[str]):
            if name in self.constants:
                return
            c = decls[name]
            if state.get(name) == 1:
                cyc = " -> ".join(chain[chain.index(name):] + [name])
                raise self.err(f"constant {name} is defined in terms of itself ({cyc})", c)
            state[name] = 1
            if name in self.overrides:
                val = _typed_override(name, c.type, self.overrides[name])
            elif c.value is None:
                raise self.err(f"constant {name} has no value: give it with -c {name}=...",
                               c, label="undefined-constant")
            else:
                for dep in sorted(free_idents(c.value)):
                    if dep in decls:
                        ev(dep, chain + [name])
                val = self.compiler(formulas=False).value(c.value)
            self.constants[name] = self._typed(c, val)

        for name in decls:
            ev(name, [])

    def _typed(self, c: ast.Constant, val):
        t = c.type
        if t == "bool":
            if type(val) is not bool:
                raise self.err(f"constant {c.name} is a bool, but its value is {show_value(val)}", c)
            return val
        if type(val) is bool:
            if t is None:
                return val
            raise self.err(f"constant {c.name} is a{'n' if t == 'int' else ''} {t}, but its value "
                           f"is {show_value(val)}", c)
        if t == "double":
            return Fraction(val)
        if isinstance(val, Fraction) and val.denominator == 1:
            return int(val)
        if t == "int" and not isinstance(val, int):
            raise self.err(f"constant {c.name} is an int, but its value is {val}", c)
        return val

    def collect_formulas(self) -> None:
        self.formulas = {}
        for f in self.m.of(ast.Formula):
            if f.name in self.formulas or f.name in self.constants:
                raise self.err(f"{f.name} is defined twice", f)
            self.formulas[f.name] = f.expr

    def collect_modules(self) -> list[ast.Module]:
        plain = {}
        for mod in self.m.of(ast.Module):
            if mod.name in plain:
                raise self.err(f"module {mod.name} is declared twice", mod)
            plain[mod.name] = mod
        mods: list[ast.Module] = []
        seen = set(plain)
        for item in self.m.items:
            if isinstance(item, ast.Module):
                mods.append(item)
            elif isinstance(item, ast.RenamedModule):
                if item.name in seen:
                    raise self.err(f"module {item.name} is declared twice", item)
                seen.add(item.name)
                if item.base not in plain:
                    raise self.err(f"module {item.name} renames unknown module {item.base}", item,
                                   label="unknown-module")
                mods.append(_rename_module(plain[item.base], item, self.src))
        if not mods:
            raise self.err("the model has no module", label="no-module")
        return mods

    def collect_variables(self, mods: list[ast.Module]) -> None:
        decls: list[tuple[ast.VarDecl, str | None]] = [(g.decl, None) for g in self.m.of(ast.GlobalVar)]
        for mod in mods:
            decls += [(v, mod.name) for v in mod.variables]
        self.vars: list[Variable] = []
        self.var_index: dict[str, int] = {}
        self.var_owner: dict[str, str | None] = {}
        self.var_decl: dict[str, ast.VarDecl] = {}
        cc = self.compiler()
        for d, owner in decls:
            if d.name in self.var_index:
                raise self.err(f"variable {d.name} is declared twice (first at line "
                               f"{self.var_decl[d.name].line})", d)
            if d.name in self.constants or d.name in self.formulas:
                raise self.err(f"variable {d.name} has the name of a constant or formula", d)
            if d.type == "bool":
                var = Variable(d.name, 0, 1, True)
            else:
                lo, hi = cc.value(d.lo), cc.value(d.hi)
                for what, b, node in (("lower", lo, d.lo), ("upper", hi, d.hi)):
                    if type(b) is not int and not (isinstance(b, Fraction) and b.denominator == 1):
                        raise self.err(f"the {what} bound of {d.name} is {show_value(b)}, "
                                       "not an integer", node)
                lo, hi = int(lo), int(hi)
                if lo > hi:
                    raise self.err(f"variable {d.name} has an empty range [{lo}..{hi}]", d)
                var = Variable(d.name, lo, hi, False)
            self.var_index[d.name] = len(self.vars)
            self.vars.append(var)
            self.var_owner[d.name] = owner
            self.var_decl[d.name] = d

    # -------------------------------------------------------------- compiled commands

    def _check_value(self, var: Variable, val, what: str, node, v) -> object:
        if var.is_bool:
            if type(val) is not bool:
                raise self.err(f"{what} gives {var.name} the value {show_value(val)}, "
                               f"but {var.name} is a bool{self._in(v)}", node, label="type")
            return val
        if type(val) is bool:
            raise self.err(f"{what} gives the int variable {var.name} the value "
                           f"{show_value(val)}{self._in(v)}", node, label="type")
        if type(val) is not int:
            if isinstance(val, Fraction) and val.denominator == 1:
                val = int(val)
            else:
                raise self.err(f"{what} gives the int variable {var.name} the non-integer "
                               f"value {val}{self._in(v)}", node, label="type")
        if not var.lo <= val <= var.hi:
            raise self.err(f"{what} gives {var.name}={val}, outside its range "
                           f"[{var.lo}..{var.hi}]{self._in(v)}", node, label="range")
        return val

    def _in(self, v) -> str:
        return "" if v is None else f", in state ({self._name(v)})"

    def _name(self, v) -> str:
        return ",".join(f"{var.name}={var.show(x)}" for var, x in zip(self.vars, v))

    def compile_modules(self, mods: list[ast.Module]) -> None:
        cc = self.compiler(self.var_index)
        self.cc = cc
        for f in self.m.of(ast.Formula):  # report unknown names in unused formulas too
            cc.code(ast.Ident(f.name, line=f.line, column=f.column))
        # per module: list of (cmd, guard_fn, branches, key of its distribution or None,
        # memo of command_dist)
        self.mod_cmds = []
        self.mod_index = []  # per module: None or (variable index, {value: cmds}, other cmds)
        # per module: None or (key, memo): its enabled commands by the values its guards read
        self.mod_keys = []
        self.alphabets = []
        for mod in mods:
            cmds = []
            alpha = set()
            for c in mod.commands:
                branches = []
                for u in c.updates:
                    pf = cc.memo_function(u.prob) if u.prob is not None else None
                    assigns = []
                    seen = set()
                    for a in u.assigns:
                        if a.var not in self.var_index:
                            raise self.err(f"update of unknown variable {a.var}", a,
                                           label="unknown-identifier")
                        owner = self.var_owner[a.var]
                        if owner is not None and owner != mod.name:
                            raise self.err(f"module {mod.name} updates {a.var}, a variable of "
                                           f"module {owner}", a)
                        if a.var in seen:
                            raise self.err(f"{a.var} is updated twice in one update", a)
                        seen.add(a.var)
                        assigns.append((self.var_index[a.var], cc.function(a.expr), a))
                    branches.append((pf, tuple(assigns), u))
                reads = _union([u.prob for u in c.updates if u.prob is not None]
                               + [a.expr for u in c.updates for a in u.assigns], cc)
                cmds.append((c, cc.function(c.guard), tuple(branches),
                             None if reads is None else state_key(reads), {}, reads))
                if c.action:
                    alpha.add(c.action)
            self.mod_cmds.append(cmds)
            self.mod_index.append(self._guard_index(cmds))
            reads = _union([c.guard for c in mod.commands], cc)
            self.mod_keys.append(None if reads is None else (state_key(reads), {}))
            self.alphabets.append(alpha)

    def _eval(self, f, v, node, what: str):
        try:
            return f(v)
        except EvalError as e:
            raise self.err(f"{e.message} in {what}{self._in(v)}", node) from None
        except TypeError as e:
            raise self.err(f"type error in {what}{self._in(v)}: {e}", node, label="type") from None

    def command_dist(self, c, v, k=_NOKEY) -> list[tuple[Fraction, tuple]]:
        """Return [(p, ((idx, value), ...)), ...] for one enabled command c (an entry of
        ``mod_cmds``) in state v, remembered by ``k`` = the values of the variables its
        probabilities and updates read (``c[3](v)``; at most MEMO_LIMIT per command). A
        normalised distribution counts once per state either way; errors are not kept."""
        if c[3] is None:
            return self._dist(c[0], c[2], v)
        if k is _NOKEY:
            k = c[3](v)
        got = c[4].get(k)
        if got is None:
            n = self._normalized
            d = self._dist(c[0], c[2], v)
            if len(c[4]) < MEMO_LIMIT:
                c[4][k] = (d, self._normalized - n)
            return d
        if got[1]:
            self._normalized += got[1]
        return got[0]

    def _dist(self, cmd, branches, v) -> list[tuple[Fraction, tuple]]:
        out = []
        total = _ZERO
        for pf, assigns, u in branches:
            if pf is None:
                p = _ONE
            else:
                p = self._eval(pf, v, u.prob, f"the probability at line {u.line}")
                tp = type(p)
                if tp is int:
                    p = _ONE if p == 1 else Fraction(p)
                elif tp is not Fraction:
                    raise self.err(f"the probability {show_value(p)} is not a number{self._in(v)}",
                                   u.prob, label="type")
                if p.numerator < 0:
                    raise self.err(f"negative probability {p}{self._in(v)}", u.prob,
                                   label="probability")
                if not p:
                    total += p
                    continue
            total = p if total is _ZERO else total + p
            if len(branches) == 1 and p is _ONE:
                total = _ONE
            vals = []
            for idx, f, a in assigns:
                val = self._eval(f, v, a.expr, f"the update of {a.var} at line {a.line}")
                val = self._check_value(self.vars[idx], val,
                                        f"the update ({a.var}'=...) at line {a.line}", a, v)
                vals.append((idx, val))
            out.append((p, tuple(vals)))
        if total != 1:
            if not self.normalize or total == 0:
                raise self.err(f"the probabilities of this command sum to {total}, not 1"
                               f"{self._in(v)}", cmd, label="probability-sum")
            out = [(p / total, vals) for p, vals in out]
            self._normalized += 1
            if self._normalized == 1:
                self._normalized_example = (cmd.line, total, self._name(v))
        return out

    # -------------------------------------------------------------- initial states

    def initial_states(self) -> list[tuple]:
        blocks = self.m.of(ast.InitBlock)
        if len(blocks) > 1:
            raise self.err("more than one init ... endinit block", blocks[1])
        cc = self.compiler(self.var_index)
        if blocks:
            b = blocks[0]
            for name, d in self.var_decl.items():
                if d.init is not None:
                    raise self.err(f"variable {name} has an init value and the model has an "
                                   "init ... endinit block: use one or the other", d)
            size = 1
            for var in self.vars:
                size *= var.hi - var.lo + 1
            if size > MAX_INIT_COMBINATIONS:
                raise self.err(f"init ... endinit ranges over {size} valuations; surecost "
                               f"enumerates at most {MAX_INIT_COMBINATIONS}", b)
            f = cc.function(b.expr)
            ranges = [(False, True) if var.is_bool else range(var.lo, var.hi + 1) for var in self.vars]
            out = []
            for v in itertools.product(*ranges):
                r = self._eval(f, v, b.expr, "the init predicate")
                if type(r) is not bool:
                    raise self.err("the init ... endinit predicate is not boolean", b.expr)
                if r:
                    out.append(tuple(v))
            if not out:
                raise self.err("no valuation satisfies the init ... endinit predicate", b,
                               label="no-initial-state")
            return sorted(out)
        v = []
        cc0 = self.compiler()
        for var in self.vars:
            d = self.var_decl[var.name]
            if d.init is None:
                v.append(False if var.is_bool else var.lo)
            else:
                val = cc0.value(d.init)
                v.append(self._check_value(var, val, f"the initial value of {var.name}", d.init, None))
        return [tuple(v)]

    # -------------------------------------------------------------- the state loop's parts

    def _packing(self) -> None:
        """Bit fields of the packed state codes: variable i holds ``value - lo`` in
        ``(hi - lo).bit_length()`` bits from ``_offs[i]`` (a bool: one bit). Every
        valuation the builder keeps is in range (``_check_value``), so codes and
        valuations correspond one to one."""
        self._offs, self._masks, self._lows = [], [], []
        off = 0
        for var in self.vars:
            w = (var.hi - var.lo).bit_length()
            self._offs.append(off)
            self._masks.append(((1 << w) - 1) << off)
            self._lows.append(var.lo)
            off += w
        self._all = (1 << off) - 1

    def _pack(self, dist) -> tuple:
        """``dist`` ([(p, ((idx, value), ...)), ...]) as ((p, keep, bits, updates), ...):
        a successor's code is ``(code & keep) | bits``."""
        offs, masks, lows, full = self._offs, self._masks, self._lows, self._all
        out = []
        for p, upd in dist:
            m = b = 0
            for i, x in upd:
                m |= masks[i]
                b |= (x - lows[i]) << offs[i]
            out.append((p, full & ~m, b, upd))
        return tuple(out)

    def _enabled(self, v) -> tuple[list[dict[str, list]], bool]:
        """Per module, {action: [enabled commands]} in state v (shared: do not change),
        remembered by the values of the variables the module's guards read; and whether
        every module's groups came from (or went into) its memo, so that their identities
        name the situation (``_plan``)."""
        out = []
        stable = True
        for cmds, index, mk in zip(self.mod_cmds, self.mod_index, self.mod_keys):
            if mk is not None:
                k = mk[0](v)
                groups = mk[1].get(k)
                if groups is not None:
                    out.append(groups)
                    continue
            else:
                stable = False
            if index is not None:
                var, full, others = index
                cmds = full.get(v[var], others)
            groups = {}
            for c in cmds:
                g = self._eval(c[1], v, c[0].guard, f"the guard at line {c[0].line}")
                if g is True:
                    groups.setdefault(c[0].action, []).append(c)
                elif g is not False:
                    raise self.err(f"the guard is not boolean (value {show_value(g)}) in state "
                                   f"({self._name(v)})", c[0].guard, label="type")
            # one object per distinct set of enabled commands, so that situations that
            # enable the same commands share a plan (crypt6: 22 406 plans without this)
            if len(self._groups) < MEMO_LIMIT:
                gkey = tuple((a, tuple(map(id, lst))) for a, lst in groups.items())
                groups = self._groups.setdefault(gkey, groups)
            out.append(groups)
            if mk is not None:
                if len(mk[1]) < MEMO_LIMIT:
                    mk[1][k] = groups
                else:
                    stable = False
        return out, stable

    def _plan_entry(self, number: int, enabled, users, all_actions) -> tuple:
        """(number, steps (``_plan``), enabled, key of all steps' distributions or None,
        their memo): the state loop's record of one situation (number -1: not kept)."""
        steps = self._plan(enabled, users, all_actions)
        reads: set[int] | None = set()
        for st in steps:
            if st[4] is not None or any(c[5] is None for c in st[1]):
                reads = None
                break
            for c in st[1]:
                reads.update(c[5])
        key = None if reads is None or number < 0 else state_key(tuple(sorted(reads)))
        return (number, steps, enabled, key, {})

    def _plan(self, enabled, users, all_actions) -> tuple:
        """What a state with these enabled commands does, in order: per choice (candidate
        action id, the synchronising commands, the key of their joint distribution, its
        memo, None), or a last step (..., error) that raises the error the state loop
        would meet there (two unlabelled commands, two [a] commands of one module)."""
        steps = []
        unl = [(m, c) for m, lst in enumerate(enabled) for c in lst.get("", ())]
        if len(unl) > 1:
            (_, c1), (_, c2) = unl[0], unl[1]

            def err(v):
                return self.err(f"two unlabelled commands (lines {c1[0].line} and "
                                f"{c2[0].line}) are enabled in state ({self._name(v)}); a "
                                "POMDP needs one distribution per action: give them different "
                                "action labels", c2[0], label="nondeterminism")
            return ((None, None, None, None, err),)
        if unl:
            steps.append(self._step(0, "", [unl[0][1]]))
        for ai, a in enumerate(all_actions, 1):
            parts = []
            for mi in users[a]:
                lst = enabled[mi].get(a)
                if not lst:
                    parts = None
                    break
                if len(lst) > 1:
                    def err(v, a=a, lst=lst):
                        return self.err(
                            f"two [{a}] commands of one module (lines {lst[0][0].line} and "
                            f"{lst[1][0].line}) are enabled in state ({self._name(v)}); a POMDP "
                            "needs one distribution per action label (Storm refuses this too)",
                            lst[1][0], label="nondeterminism")
                    steps.append((None, None, None, None, err))
                    return tuple(steps)
                parts.append(lst[0])
            if parts is not None:
                steps.append(self._step(ai, a, parts))
        return tuple(steps)

    def _step(self, aid: int, a: str, parts: list) -> tuple:
        """A plan's choice: its memo (shared by every plan with these commands) is keyed
        by the values of the variables the commands' probabilities and updates read."""
        key = (a, tuple(map(id, parts)))
        memo = self._step_memos.get(key)
        if memo is None:
            memo = self._step_memos[key] = {}
        if len(parts) == 1:
            kf = parts[0][3]
        elif any(c[5] is None for c in parts):
            kf = None
        else:
            kf = state_key(tuple(sorted(set().union(*(c[5] for c in parts)))))
        return (aid, tuple(parts), kf, memo, None)

    def _step_dist(self, a: str, parts, v) -> list[tuple[Fraction, tuple]]:
        """The joint distribution of the synchronising commands ``parts`` in ``v``."""
        if len(parts) == 1:
            c = parts[0]
            return self._dist(c[0], c[2], v)
        # exact products kept as (numerator, denominator) pairs and reduced once at the
        # end (one gcd per branch instead of one Fraction product per factor)
        dist = None
        for c in parts:
            d = self.command_dist(c, v)
            if dist is None:
                dist = [(p.numerator, p.denominator, u) for p, u in d]
                continue
            d2 = [(p.numerator, p.denominator, u2, {i for i, _ in u2}) for p, u2 in d]
            new = []
            for n1, e1, u1 in dist:
                vars1 = {i for i, _ in u1}
                for n2, e2, u2, s2 in d2:
                    if not vars1.isdisjoint(s2):
                        clash = [i for i, _ in u2 if i in vars1]
                        raise self.err(
                            f"two modules synchronising on [{a}] both update "
                            f"{self.vars[clash[0]].name} in state ({self._name(v)})",
                            c[0], label="sync-conflict")
                    new.append((n1 * n2, e1 * e2, u1 + u2))
            dist = new
        return [(_ONE if n == e else Fraction(n, e), u) for n, e, u in dist]

    # -------------------------------------------------------------- the build

    def build(self) -> ExplicitPOMDP:
        kind = self.model_type()
        self.eval_constants()
        self.collect_formulas()
        mods = self.collect_modules()
        self.collect_variables(mods)
        self.compile_modules(mods)
        observe = self.observation_function(kind)
        self._normalized = 0
        inits = self.initial_states()

        # States are interned by a packed integer code (each variable's value minus its
        # lower bound in a bit field, ``_packing``): a successor's code is the current
        # code with the updated fields replaced, ``(code & keep) | bits``, so the lookup
        # of a known state builds no tuple; a new state's tuple is built once.
        self._packing()
        offs, lows = self._offs, self._lows
        index: dict[int, int] = {}
        states: list[tuple] = []
        codes: list[int] = []
        for v in inits:
            c = sum((x - lo) << o for x, lo, o in zip(v, lows, offs))
            index[c] = len(states)
            states.append(v)
            codes.append(c)
        # ivals[s]: states[s] with bools as 0/1 (the valuations), built with the state
        ivals = [tuple(map(int, v)) for v in inits] if any(x.is_bool for x in self.vars) \
            else None

        def add(t, v, s, upd) -> int:
            """Intern the new state of code t: v (the state s) with the updates upd."""
            j = index[t] = len(states)
            if upd:
                w = list(v)
                for i, x in upd:
                    w[i] = x
                states.append(tuple(w))
                if ivals is not None:
                    w = list(ivals[s])
                    for i, x in upd:
                        w[i] = int(x)
                    ivals.append(tuple(w))
            else:
                states.append(v)
                if ivals is not None:
                    ivals.append(ivals[s])
            codes.append(t)
            return j

        # rows[s]: {candidate action id: ((successor, probability), ...) sorted}
        rows: list[dict[int, tuple]] = []
        plan_of: list[int] = []  # per state: the number of its plan (same plan, same actions)
        deadlocks = []
        all_actions = sorted(set().union(*self.alphabets))
        cand = [""] + all_actions  # candidate action ids: sorted names ("" first)
        users = {a: [i for i, al in enumerate(self.alphabets) if a in al] for a in all_actions}
        plans: dict[tuple, tuple] = {}  # ids of the modules' enabled groups -> plan
        # the plan by the values of the variables any guard reads (one look-up per state
        # instead of one per module)
        plan_by_key: dict = {}
        greads = (None if any(mk is None for mk in self.mod_keys) else
                  _union([c[0].guard for cmds in self.mod_cmds for c in cmds], self.cc))
        gk = None if greads is None else state_key(greads)
        self._step_memos = {}
        self._groups: dict[tuple, dict] = {}
        progress = self.progress
        t0 = time.monotonic()
        t_next = t0 + PROGRESS_EVERY
        one = Fraction(1)
        s = 0
        while s < len(states):
            if progress is not None and s and not s & 1023 and time.monotonic() >= t_next:
                t = time.monotonic()
                progress(f"building: {len(states)} states found, {len(states) - s - 1} to "
                         f"expand, {t - t0:.0f}s")
                t_next = t + PROGRESS_EVERY
            v = states[s]
            c = codes[s]
            if gk is not None:
                if s == 4096 and len(plan_by_key) > 2048:  # mostly misses: not worth it
                    gk = None
                    plan = None
                else:
                    k = gk(v)
                    plan = plan_by_key.get(k)
            else:
                plan = None
            if plan is None:
                enabled, stable = self._enabled(v)
                if stable:
                    sig = tuple(map(id, enabled))
                    plan = plans.get(sig)
                    if plan is None:
                        plan = plans[sig] = self._plan_entry(len(plans), enabled, users,
                                                             all_actions)
                    if gk is not None and len(plan_by_key) < MEMO_LIMIT:
                        plan_by_key[k] = plan
                else:  # a memo is full: this plan is not remembered
                    plan = self._plan_entry(-1, enabled, users, all_actions)
            # the packed distributions of the state's choices: by the values of the
            # variables all of them read (one look-up), else choice by choice
            pkf = plan[3]
            if pkf is not None:
                pk = pkf(v)
                got = plan[4].get(pk)
                if got is not None:
                    if got[1]:
                        self._normalized += got[1]
                    got = got[0]
            else:
                got = None
            if got is None:
                n0 = self._normalized
                got = []
                for aid, parts, kf, memo, errf in plan[1]:
                    if errf is not None:
                        raise errf(v)
                    if kf is None:
                        packed = self._pack(self._step_dist(cand[aid], parts, v))
                    else:
                        k = kf(v)
                        hit = memo.get(k)
                        if hit is None:
                            n = self._normalized
                            packed = self._pack(self._step_dist(cand[aid], parts, v))
                            if len(memo) < MEMO_LIMIT:
                                memo[k] = (packed, self._normalized - n)
                        else:
                            packed = hit[0]
                            if hit[1]:
                                self._normalized += hit[1]
                    got.append((aid, packed))
                got = tuple(got)
                if pkf is not None and len(plan[4]) < MEMO_LIMIT:
                    plan[4][pk] = (got, self._normalized - n0)
            row: dict[int, tuple] = {}
            for aid, packed in got:
                if len(packed) == 1:
                    p, keep, bits, upd = packed[0]
                    t = (c & keep) | bits
                    j = index.get(t)
                    if j is None:
                        j = add(t, v, s, upd)
                    row[aid] = ((j, p),)
                    continue
                if len(packed) == 2:  # the commonest case, without a dict or a sort
                    (p, keep, bits, upd), (p2, keep2, bits2, upd2) = packed
                    t = (c & keep) | bits
                    j = index.get(t)
                    if j is None:
                        j = add(t, v, s, upd)
                    t = (c & keep2) | bits2
                    j2 = index.get(t)
                    if j2 is None:
                        j2 = add(t, v, s, upd2)
                    if j < j2:
                        row[aid] = ((j, p), (j2, p2))
                    elif j2 < j:
                        row[aid] = ((j2, p2), (j, p))
                    else:
                        row[aid] = ((j, p + p2),)
                    continue
                out: dict[int, Fraction] = {}
                for p, keep, bits, upd in packed:
                    t = (c & keep) | bits
                    j = index.get(t)
                    if j is None:
                        j = add(t, v, s, upd)
                    if j in out:
                        out[j] += p
                    else:
                        out[j] = p
                row[aid] = tuple(sorted(out.items(), key=_first))
            if not row:
                deadlocks.append(s)
                row = {0: ((s, one),)}
            rows.append(row)
            plan_of.append(plan[0])
            s += 1

        if self._normalized:
            line, total, name = self._normalized_example
            self.warnings.append(
                f"normalised {self._normalized} command distribution(s) that did not sum to 1 "
                f"(e.g. the command at line {line} sums to {total} in state ({name}))")
        if deadlocks:
            self.warnings.append(
                f"{len(deadlocks)} deadlock state(s) (e.g. ({self._name(states[deadlocks[0]])})) "
                "got a self-loop, as in Storm and PRISM")

        used = set()
        for pl in plans.values():
            used.update(st[0] for st in pl[1])
        if deadlocks:
            used.add(0)
        if -1 in plan_of or len(used) < len(cand):  # an unremembered plan, or unused ids
            used = sorted({a for row in rows for a in row})
        else:
            used = sorted(used)
        actions = tuple(cand[a] for a in used)
        aid = {a: i for i, a in enumerate(actions)}
        if len(used) < len(cand):  # renumber the actions (ids stay in name order)
            ren = {a: i for i, a in enumerate(used)}
            rows = [{ren[a]: d for a, d in row.items()} for row in rows]
        transitions = tuple(rows)
        rows = None

        obs, obs_names = observe(states)
        self.check_observations(states, obs, obs_names, transitions, len(inits), actions,
                                plan_of)
        labels = self.labels(states)
        for it in self.m.of(ast.ObservableItem) if kind == "pomdp" else ():
            if it.name in labels or it.name in ("init", "deadlock"):
                continue
            f = self.cc.function(it.expr)
            vals = [f(v) for v in states]
            if all(type(x) is bool for x in vals):
                labels[it.name] = frozenset(s for s, x in enumerate(vals) if x)
        labels["init"] = frozenset(range(len(inits)))
        labels["deadlock"] = frozenset(deadlocks)
        rewards = self.rewards(states, transitions, aid, plan_of)
        n0 = Fraction(1, len(inits))
        return ExplicitPOMDP(
            kind=kind,
            source=self.src,
            variables=tuple(self.vars),
            valuations=tuple(states if ivals is None else ivals),
            actions=actions,
            transitions=transitions,
            observations=tuple(obs),
            observation_names=tuple(obs_names),
            initial=tuple((s, n0) for s in range(len(inits))),
            labels=labels,
            rewards=rewards,
            constants=dict(self.constants),
            formulas=dict(self.formulas),
            warnings=tuple(self.warnings),
        )

    def _eq_conjuncts(self, e, depth: int = 0) -> dict[int, object]:
        """Return {variable index: value} for the top-level conjuncts ``x = c`` of a guard."""
        out: dict[int, object] = {}
        stack = [e]
        while stack:
            x = stack.pop()
            if isinstance(x, ast.Binary) and x.op == "&":
                stack += [x.left, x.right]
            elif isinstance(x, ast.Ident) and x.name in self.formulas and depth < 20:
                for k, val in self._eq_conjuncts(self.formulas[x.name], depth + 1).items():
                    out.setdefault(k, val)
            elif isinstance(x, ast.Binary) and x.op == "=":
                for var, other in ((x.left, x.right), (x.right, x.left)):
                    if isinstance(var, ast.Ident) and var.name in self.var_index:
                        if free_idents(other) & (set(self.var_index) | set(self.formulas)):
                            continue
                        try:
                            val = self.compiler(formulas=False).value(other)
                        except ModelError:
                            continue
                        out.setdefault(self.var_index[var.name], val)
                        break
        return out

    def _guard_index(self, cmds):
        """Bucket a module's commands by the value their guards require of one variable.

        Only a speed-up: a state then evaluates the guards of the commands in its bucket
        and of those without such a conjunct (imported tabular models have one command
        per state and action, all of the form ``s=K & ...``).
        """
        if len(cmds) < 8:
            return None
        conj = [self._eq_conjuncts(c[0].guard) for c in cmds]
        counts: dict[int, int] = {}
        for d in conj:
            for k in d:
                counts[k] = counts.get(k, 0) + 1
        if not counts:
            return None
        best = max(sorted(counts), key=lambda k: counts[k])
        if counts[best] < len(cmds) // 2:
            return None
        buckets: dict[object, list[int]] = {}
        others = []
        for i, d in enumerate(conj):
            if best in d:
                buckets.setdefault(d[best], []).append(i)
            else:
                others.append(i)
        full = {val: [cmds[i] for i in sorted(ids + others)] for val, ids in buckets.items()}
        return best, full, [cmds[i] for i in others]

    # -------------------------------------------------------------- observations

    def observation_function(self, kind: str):
        blocks = self.m.of(ast.Observables)
        items = self.m.of(ast.ObservableItem)
        if kind == "mdp":
            if blocks or items:
                self.warnings.append("an mdp is fully observable: its observables are ignored")
            idx = list(range(len(self.vars)))
            exprs = []
        else:
            if not blocks and not items:
                raise self.err(
                    "this pomdp declares no observables: add `observables x, y endobservables` "
                    "and/or `observable \"name\" = expr;` (or declare the model `mdp` if "
                    "everything is observable)", self.m.of(ast.ModelType)[0], label="no-observables")
            idx = []
            for b in blocks:
                for n in b.names:
                    if n not in self.var_index:
                        raise self.err(f"observables lists {n}, which is not a declared variable "
                                       "(use observable \"name\" = expr; for expressions)", b,
                                       label="unknown-identifier")
                    if self.var_index[n] not in idx:
                        idx.append(self.var_index[n])
            idx.sort()
            names = set()
            exprs = []
            for it in items:
                if it.name in names:
                    raise self.err(f'observable "{it.name}" is defined twice', it)
                names.add(it.name)
                exprs.append((it, self.cc.function(it.expr)))

        reads = _union([it.expr for it, _ in exprs], self.cc)
        # the observation by the values of the variables it reads (at most MEMO_LIMIT)
        okey = None if reads is None else state_key(tuple(sorted(set(idx) | set(reads))))

        def observe(states):
            ids: dict[tuple, int] = {}
            names: list[str] = []
            obs = []
            memo: dict = {}
            for v in states:
                if okey is not None:
                    k = okey(v)
                    z = memo.get(k)
                    if z is not None:
                        obs.append(z)
                        continue
                key = tuple(v[i] for i in idx)
                vals = []
                for it, f in exprs:
                    x = self._eval(f, v, it.expr, f'observable "{it.name}"')
                    vals.append(x)
                key = key + tuple(vals)
                z = ids.get(key)
                if z is None:
                    z = ids[key] = len(names)
                    parts = [f"{self.vars[i].name}={self.vars[i].show(v[i])}" for i in idx]
                    parts += [f"{it.name}={show_value(x)}" for (it, _), x in zip(exprs, vals)]
                    names.append(",".join(parts) if parts else "(none)")
                obs.append(z)
                if okey is not None and len(memo) < MEMO_LIMIT:
                    memo[k] = z
            return obs, names

        return observe

    def check_observations(self, states, obs, names, transitions, n_init, actions,
                           plan_of) -> None:
        first: dict[int, int] = {}
        for s, z in enumerate(obs):
            t = first.get(z)
            if t is None:
                first[z] = s
                continue
            p = plan_of[s]
            if p >= 0 and p == plan_of[t]:  # one plan, one set of actions
                continue
            if transitions[t].keys() != transitions[s].keys():
                a = {actions[i] for i in transitions[t]}
                b = {actions[i] for i in transitions[s]}

                def show(x):
                    return "{" + ", ".join(f"[{y}]" for y in sorted(x)) + "}"
                raise self.err(
                    f"states ({self._name(states[t])}) and ({self._name(states[s])}) share the "
                    f"observation {names[z]} but enable different actions, {show(a)} and "
                    f"{show(b)}: a strategy could tell them apart (make the enabled actions "
                    "depend only on what is observed, or observe more)",
                    label="observation-actions")
        zs = {obs[s] for s in range(n_init)}
        if len(zs) > 1:
            s1 = next(s for s in range(n_init) if obs[s] == obs[0])
            s2 = next(s for s in range(n_init) if obs[s] != obs[0])
            raise self.err(
                f"the initial states ({self._name(states[s1])}) and ({self._name(states[s2])}) "
                f"have different observations ({names[obs[s1]]} and {names[obs[s2]]}); all initial "
                "states must look alike (add an initial step that chooses among them)",
                label="initial-observation")

    # -------------------------------------------------------------- labels, rewards

    def labels(self, states) -> dict[str, frozenset[int]]:
        out: dict[str, frozenset[int]] = {}
        for lab in self.m.of(ast.Label):
            if lab.name in out:
                raise self.err(f'label "{lab.name}" is defined twice', lab)
            if lab.name in ("init", "deadlock"):
                raise self.err(f'label "{lab.name}" is built in and cannot be redefined', lab)
            f = self.cc.function(lab.expr)
            sel = []
            for s, v in enumerate(states):
                try:
                    r = f(v)
                except (EvalError, TypeError):  # again, for the positioned message
                    r = self._eval(f, v, lab.expr, f'label "{lab.name}"')
                if type(r) is not bool:
                    raise self.err(f'label "{lab.name}" is not boolean (value {show_value(r)}) in '
                                   f"state ({self._name(v)})", lab.expr, label="type")
                if r:
                    sel.append(s)
            out[lab.name] = frozenset(sel)
        return out

    def rewards(self, states, transitions, aid, plan_of) -> tuple[RewardStructure, ...]:
        """The reward structures; a state's rewards are remembered by its plan (which
        fixes its actions) and the values of the variables the items read."""
        out = []
        names = set()
        for rw in self.m.of(ast.Rewards):
            if rw.name in names:
                raise self.err(f'reward structure "{rw.name}" is defined twice' if rw.name else
                               "two unnamed reward structures: name them rewards \"name\" ...", rw)
            names.add(rw.name)
            items = [(it, self._reward_item(it)) for it in rw.items]
            st_items = [x for x in items if x[0].action is None]
            tr_items = [(it, f, aid.get(it.action)) for it, f in items if it.action is not None]
            reads = _union([e for it in rw.items for e in (it.guard, it.value)], self.cc)
            kf = None if reads is None else state_key(reads)
            memo: dict = {}
            state_r = []
            act_r = []
            fr: dict = {}  # one Fraction per distinct value
            # sums stay ints while the values are (Fraction arithmetic is the slow part
            # of building large models); Fraction(total) at the end
            for s, v in enumerate(states):
                pl = plan_of[s]
                if kf is not None and pl >= 0:
                    k = (pl, kf(v))
                    got = memo.get(k)
                    if got is not None:
                        state_r.append(got[0])
                        act_r.append(got[1])
                        continue
                total = 0
                for it, f in st_items:
                    total += f(v)
                sr = fr.get(total) or fr.setdefault(total, Fraction(total))
                row: dict[int, Fraction] = {}
                here = transitions[s]
                for it, f, a in tr_items:
                    if a is None or a not in here:
                        continue
                    x = f(v)
                    if x is not None:
                        row[a] = row.get(a, 0) + x
                ar = {a: fr.get(x) or fr.setdefault(x, Fraction(x)) for a, x in row.items()}
                state_r.append(sr)
                act_r.append(ar)
                if kf is not None and pl >= 0 and len(memo) < MEMO_LIMIT:
                    memo[k] = (sr, ar)
            out.append(RewardStructure(rw.name, tuple(state_r), tuple(act_r)))
        return tuple(out)

    def _reward_item(self, it):
        """``v -> the item's reward in v`` (0 for a state item, None for a transition
        item, where its guard is false), remembered by the values of the variables the
        guard and value read (at most MEMO_LIMIT); errors are not remembered."""
        g, f = self.cc.function(it.guard), self.cc.function(it.value)
        off = 0 if it.action is None else None

        def item(v):
            return self._reward_value(f, v, it) if self._reward_guard(g, v, it) else off
        reads = _union([it.guard, it.value], self.cc)
        return item if reads is None else remembered(item, state_key(reads), MEMO_LIMIT)

    def _reward_guard(self, g, v, it) -> bool:
        r = self._eval(g, v, it.guard, f"the reward guard at line {it.line}")
        if type(r) is not bool:
            raise self.err(f"the reward guard is not boolean (value {show_value(r)})", it.guard,
                           label="type")
        return r

    def _reward_value(self, f, v, it) -> int | Fraction:
        r = self._eval(f, v, it.value, f"the reward at line {it.line}")
        t = type(r)
        if t is int or t is Fraction:
            return r
        if t is bool:
            raise self.err(f"the reward {show_value(r)} is not a number", it.value, label="type")
        return Fraction(r)
