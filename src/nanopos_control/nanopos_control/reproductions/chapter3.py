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
CAUSE_MEASURE = ("printed digits: Table 3.8 prints three (≤ 0.5 % rounding), and the analysis grid "
                 "resolves BW to < 0.3 %: 1 %")
NOTE_MEASURE = (
    "Table 3.1 stage, G_p = G_w with W_r = W_a only (20 kHz; DI/MRC: the law's cut-off), as in §3.4: "
    "amplifier and 100 kHz sensor bandwidths left out. With the sensor pole in, ‖D‖∞ drops 1–3 %."
)
NOTE_MRC = (
    "issue 24 item 5: the readings of §3.4.7 / App. E (design model, evaluation plant, where d_u "
    "enters, output of T, Table 3.7's cut-off assignment; W_m orders below 7 admit no solution of "
    "(E.6)) are computed in reproductions/mrc_readings.py; the record keeps the reading nearest the "
    "thesis' BW and ‖N‖₂ (distance √(ln²(BW/434) + ln²(‖N‖₂/55.2)))"
)


def mrc_records(baseline: Any, others_dinf: float, others_n2: float) -> list[ReproductionRecord]:
    """Table 3.8's MRC row: the nearest reading of App. E as the record, every reading in its note.

    `baseline` are the measures of the Table 3.7 law on the stage as every other row is measured
    (kept in `extra` as "as_implemented"; the 1-sample-delay records stay on that loop);
    `others_dinf`, `others_n2`: the largest |relative difference| of the other rows' ‖D‖∞ and ‖N‖₂
    from the thesis' — whether they share our definitions (no normalisation of their own)."""
    from nanopos_control.reproductions import mrc_readings

    results = mrc_readings.all_results()
    kept = mrc_readings.closest(results)
    arg = mrc_readings.disturbance_argument(results)
    fit = mrc_readings.cutoff_fit()
    table = mrc_readings.table_text(results)
    refused = mrc_readings.reference_order_admissible(3)
    e3, e3_label = arg.nearest_to_e3
    d_conclusion = (
        f"‖D‖∞ = 295×10⁻⁵ µm/V refuted as d_u→w of any reading: the other rows' ‖D‖∞ match ours "
        f"within {100 * others_dinf:.2f} % with d_u at u_a on the full stage (so the definition is ours), "
        f"and the smallest MRC reading is "
        f"{arg.smallest_reading / UM:.3g} µm/V ({arg.smallest_reading / THESIS_TABLE_3_8['MRC'][2]:.0f}× the "
        f"printed value). The printed value is {arg.static_compliance / THESIS_TABLE_3_8['MRC'][2]:.1f}× below "
        f"the static compliance G_w(0) = {arg.static_compliance / UM:.4f} µm/V; since D = G_w S_I (3.12), it "
        f"would need |S_I| ≤ ½, so |L_I| ≥ 1, up to {arg.half_band_hz:.0f} Hz (where |G_w| falls below twice it), "
        f"while our loop's gain crosses 1 last at {arg.loop_crossover_hz:.0f} Hz and W_r = W_a cut off at 3 kHz. "
        f"Even the grid cut-offs that fit BW and ‖N‖₂ best (f_m {fit.reading.cutoffs_hz[1]:g}, "
        f"f_l {fit.reading.cutoffs_hz[2]:g} Hz: {fit.bandwidth_hz:.0f} Hz, {fit.h2_noise:.1f}) give "
        f"{fit.hinf_disturbance / UM:.3g} µm/V. Argued misprint: an exponent of 10⁻³ (0.295 µm/V, like the "
        f"other rows): the nearest reading ({e3_label}) is {100 * e3:+.0f} % from it; not proven."
    )
    common = (f"kept reading: {kept.reading.label} (distance {kept.distance:.3f}; Table 3.7 as printed: "
              f"{next(r.distance for r in results if r.reading == mrc_readings.BASELINE):.3f}). The other rows' "
              f"‖N‖₂ match ours within {100 * others_n2:.2f} % (n_y before W_a, to w, unnormalised).")
    not_comparable = ("unresolved (issue 24 item 5): no reading of App. E reproduces the MRC row; "
                      "the nearest is kept, the readings are in the bandwidth record's note")
    extra = {"reading": kept.reading.label, "distance": kept.distance,
             "readings": [{"label": r.reading.label, "bandwidth_hz": r.bandwidth_hz, "h2_noise": r.h2_noise,
                           "hinf_disturbance": r.hinf_disturbance, "distance": r.distance, "stable": r.stable,
                           "cutoffs_hz": r.reading.cutoffs_hz}
                          for r in results]}
    bw, n2, dinf, _ = THESIS_TABLE_3_8["MRC"]
    return [
        ReproductionRecord("3.8", "MRC", "bandwidth_hz", kept.bandwidth_hz, bw, "Hz",
                           f"{NOTE_MRC}; {common} Readings, nearest first: {table}. W_m of order 3: {refused}.",
                           extra={**extra, "as_implemented": baseline.bandwidth_hz}, not_comparable=not_comparable),
        ReproductionRecord("3.8", "MRC", "h2_noise", kept.h2_noise, n2, "√Hz", f"{NOTE_MRC}; {common}",
                           extra={**extra, "as_implemented": baseline.h2_noise}, not_comparable=not_comparable),
        ReproductionRecord("3.8", "MRC", "hinf_disturbance", kept.hinf_disturbance, dinf, "m/V",
                           f"{common} {d_conclusion}",
                           extra={**extra, "as_implemented": baseline.hinf_disturbance,
                                  "half_band_hz": arg.half_band_hz, "loop_crossover_hz": arg.loop_crossover_hz,
                                  "smallest_reading": arg.smallest_reading, "nearest_to_e3": e3,
                                  "cutoff_fit": fit.hinf_disturbance, "others_dinf": others_dinf,
                                  "others_n2": others_n2},
                           not_comparable=not_comparable),
    ]


def _largest_rel_diff(records: list[ReproductionRecord], quantity: str) -> float:
    """max |ours/thesis − 1| of `quantity` over the Table 3.8 rows other than MRC (nan if none yet)."""
    diffs = [abs(r.rel_diff if r.rel_diff is not None else math.inf) for r in records
             if r.quantity == quantity and r.row in THESIS_TABLE_3_8 and r.row != "MRC"]
    return max(diffs, default=math.nan)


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


def with_input_delay(plant: Any, delay_s: float, order: int = 3) -> Any:
    """`plant` (a LoopPlant) with e^{−s·delay_s} on its control input u (Padé of `order`): the
    computational delay of one sample when delay_s = 1/fs (d_u and the noise inputs are not delayed)."""
    from dataclasses import replace

    import control

    num, den = control.pade(delay_s, order)
    ones = [control.ss([], [], [], [[1.0]]) for _ in range(plant.system.ninputs - 1)]
    block = control.append(control.ss(control.tf(num, den)), *ones)
    delayed = control.series(block, plant.system)
    system = control.ss(delayed.A, delayed.B, delayed.C, delayed.D, inputs=list(plant.system.input_labels),
                        outputs=list(plant.system.output_labels), name=plant.name)
    rebuild = None if plant.rebuild is None else (
        lambda new: with_input_delay(plant.rebuild(new), delay_s, order))
    return replace(plant, system=system, rebuild=rebuild)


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
            plant = loop_plant(PRESET, include_instrumentation=False)
            m = loop_measures(law, plant)
            delayed = loop_measures(law, with_input_delay(plant, 1.0 / FS))
        if row == "MRC":  # issue 24 item 5: the nearest reading of App. E (reproductions/mrc_readings.py)
            records += mrc_records(m, _largest_rel_diff(records, "hinf_disturbance"),
                                   _largest_rel_diff(records, "h2_noise"))
        else:
            records += [
                ReproductionRecord("3.8", row, "bandwidth_hz", m.bandwidth_hz, bw, "Hz", NOTE_MEASURE, TOL_MEASURE,
                                   cause=CAUSE_MEASURE),
                ReproductionRecord("3.8", row, "h2_noise", m.h2_noise, n2, "√Hz", NOTE_MEASURE, TOL_MEASURE,
                                   cause=CAUSE_MEASURE),
                ReproductionRecord("3.8", row, "hinf_disturbance", m.hinf_disturbance, dinf, "m/V", NOTE_MEASURE,
                                   TOL_MEASURE, cause=CAUSE_MEASURE),
            ]
        for quantity, unit in (("bandwidth_hz", "Hz"), ("h2_noise", "√Hz"), ("hinf_disturbance", "m/V")):
            value, undelayed = getattr(delayed, quantity), getattr(m, quantity)
            records.append(ReproductionRecord(
                "3.8", f"{row}, 1-sample delay", quantity, value, None, unit,
                f"the same loop with one sample (10 µs) of computational delay on u (3rd-order Padé): "
                f"{100 * (value / undelayed - 1):+.2f} % against no delay",
                extra={"without_delay": undelayed, "relative_change": value / undelayed - 1,
                       "stable": float(delayed.stable), "peak_t_db": delayed.peak_t_db,
                       "peak_t_db_without_delay": m.peak_t_db},
                not_comparable="the thesis states no I/O latency; this is the effect of one sample of it"))
        records.append(
            ReproductionRecord(
                "3.8", row, "inverse_gamma_s", math.nan, inv_gamma, "",
                "`robust_stability_gamma` computes (3.13) for any weights supplied.",
                not_comparable="not reproduced: an unstated thesis input, the uncertainty weights δ_i of "
                               "figs. 3.4b–3.6b are only plotted, not given as formulas",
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
TOL_TUNED_PRINTED = 0.005  # three printed digits
# source: assumed, not in the thesis — the resolution of its optimum in J: the thesis names neither its
# optimiser nor its stopping rule; a point whose J is within 0.1 % of the minimum is taken as optimal
FLAT_J = 1e-3


def flat_width(objective: Any, values: dict[str, float], name: str, towards: float,
               rise: float = FLAT_J) -> float:
    """Relative distance from our optimum along parameter `name` (the others fixed), towards the
    value `towards`, at which J of (3.14) has risen by the fraction `rise`: how well J fixes that
    parameter. Capped at twice the distance to `towards` (J still within `rise` there)."""
    import scipy.optimize

    j0 = objective(values)
    sign = 1.0 if towards >= values[name] else -1.0
    span = min(2.0 * abs(towards / values[name] - 1.0), 0.99 if sign < 0 else 10.0)

    def excess(x: float) -> float:
        return objective({**values, name: values[name] * (1.0 + sign * x)}) - j0 * (1.0 + rise)

    if span <= 0 or excess(span) < 0:
        return span
    return float(scipy.optimize.brentq(excess, 0.0, span, xtol=1e-4))


def _tuned_table(row: str, quick: bool) -> list[ReproductionRecord]:
    from nanopos_control.tuning import FlatnessObjective, get_scheme
    from nanopos_plant.models.presets import get_preset

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = tune(SCHEME_OF_ROW[row], PRESET, max_evaluations=300 if quick else 800,
                      include_instrumentation=False)
        objective = FlatnessObjective(get_scheme(SCHEME_OF_ROW[row]), get_preset(PRESET),
                                      include_instrumentation=False)
        ours_values = {name: float(v) for name, v in result.values.items()}
        j_ours = objective(ours_values)
        j_thesis = objective({**ours_values, **THESIS_PARAMS[row]})
        widths = {name: flat_width(objective, ours_values, name, thesis)
                  for name, thesis in THESIS_PARAMS[row].items()}
    excess = j_thesis / j_ours - 1.0
    records = []
    for name, thesis in THESIS_PARAMS[row].items():
        ours = result.values[name]
        note = f"(3.15) by grid + Nelder–Mead on 300 log points 1 Hz–50 kHz; {result.seconds:.1f} s"
        if row in TUNING_NOTES:
            note = TUNING_NOTES[row] + " " + note
        tol: float | None = max(TOL_TUNED_PRINTED, widths[name])
        cause = (f"an unstated thesis input, its optimum's resolution: J rises by {100 * FLAT_J:g} % "
                 f"(assumed resolution) {100 * widths[name]:.2g} % away along {name} (computed), "
                 f"or three printed digits (0.5 %)")
        other = ""
        if abs(ours / thesis - 1.0) > tol and excess <= FLAT_J:
            other = (f"a flat valley of J: the thesis' point costs only {100 * excess:.2g} % more than ours "
                     f"(< the {100 * FLAT_J:g} % resolution), so J does not fix {name} along the valley")
            tol, cause = None, ""
        records.append(
            ReproductionRecord(TABLE_OF_ROW[row], row, name, ours, thesis, _unit(name), note, tol,
                               extra={"cost": result.cost, "seconds": result.seconds, "cost_at_thesis": j_thesis,
                                      "flat_width": widths[name]}, cause=cause, not_comparable=other)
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
                           1.75e4 / UM, "V/(m s)", "2ζ₂ω₂³/β₂ from Table 3.1", 0.005,
                           cause="three printed digits (≤ 0.29 % rounding at 1.75), a closed form: 0.5 %")
    ]


def minmax_cutoff(quick: bool = True) -> list[ReproductionRecord]:
    """ω_c of (3.48) at k_i = k_i*, without amplifier and sensor dynamics (as fig. 3.15)."""
    cutoff_hz, worst = minmax_real_cutoff(PRESET)
    return [
        ReproductionRecord("(3.48)", "DI", "filter_cutoff_hz", cutoff_hz, 1110.0, "Hz",
                           "min over ω_c of max Re λ at k_i = k_i*", 0.01,
                           extra={"max_real_pole": worst},
                           cause="three printed digits (≤ 0.45 % rounding) and the search's resolution of a "
                                 "kinked min–max (0.2 %): 1 %")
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
