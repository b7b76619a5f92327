"""Draft an a-priori plan (``mobi_plan/1``) from a simulator world file, blurred like a sketch.

Pure module (numpy + yaml, no rclpy). ``draft_plan(world, seed, blur) -> Plan``: what a person who
walked the building would write down, from the simulator's truth (``mobi_world/1``):

* halls: axis = the long centreline of the hall polygon's minimum-area bounding rectangle, from one
  end to the other; width = the rectangle's short side. The start hall runs away from the robot's
  start (the start projects into its first half); every other hall runs away from the junction by
  which it is first reached from the start hall (breadth first), else east / north.
  Limit: a non-rectangular hall polygon (an L, a T) gets one straight axis through the middle of its
  bounding rectangle, which may run outside the floor. Split such a hall into rectangular halls in
  the world file for a useful plan.
* junctions: where two hall polygons touch or overlap; ``at`` on each axis is the projection of the
  shared region's centroid, estimated from boundary samples (every 5 cm) of each polygon lying in
  or on the other. One junction per pair of halls.
* doors: the hall whose polygon boundary is nearest the door centre (doors farther than 1.5 m from
  every hall are left out, with a note); ``at`` = projection on that hall's axis; side = the side of
  the axis it lies on; order = rank by ``at``; state ``unknown`` (a person may not know).
* rooms: from the doors' ``leads_to`` (a room may have several doors); size = the room polygon's
  bounding box (x extent, y extent); goal_depth = min(1.2, 0.45 x the room's depth across the door)
  (the smallest over its doors).
* a world without halls gets one pseudo-hall, ``pseudo_hall``, the minimum-area rectangle of all
  its wall points (the whole floor), so every world drafts to a usable (if crude) plan.
* halls not reachable from the start hall through junctions are left out (with a note), with
  their doors and rooms.

Blur (seeded, ``numpy.random.default_rng(seed)``): hall centre +-N(0, 0.15 m) per coordinate, hall
heading N(0, 1.5 deg) (the axis rotated about its centre), hall widths x(1 + N(0, 5 %)), every ``at``
(doors, junction ends) +N(0, 0.15 m) clipped to the hall, the start position +N(0, 0.15 m) and
heading N(0, 1.5 deg), room sizes x(1 + N(0, 5 %)); door widths stay nominal. ``Blur.none()`` gives
the exact geometry.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .plan import (DEFAULT_GOAL_DEPTH, Building, Door, Hall, Junction, JunctionEnd, Plan,
                   Room, Start, parse_plan, plan_to_dict)

__all__ = ["Blur", "draft_plan", "draft_plan_with_notes", "min_area_rect", "PSEUDO_HALL"]

PSEUDO_HALL = "pseudo_hall"
DOOR_MAX_DIST = 1.5     # [m] a door farther than this from every hall boundary is left out
_SAMPLE = 0.05          # [m] boundary sample spacing for junction regions
_TOUCH = 0.02           # [m] "on the other polygon's boundary"


@dataclass(frozen=True)
class Blur:
    """How rough the sketch is: standard deviations."""

    position: float = 0.15                 # [m] positions and every ``at``
    heading: float = math.radians(1.5)     # [rad] hall headings, start heading
    size: float = 0.05                     # relative, room sizes
    width: float = 0.05                    # relative, hall widths

    @classmethod
    def none(cls) -> "Blur":
        """Exact geometry."""
        return cls(0.0, 0.0, 0.0, 0.0)


# ----------------------------------------------------------------------------------------------
# geometry helpers

def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull (Andrew's monotone chain), counter-clockwise, (h, 2)."""
    pts = sorted(set(map(tuple, np.round(np.asarray(points, float), 12))))
    if len(pts) <= 2:
        return np.array(pts, float)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1], float)


def min_area_rect(points) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Minimum-area bounding rectangle of ``points`` (n, 2) (rotating calipers on the hull).

    Returns (centre (2,), u (2,) unit long-side direction, length along u, width across) [m].
    """
    hull = _hull(points)
    best = None
    for i in range(len(hull)):
        e = hull[(i + 1) % len(hull)] - hull[i]
        n = math.hypot(*e)
        if n <= 1e-12:
            continue
        u = e / n
        v = np.array([-u[1], u[0]])
        a, b = hull @ u, hull @ v
        area = (a.max() - a.min()) * (b.max() - b.min())
        if best is None or area < best[0] - 1e-9:
            best = (area, u, v, a, b)
    _, u, v, a, b = best
    la, lb = a.max() - a.min(), b.max() - b.min()
    centre = u * (a.max() + a.min()) / 2 + v * (b.max() + b.min()) / 2
    if lb > la:
        u, la, lb = v, lb, la
    # canonical direction: east, else north
    if u[0] < -1e-9 or (abs(u[0]) <= 1e-9 and u[1] < 0):
        u = -u
    return centre, u, float(la), float(lb)


def _seg_dist(p, poly) -> float:
    a = poly
    b = np.roll(poly, -1, axis=0)
    ab = b - a
    L2 = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    q = a + t[:, None] * ab
    return float(np.min(np.hypot(*(p - q).T)))


def _inside(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd point in polygon, vectorised over ``pts`` (n, 2)."""
    x, y = pts[:, 0], pts[:, 1]
    inside = np.zeros(len(pts), bool)
    for i in range(len(poly)):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % len(poly)]
        cond = (y0 > y) != (y1 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= cond & (xc > x)
    return inside


def _near_boundary(pts: np.ndarray, poly: np.ndarray, tol: float) -> np.ndarray:
    a = poly[None, :, :]
    b = np.roll(poly, -1, axis=0)[None, :, :]
    ab = b - a
    L2 = np.sum(ab * ab, axis=2)
    p = pts[:, None, :]
    t = np.clip(np.sum((p - a) * ab, axis=2) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    q = a + t[..., None] * ab
    return np.min(np.linalg.norm(p - q, axis=2), axis=1) <= tol


def _boundary_samples(poly: np.ndarray) -> np.ndarray:
    out = []
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        n = max(1, int(math.ceil(math.hypot(*(b - a)) / _SAMPLE)))
        t = np.arange(n) / n
        out.append(a + t[:, None] * (b - a))
    return np.concatenate(out)


def _shared_centroid(pa: np.ndarray, pb: np.ndarray) -> np.ndarray | None:
    """Centroid estimate of where polygons ``pa`` and ``pb`` touch or overlap, else None."""
    sa, sb = _boundary_samples(pa), _boundary_samples(pb)
    ina = _inside(sa, pb) | _near_boundary(sa, pb, _TOUCH)
    inb = _inside(sb, pa) | _near_boundary(sb, pa, _TOUCH)
    pts = np.concatenate([sa[ina], sb[inb]])
    if len(pts) < 2:
        return None
    return pts.mean(axis=0)


# ----------------------------------------------------------------------------------------------

def _load(world):
    from mobi_sim.world import World, load_world

    if isinstance(world, World):
        return world
    return load_world(world)


def draft_plan(world, seed: int = 0, blur: Blur = Blur()) -> Plan:
    """A validated ``Plan`` drafted from ``world`` (a ``mobi_sim.world.World`` or a path)."""
    return draft_plan_with_notes(world, seed, blur)[0]


def draft_plan_with_notes(world, seed: int = 0, blur: Blur = Blur()) -> tuple[Plan, list]:
    """``draft_plan`` and the notes on what was left out or approximated (list of str)."""
    w = _load(world)
    rng = np.random.default_rng(seed)
    notes: list[str] = []
    start_xy = np.asarray(w.robot_start[:2], float)

    polys = {hid: np.asarray(p, float) for hid, p in w.halls.items()}
    if not polys:
        keep = [k for k, o in enumerate(w.seg_owner) if "." not in o]   # walls, not door panels
        pts = np.asarray(w.segments, float)[keep].reshape(-1, 2)
        centre, u, la, lb = min_area_rect(pts)
        v = np.array([-u[1], u[0]])
        rect = np.array([centre + sx * u * la / 2 + sy * v * lb / 2
                         for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        polys = {PSEUDO_HALL: rect}
        notes.append(f"the world has no halls: one pseudo-hall {PSEUDO_HALL!r} spans the whole floor "
                     f"({la:.2f} m x {lb:.2f} m)")

    # exact hall rectangles
    rect = {}
    for hid, poly in polys.items():
        centre, u, la, lb = min_area_rect(poly)
        area = abs(0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1]))
        if area < 0.9 * la * lb:
            notes.append(f"hall {hid!r} is not rectangular ({area:.1f} of {la * lb:.1f} m^2 of its "
                         f"bounding rectangle): its straight axis is a poor sketch")
        rect[hid] = [centre, u, la, lb]

    # start hall: containing the robot start, else the nearest boundary
    start_hall = next((h for h, p in polys.items() if _inside(start_xy[None], p)[0]), None)
    if start_hall is None:
        start_hall = min(polys, key=lambda h: _seg_dist(start_xy, polys[h]))
        notes.append(f"the robot start is in no hall; nearest is {start_hall!r}")

    # junctions between every pair of halls (exact points)
    ids = list(polys)
    pairs = []
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            ctr = _shared_centroid(polys[a], polys[b])
            if ctr is not None:
                pairs.append((a, b, ctr))

    def at_of(hid, xy):
        centre, u, la, _ = rect[hid]
        return float((np.asarray(xy) - centre) @ u + la / 2)

    # orientation: start hall away from the start; others away from the junction reaching them
    if at_of(start_hall, start_xy) > rect[start_hall][2] / 2:
        rect[start_hall][1] = -rect[start_hall][1]
    reached = [start_hall]
    frontier = [start_hall]
    while frontier:
        nxt = []
        for h in frontier:
            for a, b, ctr in pairs:
                other = b if a == h else a if b == h else None
                if other is None or other in reached:
                    continue
                if at_of(other, ctr) > rect[other][2] / 2:
                    rect[other][1] = -rect[other][1]
                reached.append(other)
                nxt.append(other)
        frontier = nxt
    for hid in ids:
        if hid not in reached:
            notes.append(f"hall {hid!r} is not reachable from the start hall {start_hall!r}: left out")
    hall_ids = [h for h in ids if h in reached]   # world order

    # doors: nearest hall boundary
    door_rec = []
    for d in w.doors:
        ctr = np.asarray(d["center"], float)
        dist = {h: _seg_dist(ctr, polys[h]) for h in hall_ids}
        h = min(hall_ids, key=lambda k: dist[k])
        if dist[h] > DOOR_MAX_DIST:
            notes.append(f"door {d['id']!r} is {dist[h]:.2f} m from the nearest hall: left out")
            continue
        centre, u, la, _ = rect[h]
        rel = ctr - centre
        lat = float(u[0] * rel[1] - u[1] * rel[0])
        side = "left" if lat >= 0 else "right"
        door_rec.append(dict(id=d["id"], hall=h, at=at_of(h, ctr), side=side, width=float(d["width"]),
                             leads_to=d["leads_to"], normal=np.asarray(d["normal"], float)))

    # rooms
    room_doors: dict[str, list] = {}
    for d in door_rec:
        if d["leads_to"] is not None:
            room_doors.setdefault(d["leads_to"], []).append(d)

    # ---- blur, in a fixed order: halls, junctions, doors, rooms, start
    halls: dict[str, Hall] = {}
    for hid in hall_ids:
        centre, u, la, lb = rect[hid]
        c = centre + rng.normal(0.0, 1.0, 2) * blur.position
        th = math.atan2(u[1], u[0]) + rng.normal() * blur.heading
        ub = np.array([math.cos(th), math.sin(th)])
        width = lb * (1.0 + rng.normal() * blur.width)
        p0, p1 = c - ub * la / 2, c + ub * la / 2
        halls[hid] = Hall(hid, (tuple(map(float, p0)), tuple(map(float, p1))), float(width))

    def blur_at(hid, at):
        L = halls[hid].length
        return float(min(max(at + rng.normal() * blur.position, 0.0), L))

    junctions: dict[str, Junction] = {}
    for a, b, ctr in pairs:
        if a not in halls or b not in halls:
            continue
        jid = f"j_{a}_{b}"
        junctions[jid] = Junction(jid, (JunctionEnd(a, blur_at(a, at_of(a, ctr))),
                                        JunctionEnd(b, blur_at(b, at_of(b, ctr)))))

    for d in door_rec:
        d["exact_at"] = d["at"]
        d["at"] = blur_at(d["hall"], d["at"])
    doors: dict[str, Door] = {}
    for hid in hall_ids:
        lst = sorted((d for d in door_rec if d["hall"] == hid), key=lambda d: (d["at"], d["exact_at"]))
        for rank, d in enumerate(lst, start=1):
            d["order"] = rank
    for d in door_rec:
        doors[d["id"]] = Door(d["id"], d["hall"], d["at"], d["side"], d["width"], d["leads_to"],
                              d["order"], "unknown")

    rooms: dict[str, Room] = {}
    for rid, ds in room_doors.items():
        poly = np.asarray(w.rooms[rid], float)
        ext = poly.max(axis=0) - poly.min(axis=0)
        size = ext * (1.0 + rng.normal(0.0, 1.0, 2) * blur.size)
        depth = min(float(np.ptp(poly @ d["normal"])) for d in ds)
        rooms[rid] = Room(rid, tuple(d["id"] for d in ds), (float(size[0]), float(size[1])),
                          float(min(DEFAULT_GOAL_DEPTH, 0.45 * depth)))

    sh = halls[start_hall]
    sp = start_xy + rng.normal(0.0, 1.0, 2) * blur.position
    at, lat = sh.project(sp)
    at = min(max(at, 0.0), sh.length)
    lat = min(max(lat, -sh.width / 2), sh.width / 2)
    sp = sh.point(at, lat)
    yaw = float(w.robot_start[2]) + rng.normal() * blur.heading
    yaw = math.atan2(math.sin(yaw), math.cos(yaw))
    start = Start(start_hall, (float(sp[0]), float(sp[1]), yaw))

    bid = (w.building or {}).get("id") or f"{w.name}_building"
    plan = Plan(name=w.name, building=Building(bid, tuple(hall_ids)), start=start, halls=halls,
                junctions=junctions, doors=doors, rooms=rooms,
                description=f"drafted from world {w.name!r}", source=str(w.source))
    # the draft must satisfy the format's own rules
    checked = parse_plan(plan_to_dict(plan), f"<draft of {w.source or w.name}>")
    return checked, notes
