"""Display decimation for the Foxglove bridge (no ROS here).

The loop publishes frames of N consecutive samples at fs (100 kHz for chapter 3); a browser
plot wants a few hundred points per second per signal. Two rules decide what is shown (they live
in `nanopos_plant.decimation`, shared with the composed loop's display tap,
`nanopos_bringup.display`):

- *stride*: from every frame, the samples with k ≡ 0 (mod stride), stride = round(fs / display
  rate) — evenly spaced in simulated time, the same k in every signal of one axis, so r, y, e
  and u of one displayed sample belong together;
- *budget*: when the loop runs faster than real time, the stride alone would give more than
  `display_rate_hz` samples per wall second; a token bucket then drops whole frames, so what
  is shown are unbroken stretches of simulated time with gaps between them.

`LoopJoiner` collects the selected samples of the reference, measurement and actuation frames
of one axis (they arrive on three topics, in any order) and hands out one record per displayed
sample {t, k, r, y, error, u, …} once every expected topic has delivered its part for a frame.
`display_records` makes the same records from a composed loop's /<axis>/display message, whose
samples the loop has already selected by the same rules (nanopos_bringup.display).
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nanopos_plant.decimation import RateBudget, selected_offsets, stride

__all__ = ["DISPLAY_FIELDS", "LOOP_FIELDS", "LoopJoiner", "RateBudget", "display_records", "loop_records",
           "selected_offsets", "stride"]

FloatArray = NDArray[np.float64]
_UM = 1e6  # m → µm, for the display-only *_um fields (Foxglove plots do not rescale)


# The parts of a displayed loop sample: topic key -> {record field: message field}.
LOOP_FIELDS: dict[str, dict[str, str]] = {
    "reference": {"r": "position", "rdot": "velocity"},
    "measurement": {"y": "displacement", "w": "true_displacement", "force_voltage": "force_voltage",
                    "charge": "charge", "applied_voltage": "applied_voltage"},
    "actuation": {"u": "control_voltage", "u_ff": "feedforward_voltage"},
}


# A composed loop's /<axis>/display message (LoopDisplay) has the frame fields' names:
# record field -> LoopDisplay field.
DISPLAY_FIELDS: dict[str, str] = {record: name for part in LOOP_FIELDS.values() for record, name in part.items()}


def loop_records(ks: Sequence[int], sample_rate_hz: float, columns: Mapping[str, FloatArray]) -> list[dict[str, float]]:
    """One /x/loop record {t, k, r, y, error, …, r_um, …} per sample index in `ks`; `columns` holds
    record field -> values (one per k). Non-finite values are left out (JSON has no NaN/inf)."""
    columns = dict(columns)
    if "r" in columns and "y" in columns:
        columns["error"] = columns["r"] - columns["y"]  # e = r - y_m, the tracking error
    for name in ("r", "y", "w", "error"):
        if name in columns:
            columns[f"{name}_um"] = columns[name] * _UM
    fs = float(sample_rate_hz)
    records = []
    for j, k in enumerate(ks):
        record: dict[str, float] = {"t": int(k) / fs, "k": int(k)}
        for name, values in columns.items():
            value = float(values[j])
            if math.isfinite(value):
                record[name] = value
        records.append(record)
    return records


def display_records(sample: Sequence[int], sample_rate_hz: float,
                    arrays: Mapping[str, Any]) -> list[dict[str, float]]:
    """The records of one LoopDisplay message (`arrays`: LoopDisplay field -> values); a field
    whose array is not one value per sample (empty: the loop has no such signal) is left out."""
    n = len(sample)
    columns = {record: np.asarray(arrays[name], dtype=np.float64) for record, name in DISPLAY_FIELDS.items()
               if name in arrays and len(arrays[name]) == n}
    return loop_records(sample, sample_rate_hz, columns)


@dataclass
class _Partial:
    sample_rate_hz: float
    ks: list[int]
    parts: dict[str, dict[str, FloatArray]] = field(default_factory=dict)


class LoopJoiner:
    """Joins the strided samples of reference, measurement and actuation frames by sample index."""

    def __init__(self, display_rate_hz: float, expected: Iterable[str] = ("reference", "measurement", "actuation"),
                 burst_s: float = 0.5, max_pending: int = 64) -> None:
        self.display_rate_hz = float(display_rate_hz)
        self.budget = RateBudget(self.display_rate_hz, max(1.0, self.display_rate_hz * burst_s))
        self.expected = set(expected)
        unknown = self.expected - set(LOOP_FIELDS)
        if unknown or "measurement" not in self.expected:
            raise ValueError(f"expected must include measurement and only {sorted(LOOP_FIELDS)}, "
                             f"got {sorted(self.expected)}")
        self.max_pending = max_pending
        self._pending: dict[int, _Partial] = {}
        self.dropped_frames = 0
        self.last_first_sample = -1

    def add(self, key: str, first_sample: int, sample_rate_hz: float, arrays: Mapping[str, Any],
            now: float) -> list[dict[str, float]]:
        """Add one frame's arrays (message field -> float64 values) of topic `key`; returns the
        records completed by it (possibly those of older frames that will not be completed)."""
        if key not in self.expected:
            return []
        every = stride(sample_rate_hz, self.display_rate_hz)
        n = len(next(iter(arrays.values()))) if arrays else 0
        offsets = selected_offsets(first_sample, n, every)
        if len(offsets) == 0:
            return []
        partial = self._pending.get(first_sample)
        if partial is None:
            partial = _Partial(float(sample_rate_hz), [first_sample + i for i in offsets])
            self._pending[first_sample] = partial
        index = np.fromiter(offsets, dtype=np.intp, count=len(offsets))
        partial.parts[key] = {record: np.asarray(arrays[name], dtype=np.float64)[index]
                              for record, name in LOOP_FIELDS[key].items() if name in arrays}
        out: list[dict[str, float]] = []
        if len(self._pending) > self.max_pending:  # parts that never came: show what there is
            for k0 in sorted(self._pending)[: len(self._pending) - self.max_pending]:
                out += self._finish(k0, now)
        if self.expected <= partial.parts.keys():
            out += self._finish(first_sample, now)
        return out

    def _finish(self, k0: int, now: float) -> list[dict[str, float]]:
        partial = self._pending.pop(k0)
        if not self.budget.take(len(partial.ks), now):
            self.dropped_frames += 1
            return []
        self.last_first_sample = k0
        columns: dict[str, FloatArray] = {}
        for part in partial.parts.values():
            columns.update(part)
        return loop_records(partial.ks, partial.sample_rate_hz, columns)

    def reset(self) -> None:
        """Forget partial frames (a new run started at a lower sample index)."""
        self._pending.clear()
        self.last_first_sample = -1
