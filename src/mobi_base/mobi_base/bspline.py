"""Uniform cubic B-spline through knot points (paper §2, SCIENCE.md §4). Pure module: numpy/scipy.

Segment i (i = 0 .. n-1, for n+1 knots K_0 .. K_n) at local parameter u in [0, 1] is::

    p_i(u) = [u^3 u^2 u 1] M [Q_{i-1} Q_i Q_{i+1} Q_{i+2}]^T,
    M = 1/6 [[-1, 3, -3, 1], [3, -6, 3, 0], [-3, 0, 3, 0], [1, 4, 1, 0]]

so p_i(0) = (Q_{i-1} + 4 Q_i + Q_{i+1})/6. To pass through the knots we solve
(Q_{i-1} + 4 Q_i + Q_{i+1})/6 = K_i for i = 0 .. n with *natural* end conditions (zero second
derivative, i.e. zero curvature, at both ends): p''(0) = Q_{-1} - 2 Q_0 + Q_1 = 0, which with the
knot equation gives Q_0 = K_0, Q_{-1} = 2 K_0 - Q_1 (and the mirror at the far end). The interior
Q_1 .. Q_{n-1} solve a tridiagonal system (diagonally dominant, always solvable). Position,
velocity and acceleration are continuous in the global parameter U = i + u in [0, n] (C2).

Arc length s(U) = int |p'(U)| dU (5-point Gauss-Legendre on 64 sub-intervals per segment, then
Newton steps to invert), so the path can be evaluated by arc length for time parametrisation.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_banded

from mobi_base.trajectory import (HEADING_TANGENT, Limits, PathSample, Trajectory, forward_backward,
                                  heading_profile, speed_ceiling, time_parametrise, validate_points, wrap_angle)

M = np.array([[-1.0, 3.0, -3.0, 1.0], [3.0, -6.0, 3.0, 0.0], [-3.0, 0.0, 3.0, 0.0], [1.0, 4.0, 1.0, 0.0]]) / 6.0
_GL_X, _GL_W = np.polynomial.legendre.leggauss(5)
_SUB = 64  # arc-length table sub-intervals per segment


def control_points(knots: np.ndarray) -> np.ndarray:
    """Control points (n+3, 2) [Q_{-1}, Q_0, ..., Q_{n+1}] of the natural spline through knots (n+1, 2)."""
    K = np.asarray(knots, dtype=float)
    n = len(K) - 1
    Q = np.empty((n + 3, 2))
    Q[1], Q[n + 1] = K[0], K[n]           # Q_0 = K_0, Q_n = K_n
    m = n - 1                              # interior unknowns Q_1 .. Q_{n-1}
    if m > 0:
        rhs = 6.0 * K[1:n].copy()
        rhs[0] -= K[0]
        rhs[-1] -= K[n]
        ab = np.zeros((3, m))
        ab[0, 1:] = 1.0
        ab[1, :] = 4.0
        ab[2, :-1] = 1.0
        Q[2:n + 1] = solve_banded((1, 1), ab, rhs)
    Q[0] = 2.0 * Q[1] - Q[2]               # natural ends: zero second derivative
    Q[n + 2] = 2.0 * Q[n + 1] - Q[n]
    return Q


class UniformBSpline:
    """Uniform cubic B-spline through ``knots`` (N, 2) [m], N >= 2, parameter U in [0, N-1].

    ``position/velocity/acceleration/jerk(U)`` give d^k p/dU^k, shape (n, 2) for U (n,).
    As a :class:`~mobi_base.trajectory.Path`: ``length`` [m], ``evaluate(s)`` by arc length,
    ``knot_s`` (N,) the arc length at each knot.
    """

    def __init__(self, knots):
        K = validate_points(knots, what="B-spline knots")[:, :2]
        self.knots = K
        self.n = len(K) - 1
        self.Q = control_points(K)
        # per-segment polynomial coefficients: p_i(u) = [u^3 u^2 u 1] @ C_i, C_i = M @ [Q_{i-1..i+2}]
        self._C = np.einsum("jk,nkd->njd", M, self.Q[np.arange(self.n)[:, None] + np.arange(4)[None, :]])
        # arc-length table on U nodes
        self._U = np.linspace(0.0, self.n, self.n * _SUB + 1)
        a, b = self._U[:-1], self._U[1:]
        self._S = np.concatenate([[0.0], np.cumsum(self._integral(a, b))])
        self.length = float(self._S[-1])
        self.knot_s = self._S[::_SUB].copy()
        sp = np.hypot(*self.velocity(self._U).T)
        if sp.min() < 1e-9 * max(1.0, self.length):
            k = int(np.argmin(sp))
            raise ValueError(f"B-spline knots: the spline stops (zero parameter speed) near knot "
                             f"{int(round(self._U[k]))}; the knots fold back on themselves")
        d = self.velocity(self._U)
        self._tan = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))

    # -- evaluation by parameter ---------------------------------------------------------------
    def _basis(self, U, order):
        U = np.atleast_1d(np.asarray(U, dtype=float))
        i = np.clip(np.floor(U).astype(int), 0, self.n - 1)
        u = U - i
        one, z = np.ones_like(u), np.zeros_like(u)
        rows = {0: [u ** 3, u ** 2, u, one], 1: [3 * u ** 2, 2 * u, one, z],
                2: [6 * u, 2 * one, z, z], 3: [6 * one, z, z, z]}[order]
        return np.einsum("nj,njd->nd", np.column_stack(rows), self._C[i])

    def position(self, U):
        """p(U) (n, 2) [m]."""
        return self._basis(U, 0)

    def velocity(self, U):
        """dp/dU (n, 2) [m per unit U]."""
        return self._basis(U, 1)

    def acceleration(self, U):
        """d2p/dU2 (n, 2)."""
        return self._basis(U, 2)

    def jerk(self, U):
        """d3p/dU3 (n, 2) (piecewise constant)."""
        return self._basis(U, 3)

    # -- arc length ------------------------------------------------------------------------------
    def _integral(self, a, b):
        """int_a^b |p'(U)| dU for arrays a, b that lie in one table sub-interval (or one segment)."""
        a, b = np.atleast_1d(a), np.atleast_1d(b)
        h = 0.5 * (b - a)
        m = 0.5 * (a + b)
        Ux = m[:, None] + h[:, None] * _GL_X[None, :]
        sp = np.hypot(*self.velocity(Ux.ravel()).T).reshape(Ux.shape)
        return h * (sp @ _GL_W)

    def s_of_u(self, U):
        """Arc length s(U) (n,) [m]."""
        U = np.clip(np.atleast_1d(np.asarray(U, dtype=float)), 0.0, self.n)
        k = np.clip(np.searchsorted(self._U, U, side="right") - 1, 0, len(self._U) - 2)
        return self._S[k] + self._integral(self._U[k], U)

    def u_of_s(self, s):
        """Parameter U(s) (n,) for arc lengths s [m] (clipped to [0, length]); Newton to 1e-12 m."""
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.length)
        k = np.clip(np.searchsorted(self._S, s, side="right") - 1, 0, len(self._U) - 2)
        U0, U1 = self._U[k], self._U[k + 1]
        f = (s - self._S[k]) / (self._S[k + 1] - self._S[k])
        U = U0 + f * (U1 - U0)
        for _ in range(4):
            err = self._S[k] + self._integral(U0, U) - s
            U = np.clip(U - err / np.hypot(*self.velocity(U).T), U0, U1)
        return U

    # -- Path protocol ------------------------------------------------------------------------------
    def evaluate(self, s) -> PathSample:
        """Geometry at arc lengths s: curvature kappa = (x'y'' - y'x'')/|p'|^3 and
        dkappa/ds = [(x'y''' - y'x''')|p'|^2 - 3 (x'y'' - y'x'')(p'.p'')] / |p'|^6."""
        U = self.u_of_s(s)
        d1, d2, d3 = self.velocity(U), self.acceleration(U), self.jerk(U)
        sp2 = (d1 ** 2).sum(axis=1)
        sp = np.sqrt(sp2)
        cr = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
        kappa = cr / sp ** 3
        dk_du = ((d1[:, 0] * d3[:, 1] - d1[:, 1] * d3[:, 0]) * sp2 - 3.0 * cr * (d1 * d2).sum(axis=1)) / sp ** 5
        j = np.clip(np.rint(U / self.n * (len(self._U) - 1)).astype(int), 0, len(self._U) - 1)
        raw = np.arctan2(d1[:, 1], d1[:, 0])
        tangent = self._tan[j] + wrap_angle(raw - self._tan[j])
        return PathSample(self.position(U), tangent, kappa, dk_du / sp)


def bspline_trajectory(points, limits: Limits, heading_mode: int, dt: float = 0.01,
                       start_heading: float | None = None, ds: float = 0.002) -> Trajectory:
    """BSPLINE mode: rest-to-rest trajectory along the B-spline through ``points`` (N, 2|3).

    Speed v(s) <= min(max_speed, sqrt(max_lat_accel/|kappa|), max_yaw_rate/|theta'(s)|,
    (max_lat_jerk/|kappa'|)^(1/3)), |dv/dt| <= max_accel (forward/backward pass on a grid of step
    <= ``ds`` [m]; the ceiling at each node is the minimum over the node and its neighbouring cell
    midpoints). Heading per ``heading_mode`` (theta of the points for INTERPOLATE, reached at the knots).
    Raises ValueError with the reason for an invalid goal.
    """
    if not isinstance(limits, Limits):
        raise ValueError(f"limits must be a Limits, got {type(limits).__name__}")
    pts = validate_points(points)
    path = UniformBSpline(pts[:, :2])
    heading = heading_profile(heading_mode, path, path.knot_s, pts[:, 2], start_heading)
    n = max(int(math.ceil(path.length / ds)), 8)
    s = np.linspace(0.0, path.length, n + 1)
    mid = 0.5 * (s[:-1] + s[1:])
    g_node, g_mid = path.evaluate(s), path.evaluate(mid)
    tangent = heading_mode == HEADING_TANGENT
    c_node = speed_ceiling(g_node, g_node.kappa if tangent else heading.dtheta(s), limits)
    c_mid = speed_ceiling(g_mid, g_mid.kappa if tangent else heading.dtheta(mid), limits)
    ceil = c_node.copy()
    ceil[:-1] = np.minimum(ceil[:-1], c_mid)
    ceil[1:] = np.minimum(ceil[1:], c_mid)
    v = forward_backward(s, ceil, limits.max_accel)
    return time_parametrise(path, s, v, heading, dt, kind="bspline")
