"""Experiments: a YAML file names the stage, signal chain, reference, scheme(s), duration, events
and recording; `run_experiment` runs each scheme as a real ROS 2 loop (the `loop` container of
nanopos_bringup, composed by default or distributed), records it with the recorder node, analyses
the bag and writes a report.

```yaml
name: demo_di_triangle                 # bags/<name>-<timestamp>/
description: DI control of the Table 3.1 stage, 80 Hz 1 µm triangle (§3.5)
duration_s: 0.25                       # simulated time per run
mode: composed                         # composed | distributed
axis: x                                # topic namespace /<axis>/...
stage: {preset: table_3_1, seed: 1}    # stage node parameters (any of `nanopos param list /stage`)
trajectory: {trajectory: modified_triangle, frequency_hz: 80.0, amplitude_m: 1.0e-6}
runs:                                  # one recorded run per entry
  - name: di
    nodes: [di_controller]             # feed-forward / feedback nodes of this run
    parameters: {di_controller: {integral_gain: 6.68e10, filter_cutoff_hz: 2150.0}}
    stage: {...}                       # optional per-run stage/trajectory overrides
  - name: tuned
    nodes: [di_controller]
    parameters_file: di.yaml           # e.g. from `nanopos tune di --write-params di.yaml` (its plant
                                       # included); the run's own parameters/stage override it
events:                                # stage events at simulated times (every run)
  - {at_s: 0.1, event: payload_off}
record: {topics: all}                  # all, or a list of topics
analysis: {skip_s: 0.05}               # settle time left out of the metrics
```

`quick:` (optional) holds overrides used with `--quick` (e.g. a shorter duration) so CI runs the
same file at a smaller size.

Every run gets a verdict (`RunResult.status`, `reason`, `verdict`; summary.json, the table and
`--json`): `ok`, `saturated`, `data lost`, `diverged` or `failed` (nanopos_tools.analysis.verdict),
from the processes' exit codes and the analysis of its bag. The stage parameters of the run are
copied into the bag (`<bag>/parameters.yaml`) so the analysis counts against the limits the run
used. A file that cannot be written (a full disk) gives `failed` with the reason, never a traceback.
"""
from __future__ import annotations

import copy
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nanopos_plant.stage_events import EVENTS  # the stage node's events, checked before anything starts
from nanopos_tools.names import did_you_mean, unknown_message

MODES = ("composed", "distributed")
_TOP = {"name", "description", "duration_s", "mode", "axis", "stage", "trajectory", "runs", "events", "record",
        "analysis", "quick", "frame_size", "expect", "reproduces"}
_RUN = {"name", "nodes", "parameters", "parameters_file", "stage", "trajectory", "description", "expect"}
# the nodes every loop has (the loop container adds them; a run's `nodes` lists the others)
LOOP_NODES = ("stage", "trajectory")


class ExperimentError(ValueError):
    """An experiment file that cannot run as written (the message names the field)."""


@dataclass
class RunSpec:
    name: str
    nodes: list[str]
    parameters: dict[str, dict[str, Any]]
    stage: dict[str, Any]
    trajectory: dict[str, Any]
    description: str = ""
    expect: dict[str, float] = field(default_factory=dict)  # the thesis' values of analysis metrics


@dataclass
class Experiment:
    name: str
    description: str
    duration_s: float
    mode: str
    axis: str
    runs: list[RunSpec]
    events: list[dict[str, Any]] = field(default_factory=list)
    record_topics: list[str] | None = None  # None: all of the run's topics
    skip_s: float = 0.0
    frame_size: int = 100
    path: Path | None = None
    reproduces: str = ""
    notes: list[str] = field(default_factory=list)  # what the file gives that the runs do not use


def _merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _float(value: Any, where: str, minimum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ExperimentError(f"{where}: expected a number, got {value!r}")
    if minimum is not None and value < minimum:
        raise ExperimentError(f"{where}: must be ≥ {minimum}, got {value}")
    return float(value)


def _params(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ExperimentError(f"{where}: expected a mapping of parameter: value")
    # Floats stay floats on the wire: an int in a float parameter is rejected by rclpy, so keep
    # what the user wrote but turn 1e-6-style strings YAML left as text into numbers.
    out = {}
    for key, item in value.items():
        if isinstance(item, str):
            try:
                item = float(item) if any(c in item for c in ".eE") and item[0] in "+-.0123456789" else item
            except ValueError:
                pass
        out[str(key)] = item
    return out


def _check_loop_node(name: str, where: str) -> None:
    """A run's node: a nanopos node executable that the loop container can compose."""
    from nanopos_tools.names import UnknownNameError, check_node, node_names

    if name in LOOP_NODES:
        raise ExperimentError(f"{where}: {name} is in every loop already; list only the other nodes")
    try:
        check_node(name, "no node")
    except UnknownNameError as error:
        raise ExperimentError(f"{where}: {error}") from None
    from nanopos_tools.names import composable

    if not composable(name):
        others = [n for n in node_names() if composable(n) and n not in LOOP_NODES]
        raise ExperimentError(f"{where}: {name} cannot run in a loop (no NODE_CLASS); loop nodes: {', '.join(others)}")


def _declared(node: str, values: dict[str, Any], where: str) -> dict[str, Any]:
    """`values` checked against the parameters `node` declares (names, types, ranges), as
    `nanopos_tools.names.check_parameters`: an unknown name is refused with the known ones."""
    from nanopos_tools.names import check_parameters

    try:
        return check_parameters(node, values, where)
    except ValueError as error:
        raise ExperimentError(str(error)) from None


def unused_sections(document: dict[str, Any], nodes: list[str]) -> list[str]:
    """The sections of a parameter file that give no node of `nodes` anything (`file_values` reads
    `/**`, the wildcard sections that match, `/<node>` and `<node>`; experiment nodes are in the
    root namespace, so a namespace's sections never apply)."""
    from nanopos_tools.cli.param import wildcard_match

    unused = []
    for key in document:
        name = str(key)
        if name == "/**":
            continue
        if "*" in name:
            if not any(wildcard_match(name, f"/{node}") for node in nodes):
                unused.append(name)
        elif name.lstrip("/") not in nodes or name.count("/") > 1:
            unused.append(name)
    return unused


def _parameters_file(value: Any, experiment_path: Path | None, nodes: list[str], where: str,
                     notes: list[str] | None = None) -> dict[str, Any]:
    """{node: values} of a ROS 2 parameter file (e.g. `nanopos tune --write-params`) for the run's
    nodes (sections `/**/<node>`, `/<node>`, `<node>`, `/**`), a relative path taken from the
    experiment file's folder. Its names are checked like the run's own (unknown ones refused); the
    sections no node of the run reads are said in `notes` (not used)."""
    from nanopos_plant.models import safe_files
    from nanopos_tools.cli.param import file_values

    if not isinstance(value, str) or not value:
        raise ExperimentError(f"{where}: expected the path of a ROS 2 parameter file")
    file = Path(value)
    if not file.is_absolute() and experiment_path is not None:
        file = experiment_path.parent / file
    try:
        document = safe_files.load_yaml_file(file, "parameter file")
    except safe_files.SafeFileError as error:
        raise ExperimentError(f"{where}: {error}") from error
    found: dict[str, Any] = {}
    for node in nodes:
        try:
            found[node] = _params(file_values(document, f"/{node}"), f"{where} ({node})")
        except ValueError:
            continue  # no section for this node
    if not found:
        raise ExperimentError(f"{where}: {file} has no section for any node of the run ({', '.join(nodes)})")
    unused = unused_sections(document, nodes) if isinstance(document, dict) else []
    if unused and notes is not None:
        notes.append(f"{where}: {file}: section(s) {', '.join(unused)} not used: no node of the run by that "
                     f"name (its nodes: {', '.join(nodes)})")
    for values in found.values():
        if isinstance(values.get("plant_preset"), str) and values["plant_preset"].endswith((".yaml", ".yml")):
            values["plant_preset"] = str((file.parent / values["plant_preset"]).resolve())
    stage = found.get("stage", {})
    if isinstance(stage.get("preset"), str) and stage["preset"].endswith((".yaml", ".yml")):
        stage["preset"] = str((file.parent / stage["preset"]).resolve())
    return found


def parse_experiment(data: Any, path: Path | None = None, quick: bool = False) -> Experiment:
    """Validate an experiment mapping (from YAML); ExperimentError names the bad field."""
    if not isinstance(data, dict):
        raise ExperimentError("an experiment file is a mapping (name, duration_s, stage, trajectory, runs, ...)")
    unknown = set(data) - _TOP
    if unknown:
        raise ExperimentError(unknown_message("no field", sorted(unknown)[0], _TOP))
    if "quick" in data and not isinstance(data["quick"] or {}, dict):
        raise ExperimentError("quick: expected a mapping of overrides (e.g. {duration_s: 0.1})")
    bad_quick = set(data.get("quick") or {}) - (_TOP - {"quick"})
    if bad_quick:
        raise ExperimentError("quick: " + unknown_message("no field", sorted(bad_quick)[0], _TOP - {"quick"}))
    if quick and data.get("quick"):
        data = _merge({k: v for k, v in data.items() if k != "quick"}, data["quick"])
    name = data.get("name") or (path.stem if path else None)
    if not name or not str(name).replace("_", "").replace("-", "").isalnum():
        raise ExperimentError(f"name: expected letters, digits, '-' or '_', got {name!r}")
    mode = data.get("mode", "composed")
    if mode not in MODES:
        raise ExperimentError(f"mode: must be one of {', '.join(MODES)}, got {mode!r}")
    duration = _float(data.get("duration_s"), "duration_s", 1e-6) if "duration_s" in data else None
    if duration is None:
        raise ExperimentError("duration_s: missing (simulated seconds per run)")
    stage = _declared("stage", _params(data.get("stage"), "stage"), "stage")
    trajectory = _declared("trajectory", _params(data.get("trajectory"), "trajectory"), "trajectory")
    runs_data = data.get("runs")
    if not isinstance(runs_data, list) or not runs_data:
        raise ExperimentError("runs: expected a non-empty list of runs (each with name and nodes)")
    runs = []
    notes: list[str] = []
    for index, run in enumerate(runs_data):
        where = f"runs[{index}]"
        if not isinstance(run, dict):
            raise ExperimentError(f"{where}: expected a mapping with name and nodes")
        bad = set(run) - _RUN
        if bad:
            raise ExperimentError(f"{where}: " + unknown_message("no run field", sorted(bad)[0], _RUN))
        run_name = run.get("name")
        if not run_name or not str(run_name).replace("_", "").replace("-", "").isalnum():
            raise ExperimentError(f"{where}.name: expected letters, digits, '-' or '_', got {run_name!r}")
        nodes = run.get("nodes", [])
        if not isinstance(nodes, list) or not all(isinstance(n, str) for n in nodes):
            raise ExperimentError(f"{where}.nodes: expected a list of node names, e.g. [di_controller]")
        for node_name in nodes:
            _check_loop_node(node_name, f"{where}.nodes")
        if len(set(nodes)) != len(nodes):
            raise ExperimentError(f"{where}.nodes: lists a node twice: {', '.join(nodes)}")
        parameters = run.get("parameters") or {}
        if not isinstance(parameters, dict):
            raise ExperimentError(f"{where}.parameters: expected node: {{parameter: value}}")
        for node_name in parameters:
            if node_name not in nodes and node_name not in LOOP_NODES:
                hint = did_you_mean(str(node_name), [*LOOP_NODES, *nodes])
                raise ExperimentError(f"{where}.parameters.{node_name}: not a node of this run{hint}; its nodes: "
                                      f"{', '.join([*LOOP_NODES, *nodes])}")
        node_parameters = {str(k): _params(v, f"{where}.parameters.{k}") for k, v in parameters.items()}
        from_file: dict[str, Any] = {}
        if run.get("parameters_file") is not None:  # a tuned file's sections, under the run's own values
            from_file = _parameters_file(run["parameters_file"], path, [*LOOP_NODES, *nodes],
                                         f"{where}.parameters_file", notes)
            for node in nodes:
                if node in from_file:
                    node_parameters[node] = _merge(from_file[node], node_parameters.get(node, {}))
        # parameters.stage / parameters.trajectory are the same as the run's stage: / trajectory:; the
        # file's stage and trajectory sections go above the experiment's and under the run's own
        run_stage = _merge(_merge(_merge(stage, from_file.get("stage", {})),
                                  _params(run.get("stage"), f"{where}.stage")),
                           node_parameters.pop("stage", {}))
        run_trajectory = _merge(_merge(_merge(trajectory, from_file.get("trajectory", {})),
                                       _params(run.get("trajectory"), f"{where}.trajectory")),
                                node_parameters.pop("trajectory", {}))
        runs.append(RunSpec(
            name=str(run_name), nodes=list(nodes),
            parameters={k: _declared(k, v, f"{where}.parameters.{k}") for k, v in node_parameters.items()},
            stage=_declared("stage", run_stage, f"{where}.stage" if "stage" in run else "stage"),
            trajectory=_declared("trajectory", run_trajectory,
                                 f"{where}.trajectory" if "trajectory" in run else "trajectory"),
            description=str(run.get("description", "")),
            expect={str(k): _float(v, f"{where}.expect.{k}") for k, v in (run.get("expect") or {}).items()}))
    if len({r.name for r in runs}) != len(runs):
        raise ExperimentError("runs: names must be unique")
    events = []
    for index, event in enumerate(data.get("events") or []):
        where = f"events[{index}]"
        if not isinstance(event, dict) or "at_s" not in event or "event" not in event:
            raise ExperimentError(f"{where}: expected {{at_s: SECONDS, event: NAME}}")
        if event["event"] not in EVENTS:
            raise ExperimentError(f"{where}.event: " + unknown_message("unknown", str(event["event"]), EVENTS))
        bad = set(event) - {"at_s", "event", "value"}
        if bad:
            raise ExperimentError(f"{where}: " + unknown_message("no event field", sorted(bad)[0],
                                                                  ("at_s", "event", "value")))
        at = _float(event["at_s"], f"{where}.at_s", 0.0)
        if at >= duration:
            raise ExperimentError(f"{where}.at_s: {at} s is not before the end of the run ({duration} s)")
        value = float(event.get("value", 0.0))
        if event["event"] == "saturate" and not value > 0:
            raise ExperimentError(f"{where}.value: saturate needs the command limit in V (> 0), got {value}")
        events.append({"at_s": at, "event": event["event"], "value": value})
    record = data.get("record") or {"topics": "all"}
    for section, known in (("record", ("topics",)), ("analysis", ("skip_s",))):
        given = data.get(section) or {}
        if not isinstance(given, dict):
            raise ExperimentError(f"{section}: expected a mapping with {', '.join(known)}")
        for key in given:
            if key not in known:
                raise ExperimentError(f"{section}: " + unknown_message("no field", str(key), known))
    topics = record.get("topics", "all") if isinstance(record, dict) else None
    if topics != "all" and not (isinstance(topics, list) and all(isinstance(t, str) for t in topics)):
        raise ExperimentError("record.topics: 'all' or a list of topic names")
    analysis = data.get("analysis") or {}
    skip = _float(analysis.get("skip_s", 0.0), "analysis.skip_s", 0.0)
    if skip >= duration:
        raise ExperimentError(f"analysis.skip_s: {skip} s leaves nothing of a {duration} s run to analyse")
    frame_size = data.get("frame_size", 100)
    if isinstance(frame_size, bool) or not isinstance(frame_size, int) or frame_size < 1:
        raise ExperimentError(f"frame_size: expected a positive whole number, got {frame_size!r}")
    if not quick and data.get("quick"):
        try:  # `check` without --quick also refuses what `run --quick` would
            parse_experiment(data, path, quick=True)
        except ExperimentError as error:
            raise ExperimentError(f"with the quick: overrides: {error}") from None
    return Experiment(name=str(name), description=str(data.get("description", "")), duration_s=duration,
                      mode=mode, axis=str(data.get("axis", "x")), runs=runs, events=events,
                      record_topics=None if topics == "all" else list(topics), skip_s=skip,
                      frame_size=frame_size, path=path, reproduces=str(data.get("reproduces", "")),
                      notes=notes)


def load_experiment(path: str | Path, quick: bool = False) -> Experiment:
    path = Path(path)
    from nanopos_tools.shipped import load_yaml

    data = load_yaml(path, ExperimentError, "experiment")
    try:
        return parse_experiment(data, path, quick)
    except ExperimentError as error:
        raise ExperimentError(f"experiment file {path}: {error}") from None


def shipped_experiments() -> dict[str, Path]:
    """The experiments shipped in nanopos_bringup (share/…/experiments, or the source tree)."""
    from nanopos_tools.shipped import shipped_files

    return shipped_files("experiments")


def resolve_experiment(name_or_path: str) -> Path:
    from nanopos_tools.shipped import resolve_shipped

    path = resolve_shipped("experiments", name_or_path)
    if path is not None:
        return path
    shipped = shipped_experiments()
    raise ExperimentError(f"no experiment file {name_or_path!r} (shipped: {', '.join(shipped) or 'none'})")


# -- running ------------------------------------------------------------------------------------

def _full_name(axis: str, node: str) -> str:
    return f"/**/{node}"


def run_parameters(experiment: Experiment, run: RunSpec, recording: bool) -> dict[str, Any]:
    """The ROS 2 parameter file of one run: every node of the loop, keyed by node name."""
    fs_stage = dict(run.stage)
    fs_stage.setdefault("axis", experiment.axis)
    fs_stage.setdefault("frame_size", experiment.frame_size)
    if recording:
        fs_stage.setdefault("wait_for_subscriptions", 1)
    if experiment.events:
        fs_stage["scheduled_events"] = [f"{e['at_s']!r}:{e['event']}:{e['value']!r}" for e in experiment.events]
    if experiment.mode == "distributed":
        fs_stage.setdefault("duration_s", experiment.duration_s)
    # Every node of the loop runs at the stage's sample rate and checks its gains against the stage.
    preset = str(fs_stage.get("preset", "table_3_1"))
    sample_rate = float(fs_stage.get("sample_rate_hz", _preset_sample_rate(preset)))
    trajectory = dict(run.trajectory)
    trajectory.setdefault("axis", experiment.axis)
    trajectory.setdefault("frame_size", experiment.frame_size)
    trajectory.setdefault("sample_rate_hz", sample_rate)
    document: dict[str, Any] = {
        _full_name(experiment.axis, "stage"): {"ros__parameters": fs_stage},
        _full_name(experiment.axis, "trajectory"): {"ros__parameters": trajectory},
        _full_name(experiment.axis, "loop"): {"ros__parameters": {
            "nodes": ["stage", "trajectory", *run.nodes], "duration_s": experiment.duration_s,
            "mode": experiment.mode}},
    }
    for node in run.nodes:
        params = dict(run.parameters.get(node, {}))
        params.setdefault("axis", experiment.axis)
        params.setdefault("sample_rate_hz", sample_rate)
        params.setdefault("frame_size", experiment.frame_size)
        params.setdefault("plant_preset", preset)  # ignored by nodes without a closed-loop check
        document[_full_name(experiment.axis, node)] = {"ros__parameters": params}
    return document


def run_parameters_text(experiment: Experiment, run: RunSpec, recording: bool) -> str:
    """`run_parameters` as the text of the run's parameter file, written by the one parameter-file
    writer (`nanopos_tools.cli.param`): rcl, rclpy and `nanopos param load` read it with the same types."""
    from nanopos_tools.cli.param import dump_nodes_text

    return dump_nodes_text(run_parameters(experiment, run, recording))


def _preset_sample_rate(name_or_path: str) -> float:
    from nanopos_plant.models.stage_file import StageFileError, resolve_stage

    try:
        return float(resolve_stage(name_or_path).preset.sample_rate_hz)
    except StageFileError as error:
        raise ExperimentError(f"stage.preset: {error}") from None


def _topics(experiment: Experiment) -> list[str]:
    if experiment.record_topics is not None:
        return experiment.record_topics
    a = "/" + experiment.axis
    return [f"{a}/reference", f"{a}/measurement", f"{a}/actuation", f"{a}/loop_statistics", f"{a}/stage_events",
            f"{a}/estimates", f"{a}/hysteresis", "/clock", "/diagnostics"]


def _stop(process: subprocess.Popen, timeout_s: float = 10.0) -> int:
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if process.poll() is not None:
            break
        try:
            os.killpg(process.pid, signum)
        except ProcessLookupError:
            break
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            continue
    return process.returncode if process.returncode is not None else -1


@dataclass
class RunResult:
    """One run: its bag, the processes' exit codes, the metrics and the verdict (`status` is one
    of analysis.verdict.VERDICTS; `reason` says why, with the counts in `verdict`)."""

    name: str
    bag: Path
    exit_code: int
    wall_s: float
    metrics: dict[str, Any] = field(default_factory=dict)
    error: str = ""
    status: str = "failed"
    reason: str = ""
    verdict: dict[str, Any] = field(default_factory=dict)
    recorder_exit_code: int | None = None


@dataclass
class ExperimentResult:
    experiment: Experiment
    folder: Path
    runs: list[RunResult]
    report: Path | None = None
    error: str = ""  # the experiment itself could not go on (e.g. a full disk)

    @property
    def status(self) -> str:
        from nanopos_tools.analysis.verdict import FAILED, worst

        return FAILED if self.error or not self.runs else worst(r.status for r in self.runs)

    def as_json(self) -> dict[str, Any]:
        return {"experiment": self.experiment.name, "folder": str(self.folder), "mode": self.experiment.mode,
                "duration_s": self.experiment.duration_s, "status": self.status, "error": self.error or None,
                "report": str(self.report) if self.report else None,
                "runs": [{"name": r.name, "bag": str(r.bag), "status": r.status, "reason": r.reason or None,
                          "exit_code": r.exit_code, "recorder_exit_code": r.recorder_exit_code, "wall_s": r.wall_s,
                          "error": r.error or None, "verdict": r.verdict, "metrics": r.metrics} for r in self.runs]}


def _nanopos() -> list[str]:
    return [sys.executable, "-m", "nanopos_tools.cli.main"]


def _one_line(error: BaseException) -> str:
    if isinstance(error, OSError) and error.strerror:
        where = f" ({error.filename})" if error.filename else ""
        return f"{error.strerror}{where}"
    return f"{type(error).__name__}: {error}"


def _died_nodes(log_text: str) -> dict[str, int]:
    """Nodes the distributed loop saw exit during the run ("[loop]: NAME exited with CODE")."""
    import re

    found: dict[str, int] = {}
    for match in re.finditer(r"\[loop\]: (\S+) exited with (-?\d+)", log_text):
        if match.group(1) != "stage":  # "the stage exited with" is the loop's normal end
            found.setdefault(match.group(1), int(match.group(2)))
    return found


def _loop_reached(log_text: str) -> int | None:
    """The sample the loop's log says it reached its duration at ("duration D s reached at sample N")."""
    import re

    found = re.findall(r"duration \S+ s reached at sample (\d+)", log_text)
    return int(found[-1]) if found else None


def _stopped_is_lost(recorded: Any, log_text: str) -> Any:
    """A bag that ends before the samples the loop's log says it ran: the recorder lost the end (data
    lost), the loop did not stop; the "loop stopped" finding of the recorded data is replaced."""
    from nanopos_tools.analysis.verdict import DATA_LOST, FAILED, Finding

    reached = _loop_reached(log_text)
    if reached is None:
        return recorded
    findings = []
    for f in recorded.findings:
        if f.status == FAILED and "expected_samples" in f.counts and f.counts.get("samples", reached) < reached:
            f = Finding(DATA_LOST, f"the bag ends at sample {f.counts['samples']} of {f.counts['expected_samples']}, "
                                   f"but the loop ran to sample {reached} (its log): the recorder lost the rest",
                        {**f.counts, "loop_reached_sample": reached})
        findings.append(f)
    recorded.findings = findings
    return recorded


def _judge(result: RunResult, bag: Path, experiment: Experiment, record: bool, analyse: bool,
           log_text: str, say: Callable[[str], None], label: str) -> None:
    """The run's verdict: the processes (exit codes, nodes the loop saw die) and the bag's analysis."""
    from nanopos_tools.analysis.analyze import RunShorterThanSkip
    from nanopos_tools.analysis.verdict import DATA_LOST, FAILED, OK, Verdict, process_verdict

    verdict = process_verdict({"loop": result.exit_code, "recorder": result.recorder_exit_code})
    for node, code in _died_nodes(log_text).items():
        verdict.add(FAILED, f"{node} exited with {code} during the run", **{f"{node}_exit_code": code})
    if record and analyse and bag.is_dir() and ((bag / "metadata.yaml").exists() or any(bag.glob("*.mcap"))):
        say(f"{label}: analysing {bag}")
        try:
            result.metrics = _analyse(bag, experiment.skip_s)
            recorded = Verdict()
            for finding in (result.metrics.get("verdict") or {}).get("findings", []):
                recorded.add(finding["status"], finding["reason"], **finding.get("counts", {}))
            recorded.checked = list((result.metrics.get("verdict") or {}).get("checked", []))
            recorded.not_checked = list((result.metrics.get("verdict") or {}).get("not_checked", []))
            verdict.merge(_stopped_is_lost(recorded, log_text))
        except RunShorterThanSkip as short:  # a truncated bag is lost data, not a failed analysis
            verdict.merge(_stopped_is_lost(short.verdict, log_text))
            verdict.not_checked.append(f"tracking metrics: {short}")
            if verdict.status not in (DATA_LOST, OK) and not any(  # the run itself was this short
                    f.status == DATA_LOST for f in verdict.findings):
                result.error = f"analysis failed: {_one_line(short)}"
                verdict.add(FAILED, result.error)
        except Exception as error:  # noqa: BLE001 - a failed analysis is reported with the run
            result.error = f"analysis failed: {_one_line(error)}"
            verdict.add(FAILED, result.error)
    elif record:
        verdict.add(FAILED, f"no bag was recorded at {bag}")
    elif analyse:
        verdict.not_checked.append("the recorded data (record: false)")
    result.verdict = verdict.to_dict()
    result.status = verdict.status
    result.reason = verdict.reason
    if result.metrics:
        result.metrics["status"] = result.status  # the document says what the run's verdict is
        result.metrics["verdict"] = result.verdict
    if result.status != OK:
        say(f"{label}: {result.status.upper()} ({result.reason})")


def run_experiment(experiment: Experiment, bags_dir: str | Path = "bags",
                   progress: Callable[[str], None] | None = None, record: bool = True,
                   analyse: bool = True) -> ExperimentResult:
    """Run every run of `experiment` as a ROS 2 loop, recorded and analysed; see the module doc.

    Every run gets a verdict (RunResult.status, .reason): `ok`, `saturated`, `diverged`,
    `data lost` or `failed` (analysis.verdict). A file that cannot be written (a full disk) ends
    the experiment with the verdict `failed` and the reason; summary.json is still written where
    possible, and `ExperimentResult.error` says when even that failed."""
    say = progress or (lambda line: None)
    folder = Path(bags_dir) / f"{experiment.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    outcome = ExperimentResult(experiment, folder, [])
    try:
        folder.mkdir(parents=True, exist_ok=False)
        (folder / "experiment.yaml").write_text(
            experiment.path.read_text(encoding="utf-8") if experiment.path else "", encoding="utf-8")
        for index, run in enumerate(experiment.runs, 1):
            result = _run_one(experiment, run, index, folder, say, record, analyse)
            outcome.runs.append(result)
            if result.exit_code == 130:
                break
        if record and analyse and any(r.metrics for r in outcome.runs):
            try:
                outcome.report = _report([r.bag for r in outcome.runs if r.metrics], folder, experiment.skip_s)
            except OSError as error:
                outcome.error = f"the report could not be written: {_one_line(error)}"
    except OSError as error:  # a full disk, a folder that went away: the verdict says so
        outcome.error = f"the experiment stopped: {_one_line(error)}"
        say(f"{experiment.name}: FAILED ({outcome.error})")
    for result in outcome.runs:
        if outcome.error and result.status == "ok" and not result.metrics:
            result.status, result.reason = "failed", outcome.error
    _write_summary(outcome, say)
    return outcome


def _write_summary(outcome: ExperimentResult, say: Callable[[str], None]) -> None:
    path = outcome.folder / "summary.json"
    if not outcome.folder.is_dir():
        say(f"{outcome.experiment.name}: no summary.json: {outcome.folder} could not be created")
        return
    text = json.dumps(outcome.as_json(), indent=2, default=str)
    try:
        path.write_text(text)
    except OSError as error:
        try:
            path.unlink(missing_ok=True)  # no half-written summary
        except OSError:
            pass
        # the smallest document that can say what happened, then one line if even that fails
        small = json.dumps({"experiment": outcome.experiment.name, "status": "failed",
                            "error": outcome.error or f"summary.json: {_one_line(error)}",
                            "runs": [{"name": r.name, "status": r.status, "reason": r.reason} for r in outcome.runs]})
        try:
            path.write_text(small)
        except OSError:
            try:
                path.unlink(missing_ok=True)
            except OSError:
                pass
            # the caller (the CLI) says it in one line; nothing on disk could
            outcome.error = f"summary.json could not be written: {_one_line(error)}" + (
                f" (the experiment: {outcome.error})" if outcome.error else "")
        else:
            outcome.error = outcome.error or f"summary.json could not be written in full: {_one_line(error)}"


def _run_one(experiment: Experiment, run: RunSpec, index: int, folder: Path, say: Callable[[str], None],
             record: bool, analyse: bool) -> RunResult:
    label = f"[{index}/{len(experiment.runs)}] {run.name}"
    params_file = folder / f"{run.name}.params.yaml"
    parameters_text = run_parameters_text(experiment, run, record)
    params_file.write_text(parameters_text)
    bag = folder / run.name
    log_path = folder / f"{run.name}.log"
    log = open(log_path, "w", encoding="utf-8")  # noqa: SIM115 - closed below
    recorder = None
    loop = None
    start = time.monotonic()
    code = -1
    recorder_code = None
    log_error = ""
    try:
        if record:
            recorder = subprocess.Popen(
                [*_nanopos(), "bag", "record", "-o", str(bag), *_topics(experiment)],
                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
        say(f"{label}: {experiment.mode} loop of {', '.join(['stage', 'trajectory', *run.nodes])}, "
            f"{experiment.duration_s} s simulated")
        loop = subprocess.Popen(
            [*_nanopos(), "run", "nanopos_bringup", "loop", "--ros-args", "--params-file", str(params_file)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
            start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})  # its lines as they come
        assert loop.stdout is not None
        for line in loop.stdout:
            if not log_error:
                try:
                    log.write(line)
                    log.flush()  # a user tailing the run's log sees the loop as it goes
                except OSError as error:  # a full disk: the loop runs on, its log is lost from here
                    log_error = f"the run's log could not be written: {_one_line(error)}"
                    say(f"{label}: {log_error}")
            progress = re.search(r"\]: (progress: .*)$", line.strip())
            if progress:  # the loop's own progress line, without its log prefix
                say(f"{label}: {progress.group(1)}")
            elif "error" in line.lower() or "rejected" in line:
                say(f"{label}: {line.strip()}")
        code = loop.wait()
    except KeyboardInterrupt:
        code = 130
        if loop is not None:
            _stop(loop)
    finally:
        if recorder is not None:
            time.sleep(0.5)  # the last frames are in flight to the recorder
            recorder_code = _stop(recorder)  # 0: it closed the bag on our SIGINT
        try:
            log.close()
        except OSError as error:
            log_error = log_error or f"the run's log could not be written: {_one_line(error)}"
    result = RunResult(run.name, bag, code, time.monotonic() - start, recorder_exit_code=recorder_code)
    log_text = log_path.read_text(errors="replace") if log_path.exists() else ""
    if code != 0:
        tail = log_text.strip().splitlines()[-5:]
        result.error = f"loop exited with {code}: " + " | ".join(tail)
        say(f"{label}: FAILED ({result.error})")
    if bag.is_dir():
        try:  # the stage's parameters travel with the bag: the analysis reads the limits from them
            (bag / "parameters.yaml").write_text(parameters_text)
        except OSError as error:
            log_error = log_error or f"{bag / 'parameters.yaml'} could not be written: {_one_line(error)}"
    _judge(result, bag, experiment, record, analyse, log_text, say, label)
    if log_error:
        result.error = "; ".join(e for e in (result.error, log_error) if e)
        if result.status == "ok":
            result.status, result.reason = "failed", log_error
            result.verdict["status"], result.verdict["reason"] = result.status, result.reason
    return result


def _analyse(bag: Path, skip_s: float) -> dict[str, Any]:
    """`nanopos analyze` of one run (figures and report in <bag>/analysis); the metrics document."""
    from nanopos_tools.analysis import analyze_bag

    result = analyze_bag(bag, skip_s=skip_s)
    document = dict(result.metrics)
    document["report"] = str(result.report_path) if result.report_path else None
    return document


def _report(bags: list[Path], folder: Path, skip_s: float) -> Path | None:
    """One report for the experiment: the run's own, or the side-by-side comparison of all runs."""
    from nanopos_tools.analysis import compare_bags

    if len(bags) == 1:
        report = (folder / bags[0].name / "analysis" / "report.html")
        return report if report.exists() else None
    comparison = compare_bags(bags, out_dir=folder / "comparison", skip_s=skip_s)
    return comparison.report_path


def metric(document: dict[str, Any], key: str) -> Any:
    """A summary metric from `nanopos analyze`'s document (tracking section) or a flat one."""
    if key in document:
        return document[key]
    return (document.get("tracking") or {}).get(key)


SUMMARY_COLUMNS = [("rmse_m", "RMSE", 1e9, "nm"), ("max_error_m", "ME", 1e9, "nm"),
                   ("rmse_relative", "RMSE", 100.0, "%"), ("max_error_relative", "ME", 100.0, "%")]


def summary_table(result: ExperimentResult) -> str:
    """The table printed at the end of `nanopos experiment run` (thesis values where the file has them)."""
    expects = {spec.name: spec.expect for spec in result.experiment.runs}
    expected_keys = [c for c in SUMMARY_COLUMNS if any(c[0] in e for e in expects.values())]
    header = ["run", *[f"{label} [{unit}]" for _, label, _, unit in SUMMARY_COLUMNS],
              *[f"thesis {label} [{unit}]" for _, label, _, unit in expected_keys], "wall [s]", "status"]
    lines = []
    for run in result.runs:
        cells = [run.name]
        for key, _, scale, _ in SUMMARY_COLUMNS:
            value = metric(run.metrics, key)
            cells.append("—" if value is None else f"{value * scale:.3g}")
        for key, _, scale, _ in expected_keys:
            value = expects.get(run.name, {}).get(key)
            cells.append("—" if value is None else f"{value * scale:.3g}")
        cells += [f"{run.wall_s:.1f}", run.status]
        lines.append(cells)
    widths = [max(len(str(c)) for c in column) for column in zip(header, *lines, strict=False)]
    text = ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=False)).rstrip() for row in [header, *lines]]
    text.insert(1, "  ".join("-" * w for w in widths))
    text += [f"{run.name}: {run.reason}" for run in result.runs if run.reason]  # "<status>: why; ..."
    if result.error:
        text.append(f"{result.experiment.name}: {result.error}")
    return "\n".join(text)
