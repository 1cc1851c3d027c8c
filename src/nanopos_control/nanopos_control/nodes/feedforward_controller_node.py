"""Linear feed-forward node, thesis (2.9): u_a = r / K in the feed-forward slot of the loop — the
open-loop baseline of Table 2.2 and the excitation path for open-loop identification (ch. 5:
with K = 1 m/V, a trajectory amplitude of 1e0 "m" is a 1 V excitation).

Parameters: linear_gain [m/V] (default: the DC gain G_w(0) of `plant_preset`), and those of
`ControllerNode` (axis, plant_preset, sample_rate_hz, frame_size, check_stability, stage_node).
Topics: /<axis>/actuation (the feed-forward part is also in ActuationFrame.feedforward_voltage).
"""
from nanopos_control.laws.linear_feedforward import LinearFeedforward, LinearFeedforwardParams
from nanopos_control.nodes.controller import ControllerNode, LawBinding, positive

BINDING = LawBinding(
    law_type=LinearFeedforward,
    params_type=LinearFeedforwardParams,
    docs={"linear_gain": positive("linear gain K of u_a = r/K (2.9)", "m/V", 1e3)},
    defaults=lambda preset: LinearFeedforwardParams(linear_gain=float(preset.model.dc_gain())),
    plant_preset="table_3_1",
    role="feedforward",
)


class FeedforwardControllerNode(ControllerNode):
    """Linear feed-forward (see the module docstring)."""

    binding = BINDING
    default_name = "feedforward_controller"


NODE_CLASS = FeedforwardControllerNode
main = FeedforwardControllerNode.main
