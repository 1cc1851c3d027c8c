"""Positive position feedback (PPF) with integral tracking node, thesis §3.4.2 (3.18)–(3.21).

Defaults: Table 3.2 (k_d = 2.32e8 V µm⁻¹ s⁻² = 2.32e14 V m⁻¹ s⁻², ζ_d = 0.564, ω_d = 2π·1470,
k_t = 2.31e4 s⁻¹). Parameters: damping_gain, damping_ratio, damping_frequency_hz, tracking_gain
and those of `ControllerNode`.
"""
from nanopos_control.laws.positive_position_feedback import PositivePositionFeedback, PositivePositionFeedbackParams
from nanopos_control.nodes.controller import ControllerNode, LawBinding, positive

BINDING = LawBinding(
    law_type=PositivePositionFeedback,
    params_type=PositivePositionFeedbackParams,
    docs={
        "damping_gain": positive("feedback filter gain k_d (3.18)", "V/(m s^2)", 1e20),
        "damping_ratio": positive("damping ratio zeta_d of the PPF filter (3.18)", "-", 10.0),
        "damping_frequency_hz": positive("PPF filter frequency omega_d/2pi (3.18)", "Hz", 1e6),
        "tracking_gain": positive("tracking integral gain k_t (3.19)", "1/s", 1e9),
    },
    defaults=lambda preset: PositivePositionFeedbackParams(2.32e14, 0.564, 1470.0, 2.31e4),  # Table 3.2
)


class PositivePositionFeedbackControllerNode(ControllerNode):
    """PPF control (see the module docstring)."""

    binding = BINDING
    default_name = "ppf_controller"


NODE_CLASS = PositivePositionFeedbackControllerNode
main = PositivePositionFeedbackControllerNode.main
