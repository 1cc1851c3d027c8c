"""PI control node for the chapter-4 stage, thesis §4.3 (4.15)–(4.16), e = W_a r − y_m (4.7).

Defaults: Table 4.2 (k_p = 1 V/µm, k_i = 8.33e3 V µm⁻¹ s⁻¹, ω_c = 2π·737) on the Table 4.1
stage (plant_preset table_4_1). The stage's filters are set to the law's order and cut-off.
Parameters: proportional_gain, integral_gain, filter_cutoff_hz, filter_order, reference_filter and
those of `ControllerNode`.
"""
from nanopos_control.laws.proportional_integral import (
    TABLE_4_2,
    ProportionalIntegral,
    ProportionalIntegralParams,
)
from nanopos_control.nodes.controller import ControllerNode, LawBinding, positive

BINDING = LawBinding(
    law_type=ProportionalIntegral,
    params_type=ProportionalIntegralParams,
    docs={
        "proportional_gain": ("proportional gain k_p (4.15)", "V/m", 0.0, 1e12),
        "integral_gain": positive("integral gain k_i (4.15)", "V/(m s)", 1e15),
        "filter_cutoff_hz": positive("cut-off of the stage's W_a = W_r (4.16)", "Hz", 1e6),
        "filter_order": ("Butterworth order of W_a = W_r (4.16)", "", 1, 8),
        "reference_filter": ("filter r by a digital copy of W_a: e = W_a r - y_m (4.7)", "", None, None),
    },
    defaults=lambda preset: TABLE_4_2,
    plant_preset="table_4_1",
)


class ProportionalIntegralControllerNode(ControllerNode):
    """PI control (see the module docstring)."""

    binding = BINDING
    default_name = "pi_controller"


NODE_CLASS = ProportionalIntegralControllerNode
main = ProportionalIntegralControllerNode.main
