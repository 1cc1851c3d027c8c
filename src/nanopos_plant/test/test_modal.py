"""The modal model (3.2)–(3.4): state space, transfer function and closed forms agree."""
from __future__ import annotations

import math

import control
import numpy as np
import pytest

from nanopos_plant.models.modal import ChargeModel, ForceSensorModel, ModalModel, Mode
from nanopos_plant.models.presets import get_preset


def _table_3_1() -> ModalModel:
    return get_preset("table_3_1").model


def test_state_space_matches_closed_form_3_2_at_100_frequencies() -> None:
    model = _table_3_1()
    omega = 2 * np.pi * np.logspace(1, 4.5, 100)
    ss = model.state_space().frequency_response(omega).complex.ravel()
    tf = model.transfer_function().frequency_response(omega).complex.ravel()
    analytic = model.frequency_response(omega)
    # both are exact rational evaluations of the same (3.2): only rounding differs
    np.testing.assert_allclose(ss, analytic, rtol=1e-9)
    np.testing.assert_allclose(tf, analytic, rtol=1e-6)  # tf addition forms a degree-6 polynomial: looser


def test_residual_is_a_direct_feedthrough() -> None:
    model = ModalModel(modes=(Mode(1e3, 0.02, 2 * math.pi * 500),), residual=1e-9).validated()
    assert model.state_space().D[0, 0] == pytest.approx(1e-9)
    assert model.dc_gain() == pytest.approx(1e3 / (2 * math.pi * 500) ** 2 + 1e-9)


def test_charge_and_force_models_follow_3_3_and_3_4() -> None:
    model = _table_3_1()
    assert model.charge is not None and model.force is not None
    omega = 2 * np.pi * np.array([50.0, 1660.0, 7000.0])
    gw = model.frequency_response(omega)
    gq = model.charge_state_space().frequency_response(omega).complex.ravel()
    gf = model.force_state_space().frequency_response(omega).complex.ravel()
    cp, alpha = model.charge.capacitance, model.charge.coupling
    ks, kf = model.force.sensor_gain, model.force.feedthrough
    np.testing.assert_allclose(gq, cp * (1 + alpha * gw), rtol=1e-9)  # (3.3)
    np.testing.assert_allclose(gf, ks * (gw - kf), rtol=1e-9)  # (3.4)


def test_step_response_closed_form_matches_simulation() -> None:
    model = _table_3_1()
    t = np.linspace(0, 0.01, 2001)
    sim = control.step_response(model.state_space(), t).outputs
    # step_response discretises exactly for a step input: agreement to rounding, 1e-6 of G_w(0) margin
    np.testing.assert_allclose(model.step_response(t), sim, atol=1e-6 * model.dc_gain())


def test_from_polynomial_recovers_table_5_1_frequency_and_damping() -> None:
    mode = Mode.from_polynomial(b0=0.808, a0=7.06e6, a1=77.6)
    assert mode.frequency_hz == pytest.approx(423, abs=0.5)  # Table 5.1 prints f0 = 423 Hz
    assert mode.damping == pytest.approx(0.0146, abs=5e-5)  # Table 5.1 prints zeta = 0.0146


@pytest.mark.parametrize(
    "bad, field",
    [
        (Mode(1.0, 0.0, 100.0), "damping"),
        (Mode(1.0, 0.1, -1.0), "natural_frequency"),
        (Mode(float("nan"), 0.1, 1.0), "gain"),
    ],
)
def test_invalid_mode_names_the_field(bad: Mode, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        ModalModel(modes=(bad,)).validated()


def test_invalid_charge_and_force_name_the_field() -> None:
    mode = Mode(1.0, 0.1, 100.0)
    with pytest.raises(ValueError, match="capacitance"):
        ModalModel(modes=(mode,), charge=ChargeModel(-1.0, 1.0)).validated()
    with pytest.raises(ValueError, match="sensor_gain"):
        ModalModel(modes=(mode,), force=ForceSensorModel(0.0, 1.0)).validated()
    with pytest.raises(ValueError, match="at least one"):
        ModalModel(modes=()).validated()
