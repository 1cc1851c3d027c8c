"""Chapter 3 in the time domain: the 80 Hz, 1 µm triangle of §3.5 for the six schemes (the RMSE
and ME columns of Table 3.8) and the PI² anti-windup cases of fig. 3.21 — simulated on the loop
kernel (`ClosedLoop`) with the thesis' parameters.

Table 3.8 runs use the full Table 3.1 stage: Coleman–Hodgdon hysteresis (the 5 µm / 5 Hz row of
Table 2.1 moved onto this stage, `ColemanHodgdonParams.on_stage`), 7.9 pm/√Hz sensor noise,
16-bit DAC/ADC quantisation and both Butterworth filters, at 100 kHz. The error is r − w (the
thesis measured w on a separate 35 kHz channel) over whole periods after the start-up transient.

Fig. 3.21 is a simulation in the thesis too (§3.6): the §3.2 model, a 10 Hz 1 µm triangle,
PI² (k_p = 1 V/µm, k_i = 6.68e4, k_ii = 8.0e7, β_c = 1, μ = 1) with the DI filters, and either the
input limited to [−25, 100] V or the sensor limited to [−10, 0.9] µm; with the conditional
integrator and without (a plain linear PI² of the same gains).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nanopos_control.laws.pi_squared import PISquared, PISquaredParams
from nanopos_control.reproductions.chapter3 import thesis_law
from nanopos_plant.loop import ClosedLoop
from nanopos_plant.models.hysteresis import ColemanHodgdon, table_2_1_params
from nanopos_plant.models.presets import get_preset
from nanopos_plant.models.samples import ReferenceSample, StageSample
from nanopos_plant.models.stage import SimulatedStage
from nanopos_plant.models.trajectories import ModifiedTriangle
from nanopos_plant.reproduction import ReproductionRecord

UM = 1e-6
FS = 100e3
ROWS = ("PPF", "IRC", "IFF", "PSD", "DI", "MRC")
# Table 3.8, last two columns (µm)
THESIS_RMSE_ME = {"PPF": (0.194, 0.231), "IRC": (0.173, 0.213), "IFF": (0.123, 0.146), "PSD": (0.178, 0.218),
                  "DI": (0.197, 0.235), "MRC": (0.108, 0.159)}
NOTE_TRACKING = (
    "simulated: Table 3.1 stage + Table 2.1 (5 µm, 5 Hz) hysteresis moved onto it, noise, quantisation, "
    "filters, no computational delay (the delayed run is the record '…, 1-sample delay')")
NOT_COMPARABLE_TRACKING = (
    "model mismatch with the real stage that no number bounds: the thesis measured the real stage, whose "
    "unmodelled modes, its own hysteresis and creep (here a Table 2.1 row moved onto the Table 3.1 stage) and DAC "
    "artefacts the model lacks; ours come out 0.5–0.9× the measured errors. Only the ranking is compared "
    "(test: IFF and MRC best, as §3.5.2)")


@dataclass(frozen=True)
class TrackingRun:
    """One scheme's steady-state tracking of the §3.5 triangle."""

    row: str
    rmse_m: float
    max_error_m: float
    t: np.ndarray
    reference: np.ndarray
    displacement: np.ndarray


# source: assumed, not in the thesis — the Table 3.1 stage's hysteresis is not identified in ch. 3; the
# 5.0 µm @ 5.0 Hz row of Table 2.1 (the same kind of actuator) is moved onto it by `on_stage`
TRACKING_HYSTERESIS_SET = "5um_5hz"


def full_stage(seed: int = 1) -> SimulatedStage:
    """The Table 3.1 stage with hysteresis, noise and quantisation (the preset's chain)."""
    preset = get_preset("table_3_1")
    stage = SimulatedStage(preset, sample_rate_hz=FS, seed=seed)
    hysteresis = table_2_1_params(TRACKING_HYSTERESIS_SET).on_stage(preset.model.dc_gain())
    stage.set_input_nonlinearities([ColemanHodgdon(hysteresis)])
    return stage


def triangle(frequency_hz: float = 80.0, amplitude_m: float = 1.0 * UM) -> ModifiedTriangle:
    return ModifiedTriangle(amplitude_m, frequency_hz, FS,
                            linear_fraction=0.9, derivatives=2)


def track(row: str, periods: int, settle_periods: int, seed: int = 1, computational_delay: int = 0) -> TrackingRun:
    """Run scheme `row` with the thesis' parameters on the full stage; metrics over the last
    `periods - settle_periods` whole periods. `computational_delay=1`: the DAC gets u_{k-1} (one
    sample of computation time, 10 µs at 100 kHz; the thesis states no I/O latency)."""
    law = thesis_law(row)
    loop = ClosedLoop(full_stage(seed), triangle(), feedforward=[], feedback=[law], frame_size=1000,
                      computational_delay=computational_delay)
    n_period = int(round(FS / 80.0))
    record = loop.run(periods * n_period)
    start = settle_periods * n_period
    error = record.r[start:] - record.true_displacement[start:]
    return TrackingRun(row, float(np.sqrt(np.mean(error**2))), float(np.max(np.abs(error))),
                       record.t[start:], record.r[start:], record.true_displacement[start:])


def table_3_8_tracking(quick: bool = True) -> list[ReproductionRecord]:
    """RMSE and ME of the six schemes (Table 3.8, last two columns)."""
    periods, settle = (8, 4) if quick else (40, 20)
    records = []
    for row in ROWS:
        run = track(row, periods, settle)
        delayed = track(row, periods, settle, computational_delay=1)
        rmse_thesis, me_thesis = THESIS_RMSE_ME[row]
        note = NOTE_TRACKING + (f"; quick: {periods - settle} periods after {settle}" if quick else "")
        extra = {"periods": periods, "settle_periods": settle}
        records.append(ReproductionRecord("3.8", row, "rmse_m", run.rmse_m, rmse_thesis * UM, "m", note,
                                          extra=extra, not_comparable=NOT_COMPARABLE_TRACKING))
        records.append(ReproductionRecord("3.8", row, "max_error_m", run.max_error_m, me_thesis * UM, "m", note,
                                          extra=extra, not_comparable=NOT_COMPARABLE_TRACKING))
        for quantity, value, undelayed in (("rmse_m", delayed.rmse_m, run.rmse_m),
                                           ("max_error_m", delayed.max_error_m, run.max_error_m)):
            records.append(ReproductionRecord(
                "3.8", f"{row}, 1-sample delay", quantity, value, None, "m",
                f"the same run with one sample of computational delay (ClosedLoop computational_delay=1, the "
                f"stage node's `computational_delay`): {100 * (value / undelayed - 1):+.1f} % against no delay",
                extra={**extra, "without_delay": undelayed, "relative_change": value / undelayed - 1},
                not_comparable="the thesis states no I/O latency; this is the effect of one sample of it"))
    return records


# -- fig. 3.21: PI² anti-windup -------------------------------------------------------------------

class InputLimited:
    """A feedback law whose command is clipped to [low, high] V before the stage (input saturation)."""

    def __init__(self, law: Any, low_v: float, high_v: float) -> None:
        self.law, self.low, self.high = law, float(low_v), float(high_v)
        self.sample_rate_hz = law.sample_rate_hz
        self.measurement_channels = law.measurement_channels

    def reset(self) -> None:
        self.law.reset()

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
        return min(max(self.law.step(reference, measurement), self.low), self.high)


class SensorLimited:
    """A feedback law that sees the displacement clipped to [low, high] m (sensor saturation)."""

    def __init__(self, law: Any, low_m: float, high_m: float) -> None:
        self.law, self.low, self.high = law, float(low_m), float(high_m)
        self.sample_rate_hz = law.sample_rate_hz
        self.measurement_channels = law.measurement_channels

    def reset(self) -> None:
        self.law.reset()

    def step(self, reference: ReferenceSample, measurement: StageSample) -> float:
        clipped = min(max(measurement.displacement, self.low), self.high)
        seen = StageSample(clipped, measurement.force_voltage, measurement.charge, measurement.shunt_voltage,
                           measurement.applied_voltage, measurement.true_displacement)
        return self.law.step(reference, seen)


def pi2_params(anti_windup: bool) -> PISquaredParams:
    """§3.6 gains; without anti-windup β_c = μ = 1e9 V keeps sat() linear: the plain PI² (3.63)."""
    preset = get_preset("table_3_1")
    limit = 1.0 if anti_windup else 1e9
    return PISquaredParams(proportional_gain=1.0 / UM, integral_gain=6.68e4 / UM, double_integral_gain=8.0e7 / UM,
                           feedback_limit_v=limit, threshold=limit,
                           feedforward_gain=1.0 / preset.model.dc_gain()).validated()


def anti_windup_run(case: str, anti_windup: bool, periods: int = 2) -> dict[str, np.ndarray]:
    """One trace of fig. 3.21: case 'input' ([−25, 100] V) or 'sensor' ([−10, 0.9] µm)."""
    preset = get_preset("table_3_1")
    stage = SimulatedStage(preset, sample_rate_hz=FS, seed=0)
    stage.apply_requirements({"filter_cutoff_hz": 2150.0, "filter_order": 2})  # the DI filters (Table 3.6)
    stage.set_sensor_noise_density(0.0)
    law = PISquared(pi2_params(anti_windup), FS)
    limited: Any = InputLimited(law, -25.0, 100.0) if case == "input" else SensorLimited(law, -10.0 * UM, 0.9 * UM)
    reference = ModifiedTriangle(1.0 * UM, 10.0, FS, linear_fraction=0.9,
                                 derivatives=2)
    loop = ClosedLoop(stage, reference, feedforward=[], feedback=[limited], frame_size=1000)
    record = loop.run(int(periods * FS / 10.0))
    return {"t": record.t, "r": record.r, "w": record.true_displacement, "u": record.u}


def _post_limit_overshoot(run: dict[str, np.ndarray], case: str) -> float:
    """Largest |r − w| outside the samples where the limit is active — the windup transient."""
    error = run["r"] - run["w"]
    if case == "input":
        free = (run["u"] > -25.0 + 1e-9) & (run["u"] < 100.0 - 1e-9)
    else:
        free = run["w"] < 0.9 * UM
    free &= run["t"] >= 0.1 * run["t"][-1]
    return float(np.max(np.abs(error[free]))) if np.any(free) else math.nan


def figure_3_21(quick: bool = True) -> list[ReproductionRecord]:
    """Windup transients with and without the conditional integrator (no numbers in the thesis)."""
    periods = 2 if quick else 4
    records = []
    for case in ("input", "sensor"):
        overshoot = {aw: _post_limit_overshoot(anti_windup_run(case, aw, periods), case) for aw in (True, False)}
        for aw, value in overshoot.items():
            records.append(ReproductionRecord(
                "fig3.21", f"{case} limit, {'with' if aw else 'without'} anti-windup", "max_error_unsaturated_m",
                value, None, "m",
                "largest |r − w| while the limit is not active (the windup transient); the thesis shows "
                "the traces only", None, {"ratio_without_to_with": overshoot[False] / overshoot[True]}))
    return records


def plot_figure_3_21(path: str | Path, quick: bool = True) -> Path:
    """The four traces of fig. 3.21 as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for ax, case in zip(axes, ("input", "sensor"), strict=True):
        for aw, style in ((False, "r-"), (True, "b-")):
            run = anti_windup_run(case, aw, 2 if quick else 4)
            ax.plot(run["t"], run["w"] / UM, style, lw=1, label=f"{'with' if aw else 'without'} anti-windup")
        ax.plot(run["t"], run["r"] / UM, "k--", lw=0.8, label="reference")
        ax.set_ylabel("w [µm]")
        ax.set_title("input limited to [−25, 100] V" if case == "input" else "sensor limited to [−10, 0.9] µm")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


TABLES = {"3.8-tracking": table_3_8_tracking, "fig3.21": figure_3_21}
