"""Passive shunt damping (PSD) with integral tracking, thesis §3.4.5 (figs. 3.10–3.11).

A series shunt Z(s) = sL + R (3.36) between the amplifier and the actuator damps the dominant
mode through the actuator's charge; an integral law C_i(s) = k_i/s (3.37) tracks the reference.
In fig. 3.7: G_p = [G_w, G_q]ᵀ (3.39), C(s) = [W_r C_i, s Z(s)] (3.40), F(s) = diag(W_a, 1)
(3.41). The shunt is hardware on the stage: the law computes the integrator and states the
shunt it relies on through `stage_requirements()`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control

from nanopos_control.laws.integral import ParametrisedLaw, integrator_lti, require_positive


@dataclass(frozen=True)
class PassiveShuntDampingParams:
    """Parameters of PSD + integral, (3.36)–(3.37)."""

    integral_gain: float  # k_i, V m⁻¹ s⁻¹ (3.37)
    shunt_inductance_h: float  # L, H (3.36)
    shunt_resistance_ohm: float  # R, Ω (3.36)

    def validated(self) -> PassiveShuntDampingParams:
        require_positive(self.integral_gain, "integral_gain", "k_i > 0, (3.37)")
        require_positive(self.shunt_inductance_h, "shunt_inductance_h", "L > 0, (3.36)")
        require_positive(self.shunt_resistance_ohm, "shunt_resistance_ohm", "R > 0, (3.36)")
        return self

    def shunt_frequency(self, capacitance_f: float) -> float:
        """√(1/(L C_p)) in rad/s, the LCR corner the shunt forms with the actuator, §3.4.5."""
        require_positive(capacitance_f, "capacitance_f", "C_p > 0, (3.3)")
        return 1.0 / math.sqrt(self.shunt_inductance_h * capacitance_f)


class PassiveShuntDamping(ParametrisedLaw[PassiveShuntDampingParams]):
    """PSD + integral: u_a = k_i/s (r − y_m), with the shunt Z = sL + R installed on the stage."""

    measurement_channels = ("displacement",)

    def controller_lti(self) -> control.StateSpace:
        return integrator_lti(self.params.integral_gain)  # C_i(s) = k_i/s, (3.37)

    def stage_requirements(self) -> dict[str, Any]:
        """The series shunt Z(s) = sL + R (3.36) the stage must have installed."""
        return {
            "shunt_inductance_h": self.params.shunt_inductance_h,
            "shunt_resistance_ohm": self.params.shunt_resistance_ohm,
        }
