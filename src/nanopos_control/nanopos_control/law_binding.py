"""What a controller node declares about its law, without ROS (issue 22 item 3): `LawBinding` (the law,
its params dataclass, their documentation, the thesis tuning per preset), the parameter specs a
controller node declares from it (`base_specs`, `law_specs`) and `positive`, the docs entry of a
parameter that must be > 0. `nanopos_control.nodes.controller.ControllerNode` runs a binding over
DDS; `nanopos_tools.names` and the scheme registry read the same specs.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from nanopos_plant.models.presets import StagePreset, preset_names
from nanopos_plant.parameter_spec import ParameterSpec, specs_from_dataclass

Docs = Mapping[str, tuple[str, str, float | None, float | None]]


@dataclass(frozen=True)
class LawBinding:
    """What a scheme node declares: the law, its params, their documentation and thesis tuning."""

    law_type: type  # Xxx(params, sample_rate_hz) with step/reset/params/set_params
    params_type: type  # frozen dataclass with validated()
    docs: Docs  # field -> (description, unit, minimum, maximum)
    defaults: Callable[[StagePreset], Any]  # thesis tuning for the plant preset
    plant_preset: str = "table_3_1"  # the chapter's stage
    role: str = "feedback"  # feedback | feedforward (order in the sample cycle)
    read_only: tuple[str, ...] = ()
    # node-level parameters the law relies on but does not state (e.g. PI²'s filter cut-off)
    extra_specs: tuple[ParameterSpec, ...] = ()
    extra_requirements: Callable[[Mapping[str, Any]], dict[str, Any]] | None = None


def base_specs(binding: LawBinding) -> list[ParameterSpec]:
    """The parameters every controller node declares first (axis, plant_preset, frame_size, ...)."""
    return [
        ParameterSpec("axis", "x", "axis namespace of the topics", read_only=True, true_text="y"),
        ParameterSpec("plant_preset", binding.plant_preset, "stage model the closed-loop check uses",
                      choices=preset_names(), or_stage_file=True),
        ParameterSpec("frame_size", 100, "samples per frame N (must equal the stage's)", "samples", 1, 100000,
                      read_only=True),
        ParameterSpec("check_stability", True, "reject parameter changes that make the loop on plant_preset "
                      "unstable"),
        ParameterSpec("stage_node", "stage", "distributed mode: the stage node whose parameters carry this "
                      "law's stage requirements (a relative name is in this node's namespace)"),
    ]


def law_specs(binding: LawBinding, preset: StagePreset) -> list[ParameterSpec]:
    """The parameters declared after the base ones: fs, the law's params fields (the thesis tuning for
    `preset` as defaults) and the binding's extras. Also what `nanopos_tools.names` checks names against."""
    defaults = float_defaults(binding.defaults(preset))
    return [
        ParameterSpec("sample_rate_hz", float(preset.sample_rate_hz), "loop sample rate fs (must equal the "
                      "stage's; default: the plant preset's chapter)", "Hz", 1.0, 10e6, read_only=True),
        *specs_from_dataclass(binding.params_type, binding.docs, defaults, binding.read_only),
        *binding.extra_specs,
    ]


def float_defaults(instance: Any) -> Any:
    """The defaults dataclass with numpy scalars turned into Python floats (ROS parameter types)."""
    changes = {}
    for f in dataclasses.fields(instance):
        value = getattr(instance, f.name)
        if isinstance(value, float) and type(value) is not float:
            changes[f.name] = float(value)
    return dataclasses.replace(instance, **changes) if changes else instance


def positive(description: str, unit: str, maximum: float) -> tuple[str, str, float, float]:
    """Docs entry of a parameter that must be > 0 (the dataclass' validated() enforces > 0, the
    descriptor's range [0, maximum] is what `nanopos param describe` shows)."""
    return (description, unit, 0.0, float(maximum))

