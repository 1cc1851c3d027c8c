"""Integral control, thesis §3.4.1: C_i(s) = k_i / s on the displacement error.

Also holds `ParametrisedLaw`, the small shared shape of every chapter-3 LTI law (a validated
frozen params dataclass, `params`, `set_params` for a live change at a frame boundary and
`with_params` for a fresh copy), and the gain bound k_i* of (3.16)/(3.17).

Units: the error is in m and u_a in V, so k_i is in V m⁻¹ s⁻¹. The thesis quotes gains in
V µm⁻¹ s⁻¹ (its models are in µm); multiply a thesis gain by 1e6 to get ours.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import control
import numpy as np

from nanopos_control.laws.base import LinearControlLaw


class _Validating(Protocol):
    def validated(self) -> _Validating: ...


P = TypeVar("P", bound=_Validating)


def require_positive(value: float, field: str, equation: str) -> None:
    """Raise ValueError naming `field`, its value and `equation` unless value is finite and > 0."""
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{field} must be a finite number > 0 ({equation}), got {value!r}")


class ParametrisedLaw(LinearControlLaw, Generic[P]):
    """A LinearControlLaw whose `controller_lti()` is a function of one params dataclass.

    `set_params(new)` validates `new`, swaps it in and rebuilds the discrete matrices; the
    law's state is kept when its dimension is unchanged, so a gain change at a frame boundary
    does not reset the integrator (the realisations below put gains in B, so the integrator
    state is the output itself and a gain change is bumpless).
    """

    def __init__(self, params: P, sample_rate_hz: float) -> None:
        self._params: P = params.validated()  # type: ignore[assignment]
        self._check_sample_rate(self._params, float(sample_rate_hz))
        super().__init__(sample_rate_hz)

    @property
    def params(self) -> P:
        """The current (validated) parameters."""
        return self._params

    def set_params(self, new: P) -> None:
        """Validate `new` and apply it now; raises ValueError and keeps the old params on failure."""
        validated: P = new.validated()  # type: ignore[assignment]
        self._check_sample_rate(validated, self.sample_rate_hz)
        old = self._params
        self._params = validated
        try:
            self._rebuild()
        except Exception:
            self._params = old
            self._rebuild()
            raise

    def with_params(self, new: P) -> ParametrisedLaw[P]:
        """A fresh law of the same type and sample rate with `new` params (state reset)."""
        return type(self)(new, self.sample_rate_hz)

    def _check_sample_rate(self, params: P, sample_rate_hz: float) -> None:
        """Checks that need both the params and the sample rate (none by default)."""


@dataclass(frozen=True)
class IntegralParams:
    """Parameters of the integral law (3.4.1)."""

    integral_gain: float  # k_i, V m⁻¹ s⁻¹ (§3.4.1: C_i(s) = k_i/s)

    def validated(self) -> IntegralParams:
        require_positive(self.integral_gain, "integral_gain", "k_i > 0, §3.4.1")
        return self


def integrator_lti(integral_gain: float) -> control.StateSpace:
    """u = k_i/s (r − y): inputs [r, y], state = u (gain in B so gain changes are bumpless)."""
    k = float(integral_gain)
    return control.ss([[0.0]], [[k, -k]], [[1.0]], [[0.0, 0.0]])


class Integral(ParametrisedLaw[IntegralParams]):
    """Integral control u_a = k_i/s (r − y_m) on the measured displacement (§3.4.1)."""

    measurement_channels = ("displacement",)

    def controller_lti(self) -> control.StateSpace:
        return integrator_lti(self.params.integral_gain)  # C_i(s) = k_i/s, §3.4.1


def integral_gain_limit(gain: float, damping: float, natural_frequency: float) -> float:
    """k_i* = 2 ζ₀ ω₀³ / β₀ of (3.16): the Routh–Hurwitz bound for k_i/s on β₀/(s²+2ζ₀ω₀s+ω₀²).

    `gain` β₀ in m s⁻² V⁻¹, `natural_frequency` ω₀ in rad/s; returns V m⁻¹ s⁻¹.
    """
    require_positive(gain, "gain", "β₀ > 0, (3.16)")
    require_positive(damping, "damping", "ζ₀ > 0, (3.16)")
    require_positive(natural_frequency, "natural_frequency", "ω₀ > 0, (3.16)")
    return 2.0 * damping * natural_frequency**3 / gain  # (3.16)


def integral_gain_limit_from_peak(
    peak_frequency: float, peak_magnitude: float, damping: float | None = None
) -> float:
    """k_i* from the resonance of the frequency response, (3.17).

    Without `damping` returns the graphical bound ω_p/|G(jω_p)| of (3.17); with the damping
    ζ₀ it multiplies by κ₁ = 1/(√(1−ζ₀²)·√(1−2ζ₀²)), which makes it equal to (3.16).
    `peak_frequency` ω_p in rad/s, `peak_magnitude` |G(jω_p)| in m/V.
    """
    require_positive(peak_frequency, "peak_frequency", "ω_p > 0, (3.17)")
    require_positive(peak_magnitude, "peak_magnitude", "|G(jω_p)| > 0, (3.17)")
    bound = peak_frequency / peak_magnitude  # (3.17)
    if damping is None:
        return bound
    if not 0 < damping < 1 / np.sqrt(2):
        raise ValueError(f"damping must be in (0, 1/√2) for (3.17), got {damping!r}")
    kappa_1 = 1.0 / (np.sqrt(1 - damping**2) * np.sqrt(1 - 2 * damping**2))  # κ₁, (3.17)
    return float(kappa_1 * bound)
