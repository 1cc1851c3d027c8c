"""Adaptive feed-forward hysteresis compensation, thesis §2.3, §2.5, §2.7 and §2.10.

The reference r is turned into a voltage by the linear feed-forward u = r/K̂ (2.9), optionally
augmented by integral action u' = u + u_c, u_c = k_i ∫(r − w) (2.37)–(2.41). With
compensation on, the applied voltage is (2.11)

    u_h = (K̂/c) u' − η̂_h/c = (v − η̂_h)/c,    v = K̂ u',

where the open-loop observer η̂_h follows (2.13). (2.13) is rate-independent, so it is advanced
over each sample by the increment Δv with its exact solution (2.29)–(2.30) (Lambert W, principal
branch: the condition γ/α ≤ 2β of §2.2.1 keeps the argument in [−1/e, 0)).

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
from scipy.signal import bilinear
from scipy.special import lambertw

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
            x = -c * float(lambertw(max(arg, -1.0 / math.e)).real)  # (2.29)
            self._eta_h = (x - b) / a
        else:
            y0 = max(b - a * self._eta_h, 1e-300)  # y = b − a η̂_h > 0
            arg = -(y0 / c) * math.exp(-(y0 - a * delta_v) / c)
            y = -c * float(lambertw(max(arg, -1.0 / math.e)).real)  # (2.30)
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
        p_phi = cov @ phi
        n2 = float(phi @ p_phi)  # n_s² = φᵀPφ (D.4)
        m2 = 1.0 + n2
        g0 = self._params.error_dead_zone
        if g0 > 0.0 and abs(z - float(theta @ phi)) <= g0 * _UM * math.sqrt(m2):
            # dead zone (§6.6.2): an error the model mismatch can explain carries no information on θ
            return theta, cov
        gain = p_phi / (lam * m2 + n2)  # weighted RLS, weight 1/m²
        theta = theta + gain * (z - float(theta @ phi))
        if float(np.trace(cov)) > self._params.covariance_limit:
            lam = 1.0  # ||P|| > R_0: stop discounting (D.1)
        cov = (cov - np.outer(gain, p_phi)) / lam
        if self._params.ratio_max > 0.0:
            theta = self._project_ratio(theta, cov)
        return theta, 0.5 * (cov + cov.T)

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
