"""Dual-sensor integral force feedback (IFF) with integral tracking, thesis §3.4.4 (fig. 3.9).

Integral law C_i(s) = k_i/s (3.27); splitting filters W_lp = ω_f/(s + ω_f) (3.28) on the
displacement and λ W_hp = λ s/(s + ω_f) (3.29) on the force-sensor voltage, λ = |G_w(0)/G_f(0)|
(3.30). With C(s) = [W_r C_i, −W_r C_i] (3.33) and F(s) = diag(W_lp W_a, λ W_hp W_a) (3.34),
u_a = C_i (r − W_lp y_w + λ W_hp y_f): the high-passed force signal, scaled to metres, replaces
the displacement above ω_f.

Units (SI): k_i in V m⁻¹ s⁻¹, λ in m/V (the force sensor gives volts).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import control

from nanopos_control.laws.integral import ParametrisedLaw, require_positive

SPLIT_FREQUENCY_HZ = 50.0  # ω_f = 2π·50 rad/s in the thesis' implementation, §3.4.4


def force_scale(displacement_dc_gain: float, force_dc_gain: float) -> float:
    """λ = |G_w(0) / G_f(0)| of (3.30), m/V: scales the force-sensor voltage to displacement."""
    if not (math.isfinite(force_dc_gain) and force_dc_gain != 0):
        raise ValueError(f"force_dc_gain G_f(0) must be finite and non-zero for (3.30), got {force_dc_gain!r}")
    return abs(displacement_dc_gain / force_dc_gain)  # (3.30)


@dataclass(frozen=True)
class IntegralForceFeedbackParams:
    """Parameters of dual-sensor IFF, (3.27)–(3.30)."""

    integral_gain: float  # k_i, V m⁻¹ s⁻¹ (3.27)
    force_scale: float  # λ = |G_w(0)/G_f(0)|, m/V (3.30) — see `force_scale()`
    split_frequency_hz: float = SPLIT_FREQUENCY_HZ  # ω_f/2π, Hz (3.28)–(3.29)

    def validated(self) -> IntegralForceFeedbackParams:
        require_positive(self.integral_gain, "integral_gain", "k_i > 0, (3.27)")
        require_positive(self.force_scale, "force_scale", "λ > 0, (3.30)")
        require_positive(self.split_frequency_hz, "split_frequency_hz", "ω_f > 0, (3.28)")
        return self

    @property
    def split_frequency(self) -> float:
        """ω_f in rad/s."""
        return 2.0 * math.pi * self.split_frequency_hz


class IntegralForceFeedback(ParametrisedLaw[IntegralForceFeedbackParams]):
    """Dual-sensor IFF: u_a = k_i/s (r − W_lp y_w + λ W_hp v_f), fig. 3.9."""

    measurement_channels = ("displacement", "force_voltage")

    def controller_lti(self) -> control.StateSpace:
        p = self.params
        k_i, lam, w_f = p.integral_gain, p.force_scale, p.split_frequency
        # states (all in V, so A stays well scaled): ξ = u_a (integrator), x_lp = k_i W_lp y_w
        # (3.28), x_f = k_i λ W_lp v_f, so that k_i λ W_hp v_f = k_i λ v_f − x_f (3.29, W_lp + W_hp = 1)
        a = [
            [0.0, -1.0, -1.0],  # ξ' = k_i (r − W_lp y_w + λ W_hp v_f), (3.27), (3.33)
            [0.0, -w_f, 0.0],  # (3.28)
            [0.0, 0.0, -w_f],  # (3.29)
        ]
        b = [
            [k_i, 0.0, k_i * lam],
            [0.0, w_f * k_i, 0.0],
            [0.0, 0.0, w_f * k_i * lam],
        ]
        c = [[1.0, 0.0, 0.0]]
        return control.ss(a, b, c, [[0.0, 0.0, 0.0]])
