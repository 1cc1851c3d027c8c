"""PI² control with conditional-integrator anti-windup and linear feed-forward, thesis §3.6.

The linear part is C_pii(s) = (k_p s² + k_i s + k_ii)/s² (3.56) on e = r − y_m, with the
feed-forward u = r/K, K = G_w(0) (3.57). Integral windup is prevented by the conditional
integrator of [203] (3.58)–(3.65): with ε = y_m − r,

    ς   = k_0 σ_1 + k_1 σ_2 + k_ε ε                       (3.58)
    σ̇_1 = σ_2,  σ̇_2 = −k_0 σ_1 − k_1 σ_2 + μ sat(ς/μ)     (3.59)
    u_c = −β_c sat(ς/μ)                                   (3.60)

with k_ε = μ k_p/β_c, k_1 = k_i/k_p, k_0 = k_ii/k_p (after (3.63)). While |ς| ≤ μ this is the
PI² law (3.63) exactly; when |ς| > μ the output is the constant −β_c sgn(ς) (3.65) and the
integrator states converge to (±μ/k_0, 0) instead of winding up (3.64). The plant's DC gain is
assumed positive, as in the thesis.

The σ dynamics are integrated per sample with a fourth-order Runge–Kutta step holding ε over
the sample (exact in the unsaturated mode, where they are a double integrator of ε).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
from numba import njit

from nanopos_plant.compiled import LAW_SIGNATURE, W_R, CompiledForm, w_index
from nanopos_plant.models.samples import ReferenceSample, StageSample


@dataclass(frozen=True)
class PISquaredParams:
    """Gains of (3.56), the conditional-integrator limits of (3.58)–(3.60) and (3.57)'s 1/K."""

    proportional_gain: float  # k_p, V/m (3.56)
    integral_gain: float  # k_i, V/(m s) (3.56)
    double_integral_gain: float  # k_ii, V/(m s²) (3.56)
    feedback_limit_v: float  # β_c: |u_c| ≤ β_c, V (3.60)
    threshold: float = 1.0  # μ: saturation threshold of ς (3.58)–(3.60); scales the states only
    feedforward_gain: float = 0.0  # 1/K = 1/G_w(0), V/m (3.57); 0 disables the feed-forward

    def validated(self) -> PISquaredParams:
        """Return self, or raise ValueError naming the bad field."""
        for name, eq in (("proportional_gain", "(3.63): k_1 = k_i/k_p needs k_p > 0"),
                         ("integral_gain", "(3.64): k_1 > 0 for a Hurwitz λ² + k_1 λ + k_0"),
                         ("double_integral_gain", "(3.64): k_0 > 0 for a Hurwitz λ² + k_1 λ + k_0"),
                         ("feedback_limit_v", "(3.60): β_c > 0"),
                         ("threshold", "(3.60): μ > 0")):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0 {eq}, got {value}")
        if not (math.isfinite(self.feedforward_gain) and self.feedforward_gain >= 0):
            raise ValueError(f"feedforward_gain must be finite and >= 0 V/m (3.57), got {self.feedforward_gain}")
        return self

    @property
    def k_epsilon(self) -> float:
        """k_ε = μ k_p/β_c (after (3.63))."""
        return self.threshold * self.proportional_gain / self.feedback_limit_v

    @property
    def k1(self) -> float:
        """k_1 = k_i/k_p (after (3.63))."""
        return self.integral_gain / self.proportional_gain

    @property
    def k0(self) -> float:
        """k_0 = k_ii/k_p (after (3.63))."""
        return self.double_integral_gain / self.proportional_gain


def _sat(z: float) -> float:
    return z if -1.0 <= z <= 1.0 else math.copysign(1.0, z)


class PISquared:
    """Per-sample PI² law with conditional-integrator anti-windup and feed-forward (3.56)–(3.65).

    Has a compiled form (`compiled_form`, nanopos_plant.compiled) in every state: `pi_squared_step`.
    """

    measurement_channels = ("displacement",)

    def __init__(self, params: PISquaredParams, sample_rate_hz: float) -> None:
        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
        self.sample_rate_hz = float(sample_rate_hz)
        self._dt = 1.0 / self.sample_rate_hz
        self._params = params.validated()
        self._sigma1 = 0.0
        self._sigma2 = 0.0
        self.saturated = False  # mode of the last step: |ς| > μ

    @property
    def params(self) -> PISquaredParams:
        return self._params

    @property
    def sigma(self) -> tuple[float, float]:
        """Integrator states (σ_1, σ_2) of (3.59)."""
        return self._sigma1, self._sigma2

    def set_params(self, new: PISquaredParams) -> None:
        """Swap parameters at a frame boundary; σ is rescaled so the integral terms k_i∫e, k_ii∫∫e
        of (3.63) carry over unchanged."""
        new = new.validated()
        old = self._params
        # unsaturated: u_c = −(β_c/μ)(k_0 σ_1 + k_1 σ_2 + k_ε ε); keep k_ii∫∫e and k_i∫e
        int_e = -self._sigma2 / old.k_epsilon  # ∫e  (σ_2 = k_ε ∫ε, e = −ε)
        int2_e = -self._sigma1 / old.k_epsilon
        int_e *= old.integral_gain / new.integral_gain
        int2_e *= old.double_integral_gain / new.double_integral_gain
        self._sigma2 = -new.k_epsilon * int_e
        self._sigma1 = -new.k_epsilon * int2_e
        self._params = new

    def with_params(self, new: PISquaredParams) -> PISquared:
        """A law with `new` parameters and the integral terms carried over."""
        law = PISquared(self._params, self.sample_rate_hz)
        law._sigma1, law._sigma2 = self._sigma1, self._sigma2
        law.set_params(new)
        return law

    def reset(self) -> None:
        self._sigma1 = 0.0
        self._sigma2 = 0.0
        self.saturated = False

    def _deriv(self, s1: float, s2: float, eps: float) -> tuple[float, float]:
        p = self._params
        mu = p.threshold
        varsigma = p.k0 * s1 + p.k1 * s2 + p.k_epsilon * eps  # (3.58)
        return s2, -p.k0 * s1 - p.k1 * s2 + mu * _sat(varsigma / mu)  # (3.59)

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
        """u_p = u_c + r/K (3.57) for this sample, then advance σ over one sample period."""
        p = self._params
        r = reference.position
        eps = measurement.displacement - r  # ε = y_m − r (3.58)
        varsigma = p.k0 * self._sigma1 + p.k1 * self._sigma2 + p.k_epsilon * eps  # (3.58)
        z = varsigma / p.threshold
        self.saturated = abs(z) > 1.0
        u_c = -p.feedback_limit_v * _sat(z)  # (3.60), (3.65)
        # RK4 over [t_k, t_k+1) with ε held (3.59)
        h = self._dt
        s1, s2 = self._sigma1, self._sigma2
        a1, a2 = self._deriv(s1, s2, eps)
        b1, b2 = self._deriv(s1 + 0.5 * h * a1, s2 + 0.5 * h * a2, eps)
        c1, c2 = self._deriv(s1 + 0.5 * h * b1, s2 + 0.5 * h * b2, eps)
        d1, d2 = self._deriv(s1 + h * c1, s2 + h * c2, eps)
        self._sigma1 = s1 + h / 6.0 * (a1 + 2 * b1 + 2 * c1 + d1)
        self._sigma2 = s2 + h / 6.0 * (a2 + 2 * b2 + 2 * c2 + d2)
        return u_c + p.feedforward_gain * r  # (3.57)

    def compiled_form(self, samples: int) -> CompiledForm:
        """The compiled face of `step` (nanopos_plant.compiled): the same operations in the same
        order on data = [k_0, k_1, k_ε, μ, β_c, 1/K, h, σ_1, σ_2] and index = [saturated, column of
        y_m in w]; `store()` hands σ and the `saturated` flag of the last step back."""
        p = self._params
        data = np.array([p.k0, p.k1, p.k_epsilon, p.threshold, p.feedback_limit_v, p.feedforward_gain,
                         self._dt, self._sigma1, self._sigma2], dtype=np.float64)
        index = np.array([int(self.saturated), w_index("displacement")], dtype=np.int64)

        def store() -> None:
            self._sigma1, self._sigma2 = float(data[_S1]), float(data[_S2])
            self.saturated = bool(index[0])

        return CompiledForm(pi_squared_step, data, index, store)

    def controller_lti(self) -> control.StateSpace:
        """Unsaturated linear part (3.56)+(3.57): u = C_pii(s)(r − y_m) + r/K; inputs [r, displacement].

        States: x_1 = ∫e, x_2 = ∫∫e.
        """
        p = self._params
        a = np.array([[0.0, 0.0], [1.0, 0.0]])
        b = np.array([[1.0, -1.0], [0.0, 0.0]])
        c = np.array([[p.integral_gain, p.double_integral_gain]])
        d = np.array([[p.proportional_gain + p.feedforward_gain, -p.proportional_gain]])
        return control.ss(a, b, c, d)

    def feedback_lti(self) -> control.TransferFunction:
        """C_pii(s) = (k_p s² + k_i s + k_ii)/s² (3.56), from e to u_c, for loop analysis."""
        p = self._params
        return control.tf([p.proportional_gain, p.integral_gain, p.double_integral_gain], [1.0, 0.0, 0.0])

    def stage_requirements(self) -> dict[str, float]:
        """None: the law runs with whatever signal chain the stage has."""
        return {}


# -- compiled form (nanopos_plant.compiled): data layout of PISquared.compiled_form -----------------
_K0, _K1, _KE, _MU, _BETA, _FF, _H, _S1, _S2 = range(9)


@njit(cache=True, inline="always")
def _sat_nb(z: float) -> float:
    return z if -1.0 <= z <= 1.0 else math.copysign(1.0, z)


@njit(cache=True, inline="always")
def _deriv_nb(data: Any, s1: float, s2: float, eps: float) -> tuple[float, float]:
    mu = data[_MU]
    varsigma = data[_K0] * s1 + data[_K1] * s2 + data[_KE] * eps  # (3.58)
    return s2, -data[_K0] * s1 - data[_K1] * s2 + mu * _sat_nb(varsigma / mu)  # (3.59)


@njit(LAW_SIGNATURE, cache=True)
def pi_squared_step(data: Any, index: Any, w: Any) -> float:
    """PISquared.step on the `compiled_form` layout: u_p = u_c + r/K (3.57), σ advanced by RK4 (3.59)."""
    r = w[W_R]
    eps = w[index[1]] - r  # ε = y_m − r (3.58)
    varsigma = data[_K0] * data[_S1] + data[_K1] * data[_S2] + data[_KE] * eps  # (3.58)
    z = varsigma / data[_MU]
    index[0] = 1 if abs(z) > 1.0 else 0
    u_c = -data[_BETA] * _sat_nb(z)  # (3.60), (3.65)
    h = data[_H]
    s1, s2 = data[_S1], data[_S2]
    a1, a2 = _deriv_nb(data, s1, s2, eps)
    b1, b2 = _deriv_nb(data, s1 + 0.5 * h * a1, s2 + 0.5 * h * a2, eps)
    c1, c2 = _deriv_nb(data, s1 + 0.5 * h * b1, s2 + 0.5 * h * b2, eps)
    d1, d2 = _deriv_nb(data, s1 + h * c1, s2 + h * c2, eps)
    data[_S1] = s1 + h / 6.0 * (a1 + 2 * b1 + 2 * c1 + d1)
    data[_S2] = s2 + h / 6.0 * (a2 + 2 * b2 + 2 * c2 + d2)
    return u_c + data[_FF] * r  # (3.57)
