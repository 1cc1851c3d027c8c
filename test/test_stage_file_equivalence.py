"""A YAML stage equal to Table 3.1 gives the same tuning and analysis as the built-in preset
(issue 11), and is accepted wherever a preset name is."""
import json
import subprocess
import sys

import pytest
import yaml

from nanopos_control.analysis import loop_measures
from nanopos_control.reproductions.chapter3 import thesis_law
from nanopos_control.tuning import tune
from nanopos_plant.models.presets import get_preset
from nanopos_plant.models.stage_file import stage_to_mapping


@pytest.fixture(scope="module")
def table_3_1_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("stage") / "my_table_3_1.yaml"
    mapping = stage_to_mapping(get_preset("table_3_1"))
    del mapping["name"]  # the stage is then named after its file
    path.write_text(yaml.safe_dump(mapping))
    return path


@pytest.mark.parametrize("row", ["DI", "PPF", "IFF", "MRC"])
def test_analysis_of_the_file_equals_the_preset(table_3_1_file, row):
    law = thesis_law(row)
    ours = loop_measures(law, get_preset(str(table_3_1_file)))
    preset = loop_measures(thesis_law(row), "table_3_1")
    for name in ("bandwidth_hz", "h2_noise", "hinf_disturbance", "gain_margin_db", "phase_margin_deg"):
        assert getattr(ours, name) == pytest.approx(getattr(preset, name), rel=1e-12, abs=1e-300), name


def test_tuning_on_the_file_equals_the_preset(table_3_1_file):
    on_file = tune("di", get_preset(str(table_3_1_file)))
    on_preset = tune("di", "table_3_1")
    assert on_file.values == pytest.approx(on_preset.values, rel=1e-12)
    assert on_file.cost == pytest.approx(on_preset.cost, rel=1e-12)


def test_tune_cli_takes_the_file_as_plant(table_3_1_file):
    result = subprocess.run([sys.executable, "-m", "nanopos_tools.cli.main", "tune", "di", "--plant",
                             str(table_3_1_file), "--json"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    document = json.loads(result.stdout)
    assert document["plant"] == "my_table_3_1"
    assert document["measures"]["stable"] is True
