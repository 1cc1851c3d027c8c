"""Test process: the Table 5.1 stage driven open loop by the broadband PRBS of §5.4.2, published as
measurement frames on /x/measurement, and the identifier's answer read back from /x/estimates.

The loop container cannot drive the stage open loop with a trajectory (with no controller the
command is 0 V), so this process steps `SimulatedStage` itself — the stage node's kernel — and
publishes what the stage node would: StageMeasurementFrame messages of `--frame-size` samples.

Waits until /x/measurement has `--subscribers` subscriptions, publishes the frames at `--rate-hz`
frames per second, saves the published arrays to `--save` (npz: first_sample, applied_voltage,
displacement, sample_rate_hz), waits for the estimate of the last published sample, and prints one
JSON line {"published": n, "last_sample": k, "estimates": count, "final": {names, values,
covariance_diagonal, status, status_message, sample, method}}.
`--gap-after F` skips frame F+1 (a gap); `--nan-at K` puts a NaN into sample K.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np
import rclpy

from nanopos_ident.reproductions.chapter5 import excitation_trajectory
from nanopos_msgs.msg import ParameterEstimates, StageMeasurementFrame
from nanopos_plant.models.stage import SimulatedStage
from nanopos_plant.nodes import frames, topics


def simulate(seconds: float, fs: float, seed: int) -> dict[str, np.ndarray]:
    n = int(round(seconds * fs))
    u = excitation_trajectory("prbs", fs).frame(0, n)[0].astype(float)
    stage = SimulatedStage("table_5_1_payload", sample_rate_hz=fs, seed=seed)
    out = {name: np.empty(n) for name in ("displacement", "force_voltage", "charge", "shunt_voltage",
                                          "applied_voltage", "true_displacement")}
    for k in range(n):
        sample = stage.measure()
        for name, arr in out.items():
            arr[k] = getattr(sample, name)
        stage.advance(float(u[k]))
    return out


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--sample-rate-hz", type=float, default=10e3)
    parser.add_argument("--frame-size", type=int, default=100)
    parser.add_argument("--rate-hz", type=float, default=300.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--subscribers", type=int, default=1)
    parser.add_argument("--gap-after", type=int, default=-1)
    parser.add_argument("--nan-at", type=int, default=-1)
    parser.add_argument("--save", default="")
    parser.add_argument("--timeout-s", type=float, default=30.0)
    args = parser.parse_args()

    fs, n_frame = float(args.sample_rate_hz), int(args.frame_size)
    data = simulate(args.seconds, fs, args.seed)
    if args.nan_at >= 0:
        data["displacement"][args.nan_at] = np.nan
    rclpy.init()
    node = rclpy.create_node("stage_frame_source")
    publisher = node.create_publisher(StageMeasurementFrame, "/x/measurement", topics.frame_qos())
    received: list[ParameterEstimates] = []
    node.create_subscription(ParameterEstimates, "/x/estimates", received.append, topics.frame_qos())
    print("stage frame source ready", flush=True)
    deadline = time.monotonic() + args.timeout_s
    while publisher.get_subscription_count() < args.subscribers or node.count_publishers("/x/estimates") < 1:
        if time.monotonic() > deadline:
            print("no subscribers", flush=True)
            return 1
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.3)  # let the matched reader finish its side of discovery
    n = data["displacement"].size
    period = 1.0 / args.rate_hz
    start = time.monotonic()
    published, last_sample = 0, -1
    kept: list[int] = []
    for j, k0 in enumerate(range(0, n - n_frame + 1, n_frame)):
        if j == args.gap_after + 1 and args.gap_after >= 0:
            continue
        while time.monotonic() < start + published * period:
            rclpy.spin_once(node, timeout_sec=max(0.0, start + published * period - time.monotonic()))
        frame = frames.MeasurementArrays(k0, fs, **{name: arr[k0:k0 + n_frame] for name, arr in data.items()})
        publisher.publish(frames.measurement_to_msg(frame))
        kept.extend(range(k0, k0 + n_frame))
        published += 1
        last_sample = k0 + n_frame - 1
    if args.save:
        idx = np.asarray(kept)
        np.savez(args.save, first_sample=idx, sample_rate_hz=fs, applied_voltage=data["applied_voltage"][idx],
                 displacement=data["displacement"][idx])
    while time.monotonic() < deadline and not (received and received[-1].sample >= last_sample):
        rclpy.spin_once(node, timeout_sec=0.05)
    final = received[-1] if received else None
    document: dict[str, Any] = {"published": published, "last_sample": last_sample, "estimates": len(received),
                                "final": None}
    if final is not None:
        document["final"] = {"sample": int(final.sample), "method": final.method, "names": list(final.names),
                             "units": list(final.units), "values": [float(v) for v in final.values],
                             "covariance_diagonal": [float(v) for v in final.covariance_diagonal],
                             "status": int(final.status), "status_message": final.status_message}
    print(json.dumps(document), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
