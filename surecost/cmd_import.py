"""``surecost import FILE.POMDP --target T [--cost C] [--start S] -o FILE.prism``,
``surecost import FILE.drn -o FILE.prism``.

Read a Cassandra file exactly (``grammar.cassandra``), compile its probabilistic
observations into states (paper, Remark 1.2), and write the PRISM-language model
(``grammar.writer``) atomically: a temporary file beside the output, then a rename.
Prints a summary (states, choices, observations, warnings such as row normalisation).
A Storm DRN file (``grammar.drn``) is explicit already: it is written as read, with its
labels, reward structures and initial states, and takes none of the Cassandra options.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from surecost.fileio import write_atomically
from surecost.grammar.cassandra import compile_pomdp, parse_cassandra, read_text
from surecost.grammar.errors import ModelError
from surecost.grammar.writer import action_identifiers, write_prism


def _header(args, cf, model) -> str:
    lines = [
        f"Imported by `surecost import` from {Path(args.file).name}",
        f"  target: {args.target}   cost: {args.cost}   start: {args.start or 'as in the file'}"
        f"   initial: {getattr(args, 'initial', 'step')}"
        f"   observations: {getattr(args, 'observations', 'file')}",
        f"  Cassandra: {cf.n_states} states, {len(cf.actions)} actions, "
        f"{len(cf.observations)} observations, values: {cf.values}"
        + (f", discount {float(cf.discount):g} (ignored: total cost)"
           if cf.discount is not None else ""),
        f"  built: {model.n_states} states, {model.n_choices} choices, "
        f"{model.n_observations} observations",
        "  variables: s = Cassandra state index (s = |S| is the initial step's state),",
        "             o = last observation (o = |Z| is 'init': nothing observed yet)",
        'property: Rmin=? [F "goal"]',
    ]
    named = [(i, n) for i, n in enumerate(cf.states) if n is not None]
    if named and len(named) <= 2000:
        lines.append("state names (s = index):")
        row = ""
        for i, n in named:
            item = f"{i}={n}"
            if len(row) + len(item) > 90:
                lines.append("  " + row.rstrip())
                row = ""
            row += item + " "
        if row:
            lines.append("  " + row.rstrip())
    names = [(i, n) for i, n in enumerate(cf.observations) if n is not None]
    if names:
        lines.append("observation names (o = index): "
                     + " ".join(f"{i}={n}" for i, n in names))
    for wmsg in model.warnings:
        lines.append(f"warning: {wmsg}")
    return "\n".join(lines)


def _write_output(path, text: str) -> Path:
    """Write the PRISM text atomically; a missing folder or a write error is the user's."""
    out = Path(path)
    if not out.parent.exists() and str(out.parent):
        raise ModelError("the output folder does not exist", str(out))
    try:
        write_atomically(out, text)
    except OSError as e:
        raise ModelError(f"cannot write the output: {e.strerror or e}", str(out)) from e
    return out


def _run_drn(args) -> int:
    """A DRN file is already explicit: write it as it is (labels, rewards, observations)."""
    from surecost.grammar.drn import load_drn

    given = [f"--{k}" for k, default in (("target", None), ("cost", "1"), ("start", None),
                                         ("initial", "step"), ("observations", "file"))
             if getattr(args, k, default) != default]
    if given:
        raise ModelError(f"{', '.join(given)}: only for Cassandra files; a DRN file keeps "
                         "its own labels, rewards and initial states", str(args.file))
    model = load_drn(args.file)
    header = "\n".join(
        [f"Imported by `surecost import` from {Path(args.file).name} (Storm DRN)",
         f"  {model.n_states} states, {model.n_choices} choices, "
         f"{model.n_observations} observations; s = the DRN state id",
         "  labels: " + (", ".join(f'"{k}"' for k in sorted(model.labels)) or "none"),
         "  rewards: " + (", ".join(f'"{r.name}"' for r in model.rewards) or "none")]
        + [f"warning: {w}" for w in model.warnings])
    text = write_prism(model, header=header)
    out = _write_output(args.output, text)
    summary = {"file": str(args.file), "output": str(out), "format": "drn",
               "states": model.n_states, "choices": model.n_choices,
               "observations": model.n_observations, "labels": sorted(model.labels),
               "rewards": [r.name for r in model.rewards], "warnings": list(model.warnings),
               "renamed_actions": _renamed(model)}
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        print(f"wrote {out}: {model.n_states} states, {model.n_choices} choices, "
              f"{model.n_observations} observations (from Storm DRN)")
        _tell(model, summary)
    return 0


def _renamed(model) -> dict[str, str]:
    """{action: its PRISM label} where the written file had to change the name."""
    return {a: n for a, n in zip(model.actions, action_identifiers(model)) if a != n}


def _tell(model, summary: dict) -> None:
    for wmsg in model.warnings:
        print(f"warning: {wmsg}", file=sys.stderr)
    if summary["renamed_actions"]:
        print("note: actions renamed to PRISM identifiers (a property or strategy for the "
              "written file uses the new names): "
              + ", ".join(f"{a} -> {n}" for a, n in summary["renamed_actions"].items()),
              file=sys.stderr)


def run(args) -> int:
    from surecost.grammar.loader import PRISM_SUFFIXES, is_drn

    if str(args.file).lower().endswith(PRISM_SUFFIXES):  # else: a Cassandra parse error at 1:1
        raise ModelError("already in the PRISM language: info, winning and solve read it "
                         "as it is; import converts Cassandra .POMDP or Storm DRN files",
                         str(args.file))
    if is_drn(args.file):
        return _run_drn(args)
    if args.target is None:
        raise ModelError("required for a Cassandra file: which states are the goal "
                         "(names/indices a,b,3..5 or obs:NAME)", "--target")
    initial = getattr(args, "initial", None) or "step"
    cf = parse_cassandra(read_text(args.file), str(args.file))
    observations = getattr(args, "observations", None) or "file"
    model = compile_pomdp(cf, target=args.target, cost=args.cost, start=args.start,
                          initial=initial, observations=observations)
    text = write_prism(model, header=_header(args, cf, model))
    out = _write_output(args.output, text)
    summary = {
        "file": str(args.file),
        "output": str(out),
        "states": model.n_states,
        "choices": model.n_choices,
        "observations": model.n_observations,
        "targets": len(model.labels.get("goal", ())),
        "cassandra_states": cf.n_states,
        "cassandra_actions": len(cf.actions),
        "cassandra_observations": len(cf.observations),
        "warnings": list(model.warnings),
        "renamed_actions": _renamed(model),
    }
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        print(f"{args.file}: {cf.n_states} states, {len(cf.actions)} actions, "
              f"{len(cf.observations)} observations (values: {cf.values})")
        print(f"wrote {out}: {model.n_states} states, {model.n_choices} choices, "
              f"{model.n_observations} observations, {summary['targets']} target state(s) "
              'labelled "goal"')
        _tell(model, summary)
    return 0
