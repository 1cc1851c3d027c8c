"""Chapter 4 reproductions: the modified PI loop (§4.3.2, §4.4.1, Table 4.2) and the plug-in RC
scheme (§4.4.2, Tables 4.3–4.5, fig. 4.14, fig. 4.18a), on the Table 4.1 stage preset.

Units: SI in `ours` and `thesis` (thesis gains per µm are converted ×1e6, lengths ×1e-6).
Analysis numbers use G_p = W_a G_w W_r (amplifier and sensor dynamics neglected, §4.2); the
simulated Table 4.5 runs the full SimulatedStage (ZOH, DAC/ADC with 15 effective bits, sensor
noise, 10 kHz amplifier pole, ±110 V limit) at 100 kHz in the plant's ClosedLoop executor.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import control
import numpy as np
from numpy.typing import NDArray

from nanopos_control.analysis_ch4 import (
    SAMPLE_RATE_HZ,
    OverboundingWeight,
    chapter4_plant,
    criterion_4_9,
    integral_gain_limit,
    minmax_real_part_cutoff,
    optimal_delay_advance,
    pi_loop,
    pi_measures,
    proportional_gain_limit,
    rc_frequency_data,
    rc_noise,
    tune_pi,
    tune_wt,
    wt_cost,
)
from nanopos_control.laws.integral import integral_gain_limit as integral_gain_limit_3_16
from nanopos_control.laws.proportional_integral import (
    NOMINAL_SECTION_4_4_1,
    TABLE_4_2,
    UM,
    ProportionalIntegral,
)
from nanopos_control.laws.repetitive import RepetitiveControl, RepetitiveParams
from nanopos_plant.loop import ClosedLoop
from nanopos_plant.models.presets import get_preset
from nanopos_plant.models.stage import SimulatedStage
from nanopos_plant.models.trajectories import ModifiedTriangle
from nanopos_plant.reproduction import ReproductionRecord

FloatArray = NDArray[np.float64]
PRESET = "table_4_1"
FS = SAMPLE_RATE_HZ
TWO_PI = 2.0 * math.pi
KP = 1.0 / UM  # k_p = 1 V/µm (§4.4.1)
LINEAR_FRACTION = 13.5 / 14.25  # "14.25 µm amplitude (27 µm linear range)", figs. 4.16–4.18
NOTE_ANALYSIS = "G_p = W_a G_w W_r of Table 4.1 (amplifier, sensor neglected, §4.2)"
CAUSE_3_DIGITS = "printed digits: three (≤ 0.5 % rounding) and the search's resolution (< 0.3 %): 1 %"


def _digits_cause(value: float, digits: int, extra: str = "") -> str:
    """'printed digits: …' with the rounding of `value` printed with `digits` significant digits."""
    rounding = 0.5 * 10.0 ** (math.floor(math.log10(abs(value))) - digits + 1) / abs(value)
    return f"printed digits: {digits} (≤ {100 * rounding:.2g} % rounding of {value:.{digits}g})" + extra


def _mode() -> Any:
    return get_preset(PRESET).config.model.modes[0]


# ==============================================================================================
# PI analysis
# ==============================================================================================
def proportional_limit(quick: bool = True) -> list[ReproductionRecord]:
    """k_p* of (4.19) for the ADE 6810 probe as a 100 kHz first-order filter (4.18)."""
    m = _mode()
    kp = proportional_gain_limit(m.gain, m.damping, m.natural_frequency, TWO_PI * 100e3)
    return [ReproductionRecord(
        "(4.19)", "ADE 6810, ω_c = 2π·100 kHz", "proportional_gain_limit", kp, 40.0 / UM, "V/m",
        "thesis: 'limited to k_p ≤ 40' — a rounded bound; (4.19) with Table 4.1 gives 41.8 V/µm", 0.06,
        cause="printed digits: the thesis rounds the bound down to 40 (two digits, ±1.25 %) from a value it does "
              "not print; 41.8 is 4.4 % above, so 6 %",
    )]


def cutoff_4_20(quick: bool = True) -> list[ReproductionRecord]:
    """k_i* ≈ 1300 (3.16), the min–max real-part cut-off (4.20) and the new k_i limit ≈ 12 k_i*."""
    m = _mode()
    ki_star = integral_gain_limit_3_16(m.gain, m.damping, m.natural_frequency)
    plant = chapter4_plant()
    fc, worst = minmax_real_part_cutoff(KP, ki_star, plant)
    ratio = integral_gain_limit(KP, fc, plant) / ki_star
    return [
        ReproductionRecord("(4.20)", "k_p = 1 V/µm", "integral_gain_limit", ki_star, 1300.0 / UM, "V/(m s)",
                           "(3.16) with Table 4.1 (thesis '≈ 1300')", 0.01,
                           cause="a closed form on Table 4.1's three-digit values (≤ 0.5 % each): 1 %"),
        ReproductionRecord("(4.20)", "k_p = 1 V/µm, k_i = k_i*", "filter_cutoff_hz", fc, 584.0, "Hz",
                           NOTE_ANALYSIS + "; grid + bounded search of max Re λ", 0.01,
                           extra={"max_real_pole": worst}, cause=CAUSE_3_DIGITS),
        ReproductionRecord("(4.20)", "at the (4.20) cut-off", "integral_limit_over_ki_star", ratio, 12.0, "-",
                           "thesis: 'about 12·k_i*'", 0.05,
                           cause="printed digits: 'about 12', an integer (±0.5, 4.2 %): 5 %"),
    ]


def table_4_2(quick: bool = True) -> list[ReproductionRecord]:
    """(3.15) at k_p = 1 V/µm: the optimal (k_i, ω_c) of Table 4.2."""
    params, cost = tune_pi(KP, (5e3 / UM, 700.0))
    note = NOTE_ANALYSIS + "; J of (3.14) on the project's 300-point log grid (1 Hz – 50 kHz)"
    return [
        ReproductionRecord("4.2", "k_p = 1 V/µm", "integral_gain", params.integral_gain, 8.33e3 / UM, "V/(m s)",
                           note, 0.01, extra={"cost": cost}, cause=CAUSE_3_DIGITS),
        ReproductionRecord("4.2", "k_p = 1 V/µm", "filter_cutoff_hz", params.filter_cutoff_hz, 737.0, "Hz",
                           note, 0.01, cause=CAUSE_3_DIGITS),
    ]


def section_4_4_1(quick: bool = True) -> list[ReproductionRecord]:
    """Margins, resonant peak, bandwidth and sensor noise of the optimal and nominal tunings."""
    rows = (
        ("optimal (Table 4.2)", TABLE_4_2, (5.81, 61.6, 0.88, 110.0, 0.31e-9)),
        ("nominal (ω_c = ω_n, k_i = 650)", NOMINAL_SECTION_4_4_1, (5.18, 96.3, 18.0, 13.0, 0.34e-9)),
    )
    out: list[ReproductionRecord] = []
    weight = OverboundingWeight().transfer_function()
    for row, params, (gm, pm, peak, bw, sigma) in rows:
        m = pi_measures(params, uncertainty=weight)
        out += [
            ReproductionRecord("4.4.1", row, "gain_margin_db", m.gain_margin_db, gm, "dB", NOTE_ANALYSIS, 0.02,
                               cause=_digits_cause(gm, 3, ", and a margin in dB read off a Bode plot: 2 %")),
            ReproductionRecord("4.4.1", row, "phase_margin_deg", m.phase_margin_deg, pm, "deg",
                               NOTE_ANALYSIS + "; at the first gain crossover (the thesis' reading)", 0.01,
                               cause=_digits_cause(pm, 3, ": 1 %")),
            ReproductionRecord("4.4.1", row, "peak_t_db", m.peak_t_db, peak, "dB",
                               NOTE_ANALYSIS + "; max |T̄|, T̄ = w/r = L̄S̄", 0.03,
                               cause=_digits_cause(peak, 2, " (18 dB: 2.8 %): 3 %")),
            ReproductionRecord("4.4.1", row, "bandwidth_hz", m.bandwidth_hz, bw, "Hz",
                               "first −3 dB crossing of |1 − T̄| (§3.3.1)", 0.05,
                               cause=_digits_cause(bw, 2, "; the thesis says 'approximately' (13 Hz: 3.8 %): 5 %")),
            ReproductionRecord("4.4.1", row, "sigma_w", m.sigma_w, sigma, "m",
                               "√S_nw·‖T̄‖₂, √S_nw = 7.9 pm/√Hz, standard H2 norm (the thesis' formula)", 0.02,
                               cause=_digits_cause(sigma, 2, ": 2 %")),
            ReproductionRecord("(4.21)", row, "robust_norm", float(m.robust_4_21 or math.nan), None, "-",
                               "‖δ_w T̄‖∞ with our stated over-bounding weight (fig. 4.3 gives no numbers); "
                               "the thesis: optimal satisfies (4.21), nominal does not"),
        ]
    return out


# ==============================================================================================
# RC analysis
# ==============================================================================================
WEIGHT_NOTE = (
    "with the over-bounding weight δ_w(s) = 0.8·ω_l/(s+ω_l) + (s/ω_h)²/(1+s/(10ω_h))², f_l = 250 Hz, "
    "f_h = 2 kHz (analysis_ch4.OverboundingWeight: 80 % gain change of fig. 4.2, fading towards the "
    "resonance, |δ_w| = 1 where the model leaves the data at 2 kHz); fig. 4.3's numbers are not printed"
)


def table_4_3(quick: bool = True) -> list[ReproductionRecord]:
    """k_T*, ω_T* minimising (4.22) for ω_Q = 2π·2000, with the PI of Table 4.2."""
    loop = pi_loop(TABLE_4_2)
    weight = OverboundingWeight().transfer_function()
    base = RepetitiveParams(period_s=0.005)
    data = rc_frequency_data(base, loop, uncertainty=weight)
    k_t, f_t, j_t = tune_wt(data, base)
    tuned = replace(base, wt_gain=k_t, wt_cutoff_hz=f_t)
    nominal = criterion_4_9(rc_frequency_data(tuned, loop))
    j_thesis = wt_cost(rc_frequency_data(RepetitiveParams(period_s=0.005), loop, uncertainty=weight))
    note = WEIGHT_NOTE + "; the (4.22) valley is long and flat (fig. 4.10)"
    excess = 100 * (j_thesis / j_t - 1)
    cause = (f"an unstated thesis input, the over-bounding weight of fig. 4.3 (ours assumed, analysis_ch4."
             f"OverboundingWeight): along the flat (4.22) valley the thesis' point costs {excess:.2g} "
             "% more than ours with our weight; two printed digits of 0.45 (1.1 %): 5 %")
    return [
        ReproductionRecord("4.3", "ω_Q = 2π·2000", "wt_gain", k_t, 0.45, "-", note, 0.05, extra={"cost": j_t},
                           cause=cause),
        ReproductionRecord("4.3", "ω_Q = 2π·2000", "wt_cutoff_hz", f_t, 580.0, "Hz", note, 0.05, cause=cause),
        ReproductionRecord("4.3", "ω_Q = 2π·2000", "wt_cost_4_22", j_t, None, "-",
                           "J_T* < 1: robustly stable by (4.14)"),
        ReproductionRecord("4.3", "thesis (k_T, ω_T)", "wt_cost_4_22", j_thesis, None, "-",
                           "(4.22) at k_T = 0.45, ω_T = 2π·580 with our weight"),
        ReproductionRecord("4.3", "ω_Q = 2π·2000", "criterion_4_9", nominal, None, "-",
                           "‖Q − T̄R‖∞ at our optimum (nominal stability: < 1)"),
    ]


TABLE_4_4 = {25.0: 3.07709e-4, 50.0: 3.08076e-4, 100.0: 3.08384e-4, 200.0: 3.08982e-4, 400.0: 3.09129e-4}


def reference(frequency_hz: float, linear_range_m: float) -> ModifiedTriangle:
    """The modified triangle of §2.11 with linear range 2λ and α = λ/h, h = 13.5/14.25 (fig. 4.16)."""
    return ModifiedTriangle.from_linear_range(0.5 * linear_range_m, LINEAR_FRACTION, frequency_hz, FS)


def one_period(frequency_hz: float, linear_range_m: float = 27e-6, points: int = 20000) -> FloatArray:
    """One period of the reference on a fine uniform grid (for the delay tuning)."""
    traj = reference(frequency_hz, linear_range_m)
    return traj.evaluate(np.arange(points) / points / frequency_hz)[0]


def table_4_4(quick: bool = True) -> list[ReproductionRecord]:
    """τ_δ minimising J(τ_δ) (§4.4.2) for 25–400 Hz, ω_Q = 2π·2000."""
    out = []
    for fp, thesis in TABLE_4_4.items():
        rc = RepetitiveParams(period_s=1.0 / fp, max_period_s=0.05)
        tau, cost = optimal_delay_advance(one_period(fp), 1.0 / fp, rc)
        out.append(ReproductionRecord(
            "4.4", f"{fp:g} Hz", "delay_advance_s", tau, thesis, "s",
            "steady-state J(τ_δ) by Parseval on the modified triangle (h = 0.947); the thesis' rises "
            "slightly faster with f_p (its triangle smoothing/finite-window J may differ)", 0.01,
            extra={"cost": cost},
            cause="an unstated thesis input, the smoothing of its triangle and the window of J(τ_δ): the thesis' τ_δ "
                  "rises 0.46 % from 25 to 400 Hz, ours 1.4 %; 1 %",
        ))
    return out


def figure_4_14(quick: bool = True) -> list[ReproductionRecord]:
    """σ_w with and without RC (τ̃_p = 1 s), the delay-independent bounds and two estimates."""
    rc = RepetitiveParams(period_s=1.0, max_period_s=1.0)
    n = rc_noise(rc, pi_loop(TABLE_4_2), modified_delay_s=1.0, points_per_comb=16 if quick else 64)
    note = "√S_nw = 7.9 pm/√Hz, standard H2 norm; Table 4.2 PI, Table 4.3 RC"
    bound_note = note + "; bounds with the factor |T̄| the printed formula lacks"
    digits = "printed digits: two (≤ 1.6 % rounding at 0.31; ≤ 3.3 % at 1.5), quadrature < 0.2 %"
    return [
        ReproductionRecord("fig4.14", "PI", "sigma_w", n.sigma_pi, 0.31e-9, "m", note, 0.02, cause=digits),
        ReproductionRecord("fig4.14", "PI + RC", "sigma_w", n.sigma_rc, 0.48e-9, "m", note, 0.02, cause=digits),
        ReproductionRecord("fig4.14", "upper bound", "sigma_w", n.sigma_upper, 1.5e-9, "m", bound_note,
                           0.03, cause=digits),
        ReproductionRecord("fig4.14", "lower bound", "sigma_w", n.sigma_lower, 0.098e-9, "m", bound_note,
                           0.02, cause=digits),
        ReproductionRecord("fig4.14", "‖T̄‖₂ + ‖QS̄‖₂", "sigma_w", n.sigma_sum_bound, 0.90e-9, "m", note,
                           0.02, cause=digits),
        ReproductionRecord("fig4.14", "‖Q‖₂", "sigma_w", n.sigma_q, 0.50e-9, "m", note, 0.02, cause=digits),
    ]


# ==============================================================================================
# simulated Table 4.5
# ==============================================================================================
@dataclass(frozen=True)
class Table45Row:
    """One experiment of Table 4.5 with the thesis' error norms (µm and %)."""

    frequency_hz: float
    range_um: float  # 2λ
    tuning: str  # "nominal", "optimal" (PI only) or "rc"
    wt_gain: float | None = None  # k_T
    q_cutoff_hz: float | None = None  # f_Q
    thesis: tuple[float, float, float, float] = (math.nan,) * 4  # ME µm, ME %, RMSE µm, RMSE %

    @property
    def label(self) -> str:
        base = f"{self.frequency_hz:g} Hz, {self.range_um:g} µm, {self.tuning}"
        if self.tuning == "rc":
            base += f" k_T={self.wt_gain:g} f_Q={(self.q_cutoff_hz or 0) / 1e3:g} kHz"
        return base


TABLE_4_5_ROWS: tuple[Table45Row, ...] = (
    Table45Row(25, 27.0, "nominal", thesis=(11, 80, 7.1, 83)),
    Table45Row(25, 27.0, "optimal", thesis=(1.7, 12, 1.0, 12)),
    Table45Row(200, 27.0, "optimal", thesis=(16, 120, 9.8, 110)),
    Table45Row(25, 13.5, "rc", 0.450, 2000, (0.0034, 0.048, 0.00067, 0.016)),
    Table45Row(25, 13.5, "rc", 0.100, 3000, (0.0023, 0.032, 0.00053, 0.012)),
    Table45Row(25, 13.5, "rc", 0.275, 3000, (0.0036, 0.050, 0.00091, 0.021)),
    Table45Row(25, 27.0, "rc", 0.350, 2000, (0.0048, 0.033, 0.0011, 0.013)),
    Table45Row(25, 27.0, "rc", 0.450, 2000, (0.0072, 0.050, 0.0017, 0.020)),
    Table45Row(50, 27.0, "rc", 0.450, 2000, (0.011, 0.077, 0.0028, 0.032)),
    Table45Row(100, 27.0, "rc", 0.450, 2000, (0.031, 0.22, 0.010, 0.12)),
    Table45Row(200, 13.5, "rc", 0.450, 2000, (0.61, 0.91, 0.025, 0.59)),
    Table45Row(200, 13.5, "rc", 0.275, 3000, (0.030, 0.44, 0.012, 0.27)),
    Table45Row(200, 27.0, "rc", 0.450, 2000, (0.12, 0.86, 0.047, 0.55)),
    Table45Row(400, 13.5, "rc", 0.450, 2000, (0.12, 1.9, 0.064, 1.6)),
)
QUICK_ROWS = (10, 13)  # 200 Hz 13.5 µm k_T 0.45 and 400 Hz: short periods, fast convergence
NOMINAL_TABLE_4_5 = replace(NOMINAL_SECTION_4_4_1, integral_gain=525.0 / UM)  # §4.5.2: k_i reduced to 525


def chapter4_stage(range_um: float, seed: int = 0) -> SimulatedStage:
    """The Table 4.1 stage with the sensor scaling of §4.5.1 for the range."""
    cfg = get_preset(PRESET).config
    gain = (6.5 if range_um < 20.0 else 3.25) / 5.0 / UM  # V/m
    chain = replace(cfg.chain, sensor=replace(cfg.chain.sensor, gain=gain))
    return SimulatedStage(replace(cfg, chain=chain), FS, seed=seed)


def _law(row: Table45Row) -> tuple[Any, ProportionalIntegral]:
    pi_params = NOMINAL_TABLE_4_5 if row.tuning == "nominal" else TABLE_4_2
    pi = ProportionalIntegral(pi_params, FS)
    if row.tuning != "rc":
        return pi, pi
    rc = RepetitiveParams(period_s=1.0 / row.frequency_hz, wt_gain=float(row.wt_gain or 0.45),
                          q_cutoff_hz=float(row.q_cutoff_hz or 2000.0), max_period_s=0.05)
    tau, _ = optimal_delay_advance(one_period(row.frequency_hz, row.range_um * UM), rc.period_s, rc)
    return RepetitiveControl(replace(rc, delay_advance_s=tau), FS, pi), pi


def measured_error(record: Any, pi: ProportionalIntegral) -> FloatArray:
    """ē = W_a r − y_m of the run (the measured error of Table 4.5), W_a the law's Tustin copy."""
    pre = pi.reference_prefilter()
    if pre is None:
        return np.asarray(record.r - record.displacement, dtype=float)
    d = control.c2d(control.ss(pre), 1.0 / FS, method="tustin")
    _, r_f = control.forced_response(d, U=record.r)
    return np.asarray(np.asarray(r_f).reshape(-1) - record.displacement, dtype=float)


@dataclass(frozen=True)
class TrackingResult:
    """Steady-state error norms of one simulated run (SI) and its record."""

    me: float  # max |ē|, m
    me_rel: float  # ME / max |r|, %
    rmse: float  # m
    rmse_rel: float  # RMSE / RMS(r), %
    periods: int
    amplifier_saturations: int
    error: FloatArray
    record: Any


def simulate_row(row: Table45Row, periods: int, seed: int = 4, window_periods: int = 2) -> TrackingResult:
    """Run one Table 4.5 experiment for `periods` periods; norms over the last `window_periods`."""
    law, pi = _law(row)
    traj = reference(row.frequency_hz, row.range_um * UM)
    loop = ClosedLoop(chapter4_stage(row.range_um, seed), traj, feedback=[law])
    n_period = int(round(FS / row.frequency_hz))
    rec = loop.run(n_period * periods)
    err = measured_error(rec, pi)
    window = slice(len(err) - n_period * window_periods, len(err))
    e, r = err[window], rec.r[window]
    me, rmse = float(np.max(np.abs(e))), float(np.sqrt(np.mean(e**2)))
    return TrackingResult(
        me=me, me_rel=100.0 * me / float(np.max(np.abs(r))), rmse=rmse,
        rmse_rel=100.0 * rmse / float(np.sqrt(np.mean(r**2))), periods=periods,
        amplifier_saturations=int(rec.amplifier_saturations), error=err, record=rec,
    )


def _periods(row: Table45Row, quick: bool) -> int:
    if row.tuning != "rc":
        return 6 if quick else 12  # PI alone: settled within a few 25 Hz periods
    if quick:
        return 25
    return 200 if (row.wt_gain or 1.0) < 0.2 else 80  # convergence rate ∝ k_T (§4.5.3)


NOTE_4_5 = (
    "simulated, not measured: linear Table 4.1 stage (no hysteresis/creep, no second mode), "
    "DAC/ADC 15 ENOB, 7.9 pm/√Hz sensor noise; ē = W_a r − y_m over the last 2 periods"
)


NOT_COMPARABLE_RC = (
    "model mismatch that no number bounds: a converged RC leaves what is not periodic with f_p or lies beyond "
    "Q's cut-off — here the sensor noise and quantisation of a linear one-mode stage (σ_w ≈ 0.5 nm, fig. 4.14); "
    "the thesis' residual also holds the real stage's hysteresis, second mode and non-repetitive disturbances, "
    "and the simulated errors come out 0.15–2× the measured ones")
NOT_COMPARABLE_PI = (
    "model mismatch: the PI-only error is the loop's lag on the real stage, whose gain changes by up to 80 % "
    "with the range (fig. 4.2) while the simulated stage is linear")
NOT_COMPARABLE_CLIPPED = (
    "the simulated amplifier clips at ±110 V (the linear model's 0.111 µm/V needs ≈125 V for the 13.9 µm peak): "
    "a different experiment from the thesis', whose stage had more large-signal gain (fig. 4.2)")


def table_4_5(quick: bool = True) -> list[ReproductionRecord]:
    """Simulated Table 4.5: ME and RMSE, absolute and relative. quick: 2 rows, 25 periods."""
    rows = [TABLE_4_5_ROWS[i] for i in QUICK_ROWS] if quick else list(TABLE_4_5_ROWS)
    out = []
    for row in rows:
        res = simulate_row(row, _periods(row, quick))
        me_t, mer_t, rmse_t, rmser_t = row.thesis
        note = NOTE_4_5 + f"; {res.periods} periods" + (" (quick size)" if quick else "")
        if res.amplifier_saturations:
            note += (f"; amplifier clipped {res.amplifier_saturations} samples at ±110 V: the linear model's "
                     "0.111 µm/V needs ≈125 V for the 13.9 µm peak of the 27 µm range at low f_p (the "
                     "thesis' stage evidently had more large-signal gain, fig. 4.2), so these rows differ")
        me_note = note
        if row.frequency_hz == 200 and row.range_um == 13.5 and row.wt_gain == 0.45:
            me_note += "; printed 0.61 µm contradicts its 0.91 % of the 7.1 µm peak (0.065 µm): misplaced decimal"
        extra = {"amplifier_saturations": res.amplifier_saturations}
        if res.amplifier_saturations:
            reason = NOT_COMPARABLE_CLIPPED
        elif row.tuning == "rc":
            reason = NOT_COMPARABLE_RC + (f"; quick size: {res.periods} periods, the RC is still converging"
                                          if quick else "")
        else:
            reason = NOT_COMPARABLE_PI
        out += [
            ReproductionRecord("4.5", row.label, "me_abs", res.me, me_t * UM, "m", me_note, extra=extra,
                               not_comparable=reason),
            ReproductionRecord("4.5", row.label, "me_rel", res.me_rel, mer_t, "%", note, not_comparable=reason),
            ReproductionRecord("4.5", row.label, "rmse_abs", res.rmse, rmse_t * UM, "m", note, not_comparable=reason),
            ReproductionRecord("4.5", row.label, "rmse_rel", res.rmse_rel, rmser_t, "%", note, not_comparable=reason),
        ]
    return out


# ==============================================================================================
# fig. 4.18a
# ==============================================================================================
def figure_4_18a(path: str | Path, quick: bool = True) -> Path:
    """Convergence transient of the RC loop at 200 Hz, 27 µm, k_T = 0.45 (fig. 4.18a): y_m and ē
    from the switch-on, written as a PNG. Returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    row = TABLE_4_5_ROWS[12]
    res = simulate_row(row, 12 if quick else 30)
    rec = res.record
    t_ms = 1e3 * rec.t
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7.0, 4.5))
    ax1.plot(t_ms, 1e6 * rec.r, lw=0.8, label="r")
    ax1.plot(t_ms, 1e6 * rec.displacement, lw=0.8, label="y_m")
    ax1.set_ylabel("µm")
    ax1.legend(loc="upper right")
    ax2.plot(t_ms, 1e6 * res.error, lw=0.8, color="C3")
    ax2.set_ylabel("ē = W_a r − y_m (µm)")
    ax2.set_xlabel("t (ms)")
    ax1.set_title(f"PI + RC, {row.label} (simulated, cf. fig. 4.18a)")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


TABLES: dict[str, Callable[[bool], list[ReproductionRecord]]] = {
    "(4.19)": proportional_limit,
    "(4.20)": cutoff_4_20,
    "4.2": table_4_2,
    "4.4.1": section_4_4_1,
    "4.3": table_4_3,
    "4.4": table_4_4,
    "fig4.14": figure_4_14,
    "4.5": table_4_5,
}


def _print(records: list[ReproductionRecord]) -> None:
    for r in records:
        diff = "" if r.rel_diff is None else f"{100 * r.rel_diff:+.1f} %"
        thesis = "—" if r.thesis is None else f"{r.thesis:.4g}"
        print(f"{r.table:8} {r.row[:40]:40} {r.quantity:26} {r.ours:12.4g} {thesis:>10} {r.unit:8} {diff}")


if __name__ == "__main__":  # pragma: no cover - manual use
    import sys

    quick_run = "--full" not in sys.argv
    for fn in TABLES.values():
        _print(fn(quick_run))
