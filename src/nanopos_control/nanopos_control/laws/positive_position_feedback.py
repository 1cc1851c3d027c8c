"""Positive position feedback (PPF) with integral tracking, thesis §3.4.2 (fig. 3.8).

Damping law C_d(s) = −k_d/(s² + 2ζ_dω_d s + ω_d²) (3.18) and tracking law C_t(s) = −k_t/s (3.19)
in the structure of fig. 3.8: u_a = C_d(s)[C_t(s)(r − y) − y]. In the general structure of
fig. 3.7 this is C(s) = W_r C_d C_t (3.20) and F(s) = W_a (1 + C_t⁻¹) (3.21); the filters W_r,
W_a live in the stage.

Units (SI): y in m, u_a in V, so k_d is in V m⁻¹ s⁻² (thesis gain in V µm⁻¹ s⁻² × 1e6) and
k_t in s⁻¹ (unchanged).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import control

from nanopos_control.laws.integral import ParametrisedLaw, require_positive


@dataclass(frozen=True)
class PositivePositionFeedbackParams:
    """Parameters of PPF + integral, (3.18)–(3.19)."""

    damping_gain: float  # k_d, V m⁻¹ s⁻² (3.18)
    damping_ratio: float  # ζ_d (3.18)
    damping_frequency_hz: float  # ω_d/2π, Hz (3.18)
    tracking_gain: float  # k_t, s⁻¹ (3.19)

    def validated(self) -> PositivePositionFeedbackParams:
        require_positive(self.damping_gain, "damping_gain", "k_d > 0, (3.18)")
        require_positive(self.damping_ratio, "damping_ratio", "ζ_d > 0, (3.18)")
        require_positive(self.damping_frequency_hz, "damping_frequency_hz", "ω_d > 0, (3.18)")
        require_positive(self.tracking_gain, "tracking_gain", "k_t > 0, (3.19)")
        return self

    @property
    def damping_frequency(self) -> float:
        """ω_d in rad/s."""
        return 2.0 * math.pi * self.damping_frequency_hz


class PositivePositionFeedback(ParametrisedLaw[PositivePositionFeedbackParams]):
    """PPF damping with integral tracking, u_a = C_d (C_t (r − y) − y), fig. 3.8."""

    measurement_channels = ("displacement",)

    def controller_lti(self) -> control.StateSpace:
        p = self.params
        k_d, z_d, w_d, k_t = p.damping_gain, p.damping_ratio, p.damping_frequency, p.tracking_gain
        # states: ξ = C_t (r − y) (3.19), in m; x1, x2 of C_d (3.18) scaled so every entry of A is
        # of order ω_d (the SI gains ~1e14 would make the Tustin solve ill-conditioned):
        # x1' = ω x2, x2' = −ω x1 − 2ζω x2 + ω v, v = ξ − y, u_a = −(k_d/ω²) x1
        a = [
            [0.0, 0.0, 0.0],
            [0.0, 0.0, w_d],
            [w_d, -w_d, -2.0 * z_d * w_d],  # (3.18) with the input v = ξ − y
        ]
        b = [
            [-k_t, k_t],  # ξ' = −k_t (r − y), (3.19)
            [0.0, 0.0],
            [0.0, -w_d],  # the −y of v = C_t(r − y) − y, fig. 3.8
        ]
        c = [[0.0, -k_d / w_d**2, 0.0]]  # u_a = C_d v: the negative gain of (3.18)
        return control.ss(a, b, c, [[0.0, 0.0]])
