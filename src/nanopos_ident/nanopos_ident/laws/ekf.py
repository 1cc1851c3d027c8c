"""Continuous extended Kalman filter for joint state and parameter estimation, Appendix D.3.1,
applied to (5.2) as in §5.3.2.

The state of (5.2) is augmented with the parameters, modelled as Wiener processes:
χ = [x₁, x₂, b₀, a₁, a₀] (the thesis orders θ as [a₀, a₁, b₀] inside its EKF; here the order
of θ is (b₀, a₁, a₀) everywhere, and `from_thesis_units` reorders the thesis' Q).

    f(χ, u) = [x₂, −a₀x₁ − a₁x₂ + b₀u, 0, 0, 0]ᵀ,   h(χ) = x₁         (5.2), (D.7)
    F = ∂f/∂χ = [[0, 1, 0, 0, 0], [−a₀, −a₁, u, −x₂, −x₁], 0, 0, 0],   H = [1, 0, 0, 0, 0]
    χ̂̇ = f(χ̂, u) + K (y − h(χ̂)),   K = P Hᵀ R⁻¹,   Ṗ = F P + P Fᵀ + Q − K H P    (D.3.1)

u and y are the pre-filtered ũ = W_r W_a W_p u and ỹ = W_p y_m of fig. 5.4. The ODEs are
integrated with fourth-order Runge–Kutta from sample to sample (§5.4.3), u and y linearly
interpolated across the interval (`hold="linear"`) or held at the previous sample ("zoh").
SI units: x₁ in m, x₂ in m/s, R in m²·s (R = R_d T_s, §5.4.3), Q in (unit)²/s.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from nanopos_ident.laws.compiled_estimator import I_HAS_PREV, I_LINEAR, end_sample, estimator_form
from nanopos_ident.laws.projection import CODE_NONFINITE, ParameterBounds, all_finite, project_step
from nanopos_ident.laws.regressor import MICROMETRE, EstimateTrace, RecursiveEstimator, WithTheta0
from nanopos_plant.compiled import ESTIMATOR_SIGNATURE, CompiledForm

HOLDS = ("linear", "zoh")
N_AUG = 5  # χ = [x1, x2, b0, a1, a0]
_N_STATE = N_AUG + N_AUG * N_AUG


def augmented_scale(length_unit: float = MICROMETRE) -> NDArray[np.float64]:
    """χ_SI = scale · χ_thesis for χ = [x₁, x₂, b₀, a₁, a₀]."""
    return np.array([length_unit, length_unit, length_unit, 1.0, 1.0])


def thesis_order_to_ours(values_x1_x2_a0_a1_b0: ArrayLike) -> NDArray[np.float64]:
    """Reorder a 5-vector from the thesis' EKF order [x₁, x₂, a₀, a₁, b₀] (§5.3.2) to ours."""
    v = np.asarray(values_x1_x2_a0_a1_b0, dtype=float).reshape(5)
    return v[[0, 1, 4, 3, 2]]


def check_augmented_params(p: Any) -> None:
    """Checks shared by the EKF and hybrid EKF params (fields of χ, θ₀, x₀, hold, bounds)."""
    if len(p.process_noise) != N_AUG or not all(q >= 0 for q in p.process_noise):
        raise ValueError(
            f"process_noise must be 5 numbers >= 0 (diag Q for x1, x2, b0, a1, a0), got {p.process_noise} (D.7)"
        )
    if len(p.initial_covariance) != N_AUG or not all(q > 0 for q in p.initial_covariance):
        raise ValueError(
            f"initial_covariance must be 5 numbers > 0 (diag P(0)), got {p.initial_covariance} (D.3.1)"
        )
    if len(p.theta0) != 3 or not all(np.isfinite(p.theta0)):
        raise ValueError(f"theta0 must be 3 finite numbers (b0, a1, a0), got {p.theta0} (§5.4.3)")
    if len(p.x0) != 2 or not all(np.isfinite(p.x0)):
        raise ValueError(f"x0 must be 2 finite numbers (x1, x2), got {p.x0} (§5.4.3)")
    if p.hold not in HOLDS:
        raise ValueError(f"hold must be one of {HOLDS}, got {p.hold!r}")
    if p.bounds is not None:
        p.bounds.validated()


@dataclass(frozen=True)
class EKFParams(WithTheta0):
    """Tuning of the continuous EKF (D.3.1), SI units, χ order [x₁, x₂, b₀, a₁, a₀]."""

    process_noise: tuple[float, ...]  # diag Q, spectral densities (D.7)
    measurement_noise: float  # R, m²·s (D.7); R = R_d T_s (§5.4.3)
    initial_covariance: tuple[float, ...]  # diag P(0) (D.3.1); §5.4.3 uses 10·Q
    theta0: tuple[float, float, float]  # (b₀, a₁, a₀)
    x0: tuple[float, float] = (0.0, 0.0)  # x̂(0) (§5.4.3: zero)
    bounds: ParameterBounds | None = None
    hold: str = "linear"

    def validated(self) -> EKFParams:
        """Self, or ValueError naming the bad field."""
        check_augmented_params(self)
        if not self.measurement_noise > 0:
            raise ValueError(f"measurement_noise must be > 0 (R), got {self.measurement_noise} (D.7)")
        return self

    @classmethod
    def from_thesis_units(
        cls,
        process_noise: ArrayLike,
        measurement_variance: float,
        sample_rate_hz: float,
        theta0: ArrayLike,
        initial_covariance_factor: float = 10.0,
        bounds: ParameterBounds | None = None,
        length_unit: float = MICROMETRE,
        hold: str = "linear",
    ) -> EKFParams:
        """From §5.4.3: Q in the thesis' order [x₁, x₂, a₀, a₁, b₀] and µm units, R_d = σ_y² (µm²),
        R = R_d T_s, P(0) = factor · Q, θ₀ = (b₀ µm s⁻² V⁻¹, a₁, a₀)."""
        scale = augmented_scale(length_unit)
        q = thesis_order_to_ours(process_noise) * scale**2
        th0 = np.asarray(theta0, dtype=float).reshape(3) * np.array([length_unit, 1.0, 1.0])
        return cls(
            process_noise=tuple(float(v) for v in q),
            measurement_noise=float(measurement_variance) * length_unit**2 / sample_rate_hz,
            initial_covariance=tuple(float(v) for v in initial_covariance_factor * q),
            theta0=(float(th0[0]), float(th0[1]), float(th0[2])),
            bounds=bounds,
            hold=hold,
        ).validated()



# -- compiled kernels (shared with hybrid_ekf) ----------------------------------------------------------
@numba.njit(cache=True)
def model_f_and_jacobian(chi: NDArray[np.float64], u: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """f(χ, u) and F = ∂f/∂χ of the augmented model (5.2), χ = [x₁, x₂, b₀, a₁, a₀]."""
    x1, x2, b0, a1, a0 = chi[0], chi[1], chi[2], chi[3], chi[4]
    f = np.zeros(N_AUG)
    f[0] = x2  # ẋ₁ = x₂ (5.2)
    f[1] = -a0 * x1 - a1 * x2 + b0 * u  # ẋ₂ (5.2)
    jac = np.zeros((N_AUG, N_AUG))
    jac[0, 1] = 1.0
    jac[1, 0], jac[1, 1], jac[1, 2], jac[1, 3], jac[1, 4] = -a0, -a1, u, -x2, -x1
    return f, jac


@numba.njit(cache=True)
def _rhs(s: NDArray[np.float64], u: float, y: float, q: NDArray[np.float64], r: float,
         correct: bool) -> NDArray[np.float64]:
    n = N_AUG
    x1, x2, b0, a1, a0 = s[0], s[1], s[2], s[3], s[4]
    p = s[n:].reshape((n, n))
    # F has two non-zero rows (model_f_and_jacobian): row 0 = e₂ᵀ, row 1 = [−a₀, −a₁, u, −x₂, −x₁]
    j1 = np.array([-a0, -a1, u, -x2, -x1])
    fp = np.zeros((n, n))
    for c in range(n):
        fp[0, c] = p[1, c]
        acc = 0.0
        for m in range(n):
            acc += j1[m] * p[m, c]
        fp[1, c] = acc
    ds = np.empty(_N_STATE)
    ds[0] = x2  # ẋ₁ = x₂ (5.2)
    ds[1] = -a0 * x1 - a1 * x2 + b0 * u  # ẋ₂ (5.2)
    ds[2] = ds[3] = ds[4] = 0.0  # θ̇ = 0 (+ w): Wiener-process parameters (D.3.1)
    innovation = y - x1
    for i in range(n):
        if correct:
            ds[i] += p[i, 0] / r * innovation  # + K(y − h(χ̂)), K = P Hᵀ R⁻¹ (D.3.1)
        for c in range(n):
            v = fp[i, c] + fp[c, i]  # F P + P Fᵀ (D.3.1)
            if correct:
                v -= p[i, 0] * p[0, c] / r  # − K H P (D.3.1)
            if i == c:
                v += q[i]  # + Q (D.3.1)
            ds[n + i * n + c] = v
    return ds


@numba.njit(cache=True)
def rk4_interval(s: NDArray[np.float64], u0: float, u1: float, y0: float, y1: float, h: float,
                 q: NDArray[np.float64], r: float, correct: bool) -> NDArray[np.float64]:
    """One RK4 step of length h with u, y linear from (u0, y0) to (u1, y1)."""
    um, ym = 0.5 * (u0 + u1), 0.5 * (y0 + y1)
    k1 = _rhs(s, u0, y0, q, r, correct)
    k2 = _rhs(s + 0.5 * h * k1, um, ym, q, r, correct)
    k3 = _rhs(s + 0.5 * h * k2, um, ym, q, r, correct)
    k4 = _rhs(s + h * k3, u1, y1, q, r, correct)
    return s + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@numba.njit(cache=True)
def accept(s: NDArray[np.float64], new: NDArray[np.float64], lower: NDArray[np.float64],
           upper: NDArray[np.float64]) -> int:
    """Symmetrise P, reject non-finite / non-positive variances, project θ; copy into s."""
    p = new[N_AUG:].reshape((N_AUG, N_AUG))
    new[N_AUG:] = (0.5 * (p + p.T)).ravel()
    if not all_finite(new):
        return CODE_NONFINITE
    for i in range(N_AUG):
        if new[N_AUG + i * (N_AUG + 1)] <= 0.0:
            return CODE_NONFINITE
    code = project_step(new[2:5], lower, upper)
    s[:] = new
    return code


@numba.njit(cache=True)
def ekf_step(s: NDArray[np.float64], prev: NDArray[np.float64], cur: NDArray[np.float64], dt: float,
             q: NDArray[np.float64], r: float, lower: NDArray[np.float64], upper: NDArray[np.float64],
             linear: bool) -> int:
    """Continuous EKF over one sample interval; inputs [u, y] at the previous and this sample."""
    u1, y1 = (cur[0], cur[1]) if linear else (prev[0], prev[1])
    new = rk4_interval(s, prev[0], u1, prev[1], y1, dt, q, r, True)
    return accept(s, new, lower, upper)


@numba.njit(cache=True)
def ekf_run(s: NDArray[np.float64], prev: NDArray[np.float64], has_prev: bool, inputs: NDArray[np.float64],
            dt: float, q: NDArray[np.float64], r: float, lower: NDArray[np.float64],
            upper: NDArray[np.float64], linear: bool
            ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """ekf_step over inputs[N, 2]; s and prev are updated in place."""
    n = inputs.shape[0]
    theta = np.empty((n, 3))
    cov = np.empty((n, 3))
    codes = np.zeros(n, dtype=np.int64)
    for k in range(n):
        if has_prev:
            codes[k] = ekf_step(s, prev, inputs[k], dt, q, r, lower, upper, linear)
        prev[:] = inputs[k]
        has_prev = True
        theta[k] = s[2:5]
        for i in range(3):
            cov[k, i] = s[N_AUG + (2 + i) * (N_AUG + 1)]
    return theta, cov, codes


# data of the EKF form steps (compiled_estimator layout): [s (30) | prev (2) | Q diag (5) | lower (3) |
# upper (3) | dt, R (continuous EKF) or R_d (hybrid EKF)]; the hybrid EKF's sub-steps in index[I_EXTRA]
AUG_PREV = _N_STATE
AUG_Q = AUG_PREV + 2
AUG_LOWER = AUG_Q + N_AUG
AUG_UPPER = AUG_LOWER + 3
AUG_DT = AUG_UPPER + 3
AUG_R = AUG_DT + 1


@numba.njit(ESTIMATOR_SIGNATURE, cache=True)
def ekf_form_step(data: NDArray[np.float64], index: NDArray[np.int64], w: NDArray[np.float64]) -> int:
    """`ContinuousEKF.update` with w = [ũ, ỹ]: `ekf_step` on the layout above."""
    code = 0
    if index[I_HAS_PREV] != 0:
        code = ekf_step(data[0:_N_STATE], data[AUG_PREV:AUG_Q], w[0:2], data[AUG_DT], data[AUG_Q:AUG_LOWER],
                        data[AUG_R], data[AUG_LOWER:AUG_UPPER], data[AUG_UPPER:AUG_DT], index[I_LINEAR] != 0)
    end_sample(data, AUG_PREV, 2, index, w, code)
    return code


# -- Python faces -------------------------------------------------------------------------------------------
class AugmentedEstimator(RecursiveEstimator):
    n_inputs = 2

    def _initial_state(self, theta0: NDArray[np.float64]) -> NDArray[np.float64]:
        p = self._params
        s = np.zeros(_N_STATE)
        s[0:2] = p.x0
        s[2:5] = theta0
        project_step(s[2:5], self._lower, self._upper)
        s[N_AUG:] = np.diag(np.asarray(p.initial_covariance, dtype=float)).ravel()
        return s

    def _configure(self) -> None:
        super()._configure()
        self._q = np.asarray(self._params.process_noise, dtype=float)
        self._linear = self._params.hold == "linear"

    def _theta(self) -> NDArray[np.float64]:
        return self.state[2:5]

    def _covariance_diag(self) -> NDArray[np.float64]:
        return np.diag(self.covariance)[2:5].copy()

    @property
    def covariance(self) -> NDArray[np.float64]:
        """Error covariance P of χ = [x₁, x₂, b₀, a₁, a₀]."""
        return self.state[N_AUG:].reshape(N_AUG, N_AUG).copy()

    @property
    def state_estimate(self) -> NDArray[np.float64]:
        """x̂ = (x₁ m, x₂ m/s) of (5.2)."""
        return self.state[0:2].copy()

    def update(self, u: float, y: float) -> NDArray[np.float64]:
        """Advance to this sample with input ũ_k (V) and measurement ỹ_k (m); returns θ_k."""
        return self._update(np.array([float(u), float(y)]))

    def batch(self, u: ArrayLike, y: ArrayLike) -> EstimateTrace:
        """`update` over u[N], y[N]; continues from (and advances) the current state."""
        u_arr = np.asarray(u, dtype=float).reshape(-1)
        y_arr = np.asarray(y, dtype=float).reshape(-1)
        if u_arr.shape != y_arr.shape:
            raise ValueError(f"u and y must have the same length, got {u_arr.size} and {y_arr.size}")
        return self._batch(np.column_stack([u_arr, y_arr]))


class ContinuousEKF(AugmentedEstimator):
    """Continuous EKF (D.3.1) for (5.2): `update(u, y) -> θ`, `batch(u, y) -> EstimateTrace`."""

    def __init__(self, params: EKFParams, sample_rate_hz: float) -> None:
        super().__init__(params, sample_rate_hz)

    def _step(self, prev: NDArray[np.float64], cur: NDArray[np.float64]) -> int:
        p: EKFParams = self._params
        return int(ekf_step(self.state, prev, cur, self.dt, self._q, p.measurement_noise,
                            self._lower, self._upper, self._linear))

    def compiled_form(self, samples: int) -> CompiledForm:
        """`update` as a compiled estimator (`ekf_form_step`, w = [ũ, ỹ]); the tuning is read at each
        call, so `set_params` between compiled runs takes effect. `store()` hands χ̂, P, the previous
        inputs and the status counters back."""
        p: EKFParams = self._params
        return estimator_form(self, ekf_form_step, [self._q, self._lower, self._upper,
                                                    [self.dt, p.measurement_noise]])

    def _run(self, inputs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                          NDArray[np.int64]]:
        p: EKFParams = self._params
        out = ekf_run(self.state, self._prev, self._has_prev, inputs, self.dt, self._q, p.measurement_noise,
                      self._lower, self._upper, self._linear)
        if inputs.shape[0]:
            self._has_prev = True
        return out


def ekf_batch(u: ArrayLike, y: ArrayLike, params: EKFParams, sample_rate_hz: float) -> EstimateTrace:
    """The continuous EKF over a whole record from θ₀ (the batch face as a function)."""
    return ContinuousEKF(params, sample_rate_hz).batch(u, y)
