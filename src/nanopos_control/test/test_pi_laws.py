"""Modified PI (4.15)–(4.17) and PI² with conditional-integrator anti-windup (3.56)–(3.65)."""
from __future__ import annotations

import math

import control
import numpy as np
import pytest

from nanopos_control.laws.pi_squared import PISquared, PISquaredParams
from nanopos_control.laws.proportional_integral import (
    TABLE_4_2,
    ProportionalIntegral,
    ProportionalIntegralParams,
)
from nanopos_plant.models.samples import ReferenceSample, StageSample

FS = 100e3
UM = 1e-6


def _run(law, r: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.array(
        [law.step(ReferenceSample(float(a)), StageSample(displacement=float(b))) for a, b in zip(r, y, strict=True)]
    )


@pytest.mark.parametrize("reference_filter", [False, True])
def test_pi_kernel_matches_its_discretised_lti(reference_filter: bool) -> None:
    params = ProportionalIntegralParams(1.0 / UM, 8.33e3 / UM, 737.0, reference_filter=reference_filter)
    law = ProportionalIntegral(params, FS)
    rng = np.random.default_rng(0)
    r, y = 1e-6 * rng.standard_normal(400), 1e-6 * rng.standard_normal(400)
    ours = _run(law, r, y)
    dsys = control.c2d(law.controller_lti(), 1 / FS, method="tustin")
    ref = control.forced_response(dsys, U=np.vstack([r, y])).outputs
    # same Tustin map, different realisation: agreement to rounding of ~1e3 V sums
    assert np.allclose(ours, np.ravel(ref), rtol=1e-9, atol=1e-9 * np.max(np.abs(ours)))


@pytest.mark.parametrize("params", [TABLE_4_2, ProportionalIntegralParams(1e6, 6.5e8, 50e3)])
def test_pi_discretisation_is_accurate_with_the_reference_filter(params: ProportionalIntegralParams) -> None:
    """Regression: k_i ≈ 1e10 next to a companion-form W_a made the bilinear map lose digits."""
    law = ProportionalIntegral(params, FS)
    a, b, c, d = law.discrete_matrices()
    dsys = control.ss(a, b, c, d, 1 / FS)
    csys = law.controller_lti()
    w = 2 * np.pi * np.array([1.0, 100.0, 1e3, 5e3])
    w_warped = 2 * FS * np.tan(w / (2 * FS))  # Tustin: z = e^{jωT} ↔ s = j(2/T)tan(ωT/2)
    for j in range(2):
        hd = np.array([complex(dsys(np.exp(1j * x / FS))[0, j]) for x in w])
        hc = np.array([complex(csys(1j * x)[0, j]) for x in w_warped])
        assert np.max(np.abs(hd / hc - 1)) < 1e-8  # exact up to floating point


def test_pi_acts_on_filtered_reference_error() -> None:
    law = ProportionalIntegral(TABLE_4_2, FS)
    pre = law.reference_prefilter()
    assert pre is not None
    # r → u equals C_pi W_a; y → u equals −C_pi (4.7)
    s = 1j * 2 * np.pi * 300.0
    c_pi = TABLE_4_2.proportional_gain + TABLE_4_2.integral_gain / s
    h = law.controller_lti()
    assert complex(h(s)[0, 0]) == pytest.approx(c_pi * complex(pre(s)), rel=1e-10)
    assert complex(h(s)[0, 1]) == pytest.approx(-c_pi, rel=1e-10)
    assert law.stage_requirements() == {"filter_order": 2, "filter_cutoff_hz": 737.0}


def test_pi_gain_change_keeps_the_integral_term() -> None:
    law = ProportionalIntegral(TABLE_4_2, FS)
    _run(law, np.full(300, 1e-6), np.zeros(300))
    u_hold = _run(law, np.zeros(2000), np.zeros(2000))[-1]  # prefilter decayed, e = 0: u = k_i∫e
    law.set_params(ProportionalIntegralParams(1.0 / UM, 4e3 / UM, 737.0))
    u_after = _run(law, np.zeros(1), np.zeros(1))[0]
    assert u_after == pytest.approx(u_hold, rel=1e-6)  # bumpless up to the decayed prefilter residue


@pytest.mark.parametrize(
    "field,value",
    [("proportional_gain", -1.0), ("integral_gain", 0.0), ("filter_cutoff_hz", math.nan), ("filter_order", 0)],
)
def test_pi_params_reject_bad_values_naming_the_field(field: str, value: float) -> None:
    kwargs = {"proportional_gain": 1e6, "integral_gain": 1e9, "filter_cutoff_hz": 700.0, field: value}
    with pytest.raises(ValueError, match=field):
        ProportionalIntegralParams(**kwargs).validated()  # type: ignore[arg-type]


def test_pi_rejects_cutoff_above_nyquist() -> None:
    with pytest.raises(ValueError, match="Nyquist"):
        ProportionalIntegral(ProportionalIntegralParams(1e6, 1e9, 60e3), FS)


# -- PI² ---------------------------------------------------------------------------------------
PII = PISquaredParams(proportional_gain=1.0 / UM, integral_gain=6.68e4 / UM, double_integral_gain=8.0e7 / UM,
                      feedback_limit_v=100.0, threshold=1.0, feedforward_gain=9.0 / UM)


def test_pi2_unsaturated_equals_its_linear_part_exactly() -> None:
    law = PISquared(PII, FS)
    rng = np.random.default_rng(1)
    r, y = 1e-8 * rng.standard_normal(500), 1e-8 * rng.standard_normal(500)
    ours = _run(law, r, y)
    assert not law.saturated
    # RK4 with ε held is exact for the double integrator: compare with the ZOH discretisation
    dsys = control.c2d(law.controller_lti(), 1 / FS, method="zoh")
    ref = np.ravel(control.forced_response(dsys, U=np.vstack([r, y])).outputs)
    assert np.allclose(ours, ref, rtol=1e-9, atol=1e-12)


def test_pi2_feedback_part_is_bounded_and_does_not_wind_up() -> None:
    p = PISquaredParams(1.0 / UM, 6.68e4 / UM, 8.0e7 / UM, feedback_limit_v=1.0, feedforward_gain=0.0)
    law = PISquared(p, FS)
    u = _run(law, np.full(20000, 1e-6), np.zeros(20000))  # persistent 1 µm error for 0.2 s
    assert np.max(np.abs(u)) <= p.feedback_limit_v + 1e-12  # (3.60): u_c ∈ [−β_c, β_c]
    assert law.saturated
    s1, s2 = law.sigma
    assert s1 == pytest.approx(-p.threshold / p.k0, rel=1e-3)  # (3.64): σ → (±μ/k_0, 0)
    assert abs(s2) < 1e-3 * p.threshold / p.k0 * p.k1
    # a linear PI² integrates the same error without bound
    lin = control.c2d(law.controller_lti(), 1 / FS, method="zoh")
    u_lin = np.ravel(control.forced_response(lin, U=np.vstack([np.full(20000, 1e-6), np.zeros(20000)])).outputs)
    assert u_lin[-1] > 1e3 * p.feedback_limit_v


def _saturated_loop(law, limit: tuple[float, float], n: int) -> tuple[np.ndarray, np.ndarray]:
    """First-order plant K/(τs+1) behind an actuator limit, 1 µm 10 Hz triangle (fig. 3.21a)."""
    k_plant, tau = 0.1 * UM, 2e-3
    a = math.exp(-1 / (FS * tau))
    x, ys = 0.0, []
    t = np.arange(n) / FS
    r = 1 * UM * (2 / np.pi) * np.arcsin(np.sin(2 * np.pi * 10 * t))
    for k in range(n):
        u = law.step(ReferenceSample(float(r[k])), StageSample(displacement=x))
        u = min(max(u, limit[0]), limit[1])  # plant input saturation
        x = a * x + (1 - a) * k_plant * u
        ys.append(x)
    return np.asarray(ys) - r, r


def test_pi2_anti_windup_removes_the_windup_transient() -> None:
    """Fig. 3.21a on a toy plant: the top of the triangle needs 10 V but the input stops at 8 V.
    Once the reference is reachable again, the conditional integrator (β_c = μ = 1 as in §3.6)
    tracks closely while the unbounded PI² still unwinds its integrators."""
    gains = {"proportional_gain": 1.0 / UM, "integral_gain": 2e3 / UM, "double_integral_gain": 4e5 / UM,
             "feedforward_gain": 10.0 / UM}
    aw = PISquared(PISquaredParams(feedback_limit_v=1.0, **gains), FS)
    no_aw = PISquared(PISquaredParams(feedback_limit_v=1e9, **gains), FS)
    e_aw, r = _saturated_loop(aw, (-25.0, 8.0), 30000)
    e_no, _ = _saturated_loop(no_aw, (-25.0, 8.0), 30000)
    reachable = r < 0.7 * UM  # away from the clipped top
    # measured ratio ≈ 3.6 (0.11 vs 0.39 µm); 2 leaves margin against integration details
    assert np.max(np.abs(e_no[reachable])) > 2.0 * np.max(np.abs(e_aw[reachable]))


@pytest.mark.parametrize("field", ["proportional_gain", "integral_gain", "double_integral_gain",
                                   "feedback_limit_v", "threshold"])
def test_pi2_params_reject_non_positive_values(field: str) -> None:
    kwargs = {"proportional_gain": 1e6, "integral_gain": 1e9, "double_integral_gain": 1e13,
              "feedback_limit_v": 1.0, field: 0.0}
    with pytest.raises(ValueError, match=field):
        PISquaredParams(**kwargs).validated()  # type: ignore[arg-type]


def test_pi2_gain_change_carries_the_integral_terms() -> None:
    law = PISquared(PII, FS)
    _run(law, np.full(200, 1e-8), np.zeros(200))
    same = law.with_params(PII)
    changed = law.with_params(PISquaredParams(2.0 / UM, 3e4 / UM, 5.0e7 / UM, 50.0, 1.0, 9.0 / UM))
    u0 = _run(same, np.zeros(1), np.zeros(1))[0]
    u1 = _run(changed, np.zeros(1), np.zeros(1))[0]
    assert u1 == pytest.approx(u0, rel=1e-9)  # e = 0: u = k_i∫e + k_ii∫∫e carried over
