"""LoopPlants from the stage presets, through `nanopos_plant.models.signal_chain.plant_lti`.

The stage's own G_p (fig. 3.3: W_r, amplifier, optional shunt, structure, sensor, W_a) comes
from `plant_lti` unchanged; this module only renames its signals for the analysis and applies
the stage requirements a law states (`filter_cutoff_hz`/`filter_order` of DI, the shunt of PSD).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import control

from nanopos_control.analysis.closed_loop import (
    CONTROL_INPUT,
    DISTURBANCE_INPUT,
    TRUE_DISPLACEMENT,
    LoopPlant,
    noise_input,
)
from nanopos_plant.models.presets import as_preset

# stage-requirement keys the adapter understands (names used by the laws' stage_requirements())
FILTER_KEYS = ("filter_cutoff_hz", "filter_order")
SHUNT_KEYS = ("shunt_inductance_h", "shunt_resistance_ohm")
KNOWN_REQUIREMENTS = (*FILTER_KEYS, *SHUNT_KEYS)


def default_channels(source: Any) -> tuple[str, ...]:
    """Measured channels a preset offers to the chapter-3 laws: displacement, and the
    force-sensor voltage when the model has a force transducer (3.4)."""
    model = as_preset(source).config.active_model()
    return ("displacement", "force_voltage") if model.force is not None else ("displacement",)


def loop_plant(
    source: Any,
    requirements: Mapping[str, Any] | None = None,
    channels: Sequence[str] | None = None,
    *,
    include_instrumentation: bool = True,
    payload_on: bool | None = None,
) -> LoopPlant:
    """The LoopPlant of a stage preset (name, e.g. "table_3_1", a stage YAML file or a StagePreset); a
    python-control plant (system, plant file, `module:attribute`, LoopPlant: `plants.plant_source`) is
    returned as its LoopPlant with `requirements` applied (it has no instrumentation to include and
    only the `displacement` channel).

    `requirements` are stage settings as laws state them: `filter_cutoff_hz` and
    `filter_order` set W_r = W_a (3.45); `shunt_inductance_h` and `shunt_resistance_ohm`
    install the series shunt Z = sL + R (3.36). The plant's `rebuild` re-applies them, so
    `close_loop` can honour any law's `stage_requirements()`. Noise input `n_displacement` is the
    capacitive sensor's noise n_y (m), added before the sensor filter.
    `include_instrumentation=False` drops the amplifier and sensor bandwidths (§4.2, §6.2).
    """
    from nanopos_control.analysis.plants import plant_source
    from nanopos_plant.models.signal_chain import ShuntConfig, plant_lti

    found = plant_source(source)
    if isinstance(found, LoopPlant):
        if channels is not None and tuple(channels) != found.channels:
            raise ValueError(f"plant {found.name} provides the channels {list(found.channels)} only, "
                             f"not {list(channels)}")
        return found.with_requirements(requirements) if requirements else found
    preset = as_preset(found)
    reqs = dict(requirements or {})
    unknown = sorted(set(reqs) - set(KNOWN_REQUIREMENTS))
    if unknown:
        raise ValueError(f"unknown stage requirements {unknown}; known: {list(KNOWN_REQUIREMENTS)}")
    chans = tuple(channels) if channels is not None else default_channels(preset)
    chain = preset.config.chain
    if any(k in reqs for k in SHUNT_KEYS):
        if not all(k in reqs for k in SHUNT_KEYS):
            raise ValueError(f"a shunt needs both {SHUNT_KEYS} (3.36), got {sorted(reqs)}")
        chain = replace(
            chain,
            shunt=ShuntConfig(
                inductance=float(reqs["shunt_inductance_h"]), resistance=float(reqs["shunt_resistance_ohm"])
            ).validated(),
        )
    sys = plant_lti(
        preset,
        channels=("true_displacement", *chans),
        filter_cutoff_hz=reqs.get("filter_cutoff_hz"),
        filter_order=reqs.get("filter_order"),
        payload_on=payload_on,
        inputs=("u", "d_u", "n_y"),
        chain=chain,
        include_instrumentation=include_instrumentation,
    )
    inputs = [CONTROL_INPUT, DISTURBANCE_INPUT, noise_input("displacement")]
    outputs = [TRUE_DISPLACEMENT, *chans]
    named = control.ss(sys.A, sys.B, sys.C, sys.D, inputs=inputs, outputs=outputs, name=preset.name)
    if "displacement" not in chans:
        named = control.ss(named[:, :2], inputs=inputs[:2], outputs=outputs)

    def rebuild(new: Mapping[str, Any]) -> LoopPlant:
        return loop_plant(
            preset, new, chans, include_instrumentation=include_instrumentation, payload_on=payload_on
        )

    return LoopPlant(
        system=named,
        channels=chans,
        name=preset.name,
        requirements=reqs,
        rebuild=rebuild,
        sample_rate_hz=preset.sample_rate_hz,
    )
