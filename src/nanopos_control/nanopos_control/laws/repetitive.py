"""Plug-in repetitive control (RC), thesis §4.3.1 (4.5)–(4.10) and Fig. 4.4–4.5.

The RC block Γ(s) = R(s) e^{-τ̃_p s} / (1 − Q(s) e^{-τ̃_p s}) (4.6) acts on the tracking error
ē of the damping-tracking law; its output p is *added to that error*, so the loop is
L̄(s)(1 + Γ(s)) and S = 1/(1 + L̄ + L̄Γ) (4.7). `RepetitiveControl` therefore wraps any inner law
whose error is (optionally prefiltered r) − y_m — the modified PI of (4.17), whose error is
ē = W_a r − y_m, or the DI law of §3.4.6 with ē = r − y_m: it forms the same ē (with a copy of
the inner law's `reference_prefilter()`, if it has one), computes p = Γē, and hands the inner law
the measurement y_m − p, so the inner law acts on ē + p. Wrapping, rather than summing actuator
voltages, is what (4.7) says: the RC output passes through C_pi and the filters.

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

import dataclasses
import math
from dataclasses import dataclass, replace
from typing import Any, Protocol

import control
import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy import signal

from nanopos_control.laws.fractional_delay import (
    DELAY_FILTERS,
    FractionalDelayLine,
    delay_line_push,
    delay_line_read,
)
from nanopos_plant.compiled import (
    LAW_INPUTS,
    LAW_SIGNATURE,
    W_R,
    CompiledForm,
    compiled_form,
    lti_data,
    lti_index,
    lti_output_update,
    lti_state_slice,
    lti_step,
    w_index,
)
from nanopos_plant.models.samples import ReferenceSample, StageSample


class ErrorDrivenLaw(Protocol):
    """An inner damping-tracking law that acts on r − y_m (PI (4.15), DI (3.44))."""

    @property
    def sample_rate_hz(self) -> float: ...

    @property
    def measurement_channels(self) -> tuple[str, ...]: ...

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
    """[Q; R] from the delayed signal z to (q, p), sharing Q's poles (Fig. 4.5a).

    Realised in the normalised variable p = s/ω_Q (coefficients of order one) and scaled back,
    A = ω_Q A_n, B = ω_Q B_n: a companion form in s itself has entries up to ω_Q⁶ ≈ 10²⁷ and
    its bilinear discretisation would be numerically singular.
    """
    wq = 2 * math.pi * params.q_cutoff_hz
    ratio = params.q_cutoff_hz / params.wt_cutoff_hz  # ω_Q/ω_T
    bq, aq = signal.butter(int(params.q_order), 1.0, btype="low", analog=True)  # Q(p), cut-off 1
    _, at = signal.butter(int(params.wt_order), 1.0, btype="low", analog=True)  # a_T(s/ω_T), monic-free
    at = np.asarray(at, dtype=float) / float(at[-1])  # W_T⁻¹ k_T⁻¹ = a_T(s/ω_T) / a_T(0)
    # a_T(s/ω_T) = a_T(p ω_Q/ω_T): scale the coefficient of p^i by ratio^i
    powers = np.arange(len(at) - 1, -1, -1)
    at_p = at * ratio**powers
    num_r = params.wt_gain * np.polymul(at_p, np.atleast_1d(bq))  # R = k_T a_T(s/ω_T) Q (4.10)
    n = len(aq)
    num = np.zeros((2, n))
    bq1 = np.atleast_1d(np.asarray(bq, dtype=float))
    num[0, n - len(bq1):] = bq1
    num[1, n - len(num_r):] = num_r
    a, b, c, d = signal.tf2ss(num, aq)
    return control.ss(wq * np.asarray(a), wq * np.asarray(b), c, d)


def filter_responses(
    params: RepetitiveParams, omega: NDArray[np.float64]
) -> tuple[NDArray[np.complex128], NDArray[np.complex128], NDArray[np.complex128]]:
    """(Q, R, W_T)(jω) from the normalised Butterworth polynomials (fast, well conditioned):
    Q = 1/a_Q(jω/ω_Q), W_T = k_T⁻¹/a_T(jω/ω_T), R = W_T⁻¹Q (4.10)."""
    _, aq = signal.butter(int(params.q_order), 1.0, btype="low", analog=True)
    _, at = signal.butter(int(params.wt_order), 1.0, btype="low", analog=True)
    w = np.asarray(omega, dtype=float)
    den_q = np.polyval(aq, 1j * w / (2 * math.pi * params.q_cutoff_hz)) / aq[-1]
    den_t = np.polyval(at, 1j * w / (2 * math.pi * params.wt_cutoff_hz)) / at[-1]
    q = 1.0 / den_q
    wt = 1.0 / (params.wt_gain * den_t)
    r = params.wt_gain * den_t * q
    return (np.asarray(q, dtype=np.complex128), np.asarray(r, dtype=np.complex128),
            np.asarray(wt, dtype=np.complex128))


def gamma_response(params: RepetitiveParams, omega: NDArray[np.float64]) -> NDArray[np.complex128]:
    """Γ(jω) of (4.6) with the exact continuous delay e^{-jωτ̃_p}."""
    q, r, _ = filter_responses(params, omega)
    delay = np.exp(-1j * omega * params.modified_delay_s)
    return np.asarray(r * delay / (1.0 - q * delay), dtype=np.complex128)


class RepetitiveControl:
    """The inner law plus the plug-in RC block on its error (4.7).

    `step` computes ē = r − y_m, p = Γ ē and returns inner.step(r + p, y). `measurement_channels`
    are the inner law's; `controller_lti()` is not offered (the internal model is a delay), use
    `gamma_response` / `nanopos_control.analysis_ch4` for frequency-domain analysis.

    Has a compiled form (`compiled_form`, `repetitive_step`) when the inner law's compiled form is
    the dense LTI step (PI, DI and every LinearControlLaw); None around any other law (e.g. PI²).
    """

    _compiled: tuple[CompiledForm, CompiledForm, slice] | None = None  # (form, inner form, inner block)
    _compiled_current = False  # the form's arrays hold the state (no Python-side change since store())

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
        self._build_prefilter()
        self.last_plug_in = 0.0  # p_k of the last step, m (added to the inner law's error)
        self.last_error = 0.0  # ē_k of the last step, m

    # -- parameters -----------------------------------------------------------------------------
    @property
    def params(self) -> RepetitiveParams:
        return self._params

    def _check_sampling(self, params: RepetitiveParams) -> None:
        nyquist = 0.5 * self.sample_rate_hz
        if params.q_cutoff_hz >= nyquist:
            raise ValueError(f"q_cutoff_hz {params.q_cutoff_hz} Hz must be below the Nyquist frequency {nyquist} Hz")

    def _build_filters(self) -> None:
        self._python_side_changed()
        dsys = control.c2d(q_r_state_space(self._params), 1.0 / self.sample_rate_hz, method="tustin")
        self._a = np.asarray(dsys.A, dtype=float)
        self._b = np.asarray(dsys.B, dtype=float)[:, 0]
        self._c = np.asarray(dsys.C, dtype=float)
        self._d = np.asarray(dsys.D, dtype=float)[:, 0]
        self._x = np.zeros(self._a.shape[0])

    def _build_prefilter(self) -> None:
        """Copy of the inner law's reference prefilter, discretised like the inner law (Tustin)."""
        self._python_side_changed()
        get = getattr(self.inner, "reference_prefilter", None)
        pre = get() if callable(get) else None
        if pre is None:
            self._pre = None
            return
        method = getattr(self.inner, "discretisation", "tustin")
        dsys = control.c2d(control.ss(pre), 1.0 / self.sample_rate_hz, method=method)
        self._pre = tuple(np.asarray(m, dtype=float) for m in (dsys.A, dsys.B[:, 0], dsys.C[0], dsys.D[0, 0]))
        self._pre_x = np.zeros(self._pre[0].shape[0])

    def refresh_inner(self) -> None:
        """Re-read the inner law's reference prefilter after its parameters changed."""
        self._build_prefilter()

    def set_params(self, new: RepetitiveParams) -> None:
        """Apply new parameters at a frame boundary. The buffer size (max_period_s) and the delay
        filter are structural; changing them raises ValueError. The buffered history is kept."""
        self._python_side_changed()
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
    def delay_line_capacity(self) -> int:
        """Samples the delay line holds (sized once from max_period_s)."""
        return int(self._line.capacity)

    def discrete_form(self) -> tuple[FractionalDelayLine, tuple[Any, Any, Any, Any], tuple[Any, ...] | None]:
        """What one step runs, for code generation (nanopos_control.export): the delay line, the
        discrete [Q; R] system (A, B, C, D; Tustin) and the reference prefilter (A, B, C, D) or None."""
        return self._line, (self._a, self._b, self._c, self._d), self._pre

    @property
    def delay_samples(self) -> float:
        """τ̃_p·f_s realised by the delay line."""
        return self._line.delay_samples

    # -- compiled form (nanopos_plant.compiled) ----------------------------------------------------
    def compiled_form(self, samples: int) -> CompiledForm | None:
        """The compiled face of `step`: the prefilter copy, the delay line, [Q; R] and the inner
        law's LTI step embedded in one pair of arrays (layout: `_RC_*` below, `repetitive_step`).

        None when the inner law has no compiled LTI form (its `compiled_form` missing, None, or a
        step other than `lti_step`, e.g. PI² (3.58)–(3.65) inside RC): the compiled step can only
        embed the dense LTI layout. `store()` hands back the delay line's history, the [Q; R] and
        prefilter states, `last_plug_in`, `last_error` and the inner law's state (through the
        inner form's own `store`).
        """
        inner = compiled_form(self.inner, samples)
        if inner is None or inner.step is not lti_step:
            return None
        kept = self._compiled
        if kept is not None and self._compiled_current and kept[1] is inner:
            # nothing ran on the Python side since the last store(): the arrays hold the state already
            # (building them anew copies the whole delay line and costs ~0.2 ms a frame)
            form, _, kept_inner = kept
            form.data[kept_inner] = inner.data  # the inner law's state as it is now
            return form
        n = int(self._a.shape[0])
        qr = np.concatenate([self._a.ravel(), self._b, self._c.ravel(), self._d, self._x, np.zeros(n)])
        if self._pre is not None:
            a, b, c, d = self._pre
            pre = lti_data(a, b.reshape(-1, 1), c, np.array([d]), self._pre_x)
            pre_index = lti_index(int(a.shape[0]), [W_R])
        else:
            pre, pre_index = np.zeros(0), np.zeros(0, dtype=np.int64)
        line_data, line_index = self._line.compiled_data(), self._line.compiled_index()
        blocks = [np.array([self.last_plug_in, self.last_error]), qr, pre, inner.data,
                  np.zeros(len(LAW_INPUTS)), line_data]
        offsets = np.cumsum([0] + [len(blk) for blk in blocks])
        iblocks = [pre_index, inner.index, line_index]
        ioffsets = _RC_HEADER + np.cumsum([0] + [len(blk) for blk in iblocks])
        header = np.zeros(_RC_HEADER, dtype=np.int64)
        header[_RC_NX], header[_RC_HAS_PRE] = n, int(self._pre is not None)
        header[_RC_DISP], header[_RC_NW] = w_index("displacement"), len(LAW_INPUTS)
        header[_RC_DQR], header[_RC_DPRE], header[_RC_DINNER] = offsets[1], offsets[2], offsets[3]
        header[_RC_DW], header[_RC_DLINE] = offsets[4], offsets[5]
        header[_RC_IPRE], header[_RC_IINNER], header[_RC_ILINE] = ioffsets[0], ioffsets[1], ioffsets[2]
        data = np.concatenate(blocks).astype(np.float64)
        index = np.concatenate([header, *iblocks]).astype(np.int64)
        inner_slice = slice(offsets[3], offsets[4])
        x_slice = slice(offsets[1] + n * n + n + 2 * n + 2, offsets[1] + n * n + n + 2 * n + 2 + n)
        pre_slice = (lti_state_slice(int(self._pre[0].shape[0]), 1, int(offsets[2]))
                     if self._pre is not None else None)
        line_slice, line_islice = slice(offsets[5], offsets[6]), slice(ioffsets[2], ioffsets[3])

        def store() -> None:
            self.last_plug_in, self.last_error = float(data[0]), float(data[1])
            self._x = data[x_slice].copy()
            if pre_slice is not None:
                self._pre_x = data[pre_slice].copy()
            self._line.store_compiled(data[line_slice], index[line_islice])
            inner.data[:] = data[inner_slice]
            inner.finish()
            self._compiled_current = True  # the Python objects and the arrays agree

        form = CompiledForm(repetitive_step, data, index, store)
        self._compiled = (form, inner, inner_slice)
        self._python_side_changed()
        return form

    def _python_side_changed(self) -> None:
        """A step, reset or parameter change on the Python side: the next compiled_form builds anew."""
        self._compiled_current = False

    # -- per sample ----------------------------------------------------------------------------
    def reset(self) -> None:
        self._python_side_changed()
        self._line.reset()
        self._x[:] = 0.0
        if self._pre is not None:
            self._pre_x[:] = 0.0
        self.last_plug_in = 0.0
        self.last_error = 0.0
        self.inner.reset()

    def error(self, reference: float, displacement: float) -> float:
        """ē_k = (prefilter r)_k − y_m,k, the inner law's error; advances the prefilter copy."""
        self._python_side_changed()
        if self._pre is None:
            return reference - displacement
        a, b, c, d = self._pre
        r_f = float(c @ self._pre_x) + float(d) * reference
        self._pre_x = a @ self._pre_x + b * reference
        return r_f - displacement

    def plug_in(self, error: float) -> float:
        """p_k = (Γ ē)_k for this sample's error ē_k (Fig. 4.5a); advances the RC state."""
        self._python_side_changed()
        z = self._line.read()  # e^{-τ̃_p s} v
        y = self._c @ self._x + self._d * z  # [q_k, p_k]
        self._x = self._a @ self._x + self._b * z
        q, p = float(y[0]), float(y[1])
        self._line.push(error + q)  # v_k = ē_k + Q z_k
        self.last_plug_in = p
        return p

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
        """u_a = inner law acting on ē + p, p = Γ ē (4.6), (4.7)."""
        e = self.error(reference.position, measurement.displacement)
        self.last_error = e
        p = self.plug_in(e)
        return self.inner.step(reference, dataclasses.replace(measurement, displacement=measurement.displacement - p))


# -- compiled form: header of RepetitiveControl.compiled_form's index (data: [p_k, ē_k, blocks…]) --
_RC_NX = 0  # order n of the discrete [Q; R]: data block [A (n×n), B (n), C (2×n), D (2), x (n), scratch (n)]
_RC_HAS_PRE = 1  # 1 when the reference prefilter copy runs (its `lti_data` block at _RC_DPRE)
_RC_DISP = 2  # column of y_m in w
_RC_NW = 3  # length of the w copy handed to the inner law
_RC_DQR, _RC_DPRE, _RC_DINNER, _RC_DW, _RC_DLINE = 4, 5, 6, 7, 8  # data offsets of the blocks
_RC_IPRE, _RC_IINNER, _RC_ILINE = 9, 10, 11  # index offsets of the prefilter, inner law and line
_RC_HEADER = 12


@njit(LAW_SIGNATURE, cache=True)
def repetitive_step(data: Any, index: Any, w: Any) -> float:
    """RepetitiveControl.step on the `compiled_form` layout: ē, p = Γ ē (Fig. 4.5a), then the inner
    law on w with y_m − p (4.7)."""
    disp = index[_RC_DISP]
    y_m = w[disp]
    if index[_RC_HAS_PRE] != 0:  # ē = W_a r − y_m (4.7)
        e = lti_output_update(data, index[_RC_DPRE], index, index[_RC_IPRE], w) - y_m
    else:
        e = w[W_R] - y_m
    data[1] = e
    # p_k = (Γ ē)_k: z_k = delayed v, [q_k; p_k] = C x + D z, x ← A x + B z, v_k = ē_k + q_k (4.6)
    dline, iline = index[_RC_DLINE], index[_RC_ILINE]
    z = delay_line_read(data, dline, index, iline)
    n = index[_RC_NX]
    pa = index[_RC_DQR]
    pb = pa + n * n
    pc = pb + n
    pd = pc + 2 * n
    px = pd + 2
    ps = px + n
    q = 0.0
    p = 0.0
    for j in range(n):
        q += data[pc + j] * data[px + j]
        p += data[pc + n + j] * data[px + j]
    q += data[pd] * z
    p += data[pd + 1] * z
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += data[pa + i * n + j] * data[px + j]
        data[ps + i] = acc + data[pb + i] * z
    for i in range(n):
        data[px + i] = data[ps + i]
    delay_line_push(data, dline, index, iline, e + q)
    data[0] = p
    # the inner law acts on ē + p: it reads y_m − p (a copy of w in data; no allocation)
    pw = index[_RC_DW]
    nw = min(index[_RC_NW], w.shape[0])
    for j in range(nw):
        data[pw + j] = w[j]
    wv = data[pw:pw + nw]
    wv[disp] = y_m - p
    return lti_output_update(data, index[_RC_DINNER], index, index[_RC_IINNER], wv)
