"""Model reference control (MRC) node, thesis §3.4.7 (3.49)–(3.55), Appendix E.

Defaults: Table 3.7 (ω_c = 2π·3000, ω_m = 2π·2000, ω_l = 2π·2250) with the nominal plant (3.49)
truncated to the plant preset's dominant mode (the piston mode of Table 3.1). The stage's filters
are set to ω_c. Parameters: plant_gain, plant_damping, plant_stiffness, filter_cutoff_hz,
reference_model_cutoff_hz, observer_cutoff_hz and those of `ControllerNode`.
"""
from typing import Any, cast

from nanopos_control.laws.model_reference import ModelReferenceControl, ModelReferenceParams
from nanopos_control.nodes.controller import ControllerNode, LawBinding, positive
from nanopos_plant.models.presets import StagePreset


def _defaults(preset: StagePreset) -> ModelReferenceParams:
    modes = preset.model.modes
    dominant = 1 if len(modes) > 1 else 0  # Table 3.1: mode 2 is the piston mode (§3.2.1)
    return ModelReferenceParams.table_3_7(cast(Any, modes), dominant_index=dominant)


BINDING = LawBinding(
    law_type=ModelReferenceControl,
    params_type=ModelReferenceParams,
    docs={
        "plant_gain": positive("nominal plant gain b_0 (3.49)", "m/(s^2 V)", 1e12),
        "plant_damping": positive("nominal plant a_1 = 2 zeta omega_0 (3.49)", "1/s", 1e7),
        "plant_stiffness": positive("nominal plant a_0 = omega_0^2 (3.49)", "1/s^2", 1e14),
        "filter_cutoff_hz": positive("cut-off omega_c/2pi of the stage's W_r = W_a", "Hz", 1e6),
        "reference_model_cutoff_hz": positive("reference model W_m cut-off omega_m/2pi", "Hz", 1e6),
        "observer_cutoff_hz": positive("observer polynomial Lambda radius omega_l/2pi", "Hz", 1e6),
    },
    defaults=_defaults,
)


class ModelReferenceControllerNode(ControllerNode):
    """MRC (see the module docstring)."""

    binding = BINDING
    default_name = "mrc_controller"


NODE_CLASS = ModelReferenceControllerNode
main = ModelReferenceControllerNode.main
