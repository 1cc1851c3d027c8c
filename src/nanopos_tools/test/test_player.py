"""The player node and `nanopos bag play` (issue 12, item 2): a synthetic bag is played into the
recorder, and the recorded copy is compared with the original: the same bytes in the same order,
with the recorded timing scaled by the rate, and /clock following the bag time."""
import signal
import sys
from pathlib import Path

import numpy as np
import pytest

from nanopos_tools.bags import bag_info, iter_raw, read_topics
from nanopos_tools.bags.synthetic import write_synthetic_bag

pytestmark = pytest.mark.ros
TOPICS = ["/x/reference", "/x/measurement", "/x/actuation", "/x/loop_statistics", "/x/estimates"]


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    path = tmp_path_factory.mktemp("play") / "original"
    write_synthetic_bag(path, 1.0)  # 1000 frames per frame topic over 1 s of log time
    return path


def _record_playback(session, original: Path, output: Path, *play_args: str, topics=TOPICS):
    recorder = session.start([sys.executable, "-m", "nanopos_tools.cli.main", "bag", "record", *topics,
                              "-o", str(output)], name="recorder")
    assert recorder.wait_for_output("recording to", 20), recorder.output()
    played = session.nanopos("bag", "play", str(original), "--wait-for-subscribers", "1", "--delay", "0.5",
                             "--topics", *[t for t in topics if t != "/clock"], *play_args, timeout_s=120)
    assert played.returncode == 0, played.stderr
    recorder.signal(signal.SIGINT)
    assert recorder.process.wait(timeout=20) == 0, recorder.output()
    return played


def _payloads(path: Path, topic: str) -> list[bytes]:
    return [m.data for m in iter_raw(path, [topic])]


def _same_cdr(replayed: list[bytes], recorded: list[bytes]) -> bool:
    """Equal bytes, except that DDS pads a payload to a multiple of 4 bytes with zeros (rosbags'
    serializer does not): the replayed message is the recorded one plus at most 3 zero bytes."""
    if len(replayed) != len(recorded):
        return False
    for a, b in zip(replayed, recorded, strict=True):
        if not (a[:len(b)] == b and len(a) - len(b) < 4 and not a[len(b):].strip(b"\0")):
            return False
    return True


def test_play_republishes_every_message_unchanged_at_recorded_pace_with_clock(ros_session, original, tmp_path):
    copy = tmp_path / "copy"
    played = _record_playback(ros_session, original, copy, "--clock", "100", topics=[*TOPICS, "/clock"])
    assert "played" in played.stderr
    for topic in TOPICS:
        assert _same_cdr(_payloads(copy, topic), _payloads(original, topic)), topic
    source, replay = bag_info(original), bag_info(copy)
    frames = read_topics(copy, ["/x/reference", "/clock"])
    arrival = frames["/x/reference"].log_time_ns
    assert (arrival[-1] - arrival[0]) * 1e-9 == pytest.approx(source.duration_s, rel=0.25)  # loaded CI machine
    clock = frames["/clock"].values["clock"]
    clock_ns = np.array([c.sec * 10**9 + c.nanosec for c in clock])
    assert np.all(np.diff(clock_ns) >= 0)
    assert clock_ns[0] >= source.start_ns and clock_ns[-1] == source.end_ns
    assert clock_ns.size >= 50  # 100 Hz of bag time over 1 s, minus what the recorder saw late
    assert replay.topic("/x/reference").count == 1000


def test_rate_scales_the_timing(ros_session, original, tmp_path):
    copy = tmp_path / "fast"
    _record_playback(ros_session, original, copy, "--rate", "4", topics=["/x/reference"])
    arrival = read_topics(copy, ["/x/reference"])["/x/reference"].log_time_ns
    assert arrival.size == 1000
    span = (arrival[-1] - arrival[0]) * 1e-9
    assert span == pytest.approx(bag_info(original).duration_s / 4, rel=0.35)  # 0.25 s, scheduling jitter


@pytest.mark.slow  # ~25 s: the closing acknowledgements of small topics wait for DDS heartbeats
def test_as_fast_as_possible_loses_nothing(ros_session, original, tmp_path):
    copy = tmp_path / "afap"
    _record_playback(ros_session, original, copy, "--as-fast-as-possible")
    for topic in TOPICS:
        assert len(_payloads(copy, topic)) == len(_payloads(original, topic)), topic
    samples = read_topics(copy, ["/x/measurement"])["/x/measurement"]
    assert samples.missing_samples == 0


def test_play_of_a_missing_bag_is_a_one_line_error(ros_session, tmp_path):
    result = ros_session.nanopos("bag", "play", str(tmp_path / "nothing"))
    assert result.returncode == 1 and "no such bag" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
