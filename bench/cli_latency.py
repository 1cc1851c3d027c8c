"""Wall time of the `nanopos` graph and parameter commands beside a bare rclpy script doing the same
call, in one run (issue 21 item 4).

One stage node runs in a private ROS domain (`nanopos run nanopos_plant stage`, Table 3.1 preset).
Measured, the median kept where repeated (the machine is shared and noisy):
  nanopos --help and every `nanopos COMMAND --help`, REPEATS times  (target: < 0.5 s each)
  nanopos node list | param list/get/set/describe /stage ... | topic list | topic echo --once, four ways:
    warm    through a running nanopos daemon (the usual case), REPEATS times
    bare    a bare rclpy script doing the same call, REPEATS times, interleaved with `warm`
    cold    the first command of a session: no daemon yet, the command starts it (once)
    direct  `--no-daemon`: the command's own participant waits for discovery (once)
  target: warm < 1.5 s and <= 2x bare.
The bare scripts are fresh `python -c` processes (interpreter start and `import rclpy` included, as
they are in a command): init, one node, wait until the stage (or its service, or a message) is seen,
one service call, print, shut down — the least a command line can do without a daemon. It pays the
discovery wait (a new participant learns of the stage at the stage's next announcement, up to 3 s),
so it is itself no measure of "at once": both it and the 1.5 s bound are printed and judged.

Run after `source env.sh` (or `make bench`); ~1-2 min.
"""
from __future__ import annotations

import os
import pathlib
import random
import statistics
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
REPEATS = 3
HELP_TARGET_S = 0.5
GRAPH_TARGET_S = 1.5
RATIO_TARGET = 2.0

_BARE_PRELUDE = """
import sys, time, rclpy
from rclpy.node import Node
rclpy.init()
node = Node('bare_cli_%d' % (time.time_ns() % 100000), start_parameter_services=False)
def spin_until(ready, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not ready():
        rclpy.spin_once(node, timeout_sec=0.02)
    if not ready():
        sys.exit('timed out')
"""

_BARE_SERVICE = _BARE_PRELUDE + """
from rcl_interfaces.srv import {srv}
client = node.create_client({srv}, '/stage/{service}')
spin_until(client.service_is_ready)
request = {srv}.Request()
{fill}
future = client.call_async(request)
spin_until(future.done)
print(future.result())
"""

BARE = {
    "node list": _BARE_PRELUDE + """
spin_until(lambda: 'stage' in node.get_node_names())
print('\\n'.join('/' + n for n in sorted(node.get_node_names())))
""",
    "topic list": _BARE_PRELUDE + """
spin_until(lambda: any(name == '/diagnostics' for name, _ in node.get_topic_names_and_types()))
print('\\n'.join(name for name, _ in node.get_topic_names_and_types()))
""",
    "topic echo --once": _BARE_PRELUDE + """
from diagnostic_msgs.msg import DiagnosticArray
got = []
node.create_subscription(DiagnosticArray, '/diagnostics', got.append, 10)
spin_until(lambda: bool(got))
print(got[0])
""",
    "param list": _BARE_SERVICE.format(srv="ListParameters", service="list_parameters", fill=""),
    "param get": _BARE_SERVICE.format(srv="GetParameters", service="get_parameters",
                                      fill="request.names = ['filter_cutoff_hz']"),
    "param describe": _BARE_SERVICE.format(srv="DescribeParameters", service="describe_parameters",
                                           fill="request.names = ['filter_cutoff_hz']"),
    "param set": _BARE_SERVICE.format(
        srv="SetParameters", service="set_parameters",
        fill=("from rcl_interfaces.msg import Parameter, ParameterValue, ParameterType\n"
              "request.parameters = [Parameter(name='filter_cutoff_hz', value=ParameterValue("
              "type=ParameterType.PARAMETER_DOUBLE, double_value=1110.0))]")),
}

NANOPOS = {
    "node list": ["node", "list"],
    "topic list": ["topic", "list"],
    "topic echo --once": ["topic", "echo", "/diagnostics", "--once"],
    "param list": ["param", "list", "/stage"],
    "param get": ["param", "get", "/stage", "filter_cutoff_hz"],
    "param describe": ["param", "describe", "/stage", "filter_cutoff_hz"],
    "param set": ["param", "set", "/stage", "filter_cutoff_hz", "1110.0"],
}
WAYS = ("warm", "bare", "cold", "direct")


def _environment() -> dict[str, str]:
    if not os.environ.get("NANOPOS_ENV_SOURCED"):
        raise SystemExit("source env.sh first (or run `make bench`)")
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(random.randint(120, 200))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def _stop_daemon(nanopos: list[str], env: dict[str, str]) -> None:
    done = subprocess.run(nanopos + ["daemon", "stop"], env=env, capture_output=True, text=True, timeout=60)
    if done.returncode != 0:
        raise SystemExit(f"nanopos daemon stop failed: {done.stderr.strip()}")


def _timed(command: list[str], env: dict[str, str]) -> float:
    start = time.perf_counter()
    done = subprocess.run(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          timeout=60)
    elapsed = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}): {done.stderr.strip()[-300:]}")
    return elapsed


def _subcommands(env: dict[str, str]) -> list[str]:
    sys.path[:0] = [str(p) for p in sorted((ROOT / "src").iterdir()) if (p / "setup.py").exists()]
    from nanopos_tools.cli.main import build_parser

    parser = build_parser()
    actions = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"]
    return sorted(actions[0].choices) if actions else []


def main() -> int:
    env = _environment()
    nanopos = [sys.executable, "-m", "nanopos_tools.cli.main"]
    # Byte-compiled as after a command's first run (Python writes __pycache__ unless told not to;
    # this machine's shells set PYTHONDONTWRITEBYTECODE=1, and compiling every module costs ~0.2 s a command).
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "src")], check=True,
                   stdout=subprocess.DEVNULL)
    print("bytecode: compiled once (as after a first run)", file=sys.stderr)
    stage = subprocess.Popen(nanopos + ["run", "nanopos_plant", "stage"], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    failures = 0
    try:
        time.sleep(1.0)
        _timed([sys.executable, "-c", BARE["node list"]], env)  # the stage is up and discoverable
        helps: list[tuple[str, float]] = []
        for argv in [[]] + [[name] for name in _subcommands(env)]:
            times = [_timed(nanopos + argv + ["--help"], env) for _ in range(REPEATS)]
            helps.append((" ".join(["nanopos", *argv, "--help"]), statistics.median(times)))
            print(f"measured {helps[-1][0]}: {helps[-1][1]:.2f} s", file=sys.stderr, flush=True)
        rows: list[tuple[str, dict[str, float]]] = []
        for name in NANOPOS:
            _stop_daemon(nanopos, env)
            seconds = {"cold": _timed(nanopos + NANOPOS[name], env),  # starts the daemon, which waits 3.5 s
                       "direct": _timed(nanopos + NANOPOS[name] + ["--no-daemon"], env)}
            warm, bare = [], []
            for _ in range(REPEATS):  # interleaved: both see the same machine load
                warm.append(_timed(nanopos + NANOPOS[name], env))
                bare.append(_timed([sys.executable, "-c", BARE[name]], env))
            seconds.update(warm=statistics.median(warm), bare=statistics.median(bare))
            rows.append(("nanopos " + " ".join(NANOPOS[name]), seconds))
            print(f"measured {rows[-1][0]}: " + ", ".join(f"{w} {seconds[w]:.2f} s" for w in WAYS),
                  file=sys.stderr, flush=True)
        print(f"{'command':52s} {'median s':>9s}  verdict")
        for label, seconds_ in helps:
            ok = seconds_ < HELP_TARGET_S
            failures += not ok
            print(f"{label:52s} {seconds_:9.2f}  {'PASS' if ok else 'FAIL'} (< {HELP_TARGET_S} s)")
        print()
        print(f"{'command':52s} " + " ".join(f"{w + ' s':>8s}" for w in WAYS) + f" {'warm/bare':>9s}  verdict (warm)")
        for label, seconds in rows:
            ratio = seconds["warm"] / seconds["bare"]
            fast, near = seconds["warm"] < GRAPH_TARGET_S, ratio <= RATIO_TARGET
            failures += not (fast and near)
            print(f"{label:52s} " + " ".join(f"{seconds[w]:8.2f}" for w in WAYS) + f" {ratio:9.2f}  "
                  f"{'PASS' if fast and near else 'FAIL'} (< {GRAPH_TARGET_S} s: {'met' if fast else 'missed'}; "
                  f"<= {RATIO_TARGET}x bare: {'met' if near else 'missed'})")
        slow_bare = sum(seconds["bare"] >= GRAPH_TARGET_S for _, seconds in rows)
        print(f"bare rclpy itself takes >= {GRAPH_TARGET_S} s in {slow_bare} of {len(rows)} calls (its discovery wait)")
        total = len(helps) + len(rows)
        load = os.getloadavg()[0]
        print(f"{total - failures}/{total} within target (load average {load:.1f} on {os.cpu_count()} CPUs)")
    finally:
        stage.terminate()
        try:
            stage.wait(10)
        except subprocess.TimeoutExpired:
            stage.kill()
        _stop_daemon(nanopos, env)
    return 0


if __name__ == "__main__":
    sys.exit(main())
