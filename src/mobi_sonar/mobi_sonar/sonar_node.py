"""The ``sonar`` node: range readings + odometry -> rotational scans and their features (the Lisp
machine's sonar model, paper §4.3, Fig 7).

Subscribes ``sonar/range`` (sensor_msgs/Range, ``frame_id`` = ``<frame_prefix>k``) and ``odom``
(nav_msgs/Odometry: the pose and covariance each reading is tagged with, interpolated at its stamp).

Serves ``sonar/rotational_scan`` (mobi_interfaces/action/RotationalScan): the base ROTATEs in place
by ``step_angle`` ``steps`` times through ``base/follow_path``; after each step has ended (plus
``settle``) the node takes the next ``readings_per_step`` firings of every sensor. The scan frame
is base_link at the scan's start; every reading carries its odometry pose and covariance in it.
At the end it publishes ``sonar/scan`` (SonarScan) and ``sonar/features`` (SonarFeatures, from
:mod:`mobi_sonar.features`), both latched, and returns them.

Serves ``sonar/passive_scan`` (std_srvs/Trigger): the readings since the previous passive scan (a
stretch of travel), each with its odometry pose in ``odom``, published and interpreted the same
way; with ``passive_period`` > 0 one is made every that many seconds of sim time.

Known walls (mirrors for the specular test, hosts of corners) of a scan are the previous rotational
scan's certain walls (``combine_previous``) and, once a map exists (``use_map``), the world model's:
the walls of ``worldmodel/map`` (mobi_interfaces/WorldModel, latched), carried into the scan's frame
through ``worldmodel/map_to_odom`` (TransformStamped, latched) and the odometry since that was
published, with the covariance of the map's newest stop and of that odometry.

Rejected with a counted diagnostic (/diagnostics): a Range whose frame is not a sonar of the ring
(``wrong_frame``), NaN (``nan_range``), a finite range outside [min_range, max_range]
(``range_out_of_limits``), readings with no odometry around their stamp (``missing_pose``), a map
or map -> odom in another frame (``wrong_map_frame``), a map wall or stop or a map -> odom that is
not finite or whose covariance is not positive semi-definite (``bad_map_wall``, ``bad_map_to_odom``),
a map door without finite jambs (``bad_map_door``), and what the interpreter refuses.
"""
from __future__ import annotations

if __name__ == "__main__":
    from mobi_common.signals import note_sigint
    note_sigint()

import bisect
import itertools
import math
import sys
import threading
from dataclasses import dataclass, field

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose2D, TransformStamped
from nav_msgs.msg import Odometry
from rclpy.action import ActionClient, ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import Range
from std_srvs.srv import Trigger

from mobi_common import authority, se2
from mobi_common.description import load_robot
from mobi_common.node_util import (odom_refused, create_draining_subscription, LATCHED_QOS, Diagnostics, GoalRejected,
                                   ThreadedGoals, declare_settings, run_action, run_node, wait_until)
from mobi_common.participant import StampClock
from mobi_interfaces.action import FollowPath, RotationalScan
from mobi_interfaces.msg import SonarFeatures, SonarReading, SonarScan, WorldModel

from . import topics
from .convert import features_message, map_walls, odom_pose, scan_arrays
from .features import (InterpretSettings, Rejected, Ring, combine_views, interpret, map_walls_in_scan, prepare,
                       walls_in_frame)


@dataclass(frozen=True)
class SonarNodeSettings:
    step_angle_deg: float = field(default=5.0, metadata={"description": "rotation per step of a rotational scan [deg]"})
    steps: int = field(default=72, metadata={"description": "orientations of a rotational scan (72 x 5 deg: a full turn)"})
    readings_per_step: int = field(default=5, metadata={"description": "firings of each sensor taken per orientation"})
    yaw_rate: float = field(default=0.5, metadata={"description": "yaw rate of the rotation steps [rad/s]"})
    settle: float = field(default=0.05, metadata={"description": "wait after a step has ended before readings count [s, sim]"})
    start_margin: float = field(default=0.1, metadata={"description": "a step starts this long after the last reading of the previous one [s, sim]"})
    step_timeout: float = field(default=60.0, metadata={"description": "give up a scan when one step takes longer [s, wall]"})
    frame_prefix: str = field(default="sonar_", metadata={"description": "sensor k's frame is <frame_prefix>k"})
    odom_frame: str = field(default="odom", metadata={"description": "frame of odometry and of passive scans"})
    passive_period: float = field(default=0.0, metadata={"description": "make a passive scan every this many seconds [s, sim] (0: on request)"})
    combine_previous: bool = field(default=True, metadata={"description": "decide one-beam segments with the previous rotational scan (a second viewpoint)"})
    combine_max_distance: float = field(default=4.0, metadata={"description": "... when the two scans are at most this far apart by odometry [m]"})
    use_map: bool = field(default=True, metadata={"description": "take the world model's walls (worldmodel/map) as known walls of every scan: mirrors and corner hosts"})
    map_frame: str = field(default="map", metadata={"description": "frame of worldmodel/map and parent of worldmodel/map_to_odom"})
    buffer_seconds: float = field(default=120.0, metadata={"description": "readings and odometry kept [s, sim]"})
    robot_description: str = field(default="", metadata={"description": "robot.yaml path ('' = the shipped one)"})

    def __post_init__(self):
        if not (self.step_angle_deg != 0 and math.isfinite(self.step_angle_deg)):
            raise ValueError("step_angle_deg must be finite and non-zero")
        if self.steps < 1 or self.readings_per_step < 1:
            raise ValueError("steps and readings_per_step must be >= 1")
        if not (self.yaw_rate > 0 and self.step_timeout > 0 and self.buffer_seconds > 0):
            raise ValueError("yaw_rate, step_timeout and buffer_seconds must be > 0")
        if self.settle < 0 or self.start_margin < 0 or self.passive_period < 0:
            raise ValueError("settle, start_margin and passive_period must be >= 0")


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _time(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


#: a rotational scan goal beyond these would hold the node (and turn the robot) for hours
MAX_STEPS, MAX_READINGS_PER_STEP = 720, 100


class ScanAborted(RuntimeError):
    pass


#: a reading this much older than the newest one means the clock went back (a new run), not a late
#: reading (the sim's batches are at most a sonar period late)
TIME_BACK_NS = 1_000_000_000


class SonarNode(Node):
    def __init__(self, **kwargs):
        super().__init__("sonar", **kwargs)
        self.s = declare_settings(self, SonarNodeSettings)
        self.core = declare_settings(self, InterpretSettings, prefix="interpret.")
        auth = declare_settings(self, authority.AuthoritySettings, prefix="authority.")
        try:
            self.signer = authority.signer_from_file(auth.key_file, self.get_name())
        except authority.CommandKeyError as e:
            raise ValueError(f"authority.key_file: {e}") from None
        self.ring = Ring.from_robot(load_robot(self.s.robot_description or None))
        self.diag = Diagnostics(self, title="sonar inputs")
        self._stamp_clock = StampClock(self)        # on sim time: the newest odometry's stamp, not /clock
        self._cond = threading.Condition()
        self._reads: list = []                # (t_ns, sensor, range), sorted by time
        self._reads_t: list[int] = []         # their t_ns (for bisect)
        self._odom_t: list[int] = []
        self._odom: list[tuple[np.ndarray, np.ndarray]] = []
        self._passive_from = 0
        self._scans = 0
        self._busy = threading.Lock()
        self._previous = None                 # ((odom pose, cov) at its start, Features) of the last rotational scan
        self._map = None                      # (walls in map, (X, C) of its newest stop or None) of worldmodel/map
        self._map_to_odom = None              # (T_map,odom (3,), its stamp [ns])
        self._scan_origin = None
        g_in = MutuallyExclusiveCallbackGroup()
        g_act = ReentrantCallbackGroup()
        self.scan_pub = self.create_publisher(SonarScan, topics.SCAN, LATCHED_QOS)
        self.feat_pub = self.create_publisher(SonarFeatures,
                                              topics.FEATURES, LATCHED_QOS)
        # the ring's readings come in bursts (the sim's sonar batch): one executor turn per burst, not
        # per reading (an executor turn costs more than handling the message)
        create_draining_subscription(self, Range, topics.SONAR_RANGE, self._on_range, topics.INPUT_QOS,
                                     callback_group=g_in)
        create_draining_subscription(self, Odometry, topics.ODOM, self._on_odom, topics.INPUT_QOS, callback_group=g_in)
        if self.s.use_map:
            self.create_subscription(WorldModel, topics.WORLD_MAP, self._on_map, LATCHED_QOS, callback_group=g_in)
            self.create_subscription(TransformStamped, topics.MAP_TO_ODOM, self._on_map_to_odom, LATCHED_QOS,
                                     callback_group=g_in)
        self.follow = ActionClient(self, FollowPath, topics.FOLLOW_PATH, callback_group=g_act)
        # a scan runs in a worker thread (its waits block); the node spins in one thread (on rclpy's
        # multi-threaded executor, and taking /clock, the node used 26-30 CPU s in the default demo)
        self._goals = ThreadedGoals(self, self._execute, name="rotational_scan")
        self._server = ActionServer(self, RotationalScan, topics.ROTATIONAL_SCAN, self._goals.deliver,
                                    goal_callback=self._on_goal, handle_accepted_callback=self._goals.accepted,
                                    cancel_callback=lambda _: CancelResponse.ACCEPT, callback_group=g_act)
        self.create_service(Trigger, topics.PASSIVE_SCAN, self._on_passive, callback_group=g_act)
        if self.s.passive_period > 0:
            self.create_timer(self.s.passive_period, lambda: self.passive_scan(), callback_group=g_act)

    # ------------------------------------------------------------------ inputs
    def _on_range(self, msg: Range) -> None:
        fid = msg.header.frame_id
        k = -1
        if fid.startswith(self.s.frame_prefix) and fid[len(self.s.frame_prefix):].isdigit():
            k = int(fid[len(self.s.frame_prefix):])
        if not 0 <= k < self.ring.count:
            self.diag.reject("wrong_frame", f"sonar/range frame_id {fid!r} is no sensor of the ring")
            return
        r = float(msg.range)
        if math.isnan(r):
            self.diag.reject("nan_range", f"{fid}: NaN range (REP-117 invalid)")
            return
        if math.isfinite(r) and not (self.ring.min_range - 1e-9 <= r <= self.ring.max_range + 1e-9):
            self.diag.reject("range_out_of_limits", f"{fid}: range {r:g} m outside [{self.ring.min_range:g}, "
                                                   f"{self.ring.max_range:g}] (REP-117 wants +-inf)")
            return
        t = _ns(msg.header.stamp)
        with self._cond:
            if self._reads_t and t < self._reads_t[-1] - TIME_BACK_NS:
                self._reads_t.clear()         # time went back (a new run): start again
                self._reads.clear()
            if not self._reads_t or t >= self._reads_t[-1]:
                self._reads_t.append(t)
                self._reads.append((t, k, r))
            else:                             # out of order: kept sorted
                i = bisect.bisect_right(self._reads_t, t)
                self._reads_t.insert(i, t)
                self._reads.insert(i, (t, k, r))
            horizon = self._reads_t[-1] - int(self.s.buffer_seconds * 1e9)
            if self._reads_t[0] < horizon:
                cut = bisect.bisect_left(self._reads_t, horizon)
                del self._reads_t[:cut]
                del self._reads[:cut]
            self._cond.notify_all()

    def _on_odom(self, msg: Odometry) -> None:
        if odom_refused(self.diag, msg, self.s.odom_frame):
            return
        t, pose, cov = odom_pose(msg)
        if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(cov))):
            self.diag.reject("bad_odom", "odom with a non-finite pose or covariance")
            return
        with self._cond:
            if self._odom_t and t <= self._odom_t[-1]:
                if t < self._odom_t[-1]:
                    self._odom_t.clear()      # time went back (a new run): start again
                    self._odom.clear()
                else:
                    return
            self._odom_t.append(t)
            self._odom.append((pose, cov))
            self._stamp_clock.advance(msg.header.stamp)
            horizon = t - int(self.s.buffer_seconds * 1e9)
            cut = bisect.bisect_left(self._odom_t, horizon)
            if cut > 0:
                del self._odom_t[:cut]
                del self._odom[:cut]
            self._cond.notify_all()

    def _on_map(self, msg: WorldModel) -> None:
        walls, stop, refused = map_walls(msg, self.s.map_frame)
        for reason, text in refused:
            self.diag.reject(reason, text)
        if msg.header.frame_id != self.s.map_frame:
            return
        with self._cond:
            self._map = (walls, stop)
        self.diag.set_value("map_walls", len(walls))

    def _on_map_to_odom(self, msg: TransformStamped) -> None:
        if msg.header.frame_id != self.s.map_frame or msg.child_frame_id != self.s.odom_frame:
            self.diag.reject("wrong_map_frame", f"worldmodel/map_to_odom {msg.header.frame_id[:80]!r} -> "
                                                f"{msg.child_frame_id[:80]!r}, not {self.s.map_frame!r} -> "
                                                f"{self.s.odom_frame!r}")
            return
        tr, q = msg.transform.translation, msg.transform.rotation
        T = np.array([tr.x, tr.y, math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))])
        if not np.all(np.isfinite(T)):
            self.diag.reject("bad_map_to_odom", "worldmodel/map_to_odom is not finite")
            return
        with self._cond:
            self._map_to_odom = (T, _ns(msg.header.stamp))

    def _map_walls_in_scan(self, origin) -> list:
        """The world model's walls as known walls of a scan (:func:`map_walls_in_scan`; ``origin``
        as there): [] before a map with walls and its map -> odom."""
        with self._cond:
            m, m2o = self._map, self._map_to_odom
            then = None if m2o is None else self._pose_at(m2o[1])
        if m is None or m2o is None or not m[0]:
            return []
        walls, stop = m
        return map_walls_in_scan(walls, m2o[0], stop[1] if stop is not None else np.zeros((3, 3)), then, origin)

    def _pose_at(self, t: int):
        """Odometry pose and covariance at ``t`` (interpolated), None when not bracketed."""
        i = bisect.bisect_left(self._odom_t, t)
        if i < len(self._odom_t) and self._odom_t[i] == t:
            return self._odom[i]
        if i == 0 or i >= len(self._odom_t):
            return None
        t0, t1 = self._odom_t[i - 1], self._odom_t[i]
        (p0, c0), (p1, c1) = self._odom[i - 1], self._odom[i]
        f = (t - t0) / (t1 - t0)
        p = p0 + f * np.array([p1[0] - p0[0], p1[1] - p0[1], se2.wrap(p1[2] - p0[2])])
        p[2] = se2.wrap(p[2])
        return p, (1 - f) * c0 + f * c1

    def _wait(self, pred, timeout: float, what: str):
        return wait_until(self._cond, pred, timeout, what, ScanAborted)

    # ------------------------------------------------------------------ rotational scan
    def _on_goal(self, goal) -> GoalResponse:
        if self._busy.locked():
            self.get_logger().warning("rotational scan refused: one is running")
            return GoalResponse.REJECT
        if not (math.isfinite(goal.step_angle) and abs(goal.step_angle) <= math.pi / 2):
            self.diag.reject("bad_goal", f"rotational scan step_angle {goal.step_angle!r} not finite or beyond 90 deg")
            return GoalResponse.REJECT
        if goal.steps > MAX_STEPS or goal.readings_per_step > MAX_READINGS_PER_STEP:
            self.diag.reject("bad_goal", f"rotational scan of {goal.steps} steps x {goal.readings_per_step} readings: "
                                         f"at most {MAX_STEPS} x {MAX_READINGS_PER_STEP}")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _rotate(self, angle: float, start_ns: int) -> int:
        """One rotation step through the base; returns the sim time [ns] it ended."""
        if not self.follow.wait_for_server(timeout_sec=self.s.step_timeout):
            raise ScanAborted("base/follow_path is not available")
        g = FollowPath.Goal(frame_id=self.s.odom_frame, mode=FollowPath.Goal.MODE_ROTATE, rotate_angle=float(angle),
                            max_yaw_rate=float(self.s.yaw_rate), start_time=_time(start_ns))
        if self.signer is not None:
            authority.sign_goal(self.signer, g)
        try:
            res = run_action(self.follow, g, self.s.step_timeout / 3, attempts=3)
        except TimeoutError:
            raise ScanAborted("base/follow_path never answered the rotation goal") from None
        except GoalRejected:
            raise ScanAborted("base/follow_path rejected the rotation step") from None
        if res.outcome != FollowPath.Result.OUTCOME_SUCCEEDED:
            raise ScanAborted(f"rotation step ended {res.outcome}: {res.message}")
        return _ns(res.end_time)

    def _take(self, after_ns: int, per_sensor: int):
        """The first ``per_sensor`` readings of every sensor stamped at or after ``after_ns``."""
        def ready():
            got = {}
            for t, k, r in itertools.islice(self._reads, bisect.bisect_left(self._reads_t, after_ns), None):
                if len(got.setdefault(k, [])) < per_sensor:
                    got[k].append((t, k, r))
            if len(got) == self.ring.count and all(len(v) == per_sensor for v in got.values()):
                return sorted((x for v in got.values() for x in v), key=lambda x: (x[0], x[1]))
            return None
        return self._wait(ready, self.s.step_timeout, f"{per_sensor} readings of every sensor")

    def _execute(self, handle):
        g = handle.request
        step = g.step_angle if g.step_angle != 0 else math.radians(self.s.step_angle_deg)
        steps = int(g.steps or self.s.steps)
        per = int(g.readings_per_step or self.s.readings_per_step)
        result = RotationalScan.Result()
        with self._busy:
            self._scans += 1
            frame = g.frame_id or f"scan_{self._scans}"
            try:
                p0 = self._wait(lambda: self._odom_t and (self._odom_t[-1], *self._odom[-1]), 10.0, "odometry")
                t_start, pose0, cov0 = p0
                rows = []
                after = t_start
                for j in range(steps):
                    if handle.is_cancel_requested:
                        handle.canceled()
                        result.message = "canceled"
                        return result
                    if j > 0:
                        after = self._rotate(step, after) + int(self.s.settle * 1e9)
                    got = self._take(after, per)
                    rows.extend(got)
                    after = got[-1][0] + int(self.s.start_margin * 1e9)
                    fb = RotationalScan.Feedback(step=j + 1, steps=steps, readings=len(rows))
                    handle.publish_feedback(fb)
                # every reading's pose is interpolated between odometry messages: wait for the one
                # after the last reading (it follows within a control period)
                last = rows[-1][0]
                self._wait(lambda: self._odom_t and self._odom_t[-1] >= last, self.s.step_timeout,
                           "odometry after the last reading")
                scan = self._scan_message(rows, frame, pose0, cov0, relative=True)
                self._scan_origin = (pose0, cov0)
            except ScanAborted as e:
                self.get_logger().error(f"rotational scan {frame}: {e}")
                handle.abort()
                result.success, result.message = False, str(e)
                return result
        feats = self._publish(scan, origin=self._scan_origin)
        handle.succeed()
        result.success = True
        result.scan, result.features = scan, feats
        result.message = (f"{len(scan.readings)} readings, {len(feats.lines)} lines, {len(feats.corners)} corners, "
                          f"{len(feats.specular)} specular, {len(feats.patches)} patches")
        self.get_logger().info(f"rotational scan {frame}: {result.message}")
        return result

    def _scan_message(self, rows, frame: str, pose0, cov0, relative: bool) -> SonarScan:
        """SonarScan of readings (t_ns, k, r); poses in the frame of ``pose0`` (relative) or odom."""
        msg = SonarScan(sensor_frame_prefix=self.s.frame_prefix, field_of_view=2.0 * self.ring.half_angle,
                        min_range=self.ring.min_range, max_range=self.ring.max_range)
        msg.header.frame_id = frame
        msg.header.stamp = _time(rows[0][0] if rows else 0)
        inv0 = se2.inverse(pose0) if relative else None
        missing = 0
        with self._cond:
            for t, k, r in rows:
                pc = self._pose_at(t)
                rd = SonarReading(stamp=_time(t), sensor=int(k), range=float(r))
                if pc is None:
                    missing += 1
                    rd.robot_pose = Pose2D(x=math.nan, y=math.nan, theta=math.nan)
                    rd.robot_pose_covariance = [math.nan] * 9
                else:
                    p, c = pc
                    if relative:
                        p = se2.compose(inv0, p)
                        c = se2.relative_cov(pose0, cov0, c)
                    rd.robot_pose = Pose2D(x=float(p[0]), y=float(p[1]), theta=float(p[2]))
                    rd.robot_pose_covariance = [float(x) for x in np.asarray(c).reshape(-1)]
                    rd.bearing = float(se2.wrap(p[2] + self.ring.angles[k]))
                msg.readings.append(rd)
        if missing:                        # counted as rejections when the scan is interpreted
            self.get_logger().warning(f"{missing} readings of {frame} have no odometry around their stamp")
        return msg

    def _publish(self, scan: SonarScan, origin=None):
        """Interpret, combine with the previous rotational scan (``origin``: this scan's odometry
        pose and covariance at its start; None for a passive scan), publish."""
        try:
            data = prepare(*scan_arrays(scan), self.ring, self.core)
        except Rejected as e:
            self.diag.reject(e.reason, str(e))
            data = prepare([], [], [], np.zeros((0, 3)), None, self.ring, self.core)
        for reason, n in data.rejected.items():
            self.diag.reject(reason, f"scan {scan.header.frame_id}: {n} readings refused ({reason})", count=n)
        before = None                      # (T = this scan's start in the previous one's frame, cov, features)
        if origin is not None and self.s.combine_previous and self._previous is not None:
            (p_prev, c_prev), f_prev = self._previous
            p_cur, c_cur = origin
            T = se2.compose(se2.inverse(p_prev), p_cur)
            if float(np.hypot(T[0], T[1])) <= self.s.combine_max_distance:
                before = (T, se2.relative_cov(p_prev, c_prev, c_cur, floor=1e-12), f_prev)
        known = []
        if before is not None:              # the previous scan's walls: mirrors and corner hosts here
            T_ba, T_ba_cov = se2.inverse_cov(before[0], before[1])
            known = walls_in_frame(before[2], T_ba, T_ba_cov)
        if self.s.use_map:                  # and the world model's, once it has a map
            from_map = self._map_walls_in_scan(origin)
            known += from_map
            self.diag.set_value("sonar.known_walls_from_map", len(from_map))
        feats = interpret(data, self.ring, self.core, map_lines=known)
        if before is not None:
            T, Tc, f_prev = before
            counts = combine_views(f_prev, feats, T, Tc, settings=self.core)
            self.diag.set_value("sonar.two_views", ", ".join(f"{k} {v}" for k, v in counts.items()))
            self.get_logger().info(f"scan {scan.header.frame_id} with the previous one "
                                   f"({math.hypot(T[0], T[1]):.2f} m away): {counts}")
        if origin is not None:
            self._previous = (origin, feats)
        msg = features_message(feats, scan.header)
        self.scan_pub.publish(scan)
        self.feat_pub.publish(msg)
        self.diag.set_value("sonar.scans", self._scans)
        return msg

    # ------------------------------------------------------------------ passive scans
    def passive_scan(self):
        with self._cond:
            i = bisect.bisect_left(self._reads_t, self._passive_from)
            j = bisect.bisect_right(self._reads_t, self._odom_t[-1]) if self._odom_t else i
            rows = self._reads[i:max(i, j)]
        if not rows:
            return None
        self._passive_from = rows[-1][0] + 1
        self._scans += 1
        scan = self._scan_message(rows, self.s.odom_frame, np.zeros(3), np.zeros((3, 3)), relative=False)
        return scan, self._publish(scan)

    def _on_passive(self, request, response):
        out = self.passive_scan()
        if out is None:
            response.success, response.message = False, "no readings with odometry since the last passive scan"
            return response
        scan, feats = out
        response.success = True
        response.message = f"{len(scan.readings)} readings, {len(feats.lines)} lines, {len(feats.corners)} corners"
        return response


def main(args=None) -> None:
    sys.exit(run_node(SonarNode, args=args))


if __name__ == "__main__":
    main()
