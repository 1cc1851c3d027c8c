"""Chapter-3 reproductions against the thesis (Table 3.8, Tables 3.2–3.6, (3.16), (3.48))."""
from __future__ import annotations

import math
import warnings

import pytest

from nanopos_control.reproductions.chapter3 import TABLES, THESIS_PARAMS
from nanopos_control.tuning import FlatnessObjective, get_scheme
from nanopos_plant.models.presets import get_preset
from nanopos_plant.reproduction import problems, status

warnings.simplefilter("ignore")


@pytest.mark.parametrize(
    "table",
    ["3.8", "3.4", "3.6", "(3.16)", "(3.48)", pytest.param("3.3", marks=pytest.mark.slow),
     pytest.param("3.5", marks=pytest.mark.slow)],
)
def test_records_within_their_stated_tolerance(table: str) -> None:
    records = TABLES[table](True)
    assert records
    for r in records:
        print(f"{r.table} {r.row} {r.quantity}: ours {r.ours:.4g} thesis {r.thesis} ({r.rel_diff}) {status(r)}")
    # each record within a tolerance that states its cause, or marked not comparable with the reason
    assert problems(records) == []


def test_tuned_tolerances_come_from_the_flatness_of_j() -> None:
    """Table 3.4 (IFF): the tolerance is where J of (3.14) has risen by 0.1 % along k_i — computed,
    not chosen — and the thesis' k_i (+9 % from ours) lies inside it."""
    (record,) = TABLES["3.4"](True)
    assert record.tolerance == pytest.approx(record.extra["flat_width"])
    assert 0.05 < record.tolerance < 0.3 and status(record) == "ok"
    assert "computed" in record.cause
    # the thesis' point is within the flat region: it costs less than 0.1 % more than ours
    assert record.extra["cost_at_thesis"] / record.extra["cost"] - 1.0 < 1e-3


@pytest.mark.slow
def test_ppf_parameters_lie_in_a_flat_valley_so_are_not_compared() -> None:
    records = TABLES["3.2"](True)
    assert problems(records) == []
    assert {status(r) for r in records} == {"not comparable"}
    assert all("valley" in r.not_comparable for r in records)


def test_table_3_8_inverse_gamma_is_not_claimed() -> None:
    for r in TABLES["3.8"](True):
        if r.quantity == "inverse_gamma_s":
            assert math.isnan(r.ours) and "weights" in r.note


@pytest.mark.slow
def test_ppf_optimum_differs_but_thesis_point_is_no_flatter() -> None:
    records = TABLES["3.2"](True)
    ours = {r.quantity: r.ours for r in records}
    objective = FlatnessObjective(get_scheme("ppf"), get_preset("table_3_1"), include_instrumentation=False)
    j_ours, j_thesis = objective(ours), objective(THESIS_PARAMS["PPF"])
    assert j_ours <= j_thesis  # our optimum is at least as flat by (3.14)
    assert j_thesis <= 1.005 * j_ours  # … and the thesis' point is within 0.5 %: J is flat there


def test_one_sample_of_computational_delay_in_table_3_8() -> None:
    """Issue 24 item 6: a one-sample delay (10 µs, e^{-sT} by Padé) leaves every Table 3.8 loop stable
    and costs bandwidth (its phase lag at ~400 Hz is 1.4°): BW falls by a few percent, |T| peaks higher."""
    records = {(r.row, r.quantity): r for r in TABLES["3.8"](True)}
    for row in ("PPF", "IRC", "IFF", "PSD", "DI", "MRC"):
        bw = records[(f"{row}, 1-sample delay", "bandwidth_hz")]
        assert bw.extra["stable"] == 1.0 and status(bw) == "not comparable"
        assert bw.extra["without_delay"] == records[(row, "bandwidth_hz")].ours
        assert -0.06 < bw.extra["relative_change"] < 0.0, (row, bw.extra["relative_change"])
        assert bw.extra["peak_t_db"] > bw.extra["peak_t_db_without_delay"]
