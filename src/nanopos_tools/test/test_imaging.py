"""Imaging (issue #13): synthetic samples, the two-axis scan, SPM image formation, distortion
figures, scan bags and `nanopos image`."""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from nanopos_plant.models.samples_surface import (
    CalibrationGrating,
    RoughSurface,
    StepsAndPits,
    default_grating,
    surface_from_spec,
)
from nanopos_tools.cli.main import main
from nanopos_tools.imaging.compare import QUICK
from nanopos_tools.imaging.image import ScanSignals, distortion, estimate_pitch, form_images
from nanopos_tools.imaging.record import read_scan, write_scan_bag
from nanopos_tools.imaging.scan import (
    CrossCoupling,
    SlowAxisTrajectory,
    fast_axis_trajectory,
    ideal_record,
    run_scan,
    stage_hysteresis,
)

GRATING = default_grating()  # 0.5 µm pitch, 20 nm pillars, 50 nm side walls


# -- samples ------------------------------------------------------------------------------------
def test_grating_has_its_step_height_and_pitch() -> None:
    g = CalibrationGrating(0.4e-6, 0.6e-6, 15e-9, edge_width=30e-9).validated()
    assert g.height(0.0, 0.0) == pytest.approx(15e-9, rel=1e-12)  # pillar centre: exactly H
    assert g.height(0.2e-6, 0.0) == pytest.approx(0.0, abs=1e-21)  # gap centre: exactly 0
    x = np.linspace(-1e-6, 1e-6, 101)
    assert np.allclose(g.height(x + 0.4e-6, 0.3e-6 + 0.6e-6), g.height(x, 0.3e-6), atol=1e-20)


def test_surface_specs_rebuild_the_same_surface() -> None:
    x, y = np.meshgrid(np.linspace(-1e-6, 1e-6, 17), np.linspace(-1e-6, 1e-6, 13))
    for s in (GRATING, StepsAndPits(2e-9, 0.3e-6, 4e-9, 0.1e-6, seed=3).validated(),
              RoughSurface(3e-9, 0.1e-6, seed=5).validated()):
        twin = surface_from_spec(json.loads(json.dumps(s.spec())))
        assert np.array_equal(twin.height(x, y), s.height(x, y))


def test_rough_surface_has_the_requested_rms() -> None:
    s = RoughSurface(2e-9, 50e-9, seed=2).validated()
    x, y = np.meshgrid(np.linspace(0, 5e-6, 200), np.linspace(0, 5e-6, 200))
    # 100 correlation lengths square: sampling error of the RMS a few %, 400 modes add ~5 %
    assert np.std(s.height(x, y)) == pytest.approx(2e-9, rel=0.15)


def test_bad_sample_parameters_name_the_field() -> None:
    with pytest.raises(ValueError, match="pitch_x"):
        CalibrationGrating(-1e-6, 1e-6, 1e-9).validated()
    with pytest.raises(ValueError, match="edge_width"):
        CalibrationGrating(0.2e-6, 0.2e-6, 1e-9, edge_width=0.1e-6).validated()
    with pytest.raises(ValueError, match="kind"):
        surface_from_spec({"kind": "moon"})


# -- trajectories and coupling ----------------------------------------------------------------
def test_rows_start_at_an_x_minimum_and_the_staircase_holds_y_over_each_line() -> None:
    c = replace(QUICK, y_mode="staircase").validated()
    fs = c.fs
    k_line = int(round(c.first_line_s * fs))
    per_line = int(round(fs / c.line_rate_hz))
    x, _, _ = fast_axis_trajectory(c).frame(k_line - per_line // 2, per_line)
    assert abs(int(np.argmin(x)) - per_line // 2) <= 1  # the x minimum (rounded corner) starts the row
    y, _, _ = SlowAxisTrajectory(c).frame(k_line, c.lines * per_line)
    x_all, _, _ = fast_axis_trajectory(c).frame(k_line, c.lines * per_line)
    imaged = np.abs(x_all) <= c.linear_amplitude
    rows = np.arange(y.size) // per_line
    expected = -0.5 * c.line_pitch * (c.lines - 1) + c.line_pitch * rows
    assert np.allclose(y[imaged], expected[imaged], atol=1e-15)  # steps only in the turnarounds


def test_cross_coupling_puts_a_fraction_of_x_into_y() -> None:
    base = replace(QUICK, scheme="feedforward", lines=4, settle_lines=2, hysteresis_set=None).validated()
    plain = run_scan(base, GRATING)
    coupled = run_scan(replace(base, coupling=0.02), GRATING)
    dy = coupled.y.true_displacement - plain.y.true_displacement
    # d_w is held over the sample after the x sample it copies: one-sample lag
    assert np.allclose(dy[1:], 0.02 * plain.x.true_displacement[:-1], atol=1e-12)
    cc = CrossCoupling(0.5)
    cc.feed(10, np.array([1.0, 2.0]))
    assert (cc.value(10), cc.value(11)) == (0.5, 1.0)


def test_stage_hysteresis_keeps_the_row_shape_on_the_stage_gain() -> None:
    h = stage_hysteresis("5um_5hz", 3.6e-8)
    assert h.gain == 3.6e-8 and h.alpha == pytest.approx(2.10e-2)
    assert h.c / h.gain == pytest.approx((4.29e-3 / 2.10e-2) / 0.155, rel=1e-9)  # c/K of Table 2.1 (2.4)


# -- image formation -------------------------------------------------------------------------
def test_ideal_scan_reproduces_the_ground_truth() -> None:
    config = replace(QUICK, lines=24, pixels=96).validated()  # 19 nm pixels on 50 nm side walls
    images = form_images(ScanSignals.from_record(ideal_record(config, GRATING)))
    fig = distortion(images, GRATING)
    for f in (fig.trace, fig.retrace):
        assert f.filled_fraction == 1.0
        # pixel mean vs point value: curvature of the tanh side walls × pixel², < 2 % of the 20 nm step
        assert f.rms_height_error < 0.02 * GRATING.step_height
        assert abs(f.shift_x) < 2e-9
    assert abs(fig.trace_retrace_offset) < 2e-9


def test_known_pitch_is_recovered_from_the_image() -> None:
    g = CalibrationGrating(0.36e-6, 0.45e-6, 10e-9, edge_width=30e-9).validated()
    config = replace(QUICK, lines=64, pixels=64).validated()
    fig = distortion(form_images(ScanSignals.from_record(ideal_record(config, g))), g)
    assert fig.trace.pitch_x == pytest.approx(0.36e-6, rel=2e-3)  # 5 periods in the window: LS fit ~0.1 %
    # 4 periods on 64 rows (measured 0.05 %); with 32 rows the pillars' 5th harmonic aliases (~1 %)
    assert fig.trace.pitch_y == pytest.approx(0.45e-6, rel=2e-3)
    u = np.arange(50) * 20e-9
    stripes = np.tile(np.sin(2 * np.pi * u / 0.31e-6), (3, 1))
    assert estimate_pitch(stripes, 20e-9, 0.3e-6) == pytest.approx(0.31e-6, rel=1e-4)


def test_position_error_shifts_trace_and_retrace_apart() -> None:
    """A pure lag of the x stage shifts trace and retrace by ∓v·τ: the figures must find it."""
    config = replace(QUICK, lines=16, pixels=96).validated()
    rec = ideal_record(config, GRATING)
    tau = 1e-4  # s
    lagged_x = fast_axis_trajectory(config).evaluate(rec.x.t - tau)[0]
    height = GRATING.height(lagged_x, rec.y.r)
    signals = replace(ScanSignals.from_record(rec), height=height)
    fig = distortion(form_images(signals), GRATING)
    v = fast_axis_trajectory(config).slope
    assert fig.trace.shift_x == pytest.approx(v * tau, rel=0.05)  # sub-pixel peak of a 19 nm grid
    assert fig.trace_retrace_offset == pytest.approx(-2 * v * tau, rel=0.05)
    measured = form_images(replace(signals, measured_x=lagged_x), "measured")
    assert abs(distortion(measured, GRATING).trace.shift_x) < 3e-9  # the sensor knows where it was


# -- closed loop vs feed-forward at 80 lines/s --------------------------------------------------
def test_closed_loop_distorts_less_than_open_loop_feedforward_at_80_lines_per_second() -> None:
    base = replace(QUICK, line_rate_hz=80.0).validated()
    ff = distortion(form_images(ScanSignals.from_record(run_scan(replace(base, scheme="feedforward"), GRATING))),
                    GRATING)
    rc = distortion(form_images(ScanSignals.from_record(run_scan(replace(base, scheme="di_rc"), GRATING))),
                    GRATING)
    print(f"80 lines/s RMS height error: FF {ff.trace.rms_height_error * 1e9:.2f} nm, "
          f"DI+RC {rc.trace.rms_height_error * 1e9:.2f} nm")
    # measured 6.98 vs 3.25 nm (quick size): the hysteresis of open-loop FF vs RC after 8 lines
    assert rc.trace.rms_height_error < 0.7 * ff.trace.rms_height_error
    assert abs(rc.trace.pitch_y_error_rel or 0) < abs(ff.trace.pitch_y_error_rel or 0)  # y: PI vs FF


# -- bags and the command line ---------------------------------------------------------------
@pytest.fixture(scope="module")
def scan_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    config = replace(QUICK, scheme="di", lines=8, settle_lines=2).validated()
    record = run_scan(config, GRATING)
    path = tmp_path_factory.mktemp("imaging") / "scan"
    write_scan_bag(path, record)
    return path, record


def test_bag_round_trip_gives_the_same_images(scan_bag: tuple[Path, object]) -> None:
    path, record = scan_bag
    signals, meta = read_scan(path)
    direct = distortion(form_images(ScanSignals.from_record(record)), GRATING).to_dict()
    from_bag = distortion(form_images(signals), surface_from_spec(meta["surface"])).to_dict()
    assert from_bag == direct


def test_cli_image_json(scan_bag: tuple[Path, object], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = scan_bag
    png = tmp_path / "img.png"
    assert main(["image", str(path), "--json", "-o", str(png), "--position", "measured"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["position"] == "measured" and doc["scheme"] == "di" and png.stat().st_size > 1000
    assert set(doc["figures"]) == {"trace", "retrace", "trace_retrace_offset"}
    assert doc["figures"]["trace"]["pitch_x"] > 0


def test_cli_image_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["image", str(tmp_path / "nothing")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err
    assert main(["image", "compare", str(tmp_path / "c"), "--schemes", "magic"]) == 1
    assert "unknown scheme" in capsys.readouterr().err


def test_cli_scan_and_compare_quick(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "s"
    assert main(["image", "scan", str(bag), "--quick", "--lines", "4", "--settle-lines", "1", "--scheme", "mrc",
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["config"]["scheme"] == "mrc"
    out = tmp_path / "cmp"
    assert main(["image", "compare", str(out), "--quick", "--lines", "4", "--settle-lines", "1",
                 "--schemes", "feedforward,di", "--line-rates", "80", "--no-bags", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [r["scheme"] for r in doc["runs"]] == ["ideal", "feedforward", "di"]
    assert Path(doc["figure"]).stat().st_size > 1000


def test_the_shipped_imaging_experiment_drives_the_comparison(tmp_path):
    # issue 13 item 4: the shipped grating experiment (10 and 80 lines/s, five schemes), quick size.
    import json as _json
    import subprocess as _subprocess
    import sys as _sys

    result = _subprocess.run([_sys.executable, "-m", "nanopos_tools.cli.main", "image", "compare", str(tmp_path),
                              "--experiment", "grating_comparison", "--quick", "--no-bags", "--json"],
                             capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    document = _json.loads(result.stdout)
    runs = {(r["scheme"], r["line_rate_hz"]) for r in document["runs"]}
    for scheme in ("feedforward", "hysteresis", "di", "mrc", "di_rc"):
        assert {(scheme, 10.0), (scheme, 80.0)} <= runs
    assert (tmp_path / "comparison.png").stat().st_size > 10_000
