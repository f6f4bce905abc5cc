"""Every PRISM-language model under ../shared/benchmarks/external: built with Storm's counts, or
rejected for a named reason.

Storm's counts are taken live from stormpy when it imports, else from
``tests/golden/storm_counts.json`` (recorded with stormpy 2.0.0). A model missing from the
golden file is a failure, and the number of models collected is asserted, so that a test
that silently runs nothing cannot pass (STYLE.md 11).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from surecost.grammar import ast
from surecost.grammar.errors import ModelError
from surecost.grammar.loader import load_model
from surecost.grammar.parser import parse_model_file

EXTERNAL = Path(__file__).resolve().parents[2] / "shared" / "benchmarks" / "external"

GOLDEN = json.loads((Path(__file__).parent / "golden" / "storm_counts.json").read_text())["models"]

# Models we refuse, with the rule each breaks (label, words of the message).
REJECTED = {
    # no observables at all: Storm makes everything unobservable (1 observation)
    "storm/globalvars.prism": ("no-observables", "this pomdp declares no observables"),
    # upstream bug: guess : [0..3] but [guess4] sets guess'=4 (Storm does not range-check)
    "prism/prism-examples/pomdps/crypt/crypt5.prism":
        ("range", "gives guess=4, outside its range [0..3]"),
}
# Parsed only (none now: PAYNT's rocks-4-20, 215 041 states, took 110 s to build until
# session 10's builder; it now builds in about 3 s and is checked like the others).
TOO_LARGE: set[str] = set()
N_MODELS = 56


def prism_models() -> list[str]:
    """Return the PRISM-language files (``.prism``, ``.nm``, ``.pm``, PAYNT ``sketch.templ``)."""
    out = []
    for p in sorted(EXTERNAL.rglob("*")):
        if not p.is_file():
            continue
        if p.suffix in (".prism", ".nm", ".pm"):
            out.append(p)
        elif p.name == "sketch.templ":
            head = p.read_text(encoding="utf-8", errors="replace")[:300].lstrip()
            if not head.startswith(("@", "// Exported")):  # those are Storm DRN files
                out.append(p)
    return [str(p.relative_to(EXTERNAL)) for p in out]


MODELS = prism_models()


def test_collected_all_models_and_golden_matches():
    assert len(MODELS) == N_MODELS, (len(MODELS), MODELS)
    assert sorted(GOLDEN) == MODELS, set(GOLDEN) ^ set(MODELS)
    assert set(REJECTED) | TOO_LARGE <= set(MODELS)
    built = [m for m in MODELS if m not in REJECTED and m not in TOO_LARGE]
    assert (len(built), len(REJECTED), len(TOO_LARGE)) == (54, 2, 0)


def storm_counts(rel: str) -> dict:
    """Storm's counts for ``rel``: live with stormpy, else the golden record."""
    assert rel in GOLDEN, f"{rel} is missing from tests/golden/storm_counts.json"
    gold = GOLDEN[rel]
    try:
        import stormpy
    except ImportError:
        return gold
    if "storm_note" in gold:  # Storm refuses the file as is; the golden counts come from a fix-up
        return gold
    prog = stormpy.parse_prism_program(str(EXTERNAL / rel))
    if gold["constants"]:
        prog, _ = stormpy.instantiate_constants(prog, gold["constants"], [])
    opts = stormpy.BuilderOptions([])
    opts.set_build_choice_labels()
    opts.set_build_all_labels()
    opts.set_build_all_reward_models()
    m = stormpy.build_model(prog, options=opts)
    live = {
        "states": m.nr_states, "choices": m.nr_choices, "observations": m.nr_observations,
        "labels": {lab: m.labeling.get_states(lab).get_number_of_set_bits()
                   for lab in m.labeling.get_labels()},
        "rewards": sorted(m.reward_models.keys()),
    }
    for k in live:
        assert live[k] == gold[k], (rel, k, live[k], gold[k])
    return live


def observable_names(path) -> set[str]:
    return {o.name for o in parse_model_file(path).of(ast.ObservableItem)}


@pytest.mark.parametrize("rel", [m for m in MODELS if m not in TOO_LARGE])
def test_external_model(rel):
    consts = GOLDEN[rel]["constants"] if rel in GOLDEN else ""
    if rel in REJECTED:
        label, words = REJECTED[rel]
        with pytest.raises(ModelError) as e:
            load_model(EXTERNAL / rel, consts)
        assert e.value.label == label, (e.value.label, str(e.value))
        assert words in e.value.message, e.value.message
        assert e.value.line and e.value.path.endswith(Path(rel).name), str(e.value)
        return
    want = storm_counts(rel)
    m = load_model(EXTERNAL / rel, consts)
    got = (m.n_states, m.n_choices, m.n_observations)
    assert got == (want["states"], want["choices"], want["observations"]), (rel, got, want)
    labels = {k: len(v) for k, v in m.labels.items()}
    # boolean `observable "name" = e;` items are labels too (PRISM's use; Storm has none)
    extra = {k for k in set(labels) - set(want["labels"]) if k in observable_names(EXTERNAL / rel)}
    assert {k: n for k, n in labels.items() if k not in extra} == want["labels"], (rel, labels, want)
    assert sorted(r.name or "" for r in m.rewards) == want["rewards"], rel


def test_named_reference_models():
    """DESIGN §9's models build with the sizes the reference values are about."""
    m = load_model(EXTERNAL / "storm/maze2.prism", "sl=0")
    assert (m.n_states, m.n_choices, m.n_observations) == (15, 54, 8)
    assert len(m.labels["goal"]) == 1 and m.rewards[0].cost(1, m.actions.index("east")) == \
        __import__("fractions").Fraction(1, 7)
    m = load_model(EXTERNAL / "prism/prism-examples/pomdps/simple/maze.prism")
    assert (m.n_states, m.n_observations) == (12, 8)
    assert re.fullmatch(r"s=-1", m.state_name(0)) and m.initial == ((0, 1),)
    assert m.labels["target"] == {m.state_index()["s=10"]}  # an observable used as a label
