"""Issue 20 item 2: an unknown name a user types is refused with the known names and a "did you
mean" — experiment and sweep files, launch arguments and files, `tune --fix`, `run PKG EXE`, scheme
names — and `check` / `--dry-run` refuse what `run` would. The declared parameters the checks use
are the ones real node instances declare."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from nanopos_tools.experiment import ExperimentError, parse_experiment
from nanopos_tools.launch import LaunchError, load_launch
from nanopos_tools.names import declared_parameters, node_names
from nanopos_tools.sweeps.spec import SweepError, parse_sweep, shipped_sweeps
from nanopos_tools.testing import next_domain_id, ros_environment

HERE = Path(__file__).resolve().parent
NANOPOS = [sys.executable, "-m", "nanopos_tools.cli.main"]


def nanopos(*args: str, cwd: Path | None = None, timeout: float = 180.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*NANOPOS, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd,
                          env=ros_environment(next_domain_id()), stdin=subprocess.DEVNULL)


def refused(result: subprocess.CompletedProcess[str], *fragments: str) -> None:
    """Exit 1, one line on stderr with every fragment, no traceback."""
    assert result.returncode == 1, (result.returncode, result.stderr)
    assert "Traceback" not in result.stderr, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, result.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])


def experiment(**run_overrides: object) -> dict:
    run = {"name": "di", "nodes": ["di_controller"], **run_overrides}
    return {"name": "typo", "duration_s": 0.05, "stage": {"preset": "table_3_1"}, "runs": [run]}


# -- the declared parameters are the nodes' own -------------------------------------------------

@pytest.mark.ros
def test_declared_parameters_are_what_real_nodes_declare():
    """Every node class created for real (rclpy, in a child process): its parameter names equal
    `declared_parameters` — including a preset with other choices and RC around DI."""
    variants = [n for n in node_names() if n not in ("recorder", "player", "foxglove_bridge")]
    variants += ["stage preset=table_5_1_payload", "rc_controller inner=di"]
    probe = subprocess.run([sys.executable, str(HERE / "node_parameter_probe.py"), *variants],
                           capture_output=True, text=True, timeout=600, env=ros_environment(next_domain_id()))
    assert probe.returncode == 0, probe.stderr[-3000:]
    real = json.loads(probe.stdout.strip().splitlines()[-1])
    assert set(real) == set(variants)
    for variant, names in real.items():
        node, _, choice = variant.partition(" ")
        key, _, value = choice.partition("=")
        declared = declared_parameters(node, values={key: value} if choice else None)
        assert sorted(declared) == names, variant


def test_tool_nodes_resolve_their_spec_tables():
    # recorder, player, foxglove_bridge need a bag or a port to start; their tables are still found
    for node, expected in (("recorder", "queue_depth"), ("player", "rate"), ("foxglove_bridge", "port")):
        assert expected in declared_parameters(node)


# -- experiment files ---------------------------------------------------------------------------

@pytest.mark.parametrize("document, fragments", [
    (experiment(parameters={"di_controller": {"integral_gian": 1.0}}),
     ["runs[0].parameters.di_controller", "di_controller has no parameter 'integral_gian'",
      "did you mean 'integral_gain'", "known: ", "filter_cutoff_hz"]),
    ({**experiment(), "stage": {"preset": "table_3_1", "sede": 0}},
     ["stage: stage has no parameter 'sede'", "did you mean 'seed'"]),
    (experiment(stage={"filter_cutof_hz": 2000.0}),
     ["runs[0].stage: stage has no parameter 'filter_cutof_hz'", "did you mean 'filter_cutoff_hz'"]),
    ({**experiment(), "trajectory": {"frequncy_hz": 80.0}}, ["did you mean 'frequency_hz'"]),
    (experiment(nodes=["di_controler"]), ["runs[0].nodes: no node 'di_controler'", "did you mean 'di_controller'"]),
    (experiment(nodes=["recorder"]), ["recorder cannot run in a loop"]),
    (experiment(parameters={"stage": {"sede": 1}}), ["stage has no parameter 'sede'"]),
    (experiment(parameters={"di_controler": {}}), ["not a node of this run (did you mean 'di_controller'?)"]),
    (experiment(parameters={"di_controller": {"integral_gain": "lots"}}), ["integral_gain: expected a double"]),
    (experiment(parameters={"di_controller": {"filter_cutoff_hz": -5.0}}), ["below its minimum"]),
    (experiment(nodes=["rc_controller"], parameters={"rc_controller": {"inner": "di", "integral_gain": 1.0}}),
     []),  # valid: DI's integral_gain is RC's parameter when inner is di
    ({**experiment(), "stage": {"preset": "table_3_2"}}, ["stage: preset: unknown stage 'table_3_2'"]),
    ({**experiment(), "analysis": {"skip": 0.01}}, ["analysis: no field 'skip'", "did you mean 'skip_s'"]),
    ({**experiment(), "duraton_s": 1.0}, ["no field 'duraton_s'", "did you mean 'duration_s'"]),
    ({**experiment(), "events": [{"at_s": 0.01, "event": "payload_of"}]}, ["did you mean 'payload_off'"]),
])
def test_unknown_names_in_an_experiment_are_refused(document, fragments):
    if not fragments:
        parse_experiment(document)  # the valid variant parses
        return
    with pytest.raises(ExperimentError) as raised:
        parse_experiment(document)
    for fragment in fragments:
        assert fragment in str(raised.value), (fragment, str(raised.value))


def test_check_without_quick_checks_the_quick_overrides_too():
    document = {**experiment(), "quick": {"stage": {"sede": 1}}}
    with pytest.raises(ExperimentError, match="with the quick: overrides: .*stage has no parameter 'sede'"):
        parse_experiment(document)


def test_values_are_sent_as_the_declared_type():
    # rclpy refuses an int for a double parameter: the check writes 2150 as 2150.0
    parsed = parse_experiment(experiment(parameters={"di_controller": {"filter_cutoff_hz": 2150}}))
    value = parsed.runs[0].parameters["di_controller"]["filter_cutoff_hz"]
    assert isinstance(value, float) and value == 2150.0


def test_check_and_run_refuse_the_issues_experiment(tmp_path):
    """The file of the issue passed `check` and ran to `ok`; now check and run both refuse it, and
    run starts nothing (no run folder)."""
    file = tmp_path / "typo.yaml"
    file.write_text(yaml.safe_dump(experiment(parameters={"di_controller": {"integral_gian": 1.0}})))
    for verb in ("check", "run"):
        result = nanopos("experiment", verb, str(file), cwd=tmp_path)
        refused(result, f"experiment file {file}", "di_controller has no parameter 'integral_gian'",
                "did you mean 'integral_gain'")
    assert not (tmp_path / "bags").exists()


def test_parameter_file_sections_no_node_of_the_run_reads_are_said_not_used(tmp_path):
    """A tuned file's sections for nodes that are not in the run were dropped silently; now each one
    is named `not used` (the run's nodes listed), and the ones that apply still do."""
    params = tmp_path / "tuned.yaml"
    params.write_text(yaml.safe_dump({
        "/**/di_controller": {"ros__parameters": {"integral_gain": 1500.0}},
        "/**/ppf_controller": {"ros__parameters": {"damping_gain": 0.5}},
        "stage": {"ros__parameters": {"seed": 3}},
        "/**": {"ros__parameters": {"axis": "x"}},
        "pdi_controller": {"ros__parameters": {"integral_gain": 1.0}},
    }))
    file = tmp_path / "exp.yaml"
    file.write_text(yaml.safe_dump(experiment(parameters_file=params.name)))
    parsed = parse_experiment(yaml.safe_load(file.read_text()), file)
    assert parsed.runs[0].parameters["di_controller"]["integral_gain"] == 1500.0
    assert parsed.runs[0].stage["seed"] == 3
    (note,) = parsed.notes
    assert "/**/ppf_controller, pdi_controller not used" in note, note
    assert "di_controller" in note.split("its nodes:")[1]
    result = nanopos("experiment", "check", str(file), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert f"note: runs[0].parameters_file: {params}" in result.stderr, result.stderr
    assert "not used" in result.stderr


# -- sweep files --------------------------------------------------------------------------------

def _sweep(path: Path) -> dict:
    return yaml.safe_load(path.read_text())


@pytest.mark.parametrize("change, fragments", [
    ({"controller": {"scheme": "dii"}}, ["controller.scheme: no scheme 'dii'", "did you mean 'di'"]),
    ({"controller": {"scheme": "di", "params": {"integral_gian": 1.0}}},
     ["controller.params: di has no parameter 'integral_gian'", "did you mean 'integral_gain'"]),
    ({"controller": {"scheme": "rc", "inner": {"scheme": "pii"}}}, ["controller.inner.scheme: no scheme 'pii'"]),
    ({"controller": {"scheme": "di"}, "grid": {"controller.integral_gian": [1.0, 2.0]}},
     ["di has no parameter 'integral_gian'"]),
    ({"grid": {"controller.scheme": ["di", "dii"]}}, ["no scheme 'dii'"]),
    ({"stage": {"preset": "table_3_2"}}, ["stage.preset: unknown stage 'table_3_2'", "did you mean"]),
    ({"stage": {"preset": "table_3_1", "gain_scal": 1.0}}, ["unknown key(s) gain_scal", "did you mean 'gain_scale'"]),
])
def test_unknown_names_in_a_sweep_are_refused(change, fragments):
    data = {**_sweep(shipped_sweeps()["di_gain_region"]), "grid": {}, **change}
    with pytest.raises(SweepError) as raised:
        parse_sweep(data)
    for fragment in fragments:
        assert fragment in str(raised.value), (fragment, str(raised.value))


def test_sweep_dry_run_refuses_an_unknown_scheme(tmp_path):
    """The issue's sweep with `scheme: dii` passed --dry-run and exited 0 with '9 failed'."""
    data = _sweep(shipped_sweeps()["di_gain_region"])
    data["controller"]["scheme"] = "dii"
    file = tmp_path / "dii.yaml"
    file.write_text(yaml.safe_dump(data))
    refused(nanopos("sweep", "--dry-run", str(file), cwd=tmp_path), "no scheme 'dii'", "did you mean 'di'")


# -- launch -------------------------------------------------------------------------------------

def test_an_unknown_launch_argument_is_refused(tmp_path):
    file = tmp_path / "a.launch.yaml"
    file.write_text(yaml.safe_dump({"launch": [{"arg": {"name": "scheme", "default": "di"}},
                                               {"arg": {"name": "axis", "default": "x"}}]}))
    with pytest.raises(LaunchError, match=r"has no launch argument 'schme' \(did you mean 'scheme'\?\); "
                                          r"known: axis, scheme"):
        load_launch(file, {"schme": "mrc"})
    assert load_launch(file, {"scheme": "mrc"}) == []
    inner = tmp_path / "outer.launch.yaml"
    inner.write_text(yaml.safe_dump({"launch": [{"include": {"file": "a.launch.yaml",
                                                             "arg": [{"name": "axs", "value": "y"}]}}]}))
    with pytest.raises(LaunchError, match="include a.launch.yaml: .*'axs' \\(did you mean 'axis'\\?\\)"):
        load_launch(inner)


def test_launch_command_refuses_unknown_names(tmp_path):
    refused(nanopos("launch", "--print", "nanopos_bringup", "composed_loop.launch.yaml", "schme:=mrc"),
            "has no launch argument 'schme'", "did you mean 'scheme'")
    refused(nanopos("launch", "--print", "nanopos_bringup", "composed_loop.launch.yaml", "scheme:=dii"),
            "config/dii.yaml not found", "did you mean 'di.yaml'")
    refused(nanopos("launch", "--print", "nanopos_bringup", "compose_loop.launch.yaml"),
            "has no launch file 'compose_loop.launch.yaml'", "did you mean 'composed_loop.launch.yaml'")
    refused(nanopos("launch", "--print", "nanopos_bringu", "composed_loop.launch.yaml"),
            "no package 'nanopos_bringu'", "did you mean 'nanopos_bringup'")
    file = tmp_path / "p.launch.yaml"
    file.write_text(yaml.safe_dump({"launch": [{"node": {"pkg": "nanopos_plant", "exec": "stage",
                                                         "param": [{"name": "sede", "value": 1}]}}]}))
    refused(nanopos("launch", "--print", str(file)), "stage has no parameter 'sede'", "did you mean 'seed'")
    printed = nanopos("launch", "--print", "nanopos_bringup", "composed_loop.launch.yaml", "scheme:=mrc")
    assert printed.returncode == 0 and "config/mrc.yaml" in printed.stdout, printed.stderr


# -- tune, run ----------------------------------------------------------------------------------

def test_tune_fix_refuses_an_unknown_field():
    """The issue's `nanopos tune di --fix filter_cutof_hz=2000` ended in a traceback."""
    refused(nanopos("tune", "di", "--fix", "filter_cutof_hz=2000"),
            "--fix: di has no parameter 'filter_cutof_hz'", "did you mean 'filter_cutoff_hz'",
            "known: filter_cutoff_hz, integral_gain")


def test_a_mistyped_scheme_or_command_gets_a_suggestion():
    result = nanopos("tune", "dii")
    assert result.returncode == 2 and "did you mean 'di'?" in result.stderr, result.stderr
    result = nanopos("experimnt", "list")
    assert result.returncode == 2 and "did you mean 'experiment'?" in result.stderr, result.stderr


def test_run_refuses_unknown_packages_executables_and_parameters():
    refused(nanopos("run", "nanopos_plant", "stag"), "package nanopos_plant has no executable 'stag'",
            "did you mean 'stage'", "known: stage, trajectory")
    refused(nanopos("run", "nanopos_plan", "stage"), "no package 'nanopos_plan'", "did you mean 'nanopos_plant'")
    refused(nanopos("run", "nanopos_plant", "stage", "--ros-args", "-p", "presett:=table_3_1"),
            "stage declares no parameter 'presett'", "did you mean 'preset'")
    refused(nanopos("run", "nanopos_bringup", "loop", "--ros-args", "-p", "sead:=1"),
            "loop and the nodes it composes declare no parameter 'sead'", "did you mean 'seed'")
