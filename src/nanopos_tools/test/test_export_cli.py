"""`nanopos export` (issue 25 item 1): from a `nanopos tune --write-params` file to a C module that
compiles and computes the law; bad input gets a one-line reason."""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from nanopos_control.export import build_law
from nanopos_plant.models.samples import ReferenceSample, StageSample
from nanopos_tools.cli.main import main

CFLAGS = ["-std=c99", "-Wall", "-Werror", "-O2"]


def _params_file(tmp_path: Path, node: str, values: dict, key: str | None = None) -> Path:
    path = tmp_path / "params.yaml"
    # the layout `nanopos tune --write-params` writes (cli/tune.py)
    path.write_text("# nanopos tune\n" + yaml.safe_dump({key or f"/**/{node}": {"ros__parameters": values}}),
                    encoding="utf-8")
    return path


def test_export_from_a_tune_params_file_builds_and_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    values = {"integral_gain": 2.0e10, "filter_cutoff_hz": 2150.0}
    params = _params_file(tmp_path, "di_controller", values)
    out = tmp_path / "out"
    assert main(["export", "di", "--params", str(params), "--fs", "50000", "-o", str(out)]) == 0
    assert "state order 1" in capsys.readouterr().out
    header = (out / "nanopos_di.h").read_text(encoding="ascii")
    assert "fs = 50000.0 Hz" in header and "bilinear (Tustin)" in header
    assert "integral_gain = 20000000000.0" in header
    assert "Live-tunable through nanopos_di_set_params: integral_gain, filter_cutoff_hz" in header
    assert "filter_cutoff_hz = 2150.0" in header  # the stage requirement is stated
    cc = shutil.which("cc")
    assert cc is not None
    subprocess.run([cc, *CFLAGS, "-o", "law", "main.c", "nanopos_di.c"], cwd=out, check=True)
    rng = np.random.default_rng(3)
    rows = rng.normal(0.0, 1e-6, size=(300, 2))
    done = subprocess.run([str(out / "law")], input="\n".join(f"{float(r)!r} {float(y)!r}" for r, y in rows), text=True,
                          capture_output=True, check=True)
    u_c = np.array([float(v) for v in done.stdout.split()])
    law, _ = build_law("di", values, "table_3_1", 50000.0)
    u_py = np.array([law.step(ReferenceSample(float(r)), StageSample(float(y))) for r, y in rows])
    assert np.max(np.abs(u_c - u_py)) <= 1e-12 * np.max(np.abs(u_py))  # double: see test_export_c.py


def test_node_level_parameters_are_used_or_reported(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # a `nanopos param dump` of a running node: sample_rate_hz and plant_preset are used, axis is not
    params = _params_file(tmp_path, "integral_controller", {"integral_gain": 1e9, "sample_rate_hz": 20000.0,
                                                            "plant_preset": "table_3_1", "axis": "x"},
                          key="/x/integral_controller")
    assert main(["export", "integral", "--params", str(params), "--precision", "float", "-o",
                 str(tmp_path / "o")]) == 0
    captured = capsys.readouterr()
    assert "not used by the export (node-level parameters): axis" in captured.err
    header = (tmp_path / "o" / "nanopos_integral.h").read_text(encoding="ascii")
    assert "fs = 20000.0 Hz" in header and "typedef float nanopos_integral_real;" in header


@pytest.mark.parametrize(("values", "reason"), [
    ({"integral_gain": -5.0}, "integral_gain must be a finite number > 0"),
    ({"integral_gian": 5.0}, "has no parameter 'integral_gian'"),
    ({}, "needs integral_gain"),
    ({"integral_gain": "fast"}, "integral_gain must be a number"),
])
def test_bad_parameter_files_fail_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                values: dict, reason: str) -> None:
    params = _params_file(tmp_path, "integral_controller", values)
    assert main(["export", "integral", "--params", str(params), "-o", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and reason in err
    assert not (tmp_path / "o").exists()  # nothing written


def test_a_file_without_the_node_section_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    params = _params_file(tmp_path, "ppf_controller", {"damping_gain": 1.0})
    assert main(["export", "integral", "--params", str(params), "-o", str(tmp_path / "o")]) == 1
    assert "no section for integral_controller" in capsys.readouterr().err


def test_a_scheme_not_exported_yet_is_a_usage_error(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["export", "creep", "--params", "x.yaml", "-o", str(tmp_path)])
    assert stop.value.code == 2


def test_pi2_export_states_the_filter_and_keeps_parameters_live(tmp_path: Path) -> None:
    """PI²'s node carries the filter it relies on (filter_cutoff_hz, filter_order): the export takes
    them from the file and states them; its gains stay parameters (set_params)."""
    values = {"proportional_gain": 1e6, "integral_gain": 6.68e10, "double_integral_gain": 8e13,
              "feedback_limit_v": 1.0, "threshold": 1.0, "feedforward_gain": 2.79e7, "filter_cutoff_hz": 1800.0,
              "filter_order": 2.0}
    params = _params_file(tmp_path, "pi2_controller", values)
    assert main(["export", "pi2", "--params", str(params), "-o", str(tmp_path / "o")]) == 0
    header = (tmp_path / "o" / "nanopos_pi2.h").read_text(encoding="ascii")
    assert "filter_cutoff_hz = 1800.0" in header and "filter_order = 2" in header
    assert "nanopos_pi2_set_params" in header and "integral_gain = 66800000000.0" in header


def test_rc_export_reads_the_rc_controller_names(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """RC (§4.3.1) from a file in the rc_controller node's names (reference_period_s, inner, the inner
    law's gains); follow_trajectory is reported as not used; the period must be stated."""
    values = {"inner": "di", "integral_gain": 6e9, "filter_cutoff_hz": 737.0, "reference_period_s": 0.02,
              "delay_advance_s": 3e-4, "q_cutoff_hz": 300.0, "wt_cutoff_hz": 300.0, "wt_gain": 0.3,
              "follow_trajectory": "/trajectory"}
    params = _params_file(tmp_path, "rc_controller", values)
    assert main(["export", "rc", "--params", str(params), "-o", str(tmp_path / "o")]) == 0
    assert "not used by the export (node-level parameters): follow_trajectory" in capsys.readouterr().err
    header = (tmp_path / "o" / "nanopos_rc.h").read_text(encoding="ascii")
    assert "reference_period_s = 0.02" in header and "DampingIntegral" in header
    cc = shutil.which("cc")
    assert cc is not None
    subprocess.run([cc, *CFLAGS, "-o", "law", "main.c", "nanopos_rc.c"], cwd=tmp_path / "o", check=True)
    del values["reference_period_s"]
    params = _params_file(tmp_path, "rc_controller", values)
    assert main(["export", "rc", "--params", str(params), "-o", str(tmp_path / "o2")]) == 1
    assert "rc needs reference_period_s" in capsys.readouterr().err


def test_hysteresis_export_reads_the_compensator_names_and_says_what_it_does_not_export(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The hysteresis_compensator node's file (its estimators on, as by default): the compensator is
    exported with the initial estimates fixed; the note names what is not used; the module needs -lm."""
    from nanopos_control.export import default_values

    values = {**default_values("hysteresis"), "adapt_hysteresis": True, "adapt_gain": True, "forgetting_rate": 3.0,
              "integral_gain": 1e8}
    params = _params_file(tmp_path, "hysteresis_compensator", values)
    assert main(["export", "hysteresis", "--params", str(params), "-o", str(tmp_path / "o")]) == 0
    captured = capsys.readouterr()
    assert "adapt_hysteresis and adapt_gain true: the online estimators" in captured.err
    unused = next(line for line in captured.err.splitlines() if "not used (they act on the estimators only)" in line)
    assert "forgetting_rate" in unused and "integral_gain" not in unused
    assert "nanopos_hysteresis.c -lm" in captured.out
    header = (tmp_path / "o" / "nanopos_hysteresis.h").read_text(encoding="ascii")
    assert "NOT exported: the online identification" in header and "integral_gain = 100000000.0" in header
    cc = shutil.which("cc")
    assert cc is not None
    subprocess.run([cc, *CFLAGS, "-o", "law", "main.c", "nanopos_hysteresis.c", "-lm"], cwd=tmp_path / "o",
                   check=True)
    done = subprocess.run([str(tmp_path / "o" / "law")], input="1e-6 0\n2e-6 1e-6\n", text=True,
                          capture_output=True, check=True)
    law, _ = build_law("hysteresis", values)
    u_py = [law.step(ReferenceSample(r), StageSample(w)) for r, w in ((1e-6, 0.0), (2e-6, 1e-6))]
    np.testing.assert_allclose([float(v) for v in done.stdout.split()], u_py, rtol=1e-12)


def test_mrac_export_reads_the_mrac_controller_names(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The MRAC from a file in the mrac_controller node's names (theta0 and the bounds as lists, as a
    `nanopos param dump` writes them): compiled with -lm, it computes the kernel's first samples."""
    from nanopos_control.export import default_values

    values = {k: (list(v) if isinstance(v, tuple) else v) for k, v in default_values("mrac").items()}
    params = _params_file(tmp_path, "mrac_controller", {**values, "sample_rate_hz": 40000.0})
    assert main(["export", "mrac", "--params", str(params), "-o", str(tmp_path / "o")]) == 0
    captured = capsys.readouterr()
    assert "nanopos_mrac.c -lm" in captured.out and "adaptive law of 17" in captured.out
    header = (tmp_path / "o" / "nanopos_mrac.h").read_text(encoding="ascii")
    assert "nanopos_mrac_update_controller" in header and "fs = 40000.0 Hz" in header
    cc = shutil.which("cc")
    assert cc is not None
    subprocess.run([cc, *CFLAGS, "-o", "law", "main.c", "nanopos_mrac.c", "-lm"], cwd=tmp_path / "o", check=True)
    rows = [(1e-6 * k / 50, 0.9e-6 * k / 50) for k in range(50)]
    done = subprocess.run([str(tmp_path / "o" / "law")], input="\n".join(f"{r!r} {y!r}" for r, y in rows) + "\n",
                          text=True, capture_output=True, check=True)
    law, _ = build_law("mrac", {k: (tuple(v) if isinstance(v, list) else v) for k, v in values.items()},
                       None, 40000.0)
    u_py = [law.step(ReferenceSample(r), StageSample(y)) for r, y in rows]
    np.testing.assert_allclose([float(v) for v in done.stdout.split()], u_py, rtol=1e-12, atol=1e-12 * max(
        abs(u) for u in u_py))
