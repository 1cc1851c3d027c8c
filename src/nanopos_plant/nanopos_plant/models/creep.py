"""Linear creep model of appendix C.4: springs and dampers in series with the actuator,

    G_c(s) = 1/k_0 + Σ_i 1/(d_i s + k_i)                                        (C.4, creep)

k_0 gives the instantaneous (static-spring) displacement and each k_i–d_i element a slow
creep with time constant τ_i = d_i/k_i. Against a stage whose linear gain was identified for
the instantaneous response, creep is the input disturbance (§2.9)

    d_u = (k_0 G_c(s) − 1) u_a = Σ_i (k_0/k_i) / (τ_i s + 1) u_a,

so only the ratios k_0/k_i and the time constants matter. `Creep.step` integrates each
first-order element exactly for a held u_a and returns the mean of d_u over the sample, which is
what a held disturbance must carry to give the exact displacement integral.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np
from numba import njit
from numpy.typing import NDArray

from nanopos_plant.compiled import NONLINEARITY_SIGNATURE, CompiledForm

# More elements than any identified creep model uses (the thesis' C.4 has a few); each costs work
# every sample and an order of the compensator's inverse, so the count is bounded.
MAX_CREEP_ELEMENTS = 16


@dataclass(frozen=True)
class CreepParams:
    """Springs (N/m) and dampers (N s/m) of G_c(s) (C.4); any consistent units work."""

    instantaneous_stiffness: float  # k_0
    creep_stiffness: tuple[float, ...]  # k_i, i = 1..m
    creep_damping: tuple[float, ...]  # d_i, i = 1..m

    def validated(self) -> CreepParams:
        """Check positivity and matching lengths; raise ValueError naming the field."""
        if not (math.isfinite(self.instantaneous_stiffness) and self.instantaneous_stiffness > 0):
            raise ValueError(
                f"instantaneous_stiffness k_0 must be > 0 (C.4), got {self.instantaneous_stiffness}"
            )
        if len(self.creep_stiffness) > MAX_CREEP_ELEMENTS:
            raise ValueError(f"{len(self.creep_stiffness)} creep elements: at most {MAX_CREEP_ELEMENTS} (C.4)")
        if len(self.creep_stiffness) != len(self.creep_damping):
            raise ValueError(
                f"creep_stiffness has {len(self.creep_stiffness)} elements but creep_damping has "
                f"{len(self.creep_damping)}; each k_i needs its d_i (C.4)"
            )
        for i, (k, d) in enumerate(zip(self.creep_stiffness, self.creep_damping, strict=True)):
            if not (math.isfinite(k) and k > 0):
                raise ValueError(f"creep_stiffness[{i}] must be > 0 (C.4), got {k}")
            if not (math.isfinite(d) and d > 0):
                raise ValueError(f"creep_damping[{i}] must be > 0 (C.4), got {d}")
        return self

    @classmethod
    def from_fractions(
        cls, fractions: tuple[float, ...], time_constants_s: tuple[float, ...]
    ) -> CreepParams:
        """Creep given as the final relative growth k_0/k_i of each element and its τ_i = d_i/k_i (s).

        An element with fraction 0 has no creep (k_i = ∞: its term (k_0/k_i)/(τ_i s + 1) of (C.4) is
        0) and is left out; all 0 is a stage without creep. Raises ValueError naming the element for a
        negative or non-finite fraction or a time constant that is not > 0."""
        if len(fractions) != len(time_constants_s):
            raise ValueError(f"creep_fractions has {len(fractions)} elements but creep_time_constants_s "
                             f"{len(time_constants_s)}; each element needs both (C.4)")
        if len(fractions) > MAX_CREEP_ELEMENTS:
            raise ValueError(f"{len(fractions)} creep elements: at most {MAX_CREEP_ELEMENTS} (C.4)")
        for i, (fraction, tau) in enumerate(zip(fractions, time_constants_s, strict=True)):
            if not (math.isfinite(fraction) and fraction >= 0):
                raise ValueError(f"creep_fractions[{i}] must be >= 0 (C.4), got {fraction}")
            if not (math.isfinite(tau) and tau > 0):
                raise ValueError(f"creep_time_constants_s[{i}] must be > 0 s (C.4), got {tau}")
        k0 = 1.0
        kept = [(f, tau) for f, tau in zip(fractions, time_constants_s, strict=True) if f > 0]
        stiffness = tuple(k0 / f for f, _ in kept)
        damping = tuple(k * tau for k, (_, tau) in zip(stiffness, kept, strict=True))
        return cls(k0, stiffness, damping).validated()

    @property
    def fractions(self) -> tuple[float, ...]:
        """k_0/k_i: the relative creep each element adds at steady state."""
        return tuple(self.instantaneous_stiffness / k for k in self.creep_stiffness)

    @property
    def time_constants(self) -> tuple[float, ...]:
        """τ_i = d_i/k_i, s."""
        return tuple(d / k for k, d in zip(self.creep_stiffness, self.creep_damping, strict=True))

    def normalized_transfer_function(self) -> control.TransferFunction:
        """k_0 G_c(s) = 1 + Σ (k_0/k_i)/(τ_i s + 1): from u_a to the creep-affected voltage."""
        s = control.tf("s")
        total: control.TransferFunction = control.tf([1.0], [1.0])
        for frac, tau in zip(self.fractions, self.time_constants, strict=True):
            total = total + frac / (tau * s + 1)
        return control.minreal(total, verbose=False)

    def inverse_transfer_function(self) -> control.TransferFunction:
        """(k_0 G_c(s))⁻¹, proper and stable for positive springs and dampers (C.4)."""
        g = self.normalized_transfer_function()
        return control.tf(g.den[0][0], g.num[0][0])


# data of `creep_step`: [dt of the cached coefficients, k_0/k_i (m), τ_i (m), φ_i (m), mean_i (m), x_i (m)];
# index: [m]
_C_DT, _C_ELEMENTS = 0, 1


@njit(NONLINEARITY_SIGNATURE, cache=True)
def creep_step(data: NDArray[np.float64], index: NDArray[np.int64], u_a: float, dt: float) -> float:
    """`Creep.step` on the layout above: the exact ZOH update of each (k_0/k_i)/(τ_i s + 1) (C.4) and
    the mean of d_u over the sample; the coefficients are recomputed only when dt changes."""
    m = index[0]
    frac, tau, phi = _C_ELEMENTS, _C_ELEMENTS + m, _C_ELEMENTS + 2 * m
    mean_w, x = _C_ELEMENTS + 3 * m, _C_ELEMENTS + 4 * m
    if dt != data[_C_DT]:
        data[_C_DT] = dt
        for i in range(m):
            p = math.exp(-dt / data[tau + i])
            data[phi + i] = p
            data[mean_w + i] = data[tau + i] * (1.0 - p) / dt if dt > 0 else 1.0
    mean = 0.0
    for i in range(m):
        target = data[frac + i] * u_a
        offset = data[x + i] - target
        mean += target + offset * data[mean_w + i]
        data[x + i] = target + offset * data[phi + i]
    return mean


class Creep:
    """Creep as an input non-linearity of the stage: `step(u_a, dt) -> d_u` (V)."""

    def __init__(self, params: CreepParams) -> None:
        self.params = params.validated()
        self._fractions = list(self.params.fractions)
        self._taus = list(self.params.time_constants)
        self._dt = -1.0
        self._phi: list[float] = []
        self._mean: list[float] = []
        self.reset()

    def reset(self) -> None:
        """All creep elements relaxed (zero state)."""
        self._x = [0.0] * len(self._fractions)

    def _coefficients(self, dt: float) -> None:
        self._dt = dt
        self._phi = [math.exp(-dt / tau) for tau in self._taus]  # exact ZOH of 1/(τ s + 1)
        # mean of e^{−t/τ} over [0, dt]: the held value that gives the exact integral
        self._mean = [
            tau * (1.0 - p) / dt if dt > 0 else 1.0 for tau, p in zip(self._taus, self._phi, strict=True)
        ]

    def step(self, u_a: float, dt: float) -> float:
        """Hold u_a (V) for dt (s); return the mean creep disturbance d_u (V) over the interval."""
        if dt != self._dt:
            self._coefficients(dt)
        mean = 0.0
        for i, frac in enumerate(self._fractions):
            target = frac * u_a  # steady state of element i: (k_0/k_i) u_a
            offset = self._x[i] - target
            mean += target + offset * self._mean[i]
            self._x[i] = target + offset * self._phi[i]
        return mean

    def compiled_form(self, samples: int) -> CompiledForm:
        """`step` as a compiled non-linearity (`creep_step`); `store()` hands the element states and
        the cached coefficients (and the dt they are for) back, so `step` goes on without recomputing."""
        m = len(self._fractions)
        phi = self._phi if len(self._phi) == m else [0.0] * m
        mean = self._mean if len(self._mean) == m else [0.0] * m
        data = np.array([self._dt, *self._fractions, *self._taus, *phi, *mean, *self._x], dtype=np.float64)

        def store() -> None:
            self._dt = float(data[_C_DT])
            start = _C_ELEMENTS + 2 * m
            self._phi = data[start:start + m].tolist()
            self._mean = data[start + m:start + 2 * m].tolist()
            self._x = data[start + 2 * m:start + 3 * m].tolist()

        return CompiledForm(creep_step, data, np.array([m], dtype=np.int64), store, role="nonlinearity")

    @property
    def disturbance(self) -> float:
        """d_u (V) at the end of the last step."""
        return float(sum(self._x))
