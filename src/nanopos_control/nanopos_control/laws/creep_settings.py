"""The creep compensator node's parameters without ROS (issue 22 item 3; the law is
nanopos_control.laws.creep_compensation): the creep inverse as the node names it, with the stage
node's parameter names (CreepCompensatorSettings -> CreepCompensationParams, (C.4), (2.9)), and
its defaults on a preset."""
from __future__ import annotations

import math
from dataclasses import dataclass

from nanopos_control.laws.creep_compensation import CreepCompensationParams
from nanopos_plant.models.creep import CreepParams
from nanopos_plant.models.presets import StagePreset


@dataclass(frozen=True)
class CreepCompensatorSettings:
    """The creep inverse as the node's parameters describe it (the stage node's names)."""

    linear_gain: float  # K, m/V (2.9)
    creep_fractions: tuple[float, ...] = (0.05,)  # k_0/k_i (C.4)
    creep_time_constants_s: tuple[float, ...] = (1.0,)  # τ_i = d_i/k_i, s (C.4)

    def law_params(self) -> CreepCompensationParams:
        """The kernel's params; ValueError naming the field and (C.4) when they do not describe a model."""
        fractions = tuple(float(v) for v in self.creep_fractions)
        taus = tuple(float(v) for v in self.creep_time_constants_s)
        if len(fractions) != len(taus):
            raise ValueError(f"creep_fractions has {len(fractions)} elements but creep_time_constants_s "
                             f"{len(taus)}; each creep element needs both (C.4)")
        for name, values in (("creep_fractions", fractions), ("creep_time_constants_s", taus)):
            for i, value in enumerate(values):
                if not (math.isfinite(value) and value > 0):
                    raise ValueError(f"{name}[{i}] must be > 0 (C.4), got {value}")
        return CreepCompensationParams(float(self.linear_gain),
                                       CreepParams.from_fractions(fractions, taus)).validated()


def creep_compensator_defaults(preset: StagePreset) -> CreepCompensatorSettings:
    """The node's defaults on `preset`: K its DC gain, the stage node's creep element (5 %, 1 s)."""
    return CreepCompensatorSettings(linear_gain=float(preset.model.dc_gain()))
