"""The ``worldmodel`` node: stop-and-sense, the relational map and the robot's pose in ``map``
(paper §3, §5; docs/worldmodel.md "The node").

Serves ``worldmodel/sense`` (mobi_interfaces/action/Sense). The caller has stopped the robot. The
node (1) calls ``base/new_frame`` (T_{i-1,i} mean + 3x3 covariance from odometry; the first sense
discards it and makes F_0 = ``map``); (2) for each requested head pan commands ``pan_tilt/command``
(JointState pan, tilt), waits until ``pan_tilt/state`` has settled there (``settle_count`` states
within ``settle_tolerance`` of the target and slower than ``settle_velocity``), calls
``stereo/capture`` and takes the VerticalEdgeArray of that pair from ``stereo/verticals`` (matched
by the stamp the capture reports); (3) optionally (``use_sonar``) runs ``sonar/rotational_scan``
after the views and keeps its features attached to the frame (not merged); (4) puts the edges into
correspondence and merges them with the pairwise filter (mobi_worldmodel.fig11/merge: the same
code as the offline experiment, :class:`WorldModelCore`). The result carries the odometry prior
and the merged posterior of T_{i-1,i} and the counts of new and merged points.

Publishes ``worldmodel/map`` (WorldModel, latched: frames, the merged links T_{i-1,i} then the
compounded map -> F_i, points in map with covariance and observation counts),
``worldmodel/markers`` (MarkerArray, latched: 95 % ellipses of points and frames from the
eigen-decomposition of their full 2x2 covariance), ``worldmodel/pose`` (PoseWithCovarianceStamped
in map: at each stop, then between stops the last stop's pose compounded with the odometry since)
and ``worldmodel/map_to_odom`` (TransformStamped ``map_frame`` -> ``odom_frame``, latched: the
correction T_map,odom = X_i ⊕ ⊖O_i of the last stop, X_i its merged pose in map and O_i the odometry
pose there; tf2_msgs has no wheel in this environment, so no /tf).

Serves ``worldmodel/save`` / ``worldmodel/load`` (SaveMap / LoadMap): a file name inside
``map_dir`` (no path separators, no escape from the directory; refused with a message otherwise).
The file keeps the raw stops (odometry, views with their joint covariance and edge
characteristics), from which load replays the same merge, and the problem in the JSON of
docs/worldmodel.md.

Rejected with a counted diagnostic (/diagnostics): verticals in another frame than ``base_frame``
(``wrong_frame``), with non-finite head angles (``bad_head_angles``), edges with a non-finite
position or a covariance that is not finite, symmetric positive definite (``bad_edge``, the edge is
dropped), head states without pan/tilt or non-finite (``bad_head_state``), odometry with a
non-finite pose or covariance (``bad_odom``), sense goals with pans outside the head's limits or not
finite (``bad_goal``). No subscription to ``sim/*``.
"""
from __future__ import annotations

if __name__ == "__main__":               # started as a node process: a SIGINT while importing stops it
    from mobi_common.signals import note_sigint
    note_sigint()

import json
import math
import os
import re
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from mobi_common import se2

from .correspond import CorrespondSettings
from . import hierarchy as hier
from .fig11 import Fig11Settings
from .merge import MergeSettings
from .online import WorldModelCore

CHI2_2_95 = 5.991464547107979


# ---------------------------------------------------------------------------------------------
# the core (no rclpy): views from edge arrays (the stop sequence: mobi_worldmodel.online), paths, ellipses

def view_from_edges(pan: float, tilt: float, xy: np.ndarray, cov: np.ndarray, column_left: np.ndarray,
                    column_right: np.ndarray, row_top: np.ndarray, row_bottom: np.ndarray, polarity, grey_left,
                    grey_right, contrast, f: float, cy: float, baseline: float, angle_sigma: float,
                    detilt_min_tilt: float = 0.005, head_xy=(0.0, 0.0), max_range: float = 6.0,
                    correlated: bool = True) -> dict:
    """One stereo view as :func:`mobi_worldmodel.fig11.stereo_run` makes it, from published edges.

    xy (m, 2) [m] and cov (m, 2, 2) [m²] in base_link; columns (m,) [px] in the level images;
    rows (m,) [px] of the supporting run. Edges farther than ``max_range`` are left out. The joint
    covariance R (2m', 2m') of the kept edges: the stereo's blocks on the diagonal and, with
    ``correlated``, the view's common head error off it (fig11.view_covariance)::

        R_ij = σ_pan² g_i g_jᵀ + σ_tilt² k_i k_jᵀ,  g = perp(p - head_xy),  k = -Z y_row / f (cos pan, sin pan)

    with the depth Z = f B / (column_left - column_right), y_row = (row_top + row_bottom)/2 - c_y,
    and σ_tilt = hypot(angle_sigma, tilt) when the pair was not de-tilted (|tilt| < detilt_min_tilt)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    cov = np.asarray(cov, float).reshape(-1, 2, 2)
    keep = np.hypot(xy[:, 0], xy[:, 1]) <= max_range
    idx = np.nonzero(keep)[0]
    p, C = xy[idx], cov[idx]
    m = len(idx)
    R = np.zeros((2 * m, 2 * m))
    if m and correlated:
        rel = p - np.asarray(head_xy, float)
        g = np.column_stack([-rel[:, 1], rel[:, 0]]).reshape(-1)
        D = np.asarray(column_left, float)[idx] - np.asarray(column_right, float)[idx]
        Z = f * baseline / D
        y_row = 0.5 * (np.asarray(row_top, float)[idx] + np.asarray(row_bottom, float)[idx]) - cy
        kz = -Z * y_row / f
        k = (kz[:, None] * np.array([math.cos(pan), math.sin(pan)])[None, :]).reshape(-1)
        sig_tilt = math.hypot(angle_sigma, tilt) if abs(tilt) < detilt_min_tilt else angle_sigma
        R = angle_sigma ** 2 * np.outer(g, g) + sig_tilt ** 2 * np.outer(k, k)
    for a in range(m):
        R[2 * a:2 * a + 2, 2 * a:2 * a + 2] = C[a]
    pick = lambda v, dt: np.asarray(v, dt)[idx] if m else np.zeros(0, dt)   # noqa: E731
    return dict(pan=float(pan), tilt=float(tilt), xy=p, cov=C, R=0.5 * (R + R.T),
                polarity=pick(polarity, int), grey_left=pick(grey_left, float), grey_right=pick(grey_right, float),
                contrast=pick(contrast, float), truth=[None] * m)


def confined_path(map_dir: str | os.PathLike, name: str) -> Path:
    """The file ``name`` inside ``map_dir`` (``.json`` added when it has no suffix). Raises
    ValueError when the name is empty, has a path separator or NUL, is '.'/'..', or would resolve
    (symbolic links included) outside the directory."""
    if not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name or os.sep in name:
        raise ValueError(f"map name {name!r} refused: a plain file name inside the map directory is "
                         f"needed (no path separators, not '.' or '..')")
    base = Path(map_dir).expanduser().resolve()
    p = base / (name if Path(name).suffix else name + ".json")
    r = p.resolve()
    if r.parent != base:
        raise ValueError(f"map name {name!r} refused: it resolves to {r}, outside the map directory {base}")
    return r


def ellipse(cov2: np.ndarray, chi2: float = CHI2_2_95) -> Tuple[float, float, float]:
    """(semi-major, semi-minor [m], angle of the major axis [rad]) of the ``chi2`` ellipse of a
    2x2 covariance, from its eigen-decomposition C = V diag(λ) Vᵀ: semi-axes sqrt(chi2 λ)."""
    w, V = np.linalg.eigh(0.5 * (np.asarray(cov2, float) + np.asarray(cov2, float).T))
    w = np.maximum(w, 0.0)
    return math.sqrt(chi2 * w[1]), math.sqrt(chi2 * w[0]), math.atan2(V[1, 1], V[0, 1])


def map_to_odom(X, O) -> np.ndarray:
    """T_map,odom = X ⊕ ⊖O: the robot's pose X (3,) in map and O (3,) in odom at the same instant."""
    return se2.compose(np.asarray(X, float), se2.inverse(np.asarray(O, float)))


def sonar_stop_data(lines, readings, mount_radius: float):
    """A stop's sonar for the hierarchy: ``lines`` (LineSegment-like: rho, alpha, covariance[4],
    start, end, may_be_corner) and ``readings`` (SonarReading-like: bearing, range, robot_pose) in
    the stop's frame -> (list of hierarchy.ScanLine, list of hierarchy.Reading). A sensor sits on
    the ring ``mount_radius`` out along its axis."""
    out_l, out_r = [], []
    for ln in lines:
        C = np.asarray(ln.covariance, float).reshape(2, 2)
        if not (math.isfinite(ln.rho) and math.isfinite(ln.alpha) and np.all(np.isfinite(C))):
            continue
        out_l.append(hier.ScanLine(float(ln.rho), float(ln.alpha), C, np.array([ln.start.x, ln.start.y]),
                                   np.array([ln.end.x, ln.end.y]), bool(ln.may_be_corner)))
    for rd in readings:
        b, p = float(rd.bearing), rd.robot_pose
        if not (math.isfinite(b) and math.isfinite(p.x) and math.isfinite(p.y)) or math.isnan(rd.range):
            continue
        out_r.append(hier.Reading(np.array([p.x + mount_radius * math.cos(b), p.y + mount_radius * math.sin(b)]),
                                  b, float(rd.range)))
    return out_l, out_r


def plan_in_map(plan):
    """The plan's halls and doors carried into map through its start pose (map = where the robot
    was put down, the first stop): (list of hierarchy.PlanHall, list of hierarchy.PlanDoor)."""
    T = se2.inverse(np.asarray(plan.start.pose, float))
    halls = []
    for h in plan.halls.values():
        p0, p1 = (se2.compose(T, np.array([q[0], q[1], 0.0]))[:2] for q in h.axis)
        halls.append(hier.PlanHall(h.id, p0, p1, float(h.width)))
    doors = [hier.PlanDoor(d.id, d.hall, float(d.at), d.side, float(d.width)) for d in plan.doors.values()]
    return halls, doors


def hierarchy_objects(h: "hier.Hierarchy", frame: str, building: str = "") -> list:
    """The hierarchy as WorldObject messages (ids: walls, then halls, doors, the building)."""
    from mobi_interfaces.msg import WorldObject
    out = []
    for w in h.walls:
        a, b = w.ends
        out.append(WorldObject(id=w.id, kind=WorldObject.KIND_WALL, name=w.name, frame=frame,
                               geometry=[float(v) for v in (*a, *b)], values=[float(w.rho), float(w.alpha)],
                               covariance=[float(v) for v in w.cov.reshape(-1)]))
    for hl in h.halls:
        a, b = hl.ends
        out.append(WorldObject(id=hl.id, kind=WorldObject.KIND_HALL, name=hl.name, frame=frame,
                               geometry=[float(v) for v in (*a, *b)],
                               values=[float(hl.width), float(hl.direction), float(hl.offset)],
                               covariance=[float(v) for v in hl.cov.reshape(-1)], parts=[int(i) for i in hl.parts]))
    for d in h.doors:
        out.append(WorldObject(id=d.id, kind=WorldObject.KIND_DOOR, name=d.name, frame=frame,
                               geometry=[float(v) for v in (*d.centre, *d.jambs[0], *d.jambs[1], *(d.centre + d.normal))],
                               values=[float(v) for v in d.values],
                               covariance=[float(v) for v in d.values_cov.reshape(-1)],
                               state=int(d.state), parts=[int(i) for i in d.points], parent=int(d.hall)))
    top = max([o.id for o in out], default=0) + 1
    out.append(WorldObject(id=top, kind=WorldObject.KIND_BUILDING, name=building, frame=frame,
                           parts=[int(hl.id) for hl in h.halls]))
    return out


# ---------------------------------------------------------------------------------------------
# the node

from builtin_interfaces.msg import Time  # noqa: E402
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.action import ActionClient, ActionServer, CancelResponse, GoalResponse  # noqa: E402
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from mobi_common.description import load_robot  # noqa: E402
from mobi_common.tf_frames import Frame  # noqa: E402
from mobi_common.tf_pub import TFPublisher, transform_msg  # noqa: E402
from mobi_common.node_util import (odom_refused, ThreadedGoals, Diagnostics, GoalRejected, call_service, declare_settings,  # noqa: E402
                                   run_action, run_node, wait_until)
from mobi_common.participant import StampClock  # noqa: E402
from mobi_interfaces.action import RotationalScan, Sense  # noqa: E402
from mobi_interfaces.msg import FrameTransform, Gaussian2, VerticalEdgeArray, WorldModel, WorldPoint  # noqa: E402
from mobi_interfaces.srv import LoadMap, NewFrame, SaveMap  # noqa: E402

from . import topics  # noqa: E402

try:                                      # markers only where visualization_msgs is installed
    from visualization_msgs.msg import Marker, MarkerArray
except ImportError:                       # pragma: no cover - it is in this environment
    Marker = MarkerArray = None


@dataclass(frozen=True)
class WorldModelNodeSettings:
    map_frame: str = field(default="map", metadata={"description": "frame id of the map (= F_0, the first stop's base_link)"})
    odom_frame: str = field(default="odom", metadata={"description": "frame id of odometry (child of the map->odom correction)"})
    base_frame: str = field(default="base_link", metadata={"description": "frame the verticals must be in"})
    snapshot: str = field(default="", metadata={"description": "crash recovery: the map written here after every merge "
                          "(atomically) and restored from it at start when it exists ('' = off; the launcher's "
                          "{run_dir} is substituted)"})
    map_dir: str = field(default="~/.mobi/maps", metadata={"description": "directory that save/load are confined to"})
    default_pans: tuple = field(default=(0.0, 0.46, -0.46, 0.92, -0.92, 1.38, -1.38, 1.84, -1.84, 2.3, -2.3), metadata={
        "description": "head pans of a sense goal that gives none [rad]"})
    tilt: float = field(default=0.0, metadata={"description": "head tilt during the views [rad]"})
    max_range: float = field(default=6.0, metadata={"description": "edges farther than this are not used [m]"})
    view_correlation: bool = field(default=True, metadata={
        "description": "joint noise of a view from the common head pan/tilt error (off: edges independent)"})
    settle_tolerance: float = field(default=0.01, metadata={"description": "head state within this of the target [rad]"})
    settle_velocity: float = field(default=0.01, metadata={"description": "head slower than this [rad/s]"})
    settle_count: int = field(default=2, metadata={"description": "consecutive settled head states needed"})
    settle_timeout: float = field(default=30.0, metadata={"description": "give up a view when the head has not settled [s, wall]"})
    capture_timeout: float = field(default=30.0, metadata={"description": "wait for stereo/capture and its verticals [s, wall]"})
    capture_attempts: int = field(default=3, metadata={"description": "captures tried per view whose pair is off the commanded pan; pairs from before the head settled are retaken without counting, within capture_timeout x capture_attempts [s, wall]"})
    service_timeout: float = field(default=30.0, metadata={"description": "wait for base/new_frame [s, wall]"})
    service_resend: float = field(default=2.0, metadata={
        "description": "send base/new_frame again while unanswered, every this many s (the base answers a resend of the same request_id again without a new frame; 0: never) [s, wall]"})
    scan_timeout: float = field(default=600.0, metadata={"description": "wait for a sonar rotational scan [s, wall]"})
    publish_tf: bool = field(default=True, metadata={"description": "publish map->odom on /tf with every worldmodel/pose (same stamp; docs/tf.md)"})
    pose_rate: float = field(default=10.0, metadata={"description": "worldmodel/pose between stops, at most [Hz, odom stamps] (0: at stops only)"})
    planar_variance: float = field(default=1e-6, metadata={"description": "variance of z, roll, pitch in the 6x6 pose covariance"})
    coarse_gate_scale: float = field(default=25.0, metadata={
        "description": "correspondence pass 1: motion covariance inflation (<= 1: one pass); 25 = 5 sigma: a scan's turn in place slips more than the odometry model says"})
    robot_description: str = field(default="", metadata={"description": "robot.yaml path ('' = the shipped one)"})
    scan_steps: int = field(default=6, metadata={
        "description": "steps of the sense's sonar rotational scan (6 x 5 deg: every bearing, the 12 sensors being 30 deg apart)"})
    scan_alternate: bool = field(default=True, metadata={
        "description": "turn the other way at every other scan (the robot's heading swings back, no leg has to turn it)"})
    plan: str = field(default="", metadata={
        "description": "a-priori plan file (mobi_plan/1) naming the halls and doors found ('' = unnamed)"})

    def __post_init__(self):
        for n in ("map_frame", "odom_frame", "base_frame", "map_dir"):
            if not getattr(self, n):
                raise ValueError(f"{n} must not be empty")
        if not all(math.isfinite(p) for p in self.default_pans):
            raise ValueError("default_pans must be finite")
        for n in ("max_range", "settle_tolerance", "settle_velocity", "settle_timeout", "capture_timeout",
                  "service_timeout", "scan_timeout"):
            if not getattr(self, n) > 0:
                raise ValueError(f"{n} must be > 0")
        if self.scan_steps < 1:
            raise ValueError("scan_steps must be >= 1")
        if self.settle_count < 1 or self.capture_attempts < 1 or self.pose_rate < 0 or self.planar_variance < 0:
            raise ValueError("settle_count, capture_attempts >= 1; pose_rate, planar_variance >= 0")


class SenseFailed(RuntimeError):
    pass


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _time(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def _yaw_quat(yaw: float):
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def _frame_transform(parent: str, child: str, T, C) -> FrameTransform:
    return FrameTransform(parent=parent, child=child, x=float(T[0]), y=float(T[1]), theta=float(se2.wrap(T[2])),
                          covariance=[float(v) for v in np.asarray(C, float).reshape(-1)])


#: a sense goal with more pans would hold the world model (each view settles the head and captures a pair)
MAX_SENSE_PANS = 64


class WorldModelNode(Node):
    def __init__(self, **kwargs):
        super().__init__("worldmodel", **kwargs)
        self.s = declare_settings(self, WorldModelNodeSettings)
        merge = declare_settings(self, MergeSettings, prefix="merge.")
        corr = declare_settings(self, CorrespondSettings, prefix="correspond.")
        self.core_settings = Fig11Settings(max_range=self.s.max_range, coarse_gate_scale=self.s.coarse_gate_scale,
                                           merge=merge, correspond=corr)
        robot = load_robot(self.s.robot_description or None)
        c, pt = robot["cameras"], robot["pan_tilt"]
        self.f, self.cy = float(c["focal_length"]), (int(c["height"]) - 1) / 2.0
        self.baseline = float(c["baseline"])
        self.angle_sigma = float(pt.get("angle_sigma", 0.0))
        self.pan_limits = tuple(float(v) for v in pt["pan_limits"])
        self.diag = Diagnostics(self, title="worldmodel inputs")
        self._cond = threading.Condition()
        self._busy = threading.Lock()
        self._states: list = []               # (stamp ns, pan, tilt, |velocity| max)
        self._verticals: list = []            # (arrival index, stamp ns, pan, tilt, arrays dict)
        self._n_verticals = 0
        self._odom = None                     # (stamp ns, pose (3,), cov (3, 3))
        self._last_pose_ns = None
        self.core = WorldModelCore(self.core_settings)
        self.names: List[str] = []
        self.odom_at: List[Optional[list]] = []   # odometry pose (3,) and cov at each stop (or None)
        self.sonar: Dict[str, object] = {}    # frame name -> SonarFeatures of its scan
        self.sonar_data: Dict[str, tuple] = {}  # frame name -> (ScanLines, Readings) for the hierarchy
        self.mount_radius = float(robot["sonar"]["mount_radius"])
        self.hier_settings = declare_settings(self, hier.HierarchySettings, prefix="hierarchy.")
        self.hierarchy = hier.Hierarchy([], [], [])
        self.plan_halls, self.plan_doors, self.building = [], [], ""
        if self.s.plan:
            from mobi_planner.plan import load_plan      # the a-priori plan: names only, never geometry to trust
            plan = load_plan(self.s.plan)            # an unreadable plan stops the node, naming the file and key
            self.plan_halls, self.plan_doors = plan_in_map(plan)
            self.building = plan.building.id
        self.T_map_odom = None
        self._stop_pose = None
        g_in = MutuallyExclusiveCallbackGroup()
        g = ReentrantCallbackGroup()
        self.pose_pub = self.create_publisher(PoseWithCovarianceStamped, topics.POSE, topics.POSE_QOS)
        self.map_pub = self.create_publisher(WorldModel, topics.MAP, topics.MAP_QOS)
        self.m2o_pub = self.create_publisher(TransformStamped, topics.MAP_TO_ODOM, topics.MAP_TO_ODOM_QOS)
        # the base's answer to each base/new_frame call as taken, for the bag (docs/replay.md)
        self.new_frame_pub = self.create_publisher(FrameTransform, "worldmodel/new_frame", topics.COMMAND_QOS)
        self.tf = TFPublisher(self) if self.s.publish_tf else None
        self.marker_pub = (self.create_publisher(MarkerArray, topics.MARKERS, topics.MARKERS_QOS)
                           if MarkerArray is not None else None)
        # on sim time the clock is the newest odometry's or head state's stamp, not /clock (a turn per message)
        self._stamp_clock = StampClock(self)
        self.cmd_pub = self.create_publisher(JointState, topics.PAN_TILT_COMMAND, topics.COMMAND_QOS)
        self.create_subscription(JointState, topics.PAN_TILT_STATE, self._on_state, topics.STATE_QOS, callback_group=g_in)
        self.create_subscription(VerticalEdgeArray, topics.VERTICALS, self._on_verticals, topics.VERTICALS_QOS,
                                 callback_group=g_in)
        self.create_subscription(Odometry, topics.ODOM, self._on_odom, topics.ODOM_QOS, callback_group=g_in)
        self.new_frame = self.create_client(NewFrame, topics.NEW_FRAME, callback_group=g)
        # ids of our base/new_frame calls: a random start, so a restarted world model never sends the
        # id of the last call the base answered for its predecessor
        self._request_id = int.from_bytes(os.urandom(6), "big") << 8
        self.capture = self.create_client(Trigger, topics.CAPTURE, callback_group=g)
        self.scan = ActionClient(self, RotationalScan, topics.ROTATIONAL_SCAN, callback_group=g)
        # a sense runs in a worker thread (its waits block); the node spins in one thread (rclpy's
        # multi-threaded executor costs about 40 % more CPU per callback here)
        self._goals = ThreadedGoals(self, self._execute_blocking, name="sense")
        self._server = ActionServer(self, Sense, topics.SENSE, self._goals.deliver, goal_callback=self._on_goal,
                                    handle_accepted_callback=self._goals.accepted,
                                    cancel_callback=lambda _: CancelResponse.ACCEPT, callback_group=g)
        self.create_service(SaveMap, topics.SAVE, self._on_save, callback_group=g)
        self.create_service(LoadMap, topics.LOAD, self._on_load, callback_group=g)
        self.diag.set_value("frames", 0)
        self._restore_snapshot()

    # ------------------------------------------------------------------ inputs
    def _on_state(self, msg: JointState) -> None:
        names = list(msg.name)
        if "pan" not in names or "tilt" not in names or len(msg.position) != len(names):
            self.diag.reject("bad_head_state", f"names {names}, {len(msg.position)} positions")
            return
        a, b = names.index("pan"), names.index("tilt")
        pan, tilt = float(msg.position[a]), float(msg.position[b])
        vel = list(msg.velocity)
        v = max(abs(float(vel[a])), abs(float(vel[b]))) if len(vel) == len(names) else 0.0
        if not (math.isfinite(pan) and math.isfinite(tilt) and math.isfinite(v)):
            self.diag.reject("bad_head_state", "non-finite angle or velocity")
            return
        self._stamp_clock.advance(msg.header.stamp)
        with self._cond:
            self._states.append((_ns(msg.header.stamp), pan, tilt, v))
            del self._states[:-200]
            self._cond.notify_all()

    def _on_verticals(self, msg: VerticalEdgeArray) -> None:
        if msg.header.frame_id != self.s.base_frame:
            self.diag.reject("wrong_frame", f"stereo/verticals in {msg.header.frame_id!r}, not {self.s.base_frame!r}")
            return
        if not (math.isfinite(msg.pan) and math.isfinite(msg.tilt)):
            self.diag.reject("bad_head_angles", f"stereo/verticals pan {msg.pan}, tilt {msg.tilt}")
            return
        rows = []
        bad = 0
        for e in msg.edges:
            C = np.asarray(e.covariance, float).reshape(2, 2)
            vals = [e.x, e.y, e.column_left, e.column_right, e.row_top, e.row_bottom, e.contrast, e.grey_left, e.grey_right]
            ok = (all(math.isfinite(v) for v in vals) and np.all(np.isfinite(C)) and abs(C[0, 1] - C[1, 0]) <= 1e-9 * (abs(C[0, 0]) + abs(C[1, 1]) + 1e-30)
                  and C[0, 0] > 0 and np.linalg.det(C) > 0 and e.column_left > e.column_right)
            if not ok:
                bad += 1
                continue
            rows.append(e)
        if bad:
            self.diag.reject("bad_edge", f"{bad} of {len(msg.edges)} edges with a non-finite value, a covariance "
                                         f"not symmetric positive definite or no positive disparity", count=bad)
        arr = {"xy": np.array([[e.x, e.y] for e in rows]).reshape(-1, 2),
               "cov": np.array([e.covariance for e in rows], float).reshape(-1, 2, 2),
               "column_left": np.array([e.column_left for e in rows]), "column_right": np.array([e.column_right for e in rows]),
               "row_top": np.array([e.row_top for e in rows]), "row_bottom": np.array([e.row_bottom for e in rows]),
               "polarity": np.array([e.polarity for e in rows], int), "grey_left": np.array([e.grey_left for e in rows]),
               "grey_right": np.array([e.grey_right for e in rows]), "contrast": np.array([e.contrast for e in rows])}
        with self._cond:
            self._n_verticals += 1
            self._verticals.append((self._n_verticals, _ns(msg.header.stamp), float(msg.pan), float(msg.tilt), arr))
            del self._verticals[:-50]
            self._cond.notify_all()

    def _on_odom(self, msg: Odometry) -> None:
        if odom_refused(self.diag, msg, self.s.odom_frame):
            return
        p = msg.pose.pose
        yaw = 2.0 * math.atan2(p.orientation.z, p.orientation.w)
        pose = np.array([p.position.x, p.position.y, se2.wrap(yaw)])
        c6 = np.asarray(msg.pose.covariance, float).reshape(6, 6)
        cov = c6[np.ix_([0, 1, 5], [0, 1, 5])]
        if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(cov))):
            self.diag.reject("bad_odom", "odom with a non-finite pose or covariance")
            return
        t = _ns(msg.header.stamp)
        self._stamp_clock.advance(msg.header.stamp)
        with self._cond:
            self._odom = (t, pose, cov)
            self._cond.notify_all()
            due = (self.s.pose_rate > 0 and self.T_map_odom is not None and self._stop_pose is not None
                   and self._stop_pose[2] is not None
                   and (self._last_pose_ns is None or t - self._last_pose_ns >= 1e9 / self.s.pose_rate or t < self._last_pose_ns))
            if due:
                self._last_pose_ns = t
        if due:
            self._publish_pose_between(t, pose, cov)

    def _wait(self, pred, timeout: float, what: str):
        return wait_until(self._cond, pred, timeout, what, SenseFailed)

    def _call(self, client, request, timeout: float, what: str, resend: float = 0.0):
        t0 = time.monotonic()
        if not client.wait_for_service(timeout_sec=timeout):
            raise SenseFailed(f"{what}: service {client.srv_name} not available")
        try:
            return call_service(client, request, max(0.1, timeout - (time.monotonic() - t0)), resend)
        except Exception as e:                 # no answer in time, or the call's own failure
            raise SenseFailed(f"{what}: {e}") from None

    # ------------------------------------------------------------------ sense
    def _on_goal(self, goal) -> GoalResponse:
        if self._busy.locked():
            self.get_logger().warning("sense refused: one is running")
            return GoalResponse.REJECT
        lo, hi = self.pan_limits
        bad = [p for p in goal.pan_angles if not (math.isfinite(p) and lo <= p <= hi)]
        if bad:
            self.diag.reject("bad_goal", f"sense pans {bad[:8]} not finite or outside the head's limits [{lo:.3f}, {hi:.3f}]")
            return GoalResponse.REJECT
        if len(goal.pan_angles) > MAX_SENSE_PANS:
            self.diag.reject("bad_goal", f"sense with {len(goal.pan_angles)} pans, at most {MAX_SENSE_PANS}")
            return GoalResponse.REJECT
        name = goal.frame_name
        if name and (name in self.names or name == self.s.map_frame or len(name) > 256):
            self.diag.reject("bad_goal", f"sense frame name {name[:80]!r} is already in the map, the map frame or "
                                         f"longer than 256 characters")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _view(self, pan: float) -> dict:
        """Point the head at ``pan``, wait until it has settled, capture a pair; the view (dict)."""
        tilt = float(self.s.tilt)
        deadline = time.monotonic() + self.s.settle_timeout
        while self.cmd_pub.get_subscription_count() == 0:      # a command before discovery would be lost
            if time.monotonic() > deadline:
                raise SenseFailed(f"nobody subscribes {topics.PAN_TILT_COMMAND}")
            time.sleep(0.05)
        t_cmd = self.get_clock().now().nanoseconds
        cmd = JointState(name=["pan", "tilt"], position=[float(pan), tilt])
        self.cmd_pub.publish(cmd)
        tol, vtol, need = self.s.settle_tolerance, self.s.settle_velocity, self.s.settle_count
        with self._cond:
            del self._states[:]             # only states that arrive after the command count

        def settled():
            run, t_first = 0, None
            for t, p, q, v in self._states:
                if t >= t_cmd and abs(p - pan) <= tol and abs(q - tilt) <= tol and v <= vtol:
                    run += 1
                    t_first = t if run == 1 else t_first
                    if run >= need:
                        return (t_first,)
                else:
                    run = 0
            return None
        while True:                         # the command again every second (idempotent) until settled
            try:
                t_settled = self._wait(settled, min(1.0, max(deadline - time.monotonic(), 0.01)), "")[0]
                break
            except SenseFailed:
                if time.monotonic() >= deadline:
                    raise SenseFailed(f"timed out after {self.s.settle_timeout:g} s waiting for the head to settle "
                                      f"at pan {pan:.3f}") from None
                self.cmd_pub.publish(cmd)
        # a pair from before the head settled (a backlog of queued images on a loaded machine) is
        # retaken without counting as an attempt, until the attempts' wall-clock budget is spent
        attempt, stale, failed = 0, 0, 0
        budget = time.monotonic() + self.s.capture_timeout * self.s.capture_attempts
        while attempt < self.s.capture_attempts and time.monotonic() < budget:
            with self._cond:
                seen = self._n_verticals
            try:
                resp = self._call(self.capture, Trigger.Request(), self.s.capture_timeout, "stereo/capture")
            except SenseFailed as e:         # the stereo node died with the request (restarted: ask it again)
                attempt += 1
                failed += 1
                self.get_logger().warning(f"capture {attempt} at pan {pan:.3f}: {e}")
                continue
            if not resp.success:             # e.g. the pair's head state was lost (best effort): take the next
                attempt += 1
                failed += 1
                self.get_logger().warning(f"capture {attempt} at pan {pan:.3f}: stereo/capture: {resp.message}")
                continue
            m = re.search(r"stamp (\d+)\.(\d{9})", resp.message)
            want = int(m.group(1)) * 1_000_000_000 + int(m.group(2)) if m else None

            def mine():
                for k, t, p, q, arr in self._verticals:
                    if (want is not None and t == want) or (want is None and k > seen):
                        return (t, p, q, arr)
                return None
            t, p, q, arr = self._wait(mine, self.s.capture_timeout, "the captured pair's stereo/verticals")
            if t >= t_settled and abs(p - pan) <= tol:
                return view_from_edges(p, q, arr["xy"], arr["cov"], arr["column_left"], arr["column_right"],
                                       arr["row_top"], arr["row_bottom"], arr["polarity"], arr["grey_left"],
                                       arr["grey_right"], arr["contrast"], self.f, self.cy, self.baseline,
                                       self.angle_sigma, max_range=self.s.max_range,
                                       correlated=self.s.view_correlation)
            if t < t_settled:
                stale += 1
                self.get_logger().warning(f"capture at pan {pan:.3f}: pair stamped {t} from before the head settled "
                                          f"({t_settled}): a queued one; again")
            else:
                attempt += 1
                self.get_logger().warning(f"capture {attempt} at pan {pan:.3f}: pair stamped {t} with pan {p:.3f} "
                                          f"off the commanded {pan:.3f}; again")
        raise SenseFailed(f"no pair at pan {pan:.3f} after the head settled: {attempt - failed} captures off the pan, "
                          f"{failed} failed, {stale} from before it settled, "
                          f"in {self.s.capture_timeout * self.s.capture_attempts:g} s")

    def _execute_blocking(self, handle):
        g = handle.request
        result = Sense.Result()
        with self._busy:
            i = self.core.n_frames
            name = g.frame_name or f"F_{i}"
            pans = list(g.pan_angles) if len(g.pan_angles) else list(self.s.default_pans)
            steps = 2 + (len(pans) if g.use_stereo else 0) + (1 if g.use_sonar else 0)
            done = [0]

            def fb(stage):
                handle.publish_feedback(Sense.Feedback(stage=stage, progress=done[0] / steps))
                done[0] += 1
            try:
                fb("new_frame")
                self._request_id += 1
                r = self._call(self.new_frame, NewFrame.Request(name=name, request_id=self._request_id),
                               self.s.service_timeout, "base/new_frame", resend=self.s.service_resend)
                if not r.success:
                    raise SenseFailed(f"base/new_frame: {r.message}")
                self.new_frame_pub.publish(r.transform)
                T = np.array([r.transform.x, r.transform.y, r.transform.theta])
                C = np.asarray(r.transform.covariance, float).reshape(3, 3)
                if i > 0 and r.transform.parent != self.names[-1]:
                    # the base issued a frame this model never kept (it died mid-sense and was restored
                    # from its snapshot): the motion since our last frame from the odometry we recorded
                    T, C = self._motion_since_last_frame(r.transform.parent)
                if i > 0 and not (np.all(np.isfinite(T)) and np.all(np.isfinite(C)) and np.all(np.linalg.eigvalsh(0.5 * (C + C.T)) > 0)):
                    raise SenseFailed(f"base/new_frame gave a transform {T} with a covariance not positive definite")
                with self._cond:
                    odo = None if self._odom is None else (self._odom[1].copy(), self._odom[2].copy())
                views = []
                if g.use_stereo:
                    for k, pan in enumerate(pans):
                        if handle.is_cancel_requested:
                            handle.canceled()
                            result.message = "canceled (no frame added)"
                            return result
                        fb(f"view {k + 1}/{len(pans)} at pan {pan:.3f}")
                        views.append(self._view(float(pan)))
                feats = scan = None
                if g.use_sonar:
                    fb("sonar scan")
                    scan = self._sonar_scan(name)
                    feats = scan.features
                fb("merge")
                info = self.core.add_stop(None if i == 0 else T, None if i == 0 else C, views)
            except SenseFailed as e:
                self.get_logger().error(f"sense {name}: {e}")
                handle.abort()
                result.success, result.message = False, str(e)
                return result
            self.names.append(name)
            self.odom_at.append(None if odo is None else [odo[0].tolist(), odo[1].tolist()])
            if feats is not None:
                self.sonar[name] = feats
                self.sonar_data[name] = sonar_stop_data(feats.lines, scan.scan.readings, self.mount_radius)
            self._publish_all()
            self._write_snapshot()
        parent = self.names[-2] if i > 0 else self.s.map_frame
        result.success = True
        result.frame = name
        result.prior = _frame_transform(parent, name, *info["prior"])
        result.posterior = _frame_transform(parent, name, *info["posterior"])
        result.points_new, result.points_merged = int(info["points_new"]), int(info["points_merged"])
        c = info["counts"]
        result.message = (f"{name}: {c['views']} views, {c['edges']} edges: {c['matched']} matched, {c['new']} new, "
                          f"{c['rejected']} rejected; {info['points_merged']} points merged, {info['points_new']} new"
                          + (f"; sonar: {len(feats.lines)} lines, {len(feats.corners)} corners" if feats else "")
                          + f"; map: {len(self.hierarchy.walls)} walls, {len(self.hierarchy.halls)} halls, "
                            f"{len(self.hierarchy.doors)} doors")
        self.get_logger().info(f"sense {result.message}")
        handle.succeed()
        return result

    def _sonar_scan(self, name: str):
        if not self.scan.wait_for_server(timeout_sec=self.s.service_timeout):
            raise SenseFailed("sonar/rotational_scan is not available")
        try:
            step = math.radians(5.0) * (-1.0 if self.s.scan_alternate and len(self.sonar) % 2 else 1.0)
            res = run_action(self.scan, RotationalScan.Goal(frame_id=name, steps=self.s.scan_steps, step_angle=step),
                             self.s.scan_timeout)
        except TimeoutError:
            raise SenseFailed(f"sonar/rotational_scan: no result within {self.s.scan_timeout:g} s") from None
        except GoalRejected:
            raise SenseFailed("sonar/rotational_scan rejected the goal") from None
        if not res.success:
            raise SenseFailed(f"sonar/rotational_scan: {res.message}")
        return res

    # ------------------------------------------------------------------ outputs
    def _publish_all(self) -> None:
        est = self.core.estimate()
        now = self.get_clock().now().to_msg()
        n = self.core.n_frames
        X, CX = est.poses[-1], est.pose_covs[-1]
        odo = self.odom_at[-1]
        T_mo = None if odo is None else map_to_odom(X, odo[0])
        with self._cond:                 # one update: _on_odom (the executor's thread) reads them together
            # the stop's merged pose with the odometry it was taken at: the sense appends the new
            # frame's odometry to odom_at before this update, so the pose between stops reads it
            # from here, never from odom_at (a pose of the old stop composed with the new stop's
            # odometry was off by the whole leg, seen once: 1.2 m)
            self._stop_pose = (X.copy(), CX.copy(), None if odo is None else
                               (np.asarray(odo[0], float).copy(), np.asarray(odo[1], float).copy()))
            self.T_map_odom = T_mo
            latest = self._odom
        stamp = now if latest is None else _time(latest[0])
        if odo is not None:
            tf = TransformStamped()
            tf.header.stamp, tf.header.frame_id, tf.child_frame_id = stamp, self.s.map_frame, self.s.odom_frame
            tf.transform.translation.x, tf.transform.translation.y = float(T_mo[0]), float(T_mo[1])
            q = _yaw_quat(float(T_mo[2]))
            tf.transform.rotation.x, tf.transform.rotation.y, tf.transform.rotation.z, tf.transform.rotation.w = q
            self.m2o_pub.publish(tf)
            if self.tf is not None:
                self.tf.send([tf])
        if odo is not None and latest is not None:
            # the pose at the latest odometry's stamp: the stop's merged pose and the motion since it
            # (a scan turns the base after the stop's frame was taken)
            self._publish_pose_between(*latest)
        else:
            self.pose_pub.publish(self._pose_msg(stamp, X, CX))
        wm = WorldModel()
        wm.header.stamp, wm.header.frame_id = now, self.s.map_frame
        wm.frames = list(self.names)
        for k in range(1, n):
            wm.transforms.append(_frame_transform(self.names[k - 1], self.names[k], est.links[k - 1], est.link_covs[k - 1]))
        for k in range(n):
            wm.transforms.append(_frame_transform(self.s.map_frame, self.names[k], est.poses[k], est.pose_covs[k]))
        stats = self.core.point_stats()
        for t, (p, Cp) in sorted(est.points.items()):
            nobs, _, last = stats[t]
            wm.points.append(WorldPoint(id=int(t), frame=self.s.map_frame, source=WorldPoint.SOURCE_STEREO,
                                        position=Gaussian2(x=float(p[0]), y=float(p[1]),
                                                           covariance=[float(v) for v in np.asarray(Cp).reshape(-1)]),
                                        observations=int(nobs), contrast=float(last.contrast), polarity=int(last.polarity)))
        self.hierarchy = self._build_hierarchy(est)
        wm.objects = hierarchy_objects(self.hierarchy, self.s.map_frame, self.building)
        self.map_pub.publish(wm)
        if self.marker_pub is not None:
            self.marker_pub.publish(self._markers(est, stats, now))
        merged = sum(1 for t in est.points if stats[t][1] > 1)
        self.diag.set_value("frames", n)
        self.diag.set_value("points", len(est.points))
        self.diag.set_value("points_merged", merged)
        self.diag.set_value("walls", len(self.hierarchy.walls))
        self.diag.set_value("halls", len(self.hierarchy.halls))
        self.diag.set_value("doors", len(self.hierarchy.doors))

    def _build_hierarchy(self, est) -> "hier.Hierarchy":
        """Walls, halls and doors from every stop's sonar at its merged pose and the map's points."""
        stops = []
        for k, name in enumerate(self.names):
            if name in self.sonar_data:
                lines, readings = self.sonar_data[name]
                stops.append(hier.Stop(pose=est.poses[k], cov=est.pose_covs[k], lines=lines, readings=readings))
        points = {int(t): (np.asarray(p), np.asarray(C)) for t, (p, C) in est.points.items()}
        return hier.build(stops, points, self.hier_settings, self.plan_halls, self.plan_doors, self.building)

    def _pose_msg(self, stamp, X, C) -> PoseWithCovarianceStamped:
        m = PoseWithCovarianceStamped()
        m.header.stamp, m.header.frame_id = stamp, self.s.map_frame
        m.pose.pose.position.x, m.pose.pose.position.y = float(X[0]), float(X[1])
        o = m.pose.pose.orientation
        o.x, o.y, o.z, o.w = _yaw_quat(float(X[2]))
        c6 = np.zeros((6, 6))
        idx = [0, 1, 5]
        c6[np.ix_(idx, idx)] = C
        for k in (2, 3, 4):
            c6[k, k] = self.s.planar_variance
        m.pose.covariance = [float(v) for v in c6.reshape(-1)]
        return m

    def _pose_between(self, pose, cov):
        """Pose in map between stops (X, C) and the map->odom T it agrees with: the last stop's
        merged pose ⊕ the odometry motion since it; None before the first stop with odometry."""
        with self._cond:               # the stop's pose, its odometry and map->odom: one update's
            if self.T_map_odom is None or self._stop_pose is None or self._stop_pose[2] is None:
                return None
            est_pose, est_cov, (O_i, C_i) = self._stop_pose
            T = np.array(self.T_map_odom)
        rel = se2.compose(se2.inverse(O_i), pose)
        Crel = se2.relative_cov(O_i, C_i, cov)
        X, C = se2.compose_cov(est_pose, est_cov, rel, Crel)
        return X, C, T

    def _publish_pose_between(self, t: int, pose, cov) -> None:
        got = self._pose_between(pose, cov)
        if got is None:
            return
        X, C, T = got
        self.pose_pub.publish(self._pose_msg(_time(t), X, C))
        if self.tf is not None:        # map->odom again at this stamp: tf2 lookups at t find it
            self.tf.send([transform_msg(_time(t), Frame(self.s.map_frame, self.s.odom_frame,
                                                        (float(T[0]), float(T[1]), 0.0), _yaw_quat(float(T[2]))))])

    def _markers(self, est, stats, stamp):
        arr = MarkerArray()
        arr.markers.append(Marker(action=Marker.DELETEALL))
        mid = 0

        def ell(ns, xy, cov2, rgba, z=0.01):
            nonlocal mid
            a, b, ang = ellipse(cov2)
            mk = Marker(ns=ns, id=mid, type=Marker.CYLINDER, action=Marker.ADD)
            mid += 1
            mk.header.frame_id, mk.header.stamp = self.s.map_frame, stamp
            mk.pose.position.x, mk.pose.position.y = float(xy[0]), float(xy[1])
            o = mk.pose.orientation
            o.x, o.y, o.z, o.w = _yaw_quat(ang)
            mk.scale.x, mk.scale.y, mk.scale.z = max(2 * a, 1e-4), max(2 * b, 1e-4), z
            mk.color.r, mk.color.g, mk.color.b, mk.color.a = rgba
            arr.markers.append(mk)
        for t, (p, Cp) in sorted(est.points.items()):
            merged = stats[t][1] > 1
            ell("points_merged" if merged else "points_once", p, Cp, (0.1, 0.7, 0.1, 0.8) if merged else (0.9, 0.5, 0.1, 0.6))
        for k in range(len(est.poses)):
            ell("frames", est.poses[k][:2], est.pose_covs[k][:2, :2], (0.2, 0.3, 0.9, 0.6), z=0.02)
            mk = Marker(ns="frame_axes", id=mid, type=Marker.ARROW, action=Marker.ADD)
            mid += 1
            mk.header.frame_id, mk.header.stamp = self.s.map_frame, stamp
            mk.pose.position.x, mk.pose.position.y = float(est.poses[k][0]), float(est.poses[k][1])
            o = mk.pose.orientation
            o.x, o.y, o.z, o.w = _yaw_quat(float(est.poses[k][2]))
            mk.scale.x, mk.scale.y, mk.scale.z = 0.3, 0.03, 0.03
            mk.color.r, mk.color.g, mk.color.b, mk.color.a = 0.2, 0.3, 0.9, 1.0
            arr.markers.append(mk)
        from geometry_msgs.msg import Point

        def strip(ns, pts, rgba, width):
            nonlocal mid
            mk = Marker(ns=ns, id=mid, type=Marker.LINE_STRIP, action=Marker.ADD)
            mid += 1
            mk.header.frame_id, mk.header.stamp = self.s.map_frame, stamp
            mk.pose.orientation.w = 1.0
            mk.points = [Point(x=float(p[0]), y=float(p[1]), z=0.02) for p in pts]
            mk.scale.x = width
            mk.color.r, mk.color.g, mk.color.b, mk.color.a = rgba
            arr.markers.append(mk)

        def label(ns, xy, text):
            nonlocal mid
            mk = Marker(ns=ns, id=mid, type=Marker.TEXT_VIEW_FACING, action=Marker.ADD, text=text)
            mid += 1
            mk.header.frame_id, mk.header.stamp = self.s.map_frame, stamp
            mk.pose.position.x, mk.pose.position.y, mk.pose.position.z = float(xy[0]), float(xy[1]), 0.5
            mk.pose.orientation.w = 1.0
            mk.scale.z = 0.2
            mk.color.r = mk.color.g = mk.color.b = mk.color.a = 1.0
            arr.markers.append(mk)
        h = self.hierarchy
        for w in h.walls:
            strip("walls", w.ends, (0.8, 0.8, 0.8, 1.0), 0.04)
        for hl in h.halls:                         # the centreline and the two edges of the free space
            ax = hl.axis
            nrm = np.array([-ax[1], ax[0]]) * 0.5 * hl.width
            a, b = hl.ends
            strip("halls", [a, b], (0.3, 0.6, 1.0, 0.6), 0.02)
            strip("halls", [a + nrm, b + nrm, b - nrm, a - nrm, a + nrm], (0.3, 0.6, 1.0, 0.3), 0.01)
            if hl.name:
                label("hall_names", 0.5 * (a + b), hl.name)
        colours = {hier.OPEN: (0.1, 0.9, 0.1, 0.9), hier.CLOSED: (0.9, 0.1, 0.1, 0.9), hier.UNKNOWN: (0.9, 0.9, 0.1, 0.9)}
        for d in h.doors:
            strip("doors", d.jambs, colours[d.state], 0.06)
            ell("door_centres", d.centre, d.cov, colours[d.state], z=0.03)
            label("door_names", d.centre, f"{d.name or 'door'} ({hier.STATE_NAMES[d.state]})")
        return arr

    # ------------------------------------------------------------------ crash recovery
    def _snapshot_data(self) -> dict:
        data = self.core.to_json(self.names, self.odom_at)
        data["run_id"] = os.environ.get("MOBI_RUN_ID", "")
        data["sonar_stops"] = {
            name: {"lines": [[ln.rho, ln.alpha, np.asarray(ln.cov).tolist(), np.asarray(ln.p0).tolist(),
                              np.asarray(ln.p1).tolist(), bool(ln.may_be_corner)] for ln in lines],
                   "readings": [[np.asarray(rd.origin).tolist(), rd.bearing, rd.range] for rd in readings]}
            for name, (lines, readings) in self.sonar_data.items()}
        return data

    def _write_snapshot(self) -> None:
        """The whole map after a merge: written to a temporary file, flushed, then renamed over the
        snapshot (a kill -9 at any moment leaves the old snapshot or the new one, never half)."""
        if not self.s.snapshot:
            return
        path = Path(self.s.snapshot).expanduser()
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + ".tmp")
            with open(tmp, "w") as f:
                json.dump(self._snapshot_data(), f)
                f.flush()
                os.fsync(f.fileno())
            tmp.replace(path)
            self.diag.set_value("snapshot_frames", len(self.names))
        except OSError as e:
            self.get_logger().error(f"snapshot {path}: cannot write: {e.strerror or e}")

    def _restore_snapshot(self) -> None:
        path = Path(self.s.snapshot).expanduser()
        if not self.s.snapshot or not path.exists():
            return
        try:
            d = json.loads(path.read_text())
            if d.get("run_id", "") != os.environ.get("MOBI_RUN_ID", ""):
                self.get_logger().warning(f"snapshot {path} is from another launch (run id {d.get('run_id')!r}): "
                                          f"not restored; starting an empty map")
                return
            core, names, odo = WorldModelCore.from_json(d, self.core_settings)
            sonar = {}
            for name, st in (d.get("sonar_stops") or {}).items():
                lines = [hier.ScanLine(float(r), float(a), np.asarray(c, float), np.asarray(p0, float),
                                       np.asarray(p1, float), bool(mc)) for r, a, c, p0, p1, mc in st["lines"]]
                readings = [hier.Reading(np.asarray(o, float), float(b), float(rg)) for o, b, rg in st["readings"]]
                sonar[name] = (lines, readings)
        except (OSError, ValueError, KeyError, TypeError) as e:
            # a snapshot that cannot be used is reported and kept aside, never half-applied
            self.get_logger().error(f"snapshot {path}: cannot restore ({e}); starting an empty map")
            self.diag.reject("bad_snapshot", f"{path}: {e}")
            return
        self.core, self.names, self.odom_at, self.sonar_data = core, names, odo, sonar
        self.diag.set_value("restored_frames", len(names))
        self.get_logger().info(f"restored {len(names)} frames and {len(core.prob.tracks())} points from {path}")
        if core.n_frames:
            self._publish_all()

    def _motion_since_last_frame(self, base_parent: str):
        """T, C from our last frame to now from odometry (our record of the odometry at that frame)."""
        with self._cond:
            now = None if self._odom is None else (self._odom[1].copy(), self._odom[2].copy())
        last = self.odom_at[-1] if self.odom_at else None
        if now is None or last is None:
            raise SenseFailed(f"base/new_frame links {base_parent}, not our last frame {self.names[-1]}, and "
                              f"no odometry to bridge the gap")
        O_i, C_i = np.asarray(last[0], float), np.asarray(last[1], float)
        T = se2.compose(se2.inverse(O_i), now[0])
        C = se2.relative_cov(O_i, C_i, now[1]) + np.diag([1e-8, 1e-8, 1e-10])
        self.get_logger().warning(f"base/new_frame links {base_parent}, not our last frame {self.names[-1]} "
                                  f"(a frame lost in a restart): the motion from odometry instead")
        self.diag.set_value("frames_bridged_by_odometry", int(self.diag.values.get("frames_bridged_by_odometry", 0)) + 1)
        return T, C

    # ------------------------------------------------------------------ files
    def _on_save(self, request, response):
        try:
            path = confined_path(self.s.map_dir, request.name)
        except ValueError as e:
            self.diag.reject("bad_map_name", str(e))
            response.success, response.message = False, str(e)
            return response
        with self._busy:
            data = self.core.to_json(self.names, self.odom_at)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text(json.dumps(data))
            tmp.replace(path)
        except OSError as e:
            response.success, response.message = False, f"cannot write {path}: {e.strerror or e}"
            return response
        response.success, response.path = True, str(path)
        response.message = f"{len(self.names)} frames, {len(self.core.prob.tracks())} points written"
        return response

    def _on_load(self, request, response):
        try:
            path = confined_path(self.s.map_dir, request.name)
        except ValueError as e:
            self.diag.reject("bad_map_name", str(e))
            response.success, response.message = False, str(e)
            return response
        try:
            core, names, odo = WorldModelCore.from_json(json.loads(path.read_text()), self.core_settings)
        except OSError as e:
            response.success, response.message = False, f"cannot read {path}: {e.strerror or e}"
            return response
        except ValueError as e:             # JSON errors are ValueErrors too
            response.success, response.message = False, f"{path}: {e}"
            return response
        if not self._busy.acquire(blocking=False):
            response.success, response.message = False, "a sense is running"
            return response
        try:
            self.core, self.names, self.odom_at = core, names, odo
            self.sonar, self.sonar_data = {}, {}
            if core.n_frames:
                self._publish_all()
        finally:
            self._busy.release()
        response.success = True
        response.frames, response.points = core.n_frames, len(core.prob.tracks())
        response.message = f"loaded {path}"
        return response


def main(args=None) -> None:
    sys.exit(run_node(WorldModelNode, args=args, multithreaded=False))


if __name__ == "__main__":
    main()
