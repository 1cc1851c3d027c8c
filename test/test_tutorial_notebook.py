"""docs/tutorial.ipynb (issue 23 item 8): committed without outputs, and executed headless in a
Jupyter kernel (nbclient) in this test's private ROS domain, with no cell error; what the tutorial
claims is checked on the documents its commands wrote."""
from __future__ import annotations

import os
import signal
import uuid
from pathlib import Path

import nbformat  # pinned in requirements.txt with nbclient and ipykernel
import pytest

NOTEBOOK = Path(__file__).resolve().parents[1] / "docs" / "tutorial.ipynb"
# per cell: a loaded 2-core machine runs an experiment or an identification in about a minute
CELL_TIMEOUT_S = 900


def test_committed_notebook_has_no_outputs() -> None:
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(notebook)
    code_cells = [cell for cell in notebook.cells if cell.cell_type == "code"]
    assert len(code_cells) >= 6 and any(cell.cell_type == "markdown" for cell in notebook.cells)
    stripped = [i for i, cell in enumerate(notebook.cells)
                if cell.cell_type == "code" and (cell.outputs or cell.execution_count is not None)]
    assert stripped == [], f"cells {stripped} of {NOTEBOOK.name} carry outputs: strip them before committing"


def _marked_processes(marker: str) -> list[int]:
    """Processes whose environment carries this run's marker (the kernel and everything it started)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            environ = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"NANOPOS_TUTORIAL_MARK={marker}".encode() in environ:
            found.append(int(entry.name))
    return found


@pytest.mark.ros
def test_tutorial_runs_headless_and_shows_what_it_claims(tmp_path: Path, ros_session) -> None:
    import json

    import yaml
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError

    from nanopos_plant.models.presets import get_preset
    from nanopos_plant.models.stage_file import load_stage_file

    notebook = nbformat.read(NOTEBOOK, as_version=4)
    work = tmp_path / "work"
    marker = uuid.uuid4().hex
    env = dict(ros_session.env, NANOPOS_TUTORIAL_DIR=str(work), NANOPOS_TUTORIAL_MARK=marker,
               IPYTHONDIR=str(tmp_path / "ipython"), JUPYTER_RUNTIME_DIR=str(tmp_path / "runtime"))
    client = NotebookClient(notebook, timeout=CELL_TIMEOUT_S, kernel_name="python3", allow_errors=False)
    try:
        try:
            client.execute(env=env, cwd=str(tmp_path))
        except CellExecutionError as error:
            pytest.fail(f"a cell of {NOTEBOOK.name} failed:\n{str(error)[-3000:]}")
    finally:
        nbformat.write(notebook, tmp_path / "executed.ipynb")  # what ran, outputs and all, to look at
        # the kernel and anything a cell left behind (a run cut off by the timeout): ended by pid
        for pid in _marked_processes(marker):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    assert _marked_processes(marker) == []

    errors = [output for cell in notebook.cells if cell.cell_type == "code" for output in cell.outputs
              if output.output_type == "error"]
    assert errors == []
    figures = sum("image/png" in output.get("data", {}) for cell in notebook.cells if cell.cell_type == "code"
                  for output in cell.outputs)
    assert figures >= 4  # the model Bode, the two designed-loop figures, the comparison

    def document(name: str) -> dict:
        return json.loads((work / name).read_text())

    # 1. the PRBS run was recorded and judged ok
    (prbs_run,) = document("prbs.json")["runs"]
    assert prbs_run["status"] == "ok", (prbs_run["status"], prbs_run["reason"])

    # 2. the identified model against the simulated truth, as the tutorial states: b0 and a0 within
    # 1 %, a1 within 2 % (the EKF on 1 s of 0-1 kHz PRBS, §5.5: a1 is the weakest estimate)
    ident = document("ident.json")
    assert ident["status"]["level"] == "ok"
    (true_mode,) = get_preset("table_5_1_payload").config.active_model().modes
    estimate = ident["window"]["estimate"]
    assert estimate["b0"] == pytest.approx(true_mode.gain, rel=0.01)
    assert estimate["a0"] == pytest.approx(true_mode.natural_frequency**2, rel=0.01)
    assert estimate["a1"] == pytest.approx(2 * true_mode.damping * true_mode.natural_frequency, rel=0.02)
    (mode,) = load_stage_file(work / "identified.yaml").preset.config.active_model().modes
    assert mode.gain == estimate["b0"]  # the stage file the loops were tuned on holds that estimate

    # 3./4. both tuned loops stable on the identified model they were tuned on and on the true stage
    for scheme in ("di", "irc"):
        tuned = document(f"{scheme}_tune.json")
        assert tuned["measures"]["stable"] is True, scheme
        assert tuned["plant"] == "identified"  # the name in the stage file `ident --write-stage` wrote
        assert document(f"{scheme}_loop.json")["measures"]["stable"] is True, scheme

    # 5./6. both runs ok on the true stage, with the tuned gains
    comparison = document("compare.json")
    assert [run["name"] for run in comparison["runs"]] == ["di", "irc"]
    for run in comparison["runs"]:
        assert run["status"] == "ok", (run["name"], run["status"], run["reason"])
        parameters = yaml.safe_load((Path(run["bag"]) / "parameters.yaml").read_text())
        assert parameters["/**/stage"]["ros__parameters"]["preset"] == "table_5_1_payload"
        law = parameters[f"/**/{run['name']}_controller"]["ros__parameters"]
        assert law["plant_preset"] == str((work / "identified.yaml").resolve())
        for name, value in document(f"{run['name']}_tune.json")["params"].items():
            assert law[name] == value, (run["name"], name)
        assert run["metrics"]["tracking"]["rmse_m"] < 1e-6  # tracks: the error is below the 1 µm amplitude
