"""The composed loop's display tap (issue 14 item 4): nothing without a subscriber, the samples
k ≡ 0 mod round(fs / rate), at most display_rate_hz per wall second, ~20 messages/s (no ROS)."""
from __future__ import annotations

import numpy as np
import pytest

from nanopos_bringup.display import ACTUATION_FIELDS, DISPLAY_FIELDS, DisplayBatch, DisplayTap
from nanopos_plant.loop import LoopFrame

FS = 100e3  # Hz, the chapter-3 sample rate


def _frame(k0: int, n: int) -> LoopFrame:
    k = np.arange(k0, k0 + n, dtype=np.float64)
    return LoopFrame(k0=k0, t=k / FS, r=1e-9 * k, rdot=np.ones(n), rddot=np.zeros(n), u_ff=0.5 * k, u=0.1 * k,
                     u_dac=0.1 * k, applied_voltage=2.0 * k, displacement=0.9e-9 * k, true_displacement=0.8e-9 * k,
                     force_voltage=np.zeros(n), charge=1e-12 * k, shunt_voltage=np.zeros(n))


class _Graph:
    """Stand-in for the two publishers' subscriber counts; counts the look-ups."""

    def __init__(self, display: int = 0, statistics: int = 0) -> None:
        self.display, self.statistics, self.calls = display, statistics, 0

    def __call__(self) -> tuple[int, int]:
        self.calls += 1
        return self.display, self.statistics


def _tap(graph: _Graph, rate: float = 200.0, **kwargs: object) -> tuple[DisplayTap, list[DisplayBatch], list[float]]:
    batches: list[DisplayBatch] = []
    statistics: list[float] = []
    clock = {"now": 0.0}

    def stats() -> None:
        statistics.append(clock["now"])
    tap = DisplayTap(rate, graph, batches.append, stats, **kwargs)  # type: ignore[arg-type]
    tap.clock = clock  # type: ignore[attr-defined]  # the test's wall time, read by stats()
    return tap, batches, statistics


def _run(tap: DisplayTap, frames: int, n: int, wall_per_frame: float, t0: float = 0.0, k0: int = 0) -> float:
    now = t0
    for i in range(frames):
        now = t0 + i * wall_per_frame
        tap.clock["now"] = now  # type: ignore[attr-defined]
        tap.step(_frame(k0 + i * n, n), FS, now)
    return now


def test_without_a_subscriber_nothing_is_selected_or_published_and_the_graph_is_asked_every_half_second() -> None:
    graph = _Graph()
    tap, batches, statistics = _tap(graph)
    _run(tap, frames=20_000, n=100, wall_per_frame=50e-6)  # 1 s of wall time at 20 000 frames/s
    assert batches == [] and statistics == []
    assert graph.calls == 2  # at t = 0 and t = 0.5 s: the idle path never calls rcl in between
    assert tap.published == 0 and tap.dropped_frames == 0


def test_samples_are_the_multiples_of_the_stride_with_every_signal_of_that_k() -> None:
    graph = _Graph(display=1)
    tap, batches, _ = _tap(graph, rate=200.0)  # stride 100 kHz / 200 Hz = 500
    _run(tap, frames=101, n=100, wall_per_frame=1e-3)  # real time: 100 samples per ms of wall
    tap.flush()
    k = np.concatenate([b.sample for b in batches])
    assert k.dtype == np.uint64
    assert list(k) == list(range(0, 10_001, 500))  # every 5th frame holds one k ≡ 0 mod 500
    position = np.concatenate([b.columns["position"] for b in batches])
    control = np.concatenate([b.columns["control_voltage"] for b in batches])
    np.testing.assert_array_equal(position, 1e-9 * k.astype(np.float64))  # r of the same k, not a neighbour's
    np.testing.assert_array_equal(control, 0.1 * k.astype(np.float64))
    assert set(batches[0].columns) == set(DISPLAY_FIELDS) and all(b.sample_rate_hz == FS for b in batches)


def test_messages_come_about_every_50_ms_of_wall_time() -> None:
    graph = _Graph(display=1)
    tap, batches, _ = _tap(graph, rate=1000.0)  # stride 100: one sample per frame of 100
    _run(tap, frames=2000, n=100, wall_per_frame=1e-3)  # 2 s of wall time, real time
    # ~20 per second: one every 50 ms after the first 50 ms (a frame is 1 ms, so ±1 message)
    assert 38 <= len(batches) <= 40
    assert all(45 <= b.n <= 52 for b in batches)  # 1000 samples/s * 50 ms, give or take a frame


def test_a_loop_faster_than_real_time_is_held_to_the_wall_rate_by_leaving_out_whole_frames() -> None:
    graph = _Graph(display=1)
    tap, batches, _ = _tap(graph, rate=200.0)
    # 20 000 frames of 100 samples per second of wall time (20x real time) for 4 s: 8 M samples
    end = _run(tap, frames=80_000, n=100, wall_per_frame=50e-6)
    tap.flush()
    shown = sum(b.n for b in batches)
    # budget: 200/s for 4 s plus the 0.5 s burst (100) banked at the start
    assert 200 * end <= shown <= 200 * end + 100 + 1
    assert tap.dropped_frames > 0
    k = np.concatenate([b.sample for b in batches])
    assert np.all(k % 500 == 0) and np.all(np.diff(k.astype(np.int64)) > 0)


def test_statistics_at_10_hz_only_while_subscribed_and_a_lost_subscriber_stops_both() -> None:
    graph = _Graph(statistics=1)
    tap, batches, statistics = _tap(graph)
    end = _run(tap, frames=1000, n=100, wall_per_frame=1e-3)  # 1 s
    assert batches == []  # /display itself unwatched
    assert 10 <= len(statistics) <= 11 and np.all(np.diff(statistics) >= 0.1 - 1e-9)
    graph.statistics, graph.display = 0, 0
    before = len(statistics)
    _run(tap, frames=1000, n=100, wall_per_frame=1e-3, t0=end + 1e-3, k0=100_000)
    # the lost subscriber is seen at the next look-up, at most 0.5 s later: at most 5 more
    assert len(statistics) - before <= 5 and not tap.active


def test_without_a_controller_there_is_no_control_voltage_and_bad_settings_are_refused() -> None:
    graph = _Graph(display=1)
    fields = {k: v for k, v in DISPLAY_FIELDS.items() if k not in ACTUATION_FIELDS}
    tap, batches, _ = _tap(graph, fields=fields)
    _run(tap, frames=10, n=100, wall_per_frame=1e-3)
    tap.flush()
    assert batches and not set(ACTUATION_FIELDS) & set(batches[0].columns)
    with pytest.raises(ValueError, match="display_rate_hz"):
        tap.display_rate_hz = 0.0
    with pytest.raises(ValueError, match="publish_period_s"):
        DisplayTap(200.0, graph, batches.append, lambda: None, publish_period_s=0.0)
    with pytest.raises(ValueError, match="LoopFrame signals"):
        DisplayTap(200.0, graph, batches.append, lambda: None, fields={"position": "nothing"})


def test_a_new_rate_takes_effect_at_once() -> None:
    graph = _Graph(display=1)
    tap, batches, _ = _tap(graph, rate=200.0)
    _run(tap, frames=100, n=100, wall_per_frame=1e-3)
    tap.flush()
    batches.clear()
    tap.display_rate_hz = 2000.0  # stride 50
    _run(tap, frames=100, n=100, wall_per_frame=1e-3, t0=1.0, k0=10_000)
    tap.flush()
    k = np.concatenate([b.sample for b in batches])
    assert list(k) == list(range(10_000, 20_000, 50))
