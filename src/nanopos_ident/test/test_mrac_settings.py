"""The MRAC node's ROS-free pieces (nanopos_ident.laws.mrac_settings, moved out of the node module):
its settings -> MracParams with reasons naming the field, θ_p(0) (6.1), the derived variances and
the tracking tally."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from nanopos_ident.laws.mrac import default_bounds
from nanopos_ident.laws.mrac_settings import MracSettings, TrackingTally, initial_theta
from nanopos_ident.laws.regressor import derived_with_variance
from nanopos_plant.models.presets import get_preset


def _settings() -> MracSettings:
    theta0 = initial_theta(get_preset("table_6_1_payload"))
    box = default_bounds(theta0)
    return MracSettings(theta0=theta0, bounds_lower=tuple(box.lower), bounds_upper=tuple(box.upper))


def test_default_settings_give_valid_params_and_0_switches_the_rate_guard_off() -> None:
    params = _settings().mrac_params()
    assert params.theta0 == _settings().theta0 and params.filter_cutoff_hz == 1100.0  # Table 6.2
    assert params.max_estimate_rate == math.inf
    assert replace(_settings(), max_estimate_rate=5.0).mrac_params().max_estimate_rate == 5.0


@pytest.mark.parametrize(("change", "reason"), [
    ({"theta0": (1.0, 2.0)}, r"theta0 must hold 3 values"),
    ({"max_estimate_rate": -1.0}, r"max_estimate_rate must be >= 0"),
    ({"theta0": (1e9, 1.0, 1.0)}, r"theta0 .* lies outside the bounds .* \(D.5\)"),
])
def test_bad_settings_are_refused_naming_the_field(change: dict, reason: str) -> None:
    with pytest.raises(ValueError, match=reason):
        replace(_settings(), **change).mrac_params()


def test_the_initial_estimate_of_a_payload_preset_is_its_no_payload_twins() -> None:
    # §6.5.2: the loop starts from the stage without payload and adapts to the payload
    payload, twin = get_preset("table_6_1_payload"), get_preset("table_6_1_no_payload")
    assert initial_theta(payload) == initial_theta(twin)
    b0, a1, a0 = initial_theta(twin)
    mode = twin.model.modes[0]
    assert a0 == pytest.approx(mode.natural_frequency**2)  # θ_p = (b0, a1, a0) of (6.1), a0 = ω0²


def test_derived_variances_are_the_first_order_propagation() -> None:
    # the MRAC node publishes the derived variances from its estimator's diagonal through the
    # identifier's propagation (one function, issue 22 item 3)
    theta = np.array([0.808, 77.6, 7.06e6])
    variances = np.array([1e-4, 4.0, 1e6])
    f0, zeta, gain = derived_with_variance(theta, variances)[1][3:]
    step = 1e-3 * theta  # central differences of f0, ζ, b0/a0 in each parameter (no cross terms)

    def derived(th: np.ndarray) -> np.ndarray:
        return np.array([np.sqrt(th[2]) / (2 * np.pi), th[1] / (2 * np.sqrt(th[2])), th[0] / th[2]])

    jac = np.column_stack([(derived(theta + np.eye(3)[i] * step[i]) - derived(theta - np.eye(3)[i] * step[i]))
                           / (2 * step[i]) for i in range(3)])
    expected = (jac**2) @ variances
    assert (f0, zeta, gain) == pytest.approx(tuple(expected), rel=1e-5)  # differences exact to O(step²)
    assert all(math.isnan(v) for v in derived_with_variance(np.array([1.0, 1.0, 0.0]), variances)[1][3:])


def test_the_tracking_tally_gives_the_rms_of_a_frame_and_starts_a_new_one() -> None:
    tally = TrackingTally(sum_sq=3 * 4e-12, samples=3, nonfinite=1)
    rms, samples, nonfinite = tally.frame_done()
    assert rms == pytest.approx(2e-6) and (samples, nonfinite) == (3, 1)
    assert tally.frame_done() == (0.0, 0, 0)
