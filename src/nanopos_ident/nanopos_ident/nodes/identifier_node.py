"""The identifier node: online identification of (5.1) θ = (b₀, a₁, a₀) from stage frames.

    nanopos run nanopos_ident identifier --ros-args -p method:=hekf -p excitation:=prbs

It consumes the stage's measurement frames — live from a running stage or loop, or from a bag
being played (`nanopos bag play BAG`) — runs the pre-filters of fig. 5.4 and one adaptive law of
Appendix D over each frame's samples (the kernels of `nanopos ident BAG`, frame by frame: fed the
same samples it gives the same θ as `identify`), and publishes the estimates with their covariance.
It is a feed-forward-only observer: it never acts on the loop. The estimates therefore lag the loop
by (at least) one frame: those published for frame j hold for its last sample and appear after
frame j has been published, while the loop already runs frame j + 1.

Topics (axis namespace):
  subscribes /<axis>/measurement  nanopos_msgs/StageMeasurementFrame (applied_voltage, displacement)
             /<axis>/actuation    nanopos_msgs/ActuationFrame, only with input_point = command
                                  (control_voltage, paired with the measurement frame of equal first_sample)
  publishes  /<axis>/estimates    nanopos_msgs/ParameterEstimates every publish_every_frames frames:
                                  names b0, a1, a0, f0_hz, zeta, dc_gain; units m/(s^2 V), 1/s, 1/s^2, Hz,
                                  -, m/V; values; covariance_diagonal (θ covariance of the law: RLS P,
                                  EKF P, IAL nominal σ²T_s R⁻¹; f0_hz, zeta, dc_gain by first-order
                                  propagation); status WARN with status_message while the projection is
                                  active, the stream had a gap or the quality is not ok (below), ERROR
                                  when an update was rejected
             /diagnostics         status with the counters (frames, gaps, out_of_order,
                                  nonfinite_samples, rejected_frames, projected_samples, ...)
Quality verdict (nanopos_ident.offline.OnlineQuality, the rule of `nanopos ident`): over the last
`quality_window_s` of samples the model of the current θ is simulated and judged on the second half:
`poor` when its RMSE is `quality_max_relative_rmse` of the measured RMS or more, or when b0 or a0
moved by more than `quality_max_drift` since the previous judgement (half a window earlier), `not
judged` until two judgements were made; only `ok` leaves the status OK. The diagnostics carry
quality, quality_relative_rmse and the reasons.
Stream faults: a frame whose first_sample is not the expected one (gap, replay, out of order)
restarts the pre-filters (θ and covariance kept); NaN/Inf samples are dropped and the filters
restart after them; frames at another sample rate, or with empty or unequal channel arrays
(nanopos_plant.frame_checks), are rejected. All are counted.

Parameters (`nanopos param describe /identifier` lists units and ranges):
  axis, sample_rate_hz            read-only
  method                          rls | ial | ekf | hekf; a change restarts the law from theta0
  input_point                     actuator (u = applied_voltage, after the amplifier/W_r) | command
                                  (u = control_voltage of /<axis>/actuation, the DAC-side command)
  publish_every_frames            publish one estimate every N frames
  quality_window_s, quality_max_relative_rmse, quality_max_drift   the quality verdict (above)
  theta0                          θ₀ = [b0, a1, a0] (SI); a change restarts the law
  prefilter_highpass_hz, prefilter_resonance_hz, prefilter_damping   W_p of (5.3)
  filter_cutoff_hz, filter_order  W_r = W_a in the record (0 Hz: none)
  rls_forgetting_factor, rls_initial_covariance, rls_covariance_bound   (D.1)–(D.4)
  ial_forgetting_factor, ial_normalization, ial_adaptive_gain, ial_rate (D.5)–(D.6)
  excitation, process_noise, measurement_variance, initial_covariance_factor, hekf_substeps  EKFs
Defaults are the §5.4.3 tunings in SI units, those of `nanopos ident` / `offline.identify`.
Changes are validated as a whole and applied at the next frame boundary.

Composition: `NODE_CLASS` lets the loop container create it in its own process (nodes:="[stage,
trajectory, identifier]"). It is not part of the sample cycle: the container's executor delivers
the measurement frames to its subscription between frames, like any observer's, so its compute
time adds to the container's. Run standalone beside a composed loop (its own process and core) it
receives the same frames over DDS; that is the recommended way for the slower laws.
"""
from __future__ import annotations

import array
import math
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from nanopos_ident.frame_identifier import (
    ESTIMATE_NAMES,
    ESTIMATE_UNITS,
    EXCITATIONS,
    INPUT_POINTS,
    FrameEstimate,
    FrameIdentifier,
    IdentifierConfig,
)
from nanopos_ident.frame_identifier import config_from_values as config_from_values
from nanopos_ident.offline import (
    METHODS,
    QUALITY_MAX_DRIFT,
    QUALITY_MAX_RELATIVE_RMSE,
    OnlineQuality,
    record_chain,
)
from nanopos_msgs.msg import ActuationFrame, ParameterEstimates, StageMeasurementFrame
from nanopos_plant import frame_checks
from nanopos_plant.nodes import frames, topics
from nanopos_plant.nodes.common import (
    STATUS_ERROR,
    STATUS_OK,
    STATUS_WARN,
    NanoposNode,
    ParameterSpec,
    run_node,
    specs_from_dataclass,
)

_LEVELS = {"ok": (STATUS_OK, ParameterEstimates.STATUS_OK), "warn": (STATUS_WARN, ParameterEstimates.STATUS_WARN),
           "error": (STATUS_ERROR, ParameterEstimates.STATUS_ERROR)}
PENDING_LIMIT = 200  # measurement / actuation frames held while waiting for their partner (command input)

DOCS: dict[str, tuple[str, str, float | None, float | None]] = {
    "method": ("adaptive law: rls (D.1), ial (D.2), ekf (D.3.1), hekf (D.3.2); a change restarts it from "
               "theta0", "", None, None),
    "sample_rate_hz": ("sample rate fs of the frames (chapter 5: 10 kHz)", "Hz", 1.0, 10e6),
    "input_point": ("where u is taken: actuator = applied_voltage (after W_r), command = control_voltage of "
                    "/<axis>/actuation (path W_r W_a W_p)", "", None, None),
    "theta0": ("initial estimate [b0, a1, a0] (5.1), §5.4.3; a change restarts the law",
               "[m/(s^2 V), 1/s, 1/s^2]", None, None),
    "prefilter_highpass_hz": ("high-pass corner f_lc of the pre-filter W_p (5.3)", "Hz", 1e-3, 1e6),
    "prefilter_resonance_hz": ("resonance f_c of the pre-filter W_p (5.3)", "Hz", 1e-3, 1e6),
    "prefilter_damping": ("damping of the pre-filter's resonant low-pass (5.3)", "-", 1e-4, 10.0),
    "filter_cutoff_hz": ("cut-off of the stage's W_r = W_a Butterworths (fig. 5.4); 0 = none", "Hz", 0.0, 5e6),
    "filter_order": ("order of W_r = W_a", "", 1, 8),
    "rls_forgetting_factor": ("RLS forgetting factor kappa_f (D.3)", "1/s", 0.0, 1e6),
    "rls_initial_covariance": ("RLS diag P(0) (D.3)", "[(m/(s^2 V))^2, 1/s^2, 1/s^4]", None, None),
    "rls_covariance_bound": ("RLS bound R0 on ||D P D|| (D.3), >= sqrt(3)", "-", 1.7320508075688772, 1e300),
    "ial_forgetting_factor": ("IAL forgetting factor kappa_f (D.5)", "1/s", 1e-9, 1e6),
    "ial_normalization": ("IAL diag N of m^2 = 1 + phi' N phi (D.6)", "[1/V^2, s^2/m^2, 1/m^2]", None, None),
    "ial_adaptive_gain": ("IAL diag Gamma (D.5); all 0 = scaled to the first frame (Gamma_ii = ial_rate / "
                          "R_ii)", "SI", None, None),
    "ial_rate": ("target adaptation rate of the data-scaled IAL gain", "1/s", 1e-6, 1e9),
    "excitation": ("EKF process noise: triangle = Q1, prbs = Q2 (§5.4.3), custom = process_noise", "", None, None),
    "process_noise": ("EKF diag Q for [x1, x2, b0, a1, a0] (D.7), used with excitation = custom",
                      "SI spectral densities", None, None),
    "measurement_variance": ("measurement noise variance sigma_y^2 = R_d; the EKF uses R = R_d T_s (§5.4.3)",
                             "m^2", 1e-40, 1.0),
    "initial_covariance_factor": ("EKF P(0) = factor * Q (§5.4.3)", "-", 1e-9, 1e12),
    "hekf_substeps": ("hybrid EKF prediction sub-steps per sample (§5.4.3: 4)", "", 1, 1000),
}
CHOICES = {"method": METHODS, "input_point": INPUT_POINTS, "excitation": EXCITATIONS}


def identifier_specs() -> list[ParameterSpec]:
    """The node's parameters: axis, publishing, and every IdentifierConfig field."""
    specs = [
        ParameterSpec("axis", "x", "axis namespace of the topics", read_only=True, true_text="y"),
        ParameterSpec("publish_every_frames", 1, "publish the estimates every N frames", "frames", 1, 100000),
        ParameterSpec("quality_window_s", 0.5, "record the quality verdict simulates the model over (judged on its "
                      "second half, every half window)", "s", 1e-3, 100.0),
        ParameterSpec("quality_max_relative_rmse", QUALITY_MAX_RELATIVE_RMSE, "quality poor when the model's RMSE "
                      "reaches this fraction of the measured RMS", "-", 1e-6, 100.0),
        ParameterSpec("quality_max_drift", QUALITY_MAX_DRIFT, "quality poor when b0 or a0 moves by more than this "
                      "fraction in half a window (not settled)", "-", 1e-9, 100.0),
    ]
    for spec in specs_from_dataclass(IdentifierConfig, DOCS, IdentifierConfig(), read_only=("sample_rate_hz",)):
        if isinstance(spec.default, list):
            spec = replace(spec, default=[float(v) for v in spec.default])
        specs.append(replace(spec, choices=CHOICES.get(spec.name, ())))
    return specs


def _msg_array(values: Any) -> array.array:
    return array.array("d", (float(v) for v in values))


class IdentifierNode(NanoposNode):
    """Online identification (see the module docstring)."""

    def __init__(self, node_name: str = "identifier", **kwargs: Any) -> None:
        super().__init__(node_name, identifier_specs(), **kwargs)
        values = self.parameter_values()
        self.validate_parameters(values)
        self.values = dict(values)
        self.axis = str(values["axis"])
        self.sample_rate_hz = float(values["sample_rate_hz"])
        self.identifier = FrameIdentifier(config_from_values(values))
        self.identifier.warm_up()
        self.quality = self._make_quality(values)
        self._frames_since_publish = 0
        self._measurements: OrderedDict[int, frames.MeasurementArrays] = OrderedDict()
        self._actuations: OrderedDict[int, frames.ActuationArrays] = OrderedDict()
        self.unpaired_frames = 0
        self.last_estimate: FrameEstimate | None = None
        self._publisher = self.create_publisher(ParameterEstimates, topics.node_topic(self.axis, "estimates"),
                                                topics.frame_qos())
        self.create_subscription(StageMeasurementFrame, topics.node_topic(self.axis, topics.MEASUREMENT),
                                 self._on_measurement, topics.frame_qos())
        self.create_subscription(ActuationFrame, topics.node_topic(self.axis, topics.ACTUATION),
                                 self._on_actuation, topics.frame_qos())
        self._report()
        measured = self.resolve_topic_name(topics.node_topic(self.axis, topics.MEASUREMENT))
        self.get_logger().info(f"identifier ready: {values['method']} on {measured}"
                               f", fs {self.sample_rate_hz:g} Hz, input {values['input_point']}")

    # -- parameters --------------------------------------------------------------------------------
    def validate_parameters(self, values: Mapping[str, Any]) -> None:
        config_from_values(values)
        self._make_quality(values)

    def _make_quality(self, values: Mapping[str, Any]) -> OnlineQuality:
        chain, hold = record_chain(float(values["filter_cutoff_hz"]) or None, int(values["filter_order"]),
                                   str(values["input_point"]))
        return OnlineQuality(float(values["sample_rate_hz"]), float(values["quality_window_s"]), chain, hold,
                             float(values["quality_max_relative_rmse"]), float(values["quality_max_drift"]))

    def apply_parameters(self, values: Mapping[str, Any]) -> None:
        self.quality = self._make_quality(values)  # a new rule or law: judged afresh
        config = config_from_values(values)
        for line in self.identifier.reconfigure(config):
            self.get_logger().info(line)
        self.identifier.warm_up()
        if values["input_point"] != self.values["input_point"]:
            self._measurements.clear()
            self._actuations.clear()
        self.values = dict(values)

    # -- frames --------------------------------------------------------------------------------------
    def _rejected(self, problem: frame_checks.Rejection | None) -> bool:
        """A malformed frame (nanopos_plant.frame_checks) is dropped and counted (rejected_frames)."""
        if problem is None:
            return False
        self.identifier.counters.rejected_frames += 1
        self.identifier.last_rejection = problem.reason
        self.get_logger().warning(f"rejected: {problem.reason}", throttle_duration_sec=5.0)
        self._report()
        return True

    def _on_measurement(self, msg: StageMeasurementFrame) -> None:
        if self._rejected(frame_checks.measurement_frame_problem(msg)):
            return
        self.apply_pending()  # the frame boundary of this node
        frame = frames.measurement_from_msg(msg)
        if self.values["input_point"] == "actuator":
            self._process(frame.first_sample, frame.applied_voltage, frame.displacement, frame.sample_rate_hz)
            return
        self._measurements[frame.first_sample] = frame
        self._pair()

    def _on_actuation(self, msg: ActuationFrame) -> None:
        if self.values["input_point"] != "command":
            return
        if self._rejected(frame_checks.actuation_frame_problem(msg)):
            return
        self.apply_pending()
        frame = frames.actuation_from_msg(msg)
        self._actuations[frame.first_sample] = frame
        self._pair()

    def _pair(self) -> None:
        for k0 in sorted(set(self._measurements) & set(self._actuations)):
            y, u = self._measurements.pop(k0), self._actuations.pop(k0)
            self._process(k0, u.control_voltage, y.displacement, y.sample_rate_hz)
        for pending in (self._measurements, self._actuations):
            while len(pending) > PENDING_LIMIT:  # the partner never came: count and drop the oldest
                pending.popitem(last=False)
                self.unpaired_frames += 1

    def _process(self, k0: int, u: np.ndarray, y: np.ndarray, fs: float) -> None:
        counters = self.identifier.counters
        faults_before = (counters.gaps, counters.out_of_order, counters.nonfinite_samples, counters.rejected_frames)
        estimate = self.identifier.process(k0, u, y, fs)
        faults_after = (counters.gaps, counters.out_of_order, counters.nonfinite_samples, counters.rejected_frames)
        if faults_after != faults_before:
            self.quality.restart()  # the record the verdict simulates must be one stretch of samples
        if estimate is None:
            self._report()
            return
        if np.all(np.isfinite(u)) and np.all(np.isfinite(y)):  # (the law dropped non-finite samples too)
            self.quality.add(np.asarray(u, dtype=float), np.asarray(y, dtype=float))
        if self.quality.due:
            self.quality.judge(np.asarray(estimate.values[:3], dtype=float))
        estimate = self._with_quality(estimate)
        self.last_estimate = estimate
        self._frames_since_publish += 1
        if self._frames_since_publish >= int(self.values["publish_every_frames"]):
            self._frames_since_publish = 0
            self.publish_estimate(estimate)
        self._report()

    def _with_quality(self, estimate: FrameEstimate) -> FrameEstimate:
        """The estimate's level and message with the quality verdict: only `ok` keeps it OK."""
        verdict = self.quality.last
        if verdict is not None and verdict.verdict == "ok":
            return estimate
        text = ("quality not judged yet (needs "
                f"{self.quality.size / self.quality.fs:g} s of samples and a second judgement)" if verdict is None
                else "quality poor: " + "; ".join(verdict.reasons))
        level = estimate.level if estimate.level == "error" else "warn"
        message = "; ".join(m for m in (estimate.message, text) if m)
        return replace(estimate, level=level, message=message)

    def publish_estimate(self, estimate: FrameEstimate) -> None:
        msg = ParameterEstimates(sample=int(estimate.sample), method=estimate.method,
                                 names=list(ESTIMATE_NAMES), units=list(ESTIMATE_UNITS),
                                 status=_LEVELS[estimate.level][1], status_message=estimate.message)
        msg.header.stamp = frames.stamp(estimate.sample, self.sample_rate_hz)
        msg.header.frame_id = self.axis
        msg.values = _msg_array(estimate.values)
        msg.covariance_diagonal = _msg_array(estimate.covariance_diagonal)
        self._publisher.publish(msg)

    def _report(self) -> None:
        counters = self.identifier.counters.as_dict()
        counters["unpaired_frames"] = self.unpaired_frames
        verdict = self.quality.last
        counters["quality"] = "not judged" if verdict is None else verdict.verdict
        if verdict is not None and math.isfinite(verdict.relative_rmse):
            counters["quality_relative_rmse"] = round(verdict.relative_rmse, 6)
        est = self.last_estimate
        method = self.identifier.config.method
        if est is None:
            level, text = STATUS_OK, f"{method}: waiting for frames"
            if self.identifier.counters.rejected_frames:
                level, text = STATUS_ERROR, f"{method}: {self.identifier.last_rejection}"
        else:
            f0 = est.values[3]
            text = (f"{method}: f0 {f0:.2f} Hz, zeta {est.values[4]:.4g}, dc_gain {est.values[5]:.4g} m/V "
                    f"at sample {est.sample}" if math.isfinite(f0) else f"{method}: a0 <= 0 at sample {est.sample}")
            level = _LEVELS[est.level][0]
            if est.message:
                text += f" ({est.message})"
            faults = [f"{counters[name]} {name.replace('_', ' ')}" for name in
                      ("gaps", "out_of_order", "nonfinite_samples", "rejected_frames", "unpaired_frames")
                      if counters[name]]
            if faults:
                level = max(level, STATUS_WARN)
                text += "; stream: " + ", ".join(faults)
        self.set_status(level, text, counters)


def main() -> None:
    raise SystemExit(run_node(IdentifierNode))


NODE_CLASS = IdentifierNode
