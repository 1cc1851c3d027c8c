"""The bag library without ROS (issue 12, items 1 and 3): what BagWriter writes is a rosbag2 v9 MCAP
bag that rosbags and the mcap reader open; frames come back as arrays; damaged bags are recovered."""
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from nanopos_tools.bags import BagError, bag_info, iter_raw, read_topics, reindex
from nanopos_tools.bags import types as bag_types
from nanopos_tools.bags.synthetic import TOPICS, SyntheticConfig, SyntheticLoop, write_synthetic_bag

SECONDS = 0.5  # 500 frames per frame topic: several 1 MiB chunks, quick to write


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "run"
    write_synthetic_bag(path, SECONDS)
    return path


def _generated_hash(type_name: str) -> str | None:
    package, _, name = type_name.split("/")
    for base in bag_types.interface_dirs():
        candidate = base / package / "msg" / f"{name}.json"
        if candidate.is_file():
            return json.loads(candidate.read_text())["type_hashes"][0]["hash_string"]
    return None


def test_bag_is_rosbag2_v9_mcap_with_metadata_qos_and_type_hashes(bag):
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == ["run.mcap"]
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert set(topics) == {topic for topic, _ in TOPICS.values()}
    for topic, msgtype in TOPICS.values():
        entry = topics[topic]["topic_metadata"]
        assert entry["type"] == msgtype
        assert entry["offered_qos_profiles"][0]["reliability"] == "reliable"
        generated = _generated_hash(msgtype)
        assert generated is not None, f"no generated JSON for {msgtype}: build nanopos_msgs"
        assert entry["type_description_hash"] == generated  # rosidl's own RIHS01 hash
    assert topics["/x/reference"]["message_count"] == int(SECONDS * 1000)


def test_rosbags_reader_reads_every_message_back(bag):
    from rosbags.rosbag2 import Reader

    store = bag_types.typestore()
    with Reader(bag) as reader:
        counts: dict[str, int] = {}
        positions = []
        for connection, _timestamp, raw in reader.messages():
            message: Any = store.deserialize_cdr(raw, connection.msgtype)
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
            if connection.topic == "/x/reference":
                positions.append(message.position)
        assert counts == {c.topic: c.msgcount for c in reader.connections}
    loop = SyntheticLoop(SyntheticConfig())
    expected = np.concatenate([loop.frame()["r"] for _ in range(len(positions))])
    np.testing.assert_array_equal(np.concatenate(positions), expected)  # bit-exact round trip


def test_mcap_reader_with_ros2_support_decodes_every_message(bag):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    decoded: dict[str, int] = {}
    with open(bag / "run.mcap", "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for schema, channel, _message, ros_msg in reader.iter_decoded_messages():
            assert schema is not None and schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            decoded[channel.topic] = decoded.get(channel.topic, 0) + 1
            if channel.topic == "/x/measurement":
                assert len(ros_msg.displacement) == 100 and ros_msg.sample_rate_hz == 1e5
        stats = summary.statistics
        assert sum(decoded.values()) == stats.message_count
        assert set(decoded) == {topic for topic, _ in TOPICS.values()}


def test_read_topics_concatenates_frames_with_sample_times(bag):
    data = read_topics(bag, ["/x/reference", "/x/measurement", "/x/estimates"])
    reference = data["/x/reference"]
    n = int(SECONDS * 1e5)
    assert reference.is_frame and reference.samples["position"].shape == (n,)
    np.testing.assert_array_equal(reference.sample_index, np.arange(n))
    np.testing.assert_allclose(reference.time_s[:3], [0.0, 1e-5, 2e-5])
    assert reference.missing_samples == 0
    measurement = data["/x/measurement"]
    assert np.all(np.isfinite(measurement.samples["displacement"]))
    estimates = data["/x/estimates"].named_series()
    assert set(estimates) == {"b0", "f0_hz"}
    assert estimates["f0_hz"][-1] == pytest.approx(2000.0, rel=0.01)  # converged after 5 time constants


def test_info_reports_duration_topics_types_and_counts(bag):
    info = bag_info(bag)
    assert info.complete and not info.notes
    assert info.topic("/x/measurement").count == int(SECONDS * 1000)
    assert info.topic("/x/measurement").type == "nanopos_msgs/msg/StageMeasurementFrame"
    assert info.duration_s == pytest.approx(SECONDS - 1e-3, abs=1e-6)  # first to last log time


def test_bag_without_metadata_and_footer_is_recovered_and_reindexed(bag, tmp_path):
    damaged = tmp_path / "run"
    shutil.copytree(bag, damaged)
    (damaged / "metadata.yaml").unlink()
    mcap = damaged / "run.mcap"
    os.truncate(mcap, int(mcap.stat().st_size * 0.6))  # cut through a chunk: summary and footer gone
    info = bag_info(damaged)
    assert not info.complete and any("metadata.yaml" in n for n in info.notes)
    recovered = info.topic("/x/reference").count
    assert 0 < recovered < int(SECONDS * 1000)
    assert info.topic("/x/reference").type_hash == _generated_hash("nanopos_msgs/msg/ReferenceFrame")
    frames = read_topics(damaged, ["/x/reference"])["/x/reference"]
    assert frames.count == recovered and frames.missing_samples == 0

    fixed = reindex(damaged)
    assert fixed.complete and fixed.topic("/x/reference").count == recovered
    assert (damaged / "run.mcap.damaged").is_file() and (damaged / "metadata.yaml").is_file()
    from rosbags.rosbag2 import Reader

    with Reader(damaged) as reader:  # an independent reader accepts the reindexed bag
        assert sum(1 for _ in reader.messages()) == fixed.message_count


def test_writer_killed_mid_run_leaves_a_readable_prefix(tmp_path):
    path = tmp_path / "killed"
    script = textwrap.dedent(f"""
        import os, signal, time
        from nanopos_tools.bags.synthetic import SyntheticConfig, TOPICS, synthetic_messages
        from nanopos_tools.bags.writer import BagWriter
        from nanopos_tools.bags import types
        store = types.typestore()
        writer = BagWriter({str(path)!r}, flush_interval_s=0.05, store=store)
        for topic, msgtype in TOPICS.values():
            writer.add_topic(topic, msgtype)
        for i, (topic, _t, stamp, data) in enumerate(synthetic_messages(SyntheticConfig(), 400, store)):
            writer.write(topic, stamp, data)
            if topic == "/x/reference" and i > 600:
                time.sleep(0.001)
        writer.flush()
        time.sleep(0.2)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    src = str(Path(__file__).resolve().parents[1])
    result = subprocess.run([sys.executable, "-c", script], env=dict(os.environ, PYTHONPATH=src), timeout=60)
    assert result.returncode == -9
    assert not (path / "metadata.yaml").exists()
    info = bag_info(path)
    assert not info.complete
    assert info.topic("/x/reference").count == 400  # flushed before the kill: nothing lost
    assert list(iter_raw(path, ["/x/stage_events"]))  # the mid-run event is there


def test_not_a_bag_is_a_clear_error(tmp_path):
    with pytest.raises(BagError, match="no such bag"):
        bag_info(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="no .mcap file"):
        bag_info(tmp_path / "empty")
