"""Composed and distributed loops give the same samples; a dead controller trips the stage's watchdog.

The loop runs DI (Table 3.6) on the Table 3.1 stage at 100 kHz with every noise source on and
seed 7. The measurement frames are received over DDS by a subscriber in this test process.
"""
from __future__ import annotations

import itertools
import json
import re
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the ROS environment: source env.sh")


from nanopos_msgs.msg import StageMeasurementFrame  # noqa: E402
from nanopos_plant.models.samples import MEASUREMENT_CHANNELS  # noqa: E402
from nanopos_plant.nodes import frames, topics  # noqa: E402

pytestmark = pytest.mark.ros
sys.path.insert(0, str(Path(__file__).parent / "support"))
from ros_listener import Listener  # noqa: E402

N_SAMPLES = 2000  # 0.02 s at 100 kHz
LOOP_ARGS = ("-p", "nodes:=[stage, trajectory, di_controller]", "-p", f"duration_s:={N_SAMPLES / 100e3}",
             "-p", "wait_for_subscriptions:=1", "-p", "seed:=7")


class FrameRecorder(Listener):
    """Every /x/measurement frame, received in this process."""

    def __init__(self, domain_id: int) -> None:
        super().__init__(domain_id, topics.axis_topic("x", topics.MEASUREMENT), StageMeasurementFrame,
                         topics.frame_qos())

    def frames(self) -> list[frames.MeasurementArrays]:
        with self._lock:
            received = [frames.measurement_from_msg(m) for m in self.messages]
        return sorted(received, key=lambda f: f.first_sample)

    def samples(self) -> int:
        with self._lock:
            return sum(len(m.displacement) for m in self.messages)

    def arrays(self) -> dict[str, np.ndarray]:
        ordered = self.frames()
        assert ordered and ordered[0].first_sample == 0, "the first frame (sample 0) was not received"
        for a, b in itertools.pairwise(ordered):
            assert b.first_sample == a.end_sample, f"frame gap between {a.end_sample} and {b.first_sample}"
        return {c: np.concatenate([getattr(f, c) for f in ordered]) for c in MEASUREMENT_CHANNELS}


def _run_loop(ros_session, mode: str) -> tuple[dict[str, np.ndarray], str]:
    recorder = FrameRecorder(ros_session.domain_id)
    try:
        process = ros_session.start_node("nanopos_bringup", "loop", *LOOP_ARGS, "-p", f"mode:={mode}")
        deadline = time.monotonic() + 45
        while process.alive() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not process.alive(), f"{mode} loop did not finish:\n{process.output()}"
        assert process.process.returncode == 0, process.output()
        assert ros_session.wait_until(lambda: recorder.samples() >= N_SAMPLES, 10), (
            f"received {recorder.samples()} samples\n{process.output()}")
        return recorder.arrays(), process.output()
    finally:
        recorder.close()


def test_composed_and_distributed_loops_give_the_same_samples(ros_session):
    composed, _ = _run_loop(ros_session, "composed")
    distributed, log = _run_loop(ros_session, "distributed")
    # the distributed run took the pipelined path for all samples but the frame boundaries' and the last
    found = re.search(r"\((\d+) samples pipelined", log)
    assert found and int(found.group(1)) >= N_SAMPLES - N_SAMPLES // 100 - 1, log
    assert "starting the lockstep anyway" not in log  # the stage saw the trajectory read /clock
    found = re.search(r"answered \d+ samples, (\d+) of them pipelined", log)
    assert found and int(found.group(1)) >= N_SAMPLES - N_SAMPLES // 100 - 1, log
    assert len(composed["displacement"]) == len(distributed["displacement"]) == N_SAMPLES
    for channel in MEASUREMENT_CHANNELS:
        a, b = composed[channel], distributed[channel]
        scale = max(float(np.max(np.abs(a))), 1e-300)
        # the same operations in both modes, but the distributed stage and controller regroup two
        # sums to compute their outputs before their state updates (pipelined lockstep: y_{k+1} as
        # (C A) x_k + (C B + D) v_k, u_k as (C x + D_r r) + D_y y): last-bit differences, no more
        assert np.max(np.abs(a - b)) <= 1e-12 * scale, channel
    # and the loop did something: the DI loop follows the 1 µm triangle within 2 ms
    assert np.max(np.abs(composed["true_displacement"])) > 0.2e-6


# The kill must come after the first u_k: until then the stage waits without a timeout (a controller
# may still be starting; it republishes y_0 every 0.5 s). Killing it at "lockstep running" made this
# test fail about one run in five (the stage logged nothing after the kill). One rerun is kept for
# Fast DDS stalls on a loaded 2-core machine (also met with bare rclpy); same assertions.
@pytest.mark.flaky(reruns=1, reruns_delay=2)
def test_killed_controller_trips_the_stage_watchdog_into_a_safe_state(ros_session):
    common = ("-p", "actuation_timeout_s:=0.5", "-p", "safe_ramp_rate_v_per_s:=1e6")
    stage = ros_session.start_node("nanopos_plant", "stage", *common)
    ros_session.start_node("nanopos_plant", "trajectory")
    controller = ros_session.start_node("nanopos_control", "di_controller")
    assert stage.wait_for_output("first u_k", 30), stage.output()
    controller.signal(signal.SIGKILL)
    assert stage.wait_for_output("safe state at sample", 20), stage.output()
    assert stage.wait_for_output("holding 0 V", 10), stage.output()
    stats = ros_session.nanopos("topic", "echo", "/x/loop_statistics", "--once", "--json", "--timeout", "30")
    assert stats.returncode == 0, stats.stderr
    record = json.loads(stats.stdout.splitlines()[0])
    assert record["safe_state"] is True and record["watchdog_trips"] == 1 and record["mode"] == "distributed"
    diagnostics = ros_session.nanopos("topic", "echo", "/diagnostics", "--json", "--timeout", "30", "--count", "6")
    statuses = [json.loads(line)["status"][0] for line in diagnostics.stdout.splitlines() if line.strip()]
    assert any(s["name"] == "/stage" and s["level"] == 2 and "safe state" in s["message"] for s in statuses), statuses
    assert stage.alive()
    code = stage.stop()
    assert code == 0, stage.output()


def test_lockstep_nodes_answer_services_and_exit_promptly_on_a_signal(ros_session):
    """The lockstep waits on its own topics (nanopos_plant.nodes.lockstep); the nodes must still
    answer parameter services while in step and leave at once on SIGINT / SIGTERM (a controller
    was once seen spinning in destroy_node after SIGTERM, its lockstep wait set still holding the
    subscriptions; LockstepWait.destroy now releases them first)."""
    stage = ros_session.start_node("nanopos_plant", "stage")
    ros_session.start_node("nanopos_plant", "trajectory")
    controller = ros_session.start_node("nanopos_control", "di_controller")
    assert stage.wait_for_output("lockstep running", 30), stage.output()
    changed = ros_session.nanopos("param", "set", "/di_controller", "integral_gain", "5e10", timeout_s=30)
    assert changed.returncode == 0, changed.stdout + changed.stderr
    assert controller.wait_for_output("applied at sample", 10), controller.output()
    for process, signum in ((controller, signal.SIGTERM), (stage, signal.SIGINT)):
        start = time.monotonic()
        process.signal(signum)
        process.process.wait(timeout=10)
        # 5 s: shutdown is a few hundred ms here; a hang is for ever (the session kills it after 10 s)
        assert time.monotonic() - start < 5.0, process.output()
        assert process.process.returncode == 0, process.output()
