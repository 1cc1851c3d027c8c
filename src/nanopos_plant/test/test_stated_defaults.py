"""Values the thesis does not give are named defaults with their source (issue 24 item 6)."""
from __future__ import annotations

import importlib
import re
from pathlib import Path

from nanopos_plant.loop import ClosedLoop
from nanopos_plant.models import presets
from nanopos_plant.models.presets import STATED_DEFAULTS, get_preset
from nanopos_plant.nodes.stage_specs import base_specs

SOURCE = re.compile(r"^(§|App\.|Table|fig\.|assumed, not in the thesis: \S)")


def test_every_stated_default_names_its_source() -> None:
    names = [d.name for d in STATED_DEFAULTS]
    assert len(names) == len(set(names))
    for default in STATED_DEFAULTS:
        assert SOURCE.match(default.source), default


def test_module_constants_carry_a_source_comment_and_are_the_ones_listed() -> None:
    text = Path(presets.__file__).read_text(encoding="utf-8")
    for default in STATED_DEFAULTS:
        if "." in default.name:  # lives in another module: its `source:` comment is checked below
            continue
        assert getattr(presets, default.name) is not None or default.value is None
        # the assignment is preceded by a `# source:` comment block
        block = text[: text.index(f"\n{default.name}")].rsplit("\n\n", 1)[-1]
        assert "# source:" in block, default.name


def test_other_modules_mark_their_unstated_values() -> None:
    where = {
        "nanopos_control.analysis_ch4": "fig. 4.3 draws the weight",
        "nanopos_control.tuning.optimise": "the frequency grid of J",
        "nanopos_control.reproductions.chapter3": "the resolution of its optimum",
        "nanopos_control.reproductions.chapter3_tracking": "identified in ch. 3",
        "nanopos_control.reproductions.chapter2": "the Preisach plane",
        "nanopos_ident.reproductions.chapter6": "no initial estimate",
        "nanopos_ident.laws.mrac": "band-pass order of (6.6)",
        "nanopos_plant.loop": "zero I/O latency",
    }
    for module, phrase in where.items():
        text = Path(importlib.import_module(module).__file__ or "").read_text(encoding="utf-8")
        # the phrase stands in the `source:` comment itself (its first 300 characters)
        chunks = text.split("source: assumed, not in the thesis")[1:]
        line = next((chunk for chunk in chunks if phrase in chunk[:300]), None)
        assert line, (module, phrase)


def test_presets_and_the_stage_node_use_the_named_defaults() -> None:
    ch2 = get_preset("table_2_1")
    mode = ch2.model.modes[0]
    assert mode.damping == presets.CH2_DAMPING
    assert ch2.config.chain.anti_aliasing.cutoff_hz == presets.CH2_FILTER_CUTOFF_HZ
    assert ch2.config.chain.reconstruction.order == presets.CH2_FILTER_ORDER
    assert ch2.config.chain.amplifier.bandwidth_hz == presets.PDL200_BANDWIDTH_HZ
    assert get_preset("table_3_1").config.chain.amplifier.bandwidth_hz is presets.PDX200_BANDWIDTH_HZ
    assert get_preset("table_6_1_payload").config.chain.adc.effective_bits is presets.PCI6221_EFFECTIVE_BITS
    assert get_preset("table_5_1_payload").config.chain.adc.effective_bits == presets.DS1103_EFFECTIVE_BITS
    specs = {spec.name: spec.default for spec in base_specs()}
    assert specs["creep_fractions"] == list(presets.CREEP_FRACTIONS)
    assert specs["creep_time_constants_s"] == list(presets.CREEP_TIME_CONSTANTS_S)
    assert specs["computational_delay"] == presets.COMPUTATIONAL_DELAY_SAMPLES == 0
    import inspect

    assert inspect.signature(ClosedLoop).parameters["computational_delay"].default == 0
