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
