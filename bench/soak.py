"""Soak test (issue #9): a distributed loop for `--minutes` (default 10) with the recorder on and a
live parameter change on the controller every second; afterwards no crash, no lost frame, flat memory.

    source env.sh && python bench/soak.py --minutes 2

Processes: `nanopos run nanopos_bringup loop` in distributed mode (it starts stage, trajectory and
di_controller as processes, the stage waiting for the recorder's subscription so sample 0 is
recorded) and `nanopos bag record` of /x/measurement, /x/loop_statistics, /x/stage_events and
/diagnostics. This script is a parameter client: every second it sets the DI controller's
`integral_gain`, alternating 6.68e10 (Table 3.6) and 5.0e10 V/(m s), both accepted values.
Every 10 s it samples the resident set size of each process. At the end it stops the loop and the
recorder with SIGINT, reads the bag back and checks:
- no crash: every process exited with 0 and none printed a Python traceback;
- no lost frame: the recorded /x/measurement frames start at sample 0 and are contiguous (first
  sample of each = end of the previous), none twice;
- every parameter change was accepted;
- memory flat: each process' RSS at the end is within `--rss-growth-mb` of its value after the
  first minute (start-up allocations and the first discovery are done by then). The trajectory
  node's reference topic is transient-local with a history of 1000 frames (topics.FRAME_DEPTH),
  so its RSS rises by ~3.5 MB until 1000 frames are held (~2 min at ~800 samples/s), then stays;
- no other node on the domain (cross-talk with a test run on the same ROS_DOMAIN_ID stalls the
  lockstep: the default domain 231 is outside the range the test suite uses).
It prints the figures and PASS/FAIL. The test suite does not run it.

On a machine where test runs go on at the same time, use `--udp`: `scripts/run_tests.sh` removes
the Fast DDS shared-memory segments that appeared during its run, including those of this soak's
live processes, and every inter-process delivery of the soak then stops at once (seen here: the
stage's watchdog trips, nothing more reaches the recorder).
"""
from __future__ import annotations

import argparse
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any

for _pkg in sorted((pathlib.Path(__file__).resolve().parents[1] / "src").iterdir()):
    if (_pkg / "setup.py").exists() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))

GAINS = (6.68e10, 5.0e10)  # V/(m s): Table 3.6 and a lower accepted value
SAMPLE_PERIOD_S = 10.0
EXPECTED_NODES = {"/stage", "/trajectory", "/di_controller", "/loop", "/recorder", "/soak_parameter_setter"}
TOPICS = ["/x/measurement", "/x/loop_statistics", "/x/stage_events", "/diagnostics"]


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "nanopos_tools.cli.main", *args]


def _tree(pid: int) -> dict[str, Any]:
    """name -> psutil.Process for `pid` and its descendants (node executables by their script name)."""
    import psutil

    out: dict[str, Any] = {}
    try:
        root = psutil.Process(pid)
        for proc in [root, *root.children(recursive=True)]:
            cmd = proc.cmdline()
            name = next((pathlib.Path(c).name for c in cmd[1:2] if not c.startswith("-")), proc.name())
            if "nanopos_tools.cli.main" in cmd:
                name = " ".join(cmd[cmd.index("nanopos_tools.cli.main") + 1:][:2])
            out[name] = proc
    except psutil.NoSuchProcess:
        pass
    return out


def _rss_mb(proc: Any) -> float | None:
    import psutil

    try:
        return float(proc.memory_info().rss) / 2**20
    except psutil.NoSuchProcess:
        return None


class ParameterSetter:
    """An rclpy node of its own that sets /di_controller's integral_gain (set_parameters service)."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter_client import AsyncParameterClient

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("soak_parameter_setter", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.client = AsyncParameterClient(self.node, "/di_controller")
        self.sent = self.accepted = 0
        self.rejected: list[str] = []
        self.latency_max_s = 0.0

    def ready(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.client.services_are_ready():
                return True
            self.executor.spin_once(timeout_sec=0.2)
        return False

    def set_gain(self, value: float, timeout_s: float = 10.0) -> None:
        from rclpy.parameter import Parameter

        start = time.monotonic()
        future = self.client.set_parameters([Parameter("integral_gain", value=float(value))])
        self.sent += 1
        self.executor.spin_until_future_complete(future, timeout_sec=timeout_s)
        result = future.result() if future.done() else None
        if result is None:
            self.rejected.append(f"no reply within {timeout_s} s")
            return
        self.latency_max_s = max(self.latency_max_s, time.monotonic() - start)
        for r in result.results:
            if r.successful:
                self.accepted += 1
            else:
                self.rejected.append(r.reason)

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def _stop(process: subprocess.Popen, timeout_s: float = 20.0) -> int:
    """SIGINT to the process (the loop passes it on to its children), then SIGTERM/SIGKILL to its group."""
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if process.poll() is not None:
            break
        if signum == signal.SIGINT:
            process.send_signal(signum)
        else:
            os.killpg(process.pid, signum)
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            continue
    return int(process.returncode)


def _read(log: Any) -> bytes:
    log.flush()
    with open(log.name, "rb") as f:
        return f.read()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="wall-clock length of the run (default 10)")
    parser.add_argument("--rss-growth-mb", type=float, default=5.0,
                        help="largest RSS growth of a process from minute 1 to the end (default 5 MB)")
    parser.add_argument("--domain", type=int, default=231,
                        help="ROS_DOMAIN_ID (default 231: outside the 20-229 the test suite uses)")
    parser.add_argument("--keep", action="store_true", help="keep the bag and the logs")
    parser.add_argument("--udp", action="store_true",
                        help="Fast DDS over UDPv4 only (FASTDDS_BUILTIN_TRANSPORTS): no /dev/shm segments that a "
                             "cleanup elsewhere on a shared machine could remove under the running processes")
    args = parser.parse_args()

    from nanopos_tools.bags import read_topics
    from nanopos_tools.testing import ros_environment

    env = ros_environment(args.domain, **({"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"} if args.udp else {}))
    if args.udp:
        os.environ["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"  # this process' parameter client too
    work = pathlib.Path(tempfile.mkdtemp(prefix="nanopos-soak-"))
    bag = work / "bag"
    logs = {name: open(work / f"{name}.log", "w+b") for name in ("recorder", "loop")}  # noqa: SIM115
    recorder = subprocess.Popen(_cli("bag", "record", *TOPICS, "-o", str(bag)), env=env, stdout=logs["recorder"],
                                stderr=subprocess.STDOUT, start_new_session=True)
    loop = subprocess.Popen(_cli("run", "nanopos_bringup", "loop", "--ros-args", "-p", "mode:=distributed",
                                 "-p", "nodes:=[stage, trajectory, di_controller]", "-p", "wait_for_subscriptions:=1"),
                            env=env, stdout=logs["loop"], stderr=subprocess.STDOUT, start_new_session=True)
    setter = ParameterSetter(args.domain)
    series: dict[str, list[tuple[float, float]]] = {}
    print(f"soak: {args.minutes:g} min distributed DI loop + recorder on domain {args.domain}"
          f"{' (UDPv4 only)' if args.udp else ''}; work dir {work}")
    codes: dict[str, int] = {}
    strangers: set[str] = set()  # other nodes on the domain would mean cross-talk
    try:
        if not setter.ready(180.0):
            print("FAIL: the controller's parameter services never appeared")
            return 1
        deadline = time.monotonic() + 180.0
        while b"lockstep running" not in _read(logs["loop"]) and time.monotonic() < deadline:
            time.sleep(0.5)
        t0 = time.monotonic()
        end = t0 + args.minutes * 60.0
        next_sample = t0
        i = 0
        while time.monotonic() < end:
            if loop.poll() is not None or recorder.poll() is not None:
                print("FAIL: a process stopped during the run")
                break
            setter.set_gain(GAINS[i % 2])
            i += 1
            now = time.monotonic()
            if now >= next_sample:
                procs = {**_tree(loop.pid), **_tree(recorder.pid)}
                for name, proc in procs.items():
                    rss = _rss_mb(proc)
                    if rss is not None:
                        series.setdefault(name, []).append((now - t0, rss))
                graph = {f"{ns.rstrip('/')}/{n}" for n, ns in setter.node.get_node_names_and_namespaces()}
                strangers |= graph - EXPECTED_NODES
                next_sample += SAMPLE_PERIOD_S
            setter.executor.spin_once(timeout_sec=max(0.0, t0 + i - time.monotonic()))
            while time.monotonic() < t0 + i:
                time.sleep(0.01)
    finally:
        codes["loop"] = _stop(loop)
        codes["recorder"] = _stop(recorder)
        setter.close()

    outputs = {name: (f.seek(0), f.read().decode(errors="replace"))[1] for name, f in logs.items()}
    for f in logs.values():
        f.close()
    crashes = [name for name, text in outputs.items() if "Traceback" in text]
    data = read_topics(bag, ["/x/measurement", "/x/loop_statistics"])
    meas = data["/x/measurement"]
    starts = [int(v) for v in meas.scalars["first_sample"]]
    lengths = meas.frame_lengths.tolist() if meas.frame_lengths is not None else []
    ordered = list(zip(sorted(set(starts)), lengths, strict=True))  # frame_lengths: unique frames by start
    gaps = sum(1 for (a, n), (b, _) in zip(ordered, ordered[1:], strict=False) if b != a + n)
    duplicates = len(starts) - len(set(starts))
    recorded = int(sum(lengths))
    stats = data.get("/x/loop_statistics")
    stepped = int(stats.scalars["samples"][-1]) if stats is not None and stats.count else 0
    watchdog = int(stats.scalars["watchdog_trips"][-1]) if stats is not None and stats.count else -1
    wall = args.minutes * 60.0

    print(f"\nexit codes: {codes}   tracebacks: {crashes or 'none'}   other nodes on the domain: "
          f"{sorted(strangers) or 'none'}")
    print(f"parameter changes: {setter.sent} sent, {setter.accepted} accepted, {len(setter.rejected)} rejected"
          f"{' (' + setter.rejected[0] + ')' if setter.rejected else ''}; slowest reply {setter.latency_max_s:.3f} s")
    print(f"stage: {stepped} samples stepped ({stepped / 100e3:.2f} s simulated, {stepped / wall:.0f} samples/s "
          f"wall), watchdog trips {watchdog}")
    first = ordered[0][0] if ordered else "-"
    print(f"bag: {len(starts)} measurement frames, {recorded} samples, first sample {first}, gaps {gaps}, "
          f"duplicates {duplicates}")
    print(f"\nRSS (MB) every {SAMPLE_PERIOD_S:g} s:")
    names = sorted(series)
    print("   t/s  " + "  ".join(f"{n[:22]:>22}" for n in names))
    times = sorted({round(t) for values in series.values() for t, _ in values})
    for t in times:
        row = []
        for n in names:
            match = [rss for tt, rss in series[n] if round(tt) == t]
            row.append(f"{match[0]:22.1f}" if match else " " * 22)
        print(f"{t:6d}  " + "  ".join(row))
    growth = {}
    for n, values in series.items():
        after_warmup = [rss for t, rss in values if t >= 60.0] or [values[-1][1]]
        growth[n] = values[-1][1] - after_warmup[0]
    print("growth from minute 1 to the end (MB): " + ", ".join(f"{n} {g:+.1f}" for n, g in sorted(growth.items())))

    checks = {
        "no crash": all(c == 0 for c in codes.values()) and not crashes,
        "no lost frame": bool(ordered) and ordered[0][0] == 0 and gaps == 0 and duplicates == 0,
        "every change accepted": setter.sent > 0 and setter.accepted == setter.sent,
        "memory flat": bool(growth) and all(g <= args.rss_growth_mb for g in growth.values()),
        "no watchdog trip": watchdog == 0,
        "no other node on the domain": not strangers,
    }
    for name, ok in checks.items():
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    if not all(checks.values()) or args.keep:
        print(f"logs and bag kept in {work}")
    else:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
