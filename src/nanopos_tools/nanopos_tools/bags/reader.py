"""Reading rosbag2 MCAP bags without ROS: info, raw messages, and frames as numpy arrays.

`bag_info(path)` summarises a bag (duration, topics, types, counts, QoS, type hashes) from
`metadata.yaml` when the bag was closed properly, and otherwise by scanning the MCAP data
(`mcap_scan`), which also works for a bag whose recorder was killed: no `metadata.yaml`, no MCAP
summary or footer, a half-written last chunk. Such a bag is reported with `complete=False` and a
note saying what was missing; `reindex(path)` rewrites it into a complete bag that any rosbag2
reader opens (like `ros2 bag reindex`), keeping the damaged file as `<name>.mcap.damaged`.

`read_topics(path)` decodes messages with a rosbags type store (the bag's own schemas, so no
installed interfaces are needed) and concatenates frames (messages with `first_sample`,
`sample_rate_hz` and per-sample arrays) into one array per field with a sample index and
sample times `k / fs`; other messages become per-message arrays.
"""
from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.typesys.store import Typestore

from nanopos_tools.bags import mcap_scan
from nanopos_tools.bags import types as bag_types

Progress = Callable[[int, int], None]  # (bytes done, bytes total)


class BagError(Exception):
    """The path is not a readable bag (the message says why)."""


@dataclass(frozen=True)
class TopicInfo:
    name: str
    type: str
    count: int
    type_hash: str = ""
    serialization_format: str = "cdr"
    offered_qos_profiles: tuple[dict[str, Any], ...] = ()


@dataclass(frozen=True)
class BagInfo:
    """What `nanopos bag info` prints."""

    path: Path
    files: tuple[Path, ...]
    version: int
    storage_identifier: str
    start_ns: int
    end_ns: int
    message_count: int
    topics: tuple[TopicInfo, ...]
    complete: bool = True
    notes: tuple[str, ...] = ()
    size_bytes: int = 0

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) * 1e-9

    def topic(self, name: str) -> TopicInfo:
        for info in self.topics:
            if info.name == name:
                return info
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path), "files": [str(f) for f in self.files], "version": self.version,
            "storage_identifier": self.storage_identifier, "size_bytes": self.size_bytes,
            "start_ns": self.start_ns, "end_ns": self.end_ns, "duration_s": self.duration_s,
            "message_count": self.message_count, "complete": self.complete, "notes": list(self.notes),
            "topics": [dataclasses.asdict(t) | {"offered_qos_profiles": list(t.offered_qos_profiles)}
                       for t in self.topics],
        }


def bag_files(path: str | Path) -> list[Path]:
    """The MCAP files of a bag directory (from metadata.yaml, else every `*.mcap`), or the file itself."""
    path = Path(path)
    if path.is_file():
        if path.name == "metadata.yaml":
            return bag_files(path.parent)
        return [path]
    if not path.is_dir():
        raise BagError(f"{path}: no such bag (not a directory or .mcap file)")
    meta = _load_metadata(path)
    if meta is not None:
        files = [path / name for name in meta.get("relative_file_paths", [])]
        if files and all(f.is_file() for f in files):
            return files
    files = sorted(p for p in path.glob("*.mcap") if p.is_file())
    if not files:
        raise BagError(f"{path}: no .mcap file in the bag directory")
    return files


def _load_metadata(path: Path) -> dict[str, Any] | None:
    meta_path = path / "metadata.yaml"
    if not meta_path.is_file():
        return None
    try:
        data = yaml.safe_load(meta_path.read_text())
        return dict(data["rosbag2_bagfile_information"])
    except (yaml.YAMLError, KeyError, TypeError):
        return None


def _qos_list(value: Any) -> tuple[dict[str, Any], ...]:
    if isinstance(value, str):  # version <= 8 wrote a YAML string
        value = yaml.safe_load(value) if value.strip() else []
    return tuple(value or ())


def qos_from_dict(data: dict[str, Any]) -> Qos:
    """A metadata.yaml QoS entry as a rosbags `Qos` (to copy it into another bag)."""
    def time(name: str) -> QosTime:
        t = data.get(name) or {}
        return QosTime(int(t.get("sec", 0x7FFFFFFF)), int(t.get("nsec", 0xFFFFFFFF)))

    def enum(kind: Any, name: str, default: str) -> Any:
        value = data.get(name, default)
        if isinstance(value, int):
            return kind(value)
        return kind[str(value).upper()]

    return Qos(enum(QosHistory, "history", "keep_last"), int(data.get("depth", 0)),
               enum(QosReliability, "reliability", "reliable"), enum(QosDurability, "durability", "volatile"),
               time("deadline"), time("lifespan"), enum(QosLiveliness, "liveliness", "automatic"),
               time("liveliness_lease_duration"), bool(data.get("avoid_ros_namespace_conventions", False)))


def _is_complete_file(path: Path) -> bool:
    size = path.stat().st_size
    if size < 16:
        return False
    with path.open("rb") as handle:
        handle.seek(size - 8)
        return handle.read(8) == mcap_scan.MAGIC


def bag_info(path: str | Path, progress: Progress | None = None) -> BagInfo:
    """Summarise a bag; recovers what it can from a bag whose writer died (see module doc)."""
    path = Path(path)
    files = bag_files(path)
    bag_dir = path if path.is_dir() else path.parent
    meta = _load_metadata(bag_dir) if path.is_dir() else None
    complete_files = all(_is_complete_file(f) for f in files)
    size = sum(f.stat().st_size for f in files)
    if meta is not None and complete_files:
        topics = tuple(
            TopicInfo(t["topic_metadata"]["name"], t["topic_metadata"]["type"], int(t["message_count"]),
                      t["topic_metadata"].get("type_description_hash", ""),
                      t["topic_metadata"].get("serialization_format", "cdr"),
                      _qos_list(t["topic_metadata"].get("offered_qos_profiles")))
            for t in meta.get("topics_with_message_count", []))
        start = int(meta["starting_time"]["nanoseconds_since_epoch"])
        return BagInfo(path, tuple(files), int(meta.get("version", 0)), meta.get("storage_identifier", "mcap"),
                       start, start + int(meta["duration"]["nanoseconds"]), int(meta.get("message_count", 0)),
                       topics, True, (), size)
    return _scan_info(path, files, meta, progress, size)


def _scan_info(path: Path, files: list[Path], meta: dict[str, Any] | None, progress: Progress | None,
               size: int) -> BagInfo:
    counts: dict[str, int] = {}
    channels: dict[str, tuple[mcap_scan.McapChannel, mcap_scan.McapSchema | None]] = {}
    start, end = 2**63 - 1, 0
    notes = []
    if meta is None:
        notes.append("metadata.yaml missing or unreadable: topics and counts recovered from the MCAP data")
    complete = True
    done = 0
    for file in files:
        state = mcap_scan.ScanState(file)
        base = done
        for channel, log_time, _data in mcap_scan.scan(
                file, state, progress=_offset_progress(progress, base, size)):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            start = min(start, log_time)
            end = max(end, log_time)
        done += state.size
        for channel in state.channels.values():
            channels.setdefault(channel.topic, (channel, state.schemas.get(channel.schema_id)))
        if not state.complete:
            complete = False
            notes.append(f"{file.name}: {state.damage} at byte {state.damaged_at} of {state.size}; "
                         f"messages before it were recovered (`nanopos bag reindex` rewrites the bag)")
    recorded = _recorded_topic_metadata(meta, files)
    topics = []
    store = None
    for topic, (channel, schema) in channels.items():
        known = recorded.get(topic, {})
        type_hash = known.get("type_description_hash") or channel.metadata.get("topic_type_hash", "")
        if not type_hash and schema is not None and schema.encoding == "ros2msg":
            store = store or bag_types.typestore()
            try:
                bag_types.register_msgdef(store, schema.name, schema.data.decode())
                type_hash = bag_types.type_hash(store, schema.name)
            except Exception:  # noqa: BLE001 - a schema rosbags cannot parse leaves the hash unknown
                type_hash = ""
        qos = known.get("offered_qos_profiles")
        if qos is None:
            qos = channel.metadata.get("offered_qos_profiles", "")
        topics.append(TopicInfo(topic, schema.name if schema else known.get("type", ""), counts.get(topic, 0),
                                type_hash, channel.message_encoding or "cdr", _qos_list(qos)))
    if start > end:
        start = end = 0
    return BagInfo(path, tuple(files), int((meta or {}).get("version", 9)), "mcap", start, end,
                   sum(counts.values()), tuple(topics), complete and meta is not None, tuple(notes), size)


def _recorded_topic_metadata(meta: dict[str, Any] | None, files: list[Path]) -> dict[str, dict[str, Any]]:
    """Topic metadata from metadata.yaml, else from the rosbag2 metadata record inside the MCAP."""
    if meta is None:
        for file in files:
            state = mcap_scan.ScanState(file)
            for _ in mcap_scan.scan(file, state, want=lambda _c: False):
                pass
            text = state.metadata.get("rosbag2", {}).get("serialized_metadata")
            if text:
                meta = yaml.safe_load(text)
                break
    out = {}
    for entry in (meta or {}).get("topics_with_message_count", []):
        topic = entry.get("topic_metadata", {})
        out[topic.get("name", "")] = topic
    return out


def _offset_progress(progress: Progress | None, base: int, total: int) -> Callable[[int], None] | None:
    """A per-file progress callback reporting the position within the whole bag."""
    if progress is None:
        return None
    return lambda position: progress(base + position, total)


@dataclass(frozen=True)
class RawMessage:
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


def iter_raw(path: str | Path, topics: Iterable[str] | None = None,
             progress: Progress | None = None) -> Iterator[RawMessage]:
    """Every (complete) message of the bag in file order, serialized; optionally only `topics`."""
    files = bag_files(path)
    total = sum(f.stat().st_size for f in files)
    wanted = set(topics) if topics is not None else None
    done = 0
    for file in files:
        state = mcap_scan.ScanState(file)
        base = done
        for channel, log_time, data in mcap_scan.scan(
                file, state, want=(lambda c: c.topic in wanted) if wanted is not None else None,
                progress=_offset_progress(progress, base, total)):
            schema = state.schemas.get(channel.schema_id)
            yield RawMessage(channel.topic, schema.name if schema else "", log_time, data)
        done += state.size


class Decoder:
    """CDR → rosbags message objects, with types registered from the bag's own schemas."""

    def __init__(self, store: Typestore | None = None) -> None:
        self.store = store if store is not None else bag_types.typestore()
        self._checked: set[str] = set()

    def learn(self, schema: mcap_scan.McapSchema | None) -> None:
        if schema is None or schema.name in self._checked:
            return
        self._checked.add(schema.name)
        name = bag_types.normalize_type(schema.name)
        if name not in self.store.fielddefs and schema.encoding == "ros2msg":
            bag_types.register_msgdef(self.store, name, schema.data.decode())

    def decode(self, data: bytes, msgtype: str) -> Any:
        return self.store.deserialize_cdr(data, bag_types.normalize_type(msgtype))


def read_messages(path: str | Path, topics: Iterable[str] | None = None,
                  progress: Progress | None = None) -> Iterator[tuple[str, str, int, Any]]:
    """(topic, type, log_time_ns, decoded message) for every message, decoded with rosbags."""
    decoder = Decoder()
    files = bag_files(path)
    total = sum(f.stat().st_size for f in files)
    wanted = set(topics) if topics is not None else None
    done = 0
    for file in files:
        state = mcap_scan.ScanState(file)
        base = done
        for channel, log_time, data in mcap_scan.scan(
                file, state, want=(lambda c: c.topic in wanted) if wanted is not None else None,
                progress=_offset_progress(progress, base, total)):
            schema = state.schemas.get(channel.schema_id)
            decoder.learn(schema)
            msgtype = schema.name if schema else ""
            yield channel.topic, msgtype, log_time, decoder.decode(data, msgtype)
        done += state.size


# -- frames as arrays ---------------------------------------------------------------------------
@dataclass
class TopicData:
    """One topic's messages as arrays.

    Per message: `log_time_ns`, `stamp_s` (header stamp, NaN without a header), `scalars` (numeric
    fields, nested ones dotted: `status`), `values` (everything else: strings, string arrays,
    nested sequences, as lists). For frames (messages with `first_sample`, `sample_rate_hz` and
    float arrays): `samples[field]` concatenated over frames in sample order, `sample_index` (k)
    and `time_s` = k / fs; frames seen twice are kept once, and `missing_samples` counts the gaps.
    """

    topic: str
    msgtype: str
    log_time_ns: np.ndarray
    stamp_s: np.ndarray
    scalars: dict[str, np.ndarray] = field(default_factory=dict)
    values: dict[str, list[Any]] = field(default_factory=dict)
    samples: dict[str, np.ndarray] = field(default_factory=dict)
    sample_index: np.ndarray | None = None
    sample_rate_hz: float | None = None
    frame_lengths: np.ndarray | None = None

    @property
    def count(self) -> int:
        return int(self.log_time_ns.size)

    @property
    def is_frame(self) -> bool:
        return self.sample_index is not None

    @property
    def time_s(self) -> np.ndarray:
        if self.sample_index is None or not self.sample_rate_hz:
            raise ValueError(f"{self.topic} is not a frame topic")
        return self.sample_index / self.sample_rate_hz

    @property
    def missing_samples(self) -> int:
        if self.sample_index is None or self.sample_index.size == 0:
            return 0
        span = int(self.sample_index[-1] - self.sample_index[0] + 1)
        return span - int(self.sample_index.size)

    def named_series(self, names_field: str = "names", values_field: str = "values") -> dict[str, np.ndarray]:
        """Per-name traces of a names/values message (ParameterEstimates): NaN where a name is absent."""
        names_per_message = self.values.get(names_field, [])
        values_per_message = self.values.get(values_field, [])
        order: list[str] = []
        for names in names_per_message:
            for name in names:
                if name not in order:
                    order.append(name)
        out = {name: np.full(self.count, np.nan) for name in order}
        for i, (names, values) in enumerate(zip(names_per_message, values_per_message, strict=False)):
            for name, value in zip(names, values, strict=False):
                out[name][i] = value
        return out


class _TopicCollector:
    def __init__(self, topic: str, msgtype: str) -> None:
        self.topic, self.msgtype = topic, msgtype
        self.log_times: list[int] = []
        self.stamps: list[float] = []
        self.scalars: dict[str, list[float]] = {}
        self.values: dict[str, list[Any]] = {}
        self.frames: dict[str, list[np.ndarray]] = {}
        self.first_samples: list[int] = []
        self.lengths: list[int] = []
        self.rate: float | None = None
        self._layout: tuple[list[str], list[str], list[str], bool] | None = None

    def _classify(self, message: Any) -> tuple[list[str], list[str], list[str], bool]:
        numeric, arrays, other = [], [], []
        names = [f.name for f in dataclasses.fields(message) if not f.name.startswith("__")]
        is_frame = "first_sample" in names and "sample_rate_hz" in names
        for name in names:
            if name == "header":
                continue
            value = getattr(message, name)
            if isinstance(value, np.ndarray) and value.dtype.kind in "fiu" and is_frame:
                arrays.append(name)
            elif isinstance(value, (bool, int, float, np.number)):
                numeric.append(name)
            else:
                other.append(name)
        return numeric, arrays, other, is_frame

    def add(self, log_time: int, message: Any) -> None:
        if self._layout is None:
            self._layout = self._classify(message)
        numeric, arrays, other, is_frame = self._layout
        self.log_times.append(log_time)
        header = getattr(message, "header", None)
        self.stamps.append(header.stamp.sec + header.stamp.nanosec * 1e-9 if header is not None else np.nan)
        for name in numeric:
            self.scalars.setdefault(name, []).append(getattr(message, name))
        for name in other:
            value = getattr(message, name)
            self.values.setdefault(name, []).append(value.tolist() if isinstance(value, np.ndarray) else value)
        if is_frame:
            length = max((getattr(message, name).size for name in arrays), default=0)
            self.first_samples.append(int(message.first_sample))
            self.lengths.append(length)
            self.rate = self.rate or float(message.sample_rate_hz)
            for name in arrays:
                value = getattr(message, name)
                if value.size != length:  # an unused channel (empty array): NaN for its samples
                    value = np.full(length, np.nan)
                self.frames.setdefault(name, []).append(value)

    def result(self) -> TopicData:
        data = TopicData(self.topic, self.msgtype, np.asarray(self.log_times, dtype=np.int64),
                         np.asarray(self.stamps, dtype=float),
                         {k: np.asarray(v) for k, v in self.scalars.items()}, dict(self.values))
        if self._layout is not None and self._layout[3]:
            starts = np.asarray(self.first_samples, dtype=np.int64)
            lengths = np.asarray(self.lengths, dtype=np.int64)
            keep = _unique_frames(starts)
            order = keep[np.argsort(starts[keep], kind="stable")]
            data.sample_rate_hz = self.rate
            data.frame_lengths = lengths[order]
            offsets = np.repeat(starts[order], lengths[order])
            within = np.arange(offsets.size) - np.repeat(np.cumsum(lengths[order]) - lengths[order], lengths[order])
            data.sample_index = offsets + within
            for name, chunks in self.frames.items():
                data.samples[name] = (np.concatenate([chunks[i] for i in order]) if len(order)
                                      else np.zeros(0))
        return data


def _unique_frames(starts: np.ndarray) -> np.ndarray:
    """Indices of the first occurrence of each first_sample (a bag played twice into a recorder)."""
    _, first = np.unique(starts, return_index=True)
    return np.sort(first)


def read_topics(path: str | Path, topics: Iterable[str] | None = None,
                progress: Progress | None = None) -> dict[str, TopicData]:
    """Decode the bag's messages into `TopicData` per topic (only `topics` if given)."""
    collectors: dict[str, _TopicCollector] = {}
    for topic, msgtype, log_time, message in read_messages(path, topics, progress):
        collector = collectors.get(topic)
        if collector is None:
            collector = collectors[topic] = _TopicCollector(topic, msgtype)
        collector.add(log_time, message)
    return {topic: c.result() for topic, c in collectors.items()}


# -- recovery ------------------------------------------------------------------------------------
def reindex(path: str | Path) -> BagInfo:
    """Rewrite a bag whose writer died into a complete one (MCAP summary + footer + metadata.yaml).

    Every complete message is copied with its log time, topic, type, definition, type hash and
    offered QoS; the original MCAP file is kept beside it as `<name>.mcap.damaged`. A complete
    bag is left as it is."""
    from nanopos_tools.bags.writer import BagWriter

    path = Path(path)
    if not path.is_dir():
        raise BagError(f"{path}: reindex needs a bag directory")
    info = bag_info(path)
    if info.complete:
        return info
    files = bag_files(path)
    staging = path / ".reindex"
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir()
    target = staging / path.name
    topics = {t.name: t for t in info.topics}
    schemas: dict[str, str] = {}
    with BagWriter(target, flush_interval_s=1e9) as writer:
        for file in files:
            state = mcap_scan.ScanState(file)
            for channel, log_time, data in mcap_scan.scan(file, state):
                if not writer.has_topic(channel.topic):
                    schema = state.schemas.get(channel.schema_id)
                    topic = topics[channel.topic]
                    msgtype = schema.name if schema else topic.type
                    msgdef = schema.data.decode() if schema else None
                    schemas[channel.topic] = msgtype
                    writer.add_topic(channel.topic, msgtype, [qos_from_dict(q) for q in topic.offered_qos_profiles],
                                     type_hash=topic.type_hash or None, msgdef=msgdef if topic.type_hash else None)
                writer.write(channel.topic, log_time, data)
    for file in files:
        file.rename(file.with_name(file.name + ".damaged"))
    for produced in target.iterdir():
        produced.rename(path / produced.name)
    shutil.rmtree(staging)
    return bag_info(path)
