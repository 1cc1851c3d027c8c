"""What the Foxglove bridge costs the composed loop (issue 14, target: < 5 % of its throughput).

    source env.sh && python bench/foxglove_overhead.py [--phase-s 5] [--cycles 6]

One composed loop (`nanopos run nanopos_bringup loop`, DI on Table 3.1 at 100 kHz, frames of
100, as fast as possible), one bridge (`nanopos run nanopos_tools foxglove_bridge`) and one
WebSocket client run in a private ROS domain for the whole measurement, in alternating phases
of `--phase-s` seconds:

  idle:   no Foxglove client subscribed (the bridge holds no ROS subscriptions, so the loop's
          display topics have no subscriber and the loop publishes nothing for them), and
  viewed: the client subscribed to /x/loop and /x/loop_statistics, receiving everything the
          bridge sends. The bridge then subscribes to the loop's /x/display (LoopDisplay: the
          loop's `--display-rate-hz` samples per wall second, ~20 messages/s) and
          /x/display/loop_statistics (~10 Hz), not to the full-rate frame topics; what is
          measured is what that costs the loop (its selection and publication of the displayed
          samples, one subscriber-count look-up per 0.5 s) plus the bridge's share of the CPUs.

Throughput = increase of the loop's `samples` counter over the phase's wall time. The script
reads it from /x/display/loop_statistics (~10 Hz, the message's arrival time taken within 2 ms),
in idle phases too, rather than from the per-frame /x/loop_statistics (~2 500 messages/s): the
measuring process should not load the machine's second CPU, which the bridge and the viewer
share. So in idle phases the loop publishes its 10 Hz display statistics (to this script) but no
display samples. Each
viewed phase is compared with the mean of the idle phases either side (a shared machine
drifts); the script prints every phase, the ratios, their median and PASS/FAIL for overhead
< 5 %. Beside it: the loop's CPU time per sample (what serving the bridge's readers adds inside
the loop, whatever share of the CPUs it gets) and the bridge's CPU share. The loop is started
once and the bridge is never restarted while the loop runs: on this machine, Fast DDS
shared-memory delivery from a restarted publisher to a long-lived reader was seen to fail.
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
    parser.add_argument("--phase-s", type=float, default=5.0, help="wall time of each phase")
    parser.add_argument("--cycles", type=int, default=6, help="idle/viewed pairs (plus one idle phase)")
    parser.add_argument("--frame-size", type=int, default=100, help="samples per frame of the loop (all its nodes)")
    parser.add_argument("--display-rate-hz", type=float, default=200.0)
    args = parser.parse_args()
    if not os.environ.get("NANOPOS_ENV_SOURCED"):
        print("source env.sh first (the benchmark starts the installed nodes)", file=sys.stderr)
        return 2

    import rclpy

    from nanopos_msgs.msg import LoopStatistics
    from nanopos_plant.nodes import topics
    from nanopos_plant.nodes.lockstep import LockstepCallbackGroup
    from nanopos_tools.foxglove.client import FoxgloveClient
    from nanopos_tools.testing import RosTestSession

    session = RosTestSession()
    os.environ["ROS_DOMAIN_ID"] = str(session.domain_id)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    rclpy.init()
    node = rclpy.create_node("foxglove_overhead_bench")
    # The loop's 10 Hz display statistics, not its per-frame /x/loop_statistics (see the module
    # docstring); taken when the counter is read — no callback, no executor, no thread.
    statistics_reader = node.create_subscription(
        LoopStatistics, topics.axis_topic("x", topics.DISPLAY_STATISTICS), lambda _msg: None,
        topics.display_qos(), callback_group=LockstepCallbackGroup())

    def latest_samples() -> int | None:
        got = statistics_reader.handle.take_message(LoopStatistics, False)
        return None if got is None else int(got[0].samples)
    try:
        loop = session.start_node("nanopos_bringup", "loop", "-p", "real_time_factor:=0.0",
                                  "-p", f"frame_size:={args.frame_size}",
                                  "-p", f"display_rate_hz:={args.display_rate_hz}")
        bridge = session.start_node("nanopos_tools", "foxglove_bridge", "-p", "port:=0",
                                    "-p", f"display_rate_hz:={args.display_rate_hz}")
        if not bridge.wait_for_output("listening on ws://", 60) or not loop.wait_for_output("loop running", 90):
            print(bridge.output(), loop.output(), file=sys.stderr)
            return 1
        match = re.search(r"ws://127\.0\.0\.1:(\d+)", bridge.output())
        assert match is not None

        def samples_now() -> tuple[float, int, float]:
            """(arrival time of the next statistics message, the loop's samples counter, its CPU seconds)."""
            while latest_samples() is not None:  # drop the ones kept from before
                pass
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                time.sleep(0.002)
                samples = latest_samples()
                if samples is not None:
                    return time.monotonic(), samples, group_cpu_s(loop.process.pid)
            raise RuntimeError(f"/x/loop_statistics stopped (loop alive: {loop.alive()})")

        with FoxgloveClient(f"ws://127.0.0.1:{match.group(1)}", timeout_s=30.0, keep_payloads=False) as client:
            client.wait_for(lambda: client.channel_by_topic("/x/loop") is not None
                            and client.channel_by_topic("/x/loop_statistics") is not None, 30, "channels")
            wanted = [client.channel_by_topic(t)["id"] for t in ("/x/loop", "/x/loop_statistics")]  # type: ignore[index]
            samples_now()
            client.drain(2.0)  # past the loop's first frames (numba cache load)
            print(f"loop: DI on table_3_1, fs 100 kHz, frame_size {args.frame_size}, as fast as possible; loop and "
                  f"bridge display_rate_hz {args.display_rate_hz:g}; phases of {args.phase_s:g} s")
            print(f"load average at the start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
            print("phase   state    loop samples/s   Foxglove msgs   loop CPU us/sample   bridge CPU %")
            rates: list[float] = []
            cpu_per_sample: list[float] = []
            for i in range(2 * args.cycles + 1):
                viewed = i % 2 == 1
                subscriptions = [client.subscribe(cid) for cid in wanted] if viewed else []
                client.drain(1.0)  # the bridge creates (or drops) its ROS subscriptions; discovery
                count0, bridge0 = client.message_count, group_cpu_s(bridge.process.pid)
                try:
                    t0, k0, cpu0 = samples_now()
                    client.drain(args.phase_s)
                    t1, k1, cpu1 = samples_now()
                except RuntimeError as error:  # Fast DDS stopped delivering: keep the phases measured so far
                    print(f"{i + 1:5d}   stopped: {error}")
                    break
                received = client.message_count - count0
                bridge_share = 100 * (group_cpu_s(bridge.process.pid) - bridge0) / (t1 - t0)
                for sub in subscriptions:
                    client.unsubscribe(sub)
                rates.append((k1 - k0) / (t1 - t0))
                cpu_per_sample.append(1e6 * (cpu1 - cpu0) / max(1, k1 - k0))
                state = "viewed" if viewed else "idle"
                print(f"{i + 1:5d}   {state:7s} {rates[-1]:15,.0f}   {received:13d}   {cpu_per_sample[-1]:18.2f}"
                      f"   {bridge_share:12.1f}", flush=True)
        if len(rates) < 3:
            print("FAIL  fewer than three phases measured")
            return 1
        pairs = range(1, len(rates) - 1, 2)
        ratios = [rates[i] / (0.5 * (rates[i - 1] + rates[i + 1])) for i in pairs]
        cpu_ratios = [cpu_per_sample[i] / (0.5 * (cpu_per_sample[i - 1] + cpu_per_sample[i + 1])) for i in pairs]
        median = statistics.median(ratios)
        print("viewed / mean of the idle phases either side: " + ", ".join(f"{r:.3f}" for r in ratios))
        print(f"median ratio {median:.3f}: the bridge, viewed, costs the loop {100 * (1 - median):.1f} % "
              "of its samples/s")
        print(f"loop CPU time per sample, viewed / idle: {', '.join(f'{r:.3f}' for r in cpu_ratios)} "
              f"(median {statistics.median(cpu_ratios):.3f})")
        print(f"load average at the end: {os.getloadavg()[0]:.1f}")
        verdict = "PASS" if 1 - median < TARGET else "FAIL"
        print(f"{verdict}  bridge viewed costs the composed loop < {100 * TARGET:.0f} % of its samples/s "
              f"({100 * (1 - median):.1f} %)")
        return 0 if verdict == "PASS" else 1
    finally:
        node.destroy_node()
        rclpy.shutdown()
        session.close()


if __name__ == "__main__":
    sys.exit(main())
