"""Coleman–Hodgdon model: both forms, branch solutions, loop work, effective gain, harmonics."""
from __future__ import annotations

import math

import numpy as np
import pytest

from nanopos_plant.models.hysteresis import (
    ColemanHodgdon,
    ColemanHodgdonParams,
    StationaryLoop,
    effective_gain,
    eta_h_after,
    integrate_time_domain,
    loop_work,
    simulate,
    table_2_1_names,
    table_2_1_params,
)

P = table_2_1_params("5um_5hz")
U_AMP = 5e-6 / P.gain  # V, the voltage amplitude of the 5 µm row


def test_validated_rejects_parameters_breaking_section_2_2_1() -> None:
    with pytest.raises(ValueError, match="gamma/alpha > beta"):
        ColemanHodgdonParams(alpha=0.02, beta=1.5e-7, gamma=0.02 * 1.4e-7).validated()
    with pytest.raises(ValueError, match="gamma/alpha <= 2\\*beta"):
        ColemanHodgdonParams(alpha=0.02, beta=1.5e-7, gamma=0.02 * 3.1e-7).validated()
    with pytest.raises(ValueError, match="alpha must be > 0"):
        ColemanHodgdonParams(alpha=-0.02, beta=1.5e-7, gamma=4e-9).validated()
    with pytest.raises(ValueError, match="linear_gain"):
        ColemanHodgdonParams(alpha=0.02, beta=1.5e-7, gamma=4e-9, linear_gain=-1.0).validated()


def test_all_table_2_1_sets_satisfy_the_conditions() -> None:
    for name in table_2_1_names():
        p = table_2_1_params(name)
        assert p.b > 0 and p.c <= 2 * p.beta


def test_original_and_reformulated_forms_give_the_same_output() -> None:
    f = 1.0
    t = np.linspace(0.0, 2.0, 801)

    def u(tt: float) -> float:
        return U_AMP * math.sin(2 * math.pi * f * tt)

    def udot(tt: float) -> float:
        return 2 * math.pi * f * U_AMP * math.cos(2 * math.pi * f * tt)

    eta_1 = integrate_time_domain(P, t, u, udot, form="original")
    eta_2 = integrate_time_domain(P, t, u, udot, form="reformulated")
    eta_exact = simulate(P, [u(tt) for tt in t])
    scale = np.max(np.abs(eta_1))
    # both integrated at rtol 1e-10; 1e-7 of the range leaves room for the |u̇| kinks
    assert np.max(np.abs(eta_1 - eta_2)) < 1e-7 * scale
    # the exact branch step is rate-independent, so sampling cannot add error
    assert np.max(np.abs(eta_1 - eta_exact)) < 1e-7 * scale


def test_step_matches_branch_solutions_2_18_2_19_from_any_state() -> None:
    from nanopos_plant.models.hysteresis import branch_decreasing, branch_increasing

    u0, eta0 = 3.0, 0.4e-6
    eta_h0 = eta0 - P.c * u0
    assert P.c * 10.0 + eta_h_after(P, eta_h0, 7.0) == pytest.approx(
        float(branch_increasing(P, 10.0, u0, eta0)), rel=1e-12
    )
    assert P.c * -5.0 + eta_h_after(P, eta_h0, -8.0) == pytest.approx(
        float(branch_decreasing(P, -5.0, u0, eta0)), rel=1e-12
    )


def test_simulated_stationary_loop_equals_closed_form_branches_and_work() -> None:
    n = 2000
    u_cycle = U_AMP * np.sin(2 * np.pi * np.arange(n) / n)
    u = np.tile(u_cycle, 8)
    eta = simulate(P, u)[-n:]  # last cycle: stationary
    loop = StationaryLoop(P, -U_AMP, U_AMP)
    rising = np.gradient(u_cycle) > 0
    expected = np.where(rising, loop.eta_increasing(u_cycle), loop.eta_decreasing(u_cycle))
    # 8 cycles with a·2U ≈ 1.4 per half cycle: transient decays by e^{-1.4·15} ≈ 1e-9 of b/a
    assert np.max(np.abs(eta - expected)) < 1e-6 * np.max(np.abs(eta))
    closed = np.append(u_cycle, u_cycle[0])
    eta_closed = np.append(eta, eta[0])
    work = -np.trapezoid(eta_closed, closed)  # W = −∮ η du
    # trapezoid on 2000 points per loop: relative quadrature error well below 1e-4
    assert work == pytest.approx(loop_work(P, -U_AMP, U_AMP), rel=1e-4)
    assert work > 0


def test_effective_gain_2_33_recovers_table_2_1_gain_column() -> None:
    amplitudes = {"2.5um_5hz": 2.5e-6, "5um_2.5hz": 5e-6, "5um_5hz": 5e-6, "7.5um_5hz": 7.5e-6}
    for name, amp in amplitudes.items():
        p = table_2_1_params(name)
        u_amp = amp / p.gain
        # the thesis fitted K separately by least squares; (2.33) agrees to the printed 3 digits ±1%
        assert effective_gain(p, -u_amp, u_amp) == pytest.approx(p.gain, rel=0.01)


def test_disturbance_reproduces_the_hysteresis_output_through_the_linear_gain() -> None:
    params = P.with_linear_gain(0.15e-6)
    model = ColemanHodgdon(params)
    for value in (10.0, 25.0, -5.0, 12.0, -30.0):
        d_u = model.step(value, 2e-5)
        assert params.gain * (value + d_u) == pytest.approx(model.eta, rel=1e-12)  # (2.34)
    model.reset()
    assert model.eta == 0.0 and model.u == 0.0


def test_sinusoid_gives_odd_harmonics_only_fig_2_7() -> None:
    n = 4096
    u_cycle = U_AMP * np.sin(2 * np.pi * np.arange(n) / n)
    eta = simulate(P, np.tile(u_cycle, 6))[-n:]
    spectrum = np.abs(np.fft.rfft(eta)) / n
    fundamental = spectrum[1]
    odd = spectrum[3:12:2]
    even = spectrum[2:12:2]
    # stationary CH response is half-wave antisymmetric: even harmonics vanish to round-off
    # (1e-8 relative from summing ~25k float steps; 1e-6 leaves margin)
    assert np.max(even) < 1e-6 * fundamental
    assert odd[0] > 1e-3 * fundamental  # a linear model would have no 3rd harmonic at all


def test_a_table_2_1_row_on_another_stage_keeps_its_relative_shape():
    # Moving a row to a stage of gain G0: the loop scales by G0/K, so eta/G0 - u (= d_u, 2.36) is unchanged.
    from nanopos_plant.models.hysteresis import simulate, table_2_1_params

    row = table_2_1_params("5um_5hz")
    moved = row.on_stage(0.0358e-6)
    u = 60.0 * np.sin(np.linspace(0.0, 4.0 * np.pi, 4001))
    d_row = simulate(row, u) / row.gain - u
    d_moved = simulate(moved, u) / moved.gain - u
    assert moved.gain == 0.0358e-6 and moved.alpha == row.alpha
    np.testing.assert_allclose(d_moved, d_row, rtol=1e-9, atol=1e-9 * np.max(np.abs(d_row)))
