"""Parameter declarations without ROS (issue 22 item 3): `ParameterSpec` (name, default, description,
unit, range or choices, read-only), the specs of a kernel's frozen params dataclass, the params from
parameter values, and the value checks a node runs on every proposed value.

Kernel-side modules (the stage's parameter specs, the controllers' law bindings) build their
parameter tables from here without importing rclpy; turning a spec into an rcl_interfaces
`ParameterDescriptor` is the ROS side's job (`nanopos_plant.nodes.common.parameter_descriptor`).
`nanopos_plant.nodes.common` re-exports every name of this module.
"""
from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

DEFAULT_MAX_LENGTH = 256  # array parameters without their own limit (bounds memory and per-frame work)
# YAML 1.1 (rcl's parser of --params-file and `-p NAME:=VALUE`) reads these unquoted words as booleans
YAML_BOOL_WORDS = ("y", "Y", "yes", "Yes", "YES", "n", "N", "no", "No", "NO", "true", "True", "TRUE",
                   "false", "False", "FALSE", "on", "On", "ON", "off", "Off", "OFF")


@dataclass(frozen=True)
class ParameterSpec:
    """How one ROS parameter is declared: name, default, and what a user needs to know.

    For an array parameter `minimum`/`maximum` bound every element and `min_length`/`max_length`
    its length (`max_length` None: DEFAULT_MAX_LENGTH); the descriptor carries the element range
    (floating_point_range / integer_range) and the length in `additional_constraints`. A double,
    or a double element, must be finite unless `allow_nonfinite`. `true_text`: the text a string
    parameter takes when rcl hands it a YAML boolean true (an unquoted `y` in `-p axis:=y` or a
    params file is read as true by YAML 1.1); empty: such a value is refused, naming the quoting.
    """

    name: str
    default: Any
    description: str
    unit: str = ""
    minimum: float | None = None
    maximum: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()
    min_length: int = 1
    max_length: int | None = None
    allow_nonfinite: bool = False
    true_text: str = ""
    or_stage_file: bool = False  # with choices: a stage YAML file path (.yaml/.yml) is accepted too

    @property
    def is_array(self) -> bool:
        return isinstance(self.default, (list, tuple))

    @property
    def length_limits(self) -> tuple[int, int]:
        """(min, max) length of an array parameter."""
        return self.min_length, self.max_length if self.max_length is not None else DEFAULT_MAX_LENGTH

    def constraints_text(self) -> str:
        """The descriptor's `additional_constraints`: unit, length and element range, choices."""
        parts = [f"unit: {self.unit}"] if self.unit else []
        if self.is_array:
            low, high = self.length_limits
            parts.append(f"length: {low}" if low == high else f"length: {low}..{high}")
            if self.minimum is not None or self.maximum is not None:
                parts.append(f"elements: {_bound(self.minimum, '-inf')}..{_bound(self.maximum, 'inf')}")
        if self.choices:
            parts.append(f"one of: {', '.join(self.choices)}")
        if self.or_stage_file:
            parts.append("or the path of a stage YAML file (.yaml/.yml)")
        return "; ".join(parts)

    def description_text(self) -> str:
        """The descriptor's `description`: the text, its unit and its choices."""
        text = self.description + (f" [{self.unit}]" if self.unit else "")
        if self.choices:
            text += f" (one of: {', '.join(self.choices)}{', or a stage YAML file' if self.or_stage_file else ''})"
        return text

    def descriptor(self) -> Any:
        """The rcl_interfaces ParameterDescriptor (`nodes.common.parameter_descriptor`; imports ROS only
        when called, so this module stays importable without rclpy)."""
        from nanopos_plant.nodes.common import parameter_descriptor
        return parameter_descriptor(self)


def _bound(value: float | None, missing: str) -> str:
    return missing if value is None else f"{value:g}"


def _fixed_length(annotation: Any) -> int | None:
    """n for a field annotated tuple[X, X, ...] of n elements (e.g. theta0: tuple[float, float, float]);
    None for tuple[X, ...] or anything else."""
    if isinstance(annotation, str):
        text = annotation.replace(" ", "")
        if not text.startswith(("tuple[", "Tuple[")) or "..." in text:
            return None
        return text.count(",") + 1
    if typing.get_origin(annotation) is tuple:
        args = typing.get_args(annotation)
        return None if (not args or Ellipsis in args) else len(args)
    return None


def specs_from_dataclass(
    params_type: type, docs: Mapping[str, tuple[Any, ...]],
    defaults: Any = None, read_only: Iterable[str] = (), prefix: str = "",
) -> list[ParameterSpec]:
    """Parameter specs from a kernel's frozen params dataclass.

    `docs` maps each field to (description, unit, minimum, maximum[, max_length]); `defaults` is
    an instance whose values become the defaults (e.g. the thesis' tuning). Every field must be
    documented. For a tuple field the minimum/maximum bound its elements; a field annotated with a
    fixed number of elements (tuple[float, float, float]) gets exactly that length, one annotated
    tuple[float, ...] 1..max_length elements (default DEFAULT_MAX_LENGTH).
    """
    instance = defaults if defaults is not None else params_type()
    specs = []
    read_only = set(read_only)
    try:
        hints: dict[str, Any] = typing.get_type_hints(params_type)
    except Exception:  # an unresolvable forward reference: fall back to the annotation text
        hints = {}
    for f in dataclasses.fields(params_type):
        if f.name not in docs:
            raise ValueError(f"{params_type.__name__}.{f.name} has no parameter documentation")
        description, unit, minimum, maximum, *extra = docs[f.name]
        value = getattr(instance, f.name)
        lengths: dict[str, int] = {}
        if isinstance(value, (tuple, list)):
            value = list(value)
            fixed = _fixed_length(hints.get(f.name, f.type))
            if fixed is not None:
                lengths = {"min_length": fixed, "max_length": fixed}
            elif extra:
                lengths = {"max_length": int(extra[0])}
        specs.append(ParameterSpec(prefix + f.name, value, description, unit, minimum, maximum,
                                   f.name in read_only, **lengths))  # type: ignore[arg-type]
    return specs


def params_from_values(params_type: type, values: Mapping[str, Any], prefix: str = "") -> Any:
    """Build (and validate, when the dataclass has `validated()`) params from parameter values."""
    kwargs = {}
    for f in dataclasses.fields(params_type):
        value = values[prefix + f.name]
        if isinstance(value, list):
            value = tuple(value)
        kwargs[f.name] = value
    params = params_type(**kwargs)
    validated = getattr(params, "validated", None)
    return validated() if callable(validated) else params


def _check_number(spec: ParameterSpec, value: Any, where: str) -> None:
    if isinstance(value, float) and not math.isfinite(value) and not spec.allow_nonfinite:
        raise ValueError(f"{where} must be finite, got {value}")
    if spec.minimum is not None and value < spec.minimum:
        raise ValueError(f"{where} = {value} is below its minimum {spec.minimum:g} {spec.unit}".rstrip())
    if spec.maximum is not None and value > spec.maximum:
        raise ValueError(f"{where} = {value} is above its maximum {spec.maximum:g} {spec.unit}".rstrip())


def check_value(spec: ParameterSpec, value: Any) -> None:
    """Raise ValueError naming the reason if `value` is outside what `spec` declares: range, finite,
    choices, and for arrays the length and every element (rclpy itself checks only scalar ranges)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        _check_number(spec, value, spec.name)
    if spec.choices and value not in spec.choices and not (
            spec.or_stage_file and isinstance(value, str) and value.endswith((".yaml", ".yml"))):
        alternative = " or a stage YAML file (.yaml/.yml)" if spec.or_stage_file else ""
        raise ValueError(f"{spec.name} must be one of {', '.join(spec.choices)}{alternative}, got {value!r}")
    if spec.is_array:
        values = list(value) if isinstance(value, (list, tuple)) or hasattr(value, "__len__") else [value]
        low, high = spec.length_limits
        if not low <= len(values) <= high:
            wanted = f"{low}" if low == high else f"{low} to {high}"
            raise ValueError(f"{spec.name} needs {wanted} elements, got {len(values)}")
        for index, element in enumerate(values):
            if isinstance(element, (int, float)) and not isinstance(element, bool):
                _check_number(spec, element, f"{spec.name}[{index}]")
