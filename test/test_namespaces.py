"""Topic names are relative to the node's namespace, so `__ns` separates stages (issue 23 item 7).

Two distributed DI loops (stage, trajectory, di_controller: three processes each) run at the same
time on one ROS domain, one under `-r __ns:=/a`, one under `-r __ns:=/b`, with different seeds.
Before, every node named its topics absolutely (/x/lockstep/actuation, ...): both stages would have
heard both controllers. Each loop must run to its end on its own topics (every sample, in order),
nothing may appear under the root namespace's /x, and the two loops' samples must differ (their
seeds do), which they could not if one stage were answered by the other loop's controller.
"""
from __future__ import annotations

import itertools
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the ROS environment: source env.sh")

from nanopos_msgs.msg import StageMeasurementFrame  # noqa: E402
from nanopos_plant.nodes import frames, topics  # noqa: E402

pytestmark = pytest.mark.ros
sys.path.insert(0, str(Path(__file__).parent / "support"))
from ros_listener import Listener  # noqa: E402

N_SAMPLES = 1000  # 0.01 s at 100 kHz: the distributed loop runs ~1-5 k samples/s here
NAMESPACES = {"/a": 1, "/b": 2}  # namespace: seed


def _displacement(listener: Listener) -> np.ndarray:
    with listener._lock:  # noqa: SLF001 - the test's own listener
        received = sorted((frames.measurement_from_msg(m) for m in listener.messages), key=lambda f: f.first_sample)
    assert received and received[0].first_sample == 0, "the first frame was not received"
    for a, b in itertools.pairwise(received):
        assert b.first_sample == a.end_sample, f"frame gap between {a.end_sample} and {b.first_sample}"
    return np.concatenate([f.displacement for f in received])


def test_two_loops_in_two_namespaces_do_not_cross(ros_session):
    listeners = {ns: Listener(ros_session.domain_id, f"{ns}{topics.axis_topic('x', topics.MEASUREMENT)}",
                              StageMeasurementFrame, topics.frame_qos()) for ns in NAMESPACES}
    try:
        stages = {}
        for ns, seed in NAMESPACES.items():
            remap = ("-r", f"__ns:={ns}")
            stages[ns] = ros_session.start_node("nanopos_plant", "stage", *remap, "-p", f"seed:={seed}",
                                                "-p", f"duration_s:={N_SAMPLES / 100e3}",
                                                "-p", "wait_for_subscriptions:=1")
            ros_session.start_node("nanopos_plant", "trajectory", *remap)
            ros_session.start_node("nanopos_control", "di_controller", *remap)
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and any(s.alive() for s in stages.values()):
            time.sleep(0.2)
        for ns, stage in stages.items():
            assert not stage.alive(), f"{ns}: the loop did not finish:\n{stage.output()[-3000:]}"
            assert stage.process.returncode == 0, stage.output()[-3000:]
            # its own lockstep topics, named in its namespace, and one controller on them
            assert f"{ns}/x/lockstep/actuation" in stage.output(), stage.output()[-3000:]
        for ns, listener in listeners.items():
            assert ros_session.wait_until(lambda received=listener: len(_displacement_or_empty(received)) >= N_SAMPLES,
                                          20), ns
        a, b = (_displacement(listeners[ns])[:N_SAMPLES] for ns in NAMESPACES)
        assert len(a) == len(b) == N_SAMPLES
        # both loops tracked their triangle (DI follows 1 µm within 2 ms), and their noise differs
        assert min(np.max(np.abs(a)), np.max(np.abs(b))) > 0.1e-6
        assert np.max(np.abs(a - b)) > 0.0
        listed = ros_session.nanopos("topic", "list", timeout_s=60)
        assert listed.returncode == 0, listed.stderr
        names = set(listed.stdout.split())
        assert not {name for name in names if name.startswith("/x/")}, sorted(names)
    finally:
        for listener in listeners.values():
            listener.close()


def _displacement_or_empty(listener: Listener) -> np.ndarray:
    try:
        return _displacement(listener)
    except AssertionError:
        return np.zeros(0)
