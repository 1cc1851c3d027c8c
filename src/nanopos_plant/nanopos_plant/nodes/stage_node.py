"""The stage node: a simulated piezo stage with its instrumentation (SimulatedStage kernel).

Run alone (`nanopos run nanopos_plant stage`) it owns the loop of the distributed mode: for every
sample k it publishes y_k (a 1-sample frame on /<axis>/lockstep/measurement), waits for u_k from
the controller process(es) on /<axis>/lockstep/actuation, advances the stage, and every
`frame_size` samples publishes its frame, /clock and the loop statistics, and applies pending
parameter changes and stage events. Per sample it waits on the lockstep topic alone
(nanopos_plant.nodes.lockstep); parameter services and stage event requests are answered every
20 ms of wall time at a frame boundary, and whenever no u_k has come for 10 ms. The lockstep is
pipelined: while the controllers compute u_k the stage prepares the part of its advance that does
not need u_k, and it publishes y_{k+1} before its state update (SimulatedStage.prepare_advance,
advance(u, emit)); frame-boundary samples and samples with a fault or the safe state on take the
one-call path. The lockstep starts once the controllers are matched and the node(s) publishing the
reference (the trajectory) are seen reading /clock, or after `reference_wait_s` without. In the composed mode
the loop node (nanopos_bringup) creates this same node in its process and steps the kernel itself.

Safe state. The actuator command is ramped to 0 V at `safe_ramp_rate_v_per_s` and held there; the
loop statistics (`safe_state`, `watchdog_trips`), /diagnostics (ERROR with the reason and what the
stage waits for), the log and /<axis>/stage_events say so. The safe state has causes, each engaged
and released on its own; it lasts while any is on:
- watchdog (distributed mode): no u_k within `actuation_timeout_s` (a controller died or stalled),
  whatever else is on. The stage ramps to 0 V on its own, then holds: it stops stepping (time
  stands still at sample K), publishes the stage event `hold` (what it waits for), and offers y_K
  as a resync sample (below) every 0.5 s. When the controllers answer it, the lockstep resumes at K;
- non-finite data: a NaN or Inf in a measurement, a reference or a u_k is rejected (counted in
  `rejected_samples`; the controllers get the last finite value instead). The loop runs on at 0 V
  and leaves the safe state after the first whole frame with finite data;
- the event `safe_state`: the stage holds at 0 V until the event `fault_clear`, whatever else
  happens (a watchdog trip and recovery meanwhile included).
Leaving the safe state, the command goes from 0 V to the controllers' output without a step (it
follows their output, less the gap at the release, which shrinks to 0 at the same rate: SafeOutput),
and the control laws restart from rest (reset) first: in the composed mode by
`on_recover`, in the distributed mode by a resync. A resync y_k carries a marker in
header.frame_id, new per resync; a controller taking one restarts its law from rest, answers from
sample k on whatever sample it was at, and echoes the marker in its u_k's header.frame_id (the
holding stage takes only such an answer). The lockstep's first y_k is a resync too, so a
restarted controller or stage rejoins a running loop (docs/DESIGN.md, "Rejoining a running loop").
Stage events and parameter changes apply at the frame boundaries (frames stay on the grid of
`frame_size` samples also after a hold that ended off it: the frame around the hold is published
in two parts) and while the stage holds. Until the first u_k and while it holds, the stage's
diagnostics are WARN or ERROR with what it waits for, never OK.

Faults and events (service /<axis>/request_stage_event, or the `scheduled_events` parameter; an
event takes effect at the next frame boundary, the reply names that sample):
  payload_on, payload_off     attach / remove the payload (Tables 5.1, 6.1)
  input_disturbance VALUE     constant d_u of VALUE V (0 clears)
  output_disturbance VALUE    constant d_w of VALUE m (0 clears)
  fault_sensor_nan            the displacement sensor reads NaN (rejected: safe state)
  fault_sensor_stuck          the displacement sensor holds its present reading
  saturate VALUE              the actuator command saturates at +-VALUE V (u_a scale) before the
                              DAC (a DAC whose range shrank); counted as DAC saturations
  safe_state                  enter the safe state
  fault_clear                 clear the sensor faults and `saturate`, leave the safe state
A stuck sensor is detected, whatever its cause: when the displacement reading stays exactly
constant for `stuck_window_s` while the applied voltage moves by more than `stuck_voltage_span_v`,
the node warns (diagnostics WARN, log, stage event `sensor_stuck`).

Topics (axis namespace, see topics.py):
  publishes  /<axis>/measurement         nanopos_msgs/StageMeasurementFrame, every frame_size samples
             /clock                      rosgraph_msgs/Clock, t = k / fs
             /<axis>/loop_statistics     nanopos_msgs/LoopStatistics, once per frame
             /<axis>/stage_events        nanopos_msgs/StageEvent
             /<axis>/lockstep/measurement  1-sample StageMeasurementFrame (distributed mode)
             /diagnostics                status once per second
  subscribes /<axis>/lockstep/actuation    1-sample ActuationFrame (distributed mode); u_k for a
                                           sample already done (stale, a repeat) or not yet asked
                                           for (ahead) is dropped and counted (diagnostics values)
             /<axis>/controller_law        nanopos_msgs/ControllerLaw (distributed mode, latched): the
                                           laws of the controllers, for the plant-change gate
Service:     /<axis>/request_stage_event nanopos_msgs/RequestStageEvent (events above)
Parameters:  `base_specs()` and `preset_specs()` below; `nanopos param describe /stage` lists them
             with units and ranges. `preset` is a thesis preset name or the path of a stage YAML
             file (nanopos_plant.models.stage_file; a hysteresis the file declares is on by
             default, `hysteresis_set: file`). preset, sample_rate_hz, frame_size, seed,
             amplifier_limit_v, computational_delay, lockstep_sources, reference_wait_s, scheduled_events and axis
             are read-only (structural). `scheduled_events` entries are "AT_S:EVENT[:VALUE]"
             (e.g. "0.1:payload_off"): applied at the boundary of the frame that contains t = AT_S.
Plant-change gate (issue 20 item 3): a change of filter_order, filter_cutoff_hz, the shunt or
payload_on (parameter or payload event) is closed with the control laws the stage serves and rejected
when the loop would be unstable, naming the closed-loop pole; the old value stays. In the composed
mode the loop registers the check (it knows the laws); in the distributed mode the stage checks
against the laws the controllers announce on /<axis>/controller_law (nanopos_control.analysis.
stage_gate, imported when a law is heard: nanopos_plant itself does not depend on nanopos_control).
A law with no LTI form, or whose controller has check_stability off, is not checked against (warned).
No path is opened and nothing is executed from a message or service request: the stage file comes
from the `preset` parameter only, and events are names checked against the list above.

The node is the ROS side; what it does per sample lives in kernels without ROS (issue 22 item 3):
nanopos_plant.guarded_stage (GuardedStage: faults, rejections, the command limit),
nanopos_plant.safe_output (SafeOutput, the safe-state causes), nanopos_plant.stuck_sensor
(StuckSensorDetector), nanopos_plant.stage_events (EVENTS, `scheduled_events`),
nanopos_plant.stage_parameters (parameter values -> StageConfig, the parameter groups) and
nanopos_plant.lockstep_protocol (the resync marker, ActuationInbox); the declarations are in
nanopos_plant.nodes.stage_specs, the loop statistics in nanopos_plant.nodes.loop_statistics.
"""
from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import rclpy
from numpy.typing import NDArray
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from nanopos_msgs.msg import ActuationFrame, ControllerLaw, LoopStatistics, StageEvent, StageMeasurementFrame
from nanopos_msgs.srv import RequestStageEvent
from nanopos_plant.guarded_stage import GuardedStage, finite_sample
from nanopos_plant.lockstep_protocol import (
    FIRST_REPUBLISH_S,
    HOLD_REPUBLISH_S,
    LOCKSTEP_POLL_S,
    ActuationInbox,
    resync_marker,
)
from nanopos_plant.models.disturbances import ConstantDisturbance
from nanopos_plant.models.presets import StagePreset
from nanopos_plant.models.samples import StageSample
from nanopos_plant.models.signal_chain import StageConfig
from nanopos_plant.models.stage import SimulatedStage
from nanopos_plant.models.stage_file import resolve_stage
from nanopos_plant.nodes import frames, topics
from nanopos_plant.nodes.common import STATUS_ERROR, STATUS_OK, STATUS_WARN, NanoposNode, run_node_loop
from nanopos_plant.nodes.lockstep import (
    DELIVERY_TIMEOUT_S,
    DRAIN_PERIOD_S,
    LockstepCallbackGroup,
    LockstepWait,
    drain,
)
from nanopos_plant.nodes.loop_statistics import LoopStatisticsTracker
from nanopos_plant.nodes.stage_specs import base_specs, preset_specs
from nanopos_plant.safe_output import CAUSE_DATA, CAUSE_EVENT, CAUSE_WATCHDOG, SafeOutput
from nanopos_plant.stage_events import check_event, parse_scheduled_events
from nanopos_plant.stage_parameters import (
    DYNAMIC_PARAMETERS,
    PLANT_PARAMETERS,
    REQUIREMENT_PARAMETERS,
    PlantChangeCheck,
    input_nonlinearities,
    one_line,
    shunt_config,
    stage_config,
)
from nanopos_plant.stuck_sensor import StuckSensorDetector


class StageNode(NanoposNode):
    """The simulated stage (see the module docstring for topics, service and parameters)."""

    def __init__(self, node_name: str = "stage", mode: str = "distributed", **kwargs: Any) -> None:
        # before anything can fail: rclpy's context clean-up calls destroy_node on a node whose
        # __init__ raised
        self._lockstep_wait: LockstepWait | None = None
        # plant-change gate: checks a loop registers (validate_parameters calls them), and the laws
        # heard on /<axis>/controller_law in the distributed mode (node name -> its ControllerLaw)
        self.plant_checks: list[PlantChangeCheck] = []
        self._heard_laws: dict[str, Any] = {}
        super().__init__(node_name, base_specs(), **kwargs)
        preset_text = str(self.get_parameter("preset").value)
        try:
            self.definition = resolve_stage(preset_text)
        except ValueError as error:
            raise ValueError(f"preset: {one_line(error)}") from None
        self.declare_specs(preset_specs(self.definition))
        values = self.parameter_values()
        self.validate_parameters(values)
        self._applied = dict(values)
        self.sample_rate_hz = float(values["sample_rate_hz"])
        self.frame_size = int(values["frame_size"])
        self.axis = str(values["axis"])
        self._schedule = parse_scheduled_events(values["scheduled_events"], self.sample_rate_hz, self.frame_size)
        cfg = stage_config(values, self.definition.preset)
        self.safe = SafeOutput(float(values["safe_ramp_rate_v_per_s"]), 1.0 / self.sample_rate_hz)
        self.kernel = SimulatedStage(cfg, self.sample_rate_hz, int(values["seed"]),
                                     input_nonlinearities(values, cfg.active_model().dc_gain(),
                                                          self.definition.hysteresis))
        self.guard = GuardedStage(self.kernel, self.safe, self._on_reject)
        self.stage = self.guard  # what a loop steps (GuardedStage.loop_stage() picks per frame)
        self.statistics = LoopStatisticsTracker(mode)
        self.stuck = StuckSensorDetector(round(float(values["stuck_window_s"]) * self.sample_rate_hz),
                                         float(values["stuck_voltage_span_v"]))
        # called when the loop leaves the safe state (the composed loop resets its laws here)
        self.on_recover: list[Callable[[], None]] = []
        self._events: list[tuple[str, float]] = []
        self._phase = f"{self.definition.preset.name} at {self.sample_rate_hz:g} Hz, ready"
        self._was_releasing = False
        axis = self.axis
        self._measurement_pub = self.create_publisher(
            StageMeasurementFrame, topics.node_topic(axis, topics.MEASUREMENT), topics.frame_qos())
        self._clock_pub = self.create_publisher(Clock, topics.CLOCK, topics.clock_qos())
        self._statistics_pub = self.create_publisher(
            LoopStatistics, topics.node_topic(axis, topics.LOOP_STATISTICS), topics.statistics_qos())
        self._events_pub = self.create_publisher(
            StageEvent, topics.node_topic(axis, topics.STAGE_EVENTS), topics.events_qos())
        self.create_service(RequestStageEvent, topics.node_topic(axis, topics.REQUEST_STAGE_EVENT),
                            self._on_event_request)
        self._lockstep_pub: Any = None
        # the u_k of the distributed lockstep (lockstep_sources, as applied)
        self.inbox = ActuationInbox(int(values["lockstep_sources"]), self.kernel)
        # the y_k the lockstep (re)starts with carries a resync marker in header.frame_id, new per
        # (re)start: the controllers restart their laws from rest and answer from that sample on
        self._session = f"{os.getpid():x}.{time.time_ns():x}"
        self._resyncs = 0
        self._resync_due = True  # the next y_k published is a resync (the first one is)
        self._resync_msg: StageMeasurementFrame | None = None
        self._waiting_for = ""  # what the stage waits for (diagnostics, stage events), "" when running
        self._frame_start_wall = time.perf_counter()
        self._published_k = -1  # the pipelined advance published y_k of this sample already
        self._pipelined = 0  # y_k+1 published from the advance (pipelined; counted for the log)
        if mode == "distributed":  # the controllers run elsewhere: check against the laws they announce
            self.create_subscription(ControllerLaw, topics.node_topic(axis, topics.CONTROLLER_LAW), self._on_law,
                                     topics.controller_law_qos())
            self.plant_checks.append(self._check_heard_laws)
        self._update_status()
        axis_namespace = self.full_topic(topics.MEASUREMENT).rpartition("/")[0]
        self.get_logger().info(f"stage ready: preset {self.definition.preset.name}, fs {self.sample_rate_hz:g} Hz, "
                               f"frame_size {self.frame_size}, topics {axis_namespace}/..."
                               + (f", {len(self._schedule)} scheduled events" if self._schedule else ""))

    # -- parameters -------------------------------------------------------------------------
    def validate_parameters(self, values: Mapping[str, Any]) -> None:
        cfg = stage_config(values, self.definition.preset)
        input_nonlinearities(values, cfg.active_model().dc_gain(), self.definition.hysteresis)
        if self.plant_checks and hasattr(self, "_applied"):  # not at start-up: the laws set the stage then
            self._gate(cfg, values)

    def _gate(self, cfg: StageConfig, values: Mapping[str, Any]) -> None:
        """The plant-change gate: raise ValueError when a check finds the loop with `cfg` unstable."""
        current = self.parameter_values()
        changed = {name: values[name] for name in PLANT_PARAMETERS if values[name] != current[name]}
        if not changed:
            return
        for check in self.plant_checks:
            try:
                reason, warning = check(self.definition.preset, cfg, changed)
            except Exception as error:  # a failing analysis must not take the parameter service down
                reason, warning = None, f"the stability check failed ({one_line(error)})"
            if reason is not None:
                raise ValueError(reason)
            if warning is not None:
                self.get_logger().warning(f"{', '.join(f'{n} {v}' for n, v in changed.items())} accepted, but "
                                          f"{warning}")

    def _on_law(self, msg: ControllerLaw) -> None:
        """A controller announced its law (distributed mode): keep it for the plant-change gate (read
        when a change comes: the analysis is not imported on the stage's start-up path)."""
        self._heard_laws[str(msg.node)] = msg
        self.get_logger().info(f"plant-change gate: {msg.node} runs {msg.law}"
                               + ("" if msg.has_lti else f" (no LTI form: {msg.note})"))

    def full_topic(self, name: str) -> str:
        """The resolved name of this stage's topic `name` (its namespace, remappings), for messages."""
        return self.resolve_topic_name(topics.node_topic(self.axis, name))

    def _check_heard_laws(self, preset: StagePreset, cfg: StageConfig,
                          changed: Mapping[str, Any]) -> tuple[str | None, str | None]:
        """The distributed mode's plant-change check: the laws heard on /<axis>/controller_law."""
        # only the controllers still running: a law whose node has gone (a controller restarted
        # under another name) would otherwise be summed with its successor
        topic = self.full_topic(topics.CONTROLLER_LAW)
        running = {f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                   for info in self.get_publishers_info_by_topic(topic)}
        heard = {node: msg for node, msg in self._heard_laws.items() if node in running}
        gone = sorted(set(self._heard_laws) - set(heard))
        left_out = f"left out {', '.join(gone)} (no longer publishing {topic})" if gone else None
        if not heard:  # no running controller announced its law: no loop to close (yet)
            return None, left_out
        try:
            from nanopos_control.analysis.stage_gate import description_from_fields, stage_change_verdict
        except ImportError:  # nanopos_plant does not depend on nanopos_control: without it, say so
            return None, f"nanopos_control is not installed: could not be checked against {', '.join(heard)}"
        laws, unknown = [], []
        for node, msg in heard.items():
            try:
                laws.append(description_from_fields(msg))
            except ValueError as error:
                unknown.append(f"{node} ({error})")
        notes = [f"could not be checked against {'; '.join(unknown)}" if unknown else None, left_out]
        reason = None
        if laws:
            verdict = stage_change_verdict(preset, cfg, laws, changed)
            reason = verdict.reason
            notes.insert(0, verdict.warning)
        warnings = [note for note in notes if note]
        return reason, "; ".join(warnings) or None

    def apply_parameters(self, values: Mapping[str, Any]) -> None:
        old, new = self._applied, dict(values)
        changed = [name for name in DYNAMIC_PARAMETERS if old[name] != new[name]]
        stage = self.kernel
        if "filter_order" in changed or "filter_cutoff_hz" in changed:
            stage.set_filter(int(new["filter_order"]), float(new["filter_cutoff_hz"]))
        if "sensor_noise_density" in changed:
            stage.set_sensor_noise_density(float(new["sensor_noise_density"]))
        if "shunt_inductance_h" in changed or "shunt_resistance_ohm" in changed:
            stage.set_shunt(shunt_config(new))
        if "payload_on" in changed:
            stage.set_payload(bool(new["payload_on"]))
            self.publish_event("payload_on" if new["payload_on"] else "payload_off", 1.0, "parameter payload_on")
        if any(name.startswith(("hysteresis", "creep")) for name in changed):
            stage.set_input_nonlinearities(input_nonlinearities(new, stage.model.dc_gain(),
                                                                self.definition.hysteresis))
        self.safe.ramp_step = float(new["safe_ramp_rate_v_per_s"]) / self.sample_rate_hz
        self.stuck.window = max(1, round(float(new["stuck_window_s"]) * self.sample_rate_hz))
        self.stuck.voltage_span_v = float(new["stuck_voltage_span_v"])
        self.inbox.sources = int(new["lockstep_sources"])
        self._applied = new
        if changed:
            self.get_logger().info(f"applied at sample {stage.k}: " + ", ".join(f"{n}={new[n]}" for n in changed))

    def require(self, requirements: Mapping[str, Any]) -> None:
        """Set the stage parameters a control law relies on (its stage_requirements()); raises
        ValueError with the stage's reason when they are rejected. Applied at the next boundary."""
        params = []
        for key, value in requirements.items():
            if key not in REQUIREMENT_PARAMETERS:
                raise ValueError(f"unknown stage requirement {key!r}; known: {', '.join(REQUIREMENT_PARAMETERS)}")
            spec_default = self._specs[key].default
            value = bool(value) if isinstance(spec_default, bool) else type(spec_default)(value)
            if self.get_parameter(key).value != value:
                params.append(Parameter(key, value=value))
        if params:
            result = self.set_parameters_atomically(params)
            if not result.successful:
                raise ValueError(result.reason)

    # -- status -----------------------------------------------------------------------------
    def _update_status(self) -> None:
        """Diagnostics: ERROR in the safe state, WARN while a fault is on or detected, else OK."""
        values = {"sample": self.kernel.k, "rejected_samples": self.guard.rejected_samples,
                  "watchdog_trips": self.statistics.watchdog_trips, "limited_samples": self.guard.limited_samples,
                  "stale_actuation": self.inbox.stale, "early_actuation": self.inbox.early,
                  "rejected_actuation": self.inbox.rejected}
        waiting = f"; waiting for {self._waiting_for}" if self._waiting_for else ""
        if self.safe.active:
            self.set_status(STATUS_ERROR, f"safe state since sample {self.safe.since}: {self.safe.reason}{waiting}",
                            values)
            return
        warnings = [f"waiting for {self._waiting_for}"] if self._waiting_for else []
        if self.stuck.stuck:
            warnings.append(f"displacement sensor stuck at {self.stuck.value:.6g} m while the applied voltage "
                            f"moved {self.stuck.span:.3g} V")
        if self.guard.sensor_fault:
            warnings.append(f"sensor fault injected: {self.guard.sensor_fault}")
        if self.guard.command_limit is not None:
            warnings.append(f"actuator command saturated at +-{self.guard.command_limit:g} V (saturate event)")
        if self.safe.releasing:
            warnings.append("ramping back from the safe state")
        if warnings:
            self.set_status(STATUS_WARN, "; ".join(warnings), values)
        else:
            self.set_status(STATUS_OK, self._phase, values)

    def _set_phase(self, text: str) -> None:
        self._phase = text
        self._update_status()

    def _set_waiting(self, text: str) -> None:
        """What the stage waits for ('' : nothing, running): never OK while it waits (issue 26 item 1)."""
        if text != self._waiting_for:
            self._waiting_for = text
            self._update_status()

    # -- events -------------------------------------------------------------------------------
    def _next_boundary(self) -> int:
        n = self.frame_size
        return -(-self.kernel.k // n) * n

    def _on_event_request(self, request: RequestStageEvent.Request,
                          response: RequestStageEvent.Response) -> RequestStageEvent.Response:
        response.sample = int(self._next_boundary())
        event, value = str(request.event), float(request.value)
        try:
            check_event(event, value)
        except ValueError as error:
            response.accepted, response.message = False, str(error)
            return response
        if event == "payload_on" and self.kernel.config.payload_model is None:
            response.accepted = False
            response.message = f"preset {self.definition.preset.name} has no payload model"
            return response
        if event in ("payload_on", "payload_off"):  # the plant-change gate, at the request already
            try:
                self.validate_parameters({**self.parameter_values(), "payload_on": event == "payload_on"})
            except ValueError as error:
                response.accepted, response.message = False, f"{event} rejected: {error}"
                self.get_logger().warning(response.message)
                return response
        self._events.append((event, value))
        response.accepted, response.message = True, f"{event} at sample {response.sample}"
        return response

    def publish_event(self, event: str, value: float, detail: str) -> None:
        msg = StageEvent(sample=int(self.kernel.k), event=event, value=float(value), detail=detail)
        msg.header.stamp = frames.stamp(self.kernel.k, self.sample_rate_hz)
        self._events_pub.publish(msg)

    def _queue_scheduled(self) -> None:
        k = self.kernel.k
        while self._schedule and self._schedule[0].sample <= k:
            item = self._schedule.pop(0)
            self._events.append((item.event, item.value))
            self.get_logger().info(f"scheduled event {item.entry} at sample {k}")

    def _apply_events(self) -> None:
        events, self._events = self._events, []
        k = self.kernel.k
        guard = self.guard
        for event, value in events:
            if event in ("payload_on", "payload_off"):
                result = self.set_parameters_atomically([Parameter("payload_on", value=event == "payload_on")])
                if not result.successful:
                    self.get_logger().error(f"{event} rejected: {result.reason}")
                    self.publish_event(f"{event}_rejected", 0.0, result.reason)  # a scheduled one, e.g.
                continue  # applied by apply_pending at this boundary, published by apply_parameters
            if event == "input_disturbance":
                self.kernel.set_input_disturbance(ConstantDisturbance(value, k) if value else None)
            elif event == "output_disturbance":
                self.kernel.set_output_disturbance(ConstantDisturbance(value, k) if value else None)
            elif event == "safe_state":
                self.enter_safe_state("requested by a stage event", CAUSE_EVENT)
            elif event == "fault_sensor_nan":
                guard.set_sensor_fault("nan")
            elif event == "fault_sensor_stuck":
                guard.set_sensor_fault("stuck")
            elif event == "saturate":
                guard.command_limit = float(value)
            elif event == "fault_clear":
                guard.set_sensor_fault("")
                guard.command_limit = None
                # the event and data causes; a watchdog trip ends when the controllers answer again
                self.leave_safe_state("fault cleared", (CAUSE_EVENT, CAUSE_DATA))
            self.get_logger().info(f"stage event {event} ({value:g}) at sample {k}")
            self.publish_event(event, value, "requested")
        if events:
            self._update_status()

    def _on_reject(self, reason: str) -> None:
        if not self.safe.active:
            self.enter_safe_state(f"{reason} (rejected)", CAUSE_DATA)

    def enter_safe_state(self, reason: str, cause: str = CAUSE_EVENT) -> None:
        """Add `cause` to the safe state (nothing if that cause is on already)."""
        if not self.safe.engage(reason, cause, self.kernel.k):
            return
        if cause != CAUSE_EVENT:
            self.statistics.watchdog_trips += 1
        message = f"safe state at sample {self.kernel.k}: {reason}; ramping the actuator command to 0 V"
        self.get_logger().error(message)
        self._update_status()
        self.publish_event("safe_state", 0.0, reason)

    def leave_safe_state(self, why: str, causes: Sequence[str] | None = None) -> None:
        """Release `causes` of the safe state (None: all); when none is left the command returns
        to the controllers' output (SafeOutput, bumpless), and (distributed mode) the next y_k resyncs the controllers:
        their laws restart from rest, as the composed loop's do (`on_recover`)."""
        if not self.safe.active:
            return
        reason = self.safe.reason
        ended = False
        for cause in (None,) if causes is None else causes:
            ended = self.safe.release(cause) or ended
        if not ended:
            if self.safe.reason != reason:
                self.get_logger().info(f"{why} at sample {self.kernel.k}; still in the safe state: {self.safe.reason}")
                self._update_status()
            return
        self._was_releasing = self.safe.releasing
        self._resync_due = self._lockstep_pub is not None
        for callback in self.on_recover:
            callback()
        self.get_logger().warning(f"left the safe state at sample {self.kernel.k} ({why}; it was: {reason})")
        self._set_phase(f"running ({why} at sample {self.kernel.k})")
        self.publish_event("recovered", 0.0, why)

    def frame_boundary(self) -> None:
        """Step 7 of the sample cycle: stage events (scheduled ones due), pending parameter changes,
        and the end of a data-fault safe state after a whole frame of finite data."""
        self._queue_scheduled()
        self._apply_events()
        self.apply_pending()
        guard = self.guard
        if (self.safe.active and self.safe.cause == CAUSE_DATA and guard.rejected_in_frame == 0
                and self.kernel.k > self.safe.since):
            self.leave_safe_state("data finite again")
        guard.rejected_in_frame = 0
        self.statistics.rejected_samples = guard.rejected_samples
        self.statistics.limited_samples = guard.limited_samples
        if self.safe.releasing != self._was_releasing:
            self._was_releasing = self.safe.releasing
            self._update_status()

    def check_frame(self, displacement: NDArray[np.float64], applied_voltage: NDArray[np.float64],
                    command: NDArray[np.float64] | None = None, guarded: bool = True) -> None:
        """After a frame: count non-finite samples of a frame the guard did not step (fast path),
        and run the stuck-sensor detection."""
        if not guarded:
            bad = int(np.count_nonzero(~np.isfinite(displacement)))
            if command is not None:
                bad += int(np.count_nonzero(~np.isfinite(command)))
            if bad:
                self.guard.reject(f"{bad} non-finite samples in the frame before sample {self.kernel.k}", bad)
        if self.safe.active:
            return  # the readings the controllers get in the safe state may be held values
        verdict = self.stuck.update(displacement, applied_voltage)
        if verdict is None:
            return
        if verdict:
            self.get_logger().warning(f"displacement sensor stuck at {self.stuck.value:.6g} m: constant for "
                                      f"{self.stuck.window} samples while the applied voltage moved "
                                      f"{self.stuck.span:.3g} V")
            self.publish_event("sensor_stuck", self.stuck.value, "reading constant while the voltage moves")
        else:
            self.get_logger().info(f"displacement sensor moving again at sample {self.kernel.k}")
            self.publish_event("sensor_stuck_cleared", 0.0, "reading moves again")
        self._update_status()

    # -- publishing ------------------------------------------------------------------------
    def publish_measurement(self, frame: frames.MeasurementArrays) -> None:
        self._measurement_pub.publish(frames.measurement_to_msg(frame))

    def publish_clock(self, k: int) -> None:
        self._clock_pub.publish(frames.clock_message(k, self.sample_rate_hz))

    def statistics_message(self) -> LoopStatistics:
        """The loop statistics now (what `publish_statistics` sends)."""
        self.statistics.rejected_samples = self.guard.rejected_samples
        self.statistics.limited_samples = self.guard.limited_samples
        return self.statistics.message(self.kernel.k, self.sample_rate_hz, self.kernel.counters(), self.safe.active)

    def publish_statistics(self) -> None:
        self._statistics_pub.publish(self.statistics_message())

    @property
    def applied(self) -> Mapping[str, Any]:
        """The parameter values in force (applied at the last frame boundary); not to be changed."""
        return self._applied

    @property
    def measurement_publisher(self) -> Any:
        """The /<axis>/measurement publisher (frames)."""
        return self._measurement_pub

    @property
    def clock_publisher(self) -> Any:
        """The /clock publisher."""
        return self._clock_pub

    def loop_publishers(self) -> list[Any]:
        """The reliable publishers of the loop's samples (/<axis>/measurement, loop_statistics,
        /clock, stage_events), whose last messages a composed loop waits to be acknowledged."""
        return [self._measurement_pub, self._statistics_pub, self._clock_pub, self._events_pub]

    def wait_for_delivery(self, timeout_s: float = DELIVERY_TIMEOUT_S) -> list[str]:
        """Before exiting: let reliable subscribers acknowledge the last messages, /clock included; the
        topics some reader has not acknowledged in time. A reader that missed a sample holds every later
        one until the writer's next heartbeat (Fast DDS: every 3 s) repairs the gap, so the wait runs
        past a heartbeat period (`timeout_s` in all), as the composed loop's does (issue 20 item 5)."""
        deadline = time.monotonic() + timeout_s
        late = []
        for publisher in self.loop_publishers():
            if not publisher.wait_for_all_acked(Duration(seconds=max(0.0, deadline - time.monotonic()))):
                late.append(publisher.topic_name)
        return late

    # -- the distributed lockstep ---------------------------------------------------------
    def subscribers_ready(self) -> bool:
        """/<axis>/measurement has the `wait_for_subscriptions` subscriptions asked for."""
        wanted = int(self._applied["wait_for_subscriptions"])
        return wanted == 0 or self._measurement_pub.get_subscription_count() >= wanted

    def _peers_ready(self) -> bool:
        meas = topics.node_topic(self.axis, topics.LOCKSTEP_MEASUREMENT)
        act = topics.node_topic(self.axis, topics.LOCKSTEP_ACTUATION)
        return (self.subscribers_ready() and self.count_subscribers(meas) >= 1
                and self.count_publishers(act) >= int(self._applied["lockstep_sources"]))

    def _spin_until(self, executor: SingleThreadedExecutor, ready: Callable[[], bool],
                    deadline: float = math.inf) -> None:
        """Before the lockstep: serve the executor until `ready()` or the monotonic `deadline`;
        parameters a controller sets meanwhile apply at k = 0."""
        while rclpy.ok() and not ready() and time.monotonic() < deadline:
            self.frame_boundary()
            executor.spin_once(timeout_sec=0.05)

    def _reference_reads_clock(self) -> bool:
        """Some node publishes /<axis>/reference, and every such node subscribes /clock (ROS graph)."""
        publishers = {(i.node_namespace, i.node_name)
                      for i in self.get_publishers_info_by_topic(topics.node_topic(self.axis, topics.REFERENCE))}
        readers = {(i.node_namespace, i.node_name) for i in self.get_subscriptions_info_by_topic(topics.CLOCK)}
        return bool(publishers) and publishers <= readers

    def _wait_for_u(self, executor: SingleThreadedExecutor, k: int, y: StageSample, started: bool,
                    published: bool = False) -> float | None:
        """Publish y_k (unless `published`: the pipelined advance sent it) and wait for the u_k of
        every source; None on a watchdog timeout. While waiting, the stage prepares its advance of
        sample k (SimulatedStage.prepare_advance: what does not need u_k).

        Before the first u ever arrived, y_k is republished after 50 ms and then every 0.5 s (a
        controller that matched late missed it) and no timeout applies; afterwards
        `actuation_timeout_s` does. /clock is republished on the same schedule: a trajectory node
        that matched the stage's /clock late (volatile: it missed the earlier ones) learns how far
        the loop is and publishes the reference frames the controllers wait for, well before the
        watchdog (a healthy sample takes well under 1 ms).
        """
        if published:  # by the pipelined advance, or by the hold (the resync y_k)
            msg = self._resync_msg if self._resync_msg is not None and self._resync_msg.first_sample == k \
                else self._y_message.msg
        else:
            msg = self._lockstep_message(k, y)  # reused: republished below only until the next sample
            self._lockstep_pub.publish(msg)
        self.kernel.prepare_advance()  # while the controllers compute u_k (k is always the stage's sample)
        wait = self._lockstep_wait
        assert wait is not None
        inbox = self.inbox
        start = time.monotonic()
        republish = start + FIRST_REPUBLISH_S
        context = self.context
        while context.ok():
            u = inbox.take(k)
            if u is not None:
                return u
            if wait.poll(LOCKSTEP_POLL_S):  # the per-sample path: u_k arrives, nothing else is looked at
                continue
            drain(executor)  # a quiet moment: parameter services, stage event requests
            now = time.monotonic()
            if started and now - start > float(self._applied["actuation_timeout_s"]):
                return None
            if now > republish:
                if not started:
                    self._lockstep_pub.publish(msg)
                self.publish_clock(self.kernel.k)
                republish = now + 0.5
        return None

    def run_distributed(self, executor: SingleThreadedExecutor) -> int:
        """The stage's half of the lockstep (steps 1, 5–7 of the sample cycle); returns an exit code."""
        axis = self.axis
        self._lockstep_pub = self.create_publisher(
            StageMeasurementFrame, topics.node_topic(axis, topics.LOCKSTEP_MEASUREMENT), topics.lockstep_qos())
        actuation = self.create_subscription(ActuationFrame, topics.node_topic(axis, topics.LOCKSTEP_ACTUATION),
                                             self.inbox.on_actuation, topics.lockstep_qos(),
                                             callback_group=LockstepCallbackGroup())
        self._lockstep_wait = LockstepWait(self, [actuation])
        self._y_message = frames.MeasurementSampleWriter(self.sample_rate_hz)
        self._set_waiting(f"{self._applied['lockstep_sources']} controller process(es) on "
                          f"{self.full_topic(topics.LOCKSTEP_ACTUATION)} and "
                          f"{self.full_topic(topics.LOCKSTEP_MEASUREMENT)}")
        self.get_logger().info("waiting for controllers on " + self.full_topic(topics.LOCKSTEP_ACTUATION))
        self._spin_until(executor, self._peers_ready)
        # A trajectory publishes its frames ahead of the stage's /clock; one that has not found the
        # stage's /clock yet stops at `lead_frames` and the lockstep stalls there (the watchdog trips;
        # discovery here can take 3 s). Wait until every node publishing the reference reads /clock,
        # for reference_wait_s at most (a reference node may not read /clock).
        wait_s = float(self._applied["reference_wait_s"])
        self._set_waiting(f"a node publishing {self.full_topic(topics.REFERENCE)} to read /clock "
                          f"(reference_wait_s = {wait_s:g} s at most)")
        self._spin_until(executor, self._reference_reads_clock, time.monotonic() + wait_s)
        if wait_s > 0 and not self._reference_reads_clock():
            self.get_logger().warning(
                f"after reference_wait_s = {wait_s:g} s no node publishing {self.full_topic(topics.REFERENCE)} "
                "(a trajectory) is seen reading /clock; starting the lockstep anyway")
        self.frame_boundary()
        self.get_logger().info("lockstep running")
        self._phase = "lockstep running"
        self._set_waiting(f"the first u_k (sample {self.kernel.k}) from the controller(s); y_k is republished "
                          "every 0.5 s")
        n_frame = self.frame_size
        guard, kernel, inbox = self.guard, self.kernel, self.inbox
        delay = int(self._applied["computational_delay"]) == 1
        u_prev = 0.0
        started = False
        samples: list[StageSample] = []
        self._frame_start_wall = frame_start_wall = last_drain = time.perf_counter()
        context = self.context
        end = self._end_sample()
        while context.ok():
            k = kernel.k
            if k % n_frame == 0:
                if samples:
                    self._flush(samples)  # never here as frames end on the grid; kept for safety
                now = time.perf_counter()
                if now - last_drain > DRAIN_PERIOD_S:  # parameter services, event requests: no wait
                    drain(executor)
                    last_drain = now
                self.frame_boundary()
                end = self._end_sample()  # duration_s changes apply here, like every parameter
            if k >= end:
                self._flush(samples)
                late = self.wait_for_delivery()
                if late:
                    self.get_logger().warning(f"not acknowledged by every reader within {DELIVERY_TIMEOUT_S:g} s: "
                                              f"{', '.join(late)} (their last messages may be lost)")
                self.get_logger().info(f"duration {self._applied['duration_s']:g} s reached at sample {k} "
                                       f"({self._pipelined} samples pipelined: y_k+1 published from the advance; "
                                       f"u_k: {self.inbox.early} early, {self.inbox.stale} stale)")
                return 0
            y = guard.measure()
            u = 0.0
            if inbox.in_step:  # the controllers answer this sample
                got = self._wait_for_u(executor, k, y, started, published=self._published_k == k)
                if got is None:
                    if not context.ok():
                        break
                    self._trip_watchdog(k)
                else:
                    if not started:
                        self.get_logger().info(f"first u_k (sample {k}) {time.perf_counter() - frame_start_wall:.2f} s "
                                               "after the lockstep started")
                        self._set_waiting("")
                    u, started = got, True
                    inbox.peer_k = k + 1
            if not context.ok():
                break
            if delay:
                u_dac, u_prev = u_prev, u
            else:
                u_dac = u
            # Pipelined: y_{k+1} goes out before the stage's state update, unless a frame boundary
            # (events, parameters) comes first, the controllers are not in step or must be resynced
            # (the guard adds: no fault, limit or safe state)
            pipelined = inbox.in_step and not self._resync_due and (k + 1) % n_frame and k + 1 < end
            guard.advance(u_dac, self._emit_measurement if pipelined else None)
            samples.append(y)
            if kernel.k % n_frame == 0:  # frames end on the grid, also after a hold that ended off it
                self._flush(samples)
            if self.safe.settled and (not inbox.in_step or CAUSE_EVENT in self.safe.causes):
                self._flush(samples)
                self._hold_safe_state(executor)
        return 0

    def _trip_watchdog(self, k: int) -> None:
        """No u_k within actuation_timeout_s: the stage steps on alone, ramping to 0 V, then holds
        (whatever other safe-state cause is on: a data fault's safe state runs on at 0 V, but without
        controllers it holds too)."""
        self.inbox.trip()
        self.enter_safe_state(f"no actuation u_k within actuation_timeout_s = "
                              f"{self._applied['actuation_timeout_s']:g} s at sample {k} (controller gone?)",
                              CAUSE_WATCHDOG)
        self._set_waiting("a controller to answer y_k; holding once the command reached 0 V")

    def _emit_measurement(self, k: int, y: StageSample) -> None:
        """The pipelined advance's y_{k+1} (sample `k`): published at once when finite (else the
        guard's sanitised reading goes out the usual way, at the top of the next sample)."""
        if finite_sample(y):
            self._lockstep_pub.publish(self._y_message(k, y))
            self._published_k = k
            self._pipelined += 1

    def _lockstep_message(self, k: int, y: StageSample) -> StageMeasurementFrame:
        """The lockstep y_k to publish: the reused writer's message, or, when a resync is due, a
        message of its own whose header.frame_id carries a new resync marker (kept for republishing)."""
        if not self._resync_due:
            return self._y_message(k, y)
        self._resync_due = False
        self._resyncs += 1
        msg = frames.measurement_sample_msg(k, self.sample_rate_hz, y)
        msg.header.frame_id = self.inbox.marker = resync_marker(self._session, self._resyncs)
        self._resync_msg = msg
        if self._resyncs > 1:
            self.get_logger().info(f"resync {msg.header.frame_id} at sample {k}: the controllers restart their "
                                   "laws from rest and answer from this sample on")
        return msg

    def _end_sample(self) -> float:
        """The sample at which duration_s is reached (inf: run until stopped)."""
        duration = float(self._applied["duration_s"])
        return round(duration * self.sample_rate_hz) if duration > 0 else math.inf

    def _flush(self, samples: list[StageSample]) -> None:
        """Publish the samples since the last flush as a frame (/clock and loop statistics after it)."""
        if not samples:
            return
        now = time.perf_counter()
        self.statistics.frame_done(len(samples), now - self._frame_start_wall)
        self._frame_start_wall = now
        k0 = self.kernel.k - len(samples)
        frame = frames.MeasurementArrays.from_samples(k0, self.sample_rate_hz, samples)
        self.guard.take_commands()
        self.check_frame(frame.displacement, frame.applied_voltage)
        self.publish_measurement(frame)
        self.publish_clock(self.kernel.k)
        self.publish_statistics()
        samples.clear()

    def _hold_safe_state(self, executor: SingleThreadedExecutor) -> None:
        """At 0 V in the safe state: stop stepping (time stands still at sample K), keep reporting,
        apply stage events and parameter changes; resume at K once the controllers answered the
        resync y_K (their laws restart from rest there: bumpless, the command ramps from 0 V to
        their output) and no `safe_state` event holds (fault_clear).

        y_K is republished every HOLD_REPUBLISH_S, so a controller that was stopped, restarted or
        started late answers it; the stage resumes at the first poll after its answer (<= 50 ms)."""
        K = self.kernel.k
        inbox = self.inbox
        inbox.hold(K)
        self._resync_due = True
        msg = self._lockstep_message(K, self.guard.measure())
        self._lockstep_pub.publish(msg)
        self._published_k = K
        self.get_logger().error(
            f"holding 0 V at sample {K} (safe state: {self.safe.reason}); "
            + ("send the stage event fault_clear to resume the lockstep" if CAUSE_EVENT in self.safe.causes else
               "resuming when the controllers answer again"))
        self._hold_status(K)
        self.publish_event("hold", float(K), f"holding 0 V at sample {K}; waiting for {self._waiting_for}")
        last_stats = 0.0
        # soon once (a controller in step may have answered y_K with a law it had prepared, not
        # restarted: not taken, and this copy takes its slow path), then every HOLD_REPUBLISH_S
        republish = time.monotonic() + FIRST_REPUBLISH_S
        wait = self._lockstep_wait
        assert wait is not None
        while rclpy.ok():
            wait.poll(0.05)  # u_k of the controllers (the executor leaves the lockstep topics alone)
            drain(executor)
            self._apply_events()
            self.apply_pending()
            now = time.monotonic()
            if not inbox.in_step and inbox.answered(K):
                inbox.in_step = True
                delay = f"{now - inbox.heard_at:.3f} s after the first u_k heard" if inbox.heard_at else "at once"
                self.get_logger().info(f"the controllers answer again (sample {K}, {delay}); resuming")
                self.leave_safe_state("the controllers answer again", (CAUSE_WATCHDOG,))
            if inbox.in_step and CAUSE_EVENT not in self.safe.causes:
                self.leave_safe_state("resuming the lockstep", (CAUSE_WATCHDOG,))
                break
            self._hold_status(K)
            if now > republish:
                self._lockstep_pub.publish(msg)  # a controller that (re)joins answers this one
                republish = now + HOLD_REPUBLISH_S
            if now - last_stats > 1.0:
                self.publish_statistics()
                self.publish_clock(K)  # see _wait_for_u: the reference must get ahead
                last_stats = now
        # the controllers answered y_K after the last change: no second resync for it
        self._resync_due = False
        inbox.resume(K)
        self._set_waiting("")
        if not self.safe.active:
            self._set_phase(f"lockstep running (resumed at sample {K})")

    def _hold_status(self, k: int) -> None:
        """What the holding stage waits for (diagnostics; the hold's stage event)."""
        wants = []
        if CAUSE_EVENT in self.safe.causes:
            wants.append("the stage event fault_clear (a safe_state event holds until then)")
        if not self.inbox.in_step:
            wants.append(f"the controllers to answer y_k of sample {k} (republished every {HOLD_REPUBLISH_S:g} s)")
        self._set_waiting(" and ".join(wants))

    def destroy_node(self) -> None:
        if self._lockstep_wait is not None:
            self._lockstep_wait.destroy()
            self._lockstep_wait = None
        super().destroy_node()


def run_standalone(args: list[str] | None = None) -> int:
    """The node in its own process (distributed mode)."""
    return run_node_loop(StageNode, lambda node, executor: node.run_distributed(executor), args)


def main() -> None:
    raise SystemExit(run_standalone())


NODE_CLASS = StageNode
