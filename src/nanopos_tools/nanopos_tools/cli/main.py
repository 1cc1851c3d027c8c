"""The `nanopos` command: what ros2cli and rosbag2 would give on a full ROS 2 install, plus the
project's experiment, analysis, tuning and reproduction tools.

Conventions: `nanopos <noun> <verb>`; `--help` everywhere; `--json` puts one JSON document on
stdout (logs and progress on stderr); exit 0 on success, 1 on a user error with a one-line
reason, 2 on usage errors.
"""
from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from typing import NoReturn

from nanopos_tools.cli.ros import CliError

# Sub-command modules, each with add_parser(subparsers) or add_parsers(subparsers).
_MODULES = ["run", "graph", "param", "daemon"]
_OPTIONAL_MODULES = ["bag", "analyze", "experiment", "launch", "reproduce", "tune", "loop", "ident", "image",
                     "sweep", "export"]
DEBUG_VARIABLE = "NANOPOS_DEBUG"  # NANOPOS_DEBUG=1: an unexpected error shows its Python traceback
# A closed pipe (`nanopos ... | head`) ends the command quietly with 141 = 128 + SIGPIPE: the status a
# shell reports for git, which keeps SIGPIPE's default action and dies of it (ros2cli has no handler).
BROKEN_PIPE_EXIT = 141
EPILOG = f"""exit status: 0 success, 1 an error (one line on stderr with the reason), 2 a usage error,
130 interrupted (Ctrl-C), {BROKEN_PIPE_EXIT} the reader of the output went away (e.g. `| head`).
environment: {DEBUG_VARIABLE}=1 shows the Python traceback of an unexpected error (for a bug report)."""


class Parser(argparse.ArgumentParser):
    """argparse with a "did you mean" for a mistyped choice (a sub-command, a scheme, ...)."""

    def error(self, message: str) -> NoReturn:
        match = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
        if match:
            from nanopos_tools.names import did_you_mean

            message += did_you_mean(match.group(1), re.findall(r"'([^']*)'", match.group(2)))
        super().error(message)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="nanopos", description=__doc__.split("\n\n")[0], epilog=EPILOG,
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


def _one_line(text: str) -> str:
    return "; ".join(line.strip() for line in str(text).splitlines() if line.strip())


def _quiet_broken_pipe() -> int:
    """The reader closed the pipe: no traceback, and none from the interpreter's last flush either
    (stdout goes to /dev/null from here on, the recipe of the Python docs' signal page)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    return BROKEN_PIPE_EXIT


def main(argv: list[str] | None = None) -> int:
    """Run one `nanopos` command; no Python traceback reaches the user (see EPILOG)."""
    try:
        args = build_parser().parse_args(argv)
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # here, not at the interpreter's exit, so that a closed pipe is caught below
        return code
    except CliError as error:
        print(f"error: {_one_line(str(error))}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return _quiet_broken_pipe()
    except SystemExit:
        raise  # argparse's usage errors (2) and --help (0)
    except OSError as error:  # a path that cannot be read or written, as the system says it
        if os.environ.get(DEBUG_VARIABLE):
            raise
        where = f": {error.filename}" if error.filename else ""
        print(f"error: {error.strerror or _one_line(str(error))}{where}", file=sys.stderr)
        return 1
    except Exception as error:  # noqa: BLE001 - the backstop: one line, the traceback on request
        if os.environ.get(DEBUG_VARIABLE):
            raise
        print(f"error: {_one_line(str(error)) or type(error).__name__} ({type(error).__name__}; "
              f"{DEBUG_VARIABLE}=1 shows where)", file=sys.stderr)
        return 1


def _exit(code: int) -> NoReturn:
    """Exit with `code`; after a ROS command without the interpreter's finalisation (see
    nanopos_tools.cli.ros.ros_context_used), its output flushed first."""
    from nanopos_tools.cli import ros

    if not ros.ros_context_used:
        sys.exit(code)
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):  # a closed pipe: nothing more to say
        code = code or BROKEN_PIPE_EXIT
    os._exit(code)


if __name__ == "__main__":
    try:
        _code = main()
    except SystemExit as _stop:  # argparse's --help (0) and usage errors (2)
        _code = _stop.code if isinstance(_stop.code, int) else (0 if _stop.code is None else 1)
    _exit(_code)
