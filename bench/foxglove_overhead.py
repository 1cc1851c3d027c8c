"""What the Foxglove bridge costs the composed loop (issue 14, target: < 5 % of its throughput).

    source env.sh && python bench/foxglove_overhead.py [--duration-s 10] [--pairs 3]

One bridge (`nanopos run nanopos_tools foxglove_bridge`) and one WebSocket client run for the
whole benchmark in a private ROS domain. The composed loop (`nanopos run nanopos_bringup loop`,
DI on Table 3.1 at 100 kHz, frames of 100, as fast as possible, `duration_s` of simulated time)
is run 2 * pairs + 1 times, alternately

  idle:   no Foxglove client subscribed (the bridge holds no ROS subscriptions), and
  viewed: the client subscribed to /x/loop and /x/loop_statistics before the loop starts,
          receiving everything the bridge sends while the loop runs.

The throughput of a run is read from the loop's own log: samples stepped / wall time between
"composed loop running" and "duration … reached" (ROS log stamps), so nothing but the bridge
listens to the loop. Each viewed run is compared with the mean of the idle runs either side (a
shared machine drifts); the script prints every run, the ratios, their median and PASS/FAIL for
overhead < 5 %. Beside it, per run: the loop's CPU time per sample while stepping (what serving
the bridge's readers adds inside the loop, independent of how a shared machine hands out its
CPUs) and the bridge's CPU share (what it takes from other processes on a full machine).
"""
from __future__ import annotations

import argparse
import os
import re
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for package in sorted((ROOT / "src").iterdir()):
    if (package / "setup.py").exists() and str(package) not in sys.path:
        sys.path.insert(0, str(package))

TARGET = 0.05  # issue 14: the bridge may cost the loop less than 5 % of its samples/s
_TICKS = os.sysconf("SC_CLK_TCK")
_RUNNING = re.compile(r"\[(\d+\.\d+)\] \[loop\]: composed loop running")
_REACHED = re.compile(r"\[(\d+\.\d+)\] \[loop\]: duration \S+ s reached at sample (\d+)")


def group_cpu_s(pgid: int) -> float:
    """CPU seconds (user + system) used so far by the live processes of process group `pgid`."""
    total = 0
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid:  # fields after the name: state ppid pgrp ... utime(11) stime(12)
            total += int(fields[11]) + int(fields[12])
    return total / _TICKS


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=10.0, help="simulated time of each loop run")
    parser.add_argument("--pairs", type=int, default=3, help="idle/viewed pairs (plus one idle run)")
    parser.add_argument("--frame-size", type=int, default=100, help="samples per frame of the loop (all its nodes)")
    parser.add_argument("--display-rate-hz", type=float, default=200.0)
    parser.add_argument("--bridge-transport", default="",
                        help="FASTDDS_BUILTIN_TRANSPORTS of the bridge process only (e.g. UDPv4; default: Fast DDS')")
    parser.add_argument("--timeout-s", type=float, default=120.0, help="longest wall time of one loop run")
    args = parser.parse_args()
    if not os.environ.get("NANOPOS_ENV_SOURCED"):
        print("source env.sh first (the benchmark starts the installed nodes)", file=sys.stderr)
        return 2

    from nanopos_tools.foxglove.client import FoxgloveClient
    from nanopos_tools.testing import RosProcess, RosTestSession

    session = RosTestSession()
    try:
        bridge_env = dict(session.env)
        if args.bridge_transport:
            bridge_env["FASTDDS_BUILTIN_TRANSPORTS"] = args.bridge_transport
        bridge = RosProcess([sys.executable, "-m", "nanopos_tools.cli.main", "run", "nanopos_tools", "foxglove_bridge",
                             "--ros-args", "-p", "port:=0", "-p", f"display_rate_hz:={args.display_rate_hz}"],
                            bridge_env, "foxglove_bridge")
        session.processes.append(bridge)
        if not bridge.wait_for_output("listening on ws://", 60):
            print(bridge.output(), file=sys.stderr)
            return 1
        match = re.search(r"ws://127\.0\.0\.1:(\d+)", bridge.output())
        assert match is not None
        print(f"loop: DI on table_3_1, fs 100 kHz, frame_size {args.frame_size}, as fast as possible, "
              f"{args.duration_s:g} s "
              f"simulated per run; bridge display_rate_hz {args.display_rate_hz:g}")
        print(f"load average at the start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
        print("run   state    loop samples/s   wall s   Foxglove msgs   loop CPU us/sample   bridge CPU %")
        runs: list[tuple[str, float]] = []
        cpu_per_sample: list[float] = []
        with FoxgloveClient(f"ws://127.0.0.1:{match.group(1)}", timeout_s=30.0, keep_payloads=False) as client:
            subscriptions: list[int] = []
            for i in range(2 * args.pairs + 1):
                viewed = i % 2 == 1
                if viewed:  # the channels were advertised during the first (idle) run
                    wanted = [client.channel_by_topic(t) for t in ("/x/loop", "/x/loop_statistics")]
                    if any(c is None for c in wanted):
                        topics = sorted(c["topic"] for c in client.channels.values())
                        print(f"the bridge did not advertise /x/loop and /x/loop_statistics: {topics}")
                        return 1
                    subscriptions = [client.subscribe(c["id"]) for c in wanted if c is not None]
                client.drain(0.5)  # the bridge creates (or drops) its ROS subscriptions
                count0, bridge_cpu0 = client.message_count, group_cpu_s(bridge.process.pid)
                loop = session.start_node("nanopos_bringup", "loop", "-p", "real_time_factor:=0.0",
                                          "-p", f"duration_s:={args.duration_s}",
                                          "-p", f"frame_size:={args.frame_size}")
                deadline = time.monotonic() + args.timeout_s
                loop_cpu = 0.0
                cpu_at_start = None  # the loop's CPU time when it starts stepping (after imports, numba load)
                while loop.alive() and time.monotonic() < deadline:
                    loop_cpu = max(loop_cpu, group_cpu_s(loop.process.pid))
                    if cpu_at_start is None and "composed loop running" in loop.output():
                        cpu_at_start = loop_cpu
                    client.drain(0.1)
                output = loop.output()
                code = loop.stop()
                running, reached = _RUNNING.search(output), _REACHED.search(output)
                state = "viewed" if viewed else "idle"
                if code != 0 or running is None or reached is None:
                    print(f"{i + 1:3d}   {state:7s} run failed (exit {code}):\n{output[-1500:]}")
                    return 1
                wall = float(reached.group(1)) - float(running.group(1))
                rate = int(reached.group(2)) / wall
                runs.append((state, rate))
                cpu_us = 1e6 * (loop_cpu - (cpu_at_start or 0.0)) / int(reached.group(2))
                cpu_per_sample.append(cpu_us)
                bridge_share = 100 * (group_cpu_s(bridge.process.pid) - bridge_cpu0) / wall
                print(f"{i + 1:3d}   {state:7s} {rate:15,.0f}   {wall:6.2f}   {client.message_count - count0:13d}"
                      f"   {cpu_us:14.2f}   {bridge_share:12.1f}", flush=True)
                for sub in subscriptions:
                    client.unsubscribe(sub)
                subscriptions = []
        ratios = [runs[i][1] / (0.5 * (runs[i - 1][1] + runs[i + 1][1])) for i in range(1, len(runs) - 1, 2)]
        median = statistics.median(ratios)
        print("viewed / mean of the idle runs either side: " + ", ".join(f"{r:.3f}" for r in ratios))
        print(f"median ratio {median:.3f}: the bridge, viewed, costs the loop {100 * (1 - median):.1f} % "
              "of its samples/s")
        cpu_ratios = [cpu_per_sample[i] / (0.5 * (cpu_per_sample[i - 1] + cpu_per_sample[i + 1]))
                      for i in range(1, len(runs) - 1, 2)]
        print(f"loop CPU time per sample, viewed / idle either side: {', '.join(f'{r:.3f}' for r in cpu_ratios)} "
              f"(median {statistics.median(cpu_ratios):.3f}: the work the bridge's readers add inside the loop, "
              "whatever share of the CPUs the loop gets)")
        print(f"load average at the end: {os.getloadavg()[0]:.1f}")
        verdict = "PASS" if 1 - median < TARGET else "FAIL"
        print(f"{verdict}  bridge viewed costs the composed loop < {100 * TARGET:.0f} % of its samples/s "
              f"({100 * (1 - median):.1f} %)")
        return 0 if verdict == "PASS" else 1
    finally:
        session.close()


if __name__ == "__main__":
    sys.exit(main())
