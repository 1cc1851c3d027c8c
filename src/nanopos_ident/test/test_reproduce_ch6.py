"""Chapter 6 reproduction (quick size): fig. 6.4 bandwidth, fig. 6.8 traces, Table 6.3 records."""
from __future__ import annotations

import math

import numpy as np
import pytest

from nanopos_ident.reproductions import chapter6
from nanopos_plant.reproduction import problems, status

UM = 1e-6


def test_tables_are_registered() -> None:
    assert set(chapter6.TABLES) == {"6.3", "6.4", "6.8"}


def test_nominal_mrc_bandwidth_is_about_150_hz_fig_6_4() -> None:
    rec = {r.row: r for r in chapter6.figure_6_4(True)}["MRC nominal, Table 6.1 payload"]
    assert rec.thesis == 150.0
    # "approximately 150 Hz" read off a plot: 10 % (the record's own tolerance)
    assert rec.rel_diff is not None and abs(rec.rel_diff) < 0.1
    assert rec.extra["stable_with_instrumentation"] == 1.0


def test_estimates_learn_from_a_wrong_start_and_track_the_payload_change_fig_6_8() -> None:
    recs = chapter6.figure_6_8_records(True)
    assert problems(recs) == []
    by = {(r.row, r.quantity): r for r in recs}
    traces = recs[0].extra
    truth = chapter6.table_6_1_theta("no_payload")
    # the documented start is wrong: b0 −30 %, a1 −50 %, a0 −20 % of the stage's truth
    assert np.asarray(traces["theta0"]) / truth == pytest.approx(chapter6.START_FACTORS)
    for config in ("no payload", "payload"):
        for q in ("b0", "a0"):
            r = by[(f"estimate, {config}", q)]
            # linear simulated stage: b0, a0 converge to its truth; the tolerance is the settling left
            # (computed from the trace) + 2 %: quick run leaves ~3 % unsettled after the payload
            assert status(r) == "ok" and r.tolerance < 0.1, (config, q, r.rel_diff, r.tolerance)
        a1 = by[(f"estimate, {config}", "a1")]
        # biased upwards by the unmodelled 10 kHz amplifier pole: ~2x, not compared but explained
        assert status(a1) == "not comparable" and "amplifier pole" in a1.not_comparable
        assert 1.5 * a1.thesis < a1.ours < 2.5 * a1.thesis
        # dropping the pole removes the bias (issue: 129 vs 131); what is left is the probe pole's share
        dropped = by[(f"estimate, {config}, amplifier pole dropped", "a1")]
        assert status(dropped) == "ok" and abs(dropped.rel_diff) < 0.15, dropped
    # convergence from the wrong start and re-convergence after the payload, with settling times
    start = by[("settling, no payload", "settling_time_b0_s")].ours
    again = by[("settling, payload", "settling_time_a0_s")].ours
    duration, t_on = chapter6.sizes(True)
    assert 0.0 < start < t_on and 0.0 < again < duration - t_on
    assert traces["time"].size == traces["b0"].size == traces["a0"].size
    assert np.all(np.diff(traces["time"]) == pytest.approx(1 / 40.0))  # down-sampled to 40 Hz (fig. 6.8)
    on = traces["payload_on_s"]
    before = traces["a0"][(traces["time"] > 0.6 * on) & (traces["time"] <= on)]
    after = traces["a0"][-5:]
    assert np.mean(after) < 0.9 * np.mean(before)  # the payload lowers ω0² (Table 6.1: -17 %)
    assert "error" not in set(traces["status"][1:])  # only the first frame (the wrong start) may warn


def test_table_6_3_records_have_thesis_values_side_by_side() -> None:
    recs = chapter6.table_6_3(True)
    assert len(recs) == 3 * 10
    assert problems(recs) == [] and {status(r) for r in recs} == {"not comparable"}
    by = {(r.row.split(")")[0], r.quantity): r for r in recs}
    for case in ("1", "2", "3"):
        for q in ("b0", "a1", "a0", "f0_hz", "damping", "dc_gain", "rmse", "max_error"):
            r = by[(case, q)]
            assert math.isfinite(r.ours) and r.thesis is not None
    # tracking error of T = W_m(900 Hz) on a 3 µm 50 Hz triangle: lag-bound ≈ 0.45 µm RMS (docstring)
    for case in ("1", "2"):
        rmse = by[(case, "rmse")]
        assert 0.35 * UM < rmse.ours < 0.6 * UM
        # the loop follows the reference model far better than it follows r
        assert rmse.extra["model_following_rmse"] < 0.1 * rmse.ours
        # the reason given is the computed lag bound r − W_m r, which is above the thesis' value
        assert "µm here (computed" in rmse.not_comparable
    # the 6 µm case scales the error with the amplitude (linear stage)
    assert by[("3", "rmse")].ours == pytest.approx(2 * by[("2", "rmse")].ours, rel=0.1)
    assert by[("1", "f0_hz")].ours == pytest.approx(744.0, rel=0.02)  # Table 6.1 no payload f0


def test_figure_6_8_writes_a_png(tmp_path) -> None:
    out = chapter6.figure_6_8(tmp_path / "fig_6_8.png", quick=True)
    assert out.exists() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
