"""Benchmark of the sonar interpretation (mobi_sonar.features): interpreting one rotational scan of
72 steps x 5 readings x 12 sensors (4320 readings, paper Fig 7), against the time the scan itself
takes in sim time, and against simulating the same scan's echoes in the same process (the
simulator's vectorised physics, mobi_sim.sonar_model) as a baseline of "numpy work on this scan".

The scan's sim duration is what the sonar node needs at least: per step, the readings (5 firings
of each sensor at robot.yaml's 10 Hz = 0.5 s) plus the rotation (5 deg at the node's default
0.5 rad/s yaw rate, 0.17 s; acceleration ignored): a lower bound, so the ratio is conservative.
Target (issue 11): at least 50x faster than the scan.

    python bench/sonar_interpret.py [--scans N]
"""
from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

from mobi_common.description import load_robot
from mobi_sim.world import load_world
from mobi_sonar.evaluation import CASES, random_stop, simulate_scan, world_path
from mobi_sonar.features import InterpretSettings, Ring, interpret


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scans", type=int, default=3, help="scans per world")
    args = ap.parse_args()
    robot = load_robot()
    ring = Ring.from_robot(robot)
    s = InterpretSettings()
    steps, reads, step = 72, 5, math.radians(5)
    rate = float(robot["sonar"]["rate_per_sensor"])
    scan_s = steps * (reads / rate + step / 0.5)
    t_int, t_sim = [], []
    for name in CASES:
        world = load_world(world_path(name))
        for seed in range(args.scans):
            stop = random_stop(world, CASES[name], np.random.default_rng(10_000 + seed))
            t0 = time.process_time()
            sim = simulate_scan(world, stop, robot, seed, steps=steps, step=step, reads=reads, settings=s)
            t1 = time.process_time()
            interpret(sim.data, ring, s)
            t2 = time.process_time()
            t_sim.append(t1 - t0)
            t_int.append(t2 - t1)
            print(f"{name:16s} seed {seed}: {len(sim.data)} readings, interpreted in {1000 * (t2 - t1):6.1f} ms CPU "
                  f"(simulating them: {1000 * (t1 - t0):6.1f} ms)")
    med = statistics.median(t_int)
    print(f"\nrotational scan {steps} x {reads} x {ring.count} = {steps * reads * ring.count} readings; "
          f"sim duration >= {scan_s:.1f} s")
    print(f"interpretation: median {1000 * med:.1f} ms CPU, worst {1000 * max(t_int):.1f} ms")
    print(f"ratio scan duration / interpretation: {scan_s / med:.0f}x (worst scan {scan_s / max(t_int):.0f}x; target >= 50x)")
    print(f"ratio interpretation / simulating the same echoes (same process): {med / statistics.median(t_sim):.2f}")


if __name__ == "__main__":
    main()
