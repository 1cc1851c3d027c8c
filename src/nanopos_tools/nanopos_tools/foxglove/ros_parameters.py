"""The bridge's view of every node's parameters: a cache kept by list/get services and
/parameter_events, and sets forwarded to the owning node's `set_parameters_atomically`.

Threads: the cache is filled in the executor's thread (service responses, parameter events);
Foxglove calls `foxglove_parameters` / `set_from_foxglove` from its own threads and waits on
futures that the executor completes (rclpy clients may be called from any thread while the
executor spins).
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import foxglove
from rcl_interfaces.msg import ParameterEvent
from rcl_interfaces.srv import GetParameters, ListParameters, SetParametersAtomically
from rclpy.client import Client
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import qos_profile_parameter_events
from rclpy.task import Future

from nanopos_tools.foxglove.parameters import foxglove_name, from_foxglove_value, split_name, to_foxglove_value

_HINTS = {"float64": foxglove.ParameterType.Float64, "float64_array": foxglove.ParameterType.Float64Array,
          "byte_array": foxglove.ParameterType.ByteArray}


def foxglove_parameter(name: str, ros_type: int, value: Any) -> foxglove.Parameter:
    """A foxglove.Parameter with the type hint that keeps doubles doubles."""
    native, hint = to_foxglove_value(ros_type, value)
    return foxglove.Parameter(name, value=native, type=_HINTS[hint] if hint else None)


@dataclass
class RemoteNode:
    """Service clients and cached parameters (name -> (ROS type, value)) of one node."""

    name: str
    list_client: Client
    get_client: Client
    set_client: Client
    values: dict[str, tuple[int, Any]] = field(default_factory=dict)
    loaded: bool = False
    fetch_started: float | None = None


@dataclass(frozen=True)
class SetOutcome:
    """What became of one parameter of a Foxglove setParameters request."""

    name: str
    accepted: bool
    reason: str = ""


class RosParameterMirror:
    """Parameters of every node in the graph, by Foxglove name `/node/param`."""

    def __init__(self, node: Node, timeout_s: float,
                 on_change: Callable[[list[foxglove.Parameter]], None]) -> None:
        self.node = node
        self.timeout_s = timeout_s
        self.on_change = on_change
        self._lock = threading.Lock()
        self._nodes: dict[str, RemoteNode] = {}
        self._events = node.create_subscription(ParameterEvent, "/parameter_events", self._on_event,
                                                qos_profile_parameter_events)

    # -- discovery (executor thread) ------------------------------------------------------
    def update_graph(self) -> None:
        """Track the nodes that offer parameter services; load the parameters of new ones."""
        services = {name for name, _types in self.node.get_service_names_and_types()}
        present = set()
        for name, namespace in self.node.get_node_names_and_namespaces():
            fqn = (namespace.rstrip("/") + "/" + name) if namespace != "/" else "/" + name
            if f"{fqn}/list_parameters" in services and f"{fqn}/set_parameters_atomically" in services:
                present.add(fqn)
        with self._lock:
            gone = [self._nodes.pop(fqn) for fqn in list(self._nodes) if fqn not in present]
            for fqn in present - self._nodes.keys():
                self._nodes[fqn] = RemoteNode(
                    fqn, self.node.create_client(ListParameters, f"{fqn}/list_parameters"),
                    self.node.create_client(GetParameters, f"{fqn}/get_parameters"),
                    self.node.create_client(SetParametersAtomically, f"{fqn}/set_parameters_atomically"))
            remotes = list(self._nodes.values())
        for remote in gone:
            for client in (remote.list_client, remote.get_client, remote.set_client):
                self.node.destroy_client(client)
        now = time.monotonic()
        for remote in remotes:
            stale = remote.fetch_started is not None and now - remote.fetch_started > self.timeout_s
            if not remote.loaded and (remote.fetch_started is None or stale):
                self._fetch(remote, now)

    def _fetch(self, remote: RemoteNode, now: float) -> None:
        if not (remote.list_client.service_is_ready() and remote.get_client.service_is_ready()):
            return
        remote.fetch_started = now
        request = ListParameters.Request()
        future = remote.list_client.call_async(request)
        future.add_done_callback(lambda f: self._on_list(remote, f))

    def _on_list(self, remote: RemoteNode, future: Future) -> None:
        response = future.result()
        if response is None:
            return
        names = list(response.result.names)
        get = remote.get_client.call_async(GetParameters.Request(names=names))
        get.add_done_callback(lambda f: self._on_get(remote, names, f))

    def _on_get(self, remote: RemoteNode, names: list[str], future: Future) -> None:
        response = future.result()
        if response is None:
            return
        values = {n: (int(v.type), parameter_value_to_python(v)) for n, v in zip(names, response.values, strict=True)}
        with self._lock:
            remote.values = dict(values)
            remote.loaded = True
        self.on_change([foxglove_parameter(foxglove_name(remote.name, n), t, v) for n, (t, v) in values.items()])

    def _on_event(self, event: ParameterEvent) -> None:
        with self._lock:
            remote = self._nodes.get(event.node)
            if remote is None or not remote.loaded:
                return
            changed = []
            for parameter in [*event.new_parameters, *event.changed_parameters]:
                value = (int(parameter.value.type), parameter_value_to_python(parameter.value))
                remote.values[parameter.name] = value
                changed.append(foxglove_parameter(foxglove_name(remote.name, parameter.name), *value))
            for parameter in event.deleted_parameters:
                remote.values.pop(parameter.name, None)
        if changed:
            self.on_change(changed)

    def destroy(self) -> None:
        self.node.destroy_subscription(self._events)
        with self._lock:
            remotes, self._nodes = list(self._nodes.values()), {}
        for remote in remotes:
            for client in (remote.list_client, remote.get_client, remote.set_client):
                self.node.destroy_client(client)

    # -- Foxglove side (any thread) ----------------------------------------------------------
    def node_names(self) -> list[str]:
        with self._lock:
            return sorted(self._nodes)

    def foxglove_parameters(self, names: Iterable[str] = ()) -> list[foxglove.Parameter]:
        """The cached parameters named (all when `names` is empty); unknown names are left out."""
        wanted = set(names)
        out = []
        with self._lock:
            for remote in self._nodes.values():
                for pname, (ros_type, value) in remote.values.items():
                    full = foxglove_name(remote.name, pname)
                    if not wanted or full in wanted:
                        out.append(foxglove_parameter(full, ros_type, value))
        return sorted(out, key=lambda p: p.name)

    def set_from_foxglove(self, parameters: Iterable[tuple[str, Any]]) -> list[SetOutcome]:
        """Forward (name, value) pairs to their nodes, one atomic request per node; waits for
        the answers (at most `timeout_s` each) and refreshes the cache from the nodes."""
        outcomes: list[SetOutcome] = []
        by_node: dict[str, list[tuple[str, str, Parameter]]] = {}
        with self._lock:
            nodes = dict(self._nodes)
        for full, value in parameters:
            try:
                node_name, pname = split_name(full, nodes)
                remote = nodes[node_name]
                if pname not in remote.values:
                    raise ValueError(f"{full}: {node_name} has no parameter {pname!r}")
                ros_type = remote.values[pname][0]
                ros_value = from_foxglove_value(ros_type, value, full)
                by_node.setdefault(node_name, []).append((full, pname, Parameter(pname, Parameter.Type(ros_type),
                                                                                 ros_value)))
            except ValueError as error:
                outcomes.append(SetOutcome(full, False, str(error)))
        for node_name, items in by_node.items():
            remote = nodes[node_name]
            request = SetParametersAtomically.Request(parameters=[p.to_parameter_msg() for _f, _n, p in items])
            response = self._call(remote.set_client, request)
            if response is None:
                reason = f"{node_name} did not answer set_parameters_atomically within {self.timeout_s:g} s"
                outcomes += [SetOutcome(full, False, reason) for full, _n, _p in items]
                continue
            result = response.result
            outcomes += [SetOutcome(full, bool(result.successful), str(result.reason)) for full, _n, _p in items]
            self._refresh(remote, [pname for _f, pname, _p in items])
        return outcomes

    def _refresh(self, remote: RemoteNode, names: list[str]) -> None:
        response = self._call(remote.get_client, GetParameters.Request(names=names))
        if response is None:
            return
        with self._lock:
            for name, value in zip(names, response.values, strict=True):
                remote.values[name] = (int(value.type), parameter_value_to_python(value))

    def _call(self, client: Client, request: Any) -> Any:
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(self.timeout_s):
            client.remove_pending_request(future)
            return None
        return future.result()
