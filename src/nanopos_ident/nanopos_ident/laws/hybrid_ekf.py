"""Hybrid (continuous–discrete) extended Kalman filter, Appendix D.3.2, applied to (5.2) as in
§5.3.2: the prediction runs in continuous time with sub-steps shorter than T_s (§5.4.3 uses
T_s/4, i.e. 40 kHz at fs = 10 kHz), the correction is discrete at each sample.

(1) a priori, from k−1 to k⁻, in `substeps` RK4 steps:   χ̇ = f(χ, u),  Ṗ = F P + P Fᵀ + Q
(2) a posteriori at k:
    K_k = P_k⁻ Hᵀ (H P_k⁻ Hᵀ + R_d)⁻¹
    χ̂_k = χ̂_k⁻ + K_k (y_k − h(χ̂_k⁻))
    P_k = (I − K_k H) P_k⁻ (I − K_k H)ᵀ + K_k R_d K_kᵀ           (D.3.2, Joseph form)

The thesis prints the Joseph form without the transpose on the second factor; the transpose is
what keeps P symmetric. The model, Jacobians and χ order are those of `ekf.py`. The input u is
held at u_{k−1} over the interval (D.3.2) with `hold="zoh"`, or interpolated linearly between
u_{k−1} and u_k (default, ũ being a smooth filtered signal).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from nanopos_ident.laws.compiled_estimator import I_EXTRA, I_HAS_PREV, I_LINEAR, end_sample, estimator_form
from nanopos_ident.laws.ekf import (
    AUG_DT,
    AUG_LOWER,
    AUG_PREV,
    AUG_Q,
    AUG_R,
    AUG_UPPER,
    N_AUG,
    AugmentedEstimator,
    accept,
    augmented_scale,
    check_augmented_params,
    rk4_interval,
    thesis_order_to_ours,
)
from nanopos_ident.laws.projection import CODE_NONFINITE, ParameterBounds
from nanopos_ident.laws.regressor import MICROMETRE, EstimateTrace, WithTheta0
from nanopos_plant.compiled import ESTIMATOR_SIGNATURE, CompiledForm


@dataclass(frozen=True)
class HybridEKFParams(WithTheta0):
    """Tuning of the hybrid (continuous–discrete) EKF (D.3.2), SI units."""

    process_noise: tuple[float, ...]  # diag Q, spectral densities (D.7)
    measurement_variance: float  # R_d, m² (D.3.2)
    initial_covariance: tuple[float, ...]  # diag P₀
    theta0: tuple[float, float, float]
    substeps: int = 4  # RK4 steps per sample in the prediction: T_s/4 (§5.4.3)
    x0: tuple[float, float] = (0.0, 0.0)
    bounds: ParameterBounds | None = None
    hold: str = "linear"

    def validated(self) -> HybridEKFParams:
        """Self, or ValueError naming the bad field."""
        check_augmented_params(self)
        if not self.measurement_variance > 0:
            raise ValueError(f"measurement_variance must be > 0 (R_d), got {self.measurement_variance} (D.3.2)")
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {self.substeps} (§5.4.3)")
        return self

    @classmethod
    def from_thesis_units(
        cls,
        process_noise: ArrayLike,
        measurement_variance: float,
        theta0: ArrayLike,
        substeps: int = 4,
        initial_covariance_factor: float = 10.0,
        bounds: ParameterBounds | None = None,
        length_unit: float = MICROMETRE,
        hold: str = "linear",
    ) -> HybridEKFParams:
        """From §5.4.3: Q in the thesis' order and µm units, R_d = σ_y² (µm²), P(0) = factor · Q."""
        scale = augmented_scale(length_unit)
        q = thesis_order_to_ours(process_noise) * scale**2
        th0 = np.asarray(theta0, dtype=float).reshape(3) * np.array([length_unit, 1.0, 1.0])
        return cls(
            process_noise=tuple(float(v) for v in q),
            measurement_variance=float(measurement_variance) * length_unit**2,
            initial_covariance=tuple(float(v) for v in initial_covariance_factor * q),
            theta0=(float(th0[0]), float(th0[1]), float(th0[2])),
            substeps=int(substeps),
            bounds=bounds,
            hold=hold,
        ).validated()



# -- compiled kernel --------------------------------------------------------------------------------
@numba.njit(cache=True)
def hekf_step(s: NDArray[np.float64], prev: NDArray[np.float64], cur: NDArray[np.float64], dt: float,
              q: NDArray[np.float64], r_d: float, substeps: int, lower: NDArray[np.float64],
              upper: NDArray[np.float64], linear: bool) -> int:
    """Prediction over [t_{k−1}, t_k] in `substeps` RK4 steps, then the correction with y_k."""
    h = dt / substeps
    new = s.copy()
    u0 = prev[0]
    du = (cur[0] - prev[0]) if linear else 0.0
    for i in range(substeps):
        ua = u0 + du * i / substeps
        ub = u0 + du * (i + 1) / substeps
        new = rk4_interval(new, ua, ub, 0.0, 0.0, h, q, 1.0, False)  # (1) of D.3.2
    p = new[N_AUG:].reshape((N_AUG, N_AUG)).copy()
    innovation_var = p[0, 0] + r_d  # H P⁻ Hᵀ + R_d
    if not (innovation_var > 0.0 and np.isfinite(innovation_var)):
        return CODE_NONFINITE
    k = p[:, 0] / innovation_var  # K_k (D.3.2)
    new[0:N_AUG] = new[0:N_AUG] + k * (cur[1] - new[0])  # χ̂_k (D.3.2)
    # P_k = (I − K H) P⁻ (I − K H)ᵀ + K R_d Kᵀ (D.3.2, Joseph form), H = [1, 0, 0, 0, 0]:
    # (I − KH) P = P − k p₀ᵀ, where p₀ is row 0 of P
    a = p.copy()
    for i in range(N_AUG):
        for c in range(N_AUG):
            a[i, c] -= k[i] * p[0, c]
    for i in range(N_AUG):
        for c in range(N_AUG):
            new[N_AUG + i * N_AUG + c] = a[i, c] - a[i, 0] * k[c] + r_d * k[i] * k[c]
    return accept(s, new, lower, upper)


@numba.njit(cache=True)
def hekf_run(s: NDArray[np.float64], prev: NDArray[np.float64], has_prev: bool, inputs: NDArray[np.float64],
             dt: float, q: NDArray[np.float64], r_d: float, substeps: int, lower: NDArray[np.float64],
             upper: NDArray[np.float64], linear: bool
             ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """hekf_step over inputs[N, 2]; s and prev are updated in place."""
    n = inputs.shape[0]
    theta = np.empty((n, 3))
    cov = np.empty((n, 3))
    codes = np.zeros(n, dtype=np.int64)
    for k in range(n):
        if has_prev:
            codes[k] = hekf_step(s, prev, inputs[k], dt, q, r_d, substeps, lower, upper, linear)
        prev[:] = inputs[k]
        has_prev = True
        theta[k] = s[2:5]
        for i in range(3):
            cov[k, i] = s[N_AUG + (2 + i) * (N_AUG + 1)]
    return theta, cov, codes


@numba.njit(ESTIMATOR_SIGNATURE, cache=True)
def hekf_form_step(data: NDArray[np.float64], index: NDArray[np.int64], w: NDArray[np.float64]) -> int:
    """`HybridEKF.update` with w = [ũ, ỹ]: `hekf_step` on the EKF form layout (ekf.py), R_d at
    data[AUG_R], the sub-steps in index[I_EXTRA]."""
    code = 0
    if index[I_HAS_PREV] != 0:
        code = hekf_step(data[0:AUG_PREV], data[AUG_PREV:AUG_Q], w[0:2], data[AUG_DT], data[AUG_Q:AUG_LOWER],
                         data[AUG_R], index[I_EXTRA], data[AUG_LOWER:AUG_UPPER], data[AUG_UPPER:AUG_DT],
                         index[I_LINEAR] != 0)
    end_sample(data, AUG_PREV, 2, index, w, code)
    return code


class HybridEKF(AugmentedEstimator):
    """Hybrid EKF (D.3.2) for (5.2): `update(u, y) -> θ`, `batch(u, y) -> EstimateTrace`."""

    def __init__(self, params: HybridEKFParams, sample_rate_hz: float) -> None:
        super().__init__(params, sample_rate_hz)

    def _step(self, prev: NDArray[np.float64], cur: NDArray[np.float64]) -> int:
        p: HybridEKFParams = self._params
        return int(hekf_step(self.state, prev, cur, self.dt, self._q, p.measurement_variance, int(p.substeps),
                             self._lower, self._upper, self._linear))

    def compiled_form(self, samples: int) -> CompiledForm:
        """`update` as a compiled estimator (`hekf_form_step`, w = [ũ, ỹ]); the tuning is read at each
        call, so `set_params` between compiled runs takes effect. `store()` hands χ̂, P, the previous
        inputs and the status counters back."""
        p: HybridEKFParams = self._params
        return estimator_form(self, hekf_form_step, [self._q, self._lower, self._upper,
                                                     [self.dt, p.measurement_variance]], [int(p.substeps)])

    def _run(self, inputs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                          NDArray[np.int64]]:
        p: HybridEKFParams = self._params
        out = hekf_run(self.state, self._prev, self._has_prev, inputs, self.dt, self._q, p.measurement_variance,
                       int(p.substeps), self._lower, self._upper, self._linear)
        if inputs.shape[0]:
            self._has_prev = True
        return out


def hybrid_ekf_batch(u: ArrayLike, y: ArrayLike, params: HybridEKFParams, sample_rate_hz: float) -> EstimateTrace:
    """The hybrid EKF over a whole record from θ₀ (the batch face as a function)."""
    return HybridEKF(params, sample_rate_hz).batch(u, y)
