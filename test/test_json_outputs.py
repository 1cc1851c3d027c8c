"""Each command's --json output validates against its documented schema (docs/schemas, issue 11)."""
import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest

SCHEMAS = Path(__file__).resolve().parents[1] / "docs" / "schemas"


def _schema(name: str) -> dict:
    return json.loads((SCHEMAS / f"{name}.schema.json").read_text())


def _nanopos(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nanopos_tools.cli.main", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def test_reproduce_json_is_a_list_of_documented_records(tmp_path):
    result = _nanopos("reproduce", "3.8", "(3.48)", "--quick", "--json", "-o", str(tmp_path / "r.md"))
    assert result.returncode == 0, result.stderr
    records = json.loads(result.stdout)  # one document on stdout; progress went to stderr
    jsonschema.validate(records, _schema("reproduce"))
    di = {r["quantity"]: r for r in records if r["table"] == "3.8" and r["row"] == "DI"}
    assert di["bandwidth_hz"]["unit"] == "Hz" and di["bandwidth_hz"]["thesis"] == 372
    assert "table 3.8" in result.stderr and (tmp_path / "r.md").read_text().startswith("# nanopos")


def test_tune_json_has_parameters_by_name_and_measures():
    result = _nanopos("tune", "di", "--plant", "table_3_1", "--json")
    assert result.returncode == 0, result.stderr
    document = json.loads(result.stdout)
    jsonschema.validate(document, _schema("tune"))
    assert set(document["params"]) == {"integral_gain", "filter_cutoff_hz"}
    assert document["measures"]["stable"] is True


@pytest.mark.parametrize("args, message", [
    (["tune", "di", "--plant", "table_9_9"], "unknown stage"),
    (["reproduce", "9.99"], "unknown table"),
    (["experiment", "run", "no_such_experiment"], "no experiment file"),
])
def test_user_errors_are_one_line_with_exit_code_1(args, message):
    result = _nanopos(*args)
    assert result.returncode == 1
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_ident_json_validates_against_its_schema(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "cli_ident_test", Path(__file__).resolve().parents[1] / "src" / "nanopos_tools" / "test" / "test_cli_ident.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    bag = module.write_bag(tmp_path / "run")
    result = _nanopos("ident", str(bag), "--method", "ekf", "--excitation", "prbs", "--json")
    assert result.returncode == 0, result.stderr
    document = json.loads(result.stdout)
    jsonschema.validate(document, _schema("ident"))
    assert document["final"]["f0_hz"]["unit"] == "Hz"


def test_bag_info_and_analyze_json_validate_against_their_schemas(tmp_path):
    from nanopos_tools.bags.synthetic import write_synthetic_bag

    bag = tmp_path / "run"
    write_synthetic_bag(bag)
    info = _nanopos("bag", "info", str(bag), "--json")
    assert info.returncode == 0, info.stderr
    jsonschema.validate(json.loads(info.stdout), _schema("bag_info"))
    analysis = _nanopos("analyze", str(bag), "--json", "--no-figures")
    assert analysis.returncode == 0, analysis.stderr
    document = json.loads(analysis.stdout)
    jsonschema.validate(document, _schema("analyze"))
    assert document["tracking"]["rmse_m"] > 0
