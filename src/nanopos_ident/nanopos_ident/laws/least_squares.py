"""Modified least squares with forgetting factor and covariance bound, Appendix D.1 (D.1)–(D.4),
applied to (5.1) as in §5.3.1 (the "RLS" of chapter 5).

    ε = (z − θ̂ᵀφ) / m²,   m² = 1 + φᵀPφ                      (D.2), (D.4)
    θ̂̇ = P ε φ,            θ̂(0) = θ₀
    Ṗ = κ_f P − P φ φᵀ P / m²  if ‖P‖ ≤ R₀, else 0;   P(0) = Q₀⁻¹   (D.3)

The continuous law is integrated with fourth-order Runge–Kutta from sample to sample (§5.4.3),
φ and z linearly interpolated across the interval (`hold="linear"`) or held (`hold="zoh"`).
‖P‖ is the Frobenius norm of P scaled by its initial diagonal, P̃ = D P D with
D = diag(P(0))^{-1/2}, so R₀ is a dimensionless ratio independent of units (P(0) has
‖P̃(0)‖ = ‖I‖ = √3). Units are SI; `LeastSquaresParams.from_thesis_units` converts the
µm-based tuning of §5.4.3 (P(0) = diag(1e6, 1e-1, 1e7), κ_f = 0.25).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from nanopos_ident.laws.compiled_estimator import I_HAS_PREV, I_LINEAR, end_sample, estimator_form
from nanopos_ident.laws.projection import (
    CODE_COVARIANCE_FROZEN,
    CODE_NONFINITE,
    ParameterBounds,
    all_finite,
    project_step,
)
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
_N_STATE = 12  # θ(3), P(9)


@dataclass(frozen=True)
class LeastSquaresParams(WithTheta0):
    """Tuning of the modified least-squares law (D.1)–(D.4), SI units."""

    forgetting_factor: float  # κ_f, 1/s (D.3)
    initial_covariance: tuple[float, float, float]  # diag P(0) = Q₀⁻¹ (D.3), units (θ_i)²
    theta0: tuple[float, float, float]  # θ̂(0) = (b₀, a₁, a₀)
    covariance_bound: float = 1e6  # R₀ on ‖D P D‖_F, dimensionless (D.3); ≥ √3
    bounds: ParameterBounds | None = None  # projection box; None → no projection
    hold: str = "linear"  # inter-sample interpolation of φ and z: "linear" | "zoh"

    def validated(self) -> LeastSquaresParams:
        """Self, or ValueError naming the bad field."""
        if not self.forgetting_factor >= 0:
            raise ValueError(f"forgetting_factor must be >= 0 (κ_f), got {self.forgetting_factor} (D.3)")
        if len(self.initial_covariance) != 3 or not all(p > 0 for p in self.initial_covariance):
            raise ValueError(
                f"initial_covariance must be 3 positive numbers (P(0) = Q0^-1 > 0), "
                f"got {self.initial_covariance} (D.3)"
            )
        if len(self.theta0) != 3 or not all(np.isfinite(self.theta0)):
            raise ValueError(f"theta0 must be 3 finite numbers (b0, a1, a0), got {self.theta0} (D.3)")
        if not self.covariance_bound >= np.sqrt(3.0):
            raise ValueError(
                f"covariance_bound must be >= sqrt(3) so that ||P(0)|| <= R0, got {self.covariance_bound} (D.3)"
            )
        if self.hold not in HOLDS:
            raise ValueError(f"hold must be one of {HOLDS}, got {self.hold!r}")
        if self.bounds is not None:
            self.bounds.validated()
        return self

    @classmethod
    def from_thesis_units(
        cls,
        forgetting_factor: float,
        initial_covariance: ArrayLike,
        theta0: ArrayLike,
        covariance_bound: float = 1e6,
        bounds: ParameterBounds | None = None,
        length_unit: float = MICROMETRE,
        hold: str = "linear",
    ) -> LeastSquaresParams:
        """From the thesis' µm-based P(0) and θ₀ (§5.4.3) to the equivalent SI law."""
        p0 = gain_matrix_to_si(np.asarray(initial_covariance, dtype=float).reshape(3), length_unit)
        th0 = theta_to_si(theta0, length_unit)
        return cls(
            forgetting_factor=float(forgetting_factor),
            initial_covariance=(float(p0[0]), float(p0[1]), float(p0[2])),
            theta0=(float(th0[0]), float(th0[1]), float(th0[2])),
            covariance_bound=float(covariance_bound),
            bounds=bounds,
            hold=hold,
        ).validated()



# -- compiled kernel -------------------------------------------------------------------------------
@numba.njit(cache=True)
def _rhs(s: NDArray[np.float64], phi: NDArray[np.float64], z: float, kappa: float,
         update_p: bool) -> NDArray[np.float64]:
    p_phi = np.empty(3)
    for i in range(3):
        p_phi[i] = s[3 + 3 * i] * phi[0] + s[4 + 3 * i] * phi[1] + s[5 + 3 * i] * phi[2]
    m2 = 1.0 + phi[0] * p_phi[0] + phi[1] * p_phi[1] + phi[2] * p_phi[2]  # (D.4)
    eps = (z - s[0] * phi[0] - s[1] * phi[1] - s[2] * phi[2]) / m2  # (D.2)
    ds = np.zeros(_N_STATE)
    for i in range(3):
        ds[i] = eps * p_phi[i]  # θ̂̇ = P ε φ (D.3)
    if update_p:
        for i in range(3):
            for j in range(3):
                ds[3 + 3 * i + j] = kappa * s[3 + 3 * i + j] - p_phi[i] * p_phi[j] / m2  # Ṗ (D.3)
    return ds


@numba.njit(cache=True)
def _scaled_norm(s: NDArray[np.float64], p0_diag: NDArray[np.float64]) -> float:
    p = s[3:12].reshape((3, 3))
    acc = 0.0
    for i in range(3):
        for j in range(3):
            v = p[i, j] / np.sqrt(p0_diag[i] * p0_diag[j])
            acc += v * v
    return np.sqrt(acc)


@numba.njit(cache=True)
def ls_step(s: NDArray[np.float64], prev: NDArray[np.float64], cur: NDArray[np.float64], dt: float,
            kappa: float, p0_diag: NDArray[np.float64], r0: float,
            lower: NDArray[np.float64], upper: NDArray[np.float64], linear: bool) -> int:
    """RK4 over one sample interval; inputs [φ₀, φ₁, φ₂, z] at the previous and this sample."""
    p0, z0 = prev[0:3], prev[3]
    if linear:
        p1, z1 = cur[0:3], cur[3]
    else:
        p1, z1 = p0, z0
    pm, zm = 0.5 * (p0 + p1), 0.5 * (z0 + z1)
    update_p = _scaled_norm(s, p0_diag) <= r0  # ‖P‖ ≤ R₀ (D.3), decided once per interval
    k1 = _rhs(s, p0, z0, kappa, update_p)
    k2 = _rhs(s + 0.5 * dt * k1, pm, zm, kappa, update_p)
    k3 = _rhs(s + 0.5 * dt * k2, pm, zm, kappa, update_p)
    k4 = _rhs(s + dt * k3, p1, z1, kappa, update_p)
    new = s + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    p_new = new[3:12].reshape((3, 3))
    sym = 0.5 * (p_new + p_new.T)
    new[3:12] = sym.ravel()
    if not all_finite(new):
        return CODE_NONFINITE  # keep the last good state
    for i in range(3):
        if sym[i, i] <= 0.0:
            return CODE_NONFINITE  # P lost positive definiteness: keep the last good state
    code = project_step(new[0:3], lower, upper)
    if not update_p:
        code |= CODE_COVARIANCE_FROZEN
    s[:] = new
    return code


@numba.njit(cache=True)
def ls_run(s: NDArray[np.float64], prev: NDArray[np.float64], has_prev: bool, inputs: NDArray[np.float64],
           dt: float, kappa: float, p0_diag: NDArray[np.float64], r0: float,
           lower: NDArray[np.float64], upper: NDArray[np.float64], linear: bool
           ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """ls_step over inputs[N, 4]; s and prev are updated in place."""
    n = inputs.shape[0]
    theta = np.empty((n, 3))
    cov = np.empty((n, 3))
    codes = np.zeros(n, dtype=np.int64)
    for k in range(n):
        if has_prev:
            codes[k] = ls_step(s, prev, inputs[k], dt, kappa, p0_diag, r0, lower, upper, linear)
        prev[:] = inputs[k]
        has_prev = True
        theta[k] = s[0:3]
        cov[k, 0], cov[k, 1], cov[k, 2] = s[3], s[7], s[11]
    return theta, cov, codes


# data of `ls_form_step` (compiled_estimator layout): [s (12) | prev (4) | P(0) diag (3) | lower (3) |
# upper (3) | dt, κ_f, R₀]
_LS_PREV = _N_STATE
_LS_P0 = _LS_PREV + 4
_LS_LOWER = _LS_P0 + 3
_LS_UPPER = _LS_LOWER + 3
_LS_DT = _LS_UPPER + 3
_LS_KAPPA = _LS_DT + 1
_LS_R0 = _LS_DT + 2


@numba.njit(ESTIMATOR_SIGNATURE, cache=True)
def ls_form_step(data: NDArray[np.float64], index: NDArray[np.int64], w: NDArray[np.float64]) -> int:
    """`ModifiedLeastSquares.update` with w = [φ₀, φ₁, φ₂, z]: `ls_step` on the layout above."""
    code = 0
    if index[I_HAS_PREV] != 0:
        code = ls_step(data[0:_N_STATE], data[_LS_PREV:_LS_P0], w[0:4], data[_LS_DT], data[_LS_KAPPA],
                       data[_LS_P0:_LS_LOWER], data[_LS_R0], data[_LS_LOWER:_LS_UPPER],
                       data[_LS_UPPER:_LS_DT], index[I_LINEAR] != 0)
    end_sample(data, _LS_PREV, 4, index, w, code)
    return code


# -- Python faces -------------------------------------------------------------------------------------
class ModifiedLeastSquares(RecursiveEstimator):
    """Modified least squares with forgetting (D.1)–(D.4): `update(phi, z) -> θ`, `batch(phi, z)`."""

    n_inputs = 4

    def __init__(self, params: LeastSquaresParams, sample_rate_hz: float) -> None:
        super().__init__(params, sample_rate_hz)

    def _configure(self) -> None:
        super()._configure()
        p: LeastSquaresParams = self._params
        self._p0 = np.asarray(p.initial_covariance, dtype=float)
        self._linear = p.hold == "linear"

    def _initial_state(self, theta0: NDArray[np.float64]) -> NDArray[np.float64]:
        s = np.zeros(_N_STATE)
        s[0:3] = theta0
        project_step(s[0:3], self._lower, self._upper)
        s[3:12] = np.diag(self._p0).ravel()  # P(0) = Q₀⁻¹ (D.3)
        return s

    def _step(self, prev: NDArray[np.float64], cur: NDArray[np.float64]) -> int:
        p: LeastSquaresParams = self._params
        return int(ls_step(self.state, prev, cur, self.dt, p.forgetting_factor, self._p0, p.covariance_bound,
                           self._lower, self._upper, self._linear))

    def _run(self, inputs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                          NDArray[np.int64]]:
        p: LeastSquaresParams = self._params
        out = ls_run(self.state, self._prev, self._has_prev, inputs, self.dt, p.forgetting_factor, self._p0,
                     p.covariance_bound, self._lower, self._upper, self._linear)
        if inputs.shape[0]:
            self._has_prev = True
        return out

    def _theta(self) -> NDArray[np.float64]:
        return self.state[0:3]

    def _covariance_diag(self) -> NDArray[np.float64]:
        return np.diag(self.state[3:12].reshape(3, 3)).copy()

    def compiled_form(self, samples: int) -> CompiledForm:
        """`update` as a compiled estimator (`ls_form_step`, w = [φ₀, φ₁, φ₂, z]); the tuning is read
        at each call, so `set_params` between compiled runs takes effect. `store()` hands θ, P, the
        previous inputs and the status counters back."""
        p: LeastSquaresParams = self._params
        return estimator_form(self, ls_form_step, [self._p0, self._lower, self._upper,
                                                   [self.dt, p.forgetting_factor, p.covariance_bound]])

    @property
    def covariance(self) -> NDArray[np.float64]:
        """P of (D.3)."""
        return self.state[3:12].reshape(3, 3).copy()

    @property
    def covariance_norm(self) -> float:
        """‖D P D‖_F, the quantity compared with R₀ (D.3)."""
        return float(_scaled_norm(self.state, self._p0))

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


def least_squares_batch(phi: ArrayLike, z: ArrayLike, params: LeastSquaresParams,
                        sample_rate_hz: float) -> EstimateTrace:
    """Modified least squares over a whole record from θ₀ (the batch face as a function)."""
    return ModifiedLeastSquares(params, sample_rate_hz).batch(phi, z)
