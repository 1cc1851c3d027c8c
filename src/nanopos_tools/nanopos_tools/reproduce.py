"""Regenerate the thesis' tables by simulation and analysis: collect every package's
reproductions, run them, and lay our values beside the published ones.

Importable for notebooks: `from nanopos_tools.reproduce import available_tables, reproduce`.
"""
from __future__ import annotations

import importlib
import math
import pkgutil
import sys
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from nanopos_plant.reproduction import NO_TOLERANCE, NOT_COMPARABLE, OFF, WITHIN, ReproductionRecord, status

_PACKAGES = ("nanopos_plant", "nanopos_control", "nanopos_ident")
TableFunction = Callable[[bool], list[ReproductionRecord]]


def available_tables() -> dict[str, TableFunction]:
    """Table id ("3.8") → function(quick) from every `<pkg>.reproductions.<module>.TABLES`."""
    tables: dict[str, TableFunction] = {}
    for package in _PACKAGES:
        try:
            reproductions = importlib.import_module(f"{package}.reproductions")
        except ModuleNotFoundError:
            continue
        for info in pkgutil.iter_modules(reproductions.__path__):
            module = importlib.import_module(f"{package}.reproductions.{info.name}")
            tables.update(getattr(module, "TABLES", {}))
    return dict(sorted(tables.items(), key=lambda item: _table_key(item[0])))


def _table_key(table: str) -> tuple[tuple[int, str], ...]:
    """Sort "2.2" < "3.8" < "3.16" and equation ids like "(3.48)" beside their chapter."""
    parts = table.strip("()").replace("-", ".").split(".")
    return tuple((int(p), "") if p.isdigit() else (10**6, p) for p in parts) + ((0, table),)


@dataclass
class ReproductionRun:
    """What `reproduce` did: the records, the tables that failed (with the error), timings."""

    records: list[ReproductionRecord] = field(default_factory=list)
    failures: dict[str, str] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    quick: bool = False


def reproduce(tables: Iterable[str] | None = None, quick: bool = False,
              progress: Callable[[str], None] | None = None) -> ReproductionRun:
    """Run the named tables (all when None). A table that raises is reported, not fatal."""
    known = available_tables()
    wanted = list(tables) if tables else list(known)
    unknown = [t for t in wanted if t not in known]
    if unknown:
        raise KeyError(f"unknown table(s) {', '.join(unknown)}; available: {', '.join(known)}")
    run = ReproductionRun(quick=quick)
    for index, table in enumerate(wanted, 1):
        if progress:
            progress(f"[{index}/{len(wanted)}] table {table}{' (quick)' if quick else ''} ...")
        start = time.perf_counter()
        try:
            run.records.extend(known[table](quick))
        except Exception as error:  # noqa: BLE001 - one table's failure must not hide the others
            run.failures[table] = f"{type(error).__name__}: {error}"
            traceback.print_exc(file=sys.stderr)
        run.seconds[table] = time.perf_counter() - start
        if progress:
            status = "FAILED" if table in run.failures else "done"
            progress(f"[{index}/{len(wanted)}] table {table} {status} in {run.seconds[table]:.1f} s")
    return run


def _fmt(value: float | None) -> str:
    if value is None:
        return "—"
    if not math.isfinite(value):
        return str(value)
    magnitude = abs(value)
    if magnitude != 0 and (magnitude >= 1e5 or magnitude < 1e-3):
        return f"{value:.3e}"
    return f"{value:.4g}"


def flag(record: ReproductionRecord) -> str:
    """The record's `status`: 'ok' within its stated tolerance, 'off' beyond it, 'not comparable'
    (with the reason), 'no tolerance' when it states neither (there is no default tolerance)."""
    return status(record)


def summary(run: ReproductionRun) -> str:
    """'N within tolerance, M not comparable, K off' (and any record without a stated tolerance)."""
    counts = {key: 0 for key in (WITHIN, NOT_COMPARABLE, OFF, NO_TOLERANCE)}
    for record in run.records:
        counts[status(record)] += 1
    line = (f"{counts[WITHIN]} within tolerance, {counts[NOT_COMPARABLE]} not comparable, "
            f"{counts[OFF]} off")
    if counts[NO_TOLERANCE]:
        line += f", {counts[NO_TOLERANCE]} without a stated tolerance"
    if run.failures:
        line += f"; {len(run.failures)} table(s) failed: {', '.join(run.failures)}"
    return line


def _why(record: ReproductionRecord) -> str:
    """The note, with the tolerance's cause or the not-comparable reason in front."""
    head = (f"not comparable: {record.not_comparable}" if record.not_comparable
            else f"tolerance {100 * record.tolerance:.3g} %: {record.cause}" if record.tolerance is not None
            and record.cause else "")
    return "; ".join(part for part in (head, record.note) if part)


def rows(run: ReproductionRun) -> list[list[str]]:
    out = []
    for r in run.records:
        diff = r.rel_diff
        out.append([r.table, r.row, r.quantity, _fmt(r.ours), _fmt(r.thesis), r.unit,
                    "—" if diff is None else f"{100 * diff:+.1f} %", flag(r), _why(r)])
    return out


HEADER = ["table", "row", "quantity", "ours", "thesis", "unit", "diff", "", "note"]


def text_table(run: ReproductionRun, max_note: int = 60) -> str:
    body = [[*row[:-1], row[-1][:max_note] + ("…" if len(row[-1]) > max_note else "")] for row in rows(run)]
    widths = [max(len(str(c)) for c in column) for column in zip(HEADER, *body, strict=False)]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(line, widths, strict=False)).rstrip()
             for line in [HEADER, *body]]
    lines.insert(1, "  ".join("-" * w for w in widths))
    for table, error in run.failures.items():
        lines.append(f"table {table} FAILED: {error}")
    lines.append(summary(run))
    return "\n".join(lines)


def markdown_report(run: ReproductionRun) -> str:
    lines = ["# nanopos — thesis tables reproduced", "",
             f"Run {'at quick (CI) sizes' if run.quick else 'at full size'}, "
             f"{time.strftime('%Y-%m-%d %H:%M:%S')}. `diff` is (ours − thesis) / |thesis|; "
             "`ok` means within the record's tolerance, whose cause the note gives first; `not comparable` "
             "gives the reason; `off` is beyond the tolerance.", "", f"**Summary:** {summary(run)}.", ""]
    by_table: dict[str, list[list[str]]] = {}
    for row in rows(run):
        by_table.setdefault(row[0], []).append(row)
    for table, table_rows in by_table.items():
        lines += [f"## Table {table}", f"({run.seconds.get(table, 0.0):.1f} s)", "",
                  "| " + " | ".join(HEADER[1:]) + " |", "|" + "---|" * (len(HEADER) - 1)]
        lines += ["| " + " | ".join(c.replace("|", "\\|") for c in row[1:]) + " |" for row in table_rows]
        lines.append("")
    for table, error in run.failures.items():
        lines += [f"## Table {table}", "", f"**Failed:** `{error}`", ""]
    return "\n".join(lines)
