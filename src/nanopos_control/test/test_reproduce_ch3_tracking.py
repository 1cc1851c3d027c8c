"""§3.5 tracking (Table 3.8 RMSE/ME) and fig. 3.21 anti-windup, simulated on the loop kernel."""
import math

import pytest

from nanopos_control.reproductions.chapter3_tracking import ROWS, figure_3_21, plot_figure_3_21, table_3_8_tracking


@pytest.fixture(scope="module")
def tracking():
    return {(r.row, r.quantity): r for r in table_3_8_tracking(quick=True)}


def test_every_scheme_tracks_within_a_factor_of_two_of_the_measured_errors(tracking):
    # The model lacks the real stage's unmodelled modes and DAC artefacts; a factor of two is
    # what a model of this fidelity supports (the record's tolerance says the same).
    for row in ROWS:
        for quantity in ("rmse_m", "max_error_m"):
            record = tracking[(row, quantity)]
            assert 0.5 <= record.ours / record.thesis <= 2.0, (row, quantity, record.ours, record.thesis)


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
