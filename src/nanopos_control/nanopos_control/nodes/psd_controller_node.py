"""Passive shunt damping (PSD) with integral tracking node, thesis §3.4.5 (3.36)–(3.37).

The law's shunt Z(s) = sL + R is installed on the stage (stage parameters shunt_inductance_h,
shunt_resistance_ohm). Defaults: Table 3.5 (L = 49.5 mH, R = 613 Ω, k_i = 7.50e4 V µm⁻¹ s⁻¹ =
7.5e10 V m⁻¹ s⁻¹). Parameters: integral_gain, shunt_inductance_h, shunt_resistance_ohm and those
of `ControllerNode`.
"""
from nanopos_control.laws.passive_shunt_damping import PassiveShuntDamping, PassiveShuntDampingParams
from nanopos_control.nodes.controller import ControllerNode, LawBinding, positive

BINDING = LawBinding(
    law_type=PassiveShuntDamping,
    params_type=PassiveShuntDampingParams,
    docs={
        "integral_gain": positive("tracking integral gain k_i (3.37)", "V/(m s)", 1e15),
        "shunt_inductance_h": positive("shunt inductance L of Z(s) = sL + R (3.36)", "H", 100.0),
        "shunt_resistance_ohm": positive("shunt resistance R (3.36)", "Ohm", 1e9),
    },
    defaults=lambda preset: PassiveShuntDampingParams(7.5e10, 49.5e-3, 613.0),  # Table 3.5
)


class PassiveShuntDampingControllerNode(ControllerNode):
    """PSD (see the module docstring)."""

    binding = BINDING
    default_name = "psd_controller"


NODE_CLASS = PassiveShuntDampingControllerNode
main = PassiveShuntDampingControllerNode.main
