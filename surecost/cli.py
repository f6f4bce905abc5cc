"""The ``surecost`` command line (DESIGN §8: the stable contract).

Each subcommand's work lives in ``surecost/cmd_<name>.py`` as ``run(args) -> int``; this
module only declares the options, turns user mistakes (:class:`ModelError`) into a
positioned message and exit 2, and maps Ctrl-C to exit 3 (best results printed by the
subcommand first).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import signal
import sys
from fractions import Fraction

from . import __version__

EXIT_OK, EXIT_FAIL, EXIT_USAGE, EXIT_LIMIT = 0, 1, 2, 3


class _Parser(argparse.ArgumentParser):
    json_errors = False  # set by main() when the command line asks for --json

    def error(self, message):  # argparse exits 2 on usage errors too; keep its text
        self.print_usage(sys.stderr)
        if self.json_errors:
            _print_json_error(f"{self.prog}: {message}", check=self.prog.endswith(" check"))
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _print_json_error(message: str, check: bool = False) -> None:
    """The one JSON object --json promises on stdout, for a run refused as a user error;
    for ``check``, in the shape of its report (docs/certificate.md)."""
    obj = {"verdict": "UNKNOWN", "exit": EXIT_USAGE, "error": message, "obligations": []} \
        if check else {"error": message, "exit": EXIT_USAGE}
    print(json.dumps(obj, indent=1))


def _rational(text: str) -> Fraction:
    """An exact rational from ``p/q`` or decimal text (``0.1`` is 1/10, not the float)."""
    try:
        return Fraction(text.strip())
    except (ValueError, ZeroDivisionError):
        raise argparse.ArgumentTypeError(f"not a rational number: {text!r} "
                                         "(write e.g. 0.1, 1/1000 or 1e-3)") from None


def _seconds(text: str) -> float:
    """A time limit: non-negative seconds (``inf``: none). NaN is refused: every deadline
    comparison with it is false, so a run given ``nan`` never stopped."""
    try:
        s = float(text)
    except ValueError:
        s = math.nan
    if not s >= 0:
        raise argparse.ArgumentTypeError(f"not a non-negative number of seconds: {text!r}")
    return s


def _count(text: str) -> int:
    """A non-negative integer limit (``--max-k``, ``--max-beliefs``)."""
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"not a non-negative integer: {text!r}")
    return n


def _common(p: argparse.ArgumentParser, model: bool = True) -> None:
    if model:
        p.add_argument("model", metavar="MODEL",
                       help="PRISM model (.prism/.nm), Cassandra .POMDP or Storm DRN file")
    p.add_argument("-c", "--const", dest="const", action="append", default=[],
                   metavar="N=4,...", help="set or override constants (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("-v", "--verbose", action="store_true", help="more detail")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="surecost",
        description="Certified bounds on the optimal expected cost to reach a target "
        "almost surely in a POMDP (PRISM language, Cassandra .POMDP or Storm DRN).",
    )
    ap.add_argument("--version", action="version", version=f"surecost {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("info", help="sizes, observations, actions, labels, rewards of a model")
    _common(p)

    p = sub.add_parser("winning", help="almost-sure analysis: winning belief supports, Allow")
    _common(p)
    p.add_argument("--prop", metavar="P", help='property, e.g. \'Pmax>=1 [F "goal"]\'')
    p.add_argument("--dot", metavar="FILE", help="draw the winning belief-support MDP (Graphviz)")
    p.add_argument("--cert", metavar="FILE", help="write a certificate of the qualitative claim")
    p.add_argument("--engine", choices=["bdd", "explicit"], default="bdd",
                   help="BDD engine (default) or plain sets")
    p.add_argument("--time-limit", type=_seconds, metavar="S",
                   help="stop exploring after S seconds")

    p = sub.add_parser("solve", help="certified [lower, upper] bounds on the optimal cost")
    _common(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--prop", metavar="P", help='property (default: Rmin=? [F "goal"])')
    g.add_argument("--props", metavar="FILE", help="file of properties, one per line")
    p.add_argument("--epsilon", type=_rational, default=Fraction(1, 10), metavar="E",
                   help="precision, an exact rational: 0.1 (default), 1/1000, 1e-3")
    p.add_argument("--mode", choices=["mult", "add"], default="mult",
                   help="stop when gap <= E*lower (mult, default) or gap <= E (add)")
    p.add_argument("--method", choices=["paper", "bounds"], default=None,
                   help="bounds (default): certified point-based bounds (a sub-solution "
                        "below, a finite-state controller above, Algorithm 1's exact "
                        "values where it is fast); paper: the paper's Algorithm 1 alone "
                        "(the default with --max-k or --max-beliefs, its limits)")
    p.add_argument("--time-limit", type=_seconds, metavar="S",
                   help="stop each property's solve after S seconds, model building not "
                        "counted (exit 3)")
    p.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="--method bounds: search with N processes, the N-1 extra ones "
                        "looking for lower-bound points only and sharing them (default 1: "
                        "one process); N up to the number of cores makes sense")
    p.add_argument("--max-beliefs", type=_count, metavar="N",
                   help="--method paper: stop past N beliefs (exit 3)")
    p.add_argument("--max-k", type=_count, metavar="K",
                   help="--method paper: stop after horizon K (exit 3)")
    p.add_argument("--cert", metavar="FILE", help="write a proof certificate (JSON; for several "
                   "--props properties, one each: NAME.0.json, NAME.1.json, ...)")
    p.add_argument("--strategy", metavar="FILE", help="write the strategy (JSON; for several "
                   "--props properties numbered like --cert)")

    p = sub.add_parser("check", help="verify a certificate with exact arithmetic")
    _common(p)
    p.add_argument("cert", metavar="CERT", help="certificate written by solve/winning --cert")

    p = sub.add_parser("import", help="convert a Cassandra .POMDP or Storm DRN file to the "
                       "PRISM language")
    p.add_argument("file", metavar="FILE.POMDP|FILE.drn")
    p.add_argument("--target", metavar="T",
                   help="Cassandra (required): target states, names/indices (a,b,3..5) or "
                   "obs:NAME; a DRN file keeps its labels and rewards and takes no options")
    p.add_argument("--cost", default="1", metavar="C",
                   help="a constant (default 1), 'file' (values: cost) or 'negreward'")
    p.add_argument("--start", metavar="S", help="uniform start over these states (default: file's)")
    p.add_argument("--initial", choices=["step", "belief"], default="step",
                   help="step: one initial state whose every action draws the start state "
                   "(default; Storm needs one initial state); belief: start distribution on "
                   "copies of the start states observing 'init' (uniform starts only)")
    p.add_argument("--observations", choices=["file", "most-likely"], default="file",
                   help="file: as written (noisy observations compiled into states); "
                   "most-likely: each O(s',a,.) row becomes its most likely observation")
    p.add_argument("-o", "--output", required=True, metavar="FILE.prism")
    p.add_argument("-q", "--quiet", action="store_true")
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("evaluate", help="exact cost and reach probability of a given strategy")
    _common(p)
    p.add_argument("strategy", metavar="STRATEGY", help="a JSON strategy, or a word 'a b c'")
    p.add_argument("--prop", metavar="P", help='the property whose target and costs count '
                   '(default: Rmin=? [F "goal"])')

    p = sub.add_parser("teach", help="generate the paper's teaching constructions")
    tsub = p.add_subparsers(dest="construction", metavar="CONSTRUCTION", parser_class=_Parser)
    t = tsub.add_parser("pfa-reduction", help="PFA -> POMDP of the undecidability proof (§3)")
    t.add_argument("pfa", metavar="PFA.json")
    t.add_argument("-o", "--output", required=True)
    t = tsub.add_parser("lower-bound", help="the family F(N) with double-exponential cost (§4.1)")
    t.add_argument("n", type=int, metavar="N")
    t.add_argument("-o", "--output", required=True)
    t.add_argument("--strategy", metavar="FILE",
                   help="also write the optimal strategy (JSON, for `surecost evaluate`)")
    return ap


def main(argv: list[str] | None = None) -> int:
    from surecost.grammar.errors import ModelError

    ap = build_parser()
    _Parser.json_errors = "--json" in (sys.argv[1:] if argv is None else argv)
    args = ap.parse_args(argv)
    if not args.command:
        ap.print_help()
        return EXIT_USAGE
    if hasattr(args, "const"):
        args.const = ",".join(args.const)
    try:
        mod = importlib.import_module(f"surecost.cmd_{args.command}")
    except ModuleNotFoundError as e:
        if e.name != f"surecost.cmd_{args.command}":
            raise
        print(f"surecost: '{args.command}' is not available in this build yet", file=sys.stderr)
        return EXIT_USAGE
    # `timeout`, batch schedulers and `kill` stop a run with SIGTERM: treat it as Ctrl-C, so
    # the best certified bounds so far (and --cert/--strategy files) are not lost.
    try:
        old_term = signal.signal(signal.SIGTERM, _terminate)
    except ValueError:  # not the main thread (an embedding program): leave signals alone
        old_term = None
    try:
        _check_outputs(args)
        return mod.run(args)
    except ModelError as e:
        _hint_cassandra_target(e, args)
        print(f"surecost: error: {e}", file=sys.stderr)
        if getattr(args, "json", False):  # --json promises one JSON object on stdout
            _print_json_error(str(e))
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("surecost: interrupted", file=sys.stderr)
        return EXIT_LIMIT
    except BrokenPipeError:
        return EXIT_OK
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


def _hint_cassandra_target(e, args) -> None:
    """A Cassandra file read without ``-c target=...`` has no "goal" label, so the default
    property fails with 'unknown label "goal" (the model has: none)'; say how to give one
    (info shows it as a warning, but solve/winning/evaluate stopped before showing it)."""
    from surecost.grammar.loader import CASSANDRA_SUFFIXES

    model = str(getattr(args, "model", "")).lower()
    if (e.label == "unknown-label" and model.endswith(CASSANDRA_SUFFIXES)
            and "target=" not in getattr(args, "const", "")):  # main joined the -c items
        e.message += "; a Cassandra file gets its \"goal\" label from -c target=STATES"


# The options naming files that a command writes, checked before any work: a certificate
# path in a missing folder used to surface as a traceback after the whole solve. The same
# names are inputs of some commands (check's CERT, evaluate's STRATEGY): not checked there.
_OUTPUTS = (("cert", "--cert"), ("strategy", "--strategy"), ("dot", "--dot"),
            ("output", "-o"))
_INPUTS = {("check", "cert"), ("evaluate", "strategy")}


def _check_outputs(args) -> None:
    """Refuse an output path that cannot be written (a directory, a missing or read-only
    folder) before solving, as a user error (exit 2), so no run is lost at its end."""
    from surecost.grammar.errors import ModelError

    for attr, flag in _OUTPUTS:
        if (args.command, attr) in _INPUTS:
            continue
        path = getattr(args, attr, None)
        if not path:
            continue
        folder = os.path.dirname(path) or "."
        if os.path.isdir(path):
            why = "it is a directory"
        elif not os.path.isdir(folder):
            why = f"no folder {folder}"
        elif not os.access(folder, os.W_OK | os.X_OK):
            why = f"folder {folder} is not writable"
        else:
            continue
        raise ModelError(f"cannot write {path}: {why}", flag)


def _terminate(signum, frame):
    raise KeyboardInterrupt


if __name__ == "__main__":
    sys.exit(main())
