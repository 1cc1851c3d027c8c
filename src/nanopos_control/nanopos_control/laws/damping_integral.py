"""Damping integral (DI) control, thesis §3.4.6: an integrator C_i(s) = k_i/s (3.44) whose
damping comes from the stage's reconstruction and anti-aliasing filters W_r = W_a, second-order
Butterworth filters (3.45) tuned to a low cut-off ω_c. In the general structure of fig. 3.7,
C(s) = W_r(s) C_i(s) (3.46) and F(s) = W_a(s) (3.47).

The law computes only the integrator; the filters live in the stage's signal chain, and the law
states the cut-off it relies on through `stage_requirements()`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control

from nanopos_control.laws.integral import ParametrisedLaw, integrator_lti, require_positive

FILTER_ORDER = 2  # W_r = W_a are second-order Butterworth filters, (3.45)


@dataclass(frozen=True)
class DampingIntegralParams:
    """Parameters of the DI scheme (3.44)–(3.45)."""

    integral_gain: float  # k_i, V m⁻¹ s⁻¹ (3.44)
    filter_cutoff_hz: float  # f_c = ω_c/2π of W_r = W_a, Hz (3.45)

    def validated(self) -> DampingIntegralParams:
        require_positive(self.integral_gain, "integral_gain", "k_i > 0, (3.44)")
        require_positive(self.filter_cutoff_hz, "filter_cutoff_hz", "ω_c > 0, (3.45)")
        return self

    @property
    def filter_cutoff(self) -> float:
        """ω_c in rad/s."""
        return 2.0 * math.pi * self.filter_cutoff_hz


class DampingIntegral(ParametrisedLaw[DampingIntegralParams]):
    """DI control: u_a = k_i/s (r − y_m), with W_r = W_a set to `filter_cutoff_hz` on the stage."""

    measurement_channels = ("displacement",)

    def controller_lti(self) -> control.StateSpace:
        return integrator_lti(self.params.integral_gain)  # C_i(s) = k_i/s, (3.44)

    def stage_requirements(self) -> dict[str, Any]:
        """The stage's filters W_r = W_a: second order, cut-off f_c (3.45)."""
        return {"filter_order": FILTER_ORDER, "filter_cutoff_hz": self.params.filter_cutoff_hz}

    def _check_sample_rate(self, params: DampingIntegralParams, sample_rate_hz: float) -> None:
        if not params.filter_cutoff_hz < sample_rate_hz / 2:
            raise ValueError(
                f"filter_cutoff_hz must be below the Nyquist frequency {sample_rate_hz / 2:g} Hz "
                f"(§3.4.6, the filters are also the anti-aliasing filters), got {params.filter_cutoff_hz!r}"
            )
