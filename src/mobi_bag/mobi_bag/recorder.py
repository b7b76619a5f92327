"""Recorder logic without ROS: settings, topic selection, QoS adaptation, loss accounting, summary.

Pure module (no rclpy); :mod:`mobi_bag.recorder_node` wires it to subscriptions.

QoS adaptation (as rosbag2 does): a subscription is RELIABLE only when every publisher offers
reliable (a reliable reader cannot match a best-effort writer), else BEST_EFFORT; TRANSIENT_LOCAL
only when every publisher offers it, else VOLATILE. Policies use rmw's integer values
(reliability 1 reliable / 2 best effort, durability 1 transient local / 2 volatile).

Losses: (a) the middleware's "message lost" QoS event count; (b) gaps in the publication sequence
number of a topic with exactly one publisher (with several, their sequences interleave and are not
separable from the message info rmw gives in Jazzy, so only (a) applies).
"""
from __future__ import annotations

import bisect
import re
from dataclasses import dataclass, field
from typing import Sequence

RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2


def _desc(text: str) -> dict:
    return {"description": text}


@dataclass(frozen=True)
class RecorderSettings:
    """Settings of the ``bag_recorder`` node (one ROS parameter per field)."""

    output: str = field(default="", metadata=_desc(
        "bag directory to create; empty = rosbag2_YYYY_MM_DD-HH_MM_SS in the working directory"))
    topics: tuple = field(default=(), metadata=_desc(
        "topics to record (exact names, relative ones resolved in the node's namespace)"))
    all_topics: bool = field(default=False, metadata=_desc(
        "record every topic (the default when neither topics nor regex is given)"))
    regex: str = field(default="", metadata=_desc("also record topics matching this regular expression"))
    exclude: str = field(default="", metadata=_desc("never record topics matching this regular expression"))
    include_hidden: bool = field(default=False, metadata=_desc(
        "with all topics / regex: include hidden topics (a name component starting with '_')"))
    compression: str = field(default="none", metadata=_desc("chunk compression: none | zstd"))
    max_bag_size: int = field(default=0, metadata=_desc("split to a new file at this size [bytes]; 0 = never"))
    max_bag_duration: float = field(default=0.0, metadata=_desc(
        "split to a new file when it spans this long [s]; 0 = never"))
    chunk_size: int = field(default=1 << 20, metadata=_desc(
        "close a chunk at this many uncompressed bytes [bytes]"))
    chunk_interval: float = field(default=0.5, metadata=_desc(
        "close the pending chunk at least this often [s] (what a SIGKILL can lose at most)"))
    stamp: str = field(default="receive", metadata=_desc(
        "message log time: receive (system time the middleware received it) | sim (/clock at reception;"
        " set use_sim_time true)"))
    discovery_period: float = field(default=0.2, metadata=_desc(
        "poll the graph for new topics this often [s]"))
    queue_depth: int = field(default=0, metadata=_desc(
        "subscription history: keep last this many; 0 = keep all (reliable publishers are then held"
        " back instead of the recorder's queue overwriting messages it has not taken yet)"))
    poll_period: float = field(default=0.01, metadata=_desc(
        "take queued messages this often [s] (receive stamps come from the middleware, not the poll)"))
    drain_batch: int = field(default=1000, metadata=_desc(
        "per poll, take at most this many messages of one topic before serving the next"))
    drain_time: float = field(default=0.3, metadata=_desc(
        "on stop, keep taking queued messages until none arrived for this long [s]"))
    drain_limit: float = field(default=1.5, metadata=_desc(
        "on stop, take at most this long [s] whatever comes in (live publishers never fall quiet)"))
    status_period: float = field(default=1.0, metadata=_desc(
        "publish recording status (counts) on bag_recorder/status this often [s]; 0 = never"))

    def __post_init__(self):
        # string-array parameters are declared with [""] (rclpy cannot type an empty list); drop blanks
        object.__setattr__(self, "topics", tuple(t for t in self.topics if t))
        if self.compression not in ("none", "zstd"):
            raise ValueError(f"compression: expected none or zstd, got {self.compression!r}")
        if self.stamp not in ("receive", "sim"):
            raise ValueError(f"stamp: expected receive or sim, got {self.stamp!r}")
        for name in ("max_bag_size", "max_bag_duration", "drain_time", "drain_limit", "queue_depth"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("chunk_size", "chunk_interval", "discovery_period", "drain_batch", "status_period",
                     "poll_period"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("regex", "exclude"):
            try:
                re.compile(getattr(self, name))
            except re.error as e:
                raise ValueError(f"{name}: bad regular expression {getattr(self, name)!r}: {e}") from None


class SimTimeline:
    """Sim time at a reception instant: the value of the last /clock received at or before it.

    ``add(recv_ns, sim_ns)`` for each /clock message (receive stamps from the middleware, system
    clock); ``at(recv_ns)`` -> sim time [ns] or None when no /clock had arrived by then. Keeps the
    last ``keep`` entries (older receptions fall back to the oldest kept value).
    """

    def __init__(self, keep: int = 20000):
        self.keep = keep
        self._recv: list[int] = []
        self._sim: list[int] = []

    def add(self, recv_ns: int, sim_ns: int) -> None:
        if self._recv and recv_ns < self._recv[-1]:  # receive stamps from several threads: keep sorted
            i = bisect.bisect_right(self._recv, recv_ns)
            self._recv.insert(i, recv_ns)
            self._sim.insert(i, sim_ns)
        else:
            self._recv.append(recv_ns)
            self._sim.append(sim_ns)
        if len(self._recv) > 2 * self.keep:
            del self._recv[:self.keep]
            del self._sim[:self.keep]

    def at(self, recv_ns: int) -> int | None:
        i = bisect.bisect_right(self._recv, recv_ns) - 1
        if i < 0:
            return None
        return self._sim[i]

    def first(self) -> int:
        return self._sim[0]

    def __len__(self) -> int:
        return len(self._recv)


def is_hidden(topic: str) -> bool:
    return any(part.startswith("_") for part in topic.split("/") if part)


class TopicFilter:
    """Which graph topics to record. Names are fully qualified (``/ns/name``).

    Rules (ros2 bag's): a topic is recorded when it is listed, or matches ``regex``, or ``all`` is
    set (also when nothing is listed and no regex is given); then it is dropped when it matches
    ``exclude``. Hidden topics are recorded only when listed or ``include_hidden``.
    """

    def __init__(self, topics: Sequence[str] = (), regex: str = "", exclude: str = "",
                 all_topics: bool = False, include_hidden: bool = False):
        self.topics = set(topics)
        self.regex = re.compile(regex) if regex else None
        self.exclude = re.compile(exclude) if exclude else None
        self.all = all_topics or (not self.topics and self.regex is None)
        self.include_hidden = include_hidden

    def matches(self, topic: str) -> bool:
        if topic in self.topics:
            return not (self.exclude and self.exclude.search(topic))
        if is_hidden(topic) and not self.include_hidden:
            return False
        if not (self.all or (self.regex and self.regex.search(topic))):
            return False
        return not (self.exclude and self.exclude.search(topic))


def adapt_qos(offered: Sequence[tuple[int, int]]) -> tuple[int, int]:
    """(reliability, durability) for a subscription matching every publisher in ``offered``.

    ``offered`` = [(reliability, durability), ...] of the topic's publishers (rmw integers).
    """
    if not offered:
        return RELIABLE, VOLATILE
    rel = RELIABLE if all(r == RELIABLE for r, _ in offered) else BEST_EFFORT
    dur = TRANSIENT_LOCAL if all(d == TRANSIENT_LOCAL for _, d in offered) else VOLATILE
    return rel, dur


@dataclass
class TopicStats:
    """Per-topic counters of one recording."""

    topic: str
    type: str
    reliability: int = RELIABLE
    publishers: int = 0
    messages: int = 0
    bytes: int = 0
    lost_events: int = 0         # sum of "message lost" QoS event counts
    seq_gaps: int = 0            # messages missing from the single publisher's sequence
    first_seq: int | None = None
    last_seq: int | None = None
    single_publisher: bool = True

    def received(self, nbytes: int, seq: int | None) -> None:
        self.messages += 1
        self.bytes += nbytes
        if seq is None or not self.single_publisher:
            return
        if self.first_seq is None:
            self.first_seq = seq
        if self.last_seq is not None and seq > self.last_seq + 1:
            self.seq_gaps += seq - self.last_seq - 1
        if self.last_seq is None or seq > self.last_seq:
            self.last_seq = seq

    def set_publishers(self, n: int) -> None:
        self.publishers = max(self.publishers, n)
        if n > 1:
            self.single_publisher = False

    @property
    def lost(self) -> int:
        return max(self.lost_events, self.seq_gaps)


def format_summary(stats: Sequence[TopicStats], duration_s: float, bag_path: str) -> str:
    """A table: per topic messages, bytes, losses (what the middleware revealed)."""
    rows = [("topic", "type", "qos", "messages", "bytes", "lost")]
    for s in sorted(stats, key=lambda s: s.topic):
        rows.append((s.topic, s.type, "reliable" if s.reliability == RELIABLE else "best_effort",
                     str(s.messages), human_bytes(s.bytes), str(s.lost)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = [f"bag: {bag_path}  ({duration_s:.2f} s recorded)"]
    for k, r in enumerate(rows):
        lines.append("  ".join(c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    total_m = sum(s.messages for s in stats)
    total_b = sum(s.bytes for s in stats)
    total_l = sum(s.lost for s in stats)
    lines.append(f"total: {total_m} messages, {human_bytes(total_b)}, {total_l} lost "
                 "(lost = middleware 'message lost' events or publication sequence gaps)")
    return "\n".join(lines)


def human_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GiB"
