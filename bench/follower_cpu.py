"""Follower CPU time per control cycle (issue 4 benchmark), against baselines run in the same process.

Runs the trajectory follower in a closed loop on a perfect omnidirectional base along the L-shaped
hallway path (Smooth Driver, 0.5 m/s, 100 Hz) and times ``Follower.step`` per cycle with
``time.thread_time_ns`` (CPU time of this thread). Baselines, timed the
same way in the same run:

* one bare ``kinematics.inverse(vx, vy, w, geom)`` call (the least a base must do per cycle),
* one ``Trajectory.sample(tau)`` (the reference look-up the follower does three times).

Also times the planning (Smooth Driver and B-spline trajectory builds) once per goal.
Prints median and p99 per call [us] and the ratios. Usage: ``python bench/follower_cpu.py [--cycles N]``.
"""
import argparse
import math
import time

import numpy as np

from mobi_base import kinematics
from mobi_base.bspline import bspline_trajectory
from mobi_base.follower import Follower
from mobi_base.smooth_driver import smooth_driver_trajectory
from mobi_base.trajectory import HEADING_TANGENT, Limits
from mobi_common.description import RobotGeometry, load_robot

DT = 0.01


def integrate(p, tw, dt):
    vx, vy, w = tw
    ph = w * dt
    a, b = (1.0, 0.0) if abs(ph) < 1e-12 else (math.sin(ph) / ph, (1 - math.cos(ph)) / ph)
    dx, dy = (a * vx - b * vy) * dt, (b * vx + a * vy) * dt
    c, s = math.cos(p[2]), math.sin(p[2])
    return np.array([p[0] + c * dx - s * dy, p[1] + s * dx + c * dy, p[2] + ph])


def stats(ns):
    a = np.asarray(ns, dtype=float) / 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=20000, help="control cycles to time (repeats the path)")
    args = ap.parse_args()
    geom = RobotGeometry.from_description(load_robot())
    lim = Limits(max_speed=0.5, max_accel=0.5, max_lat_accel=0.5, max_lat_jerk=1.0, max_yaw_rate=1.0)
    pts = [[0.0, 0.0, 0.0], [6.0, 0.0, 0.0], [6.0, 4.0, 0.0]]

    t0 = time.perf_counter()
    tr = smooth_driver_trajectory(pts, lim, HEADING_TANGENT, dt=DT)
    t_sd = time.perf_counter() - t0
    t0 = time.perf_counter()
    bspline_trajectory(pts, lim, HEADING_TANGENT, dt=DT)
    t_bs = time.perf_counter() - t0

    step_ns, inv_ns, samp_ns = [], [], []
    rng = np.random.default_rng(0)
    pc = time.thread_time_ns
    while len(step_ns) < args.cycles:
        f = Follower(tr, geom)
        p = tr.pose[0].copy()
        while len(step_ns) < args.cycles:
            a = pc()
            o = f.step(p, DT)
            b = pc()
            step_ns.append(b - a)
            tw = o.twist
            a = pc()
            kinematics.inverse(tw[0], tw[1], tw[2], geom)
            b = pc()
            inv_ns.append(b - a)
            tau = float(rng.uniform(0.0, tr.duration))
            a = pc()
            tr.sample(tau)
            b = pc()
            samp_ns.append(b - a)
            if o.done:
                break
            p = integrate(p, tw, DT)
    s_med, s_p99 = stats(step_ns)
    i_med, i_p99 = stats(inv_ns)
    q_med, q_p99 = stats(samp_ns)
    print(f"cycles timed                     : {len(step_ns)} (L path, {tr.duration:.2f} s at 100 Hz per pass)")
    print(f"Follower.step        median/p99  : {s_med:8.1f} / {s_p99:8.1f} us")
    print(f"kinematics.inverse   median/p99  : {i_med:8.1f} / {i_p99:8.1f} us   (baseline)")
    print(f"Trajectory.sample    median/p99  : {q_med:8.1f} / {q_p99:8.1f} us")
    print(f"ratio step / inverse (median)    : {s_med / i_med:8.1f}")
    print(f"ratio step / sample  (median)    : {s_med / q_med:8.1f}")
    print(f"share of a 10 ms control period  : {100 * s_med / (DT * 1e6):8.2f} % (median), "
          f"{100 * s_p99 / (DT * 1e6):.2f} % (p99)")
    print(f"planning once per goal           : Smooth Driver {1e3 * t_sd:.1f} ms, B-spline {1e3 * t_bs:.1f} ms "
          f"({len(tr.t)} samples); = {t_sd / (i_med * 1e-6):.0f} / {t_bs / (i_med * 1e-6):.0f} inverse calls")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
