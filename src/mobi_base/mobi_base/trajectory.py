"""The common sampled trajectory of the onboard base, and the pieces every mode shares.

Pure module (numpy only, no rclpy). Frames: every pose and velocity here is in the goal's frame
(``odom`` unless the goal says otherwise); ``theta`` is the heading of ``base_link`` in that frame.

A trajectory is a time-sampled record (uniform step ``dt``) of

* ``t``          (N,)   [s]       time from the start, ``t[0] = 0``
* ``pose``       (N, 3) [m, m, rad] (x, y, theta); theta is *unwrapped* (continuous, not modulo 2 pi)
* ``vel``        (N, 3) [m/s, m/s, rad/s] (x_dot, y_dot, theta_dot) in the goal frame
* ``acc``        (N, 3) [m/s^2, m/s^2, rad/s^2] second derivatives of ``pose``
* ``curvature``  (N,)   [1/m]     signed curvature of the *path* (left turn positive)
* ``s``          (N,)   [m]       arc length along the path
* ``lat_jerk``   (N,)   [m/s^3]   d/dt of the lateral acceleration ``v^2 kappa``:
  ``j = v^3 dkappa/ds + 2 v a_t kappa``

The heading theta is independent of the path tangent (an omnidirectional base holds any heading
while it translates): :func:`heading_profile` gives theta(s) for the three heading modes.

The generic time parametrisation :func:`time_parametrise` takes a geometric path (arc-length
evaluator), a speed ceiling v_max(s) and the :class:`Limits`, and runs the classic forward/backward
pass on v^2(s) (|d(v^2)/ds| <= 2 a_max, i.e. piecewise constant tangential acceleration per grid
cell), then resamples the result exactly on a uniform time grid.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, NamedTuple, Protocol, Sequence

import numpy as np

# Mode numbers: the same as mobi_interfaces/action/FollowPath (the node passes them through).
MODE_BSPLINE = 0
MODE_SMOOTH_DRIVER = 1
MODE_ROTATE = 2
HEADING_TANGENT = 0
HEADING_FIXED = 1
HEADING_INTERPOLATE = 2
_HEADING_NAMES = {HEADING_TANGENT: "tangent", HEADING_FIXED: "fixed", HEADING_INTERPOLATE: "interpolate"}


def wrap_angle(a):
    """Wrap angle(s) [rad] to (-pi, pi]."""
    w = np.mod(np.asarray(a, dtype=float) + math.pi, 2.0 * math.pi) - math.pi
    w = np.where(w == -math.pi, math.pi, w)
    return float(w) if np.ndim(w) == 0 else w


@dataclass(frozen=True)
class Limits:
    """Kinematic limits of one trajectory (from the FollowPath goal, and the base settings).

    ``max_accel`` bounds the tangential acceleration (along the path), ``max_lat_accel`` the normal
    one ``v^2 |kappa|``, ``max_lat_jerk`` its time derivative; ``max_yaw_rate`` bounds |theta_dot|
    and ``max_yaw_accel`` |theta_ddot| where the mode shapes the yaw profile (ROTATE).
    """

    max_speed: float = field(default=0.5, metadata={"description": "speed along the path [m/s]"})
    max_accel: float = field(default=0.5, metadata={"description": "tangential acceleration [m/s^2]"})
    max_lat_accel: float = field(default=0.5, metadata={"description": "lateral acceleration v^2 kappa [m/s^2]"})
    max_lat_jerk: float = field(default=1.0, metadata={"description": "lateral jerk [m/s^3]"})
    max_yaw_rate: float = field(default=1.0, metadata={"description": "yaw rate |theta_dot| [rad/s]"})
    max_yaw_accel: float = field(default=2.0, metadata={"description": "yaw acceleration in ROTATE [rad/s^2]"})

    def __post_init__(self):
        for name in ("max_speed", "max_accel", "max_lat_accel", "max_lat_jerk", "max_yaw_rate", "max_yaw_accel"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise ValueError(f"{name} must be a number, got {v!r}")
            if not math.isfinite(float(v)):
                raise ValueError(f"{name} must be finite, got {v!r}")
            if not float(v) > 0.0:
                raise ValueError(f"{name} must be > 0, got {v!r}")


class PathSample(NamedTuple):
    """Geometry of a planar path at arc lengths s (n,): ``xy`` (n, 2) [m], ``tangent`` (n,) [rad]
    (unwrapped direction of travel), ``kappa`` (n,) [1/m], ``dkappa`` (n,) [1/m^2] = dkappa/ds."""

    xy: np.ndarray
    tangent: np.ndarray
    kappa: np.ndarray
    dkappa: np.ndarray


class Path(Protocol):
    """A planar path parametrised by arc length s in [0, length]."""

    length: float

    def evaluate(self, s: np.ndarray) -> PathSample: ...


class Heading(NamedTuple):
    """Heading profile theta(s): callables of s (n,) returning theta, dtheta/ds, d2theta/ds2.
    ``tangent`` marks theta = path tangent (then the path's own tangent/kappa/dkappa are reused)."""

    theta: Callable[[np.ndarray], np.ndarray]
    dtheta: Callable[[np.ndarray], np.ndarray]
    ddtheta: Callable[[np.ndarray], np.ndarray]
    tangent: bool = False


@dataclass(frozen=True)
class Trajectory:
    """A time-sampled trajectory (see the module docstring for the array shapes and units)."""

    t: np.ndarray
    pose: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    curvature: np.ndarray
    s: np.ndarray
    lat_jerk: np.ndarray
    kind: str = "trajectory"

    @property
    def duration(self) -> float:
        """Total time T [s]."""
        return float(self.t[-1])

    @property
    def length(self) -> float:
        """Path length [m] (0 for a rotation in place)."""
        return float(self.s[-1])

    @property
    def dt(self) -> float:
        """Sample step [s] (uniform)."""
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0

    @property
    def speed(self) -> np.ndarray:
        """|(x_dot, y_dot)| (N,) [m/s]."""
        return np.hypot(self.vel[:, 0], self.vel[:, 1])

    @property
    def tangential_accel(self) -> np.ndarray:
        """a_t = d|v|/dt (N,) [m/s^2]: acceleration projected on the direction of travel."""
        v = self.speed
        with np.errstate(invalid="ignore", divide="ignore"):
            at = (self.vel[:, 0] * self.acc[:, 0] + self.vel[:, 1] * self.acc[:, 1]) / v
        # at rest the direction of travel is undefined: all the (linear) acceleration is tangential
        return np.where(v > 1e-12, at, np.hypot(self.acc[:, 0], self.acc[:, 1]))

    @property
    def lateral_accel(self) -> np.ndarray:
        """v^2 kappa (N,) [m/s^2]."""
        return self.speed ** 2 * self.curvature

    @property
    def yaw_rate(self) -> np.ndarray:
        """theta_dot (N,) [rad/s]."""
        return self.vel[:, 2]

    def sample(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """(pose (3,), vel (3,)) at time tau [s], linear between samples; held at the ends
        (before 0: the start pose at rest; after T: the end pose at rest)."""
        if tau <= 0.0 or len(self.t) == 1:
            k = 0 if tau <= 0.0 else len(self.t) - 1
            return self.pose[k].copy(), np.zeros(3)
        if tau >= self.t[-1]:
            return self.pose[-1].copy(), np.zeros(3)
        h = self.t[1] - self.t[0]
        k = min(int(tau / h), len(self.t) - 2)
        f = (tau - self.t[k]) / h
        return (1.0 - f) * self.pose[k] + f * self.pose[k + 1], (1.0 - f) * self.vel[k] + f * self.vel[k + 1]

    def progress(self, tau: float) -> float:
        """Fraction of the trajectory done at time tau, in [0, 1] (by time)."""
        if self.duration <= 0.0:
            return 1.0
        return float(min(max(tau / self.duration, 0.0), 1.0))


# ----------------------------------------------------------------------------------------------
# Goal validation


def validate_points(points, min_points: int = 2, what: str = "points") -> np.ndarray:
    """Check goal points and return them as an (N, 3) float array (x, y, theta) [m, m, rad].

    Accepts (N, 2) (theta taken as 0) or (N, 3). Raises ValueError with the reason: fewer than
    ``min_points`` points, a NaN/inf coordinate (naming the point), two consecutive points that
    coincide (closer than 1e-9 m).
    """
    try:
        p = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what}: not a numeric array ({e})") from None
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"{what}: expected shape (N, 2) or (N, 3), got {p.shape}")
    if p.shape[0] < min_points:
        raise ValueError(f"{what}: fewer than {min_points} points (got {p.shape[0]})")
    bad = np.flatnonzero(~np.isfinite(p).all(axis=1))
    if bad.size:
        raise ValueError(f"{what}: point {bad[0]} has a NaN or infinite coordinate: {p[bad[0]].tolist()}")
    if p.shape[1] == 2:
        p = np.column_stack([p, np.zeros(len(p))])
    seg = np.hypot(*np.diff(p[:, :2], axis=0).T)
    dup = np.flatnonzero(seg < 1e-9)
    if dup.size:
        raise ValueError(f"{what}: points {dup[0]} and {dup[0] + 1} coincide (a segment of zero length)")
    return p


# ----------------------------------------------------------------------------------------------
# Heading profiles


def heading_profile(mode: int, path: Path, s_targets: Sequence[float] | None = None,
                    theta_targets: Sequence[float] | None = None,
                    start_heading: float | None = None) -> Heading:
    """Heading theta(s) along a path, independent of its tangent.

    * ``HEADING_TANGENT``: theta(s) = tangent(s) (face along the path); dtheta/ds = kappa.
    * ``HEADING_FIXED``: theta(s) = ``start_heading`` (default ``theta_targets[0]``).
    * ``HEADING_INTERPOLATE``: theta passes through ``theta_targets[i]`` at arc length
      ``s_targets[i]``; between two targets it follows a smoothstep in s,
      theta = theta_i + d_i (3u^2 - 2u^3), u = (s - s_i)/(s_{i+1} - s_i), d_i the shortest signed
      difference, so the yaw rate is continuous (zero at every target) and peaks at 1.5 d_i/l_i.
    """
    if mode == HEADING_TANGENT:
        return Heading(lambda s: path.evaluate(np.atleast_1d(s)).tangent,
                       lambda s: path.evaluate(np.atleast_1d(s)).kappa,
                       lambda s: path.evaluate(np.atleast_1d(s)).dkappa, True)
    if mode == HEADING_FIXED:
        th0 = start_heading if start_heading is not None else (theta_targets[0] if theta_targets is not None else 0.0)
        if not math.isfinite(th0):
            raise ValueError(f"start heading must be finite, got {th0!r}")
        return Heading(lambda s: np.full(np.shape(np.atleast_1d(s)), float(th0)),
                       lambda s: np.zeros(np.shape(np.atleast_1d(s))),
                       lambda s: np.zeros(np.shape(np.atleast_1d(s))))
    if mode == HEADING_INTERPOLATE:
        if s_targets is None or theta_targets is None or len(s_targets) != len(theta_targets) or len(s_targets) < 2:
            raise ValueError("heading interpolate: needs one theta per point (at least two)")
        sk = np.asarray(s_targets, dtype=float)
        if np.any(np.diff(sk) <= 0.0):
            raise ValueError("heading interpolate: target arc lengths must increase")
        th = np.asarray(theta_targets, dtype=float)
        if start_heading is not None:
            th = th.copy()
            th[0] = start_heading
        # unwrapped targets: each step the shortest way round
        thu = th[0] + np.concatenate([[0.0], np.cumsum(wrap_angle(np.diff(th)))])
        d = np.diff(thu)
        ln = np.diff(sk)

        def _u(s):
            s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), sk[0], sk[-1])
            i = np.clip(np.searchsorted(sk, s, side="right") - 1, 0, len(sk) - 2)
            return i, (s - sk[i]) / ln[i]

        def theta(s):
            i, u = _u(s)
            return thu[i] + d[i] * (3 * u ** 2 - 2 * u ** 3)

        def dtheta(s):
            i, u = _u(s)
            return d[i] * 6 * u * (1 - u) / ln[i]

        def ddtheta(s):
            i, u = _u(s)
            return d[i] * (6 - 12 * u) / ln[i] ** 2

        return Heading(theta, dtheta, ddtheta)
    raise ValueError(f"heading mode must be one of {sorted(_HEADING_NAMES)} "
                     f"({', '.join(_HEADING_NAMES.values())}), got {mode!r}")


# ----------------------------------------------------------------------------------------------
# Time parametrisation


def speed_ceiling(sample: PathSample, dtheta: np.ndarray, limits: Limits) -> np.ndarray:
    """Pointwise speed bound (n,) [m/s]: min(v_max, sqrt(a_lat/|kappa|), w_max/|dtheta/ds|,
    (j_lat/|dkappa/ds|)^(1/3)) -- the last is the lateral jerk at constant speed, v^3 |kappa'|."""
    with np.errstate(divide="ignore"):
        v = np.full(len(sample.kappa), float(limits.max_speed))
        v = np.minimum(v, np.sqrt(limits.max_lat_accel / np.abs(sample.kappa)))
        v = np.minimum(v, limits.max_yaw_rate / np.abs(dtheta))
        v = np.minimum(v, np.cbrt(limits.max_lat_jerk / np.abs(sample.dkappa)))
    return v


def forward_backward(s: np.ndarray, ceiling: np.ndarray, a_max: float,
                     v_start: float = 0.0, v_end: float = 0.0) -> np.ndarray:
    """Speeds v (n,) at the grid s (n,) [m]: the fastest profile with v <= ceiling,
    |v_{k+1}^2 - v_k^2| <= 2 a_max (s_{k+1} - s_k), v[0] = v_start, v[-1] = v_end."""
    v2 = np.asarray(ceiling, dtype=float) ** 2
    v2[0] = min(v2[0], v_start ** 2)
    v2[-1] = min(v2[-1], v_end ** 2)
    ds2a = 2.0 * a_max * np.diff(s)
    for k in range(len(s) - 1):               # forward: acceleration limit
        if v2[k + 1] > v2[k] + ds2a[k]:
            v2[k + 1] = v2[k] + ds2a[k]
    for k in range(len(s) - 2, -1, -1):       # backward: deceleration limit
        if v2[k] > v2[k + 1] + ds2a[k]:
            v2[k] = v2[k + 1] + ds2a[k]
    return np.sqrt(np.maximum(v2, 0.0))


def time_parametrise(path: Path, s_grid: np.ndarray, v_grid: np.ndarray, heading: Heading,
                     dt: float, kind: str) -> Trajectory:
    """Resample the speed profile v_grid (n,) on s_grid (n,) onto a uniform time grid of step dt.

    Inside each grid cell the tangential acceleration is constant, a_k = (v_{k+1}^2 - v_k^2)/(2 ds_k),
    so the cell takes dt_k = 2 ds_k/(v_k + v_{k+1}) and s(t) = s_k + v_k tau + a_k tau^2/2 exactly.
    Velocity and acceleration in the goal frame: p_dot = v T, p_ddot = a_t T + v^2 kappa N;
    theta_dot = theta'(s) v, theta_ddot = theta''(s) v^2 + theta'(s) a_t.
    """
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    ds = np.diff(s_grid)
    vs = v_grid[:-1] + v_grid[1:]
    if np.any(vs <= 0.0):
        k = int(np.flatnonzero(vs <= 0.0)[0])
        raise ValueError(f"speed profile stalls at s = {s_grid[k]:.3f} m (zero speed inside the path)")
    cell_t = 2.0 * ds / vs
    a_cell = (v_grid[1:] ** 2 - v_grid[:-1] ** 2) / (2.0 * ds)
    t_nodes = np.concatenate([[0.0], np.cumsum(cell_t)])
    T = float(t_nodes[-1])
    n = max(int(math.ceil(T / dt - 1e-9)), 1)
    t = np.arange(n + 1) * dt                 # uniform; the last sample (>= T) holds the end at rest
    tc = np.minimum(t, T)
    k = np.clip(np.searchsorted(t_nodes, tc, side="right") - 1, 0, len(ds) - 1)
    tau = tc - t_nodes[k]
    a_t = np.where(t >= T, 0.0, a_cell[k])
    v = np.maximum(v_grid[k] + a_t * tau, 0.0)
    s = np.minimum(s_grid[k] + v_grid[k] * tau + 0.5 * a_t * tau ** 2, s_grid[-1])
    s[-1] = s_grid[-1]
    v[-1] = v_grid[-1]
    geo = path.evaluate(s)
    tx, ty = np.cos(geo.tangent), np.sin(geo.tangent)
    if heading.tangent:
        th, dth, ddth = geo.tangent, geo.kappa, geo.dkappa
    else:
        th, dth, ddth = heading.theta(s), heading.dtheta(s), heading.ddtheta(s)
    pose = np.column_stack([geo.xy, th])
    vel = np.column_stack([v * tx, v * ty, dth * v])
    an = v ** 2 * geo.kappa
    acc = np.column_stack([a_t * tx - an * ty, a_t * ty + an * tx, ddth * v ** 2 + dth * a_t])
    lat_jerk = v ** 3 * geo.dkappa + 2.0 * v * a_t * geo.kappa
    return Trajectory(t=t, pose=pose, vel=vel, acc=acc, curvature=geo.kappa, s=s, lat_jerk=lat_jerk, kind=kind)


def trapezoid_profile(distance: float, v_max: float, a_max: float, dt: float):
    """Rest-to-rest trapezoidal (or triangular) profile over ``distance`` >= 0.

    Returns (t (N,), q (N,), q_dot (N,), q_ddot (N,)) on a uniform grid of step dt; the last sample
    (at ceil(T/dt) dt >= T) holds the end at rest. Peak rate min(v_max, sqrt(a_max distance)).
    """
    if distance <= 0.0:
        z = np.zeros(1)
        return z, z.copy(), z.copy(), z.copy()
    vp = min(v_max, math.sqrt(a_max * distance))
    ta = vp / a_max
    tc = (distance - vp * ta) / vp
    T = 2 * ta + tc
    n = max(int(math.ceil(T / dt - 1e-9)), 1)
    t_grid = np.arange(n + 1) * dt
    t = np.minimum(t_grid, T)
    q = np.empty_like(t)
    qd = np.empty_like(t)
    qdd = np.empty_like(t)
    up = t < ta
    cr = (t >= ta) & (t <= ta + tc)
    dn = t > ta + tc
    q[up], qd[up], qdd[up] = 0.5 * a_max * t[up] ** 2, a_max * t[up], a_max
    q[cr], qd[cr], qdd[cr] = 0.5 * a_max * ta ** 2 + vp * (t[cr] - ta), vp, 0.0
    r = T - t[dn]
    q[dn], qd[dn], qdd[dn] = distance - 0.5 * a_max * r ** 2, a_max * r, -a_max
    q[-1], qd[-1], qdd[-1] = distance, 0.0, 0.0
    return t_grid, q, qd, qdd


def rotate_in_place(start_pose, angle: float, limits: Limits, dt: float = 0.01) -> Trajectory:
    """ROTATE mode: turn by ``angle`` [rad] (signed, may exceed pi) about the robot centre.

    Trapezoidal yaw profile: |theta_dot| <= max_yaw_rate, |theta_ddot| <= max_yaw_accel; x, y fixed.
    """
    p0 = np.asarray(start_pose, dtype=float).reshape(-1)
    if p0.shape != (3,) or not np.isfinite(p0).all():
        raise ValueError(f"rotate: start pose must be 3 finite numbers, got {p0.tolist()}")
    if not isinstance(angle, (int, float, np.floating)) or not math.isfinite(angle):
        raise ValueError(f"rotate: rotate_angle must be finite, got {angle!r}")
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    t, q, qd, qdd = trapezoid_profile(abs(angle), limits.max_yaw_rate, limits.max_yaw_accel, dt)
    sg = 1.0 if angle >= 0 else -1.0
    n = len(t)
    pose = np.column_stack([np.full(n, p0[0]), np.full(n, p0[1]), p0[2] + sg * q])
    z = np.zeros(n)
    return Trajectory(t=t, pose=pose, vel=np.column_stack([z, z, sg * qd]), acc=np.column_stack([z, z, sg * qdd]),
                      curvature=z.copy(), s=z.copy(), lat_jerk=z.copy(), kind="rotate")


def plan(mode: int, points, limits: Limits, heading_mode: int = HEADING_TANGENT, rotate_angle: float = 0.0,
         dt: float = 0.01, start_pose=None, **kwargs) -> Trajectory:
    """Build the trajectory of one FollowPath goal. Raises ValueError with the reason when invalid.

    ``mode``: MODE_BSPLINE, MODE_SMOOTH_DRIVER or MODE_ROTATE (which turns ``start_pose``, default
    ``points[0]``, by ``rotate_angle``). ``start_pose`` (3,), the robot's pose at the start, also
    gives the start heading of HEADING_FIXED and HEADING_INTERPOLATE (else ``points[0]``'s theta).
    Extra keyword arguments go to the mode's builder.
    """
    if (mode in (MODE_BSPLINE, MODE_SMOOTH_DRIVER) and start_pose is not None
            and heading_mode != HEADING_TANGENT and "start_heading" not in kwargs):
        sp = np.asarray(start_pose, dtype=float).reshape(-1)
        if sp.shape != (3,) or not np.isfinite(sp).all():
            raise ValueError(f"start pose must be 3 finite numbers, got {sp.tolist()}")
        kwargs["start_heading"] = float(sp[2])
    if mode == MODE_BSPLINE:
        from mobi_base.bspline import bspline_trajectory
        return bspline_trajectory(points, limits, heading_mode, dt=dt, **kwargs)
    if mode == MODE_SMOOTH_DRIVER:
        from mobi_base.smooth_driver import smooth_driver_trajectory
        return smooth_driver_trajectory(points, limits, heading_mode, dt=dt, **kwargs)
    if mode == MODE_ROTATE:
        if start_pose is None:
            start_pose = validate_points(points, min_points=1)[0]
        return rotate_in_place(start_pose, rotate_angle, limits, dt)
    raise ValueError(f"mode must be 0 (B-spline), 1 (Smooth Driver) or 2 (rotate), got {mode!r}")
