"""The hierarchical map scored against the simulator's truth (docs/missions.md). Pure: numpy, no rclpy.

Everything is compared in ``map`` (F_0, the robot's start pose): a world point p is carried into
map by ``se2.compose(se2.inverse(start_true), p)`` with ``start_true`` the robot's first true pose.

:func:`truth_hierarchy` takes a :class:`mobi_sim.world.World` (only its ``halls`` polygons and its
compiled ``doors``) and gives the true halls and doors in map:

* hall: ``id``, ``width`` (the extent of its polygon across its long axis; the long axis is the
  longer side of the polygon's minimum-area bounding rectangle), ``direction`` (of the long axis,
  mod pi, in (-pi/2, pi/2]), ``offset`` (the centreline, midway across, in the normal form
  x cos(d + pi/2) + y sin(d + pi/2) = offset: the convention of ``mobi_worldmodel.hierarchy.Hall``),
  ``polygon`` (in map);
* door: ``id``, ``centre`` (on the wall face, midway between the gap's ends), ``width``, ``state``
  (0 unknown, 1 open, 2 closed: WorldObject's), ``hall`` (the hall its hall side opens into, or "").

:func:`score` takes the world model's objects (WorldObject messages or plain dicts with ``kind``,
``name``, ``values``, ``state``), the truth and the robot's true path in map:

* halls: each true hall is matched to one found hall, one-to-one: the found hall whose plan name is
  the true id, else the nearest by direction and offset (cost |d direction| / 10 deg + |d offset| /
  1 m) among those within ``hall_gate_deg`` and ``hall_gate_m``. Per hall: found, passed (the path
  enters its polygon), width error [cm], direction error [deg], offset error [cm] (signed, found
  minus true). The summary is over the halls passed.
* doors: the true doors within ``near`` of the path are the ones the robot passed. Found doors and
  true doors are paired one-to-one, nearest first, when their centres are within ``door_tol``
  (0.15 m). The found doors considered are those within ``near`` of the path or paired with a door
  passed. Recall = passed true doors that are paired / passed true doors; precision = considered
  found doors that are paired / considered found doors; the centre error [cm] of every pair among
  them; state accuracy = pairs whose found state is not unknown and equals the truth / pairs whose
  found state is not unknown (None when there is none).
"""
from __future__ import annotations

import math
from typing import Any, Dict, Iterable, List, Optional, Sequence

import numpy as np

KIND_WALL, KIND_DOOR, KIND_HALL, KIND_BUILDING = 2, 3, 5, 7
UNKNOWN, OPEN, CLOSED = 0, 1, 2
STATE_OF = {"unknown": UNKNOWN, "open": OPEN, "closed": CLOSED}


def wrap_pi(a: float) -> float:
    """An angle mod pi, in (-pi/2, pi/2]."""
    r = (a + math.pi / 2) % math.pi - math.pi / 2
    return math.pi / 2 if r == -math.pi / 2 else r


def _to_map(start_world_pose, pts) -> np.ndarray:
    """World points (k, 2) -> map (k, 2)."""
    from mobi_common import se2
    inv = se2.inverse(np.asarray(start_world_pose, float))
    P = np.atleast_2d(np.asarray(pts, float))
    c, s = math.cos(inv[2]), math.sin(inv[2])
    R = np.array([[c, -s], [s, c]])
    return P @ R.T + inv[:2]


def hall_params(polygon) -> Dict[str, float]:
    """(width, direction, offset) of a polygon (in the frame it is given in); see the module doc."""
    P = np.asarray(polygon, float)
    best = None
    k = len(P)
    for i in range(k):
        e = P[(i + 1) % k] - P[i]
        L = float(np.hypot(*e))
        if L < 1e-12:
            continue
        u = e / L
        n = np.array([-u[1], u[0]])
        a, b = P @ u, P @ n
        la, lb = float(a.max() - a.min()), float(b.max() - b.min())
        area = la * lb
        if best is None or area < best[0] - 1e-12:
            best = (area, u, n, la, lb) if la >= lb else (area, n, -u, lb, la)
    if best is None:
        raise ValueError("hall polygon is degenerate")
    _, u, _, _, width = best
    d = wrap_pi(math.atan2(u[1], u[0]))
    nd = np.array([math.cos(d + math.pi / 2), math.sin(d + math.pi / 2)])
    proj = P @ nd
    return {"width": float(proj.max() - proj.min()), "direction": d,
            "offset": float(0.5 * (proj.max() + proj.min()))}


def _point_in_polygon(p, poly) -> bool:
    x, y = float(p[0]), float(p[1])
    inside = False
    P = np.asarray(poly, float)
    for i in range(len(P)):
        (x0, y0), (x1, y1) = P[i], P[(i + 1) % len(P)]
        if (y0 > y) != (y1 > y):
            xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
            if x < xc:
                inside = not inside
    return inside


def truth_hierarchy(world, start_world_pose) -> Dict[str, List[dict]]:
    """The world's halls and doors in map (the robot's start pose ``start_world_pose``, world frame)."""
    halls = []
    for hid, poly in world.halls.items():
        pm = _to_map(start_world_pose, poly)
        halls.append({"id": hid, **hall_params(pm), "polygon": pm})
    doors = []
    for d in world.doors:
        c = np.asarray(d["center"], float)
        hall_side = c + 0.3 * np.asarray(d["normal"], float)
        hall = next((hid for hid, poly in world.halls.items() if _point_in_polygon(hall_side, poly)), "")
        st = d.get("state", "unknown")
        doors.append({"id": d["id"], "centre": _to_map(start_world_pose, c)[0], "width": float(d["width"]),
                      "state": STATE_OF.get(st, st) if isinstance(st, str) else int(st), "hall": hall,
                      "leads_to": d.get("leads_to", "")})
    return {"halls": halls, "doors": doors}


def _get(o, key, default=None):
    if isinstance(o, dict):
        return o.get(key, default)
    return getattr(o, key, default)


def _objects(objects: Iterable[Any], kind: int) -> List[dict]:
    out = []
    for o in objects:
        if int(_get(o, "kind", 0)) == kind:
            out.append({"name": str(_get(o, "name", "") or ""), "values": [float(v) for v in _get(o, "values", [])],
                        "state": int(_get(o, "state", 0) or 0)})
    return out


def _path_distance(path_xy: np.ndarray, p) -> float:
    """Shortest distance from p to the polyline ``path_xy`` (k, 2)."""
    p = np.asarray(p, float)
    if len(path_xy) == 0:
        return math.inf
    if len(path_xy) == 1:
        return float(np.hypot(*(path_xy[0] - p)))
    a, b = path_xy[:-1], path_xy[1:]
    ab = b - a
    L2 = np.einsum("ij,ij->i", ab, ab)
    t = np.where(L2 > 0, np.einsum("ij,ij->i", p - a, ab) / np.where(L2 > 0, L2, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    q = a + t[:, None] * ab
    return float(np.min(np.hypot(*(q - p).T)))


def _hall_errors(found: dict, true: dict) -> Dict[str, float]:
    df, dt = found["values"][1], true["direction"]
    dd = wrap_pi(df - dt)
    k = round((df - dt - dd) / math.pi)          # the found normal is the true one flipped when odd
    off = found["values"][2] * (-1 if k % 2 else 1)
    return {"width_err_cm": 100.0 * (found["values"][0] - true["width"]),
            "direction_err_deg": math.degrees(dd),
            "offset_err_cm": 100.0 * (off - true["offset"])}


def _mean(xs):
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def _max_abs(xs):
    xs = [abs(x) for x in xs if x is not None]
    return float(max(xs)) if xs else None


def score(objects: Iterable[Any], truth: Dict[str, List[dict]], path_xy, near: float = 2.0,
          door_tol: float = 0.15, hall_gate_deg: float = 10.0, hall_gate_m: float = 1.0) -> dict:
    """The found hierarchy against the truth (module docstring). ``path_xy`` (k, 2): true positions in map."""
    objects = list(objects)
    path = np.asarray(path_xy, float).reshape(-1, 2)
    found_halls = [h for h in _objects(objects, KIND_HALL) if len(h["values"]) >= 3]
    found_doors = [d for d in _objects(objects, KIND_DOOR) if len(d["values"]) >= 2]

    # halls: by plan name first, then the nearest by direction and offset
    taken: set = set()
    hall_rows = []
    pending = []
    for t in truth["halls"]:
        j = next((j for j, h in enumerate(found_halls) if h["name"] and h["name"] == t["id"] and j not in taken), None)
        if j is not None:
            taken.add(j)
            hall_rows.append((t, j, "name"))
        else:
            pending.append(t)
    cand = []
    for t in pending:
        for j, h in enumerate(found_halls):
            e = _hall_errors(h, t)
            if abs(e["direction_err_deg"]) <= hall_gate_deg and abs(e["offset_err_cm"]) <= 100.0 * hall_gate_m:
                cand.append((abs(e["direction_err_deg"]) / 10.0 + abs(e["offset_err_cm"]) / 100.0, t["id"], j))
    matched_t: dict = {}
    for _c, tid, j in sorted(cand, key=lambda c: c[0]):
        if tid in matched_t or j in taken:
            continue
        matched_t[tid] = j
        taken.add(j)
    for t in pending:
        hall_rows.append((t, matched_t.get(t["id"]), "geometry" if t["id"] in matched_t else None))
    halls_out = []
    for t, j, how in sorted(hall_rows, key=lambda r: [h["id"] for h in truth["halls"]].index(r[0]["id"])):
        passed = bool(len(path)) and any(_point_in_polygon(p, t["polygon"]) for p in path)
        row = {"id": t["id"], "passed": passed, "found": j is not None, "matched_by": how,
               "true": {"width": t["width"], "direction_deg": math.degrees(t["direction"]), "offset": t["offset"]}}
        if j is not None:
            h = found_halls[j]
            row["found_name"] = h["name"]
            row["found_values"] = {"width": h["values"][0], "direction_deg": math.degrees(h["values"][1]),
                                   "offset": h["values"][2]}
            row.update(_hall_errors(h, t))
        halls_out.append(row)
    passed_h = [r for r in halls_out if r["passed"]]
    found_h = [r for r in passed_h if r["found"]]

    # doors: one-to-one nearest pairs within door_tol
    tdoors = truth["doors"]
    dist = {}
    for i, t in enumerate(tdoors):
        for j, f in enumerate(found_doors):
            e = float(np.hypot(f["values"][0] - t["centre"][0], f["values"][1] - t["centre"][1]))
            if e <= door_tol:
                dist[(i, j)] = e
    pair_t, pair_f = {}, {}
    for (i, j), e in sorted(dist.items(), key=lambda kv: kv[1]):
        if i in pair_t or j in pair_f:
            continue
        pair_t[i], pair_f[j] = j, i
    passed_t = [i for i, t in enumerate(tdoors) if _path_distance(path, t["centre"]) <= near]
    considered_f = [j for j, f in enumerate(found_doors)
                    if _path_distance(path, f["values"][:2]) <= near or pair_f.get(j) in passed_t]
    tp_f = [j for j in considered_f if j in pair_f]
    doors_out = []
    for i, t in enumerate(tdoors):
        row = {"id": t["id"], "hall": t["hall"], "passed": i in passed_t, "true_state": t["state"],
               "path_distance": _path_distance(path, t["centre"]), "found": i in pair_t}
        if i in pair_t:
            f = found_doors[pair_t[i]]
            row.update({"found_name": f["name"], "found_state": f["state"],
                        "centre_err_cm": 100.0 * float(np.hypot(f["values"][0] - t["centre"][0],
                                                                f["values"][1] - t["centre"][1])),
                        "width_err_cm": 100.0 * (f["values"][2] - t["width"]) if len(f["values"]) > 2 else None})
        doors_out.append(row)
    false_pos = [{"name": found_doors[j]["name"], "values": found_doors[j]["values"], "state": found_doors[j]["state"]}
                 for j in considered_f if j not in pair_f]
    centre_errs = [doors_out[pair_f[j]]["centre_err_cm"] for j in tp_f]
    sensed = [(found_doors[j]["state"], tdoors[pair_f[j]]["state"]) for j in tp_f if found_doors[j]["state"] != UNKNOWN]
    recall_hits = sum(1 for i in passed_t if i in pair_t)
    return {
        "near_m": near, "door_tol_m": door_tol,
        "halls": halls_out,
        "doors": doors_out,
        "false_doors": false_pos,
        "summary": {
            "halls_passed": len(passed_h), "halls_found": len(found_h),
            "hall_width_err_cm_max": _max_abs([r["width_err_cm"] for r in found_h]),
            "hall_direction_err_deg_max": _max_abs([r["direction_err_deg"] for r in found_h]),
            "hall_offset_err_cm_max": _max_abs([r["offset_err_cm"] for r in found_h]),
            "doors_passed": len(passed_t), "doors_found_near": len(considered_f), "door_true_positives": len(tp_f),
            "door_precision": (len(tp_f) / len(considered_f)) if considered_f else None,
            "door_recall": (recall_hits / len(passed_t)) if passed_t else None,
            "door_centre_err_cm_mean": _mean(centre_errs),
            "door_centre_err_cm_max": _max_abs(centre_errs),
            "door_states_sensed": len(sensed),
            "door_state_accuracy": (sum(a == b for a, b in sensed) / len(sensed)) if sensed else None,
        },
    }


def jsonable(x):
    """numpy arrays and scalars -> lists and floats (for json.dumps)."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
