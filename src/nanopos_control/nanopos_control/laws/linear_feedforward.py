"""Linear feed-forward, thesis (2.9): u_a = r / K, with K the stage's linear (DC) gain — the
open-loop baseline of chapter 2 and the excitation path of open-loop identification (ch. 5)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np

from nanopos_control.laws.base import LinearControlLaw


@dataclass(frozen=True)
class LinearFeedforwardParams:
    """K of (2.9)."""

    linear_gain: float  # K, m/V: displacement per actuator volt at low frequency (2.9)

    def validated(self) -> LinearFeedforwardParams:
        if not (math.isfinite(self.linear_gain) and self.linear_gain > 0):
            raise ValueError(f"linear_gain must be finite and > 0 m/V (2.9), got {self.linear_gain!r}")
        return self


class LinearFeedforward(LinearControlLaw):
    """u_a = r / K (2.9): reads no measurement (feed-forward role in the loop)."""

    measurement_channels: tuple[str, ...] = ()

    def __init__(self, params: LinearFeedforwardParams, sample_rate_hz: float) -> None:
        self._params = params.validated()
        super().__init__(sample_rate_hz)

    @property
    def params(self) -> LinearFeedforwardParams:
        return self._params

    def set_params(self, params: LinearFeedforwardParams) -> None:
        self._params = params.validated()
        self._rebuild()

    def with_params(self, params: LinearFeedforwardParams) -> LinearFeedforward:
        return LinearFeedforward(params, self.sample_rate_hz)

    def controller_lti(self) -> control.StateSpace:
        # a static gain: no states, u = r / K (2.9)
        return control.ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[1.0 / self._params.linear_gain]])
