"""The adaptive laws of Appendix D on a simulated (5.1) plant: convergence with the thesis
tunings, per-sample = batch, projection / non-finite handling and parameter validation."""
from __future__ import annotations

from typing import Any

import control
import numpy as np
import pytest

from nanopos_ident.laws.ekf import ContinuousEKF, EKFParams
from nanopos_ident.laws.hybrid_ekf import HybridEKF, HybridEKFParams
from nanopos_ident.laws.integral_adaptive import IntegralAdaptiveLaw, IntegralAdaptiveParams
from nanopos_ident.laws.least_squares import LeastSquaresParams, ModifiedLeastSquares
from nanopos_ident.laws.prefilters import Chapter5PrefilterParams, signal_chain_filter
from nanopos_ident.laws.projection import ParameterBounds, status_from_codes
from nanopos_ident.laws.regressor import RegressorFilter, model_tf

FS = 10e3
THETA = np.array([0.808, 77.6, 7.06e6])  # Table 5.1 with payload, SI
THETA0_UM = [5e5, 7e1, 6e6]  # §5.4.3
Q2_UM = [1e-12, 1e-6, 2e5, 2e-4, 2e3]  # §5.4.3, PRBS tuning
BOUNDS = ParameterBounds.physical(FS)


@pytest.fixture(scope="module")
def prbs_signals() -> tuple[np.ndarray, np.ndarray]:
    """z, φ of §5.3.1 for 5 s of ±1 V PRBS (1 kHz bit rate) through W_r W_a G_w, 1.26 nm noise."""
    chain = signal_chain_filter(1e3)
    plant = control.sample_system(control.ss(chain * model_tf(THETA)), 1 / FS, "zoh")
    rng = np.random.default_rng(3)
    n = 50_000
    u = np.repeat(rng.choice([-1.0, 1.0], n // 10 + 1), 10)[:n]
    y = control.forced_response(plant, T=np.arange(n) / FS, U=u).outputs + 1.26e-9 * rng.standard_normal(n)
    return RegressorFilter(Chapter5PrefilterParams().transfer_function(), chain, FS).batch(u, y)


def _ial_params() -> IntegralAdaptiveParams:
    # §6.4.2's κ_f and α₀ with Γ/100: the ch.-6 Γ was tuned for 40 kHz and smaller φ
    return IntegralAdaptiveParams.from_thesis_units([5e4, 5e-1, 5e5], 2.0, 1e-3, THETA0_UM, bounds=BOUNDS)


def _rls_params() -> LeastSquaresParams:
    return LeastSquaresParams.from_thesis_units(0.25, [1e6, 1e-1, 1e7], THETA0_UM, bounds=BOUNDS)


def test_integral_adaptive_law_converges_on_prbs(prbs_signals: tuple[np.ndarray, np.ndarray]) -> None:
    z, phi = prbs_signals
    law = IntegralAdaptiveLaw(_ial_params(), FS)
    trace = law.batch(phi, z)
    final = trace.theta[-5000:].mean(axis=0)
    # b0, a0 within 1 %; a1 (low sensitivity, fig. 5.5) within 8 %: the FOH discretisation of the
    # y channels leaves an O((ωT)²) equation error that biases a1 by ≈ 3 % at 10 kHz
    np.testing.assert_allclose(final[[0, 2]], THETA[[0, 2]], rtol=0.01)
    assert final[1] == pytest.approx(THETA[1], rel=0.08)
    assert trace.status.ok
    assert np.all(np.isfinite(trace.covariance_diag[-1]))
    assert law.cost >= 0.0


def test_least_squares_moves_from_theta0_towards_the_truth(prbs_signals: tuple[np.ndarray, np.ndarray]) -> None:
    z, phi = prbs_signals
    law = ModifiedLeastSquares(_rls_params(), FS)
    trace = law.batch(phi, z)
    err0 = np.abs(trace.theta[0] / THETA - 1)
    err = np.abs(trace.theta[-1] / THETA - 1)
    # κ_f = 0.25 makes RLS slow (§5.6): after 5 s the b0 and a0 errors have shrunk by > 2×
    assert err[0] < err0[0] / 2 and err[2] < err0[2] / 2
    # ‖P‖ is checked at the start of each interval (D.3), so one step may overshoot R₀ slightly
    assert law.covariance_norm <= 1.01 * law.params.covariance_bound


@pytest.mark.parametrize("kind", ["ekf", "hekf"])
def test_ekfs_converge_fast_with_the_prbs_tuning(kind: str, prbs_signals: tuple[np.ndarray, np.ndarray]) -> None:
    z, phi = prbs_signals
    if kind == "ekf":
        est: ContinuousEKF | HybridEKF = ContinuousEKF(
            EKFParams.from_thesis_units(Q2_UM, 1.6e-6, FS, THETA0_UM, bounds=BOUNDS), FS)
    else:
        est = HybridEKF(HybridEKFParams.from_thesis_units(Q2_UM, 1.6e-6, THETA0_UM, bounds=BOUNDS), FS)
    trace = est.batch(phi[:, 0], -phi[:, 2])  # ũ, ỹ of §5.3.2
    final = trace.theta[-10000:].mean(axis=0)
    # after 4 s: within 1.5 % (b0, a0) and 5 % (a1); the continuous EKF's RK4 step of T_s leaves
    # a ≈ 0.6 % bias on b0 that the T_s/4 sub-steps of the hybrid EKF remove
    np.testing.assert_allclose(final[[0, 2]], THETA[[0, 2]], rtol=0.015)
    assert final[1] == pytest.approx(THETA[1], rel=0.05)
    assert est.state_estimate.shape == (2,)


def test_per_sample_update_equals_batch(prbs_signals: tuple[np.ndarray, np.ndarray]) -> None:
    z, phi = prbs_signals
    n = 3000
    pairs: list[tuple[Any, Any, str]] = [
        (IntegralAdaptiveLaw(_ial_params(), FS), IntegralAdaptiveLaw(_ial_params(), FS), "reg"),
        (ModifiedLeastSquares(_rls_params(), FS), ModifiedLeastSquares(_rls_params(), FS), "reg"),
        (HybridEKF(HybridEKFParams.from_thesis_units(Q2_UM, 1.6e-6, THETA0_UM), FS),
         HybridEKF(HybridEKFParams.from_thesis_units(Q2_UM, 1.6e-6, THETA0_UM), FS), "kf"),
        (ContinuousEKF(EKFParams.from_thesis_units(Q2_UM, 1.6e-6, FS, THETA0_UM), FS),
         ContinuousEKF(EKFParams.from_thesis_units(Q2_UM, 1.6e-6, FS, THETA0_UM), FS), "kf"),
    ]
    for a, b, kind in pairs:
        if kind == "reg":
            half = a.batch(phi[: n // 2], z[: n // 2])  # two frames continue each other
            rest = a.batch(phi[n // 2 : n], z[n // 2 : n])
            steps = np.array([b.update(phi[k], z[k]) for k in range(n)])
        else:
            half = a.batch(phi[: n // 2, 0], -phi[: n // 2, 2])
            rest = a.batch(phi[n // 2 : n, 0], -phi[n // 2 : n, 2])
            steps = np.array([b.update(phi[k, 0], -phi[k, 2]) for k in range(n)])
        batch = np.vstack([half.theta, rest.theta])
        np.testing.assert_array_equal(batch, steps)  # one compiled kernel behind both faces
        np.testing.assert_array_equal(a.covariance_diag, b.covariance_diag)


def test_projection_clips_and_reports_warn() -> None:
    bounds = ParameterBounds(lower=(0.1, 10.0, 1e6), upper=(2.0, 500.0, 2e7))
    law = ModifiedLeastSquares(
        LeastSquaresParams.from_thesis_units(0.25, [1e6, 1e-1, 1e7], THETA0_UM, bounds=bounds), FS)
    # a regressor that drives a1 strongly negative: z = −1e3·(−ẇ) with only the ẇ channel excited
    for _ in range(5000):
        law.update([0.0, 1e-2, 0.0], -1e3 * 1e-2)
    assert law.theta[1] == pytest.approx(10.0)  # held at the lower bound
    assert law.status.level == "warn"
    assert "a1 clipped to its lower bound" in law.status.reason


def test_non_finite_input_keeps_last_good_estimate_and_reports_error() -> None:
    law = IntegralAdaptiveLaw(_ial_params(), FS)
    law.update([1.0, 1e-3, 1e-7], 1.0)
    law.update([1.0, 1e-3, 1e-7], 1.0)
    good = law.theta
    law.update([np.nan, 0.0, 0.0], 1.0)
    np.testing.assert_array_equal(law.theta, good)
    assert law.last_status.level == "error"
    assert "non-finite" in law.status.reason
    assert law.status.rejected_samples == 1
    law.reset()
    assert law.status.ok
    np.testing.assert_allclose(law.theta, [0.5, 70.0, 6e6])  # θ₀ of §5.4.3 in SI


def test_reset_to_given_theta0() -> None:
    law = HybridEKF(HybridEKFParams.from_thesis_units(Q2_UM, 1.6e-6, THETA0_UM), FS)
    law.reset(THETA)
    np.testing.assert_allclose(law.theta, THETA)
    assert law.estimate.f0_hz == pytest.approx(423.0, rel=2e-3)  # Table 5.1 prints three digits


def test_status_codes_summary() -> None:
    st = status_from_codes(np.array([0, 0, 2, 0]))
    assert st.level == "warn" and st.projected_samples == 1 and "a1" in st.reason
    assert status_from_codes(0).ok


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: IntegralAdaptiveParams((1.0, -1.0, 1.0), 2.0, (1.0, 1.0, 1.0), (1.0, 1.0, 1.0)), "adaptive_gain"),
        (lambda: IntegralAdaptiveParams((1.0, 1.0, 1.0), 0.0, (1.0, 1.0, 1.0), (1.0, 1.0, 1.0)), "forgetting_factor"),
        (lambda: LeastSquaresParams(0.25, (1.0, 0.0, 1.0), (1.0, 1.0, 1.0)), "initial_covariance"),
        (lambda: LeastSquaresParams(0.25, (1.0, 1.0, 1.0), (1.0, 1.0, 1.0), covariance_bound=1.0),
         "covariance_bound"),
        (lambda: EKFParams((1.0,) * 5, 0.0, (1.0,) * 5, (1.0, 1.0, 1.0)), "measurement_noise"),
        (lambda: HybridEKFParams((1.0,) * 5, 1.0, (1.0,) * 5, (1.0, 1.0, 1.0), substeps=0), "substeps"),
        (lambda: ParameterBounds((1.0, 1.0, 1.0), (0.5, 2.0, 2.0)), "b0"),
    ],
)
def test_params_validation_names_the_field(make: object, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        obj = make()  # type: ignore[operator]
        obj.validated()



@pytest.mark.parametrize("make", [lambda: ModifiedLeastSquares(_rls_params(), FS),
                                  lambda: IntegralAdaptiveLaw(_ial_params(), FS)])
def test_restart_inputs_keeps_theta_and_skips_one_integration_step(
        make: Any, prbs_signals: tuple[np.ndarray, np.ndarray]) -> None:
    """After the pre-filters restart, the law must not integrate across the jump: the next update
    only stores its inputs (as the first of a record does); θ̂ is kept, and it moves on after."""
    z, phi = prbs_signals
    restarted, continued = make(), make()
    for k in range(1000):
        last = restarted.update(phi[k], z[k])
        continued.update(phi[k], z[k])
    restarted.restart_inputs()
    held = restarted.update(phi[1000], z[1000])
    np.testing.assert_array_equal(held, last)  # no step from sample 999 to 1000
    assert not np.array_equal(continued.update(phi[1000], z[1000]), last)  # the normal law did step
    assert not np.array_equal(restarted.update(phi[1001], z[1001]), held)  # and the restarted one steps again
