"""One reproduced number beside the thesis' value: the common currency of `nanopos reproduce`.

Each package keeps its reproductions in `<pkg>/reproductions/<module>.py`, each exposing
`TABLES: dict[str, Callable[[bool], list[ReproductionRecord]]]` mapping a table id ("3.8",
"4.4", "2.2", …) to a function of `quick` (CI-sized run when True).

Every record with a thesis value is either compared — `tolerance` with the `cause` it is derived
from (printed digits, noise floor, model mismatch with the real stage, an unstated thesis input),
the number computed or argued there — or marked `not_comparable` with the reason. `status`
tells which, and says "no tolerance" for a record that has neither (a note alone is not enough).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(frozen=True)
class ReproductionRecord:
    """Our value of one quantity of one thesis table row, with the published value."""

    table: str  # "3.8"
    row: str  # "DI"
    quantity: str  # "bandwidth_hz"
    ours: float
    thesis: float | None  # None where the thesis prints no number for this quantity
    unit: str  # "Hz"
    note: str = ""  # why a difference is expected (a differing definition, a quick-size run…)
    tolerance: float | None = None  # relative difference we accept, derived from `cause`
    extra: dict[str, Any] = field(default_factory=dict)
    cause: str = ""  # what the tolerance is derived from, with the number computed or argued
    not_comparable: str = ""  # why ours cannot be compared with the thesis' value (then no tolerance)

    @property
    def rel_diff(self) -> float | None:
        """(ours − thesis) / |thesis|; None where the thesis has no value or it is zero."""
        if self.thesis is None or self.thesis == 0 or not math.isfinite(self.ours):
            return None
        return (self.ours - self.thesis) / abs(self.thesis)

    def as_json(self) -> dict[str, Any]:
        """The documented JSON record of `nanopos reproduce --json`."""
        record = asdict(self)
        record.pop("extra")
        record["rel_diff"] = self.rel_diff
        for key in ("ours", "thesis", "tolerance"):  # JSON has no NaN/Inf: null, with the note saying why
            value = record[key]
            if isinstance(value, float) and not math.isfinite(value):
                record[key] = None
        return record


WITHIN, OFF, NOT_COMPARABLE, NO_TOLERANCE = "ok", "off", "not comparable", "no tolerance"


def status(record: ReproductionRecord) -> str:
    """"ok" within a tolerance that has a cause, "off" beyond it, "not comparable" (marked with a
    reason, or the thesis prints no value), "no tolerance" (neither: a note alone does not count)."""
    if record.not_comparable or record.thesis is None:
        return NOT_COMPARABLE
    if record.tolerance is None or not record.cause.strip():
        return NO_TOLERANCE
    diff = record.rel_diff
    if diff is None:  # thesis value 0 or ours not finite: nothing to measure the tolerance against
        return OFF
    return WITHIN if abs(diff) <= record.tolerance else OFF


def problems(records: list[ReproductionRecord], expected_off: frozenset[tuple[str, str]] = frozenset()
             ) -> list[str]:
    """One line per record that is off, has no stated tolerance, or is marked not comparable
    without a reason; `expected_off` lists (row, quantity) pairs known to be off (their own issue),
    and one of them coming within tolerance is a problem too (the list must then shrink)."""
    out = []
    for r in records:
        s, key = status(r), (r.row, r.quantity)
        where = f"{r.table} {r.row} {r.quantity}: ours {r.ours:.4g} thesis {r.thesis}"
        if r.not_comparable and r.tolerance is not None:
            out.append(f"{where}: marked not comparable but carries a tolerance")
        if s == NO_TOLERANCE:
            out.append(f"{where}: no tolerance with a cause and not marked not comparable")
        elif s == OFF and key not in expected_off:
            out.append(f"{where}: off by {r.rel_diff} beyond the tolerance {r.tolerance} ({r.cause})")
        elif key in expected_off and s != OFF:
            out.append(f"{where}: listed as known off but now {s}")
    return out
