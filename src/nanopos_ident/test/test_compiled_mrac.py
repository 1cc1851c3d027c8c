"""The compiled form of the chapter 6 MRAC (issue 21 item 1) equals its Python `step`.

The signals are recorded once from a closed loop on the Python path (the Table 6.1 stage, the MRAC
starting from wrong estimates, the payload attached half-way), then fed open-loop to two identical
laws: one stepped by `ModelReferenceAdaptiveControl.step`, one by its compiled form. Outputs and
every state the node or a reproduction reads (θ_p, the θ_p in use, θ̄_c, the adaptive law's state and
counts, the status with its reason, the filter bank, the frame buffer, the regressor filters, the
last trace) must agree after every frame, and the Python step must continue identically.

Tolerances: the adaptive law and the regressor filters run the same njit kernels on the same buffer
(bit-identical given the same u_k), but the control law's dot products are summed in another order
than numpy's BLAS and the (E.6) solve may come from another LAPACK build: relative differences of
~1e-16 per sample, which the law's integrator and the adaptive law's memory carry along (observed
≤ 1e-11 relative over 10 000 samples). rtol 1e-8 is three orders above that and ten below anything
a control decision could see.
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from numba import njit, types

from nanopos_ident.laws.mrac import ModelReferenceAdaptiveControl, MracParams
from nanopos_ident.laws.mrac_settings import TrackingPort, TrackingTally
from nanopos_ident.laws.projection import ParameterBounds
from nanopos_ident.laws.regressor import theta_from_model
from nanopos_plant.compiled import LAW_FUNCTION, LAW_INPUTS, CompiledForm, compiled_form, run_law, w_index
from nanopos_plant.loop import ClosedLoop
from nanopos_plant.models.presets import get_preset
from nanopos_plant.models.samples import ReferenceSample, StageSample
from nanopos_plant.models.stage import SimulatedStage
from nanopos_plant.models.trajectories import ModifiedTriangle

FS = 40e3  # §6.5.1
FRAME = 1000
N_FRAMES = 12
PAYLOAD_FRAME = 6  # the payload goes on before this frame (§6.5.2, fig. 6.8, shortened)
RTOL = 1e-8  # see the module docstring
RANK_SAMPLES = 1000  # samples after which R of (D.5) is well conditioned on these signals (25 ms)
COL_R, COL_Y = w_index("r"), w_index("displacement")


def table_6_1_theta(config: str) -> tuple[float, float, float]:
    mode = get_preset(f"table_6_1_{config}").model.modes[0]
    b0, a1, a0 = (float(v) for v in theta_from_model(mode.gain, mode.damping, mode.natural_frequency))
    return b0, a1, a0


NO_PAYLOAD = table_6_1_theta("no_payload")
WRONG = (0.7 * NO_PAYLOAD[0], 0.5 * NO_PAYLOAD[1], 0.8 * NO_PAYLOAD[2])  # chapter6.START_FACTORS


@functools.lru_cache(maxsize=1)
def recorded_w() -> np.ndarray:
    """w = LAW_INPUTS of a closed-loop MRAC run on the Python path, payload on at PAYLOAD_FRAME."""
    stage = SimulatedStage(get_preset("table_6_1_no_payload").config, sample_rate_hz=FS, seed=3)
    law = ModelReferenceAdaptiveControl(MracParams(theta0=WRONG), FS)
    loop = ClosedLoop(stage, ModifiedTriangle(3e-6, 50.0, FS, linear_fraction=1.0), feedback=[law],
                      frame_size=FRAME, compiled=False)
    rows = []
    for i in range(N_FRAMES):
        if i == PAYLOAD_FRAME:
            loop.schedule(lambda: stage.set_payload(True))
        f = loop.run_frame()
        law.update_controller()
        rows.append(np.column_stack([f.r, f.rdot, f.rddot, f.displacement, f.force_voltage, f.charge,
                                     f.shunt_voltage, f.applied_voltage, f.true_displacement]))
    w = np.ascontiguousarray(np.vstack(rows))
    assert w.shape == (N_FRAMES * FRAME, len(LAW_INPUTS)) and not loop.last_frame_compiled
    return w


def python_frame(law: ModelReferenceAdaptiveControl, w: np.ndarray, port: Any = None) -> np.ndarray:
    step = law.step if port is None else port.step
    return np.array([step(ReferenceSample(*row[:3]), StageSample(*row[3:])) for row in w])


F1, I1, F2 = types.float64[::1], types.int64[::1], types.float64[:, ::1]


@njit(types.void(LAW_FUNCTION, F1, I1, F2, F1))  # not cached: a test module's import name varies
def _drive(step: Any, data: np.ndarray, index: np.ndarray, w: np.ndarray, out: np.ndarray) -> None:
    """compiled._run_law with the step typed as a first-class function, called by address (run_law's
    driver types it as a Dispatcher and compiles the whole MRAC step again in every process)."""
    row = np.empty(w.shape[1])
    for k in range(w.shape[0]):
        for j in range(w.shape[1]):
            row[j] = w[k, j]
        out[k] = step(data, index, row)


def run_cached(form: CompiledForm, w: np.ndarray) -> np.ndarray:
    out = np.empty(w.shape[0])
    _drive(form.step, form.data, form.index, np.ascontiguousarray(w), out)
    form.finish()
    return out


def close(a: Any, b: Any, what: str) -> None:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = float(np.max(np.abs(b))) if b.size and np.all(np.isfinite(b)) else 0.0
    np.testing.assert_allclose(a, b, rtol=RTOL, atol=RTOL * scale + 1e-300, err_msg=what)


def assert_same(co: ModelReferenceAdaptiveControl, py: ModelReferenceAdaptiveControl) -> None:
    """Every state a reader sees after a frame; counters, codes and reasons exactly."""
    assert co.status == py.status
    assert (co._k, co._k_mapped, co._n_buf) == (py._k, py._k_mapped, py._n_buf)
    assert (co._last_counts, co._total_counts) == (py._last_counts, py._total_counts)
    assert co._pending[-1:] == py._pending[-1:] and {lvl for lvl, _ in co._pending} == {lvl for lvl, _ in py._pending}
    close(co._x, py._x, "filter bank and integrator")
    close(co._u_last, py._u_last, "held command")
    close(co._buf[:py._n_buf], py._buf[:py._n_buf], "frame buffer")
    close(co.regressor.input_filter.state, py.regressor.input_filter.state, "W_r W_a W_p u filter")
    close(co.regressor.output_filter.state, py.regressor.output_filter.state, "W_p y filters")
    ce, pe = co.estimator, py.estimator
    assert (ce._has_prev, ce._n_proj, ce._n_rej, ce._n_frozen, ce._codes_seen, ce._last_code, ce._last_flag) == (
        pe._has_prev, pe._n_proj, pe._n_rej, pe._n_frozen, pe._codes_seen, pe._last_code, pe._last_flag)
    assert ce.status == pe.status
    close(ce._prev, pe._prev, "adaptive law's previous inputs")
    for lo, hi in ((0, 3), (3, 12), (12, 15), (15, 16), (16, 17)):  # θ, R, Q, S, W each on its own scale
        close(ce.state[lo:hi], pe.state[lo:hi], f"adaptive law state [{lo}:{hi}]")
    close(co.controller_theta_p, py.controller_theta_p, "θ_p in use")
    cd, pd = co.design, py.design
    for name in ("theta1", "theta2", "theta3", "c0"):
        close(getattr(cd, name), getattr(pd, name), f"θ̄_c {name}")
    close(co._gains.w_x, py._gains.w_x, "w_x")
    close([co._gains.w_y, co._gains.den], [py._gains.w_y, py._gains.den], "w_y, den")
    # the reads that flush the buffer come last (both sides flush the same samples)
    tc, tp = co.last_trace, py.last_trace
    assert (tc is None) == (tp is None)
    # The reported covariance σ̂² T_s R⁻¹ is rounding noise while R is still (near) rank-deficient: right
    # after a restart of the adaptive law R = Σ φφᵀ/m² of a few samples, det R ≈ 0 and 1e-16 in R moves
    # R⁻¹ by O(1). It is compared from RANK_SAMPLES samples after the law's (re)start on.
    since_start = pe._codes_seen
    if tp is not None:
        assert np.array_equal(tc.codes, tp.codes)
        close(tc.theta, tp.theta, "last trace θ")
        first = since_start - len(tp)  # samples the law had seen before the block's first row
        rows = np.arange(len(tp)) + first >= RANK_SAMPLES
        close(tc.covariance_diag[rows], tp.covariance_diag[rows], "last trace covariance")
    close(co.theta_p, py.theta_p, "θ_p")
    if pe._codes_seen >= RANK_SAMPLES:
        close(co.estimator.covariance_diag, py.estimator.covariance_diag, "covariance diagonal")


def twin(params: MracParams, warm: np.ndarray) -> tuple[ModelReferenceAdaptiveControl, ModelReferenceAdaptiveControl]:
    """Two identical laws brought to the same non-zero state by the Python step."""
    py, co = ModelReferenceAdaptiveControl(params, FS), ModelReferenceAdaptiveControl(params, FS)
    python_frame(py, warm)
    python_frame(co, warm)
    return py, co


def run_frames(py: Any, co: Any, w: np.ndarray, frame: int, runner: Any = run_cached,
               update: bool = True) -> list[str]:
    """Frame by frame: the Python step on py, the compiled form on co; compared after each frame and
    after the frame boundary's update_controller()."""
    levels = []
    for at in range(0, w.shape[0], frame):
        seg = w[at:at + frame]
        u_py = python_frame(py, seg)
        form = compiled_form(co, seg.shape[0])
        assert isinstance(form, CompiledForm)
        u_co = runner(form, seg)
        close(u_co, u_py, f"u of the frame at {at}")
        assert_same(co, py)
        if update:
            s_co, s_py = co.update_controller(), py.update_controller()
            assert s_co == s_py
            levels.append(s_py.level + ": " + s_py.reason)
    return levels


def test_compiled_mrac_from_wrong_estimates_across_a_payload_change_equals_python() -> None:
    w = recorded_w()
    params = MracParams(theta0=WRONG)
    py, co = twin(params, w[:FRAME])
    theta_before = co.theta_p
    # the contract's driver (run_law) for the first frames, timed against the Python step
    t0 = time.perf_counter()
    u_py = python_frame(py, w[FRAME:2 * FRAME])
    t_py = time.perf_counter() - t0
    u_co = run_law(co.compiled_form(FRAME), w[FRAME:2 * FRAME])  # compiles run_law's driver once
    close(u_co, u_py, "u, second frame")
    assert_same(co, py)
    python_frame(py, w[2 * FRAME:3 * FRAME])
    t0 = time.perf_counter()
    run_law(co.compiled_form(FRAME), w[2 * FRAME:3 * FRAME])
    t_co = time.perf_counter() - t0
    assert_same(co, py)
    print(f"\nMRAC step: Python {FRAME / t_py:,.0f} samples/s, run_law {FRAME / t_co:,.0f} samples/s "
          f"({t_py / t_co:.0f}x)")
    levels = run_frames(py, co, w[3 * FRAME:8 * FRAME], FRAME)
    # a parameter change between two compiled frames (applied in place: states kept, §6.4.2 tuning changed)
    new = replace(params, forgetting_factor=3.0, controller_update_samples=25, alpha0=2e-3)
    py.set_params(new)
    co.set_params(new)
    levels += run_frames(py, co, w[8 * FRAME:], FRAME)
    # the estimates moved from the wrong start, across the payload change, and many maps ran
    assert np.max(np.abs(co.theta_p / theta_before - 1.0)) > 0.05
    assert co.status.updates > 100 and co.status.updates == py.status.updates
    # and the Python step continues identically from the stored state
    u_py = python_frame(py, w[:500])
    close(python_frame(co, w[:500]), u_py, "Python continuation")
    assert_same(co, py)
    assert len(levels) == N_FRAMES - 3


def test_compiled_projection_at_the_bounds_equals_python() -> None:
    """A box whose b0 ceiling lies below what the law estimates on this stage (~1.17x the Table 6.1
    value before the payload): b0 is clipped at its upper bound, a1 at its lower bound 0, and the maps
    are refused with a warn, as on the Python path."""
    w = recorded_w()
    b0, a0 = NO_PAYLOAD[0], NO_PAYLOAD[2]
    bounds = ParameterBounds(lower=(0.5 * b0, 0.0, 0.3 * a0), upper=(1.1 * b0, 1e4, 3.0 * a0))
    params = MracParams(theta0=NO_PAYLOAD, bounds=bounds, controller_update_samples=50)
    py, co = twin(params, w[:2 * FRAME])
    levels = run_frames(py, co, w[2 * FRAME:], 700)  # frames not a multiple of the update period
    assert any(level.startswith("warn") and "b0 clipped to its upper bound" in level for level in levels), levels
    assert co.status.projected_samples > 0 and co.status.rejected_updates > 0


def test_compiled_manual_updates_and_a_full_buffer_equal_python() -> None:
    """controller_update_samples = 0: the buffer fills (1000 samples) inside a frame and is flushed by
    the step; θ_p → θ̄_c only at the frame boundaries."""
    w = recorded_w()
    params = MracParams(theta0=WRONG, controller_update_samples=0)
    py, co = twin(params, w[:1500])
    levels = run_frames(py, co, w[1500:6500], 2500)
    # a new reference frequency between two compiled frames rebuilds the pre-filter W_p (6.6) in place
    new = replace(params, reference_frequency_hz=60.0)
    py.set_params(new)
    co.set_params(new)
    levels += run_frames(py, co, w[6500:11500], 2500)
    assert co.status.updates == sum(level.startswith("ok") for level in levels) >= 1  # one map per boundary


def test_compiled_safeguards_equal_python() -> None:
    """A non-finite measurement, a blown-up information matrix, a stiff adaptive law (30x Γ), the
    estimate-rate guard and a diverging command: the same holds, restarts, counts and reasons on both
    paths."""
    w = recorded_w().copy()
    w[2500, COL_Y] = math.nan
    w[2501, COL_R] = math.inf
    params = MracParams(theta0=WRONG)
    py, co = twin(params, w[:FRAME])
    levels = run_frames(py, co, w[FRAME:4 * FRAME], FRAME)
    assert any("non-finite input" in level for level in levels), levels
    py.estimator.state[3] = co.estimator.state[3] = math.inf  # R[0, 0]: the blow-up check (D.6)
    levels = run_frames(py, co, w[4 * FRAME:6 * FRAME], FRAME)
    assert any("blew up" in level for level in levels), levels
    gain = tuple(30.0 * g for g in (5e6, 5e1, 5e7))  # λ_max(ΓR)·T_s crosses RK4's bound now and then
    params = replace(params, adaptive_gain_thesis=gain)  # type: ignore[arg-type]
    py.set_params(params)
    co.set_params(params)
    levels = run_frames(py, co, w[6 * FRAME:N_FRAMES * FRAME], FRAME)
    assert any("numerical stability limit" in level for level in levels), levels
    # the rate guard: θ_p moving by more than 50 %/s relative to the law in use
    py.set_params(replace(params, max_estimate_rate=0.5))
    co.set_params(replace(params, max_estimate_rate=0.5))
    levels = run_frames(py, co, w[:2 * FRAME], FRAME)
    assert any("estimates diverging" in level for level in levels), levels
    # a command limit the 3 µm triangle needs more than: the loop guard trips and restarts from theta0
    py.set_params(replace(params, command_limit_v=12.0))
    co.set_params(replace(params, command_limit_v=12.0))
    levels = run_frames(py, co, w[2 * FRAME:5 * FRAME], FRAME)
    assert any("diverged" in level for level in levels), levels


def test_tracking_port_has_the_compiled_form_with_its_tally() -> None:
    """The MRAC node's port: the compiled step also counts r − y of every sample (its status)."""
    w = recorded_w().copy()
    w[1200, COL_Y] = math.nan
    params = MracParams(theta0=WRONG)
    laws = [ModelReferenceAdaptiveControl(params, FS) for _ in range(2)]
    tallies = [TrackingTally(), TrackingTally()]
    py_port, co_port = (TrackingPort(law, tally) for law, tally in zip(laws, tallies, strict=True))
    for port in (py_port, co_port):
        python_frame(port.law, w[:FRAME], port)
    for at in (FRAME, 2 * FRAME):
        u_py = python_frame(py_port.law, w[at:at + FRAME], py_port)
        form = compiled_form(co_port, FRAME)
        assert isinstance(form, CompiledForm) and form.step.__name__ == "mrac_tracking_step"
        close(run_cached(form, w[at:at + FRAME]), u_py, "u")
        assert_same(co_port.law, py_port.law)
        a, b = tallies
        assert (a.samples, a.nonfinite, a.reference_max_m) == (b.samples, b.nonfinite, b.reference_max_m)
        # the same squares summed in the same order: equal to the bit unless u differed (it does not enter)
        assert a.sum_sq == pytest.approx(b.sum_sq, rel=1e-12)
        assert a.frame_done()[1:] == b.frame_done()[1:]
    assert tallies[1].samples == 0 and tallies[0].nonfinite == 0  # frame_done restarted both


def test_compiled_fixed_parameter_mode_equals_python() -> None:
    """adaptive = False: the MRC law at theta0, nothing buffered, no maps; then adaptation switched on
    between two compiled frames continues from the same states."""
    w = recorded_w()
    params = MracParams(theta0=NO_PAYLOAD, adaptive=False)
    py, co = twin(params, w[:FRAME])
    run_frames(py, co, w[FRAME:3 * FRAME], FRAME)
    assert co._n_buf == 0 and co.status.updates == 0
    np.testing.assert_array_equal(co.theta_p, np.array(NO_PAYLOAD))
    py.set_params(replace(params, adaptive=True))
    co.set_params(replace(params, adaptive=True))
    run_frames(py, co, w[3 * FRAME:6 * FRAME], FRAME)
    assert co.status.updates > 0
