"""Fractional-delay lines for the internal model of repetitive control, thesis §4.3.1 and [132].

The plug-in repetitive controller (4.6) needs the delay e^{-τ̃_p s} with τ̃_p = τ_p − τ_δ, which is
in general not an integer number of sample periods (Table 4.4 gives τ_δ to 10 ns). The delay of
D = τ̃_p·f_s samples is split into an integer bulk delay M read from a circular buffer and a
fractional part realised by

- a Lagrange-interpolating FIR filter of order L (maximally flat delay, no internal state, so
  the delay can change from one sample to the next without a transient), or
- a Thiran all-pass IIR filter of order N (maximally flat group delay, unit magnitude; [132]
  and the remark after Table 4.4), whose recursive state settles within a few samples after a
  change.

The buffer keeps `capacity` past inputs; changing the delay only moves the read taps, so the
line's output is the correctly delayed history straight away.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

DELAY_FILTERS = ("lagrange", "thiran")


def lagrange_coefficients(delay: float, order: int) -> NDArray[np.float64]:
    """FIR taps h_0..h_L of the Lagrange interpolator for a delay of `delay` samples [132].

    h_n = Π_{k≠n} (D − k)/(n − k); exact for polynomials of degree ≤ L.
    """
    if order < 1:
        raise ValueError(f"order must be >= 1 for a Lagrange fractional delay, got {order}")
    n = np.arange(order + 1)
    taps = np.ones(order + 1)
    for k in range(order + 1):
        mask = n != k
        taps[mask] *= (delay - k) / (n[mask] - k)
    return taps


def thiran_coefficients(delay: float, order: int) -> NDArray[np.float64]:
    """Denominator a_0..a_N (a_0 = 1) of the Thiran all-pass z^{-N}A(z^{-1})/A(z) for `delay` samples.

    a_k = (−1)^k C(N, k) Π_{n=0}^{N} (D − N + n)/(D − N + k + n) [132]; stable for D > N − 1.
    """
    if order < 1:
        raise ValueError(f"order must be >= 1 for a Thiran fractional delay, got {order}")
    if not delay > order - 1:
        raise ValueError(f"Thiran all-pass of order {order} needs a delay > {order - 1} samples, got {delay}")
    a = np.empty(order + 1)
    for k in range(order + 1):
        prod = 1.0
        for i in range(order + 1):
            prod *= (delay - order + i) / (delay - order + k + i)
        a[k] = (-1) ** k * math.comb(order, k) * prod
    return a


class FractionalDelayLine:
    """A delay of a real number of samples, read before the current input is written.

    Use per sample: `y = line.read()` (the input of `delay_samples` samples ago, interpolated),
    then `line.push(x)`. Reading first lets the line sit inside a feedback loop (the RC
    internal model) without an algebraic loop, so the smallest delay is a little over one
    sample plus the interpolator's own centre.

    Compiled face (nanopos_plant.compiled): a law embeds `compiled_data()`/`compiled_index()` in its
    own arrays, calls `delay_line_read`/`delay_line_push` from its step and `store_compiled` after.
    """

    def __init__(
        self, capacity: int, delay_samples: float, method: str = "lagrange", order: int = 3
    ) -> None:
        if method not in DELAY_FILTERS:
            raise ValueError(f"delay filter method must be one of {DELAY_FILTERS}, got {method!r}")
        if order < 1:
            raise ValueError(f"delay filter order must be >= 1, got {order}")
        if capacity < order + 2:
            raise ValueError(f"delay line capacity must be >= {order + 2} samples, got {capacity}")
        self.method = method
        self.order = int(order)
        self.capacity = int(capacity)
        self._buf = np.zeros(self.capacity)
        self._head = 0  # index where the next input is written
        self._y_hist = np.zeros(self.order)  # Thiran: y_{k-1}, …, y_{k-N}
        self._pending: float | None = None
        self._bulk = 1
        self._taps = np.zeros(self.order + 1)
        self._den = np.ones(self.order + 1)
        self.delay_samples = 0.0
        self.set_delay(delay_samples)

    @property
    def bulk(self) -> int:
        """The whole-sample part of the delay the interpolator reads from."""
        return self._bulk

    @property
    def denominator(self) -> NDArray[np.float64]:
        """Thiran's all-pass denominator (1, a_1, …, a_N); ones for Lagrange. A copy."""
        return self._den.copy()

    @property
    def taps(self) -> NDArray[np.float64]:
        """The interpolator's coefficients (Lagrange FIR taps, or Thiran's denominator reversed), a copy."""
        return self._taps.copy()

    # -- limits -------------------------------------------------------------------------------
    def min_delay(self) -> float:
        """Smallest delay (samples) this line realises with its interpolator centred."""
        if self.method == "lagrange":
            return float((self.order - 1) // 2 + 1)
        return float(self.order) + 0.5

    def max_delay(self) -> float:
        """Largest delay (samples) the buffer holds with the interpolator centred."""
        if self.method == "lagrange":
            # taps reach offset M + L with M = floor(D) − (L − 1)//2; need M + L ≤ capacity
            return float(self.capacity - self.order + (self.order - 1) // 2) - 1e-9
        # Thiran: M = round(D − N), taps reach M + N
        return float(self.capacity - 0.5) - 1e-9

    def set_delay(self, delay_samples: float) -> None:
        """Change the delay; the buffered history is kept, so the output stays valid at once."""
        d = float(delay_samples)
        if not math.isfinite(d):
            raise ValueError(f"delay must be finite, got {delay_samples}")
        if d < self.min_delay():
            raise ValueError(
                f"delay of {d:.3f} samples is below the {self.min_delay():.1f} samples a "
                f"{self.method} line of order {self.order} needs"
            )
        if d > self.max_delay():
            raise ValueError(
                f"delay of {d:.3f} samples does not fit the buffer of {self.capacity} samples "
                f"(at most {self.max_delay():.3f})"
            )
        if self.method == "lagrange":
            bulk = math.floor(d) - (self.order - 1) // 2
            self._taps = lagrange_coefficients(d - bulk, self.order)
        else:
            bulk = max(1, round(d - self.order))
            self._den = thiran_coefficients(d - bulk, self.order)
            self._taps = self._den[::-1].copy()
        self._bulk = int(bulk)
        self.delay_samples = d
        self._pending = None

    def reset(self) -> None:
        """Clear the history (zero initial function)."""
        self._buf[:] = 0.0
        self._y_hist[:] = 0.0
        self._head = 0
        self._pending = None

    # -- per sample ---------------------------------------------------------------------------
    def _tap_values(self) -> NDArray[np.float64]:
        # offsets bulk … bulk + order behind the sample about to be written
        idx = (self._head - self._bulk - np.arange(self.order + 1)) % self.capacity
        return self._buf[idx]

    def read(self) -> float:
        """Output for the current sample: the input `delay_samples` ago (before this push)."""
        if self._pending is None:
            x = self._tap_values()
            y = float(self._taps @ x)
            if self.method == "thiran":
                y -= float(self._den[1:] @ self._y_hist)
            self._pending = y
        return self._pending

    def push(self, x: float) -> None:
        """Write the current input and move to the next sample."""
        y = self.read()
        if self.method == "thiran":
            self._y_hist[1:] = self._y_hist[:-1]
            self._y_hist[0] = y
        self._buf[self._head] = x
        self._head = (self._head + 1) % self.capacity
        self._pending = None

    # -- compiled form (nanopos_plant.compiled; a law embeds these layouts in its own arrays) ----------
    def compiled_data(self) -> NDArray[np.float64]:
        """data of `delay_line_read`/`delay_line_push`: [taps (L+1), denominator (L+1), Thiran's
        y_{k-1..k-L} (L), pending output (1), buffer (capacity)], a copy of the present state."""
        pending = 0.0 if self._pending is None else self._pending
        return np.concatenate([self._taps, self._den, self._y_hist, [pending], self._buf]).astype(np.float64)

    def compiled_index(self) -> NDArray[np.int64]:
        """index of the same: [capacity, head, bulk, order L, 1 for Thiran, a read is pending]."""
        return np.array([self.capacity, self._head, self._bulk, self.order, int(self.method == "thiran"),
                         int(self._pending is not None)], dtype=np.int64)

    def store_compiled(self, data: NDArray[np.float64], index: NDArray[np.int64]) -> None:
        """Take the state back from the `compiled_data`/`compiled_index` layouts (views of a law's
        arrays at the line's offsets) after compiled samples ran; the delay itself is unchanged."""
        n = self.order
        self._y_hist = np.array(data[2 * (n + 1):2 * (n + 1) + n], dtype=float)
        self._buf[:] = data[3 * n + 3:3 * n + 3 + self.capacity]
        self._head = int(index[1])
        self._pending = float(data[3 * n + 2]) if index[5] else None

    def frequency_response(self, omega_t: NDArray[np.float64]) -> NDArray[np.complex128]:
        """H(e^{jΩ}) of the line at normalised frequencies Ω = ω/f_s (rad/sample)."""
        z1 = np.exp(-1j * np.asarray(omega_t, dtype=float))
        k = np.arange(self.order + 1)
        num = (self._taps[None, :] * z1[:, None] ** k[None, :]).sum(axis=1)
        den = (self._den[None, :] * z1[:, None] ** k[None, :]).sum(axis=1) if self.method == "thiran" else 1.0
        return np.asarray(z1**self._bulk * num / den, dtype=np.complex128)


DELAY_LINE_INDEX_SIZE = 6  # len(FractionalDelayLine.compiled_index())


@njit(cache=True)
def delay_line_read(data: Any, base: int, index: Any, ibase: int) -> float:
    """FractionalDelayLine.read on the `compiled_data` layout at data[base:] and the
    `compiled_index` layout at index[ibase:]."""
    order = index[ibase + 3]
    ppend = base + 3 * order + 2
    if index[ibase + 5] != 0:
        return data[ppend]
    capacity, head, bulk = index[ibase], index[ibase + 1], index[ibase + 2]
    ptaps, pden, phist, pbuf = base, base + order + 1, base + 2 * (order + 1), ppend + 1
    y = 0.0
    for k in range(order + 1):  # taps at offsets bulk … bulk + L behind the sample about to be written
        y += data[ptaps + k] * data[pbuf + (head - bulk - k) % capacity]  # Python's %: wraps around
    if index[ibase + 4] != 0:  # Thiran: the all-pass's recursive part
        acc = 0.0
        for k in range(order):
            acc += data[pden + 1 + k] * data[phist + k]
        y -= acc
    data[ppend] = y
    index[ibase + 5] = 1
    return y


@njit(cache=True)
def delay_line_push(data: Any, base: int, index: Any, ibase: int, x: float) -> None:
    """FractionalDelayLine.push on the same layouts."""
    y = delay_line_read(data, base, index, ibase)
    order = index[ibase + 3]
    capacity, head = index[ibase], index[ibase + 1]
    phist = base + 2 * (order + 1)
    if index[ibase + 4] != 0:
        for k in range(order - 1, 0, -1):
            data[phist + k] = data[phist + k - 1]
        data[phist] = y
    data[base + 3 * order + 3 + head] = x
    index[ibase + 1] = (head + 1) % capacity
    index[ibase + 5] = 0
