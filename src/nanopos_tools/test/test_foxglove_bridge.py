"""Foxglove bridge (issue 14): decimation and parameter conversion, and a real loop seen and
tuned through the Foxglove WebSocket protocol by a small client (no browser): a composed loop
through its /x/display topic (the bridge holds no frame subscription), frames from another
process (a distributed loop's topics, no display topic) joined by the bridge."""
from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType

from nanopos_tools.foxglove.parameters import from_foxglove_value, split_name, to_foxglove_value
from nanopos_tools.foxglove.sampling import LoopJoiner, RateBudget, display_records, selected_offsets, stride

PUBLISHER = str(Path(__file__).parent / "frame_publisher.py")

# -- kernels ------------------------------------------------------------------------------------


def test_stride_gives_the_display_rate_and_offsets_align_to_multiples() -> None:
    assert stride(100e3, 200.0) == 500
    assert stride(10e3, 1e6) == 1  # never below one sample
    assert list(selected_offsets(1000, 100, 500)) == [0]
    assert list(selected_offsets(1100, 100, 500)) == []
    assert list(selected_offsets(1450, 100, 500)) == [50]
    assert list(selected_offsets(7, 10, 3)) == [2, 5, 8]  # k = 9, 12, 15
    with pytest.raises(ValueError, match="display_rate_hz"):
        stride(100e3, 0.0)


def test_rate_budget_refills_with_wall_time_up_to_its_burst() -> None:
    budget = RateBudget(rate_hz=100.0, burst=10.0)
    assert budget.take(10, now=0.0)
    assert not budget.take(1, now=0.0)
    assert not budget.take(6, now=0.05)  # 5 tokens after 50 ms
    assert budget.take(5, now=0.05)
    assert budget.take(10, now=100.0) and not budget.take(1, now=100.0)  # capped at the burst


def _frames(k0: int, n: int, fs: float) -> dict[str, dict[str, np.ndarray]]:
    k = np.arange(k0, k0 + n, dtype=np.float64)
    return {"reference": {"position": 1e-6 * k, "velocity": np.ones(n)},
            "measurement": {"displacement": 0.5e-6 * k, "true_displacement": 0.4e-6 * k, "force_voltage": np.zeros(n),
                            "charge": np.zeros(n), "applied_voltage": 2.0 * k},
            "actuation": {"control_voltage": 0.1 * k, "feedforward_voltage": np.zeros(n)}}


def test_joiner_joins_parts_in_any_order_into_one_record_per_displayed_sample() -> None:
    joiner = LoopJoiner(display_rate_hz=1000.0)  # fs 10 kHz -> every 10th sample
    frames = _frames(100, 50, 10e3)
    assert joiner.add("actuation", 100, 10e3, frames["actuation"], now=0.0) == []
    assert joiner.add("measurement", 100, 10e3, frames["measurement"], now=0.0) == []
    records = joiner.add("reference", 100, 10e3, frames["reference"], now=0.0)
    assert [r["k"] for r in records] == [100, 110, 120, 130, 140]
    first = records[0]
    assert first["t"] == pytest.approx(100 / 10e3)
    assert first["error"] == pytest.approx(1e-6 * 100 - 0.5e-6 * 100)  # e = r - y
    assert first["error_um"] == pytest.approx(50.0)
    assert first["u"] == pytest.approx(10.0) and first["applied_voltage"] == pytest.approx(200.0)


def test_joiner_drops_whole_frames_beyond_the_wall_clock_budget_and_flushes_incomplete_ones() -> None:
    joiner = LoopJoiner(display_rate_hz=10.0, expected=("measurement", "reference"), burst_s=0.5, max_pending=2)
    shown = 0
    for i in range(20):  # 20 frames of 1000 samples at fs 1 kHz = 20 s of signal in 0.2 s of wall time
        frames = _frames(1000 * i, 1000, 1e3)
        joiner.add("measurement", 1000 * i, 1e3, frames["measurement"], now=0.01 * i)
        shown += len(joiner.add("reference", 1000 * i, 1e3, frames["reference"], now=0.01 * i))
    # 5 tokens banked + 10/s * 0.19 s refill: whole frames of 10 samples never fit after the first wait
    assert shown <= 10 and joiner.dropped_frames >= 19 - shown // 10
    only_measurement = LoopJoiner(display_rate_hz=1e3, expected=("measurement", "reference"), max_pending=1)
    only_measurement.add("measurement", 0, 1e3, _frames(0, 10, 1e3)["measurement"], now=0.0)
    flushed = only_measurement.add("measurement", 10, 1e3, _frames(10, 10, 1e3)["measurement"], now=0.0)
    assert [r["k"] for r in flushed] == list(range(10)) and "r" not in flushed[0] and "y" in flushed[0]


def test_display_records_match_the_joined_ones_and_leave_out_signals_the_loop_has_not() -> None:
    frames = _frames(100, 50, 10e3)
    joined = LoopJoiner(display_rate_hz=1000.0)
    for key in ("actuation", "measurement", "reference"):
        expected = joined.add(key, 100, 10e3, frames[key], now=0.0)
    index = np.arange(0, 50, 10)  # what the loop's display tap selects: k = 100, 110, ..., 140
    arrays = {name: values[index] for part in frames.values() for name, values in part.items()}
    assert display_records([100 + int(i) for i in index], 10e3, arrays) == expected
    open_loop = dict(arrays, control_voltage=np.zeros(0), feedforward_voltage=np.zeros(0))  # no controller
    records = display_records([100, 110, 120, 130, 140], 10e3, open_loop)
    assert "u" not in records[0] and records[0]["y"] == pytest.approx(0.5e-6 * 100)


def test_recorder_with_all_topics_leaves_out_the_display_topics() -> None:
    from nanopos_tools.nodes.recorder_node import is_display

    assert is_display("/x/display") and is_display("/y/display/loop_statistics")
    assert not is_display("/x/loop_statistics") and not is_display("/x/measurement") and not is_display("/x/displays")


def test_parameter_names_and_types_follow_the_ros_declaration() -> None:
    nodes = ["/stage", "/x/stage", "/di_controller"]
    assert split_name("/x/stage/preset", nodes) == ("/x/stage", "preset")
    assert split_name("/stage/qos.depth", nodes) == ("/stage", "qos.depth")
    with pytest.raises(ValueError, match="no such node"):
        split_name("/nobody/gain", nodes)
    assert from_foxglove_value(ParameterType.PARAMETER_DOUBLE, 2000, "g") == 2000.0
    assert isinstance(from_foxglove_value(ParameterType.PARAMETER_DOUBLE, 2000, "g"), float)
    assert from_foxglove_value(ParameterType.PARAMETER_INTEGER, 4.0, "n") == 4
    with pytest.raises(ValueError, match="must be an integer"):
        from_foxglove_value(ParameterType.PARAMETER_INTEGER, 4.5, "n")
    with pytest.raises(ValueError, match="must be a number"):
        from_foxglove_value(ParameterType.PARAMETER_DOUBLE, "fast", "g")
    assert from_foxglove_value(ParameterType.PARAMETER_DOUBLE_ARRAY, [1, 2.5], "a") == [1.0, 2.5]
    assert to_foxglove_value(ParameterType.PARAMETER_DOUBLE, 3) == (3.0, "float64")
    assert to_foxglove_value(ParameterType.PARAMETER_STRING_ARRAY, ["a"]) == (["a"], None)


# -- a real loop through the WebSocket protocol ------------------------------------------------------


def _subscribers(session: object, *topics: str) -> dict[str, list[str]]:
    """Node names holding a subscription on each topic, from the ROS graph (a separate process):
    asked once the bridge's subscription on the first topic is seen, plus 1 s (its other
    endpoints are announced with it), so that an absent subscription means one not there."""
    code = ("import json, sys, time, rclpy\n"
            "rclpy.init(); node = rclpy.create_node('graph_probe'); end = time.monotonic() + 20\n"
            "def names(t): return sorted(i.node_name for i in node.get_subscriptions_info_by_topic(t))\n"
            "while 'foxglove_bridge_data' not in names(sys.argv[1]) and time.monotonic() < end: time.sleep(0.2)\n"
            "time.sleep(1.0)\n"
            "print(json.dumps({t: names(t) for t in sys.argv[1:]}))\n")
    result = subprocess.run([sys.executable, "-c", code, *topics], env=session.env,  # type: ignore[attr-defined]
                            capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def live() -> Iterator[tuple[object, object, object]]:
    """A composed DI loop paced at real time and the bridge on a free port of 127.0.0.1."""
    from nanopos_tools.foxglove.client import FoxgloveClient
    from nanopos_tools.testing import RosTestSession

    session = RosTestSession()
    try:
        loop = session.start_node("nanopos_bringup", "loop", "-p", "real_time_factor:=1.0")
        bridge = session.start_node("nanopos_tools", "foxglove_bridge", "-p", "host:=127.0.0.1", "-p", "port:=0",
                                    "-p", "discovery_period_s:=0.5")
        assert bridge.wait_for_output("listening on ws://", 40), bridge.output()
        port = re.search(r"ws://127\.0\.0\.1:(\d+)", bridge.output())
        assert port is not None, bridge.output()
        assert loop.wait_for_output("composed loop running", 60), loop.output()
        with FoxgloveClient(f"ws://127.0.0.1:{port.group(1)}", timeout_s=20.0) as client:
            yield client, bridge, session
    finally:
        session.close()


def _parameter_list(client: object, tag: str) -> dict[str, object]:
    answer = client.get_parameters([], tag)  # type: ignore[attr-defined]
    return {p["name"]: p["value"] for p in answer["parameters"]}


@pytest.mark.ros
@pytest.mark.slow
def test_subscribed_channel_delivers_the_composed_loops_display_without_frame_subscriptions(live) -> None:
    client, bridge, session = live
    assert client.subprotocol == "foxglove.sdk.v1"  # foxglove.websocket.v1 under the SDK's name
    assert "parameters" in client.server_info["capabilities"]
    client.wait_for(lambda: client.channel_by_topic("/x/loop") is not None, 30, "advertise /x/loop")
    channel = client.channel_by_topic("/x/loop")
    assert channel["encoding"] == "json" and channel["schemaEncoding"] == "jsonschema"
    client.wait_for(lambda: {"/x/loop_statistics", "/x/stage_events"} <= {c["topic"] for c in client.channels.values()},
                    30, "advertise /x/loop_statistics and /x/stage_events")
    subscription = client.subscribe(channel["id"])
    client.wait_for(lambda: len(client.messages) >= 20, 60, "20 samples on /x/loop")
    assert bridge.wait_for_output("/x/loop: subscribed to /x/display", 10), bridge.output()
    graph = _subscribers(session, "/x/display", "/x/measurement", "/x/reference", "/x/actuation")
    assert "foxglove_bridge_data" in graph["/x/display"], graph
    for frame_topic in ("/x/measurement", "/x/reference", "/x/actuation"):
        assert "foxglove_bridge_data" not in graph[frame_topic], graph  # no frame reaches the bridge
    client.unsubscribe(subscription)
    messages = [m for m in client.messages if m.topic == "/x/loop"]
    records = [m.json() for m in messages]
    ks = [r["k"] for r in records]
    assert all(k % 500 == 0 for k in ks)  # table_3_1: fs 100 kHz / 200 samples/s
    assert ks == sorted(ks)
    for message, record in zip(messages, records, strict=True):
        assert message.log_time_ns == round(record["k"] * 1e9 / 100e3)
        assert {"r", "y", "error", "u"} <= record.keys()
        assert record["error"] == pytest.approx(record["r"] - record["y"], abs=1e-15)  # e = r - y, one rounding
    assert bridge.wait_for_output("/x/loop: no Foxglove subscriber", 10), bridge.output()
    # the display copy of the statistics feeds /x/loop_statistics; it is no channel of its own
    assert "/x/display/loop_statistics" not in {c["topic"] for c in client.channels.values()}


@pytest.mark.ros
@pytest.mark.slow
def test_statistics_channel_takes_the_loops_10_hz_display_copy(live) -> None:
    client, bridge, _session = live
    client.wait_for(lambda: client.channel_by_topic("/x/loop_statistics") is not None, 30, "advertise")
    channel = client.channel_by_topic("/x/loop_statistics")
    def received() -> list[dict]:
        return [m.json() for m in client.messages if m.topic == "/x/loop_statistics"]
    subscription = client.subscribe(channel["id"])
    assert bridge.wait_for_output("/x/loop_statistics: subscribed to /x/display/loop_statistics", 10), bridge.output()
    client.wait_for(lambda: len(received()) >= 5, 30, "5 statistics messages")
    client.unsubscribe(subscription)
    records = received()
    assert records[-1]["mode"] == "composed" and records[-1]["samples"] > records[0]["samples"]


@pytest.mark.ros
@pytest.mark.slow
def test_frames_of_a_loop_without_display_topic_are_joined_by_the_bridge(ros_session) -> None:
    from nanopos_tools.foxglove.client import FoxgloveClient

    publisher = ros_session.start([sys.executable, PUBLISHER, "--frames", "1500", "--rate-hz", "1000",
                                   "--subscribers", "1", "--linger-s", "20"], name="frame_publisher")
    bridge = ros_session.start_node("nanopos_tools", "foxglove_bridge", "-p", "port:=0",
                                    "-p", "discovery_period_s:=0.5")
    assert bridge.wait_for_output("listening on ws://", 40), bridge.output()
    port = re.search(r"ws://127\.0\.0\.1:(\d+)", bridge.output())
    assert port is not None, bridge.output()
    with FoxgloveClient(f"ws://127.0.0.1:{port.group(1)}", timeout_s=20.0) as client:
        client.wait_for(lambda: client.channel_by_topic("/x/loop") is not None, 30, "advertise /x/loop")
        channel = client.channel_by_topic("/x/loop")
        assert channel is not None
        client.subscribe(channel["id"])
        assert bridge.wait_for_output("/x/loop: subscribed to /x/reference, /x/measurement, /x/actuation", 20), \
            bridge.output()
        client.wait_for(lambda: len(client.messages) >= 50, 60, f"50 joined samples ({publisher.output()[-500:]})")
        graph = _subscribers(ros_session, "/x/measurement", "/x/reference")  # the probe sees frame subscriptions
        assert "foxglove_bridge_data" in graph["/x/measurement"] and "foxglove_bridge_data" in graph["/x/reference"]
    records = [m.json() for m in client.messages if m.topic == "/x/loop"]
    assert all(r["k"] % 500 == 0 for r in records)  # synthetic frames at 100 kHz, bridge's 200 samples/s
    assert all({"r", "y", "u"} <= r.keys() for r in records)  # the three frame topics joined


@pytest.mark.ros
@pytest.mark.slow
def test_parameters_listed_and_a_rejected_set_keeps_the_old_value_with_the_reason(live) -> None:
    client, _bridge, _session = live
    gain = "/di_controller/integral_gain"
    deadline = time.monotonic() + 30
    values = _parameter_list(client, "list-0")
    while gain not in values and time.monotonic() < deadline:
        client.drain(0.5)
        values = _parameter_list(client, f"list-{time.monotonic()}")
    assert gain in values, sorted(values)
    assert {"/stage/preset", "/loop/real_time_factor", "/foxglove_bridge/display_rate_hz"} <= values.keys()
    old = values[gain]

    client.statuses.clear()
    rejected = client.set_parameters([{"name": gain, "value": 1e14}], "set-unstable")
    assert rejected["parameters"] == [{"name": gain, "type": "float64", "value": old}]
    client.wait_for(lambda: bool(client.statuses), 10, "status")
    status = client.statuses[-1]
    assert status["level"] == 2 and gain in status["message"]
    assert "unstable" in status["message"] and "pole" in status["message"]  # the node's own reason
    assert _parameter_list(client, "after-reject")[gain] == old

    accepted = client.set_parameters([{"name": gain, "value": 5.0e10}], "set-ok")
    assert accepted["parameters"] == [{"name": gain, "type": "float64", "value": 5.0e10}]
    assert _parameter_list(client, "after-accept")[gain] == 5.0e10

    unknown = client.set_parameters([{"name": "/di_controller/no_such_gain", "value": 1.0}], "set-unknown")
    assert unknown["parameters"] == []
    client.wait_for(lambda: any("no_such_gain" in s["message"] for s in client.statuses), 10, "status")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SCHED_IDLE is Linux's")
def test_the_bridge_runs_at_the_lowest_cpu_priority_threads_started_later_included():
    """`background` (default): the bridge waits for idle CPU time instead of taking it from the loop."""
    code = ("import os, threading\n"
            "from nanopos_tools.nodes.foxglove_bridge_node import run_in_background\n"
            "print(run_in_background())\n"
            "seen = []\n"
            "t = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0)))\n"
            "t.start(); t.join()\n"
            "print(os.sched_getscheduler(0) == os.SCHED_IDLE, seen[0] == os.SCHED_IDLE)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["SCHED_IDLE", "True", "True"], result.stdout
