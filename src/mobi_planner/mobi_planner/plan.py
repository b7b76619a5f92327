"""The a-priori plan: what a person would know of the building, file format ``mobi_plan/1``.

Pure module (numpy + yaml, no rclpy). The planner is told "go to office_105" and knows only this:
the halls (a sketched centreline and a nominal width each), where halls meet (junctions), the doors
along each hall (in order, on which side, roughly how far along) and the rooms behind them (nominal
size, how far in the robot should stop). No wall coordinates finer than a person's sketch; the
robot finds the real geometry by sensing. Full description of every key: ``docs/plan.md``.

All lengths [m], angles [rad], coordinates in the plan's own *sketch* frame (x east, y north,
roughly the building's). A hall's ``axis`` runs from its start point to its end point; ``at`` is
the distance along that axis from the start; "left" is to the left of the axis direction.

``load_plan(path) -> Plan`` reads and validates one file and raises ``PlanError("<file>: <key path>:
<reason>")`` for anything wrong, e.g. ``plans/x.yaml: doors[3].hall: unknown hall 'corridor_9'``.
"""
from __future__ import annotations

import math
import os
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from mobi_common.filecheck import KeyChecker, read_yaml

__all__ = ["FORMAT", "PlanError", "Hall", "JunctionEnd", "Junction", "Door", "Room", "Start",
           "Building", "Plan", "load_plan", "parse_plan", "plan_to_dict", "save_plan",
           "dump_plan", "default_plan_path", "plans_dir", "AT_TOL", "SIDES", "STATES"]

FORMAT = "mobi_plan/1"
SIDES = ("left", "right")
STATES = ("open", "closed", "unknown")
AT_TOL = 0.05          # [m] how far an ``at`` may lie outside [0, hall length]
START_TOL = 0.5        # [m] how far the start pose may lie beyond its hall's ends / half width
DEFAULT_GOAL_DEPTH = 1.2   # [m] cap of a room's default goal_depth


class PlanError(ValueError):
    """A plan that cannot be used. The message is ``<file>: <key path>: <reason>``."""


@dataclass(frozen=True)
class Hall:
    """A hall: sketched centreline ``axis`` ((x0, y0), (x1, y1)) [m], start -> end, and ``width`` [m]."""

    id: str
    axis: tuple
    width: float
    description: str = ""

    @property
    def p0(self) -> np.ndarray:
        return np.array(self.axis[0], dtype=float)

    @property
    def p1(self) -> np.ndarray:
        return np.array(self.axis[1], dtype=float)

    @property
    def length(self) -> float:
        """[m] start -> end of the axis."""
        return float(math.hypot(self.axis[1][0] - self.axis[0][0], self.axis[1][1] - self.axis[0][1]))

    @property
    def heading(self) -> float:
        """[rad] direction of the axis, atan2(dy, dx)."""
        return float(math.atan2(self.axis[1][1] - self.axis[0][1], self.axis[1][0] - self.axis[0][0]))

    def point(self, at: float, lateral: float = 0.0) -> np.ndarray:
        """(2,) sketch point ``at`` [m] along the axis, ``lateral`` [m] to its left (+) / right (-).

        p = p0 + at u + lateral n, u the unit axis direction, n = u turned +90 deg.
        """
        c, s = math.cos(self.heading), math.sin(self.heading)
        return np.array([self.axis[0][0] + at * c - lateral * s, self.axis[0][1] + at * s + lateral * c])

    def project(self, xy) -> tuple[float, float]:
        """(at, lateral) [m] of sketch point ``xy`` (2,) on the infinite axis line (at unclipped)."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        dx, dy = float(xy[0]) - self.axis[0][0], float(xy[1]) - self.axis[0][1]
        return dx * c + dy * s, -dx * s + dy * c


@dataclass(frozen=True)
class JunctionEnd:
    hall: str
    at: float          # [m] along that hall's axis


@dataclass(frozen=True)
class Junction:
    """Where halls meet: one place, ``at`` metres along each hall it connects."""

    id: str
    connects: tuple    # of JunctionEnd, >= 2, distinct halls
    description: str = ""

    def at_on(self, hall: str) -> float | None:
        for e in self.connects:
            if e.hall == hall:
                return e.at
        return None


@dataclass(frozen=True)
class Door:
    """A door opening onto ``hall``, ``at`` [m] along its axis, on its ``side`` (left|right)."""

    id: str
    hall: str
    at: float
    side: str
    width: float
    leads_to: str | None
    order: int         # 1-based rank along the hall (by at)
    state: str = "unknown"     # open|closed|unknown, as a person would know it
    description: str = ""


@dataclass(frozen=True)
class Room:
    """A room behind its ``doors``; ``size`` (x extent, y extent) [m] in the sketch frame;
    ``goal_depth`` [m]: where the robot should end, that far in through the door on its axis."""

    id: str
    doors: tuple
    size: tuple
    goal_depth: float
    description: str = ""


@dataclass(frozen=True)
class Start:
    hall: str
    pose: tuple        # (x, y, yaw) [m, m, rad] sketch


@dataclass(frozen=True)
class Building:
    id: str
    halls: tuple


@dataclass(frozen=True, eq=False)
class Plan:
    """A validated a-priori plan. Tables are dicts id -> record, in file order."""

    name: str
    building: Building
    start: Start
    halls: dict
    junctions: dict
    doors: dict
    rooms: dict
    description: str = ""
    source: str = ""
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # -- geometry ------------------------------------------------------------------------------
    def hall_length(self, hall: str) -> float:
        """[m] length of the hall's axis."""
        return self.halls[hall].length

    def hall_heading(self, hall: str) -> float:
        """[rad] heading of the hall's axis in the sketch frame."""
        return self.halls[hall].heading

    def hall_point(self, hall: str, at: float, lateral: float = 0.0) -> np.ndarray:
        """(2,) [m] sketch point ``at`` along ``hall``, ``lateral`` to the left (+) of its axis."""
        return self.halls[hall].point(at, lateral)

    def door_order(self, hall: str) -> list:
        """The doors of ``hall`` sorted by ``at`` (ties by order), as Door records."""
        key = ("door_order", hall)
        if key not in self._cache:
            if hall not in self.halls:
                raise KeyError(hall)
            self._cache[key] = sorted((d for d in self.doors.values() if d.hall == hall),
                                      key=lambda d: (d.at, d.order))
        return list(self._cache[key])

    def junctions_on(self, hall: str) -> list:
        """[(at, junction id)] on ``hall``, sorted by at."""
        return sorted((e.at, j.id) for j in self.junctions.values() for e in j.connects if e.hall == hall)

    def locate(self, pose_xy) -> tuple[str, float]:
        """(hall, at): the nearest point of any hall's axis segment to sketch point ``pose_xy``."""
        best = None
        for h in self.halls.values():
            at, lat = h.project(pose_xy)
            a = min(max(at, 0.0), h.length)
            d = math.hypot(at - a, lat)
            if best is None or d < best[0] - 1e-12:
                best = (d, h.id, a)
        return best[1], best[2]

    def start_station(self) -> tuple[str, float]:
        """(hall, at) of the start pose on its hall (clipped to the axis)."""
        h = self.halls[self.start.hall]
        at, _ = h.project(self.start.pose[:2])
        return h.id, min(max(at, 0.0), h.length)

    def places(self) -> dict:
        """Names a user can ``go_to``: id -> kind (room|door|hall|junction)."""
        out = {}
        for kind, table in (("room", self.rooms), ("door", self.doors), ("hall", self.halls),
                            ("junction", self.junctions)):
            for i in table:
                out[i] = kind
        return out

    def station(self, name: str) -> tuple[str, float]:
        """(hall, at) of a named place: a door's own; a junction's on its first hall; a hall's
        midpoint; a room's first door (not in closed state) else its first door. KeyError if unknown."""
        if name in self.doors:
            d = self.doors[name]
            return d.hall, d.at
        if name in self.junctions:
            e = self.junctions[name].connects[0]
            return e.hall, e.at
        if name in self.halls:
            return name, self.halls[name].length / 2
        if name in self.rooms:
            ds = [self.doors[d] for d in self.rooms[name].doors]
            d = next((d for d in ds if d.state != "closed"), ds[0])
            return d.hall, d.at
        raise KeyError(name)

    def summary(self) -> str:
        """A few human lines: counts, halls with lengths and door counts, the start."""
        lines = [f"plan {self.name!r} ({self.building.id}): {len(self.halls)} halls, "
                 f"{len(self.junctions)} junctions, {len(self.doors)} doors, {len(self.rooms)} rooms"]
        for h in self.halls.values():
            ds = self.door_order(h.id)
            js = [j for _, j in self.junctions_on(h.id)]
            lines.append(f"  {h.id}: {h.length:.2f} m x {h.width:.2f} m, heading "
                         f"{math.degrees(h.heading):.1f} deg, {len(ds)} doors"
                         + (f", junctions {', '.join(js)}" if js else ""))
        hall, at = self.start_station()
        lines.append(f"  start: {hall} at {at:.2f} m")
        return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# loading and validation

class _Checker(KeyChecker):
    error = PlanError

    def __init__(self, source: str):
        super().__init__(source)
        self.source = source


_TOP_REQUIRED = {"format", "start", "halls"}
_TOP_OPTIONAL = {"name", "description", "building", "junctions", "doors", "rooms"}


def plans_dir() -> Path:
    """The shipped plans: the ament share copy if installed, else the source tree's."""
    try:
        from ament_index_python.packages import get_package_share_directory

        p = Path(get_package_share_directory("mobi_planner")) / "plans"
        if p.is_dir():
            return p
    except Exception:  # noqa: BLE001 - ament index absent or package not installed there
        pass
    return Path(__file__).resolve().parent.parent / "plans"


def default_plan_path(world_name: str = "default_hallway") -> Path:
    """The shipped plan drafted from the shipped world ``world_name``."""
    return plans_dir() / f"{world_name}.yaml"


def load_plan(path: str | os.PathLike | None = None) -> Plan:
    """Read and validate a ``mobi_plan/1`` file (default: the default hallway's shipped plan).

    Raises PlanError naming the file, the key path and the reason.
    """
    p = Path(path) if path else default_plan_path()
    data = read_yaml(p, PlanError)
    return parse_plan(data, str(p))


def parse_plan(data: Any, source: str = "<plan>") -> Plan:
    """Validate an already-parsed plan mapping; errors are prefixed by ``source``."""
    c = _Checker(source)
    if not isinstance(data, dict):
        raise PlanError(f"{source}: (top level): must be a mapping, got {type(data).__name__}")
    c.keys(data, "", _TOP_REQUIRED, _TOP_OPTIONAL)
    if data["format"] != FORMAT:
        c.fail("format", f"expected {FORMAT!r}, got {data['format']!r}")
    name = c.string(data.get("name", Path(source).stem), "name")
    description = c.string(data["description"], "description") if "description" in data else ""

    ids: dict[str, str] = {}

    def claim(v, key) -> str:
        i = c.string(v, key)
        if i in ids:
            c.fail(key, f"id {i!r} already used at {ids[i]} (ids are unique across the file)")
        ids[i] = key
        return i

    def desc(d, key) -> str:
        return c.string(d["description"], key + ".description") if "description" in d else ""

    # halls
    halls: dict[str, Hall] = {}
    hall_key: dict[str, str] = {}
    hall_list = c.seq(data["halls"], "halls")
    if not hall_list:
        c.fail("halls", "at least one hall is needed")
    for i, h in enumerate(hall_list):
        key = f"halls[{i}]"
        c.mapping(h, key)
        c.keys(h, key, {"id", "axis", "width"}, {"description"})
        hid = claim(h["id"], key + ".id")
        ax = c.seq(h["axis"], key + ".axis")
        if len(ax) != 2:
            c.fail(key + ".axis", f"must be two points [[x0, y0], [x1, y1]], got {ax!r}")
        a0 = c.vector(ax[0], key + ".axis[0]", 2)
        a1 = c.vector(ax[1], key + ".axis[1]", 2)
        if math.hypot(a1[0] - a0[0], a1[1] - a0[1]) <= 1e-6:
            c.fail(key + ".axis", "start and end coincide (zero-length hall)")
        width = c.number(h["width"], key + ".width", positive=True)
        halls[hid] = Hall(hid, (a0, a1), width, desc(h, key))
        hall_key[hid] = key

    def hall_ref(v, key) -> str:
        hid = c.string(v, key)
        if hid not in halls:
            c.fail(key, f"unknown hall {hid!r} (halls: {', '.join(halls)})")
        return hid

    def along(v, key, hid) -> float:
        at = c.number(v, key)
        L = halls[hid].length
        if at < -AT_TOL or at > L + AT_TOL:
            c.fail(key, f"{at} m lies outside hall {hid!r} (length {L:.3f} m)")
        return min(max(at, 0.0), L)

    # building
    if "building" in data:
        b = c.mapping(data["building"], "building")
        c.keys(b, "building", {"id"}, {"halls", "description"})
        bid = claim(b["id"], "building.id")
        bhalls = []
        for k, hv in enumerate(c.seq(b.get("halls", list(halls)), "building.halls")):
            hid = hall_ref(hv, f"building.halls[{k}]")
            if hid in bhalls:
                c.fail(f"building.halls[{k}]", f"hall {hid!r} listed twice")
            bhalls.append(hid)
        for hid in halls:
            if hid not in bhalls:
                c.fail(hall_key[hid] + ".id", f"hall {hid!r} is not listed in building.halls")
        building = Building(bid, tuple(bhalls))
    else:
        building = Building(name, tuple(halls))

    # start
    s = c.mapping(data["start"], "start")
    c.keys(s, "start", {"hall", "pose"}, set())
    shall = hall_ref(s["hall"], "start.hall")
    pose = c.vector(s["pose"], "start.pose", 3)
    at, lat = halls[shall].project(pose[:2])
    L = halls[shall].length
    if at < -START_TOL or at > L + START_TOL or abs(lat) > halls[shall].width / 2 + START_TOL:
        c.fail("start.pose", f"({pose[0]}, {pose[1]}) is not in hall {shall!r} "
                             f"({at:.2f} m along, {lat:.2f} m aside; length {L:.2f} m, "
                             f"width {halls[shall].width:.2f} m)")
    start = Start(shall, pose)

    # junctions
    junctions: dict[str, Junction] = {}
    for i, j in enumerate(c.seq(data.get("junctions", []) or [], "junctions")):
        key = f"junctions[{i}]"
        c.mapping(j, key)
        c.keys(j, key, {"id", "connects"}, {"description"})
        jid = claim(j["id"], key + ".id")
        conn = c.seq(j["connects"], key + ".connects")
        if len(conn) < 2:
            c.fail(key + ".connects", f"a junction connects at least two halls, got {len(conn)}")
        ends = []
        for k, e in enumerate(conn):
            ek = f"{key}.connects[{k}]"
            c.mapping(e, ek)
            c.keys(e, ek, {"hall", "at"}, set())
            hid = hall_ref(e["hall"], ek + ".hall")
            if any(x.hall == hid for x in ends):
                c.fail(ek + ".hall", f"hall {hid!r} appears twice in this junction")
            ends.append(JunctionEnd(hid, along(e["at"], ek + ".at", hid)))
        junctions[jid] = Junction(jid, tuple(ends), desc(j, key))

    # doors (orders checked below, rooms after)
    raw_doors = []
    for i, d in enumerate(c.seq(data.get("doors", []) or [], "doors")):
        key = f"doors[{i}]"
        c.mapping(d, key)
        c.keys(d, key, {"id", "hall", "at", "side", "width"},
               {"leads_to", "order", "state", "description"})
        did = claim(d["id"], key + ".id")
        hid = hall_ref(d["hall"], key + ".hall")
        at = along(d["at"], key + ".at", hid)
        side = c.choice(d["side"], key + ".side", SIDES)
        width = c.number(d["width"], key + ".width", positive=True)
        state = c.choice(d.get("state", "unknown"), key + ".state", STATES)
        leads_to = c.string(d["leads_to"], key + ".leads_to") if d.get("leads_to") is not None else None
        order = c.integer(d["order"], key + ".order", minimum=1) if "order" in d else None
        raw_doors.append(dict(id=did, hall=hid, at=at, side=side, width=width, state=state,
                              leads_to=leads_to, order=order, key=key, description=desc(d, key)))

    # door order: given orders unique per hall and consistent with at; missing ones = rank by at
    by_hall: dict[str, list] = {}
    for d in raw_doors:
        by_hall.setdefault(d["hall"], []).append(d)
    for hid, lst in by_hall.items():
        given = [d for d in lst if d["order"] is not None]
        seen: dict[int, dict] = {}
        for d in given:
            if d["order"] in seen:
                c.fail(d["key"] + ".order", f"order {d['order']} already used on hall {hid!r} by "
                                            f"{seen[d['order']]['id']!r}")
            seen[d["order"]] = d
        gs = sorted(given, key=lambda d: d["order"])
        for a, b in zip(gs, gs[1:]):
            if b["at"] < a["at"] - 1e-9:
                c.fail(b["key"] + ".order", f"order {b['order']} at {b['at']} m comes before "
                       f"{a['id']!r} (order {a['order']}, at {a['at']} m): order must follow at")
        if len(given) < len(lst):
            if given:
                c.fail(next(d for d in lst if d["order"] is None)["key"] + ".order",
                       f"missing: give every door of hall {hid!r} an order, or none")
            for rank, d in enumerate(sorted(lst, key=lambda d: d["at"]), start=1):
                d["order"] = rank

    # rooms
    rooms: dict[str, Room] = {}
    room_key: dict[str, str] = {}
    door_ids = {d["id"]: d for d in raw_doors}
    door_room: dict[str, str] = {}
    for i, r in enumerate(c.seq(data.get("rooms", []) or [], "rooms")):
        key = f"rooms[{i}]"
        c.mapping(r, key)
        c.keys(r, key, {"id", "doors"}, {"size", "goal_depth", "description"})
        rid = claim(r["id"], key + ".id")
        dl = c.seq(r["doors"], key + ".doors")
        if not dl:
            c.fail(key + ".doors", "a room is reached through at least one door")
        rd = []
        for k, dv in enumerate(dl):
            dk = f"{key}.doors[{k}]"
            did = c.string(dv, dk)
            if did not in door_ids:
                c.fail(dk, f"unknown door {did!r}")
            if did in rd:
                c.fail(dk, f"door {did!r} listed twice")
            if did in door_room:
                c.fail(dk, f"door {did!r} already belongs to room {door_room[did]!r}")
            if door_ids[did]["leads_to"] != rid:
                c.fail(dk, f"door {did!r} leads to {door_ids[did]['leads_to']!r}, not {rid!r}")
            door_room[did] = rid
            rd.append(did)
        size = c.vector(r["size"], key + ".size", 2) if "size" in r else None
        if size is not None:
            for k in range(2):
                c.number(size[k], f"{key}.size[{k}]", positive=True)
        if "goal_depth" in r:
            gd = c.number(r["goal_depth"], key + ".goal_depth", nonneg=True)
        else:
            gd = min(DEFAULT_GOAL_DEPTH, 0.45 * min(size)) if size else DEFAULT_GOAL_DEPTH
        if size is None:
            size = (0.0, 0.0)  # unknown
        rooms[rid] = Room(rid, tuple(rd), size, gd, desc(r, key))
        room_key[rid] = key
    for d in raw_doors:
        if d["leads_to"] is not None:
            if d["leads_to"] not in rooms:
                c.fail(d["key"] + ".leads_to", f"unknown room {d['leads_to']!r}")
            if d["id"] not in rooms[d["leads_to"]].doors:
                c.fail(d["key"] + ".leads_to", f"room {d['leads_to']!r} does not list door "
                                               f"{d['id']!r} in its doors")
    doors = {d["id"]: Door(d["id"], d["hall"], d["at"], d["side"], d["width"], d["leads_to"],
                           d["order"], d["state"], d["description"]) for d in raw_doors}

    # every hall reachable from the start's hall through junctions
    adj: dict[str, set] = {h: set() for h in halls}
    for j in junctions.values():
        for a in j.connects:
            for b in j.connects:
                if a.hall != b.hall:
                    adj[a.hall].add(b.hall)
    seen_h = {shall}
    q = deque([shall])
    while q:
        h = q.popleft()
        for n in adj[h]:
            if n not in seen_h:
                seen_h.add(n)
                q.append(n)
    for hid in halls:
        if hid not in seen_h:
            c.fail(hall_key[hid], f"hall {hid!r} cannot be reached from the start's hall "
                                  f"{shall!r} through any junction")

    return Plan(name=name, building=building, start=start, halls=halls, junctions=junctions,
                doors=doors, rooms=rooms, description=description, source=source)


# ----------------------------------------------------------------------------------------------
# writing

def _num(x: float, nd: int = 3) -> float:
    v = round(float(x), nd)
    return 0.0 if v == 0 else v


def plan_to_dict(plan: Plan) -> dict:
    """The plan as a plain mapping in the file format (numbers rounded to mm / mrad)."""
    out: dict = {"format": FORMAT, "name": plan.name}
    if plan.description:
        out["description"] = plan.description
    out["building"] = {"id": plan.building.id, "halls": list(plan.building.halls)}
    p = plan.start.pose
    out["start"] = {"hall": plan.start.hall, "pose": [_num(p[0]), _num(p[1]), _num(p[2], 4)]}

    def with_desc(d, rec):
        if rec.description:
            d["description"] = rec.description
        return d

    out["halls"] = [with_desc({"id": h.id, "axis": [[_num(v) for v in h.axis[0]], [_num(v) for v in h.axis[1]]],
                               "width": _num(h.width)}, h) for h in plan.halls.values()]
    out["junctions"] = [with_desc({"id": j.id, "connects": [{"hall": e.hall, "at": _num(e.at)} for e in j.connects]}, j)
                        for j in plan.junctions.values()]
    doors = []
    for d in plan.doors.values():
        dd = {"id": d.id, "hall": d.hall, "at": _num(d.at), "side": d.side, "width": _num(d.width)}
        if d.leads_to is not None:
            dd["leads_to"] = d.leads_to
        dd["order"] = d.order
        dd["state"] = d.state
        doors.append(with_desc(dd, d))
    out["doors"] = doors
    rooms = []
    for r in plan.rooms.values():
        rr = {"id": r.id, "doors": list(r.doors)}
        if r.size[0] > 0 and r.size[1] > 0:
            rr["size"] = [_num(r.size[0]), _num(r.size[1])]
        rr["goal_depth"] = _num(r.goal_depth)
        rooms.append(with_desc(rr, r))
    out["rooms"] = rooms
    return out


class _FlowDumper(yaml.SafeDumper):
    """Block style at the top, one flow-style line per hall / junction / door / room."""


def _repr_list(dumper, data):
    flow = all(not isinstance(x, dict) for x in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_FlowDumper.add_representer(list, _repr_list)


def dump_plan(plan: Plan, header: str = "") -> str:
    """The plan as YAML text; ``header`` lines become leading ``#`` comments."""
    d = plan_to_dict(plan)
    parts = []
    if header:
        parts.append("".join(f"# {line}".rstrip() + "\n" for line in header.splitlines()))
    for k, v in d.items():
        if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            parts.append(f"{k}:\n")
            for item in v:
                line = yaml.dump(item, Dumper=_FlowDumper, default_flow_style=True, sort_keys=False,
                                 width=10_000).strip()
                parts.append(f"  - {line}\n")
        elif isinstance(v, (dict, list)):
            flow = yaml.dump(v, Dumper=_FlowDumper, default_flow_style=True, sort_keys=False,
                             width=10_000).strip()
            parts.append(f"{k}: {flow}\n")
        else:
            parts.append(yaml.dump({k: v}, Dumper=_FlowDumper, default_flow_style=False,
                                   sort_keys=False, width=10_000))
    return "".join(parts)


def save_plan(plan: Plan, path: str | os.PathLike, header: str = "") -> Path:
    """Write ``plan`` as a ``mobi_plan/1`` file (``header``: leading comment lines)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(dump_plan(plan, header))
    return p
