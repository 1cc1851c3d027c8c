"""Parameters round-trip (issue 20 item 8): for every node, `nanopos param dump` -> restart with
`--params-file` (rcl's parser) -> dump again gives the same file; `nanopos param load` of the dump
sets the same values back (read over the parameter services); rclpy's own loader
(`rclpy.parameter.parameter_dict_from_yaml_file`, which `ros2 param load` uses) reads the dumped
file to the same typed values, but for its two known limits, checked as such: it re-parses
str(value), so a double array with an element Python prints without a dot (1e-06) and a string
that reads as a boolean or a number come back as strings (upstream: ros2/rclpy#1672 and
ros2/ros2cli#834, both open; `_rclpy_limit`).

The first loop runs with `-p axis:=y` (rcl reads an unquoted y as the boolean true) and a few
values that need care in YAML: 1e-09 (written 1.0e-09 as a block scalar), a choice string.

Every node executable is covered: the composed Table 3.1 loop (stage, trajectory, di_controller,
identifier, loop), the Table 2.1 loop (hysteresis and creep compensators), and in one case
(`every_other_node`, to keep the suite short) a composed loop with the other Table 3.1 laws side by
side (iff, irc, ppf, psd, integral, mrc, feedforward, PI²: their outputs add up, but each node keeps
its own parameters) started together with the distributed pi_controller, rc_controller,
mrac_controller, the player, the recorder and the Foxglove bridge. The distributed controllers run on
axis y with a stage_node that does not exist: they wait for it (serving their parameter services)
and push no requirements onto the loop's stage. Awkward values there: a tiny double Python prints
without a dot (feedforward linear_gain 4e-08, MRAC alpha0 1e-05), a choice string (RC
delay_filter thiran, read-only: only a restart can carry it), an integer (MRAC
controller_update_samples 20), a string array (the player's topics), y for axis.
"""
from __future__ import annotations

import functools
import shutil
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

rclpy = pytest.importorskip("rclpy", reason="needs the ROS environment: source env.sh")

from rclpy.parameter import parameter_dict_from_yaml_file, parameter_value_to_python  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent / "support"))
from param_probe import Prober  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@dataclass(frozen=True)
class Proc:
    """One process of a case: `nanopos run PACKAGE EXECUTABLE --ros-args ARGUMENTS` ({tmp}: the test's
    tmp_path), the nodes in it whose parameters go round, and the log line that says it is up."""

    package: str
    executable: str
    arguments: tuple[str, ...]
    nodes: tuple[str, ...]
    ready: str


def _loop(nodes: list[str], dumped: list[str], *arguments: str) -> Proc:
    return Proc("nanopos_bringup", "loop", ("-p", f"nodes:=[{', '.join(nodes)}]", *arguments), (*dumped, "loop"),
                "composed loop running")


def _alone(package: str, executable: str, *arguments: str, ready: str = "") -> Proc:
    return Proc(package, executable, arguments, (executable,), ready or f"{executable} ready:")


# the controllers share ControllerNode's parameter machinery: DI stands for the Table 3.1 laws here
# (test_every_parameter sets every one of theirs); each CLI call costs a discovery on this machine
TABLE_3_1 = ["stage", "trajectory", "di_controller", "identifier"]
OTHER_TABLE_3_1_LAWS = ["iff_controller", "irc_controller", "ppf_controller", "psd_controller",
                        "integral_controller", "mrc_controller", "feedforward_controller", "pi2_controller"]
# The loops are paced slowly (real_time_factor 0.02: 10-20 frames/s) so that they leave the CPU to the
# CLI calls, which are what takes the time here; the loop answers services while it waits.
# distributed controllers beside the loop: their own axis and a stage that is not there (see above)
APART = ("-p", "axis:=y", "-p", "stage_node:=/no_stage_here")
CASES: dict[str, tuple[list[Proc], list[tuple[str, str, str]]]] = {
    # name: (processes, non-default values set with `nanopos param set` before the dump)
    "table_3_1_axis_y": ([_loop(TABLE_3_1, TABLE_3_1, "-p", "axis:=y", "-p", "real_time_factor:=0.02")],
                         [("/stage", "sensor_noise_density", "1e-9"), ("/trajectory", "trajectory", "sinusoid"),
                          ("/trajectory", "amplitude_m", "2e-6")]),
    "table_2_1": ([_loop(["stage", "trajectory", "hysteresis_compensator", "creep_compensator"],
                         ["stage", "trajectory", "hysteresis_compensator", "creep_compensator"],
                         "-p", "stage:preset:=table_2_1", "-p", "sample_rate_hz:=50000.0",
                         "-p", "real_time_factor:=0.02")], []),
    "every_other_node": ([
        _loop(["stage", "trajectory", *OTHER_TABLE_3_1_LAWS], OTHER_TABLE_3_1_LAWS, "-p", "real_time_factor:=0.02",
              "-p", "feedforward_controller:linear_gain:=4.0e-08"),
        _alone("nanopos_control", "pi_controller", *APART),
        _alone("nanopos_control", "rc_controller", *APART, "-p", "delay_filter:=thiran"),
        # the generic node with a scheme other than its default: `scheme` (read-only) must round-trip too
        _alone("nanopos_control", "law_controller", *APART, "-p", "scheme:=ppf"),
        _alone("nanopos_ident", "mrac_controller", *APART, "-p", "alpha0:=1.0e-05",
               "-p", "controller_update_samples:=20"),
        # start_delay_s: it waits (serving its parameters) instead of playing the bag and exiting
        _alone("nanopos_tools", "player", "-p", "bag:={tmp}/play", "-p", "start_delay_s:=600.0",
               "-p", "topics:=[/x/measurement, /x/reference]", "-p", "rate:=0.5", ready="playing "),
        _alone("nanopos_tools", "recorder", "-p", "topics:=[/x/nothing]", "-p", "output:={tmp}/bag",
               ready="recording to"),
        _alone("nanopos_tools", "foxglove_bridge", "-p", "port:=0", ready="foxglove bridge listening"),
    ], []),
}


def _arguments(proc: Proc, tmp_path: Path) -> list[str]:
    return [a.replace("{tmp}", str(tmp_path)) for a in proc.arguments]


def _start(ros_session, procs: list[Proc], tmp_path: Path, *files: Path) -> list[Any]:
    """Start the processes together (with their argument lists, or each with its --params-file alone)
    and wait until every one is up."""
    started = [ros_session.start_node(p.package, p.executable,
                                      *(["--params-file", str(files[i])] if files else _arguments(p, tmp_path)))
               for i, p in enumerate(procs)]
    for proc, process in zip(procs, started, strict=True):
        # several Python processes importing rclpy and building their laws at once on 2 loaded cores
        assert process.wait_for_output(proc.ready, 240), process.output()
    return started


def _parallel(calls: list[Any]) -> list[Any]:
    with ThreadPoolExecutor(max_workers=6) as pool:
        return list(pool.map(lambda call: call(), calls))


# What a CLI call may meet on this loaded machine that is no fault of the node: discovery not done
# yet, or the reply lost because the server had not matched the caller's reply reader yet (the
# node logs "failed to send response (timeout)", rmw_fastrtps): such a call is made again, twice at most.
TRANSIENT = ("no answer from the node's", "not found (running nodes", "does not serve the parameter services")


def _cli(ros_session, *args: str) -> Any:
    """`nanopos ARGS` (a dump or load: the same call again does the same), made again on TRANSIENT."""
    for _attempt in range(3):
        result = ros_session.nanopos(*args, "--timeout", "60", timeout_s=120)
        if result.returncode == 0 or not any(t in result.stderr for t in TRANSIENT):
            break
    return result


def _dump(ros_session, nodes: list[str], directory: Path, processes: list[Any]) -> dict[str, str]:
    def one(node: str) -> Any:
        path = directory / f"{node}.yaml"

        def call() -> str:
            result = _cli(ros_session, "param", "dump", f"/{node}", "-o", str(path))
            assert result.returncode == 0, (f"dump /{node}: {result.stderr}\nalive: {[p.alive() for p in processes]}\n"
                                            + "\n".join(p.output()[-2000:] for p in processes))
            return path.read_text()
        return call
    return dict(zip(nodes, _parallel([one(n) for n in nodes]), strict=True))


def _typed_values(prober: Any, nodes: list[str]) -> dict[str, dict[str, Any]]:
    """Every parameter's value as the node has it (typed, over the parameter services)."""
    out = {}
    for node in nodes:
        client = prober.client(f"/{node}")
        # reads, so asked again when a reply is lost (see Prober.call_again_if_lost)
        names = sorted(prober.call_again_if_lost(client.list_parameters).result.names)
        values = prober.call_again_if_lost(functools.partial(client.get_parameters, names)).values
        out[node] = {n: _plain(parameter_value_to_python(v)) for n, v in zip(names, values, strict=True)}
    return out


def _plain(value: Any) -> Any:
    return value if isinstance(value, (bool, int, float, str)) else list(value)


def _rclpy_limit(value: Any) -> bool:
    """Values rclpy's loader cannot read back (it parses str(value) again as YAML): upstream
    ros2/rclpy#1672 and ros2/ros2cli#834 (open); the test checks the limit is still there."""
    if isinstance(value, list):
        return any(isinstance(v, float) and "." not in str(v) for v in value) or any(
            isinstance(v, str) and not isinstance(yaml.safe_load(repr(v)), str) for v in value)
    return isinstance(value, str) and value != "" and not isinstance(yaml.safe_load(value), str)


def _check_awkward_values(case: str, first: dict[str, str], typed: dict[str, dict[str, Any]]) -> None:
    """The values that need care in YAML are in the first dump as the writer means them, and in force."""
    if case == "table_3_1_axis_y":
        assert 'axis: "y"' in first["stage"] and typed["stage"]["axis"] == "y"
        assert "sensor_noise_density: >-\n      1.0e-09" in first["stage"]
    if case == "every_other_node":
        assert "linear_gain: >-\n      4.0e-08" in first["feedforward_controller"]
        assert typed["feedforward_controller"]["linear_gain"] == 4e-08
        assert "alpha0: >-\n      1.0e-05" in first["mrac_controller"]
        assert typed["mrac_controller"]["alpha0"] == 1e-05
        assert "controller_update_samples: 20\n" in first["mrac_controller"]
        assert typed["mrac_controller"]["controller_update_samples"] == 20
        assert 'delay_filter: "thiran"' in first["rc_controller"] and typed["rc_controller"]["delay_filter"] == "thiran"
        for node in ("pi_controller", "rc_controller", "mrac_controller"):
            assert 'axis: "y"' in first[node] and typed[node]["axis"] == "y", node
        assert 'topics: ["/x/measurement", "/x/reference"]' in first["player"]
        assert typed["player"]["rate"] == 0.5


# the case of 15 nodes: ~45 CLI calls six at a time, 7 processes started twice; minutes under load
@pytest.mark.timeout(1200)
@pytest.mark.parametrize("case", list(CASES))
def test_dump_restart_dump_load_and_rclpy_loader_give_the_same_values(ros_session, tmp_path, case):
    procs, changes = CASES[case]
    nodes = [n for p in procs for n in p.nodes]
    if any(p.executable == "player" for p in procs):
        from nanopos_tools.bags.synthetic import write_synthetic_bag

        write_synthetic_bag(tmp_path / "play", 0.1)
    processes = _start(ros_session, procs, tmp_path)
    for node, name, value in changes:
        result = _cli(ros_session, "param", "set", node, name, value)  # the same value again: harmless
        assert result.returncode == 0, f"set {node} {name} {value}: {result.stderr}"
    first = _dump(ros_session, nodes, tmp_path, processes)
    prober = Prober(ros_session.domain_id)
    try:
        typed = _typed_values(prober, nodes)
    finally:
        prober.close()
    _check_awkward_values(case, first, typed)

    # rclpy's own loader reads each file to the same typed values (but for its known limits)
    for node in nodes:
        loaded = parameter_dict_from_yaml_file(str(tmp_path / f"{node}.yaml"), target_nodes=[f"/{node}"])
        assert set(loaded) == set(typed[node]), node
        for name, message in loaded.items():
            got, want = _plain(parameter_value_to_python(message.value)), typed[node][name]
            if _rclpy_limit(want):
                assert got != want or type(got) is not type(want), f"{node}.{name}: rclpy's limit is gone?"
                continue
            assert type(got) is type(want) and got == want, f"{node}.{name}: rclpy read {got!r}, node has {want!r}"

    # restart from the dumped files alone (no -p): rcl's parser must give every type back
    files = []
    for index, proc in enumerate(procs):
        files.append(tmp_path / f"process{index}.yaml")
        files[-1].write_text("".join(first[n] for n in proc.nodes))
    # each node ends within 2 s of a SIGINT on its own (test_sigint); seven stopping at once at load
    # ~15 took one (rc_controller) past 5 s + 5 s once: this test is about parameters, so more time
    codes = _parallel([lambda p=process: p.stop(timeout_s=15.0) for process in processes])
    assert codes == [0] * len(processes), [p.output()[-3000:] for p in processes]
    shutil.rmtree(tmp_path / "bag", ignore_errors=True)  # the recorder's: it makes a new one
    again = _start(ros_session, procs, tmp_path, *files)
    (tmp_path / "second").mkdir()
    second = _dump(ros_session, nodes, tmp_path / "second", again)
    for node in nodes:
        assert second[node] == first[node], f"{node}: the dump after the restart differs"

    # nanopos param load of the dump: change a value, load, and the dump is the first one again
    probe = next(((n, name) for n in nodes for name, v in typed[n].items()
                  if isinstance(v, float) and name in ("amplitude_m", "display_rate_hz", "discovery_period_s",
                                                       "stuck_window_s", "rate")), None)
    if probe is not None:
        node, name = probe
        result = _cli(ros_session, "param", "set", f"/{node}", name, repr(typed[node][name] * 0.5))
        assert result.returncode == 0, f"set /{node} {name}: {result.stderr}"
    results = _parallel([
        (lambda n=n: _cli(ros_session, "param", "load", f"/{n}", str(tmp_path / f"{n}.yaml"))) for n in nodes])
    for node, result in zip(nodes, results, strict=True):
        assert result.returncode == 0 and "Set " in result.stdout, f"{node}: {result.stdout}{result.stderr}"
    prober = Prober(ros_session.domain_id)
    try:
        after_load = _typed_values(prober, nodes)
    finally:
        prober.close()
    for node in nodes:
        assert after_load[node] == typed[node], f"{node}: the values after param load differ"
    for process in again:
        assert process.alive(), process.output()


def test_every_node_executable_is_in_a_case():
    """A node executable added later needs a case here (or a place in one): the item says every node."""
    root = Path(__file__).resolve().parents[1] / "install"
    executables = {exe.name for exe in root.glob("nanopos_*/lib/nanopos_*/*")
                   if exe.is_file() and exe.name != "nanopos"}
    assert len(executables) > 20, f"no install/ here? found {sorted(executables)}"
    # a node counts when its parameters are dumped and loaded in some case (not merely started)
    covered = {n for procs, _ in CASES.values() for p in procs for n in p.nodes}
    assert executables <= covered, f"not round-tripped: {sorted(executables - covered)}"
