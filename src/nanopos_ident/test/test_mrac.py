"""Indirect MRAC of chapter 6 (E.1)–(E.6), (6.3), §6.4: fixed mode, adaptation, safeguards.

The loops here close the law around the nominal LTI plant W_a G_w W_r of (6.1)–(6.2), discretised
with a ZOH at 40 kHz (a minimal per-sample loop; the stage kernel with its instrumentation is
exercised by the chapter 6 reproduction).
"""
from __future__ import annotations

import math
from dataclasses import replace

import control
import numpy as np
import pytest

from nanopos_control.laws.model_reference import ModelReferenceControl, ModelReferenceParams, reference_model
from nanopos_ident.laws.mrac import ModelReferenceAdaptiveControl, MracParams, default_bounds
from nanopos_ident.laws.projection import ParameterBounds
from nanopos_plant.models.samples import ReferenceSample, StageSample

FS = 40e3
UM = 1e-6
TWO_PI = 2.0 * math.pi
PAYLOAD = (1.97e6 * UM, 127.0, 18.1e6)  # Table 6.1 (1), SI
NO_PAYLOAD = (2.33e6 * UM, 131.0, 21.9e6)  # Table 6.1 (2), SI


def plant_matrices(theta: tuple[float, float, float], cutoff_hz: float = 1100.0):
    b0, a1, a0 = theta
    wc = TWO_PI * cutoff_hz
    f = control.tf([wc**2], [1.0, math.sqrt(2.0) * wc, wc**2])  # (6.2)
    sys = control.c2d(control.ss(f * control.tf([b0], [1.0, a1, a0]) * f), 1 / FS, method="zoh")
    return tuple(np.asarray(m, dtype=float) for m in (sys.A, sys.B[:, 0], sys.C[0]))


class Loop:
    """The law around the plant; successive `run` calls continue in time (plant state kept)."""

    def __init__(self, law, theta_true, reference) -> None:
        self.law, self.reference = law, reference
        self.a, self.b, self.c = plant_matrices(theta_true)
        self.x = np.zeros(self.a.shape[0])
        self.k = 0

    def run(self, n: int, bad_samples: tuple[int, ...] = ()) -> dict[str, np.ndarray]:
        out = {key: np.zeros(n) for key in ("r", "y", "u")}
        for i in range(n):
            y = float(self.c @ self.x)
            r = self.reference(self.k / FS)
            u = self.law.step(ReferenceSample(r), StageSample(math.nan if i in bad_samples else y))
            self.x = self.a @ self.x + self.b * u
            out["r"][i], out["y"][i], out["u"][i] = r, y, u
            self.k += 1
        return out


def run_loop(law, theta_true, n: int, reference, bad_samples: tuple[int, ...] = ()) -> dict[str, np.ndarray]:
    return Loop(law, theta_true, reference).run(n, bad_samples)


def triangle(t: float, f: float = 50.0, amplitude: float = 3e-6) -> float:
    phase = (t * f) % 1.0
    return amplitude * (1.0 - 4.0 * abs(phase - 0.5))


def test_fixed_parameter_mode_equals_the_mrc_kernel() -> None:
    mrc = ModelReferenceControl(ModelReferenceParams.table_6_2(*PAYLOAD), FS)
    mrac = ModelReferenceAdaptiveControl(MracParams(theta0=PAYLOAD, adaptive=False), FS)
    rng = np.random.default_rng(1)
    r = np.cumsum(rng.normal(size=3000)) * 1e-8
    y = rng.normal(size=3000) * 1e-7
    u_mrc = [mrc.step(ReferenceSample(r[k]), StageSample(y[k])) for k in range(r.size)]
    u_mrac = [mrac.step(ReferenceSample(r[k]), StageSample(y[k])) for k in range(r.size)]
    # both are the bilinear discretisation of the same law (filter structure vs one denominator)
    assert np.max(np.abs(np.subtract(u_mrc, u_mrac))) < 1e-10 * np.max(np.abs(u_mrc))
    assert mrac.status.level == "ok"


def test_controller_lti_is_the_mrc_law_at_the_estimate_in_use() -> None:
    mrac = ModelReferenceAdaptiveControl(MracParams(theta0=NO_PAYLOAD), FS)
    mrc = ModelReferenceControl(ModelReferenceParams.table_6_2(*NO_PAYLOAD), FS)
    w = TWO_PI * np.logspace(0, 4, 50)
    assert np.allclose(mrac.controller_lti()(1j * w), mrc.controller_lti()(1j * w), rtol=1e-9, atol=0)


def test_estimates_converge_to_the_plant_from_the_other_payload_and_loop_follows_w_m() -> None:
    law = ModelReferenceAdaptiveControl(MracParams(theta0=PAYLOAD), FS)
    n = int(0.6 * FS)
    rec = run_loop(law, NO_PAYLOAD, n, triangle)
    theta = law.theta_p
    # noise-free linear plant: the bias left comes from the discretised regressor filters only
    assert theta[0] == pytest.approx(NO_PAYLOAD[0], rel=5e-3)
    assert theta[2] == pytest.approx(NO_PAYLOAD[2], rel=5e-3)
    assert theta[1] == pytest.approx(NO_PAYLOAD[1], rel=5e-2)  # a1 has the smallest sensitivity (§5.2.2)
    assert np.allclose(law.controller_theta_p, theta, rtol=1e-2)  # the law follows within a frame
    t = np.arange(n) / FS
    ym = control.forced_response(reference_model(TWO_PI * 900.0), T=t, U=rec["r"]).outputs
    last = slice(n - int(0.1 * FS), n)
    # model following over the last 0.1 s: within 2 % of the 3 µm amplitude (sampling shifts ~1 sample)
    assert np.max(np.abs(rec["y"][last] - ym[last])) < 0.02 * 3e-6
    assert law.status.level == "ok" and law.status.updates > 0


def test_fixed_mode_does_not_adapt() -> None:
    law = ModelReferenceAdaptiveControl(MracParams(theta0=PAYLOAD, adaptive=False), FS)
    run_loop(law, NO_PAYLOAD, 2000, triangle)
    assert np.array_equal(law.theta_p, np.array(PAYLOAD))
    assert np.array_equal(law.controller_theta_p, np.array(PAYLOAD))


def test_manual_update_controller_is_the_only_map_when_interval_is_zero() -> None:
    law = ModelReferenceAdaptiveControl(MracParams(theta0=PAYLOAD, controller_update_samples=0), FS)
    run_loop(law, NO_PAYLOAD, 4000, triangle)
    assert np.array_equal(law.controller_theta_p, np.array(PAYLOAD))  # estimates moved, law did not
    assert not np.allclose(law.theta_p, PAYLOAD, rtol=1e-3)
    status = law.update_controller()
    assert status.level == "ok" and status.updates == 1
    assert np.array_equal(law.controller_theta_p, law.theta_p)


def test_estimates_at_their_bounds_are_projected_and_the_law_keeps_its_last_good_parameters() -> None:
    # the box excludes the true b0 = 2.33 (ours 1.5–2.1): the estimate must be clipped at 2.1
    bounds = ParameterBounds(lower=(1.5, 0.0, 1e6), upper=(2.1, 1e4, 1e8))
    law = ModelReferenceAdaptiveControl(MracParams(theta0=PAYLOAD, bounds=bounds), FS)
    rec = run_loop(law, NO_PAYLOAD, 8000, triangle)
    assert law.theta_p[0] == pytest.approx(2.1)
    assert law.status.level == "warn" and "b0 clipped to its upper bound" in law.status.reason
    assert law.status.rejected_updates > 0
    assert law.controller_theta_p[0] < 2.1  # never built from a clipped estimate
    assert np.all(np.isfinite(rec["u"])) and np.max(np.abs(rec["y"])) < 4e-6  # loop stays bounded


def test_an_unstable_adaptive_law_is_contained() -> None:
    """Γ 100x the §6.4.2 tuning makes the integration unstable at 40 kHz; the loop must survive."""
    gain = tuple(100.0 * g for g in (5e6, 5e1, 5e7))
    params = MracParams(theta0=PAYLOAD, adaptive_gain_thesis=gain)  # type: ignore[arg-type]
    law = ModelReferenceAdaptiveControl(params, FS)
    rec = run_loop(law, NO_PAYLOAD, 8000, triangle)
    assert law.status.level == "error" and "numerical stability limit" in law.status.reason
    box = default_bounds(PAYLOAD)
    assert np.all(law.controller_theta_p >= box.lower) and np.all(law.controller_theta_p <= box.upper)
    assert np.all(np.isfinite(rec["u"])) and np.max(np.abs(rec["y"])) < 4e-6


def test_huge_gain_without_bounds_is_stopped_before_estimates_become_non_finite() -> None:
    unbounded = ParameterBounds(lower=(-1e300,) * 3, upper=(1e300,) * 3)  # type: ignore[arg-type]
    gain = tuple(1e4 * g for g in (5e6, 5e1, 5e7))
    params = MracParams(theta0=PAYLOAD, adaptive_gain_thesis=gain, bounds=unbounded)  # type: ignore[arg-type]
    law = ModelReferenceAdaptiveControl(params, FS)
    rec = run_loop(law, NO_PAYLOAD, 8000, triangle)
    assert law.status.level == "error" and "numerical stability limit" in law.status.reason
    assert np.all(np.isfinite(law.theta_p)) and np.all(np.isfinite(law.controller_theta_p))
    assert np.all(np.isfinite(rec["u"])) and np.max(np.abs(rec["y"][-1000:])) < 4e-6


def test_non_finite_adaptive_law_updates_are_rejected_and_the_law_keeps_its_parameters() -> None:
    law = ModelReferenceAdaptiveControl(MracParams(theta0=NO_PAYLOAD, controller_update_samples=0), FS)
    loop = Loop(law, NO_PAYLOAD, triangle)
    loop.run(400)
    law.update_controller()
    in_use = law.controller_theta_p
    law.estimator.state[12] = math.inf  # Q[0] of (D.5) (integral_adaptive state layout θ, R, Q, …)
    loop.run(200)
    status = law.update_controller()
    assert status.level == "error" and "non-finite update rejected" in status.reason
    assert status.rejected_samples > 0
    assert np.array_equal(law.controller_theta_p, in_use)


def test_non_finite_measurement_holds_the_command_and_reports_error() -> None:
    law = ModelReferenceAdaptiveControl(MracParams(theta0=NO_PAYLOAD), FS)
    rec = run_loop(law, NO_PAYLOAD, 3000, triangle, bad_samples=(1000,))
    assert rec["u"][1000] == rec["u"][999]
    assert np.all(np.isfinite(rec["u"])) and np.all(np.isfinite(law.theta_p))
    # the latest controller update after the bad sample carries it; later frames are ok again
    law2 = ModelReferenceAdaptiveControl(MracParams(theta0=NO_PAYLOAD, controller_update_samples=0), FS)
    loop = Loop(law2, NO_PAYLOAD, triangle)
    loop.run(1200, bad_samples=(1000,))
    assert law2.status.level == "error" and "non-finite input" in law2.status.reason
    assert law2.update_controller().level == "error"
    loop.run(100)
    assert law2.update_controller().level == "ok"


def test_blown_up_information_matrix_restarts_the_adaptive_law_from_the_law_in_use() -> None:
    law = ModelReferenceAdaptiveControl(MracParams(theta0=NO_PAYLOAD, controller_update_samples=0), FS)
    run_loop(law, NO_PAYLOAD, 400, triangle)
    in_use = law.controller_theta_p
    law.estimator.state[3] = math.inf  # R[0, 0] (integral_adaptive state layout θ, R, Q, …)
    status = law.update_controller()
    assert status.level == "error" and "blew up" in status.reason
    assert np.array_equal(law.theta_p, in_use) and np.all(np.isfinite(law.estimator.information))


def test_validated_names_the_field_and_equation() -> None:
    with pytest.raises(ValueError, match=r"observer_cutoff_hz.*\(E\.3\)"):
        MracParams(theta0=PAYLOAD, observer_cutoff_hz=0.0).validated()
    with pytest.raises(ValueError, match=r"b0.*E\.1"):
        MracParams(theta0=(-1.0, 127.0, 18.1e6)).validated()
    with pytest.raises(ValueError, match=r"forgetting_factor.*\(D\.5\)"):
        MracParams(theta0=PAYLOAD, forgetting_factor=-2.0).validated()


def test_set_params_switches_adaptation_off_in_place_and_rejects_invalid() -> None:
    law = ModelReferenceAdaptiveControl(MracParams(theta0=PAYLOAD), FS)
    loop = Loop(law, NO_PAYLOAD, triangle)
    loop.run(2000)
    with pytest.raises(ValueError, match="alpha0"):
        law.set_params(replace(law.params, alpha0=-1.0))
    assert law.params.alpha0 == 1e-3
    law.set_params(replace(law.params, adaptive=False))
    assert np.array_equal(law.controller_theta_p, np.array(PAYLOAD))  # fixed mode: θ_p = theta0
    rec = loop.run(2)
    assert abs(rec["u"][0]) > 1.0  # integrator state kept (≈ r/(b0/a0) ≈ 10 V), not reset to 0
    assert law.status.level == "ok"


def test_a_diverging_command_restarts_from_theta0_and_holds_the_output() -> None:
    law = ModelReferenceAdaptiveControl(MracParams(theta0=PAYLOAD, command_limit_v=20.0), FS)
    rec = run_loop(law, NO_PAYLOAD, 800, triangle)  # 3 µm needs ≈ 28 V > 20 V: the guard must trip
    assert law.status.level == "error" and "diverged" in law.status.reason
    assert np.max(np.abs(rec["u"])) <= 20.0


def test_a_stiff_adaptive_law_is_restarted_before_its_integrator_goes_unstable() -> None:
    """4x the §6.4.2 Γ: λ_max(ΓR)·T_s crosses RK4's bound as R accumulates; the MRAC restarts the
    adaptive law from the parameters in use instead of following a diverging estimate."""
    gain = tuple(4.0 * g for g in (5e6, 5e1, 5e7))
    law = ModelReferenceAdaptiveControl(MracParams(theta0=PAYLOAD, adaptive_gain_thesis=gain), FS)  # type: ignore[arg-type]
    loop = Loop(law, NO_PAYLOAD, triangle)
    reasons = []
    for _ in range(20):
        rec = loop.run(1000)
        reasons.append(law.update_controller().reason)
    assert any("numerical stability limit" in r for r in reasons)
    assert np.max(np.abs(rec["y"])) < 3.2e-6  # still tracking the 3 µm triangle
    assert law.controller_theta_p[0] == pytest.approx(NO_PAYLOAD[0], rel=0.02)
