"""Plug-in repetitive control (4.6)–(4.10): fractional-delay lines, the RC block, the closed loop
on the simulated Table 4.1 stage, and run-time period changes."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams
from nanopos_control.laws.fractional_delay import FractionalDelayLine, lagrange_coefficients, thiran_coefficients
from nanopos_control.laws.proportional_integral import TABLE_4_2, ProportionalIntegral
from nanopos_control.laws.repetitive import (
    RepetitiveControl,
    RepetitiveParams,
    filter_responses,
    gamma_response,
    q_filter,
    q_r_state_space,
    r_filter,
    wt_filter,
)
from nanopos_control.reproductions.chapter4 import chapter4_stage, reference
from nanopos_plant.models.samples import ReferenceSample, StageSample

FS = 100e3
UM = 1e-6
TAU_DELTA = 3.09e-4  # Table 4.4 order of magnitude for ω_Q = 2π·2000


# -- fractional delay ----------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["lagrange", "thiran"])
def test_delay_line_delays_by_a_fractional_number_of_samples(method: str) -> None:
    line = FractionalDelayLine(600, 123.37, method, 3)
    n = np.arange(3000)
    x = np.sin(2 * np.pi * 0.01 * n)
    y = np.empty_like(x)
    for k, xk in enumerate(x):
        y[k] = line.read()
        line.push(xk)
    ideal = np.sin(2 * np.pi * 0.01 * (n - 123.37))
    # 3rd-order interpolators at 0.01 cycles/sample: Lagrange error ~ (πΩ)⁴/…, Thiran phase-exact
    assert np.max(np.abs(y[500:] - ideal[500:])) < 1e-6


def test_interpolator_coefficients_are_exact_at_integer_delays() -> None:
    assert np.allclose(lagrange_coefficients(1.0, 3), [0, 1, 0, 0])
    assert np.allclose(lagrange_coefficients(1.4, 3).sum(), 1.0)
    a = thiran_coefficients(3.2, 3)
    assert a[0] == 1.0 and np.all(np.abs(np.roots(a)) < 1)  # stable all-pass for D > N − 1


def test_delay_change_keeps_the_history_so_the_output_is_valid_at_once() -> None:
    line = FractionalDelayLine(1000, 400.25)
    n = np.arange(3000)
    x = np.sin(2 * np.pi * n / 500.0)
    out, delays = [], []
    for k, xk in enumerate(x):
        if k == 1500:
            line.set_delay(312.6)
        delays.append(line.delay_samples)
        out.append(line.read())
        line.push(xk)
    ideal = np.sin(2 * np.pi * (n - np.asarray(delays)) / 500.0)
    assert np.max(np.abs(np.asarray(out)[1200:] - ideal[1200:])) < 1e-5  # no transient at k = 1500


def test_delay_line_rejects_delays_it_cannot_hold() -> None:
    line = FractionalDelayLine(100, 50.0)
    with pytest.raises(ValueError, match="does not fit the buffer"):
        line.set_delay(150.0)
    with pytest.raises(ValueError, match="below"):
        line.set_delay(0.5)
    assert line.delay_samples == 50.0  # nothing changed


# -- filters and the RC block -------------------------------------------------------------------
def test_filters_are_unity_gain_q_and_r_equal_inverse_wt_times_q() -> None:
    p = RepetitiveParams(period_s=0.005)
    w = 2 * np.pi * np.array([1.0, 580.0, 2000.0, 5000.0])
    q, r, wt = filter_responses(p, w)
    assert abs(q[0]) == pytest.approx(1.0, abs=1e-9)
    assert abs(q[2]) == pytest.approx(1 / math.sqrt(2), rel=1e-9)  # Butterworth −3 dB at ω_Q
    assert abs(wt[0]) == pytest.approx(1 / p.wt_gain, rel=1e-9)  # W_T(0) = 1/k_T
    assert np.allclose(r, q / wt, rtol=1e-12)  # (4.10)
    for sys, resp in ((q_filter(p), q), (r_filter(p), r), (wt_filter(p), wt)):
        assert np.allclose([complex(sys(1j * x)) for x in w], resp, rtol=1e-8)
    ss = q_r_state_space(p)
    assert np.allclose([complex(ss(1j * x)[1, 0]) for x in w], r, rtol=1e-8)


def test_rc_block_matches_gamma_in_steady_state() -> None:
    """Drive p = Γ ē with a sinusoid above ω_Q (|Q| < 1: the internal loop settles fast)."""
    p = RepetitiveParams(period_s=0.005, delay_advance_s=TAU_DELTA)
    rc = RepetitiveControl(p, FS, ProportionalIntegral(TABLE_4_2, FS))
    f0 = 3000.0
    k = np.arange(int(0.08 * FS))
    e = np.sin(2 * np.pi * f0 * k / FS)
    out = np.array([rc.plug_in(float(ek)) for ek in e])
    tail = slice(len(k) - 2000, len(k))
    basis = np.column_stack([np.sin(2 * np.pi * f0 * k[tail] / FS), np.cos(2 * np.pi * f0 * k[tail] / FS)])
    a, b = np.linalg.lstsq(basis, out[tail], rcond=None)[0]
    measured = complex(a, b)  # a sin + b cos = Im((a + jb) e^{jωt})
    w = 2 * np.pi * f0
    w_warped = 2 * FS * math.tan(w / (2 * FS))  # Q, R are Tustin-mapped; the delay line is not
    q, r, _ = filter_responses(p, np.array([w_warped]))
    d = np.exp(-1j * w * p.modified_delay_s)
    expected = complex(r[0] * d / (1 - q[0] * d))
    assert gamma_response(p, np.array([w]))[0] == pytest.approx(expected, rel=0.05)  # warping only
    assert measured == pytest.approx(expected, rel=2e-3)  # Lagrange interpolation error at 0.03 fs


@pytest.mark.parametrize(
    "changes,match",
    [({"wt_order": 8}, r"\(4.10\)"), ({"period_s": 0.2}, "max_period_s"), ({"delay_advance_s": 0.01}, "τ_δ"),
     ({"delay_filter": "sinc"}, "delay_filter"), ({"wt_gain": 0.0}, "wt_gain")],
)
def test_rc_params_reject_bad_values(changes: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        replace(RepetitiveParams(period_s=0.005), **changes).validated()


# -- closed loop ---------------------------------------------------------------------------------
def _run(law, traj, stage, n: int, errors: list[float], k_offset: int = 0) -> None:
    """Step stage + law by hand (lets a test switch the reference mid-run); records ē."""
    for k in range(n):
        r, v, a = traj.frame(k + k_offset, 1)
        y = stage.measure()
        u = law.step(ReferenceSample(float(r[0]), float(v[0]), float(a[0])), y)
        errors.append(law.last_error)
        stage.advance(u)


def _period_max(errors: list[float], start: int, n_period: int, count: int) -> np.ndarray:
    e = np.abs(np.asarray(errors[start:start + n_period * count])).reshape(count, n_period)
    return e.max(axis=1)


def _rc(period_s: float, inner=None) -> RepetitiveControl:
    inner = inner if inner is not None else ProportionalIntegral(TABLE_4_2, FS)
    return RepetitiveControl(RepetitiveParams(period_s=period_s, delay_advance_s=TAU_DELTA), FS, inner)


def test_rc_nulls_the_periodic_error_of_the_pi_loop() -> None:
    stage, traj = chapter4_stage(13.5, seed=1), reference(200.0, 13.5 * UM)
    law = _rc(1 / 200.0)
    errors: list[float] = []
    _run(law, traj, stage, 500 * 25, errors)
    per_period = _period_max(errors, 0, 500, 25)
    # PI alone leaves ≈ 6.5 µm at 200 Hz (Table 4.5: 16 µm for 27 µm); RC gets below 0.15 µm
    assert per_period[0] > 3 * UM
    assert per_period[-1] < 0.15 * UM
    assert per_period[-1] < per_period[0] / 40


def test_set_period_resizes_the_delay_line_without_a_lasting_glitch() -> None:
    n_a, n_b = 500, 400  # 200 Hz, then 250 Hz
    runs = {}
    for use_set_period in (True, False):
        stage = chapter4_stage(13.5, seed=1)
        law = _rc(1 / 200.0)
        errors: list[float] = []
        _run(law, reference(200.0, 13.5 * UM), stage, n_a * 16, errors)
        if use_set_period:
            law.set_period(1 / 250.0)
            assert law.delay_samples == pytest.approx((1 / 250.0 - TAU_DELTA) * FS)
        _run(law, reference(250.0, 13.5 * UM), stage, n_b * 16, errors, k_offset=-n_a * 16)
        runs[use_set_period] = (_period_max(errors, 0, n_a, 16), _period_max(errors, n_a * 16, n_b, 16))
    before, after = runs[True]
    # the first new period carries the old period's model (a glitch of ≤ one period) …
    assert after[0] > 2 * before[-1]
    # … after which the internal model holds the new period: decaying, and as good as before
    assert np.all(after[2:6] < after[0])
    assert after[-1] < 2 * before[-1] + 0.02 * UM  # noise floor slack
    # without set_period the 200 Hz delay cannot null a 250 Hz reference
    assert runs[False][1][-1] > 10 * after[-1]


def test_set_period_beyond_the_buffer_is_rejected_and_changes_nothing() -> None:
    law = _rc(1 / 200.0)
    delay = law.delay_samples
    with pytest.raises(ValueError, match="max_period_s"):
        law.set_period(0.2)  # default buffer: 0.05 s
    assert law.delay_samples == delay and law.params.period_s == pytest.approx(1 / 200.0)


def test_rc_plugs_into_the_di_law_too() -> None:
    """DI (§3.4.6) as the inner law: no reference prefilter, ē = r − y_m."""
    inner = DampingIntegral(DampingIntegralParams(integral_gain=6.0e9, filter_cutoff_hz=737.0), FS)
    law = _rc(1 / 100.0, inner)
    stage = chapter4_stage(13.5, seed=2)
    stage.apply_requirements(law.stage_requirements())
    errors: list[float] = []
    _run(law, reference(100.0, 13.5 * UM), stage, 1000 * 15, errors)
    per_period = _period_max(errors, 0, 1000, 15)
    # W_T was tuned for the PI loop's T̄, not DI's: measured 7.7× reduction; 5× leaves margin
    assert per_period[-1] < per_period[0] / 5
    assert np.all(np.diff(per_period[3:]) < 0.05 * UM)  # settling, not diverging


def test_rc_step_feeds_the_inner_law_y_minus_p() -> None:
    law = _rc(1 / 200.0)
    twin = ProportionalIntegral(TABLE_4_2, FS)
    rng = np.random.default_rng(3)
    for _ in range(3000):
        r, y = float(rng.normal(0, 1e-6)), float(rng.normal(0, 1e-6))
        u = law.step(ReferenceSample(r), StageSample(displacement=y))
        u_twin = twin.step(ReferenceSample(r), StageSample(displacement=y - law.last_plug_in))
        assert u == pytest.approx(u_twin, rel=1e-12, abs=1e-9)
