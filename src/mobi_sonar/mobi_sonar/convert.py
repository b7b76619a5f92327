"""Messages <-> arrays for the sonar interpreter (rclpy-free apart from the message types).

``scan_arrays(SonarScan)`` gives the arrays :func:`mobi_sonar.features.prepare` takes;
``features_message(Features, header)`` builds ``mobi_interfaces/SonarFeatures`` (every covariance
in the frame of the scan's header).
"""
from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import Point, Point32, Polygon

from mobi_interfaces.msg import Gaussian2, LineSegment, SonarFeatures

from .features import Features

__all__ = ["scan_arrays", "features_message", "gaussian2", "odom_pose"]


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
