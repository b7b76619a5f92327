"""Onboard safety rules of the base: bumper e-stop latch, guarded creep, sonar guard, link watchdog.

Pure module (numpy only, no rclpy, no message types). Times ``now`` [s] are on one clock (sim time in
the node); directions are angles [rad] in ``base_link``, counter-clockwise from the front (x).

Bumpers (paper §4.2, SCIENCE.md §6). Bumper k of n is centred at ``2 pi k / n`` (12 edges of the
dodecagon, 30 deg apart). The pressed set is cut into *contacts*: cyclic runs of adjacent pressed
bumpers. One obstacle point presses one bumper (the middle of an edge, paper Fig 5b) or the two
bumpers meeting at a vertex (Fig 5a: where the shell's edge regions overlap); a plane met face-on
presses three adjacent bumpers (Fig 5c).

E-stop (:class:`EStopLatch`). A bumper that becomes pressed while it is not *acknowledged* is an
unexpected press (a crash): the latch trips (``REASON_BUMPER``) and stays active until
:meth:`EStopLatch.reset`. Acknowledged bumpers are those pressed when the latch was reset (so the
robot can back away from what it hit) and those pressed during a guarded creep; a bumper leaves the
acknowledged set as soon as it is released. While a bumper is acknowledged and pressed,
:meth:`EStopLatch.gate` removes the translation into it (v -= max(0, v . u_k) u_k, u_k the unit
vector of bumper k) so nothing pushes further into a known contact; while the latch is active the
gate returns zeros.

Guarded creep (:class:`ContactMonitor`, goals with ``allow_contact``). A brushing contact is
allowed; the creep is a *hard contact* (``REASON_HARD_CONTACT``) when, with d_travel the direction
of travel and t_c the time since the contact began:

* two or more separate contacts (bumpers that are not neighbours: two obstacles squeeze the robot);
* a run of three or more adjacent bumpers (a plane: a wall met face-on, not a door edge);
* any pressed bumper whose centre lies within ``frontal_half_angle`` of d_travel (pushing into it);
* a vertex contact (two adjacent bumpers) held longer than ``max_pair_time``: a door edge sliding
  past a vertex of the shell at creep speed v crosses the overlap of the two edge regions
  (length <= 0.58 * depth) in 0.58 depth / v -- 0.17 s at 0.1 m/s, 3 cm depth;
* a contact lasting longer than ``max_contact_time`` or during which the robot travelled more than
  ``max_contact_travel`` (a brush ends once the door edge has slid along the side of the shell:
  at most three edges, 0.56 m);
* more than ``max_contacts`` contact onsets within ``contact_window`` (recurring knocks).

Presses that release and re-press within ``debounce`` count as one contact.

Sonar guard (:class:`SonarGuard`, guarded moves). For sensor k with axis angle a_k (mount radius m,
REP-117 range r: +inf no echo is ignored, -inf (closer than the minimum) counts as 0), its reading
lies in the cone of travel when |wrap(a_k - d_travel)| <= ``guard_cone_half_angle`` (a no-echo
reading after an echo younger than ``sonar_max_age`` keeps the echo: smooth walls drop out); the free
distance ahead is ``d = (m + r) cos(a_k - d_travel) - R_body`` (R_body the shell's circumradius),
minimised over the fresh (``sonar_max_age``) readings in the cone. Braking at a with latency L
(sonar period plus control cycle) and a margin m_s, the stopping distance from speed v is

    D(v) = v^2 / (2 a) + L v + m_s,

and the speed cap is the largest v with D(v) <= d:  v_cap(d) = -a L + sqrt((a L)^2 + 2 a (d - m_s))
for d > m_s, else 0 (:func:`guard_speed`). The base follows the cap by slowing along its path;
once the cap is below ``guard_stop_speed`` and the robot has stopped, the goal is obstructed.

Link watchdog (:class:`LinkWatchdog`). Any sign of the offboard side (``base/heartbeat``, cmd_vel,
a goal or a cancel request) is activity. Armed at the first activity; silence for more than
``link_timeout`` trips it (the base then stops in a controlled way and reports REASON_WATCHDOG).
Only a fresh *command* (cmd_vel or a new goal) clears it; a heartbeat alone does not move the
robot again.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

# Reason codes: the same numbers as mobi_interfaces/msg/EStop (the node passes them through).
REASON_NONE = 0
REASON_BUMPER = 1
REASON_WATCHDOG = 2
REASON_MANUAL = 3
REASON_HARD_CONTACT = 4


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class SafetySettings:
    """Parameters of the onboard safety rules (node parameters ``safety.*``)."""

    creep_max_speed: float = field(default=0.1, metadata={
        "description": "speed cap of a guarded creep (goal with allow_contact) [m/s]"})
    frontal_half_angle: float = field(default=0.7853981633974483, metadata={
        "description": "a contact on a bumper within this angle of the direction of travel is hard [rad]"})
    max_pair_time: float = field(default=1.0, metadata={
        "description": "longest vertex contact (two adjacent bumpers) in a creep [s]"})
    max_contact_time: float = field(default=10.0, metadata={
        "description": "longest single contact in a creep [s]"})
    max_contact_travel: float = field(default=0.6, metadata={
        "description": "largest distance travelled during one contact in a creep [m]"})
    max_contacts: int = field(default=4, metadata={
        "description": "most contact onsets allowed within contact_window in a creep"})
    contact_window: float = field(default=10.0, metadata={
        "description": "window for counting recurring contacts [s]"})
    debounce: float = field(default=0.1, metadata={
        "description": "a release shorter than this does not end a contact [s]"})
    guard_enabled: bool = field(default=True, metadata={
        "description": "sonar guard on follow_path goals (not on allow_contact goals)"})
    guard_cone_half_angle: float = field(default=0.7853981633974483, metadata={
        "description": "sonars whose axis lies within this angle of the direction of travel guard it [rad]"})
    guard_decel: float = field(default=0.5, metadata={
        "description": "deceleration a of the guard's stopping distance v^2/(2a) [m/s^2]"})
    guard_latency: float = field(default=0.15, metadata={
        "description": "latency L of the guard's stopping distance L*v (sonar period + control) [s]"})
    guard_margin: float = field(default=0.15, metadata={
        "description": "margin left between the shell and the obstacle when stopped [m]"})
    guard_stop_speed: float = field(default=0.02, metadata={
        "description": "below this cap and speed the guarded goal is obstructed [m/s]"})
    sonar_max_age: float = field(default=0.5, metadata={
        "description": "older sonar readings are ignored by the guard [s]"})
    link_timeout: float = field(default=1.0, metadata={
        "description": "offboard silence that trips the link watchdog [s]; 0 = off"})
    stop_decel: float = field(default=0.5, metadata={
        "description": "deceleration of a controlled stop (watchdog, cancel) [m/s^2]"})

    def __post_init__(self):
        for name in ("creep_max_speed", "frontal_half_angle", "max_pair_time", "max_contact_time",
                     "max_contact_travel", "contact_window", "guard_cone_half_angle", "guard_decel",
                     "guard_stop_speed", "sonar_max_age", "stop_decel"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"safety.{name} must be a finite number > 0, got {v!r}")
        for name in ("debounce", "guard_latency", "guard_margin", "link_timeout"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"safety.{name} must be a finite number >= 0, got {v!r}")
        if isinstance(self.max_contacts, bool) or int(self.max_contacts) != self.max_contacts \
                or self.max_contacts < 1:
            raise ValueError(f"safety.max_contacts must be an integer >= 1, got {self.max_contacts!r}")
        if not self.frontal_half_angle < math.pi:
            raise ValueError(f"safety.frontal_half_angle must be < pi, got {self.frontal_half_angle!r}")


# ----------------------------------------------------------------------------------------------
# Bumper geometry


def bumper_angles(n: int = 12) -> np.ndarray:
    """Centre angle (n,) [rad] of bumper k = 2 pi k / n in base_link."""
    return 2.0 * math.pi * np.arange(n) / n


def contact_runs(pressed: Sequence[bool]) -> List[List[int]]:
    """Cyclic runs of adjacent pressed bumpers, e.g. [1,1,0,...,0,1] -> [[11, 0, 1]]."""
    p = [bool(v) for v in pressed]
    n = len(p)
    if not any(p):
        return []
    if all(p):
        return [list(range(n))]
    start = next(i for i in range(n) if not p[i])        # a released bumper: runs never wrap past it
    runs, cur = [], []
    for j in range(1, n + 1):
        k = (start + j) % n
        if p[k]:
            cur.append(k)
        elif cur:
            runs.append(cur)
            cur = []
    if cur:
        runs.append(cur)
    return runs


def describe(pressed: Sequence[bool]) -> str:
    """'bumpers [2, 3]' for the reason texts."""
    return f"bumpers {[int(k) for k in np.flatnonzero(np.asarray(pressed, bool))]}"


# ----------------------------------------------------------------------------------------------
# Guarded creep


class ContactMonitor:
    """Classifies the contacts of one guarded creep (see the module docstring for the rules).

    ``update(now, pressed, travel_dir, travelled)`` on every bumper state: ``travel_dir`` [rad] the
    direction of travel in base_link (None when not translating), ``travelled`` [m] the distance the
    base has covered so far (any monotone odometer). Returns None (allowed) or the reason text of a
    hard contact. ``contacts`` counts onsets; ``max_bumpers`` the largest pressed set seen.
    """

    def __init__(self, settings: SafetySettings, n: int = 12):
        self.s = settings
        self.angles = bumper_angles(n)
        self.in_contact = False
        self.contact_start = 0.0
        self.travel_start = 0.0
        self.last_pressed = -math.inf
        self.pair_start: Optional[float] = None
        self.onsets: List[float] = []
        self.contacts = 0
        self.max_bumpers = 0
        self.seen_sets: set = set()

    def update(self, now: float, pressed: Sequence[bool], travel_dir: Optional[float],
               travelled: float) -> Optional[str]:
        s = self.s
        p = np.asarray(pressed, dtype=bool)
        runs = contact_runs(p)
        if not runs:
            if self.in_contact and now - self.last_pressed > s.debounce:
                self.in_contact = False
                self.pair_start = None
            return None
        self.seen_sets.add(tuple(int(k) for k in np.flatnonzero(p)))
        self.max_bumpers = max(self.max_bumpers, int(p.sum()))
        if not self.in_contact or now - self.last_pressed > s.debounce:      # a new contact
            self.in_contact = True
            self.contact_start = now
            self.travel_start = travelled
            self.pair_start = None
            self.onsets.append(now)
            self.contacts += 1
        self.last_pressed = now
        if len(runs) > 1:
            return f"hard contact: separate contacts on {describe(p)} (squeezed between two obstacles)"
        run = runs[0]
        if len(run) >= 3:
            return f"hard contact: planar contact on {describe(p)} (a wall, not an edge)"
        if travel_dir is not None:
            for k in run:
                off = abs(_wrap(float(self.angles[k]) - travel_dir))
                if off < s.frontal_half_angle:
                    return (f"hard contact: bumper {k} is {math.degrees(off):.0f} deg from the direction "
                            f"of travel (pushing into an obstacle)")
        if len(run) == 2:
            if self.pair_start is None:
                self.pair_start = now
            elif now - self.pair_start > s.max_pair_time:
                return (f"hard contact: vertex contact on {describe(p)} for {now - self.pair_start:.2f} s "
                        f"> {s.max_pair_time:g} s")
        else:
            self.pair_start = None
        if now - self.contact_start > s.max_contact_time:
            return f"hard contact: one contact for {now - self.contact_start:.1f} s > {s.max_contact_time:g} s"
        if travelled - self.travel_start > s.max_contact_travel:
            return (f"hard contact: {travelled - self.travel_start:.2f} m travelled in contact "
                    f"> {s.max_contact_travel:g} m")
        self.onsets = [t for t in self.onsets if now - t <= s.contact_window]
        if len(self.onsets) > s.max_contacts:
            return (f"hard contact: {len(self.onsets)} contacts within {s.contact_window:g} s "
                    f"> {s.max_contacts} (recurring)")
        return None


# ----------------------------------------------------------------------------------------------
# E-stop latch


class EStopLatch:
    """The latched e-stop state and the rising-edge bumper rule (module docstring).

    ``active``, ``reason`` (REASON_*), ``reason_text``, ``bumpers`` (n,) bool as latched.
    """

    def __init__(self, n: int = 12):
        self.n = n
        self.angles = bumper_angles(n)
        self.unit = np.column_stack([np.cos(self.angles), np.sin(self.angles)])
        self.pressed = np.zeros(n, dtype=bool)
        self.ack = np.zeros(n, dtype=bool)
        self.active = False
        self.reason = REASON_NONE
        self.reason_text = ""
        self.bumpers = np.zeros(n, dtype=bool)
        self.trips = 0

    def on_bumpers(self, pressed: Sequence[bool], monitor: Optional[ContactMonitor] = None,
                   now: float = 0.0, travel_dir: Optional[float] = None,
                   travelled: float = 0.0) -> bool:
        """New bumper state (n,). ``monitor``: the ContactMonitor of an active guarded creep (None
        outside one). Returns True when this state trips the latch."""
        p = np.asarray(pressed, dtype=bool).reshape(-1)
        if p.shape != (self.n,):
            raise ValueError(f"expected {self.n} bumpers, got {p.shape[0]}")
        self.pressed = p.copy()
        self.ack &= p
        if self.active:
            return False
        if monitor is not None:
            hard = monitor.update(now, p, travel_dir, travelled)
            if hard is not None:
                self.trip(REASON_HARD_CONTACT, hard, p)
                return True
            self.ack |= p
            return False
        new = p & ~self.ack
        if np.any(new):
            self.trip(REASON_BUMPER, f"unexpected press of {describe(new)}", p)
            return True
        return False

    def trip(self, reason: int, text: str, bumpers: Optional[Sequence[bool]] = None) -> None:
        """Latch with ``reason`` (an earlier active latch keeps its reason)."""
        if self.active:
            return
        self.active = True
        self.reason = int(reason)
        self.reason_text = text
        self.bumpers = np.asarray(self.pressed if bumpers is None else bumpers, dtype=bool).copy()
        self.trips += 1

    def reset(self) -> str:
        """Clear the latch; the bumpers pressed now are acknowledged. Returns a description."""
        was = self.reason_text if self.active else "not active"
        self.active = False
        self.reason = REASON_NONE
        self.reason_text = ""
        self.bumpers = np.zeros(self.n, dtype=bool)
        self.ack = self.pressed.copy()
        held = f"; acknowledged {describe(self.ack)}" if self.ack.any() else ""
        return f"reset ({was}){held}"

    def gate(self, twist) -> np.ndarray:
        """Twist (3,) allowed now: zeros while active, else without the translation into any
        acknowledged pressed bumper."""
        t = np.array(twist, dtype=float).reshape(3)
        if self.active:
            return np.zeros(3)
        for k in np.flatnonzero(self.ack & self.pressed):
            c = float(t[:2] @ self.unit[k])
            if c > 0.0:
                t[:2] -= c * self.unit[k]
        return t


# ----------------------------------------------------------------------------------------------
# Sonar guard


def stopping_distance(v: float, decel: float, latency: float, margin: float) -> float:
    """D(v) = v^2/(2 a) + L v + margin [m] for speed v >= 0 [m/s]."""
    return v * v / (2.0 * decel) + latency * v + margin


def guard_speed(free: float, decel: float, latency: float, margin: float) -> float:
    """Largest v >= 0 with D(v) <= free: -a L + sqrt((a L)^2 + 2 a (free - margin)); 0 when
    free <= margin; +inf for free = +inf."""
    if math.isinf(free) and free > 0:
        return math.inf
    if not free > margin:
        return 0.0
    aL = decel * latency
    return -aL + math.sqrt(aL * aL + 2.0 * decel * (free - margin))


class SonarGuard:
    """Latest reading per sonar and the free distance / speed cap in a direction of travel.

    ``angles`` (n,) sensor axes [rad] in base_link, ``mount_radius`` [m] from the centre,
    ``body_radius`` [m] the shell's circumradius.
    """

    def __init__(self, angles: Sequence[float], mount_radius: float, body_radius: float,
                 settings: SafetySettings):
        self.angles = np.asarray(angles, dtype=float)
        self.mount = float(mount_radius)
        self.body = float(body_radius)
        self.s = settings
        self.range = np.full(len(self.angles), math.inf)
        self.stamp = np.full(len(self.angles), -math.inf)

    def update(self, k: int, r: float, stamp: float) -> None:
        """Reading r [m] (REP-117: +inf no echo, -inf below the minimum range) of sensor k at stamp [s].
        Raises ValueError for a bad index or NaN."""
        if not 0 <= k < len(self.angles):
            raise ValueError(f"sonar index {k} out of range 0..{len(self.angles) - 1}")
        if math.isnan(r):
            raise ValueError(f"sonar {k}: NaN range")
        if math.isinf(r) and r > 0 and math.isfinite(self.range[k]) \
                and stamp - self.stamp[k] <= self.s.sonar_max_age:
            return          # no echo after a fresh echo: a specular dropout, keep the echo until it ages out
        self.range[k] = 0.0 if (math.isinf(r) and r < 0) else float(r)
        self.stamp[k] = float(stamp)

    def free_distance(self, direction: float, now: float) -> Tuple[float, Optional[int]]:
        """(free distance ahead [m], sensor giving it) along ``direction`` [rad]; (inf, None) when no
        fresh reading in the cone sees anything."""
        best, who = math.inf, None
        for k, a in enumerate(self.angles):
            off = _wrap(float(a) - direction)
            if abs(off) > self.s.guard_cone_half_angle or now - self.stamp[k] > self.s.sonar_max_age:
                continue
            r = self.range[k]
            if math.isinf(r):
                continue
            d = (self.mount + r) * math.cos(off) - self.body
            if d < best:
                best, who = d, k
        return best, who

    def speed_cap(self, direction: float, now: float) -> Tuple[float, float, Optional[int]]:
        """(v_cap [m/s], free distance [m], sensor) for travel along ``direction``."""
        d, k = self.free_distance(direction, now)
        s = self.s
        return guard_speed(d, s.guard_decel, s.guard_latency, s.guard_margin), d, k


def guard_text(sensor: int, free: float, direction: float, vcap: float) -> str:
    """What the sonar guard says when it caps or stops a goal (FollowPath's result message of an
    OBSTRUCTED goal is ``obstructed: `` + this); :func:`parse_guard_text` reads it back."""
    return (f"sonar_{sensor} sees an obstacle {free:.2f} m ahead of the shell "
            f"(direction {math.degrees(direction):.0f} deg): speed cap {vcap:.2f} m/s")


_GUARD_RE = re.compile(r"sonar_(\d+) sees an obstacle (-?[\d.]+) m ahead of the shell \(direction (-?[\d.]+) deg\)")


def parse_guard_text(text: str) -> Optional[Tuple[int, float, float]]:
    """(sensor, free distance [m], travel direction in base_link [rad]) from a :func:`guard_text`
    inside ``text``; None when there is none."""
    m = _GUARD_RE.search(text or "")
    if not m:
        return None
    return int(m.group(1)), float(m.group(2)), math.radians(float(m.group(3)))


def guard_obstacle(sensor: int, free: float, direction: float, angles: Sequence[float],
                   body_radius: float) -> Optional[np.ndarray]:
    """The echoing point in base_link that made the guard report ``free`` along ``direction``
    (the inverse of :meth:`SonarGuard.free_distance`: on sensor ``sensor``'s axis at
    (free + body) / cos(axis - direction) from the centre); None for a sensor not in the list."""
    if not 0 <= sensor < len(angles):
        return None
    a = float(angles[sensor])
    c = math.cos(_wrap(a - direction))
    if c <= 1e-3:
        return None
    d = (free + body_radius) / c
    return np.array([d * math.cos(a), d * math.sin(a)])


# ----------------------------------------------------------------------------------------------
# Link watchdog


class LinkWatchdog:
    """States: ``waiting`` (nothing heard yet), ``ok``, ``tripped`` (module docstring)."""

    def __init__(self, timeout: float):
        if not (math.isfinite(timeout) and timeout >= 0):
            raise ValueError(f"link_timeout must be a finite number >= 0, got {timeout!r}")
        self.timeout = float(timeout)
        self.state = "waiting"
        self.last: Optional[float] = None
        self.tripped_at: Optional[float] = None
        self.last_trip: Optional[float] = None     # the latest trip's time, kept after it clears
        self.trips = 0

    def activity(self, now: float) -> None:
        """Any sign of life from the offboard side (heartbeat, cmd_vel, goal, cancel)."""
        self.last = float(now) if self.last is None else max(self.last, float(now))
        if self.state == "waiting":
            self.state = "ok"

    def command(self, now: float) -> bool:
        """A fresh command (cmd_vel, goal): activity, and clears a trip. Returns True if it cleared one."""
        self.activity(now)
        if self.state == "tripped":
            self.state = "ok"
            self.tripped_at = None
            return True
        return False

    def update(self, now: float) -> bool:
        """Check the silence at ``now``; True exactly when it trips now."""
        if self.state != "ok" or self.timeout <= 0 or self.last is None:
            return False
        if now - self.last > self.timeout:
            self.state = "tripped"
            self.tripped_at = self.last_trip = float(now)
            self.trips += 1
            return True
        return False

    @property
    def tripped(self) -> bool:
        return self.state == "tripped"

    def stale(self, stamp: float) -> str:
        """Why a command stamped ``stamp`` [s, the base's clock; 0 = unstamped] is stale, or "".

        A command sent before the link was lost can arrive after it returns (a reliable sample held
        while the link was down): once the watchdog has tripped, a command stamped before that trip
        is stale, and while it is tripped an unstamped one cannot be told from a stale one. A fresh
        command carries a stamp after the trip (FollowPath ``start_time``, the twist's header stamp)."""
        if self.last_trip is None:
            return ""
        if stamp == 0.0:
            return ("unstamped while the link watchdog is tripped (a fresh command carries its send "
                    "time: FollowPath start_time, the twist's header stamp)") if self.tripped else ""
        if stamp < self.last_trip:
            return (f"stamped {stamp:.3f} s, before the link watchdog tripped at {self.last_trip:.3f} s "
                    f"(sent before the link was lost)")
        return ""

    def silence(self, now: float) -> float:
        """Seconds since the last activity (inf when nothing heard)."""
        return math.inf if self.last is None else max(0.0, now - self.last)


class StopRamp:
    """A controlled stop of a twist: all components scaled by one factor falling from 1 to 0 at the
    faster of |v0|/decel and |w0|/yaw_decel (the direction of motion is kept)."""

    def __init__(self, twist0, now: float, decel: float, yaw_decel: float):
        self.v0 = np.array(twist0, dtype=float).reshape(3)
        self.t0 = float(now)
        sp, w = math.hypot(self.v0[0], self.v0[1]), abs(self.v0[2])
        self.duration = max(sp / decel, w / yaw_decel)

    def __call__(self, now: float) -> np.ndarray:
        if self.duration <= 0:
            return np.zeros(3)
        f = max(0.0, 1.0 - (now - self.t0) / self.duration)
        return self.v0 * f

    def done(self, now: float) -> bool:
        return now - self.t0 >= self.duration
