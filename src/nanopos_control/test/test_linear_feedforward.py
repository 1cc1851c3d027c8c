"""Linear feed-forward (2.9): u = r / K, no measurement, no loop."""
import pytest

from nanopos_control.analysis import check_closed_loop
from nanopos_control.laws.linear_feedforward import LinearFeedforward, LinearFeedforwardParams
from nanopos_plant.models.presets import get_preset
from nanopos_plant.models.samples import ReferenceSample, StageSample


def test_output_is_the_reference_over_the_linear_gain_whatever_the_measurement():
    law = LinearFeedforward(LinearFeedforwardParams(linear_gain=0.111e-6), sample_rate_hz=100e3)
    for y in (0.0, 5e-6, -3e-6):
        assert law.step(ReferenceSample(1.11e-6), StageSample(y)) == pytest.approx(10.0, rel=1e-12)


def test_bad_gain_is_rejected_with_the_equation():
    with pytest.raises(ValueError, match=r"linear_gain.*\(2.9\)"):
        LinearFeedforwardParams(linear_gain=-1.0).validated()


def test_open_loop_on_a_stable_stage_is_stable():
    preset = get_preset("table_3_1")
    law = LinearFeedforward(LinearFeedforwardParams(preset.model.dc_gain()), preset.sample_rate_hz)
    stable, worst = check_closed_loop(law, preset.name)
    assert stable and worst.real < 0
