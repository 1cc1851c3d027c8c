"""The ROS side of the command line: a short-lived node, discovery with a deadline, and the
message helpers that ros2cli would normally provide (rosidl_runtime_py is not on PyPI)."""
from __future__ import annotations

import importlib
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # rclpy is imported where a command talks to ROS, so `--help` stays quick
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node


class CliError(Exception):
    """A user error: printed as one line, exit code 1."""


# Set once a command has had a ROS context: such a process ends without the interpreter's
# finalisation (cli/main.py), where rclpy's handles torn down after their context crashed now and
# then (SIGSEGV after a successful `param dump`, seen once in a full suite).
ros_context_used = False


@contextmanager
def cli_node(name: str = "nanopos_cli") -> Iterator[tuple[Node, SingleThreadedExecutor]]:
    """A node in its own context for one command; shut down on exit whatever happens."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from nanopos_plant.nodes.startup import keep_discovery_local

    keep_discovery_local()  # DDS on this host unless the user opens it, as every node (issue 26 item 6)
    context = Context()
    rclpy.init(context=context, args=["--ros-args", "-p", "use_sim_time:=false"])
    node = Node(f"{name}_{int(time.time() * 1e3) % 100000}", context=context,
                start_parameter_services=False)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        global ros_context_used
        ros_context_used = True
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)


def normalize_node_name(name: str) -> str:
    return name if name.startswith("/") else "/" + name


def node_names(node: Node) -> list[str]:
    names = []
    for name, namespace in node.get_node_names_and_namespaces():
        names.append((namespace.rstrip("/") + "/" + name) if namespace != "/" else "/" + name)
    return sorted(set(names) - {node.get_fully_qualified_name()})


def wait_for(node: Node, executor: SingleThreadedExecutor, predicate: Any, timeout_s: float) -> bool:
    """Spin until predicate() is true or the deadline passes (first discovery takes ~2 s)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=0.05)
    return bool(predicate())


def require_node(node: Node, executor: SingleThreadedExecutor, target: str, timeout_s: float) -> str:
    target = normalize_node_name(target)
    if not wait_for(node, executor, lambda: target in node_names(node), timeout_s):
        known = ", ".join(node_names(node)) or "none"
        raise CliError(f"node {target} not found (running nodes: {known})")
    return target


def message_class(type_name: str) -> Any:
    """'nanopos_msgs/msg/ReferenceFrame' → the Python class."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        raise CliError(f"not a message type: {type_name}")
    try:
        module = importlib.import_module(f"{parts[0]}.{parts[1]}")
        return getattr(module, parts[2])
    except (ImportError, AttributeError) as error:
        raise CliError(f"message type {type_name} is not installed ({error})") from error


class TruncatedList(list):
    """The first items of a longer array (`total` items in all): still a list of the array's own
    values, so a numeric array stays numeric; the printer says where it was cut."""

    def __init__(self, items: list[Any], total: int) -> None:
        super().__init__(items)
        self.total = total


def message_to_data(message: Any, max_array: int | None = None) -> Any:
    """A message as plain dicts, lists and numbers (for YAML or JSON output); with `max_array`
    an array longer than that becomes a TruncatedList of its first items (numbers stay numbers)."""
    if hasattr(message, "get_fields_and_field_types"):
        data = {}
        for field, field_type in message.get_fields_and_field_types().items():
            value = getattr(message, field)
            if field_type in ("octet", "byte") and isinstance(value, (bytes, bytearray)):
                value = value[0]  # a single byte (e.g. a diagnostic level) is a number
            data[field] = message_to_data(value, max_array)
        return data
    if isinstance(message, (bytes, bytearray)):
        message = list(message)
    if hasattr(message, "tolist"):
        message = message.tolist()
    if isinstance(message, (list, tuple)):
        items = [message_to_data(item, max_array) for item in message]
        if max_array is not None and len(items) > max_array:
            return TruncatedList(items[:max_array], len(items))
        return items
    return message


def cut_arrays(data: Any, max_array: int | None) -> Any:
    """message_to_data(message, max_array) of the data message_to_data(message, None) gave: every
    list longer than `max_array` becomes a TruncatedList of its first items (numbers stay numbers)."""
    if isinstance(data, dict):
        return {key: cut_arrays(value, max_array) for key, value in data.items()}
    if isinstance(data, list):
        items = [cut_arrays(item, max_array) for item in data]
        if max_array is not None and len(items) > max_array:
            return TruncatedList(items[:max_array], len(items))
        return items
    return data
