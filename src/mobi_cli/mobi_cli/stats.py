"""Rate and bandwidth statistics of ``topic hz`` / ``topic bw`` (pure, no rclpy).

``RateWindow`` is ros2cli's (and rostopic's) hz: the intervals between the arrival times of the
last ``window`` messages; min, max and the standard deviation are those of the intervals. The
average rate is the least-squares slope of the message count over arrival time: for evenly spaced
arrivals exactly ros2cli's 1 / mean interval, (n - 1) / (t_last - t_first); for jittered ones the
same in expectation; for bursts (below) the slope through the steps of the staircase.

Times are seconds on whatever clock the caller stamps with: the ROS clock of the tool (sim time
where the graph has /clock, which is what makes a run at ``--rate 0`` read at its sim-time rate),
wall time, or the messages' own header stamps (``--use-header-stamp``). At ``--rate 0`` (and in
lockstep at any rate) the simulator publishes batching devices (the sonar) in bursts, 24 readings
every 0.2 s of sim time: by arrival they come many to one sim instant, so their intervals are 0 and
the burst period. ros2cli's (n - 1) / span then counts the first burst's readings without its
period (+5 % over a 4 s window of sonar), and a burst split by a /clock update between its
readings moves the window's ends by up to a burst period. The slope fits the whole staircase and
is thrown by neither (sonar/range in sim time: 119.9 Hz of 120 after 2 s; docs/cli.md).
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RateStats:
    rate: float        # [Hz] slope of the message count over time (1 / mean interval when even)
    min_s: float       # [s] shortest interval
    max_s: float       # [s] longest interval
    std_s: float       # [s] standard deviation of the intervals (population)
    window: int        # messages in the window

    def format(self) -> str:
        """ros2cli's two lines."""
        return (f"average rate: {self.rate:.3f}\n"
                f"\tmin: {self.min_s:.3f}s max: {self.max_s:.3f}s std dev: {self.std_s:.5f}s "
                f"window: {self.window}")


class RateWindow:
    """Arrival times of the last ``window`` messages (``window`` >= 2)."""

    def __init__(self, window: int = 10000):
        if window < 2:
            raise ValueError(f"window must be >= 2, got {window}")
        self.window = int(window)
        self._times: collections.deque[float] = collections.deque(maxlen=self.window)
        self._seqs: collections.deque = collections.deque(maxlen=self.window)
        self.count = 0            # messages seen in all
        self.backwards = 0        # times that went back (a clock reset): the window restarted

    def add(self, t: float, seq: int | None = None) -> None:
        """One message at time ``t`` [s]; ``seq``: its publication sequence number (DDS), when known."""
        if self._times and t < self._times[-1] - 1.0:     # the clock went back (a restarted sim)
            self.backwards += 1
            self._times.clear()
            self._seqs.clear()
        self._times.append(float(t))
        self._seqs.append(None if seq is None else int(seq))
        self.count += 1

    def lost(self) -> int:
        """Messages of the window's publisher that never arrived (0 when sequence numbers are unknown
        or come from more than one publisher)."""
        seqs = self._single_publisher_seqs()
        return 0 if seqs is None else int(seqs.max() - seqs.min() + 1 - len(seqs))

    def _single_publisher_seqs(self):
        if len(self._seqs) < 2 or any(q is None for q in self._seqs):
            return None
        seqs = np.asarray(self._seqs, dtype=float)
        if len(np.unique(seqs)) != len(seqs):
            return None                   # repeated numbers: several publishers
        order = np.argsort(np.asarray(self._times), kind="stable")
        if np.any(np.diff(seqs[order]) < 0) and np.mean(np.diff(seqs[order]) < 0) > 0.01:
            return None                   # interleaved sequences: several publishers
        return seqs

    def stats(self) -> RateStats | None:
        """None until two messages at distinct times are in the window."""
        n = len(self._times)
        if n < 2:
            return None
        ts = sorted(self._times)            # header stamps may come slightly out of order
        span = ts[-1] - ts[0]
        if span <= 0.0:
            return None
        d = np.diff(ts)
        # the slope of the message count over arrival time (least squares): for evenly spaced
        # arrivals exactly ros2cli's (n - 1) / span; for bursts it fits the staircase's mid-points
        t = np.asarray(ts) - ts[0]
        i = np.arange(n, dtype=float)
        seqs = self._single_publisher_seqs()
        if seqs is not None:
            # the publisher's own count (its sequence numbers) over time: messages lost on the way
            # (a best-effort reader that fell behind) do not lower the rate
            order = np.argsort(np.asarray(self._times), kind="stable")
            i = seqs[order] - seqs.min()
        tc = t - t.mean()
        slope = float(np.dot(tc, i - i.mean()) / np.dot(tc, tc))
        mean = 1.0 / slope
        var = float(np.mean((d - span / (n - 1)) ** 2))
        return RateStats(rate=slope, min_s=float(d.min()), max_s=float(d.max()), std_s=math.sqrt(var), window=n)


@dataclass(frozen=True)
class BandwidthStats:
    bytes_per_s: float
    count: int
    mean: float
    min: int
    max: int

    def format(self) -> str:
        """ros2cli's form: ``1.23 KB/s from 100 messages`` and the message sizes."""
        return (f"{_human(self.bytes_per_s)}/s from {self.count} messages\n"
                f"\tMessage size mean: {_human(self.mean)} min: {_human(self.min)} max: {_human(self.max)}")


def _human(n: float) -> str:
    if n < 1000:
        return f"{n:.2f} B"
    if n < 1000 ** 2:
        return f"{n / 1000:.2f} KB"
    return f"{n / 1000 ** 2:.2f} MB"


class BandwidthWindow:
    """(arrival time, size in bytes) of the last ``window`` messages."""

    def __init__(self, window: int = 100):
        if window < 2:
            raise ValueError(f"window must be >= 2, got {window}")
        self._items: collections.deque[tuple[float, int]] = collections.deque(maxlen=int(window))

    def add(self, t: float, size: int) -> None:
        if self._items and t < self._items[-1][0]:
            self._items.clear()
        self._items.append((float(t), int(size)))

    def stats(self) -> BandwidthStats | None:
        n = len(self._items)
        if n < 2:
            return None
        span = self._items[-1][0] - self._items[0][0]
        if span <= 0.0:
            return None
        sizes = [s for _, s in self._items]
        # bytes that arrived after the first message, over the span they took
        return BandwidthStats(bytes_per_s=sum(sizes[1:]) / span, count=n, mean=sum(sizes) / n,
                              min=min(sizes), max=max(sizes))
