"""ClosedLoop: the sample cycle with a simple integral law, delays, frames, scheduling."""
from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from nanopos_plant.loop import ClosedLoop, LoopFrame
from nanopos_plant.models.samples import ReferenceSample, StageSample
from nanopos_plant.models.stage import SimulatedStage
from nanopos_plant.models.trajectories import FilteredSteps, ModifiedTriangle, Sinusoid

UM = 1e-6


class Integral:
    """u_k = k_i T sum_{j<k} (r_j - y_j): forward-Euler integral law (3.44) written for the test."""

    measurement_channels = ("displacement",)

    def __init__(self, gain: float, sample_rate_hz: float, cutoff_hz: float | None = None) -> None:
        self.gain = gain  # k_i, V / (m s)
        self.sample_rate_hz = sample_rate_hz
        self.cutoff_hz = cutoff_hz
        self._x = 0.0

    def reset(self) -> None:
        self._x = 0.0

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
        u = self._x
        self._x += self.gain / self.sample_rate_hz * (reference.position - measurement.displacement)
        return u

    def stage_requirements(self) -> dict[str, Any]:
        return {} if self.cutoff_hz is None else {"filter_cutoff_hz": self.cutoff_hz}


class InverseGain:
    """Feed-forward u_ff = r / K (2.9)."""

    measurement_channels: tuple[str, ...] = ()

    def __init__(self, gain: float, sample_rate_hz: float) -> None:
        self.gain, self.sample_rate_hz = gain, sample_rate_hz

    def reset(self) -> None:
        return None

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
        return reference.position / self.gain


def _di_loop(delay: int = 0, frame_size: int = 100) -> ClosedLoop:
    stage = SimulatedStage("table_3_1", seed=2)
    # Table 3.6: k_i = 6.68e4 in the µm-based units of Table 3.1 -> 6.68e10 V/(m s); omega_c = 2 pi 2150
    law = Integral(6.68e4 / UM, stage.sample_rate_hz, cutoff_hz=2150.0)
    traj = ModifiedTriangle(1 * UM, 10.0, stage.sample_rate_hz)
    return ClosedLoop(stage, traj, feedback=[law], computational_delay=delay, frame_size=frame_size)


def test_integral_loop_tracks_a_slow_triangle() -> None:
    loop = _di_loop()
    assert loop.stage.chain.reconstruction is not None
    assert loop.stage.chain.reconstruction.cutoff_hz == 2150.0  # stage_requirements applied
    rec = loop.run(20000)
    err = rec.error[10000:]
    # type-1 loop with ~370 Hz bandwidth on a 10 Hz, 40 µm/s ramp: lag ~ v / (k_i K) = 17 nm
    assert np.sqrt(np.mean(err**2)) < 0.03 * UM
    assert rec.amplifier_saturations == 0 and rec.dac_saturations == 0


def test_computational_delay_shifts_the_dac_command_by_one_sample() -> None:
    rec = _di_loop(delay=1).run(500)
    np.testing.assert_array_equal(rec.u_dac[1:], rec.u[:-1])
    assert rec.u_dac[0] == 0.0
    rec0 = _di_loop(delay=0).run(500)
    np.testing.assert_array_equal(rec0.u_dac, rec0.u)


def test_frames_concatenate_to_the_same_run() -> None:
    a = _di_loop(frame_size=100).run(1000)
    b = _di_loop(frame_size=37).run(1000)
    for name in ("r", "u", "displacement", "true_displacement", "applied_voltage", "force_voltage", "charge"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_allclose(a.t, np.arange(1000) / 100e3)
    assert a.k0 == 0


def test_run_frame_returns_frame_size_samples_and_advances_time() -> None:
    loop = _di_loop(frame_size=64)
    f1 = loop.run_frame()
    f2 = loop.run_frame()
    assert isinstance(f1, LoopFrame) and f1.n == 64 and f2.k0 == 64 and loop.k == 128


def test_open_loop_feedforward_only() -> None:
    stage = SimulatedStage("table_4_1", seed=0)
    k = stage.model.dc_gain()
    steps = FilteredSteps([2 * UM], dwell_s=1.0, sample_rate_hz=stage.sample_rate_hz, filter_cutoff_hz=20.0)
    loop = ClosedLoop(stage, steps, feedforward=[InverseGain(k, stage.sample_rate_hz)])
    rec = loop.run(10000)
    np.testing.assert_array_equal(rec.u, rec.u_ff)
    # linear stage and u = r/K: the displacement settles on r (DAC rounding ~3e-4 V x K)
    assert rec.true_displacement[-1] == pytest.approx(rec.r[-1], rel=1e-3)


def test_schedule_applies_at_the_next_frame_boundary() -> None:
    loop = _di_loop(frame_size=50)
    law = loop.feedback[0]
    loop.run_frame()
    loop.schedule(lambda: setattr(law, "gain", 0.0))
    assert law.gain > 0  # not yet
    f = loop.run_frame()
    assert law.gain == 0.0
    assert np.all(np.diff(f.u) == 0.0)  # integrator frozen for the whole frame


def test_reset_reproduces_the_run() -> None:
    loop = _di_loop()
    a = loop.run(700)
    loop.reset()
    b = loop.run(700)
    np.testing.assert_array_equal(a.displacement, b.displacement)


def test_mismatched_rates_and_requirements_are_rejected() -> None:
    stage = SimulatedStage("table_3_1")
    with pytest.raises(ValueError, match="sample_rate_hz"):
        ClosedLoop(stage, Sinusoid(1e-6, 10.0, 50e3))
    with pytest.raises(ValueError, match="runs at"):
        ClosedLoop(stage, Sinusoid(1e-6, 10.0, 100e3), feedback=[Integral(1.0, 50e3)])
    with pytest.raises(ValueError, match="disagree"):
        ClosedLoop(stage, Sinusoid(1e-6, 10.0, 100e3),
                   feedback=[Integral(1.0, 100e3, 2000.0), Integral(1.0, 100e3, 3000.0)])
    with pytest.raises(ValueError, match="computational_delay"):
        ClosedLoop(stage, Sinusoid(1e-6, 10.0, 100e3), computational_delay=2)


def test_payload_swap_between_frames_keeps_displacement_continuous() -> None:
    stage = SimulatedStage("table_6_1_no_payload", seed=0)
    law = Integral(2e4 / UM, stage.sample_rate_hz)
    loop = ClosedLoop(stage, ModifiedTriangle(1 * UM, 20.0, stage.sample_rate_hz), feedback=[law], frame_size=200)
    a = loop.run_frame()
    loop.schedule(lambda: stage.set_payload(True))
    b = loop.run_frame()
    assert stage.payload_on
    step = abs(b.true_displacement[0] - a.true_displacement[-1])
    assert step < 5 * np.abs(np.diff(a.true_displacement)).max()  # no jump beyond normal motion
