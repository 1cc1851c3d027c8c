"""`nanopos launch FILE [name:=value …]`: run a ROS 2 YAML launch file (subset: docs/launch.md)."""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from nanopos_tools.cli.ros import CliError


def add_parser(subparsers: Any) -> None:
    parser = subparsers.add_parser("launch", help="run a ROS 2 YAML launch file (supported subset: docs/launch.md)")
    parser.add_argument("file", help="a launch file path, or PKG FILE to find it in share/PKG/launch")
    parser.add_argument("more", nargs="*", help="[FILE] and launch arguments name:=value")
    parser.add_argument("--print", dest="print_only", action="store_true",
                        help="print the processes it would start and exit")
    parser.set_defaults(func=run)


def _resolve(args: argparse.Namespace) -> tuple[Path, dict[str, str]]:
    words = list(args.more)
    path = Path(args.file)
    if not path.is_file() and words and ":=" not in words[0]:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            path = Path(get_package_share_directory(args.file)) / "launch" / words.pop(0)
        except PackageNotFoundError as error:
            raise CliError(f"package '{args.file}' not found") from error
    if not path.is_file():
        raise CliError(f"launch file {path} not found")
    arguments = {}
    for word in words:
        name, sep, value = word.partition(":=")
        if not sep:
            raise CliError(f"launch arguments are name:=value, got '{word}'")
        arguments[name] = value
    return path, arguments


def _pump(stream: Any, label: str) -> None:
    for line in iter(stream.readline, ""):
        sys.stdout.write(f"[{label}] {line}")
        sys.stdout.flush()


def run(args: argparse.Namespace) -> int:
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    from nanopos_tools.launch import LaunchError, load_launch

    path, arguments = _resolve(args)
    try:
        nodes = load_launch(path, arguments)
    except LaunchError as error:
        raise CliError(str(error)) from error
    workdir = tempfile.mkdtemp(prefix="nanopos-launch-")
    commands = []
    for node in nodes:
        try:
            executable = os.path.join(get_package_prefix(node.package), "lib", node.package, node.executable)
        except PackageNotFoundError as error:
            raise CliError(f"{node.label}: package '{node.package}' not found") from error
        if not os.access(executable, os.X_OK):
            raise CliError(f"{node.label}: no executable '{node.executable}' in package '{node.package}'")
        commands.append((node.label, node.command(executable, workdir), node.shutdown_on_exit))
    if args.print_only:
        for label, command, _ in commands:
            print(f"{label}: {' '.join(command)}")
        return 0
    processes = []
    watched = []
    for label, command, shutdown_on_exit in commands:
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                   stdin=subprocess.DEVNULL, start_new_session=True)
        threading.Thread(target=_pump, args=(process.stdout, label), daemon=True).start()
        processes.append((label, process))
        if shutdown_on_exit:
            watched.append(process)
        print(f"[launch] started {label} (pid {process.pid})", file=sys.stderr)
    stopping = False

    def stop(*_: Any) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    failed = 0
    while any(p.poll() is None for _, p in processes) and not stopping:
        if any(p.poll() is not None for p in watched):
            break  # a node with on_exit: shutdown ended: stop the rest
        time.sleep(0.1)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = [p for _, p in processes if p.poll() is None]
        if not alive:
            break
        for process in alive:
            try:
                os.killpg(process.pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and any(p.poll() is None for p in alive):
            time.sleep(0.05)
    for label, process in processes:
        code = process.returncode
        if code not in (0, -signal.SIGINT, 130) and not (stopping and code in (-signal.SIGTERM,)):
            failed += 1
        print(f"[launch] {label} exited with {code}", file=sys.stderr)
    return 1 if failed else 0
