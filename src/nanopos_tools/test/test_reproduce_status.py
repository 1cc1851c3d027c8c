"""`nanopos reproduce` verdicts: a tolerance needs its cause, a note alone does not pass, the
report's summary line counts within / not comparable / off (issue 24 item 4)."""
from __future__ import annotations

import warnings

from nanopos_plant.reproduction import ReproductionRecord, problems, status
from nanopos_tools.reproduce import ReproductionRun, markdown_report, reproduce, summary, text_table


def _record(ours: float, thesis: float | None = 1.0, **kwargs: object) -> ReproductionRecord:
    return ReproductionRecord("9.9", "row", "q", ours, thesis, "m", **kwargs)  # type: ignore[arg-type]


def test_a_note_alone_no_longer_passes() -> None:
    # before issue 24 a record without a tolerance but with a note was accepted by the tests and
    # the report compared it against a silent 5 % default
    noted = _record(1.01, note="why it may differ")
    assert status(noted) == "no tolerance"
    assert problems([noted]) and "no tolerance" in problems([noted])[0]
    uncaused = _record(1.01, tolerance=0.05)  # a tolerance without its cause is not enough either
    assert status(uncaused) == "no tolerance"


def test_tolerance_with_a_cause_passes_within_and_fails_beyond() -> None:
    within = _record(1.04, tolerance=0.05, cause="printed digits")
    off = _record(1.5, tolerance=0.05, cause="printed digits")
    assert status(within) == "ok" and problems([within]) == []
    assert status(off) == "off"
    assert "off by" in problems([off])[0]
    assert status(_record(float("nan"), tolerance=0.05, cause="x")) == "off"  # NaN never passes


def test_not_comparable_needs_no_tolerance_and_says_why() -> None:
    marked = _record(3.0, not_comparable="a different error")
    assert status(marked) == "not comparable" and problems([marked]) == []
    assert status(_record(3.0, thesis=None)) == "not comparable"  # nothing printed to compare with
    both = _record(3.0, tolerance=0.1, cause="x", not_comparable="y")
    assert "carries a tolerance" in problems([both])[0]


def test_expected_off_is_strict() -> None:
    off = _record(1.5, tolerance=0.05, cause="printed digits")
    assert problems([off], frozenset({("row", "q")})) == []
    fixed = _record(1.0, tolerance=0.05, cause="printed digits")
    assert "now ok" in problems([fixed], frozenset({("row", "q")}))[0]


def test_summary_line_counts_each_status() -> None:
    run = ReproductionRun(records=[
        _record(1.0, tolerance=0.01, cause="digits"), _record(1.001, tolerance=0.01, cause="digits"),
        _record(2.0, not_comparable="mismatch"), _record(2.0, thesis=None),
        _record(2.0, tolerance=0.01, cause="digits"), _record(1.0, note="only a note"),
    ])
    assert summary(run) == "2 within tolerance, 2 not comparable, 1 off, 1 without a stated tolerance"
    report = markdown_report(run)
    assert "**Summary:** 2 within tolerance, 2 not comparable, 1 off" in report
    assert "not comparable: mismatch" in report and "tolerance 1 %: digits" in report
    assert text_table(run).splitlines()[-1] == summary(run)


def test_report_of_quick_tables_has_no_record_without_a_tolerance() -> None:
    # the cheap analysis tables at quick size, through the report path the CLI uses
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = reproduce(["2.1", "(3.16)", "(3.48)", "4.2", "4.4", "(4.19)", "(4.20)", "6.4"], quick=True)
    assert not run.failures
    assert problems(run.records) == []
    line = summary(run)
    assert line.startswith(f"{len(run.records) - 1} within tolerance, 1 not comparable, 0 off"), line
    assert f"**Summary:** {line}." in markdown_report(run)
