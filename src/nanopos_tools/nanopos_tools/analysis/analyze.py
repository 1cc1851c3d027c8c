"""`analyze_bag` and `compare_bags`: metrics (JSON-ready dict), PNG figures and an HTML report."""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nanopos_tools.analysis import figures, metrics, report, verdict
from nanopos_tools.analysis.metrics import FrequencyResponse
from nanopos_tools.analysis.run import RunData, load_run
from nanopos_tools.bags import Progress, TopicData


@dataclass
class AnalysisResult:
    """What `analyze_bag` found: `metrics` (the JSON document), the run's arrays, written files."""

    run: RunData
    metrics: dict[str, Any]
    figures: dict[str, Path] = field(default_factory=dict)
    report_path: Path | None = None
    json_path: Path | None = None
    spectrum: tuple[np.ndarray, np.ndarray] | None = None
    response: FrequencyResponse | None = None
    designed: Any = None  # analysis.designed.DesignedLoop, when the run's law is known


def default_skip_s(duration_s: float, fundamental_hz: float | None) -> float:
    """The transient skipped when no --skip-s is given: a quarter of the run, at least two periods
    of a periodic reference, at most half the run."""
    skip = 0.25 * duration_s
    if fundamental_hz:
        skip = max(skip, 2.0 / fundamental_hz)
    return float(min(skip, 0.5 * duration_s))


def json_safe(value: Any) -> Any:
    """NaN/inf → None, numpy scalars → Python, for strict JSON."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items() if not str(k).startswith("_")}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, Path):
        return str(value)
    return value


def run_limits(run: RunData, limit_v: float | None = None) -> verdict.RunLimits:
    """The limits the run used: from its parameter file (see `verdict.find_parameters`) and its
    `saturate` stage events; `limit_v` (the user's --limit-v) replaces the amplifier limit."""
    stage = verdict.stage_parameters(run.parameters) if run.parameters is not None else None
    if stage is not None:
        limits = verdict.limits_from_parameters(stage, run.parameters_source, run.events)
    else:
        limits = verdict.RunLimits(command_limits=verdict.command_limits_from_events(run.events),
                                   source=run.parameters_source or "no parameter file")
    if limit_v is not None:
        limits = dataclasses.replace(limits, amplifier_limit_v=float(limit_v), source="--limit-v",
                                     stage_range_m=None if limits.stage_range_m is None or not limits.amplifier_limit_v
                                     else limits.stage_range_m * float(limit_v) / limits.amplifier_limit_v)
    return limits


def _loop_parameter(run: RunData, name: str) -> Any:
    """A parameter of the loop (or, in the distributed mode, the stage) from the run's file."""
    if not isinstance(run.parameters, dict):
        return None
    for node in ("loop", "stage"):
        for key, value in run.parameters.items():
            if str(key).rstrip("/").endswith(node) and isinstance(value, dict):
                found = (value.get("ros__parameters") or {}).get(name)
                if found not in (None, 0, 0.0):
                    return found
    return None


def expected_samples(run: RunData) -> int | None:
    """Samples the run was to step: its duration_s (loop or stage parameter) at fs, whole frames."""
    duration = _loop_parameter(run, "duration_s")
    if not isinstance(duration, (int, float)) or isinstance(duration, bool) or duration <= 0:
        return None
    frame = verdict.frame_size_of(run.data) or 1
    return int(math.floor(round(float(duration) * run.sample_rate_hz) / frame)) * frame


def scheduled_event_names(run: RunData, total_samples: int) -> list[str]:
    """The stage events the run's `scheduled_events` parameter asked for inside the run."""
    stage = verdict.stage_parameters(run.parameters) if run.parameters is not None else None
    names = []
    for entry in (stage or {}).get("scheduled_events", []) or []:
        parts = str(entry).split(":")
        if len(parts) < 2 or not parts[1]:
            continue
        try:
            at = float(parts[0])
        except ValueError:
            continue
        if at * run.sample_rate_hz < total_samples:
            names.append(parts[1])
    return names


def run_verdict(run: RunData, limits: verdict.RunLimits) -> verdict.Verdict:
    """The verdict on a loaded run (recorded data only; a runner adds the process exit codes)."""
    total = max(verdict.run_samples(run.data), expected_samples(run) or 0)
    return verdict.run_verdict(
        k=run.k, reference=run.reference, displacement=run.displacement, control=run.control_voltage,
        applied=run.applied_voltage, sample_rate_hz=run.sample_rate_hz, data=run.data, events=run.events,
        limits=limits, expected_samples=expected_samples(run), scheduled_events=scheduled_event_names(run, total))


class RunShorterThanSkip(ValueError):
    """The recorded run ends before skip_s: no steady-state metrics. `verdict` is the verdict on the
    recorded data, which says whether samples were lost (a truncated bag) or the run was this short."""

    def __init__(self, skip_s: float, duration_s: float, judged: verdict.Verdict) -> None:
        lost = judged.status == verdict.DATA_LOST
        super().__init__(f"skip_s = {skip_s:g} s is not shorter than the recorded run ({duration_s:.4g} s)"
                         + (f"; {judged.reason}" if lost else ""))
        self.skip_s, self.duration_s, self.verdict = skip_s, duration_s, judged


def analyze_run(run: RunData, skip_s: float | None = None, limit_v: float | None = None,
                nperseg: int | None = None, frequency_response: bool | None = None) -> AnalysisResult:
    """Metrics of a loaded run (see `analyze_bag`)."""
    fs = run.sample_rate_hz
    f0 = metrics.fundamental_frequency(run.reference, fs)
    skip = default_skip_s(run.duration_s, f0) if skip_s is None else float(skip_s)
    limits = run_limits(run, limit_v)
    judged = run_verdict(run, limits)
    if skip >= run.duration_s:
        raise RunShorterThanSkip(skip, run.duration_s, judged)
    steady = metrics.steady_mask(run.t, skip)
    finite = np.isfinite(run.reference) & np.isfinite(run.displacement)
    tracking = metrics.tracking_metrics(run.t[finite], run.reference[finite], run.displacement[finite], skip) \
        if np.count_nonzero(finite & steady) >= 2 else metrics.tracking_metrics(run.t, run.reference,
                                                                             run.displacement, skip)
    e = run.error[steady & finite]
    segment = nperseg or metrics.default_nperseg(e.size, fs, f0)
    f, psd = metrics.error_psd(e, fs, segment) if e.size >= 2 else (np.zeros(0), np.zeros(0))
    result: dict[str, Any] = {
        "bag": str(run.path), "name": run.name, "axis": run.axis, "sample_rate_hz": fs,
        "duration_s": run.duration_s, "samples": int(run.k.size), "skip_s": skip,
        "status": judged.status, "verdict": judged.to_dict(), "limits": limits.to_dict(),
        "bag_complete": run.info.complete, "notes": list(run.info.notes),
        "topics": {t.name: t.count for t in run.info.topics}, "missing_samples": run.missing_samples,
        "reference": {"fundamental_hz": f0, "kind": "periodic" if f0 else "broadband",
                      "max_m": tracking.reference_max_m, "rms_m": tracking.reference_rms_m,
                      "range_m": tracking.reference_range_m},
        "tracking": tracking.to_dict(),
        "error_psd": {"nperseg": int(min(segment, e.size)), "resolution_hz": float(f[1] - f[0]) if f.size > 1 else None,
                      "harmonics": metrics.harmonic_levels(f, psd, f0) if f0 and f.size > 1 else []},
    }
    if run.true_displacement is not None:
        true_error = metrics.tracking_metrics(run.t, run.reference, run.true_displacement, skip)
        result["tracking_true_displacement"] = true_error.to_dict()
    control = run.control_voltage if run.control_voltage is not None else run.applied_voltage
    limit = limits.tightest_v
    if control is not None and np.any(np.isfinite(control[steady])) and limit is not None:
        window = metrics.input_metrics(control[steady], limit).to_dict()
        whole = metrics.input_metrics(control, limit)
        result["control"] = window | {
            "signal": "control_voltage" if run.control_voltage is not None else "applied_voltage",
            "limit_source": limits.source, "saturated_samples_whole_run": whole.saturated_samples}
    elif control is not None and np.any(np.isfinite(control[steady])):
        u = control[steady][np.isfinite(control[steady])]
        result["control"] = {"min_v": float(u.min()), "max_v": float(u.max()), "rms_v": float(np.sqrt(np.mean(u**2))),
                             "limit_v": None, "limit_source": limits.source,
                             "signal": "control_voltage" if run.control_voltage is not None else "applied_voltage"}
    else:
        result["control"] = {"limit_v": limit, "limit_source": limits.source}
    result["estimates"] = {}
    for trace in run.estimates:
        for name, values in trace.values.items():
            late = values[trace.time_s >= run.t[0] + skip]
            result["estimates"][name] = {
                "topic": trace.topic, "method": trace.method, "unit": trace.units.get(name, ""),
                "final": float(values[-1]) if values.size else None,
                "steady_mean": float(np.nanmean(late)) if late.size and np.any(np.isfinite(late)) else None,
                "steady_std": float(np.nanstd(late)) if late.size and np.any(np.isfinite(late)) else None}
    result["loop_statistics"] = statistics_summary(run)
    result["events"] = run.events
    response = None
    broadband = f0 is None
    if (frequency_response or (frequency_response is None and broadband)) and np.all(finite[steady]):
        response = metrics.frequency_response(run.reference[steady], run.displacement[steady], fs,
                                              nperseg=min(nperseg or 4096, int(np.count_nonzero(steady))))
        result["frequency_response"] = response.summary()
    else:
        result["frequency_response"] = None
    from nanopos_tools.analysis.designed import designed_loop

    designed, why = designed_loop(run)
    result["designed_loop"] = designed.to_dict() if designed is not None else {"reason": why}
    return AnalysisResult(run=run, metrics=result, spectrum=(f, psd), response=response, designed=designed)


def frame_compute_times(stats: TopicData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(frame number, compute time s, frames covered) per loop statistics message after the first
    received, from the cumulative mean the stage publishes: sum_n = mean_n x n, so the frames
    between two messages took (sum_n - sum_m) / (n - m) each. Where a message is missing the
    value is the mean over the gap (`frames covered` > 1)."""
    if "frame_compute_time_mean_s" not in stats.scalars or "frames" not in stats.scalars:
        return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0, dtype=np.int64)
    frames = stats.scalars["frames"].astype(np.int64)
    order = np.argsort(frames, kind="stable")
    frames, index = np.unique(frames[order], return_index=True)
    means = stats.scalars["frame_compute_time_mean_s"].astype(float)[order][index]
    sums = means * frames
    covered = np.diff(frames)
    with np.errstate(divide="ignore", invalid="ignore"):
        per_frame = np.diff(sums) / covered
    return frames[1:], per_frame, covered


def statistics_summary(run: RunData) -> dict[str, Any] | None:
    """Loop statistics computed from the recorded messages (issue 20 item 6): the counters at the
    end; the real-time factor = simulated time / wall time between the first and the last message
    received (wall time from the recorder's receive times on the system clock); compute time per
    frame from the cumulative means, the first frame (with its compile or load time) apart."""
    stats = run.statistics
    if stats is None or stats.count == 0:
        return None
    order = np.argsort(stats.scalars["frames"], kind="stable") if "frames" in stats.scalars else np.arange(stats.count)
    out: dict[str, Any] = {"messages": stats.count}
    for key in ("samples", "frames", "overruns", "dac_saturations", "amplifier_saturations", "adc_saturations",
                "rejected_samples", "watchdog_trips"):
        if key in stats.scalars:
            out[key] = int(np.max(stats.scalars[key]))
    samples = stats.scalars.get("samples")
    fs = run.sample_rate_hz
    if samples is not None and stats.count >= 2:
        first, last = order[0], order[-1]
        simulated = float(samples[last] - samples[first]) / fs
        log_wall = float(stats.log_time_ns[last] - stats.log_time_ns[first]) * 1e-9
        stamp_span = float(stats.stamp_s[last] - stats.stamp_s[first]) if np.all(np.isfinite(stats.stamp_s)) else None
        on_sim_clock = stamp_span is not None and abs(log_wall - stamp_span) < 1e-3 * max(stamp_span, 1e-9) + 1e-6
        if log_wall > 0 and not on_sim_clock:
            out["simulated_s"] = simulated
            out["wall_s"] = log_wall
            out["real_time_factor"] = simulated / log_wall
            out["real_time_factor_how"] = "simulated time / wall time between the first and last loop statistics " \
                                          "received (recorder receive times)"
        elif "samples_per_second" in stats.scalars:
            rates = stats.scalars["samples_per_second"].astype(float)[order][1:]
            steps = np.diff(samples[order].astype(float))
            good = rates > 0
            wall = float(np.sum(steps[good] / rates[good]))
            if wall > 0:
                out["simulated_s"] = float(np.sum(steps[good])) / fs
                out["wall_s"] = wall
                out["real_time_factor"] = out["simulated_s"] / wall
                out["real_time_factor_how"] = "from the per-frame stepping rates (the bag's log times are simulated " \
                                              "time)"
    if "samples_per_second" in stats.scalars:
        rate = stats.scalars["samples_per_second"].astype(float)
        out["samples_per_second_median"] = float(np.median(rate))
        out["samples_per_second_min"] = float(np.min(rate))
    if "frame_compute_time_mean_s" in stats.scalars and "frames" in stats.scalars:
        frames = stats.scalars["frames"].astype(np.int64)
        means = stats.scalars["frame_compute_time_mean_s"].astype(float)
        if np.any(frames == 1):
            out["first_frame_compute_time_s"] = float(means[frames == 1][0])  # includes compile / load
        numbers, per_frame, covered = frame_compute_times(stats)
        after_first = numbers > 1 if np.any(frames == 1) else numbers > 0
        if np.any(after_first):
            total_frames = int(np.sum(covered[after_first]))
            out["frame_compute_time_mean_s"] = float(np.sum(per_frame[after_first] * covered[after_first])
                                                     / total_frames)
            exact = after_first & (covered == 1)
            if np.any(exact):
                out["frame_compute_time_max_s"] = float(np.max(per_frame[exact]))
            out["frame_compute_time_frames"] = total_frames
        if "frame_compute_time_max_s" in stats.scalars:
            out["frame_compute_time_max_whole_run_s"] = float(np.max(stats.scalars["frame_compute_time_max_s"]))
    if "safe_state" in stats.scalars:
        out["safe_state_at_end"] = bool(stats.scalars["safe_state"][order[-1]])
    return out


def analyze_bag(path: str | Path, out_dir: str | Path | None = None, skip_s: float | None = None,
                axis: str | None = None, limit_v: float | None = None, nperseg: int | None = None,
                frequency_response: bool | None = None, figures_and_report: bool = True,
                progress: Progress | None = None) -> AnalysisResult:
    """Analyse one recorded run.

    Reads the reference and measurement frames of `axis` (default: the only or first namespace
    with reference frames) and computes, over the steady-state part (t ≥ t0 + skip_s; default
    `default_skip_s`): RMSE and maximum error, absolute and relative to the reference (Tables 3.8
    and 4.5), the Welch PSD of the error with the levels at the odd harmonics of the reference
    fundamental, control input statistics against the limits the run used (its parameter file and
    `saturate` events; `limit_v` replaces the amplifier limit), estimate traces, loop statistics,
    and, for broadband (PRBS/noise) references or when asked, the empirical T and S; and the
    run's verdict (`metrics["status"]`, `metrics["verdict"]`, see `verdict.py`).
    With `figures_and_report`, writes PNG figures, `report.html` (self-contained) and
    `metrics.json` to `out_dir` (default `<bag>/analysis`). Returns an `AnalysisResult`.
    """
    run = load_run(path, axis, progress)
    result = analyze_run(run, skip_s, limit_v, nperseg, frequency_response)
    if figures_and_report:
        out = Path(out_dir) if out_dir is not None else _default_out(Path(path))
        out.mkdir(parents=True, exist_ok=True)
        internal = dict(result.metrics, _psd=result.spectrum, _frf=result.response, _designed=result.designed)
        result.figures = figures.all_figures(run, internal, out)
        result.metrics["figures"] = {name: p.name for name, p in result.figures.items()}
        result.json_path = out / "metrics.json"
        result.report_path = out / "report.html"
        result.metrics["report"] = str(result.report_path)
        result.metrics = json_safe(result.metrics)
        result.json_path.write_text(json.dumps(result.metrics, indent=2))
        result.report_path.write_text(report.run_report(result.metrics, result.figures))
    else:
        result.metrics = json_safe(result.metrics)
    return result


def _default_out(path: Path) -> Path:
    return (path if path.is_dir() else path.parent) / "analysis"


@dataclass
class ComparisonResult:
    results: list[AnalysisResult]
    table: list[dict[str, Any]]
    figures: dict[str, Path] = field(default_factory=dict)
    report_path: Path | None = None
    json_path: Path | None = None

    @property
    def metrics(self) -> dict[str, Any]:
        return {"runs": [r.metrics for r in self.results], "table": self.table,
                "figures": {k: p.name for k, p in self.figures.items()},
                "report": str(self.report_path) if self.report_path else None}


COMPARED = [  # (label, path in the metrics, scale, unit)
    ("status", ("status",), 1.0, ""),
    ("amplifier limit used", ("limits", "amplifier_limit_v"), 1.0, "V"),
    ("fundamental f_p", ("reference", "fundamental_hz"), 1.0, "Hz"),
    ("reference range 2λ", ("reference", "range_m"), 1e6, "µm"),
    ("ME abs.", ("tracking", "max_error_m"), 1e6, "µm"),
    ("ME rel.", ("tracking", "max_error_relative"), 100.0, "%"),
    ("RMSE abs.", ("tracking", "rmse_m"), 1e6, "µm"),
    ("RMSE rel.", ("tracking", "rmse_relative"), 100.0, "%"),
    ("max |u| / limit", ("control", "peak_fraction_of_limit"), 100.0, "%"),
    ("saturated samples (steady state)", ("control", "saturated_samples"), 1.0, ""),
    ("saturated samples (whole run)", ("control", "saturated_samples_whole_run"), 1.0, ""),
    ("amplifier saturations (stage count)", ("loop_statistics", "amplifier_saturations"), 1.0, ""),
    ("bandwidth of T", ("frequency_response", "bandwidth_T_hz"), 1.0, "Hz"),
    ("bandwidth of S", ("frequency_response", "bandwidth_S_hz"), 1.0, "Hz"),
    ("steady window", ("tracking", "samples"), 1.0, "samples"),
]


def _lookup(data: dict[str, Any], keys: tuple[str, ...]) -> Any:
    for key in keys:
        if not isinstance(data, dict) or data.get(key) is None:
            return None
        data = data[key]
    return data


def compare_bags(paths: list[str | Path], out_dir: str | Path | None = None, skip_s: float | None = None,
                 axis: str | None = None, limit_v: float | None = None, nperseg: int | None = None,
                 frequency_response: bool | None = None, figures_and_report: bool = True,
                 progress: Progress | None = None) -> ComparisonResult:
    """Analyse several runs and put them side by side: one table (rows = metrics, one column per
    run) and overlaid error, error-PSD, map and (where present) frequency-response plots, in one
    HTML report and `comparison.json` under `out_dir` (default `<parent of first bag>/comparison`)."""
    if len(paths) < 2:
        raise ValueError("compare_bags needs at least two bags")
    results = [analyze_bag(p, skip_s=skip_s, axis=axis, limit_v=limit_v, nperseg=nperseg,
                           frequency_response=frequency_response, figures_and_report=False, progress=progress)
               for p in paths]
    names = [r.run.name for r in results]
    if len(set(names)) != len(names):  # same directory names in different places
        for i, r in enumerate(results):
            r.run.name = f"{r.run.name} ({i + 1})"
            r.metrics["name"] = r.run.name
    table = []
    for label, keys, scale, unit in COMPARED:
        values = [_lookup(r.metrics, keys) for r in results]
        if all(v is None for v in values):
            continue
        table.append({"metric": label, "unit": unit,
                      "values": {r.run.name: (v * scale if isinstance(v, (int, float)) else v)
                                 for r, v in zip(results, values, strict=True)}})
    comparison = ComparisonResult(results, table)
    if figures_and_report:
        out = Path(out_dir) if out_dir is not None else Path(paths[0]).resolve().parent / "comparison"
        out.mkdir(parents=True, exist_ok=True)
        runs = [(r.run, r.metrics["skip_s"], r.metrics["reference"]["fundamental_hz"]) for r in results]
        comparison.figures["error"] = figures.save(figures.overlay_error(runs), out / "compare_error.png")
        spectra = [(r.run.name, *r.spectrum, r.metrics["reference"]["fundamental_hz"])
                   for r in results if r.spectrum is not None]
        comparison.figures["error_psd"] = figures.save(figures.overlay_psd(spectra), out / "compare_error_psd.png")
        comparison.figures["map"] = figures.save(figures.overlay_map([(r.run, r.metrics["skip_s"]) for r in results]),
                                                 out / "compare_map.png")
        looped = [(r.run, r.metrics["skip_s"], r.metrics["reference"]["fundamental_hz"]) for r in results
                  if r.run.applied_voltage is not None and figures.hysteresis_source(r.run) is not None]
        if looped:
            comparison.figures["hysteresis"] = figures.save(figures.overlay_hysteresis(looped),
                                                            out / "compare_hysteresis.png")
        responses = [(r.run.name, r.response) for r in results if r.response is not None]
        if responses:
            comparison.figures["frequency_response"] = figures.save(
                figures.frequency_response(responses), out / "compare_frequency_response.png")
        comparison.report_path = out / "comparison.html"
        comparison.json_path = out / "comparison.json"
        comparison.report_path.write_text(report.comparison_report(comparison.table, [r.metrics for r in results],
                                                                   comparison.figures))
        comparison.json_path.write_text(json.dumps(json_safe(comparison.metrics), indent=2))
    return comparison
