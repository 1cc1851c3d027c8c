"""Compiled forms (nanopos_plant.compiled, issue 21 item 1) of PI² (3.56)–(3.65), the fractional-delay
line, repetitive control (4.6)–(4.10) around its PI/DI inner law, and RepetitiveLoop: each equals its
Python `step` from the same non-zero state (outputs, and the state read back after `store()`), and the
Python step continues identically from the stored state; parameters changed between compiled runs."""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams
from nanopos_control.laws.fractional_delay import FractionalDelayLine, delay_line_push, delay_line_read
from nanopos_control.laws.pi_squared import PISquared, PISquaredParams
from nanopos_control.laws.proportional_integral import TABLE_4_2, ProportionalIntegral
from nanopos_control.laws.repetitive import RepetitiveControl, RepetitiveParams
from nanopos_control.laws.repetitive_loop import RepetitiveLoop, RepetitiveLoopParams
from nanopos_plant.compiled import CompiledForm, law_inputs, no_compiled_form_reason, run_law
from nanopos_plant.models.samples import ReferenceSample, StageSample

FS = 100e3
UM = 1e-6
# rounding: the compiled sums run in another order than numpy's dot products (a few ulps per sum);
# the PI integrator and the RC internal model (|Q| ≤ 1) carry those differences on; over these runs
# they stay below 1e-14 of the largest signal (observed), so 1e-11 leaves room for other BLAS
# builds while a wrong term (≥ 1e-3 of the signal here) fails by eight orders of magnitude.
REL = 1e-11


def samples(n: int, seed: int, amplitude_m: float = 2 * UM, period_s: float = 1.2e-3,
            start: int = 0) -> tuple[list[ReferenceSample], list[StageSample]]:
    """A periodic reference (what RC is for) and noisy measurements around it."""
    rng = np.random.default_rng(seed)
    k = np.arange(start, start + n)
    r = amplitude_m * np.sin(2 * math.pi * k / (FS * period_s))
    refs = [ReferenceSample(float(x), 0.0, 0.0) for x in r]
    y = 0.8 * r + rng.normal(size=n) * 0.1 * amplitude_m
    meas = [StageSample(float(v), *rng.normal(size=5) * (1.0, 1e-7, 1.0, 10.0, 1e-6)) for v in y]
    return refs, meas


def w_of(refs: list[ReferenceSample], meas: list[StageSample]) -> np.ndarray:
    return np.array([law_inputs(r, y) for r, y in zip(refs, meas, strict=True)])


def run_both(py: Any, co: Any, refs: list[ReferenceSample], meas: list[StageSample]) -> tuple[np.ndarray, np.ndarray]:
    """Python steps on `py`, one compiled run on `co` (then store)."""
    u_py = np.array([py.step(r, y) for r, y in zip(refs, meas, strict=True)])
    form = co.compiled_form(len(refs))
    assert isinstance(form, CompiledForm)
    return u_py, run_law(form, w_of(refs, meas))


def assert_close(a: Any, b: Any, scale: float) -> None:
    np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=REL, atol=REL * scale)


# -- PI² ------------------------------------------------------------------------------------------
PI2 = PISquaredParams(proportional_gain=1e6, integral_gain=2e9, double_integral_gain=5e11,
                      feedback_limit_v=3.0, threshold=1.0, feedforward_gain=0.5e6)


def pi2_samples(n: int, seed: int, saturate_at_end: bool) -> tuple[list[ReferenceSample], list[StageSample]]:
    """Errors alternating between small (|k_p e| ≈ 0.5 V < β_c) and large (≈ 20 V > β_c) blocks."""
    refs, meas = samples(n, seed)
    big = ((n - 1 - np.arange(n)) // 150) % 2 == (0 if saturate_at_end else 1)  # the last block decides
    out = []
    for k, (r, y) in enumerate(zip(refs, meas, strict=True)):
        e = (20e-6 if big[k] else 0.5e-6) * math.copysign(1.0, math.sin(k / 40.0))
        out.append(replace(y, displacement=r.position - e))
    return refs, out


def test_pi2_compiled_equals_python_in_and_out_of_saturation() -> None:
    py, co = PISquared(PI2, FS), PISquared(PI2, FS)
    refs, meas = pi2_samples(100, 1, saturate_at_end=True)
    for r, y in zip(refs, meas, strict=True):  # the same non-zero state in both
        py.step(r, y)
        co.step(r, y)
    assert py.sigma != (0.0, 0.0)
    for run, saturate in enumerate((True, False, True)):
        refs, meas = pi2_samples(1200, 10 + run, saturate_at_end=saturate)
        flags = []
        u_py = []
        for r, y in zip(refs, meas, strict=True):
            u_py.append(py.step(r, y))
            flags.append(py.saturated)
        assert any(flags) and not all(flags)  # both modes of (3.60)/(3.65) ran in this run
        form = co.compiled_form(len(refs))
        u_co = run_law(form, w_of(refs, meas))
        scale = float(np.max(np.abs(u_py)))
        assert_close(u_co, u_py, scale)
        assert co.saturated is py.saturated is saturate  # the last step's mode, stored back
        np.testing.assert_allclose(co.sigma, py.sigma, rtol=REL)
        if run == 0:  # a parameter change between compiled runs (σ rescaled by set_params)
            new = replace(PI2, integral_gain=3e9, feedback_limit_v=4.0, feedforward_gain=0.0)
            py.set_params(new)
            co.set_params(new)
    r, y = pi2_samples(5, 20, saturate_at_end=False)
    for rk, yk in zip(r, y, strict=True):  # the Python step continues from the stored state
        assert co.step(rk, yk) == pytest.approx(py.step(rk, yk), rel=REL, abs=REL * scale)
        assert co.saturated is py.saturated


# -- the fractional-delay line on its own -----------------------------------------------------------
@pytest.mark.parametrize("method", ["lagrange", "thiran"])
@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_delay_line_compiled_equals_python_across_wrap_around_and_delay_changes(method: str, order: int) -> None:
    py, co = FractionalDelayLine(40, 17.3, method, order), FractionalDelayLine(40, 17.3, method, order)
    rng = np.random.default_rng(order)
    for x in rng.normal(size=90):  # past one wrap of the 40-sample buffer
        py.push(x)
        co.push(x)
    py.read()
    co.read()  # a read pending when the compiled samples start: its output is reused, as in Python
    for delay in (17.3, 31.85, 6.6):
        xs = rng.normal(size=130)  # > 3 wraps per run
        y_py = []
        for x in xs:
            y_py.append(py.read())
            py.push(x)
        data, index = co.compiled_data(), co.compiled_index()
        y_co = []
        for x in xs:
            y_co.append(delay_line_read(data, 0, index, 0))
            delay_line_push(data, 0, index, 0, x)
        co.store_compiled(data, index)
        np.testing.assert_allclose(y_co, y_py, rtol=0, atol=1e-13)  # order+1 terms of O(1): summation order
        np.testing.assert_allclose(co._buf, py._buf, rtol=0, atol=0)  # buffer: the inputs themselves
        np.testing.assert_allclose(co._y_hist, py._y_hist, rtol=0, atol=1e-13)
        assert co._head == py._head and co._pending is None
        py.set_delay(delay)  # set_delay between compiled runs: new taps, same history
        co.set_delay(delay)
    assert co.read() == pytest.approx(py.read(), abs=1e-13)


# -- repetitive control around PI / DI -------------------------------------------------------------
def rc_params(method: str, order: int, **changes: Any) -> RepetitiveParams:
    # a 1.2 ms period in a 1.3 ms buffer: ~130 samples, so a 600-sample run wraps it several times
    return replace(RepetitiveParams(period_s=1.2e-3, delay_advance_s=3.1e-5, max_period_s=1.3e-3,
                                    delay_filter=method, delay_filter_order=order), **changes)


INNER: dict[str, Callable[[], Any]] = {
    "pi": lambda: ProportionalIntegral(TABLE_4_2, FS),  # with W_a's reference prefilter copy (4.7)
    "pi_no_prefilter": lambda: ProportionalIntegral(replace(TABLE_4_2, reference_filter=False), FS),
    "di": lambda: DampingIntegral(DampingIntegralParams(integral_gain=2e3, filter_cutoff_hz=2150.0), FS),
}


def rc_state(rc: RepetitiveControl) -> dict[str, Any]:
    line = rc._line
    out = {"buf": line._buf.copy(), "y_hist": line._y_hist.copy(), "x": rc._x.copy(),
           "p": rc.last_plug_in, "e": rc.last_error, "inner": rc.inner.state}
    if rc._pre is not None:
        out["pre_x"] = rc._pre_x.copy()
    return out


def assert_same_rc_state(co: RepetitiveControl, py: RepetitiveControl) -> None:
    a, b = rc_state(co), rc_state(py)
    assert a.keys() == b.keys()
    for key in a:
        scale = float(np.max(np.abs(b[key]))) if np.size(b[key]) else 1.0
        assert_close(a[key], b[key], scale)
    assert co._line._head == py._line._head and co._line._pending is None
    assert co._line.delay_samples == py._line.delay_samples


@pytest.mark.parametrize("inner", sorted(INNER))
@pytest.mark.parametrize("method", ["lagrange", "thiran"])
@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_rc_compiled_equals_python_with_a_period_change_between_runs(inner: str, method: str, order: int) -> None:
    py = RepetitiveControl(rc_params(method, order), FS, INNER[inner]())
    co = RepetitiveControl(rc_params(method, order), FS, INNER[inner]())
    refs, meas = samples(200, 1)
    for r, y in zip(refs, meas, strict=True):  # a non-zero state, identical in both
        py.step(r, y)
        co.step(r, y)
    assert py.last_plug_in != 0.0 and np.any(py.inner.state != 0.0)
    start = 200
    for run, (period, advance) in enumerate(((1.2e-3, 3.1e-5), (0.9e-3, 2.0e-5), (1.25e-3, 3.1e-5))):
        refs, meas = samples(600, 10 + run, period_s=period, start=start)
        start += 600
        u_py, u_co = run_both(py, co, refs, meas)
        scale = float(np.max(np.abs(u_py)))
        assert_close(u_co, u_py, scale)
        assert_same_rc_state(co, py)
        py.set_period(period, advance)  # a period change between compiled runs: set_delay, history kept
        co.set_period(period, advance)
    refs, meas = samples(20, 30, start=start)
    for r, y in zip(refs, meas, strict=True):  # the Python step continues from the stored state
        assert co.step(r, y) == pytest.approx(py.step(r, y), rel=REL, abs=REL * scale)
    assert_same_rc_state(co, py)


def test_rc_compiled_after_a_filter_change_and_a_pipelined_inner_step() -> None:
    """[Q; R] rebuilt by set_params between runs; the inner law left mid-pipelined-step (its pending
    state update is completed before the compiled run, as in its own compiled_form)."""
    py = RepetitiveControl(rc_params("thiran", 3), FS, INNER["pi"]())
    co = RepetitiveControl(rc_params("thiran", 3), FS, INNER["pi"]())
    refs, meas = samples(300, 1)
    for r, y in zip(refs, meas, strict=True):
        py.step(r, y)
        co.step(r, y)
    new = rc_params("thiran", 3, q_cutoff_hz=1500.0, wt_cutoff_hz=500.0)
    py.set_params(new)
    co.set_params(new)
    for law in (py.inner, co.inner):
        law.prepare_step(refs[0])
        law.finish_step([meas[0].displacement])
    refs, meas = samples(500, 2, start=300)
    u_py, u_co = run_both(py, co, refs, meas)
    assert_close(u_co, u_py, float(np.max(np.abs(u_py))))
    assert_same_rc_state(co, py)


def test_rc_around_pi_squared_has_no_compiled_form() -> None:
    rc = RepetitiveControl(rc_params("lagrange", 3), FS, PISquared(PI2, FS))
    assert rc.compiled_form(10) is None  # PI² is not an LTI step the RC step can embed
    assert "no" in (no_compiled_form_reason(rc) or "")


# -- RepetitiveLoop ----------------------------------------------------------------------------------
@pytest.mark.parametrize("inner", ["pi", "di"])
def test_repetitive_loop_compiled_delegates_and_keeps_live_parameter_changes(inner: str) -> None:
    inner_params = TABLE_4_2 if inner == "pi" else DampingIntegralParams(integral_gain=2e3, filter_cutoff_hz=2150.0)
    params = RepetitiveLoopParams(rc_params("lagrange", 3), inner_params)
    py, co = RepetitiveLoop(params, FS), RepetitiveLoop(params, FS)
    refs, meas = samples(200, 1)
    for r, y in zip(refs, meas, strict=True):
        py.step(r, y)
        co.step(r, y)
    refs, meas = samples(500, 2, start=200)
    u_py, u_co = run_both(py, co, refs, meas)
    assert_close(u_co, u_py, float(np.max(np.abs(u_py))))
    assert_same_rc_state(co.rc, py.rc)
    assert co.inner is co.rc.inner  # the state went back into the loop's own inner law
    # new period and new inner gains between compiled runs (RepetitiveLoop.set_params)
    gains = (replace(inner_params, integral_gain=inner_params.integral_gain * 1.5))
    new = RepetitiveLoopParams(rc_params("lagrange", 3, period_s=1.0e-3), gains)
    py.set_params(new)
    co.set_params(new)
    refs, meas = samples(500, 3, start=700, period_s=1.0e-3)
    u_py, u_co = run_both(py, co, refs, meas)
    assert_close(u_co, u_py, float(np.max(np.abs(u_py))))
    assert_same_rc_state(co.rc, py.rc)


def test_rc_form_is_kept_between_compiled_runs_and_rebuilt_after_a_python_step() -> None:
    """Consecutive compiled runs reuse the arrays (nothing ran on the Python side in between); a
    Python step, a reset or a parameter change makes the next form fresh. Numbers as the Python path."""
    py = RepetitiveControl(rc_params("lagrange", 3), FS, INNER["pi"]())
    co = RepetitiveControl(rc_params("lagrange", 3), FS, INNER["pi"]())
    start, forms = 0, []
    for run in range(5):
        refs, meas = samples(300, 40 + run, start=start)
        start += 300
        if run == 2:  # a Python-path frame on both (e.g. the guard engaged)
            for r, y in zip(refs, meas, strict=True):
                assert co.step(r, y) == pytest.approx(py.step(r, y), rel=REL, abs=1e-9)
            continue
        if run == 4:  # a parameter change between compiled frames
            py.set_period(1.1e-3)
            co.set_period(1.1e-3)
        forms.append(co.compiled_form(len(refs)))
        u_py = np.array([py.step(r, y) for r, y in zip(refs, meas, strict=True)])
        u_co = run_law(forms[-1], w_of(refs, meas))
        assert_close(u_co, u_py, float(np.max(np.abs(u_py))))
        assert_same_rc_state(co, py)
    assert forms[1] is forms[0]  # kept: no Python-side change between runs 0 and 1
    assert forms[2] is not forms[1]  # rebuilt after the Python steps of run 2
    assert forms[3] is not forms[2]  # rebuilt after set_period
