"""Chapter 6 reproduced in simulation: indirect MRAC on the Table 6.1 stage (§6.4–6.5).

Experiment (§6.5.2): the stage (presets `table_6_1_no_payload` / `table_6_1_payload`: one mode
(6.1), W_r = W_a 2nd-order Butterworth at ω_c = 2π·1100 (Table 6.2), PDL200 amplifier with a
10 kHz pole, 100 kHz probe with sensor noise, 16-bit PCI-6221 converters) runs at 40 kHz under the
MRAC of `nanopos_ident.laws.mrac` (Table 6.2 tuning, integral adaptive law with κ_f = 2,
α₀ = 0.001, Γ = diag(5e6, 5e1, 5e7) (µm units), pre-filter (6.6)) tracking a 50 Hz, 3 µm triangle.
The adaptive law starts from wrong estimates, `START_FACTORS` × the Table 6.1 no-payload values
(b₀ −30 %, a₁ −50 %, a₀ −20 %: the thesis gives no θ₀ for chapter 6), so fig. 6.8's records show
the convergence and, after the payload is attached at 5 s of 10 s (quick: 0.8 s of 1.6 s), the
re-convergence, with settling times. Table 6.3: case 1) is the mean of the estimates over the
last 40 % before the payload goes on, case 2) over the last 40 % of the run, case 3) a separate
run with the payload and a 6 µm triangle; the tracking errors are taken over the last 10
periods of each window (quick: 5).

Expected differences: the simulated stage is linear (no hysteresis, creep or amplitude-dependent
gain, one mode only), so b₀ and a₀ converge close to the stage's true Table 6.1 values instead
of the thesis' biased asymptotes (b₀ up to +20 %), and case 3) equals case 2) in the estimates.
a₁ comes out about twice the true value (≈ 265 vs 131 1/s): the regressor models W_r W_a only,
and the stage's 10 kHz amplifier pole (4° of lag at 740 Hz) reads as damping — without the
amplifier pole (`simulate(..., amplifier_pole=False)`, the '…, amplifier pole dropped' records of
fig. 6.8) the same run gives a₁ ≈ 130 1/s. (The thesis' case 1) shows a₁ = 297.)
After the payload goes on the estimates settle with the forgetting time 1/κ_f = 0.5 s, so the
quick run's case 2) window is not fully settled (a₀ within ~3 %).
The tracking error r − y_m of a loop with T = W_m (900 Hz, 7th order) is dominated by the
model's lag (≈ 4.49/ω_m = 0.8 ms): ≈ 0.45 µm RMS for a 3 µm, 50 Hz triangle,
about 4× the thesis' 0.113 µm, which is below what any loop with T = W_m allows;
the model-following error y_m − W_m r is reported alongside (`extra`).
"""
from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import control
import numpy as np
from numpy.typing import NDArray

from nanopos_control.analysis import measures
from nanopos_control.analysis.closed_loop import close_loop
from nanopos_control.analysis.stage import loop_plant
from nanopos_control.laws.model_reference import ModelReferenceControl, ModelReferenceParams
from nanopos_ident.laws.mrac import ModelReferenceAdaptiveControl, MracParams
from nanopos_ident.laws.regressor import derived_parameters, theta_from_model
from nanopos_plant.loop import ClosedLoop
from nanopos_plant.models.stage import SimulatedStage
from nanopos_plant.models.trajectories import ModifiedTriangle
from nanopos_plant.reproduction import ReproductionRecord

FS = 40e3  # §6.5.1
UM = 1e-6
REFERENCE_HZ = 50.0  # §6.5.2
FRAME = 1000  # samples per frame: the estimate traces come out at 40 Hz, like fig. 6.8
CONFIGS = ("payload", "no_payload")
QUANTITIES = ("b0", "a1", "a0", "f0_hz", "damping", "dc_gain")
UNITS = {"b0": "m s^-2 V^-1", "a1": "1/s", "a0": "1/s^2", "f0_hz": "Hz", "damping": "", "dc_gain": "m/V",
         "rmse": "m", "max_error": "m", "rmse_relative": "%", "max_error_relative": "%"}

# Table 6.1 (SI): the parameters of the two configurations from frequency-response data
THESIS_TABLE_6_1: dict[str, dict[str, float]] = {
    "payload": {"b0": 1.97e6 * UM, "a0": 18.1e6, "a1": 127.0, "f0_hz": 677.0, "damping": 0.0149,
                "dc_gain": 0.109 * UM},
    "no_payload": {"b0": 2.33e6 * UM, "a0": 21.9e6, "a1": 131.0, "f0_hz": 744.0, "damping": 0.0140,
                   "dc_gain": 0.107 * UM},
}
# Table 6.3 (SI): asymptotic estimates and stationary tracking errors of the MRAC
THESIS_TABLE_6_3: dict[str, dict[str, float | None]] = {
    "1": {"b0": 2.79e6 * UM, "a0": 21.4e6, "a1": 297.0, "f0_hz": 737.0, "damping": 0.0321, "dc_gain": 0.130 * UM,
          "rmse": 0.113 * UM, "max_error": 0.213 * UM, "rmse_relative": 6.52, "max_error_relative": 7.31},
    "2": {"b0": 2.33e6 * UM, "a0": 17.8e6, "a1": 32.9, "f0_hz": 672.0, "damping": 0.00390, "dc_gain": 0.131 * UM,
          "rmse": 0.101 * UM, "max_error": 0.186 * UM, "rmse_relative": 5.82, "max_error_relative": 6.40},
    "3": {"b0": 2.46e6 * UM, "a0": 17.1e6, "a1": -95.0, "f0_hz": 657.0, "damping": -0.0115, "dc_gain": 0.144 * UM,
          "rmse": 0.282 * UM, "max_error": 0.520 * UM, "rmse_relative": None, "max_error_relative": None},
}
CASES = {"1": ("no_payload", 3e-6), "2": ("payload", 3e-6), "3": ("payload", 6e-6)}
CASE_LABEL = {"1": "1) no payload, 3 µm", "2": "2) payload, 3 µm", "3": "3) payload, 6 µm"}
NOMINAL_BANDWIDTH_HZ = 150.0  # fig. 6.4: "the expected bandwidth is approximately 150 Hz"
# source: assumed, not in the thesis — ch. 6 gives no initial estimate θ₀ (§5.4.3's θ₀ is for the ch. 5
# stage and, 4.7x low in b₀, drives this loop to its command limit): θ₀ = these factors × Table 6.1
# no payload, wrong enough that fig. 6.8's records show the adaptive law learning
START_FACTORS = (0.7, 0.5, 0.8)  # b₀, a₁, a₀
SETTLING_BAND = 0.05  # settled: within ±5 % of the stage's true b₀, a₀ (Table 6.1) to the phase's end

NOTE_ESTIMATE = (
    "linear one-mode simulated stage (truth = Table 6.1): estimates approach Table 6.1, not the thesis' "
    "hysteresis-biased asymptotes"
)
NOTE_ERROR = (
    "r - y_m of a loop with T = W_m(900 Hz) is bounded below by the model lag (~0.45 µm RMS at 3 µm, 50 Hz); "
    "the thesis' value is below that bound, so it likely measures a different error"
)


@dataclass(frozen=True)
class MracRun:
    """One closed-loop MRAC run on the simulated Table 6.1 stage."""

    time: NDArray[np.float64]  # s, one entry per frame end (40 Hz)
    theta: NDArray[np.float64]  # [n_frames, 3] θ_p = (b0, a1, a0) at each frame end, SI
    status: tuple[str, ...]  # MRAC status level per frame
    r: NDArray[np.float64]  # reference, every sample, m
    y: NDArray[np.float64]  # measured displacement y_m, every sample, m
    payload_on_s: float | None  # when the payload was attached (None: never)
    amplitude: float  # m
    initial_payload: bool


def sizes(quick: bool) -> tuple[float, float]:
    """(duration_s, payload_on_s) of the fig. 6.8 run: 10 s / 5 s, or 1.6 s / 0.8 s when quick."""
    return (1.6, 0.8) if quick else (10.0, 5.0)


def table_6_1_theta(config: str) -> NDArray[np.float64]:
    """θ_p = (b0, a1, a0) of the stage preset of one configuration (Table 6.1, SI)."""
    from nanopos_plant.models.presets import get_preset

    mode = get_preset(f"table_6_1_{config}").model.modes[0]
    return theta_from_model(mode.gain, mode.damping, mode.natural_frequency)


def simulate(
    duration_s: float,
    amplitude: float = 3e-6,
    initial_payload: bool = False,
    payload_on_s: float | None = None,
    seed: int = 0,
    params: MracParams | None = None,
    amplifier_pole: bool = True,
) -> MracRun:
    """Run the MRAC on the SimulatedStage through the loop executor (sample cycle of ARCHITECTURE.md).

    The payload goes on at the first frame boundary at or after `payload_on_s` (§6.5.2: "after
    approximately 5 seconds"); the MRAC maps θ_p → θ̄_c every 40 samples and at every frame end.
    Without `params` the law starts from `start_theta()` (wrong by START_FACTORS).
    `amplifier_pole=False` drops the PDL200's 10 kHz pole from the stage (the regressor of (6.1)
    models W_r W_a only, so that pole biases a₁; see the module docstring).
    """
    from dataclasses import replace

    from nanopos_plant.models.presets import get_preset

    preset = get_preset("table_6_1_payload" if initial_payload else "table_6_1_no_payload")
    config = preset.config
    if not amplifier_pole:
        chain = config.chain
        config = replace(config, chain=replace(chain, amplifier=replace(chain.amplifier, bandwidth_hz=None)))
    stage = SimulatedStage(config, sample_rate_hz=FS, seed=seed)
    law_params = params or MracParams(theta0=start_theta())
    law = ModelReferenceAdaptiveControl(law_params, FS)
    trajectory = ModifiedTriangle(amplitude, REFERENCE_HZ, FS, linear_fraction=1.0)  # plain triangle
    loop = ClosedLoop(stage, trajectory, feedback=[law], frame_size=FRAME)
    n_frames = int(round(duration_s * FS / FRAME))
    k_on = None if payload_on_s is None else int(math.ceil(payload_on_s * FS / FRAME))
    times, thetas, levels, rs, ys = [], [], [], [], []
    for i in range(n_frames):
        if k_on is not None and i == k_on:
            loop.schedule(lambda: stage.set_payload(True))  # applied before this frame's first sample
        frame = loop.run_frame()
        status = law.update_controller()  # frame boundary: map θ_p → θ̄_c, publish status
        times.append(float(frame.t[-1]))
        thetas.append(law.theta_p)
        levels.append(status.level)
        rs.append(frame.r)
        ys.append(frame.displacement)
    return MracRun(
        time=np.array(times),
        theta=np.array(thetas),
        status=tuple(levels),
        r=np.concatenate(rs),
        y=np.concatenate(ys),
        payload_on_s=None if k_on is None else k_on * FRAME / FS,
        amplitude=amplitude,
        initial_payload=initial_payload,
    )


def start_theta() -> tuple[float, float, float]:
    """θ₀ of the reproduction: START_FACTORS × the Table 6.1 no-payload θ_p (b₀, a₁, a₀), SI."""
    b0, a1, a0 = (float(f * v) for f, v in zip(START_FACTORS, table_6_1_theta("no_payload"), strict=True))
    return b0, a1, a0


@functools.lru_cache(maxsize=4)
def payload_run(quick: bool = True, seed: int = 0, amplifier_pole: bool = True) -> MracRun:
    """The fig. 6.8 run: no payload, payload attached half-way, 3 µm 50 Hz triangle."""
    duration, t_on = sizes(quick)
    return simulate(duration, 3e-6, initial_payload=False, payload_on_s=t_on, seed=seed,
                    amplifier_pole=amplifier_pole)


def settling_time(run: MracRun, index: int, truth: float, t_start: float, t_end: float,
                  band: float = SETTLING_BAND) -> float:
    """Seconds from `t_start` until estimate `index` (0 b₀, 1 a₁, 2 a₀) is within ±band of `truth`
    and stays there to `t_end` (frame resolution, 25 ms); NaN if it is outside at the end."""
    sel = (run.time > t_start) & (run.time <= t_end)
    t, outside = run.time[sel], np.abs(run.theta[sel, index] / truth - 1.0) > band
    if outside.size == 0 or outside[-1]:
        return math.nan
    last_out = np.flatnonzero(outside)
    first_in = 0 if last_out.size == 0 else int(last_out[-1]) + 1
    return float(t[first_in] - t_start)


@functools.lru_cache(maxsize=4)
def case_3_run(quick: bool = True, seed: int = 0) -> MracRun:
    """Case 3) of Table 6.3: payload on from the start, 6 µm 50 Hz triangle."""
    duration, _ = sizes(quick)
    return simulate(duration / 2, 6e-6, initial_payload=True, payload_on_s=None, seed=seed)


def window_mean(run: MracRun, t0: float, t1: float) -> NDArray[np.float64]:
    """Mean θ_p over frames ending in (t0, t1]."""
    sel = (run.time > t0) & (run.time <= t1)
    return np.asarray(run.theta[sel].mean(axis=0), dtype=float)


def tracking_errors(run: MracRun, t_end: float, periods: int) -> dict[str, float]:
    """RMSE and max |r − y_m| over the last `periods` reference periods before t_end, with the
    relative values (% of the reference RMS and peak) and the model-following error y_m − W_m r."""
    k_end = int(round(t_end * FS))
    k0 = k_end - int(round(periods * FS / REFERENCE_HZ))
    r, y = run.r[k0:k_end], run.y[k0:k_end]
    e = r - y
    w_m = control.tf(*_butter_ba())
    t = np.arange(k_end) / FS
    ym = control.forced_response(w_m, T=t, U=run.r[:k_end]).outputs[k0:k_end]
    e_m = y - ym
    rms_r = float(np.sqrt(np.mean(r**2)))
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "max_error": float(np.max(np.abs(e))),
        "rmse_relative": 100.0 * float(np.sqrt(np.mean(e**2))) / rms_r,
        "max_error_relative": 100.0 * float(np.max(np.abs(e))) / float(np.max(np.abs(r))),
        "model_following_rmse": float(np.sqrt(np.mean(e_m**2))),
        "model_following_max_error": float(np.max(np.abs(e_m))),
        # r − W_m r: what any loop with T = W_m leaves of r (the lag bound of the module docstring)
        "lag_bound_rmse": float(np.sqrt(np.mean((r - ym) ** 2))),
        "lag_bound_max_error": float(np.max(np.abs(r - ym))),
    }


def _butter_ba() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    import scipy.signal

    num, den = scipy.signal.butter(7, 2 * math.pi * 900.0, analog=True)  # W_m, Table 6.2
    return np.asarray(num, dtype=float), np.asarray(den, dtype=float)


def case_results(quick: bool = True) -> dict[str, dict[str, float]]:
    """Our Table 6.3: per case the asymptotic estimates, derived values and tracking errors."""
    duration, t_on = sizes(quick)
    periods = 5 if quick else 10
    # (run, phase start, phase end): estimates averaged over the last 40 % of the phase
    runs = {
        "1": (payload_run(quick), 0.0, t_on),
        "2": (payload_run(quick), t_on, duration),
        "3": (case_3_run(quick), 0.0, duration / 2),
    }
    out: dict[str, dict[str, float]] = {}
    for case, (run, t_start, t_end) in runs.items():
        theta = window_mean(run, t_end - 0.4 * (t_end - t_start), t_end)
        values = dict(zip(("b0", "a1", "a0"), (float(v) for v in theta), strict=True))
        values.update(derived_parameters(theta))
        values.update(tracking_errors(run, t_end, periods))
        out[case] = values
    return out


def table_6_3(quick: bool = True) -> list[ReproductionRecord]:
    """Table 6.3: asymptotic estimates and stationary tracking errors, ours beside the thesis'."""
    results = case_results(quick)
    records = []
    for case, values in results.items():
        thesis = THESIS_TABLE_6_3[case]
        config = CASES[case][0]
        for q in (*QUANTITIES, "rmse", "max_error", "rmse_relative", "max_error_relative"):
            is_error = q in ("rmse", "max_error", "rmse_relative", "max_error_relative")
            extra: dict[str, float] = {}
            if q in QUANTITIES:
                extra["table_6_1"] = THESIS_TABLE_6_1[config][q]
            if q == "rmse":
                extra["model_following_rmse"] = values["model_following_rmse"]
            if q == "max_error":
                extra["model_following_max_error"] = values["model_following_max_error"]
            if is_error:
                bound = values["lag_bound_max_error" if q.startswith("max") else "lag_bound_rmse"]
                bound_text = (f"{bound / UM:.3g} µm" if not q.endswith("relative") else
                              f"{100 * bound / values['rmse' if q == 'rmse_relative' else 'max_error']:.3g} % of ours")
                other = (f"a different error: any loop with T = W_m(900 Hz) leaves r − W_m r of r − y_m, "
                         f"{bound_text} here (computed on the run's r), so the thesis' smaller value must "
                         "measure another error (likely y_m − W_m r, ours in extra)")
            else:
                other = ("the thesis' asymptotes are biased by its real stage (hysteresis, amplitude-dependent gain: "
                         "case 3's a1 = −95 1/s is negative damping, which no passive linear stage gives); the "
                         "simulated stage's truth is Table 6.1 and the estimates are compared with it in '6.8'")
            records.append(ReproductionRecord(
                table="6.3", row=CASE_LABEL[case], quantity=q, ours=float(values[q]), thesis=thesis[q],
                unit=UNITS[q], note=(NOTE_ERROR if is_error else NOTE_ESTIMATE) + (" (quick size)" if quick else ""),
                extra=extra, not_comparable=other,
            ))
    return records


def nominal_loop(config: str = "payload") -> ModelReferenceControl:
    """The nominal MRC of §6.4.1 (Table 6.2) on the Table 6.1 parameters of `config`."""
    b0, a1, a0 = (float(v) for v in table_6_1_theta(config))
    return ModelReferenceControl(ModelReferenceParams.table_6_2(b0, a1, a0), FS)


def measured_error_map(loop: Any) -> control.StateSpace:
    """E_y(s) = 1 − T_y(s) from r to r − y_m (the measured displacement) of a closed loop."""
    sys = loop.system
    t_y = control.ss(sys[list(sys.output_labels).index("displacement"), list(sys.input_labels).index("r")])
    return control.ss(control.ss([], [], [], [[1.0]]) - t_y)


def figure_6_4(quick: bool = True) -> list[ReproductionRecord]:
    """Fig. 6.4: bandwidth of E(s) of the nominal design (case 1) of Table 6.1 = with payload).

    The MRC matches r → y_m (the measured, anti-aliased displacement) to W_m, whose E has its
    −3 dB crossing at 144 Hz ("approximately 150 Hz"); that is `ours`. On the analysis helper's
    r → w map of (3.53)–(3.55), T = W_m/W_a, and E crosses later (`extra`). Stage preset without
    the amplifier and sensor poles (§6.2); with them in `extra`."""
    records = []
    for config in CONFIGS:
        law = nominal_loop(config)
        plant = f"table_6_1_{config}"
        loop = close_loop(law, loop_plant(plant, include_instrumentation=False))
        bw_y = measures.bandwidth_hz(measured_error_map(loop))
        bw_w = measures.bandwidth_hz(loop.E)
        full = measures.loop_measures(law, loop_plant(plant))
        records.append(ReproductionRecord(
            table="6.4", row=f"MRC nominal, Table 6.1 {config.replace('_', ' ')}", quantity="bandwidth_hz",
            ours=bw_y, thesis=NOMINAL_BANDWIDTH_HZ if config == "payload" else None, unit="Hz",
            note="E from r to r - y_m; thesis: 'approximately 150 Hz' read from fig. 6.4",
            tolerance=0.1 if config == "payload" else None,
            cause="printed digits: 'approximately 150 Hz', a round number read off fig. 6.4 (to the nearest "
                  "10 Hz at best, 3.3 %, and the word 'approximately'): 10 %" if config == "payload" else "",
            extra={"bandwidth_r_to_w_hz": bw_w, "bandwidth_r_to_w_with_instrumentation_hz": full.bandwidth_hz,
                   "stable_with_instrumentation": float(full.stable), "peak_t_db": full.peak_t_db},
        ))
    return records


def figure_6_8_records(quick: bool = True) -> list[ReproductionRecord]:
    """Fig. 6.8: convergence from the wrong start, re-convergence after the payload goes on.

    Per phase: the end-of-phase estimates against Table 6.1 (the simulated stage's truth), with and
    without the amplifier pole, and the settling times of b₀, a₀. `extra` of the first record holds
    the 40 Hz traces (time, b0, a1, a0, payload_on_s, status) and θ₀."""
    run, no_pole = payload_run(quick), payload_run(quick, amplifier_pole=False)
    duration, t_on = sizes(quick)
    t_on = run.payload_on_s if run.payload_on_s is not None else t_on
    records = []
    phases = (("no_payload", 0.0, t_on), ("payload", t_on, duration))
    for config, start, end in phases:
        window = (start + 0.6 * (end - start), end)
        label = config.replace("_", " ")
        f0 = THESIS_TABLE_6_1[config]["f0_hz"]
        lag_amplifier, lag_probe = math.atan(f0 / 10e3), math.atan(f0 / 100e3)  # rad at the resonance
        a1_with, a1_without = (float(window_mean(this, *window)[1]) for this in (run, no_pole))
        # a₁'s bias grows with the unmodelled lag at the resonance: the amplifier's (4°) doubles a₁, so the
        # 100 kHz probe pole left in (a tenth of that lag) adds a tenth of that bias
        probe_bias = (a1_with - a1_without) * lag_probe / lag_amplifier
        for pole, this in (("", run), (", amplifier pole dropped", no_pole)):
            theta = window_mean(this, *window)
            for i, q in enumerate(("b0", "a1", "a0")):
                truth = THESIS_TABLE_6_1[config][q]
                sel = (this.time > window[0]) & (this.time <= window[1])
                trace = this.theta[sel, i]
                drift = abs(float(trace[-1] - trace[0])) / truth  # still settling across the window
                jitter = float(np.std(trace)) / truth
                tol, cause, other = None, "", ""
                if q == "a1" and not pole:
                    other = (f"biased by the stage's 10 kHz amplifier pole, which the regressor of (6.1) does not "
                             f"model (W_r W_a only): its lag at the resonance, atan({f0:g}/10000) = "
                             f"{math.degrees(lag_amplifier):.1f}°, reads as damping; with the pole dropped the same "
                             "run gives the record '…, amplifier pole dropped'")
                elif q == "a1":
                    tol = 0.02 + abs(probe_bias) / truth + drift + 3.0 * jitter
                    cause = (f"model mismatch: the 100 kHz probe pole stays in, {math.degrees(lag_probe):.2f}° of lag, "
                             f"a tenth of the amplifier's, so a tenth of its a1 bias: {probe_bias:.3g} 1/s "
                             f"({100 * probe_bias / truth:.2g} %, computed from the two runs); the estimate drifts "
                             f"{100 * drift:.2g} % across the window and fluctuates {100 * jitter:.2g} % RMS (3σ); "
                             "plus 2 %")
                else:
                    tol = 0.02 + drift + 3.0 * jitter
                    cause = (f"settling: the estimate still moves {100 * drift:.2g} % across the averaging window and "
                             f"fluctuates {100 * jitter:.2g} % RMS (3σ) (computed from the trace), plus 2 % for the "
                             "unmodelled amplifier/probe poles")
                records.append(ReproductionRecord(
                    table="6.8", row=f"estimate, {label}{pole}", quantity=q, ours=float(theta[i]),
                    thesis=truth, unit=UNITS[q],
                    note=(f"mean over {window[0]:.2f}–{window[1]:.2f} s vs Table 6.1 (the simulated stage's truth); "
                          "fig. 6.8 prints no numbers"), tolerance=tol, cause=cause, not_comparable=other,
                ))
        for i, q in ((0, "b0"), (2, "a0")):
            t_settle = settling_time(run, i, THESIS_TABLE_6_1[config][q], start, end)
            what = "from the wrong start θ₀" if config == "no_payload" else "after the payload went on"
            records.append(ReproductionRecord(
                table="6.8", row=f"settling, {label}", quantity=f"settling_time_{q}_s", ours=t_settle, thesis=None,
                unit="s", note=(f"{what}: first frame after which {q} stays within ±{100 * SETTLING_BAND:g} % of Table "
                                f"6.1 to {end:g} s (25 ms frames); NaN: not settled by then; the thesis states none"),
                extra={"start_s": start, "end_s": end}))
    records[0] = ReproductionRecord(**{**records[0].__dict__, "extra": {
        "time": run.time, "b0": run.theta[:, 0], "a1": run.theta[:, 1], "a0": run.theta[:, 2],
        "payload_on_s": run.payload_on_s, "status": run.status, "theta0": start_theta()}})
    return records


def figure_6_8(path: str | Path, quick: bool = True) -> Path:
    """Fig. 6.8: b0, a1, a0 estimates at 40 Hz while the payload is attached; Table 6.1 dashed. PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = payload_run(quick)
    duration, _ = sizes(quick)
    t_on = run.payload_on_s if run.payload_on_s is not None else duration
    fig, axes = plt.subplots(3, 1, figsize=(7.0, 7.0), sharex=True)
    labels = ("$b_0$ (µm s$^{-2}$ V$^{-1}$)", "$a_1$ (s$^{-1}$)", "$a_0$ (s$^{-2}$)")
    scale = (1 / UM, 1.0, 1.0)
    for i, ax in enumerate(axes):
        ax.plot(run.time, run.theta[:, i] * scale[i], lw=1.0, label="MRAC estimate")
        for config, (a, b) in (("no_payload", (0.0, t_on)), ("payload", (t_on, duration))):
            value = THESIS_TABLE_6_1[config][("b0", "a1", "a0")[i]] * scale[i]
            ax.plot([a, b], [value, value], "k--", lw=0.8)
        ax.axvline(t_on, color="0.6", lw=0.8)
        ax.set_ylabel(labels[i])
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("MRAC estimates, 50 Hz 3 µm triangle, payload attached (fig. 6.8); dashed: Table 6.1")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def table_6_3_markdown(quick: bool = True) -> str:
    """Table 6.3 side by side: ours / thesis."""
    lines = ["| case | quantity | ours | thesis | unit |", "|---|---|---|---|---|"]
    for rec in table_6_3(quick):
        th = "–" if rec.thesis is None else f"{rec.thesis:.3g}"
        lines.append(f"| {rec.row} | {rec.quantity} | {rec.ours:.3g} | {th} | {rec.unit} |")
    return "\n".join(lines)


TABLES: dict[str, Callable[[bool], list[ReproductionRecord]]] = {
    "6.3": table_6_3,
    "6.4": figure_6_4,
    "6.8": figure_6_8_records,
}
