"""The stage node: a simulated piezo stage with its instrumentation (SimulatedStage kernel).

Run alone (`nanopos run nanopos_plant stage`) it owns the loop of the distributed mode: for every
sample k it publishes y_k (a 1-sample frame on /<axis>/lockstep/measurement), waits for u_k from
the controller process(es) on /<axis>/lockstep/actuation, advances the stage, and every
`frame_size` samples publishes its frame, /clock and the loop statistics, and applies pending
parameter changes and stage events. If no u_k arrives within `actuation_timeout_s` (a controller
died), the watchdog ramps the actuator command to 0 V at `safe_ramp_rate_v_per_s`, holds it there
(stepping stops once at 0 V), and says so in the loop statistics, on /diagnostics and in the log;
the event `fault_clear` resumes the lockstep. In the composed mode the loop node
(nanopos_bringup) creates this same node in its process and steps the kernel itself.

Topics (axis namespace, see topics.py):
  publishes  /<axis>/measurement         nanopos_msgs/StageMeasurementFrame, every frame_size samples
             /clock                      rosgraph_msgs/Clock, t = k / fs
             /<axis>/loop_statistics     nanopos_msgs/LoopStatistics, once per frame
             /<axis>/stage_events        nanopos_msgs/StageEvent
             /<axis>/lockstep/measurement  1-sample StageMeasurementFrame (distributed mode)
  subscribes /<axis>/lockstep/actuation    1-sample ActuationFrame (distributed mode)
Service:     /<axis>/request_stage_event nanopos_msgs/RequestStageEvent — payload_on, payload_off,
             input_disturbance (value: constant d_u in V, 0 clears), output_disturbance (value:
             constant d_w in m, 0 clears), safe_state, fault_clear. An event takes effect at the next
             frame boundary; the reply names that sample.
Parameters:  `base_specs()` and `preset_specs()` below; `nanopos param describe /stage` lists them
             with units and ranges. preset, sample_rate_hz, frame_size, seed, amplifier_limit_v,
             computational_delay, lockstep_sources and axis are read-only (structural).
"""
from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from nanopos_msgs.msg import ActuationFrame, LoopStatistics, StageEvent, StageMeasurementFrame
from nanopos_msgs.srv import RequestStageEvent
from nanopos_plant.models.creep import Creep, CreepParams
from nanopos_plant.models.disturbances import ConstantDisturbance
from nanopos_plant.models.hysteresis import ColemanHodgdon, table_2_1_names, table_2_1_params
from nanopos_plant.models.presets import StagePreset, get_preset, preset_names
from nanopos_plant.models.samples import StageSample
from nanopos_plant.models.signal_chain import FilterConfig, ShuntConfig, StageConfig
from nanopos_plant.models.stage import InputNonlinearity, SimulatedStage, StageCounters
from nanopos_plant.nodes import frames, topics
from nanopos_plant.nodes.common import STATUS_ERROR, STATUS_OK, STATUS_WARN, NanoposNode, ParameterSpec, run_node_loop

EVENTS = ("payload_on", "payload_off", "input_disturbance", "output_disturbance", "safe_state", "fault_clear")
# stage parameters a control law may require (law.stage_requirements() keys, identical names)
REQUIREMENT_PARAMETERS = ("filter_order", "filter_cutoff_hz", "shunt_inductance_h", "shunt_resistance_ohm",
                          "sensor_noise_density", "payload_on")
_DYNAMIC = ("filter_order", "filter_cutoff_hz", "sensor_noise_density", "shunt_inductance_h",
            "shunt_resistance_ohm", "payload_on", "hysteresis_enabled", "hysteresis_set", "creep_enabled",
            "creep_fractions", "creep_time_constants_s")


def base_specs() -> list[ParameterSpec]:
    """Parameters whose defaults do not depend on the preset."""
    return [
        ParameterSpec("axis", "x", "axis namespace of the topics (/<axis>/measurement ...)", read_only=True),
        ParameterSpec("preset", "table_3_1", "thesis stage preset (modal model, signal chain, fs)",
                      read_only=True, choices=preset_names()),
        ParameterSpec("seed", 0, "seed of every noise stream (converter ENOB noise, sensor, force)", "",
                      0, 2**31 - 1, read_only=True),
        ParameterSpec("frame_size", 100, "samples per published frame N", "samples", 1, 100000, read_only=True),
        ParameterSpec("computational_delay", 0, "the DAC gets u_{k-1} instead of u_k (0 or 1 sample)",
                      "samples", 0, 1, read_only=True),
        ParameterSpec("duration_s", 0.0, "distributed mode: stop after this much simulated time (0 = run "
                      "until stopped)", "s", 0.0, 1e6),
        ParameterSpec("wait_for_subscriptions", 0, "start stepping only once /<axis>/measurement has this "
                      "many subscriptions (e.g. a recorder that must see sample 0)", "", 0, 100, read_only=True),
        ParameterSpec("actuation_timeout_s", 2.0, "distributed mode: watchdog on the wait for u_k",
                      "s", 1e-3, 600.0),
        ParameterSpec("safe_ramp_rate_v_per_s", 1000.0, "ramp rate of the actuator command to 0 V in the "
                      "safe state", "V/s", 1.0, 1e9),
        ParameterSpec("lockstep_sources", 1, "distributed mode: number of controller processes whose u_k "
                      "are summed each sample", "", 1, 16, read_only=True),
        ParameterSpec("hysteresis_enabled", False, "Coleman-Hodgdon hysteresis as input disturbance d_u "
                      "(2.1), (2.34)-(2.36)"),
        ParameterSpec("hysteresis_set", "5um_5hz", "Table 2.1 parameter set of the hysteresis",
                      choices=table_2_1_names()),
        ParameterSpec("creep_enabled", False, "linear creep model (C.4) as input disturbance d_u"),
        ParameterSpec("creep_fractions", [0.05], "final relative creep k_0/k_i of each element (C.4); "
                      "choice, the thesis gives no numbers for these stages", "-", 0.0, 10.0),
        ParameterSpec("creep_time_constants_s", [1.0], "time constant d_i/k_i of each creep element (C.4)",
                      "s", 1e-6, 1e6),
    ]


def preset_specs(preset: StagePreset) -> list[ParameterSpec]:
    """Parameters whose defaults come from the preset's chapter set-up."""
    chain = preset.config.chain
    filt = chain.anti_aliasing or chain.reconstruction or FilterConfig()
    return [
        ParameterSpec("sample_rate_hz", float(preset.sample_rate_hz), "loop sample rate fs (default: the "
                      "preset's chapter)", "Hz", 1.0, 10e6, read_only=True),
        ParameterSpec("filter_order", int(filt.order), "order of the Butterworth filters W_r = W_a (3.45)",
                      "", 1, 8),
        ParameterSpec("filter_cutoff_hz", float(filt.cutoff_hz), "cut-off of W_r = W_a (3.45)", "Hz",
                      1.0, 5e6),
        ParameterSpec("sensor_noise_density", float(chain.sensor.noise_density), "capacitive-sensor white "
                      "noise density (§4.4.1)", "m/sqrt(Hz)", 0.0, 1e-6),
        ParameterSpec("amplifier_limit_v", float(chain.amplifier.limit_v), "amplifier output limit +-",
                      "V", 1.0, 1e4, read_only=True),
        ParameterSpec("shunt_inductance_h", 0.0, "series shunt inductance L of Z(s) = sL + R (3.36); "
                      "L = R = 0: no shunt", "H", 0.0, 100.0),
        ParameterSpec("shunt_resistance_ohm", 0.0, "series shunt resistance R (3.36)", "Ohm", 0.0, 1e9),
        ParameterSpec("payload_on", bool(preset.config.payload_on), "payload attached (Tables 5.1, 6.1)"),
    ]


def _filter(values: Mapping[str, Any]) -> FilterConfig:
    filt = FilterConfig(int(values["filter_order"]), float(values["filter_cutoff_hz"]))
    try:
        filt.validated()
    except ValueError as error:
        raise ValueError(f"filter: {error}") from None
    if not filt.cutoff_hz < values["sample_rate_hz"] / 2:
        raise ValueError(f"filter_cutoff_hz {filt.cutoff_hz:g} must be below fs/2 = "
                         f"{values['sample_rate_hz'] / 2:g} Hz (the filters are the anti-aliasing filters)")
    return filt


def _shunt(values: Mapping[str, Any]) -> ShuntConfig | None:
    inductance, resistance = float(values["shunt_inductance_h"]), float(values["shunt_resistance_ohm"])
    if inductance == 0.0 and resistance == 0.0:
        return None
    return ShuntConfig(inductance, resistance).validated()


def stage_config(values: Mapping[str, Any]) -> StageConfig:
    """The StageConfig the parameter values describe (raises ValueError naming the field)."""
    preset = get_preset(str(values["preset"]))
    cfg = preset.config
    filt = _filter(values)
    shunt = _shunt(values)
    if shunt is not None and cfg.model.charge is None:
        raise ValueError(f"shunt_inductance_h/shunt_resistance_ohm: preset {preset.name} has no charge model "
                         "(C_p, alpha) for a shunt (3.36)")
    if values["payload_on"] and cfg.payload_model is None:
        raise ValueError(f"payload_on: preset {preset.name} has no payload model (only table_5_1_*, table_6_1_*)")
    chain = replace(
        cfg.chain, reconstruction=filt, anti_aliasing=filt, shunt=shunt,
        amplifier=replace(cfg.chain.amplifier, limit_v=float(values["amplifier_limit_v"])),
        sensor=replace(cfg.chain.sensor, noise_density=float(values["sensor_noise_density"])))
    return replace(cfg, chain=chain, payload_on=bool(values["payload_on"])).validated()


def input_nonlinearities(values: Mapping[str, Any], dc_gain: float) -> list[InputNonlinearity]:
    """Hysteresis (2.1) against the stage's linear gain (2.34) and creep (C.4), as enabled."""
    out: list[InputNonlinearity] = []
    if values["hysteresis_enabled"]:
        # the row's loop shape moved onto this stage (2.34), not the ch. 2 stage's gain
        out.append(ColemanHodgdon(table_2_1_params(str(values["hysteresis_set"])).on_stage(dc_gain)))
    if values["creep_enabled"]:
        fractions, taus = tuple(values["creep_fractions"]), tuple(values["creep_time_constants_s"])
        if len(fractions) != len(taus):
            raise ValueError(f"creep_fractions has {len(fractions)} elements but creep_time_constants_s "
                             f"{len(taus)}; each element needs both (C.4)")
        out.append(Creep(CreepParams.from_fractions(tuple(map(float, fractions)), tuple(map(float, taus)))))
    return out


class SafeOutput:
    """The actuator command path: passes u through, or in the safe state ramps it to 0 V and holds it."""

    def __init__(self, ramp_rate_v_per_s: float, dt: float) -> None:
        self.ramp_step = ramp_rate_v_per_s * dt
        self.active = False
        self.reason = ""
        self._last = 0.0

    def engage(self, reason: str) -> None:
        """Enter the safe state from the last command given."""
        self.active, self.reason = True, reason

    def release(self) -> None:
        self.active, self.reason = False, ""

    @property
    def settled(self) -> bool:
        """In the safe state and at 0 V."""
        return self.active and self._last == 0.0

    def command(self, u: float) -> float:
        if not self.active:
            self._last = u
            return u
        last = self._last
        self._last = max(last - self.ramp_step, 0.0) if last > 0 else min(last + self.ramp_step, 0.0)
        return self._last


class GuardedStage:
    """The SimulatedStage as the loop sees it: `advance` goes through the SafeOutput."""

    def __init__(self, stage: SimulatedStage, safe: SafeOutput) -> None:
        self.kernel = stage
        self.safe = safe
        self.measure = stage.measure
        self.counters = stage.counters
        self.apply_requirements = stage.apply_requirements
        self.sample_rate_hz = stage.sample_rate_hz
        self._advance = stage.advance

    @property
    def k(self) -> int:
        return self.kernel.k

    def advance(self, u_command: float) -> None:
        self._advance(self.safe.command(u_command))

    def reset(self) -> None:
        self.kernel.reset()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.kernel, name)


class LoopStatisticsTracker:
    """Counts for nanopos_msgs/LoopStatistics over a run."""

    def __init__(self, mode: str) -> None:
        self.mode = mode
        self.samples = 0
        self.frames = 0
        self.overruns = 0
        self.watchdog_trips = 0
        self.rejected_samples = 0
        self._compute_sum = 0.0
        self._compute_max = 0.0
        self._rate = 0.0
        self._last_wall = time.perf_counter()

    def frame_done(self, n: int, compute_s: float, overrun: bool = False) -> None:
        now = time.perf_counter()
        wall = now - self._last_wall
        self._last_wall = now
        self.samples += n
        self.frames += 1
        self.overruns += int(overrun)
        self._compute_sum += compute_s
        self._compute_max = max(self._compute_max, compute_s)
        self._rate = n / wall if wall > 0 else 0.0

    def message(self, k: int, fs: float, counters: StageCounters, safe_state: bool) -> LoopStatistics:
        msg = LoopStatistics(
            mode=self.mode, samples=int(self.samples), frames=int(self.frames), overruns=int(self.overruns),
            dac_saturations=int(counters.dac_saturations), amplifier_saturations=int(counters.amplifier_saturations),
            adc_saturations=int(counters.adc_saturations), rejected_samples=int(self.rejected_samples),
            watchdog_trips=int(self.watchdog_trips), safe_state=bool(safe_state),
            samples_per_second=float(self._rate),
            frame_compute_time_mean_s=float(self._compute_sum / self.frames) if self.frames else 0.0,
            frame_compute_time_max_s=float(self._compute_max))
        msg.header.stamp = frames.stamp(k, fs)
        return msg


class StageNode(NanoposNode):
    """The simulated stage (see the module docstring for topics, service and parameters)."""

    def __init__(self, node_name: str = "stage", mode: str = "distributed", **kwargs: Any) -> None:
        super().__init__(node_name, base_specs(), **kwargs)
        preset_name = str(self.get_parameter("preset").value)
        self.declare_specs(preset_specs(get_preset(preset_name)))
        values = self.parameter_values()
        self.validate_parameters(values)
        self._applied = dict(values)
        self.sample_rate_hz = float(values["sample_rate_hz"])
        self.frame_size = int(values["frame_size"])
        self.axis = str(values["axis"])
        cfg = stage_config(values)
        self.safe = SafeOutput(float(values["safe_ramp_rate_v_per_s"]), 1.0 / self.sample_rate_hz)
        self.kernel = SimulatedStage(cfg, self.sample_rate_hz, int(values["seed"]),
                                     input_nonlinearities(values, cfg.active_model().dc_gain()))
        self.stage = GuardedStage(self.kernel, self.safe)
        self.statistics = LoopStatisticsTracker(mode)
        self._events: list[tuple[str, float]] = []
        axis = self.axis
        self._measurement_pub = self.create_publisher(
            StageMeasurementFrame, topics.axis_topic(axis, topics.MEASUREMENT), topics.frame_qos())
        self._clock_pub = self.create_publisher(Clock, topics.CLOCK, topics.clock_qos())
        self._statistics_pub = self.create_publisher(
            LoopStatistics, topics.axis_topic(axis, topics.LOOP_STATISTICS), topics.statistics_qos())
        self._events_pub = self.create_publisher(
            StageEvent, topics.axis_topic(axis, topics.STAGE_EVENTS), topics.events_qos())
        self.create_service(RequestStageEvent, topics.axis_topic(axis, topics.REQUEST_STAGE_EVENT),
                            self._on_event_request)
        self._lockstep_pub: Any = None
        self._inbox: dict[int, list[float]] = {}
        self.set_status(STATUS_OK, f"{preset_name} at {self.sample_rate_hz:g} Hz, ready")
        self.get_logger().info(f"stage ready: preset {preset_name}, fs {self.sample_rate_hz:g} Hz, "
                               f"frame_size {self.frame_size}, topics /{axis}/...")

    # -- parameters -------------------------------------------------------------------------
    def validate_parameters(self, values: Mapping[str, Any]) -> None:
        cfg = stage_config(values)
        input_nonlinearities(values, cfg.active_model().dc_gain())

    def apply_parameters(self, values: Mapping[str, Any]) -> None:
        old, new = self._applied, dict(values)
        changed = [name for name in _DYNAMIC if old[name] != new[name]]
        stage = self.kernel
        if "filter_order" in changed or "filter_cutoff_hz" in changed:
            stage.set_filter(int(new["filter_order"]), float(new["filter_cutoff_hz"]))
        if "sensor_noise_density" in changed:
            stage.set_sensor_noise_density(float(new["sensor_noise_density"]))
        if "shunt_inductance_h" in changed or "shunt_resistance_ohm" in changed:
            stage.set_shunt(_shunt(new))
        if "payload_on" in changed:
            stage.set_payload(bool(new["payload_on"]))
            self.publish_event("payload_on" if new["payload_on"] else "payload_off", 1.0, "parameter payload_on")
        if any(name.startswith(("hysteresis", "creep")) for name in changed):
            stage.set_input_nonlinearities(input_nonlinearities(new, stage.model.dc_gain()))
        self.safe.ramp_step = float(new["safe_ramp_rate_v_per_s"]) / self.sample_rate_hz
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

    # -- events -------------------------------------------------------------------------------
    def _next_boundary(self) -> int:
        n = self.frame_size
        return -(-self.kernel.k // n) * n

    def _on_event_request(self, request: RequestStageEvent.Request,
                          response: RequestStageEvent.Response) -> RequestStageEvent.Response:
        response.sample = int(self._next_boundary())
        event, value = str(request.event), float(request.value)
        if event not in EVENTS:
            response.accepted, response.message = False, f"unknown event {event!r}; known: {', '.join(EVENTS)}"
            return response
        if event == "payload_on" and self.kernel.config.payload_model is None:
            response.accepted = False
            response.message = f"preset {self._applied['preset']} has no payload model"
            return response
        if not math.isfinite(value):
            response.accepted, response.message = False, f"value must be finite, got {value}"
            return response
        self._events.append((event, value))
        response.accepted, response.message = True, f"{event} at sample {response.sample}"
        return response

    def publish_event(self, event: str, value: float, detail: str) -> None:
        msg = StageEvent(sample=int(self.kernel.k), event=event, value=float(value), detail=detail)
        msg.header.stamp = frames.stamp(self.kernel.k, self.sample_rate_hz)
        self._events_pub.publish(msg)

    def _apply_events(self) -> None:
        events, self._events = self._events, []
        k = self.kernel.k
        for event, value in events:
            if event in ("payload_on", "payload_off"):
                result = self.set_parameters_atomically([Parameter("payload_on", value=event == "payload_on")])
                if not result.successful:
                    self.get_logger().error(f"{event} rejected: {result.reason}")
                continue  # published by apply_parameters
            if event == "input_disturbance":
                self.kernel.set_input_disturbance(ConstantDisturbance(value, k) if value else None)
            elif event == "output_disturbance":
                self.kernel.set_output_disturbance(ConstantDisturbance(value, k) if value else None)
            elif event == "safe_state":
                self.enter_safe_state("requested by a stage event")
            elif event == "fault_clear":
                self.safe.release()
                self.set_status(STATUS_OK, "running (fault cleared)")
            self.publish_event(event, value, "requested")

    def enter_safe_state(self, reason: str) -> None:
        if self.safe.active:
            return
        self.safe.engage(reason)
        self.statistics.watchdog_trips += 1
        message = f"safe state at sample {self.kernel.k}: {reason}; ramping the actuator command to 0 V"
        self.get_logger().error(message)
        self.set_status(STATUS_ERROR, message)
        self.publish_event("safe_state", 0.0, reason)

    def frame_boundary(self) -> None:
        """Step 7 of the sample cycle: stage events, then pending parameter changes."""
        self._apply_events()
        self.apply_pending()

    # -- publishing ------------------------------------------------------------------------
    def publish_measurement(self, frame: frames.MeasurementArrays) -> None:
        self._measurement_pub.publish(frames.measurement_to_msg(frame))

    def publish_clock(self, k: int) -> None:
        self._clock_pub.publish(frames.clock_message(k, self.sample_rate_hz))

    def publish_statistics(self) -> None:
        self._statistics_pub.publish(self.statistics.message(
            self.kernel.k, self.sample_rate_hz, self.kernel.counters(), self.safe.active))

    def wait_for_delivery(self, timeout_s: float = 2.0) -> None:
        """Before exiting: let reliable subscribers acknowledge the last frames (they would be lost)."""
        limit = Duration(seconds=timeout_s)
        for publisher in (self._measurement_pub, self._statistics_pub, self._events_pub):
            publisher.wait_for_all_acked(limit)

    # -- the distributed lockstep ---------------------------------------------------------
    def _on_lockstep_actuation(self, msg: ActuationFrame) -> None:
        k = int(msg.first_sample)
        if k >= self.kernel.k and len(msg.control_voltage):
            self._inbox.setdefault(k, []).append(float(msg.control_voltage[0]))

    def subscribers_ready(self) -> bool:
        """/<axis>/measurement has the `wait_for_subscriptions` subscriptions asked for."""
        wanted = int(self._applied["wait_for_subscriptions"])
        return wanted == 0 or self._measurement_pub.get_subscription_count() >= wanted

    def _peers_ready(self) -> bool:
        meas = topics.axis_topic(self.axis, topics.LOCKSTEP_MEASUREMENT)
        act = topics.axis_topic(self.axis, topics.LOCKSTEP_ACTUATION)
        return (self.subscribers_ready() and self.count_subscribers(meas) >= 1
                and self.count_publishers(act) >= int(self._applied["lockstep_sources"]))

    def _wait_for_u(self, executor: SingleThreadedExecutor, k: int, y: StageSample, started: bool) -> float | None:
        """Publish y_k and wait for the u_k of every source; None on a watchdog timeout.

        Before the first u ever arrived, y_k is republished every 0.5 s (a controller that matched
        late missed it) and no timeout applies; afterwards `actuation_timeout_s` does.
        """
        sources = int(self._applied["lockstep_sources"])
        msg = frames.measurement_sample_msg(k, self.sample_rate_hz, y)
        self._lockstep_pub.publish(msg)
        timeout = float(self._applied["actuation_timeout_s"])
        start = time.monotonic()
        republish = start + 0.5
        while rclpy.ok():
            got = self._inbox.get(k)
            if got is not None and len(got) >= sources:
                del self._inbox[k]
                total = 0.0
                for u in got[:sources]:
                    total += u
                return total
            now = time.monotonic()
            if started and now - start > timeout:
                return None
            if not started and now > republish:
                self._lockstep_pub.publish(msg)
                republish = now + 0.5
            executor.spin_once(timeout_sec=0.05)
        return None

    def run_distributed(self, executor: SingleThreadedExecutor) -> int:
        """The stage's half of the lockstep (steps 1, 5–7 of the sample cycle); returns an exit code."""
        axis = self.axis
        self._lockstep_pub = self.create_publisher(
            StageMeasurementFrame, topics.axis_topic(axis, topics.LOCKSTEP_MEASUREMENT), topics.lockstep_qos())
        self.create_subscription(ActuationFrame, topics.axis_topic(axis, topics.LOCKSTEP_ACTUATION),
                                 self._on_lockstep_actuation, topics.lockstep_qos())
        self.set_status(STATUS_WARN, "waiting for the controller process(es) on the lockstep topics")
        self.get_logger().info("waiting for controllers on " + topics.axis_topic(axis, topics.LOCKSTEP_ACTUATION))
        while rclpy.ok() and not self._peers_ready():
            self.frame_boundary()  # parameters a controller sets before the start apply at k = 0
            executor.spin_once(timeout_sec=0.05)
        self.frame_boundary()
        self.get_logger().info("lockstep running")
        self.set_status(STATUS_OK, "lockstep running")
        fs, n_frame = self.sample_rate_hz, self.frame_size
        stage, kernel = self.stage, self.kernel
        delay = int(self._applied["computational_delay"]) == 1
        u_prev = 0.0
        started = False
        samples: list[StageSample] = []
        frame_start_wall = time.perf_counter()
        while rclpy.ok():
            duration = float(self._applied["duration_s"])
            k = kernel.k
            if duration > 0 and k >= round(duration * fs):
                self._flush(samples)
                self.wait_for_delivery()
                self.get_logger().info(f"duration {duration:g} s reached at sample {k}")
                return 0
            if k % n_frame == 0 and samples == []:
                self.frame_boundary()
            y = stage.measure()
            u = 0.0
            if not self.safe.active:
                got = self._wait_for_u(executor, k, y, started)
                if got is None:
                    self.enter_safe_state(f"no actuation u_k within actuation_timeout_s = "
                                          f"{self._applied['actuation_timeout_s']:g} s (controller gone?)")
                else:
                    u, started = got, True
            if not rclpy.ok():
                break
            if delay:
                u_dac, u_prev = u_prev, u
            else:
                u_dac = u
            stage.advance(u_dac)
            samples.append(y)
            if len(samples) == n_frame:
                self.statistics.frame_done(n_frame, time.perf_counter() - frame_start_wall)
                self._flush(samples)
                frame_start_wall = time.perf_counter()
            if self.safe.settled:
                self._flush(samples)
                self._hold_safe_state(executor)
                started = False
                frame_start_wall = time.perf_counter()
        return 0

    def _flush(self, samples: list[StageSample]) -> None:
        if not samples:
            return
        k0 = self.kernel.k - len(samples)
        self.publish_measurement(frames.MeasurementArrays.from_samples(k0, self.sample_rate_hz, samples))
        self.publish_clock(self.kernel.k)
        self.publish_statistics()
        samples.clear()

    def _hold_safe_state(self, executor: SingleThreadedExecutor) -> None:
        """At 0 V in the safe state: stop stepping, keep reporting, resume on fault_clear."""
        self.get_logger().error(f"holding 0 V at sample {self.kernel.k} (safe state: {self.safe.reason}); "
                                "send the stage event fault_clear to resume the lockstep")
        last = 0.0
        while rclpy.ok() and self.safe.active:
            executor.spin_once(timeout_sec=0.1)
            self._apply_events()
            self.apply_pending()
            if time.monotonic() - last > 1.0:
                self.publish_statistics()
                last = time.monotonic()
        self._inbox.clear()


def run_standalone(args: list[str] | None = None) -> int:
    """The node in its own process (distributed mode)."""
    return run_node_loop(StageNode, lambda node, executor: node.run_distributed(executor), args)


def main() -> None:
    raise SystemExit(run_standalone())


NODE_CLASS = StageNode
