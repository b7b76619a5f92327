"""rosbag2 directory bags (``metadata.yaml`` + ``.mcap`` files): writing with splits, and reading
that survives truncation. Pure module (rosbags, no rclpy).

Writing (:class:`BagWriter`) goes through :class:`rosbags.rosbag2.Writer` (metadata version 9,
MCAP storage) — its connection handling, definition embedding and QoS serialisation — with the
storage swapped for :class:`~mobi_bag.mcap_io.ChunkedMcapWriter` and the file rotated on split:
files are ``<bag>_<i>.mcap`` like rosbag2's, each self-contained (schemas and channels repeated).
``metadata.yaml`` is written when the bag is closed; until then the ``.mcap`` files alone describe
the bag (channel metadata carries ``offered_qos_profiles`` as in rosbag2).

Reading (:func:`open_bag`) takes a bag directory (with or without ``metadata.yaml``) or one ``.mcap``
file, scans every file with :func:`~mobi_bag.mcap_io.scan_mcap`, and yields messages in log-time
order from the verified chunks only. Damage is reported, with file and offset, in ``Bag.problems``.
"""
from __future__ import annotations

import heapq
import re
from dataclasses import dataclass, field
from io import StringIO
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import yaml
from rosbags.interfaces import ConnectionExtRosbag2, Qos
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2.errors import WriterError
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.rosbag2.errors import ReaderError

from .mcap_io import ChunkedMcapWriter, FileScan, Problem, read_chunk_messages, scan_mcap
from .types import TypeRegistry, UnknownTypeError

NS = 1_000_000_000


class BagError(ValueError):
    """A bag that cannot be opened or written; the message names the file and the problem."""


# ----------------------------------------------------------------------------------------------
# Writing


class _SplitWriter(Writer):
    """rosbags Writer whose storage is a chunked MCAP file, rotated by :meth:`split`."""

    def __init__(self, path: Path, chunk_size: int):
        super().__init__(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.chunk_size = chunk_size
        self.file_infos: list[dict] = []
        self._file_index = 0
        self._file_start = 2**63 - 1
        self._file_end = 0
        self._file_count = 0

    def _new_storage(self) -> ChunkedMcapWriter:
        name = f"{self.path.name}_{self._file_index}.mcap"
        return ChunkedMcapWriter(self.path / name, self.compression_mode, self.chunk_size)

    def open(self) -> None:
        try:
            self.path.mkdir(mode=0o755, parents=True)
        except FileExistsError:
            raise WriterError(f"{self.path} exists already, not overwriting.") from None
        self.storage = self._new_storage()

    def write(self, connection, timestamp: int, data) -> None:
        # rosbags' Writer.write checks ``connection in self.connections`` (a deep compare per
        # message); BagWriter only hands out its own connections, so write straight through.
        self.storage.write(connection, timestamp, data)
        self.counts[connection.id] += 1
        if timestamp < self.min_timestamp:
            self.min_timestamp = timestamp
        if timestamp > self.max_timestamp:
            self.max_timestamp = timestamp
        self._file_start = min(self._file_start, timestamp)
        self._file_end = max(self._file_end, timestamp)
        self._file_count += 1

    @property
    def file_message_count(self) -> int:
        return self._file_count

    @property
    def file_start(self) -> int:
        return self._file_start

    def _finish_file(self) -> None:
        st = self.storage
        start = self._file_start if self._file_count else 0
        info = {"path": st.path.name,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": max(0, self._file_end - self._file_start) if self._file_count else 0},
                "message_count": self._file_count}
        st.close(self.version, self._metadata_text([*self.file_infos, info]))
        self.file_infos.append(info)

    def split(self) -> None:
        old = self.storage
        self._finish_file()
        self._file_index += 1
        self._file_start, self._file_end, self._file_count = 2**63 - 1, 0, 0
        self.storage = self._new_storage()
        self.storage.copy_definitions_from(old)

    def metadata(self, files: list[dict]) -> dict:
        duration = max(0, self.max_timestamp - self.min_timestamp) if any(self.counts.values()) else 0
        start = self.min_timestamp if any(self.counts.values()) else 0
        comp_mode = "" if self.compression_mode in {CompressionMode.NONE, CompressionMode.STORAGE} \
            else self.compression_mode.name.lower()
        return {"rosbag2_bagfile_information": {
            "version": self.version,
            "storage_identifier": "mcap",
            "relative_file_paths": [f["path"] for f in files],
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": sum(self.counts.values()),
            "topics_with_message_count": [
                {"topic_metadata": {"name": c.topic, "type": c.msgtype,
                                    "serialization_format": c.ext.serialization_format,
                                    "offered_qos_profiles": dump_qos_v9(c.ext.offered_qos_profiles),
                                    "type_description_hash": c.digest},
                 "message_count": self.counts[c.id]}
                for c in self.connections if isinstance(c.ext, ConnectionExtRosbag2)],
            "compression_format": "" if not comp_mode else self.compression_format,
            "compression_mode": comp_mode,
            "files": files,
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": "jazzy",
        }}

    def _metadata_text(self, files: list[dict]) -> str:
        s = StringIO()
        yaml.safe_dump(self.metadata(files)["rosbag2_bagfile_information"], s, sort_keys=False)
        return s.getvalue().strip()

    def close(self) -> None:
        self._finish_file()
        self.storage = None
        tmp = self.metapath.with_suffix(".yaml.tmp")
        tmp.write_text(yaml.safe_dump(self.metadata(self.file_infos), sort_keys=False), "utf8")
        tmp.replace(self.metapath)


@dataclass
class TopicHandle:
    topic: str
    msgtype: str
    connection: object


class BagWriter:
    """Write a rosbag2 MCAP directory bag.

    Parameters
    ----------
    path : the bag directory to create (must not exist).
    compression : "none" or "zstd" (zstd chunk compression, rosbag2's MCAP "storage" compression).
    max_bytes : split to a new file when the current one reaches this size [bytes]; 0 = never.
    max_duration : split when a file spans this long in bag time [s]; 0 = never.
    chunk_size : close a chunk when it holds this many uncompressed bytes.
    registry : where message definitions come from (one is made when omitted).
    """

    def __init__(self, path: Path | str, *, compression: str = "none", max_bytes: int = 0,
                 max_duration: float = 0.0, chunk_size: int = 1 << 20,
                 registry: TypeRegistry | None = None):
        if compression not in ("none", "zstd"):
            raise BagError(f"compression must be 'none' or 'zstd', not {compression!r}")
        if max_bytes < 0 or max_duration < 0 or chunk_size <= 0:
            raise BagError("max_bytes and max_duration must be >= 0, chunk_size > 0")
        self.path = Path(path)
        self.registry = registry or TypeRegistry()
        self.max_bytes = int(max_bytes)
        self.max_duration_ns = int(max_duration * NS)
        try:
            self._w = _SplitWriter(self.path, chunk_size)
        except WriterError as e:
            raise BagError(str(e)) from None
        if compression == "zstd":
            self._w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        try:
            self._w.open()
        except (WriterError, OSError) as e:
            raise BagError(f"{self.path}: cannot create bag: {e}") from None
        self.topics: dict[str, TopicHandle] = {}
        self.closed = False

    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Qos] = (),
                  rihs01: str | None = None) -> TopicHandle:
        """Register a topic (embeds the type's definition). ``rihs01`` overrides the computed hash."""
        if topic in self.topics:
            return self.topics[topic]
        try:
            msgdef, h = self.registry.definition(msgtype)
        except UnknownTypeError as e:
            raise BagError(str(e)) from None
        msgtype = self.registry.ensure(msgtype)
        conn = self._w.add_connection(topic, msgtype, msgdef=msgdef, rihs01=rihs01 or h,
                                      offered_qos_profiles=list(offered_qos))
        handle = TopicHandle(topic, msgtype, conn)
        self.topics[topic] = handle
        return handle

    def write(self, handle: TopicHandle, t_ns: int, data: bytes) -> None:
        """Append one serialized (CDR) message stamped ``t_ns`` [ns]."""
        w = self._w
        if w.file_message_count and (
                (self.max_bytes and w.storage.size() >= self.max_bytes)
                or (self.max_duration_ns and t_ns - w.file_start >= self.max_duration_ns)):
            w.split()
        w.write(handle.connection, int(t_ns), data)

    def flush(self) -> None:
        """Put every message written so far on disk (closes the pending chunk)."""
        if self._w.storage is not None:
            self._w.storage.flush()

    def set_custom_data(self, key: str, value: str) -> None:
        self._w.set_custom_data(key, value)

    @property
    def files(self) -> list[Path]:
        names = [f["path"] for f in self._w.file_infos]
        if self._w.storage is not None:
            names.append(self._w.storage.path.name)
        return [self.path / n for n in names]

    @property
    def message_count(self) -> int:
        return sum(self._w.counts.values())

    def close(self) -> None:
        if not self.closed:
            self._w.close()
            self.closed = True

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ----------------------------------------------------------------------------------------------
# Reading


@dataclass
class TopicInfo:
    name: str
    type: str
    msgdef: str
    encoding: str
    offered_qos: list[Qos]
    type_hash: str = ""
    count: int = 0
    nbytes: int = 0
    first: int | None = None
    last: int | None = None

    @property
    def frequency(self) -> float:
        """Mean rate [Hz] = (count - 1) / (last - first); 0 with fewer than two messages."""
        if self.count < 2 or self.first is None or self.last is None or self.last <= self.first:
            return 0.0
        return (self.count - 1) * NS / (self.last - self.first)


def _natural_key(p: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]


@dataclass
class Bag:
    """A bag opened for reading. ``problems`` lists damage (file + offset) found while opening."""

    path: Path
    files: list[FileScan]
    topics: dict[str, TopicInfo]
    metadata: dict | None
    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    _channel_topic: dict[tuple[int, int], str] = field(default_factory=dict)

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    @property
    def start(self) -> int | None:
        firsts = [t.first for t in self.topics.values() if t.first is not None]
        return min(firsts) if firsts else None

    @property
    def end(self) -> int | None:
        lasts = [t.last for t in self.topics.values() if t.last is not None]
        return max(lasts) if lasts else None

    @property
    def damaged(self) -> bool:
        return bool(self.problems)

    @property
    def compression(self) -> str:
        comps = {c.compression for f in self.files for c in f.chunks}
        return ",".join(sorted(c or "none" for c in comps)) or "none"

    def messages(self, topics: Iterable[str] | None = None, start: int | None = None,
                 stop: int | None = None) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log time [ns], CDR bytes) in log-time order, ties in write order.

        ``start`` inclusive, ``stop`` exclusive [ns]. Chunks are decompressed lazily, only when
        the merge reaches them.
        """
        wanted = None if topics is None else set(topics)
        gens = []
        for fi, f in enumerate(self.files):
            ids = {cid for (i, cid), t in self._channel_topic.items()
                   if i == fi and (wanted is None or t in wanted)}
            for ci, ch in enumerate(f.chunks):
                if not any(ch.counts.get(c) for c in ids):
                    continue
                if start is not None and ch.stop < start:
                    continue
                if stop is not None and ch.start >= stop:
                    continue
                gens.append(self._chunk_gen(fi, ci, ch, ids, start, stop))
        for t, _k, _i, topic, data in heapq.merge(*gens):
            if topic is None:
                continue
            yield topic, t, data

    def _chunk_gen(self, fi, ci, ch, ids, start, stop):
        key = (fi, ci)
        yield (ch.start, key, -1, None, None)  # sentinel: the chunk is opened only when reached
        for t, i, cid, data in read_chunk_messages(ch, ids):
            if (start is None or t >= start) and (stop is None or t < stop):
                yield (t, key, i, self._channel_topic[(fi, cid)], data)


def _load_metadata(path: Path, notes: list[str]) -> dict | None:
    meta = path / "metadata.yaml"
    if not meta.exists():
        return None
    try:
        doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
        info = doc["rosbag2_bagfile_information"]
        _ = info["relative_file_paths"]
        return info
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        notes.append(f"{meta}: not valid YAML ({e.__class__.__name__}); bag rebuilt from the .mcap files")
    except (KeyError, TypeError) as e:
        notes.append(f"{meta}: missing key {e}; bag rebuilt from the .mcap files")
    return None


def open_bag(path: Path | str) -> Bag:
    """Open a bag directory (or one ``.mcap`` file) for reading.

    Raises :class:`BagError` (naming the file) when nothing can be read at all; damage to a part of
    the bag is listed in ``Bag.problems`` and the intact part stays readable.
    """
    path = Path(path)
    notes: list[str] = []
    if not path.exists():
        raise BagError(f"{path}: no such bag (directory or .mcap file)")
    meta = None
    if path.is_file():
        files = [path]
    else:
        meta = _load_metadata(path, notes)
        if meta is not None:
            if meta.get("storage_identifier", "mcap") != "mcap":
                raise BagError(f"{path / 'metadata.yaml'}: storage '{meta.get('storage_identifier')}' "
                               "is not supported (only mcap)")
            if meta.get("compression_mode"):
                raise BagError(f"{path / 'metadata.yaml'}: compression_mode "
                               f"'{meta['compression_mode']}' (file/message) is not supported; "
                               "only MCAP chunk compression")
            files = [path / p for p in meta["relative_file_paths"]]
            missing = [f for f in files if not f.exists()]
            if missing:
                notes.append(f"{path / 'metadata.yaml'}: lists missing files "
                             f"{', '.join(m.name for m in missing)}")
                files = [f for f in files if f.exists()]
        else:
            files = sorted(path.glob("*.mcap"), key=_natural_key)
            if (path / "metadata.yaml").exists() is False:
                notes.append(f"{path}: no metadata.yaml (recorder did not close the bag); "
                             "rebuilt from the .mcap files")
        if not files:
            raise BagError(f"{path}: no .mcap file in the bag directory")
    scans = []
    for f in files:
        try:
            scans.append(scan_mcap(f))
        except OSError as e:
            raise BagError(f"{f}: cannot read: {e.strerror}") from None
    problems = [p for s in scans for p in s.problems]
    if scans and all(not s.chunks and s.problems for s in scans) and \
            all(p.kind == "corrupted" and p.offset == 0 for p in problems):
        raise BagError("; ".join(str(p) for p in problems))
    meta_topics = {}
    if meta:
        for t in meta.get("topics_with_message_count") or []:
            tm = t.get("topic_metadata", {})
            meta_topics[tm.get("name")] = tm
    topics: dict[str, TopicInfo] = {}
    chan_topic: dict[tuple[int, int], str] = {}
    for fi, s in enumerate(scans):
        for cid, ch in s.channels.items():
            schema = s.schemas.get(ch.schema_id)
            name = ch.topic
            chan_topic[(fi, cid)] = name
            if name not in topics:
                try:
                    qos = parse_qos(ch.metadata.get("offered_qos_profiles", "")) \
                        if ch.metadata.get("offered_qos_profiles") else []
                except ReaderError:
                    qos = []
                mt = meta_topics.get(name, {})
                if not qos and mt.get("offered_qos_profiles"):
                    try:
                        qos = parse_qos(mt["offered_qos_profiles"])
                    except ReaderError:
                        qos = []
                topics[name] = TopicInfo(name=name, type=schema.name if schema else mt.get("type", ""),
                                         msgdef=schema.data if schema else "",
                                         encoding=ch.encoding, offered_qos=qos,
                                         type_hash=mt.get("type_description_hash", ""))
        for ck in s.chunks:
            for cid, n in ck.counts.items():
                name = chan_topic.get((fi, cid))
                if name is None:
                    continue
                ti = topics[name]
                ti.count += n
                ti.nbytes += ck.nbytes[cid]
                ti.first = ck.first[cid] if ti.first is None else min(ti.first, ck.first[cid])
                ti.last = ck.last[cid] if ti.last is None else max(ti.last, ck.last[cid])
    if meta is not None and not problems:
        expected = meta.get("message_count")
        got = sum(t.count for t in topics.values())
        if expected is not None and expected != got:
            notes.append(f"{path / 'metadata.yaml'}: says {expected} messages, files hold {got}")
    return Bag(path=path, files=scans, topics=topics, metadata=meta, problems=problems,
               notes=notes, _channel_topic=chan_topic)


def repair_bag(src: Path | str, dst: Path | str, compression: str = "none") -> int:
    """Copy the readable part of ``src`` (e.g. a SIGKILLed recording) into a new, complete bag
    ``dst`` (metadata.yaml, MCAP footer and index), so any rosbag2/MCAP tool reads it.

    Definitions come from the bag itself (embedded schemas), offered QoS from its channels.
    Returns the number of messages copied.
    """
    bag = open_bag(src)
    registry = TypeRegistry()
    n = 0
    with BagWriter(dst, compression=compression, registry=registry) as w:
        handles = {}
        for name, ti in sorted(bag.topics.items()):
            if ti.msgdef:
                registry.register_msgdef(ti.type, ti.msgdef)
            handles[name] = w.add_topic(name, ti.type, ti.offered_qos, rihs01=ti.type_hash or None)
        for topic, t, data in bag.messages():
            w.write(handles[topic], t, data)
            n += 1
        w.set_custom_data("mobi_bag.repaired_from", str(Path(src)))
    return n
