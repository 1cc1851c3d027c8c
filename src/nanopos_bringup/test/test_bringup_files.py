"""Shipped parameter files and launch files: thesis values in step with the nodes, launchable."""
import dataclasses
import importlib
from pathlib import Path

import pytest
import yaml

from nanopos_plant.models.presets import get_preset
from nanopos_tools.launch import load_launch

BRINGUP = Path(__file__).resolve().parents[1]
SCHEMES = ["integral", "ppf", "irc", "iff", "psd", "di", "mrc", "pi", "pi2"]


@pytest.mark.parametrize("scheme", SCHEMES)
def test_scheme_parameter_file_builds_a_valid_law_that_is_stable_on_its_stage(scheme):
    from nanopos_control.analysis import check_closed_loop

    document = yaml.safe_load((BRINGUP / "config" / f"{scheme}.yaml").read_text())
    (key, body), = document.items()
    assert key == f"/**/{scheme}_controller"
    values = dict(body["ros__parameters"])
    module = importlib.import_module(f"nanopos_control.nodes.{scheme}_controller_node")
    binding = module.BINDING
    preset = get_preset(values.pop("plant_preset"))
    extra = {spec.name: values.pop(spec.name) for spec in binding.extra_specs}
    fields = {f.name for f in dataclasses.fields(binding.params_type)}
    assert set(values) == fields  # every law parameter, nothing else
    params = binding.params_type(**values).validated()
    assert params == binding.defaults(preset)  # the file and the node's thesis defaults agree
    law = binding.law_type(params, preset.sample_rate_hz)
    plant = preset.name
    if binding.extra_requirements is not None:  # settings the node puts on the stage (PI²: its filters)
        from nanopos_control.analysis import loop_plant

        plant = loop_plant(preset.name, binding.extra_requirements(extra))
    stable, worst = check_closed_loop(law, plant)
    assert stable, f"{scheme}: worst closed-loop pole {worst}"


def test_launch_files_resolve_to_their_nodes():
    share = {"nanopos_bringup": BRINGUP}
    composed = load_launch(BRINGUP / "launch" / "composed_loop.launch.yaml", {"scheme": "mrc"},
                           package_share=lambda pkg: share[pkg])
    assert [(n.package, n.executable) for n in composed] == [("nanopos_bringup", "loop")]
    assert composed[0].parameters["nodes"] == ["stage", "trajectory", "mrc_controller"]
    assert composed[0].parameter_files == [str(BRINGUP / "config" / "mrc.yaml")]
    distributed = load_launch(BRINGUP / "launch" / "distributed_loop.launch.yaml", {"scheme": "pi"},
                              package_share=lambda pkg: share[pkg])
    assert [n.executable for n in distributed] == ["stage", "trajectory", "pi_controller"]
    assert distributed[0].shutdown_on_exit
