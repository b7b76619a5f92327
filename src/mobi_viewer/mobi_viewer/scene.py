"""Foxglove messages (the SDK's schema types) of the viewer's model: the robot, its sonar rays and
bumpers in ``base_link``, its pose ellipse, contacts and stereo verticals, the world model's
markers, the route, the frames. No rclpy: the node hands plain data (mobi_viewer.model).

Entity ids are stable (``robot``, ``sonar``, ``<ns>/<id>`` of a marker), so each update replaces
the last one in Foxglove's 3D panel.
"""
from __future__ import annotations

import math
from typing import Iterable, Optional

import numpy as np
from foxglove.messages import (ArrowPrimitive, Color, CylinderPrimitive, CubePrimitive, FrameTransform,
                               FrameTransforms, LinePrimitive, LinePrimitiveLineType, Point3, Pose, PoseInFrame,
                               PosesInFrame, Quaternion, SceneEntity, SceneEntityDeletion, SceneEntityDeletionType,
                               SceneUpdate, SpherePrimitive, TextPrimitive, Timestamp, Vector3)

from .geometry import RobotShape, ellipse, yaw_quat
from .model import Pose2

GREY = (0.75, 0.75, 0.75, 1.0)
ROBOT = (0.85, 0.65, 0.2, 0.9)
ECHO = (0.2, 0.9, 0.3, 0.9)
NO_ECHO = (0.5, 0.5, 0.5, 0.35)
PRESSED = (1.0, 0.1, 0.1, 1.0)
FREE = (0.35, 0.35, 0.35, 1.0)
ELLIPSE = (0.9, 0.3, 0.9, 0.5)
STEREO = (0.1, 0.8, 0.9, 0.7)
ROUTE = (1.0, 0.85, 0.1, 1.0)

# visualization_msgs/Marker types and actions (numbers of the message definition)
M_ARROW, M_CUBE, M_SPHERE, M_CYLINDER, M_LINE_STRIP, M_LINE_LIST, M_TEXT = 0, 1, 2, 3, 4, 5, 9
M_ADD, M_DELETE, M_DELETEALL = 0, 2, 3


def ts(ns: int) -> Timestamp:
    ns = max(0, int(ns))
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def col(rgba) -> Color:
    r, g, b, a = (float(v) for v in rgba)
    return Color(r=r, g=g, b=b, a=a)


def pose3(x=0.0, y=0.0, z=0.0, yaw=0.0, quat=None) -> Pose:
    qx, qy, qz, qw = quat if quat is not None else yaw_quat(yaw)
    return Pose(position=Vector3(x=float(x), y=float(y), z=float(z)),
                orientation=Quaternion(x=float(qx), y=float(qy), z=float(qz), w=float(qw)))


def pt(x, y, z=0.0) -> Point3:
    return Point3(x=float(x), y=float(y), z=float(z))


def ellipse_cylinder(x, y, cov2, rgba, z=0.01, height=0.01, nsigma=1.0) -> Optional[CylinderPrimitive]:
    """The ``nsigma`` covariance ellipse as a flat elliptic cylinder (its axes from the
    eigen-decomposition), as the world model's markers draw them."""
    a, b, ang = ellipse(cov2, nsigma)
    if a <= 0.0:
        return None
    return CylinderPrimitive(pose=pose3(x, y, z, ang), size=Vector3(x=max(2 * a, 1e-4), y=max(2 * b, 1e-4), z=height),
                             bottom_scale=1.0, top_scale=1.0, color=col(rgba))


def robot_entity(shape: RobotShape, stamp_ns: int, frame: str, bumpers, estop_active: bool) -> SceneEntity:
    """The body (a cylinder of the description's radius and height), its heading, and the twelve
    bumpers (the dodecagon's edges, red when pressed)."""
    body = CylinderPrimitive(pose=pose3(0, 0, 0.5 * shape.height), size=Vector3(x=2 * shape.radius, y=2 * shape.radius,
                                                                                 z=shape.height),
                             bottom_scale=1.0, top_scale=1.0, color=col(PRESSED if estop_active else ROBOT))
    heading = ArrowPrimitive(pose=pose3(0, 0, shape.height + 0.02), shaft_length=0.35, shaft_diameter=0.04,
                             head_length=0.12, head_diameter=0.1, color=col((1, 1, 1, 1)))
    lines = []
    for k in range(len(shape.bumper_vertices)):
        a, b = shape.bumper_segment(k)
        pressed = bool(bumpers[k]) if k < len(bumpers) else False
        lines.append(LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=pose3(), thickness=0.03 if pressed else 0.015,
                                   points=[pt(a[0], a[1], 0.1), pt(b[0], b[1], 0.1)],
                                   color=col(PRESSED if pressed else FREE)))
    texts = []
    if estop_active:
        texts.append(TextPrimitive(pose=pose3(0, 0, shape.height + 0.3), billboard=True, font_size=16.0,
                                   scale_invariant=True, color=col(PRESSED), text="E-STOP"))
    return SceneEntity(timestamp=ts(stamp_ns), frame_id=frame, id="robot", frame_locked=True,
                       cylinders=[body], arrows=[heading], lines=lines, texts=texts)


def sonar_entity(rays, stamp_ns: int, frame: str, mount_height: float) -> SceneEntity:
    """The latest ray of each sonar: from its mount point along its axis to the echo (green),
    or to the maximum range when there was none (grey)."""
    lines = []
    for k, rng, echo, p0, p1 in rays:
        lines.append(LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=pose3(), thickness=0.02,
                                   points=[pt(p0[0], p0[1], mount_height), pt(p1[0], p1[1], mount_height)],
                                   color=col(ECHO if echo else NO_ECHO)))
    return SceneEntity(timestamp=ts(stamp_ns), frame_id=frame, id="sonar", frame_locked=True, lines=lines)


def pose_ellipse_entity(p: Pose2) -> SceneEntity:
    cyl = ellipse_cylinder(p.x, p.y, p.cov[:2, :2], ELLIPSE, z=0.005, nsigma=1.0)
    return SceneEntity(timestamp=ts(p.stamp_ns), frame_id=p.frame, id="pose_ellipse",
                       cylinders=[cyl] if cyl is not None else [])


def contacts_entity(contacts, stamp_ns: int, frame: str) -> SceneEntity:
    cyls, arrows = [], []
    for kind, x, y, cov2, normal, bumpers in contacts:
        c = ellipse_cylinder(x, y, cov2, PRESSED, z=0.12, height=0.02)
        if c is not None:
            cyls.append(c)
        arrows.append(ArrowPrimitive(pose=pose3(x, y, 0.12, normal), shaft_length=0.15, shaft_diameter=0.015,
                                     head_length=0.05, head_diameter=0.04, color=col(PRESSED)))
    return SceneEntity(timestamp=ts(stamp_ns), frame_id=frame, id="contacts", cylinders=cyls, arrows=arrows)


def verticals_entity(verticals, stamp_ns: int, frame: str) -> SceneEntity:
    cyls = [c for c in (ellipse_cylinder(x, y, cov2, STEREO, z=0.02, height=0.02) for x, y, cov2 in verticals)
            if c is not None]
    return SceneEntity(timestamp=ts(stamp_ns), frame_id=frame, id="verticals", cylinders=cyls)


def route_entity(route, stamp_ns: int, frame: str) -> SceneEntity:
    lines = []
    if len(route) >= 2:
        lines.append(LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=pose3(), thickness=0.04,
                                   points=[pt(x, y, 0.03) for x, y, _ in route], color=col(ROUTE)))
    arrows = [ArrowPrimitive(pose=pose3(x, y, 0.03, th), shaft_length=0.2, shaft_diameter=0.02, head_length=0.08,
                             head_diameter=0.06, color=col(ROUTE)) for x, y, th in route]
    return SceneEntity(timestamp=ts(stamp_ns), frame_id=frame, id="route", lines=lines, arrows=arrows)


def route_poses(route, stamp_ns: int, frame: str) -> PosesInFrame:
    return PosesInFrame(timestamp=ts(stamp_ns), frame_id=frame, poses=[pose3(x, y, 0.0, th) for x, y, th in route])


def pose_in_frame(p: Pose2) -> PoseInFrame:
    return PoseInFrame(timestamp=ts(p.stamp_ns), frame_id=p.frame, pose=pose3(p.x, p.y, 0.0, p.theta))


def frame_transform(parent: str, child: str, x: float, y: float, theta: float, stamp_ns: int,
                    z: float = 0.0, quat=None) -> FrameTransform:
    qx, qy, qz, qw = quat if quat is not None else yaw_quat(theta)
    return FrameTransform(timestamp=ts(stamp_ns), parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=float(x), y=float(y), z=float(z)),
                          rotation=Quaternion(x=float(qx), y=float(qy), z=float(qz), w=float(qw)))


def frame_transforms(items: Iterable) -> FrameTransforms:
    return FrameTransforms(transforms=list(items))


def markers_update(markers: list) -> SceneUpdate:
    """A visualization_msgs/MarkerArray (as plain dicts: ns, id, type, action, frame, stamp_ns,
    pose (x, y, z, qx, qy, qz, qw), scale (x, y, z), color (r, g, b, a), points [(x, y, z)], text)
    as a SceneUpdate: one entity per marker (``<ns>/<id>``); DELETEALL deletes every entity."""
    deletions, entities = [], []
    for m in markers:
        act = int(m["action"])
        eid = f"{m['ns']}/{m['id']}"
        if act == M_DELETEALL:
            deletions.append(SceneEntityDeletion(timestamp=ts(m.get("stamp_ns", 0)), type=SceneEntityDeletionType.All))
            continue
        if act == M_DELETE:
            deletions.append(SceneEntityDeletion(timestamp=ts(m.get("stamp_ns", 0)), id=eid))
            continue
        x, y, z, qx, qy, qz, qw = m["pose"]
        sx, sy, sz = m["scale"]
        c = col(m["color"])
        p = pose3(x, y, z, quat=(qx, qy, qz, qw))
        kw: dict = {}
        t = int(m["type"])
        if t == M_CYLINDER:
            kw["cylinders"] = [CylinderPrimitive(pose=p, size=Vector3(x=sx, y=sy, z=sz), bottom_scale=1.0, top_scale=1.0,
                                                 color=c)]
        elif t == M_SPHERE:
            kw["spheres"] = [SpherePrimitive(pose=p, size=Vector3(x=sx, y=sy, z=sz), color=c)]
        elif t == M_CUBE:
            kw["cubes"] = [CubePrimitive(pose=p, size=Vector3(x=sx, y=sy, z=sz), color=c)]
        elif t == M_ARROW:
            kw["arrows"] = [ArrowPrimitive(pose=p, shaft_length=0.75 * sx, shaft_diameter=sy, head_length=0.25 * sx,
                                           head_diameter=max(sz, 2 * sy), color=c)]
        elif t in (M_LINE_STRIP, M_LINE_LIST):
            kw["lines"] = [LinePrimitive(type=LinePrimitiveLineType.LineStrip if t == M_LINE_STRIP
                                         else LinePrimitiveLineType.LineList, pose=p, thickness=sx,
                                         points=[pt(*q) for q in m["points"]], color=c)]
        elif t == M_TEXT:
            kw["texts"] = [TextPrimitive(pose=p, billboard=True, font_size=max(sz, 0.05), color=c, text=m.get("text", ""))]
        else:
            continue
        entities.append(SceneEntity(timestamp=ts(m.get("stamp_ns", 0)), frame_id=m["frame"], id=eid, **kw))
    return SceneUpdate(deletions=deletions, entities=entities)


def update(*entities: SceneEntity) -> SceneUpdate:
    return SceneUpdate(entities=list(entities))


def sonar_scan_entity(readings, stamp_ns: int, frame: str, mount_radius: float) -> SceneEntity:
    """A rotational scan (Fig 7): every echo of sonar/scan as its ray (mount point to echo), in
    the scan's frame (a world-model frame). ``readings``: [(bearing, range, (x, y, theta) robot pose)]."""
    pts = []
    for bearing, rng, (rx, ry, _rth) in readings:
        if not math.isfinite(rng):
            continue
        ox, oy = rx + mount_radius * math.cos(bearing), ry + mount_radius * math.sin(bearing)
        pts += [pt(ox, oy, 0.6), pt(ox + rng * math.cos(bearing), oy + rng * math.sin(bearing), 0.6)]
    lines = [LinePrimitive(type=LinePrimitiveLineType.LineList, pose=pose3(), thickness=0.01, points=pts,
                           color=col(ECHO))] if pts else []
    return SceneEntity(timestamp=ts(stamp_ns), frame_id=frame, id="sonar_scan", lines=lines)


def sonar_features_entity(segments, stamp_ns: int, frame: str) -> SceneEntity:
    """The lines of sonar/features (their end points in the scan's frame)."""
    lines = [LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=pose3(), thickness=0.03,
                           points=[pt(x0, y0, 0.6), pt(x1, y1, 0.6)], color=col((0.9, 0.9, 0.2, 1.0)))
             for x0, y0, x1, y1 in segments]
    return SceneEntity(timestamp=ts(stamp_ns), frame_id=frame, id="sonar_features", lines=lines)


def np_cov3(values) -> np.ndarray:
    return np.asarray(values, dtype=float).reshape(3, 3)
