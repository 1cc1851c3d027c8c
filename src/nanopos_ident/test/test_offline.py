"""identify(): identification of (5.1) from recorded arrays (the kernel of `nanopos ident BAG`)."""
from __future__ import annotations

import control
import numpy as np
import pytest

from nanopos_ident.laws.prefilters import butterworth_lowpass, signal_chain_filter
from nanopos_ident.laws.regressor import model_tf
from nanopos_ident.offline import METHODS, identify

FS = 10e3
THETA = np.array([1.07, 86.8, 9.21e6])  # Table 5.1 without payload, SI
NOISE = 1.26e-9  # m RMS (Table 5.2 caption)


@pytest.fixture(scope="module")
def record() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """4 s of ±1 V PRBS through W_r G_w W_a (command u, actuator voltage W_r u, measured y)."""
    n = 40_000
    t = np.arange(n) / FS
    rng = np.random.default_rng(7)
    u = np.repeat(rng.choice([-1.0, 1.0], n // 10 + 1), 10)[:n]
    plant = control.sample_system(control.ss(signal_chain_filter(1e3) * model_tf(THETA)), 1 / FS, "zoh")
    y = control.forced_response(plant, T=t, U=u).outputs + NOISE * rng.standard_normal(n)
    w_r = control.sample_system(control.ss(butterworth_lowpass(1e3)), 1 / FS, "zoh")
    u_act = control.forced_response(w_r, T=t, U=u).outputs
    return t, u, u_act, y


@pytest.mark.parametrize("method", METHODS)
def test_identify_recovers_the_mode_and_fits_the_response(
    method: str, record: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
) -> None:
    t, u, _, y = record
    res = identify(t, u, y, method=method, sample_rate_hz=FS, excitation="prbs")
    est = res.windows[-1].estimate  # mean over the last quarter (3–4 s)
    # RLS with κ_f = 0.25 is still converging after 3 s (§5.6 "rather slow"; θ₀ starts 53 % low
    # on b₀): only "well on its way" for it
    tol = 0.35 if method == "rls" else 0.02
    assert est.a0 == pytest.approx(THETA[2], rel=tol)
    assert est.b0 == pytest.approx(THETA[0], rel=tol)
    assert est.f0_hz == pytest.approx(483.0, rel=tol)  # Table 5.1, without payload
    assert res.status.level in ("ok", "warn")
    assert res.trace.theta.shape == (t.size, 3)
    assert np.all(np.isfinite(res.final.covariance_diag))
    # the response with the mean estimates is within 5 % RMS of the measurement (noise alone is
    # < 1 %; a₁ errors of a few % move the resonance peak). RLS, still converging, has its
    # resonance off by ~10 %, which puts its response out of phase: no RMSE bound for it here.
    if method != "rls":
        assert res.rmse_m < 0.05 * res.windows[-1].measured_rms_m
    td, thd = res.decimated(10.0)
    assert thd.shape == (40, 3) and td[0] == pytest.approx(0.05, abs=1e-3)  # mean of 0..0.1 s


def test_identify_with_actuator_voltage_input_uses_w_a_only(
    record: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
) -> None:
    t, _, u_act, y = record
    res = identify(t, u_act, y, method="hekf", excitation="prbs", input_point="actuator")
    assert res.sample_rate_hz == pytest.approx(FS)  # inferred from the time stamps
    assert res.windows[-1].estimate.a0 == pytest.approx(THETA[2], rel=0.02)
    # W_r counted twice would shift the phase by ~50° at 480 Hz: the RMSE would exceed 50 %
    assert res.rmse_m < 0.05 * res.windows[-1].measured_rms_m


def test_identify_evaluation_windows_and_default_notes(
    record: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
) -> None:
    t, u, _, y = record
    res = identify(t, u, y, method="ial", evaluation_windows=[(1.0, 2.0), (3.0, 4.0)])
    assert [(w.start_s, w.stop_s) for w in res.windows] == [(1.0, 2.0), (3.0, 4.0)]
    assert any("IAL gain" in n for n in res.notes)


def test_identify_rejects_bad_input(record: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]) -> None:
    t, u, _, y = record
    with pytest.raises(ValueError, match="method"):
        identify(t, u, y, method="kalman")
    with pytest.raises(ValueError, match="equal lengths"):
        identify(t, u[:-1], y)
    with pytest.raises(ValueError, match="unknown tuning"):
        identify(t, u, y, forgeting_factor=0.1)
    t_bad = t.copy()
    t_bad[100:] += 0.5e-4  # one sample interval 50 % too long
    with pytest.raises(ValueError, match="uniformly sampled"):
        identify(t_bad, u, y)
    with pytest.raises(ValueError, match="window"):
        identify(t, u, y, evaluation_windows=[(10.0, 11.0)])
