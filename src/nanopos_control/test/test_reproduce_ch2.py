"""Chapter 2 reproductions (quick sizes) beside the thesis values."""
from __future__ import annotations

import pathlib

import pytest

from nanopos_control.reproductions import chapter2


def _by_quantity(records: list, row: str) -> dict:
    return {r.quantity: r for r in records if r.row == row}


def test_table_2_1_gain_column_from_2_33() -> None:
    for rec in chapter2.TABLES["2.1"](True):
        assert rec.rel_diff is not None and abs(rec.rel_diff) < rec.tolerance


def test_table_2_2_quick_linear_error_and_reduction() -> None:
    recs = _by_quantity(chapter2.TABLES["2.2"](True), "2.5 µm @ 5.0 Hz")
    lin = recs["abs_error_linear"]
    assert lin.rel_diff is not None and abs(lin.rel_diff) < lin.tolerance
    # the thesis reaches 92 %; the simulated actuator has the model's structure, so at least that
    assert recs["error_reduction"].ours > 90.0
    assert recs["abs_error_compensated"].ours < 0.1 * lin.ours


def test_table_2_3_parameters_from_another_amplitude_degrade_the_compensation() -> None:
    for rec in chapter2.TABLES["2.3"](True):
        # model of the wrong amplitude: within 50 % of the thesis' degraded errors (its actuator
        # is not exactly CH, ours is); the point is the order of magnitude vs Table 2.2
        assert rec.rel_diff is not None and abs(rec.rel_diff) < rec.tolerance, rec


@pytest.mark.slow
def test_preisach_stage_mismatch_and_figure_2_5(tmp_path: pathlib.Path) -> None:
    recs = _by_quantity(chapter2.TABLES["2.2-preisach"](True), "2.5 µm @ 5.0 Hz")
    # mismatch: compensation still helps (thesis PRBS case: 59 %), but less than on the CH stage
    assert 30.0 < recs["error_reduction"].ours < 95.0
    path = chapter2.figure_2_5(str(tmp_path / "fig_2_5.png"), quick=True)
    assert pathlib.Path(path).stat().st_size > 10_000
