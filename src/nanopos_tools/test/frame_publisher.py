"""Test publisher: synthetic frames (nanopos_tools.bags.synthetic) on the /x/* topics at a set rate.

Waits until every topic has `--subscribers` matched subscriptions, publishes `--frames` frames per
topic at `--rate-hz` (frames of `--frame-size` samples), then prints one JSON line
`{"published": {topic: count}, "elapsed_s": ..., "first_sample": k0, "last_sample": k1}` and
keeps running (so the publisher is still there while the subscriber drains) until signalled or
`--linger-s` passes.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from nanopos_msgs.msg import ActuationFrame, LoopStatistics, ParameterEstimates, ReferenceFrame, StageMeasurementFrame
from nanopos_tools.bags.synthetic import SyntheticConfig, SyntheticLoop, estimate_values, frame_fields

CLASSES = {"reference": ReferenceFrame, "measurement": StageMeasurementFrame, "actuation": ActuationFrame}


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--rate-hz", type=float, default=1000.0)
    parser.add_argument("--frame-size", type=int, default=100)
    parser.add_argument("--kind", default="triangle")
    parser.add_argument("--topics", default="reference,measurement,actuation")
    parser.add_argument("--extras", action="store_true", help="also loop statistics and estimates at 10 Hz")
    parser.add_argument("--subscribers", type=int, default=1)
    parser.add_argument("--depth", type=int, default=100)
    parser.add_argument("--linger-s", type=float, default=30.0)
    args = parser.parse_args()

    rclpy.init()
    node = rclpy.create_node("frame_publisher")
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=args.depth, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    keys = [k for k in args.topics.split(",") if k]
    publishers = {k: node.create_publisher(CLASSES[k], f"/x/{k}", qos) for k in keys}
    extras = {}
    if args.extras:
        extras = {"statistics": node.create_publisher(LoopStatistics, "/x/loop_statistics", qos),
                  "estimates": node.create_publisher(ParameterEstimates, "/x/estimates", qos)}
    print("frame publisher ready", flush=True)
    deadline = time.monotonic() + 60.0
    while any(p.get_subscription_count() < args.subscribers for p in [*publishers.values(), *extras.values()]):
        if time.monotonic() > deadline:
            print("no subscribers", flush=True)
            return 1
        time.sleep(0.05)
    time.sleep(0.3)  # let the matched readers finish their side of discovery
    config = SyntheticConfig(kind=args.kind, frame_size=args.frame_size)
    loop = SyntheticLoop(config)
    counts = {f"/x/{k}": 0 for k in keys}
    counts.update({"/x/estimates": 0, "/x/loop_statistics": 0} if extras else {})
    period = 1.0 / args.rate_hz
    start = time.monotonic()
    first = last = 0
    for i in range(args.frames):
        due = start + i * period
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        frame = loop.frame()
        fields = frame_fields(frame, config.sample_rate_hz)
        stamp_s = frame["k0"] / config.sample_rate_hz
        for key, publisher in publishers.items():
            message = CLASSES[key](**{name: (value.tolist() if hasattr(value, "tolist") else value)
                                      for name, value in fields[key].items()})
            message.header.stamp.sec = int(stamp_s)
            message.header.stamp.nanosec = int((stamp_s - int(stamp_s)) * 1e9)
            publisher.publish(message)
            counts[f"/x/{key}"] += 1
        if extras and i % max(1, int(args.rate_hz / 10)) == 0:
            k_end = frame["k0"] + config.frame_size
            names, units, values, cov = estimate_values(k_end, config.sample_rate_hz)
            extras["estimates"].publish(ParameterEstimates(sample=k_end, method="rls", names=names, units=units,
                                                           values=values, covariance_diagonal=cov))
            extras["statistics"].publish(LoopStatistics(mode="composed", samples=k_end, frames=i + 1,
                                                        samples_per_second=1.0e5))
            counts["/x/estimates"] += 1
            counts["/x/loop_statistics"] += 1
        if i == 0:
            first = frame["k0"]
        last = frame["k0"]
    elapsed = time.monotonic() - start
    print(json.dumps({"published": counts, "elapsed_s": elapsed, "first_sample": first, "last_sample": last}),
          flush=True)
    linger_end = time.monotonic() + args.linger_s
    try:
        while time.monotonic() < linger_end:
            rclpy.spin_once(node, timeout_sec=0.1)
    except Exception:  # noqa: BLE001 - shutdown by signal ends the linger
        pass
    node.destroy_node()
    if rclpy.ok():
        rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
