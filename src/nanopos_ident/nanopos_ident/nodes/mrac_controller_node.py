"""Indirect model reference adaptive control (MRAC) node, thesis chapter 6 (§6.4, Appendix E.1).

    nanopos run nanopos_bringup loop --ros-args -p nodes:="[stage, trajectory, mrac_controller]" \\
        -p preset:=table_6_1_payload -p sample_rate_hz:=40000.0 -p frequency_hz:=50.0 \\
        -p amplitude_m:=3e-6 -p linear_fraction:=1.0

The kernel `nanopos_ident.laws.mrac.ModelReferenceAdaptiveControl` runs the MRC law (E.1) on the
integrator-augmented plant (6.3) with θ̄_c mapped from the estimate θ_p = (b0, a1, a0) of (6.1),
which the integral adaptive law (D.5)–(D.6) updates from the pre-filtered regressor (6.6). The node
calls `update_controller()` at every frame boundary (after the frame's last sample; the law also
maps θ_p → θ̄_c every `controller_update_samples` samples inside the frame) and publishes what it
returns. With `adaptive` false the law is the fixed-parameter MRC at theta0.

Defaults: Table 6.2 (ω_c = 2π·1100, ω_m = ω_l = 2π·900) and §6.4.2 (κ_f = 2, α_0 = 0.001,
Γ = diag(5e6, 5e1, 5e7) in the thesis' µm units, pre-filter (6.6) at f_r = 50 Hz) on the Table 6.1
stage at 40 kHz (plant_preset table_6_1_payload). theta0 is the first mode of the plant preset, or,
for a `*_payload` preset, of its `*_no_payload` twin (§6.5.2: the adaptive law starts from the
no-payload values); the projection box defaults to `default_bounds(theta0)` at start-up.

Topics (axis namespace):
  publishes  /<axis>/estimates  nanopos_msgs/ParameterEstimates, method "mrac", every frame (for its
                                last sample): b0, a1, a0, f0_hz, zeta, dc_gain in m/(s^2 V), 1/s, 1/s^2,
                                Hz, -, m/V; covariance_diagonal the adaptive law's σ̂²T_s diag(R⁻¹) for
                                (b0, a1, a0) and first-order propagation of those variances (cross terms
                                are not available) for f0_hz, zeta, dc_gain (NaN while R is singular and
                                in the fixed-parameter mode); status OK / WARN (an estimate projected to
                                its bounds) / ERROR (an update rejected — non-finite, too stiff, blown
                                up, failed map — the control law keeps its last good parameters), with
                                the law's reason in status_message
             /diagnostics       the same level and reason, with the counters (updates, rejected_updates,
                                projected_samples, rejected_samples), the θ_p in use and the frame's
                                tracking (tracking_rms_error_m, tracking_bound_m, nonfinite_samples)
Status: OK only while the loop is stable and tracking: ERROR (also on the estimates' status) for a
frame whose tracking error r − y is not finite or whose RMS exceeds the largest |r| seen so far (the
loop then tracks worse than holding the stage at zero would: it diverged, as a fixed-parameter MRC
does on a stage far from theta0), whatever the adaptive law says; the law's own errors as above.
             /<axis>/actuation  every frame; distributed mode also the lockstep topics
Parameters (`nanopos param describe /mrac_controller`): theta0, filter_cutoff_hz,
reference_model_cutoff_hz, observer_cutoff_hz (a change rebuilds and restarts the law),
reference_frequency_hz, prefilter_order, band2_gain (the pre-filter), adaptive_gain_thesis,
forgetting_factor, alpha0, bounds_lower, bounds_upper, adaptive, controller_update_samples,
command_limit_v, max_estimate_rate (0 = off) — applied at the next frame boundary, the adaptive
state kept — and those of `ControllerNode` (axis, plant_preset, sample_rate_hz, frame_size,
check_stability: the law at theta0 closed around plant_preset must be stable, stage_node).
The estimates lag the loop by one frame at most: those published for frame j are in use from the
last automatic map inside frame j or from the boundary after it.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from nanopos_control.nodes.controller import ControllerNode, LawBinding, positive
from nanopos_ident.laws.mrac import ModelReferenceAdaptiveControl, MracParams, MracStatus
from nanopos_ident.laws.mrac_settings import THETA_UNITS, MracSettings, TrackingTally, mrac_defaults
from nanopos_ident.laws.mrac_settings import TrackingPort as TrackingPort
from nanopos_ident.laws.regressor import derived_parameters, derived_with_variance
from nanopos_msgs.msg import ParameterEstimates
from nanopos_plant.nodes import frames, topics
from nanopos_plant.nodes.common import STATUS_ERROR, STATUS_OK, STATUS_WARN, params_from_values

ESTIMATES = "estimates"
ESTIMATE_NAMES = ("b0", "a1", "a0", "f0_hz", "zeta", "dc_gain")
ESTIMATE_UNITS = ("m/(s^2 V)", "1/s", "1/s^2", "Hz", "-", "m/V")
_LEVELS = {"ok": (STATUS_OK, ParameterEstimates.STATUS_OK), "warn": (STATUS_WARN, ParameterEstimates.STATUS_WARN),
           "error": (STATUS_ERROR, ParameterEstimates.STATUS_ERROR)}


BINDING = LawBinding(
    law_type=ModelReferenceAdaptiveControl,
    params_type=MracSettings,
    docs={
        "theta0": ("initial estimate / fixed-mode plant [b0, a1, a0] (6.1); a change restarts the law",
                   THETA_UNITS, None, None),
        "bounds_lower": ("lower corner of the projection box of theta_p (D.5)", THETA_UNITS, None, None),
        "bounds_upper": ("upper corner of the projection box of theta_p (D.5)", THETA_UNITS, None, None),
        "filter_cutoff_hz": positive("omega_c/2pi of the stage's W_r = W_a (6.2), Table 6.2; restarts the law",
                                     "Hz", 1e6),
        "reference_model_cutoff_hz": positive("omega_m/2pi of W_m (E.4), Table 6.2; restarts the law", "Hz", 1e6),
        "observer_cutoff_hz": positive("omega_l/2pi of Lambda (E.3), Table 6.2; restarts the law", "Hz", 1e6),
        "reference_frequency_hz": positive("f_r, centre of W_2 of the pre-filter (6.6)", "Hz", 1e6),
        "adaptive_gain_thesis": ("diag Gamma of (D.5) in the thesis' um units (§6.4.2)", "um-based", None, None),
        "forgetting_factor": positive("kappa_f of (D.5), §6.4.2", "1/s", 1e6),
        "alpha0": positive("alpha_0 of the normalisation (D.6), thesis' um units, §6.4.2", "-", 1e6),
        "prefilter_order": ("Butterworth order of each band-pass of (6.6)", "", 1, 8),
        "band2_gain": ("k_2 of the pre-filter (6.6)", "-", 0.0, 1e6),
        "adaptive": ("adapt theta_p (false: fixed-parameter MRC at theta0)", "", None, None),
        "controller_update_samples": ("map theta_p to the control law every N samples (E.5)-(E.6); 0: only at "
                                      "frame boundaries", "samples", 0, 10**7),
        "command_limit_v": positive("|u| beyond this means the loop diverged: restart from theta0", "V", 1e6),
        "max_estimate_rate": ("relative change rate of theta_p counted as divergence; 0 = off", "1/s", 0.0, 1e9),
    },
    defaults=mrac_defaults,
    plant_preset="table_6_1_payload",
)


class MracControllerNode(ControllerNode):
    """MRAC (see the module docstring)."""

    binding = BINDING
    default_name = "mrac_controller"

    def __init__(self, node_name: str | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._estimates_pub = self.create_publisher(
            ParameterEstimates, topics.node_topic(self.axis, ESTIMATES), topics.frame_qos())
        self.last_status = MracStatus()
        self.tracking = TrackingTally()
        self.port = TrackingPort(self.law, self.tracking)  # stepped by the loop (composed) or the lockstep

    def tracking_verdict(self) -> tuple[bool, str, dict[str, Any]]:
        """Whether the frame just stepped tracked within its bound, why not, and the numbers."""
        rms, samples, nonfinite = self.tracking.frame_done()
        bound = self.tracking.reference_max_m
        values = {"tracking_rms_error_m": rms, "tracking_bound_m": bound, "nonfinite_samples": nonfinite,
                  "tracked_samples": samples}
        if nonfinite:
            return False, f"loop diverged: {nonfinite} non-finite tracking errors in the frame", values
        if samples and bound > 0 and rms > bound:
            return False, (f"loop not tracking: RMS error {rms * 1e6:.4g} µm over the frame exceeds the largest "
                           f"|r| {bound * 1e6:.4g} µm"), values
        return True, "", values

    def _params(self, values: Mapping[str, Any]) -> MracParams:
        settings: MracSettings = params_from_values(MracSettings, values)
        return settings.mrac_params()

    def on_frame(self, first_sample: int, n: int) -> None:
        law: ModelReferenceAdaptiveControl = self.port.law
        status = law.update_controller()  # the frame boundary: θ_p → θ̄_c (E.5)–(E.6), the frame's status
        self.last_status = status
        theta = np.asarray(law.theta_p, dtype=float)
        if law.params.adaptive:
            var = np.asarray(law.estimator.covariance_diag, dtype=float)
            var = np.where(np.isfinite(var), var, math.nan)
        else:
            var = np.full(3, math.nan)
        derived = derived_parameters(theta)
        values = [*theta.tolist(), derived["f0_hz"], derived["damping"], derived["dc_gain"]]
        covariance = [*var.tolist(), *derived_with_variance(theta, var)[1][3:]]
        level, msg_level = _LEVELS[status.level]
        k_end = first_sample + n - 1
        mode = "adaptive" if law.params.adaptive else "fixed-parameter MRC"
        tracking, why, tracked = self.tracking_verdict()
        reason = "; ".join(r for r in (why, status.reason) if r)
        if not tracking:
            level, msg_level = _LEVELS["error"]
        message = reason or f"MRAC {mode}: f0 {derived['f0_hz']:.4g} Hz, tracking within its bound"
        msg = ParameterEstimates(sample=int(k_end), method="mrac", names=list(ESTIMATE_NAMES),
                                 units=list(ESTIMATE_UNITS), status=msg_level, status_message=reason)
        msg.header.stamp = frames.stamp(k_end, self.sample_rate_hz)
        msg.values = frames.to_msg_array(values)
        msg.covariance_diagonal = frames.to_msg_array(covariance)
        self._estimates_pub.publish(msg)
        in_use = law.controller_theta_p
        self.set_status(level, message, {
            "updates": status.updates, "rejected_updates": status.rejected_updates,
            "projected_samples": status.projected_samples, "rejected_samples": status.rejected_samples,
            "theta_p_in_use": "[" + ", ".join(f"{v:.6g}" for v in in_use) + "]", "sample": k_end, **tracked})


NODE_CLASS = MracControllerNode
main = MracControllerNode.main
