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
import base64
import contextlib
import fcntl
import hashlib
import json
import os
import queue
import select
import signal
import socket
import socketserver
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Generator, Iterator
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
# The daemon's participant announces itself every ANNOUNCE_S instead of Fast DDS' 3 s: a node that
# starts learns of the daemon (and sends it its endpoints and node name) only at the daemon's next
# announcement when their first exchange is missed — seen here: a node left out of the daemon's list
# for ~3 s after it said it was ready. A Fast DDS XML profile of the daemon's own (unless the user
# gives one) sets it; one small packet per announcement, from one process.
ANNOUNCE_S = 0.25
_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="nanopos_daemon" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>20</sec></leaseDuration>
            <leaseAnnouncement><sec>0</sec><nanosec>{nanosec}</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""
_SETTINGS = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY",
             "RMW_IMPLEMENTATION", "FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE",
             "ROS_SECURITY_ENABLE", "ROS_SECURITY_KEYSTORE", "ROS_SECURITY_ENCLAVE_OVERRIDE")

Step = Generator[None, None, Any]  # a daemon task: yields while it waits, returns its answer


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


def _private_directory(path: Path) -> None:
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
        _private_directory(path.parent)
        lock = open(path.with_suffix(".lock"), "w")  # noqa: SIM115 - held until the daemon answers
    except OSError as error:
        raise DaemonUnavailable(str(error)) from None
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # two commands at once start one daemon
        if _alive(path) is not None:
            return DaemonClient(path), False
        log = open(path.with_suffix(".log"), "ab")  # noqa: SIM115 - the child's stderr
        try:
            process = subprocess.Popen(
                [sys.executable, "-m", "nanopos_tools.cli.daemon", "serve", "--socket", str(path)],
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


# -- the daemon --------------------------------------------------------------------------------
def _python(value: Any) -> Any:
    """A parameter value as JSON can carry it (a byte array as its numbers)."""
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (list, tuple)):
        return [_python(v) for v in value]
    return value


def descriptor_data(descriptor: Any) -> dict[str, Any]:
    """An rcl_interfaces ParameterDescriptor as plain data (what param.py reads of it)."""
    return {
        "name": descriptor.name, "type": int(descriptor.type), "description": descriptor.description,
        "additional_constraints": descriptor.additional_constraints, "read_only": bool(descriptor.read_only),
        "floating_point_range": [{"from_value": r.from_value, "to_value": r.to_value, "step": r.step}
                                 for r in descriptor.floating_point_range],
        "integer_range": [{"from_value": r.from_value, "to_value": r.to_value, "step": r.step}
                          for r in descriptor.integer_range],
    }


class _Connection:
    """A stream request's outbound items, written by its socket thread."""

    def __init__(self) -> None:
        self.items: queue.Queue[Any] = queue.Queue()
        self.closed = threading.Event()


class Daemon:
    def __init__(self, path: Path, idle_s: float) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        from nanopos_plant.nodes.startup import keep_discovery_local

        keep_discovery_local()
        self.path, self.idle_s = path, idle_s
        self.profile = None
        if not (os.environ.get("FASTDDS_DEFAULT_PROFILES_FILE") or os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE")):
            self.profile = path.with_suffix(".xml")
            self.profile.write_text(_PROFILE.format(nanosec=int(ANNOUNCE_S * 1e9)))
            os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] = str(self.profile)
        self.context = Context()
        rclpy.init(context=self.context, args=["--ros-args", "-p", "use_sim_time:=false"])
        domain = os.environ.get("ROS_DOMAIN_ID", "0") or "0"
        # hidden (a leading _) as ros2cli's `_ros2cli_daemon_<domain>_<id>`: node list shows it only with -a
        self.node = Node(f"_nanopos_daemon_{domain}_{os.getpid()}", context=self.context,
                         start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.started = time.monotonic()
        self.last_request = self.started
        self.requests: queue.Queue[tuple[dict[str, Any], Callable[[dict[str, Any]], None], _Connection | None]] = \
            queue.Queue()
        self.tasks: list[tuple[Step, Callable[[dict[str, Any]], None]]] = []
        self.graph: tuple[Any, ...] = ()
        self.graph_changed = self.started
        self.parameter_clients: dict[str, Any] = {}
        self.stopping = False

    # -- the graph, as the direct path reads it
    def _snapshot(self) -> tuple[Any, ...]:
        from nanopos_tools.cli.ros import node_names

        topics = sorted((name, tuple(types)) for name, types in self.node.get_topic_names_and_types())
        services = sorted(name for name, _ in self.node.get_service_names_and_types())
        return tuple(node_names(self.node)), tuple(topics), tuple(services)

    def _track_graph(self) -> None:
        snapshot = self._snapshot()
        if snapshot != self.graph:
            self.graph, self.graph_changed = snapshot, time.monotonic()

    def _settled(self, discovery_s: float) -> Step:
        """Wait until the daemon is `discovery_s` old (its own discovery, as a fresh command's) and
        the graph has been quiet for GRAPH_QUIET_S (at most GRAPH_QUIET_MAX_S from now)."""
        since = time.monotonic()
        while time.monotonic() - self.started < discovery_s:
            yield
        while (time.monotonic() - self.graph_changed < GRAPH_QUIET_S
               and time.monotonic() - since < GRAPH_QUIET_MAX_S):
            yield

    def _until(self, predicate: Callable[[], bool], timeout_s: float) -> Generator[None, None, bool]:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                return False
            yield
        return True

    def _future(self, future: Any, what: str, timeout_s: float) -> Step:
        if not (yield from self._until(future.done, timeout_s)) or future.result() is None:
            raise CliError(f"no answer from the node's {what} service within {timeout_s} s")
        return future.result()

    # -- the requests
    def op_status(self, request: dict[str, Any]) -> Step:
        return {"pid": os.getpid(), "socket": str(self.path), "age_s": time.monotonic() - self.started,
                "node": self.node.get_fully_qualified_name(), "idle_s": self.idle_s,
                "domain_id": os.environ.get("ROS_DOMAIN_ID", "0") or "0"}
        yield

    def op_stop(self, request: dict[str, Any]) -> Step:
        self.stopping = True
        return {"pid": os.getpid()}
        yield

    def op_node_names(self, request: dict[str, Any]) -> Step:
        from nanopos_tools.cli.ros import node_names

        yield from self._settled(float(request.get("discovery", 0.0)))
        # its own node too, as ros2 node list -a shows ros2cli's daemon (hidden: listed only with -a)
        return sorted({*node_names(self.node), self.node.get_fully_qualified_name()})

    def op_topic_names_and_types(self, request: dict[str, Any]) -> Step:
        yield from self._settled(float(request.get("discovery", 0.0)))
        return [[name, list(types)] for name, types in sorted(self.node.get_topic_names_and_types())]

    def _topic_types(self) -> dict[str, list[str]]:
        return dict(self.node.get_topic_names_and_types())

    def _require_topic(self, topic: str, timeout_s: float) -> Step:
        if not (yield from self._until(lambda: topic in self._topic_types(), timeout_s)):
            raise CliError(f"topic {topic} not found (see `nanopos topic list`)")
        yield from self._settled(0.0)  # its endpoints arrive one by one after the name
        return self._topic_types()[topic]

    def op_topic_info(self, request: dict[str, Any]) -> Step:
        from nanopos_tools.cli.graph import endpoint_data

        topic = request["topic"]
        types = yield from self._require_topic(topic, float(request["timeout"]))
        return {"types": list(types),
                "publishers": [endpoint_data(i) for i in self.node.get_publishers_info_by_topic(topic)],
                "subscriptions": [endpoint_data(i) for i in self.node.get_subscriptions_info_by_topic(topic)]}

    def op_echo(self, request: dict[str, Any], connection: _Connection) -> Step:
        """Stream the topic's messages, serialized (the command deserializes and prints them)."""
        from nanopos_tools.cli.graph import matching_qos
        from nanopos_tools.cli.ros import message_class

        topic, timeout_s = request["topic"], float(request["timeout"])
        types = yield from self._require_topic(topic, timeout_s)
        cls = message_class(types[0])
        connection.items.put({"type": types[0]})
        received = []

        def forward(data: bytes) -> None:
            received.append(True)
            connection.items.put({"message": base64.b64encode(data).decode("ascii")})

        subscription = self.node.create_subscription(cls, topic, forward, matching_qos(self.node, topic), raw=True)
        try:
            started = time.monotonic()
            while not connection.closed.is_set():
                if not received and time.monotonic() - started > timeout_s:
                    raise CliError(f"no message on {topic} within {timeout_s:g} s")
                yield
        finally:
            self.node.destroy_subscription(subscription)
        return None

    def _parameter_client(self, target: str, timeout_s: float) -> Step:
        from rclpy.parameter_client import AsyncParameterClient

        from nanopos_tools.cli.ros import node_names

        if not (yield from self._until(lambda: target in node_names(self.node), timeout_s)):
            known = ", ".join(n for n in node_names(self.node)) or "none"
            raise CliError(f"node {target} not found (running nodes: {known})")
        client = self.parameter_clients.get(target)
        if client is None:
            client = self.parameter_clients[target] = AsyncParameterClient(self.node, target)
        if not (yield from self._until(client.services_are_ready, timeout_s)):
            raise CliError(f"node {target} does not serve the parameter services")
        return client

    def op_param(self, request: dict[str, Any]) -> Step:
        """One parameter service call on `node`: list, get, types, describe, set, set_atomically."""
        from rclpy.parameter import Parameter, parameter_value_to_python

        timeout_s = float(request["timeout"])
        client = yield from self._parameter_client(request["node"], timeout_s)
        call, names = request["call"], request.get("names", [])
        if call == "list":
            result = yield from self._future(client.list_parameters(), "list_parameters", timeout_s)
            return sorted(result.result.names)
        if call == "get":
            result = yield from self._future(client.get_parameters(names), "get_parameters", timeout_s)
            return [_python(parameter_value_to_python(v)) for v in result.values]
        if call == "types":
            result = yield from self._future(client.get_parameter_types(names), "get_parameter_types", timeout_s)
            return [int(t) for t in result.types]
        if call == "describe":
            result = yield from self._future(client.describe_parameters(names), "describe_parameters", timeout_s)
            return [descriptor_data(d) for d in result.descriptors]
        if call in ("set", "set_atomically"):
            parameters = [Parameter(p["name"], Parameter.Type(p["type"]), p["value"]) for p in request["parameters"]]
            if call == "set":
                answer = yield from self._future(client.set_parameters(parameters), "set_parameters", timeout_s)
                results = answer.results
            else:
                answer = yield from self._future(client.set_parameters_atomically(parameters),
                                                 "set_parameters_atomically", timeout_s)
                results = [answer.result]
            return [{"successful": bool(r.successful), "reason": r.reason} for r in results]
        raise CliError(f"unknown parameter call {call!r}")

    # -- the loop
    def submit(self, request: dict[str, Any], reply: Callable[[dict[str, Any]], None],
               connection: _Connection | None) -> None:
        self.requests.put((request, reply, connection))

    def _begin(self, request: dict[str, Any], reply: Callable[[dict[str, Any]], None],
               connection: _Connection | None) -> None:
        self.last_request = time.monotonic()
        op = getattr(self, f"op_{request.get('op', '')}", None)
        if op is None:
            reply({"ok": False, "error": f"unknown daemon request {request.get('op')!r}"})
            return
        task = op(request, connection) if request.get("op") == "echo" else op(request)
        self.tasks.append((task, reply))

    def _step(self) -> None:
        still = []
        for task, reply in self.tasks:
            try:
                next(task)
                still.append((task, reply))
            except StopIteration as done:
                reply({"ok": True, "result": done.value})
            except CliError as error:
                reply({"ok": False, "error": str(error)})
            except Exception as error:  # noqa: BLE001 - one request's failure must not end the daemon
                reply({"ok": False, "error": f"{type(error).__name__}: {error}"})
        self.tasks = still

    def run(self) -> None:
        last_track = 0.0
        while not self.stopping:
            self.executor.spin_once(timeout_sec=0.005 if self.tasks else 0.05)
            now = time.monotonic()
            if now - last_track >= 0.05:
                self._track_graph()
                last_track = now
            while True:
                try:
                    self._begin(*self.requests.get_nowait())
                except queue.Empty:
                    break
            if self.tasks:
                self._step()
                self.last_request = time.monotonic() if self.tasks else self.last_request
            elif now - self.last_request > self.idle_s:
                print(f"nanopos daemon: idle for {self.idle_s:g} s, exiting", file=sys.stderr)
                break

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def _handler(daemon: Daemon) -> type[socketserver.StreamRequestHandler]:
    class Handler(socketserver.StreamRequestHandler):
        def handle(self) -> None:
            line = self.rfile.readline(1 << 20)
            if not line:
                return
            try:
                request = json.loads(line)
                assert isinstance(request, dict)
            except (ValueError, AssertionError):
                self._send({"ok": False, "error": "not a JSON request"})
                return
            answers: queue.Queue[dict[str, Any]] = queue.Queue()
            if request.get("op") == "stop":  # answered before the loop ends (the process exits right after)
                self._send({"ok": True, "result": {"pid": os.getpid()}})
                daemon.stopping = True
                return
            if request.get("op") == "echo":
                self._stream(daemon, request, answers)
                return
            daemon.submit(request, answers.put, None)
            self._send(answers.get())

        def _send(self, answer: dict[str, Any]) -> bool:
            try:
                self.wfile.write((json.dumps(answer) + "\n").encode())
                self.wfile.flush()
                return True
            except OSError:
                return False

        def _stream(self, daemon: Daemon, request: dict[str, Any], answers: queue.Queue[dict[str, Any]]) -> None:
            connection = _Connection()
            daemon.submit(request, answers.put, connection)
            try:
                while True:
                    with contextlib.suppress(queue.Empty):
                        item = connection.items.get(timeout=0.1)
                        if not self._send({"ok": True, "item": item}):
                            return
                        continue
                    with contextlib.suppress(queue.Empty):
                        self._send(answers.get_nowait())  # the task ended: its error (or none)
                        return
                    readable, _, _ = select.select([self.connection], [], [], 0)
                    if readable and not self.connection.recv(1, socket.MSG_PEEK):
                        return  # the command went away
            finally:
                connection.closed.set()

    return Handler


class _Server(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
    daemon_threads = True


def _bind(path: Path, daemon: Daemon) -> _Server:
    """Bind the socket; one left by a daemon that died (nobody answers on it) is replaced."""
    if path.exists():
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.connect(str(path))
        except OSError:
            path.unlink(missing_ok=True)  # stale
        else:
            raise SystemExit(f"nanopos daemon: another daemon answers on {path}")
        finally:
            probe.close()
    server = _Server(str(path), _handler(daemon))
    os.chmod(path, 0o600)
    return server


def serve(path: Path, idle_s: float) -> int:
    _private_directory(path.parent)
    daemon = Daemon(path, idle_s)
    server = _bind(path, daemon)
    thread = threading.Thread(target=server.serve_forever, name="nanopos-daemon-socket", daemon=True)
    thread.start()

    def stop(signum: int, frame: Any) -> None:
        daemon.stopping = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(f"nanopos daemon {os.getpid()} on {path}", file=sys.stderr, flush=True)
    try:
        daemon.run()
    finally:
        with contextlib.suppress(OSError):
            if path.exists() and path.stat().st_ino == os.stat(server.server_address).st_ino:
                path.unlink()
        server.server_close()
        daemon.close()
        for leftover in (path.with_suffix(".xml"), path.with_suffix(".lock"), path.with_suffix(".log")):
            leftover.unlink(missing_ok=True)  # a clean exit leaves nothing; a crash keeps its log
    return 0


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


def _main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m nanopos_tools.cli.daemon")
    parser.add_argument("action", choices=["serve"])
    parser.add_argument("--socket", required=True, type=Path)
    options = parser.parse_args(argv)
    idle = os.environ.get(IDLE_VARIABLE, "").strip()
    try:
        idle_s = float(idle) if idle else IDLE_S
    except ValueError:
        print(f"nanopos daemon: {IDLE_VARIABLE}={idle!r} is not a number of seconds; using {IDLE_S:g}",
              file=sys.stderr)
        idle_s = IDLE_S
    return serve(options.socket, idle_s)


if __name__ == "__main__":
    code = _main()
    sys.stderr.flush()
    os._exit(code)  # as the commands (cli/main.py): no interpreter finalisation after an rclpy context
