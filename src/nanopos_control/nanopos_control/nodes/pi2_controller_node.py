"""PI² control with conditional-integrator anti-windup and feed-forward node, thesis §3.6
(3.56)–(3.65).

Defaults (§3.6): the DI tuning k_i = 6.68e4 V µm⁻¹ s⁻¹ with ω_c = 2π·2150 (Table 3.6),
k_p = 1 V/µm, k_ii = 8.0e7 V µm⁻¹ s⁻² ("the maximum … robustly stable"), β_c = 1 V, μ = 1 and the
feed-forward 1/K = 1/G_w(0) of the plant preset (3.57). The law states no stage requirement, so
this node carries the filter it relies on: `filter_cutoff_hz`, `filter_order` (set on the stage
and used by the closed-loop check). Parameters: proportional_gain, integral_gain,
double_integral_gain, feedback_limit_v, threshold, feedforward_gain, filter_cutoff_hz,
filter_order and those of `ControllerNode`.
"""
from collections.abc import Mapping
from typing import Any

from nanopos_control.laws.pi_squared import PISquared, PISquaredParams
from nanopos_control.nodes.controller import ControllerNode, LawBinding, positive
from nanopos_plant.models.presets import StagePreset
from nanopos_plant.nodes.common import ParameterSpec

UM = 1e-6


def _defaults(preset: StagePreset) -> PISquaredParams:
    return PISquaredParams(proportional_gain=1.0 / UM, integral_gain=6.68e4 / UM, double_integral_gain=8.0e7 / UM,
                           feedback_limit_v=1.0, threshold=1.0, feedforward_gain=1.0 / preset.model.dc_gain())


def _requirements(values: Mapping[str, Any]) -> dict[str, Any]:
    return {"filter_cutoff_hz": float(values["filter_cutoff_hz"]), "filter_order": int(values["filter_order"])}


BINDING = LawBinding(
    law_type=PISquared,
    params_type=PISquaredParams,
    docs={
        "proportional_gain": positive("proportional gain k_p (3.56)", "V/m", 1e12),
        "integral_gain": positive("integral gain k_i (3.56)", "V/(m s)", 1e15),
        "double_integral_gain": positive("double integral gain k_ii (3.56)", "V/(m s^2)", 1e20),
        "feedback_limit_v": positive("limit beta_c of the feedback output |u_c| (3.60)", "V", 1e3),
        "threshold": positive("saturation threshold mu of the sliding variable (3.58)-(3.60)", "-", 1e6),
        "feedforward_gain": ("feed-forward 1/K = 1/G_w(0) (3.57); 0 disables it", "V/m", 0.0, 1e12),
    },
    defaults=_defaults,
    extra_specs=(
        ParameterSpec("filter_cutoff_hz", 2150.0, "cut-off of the stage's W_r = W_a this tuning relies on "
                      "(Table 3.6)", "Hz", 1.0, 1e6),
        ParameterSpec("filter_order", 2, "Butterworth order of W_r = W_a (3.45)", "", 1, 8),
    ),
    extra_requirements=_requirements,
)


class PISquaredControllerNode(ControllerNode):
    """PI² control (see the module docstring)."""

    binding = BINDING
    default_name = "pi2_controller"


NODE_CLASS = PISquaredControllerNode
main = PISquaredControllerNode.main
