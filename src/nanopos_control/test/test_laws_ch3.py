"""Chapter-3 law kernels: the stepped kernel against controller_lti(), controller_lti() against the
thesis' formulas, parameter validation and stage requirements."""
from __future__ import annotations

import math
from typing import Any

import control
import numpy as np
import pytest

from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams
from nanopos_control.laws.integral import (
    Integral,
    IntegralParams,
    integral_gain_limit,
    integral_gain_limit_from_peak,
)
from nanopos_control.laws.integral_force_feedback import (
    IntegralForceFeedback,
    IntegralForceFeedbackParams,
    force_scale,
)
from nanopos_control.laws.integral_resonant_control import (
    IntegralResonantControl,
    IntegralResonantControlParams,
)
from nanopos_control.laws.passive_shunt_damping import PassiveShuntDamping, PassiveShuntDampingParams
from nanopos_control.laws.positive_position_feedback import (
    PositivePositionFeedback,
    PositivePositionFeedbackParams,
)
from nanopos_plant.models.samples import ReferenceSample, StageSample

FS = 100e3
UM = 1e-6
LAWS: dict[str, Any] = {
    "integral": Integral(IntegralParams(1e10), FS),
    "ppf": PositivePositionFeedback(PositivePositionFeedbackParams(2.32e14, 0.564, 1470.0, 2.31e4), FS),
    "irc": IntegralResonantControl(IntegralResonantControlParams(8.75e10, 0.116e-6, 7.12e3), FS),
    "iff": IntegralForceFeedback(IntegralForceFeedbackParams(1.37e11, 15.3, 50.0), FS),
    "psd": PassiveShuntDamping(PassiveShuntDampingParams(7.5e10, 49.5e-3, 613.0), FS),
    "di": DampingIntegral(DampingIntegralParams(6.68e10, 2150.0), FS),
}


def _run(law, inputs: np.ndarray) -> np.ndarray:
    law.reset()
    out = np.empty(inputs.shape[0])
    for k, row in enumerate(inputs):
        values = dict(zip(law.measurement_channels, row[1:], strict=True))
        out[k] = law.step(ReferenceSample(float(row[0])), StageSample(**{"displacement": 0.0, **values}))
    return out


@pytest.mark.parametrize("name", sorted(LAWS))
def test_stepped_kernel_follows_continuous_law_on_each_input(name: str) -> None:
    law = LAWS[name]
    n = 400
    t = np.arange(n) / FS
    sys = control.ss(law.controller_lti())
    for j in range(sys.ninputs):
        u = np.zeros((n, sys.ninputs))
        u[:, j] = 1e-7 * np.sin(2 * np.pi * 500.0 * t)  # smooth input: Tustin ≈ continuous
        ref = control.forced_response(sys, t, u.T).outputs
        got = _run(law, u)
        scale = np.max(np.abs(ref)) + 1e-30
        # Tustin at fs = 100 kHz on a 500 Hz input and ≤ 1.5 kHz law poles: error ≪ 1 % of the peak
        assert np.max(np.abs(got - ref)) < 0.01 * scale, (name, j)


def _resp(sys, w: np.ndarray) -> np.ndarray:
    return np.asarray(control.frequency_response(sys, w).complex).reshape(-1)


def test_ppf_and_irc_match_figure_3_8_structure() -> None:
    w = 2 * np.pi * np.logspace(1, 4, 50)
    s = control.tf("s")
    for law, c_d in (
        (LAWS["ppf"], -2.32e14 / (s**2 + 2 * 0.564 * 2 * np.pi * 1470 * s + (2 * np.pi * 1470) ** 2)),  # (3.18)
        (LAWS["irc"], -8.75e10 / (s + 8.75e10 * 0.116e-6)),  # (3.23)
    ):
        c_t = -law.params.tracking_gain / s  # (3.19)/(3.24)
        k = law.controller_lti()
        np.testing.assert_allclose(_resp(k[0, 0], w), _resp(c_d * c_t, w), rtol=1e-8)  # (3.20)
        np.testing.assert_allclose(_resp(k[0, 1], w), _resp(-c_d * c_t * (1 + 1 / c_t), w), rtol=1e-8)  # (3.21)


def test_iff_matches_splitting_filters() -> None:
    w = 2 * np.pi * np.logspace(0, 4, 50)
    s = control.tf("s")
    p = LAWS["iff"].params
    c_i = p.integral_gain / s  # (3.27)
    wf = 2 * np.pi * p.split_frequency_hz
    k = LAWS["iff"].controller_lti()
    np.testing.assert_allclose(_resp(k[0, 0], w), _resp(c_i, w), rtol=1e-8)
    np.testing.assert_allclose(_resp(k[0, 1], w), _resp(-c_i * wf / (s + wf), w), rtol=1e-8)  # (3.28), (3.34)
    np.testing.assert_allclose(_resp(k[0, 2], w), _resp(c_i * p.force_scale * s / (s + wf), w), rtol=1e-8)


def test_integral_laws_are_k_over_s() -> None:
    w = np.array([10.0, 1e3])
    for name in ("integral", "psd", "di"):
        law = LAWS[name]
        k = law.controller_lti()
        np.testing.assert_allclose(_resp(k[0, 0], w), law.params.integral_gain / (1j * w), rtol=1e-12)
        np.testing.assert_allclose(_resp(k[0, 1], w), -law.params.integral_gain / (1j * w), rtol=1e-12)


@pytest.mark.parametrize(
    ("make", "field", "equation"),
    [
        (lambda: IntegralParams(-1.0).validated(), "integral_gain", "§3.4.1"),
        (lambda: PositivePositionFeedbackParams(1.0, 0.0, 1.0, 1.0).validated(), "damping_ratio", "(3.18)"),
        (lambda: IntegralResonantControlParams(1.0, math.nan, 1.0).validated(), "feedthrough", "(3.23)"),
        (lambda: IntegralForceFeedbackParams(1.0, 0.0).validated(), "force_scale", "(3.30)"),
        (lambda: PassiveShuntDampingParams(1.0, 1.0, -2.0).validated(), "shunt_resistance_ohm", "(3.36)"),
        (lambda: DampingIntegralParams(1.0, 0.0).validated(), "filter_cutoff_hz", "(3.45)"),
    ],
)
def test_invalid_params_name_field_and_equation(make, field: str, equation: str) -> None:
    with pytest.raises(ValueError, match=field) as err:
        make()
    assert equation in str(err.value)


def test_di_states_its_filter_and_rejects_cutoff_above_nyquist() -> None:
    assert LAWS["di"].stage_requirements() == {"filter_order": 2, "filter_cutoff_hz": 2150.0}
    with pytest.raises(ValueError, match="filter_cutoff_hz.*Nyquist"):
        DampingIntegral(DampingIntegralParams(1e10, 60e3), FS)


def test_psd_states_its_shunt() -> None:
    assert LAWS["psd"].stage_requirements() == {"shunt_inductance_h": 49.5e-3, "shunt_resistance_ohm": 613.0}


def test_set_params_keeps_integrator_output_and_rejects_invalid() -> None:
    law = Integral(IntegralParams(1e9), FS)
    for _ in range(10):
        before = law.step(ReferenceSample(1e-6), StageSample(0.0))
    law.set_params(IntegralParams(2e9))
    after = law.step(ReferenceSample(0.0), StageSample(0.0))  # zero error: output holds
    assert after == pytest.approx(before + 0.5 * 1e9 * 1e-6 / FS, rel=1e-9)  # Tustin's pending half-step
    with pytest.raises(ValueError):
        law.set_params(IntegralParams(0.0))
    assert law.params.integral_gain == 2e9


def test_integral_gain_limits_agree() -> None:
    beta, zeta, omega = 2.54e6 * UM, 0.0196, 2 * np.pi * 1660  # Table 3.1, mode 2
    k_star = integral_gain_limit(beta, zeta, omega)  # (3.16)
    w_p = omega * math.sqrt(1 - 2 * zeta**2)
    peak = beta / (2 * zeta * omega**2 * math.sqrt(1 - zeta**2))
    assert integral_gain_limit_from_peak(w_p, peak, zeta) == pytest.approx(k_star, rel=1e-12)  # (3.17)
    assert integral_gain_limit_from_peak(w_p, peak) < k_star


def test_force_scale_is_absolute_dc_ratio() -> None:
    assert force_scale(3.0e-8, -2.0e-9) == pytest.approx(15.0)
    with pytest.raises(ValueError, match="force_dc_gain"):
        force_scale(1.0, 0.0)
