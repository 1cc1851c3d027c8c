"""The designed loop's figure and `nanopos loop` (issue 23 item 2): Bode of L, T, E, N and |D| with the
bandwidth, margins and norms marked, Nyquist of L, closed-loop poles — checked against the loop maps
computed independently with python-control; `tune --plot/--write-params` and `loop --params` agree."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import control
import numpy as np
import pytest
import yaml

from nanopos_control.analysis.closed_loop import close_loop
from nanopos_control.analysis.loop_figure import loop_figure
from nanopos_control.analysis.measures import loop_measures
from nanopos_control.analysis.stage import loop_plant
from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams


def _db(sys_: control.StateSpace, f: np.ndarray) -> np.ndarray:
    response = control.frequency_response(sys_, 2 * np.pi * f)
    return 20 * np.log10(np.abs(np.asarray(response.complex).reshape(-1)))


def test_the_figure_draws_the_loop_maps_and_marks_the_measures():
    plant = loop_plant("table_3_1")
    law = DampingIntegral(DampingIntegralParams(6.68e10, 2150.0), plant.sample_rate_hz)  # Table 3.2's DI row
    loop = close_loop(law, plant)
    m = loop_measures(loop, plant)
    f = np.logspace(0, np.log10(plant.sample_rate_hz / 2), 400)
    fig = loop_figure(loop, plant, m, frequencies_hz=f, title="DI")
    magnitude, phase, disturbance, nyquist, poles = fig.axes
    lines = {line.get_label().split(":")[0].split(" ")[0]: line for line in magnitude.lines
             if line.get_label()[0] != "_"}
    # each curve is the map it names (python-control on the closed loop, independently of the figure)
    np.testing.assert_allclose(lines["T"].get_ydata(), _db(loop.T, f), rtol=1e-9)
    np.testing.assert_allclose(lines["E"].get_ydata(), _db(loop.E, f), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(lines["L"].get_ydata(), _db(loop.loop_gain, f), rtol=1e-9)
    np.testing.assert_allclose(lines["N"].get_ydata(), _db(loop.N("displacement"), f), rtol=1e-9)
    # the measures are marked with the values loop_measures gives
    assert f"bandwidth {m.bandwidth_hz:.4g} Hz" in lines["E"].get_label()
    assert any(line.get_xdata()[0] == m.bandwidth_hz for line in magnitude.lines if len(line.get_xdata()) == 2)
    title = nyquist.get_title()
    assert f"{m.gain_margin_db:.3g} dB" in title and f"{m.phase_margin_deg:.3g} deg" in title
    assert f"{m.hinf_disturbance * 1e9:.3g} nm/V" in disturbance.lines[0].get_label()
    drawn = poles.collections[0].get_offsets()
    expected = np.asarray(m.closed_loop_poles)
    np.testing.assert_allclose(np.sort_complex(drawn[:, 0] + 1j * drawn[:, 1]), np.sort_complex(expected), rtol=1e-9)
    assert "stable" in poles.get_title() and phase.lines


def _nanopos(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "nanopos_tools.cli.main", *args], capture_output=True, text=True,
                          timeout=300)


def test_tune_writes_the_plant_with_the_optimum_and_loop_reads_it_back(tmp_path: Path):
    params, png = tmp_path / "di.yaml", tmp_path / "tuned.png"
    tuned = _nanopos("tune", "di", "--method", "grid", "--max-evaluations", "30", "--write-params", str(params),
                     "--plot", str(png), "--json")
    assert tuned.returncode == 0, tuned.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    document = yaml.safe_load(params.read_text())
    assert document["/**/di_controller"]["ros__parameters"]["plant_preset"] == "table_3_1"
    assert document["/**/stage"]["ros__parameters"] == {"preset": "table_3_1"}
    shown = _nanopos("loop", "di", "--params", str(params), "--json")
    assert shown.returncode == 0, shown.stderr
    loop, tune = json.loads(shown.stdout), json.loads(tuned.stdout)
    assert loop["plant"] == "table_3_1" and set(loop["sources"].values()) == {str(params)}
    # the same law on the same plant: the same measures (the file keeps every digit of the optimum)
    for name in ("bandwidth_hz", "h2_noise", "hinf_disturbance", "gain_margin_db", "phase_margin_deg"):
        assert loop["measures"][name] == pytest.approx(tune["measures"][name], rel=1e-9), name


def test_loop_says_where_each_value_came_from_and_what_it_did_not_use(tmp_path: Path):
    params = tmp_path / "p.yaml"
    params.write_text(yaml.safe_dump({"/**/di_controller": {"ros__parameters": {"integral_gain": 5.0e10,
                                                                                 "axis": "x"}}}))
    shown = _nanopos("loop", "di", "--params", str(params), "--set", "filter_cutoff_hz=2000")
    assert shown.returncode == 0, shown.stderr
    assert "integral_gain                5e+10  (" + str(params) + ")" in shown.stdout
    assert "filter_cutoff_hz             2000  (--set)" in shown.stdout
    assert "axis is not a parameter of the di law: not used" in shown.stderr
    started = _nanopos("loop", "irc", "--json")  # nothing given: the node's declared defaults (Table 3.3)
    assert set(json.loads(started.stdout)["sources"].values()) == {"irc_controller's default on table_3_1"}
    unstable = json.loads(_nanopos("loop", "di", "--set", "integral_gain=5e12", "--json").stdout)
    assert unstable["measures"]["stable"] is False and unstable["measures"]["bandwidth_hz"] is None
    assert math.isfinite(unstable["measures"]["max_pole_real"]) and unstable["measures"]["max_pole_real"] > 0
    typo = _nanopos("loop", "di", "--set", "integral_gian=1")
    assert typo.returncode == 1 and "did you mean 'integral_gain'" in typo.stderr and "Traceback" not in typo.stderr
