"""`nanopos ident BAG`: identify (5.1) θ = (b₀, a₁, a₀) offline from the measurement frames of a bag.

Reads /<axis>/measurement (and /<axis>/actuation with `--input-point command`) from the bag, runs
`nanopos_ident.offline.identify` — the kernels of the live `identifier` node, over the whole
record — and prints the final estimates with their covariance, the mean estimate over the
evaluation window (default: the last quarter of the record) and the RMSE of the simulated vs the
measured response over that window (§5.5.1, Table 5.2). b₀ and b₀/a₀ are also given in the units
of Table 5.1 (µm/(s² V), µm/V).

`--json` prints one document (progress on stderr):
  bag, topic, method, input_point, excitation     what was run
  sample_rate_hz (Hz), samples, first_sample, duration_s (s)
  final                {name: {value, variance, std, unit}} for b0 [m/(s^2 V)], a1 [1/s], a0 [1/s^2],
                       f0_hz [Hz], zeta [-], dc_gain [m/V]: θ at the last sample, the law's covariance
                       diagonal (first-order propagation for f0_hz, zeta, dc_gain)
  final_table_5_1_units {b0 [um/(s^2 V)], a1 [1/s], a0 [1/s^2], f0_hz [Hz], zeta [-], dc_gain [um/V]}
  window               {start_s, stop_s [s], estimate {b0, a1, a0, f0_hz, zeta, dc_gain} (SI, mean over
                       the window), variance {b0, a1, a0} (of θ_k over the window), rmse_m [m], rmse_nm [nm],
                       measured_rms_m [m]}
  status               {level ok|warn|error, reason, projected_samples, rejected_samples}: the adaptive
                       law's own health (it does not judge the model)
  quality              {verdict ok|poor, reasons, relative_rmse (window RMSE / measured RMS), max_relative_rmse,
                       drift {b0, a0} (relative change across the window), max_drift}: `poor` when the model
                       predicts the measurement no better than --max-relative-rmse of its RMS, or the
                       estimates have not settled (nanopos_ident.offline.assess_quality)
  notes                [text]; non-finite numbers are null
`--plot PNG` writes the estimate traces (b₀, a₁, a₀, f₀; 100 Hz block means) with the window marked.

`--write-stage FILE` writes the identified stage as a stage YAML file (nanopos_plant.models.stage_file)
that `nanopos tune --plant FILE`, the stage node's `preset` and experiments take: one mode (3.2) from
the window estimate (gain β = b₀, ω = √a₀, ζ = a₁ / (2√a₀)), the record's sample rate, and the signal
chain (DAC, filters, amplifier, sensor) of the stage the bag was recorded on — from the run's recorded
parameters, or `--base-preset NAME` — since (5.1) identifies the mechanics, not the chain. A `poor`
model is not written unless `--allow-poor` (the file then says why it is doubtful). The file is read
back with the stage-file loader before the command succeeds.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from nanopos_tools.cli.ros import CliError

UM = 1e-6
METHODS = ("rls", "ial", "ekf", "hekf")
NAMES = ("b0", "a1", "a0", "f0_hz", "zeta", "dc_gain")
UNITS = {"b0": "m/(s^2 V)", "a1": "1/s", "a0": "1/s^2", "f0_hz": "Hz", "zeta": "-", "dc_gain": "m/V"}
TABLE_UNITS = {"b0": "um/(s^2 V)", "a1": "1/s", "a0": "1/s^2", "f0_hz": "Hz", "zeta": "-", "dc_gain": "um/V"}
_TABLE_SCALE = {"b0": 1 / UM, "dc_gain": 1 / UM}


def add_parser(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "ident", help="identify the stage's mode (5.1) from a bag (rls, ial, ekf, hekf)",
        description=__doc__.split("\n\n")[0] + "\n\n" + __doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bag", help="bag directory or .mcap file")
    parser.add_argument("--method", default="rls", choices=METHODS, help="adaptive law (default rls)")
    parser.add_argument("--axis", default="x", help="axis namespace of the topics (default x)")
    parser.add_argument("--input-point", default="actuator", choices=("actuator", "command"),
                        help="u = applied_voltage of the measurement frames (actuator, default) or control_voltage "
                             "of /<axis>/actuation (command)")
    parser.add_argument("--excitation", default="triangle", choices=("triangle", "prbs"),
                        help="EKF tuning of §5.4.3: Q1 (triangle, default) or Q2 (prbs)")
    parser.add_argument("--window", nargs=2, type=float, metavar=("START_S", "STOP_S"),
                        help="evaluation window in record time (default: the last quarter)")
    parser.add_argument("--filter-cutoff-hz", type=float, default=1000.0,
                        help="W_r = W_a cut-off in the record (default 1000 Hz, §5.2.2; 0 = none)")
    parser.add_argument("--json", action="store_true", help="one JSON document on stdout")
    parser.add_argument("--plot", metavar="PNG", help="write the estimate traces to this PNG")
    parser.add_argument("--max-relative-rmse", type=float, default=0.5, metavar="FRACTION",
                        help="quality: the model is poor when its response misses the measurement by this fraction "
                             "of the measured RMS or more (default 0.5)")
    parser.add_argument("--max-drift", type=float, default=0.05, metavar="FRACTION",
                        help="quality: the estimates have not settled when b0 or a0 moves by more than this across "
                             "the window (default 0.05)")
    parser.add_argument("--write-stage", metavar="FILE", help="write the identified stage as a stage YAML file "
                        "(must not exist; see below)")
    parser.add_argument("--base-preset", metavar="NAME", help="with --write-stage: the preset (or stage file) whose "
                        "signal chain the identified stage keeps (default: the stage the bag was recorded on)")
    parser.add_argument("--allow-poor", action="store_true", help="with --write-stage: write a poor model too")
    parser.set_defaults(func=run)


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def load_record(bag: str, axis: str, input_point: str) -> tuple[dict[str, Any], list[str]]:
    """time, u, y (and where they came from) from the bag's frames; raises CliError with the reason."""
    import numpy as np  # here, not at import: `nanopos --help` stays quick

    from nanopos_tools.bags import BagError, read_topics

    axis = axis.strip("/")
    measurement, actuation = f"/{axis}/measurement", f"/{axis}/actuation"
    wanted = [measurement] + ([actuation] if input_point == "command" else [])
    try:
        data = read_topics(bag, wanted)
    except BagError as error:
        raise CliError(str(error)) from error
    except Exception as error:  # noqa: BLE001 - a corrupt or foreign file: one line, not a traceback
        raise CliError(f"{bag}: cannot read the bag ({type(error).__name__}: {error})") from error
    if measurement not in data or not data[measurement].is_frame:
        raise CliError(f"{bag}: no {measurement} frames in the bag")
    meas = data[measurement]
    k = meas.sample_index
    assert k is not None
    y = meas.samples["displacement"]
    notes: list[str] = []
    if input_point == "command":
        if actuation not in data or not data[actuation].is_frame:
            raise CliError(f"{bag}: --input-point command needs {actuation} frames, the bag has none")
        act = data[actuation]
        assert act.sample_index is not None
        common, i_m, i_a = np.intersect1d(k, act.sample_index, assume_unique=True, return_indices=True)
        k, y, u = common, y[i_m], act.samples["control_voltage"][i_a]
    else:
        u = meas.samples["applied_voltage"]
    if k.size < 2:
        raise CliError(f"{bag}: {measurement} holds {k.size} usable samples, need at least 2")
    # identify needs a uniformly sampled record: take the longest run of consecutive samples
    breaks = np.flatnonzero(np.diff(k) != 1)
    if breaks.size:
        starts = np.concatenate([[0], breaks + 1])
        stops = np.concatenate([breaks + 1, [k.size]])
        longest = int(np.argmax(stops - starts))
        a, b = int(starts[longest]), int(stops[longest])
        notes.append(f"{breaks.size} gaps in the sample index: using the longest contiguous run, samples "
                     f"{int(k[a])}..{int(k[b - 1])} ({b - a} of {k.size})")
        k, y, u = k[a:b], y[a:b], u[a:b]
    fs = float(meas.sample_rate_hz or 0.0)
    if not fs > 0:
        raise CliError(f"{bag}: {measurement} frames carry no sample_rate_hz")
    finite = np.isfinite(u) & np.isfinite(y)
    if not finite.all():
        raise CliError(f"{bag}: {int((~finite).sum())} non-finite samples in {measurement}: identify needs "
                       "finite data (the live identifier node drops them)")
    return {"topic": measurement, "time": k / fs, "u": u, "y": y, "first_sample": int(k[0]),
            "sample_rate_hz": fs}, notes


def result_document(args: argparse.Namespace, record: dict[str, Any], result: Any,
                    notes: list[str]) -> dict[str, Any]:
    """The documented `nanopos ident --json` schema (module docstring)."""
    from nanopos_ident.laws.regressor import derived_with_variance

    final = result.final
    values, variances = derived_with_variance(final.theta, final.covariance_diag)
    window = result.windows[-1]
    w_est = window.estimate
    w_values = {"b0": w_est.b0, "a1": w_est.a1, "a0": w_est.a0, "f0_hz": w_est.f0_hz, "zeta": w_est.damping,
                "dc_gain": w_est.dc_gain}
    status = result.status
    t = record["time"]
    return {
        "bag": str(args.bag), "topic": record["topic"], "method": result.method, "input_point": args.input_point,
        "excitation": args.excitation, "sample_rate_hz": float(result.sample_rate_hz), "samples": int(t.size),
        "first_sample": record["first_sample"], "duration_s": float(t[-1] - t[0] + 1.0 / result.sample_rate_hz),
        "final": {name: {"value": _finite(v), "variance": _finite(var),
                         "std": _finite(math.sqrt(var)) if var >= 0 else None, "unit": UNITS[name]}
                  for name, v, var in zip(NAMES, values, variances, strict=True)},
        "final_table_5_1_units": {name: _finite(v * _TABLE_SCALE.get(name, 1.0))
                                  for name, v in zip(NAMES, values, strict=True)},
        "window": {"start_s": window.start_s, "stop_s": window.stop_s,
                   "estimate": {name: _finite(v) for name, v in w_values.items()},
                   "variance": {name: _finite(v) for name, v in zip(NAMES[:3], w_est.covariance_diag, strict=True)},
                   "rmse_m": _finite(window.rmse_m), "rmse_nm": _finite(window.rmse_m * 1e9),
                   "measured_rms_m": _finite(window.measured_rms_m)},
        "status": {"level": status.level, "reason": status.reason, "projected_samples": status.projected_samples,
                   "rejected_samples": status.rejected_samples},
        "notes": [*notes, *result.notes],
        "units": {**UNITS, "table_5_1": TABLE_UNITS, "rmse_m": "m", "duration_s": "s", "sample_rate_hz": "Hz"},
    }


def _fmt(value: float | None) -> str:
    return "nan" if value is None else f"{value:.6g}"


def print_text(document: dict[str, Any]) -> None:
    d = document
    print(f"{d['method']} on {d['bag']} {d['topic']}: {d['samples']} samples at {d['sample_rate_hz']:g} Hz "
          f"({d['duration_s']:.3g} s), input {d['input_point']}")
    print("final estimates (last sample):")
    print(f"  {'':<8} {'value (SI)':>14} {'std':>12}  {'unit':<11} {'Table 5.1 units':>16}")
    for name in NAMES:
        entry = d["final"][name]
        table = d["final_table_5_1_units"][name]
        print(f"  {name:<8} {_fmt(entry['value']):>14} {_fmt(entry['std']):>12}  {entry['unit']:<11} "
              f"{_fmt(table):>16} {TABLE_UNITS[name]}")
    w = d["window"]
    est = w["estimate"]
    measured_nm = None if w["measured_rms_m"] is None else w["measured_rms_m"] * 1e9
    print(f"window {w['start_s']:.4g}-{w['stop_s']:.4g} s: mean f0 {_fmt(est['f0_hz'])} Hz, zeta {_fmt(est['zeta'])}, "
          f"b0 {_fmt(None if est['b0'] is None else est['b0'] / UM)} um/(s^2 V); RMSE of the simulated vs measured "
          f"response {_fmt(w['rmse_nm'])} nm (measured RMS {_fmt(measured_nm)} nm)")
    status = d["status"]
    print(f"estimator status: {status['level']}" + (f" ({status['reason']})" if status["reason"] else ""))
    quality = d.get("quality")
    if quality:
        print(f"quality: {quality['verdict']}" + (f" ({'; '.join(quality['reasons'])})" if quality["reasons"] else
                                                  f" (RMSE {quality['relative_rmse'] * 100:.3g} % of the measured "
                                                  f"RMS < {quality['max_relative_rmse'] * 100:g} %, estimates "
                                                  f"settled within {quality['max_drift'] * 100:g} %)"))
    for note in d["notes"]:
        print(f"note: {note}")


def write_plot(path: str, result: Any, document: dict[str, Any]) -> None:
    import matplotlib
    import numpy as np  # here, not at import: `nanopos --help` stays quick

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, theta = result.decimated(100.0)
    with np.errstate(invalid="ignore"):
        f0 = np.sqrt(np.where(theta[:, 2] > 0, theta[:, 2], np.nan)) / (2 * np.pi)
    traces = [(theta[:, 0] / UM, "b0 [um/(s^2 V)]"), (theta[:, 1], "a1 [1/s]"), (theta[:, 2], "a0 [1/s^2]"),
              (f0, "f0 [Hz]")]
    fig, axes = plt.subplots(len(traces), 1, sharex=True, figsize=(7.0, 8.0))
    w = document["window"]
    for ax, (values, label) in zip(axes, traces, strict=True):
        ax.plot(t, values, lw=1.0)
        ax.axvspan(w["start_s"], w["stop_s"], color="0.9", zorder=0)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f"{document['method']} estimates, {Path(document['bag']).name} (window shaded)")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=100)
    except OSError as error:
        raise CliError(f"cannot write {path}: {error}") from error
    finally:
        plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from nanopos_ident.offline import identify

    if not Path(args.bag).exists():
        raise CliError(f"{args.bag}: no such bag (not a directory or .mcap file)")
    if args.write_stage:  # the chain to keep and the file to write, checked before the work
        _check_stage_target(args)
    print(f"reading {args.bag} ...", file=sys.stderr, flush=True)
    record, notes = load_record(args.bag, args.axis, args.input_point)
    tuning: dict[str, Any] = {"input_point": args.input_point, "excitation": args.excitation,
                              "filter_cutoff_hz": args.filter_cutoff_hz or None}
    if args.window:
        tuning["evaluation_windows"] = [(float(args.window[0]), float(args.window[1]))]
    print(f"identifying with {args.method} over {record['time'].size} samples ...", file=sys.stderr, flush=True)
    try:
        result = identify(record["time"], record["u"], record["y"], method=args.method,
                          sample_rate_hz=record["sample_rate_hz"], **tuning)
    except ValueError as error:
        raise CliError(str(error)) from error
    document = result_document(args, record, result, notes)
    try:
        document["quality"] = result.quality(args.max_relative_rmse, args.max_drift).to_dict()
    except ValueError as error:
        raise CliError(str(error)) from error
    if args.plot:
        write_plot(args.plot, result, document)
        print(f"wrote {args.plot}", file=sys.stderr)
    if args.write_stage:
        written = write_stage_file(args, document)
        document["stage_file"] = str(written)
        print(f"wrote {written}", file=sys.stderr)
    if args.json:
        print(json.dumps(document))
    else:
        print_text(document)
    return 0


def _check_stage_target(args: argparse.Namespace) -> None:
    from nanopos_plant.models.presets import get_preset

    path = Path(args.write_stage)
    if path.suffix not in (".yaml", ".yml"):
        raise CliError(f"--write-stage {path}: a stage file ends in .yaml or .yml (so that a `preset` takes it)")
    if path.exists():
        raise CliError(f"--write-stage {path}: exists, not overwriting")
    base, _ = _base_preset(args)
    try:
        get_preset(base)
    except ValueError as error:
        raise CliError(f"--base-preset: {_first_line(error)}") from error


def _first_line(error: Exception) -> str:
    return str(error).splitlines()[0] if str(error) else type(error).__name__


def _base_preset(args: argparse.Namespace) -> tuple[str, str]:
    """(preset name or stage file, where it came from) for the signal chain of the written stage."""
    if args.base_preset:
        return args.base_preset, "--base-preset"
    from nanopos_tools.analysis.verdict import find_parameters, stage_parameters

    document, source = find_parameters(Path(args.bag))
    stage = stage_parameters(document) if document is not None else None
    if stage and isinstance(stage.get("preset"), str) and stage["preset"]:
        return stage["preset"], f"the run's stage parameters ({source})"
    raise CliError(f"--write-stage: the stage the bag was recorded on is unknown ({source}): give --base-preset "
                   "NAME for the signal chain (DAC, filters, amplifier, sensor)")


def stage_file_document(args: argparse.Namespace, document: dict[str, Any]) -> dict[str, Any]:
    """The stage YAML of the identified model (see the module docstring)."""
    import dataclasses

    from nanopos_plant.models.presets import get_preset

    estimate = document["window"]["estimate"]
    b0, a1, a0 = estimate["b0"], estimate["a1"], estimate["a0"]
    if not all(isinstance(v, float) and math.isfinite(v) for v in (b0, a1, a0)) or a0 <= 0 or a1 <= 0 or b0 <= 0:
        raise CliError(f"--write-stage: the estimate is not a stable second-order mode (b0 {b0}, a1 {a1}, a0 {a0}): "
                       "nothing written")
    base, base_source = _base_preset(args)
    try:
        chain = get_preset(base).config.chain
    except ValueError as error:
        raise CliError(f"--base-preset: {error}") from error
    omega = math.sqrt(a0)
    quality = document.get("quality", {})
    doubt = "" if quality.get("verdict") == "ok" else f"; POOR model: {'; '.join(quality.get('reasons', []))}"
    name = Path(args.write_stage).stem
    return {
        "name": name,
        "description": (f"identified by `nanopos ident --method {document['method']}` from {document['bag']} "
                        f"(window {document['window']['start_s']:.4g}-{document['window']['stop_s']:.4g} s, "
                        f"relative RMSE {quality.get('relative_rmse', float('nan')):.3g}); signal chain of "
                        f"{base} ({base_source}){doubt}"),
        "sample_rate_hz": float(document["sample_rate_hz"]),
        "modes": [{"gain": float(b0), "damping": float(a1 / (2.0 * omega)), "natural_frequency": float(omega)}],
        "residual": 0.0,
        "signal_chain": dataclasses.asdict(chain),
    }


def write_stage_file(args: argparse.Namespace, document: dict[str, Any]) -> Path:
    """Write the identified stage (refusing a poor model without --allow-poor, and an existing file)
    and read it back with the stage-file loader."""
    import yaml

    from nanopos_plant.models.stage_file import StageFileError, load_stage_file

    path = Path(args.write_stage)
    _check_stage_target(args)
    quality = document.get("quality", {})
    if quality.get("verdict") != "ok" and not args.allow_poor:
        raise CliError(f"--write-stage: the model is {quality.get('verdict', 'unchecked')} "
                       f"({'; '.join(quality.get('reasons', [])) or 'no reason given'}): not written "
                       "(--allow-poor writes it anyway)")
    stage = stage_file_document(args, document)
    text = (f"# {stage['description']}\n"
            "# (5.1) b0 / (s^2 + a1 s + a0) as one mode of (3.2): gain = b0 (m s^-2 V^-1), "
            "natural_frequency = sqrt(a0) (rad/s), damping = a1 / (2 sqrt(a0))\n"
            + yaml.safe_dump(stage, sort_keys=False))
    path.write_text(text, encoding="utf-8")
    try:
        load_stage_file(path)
    except StageFileError as error:
        path.unlink()
        raise CliError(f"--write-stage: the written file does not load ({error}); removed") from error
    return path

