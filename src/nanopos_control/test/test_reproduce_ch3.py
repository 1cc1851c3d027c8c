"""Chapter-3 reproductions against the thesis (Table 3.8, Tables 3.2–3.6, (3.16), (3.48))."""
from __future__ import annotations

import math
import warnings

import control
import numpy as np
import pytest

from nanopos_control.laws.model_reference import (
    ModelReferenceControl,
    ModelReferenceParams,
    reference_model,
    truncated_dominant_mode,
)
from nanopos_control.reproductions import mrc_readings
from nanopos_control.reproductions.chapter3 import TABLES, THESIS_PARAMS
from nanopos_control.tuning import FlatnessObjective, get_scheme
from nanopos_plant.models.presets import get_preset
from nanopos_plant.reproduction import ReproductionRecord, problems, status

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
        undelayed = records[(row, "bandwidth_hz")]  # MRC keeps a reading; its delay records stay on Table 3.7's loop
        assert bw.extra["without_delay"] == undelayed.extra.get("as_implemented", undelayed.ours)
        assert -0.06 < bw.extra["relative_change"] < 0.0, (row, bw.extra["relative_change"])
        assert bw.extra["peak_t_db"] > bw.extra["peak_t_db_without_delay"]


# --- Table 3.8, MRC row: the readings of App. E (issue 24 item 5) ---------------------------------
@pytest.fixture(scope="module")
def mrc_row() -> dict[str, ReproductionRecord]:
    return {r.quantity: r for r in TABLES["3.8"](True) if r.row == "MRC"}


def _frequency_grid_measures(cutoffs_hz: tuple[float, float, float]) -> tuple[float, float, float]:
    """BW, ‖N‖₂, ‖D‖∞ of the Table 3.7-structured MRC law on the three-mode stage, by plain complex
    arithmetic on a frequency grid — a route independent of the state-space interconnection."""
    fc, fm, fl = cutoffs_hz
    modes = get_preset("table_3_1").model.modes
    f = np.logspace(-1.0, 6.0, 60_000)
    s = 2j * np.pi * f
    g_w = sum(m.gain / (s**2 + 2 * m.damping * m.natural_frequency * s + m.natural_frequency**2) for m in modes)
    b0, a1, a0 = truncated_dominant_mode(modes, 1)
    k = ModelReferenceControl(ModelReferenceParams(b0, a1, a0, fc, fm, fl), 100e3).controller_lti()
    k_r, k_y = (np.asarray(control.frequency_response(k[0, i], 2 * np.pi * f).complex).reshape(-1) for i in (0, 1))
    wc = 2 * np.pi * fc
    w_f = wc**2 / (s**2 + np.sqrt(2) * wc * s + wc**2)
    s_i = 1.0 / (1.0 - k_y * w_f * g_w * w_f)  # (3.11): the law adds its feedback with its own sign
    t = k_r * w_f * g_w * s_i  # (3.8), r → w
    bw = f[np.argmax(np.abs(1.0 - t) >= 1 / np.sqrt(2))]  # (3.10) first −3 dB crossing, on the grid
    n2 = np.sqrt(2.0 * np.trapezoid(np.abs(k_y * w_f * w_f * g_w * s_i) ** 2, f))  # two-sided ∫|N|² df
    return float(bw), float(n2), float(np.max(np.abs(g_w * s_i)))  # (3.12), d_u at u_a


def test_mrc_readings_are_computed_not_copied(mrc_row: dict[str, ReproductionRecord]) -> None:
    """The kept reading and the as-implemented loop, recomputed on a frequency grid, match the tabulated
    values; the as-implemented loop also matches the production analysis (loop_plant/loop_measures).
    Tolerances: 60 000 log points over 7 decades are 2.7e-4 apart in ln f, so BW is resolved to 0.03 %;
    the grid's peak and trapezoid integral of these well-damped loops to < 0.5 %."""
    readings = {r["label"]: r for r in mrc_row["bandwidth_hz"].extra["readings"]}
    kept = readings[mrc_row["bandwidth_hz"].extra["reading"]]
    bw, n2, dinf = _frequency_grid_measures(tuple(kept["cutoffs_hz"]))
    assert kept["bandwidth_hz"] == pytest.approx(bw, rel=5e-4)
    assert kept["h2_noise"] == pytest.approx(n2, rel=5e-3)
    assert kept["hinf_disturbance"] == pytest.approx(dinf, rel=5e-3)
    baseline = readings[mrc_readings.BASELINE.label]
    bw0, n20, dinf0 = _frequency_grid_measures(mrc_readings.TABLE_3_7_HZ)
    assert baseline["bandwidth_hz"] == pytest.approx(bw0, rel=5e-4)
    assert baseline["h2_noise"] == pytest.approx(n20, rel=5e-3)
    assert baseline["hinf_disturbance"] == pytest.approx(dinf0, rel=5e-3)
    for quantity in ("bandwidth_hz", "h2_noise", "hinf_disturbance"):  # production path, plant_lti-built
        assert baseline[quantity] == pytest.approx(mrc_row[quantity].extra["as_implemented"], rel=2e-3)


def test_mrc_kept_reading_is_the_closest_by_the_stated_distance(mrc_row: dict[str, ReproductionRecord]) -> None:
    """distance = √(ln²(BW/434) + ln²(‖N‖₂/55.2)), recomputed here; the record carries the argmin."""
    readings = mrc_row["bandwidth_hz"].extra["readings"]
    assert len(readings) >= 20 and sum(r["stable"] for r in readings) >= 10

    def distance(r: dict[str, float]) -> float:
        if not r["stable"]:
            return math.inf
        return math.hypot(math.log(r["bandwidth_hz"] / 434.0), math.log(r["h2_noise"] / 55.2))

    best = min(readings, key=distance)
    assert mrc_row["bandwidth_hz"].extra["reading"] == best["label"]
    for quantity in ("bandwidth_hz", "h2_noise", "hinf_disturbance"):
        assert mrc_row[quantity].ours == best[quantity]
        assert status(mrc_row[quantity]) == "not comparable"  # still unresolved, said so
    baseline = next(r for r in readings if r["label"] == mrc_readings.BASELINE.label)
    assert distance(best) <= distance(baseline)
    assert best["label"] in mrc_row["bandwidth_hz"].note and "distance" in mrc_row["bandwidth_hz"].note


def test_mrc_full_model_design_makes_t_equal_w_m() -> None:
    """The full-model reading really is an MRC of (3.2): on the three-mode stage r → y_m equals W_m."""
    reading = mrc_readings.Reading("full", "full", "u_a", "y_m")
    loop = mrc_readings.closed_loop(reading, mrc_readings.stage_modes())
    f = np.array([50.0, 300.0, 1000.0, 1660.0, 3000.0])
    t = np.asarray(control.frequency_response(loop[1, 0], 2 * np.pi * f).complex).reshape(-1)
    w_m = np.asarray(control.frequency_response(reference_model(2 * np.pi * 2000.0), 2 * np.pi * f).complex).reshape(-1)
    assert np.max(np.abs(t - w_m)) < 1e-6  # exact model matching up to rounding of the 21×21 solve


def test_mrc_reference_model_below_seventh_order_is_inadmissible() -> None:
    """W_m orders 1–3 give no solution of (E.6) for n_p = 7 (App. E: n*_m = n*); order 7 does."""
    for order in (1, 2, 3):
        assert "(E.6)" in mrc_readings.reference_order_admissible(order)
    assert mrc_readings.reference_order_admissible(7) == ""


def test_mrc_printed_disturbance_norm_is_argued_not_a_d_u_to_w_norm(mrc_row: dict[str, ReproductionRecord]) -> None:
    """The other rows confirm the ‖D‖∞ definition; every MRC reading lies ≥ 10× above 295×10⁻⁵ µm/V,
    and that value would need the input loop gain ≥ 1 far above our loop's crossover."""
    d = mrc_row["hinf_disturbance"]
    assert d.extra["others_dinf"] < 0.01 and d.extra["others_n2"] < 0.01  # no row-specific normalisation
    assert d.extra["smallest_reading"] > 10 * d.thesis
    assert d.extra["cutoff_fit"] > 10 * d.thesis
    assert d.extra["half_band_hz"] > 2 * d.extra["loop_crossover_hz"]
    assert "refuted" in d.note and "misprint" in d.note
