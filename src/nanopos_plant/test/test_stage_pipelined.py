"""SimulatedStage's pipelined cycle (prepare_advance, then advance with emit): the same run as
measure/advance, y_{k+1} handed out before the state update, and clear errors when misused."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from nanopos_plant.models.hysteresis import ColemanHodgdon, table_2_1_params
from nanopos_plant.models.presets import get_preset
from nanopos_plant.models.samples import MEASUREMENT_CHANNELS, StageSample
from nanopos_plant.models.stage import SimulatedStage

N = 6000


def _stage(hysteresis: bool, filtered: bool) -> SimulatedStage:
    stage = SimulatedStage("table_3_1", seed=11)
    if filtered:
        stage.set_filter(2, 2150.0)  # the DI loop's W_r = W_a (Table 3.6); else the preset's 20 kHz ones
    if hysteresis:
        params = table_2_1_params("5um_5hz").on_stage(stage.model.dc_gain())
        stage.set_input_nonlinearities([ColemanHodgdon(params)])
    return stage


def _command(k: int) -> float:
    """A 200 Hz sinusoid with bursts beyond the ±110 V amplifier limit (clamped samples)."""
    return 60.0 * math.sin(2 * math.pi * 200.0 * k / 1e5) + (130.0 if k % 2000 > 1700 else 0.0)


def _run(stage: SimulatedStage, pipelined: bool) -> tuple[np.ndarray, list[StageSample], list[bool]]:
    measured, emitted, prepared = [], [], []
    for k in range(N):
        measured.append([getattr(stage.measure(), c) for c in MEASUREMENT_CHANNELS])
        if pipelined:
            prepared.append(stage.prepare_advance())
            before = len(emitted)
            stage.advance(_command(k), emitted.append)
            assert len(emitted) == before + 1  # emit is called exactly once per advance
            assert stage.measure() is emitted[-1]  # and gets what measure() returns at k + 1
        else:
            stage.advance(_command(k))
    return np.array(measured), emitted, prepared


@pytest.mark.parametrize("hysteresis", [True, False])
@pytest.mark.parametrize("filtered", [True, False])
def test_pipelined_cycle_reproduces_measure_and_advance(hysteresis: bool, filtered: bool) -> None:
    plain_stage, piped_stage = _stage(hysteresis, filtered), _stage(hysteresis, filtered)
    plain, _, _ = _run(plain_stage, pipelined=False)
    piped, _, prepared = _run(piped_stage, pipelined=True)
    # the state follows from the same operations in the same order: identical
    assert np.array_equal(plain_stage.state, piped_stage.state)
    assert plain_stage.counters() == piped_stage.counters()
    assert plain_stage.counters().amplifier_saturations > 100  # the clamped path was exercised
    # y_{k+1} is C x_{k+1} + D v_k regrouped as (C A) x_k + (C B + D) v_k: equal to rounding. The
    # ADC-quantised displacement is identical (a last-bit change moves it by a code with a
    # probability of ~1e-11 per sample).
    assert np.array_equal(plain[:, 0], piped[:, 0])
    scale = np.max(np.abs(plain), axis=0)
    scale[scale == 0] = 1.0
    assert np.max(np.abs(plain - piped) / scale) < 1e-14
    # u_a at t_k never depends on the DAC value here (W_r lies between them), so every sample was prepared
    assert all(prepared)


def test_without_a_reconstruction_filter_hysteresis_needs_the_whole_advance() -> None:
    """No W_r and an ideal amplifier: u_a at t_k is 20 x the DAC value of u_k itself, so the
    hysteresis step cannot run before u_k is known; prepare_advance declines and advance does it all."""
    preset = get_preset("table_3_1")
    config = replace(preset.config, chain=replace(preset.config.chain, reconstruction=None))
    params = table_2_1_params("5um_5hz").on_stage(preset.model.dc_gain())
    stages = [SimulatedStage(config, preset.sample_rate_hz, seed=3, input_nonlinearities=[ColemanHodgdon(params)])
              for _ in range(2)]
    got: list[StageSample] = []
    for k in range(500):
        for i, stage in enumerate(stages):
            stage.measure()
            if i == 1:
                assert stage.prepare_advance() is False
                stage.advance(_command(k), got.append)
            else:
                stage.advance(_command(k))
    assert np.array_equal(stages[0].state, stages[1].state)
    assert got[-1] == stages[0].measure()


def test_prepare_is_idempotent_within_a_sample_and_leaves_measure_alone() -> None:
    stage = _stage(hysteresis=True, filtered=True)
    for k in range(50):
        stage.measure()
        stage.advance(_command(k))
    y = stage.measure()
    state = stage.state
    assert stage.prepare_advance() and stage.prepare_advance()  # the second call draws nothing
    assert stage.measure() is y and np.array_equal(stage.state, state)
    twin = _stage(hysteresis=True, filtered=True)
    for k in range(50):
        twin.measure()
        twin.advance(_command(k))
    twin.measure()
    stage.advance(1.0)
    twin.advance(1.0)
    assert np.array_equal(stage.state, twin.state)


def test_a_filter_change_after_prepare_gives_the_new_matrices_prediction() -> None:
    stage = _stage(hysteresis=False, filtered=True)
    for k in range(200):
        stage.measure()
        stage.advance(_command(k))
    stage.measure()
    stage.prepare_advance()
    stage.set_filter(2, 5000.0)  # between prepare and advance: the prediction is rebuilt
    got: list[StageSample] = []
    stage.advance(2.0, got.append)
    # the emitted truth channel equals the state's own output (no converter in that channel)
    w_now, _ = stage.physical_state()
    assert got[0].true_displacement == pytest.approx(w_now, rel=1e-13, abs=1e-21)


def test_kernel_view_after_prepare_is_refused_and_reset_drops_the_preparation() -> None:
    stage = _stage(hysteresis=True, filtered=True)
    stage.measure()
    stage.prepare_advance()
    with pytest.raises(RuntimeError, match="prepare_advance"):
        stage.kernel_view()
    stage.reset()
    stage.kernel_view()  # fine again
    fresh = _stage(hysteresis=True, filtered=True)
    assert stage.measure() == fresh.measure()
