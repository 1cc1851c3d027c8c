"""Chapter-4 analysis: k_p* (4.19), (4.20), margins, T̄ noise, RC criteria (4.9)–(4.22), J(τ_δ)."""
from __future__ import annotations

import math
from dataclasses import replace

import control
import numpy as np
import pytest

from nanopos_control.analysis import frequency_response
from nanopos_control.analysis_ch4 import (
    OverboundingWeight,
    RCFrequencyData,
    closed_loop_weight,
    criterion_4_9,
    criterion_4_11,
    delay_tuning_cost,
    first_crossover_margins,
    measured_complementary,
    modal_response,
    optimal_delay_advance,
    pi_loop,
    pi_measures,
    proportional_gain_limit,
    rc_frequency_data,
    rc_noise,
    robust_terms,
    wt_cost,
)
from nanopos_control.laws.proportional_integral import TABLE_4_2
from nanopos_control.laws.repetitive import RepetitiveParams, filter_responses

BETA, ZETA, OMEGA = 2.17, 16.3e-3, 2 * math.pi * 704  # Table 4.1 in SI


def _max_real_pole(kp: float, wc: float) -> float:
    g = control.tf([BETA], [1, 2 * ZETA * OMEGA, OMEGA**2]) * control.tf([wc], [1, wc])
    return float(np.max(control.poles(control.feedback(kp * g, 1)).real))


def test_proportional_limit_is_the_routh_hurwitz_bound() -> None:
    wc = 2 * math.pi * 100e3
    kp_star = proportional_gain_limit(BETA, ZETA, OMEGA, wc)
    assert _max_real_pole(0.999 * kp_star, wc) < 0 < _max_real_pole(1.001 * kp_star, wc)
    with pytest.raises(ValueError, match="sensor_cutoff"):
        proportional_gain_limit(BETA, ZETA, OMEGA, 0.0)


def test_measured_complementary_is_the_loops_w_over_r_with_the_reference_filter() -> None:
    loop = pi_loop(TABLE_4_2)
    f = np.array([10.0, 300.0, 3000.0])
    t_bar = frequency_response(measured_complementary(loop), f)
    assert np.allclose(frequency_response(loop.T, f), t_bar, rtol=1e-8)  # T̄ = w/r = L̄S̄ (4.8)
    assert np.allclose(modal_response(measured_complementary(loop), f), t_bar, rtol=1e-8)


def test_first_crossover_phase_margin_differs_from_the_minimum_for_the_nominal_loop() -> None:
    m = pi_measures(replace(TABLE_4_2, integral_gain=650e6, filter_cutoff_hz=50e3))
    assert m.phase_margin_deg == pytest.approx(96.3, abs=0.1)  # thesis' reading, §4.4.1
    gm, pm, fx = first_crossover_margins(pi_loop(TABLE_4_2).loop_gain)
    assert 100 < fx < 200 and pm == pytest.approx(61.6, abs=0.1) and gm == pytest.approx(5.81, abs=0.01)


def test_optimal_tuning_damps_the_peak_and_widens_the_bandwidth() -> None:
    opt, nom = pi_measures(TABLE_4_2), pi_measures(replace(TABLE_4_2, integral_gain=650e6, filter_cutoff_hz=50e3))
    assert opt.peak_t_db < 1.0 < 17.0 < nom.peak_t_db
    assert opt.bandwidth_hz > 8 * nom.bandwidth_hz
    assert opt.sigma_w < nom.sigma_w  # "the noise contribution is slightly decreased"


def _data(t_bar: np.ndarray, rc: RepetitiveParams, w: np.ndarray, delta: np.ndarray | None = None) -> RCFrequencyData:
    q, r, wt = filter_responses(rc, w)
    return RCFrequencyData(omega=w, q=q, r=r, wt=wt, t_bar=t_bar, s_bar=1 - t_bar, delta_w=delta)


def test_criteria_vanish_when_wt_equals_t_bar() -> None:
    rc = RepetitiveParams(period_s=0.01)
    w = 2 * np.pi * np.logspace(0, 4, 500)
    _, _, wt = filter_responses(rc, w)
    data = _data(wt, rc, w)  # a loop whose T̄ is exactly W_T
    assert criterion_4_9(data) == pytest.approx(0.0, abs=1e-12)  # Q − T̄ W_T⁻¹ Q = 0
    assert criterion_4_11(data) == pytest.approx(0.0, abs=1e-12)
    delta = np.full_like(w, 0.5, dtype=complex)
    data = _data(wt, rc, w, delta)
    assert np.allclose(closed_loop_weight(data), np.abs((1 - wt) * 0.5))  # (4.13)
    lhs, rhs = robust_terms(data)
    assert np.allclose(lhs, 0, atol=1e-12) and wt_cost(data) == pytest.approx(float(np.max(rhs)))


def test_thesis_rc_tuning_is_robustly_stable_with_the_stated_weight() -> None:
    data = rc_frequency_data(RepetitiveParams(period_s=0.005), pi_loop(TABLE_4_2),
                             uncertainty=OverboundingWeight().transfer_function())
    assert criterion_4_9(data) < 1  # nominal (4.9)
    assert wt_cost(data) < 1  # robust (4.14)
    # ω_Q = 3 kHz with k_T = 0.275 violates (4.14) — "Entries marked with † … violate (4.14)"
    hot = rc_frequency_data(RepetitiveParams(period_s=0.005, q_cutoff_hz=3000.0, wt_gain=0.275),
                            pi_loop(TABLE_4_2), uncertainty=OverboundingWeight().transfer_function())
    assert wt_cost(hot) > 1


def test_delay_tuning_of_a_sinusoid_compensates_the_phase_of_q() -> None:
    """For one harmonic, |1 − Q e^{jωτ}| is least at τ = −arg Q(jω)/ω."""
    fp, n = 200.0, 4000
    rc = RepetitiveParams(period_s=1 / fp)
    sine = np.sin(2 * np.pi * np.arange(n) / n)
    tau, cost = optimal_delay_advance(sine, 1 / fp, rc)
    q = filter_responses(rc, np.array([2 * np.pi * fp]))[0][0]
    assert tau == pytest.approx(-np.angle(q) / (2 * np.pi * fp), rel=1e-6)
    rms = math.sqrt(np.mean(sine**2))
    assert cost == pytest.approx(rms * abs(1 - abs(q)), abs=1e-8)  # FFT rounding in other bins: ~1e-9
    j = delay_tuning_cost(sine, 1 / fp, rc)
    assert j(tau) < j(0.0) and j(tau) < j(2 * tau)


def test_rc_noise_bounds_bracket_the_rc_noise() -> None:
    rc = RepetitiveParams(period_s=1.0, max_period_s=1.0)
    n = rc_noise(rc, pi_loop(TABLE_4_2), modified_delay_s=0.05, points_per_comb=32)
    assert n.sigma_lower < n.sigma_rc < n.sigma_upper
    assert n.sigma_pi < n.sigma_rc  # "the noise contribution is larger when adding the RC scheme"


def test_overbounding_weight_has_the_stated_shape() -> None:
    w = OverboundingWeight().transfer_function()
    mag = np.abs(frequency_response(w, [0.1, 704.0, 2000.0, 1e5]))
    assert mag[0] == pytest.approx(0.8, rel=1e-3)  # fig. 4.2: 80 % ≈ −2 dB
    assert mag[1] < 0.4 < 0.9 < mag[2] < 1.2 < 50 < mag[3]
    with pytest.raises(ValueError, match="low_gain"):
        OverboundingWeight(low_gain=0.0).validated()
