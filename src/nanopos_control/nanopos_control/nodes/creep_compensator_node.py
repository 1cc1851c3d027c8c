"""Feed-forward creep compensation node: the inverse linear creep model of appendix C.4.

    nanopos run nanopos_bringup loop --ros-args -p nodes:="[stage, trajectory, creep_compensator]" \\
        -p creep_enabled:=true -p creep_fractions:="[0.05]" -p creep_time_constants_s:="[1.0]"

The kernel `nanopos_control.laws.creep_compensation.CreepCompensation` computes
u_a = (k_0 G_c(s))⁻¹ r / K (C.4), (2.9): the linear feed-forward r/K with the creep of
k_0 G_c(s) = 1 + Σ (k_0/k_i)/(τ_i s + 1) inverted. It is a feed-forward element (step 3 of the
sample cycle): alone with the stage and the trajectory the loop is open; a feedback node composed
beside it adds its output.

The creep model is given like the stage's (same parameter names, so one `/**` section of a params
file sets both consistently): `creep_fractions` k_0/k_i and `creep_time_constants_s` τ_i = d_i/k_i
of each element; `linear_gain` K defaults to the DC gain of `plant_preset` (default table_2_1, the
chapter-2 stage at 50 kHz). The thesis gives no creep numbers for these stages: the defaults (one
element, 5 %, 1 s) are the stage node's.

Parameters: linear_gain [m/V], creep_fractions [-], creep_time_constants_s [s] (live: a change
builds the new inverse at the next frame boundary, its state starting at rest) and those of
`ControllerNode` (axis, plant_preset, sample_rate_hz, frame_size, check_stability, stage_node).
The law reads no measurement and closes no loop, so check_stability checks that the inverse itself
is stable. Topics: /<axis>/actuation (when no feedback node is composed), /diagnostics.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from nanopos_control.laws.creep_compensation import CreepCompensation, CreepCompensationParams
from nanopos_control.laws.creep_settings import CreepCompensatorSettings as CreepCompensatorSettings
from nanopos_control.laws.creep_settings import creep_compensator_defaults
from nanopos_control.nodes.controller import ControllerNode, LawBinding, positive
from nanopos_plant.nodes.common import params_from_values

BINDING = LawBinding(
    law_type=CreepCompensation,
    params_type=CreepCompensatorSettings,
    docs={
        "linear_gain": positive("instantaneous linear gain K of the stage (2.9); default the plant preset's "
                                "DC gain", "m/V", 1e-3),
        "creep_fractions": ("final relative creep k_0/k_i of each element (C.4), as the stage's", "-", 0.0, 10.0),
        "creep_time_constants_s": ("time constant d_i/k_i of each creep element (C.4), as the stage's", "s",
                                   1e-6, 1e6),
    },
    defaults=creep_compensator_defaults,
    plant_preset="table_2_1",
    role="feedforward",
)


class CreepCompensatorNode(ControllerNode):
    """Feed-forward creep inverse (see the module docstring)."""

    binding = BINDING
    default_name = "creep_compensator"

    def _params(self, values: Mapping[str, Any]) -> CreepCompensationParams:
        settings: CreepCompensatorSettings = params_from_values(CreepCompensatorSettings, values)
        return settings.law_params()

    def _instability(self, law: Any, values: Mapping[str, Any], old: Mapping[str, Any] | None) -> str | None:
        """The law reads no measurement, so it closes no loop: the feed-forward path r → u_a must itself
        be stable (it is for positive springs and dampers, C.4); name its worst pole otherwise."""
        poles = np.asarray(law.controller_lti().poles(), dtype=complex)
        if poles.size == 0 or float(np.max(poles.real)) < 0:
            return None
        worst = complex(poles[int(np.argmax(poles.real))])
        what, verb = self.changed_names(values, old)
        return f"{what} {verb} the creep inverse unstable: pole at {worst.real:+.3g} rad/s"


NODE_CLASS = CreepCompensatorNode
main = CreepCompensatorNode.main
