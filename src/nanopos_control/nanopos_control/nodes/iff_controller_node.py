"""Dual-sensor integral force feedback (IFF) node, thesis §3.4.4 (3.27)–(3.34).

Defaults: Table 3.4 (k_i = 1.37e5 V µm⁻¹ s⁻¹ = 1.37e11 V m⁻¹ s⁻¹), ω_f = 2π·50 (§3.4.4) and
λ = |G_w(0)/G_f(0)| (3.30) of the plant preset's model. Uses the displacement and force-sensor
channels. Parameters: integral_gain, force_scale, split_frequency_hz and those of
`ControllerNode`.
"""
import control

from nanopos_control.laws.integral_force_feedback import (
    SPLIT_FREQUENCY_HZ,
    IntegralForceFeedback,
    IntegralForceFeedbackParams,
    force_scale,
)
from nanopos_control.nodes.controller import ControllerNode, LawBinding, positive
from nanopos_plant.models.presets import StagePreset


def _defaults(preset: StagePreset) -> IntegralForceFeedbackParams:
    model = preset.model
    if model.force is None:
        raise ValueError(f"plant_preset {preset.name} has no force sensor (3.4); IFF needs one (table_3_1)")
    lam = force_scale(model.dc_gain(), float(control.dcgain(model.force_state_space())))  # (3.30)
    return IntegralForceFeedbackParams(1.37e11, float(lam), SPLIT_FREQUENCY_HZ)  # Table 3.4


BINDING = LawBinding(
    law_type=IntegralForceFeedback,
    params_type=IntegralForceFeedbackParams,
    docs={
        "integral_gain": positive("integral gain k_i (3.27)", "V/(m s)", 1e15),
        "force_scale": positive("lambda = |G_w(0)/G_f(0)|, force voltage to displacement (3.30)", "m/V", 1e6),
        "split_frequency_hz": positive("splitting-filter frequency omega_f/2pi (3.28)-(3.29)", "Hz", 1e5),
    },
    defaults=_defaults,
)


class IntegralForceFeedbackControllerNode(ControllerNode):
    """IFF (see the module docstring)."""

    binding = BINDING
    default_name = "iff_controller"


NODE_CLASS = IntegralForceFeedbackControllerNode
main = IntegralForceFeedbackControllerNode.main
