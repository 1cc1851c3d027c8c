"""Presets carry the thesis' identified parameters and the chapters' sample rates."""
from __future__ import annotations

import math

import control
import numpy as np
import pytest

from nanopos_plant.models.presets import get_preset, preset_names
from nanopos_plant.models.signal_chain import plant_lti

UM = 1e-6


def test_all_documented_presets_exist() -> None:
    assert set(preset_names()) == {
        "table_2_1", "table_3_1", "table_4_1", "table_5_1_payload", "table_5_1_no_payload",
        "table_6_1_payload", "table_6_1_no_payload",
    }
    with pytest.raises(ValueError, match="unknown stage preset"):
        get_preset("table_9_9")


@pytest.mark.parametrize(
    "name, fs",
    [("table_2_1", 50e3), ("table_3_1", 100e3), ("table_4_1", 100e3), ("table_5_1_payload", 10e3),
     ("table_6_1_no_payload", 40e3)],
)
def test_sample_rates_follow_the_chapters(name: str, fs: float) -> None:
    assert get_preset(name).sample_rate_hz == fs


# The thesis prints derived quantities beside the identified ones; they must follow from ours.
@pytest.mark.parametrize(
    "name, k_um_per_v, f0_hz, zeta",
    [
        ("table_4_1", 0.111, 704.0, 0.0163),  # Table 4.1 / §4.2.2: K = beta0/omega0^2 = 0.111 µm/V
        ("table_5_1_payload", 0.114, 423.0, 0.0146),  # Table 5.1 (1)
        ("table_5_1_no_payload", 0.116, 483.0, 0.0143),  # Table 5.1 (2)
        ("table_6_1_payload", 0.109, 677.0, 0.0149),  # Table 6.1 (1)
        ("table_6_1_no_payload", 0.107, 744.0, 0.0140),  # Table 6.1 (2)
    ],
)
def test_single_mode_tables_reproduce_printed_gain_frequency_damping(
    name: str, k_um_per_v: float, f0_hz: float, zeta: float
) -> None:
    model = get_preset(name).model
    (mode,) = model.modes
    # b0, a0 and b0/a0 are each printed to 3 significant figures: the rounding of b0 and a0
    # (<= 0.45 % together) plus half a unit of the printed ratio gives <= 0.001 µm/V
    assert model.dc_gain() / UM == pytest.approx(k_um_per_v, abs=0.001)
    # f0 = sqrt(a0)/2pi: a0's rounding (<= 0.23 %) halves under the root, plus half a printed Hz
    assert mode.frequency_hz == pytest.approx(f0_hz, abs=0.5 + 0.0012 * f0_hz)
    # zeta = a1 / (2 sqrt(a0)): a1 and a0 rounding (<= 0.5 %) plus half a printed unit
    assert mode.damping == pytest.approx(zeta, abs=0.00005 + 0.005 * zeta)


def test_table_3_1_has_three_modes_with_piston_mode_at_1660_hz() -> None:
    model = get_preset("table_3_1").model
    assert [round(m.frequency_hz) for m in model.modes] == [490, 1660, 3400]
    dominant = max(model.modes, key=lambda m: m.static_gain)
    assert dominant.frequency_hz == pytest.approx(1660)  # §3.2.5: the second mode is the piston mode
    assert model.charge is not None and model.charge.capacitance == pytest.approx(195e-9)
    assert model.force is not None and model.force.feedthrough == pytest.approx(0.0451 * UM)


def test_psd_inductance_estimate_3_43() -> None:
    model = get_preset("table_3_1").model
    assert model.charge is not None
    inductance = 1.0 / (model.charge.capacitance * model.modes[1].natural_frequency ** 2)
    assert inductance == pytest.approx(47.1e-3, abs=0.06e-3)  # (3.43) prints 47.1 mH


def test_plant_dc_gain_equals_model_dc_gain_for_every_preset() -> None:
    for name in preset_names():
        preset = get_preset(name)
        g = plant_lti(preset)
        # filters and sensor have unit DC gain; the amplifier gain cancels the DAC scaling
        assert control.dcgain(g) == pytest.approx(preset.model.dc_gain(), rel=1e-9)


def test_ch2_stage_mode_at_535_hz() -> None:
    (mode,) = get_preset("table_2_1").model.modes
    assert mode.frequency_hz == pytest.approx(535.0)
    assert math.isclose(get_preset("table_2_1").model.dc_gain(), 0.155 * UM)
    assert np.isfinite(mode.damping)
