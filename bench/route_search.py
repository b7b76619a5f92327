"""Benchmark of the route search (mobi_planner.route): hierarchical against flat A*, same process.

Synthetic grid buildings (mobi_planner.synthetic.grid_building: a G x G grid of halls, a junction at
every crossing, ~40 one-door rooms between junctions on both sides of each hall segment), M seeded
random room-to-room queries (start at one room's door, goal another room), both searches on each.

1. Nodes expanded (popped), hierarchical / flat, summed over the queries (target <= 0.05 at 10,000).
2. Route cost, hierarchical / flat: the worst relative difference over the queries (target 1 %;
   the building-level search is exact, so it should be ~1e-15).
3. Time per query, hierarchical / flat (graphs built beforehand, their build time printed apart;
   best of --repeat runs of all M queries).
4. Growth 100 -> 1,000 -> 10,000 rooms: expanded and time per query of each search, as ratios
   against its 100-room figure.

    python bench/route_search.py [--rooms 100 1000 10000] [--queries 300] [--repeat 3] [--seed 0]
"""
from __future__ import annotations

import argparse
import time

from mobi_planner.route import FlatGraph, HierGraph, flat_astar, plan_route
from mobi_planner.synthetic import grid_building, grid_size, random_room_queries


def run_all(search, graph, queries):
    return [search(graph, s, g) for s, g in queries]


def timed(f, repeat):
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return best


def measure(n_rooms, m, repeat, seed):
    t = time.perf_counter()
    plan = grid_building(n_rooms, seed=seed)
    t_plan = time.perf_counter() - t
    t = time.perf_counter()
    hg = HierGraph(plan)
    t_hg = time.perf_counter() - t
    t = time.perf_counter()
    fg = FlatGraph(plan)
    t_fg = time.perf_counter() - t
    qs = random_room_queries(plan, m, seed=seed + 1)
    rh = run_all(plan_route, hg, qs)
    rf = run_all(flat_astar, fg, qs)
    worst = max(abs(a.cost - b.cost) / max(b.cost, 1e-9) for a, b in zip(rh, rf))
    th = timed(lambda: run_all(plan_route, hg, qs), repeat) / m
    tf = timed(lambda: run_all(flat_astar, fg, qs), repeat) / m
    G = grid_size(n_rooms)
    return dict(n=n_rooms, G=G, halls=len(plan.halls), junctions=len(plan.junctions),
                doors=len(plan.doors), per_seg=len(plan.doors) / (2 * G * (G - 1)),
                eh=sum(r.expanded for r in rh) / m, ef=sum(r.expanded for r in rf) / m,
                worst=worst, th=th, tf=tf, t_plan=t_plan, t_hg=t_hg, t_fg=t_fg)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rooms", type=int, nargs="+", default=[100, 1000, 10_000])
    ap.add_argument("--queries", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    res = []
    for n in a.rooms:
        r = measure(n, a.queries, a.repeat, a.seed)
        res.append(r)
        print(f"{r['n']:>6} rooms: grid {r['G']}x{r['G']}, {r['halls']} halls, {r['junctions']} junctions, "
              f"{r['per_seg']:.1f} doors/segment | expanded/query hier {r['eh']:.1f} flat {r['ef']:.1f} | "
              f"time/query hier {r['th'] * 1e3:.3f} ms flat {r['tf'] * 1e3:.3f} ms | "
              f"build: plan {r['t_plan'] * 1e3:.0f} ms, building graph {r['t_hg'] * 1e3:.1f} ms, "
              f"flat graph {r['t_fg'] * 1e3:.0f} ms")
    print()
    big = res[-1]
    print(f"SUMMARY expanded hier/flat at {big['n']} rooms: {big['eh'] / big['ef']:.4f} (target <= 0.05); "
          + ", ".join(f"{r['n']}: {r['eh'] / r['ef']:.4f}" for r in res))
    print(f"SUMMARY cost hier/flat, worst relative difference: "
          + ", ".join(f"{r['n']}: {r['worst']:.1e}" for r in res) + " (target <= 1e-2)")
    print(f"SUMMARY time/query hier/flat: " + ", ".join(f"{r['n']}: {r['th'] / r['tf']:.3f}" for r in res))
    base = res[0]
    print(f"SUMMARY growth vs {base['n']} rooms, expanded hier: "
          + ", ".join(f"{r['n']}: {r['eh'] / base['eh']:.2f}" for r in res)
          + "; flat: " + ", ".join(f"{r['n']}: {r['ef'] / base['ef']:.2f}" for r in res))
    print(f"SUMMARY growth vs {base['n']} rooms, time/query hier: "
          + ", ".join(f"{r['n']}: {r['th'] / base['th']:.2f}" for r in res)
          + "; flat: " + ", ".join(f"{r['n']}: {r['tf'] / base['tf']:.2f}" for r in res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
