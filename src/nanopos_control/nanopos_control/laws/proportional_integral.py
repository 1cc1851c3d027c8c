"""Modified proportional-integral (PI) control, thesis §4.3.2 (4.15)–(4.17).

The digital law is the PI term C_pi(s) = (k_p s + k_i)/s (4.15) on the error e = r − y_m. Its
damping comes from the anti-aliasing and reconstruction filters W_a = W_r, second-order
Butterworth low-pass filters with a low cut-off ω_c (4.16), which live in the stage's signal
chain; the law asks the stage for them through `stage_requirements()`. Together they form the
modified PI law C(s) = W_a(s) C_pi(s) W_r(s) (4.17), available as `modified_lti()` for
analysis against a plant model without the filters.

Units: SI. Gains act on metres, so the thesis' k_p = 1 V/µm is 1e6 V/m and k_i = 8.33·10³
V/(µm s) is 8.33e9 V/(m s).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
from scipy import signal

from nanopos_control.laws.integral import ParametrisedLaw

UM = 1e-6  # m per µm: thesis gains per µm → SI gains per m


@dataclass(frozen=True)
class ProportionalIntegralParams:
    """Gains of (4.15) and the signal-chain filters of (4.16)."""

    proportional_gain: float  # k_p, V/m (4.15)
    integral_gain: float  # k_i, V/(m s) (4.15)
    filter_cutoff_hz: float  # f_c = ω_c/2π of W_a = W_r, Hz (4.16)
    filter_order: int = 2  # Butterworth order of W_a = W_r (4.16: second order)

    def validated(self) -> ProportionalIntegralParams:
        """Return self, or raise ValueError naming the bad field."""
        if not (math.isfinite(self.proportional_gain) and self.proportional_gain >= 0):
            raise ValueError(f"proportional_gain must be finite and >= 0 V/m (4.15), got {self.proportional_gain}")
        if not (math.isfinite(self.integral_gain) and self.integral_gain > 0):
            raise ValueError(f"integral_gain must be finite and > 0 V/(m s) (4.15), got {self.integral_gain}")
        if not (math.isfinite(self.filter_cutoff_hz) and self.filter_cutoff_hz > 0):
            raise ValueError(f"filter_cutoff_hz must be finite and > 0 Hz (4.16), got {self.filter_cutoff_hz}")
        if int(self.filter_order) != self.filter_order or self.filter_order < 1:
            raise ValueError(f"filter_order must be an integer >= 1 (4.16), got {self.filter_order}")
        return self


# Thesis tunings of chapter 4 (inputs to reproductions, stated in the thesis; not results).
TABLE_4_2 = ProportionalIntegralParams(proportional_gain=1.0 / UM, integral_gain=8.33e3 / UM, filter_cutoff_hz=737.0)
NOMINAL_SECTION_4_4_1 = ProportionalIntegralParams(
    proportional_gain=1.0 / UM, integral_gain=650.0 / UM, filter_cutoff_hz=50e3
)  # ω_c = ω_n (Nyquist at 100 kHz), k_i = 650 for margins comparable to the optimal tuning


def butterworth_lowpass(order: int, cutoff_hz: float, dc_gain: float = 1.0) -> control.TransferFunction:
    """Analog Butterworth low-pass of `order` with −3 dB at `cutoff_hz` and DC gain `dc_gain` (4.16)."""
    if cutoff_hz <= 0 or order < 1:
        raise ValueError(f"Butterworth needs order >= 1 and cutoff_hz > 0, got {order}, {cutoff_hz}")
    b, a = signal.butter(int(order), 2 * math.pi * cutoff_hz, btype="low", analog=True)
    return control.tf(dc_gain * np.atleast_1d(b), a)


def pi_transfer_function(params: ProportionalIntegralParams) -> control.TransferFunction:
    """C_pi(s) = (k_p s + k_i)/s (4.15), from e (m) to u_a (V)."""
    return control.tf([params.proportional_gain, params.integral_gain], [1.0, 0.0])


class ProportionalIntegral(ParametrisedLaw[ProportionalIntegralParams]):
    """PI law on e = r − y_m (4.15); W_a, W_r of (4.16) are set in the stage's signal chain."""

    measurement_channels = ("displacement",)

    def _check_sample_rate(self, params: ProportionalIntegralParams, sample_rate_hz: float) -> None:
        # the nominal tuning of §4.4.1 puts ω_c exactly at the Nyquist frequency, so ≤ is allowed
        if not params.filter_cutoff_hz <= sample_rate_hz / 2:
            raise ValueError(
                f"filter_cutoff_hz must not exceed the Nyquist frequency {sample_rate_hz / 2:g} Hz "
                f"(the filters (4.16) are the anti-aliasing filters), got {params.filter_cutoff_hz!r}"
            )

    def controller_lti(self) -> control.StateSpace:
        """u_a = C_pi(s)(r − y_m) (4.15): inputs [r, displacement]."""
        kp, ki = self._params.proportional_gain, self._params.integral_gain
        return control.ss([[0.0]], [[ki, -ki]], [[1.0]], [[kp, -kp]])

    def stage_requirements(self) -> dict[str, Any]:
        """The anti-aliasing and reconstruction filters W_a = W_r this law relies on (4.16)."""
        return {
            "filter_order": int(self._params.filter_order),
            "filter_cutoff_hz": float(self._params.filter_cutoff_hz),
        }

    def signal_chain_filter(self) -> control.TransferFunction:
        """W_a(s) = W_r(s) (4.16)."""
        return butterworth_lowpass(self._params.filter_order, self._params.filter_cutoff_hz)

    def modified_lti(self) -> control.TransferFunction:
        """C(s) = W_a(s) C_pi(s) W_r(s) (4.17), from e to u for a plant model without the filters."""
        w = self.signal_chain_filter()
        return w * pi_transfer_function(self._params) * w

