"""Modified proportional-integral (PI) control, thesis §4.3.2 (4.15)–(4.17).

The digital law is the PI term C_pi(s) = (k_p s + k_i)/s (4.15). Its damping comes from the
anti-aliasing and reconstruction filters W_a = W_r, second-order Butterworth low-pass filters
with a low cut-off ω_c (4.16), which live in the stage's signal chain; the law asks the stage
for them through `stage_requirements()`. Together they form the modified PI law
C(s) = W_a(s) C_pi(s) W_r(s) (4.17) (`modified_lti()`, for a plant model without the filters).

Reference filter. Chapter 4 closes the loop on the *measured* error ē = W_a(s) r − y_m (the
error of figs. 4.16b/4.18 and Table 4.5): the reference passes a digital copy of W_a, so that
ē = W_a(r − w) and the loop is unity feedback on w with L̄ = W_a G_w W_r C_pi — which is what
makes S = ε/r = 1/(1 + L̄) and T̄ = w/r = L̄S̄ hold as written in (4.7)–(4.8). With
`reference_filter=False` the law acts on r − y_m instead (a one-degree-of-freedom loop).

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
from nanopos_plant.models.signal_chain import butterworth_lti

UM = 1e-6  # m per µm: thesis gains per µm → SI gains per m


@dataclass(frozen=True)
class ProportionalIntegralParams:
    """Gains of (4.15) and the signal-chain filters of (4.16)."""

    proportional_gain: float  # k_p, V/m (4.15)
    integral_gain: float  # k_i, V/(m s) (4.15)
    filter_cutoff_hz: float  # f_c = ω_c/2π of W_a = W_r, Hz (4.16)
    filter_order: int = 2  # Butterworth order of W_a = W_r (4.16: second order)
    reference_filter: bool = True  # filter r by a digital copy of W_a: e = W_a r − y_m (4.7)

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
        if not isinstance(self.reference_filter, bool):
            raise ValueError(f"reference_filter must be a bool (4.7), got {self.reference_filter!r}")
        return self


# Thesis tunings of chapter 4 (inputs to reproductions, stated in the thesis; not results).
TABLE_4_2 = ProportionalIntegralParams(proportional_gain=1.0 / UM, integral_gain=8.33e3 / UM, filter_cutoff_hz=737.0)
NOMINAL_SECTION_4_4_1 = ProportionalIntegralParams(
    proportional_gain=1.0 / UM, integral_gain=650.0 / UM, filter_cutoff_hz=50e3
)  # ω_c = ω_n (Nyquist at 100 kHz), k_i = 650 for margins comparable to the optimal tuning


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
        """u_a = C_pi(s)(W_a(s) r − y_m) (4.15), (4.7): inputs [r, displacement].

        Without the reference filter the integrator state is k_i∫e (gain in B: bumpless gain
        changes). With it, the states are W_a's (in the normalised realisation of
        `reference_prefilter`) and ∫e, with k_i in C: putting k_i ≈ 10¹⁰ V/(m s) into A next to
        O(1) filter entries makes the bilinear discretisation lose several digits.
        `set_params` rescales ∫e so that k_i∫e carries over a gain change.
        """
        kp, ki = self._params.proportional_gain, self._params.integral_gain
        prefilter = self.reference_prefilter()
        if prefilter is None:
            return control.ss([[0.0]], [[ki, -ki]], [[1.0]], [[kp, -kp]])
        af, bf, cf = (np.asarray(m, dtype=float) for m in (prefilter.A, prefilter.B, prefilter.C))
        n = af.shape[0]
        a = np.zeros((n + 1, n + 1))
        a[:n, :n] = af
        a[n, :n] = cf[0]  # d/dt ∫e = C_f x_f − y
        b = np.zeros((n + 1, 2))
        b[:n, 0] = bf[:, 0]
        b[n, 1] = -1.0
        c = np.concatenate([kp * cf[0], [ki]])[None, :]  # u = k_p e + k_i ∫e
        d = np.array([[0.0, -kp]])
        return control.ss(a, b, c, d)

    def reference_prefilter(self) -> control.StateSpace | None:
        """The digital copy of W_a (4.16) applied to r (None without `reference_filter`); the RC
        plug-in uses it to form the same error ē = W_a r − y_m.

        Realised as the unit-cut-off Butterworth scaled in time (A = ω_c A_n, B = ω_c B_n), whose
        entries are O(ω_c) rather than O(ω_c²) of the companion form in s.
        """
        if not self._params.reference_filter:
            return None
        p = self._params
        b, a = signal.butter(int(p.filter_order), 1.0, btype="low", analog=True)
        an, bn, cn, dn = signal.tf2ss(b, a)
        wc = 2.0 * math.pi * p.filter_cutoff_hz
        return control.ss(wc * an, wc * bn, cn, dn)

    def set_params(self, new: ProportionalIntegralParams) -> None:
        """Apply `new` now (validated; old params kept on failure); the integral term k_i∫e
        carries over."""
        old = self._params
        super().set_params(new)
        if old.reference_filter and self._params.reference_filter and self._state.size:
            self._state[-1] *= old.integral_gain / self._params.integral_gain

    def stage_requirements(self) -> dict[str, Any]:
        """The anti-aliasing and reconstruction filters W_a = W_r this law relies on (4.16)."""
        return {
            "filter_order": int(self._params.filter_order),
            "filter_cutoff_hz": float(self._params.filter_cutoff_hz),
        }

    def signal_chain_filter(self) -> control.StateSpace:
        """W_a(s) = W_r(s) (4.16)."""
        return butterworth_lti(int(self._params.filter_order), float(self._params.filter_cutoff_hz))

    def modified_lti(self) -> control.StateSpace:
        """C(s) = W_a(s) C_pi(s) W_r(s) (4.17), from e to u for a plant model without the filters."""
        w = self.signal_chain_filter()
        return control.ss(w * control.ss(pi_transfer_function(self._params)) * w)

