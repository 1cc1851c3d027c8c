"""LinearControlLaw's pipelined step (prepare_step / finish_step / complete_step, the distributed
lockstep's controller) against `step`: the same u_k to rounding, the same state, misuse refused."""
from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams
from nanopos_control.laws.integral import Integral, IntegralParams
from nanopos_control.laws.integral_force_feedback import IntegralForceFeedback, IntegralForceFeedbackParams
from nanopos_control.laws.integral_resonant_control import (
    IntegralResonantControl,
    IntegralResonantControlParams,
)
from nanopos_control.laws.positive_position_feedback import (
    PositivePositionFeedback,
    PositivePositionFeedbackParams,
)
from nanopos_plant.models.samples import MEASUREMENT_CHANNELS, ReferenceSample, StageSample

FS = 100e3


def _laws() -> dict[str, Any]:
    """Fresh laws of chapter 3 (Tables 3.2-3.6 orders of magnitude); IFF reads two channels."""
    return {
        "integral": Integral(IntegralParams(1e10), FS),
        "ppf": PositivePositionFeedback(PositivePositionFeedbackParams(2.32e14, 0.564, 1470.0, 2.31e4), FS),
        "irc": IntegralResonantControl(IntegralResonantControlParams(8.75e10, 0.116e-6, 7.12e3), FS),
        "iff": IntegralForceFeedback(IntegralForceFeedbackParams(1.37e11, 15.3, 50.0), FS),
        "di": DampingIntegral(DampingIntegralParams(6.68e10, 2150.0), FS),
    }


def _inputs(n: int) -> tuple[list[ReferenceSample], list[StageSample]]:
    rng = np.random.default_rng(5)
    t = np.arange(n) / FS
    refs = [ReferenceSample(float(1e-6 * np.sin(2 * np.pi * 50 * tk))) for tk in t]
    scales = np.array([1e-6, 1.0, 1e-6, 1.0, 50.0, 1e-6])[: len(MEASUREMENT_CHANNELS)]
    samples = [StageSample(*(rng.standard_normal(len(MEASUREMENT_CHANNELS)) * scales).tolist()) for _ in t]
    return refs, samples


@pytest.mark.parametrize("name", sorted(_laws()))
def test_pipelined_step_gives_the_step_outputs_and_state(name: str) -> None:
    stepped, piped = _laws()[name], _laws()[name]
    refs, samples = _inputs(3000)
    u_step, u_piped = [], []
    for k, (r, y) in enumerate(zip(refs, samples, strict=True)):
        u_step.append(stepped.step(r, y))
        piped.prepare_step(r)
        assert piped.step_prepared
        u_piped.append(piped.finish_step([y.channel(c) for c in piped.measurement_channels]))
        if k % 3:  # otherwise the next prepare_step completes it
            piped.complete_step()
    a, b = np.array(u_step), np.array(u_piped)
    # (C x + D_r r) + D_y y against C x + (D_r r + D_y y): a few units in the last place of u
    assert np.max(np.abs(a - b)) <= 1e-13 * np.max(np.abs(a))
    assert np.array_equal(stepped.state, piped.state)  # the state update is the same expression


def test_step_after_a_prepared_sample_completes_it_first() -> None:
    """A frame-boundary sample goes through `step` after pipelined ones: nothing is lost or repeated."""
    stepped, mixed = _laws()["ppf"], _laws()["ppf"]
    refs, samples = _inputs(200)
    for k, (r, y) in enumerate(zip(refs, samples, strict=True)):
        stepped.step(r, y)
        if k % 100 == 0:
            mixed.step(r, y)
        else:
            mixed.prepare_step(r)
            mixed.finish_step([y.displacement])
    mixed.complete_step()
    np.testing.assert_allclose(mixed.state, stepped.state, rtol=1e-12, atol=0)


def test_parameter_change_between_finish_and_complete_uses_the_old_matrices() -> None:
    law, reference = _laws()["di"], _laws()["di"]
    r, y = ReferenceSample(1e-6), StageSample(0.2e-6)
    reference.step(r, y)
    law.prepare_step(r)
    law.finish_step([y.displacement])
    law.set_params(DampingIntegralParams(3e10, 2150.0))  # the update due belongs to the old law
    assert np.array_equal(law.state, reference.state)


def test_misuse_is_refused() -> None:
    law = _laws()["iff"]
    with pytest.raises(RuntimeError, match="without prepare_step"):
        law.finish_step([0.0, 0.0])
    law.prepare_step(ReferenceSample(0.0))
    with pytest.raises(ValueError, match="needs 2 measurement values"):
        law.finish_step([0.0])
    law.reset()
    assert not law.step_prepared
