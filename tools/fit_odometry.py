#!/usr/bin/env python3
"""Fit the odometry covariance model (SCIENCE.md §2: k_r, q, k_phi) to the simulator's error model.

Method (docs/base.md): seeded Monte Carlo through mobi_sim's pure OmniBody + Encoders (no ROS). Each
run drives one calibration route open loop (body twists through mobi_base's limiter and inverse
kinematics), reads the encoders every ``--odom-every`` physics steps and integrates mobi_base's
odometry core. Because covariance propagation is linear in the step covariances, and those are
linear in (k_r, q, k_phi), every run propagates the three unit-parameter covariances A, B, C along
its own estimated path; the model covariance of the end pose is then Σ(θ) = k_r A + q B + k_phi C.
The end-pose errors e (estimate - truth, heading wrapped) of all runs give the Gaussian negative
log-likelihood  Σ_n [log det Σ_n(θ) + e_nᵀ Σ_n(θ)⁻¹ e_n], minimised over log θ (scipy). At the optimum
the mean NEES over the fit set is exactly 3 (stationarity of a covariance linear in θ).

Usage:  python tools/fit_odometry.py [--runs 150] [--seed 2000] [--dt 0.02]
Prints the fitted values and the mean NEES per route on the fit set and on a fresh set of seeds.
The shipped values (OdometrySettings defaults, config/base.yaml) come from ``--runs 150 --seed 2000``
(about 3 min of one core per set); ``--runs 30`` gives a quick, noisier answer.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from scipy.optimize import minimize

from mobi_common import se2
from mobi_common.description import RobotGeometry, load_robot
from mobi_base import kinematics
from mobi_base.odometry import OdometrySettings, dead_reckon
from mobi_base.velocity_limits import wheel_schedule
from mobi_sim.encoders import Encoders
from mobi_sim.omni_body import BodySettings, OmniBody

UNIT = [OdometrySettings(1.0, 0.0, 0.0, 0.0), OdometrySettings(0.0, 1.0, 0.0, 0.0),
        OdometrySettings(0.0, 0.0, 1.0, 0.0), OdometrySettings(0.0, 0.0, 0.0, 1.0)]
NAMES = ("k_r", "q", "k_phi", "k_xy_phi")


def route(name: str, speed: float = 0.4, yaw_rate: float = 0.6):
    """Calibration routes as (body twist (3,), duration [s]) legs, each followed by a stop."""
    half_pi = 0.5 * math.pi
    if name == "straight_x":                     # 10 m forward
        return [((speed, 0.0, 0.0), 10.0 / speed)]
    if name == "straight_y":                     # 10 m sideways (omnidirectional)
        return [((0.0, speed, 0.0), 10.0 / speed)]
    if name == "diagonal":                       # 6 m at 30 deg
        return [((speed * math.cos(0.5236), speed * math.sin(0.5236), 0.0), 6.0 / speed)]
    if name == "square":                         # 2 m square: forward, turn 90 deg in place, x4
        legs = []
        for _ in range(4):
            legs += [((speed, 0.0, 0.0), 2.0 / speed), ((0.0, 0.0, yaw_rate), half_pi / yaw_rate)]
        return legs
    if name == "spin":                           # two turns in place
        return [((0.0, 0.0, yaw_rate), 4 * math.pi / yaw_rate)]
    if name == "arc":                            # forward while turning 180 deg
        return [((speed, 0.0, 0.2), math.pi / 0.2)]
    raise ValueError(f"unknown route {name!r}")


def drive(robot: dict, commands: np.ndarray, seed: int, dt: float = 0.02, odom_every: int = 1,
          body_settings: BodySettings | None = None):
    """One seeded run of OmniBody + Encoders under the wheel commands (n, 3).

    Returns (body increments (K, 3) measured by the encoders every ``odom_every`` steps, true end
    pose (3,) relative to the start). The odom frame is the start frame, so truth = body pose
    (started at the origin).
    """
    rng = np.random.default_rng(seed)
    body = OmniBody(robot, None, np.zeros(3), body_settings or BodySettings(), rng)
    enc = Encoders(robot, None, rng)
    angles = [body.wheel_angle.copy()]
    for k in range(len(commands)):
        body.step(dt, commands[k])
        if (k + 1) % odom_every == 0:
            angles.append(body.wheel_angle.copy())
    measured = enc.read(np.array(angles))                       # (K+1, 3) quantized
    k_fwd = body.K_fwd
    return np.diff(measured, axis=0) @ k_fwd.T, body.pose.copy()


def nees(err: np.ndarray, cov: np.ndarray) -> float:
    return float(err @ np.linalg.solve(cov, err))


def collect(robot, names, runs, seed0, dt, odom_every):
    """[(route, error (3,) = estimate - truth, [unit covariances (3, 3) x 4])] over seeded runs."""
    geom = RobotGeometry.from_description(robot)
    data = []
    for ni, name in enumerate(names):
        cmds = wheel_schedule(geom, route(name), dt)
        for r in range(runs):
            incs, truth = drive(robot, cmds, seed0 + 10000 * ni + r, dt, odom_every)
            covs = []
            for u in UNIT:
                poses, c = dead_reckon(incs, u)
                covs.append(c)
            data.append((name, se2.difference(poses[-1], truth), covs))
    return data


def model_cov(covs, s: OdometrySettings) -> np.ndarray:
    return sum(getattr(s, n) * c for n, c in zip(NAMES, covs))


def fit(data, x0=(5e-5, 3e-4, 1e-4, 2e-5)):
    """Minimise the Gaussian NLL sum_n [log det Σ_n + e_nᵀ Σ_n⁻¹ e_n] over log θ. Returns OdometrySettings."""
    errs = [d[1] for d in data]
    stacks = [np.array(d[2]) for d in data]                     # (4, 3, 3) each

    def nll(logth):
        th = np.exp(logth)
        total = 0.0
        for e, st in zip(errs, stacks):
            sig = np.tensordot(th, st, axes=1) + 1e-14 * np.eye(3)
            _, logdet = np.linalg.slogdet(sig)
            total += logdet + e @ np.linalg.solve(sig, e)
        return total

    res = minimize(nll, np.log(x0), method="Nelder-Mead",
                   options={"xatol": 1e-5, "fatol": 1e-7, "maxiter": 4000, "maxfev": 8000})
    th = np.exp(res.x)
    return OdometrySettings(**{n: float(v) for n, v in zip(NAMES, th)})


def evaluate(data, s: OdometrySettings):
    """Per route: (mean NEES, N, RMS along-track, RMS cross-track [m], RMS heading [rad]) of the end pose."""
    out = {}
    for name in dict.fromkeys(d[0] for d in data):
        rows = [d for d in data if d[0] == name]
        ns = [nees(e, model_cov(c, s)) for _, e, c in rows]
        out[name] = (float(np.mean(ns)), len(ns))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=150, help="runs per route for the fit (and again for the check)")
    ap.add_argument("--seed", type=int, default=2000, help="first seed of the fit set")
    ap.add_argument("--dt", type=float, default=0.02, help="physics step [s]")
    ap.add_argument("--odom-every", type=int, default=1, help="encoder reading every n physics steps")
    ap.add_argument("--routes", default="straight_x,straight_y,diagonal,square,spin,arc")
    a = ap.parse_args(argv)
    robot = load_robot()
    names = a.routes.split(",")
    t0 = time.monotonic()
    data = collect(robot, names, a.runs, a.seed, a.dt, a.odom_every)
    s = fit(data)
    print(f"fitted on {len(data)} runs ({time.monotonic() - t0:.1f} s): "
          f"k_r = {s.k_r:.3e} m^2/m, q = {s.q:.3e} rad^2/m, k_phi = {s.k_phi:.3e} rad^2/rad, "
          f"k_xy_phi = {s.k_xy_phi:.3e} m^2/rad")
    for name, (m, n) in evaluate(data, s).items():
        print(f"  fit set   {name:11s} mean NEES {m:5.2f} (N={n})")
    check = collect(robot, names, a.runs, a.seed + 500000, a.dt, a.odom_every)
    for name, (m, n) in evaluate(check, s).items():
        print(f"  fresh set {name:11s} mean NEES {m:5.2f} (N={n})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
