"""Synthetic stop-and-sense problems with known truth (tests and bench/worldmodel_merge.py).

Frames 0..n-1 along x, ``spacing`` apart; points on two walls y = ±``half_width``; from each stop
one view per wall sees the points within ``reach`` along x; each observation's noise is Gaussian
with a stereo-like covariance (long along the line of sight: sigma_range = k_r r², sigma_cross =
k_c r) plus a view-common pan error ``pan_sigma``. Odometry per leg: the base's model (mobi_base).
"""
from __future__ import annotations

import math

import numpy as np

from mobi_common import se2

from .frames import observe_point
from .problem import Observation, Problem, View

__all__ = ["make_problem"]


def make_problem(seed: int, n_frames: int = 8, n_points: int = 40, spacing: float = 1.2, half_width: float = 1.0,
                 reach: float = 3.0, k_r: float = 2e-3, k_c: float = 4e-4, pan_sigma: float = 2e-3,
                 heading_scale: float = 1.0, length: float | None = None):
    """(problem, truth poses (n, 3) in F_0, truth points (n_points, 2) in F_0)."""
    from dataclasses import replace
    from mobi_base.odometry import OdometrySettings, step_covariance

    rng = np.random.default_rng(seed)
    o = OdometrySettings()
    o = replace(o, q=o.q * heading_scale ** 2, k_phi=o.k_phi * heading_scale ** 2)
    poses = np.array([[spacing * i, rng.uniform(-0.05, 0.05) * (i > 0), rng.uniform(-0.02, 0.02) * (i > 0)]
                      for i in range(n_frames)])
    L = length or spacing * (n_frames - 1) + 2.0
    pts = np.column_stack([rng.uniform(-0.5, L, n_points), np.where(np.arange(n_points) % 2, half_width, -half_width)])
    links, covs = [], []
    for i in range(1, n_frames):
        t = se2.compose(se2.inverse(poses[i - 1]), poses[i])
        C = step_covariance(t, o)
        m = t + rng.multivariate_normal(np.zeros(3), C)
        m[2] = se2.wrap(m[2])
        links.append(m)
        covs.append(C)
    prob = Problem(n_frames, np.array(links).reshape(-1, 3), np.array(covs).reshape(-1, 3, 3))
    for i, X in enumerate(poses):
        for side in (-1, 1):
            ids = [j for j in range(n_points) if pts[j, 1] * side > 0 and 0.2 < pts[j, 0] - X[0] < reach]
            if not ids:
                continue
            z_true = np.array([observe_point(X, pts[j]) for j in ids])
            blocks = []
            for z in z_true:
                r = float(np.hypot(*z))
                u = z / r
                Rm = np.column_stack([u, [-u[1], u[0]]])
                blocks.append(Rm @ np.diag([(k_r * r * r) ** 2, (k_c * r) ** 2]) @ Rm.T)
            g = np.column_stack([-z_true[:, 1], z_true[:, 0]]).reshape(-1)
            R = pan_sigma ** 2 * np.outer(g, g)
            for a, B in enumerate(blocks):
                R[2 * a:2 * a + 2, 2 * a:2 * a + 2] += B
            z = rng.multivariate_normal(z_true.reshape(-1), R).reshape(-1, 2)
            obs_ids = []
            for a, j in enumerate(ids):
                prob.observations.append(Observation(frame=i, view=len(prob.views), mean=z[a],
                                                     cov=R[2 * a:2 * a + 2, 2 * a:2 * a + 2].copy(), track=j,
                                                     status="matched", truth=str(j)))
                obs_ids.append(len(prob.observations) - 1)
            prob.views.append(View(frame=i, pan=side * 1.0, obs=obs_ids, cov=R))
    return prob, poses, pts
