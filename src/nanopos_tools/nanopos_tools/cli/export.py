"""`nanopos export SCHEME --params FILE -o DIR`: the tuned law as a self-contained C99 module
(`<name>.h`, `<name>.c`, an example `main.c`); see docs/export.md."""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

import yaml

from nanopos_tools.cli.ros import CliError

# Node-level parameters a controller's parameter file may hold (`nanopos param dump`) that are not
# fields of the law's params: sample_rate_hz and plant_preset are used (when --fs/--plant are not
# given), the others are reported as not used.
_FS, _PLANT = "sample_rate_hz", "plant_preset"
_NODE_LEVEL = ("axis", "frame_size", "check_stability", "stage_node", "use_sim_time", "follow_trajectory", _FS,
               _PLANT)


def add_parser(subparsers: Any) -> None:
    from nanopos_control.export.names import EXPORT_SCHEMES

    parser = subparsers.add_parser(
        "export", help="export a tuned control law as a C99 module (no dynamic memory, no libc but math.h)",
        description="Write <name>.h, <name>.c and an example main.c for SCHEME with the parameters of FILE "
                    "(a ROS 2 parameter file, e.g. from `nanopos tune SCHEME --write-params FILE`). Live "
                    "parameters stay live (set_params; RC: set_period) with the node's checks; what sets a "
                    "law's structure (MRC's cut-offs, PI's filter order, RC's filters and inner gains, the "
                    "MRAC's cut-offs) is baked in: export again. The hysteresis compensation is exported with "
                    "fixed estimates (its online RLS is not). See docs/export.md.")
    parser.add_argument("scheme", choices=EXPORT_SCHEMES, metavar="SCHEME", help=f"one of {', '.join(EXPORT_SCHEMES)}")
    parser.add_argument("--params", required=True, metavar="FILE",
                        help="ROS 2 parameter file with a section for the scheme's controller node "
                             "(<scheme>_controller; hysteresis: hysteresis_compensator) or /**")
    parser.add_argument("--plant", default=None,
                        help="stage preset or stage YAML file: the fields computed from the stage and the default "
                             "rate (default: the file's plant_preset, else the scheme's chapter stage)")
    parser.add_argument("--fs", type=float, default=None, metavar="HZ",
                        help="loop sample rate (default: the file's sample_rate_hz, else the stage's)")
    parser.add_argument("--precision", choices=("double", "float"), default="double")
    parser.add_argument("--name", default=None, help="C identifier prefix (default nanopos_<scheme>)")
    parser.add_argument("-o", "--output", required=True, metavar="DIR", help="directory to write into")
    parser.set_defaults(func=run)


def _section_values(document: Any, node: str, path: str) -> dict[str, Any]:
    """The parameters FILE gives `node`: its /** section, then the one section naming the node."""
    from nanopos_tools.cli.param import file_values

    if not isinstance(document, dict):
        raise CliError(f"{path}: not a ROS 2 parameter file (a mapping of node names to ros__parameters)")
    keys = [k for k in document if isinstance(k, str) and k != "/**" and k.rsplit("/", 1)[-1] == node]
    if len(keys) > 1:
        raise CliError(f"{path}: several sections for {node} ({', '.join(keys)}); keep one")
    if not keys and "/**" not in document:
        raise CliError(f"{path}: no section for {node} (nor /**); sections: {', '.join(map(str, document))}")
    try:
        return file_values(document, keys[0] if keys else "/**")
    except ValueError as error:
        raise CliError(f"{path}: {error}") from error


def _number(value: Any) -> Any:
    if isinstance(value, str):  # a double written as a block scalar (nanopos param dump)
        try:
            return float(value.strip())
        except ValueError:
            return value
    return value


def run(args: argparse.Namespace) -> int:
    from nanopos_control.export import build_law, describe_state, export_c
    from nanopos_control.export.schemes import export_scheme
    from nanopos_plant.models.stage_file import StageFileError, resolve_plant

    scheme = export_scheme(args.scheme)
    path = Path(args.params)
    try:
        document = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as error:
        raise CliError(f"{path}: not YAML ({str(error).splitlines()[0]})") from error
    values = {k: _number(v) for k, v in _section_values(document, scheme.node_name, str(path)).items()}
    node_level = {k: values.pop(k) for k in list(values) if k in _NODE_LEVEL}
    unused = sorted(k for k in node_level if k not in (_FS, _PLANT))
    plant_name = args.plant if args.plant is not None else node_level.get(_PLANT, scheme.default_preset)
    if args.plant is not None and _PLANT in node_level:
        unused.append(f"{_PLANT} ({node_level[_PLANT]}; --plant {args.plant} given)")
    fs = args.fs
    if fs is None and _FS in node_level:
        fs = float(node_level[_FS])
    elif fs is not None and _FS in node_level:
        unused.append(f"{_FS} ({node_level[_FS]}; --fs {args.fs:g} given)")
    if fs is not None and not fs > 0:
        raise CliError(f"--fs must be > 0 Hz, got {fs:g}")
    if unused:
        print(f"note: not used by the export (node-level parameters): {', '.join(unused)}", file=sys.stderr)
    try:
        plant = resolve_plant(str(plant_name))
    except StageFileError as error:
        raise CliError(str(error)) from error
    command = "nanopos export " + shlex.join(sys.argv[2:] if sys.argv[1:2] == ["export"] else
                                             [args.scheme, "--params", str(path)])
    try:
        law, info = build_law(args.scheme, values, plant, fs, command=command)
        files = export_c(law, info, args.precision, args.name)
    except ValueError as error:
        raise CliError(f"{args.scheme}: {error}") from error
    for note in info.notes:  # values of the file the export does not use, and why
        print(f"note: {note}", file=sys.stderr)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in files.items():
        target = out / name
        target.write_text(text, encoding="ascii")
        written.append(target)
    print(f"exported {args.scheme} ({info.title}, {info.thesis_section}) on {info.preset} at "
          f"{info.sample_rate_hz:g} Hz, {args.precision}, {describe_state(law)}:")
    for target in written:
        print(f"  {target}")
    module = next(t.name for t in written if t.suffix == ".c" and t.name != "main.c")
    libm = " -lm" if "#include <math.h>" in files[module] else ""
    print(f"build the example: cc -std=c99 -O2 -o {out / module[:-2]} {out / 'main.c'} {out / module}{libm}")
    return 0
