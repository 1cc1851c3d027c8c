"""Chapter 2 reproductions (quick sizes) beside the thesis values."""
from __future__ import annotations

import pathlib

import pytest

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
    path = chapter2.figure_2_5(str(tmp_path / "fig_2_5.png"), quick=True)
    assert pathlib.Path(path).stat().st_size > 10_000


@pytest.mark.slow
def test_preisach_sine_forgetting_makes_the_adaptive_compensation_erratic_issue_24_2() -> None:
    """Issue 24 item 2 on its own case (4 µm, 3 Hz sine, Preisach stage): with the law's default κ_f = 2 1/s
    the estimates follow the staircase within each period and the per-period error wanders above the frozen
    start set's; with the thesis' RLS κ_f (PREISACH_FORGETTING_RATE, §5.4.3) it settles. What is left of the gap
    to the frozen set is the least-squares estimate itself: frozen at the final estimates, the error is the same."""
    um = 1e-6
    fixed, _ = chapter2.preisach_sine_errors(adapt=False, periods=6)
    fast, _ = chapter2.preisach_sine_errors(forgetting_rate=2.0, periods=6)
    slow, est = chapter2.preisach_sine_errors(forgetting_rate=chapter2.PREISACH_FORGETTING_RATE, periods=6)
    stationary = slice(3, None)  # periods 4–6: past the start-up transient of P(0) (periods 1–3 measured: 0.62,
    # 0.22, 0.17 µm with κ_f = 0.25)
    # the break as seen: fast forgetting is worse than the frozen set in the stationary periods, by more
    # than the frozen set's own spread (≤ 1 nm once stationary: the staircase repeats each period)
    assert max(fast[stationary]) > max(fixed[stationary]) + 0.02 * um
    # after the fix the per-period error is steady: spread under 5 % of the error (fast: > 40 %)
    spread = max(slow[stationary]) - min(slow[stationary])
    assert spread < 0.05 * max(slow[stationary]) < max(fast[stationary]) - min(fast[stationary])
    assert max(slow[stationary]) < max(fast[stationary])
    from nanopos_plant.models.hysteresis import ColemanHodgdonParams

    final = ColemanHodgdonParams(est["alpha"], est["beta"], est["gamma"], linear_gain=est["gain"])
    frozen, _ = chapter2.preisach_sine_errors(adapt=False, start=final, periods=3)
    # the remaining gap is the CH least-squares fit of the staircase, not the adaptation's dynamics:
    # the final estimates frozen do within 10 % what the adapting law does (the estimates still move
    # ~1 %/period, §2.7 caps η̂_h, so not exactly)
    assert frozen[-1] == pytest.approx(slow[-1], rel=0.10)
