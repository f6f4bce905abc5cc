"""Semantics of the model language: constants, sync, renaming, ranges, sums, observations, rewards."""

from __future__ import annotations

from fractions import Fraction as F

import pytest

from surecost.grammar import ast
from surecost.grammar.errors import ModelError
from surecost.grammar.expressions import Compiler, states_where
from surecost.grammar.properties import parse_property
from surecost.grammar.semantics import build_text


def build(text, constants=None, **kw):
    return build_text(text, constants or {}, source="t.prism", **kw)


def fails(text, constants=None, **kw) -> ModelError:
    with pytest.raises(ModelError) as e:
        build(text, constants, **kw)
    return e.value


def dist(m, s, action):
    """Return {state name: probability} of ``action`` in state ``s``."""
    a = m.actions.index(action)
    return {m.state_name(t): p for t, p in m.transitions[s][a]}


def test_exact_probabilities_and_rational_division():
    m = build("""pomdp
observables x endobservables
const double p = 0.1;
module m
  x : [0..3];
  [a] x=0 -> p:(x'=1) + 1/3:(x'=2) + (1-p-1/3):(x'=3);
  [a] x>0 -> true;
endmodule""")
    assert dist(m, 0, "a") == {"x=1": F(1, 10), "x=2": F(1, 3), "x=3": F(17, 30)}
    assert m.n_states == 4 and m.n_choices == 4 and m.n_observations == 4
    assert m.constants["p"] == F(1, 10)


def test_expression_functions_are_exact():
    comp = Compiler("e", constants={"N": 7})
    e = lambda t: comp.value(build_text.__globals__["parse_model"](f"formula f = {t};").of(ast.Formula)[0].expr)  # noqa: E731
    assert e("5/2") == F(5, 2)
    assert e("floor(5/2)") == 2 and type(e("floor(5/2)")) is int
    assert e("ceil(N/2)") == 4
    assert e("pow(2, 10)") == 1024 and type(e("pow(2, 10)")) is int
    assert e("pow(0.5, 3)") == F(1, 8)
    assert e("pow(2, -1)") == F(1, 2)
    assert e("mod(-1, 3)") == 2
    assert e("min(3, 1.5, N)") == F(3, 2)
    assert e("max(1, 2) = 2 ? 0.1 : 0.2") == F(1, 10)
    assert e("true => false") is False
    assert e("false <=> false") is True
    assert e("1e-3") == F(1, 1000)
    with pytest.raises(ModelError, match="division by zero"):
        e("1/0")
    with pytest.raises(ModelError, match="log"):
        e("log(8, 2)")


def test_constants_overrides_and_errors():
    src = """pomdp
observables x endobservables
const int N;
const double sl = 1/10;
const K = N + 1;
module m x : [0..K]; [a] true -> (x'=min(x+1, K)); endmodule"""
    m = build(src, {"N": "2", "sl": "1/5"})
    assert m.constants == {"N": 2, "sl": F(1, 5), "K": 3}
    assert m.n_states == 4
    e = fails(src)
    assert e.label == "undefined-constant" and "-c N=" in e.message and (e.line, e.column) == (3, 11)
    e = fails(src, {"N": "2", "M": "1"})
    assert "no constant M" in e.message and "N, K, sl" in e.message.replace("K, N", "N, K") or \
        "no constant M" in e.message
    e = fails(src, {"N": "0.5"})
    assert "N is an int" in e.message and "not an integer" in e.message
    e = fails(src, {"N": "2", "sl": "abc"})
    assert "sl is a double" in e.message
    e = fails("pomdp observables x endobservables const int a = b; const int b = a; "
              "module m x : [0..1]; endmodule")
    assert "in terms of itself" in e.message


def test_bool_constants_and_variables():
    m = build("""pomdp
observables b endobservables
const bool go;
module m b : bool init false; [a] !b & go -> (b'=true); [a] b -> true; endmodule""",
              {"go": "true"})
    assert m.state_name(0) == "b=false" and m.state_name(1) == "b=true"
    assert m.valuations == ((0,), (1,))
    e = fails("pomdp observables b endobservables module m b : bool; [a] true -> (b'=2); endmodule")
    assert e.label == "type" and "b is a bool" in e.message


def test_synchronisation_multiplies_and_combines():
    m = build("""pomdp
observables x, y endobservables
module m1 x : [0..1]; [s] x=0 -> 0.5:(x'=1) + 0.5:true; [s] x=1 -> true; endmodule
module m2 y : [0..1]; [s] y=0 -> 0.5:(y'=1) + 0.5:true; [t] true -> (y'=0); endmodule""")
    assert m.n_states == 4
    d = dist(m, 0, "s")
    assert d == {"x=0,y=0": F(1, 4), "x=1,y=0": F(1, 4), "x=0,y=1": F(1, 4), "x=1,y=1": F(1, 4)}, d
    # [s] needs both modules: in y=1 m2 has no enabled [s], so only [t] remains
    s11 = m.state_index()["x=1,y=1"]
    assert {m.actions[a] for a in m.transitions[s11]} == {"t"}


def test_unlabelled_commands_interleave_but_two_enabled_are_refused():
    m = build("""pomdp
observables x endobservables
module m1 x : [0..2]; [] x<2 -> (x'=x+1); [] x=2 -> true; endmodule""")
    assert m.actions == ("",) and m.n_choices == 3
    e = fails("""pomdp
observables x endobservables
module m1 x : [0..2]; [] x<2 -> (x'=x+1); endmodule
module m2 y : [0..2]; [] y<2 -> (y'=y+1); endmodule""")
    assert e.label == "nondeterminism" and "two unlabelled commands (lines 3 and 4)" in e.message


def test_two_commands_of_one_label_enabled_is_refused():
    e = fails("""pomdp
observables x endobservables
module m x : [0..2];
  [a] x=0 -> (x'=1);
  [a] x<2 -> (x'=2);
endmodule""")
    assert e.label == "nondeterminism"
    assert "two [a] commands of one module (lines 4 and 5)" in e.message and "state (x=0)" in e.message
    assert (e.line, e.column) == (5, 3)


def test_renaming_renames_variables_actions_constants_and_formulas():
    m = build("""pomdp
observables x1, x2 endobservables
const int a1 = 1;
const int a2 = 2;
formula f1 = x1 < a1;
formula f2 = x2 < a2;
module m1 x1 : [0..2]; [go1] f1 -> (x1'=x1+a1); [tick] true -> true; endmodule
module m2 = m1 [x1=x2, go1=go2, a1=a2, f1=f2] endmodule""")
    assert m.actions == ("go1", "go2", "tick")
    assert dist(m, 0, "go2") == {"x1=0,x2=2": 1}
    e = fails("""pomdp observables x endobservables
module m1 x : [0..2]; endmodule
module m2 = m1 [a=b] endmodule""")
    assert "must rename the local variable x" in e.message
    e = fails("pomdp observables x endobservables module m2 = m9 [x=y] endmodule")
    assert e.label == "unknown-module"


def test_range_check_names_state_command_and_value():
    e = fails("""pomdp
observables x endobservables
module m x : [0..2];
  [a] true -> (x'=x+1);
endmodule""")
    assert e.label == "range"
    assert "x=3, outside its range [0..2]" in e.message and "state (x=2)" in e.message
    assert "line 4" in e.message and (e.line, e.column) == (4, 16)


def test_distribution_sums_exactly_and_normalize():
    src = """pomdp
observables x endobservables
module m x : [0..2];
  [a] x=0 -> 0.3:(x'=1) + 0.6:(x'=2);
  [a] x>0 -> true;
endmodule"""
    e = fails(src)
    assert e.label == "probability-sum" and "sum to 9/10, not 1" in e.message
    assert "state (x=0)" in e.message and (e.line, e.column) == (4, 3)
    m = build(src, normalize=True)
    assert dist(m, 0, "a") == {"x=1": F(1, 3), "x=2": F(2, 3)}
    assert any("normalised 1 command distribution" in w and "9/10" in w for w in m.warnings), m.warnings
    e = fails(src.replace("0.3:", "-0.4:").replace("0.6:", "1.4:"))
    assert e.label == "probability" and "negative probability -2/5" in e.message


def test_zero_probability_branches_are_dropped():
    m = build("""pomdp
observables x endobservables
const double sl = 0;
module m x : [0..1]; [a] x=0 -> (1-sl):(x'=1) + sl:(x'=5); [a] x=1 -> true; endmodule""")
    assert dist(m, 0, "a") == {"x=1": 1}


def test_observations_from_variables_and_expressions():
    m = build("""pomdp
observables o endobservables
observable "far" = s > 1;
module m s : [0..3]; o : [0..1];
  [a] s<3 -> (s'=s+1) & (o'=1-o);
  [a] s=3 -> true;
endmodule""")
    assert m.n_observations == 4
    assert m.observation_names[m.observations[0]] == "o=0,far=false"
    assert m.observation_names[m.observations[3]] == "o=1,far=true"


def test_expression_observables_only_as_in_maze():
    m = build("""pomdp
observable "end" = s = 2;
module m s : [0..2]; [a] s<2 -> (s'=s+1); [a] s=2 -> true; endmodule""")
    assert m.n_observations == 2 and m.observation_names == ("end=false", "end=true")


def test_observation_rules():
    e = fails("pomdp module m x : [0..1]; [a] true -> true; endmodule")
    assert e.label == "no-observables" and "declare the model `mdp`" in e.message
    e = fails("pomdp observables z endobservables module m x : [0..1]; endmodule")
    assert "observables lists z" in e.message
    e = fails("""pomdp
observable "o" = true;
module m x : [0..1]; [a] x=0 -> (x'=1); [b] x=1 -> true; endmodule""")
    assert e.label == "observation-actions"
    assert "share the observation o=true but enable different actions, {[a]} and {[b]}" in e.message
    e = fails("""pomdp
observables x endobservables
module m x : [0..1]; [a] true -> true; endmodule
init true endinit""")
    assert e.label == "initial-observation"


def test_mdp_is_fully_observable():
    m = build("mdp module m x : [0..2]; [a] x<2 -> (x'=x+1); [b] x=2 -> true; endmodule")
    assert m.kind == "mdp" and m.n_observations == 3


def test_model_type_is_required_and_checked():
    assert fails("module m x : [0..1]; endmodule").label == "no-model-type"
    e = fails("dtmc module m x : [0..1]; endmodule")
    assert e.label == "model-type" and "not `dtmc`" in e.message


def test_init_block_gives_uniform_initial_distribution():
    m = build("""pomdp
observable "o" = true;
module m x : [0..3]; [a] true -> true; endmodule
init x >= 2 endinit""")
    assert m.initial == ((0, F(1, 2)), (1, F(1, 2)))
    assert [m.state_name(s) for s in range(m.n_states)] == ["x=2", "x=3"]
    e = fails("pomdp observables x endobservables module m x : [0..3] init 0; endmodule init true endinit")
    assert "use one or the other" in e.message


def test_state_order_initial_sorted_then_bfs():
    m = build("""pomdp
observable "o" = true;
module m x : [0..5];
  [a] x<5 -> 0.5:(x'=5) + 0.5:(x'=x+1);
  [a] x=5 -> true;
endmodule
init x<=1 endinit""")
    assert [m.state_name(s) for s in range(m.n_states)] == ["x=0", "x=1", "x=5", "x=2", "x=3", "x=4"]


def test_deadlocks_get_a_self_loop_and_a_label():
    m = build("""pomdp
observables x endobservables
module m x : [0..2]; [a] x<2 -> (x'=x+1); endmodule""")
    s2 = m.state_index()["x=2"]
    assert m.labels["deadlock"] == {s2} and m.labels["init"] == {0}
    assert m.transitions[s2] == {m.actions.index(""): ((s2, F(1)),)}
    assert any("1 deadlock state" in w for w in m.warnings), m.warnings


def test_labels_and_states_where():
    m = build("""pomdp
observables x endobservables
formula big = x >= 2;
label "goal" = big;
module m x : [0..3]; [a] x<3 -> (x'=x+1); [a] x=3 -> true; endmodule""")
    assert m.labels["goal"] == {2, 3}
    p = parse_property('Pmax>=1 [!"goal" U x=3 | big]')
    assert states_where(m, p.target) == {2, 3}
    assert states_where(m, p.avoid) == {2, 3}  # avoid = !(!"goal")
    q = parse_property("Pmax>=1 [x<2 U x=3]")
    assert states_where(m, q.avoid) == {2, 3}
    with pytest.raises(ModelError, match="unknown label"):
        states_where(m, parse_property('Rmin=? [F "nope"]').target)
    with pytest.raises(ModelError, match="unknown identifier 'y'"):
        states_where(m, parse_property("Rmin=? [F y=1]").target)


def test_unknown_identifier_is_positioned():
    e = fails("pomdp observables x endobservables\nmodule m x : [0..1];\n  [a] x=zz -> true;\nendmodule")
    assert e.label == "unknown-identifier" and "'zz'" in e.message and (e.line, e.column) == (3, 9)
    assert e.context and e.context.splitlines()[-1].index("^") == 10


def test_unused_formula_with_unknown_name_is_reported():
    e = fails("pomdp observables x endobservables\nformula f = x + nope;\nmodule m x : [0..1]; endmodule")
    assert e.label == "unknown-identifier" and "'nope'" in e.message and (e.line, e.column) == (2, 17)


def test_global_variables_and_bool_defaults():
    m = build("""pomdp
observables g, b endobservables
global g : [0..2] init 1;
module m1 b : bool; [a] !b -> (g'=2) & (b'=true); [a] b -> true; endmodule""")
    assert [v.name for v in m.variables] == ["g", "b"]
    assert [m.state_name(s) for s in range(m.n_states)] == ["g=1,b=false", "g=2,b=true"]


def test_rewards_state_and_transition_items():
    m = build("""pomdp
observables x endobservables
module m x : [0..2]; [a] x<2 -> (x'=x+1); [b] x<2 -> true; [] x=2 -> true; endmodule
rewards "cost"
  x=0 : 1/2;
  true : 1;
  [a] x<2 : 3;
  [a] x=1 : 0.25;
  [] true : 7;
endrewards
rewards x=2 : 1; endrewards""")
    cost, plain = m.rewards
    assert cost.name == "cost" and plain.name is None
    a, b, u = (m.actions.index(x) for x in ("a", "b", ""))
    assert cost.state == (F(3, 2), F(1), F(1))
    assert cost.action[1] == {a: F(13, 4)}
    assert cost.cost(0, a) == F(9, 2) and cost.cost(0, b) == F(3, 2)
    assert cost.cost(2, u) == 8
    assert plain.state == (0, 0, 1)


def test_two_modules_updating_one_variable_in_a_sync():
    e = fails("""pomdp
observables g endobservables
global g : [0..2];
module m1 x : [0..1]; [s] true -> (g'=1); endmodule
module m2 y : [0..1]; [s] true -> (g'=2); endmodule""")
    assert e.label == "sync-conflict" and "both update g" in e.message


def test_module_may_not_update_another_modules_variable():
    e = fails("""pomdp
observables x endobservables
module m1 x : [0..1]; endmodule
module m2 y : [0..1]; [s] true -> (x'=1); endmodule""")
    assert "module m2 updates x, a variable of module m1" in e.message


def test_constant_folding_keeps_lazy_errors():
    m = build("""pomdp
observables x endobservables
module m x : [0..1];
  [a] x=0 -> (false ? 1/0 : 1/2):(x'=1) + (1 - 1/2):true;
  [a] x=1 -> true;
endmodule""")
    assert dist(m, 0, "a") == {"x=0": F(1, 2), "x=1": F(1, 2)}
    e = fails("""pomdp
observables x endobservables
module m x : [0..1]; [a] x=1 & 1/0 > 0 -> true; [a] x=0 -> (x'=1); endmodule""")
    assert "division by zero" in e.message and "state (x=1)" in e.message


def test_guard_index_matches_plain_evaluation():
    # >= 8 commands pinned by s=K (indexed) plus one unpinned command per state
    cmds = "\n".join(f"  [a] s={k} & t=0 -> 1/2:(s'={(k + 1) % 9}) + 1/2:(t'=1);" for k in range(9))
    src = f"""pomdp
observables t endobservables
module m s : [0..8]; t : [0..1];
{cmds}
  [a] t=1 -> (t'=0);
endmodule"""
    m = build(src)
    assert m.n_states == 18 and m.n_choices == 18
    s = m.state_index()["s=3,t=0"]
    assert dist(m, s, "a") == {"s=4,t=0": F(1, 2), "s=3,t=1": F(1, 2)}


def test_boolean_checks_kept_where_the_value_may_not_be_a_bool():
    """Bool variables, comparisons and connectives skip the per-state ``_b`` check (their
    values are bools by construction); an int operand of ``&``, ``!`` or ``? :`` still
    fails with the guard's line."""
    m = build("""pomdp
observables b, x endobservables
module m b : bool init false; x : [0..2];
  [a] !b & (x<2 | b) -> (b'=!b) & (x'=(b ? x : x+1)); [a] b -> (b'=false); endmodule""")
    names = [m.state_name(s) for s in range(m.n_states)]
    assert names == ["b=false,x=0", "b=true,x=1", "b=false,x=1", "b=true,x=2", "b=false,x=2"]
    # b=false,x=2: the first guard is false, so the state is a deadlock (a self-loop)
    assert [dist(m, s, "a") for s in range(2)] == [{"b=true,x=1": 1}, {"b=false,x=1": 1}]
    for guard in ("x & true", "!x", "(x ? true : false)"):
        e = fails(f"pomdp observables x endobservables module m x : [0..1]; "
                  f"[a] {guard} -> true; endmodule")
        assert e.line == 1 and ("bool" in e.message or "type" in (e.label or "")), (guard, e)


MEMO_MODEL = """
mdp
formula d = max(x - y, y - x);
module m
  x : [0..6] init 0;
  y : [0..3] init 1;
  o : [0..1] init 0;
  [a] x < 6 -> 1/(d + 2) : (x'=x+1) + 1 - 1/(d + 2) : (y'=min(3, y+1));
  [b] true -> (x + y)/(x + y + 1) : (x'=0) + 1/(x + y + 1) : (o'=1 - o);
  [c] x = 6 -> K/(y + 1) : (y'=0) + 1 - K/(y + 1) : true;
endmodule
const double K = 1/2;
"""


def test_memoised_probabilities_build_the_same_model(monkeypatch):
    """Compiler.memo_function (probabilities remembered by the values of the variables
    they read) builds exactly what Compiler.function builds, and fails the same way."""
    memo = build_text(MEMO_MODEL)
    monkeypatch.setattr(Compiler, "memo_function", Compiler.function)
    plain = build_text(MEMO_MODEL)
    assert memo.n_states == plain.n_states > 20
    assert memo.transitions == plain.transitions and memo.valuations == plain.valuations
    bad = MEMO_MODEL.replace("K/(y + 1)", "K/(y - 1)")
    with pytest.raises(ModelError) as e_plain:
        build_text(bad)
    monkeypatch.undo()
    with pytest.raises(ModelError) as e_memo:
        build_text(bad)
    assert str(e_memo.value) == str(e_plain.value) and "division by zero" in str(e_memo.value)


SYNC_MODEL = """
mdp
formula near = (x - y <= 1) & (y - x <= 1);
module walker
  x : [0..5] init 0;
  [go] x < 5 -> 1/3 : (x'=x+1) + 2/3 : (x'=x);
  [go] x = 5 -> (x'=0);
  [look] near -> 1/(x + 2) : (x'=max(0, x-1)) + 1 - 1/(x + 2) : true;
endmodule
module chaser
  y : [0..5] init 2;
  t : bool init false;
  [go] y < x -> 1/2 : (y'=y+1) + 1/2 : (t'=!t);
  [go] y >= x -> 0.45 : (y'=max(0, y-1)) + 0.45 : (t'=!t) + 0.1 : true;
  [look] true -> (t'=near);
  [] t & x = 5 -> (t'=false);
endmodule
"""


def test_memoised_local_steps_build_the_same_model(monkeypatch):
    """The per-module (enabled commands), per-command (distribution) and synchronised
    product memos build exactly what the builder computes without them, count the
    normalised distributions the same way (once per state), and fail at the same state
    with the same message."""
    from surecost.grammar import semantics

    def both(text, **kw):
        monkeypatch.setattr(semantics, "MEMO_LIMIT", 1 << 16)
        try:
            memo = build(text, **kw)
        except ModelError as e:
            memo = str(e)
        monkeypatch.setattr(semantics, "MEMO_LIMIT", 0)
        try:
            plain = build(text, **kw)
        except ModelError as e:
            plain = str(e)
        return memo, plain

    memo, plain = both(SYNC_MODEL, normalize=True)
    assert memo.n_states == plain.n_states > 30
    assert memo.transitions == plain.transitions and memo.valuations == plain.valuations
    # 0.45 + 0.45 + 0.1 is exact, so nothing is normalised; 0.4 makes [go] sum to 0.95
    memo, plain = both(SYNC_MODEL.replace("0.1 : true", "0.05 : true"), normalize=True)
    assert memo.transitions == plain.transitions and memo.warnings == plain.warnings
    (w,) = [w for w in memo.warnings if "normalised" in w]
    n = int(w.split("normalised ")[1].split()[0])
    states_y_ge_x = sum(1 for v in memo.valuations if v[1] >= v[0] and v[0] < 5)
    assert n >= states_y_ge_x > 5  # once per state (and action) where it is used
    # an update out of range in some reachable states only: same first state, same message
    memo, plain = both(SYNC_MODEL.replace("(x'=max(0, x-1))", "(x'=x-1)"))
    assert isinstance(memo, str) and memo == plain and "outside its range" in memo
    # a clash between synchronised updates, found after memoised states of that action
    clash = ("global g : [0..1] init 0;\n" + SYNC_MODEL
             .replace("[look] true -> (t'=near)", "[look] y != 3 -> (t'=near); [look] y = 3 -> (g'=1)")
             .replace("1 - 1/(x + 2) : true", "1 - 1/(x + 2) : (g'=x=1?1:0)"))
    memo, plain = both(clash)
    assert isinstance(memo, str) and memo == plain and "both update g" in memo, memo
    # reward items are remembered the same way, lazily: a guard false, or an action not
    # enabled, never evaluates the value
    rew = SYNC_MODEL + """rewards "r"
  near : 1/(x + 1); [go] t : x; [look] x > 1 : 3/(x - 1); [look] true : 1;
endrewards"""
    memo, plain = both(rew)
    assert repr(memo.rewards) == repr(plain.rewards) and any(memo.rewards[0].action)
    memo, plain = both(rew.replace("3/(x - 1)", "3/(x - 4)"))
    assert isinstance(memo, str) and memo == plain and "division by zero" in memo, memo


def test_builder_reports_progress_on_large_models(monkeypatch):
    """``progress`` hears about the exploration (every 1024 states once PROGRESS_EVERY
    has passed) and does not change the model; no callback, no messages."""
    from surecost.grammar import semantics

    src = """mdp
module m x : [0..5000] init 0; [a] x < 5000 -> 1/2 : (x'=x+1) + 1/2 : true; endmodule"""
    monkeypatch.setattr(semantics, "PROGRESS_EVERY", 0.0)
    got = []
    m = build(src, progress=got.append)
    assert m.n_states == 5001 and m.transitions == build(src).transitions
    assert len(got) == 4 and got[0].startswith("building: 1025 states found, 0 to expand, ")


def test_load_model_freezes_what_it_built_only_on_success(tmp_path):
    """load_model pauses the cyclic GC while building and, on success, freezes what is
    alive (a large model is never scanned again); after an error nothing is frozen, and
    the collector is enabled again either way."""
    import gc

    from surecost.grammar.loader import load_model

    good = tmp_path / "m.prism"
    good.write_text("mdp module m x : [0..3]; [a] x < 3 -> (x'=x+1); endmodule")
    bad = tmp_path / "bad.prism"
    bad.write_text("mdp module m x : [0..3]; [a] true -> (x'=x+1); endmodule")
    assert gc.isenabled()
    try:
        gc.unfreeze()
        load_model(good)
        assert gc.isenabled() and gc.get_freeze_count() > 0
        gc.unfreeze()
        with pytest.raises(ModelError, match="outside its range"):
            load_model(bad)
        assert gc.isenabled() and gc.get_freeze_count() == 0
        gc.disable()  # an outer pause (or a caller's own choice) is left as it was
        load_model(good)
        assert not gc.isenabled() and gc.get_freeze_count() == 0
    finally:
        gc.enable()
        gc.unfreeze()
