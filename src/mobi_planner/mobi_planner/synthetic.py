"""Synthetic buildings for route-search tests and the benchmark (pure; numpy + the plan module).

``grid_building(n_rooms, doors_per_segment=40, seed=0) -> Plan``: a G x G grid of straight halls
(G east-west rows, G north-south columns, ``S`` metres apart), a junction wherever a row crosses a
column, and ``n_rooms`` one-door rooms along the 2 G (G - 1) hall segments between junctions, on both
sides, about ``doors_per_segment`` per segment (G is the smallest grid with enough segments; rooms
are dealt out evenly, the remainder to seeded random segments). Doors are 3.5 m apart on each side
(+-0.5 m seeded jitter), so S = 3.5 m x (doors per side) + 4 m. Every door is a room's only door.

10,000 rooms -> G = 12, 264 segments, ~38 doors between junctions, 144 junctions, 24 halls.
"""
from __future__ import annotations

import math

import numpy as np

from .plan import FORMAT, Plan, parse_plan

__all__ = ["grid_building", "grid_size", "random_room_queries"]

ROOM_PITCH = 3.5   # [m] door to door along one side
MARGIN = 2.0       # [m] from a junction to the first door


def grid_size(n_rooms: int, doors_per_segment: int = 40) -> int:
    """Smallest G >= 2 with 2 G (G - 1) segments >= n_rooms / doors_per_segment."""
    need = n_rooms / max(1, doors_per_segment)
    g = 2
    while 2 * g * (g - 1) < need:
        g += 1
    return g


def grid_building(n_rooms: int = 10_000, doors_per_segment: int = 40, seed: int = 0) -> Plan:
    """A validated Plan of a grid building with ``n_rooms`` rooms (see the module docstring)."""
    if n_rooms < 1:
        raise ValueError(f"n_rooms must be >= 1, got {n_rooms}")
    rng = np.random.default_rng(seed)
    G = grid_size(n_rooms, doors_per_segment)
    segs = [("row", i, j) for i in range(G) for j in range(G - 1)] + \
           [("col", i, j) for i in range(G) for j in range(G - 1)]
    counts = np.full(len(segs), n_rooms // len(segs))
    counts[rng.permutation(len(segs))[: n_rooms % len(segs)]] += 1
    per_side = int(math.ceil(counts.max() / 2))
    S = ROOM_PITCH * per_side + 2 * MARGIN
    L = S * (G - 1)

    halls, junctions, doors, rooms = [], [], [], []
    for i in range(G):
        halls.append({"id": f"row_{i:02d}", "axis": [[0.0, i * S], [L, i * S]], "width": 2.0})
    for i in range(G):
        halls.append({"id": f"col_{i:02d}", "axis": [[i * S, 0.0], [i * S, L]], "width": 2.0})
    for i in range(G):          # row i crosses column k at x = k S, y = i S
        for k in range(G):
            junctions.append({"id": f"j_{i:02d}_{k:02d}",
                              "connects": [{"hall": f"row_{i:02d}", "at": k * S},
                                           {"hall": f"col_{k:02d}", "at": i * S}]})
    n = 0
    for (kind, i, j), cnt in zip(segs, counts):
        hall = f"{kind}_{i:02d}"
        for k in range(int(cnt)):
            side = "left" if k % 2 == 0 else "right"
            slot = k // 2
            at = j * S + MARGIN + ROOM_PITCH * (slot + 0.5) + rng.uniform(-0.5, 0.5)
            did, rid = f"d_{n:06d}", f"r_{n:06d}"
            doors.append({"id": did, "hall": hall, "at": float(at), "side": side, "width": 0.9,
                          "leads_to": rid, "state": "unknown"})
            rooms.append({"id": rid, "doors": [did], "size": [3.5, 5.0], "goal_depth": 1.2})
            n += 1
    data = {"format": FORMAT, "name": f"grid_{n_rooms}",
            "description": f"synthetic {G} x {G} grid building, {n_rooms} rooms, seed {seed}",
            "building": {"id": f"grid_building_{n_rooms}", "halls": [h["id"] for h in halls]},
            "start": {"hall": "row_00", "pose": [1.0, 0.0, 0.0]},
            "halls": halls, "junctions": junctions, "doors": doors, "rooms": rooms}
    return parse_plan(data, f"<grid_building({n_rooms}, seed={seed})>")


def random_room_queries(plan: Plan, m: int, seed: int = 0) -> list:
    """``m`` seeded (start (hall, at), goal room) pairs: start at one room's door, goal another room."""
    rng = np.random.default_rng(seed)
    rids = list(plan.rooms)
    out = []
    for _ in range(m):
        a, b = rng.choice(len(rids), 2, replace=False)
        d = plan.doors[plan.rooms[rids[a]].doors[0]]
        out.append(((d.hall, d.at), rids[b]))
    return out
