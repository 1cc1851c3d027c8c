"""Reference trajectories r, rdot, rddot sampled at t_k = k / fs (SI units).

- `ModifiedTriangle`: the triangle wave of §2.11 with a smooth polynomial around the extrema,
  linear fraction h and a chosen number of derivatives (fig. 2.9).
- `Sinusoid`.
- `FilteredPiecewiseConstant` and its faces `FilteredPRBS` (§2.4.1: 38 750 samples, 40 Hz,
  ±5 µm, 2nd-order Butterworth at 10 Hz; §5.4.2: broadband 0–1 kHz for identification) and
  `FilteredSteps`: a held sequence through an analog Butterworth filter, with exact r, rdot,
  rddot from the filter's phase-variable state.
- `BandLimitedNoise`: seeded Gaussian noise low-passed to a band (identification).
- `Ramp`, `RasterScan`: two-axis raster, x a modified triangle, y a ramp or a staircase.

Every trajectory is a pure function of k: `frame(k0, n)` gives the arrays, `sample(k)` one
ReferenceSample.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal
from numpy.typing import NDArray

from nanopos_plant.models.disturbances import WhiteNoiseDisturbance
from nanopos_plant.models.samples import ReferenceSample

FloatArray = NDArray[np.float64]
Frame = tuple[FloatArray, FloatArray, FloatArray]


class Trajectory(ABC):
    """r[k], rdot[k], rddot[k] at t_k = k / sample_rate_hz."""

    sample_rate_hz: float

    @abstractmethod
    def frame(self, k0: int, n: int) -> Frame:
        """(r, rdot, rddot) for samples k0 .. k0 + n - 1 (m, m/s, m/s²)."""

    def sample(self, k: int) -> ReferenceSample:
        """The reference at sample k."""
        r, v, a = self.frame(k, 1)
        return ReferenceSample(float(r[0]), float(v[0]), float(a[0]))

    def times(self, k0: int, n: int) -> FloatArray:
        """t_k for the frame."""
        return (k0 + np.arange(n)) / self.sample_rate_hz


# a modified triangle tabulates at most this many periods / samples (3 x 8 bytes per sample)
_TABLE_PERIODS = 16
_TABLE_MAX = 200_000


def _check_fs(fs: float) -> None:
    if not fs > 0 or not math.isfinite(fs):
        raise ValueError(f"sample_rate_hz must be > 0 and finite, got {fs!r}")


# ------------------------------------------------------------------------------------------
# modified triangle, §2.11
# ------------------------------------------------------------------------------------------
class ModifiedTriangle(Trajectory):
    """Triangle wave of amplitude alpha with the extrema replaced by a polynomial (§2.11, fig. 2.9).

    The wave rises from `offset` at t = 0 with slope 4 alpha / tau_p. The segments with
    |r - offset| <= h alpha are exactly linear (h = lambda / alpha is the linear fraction,
    2 lambda the linear range of Table 4.5); around each extremum the interval [t1, t2] =
    tau_p/4 [h, 2 - h] is a polynomial of order n_p = 2 n_d - 2 that matches the value and the
    first n_d - 1 derivatives of the lines, so r is n_d times differentiable and only the n_d-th
    derivative jumps. (The thesis prints [t1, t2] = tau_p/4 [1 - h, 1 + h], which is this
    interval when h counts the replaced fraction; §2.4.1 replaces 10 % and fig. 2.5 shows
    "5.0 µm amplitude (4.5 µm linear range)", i.e. linear fraction 0.9.)
    """

    def __init__(
        self,
        amplitude: float,
        frequency_hz: float,
        sample_rate_hz: float,
        linear_fraction: float = 0.9,
        derivatives: int = 2,
        offset: float = 0.0,
        delay_s: float = 0.0,
    ) -> None:
        _check_fs(sample_rate_hz)
        if not amplitude > 0:
            raise ValueError(f"amplitude must be > 0 m, got {amplitude!r} (§2.11 alpha)")
        if not frequency_hz > 0:
            raise ValueError(f"frequency_hz must be > 0, got {frequency_hz!r} (§2.11 1/tau_p)")
        if not 0 <= linear_fraction <= 1:
            raise ValueError(f"linear_fraction must be in [0, 1], got {linear_fraction!r} (§2.11 h)")
        if not isinstance(derivatives, int) or not 1 <= derivatives <= 6:
            raise ValueError(f"derivatives must be an integer in [1, 6], got {derivatives!r} (§2.11 n_d)")
        self.amplitude = float(amplitude)
        self.frequency_hz = float(frequency_hz)
        self.sample_rate_hz = float(sample_rate_hz)
        self.linear_fraction = float(linear_fraction)
        self.derivatives = derivatives
        self.offset = float(offset)
        self.delay_s = float(delay_s)
        tau = 1.0 / self.frequency_hz
        self.period = tau
        self.slope = 4.0 * self.amplitude / tau  # 4 alpha / tau_p
        self.t1 = tau / 4.0 * self.linear_fraction
        self.t2 = tau / 4.0 * (2.0 - self.linear_fraction)
        self._poly = self._fit_polynomial()
        # the polynomial piece and its two derivatives, highest power first, derived once (Horner)
        if self._poly is not None:
            self._pieces: tuple[FloatArray, FloatArray, FloatArray] | None = tuple(  # type: ignore[assignment]
                np.array(p.coef[::-1], dtype=float) for p in (self._poly, self._poly.deriv(1), self._poly.deriv(2)))
        else:
            self._pieces = None
        self._table_len = self._table_length()
        self._table: FloatArray | None = None  # (3, table_len), built at the first frame

    @classmethod
    def from_linear_range(
        cls, linear_amplitude: float, linear_fraction: float, frequency_hz: float, sample_rate_hz: float,
        derivatives: int = 2, offset: float = 0.0,
    ) -> ModifiedTriangle:
        """The triangle whose linear segments span ±lambda (Table 4.5's 2 lambda)."""
        if not 0 < linear_fraction <= 1:
            raise ValueError(f"linear_fraction must be in (0, 1], got {linear_fraction!r} (§2.11 h)")
        return cls(linear_amplitude / linear_fraction, frequency_hz, sample_rate_hz, linear_fraction,
                   derivatives, offset)

    @property
    def linear_amplitude(self) -> float:
        """lambda = h alpha, m."""
        return self.linear_fraction * self.amplitude

    def _fit_polynomial(self) -> np.polynomial.Polynomial | None:
        """P(x), x = t - tau_p/4, matching the lines at t1 (derivatives 0..n_d-1) and t2 (1..n_d-1)."""
        if self.t2 - self.t1 <= 0.0:
            return None
        nd = self.derivatives
        n_coef = 2 * nd - 1  # n_p + 1 with n_p = 2 n_d - 2
        half = (self.t2 - self.t1) / 2.0  # x in [-half, half]
        # work in xi = x / half for conditioning; line derivatives scale by half^j
        rows, rhs = [], []

        def deriv_row(xi: float, j: int) -> list[float]:
            row = []
            for p in range(n_coef):
                if p < j:
                    row.append(0.0)
                else:
                    row.append(math.perm(p, j) * xi ** (p - j))
            return row

        line_value_t1 = self.slope * self.t1
        for j in range(nd):  # at t1: value and derivatives 1..nd-1 of the rising line
            rows.append(deriv_row(-1.0, j))
            target = line_value_t1 if j == 0 else (self.slope if j == 1 else 0.0)
            rhs.append(target * half**j)
        for j in range(1, nd):  # at t2: derivatives of the falling line
            rows.append(deriv_row(1.0, j))
            rhs.append((-self.slope if j == 1 else 0.0) * half**j)
        coef_xi = np.linalg.solve(np.array(rows), np.array(rhs))
        coef_x = coef_xi / half ** np.arange(n_coef)
        return np.polynomial.Polynomial(coef_x)

    def _table_length(self) -> int:
        """Samples in the shortest whole number of periods (at most _TABLE_PERIODS) that is a whole
        number of samples, when that is at most _TABLE_MAX samples; 0 when there is none."""
        spp = self.sample_rate_hz / self.frequency_hz  # samples per period tau_p fs
        for m in range(1, _TABLE_PERIODS + 1):
            total = m * spp
            length = round(total)
            if length > _TABLE_MAX:
                return 0
            if length > 0 and abs(total - length) <= 8.0 * np.finfo(float).eps * length:
                return int(length)
        return 0

    def evaluate(self, t: FloatArray) -> Frame:
        """(r, rdot, rddot) at times t (s)."""
        tau = self.period
        tt = np.mod(np.asarray(t, dtype=float) - self.delay_s, tau)
        second = tt >= tau / 2.0  # the falling half: r = offset - r(t - tau_p/2)
        th = np.where(second, tt - tau / 2.0, tt)
        sign = np.where(second, -1.0, 1.0)
        rising = th < self.t1
        falling = th > self.t2
        r = np.where(rising, self.slope * th, 2.0 * self.amplitude - self.slope * th)
        v = np.where(rising, self.slope, -self.slope)
        a = np.zeros_like(th)
        middle = ~(rising | falling)
        if np.any(middle):
            if self._pieces is not None:
                x = th[middle] - tau / 4.0
                p0, p1, p2 = self._pieces
                r[middle] = np.polyval(p0, x)  # the same Horner sums as Polynomial.__call__
                v[middle] = np.polyval(p1, x)
                a[middle] = np.polyval(p2, x)
            else:  # h = 1: the apex itself
                r[middle] = self.amplitude
                v[middle] = 0.0
        r *= sign
        r += self.offset
        v *= sign
        a *= sign
        return r, v, a

    def frame(self, k0: int, n: int) -> Frame:
        """(r, rdot, rddot) for samples k0 .. k0 + n - 1.

        When a whole number of periods is a whole number of samples (`_table_length`), the values
        come from a table of those periods evaluated once at t_j = j / fs (`evaluate`), indexed by
        k mod the table length: the same numbers as `evaluate(times(k0, n))` up to the rounding
        of t_k mod tau_p there (about eps * t_k) — except that a sample lying exactly on a knot
        t1, t2 may take the other side's value of the n_d-th derivative, which jumps there."""
        length = self._table_len
        if length == 0:
            return self.evaluate(self.times(k0, n))
        table = self._table
        if table is None:
            table = self._table = np.vstack(self.evaluate(self.times(0, length)))
        i0 = int(k0) % length
        if i0 + n <= length:
            block = table[:, i0:i0 + n].copy()
        else:
            block = table[:, (i0 + np.arange(n)) % length]
        return block[0], block[1], block[2]


# ------------------------------------------------------------------------------------------
# sinusoid
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _SinusoidParams:
    amplitude: float
    frequency_hz: float
    phase: float
    offset: float


class Sinusoid(Trajectory):
    """r = A sin(2 pi f t + phase) + offset (e.g. fig. 2.8: 30 V at 150 / 178.3 Hz)."""

    def __init__(self, amplitude: float, frequency_hz: float, sample_rate_hz: float, phase: float = 0.0,
                 offset: float = 0.0) -> None:
        _check_fs(sample_rate_hz)
        if not frequency_hz >= 0 or not frequency_hz < sample_rate_hz / 2:
            raise ValueError(f"frequency_hz must be in [0, fs/2), got {frequency_hz!r}")
        self.params = _SinusoidParams(float(amplitude), float(frequency_hz), float(phase), float(offset))
        self.sample_rate_hz = float(sample_rate_hz)

    def frame(self, k0: int, n: int) -> Frame:
        p = self.params
        w = 2.0 * math.pi * p.frequency_hz
        arg = w * self.times(k0, n) + p.phase
        s, c = np.sin(arg), np.cos(arg)
        return p.offset + p.amplitude * s, p.amplitude * w * c, -p.amplitude * w * w * s


# ------------------------------------------------------------------------------------------
# held sequences through an analog filter: PRBS, steps
# ------------------------------------------------------------------------------------------
# primitive polynomials x^n + x^tap + 1 (maximal length 2^n - 1)
_LFSR_TAPS = {2: 1, 3: 1, 4: 1, 5: 3, 6: 1, 7: 1, 9: 5, 10: 3, 11: 2, 15: 1, 17: 3, 18: 7, 20: 3}


def prbs_bits(n_bits: int, state: int = 1) -> NDArray[np.int8]:
    """One period (2^n - 1 values, each ±1) of a maximal-length LFSR sequence (x^n + x^m + 1)."""
    if n_bits not in _LFSR_TAPS:
        raise ValueError(f"n_bits must be one of {sorted(_LFSR_TAPS)}, got {n_bits!r}")
    if not 0 < state < 2**n_bits:
        raise ValueError(f"state must be in [1, 2^{n_bits} - 1], got {state!r}")
    tap = _LFSR_TAPS[n_bits]
    length = 2**n_bits - 1
    out = np.empty(length, dtype=np.int8)
    reg = state
    for i in range(length):
        bit = ((reg >> (n_bits - 1)) ^ (reg >> (tap - 1))) & 1
        out[i] = 1 if (reg & 1) else -1
        reg = ((reg << 1) | bit) & (2**n_bits - 1)
    return out


class FilteredPiecewiseConstant(Trajectory):
    """A sequence of levels, each held `samples_per_level` samples, through W(s) = Butterworth.

    With `periodic=True` the sequence repeats and the filter starts in its periodic steady state
    (a repeated PRBS is periodic, §2.4.1); otherwise it starts at rest at level 0 and holds the
    last level. r, rdot, rddot are exact: the filter is realised in phase-variable form and
    integrated exactly over each held level. Without a filter r is the held sequence and its
    derivatives are zero.
    """

    def __init__(
        self,
        levels: Sequence[float] | FloatArray,
        samples_per_level: int,
        sample_rate_hz: float,
        filter_cutoff_hz: float | None = None,
        filter_order: int = 2,
        periodic: bool = True,
    ) -> None:
        _check_fs(sample_rate_hz)
        lv = np.asarray(levels, dtype=float)
        if lv.ndim != 1 or lv.size == 0:
            raise ValueError("levels must be a non-empty 1-D sequence")
        if not isinstance(samples_per_level, int) or samples_per_level < 1:
            raise ValueError(f"samples_per_level must be an integer >= 1, got {samples_per_level!r}")
        if filter_cutoff_hz is not None and not 0 < filter_cutoff_hz < sample_rate_hz / 2:
            raise ValueError(f"filter_cutoff_hz must be in (0, fs/2), got {filter_cutoff_hz!r}")
        if not isinstance(filter_order, int) or not 1 <= filter_order <= 8:
            raise ValueError(f"filter_order must be an integer in [1, 8], got {filter_order!r}")
        self.levels = lv
        self.samples_per_level = samples_per_level
        self.sample_rate_hz = float(sample_rate_hz)
        self.filter_cutoff_hz = filter_cutoff_hz
        self.filter_order = filter_order
        self.periodic = periodic
        self.length = lv.size * samples_per_level  # samples in one period
        if filter_cutoff_hz is not None:
            self._prepare_filter()

    def _prepare_filter(self) -> None:
        assert self.filter_cutoff_hz is not None
        n = self.filter_order
        wc = 2.0 * math.pi * self.filter_cutoff_hz
        _, den = scipy.signal.butter(n, wc, analog=True)
        den = np.asarray(den, float) / den[0]  # s^n + a_{n-1} s^{n-1} + ... + a0
        a_coef = den[::-1][:n]  # a0 .. a_{n-1}
        self._a0 = float(a_coef[0])  # numerator = a0 (unit DC gain)
        comp = np.zeros((n, n))
        comp[:-1, 1:] = np.eye(n - 1)
        comp[-1, :] = -a_coef
        b = np.zeros(n)
        b[-1] = 1.0
        self._comp, self._a_coef = comp, a_coef
        dt = 1.0 / self.sample_rate_hz
        m = self.samples_per_level
        # Phi_j = exp(A j dt), j = 0..m-1, and the state after a whole level
        step = scipy.linalg.expm(comp * dt)
        phis = np.empty((m + 1, n, n))
        phis[0] = np.eye(n)
        for j in range(1, m + 1):
            phis[j] = step @ phis[j - 1]
        self._phis = phis
        # z_ss for level u: A z + b u = 0 -> z = [u / a0, 0, ...]
        self._zss_unit = -np.linalg.solve(comp, b)
        # level-start states
        n_lv = self.levels.size
        starts = np.zeros((n_lv, n))
        z = np.zeros(n)
        phi_level = phis[m]
        if self.periodic:
            # z_{i+1} = Phi (z_i - zss_i) + zss_i; solve for the periodic start
            g = np.zeros(n)
            for u in self.levels:
                zss = self._zss_unit * u
                g = phi_level @ (g - zss) + zss
            total = np.linalg.matrix_power(phi_level, n_lv)
            z = np.linalg.solve(np.eye(n) - total, g)
        for i, u in enumerate(self.levels):
            starts[i] = z
            zss = self._zss_unit * u
            z = phi_level @ (z - zss) + zss
        self._starts = starts
        self._end_state = z

    def _level_index(self, k: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        if self.periodic:
            kk = np.mod(k, self.length)
            return kk // self.samples_per_level, kk % self.samples_per_level, np.zeros(k.shape, bool)
        before = k < 0
        after = k >= self.length
        kk = np.clip(k, 0, self.length - 1)
        return kk // self.samples_per_level, kk % self.samples_per_level, before | after

    def frame(self, k0: int, n: int) -> Frame:
        k = k0 + np.arange(n, dtype=np.int64)
        idx, j, outside = self._level_index(k)
        if self.filter_cutoff_hz is None:
            r = self.levels[idx].copy()
            if not self.periodic:
                r[k < 0] = 0.0
                r[k >= self.length] = self.levels[-1]
            return r, np.zeros(n), np.zeros(n)
        u = self.levels[idx]
        z0 = self._starts[idx]
        zss = self._zss_unit[None, :] * u[:, None]
        if not self.periodic and np.any(outside):
            pre = k < 0
            z0[pre] = 0.0
            zss[pre] = 0.0
            j = j.copy()
            j[pre] = 0
            post = k >= self.length
            if np.any(post):
                # hold the last level: continue from the end state
                jp = k[post] - self.length
                u_last = self.levels[-1]
                z_end = self._end_state
                zss_last = self._zss_unit * u_last
                m = self.samples_per_level
                zs = np.empty((jp.size, self.filter_order))
                quot, rem = jp // m, jp % m
                for q in np.unique(quot):
                    sel = quot == q
                    base = np.linalg.matrix_power(self._phis[m], int(q)) @ (z_end - zss_last)
                    zs[sel] = self._phis[rem[sel]] @ base + zss_last
                z_all = np.einsum("kij,kj->ki", self._phis[j], z0 - zss) + zss
                z_all[post] = zs
                u = u.copy()
                u[post] = u_last
                return self._outputs(z_all, u)
        z_all = np.einsum("kij,kj->ki", self._phis[j], z0 - zss) + zss
        return self._outputs(z_all, u)

    def _outputs(self, z: FloatArray, u: FloatArray) -> Frame:
        a0 = self._a0
        n = self.filter_order
        r = a0 * z[:, 0]
        v = a0 * z[:, 1] if n >= 2 else a0 * (u - z[:, 0] * self._a_coef[0])
        if n >= 3:
            acc = a0 * z[:, 2]
        elif n == 2:
            acc = a0 * (u - z @ self._a_coef)  # z'' = u - a0 z - a1 z'
        else:
            acc = -self._a_coef[0] * v  # first order: rddot = -a0 rdot
        return r, v, acc


class FilteredPRBS(FilteredPiecewiseConstant):
    """A maximal-length PRBS of ±amplitude with bit rate f_b, optionally Butterworth-filtered."""

    def __init__(
        self,
        amplitude: float,
        bit_rate_hz: float,
        n_bits: int,
        sample_rate_hz: float,
        filter_cutoff_hz: float | None = None,
        filter_order: int = 2,
        state: int = 1,
        offset: float = 0.0,
    ) -> None:
        _check_fs(sample_rate_hz)
        spb = sample_rate_hz / bit_rate_hz
        if not bit_rate_hz > 0 or abs(spb - round(spb)) > 1e-9 * spb:
            raise ValueError(
                f"bit_rate_hz must divide sample_rate_hz into a whole number of samples, got {bit_rate_hz!r}"
            )
        bits = prbs_bits(n_bits, state).astype(float)
        self.amplitude = float(amplitude)
        self.bit_rate_hz = float(bit_rate_hz)
        self.n_bits = n_bits
        super().__init__(offset + amplitude * bits, int(round(spb)), sample_rate_hz, filter_cutoff_hz,
                         filter_order, periodic=True)

    @classmethod
    def thesis_2_4_1(cls, sample_rate_hz: float = 50e3) -> FilteredPRBS:
        """§2.4.1: 38 750 samples at 50 kHz (31 bits of a 5-bit LFSR at 40 Hz), ±5 µm, 2nd-order
        Butterworth low-pass at 10 Hz."""
        return cls(amplitude=5e-6, bit_rate_hz=40.0, n_bits=5, sample_rate_hz=sample_rate_hz,
                   filter_cutoff_hz=10.0, filter_order=2)

    @classmethod
    def broadband(cls, amplitude: float, sample_rate_hz: float, bandwidth_hz: float = 1e3,
                  n_bits: int = 11) -> FilteredPRBS:
        """Identification PRBS with its power in 0..bandwidth_hz (§5.4.2: 0–1 kHz, 1 V): bit rate
        = bandwidth, unfiltered."""
        return cls(amplitude=amplitude, bit_rate_hz=bandwidth_hz, n_bits=n_bits, sample_rate_hz=sample_rate_hz)


class FilteredSteps(FilteredPiecewiseConstant):
    """Steps between `levels`, each held `dwell_s`, through a Butterworth filter (C^0 for (2.1))."""

    def __init__(self, levels: Sequence[float], dwell_s: float, sample_rate_hz: float, filter_cutoff_hz: float,
                 filter_order: int = 2, periodic: bool = False) -> None:
        _check_fs(sample_rate_hz)
        if not dwell_s > 0:
            raise ValueError(f"dwell_s must be > 0, got {dwell_s!r}")
        super().__init__(levels, max(1, int(round(dwell_s * sample_rate_hz))), sample_rate_hz,
                         filter_cutoff_hz, filter_order, periodic)


class BandLimitedNoise(Trajectory):
    """Seeded Gaussian noise, rms `rms` inside 0..bandwidth_hz (Butterworth), for identification."""

    def __init__(self, rms: float, bandwidth_hz: float, sample_rate_hz: float, seed: int = 0,
                 order: int = 4) -> None:
        _check_fs(sample_rate_hz)
        if not rms >= 0:
            raise ValueError(f"rms must be >= 0, got {rms!r}")
        self.sample_rate_hz = float(sample_rate_hz)
        # white density giving `rms` after an ideal low-pass of width bandwidth_hz
        density = rms / math.sqrt(bandwidth_hz)
        self._noise = WhiteNoiseDisturbance(density, sample_rate_hz, seed, cutoff_hz=bandwidth_hz, order=order)

    def frame(self, k0: int, n: int) -> Frame:
        return self._noise.frame(k0, n), np.zeros(n), np.zeros(n)


# ------------------------------------------------------------------------------------------
# two-axis raster
# ------------------------------------------------------------------------------------------
class Ramp(Trajectory):
    """r rises linearly from `start` to `stop` over `duration_s`, then (periodic) jumps back."""

    def __init__(self, start: float, stop: float, duration_s: float, sample_rate_hz: float,
                 periodic: bool = True) -> None:
        _check_fs(sample_rate_hz)
        if not duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {duration_s!r}")
        self.start, self.stop, self.duration_s = float(start), float(stop), float(duration_s)
        self.sample_rate_hz = float(sample_rate_hz)
        self.periodic = periodic

    def frame(self, k0: int, n: int) -> Frame:
        t = self.times(k0, n)
        tt = np.mod(t, self.duration_s) if self.periodic else np.clip(t, 0.0, self.duration_s)
        rate = (self.stop - self.start) / self.duration_s
        r = self.start + rate * tt
        inside = (t >= 0) & (self.periodic | (t <= self.duration_s))
        return r, np.where(inside, rate, 0.0), np.zeros(n)


class RasterScan:
    """Two-axis raster: x a modified triangle (§2.11), y a ramp or a (filtered) staircase.

    `x` and `y` are Trajectory objects at the same sample rate, one per axis loop. With
    `y_mode="staircase"` y steps by one line pitch every half x-period (each scan line),
    smoothed by a Butterworth filter at `y_filter_cutoff_hz`.
    """

    def __init__(
        self,
        x_amplitude: float,
        line_rate_hz: float,
        y_range: float,
        n_lines: int,
        sample_rate_hz: float,
        linear_fraction: float = 0.9,
        derivatives: int = 2,
        y_mode: str = "ramp",
        y_filter_cutoff_hz: float | None = None,
    ) -> None:
        _check_fs(sample_rate_hz)
        if not isinstance(n_lines, int) or n_lines < 1:
            raise ValueError(f"n_lines must be an integer >= 1, got {n_lines!r}")
        self.x = ModifiedTriangle(x_amplitude, line_rate_hz, sample_rate_hz, linear_fraction, derivatives)
        half_period = 0.5 / line_rate_hz
        duration = n_lines * half_period
        y0 = -0.5 * y_range
        if y_mode == "ramp":
            self.y: Trajectory = Ramp(y0, y0 + y_range, duration, sample_rate_hz)
        elif y_mode == "staircase":
            pitch = y_range / max(n_lines - 1, 1)
            levels = np.asarray(y0 + pitch * np.arange(n_lines), dtype=float)
            spl = int(round(half_period * sample_rate_hz))
            cutoff = y_filter_cutoff_hz if y_filter_cutoff_hz is not None else 4.0 * line_rate_hz
            self.y = FilteredPiecewiseConstant(levels, spl, sample_rate_hz, cutoff, 2, periodic=True)
        else:
            raise ValueError(f"y_mode must be 'ramp' or 'staircase', got {y_mode!r}")
        self.sample_rate_hz = float(sample_rate_hz)
        self.frame_samples = int(round(duration * sample_rate_hz))

    def frame(self, k0: int, n: int) -> tuple[Frame, Frame]:
        """((x, xdot, xddot), (y, ydot, yddot))."""
        return self.x.frame(k0, n), self.y.frame(k0, n)
