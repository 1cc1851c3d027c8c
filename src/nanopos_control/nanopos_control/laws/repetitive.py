"""Plug-in repetitive control (RC), thesis §4.3.1 (4.5)–(4.10) and Fig. 4.4–4.5.

The RC block Γ(s) = R(s) e^{-τ̃_p s} / (1 − Q(s) e^{-τ̃_p s}) (4.6) acts on the tracking error
ē = r − y_m; its output p is *added to the error* that drives the damping-tracking law, so the
loop is L̄(s)(1 + Γ(s)) and S = 1/(1 + L̄ + L̄Γ) (4.7). `RepetitiveControl` therefore wraps any
inner law that acts on r − y_m (the modified PI of (4.17) or the DI law of §3.4.6): it hands the
inner law the reference r + p, so the inner law sees e + p. Wrapping, rather than summing
actuator voltages, is what (4.7) says: the RC output passes through C_pi and the filters.

Realisation of Fig. 4.5a, per sample k:
    z_k = (delay line τ̃_p)[v]                   internal-model delay, τ̃_p = τ_p − τ_δ
    q_k = Q z_k,  p_k = R z_k                    Q: unity-gain low-pass; R = W_T⁻¹ Q (4.10)
    v_k = ē_k + q_k                              positive feedback of the internal model (4.6)
so that p = Γ ē. Q is a Butterworth low-pass (order and cut-off are parameters; default
6th order at 2 kHz), W_T a Butterworth of DC gain 1/k_T and cut-off ω_T (§4.4.2, default 6th
order, k_T = 0.45, ω_T = 2π·580); R is proper when W_T's order ≤ Q's. Q and R share their poles
and are discretised together (bilinear map, as the LTI laws); the delay is a fractional-delay
line (Lagrange FIR or Thiran all-pass, `fractional_delay.py`) at the sample rate.

The delay line's buffer is sized once from `max_period_s` (structural); `set_period` changes
τ_p at run time inside that buffer without clearing it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Protocol

import control
import numpy as np
from numpy.typing import NDArray
from scipy import signal

from nanopos_control.laws.fractional_delay import DELAY_FILTERS, FractionalDelayLine
from nanopos_plant.models.samples import ReferenceSample, StageSample


class ErrorDrivenLaw(Protocol):
    """An inner damping-tracking law that acts on r − y_m (PI (4.15), DI (3.44))."""

    sample_rate_hz: float
    measurement_channels: tuple[str, ...]

    def reset(self) -> None: ...

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float: ...


@dataclass(frozen=True)
class RepetitiveParams:
    """Parameters of the plug-in RC block Γ(s) (4.6), (4.10)."""

    period_s: float  # τ_p: period of the reference / disturbance, s (4.5)
    delay_advance_s: float = 0.0  # τ_δ: τ̃_p = τ_p − τ_δ, s (Table 4.4 gives the tuned values)
    q_order: int = 6  # order of the unity-gain Butterworth low-pass Q(s) (§4.4.2)
    q_cutoff_hz: float = 2000.0  # ω_Q/2π, Hz (Table 4.3)
    wt_order: int = 6  # order of the Butterworth W_T(s) (§4.4.2)
    wt_cutoff_hz: float = 580.0  # ω_T/2π, Hz (Table 4.3)
    wt_gain: float = 0.45  # k_T: W_T(0) = 1/k_T (Table 4.3)
    max_period_s: float = 0.05  # longest τ_p the delay buffer holds, s (structural)
    delay_filter: str = "lagrange"  # fractional-delay realisation: "lagrange" or "thiran"
    delay_filter_order: int = 3  # interpolator order

    def validated(self) -> RepetitiveParams:
        """Return self, or raise ValueError naming the bad field."""
        for name in ("period_s", "q_cutoff_hz", "wt_cutoff_hz", "wt_gain", "max_period_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0 (4.6), (4.10), got {value}")
        if not (math.isfinite(self.delay_advance_s) and 0.0 <= self.delay_advance_s < self.period_s):
            raise ValueError(
                f"delay_advance_s must lie in [0, period_s = {self.period_s}) (τ_δ ∈ (0, τ_p), §4.4.2), "
                f"got {self.delay_advance_s}"
            )
        for name in ("q_order", "wt_order", "delay_filter_order"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value}")
        if self.wt_order > self.q_order:
            raise ValueError(
                f"wt_order {self.wt_order} > q_order {self.q_order} makes R = W_T⁻¹Q improper (4.10)"
            )
        if self.delay_filter not in DELAY_FILTERS:
            raise ValueError(f"delay_filter must be one of {DELAY_FILTERS}, got {self.delay_filter!r}")
        if self.period_s > self.max_period_s:
            raise ValueError(
                f"period_s {self.period_s} s exceeds max_period_s {self.max_period_s} s: the delay "
                f"buffer cannot hold one period"
            )
        return self

    @property
    def modified_delay_s(self) -> float:
        """τ̃_p = τ_p − τ_δ (4.6)."""
        return self.period_s - self.delay_advance_s


def _butter(order: int, cutoff_hz: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    b, a = signal.butter(int(order), 2 * math.pi * cutoff_hz, btype="low", analog=True)
    return np.atleast_1d(np.asarray(b, dtype=float)), np.asarray(a, dtype=float)


def q_filter(params: RepetitiveParams) -> control.TransferFunction:
    """Q(s): unity-gain Butterworth low-pass of the internal model (4.6), §4.4.2."""
    b, a = _butter(params.q_order, params.q_cutoff_hz)
    return control.tf(b, a)


def wt_filter(params: RepetitiveParams) -> control.TransferFunction:
    """W_T(s): Butterworth of DC gain 1/k_T and cut-off ω_T, W_T ≈ T̄ (§4.4.2)."""
    b, a = _butter(params.wt_order, params.wt_cutoff_hz)
    return control.tf(b / params.wt_gain, a)


def r_filter(params: RepetitiveParams) -> control.TransferFunction:
    """R(s) = W_T⁻¹(s) Q(s) (4.10), proper when W_T's order ≤ Q's."""
    bq, aq = _butter(params.q_order, params.q_cutoff_hz)
    bt, at = _butter(params.wt_order, params.wt_cutoff_hz)
    return control.tf(params.wt_gain * np.polymul(at, bq) / bt[-1], aq)


def q_r_state_space(params: RepetitiveParams) -> control.StateSpace:
    """[Q; R] from the delayed signal z to (q, p), sharing Q's poles (Fig. 4.5a)."""
    bq, aq = _butter(params.q_order, params.q_cutoff_hz)
    _, at = _butter(params.wt_order, params.wt_cutoff_hz)
    bt0 = _butter(params.wt_order, params.wt_cutoff_hz)[0][-1]
    num_r = params.wt_gain * np.polymul(at, bq) / bt0
    n = len(aq)
    num = np.zeros((2, n))
    num[0, n - len(bq):] = bq
    num[1, n - len(num_r):] = num_r
    a, b, c, d = signal.tf2ss(num, aq)
    return control.ss(a, b, c, d)


def gamma_response(params: RepetitiveParams, omega: NDArray[np.float64]) -> NDArray[np.complex128]:
    """Γ(jω) of (4.6) with the exact continuous delay e^{-jωτ̃_p}."""
    q = np.asarray(q_filter(params)(1j * omega), dtype=complex)
    r = np.asarray(r_filter(params)(1j * omega), dtype=complex)
    delay = np.exp(-1j * omega * params.modified_delay_s)
    return np.asarray(r * delay / (1.0 - q * delay), dtype=np.complex128)


class RepetitiveControl:
    """The inner law plus the plug-in RC block on its error (4.7).

    `step` computes ē = r − y_m, p = Γ ē and returns inner.step(r + p, y). `measurement_channels`
    are the inner law's; `controller_lti()` is not offered (the internal model is a delay), use
    `gamma_response` / `nanopos_control.analysis_ch4` for frequency-domain analysis.
    """

    def __init__(self, params: RepetitiveParams, sample_rate_hz: float, inner: ErrorDrivenLaw) -> None:
        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
        if abs(inner.sample_rate_hz - sample_rate_hz) > 1e-9 * sample_rate_hz:
            raise ValueError(
                f"inner law runs at {inner.sample_rate_hz} Hz, the RC block at {sample_rate_hz} Hz"
            )
        self.sample_rate_hz = float(sample_rate_hz)
        self.inner = inner
        self.measurement_channels = tuple(inner.measurement_channels)
        params = params.validated()
        self._check_sampling(params)
        capacity = int(math.ceil(params.max_period_s * self.sample_rate_hz)) + params.delay_filter_order + 2
        self._line = FractionalDelayLine(
            capacity, params.modified_delay_s * self.sample_rate_hz, params.delay_filter, params.delay_filter_order
        )
        self._params = params
        self._build_filters()
        self.last_plug_in = 0.0  # p_k of the last step (V-equivalent error, m)

    # -- parameters -----------------------------------------------------------------------------
    @property
    def params(self) -> RepetitiveParams:
        return self._params

    def _check_sampling(self, params: RepetitiveParams) -> None:
        nyquist = 0.5 * self.sample_rate_hz
        if params.q_cutoff_hz >= nyquist:
            raise ValueError(f"q_cutoff_hz {params.q_cutoff_hz} Hz must be below the Nyquist frequency {nyquist} Hz")

    def _build_filters(self) -> None:
        dsys = control.c2d(q_r_state_space(self._params), 1.0 / self.sample_rate_hz, method="tustin")
        self._a = np.asarray(dsys.A, dtype=float)
        self._b = np.asarray(dsys.B, dtype=float)[:, 0]
        self._c = np.asarray(dsys.C, dtype=float)
        self._d = np.asarray(dsys.D, dtype=float)[:, 0]
        self._x = np.zeros(self._a.shape[0])

    def set_params(self, new: RepetitiveParams) -> None:
        """Apply new parameters at a frame boundary. The buffer size (max_period_s) and the delay
        filter are structural; changing them raises ValueError. The buffered history is kept."""
        new = new.validated()
        old = self._params
        for name in ("max_period_s", "delay_filter", "delay_filter_order"):
            if getattr(new, name) != getattr(old, name):
                raise ValueError(f"{name} is structural (fixed at construction): {getattr(old, name)!r} → "
                                 f"{getattr(new, name)!r} needs a new RepetitiveControl")
        self._check_sampling(new)
        self._line.set_delay(new.modified_delay_s * self.sample_rate_hz)
        filter_fields = ("q_order", "q_cutoff_hz", "wt_order", "wt_cutoff_hz", "wt_gain")
        filters_changed = any(getattr(new, f) != getattr(old, f) for f in filter_fields)
        self._params = new
        if filters_changed:
            x_old = self._x
            self._build_filters()
            if x_old.shape == self._x.shape:
                self._x = x_old

    def set_period(self, seconds: float, delay_advance_s: float | None = None) -> None:
        """Change τ_p (and optionally τ_δ) at run time; the delay line keeps its history, so the
        internal model re-fills with the new period within one period. A period the buffer
        (max_period_s) cannot hold is rejected with ValueError and nothing changes."""
        tau_delta = self._params.delay_advance_s if delay_advance_s is None else float(delay_advance_s)
        if not (math.isfinite(seconds) and seconds > 0):
            raise ValueError(f"period must be finite and > 0 s, got {seconds}")
        if seconds > self._params.max_period_s:
            raise ValueError(
                f"period {seconds} s does not fit the delay buffer sized for max_period_s = "
                f"{self._params.max_period_s} s ({self._line.capacity} samples at {self.sample_rate_hz:g} Hz)"
            )
        self.set_params(replace(self._params, period_s=float(seconds), delay_advance_s=tau_delta))

    def with_params(self, new: RepetitiveParams) -> RepetitiveControl:
        """A fresh RC block with `new` parameters around the same inner law (history not copied)."""
        return RepetitiveControl(new, self.sample_rate_hz, self.inner)

    def stage_requirements(self) -> dict[str, Any]:
        """Those of the inner law (the PI/DI filters)."""
        req = getattr(self.inner, "stage_requirements", None)
        return dict(req()) if callable(req) else {}

    @property
    def delay_samples(self) -> float:
        """τ̃_p·f_s realised by the delay line."""
        return self._line.delay_samples

    # -- per sample ----------------------------------------------------------------------------
    def reset(self) -> None:
        self._line.reset()
        self._x[:] = 0.0
        self.last_plug_in = 0.0
        self.inner.reset()

    def plug_in(self, error: float) -> float:
        """p_k = (Γ ē)_k for this sample's error ē_k (Fig. 4.5a); advances the RC state."""
        z = self._line.read()  # e^{-τ̃_p s} v
        y = self._c @ self._x + self._d * z  # [q_k, p_k]
        self._x = self._a @ self._x + self._b * z
        q, p = float(y[0]), float(y[1])
        self._line.push(error + q)  # v_k = ē_k + Q z_k
        self.last_plug_in = p
        return p

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
        """u_a = inner law on (r + p) − y_m, p = Γ(r − y_m) (4.6), (4.7)."""
        p = self.plug_in(reference.position - measurement.displacement)
        shifted = ReferenceSample(reference.position + p, reference.velocity, reference.acceleration)
        return self.inner.step(shifted, measurement)
