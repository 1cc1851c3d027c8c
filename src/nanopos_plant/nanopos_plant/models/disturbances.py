"""Injectable disturbances: the input disturbance d_u (V, added to u_a, (3.1)/(2.34)) and the
environmental output disturbance d_w (m, added to the displacement), as functions of the sample
index k.

Every disturbance is a pure function of k (random ones are built from a seed and the block
index), so a run is reproducible, frames can be generated ahead of the loop, and `reset()` only
exists for the common interface.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import scipy.signal
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@runtime_checkable
class Disturbance(Protocol):
    """A disturbance sequence d[k]."""

    def value(self, k: int) -> float: ...

    def reset(self) -> None: ...


@dataclass(frozen=True)
class ConstantDisturbance:
    """d[k] = level for k >= start."""

    level: float
    start: int = 0

    def value(self, k: int) -> float:
        return self.level if k >= self.start else 0.0

    def reset(self) -> None:
        return None


@dataclass(frozen=True)
class SinusoidalDisturbance:
    """d[k] = amplitude sin(2 pi f k / fs + phase), e.g. floor vibration or a tone on u_a."""

    amplitude: float
    frequency_hz: float
    sample_rate_hz: float
    phase: float = 0.0

    def validated(self) -> SinusoidalDisturbance:
        """Return self, or raise ValueError naming the bad field."""
        if not self.sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {self.sample_rate_hz!r}")
        if not 0 <= self.frequency_hz < self.sample_rate_hz / 2:
            raise ValueError(f"frequency_hz must be in [0, fs/2), got {self.frequency_hz!r}")
        return self

    def value(self, k: int) -> float:
        return self.amplitude * math.sin(2.0 * math.pi * self.frequency_hz * k / self.sample_rate_hz + self.phase)

    def reset(self) -> None:
        return None


class WhiteNoiseDisturbance:
    """Gaussian white noise with one-sided density `density` (unit/sqrt(Hz)) at sample rate fs,
    optionally low-pass filtered (Butterworth, per block with a warm-up so blocks join smoothly).

    Sample k comes from block k // 4096, drawn from SeedSequence(seed, spawn_key=(block,)), so
    the value depends only on (seed, k).
    """

    _BLOCK = 4096
    _WARMUP = 4096

    def __init__(
        self,
        density: float,
        sample_rate_hz: float,
        seed: int = 0,
        cutoff_hz: float | None = None,
        order: int = 2,
    ) -> None:
        if not density >= 0:
            raise ValueError(f"density must be >= 0, got {density!r}")
        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz!r}")
        if cutoff_hz is not None and not 0 < cutoff_hz < sample_rate_hz / 2:
            raise ValueError(f"cutoff_hz must be in (0, fs/2), got {cutoff_hz!r}")
        self.density = float(density)
        self.sample_rate_hz = float(sample_rate_hz)
        self.seed = int(seed)
        self.sigma = self.density * math.sqrt(0.5 * self.sample_rate_hz)  # one-sided S = 2 sigma^2/fs
        self._sos = (
            scipy.signal.butter(order, cutoff_hz, fs=sample_rate_hz, output="sos") if cutoff_hz is not None else None
        )
        self._cache_index = -1
        self._cache = np.zeros(0)

    def _raw(self, block: int) -> FloatArray:
        if block < 0:
            return np.zeros(self._BLOCK)
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(block,)))
        return rng.standard_normal(self._BLOCK) * self.sigma

    def _block(self, block: int) -> FloatArray:
        if block != self._cache_index:
            if self._sos is None:
                data = self._raw(block)
            else:
                # filter the previous block too so the filter state is (nearly) that of a long run
                n_pre = self._WARMUP // self._BLOCK
                raw = np.concatenate([self._raw(block - i) for i in range(n_pre, -1, -1)])
                data = scipy.signal.sosfilt(self._sos, raw)[-self._BLOCK:]
            self._cache, self._cache_index = data, block
        return self._cache

    def value(self, k: int) -> float:
        return float(self._block(k // self._BLOCK)[k % self._BLOCK])

    def frame(self, k0: int, n: int) -> FloatArray:
        """d[k0 : k0 + n] as an array."""
        return np.array([self.value(k) for k in range(k0, k0 + n)])

    def reset(self) -> None:
        return None


class ArrayDisturbance:
    """A recorded sequence, optionally repeated (periodic disturbance)."""

    def __init__(self, values: Sequence[float] | FloatArray, repeat: bool = False) -> None:
        self._values = np.asarray(values, dtype=float)
        if self._values.ndim != 1 or self._values.size == 0:
            raise ValueError("values must be a non-empty 1-D sequence")
        self.repeat = repeat

    def value(self, k: int) -> float:
        n = self._values.shape[0]
        if self.repeat:
            return float(self._values[k % n])
        return float(self._values[k]) if 0 <= k < n else 0.0

    def reset(self) -> None:
        return None


class SumDisturbance:
    """The sum of several disturbances."""

    def __init__(self, parts: Sequence[Disturbance]) -> None:
        self.parts = tuple(parts)

    def value(self, k: int) -> float:
        return float(sum(p.value(k) for p in self.parts))

    def reset(self) -> None:
        for p in self.parts:
            p.reset()
