"""Pre-filters for the adaptive laws: W_p(s) of chapter 5 (5.3) and chapter 6 (6.6), the
anti-aliasing / reconstruction pair W_r(s) W_a(s) (6.2), and a discretised filter kernel.

The pre-filter concentrates the signal power fed to an adaptive law near the resonance, where
the parameter sensitivities of (5.1) peak (fig. 5.5, §5.2.2), and makes s² W_p(s) proper so
that z = ẅ can be formed without numerical differentiation (§5.3.1).

`DiscreteFilter` runs any proper continuous filter at the loop sample rate, one sample at a
time (`step`) or over an array (`filter`), with the same compiled kernel for both faces.
Discretisation: "zoh" is exact for a held (DAC) input; "foh" (triangle hold) is exact for a
piecewise-linear input and adds no half-sample lag to a sampled measurement.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numba
import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from nanopos_plant.compiled import ESTIMATOR_SIGNATURE, CompiledForm

DISCRETISATIONS = ("zoh", "foh", "tustin")


@dataclass(frozen=True)
class Chapter5PrefilterParams:
    """W_p(s) of (5.3): first-order high-pass × resonant second-order low-pass."""

    highpass_cutoff_hz: float = 100.0  # f_lc (5.3)
    resonance_hz: float = 450.0  # f_c ≈ (483 + 423)/2 Hz (5.3)
    damping: float = 0.1  # ζ of the resonant low-pass (5.3)

    def validated(self) -> Chapter5PrefilterParams:
        """Self, or ValueError naming the bad field."""
        if not self.highpass_cutoff_hz > 0:
            raise ValueError(f"highpass_cutoff_hz must be > 0, got {self.highpass_cutoff_hz} (5.3)")
        if not self.resonance_hz > 0:
            raise ValueError(f"resonance_hz must be > 0, got {self.resonance_hz} (5.3)")
        if not self.damping > 0:
            raise ValueError(f"damping must be > 0, got {self.damping} (5.3)")
        return self

    def transfer_function(self) -> control.TransferFunction:
        """W_p(s) = s/(s + ω_lc) · ω_c²/(s² + 2ζω_c s + ω_c²) (5.3).

        The thesis prints the middle coefficient as 2ζπf_c; we read ζ as the damping ratio the
        text states ("a damping ratio of ζ = 0.1"), i.e. 2ζω_c = 4ζπf_c.
        """
        p = self.validated()
        w_lc = 2 * math.pi * p.highpass_cutoff_hz
        w_c = 2 * math.pi * p.resonance_hz
        highpass = control.tf([1.0, 0.0], [1.0, w_lc])  # (5.3), first factor
        lowpass = control.tf([w_c**2], [1.0, 2 * p.damping * w_c, w_c**2])  # (5.3), second factor
        return highpass * lowpass


@dataclass(frozen=True)
class Chapter6PrefilterParams:
    """W_p(s) = W₁(s) + k₂ W₂(s) of (6.6): two Butterworth band-passes in parallel.

    W₁ passes [f₁ˡ, f₁ʰ] = [475, 900] Hz around the resonances; W₂ passes f_r ± 10 Hz around
    the fundamental of the reference, which restores the low-frequency gain b₀/a₀ (§6.4.2).
    The thesis does not print the band-pass order; `order` n gives each band-pass degree 2n
    and relative degree n, and must be ≥ 2 so that s² W_p(s) is proper (§6.4.2).
    """

    reference_frequency_hz: float  # f_r, fundamental of the reference (6.6)
    band1_hz: tuple[float, float] = (475.0, 900.0)  # [f₁ˡ, f₁ʰ] (6.6)
    band2_halfwidth_hz: float = 10.0  # W₂ passes [f_r − 10, f_r + 10] Hz (6.6)
    band2_gain: float = 0.01  # k₂ (6.6)
    order: int = 3  # Butterworth prototype order of each band-pass (relative degree)

    def validated(self) -> Chapter6PrefilterParams:
        """Self, or ValueError naming the bad field."""
        lo, hi = self.band1_hz
        if not 0 < lo < hi:
            raise ValueError(f"band1_hz must satisfy 0 < low < high, got {self.band1_hz} (6.6)")
        if not self.band2_halfwidth_hz > 0:
            raise ValueError(f"band2_halfwidth_hz must be > 0, got {self.band2_halfwidth_hz} (6.6)")
        if not self.reference_frequency_hz > self.band2_halfwidth_hz:
            raise ValueError(
                f"reference_frequency_hz must exceed band2_halfwidth_hz={self.band2_halfwidth_hz} so that "
                f"W2 has a positive lower edge, got {self.reference_frequency_hz} (6.6)"
            )
        if not self.band2_gain >= 0:
            raise ValueError(f"band2_gain must be >= 0, got {self.band2_gain} (6.6)")
        if int(self.order) != self.order or self.order < 2:
            raise ValueError(
                f"order must be an integer >= 2 so that s^2 W_p(s) is proper, got {self.order} (6.6)"
            )
        return self

    def transfer_function(self) -> control.TransferFunction:
        """W_p(s) = W₁(s) + k₂ W₂(s) (6.6)."""
        p = self.validated()
        w1 = butterworth_bandpass(p.band1_hz, p.order)
        f_r, dh = p.reference_frequency_hz, p.band2_halfwidth_hz
        if p.band2_gain == 0:
            return w1
        w2 = butterworth_bandpass((f_r - dh, f_r + dh), p.order)
        return control.minreal(w1 + p.band2_gain * w2, verbose=False)  # (6.6)


def butterworth_bandpass(band_hz: tuple[float, float], order: int) -> control.TransferFunction:
    """Analogue Butterworth band-pass with unity gain at the band centre (scipy.signal.butter)."""
    lo, hi = band_hz
    edges = [2 * math.pi * lo, 2 * math.pi * hi]
    num, den = scipy.signal.butter(int(order), edges, btype="bandpass", analog=True)
    return control.tf(num, den)


def butterworth_lowpass(cutoff_hz: float, order: int = 2) -> control.TransferFunction:
    """W_a(s) = W_r(s) = ω_c²/(s² + √2 ω_c s + ω_c²) for order 2 (6.2); any order via scipy."""
    if not cutoff_hz > 0:
        raise ValueError(f"cutoff_hz must be > 0, got {cutoff_hz} (6.2)")
    num, den = scipy.signal.butter(int(order), 2 * math.pi * cutoff_hz, btype="low", analog=True)
    return control.tf(num, den)


def signal_chain_filter(cutoff_hz: float, order: int = 2) -> control.TransferFunction:
    """W_r(s) W_a(s): reconstruction × anti-aliasing filter, identical Butterworths (6.2), fig. 5.4."""
    w = butterworth_lowpass(cutoff_hz, order)
    return w * w


def relative_degree(tf: control.TransferFunction) -> int:
    """deg(den) − deg(num) of a SISO transfer function (leading zeros stripped)."""
    num = np.trim_zeros(np.atleast_1d(np.asarray(tf.num[0][0], dtype=float)), "f")
    den = np.trim_zeros(np.atleast_1d(np.asarray(tf.den[0][0], dtype=float)), "f")
    return len(den) - len(num)


@numba.njit(cache=True)
def ss_step(
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    c: NDArray[np.float64],
    d: NDArray[np.float64],
    x: NDArray[np.float64],
    u: NDArray[np.float64],
    y: NDArray[np.float64],
) -> None:
    """One sample of x⁺ = A x + B u, y = C x + D u (x updated in place, y written).

    Explicit loops: for the few states of a pre-filter they beat BLAS calls by far."""
    n, m, p = a.shape[0], b.shape[1], c.shape[0]
    for i in range(p):
        acc = 0.0
        for j in range(n):
            acc += c[i, j] * x[j]
        for j in range(m):
            acc += d[i, j] * u[j]
        y[i] = acc
    xn = np.empty(n)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += a[i, j] * x[j]
        for j in range(m):
            acc += b[i, j] * u[j]
        xn[i] = acc
    x[:] = xn


@numba.njit(cache=True)
def ss_run(
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    c: NDArray[np.float64],
    d: NDArray[np.float64],
    x: NDArray[np.float64],
    u: NDArray[np.float64],
) -> NDArray[np.float64]:
    """ss_step over u[N, m] → y[N, p]; x is updated in place to the final state."""
    n = u.shape[0]
    y = np.empty((n, c.shape[0]))
    row = np.empty(c.shape[0])
    for k in range(n):
        ss_step(a, b, c, d, x, u[k], row)
        y[k] = row
    return y


# -- compiled form (nanopos_plant.compiled) ----------------------------------------------------------
# A filter is no estimator, but its compiled form has ESTIMATOR_SIGNATURE `code = step(data, index, w)`
# with w = the filter's inputs; the code is always 0 and the outputs are written into data:
#   DiscreteFilter form:  data = [y (p) | A (n×n) | B (n×m) | C (p×n) | D (p×m) | x (n) | scratch (n)],
#                         index = [n, m, p]; the outputs y_k at data[0:p].
def ss_layout(a: NDArray[np.float64], b: NDArray[np.float64], c: NDArray[np.float64], d: NDArray[np.float64],
              x: NDArray[np.float64]) -> NDArray[np.float64]:
    """[A | B | C | D | x | scratch] row-major: the layout `ss_layout_update` steps."""
    return np.concatenate([np.ravel(a), np.ravel(b), np.ravel(c), np.ravel(d), np.ravel(x),
                           np.zeros(a.shape[0])]).astype(np.float64)


def ss_layout_state(n: int, m: int, p: int, base: int = 0) -> slice:
    """Where x lies in `ss_layout` placed at data[base]."""
    start = base + n * n + n * m + p * n + p * m
    return slice(start, start + n)


@numba.njit(cache=True, inline="always")
def ss_layout_update(data: NDArray[np.float64], base: int, n: int, m: int, p: int, w: NDArray[np.float64],
                     w_off: int, out: int) -> None:
    """`ss_step` on the `ss_layout` at data[base:], u = w[w_off:w_off + m], y written to data[out:out + p];
    the same sums in the same order as `ss_step`, and no allocation."""
    pa = base
    pb = pa + n * n
    pc = pb + n * m
    pd = pc + p * n
    px = pd + p * m
    ps = px + n
    for i in range(p):
        acc = 0.0
        for j in range(n):
            acc += data[pc + i * n + j] * data[px + j]
        for j in range(m):
            acc += data[pd + i * m + j] * w[w_off + j]
        data[out + i] = acc
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += data[pa + i * n + j] * data[px + j]
        for j in range(m):
            acc += data[pb + i * m + j] * w[w_off + j]
        data[ps + i] = acc
    for i in range(n):
        data[px + i] = data[ps + i]


@numba.njit(ESTIMATOR_SIGNATURE, cache=True)
def filter_form_step(data: NDArray[np.float64], index: NDArray[np.int64], w: NDArray[np.float64]) -> int:
    """`DiscreteFilter.step` with w = its inputs: y_k into data[0:p] (layout above); returns 0."""
    p = index[2]
    ss_layout_update(data, p, index[0], index[1], p, w, 0, 0)
    return 0


class DiscreteFilter:
    """A proper continuous LTI filter discretised at `sample_rate_hz` (MIMO allowed).

    `step(u)` filters one sample, `filter(u)` an array of samples; both share the state and
    the compiled kernel, so splitting a record into frames gives the same numbers.
    """

    def __init__(
        self, system: control.LTI | control.StateSpace, sample_rate_hz: float, method: str = "zoh"
    ) -> None:
        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
        if method not in DISCRETISATIONS:
            raise ValueError(f"method must be one of {DISCRETISATIONS}, got {method!r}")
        sys = control.ss(system)
        c2d_method = "bilinear" if method == "tustin" else method
        dsys = control.sample_system(sys, 1.0 / sample_rate_hz, method=c2d_method)
        self.sample_rate_hz = float(sample_rate_hz)
        self.method = method
        self.a = np.ascontiguousarray(dsys.A, dtype=float)
        self.b = np.ascontiguousarray(dsys.B, dtype=float)
        self.c = np.ascontiguousarray(dsys.C, dtype=float)
        self.d = np.ascontiguousarray(dsys.D, dtype=float)
        self.ninputs, self.noutputs = self.b.shape[1], self.c.shape[0]
        self.state = np.zeros(self.a.shape[0])
        self._u = np.zeros(self.ninputs)
        self._y = np.zeros(self.noutputs)

    def reset(self) -> None:
        """Zero the filter state."""
        self.state[:] = 0.0

    def step(self, u: ArrayLike) -> NDArray[np.float64]:
        """Output at this sample for input u (scalar or length-ninputs); advances the state."""
        self._u[:] = np.asarray(u, dtype=float).reshape(self.ninputs)
        ss_step(self.a, self.b, self.c, self.d, self.state, self._u, self._y)
        return self._y.copy()

    def compiled_form(self, samples: int) -> CompiledForm:
        """`step` as a compiled form (`filter_form_step`, role "estimator" with code 0, w = the inputs):
        the outputs of each sample at data[0:noutputs]; `store()` hands the state back."""
        n, m, p = self.a.shape[0], self.ninputs, self.noutputs
        data = np.concatenate([self._y, ss_layout(self.a, self.b, self.c, self.d, self.state)]).astype(np.float64)
        where = ss_layout_state(n, m, p, p)

        def store() -> None:
            self.state = data[where].copy()
            self._y[:] = data[0:p]

        return CompiledForm(filter_form_step, data, np.array([n, m, p], dtype=np.int64), store, role="estimator")

    def filter(self, u: ArrayLike) -> NDArray[np.float64]:
        """Outputs [N, noutputs] for inputs [N] (SISO) or [N, ninputs]; advances the state."""
        arr = np.asarray(u, dtype=float)
        arr = np.ascontiguousarray(arr.reshape(arr.shape[0], self.ninputs))
        return ss_run(self.a, self.b, self.c, self.d, self.state, arr)
