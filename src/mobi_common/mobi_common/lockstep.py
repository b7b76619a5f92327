"""Lockstep bookkeeping of the simulator (plain Python: no rclpy, no message types).

The simulator advances one *control period* at a time. At the end of period k it publishes the
tick (``wheels/state`` stamped t_k, the last message of the period) and then waits until every
lockstep participant has *answered* t_k:

* the base answers with its ``wheels/command`` for the next period, stamped t_k;
* any other participant answers on ``lockstep/ack`` (std_msgs/Header: ``frame_id`` = its name)
  once it has done its work for t_k. Its ``stamp`` is the sim time it answers *through*: t_k, or
  later when the participant knows that nothing it sends can matter before then (a lookahead,
  as the null messages of conservative parallel simulation): the simulation then does not wait for
  it until that time.

:class:`Barrier` is that wait, as a state machine the node feeds with answers and wall-clock
readings: which participants are still missing, for how long (wall clock), who timed out, and the
wall time spent waiting on each. What happens to a participant that stops answering is the
``on_timeout`` policy:

* ``continue``: after ``timeout`` wall seconds it is *dropped* (reported once, with how late it
  was); the run goes on without it until it answers again (it then rejoins at the next tick);
* ``hold``: the simulation keeps holding; every ``timeout`` the participant is reported again, and
  the launcher's supervision (a process that died) decides what happens next.

During ``join_timeout`` at the start (t = 0) a missing participant is *joining*, not late: nodes
take seconds to start, and the run must not begin without them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable

__all__ = ["ON_TIMEOUT", "LockstepSettings", "Barrier", "Late"]

ON_TIMEOUT = ("continue", "hold")


def _d(text: str) -> dict:
    return {"description": text}


@dataclass(frozen=True)
class LockstepSettings:
    """Lockstep settings of the simulator (node parameters ``lockstep.*``)."""

    participants: tuple = field(default=("none",), metadata=_d(
        "lockstep participants by name ('base' answers on wheels/command, others on lockstep/ack); "
        "'none' = free running"))
    timeout: float = field(default=2.0, metadata=_d(
        "wall seconds a participant may hold a period before it is reported (and, with "
        "on_timeout continue, dropped until it answers again)"))
    on_timeout: str = field(default="continue", metadata=_d(
        "'continue': go on without a participant that timed out (a dropped base means stopped "
        "motors); 'hold': keep waiting, reporting it every timeout"))
    join_timeout: float = field(default=120.0, metadata=_d(
        "wall seconds the simulation waits at t = 0 for every participant's first answer"))

    def __post_init__(self):
        names = [str(p) for p in self.participants]
        if not names:
            raise ValueError("lockstep.participants: give at least one name, or 'none'")
        if "none" in names and len(names) > 1:
            raise ValueError(f"lockstep.participants: 'none' cannot be combined with names, got {names}")
        for n in names:
            if not n or not n.replace("_", "").isalnum():
                raise ValueError(f"lockstep.participants: {n!r} is not a node name")
        if len(set(names)) != len(names):
            raise ValueError(f"lockstep.participants: a name is given twice in {names}")
        for name in ("timeout", "join_timeout"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"lockstep.{name}: must be a positive number of seconds, got {v!r}")
        if self.on_timeout not in ON_TIMEOUT:
            raise ValueError(f"lockstep.on_timeout: must be one of {ON_TIMEOUT}, got {self.on_timeout!r}")

    @property
    def names(self) -> tuple:
        return () if tuple(self.participants) == ("none",) else tuple(str(p) for p in self.participants)

    @property
    def enabled(self) -> bool:
        return bool(self.names)


@dataclass(frozen=True)
class Late:
    """A participant reported for holding the simulation."""

    name: str
    stamp_ns: int          # the tick it has not answered
    late_s: float          # wall seconds since the tick was published
    dropped: bool          # True: the run goes on without it (on_timeout continue)

    def text(self) -> str:
        what = "dropped from the lockstep until it answers again" if self.dropped else "still holding the simulation"
        return (f"lockstep participant '{self.name}' has not answered the tick at t = {self.stamp_ns * 1e-9:.3f} s "
                f"for {self.late_s:.2f} s of wall time: {what}")


class Barrier:
    """Who has answered the current tick (see the module docstring).

    ``expect(stamp_ns, wall)`` opens a tick; ``answer(name, stamp_ns)`` records an answer (stale
    stamps are ignored, counted in ``stale``); ``open_names()`` lists whom the simulation still waits
    for; ``check(wall)`` returns the participants newly reported late; ``close(wall)`` ends the
    tick and adds each participant's share of the wait to ``waited``. Times in wall seconds.
    """

    def __init__(self, settings: LockstepSettings, exact=("base",)):
        self.settings = settings
        self.names = settings.names
        #: participants whose answer is for exactly one tick (the base's command); others may answer ahead
        self.exact = set(exact)
        self.stamp_ns: int | None = None
        self.opened = 0.0
        self.answered: dict[str, int] = {}          # name -> newest stamp answered
        self.dropped: set[str] = set()
        self.reported: dict[str, float] = {}        # name -> wall time of the last report this tick
        self.waited = {n: 0.0 for n in self.names}  # wall seconds the sim waited on each
        self.answer_wall: dict[str, float] = {}
        self.stale = {n: 0 for n in self.names}
        self.timeouts = {n: 0 for n in self.names}
        self.joined = False

    def expect(self, stamp_ns: int, wall: float) -> None:
        self.stamp_ns = int(stamp_ns)
        self.opened = float(wall)
        self.reported = {}
        # answered ahead: no wait on them at this tick
        self.answer_wall = {n: self.opened for n in self.names if n not in self.exact and self.has_answered(n)}

    def answer(self, name: str, stamp_ns: int, wall: float | None = None) -> bool:
        """Record ``name``'s answer to the tick ``stamp_ns``. Returns True when it answers the
        open tick (a dropped participant rejoins then); any other stamp is counted in ``stale``."""
        if name not in self.waited:
            return False
        exact = name in self.exact
        if self.stamp_ns is None or stamp_ns < self.stamp_ns or (exact and stamp_ns != self.stamp_ns):
            self.stale[name] += 1
            return False
        if name not in self.answer_wall:
            self.answer_wall[name] = self.opened if wall is None else float(wall)
        self.answered[name] = max(int(stamp_ns), self.answered.get(name, -1))
        self.dropped.discard(name)
        return True

    def has_answered(self, name: str) -> bool:
        if self.stamp_ns is None:
            return False
        got = self.answered.get(name)
        if got is None:
            return False
        return got == self.stamp_ns if name in self.exact else got >= self.stamp_ns

    def open_names(self) -> list[str]:
        """Participants the simulation still waits for at this tick."""
        return [n for n in self.names if n not in self.dropped and not self.has_answered(n)]

    def complete(self) -> bool:
        return not self.open_names()

    def check(self, wall: float) -> list[Late]:
        """The participants to report now (late beyond the timeout; at t = 0 beyond join_timeout)."""
        s = self.settings
        out = []
        joining = not self.joined
        limit = s.join_timeout if joining else s.timeout
        for n in self.open_names():
            last = self.reported.get(n, self.opened)
            if wall - last < limit:
                continue
            self.reported[n] = wall
            self.timeouts[n] += 1
            drop = s.on_timeout == "continue"
            if drop:
                self.dropped.add(n)
            out.append(Late(n, int(self.stamp_ns), wall - self.opened, drop))
        return out

    def close(self, wall: float) -> None:
        """The tick is over (everyone answered or was dropped): account the wait per participant."""
        for n in self.names:
            end = self.answer_wall.get(n, wall)
            self.waited[n] += max(0.0, end - self.opened)
        self.joined = True

    def next_deadline(self, wall: float) -> float:
        """Wall seconds from ``wall`` until the next report could be due (>= 0)."""
        limit = self.settings.timeout if self.joined else self.settings.join_timeout
        due = [self.reported.get(n, self.opened) + limit for n in self.open_names()]
        return max(0.0, min(due) - wall) if due else 0.0

    def summary(self, names: Iterable[str] | None = None) -> str:
        names = self.names if names is None else names
        return ", ".join(f"{n} {self.waited[n]:.2f} s" for n in names)
