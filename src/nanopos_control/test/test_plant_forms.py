"""One plant in every form (issue 23 item 1): the Table 3.1 stage as a StagePreset, as a stage YAML file
and as a python-control system (its modal sum G_w (3.2) in µm/V with the stage's W_r = W_a), given to
every analysis and tuning entry point, gives the same numbers; a user-written law is tuned on the
python-control plant; a plant with wrong units or a bad plant file is refused with the reason.

The stage here is table_3_1 without its 100 kHz sensor pole: a python-control plant G(s) is the
structure from the piezo voltage to w, read through W_a only, so it has no place for a sensor
bandwidth between w and W_a (`analysis.plants`). Amplifier bandwidth: none in Table 3.1.

Tolerance: the forms are different realisations of one transfer function (the stage's physical states,
balanced, vs python-control's tf → ss of the modal sum); their frequency responses agree to ~1e-9
relative, as do the measures computed from them (root searches to xtol 1e-9·f, Lyapunov solves).
rtol = 1e-6 leaves a margin of 1000× over that and is still far below any physical difference: raising
every mode's gain by 0.01 % moves the DI bandwidth by 9e-5 relative, ~90× the tolerance (checked below)."""
from __future__ import annotations

import dataclasses
import math
import sys
import textwrap
from pathlib import Path

import control
import numpy as np
import pytest
import yaml

from nanopos_control.analysis import (
    check_closed_loop,
    close_loop,
    instability_reason,
    loop_measures,
    loop_plant,
    lti_plant,
    modal_preset,
    plant_source,
)
from nanopos_control.analysis.closed_loop import LoopPlant
from nanopos_control.laws.damping_integral import DampingIntegral, DampingIntegralParams
from nanopos_control.laws.integral import integral_gain_limit
from nanopos_control.tuning import Tunable, get_scheme, minmax_real_cutoff, tune, tune_law
from nanopos_plant.models.presets import StagePreset, get_preset
from nanopos_plant.models.stage_file import stage_to_mapping

RTOL = 1e-6  # see the module docstring


def _stage() -> StagePreset:
    preset = get_preset("table_3_1")
    chain = preset.config.chain
    chain = dataclasses.replace(chain, sensor=dataclasses.replace(chain.sensor, bandwidth_hz=None))
    return dataclasses.replace(preset, name="table_3_1_ideal_sensor",
                               config=dataclasses.replace(preset.config, chain=chain))


def modal_sum_um_per_v(preset: StagePreset) -> control.TransferFunction:
    """G_w(s) = Σ β_i/(s² + 2ζ_iω_i s + ω_i²) (3.2) of the preset, in µm/V (as the thesis tables print it)."""
    g = control.tf([0.0], [1.0])
    for m in preset.config.active_model().modes:
        g = g + control.tf([m.gain * 1e6], [1.0, 2 * m.damping * m.natural_frequency, m.natural_frequency**2])
    return g


@pytest.fixture(scope="module")
def forms(tmp_path_factory) -> dict[str, object]:
    """name -> the same plant in that form."""
    preset = _stage()
    where = tmp_path_factory.mktemp("plants")
    stage_file = where / "stage.yaml"
    stage_file.write_text(yaml.safe_dump(stage_to_mapping(preset)))
    g = modal_sum_um_per_v(preset)
    filt = preset.config.chain.reconstruction
    assert preset.config.chain.anti_aliasing == filt  # W_r = W_a: one `filters` entry describes both
    plant_file = where / "plant.yaml"
    plant_file.write_text(yaml.safe_dump({
        "transfer_function": {"num": [float(x) for x in g.num[0][0]], "den": [float(x) for x in g.den[0][0]]},
        "input_unit": "V", "output_unit": "um", "sample_rate_hz": preset.sample_rate_hz, "name": "modal sum",
        "filters": {"cutoff_hz": filt.cutoff_hz, "order": filt.order}}))
    return {
        "preset": preset,
        "stage file": str(stage_file),
        "python-control": lti_plant(g, input_unit="V", output_unit="um", sample_rate_hz=preset.sample_rate_hz,
                                    filter_cutoff_hz=filt.cutoff_hz, filter_order=filt.order),
        "plant file": str(plant_file),
    }


def _di() -> DampingIntegral:
    return DampingIntegral(DampingIntegralParams(6.68e10, 2150.0), 1e5)  # Table 3.2's DI row


class UserIntegral:
    """A user's law (no nanopos base class): u = (k/s)(r − y), the documented protocol only."""

    measurement_channels = ("displacement",)

    def __init__(self, gain: float) -> None:
        self.gain = gain

    def controller_lti(self) -> control.StateSpace:
        return control.ss([[0.0]], [[self.gain, -self.gain]], [[1.0]], [[0.0, 0.0]])  # inputs [r, y], output u (V)


def _numbers(m) -> list[float]:
    return [m.bandwidth_hz, m.h2_noise, m.hinf_disturbance, m.gain_margin_db, m.phase_margin_deg, m.max_pole_real,
            m.peak_t_db, m.flatness_cost]


def test_every_form_is_what_it_says(forms):
    assert isinstance(plant_source(forms["preset"]), StagePreset)
    assert isinstance(plant_source(forms["stage file"]), StagePreset)
    for name in ("python-control", "plant file"):
        assert isinstance(plant_source(forms[name]), LoopPlant)
    # the modes read off G (for a scheme's bounds) are the preset's, to rounding
    read = sorted(modal_preset(plant_source(forms["plant file"])).config.model.modes, key=lambda m: m.natural_frequency)
    for got, want in zip(read, forms["preset"].config.model.modes, strict=True):
        np.testing.assert_allclose([got.gain, got.damping, got.natural_frequency],
                                   [want.gain, want.damping, want.natural_frequency], rtol=1e-9)


@pytest.mark.parametrize("law", [_di, lambda: UserIntegral(0.5 * integral_gain_limit(2.54, 0.0196, 10430.0876))],
                         ids=["di", "user law"])
def test_the_analysis_entry_points_give_the_same_numbers_for_every_form(forms, law):
    reference = loop_measures(law(), forms["preset"])
    f = np.logspace(0, np.log10(5e4), 200)
    t_ref = control.frequency_response(close_loop(law(), forms["preset"]).T, 2 * np.pi * f).complex.reshape(-1)
    for name, plant in forms.items():
        m = loop_measures(law(), plant)
        assert m.stable
        np.testing.assert_allclose(_numbers(m), _numbers(reference), rtol=RTOL, err_msg=name)
        t = control.frequency_response(close_loop(law(), plant).T, 2 * np.pi * f).complex.reshape(-1)
        np.testing.assert_allclose(t, t_ref, rtol=RTOL, err_msg=name)
        stable, worst = check_closed_loop(law(), plant)
        assert stable and worst.real == pytest.approx(reference.max_pole_real, rel=RTOL)
        lp = loop_plant(plant, _di().stage_requirements())  # loop_plant too takes every form
        assert lp.requirements["filter_cutoff_hz"] == 2150.0


def test_a_destabilising_gain_is_named_the_same_on_every_form(forms):
    law = DampingIntegral(DampingIntegralParams(6.68e12, 2150.0), 1e5)
    messages = {name: instability_reason(law, plant, "integral_gain") for name, plant in forms.items()}
    ref = messages["preset"]
    assert ref and "integral_gain 6.68e+12 makes the loop unstable" in ref
    assert all(m is not None and m.split("pole at")[0] == ref.split("pole at")[0] for m in messages.values())


def test_the_difference_the_tolerance_allows_is_far_below_a_physical_one(forms):
    preset = forms["preset"]
    g = modal_sum_um_per_v(preset) * 1.0001  # every gain 0.01 % up
    moved = lti_plant(g, output_unit="um", sample_rate_hz=1e5, filter_cutoff_hz=20e3)
    a, b = loop_measures(_di(), preset).bandwidth_hz, loop_measures(_di(), moved).bandwidth_hz
    assert abs(b - a) / a > 30 * RTOL


def test_the_figure_takes_every_form(forms):
    from nanopos_control.analysis.loop_figure import loop_figure

    f = np.logspace(0, np.log10(5e4), 100)
    curves = {name: loop_figure(_di(), plant, frequencies_hz=f).axes[0].lines[1].get_ydata()
              for name, plant in forms.items()}
    for name, ydata in curves.items():
        np.testing.assert_allclose(ydata, curves["preset"], rtol=RTOL, atol=1e-9, err_msg=name)


@pytest.mark.parametrize("scheme", ["integral", "di"])
def test_tune_gives_the_same_optimum_on_every_form(forms, scheme):
    # a grid search: the grids are the same (bounds from the same modes, to ~1e-15), so the same point wins
    results = {name: tune(scheme, plant, method="grid") for name, plant in forms.items()}
    ref = results["preset"]
    for name, result in results.items():
        assert result.values.keys() == ref.values.keys()
        np.testing.assert_allclose(list(result.values.values()), list(ref.values.values()), rtol=1e-9, err_msg=name)
        assert result.cost == pytest.approx(ref.cost, rel=RTOL), name
        np.testing.assert_allclose(_numbers(result.measures), _numbers(ref.measures), rtol=RTOL, err_msg=name)


def test_the_chapter_3_and_4_design_functions_take_every_form(forms):
    from nanopos_control import analysis_ch4
    from nanopos_control.laws.proportional_integral import ProportionalIntegralParams

    cutoffs = {name: minmax_real_cutoff(plant) for name, plant in forms.items()}
    for name, (fc, worst) in cutoffs.items():
        assert fc == pytest.approx(cutoffs["preset"][0], rel=1e-4), name  # bounded search, xatol 1e-3 Hz
        assert worst == pytest.approx(cutoffs["preset"][1], rel=1e-4), name
    params = ProportionalIntegralParams(0.5, 2e7, 2000.0)
    reference = analysis_ch4.pi_measures(params, forms["preset"])
    for name, plant in forms.items():
        got = analysis_ch4.pi_measures(params, plant)
        assert got.stable == reference.stable
        np.testing.assert_allclose([got.gain_margin_db, got.phase_margin_deg, got.peak_t_db, got.h2_t],
                                   [reference.gain_margin_db, reference.phase_margin_deg, reference.peak_t_db,
                                    reference.h2_t], rtol=RTOL, err_msg=name)
        assert analysis_ch4.max_pole_real_part(params, plant) == pytest.approx(
            analysis_ch4.max_pole_real_part(params, forms["preset"]), rel=RTOL)
    # the stability limit by bisection (stops at hi/lo < 1 + 1e-7) and the min-max cut-off (4.20) (a bounded
    # search at a kink of max Re λ: the cut-off to 1e-4 as for (3.48) above, the attained value to RTOL)
    limits = {name: analysis_ch4.integral_gain_limit(0.5, 2000.0, plant) for name, plant in forms.items()}
    cut = {name: analysis_ch4.minmax_real_part_cutoff(0.5, 2e7, plant, points=20) for name, plant in forms.items()}
    for name in forms:
        assert limits[name] == pytest.approx(limits["preset"], rel=1e-6), name
        assert cut[name][0] == pytest.approx(cut["preset"][0], rel=1e-4), name
        assert cut[name][1] == pytest.approx(cut["preset"][1], rel=RTOL), name


def test_a_user_law_is_tuned_on_the_python_control_plant_as_on_the_preset(forms):
    k_star = integral_gain_limit(2.54, 0.0196, 10430.0876)  # (3.16) on Table 3.1's dominant mode
    space = [Tunable("gain", 0.01 * k_star, 2.0 * k_star, 0.1 * k_star)]
    results = {name: tune_law(lambda v: UserIntegral(v["gain"]), space, forms[name], method="grid",
                              grid_points=15, name="user integral")
               for name in ("preset", "python-control", "plant file")}
    for name, result in results.items():
        assert result.measures.stable and isinstance(result.law, UserIntegral)
        assert result.values["gain"] == pytest.approx(results["preset"].values["gain"], rel=1e-12), name
        assert result.cost == pytest.approx(results["preset"].cost, rel=RTOL), name
    refined = tune_law(lambda v: UserIntegral(v["gain"]), space, forms["python-control"], max_evaluations=80)
    # Nelder-Mead from the best grid point improves on it and stays stable (the three-mode stage with its
    # filters tolerates a little more than the single-mode limit (3.16), so k* is not an upper bound here)
    assert refined.cost <= results["python-control"].cost and refined.measures.stable
    assert space[0].lower <= refined.values["gain"] <= space[0].upper


def test_the_units_of_a_python_control_plant_are_stated_and_checked():
    g = modal_sum_um_per_v(_stage())
    in_si = lti_plant(g * 1e-6, sample_rate_hz=1e5)  # m/V
    for stated, scale in (("um", 1.0), ("µm", 1.0), ("nm", 1e3), ("mm", 1e-3)):
        lp = lti_plant(g * scale, output_unit=stated, sample_rate_hz=1e5)
        np.testing.assert_allclose(loop_measures(UserIntegral(1e9), lp).hinf_disturbance,
                                   loop_measures(UserIntegral(1e9), in_si).hinf_disturbance, rtol=1e-9)
    in_mv = lti_plant(g * 1e-3, input_unit="mV", output_unit="um", sample_rate_hz=1e5)  # µm per mV = 1e3 µm/V
    assert loop_measures(UserIntegral(1e6), in_mv).hinf_disturbance == pytest.approx(
        loop_measures(UserIntegral(1e6), in_si).hinf_disturbance, rel=1e-9)
    with pytest.raises(ValueError, match="output_unit 'inch' is not a unit"):
        lti_plant(g, output_unit="inch")
    with pytest.raises(ValueError, match="input_unit 'A' is not a unit"):
        lti_plant(g, input_unit="A")


def _plant_file(tmp_path: Path, **content) -> str:
    path = tmp_path / "plant.yaml"
    path.write_text(yaml.safe_dump(content))
    return str(path)


def test_a_bad_plant_file_or_reference_is_refused_with_the_reason(tmp_path):
    tf = {"num": [1e3], "den": [1.0, 100.0, 1e8]}
    cases = [
        ({"transfer_function": tf, "output_unit": "m", "sample_rate_hz": 1e5}, "missing input_unit"),
        ({"transfer_function": tf, "state_space": {}, "input_unit": "V", "output_unit": "m", "sample_rate_hz": 1e5},
         "exactly one of"),
        ({"transfer_function": {"num": [1.0]}, "input_unit": "V", "output_unit": "m", "sample_rate_hz": 1e5},
         "exactly the keys num, den"),
        ({"transfer_function": tf, "input_unit": "V", "output_unit": "m", "sample_rate_hz": 1e5, "gain": 2},
         r"unknown keys \['gain'\]"),
        ({"transfer_function": {"num": [1.0, 0.0, 0.0], "den": [1.0, 1.0, 1.0]}, "input_unit": "V",
          "output_unit": "m", "sample_rate_hz": 1e5}, "strictly proper"),
        ({"transfer_function": {"num": ["x"], "den": [1.0, 1.0]}, "input_unit": "V", "output_unit": "m",
          "sample_rate_hz": 1e5}, "must be numbers"),
        ({"state_space": {"A": [[-1.0]], "B": [[1.0]], "C": [[1.0]], "D": [[0.0]]}, "input_unit": "V",
          "output_unit": "furlong", "sample_rate_hz": 1e5}, "output_unit 'furlong'"),
    ]
    for content, reason in cases:
        with pytest.raises(ValueError, match=reason):
            plant_source(_plant_file(tmp_path, **content))
    with pytest.raises(ValueError, match="cannot import"):
        plant_source("no_such_module_here:plant")
    with pytest.raises(ValueError, match="unknown stage"):
        plant_source("table_9_9")


def test_a_module_attribute_reference_names_a_python_control_plant(tmp_path, monkeypatch):
    (tmp_path / "my_stage_model.py").write_text(textwrap.dedent('''
        import control
        from nanopos_control.analysis import lti_plant
        G_UM = control.tf([2.54e6], [1.0, 2 * 0.0196 * 10430.0876, 10430.0876**2])
        PLANT = lti_plant(G_UM, input_unit="V", output_unit="um", sample_rate_hz=1e5, name="one mode")
        NOT_A_PLANT = 3
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        lp = plant_source("my_stage_model:PLANT")
        assert isinstance(lp, LoopPlant) and lp.name == "one mode" and lp.sample_rate_hz == 1e5
        result = tune("integral", "my_stage_model:PLANT", method="grid")
        assert result.measures.stable and result.plant == "one mode"
        bare = plant_source("my_stage_model:G_UM")  # a bare system: read as V → m (SI), no loop rate
        assert bare.sample_rate_hz is None
        with pytest.raises(ValueError, match="no loop rate"):
            tune("integral", bare)
        with pytest.raises(ValueError, match="is a int, not a python-control system"):
            plant_source("my_stage_model:NOT_A_PLANT")
    finally:
        sys.modules.pop("my_stage_model", None)


def test_schemes_a_python_control_plant_cannot_serve_say_why():
    lp = lti_plant(modal_sum_um_per_v(_stage()), output_unit="um", sample_rate_hz=1e5)
    with pytest.raises(ValueError, match="force-sensor"):
        tune("iff", lp)
    with pytest.raises(ValueError, match="charge model"):
        tune("psd", lp)
    no_mode = lti_plant(control.tf([1e3], [1.0, 1e4]), sample_rate_hz=1e5)
    with pytest.raises(ValueError, match="no resonant mode"):
        tune("integral", no_mode)
    assert math.isfinite(loop_measures(UserIntegral(1e3), no_mode).max_pole_real)
    assert get_scheme("integral").name == "integral"
