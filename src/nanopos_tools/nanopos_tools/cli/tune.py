"""`nanopos tune SCHEME --plant PRESET|FILE`: minimise the flatness cost (3.14) under (3.15) and
print the optimum with its measures; `--write-params FILE` writes a ROS 2 parameter file."""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from nanopos_control import schemes  # the registry: standard library only
from nanopos_tools.cli.ros import CliError

PLANT_HELP = ("stage preset name, stage YAML file, python-control plant file (YAML: transfer_function {num, den} "
              "or state_space {A, B, C, D}, input_unit, output_unit, sample_rate_hz; docs/cli.md) or "
              "module:attribute naming a python-control system (V -> m) or an analysis.lti_plant")


def load_plant(text: str, thesis_plant: bool = False) -> tuple[Any, str]:
    """(the plant of --plant: a StagePreset or, for a python-control plant, its LoopPlant; its name).
    A bad one is a CliError naming the reason; --thesis-plant on a python-control plant is said unused."""
    from nanopos_control.analysis.closed_loop import LoopPlant
    from nanopos_control.analysis.plants import plant_source

    try:
        plant = plant_source(text)
    except ValueError as error:
        raise CliError(f"--plant {text}: {error}" if text not in str(error) else str(error)) from error
    if isinstance(plant, LoopPlant) and thesis_plant:
        print("note: --thesis-plant is not used: a python-control plant has no amplifier or sensor poles to drop",
              file=sys.stderr)
    return plant, plant.name


# The controller node each built-in scheme runs as (an alias of the registry's `node.name`).
CONTROLLER_NODES = {name: schemes.node_name(name) for name in schemes.built_in_names()}


def add_parser(subparsers: Any) -> None:
    from nanopos_control.tuning import scheme_names

    parser = subparsers.add_parser(
        "tune", help="tune a chapter-3 scheme on a stage (flatness cost (3.14) under (3.15))",
        description="Tune SCHEME on a stage: grid search then Nelder–Mead over the scheme's tunable "
                    "parameters; prints the optimum (SI units) and the loop measures.")
    parser.add_argument("scheme", choices=scheme_names(), metavar="SCHEME",
                        help=f"one of {', '.join(scheme_names())}")
    parser.add_argument("--plant", default="table_3_1", help=PLANT_HELP + " (default table_3_1)")
    parser.add_argument("--method", default="grid+nelder-mead", choices=["grid+nelder-mead", "nelder-mead", "grid"])
    parser.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                        help="pin a parameter (SI units), e.g. --fix filter_cutoff_hz=2150")
    parser.add_argument("--thesis-plant", action="store_true",
                        help="G_w with W_r, W_a only, as the thesis' chapter-3 analysis (no amplifier/sensor poles)")
    parser.add_argument("--max-evaluations", type=int, default=400)
    parser.add_argument("--write-params", metavar="FILE", help="write the optimum as a ROS 2 parameter file (with the "
                        "plant: the controller's plant_preset and the stage's preset)")
    parser.add_argument("--plot", metavar="PNG", help="draw the tuned loop: Bode of L, T, E, D, N with bandwidth, "
                        "margins and norms, Nyquist of L, closed-loop poles")
    parser.add_argument("--json", action="store_true", help="one JSON document on stdout")
    parser.set_defaults(func=run)


def fixed_values(entries: list[str], scheme: str) -> dict[str, float]:
    """The --fix NAME=VALUE pins; NAME must be a field of the scheme's params dataclass."""
    import dataclasses

    from nanopos_control.tuning import get_scheme
    from nanopos_tools.names import unknown_message

    fields = [f.name for f in dataclasses.fields(get_scheme(scheme).params_class)]
    fixed = {}
    for entry in entries:
        name, sep, value = entry.partition("=")
        try:
            fixed[name] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise CliError(f"--fix takes NAME=NUMBER, got '{entry}'")
        if name not in fields:
            raise CliError("--fix: " + unknown_message(f"{scheme} has no parameter", name, fields))
    return fixed


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


MEASURE_UNITS = {"bandwidth_hz": "Hz", "h2_noise": "sqrt(Hz)", "hinf_disturbance": "m/V", "gain_margin_db": "dB",
                 "phase_margin_deg": "deg", "closed_loop_poles": "rad/s [re, im]",
                 "params": "SI (see the params dataclass of the scheme's law)"}


def measures_document(measures: Any) -> dict[str, Any]:
    """LoopMeasures as JSON: non-finite numbers null, the poles as [re, im] pairs."""
    document = {k: _finite(v) for k, v in measures.as_json().items()}
    document["closed_loop_poles"] = [[float(p.real), float(p.imag)] for p in measures.closed_loop_poles]
    return document


def result_document(result: Any) -> dict[str, Any]:
    """The documented `nanopos tune --json` schema (docs/json.md)."""
    document = result.as_json()
    document["measures"] = measures_document(result.measures)
    document["cost"] = _finite(document["cost"])
    document["units"] = dict(MEASURE_UNITS)
    return document


def print_measures(m: dict[str, Any]) -> None:
    """The measures block of `tune` and `loop` (a measures_document)."""
    print("measures:")
    print(f"  bandwidth of E            {m['bandwidth_hz']:.1f} Hz" if m["bandwidth_hz"] is not None
          else "  bandwidth of E            n/a (unstable)")
    print(f"  ||N||_2                   {'inf' if m['h2_noise'] is None else format(m['h2_noise'], '.4g')} sqrt(Hz)")
    print(f"  ||D||_inf                 "
          f"{'inf' if m['hinf_disturbance'] is None else format(m['hinf_disturbance'], '.4g')} m/V")
    gm, pm = m["gain_margin_db"], m["phase_margin_deg"]
    print(f"  gain / phase margin       {'inf' if gm is None else f'{gm:.2f}'} dB / "
          f"{'inf' if pm is None else f'{pm:.1f}'} deg")
    print(f"  stable                    {m['stable']} (max pole real part {m['max_pole_real']:.4g} rad/s)")


def plant_reference(plant: str) -> str:
    """The --plant as a parameter value: a preset name as it is, a stage file as an absolute path
    (so that a launch or experiment started elsewhere finds it)."""
    return str(Path(plant).resolve()) if plant.endswith((".yaml", ".yml")) else plant


def write_params_file(args: argparse.Namespace, params: dict[str, Any], cost: float) -> Path:
    """The optimum as a ROS 2 parameter file that also names the plant it was tuned on: the
    controller's `plant_preset` (its closed-loop check) and the stage's `preset`, so that
    `--params-file`, `nanopos launch` and experiments run the loop on that plant."""
    from nanopos_tools.cli.param import dump_nodes_text  # ROS message types: only when a file is written

    node = schemes.node_name(args.scheme)
    plant = plant_reference(args.plant)
    path = Path(args.write_params)
    note = (" (tuned on the thesis' G_w without amplifier and sensor poles: --thesis-plant)"
            if args.thesis_plant else "")
    path.write_text(  # the one parameter-file writer: a tiny double stays a double for rclpy's loader
        f"# nanopos tune {args.scheme} --plant {args.plant}: J = {cost:.6g}{note}\n"
        + dump_nodes_text({f"/**/{node}": {"ros__parameters": {**params, "plant_preset": plant}},
                           "/**/stage": {"ros__parameters": {"preset": plant}}}), encoding="utf-8")
    return path


def run(args: argparse.Namespace) -> int:
    from nanopos_control.analysis.closed_loop import LoopPlant
    from nanopos_control.tuning import tune

    fixed = fixed_values(args.fix, args.scheme)  # before the plant is built: a typo fails at once
    plant, _ = load_plant(args.plant, args.thesis_plant)
    if args.write_params and isinstance(plant, LoopPlant):
        raise CliError(f"--write-params: {args.plant} is a python-control plant, which the stage node cannot run; "
                       "write it as a stage file (modes, signal chain) to tune and run on it")
    print(f"tuning {args.scheme} on {plant.name} ({args.method}) ...", file=sys.stderr, flush=True)
    try:
        result = tune(args.scheme, plant, method=args.method, fixed=fixed or None,
                      max_evaluations=args.max_evaluations, include_instrumentation=not args.thesis_plant)
    except ValueError as error:
        raise CliError(str(error)) from error
    document = result_document(result)
    if args.write_params:
        path = write_params_file(args, document["params"], result.cost)
        print(f"wrote {path}", file=sys.stderr)
    if args.plot:
        from nanopos_control.analysis.loop_figure import loop_figure

        figure = loop_figure(result.law, result.plant_model, result.measures,
                             title=f"{args.scheme} on {plant.name}, tuned: J = {result.cost:.4g}")
        figure.savefig(args.plot, dpi=110)
        print(f"wrote {args.plot}", file=sys.stderr)
    if args.json:
        print(json.dumps(document))
        return 0
    m = document["measures"]
    print(f"scheme {args.scheme} on {plant.name}: J = {result.cost:.6g} ({result.evaluations} evaluations, "
          f"{result.seconds:.1f} s)")
    print("optimal parameters (SI):")
    for name, value in document["params"].items():
        marker = "  (tuned)" if name in result.values else ""
        print(f"  {name:<28} {value:.6g}{marker}")
    print_measures(m)
    return 0
