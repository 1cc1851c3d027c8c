"""Chapter 3 reproductions: Table 3.8 (BW, ‖N‖₂, ‖D‖∞), the tuned optima of Tables 3.2–3.6,
k_i* of (3.16) and the cut-off of (3.48), on the Table 3.1 stage preset.

Units: SI in `ours` and `thesis` (the thesis' µm-based gains are converted: V µm⁻¹ → V m⁻¹
×1e6, µm/V → m/V ×1e-6). ‖N‖₂ is unit-free of that choice (m/m), in √Hz.
"""
from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

from nanopos_control import schemes
from nanopos_control.analysis import loop_measures, loop_plant
from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams
from nanopos_control.laws.integral_force_feedback import IntegralForceFeedback, IntegralForceFeedbackParams
from nanopos_control.laws.integral_resonant_control import (
    IntegralResonantControl,
    IntegralResonantControlParams,
)
from nanopos_control.laws.passive_shunt_damping import PassiveShuntDamping, PassiveShuntDampingParams
from nanopos_control.laws.positive_position_feedback import (
    PositivePositionFeedback,
    PositivePositionFeedbackParams,
)
from nanopos_control.tuning import dominant_integral_limit, iff_force_scale, minmax_real_cutoff, tune
from nanopos_plant.reproduction import ReproductionRecord

PRESET = "table_3_1"
FS = 100e3
UM = 1e-6
TWO_PI = 2.0 * math.pi

# Tables 3.2–3.7 in SI (thesis values converted; the thesis prints three digits)
THESIS_PARAMS: dict[str, dict[str, float]] = {
    "PPF": {"damping_gain": 2.32e8 / UM, "damping_ratio": 0.564, "damping_frequency_hz": 1470.0,
            "tracking_gain": 2.31e4},  # Table 3.2
    "IRC": {"feedthrough": 0.116 * UM, "damping_gain": 8.75e4 / UM, "tracking_gain": 7.12e3},  # Table 3.3
    "IFF": {"integral_gain": 1.37e5 / UM},  # Table 3.4
    "PSD": {"shunt_inductance_h": 49.5e-3, "shunt_resistance_ohm": 613.0, "integral_gain": 7.50e4 / UM},
    "DI": {"filter_cutoff_hz": 2150.0, "integral_gain": 6.68e4 / UM},  # Table 3.6
    "MRC": {"filter_cutoff_hz": 3000.0, "reference_model_cutoff_hz": 2000.0, "observer_cutoff_hz": 2250.0},
}
# Table 3.8: BW (Hz), ‖N‖₂ (√Hz), ‖D‖∞ (µm/V → m/V), 1/γ_s
THESIS_TABLE_3_8: dict[str, tuple[float, float, float, float]] = {
    "PPF": (318.0, 61.1, 191e-3 * UM, 1.66),
    "IRC": (369.0, 78.4, 281e-3 * UM, 1.01),
    "IFF": (329.0, 12.6, 424e-4 * UM, 1.14),
    "PSD": (338.0, 60.0, 139e-3 * UM, 1.14),
    "DI": (372.0, 58.6, 204e-3 * UM, 1.66),
    "MRC": (434.0, 55.2, 295e-5 * UM, 1.26),
}
# Table 3.8's rows and the tables of their tunings, from the scheme registry (nanopos_control.schemes)
SCHEME_OF_ROW = {e.table_3_8_row: e.name for e in schemes.entries() if e.table_3_8_row}
# (the tuned ones: MRC's Table 3.7 cut-offs are a design, not a flatness optimum, §3.4.7)
TABLE_OF_ROW = {row: schemes.get(name).thesis_tuning.removeprefix("Table ") for row, name in SCHEME_OF_ROW.items()
                if schemes.get(name).tuned_by_flatness}

# Relative tolerances, with the reason
TOL_MEASURE = 0.01  # Table 3.8 prints three digits (≤ 0.5 % rounding); all rows agree to < 0.5 %
NOTE_MEASURE = (
    "Table 3.1 stage, G_p = G_w with W_r = W_a only (20 kHz; DI/MRC: the law's cut-off), as in §3.4: "
    "amplifier and 100 kHz sensor bandwidths left out. With the sensor pole in, ‖D‖∞ drops 1–3 %."
)
NOTE_MRC = (
    "differs: the MRC law (laws/model_reference.py, Table 3.7) is designed on the truncated model "
    "(3.49); on the three-mode stage our T dips to 0.77 near 1 kHz and ‖D‖∞ peaks at 0.37 µm/V. "
    "The design target itself, 1 − W_m with W_m a 7th-order Butterworth at 2 kHz, has a −3 dB "
    "bandwidth of 321 Hz, below the thesis' 434 Hz, so the thesis' MRC loop is not the W_m design "
    "as we read App. E; cause not resolved."
)


def thesis_law(row: str) -> Any:
    """The row's law with the thesis' parameters (Tables 3.2–3.7), at 100 kHz."""
    p = THESIS_PARAMS[row]
    if row == "PPF":
        return PositivePositionFeedback(PositivePositionFeedbackParams(**p), FS)
    if row == "IRC":
        return IntegralResonantControl(IntegralResonantControlParams(**p), FS)
    if row == "IFF":
        return IntegralForceFeedback(IntegralForceFeedbackParams(force_scale=iff_force_scale(PRESET), **p), FS)
    if row == "PSD":
        return PassiveShuntDamping(PassiveShuntDampingParams(**p), FS)
    if row == "DI":
        return DampingIntegral(DampingIntegralParams(**p), FS)
    if row == "MRC":
        from nanopos_control.laws.model_reference import ModelReferenceControl, ModelReferenceParams
        from nanopos_plant.models.presets import get_preset

        base = ModelReferenceParams.table_3_7(get_preset(PRESET).model.modes, dominant_index=1)
        return ModelReferenceControl(base, FS)
    raise ValueError(f"unknown Table 3.8 row {row!r}")


def table_3_8(quick: bool = True) -> list[ReproductionRecord]:
    """BW of E, ‖N‖₂ and ‖D‖∞ of every scheme at the thesis' parameters (Table 3.8)."""
    records: list[ReproductionRecord] = []
    for row, (bw, n2, dinf, inv_gamma) in THESIS_TABLE_3_8.items():
        try:
            law = thesis_law(row)
        except ImportError:  # MRC module not present
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = loop_measures(law, loop_plant(PRESET, include_instrumentation=False))
        note, tol = (NOTE_MRC, None) if row == "MRC" else (NOTE_MEASURE, TOL_MEASURE)
        records += [
            ReproductionRecord("3.8", row, "bandwidth_hz", m.bandwidth_hz, bw, "Hz", note, tol),
            ReproductionRecord("3.8", row, "h2_noise", m.h2_noise, n2, "√Hz", note, tol),
            ReproductionRecord("3.8", row, "hinf_disturbance", m.hinf_disturbance, dinf, "m/V", note, tol),
        ]
        records.append(
            ReproductionRecord(
                "3.8", row, "inverse_gamma_s", math.nan, inv_gamma, "",
                "not reproduced: the uncertainty weights δ_i of figs. 3.4b–3.6b are only plotted, not "
                "given as formulas; `robust_stability_gamma` computes (3.13) for any weights supplied.",
            )
        )
    return records


# Why tuned optima differ from the tables where they do (found by comparing J at both points)
TUNING_NOTES = {
    "PPF": (
        "J is flat here: J(Table 3.2) exceeds J(ours) by 0.06 %, and Nelder–Mead started at Table 3.2 "
        "converges to our optimum; the location depends on the thesis' unstated frequency grid of (3.14)."
    ),
    "IFF": (
        "J(Table 3.4) exceeds J(ours) by 0.05 %: a flat minimum whose location depends on the "
        "unstated frequency grid of (3.14)."
    ),
    "PSD": (
        "L is the least sensitive direction of J (the shunt corner √(1/LC_p) moves little); "
        "J grid of (3.14) not stated in the thesis."
    ),
}
TOL_TUNED = 0.05  # the thesis' three digits and an unstated J grid: a few percent
TOL_TUNED_LOOSE = {"PPF": None, "IFF": 0.15, "PSD": 0.15}


def _tuned_table(row: str, quick: bool) -> list[ReproductionRecord]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = tune(SCHEME_OF_ROW[row], PRESET, max_evaluations=300 if quick else 800,
                      include_instrumentation=False)
    records = []
    for name, thesis in THESIS_PARAMS[row].items():
        ours = result.values[name]
        tol: float | None = TOL_TUNED
        note = f"(3.15) by grid + Nelder–Mead on 300 log points 1 Hz–50 kHz; {result.seconds:.1f} s"
        if row in TOL_TUNED_LOOSE:
            tol = TOL_TUNED_LOOSE[row]
            note = TUNING_NOTES[row] + " " + note
        records.append(
            ReproductionRecord(TABLE_OF_ROW[row], row, name, ours, thesis, _unit(name), note, tol,
                               extra={"cost": result.cost, "seconds": result.seconds})
        )
    return records


def _unit(field: str) -> str:
    return {
        "damping_gain": "SI", "damping_ratio": "", "damping_frequency_hz": "Hz", "tracking_gain": "1/s",
        "feedthrough": "m/V", "integral_gain": "V/(m s)", "shunt_inductance_h": "H",
        "shunt_resistance_ohm": "Ω", "filter_cutoff_hz": "Hz",
    }.get(field, "")


def integral_limit(quick: bool = True) -> list[ReproductionRecord]:
    """k_i* of (3.16) for the dominant mode of Table 3.1."""
    return [
        ReproductionRecord("(3.16)", "dominant mode", "integral_gain_limit", dominant_integral_limit(PRESET),
                           1.75e4 / UM, "V/(m s)", "2ζ₂ω₂³/β₂ from Table 3.1; three printed digits", 0.005)
    ]


def minmax_cutoff(quick: bool = True) -> list[ReproductionRecord]:
    """ω_c of (3.48) at k_i = k_i*, without amplifier and sensor dynamics (as fig. 3.15)."""
    cutoff_hz, worst = minmax_real_cutoff(PRESET)
    return [
        ReproductionRecord("(3.48)", "DI", "filter_cutoff_hz", cutoff_hz, 1110.0, "Hz",
                           "min over ω_c of max Re λ at k_i = k_i*; three printed digits", 0.01,
                           extra={"max_real_pole": worst})
    ]


TABLES: dict[str, Callable[[bool], list[ReproductionRecord]]] = {
    "3.8": table_3_8,
    "3.2": lambda quick: _tuned_table("PPF", quick),
    "3.3": lambda quick: _tuned_table("IRC", quick),
    "3.4": lambda quick: _tuned_table("IFF", quick),
    "3.5": lambda quick: _tuned_table("PSD", quick),
    "3.6": lambda quick: _tuned_table("DI", quick),
    "(3.16)": integral_limit,
    "(3.48)": minmax_cutoff,
}
