"""Chapter 5 reproduced in simulation (quick size: 20 s, payload removed at 10 s)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nanopos_ident.reproductions import chapter5 as c5
from nanopos_plant.reproduction import ReproductionRecord, problems, status


@pytest.fixture(scope="module")
def quick_run() -> c5.Chapter5Run:
    return c5.run(quick=True)


def test_tables_are_registered_and_records_are_complete(quick_run: c5.Chapter5Run) -> None:
    assert set(c5.TABLES) == {"5.1", "5.2"}
    recs = c5.TABLES["5.2"](True)
    assert all(isinstance(r, ReproductionRecord) for r in recs)
    # 4 rows × (EKF, RLS, HEKF, IAL, Tab. 5.1); the IAL has no thesis value
    assert len(recs) == 20
    assert sum(r.thesis is None for r in recs) == 4
    assert all(np.isfinite(r.ours) and r.ours > 0 for r in recs)
    print("\n" + c5.rmse_table_markdown(True))  # ours / thesis side by side (pytest -s)


def test_triangle_rmse_sits_at_the_noise_floor_like_table_5_2(quick_run: c5.Chapter5Run) -> None:
    # Table 5.2: triangle-wave RMSE 1.65–1.72 nm for every estimator, with 1.26 nm measurement
    # noise. Here the stage's sensor+ADC noise is ≈ 1.2 nm RMS, so the EKFs' fit must be within
    # 2.5 nm, i.e. the model error adds at most ~2 nm in quadrature, as in the thesis.
    # (Δt₁ only at quick size: 7.5 s after the payload change the EKFs' a1 has not settled, see below)
    for method in ("ekf", "hekf"):
        assert quick_run.results[("triangle", method)].windows[0].rmse_m < 2.5e-9


def test_prbs_estimates_track_the_payload_change(quick_run: c5.Chapter5Run) -> None:
    # figs. 5.7: the EKFs settle near Table 5.1 for both configurations. Tolerance 2 % on the
    # natural frequency (the thesis' EKF estimates differ from Table 5.1 by a similar amount) and
    # 10 % on b₀ (the unmodelled 10 kHz amplifier and 100 kHz probe poles bias the fit).
    for method in ("ekf", "hekf"):
        payload, no_payload = (w.estimate for w in quick_run.results[("prbs", method)].windows)
        assert payload.f0_hz == pytest.approx(423.0, rel=0.02)
        assert no_payload.f0_hz == pytest.approx(483.0, rel=0.02)
        assert payload.b0 == pytest.approx(0.808, rel=0.10)
        assert no_payload.b0 == pytest.approx(1.07, rel=0.10)


def test_ekf_prbs_fit_beats_the_initial_guess(quick_run: c5.Chapter5Run) -> None:
    # The estimates must explain the response far better than θ₀ of §5.4.3 does (θ₀ puts the
    # resonance at 390 Hz, so its PRBS RMSE is of the order of the response itself).
    rec = quick_run.experiments["prbs"]
    from nanopos_ident.laws.prefilters import signal_chain_filter
    from nanopos_ident.offline import window_fit

    theta0 = np.tile([0.5, 70.0, 6e6], (rec.time.size, 1))
    base = window_fit(rec.time, rec.u_command, rec.displacement, theta0, rec.windows[0], c5.FS,
                      signal_chain_filter(1e3))
    ours = quick_run.results[("prbs", "ekf")].windows[0]
    assert ours.rmse_m < 0.2 * base.rmse_m


def test_figure_writes_a_png(quick_run: c5.Chapter5Run, tmp_path: Path) -> None:
    out = c5.figure_estimates("prbs", tmp_path / "fig_5_7.png", quick=True)
    assert out.exists() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_experiment_has_the_payload_removed_half_way(quick_run: c5.Chapter5Run) -> None:
    rec = quick_run.experiments["triangle"]
    assert rec.payload_off_s == pytest.approx(10.0)
    assert rec.windows == ((7.5, 10.0), (17.5, 20.0))  # Δt₁, Δt₂ of §5.5.1 scaled to 20 s
    # the triangle is 1 V at the actuator scale: ≈ b₀/a₀ · 1 V ≈ 0.114 µm of displacement
    assert np.max(np.abs(rec.true_displacement[: 90_000])) == pytest.approx(0.114e-6, rel=0.1)


def _batch_ls_errors(**experiment: object) -> np.ndarray:
    """Relative errors of (b0, a1, a0) of the batch least-squares fit of z = θᵀφ (§5.3.1), the
    limit RLS converges to, over 1–3 s of a 6 s triangle run with the payload on."""
    from nanopos_ident.laws.prefilters import Chapter5PrefilterParams, signal_chain_filter
    from nanopos_ident.laws.regressor import RegressorFilter

    rec = c5.simulate_experiment("triangle", duration_s=6.0, **experiment)  # type: ignore[arg-type]
    z, phi = RegressorFilter(Chapter5PrefilterParams().transfer_function(), signal_chain_filter(1e3),
                             c5.FS).batch(rec.u_command, rec.displacement)
    inside = (rec.time >= 1.0) & (rec.time < 3.0)
    theta = np.linalg.lstsq(phi[inside], z[inside], rcond=None)[0]
    return theta / c5.true_theta("payload") - 1.0


def test_triangle_smoothing_and_dac_noise_are_what_biased_the_triangle_estimates() -> None:
    # Issue 24 item 1, the decisive experiment: the same stage, pre-filter and data length; only the
    # corner smoothing and the DAC's noise differ. With the chapter's settings the fit is within the
    # targets (2 % b0, a0; 15 % a1); with §2.4.1's 10 % smoothing the resonance is hardly excited and
    # b0, a0 miss by several %; with the ADC's 15 effective bits given to the DAC too, its 3.5 mV of
    # unseen input noise drives the resonance and a1 collapses (−40…−50 %), as RLS and the IAL did.
    ours = _batch_ls_errors()
    assert np.all(np.abs(ours[[0, 2]]) < 0.02) and abs(ours[1]) < 0.15, ours
    smoothed = _batch_ls_errors(linear_fraction=0.9)
    assert np.all(np.abs(smoothed[[0, 2]]) > 0.04), smoothed
    noisy_dac = _batch_ls_errors(dac_effective_bits=15.0)
    assert noisy_dac[1] < -0.3, noisy_dac


def test_triangle_smoothing_keeps_the_resonance_harmonics() -> None:
    # the 400–500 Hz harmonics (both resonances) carry the information on a1 and on a0 apart from
    # b0/a0: 1 % smoothing keeps them within 10 % of the unsmoothed triangle's, 10 % cuts them tenfold
    ideal = c5.resonance_harmonics(1.0)
    assert c5.resonance_harmonics(c5.TRIANGLE_LINEAR_FRACTION) > 0.9 * ideal
    assert c5.resonance_harmonics(0.9) < 0.1 * ideal


def test_triangle_information_allows_the_targets() -> None:
    # Cramér–Rao bound of one 25 s window: with the chapter's settings 3σ lies well inside the targets
    # (2 % b0, a0; 15 % a1), so a miss is a bias of the law, not a lack of information; with the 10 %
    # smoothing and the noisy DAC the bound on b0, a0 alone is ~1 % (2 % would be a 2σ event)
    for cfg in c5.CONFIGS:
        crb = c5.triangle_information(cfg)
        assert 3 * crb[0] < 0.02 and 3 * crb[2] < 0.02 and 3 * crb[1] < 0.15, (cfg, crb)
        before = c5.triangle_information(cfg, dac_effective_bits=15.0, linear_fraction=0.9)
        assert np.all(before > 2.5 * crb), (cfg, before, crb)


# Issue 24 item 1: at full size every triangle estimate of EKF, HEKF and RLS meets the targets. At quick
# size (20 s) what is left off has not settled (NOTE_QUICK_TRIANGLE in the record): RLS's b0, a0 are
# still 2–3 % low 7.5 s in, and 7.5 s after the payload change the EKFs' a1 (Q₁) has not come back. RLS's
# b0 from the PRBS is another matter (not this item). Known off, listed so that the test fails both when
# another record goes off and when one of these comes within (then the list must shrink).
_OFF_5_1 = {
    "RLS, PRBS, with payload": ("b0", "dc_gain"),
    "RLS, PRBS, without payload": ("b0", "dc_gain"),
    "RLS, Triangle-wave, with payload": ("b0", "a0"),
    "RLS, Triangle-wave, without payload": ("b0", "a0"),
    "EKF, Triangle-wave, without payload": ("b0", "a1", "damping", "dc_gain"),
    "HEKF, Triangle-wave, without payload": ("b0", "a1", "damping", "dc_gain"),
}
KNOWN_OFF_5_1 = frozenset((row, q) for row, quantities in _OFF_5_1.items() for q in quantities)


def test_estimate_records_carry_tolerances_against_the_simulated_truth(quick_run: c5.Chapter5Run) -> None:
    records = c5.TABLES["5.1"](True)
    assert all(r.tolerance is not None and r.cause for r in records)
    assert problems(records, KNOWN_OFF_5_1) == []
    # PRBS with the EKFs: every estimate within 2 % (b0, a0, f0, DC gain) / 15 % (a1, ζ) of the truth
    assert all(status(r) == "ok" for r in records if "PRBS" in r.row and "RLS" not in r.row)


# the EKFs' a1 7.5 s after the payload change (above) shows in their fit of that window at quick size
KNOWN_OFF_5_2 = frozenset({("Triangle-wave, without payload", "rmse_ekf"),
                           ("Triangle-wave, without payload", "rmse_hekf")})


def test_rmse_records_compare_the_triangle_at_the_noise_floor(quick_run: c5.Chapter5Run) -> None:
    records = c5.TABLES["5.2"](True)
    assert problems(records, KNOWN_OFF_5_2) == []
    for r in records:
        if (r.row, r.quantity) in KNOWN_OFF_5_2:
            assert "quick run" in r.note
            continue
        if r.row.startswith("PRBS"):
            assert status(r) == "not comparable" and "second mode" in r.not_comparable
        elif r.thesis is not None:
            # the tolerance is 1 − floor/thesis + 2 %, the floor being the fit with the true parameters
            floor = next(x for x in records if x.row == r.row and x.quantity == "rmse_table_5_1").ours
            assert r.tolerance == pytest.approx(1.0 - floor / r.thesis + 0.02)
            assert status(r) == "ok" and r.ours >= 0.99 * floor
