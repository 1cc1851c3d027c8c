"""Display tap of the composed loop: a few hundred decimated samples per second for live viewers (no ROS).

A composed loop running as fast as possible steps some 20 000 frames per second; a viewer (the
Foxglove bridge) that subscribed to the frame topics would have every one of them delivered and
costs the loop about half its throughput. The loop therefore offers `/<axis>/display`
(nanopos_msgs/LoopDisplay) and `/<axis>/display/loop_statistics`, and `DisplayTap` decides, frame
by frame, what goes on them:

- nothing while nobody listens: the subscriber counts (`watchers`, an rcl call) are asked at most
  every `check_period_s` of wall time; in between an idle frame costs one comparison of the wall
  time the loop has read anyway;
- while `/<axis>/display` has a subscriber: the samples k ≡ 0 (mod round(fs / display_rate_hz)),
  at most `display_rate_hz` of them per second of wall time (a token bucket; whole frames are
  left out when the loop runs faster than real time — `nanopos_plant.decimation`, the rules of
  the bridge's own decimation), buffered and handed to `publish` as one `DisplayBatch` every
  `publish_period_s` of wall time;
- while `/<axis>/display/loop_statistics` has a subscriber: `publish_statistics` every
  `statistics_period_s` of wall time.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from nanopos_plant.decimation import RateBudget, selected_offsets, stride
from nanopos_plant.loop import LoopFrame

FloatArray = NDArray[np.float64]

# LoopDisplay field -> LoopFrame attribute (SI units: m, m/s, V, C).
DISPLAY_FIELDS: dict[str, str] = {
    "position": "r", "velocity": "rdot", "displacement": "displacement", "true_displacement": "true_displacement",
    "control_voltage": "u", "feedforward_voltage": "u_ff", "applied_voltage": "applied_voltage",
    "force_voltage": "force_voltage", "charge": "charge",
}
# Without a controller the loop has no actuation signal of its own (open loop).
ACTUATION_FIELDS = ("control_voltage", "feedforward_voltage")


@dataclass(frozen=True)
class DisplayBatch:
    """The displayed samples buffered since the last publication (one LoopDisplay message)."""

    sample_rate_hz: float  # fs, Hz
    sample: NDArray[np.uint64]  # k of each displayed sample
    columns: dict[str, FloatArray]  # LoopDisplay field -> values, each of len(sample)

    @property
    def n(self) -> int:
        """Number of displayed samples."""
        return int(self.sample.shape[0])


class DisplayTap:
    """Decimates a composed loop's frames for `/<axis>/display` while someone listens (module docstring)."""

    def __init__(self, display_rate_hz: float, watchers: Callable[[], tuple[int, int]],
                 publish: Callable[[DisplayBatch], None], publish_statistics: Callable[[], None],
                 fields: Mapping[str, str] | None = None, publish_period_s: float = 0.05,
                 statistics_period_s: float = 0.1, check_period_s: float = 0.5, burst_s: float = 0.5) -> None:
        for name, value in (("publish_period_s", publish_period_s), ("statistics_period_s", statistics_period_s),
                            ("check_period_s", check_period_s), ("burst_s", burst_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"DisplayTap: {name} must be > 0 s, got {value}")
        self.fields = dict(DISPLAY_FIELDS if fields is None else fields)
        unknown = set(self.fields.values()) - set(DISPLAY_FIELDS.values())
        if unknown:
            raise ValueError(f"DisplayTap: fields map to {sorted(unknown)}, not LoopFrame signals "
                             f"({sorted(DISPLAY_FIELDS.values())})")
        self.watchers = watchers
        self.publish = publish
        self.publish_statistics = publish_statistics
        self.publish_period_s = float(publish_period_s)
        self.statistics_period_s = float(statistics_period_s)
        self.check_period_s = float(check_period_s)
        self.burst_s = float(burst_s)
        self.display_rate_hz = display_rate_hz  # validated, builds the budget
        self.display_on = False
        self.statistics_on = False
        self.active = False  # display_on or statistics_on
        self.checks = 0  # watcher look-ups so far (each an rcl call in the loop)
        self.dropped_frames = 0  # frames with displayed samples left out by the wall-time budget
        self.published = 0  # DisplayBatches handed to `publish`
        self._next_check = -math.inf
        self._next_publish = 0.0
        self._next_statistics = 0.0
        self._ks: list[NDArray[np.uint64]] = []
        self._columns: dict[str, list[FloatArray]] = {name: [] for name in self.fields}
        self._fs = 0.0

    @property
    def display_rate_hz(self) -> float:
        """Displayed samples per second of wall time (and the stride's target rate), Hz."""
        return self._display_rate_hz

    @display_rate_hz.setter
    def display_rate_hz(self, value: float) -> None:
        value = float(value)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"DisplayTap: display_rate_hz must be > 0 Hz, got {value}")
        self._display_rate_hz = value
        self.budget = RateBudget(value, max(1.0, value * self.burst_s))

    def step(self, frame: LoopFrame, sample_rate_hz: float, now: float) -> None:
        """After each frame of the loop: `now` is the wall time (s, monotonic) the loop read anyway."""
        if now < self._next_check:
            if not self.active:
                return  # the idle path: one comparison
        else:
            self._check(now)
            if not self.active:
                return
        if self.display_on:
            self._select(frame, sample_rate_hz, now)
            if self._ks and now >= self._next_publish:
                self.flush()
                self._next_publish = now + self.publish_period_s
        if self.statistics_on and now >= self._next_statistics:
            self.publish_statistics()
            self._next_statistics = now + self.statistics_period_s

    def flush(self) -> None:
        """Hand the buffered samples to `publish` (nothing if none are buffered)."""
        if not self._ks:
            return
        sample = np.concatenate(self._ks)
        columns = {name: np.concatenate(parts) for name, parts in self._columns.items()}
        self._clear()
        self.published += 1
        self.publish(DisplayBatch(self._fs, sample, columns))

    def _check(self, now: float) -> None:
        self._next_check = now + self.check_period_s
        self.checks += 1
        display, statistics = self.watchers()
        if display > 0 and not self.display_on:
            self._next_publish = now + self.publish_period_s
        if display <= 0:
            self._clear()  # nobody is left to see them
        if statistics > 0 and not self.statistics_on:
            self._next_statistics = now
        self.display_on, self.statistics_on = display > 0, statistics > 0
        self.active = self.display_on or self.statistics_on

    def _select(self, frame: LoopFrame, sample_rate_hz: float, now: float) -> None:
        offsets = selected_offsets(frame.k0, frame.n, stride(sample_rate_hz, self._display_rate_hz))
        count = len(offsets)
        if count == 0:
            return
        if count > self.budget.burst:  # a frame longer than the burst: its first `burst` samples
            offsets = offsets[: int(self.budget.burst)]
            count = len(offsets)
        if not self.budget.take(count, now):
            self.dropped_frames += 1
            return
        index = np.fromiter(offsets, dtype=np.intp, count=count)
        if self._fs != sample_rate_hz:
            self.flush()  # one message holds one sample rate
            self._fs = float(sample_rate_hz)
        self._ks.append((index + frame.k0).astype(np.uint64))
        for name, attribute in self.fields.items():
            self._columns[name].append(np.asarray(getattr(frame, attribute), dtype=np.float64)[index])

    def _clear(self) -> None:
        self._ks = []
        for parts in self._columns.values():
            parts.clear()
