"""`nanopos node list` and `nanopos topic list|echo|hz|info`, with ros2cli's conventions: hidden
nodes (a name starting with `_`, e.g. ros2cli's daemon `_ros2cli_daemon_...`) only with `-a`,
`topic info [-v]` as `ros2 topic info [-v]`.

Each command asks the nanopos daemon (cli/daemon.py), which keeps the discovered graph, and goes the
direct way (a participant of its own that waits for discovery) with `--no-daemon`, with
NANOPOS_NO_DAEMON=1, or when the daemon cannot start (a one-line note says so)."""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
from typing import TYPE_CHECKING, Any

import yaml

from nanopos_tools.cli import daemon
from nanopos_tools.cli.ros import (
    CliError,
    TruncatedList,
    cli_node,
    cut_arrays,
    message_class,
    message_to_data,
    node_names,
    wait_for,
)

if TYPE_CHECKING:
    from rclpy.qos import QoSProfile


# A fresh participant (each command is one) learns of the others as they announce themselves: Fast DDS
# participants announce every 3 s once past their start-up burst and, measured here, do not answer a
# newcomer sooner (the second of two running nodes showed up 0.2-2.9 s after a command started, spread
# evenly over the period). A list taken sooner than one period plus a margin can miss a node, so that
# is the default; `--discovery` lowers it for a graph known to be small and quiet.
DISCOVERY_S = 3.5
NO_DAEMON_HELP = "do not ask the nanopos daemon: discover directly (slower: the --discovery wait)"


def add_parsers(subparsers: Any) -> None:
    node = subparsers.add_parser("node", help="nodes on the ROS graph")
    node_verbs = node.add_subparsers(dest="verb", required=True, metavar="VERB")
    p = node_verbs.add_parser("list", help="running nodes (hidden ones, named _..., with -a)")
    p.add_argument("-a", "--all", action="store_true",
                   help="also hidden nodes (a name starting with _, as ros2cli's daemon), as ros2 node list -a")
    p.add_argument("--discovery", type=float, default=DISCOVERY_S,
                   help=f"seconds to wait for discovery, then on while the list grows (default {DISCOVERY_S:g}: "
                        "one announcement period of Fast DDS participants, 3 s, and a margin; a daemon "
                        "younger than this waits the rest)")
    p.add_argument("--no-daemon", action="store_true", help=NO_DAEMON_HELP)
    p.add_argument("--json", action="store_true")
    node.set_defaults(func=run_node)

    topic = subparsers.add_parser("topic", help="topics on the ROS graph")
    verbs = topic.add_subparsers(dest="verb", required=True, metavar="VERB")
    p = verbs.add_parser("list", help="topics and their types")
    p.add_argument("--discovery", type=float, default=DISCOVERY_S,
                   help=f"seconds to wait for discovery (default {DISCOVERY_S:g}, as node list)")
    p.add_argument("-t", "--show-types", action="store_true")
    p.add_argument("--no-daemon", action="store_true", help=NO_DAEMON_HELP)
    p.add_argument("--json", action="store_true")
    p = verbs.add_parser("echo", help="print messages of a topic")
    p.add_argument("topic")
    p.add_argument("--once", action="store_true", help="print one message and exit")
    p.add_argument("-n", "--count", type=int, default=0, help="exit after N messages")
    p.add_argument("--max-array", type=int, default=8,
                   help="array items shown per field (0: all); a cut array keeps its numbers and says "
                        "'# ... N items' on its own line. --json always gives whole arrays")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the topic and its first message")
    p.add_argument("--no-daemon", action="store_true", help=NO_DAEMON_HELP)
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p = verbs.add_parser("info", help="type, publisher and subscription counts (-v: each endpoint and its QoS)")
    p.add_argument("topic")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="each endpoint: node name, namespace, type, reliability, durability, history (depth)")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the topic (default 5)")
    p.add_argument("--no-daemon", action="store_true", help=NO_DAEMON_HELP)
    p.add_argument("--json", action="store_true")
    p = verbs.add_parser("hz", help="message rate of a topic")
    p.add_argument("topic")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: until ^C)")
    p.add_argument("--timeout", type=float, default=5.0)
    p.add_argument("--json", action="store_true")
    topic.set_defaults(func=run_topic)


def run_node(args: argparse.Namespace) -> int:
    answered, names = daemon.ask(args, "node_names", args.discovery + 30.0, discovery=args.discovery)
    if answered:
        _print_nodes(args, names)
        return 0
    with cli_node() as (node, executor):
        # Discovery has no end signal: wait the given time, then on while the list still grows.
        wait_for(node, executor, lambda: False, args.discovery)
        names = node_names(node)
        while True:
            wait_for(node, executor, lambda: False, 0.5)
            grown = node_names(node)
            if grown == names:
                break
            names = grown
        _print_nodes(args, names)
    return 0


def _print_nodes(args: argparse.Namespace, names: list[str]) -> None:
    if not args.all:
        names = [n for n in names if not is_hidden_node(n)]
    print(json.dumps(names) if args.json else "\n".join(names))


def is_hidden_node(name: str) -> bool:
    """ros2cli's rule (ros2node.api): a node is hidden when its own name, after the namespace,
    starts with `_` (rclpy.topic_or_service_is_hidden is the same rule for topic names)."""
    return name.rsplit("/", 1)[-1].startswith("_")


def _topic_types(node: Any) -> dict[str, list[str]]:
    return dict(node.get_topic_names_and_types())


def _require_topic(node: Any, executor: Any, topic: str, timeout: float) -> str:
    topic = topic if topic.startswith("/") else "/" + topic
    if not wait_for(node, executor, lambda: topic in _topic_types(node), timeout):
        raise CliError(f"topic {topic} not found (see `nanopos topic list`)")
    return _topic_types(node)[topic][0]


def _print_topics(args: argparse.Namespace, topics: dict[str, list[str]]) -> None:
    if args.json:
        print(json.dumps([{"name": n, "types": t} for n, t in sorted(topics.items())]))
    else:
        for name, types in sorted(topics.items()):
            print(f"{name} [{', '.join(types)}]" if args.show_types else name)


def run_topic(args: argparse.Namespace) -> int:
    if args.verb == "list":
        answered, topics = daemon.ask(args, "topic_names_and_types", args.discovery + 30.0,
                                      discovery=args.discovery)
        if answered:
            _print_topics(args, {name: types for name, types in topics})
            return 0
    elif args.verb == "info":
        topic = args.topic if args.topic.startswith("/") else "/" + args.topic
        answered, found = daemon.ask(args, "topic_info", args.timeout, topic=topic)
        if answered:
            return _print_topic_info(args, topic, found["types"], found["publishers"], found["subscriptions"])
    elif args.verb == "echo":
        client = daemon.client_or_none(args)
        if client is not None:
            try:
                return _echo_from_daemon(args, client)
            except daemon.DaemonUnavailable as reason:
                print(f"note: nanopos daemon did not answer ({reason}); subscribing directly", file=sys.stderr)
    with cli_node() as (node, executor):
        if args.verb == "list":
            wait_for(node, executor, lambda: False, args.discovery)
            _print_topics(args, _topic_types(node))
            return 0
        if args.verb == "info":
            return _topic_info(node, executor, args)
        type_name = _require_topic(node, executor, args.topic, args.timeout)
        cls = message_class(type_name)
        topic = args.topic if args.topic.startswith("/") else "/" + args.topic
        received: list[float] = []
        frames: list[tuple[int, float]] = []  # (samples, fs) of each frame message, for `hz`
        wanted = 1 if args.verb == "echo" and args.once else (args.count if args.verb == "echo" else 0)

        def on_message(message: Any) -> None:
            received.append(time.monotonic())
            if args.verb == "hz":
                frame = frame_samples(message)
                if frame is not None:
                    frames.append(frame)
            if args.verb == "echo":
                _print_message(args, message)

        node.create_subscription(cls, topic, on_message, matching_qos(node, topic))
        start = time.monotonic()
        last_report = start
        try:
            while True:
                executor.spin_once(timeout_sec=0.05)
                now = time.monotonic()
                if wanted and len(received) >= wanted:
                    break
                if args.verb == "echo" and not received and now - start > args.timeout:
                    raise CliError(f"no message on {topic} within {args.timeout:g} s")
                if args.verb == "hz":
                    if now - last_report >= 1.0 and not args.json:
                        print(_rate_text(received, frames), flush=True)
                        last_report = now
                    if args.duration and now - start >= args.duration:
                        break
        except KeyboardInterrupt:
            pass
        if args.verb == "hz" and args.json:
            print(json.dumps(_rate(received, frames)))
    return 0


def _print_message(args: argparse.Namespace, message: Any, data: Any = None) -> None:
    """Print one message (or the whole message_to_data of one, from the daemon) as ros2 topic echo."""
    limit = None if args.max_array == 0 or args.json else args.max_array
    data = message_to_data(message, limit) if data is None else cut_arrays(data, limit)
    if args.json:
        print(json.dumps(data), flush=True)
    else:
        sys.stdout.write(echo_text(data) + "---\n")
        sys.stdout.flush()


def _echo_from_daemon(args: argparse.Namespace, client: daemon.DaemonClient) -> int:
    """topic echo through the daemon: it subscribes (it knows the publishers already) and streams each
    message as plain data; printed here exactly as on the direct path."""
    topic = args.topic if args.topic.startswith("/") else "/" + args.topic
    wanted = 1 if args.once else args.count
    count = 0
    try:
        for item in client.stream("echo", args.timeout, topic=topic):
            if "type" in item:
                continue
            _print_message(args, None, item["message"])
            count += 1
            if wanted and count >= wanted:
                break
    except KeyboardInterrupt:
        pass
    return 0


_CUT = re.compile(r"^(\s*)- __nanopos_cut_(\d+)_(\d+)__$", re.MULTILINE)


def echo_text(data: Any) -> str:
    """A message (from message_to_data) as YAML, block style as ros2 topic echo prints it. An array
    cut to its first items stays a list of numbers; the cut is a YAML comment on its own line
    (`# ... 100 items, first 8 shown`), so the text still parses with numeric arrays. (ros2 topic
    echo's --truncate-length appends a '...' string item to the list instead.)"""
    def mark(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: mark(v) for k, v in value.items()}
        if isinstance(value, TruncatedList):
            return [mark(v) for v in value] + [f"__nanopos_cut_{value.total}_{len(value)}__"]
        if isinstance(value, list):
            return [mark(v) for v in value]
        return value

    text = yaml.safe_dump(mark(data), sort_keys=False)
    return _CUT.sub(lambda m: f"{m.group(1)}# ... {m.group(2)} items, first {m.group(3)} shown", text)


def _policy(value: Any) -> str:
    return str(getattr(value, "name", value))


def _qos_summary(profile: Any) -> dict[str, Any]:
    """The QoS of an endpoint, without GID or type hash: what decides whether two endpoints match,
    named as rclpy's TopicEndpointInfo prints them (RELIABLE, KEEP_LAST ...)."""
    summary: dict[str, Any] = {"reliability": _policy(profile.reliability), "history": _policy(profile.history),
                               "durability": _policy(profile.durability)}
    if summary["history"] == "KEEP_LAST":
        summary["depth"] = int(profile.depth)
    return summary


def endpoint_data(info: Any) -> dict[str, Any]:
    """One endpoint of a topic as plain data (node, namespace, type, kind, the QoS that decides matching)."""
    return {"node_name": info.node_name, "node_namespace": info.node_namespace,
            "topic_type": info.topic_type, "endpoint_type": _policy(info.endpoint_type),
            "qos": _qos_summary(info.qos_profile)}


def _topic_info(node: Any, executor: Any, args: argparse.Namespace) -> int:
    """`ros2 topic info [-v]`: type, counts, and with -v each endpoint (in ros2's layout, less the
    GID, the type hash and the lifespan/deadline/liveliness lines nanopos never sets)."""
    topic = args.topic if args.topic.startswith("/") else "/" + args.topic
    _require_topic(node, executor, topic, args.timeout)
    # Endpoints are discovered one by one after the topic name: spin on while the counts still grow.
    counts = (-1, -1)
    while True:
        publishers = node.get_publishers_info_by_topic(topic)
        subscriptions = node.get_subscriptions_info_by_topic(topic)
        if (len(publishers), len(subscriptions)) == counts:
            break
        counts = (len(publishers), len(subscriptions))
        wait_for(node, executor, lambda: False, 0.5)
    return _print_topic_info(args, topic, _topic_types(node)[topic], [endpoint_data(i) for i in publishers],
                             [endpoint_data(i) for i in subscriptions])


def _print_topic_info(args: argparse.Namespace, topic: str, types: list[str], publishers: list[dict[str, Any]],
                      subscriptions: list[dict[str, Any]]) -> int:
    record: dict[str, Any] = {"topic": topic, "type": types[0] if len(types) == 1 else types,
                              "publisher_count": len(publishers), "subscription_count": len(subscriptions),
                              "publishers": publishers, "subscriptions": subscriptions}
    if args.json:
        print(json.dumps(record))
        return 0
    gap = "\n\n" if args.verbose else "\n"
    out = [f"Type: {record['type']}", f"Publisher count: {record['publisher_count']}"]
    if args.verbose:
        out += [_endpoint_text(e) for e in record["publishers"]]
    out.append(f"Subscription count: {record['subscription_count']}")
    if args.verbose:
        out += [_endpoint_text(e) for e in record["subscriptions"]]
    print(gap.join(out))
    return 0


def _endpoint_text(e: dict[str, Any]) -> str:
    qos = e["qos"]
    history = qos["history"] + (f" ({qos['depth']})" if "depth" in qos else "")
    return "\n".join([f"Node name: {e['node_name']}", f"Node namespace: {e['node_namespace']}",
                      f"Topic type: {e['topic_type']}", f"Endpoint type: {e['endpoint_type']}", "QoS profile:",
                      f"  Reliability: {qos['reliability']}", f"  History (Depth): {history}",
                      f"  Durability: {qos['durability']}"])


def matching_qos(node: Any, topic: str) -> QoSProfile:
    """A subscription QoS every current publisher of `topic` is compatible with (as ros2 topic
    echo does): best effort if any publisher is, transient local only if all are."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    infos = node.get_publishers_info_by_topic(topic)
    profile = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST)
    if any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos):
        profile.reliability = ReliabilityPolicy.BEST_EFFORT
    else:
        profile.reliability = ReliabilityPolicy.RELIABLE
    if infos and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos):
        profile.durability = DurabilityPolicy.TRANSIENT_LOCAL
    else:
        profile.durability = DurabilityPolicy.VOLATILE
    return profile


def frame_samples(message: Any) -> tuple[int, float] | None:
    """(samples, fs) of a frame message (a `first_sample`, a `sample_rate_hz` and sample arrays:
    the longest array field), None for any other message."""
    if not hasattr(message, "first_sample") or not hasattr(message, "sample_rate_hz"):
        return None
    lengths = [len(getattr(message, name)) for name, kind in message.get_fields_and_field_types().items()
               if kind.startswith("sequence<") and kind[9:].startswith(("double", "float"))]
    return max(lengths, default=0), float(message.sample_rate_hz)


def _rate(stamps: list[float], frames: list[tuple[int, float]] | None = None) -> dict[str, float]:
    if len(stamps) < 2:
        return {"messages": len(stamps), "rate_hz": 0.0}
    span = stamps[-1] - stamps[0]
    gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    rate = {"messages": len(stamps), "rate_hz": (len(stamps) - 1) / span if span > 0 else 0.0,
            "min_gap_s": min(gaps), "max_gap_s": max(gaps)}
    if frames and len(frames) == len(stamps) and span > 0:
        # the samples that came after the first message, over the same span as the message rate
        rate["samples_per_second"] = sum(n for n, _ in frames[1:]) / span
        rate["sample_rate_hz"] = frames[-1][1]
        rate["real_time_factor"] = rate["samples_per_second"] / frames[-1][1] if frames[-1][1] > 0 else 0.0
    return rate


def _rate_text(stamps: list[float], frames: list[tuple[int, float]] | None = None) -> str:
    rate = _rate(stamps, frames)
    if rate["messages"] < 2:
        return "waiting for messages ..."
    text = (f"average rate: {rate['rate_hz']:.3f} Hz over {rate['messages']} messages "
            f"(min gap {rate['min_gap_s'] * 1e3:.2f} ms, max gap {rate['max_gap_s'] * 1e3:.2f} ms)")
    if "samples_per_second" in rate:
        text += (f"\n  samples: {rate['samples_per_second']:.0f} samples/s at fs {rate['sample_rate_hz']:g} Hz "
                 f"({rate['real_time_factor']:.3g}x real time)")
    return text
