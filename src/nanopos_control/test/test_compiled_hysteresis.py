"""Compiled forms (nanopos_plant.compiled, issue 21 item 1) of the hysteresis compensator, of its
disturbance-recording port and of the creep compensator equal their Python `step`: the same outputs
and the same state after N samples from a non-zero state, for every setting of the law.

The inputs are recorded from a closed loop of the Python law with a Coleman–Hodgdon actuator
(Table 2.1, §2.4.1) and replayed to both forms, so both see the same w_k.

Tolerances: the compiled step does the Python step's IEEE operations in the same order (the RLS on
scalars in both, W(z) of (2.29)–(2.30) by the same `lambert_w0`), so here the two agree bit for bit.
The bounds (1e-12 relative, 1e-12 of the largest |u|) leave room for a build that contracts
multiply-adds or links another libm `exp`, whose ulp-level differences the recursions (RLS, observer,
the "difference" u̇ that divides by T) carry; they stay orders below any estimate's noise.
"""
from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest
from scipy.special import lambertw

from nanopos_control.law_ports import DisturbanceRecordingPort, LawPort
from nanopos_control.laws.creep_compensation import CreepCompensation, CreepCompensationParams
from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams
from nanopos_control.laws.hysteresis_compensation import (
    HysteresisCompensation,
    HysteresisCompensationParams,
    hysteresis_recording_step,
    hysteresis_step,
    lambert_w0,
    recorded_disturbance,
)
from nanopos_plant.compiled import CompiledForm, law_inputs, run_law
from nanopos_plant.models.creep import CreepParams
from nanopos_plant.models.hysteresis import ColemanHodgdon, table_2_1_params
from nanopos_plant.models.samples import ReferenceSample, StageSample

FS = 50e3
TRUE = table_2_1_params("5um_5hz")
START = table_2_1_params("2.5um_5hz")  # another row: the estimators move (§2.4.1)
RTOL = 1e-12  # see the module docstring
UTOL = 1e-12  # of max |u|, see the module docstring

Inputs = tuple[list[ReferenceSample], list[StageSample]]


def drive(law: HysteresisCompensation, n: int, k0: int = 0, amp: float = 5e-6, f: float = 5.0,
          noise: float = 1e-9, seed: int = 0, sign: float = 1.0,
          probe: Callable[[HysteresisCompensation], None] | None = None,
          actuator: ColemanHodgdon | None = None,
          step: Callable[[ReferenceSample, StageSample], float] | None = None) -> tuple[Inputs, np.ndarray]:
    """n samples of the Python law (or `step`, e.g. a port's) against a static CH actuator
    (w = sign·η(u) + noise; pass the same `actuator` to continue a run), from sample k0 of an
    amp·sin(2πft) reference; the inputs the law saw and its outputs."""
    actuator = ColemanHodgdon(TRUE) if actuator is None else actuator
    step = law.step if step is None else step
    rng = np.random.default_rng(seed + k0)
    refs, meas, out = [], [], np.empty(n)
    w = actuator.eta
    for i, k in enumerate(range(k0, k0 + n)):
        ph = 2 * math.pi * f * k / FS
        ref = ReferenceSample(amp * math.sin(ph), amp * 2 * math.pi * f * math.cos(ph))
        m = StageSample(sign * w + noise * rng.normal(), true_displacement=w)
        out[i] = step(ref, m)
        if probe is not None:
            probe(law)
        actuator.step(out[i], 1 / FS)
        w = actuator.eta
        refs.append(ref)
        meas.append(m)
    return (refs, meas), out


def state(law: HysteresisCompensation) -> dict[str, np.ndarray]:
    """Everything `step` carries between samples (estimates, covariances, observer, filters)."""
    filters = [f for bank in law._banks() for f in (bank.lowpass, bank.highpass) if f is not None]
    return {
        "theta_s": law._theta_s, "theta_c": law._theta_c, "cov": law._cov,
        "gain": np.array([law._gain_s, law._gain_cov]),
        "abc_eta": np.array([law._a, law._b, law._c, law._eta_h]),
        "prev": np.array([law._v_prev, law._u_c, law._u_prev, law._udot_prev]),
        "filters": np.array([[f.x, f.y] for f in filters]),
        "rejected": np.array([law._rejected]),
    }


def assert_same_state(co: HysteresisCompensation, py: HysteresisCompensation) -> None:
    sc, sp = state(co), state(py)
    for name in sp:
        scale = np.max(np.abs(sp[name])) if sp[name].size else 0.0
        # relative to the largest entry of the group: P's off-diagonals and filters crossing zero
        np.testing.assert_allclose(sc[name], sp[name], rtol=RTOL, atol=RTOL * scale + 1e-300, err_msg=name)
    assert co.estimates().keys() == py.estimates().keys()
    for key, value in py.estimates().items():
        assert co.estimates()[key] == pytest.approx(value, rel=RTOL, abs=1e-300), key
    for key, value in py.estimate_variances().items():
        assert co.estimate_variances()[key] == pytest.approx(value, rel=RTOL, abs=1e-300), key


def replay(form: CompiledForm, inputs: Inputs) -> np.ndarray:
    w = np.array([law_inputs(r, m) for r, m in zip(*inputs, strict=True)])
    return run_law(form, w)


def compare(params: HysteresisCompensationParams, n: int = 20000, warmup: int = 2000, sign: float = 1.0,
            **drive_kw: object) -> tuple[HysteresisCompensation, HysteresisCompensation]:
    """Python law and its copy from the same non-zero state (`warmup` samples of the loop): n more
    samples (w measured with `sign`) of Python `step` vs the compiled form on the same inputs,
    outputs and whole state compared, then one more Python step of each from there."""
    py = HysteresisCompensation(params, FS)
    actuator = ColemanHodgdon(TRUE)
    drive(py, warmup, actuator=actuator, **drive_kw)  # type: ignore[arg-type]
    co = copy.deepcopy(py)
    inputs, u_py = drive(py, n, k0=warmup, sign=sign, actuator=actuator, **drive_kw)  # type: ignore[arg-type]
    form = co.compiled_form(n)
    assert form is not None and form.step is hysteresis_step
    u_co = replay(form, inputs)
    np.testing.assert_allclose(u_co, u_py, rtol=0, atol=UTOL * np.max(np.abs(u_py)))
    assert_same_state(co, py)
    more, u_next = drive(py, 1, k0=warmup + n, sign=sign, actuator=actuator, **drive_kw)  # type: ignore[arg-type]
    assert co.step(more[0][0], more[1][0]) == pytest.approx(u_next[0], rel=RTOL)
    return py, co


def test_lambert_w0_matches_scipy_on_the_observer_range() -> None:
    z = -np.concatenate([np.logspace(-300, -1, 3000), np.linspace(0.1, 0.36, 3000)])
    ref = lambertw(z).real
    mine = np.array([lambert_w0(float(v)) for v in z])
    # both iterate W e^W = z to the working precision: a few ulps apart on the observer's range
    # (W'(z) grows without bound at −1/e, where a residual of an ulp moves W by ~sqrt(ulp): 0.36 is
    # as close as the test goes; there both still agree to 1e-9)
    far = z > -0.3
    np.testing.assert_array_less(np.abs(mine - ref)[far], 8 * np.spacing(np.abs(ref[far])) + 1e-320)
    np.testing.assert_allclose(mine, ref, rtol=1e-9, atol=0)
    assert lambert_w0.py_func(-0.2) == lambert_w0(-0.2)  # the Python step's twin: the same numbers
    assert lambert_w0(-1.0 / math.e) == -1.0  # the observer's clamp (scipy gives NaN there)
    assert lambert_w0(0.0) == 0.0


def test_default_law_compiled_equals_python() -> None:
    """compensate on, both RLS on, u̇ by difference (the node's defaults)."""
    py, _ = compare(HysteresisCompensationParams.from_hysteresis(START))
    assert py.estimates()["alpha"] != pytest.approx(START.alpha, rel=1e-3)  # the RLS moved θ̂


def test_covariance_bounds_compiled_equal_python() -> None:
    """Fast forgetting: trace P crosses R_0 and P_K crosses P_K(0) both ways within the compared
    samples, so both sides of the bounds (D.1) run compiled."""
    p = HysteresisCompensationParams.from_hysteresis(START, forgetting_rate=50.0, gain_forgetting_rate=50.0)
    seen: list[tuple[float, float]] = []
    compare(p, n=5000, probe=lambda law: seen.append((float(np.trace(law._cov)), law._gain_cov)))
    window = np.array(seen[2000:7000])  # the compared samples (after the warm-up)
    above_r0 = window[:, 0] > p.covariance_limit
    above_pk0 = window[:, 1] > p.gain_initial_covariance
    assert above_r0.any() and not above_r0.all()
    assert above_pk0.any() and not above_pk0.all()


@pytest.mark.parametrize("settings", [
    {"voltage_derivative": "analytic", "highpass_cutoff_hz": 1.0, "integral_gain": 50.0},
    {"parameter_smoothing_s": 0.0, "integral_gain": 50.0},
])
def test_analytic_derivative_highpass_integral_and_no_smoothing_compiled_equal_python(
        settings: dict[str, object]) -> None:
    p = HysteresisCompensationParams.from_hysteresis(START, **settings)  # type: ignore[arg-type]
    py, _ = compare(p)
    assert py.estimates()["integral_output"] != 0.0


def test_compensation_off_and_fixed_estimates_compiled_equal_python() -> None:
    compare(HysteresisCompensationParams.from_hysteresis(START, compensate=False), n=5000)
    compare(HysteresisCompensationParams.from_hysteresis(
        START, adapt_hysteresis=False, adapt_gain=False, integral_gain=20.0), n=5000)
    compare(HysteresisCompensationParams.from_hysteresis(START, adapt_gain=False), n=5000)


def test_rejected_updates_and_gain_floor_compiled_equal_python() -> None:
    """w of the wrong sign after a normal start: θ̂ breaks §2.2.1 (updates rejected, the last valid
    set kept) and K̂ runs into its floor, both within the compared samples."""
    seen: list[tuple[float, int]] = []
    p = HysteresisCompensationParams.from_hysteresis(START, gain_initial_covariance=0.1, covariance_limit=1e-2,
                                                     initial_covariance=1e-3)
    py, co = compare(p, n=1100, sign=-1.0, probe=lambda law: seen.append((law._gain_s, law._rejected)))
    window = seen[2000:3100]  # the compared samples (after the warm-up)
    assert window[-1][1] > window[0][1]  # updates were rejected in them
    assert co.estimates()["rejected_updates"] == py.estimates()["rejected_updates"]
    assert min(g for g, _ in window) == 1e-3  # the K̂ > 0 floor ran


def test_other_measurement_channel_compiled_equals_python() -> None:
    p = HysteresisCompensationParams.from_hysteresis(START, measurement_channel="true_displacement")
    compare(p, n=3000)


def test_parameter_change_between_compiled_runs() -> None:
    """set_params between two compiled frames (new filters, derivative, integral, compensate) is
    picked up by the next `compiled_form`, as by the Python step."""
    p = HysteresisCompensationParams.from_hysteresis(START)
    py = HysteresisCompensation(p, FS)
    drive(py, 1000)
    co = copy.deepcopy(py)
    k = 1000
    for change in ({}, {"highpass_cutoff_hz": 2.0, "integral_gain": 30.0},
                   {"voltage_derivative": "analytic", "forgetting_rate": 5.0, "filter_cutoff_hz": 1500.0},
                   {"compensate": False}, {"compensate": True, "parameter_smoothing_s": 0.02}):
        if change:
            new = HysteresisCompensationParams(**{**p.__dict__, **change}).validated()
            py.set_params(new)
            co.set_params(new)
        inputs, u_py = drive(py, 2000, k0=k)
        u_co = replay(co.compiled_form(2000), inputs)
        np.testing.assert_allclose(u_co, u_py, rtol=0, atol=UTOL * np.max(np.abs(u_py)), err_msg=str(change))
        assert_same_state(co, py)
        k += 2000


def test_disturbance_port_compiled_records_the_same_values() -> None:
    """The port's compiled form appends the same d̂_u (2.34) as `step_recording`, NaN with
    compensation off; frames alternate between the two as the loop would run them."""
    p = HysteresisCompensationParams.from_hysteresis(START)
    py_port = DisturbanceRecordingPort(HysteresisCompensation(p, FS))
    actuator = ColemanHodgdon(TRUE)
    drive(py_port.law, 500, actuator=actuator, step=py_port.step)
    co_port = DisturbanceRecordingPort(copy.deepcopy(py_port.law))
    co_port.disturbance = list(py_port.disturbance)
    k = 500
    for compensate in (True, False, True):
        for port in (py_port, co_port):
            port.law.set_params(HysteresisCompensationParams(**{**p.__dict__, "compensate": compensate}))
        before = len(py_port.disturbance)
        inputs, u_py = drive(py_port.law, 3000, k0=k, actuator=actuator, step=py_port.step)
        k += 3000
        form = co_port.compiled_form(3000)
        assert form is not None and form.step is hysteresis_recording_step
        replay(form, inputs)
        got, want = np.array(co_port.disturbance[before:]), np.array(py_port.disturbance[before:])
        assert len(got) == len(want) == 3000
        if compensate:
            # d̂_u = (c u + η̂)/K̂ − u: terms of the size of u, each to UTOL of it (docstring)
            np.testing.assert_allclose(got, want, rtol=0, atol=10 * UTOL * np.max(np.abs(u_py)))
            assert np.max(np.abs(want)) > 0.1  # a real disturbance estimate, V
        else:
            assert np.isnan(got).all() and np.isnan(want).all()  # the observer does not run
        assert_same_state(co_port.law, py_port.law)


def test_disturbance_trace_overrun_is_reported() -> None:
    """A frame longer than the trace was sized for: the law keeps its state, the port says that
    values were lost instead of appending a short trace."""
    law = HysteresisCompensation(HysteresisCompensationParams.from_hysteresis(START), FS)
    port = DisturbanceRecordingPort(law)
    form = port.compiled_form(3)
    assert form is not None
    inputs, _ = drive(copy.deepcopy(law), 5)
    with pytest.raises(RuntimeError, match="5 samples with a d_u trace of 3"):
        replay(form, inputs)
    assert law._u_prev != 0.0  # the law's state was stored before the trace was read
    assert port.disturbance == []
    assert len(recorded_disturbance(port.compiled_form(5))) == 0  # a fresh trace per frame


def test_law_port_compiled_form_follows_bind() -> None:
    di = DampingIntegral(DampingIntegralParams(integral_gain=2e6, filter_cutoff_hz=2150.0), FS)
    port = LawPort(di)
    form = port.compiled_form(10)
    assert form is not None
    np.testing.assert_array_equal(form.index, di.compiled_form(10).index)
    hyst = HysteresisCompensation(HysteresisCompensationParams.from_hysteresis(START), FS)
    port.bind(hyst)
    form = port.compiled_form(10)
    assert form is not None and form.step is hysteresis_step
    inputs, _ = drive(copy.deepcopy(hyst), 10)
    replay(form, inputs)
    assert hyst.estimates()["eta_h"] != 0.0  # the form ran on (and stored into) the law bound now

    class NoForm:
        sample_rate_hz = FS

        def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
            return 0.0

        def reset(self) -> None:
            pass

    port.bind(NoForm())
    assert port.compiled_form(10) is None
    recording = DisturbanceRecordingPort(di)
    assert recording.compiled_form(10) is None  # no d̂_u layout for another law
    recording.bind(hyst)
    assert recording.compiled_form(10) is not None


def test_creep_compensation_inherited_form_equals_python() -> None:
    """CreepCompensation is a LinearControlLaw reading r only: its inherited dense LTI form."""
    params = CreepCompensationParams(0.15e-6, CreepParams.from_fractions((0.02, 0.03), (0.1, 2.0)))
    py, co = CreepCompensation(params, 1e3), CreepCompensation(params, 1e3)
    rng = np.random.default_rng(4)
    refs = [ReferenceSample(float(x)) for x in rng.normal(size=3000) * 1e-6]
    meas = [StageSample(float(x)) for x in rng.normal(size=3000) * 1e-6]  # not read by the law
    for r, y in zip(refs[:100], meas[:100], strict=True):  # a non-zero state, the same in both
        py.step(r, y)
        co.step(r, y)
    assert np.any(py.state != 0.0)
    u_py = np.array([py.step(r, y) for r, y in zip(refs[100:], meas[100:], strict=True)])
    u_co = replay(co.compiled_form(2900), (refs[100:], meas[100:]))
    # the same dense A x + B r in another summation order: a few ulps of the largest term
    np.testing.assert_allclose(u_co, u_py, rtol=0, atol=1e-12 * np.max(np.abs(u_py)))
    np.testing.assert_allclose(co.state, py.state, rtol=1e-12, atol=1e-12 * np.max(np.abs(py.state)))
    assert co.step(refs[0], meas[0]) == pytest.approx(py.step(refs[0], meas[0]), rel=1e-10)


def test_dead_zone_or_ratio_projection_has_no_compiled_form() -> None:
    """The estimator options of the Preisach reproductions (issue 24 item 2) have no compiled branch:
    the law says so through its contract (no form), and so does its recording port."""
    from nanopos_plant.compiled import no_compiled_form_reason

    params = HysteresisCompensationParams.from_hysteresis(START)
    defaults = HysteresisCompensationParams.__dataclass_fields__  # both off by default: a form exists
    assert defaults["error_dead_zone"].default == 0.0 and defaults["ratio_max"].default == 0.0
    for option in ({"error_dead_zone": 0.5}, {"ratio_max": 2.0}, {"ratio_min": 1.2, "ratio_max": 1.8}):
        law = HysteresisCompensation(dataclasses.replace(params, **option), FS)
        assert law.compiled_form(100) is None, option
        assert DisturbanceRecordingPort(law).compiled_form(100) is None
        assert no_compiled_form_reason(law) is not None
    assert HysteresisCompensation(params, FS).compiled_form(100) is not None
