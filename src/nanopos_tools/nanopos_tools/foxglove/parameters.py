"""ROS parameters <-> Foxglove parameters for the bridge (pure conversions, no rclpy calls).

Foxglove names a parameter `/node/param`: the node's fully qualified name, a slash, the ROS
parameter name (which may itself hold dots). Types follow the ROS declaration: a double stays a
double even when Foxglove sends a whole number (JSON cannot tell 2000 from 2000.0), an integer
parameter accepts only whole numbers, and anything else is refused here with a reason, before
the node is asked.
"""
from __future__ import annotations

import base64
import math
from collections.abc import Iterable
from typing import Any

from rcl_interfaces.msg import ParameterType

TYPE_NAMES = {
    ParameterType.PARAMETER_NOT_SET: "not set", ParameterType.PARAMETER_BOOL: "bool",
    ParameterType.PARAMETER_INTEGER: "integer", ParameterType.PARAMETER_DOUBLE: "double",
    ParameterType.PARAMETER_STRING: "string", ParameterType.PARAMETER_BYTE_ARRAY: "byte array",
    ParameterType.PARAMETER_BOOL_ARRAY: "bool array", ParameterType.PARAMETER_INTEGER_ARRAY: "integer array",
    ParameterType.PARAMETER_DOUBLE_ARRAY: "double array", ParameterType.PARAMETER_STRING_ARRAY: "string array",
}


def foxglove_name(node: str, parameter: str) -> str:
    """`/node/param` from a node's fully qualified name and a parameter name."""
    return f"{node.rstrip('/')}/{parameter}"


def split_name(name: str, nodes: Iterable[str]) -> tuple[str, str]:
    """(node, parameter) of a Foxglove name, matching the longest known node name; ValueError if none."""
    best = ""
    for node in nodes:
        prefix = node.rstrip("/") + "/"
        if name.startswith(prefix) and len(prefix) > len(best) and len(name) > len(prefix):
            best = prefix
    if not best:
        raise ValueError(f"{name}: no such node (names are /<node>/<parameter>)")
    return best[:-1], name[len(best):]


def to_foxglove_value(ros_type: int, value: Any) -> tuple[Any, str | None]:
    """(native value, type hint) for a foxglove.Parameter: hint 'float64', 'float64_array',
    'byte_array' where the wire form would be ambiguous, else None."""
    if ros_type == ParameterType.PARAMETER_DOUBLE:
        return float(value), "float64"
    if ros_type == ParameterType.PARAMETER_DOUBLE_ARRAY:
        return [float(v) for v in value], "float64_array"
    if ros_type == ParameterType.PARAMETER_BYTE_ARRAY:
        return bytes(bytearray(int.from_bytes(b, "little") if isinstance(b, bytes) else int(b) for b in value)), \
            "byte_array"
    if ros_type in (ParameterType.PARAMETER_INTEGER_ARRAY, ParameterType.PARAMETER_BOOL_ARRAY,
                    ParameterType.PARAMETER_STRING_ARRAY):
        return list(value), None
    return value, None


def _whole(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{what} must be an integer, got {value!r}")
    if isinstance(value, float) and not (math.isfinite(value) and value.is_integer()):
        raise ValueError(f"{what} must be an integer, got {value!r}")
    return int(value)


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{what} must be a number, got {value!r}")
    return float(value)


def from_foxglove_value(ros_type: int, value: Any, name: str = "value") -> Any:
    """The Python value to set on a ROS parameter of `ros_type` (ValueError naming the types)."""
    want = TYPE_NAMES.get(ros_type, str(ros_type))
    if value is None:
        raise ValueError(f"{name}: no value given (a {want} parameter cannot be unset)")
    if ros_type == ParameterType.PARAMETER_DOUBLE:
        return _number(value, f"{name} ({want})")
    if ros_type == ParameterType.PARAMETER_INTEGER:
        return _whole(value, f"{name} ({want})")
    if ros_type == ParameterType.PARAMETER_BOOL:
        if not isinstance(value, bool):
            raise ValueError(f"{name} ({want}) must be true or false, got {value!r}")
        return value
    if ros_type == ParameterType.PARAMETER_STRING:
        if not isinstance(value, str):
            raise ValueError(f"{name} ({want}) must be a string, got {value!r}")
        return value
    if ros_type == ParameterType.PARAMETER_BYTE_ARRAY:
        if isinstance(value, str):
            value = base64.b64decode(value)
        return [bytes([b]) for b in bytes(value)]
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"{name} ({want}) must be a list, got {value!r}")
    if ros_type == ParameterType.PARAMETER_DOUBLE_ARRAY:
        return [_number(v, f"{name} ({want})") for v in value]
    if ros_type == ParameterType.PARAMETER_INTEGER_ARRAY:
        return [_whole(v, f"{name} ({want})") for v in value]
    if ros_type == ParameterType.PARAMETER_BOOL_ARRAY:
        if not all(isinstance(v, bool) for v in value):
            raise ValueError(f"{name} ({want}) must hold only true/false, got {value!r}")
        return list(value)
    if ros_type == ParameterType.PARAMETER_STRING_ARRAY:
        if not all(isinstance(v, str) for v in value):
            raise ValueError(f"{name} ({want}) must hold only strings, got {value!r}")
        return list(value)
    raise ValueError(f"{name}: parameters of type {want} cannot be set")
