"""The C export scheme of the chapter-6 MRAC (`nanopos export mrac`): built here, beside its kernel,
because nanopos_ident depends on nanopos_control (whose export package finds it by dotted path)."""
from __future__ import annotations

import dataclasses
from typing import Any

from nanopos_control.export.schemes import ExportScheme
from nanopos_ident.laws.mrac import ModelReferenceAdaptiveControl
from nanopos_ident.laws.mrac_settings import MracSettings, mrac_defaults
from nanopos_plant.models.presets import StagePreset


def mrac_export_scheme() -> ExportScheme:
    """The MRAC as `nanopos_control.export.schemes.export_scheme("mrac")` gives it."""

    def defaults(preset: StagePreset) -> dict[str, Any]:
        # the mrac_controller node's defaults (mrac_settings.mrac_defaults, ROS-free): θ_p(0) from the
        # preset (its no-payload twin), the projection box default_bounds(θ_p(0))
        return dataclasses.asdict(mrac_defaults(preset))

    return ExportScheme("mrac", "Indirect model reference adaptive control", "ch. 6, (E.1)-(E.6), (D.5)-(D.6)",
                        ModelReferenceAdaptiveControl, MracSettings, lambda preset: {}, defaults,
                        "table_6_1_payload", "mrac_controller")
