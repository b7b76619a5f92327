"""MCAP at the record level: a chunk writer that survives SIGKILL, and a reader that tolerates damage.

Pure module (rosbags + zstd/lz4, no rclpy).

Writing: :class:`ChunkedMcapWriter` is rosbags' MCAP storage writer with three changes — the chunk
size is a parameter, every chunk carries the CRC-32 of its uncompressed records (so corruption is
detected), and the file is flushed to the OS after each chunk, so a killed recorder leaves every
chunk it closed on disk. Schemas and channels are written inside the first chunk that follows them
(rosbags' layout), so each complete chunk is self-describing up to that point.

Reading: :func:`scan_mcap` walks the records from the start of the file and stops at the first
damage it cannot step over; each problem names the file and the byte offset. A chunk whose CRC or
decompression fails but whose length is intact is skipped and the scan goes on. The result lists the
good chunks with their per-channel counts, so a reader can play exactly the readable part.

Record layout (MCAP spec): ``opcode u8 | length u64 | body``; chunk body =
``start u64 | end u64 | uncompressed_size u64 | crc u32 | compression str | records_len u64 | records``.
"""
from __future__ import annotations

import mmap
import os
import struct
import sys
from binascii import crc32
from collections import defaultdict
from dataclasses import dataclass, field
from importlib.metadata import version
from io import BytesIO
from pathlib import Path
from typing import Iterator

if sys.version_info >= (3, 14):
    from compression import zstd
else:  # pragma: no cover
    from backports import zstd
from lz4.frame import decompress as lz4_decompress
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.storage_mcap import (McapWriter, PendingChunk, write_channel, write_record,
                                          write_schema, write_string, write_uint16, write_uint32,
                                          write_uint64)

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_DATA_END = 0x0F
KNOWN_OPS = set(range(0x01, 0x10))
_U64 = struct.Struct("<Q")
_MSG_HDR = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


class ChunkedMcapWriter(McapWriter):
    """rosbags' MCAP writer with a chunk size, chunk CRCs and a flush after every chunk.

    ``file``: the ``.mcap`` path (created, must not exist). ``chunk_size``: a chunk is closed when
    its uncompressed records exceed this many bytes; :meth:`flush` closes it earlier.
    """

    def __init__(self, file: Path, compression: CompressionMode, chunk_size: int = 1 << 20):
        self.path = Path(file)
        self.bio = self.path.open("xb")
        self.bio.write(MAGIC)
        rec = BytesIO()
        write_string(rec, "ros2")
        write_string(rec, f"mobi_bag/rosbags-{version('rosbags')}")
        write_record(self.bio, OP_HEADER, rec)
        self.bio.flush()
        self.schemas = []
        self.channels = []
        self.chunks = []
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
        if compression == CompressionMode.STORAGE:
            self.compression, self.compressor = "zstd", zstd.compress
        else:
            self.compression, self.compressor = "", (lambda x: x)
        self.message_start_time = 2**63 - 1
        self.message_end_time = 0
        self.channel_stats = {}
        self.chunk_size = int(chunk_size)
        self.message_count = 0

    def copy_definitions_from(self, other: "McapWriter") -> None:
        """Repeat another file's schemas and channels here (the next file of a split bag)."""
        for s in other.schemas:
            self.schemas.append(s)
            write_schema(self.chunk.bio, s)
        for ch in other.channels:
            self.channels.append(ch)
            self.channel_stats[ch.id] = 0
            write_channel(self.chunk.bio, ch, self.schemas)

    def write(self, connection, timestamp: int, data) -> None:
        self.message_start_time = min(timestamp, self.message_start_time)
        self.message_end_time = max(timestamp, self.message_end_time)
        self.channel_stats[connection.id] += 1
        self.message_count += 1
        ch = self.chunk
        ch.message_start_time = min(timestamp, ch.message_start_time)
        ch.message_end_time = max(timestamp, ch.message_end_time)
        bio = ch.bio
        ch.msgs[connection.id].append((timestamp, bio.tell()))
        bio.write(b"\x05")
        bio.write(_U64.pack(22 + len(data)))
        bio.write(_MSG_HDR.pack(connection.id, 0, timestamp, timestamp))
        bio.write(data)
        if bio.tell() > self.chunk_size:
            self.close_chunk()

    def has_messages(self) -> bool:
        return bool(self.chunk.msgs)

    def size(self) -> int:
        """Bytes on disk plus the pending chunk's uncompressed size."""
        return self.bio.tell() + self.chunk.bio.tell()

    def flush(self) -> None:
        """Close the pending chunk if it holds a message, so it reaches the disk now."""
        if self.chunk.msgs:
            self.close_chunk()

    def close_chunk(self) -> None:
        raw = self.chunk.bio.getvalue()
        if not self.chunk.msgs:  # only schemas/channels: time range is meaningless, use 0..0
            self.chunk.message_start_time = self.chunk.message_end_time = 0
        rec = BytesIO()
        write_uint64(rec, self.chunk.message_start_time)
        write_uint64(rec, self.chunk.message_end_time)
        write_uint64(rec, len(raw))
        write_uint32(rec, crc32(raw))
        compressed = self.compressor(raw)
        write_string(rec, self.compression)
        write_uint64(rec, len(compressed))
        rec.write(compressed)
        chunk_start = self.bio.tell()
        write_record(self.bio, OP_CHUNK, rec)
        chunk_end = self.bio.tell()
        offsets = []
        for cid, msgs in self.chunk.msgs.items():
            offsets.append((cid, self.bio.tell()))
            rec = BytesIO()
            write_uint16(rec, cid)
            write_uint32(rec, len(msgs) * 16)
            for ts, off in msgs:
                write_uint64(rec, ts)
                write_uint64(rec, off)
            write_record(self.bio, 0x07, rec)
        rec = BytesIO()
        write_uint64(rec, self.chunk.message_start_time)
        write_uint64(rec, self.chunk.message_end_time)
        write_uint64(rec, chunk_start)
        write_uint64(rec, chunk_end - chunk_start)
        write_uint32(rec, len(offsets) * 10)
        for cid, off in offsets:
            write_uint16(rec, cid)
            write_uint64(rec, off)
        write_uint64(rec, self.bio.tell() - chunk_end)
        write_string(rec, self.compression)
        write_uint64(rec, len(compressed))
        write_uint64(rec, len(raw))
        self.chunks.append(rec)
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
        self.bio.flush()


# ----------------------------------------------------------------------------------------------
# Tolerant reading


@dataclass(frozen=True)
class Problem:
    """Damage found in a file: ``kind`` is "truncated" (ends early) or "corrupted"."""

    file: Path
    offset: int
    kind: str
    what: str

    def __str__(self) -> str:
        return f"{self.file}: offset {self.offset}: {self.what}"


@dataclass
class ChannelInfo:
    id: int
    topic: str
    schema_id: int
    encoding: str
    metadata: dict[str, str]


@dataclass
class SchemaInfo:
    id: int
    name: str
    encoding: str
    data: str


@dataclass
class ChunkRef:
    """A complete, verified chunk: where its records are and what they hold."""

    file: Path
    offset: int            # of the chunk record's opcode
    end: int               # one past the chunk record
    data_offset: int       # of the (compressed) records
    compressed_size: int
    uncompressed_size: int
    compression: str
    start: int             # earliest message log time [ns]
    stop: int              # latest message log time [ns]
    counts: dict[int, int] = field(default_factory=dict)     # channel id -> messages
    nbytes: dict[int, int] = field(default_factory=dict)     # channel id -> payload bytes
    first: dict[int, int] = field(default_factory=dict)      # channel id -> first log time
    last: dict[int, int] = field(default_factory=dict)       # channel id -> last log time


@dataclass
class FileScan:
    """What :func:`scan_mcap` found in one file."""

    path: Path
    size: int
    schemas: dict[int, SchemaInfo] = field(default_factory=dict)
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    chunks: list[ChunkRef] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)
    readable_end: int = 0          # offset one past the last record read intact
    complete: bool = False         # data end + footer present
    loose_messages: int = 0        # messages outside chunks (not produced by rosbag2; ignored)

    @property
    def truncated(self) -> bool:
        return any(p.kind == "truncated" for p in self.problems)

    @property
    def corrupted(self) -> bool:
        return any(p.kind == "corrupted" for p in self.problems)


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        return zstd.decompress(data)
    if compression == "lz4":
        return lz4_decompress(data)
    raise ValueError(f"unsupported chunk compression {compression!r}")


def _read_str(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise ValueError("string runs past its record")
    return buf[pos:pos + n].decode("utf-8"), pos + n


def _parse_schema(body: bytes) -> SchemaInfo:
    (sid,) = struct.unpack_from("<H", body, 0)
    name, p = _read_str(body, 2)
    enc, p = _read_str(body, p)
    (n,) = struct.unpack_from("<I", body, p)
    data = body[p + 4:p + 4 + n].decode("utf-8")
    return SchemaInfo(sid, name, enc, data)


def _parse_channel(body: bytes) -> ChannelInfo:
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, p = _read_str(body, 4)
    enc, p = _read_str(body, p)
    (mlen,) = struct.unpack_from("<I", body, p)
    p += 4
    end = p + mlen
    meta: dict[str, str] = {}
    while p < end:
        k, p = _read_str(body, p)
        v, p = _read_str(body, p)
        meta[k] = v
    return ChannelInfo(cid, topic, sid, enc, meta)


def iter_records(buf: bytes) -> Iterator[tuple[int, int, int, int]]:
    """(opcode, offset, body start, body end) of each record in ``buf``; ValueError on damage."""
    pos, n = 0, len(buf)
    while pos < n:
        if pos + 9 > n:
            raise ValueError(f"record header cut at inner offset {pos}")
        op = buf[pos]
        (length,) = _U64.unpack_from(buf, pos + 1)
        if op not in KNOWN_OPS or pos + 9 + length > n:
            raise ValueError(f"invalid record (opcode 0x{op:02x}, length {length}) at inner offset {pos}")
        yield op, pos, pos + 9, pos + 9 + length
        pos += 9 + length


def scan_mcap(path: Path | str) -> FileScan:
    """Walk ``path`` record by record; return what is readable and where the damage is.

    Never raises for damage (problems are listed); raises OSError only when the file cannot be opened.
    """
    path = Path(path)
    with path.open("rb") as f:
        size = os.fstat(f.fileno()).st_size
        data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
    try:
        return _scan(path, data)
    finally:
        if size:
            data.close()


def _scan(path: Path, data) -> FileScan:
    scan = FileScan(path=path, size=len(data))
    if len(data) < 8 or data[:8] != MAGIC:
        what = "empty file" if not data else "not an MCAP file (bad magic bytes)"
        scan.problems.append(Problem(path, 0, "corrupted" if data else "truncated", what))
        return scan
    pos = 8
    scan.readable_end = pos
    n = len(data)
    while True:
        if pos >= n:
            scan.problems.append(Problem(path, pos, "truncated",
                                         f"file ends after {n} bytes without the MCAP footer "
                                         "(the writer was stopped before closing the bag)"))
            break
        if pos + 9 > n:
            scan.problems.append(Problem(path, pos, "truncated",
                                         f"record header cut short at end of file ({n} bytes)"))
            break
        op = data[pos]
        (length,) = _U64.unpack_from(data, pos + 1)
        if op not in KNOWN_OPS:
            scan.problems.append(Problem(path, pos, "corrupted",
                                         f"invalid record opcode 0x{op:02x}; nothing after it can be read"))
            break
        body_start, body_end = pos + 9, pos + 9 + length
        if body_end > n:
            kind = "truncated" if length < (1 << 40) else "corrupted"
            scan.problems.append(Problem(path, pos, kind,
                                         f"record (opcode 0x{op:02x}) needs {length} bytes but the file "
                                         f"ends {n - body_start} bytes later"))
            break
        try:
            if op == OP_SCHEMA:
                s = _parse_schema(data[body_start:body_end])
                scan.schemas[s.id] = s
            elif op == OP_CHANNEL:
                c = _parse_channel(data[body_start:body_end])
                scan.channels[c.id] = c
            elif op == OP_MESSAGE:
                scan.loose_messages += 1
            elif op == OP_CHUNK:
                _scan_chunk(scan, data, pos, body_start, body_end)
            elif op == OP_DATA_END:
                scan.readable_end = body_end
                scan.complete = _footer_ok(data)
                if not scan.complete:
                    scan.problems.append(Problem(path, body_end, "truncated",
                                                 "summary section/footer damaged after the data end "
                                                 "(all messages are readable)"))
                break
            elif op == OP_FOOTER:
                scan.readable_end = body_end
                scan.complete = True
                break
        except (ValueError, struct.error, UnicodeDecodeError) as e:
            scan.problems.append(Problem(path, pos, "corrupted",
                                         f"record (opcode 0x{op:02x}) unreadable: {e}"))
            if op != OP_CHUNK:
                break
        pos = body_end
        scan.readable_end = pos
    return scan


def _footer_ok(data: bytes) -> bool:
    return len(data) >= 8 + 37 and data[-8:] == MAGIC and data[-37] == OP_FOOTER


def _scan_chunk(scan: FileScan, data: bytes, pos: int, body_start: int, body_end: int) -> None:
    start, stop, usize, crc = struct.unpack_from("<QQQI", data, body_start)
    comp, p = _read_str(data, body_start + 28)
    (csize,) = _U64.unpack_from(data, p)
    p += 8
    if p + csize > body_end:
        raise ValueError("compressed records run past the chunk record")
    try:
        raw = _decompress(comp, data[p:p + csize], usize)
    except ValueError:
        raise
    except Exception as e:  # noqa: BLE001 - zstd/lz4 raise their own error types
        raise ValueError(f"chunk decompression ({comp}) failed: {e}") from None
    if len(raw) != usize:
        raise ValueError(f"chunk holds {len(raw)} bytes, its header says {usize}")
    if crc and crc32(raw) != crc:
        raise ValueError("chunk CRC mismatch (data corrupted)")
    ref = ChunkRef(scan.path, pos, body_end, p, csize, usize, comp, start, stop)
    schemas, channels = dict(scan.schemas), dict(scan.channels)
    for op, _off, bs, be in iter_records(raw):
        if op == OP_MESSAGE:
            cid, _seq, t, _pt = _MSG_HDR.unpack_from(raw, bs)
            ref.counts[cid] = ref.counts.get(cid, 0) + 1
            ref.nbytes[cid] = ref.nbytes.get(cid, 0) + (be - bs - 22)
            if cid not in ref.first:
                ref.first[cid] = t
                ref.last[cid] = t
            else:
                ref.first[cid] = min(ref.first[cid], t)
                ref.last[cid] = max(ref.last[cid], t)
        elif op == OP_SCHEMA:
            s = _parse_schema(raw[bs:be])
            schemas[s.id] = s
        elif op == OP_CHANNEL:
            c = _parse_channel(raw[bs:be])
            channels[c.id] = c
    # commit only when the whole chunk parsed
    scan.schemas, scan.channels = schemas, channels
    scan.chunks.append(ref)


def read_chunk_messages(ref: ChunkRef, channel_ids: set[int] | None = None
                        ) -> list[tuple[int, int, int, bytes]]:
    """Messages of one verified chunk as (log_time, index, channel id, payload), sorted by time."""
    with ref.file.open("rb") as f:
        f.seek(ref.data_offset)
        comp = f.read(ref.compressed_size)
    raw = _decompress(ref.compression, comp, ref.uncompressed_size)
    out = []
    i = 0
    for op, _off, bs, be in iter_records(raw):
        if op == OP_MESSAGE:
            cid, _seq, t, _pt = _MSG_HDR.unpack_from(raw, bs)
            if channel_ids is None or cid in channel_ids:
                out.append((t, i, cid, raw[bs + 22:be]))
            i += 1
    out.sort(key=lambda m: (m[0], m[1]))
    return out
