"""What every control-law kernel offers, and the shared discrete implementation of LTI laws.

A law computes the actuator voltage u_a (V, amplifier-output scale, ARCHITECTURE.md) from the
reference sample and the stage sample. An LTI law is defined once, in continuous time, by
`controller_lti()` (inputs: the reference r followed by the measurement channels it uses, in
`measurement_channels` order; one output u_a); the per-sample `step` runs the same system
discretised at the loop's sample rate, so analysis, tuning and simulation cannot drift apart.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Protocol, runtime_checkable

import control
import numpy as np
from numpy.typing import NDArray

from nanopos_plant.models.samples import ReferenceSample, StageSample


@runtime_checkable
class ControlLaw(Protocol):
    """The per-sample face of a feedback or feed-forward kernel."""

    sample_rate_hz: float
    measurement_channels: tuple[str, ...]

    def reset(self) -> None: ...

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float: ...


class LinearControlLaw(ABC):
    """Base for laws that are linear and time-invariant between parameter changes.

    Subclasses implement `controller_lti()`. Discretisation defaults to the bilinear
    (Tustin) map, which keeps a stable continuous law stable and preserves the shape of its
    frequency response below fs/2; `discretisation="zoh"` is available for comparison.
    """

    measurement_channels: tuple[str, ...] = ("displacement",)
    discretisation: str = "tustin"

    def __init__(self, sample_rate_hz: float) -> None:
        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
        self.sample_rate_hz = float(sample_rate_hz)
        self._state: NDArray[np.float64] = np.zeros(0)
        self._matrices: tuple[NDArray[np.float64], ...] | None = None
        self._rebuild()

    @abstractmethod
    def controller_lti(self) -> control.StateSpace:
        """Continuous-time law: inputs [r, *measurement_channels] → output u_a (V)."""

    def stage_requirements(self) -> dict[str, Any]:
        """Stage settings this law relies on (e.g. DI sets the filter cut-off); none by default."""
        return {}

    # -- shared implementation ----------------------------------------------------------
    def discrete_matrices(
        self,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(A, B, C, D) of the law discretised at the sample rate (the fused loop uses these)."""
        return self._discrete()

    def _discrete(
        self,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        # Discretised on first use: analysis and tuning build many laws and only need controller_lti().
        if self._matrices is None:
            dsys = control.c2d(self._continuous, 1.0 / self.sample_rate_hz, method=self.discretisation)
            self._matrices = tuple(np.asarray(m, dtype=float) for m in (dsys.A, dsys.B, dsys.C, dsys.D))
        a, b, c, d = self._matrices
        return a, b, c, d

    @property
    def state(self) -> NDArray[np.float64]:
        """The discrete state x_k of the law (a copy; the fused loop reads it before a frame)."""
        return self._state.copy()

    @state.setter
    def state(self, value: NDArray[np.float64]) -> None:
        """Set x_k (copied); its shape must be (n,) with n the order of `discrete_matrices()`."""
        x = np.array(value, dtype=float)
        n = self._order
        if x.shape != (n,):
            raise ValueError(f"{type(self).__name__}.state must have shape ({n},), got {x.shape}")
        self._state = x

    def _rebuild(self) -> None:
        sys = control.ss(self.controller_lti())
        n_inputs = 1 + len(self.measurement_channels)
        if sys.ninputs != n_inputs or sys.noutputs != 1:
            raise ValueError(
                f"{type(self).__name__}.controller_lti() must have {n_inputs} inputs "
                f"(r, {', '.join(self.measurement_channels)}) and 1 output, "
                f"got {sys.ninputs} inputs and {sys.noutputs} outputs"
            )
        self._continuous = sys
        self._matrices = None
        self._order = int(sys.nstates)  # c2d keeps the order (ZOH and Tustin alike)
        if self._state.shape != (self._order,):
            self._state = np.zeros(self._order)

    def reset(self) -> None:
        self._state = np.zeros(self._order)

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
        a, b, c, d = self._discrete()
        inputs = np.empty(1 + len(self.measurement_channels))
        inputs[0] = reference.position
        for i, name in enumerate(self.measurement_channels):
            inputs[i + 1] = measurement.channel(name)
        output = float(c[0] @ self._state + d[0] @ inputs)
        self._state = a @ self._state + b @ inputs
        return output
