"""The compiled forms of the identifiers (nanopos_plant.compiled, role "estimator") equal their Python
`update`: the same per-sample codes (projection, rejection, frozen covariance), the same θ, covariance,
previous inputs and status counters after `store()`, from a non-zero state; the Python `update` then
continues identically. The pre-filters' forms (code 0, outputs in data) equal `step` / `update`."""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import control
import numpy as np
import pytest

from nanopos_ident.laws.ekf import ContinuousEKF, EKFParams
from nanopos_ident.laws.hybrid_ekf import HybridEKF, HybridEKFParams
from nanopos_ident.laws.integral_adaptive import IntegralAdaptiveLaw, IntegralAdaptiveParams
from nanopos_ident.laws.least_squares import LeastSquaresParams, ModifiedLeastSquares
from nanopos_ident.laws.prefilters import Chapter5PrefilterParams, DiscreteFilter, signal_chain_filter
from nanopos_ident.laws.projection import (
    CODE_COVARIANCE_FROZEN,
    CODE_LOWER,
    CODE_NONFINITE,
    CODE_UPPER,
    ParameterBounds,
)
from nanopos_ident.laws.regressor import REGRESSOR_OUTPUTS, RecursiveEstimator, RegressorFilter, model_tf
from nanopos_plant.compiled import CompiledForm, run_estimator

FS = 10e3
THETA = np.array([0.808, 77.6, 7.06e6])  # Table 5.1 with payload, SI
THETA0_UM = [5e5, 7e1, 6e6]  # §5.4.3
Q2_UM = [1e-12, 1e-6, 2e5, 2e-4, 2e3]  # §5.4.3, PRBS tuning
# a box that the estimates run into: θ₀ (a0 = 6e6) lies below it and a1 is held in a narrow band
TIGHT = ParameterBounds(lower=(0.3, 70.0, 6.5e6), upper=(1.2, 80.0, 7.5e6))
# the EKFs converge fast into TIGHT; this box ends below the true a0 (7.06e6), so they press on its edge
BELOW_A0 = ParameterBounds(lower=(0.3, 50.0, 5e6), upper=(1.2, 100.0, 6.9e6))
PROJECTED = 7 * CODE_LOWER | 7 * CODE_UPPER


@pytest.fixture(scope="module")
def signals() -> dict[str, np.ndarray]:
    """u, y of a ±1 V PRBS through W_r W_a G_w (5.1) with noise; z, φ of §5.3.1 from them."""
    chain = signal_chain_filter(1e3)
    plant = control.sample_system(control.ss(chain * model_tf(THETA)), 1 / FS, "zoh")
    rng = np.random.default_rng(3)
    n = 6000
    u = np.repeat(rng.choice([-1.0, 1.0], n // 10 + 1), 10)[:n]
    y = control.forced_response(plant, T=np.arange(n) / FS, U=u).outputs + 1.26e-9 * rng.standard_normal(n)
    z, phi = RegressorFilter(Chapter5PrefilterParams().transfer_function(), chain, FS).batch(u, y)
    return {"u": u, "y": y, "z": z, "phi": phi}


def regression_inputs(s: dict[str, np.ndarray]) -> np.ndarray:
    """w = [φ₀, φ₁, φ₂, z] of RLS and the integral adaptive law."""
    return np.column_stack([s["phi"], s["z"]])


def filter_inputs(s: dict[str, np.ndarray]) -> np.ndarray:
    """w = [ũ, ỹ] = [φ₀, −φ₂] of the EKFs (§5.3.2)."""
    return np.column_stack([s["phi"][:, 0], -s["phi"][:, 2]])


def with_bad_samples(w: np.ndarray) -> np.ndarray:
    """w with a non-finite sample (rejection) in the middle."""
    w = w.copy()
    w[len(w) // 2, 0] = np.nan
    return w


def python_update(est: RecursiveEstimator, w: np.ndarray) -> int:
    """`update` with one sample w; the code the Python path records for it."""
    est.update(*((w[0:3], w[3]) if est.n_inputs == 4 else (w[0], w[1])))
    return int(est._last_code)


def record(est: RecursiveEstimator) -> dict[str, Any]:
    """What store() must hand back besides the law state."""
    return {"prev": est._prev.tolist(), "has_prev": est._has_prev, "status": est.status,
            "last_status": est.last_status, "seen": est._codes_seen, "last_code": est._last_code,
            "last_flag": est._last_flag}


def assert_same(co: RecursiveEstimator, py: RecursiveEstimator) -> None:
    # the forms call the same numba kernels with the same operands: 1e-12 relative leaves room for a
    # different instruction selection in the inlined copy, and is far below any estimation error
    np.testing.assert_allclose(co.state, py.state, rtol=1e-12, atol=0.0)
    assert record(co) == record(py)


def compare(make: Callable[[], RecursiveEstimator], w: np.ndarray, warm: int = 300,
            retune: Callable[[RecursiveEstimator], None] | None = None) -> np.ndarray:
    """Python update vs compiled form over w[warm:] in two compiled runs (tuning changed between them
    by `retune`); returns the compiled codes."""
    py, co = make(), make()
    for row in w[:warm]:  # the same non-zero state in both
        python_update(py, row)
        python_update(co, row)
    codes = []
    parts = np.array_split(np.arange(warm, len(w)), 2)
    for part_no, part in enumerate(parts):
        if part_no == 1 and retune is not None:
            retune(py)
            retune(co)
        c_py = np.array([python_update(py, row) for row in w[part]], dtype=np.int64)
        form = co.compiled_form(len(part))
        assert isinstance(form, CompiledForm) and form.role == "estimator"
        c_co = run_estimator(form, w[part])
        np.testing.assert_array_equal(c_co, c_py)  # the codes the Python path records
        assert_same(co, py)
        codes.append(c_co)
    for row in w[-50:]:  # the Python update continues from the stored state
        assert python_update(co, row) == python_update(py, row)
    assert_same(co, py)
    return np.concatenate(codes)


def assert_branches(codes: np.ndarray, frozen: bool = False) -> None:
    """The run exercised projection, rejection (and the frozen covariance) and plain samples."""
    assert np.any(codes & PROJECTED), "no projected sample"
    assert np.any(codes & CODE_NONFINITE), "no rejected sample"
    assert np.any((codes & ~CODE_COVARIANCE_FROZEN) == 0), "no plain sample"
    if frozen:
        assert np.any(codes & CODE_COVARIANCE_FROZEN), "no frozen-covariance sample"
        assert np.any((codes & CODE_COVARIANCE_FROZEN) == 0), "no sample updating the covariance"


def _rls(bound: float = 1e6, hold: str = "linear") -> ModifiedLeastSquares:
    return ModifiedLeastSquares(LeastSquaresParams.from_thesis_units(
        0.25, [1e6, 1e-1, 1e7], THETA0_UM, covariance_bound=bound, bounds=TIGHT, hold=hold), FS)


def _ial(hold: str = "linear") -> IntegralAdaptiveLaw:
    return IntegralAdaptiveLaw(IntegralAdaptiveParams.from_thesis_units(
        [5e4, 5e-1, 5e5], 2.0, 1e-3, THETA0_UM, bounds=TIGHT, hold=hold), FS)


def _ekf(hold: str = "linear") -> ContinuousEKF:
    return ContinuousEKF(EKFParams.from_thesis_units(Q2_UM, 1.6e-6, FS, THETA0_UM, bounds=BELOW_A0, hold=hold), FS)


def _hekf(hold: str = "linear", substeps: int = 4) -> HybridEKF:
    return HybridEKF(HybridEKFParams.from_thesis_units(Q2_UM, 1.6e-6, THETA0_UM, substeps=substeps, bounds=BELOW_A0,
                                                        hold=hold), FS)


@pytest.mark.parametrize("hold", ["linear", "zoh"])
def test_rls_compiled_equals_python(hold: str, signals: dict[str, np.ndarray]) -> None:
    def retune(e: Any) -> None:  # second run: R₀ just above ‖P(0)‖ = √3, so the covariance update freezes
        e.set_params(LeastSquaresParams(**{**e.params.__dict__, "forgetting_factor": 2.0, "covariance_bound": 1.7321}))

    codes = compare(lambda: _rls(hold=hold), with_bad_samples(regression_inputs(signals)), retune=retune)
    assert_branches(codes, frozen=True)


@pytest.mark.parametrize("hold", ["linear", "zoh"])
def test_integral_adaptive_law_compiled_equals_python(hold: str, signals: dict[str, np.ndarray]) -> None:
    def retune(e: Any) -> None:
        p = e.params
        e.set_params(IntegralAdaptiveParams(**{**p.__dict__, "adaptive_gain": tuple(2.0 * g for g in p.adaptive_gain)}))

    codes = compare(lambda: _ial(hold), with_bad_samples(regression_inputs(signals)), retune=retune)
    assert_branches(codes)


@pytest.mark.parametrize("hold", ["linear", "zoh"])
def test_continuous_ekf_compiled_equals_python(hold: str, signals: dict[str, np.ndarray]) -> None:
    def retune(e: Any) -> None:
        e.set_params(EKFParams(**{**e.params.__dict__, "measurement_noise": 3.0 * e.params.measurement_noise}))

    codes = compare(lambda: _ekf(hold), with_bad_samples(filter_inputs(signals)), retune=retune)
    assert_branches(codes)


@pytest.mark.parametrize("hold", ["linear", "zoh"])
def test_hybrid_ekf_compiled_equals_python(hold: str, signals: dict[str, np.ndarray]) -> None:
    def retune(e: Any) -> None:  # another sub-step count (index) and bounds (data) for the second run
        e.set_params(HybridEKFParams(**{**e.params.__dict__, "substeps": 2,
                                        "bounds": ParameterBounds((0.3, 50.0, 5e6), (1.2, 100.0, 6.95e6))}))

    codes = compare(lambda: _hekf(hold), with_bad_samples(filter_inputs(signals)), retune=retune)
    assert_branches(codes)


def test_restarted_inputs_compiled_first_sample_only_stores(signals: dict[str, np.ndarray]) -> None:
    """After `restart_inputs` the first compiled sample integrates nothing (code 0, θ kept), as in Python."""
    w = regression_inputs(signals)
    py, co = _rls(), _rls()
    for row in w[:200]:
        python_update(py, row)
        python_update(co, row)
    py.restart_inputs()
    co.restart_inputs()
    theta = co.theta
    form = co.compiled_form(1)
    assert run_estimator(form, w[200:201]).tolist() == [python_update(py, w[200])] == [0]
    np.testing.assert_array_equal(co.theta, theta)
    assert_same(co, py)
    np.testing.assert_array_equal(run_estimator(co.compiled_form(100), w[201:301]),
                                  [python_update(py, row) for row in w[201:301]])
    assert_same(co, py)


def test_codes_count_in_status_like_python() -> None:
    """Projection to the upper bound of a1 and a NaN sample: the status the compiled run leaves is the
    Python one (warn → error, reason of the latest flagged sample, counts)."""
    w = np.tile([0.0, 1e-2, 0.0, 1e3 * 1e-2], (400, 1))  # z = +1e3·(−ẇ): drives a1 up to its bound
    w[300, 3] = np.inf
    py, co = _rls(), _rls()
    c_py = [python_update(py, row) for row in w]
    c_co = run_estimator(co.compiled_form(len(w)), w)
    np.testing.assert_array_equal(c_co, c_py)
    assert np.any(c_co & (CODE_UPPER << 1))
    assert co.status == py.status and co.status.level == "error"
    assert co.status.projected_samples > 0 and co.status.rejected_samples >= 1
    assert_same(co, py)


# -- pre-filters ------------------------------------------------------------------------------------------
def _regressor_filter() -> RegressorFilter:
    return RegressorFilter(Chapter5PrefilterParams().transfer_function(), signal_chain_filter(1e3), FS)


def test_regressor_filter_compiled_equals_update(signals: dict[str, np.ndarray]) -> None:
    """z_k, φ_k at data[REGRESSOR_OUTPUTS] after each compiled sample equal `update`; states stored back."""
    u, y = signals["u"], signals["y"]
    py, co = _regressor_filter(), _regressor_filter()
    for k in range(300):  # a non-zero state in both
        py.update(u[k], y[k])
        co.update(u[k], y[k])
    form = co.compiled_form(1)
    for k in range(300, 1300):
        expected = py.update(u[k], y[k])
        assert run_estimator(form, np.array([[u[k], y[k]]])).tolist() == [0]
        got = form.data[REGRESSOR_OUTPUTS]
        # the same sums in the same order as ss_step: 1e-12 of the channel's size covers any
        # difference in instruction selection
        assert got[0] == pytest.approx(expected.z, rel=1e-12, abs=1e-12 * np.max(np.abs(signals["z"])))
        np.testing.assert_allclose(got[1:], expected.phi, rtol=1e-12, atol=1e-12 * np.max(np.abs(signals["phi"])))
    np.testing.assert_allclose(co.input_filter.state, py.input_filter.state, rtol=1e-12, atol=1e-30)
    np.testing.assert_allclose(co.output_filter.state, py.output_filter.state, rtol=1e-12, atol=1e-30)
    later_co, later_py = co.update(u[1300], y[1300]), py.update(u[1300], y[1300])  # Python continues
    np.testing.assert_allclose(later_co.phi, later_py.phi, rtol=1e-12, atol=1e-30)


def test_regressor_form_feeds_an_ekf_form(signals: dict[str, np.ndarray]) -> None:
    """The documented offsets: ũ = data[1], ỹ = −data[3] of the regressor form are the EKF form's w."""
    u, y = signals["u"], signals["y"]
    f_py, f_co = _regressor_filter(), _regressor_filter()
    e_py, e_co = _hekf(), _hekf()
    rf, ef = f_co.compiled_form(1), e_co.compiled_form(1)
    w = np.empty((1, 2))
    for k in range(800):
        r = f_py.update(u[k], y[k])
        code_py = python_update(e_py, np.array([r.u_tilde, r.y_tilde]))
        run_estimator(rf, np.array([[u[k], y[k]]]))
        w[0, 0], w[0, 1] = rf.data[1], -rf.data[3]
        assert run_estimator(ef, w).tolist() == [code_py]
    assert_same(e_co, e_py)


def test_discrete_filter_compiled_equals_step() -> None:
    """A MIMO filter (2 inputs, 2 outputs): y_k at data[0:p] after each sample, state stored back."""
    sys = control.ss([[-100.0, 20.0], [-30.0, -500.0]], [[1.0, 0.5], [0.0, 2.0]], [[1.0, 0.0], [0.3, 1.0]],
                     [[0.1, 0.0], [0.0, -0.2]])
    py, co = DiscreteFilter(sys, FS, "foh"), DiscreteFilter(sys, FS, "foh")
    rng = np.random.default_rng(5)
    u = rng.normal(size=(600, 2))
    for k in range(100):
        py.step(u[k])
        co.step(u[k])
    form = co.compiled_form(1)
    for k in range(100, 600):
        expected = py.step(u[k])
        assert run_estimator(form, u[k:k + 1]).tolist() == [0]
        np.testing.assert_allclose(form.data[0:2], expected, rtol=1e-12, atol=1e-14)  # same sums, same order
    np.testing.assert_allclose(co.state, py.state, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(co.step(u[0]), py.step(u[0]), rtol=1e-12, atol=1e-14)
