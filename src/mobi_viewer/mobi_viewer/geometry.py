"""Plain geometry of the live view (numpy only, no rclpy, no message types).

Everything the viewer draws is planar (REP-103: x forward, y left, angles counter-clockwise):
covariance ellipses from the eigen-decomposition of a 2x2 covariance, the sonar rays of the
robot description's ring, the bumper dodecagon's edges, and the composition of a pose with points
in ``base_link``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np


def wrap(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def yaw_quat(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation by ``theta`` about z."""
    return 0.0, 0.0, math.sin(0.5 * theta), math.cos(0.5 * theta)


def quat_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw of a quaternion (the planar part)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def ellipse(cov2: Sequence[float], nsigma: float = 1.0) -> tuple[float, float, float]:
    """Semi-axes (a >= b) and the direction of ``a`` [rad] of the ``nsigma`` ellipse of a 2x2
    covariance (row-major, 4 values, or a 2x2 array). A covariance that is not finite or not
    positive semi-definite gives (0, 0, 0): nothing to draw."""
    C = np.asarray(cov2, dtype=float).reshape(2, 2)
    if not np.all(np.isfinite(C)):
        return 0.0, 0.0, 0.0
    C = 0.5 * (C + C.T)
    w, V = np.linalg.eigh(C)
    if w[0] < -1e-12 * max(1.0, abs(w[1])):
        return 0.0, 0.0, 0.0
    w = np.clip(w, 0.0, None)
    a, b = nsigma * math.sqrt(w[1]), nsigma * math.sqrt(w[0])
    return a, b, math.atan2(V[1, 1], V[0, 1])


def ellipse_points(x: float, y: float, cov2: Sequence[float], nsigma: float = 1.0, n: int = 24) -> np.ndarray:
    """(n + 1, 2) closed polygon of the ``nsigma`` ellipse of ``cov2`` centred at (x, y)."""
    a, b, ang = ellipse(cov2, nsigma)
    t = np.linspace(0.0, 2.0 * math.pi, n + 1)
    c, s = math.cos(ang), math.sin(ang)
    ex, ey = a * np.cos(t), b * np.sin(t)
    return np.column_stack([x + c * ex - s * ey, y + s * ex + c * ey])


def transform_points(pose: Sequence[float], pts) -> np.ndarray:
    """Points (n, 2) given in the frame at ``pose`` (x, y, theta) expressed in the pose's parent."""
    P = np.asarray(pts, dtype=float).reshape(-1, 2)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.column_stack([pose[0] + c * P[:, 0] - s * P[:, 1], pose[1] + s * P[:, 0] + c * P[:, 1]])


def rotate_cov(theta: float, cov2) -> np.ndarray:
    """A 2x2 covariance given in a frame rotated by ``theta``, in its parent."""
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, -s], [s, c]])
    return R @ np.asarray(cov2, dtype=float).reshape(2, 2) @ R.T


@dataclass(frozen=True)
class RobotShape:
    """What the viewer draws of the robot, from the robot description (mobi_common/config/robot.yaml)."""
    radius: float                 # body [m]
    height: float                 # body [m]
    sonar_angles: np.ndarray      # (k,) sensor axes in base_link [rad]
    sonar_mount_radius: float     # [m]
    sonar_mount_height: float     # [m]
    sonar_fov: float              # full cone [rad]
    sonar_max_range: float        # [m]
    bumper_vertices: np.ndarray   # (k, 2): bumper k runs from vertex k to vertex k + 1

    @classmethod
    def from_description(cls, d: dict) -> "RobotShape":
        from mobi_common.description import bumper_polygon
        s = d["sonar"]
        n = int(s["count"])
        return cls(radius=float(d["body"]["radius"]), height=float(d["body"]["height"]),
                   sonar_angles=np.array([float(s["first_angle"]) + 2.0 * math.pi * k / n for k in range(n)]),
                   sonar_mount_radius=float(s["mount_radius"]), sonar_mount_height=float(s.get("mount_height", 0.6)),
                   sonar_fov=float(s["field_of_view"]), sonar_max_range=float(s["max_range"]),
                   bumper_vertices=bumper_polygon(d))

    def sonar_ray(self, k: int, rng: float) -> tuple[np.ndarray, np.ndarray, bool]:
        """Start and end (base_link) of sonar ``k``'s ray for range ``rng`` (REP-117: +inf no echo,
        drawn to the maximum range; -inf closer than the minimum, drawn as a stub; NaN: nothing ->
        None). The flag says whether it was an echo."""
        a = float(self.sonar_angles[k])
        u = np.array([math.cos(a), math.sin(a)])
        p0 = self.sonar_mount_radius * u
        if math.isnan(rng):
            return p0, p0, False
        echo = math.isfinite(rng)
        r = rng if echo else (self.sonar_max_range if rng > 0 else 0.0)
        return p0, p0 + r * u, echo

    def bumper_segment(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        v = self.bumper_vertices
        return v[k], v[(k + 1) % len(v)]


def finite_bounds(groups: Iterable, margin: float = 0.5):
    """(xmin, ymin, xmax, ymax) of every finite (x, y) in ``groups`` (iterables of points),
    grown by ``margin``; None when there is none."""
    pts = [np.asarray(g, dtype=float).reshape(-1, 2) for g in groups]
    pts = [p[np.all(np.isfinite(p), axis=1)] for p in pts if p.size]
    pts = [p for p in pts if len(p)]
    if not pts:
        return None
    P = np.vstack(pts)
    lo, hi = P.min(axis=0) - margin, P.max(axis=0) + margin
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
