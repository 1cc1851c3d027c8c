"""The `nanopos` command: what ros2cli and rosbag2 would give on a full ROS 2 install, plus the
project's experiment, analysis, tuning and reproduction tools.

Conventions: `nanopos <noun> <verb>`; `--help` everywhere; `--json` puts one JSON document on
stdout (logs and progress on stderr); exit 0 on success, 1 on a user error with a one-line
reason, 2 on usage errors.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from nanopos_tools.cli.ros import CliError

# Sub-command modules, each with add_parser(subparsers) or add_parsers(subparsers).
_MODULES = ["run", "graph", "param"]
_OPTIONAL_MODULES = ["bag", "analyze", "experiment", "launch", "reproduce", "tune", "ident", "image",
                     "sweep"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nanopos", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter)
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in _MODULES + _OPTIONAL_MODULES:
        try:
            module = importlib.import_module(f"nanopos_tools.cli.{name}")
        except ModuleNotFoundError as error:
            if name in _OPTIONAL_MODULES and error.name == f"nanopos_tools.cli.{name}":
                continue
            raise
        adder = getattr(module, "add_parsers", None) or module.add_parser
        adder(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CliError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
