"""The trajectory node: reference frames r, ṙ, r̈ from a Trajectory kernel (trajectories.py).

Run alone (`nanopos run nanopos_plant trajectory`, distributed mode) it publishes frame j
(samples jN .. jN + N - 1) ahead of the loop: up to `lead_frames` frames beyond the stage's
/clock, on a transient-local topic, so the controllers find r_k before y_k arrives. A parameter
change therefore takes effect at the first frame published after it — `lead_frames` frames after
the loop's present frame. In the composed mode the loop node steps the kernel in-process and this
node publishes each frame as it is stepped; a change applies at the next frame boundary.

Topics:
  publishes  /<axis>/reference   nanopos_msgs/ReferenceFrame (N samples, SI units)
  subscribes /clock              (distributed mode: how far the loop has got; a clock that goes back
                                  by more than a frame is a restarted stage: frames from its sample on
                                  are published again)
Parameters (`nanopos param describe /trajectory`):
  trajectory  modified_triangle (§2.11) | sinusoid | filtered_prbs (§2.4.1) | filtered_steps |
              band_limited_noise | ramp | constant; default: the 1 µm, 80 Hz triangle of §3.5
              (as the modified triangle with linear fraction 0.9)
  amplitude_m, frequency_hz, linear_fraction, derivatives, offset_m, phase_rad, bit_rate_hz,
  n_bits, filter_cutoff_hz (0 = unfiltered), filter_order, levels_m, dwell_s, rms_m,
  bandwidth_hz, seed, ramp_duration_s; read-only: axis, sample_rate_hz, frame_size.

Bad values: a non-finite reference sample (r, ṙ or r̈ NaN or Inf) is never published or stepped:
it is replaced by the last finite sample, counted, logged, and the status turns WARN; in the
composed mode the stage also counts it (LoopStatistics.rejected_samples) and enters its safe state.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock

from nanopos_msgs.msg import ReferenceFrame
from nanopos_plant.nodes import frames, topics
from nanopos_plant.nodes.common import STATUS_OK, STATUS_WARN, NanoposNode, run_node_loop
from nanopos_plant.trajectory_parameters import KINDS as KINDS
from nanopos_plant.trajectory_parameters import TrajectoryPort as TrajectoryPort
from nanopos_plant.trajectory_parameters import build_trajectory as build_trajectory
from nanopos_plant.trajectory_parameters import trajectory_specs as trajectory_specs


class TrajectoryNode(NanoposNode):
    """Reference frames (see the module docstring)."""

    def __init__(self, node_name: str = "trajectory", **kwargs: Any) -> None:
        super().__init__(node_name, trajectory_specs(), **kwargs)
        values = self.parameter_values()
        self.validate_parameters(values)
        self._applied = values
        self.sample_rate_hz = float(values["sample_rate_hz"])
        self.frame_size = int(values["frame_size"])
        self.axis = str(values["axis"])
        self.trajectory = TrajectoryPort(build_trajectory(values))
        self.trajectory.on_reject.append(self._on_reject)
        self._pub = self.create_publisher(ReferenceFrame, topics.node_topic(self.axis, topics.REFERENCE),
                                          topics.reference_qos())
        self._next_frame = 0
        self._clock_k = 0
        self.set_status(STATUS_OK, f"{values['trajectory']} at {self.sample_rate_hz:g} Hz")
        self.get_logger().info(f"trajectory ready: {values['trajectory']}, fs {self.sample_rate_hz:g} Hz")

    @property
    def reference_publisher(self) -> Any:
        """The publisher of /<axis>/reference (a composed loop waits for its last frames' acks)."""
        return self._pub

    def validate_parameters(self, values: Mapping[str, Any]) -> None:
        build_trajectory(values)

    def apply_parameters(self, values: Mapping[str, Any]) -> None:
        self.trajectory.kernel = build_trajectory(values)
        self._applied = dict(values)
        self.set_status(STATUS_OK, f"{values['trajectory']} at {self.sample_rate_hz:g} Hz")
        self.get_logger().info(f"trajectory changed to {values['trajectory']} from frame {self._next_frame}")

    def _on_reject(self, reason: str, count: int) -> None:
        total = self.trajectory.rejected_samples
        self.get_logger().error(f"{reason}: replaced by the last finite sample ({total} so far)")
        self.set_status(STATUS_WARN, f"{total} non-finite reference samples replaced by the last finite one; "
                        f"last: {reason}", {"rejected_samples": total})

    def publish_frame(self, frame: frames.ReferenceArrays) -> None:
        self._pub.publish(frames.reference_to_msg(frame))

    # -- distributed mode: publish ahead of the stage's clock -----------------------------------
    def _on_clock(self, msg: Clock) -> None:
        ns = int(msg.clock.sec) * 10**9 + int(msg.clock.nanosec)
        k = round(ns * self.sample_rate_hz / 1e9)
        if k < self._clock_k - self.frame_size:
            # the stage's clock went back by more than a frame: a restarted stage (its lockstep
            # starts again at sample 0); publish from its frame on again, so the controllers have
            # r_k when they resync to it (docs/DESIGN.md, "Rejoining a running loop")
            frame = k // self.frame_size
            self.get_logger().warning(f"/clock went back from sample {self._clock_k} to {k} (a restarted stage?): "
                                      f"publishing again from frame {frame}")
            self._next_frame = min(self._next_frame, frame)
            self._clock_k = k
            return
        self._clock_k = max(self._clock_k, k)

    def publish_ahead(self) -> None:
        """Publish every frame up to `lead_frames` beyond the frame the stage's clock is in."""
        n = self.frame_size
        target = self._clock_k // n + int(self._applied["lead_frames"])
        while self._next_frame <= target:
            self.apply_pending()  # the frame boundary of this node: changes apply from this frame on
            k0 = self._next_frame * n
            r, v, a = self.trajectory.frame(k0, n)
            self.publish_frame(frames.ReferenceArrays(k0, self.sample_rate_hz, r, v, a))
            self._next_frame += 1

    def run_distributed(self, executor: SingleThreadedExecutor) -> int:
        self.create_subscription(Clock, topics.CLOCK, self._on_clock, topics.clock_qos())
        while rclpy.ok():
            self.publish_ahead()
            executor.spin_once(timeout_sec=0.05)
        return 0


def run_standalone(args: list[str] | None = None) -> int:
    """The node in its own process (distributed mode)."""
    return run_node_loop(TrajectoryNode, lambda node, executor: node.run_distributed(executor), args)


def main() -> None:
    raise SystemExit(run_standalone())


NODE_CLASS = TrajectoryNode
