"""`nanopos experiment run|list|check FILE` and `nanopos demo` (the main job)."""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from typing import Any

from nanopos_tools.cli.ros import CliError


def add_parsers(subparsers: Any) -> None:
    parser = subparsers.add_parser("experiment", help="run a shipped or your own experiment file")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    p = verbs.add_parser("run", help="run every scheme of an experiment, record, analyse, report")
    p.add_argument("file", help="experiment YAML, or the name of a shipped one (see `nanopos experiment list`)")
    p.add_argument("--quick", action="store_true", help="use the file's quick: overrides (CI size)")
    p.add_argument("--mode", choices=["composed", "distributed"], help="override the file's mode")
    p.add_argument("--run", action="append", default=[], metavar="NAME", help="only these runs")
    p.add_argument("--bags", default="bags", help="where the run folder goes (default bags/)")
    p.add_argument("--json", action="store_true", help="the result as one JSON document on stdout")
    p.add_argument("--allow", default="", metavar="STATUS[,STATUS]",
                   help="run verdicts that still exit 0, e.g. --allow saturated (default: only ok exits 0; "
                        "one of saturated, data_lost, diverged, failed)")
    p = verbs.add_parser("list", help="the shipped experiments")
    p.add_argument("--json", action="store_true")
    p = verbs.add_parser("check", help="validate an experiment file without running it")
    p.add_argument("file")
    p.add_argument("--quick", action="store_true")
    parser.set_defaults(func=run)

    demo = subparsers.add_parser("demo", help="the main job: DI control of the Table 3.1 stage on an 80 Hz triangle")
    demo.add_argument("--json", action="store_true")
    demo.set_defaults(func=run_demo)


def _load(name: str, quick: bool) -> Any:
    from nanopos_tools.experiment import ExperimentError, load_experiment, resolve_experiment

    try:
        experiment = load_experiment(resolve_experiment(name), quick=quick)
    except ExperimentError as error:
        raise CliError(str(error)) from error
    for note in experiment.notes:  # a value given and not used is said, never dropped silently
        _say(f"note: {note}")
    return experiment


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def allowed(text: str) -> set[str]:
    from nanopos_tools.analysis.verdict import parse_allowed

    try:
        return parse_allowed(text)
    except ValueError as error:
        raise CliError(str(error)) from error


def execute(experiment: Any, bags: str, as_json: bool, allow: str = "") -> int:
    """Run, print the table (or JSON); exit 0 only when every run's verdict is ok (or allowed)."""
    from nanopos_tools.experiment import run_experiment, summary_table

    permitted = allowed(allow) | {"ok"}
    result = run_experiment(experiment, bags_dir=bags, progress=_say)
    if as_json:
        print(json.dumps(result.as_json(), default=str))
    else:
        print(summary_table(result))
        print(f"bags:   {result.folder}")
        print(f"report: {result.report if result.report else '(none: see the errors above)'}")
    bad = [r for r in result.runs if r.status not in permitted]
    if result.error:
        _say(f"{experiment.name}: failed: {result.error}")
        return 1
    if bad or not result.runs:
        _say(f"{experiment.name}: {len(bad)} of {len(result.runs)} run(s) not ok: "
             + ", ".join(f"{r.name} {r.status}" for r in bad)
             + (f" (allowed: {', '.join(sorted(permitted - {'ok'}))})" if permitted - {"ok"} else ""))
        return 1
    return 0


def run(args: argparse.Namespace) -> int:
    from nanopos_tools.experiment import shipped_experiments

    if args.verb == "list":
        shipped = shipped_experiments()
        if args.json:
            print(json.dumps({name: str(path) for name, path in shipped.items()}))
        else:
            for name, path in shipped.items():
                print(f"{name:<32} {path}")
        return 0
    experiment = _load(args.file, args.quick)
    if args.verb == "check":
        print(f"{experiment.name}: {len(experiment.runs)} run(s), {experiment.duration_s} s each, {experiment.mode}")
        return 0
    if args.mode:
        experiment = dataclasses.replace(experiment, mode=args.mode)
    if args.run:
        unknown = set(args.run) - {r.name for r in experiment.runs}
        if unknown:
            from nanopos_tools.names import unknown_message

            raise CliError(unknown_message(f"{experiment.name} has no run", sorted(unknown)[0],
                                           [r.name for r in experiment.runs]))
        experiment = dataclasses.replace(experiment, runs=[r for r in experiment.runs if r.name in args.run])
    allowed(args.allow)  # a bad --allow is refused before anything runs
    return execute(experiment, args.bags, args.json, args.allow)


def run_demo(args: argparse.Namespace) -> int:
    return execute(_load("demo", False), "bags", args.json)
