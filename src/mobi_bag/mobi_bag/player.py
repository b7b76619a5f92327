"""Player logic without ROS: settings, remapping, the bag-time/wall-time mapping with pause and step.

Pure module (no rclpy); :mod:`mobi_bag.player_node` publishes.

Timing: while running, bag time advances ``rate`` times as fast as the wall clock,
``b(w) = b0 + rate * (w - w0)``; a message logged at ``t`` is due at ``w(t) = w0 + (t - b0) / rate``.
Pausing freezes ``b`` (re-anchors ``b0 = b(now)``); resuming re-anchors ``w0 = now``; a step
publishes the next message at once and moves ``b0`` to its time, so timing continues from there.
All times are integer nanoseconds (wall = a monotonic clock).
"""
from __future__ import annotations

from dataclasses import dataclass, field

NS = 1_000_000_000


def _desc(text: str) -> dict:
    return {"description": text}


@dataclass(frozen=True)
class PlayerSettings:
    """Settings of the ``bag_player`` node (one ROS parameter per field)."""

    bag: str = field(default="", metadata=_desc("bag directory (or one .mcap file) to play"))
    rate: float = field(default=1.0, metadata=_desc("playback speed factor (2 = twice as fast)"))
    loop: bool = field(default=False, metadata=_desc("start over at the end"))
    start_offset: float = field(default=0.0, metadata=_desc("skip this much of the bag's start [s]"))
    duration: float = field(default=0.0, metadata=_desc("play only this much bag time [s]; 0 = to the end"))
    topics: tuple = field(default=(), metadata=_desc("play only these topics; empty = all"))
    remap: tuple = field(default=(), metadata=_desc("rename topics on playback, each 'from:=to'"))
    clock: float = field(default=0.0, metadata=_desc(
        "publish /clock from bag time at this rate [Hz] (the bag's own /clock is then not played); 0 = off"))
    start_paused: bool = field(default=False, metadata=_desc(
        "start paused; step with the bag/step service (or 's' on a terminal), resume with bag/resume"))
    queue_depth: int = field(default=1000, metadata=_desc("publisher history depth (keep last)"))
    wait_for_matched: float = field(default=2.0, metadata=_desc(
        "before playing, wait up to this long until each publisher matched the subscribers the graph "
        "shows on its topic [s]"))
    delay: float = field(default=0.0, metadata=_desc(
        "wait this long before playing, so a fresh process discovers its subscribers [s]"))
    keyboard: bool = field(default=True, metadata=_desc(
        "on a terminal: space pauses/resumes, s steps, q quits"))

    def __post_init__(self):
        # string-array parameters are declared with [""] (rclpy cannot type an empty list); drop blanks
        object.__setattr__(self, "topics", tuple(t for t in self.topics if t))
        object.__setattr__(self, "remap", tuple(t for t in self.remap if t))
        if not self.bag:
            raise ValueError("bag: a bag directory is required")
        if not self.rate > 0:
            raise ValueError(f"rate: must be > 0, got {self.rate}")
        for name in ("start_offset", "duration", "clock", "wait_for_matched", "delay"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if self.queue_depth <= 0:
            raise ValueError(f"queue_depth: must be > 0, got {self.queue_depth}")
        parse_remaps(self.remap)


def qualify(topic: str) -> str:
    """Bag topics are fully qualified: ``odom`` -> ``/odom``."""
    return topic if topic.startswith("/") else "/" + topic


def parse_remaps(rules) -> dict[str, str]:
    """['a:=b', ...] -> {'/a': '/b'}; ValueError naming the bad rule."""
    out: dict[str, str] = {}
    for r in rules:
        if r.count(":=") != 1:
            raise ValueError(f"remap: expected 'from:=to', got {r!r}")
        a, b = (x.strip() for x in r.split(":="))
        if not a or not b:
            raise ValueError(f"remap: empty name in {r!r}")
        out[qualify(a)] = qualify(b)
    return out


def play_window(bag_start: int, bag_end: int, start_offset: float, duration: float) -> tuple[int, int]:
    """[start, stop) in bag time [ns] selected by offset and duration [s]."""
    start = bag_start + int(round(start_offset * NS))
    stop = bag_end + 1
    if duration > 0:
        stop = min(stop, start + int(round(duration * NS)))
    return start, stop


class PlaybackClock:
    """Mapping between bag time and wall time (both ns) with a rate, pause and jumps."""

    def __init__(self, rate: float):
        if not rate > 0:
            raise ValueError("rate must be > 0")
        self.rate = float(rate)
        self.b0 = 0
        self.w0 = 0
        self.paused = False

    def start(self, bag_t: int, wall_t: int, paused: bool = False) -> None:
        self.b0, self.w0, self.paused = int(bag_t), int(wall_t), paused

    def bag_time(self, wall_t: int) -> int:
        if self.paused:
            return self.b0
        return self.b0 + int(round(self.rate * (wall_t - self.w0)))

    def due(self, bag_t: int) -> float:
        """Wall time at which ``bag_t`` is due (inf while paused)."""
        if self.paused:
            return float("inf")
        return self.w0 + (bag_t - self.b0) / self.rate

    def pause(self, wall_t: int) -> None:
        if not self.paused:
            self.b0 = self.bag_time(wall_t)
            self.w0 = int(wall_t)
            self.paused = True

    def resume(self, wall_t: int) -> None:
        if self.paused:
            self.w0 = int(wall_t)
            self.paused = False

    def jump(self, bag_t: int, wall_t: int) -> None:
        """Continue from ``bag_t`` now (after a step)."""
        self.b0, self.w0 = int(bag_t), int(wall_t)
