"""The path level of the planner and the geometry of a mission, in ``map`` (pure: numpy only).

The a-priori plan is a sketch in its own coordinates. The robot is put down at the plan's start
pose, and ``map`` is the frame of its first stop, so the plan is carried into map through the
start pose (``halls_in_map``). Once the world model has found a hall (two parallel walls) and
named it after the plan's, the plan's hall is re-aligned on it: the found direction and centreline
replace the sketch's, the distances along it are kept (``realign``). Doors found by sensing
replace the sketch's predicted ones (``doors_from_objects``).

Path level: the robot drives along a hall's centreline in legs; the length of each leg is where
the odometry's predicted position uncertainty would pass ``sense_sigma`` (the base's own
odometry covariance model, compounded along the leg), within [``min_spacing``, ``max_spacing``];
there it stops and senses. In a hall the world model has not found yet, the legs are at most
``map_spacing``, split evenly (``leg_spacing``), so that its walls are seen from places apart.
Every leg keeps the robot's radius plus ``margin`` from the walls and points the world model has
found: when the centreline does not, the leg's end moves across the hall to the clearest lateral
offset that does (``clear_lateral``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from mobi_common import se2

KIND_WALL, KIND_DOOR, KIND_HALL = 2, 3, 5
STATE_UNKNOWN, STATE_OPEN, STATE_CLOSED = 0, 1, 2
STATE_NAMES = {STATE_UNKNOWN: "unknown", STATE_OPEN: "open", STATE_CLOSED: "closed"}


@dataclass(frozen=True)
class PathSettings:
    radius: float = 0.325             # [m] the robot's
    margin: float = 0.12              # [m] kept beyond the radius from walls and points found
    sense_sigma: float = 0.03         # [m] sense where the predicted position 1-sigma would pass this
    min_spacing: float = 0.8          # [m] legs between stops at least ...
    max_spacing: float = 2.5          # ... and at most this long
    map_spacing: float = 1.2          # [m] ... and at most this in a hall not found yet (evenly split)
    merge_tail: float = 0.6           # [m] a stop this close to the station is merged with it
    approach: float = 0.45            # [m] the point in front of a doorway, on its axis
    step: float = 0.1                 # [m] prediction step of the odometry model


@dataclass(frozen=True)
class HallFrame:
    """A hall's axis in map: p0 + at * axis (+ lateral * left normal)."""
    id: str
    p0: np.ndarray
    axis: np.ndarray
    width: float
    length: float
    found: bool = False

    @property
    def left(self) -> np.ndarray:
        return np.array([-self.axis[1], self.axis[0]])

    @property
    def heading(self) -> float:
        return math.atan2(self.axis[1], self.axis[0])

    def point(self, at: float, lateral: float = 0.0) -> np.ndarray:
        return self.p0 + at * self.axis + lateral * self.left

    def locate(self, xy) -> Tuple[float, float]:
        d = np.asarray(xy, float)[:2] - self.p0
        return float(d @ self.axis), float(d @ self.left)


@dataclass(frozen=True)
class DoorGoal:
    """A doorway in map: centre on the wall face, unit normal into the room, width, state."""
    id: str
    centre: np.ndarray
    normal: np.ndarray
    width: float
    state: int = STATE_UNKNOWN
    found: bool = False


def to_map(plan) -> np.ndarray:
    """T_map,plan: the plan's sketch frame seen from map (the robot's start pose in the sketch)."""
    return se2.inverse(np.asarray(plan.start.pose, float))


def halls_in_map(plan) -> Dict[str, HallFrame]:
    T = to_map(plan)
    out = {}
    for h in plan.halls.values():
        p0 = se2.compose(T, np.array([h.p0[0], h.p0[1], 0.0]))[:2]
        p1 = se2.compose(T, np.array([h.p1[0], h.p1[1], 0.0]))[:2]
        d = p1 - p0
        L = float(np.linalg.norm(d))
        out[h.id] = HallFrame(h.id, p0, d / L, float(h.width), L)
    return out


def realign(frame: HallFrame, direction: float, offset: float, width: float) -> HallFrame:
    """The plan's hall moved onto a found one (direction mod pi, centreline offset in the normal
    form x cos(d + pi/2) + y sin(d + pi/2) = offset): same distances along, found geometry."""
    ax = np.array([math.cos(direction), math.sin(direction)])
    if float(ax @ frame.axis) < 0:
        ax = -ax
    nd = np.array([-math.sin(direction), math.cos(direction)])
    mid = frame.point(0.5 * frame.length)
    # keep the along-hall position of the sketch's middle; put it on the found centreline
    mid = mid + (offset - float(mid @ nd)) * nd
    p0 = mid - 0.5 * frame.length * ax
    return HallFrame(frame.id, p0, ax, float(width), frame.length, True)


def halls_from_objects(plan, objects: Iterable) -> Dict[str, HallFrame]:
    """The plan's halls in map, re-aligned on every found hall named after one of them."""
    frames = halls_in_map(plan)
    for o in objects:
        if o.kind == KIND_HALL and o.name in frames and len(o.values) >= 3:
            w, d, off = (float(v) for v in o.values[:3])
            if all(math.isfinite(v) for v in (w, d, off)):
                frames[o.name] = realign(frames[o.name], d, off, w)
    return frames


def doors_from_objects(objects: Sequence) -> Dict[str, DoorGoal]:
    """Named doors the world model found: centre, normal into the room (the door's geometry ends
    with the point 1 m in through it), width, state."""
    out = {}
    for o in objects:
        if o.kind != KIND_DOOR or not o.name or len(o.values) < 3 or len(o.geometry) < 8:
            continue
        c = np.array([float(o.values[0]), float(o.values[1])])
        n = np.array([float(o.geometry[6]), float(o.geometry[7])]) - np.array([float(o.geometry[0]), float(o.geometry[1])])
        L = float(np.linalg.norm(n))
        if not (np.all(np.isfinite(c)) and math.isfinite(L) and L > 1e-6):
            continue
        out[o.name] = DoorGoal(o.name, c, n / L, float(o.values[2]), int(o.state), True)
    return out


def predicted_door(plan, frames: Dict[str, HallFrame], door_id: str) -> DoorGoal:
    """Where the plan says a door is, on its (possibly re-aligned) hall: on the wall half the
    hall's width to its side."""
    d = plan.doors[door_id]
    f = frames[d.hall]
    sgn = 1.0 if d.side == "left" else -1.0
    state = {"open": STATE_OPEN, "closed": STATE_CLOSED}.get(d.state, STATE_UNKNOWN)
    return DoorGoal(door_id, f.point(d.at, sgn * 0.5 * f.width), sgn * f.left, float(d.width), state, False)


# --------------------------------------------------------------------------- sensing spacing
def predicted_sigma(cov: np.ndarray, heading: float, length: float, odo_settings, step: float = 0.1) -> float:
    """Position 1-sigma (largest axis) after driving ``length`` straight from a pose with
    covariance ``cov`` (3x3), by the base's odometry model (mobi_base.odometry)."""
    from mobi_base.odometry import accumulate

    pose = np.array([0.0, 0.0, heading])
    C = np.asarray(cov, float).copy()
    n = max(1, int(math.ceil(length / step)))
    d = np.array([length / n, 0.0, 0.0])
    for _ in range(n):
        pose, C = accumulate(pose, C, d, odo_settings)
    return float(math.sqrt(max(np.linalg.eigvalsh(0.5 * (C[:2, :2] + C[:2, :2].T)))))


def sense_spacing(cov: np.ndarray, heading: float, odo_settings, s: PathSettings = PathSettings()) -> float:
    """How far to drive before the next stop: the predicted position 1-sigma reaches
    ``sense_sigma`` there (bisection), clipped to [min_spacing, max_spacing]."""
    if predicted_sigma(cov, heading, s.max_spacing, odo_settings, s.step) <= s.sense_sigma:
        return s.max_spacing
    if predicted_sigma(cov, heading, s.min_spacing, odo_settings, s.step) >= s.sense_sigma:
        return s.min_spacing
    lo, hi = s.min_spacing, s.max_spacing
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        if predicted_sigma(cov, heading, mid, odo_settings, s.step) < s.sense_sigma:
            lo = mid
        else:
            hi = mid
    return lo


def next_stop(at_now: float, at_goal: float, spacing: float, s: PathSettings = PathSettings(),
              even: bool = False) -> float:
    """The along-hall position of the next stop toward ``at_goal``; the goal itself when it is
    within ``spacing + merge_tail``. ``even``: the legs to the goal split evenly (as many as
    ``spacing`` needs, ``merge_tail`` allowed on the whole), so that no two stops are close."""
    rem = at_goal - at_now
    if abs(rem) <= spacing + s.merge_tail:
        return at_goal
    if even:
        n = math.ceil((abs(rem) - s.merge_tail) / spacing)
        return at_now + rem / n
    return at_now + math.copysign(spacing, rem)


def leg_spacing(spacing: float, hall_found: bool, s: PathSettings = PathSettings()) -> tuple:
    """(spacing, even) of the next leg along a hall: the uncertainty's ``spacing``, or in a hall
    the world model has not found yet at most ``map_spacing``, split evenly. A hall is two walls,
    and a smooth (specular) wall echoes only at the foot of each stop's normal: its walls become
    walls (``min_wall_length``) only from stops along it far enough apart, and a leg of the
    uncertainty's length can pass the whole of a short hall (a branch to its door) with one stop."""
    if hall_found or spacing <= s.map_spacing:
        return spacing, False
    return s.map_spacing, True


# --------------------------------------------------------------------------- clearance
def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    L2 = float(ab @ ab)
    t = 0.0 if L2 < 1e-12 else min(1.0, max(0.0, float((p - a) @ ab) / L2))
    return float(np.linalg.norm(p - (a + t * ab)))


def segments_distance(a0, a1, b0, b1) -> float:
    """Distance between segments a0-a1 and b0-b1 (0 when they cross)."""
    a0, a1, b0, b1 = (np.asarray(v, float) for v in (a0, a1, b0, b1))

    def cross(u, v):
        return u[0] * v[1] - u[1] * v[0]
    d1, d2 = a1 - a0, b1 - b0
    den = cross(d1, d2)
    if abs(den) > 1e-12:
        t = cross(b0 - a0, d2) / den
        u = cross(b0 - a0, d1) / den
        if 0 <= t <= 1 and 0 <= u <= 1:
            return 0.0
    return min(segment_distance(a0, b0, b1), segment_distance(a1, b0, b1),
               segment_distance(b0, a0, a1), segment_distance(b1, a0, a1))


def clearance(a: np.ndarray, b: np.ndarray, walls: Sequence[Tuple[np.ndarray, np.ndarray]],
              points: Sequence[np.ndarray]) -> float:
    """Smallest distance from the robot's centre path a -> b to any found wall or point."""
    d = float("inf")
    for w0, w1 in walls:
        d = min(d, segments_distance(a, b, w0, w1))
    for p in points:
        d = min(d, segment_distance(np.asarray(p, float), a, b))
    return d


def clear_lateral(frame: HallFrame, start: np.ndarray, at: float, walls, points, s: PathSettings = PathSettings(),
                  candidates: Optional[Sequence[float]] = None) -> Tuple[float, float]:
    """(lateral offset of the leg's end, its clearance): the centreline if it keeps radius +
    margin from everything found, else the lateral within the hall's free width that keeps the
    most."""
    need = s.radius + s.margin
    half = max(0.0, 0.5 * frame.width - need)
    if candidates is None:
        candidates = [0.0] + [sgn * k * 0.05 for k in range(1, 13) for sgn in (1, -1)]
    best = (0.0, -1.0)
    for lat in candidates:
        if abs(lat) > half + 1e-9:
            continue
        c = clearance(np.asarray(start, float)[:2], frame.point(at, lat), walls, points)
        if c >= need:
            return lat, c
        if c > best[1]:
            best = (lat, c)
    return best


def walls_and_points(objects: Sequence, points: Sequence) -> Tuple[List[Tuple[np.ndarray, np.ndarray]], List[np.ndarray]]:
    """Found walls (end points) and the map's points not on a wall (posts, corners)."""
    walls = [(np.array(o.geometry[:2], float), np.array(o.geometry[2:4], float))
             for o in objects if o.kind == KIND_WALL and len(o.geometry) >= 4]
    pts = []
    for p in points:
        xy = np.array([p.position.x, p.position.y])
        if not any(segment_distance(xy, w0, w1) < 0.1 for w0, w1 in walls):
            pts.append(xy)
    return walls, pts


def look_aside_at(f: HallFrame, at_door: float, along: float, offset: float, end_margin: float = 0.5
                  ) -> Optional[float]:
    """Where along hall ``f`` to look at a door not found from in front of it: ``offset`` past it in
    the direction of travel ``along`` (+1 / -1), else as far before it, keeping ``end_margin`` from
    the hall's ends; None when neither fits (or ``offset`` <= 0).

    Seen from in front, an open door's jambs stand against the room behind them, whose grey changes
    along the edge (walls, floor, the sky above them), so the stereo finds no steady vertical there.
    From beside the door along the hall, the nearer jamb's recess face stands against the hall wall
    beside it: one steady step of grey, the edge stereo finds. The jamb farther from a viewpoint
    is seen that way from the other side: the approach has seen one, the look from past the door
    sees the other."""
    if offset <= 0:
        return None
    for sgn in (1.0 if along >= 0 else -1.0, -1.0 if along >= 0 else 1.0):
        at = at_door + sgn * offset
        if end_margin <= at <= f.length - end_margin:
            return at
    return None


def door_path(door: DoorGoal, depth: float, s: PathSettings = PathSettings()) -> List[np.ndarray]:
    """The doorway in map: in front of it on its axis, its centre, then ``depth`` into the room."""
    c, n = door.centre, door.normal
    return [c - s.approach * n, c, c + depth * n]


def goal_pose(door: DoorGoal, depth: float) -> np.ndarray:
    """The room's goal pose: ``depth`` in through the door on its axis, facing in."""
    p = door.centre + depth * door.normal
    return np.array([p[0], p[1], math.atan2(door.normal[1], door.normal[0])])
