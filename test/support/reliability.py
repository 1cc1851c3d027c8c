"""Helpers of the reliability tests (issue #9): nodes and composed loops created in the test process.

`composed(domain_id, *ros_args)` initialises rclpy's default context on a private domain with
`ros_args` as the process' --ros-args (so `-p name:=value` applies to every node and
`-p node:name:=value` to one), builds a ComposedLoop and shuts everything down afterwards. The
loop is stepped by the test (`step_frame`), with no executor: deterministic and fast.
"""
from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np
import rclpy


@contextlib.contextmanager
def ros_context(domain_id: int, *ros_args: str) -> Iterator[None]:
    args = ["test", "--ros-args", *ros_args] if ros_args else ["test"]
    rclpy.init(args=args, domain_id=domain_id)
    try:
        yield
    finally:
        rclpy.shutdown()


@contextlib.contextmanager
def composed(domain_id: int, nodes: list[str], *ros_args: str) -> Iterator[Any]:
    from nanopos_bringup.composition import ComposedLoop

    with ros_context(domain_id, *ros_args):
        loop = ComposedLoop(nodes)
        try:
            yield loop
        finally:
            loop.destroy()


def request_event(stage: Any, event: str, value: float = 0.0) -> Any:
    """Call the stage's request_stage_event service handler (what a client's request runs)."""
    from nanopos_msgs.srv import RequestStageEvent

    return stage._on_event_request(RequestStageEvent.Request(event=event, value=float(value)),
                                   RequestStageEvent.Response())


def run_frames(loop: Any, count: int) -> Any:
    """Step `count` frames; returns the LoopFrames concatenated (nanopos_plant.loop.LoopFrame)."""
    from nanopos_plant.loop import LoopFrame

    return LoopFrame.concatenate([loop.step_frame()[0] for _ in range(count)])


def is_finite(*arrays: np.ndarray) -> bool:
    return all(bool(np.all(np.isfinite(a))) for a in arrays)
