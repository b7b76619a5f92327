"""Messages <-> arrays for the sonar interpreter (rclpy-free apart from the message types).

``scan_arrays(SonarScan)`` gives the arrays :func:`mobi_sonar.features.prepare` takes;
``features_message(Features, header)`` builds ``mobi_interfaces/SonarFeatures`` (every covariance
in the frame of the scan's header); ``map_walls(WorldModel, map_frame)`` reads the world model's
walls and its last stop.
"""
from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import Point, Point32, Polygon

from mobi_interfaces.msg import Gaussian2, LineSegment, SonarFeatures

from .features import Features

__all__ = ["scan_arrays", "features_message", "gaussian2", "odom_pose", "map_walls"]


def scan_arrays(scan):
    """(sensor, bearing, range, pose (N, 3), pose_cov (N, 3, 3)) of a SonarScan message."""
    rd = scan.readings
    n = len(rd)
    sensor = np.array([r.sensor for r in rd], dtype=int)
    bearing = np.array([r.bearing for r in rd], dtype=float)
    rng = np.array([r.range for r in rd], dtype=float)
    pose = np.array([[r.robot_pose.x, r.robot_pose.y, r.robot_pose.theta] for r in rd], dtype=float).reshape(n, 3)
    cov = np.array([list(r.robot_pose_covariance) for r in rd], dtype=float).reshape(n, 3, 3)
    return sensor, bearing, rng, pose, cov


def gaussian2(p, cov) -> Gaussian2:
    c = np.asarray(cov, float).reshape(2, 2)
    return Gaussian2(x=float(p[0]), y=float(p[1]), covariance=[float(v) for v in c.reshape(-1)])


def features_message(f: Features, header) -> SonarFeatures:
    msg = SonarFeatures()
    msg.header = header
    for ln in f.lines:
        m = LineSegment(rho=float(ln.rho), alpha=float(ln.alpha),
                        covariance=[float(v) for v in np.asarray(ln.cov).reshape(-1)],
                        start=Point(x=float(ln.start[0]), y=float(ln.start[1])),
                        end=Point(x=float(ln.end[0]), y=float(ln.end[1])),
                        readings=[int(i) for i in ln.readings], rms_residual=float(ln.rms),
                        may_be_corner=bool(ln.may_be_corner))
        msg.lines.append(m)
    for c in f.corners:
        msg.corners.append(gaussian2(c.point, c.cov))
        msg.corner_readings.append(int(len(c.readings)))
    msg.free_space = Polygon(points=[Point32(x=float(p[0]), y=float(p[1])) for p in f.free_space])
    msg.specular = [int(i) for i in f.specular]
    msg.multipath = [int(i) for i in f.multipath]
    for (mean, cov), i in zip(f.patches, f.patch_readings):
        msg.patches.append(gaussian2(mean, cov))
        msg.patch_readings.append(int(i))
    msg.rejected = int(f.n_rejected)
    return msg


def odom_pose(msg):
    """(t_ns, pose (3,), cov (3, 3)) of a nav_msgs/Odometry: x, y, yaw and their covariance."""
    p = msg.pose.pose
    q = p.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    c = np.asarray(msg.pose.covariance, float).reshape(6, 6)
    idx = [0, 1, 5]
    t = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    return t, np.array([p.position.x, p.position.y, yaw]), c[np.ix_(idx, idx)]


def _cov_ok(c: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(c)) and np.allclose(c, c.T, atol=1e-12 + 1e-9 * float(np.max(np.abs(c))))
                and np.min(np.linalg.eigvalsh(0.5 * (c + c.T))) >= -1e-12)


#: a door's jambs within this of a wall's line are in that wall [m]
DOOR_ON_WALL = 0.15


def _split_at_doors(start, end, rho, alpha, doors):
    """The pieces of the wall segment start-end that no door's jamb-to-jamb span covers."""
    n = np.array([math.cos(alpha), math.sin(alpha)])
    t_dir = np.array([-n[1], n[0]])
    a, b = sorted((float(start @ t_dir), float(end @ t_dir)))
    cuts = []
    for j0, j1 in doors:
        if abs(float(j0 @ n) - rho) <= DOOR_ON_WALL and abs(float(j1 @ n) - rho) <= DOOR_ON_WALL:
            lo, hi = sorted((float(j0 @ t_dir), float(j1 @ t_dir)))
            if hi > a and lo < b:
                cuts.append((lo, hi))
    pieces, at = [], a
    for lo, hi in sorted(cuts):
        if lo > at:
            pieces.append((at, lo))
        at = max(at, hi)
    if b > at:
        pieces.append((at, b))
    foot = rho * n
    return [(foot + u * t_dir, foot + v * t_dir) for u, v in pieces if v - u > 1e-3]


def map_walls(msg, map_frame: str):
    """The walls of a ``mobi_interfaces/WorldModel`` and its newest stop.

    Returns ``(walls, stop, refused)``: ``walls`` a list of ``(rho, alpha, start (2,), end (2,),
    cov (2, 2), 0.0)`` in ``map_frame``, each wall split where the map has a door in it (between its
    jambs: an opening, or a panel set back), each piece a mirror only where it is (mirror reach 0:
    beyond the seen extent the map does not say); ``stop`` the newest frame's pose in map and its covariance
    ``(X (3,), C (3, 3))`` (None when the message has none); ``refused`` a list of
    ``(reason, text)``: ``wrong_map_frame`` (the message, a wall or a door in another frame),
    ``bad_map_wall`` (geometry, values or covariance of the wrong size, not finite, or a covariance
    that is not symmetric positive semi-definite; also the newest stop's) and ``bad_map_door``
    (jambs missing or not finite). Refused walls and doors are left out."""
    from mobi_interfaces.msg import WorldObject

    refused = []
    if msg.header.frame_id != map_frame:
        return [], None, [("wrong_map_frame", f"worldmodel/map in frame {msg.header.frame_id[:80]!r}, not {map_frame!r}")]
    walls = []
    doors = []
    for o in msg.objects:
        if o.kind != WorldObject.KIND_DOOR:
            continue
        g = np.asarray(o.geometry[2:6], float)
        if o.frame != map_frame:
            refused.append(("wrong_map_frame", f"door {o.id} in frame {o.frame[:80]!r}, not {map_frame!r}"))
        elif g.size != 4 or not np.all(np.isfinite(g)):
            refused.append(("bad_map_door", f"door {o.id}: its jambs are not 4 finite numbers"))
        else:
            doors.append((g[:2], g[2:]))
    for o in msg.objects:
        if o.kind != WorldObject.KIND_WALL:
            continue
        if o.frame != map_frame:
            refused.append(("wrong_map_frame", f"wall {o.id} in frame {o.frame[:80]!r}, not {map_frame!r}"))
            continue
        g, v, c = np.asarray(o.geometry, float), np.asarray(o.values, float), np.asarray(o.covariance, float)
        if g.size != 4 or v.size != 2 or c.size != 4:
            refused.append(("bad_map_wall", f"wall {o.id}: {g.size} geometry, {v.size} values, {c.size} covariance "
                                            f"numbers (want 4, 2, 4)"))
            continue
        c = c.reshape(2, 2)
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(v)) and _cov_ok(c)):
            refused.append(("bad_map_wall", f"wall {o.id}: not finite, or a covariance that is not symmetric "
                                            f"positive semi-definite"))
            continue
        for a, b in _split_at_doors(g[:2], g[2:], float(v[0]), float(v[1]), doors):
            walls.append((float(v[0]), float(v[1]), a, b, c, 0.0))
    stop = None
    if msg.frames:
        for t in msg.transforms:
            if t.parent == map_frame and t.child == msg.frames[-1]:
                X = np.array([t.x, t.y, t.theta], float)
                C = np.asarray(t.covariance, float).reshape(3, 3)
                if np.all(np.isfinite(X)) and _cov_ok(C):
                    stop = (X, C)
                else:
                    refused.append(("bad_map_wall", f"map -> {t.child[:80]}: not finite, or a covariance that is "
                                                    f"not symmetric positive semi-definite"))
    return walls, stop, refused
