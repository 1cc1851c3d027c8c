"""Feed-forward creep compensation with the inverse of the linear creep model, appendix C.4.

The stage responds to the voltage as w = K k_0 G_c(s) u (C.4), K the instantaneous linear
gain (m/V); the feed-forward u = (k_0 G_c(s))⁻¹ r / K inverts it (the inverse is proper and
stable for positive springs and dampers), combining the linear feed-forward (2.9) with the
creep inverse. An LTI law: stepping and discretisation come from `LinearControlLaw`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import control

from nanopos_control.laws.base import LinearControlLaw
from nanopos_plant.models.creep import CreepParams


@dataclass(frozen=True)
class CreepCompensationParams:
    """Linear gain and creep model to invert."""

    linear_gain: float  # K, m/V, instantaneous gain of the stage (2.7)
    creep: CreepParams  # springs and dampers of G_c(s) (C.4)

    def validated(self) -> CreepCompensationParams:
        """Check the gain and the creep model; raise ValueError naming the field."""
        if not (math.isfinite(self.linear_gain) and self.linear_gain > 0):
            raise ValueError(f"linear_gain must be > 0 m/V (2.9), got {self.linear_gain}")
        self.creep.validated()
        return self


class CreepCompensation(LinearControlLaw):
    """u_a = (k_0 G_c(s))⁻¹ r / K; inputs [r] only (no measurement)."""

    measurement_channels: tuple[str, ...] = ()

    def __init__(self, params: CreepCompensationParams, sample_rate_hz: float) -> None:
        self._params = params.validated()
        super().__init__(sample_rate_hz)

    @property
    def params(self) -> CreepCompensationParams:
        return self._params

    def with_params(self, params: CreepCompensationParams) -> CreepCompensation:
        """A new law with `params` (state starts at rest)."""
        return CreepCompensation(params, self.sample_rate_hz)

    def controller_lti(self) -> control.StateSpace:
        """r → u_a: the creep inverse scaled by 1/K (C.4), (2.9)."""
        inverse = self._params.creep.inverse_transfer_function()
        return control.ss(inverse * (1.0 / self._params.linear_gain))
