"""Composition: nanopos nodes created in one process and their kernels stepped as one loop.

`find_node(name)` locates the node class of an executable name (`stage`, `trajectory`,
`di_controller`, …) in the nanopos packages (module `<pkg>.nodes.<name>_node` exposing
`NODE_CLASS`). `ComposedLoop` creates the nodes — each keeps the name, parameters, services and
topics it has when run alone — builds the ClosedLoop kernel from their kernels (reference →
feed-forward → feedback → plant) and steps it frame by frame: run_frame, publish each node's
frame, /clock and the loop statistics, answer pending callbacks (parameter services, stage
events), and apply accepted parameter changes at the frame boundary. A stage change of its plant
(filters, shunt, payload) is first closed with the composed controllers' laws and rejected when it
would make the loop unstable (`StageNode.plant_checks`, nanopos_control.analysis.stage_gate).

Each frame the loop steps the bare SimulatedStage and the laws themselves (not their ports), so
the kernel's compiled fast path runs; while a fault, a `saturate` limit or the safe state is on,
the stage's GuardedStage is stepped instead (per sample, Python path) — see
`GuardedStage.loop_stage`. After a frame the stage checks it (non-finite samples of an unguarded
frame, stuck sensor); when the stage leaves its safe state the laws restart from rest (reset).

`ComposedLoop.display_tap(node, rate)` offers /<axis>/display (LoopDisplay) and
/<axis>/display/loop_statistics on `node` (the loop node), fed by a `nanopos_bringup.display.DisplayTap`
only while they have subscribers: the live view's low-rate copy of the loop.
"""
from __future__ import annotations

import importlib
import time
from dataclasses import dataclass, replace
from types import ModuleType
from typing import Any, cast

import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node

from nanopos_bringup.display import ACTUATION_FIELDS, DISPLAY_FIELDS, DisplayBatch, DisplayTap
from nanopos_msgs.msg import LoopDisplay, LoopStatistics
from nanopos_plant.loop import ClosedLoop, LoopFrame
from nanopos_plant.models.samples import MEASUREMENT_CHANNELS, StageSample
from nanopos_plant.models.stage import SimulatedStage
from nanopos_plant.nodes import frames, topics
from nanopos_plant.nodes.common import STATUS_ERROR, NanoposNode
from nanopos_plant.nodes.lockstep import DELIVERY_TIMEOUT_S
from nanopos_plant.nodes.stage_node import StageNode
from nanopos_plant.nodes.trajectory_node import TrajectoryNode

PACKAGES = ("nanopos_plant", "nanopos_control", "nanopos_ident", "nanopos_tools", "nanopos_bringup")


def display_message(batch: DisplayBatch) -> LoopDisplay:
    """A DisplayBatch as a LoopDisplay message (stamp: the first displayed sample, sim time)."""
    msg = LoopDisplay()
    msg.header.stamp = frames.stamp(int(batch.sample[0]), batch.sample_rate_hz)
    msg.sample_rate_hz = float(batch.sample_rate_hz)
    msg.sample = batch.sample.tolist()
    for name, values in batch.columns.items():
        setattr(msg, name, frames.to_msg_array(values))
    return msg


@dataclass(frozen=True)
class NodeEntry:
    """Where a composable node lives."""

    name: str
    package: str
    module: ModuleType
    node_class: type


def find_node(name: str) -> NodeEntry:
    """The node class behind executable `name` (raises ValueError listing where it looked)."""
    if not name or not name.replace("_", "").isalnum():
        raise ValueError(f"node name {name!r} is not an executable name like 'stage' or 'di_controller'")
    for package in PACKAGES:
        module_name = f"{package}.nodes.{name}_node"
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as error:
            if error.name is not None and module_name.startswith(error.name):
                continue
            raise
        node_class = getattr(module, "NODE_CLASS", None)
        if node_class is None:
            raise ValueError(f"{module_name} has no NODE_CLASS: it cannot be composed")
        return NodeEntry(name, package, module, node_class)
    raise ValueError(f"no node '{name}' in {', '.join(PACKAGES)} (looked for <pkg>.nodes.{name}_node)")




class ComposedLoop:
    """The nodes of one composed loop and the ClosedLoop kernel built from them."""

    def __init__(self, names: list[str]) -> None:
        if len(set(names)) != len(names):
            raise ValueError(f"nodes lists a node twice: {names}")
        self.nodes: list[NanoposNode] = []
        try:
            for name in names:
                entry = find_node(name)
                kwargs: dict[str, Any] = {"node_name": name}
                if entry.node_class is StageNode:
                    kwargs["mode"] = "composed"
                self.nodes.append(entry.node_class(**kwargs))
            self._wire()
        except Exception:
            self.destroy()
            raise

    def _wire(self) -> None:
        from nanopos_control.nodes.controller import ControllerNode

        stages = [n for n in self.nodes if isinstance(n, StageNode)]
        trajectories = [n for n in self.nodes if isinstance(n, TrajectoryNode)]
        if len(stages) != 1 or len(trajectories) != 1:
            raise ValueError(f"a composed loop needs exactly one stage and one trajectory node, got "
                             f"{len(stages)} and {len(trajectories)}")
        self.stage, self.trajectory = stages[0], trajectories[0]
        self.controllers = [n for n in self.nodes if isinstance(n, ControllerNode)]
        fs, n = self.stage.sample_rate_hz, self.stage.frame_size
        for node in [self.trajectory, *self.controllers]:
            node_fs, node_n = node.sample_rate_hz, node.frame_size  # type: ignore[attr-defined]
            if abs(node_fs - fs) > 1e-9 * fs or node_n != n:
                raise ValueError(f"{node.get_name()} runs at sample_rate_hz {node_fs:g}, frame_size {node_n} but "
                                 f"the stage at {fs:g}, {n}: set both (e.g. in the /** section of the params file)")
            if node.axis != self.stage.axis:  # type: ignore[attr-defined]
                raise ValueError(f"{node.get_name()} is on axis {node.axis!r}, the stage on "  # type: ignore[attr-defined]
                                 f"{self.stage.axis!r}")
        for controller in self.controllers:
            self.stage.require(controller.stage_requirements())
            controller.on_requirements = self._requirements_callback(controller)
        self.stage.frame_boundary()  # the requirements are in force from sample 0 on
        # from here on a stage change is closed with these laws first (issue 20 item 3)
        self.stage.plant_checks.append(self._plant_change_check)
        self._feedforward_ports = [c.port for c in self.controllers if c.binding.role == "feedforward"]
        self._feedback_ports = [c.port for c in self.controllers if c.binding.role != "feedforward"]
        publishers = [c for c in self.controllers if c.binding.role != "feedforward"] or self.controllers
        self._actuation_node = publishers[0] if publishers else None
        self.loop = ClosedLoop(self.stage.kernel, self.trajectory.trajectory, feedforward=self._feedforward_ports,
                               feedback=self._feedback_ports,
                               computational_delay=int(self.stage.applied["computational_delay"]), frame_size=n)
        self.trajectory.trajectory.on_reject.append(lambda reason, count: self.stage.guard.reject(reason, count))
        self.stage.on_recover.append(self._restart_laws)
        self._amplifier_gain = float(self.stage.kernel.chain.amplifier.gain)
        for controller in self.controllers:
            controller.sample_index = lambda: self.loop.k
            controller.composed_peers = {node.get_fully_qualified_name(): node for node in self.nodes
                                         if node is not controller}
        self.stage.statistics.mode = "composed" if self.controllers else "open_loop"

    def _plant_change_check(self, preset: Any, candidate: Any, changed: Any) -> tuple[str | None, str | None]:
        """The stage's plant-change gate in this process: the controllers' present laws (each with its
        own check_stability) closed around the candidate stage (nanopos_control.analysis.stage_gate)."""
        from nanopos_control.analysis.stage_gate import describe_law, stage_change_verdict

        laws = [describe_law(c.law, c.get_fully_qualified_name(), check_stability=bool(c.applied["check_stability"]))
                for c in self.controllers]
        verdict = stage_change_verdict(preset, candidate, laws, changed)
        return verdict.reason, verdict.warning

    def _restart_laws(self) -> None:
        """Leaving the safe state: the laws start from rest (their state ran on while the output was held)."""
        for port in self._feedforward_ports + self._feedback_ports:
            port.reset()

    def _bind_frame(self) -> None:
        """What the loop steps this frame: the stage or its guard, and the laws' ports (each steps
        its current law and offers that law's compiled form: nanopos_plant.compiled)."""
        self.loop.stage = cast(SimulatedStage, self.stage.guard.loop_stage())
        self.loop.feedforward = list(self._feedforward_ports)
        self.loop.feedback = list(self._feedback_ports)

    def _requirements_callback(self, controller: NanoposNode) -> Any:
        def forward(requirements: dict[str, Any]) -> None:
            try:
                self.stage.require(requirements)
            except ValueError as error:
                controller.get_logger().error(f"the stage rejected {requirements}: {error}")
                controller.set_status(STATUS_ERROR, f"stage requirements rejected: {error}")
        return forward

    @property
    def k(self) -> int:
        """Next sample index."""
        return self.loop.k

    def frame_boundary(self) -> None:
        """Step 7: controllers first (they may set stage parameters), then the trajectory, then the stage."""
        for node in self.nodes:
            if node is not self.stage:
                node.apply_pending()
        self.stage.frame_boundary()

    def step_frame(self, n: int | None = None) -> tuple[LoopFrame, float]:
        """Apply pending changes, run one frame and publish it; returns the frame and its compute time."""
        self.frame_boundary()
        self._bind_frame()
        start = time.perf_counter()
        frame = self.loop.run_frame(n)
        compute = time.perf_counter() - start
        guarded = self.loop.stage is not self.stage.kernel and not self.loop.last_frame_compiled
        self.stage.check_frame(frame.displacement, frame.applied_voltage, frame.u, guarded=guarded)
        if guarded:  # the DAC got the guard's command (safe ramp, saturate limit), not the laws' u
            commands = self.stage.guard.take_commands()
            if len(commands) == frame.n:
                frame = replace(frame, u_dac=np.asarray(commands, dtype=np.float64))
        else:
            self.stage.guard.note_last(StageSample(*(float(getattr(frame, c)[-1]) for c in MEASUREMENT_CHANNELS)),
                                       float(frame.u_dac[-1]))
        self.publish(frame)
        return frame, compute

    def publish(self, frame: LoopFrame) -> None:
        """The frame on /<axis>/measurement, reference, actuation and /clock — each only while it has
        a reader: building and publishing the messages costs more than a compiled frame of 100 samples
        (~0.3 ms against ~0.1 ms), and a frame nobody reads is lost to nobody (the topics are volatile;
        a reader that joins gets the frames from then on, as it would anyway)."""
        fs, k0 = self.stage.sample_rate_hz, frame.k0
        stage = self.stage
        if stage.measurement_publisher.get_subscription_count():
            stage.publish_measurement(frames.MeasurementArrays(
                k0, fs, displacement=frame.displacement, force_voltage=frame.force_voltage, charge=frame.charge,
                shunt_voltage=frame.shunt_voltage, applied_voltage=frame.applied_voltage,
                true_displacement=frame.true_displacement))
        if self.trajectory.reference_publisher.get_subscription_count():
            self.trajectory.publish_frame(frames.ReferenceArrays(k0, fs, frame.r, frame.rdot, frame.rddot))
        node = self._actuation_node
        if node is not None and node.actuation_publisher.get_subscription_count():
            node.publish_actuation(frames.ActuationArrays(k0, fs, frame.u, frame.u_ff,
                                                          frame.u_dac / self._amplifier_gain))
        for controller in self.controllers:
            controller.on_frame(k0, frame.n)  # per-frame state of the scheme nodes (estimates, ...)
        if stage.clock_publisher.get_subscription_count():
            stage.publish_clock(k0 + frame.n)

    def display_tap(self, node: Node, display_rate_hz: float) -> DisplayTap:
        """/<axis>/display and /<axis>/display/loop_statistics on `node`, fed by the returned tap
        (call its `step` after every frame); without a controller there is no u to show."""
        axis = self.stage.axis
        display_pub = node.create_publisher(LoopDisplay, topics.node_topic(axis, topics.DISPLAY), topics.display_qos())
        statistics_pub = node.create_publisher(LoopStatistics, topics.node_topic(axis, topics.DISPLAY_STATISTICS),
                                               topics.display_qos())
        fields = {name: attribute for name, attribute in DISPLAY_FIELDS.items()
                  if self._actuation_node is not None or name not in ACTUATION_FIELDS}
        return DisplayTap(
            display_rate_hz,
            watchers=lambda: (display_pub.get_subscription_count(), statistics_pub.get_subscription_count()),
            publish=lambda batch: display_pub.publish(display_message(batch)),
            publish_statistics=lambda: statistics_pub.publish(self.stage.statistics_message()),
            fields=fields)

    def frame_publishers(self) -> list[Any]:
        """The reliable publishers of the loop's frames: measurement, statistics, /clock, events,
        reference and every controller's actuation."""
        return [*self.stage.loop_publishers(), self.trajectory.reference_publisher,
                *(controller.actuation_publisher for controller in self.controllers)]

    def readers_missing(self, wanted: int) -> list[str]:
        """The frame topics with fewer than `wanted` matched subscriptions (a recorder subscribes to
        its topics one by one: /<axis>/measurement can match before /<axis>/actuation does)."""
        return [p.topic_name for p in self.frame_publishers() if p.get_subscription_count() < wanted]

    def wait_for_delivery(self, timeout_s: float = DELIVERY_TIMEOUT_S) -> list[str]:
        """Let reliable subscribers acknowledge every message before the process exits, /clock and
        the loop statistics included (issue 20 item 5). A reliable reader that missed a sample (the
        recorder's shared-memory port full for a moment on a busy machine) holds every later sample
        of that writer until the gap is repaired, which waits for the writer's next heartbeat (Fast
        DDS: every 3 s); a process that exits sooner takes them along (seen: /clock and loop
        statistics 7-20 of 100 recorded, the frames complete). So wait past a heartbeat period,
        `timeout_s` in all; an acknowledged writer returns at once. Returns the topics some reader
        has not acknowledged in time."""
        deadline = time.monotonic() + timeout_s
        late = []
        for publisher in self.frame_publishers():
            if not publisher.wait_for_all_acked(Duration(seconds=max(0.0, deadline - time.monotonic()))):
                late.append(publisher.topic_name)
        return late

    def destroy(self) -> None:
        for node in self.nodes:
            node.destroy_node()
        self.nodes = []
