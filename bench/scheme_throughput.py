"""Samples per second of every scheme of the thesis at its own rate, four ways in one run (issue 21 item 2).

    source env.sh && python bench/scheme_throughput.py [--quick] [--schemes di,rc,...] [--json out.json]

The schemes, each as users run it — the loop's parameter file written by the experiment runner
(`nanopos_tools.experiment.run_parameters`) from the shipped experiment where there is one:
  DI        ch3_schemes, run di: Table 3.1 stage with hysteresis, 80 Hz / 1 um triangle, Table 3.6, 100 kHz
  PI        ch4_repetitive, run pi: Table 4.1 stage, 25 Hz / 13.5 um triangle, Table 4.2, 100 kHz
  PI²       ch3_antiwindup, run with_anti_windup: Table 3.1 stage, amplifier limit 25 V, 100 kHz
  PI + RC   ch4_repetitive, run rc: RC of Tables 4.3-4.4 around the PI, tau_p = 0.04 s, 100 kHz
  HC + PI   the ch2_hysteresis stage and trajectory (Table 2.1 stage with its 5 um @ 5 Hz
            Coleman-Hodgdon hysteresis, 5 Hz / 5 um triangle, 50 kHz) with the adaptive hysteresis
            compensator (its defaults) in feed-forward and a PI in feedback: Table 4.2 scaled by
            K_4.1/K_2.1 of the two stages' DC gains (the same loop gain k K as the thesis' PI on the
            Table 4.1 stage; Table 4.2 itself is unstable on this stage, the node rejects it)
  MRAC      ch6_mrac, run mrac: Table 6.1 stage, Table 6.2 / §6.4.2, 50 Hz / 3 um triangle, 40 kHz
  DI + id.  the ch5_identification stage and trajectory (Table 5.1 stage with payload, band-limited
            noise, 10 kHz) closed by DI tuned for that stage by the registry's tuner
            (`nanopos_control.tuning.tune("di", "table_5_1_payload")`), the identifier node (HEKF
            as in ch5) beside the loop
Scheduled events (the payload changes of ch5/ch6) are left out: the runs here are shorter.

Measured for each, in one process:
  (a) ClosedLoop.run on the kernels: the loop the composed nodes build (ComposedLoop of
      nanopos_bringup, created in this process from the same parameter file) with the laws bound
      as its frames bind them; it runs the fused compiled frame when the loop has a compiled form
      (printed: `last_frame_compiled` and `compiled_unsupported_reason()`). DI + id.: run_frame per
      frame and the identifier kernel (FrameIdentifier.process) on each frame, as the node does.
  (b) the composed ROS loop: `nanopos run nanopos_bringup loop --ros-args --params-file <the file>`
      (duration_s 0: until stopped, real_time_factor 0) in a private ROS domain of its own (another
      one, and the run again, if a second loop's statistics show up in it: other runs' tests draw
      their domains from the same range); samples/s from the loop's `samples` counter against the
      arrival time of /x/display/loop_statistics (~10 Hz, so the measuring process costs the loop
      nothing noticeable) over a window after the first second.
      Also its start-up: process start to its first log line (the stage node's "stage ready":
      imports, the loop and stage nodes created), to the loop's "composed loop running" (the other
      nodes, their parameter checks), to the first statistics message (first frame, numba cache
      load, discovery of this process' reader), and the first frame's compute time.
  (c) the reference: the same mathematics as one tight numba function (bench/reference_loop.py:
      the stage's ZOH matrices, converters, noise and hysteresis, the laws through their compiled
      forms; trajectory and noise precomputed). Only where every law has a compiled form; its
      output is checked against (a)'s (max relative difference of u and y_m printed). DI + id.:
      the loop's reference, then FrameIdentifier.process of the whole record in one call.
  (d) the Python per-sample path (`compiled=False`), same loop.
Rates are the best of a few repeats, (a) and (c) interleaved (the machine is shared). Beside the
wall rates, (a) and (b) per CPU second of their process: on a loaded machine a process gets a
share of a core, and the CPU ratio b/a is what the ROS loop itself costs.
Targets (issue 21): (b) >= 2x real time at the scheme's rate; (b) within 20 % of (a); (a), compiled,
>= 25 % of (c). A scheme whose (a) ran the Python path fails the last one (the target is that every
scheme runs compiled); one without a reference shows "n/a" and why.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
for _pkg in sorted((ROOT / "src").iterdir()):
    if (_pkg / "setup.py").exists() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

REAL_TIME_FACTOR = 2.0  # (b) >= 2x real time
ROS_WITHIN = 0.20  # (b) within 20 % of (a)
REF_FRACTION = 0.25  # (a) compiled >= 25 % of (c)
AXIS = "x"


@dataclass
class Scheme:
    key: str
    label: str
    experiment: str | None  # shipped experiment, or None: `document` is the experiment
    run: str
    document: dict[str, Any] | None = None


@dataclass
class Settings:
    seconds: float  # wall time aimed at per timed repeat of (a), (c)
    python_seconds: float  # ... of (d)
    repeats: int
    check_samples: int  # (c) vs (a) over this many samples from k = 0
    window_s: float  # (b): measuring window
    warm_s: float  # (b): left out after the first statistics message
    max_samples: int = 2_000_000


@dataclass
class Result:
    key: str
    label: str
    fs: float
    nodes: list[str]
    compiled: bool = False
    reason: str | None = None
    rate_a: float = math.nan
    rate_a_cpu: float = math.nan  # (a) per CPU second of this process
    rate_b: float = math.nan
    rate_b_cpu: float = math.nan  # (b) per CPU second of the loop process (what a starved process would reach)
    rate_c: float = math.nan
    rate_d: float = math.nan
    ref_reason: str | None = None
    note: str | None = None
    max_rel_diff: float = math.nan
    check_samples: int = 0
    startup: dict[str, float] = field(default_factory=dict)
    ros_error: str | None = None
    kernel_error: str | None = None  # (a), (c), (d) could not be measured


def hc_pi_document() -> dict[str, Any]:
    """HC + PI (see the module docstring): the ch2 stage and trajectory, PI of Table 4.2 scaled."""
    from nanopos_control.laws.proportional_integral import TABLE_4_2
    from nanopos_plant.models.presets import get_preset

    scale = float(get_preset("table_4_1").model.dc_gain() / get_preset("table_2_1").model.dc_gain())
    pi = {"proportional_gain": TABLE_4_2.proportional_gain * scale, "integral_gain": TABLE_4_2.integral_gain * scale,
          "filter_cutoff_hz": TABLE_4_2.filter_cutoff_hz, "filter_order": TABLE_4_2.filter_order,
          "reference_filter": TABLE_4_2.reference_filter}
    return {"name": "hc_pi", "duration_s": 1.0, "mode": "composed",
            "stage": {"preset": "table_2_1", "seed": 1, "hysteresis_enabled": True, "hysteresis_set": "5um_5hz"},
            "trajectory": {"trajectory": "modified_triangle", "frequency_hz": 5.0, "amplitude_m": 5.0e-6,
                           "linear_fraction": 0.9},
            "runs": [{"name": "hc_pi", "nodes": ["hysteresis_compensator", "pi_controller"],
                      "parameters": {"pi_controller": pi}}]}


def identification_document() -> dict[str, Any]:
    """DI + identifier (see the module docstring): ch5's stage and trajectory, DI tuned for it."""
    from nanopos_control.tuning import tune

    di = tune("di", "table_5_1_payload").params
    return {"name": "di_identifier", "duration_s": 1.0, "mode": "composed",
            "stage": {"preset": "table_5_1_payload", "seed": 1, "payload_on": True},
            "trajectory": {"trajectory": "band_limited_noise", "rms_m": 0.5e-6, "bandwidth_hz": 1000.0, "seed": 3},
            "runs": [{"name": "di_identifier", "nodes": ["di_controller", "identifier"],
                      "parameters": {"di_controller": {"integral_gain": float(di.integral_gain),
                                                       "filter_cutoff_hz": float(di.filter_cutoff_hz)},
                                     "identifier": {"method": "hekf"}}}]}


SCHEMES = (
    Scheme("di", "DI", "ch3_schemes", "di"),
    Scheme("pi", "PI", "ch4_repetitive", "pi"),
    Scheme("pi2", "PI²", "ch3_antiwindup", "with_anti_windup"),
    Scheme("rc", "PI + RC", "ch4_repetitive", "rc"),
    Scheme("hc", "HC + PI", None, "hc_pi"),
    Scheme("mrac", "MRAC", "ch6_mrac", "mrac"),
    Scheme("ident", "DI + id.", None, "di_identifier"),
)


def parameter_file(scheme: Scheme, directory: Path) -> tuple[Path, Any, Any]:
    """The run's ROS parameter file, as `nanopos experiment run` writes it (duration 0, no events)."""
    from nanopos_tools.experiment import load_experiment, parse_experiment, resolve_experiment, run_parameters_text

    if scheme.experiment is not None:
        experiment = load_experiment(resolve_experiment(scheme.experiment))
    else:
        document = scheme.document or (hc_pi_document() if scheme.key == "hc" else identification_document())
        experiment = parse_experiment(document)
    run = next(r for r in experiment.runs if r.name == scheme.run)
    experiment = dataclasses.replace(experiment, events=[], duration_s=1.0)
    text = run_parameters_text(experiment, run, recording=False)
    text = re.sub(r"(\n\s+duration_s: )1\.0\b", r"\g<1>0.0", text)  # the loop's: until stopped
    if "duration_s: 0.0" not in text:
        raise RuntimeError(f"could not set the loop's duration_s to 0 in:\n{text}")
    path = directory / f"{scheme.key}.yaml"
    path.write_text(text)
    return path, experiment, run


# ------------------------------------------------------------------------------------------
# (a), (c), (d): the kernels, in this process
# ------------------------------------------------------------------------------------------
class Kernels:
    """The nodes of one scheme's composed loop created in this process (rclpy, the parameter file),
    and the ClosedLoop they build, bound as ComposedLoop binds it before every frame."""

    def __init__(self, names: list[str]) -> None:
        from nanopos_bringup.composition import ComposedLoop

        self.composed = ComposedLoop(names)
        loop = self.composed.loop
        loop.stage = self.composed.stage.guard.loop_stage()  # as ComposedLoop._bind_frame: the ports as they are
        self.loop = loop
        idents = [n for n in self.composed.nodes if type(n).__name__ == "IdentifierNode"]
        self.identifier = idents[0].identifier if idents else None  # type: ignore[attr-defined]

    def step(self, n: int) -> None:
        """n samples of the loop (and of the identifier on each frame, if there is one)."""
        if self.identifier is None:
            self.loop.run(n)
            return
        fs = self.loop.stage.sample_rate_hz
        done = 0
        while done < n:
            frame = self.loop.run_frame(min(self.loop.frame_size, n - done))
            self.identifier.process(frame.k0, frame.applied_voltage, frame.displacement, fs)
            done += frame.n

    def record(self, n: int) -> Any:
        """The first n samples as one LoopFrame (identifier run on each frame too)."""
        from nanopos_plant.loop import LoopFrame

        if self.identifier is None:
            return self.loop.run(n)
        frames = []
        fs = self.loop.stage.sample_rate_hz
        while sum(f.n for f in frames) < n:
            frame = self.loop.run_frame(min(self.loop.frame_size, n - sum(f.n for f in frames)))
            self.identifier.process(frame.k0, frame.applied_voltage, frame.displacement, fs)
            frames.append(frame)
        return LoopFrame.concatenate(frames)

    def destroy(self) -> None:
        self.composed.destroy()


def best_rate(run: Callable[[], Any], n: int, repeats: int, cpu: list[float] | None = None) -> float:
    """Samples/s of `run()` (n samples) on the wall clock, best of `repeats`; the best rate per CPU
    second of this process is appended to `cpu` (a starved process shows it: the machine is shared)."""
    best = best_cpu = math.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        run()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    if cpu is not None:
        cpu.append(n / best_cpu if best_cpu > 0 else math.nan)
    return n / best


def samples_for(rate: float, seconds: float, frame: int, cap: int) -> int:
    """A run of about `seconds` at `rate`, in whole frames, at least 5 frames, at most `cap`."""
    n = int(rate * seconds) // frame * frame
    return int(min(max(n, 5 * frame), cap // frame * frame))


def identifier_copy(config: Any, reference: Any, fs: float) -> None:
    """(c) of DI + id.: the loop's reference, then the identifier kernel on the whole record at once."""
    from reference_loop import OUT_ROWS

    from nanopos_ident.frame_identifier import FrameIdentifier

    out, _ = reference.run()
    FrameIdentifier(config).process(0, out[OUT_ROWS.index("applied_voltage")], out[OUT_ROWS.index("displacement")], fs)


def measure_kernels(scheme: Scheme, params: Path, settings: Settings, result: Result) -> None:
    import rclpy
    from reference_loop import OUT_ROWS, SchemeReference

    names = ["stage", "trajectory", *result.nodes]
    rclpy.init(args=["scheme_throughput", "--ros-args", "--params-file", str(params), "--log-level", "warn",
                      "--disable-rosout-logs"])
    try:
        # the reference, from a first set of the nodes (its noise is drawn from their stage)
        first = Kernels(names)
        ref: SchemeReference | None = None
        loop0 = first.loop
        ident_config = first.identifier.config if first.identifier is not None else None
        try:
            ref_n = settings.check_samples
            ref = SchemeReference(loop0.stage, loop0.trajectory, loop0.feedforward, loop0.feedback,
                                  loop0.computational_delay, max(ref_n, 1))
            if ref.notes:
                result.note = "reference: " + "; ".join(ref.notes)
        except ValueError as error:
            result.ref_reason = str(error)
        finally:
            first.destroy()
        # (a) from k = 0 on a second, identical set: the numbers (c) must reproduce
        kernels = Kernels(names)
        loop = kernels.loop
        fs = loop.stage.sample_rate_hz
        n_check = settings.check_samples if ref is not None else 10 * loop.frame_size  # else a warm-up only
        rec = kernels.record(n_check)
        result.compiled = bool(loop.last_frame_compiled)
        result.reason = loop.compiled_unsupported_reason()
        if ref is not None:
            out, _ = ref.run()
            rows = {name: out[j] for j, name in enumerate(OUT_ROWS)}
            diffs = [float(np.max(np.abs(rows[name] - getattr(rec, name))) / max(np.max(np.abs(getattr(rec, name))),
                                                                              1e-300))
                     for name in ("u", "displacement")]
            result.max_rel_diff = max(diffs)
            result.check_samples = settings.check_samples
        # (a): size the run from a first timing, then best of `repeats`
        t0 = time.perf_counter()
        kernels.step(10 * loop.frame_size)
        rate0 = 10 * loop.frame_size / (time.perf_counter() - t0)
        n_a = samples_for(rate0, settings.seconds, loop.frame_size, settings.max_samples)
        timed_ref = None
        if ref is not None:
            first = Kernels(names)  # a fresh stage again for a reference of the timed length
            n_c = samples_for(max(rate0, 1e6), settings.seconds, loop.frame_size, settings.max_samples)
            try:
                timed_ref = SchemeReference(first.loop.stage, first.loop.trajectory, first.loop.feedforward,
                                            first.loop.feedback, first.loop.computational_delay, n_c)
            finally:
                first.destroy()
        def run_c() -> None:
            assert timed_ref is not None
            if ident_config is None:
                timed_ref.run()
            else:
                identifier_copy(ident_config, timed_ref, fs)

        rates_a: list[float] = []
        rates_c: list[float] = []
        cpu_a: list[float] = []
        for _ in range(settings.repeats):  # interleaved: a busy moment of the shared machine hits both
            rates_a.append(best_rate(lambda: kernels.step(n_a), n_a, 1, cpu_a))
            if timed_ref is not None:
                rates_c.append(best_rate(run_c, n_c, 1))
        result.compiled = result.compiled and bool(loop.last_frame_compiled)
        result.rate_a = max(rates_a)
        result.rate_a_cpu = max(cpu_a)
        result.rate_c = max(rates_c) if rates_c else math.nan
        # (d): the Python per-sample path of the same loop
        loop.compiled = False
        t0 = time.perf_counter()
        kernels.step(loop.frame_size)
        rate0 = loop.frame_size / (time.perf_counter() - t0)
        n_d = samples_for(rate0, settings.python_seconds, loop.frame_size, settings.max_samples)
        result.rate_d = best_rate(lambda: kernels.step(n_d), n_d, 1 if settings.repeats < 3 else 2)
        kernels.destroy()
    finally:
        rclpy.shutdown()


# ------------------------------------------------------------------------------------------
# (b): the composed ROS loop, its own process
# ------------------------------------------------------------------------------------------
RUNNING = re.compile(r"\[(\d+\.\d+)\] \[loop\]: composed loop running")
LOGGED = re.compile(r"\[(\d+\.\d+)\] \[")  # any ROS log line's wall-clock stamp


def measure_ros(params: Path, settings: Settings, result: Result, attempts: int = 3) -> None:
    """(b) and the start-up of one run (see the module docstring), each run in a private ROS domain
    of its own (nanopos_tools.testing.RosTestSession). The domain is another one if a loop of someone
    else's shows up in it (the domains of the tests of other runs on this machine are drawn from the
    same range): the measurement is repeated, at most `attempts` times."""
    from nanopos_tools.testing import RosTestSession

    for _ in range(attempts):
        session = RosTestSession()
        os.environ["ROS_DOMAIN_ID"] = str(session.domain_id)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        try:
            foreign = ros_attempt(params, settings, result, session)
        finally:
            session.close()
        if foreign is None:
            return
        said = f"ROS domain {session.domain_id}: {foreign}; measured again in another domain"
        result.note = f"{result.note}; {said}" if result.note else said
        result.rate_b = result.rate_b_cpu = math.nan
        result.startup = {}
    result.ros_error = f"another loop in each of {attempts} ROS domains tried: (b) not measured"


def ros_attempt(params: Path, settings: Settings, result: Result, session: Any) -> str | None:
    """One ROS run; returns what shows another loop's statistics in the domain (None: none did)."""
    import rclpy
    from foxglove_overhead import group_cpu_s

    from nanopos_msgs.msg import LoopStatistics
    from nanopos_plant.nodes import topics
    from nanopos_plant.nodes.lockstep import LockstepCallbackGroup

    topic = topics.axis_topic(AXIS, topics.DISPLAY_STATISTICS)
    rclpy.init()
    node = rclpy.create_node("scheme_throughput_bench")
    try:
        reader = node.create_subscription(LoopStatistics, topic, lambda _msg: None, topics.display_qos(),
                                          callback_group=LockstepCallbackGroup())
        launched_wall, launched = time.time(), time.monotonic()
        process = session.start_node("nanopos_bringup", "loop", "--params-file", str(params),
                                     "-p", "real_time_factor:=0.0")
        seen: list[tuple[float, int, float]] = []  # (arrival, samples, frame_compute_time_max_s)
        first_at = first_wall = math.inf
        cpu0: tuple[int, float] | None = None  # (messages seen, loop CPU seconds) at the window's start
        deadline = launched + 120.0
        publishers, counted = 0, 0.0
        while time.monotonic() < deadline:
            if time.monotonic() - counted > 0.1:  # a second loop publishing the statistics in this domain?
                publishers, counted = max(publishers, node.count_publishers(topic)), time.monotonic()
            got = reader.handle.take_message(LoopStatistics, False)
            if got is None:
                if not process.alive():
                    break
                time.sleep(0.002)
                continue
            now = time.monotonic()
            if not seen:
                first_at, first_wall = now, time.time()
                deadline = now + settings.warm_s + settings.window_s
            seen.append((now, int(got[0].samples), float(got[0].frame_compute_time_max_s)))
            if cpu0 is None and now >= first_at + settings.warm_s:
                cpu0 = (len(seen) - 1, group_cpu_s(process.process.pid))
        alive = process.alive()
        cpu1 = group_cpu_s(process.process.pid) if alive else math.nan
        publishers = max(publishers, node.count_publishers(topic))
        process.stop()
        output = process.output()
        match = RUNNING.search(output)
        if publishers > 1:
            return f"{publishers} publishers of {topic}"
        if seen and (match is None or float(match.group(1)) > first_wall):
            return "loop statistics arrived before this loop ran"
        if not seen:
            result.ros_error = ("no loop statistics within 120 s" if alive else "the loop exited") + \
                ": " + " | ".join(output.strip().splitlines()[-3:])
            return None
        window = seen[cpu0[0]:] if cpu0 is not None else []
        if len(window) < 2:
            result.ros_error = f"only {len(window)} statistics messages in the window (loop alive: {alive})"
        else:
            (t0, k0, _), (t1, k1, _) = window[0], window[-1]
            result.rate_b = (k1 - k0) / (t1 - t0)
            if cpu0 is not None and cpu1 > cpu0[1]:
                result.rate_b_cpu = (k1 - k0) / (cpu1 - cpu0[1])
        result.startup = {"first_statistics_s": first_at - launched, "first_frame_compute_s": seen[0][2]}
        if match:
            result.startup["loop_running_s"] = float(match.group(1)) - launched_wall
        stamps = [float(m.group(1)) for m in LOGGED.finditer(output)]
        if stamps:  # the stage's 'stage ready': python, rclpy, nanopos imported, the loop and stage nodes made
            result.startup["first_log_line_s"] = min(stamps) - launched_wall
        return None
    finally:
        node.destroy_node()
        rclpy.shutdown()


# ------------------------------------------------------------------------------------------
# the table
# ------------------------------------------------------------------------------------------
def fmt(rate: float) -> str:
    return "n/a" if not math.isfinite(rate) else f"{rate:,.0f}"


def verdicts(r: Result) -> list[tuple[bool, str]]:
    target = REAL_TIME_FACTOR * r.fs
    if r.kernel_error:
        return [(r.rate_b >= target, f"{r.label}: (b) composed ROS loop >= {REAL_TIME_FACTOR:g}x real time at "
                                     f"{r.fs / 1e3:g} kHz, {target:,.0f} samples/s ({fmt(r.rate_b)})"),
                (False, f"{r.label}: (b) within {ROS_WITHIN:.0%} of (a): (a) not measured"),
                (False, f"{r.label}: (a) compiled >= {REF_FRACTION:.0%} of (c): (a) not measured")]
    lines = [(r.rate_b >= target, f"{r.label}: (b) composed ROS loop >= {REAL_TIME_FACTOR:g}x real time at "
                                  f"{r.fs / 1e3:g} kHz, {target:,.0f} samples/s ({fmt(r.rate_b)})"),
             (r.rate_b >= (1 - ROS_WITHIN) * r.rate_a,
              f"{r.label}: (b) within {ROS_WITHIN:.0%} of (a) ({r.rate_b / r.rate_a:.1%} of it)")]
    if not r.compiled:
        lines.append((False, f"{r.label}: (a) compiled >= {REF_FRACTION:.0%} of (c): (a) ran the Python path "
                             f"({r.reason})"))
    elif not math.isfinite(r.rate_c):
        lines.append((False, f"{r.label}: (a) compiled >= {REF_FRACTION:.0%} of (c): no reference ({r.ref_reason})"))
    else:
        lines.append((r.rate_a >= REF_FRACTION * r.rate_c,
                      f"{r.label}: (a) compiled >= {REF_FRACTION:.0%} of (c) ({r.rate_a / r.rate_c:.1%})"))
    return lines


def print_table(results: list[Result]) -> list[tuple[bool, str]]:
    print(f"{'scheme':9} {'fs kHz':>6} {'(a) path':9} {'(a) ClosedLoop':>15} {'(b) ROS loop':>13} "
          f"{'(c) reference':>14} {'(d) Python':>11} {'b/a':>6} {'a/c':>6} {'b x RT':>7}")
    checks: list[tuple[bool, str]] = []
    for r in results:
        path = "compiled" if r.compiled else "Python"
        ba = f"{r.rate_b / r.rate_a:6.2f}" if math.isfinite(r.rate_b) else "   n/a"
        ac = f"{r.rate_a / r.rate_c:6.2f}" if math.isfinite(r.rate_c) else "   n/a"
        rt = f"{r.rate_b / r.fs:7.2f}" if math.isfinite(r.rate_b) else "    n/a"
        print(f"{r.label:9} {r.fs / 1e3:6g} {path:9} {fmt(r.rate_a):>15} {fmt(r.rate_b):>13} {fmt(r.rate_c):>14} "
              f"{fmt(r.rate_d):>11} {ba} {ac} {rt}")
        checks += verdicts(r)
    print()
    for r in results:
        print(f"{r.label}: nodes {', '.join(r.nodes)}; last_frame_compiled {r.compiled}; "
              f"compiled_unsupported_reason(): {r.reason}")
        if r.kernel_error:
            print(f"    (a), (c), (d) not measured: {r.kernel_error}")
        if math.isfinite(r.max_rel_diff):
            print(f"    reference vs (a) over {r.check_samples} samples from k = 0: max relative difference of u "
                  f"and y_m {r.max_rel_diff:.1e}")
        else:
            print(f"    reference: n/a ({r.ref_reason})")
        if math.isfinite(r.rate_b_cpu):
            print(f"    per CPU second: (a) {fmt(r.rate_a_cpu)}, (b) {fmt(r.rate_b_cpu)} samples, b/a "
                  f"{r.rate_b_cpu / r.rate_a_cpu:.2f} (what the loads of the shared machine leave out)")
        if r.note:
            print(f"    {r.note}")
        if r.ros_error:
            print(f"    ROS run: {r.ros_error}")
        if r.startup:
            s = r.startup
            running = f"{s['loop_running_s']:.2f} s" if "loop_running_s" in s else "(line not found)"
            first = f"{s['first_log_line_s']:.2f} s" if "first_log_line_s" in s else "(none)"
            print(f"    ROS start-up: process start -> first log line {first}, -> 'composed loop running' {running}, "
                  f"-> first statistics message {s['first_statistics_s']:.2f} s; first frame's compute "
                  f"{s['first_frame_compute_s']:.2f} s")
    return checks


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a ~30 s pass (shorter timings and ROS windows)")
    parser.add_argument("--schemes", default=",".join(s.key for s in SCHEMES),
                        help=f"comma-separated subset of {', '.join(s.key for s in SCHEMES)}")
    parser.add_argument("--check-samples", type=int, default=None, help="samples of the (c) vs (a) check")
    parser.add_argument("--window-s", type=float, default=None, help="(b): measuring window, wall seconds")
    parser.add_argument("--seconds", type=float, default=None, help="wall seconds per timed repeat of (a), (c), (d)")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--strict", action="store_true", help="exit 1 when a target fails (default: only when "
                        "something could not be measured)")
    args = parser.parse_args(argv)
    if not os.environ.get("NANOPOS_ENV_SOURCED"):
        print("source env.sh first (the benchmark starts the installed nodes)", file=sys.stderr)
        return 2
    by_key = {s.key: s for s in SCHEMES}
    wanted = [k.strip() for k in args.schemes.split(",") if k.strip()]
    unknown = [k for k in wanted if k not in by_key]
    if unknown or not wanted:
        print(f"--schemes: unknown {', '.join(unknown) or '(none given)'}; choose from {', '.join(by_key)}",
              file=sys.stderr)
        return 2
    settings = (Settings(seconds=0.12, python_seconds=0.12, repeats=2, check_samples=5_000, window_s=1.0, warm_s=0.5)
                if args.quick else
                Settings(seconds=0.4, python_seconds=0.4, repeats=3, check_samples=20_000, window_s=3.0, warm_s=1.0))
    if args.check_samples is not None:
        settings.check_samples = max(1, args.check_samples)
    if args.window_s is not None:
        settings.window_s = args.window_s
    if args.seconds is not None:
        settings.seconds = settings.python_seconds = args.seconds

    import numba

    from nanopos_tools.experiment import run_parameters
    from nanopos_tools.testing import next_domain_id

    os.environ["ROS_DOMAIN_ID"] = str(next_domain_id())  # (a)'s nodes in this process: a private domain too
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    print(f"python {sys.version.split()[0]}, numpy {np.__version__}, numba {numba.__version__}; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} (shared machine: best of "
          f"{settings.repeats}); {'--quick' if args.quick else 'full'} pass, ROS window {settings.window_s:g} s")
    started = time.perf_counter()
    results: list[Result] = []
    with tempfile.TemporaryDirectory(prefix="scheme-throughput-") as tmp:
        for key in wanted:
            scheme = by_key[key]
            params, experiment, run = parameter_file(scheme, Path(tmp))
            document = run_parameters(experiment, run, False)
            fs = float(document["/**/trajectory"]["ros__parameters"]["sample_rate_hz"])
            result = Result(scheme.key, scheme.label, fs, list(run.nodes))
            try:
                measure_kernels(scheme, params, settings, result)
            except Exception as error:  # noqa: BLE001 - one scheme's failure is reported, the others run
                result.kernel_error = f"{type(error).__name__}: {error}"
            measure_ros(params, settings, result)
            results.append(result)
            print(f"  {scheme.label}: done ({time.perf_counter() - started:.0f} s)", flush=True)
    print()
    checks = print_table(results)
    print(f"\nload average at the end: {os.getloadavg()[0]:.1f}; whole bench {time.perf_counter() - started:.0f} s")
    for ok, text in checks:
        print(f"{'PASS' if ok else 'FAIL'}  {text}")
    if args.json is not None:
        args.json.write_text(json.dumps({"settings": dataclasses.asdict(settings),
                                         "results": [dataclasses.asdict(r) for r in results]}, indent=1))
    failed_to_measure = [r.label for r in results if r.kernel_error or r.ros_error]
    if failed_to_measure:
        print(f"not measured: {', '.join(failed_to_measure)} (see above)")
        return 1
    # the targets are reported above; they fail while schemes still run the Python path, which must
    # not stop `make bench` (it runs every bench in turn, stopping at a non-zero exit): --strict
    return 1 if args.strict and not all(ok for ok, _ in checks) else 0


if __name__ == "__main__":
    sys.exit(main())
