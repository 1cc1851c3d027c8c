"""LTI analysis of damping and tracking loops, thesis §3.3 (python-control, SI units).

Typical use (notebook or node)::

    from nanopos_control.analysis import close_loop, loop_measures, check_closed_loop
    from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams

    law = DampingIntegral(DampingIntegralParams(6.68e10, 2150.0), sample_rate_hz=100e3)
    m = loop_measures(law, "table_3_1")          # LoopMeasures: bandwidth_hz, h2_noise, …
    loop = close_loop(law, "table_3_1")          # ClosedLoopLTI: .T .E .D .N() .S_I .S_O .poles()
    ok, worst = check_closed_loop(law, "table_3_1")

A plant is a preset name, a `StagePreset`, a stage YAML file, a python-control
TransferFunction/StateSpace (u in V → displacement in m; other units through
`lti_plant(sys, input_unit=..., output_unit=...)`), a python-control plant file or `module:attribute`,
or a `LoopPlant` (generalised plant: inputs u, d_u, n_<channel>; outputs w and the measured channels):
`resolve_plant` is the one conversion (see `analysis.plants`). The law's `stage_requirements()` are
applied to the stage before closing the loop. Any law with `controller_lti()` and
`measurement_channels` works (chapter-3 laws, MRC, PI/PI² linear parts).
"""
from nanopos_control.analysis.closed_loop import (
    CONTROL_INPUT,
    DISTURBANCE_INPUT,
    TRUE_DISPLACEMENT,
    ClosedLoopLTI,
    LoopPlant,
    close_loop,
    noise_input,
    resolve_plant,
)
from nanopos_control.analysis.measures import (
    MINUS_3_DB,
    LoopMeasures,
    bandwidth_hz,
    changed_phrase,
    check_closed_loop,
    default_frequencies_hz,
    flatness_cost,
    frequency_response,
    h2_norm,
    hinf_norm,
    instability_reason,
    is_stable,
    loop_measures,
    margins,
    robust_stability_gamma,
    uncertainty_weight,
)
from nanopos_control.analysis.plants import lti_plant, modal_preset, plant_source
from nanopos_control.analysis.stage import default_channels, loop_plant

__all__ = [
    "CONTROL_INPUT",
    "DISTURBANCE_INPUT",
    "MINUS_3_DB",
    "TRUE_DISPLACEMENT",
    "ClosedLoopLTI",
    "LoopMeasures",
    "LoopPlant",
    "bandwidth_hz",
    "changed_phrase",
    "check_closed_loop",
    "close_loop",
    "lti_plant",
    "default_channels",
    "default_frequencies_hz",
    "flatness_cost",
    "frequency_response",
    "h2_norm",
    "hinf_norm",
    "instability_reason",
    "is_stable",
    "loop_measures",
    "loop_plant",
    "margins",
    "modal_preset",
    "plant_source",
    "noise_input",
    "resolve_plant",
    "robust_stability_gamma",
    "uncertainty_weight",
]
