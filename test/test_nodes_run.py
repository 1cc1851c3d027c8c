"""`nanopos run` starts one node of each of nanopos_plant, nanopos_control and nanopos_bringup,
they show up in the graph with their parameters, and SIGINT ends each cleanly (exit 0)."""
import json
import signal

import pytest

pytestmark = pytest.mark.ros


def _get(ros_session, node: str, name: str) -> float:
    """`nanopos param get`, retried: the CLI's discovery can miss a node on a loaded machine."""
    result = ros_session.wait_until(
        lambda: (r := ros_session.nanopos("param", "get", node, name)).returncode == 0 and r, 30, 0.5)
    assert result, f"nanopos param get {node} {name} failed"
    return float(result.stdout)


def _graph_has(ros_session, names: set[str]) -> bool:
    def listed() -> bool:
        result = ros_session.nanopos("node", "list", "--json")
        return result.returncode == 0 and names <= set(json.loads(result.stdout))
    return bool(ros_session.wait_until(listed, 30, 0.5))


def _interrupt(process) -> int:
    process.signal(signal.SIGINT)
    process.process.wait(timeout=10)
    return process.process.returncode


def test_stage_and_controller_run_alone_and_exit_cleanly_on_sigint(ros_session):
    stage = ros_session.start_node("nanopos_plant", "stage", "-p", "preset:=table_4_1", "-p", "reference_wait_s:=1.0")
    controller = ros_session.start_node("nanopos_control", "pi_controller")
    assert stage.wait_for_output("waiting for controllers", 30), stage.output()
    assert controller.wait_for_output("lockstep: waiting for y_k", 30), controller.output()
    # no trajectory: after reference_wait_s the stage says so and starts (the controller then waits for r_0)
    assert stage.wait_for_output("lockstep running", 30), stage.output()
    assert "no node publishing /x/reference (a trajectory) is seen reading /clock" in stage.output()
    assert _graph_has(ros_session, {"/stage", "/pi_controller"})
    described = json.loads(ros_session.nanopos("param", "describe", "/stage", "--json").stdout)
    records = {r["name"]: r for r in described}
    assert records["sample_rate_hz"]["read_only"] is True and "Hz" in records["sample_rate_hz"]["description"]
    # the PI law's filter requirement (Table 4.2: 737 Hz) was set on the stage before the start
    assert _get(ros_session, "/stage", "filter_cutoff_hz") == 737.0
    assert _interrupt(controller) == 0
    assert _interrupt(stage) == 0


def test_loop_container_runs_and_exits_cleanly_on_sigint(ros_session):
    loop = ros_session.start_node("nanopos_bringup", "loop", "-p", "nodes:=[stage, trajectory, ppf_controller]")
    assert loop.wait_for_output("composed loop running", 30), loop.output()
    assert _graph_has(ros_session, {"/loop", "/stage", "/trajectory", "/ppf_controller"})
    echo = ros_session.nanopos("topic", "echo", "/x/actuation", "--once", "--json", "--timeout", "10")
    assert echo.returncode == 0, echo.stderr
    assert _interrupt(loop) == 0


def test_unknown_node_in_the_loop_is_a_one_line_error(ros_session):
    loop = ros_session.start_node("nanopos_bringup", "loop", "-p", "nodes:=[stage, trajectory, no_such]")
    loop.process.wait(timeout=30)
    assert loop.process.returncode == 1
    assert "no node 'no_such'" in loop.output()


def test_identifier_and_recorder_run_alone_and_exit_cleanly_on_sigint(ros_session, tmp_path):
    # The nodes of nanopos_ident and nanopos_tools, started the `ros2 run` way.
    identifier = ros_session.start_node("nanopos_ident", "identifier", "-p", "sample_rate_hz:=10000.0")
    recorder = ros_session.start_node("nanopos_tools", "recorder", "-p", f"output:={tmp_path / 'bag'}",
                                      "-p", "topics:=[/x/measurement]")
    assert _graph_has(ros_session, {"/identifier", "/recorder"})
    assert _get(ros_session, "/identifier", "sample_rate_hz") == 10000.0
    assert _interrupt(identifier) == 0, identifier.output()
    assert _interrupt(recorder) == 0, recorder.output()
    assert (tmp_path / "bag" / "metadata.yaml").is_file()  # finalised on SIGINT
