"""Benchmark of the world model's merges (mobi_worldmodel.merge), one run, ratios in the same run.

1. Merge time per stop against the number of points in the problem (20, 100, 500): the pairwise
   filter (a), the full joint filter (b) and batch least squares (c) on synthetic 8-stop problems
   (mobi_worldmodel.synthetic; each view sees the points within 3 m, as the hallway stereo does).
   Ratios: (b) / (a) and (c) / (a) at each size.
2. Memory per frame: bytes held per frame by the pairwise filter's state and the frame graph
   (links + readings), and by the full joint filter's covariance, at 8 and 32 stops.
3. The pairwise filter's cost per stop as stops accumulate (8 -> 64 stops, 40 points per 10 m):
   the last stop's time over the first stops' (flat: ratio near 1; the full filter's grows).

    python bench/worldmodel_merge.py [--repeat 3]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from mobi_worldmodel.merge import PairwiseFilter, batch, full_ekf, pairwise, _stop_measurements
from mobi_worldmodel.synthetic import make_problem


def timed(f, repeat):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return best


def per_stop_times(prob):
    f = PairwiseFilter()
    out = []
    for i in range(prob.n_frames):
        ks, z, R = _stop_measurements(prob, i)
        T, C = (None, None) if i == 0 else (prob.links[i - 1], prob.link_covs[i - 1])
        t = time.perf_counter()
        f.step(T, C, [prob.observations[k].track for k in ks], z, R)
        out.append(time.perf_counter() - t)
    return np.array(out), f


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    print("1. merge time per stop (8 stops), best of", a.repeat)
    print(f"{'points':>7} {'obs':>6} {'pairwise ms':>12} {'full ms':>9} {'batch ms':>9} {'full/pw':>8} {'batch/pw':>9}")
    for n in (20, 100, 500):
        prob, _, _ = make_problem(1, n_points=n)
        tp = timed(lambda: pairwise(prob), a.repeat) / prob.n_frames
        tf = timed(lambda: full_ekf(prob), a.repeat) / prob.n_frames
        tb = timed(lambda: batch(prob), a.repeat) / prob.n_frames
        print(f"{n:>7} {len(prob.observations):>6} {1e3 * tp:>12.2f} {1e3 * tf:>9.2f} {1e3 * tb:>9.2f} {tf / tp:>8.1f} {tb / tp:>9.1f}")
    print("2. memory per frame [bytes]")
    for stops in (8, 32):
        prob, _, _ = make_problem(2, n_frames=stops, n_points=int(40 * stops * 1.2 / 10) + 10)
        _, f = per_stop_times(prob)
        pw_state = f.y.nbytes + f.Py.nbytes
        graph = sum(o.mean.nbytes + o.cov.nbytes for o in prob.observations) + prob.links.nbytes + prob.link_covs.nbytes
        est = sum(p.nbytes + c.nbytes for _, p, c in f.estimates.values())
        full_state = full_ekf(prob).info["state_size"]
        print(f"  {stops} stops: frame graph (links + readings) {graph / stops:.0f}, pairwise live state {pw_state} "
              f"(not per frame: the current stop's points), pairwise estimates {est / stops:.0f}, full filter "
              f"covariance {8 * full_state ** 2 / stops:.0f}")
    print("3. pairwise cost per stop as stops accumulate (40 points per 10 m)")
    prob, _, _ = make_problem(3, n_frames=64, n_points=int(40 * 64 * 1.2 / 10))
    reps = [per_stop_times(prob)[0] for _ in range(a.repeat)]
    t = np.min(reps, axis=0)
    first, last = np.median(t[1:9]), np.median(t[-8:])
    print(f"  stops 1-8 median {1e3 * first:.2f} ms, stops 56-63 median {1e3 * last:.2f} ms: ratio {last / first:.2f} (flat ~ 1)")
    sub, _, _ = make_problem(3, n_frames=16, n_points=int(40 * 16 * 1.2 / 10))
    t16 = timed(lambda: full_ekf(sub), 1) / 16
    t64 = timed(lambda: full_ekf(prob), 1) / 64
    print(f"  full filter per stop: 16 stops {1e3 * t16:.1f} ms, 64 stops {1e3 * t64:.1f} ms: ratio {t64 / t16:.1f} (grows)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
