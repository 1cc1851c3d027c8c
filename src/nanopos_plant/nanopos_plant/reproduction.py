"""One reproduced number beside the thesis' value: the common currency of `nanopos reproduce`.

Each package keeps its reproductions in `<pkg>/reproductions/<module>.py`, each exposing
`TABLES: dict[str, Callable[[bool], list[ReproductionRecord]]]` mapping a table id ("3.8",
"4.4", "2.2", …) to a function of `quick` (CI-sized run when True).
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
    tolerance: float | None = None  # relative difference we accept, with the reason in `note`
    extra: dict[str, Any] = field(default_factory=dict)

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
