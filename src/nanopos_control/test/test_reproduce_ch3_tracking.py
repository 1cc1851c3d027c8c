"""§3.5 tracking (Table 3.8 RMSE/ME) and fig. 3.21 anti-windup, simulated on the loop kernel."""
import math

import pytest

from nanopos_control.reproductions.chapter3_tracking import ROWS, figure_3_21, plot_figure_3_21, table_3_8_tracking
from nanopos_plant.reproduction import problems, status


@pytest.fixture(scope="module")
def tracking():
    return {(r.row, r.quantity): r for r in table_3_8_tracking(quick=True)}


def test_tracking_records_are_marked_not_comparable_with_the_reason(tracking):
    # issue 24 item 4: the old 100 % tolerance passed anything; no number bounds the model's mismatch
    # with the measured stage, so the records say so instead of claiming agreement
    assert problems(list(tracking.values())) == []
    for row in ROWS:
        for quantity in ("rmse_m", "max_error_m"):
            record = tracking[(row, quantity)]
            assert status(record) == "not comparable" and "model mismatch" in record.not_comparable
            assert record.tolerance is None and 0.0 < record.ours < record.thesis  # below the measured ones


def test_one_sample_of_computational_delay_costs_a_little_tracking(tracking):
    # issue 24 item 6: one sample (10 µs at 100 kHz) is 1.4° of phase at the ~400 Hz bandwidths of
    # Table 3.8, so the error grows, by less than 5 % (measured +0.3…+2.6 %)
    for row in ROWS:
        for quantity in ("rmse_m", "max_error_m"):
            delayed = tracking[(f"{row}, 1-sample delay", quantity)]
            undelayed = tracking[(row, quantity)].ours
            assert delayed.extra["without_delay"] == undelayed
            assert 0.0 < delayed.ours / undelayed - 1.0 < 0.05, (row, quantity, delayed.ours, undelayed)
            assert f"{100 * (delayed.ours / undelayed - 1):+.1f} %" in delayed.note


def test_iff_and_mrc_are_the_two_best_schemes_as_in_the_thesis(tracking):
    ranked = sorted(ROWS, key=lambda row: tracking[(row, "rmse_m")].ours)
    assert set(ranked[:2]) == {"IFF", "MRC"}  # §3.5.2: "the best performing ... IFF ... and MRC"


def test_anti_windup_removes_the_windup_transient_in_both_cases(tmp_path):
    records = {r.row: r for r in figure_3_21(quick=True)}
    for case in ("input", "sensor"):
        with_aw = records[f"{case} limit, with anti-windup"].ours
        without = records[f"{case} limit, without anti-windup"].ours
        assert math.isfinite(with_aw) and without > 5.0 * with_aw, (case, with_aw, without)
        assert with_aw < 0.1e-6  # no transient beyond 10 % of the 1 µm amplitude
    assert plot_figure_3_21(tmp_path / "fig321.png").stat().st_size > 10_000
