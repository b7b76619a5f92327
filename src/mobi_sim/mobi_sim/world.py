"""The simulated building: loader, validator and geometry compiler for ``mobi_world/1`` files.

Pure module (numpy + yaml, no rclpy). Format: ``/work/shared/design/WORLD_FORMAT.md``; the project's
own description, with the extra keys accepted here, is ``docs/world_format.md``.

``load_world(path) -> World`` reads one file, checks every rule of the format and refuses anything
the simulator cannot simulate with ``WorldError("<file>: <key path>: <reason>")``, e.g.
``walls[3].points: fewer than two points``. It then compiles the 2.5-D geometry, all in ``map``
[m]: walls are zero-thickness, floor-to-ceiling polylines, one face per segment (both sides reflect).

Doors. A door sits in one segment of its wall, ``center`` metres along the polyline from the first
point. The wall gets a gap of ``width`` between A and B (A nearer the first point). With ``u`` the
segment's unit direction and ``d`` the unit normal towards ``recess_side`` (left = ``u`` turned
+90 deg):

* closed, recess r > 0: panel A + r d -> B + r d (owner ``<door>.panel``), jambs A -> A + r d
  (``<door>.jamb_0``) and B -> B + r d (``<door>.jamb_1``). Seen from the hall (the side away from
  ``d``) the panel-jamb corners are concave dihedrals and the wall-jamb corners convex edges.
* closed, recess 0: the panel fills the gap flush with the wall.
* open: just the gap; the wall ends at A and B are convex edges.

Corners. Every point where faces meet (polyline vertices, wall junctions L/T, gap ends, door
corners) is classified by the free-space wedges between consecutive faces around it: a wedge
narrower than 180 deg makes the point a concave dihedral (the sonar's strong corner echo), a wedge
wider than 180 deg a convex edge, 180 deg nothing. A free wall end is convex (a 360 deg wedge).
Zero-thickness walls have two sides, so a polyline vertex is concave on one side and convex on the
other; ``concave_wedge`` / ``convex_wedge`` (extras beyond the contract) say which side: entry
``[m] = (d_a, d_b)``, unit vectors along the two bounding faces; free space runs counter-clockwise
from ``d_a`` to ``d_b``. Square posts are solid: their four corners are convex only.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mobi_common.filecheck import KeyChecker, read_yaml

__all__ = ["World", "Material", "WorldError", "load_world", "parse_world", "default_world_path",
           "FORMAT"]

FORMAT = "mobi_world/1"
_TOL = 1e-9          # geometric tolerance [m] for "lies on", "same point"
_ANG_TOL = 1e-6      # [rad] a wedge within this of 180 deg is flat
_DEFAULT_CEILING = 2.6


class WorldError(ValueError):
    """A world file that cannot be simulated. The message is ``<file>: <key path>: <reason>``."""


@dataclass(frozen=True)
class Material:
    """How a surface looks and echoes: ``grey`` 0..255 for the cameras, ``specular`` for the sonar
    (True: smooth, echoes only near normal incidence; False: rough, returns at any incidence)."""

    name: str
    grey: float
    specular: bool


@dataclass(frozen=True, eq=False)
class World:
    """Compiled world geometry, everything in ``map`` [m, rad]. Arrays are read-only.

    Contract fields (SIM_CONTRACT.md) first, extras after ``doors``.
    """

    name: str
    ceiling: float                       # [m]
    robot_start: np.ndarray              # (3,) x [m], y [m], yaw [rad] of base_link in map
    materials: dict                      # name -> Material
    segments: np.ndarray                 # (N, 4) [x0, y0, x1, y1] every vertical planar face
    seg_material: np.ndarray             # (N,) int index into material_names
    material_names: list
    seg_specular: np.ndarray             # (N,) bool
    seg_grey: np.ndarray                 # (N,) float 0..255
    seg_owner: list                      # (N,) "corridor_north", "door_101.panel", "door_101.jamb_0", "pillar_b"
    concave: np.ndarray                  # (M, 2) concave dihedral vertices
    concave_owner: list                  # (M,) owners of the two faces, "a+b" (or "a" when one owner)
    convex: np.ndarray                   # (K, 2) convex vertical edges
    convex_owner: list
    posts: np.ndarray                    # (P, 3) round posts x, y, radius
    post_grey: np.ndarray                # (P,)
    post_specular: np.ndarray            # (P,) bool
    post_owner: list                     # (P,)
    verticals: np.ndarray                # (V, 2) every vertical edge a camera can see
    vertical_owner: list
    rooms: dict                          # id -> (k, 2) polygon
    halls: dict                          # id -> (k, 2) polygon
    building: dict                       # the raw building section
    doors: list                          # compiled doors (see _compile_doors)
    # --- extras (documented in docs/world_format.md) ---
    concave_wedge: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))  # (M, 2, 2)
    convex_wedge: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))   # (K, 2, 2)
    seg_normal: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))        # (N, 2) unit left normal of each face
    source: str = ""                     # the file it came from

    def region_of(self, xy) -> str | None:
        """The id of the first room, then hall, whose polygon contains ``xy`` (2,) [m]; else None."""
        p = np.asarray(xy, dtype=float)
        for table in (self.rooms, self.halls):
            for rid, poly in table.items():
                if point_in_polygon(p, poly):
                    return rid
        return None


# ----------------------------------------------------------------------------------------------
# small geometry helpers (pure numpy)

def point_in_polygon(p: np.ndarray, poly: np.ndarray) -> bool:
    """Even-odd rule; ``p`` (2,), ``poly`` (k, 2)."""
    x, y = float(p[0]), float(p[1])
    inside = False
    k = len(poly)
    for i in range(k):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % k]
        if (y0 > y) != (y1 > y):
            xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
            if xc > x:
                inside = not inside
    return inside


def point_segment_distance(p: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distance (N,) [m] from point ``p`` (2,) to each segment of ``segs`` (N, 4)."""
    a = segs[:, 0:2]
    ab = segs[:, 2:4] - a
    L2 = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    q = a + t[:, None] * ab
    return np.hypot(*(p - q).T)


def _cross(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def segments_intersect(p0, p1, q0, q1, tol: float = _TOL) -> bool:
    """True when closed segments p0-p1 and q0-q1 share a point (touching counts)."""
    p0, p1, q0, q1 = (np.asarray(v, dtype=float) for v in (p0, p1, q0, q1))
    r, s = p1 - p0, q1 - q0
    d1 = _cross(r, q0 - p0)
    d2 = _cross(r, q1 - p0)
    d3 = _cross(s, p0 - q0)
    d4 = _cross(s, p1 - q0)
    if ((d1 > tol and d2 < -tol) or (d1 < -tol and d2 > tol)) and \
            ((d3 > tol and d4 < -tol) or (d3 < -tol and d4 > tol)):
        return True

    def on_seg(a, b, c):  # c on segment a-b
        ab = b - a
        L = float(np.hypot(*ab))
        if L == 0:
            return float(np.hypot(*(c - a))) <= tol
        return abs(_cross(ab, c - a)) / L <= tol and -tol <= float(np.dot(c - a, ab)) / L <= L + tol

    return on_seg(p0, p1, q0) or on_seg(p0, p1, q1) or on_seg(q0, q1, p0) or on_seg(q0, q1, p1)


def _polygon_simple_problem(poly: np.ndarray) -> str | None:
    k = len(poly)
    for i in range(k):
        if np.hypot(*(poly[(i + 1) % k] - poly[i])) <= _TOL:
            return f"points {i} and {(i + 1) % k} coincide"
    area = 0.5 * sum(_cross(poly[i], poly[(i + 1) % k]) for i in range(k))
    if abs(area) <= 1e-12:
        return "zero area"
    for i in range(k):
        for j in range(i + 1, k):
            if j == i + 1 or (i == 0 and j == k - 1):
                continue  # adjacent edges share a vertex
            if segments_intersect(poly[i], poly[(i + 1) % k], poly[j], poly[(j + 1) % k]):
                return f"edges {i} and {j} cross (polygon is not simple)"
    return None


# ----------------------------------------------------------------------------------------------
# validation

class _Checker(KeyChecker):
    error = WorldError

    def __init__(self, source: str):
        super().__init__(source)
        self.path = source


_TOP_REQUIRED = {"format", "walls", "materials"}
_TOP_OPTIONAL = {"name", "ceiling", "doors", "posts", "rooms", "halls", "building", "robot_start",
                 "description"}


def default_world_path() -> Path:
    """The shipped default world: the ament share copy if installed, else the source tree's."""
    try:
        from ament_index_python.packages import get_package_share_directory

        p = Path(get_package_share_directory("mobi_sim")) / "worlds" / "default_hallway.yaml"
        if p.is_file():
            return p
    except Exception:  # noqa: BLE001 - ament index absent or package not installed there
        pass
    return Path(__file__).resolve().parent.parent / "worlds" / "default_hallway.yaml"


def load_world(path: str | os.PathLike | None = None) -> World:
    """Read, validate and compile a ``mobi_world/1`` file (default: the shipped hallway).

    Raises WorldError naming the file, the key path and the reason.
    """
    p = Path(path) if path else default_world_path()
    data = read_yaml(p, WorldError)
    return parse_world(data, str(p))


def parse_world(data: Any, source: str = "<world>") -> World:
    """Validate and compile an already-parsed world mapping; errors are prefixed by ``source``."""
    c = _Checker(source)
    if not isinstance(data, dict):
        raise WorldError(f"{source}: (top level): must be a mapping, got {type(data).__name__}")
    c.keys(data, "", _TOP_REQUIRED, _TOP_OPTIONAL)
    if data["format"] != FORMAT:
        c.fail("format", f"expected {FORMAT!r}, got {data['format']!r}")
    name = c.string(data.get("name", Path(source).stem), "name")
    ceiling = c.number(data.get("ceiling", _DEFAULT_CEILING), "ceiling", positive=True)
    if "description" in data:
        c.string(data["description"], "description")

    ids: dict[str, str] = {}

    def claim(id_value, key):
        i = c.string(id_value, key)
        if i in ids:
            c.fail(key, f"id {i!r} already used at {ids[i]} (ids are unique across the file)")
        ids[i] = key
        return i

    # materials
    mats: dict[str, Material] = {}
    for mname, m in c.mapping(data["materials"], "materials").items():
        key = f"materials.{mname}"
        c.string(mname, key)
        c.mapping(m, key)
        c.keys(m, key, {"grey"}, {"specular", "description"})
        grey = c.number(m["grey"], key + ".grey")
        if not 0 <= grey <= 255:
            c.fail(key + ".grey", f"must lie in 0..255, got {grey!r}")
        spec = m.get("specular", True)
        if not isinstance(spec, bool):
            c.fail(key + ".specular", f"must be true or false, got {spec!r}")
        mats[mname] = Material(mname, grey, spec)
    if not mats:
        c.fail("materials", "at least one material is needed")

    def material(v, key) -> str:
        m = c.string(v, key)
        if m not in mats:
            c.fail(key, f"unknown material {m!r} (defined: {', '.join(sorted(mats))})")
        return m

    # walls
    walls: dict[str, dict] = {}
    wall_list = c.seq(data["walls"], "walls")
    if not wall_list:
        c.fail("walls", "at least one wall is needed")
    for i, w in enumerate(wall_list):
        key = f"walls[{i}]"
        c.mapping(w, key)
        c.keys(w, key, {"id", "points", "material"}, {"description"})
        wid = claim(w["id"], key + ".id")
        pts_raw = c.seq(w["points"], key + ".points")
        if len(pts_raw) < 2:
            c.fail(key + ".points", "fewer than two points")
        pts = np.array([c.point(q, f"{key}.points[{j}]") for j, q in enumerate(pts_raw)])
        for j in range(1, len(pts)):
            if np.hypot(*(pts[j] - pts[j - 1])) <= _TOL:
                c.fail(f"{key}.points[{j}]", "repeats the previous point (zero-length segment)")
        walls[wid] = {"id": wid, "points": pts, "material": material(w["material"], key + ".material"),
                      "key": key, "index": i}

    # rooms and halls (needed before doors: leads_to)
    def regions(section: str) -> dict:
        out = {}
        for i, r in enumerate(c.seq(data.get(section, []) or [], section)):
            key = f"{section}[{i}]"
            c.mapping(r, key)
            c.keys(r, key, {"id", "polygon"}, {"description", "name"})
            rid = claim(r["id"], key + ".id")
            raw = c.seq(r["polygon"], key + ".polygon")
            if len(raw) < 3:
                c.fail(key + ".polygon", f"fewer than three points ({len(raw)})")
            poly = np.array([c.point(q, f"{key}.polygon[{j}]") for j, q in enumerate(raw)])
            problem = _polygon_simple_problem(poly)
            if problem:
                c.fail(key + ".polygon", problem)
            poly.setflags(write=False)
            out[rid] = poly
        return out

    rooms = regions("rooms")
    halls = regions("halls")

    # doors
    doors = []
    for i, d in enumerate(c.seq(data.get("doors", []) or [], "doors")):
        key = f"doors[{i}]"
        c.mapping(d, key)
        c.keys(d, key, {"id", "wall", "center", "width"},
               {"recess", "recess_side", "state", "material", "leads_to", "description"})
        did = claim(d["id"], key + ".id")
        wid = c.string(d["wall"], key + ".wall")
        if wid not in walls:
            c.fail(key + ".wall", f"unknown wall {wid!r}")
        wall = walls[wid]
        center = c.number(d["center"], key + ".center")
        width = c.number(d["width"], key + ".width", positive=True)
        recess = c.number(d.get("recess", 0.07), key + ".recess", nonneg=True)
        side = d.get("recess_side", "left")
        if side not in ("left", "right"):
            c.fail(key + ".recess_side", f"must be 'left' or 'right', got {side!r}")
        state = d.get("state", "closed")
        if state not in ("closed", "open"):
            c.fail(key + ".state", f"must be 'closed' or 'open', got {state!r}")
        mat = material(d["material"], key + ".material") if "material" in d else wall["material"]
        leads_to = None
        if "leads_to" in d:
            leads_to = c.string(d["leads_to"], key + ".leads_to")
            if leads_to not in rooms:
                c.fail(key + ".leads_to", f"names no room: {leads_to!r}")
        pts = wall["points"]
        seglen = np.hypot(*np.diff(pts, axis=0).T)
        cum = np.concatenate([[0.0], np.cumsum(seglen)])
        s0, s1 = center - width / 2, center + width / 2
        if center < 0 or center > cum[-1]:
            c.fail(key + ".center", f"{center} m lies outside wall {wid!r} (length {cum[-1]:.3f} m)")
        j = int(np.clip(np.searchsorted(cum, center, side="right") - 1, 0, len(seglen) - 1))
        if s0 < cum[j] - _TOL or s1 > cum[j + 1] + _TOL:
            c.fail(key, f"door (width {width} m at {center} m) does not lie wholly inside one segment "
                        f"of wall {wid!r} (segment {j} spans {cum[j]:.3f}..{cum[j + 1]:.3f} m)")
        doors.append({"id": did, "wall": wid, "seg": j, "s0": s0 - cum[j], "s1": s1 - cum[j],
                      "center_s": center, "width": width, "recess": recess, "side": side,
                      "state": state, "material": mat, "leads_to": leads_to, "key": key})
    # doors on one segment must not overlap
    by_seg: dict[tuple, list] = {}
    for d in doors:
        by_seg.setdefault((d["wall"], d["seg"]), []).append(d)
    for lst in by_seg.values():
        lst.sort(key=lambda d: d["s0"])
        for a, b in zip(lst, lst[1:]):
            if b["s0"] < a["s1"] - _TOL:
                c.fail(b["key"], f"overlaps door {a['id']!r} on wall {a['wall']!r}")

    # posts (geometry checked after the walls are compiled)
    posts_in = []
    for i, pdef in enumerate(c.seq(data.get("posts", []) or [], "posts")):
        key = f"posts[{i}]"
        c.mapping(pdef, key)
        c.keys(pdef, key, {"id", "center", "material"}, {"radius", "size", "yaw", "description"})
        pid = claim(pdef["id"], key + ".id")
        ctr = c.point(pdef["center"], key + ".center")
        mat = material(pdef["material"], key + ".material")
        if ("radius" in pdef) == ("size" in pdef):
            c.fail(key, "give exactly one of 'radius' (round post) or 'size' (square post)")
        if "radius" in pdef:
            if "yaw" in pdef:
                c.fail(key + ".yaw", "only a square post ('size') has a yaw")
            posts_in.append({"id": pid, "center": ctr, "radius": c.number(pdef["radius"], key + ".radius",
                                                                         positive=True),
                             "material": mat, "key": key})
        else:
            sz = pdef["size"]
            if not isinstance(sz, (list, tuple)) or len(sz) != 2:
                c.fail(key + ".size", f"must be [w, d], got {sz!r}")
            w_ = c.number(sz[0], key + ".size[0]", positive=True)
            d_ = c.number(sz[1], key + ".size[1]", positive=True)
            yaw = c.number(pdef.get("yaw", 0.0), key + ".yaw")
            posts_in.append({"id": pid, "center": ctr, "size": (w_, d_), "yaw": yaw, "material": mat,
                             "key": key})

    # building
    building = data.get("building", {}) or {}
    c.mapping(building, "building")
    if building:
        c.keys(building, "building", {"id"}, {"floors", "name", "description"})
        claim(building["id"], "building.id")
        for i, fl in enumerate(c.seq(building.get("floors", []) or [], "building.floors")):
            key = f"building.floors[{i}]"
            c.mapping(fl, key)
            c.keys(fl, key, {"id"}, {"halls", "rooms", "name", "description"})
            claim(fl["id"], key + ".id")
            for sec, table in (("halls", halls), ("rooms", rooms)):
                for j, rid in enumerate(c.seq(fl.get(sec, []) or [], f"{key}.{sec}")):
                    if rid not in table:
                        c.fail(f"{key}.{sec}[{j}]", f"names no {sec[:-1]}: {rid!r}")

    # robot start
    rs = data.get("robot_start", [0.0, 0.0, 0.0])
    if not isinstance(rs, (list, tuple)) or len(rs) != 3:
        c.fail("robot_start", f"must be [x, y, yaw], got {rs!r}")
    robot_start = np.array([c.number(v, f"robot_start[{k}]") for k, v in enumerate(rs)])

    return _compile(c, name, ceiling, mats, walls, doors, posts_in, rooms, halls, building,
                    robot_start, source)


# ----------------------------------------------------------------------------------------------
# compilation

def _compile(c, name, ceiling, mats, walls, doors, posts_in, rooms, halls, building, robot_start,
             source) -> World:
    material_names = list(mats)
    mat_index = {m: k for k, m in enumerate(material_names)}
    segs: list[tuple] = []       # (x0, y0, x1, y1, material, owner)
    compiled_doors = []
    door_by_seg: dict[tuple, list] = {}
    for d in doors:
        door_by_seg.setdefault((d["wall"], d["seg"]), []).append(d)

    for wid, w in walls.items():
        pts = w["points"]
        for j in range(len(pts) - 1):
            a, b = pts[j], pts[j + 1]
            L = float(np.hypot(*(b - a)))
            u = (b - a) / L
            nl = np.array([-u[1], u[0]])
            cursor = 0.0
            for d in sorted(door_by_seg.get((wid, j), []), key=lambda d: d["s0"]):
                A = a + u * d["s0"]
                B = a + u * d["s1"]
                if d["s0"] - cursor > _TOL:
                    segs.append((*(a + u * cursor), *A, w["material"], wid))
                cursor = d["s1"]
                dvec = nl if d["side"] == "left" else -nl
                r = d["recess"]
                did = d["id"]
                if d["state"] == "closed":
                    if r > _TOL:
                        segs.append((*(A + r * dvec), *(B + r * dvec), d["material"], f"{did}.panel"))
                        segs.append((*A, *(A + r * dvec), d["material"], f"{did}.jamb_0"))
                        segs.append((*B, *(B + r * dvec), d["material"], f"{did}.jamb_1"))
                    else:
                        segs.append((*A, *B, d["material"], f"{did}.panel"))
                ctr = 0.5 * (A + B)
                compiled_doors.append({
                    "id": did, "wall": wid, "center": ctr, "width": d["width"], "recess": r,
                    "side": d["side"], "state": d["state"], "leads_to": d["leads_to"],
                    "normal": -dvec,             # unit, from the door towards the hall side
                    "recess_dir": dvec,          # unit, from the wall face towards the panel
                    "gap": np.array([A, B]),     # (2, 2) gap ends on the wall line
                    "panel": np.array([A + r * dvec, B + r * dvec]) if d["state"] == "closed" else None,
                    "panel_center": ctr + r * dvec,
                    "material": d["material"],
                    "along": d["center_s"],
                })
            if L - cursor > _TOL:
                segs.append((*(a + u * cursor), *b, w["material"], wid))

    n_wall_faces = len(segs)
    wall_segs = np.array([s[:4] for s in segs], dtype=float).reshape(-1, 4)
    wall_owner = [s[5] for s in segs]

    # posts: overlap with walls, then square posts become faces
    round_posts, square_corners = [], []
    for pdef in posts_in:
        ctr = pdef["center"]
        if "radius" in pdef:
            dist = point_segment_distance(ctr, wall_segs)
            k = int(np.argmin(dist))
            if dist[k] <= pdef["radius"] + _TOL:
                c.fail(pdef["key"], f"post overlaps {wall_owner[k]!r} (centre {dist[k]:.3f} m from it, "
                                    f"radius {pdef['radius']} m)")
            round_posts.append(pdef)
        else:
            w_, d_ = pdef["size"]
            cy, sy = math.cos(pdef["yaw"]), math.sin(pdef["yaw"])
            local = np.array([[w_ / 2, -d_ / 2], [w_ / 2, d_ / 2], [-w_ / 2, d_ / 2], [-w_ / 2, -d_ / 2]])
            corners = ctr + local @ np.array([[cy, sy], [-sy, cy]])   # rotate by yaw, CCW order
            for k in range(n_wall_faces):
                s = wall_segs[k]
                hit = point_in_polygon(s[:2], corners) or point_in_polygon(s[2:], corners) or any(
                    segments_intersect(s[:2], s[2:], corners[m], corners[(m + 1) % 4]) for m in range(4))
                if hit:
                    c.fail(pdef["key"], f"post overlaps {wall_owner[k]!r}")
            for m in range(4):
                segs.append((*corners[m], *corners[(m + 1) % 4], pdef["material"], pdef["id"]))
            square_corners.append((corners, pdef["id"]))

    seg_arr = np.array([s[:4] for s in segs], dtype=float).reshape(-1, 4)
    seg_mat = np.array([mat_index[s[4]] for s in segs], dtype=int)
    seg_owner = [s[5] for s in segs]
    d = seg_arr[:, 2:4] - seg_arr[:, 0:2]
    lens = np.hypot(d[:, 0], d[:, 1])
    seg_normal = np.column_stack([-d[:, 1], d[:, 0]]) / lens[:, None]

    concave, concave_owner, concave_wedge = [], [], []
    convex, convex_owner, convex_wedge = [], [], []
    verticals, vertical_owner = [], []
    # which side of a node counts: every wedge, by geometry alone (the sonar model echoes a vertex
    # only when the sensor is inside its free-space wedge and the path is clear; rooms and halls are
    # labels and decide nothing), except the back of a closed door's recess: behind the wall face a
    # wall is as thick as its recess there, so the jambs and the panel have no free space behind them
    door_nodes = []
    for dd in compiled_doors:
        if dd["state"] == "closed" and dd["recess"] > _TOL:
            A, B = dd["gap"]
            for q in (A, B, A + dd["recess"] * dd["recess_dir"], B + dd["recess"] * dd["recess_dir"]):
                door_nodes.append((q, dd["recess_dir"]))

    def keep(P, start_angle, wedge):
        half = start_angle + 0.5 * wedge
        bis = np.array([math.cos(half), math.sin(half)])
        for q, dvec in door_nodes:
            if np.hypot(*(P - q)) <= 1e-7 and float(np.dot(bis, dvec)) > 0:
                return False
        return True

    _classify_nodes(wall_segs, wall_owner, [s[4] for s in segs[:n_wall_faces]],
                    concave, concave_owner, concave_wedge, convex, convex_owner, convex_wedge,
                    verticals, vertical_owner, keep)
    # name the ends of open-door gaps after their door
    for dd in compiled_doors:
        if dd["state"] == "open" or dd["recess"] <= _TOL:
            for q in dd["gap"]:
                for k, v in enumerate(convex):
                    if np.hypot(*(v - q)) <= 1e-7 and dd["id"] not in convex_owner[k]:
                        convex_owner[k] = f"{convex_owner[k]}+{dd['id']}"
    for corners, pid in square_corners:
        for m in range(4):
            v = corners[m]
            d_next = corners[(m + 1) % 4] - v
            d_prev = corners[(m - 1) % 4] - v
            # CCW polygon: outside runs counter-clockwise from the next edge to the previous one
            convex.append(v)
            convex_owner.append(pid)
            convex_wedge.append([d_next / np.hypot(*d_next), d_prev / np.hypot(*d_prev)])
            verticals.append(v)
            vertical_owner.append(pid)

    def arr(x, shape):
        a = np.array(x, dtype=float).reshape(shape)
        a.setflags(write=False)
        return a

    post_arr = arr([[*p["center"], p["radius"]] for p in round_posts], (-1, 3))
    out = World(
        name=name, ceiling=ceiling, robot_start=arr(robot_start, (3,)), materials=dict(mats),
        segments=arr(seg_arr, (-1, 4)), seg_material=_ro(seg_mat), material_names=material_names,
        seg_specular=_ro(np.array([mats[material_names[k]].specular for k in seg_mat], dtype=bool)),
        seg_grey=arr([mats[material_names[k]].grey for k in seg_mat], (-1,)),
        seg_owner=seg_owner,
        concave=arr(concave, (-1, 2)), concave_owner=concave_owner,
        convex=arr(convex, (-1, 2)), convex_owner=convex_owner,
        posts=post_arr,
        post_grey=arr([mats[p["material"]].grey for p in round_posts], (-1,)),
        post_specular=_ro(np.array([mats[p["material"]].specular for p in round_posts], dtype=bool)),
        post_owner=[p["id"] for p in round_posts],
        verticals=arr(verticals, (-1, 2)), vertical_owner=vertical_owner,
        rooms=rooms, halls=halls, building=building, doors=compiled_doors,
        concave_wedge=arr(concave_wedge, (-1, 2, 2)), convex_wedge=arr(convex_wedge, (-1, 2, 2)),
        seg_normal=arr(seg_normal, (-1, 2)), source=source,
    )
    return out


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _crossings(segs: np.ndarray) -> np.ndarray:
    """Points (C, 2) where two faces cross in both their interiors (walls drawn through each other:
    an X junction is four corners, not none)."""
    n = len(segs)
    if n < 2:
        return np.zeros((0, 2))
    i, j = np.triu_indices(n, 1)
    p, r = segs[i, 0:2], segs[i, 2:4] - segs[i, 0:2]
    q, s = segs[j, 0:2], segs[j, 2:4] - segs[j, 0:2]
    den = r[:, 0] * s[:, 1] - r[:, 1] * s[:, 0]
    ok = np.abs(den) > 1e-12
    qp = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[:, 0] * s[:, 1] - qp[:, 1] * s[:, 0]) / den
        u = (qp[:, 0] * r[:, 1] - qp[:, 1] * r[:, 0]) / den
    eps_t = 1e-7 / np.hypot(r[:, 0], r[:, 1])
    eps_u = 1e-7 / np.hypot(s[:, 0], s[:, 1])
    hit = ok & (t > eps_t) & (t < 1 - eps_t) & (u > eps_u) & (u < 1 - eps_u)
    return p[hit] + t[hit, None] * r[hit]


def _classify_nodes(segs, owners, materials, concave, concave_owner, concave_wedge,
                    convex, convex_owner, convex_wedge, verticals, vertical_owner, keep) -> None:
    """Find every point where faces end or meet and classify its free-space wedges.

    Nodes are segment endpoints and crossings (clustered). At a node the faces leaving it are the
    segments ending there (one ray each) and segments passing through it (two rays). Sorting the
    rays by angle, each gap between consecutive rays is a free-space wedge: < 180 deg concave,
    > 180 deg convex. ``keep(P, start_angle, wedge)`` drops wedges that face where no robot can be. A node is
    a camera-visible vertical when it has a non-flat wedge, a free end, or a change of material.
    """
    nodes: list[np.ndarray] = []
    for p in list(segs[:, 0:2]) + list(segs[:, 2:4]) + list(_crossings(segs)):
        if not any(np.hypot(*(p - q)) <= 1e-7 for q in nodes):
            nodes.append(np.array(p))
    a = segs[:, 0:2]
    b = segs[:, 2:4]
    ab = b - a
    L = np.hypot(ab[:, 0], ab[:, 1])
    for P in nodes:
        rays = []  # (angle, unit dir, owner, material)
        da = np.hypot(*(a - P).T)
        db = np.hypot(*(b - P).T)
        t = np.einsum("ij,ij->i", P - a, ab) / L ** 2
        perp = np.abs(ab[:, 0] * (P - a)[:, 1] - ab[:, 1] * (P - a)[:, 0]) / L
        for k in range(len(segs)):
            u = ab[k] / L[k]
            if da[k] <= 1e-7:
                rays.append((u, owners[k], materials[k]))
            elif db[k] <= 1e-7:
                rays.append((-u, owners[k], materials[k]))
            elif perp[k] <= 1e-7 and 0 < t[k] < 1:
                rays.append((u, owners[k], materials[k]))
                rays.append((-u, owners[k], materials[k]))
        rays.sort(key=lambda r: math.atan2(r[0][1], r[0][0]))
        angs = [math.atan2(r[0][1], r[0][0]) for r in rays]
        visible = False
        if len(rays) == 1:
            if keep(P, angs[0], 2 * math.pi):
                convex.append(P)
                convex_owner.append(rays[0][1])
                convex_wedge.append([rays[0][0], rays[0][0]])
            visible = True
        else:
            n = len(rays)
            for i in range(n):
                j = (i + 1) % n
                wedge = (angs[j] - angs[i]) % (2 * math.pi)
                if n > 1 and wedge <= 1e-12:
                    continue  # two faces on top of each other
                own = rays[i][1] if rays[i][1] == rays[j][1] else f"{rays[i][1]}+{rays[j][1]}"
                if abs(wedge - math.pi) > _ANG_TOL:
                    visible = True
                    if not keep(P, angs[i], wedge):
                        continue
                if wedge < math.pi - _ANG_TOL:
                    concave.append(P)
                    concave_owner.append(own)
                    concave_wedge.append([rays[i][0], rays[j][0]])
                elif wedge > math.pi + _ANG_TOL:
                    convex.append(P)
                    convex_owner.append(own)
                    convex_wedge.append([rays[i][0], rays[j][0]])
                elif rays[i][2] != rays[j][2]:
                    visible = True   # flat join of two materials: a grey-level edge
        if visible:
            verticals.append(P)
            own = sorted({r[1] for r in rays})
            vertical_owner.append("+".join(own))
