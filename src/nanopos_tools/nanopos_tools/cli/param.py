"""`nanopos param list|get|set|describe|dump|load NODE …` over the standard parameter services,
so they drive the same nodes as `ros2 param` on a full ROS 2 install.

`dump` writes a parameter file that reads back to the same typed values with rcl's parser
(`--ros-args --params-file`), with `nanopos param load` and with rclpy's own loader
(`rclpy.parameter.parameter_dict_from_yaml_file`, which `ros2 param load` uses):
- every string is double-quoted: YAML 1.1 reads an unquoted y, n, yes, on, true ... as a boolean
  (rcl does) and 1e5 or 12 as a number;
- a double is written with a dot in its mantissa (1.0e-09, never 1e-09, which YAML 1.1 reads as a
  string); one that Python writes in exponent form (|x| < 1e-4 or >= 1e16) as a folded block
  scalar (`>-` and the number on the next line): rclpy's loader turns every value it read back into
  text with str() and parses that again, and str(1e-09) is "1e-09", a string to YAML 1.1; the
  text of a block scalar keeps its dot, and rcl reads a block scalar like a plain one. A generic
  YAML reader sees that value as the text "1.0e-09".
Known limits of rclpy's loader (not of the file): a double array with such an element (e.g.
levels_m [0.0, 1.0e-06]) and a string that reads as a boolean or a number ("true", "12") come
back as strings or the wrong type from it whatever the quoting; rcl and `nanopos param load`
read them right.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import yaml
from rcl_interfaces.msg import ParameterType

if TYPE_CHECKING:  # rclpy's parameter modules cost ~0.3 s to import: only where a command talks to ROS
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

from nanopos_tools.cli import daemon
from nanopos_tools.cli.ros import CliError, cli_node, require_node

_TYPE_NAMES = {  # as ros2param names them (ros2param.api.get_parameter_type_string)
    ParameterType.PARAMETER_BOOL: "boolean", ParameterType.PARAMETER_INTEGER: "integer",
    ParameterType.PARAMETER_DOUBLE: "double", ParameterType.PARAMETER_STRING: "string",
    ParameterType.PARAMETER_BYTE_ARRAY: "byte array", ParameterType.PARAMETER_BOOL_ARRAY: "boolean array",
    ParameterType.PARAMETER_INTEGER_ARRAY: "integer array",
    ParameterType.PARAMETER_DOUBLE_ARRAY: "double array",
    ParameterType.PARAMETER_STRING_ARRAY: "string array", ParameterType.PARAMETER_NOT_SET: "not set",
}


def add_parser(subparsers: Any) -> None:
    parser = subparsers.add_parser("param", help="list, get, set, describe, dump or load node parameters")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--timeout", type=float, default=15.0,
                        help="seconds to wait for the node and its answers (default 15; discovery is slow under load)")
    common.add_argument("--json", action="store_true", help="machine-readable output on stdout")
    common.add_argument("--no-daemon", action="store_true",
                        help="do not ask the nanopos daemon: discover the node directly (slower, ~1-4 s)")
    p = verbs.add_parser("list", parents=[common], help="parameter names of a node")
    p.add_argument("node")
    p = verbs.add_parser("get", parents=[common], help="value of one parameter")
    p.add_argument("node")
    p.add_argument("name")
    p = verbs.add_parser("set", parents=[common], help="set parameters (all accepted or none, per node rules)",
                         description="Set parameters of a running node. Values are read as `ros2 param set` "
                                     "reads them, except that a double parameter also takes an integer (2000), "
                                     "an exponent without dot or sign (1e9) and a list mixing integers and "
                                     "doubles; nanopos converts them and says so. Write doubles as 1.0e+9 for "
                                     "commands that work with both. Differences: docs/cli.md.")
    p.add_argument("node")
    p.add_argument("name")
    p.add_argument("value", help="read as ros2 param set reads it (YAML 1.1: 1.5, 1.0e+9, true, text, "
                                 "[1.0, 2.0]); more lenient for double parameters: an integer (2000), "
                                 "1e9 or [1, 2.5] is converted to double(s) and a note says so on stderr "
                                 "(ros2 param set: 'Wrong parameter type'). See docs/cli.md")
    p.add_argument("more", nargs="*", metavar="NAME VALUE", help="further name/value pairs, set atomically")
    p = verbs.add_parser("describe", parents=[common], help="description, unit, range and read-only flag")
    p.add_argument("node")
    p.add_argument("names", nargs="*")
    p = verbs.add_parser("dump", parents=[common], help="all parameters as a ROS 2 YAML parameter file")
    p.add_argument("node")
    p.add_argument("-o", "--output", help="file to write (default stdout)")
    p = verbs.add_parser("load", parents=[common], help="set parameters from a ROS 2 YAML parameter file")
    p.add_argument("node")
    p.add_argument("file")
    parser.set_defaults(func=run)


class _Direct:
    """The parameter services called from this command's own participant (waits for discovery)."""

    def __init__(self, node: Any, executor: Any, target: str, timeout: float) -> None:
        from rclpy.parameter_client import AsyncParameterClient

        self.node, self.executor, self.timeout = node, executor, timeout
        self.target = require_node(node, executor, target, timeout)
        self.client = AsyncParameterClient(node, self.target)
        if not self.client.wait_for_services(timeout_sec=timeout):
            raise CliError(f"node {self.target} does not serve the parameter services")

    def _call(self, future: Any, what: str) -> Any:
        return _wait(self.node, self.executor, future, what, self.timeout)

    def list(self) -> list[str]:
        return _list(self.node, self.executor, self.client, self.timeout)

    def get(self, names: list[str]) -> list[Any]:
        values = _values(self.node, self.executor, self.client, names, self.timeout)
        return [values[n] for n in names]

    def types(self, names: list[str]) -> list[int]:
        return list(self._call(self.client.get_parameter_types(names), "get_parameter_types").types)

    def describe(self, names: list[str]) -> list[Any]:
        return list(self._call(self.client.describe_parameters(names), "describe_parameters").descriptors)

    def set(self, parameters: list[Parameter], atomically: bool) -> list[Any]:
        if atomically:
            return [self._call(self.client.set_parameters_atomically(parameters), "set_parameters_atomically").result]
        return list(self._call(self.client.set_parameters(parameters), "set_parameters").results)


class _ViaDaemon:
    """The same calls made by the nanopos daemon, which already knows the graph."""

    def __init__(self, client: daemon.DaemonClient, target: str, timeout: float) -> None:
        self.client, self.target, self.timeout = client, target, timeout
        self.names: list[str] | None = None

    def _call(self, call: str, **request: Any) -> Any:
        return self.client.call("param", self.timeout, node=self.target, call=call, **request)

    def list(self) -> list[str]:
        if self.names is None:  # asked once per command (first to check the node is there)
            self.names = list(self._call("list"))
        return self.names

    def get(self, names: list[str]) -> list[Any]:
        return list(self._call("get", names=names))

    def types(self, names: list[str]) -> list[int]:
        return list(self._call("types", names=names))

    def describe(self, names: list[str]) -> list[Any]:
        def ranges(items: list[dict[str, Any]]) -> list[SimpleNamespace]:
            return [SimpleNamespace(**r) for r in items]

        return [SimpleNamespace(**{**d, "floating_point_range": ranges(d["floating_point_range"]),
                                   "integer_range": ranges(d["integer_range"])})
                for d in self._call("describe", names=names)]

    def set(self, parameters: list[Parameter], atomically: bool) -> list[Any]:
        sent = [{"name": p.name, "type": int(p.type_.value), "value": p.value} for p in parameters]
        answers = self._call("set_atomically" if atomically else "set", parameters=sent)
        return [SimpleNamespace(**a) for a in answers]


@contextmanager
def _services(args: argparse.Namespace) -> Iterator[Any]:
    """The parameter services of args.node: through the daemon when it answers, else directly."""
    from nanopos_tools.cli.ros import normalize_node_name

    target = normalize_node_name(args.node)
    client = daemon.client_or_none(args)
    if client is not None:
        backend = _ViaDaemon(client, target, args.timeout)
        try:
            backend.list()  # the node is there and serves its parameters (or a CliError saying why)
        except daemon.DaemonUnavailable as reason:
            print(f"note: nanopos daemon did not answer ({reason}); discovering directly", file=sys.stderr)
        else:
            yield backend
            return
    with cli_node() as (node, executor):
        yield _Direct(node, executor, target, args.timeout)


def _wait(node: Any, executor: Any, future: Any, what: str, timeout_s: float) -> Any:
    executor.spin_until_future_complete(future, timeout_sec=timeout_s)
    if not future.done() or future.result() is None:
        raise CliError(f"no answer from the node's {what} service within {timeout_s} s")
    return future.result()


def _values(node: Any, executor: Any, client: AsyncParameterClient, names: list[str], timeout: float) -> dict:
    from rclpy.parameter import parameter_value_to_python

    result = _wait(node, executor, client.get_parameters(names), "get_parameters", timeout)
    return {name: parameter_value_to_python(value) for name, value in zip(names, result.values, strict=True)}


def _list(node: Any, executor: Any, client: AsyncParameterClient, timeout: float) -> list[str]:
    result = _wait(node, executor, client.list_parameters(), "list_parameters", timeout)
    return sorted(result.result.names)


def _parse_value(text: str) -> Any:
    """The value `ros2 param set` makes of `text`: rclpy.parameter.get_parameter_value, i.e.
    yaml.safe_load (YAML 1.1: `1e9` and `1.0e9` are strings, `1.0e+9` a double; yes/on are
    booleans) and the text itself when that is no parameter type (a mixed list, null). Text that
    is no valid YAML, or uses aliases (which could expand in memory), is the text here."""
    from rclpy.parameter import get_parameter_value, parameter_value_to_python

    from nanopos_plant.models import safe_files

    try:
        safe_files.load_yaml(text, "value")
    except safe_files.SafeFileError:
        return text
    return parameter_value_to_python(get_parameter_value(text))


def _as_float(v: Any) -> float | None:
    """A number, or text Python reads as one (1e9); None for anything else (booleans too)."""
    if isinstance(v, bool):
        return None
    if isinstance(v, (int, float)):
        return float(v)
    if isinstance(v, str):
        try:
            return float(v.strip())
        except ValueError:
            return None
    return None


def _lenient_double(text: str, value: Any, array: bool) -> float | list[float] | None:
    """The double (array) a user means where ros2 param set reads something else: an integer
    (2000), text YAML 1.1 does not read as a number (1e9, 9e4, 1.0e9), a list mixing those.
    None when `text` is no such number."""
    if not array:
        return _as_float(value if not isinstance(value, str) else text)
    items = value
    if isinstance(value, str):  # ros2 sends a mixed list ([1, 2.5]) as the text itself
        from nanopos_plant.models import safe_files

        try:
            items = safe_files.load_yaml(text, "value")
        except safe_files.SafeFileError:  # not YAML, or aliases: not expanded
            return None
    if not isinstance(items, list) or not items:
        return None
    floats = [_as_float(v) for v in items]
    return None if any(f is None for f in floats) else [f for f in floats if f is not None]


def _ros2_type(value: Any) -> int:
    """The ParameterType rclpy gives a Python value (string for what it cannot type)."""
    from rclpy.parameter import Parameter

    try:
        return int(Parameter(name="value", value=value).type_.value)
    except TypeError:
        return ParameterType.PARAMETER_STRING


def parse_for(name: str, text: str, declared: int) -> tuple[Parameter, str | None]:
    """The Parameter `nanopos param set NAME TEXT` sends to a parameter of type `declared`, and a
    note when that differs from what `ros2 param set` would send (None when both agree).
    The text is read as ros2 param set reads it; nanopos is more lenient only for double and
    double-array parameters (an integer, 1e9, [1, 2.5]), converting and saying so."""
    value = _parse_value(text)
    given = _ros2_type(value)
    note = None
    if declared in (ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_DOUBLE_ARRAY) and given != declared:
        meant = _lenient_double(text, value, declared == ParameterType.PARAMETER_DOUBLE_ARRAY)
        if meant is not None:
            kind = _TYPE_NAMES.get(given, "value")
            hint = ("; YAML 1.1 reads a double only with a dot and, with an exponent, its sign: 1.0e+9"
                    if given == ParameterType.PARAMETER_STRING and not isinstance(meant, list) else "")
            shown = ", ".join(repr(v) for v in meant) if isinstance(meant, list) else repr(meant)
            note = (f"{kind} {text} given for the {_TYPE_NAMES[declared]} parameter {name}: set as "
                    f"{'[' + shown + ']' if isinstance(meant, list) else shown} (ros2 param set would send "
                    f"the {kind}: 'Wrong parameter type'{hint})")
            value = meant
    return _coerce(name, value, declared), note


def _coerce(name: str, value: Any, current_type: int) -> Parameter:
    """A Parameter of the type the node declared; ints become floats for double parameters
    (an int in a float field is the known silent-corruption trap of these wheels)."""
    from rclpy.parameter import Parameter

    if current_type == ParameterType.PARAMETER_DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if current_type == ParameterType.PARAMETER_DOUBLE_ARRAY and isinstance(value, list):
        value = [float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in value]
    parameter = Parameter(name, value=value)
    if current_type not in (ParameterType.PARAMETER_NOT_SET, parameter.type_.value):
        declared, given = _TYPE_NAMES.get(current_type, str(current_type)), _TYPE_NAMES.get(
            parameter.type_.value, str(parameter.type_))
        raise CliError(f"parameter '{name}' is {_a(declared)}, not {_a(given)} ({value!r})")
    return parameter


def _a(noun: str) -> str:
    return ("an " if noun[:1] in "aeiou" else "a ") + noun


def run(args: argparse.Namespace) -> int:
    with _services(args) as services:
        target = services.target
        names = services.list()

        def known(name: str) -> str:
            if name not in names:
                raise CliError(f"parameter '{name}' is not declared on {target}")
            return name

        if args.verb == "list":
            _print(args, names, "\n".join(names))
        elif args.verb == "get":
            value = services.get([known(args.name)])[0]
            _print(args, {args.name: value}, f"{value}")
        elif args.verb == "describe":
            wanted = [known(n) for n in args.names] if args.names else names
            records = [_describe_record(d) for d in services.describe(wanted)]
            _print(args, records, "\n".join(_describe_text(r) for r in records))
        elif args.verb == "set":
            pairs = [args.name, args.value, *args.more]
            if len(pairs) % 2:
                raise CliError("set takes NAME VALUE pairs")
            wanted = [known(n) for n in pairs[0::2]]
            types = services.types(wanted)
            parsed = [parse_for(n, v, t) for n, v, t in zip(wanted, pairs[1::2], types, strict=True)]
            parameters = [p for p, _ in parsed]
            notes = [n for _, n in parsed if n]
            results = services.set(parameters, atomically=len(parameters) > 1)
            failed = [r for r in results if not r.successful]
            if failed:  # one line: the node's reason, then how nanopos read the value
                reason = "; ".join(r.reason for r in failed)
                _print(args, {"successful": False, "reason": reason, "conversions": notes}, None)
                raise CliError(f"setting parameter failed: {reason}" + "".join(f" [{n}]" for n in notes))
            for note in notes:
                print(f"note: {note}", file=sys.stderr)
            _print(args, {"successful": True, "conversions": notes}, "Set parameter successful")
        elif args.verb == "dump":
            values = dict(zip(names, services.get(names), strict=True))
            document = {target: {"ros__parameters": values}}
            text = dump_text(target, values)
            if args.output:
                with open(args.output, "w", encoding="utf-8") as handle:
                    handle.write(text)
                print(f"wrote {args.output}", file=sys.stderr)
            elif args.json:
                print(json.dumps(document))
            else:
                sys.stdout.write(text)
        elif args.verb == "load":
            _load(services, target, names, args)
    return 0


def _load(services: Any, target: str, names: list[str], args: argparse.Namespace) -> None:
    """Set the file's values for this node, skipping read-only ones (structural: they can only be
    given at start-up, with --params-file) and saying so."""
    from nanopos_plant.models import safe_files

    try:  # first our checks (regular file, bounded, no aliases, no file text in messages), then rclpy's parser
        safe_files.load_yaml_file(args.file, "parameter file")
    except safe_files.SafeFileError as error:
        raise CliError(str(error)) from None
    try:
        with open(args.file, encoding="utf-8") as handle:
            document = yaml.safe_load(handle)
        values = file_values(document, target)
    except (OSError, yaml.YAMLError, ValueError) as error:
        raise CliError(f"cannot load {args.file}: {' '.join(str(error).split())}") from error
    wanted = [name for name in values if name in names]
    for name in sorted(set(values) - set(names)):
        print(f"warning: {target} has no parameter '{name}'; skipped", file=sys.stderr)
    descriptors = services.describe(wanted)
    writable = [d for d in descriptors if not d.read_only]
    for d in descriptors:
        if d.read_only:
            print(f"warning: {d.name} is read-only (set it at start-up); skipped", file=sys.stderr)
    parameters = [typed_parameter(d.name, values[d.name], d.type) for d in writable]
    results = services.set(parameters, atomically=False)
    failed = [f"{p.name}: {r.reason}" for p, r in zip(parameters, results, strict=True) if not r.successful]
    if failed:
        raise CliError(f"rejected: {'; '.join(failed)}")
    _print(args, {"successful": True, "count": len(parameters)}, f"Set {len(parameters)} parameters")


# -- the parameter file: written so that rcl, rclpy and this loader read the same types ----------
def _double_text(value: float) -> str:
    """A double as YAML 1.1 reads it as a double: a dot in the mantissa, .inf / .nan."""
    if math.isnan(value):
        return ".nan"
    if math.isinf(value):
        return ".inf" if value > 0 else "-.inf"
    text = repr(float(value))
    if "e" in text:
        mantissa, exponent = text.split("e")
        if "." not in mantissa:
            mantissa += ".0"
        text = f"{mantissa}e{exponent}"
    return text


def _needs_block(value: float) -> bool:
    """rclpy's loader re-reads str(value): a Python float printed without a dot (1e-09, inf) would
    come back as a string."""
    text = str(float(value))
    return "." not in text or not math.isfinite(value)


def _scalar_text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return _double_text(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a YAML double-quoted scalar
    raise CliError(f"cannot write a {type(value).__name__} parameter value ({value!r})")


def value_text(value: Any, indent: str) -> str:
    """The YAML text after `name:` for one parameter value (with a leading space or a block)."""
    if isinstance(value, (list, tuple)):
        return " [" + ", ".join(_scalar_text(v) for v in value) + "]"
    if isinstance(value, float) and _needs_block(value):
        return f" >-\n{indent}  {_double_text(value)}"
    return " " + _scalar_text(value)


def dump_text(target: str, values: dict[str, Any]) -> str:
    """A ROS 2 parameter file of `values` for node `target`, names in order; dotted names nested."""
    tree: dict[str, Any] = {}
    for name in sorted(values):
        branch = tree
        *parents, leaf = name.split(".")
        for part in parents:
            branch = branch.setdefault(part, {})
        branch[leaf] = values[name]
    lines = [f"{target}:", "  ros__parameters:"]  # node names are [A-Za-z0-9_/]: plain YAML

    def emit(branch: dict[str, Any], indent: str) -> None:
        for key, value in branch.items():
            if isinstance(value, dict):
                lines.append(f"{indent}{key}:")
                emit(value, indent + "  ")
            else:
                lines.append(f"{indent}{key}:{value_text(value, indent)}")

    emit(tree, "    ")
    return "\n".join(lines) + "\n"


def dump_nodes_text(document: dict[str, Any]) -> str:
    """A ROS 2 parameter file of several nodes' sections, `{node: {"ros__parameters": {...}}}` in the
    document's order, each written by `dump_text` (the one writer: strings quoted, doubles with a dot).
    Node keys may be `/**/name` patterns, as rcl matches them."""
    parts = []
    for target, section in document.items():
        if not isinstance(section, dict) or set(section) != {"ros__parameters"} or not isinstance(
                section["ros__parameters"], dict):
            raise CliError(f"section {target}: expected exactly a ros__parameters mapping")
        parts.append(dump_text(str(target), section["ros__parameters"]))
    return "".join(parts)


def _wildcard_match(pattern: str, name: str) -> bool:
    """rcl's node-name wildcards: `*` one token, `**` any number of tokens (`/**/stage`, `/*/stage`)."""
    def match(p: list[str], n: list[str]) -> bool:
        if not p:
            return not n
        if p[0] == "**":
            return any(match(p[1:], n[i:]) for i in range(len(n) + 1))
        return bool(n) and (p[0] == "*" or p[0] == n[0]) and match(p[1:], n[1:])
    return match(pattern.strip("/").split("/"), name.strip("/").split("/"))


wildcard_match = _wildcard_match  # for the experiment file's parameters_file (unused sections)


def file_values(document: Any, target: str) -> dict[str, Any]:
    """The values a parameter file gives node `target`: its `/**` section, the other wildcard
    sections that match it (`/**/stage`, as launch, experiment and tune files are keyed), then the
    sections that name the node (absolute name, bare name, or namespace then name), nested names
    joined with '.'. Raises ValueError when the file has no section for it."""
    if not isinstance(document, dict):
        raise ValueError("not a ROS 2 parameter file (a mapping of node names to ros__parameters)")
    namespace, _, base = target.rpartition("/")
    sections = [document.get("/**")]
    sections += [section for key, section in document.items()
                 if isinstance(key, str) and "*" in key and key != "/**" and _wildcard_match(key, target)]
    sections.append(document.get(target))
    if not namespace:
        sections.append(document.get(base))
    elif isinstance(document.get(namespace), dict):
        sections.append(document[namespace].get(base))
    values: dict[str, Any] = {}
    found = False
    for section in sections:
        if section is None:
            continue
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
            raise ValueError(f"a section for {target} has no ros__parameters mapping")
        found = True
        values.update(_flatten(section["ros__parameters"], ""))
    if not found:
        raise ValueError(f"the file has no section for {target} (nor /**)")
    return values


def _flatten(mapping: dict[str, Any], prefix: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _as_double(name: str, value: Any) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{name}: {value} is a boolean, the parameter a double")
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):  # a block scalar (how dump writes 1.0e-09 for rclpy's loader)
        try:
            return float(value.strip())
        except ValueError:
            pass
    raise ValueError(f"{name}: {value!r} is not a number, the parameter a double")


def typed_parameter(name: str, value: Any, declared: int) -> Parameter:
    """A Parameter of the declared type from a value read from a parameter file (ValueError when the
    value does not fit: a boolean for a string, text for a number ...)."""
    try:
        if declared == ParameterType.PARAMETER_DOUBLE:
            value = _as_double(name, value)
        elif declared == ParameterType.PARAMETER_DOUBLE_ARRAY and isinstance(value, list):
            value = [_as_double(f"{name}[{i}]", v) for i, v in enumerate(value)]
        elif declared == ParameterType.PARAMETER_STRING and isinstance(value, bool):
            raise ValueError(f"{name}: the boolean {str(value).lower()} for a string parameter (quote it: "
                             f"{name}: \"{'y' if value else 'n'}\")")
        return _coerce(name, value, declared)
    except CliError as error:
        raise CliError(f"cannot load: {error}") from None
    except ValueError as error:
        raise CliError(f"cannot load: {error}") from None


def _describe_record(descriptor: Any) -> dict[str, Any]:
    record: dict[str, Any] = {
        "name": descriptor.name, "type": _TYPE_NAMES.get(descriptor.type, str(descriptor.type)),
        "description": descriptor.description, "read_only": bool(descriptor.read_only),
    }
    ranges = list(descriptor.floating_point_range) + list(descriptor.integer_range)
    if ranges:
        r = ranges[0]
        record["range"] = [r.from_value, r.to_value]
        if r.step:  # 0 means any value in the range (rcl_interfaces/FloatingPointRange)
            record["step"] = r.step
    if descriptor.additional_constraints:
        record["constraints"] = descriptor.additional_constraints
    return record


def _describe_text(record: dict[str, Any]) -> str:
    """One descriptor in `ros2 param describe`'s layout (ros2param/verb/describe.py)."""
    lines = [f"Parameter name: {record['name']}", f"  Type: {record['type']}"]
    if record["description"]:
        lines.append(f"  Description: {record['description']}")
    lines.append("  Constraints:")
    if record["read_only"]:
        lines.append("    Read only: true")
    if "range" in record:
        lines += [f"    Min value: {record['range'][0]}", f"    Max value: {record['range'][1]}"]
        if "step" in record:
            lines.append(f"    Step: {record['step']}")
    if "constraints" in record:
        lines.append(f"    Additional constraints: {record['constraints']}")
    return "\n".join(lines)


def _print(args: argparse.Namespace, data: Any, text: str | None) -> None:
    if args.json:
        print(json.dumps(data))
    elif text is not None:
        print(text)
