"""`nanopos loop SCHEME [--plant P] [--params FILE]`: the measures and the figure of a designed loop
(issue 23 item 2) — a law as given, not tuned: the §3.3 measures (bandwidth of E, ‖N‖₂, ‖D‖∞,
margins, closed-loop poles) and with `--plot PNG` Bode magnitude and phase of L, T, E, N, |D|, the
Nyquist plot of L and the poles (nanopos_control.analysis.loop_figure).

The law's parameters come from `--params FILE` (a ROS 2 parameter file: the section of the scheme's
controller node, e.g. `/**/di_controller`, as `nanopos tune --write-params` and `param dump` write it)
and `--set NAME=VALUE`; a parameter given by neither is the controller node's declared default on
that plant (its thesis tuning, as the node would run), and the output says which ones those are.
The plant is `--plant`, else the file's `plant_preset`, else table_3_1. File keys that are not
parameters of the law (plant_preset, axis, ...) are listed as not used.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from nanopos_tools.cli.ros import CliError


def add_parser(subparsers: Any) -> None:
    from nanopos_control.tuning import scheme_names
    from nanopos_tools.cli.tune import PLANT_HELP

    parser = subparsers.add_parser(
        "loop", help="measures and figure of a designed loop (Bode of L, T, E, D, N; Nyquist; poles)",
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n\n", 1)[1])
    parser.add_argument("scheme", choices=scheme_names(), metavar="SCHEME", help=f"one of {', '.join(scheme_names())}")
    parser.add_argument("--plant", help=PLANT_HELP + " (default: the file's plant_preset, else table_3_1); on a "
                        "python-control plant every law parameter must be given (--params, --set)")
    parser.add_argument("--params", metavar="FILE", help="ROS 2 parameter file with the controller's section")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="a law parameter (SI units), after the file")
    parser.add_argument("--thesis-plant", action="store_true",
                        help="G_w with W_r, W_a only (no amplifier/sensor poles), as `tune --thesis-plant`")
    parser.add_argument("--plot", metavar="PNG", help="write the figure to this PNG")
    parser.add_argument("--json", action="store_true", help="one JSON document on stdout")
    parser.set_defaults(func=run)


def _file_section(path: str, node: str) -> dict[str, Any]:
    from nanopos_plant.models import safe_files
    from nanopos_tools.cli.param import file_values

    try:
        document = safe_files.load_yaml_file(Path(path), "parameter file")
    except safe_files.SafeFileError as error:
        raise CliError(str(error)) from error
    try:
        return file_values(document, f"/{node}")
    except ValueError as error:
        raise CliError(f"{path}: {error}") from error


def law_values(args: argparse.Namespace) -> tuple[dict[str, float], dict[str, str], list[str], str]:
    """(params by name, where each came from, file keys not used, plant) for the scheme. A parameter
    neither the file nor --set gives is the node's declared default (as the run report's designed loop,
    `analysis.designed.node_filled_parameters`)."""
    from nanopos_control.schemes import get, node_name
    from nanopos_tools.analysis.designed import node_filled_parameters
    from nanopos_tools.cli.tune import fixed_values

    entry = get(args.scheme)
    fields = entry.field_names()
    node = node_name(args.scheme)
    from_file = _file_section(args.params, node) if args.params else {}
    plant = args.plant or str(from_file.get("plant_preset") or "table_3_1")
    values: dict[str, float] = {}
    source: dict[str, str] = {}
    for name, value in from_file.items():
        if name in fields:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise CliError(f"{args.params}: {name} must be a number, got {value!r}")
            values[name], source[name] = float(value), args.params
    used_for_plant = {"plant_preset"} if not args.plant and "plant_preset" in from_file else set()
    unused = sorted(name for name in from_file if name not in fields and name not in used_for_plant)
    try:
        pinned = fixed_values(args.set, args.scheme)
    except CliError as error:
        raise CliError(str(error).replace("--fix", "--set")) from error
    for name, value in pinned.items():
        values[name], source[name] = value, "--set"
    if any(name not in values for name in fields):
        from nanopos_control.analysis.closed_loop import LoopPlant
        from nanopos_tools.cli.tune import load_plant

        found, _ = load_plant(plant)  # a mistyped --plant is named as the plant, not as the node's plant_preset
        if isinstance(found, LoopPlant):
            missing = [name for name in fields if name not in values]
            raise CliError(f"{plant} is a python-control plant: the controller node's defaults are per stage "
                           f"preset, so give {', '.join(missing)} with --params or --set")
        node_values = {k: v for k, v in from_file.items() if k not in fields and k != "plant_preset"}
        try:
            filled, filled_source = node_filled_parameters(args.scheme, values, plant, "", node_values)
        except ValueError as error:
            raise CliError(str(error)) from error
        for name in fields:
            if name not in values:
                values[name], source[name] = filled[name], f"{node}'s default on {plant}"
    return {name: values[name] for name in fields}, source, unused, plant


def run(args: argparse.Namespace) -> int:
    from nanopos_control.analysis.closed_loop import LoopPlant, close_loop
    from nanopos_control.analysis.measures import loop_measures
    from nanopos_control.analysis.stage import loop_plant
    from nanopos_control.tuning import get_scheme
    from nanopos_tools.cli.tune import MEASURE_UNITS, load_plant, measures_document, print_measures

    values, source, unused, plant_name = law_values(args)
    preset, _ = load_plant(plant_name, args.thesis_plant)
    scheme = get_scheme(args.scheme)
    try:
        params = scheme.params_class(**values).validated()
        if isinstance(preset, LoopPlant):  # a python-control plant: its file states the loop rate
            if preset.sample_rate_hz is None:
                raise ValueError(f"{plant_name} has no loop rate: build it with lti_plant(..., sample_rate_hz=...)")
            plant = preset
        else:
            plant = loop_plant(preset, include_instrumentation=not args.thesis_plant)
        law = scheme.law_class(params, float(plant.sample_rate_hz))
        loop = close_loop(law, plant)
    except ValueError as error:
        raise CliError(str(error)) from error
    measures = loop_measures(loop, plant)
    document = {"scheme": args.scheme, "plant": preset.name, "params": values, "sources": source,
                "unused_file_keys": unused, "measures": measures_document(measures), "units": dict(MEASURE_UNITS)}
    if args.plot:
        from nanopos_control.analysis.loop_figure import loop_figure

        figure = loop_figure(loop, plant, measures, title=f"{args.scheme} on {preset.name}")
        figure.savefig(args.plot, dpi=110)
        print(f"wrote {args.plot}", file=sys.stderr)
    for name in unused:
        print(f"note: {args.params}: {name} is not a parameter of the {args.scheme} law: not used here",
              file=sys.stderr)
    if args.json:
        print(json.dumps(document))
        return 0
    print(f"scheme {args.scheme} on {preset.name}:")
    for name, value in values.items():
        print(f"  {name:<28} {value:.6g}  ({source[name]})")
    print_measures(document["measures"])
    return 0
