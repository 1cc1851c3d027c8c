"""Adaptive hysteresis compensation (2.11)–(2.17) against a Coleman–Hodgdon actuator."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nanopos_control.laws.base import ControlLaw
from nanopos_control.laws.hysteresis_compensation import (
    HysteresisCompensation,
    HysteresisCompensationParams,
)
from nanopos_plant.models.hysteresis import ColemanHodgdon, table_2_1_params
from nanopos_plant.models.samples import ReferenceSample, StageSample

FS = 50e3
TRUE = table_2_1_params("5um_5hz")


def _run(law: HysteresisCompensation, seconds: float, amp: float = 5e-6, f: float = 5.0) -> np.ndarray:
    """Static actuator w = η(u_a) (no dynamics): isolates the compensation from vibration."""
    actuator = ColemanHodgdon(TRUE)
    n = int(seconds * FS)
    err = np.empty(n)
    w = 0.0
    for k in range(n):
        ph = 2 * math.pi * f * k / FS
        r, rdot = amp * math.sin(ph), amp * 2 * math.pi * f * math.cos(ph)
        u = law.step(ReferenceSample(r, rdot), StageSample(w))
        actuator.step(u, 1 / FS)
        w = actuator.eta
        err[k] = r - w
    return err


def test_law_satisfies_the_control_law_protocol_and_rejects_bad_params() -> None:
    law = HysteresisCompensation(HysteresisCompensationParams.from_hysteresis(TRUE), FS)
    assert isinstance(law, ControlLaw)
    with pytest.raises(ValueError, match="gamma/alpha"):
        HysteresisCompensationParams(0.02, 1.5e-7, 0.02 * 1.4e-7, 1.5e-7).validated()
    with pytest.raises(ValueError, match="filter_cutoff_hz"):
        HysteresisCompensationParams.from_hysteresis(TRUE, filter_cutoff_hz=0.0)


def test_observer_exact_step_matches_the_time_ode_2_13() -> None:
    p = HysteresisCompensationParams.from_hysteresis(TRUE, adapt_hysteresis=False, adapt_gain=False)
    law = HysteresisCompensation(p, FS)
    a, b, c = TRUE.a, TRUE.b, TRUE.c
    f, amp = 5.0, 5e-6

    def rhs(t: float, y: list[float]) -> list[float]:  # (2.13) with K u̇ = ṙ
        eta, rdot = y[0], amp * 2 * math.pi * f * math.cos(2 * math.pi * f * t)
        if rdot >= 0:
            return [(-a * eta - b) / (-a * eta - b + c) * rdot]
        return [(a * eta - b) / (a * eta - b + c) * rdot]

    t_end = 0.3
    sol = solve_ivp(rhs, (0, t_end), [0.0], rtol=1e-11, atol=1e-18, max_step=1e-4)
    n = int(round(t_end * FS))
    for k in range(n + 1):
        ph = 2 * math.pi * f * k / FS
        law.step(ReferenceSample(amp * math.sin(ph), 0.0), StageSample(0.0))
    # rate-independent exact step vs adaptive RK at rtol 1e-11: agreement to 1e-6 of b/a
    assert law.estimates()["eta_h"] == pytest.approx(sol.y[0, -1], abs=1e-6 * b / a)


def test_known_parameters_cancel_the_hysteresis_exactly() -> None:
    p = HysteresisCompensationParams.from_hysteresis(TRUE, adapt_hysteresis=False, adapt_gain=False)
    err = _run(HysteresisCompensation(p, FS), 0.4)
    # the exact observer inverts the exact actuator: residual is round-off, far below 1 nm
    assert np.max(np.abs(err)) < 1e-12


def test_online_rls_converges_from_another_table_2_1_row_and_cuts_the_error() -> None:
    start = table_2_1_params("2.5um_5hz")
    linear = HysteresisCompensation(HysteresisCompensationParams.from_hysteresis(start, compensate=False), FS)
    adaptive = HysteresisCompensation(HysteresisCompensationParams.from_hysteresis(start), FS)
    per = int(FS / 5.0)
    e_lin = np.max(np.abs(_run(linear, 1.2)[-per:]))
    e_hc = np.max(np.abs(_run(adaptive, 1.2)[-per:]))
    # thesis Table 2.2 gets 92 % with a real actuator; against its own model structure the
    # scheme must do at least that well after six periods
    assert 1 - e_hc / e_lin > 0.92
    est = adaptive.estimates()
    # β is best excited (slope at reversals); 2 % after 1.2 s with κ_f = 2/s
    assert est["beta"] == pytest.approx(TRUE.beta, rel=0.02)
    assert est["c"] == pytest.approx(TRUE.c, rel=0.05)  # c = γ/α sets the loop shape (2.4)
    assert set(est) >= {"alpha", "beta", "gamma", "gain", "eta_h"}


def test_linear_feedforward_gain_estimate_approaches_the_effective_gain_2_33() -> None:
    from nanopos_plant.models.hysteresis import effective_gain

    start = table_2_1_params("2.5um_5hz")
    law = HysteresisCompensation(HysteresisCompensationParams.from_hysteresis(start, compensate=False), FS)
    _run(law, 1.2)
    k_hat = law.estimates()["gain"]
    u_amp = 5e-6 / k_hat
    # least squares K vs the extremal-point K of (2.33): the two definitions differ by ~1 %
    assert k_hat == pytest.approx(effective_gain(TRUE, -u_amp, u_amp), rel=0.03)


def test_integral_augmentation_removes_a_gain_error_2_37_2_41() -> None:
    wrong = table_2_1_params("7.5um_5hz")
    base = dict(adapt_hysteresis=False, adapt_gain=False)
    plain = HysteresisCompensation(HysteresisCompensationParams.from_hysteresis(wrong, **base), FS)
    with_i = HysteresisCompensation(
        HysteresisCompensationParams.from_hysteresis(wrong, integral_gain=3e9, **base), FS
    )
    per = int(FS / 5.0)
    e_plain = np.max(np.abs(_run(plain, 0.6)[-per:]))
    e_int = np.max(np.abs(_run(with_i, 0.6)[-per:]))
    # k_i K ≈ 470 rad/s crossover: the 5 Hz discrepancy drops by about 10x; ask for 3x
    assert e_int < e_plain / 3


def test_set_params_keeps_state_and_reset_restores_initial_estimates() -> None:
    p = HysteresisCompensationParams.from_hysteresis(table_2_1_params("2.5um_5hz"))
    law = HysteresisCompensation(p, FS)
    _run(law, 0.1)
    before = law.estimates()
    law.set_params(HysteresisCompensationParams.from_hysteresis(table_2_1_params("2.5um_5hz"), forgetting_rate=0.5))
    assert law.estimates() == before
    law.reset()
    assert law.estimates()["alpha"] == pytest.approx(p.initial_alpha)
    assert law.estimates()["eta_h"] == 0.0


def test_creep_compensation_law_inverts_the_stage_creep() -> None:
    from nanopos_control.laws.creep_compensation import CreepCompensation, CreepCompensationParams
    from nanopos_plant.models.creep import Creep, CreepParams

    creep_params = CreepParams.from_fractions((0.02, 0.03), (0.1, 2.0))
    gain, fs = 0.15e-6, 1e3
    law = CreepCompensation(CreepCompensationParams(gain, creep_params), fs)
    creep = Creep(creep_params)
    w = []
    for _ in range(4000):
        u = law.step(ReferenceSample(1e-6), StageSample(0.0))
        w.append(gain * (u + creep.step(u, 1 / fs)))
    # Tustin inverse vs exact-ZOH creep: mismatch O((dt/τ)²) of the 5 % creep, settled after 4 s
    assert np.max(np.abs(np.array(w[10:]) - 1e-6)) < 2e-9


def test_estimate_variances_start_at_the_initial_covariance_in_si_and_shrink_with_data() -> None:
    p = HysteresisCompensationParams.from_hysteresis(table_2_1_params("2.5um_5hz"))
    law = HysteresisCompensation(p, FS)
    start = law.estimate_variances()
    # P(0) = p_0 I on θ/θ(0) (µm units): var = p_0 θ(0)² in SI (D.3); P_K(0) likewise on K/K(0)
    assert start["alpha"] == pytest.approx(p.initial_covariance * p.initial_alpha**2, rel=1e-12)
    assert start["beta"] == pytest.approx(p.initial_covariance * p.initial_beta**2, rel=1e-12)
    assert start["gamma"] == pytest.approx(p.initial_covariance * p.initial_gamma**2, rel=1e-12)
    assert start["gain"] == pytest.approx(p.gain_initial_covariance * p.initial_gain**2, rel=1e-12)
    _run(law, 0.6)  # three periods of the 5 Hz sinusoid: every parameter excited
    after = law.estimate_variances()
    assert all(0 < after[name] < start[name] for name in ("alpha", "beta", "gamma")), (start, after)
