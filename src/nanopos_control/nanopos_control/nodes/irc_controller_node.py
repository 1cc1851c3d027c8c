"""Integral resonant control (IRC) node, thesis §3.4.3 (3.23)–(3.24).

Defaults: Table 3.3 (D_f = 0.116 µm/V = 1.16e-7 m/V, k_d = 8.75e4 V µm⁻¹ s⁻¹ = 8.75e10 V m⁻¹ s⁻¹,
k_t = 7.12e3 s⁻¹). Parameters: damping_gain, feedthrough, tracking_gain and those of
`ControllerNode`.
"""
from nanopos_control.laws.integral_resonant_control import (
    IntegralResonantControl,
    IntegralResonantControlParams,
)
from nanopos_control.nodes.controller import ControllerNode, LawBinding, positive

BINDING = LawBinding(
    law_type=IntegralResonantControl,
    params_type=IntegralResonantControlParams,
    docs={
        "damping_gain": positive("integral damping gain k_d (3.23)", "V/(m s)", 1e15),
        "feedthrough": positive("feedthrough term D_f (3.23)", "m/V", 1e-3),
        "tracking_gain": positive("tracking integral gain k_t (3.24)", "1/s", 1e9),
    },
    defaults=lambda preset: IntegralResonantControlParams(8.75e10, 0.116e-6, 7.12e3),  # Table 3.3
)


class IntegralResonantControllerNode(ControllerNode):
    """IRC (see the module docstring)."""

    binding = BINDING
    default_name = "irc_controller"


NODE_CLASS = IntegralResonantControllerNode
main = IntegralResonantControllerNode.main
