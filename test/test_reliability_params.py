"""Parameter safety (issue #9, item 1): descriptors with ranges and read-only structure in every node,
rejections that name the reason (the closed-loop pole for a destabilising gain), several parameters
changed atomically, and a rejected change leaving the old values in force.

Most checks run on nodes created in this process (the same on-set callbacks the parameter services
call); one goes through `nanopos param set NODE a A b B` against a running composed loop.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the ROS environment: source env.sh")

from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from nanopos_tools.testing import next_domain_id  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent / "support"))
from reliability import composed, ros_context, run_frames  # noqa: E402

pytestmark = pytest.mark.ros

NUMERIC = (ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_DOUBLE)
# structural parameters: changing them live would make no sense (sizes, rates, wiring)
READ_ONLY = {
    "stage": {"axis", "preset", "seed", "frame_size", "computational_delay", "wait_for_subscriptions",
              "lockstep_sources", "reference_wait_s", "scheduled_events", "sample_rate_hz", "amplifier_limit_v"},
    "trajectory": {"axis", "sample_rate_hz", "frame_size"},
    "di_controller": {"axis", "sample_rate_hz", "frame_size"},
    "pi2_controller": {"axis", "sample_rate_hz", "frame_size"},
    "loop": {"mode", "nodes"},
}


def _nodes() -> list:
    from nanopos_bringup.nodes.loop_node import LoopNode
    from nanopos_control.nodes.di_controller_node import DampingIntegralControllerNode
    from nanopos_control.nodes.pi2_controller_node import PISquaredControllerNode
    from nanopos_plant.nodes.stage_node import StageNode
    from nanopos_plant.nodes.trajectory_node import TrajectoryNode

    return [StageNode(), TrajectoryNode(), DampingIntegralControllerNode(), PISquaredControllerNode(), LoopNode()]


def test_every_node_declares_ranges_and_read_only_structure():
    with ros_context(next_domain_id()):
        nodes = _nodes()
        try:
            for node in nodes:
                names = [n for n in node._specs]
                descriptors = {d.name: d for d in node.describe_parameters(names)}
                for name, d in descriptors.items():
                    assert d.description, f"{node.get_name()}.{name} has no description"
                    if d.type in NUMERIC:
                        ranges = d.floating_point_range or d.integer_range
                        assert ranges, f"{node.get_name()}.{name} has no range"
                        assert ranges[0].from_value < ranges[0].to_value
                read_only = {n for n, d in descriptors.items() if d.read_only}
                assert read_only == READ_ONLY[node.get_name()], node.get_name()
                for name in read_only:  # rclpy refuses them, whatever the value
                    current = node.get_parameter(name).value
                    result = node.set_parameters([Parameter(name, value=current)])[0]
                    assert not result.successful and "read-only" in result.reason
        finally:
            for node in nodes:
                node.destroy_node()


def test_out_of_range_and_invalid_values_are_rejected_naming_the_reason_and_old_values_stay():
    with ros_context(next_domain_id()):
        from nanopos_plant.nodes.stage_node import StageNode
        from nanopos_plant.nodes.trajectory_node import TrajectoryNode

        stage, trajectory = StageNode(), TrajectoryNode()
        try:
            cases: list[tuple[Any, str, Any, str]] = [
                (stage, "filter_cutoff_hz", 6e4, r"filter_cutoff_hz 60000 must be below fs/2 = 50000 Hz"),
                (stage, "filter_order", 9, r"filter_order out of range. Min: 1, Max: 8"),  # rclpy checks the range
                (stage, "payload_on", True, r"payload_on: preset table_3_1 has no payload model"),
                (stage, "actuation_timeout_s", float("nan"), r"actuation_timeout_s out of range"),
                (trajectory, "amplitude_m", -1e-6, r"amplitude_m out of range"),
                (trajectory, "trajectory", "square", r"trajectory must be one of modified_triangle"),
            ]
            for node, name, value, reason in cases:
                old = node.get_parameter(name).value
                result = node.set_parameters([Parameter(name, value=value)])[0]
                assert not result.successful and re.search(reason, result.reason), (name, result.reason)
                assert node.get_parameter(name).value == old
                assert not node.apply_pending()  # nothing queued for the next frame boundary
            # filtered steps need a filter: the two parameters are checked together
            result = trajectory.set_parameters_atomically([Parameter("trajectory", value="filtered_steps"),
                                                           Parameter("filter_cutoff_hz", value=0.0)])
            assert not result.successful and "filtered_steps needs filter_cutoff_hz > 0" in result.reason
            assert trajectory.get_parameter("trajectory").value == "modified_triangle"
            assert stage.kernel.chain.anti_aliasing.cutoff_hz == 20e3  # the kernel never saw a change
        finally:
            stage.destroy_node()
            trajectory.destroy_node()


def _di_values(loop) -> tuple[float, float]:
    params = loop.controllers[0].law.params
    return params.integral_gain, params.filter_cutoff_hz


def test_atomic_pair_on_the_di_controller_each_fine_alone_unstable_together():
    """Table 3.1 stage, DI from Table 3.6 (k_i = 6.68e10 V/(m s), f_c = 2150 Hz). Closed-loop check
    of python-control on the discretised loop: k_i = 1e11 alone is stable, f_c = 3000 Hz alone is
    stable, both together are not; (3e10, 500 Hz) is stable although f_c = 500 Hz alone is not."""
    with composed(next_domain_id(), ["stage", "trajectory", "di_controller"]) as loop:
        run_frames(loop, 2)
        di = loop.controllers[0]
        for name, value, old in (("integral_gain", 1e11, 6.68e10), ("filter_cutoff_hz", 3000.0, 2150.0)):
            alone = di.set_parameters([Parameter(name, value=value)])[0]
            assert alone.successful, alone.reason
            assert di.set_parameters([Parameter(name, value=old)])[0].successful  # and back
        together = di.set_parameters_atomically([Parameter("integral_gain", value=1e11),
                                                 Parameter("filter_cutoff_hz", value=3000.0)])
        assert not together.successful
        assert re.fullmatch(r"integral_gain 1e\+11, filter_cutoff_hz 3000 make the loop on table_3_1 unstable: "
                            r"closed-loop pole at \+[0-9.e+-]+ rad/s( \(±[0-9.e+-]+j rad/s\))?", together.reason), \
            together.reason
        run_frames(loop, 1)
        assert _di_values(loop) == (6.68e10, 2150.0)  # nothing half-applied
        assert loop.stage.kernel.chain.anti_aliasing.cutoff_hz == 2150.0

        # the reverse: f_c = 500 Hz alone destabilises the loop, with k_i = 3e10 it does not
        alone = di.set_parameters([Parameter("filter_cutoff_hz", value=500.0)])[0]
        assert not alone.successful and "filter_cutoff_hz 500 makes the loop on table_3_1 unstable" in alone.reason
        pair = di.set_parameters_atomically([Parameter("filter_cutoff_hz", value=500.0),
                                             Parameter("integral_gain", value=3e10)])
        assert pair.successful, pair.reason
        run_frames(loop, 1)
        assert _di_values(loop) == (3e10, 500.0)  # both from the same frame boundary on
        assert loop.stage.kernel.chain.anti_aliasing.cutoff_hz == 500.0  # forwarded to the stage


@pytest.mark.slow  # a loop process and CLI discovery: ~20-60 s on a loaded machine
def test_cli_sets_a_pair_atomically_and_rejects_an_unstable_pair_naming_the_pole(ros_session):
    process = ros_session.start_node("nanopos_bringup", "loop", "-p", "nodes:=[stage, trajectory, di_controller]",
                                     "-p", "real_time_factor:=0.2")
    assert process.wait_for_output("composed loop running", 30), process.output()
    def unstable_pair():
        r = ros_session.nanopos("param", "set", "/di_controller", "integral_gain", "1e11", "filter_cutoff_hz",
                                "3000.0", "--timeout", "30")
        return None if "not found" in r.stderr else r  # the CLI's discovery can miss a node under load

    result = ros_session.wait_until(unstable_pair, 90, 0.5)
    assert result is not None and result.returncode == 1, result
    assert re.search(r"integral_gain 1e\+11, filter_cutoff_hz 3000 make the loop on table_3_1 unstable: "
                     r"closed-loop pole at \+", result.stderr), result.stderr
    accepted = ros_session.nanopos("param", "set", "/di_controller", "filter_cutoff_hz", "500.0",
                                   "integral_gain", "3e10", "--timeout", "30")
    assert accepted.returncode == 0, accepted.stderr
    assert process.wait_for_output("filter_cutoff_hz=500.0", 15), process.output()
    got = ros_session.nanopos("param", "get", "/di_controller", "integral_gain", "--timeout", "30")
    assert float(got.stdout) == 3e10
    assert process.alive()
