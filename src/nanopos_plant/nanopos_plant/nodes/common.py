"""Conventions every nanopos node follows (ARCHITECTURE.md "Parameters", issue 2 item 5).

- Parameters are declared from a table of `ParameterSpec` (description, unit, range, read-only
  where structural), usually derived from a kernel's frozen params dataclass.
- One validating on-set callback: the proposed values of *all* parameters in the request are
  merged with the current ones and handed to the node's `validate_parameters`, which builds the
  kernel's params (raising ValueError with a reason) and may check the closed loop. A rejection
  leaves every old value in force; an acceptance is queued and applied by `apply_pending` at the
  next frame boundary, so nothing is half-applied.
- `use_sim_time` defaults to true (the stage publishes /clock); stamps are k / fs anyway.
- Status (ok / warn / error with the reason) goes to /diagnostics about once per second of wall
  time, whatever the simulated clock does.
- `run_node` spins with clean exit on SIGINT/SIGTERM.
"""
from __future__ import annotations

import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import rclpy
import rclpy.utilities
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from nanopos_plant.nodes import startup
from nanopos_plant.parameter_spec import (  # re-exported: the ROS-free part of the parameter conventions
    DEFAULT_MAX_LENGTH,
    YAML_BOOL_WORDS,
    ParameterSpec,
    check_value,
    params_from_values,
    specs_from_dataclass,
)

__all__ = [
    "DEFAULT_MAX_LENGTH", "STATUS_ERROR", "STATUS_OK", "STATUS_WARN", "YAML_BOOL_WORDS", "NanoposNode",
    "ParameterSpec", "check_value", "parameter_descriptor", "params_from_values", "run_node", "run_node_loop",
    "specs_from_dataclass",
]

STATUS_OK = 0
STATUS_WARN = 1
STATUS_ERROR = 2
_LEVEL_BYTES = {STATUS_OK: DiagnosticStatus.OK, STATUS_WARN: DiagnosticStatus.WARN,
                STATUS_ERROR: DiagnosticStatus.ERROR}


def parameter_descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The rcl_interfaces descriptor of `spec` (type, description, read-only, ranges, constraints)."""
    descriptor = ParameterDescriptor(
        name=spec.name, description=spec.description_text(), read_only=spec.read_only,
        additional_constraints=spec.constraints_text(),
    )
    ranged = spec.minimum is not None and spec.maximum is not None
    if isinstance(spec.default, bool):
        descriptor.type = ParameterType.PARAMETER_BOOL
    elif isinstance(spec.default, int):
        descriptor.type = ParameterType.PARAMETER_INTEGER
    elif isinstance(spec.default, float):
        descriptor.type = ParameterType.PARAMETER_DOUBLE
    elif isinstance(spec.default, str):
        descriptor.type = ParameterType.PARAMETER_STRING
    elif spec.is_array:
        descriptor.type = _array_type(spec.default)
    # rcl_interfaces: the ranges apply to integer / double parameters and to the elements of
    # integer / double arrays (rclcpp checks both; rclpy only scalars, check_value the rest)
    if ranged and descriptor.type in (ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_INTEGER_ARRAY):
        descriptor.integer_range = [IntegerRange(
            from_value=int(spec.minimum), to_value=int(spec.maximum), step=1)]  # type: ignore[arg-type]
    elif ranged and descriptor.type in (ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_DOUBLE_ARRAY):
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(spec.minimum), to_value=float(spec.maximum), step=0.0)]  # type: ignore[arg-type]
    return descriptor


def _array_type(values: Sequence[Any]) -> int:
    if values and all(isinstance(v, str) for v in values):
        return ParameterType.PARAMETER_STRING_ARRAY
    if values and all(isinstance(v, bool) for v in values):
        return ParameterType.PARAMETER_BOOL_ARRAY
    if values and all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return ParameterType.PARAMETER_INTEGER_ARRAY
    return ParameterType.PARAMETER_DOUBLE_ARRAY




def _python_value(value: Any) -> Any:
    """A parameter value as plain Python (rclpy hands arrays over as array.array or numpy)."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        return value
    return list(value)


class NanoposNode(Node):
    """Base of every nanopos node: declared parameters, atomic validation, diagnostics."""

    def __init__(self, node_name: str, specs: Sequence[ParameterSpec], **kwargs: Any) -> None:
        overrides = list(kwargs.pop("parameter_overrides", []))
        super().__init__(node_name, parameter_overrides=overrides, **kwargs)
        # ROS' default is false; nanopos nodes run on the stage's simulated clock unless the
        # command line or a parameter file says otherwise.
        given = getattr(self, "_parameter_overrides", {})
        if "use_sim_time" not in given and not any(p.name == "use_sim_time" for p in overrides):
            self.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, True)])
        self._specs: dict[str, ParameterSpec] = {}
        self.declare_specs(specs)
        self._lock = threading.Lock()
        self._pending: dict[str, Any] | None = None
        self._status = (STATUS_OK, "running")
        self._status_values: dict[str, str] = {}
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._diagnostics_timer = self.create_timer(
            1.0, self.publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))

    # -- parameters ---------------------------------------------------------------------
    def declare_specs(self, specs: Sequence[ParameterSpec]) -> None:
        """Declare parameters (also after construction, e.g. defaults that depend on a preset chosen
        by an earlier, read-only parameter; call `validate_parameters` afterwards).

        Values given at start-up (--params-file, -p) are checked like a live change (range, finite,
        array length and elements): a bad one raises ValueError naming it, and the node does not start."""
        for spec in specs:
            if spec.name in self._specs:
                raise ValueError(f"parameter {spec.name} is declared twice")
            self._coerce_override(spec)
            self.declare_parameter(spec.name, spec.default, parameter_descriptor(spec))
            self._specs[spec.name] = spec
            check_value(spec, _python_value(self.get_parameter(spec.name).value))
        self._in_force = self.parameter_values()

    def _coerce_override(self, spec: ParameterSpec) -> None:
        """A string parameter handed a YAML boolean by rcl (`-p axis:=y`: YAML 1.1 reads y as true)."""
        overrides = getattr(self, "_parameter_overrides", {})
        given = overrides.get(spec.name)
        if not isinstance(spec.default, str) or given is None or given.type_ != Parameter.Type.BOOL:
            return
        if given.value and spec.true_text:
            self.get_logger().info(f"{spec.name}: rcl read the YAML boolean true (an unquoted y, yes, on or "
                                   f"true); taken as '{spec.true_text}'")
            overrides[spec.name] = Parameter(spec.name, Parameter.Type.STRING, spec.true_text)
            return
        raise ValueError(f"{spec.name} is a string but was given the YAML boolean {str(given.value).lower()} "
                         f"(unquoted {'/'.join(YAML_BOOL_WORDS[:6])}... are booleans in YAML 1.1): quote "
                         f"it, e.g. -p \"{spec.name}:='n'\" or {spec.name}: 'n' in a params file")

    def parameter_values(self) -> dict[str, Any]:
        """Current values of this node's declared parameters (the specs)."""
        return {name: _python_value(self.get_parameter(name).value) for name in self._specs}

    def validate_parameters(self, values: Mapping[str, Any]) -> None:
        """Raise ValueError with a reason if `values` (all parameters, merged) are not acceptable.

        Subclasses build their kernel params here (and check the closed loop where they can).
        """

    def apply_parameters(self, values: Mapping[str, Any]) -> None:
        """Apply accepted values to the kernels; called at a frame boundary by `apply_pending`."""

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        merged = self.parameter_values()
        for parameter in parameters:
            if parameter.name not in self._specs:
                continue  # use_sim_time and the like are rclpy's business
            spec = self._specs[parameter.name]
            value = _python_value(parameter.value)
            if isinstance(spec.default, float) and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            try:
                check_value(spec, value)
            except ValueError as error:
                return SetParametersResult(successful=False, reason=str(error))
            merged[parameter.name] = value
        if not any(p.name in self._specs for p in parameters):
            return SetParametersResult(successful=True)
        try:
            # builds the kernels' new configuration: whatever would fail when applying it fails here
            self.validate_parameters(merged)
        except ValueError as error:
            self.get_logger().warning(f"rejected parameter change: {error}")
            return SetParametersResult(successful=False, reason=str(error))
        except Exception as error:  # noqa: BLE001 - a kernel's arithmetic failing on legal values
            reason = f"{', '.join(p.name for p in parameters)}: the new values cannot be built " \
                     f"({type(error).__name__}: {error})"
            self.get_logger().error(f"rejected parameter change: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        with self._lock:
            self._pending = merged
        return SetParametersResult(successful=True)

    def apply_pending(self) -> bool:
        """Apply a queued accepted change (call at frame boundaries); True if one was applied.

        Should applying it still fail (validate_parameters builds the new configuration, so it
        should not), the node logs the error, reports it on /diagnostics and sets the parameters
        back to the values in force before, so the node keeps running on a consistent state."""
        with self._lock:
            pending, self._pending = self._pending, None
        if pending is None:
            return False
        before = self._in_force
        try:
            self.apply_parameters(pending)
        except Exception as error:  # noqa: BLE001 - the node must outlive a failed change
            changed = [name for name in pending if before.get(name) != pending[name]]
            message = (f"parameter change {', '.join(changed)} failed to apply ({type(error).__name__}: {error}); "
                       "set back to the values in force")
            self.get_logger().error(message)
            self.set_status(STATUS_ERROR, message)
            restore = [Parameter(name, value=before[name]) for name in changed if name in before]
            if restore:  # validated and queued again like any change: applied at the next boundary
                self.set_parameters_atomically(restore)
            return False
        self._in_force = pending
        return True

    # -- status ---------------------------------------------------------------------------
    def set_status(self, level: int, message: str, values: Mapping[str, Any] | None = None) -> None:
        """Set the status reported on /diagnostics (STATUS_OK / STATUS_WARN / STATUS_ERROR)."""
        self._status = (level, message)
        if values is not None:
            self._status_values = {k: str(v) for k, v in values.items()}

    @property
    def status(self) -> tuple[int, str]:
        return self._status

    def publish_diagnostics(self) -> None:
        level, message = self._status
        status = DiagnosticStatus(
            level=_LEVEL_BYTES[level], name=self.get_fully_qualified_name(), message=message,
            hardware_id="nanopos-sim",
            values=[KeyValue(key=k, value=v) for k, v in self._status_values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics.publish(array)


def run_node(factory: Callable[..., Node], args: list[str] | None = None) -> int:
    """Create the node, spin it until SIGINT/SIGTERM, and shut down cleanly."""

    def spin(node: Any, executor: Any) -> int:
        executor.spin()
        return 0

    return run_node_loop(factory, spin, args)


def run_node_loop(factory: Callable[[], Any], body: Callable[[Any, Any], int],
                  args: list[str] | None = None, executor_factory: Callable[[], Any] = SingleThreadedExecutor) -> int:
    """Like `run_node`, but `body(node, executor)` drives the node (e.g. a lockstep loop built on
    `executor.spin_once(timeout_sec=…)`) and returns the exit code; clean exit on SIGINT/SIGTERM.
    `executor_factory` picks the executor (the recorder uses rclpy's EventsExecutor).

    The first SIGINT/SIGTERM at any moment ends the process with code 0 (nanopos_plant.nodes.startup:
    during imports at once, from here on through KeyboardInterrupt and the cleanup below). DDS
    discovery stays on this host unless ROS_AUTOMATIC_DISCOVERY_RANGE says otherwise."""
    startup.keep_discovery_local()  # before rclpy.init: rmw reads it when the context is created
    node = None
    executor = None
    code = 0
    try:
        startup.enter_node_phase()  # inside the try: a signal from here on is caught below
        rclpy.init(args=args if args is not None else sys.argv)
        node = factory()
        with startup.signals_deferred():  # a signal mid-constructor left a half-built executor whose
            executor = executor_factory()  # __del__ printed an AttributeError traceback (_sigint_gc)
            executor.add_node(node)
        code = body(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as error:  # a bad parameter file or value at start-up: one line, exit 1
        print(f"error: {error}", file=sys.stderr)
        code = 1
    except Exception:
        if rclpy.ok() and not startup.signal_received():
            raise
        # SIGINT/SIGTERM interrupted rclpy (or shut the context down) while the body was publishing
    finally:
        startup.enter_closing_phase()
        # The executor first: a wait it left suspended (drain's wait_for_ready_callbacks) holds the
        # node's entities in use; destroying the node under it crashed the stage now and then on
        # SIGINT (SIGSEGV in Publisher.destroy).
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        _shutdown_context()
    startup.exit_now_if_node_executable(code)
    return code


def _shutdown_context() -> None:
    """rclpy.shutdown, which also destroys nodes still registered with the context: a node whose
    constructor a signal interrupted is half built and may fail to destroy — expected then."""
    try:
        if rclpy.ok():
            rclpy.shutdown()
        # the DDS participant goes now (peers see it leave), not at the interpreter's exit
        rclpy.utilities.get_default_context().destroy()
    except Exception:
        if not startup.signal_received():
            raise
