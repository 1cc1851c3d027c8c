"""Experiments: every shipped file validates; the main job runs for real (composed loop + recorder +
analysis) and its JSON matches the documented schema (issue 8)."""
import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest

from nanopos_tools.experiment import (
    ExperimentError,
    load_experiment,
    parse_experiment,
    run_parameters,
    shipped_experiments,
)

pytestmark = pytest.mark.ros
SCHEMAS = Path(__file__).resolve().parents[1] / "docs" / "schemas"


@pytest.mark.parametrize("name", sorted(shipped_experiments()))
def test_shipped_experiment_validates_at_full_and_quick_size(name):
    for quick in (False, True):
        experiment = load_experiment(shipped_experiments()[name], quick=quick)
        assert experiment.runs and experiment.duration_s > experiment.skip_s
        for run in experiment.runs:
            document = run_parameters(experiment, run, recording=True)
            rates = {body["ros__parameters"].get("sample_rate_hz") for key, body in document.items()
                     if key not in ("/**/stage", "/**/loop")}
            assert len(rates) == 1  # every node at the stage's rate


@pytest.mark.parametrize("document, message", [
    ({"name": "x", "runs": [{"name": "a", "nodes": []}]}, "duration_s: missing"),
    ({"name": "x", "duration_s": 1.0, "runs": []}, "runs: expected a non-empty list"),
    ({"name": "x", "duration_s": 1.0, "runs": [{"name": "a", "nodes": ["di_controller"]}],
      "events": [{"at_s": 2.0, "event": "payload_off"}]}, r"events\[0\].at_s: 2.0 s is not before the end"),
    ({"name": "x", "duration_s": 1.0, "runs": [{"name": "a", "nodes": ["di_controller"]}],
      "events": [{"at_s": 0.5, "event": "explode"}]}, r"events\[0\].event: unknown 'explode'"),
    ({"name": "x", "duration_s": 1.0, "mode": "parallel", "runs": [{"name": "a"}]}, "mode: must be one of"),
    ({"name": "x", "duration_s": 1.0, "runs": [{"name": "a", "nodes": ["di_controller"],
                                                "parameters": {"ppf_controller": {}}}]}, "not a node of this run"),
])
def test_malformed_experiment_names_the_field(document, message):
    with pytest.raises(ExperimentError, match=message):
        parse_experiment(document)


def test_demo_runs_records_analyses_and_reports(tmp_path, ros_session):
    # The main job of `make demo`, for real: DI on the Table 3.1 stage, 0.25 s simulated.
    result = subprocess.run([sys.executable, "-m", "nanopos_tools.cli.main", "demo", "--json"], cwd=tmp_path,
                            env=ros_session.env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    document = json.loads(result.stdout)
    jsonschema.validate(document, json.loads((SCHEMAS / "experiment.schema.json").read_text()))
    run = document["runs"][0]
    tracking = run["metrics"]["tracking"]
    # The loop tracks: the error is a fraction of the 1 µm amplitude (Table 3.8 DI: 0.197 µm RMSE
    # measured; the simulated stage lacks the real one's unmodelled dynamics, so we ask < 0.4 µm).
    assert 0.0 < tracking["rmse_m"] < 0.4e-6
    assert run["metrics"]["missing_samples"]["/x/measurement"] == 0  # nothing lost to the recorder
    assert Path(tmp_path / document["report"]).is_file()
    assert "[1/1] di" in result.stderr  # progress on stderr, one JSON document on stdout


def test_an_experiment_runs_distributed_on_request(tmp_path, ros_session):
    # The demo's DI loop, each node its own process in lockstep over DDS (slow by nature: 10 ms).
    source = shipped_experiments()["demo"].read_text()
    short = source.replace("duration_s: 0.25", "duration_s: 0.01").replace("skip_s: 0.05", "skip_s: 0.002")
    short = short.replace("name: demo", "name: demo_distributed")
    (tmp_path / "demo_distributed.yaml").write_text(short)
    result = subprocess.run([sys.executable, "-m", "nanopos_tools.cli.main", "experiment", "run",
                             "demo_distributed.yaml", "--mode", "distributed", "--json"], cwd=tmp_path,
                            env=ros_session.env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    document = json.loads(result.stdout)
    assert document["mode"] == "distributed"
    metrics = document["runs"][0]["metrics"]
    assert metrics["samples"] == 1000 and metrics["missing_samples"]["/x/measurement"] == 0
    assert "distributed loop of stage, trajectory, di_controller" in result.stderr
