"""Integral control node, thesis §3.4.1: u_a = k_i/s (r − y_m).

Default k_i: half the bound k_i* = 2 ζ ω³ / β (3.16) of the plant preset's dominant (largest
static gain) mode — a choice: the thesis tabulates no integral-only tuning. Parameters:
integral_gain [V/(m s)] and those of `ControllerNode`.
"""
from nanopos_control.laws.integral import Integral, IntegralParams, integral_gain_limit
from nanopos_control.nodes.controller import ControllerNode, LawBinding, positive
from nanopos_plant.models.presets import StagePreset


def _defaults(preset: StagePreset) -> IntegralParams:
    mode = max(preset.model.modes, key=lambda m: m.static_gain)
    return IntegralParams(0.5 * integral_gain_limit(mode.gain, mode.damping, mode.natural_frequency))  # (3.16)


BINDING = LawBinding(
    law_type=Integral,
    params_type=IntegralParams,
    docs={"integral_gain": positive("integral gain k_i of C_i(s) = k_i/s (§3.4.1)", "V/(m s)", 1e15)},
    defaults=_defaults,
)


class IntegralControllerNode(ControllerNode):
    """Integral control (see the module docstring)."""

    binding = BINDING
    default_name = "integral_controller"


NODE_CLASS = IntegralControllerNode
main = IntegralControllerNode.main
