"""Sim time kept as integer nanoseconds, and its conversion to message stamps.

No rclpy here: ``stamp(t)`` builds a ``builtin_interfaces/Time`` (a message type only).
Time ``t`` [s] of step k at physics rate f is ``k * round(1e9 / f)`` ns, exact, no drift.
"""
from __future__ import annotations

import math

__all__ = ["SimClock", "stamp", "stamp_ns"]


class SimClock:
    """Counts physics steps of ``dt_ns`` nanoseconds. ``t`` [s] float, ``t_ns`` int."""

    def __init__(self, physics_rate: float):
        if not (physics_rate > 0 and math.isfinite(physics_rate)):
            raise ValueError(f"physics_rate must be positive, got {physics_rate}")
        self.dt_ns = int(round(1e9 / physics_rate))
        if self.dt_ns <= 0:
            raise ValueError(f"physics_rate {physics_rate} Hz is too high")
        self.dt = self.dt_ns * 1e-9
        self.steps = 0

    @property
    def t_ns(self) -> int:
        return self.steps * self.dt_ns

    @property
    def t(self) -> float:
        return self.steps * self.dt_ns * 1e-9

    def tick(self) -> int:
        self.steps += 1
        return self.t_ns


def stamp_ns(t_ns: int):
    """builtin_interfaces/Time for ``t_ns`` nanoseconds."""
    from builtin_interfaces.msg import Time

    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


def stamp(t: float):
    """builtin_interfaces/Time for ``t`` seconds, rounded to the nanosecond."""
    return stamp_ns(int(round(t * 1e9)))
