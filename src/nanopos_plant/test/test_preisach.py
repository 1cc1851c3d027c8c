"""Discrete Preisach model (C.3)–(C.7): relays, wiping-out, congruency, least-squares fit."""
from __future__ import annotations

import numpy as np
import pytest

from nanopos_plant.models.hysteresis import simulate, table_2_1_params
from nanopos_plant.models.preisach import (
    Preisach,
    PreisachParams,
    fit_weights,
    relay_states,
    simulate_preisach,
)


def _uniform(levels: int = 10) -> PreisachParams:
    n_q = levels * (levels + 1) // 2
    return PreisachParams(-10.0, 10.0, levels, tuple([0.01e-6] * n_q), linear_gain=0.15e-6).validated()


def test_validated_checks_weight_count() -> None:
    with pytest.raises(ValueError, match="n_q = n_h\\(n_h\\+1\\)/2 = 15"):
        PreisachParams(-1.0, 1.0, 5, (0.0,) * 14).validated()
    assert _uniform(50).relay_count == 1275  # fig. C.5: 50 levels, 1275 relays


def test_saturation_sets_every_relay_and_wiping_out_forgets_inner_extrema() -> None:
    model = Preisach(_uniform())
    model.step(10.0, 0.0)
    assert np.all(model.relays == 1.0)
    model.step(-10.0, 0.0)
    assert np.all(model.relays == -1.0)
    # a minor extremum inside a larger excursion is wiped out by the larger one
    a = simulate_preisach(_uniform(), [-10, 4, -2, 3, 8, 0])[-1]
    b = simulate_preisach(_uniform(), [-10, 8, 0])[-1]
    assert a == pytest.approx(b, abs=1e-18)


def test_minor_loops_with_equal_extrema_are_congruent() -> None:
    cycle = [1.0, 5.0, 1.0]
    a = simulate_preisach(_uniform(), [-10.0, *cycle, *cycle])
    b = simulate_preisach(_uniform(), [10.0, -10.0, 6.0, 1.0, *cycle])  # other history, same extrema
    shape_a = a[-3:] - a[-3]
    shape_b = b[-3:] - b[-3]
    assert np.allclose(shape_a, shape_b, atol=1e-18)


def test_disturbance_gives_the_preisach_output_through_the_linear_gain() -> None:
    params = _uniform()
    model = Preisach(params)
    for u in (3.0, -4.0, 7.0):
        d_u = model.step(u, 1e-5)
        assert params.linear_gain * (u + d_u) == pytest.approx(model.eta, rel=1e-12)  # (2.34)


def test_least_squares_fit_reproduces_a_preisach_record_exactly() -> None:
    rng = np.random.default_rng(1)
    truth = PreisachParams(-10.0, 10.0, 8, tuple(rng.uniform(0, 0.02e-6, 36)), reversible_gain=0.1e-6)
    u = np.concatenate([10 * np.sin(np.linspace(0, 2 * np.pi, 200)) * np.linspace(1, 0.1, 200)] * 3)
    eta = simulate_preisach(truth, u)
    fit = fit_weights(u, eta, -10.0, 10.0, 8)
    # the record's own relay matrix: the least-squares solution reproduces it to round-off
    assert np.max(np.abs(simulate_preisach(fit, u) - eta)) < 1e-6 * np.max(np.abs(eta))
    assert relay_states(u, -10.0, 10.0, 8).shape == (u.size, 36)


def test_fit_to_a_coleman_hodgdon_loop_fig_c_5() -> None:
    p = table_2_1_params("5um_5hz")
    u_amp = 5e-6 / p.gain
    cycle = u_amp * np.sin(2 * np.pi * np.arange(400) / 400)
    u = np.tile(cycle, 3)
    eta = simulate(p, u)
    # the first cycle (virgin curve, not a Preisach response) only sets the relay history
    fit = fit_weights(u, eta, -1.05 * u_amp, 1.05 * u_amp, 30, first_sample=400)
    model_eta = simulate_preisach(fit, u)[-400:]
    # CH is not a Preisach operator and 30 levels make a 2.3 V staircase: the min-norm fit
    # stays within 0.066 µm (1.3 % of the 5 µm range); 0.08 µm leaves margin
    assert np.max(np.abs(model_eta - eta[-400:])) < 0.08e-6
