"""A composed loop waiting for readers (`wait_for_subscriptions`) starts only when they have matched
every frame topic, not just /x/measurement (seen: a full-size ch4_repetitive PI run recorded
/x/actuation from sample 1500 on, "data lost 118500/120000": the recorder's actuation subscription
matched after the loop had started)."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the ROS environment: source env.sh")

from nanopos_msgs.msg import ActuationFrame, StageMeasurementFrame  # noqa: E402
from nanopos_plant.nodes import topics  # noqa: E402

pytestmark = pytest.mark.ros
sys.path.insert(0, str(Path(__file__).parent / "support"))
from ros_listener import Listener  # noqa: E402

N_FRAMES = 50  # 0.05 s at 100 kHz in frames of 100


def test_the_loop_waits_until_a_late_reader_matched_the_other_frame_topics(ros_session):
    measurement = Listener(ros_session.domain_id, topics.axis_topic("x", topics.MEASUREMENT),
                           StageMeasurementFrame, topics.frame_qos())
    actuation = None
    loop = ros_session.start_node("nanopos_bringup", "loop", "-p", "nodes:=[stage, trajectory, di_controller]",
                                  "-p", "wait_for_subscriptions:=1", "-p", "duration_s:=0.05")
    try:
        # the measurement reader is there; the actuation reader comes later (inside the loop's 3 s wait for
        # the other frame topics; without that wait the loop's 50 frames are gone in well under a second)
        ros_session.wait_until(lambda: "composed loop running" in loop.output(), timeout_s=120)
        time.sleep(0.3)
        actuation = Listener(ros_session.domain_id, topics.axis_topic("x", topics.ACTUATION), ActuationFrame,
                             topics.frame_qos())
        assert loop.process.wait(timeout=120) == 0, loop.output()
        ros_session.wait_until(lambda: len(actuation.messages) >= N_FRAMES, timeout_s=20)
        assert actuation.messages, f"no actuation frame received: {loop.output()[-2000:]}"
        firsts = sorted(int(m.first_sample) for m in actuation.messages)
        assert firsts[0] == 0 and len(firsts) == N_FRAMES, (firsts[:5], len(firsts), loop.output()[-2000:])
        assert len(measurement.messages) == N_FRAMES
    finally:
        measurement.close()
        if actuation is not None:
            actuation.close()
