"""One registry of schemes (issue 22 item 2): the README's table and the shipped parameter files are
what the registry and the nodes say now; every control node has its parameter file; `nanopos loop` and
the run report fill missing law parameters alike (the node's declared defaults); and a law added in
this test — a kernel module and a registry entry, nothing else — is tuned, analysed, written as a
parameter file and run by the generic controller node over DDS."""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import math
import os
import signal
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

pytest.importorskip("rclpy", reason="needs the ROS environment: source env.sh")

from nanopos_control import schemes  # noqa: E402
from nanopos_plant.models.presets import get_preset  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "src" / "nanopos_bringup" / "config"


def _writer():
    """scripts/write_scheme_params.py as a module (the one writer of the files and the table)."""
    spec = importlib.util.spec_from_file_location("write_scheme_params", ROOT / "scripts" / "write_scheme_params.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# -- generated files in step -------------------------------------------------------------------

def test_the_readme_scheme_table_is_the_registry():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert schemes.README_BEGIN in text and schemes.README_END in text
    assert schemes.replace_readme_region(text) == text, "README's scheme table is stale: run " \
                                                        "`python scripts/write_scheme_params.py`"
    for entry in schemes.entries():
        assert f"| `{entry.name}` | {entry.title} | `{entry.node.name}`" in text


def test_the_stale_check_sees_a_change():
    # The check above is only as good as the region it compares: an edited row must show up.
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    edited = text.replace("| Table 3.6 |", "| Table 3.9 |")
    assert edited != text and schemes.replace_readme_region(edited) != edited


def test_every_control_node_has_its_parameter_file_in_step_with_the_node():
    from nanopos_plant.nodes.executables import node_modules
    from nanopos_tools.names import check_parameters

    generated = _writer().parameter_files()
    shipped = {path.name for path in CONFIG.glob("*.yaml")}
    assert set(generated) == shipped, "run `python scripts/write_scheme_params.py`"
    for name, text in generated.items():
        assert (CONFIG / name).read_text(encoding="utf-8") == text, f"{name} is stale: run the writer"
    # every node executable of the two control packages is a scheme's node or has a file of its own
    executables = set()
    for package in ("nanopos_control", "nanopos_ident"):
        executables |= set(node_modules(package, ROOT / "src" / package / package / "nodes"))
    covered = {e.node.executable for e in schemes.entries()} | {n.executable for n in
                                                                schemes.OTHER_PARAMETER_FILES.values()}
    assert executables - covered == {schemes.GENERIC_NODE}, "a control node without a registry entry"
    assert len(shipped) == len(executables) - 1  # one file per node (the generic one runs the others')
    # and each file is what its node accepts: every name declared, every value of its type and range
    nodes = {e.parameter_file: e.node for e in schemes.entries() if e.parameter_file}
    nodes.update(schemes.OTHER_PARAMETER_FILES)
    for name, node in nodes.items():
        (key, body), = yaml.safe_load(generated[name]).items()
        assert key == f"/**/{node.name}"
        check_parameters(node.executable, body["ros__parameters"], name)


def test_a_scheme_without_a_node_of_its_own_is_only_a_binding():
    """`generic` entries with a node module: their node class adds nothing to ControllerNode but the
    binding, so the generic node runs them the same; every binding's law is the registry's law."""
    from nanopos_control.nodes.controller import ControllerNode

    for entry in schemes.entries():
        bound = schemes.load(entry.binding)
        bindings = list(bound.values()) if isinstance(bound, dict) else [bound]
        assert all(b.law_type is entry.law_class() for b in bindings), entry.name
        if entry.generic:
            module = importlib.import_module(entry.binding.partition(":")[0])
            own = set(vars(module.NODE_CLASS)) - {"__module__", "__doc__", "__qualname__", "__firstlineno__",
                                                  "__static_attributes__", "binding", "default_name"}
            assert module.NODE_CLASS.__bases__ == (ControllerNode,) and not own, (entry.name, own)
            assert bound.params_type is entry.params_class(), entry.name


def test_the_launch_files_offer_the_registry_schemes_their_convention_runs():
    """The loop launch files start `<scheme>_controller` of nanopos_control with config/<scheme>.yaml:
    their `scheme` argument lists exactly the registry schemes that follow that convention."""
    from nanopos_tools.launch import load_launch

    runnable = [e.name for e in schemes.entries() if e.node == schemes.NodeRef(
        "nanopos_control", f"{e.name}_controller", f"{e.name}_controller") and e.parameter_file == f"{e.name}.yaml"]
    share = {"nanopos_bringup": CONFIG.parent}
    for launch in ("composed_loop.launch.yaml", "distributed_loop.launch.yaml"):
        document = yaml.safe_load((CONFIG.parent / "launch" / launch).read_text(encoding="utf-8"))
        (argument,) = [a["arg"] for a in document["launch"] if a.get("arg", {}).get("name") == "scheme"]
        assert argument["description"].split(" | ") == runnable, launch
        for name in runnable:
            nodes = load_launch(CONFIG.parent / "launch" / launch, {"scheme": name},
                                package_share=lambda pkg: share[pkg])
            assert str(CONFIG / f"{name}.yaml") in [f for n in nodes for f in n.parameter_files], (launch, name)


# -- nanopos loop and the run report fill alike (item 5) ----------------------------------------

def test_loop_and_the_run_report_fill_missing_law_parameters_with_the_node_defaults(tmp_path):
    from nanopos_control.tuning import get_scheme
    from nanopos_tools.analysis.designed import designed_loop
    from nanopos_tools.cli.loop import law_values
    from nanopos_tools.names import declared_specs

    document = {"/**/stage": {"ros__parameters": {"preset": "table_3_1"}},
                "/**/irc_controller": {"ros__parameters": {"tracking_gain": 5000.0}}}
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(document))
    designed, reason = designed_loop(SimpleNamespace(parameters=document, sample_rate_hz=100e3))
    assert designed is not None, reason
    values, sources, _, plant = law_values(argparse.Namespace(scheme="irc", plant=None, params=str(path), set=[]))
    assert plant == designed.preset == "table_3_1"
    assert values == designed.params  # the same numbers from the one function
    defaults = {s.name: s.default for s in declared_specs("irc_controller", {"plant_preset": "table_3_1"})}
    for name in ("feedthrough", "damping_gain"):
        assert values[name] == defaults[name]  # Table 3.3 as the node declares it
        assert designed.sources[name] == "node default" and sources[name] == "irc_controller's default on table_3_1"
    assert values["tracking_gain"] == 5000.0 and sources["tracking_gain"] == str(path)
    # what `nanopos loop` filled in before: the tuner's start, another law (so the agreement is not trivial)
    start = {t.name: t.initial for t in get_scheme("irc").space("table_3_1").tunables}
    assert start["feedthrough"] != pytest.approx(values["feedthrough"], rel=0.01)


# -- a law added in the test ---------------------------------------------------------------------

KERNEL = '''
"""A proportional law with a first-order roll-off, written by a test: u = k_p w_f/(s + w_f) (r - y)."""
import math
from dataclasses import dataclass

import control

from nanopos_control.laws.integral import ParametrisedLaw, require_positive
from nanopos_control.tuning.registry import SchemeSpace, Tunable
from nanopos_plant.models.presets import as_preset

ROLLOFF_HZ = 5000.0


@dataclass(frozen=True)
class ProportionalParams:
    proportional_gain: float  # k_p, V/m

    def validated(self):
        require_positive(self.proportional_gain, "proportional_gain", "k_p > 0")
        return self


class Proportional(ParametrisedLaw):
    measurement_channels = ("displacement",)

    def controller_lti(self):
        w, k = 2.0 * math.pi * ROLLOFF_HZ, self.params.proportional_gain
        return control.ss([[-w]], [[k * w, -k * w]], [[1.0]], [[0.0, 0.0]])


def _dc_gain(preset):
    return float(as_preset(preset).config.active_model().dc_gain())


def space(preset):
    g0 = _dc_gain(preset)
    return SchemeSpace((Tunable("proportional_gain", 0.005 / g0, 0.5 / g0, 0.05 / g0),), {})


def defaults(preset):
    return ProportionalParams(0.05 / _dc_gain(preset))  # stable: k_p G(0) = 0.2 is not (+99 rad/s)
'''

ENTRY = '''
"""The registry entry of the test law: light (dotted paths), imported through NANOPOS_SCHEME_MODULES."""
from nanopos_control import schemes

ENTRY = schemes.register(schemes.SchemeEntry(
    "p_test", "Proportional control (a test law)", "p_law:Proportional", "p_law:ProportionalParams",
    schemes.generic_node("p_test"), "none (a test law)", "0.05/G_w(0)", space="p_law:space",
    defaults="p_law:defaults", parameter_file="p_test.yaml",
    docs={"proportional_gain": ("proportional gain k_p of u = k_p (r - y)", "V/m", 0.0, 1e12)}), replace=True)
'''


@pytest.fixture
def test_law(tmp_path, monkeypatch):
    """The test law's two modules in tmp_path, registered in this process; removed afterwards."""
    (tmp_path / "p_law.py").write_text(textwrap.dedent(KERNEL))
    (tmp_path / "p_law_scheme.py").write_text(textwrap.dedent(ENTRY))
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.import_module("p_law_scheme")
    try:
        yield tmp_path
    finally:
        schemes.unregister("p_test")
        for module in ("p_law_scheme", "p_law"):
            sys.modules.pop(module, None)


def _environment(base: dict[str, str], where: Path) -> dict[str, str]:
    env = dict(base)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(where), env.get("PYTHONPATH", "")]))
    env[schemes.PLUGIN_VARIABLE] = "p_law_scheme"
    return env


def test_an_added_law_is_tuned_analysed_and_written_without_other_edits(test_law, tmp_path):
    import subprocess

    from nanopos_control.tuning import scheme_names, tune
    from nanopos_tools.analysis.designed import node_filled_parameters

    g0 = float(get_preset("table_3_1").model.dc_gain())
    assert "p_test" in scheme_names()
    result = tune("p_test", "table_3_1", method="grid", max_evaluations=20)
    assert result.measures.stable and 0.005 / g0 <= result.values["proportional_gain"] <= 0.5 / g0
    # the node's declared default (the generic node, from the entry's `defaults`) fills a missing field
    values, sources = node_filled_parameters("p_test", {}, "table_3_1", "")
    assert values == {"proportional_gain": pytest.approx(0.05 / g0, rel=1e-12)}
    assert sources == {"proportional_gain": "node default"}
    # the config writer writes its file for the generic node, the scheme chosen
    text = _writer().parameter_files()["p_test.yaml"]
    (key, body), = yaml.safe_load(text).items()
    assert key == "/**/p_test_controller"
    assert body["ros__parameters"] == {"scheme": "p_test", "proportional_gain": pytest.approx(0.05 / g0, rel=1e-12),
                                       "plant_preset": "table_3_1"}
    # the command line in a process of its own, which finds the law through the registry's plug-in variable
    env = _environment(dict(os.environ), tmp_path)

    def nanopos(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "nanopos_tools.cli.main", *args], env=env, capture_output=True,
                              text=True, timeout=300)

    params = tmp_path / "tuned.yaml"
    tuned = nanopos("tune", "p_test", "--method", "grid", "--max-evaluations", "20", "--json",
                    "--write-params", str(params))
    assert tuned.returncode == 0, tuned.stderr
    assert "/**/p_test_controller" in yaml.safe_load(params.read_text())
    shown = nanopos("loop", "p_test", "--params", str(params), "--json")
    assert shown.returncode == 0, shown.stderr
    loop, tune_doc = json.loads(shown.stdout), json.loads(tuned.stdout)
    assert set(loop["sources"].values()) == {str(params)}
    # the same law on the same plant: the same measures (the file keeps every digit of the optimum); a
    # proportional law leaves a steady-state error, so E has no bandwidth: compare the norms
    for name in ("h2_noise", "hinf_disturbance", "phase_margin_deg"):
        assert loop["measures"][name] == pytest.approx(tune_doc["measures"][name], rel=1e-9), name
    filled = json.loads(nanopos("loop", "p_test", "--json").stdout)
    assert filled["sources"] == {"proportional_gain": "p_test_controller's default on table_3_1"}
    assert "p_test" in nanopos("loop", "--help").stdout  # the choices list it


@pytest.mark.ros
def test_the_generic_controller_node_runs_an_added_law_over_dds(test_law, tmp_path, ros_session):
    ros_session.env = _environment(ros_session.env, tmp_path)
    params = tmp_path / "p_test.yaml"
    params.write_text(_writer().parameter_files()["p_test.yaml"])
    g0 = float(get_preset("table_3_1").model.dc_gain())
    stage = ros_session.start_node("nanopos_plant", "stage", "-p", "preset:=table_3_1")
    trajectory = ros_session.start_node("nanopos_plant", "trajectory")
    controller = ros_session.start_node("nanopos_control", "law_controller", "-r", "__node:=p_test_controller",
                                        "--params-file", str(params))
    assert stage.wait_for_output("lockstep running", 60), stage.output() + controller.output()

    def get(name: str) -> str | None:
        done = ros_session.nanopos("param", "get", "/p_test_controller", name)
        return done.stdout.strip() if done.returncode == 0 else None

    assert ros_session.wait_until(lambda: get("scheme") == "p_test", 60, 0.5), controller.output()
    assert float(get("proportional_gain")) == pytest.approx(0.05 / g0, rel=1e-12)
    # the law runs: its actuation frames carry u = k_p (r - y) filtered, finite and not all zero
    echo = ros_session.nanopos("topic", "echo", "/x/actuation", "--once", "--json", "--timeout", "30")
    assert echo.returncode == 0, echo.stderr
    u = json.loads(echo.stdout.strip().splitlines()[-1])["control_voltage"]
    assert u and all(math.isfinite(v) for v in u) and any(v != 0.0 for v in u)
    # and the generic node validates the added law like any other: the entry's range (docs), the kernel's
    # validated() (0 is in the range [0, 1e12] but k_p > 0), then the closed loop
    out = ros_session.nanopos("param", "set", "/p_test_controller", "proportional_gain", "-1.0")
    assert out.returncode == 1 and "out of range" in out.stderr, out.stderr
    bad = ros_session.nanopos("param", "set", "/p_test_controller", "proportional_gain", "0.0")
    assert bad.returncode == 1 and "proportional_gain must be a finite number > 0" in bad.stderr, bad.stderr
    unstable = ros_session.nanopos("param", "set", "/p_test_controller", "proportional_gain", "1e12")
    assert unstable.returncode == 1 and "unstable" in unstable.stderr, unstable.stderr
    assert float(get("proportional_gain")) == pytest.approx(0.05 / g0, rel=1e-12)  # the old value stays
    for process in (controller, trajectory, stage):
        process.signal(signal.SIGINT)
        process.process.wait(timeout=20)
    assert controller.process.returncode == 0, controller.output()
