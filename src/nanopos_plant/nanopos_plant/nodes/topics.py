"""Topic and service names and their QoS, in one place for every nanopos node.

Names live in the axis namespace (ARCHITECTURE.md "Time, sampling and loop closure"), relative to
the node's namespace (`node_topic`; shown here for the root namespace):
`/<axis>/reference`, `/<axis>/measurement`, `/<axis>/actuation`, `/<axis>/loop_statistics`,
`/<axis>/stage_events`, the stage's service `/<axis>/request_stage_event`, and the one-sample
lockstep exchange of the distributed mode `/<axis>/lockstep/measurement` (y_k, stage → controllers)
and `/<axis>/lockstep/actuation` (u_k, controllers → stage). `/clock` is global. A composed loop
also offers `/<axis>/display` (decimated samples for live viewers) and
`/<axis>/display/loop_statistics`, published only while subscribed (nanopos_bringup.display).

QoS:
- frames (reference, measurement, actuation): reliable, keep-last 100 — a subscriber may fall
  behind by 100 frames (0.1 s of simulated time at 1 kHz frames) without losing one. Reference
  frames are also transient-local: the trajectory node publishes ahead of the loop, and a
  controller that joins late still gets the frames it needs.
- lockstep: reliable, keep-last 1000 — at most a few samples are in flight, but a burst of
  late messages must never be dropped (a dropped u_k would stall the loop until the watchdog).
- loop statistics and /clock: reliable, transient-local, keep-last 1000 (issue 20 item 5). Both go
  out once per frame, as fast as the loop runs: with keep-last 1 the writer replaced /clock samples
  a busy recorder had not acknowledged yet (57 of 100 recorded), and a recorder whose subscription
  matched a moment after the loop started (the stage waits for a reader of the measurement frames
  only) lost the first frames' statistics (7 of 100 recorded). Transient-local hands a late reader
  the last 1000 (one second of 1 kHz frames); volatile readers (rclpy's TimeSource) match as before.
  Stage events: reliable, transient-local, keep-last 50, so a recorder started later still sees
  the events that shaped the run.
- display: reliable, keep-last 10 (about 20 messages/s; best-effort viewers match too).
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

REFERENCE = "reference"
MEASUREMENT = "measurement"
ACTUATION = "actuation"
LOOP_STATISTICS = "loop_statistics"
STAGE_EVENTS = "stage_events"
REQUEST_STAGE_EVENT = "request_stage_event"
LOCKSTEP_MEASUREMENT = "lockstep/measurement"
LOCKSTEP_ACTUATION = "lockstep/actuation"
DISPLAY = "display"
DISPLAY_STATISTICS = "display/loop_statistics"
CLOCK = "/clock"
CONTROLLER_LAW = "controller_law"  # distributed mode: each controller's law for the stage's change gate

# One second of 1 kHz frames: a subscriber (the recorder) may stall that long on a loaded machine
# without losing a frame.
FRAME_DEPTH = 1000
LOCKSTEP_DEPTH = 1000


def is_display(topic: str) -> bool:
    """A composed loop's live-view topic (/<axis>/display, /<axis>/display/loop_statistics): a
    copy of other topics, published only while subscribed (recorders and viewers leave it out)."""
    return topic.endswith(("/" + DISPLAY, "/" + DISPLAY_STATISTICS))


def node_topic(axis: str, name: str) -> str:
    """The name a node gives its topics and services: relative, `<axis>/<name>` (e.g. x/measurement),
    so rcl resolves it in the node's namespace — /x/measurement by default, /stage2/x/measurement under
    `--ros-args -r __ns:=/stage2` — and two stages in two namespaces do not cross (ROS convention,
    issue 23 item 7). /clock and /diagnostics stay global."""
    axis = axis.strip("/")
    if not axis:
        raise ValueError("axis must be a non-empty name such as 'x'")
    return f"{axis}/{name}"


def axis_topic(axis: str, name: str) -> str:
    """The absolute name of `name` for a node in the root namespace (e.g. /x/measurement): what the
    tools, experiments and bags use; a node itself names its topics with `node_topic`."""
    return "/" + node_topic(axis, name)


def frame_qos() -> QoSProfile:
    """Measurement and actuation frames."""
    return QoSProfile(depth=FRAME_DEPTH, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def reference_qos() -> QoSProfile:
    """Reference frames: published ahead, kept for late joiners."""
    return QoSProfile(depth=FRAME_DEPTH, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def lockstep_qos() -> QoSProfile:
    """One-sample exchange of the distributed mode."""
    return QoSProfile(depth=LOCKSTEP_DEPTH, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def statistics_qos() -> QoSProfile:
    """Loop statistics, once per frame; kept for late joiners (the recorder)."""
    return QoSProfile(depth=FRAME_DEPTH, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def events_qos() -> QoSProfile:
    """Stage events, kept for late joiners."""
    return QoSProfile(depth=50, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def clock_qos() -> QoSProfile:
    """/clock, once per frame; one second of it kept, also for late joiners (the recorder)."""
    return QoSProfile(depth=FRAME_DEPTH, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def display_qos() -> QoSProfile:
    """The composed loop's display topics (a few tens of messages per second, only while subscribed)."""
    return QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def controller_law_qos() -> QoSProfile:
    """/<axis>/controller_law: latched (transient-local), so a stage that starts or restarts later
    still hears every controller's present law; each controller keeps its last one."""
    return QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
