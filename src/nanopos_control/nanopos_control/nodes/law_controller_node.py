"""The generic controller node: any law of the scheme registry (nanopos_control.schemes) as a ROS node,
for a law that has no node module of its own (issue 22 item 2: adding a law is its kernel module and
its registry entry).

    nanopos run nanopos_control law_controller --ros-args -p scheme:=integral -r __node:=my_controller

`scheme` (read-only) picks the law: a registry entry whose `binding` names a node module's LawBinding
runs with that binding (the built-in schemes whose node is only ControllerNode and a binding, e.g.
`integral`, `di`: the registry's `generic`); an entry without
one gets a binding built from the entry (its law and params classes, `docs` for each field's
description, unit and range, `defaults` for the thesis tuning on the plant preset, `role`). Schemes
whose node does more than the generic ControllerNode (RC's inner law, hysteresis estimates, MRAC)
are not offered: run their own nodes. A law registered from a module named in NANOPOS_SCHEME_MODULES
is offered too (the registry imports those modules first).

Parameters: scheme (default integral), plant_preset defaults to the chapter of the scheme's node
binding, table_3_1 for a law without one (set it for another chapter's stage); the law's params
fields and those of `ControllerNode` (axis, plant_preset, sample_rate_hz, frame_size,
check_stability, stage_node). Topics: /<axis>/actuation; distributed mode also the lockstep topics
and /<axis>/reference (see nanopos_control.nodes.controller).
"""
from __future__ import annotations

from typing import Any

from nanopos_control import schemes
from nanopos_control.nodes.controller import ControllerNode, LawBinding
from nanopos_plant.models.presets import StagePreset
from nanopos_plant.nodes.common import ParameterSpec

DEFAULT_SCHEME = "integral"


def binding_for(name: str) -> LawBinding:
    """The LawBinding scheme `name` runs with in this node; ValueError naming the choices otherwise."""
    choices = schemes.generic_names()
    if name not in choices:
        raise ValueError(f"scheme must be one of {', '.join(choices)} (the others have their own node), "
                         f"got {name!r}")
    entry = schemes.get(name)
    if entry.binding is not None:
        bound = schemes.load(entry.binding)
        if not isinstance(bound, LawBinding):
            raise ValueError(f"scheme {name}: {entry.binding} is not a LawBinding")
        return bound
    params_class = entry.params_class()
    if entry.defaults is not None:
        defaults = schemes.load(entry.defaults)
    else:
        def defaults(preset: StagePreset) -> Any:  # the params dataclass' own defaults
            return params_class()
    return LawBinding(law_type=entry.law_class(), params_type=params_class, docs=entry.docs, defaults=defaults,
                      role=entry.role)


class LawControllerNode(ControllerNode):
    """A registry law (see the module docstring)."""

    binding = binding_for(DEFAULT_SCHEME)
    default_name = "law_controller"

    def choose_binding(self) -> None:
        self.declare_specs([ParameterSpec("scheme", DEFAULT_SCHEME, "the registry scheme whose law this node runs "
                                          "(nanopos_control.schemes)", read_only=True,
                                          choices=schemes.generic_names())])
        self.binding = binding_for(str(self.get_parameter("scheme").value))


NODE_CLASS = LawControllerNode
main = LawControllerNode.main
