"""Model reference control (thesis §3.4.7, Appendix E): synthesis, matching, stability, kernel."""
from __future__ import annotations

import math

import control
import numpy as np
import pytest

from nanopos_control.laws.model_reference import (
    ModelReferenceControl,
    ModelReferenceParams,
    augmented_plant_polynomials,
    butterworth_polynomial,
    second_order_filter_polynomial,
    sylvester_system,
    synthesize,
)
from nanopos_plant.models.modal import ModalModel, Mode
from nanopos_plant.models.samples import ReferenceSample, StageSample

TWO_PI = 2.0 * math.pi
UM = 1e-6

# Inputs: Table 3.1 displacement model (µm → m) and Table 6.1 models (6.1), b0 in m s⁻² V⁻¹.
TABLE_3_1_MODES = (
    Mode(1.80e4 * UM, 0.0726, TWO_PI * 490.0),
    Mode(2.54e6 * UM, 0.0196, TWO_PI * 1660.0),
    Mode(4.83e6 * UM, 0.0312, TWO_PI * 3400.0),
)
TABLE_6_1 = {"payload": (1.97e6 * UM, 127.0, 18.1e6), "no_payload": (2.33e6 * UM, 131.0, 21.9e6)}


def filters(cutoff_hz: float) -> control.TransferFunction:
    wc = TWO_PI * cutoff_hz
    return control.tf([wc**2], second_order_filter_polynomial(wc))  # (6.2)


def closed_loop_matrix(law: ModelReferenceControl, plant: control.StateSpace) -> np.ndarray:
    """State matrix of u = K [r, y], y = plant u (positive interconnection of the y channel)."""
    k = control.ss(law.controller_lti())
    ak, bk, ck = (np.asarray(m) for m in (k.A, k.B, k.C))
    ag, bg, cg, dg = (np.asarray(m) for m in (plant.A, plant.B, plant.C, plant.D))
    assert np.allclose(dg, 0.0) and np.allclose(np.asarray(k.D), 0.0)
    return np.block([[ak, bk[:, 1:2] @ cg], [bg @ ck, ag]])


def closed_loop_response(law: ModelReferenceControl, plant: control.TransferFunction, w: np.ndarray):
    k = law.controller_lti()(1j * w)
    g = plant(1j * w)
    return g * k[0, 0] / (1.0 - g * k[0, 1])


def table_3_7_law(fs: float = 100e3) -> ModelReferenceControl:
    return ModelReferenceControl(ModelReferenceParams.table_3_7(TABLE_3_1_MODES), fs)


@pytest.mark.parametrize("config", ["payload", "no_payload"])
def test_closed_loop_r_to_y_equals_reference_model_at_table_6_2(config: str) -> None:
    law = ModelReferenceControl(ModelReferenceParams.table_6_2(*TABLE_6_1[config]), 40e3)
    w = np.logspace(0, 5, 400) * TWO_PI
    t = closed_loop_response(law, law.nominal_plant(), w)
    # matching is exact in exact arithmetic; 1e-9 leaves room for rounding in the 13th-order solve
    assert np.max(np.abs(t - law.reference_model()(1j * w))) < 1e-9


def test_closed_loop_r_to_y_equals_reference_model_at_table_3_7() -> None:
    law = table_3_7_law()
    w = np.logspace(0, 5, 400) * TWO_PI
    t = closed_loop_response(law, law.nominal_plant(), w)
    assert np.max(np.abs(t - law.reference_model()(1j * w))) < 1e-9  # as above


def test_truncated_model_keeps_static_gain_and_dominant_mode_3_49() -> None:
    p = ModelReferenceParams.table_3_7(TABLE_3_1_MODES)
    g_d0 = ModalModel(TABLE_3_1_MODES).dc_gain()
    assert p.plant_gain / p.plant_stiffness == pytest.approx(g_d0, rel=1e-12)
    assert math.sqrt(p.plant_stiffness) == pytest.approx(TWO_PI * 1660.0, rel=1e-12)


def test_nominal_closed_loop_poles_are_those_of_lambda_times_reference_model() -> None:
    """Characteristic polynomial Λ_0·R_m (E.4) with Λ = Λ_0: internally stable by construction.

    (The one-denominator realisation of (3.51)–(3.52) has 7 states, so the second Λ factor of (E.4),
    which the filter structure of fig. E.1 carries, is not part of this loop.)
    """
    law = ModelReferenceControl(ModelReferenceParams.table_6_2(*TABLE_6_1["payload"]), 40e3)
    a_cl = closed_loop_matrix(law, control.ss(law.nominal_plant()))
    w = TWO_PI * 900.0
    expected = np.concatenate([np.roots(butterworth_polynomial(n, w)) for n in (6, 7)])
    got = np.linalg.eigvals(a_cl)
    assert got.size == expected.size == 6 + 7
    # distinct roots of size ~5e3 rad/s: 1e-6 relative is far above rounding, far below spacing
    for root in expected:
        assert np.min(np.abs(got - root)) < 1e-6 * abs(root)


def test_sylvester_system_is_ill_posed_in_rad_per_s_and_well_posed_scaled() -> None:
    b0, a1, a0 = TABLE_6_1["payload"]
    wc, wm, wl = TWO_PI * 1100, TWO_PI * 900, TWO_PI * 900
    k_p, r_p = augmented_plant_polynomials(b0, a1, a0, wc, 1.0)  # frequency scale 1: plain rad/s
    s, _ = sylvester_system(k_p, r_p, butterworth_polynomial(6, wl), butterworth_polynomial(7, wm))
    assert np.linalg.cond(s) > 1e30  # the note's ~1e47: unusable in double precision
    design = synthesize(b0, a1, a0, wc, wm, wl)
    assert design.sylvester_condition < 1e6  # s' = s/ω_m: coefficients of order one


def test_law_is_stable_on_full_three_mode_table_3_1_model_at_table_3_7() -> None:
    """The truncation (3.49) drops the 490 Hz and 3.4 kHz modes; the loop must stay stable."""
    law = table_3_7_law()
    f = filters(3000.0)
    plant = control.ss(f * ModalModel(TABLE_3_1_MODES).transfer_function() * f)
    assert np.max(np.linalg.eigvals(closed_loop_matrix(law, plant)).real) < 0.0


@pytest.mark.parametrize("design_for,run_on", [("payload", "no_payload"), ("no_payload", "payload")])
def test_table_6_2_law_is_stable_for_the_other_payload(design_for: str, run_on: str) -> None:
    law = ModelReferenceControl(ModelReferenceParams.table_6_2(*TABLE_6_1[design_for]), 40e3)
    b0, a1, a0 = TABLE_6_1[run_on]
    f = filters(1100.0)
    plant = control.ss(f * control.tf([b0], [1.0, a1, a0]) * f)
    assert np.max(np.linalg.eigvals(closed_loop_matrix(law, plant)).real) < 0.0


def test_loop_is_unstable_when_the_plant_gain_is_far_above_the_design() -> None:
    """Stability is not automatic: a 20x gain error (outside any robustness margin) destabilises."""
    law = ModelReferenceControl(ModelReferenceParams.table_6_2(*TABLE_6_1["payload"]), 40e3)
    b0, a1, a0 = TABLE_6_1["payload"]
    f = filters(1100.0)
    plant = control.ss(f * control.tf([20 * b0], [1.0, a1, a0]) * f)
    assert np.max(np.linalg.eigvals(closed_loop_matrix(law, plant)).real) > 0.0


def test_kernel_step_matches_discretised_lti_and_continuous_response() -> None:
    fs = 40e3
    law = ModelReferenceControl(ModelReferenceParams.table_6_2(*TABLE_6_1["payload"]), fs)
    n = 400
    r = np.zeros(n)
    r[10:] = 1e-6
    y = 2e-7 * np.sin(TWO_PI * 300.0 * np.arange(n) / fs)
    out = np.array([law.step(ReferenceSample(r[k]), StageSample(y[k])) for k in range(n)])
    dsys = control.c2d(control.ss(law.controller_lti()), 1 / fs, method="tustin")
    ref = control.forced_response(dsys, T=np.arange(n) / fs, U=np.vstack([r, y])).outputs
    assert np.max(np.abs(out - ref)) <= 1e-9 * np.max(np.abs(ref))  # same system, rounding only
    cont = control.forced_response(law.controller_lti(), T=np.arange(n) / fs, U=np.vstack([r, y])).outputs
    # Tustin vs the continuous law for a held input: within 2 % of the peak at fs/ω_m ≈ 44
    assert np.max(np.abs(out - cont)) < 0.02 * np.max(np.abs(cont))


def test_kernel_in_a_sampled_loop_tracks_the_reference_model_step() -> None:
    fs = 40e3
    law = ModelReferenceControl(ModelReferenceParams.table_6_2(*TABLE_6_1["payload"]), fs)
    plant = control.c2d(control.ss(law.nominal_plant()), 1 / fs, method="zoh")
    a, b, c = (np.asarray(m) for m in (plant.A, plant.B, plant.C))
    x = np.zeros(a.shape[0])
    n = 800
    y = np.zeros(n)
    for k in range(n):
        y[k] = float(c[0] @ x)
        u = law.step(ReferenceSample(1e-6), StageSample(y[k]))
        x = a @ x + b[:, 0] * u
    t = np.arange(n) / fs
    ym = control.step_response(law.reference_model(), T=t).outputs * 1e-6
    # sampling (ZOH + Tustin at fs = 44 ω_m/2π) shifts the response by about a sample: 3 % of the step
    assert np.max(np.abs(y - ym)) < 0.03e-6
    assert y[-1] == pytest.approx(1e-6, rel=1e-3)  # integral action: no steady-state error


def test_validated_names_field_and_equation() -> None:
    good = ModelReferenceParams.table_6_2(*TABLE_6_1["payload"])
    with pytest.raises(ValueError, match=r"observer_cutoff_hz.*\(E\.3\)"):
        ModelReferenceParams(**{**good.__dict__, "observer_cutoff_hz": -1.0}).validated()
    with pytest.raises(ValueError, match=r"plant_gain.*\(6\.1\)"):
        ModelReferenceParams(**{**good.__dict__, "plant_gain": 0.0}).validated()


def test_rejected_params_keep_the_old_law() -> None:
    law = ModelReferenceControl(ModelReferenceParams.table_6_2(*TABLE_6_1["payload"]), 40e3)
    before = law.discrete_matrices()[0].copy()
    bad = ModelReferenceParams(**{**law.params.__dict__, "filter_cutoff_hz": float("nan")})
    with pytest.raises(ValueError, match="filter_cutoff_hz"):
        law.set_params(bad)
    assert np.array_equal(law.discrete_matrices()[0], before)
    new = ModelReferenceParams.table_6_2(*TABLE_6_1["no_payload"])
    law.set_params(new)
    assert law.params == new and not np.array_equal(law.discrete_matrices()[0], before)


def test_stage_requirements_name_the_filter_cutoff() -> None:
    law = table_3_7_law()
    assert law.stage_requirements() == {"filter_order": 2, "filter_cutoff_hz": 3000.0}


def test_preset_factories_match_the_table_values() -> None:
    assert ModelReferenceParams.table_3_7() == ModelReferenceParams.table_3_7(TABLE_3_1_MODES)
    p = ModelReferenceParams.table_6_2_preset("table_6_1_payload")
    b0, a1, a0 = TABLE_6_1["payload"]
    # the preset stores (β, ζ, ω) from (b0, a1, a0); the round trip is exact up to rounding
    assert (p.plant_gain, p.plant_damping, p.plant_stiffness) == pytest.approx((b0, a1, a0), rel=1e-12)
