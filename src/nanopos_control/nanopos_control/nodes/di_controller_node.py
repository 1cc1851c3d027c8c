"""Damping integral (DI) control node, thesis §3.4.6: u_a = k_i/s (r − y_m) with the stage's filters
W_r = W_a set to the cut-off f_c (3.44)–(3.47). Defaults: Table 3.6 (k_i = 6.68e4 V µm⁻¹ s⁻¹ =
6.68e10 V m⁻¹ s⁻¹, ω_c = 2π·2150) on the Table 3.1 stage.

Parameters: integral_gain [V/(m s)], filter_cutoff_hz [Hz] (set on the stage: filter_cutoff_hz,
filter_order = 2), and those of `ControllerNode` (axis, plant_preset, sample_rate_hz, frame_size,
check_stability, stage_node). Topics: /<axis>/actuation; distributed mode also the lockstep
topics and /<axis>/reference (see nanopos_control.nodes.controller).
"""
from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams
from nanopos_control.nodes.controller import ControllerNode, LawBinding, positive

BINDING = LawBinding(
    law_type=DampingIntegral,
    params_type=DampingIntegralParams,
    docs={
        "integral_gain": positive("integral gain k_i of C_i(s) = k_i/s (3.44)", "V/(m s)", 1e15),
        "filter_cutoff_hz": positive("cut-off f_c of the stage's W_r = W_a (3.45)", "Hz", 1e6),
    },
    defaults=lambda preset: DampingIntegralParams(integral_gain=6.68e10, filter_cutoff_hz=2150.0),  # Table 3.6
)


class DampingIntegralControllerNode(ControllerNode):
    """DI control (see the module docstring)."""

    binding = BINDING
    default_name = "di_controller"


NODE_CLASS = DampingIntegralControllerNode
main = DampingIntegralControllerNode.main
