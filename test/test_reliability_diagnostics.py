"""Every node of a composed loop reports its status on /diagnostics about once per second (issue #9,
item 3): stage, trajectory, controller and the loop container, each with a level and a reason;
a fault shows up there as the stage's ERROR with the reason, while the others stay OK."""
from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the ROS environment: source env.sh")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent / "support"))
from ros_listener import Listener  # noqa: E402

pytestmark = pytest.mark.ros
NODES = ("/stage", "/trajectory", "/di_controller", "/loop")


class DiagnosticsListener(Listener):
    """Each status with its wall-clock receive time."""

    def __init__(self, domain_id: int) -> None:
        self.received: list[tuple[float, str, int, str]] = []
        self._guard = threading.Lock()
        super().__init__(domain_id, "/diagnostics", DiagnosticArray, QoSProfile(depth=50))

    def _on_message(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        with self._guard:
            for status in msg.status:
                level = status.level if isinstance(status.level, int) else int.from_bytes(status.level, "little")
                self.received.append((now, status.name, level, status.message))

    def since(self, start: float) -> list[tuple[float, str, int, str]]:
        with self._guard:
            return [r for r in self.received if r[0] >= start]


def _request(listener: Listener, event: str):
    from nanopos_msgs.srv import RequestStageEvent

    client: Any = listener.node.create_client(RequestStageEvent, "/x/request_stage_event")
    assert client.wait_for_service(timeout_sec=30), "no /x/request_stage_event service"
    future = client.call_async(RequestStageEvent.Request(event=event, value=0.0))
    deadline = time.monotonic() + 30
    while not future.done() and time.monotonic() < deadline:
        time.sleep(0.05)  # the listener's thread spins the node
    assert future.done(), f"no reply to {event}"
    return future.result()


def test_every_node_of_a_composed_loop_publishes_its_status_at_about_1_hz(ros_session):
    listener = DiagnosticsListener(ros_session.domain_id)
    try:
        loop = ros_session.start_node("nanopos_bringup", "loop", "-p", "nodes:=[stage, trajectory, di_controller]",
                                      "-p", "real_time_factor:=0.2")
        assert loop.wait_for_output("composed loop running", 60), loop.output()
        seen = ros_session.wait_until(lambda: {r[1] for r in listener.since(0.0)} >= set(NODES), 60, 0.5)
        assert seen, {r[1] for r in listener.since(0.0)}
        start = time.monotonic()
        time.sleep(6.0)
        window = listener.since(start)
        for name in NODES:
            mine = [r for r in window if r[1] == name]
            # 1 Hz steady timer: 6 s give 5-7; 4-8 leaves a second of scheduling slack each way
            assert 4 <= len(mine) <= 8, (name, len(mine))
            assert all(r[2] == 0 and r[3] for r in mine), mine[-1]  # OK, with a reason
        stage = [r for r in window if r[1] == "/stage"][-1]
        assert "table_3_1 at 100000 Hz" in stage[3]

        # a fault injected over the stage's service (composed mode): the stage says ERROR, and why
        assert _request(listener, "fault_sensor_nan").accepted
        start = time.monotonic()
        error = ros_session.wait_until(lambda: [r for r in listener.since(start) if r[1] == "/stage" and r[2] == 2],
                                       20, 0.2)
        assert error and "non-finite measurement" in error[0][3], error
        # the other nodes report at ~1 Hz: the stage's ERROR can come before any of theirs since `start`
        # (seen in a fresh-clone run: none yet when the error arrived), so wait for theirs too
        others = ros_session.wait_until(lambda: [r for r in listener.since(start) if r[1] != "/stage"], 10, 0.2)
        assert others and all(r[2] == 0 for r in others), others
        assert _request(listener, "fault_clear").accepted
        start = time.monotonic()
        assert ros_session.wait_until(lambda: [r for r in listener.since(start) if r[1] == "/stage" and r[2] == 0],
                                      20, 0.2)
        assert loop.alive()
    finally:
        listener.close()
