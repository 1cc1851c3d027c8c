"""Plug-in repetitive control (RC) node, thesis §4.3.1 (4.5)–(4.10), around a PI (§4.3.2) or DI law.

    nanopos run nanopos_bringup loop --ros-args -p nodes:="[stage, trajectory, rc_controller]" \\
        -p preset:=table_4_1 -p sample_rate_hz:=100000.0 -p frequency_hz:=25.0 -p reference_period_s:=0.04

The kernel `nanopos_control.laws.repetitive.RepetitiveControl` adds p = Γē (4.6) to the error of
the inner damping-tracking law (4.7). `inner` (read-only) picks that law:
  pi (default)  the modified PI of (4.15)–(4.17) with Table 4.2 (k_p = 1 V/µm, k_i = 8.33e3 V µm⁻¹ s⁻¹,
                ω_c = 2π·737) and the RC block of Table 4.3 (Q 6th order at 2 kHz, W_T 6th order,
                k_T = 0.45, ω_T = 2π·580), τ_δ = 3.07709e-4 s (Table 4.4 at 25 Hz), τ_p = 0.04 s;
  di            DI (3.44) with k_i = 6e9 V m⁻¹ s⁻¹, ω_c = 2π·737 and Q = W_T at 300 Hz, k_T = 0.3 —
                a choice (the thesis tunes RC for PI only) that meets (4.9) on table_4_1: DI's T̄
                resonates near 700 Hz, where Table 4.3's Q ≈ 1 gives ‖Q − T̄R‖∞ = 1.12.
On the Table 4.1 stage (plant_preset table_4_1, 100 kHz).

The reference period. The internal model repeats with τ̃_p = reference_period_s − delay_advance_s,
so reference_period_s must equal the trajectory's period (1/frequency_hz of the trajectory node).
Keep them consistent by setting both, in one params file (`/**: frequency_hz: 25.0` beside
`/rc_controller: reference_period_s: 0.04`) or one command; or, in the composed mode, set
`follow_trajectory` to the trajectory node's name (e.g. /trajectory): at the end of every frame the
node reads that node's frequency_hz and, when it changed, sets reference_period_s = 1/frequency_hz
(validated like a user's change, so a period over max_period_s is rejected and the reason shown on
/diagnostics). The trajectory's change applies at a frame boundary, the RC's at the next one: the
delay line keeps its history and the internal model re-fills with the new period within one
period. A node running alone (distributed mode) cannot see the trajectory's parameters: set both.

Parameters (`nanopos param describe /rc_controller`):
  reference_period_s  τ_p (4.5); a change calls `set_period`, which re-sizes the delay line inside
                      the buffer; a period over max_period_s is rejected naming both
  delay_advance_s     τ_δ of τ̃_p = τ_p − τ_δ (Table 4.4)
  q_order, q_cutoff_hz, wt_order, wt_cutoff_hz, wt_gain   Q, W_T, k_T (Table 4.3), live
  max_period_s, delay_filter, delay_filter_order, inner   read-only (structural: buffer and interpolator)
  the inner law's gains (pi: proportional_gain, integral_gain, filter_cutoff_hz, filter_order,
  reference_filter; di: integral_gain, filter_cutoff_hz), live; the filter is set on the stage
  follow_trajectory   "" (off) or the trajectory node whose frequency_hz sets reference_period_s
                      (composed mode)
  and those of `ControllerNode` (axis, plant_preset, sample_rate_hz, frame_size, check_stability,
  stage_node).
Validation (with check_stability): the inner loop on plant_preset must be stable (the pole is
named) and the RC block must meet the nominal small-gain condition (4.9) ‖Q − T̄R‖∞ < 1 with T̄ of
that loop — sufficient, not necessary, so it is conservative; the old values stay on a rejection.
Topics: /<axis>/actuation; distributed mode also /<axis>/reference and the lockstep topics.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from rclpy.parameter import Parameter

from nanopos_control import schemes
from nanopos_control.laws.damping_integral import DampingIntegralParams
from nanopos_control.laws.fractional_delay import DELAY_FILTERS
from nanopos_control.laws.proportional_integral import TABLE_4_2, ProportionalIntegralParams
from nanopos_control.laws.repetitive_loop import RepetitiveLoop, RepetitiveLoopParams, RepetitiveSettings
from nanopos_control.nodes.controller import ControllerNode, LawBinding, positive
from nanopos_plant.models.presets import StagePreset
from nanopos_plant.nodes.common import STATUS_OK, STATUS_WARN, ParameterSpec, params_from_values, specs_from_dataclass

# The inner laws RC plugs into: the registry's (nanopos_control.schemes, `inner_law`); this node adds the
# parameter documentation and defaults of each (INNER_SETUP below must cover them, checked on import).
INNER_LAWS = schemes.inner_law_names()
RC_DOCS: dict[str, tuple[str, str, float | None, float | None]] = {
    "reference_period_s": positive("period tau_p of the reference (4.5); must equal the trajectory's "
                                   "1/frequency_hz; a change re-sizes the delay line", "s", 1e3),
    "delay_advance_s": ("tau_delta of the modified delay tau_p - tau_delta (4.6), Table 4.4", "s", 0.0, 1e3),
    "q_order": ("order of the unity-gain Butterworth Q (§4.4.2)", "", 1, 12),
    "q_cutoff_hz": positive("cut-off omega_Q/2pi of Q (Table 4.3)", "Hz", 1e6),
    "wt_order": ("order of the Butterworth W_T (§4.4.2), <= q_order", "", 1, 12),
    "wt_cutoff_hz": positive("cut-off omega_T/2pi of W_T (Table 4.3)", "Hz", 1e6),
    "wt_gain": positive("k_T: W_T(0) = 1/k_T, R = W_T^-1 Q (4.10), Table 4.3", "-", 100.0),
    "max_period_s": positive("longest tau_p the delay buffer holds (structural)", "s", 100.0),
    "delay_filter": (f"fractional-delay realisation: {' | '.join(DELAY_FILTERS)}", "", None, None),
    "delay_filter_order": ("order of the fractional-delay interpolator", "", 1, 20),
}
RC_READ_ONLY = ("max_period_s", "delay_filter", "delay_filter_order")
PI_DOCS: dict[str, tuple[str, str, float | None, float | None]] = {
    "proportional_gain": ("inner PI: proportional gain k_p (4.15)", "V/m", 0.0, 1e12),
    "integral_gain": positive("inner PI: integral gain k_i (4.15)", "V/(m s)", 1e15),
    "filter_cutoff_hz": positive("inner PI: cut-off of the stage's W_a = W_r (4.16)", "Hz", 1e6),
    "filter_order": ("inner PI: Butterworth order of W_a = W_r (4.16)", "", 1, 8),
    "reference_filter": ("inner PI: e = W_a r - y_m (4.7)", "", None, None),
}
DI_DOCS: dict[str, tuple[str, str, float | None, float | None]] = {
    "integral_gain": positive("inner DI: integral gain k_i (3.44)", "V/(m s)", 1e15),
    "filter_cutoff_hz": positive("inner DI: cut-off of the stage's W_r = W_a (3.45)", "Hz", 1e6),
}
DI_DEFAULT = DampingIntegralParams(integral_gain=6.0e9, filter_cutoff_hz=737.0)
DI_RC_DEFAULT = RepetitiveSettings(q_cutoff_hz=300.0, wt_cutoff_hz=300.0, wt_gain=0.3)
INNER_TYPES: dict[str, type] = {"pi": ProportionalIntegralParams, "di": DampingIntegralParams}
# inner law -> (its parameter docs, its defaults, the RC block's defaults around it)
INNER_SETUP: dict[str, tuple[Mapping[str, tuple[str, str, float | None, float | None]], Any, RepetitiveSettings]] = {
    "pi": (PI_DOCS, TABLE_4_2, RepetitiveSettings()), "di": (DI_DOCS, DI_DEFAULT, DI_RC_DEFAULT)}
if set(INNER_SETUP) != set(INNER_LAWS) or set(INNER_TYPES) != set(INNER_LAWS):
    raise ImportError(f"rc_controller: the registry's inner laws {INNER_LAWS} need docs and defaults here "
                      f"(INNER_SETUP has {tuple(INNER_SETUP)})")


def _binding(inner: str) -> LawBinding:
    docs, defaults, rc_defaults = INNER_SETUP[inner]

    def rc_defaults_for(preset: StagePreset) -> RepetitiveSettings:
        return rc_defaults

    return LawBinding(
        law_type=RepetitiveLoop,
        params_type=RepetitiveSettings,
        docs=RC_DOCS,
        defaults=rc_defaults_for,
        plant_preset="table_4_1",
        read_only=RC_READ_ONLY,
        extra_specs=tuple(specs_from_dataclass(INNER_TYPES[inner], docs, defaults)) + (
            ParameterSpec("follow_trajectory", "", "composed mode: trajectory node whose frequency_hz sets "
                          "reference_period_s = 1/frequency_hz (e.g. /trajectory); empty: off"),),
    )


BINDINGS = {name: _binding(name) for name in INNER_LAWS}


class RepetitiveControllerNode(ControllerNode):
    """RC around PI or DI (see the module docstring)."""

    binding = BINDINGS["pi"]
    default_name = "rc_controller"

    def choose_binding(self) -> None:
        self.declare_specs([ParameterSpec("inner", "pi", "inner damping-tracking law the RC block plugs into "
                                          "(4.7)", read_only=True, choices=INNER_LAWS)])
        inner = str(self.get_parameter("inner").value)
        if inner not in BINDINGS:
            raise ValueError(f"inner must be one of {', '.join(INNER_LAWS)}, got {inner!r}")
        self.binding = BINDINGS[inner]

    def __init__(self, node_name: str | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._followed_hz: float | None = None
        self.get_logger().info(f"RC around {self._applied['inner']}: period {self._applied['reference_period_s']:g} s, "
                               f"delay line {self.law.delay_samples:.3f} samples")

    # -- parameters -------------------------------------------------------------------------------
    def _params(self, values: Mapping[str, Any]) -> RepetitiveLoopParams:
        settings = params_from_values(RepetitiveSettings, values)
        inner = params_from_values(INNER_TYPES[str(values["inner"])], values)
        return RepetitiveLoopParams(settings.repetitive_params(), inner)

    def _instability(self, law: Any, values: Mapping[str, Any], old: Mapping[str, Any] | None) -> str | None:
        from nanopos_control.analysis import close_loop, instability_reason
        from nanopos_control.analysis_ch4 import criterion_4_9, rc_frequency_data

        plant = str(values["plant_preset"])
        inner = instability_reason(law.inner, plant, self.changed_parameters(values, old), values=values,
                                   plant_name=plant, loop=f"inner {values['inner']} loop")
        if inner is not None:
            return inner
        what, verb = self.changed_names(values, old)
        norm = criterion_4_9(rc_frequency_data(law.rc.params, close_loop(law.inner, plant)))
        if not norm < 1.0:
            return (f"{what} {verb} the RC loop on {plant} fail the stability condition (4.9): "
                    f"||Q - T R||_inf = {norm:.3g} >= 1")
        return None

    def apply_parameters(self, values: Mapping[str, Any]) -> None:
        period_changed = values["reference_period_s"] != self._applied["reference_period_s"]
        super().apply_parameters(values)
        if period_changed:
            self.get_logger().info(f"reference period {values['reference_period_s']:g} s: delay line "
                                   f"{self.law.delay_samples:.3f} samples")

    # -- following the trajectory's frequency -------------------------------------------------------
    def on_frame(self, first_sample: int, n: int) -> None:
        """Composed mode: at each frame's end, follow the trajectory node's frequency_hz (if set)."""
        followed = str(self._applied["follow_trajectory"])
        if not followed:
            self._followed_hz = None
            return
        peer = self.composed_peers.get("/" + followed.lstrip("/"))
        if peer is None or not peer.has_parameter("frequency_hz"):
            if self.composed_peers:
                self.set_status(STATUS_WARN, f"follow_trajectory: no node {followed} with frequency_hz in this loop")
            return
        frequency = float(peer.get_parameter("frequency_hz").value)
        if frequency == self._followed_hz:
            return
        self._followed_hz = frequency
        if not frequency > 0:
            self.set_status(STATUS_WARN, f"{followed} frequency_hz {frequency:g}: no period to follow")
            return
        period = 1.0 / frequency
        if period == self._applied["reference_period_s"]:
            return
        result = self.set_parameters([Parameter("reference_period_s", value=period)])[0]
        if result.successful:
            self.set_status(STATUS_OK, f"following {followed}: reference_period_s {period:g} s")
        else:
            self.get_logger().warning(f"{followed} frequency_hz {frequency:g}: {result.reason}")
            self.set_status(STATUS_WARN, f"cannot follow {followed} frequency_hz {frequency:g}: {result.reason}")


NODE_CLASS = RepetitiveControllerNode
main = RepetitiveControllerNode.main
