"""A user's stage as YAML: thesis presets round-trip exactly; malformed files name the bad field."""
import pytest
import yaml

from nanopos_plant.models.presets import get_preset, preset_names
from nanopos_plant.models.stage_file import StageFileError, load_stage_file, resolve_stage, stage_to_mapping


@pytest.mark.parametrize("name", preset_names())
def test_every_preset_round_trips_through_yaml(tmp_path, name):
    preset = get_preset(name)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(stage_to_mapping(preset)))
    loaded = load_stage_file(path).preset
    assert loaded.config == preset.config
    assert loaded.sample_rate_hz == preset.sample_rate_hz


def test_resolve_takes_a_name_or_a_path(tmp_path):
    assert resolve_stage("table_3_1").preset.name == get_preset("table_3_1").name
    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump({"sample_rate_hz": 1.0e4, "modes": [
        {"gain": 0.8, "damping": 0.0146, "natural_frequency_hz": 423.0}]}))
    stage = resolve_stage(str(path))
    assert stage.preset.name == "mine" and len(stage.preset.config.model.modes) == 1
    with pytest.raises(StageFileError, match="not a preset"):
        resolve_stage("table_9_9")


@pytest.mark.parametrize("document, message", [
    ({"modes": [{"gain": 1.0, "damping": 0.1, "natural_frequency_hz": 1.0}]}, "sample_rate_hz: missing"),
    ({"sample_rate_hz": 1e4, "modes": []}, "modes: expected a non-empty list"),
    ({"sample_rate_hz": 1e4, "modes": [{"gain": 1.0, "damping": "low", "natural_frequency_hz": 1.0}]},
     r"modes\[0\].damping: expected a number"),
    ({"sample_rate_hz": 1e4, "modes": [{"gain": 1.0, "damping": 0.1}]}, "exactly one of natural_frequency"),
    ({"sample_rate_hz": 1e4, "modes": [{"gain": 1.0, "damping": 0.1, "natural_frequency_hz": 1.0}],
      "signal_chain": {"amplifier": {"gain": 20.0, "limits": 110.0}}}, r"signal_chain.amplifier: unknown field"),
    ({"sample_rate_hz": 1e4, "modes": [{"gain": 1.0, "damping": 0.1, "natural_frequency_hz": 1.0}],
      "signal_chain": {"dac": {"bits": 16.5}}}, r"signal_chain.dac.bits: expected a whole number"),
    ({"sample_rate_hz": 1e4, "modes": [{"gain": 1.0, "damping": 0.1, "natural_frequency_hz": 1.0}], "colour": 1},
     "unknown field"),
])
def test_malformed_file_names_the_bad_field(tmp_path, document, message):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(document))
    with pytest.raises(StageFileError, match=message):
        load_stage_file(path)
