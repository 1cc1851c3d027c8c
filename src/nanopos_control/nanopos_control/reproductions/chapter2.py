"""Chapter 2 reproductions in simulation: Tables 2.1 (gain column), 2.2 and 2.3, the Table 2.2
runs on a Preisach stage (model mismatch), and the reference-to-displacement maps of fig. 2.5.

The stage is the `table_2_1` preset (K = 0.155 µm/V, one mode at 535 Hz, fs = 50 kHz) with a
Coleman–Hodgdon input non-linearity whose parameters are the Table 2.1 row identified for the
reference applied (that is how the thesis' actuator behaved for that signal). The laws start
from the 5.0 µm @ 5.0 Hz row and adapt online. Errors are max |r − w| over the last reference
period (stationary, as in Table 2.2), relative errors divided by max |r|.

Units: SI in `ours` and `thesis` (µm → m); relative errors and reductions in %.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nanopos_control.laws.hysteresis_compensation import (
    HysteresisCompensation,
    HysteresisCompensationParams,
)
from nanopos_plant.loop import ClosedLoop, LoopFrame
from nanopos_plant.models.hysteresis import (
    ColemanHodgdon,
    ColemanHodgdonParams,
    effective_gain,
    table_2_1_params,
)
from nanopos_plant.models.preisach import Preisach, PreisachParams, fit_to_coleman_hodgdon
from nanopos_plant.models.presets import get_preset
from nanopos_plant.models.stage import InputNonlinearity, SimulatedStage
from nanopos_plant.models.trajectories import FilteredPRBS, ModifiedTriangle, Sinusoid, Trajectory
from nanopos_plant.reproduction import ReproductionRecord

PRESET = "table_2_1"
UM = 1e-6
START_SET = "5um_5hz"  # initial estimates of every adaptive run


@dataclass(frozen=True)
class Row:
    """One reference signal of Tables 2.1–2.3."""

    label: str  # as printed
    table_set: str  # Table 2.1 parameter set identified for this signal
    amplitude: float  # m (PRBS: ±amplitude)
    frequency_hz: float  # fundamental; the PRBS repeats every 38 750 samples


ROWS = (
    Row("2.5 µm @ 5.0 Hz", "2.5um_5hz", 2.5 * UM, 5.0),
    Row("5.0 µm @ 2.5 Hz", "5um_2.5hz", 5.0 * UM, 2.5),
    Row("5.0 µm @ 5.0 Hz", "5um_5hz", 5.0 * UM, 5.0),
    Row("7.5 µm @ 5.0 Hz", "7.5um_5hz", 7.5 * UM, 5.0),
    Row("Filtered PRBS", "filtered_prbs", 5.0 * UM, 50e3 / 38750),
)

# Table 2.2: (abs. linear µm, rel. linear %, abs. compensated µm, rel. compensated %, reduction %)
THESIS_2_2: dict[str, tuple[float, float, float, float, float]] = {
    "2.5 µm @ 5.0 Hz": (0.20, 8.3, 0.016, 0.67, 92.0),
    "5.0 µm @ 2.5 Hz": (0.54, 11.0, 0.055, 1.1, 90.0),
    "5.0 µm @ 5.0 Hz": (0.54, 11.0, 0.045, 0.92, 92.0),
    "7.5 µm @ 5.0 Hz": (0.93, 13.0, 0.053, 0.72, 94.0),
    "Filtered PRBS": (0.71, 13.0, 0.30, 5.4, 59.0),
}

# Table 2.3: applied row, row whose parameters are used, (abs. µm, rel. %)
THESIS_2_3: tuple[tuple[str, str, float, float], ...] = (
    ("2.5 µm @ 5.0 Hz", "7.5um_5hz", 0.28, 12.0),
    ("7.5 µm @ 5.0 Hz", "2.5um_5hz", 0.67, 9.2),
)


def printed_rounding(value: float, digits: int = 2) -> float:
    """Relative rounding error of a value printed with `digits` significant digits (half a unit of
    the last digit over the value): Tables 2.1–2.3 print two."""
    return 0.5 * 10.0 ** (math.floor(math.log10(abs(value))) - digits + 1) / abs(value)


def stage_gain() -> float:
    """K (m/V) of the table_2_1 preset's modal model (its DC gain)."""
    return float(get_preset(PRESET).model.dc_gain())


def trajectory(row: Row, fs: float) -> Trajectory:
    """The reference of §2.4.1: modified triangle (10 % polynomial) or the filtered PRBS."""
    if row.table_set == "filtered_prbs":
        return FilteredPRBS.thesis_2_4_1(fs)
    return ModifiedTriangle(row.amplitude, row.frequency_hz, fs, linear_fraction=0.9)


def period_samples(row: Row, fs: float) -> int:
    """Samples in one period of the reference."""
    if row.table_set == "filtered_prbs":
        return int(round(38750 * fs / 50e3))
    return int(round(fs / row.frequency_hz))


@dataclass(frozen=True)
class FeedforwardRun:
    """A feed-forward run and its stationary error."""

    record: LoopFrame
    max_error: float  # m, last period
    relative_error: float  # %, max error / max |r| in the last period
    estimates: dict[str, float]


def run_feedforward(
    hysteresis: InputNonlinearity,
    row: Row,
    compensate: bool,
    periods: int,
    start: ColemanHodgdonParams | None = None,
    adapt: bool = True,
    seed: int = 2,
    estimator: dict[str, object] | None = None,
) -> FeedforwardRun:
    """Feed-forward only (as §2.4.1): linear (2.9) or compensated (2.11), estimators online.
    `estimator` holds HysteresisCompensationParams fields that replace the law's defaults."""
    stage = SimulatedStage(PRESET, seed=seed, input_nonlinearities=[hysteresis])
    fs = stage.sample_rate_hz
    init = start if start is not None else table_2_1_params(START_SET).with_linear_gain(stage_gain())
    params = HysteresisCompensationParams.from_hysteresis(
        init, compensate=compensate, adapt_hysteresis=adapt, adapt_gain=adapt, **(estimator or {})
    )
    law = HysteresisCompensation(params, fs)
    loop = ClosedLoop(stage, trajectory(row, fs), feedforward=[law], frame_size=1000)
    n = period_samples(row, fs)
    record = loop.run(periods * n)
    err = np.abs(record.error[-n:])
    r_max = float(np.max(np.abs(record.r[-n:])))
    e_max = float(np.max(err))
    return FeedforwardRun(record, e_max, 100.0 * e_max / r_max, law.estimates())


def ch_stage(table_set: str) -> ColemanHodgdon:
    """The Coleman–Hodgdon input non-linearity of a Table 2.1 row against the preset's gain."""
    return ColemanHodgdon(table_2_1_params(table_set).with_linear_gain(stage_gain()))


# source: assumed, not in the thesis — the Preisach plane of the mismatch runs: 30 levels (App. C.3 gives the
# model, not a discretisation), fitted (C.7) to the 5 µm CH set up to 1.1 × the row's amplitude
PREISACH_LEVELS = 30
_PREISACH_CACHE: dict[float, PreisachParams] = {}

# source: §2.5 — "u and u̇ are known, as u is generated by the expression (2.9)" from a differentiable reference
# (r and ṙ known): the regressor's u̇ is the analytic one, not the law's default difference of the applied u_a.
# The difference also carries the jumps of u_a that each parameter update makes through (2.11), so on the
# mismatched (Preisach) stage the estimator regresses on its own updates: θ̂ drifts out of §2.2.1 (thousands of
# rejected updates), the compensation is erratic, worse than the frozen start set and on the 5 µm @ 2.5 Hz row
# worse than linear feed-forward (experiments in docs/reproduction_tolerances.md, test_reproduce_ch2).
# κ_f stays the law's 2 1/s: chapter 5's 0.25 1/s (§5.4.3) tried with the difference damps the swings but not
# the drift (7.5 µm row 0.74 µm), and with the analytic u̇ is no better than 2 1/s (sine: 0.18 vs 0.16 µm).
# source: §6.6.2 ("parameter projection ... to avoid large parameter drift") and §2.2.1 — θ̂ is projected in the P
# metric onto the set of §2.2.1, 1 < γ/(αβ) ≤ 2 (α, β > 0), instead of the compensator only refusing a θ̂ outside
# it. With compensation w ≈ K u, so −w|u̇| and |u̇|u are nearly collinear: Σφ̄φ̄ᵀ has a weak direction of α and γ
# together (condition 1e3–3e4, `preisach_equation_error_fit`) along which the least-squares target lies 20–60 %
# away and θ̂ wanders, leaving §2.2.1 (at full size the 5 µm @ 2.5 Hz row drifted to α̂ < 0, 0.364 µm). Projected,
# the quick rows end at 0.87–0.99 × the frozen set's error and that full-size row at 0.188 µm (frozen 0.159 µm).
# A narrower band (Table 2.1's 1.34–1.45) was tried and is fragile: 1.44 vs 1.45 gives 0.070 vs 0.101 µm on the
# 2.5 µm row. Not closed: the 7.5 µm row's least-squares target has β̂ +3 % (a strong direction, no projection
# touches it), frozen there 0.66 µm; at full size the row stays above the frozen set (docs/preisach_estimator.md).
PREISACH_RATIO_BAND = (1.0, 2.0)
PREISACH_ESTIMATOR: dict[str, object] = {
    "voltage_derivative": "analytic", "ratio_min": PREISACH_RATIO_BAND[0], "ratio_max": PREISACH_RATIO_BAND[1],
}


def preisach_params(amplitude: float) -> PreisachParams:
    """A 30-level Preisach plane fitted (C.7) to the 5.0 µm @ 5.0 Hz Coleman–Hodgdon set with
    nested loops up to 1.1 × `amplitude` (m): its loops are congruent and staircase-shaped, unlike
    any CH set (model mismatch), with levels fine enough for the row's range."""
    if amplitude not in _PREISACH_CACHE:
        ch = table_2_1_params(START_SET).with_linear_gain(stage_gain())
        _PREISACH_CACHE[amplitude] = fit_to_coleman_hodgdon(ch, 1.1 * amplitude / ch.gain, levels=PREISACH_LEVELS)
    return _PREISACH_CACHE[amplitude]


def preisach_sine_errors(
    amplitude: float = 4.0 * UM, frequency_hz: float = 3.0, periods: int = 5, adapt: bool = True,
    estimator: dict[str, object] | None = None, start: ColemanHodgdonParams | None = None, seed: int = 2,
) -> tuple[list[float], dict[str, float]]:
    """Max |r − w| (m) of each period of a sine on the Preisach stage fitted for `amplitude`, CH compensation
    from `start` (default the 5.0 µm @ 5.0 Hz set), and the final estimates: the case of issue 24 item 2."""
    stage = SimulatedStage(PRESET, seed=seed, input_nonlinearities=[Preisach(preisach_params(amplitude))])
    fs = stage.sample_rate_hz
    init = start if start is not None else table_2_1_params(START_SET).with_linear_gain(stage_gain())
    params = HysteresisCompensationParams.from_hysteresis(
        init, compensate=True, adapt_hysteresis=adapt, adapt_gain=adapt, **(estimator or {})
    )
    law = HysteresisCompensation(params, fs)
    loop = ClosedLoop(stage, Sinusoid(amplitude, frequency_hz, fs), feedforward=[law], frame_size=1000)
    n = int(round(fs / frequency_hz))
    errors = [float(np.max(np.abs(loop.run(n).error))) for _ in range(periods)]
    return errors, law.estimates()


class _RecordingCompensation(HysteresisCompensation):
    """The law with its estimator frozen at θ̂(0) that records the filtered regression z̄, φ̄ (2.14)–(2.17) it
    would fit: a diagnostic of what the equation-error criterion asks of θ on a given stage."""

    def __init__(self, params: HysteresisCompensationParams, sample_rate_hz: float) -> None:
        self.regression: list[tuple[float, float, float, float]] = []
        super().__init__(params, sample_rate_hz)

    def _rls(
        self, theta: np.ndarray, cov: np.ndarray, phi: np.ndarray, z: float, lam: float
    ) -> tuple[np.ndarray, np.ndarray]:
        self.regression.append((z, *(float(x) for x in phi)))
        return theta, cov  # no update: the compensation stays at the start set


@dataclass(frozen=True)
class EquationErrorFit:
    """What the RLS criterion of §2.5 asks of θ on a row, from a run compensated at the start set."""

    error_share: float  # rms(z̄ − θ₀ᵀφ̄) / rms(z̄) over the last period, at the start set
    condition: float  # condition number of Σ φ̄φ̄ᵀ over the last period (θ scaled by θ₀)
    weak_direction: tuple[float, float, float]  # its eigenvector of the smallest eigenvalue, scaled θ
    least_squares: ColemanHodgdonParams  # argmin Σ (z̄ − θᵀφ̄)² over the last period (the RLS's target)
    max_error_start: float  # m, last period, compensation frozen at the start set
    max_error_least_squares: float  # m, last period, compensation frozen at `least_squares`


def preisach_equation_error_fit(
    row: Row, periods: int, seed: int = 2, estimator: dict[str, object] | None = None
) -> EquationErrorFit:
    """Run the compensation frozen at the start set on the row's Preisach stage, record the regression of §2.5
    (`estimator`, default PREISACH_ESTIMATOR: analytic u̇, the law's W_p), fit θ to it by batch least squares
    over the last period (where the RLS with forgetting goes once it has forgotten θ̂(0)) and freeze the
    compensation there: the criterion's bias under the model mismatch, apart from excitation, forgetting and
    start-up transients (issue 24 item 2)."""
    stage = SimulatedStage(PRESET, seed=seed, input_nonlinearities=[Preisach(preisach_params(row.amplitude))])
    fs = stage.sample_rate_hz
    init = table_2_1_params(START_SET).with_linear_gain(stage_gain())
    params = HysteresisCompensationParams.from_hysteresis(
        init, compensate=True, adapt_hysteresis=True, adapt_gain=False,
        **(PREISACH_ESTIMATOR if estimator is None else estimator),
    )
    law = _RecordingCompensation(params, fs)
    loop = ClosedLoop(stage, trajectory(row, fs), feedforward=[law], frame_size=1000)
    n = period_samples(row, fs)
    record = loop.run(periods * n)
    data = np.array(law.regression[-n:])
    z, phi = data[:, 0], data[:, 1:]  # µm/s; φ̄ scaled by θ₀, so θ₀ = [1, 1, 1]
    share = float(np.sqrt(np.mean((z - phi.sum(axis=1)) ** 2) / np.mean(z**2)))
    eig, vec = np.linalg.eigh(phi.T @ phi)
    theta_s = np.linalg.lstsq(phi, z, rcond=None)[0]
    fit = ColemanHodgdonParams(init.alpha * theta_s[0], init.beta * theta_s[1], init.gamma * theta_s[2],
                               linear_gain=init.gain)
    frozen = run_feedforward(Preisach(preisach_params(row.amplitude)), row, compensate=True, periods=periods,
                             start=fit, adapt=False, seed=seed)
    weak = vec[:, 0] * np.sign(vec[np.argmax(np.abs(vec[:, 0])), 0])
    return EquationErrorFit(share, float(eig[-1] / eig[0]), (float(weak[0]), float(weak[1]), float(weak[2])),
                            fit, float(np.max(np.abs(record.error[-n:]))), frozen.max_error)


def _periods(row: Row, quick: bool) -> int:
    if row.table_set == "filtered_prbs":
        return 2 if quick else 4
    return (5 if quick else 10) if row.frequency_hz >= 5.0 else (4 if quick else 8)


def _table_2_2_rows(
    rows: tuple[Row, ...], make_stage: Callable[[Row], InputNonlinearity], table: str, quick: bool, note: str,
    estimator: dict[str, object] | None = None,
) -> list[ReproductionRecord]:
    records: list[ReproductionRecord] = []
    for row in rows:
        n_per = _periods(row, quick)
        lin = run_feedforward(make_stage(row), row, compensate=False, periods=n_per, estimator=estimator)
        hc = run_feedforward(make_stage(row), row, compensate=True, periods=n_per, estimator=estimator)
        reduction = 100.0 * (1.0 - hc.max_error / lin.max_error)  # 100 (1 − e_h/e_l), §2.4.2
        th = THESIS_2_2[row.label]
        extra: dict[str, Any] = {"estimates_compensated": hc.estimates, "gain_linear": lin.estimates["gain"],
                                 "periods": n_per}
        size = f"{n_per} periods" + (" (quick)" if quick else "")
        if table == "2.2":
            # model mismatch: the thesis' compensated residual (column 3) is what the CH model misses
            # of the real actuator; a CH actuator's linear error can differ from the real one by that much
            mismatch = th[2] / th[0]
            lin_cause = (f"model mismatch: the thesis' compensated residual {th[2]:g} µm is the part of the real "
                         f"actuator the CH model misses, {100 * mismatch:.1f} % of its {th[0]:g} µm linear error; "
                         "a CH actuator's linear error differs by at most that, plus the two printed digits")
            tol_abs = mismatch + printed_rounding(th[0])
            tol_rel = mismatch + printed_rounding(th[1])
            absent = (f"the simulated actuator is the CH model itself, so the model discrepancy that makes up the "
                      f"thesis' residual ({th[2]:g} µm) is absent by construction")
            # the reduction 100 (1 − e_h/e_l) lies between the thesis' and 100 % once that discrepancy is gone
            red_tol = (100.0 - th[4]) / th[4] + printed_rounding(th[4])
            red_cause = (f"model mismatch: without the discrepancy the reduction can only rise, at most to 100 %: "
                         f"(100 − {th[4]:g})/{th[4]:g} plus two printed digits")
            records += [
                ReproductionRecord(table, row.label, "abs_error_linear", lin.max_error, th[0] * UM, "m",
                                   f"{note}; {size}", tol_abs, extra, cause=lin_cause),
                ReproductionRecord(table, row.label, "rel_error_linear", lin.relative_error, th[1], "%",
                                   f"{note}; {size}", tol_rel, cause=lin_cause),
                ReproductionRecord(table, row.label, "abs_error_compensated", hc.max_error, th[2] * UM, "m",
                                   f"{note}; {size}", not_comparable=absent),
                ReproductionRecord(table, row.label, "rel_error_compensated", hc.relative_error, th[3], "%",
                                   f"{note}; {size}", not_comparable=absent),
                ReproductionRecord(table, row.label, "error_reduction", reduction, th[4], "%", f"{note}; {size}",
                                   red_tol, cause=red_cause),
            ]
        else:
            other = ("the Preisach stage is a deliberately mismatched actuator (fitted to the 5 µm CH set, not to "
                     "this row or to the thesis' actuator): it shows compensation under mismatch, not the "
                     "thesis' numbers")
            # the same compensation frozen at the start set (the set the plane was fitted to): what adaptation
            # must at least match (issue 24 item 2)
            fixed = run_feedforward(make_stage(row), row, compensate=True, periods=n_per, adapt=False)
            reduction_fixed = 100.0 * (1.0 - fixed.max_error / lin.max_error)
            extra["abs_error_fixed"] = fixed.max_error
            extra["estimator"] = estimator
            fixed_note = (f"{note}; {size}; compensation frozen at the {START_SET} set (the plane's fit), "
                          "estimators off")
            reduction_note = (f"{note}; {size}; adaptive CH compensation {reduction:.0f} % (frozen {START_SET} set "
                              f"{reduction_fixed:.0f} %) beside the thesis' "
                              f"{th[4]:g} % on its real actuator (Table 2.2: 90–94 % on the triangles)")
            records += [
                ReproductionRecord(table, row.label, "abs_error_fixed_parameters", fixed.max_error, None, "m",
                                   fixed_note, not_comparable="the thesis has no fixed-parameter run of this row"),
                ReproductionRecord(table, row.label, "error_reduction_fixed_parameters", reduction_fixed, th[4],
                                   "%", fixed_note, not_comparable=other),
            ]
            records += [
                ReproductionRecord(table, row.label, q, value, thesis, unit, f"{note}; {size}",
                                   extra=extra if q == "abs_error_linear" else {}, not_comparable=other)
                for q, value, thesis, unit in (
                    ("abs_error_linear", lin.max_error, th[0] * UM, "m"),
                    ("rel_error_linear", lin.relative_error, th[1], "%"),
                    ("abs_error_compensated", hc.max_error, th[2] * UM, "m"),
                    ("rel_error_compensated", hc.relative_error, th[3], "%"),
                    ("error_reduction", reduction, th[4], "%"))
            ]
            if table != "2.2":
                records[-1] = ReproductionRecord(table, row.label, "error_reduction", reduction, th[4], "%",
                                                 reduction_note, not_comparable=other)
    return records


def table_2_2(quick: bool = True) -> list[ReproductionRecord]:
    """Table 2.2 on the Coleman–Hodgdon stage (each row with its own Table 2.1 set)."""
    rows = ROWS[:1] if quick else ROWS
    note = "CH stage from the row's Table 2.1 set (the thesis' model of its actuator for this signal)"
    return _table_2_2_rows(rows, lambda row: ch_stage(row.table_set), "2.2", quick, note)


def table_2_2_preisach(quick: bool = True) -> list[ReproductionRecord]:
    """Table 2.2 runs on the Preisach stage: compensation under model mismatch."""
    rows = ROWS[:1] if quick else ROWS
    note = ("Preisach stage (30 levels over ±1.1 A/K, fitted to the 5 µm CH set): CH compensation under "
            "model mismatch")
    return _table_2_2_rows(rows, lambda row: Preisach(preisach_params(row.amplitude)), "2.2-preisach",
                           quick, note, estimator=PREISACH_ESTIMATOR)


def table_2_3(quick: bool = True) -> list[ReproductionRecord]:
    """Table 2.3: compensation with fixed parameters found for another amplitude."""
    records: list[ReproductionRecord] = []
    k = stage_gain()
    for label, other_set, th_abs, th_rel in THESIS_2_3:
        row = next(r for r in ROWS if r.label == label)
        fixed = table_2_1_params(other_set).with_linear_gain(k)
        res = run_feedforward(ch_stage(row.table_set), row, compensate=True, periods=3 if quick else 5,
                              start=fixed, adapt=False)
        note = f"CH stage from the {row.table_set} set, compensator frozen at the {other_set} set of Table 2.1"
        residual = THESIS_2_2[label][2]  # Table 2.2 compensated error of the applied row: CH's misfit
        cause = (f"model mismatch: the real actuator differs from the {row.table_set} CH set by its Table 2.2 "
                 f"compensated residual {residual:g} µm, {100 * residual / th_abs:.1f} % of {th_abs:g} µm, "
                 "plus the two printed digits")
        mismatch = residual / th_abs
        records += [
            ReproductionRecord("2.3", label, "abs_error", res.max_error, th_abs * UM, "m", note,
                               mismatch + printed_rounding(th_abs), cause=cause),
            ReproductionRecord("2.3", label, "rel_error", res.relative_error, th_rel, "%", note,
                               mismatch + printed_rounding(th_rel), cause=cause),
        ]
    return records


def table_2_1_gain(quick: bool = True) -> list[ReproductionRecord]:
    """The K column of Table 2.1 from the row's (α, β, γ) through (2.33) for u = ±A/K."""
    records = []
    for row in ROWS[:4]:
        p = table_2_1_params(row.table_set)
        u_amp = row.amplitude / p.gain
        records.append(ReproductionRecord(
            "2.1", row.label, "gain", effective_gain(p, -u_amp, u_amp), p.gain, "m/V",
            "(2.33) on the stationary loop of the row's parameters; the thesis fitted K by least "
            "squares separately", 0.01,
            cause="three printed digits of K (≤ 0.36 % rounding at 0.141) and the thesis' separate least-squares "
                  "fit of K over the same loop: 1 %",
        ))
    return records


def figure_2_5(path: str, quick: bool = True) -> str:
    """Fig. 2.5: reference-to-displacement maps and error time series, 5.0 µm @ 5.0 Hz triangle,
    linear feed-forward vs compensation, written as a PNG to `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    row = ROWS[2]
    n_per = _periods(row, quick)
    runs = {
        "linear feed-forward": run_feedforward(ch_stage(row.table_set), row, False, n_per),
        "hysteresis compensation": run_feedforward(ch_stage(row.table_set), row, True, n_per),
    }
    fig, axes = plt.subplots(2, 2, figsize=(10, 8))
    n = period_samples(row, get_preset(PRESET).sample_rate_hz)
    for col, (name, res) in enumerate(runs.items()):
        rec = res.record
        t = rec.t[-n:] - rec.t[-n]
        ax = axes[0, col]
        ax.plot(t, rec.r[-n:] / UM, label="r")
        ax.plot(t, rec.true_displacement[-n:] / UM, label="w")
        ax.plot(t, rec.error[-n:] / UM, label="r − w")
        ax.set(title=f"{name}: max error {res.max_error / UM:.3f} µm", xlabel="t (s)", ylabel="µm")
        ax.legend()
        ax = axes[1, col]
        ax.plot(rec.r[-n:] / UM, rec.true_displacement[-n:] / UM)
        ax.set(xlabel="r (µm)", ylabel="w (µm)", title="reference-to-displacement map")
        ax.grid(True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


TABLES: dict[str, Callable[[bool], list[ReproductionRecord]]] = {
    "2.1": table_2_1_gain,
    "2.2": table_2_2,
    "2.2-preisach": table_2_2_preisach,
    "2.3": table_2_3,
}


def _print(records: list[ReproductionRecord]) -> None:
    for r in records:
        scale = 1e6 if r.unit == "m" else 1.0
        unit = "µm" if r.unit == "m" else r.unit
        thesis = "—" if r.thesis is None else f"{r.thesis * scale:.4g}"
        print(f"{r.table:13s} {r.row:18s} {r.quantity:24s} ours {r.ours * scale:9.4g}  thesis {thesis:>8s} {unit}")


if __name__ == "__main__":
    import sys

    quick = "--full" not in sys.argv
    for fn in TABLES.values():
        _print(fn(quick))
    print(figure_2_5("/tmp/figure_2_5.png", quick))
