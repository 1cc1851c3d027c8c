"""The nanopos daemon (issue 21 item 4): `node list` through it is whole right after nodes start,
follows nodes that come and go, and is whole from a daemon that has only just started; `daemon
start|stop|status`; a socket left by a daemon that died is replaced; a command whose daemon cannot
start says so in one line and answers the direct way."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

NODES = {"/stage", "/trajectory"}


def _names(ros_session, *flags: str) -> list[str]:
    result = ros_session.nanopos("node", "list", "--json", *flags, check=True)
    assert "note:" not in result.stderr, result.stderr  # the daemon answered, no fall-back
    return json.loads(result.stdout)


def _status(ros_session) -> dict:
    return json.loads(ros_session.nanopos("daemon", "status", "--json", check=True).stdout)


# A node that starts while the daemon runs is known to the daemon only once their participants have
# met and exchanged endpoints: ~0.5 s after the node says it is ready, measured here at load 2-4 (the
# daemon announces itself every 0.25 s). The direct path would need its 3.5 s discovery wait for it,
# so that is the bound a node that starts later must be listed within.
DIRECT_DISCOVERY_S = 3.5


def test_node_list_through_the_daemon_is_whole_right_after_nodes_start_and_follows_them(ros_session) -> None:
    # nodes running, then the daemon's first answer: it waits its discovery as the direct path does
    stage = ros_session.start_node("nanopos_plant", "stage")
    trajectory = ros_session.start_node("nanopos_plant", "trajectory")
    assert stage.wait_for_output("stage ready", 60), stage.output()
    assert trajectory.wait_for_output("trajectory ready", 60), trajectory.output()
    assert _status(ros_session)["running"] is False
    assert NODES <= set(_names(ros_session)), "a fresh daemon listed before its discovery was done"
    assert _status(ros_session)["running"] is True  # started by that first command
    for _ in range(5):  # and every answer after it is whole
        assert NODES <= set(_names(ros_session)), "a node that runs was left out"
    # hidden: the daemon's own node, only with -a (as ros2 node list shows ros2cli's daemon)
    assert any(n.startswith("/_nanopos_daemon_") for n in _names(ros_session, "-a"))
    assert not any(n.startswith("/_") for n in _names(ros_session))

    # a node that stops leaves the list; the one still running never does
    stopped_with = trajectory.stop()

    def trajectory_gone() -> bool:
        names = set(_names(ros_session))
        assert "/stage" in names, names
        return "/trajectory" not in names

    # a clean end is seen at once; a process that had to be killed stays until its DDS lease (20 s) ends
    assert ros_session.wait_until(trajectory_gone, 40, 0.3), (
        f"the stopped node stayed in the list (exit {stopped_with}): {trajectory.output()[-600:]}")

    # a node that starts while the daemon runs: listed within the direct path's discovery time of
    # saying it is ready, then in every answer; the node that kept running in every answer meanwhile
    again = ros_session.start_node("nanopos_plant", "trajectory")
    assert again.wait_for_output("trajectory ready", 60), again.output()
    ready = time.monotonic()

    def trajectory_back() -> bool:
        names = set(_names(ros_session))
        assert "/stage" in names, names
        return "/trajectory" in names

    assert ros_session.wait_until(trajectory_back, 30, 0.1), "the restarted node never showed up"
    seen_after = time.monotonic() - ready
    assert seen_after < DIRECT_DISCOVERY_S + 1.0, f"listed {seen_after:.2f} s after it was ready"  # + one answer
    for _ in range(5):
        assert NODES <= set(_names(ros_session)), "a node that runs was left out"


def test_daemon_start_status_stop_and_a_stale_socket_is_replaced(ros_session) -> None:
    assert _status(ros_session)["running"] is False
    assert ros_session.nanopos("daemon", "start", check=True).stdout.strip() == "The daemon has been started"
    assert ros_session.nanopos("daemon", "start", check=True).stdout.strip() == "The daemon is already running"
    first = _status(ros_session)
    assert first["running"] and first["domain_id"] == str(ros_session.domain_id)
    socket_file = Path(first["socket"])
    assert socket_file.exists() and (socket_file.parent.stat().st_mode & 0o077) == 0  # private to the user

    os.kill(first["pid"], signal.SIGKILL)  # dies without removing its socket
    assert ros_session.wait_until(lambda: not _status(ros_session)["running"], 20, 0.2)
    assert socket_file.exists(), "the test needs the stale socket"
    ros_session.start_node("nanopos_plant", "stage")
    assert ros_session.wait_until(lambda: "/stage" in _names(ros_session), 60, 0.5)
    second = _status(ros_session)
    assert second["running"] and second["pid"] != first["pid"] and second["socket"] == first["socket"]

    assert ros_session.nanopos("daemon", "stop", check=True).stdout.strip() == "The daemon has been stopped"
    assert not socket_file.exists()
    assert ros_session.nanopos("daemon", "stop", check=True).stdout.strip() == "The daemon is not running"


def test_a_daemon_that_cannot_start_is_said_in_one_line_and_the_command_answers_directly(ros_session,
                                                                                         tmp_path) -> None:
    process = ros_session.start([sys.executable, str(Path(__file__).parent / "support" / "example_node.py")],
                                name="example")
    assert process.wait_for_output("example node ready", 30), process.output()
    blocked = tmp_path / "not-a-directory"
    blocked.write_text("")  # the daemon's directory cannot be made here
    env = dict(ros_session.env, NANOPOS_DAEMON_DIR=str(blocked / "sockets"))

    def nanopos(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "nanopos_tools.cli.main", *args], env=env,
                              capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)

    start = time.monotonic()
    listed = nanopos("node", "list", "--json")
    assert listed.returncode == 0, listed.stderr
    assert time.monotonic() - start >= 3.5  # the direct path's discovery wait, not a daemon's answer
    assert "/example_controller" in json.loads(listed.stdout)
    notes = [line for line in listed.stderr.splitlines() if line.strip()]
    assert len(notes) == 1 and notes[0].startswith("note: nanopos daemon unavailable (cannot make its directory")
    assert "discovering directly" in notes[0]
    got = nanopos("param", "get", "/example_controller", "integral_gain")
    assert got.returncode == 0 and got.stdout.strip(), got.stderr
    assert "note: nanopos daemon unavailable" in got.stderr
    # --no-daemon chooses the direct path without a note
    quiet = nanopos("param", "get", "/example_controller", "integral_gain", "--no-daemon")
    assert quiet.returncode == 0 and quiet.stdout == got.stdout and quiet.stderr == "", quiet.stderr
    assert not (blocked / "sockets").exists()


def test_two_commands_at_once_start_one_daemon_and_an_idle_daemon_exits(ros_session) -> None:
    ros_session.env["NANOPOS_DAEMON_IDLE_S"] = "3"
    command = [sys.executable, "-m", "nanopos_tools.cli.main", "node", "list", "--json", "--discovery", "0.5"]
    both = [subprocess.Popen(command, env=ros_session.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, stdin=subprocess.DEVNULL) for _ in range(2)]
    outputs = [process.communicate(timeout=120) for process in both]
    for process, (out, err) in zip(both, outputs, strict=True):
        assert process.returncode == 0 and "note:" not in err, err
        assert json.loads(out) == []
    status = _status(ros_session)
    assert status["running"] and status["idle_s"] == 3.0
    daemons = [line for line in Path(status["socket"]).with_suffix(".log").read_text().splitlines()
               if line.startswith("nanopos daemon ")]
    assert len(daemons) == 1, daemons  # the second command found the first one's daemon (the lock)
    assert ros_session.wait_until(lambda: not _status(ros_session)["running"], 30, 0.5), "it never went idle"
    assert not Path(status["socket"]).exists()  # and left no socket behind
