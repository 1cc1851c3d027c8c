"""Adaptive hysteresis compensation node (feed-forward), thesis §2.3, §2.5, §2.7 (2.9), (2.11)–(2.17).

    nanopos run nanopos_bringup loop --ros-args \\
        -p nodes:="[stage, trajectory, hysteresis_compensator, di_controller]" \\
        -p preset:=table_2_1 -p plant_preset:=table_2_1 -p sample_rate_hz:=50000.0 -p hysteresis_enabled:=true

The kernel `nanopos_control.laws.hysteresis_compensation.HysteresisCompensation` turns r into the
compensated voltage u_h = (K̂ u' − η̂_h)/c (2.11), u' = r/K̂ (+ the optional integral action (2.37)),
with the observer η̂_h of (2.13) and online RLS estimates of θ = [α, β, γ] (2.14)–(2.17) and of K
(2.9). It is a feed-forward element of the sample cycle (step 3): composed alone with the stage and
the trajectory the loop is open (nodes: [stage, trajectory, hysteresis_compensator]); with a
feedback node (di_controller, pi_controller, ...) the feedback law adds its output to u_h.

Defaults: the estimators start at the Table 2.1 "5.0 µm @ 5.0 Hz" set (as the runs of §2.4.1) moved
onto `plant_preset` as the stage node moves it (`on_stage`: β, γ scaled to the preset's DC gain,
K̂(0) = that gain; default table_2_1 at 50 kHz, where the row is unchanged), W_p at 2.5 kHz (§2.5),
κ_f = 2 1/s.

Topics (axis namespace):
  publishes  /<axis>/hysteresis  nanopos_msgs/HysteresisState, every frame: `disturbance` holds, per
                                 sample, the compensator's estimate of the input disturbance
                                 d̂_u = η̂/K̂ − u_h = u' − u_h (2.34)–(2.36), η̂ = c u_h + η̂_h the
                                 observed hysteretic displacement (NaN with compensate = false: the
                                 observer does not run); alpha, beta, gamma, linear_gain the current
                                 estimates α̂ (1/V), β̂ (m/V), γ̂ (m/V²), K̂ (m/V) at the frame's end
             /<axis>/estimates   nanopos_msgs/ParameterEstimates, method "hysteresis_rls", every frame:
                                 alpha, beta, gamma, gain (K̂), c (2.4) with units and the RLS
                                 covariance diagonal (NaN for c); status WARN while θ̂ updates are
                                 rejected by the §2.2.1 conditions (the last valid set is kept)
             /<axis>/actuation   (when no feedback node is composed) and /diagnostics
Parameters: every HysteresisCompensationParams field (`nanopos param describe
/hysteresis_compensator` lists units and ranges); the initial estimates and measurement_channel are
read-only (the estimators are scaled by them); the rest apply at the next frame boundary and keep
the estimates and the observer state. Plus those of `ControllerNode` (axis, plant_preset,
sample_rate_hz, frame_size, check_stability, stage_node). Estimates published for a frame hold for
its last sample; they are used by the law from the next sample on (no lag inside the loop).
"""
from __future__ import annotations

import math
from typing import Any

from nanopos_control.law_ports import DisturbanceRecordingPort
from nanopos_control.laws.hysteresis_compensation import HysteresisCompensation, HysteresisCompensationParams
from nanopos_control.nodes.controller import ControllerNode, LawBinding, positive
from nanopos_msgs.msg import HysteresisState, ParameterEstimates
from nanopos_plant.models.hysteresis import table_2_1_params
from nanopos_plant.models.presets import StagePreset
from nanopos_plant.nodes import frames, topics
from nanopos_plant.nodes.common import STATUS_OK, STATUS_WARN

HYSTERESIS = "hysteresis"
ESTIMATES = "estimates"
START_SET = "5um_5hz"  # §2.4.1: every adaptive run starts from this Table 2.1 row
ESTIMATE_NAMES = ("alpha", "beta", "gamma", "gain", "c")
ESTIMATE_UNITS = ("1/V", "m/V", "m/V^2", "m/V", "m/V")


def _defaults(preset: StagePreset) -> HysteresisCompensationParams:
    start = table_2_1_params(START_SET).on_stage(float(preset.model.dc_gain()))  # as the stage node places it
    return HysteresisCompensationParams.from_hysteresis(start)


BINDING = LawBinding(
    law_type=HysteresisCompensation,
    params_type=HysteresisCompensationParams,
    docs={
        "initial_alpha": positive("initial estimate alpha(0) of (2.1), (2.15)", "1/V", 1e3),
        "initial_beta": positive("initial estimate beta(0) of (2.1), (2.15)", "m/V", 1e-3),
        "initial_gamma": positive("initial estimate gamma(0) of (2.1), (2.15)", "m/V^2", 1e-3),
        "initial_gain": positive("initial estimate K(0) of the linear feed-forward (2.9)", "m/V", 1e-3),
        "compensate": ("apply the compensation (2.11); false: linear feed-forward (2.9) only", "", None, None),
        "adapt_hysteresis": ("RLS of theta = [alpha, beta, gamma] (2.14)-(2.17)", "", None, None),
        "adapt_gain": ("RLS of K (2.9)", "", None, None),
        "filter_cutoff_hz": positive("cut-off of the first-order W_p of z and phi (§2.5)", "Hz", 1e6),
        "highpass_cutoff_hz": ("high-pass on z and phi against a bias (§2.5); 0 = off", "Hz", 0.0, 1e6),
        "forgetting_rate": ("forgetting rate kappa_f of the theta RLS (D.3)", "1/s", 0.0, 1e6),
        "initial_covariance": positive("P(0) = p0 I of the scaled theta RLS (D.3)", "-", 1e6),
        "covariance_limit": positive("bound R0 on trace P, >= 3 p0 (D.1)", "-", 1e9),
        "gain_forgetting_rate": ("forgetting rate kappa_f of the K RLS (D.3)", "1/s", 0.0, 1e6),
        "gain_initial_covariance": positive("P_K(0) of the K RLS, relative (D.1)", "-", 1e6),
        "integral_gain": ("integral action k_i of u' = u + k_i int(r - w) (2.37); 0 = pure feed-forward",
                          "V/(m s)", 0.0, 1e15),
        "measurement_channel": ("measured w the estimators use (StageSample field)", "", None, None),
        "voltage_derivative": ("u-dot in phi: analytic (from r-dot, §2.5) or difference (of u_a)", "", None, None),
        "parameter_smoothing_s": ("time constant of the lag from theta-hat to the compensator", "s", 0.0, 1e3),
        "error_dead_zone": ("dead zone g0 on the normalised RLS error |z - theta^T phi|/m (§6.6.2); 0 = off",
                            "m/s", 0.0, 1e3),
        "ratio_min": ("lower bound of the P-metric projection of gamma/(alpha beta), >= 1 (§2.2.1, §6.6.2); "
                      "0 = 1; needs ratio_max > 0", "1", 0.0, 2.0),
        "ratio_max": ("upper bound of the P-metric projection of gamma/(alpha beta), <= 2 (§2.2.1, §6.6.2); "
                      "0 = off", "1", 0.0, 2.0),
    },
    defaults=_defaults,
    plant_preset="table_2_1",
    role="feedforward",
    read_only=("initial_alpha", "initial_beta", "initial_gamma", "initial_gain", "measurement_channel"),
)


class HysteresisCompensatorNode(ControllerNode):
    """Feed-forward hysteresis compensation (see the module docstring)."""

    binding = BINDING
    default_name = "hysteresis_compensator"

    def __init__(self, node_name: str | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.port = DisturbanceRecordingPort(self.law)
        self._hysteresis_pub = self.create_publisher(
            HysteresisState, topics.node_topic(self.axis, HYSTERESIS), topics.frame_qos())
        self._estimates_pub = self.create_publisher(
            ParameterEstimates, topics.node_topic(self.axis, ESTIMATES), topics.frame_qos())
        self._rejected_seen = 0.0

    def on_frame(self, first_sample: int, n: int) -> None:
        port = self.port
        assert isinstance(port, DisturbanceRecordingPort)
        law: HysteresisCompensation = port.law
        est = law.estimates()
        k_end = first_sample + n - 1
        disturbance, port.disturbance = port.disturbance[-n:], []
        state = HysteresisState(first_sample=int(first_sample), sample_rate_hz=float(self.sample_rate_hz),
                                alpha=float(est["alpha"]), beta=float(est["beta"]), gamma=float(est["gamma"]),
                                linear_gain=float(est["gain"]))
        state.header.stamp = frames.stamp(first_sample, self.sample_rate_hz)
        state.disturbance = frames.to_msg_array(disturbance)
        self._hysteresis_pub.publish(state)

        rejected = est["rejected_updates"]
        new_rejections = rejected > self._rejected_seen
        self._rejected_seen = rejected
        status, message = STATUS_OK, "estimates valid"
        if new_rejections:
            status, message = STATUS_WARN, (f"{int(rejected)} theta updates rejected so far: they break the "
                                            "conditions of §2.2.1; the last valid set is kept")
        variances = law.estimate_variances()
        cov_si = [variances["alpha"], variances["beta"], variances["gamma"], variances["gain"], math.nan]
        msg = ParameterEstimates(sample=int(k_end), method="hysteresis_rls", names=list(ESTIMATE_NAMES),
                                 units=list(ESTIMATE_UNITS),
                                 status=ParameterEstimates.STATUS_WARN if new_rejections else
                                 ParameterEstimates.STATUS_OK, status_message="" if not new_rejections else message)
        msg.header.stamp = frames.stamp(k_end, self.sample_rate_hz)
        msg.values = frames.to_msg_array([est["alpha"], est["beta"], est["gamma"], est["gain"], est["c"]])
        msg.covariance_diagonal = frames.to_msg_array(cov_si)
        self._estimates_pub.publish(msg)
        self.set_status(status, message, {"alpha": f"{est['alpha']:.6g}", "beta": f"{est['beta']:.6g}",
                                          "gamma": f"{est['gamma']:.6g}", "gain": f"{est['gain']:.6g}",
                                          "rejected_updates": int(rejected), "sample": k_end})


NODE_CLASS = HysteresisCompensatorNode
main = HysteresisCompensatorNode.main
