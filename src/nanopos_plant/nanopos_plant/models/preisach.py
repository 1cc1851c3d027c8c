"""Discrete Preisach hysteresis model, appendix C.3, (C.3)–(C.7).

The Preisach plane S = {(α, β): u_min ≤ β ≤ α ≤ u_max} is split into n_h uniform levels
along α and β (fig. C.4), n_q = n_h(n_h + 1)/2 cells; all relays of a cell switch together, so

    η = Σ_i μ_i A_i R_i u + η_0                                                     (C.4)

(with an optional reversible term c_r u beside the relays, an extension of (C.4) that keeps
the hysteretic relays small when the response is dominantly linear). A cell's relay switches up
when u reaches the cell's upper α edge and down when u reaches its lower β edge, so every relay
has a dead band of at least one level. The weights μ_i A_i are found by least squares from a
sampled input–output record with the pseudo-inverse (C.5)–(C.7).

As a stage input non-linearity the output is expressed as d_u = η/K − u (V), (2.34), with K
the linear gain (m/V) of the modal model.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from nanopos_plant.compiled import NONLINEARITY_SIGNATURE, CompiledForm
from nanopos_plant.models.hysteresis import ColemanHodgdonParams, simulate

Vector = NDArray[np.float64]


@dataclass(frozen=True)
class PreisachParams:
    """A discretised Preisach plane and its cell weights (SI units)."""

    u_min: float  # β_m ≤ smallest input, V
    u_max: float  # α_m ≥ largest input, V
    levels: int  # n_h, levels per axis (fig. C.4)
    weights: tuple[float, ...]  # μ_i A_i per cell, m, in `cell_thresholds` order (C.4)
    offset: float = 0.0  # η_0, m (C.4)
    reversible_gain: float = 0.0  # c_r, m/V, reversible part beside the relays
    linear_gain: float = 0.15e-6  # K, m/V, of the modal model d_u enters (2.34)
    demagnetised: bool = True  # initial relays: staircase on α = −β; False: all relays at −1

    def validated(self) -> PreisachParams:
        """Check the plane, weight count and gains; raise ValueError naming the field."""
        if not (math.isfinite(self.u_min) and math.isfinite(self.u_max) and self.u_max > self.u_min):
            raise ValueError(f"u_max must be > u_min (Preisach plane S, C.3), got {self.u_min}, {self.u_max}")
        if self.levels < 1:
            raise ValueError(f"levels must be >= 1 (fig. C.4), got {self.levels}")
        n_q = self.levels * (self.levels + 1) // 2
        if len(self.weights) != n_q:
            raise ValueError(
                f"weights has {len(self.weights)} entries; {self.levels} levels need "
                f"n_q = n_h(n_h+1)/2 = {n_q} (C.4)"
            )
        if not all(math.isfinite(w) for w in self.weights):
            raise ValueError("weights must be finite (C.4)")
        if not (math.isfinite(self.linear_gain) and self.linear_gain > 0):
            raise ValueError(f"linear_gain must be > 0 m/V (2.34), got {self.linear_gain}")
        return self

    @property
    def relay_count(self) -> int:
        """n_q = n_h(n_h + 1)/2 (C.4)."""
        return self.levels * (self.levels + 1) // 2

    def with_linear_gain(self, linear_gain: float) -> PreisachParams:
        """The same hysteresis expressed against a stage whose linear gain is `linear_gain` (m/V)."""
        return replace(self, linear_gain=linear_gain).validated()


def cell_thresholds(u_min: float, u_max: float, levels: int) -> tuple[Vector, Vector]:
    """(up, down) switching inputs of each cell (α_i upper edge, β_j lower edge), j ≤ i (fig. C.4)."""
    h = (u_max - u_min) / levels
    i_idx, j_idx = np.tril_indices(levels)  # i ≥ j: α level i, β level j
    up = u_min + (i_idx + 1) * h
    down = u_min + j_idx * h
    return up.astype(float), down.astype(float)


def _initial_relays(up: Vector, down: Vector, u0: float, demag: bool) -> Vector:
    if demag:
        relays = np.where(up + down < 0.0, 1.0, -1.0)  # staircase along α = −β: η ≈ η_0 at u = 0
    else:
        relays = -np.ones_like(up)
    relays[u0 >= up] = 1.0
    relays[u0 <= down] = -1.0
    return relays


def relay_states(
    u: ArrayLike, u_min: float, u_max: float, levels: int, demagnetised: bool = True
) -> NDArray[np.float64]:
    """R_i u(t_k) for every sample k and cell i: the n_t × n_q relay part of A_u (C.5)."""
    up, down = cell_thresholds(u_min, u_max, levels)
    uu = np.asarray(u, dtype=float)
    relays = _initial_relays(up, down, 0.0, demagnetised)
    out = np.empty((uu.size, up.size))
    for k, value in enumerate(uu):
        relays[value >= up] = 1.0
        relays[value <= down] = -1.0
        out[k] = relays
    return out


def fit_weights(
    u: ArrayLike,
    eta: ArrayLike,
    u_min: float,
    u_max: float,
    levels: int,
    offset: float = 0.0,
    reversible: bool = True,
    linear_gain: float = 0.15e-6,
    rcond: float = 1e-10,
    first_sample: int = 0,
) -> PreisachParams:
    """Least-squares cell weights b_μ = A_u⁺ (c_η − η_0) from samples of u (V) and η (m), (C.5)–(C.7).

    With `reversible` a column u is added to A_u for the reversible gain c_r. Rows before
    `first_sample` only set the relay history (e.g. a transient from the virgin state that the
    Preisach model cannot represent) and are left out of the fit.
    """
    uu = np.asarray(u, dtype=float)
    c_eta = np.asarray(eta, dtype=float) - offset  # c_η − η_0 (C.7)
    a_u = relay_states(uu, u_min, u_max, levels)  # the cell areas are folded into the weights
    if reversible:
        a_u = np.column_stack([a_u, uu])
    a_u, c_eta = a_u[first_sample:], c_eta[first_sample:]
    scale = np.max(np.abs(c_eta)) or 1.0
    solution, *_ = np.linalg.lstsq(a_u, c_eta / scale, rcond=rcond)  # pseudo-inverse (C.7)
    solution = solution * scale
    weights = solution[:-1] if reversible else solution
    gain = float(solution[-1]) if reversible else 0.0
    return PreisachParams(
        u_min=u_min, u_max=u_max, levels=levels, weights=tuple(float(w) for w in weights),
        offset=offset, reversible_gain=gain, linear_gain=linear_gain,
    ).validated()


def fit_to_coleman_hodgdon(
    params: ColemanHodgdonParams, u_amplitude: float, levels: int = 40, cycles: int = 12, samples: int = 400
) -> PreisachParams:
    """A Preisach plane fitted (C.7) to the Coleman–Hodgdon response to a sinusoid of decaying
    amplitude from u_amplitude (V) to u_amplitude/cycles, so nested minor loops inform every
    level (fig. C.5 fits a single primitive loop). The plane spans ±1.05 u_amplitude."""
    n = cycles * samples
    k = np.arange(n)
    envelope = u_amplitude * (1.0 - k / n)
    u = envelope * np.sin(2 * np.pi * k / samples)
    # a first full-amplitude cycle wipes out the initial state, as in a stationary record
    warm = u_amplitude * np.sin(2 * np.pi * np.arange(samples) / samples)
    u_all = np.concatenate([warm, u])
    eta = simulate(params, u_all)
    span = 1.05 * u_amplitude
    return fit_weights(u_all, eta, -span, span, levels, linear_gain=params.gain, first_sample=samples)


# data of `preisach_step`: [u, Σ μ_i A_i R_i, η_0, c_r, K, up(n_q), down(n_q), weights(n_q), relays(n_q)];
# index: [n_q]
_P_U, _P_SUM, _P_OFFSET, _P_REV, _P_GAIN, _P_CELLS = range(6)


@njit(NONLINEARITY_SIGNATURE, cache=True)
def preisach_step(data: NDArray[np.float64], index: NDArray[np.int64], u_a: float, dt: float) -> float:
    """`Preisach.step` on the layout above, allocation-free: the relays of the cells whose edge u_a
    crossed switch and their weights, summed in cell order, move the relay sum (C.4); d_u of (2.34)."""
    n = index[0]
    up, down, weights, relays = _P_CELLS, _P_CELLS + n, _P_CELLS + 2 * n, _P_CELLS + 3 * n
    if u_a > data[_P_U]:
        moved = 0.0
        for i in range(n):
            if u_a >= data[up + i] and data[relays + i] < 0.0:
                data[relays + i] = 1.0
                moved += data[weights + i]
        data[_P_SUM] += 2.0 * moved
    elif u_a < data[_P_U]:
        moved = 0.0
        for i in range(n):
            if u_a <= data[down + i] and data[relays + i] > 0.0:
                data[relays + i] = -1.0
                moved += data[weights + i]
        data[_P_SUM] -= 2.0 * moved
    data[_P_U] = u_a
    eta = data[_P_SUM] + data[_P_OFFSET] + data[_P_REV] * u_a  # (C.4)
    return eta / data[_P_GAIN] - u_a  # (2.34)


class Preisach:
    """The discrete Preisach model as a stage input non-linearity: `step(u_a, dt) -> d_u` (V)."""

    def __init__(self, params: PreisachParams) -> None:
        self.params = params.validated()
        self._up, self._down = cell_thresholds(params.u_min, params.u_max, params.levels)
        self._weights = np.asarray(params.weights, dtype=float)
        self.reset()

    def reset(self) -> None:
        """Relays back to the initial state for u = 0."""
        self._relays = _initial_relays(self._up, self._down, 0.0, self.params.demagnetised)
        self._u = 0.0
        self._relay_sum = float(self._weights @ self._relays)

    def step(self, u_a: float, dt: float) -> float:
        """Apply the voltage u_a (V); return d_u = η/K − u_a (V), (2.34). dt is unused (rate-independent)."""
        if u_a > self._u:
            switched = (u_a >= self._up) & (self._relays < 0.0)
            if switched.any():
                self._relays[switched] = 1.0
                self._relay_sum += 2.0 * float(self._weights[switched].sum())
        elif u_a < self._u:
            switched = (u_a <= self._down) & (self._relays > 0.0)
            if switched.any():
                self._relays[switched] = -1.0
                self._relay_sum -= 2.0 * float(self._weights[switched].sum())
        self._u = u_a
        return self.eta / self.params.linear_gain - u_a  # (2.34)

    def compiled_form(self, samples: int) -> CompiledForm:
        """`step` as a compiled non-linearity (`preisach_step`): the relay grid, its thresholds and
        weights, u and the relay sum live in `data`; `store()` hands relays, u and the sum back.

        The relay sum moves by the switched weights summed in cell order where `step` lets numpy
        sum them pairwise: the two agree to rounding, not bit for bit."""
        p = self.params
        head = np.array([self._u, self._relay_sum, p.offset, p.reversible_gain, p.linear_gain])
        data = np.concatenate([head, self._up, self._down, self._weights, self._relays]).astype(np.float64)
        n = int(self._up.size)
        relays = slice(_P_CELLS + 3 * n, _P_CELLS + 4 * n)

        def store() -> None:
            self._u = float(data[_P_U])
            self._relay_sum = float(data[_P_SUM])
            self._relays = data[relays].copy()

        return CompiledForm(preisach_step, data, np.array([n], dtype=np.int64), store, role="nonlinearity")

    @property
    def eta(self) -> float:
        """η = Σ μ_i A_i R_i + η_0 + c_r u, m (C.4)."""
        return self._relay_sum + self.params.offset + self.params.reversible_gain * self._u

    @property
    def relays(self) -> NDArray[np.float64]:
        """Current relay states R_i ∈ {−1, 1}."""
        return self._relays.copy()


def simulate_preisach(params: PreisachParams, u: ArrayLike) -> NDArray[np.float64]:
    """η (m) of the discrete Preisach model for the input sequence u (V)."""
    model = Preisach(params)
    uu = np.asarray(u, dtype=float)
    out = np.empty_like(uu)
    for k, value in enumerate(uu):
        model.step(float(value), 0.0)
        out[k] = model.eta
    return out
