"""Chapter 2 reproductions (quick sizes) beside the thesis values."""
from __future__ import annotations

import pathlib

import pytest

from nanopos_control.laws.hysteresis_compensation import HysteresisCompensationParams
from nanopos_control.reproductions import chapter2
from nanopos_plant.reproduction import problems, status


def _by_quantity(records: list, row: str) -> dict:
    return {r.quantity: r for r in records if r.row == row}


def test_table_2_1_gain_column_from_2_33() -> None:
    records = chapter2.TABLES["2.1"](True)
    assert records and problems(records) == []


def test_table_2_2_quick_linear_error_and_reduction() -> None:
    records = chapter2.TABLES["2.2"](True)
    assert problems(records) == []  # each compared record within its derived tolerance
    recs = _by_quantity(records, "2.5 µm @ 5.0 Hz")
    lin = recs["abs_error_linear"]
    # the linear tolerance is CH's misfit of the real actuator, the thesis' compensated residual
    # 0.016 µm of its 0.20 µm (8 %), plus two printed digits (2.5 %)
    assert lin.tolerance == pytest.approx(0.016 / 0.20 + 0.025) and status(lin) == "ok"
    assert status(recs["abs_error_compensated"]) == "not comparable"
    # the thesis reaches 92 %; the simulated actuator has the model's structure, so at least that
    assert recs["error_reduction"].ours > 90.0
    assert recs["abs_error_compensated"].ours < 0.1 * lin.ours


# Table 2.3's 7.5 µm row with the 2.5 µm set: ours 0.49 µm against the thesis' 0.67 µm (−27 %), beyond
# the CH misfit of that row (0.053 µm, 8 %); the cause is not found (the set's own K gives the same,
# `on_stage` scaling 0.23 µm). Known off: when it comes within, this list must shrink.
KNOWN_OFF_2_3 = frozenset({("7.5 µm @ 5.0 Hz", "abs_error"), ("7.5 µm @ 5.0 Hz", "rel_error")})


def test_table_2_3_parameters_from_another_amplitude_degrade_the_compensation() -> None:
    records = chapter2.TABLES["2.3"](True)
    assert problems(records, KNOWN_OFF_2_3) == []
    table_2_2 = _by_quantity(chapter2.TABLES["2.2"](True), "2.5 µm @ 5.0 Hz")
    frozen = next(r for r in records if r.row == "2.5 µm @ 5.0 Hz" and r.quantity == "abs_error")
    # parameters of the wrong amplitude: several times the adapted compensation's error (Table 2.2)
    assert frozen.ours > 5.0 * table_2_2["abs_error_compensated"].ours


@pytest.mark.slow
def test_preisach_stage_mismatch_and_figure_2_5(tmp_path: pathlib.Path) -> None:
    records = chapter2.TABLES["2.2-preisach"](True)
    assert problems(records) == [] and {status(r) for r in records} == {"not comparable"}
    recs = _by_quantity(records, "2.5 µm @ 5.0 Hz")
    # mismatch: compensation still helps (thesis PRBS case: 59 %), but less than on the CH stage
    assert 30.0 < recs["error_reduction"].ours < 95.0
    # the reduction is reported beside the thesis' 90–94 %, with the frozen start set's beside it
    assert "90–94 %" in recs["error_reduction"].note and recs["error_reduction"].thesis == 92.0
    fixed = recs["abs_error_fixed_parameters"]
    assert status(fixed) == "not comparable" and fixed.ours > 0
    assert recs["error_reduction_fixed_parameters"].ours == pytest.approx(
        100.0 * (1.0 - fixed.ours / recs["abs_error_linear"].ours))
    # issue 24 item 2: with the projection onto §2.2.1 the adaptive error is 0.056 µm against the frozen set's
    # 0.0645 µm (measured; 0.071 µm with the analytic u̇ alone); 2 %: the seeds' spread (per-row test below)
    assert recs["abs_error_compensated"].ours <= 1.02 * fixed.ours
    path = chapter2.figure_2_5(str(tmp_path / "fig_2_5.png"), quick=True)
    assert pathlib.Path(path).stat().st_size > 10_000


@pytest.mark.slow
def test_preisach_sine_differenced_udot_makes_the_adaptive_compensation_erratic_issue_24_2() -> None:
    """Issue 24 item 2 on its own case (4 µm, 3 Hz sine, Preisach stage, start at the 5 µm set). With u̇ of the
    regressor the difference of the applied u_a (the law's default), each parameter update's jump of u_a enters
    the regressor: θ̂ leaves §2.2.1 (rejected updates) and the per-period error wanders above the frozen set's.
    With the analytic u̇ of §2.5 (the chapter's PREISACH_ESTIMATOR) no update is rejected and the stationary error
    is at most the frozen set's."""
    um = 1e-6
    stationary = slice(3, None)  # periods 4–6: past the start-up transient of P(0) (period 1: 0.44–0.62 µm)
    fixed, _ = chapter2.preisach_sine_errors(adapt=False, periods=6)
    diff, est_diff = chapter2.preisach_sine_errors(estimator={"voltage_derivative": "difference"}, periods=6)
    fixed_err = max(fixed[stationary])
    # the break as seen (measured 0.20–0.38 µm against 0.174 µm); 0.02 µm is over ten times the frozen
    # set's own period-to-period spread (the staircase repeats each period: < 2 nm)
    assert max(fixed[stationary]) - min(fixed[stationary]) < 0.002 * um
    assert max(diff[stationary]) > fixed_err + 0.02 * um
    assert est_diff["rejected_updates"] > 1000  # θ̂ outside β < γ/α ≤ 2β (§2.2.1) over thousands of samples
    ana, est_ana = chapter2.preisach_sine_errors(estimator=chapter2.PREISACH_ESTIMATOR, periods=6)
    assert chapter2.PREISACH_ESTIMATOR["voltage_derivative"] == "analytic"
    assert est_ana["rejected_updates"] == 0
    # at least as good as the frozen set, to its own spread (measured 0.155–0.159 µm against 0.174 µm)
    assert max(ana[stationary]) <= fixed_err + 0.002 * um
    # and steady: period-to-period spread under 5 % (difference: ~90 %)
    assert max(ana[stationary]) - min(ana[stationary]) < 0.05 * max(ana[stationary])


# -- issue 24 item 2: why the adaptive compensation does not beat the frozen start set on the Preisach rows ------

def _row(label: str) -> chapter2.Row:
    return next(r for r in chapter2.ROWS if r.label == label)


@pytest.mark.slow
def test_preisach_least_squares_target_is_biased_in_beta_on_the_7_5_um_row_issue_24_2() -> None:
    """The criterion of §2.5 itself, apart from forgetting, excitation in time and start-up: on data compensated at
    the start set (the set the plane was fitted to), the batch least-squares θ over one stationary period — where
    the RLS goes once θ̂(0) is forgotten — lies off that set, and frozen there the 7.5 µm row's error is far above
    the start set's. This is the full-size excess of that row (adaptive 0.454 µm against 0.361 µm)."""
    row = _row("7.5 µm @ 5.0 Hz")
    fit = chapter2.preisach_equation_error_fit(row, periods=5)
    start = chapter2.table_2_1_params(chapter2.START_SET)
    # the staircase's steps ring the 535 Hz mode: most of z̄ = s W_p w is equation error even at the set the plane
    # was fitted to (measured 0.79; 0.90 on the 2.5 Hz row)
    assert fit.error_share > 0.5
    # −w|u̇| and |u̇|u nearly collinear once w ≈ K u: Σφ̄φ̄ᵀ ill-conditioned, weak direction α and γ together with
    # β nearly still (measured 1.2e3 and (0.79, −0.06, 0.61); 3e3–3e4 on the other rows)
    assert fit.condition > 300.0
    w_alpha, w_beta, w_gamma = fit.weak_direction
    assert w_alpha > 0.5 and w_gamma > 0.5 and abs(w_beta) < 0.1
    # the target: β̂ +3.0 % (measured), and frozen there 0.66 µm against 0.36 µm (+83 %); the frozen runs' spread
    # over noise seeds 2–4 is 0.2 % on this row, so +30 % is far outside noise
    assert fit.least_squares.beta > 1.015 * start.beta
    assert fit.max_error_least_squares > 1.3 * fit.max_error_start


@pytest.mark.slow
def test_preisach_weak_direction_costs_little_on_the_2_5_um_row_issue_24_2() -> None:
    """Along the weak α–γ direction the least-squares target is far away (α −59 %, γ −45 %, measured) but the
    compensation hardly changes: frozen there the error is within noise of the start set's. The quick-size
    excess of this row with the analytic u̇ alone (+10 %) is therefore the estimates' excursion on the way (α̂ +43 %
    after the start from the virgin curve, still +17 % in period 5), not the target; at full size the row matches
    the frozen set."""
    fit = chapter2.preisach_equation_error_fit(_row("2.5 µm @ 5.0 Hz"), periods=5)
    start = chapter2.table_2_1_params(chapter2.START_SET)
    assert fit.least_squares.alpha < 0.7 * start.alpha and fit.least_squares.gamma < 0.7 * start.gamma
    # measured −1.2 %; 5 %: over twice the frozen runs' spread across noise seeds 2–4 (1.9 % on this row)
    assert abs(fit.max_error_least_squares / fit.max_error_start - 1.0) < 0.05


@pytest.mark.slow
def test_preisach_error_dead_zone_makes_the_compensation_worse_issue_24_2() -> None:
    """A dead zone (§6.6.2) is not the cure here: the equation error at the right set is mostly the staircase's
    impulses (test above), so the samples outside the dead zone are exactly the biased ones and θ̂ follows them
    (5 µm @ 5 Hz, quick: 0.199 µm with g_0 = 100 µm/s against 0.168 µm without and 0.175 µm frozen, measured)."""
    row = _row("5.0 µm @ 5.0 Hz")
    analytic = {"voltage_derivative": "analytic"}  # without the chapter's projection: the dead zone alone
    plain = chapter2.run_feedforward(chapter2.Preisach(chapter2.preisach_params(row.amplitude)), row, True, 5,
                                     estimator=analytic)
    dz = chapter2.run_feedforward(chapter2.Preisach(chapter2.preisach_params(row.amplitude)), row, True, 5,
                                  estimator={**analytic, "error_dead_zone": 1e-4})
    # 10 %: five times the adaptive runs' spread over noise seeds 2–4 (1 %, 2.5 µm row)
    assert dz.max_error > 1.1 * plain.max_error


def test_error_dead_zone_and_ratio_band_reject_bad_values() -> None:
    start = chapter2.table_2_1_params(chapter2.START_SET).with_linear_gain(0.155e-6)
    with pytest.raises(ValueError, match="error_dead_zone must be >= 0"):
        HysteresisCompensationParams.from_hysteresis(start, error_dead_zone=-1.0)
    for band in ((1.5, 1.4), (0.9, 1.4), (1.2, 2.1), (0.0, 1.0)):
        with pytest.raises(ValueError, match="ratio_min, ratio_max must satisfy"):
            HysteresisCompensationParams.from_hysteresis(start, ratio_min=band[0], ratio_max=band[1])
    with pytest.raises(ValueError, match="ratio_min 1.3 would not be used: ratio_max = 0"):
        HysteresisCompensationParams.from_hysteresis(start, ratio_min=1.3)
    # ratio_max alone: the lower bound is §2.2.1's own, 1
    assert HysteresisCompensationParams.from_hysteresis(start, ratio_max=1.5).ratio_max == 1.5
    # defaults: both off, today's behaviour
    params = HysteresisCompensationParams.from_hysteresis(start)
    assert (params.error_dead_zone, params.ratio_min, params.ratio_max) == (0.0, 0.0, 0.0)


# quick size, start at the 5 µm set, adaptive / frozen (measured): 0.87, 0.99, 0.95, 0.88 with the projection onto
# §2.2.1 of PREISACH_ESTIMATOR (1.10, 1.08, 0.96, 1.00 with the analytic u̇ alone)
_ADAPTIVE_VS_FIXED = ["2.5 µm @ 5.0 Hz", "5.0 µm @ 2.5 Hz", "5.0 µm @ 5.0 Hz", "7.5 µm @ 5.0 Hz"]


@pytest.mark.slow
@pytest.mark.parametrize("label", _ADAPTIVE_VS_FIXED)
def test_preisach_adaptive_at_least_as_good_as_the_frozen_set_quick_issue_24_2(label: str) -> None:
    row = _row(label)
    periods = chapter2._periods(row, True)
    adaptive = chapter2.run_feedforward(chapter2.Preisach(chapter2.preisach_params(row.amplitude)), row, True,
                                        periods, estimator=chapter2.PREISACH_ESTIMATOR)
    fixed = chapter2.run_feedforward(chapter2.Preisach(chapter2.preisach_params(row.amplitude)), row, True,
                                     periods, adapt=False)
    # the projection of PREISACH_ESTIMATOR holds θ̂ in §2.2.1 (to the Newton steps' rounding), no update rejected
    est = adaptive.estimates
    lo, hi = chapter2.PREISACH_RATIO_BAND
    assert lo * (1 - 1e-9) <= est["gamma"] / (est["alpha"] * est["beta"]) <= hi * (1 + 1e-9)
    assert est["rejected_updates"] == 0
    # 2 %: the run-to-run noise, the spread over noise seeds 2–4 of the frozen runs (1.9 % on the 2.5 µm row,
    # 0.2 % on the 7.5 µm row) and of the adaptive ones (1.0 %, 2.5 µm row)
    assert adaptive.max_error <= 1.02 * fixed.max_error
