"""Distributed lockstep samples per second beside a bare rclpy ping-pong, in one run (issue #10 item 2).

The lockstep: the real nodes as processes in a private ROS domain,
    nanopos run nanopos_plant stage --ros-args -p duration_s:=D   (Table 3.1 stage, 100 kHz)
    nanopos run nanopos_plant trajectory                          (the reference frames)
    nanopos run nanopos_control di_controller                     (DI, Table 3.6)
one sample per round trip: the stage publishes y_k as a 1-sample StageMeasurementFrame on
/x/lockstep/measurement and waits for u_k as a 1-sample ActuationFrame on /x/lockstep/actuation.
The rate is taken from /x/loop_statistics (its `samples` counter against the arrival time, over
the messages after the first ones, so discovery and start-up are left out), and, as a cross-check,
from the stage's log: samples between its `lockstep running` and `duration ... reached` lines.

The baselines: two bare rclpy processes (this script with --ping / --pong) exchanging the same
messages (the same 1-sample StageMeasurementFrame one way and 1-sample ActuationFrame back, built
by the same helpers), with the lockstep QoS of nanopos_plant.nodes.topics, as fast as they can:
what the transport and rclpy allow one sample per round trip. Three ways of waiting, each a
ping-pong of its own:
  executor  rclpy's SingleThreadedExecutor, spin_once per message (the usual rclpy program);
  events    rclpy.experimental.EventsExecutor, spin_once per message;
  lean      nanopos_plant.nodes.lockstep.LockstepWait: rcl's wait set on the one subscription, the
            message taken and handed to the callback — what the nodes use per sample.
Target: lockstep >= 70 % of the fastest of the three (the strictest comparison).

All are measured REPEATS times, interleaved (the machine is shared); the best of each is
compared. Run after `source env.sh` (or the script re-executes itself under it); ~2-3 min.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import re
import subprocess
import sys
import threading
import time
from typing import Any

ROOT = pathlib.Path(__file__).resolve().parents[1]
for _pkg in sorted((ROOT / "src").iterdir()):
    if (_pkg / "setup.py").exists() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))

REPEATS = 3
PING_SECONDS = 5.0  # wall time of one ping-pong measurement
WAITS = ("executor", "events", "lean")  # how a bare ping-pong process waits (see the docstring)
LOCKSTEP_DURATION_S = 0.1  # simulated seconds of one lockstep run (10 000 samples at 100 kHz)
TARGET = 0.70
DISCOVERY_S = 4.0  # wait after the stage and trajectory are up, before the controller starts
STALL_S = 3.0  # a round trip this long is a stall (the stage's watchdog default is 2 s)
AXIS = "x"


# ------------------------------------------------------------------------------------------
# the bare ping-pong (child processes)
# ------------------------------------------------------------------------------------------
def _ping_topics() -> tuple[str, str]:
    return "/bench_ping/measurement", "/bench_ping/actuation"


def _waiter(node: Any, subscription: Any, wait: str) -> Any:
    """spin(timeout_s) for a bare process: the executor kind `wait`, or the nodes' LockstepWait."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor

    from nanopos_plant.nodes.lockstep import LockstepWait

    if wait == "lean":
        lean = LockstepWait(node, [subscription])
        return lean.poll
    executor = SingleThreadedExecutor() if wait == "executor" else EventsExecutor()
    executor.add_node(node)
    return lambda timeout_s: executor.spin_once(timeout_sec=timeout_s)


def run_pong(wait: str) -> int:
    """Answer every 1-sample measurement with a 1-sample actuation frame (until SIGINT/SIGTERM)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from nanopos_msgs.msg import ActuationFrame, StageMeasurementFrame
    from nanopos_plant.nodes import frames, topics

    rclpy.init()
    node = rclpy.create_node("bench_pong")
    ping, pong = _ping_topics()
    pub = node.create_publisher(ActuationFrame, pong, topics.lockstep_qos())

    last = [-1, 0]  # last sample answered, answers sent

    def on_measurement(msg: Any) -> None:
        k = int(msg.first_sample)
        last[0], last[1] = k, last[1] + 1
        u = -1e6 * float(msg.displacement[0])  # a trivial law on the sample, so it is read
        pub.publish(frames.actuation_sample_msg(k, msg.sample_rate_hz, u, 0.0, u / 20.0))

    subscription = node.create_subscription(StageMeasurementFrame, ping, on_measurement, topics.lockstep_qos())
    spin = _waiter(node, subscription, wait)
    print("pong ready", flush=True)
    try:
        while rclpy.ok():
            spin(0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(f"pong: last sample {last[0]}, {last[1]} answers", flush=True)
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


def run_ping(seconds: float, wait: str) -> int:
    """Send y_k, wait for u_k, repeat for `seconds` after a short warm-up; print the rate."""
    import rclpy

    from nanopos_msgs.msg import ActuationFrame, StageMeasurementFrame
    from nanopos_plant.models.samples import StageSample
    from nanopos_plant.nodes import frames, topics

    rclpy.init()
    node = rclpy.create_node("bench_ping")
    ping, pong = _ping_topics()
    pub = node.create_publisher(StageMeasurementFrame, ping, topics.lockstep_qos())
    inbox: dict[int, float] = {}
    subscription = node.create_subscription(
        ActuationFrame, pong, lambda m: inbox.__setitem__(int(m.first_sample), float(m.control_voltage[0])),
        topics.lockstep_qos())
    deadline = time.monotonic() + 30.0
    while node.count_subscribers(ping) < 1 or node.count_publishers(pong) < 1:
        time.sleep(0.05)
        if time.monotonic() > deadline:
            print("error: no pong process matched", file=sys.stderr)
            return 1
    spin = _waiter(node, subscription, wait)
    fs = 100e3
    k = 0
    t_start = 0.0
    k_start = 0
    warm = 200  # round trips before the clock starts (first deliveries, allocation)
    end = None
    while True:
        y = StageSample(1e-9 * (k % 100), 0.0, 0.0, 0.0, 0.1, 1e-9)
        msg = frames.measurement_sample_msg(k, fs, y)
        pub.publish(msg)
        sent = time.monotonic()
        republish = sent + 0.5
        while k not in inbox:
            spin(0.05)
            now = time.monotonic()
            if k not in inbox and now > republish:  # a sample sent before the answer path matched
                pub.publish(msg)
                republish = now + 0.5
            if now - sent > (STALL_S if k > 0 else 30.0):  # a stall (seen under load): report what ran
                elapsed = sent - t_start
                print(f"STALL no answer to sample {k} within {STALL_S:g} s", flush=True)
                if end is not None and k - k_start > 0:
                    print(f"RATE {(k - k_start) / elapsed:.1f} {k - k_start} {elapsed:.4f}", flush=True)
                return 0
        del inbox[k]
        k += 1
        if k == warm:
            t_start, k_start = time.perf_counter(), k
            end = t_start + seconds
        if end is not None and k % 50 == 0 and time.perf_counter() >= end:
            break
    elapsed = time.perf_counter() - t_start
    print(f"RATE {(k - k_start) / elapsed:.1f} {k - k_start} {elapsed:.4f}", flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


# ------------------------------------------------------------------------------------------
# the measurements (parent)
# ------------------------------------------------------------------------------------------
def _domain() -> int:
    """A domain id outside the 60-229 range the test sessions take, so runs do not meet them."""
    return 10 + os.getpid() % 50


def measure_ping_pong(session: Any, wait: str) -> tuple[float, str]:
    """(round trips per second of the bare ping-pong waiting with `wait`, note: "" or what stalled)."""
    script = str(pathlib.Path(__file__).resolve())
    pong = session.start([sys.executable, script, "--pong", "--wait", wait], name="bench_pong")
    if not pong.wait_for_output("pong ready", 30):
        raise RuntimeError("pong did not start:\n" + pong.output())
    ping = session.start([sys.executable, script, "--ping", str(PING_SECONDS), "--wait", wait], name="bench_ping")
    ping.process.wait(timeout=PING_SECONDS + 60)
    text = ping.output()
    ping.stop()
    pong.stop()
    session.processes.clear()
    found = re.search(r"RATE ([0-9.]+) (\d+) ([0-9.]+)", text)
    stall = re.search(r"STALL (.*)", text)
    note = f"stalled after {found.group(2) if found else 0} round trips: {stall.group(1)}" if stall else ""
    if found is None or int(found.group(2)) < 500:
        if stall:
            return float("nan"), note
        raise RuntimeError("ping-pong failed:\n" + text)
    return float(found.group(1)), note


class StatisticsListener:
    """(arrival time, samples) of every /x/loop_statistics message, received in a thread."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        from nanopos_msgs.msg import LoopStatistics
        from nanopos_plant.nodes import topics

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("bench_statistics", context=self.context)
        self.points: list[tuple[float, int]] = []
        self.topic = topics.axis_topic(AXIS, topics.LOOP_STATISTICS)
        self.node.create_subscription(
            LoopStatistics, self.topic,
            lambda m: self.points.append((time.perf_counter(), int(m.samples))), topics.statistics_qos())
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop:
            self.executor.spin_once(timeout_sec=0.05)

    def rate(self, skip: int = 3) -> tuple[float, int]:
        """(samples per second from the `skip`-th to the last message, leaving out the gaps longer
        than STALL_S / 2 between two messages — a stall, which the stage's log reports — , gaps)."""
        pts = self.points[skip:]
        samples = seconds = 0.0
        gaps = 0
        for (t0, k0), (t1, k1) in zip(pts, pts[1:], strict=False):
            if t1 - t0 > STALL_S / 2:
                gaps += 1
                continue
            samples += k1 - k0
            seconds += t1 - t0
        return (samples / seconds if seconds > 0 else float("nan")), gaps

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=5)
        self.node.destroy_node()
        self.context.shutdown()


def _log_time(line: str) -> float:
    found = re.search(r"\[(\d+\.\d+)\]", line)
    return float(found.group(1)) if found else float("nan")


def measure_lockstep(session: Any) -> tuple[float, float, int, str]:
    """(samples/s from loop_statistics, samples/s from the stage's log lines, samples, note: "" or
    the stalls seen)."""
    listener = StatisticsListener(session.domain_id)
    try:
        stage = session.start_node("nanopos_plant", "stage", "-p", f"duration_s:={LOCKSTEP_DURATION_S}")
        trajectory = session.start_node("nanopos_plant", "trajectory")
        # the stage starts the lockstep as soon as a controller is there; start it only once the
        # stage and the trajectory are up and have had DISCOVERY_S to find each other (a trajectory
        # that misses the first /clock messages stalls the loop at its lead, see bench/README.md)
        if not (stage.wait_for_output("waiting for controllers", 90)
                and trajectory.wait_for_output("trajectory ready", 90)):
            raise RuntimeError("the stage and trajectory did not come up:\n" + stage.output() + trajectory.output())
        time.sleep(DISCOVERY_S)
        session.start_node("nanopos_control", "di_controller")
        if not stage.wait_for_output("reached at sample", 180):
            raise RuntimeError("the lockstep did not finish:\n" + "\n".join(
                f"--- {p.name}\n{p.output()}" for p in session.processes))
        stage.process.wait(timeout=30)
        text = stage.output()
    finally:
        for process in list(session.processes):
            process.stop()
        session.processes.clear()
        rate_stats, gaps = listener.rate()
        listener.close()
    start = next(line for line in text.splitlines() if "lockstep running" in line)
    end_line = next(line for line in text.splitlines() if "reached at sample" in line)
    found = re.search(r"reached at sample (\d+)", end_line)
    samples = int(found.group(1)) if found else 0
    trips = text.count("no actuation u_k within")
    note = f"{trips} watchdog trip(s) of the stage (no u_k within its timeout), {gaps} gap(s) left out" \
        if trips or gaps else ""
    rate_log = samples / (_log_time(end_line) - _log_time(start))
    return rate_stats, rate_log, samples, note


def main() -> int:
    from nanopos_tools.testing import RosTestSession, ros_environment

    session = RosTestSession()
    session.domain_id = _domain()
    session.env = ros_environment(session.domain_id)
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; ROS_DOMAIN_ID {session.domain_id}; "
          f"stage table_3_1 at 100 kHz, DI controller, lockstep runs of {LOCKSTEP_DURATION_S:g} s simulated")
    pings: dict[str, list[tuple[float, str]]] = {wait: [] for wait in WAITS}
    locks: list[tuple[float, float, int, str]] = []
    try:
        for _ in range(REPEATS):
            for wait in WAITS:
                pings[wait].append(measure_ping_pong(session, wait))
            locks.append(measure_lockstep(session))
    finally:
        session.close()
    print()
    print("round trips per second (one sample each)")
    header = "".join(f"{'ping-pong, ' + w:>22}" for w in WAITS)
    print(f"{'run':4}{header} {'lockstep (statistics)':>22} {'lockstep (log)':>15} {'samples':>8}")
    for i, (ls, ll, n, _) in enumerate(locks):
        row = "".join(f"{pings[w][i][0]:19,.0f} /s" for w in WAITS)
        print(f"{i + 1:<4}{row} {ls:19,.0f} /s {ll:12,.0f} /s {n:8d}")
    for i, (*_, l_note) in enumerate(locks):
        notes = [(f"ping-pong ({w})", pings[w][i][1]) for w in WAITS] + [("lockstep", l_note)]
        for what, note in notes:
            if note:
                print(f"     run {i + 1} {what}: {note}")
    best = {w: max((p for p, _ in pings[w] if p == p), default=float("nan")) for w in WAITS}
    best_lock = max((r[0] for r in locks if r[0] == r[0]), default=float("nan"))
    fastest = max(WAITS, key=lambda w: best[w] if best[w] == best[w] else -1.0)
    print()
    print("best bare ping-pong: " + ", ".join(f"{w} {best[w]:,.0f} /s" for w in WAITS)
          + f"; best lockstep: {best_lock:,.0f} samples/s ({best_lock / 100e3:.2%} of real time at 100 kHz)")
    print("lockstep / ping-pong: " + ", ".join(f"{w} {best_lock / best[w]:.1%}" for w in WAITS))
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")
    ratio = best_lock / best[fastest]
    ok = ratio >= TARGET
    verdict = 'PASS' if ok else 'FAIL'
    print(f"{verdict}  lockstep >= {TARGET:.0%} of the fastest bare ping-pong ({fastest}: {ratio:.1%})")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ping", type=float, metavar="SECONDS", help="(internal) the pinging process")
    parser.add_argument("--pong", action="store_true", help="(internal) the answering process")
    parser.add_argument("--wait", choices=WAITS, default="lean", help="(internal) how ping and pong wait")
    options = parser.parse_args()
    if options.pong:
        raise SystemExit(run_pong(options.wait))
    if options.ping is not None:
        raise SystemExit(run_ping(options.ping, options.wait))
    if os.environ.get("NANOPOS_ENV_SOURCED") != "1":  # rclpy and nanopos_msgs need env.sh
        command = f"source {ROOT / 'env.sh'} && exec {sys.executable} {pathlib.Path(__file__).resolve()}"
        raise SystemExit(subprocess.call(["bash", "-c", command]))
    raise SystemExit(main())
