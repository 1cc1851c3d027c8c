"""The loop container: a closed loop of nanopos nodes, composed in this process or distributed.

    nanopos run nanopos_bringup loop --ros-args -p nodes:="[stage, trajectory, di_controller]" \
        --params-file experiment.yaml

mode composed (default): the listed nodes are created in this process, each with its own name,
parameters, services and topics exactly as when run alone; the loop kernel is stepped frame by
frame (see nanopos_bringup.composition) and between frames the executor answers parameter
services and stage events without waiting; accepted parameter changes apply at the next frame
boundary. A stage parameter change of its plant (filters, shunt, payload) is closed with the composed
controllers' laws first and rejected, naming the closed-loop pole, when it would make the loop
unstable (the loop registers that check on the stage: nanopos_bringup.composition).

mode distributed: every listed node runs as its own process (`nanopos run <pkg> <name>` with this
command's --ros-args), the stage and controllers in lockstep over DDS one sample per exchange.
This node supervises them and exits with the stage's exit code once the stage stops
(duration_s reached), or stops them all on SIGINT/SIGTERM. The stage there checks its plant changes
against the laws the controllers announce on /<axis>/controller_law (nanopos_plant.nodes.stage_node).

Parameters of the loop node:
  nodes             string[]  nodes of the loop (default [stage, trajectory, di_controller]; read-only)
  duration_s        s         simulated time to run; 0 = until stopped; when reached, exit 0
  real_time_factor  -         0 = as fast as possible; 1 = simulated time keeps pace with the wall
  mode              composed | distributed (read-only)
  display_rate_hz   Hz        composed mode: samples per second of wall time on /<axis>/display
                              (default 200; the samples k ≡ 0 mod round(fs / display_rate_hz))
Topics: those of the composed nodes (/<axis>/measurement, /<axis>/reference, /<axis>/actuation,
/<axis>/loop_statistics, /<axis>/stage_events, /clock) and /diagnostics. In composed mode also,
for live viewers (the Foxglove bridge), published only while they have a subscriber (looked up
every 0.5 s of wall time; an unwatched loop pays one comparison per frame):
  /<axis>/display                   nanopos_msgs/LoopDisplay: the displayed samples of r, y, w, u,
                                    u_ff, u_a, v_f, q, about 20 messages/s; at most display_rate_hz
                                    samples per wall second (whole frames left out beyond that)
  /<axis>/display/loop_statistics   LoopStatistics at about 10 Hz wall
(see nanopos_bringup.display).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from typing import Any

import rclpy
from ament_index_python.packages import get_package_prefix
from rclpy.executors import SingleThreadedExecutor

from nanopos_bringup.composition import ComposedLoop, find_node
from nanopos_bringup.display import DisplayTap
from nanopos_plant.nodes.common import STATUS_OK, NanoposNode, ParameterSpec, run_node_loop
from nanopos_plant.nodes.lockstep import DRAIN_PERIOD_S, drain
from nanopos_plant.nodes.startup import signals_blocked_for_node_children

MODES = ("composed", "distributed")
PROGRESS_PERIOD_S = 2.0  # wall time between two progress lines of a run with a duration


def progress_text(k: int, k_start: int, end: int, fs: float, wall_s: float) -> str:
    """One progress line of a composed run: simulated time done of the run's duration, the rate
    since the run started (samples/s and real-time factor) and the wall time still to go at it."""
    done = k - k_start
    rate = done / wall_s if wall_s > 0 else 0.0
    left = end - k
    eta = f"ETA {left / rate:.0f} s" if rate > 0 else "ETA unknown"
    return (f"progress: {k / fs:.3g} of {end / fs:.3g} s simulated ({100.0 * k / end:.0f} %), "
            f"{rate:.3g} samples/s ({rate / fs:.3g}x real time), {eta}")
LOOP_SPECS = [
    ParameterSpec("nodes", ["stage", "trajectory", "di_controller"], "nodes of the loop, by executable name",
                  read_only=True),
    ParameterSpec("duration_s", 0.0, "simulated time to run (0 = until stopped)", "s", 0.0, 1e6),
    ParameterSpec("real_time_factor", 0.0, "pace of simulated time against the wall (0 = as fast as possible)",
                  "-", 0.0, 1e3),
    ParameterSpec("mode", "composed", "where the nodes run", read_only=True, choices=MODES),
    ParameterSpec("display_rate_hz", 200.0, "samples per second of wall time on /<axis>/display (composed mode)",
                  "Hz", 1.0, 1.0e5),
]


class LoopNode(NanoposNode):
    """The container node (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__("loop", LOOP_SPECS)
        self.values = self.parameter_values()
        self.display: DisplayTap | None = None  # composed mode, set by run_composed

    def validate_parameters(self, values: Any) -> None:
        if not values["nodes"]:
            raise ValueError("nodes must list at least the stage and a trajectory")

    def apply_parameters(self, values: Any) -> None:
        self.values = dict(values)
        if self.display is not None:
            self.display.display_rate_hz = float(values["display_rate_hz"])


def _ros_args(argv: list[str]) -> list[str]:
    """This process' --ros-args … (passed on to the nodes of the distributed mode)."""
    if "--ros-args" not in argv:
        return []
    return argv[argv.index("--ros-args"):]


# after wait_for_subscriptions is met on /<axis>/measurement, the longest wait for the same count on
# the loop's other frame topics (a recorder's subscriptions match one by one)
READERS_TIMEOUT_S = 3.0

def run_composed(loop_node: LoopNode, executor: SingleThreadedExecutor) -> int:
    composed = ComposedLoop(list(loop_node.values["nodes"]))
    try:
        for node in composed.nodes:
            executor.add_node(node)
        stage = composed.stage
        fs, n = stage.sample_rate_hz, stage.frame_size
        display = loop_node.display = composed.display_tap(loop_node, float(loop_node.values["display_rate_hz"]))
        loop_node.set_status(STATUS_OK, f"composed loop of {', '.join(loop_node.values['nodes'])}")
        loop_node.get_logger().info(f"composed loop running: {', '.join(n.get_name() for n in composed.nodes)}, "
                                    f"fs {fs:g} Hz, frame_size {n}")
        while rclpy.ok() and not stage.subscribers_ready():
            executor.spin_once(timeout_sec=0.05)
        wanted = int(stage.applied["wait_for_subscriptions"])
        if wanted:  # the reader of /<axis>/measurement may not have matched the other frame topics yet
            deadline = time.monotonic() + READERS_TIMEOUT_S
            while rclpy.ok() and composed.readers_missing(wanted) and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.02)
            missing = composed.readers_missing(wanted)
            if missing:
                loop_node.get_logger().info(f"starting with fewer than {wanted} reader(s) on {', '.join(missing)} "
                                            f"after {READERS_TIMEOUT_S:g} s (wait_for_subscriptions counts "
                                            f"/{stage.axis}/measurement)")
        wall0 = last_drain = time.perf_counter()
        k_start = composed.k
        run_start, k_run_start, last_progress = wall0, composed.k, wall0
        while rclpy.ok():
            duration = float(loop_node.values["duration_s"])
            end = round(duration * fs) if duration > 0 else None
            k = composed.k
            if end is not None and k >= end:
                display.flush()
                loop_node.get_logger().info(f"duration {duration:g} s reached at sample {k}")
                waited = time.perf_counter()
                late = composed.wait_for_delivery()
                waited = time.perf_counter() - waited
                if late:
                    loop_node.get_logger().warning(f"not acknowledged by every reader within {waited:.1f} s: "
                                                   f"{', '.join(late)} (their last messages may be lost)")
                elif waited > 0.5:
                    loop_node.get_logger().info(f"every reader acknowledged the last messages after {waited:.1f} s")
                return 0
            size = n if end is None else min(n, end - k)
            frame, compute = composed.step_frame(size)
            rtf = float(loop_node.values["real_time_factor"])
            overrun = False
            if rtf > 0:
                deadline = wall0 + (composed.k - k_start) / fs / rtf
                overrun = time.perf_counter() > deadline
                while rclpy.ok() and time.perf_counter() < deadline:
                    executor.spin_once(timeout_sec=max(0.0, deadline - time.perf_counter()))
            else:
                wall0, k_start = time.perf_counter(), composed.k  # pacing restarts if rtf is set later
            stage.statistics.frame_done(frame.n, compute, overrun)
            stage.publish_statistics()
            now = time.perf_counter()
            display.step(frame, fs, now)  # idle (nobody watching /<axis>/display): one comparison
            if now - last_drain > DRAIN_PERIOD_S:  # answer services without a wait (the lockstep's period)
                drain(executor)
                loop_node.apply_pending()  # the loop node's own parameters (duration, pace, display)
                last_drain = now
            if end is not None and now - last_progress >= PROGRESS_PERIOD_S:
                loop_node.get_logger().info(progress_text(composed.k, k_run_start, end, fs, now - run_start))
                last_progress = now
        return 0
    finally:
        loop_node.display = None
        for node in composed.nodes:
            executor.remove_node(node)
        composed.destroy()


def run_distributed(loop_node: LoopNode, executor: SingleThreadedExecutor, argv: list[str]) -> int:
    args = _ros_args(argv)
    children: dict[str, subprocess.Popen[bytes]] = {}
    stage_name = None
    try:
        for name in loop_node.values["nodes"]:
            entry = find_node(name)
            path = os.path.join(get_package_prefix(entry.package), "lib", entry.package, name)
            with signals_blocked_for_node_children(path):  # a SIGINT in its start-up waits for its handlers
                children[name] = subprocess.Popen([path, *args], start_new_session=False)
            if entry.module.__name__.endswith("stage_node"):
                stage_name = name
        if stage_name is None:
            raise ValueError("a distributed loop needs the stage node")
        loop_node.get_logger().info(f"distributed loop: started {', '.join(children)} as processes")
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
            code = children[stage_name].poll()
            if code is not None:
                loop_node.get_logger().info(f"the stage exited with {code}")
                return code
            for name, child in children.items():
                if child.poll() is not None and name != stage_name:
                    loop_node.get_logger().warning(f"{name} exited with {child.returncode}")
        return 0
    finally:
        for child in children.values():
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
        for child in children.values():
            try:
                child.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()


def main(argv: list[str] | None = None) -> None:
    argv = list(argv if argv is not None else sys.argv)

    def body(loop_node: LoopNode, executor: SingleThreadedExecutor) -> int:
        if loop_node.values["mode"] == "distributed":
            return run_distributed(loop_node, executor, argv)
        return run_composed(loop_node, executor)

    # run_node_loop: the executor is shut down before the nodes are destroyed (its fix for a crash on
    # SIGINT), signals and DDS discovery as every node (nanopos_plant.nodes.startup)
    raise SystemExit(run_node_loop(LoopNode, body, argv))


if __name__ == "__main__":
    main()
