"""Integral adaptive law: the gradient method on the integral cost (D.5)–(D.6), Appendix D.2,
used by the MRAC of chapter 6 (§6.4.2).

    θ̇ = −Γ (R θ + Q),          θ(0) = θ₀
    Ṙ = −κ_f R + φ φᵀ / m²,     R(0) = 0
    Q̇ = −κ_f Q − z φ / m²,      Q(0) = 0
    m² = 1 + φᵀ N φ            (D.6 with N = α₀ I in the thesis' units)

The continuous law is integrated with the classical fourth-order Runge–Kutta scheme from one
sample to the next (§5.4.3), with φ and z linearly interpolated across the interval
(`hold="linear"`) or held at the previous sample (`hold="zoh"`).

Units are SI: θ = (b₀ m s⁻² V⁻¹, a₁ s⁻¹, a₀ s⁻²), φ = [u (V), −ẇ (m/s), −w (m)], z = ẅ (m/s²).
The thesis' tunings (µm-based) convert with `IntegralAdaptiveParams.from_thesis_units`; since
α₀ φᵀφ mixes volts and metres, N is a per-component weight rather than one α₀.

As a by-product the law tracks S = ∫e^{−κ_f(t−τ)} z²/m² and the weight W = ∫e^{−κ_f(t−τ)},
which give the current cost J = ½(θᵀRθ + 2θᵀQ + S) (D.5) and a nominal covariance
σ̂² T_s R⁻¹ with σ̂² = 2J/W (valid for white normalised residuals; reported, not used).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from nanopos_ident.laws.compiled_estimator import I_HAS_PREV, I_LINEAR, end_sample, estimator_form
from nanopos_ident.laws.projection import CODE_NONFINITE, ParameterBounds, all_finite, project_step
from nanopos_ident.laws.regressor import (
    MICROMETRE,
    EstimateTrace,
    RecursiveEstimator,
    WithTheta0,
    gain_matrix_to_si,
    theta_to_si,
)
from nanopos_plant.compiled import ESTIMATOR_SIGNATURE, CompiledForm

HOLDS = ("linear", "zoh")
_N_STATE = 17  # θ(3), R(9), Q(3), S, W


@dataclass(frozen=True)
class IntegralAdaptiveParams(WithTheta0):
    """Tuning of the integral adaptive law (D.5)–(D.6), SI units."""

    adaptive_gain: tuple[float, float, float]  # diag Γ, (D.5); units (θ_i)² / (J-unit · s)
    forgetting_factor: float  # κ_f, 1/s (D.5)
    normalization: tuple[float, float, float]  # diag N in m² = 1 + φᵀNφ (D.6): 1/V², s²/m², 1/m²
    theta0: tuple[float, float, float]  # θ̂(0) = (b₀, a₁, a₀) (D.5)
    bounds: ParameterBounds | None = None  # projection box; None → no projection
    hold: str = "linear"  # inter-sample interpolation of φ and z: "linear" | "zoh"

    def validated(self) -> IntegralAdaptiveParams:
        """Self, or ValueError naming the bad field."""
        for name in ("adaptive_gain", "normalization", "theta0"):
            v = getattr(self, name)
            if len(v) != 3 or not all(np.isfinite(v)):
                raise ValueError(f"{name} must be 3 finite numbers (b0, a1, a0), got {v} (D.5)")
        if not all(g > 0 for g in self.adaptive_gain):
            raise ValueError(f"adaptive_gain must be > 0 (Γ = Γᵀ > 0), got {self.adaptive_gain} (D.5)")
        if not self.forgetting_factor > 0:
            raise ValueError(f"forgetting_factor must be > 0 (κ_f), got {self.forgetting_factor} (D.5)")
        if not all(n > 0 for n in self.normalization):
            raise ValueError(f"normalization must be > 0 (α₀ > 0), got {self.normalization} (D.6)")
        if self.hold not in HOLDS:
            raise ValueError(f"hold must be one of {HOLDS}, got {self.hold!r}")
        if self.bounds is not None:
            self.bounds.validated()
        return self

    @classmethod
    def from_thesis_units(
        cls,
        adaptive_gain: ArrayLike,
        forgetting_factor: float,
        alpha0: float,
        theta0: ArrayLike,
        bounds: ParameterBounds | None = None,
        length_unit: float = MICROMETRE,
        hold: str = "linear",
    ) -> IntegralAdaptiveParams:
        """From the thesis' µm-based Γ, κ_f, α₀ and θ₀ (e.g. §6.4.2: κ_f = 2, α₀ = 0.001,
        Γ = diag(5e6, 5e1, 5e7), length_unit = 1e-6 m) to the equivalent SI law."""
        gamma = gain_matrix_to_si(np.asarray(adaptive_gain, dtype=float), length_unit)
        norm = gain_matrix_to_si(np.full(3, float(alpha0)), length_unit)
        th0 = theta_to_si(theta0, length_unit)
        return cls(
            adaptive_gain=tuple(float(v) for v in gamma),  # type: ignore[arg-type]
            forgetting_factor=float(forgetting_factor),
            normalization=tuple(float(v) for v in norm),  # type: ignore[arg-type]
            theta0=tuple(float(v) for v in th0),  # type: ignore[arg-type]
            bounds=bounds,
            hold=hold,
        ).validated()



# -- compiled kernel -------------------------------------------------------------------------------
@numba.njit(cache=True)
def _rhs(s: NDArray[np.float64], phi: NDArray[np.float64], z: float, kappa: float,
         gamma: NDArray[np.float64], nw: NDArray[np.float64]) -> NDArray[np.float64]:
    m2 = 1.0 + nw[0] * phi[0] ** 2 + nw[1] * phi[1] ** 2 + nw[2] * phi[2] ** 2  # (D.6)
    ds = np.empty(_N_STATE)
    for i in range(3):
        r_theta = s[3 + 3 * i] * s[0] + s[4 + 3 * i] * s[1] + s[5 + 3 * i] * s[2]
        ds[i] = -gamma[i] * (r_theta + s[12 + i])  # θ̇ = −Γ(Rθ + Q) (D.5), Γ diagonal
        for j in range(3):
            ds[3 + 3 * i + j] = -kappa * s[3 + 3 * i + j] + phi[i] * phi[j] / m2  # Ṙ (D.5)
        ds[12 + i] = -kappa * s[12 + i] - z * phi[i] / m2  # Q̇ (D.5)
    ds[15] = -kappa * s[15] + z * z / m2  # S, for the cost J
    ds[16] = -kappa * s[16] + 1.0  # W, the forgetting weight
    return ds


@numba.njit(cache=True)
def ial_step(s: NDArray[np.float64], prev: NDArray[np.float64], cur: NDArray[np.float64], dt: float,
             kappa: float, gamma: NDArray[np.float64], nw: NDArray[np.float64],
             lower: NDArray[np.float64], upper: NDArray[np.float64], linear: bool) -> int:
    """RK4 over one sample interval; inputs [φ₀, φ₁, φ₂, z] at the previous and this sample."""
    p0, z0 = prev[0:3], prev[3]
    if linear:
        p1, z1 = cur[0:3], cur[3]
    else:
        p1, z1 = p0, z0
    pm, zm = 0.5 * (p0 + p1), 0.5 * (z0 + z1)
    k1 = _rhs(s, p0, z0, kappa, gamma, nw)
    k2 = _rhs(s + 0.5 * dt * k1, pm, zm, kappa, gamma, nw)
    k3 = _rhs(s + 0.5 * dt * k2, pm, zm, kappa, gamma, nw)
    k4 = _rhs(s + dt * k3, p1, z1, kappa, gamma, nw)
    new = s + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    if not all_finite(new):
        return CODE_NONFINITE  # keep the last good state
    code = project_step(new[0:3], lower, upper)
    s[:] = new
    return code


@numba.njit(cache=True)
def cov_diag(s: NDArray[np.float64], dt: float, out: NDArray[np.float64]) -> None:
    """σ̂² T_s diag(R⁻¹), σ̂² = 2J/W; inf while R is singular."""
    r = s[3:12].reshape((3, 3))
    theta = s[0:3]
    det = (r[0, 0] * (r[1, 1] * r[2, 2] - r[1, 2] * r[2, 1])
           - r[0, 1] * (r[1, 0] * r[2, 2] - r[1, 2] * r[2, 0])
           + r[0, 2] * (r[1, 0] * r[2, 1] - r[1, 1] * r[2, 0]))
    two_j = theta @ (r @ theta) + 2.0 * (theta @ s[12:15]) + s[15]  # 2J (D.5)
    w = s[16]
    scale = (max(two_j, 0.0) / w) * dt if w > 0 else np.inf
    scale_ok = det > 1e-300 * max(1.0, abs(r[0, 0] * r[1, 1] * r[2, 2]))
    if not scale_ok or det <= 0:
        out[:] = np.inf
        return
    out[0] = scale * (r[1, 1] * r[2, 2] - r[1, 2] * r[2, 1]) / det
    out[1] = scale * (r[0, 0] * r[2, 2] - r[0, 2] * r[2, 0]) / det
    out[2] = scale * (r[0, 0] * r[1, 1] - r[0, 1] * r[1, 0]) / det


@numba.njit(cache=True)
def ial_run(s: NDArray[np.float64], prev: NDArray[np.float64], has_prev: bool, inputs: NDArray[np.float64],
            dt: float, kappa: float, gamma: NDArray[np.float64], nw: NDArray[np.float64],
            lower: NDArray[np.float64], upper: NDArray[np.float64], linear: bool
            ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """ial_step over inputs[N, 4]; s and prev are updated in place."""
    n = inputs.shape[0]
    theta = np.empty((n, 3))
    cov = np.empty((n, 3))
    codes = np.zeros(n, dtype=np.int64)
    row = np.empty(3)
    for k in range(n):
        if has_prev:
            codes[k] = ial_step(s, prev, inputs[k], dt, kappa, gamma, nw, lower, upper, linear)
        prev[:] = inputs[k]
        has_prev = True
        theta[k] = s[0:3]
        cov_diag(s, dt, row)
        cov[k] = row
    return theta, cov, codes


# data of `ial_form_step` (compiled_estimator layout): [s (17) | prev (4) | Γ diag (3) | N diag (3) |
# lower (3) | upper (3) | dt, κ_f]
_IAL_PREV = _N_STATE
_IAL_GAMMA = _IAL_PREV + 4
_IAL_NW = _IAL_GAMMA + 3
_IAL_LOWER = _IAL_NW + 3
_IAL_UPPER = _IAL_LOWER + 3
_IAL_DT = _IAL_UPPER + 3
_IAL_KAPPA = _IAL_DT + 1


@numba.njit(ESTIMATOR_SIGNATURE, cache=True)
def ial_form_step(data: NDArray[np.float64], index: NDArray[np.int64], w: NDArray[np.float64]) -> int:
    """`IntegralAdaptiveLaw.update` with w = [φ₀, φ₁, φ₂, z]: `ial_step` on the layout above."""
    code = 0
    if index[I_HAS_PREV] != 0:
        code = ial_step(data[0:_N_STATE], data[_IAL_PREV:_IAL_GAMMA], w[0:4], data[_IAL_DT], data[_IAL_KAPPA],
                        data[_IAL_GAMMA:_IAL_NW], data[_IAL_NW:_IAL_LOWER], data[_IAL_LOWER:_IAL_UPPER],
                        data[_IAL_UPPER:_IAL_DT], index[I_LINEAR] != 0)
    end_sample(data, _IAL_PREV, 4, index, w, code)
    return code


# -- Python faces -------------------------------------------------------------------------------------
class IntegralAdaptiveLaw(RecursiveEstimator):
    """Integral adaptive law (D.5)–(D.6): `update(phi, z) -> θ`, `batch(phi, z) -> EstimateTrace`."""

    n_inputs = 4

    def __init__(self, params: IntegralAdaptiveParams, sample_rate_hz: float) -> None:
        super().__init__(params, sample_rate_hz)

    def _configure(self) -> None:
        super()._configure()
        p: IntegralAdaptiveParams = self._params
        self._gamma = np.asarray(p.adaptive_gain, dtype=float)
        self._nw = np.asarray(p.normalization, dtype=float)
        self._linear = p.hold == "linear"

    def _initial_state(self, theta0: NDArray[np.float64]) -> NDArray[np.float64]:
        s = np.zeros(_N_STATE)
        s[0:3] = theta0
        project_step(s[0:3], self._lower, self._upper)
        return s

    def _step(self, prev: NDArray[np.float64], cur: NDArray[np.float64]) -> int:
        p: IntegralAdaptiveParams = self._params
        return int(ial_step(self.state, prev, cur, self.dt, p.forgetting_factor, self._gamma, self._nw,
                            self._lower, self._upper, self._linear))

    def _run(self, inputs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                          NDArray[np.int64]]:
        p: IntegralAdaptiveParams = self._params
        out = ial_run(self.state, self._prev, self._has_prev, inputs, self.dt, p.forgetting_factor,
                      self._gamma, self._nw, self._lower, self._upper, self._linear)
        if inputs.shape[0]:
            self._has_prev = True
        return out

    def _theta(self) -> NDArray[np.float64]:
        return self.state[0:3]

    def _covariance_diag(self) -> NDArray[np.float64]:
        out = np.empty(3)
        cov_diag(self.state, self.dt, out)
        return out

    def compiled_form(self, samples: int) -> CompiledForm:
        """`update` as a compiled estimator (`ial_form_step`, w = [φ₀, φ₁, φ₂, z]); the tuning is read
        at each call, so `set_params` between compiled runs takes effect. `store()` hands θ, R, Q, S, W,
        the previous inputs and the status counters back."""
        p: IntegralAdaptiveParams = self._params
        return estimator_form(self, ial_form_step, [self._gamma, self._nw, self._lower, self._upper,
                                                    [self.dt, p.forgetting_factor]])

    # law-specific accessors ------------------------------------------------------------------
    @property
    def gain(self) -> NDArray[np.float64]:
        """Γ as a matrix (D.5)."""
        return np.diag(self._gamma)

    @property
    def gain_arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(Γ diagonal, normalisation diagonal) as the kernels read them (D.5)–(D.6)."""
        return self._gamma, self._nw

    @property
    def information(self) -> NDArray[np.float64]:
        """R of (D.5): the forgetting-weighted ∫ φφᵀ/m²."""
        return self.state[3:12].reshape(3, 3).copy()

    @property
    def cost(self) -> float:
        """J(θ̂) of (D.5) at the current estimate."""
        s = self.state
        r = s[3:12].reshape(3, 3)
        th = s[0:3]
        return 0.5 * float(th @ r @ th + 2 * th @ s[12:15] + s[15])

    def update(self, phi: ArrayLike, z: float) -> NDArray[np.float64]:
        """Advance the law to this sample with regressor φ_k (3,) and output z_k; returns θ_k."""
        cur = np.empty(4)
        cur[0:3] = np.asarray(phi, dtype=float).reshape(3)
        cur[3] = float(z)
        return self._update(cur)

    def batch(self, phi: ArrayLike, z: ArrayLike) -> EstimateTrace:
        """`update` over φ[N, 3] and z[N]; continues from (and advances) the current state."""
        phi_arr = np.asarray(phi, dtype=float).reshape(-1, 3)
        z_arr = np.asarray(z, dtype=float).reshape(-1)
        if phi_arr.shape[0] != z_arr.shape[0]:
            raise ValueError(
                f"phi and z must have the same length, got {phi_arr.shape[0]} and {z_arr.shape[0]}"
            )
        return self._batch(np.column_stack([phi_arr, z_arr]))


def integral_adaptive_batch(phi: ArrayLike, z: ArrayLike, params: IntegralAdaptiveParams,
                            sample_rate_hz: float) -> EstimateTrace:
    """The integral adaptive law over a whole record from θ₀ (the batch face as a function)."""
    return IntegralAdaptiveLaw(params, sample_rate_hz).batch(phi, z)
