"""nanopos sweep: sweep files, the per-point evaluation, and runs on a local two-worker Dask cluster
(127.0.0.1) — table and plots, resume after an interrupt, a failing point, `--scheduler` and `--json`."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from nanopos_tools.sweep import SweepError, cache_path, local_cluster, parse_sweep, run_sweep
from nanopos_tools.sweeps.point import payload_model, perturbed_stage
from nanopos_tools.sweeps.spec import load_sweep, shipped_sweeps

MRC_TABLE_6_2 = {"filter_cutoff_hz": 1100.0, "reference_model_cutoff_hz": 900.0, "observer_cutoff_hz": 900.0}


def mrc_sweep(grid: dict[str, Any], **extra: Any) -> dict[str, Any]:
    return {
        "name": "mrc_test",
        "analysis": "frequency",
        "stage": {"preset": "table_6_1_no_payload"},
        "controller": {"scheme": "mrc", "params": MRC_TABLE_6_2},
        "grid": grid,
        **extra,
    }


@pytest.fixture(scope="module")
def client():
    from distributed import Client

    cluster = local_cluster(2)
    dask_client = Client(cluster)
    try:
        yield dask_client
    finally:
        dask_client.close()
        cluster.close()


# -- sweep files (no cluster) ---------------------------------------------------------------------


def test_grid_is_the_cartesian_product_with_controller_aliases():
    sweep = parse_sweep(
        mrc_sweep(
            {
                "stage.payload_kg": {"start": 0.0, "stop": 0.02, "num": 3},
                "controller.observer_cutoff_hz": [800.0, 900.0],
            }
        )
    )
    points = sweep.points()
    assert len(points) == sweep.n_points == 6
    assert points[5].values == {"stage.payload_kg": 0.02, "controller.observer_cutoff_hz": 900.0}
    assert points[5].spec["controller"]["params"]["observer_cutoff_hz"] == 900.0
    assert points[5].spec["stage"]["payload_kg"] == 0.02
    assert len({p.key for p in points}) == 6


def test_monte_carlo_is_seeded_and_shares_draws_across_the_grid():
    mc = {
        "samples": 4,
        "seed": 3,
        "parameters": {"stage.gain_scale": {"distribution": "uniform", "low": 0.1, "high": 1.9}},
    }
    first = parse_sweep(mrc_sweep({"stage.payload_kg": [0.0, 0.01]}, monte_carlo=mc)).points()
    again = parse_sweep(mrc_sweep({"stage.payload_kg": [0.0, 0.01]}, monte_carlo=mc)).points()
    other = parse_sweep(mrc_sweep({"stage.payload_kg": [0.0, 0.01]}, monte_carlo={**mc, "seed": 4})).points()
    assert [p.key for p in first] == [p.key for p in again]
    assert [p.values for p in first] != [p.values for p in other]
    gains = [p.values["stage.gain_scale"] for p in first]
    assert gains[:4] == gains[4:]  # common random numbers: sample j is the same at every payload
    assert all(0.1 <= g <= 1.9 for g in gains) and len(set(gains)) == 4


@pytest.mark.parametrize(
    "change, message",
    [
        ({"stage": {"preset": "table_6_1_no_payload", "mass": 1.0}}, "stage: unknown key(s) mass"),
        ({"grid": {"stage.gain": [1.0]}}, "unknown stage key 'gain'"),
        ({"grid": {"stage.gain_scale": {"start": 0.1, "stop": 1.0}}}, "needs start, stop and num"),
        ({"analysis": "fourier"}, "analysis: expected one of"),
        (
            {"monte_carlo": {"samples": 2, "parameters": {"stage.damping_scale": {"distribution": "beta"}}}},
            "distribution",
        ),
        (
            {"plots": [{"type": "region", "x": "stage.gain_scale", "y": "bandwidth_hz", "metric": "stable"}]},
            "spans two",
        ),
    ],
)
def test_malformed_sweep_files_name_the_field(change, message):
    data = {**mrc_sweep({"stage.gain_scale": [1.0]}), **change}
    with pytest.raises(SweepError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_sweep(data)


def test_shipped_sweeps_parse():
    shipped = shipped_sweeps()
    assert {"di_payload_gain", "mrc_payload_gain", "rc_frequency_kt"} <= set(shipped)
    for path in shipped.values():
        sweep = load_sweep(path)
        assert sweep.n_points == len(sweep.points()) > 1


# -- the point evaluation (in process) -------------------------------------------------------------


def test_payload_line_reproduces_both_identified_models_of_table_6_1():
    from nanopos_plant.models.presets import get_preset

    config = get_preset("table_6_1_no_payload").config
    for payload_kg, expected in ((0.0, config.model), (15.7e-3, config.payload_model)):
        got = payload_model(config, payload_kg, 15.7e-3).modes[0]
        want = expected.modes[0]
        for field in ("gain", "damping", "natural_frequency"):
            # the lumped-mass line passes through both identified points; only rounding differs
            assert getattr(got, field) == pytest.approx(getattr(want, field), rel=1e-12)
    heavier = payload_model(config, 40e-3, 15.7e-3).modes[0]
    assert heavier.natural_frequency < config.payload_model.modes[0].natural_frequency
    with pytest.raises(ValueError, match="payload_kg"):
        payload_model(config, -1.0, 15.7e-3)


def test_gain_drift_scales_every_mode_gain():
    nominal = perturbed_stage({"preset": "table_3_1"}, {})
    drifted = perturbed_stage({"preset": "table_3_1", "gain_scale": 0.25, "frequency_scale": 1.1}, {})
    for a, b in zip(nominal.model.modes, drifted.model.modes, strict=True):
        assert b.gain == pytest.approx(0.25 * a.gain, rel=1e-15)  # a product of floats: exact to 1 ulp
        assert b.natural_frequency == pytest.approx(1.1 * a.natural_frequency, rel=1e-15)
        assert b.damping == a.damping


# -- on the cluster --------------------------------------------------------------------------------


def test_sweep_on_two_workers_gives_measures_table_and_plots(client, tmp_path):
    from nanopos_control.analysis import loop_measures
    from nanopos_control.laws.model_reference import ModelReferenceControl, ModelReferenceParams
    from nanopos_plant.models.presets import get_preset

    plots = [
        {"type": "line", "x": "stage.payload_kg", "y": "gain_margin_db", "group": "stage.gain_scale"},
        {"type": "region", "x": "stage.payload_kg", "y": "stage.gain_scale", "metric": "stable"},
    ]
    sweep = parse_sweep(
        mrc_sweep({"stage.payload_kg": [0.0, 0.0157], "stage.gain_scale": [1.0, 1.9]}, plots=plots)
    )
    lines: list[str] = []
    run = run_sweep(sweep, tmp_path, client=client, progress=lines.append)
    assert run.computed == 4 and run.cached == 0 and run.failed == 0
    assert len({row["worker"] for row in run.rows}) == 2  # both workers took points
    assert sum(line.startswith("[") for line in lines) == 4  # one progress line per point
    by_values = {
        (r["values"]["stage.payload_kg"], r["values"]["stage.gain_scale"]): r["metrics"] for r in run.rows
    }
    # the distributed evaluation equals the kernel called here on the nominal stage
    law = ModelReferenceControl(ModelReferenceParams.table_6_2_preset("table_6_1_no_payload"), 40e3)
    direct = loop_measures(law, get_preset("table_6_1_no_payload"))
    assert by_values[(0.0, 1.0)]["bandwidth_hz"] == pytest.approx(direct.bandwidth_hz, rel=1e-12)
    # scaling every β by 1.9 scales the loop gain: the gain margin drops by 20 log10(1.9) dB (margins are
    # interpolated on a frequency grid at the same phase crossover, so 0.05 dB is ample)
    assert by_values[(0.0, 1.0)]["gain_margin_db"] - by_values[(0.0, 1.9)]["gain_margin_db"] == pytest.approx(
        20 * math.log10(1.9), abs=0.05
    )
    assert by_values[(0.0, 1.0)]["stable"] and not by_values[(0.0157, 1.9)]["stable"]
    document = json.loads((tmp_path / "results.json").read_text())
    assert document["points"] == 4 and len(document["rows"]) == 4
    assert document["rows"][3]["hinf_disturbance"] is None  # unstable: ‖D‖∞ = inf is null in JSON
    csv_lines = (tmp_path / "results.csv").read_text().splitlines()
    assert len(csv_lines) == 5 and "stage.gain_scale" in csv_lines[0] and "bandwidth_hz" in csv_lines[0]
    assert [p.name for p in run.plots] == [
        "line_gain_margin_db_vs_stage_payload_kg.png",
        "region_stable_vs_stage_payload_kg_stage_gain_scale.png",
    ]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in run.plots)


def test_time_domain_point_matches_a_direct_closed_loop_run(client, tmp_path):
    import numpy as np

    from nanopos_control.laws.model_reference import ModelReferenceControl, ModelReferenceParams
    from nanopos_plant.loop import ClosedLoop
    from nanopos_plant.models.presets import get_preset
    from nanopos_plant.models.stage import SimulatedStage
    from nanopos_plant.models.trajectories import ModifiedTriangle

    data = mrc_sweep({"stage.gain_scale": [1.0]}, analysis="time")
    data["stage"]["seed"] = 3
    data["reference"] = {"frequency_hz": 100.0, "amplitude_m": 2e-6}
    data["time"] = {"periods": 4, "window_periods": 1, "compiled": False}
    run = run_sweep(parse_sweep(data), tmp_path, client=client, plots=False)
    metrics = run.rows[0]["metrics"]
    preset = get_preset("table_6_1_no_payload")
    law = ModelReferenceControl(ModelReferenceParams.table_6_2_preset("table_6_1_no_payload"), 40e3)
    loop = ClosedLoop(
        SimulatedStage(preset, seed=3), ModifiedTriangle(2e-6, 100.0, 40e3), feedback=[law], compiled=False
    )
    error = loop.run(1600).error[-400:]
    # same kernels, same seed, same operations: the worker's numbers are this process' numbers
    assert metrics["rmse_m"] == pytest.approx(float(np.sqrt(np.mean(error**2))), rel=1e-12)
    assert metrics["max_error_m"] == pytest.approx(float(np.max(np.abs(error))), rel=1e-12)
    assert 0 < metrics["rmse_m"] < metrics["max_error_m"] < 2e-6


def test_failing_point_is_recorded_and_the_sweep_goes_on(client, tmp_path):
    sweep = parse_sweep(mrc_sweep({"stage.gain_scale": [1.0, -0.5, 0.5]}))
    run = run_sweep(sweep, tmp_path, client=client, plots=True)
    assert [r["status"] for r in run.rows] == ["ok", "error", "ok"]
    assert run.failed == 1 and "gain_scale must be finite and > 0" in run.rows[1]["error"]
    assert json.loads((tmp_path / "results.json").read_text())["failed"] == 1
    cached = json.loads(cache_path(tmp_path, run.rows[1]["key"]).read_text())
    assert cached["result"]["status"] == "error"
    again = run_sweep(sweep, tmp_path, client=client, plots=False)
    assert again.computed == 0 and again.failed == 1
    retried = run_sweep(sweep, tmp_path, client=client, plots=False, retry_failed=True)
    assert retried.computed == 1 and retried.rows[1]["status"] == "error"


def test_interrupted_sweep_resumes_from_the_cached_points(client, tmp_path):
    sweep = parse_sweep(mrc_sweep({"stage.gain_scale": [0.6, 1.0, 1.3, 1.6, 1.9]}))
    seen: list[dict[str, Any]] = []

    def interrupt(row: dict[str, Any]) -> None:
        seen.append(row)
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(sweep, tmp_path, client=client, on_result=interrupt)
    files = sorted((tmp_path / "points").glob("*.json"))
    assert len(files) == len(seen) == 2  # exactly the points the client had taken in before the interrupt
    assert not (tmp_path / "results.json").exists()
    before = {f.name: f.read_text() for f in files}
    resumed = run_sweep(sweep, tmp_path, client=client, plots=False)
    assert resumed.cached == 2 and resumed.computed == 3 and resumed.failed == 0
    assert {f.name: f.read_text() for f in files} == before  # cached points were not recomputed
    first = {r["key"]: r["metrics"]["gain_margin_db"] for r in seen}
    assert all(first[r["key"]] == r["metrics"]["gain_margin_db"] for r in resumed.rows if r["key"] in first)


def test_cli_with_scheduler_address_prints_one_json_document(client, tmp_path):
    from nanopos_tools.cli.main import main

    sweep_file = tmp_path / "s.yaml"
    sweep_file.write_text(yaml.safe_dump(mrc_sweep({"stage.payload_kg": [0.0, 0.03]})))
    address = client.scheduler.address
    assert address.startswith("tcp://127.0.0.1:")
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(
            [
                "sweep",
                str(sweep_file),
                "--out",
                str(tmp_path / "out"),
                "--scheduler",
                address,
                "--json",
                "--no-plots",
            ]
        )
    assert code == 0
    document = json.loads(stdout.getvalue())
    assert document["points"] == 2 and document["workers"] == 2 and document["failed"] == 0
    assert "[2/2]" in stderr.getvalue()
    assert Path(document["files"]["tables"][1]).is_file()


def test_cli_reports_a_bad_sweep_file_in_one_line(tmp_path):
    from nanopos_tools.cli.main import main

    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(mrc_sweep({"stage.gain": [1.0]})))
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr):
        code = main(["sweep", str(bad)])
    assert code == 1
    assert stderr.getvalue().count("\n") == 1 and "unknown stage key 'gain'" in stderr.getvalue()
