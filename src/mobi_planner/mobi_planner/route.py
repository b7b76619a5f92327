"""Route search over an a-priori plan, level by level (building, then hall).

Pure module (no rclpy). Two searches with one answer shape:

* ``plan_route`` (hierarchical): the *building level* is A* over a graph whose nodes are the
  junctions only, plus the start and the goal stations inserted into their halls; an edge joins
  consecutive stations along one hall, cost |Δat| [m]. Every path from one hall to another passes
  through a junction, and along a hall the cost between two stations is just |Δat|, so the doors
  in between need no nodes: the cost is the exact optimum of the full graph. The halls visited, in
  order, are the building-level route; the *hall level* lists the stations along each of them
  (start, the junctions where the route turns, the goal door or pose) with their ``at``.
* ``flat_astar``: A* over the flat graph (every door, room and junction a node, every adjacent
  pair along a hall an edge, door -> room edges of cost 0), for the benchmark and as a check.

Rooms are destinations only: a route never passes through a room (from one door to another).

Heuristic. h(n) = w ||p(n) - p(goal)||, p the sketch point (a junction's is the mean of its ends'
hall points; with several goal stations the nearest). A sketch's junction ends need not coincide,
so w = min(1, min over edges cost / ||Δp||) (the inserted start/goal edges included); then
w ||Δp|| <= cost on every edge, h is consistent and A* returns the optimum. In an exact plan w = 1.
"""
from __future__ import annotations

import bisect
import difflib
import heapq
import math
from dataclasses import dataclass, field

from .plan import Plan

__all__ = ["Station", "Route", "NoRoute", "plan_route", "flat_astar", "HierGraph", "FlatGraph",
           "resolve_goal", "goal_point"]


class NoRoute(Exception):
    """No route; ``reason`` says why, for a person."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Station:
    hall: str
    at: float          # [m] along the hall's axis
    kind: str          # start | junction | door | pose
    id: str


@dataclass(frozen=True)
class Route:
    """``levels["building"]``: hall ids in order; ``levels["hall"]``: Stations in order."""

    levels: dict
    cost: float        # [m] along the halls
    expanded: int      # nodes popped by the search
    goal_door: str | None = None
    goal_room: str | None = None
    search: str = ""   # "hierarchical" | "flat"

    @property
    def halls(self) -> list:
        return self.levels["building"]

    @property
    def stations(self) -> list:
        return self.levels["hall"]

    def describe(self) -> str:
        lines = [f"building: {' -> '.join(self.halls)}   ({self.cost:.2f} m, {self.expanded} nodes "
                 f"expanded, {self.search})"]
        for s in self.stations:
            lines.append(f"  hall {s.hall:<16} at {s.at:7.2f} m  {s.kind:<8} {s.id}")
        if self.goal_room:
            lines.append(f"  into {self.goal_room} through {self.goal_door}")
        return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# graphs

@dataclass
class _Base:
    names: list = field(default_factory=list)        # node -> name
    kinds: list = field(default_factory=list)        # node -> kind
    pos: list = field(default_factory=list)          # node -> (x, y) sketch
    adj: list = field(default_factory=list)          # node -> [(nbr, cost, hall)]
    ends: list = field(default_factory=list)         # node -> {hall: at}
    by_hall: dict = field(default_factory=dict)      # hall -> (sorted ats, nodes)
    w: float = 1.0

    def add(self, name, kind, pos, ends) -> int:
        self.names.append(name)
        self.kinds.append(kind)
        self.pos.append(pos)
        self.adj.append([])
        self.ends.append(ends)
        return len(self.names) - 1

    def link_halls(self):
        per: dict[str, list] = {}
        for n, e in enumerate(self.ends):
            for h, at in e.items():
                per.setdefault(h, []).append((at, n))
        w = 1.0
        for h, lst in per.items():
            lst.sort()
            self.by_hall[h] = ([a for a, _ in lst], [n for _, n in lst])
            for (a0, n0), (a1, n1) in zip(lst, lst[1:]):
                c = a1 - a0
                self.adj[n0].append((n1, c, h))
                self.adj[n1].append((n0, c, h))
                w = min(w, _ratio(c, self.pos[n0], self.pos[n1]))
        self.w = w


def _ratio(c, p, q) -> float:
    d = math.hypot(p[0] - q[0], p[1] - q[1])
    return 1.0 if d <= 1e-12 else min(1.0, c / d)


def _junction_pos(plan: Plan, j) -> tuple:
    pts = [plan.hall_point(e.hall, e.at) for e in j.connects]
    return (sum(p[0] for p in pts) / len(pts), sum(p[1] for p in pts) / len(pts))


class HierGraph(_Base):
    """The building-level graph: junction nodes, edges along halls."""

    def __init__(self, plan: Plan):
        super().__init__()
        self.plan = plan
        for h in plan.halls:
            self.by_hall[h] = ([], [])
        for j in plan.junctions.values():
            self.add(j.id, "junction", _junction_pos(plan, j), {e.hall: e.at for e in j.connects})
        self.link_halls()
        for h in plan.halls:
            self.by_hall.setdefault(h, ([], []))


class FlatGraph(_Base):
    """The flat graph: every door, junction and room a node."""

    def __init__(self, plan: Plan):
        super().__init__()
        self.plan = plan
        self.node_of: dict[str, int] = {}
        for j in plan.junctions.values():
            self.node_of[j.id] = self.add(j.id, "junction", _junction_pos(plan, j),
                                          {e.hall: e.at for e in j.connects})
        for d in plan.doors.values():
            p = plan.hall_point(d.hall, d.at)
            self.node_of[d.id] = self.add(d.id, "door", (float(p[0]), float(p[1])), {d.hall: d.at})
        self.link_halls()
        for h in plan.halls:
            self.by_hall.setdefault(h, ([], []))
        for r in plan.rooms.values():
            n = self.add(r.id, "room", None, {})
            self.node_of[r.id] = n
        self.room_door_edges = {}    # room -> [door node]
        for r in plan.rooms.values():
            self.room_door_edges[r.id] = [self.node_of[d] for d in r.doors]


def _graph(plan_or_graph, cls):
    if isinstance(plan_or_graph, cls):
        return plan_or_graph
    plan = plan_or_graph
    key = cls.__name__
    if key not in plan._cache:
        plan._cache[key] = cls(plan)
    return plan._cache[key]


# ----------------------------------------------------------------------------------------------
# goals

def _suggest(plan: Plan, name: str) -> str:
    close = difflib.get_close_matches(name, list(plan.places()), n=5, cutoff=0.5)
    return f" (did you mean {', '.join(close)}?)" if close else ""


def _check_pose(plan: Plan, hall, at, what) -> tuple[str, float]:
    if hall not in plan.halls:
        raise NoRoute(f"{what}: unknown hall {hall!r}{_suggest(plan, str(hall))}")
    L = plan.hall_length(hall)
    if not (math.isfinite(at) and -0.05 <= at <= L + 0.05):
        raise NoRoute(f"{what}: {at} m is outside hall {hall!r} (length {L:.2f} m)")
    return hall, min(max(float(at), 0.0), L)


def resolve_goal(plan: Plan, goal, closed_doors=frozenset()) -> tuple[list, str | None, str]:
    """Goal stations for ``goal``: ([(hall, at, kind, id)], room or None, goal kind).

    A room: each door not in ``closed_doors`` nor closed in the plan; a door: itself; a junction:
    itself; a hall: its midpoint; (hall, at): that pose. Raises NoRoute with a reason.
    """
    closed = set(closed_doors)
    if isinstance(goal, (tuple, list)):
        h, a = _check_pose(plan, goal[0], goal[1], "goal")
        return [(h, a, "pose", f"{h}@{a:.2f}")], None, "pose"
    if not isinstance(goal, str):
        raise NoRoute(f"goal must be a place name or (hall, at), got {goal!r}")
    if goal in plan.rooms:
        room = plan.rooms[goal]
        usable, why = [], []
        for did in room.doors:
            d = plan.doors[did]
            if did in closed:
                why.append(f"{did} (reported closed)")
            elif d.state == "closed":
                why.append(f"{did} (closed in the plan)")
            else:
                usable.append((d.hall, d.at, "door", did))
        if not usable:
            raise NoRoute(f"every door of {goal} is closed: {', '.join(why)}")
        return usable, goal, "room"
    if goal in plan.doors:
        d = plan.doors[goal]
        return [(d.hall, d.at, "door", goal)], None, "door"
    if goal in plan.junctions:
        e = plan.junctions[goal].connects[0]
        return [(e.hall, e.at, "junction", goal)], None, "junction"
    if goal in plan.halls:
        return [(goal, plan.hall_length(goal) / 2, "pose", goal)], None, "hall"
    raise NoRoute(f"unknown place {goal!r}{_suggest(plan, goal)}")


def _resolve_start(plan: Plan, start) -> tuple[str, float, str]:
    if start is None:
        h, a = plan.start_station()
        return h, a, "start"
    if isinstance(start, str):
        if start == "start":
            h, a = plan.start_station()
            return h, a, "start"
        try:
            h, a = plan.station(start)
        except KeyError:
            raise NoRoute(f"unknown start place {start!r}{_suggest(plan, start)}") from None
        return h, a, start
    h, a = _check_pose(plan, start[0], start[1], "start")
    return h, a, "start"


def goal_point(plan: Plan, route: Route):
    """(2,) sketch point where the robot should end: the goal room's ``goal_depth`` in through the
    goal door (beyond the hall's half width, on the door's side), else the last station's point."""
    last = route.stations[-1]
    if route.goal_door is not None and route.goal_room is not None:
        d = plan.doors[route.goal_door]
        sign = 1.0 if d.side == "left" else -1.0
        depth = plan.halls[d.hall].width / 2 + plan.rooms[route.goal_room].goal_depth
        return plan.hall_point(d.hall, d.at, sign * depth)
    return plan.hall_point(last.hall, last.at)


# ----------------------------------------------------------------------------------------------
# search

def _insert(g: _Base, extra: dict, extra_pos: dict, ends: dict, node: int, hall: str, at: float,
            pos: tuple, inserted: dict) -> float:
    """Insert a temporary station ``node`` at (hall, at): edges to the nearest station below and
    above (base nodes on that hall or other inserted ones). Returns the edges' min cost/dist ratio."""
    extra_pos[node] = pos
    ends[node] = {hall: at}
    ats, nodes = g.by_hall[hall]
    cand = []
    i = bisect.bisect_left(ats, at)
    if i > 0:
        cand.append((ats[i - 1], nodes[i - 1]))
    if i < len(ats):
        cand.append((ats[i], nodes[i]))
    cand += inserted.setdefault(hall, [])
    below = max((c for c in cand if c[0] <= at), default=None)
    above = min((c for c in cand if c[0] >= at and c[1] != (below[1] if below else None)), default=None)
    w = 1.0
    for c in (below, above):
        if c is None:
            continue
        a, n = c
        cost = abs(at - a)
        extra.setdefault(node, []).append((n, cost, hall))
        extra.setdefault(n, []).append((node, cost, hall))
        w = min(w, _ratio(cost, pos, g.pos[n] if n < len(g.pos) else extra_pos[n]))
    inserted[hall].append((at, node))
    return w


def _astar(g: _Base, start: int, goals: set, goal_pos: list, extra: dict, extra_pos: dict, w: float,
           sink_edges=None):
    """A*; returns (cost, [(node, hall of the edge into it)], expanded) or None."""
    npos = len(g.pos)

    def pos(n):
        return g.pos[n] if n < npos else extra_pos[n]

    def h(n):
        p = pos(n)
        if p is None:
            return 0.0
        return w * min(math.hypot(p[0] - q[0], p[1] - q[1]) for q in goal_pos)

    gs = {start: 0.0}
    parent = {start: (None, None)}
    closed = set()
    heap = [(h(start), 0.0, start)]
    expanded = 0
    base_adj = g.adj
    while heap:
        f, cost, n = heapq.heappop(heap)
        if n in closed:
            continue
        closed.add(n)
        expanded += 1
        if n in goals:
            path = []
            while n is not None:
                p, hall = parent[n]
                path.append((n, hall))
                n = p
            return cost, path[::-1], expanded
        nbrs = base_adj[n] if n < len(base_adj) else ()
        more = extra.get(n, ())
        sink = sink_edges.get(n, ()) if sink_edges else ()
        for lst in (nbrs, more, sink):
            for m, c, hall in lst:
                if m in closed:
                    continue
                nc = cost + c
                if nc < gs.get(m, math.inf) - 1e-12:
                    gs[m] = nc
                    parent[m] = (n, hall)
                    heapq.heappush(heap, (nc + h(m), nc, m))
    return None


def _levels(g, path, extra_ends, start_hall, start_at, start_id, kind_of, name_of) -> dict:
    """Building and hall levels from a path [(node, hall of the edge into it)]."""
    def at_on(n, hall):
        e = g.ends[n] if n < len(g.ends) else extra_ends[n]
        return e.get(hall)

    stations = [Station(start_hall, start_at, "start", start_id)]
    halls = [start_hall]
    cur = start_hall
    for k in range(1, len(path)):
        n, hall = path[k]
        prev = path[k - 1][0]
        if hall is None:          # door -> room sink edge
            continue
        if hall != cur:           # the route turns at the previous node (a junction)
            stations.append(Station(cur, at_on(prev, cur), "junction", name_of(prev)))
            stations.append(Station(hall, at_on(prev, hall), "junction", name_of(prev)))
            halls.append(hall)
            cur = hall
    last = path[-1][0]
    if kind_of(last) == "room":
        last = path[-2][0]
    if len(path) > 1 or kind_of(last) != "start":
        stations.append(Station(cur, at_on(last, cur), kind_of(last), name_of(last)))
    return {"building": halls, "hall": stations}


def _no_path(plan, start_hall, goal):
    return NoRoute(f"no path from hall {start_hall!r} to {goal!r}: its hall is not reachable "
                   f"through any junction")


def plan_route(plan, start=None, goal=None, closed_doors=frozenset()) -> Route:
    """Hierarchical route from ``start`` ((hall, at), a place name, or None: the plan's start) to
    ``goal`` (a place name or (hall, at)). A room is entered through the cheapest of its doors not
    in ``closed_doors`` nor closed in the plan. Raises NoRoute with a human reason.

    ``plan`` may be a Plan (its building graph is built once and cached) or a HierGraph.
    """
    g = _graph(plan, HierGraph)
    plan = g.plan
    shall, sat, sid = _resolve_start(plan, start)
    goals_in, room, _ = resolve_goal(plan, goal, closed_doors)
    extra, extra_pos, ends, inserted = {}, {}, {}, {}
    base = len(g.names)
    s = base
    spos = tuple(map(float, plan.hall_point(shall, sat)))
    w = min(g.w, _insert(g, extra, extra_pos, ends, s, shall, sat, spos, inserted))
    goals, gpos, meta = set(), [], {}
    for k, (h, a, kind, gid) in enumerate(goals_in):
        n = base + 1 + k
        p = tuple(map(float, plan.hall_point(h, a)))
        w = min(w, _insert(g, extra, extra_pos, ends, n, h, a, p, inserted))
        goals.add(n)
        gpos.append(p)
        meta[n] = (kind, gid)
    res = _astar(g, s, goals, gpos, extra, extra_pos, max(w, 0.0))
    if res is None:
        raise _no_path(plan, shall, goal)
    cost, path, expanded = res

    def kind_of(n):
        return "start" if n == s else meta[n][0] if n in meta else g.kinds[n]

    def name_of(n):
        return sid if n == s else meta[n][1] if n in meta else g.names[n]

    levels = _levels(g, path, ends, shall, sat, sid, kind_of, name_of)
    last = path[-1][0]
    door = meta[last][1] if meta[last][0] == "door" else None
    return Route(levels, cost, expanded, door, room, "hierarchical")


def flat_astar(plan, start=None, goal=None, closed_doors=frozenset()) -> Route:
    """The same query by A* over the flat graph (every door, room and junction a node)."""
    g = _graph(plan, FlatGraph)
    plan = g.plan
    shall, sat, sid = _resolve_start(plan, start)
    goals_in, room, gkind = resolve_goal(plan, goal, closed_doors)
    extra, extra_pos, ends, inserted = {}, {}, {}, {}
    s = len(g.names)
    spos = tuple(map(float, plan.hall_point(shall, sat)))
    w = min(g.w, _insert(g, extra, extra_pos, ends, s, shall, sat, spos, inserted))
    sink = None
    gpos = [tuple(map(float, plan.hall_point(h, a))) for h, a, _, _ in goals_in]
    if gkind == "room":
        r = g.node_of[room]
        usable = {g.node_of[gid] for _, _, _, gid in goals_in}
        sink = {d: [(r, 0.0, None)] for d in usable}
        goals = {r}
    elif gkind in ("door", "junction"):
        goals = {g.node_of[goals_in[0][3]]}
    else:
        h, a, _, _ = goals_in[0]
        n = s + 1
        w = min(w, _insert(g, extra, extra_pos, ends, n, h, a, gpos[0], inserted))
        goals = {n}
    res = _astar(g, s, goals, gpos, extra, extra_pos, max(w, 0.0), sink)
    if res is None:
        raise _no_path(plan, shall, goal)
    cost, path, expanded = res
    pose_id = goals_in[0][3]

    def kind_of(n):
        if n == s:
            return "start"
        if n >= s:
            return "pose"
        return g.kinds[n]

    def name_of(n):
        if n == s:
            return sid
        if n > s:
            return pose_id
        return g.names[n]

    levels = _levels(g, path, ends, shall, sat, sid, kind_of, name_of)
    door = None
    if gkind == "room":
        door = g.names[path[-2][0]]
    elif gkind == "door":
        door = goals_in[0][3]
    return Route(levels, cost, expanded, door, room, "flat")
