"""Integral resonant control (IRC) with integral tracking, thesis §3.4.3 (fig. 3.8).

Damping law C_d(s) = −k_d/(s + k_d D_f) (3.23), tracking law C_t(s) = −k_t/s (3.24), in the
structure of fig. 3.8: u_a = C_d(s)[C_t(s)(r − y) − y], i.e. C(s) = W_r C_d C_t (3.25) and
F(s) = W_a (1 + C_t⁻¹) (3.26) in fig. 3.7.

Units (SI): k_d in V m⁻¹ s⁻¹ (thesis V µm⁻¹ s⁻¹ × 1e6), D_f in m/V (thesis µm/V × 1e-6),
k_t in s⁻¹; the product k_d D_f (s⁻¹) is unit-free of the µm/m choice.
"""
from __future__ import annotations

from dataclasses import dataclass

import control

from nanopos_control.laws.integral import ParametrisedLaw, require_positive


@dataclass(frozen=True)
class IntegralResonantControlParams:
    """Parameters of IRC + integral, (3.23)–(3.24)."""

    damping_gain: float  # k_d, V m⁻¹ s⁻¹ (3.23)
    feedthrough: float  # D_f, m/V (3.23)
    tracking_gain: float  # k_t, s⁻¹ (3.24)

    def validated(self) -> IntegralResonantControlParams:
        require_positive(self.damping_gain, "damping_gain", "k_d > 0, (3.23)")
        require_positive(self.feedthrough, "feedthrough", "D_f > 0, (3.23)")
        require_positive(self.tracking_gain, "tracking_gain", "k_t > 0, (3.24)")
        return self


class IntegralResonantControl(ParametrisedLaw[IntegralResonantControlParams]):
    """IRC damping with integral tracking, u_a = C_d (C_t (r − y) − y), fig. 3.8."""

    measurement_channels = ("displacement",)

    def controller_lti(self) -> control.StateSpace:
        p = self.params
        k_d, d_f, k_t = p.damping_gain, p.feedthrough, p.tracking_gain
        # states: ξ = C_t (r − y) (3.24), in m; x = C_d v / (−k_d) (3.23), with v = ξ − y:
        # x' = −k_d D_f x + v, u_a = −k_d x (the gain in C keeps A well scaled for Tustin)
        a = [[0.0, 0.0], [1.0, -k_d * d_f]]
        b = [[-k_t, k_t], [0.0, -1.0]]
        c = [[0.0, -k_d]]
        return control.ss(a, b, c, [[0.0, 0.0]])
