"""Chapter 5 reproduced in simulation: online identification of (5.1) on the Table 5.1 stage.

Experiment (§5.4.2): the stage (preset `table_5_1_payload`, 10 kHz, W_r = W_a = 2nd-order
Butterworth at 1 kHz, 10 kHz amplifier, 100 kHz probe, DS1103 converters, sensor noise) is
driven in open loop by a 1 V PRBS with its power in 0–1 kHz, or by a 1 V smoothed 10 Hz
triangle (the modified triangle of §2.11, 1 % of it smoothed: TRIANGLE_LINEAR_FRACTION); the
payload is removed half-way (100 s of 200 s). The DAC is quantised to 16 bits without the ADC's
effective-bit noise (DAC_EFFECTIVE_BITS) and the recorded input is its code (`dac_output`):
issue 24 item 1 found these three to be what biased the triangle estimates (docs/triangle_identification.md).
The four adaptive laws (RLS (D.1), the integral adaptive law (D.2), the continuous EKF
(D.3.1) and the hybrid EKF (D.3.2)) run on the pre-filtered signals of fig. 5.4 with the
tunings of §5.4.3 (`nanopos_ident.offline`).

Validation (§5.5.1, Table 5.2): the mean of each estimate over Δt₁ = (75, 100) s and
Δt₂ = (175, 200) s parameterises (5.2); its response (through W_r W_a) to the recorded input
is compared with the measured displacement over the window (RMSE, nm). The "Tab. 5.1" column
uses the Table 5.1 values — in this simulation the true mode of the stage.

Expected differences: the simulated stage has exactly one mode, no hysteresis and no
disturbance when the payload comes off, so the PRBS RMSE (20–97 nm in the thesis, dominated
by the second mode and input-dependent parameters there) drops to the level set by the
unmodelled amplifier/sensor poles and noise; the triangle RMSE sits at the noise floor in both.
quick=True runs 20 s with the change at 10 s and windows scaled alike (7.5–10 s, 17.5–20 s).
"""
from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from nanopos_ident.laws.prefilters import DiscreteFilter, signal_chain_filter
from nanopos_ident.laws.regressor import theta_from_model
from nanopos_ident.offline import IdentResult, WindowFit, identify, window_fit
from nanopos_plant.models.presets import StagePreset, get_preset
from nanopos_plant.models.stage import SimulatedStage
from nanopos_plant.models.trajectories import FilteredPRBS, ModifiedTriangle, Trajectory
from nanopos_plant.reproduction import ReproductionRecord

FS = 10e3  # §5.2.2
NM = 1e-9
UM = 1e-6
METHODS = ("ekf", "rls", "hekf", "ial")  # Table 5.2 column order, then the IAL (not in the thesis)
METHOD_LABEL = {"ekf": "EKF", "rls": "RLS", "hekf": "HEKF", "ial": "IAL", "table_5_1": "Tab. 5.1"}
EXCITATIONS = ("prbs", "triangle")
EXCITATION_LABEL = {"prbs": "PRBS", "triangle": "Triangle-wave"}
CONFIGS = ("payload", "no_payload")
CONFIG_LABEL = {"payload": "with payload", "no_payload": "without payload"}

# Table 5.2: RMSE of simulated vs measured responses, nm
THESIS_TABLE_5_2: dict[tuple[str, str], dict[str, float]] = {
    ("payload", "prbs"): {"ekf": 20.2, "rls": 70.8, "hekf": 70.0, "table_5_1": 96.9},
    ("payload", "triangle"): {"ekf": 1.67, "rls": 1.66, "hekf": 1.65, "table_5_1": 1.92},
    ("no_payload", "prbs"): {"ekf": 29.7, "rls": 83.1, "hekf": 68.5, "table_5_1": 31.7},
    ("no_payload", "triangle"): {"ekf": 1.70, "rls": 1.72, "hekf": 1.70, "table_5_1": 2.44},
}
# Table 5.1 (SI): the parameters of the two configurations from frequency-response data
THESIS_TABLE_5_1: dict[str, dict[str, float]] = {
    "payload": {"b0": 0.808e6 * UM, "a0": 7.06e6, "a1": 77.6, "f0_hz": 423.0, "damping": 0.0146,
                "dc_gain": 0.114 * UM},
    "no_payload": {"b0": 1.07e6 * UM, "a0": 9.21e6, "a1": 86.8, "f0_hz": 483.0, "damping": 0.0143,
                   "dc_gain": 0.116 * UM},
}
NOISE_RMS_THESIS_NM = 1.26  # §5.2 caption of Table 5.2
# source: assumed, not in the thesis: §5.4.2 says only "a smoothed triangle-wave". §2.4.1's 10 % smoothing
# (chapter 2's feed-forward experiments) makes each corner a 5 ms polynomial that cuts the 410–490 Hz
# harmonics, the triangle's only excitation of the resonance, to 1/10 of the triangle's (0.03–0.04 mV of
# 1 V), below the converters' noise there (issue 24 item 1, `resonance_harmonics`). 1 % (0.5 ms, five
# samples) keeps those harmonics within 10 % of the unsmoothed triangle's and still rounds the corners.
TRIANGLE_LINEAR_FRACTION = 0.99
# source: assumed, not in the thesis: §4.5.1's 13–15 effective bits are the ADC's (its SNR sets the sensor
# channel's noise floor); no DAC noise is stated. The stage preset gives the DAC the ADC's 15 bits, i.e.
# white noise of 3.5 mV RMS at the actuator (20 V/V) that the regressor, built from the command, cannot see;
# at the triangle's 1 V it drives the resonance harder than the triangle does and biases every law (RLS and
# the IAL drive a1 to −40…−50 %, the EKFs' b0 −4 %; `triangle_information` computes the Cramér–Rao bound
# with it). The chapter-5 stage keeps the DAC's 16-bit quantisation only.
DAC_EFFECTIVE_BITS: float | None = None

NOTE_RMSE = (
    "simulation: one-mode stage without hysteresis or payload-removal disturbance; the thesis' PRBS RMSE "
    "is dominated by unmodelled modes, so only the triangle rows are comparable in size"
)
NOTE_PARAM = "estimate mean over the evaluation window vs Table 5.1 (the simulated stage's true mode)"
# Tolerances of the estimates against the simulated truth (issue 24 item 1's targets): the one-mode
# regressor omits the stage's 10 kHz amplifier and 100 kHz probe poles, whose lag at the resonance
# (≤ 2.8°) biases the damping term most, the gain a little, the resonance least
TOL_PARAM = {"b0": 0.02, "a0": 0.02, "f0_hz": 0.02, "dc_gain": 0.02, "a1": 0.15, "damping": 0.15}
CAUSE_PARAM = ("model mismatch: the one-mode regressor omits the stage's 10 kHz amplifier and 100 kHz probe "
               "poles (lag ≤ {lag:.1f}° at the resonance, read as damping): 2 % on b0, a0, f0 and the DC gain, "
               "15 % on a1 and ζ, whose parameter sensitivity is small (§5.3)")
NOTE_QUICK_TRIANGLE = (
    "; quick run: Δt₁ and Δt₂ start 7.5 s after the start and after the payload change, before RLS (κ_f = 0.25 1/s) "
    "and the EKFs' a1 (Q₁'s 5e-2) have settled; the full-size run (75 s) meets the 2 %/15 % targets")
NOT_COMPARABLE_PRBS = (
    "model mismatch: the thesis' PRBS RMSE (20–97 nm) is dominated by the real stage's second mode and "
    "input-dependent parameters, which the one-mode simulated stage does not have")


@dataclass(frozen=True)
class ExperimentRecord:
    """One simulated open-loop experiment (§5.4.2)."""

    excitation: str
    time: NDArray[np.float64]  # s
    u_command: NDArray[np.float64]  # V, u_a scale, sent to the DAC
    displacement: NDArray[np.float64]  # measured y_m, m
    true_displacement: NDArray[np.float64]  # w, m
    payload_off_s: float
    windows: tuple[tuple[float, float], tuple[float, float]]  # Δt₁ (payload), Δt₂ (no payload)


@dataclass(frozen=True)
class Chapter5Run:
    """All results of the chapter-5 reproduction at one size."""

    quick: bool
    experiments: dict[str, ExperimentRecord]
    results: dict[tuple[str, str], IdentResult]  # (excitation, method)
    reference_fits: dict[tuple[str, str], WindowFit]  # (excitation, config): Table 5.1 values


def sizes(quick: bool) -> tuple[float, float]:
    """(duration_s, payload_off_s): 200 s / 100 s (§5.4.2), or 20 s / 10 s when quick."""
    return (20.0, 10.0) if quick else (200.0, 100.0)


def excitation_trajectory(excitation: str, sample_rate_hz: float = FS,
                          linear_fraction: float | None = None) -> Trajectory:
    """§5.4.2: PRBS with power in 0–1 kHz, or a smoothed 10 Hz triangle, both 1 V.

    The trajectory's value is used directly as the open-loop command u (V, u_a scale);
    `linear_fraction` overrides TRIANGLE_LINEAR_FRACTION."""
    if excitation == "prbs":
        return FilteredPRBS.broadband(1.0, sample_rate_hz, bandwidth_hz=1e3)
    if excitation == "triangle":
        lin = TRIANGLE_LINEAR_FRACTION if linear_fraction is None else float(linear_fraction)
        return ModifiedTriangle(1.0, 10.0, sample_rate_hz, linear_fraction=lin)
    raise ValueError(f"excitation must be one of {EXCITATIONS}, got {excitation!r}")


def stage_preset(dac_effective_bits: float | None = DAC_EFFECTIVE_BITS) -> StagePreset:
    """The Table 5.1 stage with the payload on, its DAC given `dac_effective_bits` (None: the
    16-bit quantisation alone; see DAC_EFFECTIVE_BITS)."""
    preset = get_preset("table_5_1_payload")
    chain = preset.config.chain
    chain = replace(chain, dac=replace(chain.dac, effective_bits=dac_effective_bits))
    return replace(preset, config=replace(preset.config, chain=chain).validated())


def dac_output(u: NDArray[np.float64], preset: StagePreset) -> NDArray[np.float64]:
    """u (V, u_a scale) as the preset's DAC writes it: u / amplifier gain rounded to the DAC's code
    (the stage's Converter rounding, without its noise), times the gain again."""
    chain = preset.config.chain
    gain, lsb = chain.amplifier.gain, chain.dac.lsb
    return np.floor(np.asarray(u, dtype=float) / gain / lsb + 0.5) * lsb * gain


def simulate_experiment(excitation: str, quick: bool = True, seed: int = 0,
                        dac_effective_bits: float | None = DAC_EFFECTIVE_BITS,
                        duration_s: float | None = None, linear_fraction: float | None = None,
                        record_dac_output: bool = True) -> ExperimentRecord:
    """Open-loop run of the Table 5.1 stage with the payload removed half-way (§5.4.2).

    The recorded input is the command as the DAC writes it (rounded to its 16-bit code, back at
    the u_a scale) when `record_dac_output`: the code is what the controller sends, so it is known
    exactly, and the 6 mV steps (at 20 V/V) of the rounding are, beside the 1 V triangle's 0.6 mV
    of resonance harmonics, an input the laws would otherwise not see (the EKFs' b0 −2.5 %).
    `duration_s` shortens the run (payload removed half-way still); `dac_effective_bits` as
    `stage_preset`; `linear_fraction` as `excitation_trajectory`."""
    duration, t_off = sizes(quick)
    if duration_s is not None:
        if not duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {duration_s}")
        duration, t_off = float(duration_s), 0.5 * float(duration_s)
    n = int(round(duration * FS))
    k_off = int(round(t_off * FS))
    u = excitation_trajectory(excitation, linear_fraction=linear_fraction).frame(0, n)[0].astype(float)
    preset = stage_preset(dac_effective_bits)
    if record_dac_output:
        u = dac_output(u, preset)
    stage = SimulatedStage(preset, sample_rate_hz=FS, seed=seed)
    y = np.empty(n)
    w = np.empty(n)
    for k in range(n):
        if k == k_off:
            stage.set_payload(False)  # §5.4.2: payload removed while running
        sample = stage.measure()
        y[k] = sample.displacement
        w[k] = sample.true_displacement
        stage.advance(float(u[k]))
    t = np.arange(n) / FS
    half = duration / 2
    windows = ((0.75 * half, half), (half + 0.75 * half, duration))  # (75, 100) s, (175, 200) s
    return ExperimentRecord(excitation, t, u, y, w, t_off, windows)


def _identify(rec: ExperimentRecord, method: str) -> IdentResult:
    return identify(rec.time, rec.u_command, rec.displacement, method=method, sample_rate_hz=FS,
                    excitation=rec.excitation, evaluation_windows=list(rec.windows))


def run(quick: bool = True) -> Chapter5Run:
    """Simulate both experiments and run every method on each (cached per size)."""
    return _run(bool(quick))


@functools.lru_cache(maxsize=2)
def _run(quick: bool) -> Chapter5Run:
    experiments = {exc: simulate_experiment(exc, quick) for exc in EXCITATIONS}
    results = {(exc, m): _identify(experiments[exc], m) for exc in EXCITATIONS for m in METHODS}
    chain = signal_chain_filter(1e3)
    ref: dict[tuple[str, str], WindowFit] = {}
    for exc, rec in experiments.items():
        for cfg, window in zip(CONFIGS, rec.windows, strict=True):
            p = THESIS_TABLE_5_1[cfg]
            theta = np.array([p["b0"], p["a1"], p["a0"]])
            trace = np.tile(theta, (len(rec.time), 1))
            ref[(exc, cfg)] = window_fit(rec.time, rec.u_command, rec.displacement, trace, window, FS, chain)
    return Chapter5Run(quick, experiments, results, ref)


def table_5_2(quick: bool = True) -> list[ReproductionRecord]:
    """Table 5.2: RMSE (nm) of the model response with the mean estimates vs the measurement."""
    r = run(quick)
    records: list[ReproductionRecord] = []
    for (cfg, exc), thesis_row in THESIS_TABLE_5_2.items():
        row = f"{EXCITATION_LABEL[exc]}, {CONFIG_LABEL[cfg]}"
        w_index = CONFIGS.index(cfg)
        for method in (*METHODS, "table_5_1"):
            if method == "table_5_1":
                fit = r.reference_fits[(exc, cfg)]
            else:
                fit = r.results[(exc, method)].windows[w_index]
            thesis = thesis_row.get(method)
            tol, cause, other = None, "", ""
            if exc == "prbs":
                other = NOT_COMPARABLE_PRBS
            elif thesis is not None:
                # noise floor: the thesis' RMSE is its 1.26 nm noise ⊕ its model error; ours cannot go below
                # our own floor, the fit with the true parameters (noise and the unmodelled poles)
                floor = r.reference_fits[(exc, cfg)].rmse_m / NM
                tol = 1.0 - floor / thesis + 0.02
                cause = (f"noise floor: ours sits at the simulated floor {floor:.3g} nm (the true parameters' fit), "
                         f"the thesis' {thesis:g} nm is its {NOISE_RMS_THESIS_NM:g} nm noise plus its model error, "
                         f"so ours may lie up to 1 − {floor:.3g}/{thesis:g} below, plus 2 % for the window")
            records.append(ReproductionRecord(
                table="5.2", row=row, quantity=f"rmse_{method}", ours=fit.rmse_m / NM,
                thesis=thesis, unit="nm",
                note=NOTE_RMSE + ("; IAL not in the thesis" if method == "ial" else "")
                + ("; quick run: 20 s" if quick else "")
                + (NOTE_QUICK_TRIANGLE if quick and exc == "triangle" and method in ("ekf", "hekf") else ""),
                extra={"window_s": (fit.start_s, fit.stop_s), "measured_rms_nm": fit.measured_rms_m / NM},
                tolerance=tol, cause=cause, not_comparable=other,
            ))
    return records


def table_5_1_estimates(quick: bool = True) -> list[ReproductionRecord]:
    """Mean estimates over Δt₁, Δt₂ (figs. 5.6–5.7) beside Table 5.1, per excitation and method."""
    r = run(quick)
    records: list[ReproductionRecord] = []
    for exc in EXCITATIONS:
        for method in METHODS:
            res = r.results[(exc, method)]
            for cfg, fit in zip(CONFIGS, res.windows, strict=True):
                est = fit.estimate
                values = {"b0": est.b0, "a1": est.a1, "a0": est.a0, "f0_hz": est.f0_hz,
                          "damping": est.damping, "dc_gain": est.dc_gain}
                units = {"b0": "m/(s²V)", "a1": "1/s", "a0": "1/s²", "f0_hz": "Hz", "damping": "",
                         "dc_gain": "m/V"}
                lag = math.degrees(math.atan(THESIS_TABLE_5_1[cfg]["f0_hz"] / 10e3)
                                   + math.atan(THESIS_TABLE_5_1[cfg]["f0_hz"] / 100e3))
                crb = dict(zip(("b0", "a1", "a0"), _triangle_crb(cfg), strict=True)) if exc == "triangle" else {}
                for q, v in values.items():
                    truth = THESIS_TABLE_5_1[cfg][q]
                    extra: dict[str, object] = {"error_vs_truth": float(v) / truth - 1.0}
                    if q in crb:
                        extra["cramer_rao_rel_std"] = crb[q]  # one window, `triangle_information`
                    records.append(ReproductionRecord(
                        table="5.1", row=f"{METHOD_LABEL[method]}, {EXCITATION_LABEL[exc]}, {CONFIG_LABEL[cfg]}",
                        quantity=q, ours=float(v), thesis=truth, unit=units[q],
                        note=NOTE_PARAM + (f"; status {res.status.level}" if not res.status.ok else "")
                        + (NOTE_QUICK_TRIANGLE if quick and exc == "triangle" else ""),
                        tolerance=TOL_PARAM[q], cause=CAUSE_PARAM.format(lag=lag), extra=extra,
                    ))
    return records


@functools.lru_cache(maxsize=4)
def _triangle_crb(config: str) -> tuple[float, float, float]:
    b0, a1, a0 = (float(v) for v in triangle_information(config))
    return b0, a1, a0


def true_theta(config: str) -> NDArray[np.float64]:
    """θ of the stage preset's mode for `config` ("payload" | "no_payload")."""
    from nanopos_plant.models.presets import get_preset

    mode = get_preset(f"table_5_1_{config}").model.modes[0]
    return theta_from_model(mode.gain, mode.damping, mode.natural_frequency)


def resonance_harmonics(linear_fraction: float, band_hz: tuple[float, float] = (400.0, 500.0)) -> float:
    """RMS (V) of the 1 V, 10 Hz modified triangle's harmonics inside `band_hz` (both resonances,
    423 and 483 Hz): the part of the excitation that carries the information on a1 and a0/b0."""
    tri = ModifiedTriangle(1.0, 10.0, FS, linear_fraction=linear_fraction)
    n = int(round(FS / 10.0))  # one period
    spectrum = np.fft.rfft(tri.frame(0, n)[0].astype(float)) / n
    f = np.fft.rfftfreq(n, 1.0 / FS)
    inside = (f >= band_hz[0]) & (f <= band_hz[1])
    return float(np.sqrt(2.0 * np.sum(np.abs(spectrum[inside]) ** 2)))


def triangle_information(config: str, dac_effective_bits: float | None = DAC_EFFECTIVE_BITS,
                         linear_fraction: float | None = None, window_s: float = 25.0) -> NDArray[np.float64]:
    """Cramér–Rao bound on (b0, a1, a0) from one evaluation window of the triangle experiment,
    as relative standard deviations.

    Output-error Fisher information of y_m = W_r W_a G_w(θ) u + v over `window_s` (Δt₁ is 25 s),
    evaluated in the frequency domain, F = (1/N) Σ_k Re(S_k S_kᴴ)/Φ_v(ω_k), S_k the DFT of the
    relative sensitivities θ_i ∂y/∂θ_i. Φ_v: the ADC's effective-bit noise and the probe's noise
    through W_a (white at the samples), plus the DAC's noise (its effective bits when given, else its
    quantisation, taken as white) through the amplifier, W_r, G_w and W_a. A lower bound on the
    spread of any unbiased estimate's window mean; it ignores the unmodelled amplifier/probe poles."""
    preset = stage_preset(dac_effective_bits)
    chain_cfg = preset.config.chain
    b0, a1, a0 = true_theta(config)
    lin = TRIANGLE_LINEAR_FRACTION if linear_fraction is None else float(linear_fraction)
    n_warm = int(round(0.5 * FS))
    n = int(round(window_s * FS))
    u = ModifiedTriangle(1.0, 10.0, FS, linear_fraction=lin).frame(0, n + n_warm)[0].astype(float)
    chain = signal_chain_filter(chain_cfg.anti_aliasing.cutoff_hz, chain_cfg.anti_aliasing.order)
    import control

    den = [1.0, a1, a0]
    den2 = np.polymul(den, den)
    partials = (control.tf([1.0], den), control.tf([-b0, 0.0], den2), control.tf([-b0], den2))  # ∂G/∂θ
    sens = np.column_stack([DiscreteFilter(chain * g, FS, "zoh").filter(u)[n_warm:, 0] for g in partials])
    sens *= np.array([b0, a1, a0])
    # white measurement noise per sample: the ADC's effective lsb, the probe's density over W_a's
    # noise bandwidth (1.11 f_c for a 2nd-order Butterworth)
    adc, sensor = chain_cfg.adc, chain_cfg.sensor
    var_adc = adc.effective_lsb**2 / 12.0 / sensor.gain**2
    order = chain_cfg.anti_aliasing.order
    enbw = chain_cfg.anti_aliasing.cutoff_hz * (math.pi / (2 * order)) / math.sin(math.pi / (2 * order))
    var_meas = var_adc + sensor.noise_density**2 * enbw
    dac = chain_cfg.dac
    var_dac = (dac.effective_lsb**2 / 12.0) * chain_cfg.amplifier.gain**2  # at the actuator (u_a scale)
    omega = 2 * math.pi * np.fft.fftfreq(n, 1.0 / FS)
    plant = control.sample_system(chain * control.tf([b0], den), 1.0 / FS, method="zoh")
    h = np.asarray(plant(np.exp(1j * omega / FS))).ravel()
    phi_v = var_meas + np.abs(h) ** 2 * var_dac
    s_k = np.fft.fft(sens, axis=0)
    fisher = np.real(s_k.T @ np.conj(s_k / phi_v[:, None])) / n
    return np.sqrt(np.diag(np.linalg.inv(fisher)))


def figure_estimates(excitation: str, path: str | Path, quick: bool = True) -> Path:
    """Figs. 5.6 (triangle) / 5.7 (PRBS): b₀, a₁, a₀ traces of every method, down-sampled to
    1 Hz (10 Hz when quick), with Table 5.1's values dashed. Writes a PNG; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = run(quick)
    rate = 10.0 if quick else 1.0
    fig, axes = plt.subplots(3, 1, figsize=(7.0, 7.5), sharex=True)
    labels = ("$b_0$ (µm s$^{-2}$ V$^{-1}$)", "$a_1$ (s$^{-1}$)", "$a_0$ (s$^{-2}$)")
    scale = np.array([1 / UM, 1.0, 1.0])
    for method in METHODS:
        t, th = r.results[(excitation, method)].decimated(rate)
        for i, ax in enumerate(axes):
            ax.plot(t, th[:, i] * scale[i], label=METHOD_LABEL[method], lw=1.0)
    t_off = r.experiments[excitation].payload_off_s
    t_end = float(r.experiments[excitation].time[-1])
    for i, ax in enumerate(axes):
        for cfg, (a, b) in zip(CONFIGS, ((0.0, t_off), (t_off, t_end)), strict=True):
            p = THESIS_TABLE_5_1[cfg]
            ax.plot([a, b], [[p["b0"], p["a1"], p["a0"]][i] * scale[i]] * 2, "k--", lw=0.8)
        ax.set_ylabel(labels[i])
        ax.grid(True, alpha=0.3)
    axes[0].legend(ncol=4, fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"Parameter estimates, {EXCITATION_LABEL[excitation]} excitation "
                 f"(fig. {'5.6' if excitation == 'triangle' else '5.7'}); dashed: Table 5.1")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def rmse_table_markdown(quick: bool = True) -> str:
    """Table 5.2 side by side: ours / thesis, nm."""
    recs = table_5_2(quick)
    cols = (*METHODS, "table_5_1")
    lines = ["| | " + " | ".join(METHOD_LABEL[c] for c in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    rows: dict[str, dict[str, ReproductionRecord]] = {}
    for rec in recs:
        rows.setdefault(rec.row, {})[rec.quantity.removeprefix("rmse_")] = rec
    for row, by_method in rows.items():
        cells = []
        for c in cols:
            rec = by_method[c]
            th = "–" if rec.thesis is None else f"{rec.thesis:.3g}"
            cells.append(f"{rec.ours:.3g} / {th}")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


TABLES: dict[str, Callable[[bool], list[ReproductionRecord]]] = {
    "5.2": table_5_2,
    "5.1": table_5_1_estimates,
}

