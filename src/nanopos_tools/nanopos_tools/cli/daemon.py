"""`nanopos daemon start|stop|status`: a background process that keeps the discovered ROS graph, as
ros2cli's daemon does, so that `node list`, `topic list|info|echo` and `param ...` answer without
each command waiting for DDS discovery (issue 21 item 4).

Why: every command is a new DDS participant, and a new participant learns of the running ones
only at their next announcement (Fast DDS: every 3 s; measured here, they do not answer a
newcomer sooner), so a command without a daemon waits up to ~3.5 s. The running participants do
learn of a new one at once, so a daemon that has been up for one announcement period knows the
graph, and it sees nodes that start later within a fraction of a second.

Shape:
- one daemon per user, ROS_DOMAIN_ID, discovery settings (range, static peers, RMW, Fast DDS
  profile) and installed nanopos code: its Unix socket is
  `/tmp/nanopos-daemon-<uid>/<domain>-<hash of the rest>.sock` (a 0700 directory);
- started by the first command that needs it (`start_new_session`, its own log beside the
  socket), stopped by `nanopos daemon stop` or after `NANOPOS_DAEMON_IDLE_S` seconds (default
  7200, ros2cli's) without a request; a socket left by a daemon that died is removed and replaced;
- requests are one JSON line each, answered by one JSON line (`topic echo` by a stream of lines);
- all ROS work runs in the daemon's main thread (one executor, tasks stepped between spins); the
  socket threads only queue requests and wait for their answer;
- a daemon younger than the command's `--discovery` time waits before it lists (as the direct path
  does) and answers a list only when the graph has been unchanged for GRAPH_QUIET_S, so a list is
  never taken in the middle of a node's arrival.
When the daemon cannot start or answer, the command says so in one line and discovers directly
(`--no-daemon` or NANOPOS_NO_DAEMON=1 chooses that path).
"""
from __future__ import annotations

import argparse
import contextlib
import fcntl
import hashlib
import json
import os
import signal
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from nanopos_tools.cli.ros import CliError

IDLE_VARIABLE = "NANOPOS_DAEMON_IDLE_S"
DIRECTORY_VARIABLE = "NANOPOS_DAEMON_DIR"  # where the sockets live (default /tmp/nanopos-daemon-<uid>)
DISABLE_VARIABLE = "NANOPOS_NO_DAEMON"
IDLE_S = 7200.0  # ros2cli's daemon default (2 h) when NANOPOS_DAEMON_IDLE_S is not set
START_TIMEOUT_S = 10.0  # a daemon's own start (import rclpy, create a participant) takes ~1 s, more under load
# A list is answered only after the graph has been unchanged this long: a node's participant, then
# its endpoints and node name, arrive within ~0.1-0.3 s of each other here.
GRAPH_QUIET_S = 0.4
GRAPH_QUIET_MAX_S = 2.0  # ... but never waits longer than this for quiet on a graph that keeps changing
_SETTINGS = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY",
             "RMW_IMPLEMENTATION", "FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE",
             "ROS_SECURITY_ENABLE", "ROS_SECURITY_KEYSTORE", "ROS_SECURITY_ENCLAVE_OVERRIDE")



# -- where the daemon of this environment lives ------------------------------------------------
def socket_path(environ: Any = None) -> Path:
    """The socket of the daemon for this user, domain and discovery settings, and this nanopos code
    (two checkouts never share a daemon)."""
    env = dict(os.environ if environ is None else environ)
    if not env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip():
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # what keep_discovery_local gives every process
    key = json.dumps([env.get(name, "") for name in _SETTINGS] + [str(Path(__file__).resolve().parent)])
    digest = hashlib.sha256(key.encode()).hexdigest()[:12]
    domain = env.get("ROS_DOMAIN_ID", "").strip() or "0"
    directory = env.get(DIRECTORY_VARIABLE, "").strip() or f"/tmp/nanopos-daemon-{os.getuid()}"
    return Path(directory) / f"{domain}-{digest}.sock"


def private_directory(path: Path) -> None:
    try:
        path.mkdir(mode=0o700, exist_ok=True)
    except OSError as error:
        raise OSError(f"cannot make its directory {path}: {error.strerror or error}") from None
    info = path.stat()
    if info.st_uid != os.getuid() or info.st_mode & 0o077:
        raise OSError(f"{path} is not a private directory of this user")


def disabled(environ: Any = None) -> bool:
    env = os.environ if environ is None else environ
    return env.get(DISABLE_VARIABLE, "").strip() not in ("", "0")


# -- the client side ---------------------------------------------------------------------------
class DaemonUnavailable(Exception):
    """The daemon could not be reached or started: the command goes the direct way."""


class DaemonClient:
    """One request per connection, as JSON lines."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def _connect(self, timeout_s: float) -> socket.socket:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(timeout_s)
        try:
            sock.connect(str(self.path))
        except OSError as error:
            sock.close()
            raise DaemonUnavailable(f"cannot connect to {self.path}: {error.strerror or error}") from None
        return sock

    def call(self, op: str, timeout_s: float = 30.0, **args: Any) -> Any:
        """The daemon's answer to one request; CliError with the daemon's reason when it refused."""
        sock = self._connect(timeout_s + 5.0)  # the daemon keeps the request's own deadline; this is a backstop
        with sock, sock.makefile("rwb") as stream:
            try:
                stream.write((json.dumps({"op": op, "timeout": timeout_s, **args}) + "\n").encode())
                stream.flush()
                line = stream.readline()
            except OSError as error:
                raise DaemonUnavailable(f"the daemon did not answer {op}: {error}") from None
        if not line:
            raise DaemonUnavailable(f"the daemon closed the connection during {op}")
        answer = json.loads(line)
        if not answer.get("ok"):
            raise CliError(answer.get("error", "the daemon refused the request"))
        return answer.get("result")

    def stream(self, op: str, timeout_s: float, **args: Any) -> Iterator[Any]:
        """The items of a streaming request until the caller stops iterating (the connection closes,
        the daemon drops its subscription)."""
        sock = self._connect(timeout_s + 5.0)
        with sock, sock.makefile("rwb") as stream:
            stream.write((json.dumps({"op": op, "timeout": timeout_s, **args}) + "\n").encode())
            stream.flush()
            sock.settimeout(None)  # a quiet topic may stay quiet: the daemon says when its timeout passed
            for line in stream:
                answer = json.loads(line)
                if not answer.get("ok"):
                    raise CliError(answer.get("error", "the daemon refused the request"))
                if "item" not in answer:
                    return  # the daemon ended the stream
                yield answer["item"]


def stop_daemon(environ: Any = None, timeout_s: float = 10.0) -> bool:
    """Stop the daemon of `environ` if one answers (SIGKILL after `timeout_s`); True if one ran.
    For tests and scripts that end their ROS domain (testing.RosTestSession.close)."""
    path = socket_path(environ)
    if not path.exists():
        return False
    status = _alive(path)
    if status is None:
        return False
    with contextlib.suppress(DaemonUnavailable, CliError):
        DaemonClient(path).call("stop", 5.0)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not _running(int(status["pid"])):
            return True
        time.sleep(0.05)
    with contextlib.suppress(ProcessLookupError):
        os.kill(int(status["pid"]), signal.SIGKILL)
    return True


def _running(pid: int) -> bool:
    """The process runs (a zombie, ended but not yet reaped by its parent, does not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[-1].split()[0] != "Z"


def _alive(path: Path) -> dict[str, Any] | None:
    try:
        return DaemonClient(path).call("status", 5.0)
    except (DaemonUnavailable, CliError, ValueError):
        return None


def start(environ: Any = None) -> tuple[DaemonClient, bool]:
    """The client of this environment's daemon, starting it when none answers; (client, started).
    Raises DaemonUnavailable with the reason when it cannot be started."""
    path = socket_path(environ)
    if _alive(path) is not None:
        return DaemonClient(path), False
    try:
        private_directory(path.parent)
        lock = open(path.with_suffix(".lock"), "w")  # noqa: SIM115 - held until the daemon answers
    except OSError as error:
        raise DaemonUnavailable(str(error)) from None
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # two commands at once start one daemon
        if _alive(path) is not None:
            return DaemonClient(path), False
        import subprocess  # here: `--help` and a running daemon's clients need none of it

        log = open(path.with_suffix(".log"), "ab")  # noqa: SIM115 - the child's stderr
        try:
            process = subprocess.Popen(
                [sys.executable, "-m", "nanopos_tools.cli.daemon_server", "--socket", str(path)],
                stdin=subprocess.DEVNULL, stdout=log, stderr=log, start_new_session=True, close_fds=True,
                env=dict(os.environ if environ is None else environ))
        except OSError as error:
            raise DaemonUnavailable(f"cannot start it: {error}") from None
        finally:
            log.close()
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if process.poll() is not None:
                raise DaemonUnavailable(f"it exited at start ({process.returncode}; see {path.with_suffix('.log')})")
            if _alive(path) is not None:
                return DaemonClient(path), True
            time.sleep(0.05)
        process.terminate()
        raise DaemonUnavailable(f"it did not answer within {START_TIMEOUT_S:g} s")


def client_or_none(args: argparse.Namespace) -> DaemonClient | None:
    """The daemon to ask for this command, or None for the direct path (chosen with --no-daemon or
    NANOPOS_NO_DAEMON=1, or because the daemon cannot start: then one line says so)."""
    if getattr(args, "no_daemon", False) or disabled():
        return None
    try:
        return start()[0]
    except DaemonUnavailable as reason:
        print(f"note: nanopos daemon unavailable ({reason}); discovering directly, which takes ~4 s",
              file=sys.stderr)
        return None


def ask(args: argparse.Namespace, op: str, timeout_s: float, **request: Any) -> tuple[bool, Any]:
    """(True, answer) from the daemon, or (False, None) when the command must go the direct way."""
    client = client_or_none(args)
    if client is None:
        return False, None
    try:
        return True, client.call(op, timeout_s, **request)
    except DaemonUnavailable as reason:
        print(f"note: nanopos daemon did not answer ({reason}); discovering directly", file=sys.stderr)
        return False, None


# -- nanopos daemon start|stop|status ----------------------------------------------------------
def add_parser(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "daemon", help="the background graph daemon (start, stop, status), as ros2 daemon",
        description="The daemon keeps the discovered ROS graph so that node/topic/param commands answer "
                    "at once; one per ROS_DOMAIN_ID and discovery settings, started by the first command "
                    f"that needs it, exiting after {IDLE_VARIABLE} seconds without a request (default "
                    f"{IDLE_S:g}). --no-daemon or {DISABLE_VARIABLE}=1 on a command skips it.")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    for verb, text in (("start", "start the daemon of this environment if it is not running"),
                       ("stop", "stop the daemon of this environment"),
                       ("status", "whether the daemon of this environment runs")):
        p = verbs.add_parser(verb, help=text)
        p.add_argument("--json", action="store_true")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    path = socket_path()
    if args.verb == "start":
        try:
            _, started = start()
        except DaemonUnavailable as reason:
            raise CliError(f"the daemon did not start: {reason}") from None
        status = _alive(path) or {}
        _report(args, {"running": True, "started": started, **status},
                "The daemon has been started" if started else "The daemon is already running")
    elif args.verb == "stop":
        status = _alive(path)
        if status is None:
            _report(args, {"running": False, "stopped": False}, "The daemon is not running")
            return 0
        DaemonClient(path).call("stop", 5.0)
        deadline = time.monotonic() + 10.0
        while _alive(path) is not None and time.monotonic() < deadline:
            time.sleep(0.05)
        if _alive(path) is not None:
            raise CliError(f"the daemon (pid {status['pid']}) did not stop within 10 s")
        _report(args, {"running": False, "stopped": True, "pid": status["pid"]}, "The daemon has been stopped")
    else:
        status = _alive(path)
        if status is None:
            _report(args, {"running": False, "socket": str(path)}, "The daemon is not running")
        else:
            _report(args, {"running": True, **status},
                    f"The daemon is running (pid {status['pid']}, domain {status['domain_id']}, "
                    f"up {status['age_s']:.0f} s, socket {status['socket']})")
    return 0


def _report(args: argparse.Namespace, data: dict[str, Any], text: str) -> None:
    print(json.dumps(data) if args.json else text)
