"""The compiled form of an LTI law (nanopos_plant.compiled) equals its Python `step`: same outputs
and the same state after N samples, from a non-zero state, for laws reading several channels."""
from __future__ import annotations

import numpy as np
import pytest

from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams
from nanopos_control.laws.integral_force_feedback import IntegralForceFeedback, IntegralForceFeedbackParams
from nanopos_plant.compiled import LAW_INPUTS, CompiledForm, law_inputs, run_law
from nanopos_plant.models.samples import ReferenceSample, StageSample

FS = 100e3


def random_samples(n: int, seed: int) -> tuple[list[ReferenceSample], list[StageSample]]:
    rng = np.random.default_rng(seed)
    refs = [ReferenceSample(*rng.normal(size=3) * (1e-6, 1e-3, 1.0)) for _ in range(n)]
    meas = [StageSample(*rng.normal(size=6) * (1e-6, 1.0, 1e-7, 1.0, 10.0, 1e-6)) for _ in range(n)]
    return refs, meas


def compare(make, n: int = 500) -> None:
    """Python step vs compiled form from the same (non-zero) state: outputs to rounding, same state."""
    py, co = make(), make()
    refs, meas = random_samples(n, 1)
    for r, y in zip(refs[:50], meas[:50], strict=True):  # reach a non-zero state, identical in both
        py.step(r, y)
        co.step(r, y)
    refs, meas = random_samples(n, 2)
    u_py = np.array([py.step(r, y) for r, y in zip(refs, meas, strict=True)])
    form = co.compiled_form(n)
    assert isinstance(form, CompiledForm)
    w = np.array([law_inputs(r, y) for r, y in zip(refs, meas, strict=True)])
    assert w.shape == (n, len(LAW_INPUTS))
    u_co = run_law(form, w)
    scale = np.max(np.abs(u_py))
    # the sums run in another order: a few ulps of the largest term, far below any signal
    np.testing.assert_allclose(u_co, u_py, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(co.state, py.state, rtol=1e-12, atol=1e-300)
    # and the Python step continues from the compiled state
    r, y = random_samples(1, 3)
    assert co.step(r[0], y[0]) == pytest.approx(py.step(r[0], y[0]), rel=1e-10, abs=1e-12 * scale)


def test_damping_integral_compiled_equals_python() -> None:
    compare(lambda: DampingIntegral(DampingIntegralParams(integral_gain=2e6, filter_cutoff_hz=2150.0), FS))


def test_two_channel_law_compiled_equals_python() -> None:
    params = IntegralForceFeedbackParams(integral_gain=3e5, force_scale=2e-7)
    compare(lambda: IntegralForceFeedback(params, FS))


def test_form_rejects_wrong_signature() -> None:
    from nanopos_plant.compiled import zero_nonlinearity_step

    with pytest.raises(ValueError, match="exactly"):
        CompiledForm(zero_nonlinearity_step, np.zeros(1), np.zeros(1, dtype=np.int64))  # a law needs LAW_SIGNATURE
