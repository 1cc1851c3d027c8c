"""Pre-filters (5.3), (6.6), the W_r W_a pair (6.2), the discrete filter kernel and the regressor."""
from __future__ import annotations

import math

import control
import numpy as np
import pytest

from nanopos_ident.laws.prefilters import (
    Chapter5PrefilterParams,
    Chapter6PrefilterParams,
    DiscreteFilter,
    relative_degree,
    signal_chain_filter,
)
from nanopos_ident.laws.regressor import (
    RegressorFilter,
    derived_parameters,
    gain_matrix_to_si,
    model_tf,
    theta_to_si,
)

FS = 10e3
THETA = np.array([0.808, 77.6, 7.06e6])  # Table 5.1 with payload, SI


def _gain(tf: control.TransferFunction, f_hz: float) -> complex:
    return complex(tf(2j * math.pi * f_hz))


def test_chapter5_prefilter_is_a_band_pass_peaking_at_450_hz() -> None:
    wp = Chapter5PrefilterParams().transfer_function()
    assert relative_degree(wp) == 2  # (5.3): HP(1st) × LP(2nd) → n* = 2
    peak = abs(_gain(wp, 450.0))
    # resonant low-pass with ζ = 0.1 peaks at ≈ 1/(2ζ) = 5; the 100 Hz high-pass passes ~0.98 at 450 Hz
    assert 4.5 < peak < 5.2
    assert abs(_gain(wp, 1.0)) < 0.02  # first-order high-pass at 100 Hz: |H(1 Hz)| ≈ 0.01
    assert abs(_gain(wp, 5e3)) < 0.01  # second-order roll-off: (450/5000)² ≈ 0.008


def test_chapter5_prefilter_rejects_bad_damping() -> None:
    with pytest.raises(ValueError, match="damping"):
        Chapter5PrefilterParams(damping=0.0).validated()


def test_chapter6_prefilter_passes_band_and_reference_fundamental() -> None:
    wp = Chapter6PrefilterParams(reference_frequency_hz=50.0).transfer_function()
    assert relative_degree(wp) >= 2  # s² W_p must be proper (§6.4.2)
    centre = math.sqrt(475.0 * 900.0)
    assert abs(_gain(wp, centre)) == pytest.approx(1.0, abs=0.02)  # Butterworth band-pass: unity at centre
    # k₂ W₂ passes f_r with gain ≈ 0.01 (W₁ adds a small tail there, far outside its band)
    assert abs(_gain(wp, 50.0)) == pytest.approx(0.01, rel=0.1)
    assert abs(_gain(wp, 200.0)) < 0.02  # between the two bands: ≥ 50× below the pass-band


def test_chapter6_prefilter_needs_order_two() -> None:
    with pytest.raises(ValueError, match="order"):
        Chapter6PrefilterParams(reference_frequency_hz=50.0, order=1).validated()
    with pytest.raises(ValueError, match="reference_frequency_hz"):
        Chapter6PrefilterParams(reference_frequency_hz=5.0).validated()


def test_discrete_filter_step_and_batch_agree_and_match_zoh_response() -> None:
    chain = signal_chain_filter(1e3)
    u = np.sin(2 * np.pi * 37.0 * np.arange(2000) / FS) + (np.arange(2000) > 500)
    f1, f2 = DiscreteFilter(chain, FS, "zoh"), DiscreteFilter(chain, FS, "zoh")
    y_batch = np.concatenate([f1.filter(u[:700])[:, 0], f1.filter(u[700:])[:, 0]])  # split into frames
    y_step = np.array([f2.step(v)[0] for v in u])
    np.testing.assert_allclose(y_batch, y_step, rtol=0, atol=1e-14)  # same compiled kernel, same numbers
    ref = control.forced_response(control.sample_system(control.ss(chain), 1 / FS, "zoh"),
                                  T=np.arange(2000) / FS, U=u).outputs
    np.testing.assert_allclose(y_batch, ref, atol=1e-12)  # python-control's own ZOH simulation


def test_regressor_satisfies_the_parametric_model_for_the_true_plant() -> None:
    chain = signal_chain_filter(1e3)
    plant = control.sample_system(control.ss(chain * model_tf(THETA)), 1 / FS, "zoh")
    rng = np.random.default_rng(1)
    u = np.repeat(rng.choice([-1.0, 1.0], 1001), 10)[:10000]
    y = control.forced_response(plant, T=np.arange(u.size) / FS, U=u).outputs
    reg = RegressorFilter(Chapter5PrefilterParams().transfer_function(), chain, FS)
    z, phi = reg.batch(u, y)
    resid = z[2000:] - phi[2000:] @ THETA
    # z = θᵀφ holds up to the first-order-hold error of the y channels, O((ωT)²) ≈ 0.2 % at 10 kHz
    assert np.std(resid) < 5e-3 * np.std(z[2000:])
    reg.reset()
    s = [reg.update(a, b) for a, b in zip(u[:300], y[:300], strict=True)]
    np.testing.assert_allclose([x.z for x in s], z[:300], rtol=1e-12, atol=1e-12)  # per-sample = batch
    assert s[10].y_tilde == pytest.approx(-phi[10, 2])


def test_regressor_rejects_prefilter_of_relative_degree_one() -> None:
    with pytest.raises(ValueError, match="relative degree"):
        RegressorFilter(control.tf([1.0, 0.0], [1.0, 100.0, 1e4]), None, FS)


def test_derived_parameters_of_table_5_1() -> None:
    d = derived_parameters(THETA)
    assert d["f0_hz"] == pytest.approx(423.0, rel=2e-3)  # Table 5.1 prints three digits
    assert d["damping"] == pytest.approx(0.0146, rel=5e-3)
    assert d["dc_gain"] == pytest.approx(0.114e-6, rel=5e-3)


def test_thesis_unit_conversion_leaves_the_normalisation_invariant() -> None:
    phi_um = np.array([0.7, -300.0, -0.05])  # [u V, −ẇ µm/s, −w µm]
    phi_si = phi_um * np.array([1.0, 1e-6, 1e-6])
    p_um = np.diag([1e6, 1e-1, 1e7])
    p_si = gain_matrix_to_si(p_um)
    assert phi_si @ p_si @ phi_si == pytest.approx(phi_um @ p_um @ phi_um, rel=1e-12)  # m² of (D.4)
    np.testing.assert_allclose(theta_to_si([5e5, 70.0, 6e6]), [0.5, 70.0, 6e6])
