"""The recorder node and `nanopos bag record|info` over DDS (issue 12, items 1 and 2)."""
import json
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from nanopos_tools.bags import bag_info, read_topics

pytestmark = pytest.mark.ros
PUBLISHER = str(Path(__file__).parent / "frame_publisher.py")
FRAME_TOPICS = ["/x/reference", "/x/measurement", "/x/actuation"]


def _start_recorder(session, output: Path, *extra: str, topics=tuple(FRAME_TOPICS)):
    recorder = session.start([sys.executable, "-m", "nanopos_tools.cli.main", "bag", "record", *topics,
                              "-o", str(output), *extra], name="recorder")
    assert recorder.wait_for_output("recording to", 20), recorder.output()
    return recorder


def _publish(session, frames: int, *extra: str):
    # keep-last 1000 on the publisher: a subscriber stalled by a loaded machine for up to a second
    # loses nothing (the writer's history, not the reader's, decides; see the report)
    return session.start([sys.executable, PUBLISHER, "--frames", str(frames), "--depth", "1000", *extra],
                         name="frame_publisher")


def _published(publisher, timeout_s: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for line in publisher.output().splitlines():
            if line.startswith('{"published"'):
                return json.loads(line)
        if not publisher.alive():
            break
        time.sleep(0.1)
    raise AssertionError(publisher.output())


def _wait_recorded(path: Path, recorder, count: int, timeout_s: float = 20.0) -> None:
    """Wait until the bag on disk holds `count` messages (the recorder flushes periodically)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and recorder.alive():
        time.sleep(0.5)
        try:
            if sum(t.count for t in bag_info(path).topics) >= count:
                return
        except Exception:  # noqa: BLE001 - the first chunk may not be on disk yet
            pass


def test_no_frame_lost_at_1khz_and_sigint_finalises_the_bag(ros_session, tmp_path):
    output = tmp_path / "run"
    recorder = _start_recorder(ros_session, output,
                               topics=(*FRAME_TOPICS, "/x/estimates", "/x/loop_statistics"))
    publisher = _publish(ros_session, 3000, "--extras")  # 3 s of 1 kHz frames of 100 samples
    summary = _published(publisher)
    _wait_recorded(output, recorder, sum(summary["published"].values()))
    recorder.signal(signal.SIGINT)
    assert recorder.process.wait(timeout=20) == 0, recorder.output()
    assert (output / "metadata.yaml").is_file(), recorder.output()
    info = bag_info(output)
    assert info.complete
    recorded = {t.name: t.count for t in info.topics}
    for topic, count in summary["published"].items():
        assert recorded.get(topic) == count, f"{topic}: published {count}, recorded {recorded.get(topic)}"
    frames = read_topics(output, FRAME_TOPICS)
    for topic in FRAME_TOPICS:
        index = frames[topic].sample_index
        assert frames[topic].missing_samples == 0 and index is not None
        assert index[-1] == summary["last_sample"] + 99
    hashes = {t.name: t.type_hash for t in info.topics}
    assert all(h.startswith("RIHS01_") for h in hashes.values())
    assert info.topic("/x/reference").offered_qos_profiles[0]["reliability"] == "reliable"


def test_sigterm_finalises_and_bag_info_json(ros_session, tmp_path):
    output = tmp_path / "term"
    recorder = _start_recorder(ros_session, output)
    publisher = _publish(ros_session, 500)
    summary = _published(publisher)
    _wait_recorded(output, recorder, 3 * 500)
    recorder.signal(signal.SIGTERM)
    assert recorder.process.wait(timeout=20) == 0, recorder.output()
    result = ros_session.nanopos("bag", "info", str(output), "--json", check=True)
    info = json.loads(result.stdout)
    assert info["complete"] is True and info["version"] == 9 and info["storage_identifier"] == "mcap"
    counts = {t["name"]: t["count"] for t in info["topics"]}
    assert counts == summary["published"]
    assert 0.3 < info["duration_s"] < 5.0  # 0.5 s of frames at 1 kHz, paced by a loaded machine
    text = ros_session.nanopos("bag", "info", str(output), check=True).stdout
    assert "nanopos_msgs/msg/StageMeasurementFrame" in text and "count: 500" in text


def test_after_sigkill_what_was_written_is_readable_and_reindexable(ros_session, tmp_path):
    output = tmp_path / "killed"
    recorder = _start_recorder(ros_session, output, "--flush-interval", "0.1")
    publisher = _publish(ros_session, 2000)
    assert publisher.wait_for_output("frame publisher ready", 20)
    assert recorder.wait_for_output("subscribed to /x/reference", 30), recorder.output()
    time.sleep(1.5)  # mid-run
    recorder.signal(signal.SIGKILL)
    recorder.process.wait(timeout=10)
    assert not (output / "metadata.yaml").exists()
    result = ros_session.nanopos("bag", "info", str(output), "--json", check=True)
    info = json.loads(result.stdout)
    assert info["complete"] is False and info["notes"]
    counts = {t["name"]: t["count"] for t in info["topics"]}
    assert set(counts) == set(FRAME_TOPICS) and min(counts.values()) > 200  # > 0.2 s of the 1.5 s survived
    frames = read_topics(output, ["/x/reference"])["/x/reference"]
    assert frames.missing_samples == 0 and frames.sample_index is not None  # a prefix: complete frames, no holes
    np.testing.assert_array_equal(np.diff(frames.sample_index), 1)
    fixed = ros_session.nanopos("bag", "reindex", str(output), "--json", check=True)
    assert json.loads(fixed.stdout)["complete"] is True and (output / "metadata.yaml").is_file()


def test_record_needs_topics_or_all(ros_session, tmp_path):
    result = ros_session.nanopos("bag", "record", "-o", str(tmp_path / "x"))
    assert result.returncode == 1 and "topics" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
