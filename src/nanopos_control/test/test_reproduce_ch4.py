"""Chapter-4 reproductions beside the thesis values (records, tolerances, the Table 4.5 run, fig. 4.18a)."""
from __future__ import annotations

import math
import warnings
from pathlib import Path

import pytest

from nanopos_control.reproductions import chapter4
from nanopos_control.reproductions.chapter4 import TABLE_4_5_ROWS, TABLES, figure_4_18a, simulate_row
from nanopos_plant.reproduction import problems, status

warnings.filterwarnings("ignore", category=RuntimeWarning)


def test_tables_cover_the_chapter() -> None:
    assert {"(4.19)", "(4.20)", "4.2", "4.4.1", "4.3", "4.4", "fig4.14", "4.5"} <= set(TABLES)


@pytest.mark.parametrize("table", ["(4.19)", "(4.20)", "4.2", "4.4.1", "4.3", "4.4", "fig4.14"])
def test_analysis_records_agree_within_their_stated_tolerance(table: str) -> None:
    records = TABLES[table](True)
    assert records
    for r in records:
        assert math.isfinite(r.ours)
    # within a tolerance with its cause, or not comparable with the reason; a note alone fails
    assert problems(records) == []


def test_simulated_rc_row_beats_the_pi_row_by_two_orders() -> None:
    """200 Hz, 27 µm: PI alone ≈ 16 µm ME (Table 4.5), PI + RC ≈ 0.12 µm."""
    pi_row = next(r for r in TABLE_4_5_ROWS if r.tuning == "optimal" and r.frequency_hz == 200)
    rc_row = TABLE_4_5_ROWS[12]
    pi_res, rc_res = simulate_row(pi_row, 6), simulate_row(rc_row, 25)
    assert pi_res.me > 5e-6 and rc_res.me < 0.3e-6  # thesis 16 µm and 0.12 µm; our model ±2×
    assert rc_res.amplifier_saturations == 0
    assert rc_res.me_rel == pytest.approx(100 * rc_res.me / 13.875e-6, rel=0.01)


def test_table_4_5_quick_records_carry_thesis_values_and_notes() -> None:
    records = TABLES["4.5"](True)
    assert len(records) == 4 * len(chapter4.QUICK_ROWS)
    for r in records:
        assert r.thesis is not None and r.note.startswith("simulated")
        assert r.ours > 0
        # −85…+107 % at quick size: not a tolerance but the reason (quick size: still converging)
        assert status(r) == "not comparable" and "quick size" in r.not_comparable
    assert problems(records) == []


def test_figure_4_18a_writes_a_png(tmp_path: Path) -> None:
    out = figure_4_18a(tmp_path / "fig_4_18a.png", quick=True)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
