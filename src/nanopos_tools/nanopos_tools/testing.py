"""Helpers for tests that start real nodes in real processes over DDS.

Every test gets its own ROS_DOMAIN_ID (so runs and tests stay apart), ROS_PYTHON_CHECK_FIELDS=1
(an int in a float field is an error, not silent garbage), and every process it starts is
stopped — SIGINT, then SIGTERM, then SIGKILL of the whole process group — whatever the outcome.
"""
from __future__ import annotations

import itertools
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[3]
# Domains 60–229, in a random order per test run: consecutive ids would make two runs on one
# machine (a developer's and CI's, or two helpers') meet in the same domain.
_order = list(range(60, 230))
random.Random(os.getpid() ^ time.time_ns()).shuffle(_order)
_domains = itertools.cycle(_order)


def next_domain_id() -> int:
    """A domain id unused by earlier tests of this run (Fast DDS accepts 0–232)."""
    return next(_domains)


def ros_environment(domain_id: int, **extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update({
        "ROS_DOMAIN_ID": str(domain_id),
        "ROS_PYTHON_CHECK_FIELDS": "1",
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "PYTHONUNBUFFERED": "1",
        "MPLBACKEND": "Agg",
        "RCUTILS_COLORIZED_OUTPUT": "0",
        # a nanopos daemon a test's command starts and no one stops ends on its own a minute after its
        # last request (RosTestSession.close stops its own at once)
        "NANOPOS_DAEMON_IDLE_S": "60",
    })
    env.update(extra)
    return env


class RosProcess:
    """A child process in its own process group with its output captured to a file."""

    def __init__(self, command: Sequence[str], env: dict[str, str], name: str = "") -> None:
        self.command = list(command)
        self.name = name or Path(command[0]).name
        self._log = tempfile.NamedTemporaryFile(prefix=f"nanopos-{self.name}-", suffix=".log", delete=False)
        self.process = subprocess.Popen(
            self.command, env=env, stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
            start_new_session=True)

    def output(self) -> str:
        if not self._log.closed:  # after stop() the file is closed but still there
            self._log.flush()
        return Path(self._log.name).read_text(errors="replace")

    def alive(self) -> bool:
        return self.process.poll() is None

    def wait_for_output(self, text: str, timeout_s: float = 15.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if not self.alive():
                return text in self.output()
            time.sleep(0.05)
        return False

    def signal(self, signum: int) -> None:
        if self.alive():
            os.killpg(self.process.pid, signum)

    def stop(self, timeout_s: float = 5.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            try:
                self.signal(signum)
            except ProcessLookupError:
                break
            try:
                self.process.wait(timeout=timeout_s)
                break
            except subprocess.TimeoutExpired:
                continue
        try:  # children it left behind in its group
            os.killpg(self.process.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        self._log.close()
        return self.process.returncode


class RosTestSession:
    """What a node test uses: a private domain, started processes, the nanopos CLI."""

    def __init__(self) -> None:
        self.domain_id = next_domain_id()
        self.env = ros_environment(self.domain_id)
        self.processes: list[RosProcess] = []

    def start(self, command: Sequence[str], name: str = "") -> RosProcess:
        process = RosProcess(command, self.env, name)
        self.processes.append(process)
        return process

    def start_node(self, package: str, executable: str, *ros_args: str) -> RosProcess:
        """`nanopos run PKG EXE --ros-args …` in its own process."""
        command = [sys.executable, "-m", "nanopos_tools.cli.main", "run", package, executable]
        if ros_args:
            command += ["--ros-args", *ros_args]
        return self.start(command, name=executable)

    def nanopos(self, *args: str, timeout_s: float = 60.0, check: bool = False) -> subprocess.CompletedProcess:
        result = subprocess.run(
            [sys.executable, "-m", "nanopos_tools.cli.main", *args], env=self.env, capture_output=True,
            text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)
        if check and result.returncode != 0:
            raise AssertionError(f"nanopos {' '.join(args)} failed ({result.returncode}):\n"
                                 f"{result.stdout}\n{result.stderr}")
        return result

    def wait_until(self, predicate: Callable[[], Any], timeout_s: float = 15.0, period_s: float = 0.2) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            time.sleep(period_s)
        return predicate()

    def close(self) -> None:
        for process in reversed(self.processes):
            process.stop()
        self.processes.clear()
        from nanopos_tools.cli.daemon import stop_daemon

        stop_daemon(self.env)  # the nanopos daemon a command of this test started in its domain
