"""Adaptive feed-forward hysteresis compensation, thesis §2.3, §2.5, §2.7 and §2.10.

The reference r is turned into a voltage by the linear feed-forward u = r/K̂ (2.9), optionally
augmented by integral action u' = u + u_c, u_c = k_i ∫(r − w) (2.37)–(2.41). With
compensation on, the applied voltage is (2.11)

    u_h = (K̂/c) u' − η̂_h/c = (v − η̂_h)/c,    v = K̂ u',

where the open-loop observer η̂_h follows (2.13). (2.13) is rate-independent, so it is advanced
over each sample by the increment Δv with its exact solution (2.29)–(2.30) (Lambert W, principal
branch: the condition γ/α ≤ 2β of §2.2.1 keeps the argument in [−1/e, 0)). W is `lambert_w0` of
this module (Halley's iteration, as scipy's `lambertw`; within a few ulps of it, tested), not scipy's:
scipy's gives NaN at z = −1/e, where the clamp of the argument lands, and the compiled form
(`compiled_form`) must compute the same W as `step` to stay equal to it.

Online identification (§2.5, appendix D.1): θ = [α, β, γ] of (2.1) by recursive least squares
from z = η̇ = ẇ and φ = [−η|u̇|, u̇, |u̇|u] (2.14)–(2.17), with z̄ = s W_p w and φ̄ = W_p φ, W_p a
first-order low-pass (2.5 kHz), and identical optional high-pass filters against a bias; K̂ of
(2.9) by recursive least squares on w = K u (2.7), u the applied voltage, through the same W_p
(with compensation on, K̂ cancels in (2.11) unless integral action is used). The estimates map to the
compensator through (2.4) whenever they satisfy §2.2.1; otherwise the last valid set is kept.

The RLS is the sample-by-sample form of the modified least squares with forgetting (D.3): cost
Σ λ^{k−j} (z_j − θᵀφ_j)² / m_j² with λ = exp(−κ_f/fs) and m² = 1 + φᵀPφ (D.4); P stops
discounting (λ = 1) while trace P > R_0, the covariance bound of D.1. Internally displacement is
in µm and each parameter is scaled by its initial estimate, so `initial_covariance` is the
prior relative variance of each parameter per (µm/s)² of regressor.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, fields

import control
import numpy as np
from numba import njit
from scipy.signal import bilinear

from nanopos_plant.compiled import LAW_SIGNATURE, W_R, W_RDOT, CompiledForm, FloatArray, IntArray, w_index
from nanopos_plant.models.hysteresis import ColemanHodgdonParams
from nanopos_plant.models.samples import MEASUREMENT_CHANNELS, ReferenceSample, StageSample

_UM = 1e6  # µm per m, internal displacement unit of the estimators


@dataclass(frozen=True)
class HysteresisCompensationParams:
    """Settings of the adaptive linear feed-forward and hysteresis compensation (SI units)."""

    initial_alpha: float  # α̂(0), 1/V (2.15)
    initial_beta: float  # β̂(0), m/V (2.15)
    initial_gamma: float  # γ̂(0), m/V² (2.15)
    initial_gain: float  # K̂(0), m/V (2.9)
    compensate: bool = True  # apply (2.11); False: linear feed-forward (2.9) only
    adapt_hysteresis: bool = True  # RLS of θ (2.14)–(2.17)
    adapt_gain: bool = True  # RLS of K (2.9)
    filter_cutoff_hz: float = 2500.0  # W_p first-order low-pass (§2.5)
    highpass_cutoff_hz: float = 0.0  # identical high-pass on z̄ and φ̄ against a bias (§2.5); 0 = off
    forgetting_rate: float = 2.0  # κ_f, 1/s (D.3)
    initial_covariance: float = 1e-4  # P(0) = p_0 I for the scaled θ (D.3)
    covariance_limit: float = 3e-4  # R_0 on trace P (D.1)
    gain_forgetting_rate: float = 1.0  # κ_f of the K̂ estimator, 1/s
    gain_initial_covariance: float = 1e-5  # P_K(0), relative (µm-based units); small: start-up transients
    integral_gain: float = 0.0  # k_i, V m⁻¹ s⁻¹ (2.37); 0 = pure feed-forward
    measurement_channel: str = "displacement"  # w as measured (StageSample field)
    voltage_derivative: str = "difference"  # u̇ in φ: "analytic" from ṙ (§2.5) or "difference" of u_a
    parameter_smoothing_s: float = 0.1  # τ of the first-order lag from θ̂ to the compensator, s
    error_dead_zone: float = 0.0  # g_0, m/s: no θ̂, P update while |z̄ − θ̂ᵀφ̄|/m ≤ g_0 (§6.6.2); 0 = off
    # projection of θ̂ in the P metric (§6.6.2) onto ratio_min ≤ γ/(αβ) ≤ ratio_max (inside §2.2.1's (1, 2]);
    # ratio_max 0 = off, ratio_min 0 = 1
    ratio_min: float = 0.0
    ratio_max: float = 0.0

    def validated(self) -> HysteresisCompensationParams:
        """Check every field; raise ValueError naming the field, its value and the equation."""
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"{f.name} must be finite, got {value}")
        ColemanHodgdonParams(self.initial_alpha, self.initial_beta, self.initial_gamma).validated()
        if not self.initial_gain > 0:
            raise ValueError(f"initial_gain must be > 0 m/V (2.9), got {self.initial_gain}")
        if not self.filter_cutoff_hz > 0:
            raise ValueError(f"filter_cutoff_hz must be > 0 (W_p, §2.5), got {self.filter_cutoff_hz}")
        if self.highpass_cutoff_hz < 0:
            raise ValueError(f"highpass_cutoff_hz must be >= 0 (§2.5), got {self.highpass_cutoff_hz}")
        for name in ("forgetting_rate", "gain_forgetting_rate"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0 1/s (kappa_f, D.3), got {getattr(self, name)}")
        for name in ("initial_covariance", "gain_initial_covariance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0 (P(0) > 0, D.1), got {getattr(self, name)}")
        if not self.covariance_limit >= 3 * self.initial_covariance * (1 - 1e-12):
            raise ValueError(
                f"covariance_limit {self.covariance_limit} must be >= trace P(0) = "
                f"{3 * self.initial_covariance} (||P(0)|| <= R_0, D.1)"
            )
        if self.parameter_smoothing_s < 0:
            raise ValueError(f"parameter_smoothing_s must be >= 0 s, got {self.parameter_smoothing_s}")
        if self.error_dead_zone < 0:
            raise ValueError(f"error_dead_zone must be >= 0 m/s (g_0, §6.6.2), got {self.error_dead_zone}")
        if self.ratio_max == 0.0 and self.ratio_min != 0.0:
            raise ValueError(f"ratio_min {self.ratio_min} would not be used: ratio_max = 0 turns the projection off "
                             "(set ratio_max first)")
        if self.ratio_max != 0.0 and not (1.0 < self.ratio_max <= 2.0 and (
                self.ratio_min == 0.0 or 1.0 <= self.ratio_min < self.ratio_max)):
            raise ValueError(
                f"ratio_min, ratio_max must satisfy 1 <= ratio_min < ratio_max <= 2 (gamma/(alpha beta), §2.2.1; "
                f"ratio_min 0 = 1), got {self.ratio_min}, {self.ratio_max}"
            )
        if self.integral_gain < 0:
            raise ValueError(f"integral_gain must be >= 0 (2.37), got {self.integral_gain}")
        if self.voltage_derivative not in ("analytic", "difference"):
            raise ValueError(
                f"voltage_derivative must be 'analytic' or 'difference' (§2.5), got {self.voltage_derivative!r}"
            )
        if self.measurement_channel not in MEASUREMENT_CHANNELS:
            raise ValueError(
                f"measurement_channel {self.measurement_channel!r} is not one of {MEASUREMENT_CHANNELS}"
            )
        return self

    @classmethod
    def from_hysteresis(cls, params: ColemanHodgdonParams, **settings: object) -> HysteresisCompensationParams:
        """Start the estimators at a known Coleman–Hodgdon set (e.g. a Table 2.1 row)."""
        return cls(
            initial_alpha=params.alpha, initial_beta=params.beta, initial_gamma=params.gamma,
            initial_gain=params.gain, **settings,  # type: ignore[arg-type]
        ).validated()


class _FirstOrder:
    """Scalar first-order discrete filter y_k = b0 x_k + b1 x_{k−1} − a1 y_{k−1}."""

    def __init__(self, num: list[float], den: list[float], fs: float) -> None:
        b, a = bilinear(num, den, fs)  # Tustin map keeps the filter's shape below fs/2
        self.b0, self.b1, self.a1 = float(b[0] / a[0]), float(b[1] / a[0]), float(a[1] / a[0])
        self.x = 0.0
        self.y = 0.0

    def __call__(self, x: float) -> float:
        y = self.b0 * x + self.b1 * self.x - self.a1 * self.y
        self.x, self.y = x, y
        return y


class _FilterBank:
    """W_p (and optionally the high-pass H) applied to one signal."""

    def __init__(self, params: HysteresisCompensationParams, fs: float, derivative: bool) -> None:
        wp = 2.0 * math.pi * params.filter_cutoff_hz
        num = [wp, 0.0] if derivative else [wp]  # s W_p(s) or W_p(s)
        self.lowpass = _FirstOrder(num, [1.0, wp], fs)
        self.highpass: _FirstOrder | None = None
        if params.highpass_cutoff_hz > 0:
            wh = 2.0 * math.pi * params.highpass_cutoff_hz
            self.highpass = _FirstOrder([1.0, 0.0], [1.0, wh], fs)

    def __call__(self, x: float) -> float:
        y = self.lowpass(x)
        return self.highpass(y) if self.highpass is not None else y


class HysteresisCompensation:
    """Feed-forward law r → u_a with online estimates of K and of θ = [α, β, γ].

    `step` needs ṙ from `ReferenceSample.velocity` for the regressor u̇ (§2.5); the observer
    (2.13) uses the position increments. The measured displacement is used only by the
    estimators and by the optional integral action (2.37).
    """

    measurement_channels: tuple[str, ...] = ("displacement",)

    def __init__(self, params: HysteresisCompensationParams, sample_rate_hz: float) -> None:
        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
        self.sample_rate_hz = float(sample_rate_hz)
        self._params = params.validated()
        self.measurement_channels = (params.measurement_channel,)
        self.reset()

    # -- configuration ------------------------------------------------------------------
    @property
    def params(self) -> HysteresisCompensationParams:
        return self._params

    def set_params(self, params: HysteresisCompensationParams) -> None:
        """Apply new settings (at a frame boundary), keeping the estimates and observer state.

        Changing the initial estimates alone does not reset the estimators; call `reset()`.
        """
        params = params.validated()
        old = self._params
        self._params = params
        self.measurement_channels = (params.measurement_channel,)
        self._dt = 1.0 / self.sample_rate_hz
        self._lam = math.exp(-params.forgetting_rate * self._dt)
        self._lam_k = math.exp(-params.gain_forgetting_rate * self._dt)
        tau = params.parameter_smoothing_s
        self._smooth = 1.0 - math.exp(-self._dt / tau) if tau > 0 else 1.0
        if (old.filter_cutoff_hz, old.highpass_cutoff_hz) != (params.filter_cutoff_hz, params.highpass_cutoff_hz):
            self._make_filters()

    def with_params(self, params: HysteresisCompensationParams) -> HysteresisCompensation:
        """A copy of this law, with its current state, running `params`."""
        law = copy.deepcopy(self)
        law.set_params(params)
        return law

    def _make_filters(self) -> None:
        fs, p = self.sample_rate_hz, self._params
        self._z_filter = _FilterBank(p, fs, derivative=True)  # z̄ = s W_p w
        self._phi_filters = [_FilterBank(p, fs, derivative=False) for _ in range(3)]  # φ̄ = W_p φ
        self._kz_filter = _FilterBank(p, fs, derivative=False)  # W_p w for K̂
        self._kphi_filter = _FilterBank(p, fs, derivative=False)  # W_p u' for K̂

    def reset(self) -> None:
        """Estimates back to the initial values, observer at η̂_h = 0, filters at rest (§2.3.2)."""
        p = self._params
        self._dt = 1.0 / self.sample_rate_hz
        self._lam = math.exp(-p.forgetting_rate * self._dt)
        self._lam_k = math.exp(-p.gain_forgetting_rate * self._dt)
        self._smooth = 1.0 - math.exp(-self._dt / p.parameter_smoothing_s) if p.parameter_smoothing_s > 0 else 1.0
        self._theta_scale = np.array([p.initial_alpha, p.initial_beta * _UM, p.initial_gamma * _UM])
        self._theta_s = np.ones(3)  # θ̂ / θ̂(0)
        self._theta_c = np.ones(3)  # θ used by the compensator, scaled like θ̂
        self._cov = p.initial_covariance * np.eye(3)
        self._gain_scale = p.initial_gain * _UM
        self._gain_s = 1.0
        self._gain_cov = p.gain_initial_covariance
        self._a, self._b, self._c = p.initial_alpha, 0.0, 0.0
        self._apply_theta(np.array([p.initial_alpha, p.initial_beta, p.initial_gamma]))
        self._eta_h = 0.0  # η̂_h(0) = 0: at rest, u(0) = 0, η(0) = 0 (§2.3.2)
        self._v_prev = 0.0
        self._u_c = 0.0
        self._u_prev = 0.0  # applied voltage of the previous sample, V
        self._udot_prev = 0.0
        self._rejected = 0
        self._make_filters()

    # -- helpers --------------------------------------------------------------------------
    def _apply_theta(self, theta_si: np.ndarray) -> bool:
        alpha, beta, gamma = (float(x) for x in theta_si)
        if not (alpha > 0 and beta > 0 and beta < gamma / alpha <= 2 * beta):  # §2.2.1
            return False
        a, b, c = alpha, (gamma - alpha * beta) / alpha, gamma / alpha  # (2.4)
        bound = b / a
        self._a, self._b, self._c = a, b, c
        if hasattr(self, "_eta_h"):
            self._eta_h = max(-bound, min(bound, self._eta_h))  # stay in |η̂_h| ≤ b/a (§2.7)
        return True

    def _observer(self, delta_v: float) -> None:
        """Exact step of (2.13) over an increment Δv = K Δu, from (2.29)–(2.30)."""
        a, b, c = self._a, self._b, self._c
        if delta_v == 0.0:
            return
        if delta_v > 0.0:
            x0 = max(a * self._eta_h + b, 1e-300)  # x = a η̂_h + b > 0
            arg = -(x0 / c) * math.exp(-(x0 + a * delta_v) / c)
            x = -c * _lambert_w0_python(max(arg, _NEG_INV_E))  # (2.29)
            self._eta_h = (x - b) / a
        else:
            y0 = max(b - a * self._eta_h, 1e-300)  # y = b − a η̂_h > 0
            arg = -(y0 / c) * math.exp(-(y0 - a * delta_v) / c)
            y = -c * _lambert_w0_python(max(arg, _NEG_INV_E))  # (2.30)
            self._eta_h = (b - y) / a

    def _identify(self, w: float) -> None:
        p = self._params
        w_um = w * _UM
        u, udot = self._u_prev, self._udot_prev
        abs_udot = abs(udot)
        if p.adapt_hysteresis:
            z = self._z_filter(w_um)  # z̄ = s W_p w (2.17)
            raw = (-w_um * abs_udot, udot, abs_udot * u)  # φ (2.16)
            phi = np.array([f(x) for f, x in zip(self._phi_filters, raw, strict=True)]) * self._theta_scale
            self._theta_s, self._cov = self._rls(self._theta_s, self._cov, phi, z, self._lam)
            # the compensator follows θ̂ through a first-order lag, so that estimate noise does not
            # make u_h jump and ring the stage's resonance (which would feed back into z̄)
            self._theta_c += (self._theta_s - self._theta_c) * self._smooth
            theta = self._theta_c * self._theta_scale
            accepted = self._apply_theta(np.array([theta[0], theta[1] / _UM, theta[2] / _UM]))
            if not accepted:
                self._rejected += 1
        if p.adapt_gain:
            zk = self._kz_filter(w_um)
            phik = self._kphi_filter(self._u_prev) * self._gain_scale  # φ = applied u (2.7)
            pk = self._gain_cov
            m2 = 1.0 + phik * pk * phik  # (D.4)
            denom = self._lam_k * m2 + phik * pk * phik
            gain = pk * phik / denom
            self._gain_s += gain * (zk - self._gain_s * phik)
            lam = self._lam_k if pk <= p.gain_initial_covariance else 1.0  # bound on P_K (D.1)
            self._gain_cov = (pk - gain * phik * pk) / lam
            if self._gain_s <= 1e-3:
                self._gain_s = 1e-3  # keep K̂ > 0 so that (2.9) stays defined

    def _rls(
        self, theta: np.ndarray, cov: np.ndarray, phi: np.ndarray, z: float, lam: float
    ) -> tuple[np.ndarray, np.ndarray]:
        # written out on scalars in a fixed order (not numpy's BLAS products): the result does not
        # depend on the BLAS build, and the compiled `_identify` does the same operations
        c = cov.reshape(9).tolist()
        f0, f1, f2 = (float(x) for x in phi)
        t0, t1, t2 = (float(x) for x in theta)
        q = (c[0] * f0 + c[1] * f1 + c[2] * f2,  # P φ
             c[3] * f0 + c[4] * f1 + c[5] * f2,
             c[6] * f0 + c[7] * f1 + c[8] * f2)
        n2 = f0 * q[0] + f1 * q[1] + f2 * q[2]  # n_s² = φᵀPφ (D.4)
        m2 = 1.0 + n2
        err = z - (t0 * f0 + t1 * f1 + t2 * f2)
        g0 = self._params.error_dead_zone
        if g0 > 0.0 and abs(err) <= g0 * _UM * math.sqrt(m2):
            # dead zone (§6.6.2): an error the model mismatch can explain carries no information on θ
            return theta, cov
        den = lam * m2 + n2  # weighted RLS, weight 1/m²
        g = (q[0] / den, q[1] / den, q[2] / den)
        theta = np.array([t0 + g[0] * err, t1 + g[1] * err, t2 + g[2] * err])
        if c[0] + c[4] + c[8] > self._params.covariance_limit:
            lam = 1.0  # ||P|| > R_0: stop discounting (D.1)
        new = [(c[3 * i + j] - g[i] * q[j]) / lam for i in range(3) for j in range(3)]
        for i in range(3):  # 0.5 (P + Pᵀ): the diagonal stays as it is
            for j in range(i + 1, 3):
                new[3 * i + j] = new[3 * j + i] = 0.5 * (new[3 * i + j] + new[3 * j + i])
        cov_new = np.array(new).reshape(3, 3)
        if self._params.ratio_max > 0.0:
            theta = self._project_ratio(theta, cov_new)
        return theta, cov_new

    def _project_ratio(self, theta: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """θ̂ onto ratio_min ≤ γ/(αβ) ≤ ratio_max along P (projection in the P metric, §6.6.2): the weak α–γ
        direction of φ (−w|u̇| and |u̇|u collinear once w ≈ K u) cannot drift out of the band. Newton steps on the
        bilinear constraint h = ρ₀ θ_γ − ρ_b θ_α θ_β = 0 (θ scaled by θ̂(0), ρ₀ = γ₀/(α₀β₀))."""
        p = self._params
        scale = self._theta_scale
        rho0 = scale[2] / (scale[0] * scale[1])
        lower = p.ratio_min if p.ratio_min > 0.0 else 1.0
        for _ in range(3):
            if theta[0] <= 0.0 or theta[1] <= 0.0:
                break  # outside §2.2.1 altogether: left to the acceptance check of _apply_theta
            rho = rho0 * theta[2] / (theta[0] * theta[1])
            if lower <= rho <= p.ratio_max:
                break
            bound = lower if rho < lower else p.ratio_max
            h = rho0 * theta[2] - bound * theta[0] * theta[1]
            grad = np.array([-bound * theta[1], -bound * theta[0], rho0])
            p_grad = cov @ grad
            theta = theta - p_grad * (h / float(grad @ p_grad))
        return theta

    # -- the law ---------------------------------------------------------------------------
    def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
        """u_a (V) for reference r_k (with ṙ_k) and the measurement at t_k."""
        p = self._params
        w = measurement.channel(p.measurement_channel)
        self._identify(w)
        gain = self._gain_s * self._gain_scale / _UM  # K̂, m/V
        r, rdot = reference.position, reference.velocity
        e = r - w  # (2.38)
        udot_c = p.integral_gain * e  # (2.41)
        self._u_c += udot_c * self._dt  # (2.37)
        u_lin = r / gain + self._u_c  # (2.9), (2.39)
        udot_lin = rdot / gain + udot_c  # (2.40)
        if p.compensate:
            v = gain * u_lin  # K u' in (2.11)
            self._observer(v - self._v_prev)
            self._v_prev = v
            u_a = (v - self._eta_h) / self._c  # (2.11)
            vdot = gain * udot_lin
            x = self._a * self._eta_h + self._b
            y = self._b - self._a * self._eta_h
            udot_a = vdot / (self._c - x) if vdot >= 0 else vdot / (self._c - y)  # u̇_h from (2.11), (2.13)
        else:
            self._v_prev = gain * u_lin
            u_a, udot_a = u_lin, udot_lin
        if p.voltage_derivative == "difference":
            udot_a = (u_a - self._u_prev) * self.sample_rate_hz  # includes jumps from parameter updates
        self._u_prev, self._udot_prev = u_a, udot_a
        return u_a

    # -- what a node publishes ---------------------------------------------------------------
    def estimates(self) -> dict[str, float]:
        """Current estimates in SI: α, β, γ (2.15), K (2.9), a, b, c (2.4), η̂_h, u_c, rejections."""
        theta = self._theta_s * self._theta_scale
        return {
            "alpha": float(theta[0]),
            "beta": float(theta[1] / _UM),
            "gamma": float(theta[2] / _UM),
            "gain": float(self._gain_s * self._gain_scale / _UM),
            "a": self._a,
            "b": self._b,
            "c": self._c,
            "eta_h": self._eta_h,
            "integral_output": self._u_c,
            "rejected_updates": float(self._rejected),
        }

    def estimate_variances(self) -> dict[str, float]:
        """Variances of α̂ (1/V²), β̂ (m²/V²), γ̂ (m²/V⁴) and K̂ (m²/V²): the diagonals of the RLS
        covariances P and P_K, which live in the scaled µm-based units, scaled back to SI."""
        var = self._cov.diagonal() * self._theta_scale**2  # var of θ̂ in µm-based units
        per_um2 = 1.0 / _UM**2  # (m/µm)²
        return {
            "alpha": float(var[0]),
            "beta": float(var[1]) * per_um2,
            "gamma": float(var[2]) * per_um2,
            "gain": float(self._gain_cov * (self._gain_scale / _UM) ** 2),  # K̂ = K_s·scale/1e6 (m/V)
        }

    def estimated_hysteresis(self) -> ColemanHodgdonParams:
        """The current θ̂ as Coleman–Hodgdon parameters (validated), K̂ as linear gain."""
        est = self.estimates()
        return ColemanHodgdonParams(est["alpha"], est["beta"], est["gamma"], linear_gain=est["gain"]).validated()

    def controller_lti(self) -> control.StateSpace:
        """The linear part about the current K̂: u' = r/K̂ + (k_i/s)(r − w), inputs [r, w]."""
        gain = self._gain_s * self._gain_scale / _UM
        ki = self._params.integral_gain
        if ki == 0.0:
            return control.ss([], [], [], [[1.0 / gain, 0.0]])
        return control.ss([[0.0]], [[ki, -ki]], [[1.0]], [[1.0 / gain, 0.0]])

    # -- the compiled face (nanopos_plant.compiled, issue 21 item 1) -------------------------
    def compiled_form(self, samples: int, record_disturbance: bool = False) -> CompiledForm | None:
        """The compiled face of `step`: `hysteresis_step` on this law's parameters and whole state
        (estimates, covariances, observer, integral, filters, rejection count), all of it handed
        back by `store()`. Every setting has its compiled branch (compensate, adapt_hysteresis,
        adapt_gain, high-pass, voltage_derivative, integral action, smoothing), so a form exists
        in every state.

        With `record_disturbance`, the step is `hysteresis_recording_step` and `data` ends in a
        trace of `samples` slots receiving d̂_u = η̂/K̂ − u_h of each sample (2.34) (NaN while
        `compensate` is off), as `DisturbanceRecordingPort` records it; read with
        `recorded_disturbance(form)`.

        The step does the Python step's floating-point operations in the same order (W by
        `lambert_w0`, the RLS on scalars), so it gives the same numbers (bit for bit with numba's
        default, non-contracting float semantics and the same libm `exp`).

        None while the estimator's dead zone (`error_dead_zone`) or its γ/(αβ) projection
        (`ratio_min`/`ratio_max`, §6.6.2, used by the Preisach reproductions) is on: the compiled step
        does not have those branches yet, so such a law runs the Python path (the loop says why)."""
        p = self._params
        if p.error_dead_zone > 0.0 or p.ratio_max > 0.0:
            return None
        trace = max(int(samples), 0) if record_disturbance else 0
        data = np.zeros(_D_TRACE + trace)
        data[_D_FS], data[_D_DT] = self.sample_rate_hz, self._dt
        data[_D_LAM], data[_D_LAMK], data[_D_SMOOTH] = self._lam, self._lam_k, self._smooth
        data[_D_KI], data[_D_COVLIM], data[_D_GAINCOV0] = p.integral_gain, p.covariance_limit, p.gain_initial_covariance
        data[_D_THSCALE:_D_THSCALE + 3] = self._theta_scale
        data[_D_GAINSCALE] = self._gain_scale
        data[_D_THETA_S:_D_THETA_S + 3] = self._theta_s
        data[_D_THETA_C:_D_THETA_C + 3] = self._theta_c
        data[_D_COV:_D_COV + 9] = self._cov.reshape(9)
        data[_D_GAIN_S], data[_D_GAIN_COV] = self._gain_s, self._gain_cov
        data[_D_A], data[_D_B], data[_D_C], data[_D_ETA] = self._a, self._b, self._c, self._eta_h
        data[_D_VPREV], data[_D_UC], data[_D_UPREV], data[_D_UDOTPREV] = (
            self._v_prev, self._u_c, self._u_prev, self._udot_prev)
        for i, bank in enumerate(self._banks()):
            base = _D_FILTERS + i * _BANK
            for j, filt in enumerate((bank.lowpass, bank.highpass)):
                if filt is not None:
                    data[base + 5 * j:base + 5 * j + 5] = (filt.b0, filt.b1, filt.a1, filt.x, filt.y)
        index = np.zeros(_I_SIZE, dtype=np.int64)
        index[_I_COMPENSATE] = int(p.compensate)
        index[_I_ADAPT_H], index[_I_ADAPT_K] = int(p.adapt_hysteresis), int(p.adapt_gain)
        index[_I_DIFFERENCE] = int(p.voltage_derivative == "difference")
        index[_I_HIGHPASS] = int(p.highpass_cutoff_hz > 0)
        index[_I_CHANNEL] = w_index(p.measurement_channel)
        index[_I_REJECTED] = self._rejected
        index[_I_TRACE_BASE], index[_I_TRACE_LEN], index[_I_TRACE_COUNT] = _D_TRACE, trace, 0

        def store() -> None:
            self._theta_s = data[_D_THETA_S:_D_THETA_S + 3].copy()
            self._theta_c = data[_D_THETA_C:_D_THETA_C + 3].copy()
            self._cov = data[_D_COV:_D_COV + 9].reshape(3, 3).copy()
            self._gain_s, self._gain_cov = float(data[_D_GAIN_S]), float(data[_D_GAIN_COV])
            self._a, self._b, self._c = float(data[_D_A]), float(data[_D_B]), float(data[_D_C])
            self._eta_h = float(data[_D_ETA])
            self._v_prev, self._u_c = float(data[_D_VPREV]), float(data[_D_UC])
            self._u_prev, self._udot_prev = float(data[_D_UPREV]), float(data[_D_UDOTPREV])
            self._rejected = int(index[_I_REJECTED])
            for i, bank in enumerate(self._banks()):
                base = _D_FILTERS + i * _BANK
                for j, filt in enumerate((bank.lowpass, bank.highpass)):
                    if filt is not None:
                        filt.x, filt.y = float(data[base + 5 * j + 3]), float(data[base + 5 * j + 4])

        step = hysteresis_recording_step if record_disturbance else hysteresis_step
        return CompiledForm(step, data, index, store)

    def _banks(self) -> list[_FilterBank]:
        """The filter banks in the compiled layout's order: z̄, φ̄ (3), W_p w and W_p u of K̂."""
        return [self._z_filter, *self._phi_filters, self._kz_filter, self._kphi_filter]


def recorded_disturbance(form: CompiledForm) -> FloatArray:
    """The d̂_u trace of a `compiled_form(..., record_disturbance=True)` after its samples ran
    (RuntimeError when more samples ran than the trace was sized for: values were lost)."""
    base, size, count = (int(form.index[i]) for i in (_I_TRACE_BASE, _I_TRACE_LEN, _I_TRACE_COUNT))
    if count > size:
        raise RuntimeError(f"the compiled hysteresis form ran {count} samples with a d_u trace of {size}: "
                           f"{count - size} disturbance values were not recorded")
    return form.data[base:base + count].copy()


# -- compiled layout: data (float64) ---------------------------------------------------------------
_D_FS, _D_DT, _D_LAM, _D_LAMK, _D_SMOOTH, _D_KI, _D_COVLIM, _D_GAINCOV0 = range(8)
_D_THSCALE = 8  # θ̂(0) scale, 3
_D_GAINSCALE = 11
_D_THETA_S = 12  # θ̂ / θ̂(0), 3
_D_THETA_C = 15  # θ of the compensator, 3
_D_COV = 18  # P, 3×3 row-major
_D_GAIN_S, _D_GAIN_COV = 27, 28
_D_A, _D_B, _D_C, _D_ETA = 29, 30, 31, 32
_D_VPREV, _D_UC, _D_UPREV, _D_UDOTPREV = 33, 34, 35, 36
_D_FILTERS = 37  # 6 banks × [low-pass b0 b1 a1 x y, high-pass b0 b1 a1 x y]
_BANK = 10
_BANK_Z, _BANK_PHI, _BANK_KZ, _BANK_KPHI = 0, 1, 4, 5
_D_TRACE = _D_FILTERS + 6 * _BANK  # d̂_u trace of the recording form
# index (int64)
(_I_COMPENSATE, _I_ADAPT_H, _I_ADAPT_K, _I_DIFFERENCE, _I_HIGHPASS, _I_CHANNEL, _I_REJECTED,
 _I_TRACE_BASE, _I_TRACE_LEN, _I_TRACE_COUNT, _I_SIZE) = range(11)
_NEG_INV_E = -1.0 / math.e


@njit(cache=True)
def lambert_w0(z: float) -> float:
    """W_0(z) for z in [−1/e, 0] (the principal branch of (2.29)–(2.30)): the branch-point series
    near −1/e or z − z² elsewhere, then Halley's iteration (as scipy's lambertw) until the step is
    below a few ulps (as the C export's `lambert_w0_`). The compiled step calls it; the Python
    step its `py_func`, the same code run by CPython."""
    if z <= _NEG_INV_E:
        return -1.0
    if z == 0.0:
        return 0.0
    if z < -0.25:
        p = math.sqrt(2.0 * (math.e * z + 1.0))
        w = -1.0 + p * (1.0 + p * (-1.0 / 3.0 + p * (11.0 / 72.0)))
    else:
        w = z * (1.0 - z)
    for _ in range(64):
        if w + 1.0 == 0.0:
            break  # at the branch point: W = −1
        ew = math.exp(w)
        f = w * ew - z
        wn = w - f / (ew * (w + 1.0) - (w + 2.0) * f / (2.0 * w + 2.0))
        if abs(wn - w) <= 4.0 * 2.220446049250313e-16 * abs(wn):
            return wn
        w = wn
    return w


_lambert_w0_python = lambert_w0.py_func  # the same iteration in CPython, for `_observer`


@njit(cache=True, inline="always")
def _filter(data: FloatArray, base: int, x: float) -> float:
    """`_FirstOrder.__call__` on [b0, b1, a1, x, y] at data[base:]."""
    y = data[base] * x + data[base + 1] * data[base + 3] - data[base + 2] * data[base + 4]
    data[base + 3] = x
    data[base + 4] = y
    return y


@njit(cache=True, inline="always")
def _bank(data: FloatArray, index: IntArray, bank: int, x: float) -> float:
    """`_FilterBank.__call__`: W_p, then the high-pass when on."""
    base = _D_FILTERS + bank * _BANK
    y = _filter(data, base, x)
    if index[_I_HIGHPASS] != 0:
        y = _filter(data, base + 5, y)
    return y


@njit(cache=True, inline="always")
def _apply_theta(data: FloatArray, alpha: float, beta: float, gamma: float) -> bool:
    """`HysteresisCompensation._apply_theta`: (2.4) when §2.2.1 holds, η̂_h kept in |η̂_h| ≤ b/a."""
    if not (alpha > 0 and beta > 0 and beta < gamma / alpha <= 2 * beta):
        return False
    a, b, c = alpha, (gamma - alpha * beta) / alpha, gamma / alpha
    bound = b / a
    data[_D_A], data[_D_B], data[_D_C] = a, b, c
    data[_D_ETA] = max(-bound, min(bound, data[_D_ETA]))
    return True


@njit(cache=True, inline="always")
def _observer(data: FloatArray, delta_v: float) -> None:
    """`HysteresisCompensation._observer`: the exact step (2.29)–(2.30) of (2.13) over Δv."""
    a, b, c = data[_D_A], data[_D_B], data[_D_C]
    if delta_v == 0.0:
        return
    eta = data[_D_ETA]
    if delta_v > 0.0:
        x0 = max(a * eta + b, 1e-300)
        arg = -(x0 / c) * math.exp(-(x0 + a * delta_v) / c)
        x = -c * lambert_w0(max(arg, _NEG_INV_E))  # (2.29)
        data[_D_ETA] = (x - b) / a
    else:
        y0 = max(b - a * eta, 1e-300)
        arg = -(y0 / c) * math.exp(-(y0 - a * delta_v) / c)
        y = -c * lambert_w0(max(arg, _NEG_INV_E))  # (2.30)
        data[_D_ETA] = (b - y) / a


@njit(cache=True, inline="always")
def _identify(data: FloatArray, index: IntArray, w: float) -> None:
    """`HysteresisCompensation._identify`: RLS of θ (2.14)–(2.17), (D.3)–(D.4), (D.1) and of K (2.7)."""
    w_um = w * _UM
    u, udot = data[_D_UPREV], data[_D_UDOTPREV]
    abs_udot = abs(udot)
    if index[_I_ADAPT_H] != 0:
        z = _bank(data, index, _BANK_Z, w_um)  # z̄ = s W_p w (2.17)
        f0 = _bank(data, index, _BANK_PHI, -w_um * abs_udot) * data[_D_THSCALE]  # φ̄ (2.16)
        f1 = _bank(data, index, _BANK_PHI + 1, udot) * data[_D_THSCALE + 1]
        f2 = _bank(data, index, _BANK_PHI + 2, abs_udot * u) * data[_D_THSCALE + 2]
        pc = _D_COV
        # p_phi = P φ, n² = φᵀ P φ (D.4)
        q0 = data[pc] * f0 + data[pc + 1] * f1 + data[pc + 2] * f2
        q1 = data[pc + 3] * f0 + data[pc + 4] * f1 + data[pc + 5] * f2
        q2 = data[pc + 6] * f0 + data[pc + 7] * f1 + data[pc + 8] * f2
        n2 = f0 * q0 + f1 * q1 + f2 * q2
        lam = data[_D_LAM]
        m2 = 1.0 + n2
        den = lam * m2 + n2
        g0, g1, g2 = q0 / den, q1 / den, q2 / den
        ts = _D_THETA_S
        err = z - (data[ts] * f0 + data[ts + 1] * f1 + data[ts + 2] * f2)
        data[ts] = data[ts] + g0 * err
        data[ts + 1] = data[ts + 1] + g1 * err
        data[ts + 2] = data[ts + 2] + g2 * err
        if data[pc] + data[pc + 4] + data[pc + 8] > data[_D_COVLIM]:
            lam = 1.0  # ||P|| > R_0: stop discounting (D.1)
        g = (g0, g1, g2)
        q = (q0, q1, q2)
        for i in range(3):
            for j in range(3):
                data[pc + 3 * i + j] = (data[pc + 3 * i + j] - g[i] * q[j]) / lam
        for i in range(3):  # 0.5 (P + Pᵀ): the diagonal stays as it is
            for j in range(i + 1, 3):
                s = 0.5 * (data[pc + 3 * i + j] + data[pc + 3 * j + i])
                data[pc + 3 * i + j] = s
                data[pc + 3 * j + i] = s
        tc = _D_THETA_C
        smooth = data[_D_SMOOTH]
        for i in range(3):
            data[tc + i] += (data[ts + i] - data[tc + i]) * smooth
        alpha = data[tc] * data[_D_THSCALE]
        beta = data[tc + 1] * data[_D_THSCALE + 1] / _UM
        gamma = data[tc + 2] * data[_D_THSCALE + 2] / _UM
        if not _apply_theta(data, alpha, beta, gamma):
            index[_I_REJECTED] += 1
    if index[_I_ADAPT_K] != 0:
        zk = _bank(data, index, _BANK_KZ, w_um)
        phik = _bank(data, index, _BANK_KPHI, u) * data[_D_GAINSCALE]  # φ = applied u (2.7)
        pk = data[_D_GAIN_COV]
        m2 = 1.0 + phik * pk * phik  # (D.4)
        denom = data[_D_LAMK] * m2 + phik * pk * phik
        gain = pk * phik / denom
        data[_D_GAIN_S] += gain * (zk - data[_D_GAIN_S] * phik)
        lam_k = data[_D_LAMK] if pk <= data[_D_GAINCOV0] else 1.0  # bound on P_K (D.1)
        data[_D_GAIN_COV] = (pk - gain * phik * pk) / lam_k
        if data[_D_GAIN_S] <= 1e-3:
            data[_D_GAIN_S] = 1e-3  # keep K̂ > 0 so that (2.9) stays defined


@njit(cache=True, inline="always")
def _hysteresis_update(data: FloatArray, index: IntArray, w: FloatArray) -> float:
    """`HysteresisCompensation.step` on the compiled layout: u_a (2.9), (2.11), (2.37)–(2.41)."""
    y = w[index[_I_CHANNEL]]
    _identify(data, index, y)
    gain = data[_D_GAIN_S] * data[_D_GAINSCALE] / _UM  # K̂, m/V
    r, rdot = w[W_R], w[W_RDOT]
    e = r - y  # (2.38)
    udot_c = data[_D_KI] * e  # (2.41)
    data[_D_UC] += udot_c * data[_D_DT]  # (2.37)
    u_lin = r / gain + data[_D_UC]  # (2.9), (2.39)
    udot_lin = rdot / gain + udot_c  # (2.40)
    if index[_I_COMPENSATE] != 0:
        v = gain * u_lin  # K u' in (2.11)
        _observer(data, v - data[_D_VPREV])
        data[_D_VPREV] = v
        a, b, c, eta = data[_D_A], data[_D_B], data[_D_C], data[_D_ETA]
        u_a = (v - eta) / c  # (2.11)
        vdot = gain * udot_lin
        x = a * eta + b
        yy = b - a * eta
        udot_a = vdot / (c - x) if vdot >= 0 else vdot / (c - yy)  # u̇_h from (2.11), (2.13)
    else:
        data[_D_VPREV] = gain * u_lin
        u_a, udot_a = u_lin, udot_lin
    if index[_I_DIFFERENCE] != 0:
        udot_a = (u_a - data[_D_UPREV]) * data[_D_FS]  # includes jumps from parameter updates
    data[_D_UPREV], data[_D_UDOTPREV] = u_a, udot_a
    return u_a


@njit(LAW_SIGNATURE, cache=True)
def hysteresis_step(data: FloatArray, index: IntArray, w: FloatArray) -> float:
    """The compiled `HysteresisCompensation.step` (layout of `HysteresisCompensation.compiled_form`)."""
    return _hysteresis_update(data, index, w)


@njit(LAW_SIGNATURE, cache=True)
def hysteresis_recording_step(data: FloatArray, index: IntArray, w: FloatArray) -> float:
    """`hysteresis_step`, and d̂_u = η̂/K̂ − u_h (2.34) of the sample (NaN with compensation off)
    into the trace at data[index[_I_TRACE_BASE]:] (as `DisturbanceRecordingPort.step_recording`)."""
    u = _hysteresis_update(data, index, w)
    k = index[_I_TRACE_COUNT]
    if k < index[_I_TRACE_LEN]:
        if index[_I_COMPENSATE] != 0:
            gain = data[_D_GAIN_S] * data[_D_GAINSCALE] / _UM
            data[index[_I_TRACE_BASE] + k] = (data[_D_C] * u + data[_D_ETA]) / gain - u  # η̂/K̂ − u (2.34)
        else:
            data[index[_I_TRACE_BASE] + k] = math.nan
    index[_I_TRACE_COUNT] = k + 1
    return u
