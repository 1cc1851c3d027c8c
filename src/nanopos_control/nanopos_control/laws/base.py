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

from nanopos_plant.compiled import W_R, CompiledForm, lti_data, lti_index, lti_state_slice, lti_step, w_index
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

    def __init_subclass__(cls, **kwargs: Any) -> None:
        # The LTI compiled form is the form of this class's `step`: a subclass that redefines `step`
        # and not `compiled_form` says nothing about its compiled form, so it has none (Python path).
        super().__init_subclass__(**kwargs)
        if "step" in vars(cls) and "compiled_form" not in vars(cls):
            cls.compiled_form = None  # type: ignore[assignment,method-assign]

    def __init__(self, sample_rate_hz: float) -> None:
        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
        self.sample_rate_hz = float(sample_rate_hz)
        self._state: NDArray[np.float64] = np.zeros(0)
        self._matrices: tuple[NDArray[np.float64], ...] | None = None
        self._prepared: float | None = None  # prepare_step(): u_k's part from x_k and r_k
        self._pending: list[float] | None = None  # finish_step(): y_k of the state update due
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
        self.complete_step()
        return self._state.copy()

    @state.setter
    def state(self, value: NDArray[np.float64]) -> None:
        """Set x_k (copied); its shape must be (n,) with n the order of `discrete_matrices()`."""
        self._prepared, self._pending = None, None
        x = np.array(value, dtype=float)
        n = self._order
        if x.shape != (n,):
            raise ValueError(f"{type(self).__name__}.state must have shape ({n},), got {x.shape}")
        self._state = x

    def _rebuild(self) -> None:
        if getattr(self, "_pending", None) is not None:
            self.complete_step()  # the sample before the change, with the matrices it ran with
        self._prepared = None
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
        self._prepared_inputs = np.empty(n_inputs)  # [r_k, y_k] of the pipelined step
        self._order = int(sys.nstates)  # c2d keeps the order (ZOH and Tustin alike)
        if self._state.shape != (self._order,):
            self._state = np.zeros(self._order)

    def reset(self) -> None:
        self._state = np.zeros(self._order)
        self._prepared, self._pending = None, None

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
        if self._pending is not None or self._prepared is not None:
            self.complete_step()
            self._prepared = None
        a, b, c, d = self._discrete()
        inputs = np.empty(1 + len(self.measurement_channels))
        inputs[0] = reference.position
        for i, name in enumerate(self.measurement_channels):
            inputs[i + 1] = measurement.channel(name)
        output = float(c[0] @ self._state + d[0] @ inputs)
        self._state = a @ self._state + b @ inputs
        return output

    def compiled_form(self, samples: int) -> CompiledForm:
        """The compiled face of `step` (nanopos_plant.compiled): the dense LTI step on
        (A, B, C, D, x) of `discrete_matrices()`; `store()` hands x back to `state`. The form is
        kept while the matrices are the same arrays (`set_params` re-discretises into new ones);
        each call loads the current x into it."""
        self.complete_step()
        self._prepared = None
        matrices = self._discrete()
        cached = getattr(self, "_compiled", None)
        if cached is None or cached[0] is not self._matrices:
            a, b, c, d = matrices
            n, m = int(a.shape[0]), 1 + len(self.measurement_channels)
            columns = [W_R] + [w_index(name) for name in self.measurement_channels]
            data = lti_data(a, b, c, d, self._state)
            where = lti_state_slice(n, m)

            def store() -> None:
                self._state = data[where].copy()

            cached = self._compiled = (self._matrices, CompiledForm(lti_step, data, lti_index(n, columns), store),
                                       where)
        form, where = cached[1], cached[2]
        form.data[where] = self._state
        return form

    # -- the pipelined step (distributed lockstep: y_k comes from another process) ---------------
    # u_k = C x_k + D [r_k, y_k] is computed in three parts so that only one multiply-add per
    # measurement channel lies between y_k's arrival and u_k's departure: the usual "output first,
    # state update after" of a sampled controller. The sums are grouped (C x + D_r r) + D_y y, so u_k
    # may differ from `step`'s in the last bit.
    def prepare_step(self, reference: ReferenceSample) -> None:
        """Before y_k: the part of u_k that comes from the state x_k and r_k (completes a pending
        state update first)."""
        self.complete_step()
        a, b, c, d = self._discrete()
        r = float(reference.position)
        self._prepared_inputs[0] = r
        self._prepared = float(c[0] @ self._state + d[0, 0] * r)
        self._prepared_gains = d[0, 1:].tolist()

    @property
    def step_prepared(self) -> bool:
        """prepare_step() was called and finish_step() is due (a reset or rebuild drops it)."""
        return self._prepared is not None

    def finish_step(self, measurement_values: list[float]) -> float:
        """u_k from the prepared part and y_k (one value per `measurement_channels` entry, in that
        order); the state update it implies is due with `complete_step()`."""
        u = self._prepared
        if u is None:
            raise RuntimeError(f"{type(self).__name__}.finish_step() without prepare_step() for this sample")
        if len(measurement_values) != len(self._prepared_gains):
            raise ValueError(f"finish_step() needs {len(self._prepared_gains)} measurement values "
                             f"({', '.join(self.measurement_channels)}), got {len(measurement_values)}")
        for gain, value in zip(self._prepared_gains, measurement_values, strict=False):  # lengths checked above
            u += gain * value
        self._prepared, self._pending = None, measurement_values
        return u

    def complete_step(self) -> None:
        """The state update x_{k+1} = A x_k + B [r_k, y_k] of a finished step (nothing if none is due)."""
        values = self._pending
        if values is None:
            return
        inputs = self._prepared_inputs
        inputs[1:] = values
        a, b, _, _ = self._discrete()
        self._state = a @ self._state + b @ inputs
        self._pending = None
