"""`nanopos param` and `nanopos node/topic` against a real node in another process (issue 2)."""
import json
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros
EXAMPLE = str(Path(__file__).parent / "support" / "example_node.py")


@pytest.fixture
def example(ros_session):
    process = ros_session.start([sys.executable, EXAMPLE], name="example")
    assert process.wait_for_output("example node ready", 20), process.output()
    return process


def test_param_set_changes_a_running_nodes_parameter(ros_session, example):
    result = ros_session.nanopos("param", "set", "/example_controller", "integral_gain", "2000")
    assert result.returncode == 0, result.stderr
    assert "successful" in result.stdout
    got = ros_session.nanopos("param", "get", "/example_controller", "integral_gain", "--json")
    assert json.loads(got.stdout) == {"integral_gain": 2000.0}


def test_out_of_range_value_is_rejected_and_old_value_kept(ros_session, example):
    result = ros_session.nanopos("param", "set", "/example_controller", "integral_gain", "9e4")
    assert result.returncode == 1
    assert "out of range" in result.stderr and "50000" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    got = ros_session.nanopos("param", "get", "/example_controller", "integral_gain")
    assert float(got.stdout) == 1000.0


def test_unstable_combination_rejected_with_reason_and_atomic_set(ros_session, example):
    # 8000 alone is fine with the default 300 Hz cut-off? No: 8000 > 20·300, so rejected ...
    rejected = ros_session.nanopos("param", "set", "/example_controller", "integral_gain", "8000.0")
    assert rejected.returncode == 1 and "unstable" in rejected.stderr
    # ... but together with a higher cut-off it is accepted, both at once.
    accepted = ros_session.nanopos("param", "set", "/example_controller", "integral_gain", "8000.0",
                                   "filter_cutoff_hz", "1000.0")
    assert accepted.returncode == 0, accepted.stderr
    dump = ros_session.nanopos("param", "dump", "/example_controller", "--json")
    values = json.loads(dump.stdout)["/example_controller"]["ros__parameters"]
    assert values["integral_gain"] == 8000.0 and values["filter_cutoff_hz"] == 1000.0


def test_read_only_parameter_cannot_be_set(ros_session, example):
    result = ros_session.nanopos("param", "set", "/example_controller", "sample_rate_hz", "5e4")
    assert result.returncode == 1
    assert "read-only" in result.stderr or "read only" in result.stderr


def test_describe_shows_unit_range_and_read_only(ros_session, example):
    result = ros_session.nanopos("param", "describe", "/example_controller", "--json")
    records = {r["name"]: r for r in json.loads(result.stdout)}
    assert records["integral_gain"]["range"] == [0.0, 5.0e4]
    assert "1/s" in records["integral_gain"]["description"]
    assert records["sample_rate_hz"]["read_only"] is True


def test_dump_and_load_round_trip(ros_session, example, tmp_path):
    ros_session.nanopos("param", "set", "/example_controller", "integral_gain", "1500.0", check=True)
    dumped = tmp_path / "params.yaml"
    ros_session.nanopos("param", "dump", "/example_controller", "-o", str(dumped), check=True)
    ros_session.nanopos("param", "set", "/example_controller", "integral_gain", "100.0", check=True)
    assert "integral_gain: 1500.0" in dumped.read_text()
    ros_session.nanopos("param", "load", "/example_controller", str(dumped), check=True)
    got = ros_session.nanopos("param", "get", "/example_controller", "integral_gain")
    assert float(got.stdout) == 1500.0


def test_unknown_node_and_parameter_give_one_line_errors(ros_session, example):
    missing_node = ros_session.nanopos("param", "list", "/no_such_node", "--timeout", "1")
    assert missing_node.returncode == 1 and "not found" in missing_node.stderr
    missing_param = ros_session.nanopos("param", "get", "/example_controller", "no_such_gain")
    assert missing_param.returncode == 1 and "not declared" in missing_param.stderr
    missing_topic = ros_session.nanopos("topic", "echo", "/no_such_topic", "--timeout", "1")
    assert missing_topic.returncode == 1 and "not found" in missing_topic.stderr


def test_node_list_and_diagnostics_topic(ros_session, example):
    # Discovery on a loaded machine can take a few seconds: ask again until it has it.
    listed = ros_session.wait_until(
        lambda: "/example_controller" in json.loads(ros_session.nanopos("node", "list", "--json").stdout), 30, 0.5)
    assert listed
    echo = ros_session.nanopos("topic", "echo", "/diagnostics", "--once", "--json", "--timeout", "10")
    assert echo.returncode == 0, echo.stderr
    status = json.loads(echo.stdout.splitlines()[0])["status"][0]
    assert status["name"] == "/example_controller" and status["level"] == 0
