"""Display decimation rules shared by the composed loop's display tap and the Foxglove bridge (no ROS).

- *stride*: the samples with k ≡ 0 (mod stride), stride = round(fs / display rate) — evenly
  spaced in simulated time, the same k in every signal of one axis;
- *budget*: a token bucket of `display_rate_hz` tokens per second of wall time; when the loop
  runs faster than real time, whole frames whose samples do not fit are left out, so what is
  shown are unbroken stretches of simulated time with gaps between them.
"""
from __future__ import annotations


def stride(sample_rate_hz: float, display_rate_hz: float) -> int:
    """Samples between two displayed ones: round(fs / display rate), at least 1."""
    if not sample_rate_hz > 0 or not display_rate_hz > 0:
        raise ValueError(f"sample_rate_hz ({sample_rate_hz}) and display_rate_hz ({display_rate_hz}) must be > 0")
    return max(1, round(sample_rate_hz / display_rate_hz))


def selected_offsets(first_sample: int, n: int, every: int) -> range:
    """Offsets i in [0, n) of a frame starting at k0 = first_sample with (k0 + i) % every == 0."""
    first = (-first_sample) % every
    return range(first, n, every)


class RateBudget:
    """Token bucket: `rate_hz` tokens per second of wall time, at most `burst` banked."""

    def __init__(self, rate_hz: float, burst: float) -> None:
        if not rate_hz > 0 or not burst > 0:
            raise ValueError(f"rate_hz ({rate_hz}) and burst ({burst}) must be > 0")
        self.rate_hz = float(rate_hz)
        self.burst = float(burst)
        self._tokens = float(burst)
        self._last: float | None = None

    def take(self, count: float, now: float) -> bool:
        """Spend `count` tokens at wall time `now` (s) if there are enough; False leaves them banked."""
        if self._last is not None:
            self._tokens = min(self.burst, self._tokens + (now - self._last) * self.rate_hz)
        self._last = now
        if count <= self._tokens:
            self._tokens -= count
            return True
        return False
