"""The loop a recorded run was designed as (issue 23 item 2): the chapter-3 law of the run's
controller node with the parameters it ran with, closed around the LTI model of the run's stage
preset — its §3.3 measures and figure (nanopos_control.analysis.loop_figure), drawn in the run's
report beside the T and S estimated from the data.

The parameters come from the run's recorded parameter file (`<bag>/parameters.yaml`, written by
`nanopos experiment run`); a parameter the file does not give is the node's declared default for that
stage (what the node ran with), and the report says which is which. The model is the preset's
linear one: hysteresis, creep, noise levels and saturation of the run are not in it. Nothing is
drawn without the run's parameters, or for laws that are not chapter-3 schemes (PI², RC, MRAC, ...),
and the reason is given instead.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from nanopos_tools.analysis.run import RunData


@dataclass
class DesignedLoop:
    scheme: str
    node: str
    preset: str
    params: dict[str, float]
    sources: dict[str, str]   # parameter -> "run parameters" | "node default"
    loop: Any                 # ClosedLoopLTI
    measures: Any             # LoopMeasures

    def to_dict(self) -> dict[str, Any]:
        from nanopos_tools.cli.tune import measures_document

        return {"scheme": self.scheme, "node": self.node, "preset": self.preset, "params": self.params,
                "sources": self.sources, "measures": measures_document(self.measures)}


NODE_DEFAULT = "node default"


def node_filled_parameters(scheme: str, given: Mapping[str, float], plant: str, given_source: str,
                           node_values: Mapping[str, Any] | None = None) -> tuple[dict[str, float], dict[str, str]]:
    """The law parameters of `scheme`: those `given`, the rest the node's declared default on `plant`
    (what the scheme's controller node runs with when a parameter file leaves a field out: its thesis
    tuning for that plant preset, or for the `plant_preset` in `node_values`). Returns (values by
    params field, source by field: `given_source` or "node default"); the one filling `nanopos loop`
    and the designed loop of a run's report share.

    `node_values` are the node's other parameters given (they may choose among its declarations,
    e.g. RC's `inner`). ValueError names the node and the reason (an unknown preset, a field the node
    does not declare)."""
    from nanopos_control.schemes import get
    from nanopos_tools.names import declared_specs

    entry = get(scheme)
    node = entry.node
    # the node's declarations as it would start with these parameters: their plant_preset wins over `plant`
    choices: dict[str, Any] = {"plant_preset": plant, **(node_values or {})}
    if node.executable != node.name:  # the generic controller: the scheme chooses its law
        choices["scheme"] = scheme
    specs = {s.name: s for s in declared_specs(node.executable, choices)}
    values: dict[str, float] = {}
    sources: dict[str, str] = {}
    for name in entry.field_names():
        if name in given:
            values[name], sources[name] = float(given[name]), given_source
        elif name in specs:
            values[name], sources[name] = float(specs[name].default), NODE_DEFAULT
        else:
            raise ValueError(f"{node.name}: {name} is neither given nor declared by the node")
    return values, sources


def designed_loop(run: RunData) -> tuple[DesignedLoop | None, str]:
    """(the designed loop, "") or (None, why there is none)."""
    from nanopos_tools.analysis.verdict import stage_parameters
    from nanopos_tools.cli.param import file_values

    document = run.parameters
    if not isinstance(document, dict):
        return None, "the run's parameters are not recorded with the bag"
    try:
        from nanopos_control.analysis.closed_loop import close_loop
        from nanopos_control.analysis.measures import loop_measures
        from nanopos_control.schemes import node_name
        from nanopos_control.tuning import get_scheme, scheme_names
    except ImportError as error:  # nanopos_control (or the ROS environment for the node specs) missing
        return None, f"the loop analysis is not available here ({error})"
    stage = stage_parameters(document) or {}
    preset = str(stage.get("preset", "table_3_1"))
    for scheme_name in scheme_names():
        node = node_name(scheme_name)
        if not any(str(key).rstrip("/").split("/")[-1] == node for key in document):
            continue  # this node is not in the run (a `/**` section alone would match any node)
        try:
            section = file_values(document, f"/{node}")
        except ValueError as error:
            return None, f"{node}: {error}"
        scheme = get_scheme(scheme_name)
        try:
            params, sources = node_filled_parameters(scheme_name, section, preset, "run parameters", section)
        except ValueError as error:
            return None, f"{node}: {error}"
        try:
            law = scheme.law_class(scheme.params_class(**params).validated(), run.sample_rate_hz)
            loop = close_loop(law, preset)
        except ValueError as error:
            return None, f"{node} on {preset}: {error}"
        return DesignedLoop(scheme_name, node, preset, params, sources, loop, loop_measures(loop, loop.plant)), ""
    return None, f"no chapter-3 controller ({', '.join(node_name(s) for s in scheme_names())}) in the run"
