"""The nanopos daemon process (started by nanopos_tools.cli.daemon, which describes it): one rclpy
participant that keeps the discovered graph, answers graph queries and makes parameter service calls
for the commands, over a Unix socket, one JSON line per request and answer."""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import queue
import select
import signal
import socket
import socketserver
import sys
import threading
import time
from collections.abc import Callable, Generator
from pathlib import Path
from typing import Any

from nanopos_tools.cli.daemon import (
    GRAPH_QUIET_MAX_S,
    GRAPH_QUIET_S,
    IDLE_S,
    IDLE_VARIABLE,
    private_directory,
)
from nanopos_tools.cli.ros import CliError

Step = Generator[None, None, Any]  # a daemon task: yields while it waits, returns its answer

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

# -- the daemon's state and requests --------------------------------------------------------------------------------
def _python(value: Any) -> Any:
    """A parameter value as JSON can carry it (a byte array as its numbers)."""
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if hasattr(value, "tolist"):  # an array.array from a message's array field
        return value.tolist()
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
        # a request wakes the executor's wait at once (else it is picked up at the end of a 100 ms spin)
        self.wake = self.node.create_guard_condition(lambda: None)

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
        """Stream the topic's messages as plain data, whole (message_to_data; the command cuts long
        arrays and prints them as on the direct path, without importing rclpy itself)."""
        from nanopos_tools.cli.graph import matching_qos
        from nanopos_tools.cli.ros import message_class, message_to_data

        topic, timeout_s = request["topic"], float(request["timeout"])
        types = yield from self._require_topic(topic, timeout_s)
        cls = message_class(types[0])
        connection.items.put({"type": types[0]})
        received = []

        def forward(message: Any) -> None:
            received.append(True)
            connection.items.put({"message": message_to_data(message, None)})

        subscription = self.node.create_subscription(cls, topic, forward, matching_qos(self.node, topic))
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
        self.wake.trigger()

    def _begin(self, request: dict[str, Any], reply: Callable[[dict[str, Any]], None],
               connection: _Connection | None) -> None:
        if request.get("op") != "status":  # asking whether it runs does not keep it running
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
            self.executor.spin_once(timeout_sec=0.005 if self.tasks else 0.1)  # a request wakes it (self.wake)
            now = time.monotonic()
            if now - last_track >= 0.1:  # the quiet rule needs no finer time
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
    private_directory(path.parent)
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


def _main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m nanopos_tools.cli.daemon_server")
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
