"""The robot's coordinate frames for ``/tf`` and ``/tf_static`` (pure: no rclpy, no messages).

Frames (REP-105 names; see docs/tf.md):

* ``map`` -> ``odom``: the world model's correction (worldmodel node, on ``/tf``);
* ``odom`` -> ``base_link``: the odometry pose (base node, on ``/tf``, with every ``odom``);
* ``base_link`` -> ``sonar_k``: sonar k at ``sonar.mount_radius`` on its axis k * 30 deg, at
  ``sonar.mount_height``, x along the beam (static);
* ``base_link`` -> ``bumper_k``: the middle of bumper k's edge of the dodecagon, x outwards (static);
* ``base_link`` -> ``head_base``: the pan/tilt mount, on the pan axis at ``cameras.head_height``
  (static);
* ``head_base`` -> ``pan_tilt`` (``cameras.head_frame``): yaw = pan, then pitch = tilt about the
  head's y axis (tilt > 0 looks down, REP-103), from ``pan_tilt/state`` (base node, on ``/tf``);
* ``pan_tilt`` -> ``camera_left`` / ``camera_right``: the optical centres at +-baseline/2 on the
  head's y axis, as optical frames (z forward, x right, y down) (static).

A frame is returned as :class:`Frame` (parent, child, translation xyz, quaternion xyzw).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

HEAD_BASE = "head_base"
# body (x forward, y left, z up) -> optical (z forward, x right, y down)
OPTICAL_QUAT = (-0.5, 0.5, -0.5, 0.5)


@dataclass(frozen=True)
class Frame:
    parent: str
    child: str
    xyz: tuple[float, float, float]
    quat: tuple[float, float, float, float]     # x, y, z, w


def quat_yaw(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


def quat_yaw_pitch(yaw: float, pitch: float) -> tuple[float, float, float, float]:
    """R = Rz(yaw) Ry(pitch), as a unit quaternion (x, y, z, w)."""
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    return (-sy * sp, cy * sp, sy * cp, cy * cp)


def yaw_of(quat) -> float:
    """Yaw of a quaternion (x, y, z, w) that rotates about z only."""
    x, y, z, w = quat
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _names(pattern: str, k: int) -> str:
    return pattern.format(k=k)


def static_frames(robot: dict, base_frame: str = "base_link") -> list[Frame]:
    """The sensor frames fixed to the body, from a loaded robot description (mobi_common.description)."""
    out: list[Frame] = []
    so = robot["sonar"]
    step = 2.0 * math.pi / int(so["count"])
    for k in range(int(so["count"])):
        a = float(so["first_angle"]) + k * step
        r = float(so["mount_radius"])
        out.append(Frame(base_frame, _names(so.get("names", "sonar_{k}"), k),
                         (r * math.cos(a), r * math.sin(a), float(so.get("mount_height", 0.0))), quat_yaw(a)))
    bu = robot["bumpers"]
    step = 2.0 * math.pi / int(bu["count"])
    for k in range(int(bu["count"])):
        a = k * step
        half = float(bu["half_span_even"] if k % 2 == 0 else bu["half_span_odd"])
        r = float(bu["circumradius"]) * math.cos(half)       # middle of the edge between two vertices
        out.append(Frame(base_frame, _names(bu.get("names", "bumper_{k}"), k),
                         (r * math.cos(a), r * math.sin(a), 0.0), quat_yaw(a)))
    ca = robot["cameras"]
    out.append(Frame(base_frame, HEAD_BASE, (0.0, 0.0, float(ca["head_height"])), (0.0, 0.0, 0.0, 1.0)))
    head = ca.get("head_frame", "pan_tilt")
    names = ca.get("names", ["camera_left", "camera_right"])
    d = 0.5 * float(ca["baseline"])
    out.append(Frame(head, names[0], (0.0, d, 0.0), OPTICAL_QUAT))
    out.append(Frame(head, names[1], (0.0, -d, 0.0), OPTICAL_QUAT))
    return out


def head_frame(robot: dict, pan: float, tilt: float) -> Frame:
    """``head_base`` -> the head frame at the given joint angles."""
    return Frame(HEAD_BASE, robot["cameras"].get("head_frame", "pan_tilt"), (0.0, 0.0, 0.0),
                 quat_yaw_pitch(pan, tilt))
