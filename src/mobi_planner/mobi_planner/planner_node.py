"""The ``planner`` node: missions by name over the a-priori plan (paper §1, §3, Fig 3; docs/planner.md).

Serves ``planner/go_to`` (mobi_interfaces/action/GoTo): a place of the plan (a room, a door, a
hall, a junction) or a pose in ``map``. The mission:

1. If the world model has no frame yet, stop-and-sense here: this stop is F_0 = ``map``, where
   the robot was put down (the plan's start pose).
2. Route search, level by level (:mod:`mobi_planner.route`): the building level (halls via
   junctions), the hall level (the stations along each: junctions, the goal's door). Feedback
   gives the route at each level, then the current leg.
3. Path level (:mod:`mobi_planner.mission`): legs along the hall's centreline (re-aligned on the
   hall the world model found and named), each as long as the odometry's predicted uncertainty
   allows (``sense_sigma``), keeping the radius plus a margin from the walls and points found;
   legs are planned in ``map`` and sent to the base in ``odom`` through the world model's
   map -> odom correction. After every leg, at junctions and at the goal's door: stop and sense
   (``worldmodel/sense``: stereo views, a sonar scan, merge).
4. At the door: the door found by sensing (its jambs) replaces the sketch's; the robot moves in
   front of its centre if the sketch was off, and senses again. A door sensed closed (sonar
   echoes from its panel) is a closed door: replan without it (another door of the room, or fail
   with the reason). An open (or unsensed) door is passed by guarded creep (``allow_contact``)
   to the room's goal pose, ``goal_depth`` in through the door on its axis.
5. An obstruction or an e-stop on a leg: reset the e-stop, sense, and replan from where the robot
   is, at most ``max_replans`` times.

With ``use_worldmodel: false`` the planner drives on odometry and the sketch alone (no sensing,
map = odom): the comparison the experiments make.

The node is a lockstep participant (``lockstep``, set when the sim's profile names it): it answers
every tick at once, except while it decides (from a leg's end until the base accepted the next
one), so what it sends starts at the same sim time however loaded the machine is. It publishes the
link heartbeat (``base/heartbeat``) stamped with the tick, every ``heartbeat_period`` of sim time.
Its clock is then the newest tick's time, as the base's: it takes no ``/clock``.

Publishes ``planner/route`` (nav_msgs/Path in map, latched: the stations of the route) and
``/diagnostics`` (missions, replans; rejected goals: ``unknown_place``, ``bad_pose``, ``busy``).
Subscribes ``odom``, ``worldmodel/map``, ``worldmodel/pose``, ``worldmodel/map_to_odom``,
``base/estop``. No subscription to ``sim/*``.
"""
from __future__ import annotations

if __name__ == "__main__":
    from mobi_common.signals import note_sigint
    note_sigint()

import math
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np
from geometry_msgs.msg import Pose2D, PoseStamped, PoseWithCovarianceStamped, TransformStamped
from nav_msgs.msg import Odometry, Path
from rclpy.action import ActionClient, ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import QoSProfile
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from mobi_common import authority, se2
from mobi_common.description import load_robot
from mobi_common.node_util import (odom_refused, ThreadedGoals, LATCHED_QOS, RELIABLE_QOS, SENSOR_QOS, STREAM_PUB_QOS, Diagnostics, call_in_executor,
                                   TickInputs, declare_settings, helper_node, run_node)
from mobi_interfaces.action import FollowPath, GoTo, Sense
from mobi_interfaces.msg import EStop, WorldModel

from . import mission as M
from .plan import PlanError, load_plan
from .route import NoRoute, plan_route


@dataclass(frozen=True)
class PlannerSettings:
    plan: str = field(default="", metadata={"description": "a-priori plan file (mobi_plan/1); '' = the shipped default hallway's"})
    map_frame: str = field(default="map", metadata={"description": "frame id of the map"})
    odom_frame: str = field(default="odom", metadata={"description": "frame id of odometry"})
    use_worldmodel: bool = field(default=True, metadata={
        "description": "stop and sense, follow the world model's map (false: odometry and the sketch alone)"})
    speed: float = field(default=0.4, metadata={"description": "cruise speed along halls [m/s]"})
    accel: float = field(default=0.4, metadata={"description": "tangential and lateral acceleration limit [m/s^2]"})
    yaw_rate: float = field(default=0.5, metadata={"description": "yaw rate limit [rad/s]"})
    creep_speed: float = field(default=0.15, metadata={"description": "doorway passage speed (guarded creep) [m/s]"})
    margin: float = field(default=0.12, metadata={"description": "kept beyond the robot's radius from walls and points found [m]"})
    sense_sigma: float = field(default=0.05, metadata={
        "description": "sense where the predicted position 1-sigma (odometry model) would pass this [m]"})
    min_spacing: float = field(default=0.8, metadata={"description": "legs between stops at least [m]"})
    max_spacing: float = field(default=2.5, metadata={"description": "legs between stops at most [m]"})
    map_spacing: float = field(default=1.2, metadata={
        "description": "legs at most this long, split evenly, in a hall the world model has not found yet [m]"})
    approach: float = field(default=0.45, metadata={"description": "point in front of a doorway on its axis [m]"})
    door_realign: float = field(default=0.08, metadata={
        "description": "move in front of the found door and sense again when the stop is off by more [m]"})
    pan_angles: tuple = field(default=(2.3, 1.5, 0.75, -0.75, -1.5, -2.3), metadata={
        "description": "head pans of each sense [rad]; swept in order, the other way at the next stop"})
    door_pans: tuple = field(default=(-0.5, 0.0, 0.5), metadata={
        "description": "extra pans about the door's bearing at a door stop [rad]"})
    door_look_aside: float = field(default=1.0, metadata={
        "description": "a door not found from in front of it is looked for from this far past it along the hall "
                       "(before it where the hall ends), then the robot comes back [m] (0 = off)"})
    use_sonar: bool = field(default=True, metadata={"description": "a sonar scan at every stop"})
    resense_before_door: bool = field(default=True, metadata={
        "description": "views again (no scan) before passing a door when the last stop's scan turned the base"})
    sense_at_approach: bool = field(default=True, metadata={
        "description": "creep to the point `approach` in front of a door and view from there (no scan) before "
                       "passing it: what is left on odometry alone is the doorway and `goal_depth`"})
    max_replans: int = field(default=3, metadata={"description": "replans after obstructions before giving up"})
    heartbeat_period: float = field(default=0.1, metadata={"description": "base/heartbeat every this much sim time [s]"})
    lockstep: bool = field(default=False, metadata={
        "description": "answer the sim's ticks as lockstep participant 'planner' (set by the launcher from the profile)"})
    lockstep_lookahead: float = field(default=0.2, metadata={
        "description": "let the sim run this much sim time past each tick answered [s]: its goals start up to "
                       "this much later, and it answers once per half of it (0 = every tick; docs/lockstep.md)"})
    leg_timeout: float = field(default=300.0, metadata={"description": "wait for a leg's result [s, wall]"})
    sense_timeout: float = field(default=300.0, metadata={"description": "wait for a sense's result [s, wall]"})
    server_lost_after: float = field(default=5.0, metadata={"description": "a sense whose server has left the graph this long is lost (its node died) [s, wall]"})
    server_restart_timeout: float = field(default=120.0, metadata={"description": "wait this long for a lost sense's server to come back (restarted) before the mission fails [s, wall]"})
    accept_timeout: float = field(default=5.0, metadata={"description": "a goal not answered within this is sent again [s, wall]"})
    robot_description: str = field(default="", metadata={"description": "robot.yaml path ('' = the shipped one)"})

    def __post_init__(self):
        for n in ("speed", "accel", "yaw_rate", "creep_speed", "sense_sigma", "min_spacing", "max_spacing",
                  "map_spacing", "heartbeat_period", "leg_timeout", "sense_timeout", "accept_timeout"):
            if not (getattr(self, n) > 0 and math.isfinite(getattr(self, n))):
                raise ValueError(f"{n} must be a finite number > 0")
        if not (self.lockstep_lookahead >= 0 and math.isfinite(self.lockstep_lookahead)):
            raise ValueError("lockstep_lookahead must be a finite number >= 0")
        if self.min_spacing > self.max_spacing:
            raise ValueError("min_spacing must be <= max_spacing")
        if self.margin < 0 or self.approach < 0 or self.max_replans < 0 or not self.door_look_aside >= 0:
            raise ValueError("margin, approach, max_replans, door_look_aside must be >= 0")


class ServerLost(RuntimeError):
    """The action server of a goal in progress left the graph (its node died)."""


class MissionFailed(RuntimeError):
    pass


class Replan(Exception):
    def __init__(self, why: str, closed_door: Optional[str] = None):
        super().__init__(why)
        self.why, self.closed_door = why, closed_door


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _yaw(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


class PlannerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("planner", **kwargs)
        self.s = declare_settings(self, PlannerSettings)
        auth = declare_settings(self, authority.AuthoritySettings, prefix="authority.")
        try:
            self.signer = authority.signer_from_file(auth.key_file, self.get_name())
        except authority.CommandKeyError as e:
            raise ValueError(f"authority.key_file: {e}") from None
        try:
            self.plan = load_plan(self.s.plan or None)
        except PlanError as e:
            raise ValueError(f"node planner: bad parameters: {e}") from None
        robot = load_robot(self.s.robot_description or None)
        self.path_s = M.PathSettings(radius=float(robot["body"]["radius"]), margin=self.s.margin,
                                     sense_sigma=self.s.sense_sigma, min_spacing=self.s.min_spacing,
                                     max_spacing=self.s.max_spacing, map_spacing=self.s.map_spacing,
                                     approach=self.s.approach)
        from mobi_base.odometry import OdometrySettings
        self.odo_settings = OdometrySettings()
        self.pan_limits = tuple(float(v) for v in robot["pan_tilt"]["pan_limits"])
        from mobi_common.description import RobotGeometry
        geom = RobotGeometry.from_description(robot)
        self._sonar_angles, self._body_radius = list(geom.sonar_angles), float(geom.body_radius)
        #: echoes that stopped a leg this mission (map): obstacles the next legs keep clear of
        self._obstacles: List[np.ndarray] = []
        self.diag = Diagnostics(self, title="planner")
        self._cond = threading.Condition()
        self._odom = None                 # (stamp ns, pose (3,), cov (3, 3))
        self._map: Optional[WorldModel] = None
        self._T_mo = np.zeros(3)
        self._pose_cov = np.diag([1e-6, 1e-6, 1e-8])
        self._estop: Optional[EStop] = None
        self._busy = threading.Lock()
        self.closed_doors: set = set()
        #: (room, door, hall) the robot is in after a mission that ended in a room: the next mission
        #: leaves through that door first
        self._inside: Optional[tuple] = None
        self.missions = self.replans = 0
        self._sweeps = 0
        self._last_sense_turned = False
        g_in = MutuallyExclusiveCallbackGroup()
        g = ReentrantCallbackGroup()
        self._held_node = None
        self._held = TickInputs()
        if self.s.lockstep:
            # odometry (a message per tick) is taken with the tick, in the tick's executor turn,
            # not in a turn of its own: on a helper node no executor spins, queued until then
            self._held_node = helper_node(self, "inputs")
            self._held.add(self._held_node.create_subscription(
                Odometry, self.resolve_topic_name("odom"), lambda _: None,
                QoSProfile(history=SENSOR_QOS.history, depth=self.HELD_DEPTH, reliability=SENSOR_QOS.reliability,
                           durability=SENSOR_QOS.durability)), self._on_odom)
        else:
            self.create_subscription(Odometry, "odom", self._on_odom, SENSOR_QOS, callback_group=g_in)
        self.create_subscription(WorldModel, "worldmodel/map", self._on_map, LATCHED_QOS, callback_group=g_in)
        self.create_subscription(PoseWithCovarianceStamped, "worldmodel/pose", self._on_pose, RELIABLE_QOS,
                                 callback_group=g_in)
        self.create_subscription(TransformStamped, "worldmodel/map_to_odom", self._on_m2o, LATCHED_QOS, callback_group=g_in)
        self.create_subscription(EStop, "base/estop", self._on_estop, LATCHED_QOS, callback_group=g_in)
        self.heartbeat = self.create_publisher(Header, "base/heartbeat", STREAM_PUB_QOS)
        self.route_pub = self.create_publisher(Path, "planner/route", LATCHED_QOS)
        self.follow = ActionClient(self, FollowPath, "base/follow_path", callback_group=g)
        self.sense = ActionClient(self, Sense, "worldmodel/sense", callback_group=g)
        self.reset_estop = self.create_client(Trigger, "base/reset_estop", callback_group=g)
        # a mission runs in a worker thread (its waits block); the node spins in one thread
        # (rclpy's multi-threaded executor cost 40 % more CPU per tick here)
        self._goals = ThreadedGoals(self, self._work, name="mission")
        self._server = ActionServer(self, GoTo, "planner/go_to", self._goals.deliver, goal_callback=self._on_goal,
                                    handle_accepted_callback=self._goals.accepted,
                                    cancel_callback=lambda _: CancelResponse.ACCEPT, callback_group=g)
        self.participant = None
        if self.s.lockstep:
            from mobi_common.participant import LockstepParticipant
            self._beat_ns = int(round(self.s.heartbeat_period * 1e9))
            # the node's clock is the tick's time (no /clock: one executor turn less per tick)
            self.participant = LockstepParticipant(self, self.get_name(), on_tick=self._on_tick,
                                                   lookahead=self.s.lockstep_lookahead, drive_clock=True)
        else:
            self.create_timer(self.s.heartbeat_period, lambda: self.heartbeat.publish(
                Header(stamp=self.get_clock().now().to_msg())))
        self.diag.set_value("missions", 0)
        self.get_logger().info(f"plan {self.plan.source or self.plan.name}: {len(self.plan.halls)} halls, "
                               f"{len(self.plan.doors)} doors, {len(self.plan.rooms)} rooms")

    # ------------------------------------------------------------------ inputs
    #: lockstep: queue depth of the odometry held until the next tick (one message per tick)
    HELD_DEPTH = 50

    def _on_tick(self, stamp) -> None:
        self._held.handle()                    # the odometry published since the last tick
        if _ns(stamp) % self._beat_ns == 0:
            self.heartbeat.publish(Header(stamp=stamp))

    def _on_odom(self, msg: Odometry) -> None:
        if odom_refused(self.diag, msg, "odom"):
            return
        p = msg.pose.pose
        pose = np.array([p.position.x, p.position.y, se2.wrap(_yaw(p.orientation))])
        c = np.array(msg.pose.covariance).reshape(6, 6)[np.ix_([0, 1, 5], [0, 1, 5])]
        if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(c))):
            self.diag.reject("bad_odom", "non-finite pose or covariance")
            return
        with self._cond:
            self._odom = (_ns(msg.header.stamp), pose, c)
            self._cond.notify_all()

    def _on_map(self, msg: WorldModel) -> None:
        bad = [o.id for o in msg.objects if not all(math.isfinite(v) for v in (*o.geometry, *o.values, *o.covariance))]
        if bad or msg.header.frame_id not in ("", "map"):
            self.diag.reject("bad_map", f"worldmodel/map in {msg.header.frame_id[:40]!r} with non-finite objects {bad[:5]}")
            return
        with self._cond:
            self._map = msg
            self._cond.notify_all()

    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        c = np.array(msg.pose.covariance).reshape(6, 6)[np.ix_([0, 1, 5], [0, 1, 5])]
        if np.all(np.isfinite(c)):
            with self._cond:
                self._pose_cov = c
        else:
            self.diag.reject("bad_pose", "worldmodel/pose with a non-finite covariance")

    def _on_m2o(self, msg: TransformStamped) -> None:
        t = msg.transform
        T = np.array([t.translation.x, t.translation.y, se2.wrap(_yaw(t.rotation))])
        q = t.rotation           # an inf in the quaternion still gives a finite yaw
        if np.all(np.isfinite(T)) and all(math.isfinite(v) for v in (q.x, q.y, q.z, q.w)):
            with self._cond:
                self._T_mo = T
                self._cond.notify_all()
        else:
            self.diag.reject("bad_map_to_odom", f"worldmodel/map_to_odom {T.tolist()} not finite")

    def _on_estop(self, msg: EStop) -> None:
        with self._cond:
            self._estop = msg

    # ------------------------------------------------------------------ helpers
    def _wait(self, pred, timeout: float, what: str):
        from mobi_common.node_util import wait_until
        return wait_until(self._cond, pred, timeout, what, error=MissionFailed)

    def pose_map(self) -> np.ndarray:
        """The robot in map: the world model's correction compounded with the latest odometry."""
        with self._cond:
            o = self._odom
            T = self._T_mo.copy()
        if o is None:
            raise MissionFailed("no odometry")
        return se2.compose(T, o[1])

    def _objects(self) -> list:
        with self._cond:
            return list(self._map.objects) if self._map is not None else []

    def _points(self) -> list:
        with self._cond:
            return list(self._map.points) if self._map is not None else []

    def _frames(self) -> dict:
        return M.halls_from_objects(self.plan, self._objects())

    def _send(self, client, goal, what: str):
        """Send a goal, again when unanswered within accept_timeout (a request sent before the
        server's reader matched is lost); returns the accepted handle. A copy refused because an
        earlier copy is running does not count: the accepted one is used."""
        sent: List = []
        ev = threading.Event()
        if hasattr(goal, "mac"):                                 # a base/follow_path goal
            if goal.start_time.sec == 0 and goal.start_time.nanosec == 0:
                # its send time: "now" to the base, and after a link loss what tells this goal from a
                # stale one sent before the loss (mobi_base.safety.LinkWatchdog.stale)
                goal.start_time = self.get_clock().now().to_msg()
            if self.signer is not None:                          # signed once, start time included
                authority.sign_goal(self.signer, goal)

        def accepted():
            return [f.result() for f in sent if f.done() and f.result().accepted]
        for _ in range(6):
            f = call_in_executor(self, lambda: client.send_goal_async(goal))
            f.add_done_callback(lambda _f: ev.set())
            sent.append(f)
            if ev.wait(self.s.accept_timeout):
                break
            self.get_logger().warning(f"{what}: no answer within {self.s.accept_timeout:g} s, sending it again")
        else:
            raise MissionFailed(f"{what}: never answered")
        deadline = time.monotonic() + self.s.accept_timeout
        while not accepted() and not all(f.done() for f in sent) and time.monotonic() < deadline:
            time.sleep(0.05)                # an earlier copy may still be answered
        ok = accepted()
        if not ok:
            raise MissionFailed(f"{what}: rejected")
        for h in ok[1:]:                    # more than one copy accepted: keep the first
            call_in_executor(self, h.cancel_goal_async)
        return ok[0]

    def _map_writers(self) -> set:
        """GIDs of the world model's map publishers: a restarted world model is a new one."""
        topic = self.resolve_topic_name("worldmodel/map")
        return {bytes(i.endpoint_gid) for i in self.get_publishers_info_by_topic(topic)}

    def _result(self, handle, timeout: float, what: str, gh=None, client=None, writers=None):
        """The goal's result; with ``client``, ServerLost when its server has been gone for
        ``server_lost_after`` s, or (``writers``: the map publishers when the goal was sent) when a
        new world model appeared (restarted: the dead one's goals never end; a killed node's
        endpoints can linger in the graph until their lease runs out)."""
        ev = threading.Event()
        fut = call_in_executor(self, handle.get_result_async)
        fut.add_done_callback(lambda _f: ev.set())
        deadline = time.monotonic() + timeout
        gone_since = None
        while not ev.wait(0.2):
            if gh is not None and gh.is_cancel_requested:
                call_in_executor(self, handle.cancel_goal_async)
            if time.monotonic() > deadline:
                raise MissionFailed(f"{what}: no result within {timeout:g} s")
            if writers is not None and self._map_writers() - writers:
                raise ServerLost(f"{what}: the world model restarted while the goal ran")
            if client is not None:
                if client.server_is_ready():
                    gone_since = None
                elif gone_since is None:
                    gone_since = time.monotonic()
                elif time.monotonic() - gone_since > self.s.server_lost_after:
                    raise ServerLost(f"{what}: the server left while the goal ran")
        return fut.result().result

    # ------------------------------------------------------------------ actions of a mission
    def _send_sense(self, goal, what: str):
        """The sense goal, accepted. Refused (the world model may still run a sense sent by a planner
        that died, or by this one before the world model restarted): asked again whenever the map
        changes or every few seconds, until ``sense_timeout``."""
        deadline = time.monotonic() + self.s.sense_timeout
        while True:
            try:
                return self._send(self.sense, goal, f"sense ({what})")
            except MissionFailed:
                if time.monotonic() > deadline:
                    raise
                self.get_logger().warning(f"sense ({what}) refused: the world model is busy; asking again")
                with self._cond:
                    n_now = len(self._map.frames) if self._map is not None else 0
                try:
                    self._wait(lambda: self._map is not None and len(self._map.frames) > n_now, 3.0, "")
                except MissionFailed:
                    pass

    def do_sense(self, gh, pans=None, what: str = "stop", sonar: Optional[bool] = None) -> Sense.Result:
        if not self.s.use_worldmodel:
            return None
        use_sonar = self.s.use_sonar if sonar is None else sonar
        if not self.sense.wait_for_server(timeout_sec=30.0):
            raise MissionFailed("worldmodel/sense is not available")
        pan = sorted(self.s.pan_angles if pans is None else pans, reverse=True)
        self._sweeps += 1
        if self._sweeps % 2 == 0:          # sweep back: the head travels once across per stop
            pan = pan[::-1]
        goal = Sense.Goal(use_stereo=True, use_sonar=use_sonar, pan_angles=pan)
        self._last_sense_turned = use_sonar       # the scan turns the base after the frame's views
        with self._cond:
            n_before = len(self._map.frames) if self._map is not None else 0
        for attempt in range(2):
            writers = self._map_writers()
            h = self._send_sense(goal, what)
            try:
                r = self._result(h, self.s.sense_timeout, f"sense ({what})", gh, client=self.sense, writers=writers)
                break
            except ServerLost as e:
                # the world model died mid-sense: the launcher restarts it from its snapshot; sense again
                if attempt or not self.sense.wait_for_server(timeout_sec=self.s.server_restart_timeout):
                    raise MissionFailed(f"{e}; it did not come back") from None
                self.get_logger().warning(f"{e}: it is back, sensing this stop again")
                with self._cond:
                    n_before = len(self._map.frames) if self._map is not None else 0
        if not r.success:
            raise MissionFailed(f"sense ({what}): {r.message}")
        # the latched map and correction of this stop, before planning from it
        self._wait(lambda: self._map is not None and len(self._map.frames) > n_before, 30.0, "the map of the stop")
        self.get_logger().info(f"sensed ({what}): {r.message}")
        return r

    def do_leg(self, gh, points_map: List[np.ndarray], heading: Optional[float], what: str,
               creep: bool = False) -> FollowPath.Result:
        """Drive through ``points_map`` (map, from where the robot is) in odom; the sim held from
        planning until the base accepted the goal."""
        if not self.follow.wait_for_server(timeout_sec=30.0):
            raise MissionFailed("base/follow_path is not available")
        if self.participant is not None:
            self.participant.hold()
        try:
            with self._cond:
                o = self._odom
                T_om = se2.inverse(self._T_mo)
            if o is None:
                raise MissionFailed("no odometry")
            here = o[1]
            g = FollowPath.Goal(frame_id=self.s.odom_frame, mode=FollowPath.Goal.MODE_SMOOTH_DRIVER,
                                max_speed=self.s.creep_speed if creep else self.s.speed, max_accel=self.s.accel,
                                max_lat_accel=self.s.accel, max_lat_jerk=1.0, max_yaw_rate=self.s.yaw_rate,
                                allow_contact=creep)
            pts = [Pose2D(x=float(here[0]), y=float(here[1]), theta=float(here[2]))]
            th_end = here[2] if heading is None else se2.wrap(heading - self._T_mo[2])
            for k, p in enumerate(points_map):
                q = se2.compose(T_om, np.array([p[0], p[1], 0.0]))
                if float(np.hypot(q[0] - pts[-1].x, q[1] - pts[-1].y)) < 0.02:
                    continue
                th = here[2] + (th_end - here[2]) * (k + 1) / len(points_map) if heading is not None else here[2]
                pts.append(Pose2D(x=float(q[0]), y=float(q[1]), theta=float(se2.wrap(th))))
            if len(pts) < 2:
                return None
            g.points = pts
            g.heading_mode = FollowPath.Goal.HEADING_INTERPOLATE if heading is not None else FollowPath.Goal.HEADING_FIXED
            h = self._send(self.follow, g, f"leg {what}")
        finally:
            if self.participant is not None:
                self.participant.release()
        return self._result(h, self.s.leg_timeout, f"leg {what}", gh)

    def do_rotate(self, gh, angle: float, what: str) -> FollowPath.Result:
        """Turn in place by ``angle`` (the sim held until the base accepted it)."""
        if self.participant is not None:
            self.participant.hold()
        try:
            g = FollowPath.Goal(frame_id=self.s.odom_frame, mode=FollowPath.Goal.MODE_ROTATE, rotate_angle=float(angle),
                                max_speed=self.s.speed, max_accel=self.s.accel, max_lat_accel=self.s.accel,
                                max_lat_jerk=1.0, max_yaw_rate=self.s.yaw_rate)
            h = self._send(self.follow, g, f"turn {what}")
        finally:
            if self.participant is not None:
                self.participant.release()
        return self._result(h, self.s.leg_timeout, f"turn {what}", gh)

    def _feedback(self, gh, level: str, route: List[str], leg: int, name: str) -> None:
        gh.publish_feedback(GoTo.Feedback(level=level, route=list(route), current_leg=int(leg), current_leg_name=name))

    def _publish_route(self, frames, route) -> None:
        msg = Path()
        msg.header.frame_id = self.s.map_frame
        msg.header.stamp = self.get_clock().now().to_msg()
        X = self.pose_map()
        pts = [X[:2]]
        for st in route.stations[1:]:
            f = frames.get(st.hall)
            if f is not None:
                pts.append(f.point(st.at))
        if route.goal_door and route.goal_room:
            door = self._door(frames, route.goal_door)
            pts.append(M.goal_pose(door, self.plan.rooms[route.goal_room].goal_depth)[:2])
        for p in pts:
            ps = PoseStamped()
            ps.header = msg.header
            ps.pose.position.x, ps.pose.position.y = float(p[0]), float(p[1])
            ps.pose.orientation.w = 1.0
            msg.poses.append(ps)
        self.route_pub.publish(msg)

    def _door(self, frames, door_id: str) -> M.DoorGoal:
        found = M.doors_from_objects(self._objects())
        if door_id in found:
            return found[door_id]
        return M.predicted_door(self.plan, frames, door_id)

    # ------------------------------------------------------------------ the mission
    def _on_goal(self, goal) -> GoalResponse:
        if goal.use_pose:
            p = goal.pose
            if not all(math.isfinite(v) for v in (p.x, p.y, p.theta)):
                self.diag.reject("bad_pose", f"({p.x}, {p.y}, {p.theta})")
                return GoalResponse.REJECT
        elif goal.place not in self.plan.places():
            # accepted, so the result can say why and suggest names (counted here)
            self.diag.reject("unknown_place", goal.place[:80])
        if self._busy.locked():
            self.diag.reject("busy", "a mission is running")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _work(self, gh):
        """A mission, in its worker thread (ThreadedGoals): the result, and the outcome noted on ``gh``."""
        res, ok = self._run_mission(gh)
        if ok:
            gh.succeed()
        elif gh.is_cancel_requested:
            gh.canceled()
        else:
            gh.abort()
        return res

    def _run_mission(self, gh):
        res = GoTo.Result()
        if not self._busy.acquire(blocking=False):
            res.message = "a mission is running"
            return res, False
        try:
            self.missions += 1
            self.diag.set_value("missions", self.missions)
            ok, msg, route = self._mission(gh)
        except MissionFailed as e:
            ok, msg, route = False, str(e), []
        except Exception as e:              # a bug must not take the node down mid-mission
            self.get_logger().error(f"mission failed: {type(e).__name__}: {e}")
            ok, msg, route = False, f"internal error: {type(e).__name__}: {e}", []
        finally:
            self._busy.release()
        res.success, res.message, res.route = ok, msg, list(route)
        try:
            X = self.pose_map()
            res.final_pose = Pose2D(x=float(X[0]), y=float(X[1]), theta=float(X[2]))
        except MissionFailed:
            pass
        self.get_logger().info(f"go_to {'succeeded' if ok else 'failed'}: {msg}")
        return res, ok

    def _mission(self, gh):
        g = gh.request
        self._wait(lambda: self._odom is not None, 60.0, "odometry")
        if g.use_pose:
            goal = None                     # resolved per replan: the pose's station in the plan
        else:
            goal = g.place
        with self._cond:
            no_frame = self._map is None or not self._map.frames
        if self.s.use_worldmodel and no_frame:
            self._feedback(gh, "path", [], 0, "sense at the start (F_0 = map)")
            self.do_sense(gh, what="start")
        hall = self.plan.start.hall
        self._obstacles = []
        self._along = 1.0                    # the direction of travel along the current hall (+1 / -1)
        if self._inside is not None:         # the last mission ended in a room: out through its door
            room, door_id, hall = self._inside
            if not g.use_pose and goal == room:
                return True, f"already in {room} (through {door_id})", []
            hall = self._leave_room(gh, room, door_id, hall)
        taken: List[str] = []
        for attempt in range(self.s.max_replans + 1 + len(self.plan.doors)):
            if gh.is_cancel_requested:
                return False, "canceled", taken
            frames = self._frames()
            X = self.pose_map()
            at, _ = frames[hall].locate(X)
            at = min(max(at, 0.0), frames[hall].length)
            if g.use_pose:
                goal = self._pose_station(frames, np.array([g.pose.x, g.pose.y]))
            try:
                route = plan_route(self.plan, (hall, at), goal, frozenset(self.closed_doors))
            except NoRoute as e:
                return False, f"no route: {e.reason}", taken
            taken = list(route.halls)
            self.get_logger().info(f"route: {route.describe()}")
            self._feedback(gh, "building", route.halls, 0, " -> ".join(route.halls))
            self._feedback(gh, "hall", [f"{st.kind}:{st.id}@{st.hall}:{st.at:.2f}" for st in route.stations], 0, "")
            self._publish_route(frames, route)
            try:
                hall = self._follow_route(gh, route, g, hall)
                return True, self._arrival_text(route, g), taken
            except Replan as r:
                if r.closed_door:
                    self.closed_doors.add(r.closed_door)
                    self.get_logger().warning(f"replan: {r.why}")
                else:
                    self.replans += 1
                    self.diag.set_value("replans", self.replans)
                    self.get_logger().warning(f"replan {self.replans}: {r.why}")
                    if self.replans > self.s.max_replans:
                        return False, f"gave up after {self.s.max_replans} replans: {r.why}", taken
                hall = getattr(r, "hall", hall)
        return False, "gave up: too many replans", taken

    def _pose_station(self, frames, xy):
        """A pose goal as (hall, at): the nearest hall axis in map."""
        best = None
        for f in frames.values():
            at, lat = f.locate(xy)
            a = min(max(at, 0.0), f.length)
            d = math.hypot(at - a, lat)
            if best is None or d < best[0]:
                best = (d, f.id, a)
        return (best[1], best[2])

    def _arrival_text(self, route, g) -> str:
        X = self.pose_map()
        where = route.goal_room or route.goal_door or (g.place if not g.use_pose else "the pose")
        return (f"arrived at {where} via {' -> '.join(route.halls)}"
                + (f" through {route.goal_door}" if route.goal_door else "")
                + f"; pose in map ({X[0]:.3f}, {X[1]:.3f}, {math.degrees(X[2]):.1f} deg)")

    def _check_leg(self, r, what: str, hall: str) -> None:
        if r is None:
            return
        if r.outcome == FollowPath.Result.OUTCOME_SUCCEEDED:
            return
        if r.outcome == FollowPath.Result.OUTCOME_CANCELED:
            raise MissionFailed("canceled")
        why = r.message
        if r.outcome == FollowPath.Result.OUTCOME_OBSTRUCTED:
            self._remember_obstacle(r.message)
        with self._cond:
            es = self._estop
        if es is not None and es.active:
            why = f"e-stop: {es.reason_text}"
            if self.reset_estop.wait_for_service(timeout_sec=10.0):
                fut = self.reset_estop.call_async(Trigger.Request())
                ev = threading.Event()
                fut.add_done_callback(lambda _f: ev.set())
                ev.wait(10.0)
        e = Replan(f"{what}: {why}")
        e.hall = hall
        raise e

    def _follow_route(self, gh, route, g, hall: str) -> str:
        stations = route.stations
        leg = 0
        for k, st in enumerate(stations[1:], start=1):
            if st.hall != hall:             # the other end of a junction: cross to the next hall
                frames = self._frames()
                p = frames[st.hall].point(st.at)
                leg += 1
                self._feedback(gh, "path", route.halls, leg, f"junction {st.id}: into {st.hall}")
                r = self.do_leg(gh, [p], frames[st.hall].heading if self._ahead(stations, k) >= 0
                                else frames[st.hall].heading + math.pi, f"{leg} (into {st.hall})")
                self._check_leg(r, f"junction {st.id}", hall)
                hall = st.hall
                self.do_sense(gh, what=f"junction {st.id}")
                continue
            if st.kind == "door":           # where the door is found (else the sketch's), each leg anew
                def target(h=hall, d=st.id):
                    frames = self._frames()
                    return frames[h].locate(self._door(frames, d).centre)[0]
            else:
                def target(a=st.at):
                    return a
            leg = self._drive_along(gh, route, hall, target, leg, st)
            if st.kind == "door":
                self._pass_door(gh, route, hall, st.id, leg)
                return hall
            if st.kind == "pose" and g.use_pose:
                leg += 1
                self._feedback(gh, "path", route.halls, leg, "to the pose")
                p = np.array([g.pose.x, g.pose.y])
                r = self.do_leg(gh, [p], float(g.pose.theta), f"{leg} (the pose)")
                self._check_leg(r, "the pose", hall)
                return hall
        return hall

    def _ahead(self, stations, k) -> float:
        """Direction of travel along station k's hall: +1 toward larger at, -1 smaller."""
        for st in stations[k + 1:]:
            if st.hall == stations[k].hall:
                return 1.0 if st.at >= stations[k].at else -1.0
        return 1.0

    def _drive_along(self, gh, route, hall: str, target_of, leg: int, st) -> int:
        """Legs along ``hall``'s centreline to ``target_of()`` (re-evaluated after every stop: a
        door found on the way moves it), sensing after each."""
        for _ in range(200):
            target = target_of()
            frames = self._frames()
            f = frames[hall]
            X = self.pose_map()
            at, lat = f.locate(X)
            if abs(target - at) < 0.05 and abs(lat) < 0.1:
                return leg
            sgn = 1.0 if target >= at else -1.0
            self._along = sgn
            heading = f.heading if sgn > 0 else se2.wrap(f.heading + math.pi)
            with self._cond:
                cov = self._pose_cov.copy()
            spacing, even = M.leg_spacing(M.sense_spacing(cov, heading, self.odo_settings, self.path_s),
                                          f.found or not self.s.use_worldmodel, self.path_s)
            nxt = M.next_stop(at, target, spacing, self.path_s, even=even)
            walls, pts = M.walls_and_points(self._objects(), self._points())
            lateral, clr = M.clear_lateral(f, X, nxt, walls, pts + list(self._obstacles), self.path_s)
            leg += 1
            name = f"{hall} at {nxt:.2f} m" + (f" ({st.kind} {st.id})" if nxt == target else "")
            self._feedback(gh, "path", route.halls, leg, name)
            # the heading is kept: the sonar scans swing it +-25 deg and back (scan_alternate)
            r = self.do_leg(gh, [f.point(nxt, lateral)], None, f"{leg} ({name})")
            self._check_leg(r, f"leg to {name}", hall)
            self.do_sense(gh, what=name)
            if nxt == target:
                return leg
        raise MissionFailed(f"did not reach {target_of():.2f} m along {hall}")

    def _pass_door(self, gh, route, hall: str, door_id: str, leg: int) -> None:
        frames = self._frames()
        door = self._door(frames, door_id)
        f = frames[hall]
        if self.s.use_worldmodel:
            if not door.found:              # look at where the sketch says it is
                self.do_sense(gh, pans=self._door_pans(door), what=f"looking for {door_id}")
                door = self._door(self._frames(), door_id)
            if not door.found:              # from beside it along the hall (M.look_aside_at)
                leg = self._look_aside(gh, route, hall, door_id, door, leg)
                door = self._door(self._frames(), door_id)
            if door.found:
                X = self.pose_map()
                at_d = f.locate(door.centre)[0]
                at, lat = f.locate(X)
                if abs(at - at_d) > self.s.door_realign or abs(lat) > 0.1:
                    leg += 1
                    self._feedback(gh, "path", route.halls, leg, f"in front of {door_id}")
                    r = self.do_leg(gh, [f.point(at_d)], None, f"{leg} (in front of {door_id})")
                    self._check_leg(r, f"in front of {door_id}", hall)
                    self.do_sense(gh, pans=self._door_pans(door), what=f"in front of {door_id}")
                    door = self._door(self._frames(), door_id)
                elif door.state == M.STATE_UNKNOWN:
                    self.do_sense(gh, pans=self._door_pans(door), what=f"{door_id} state")
                    door = self._door(self._frames(), door_id)
        if door.state == M.STATE_CLOSED:
            e = Replan(f"{door_id} is closed (sensed: sonar echoes from its panel)", closed_door=door_id)
            e.hall = hall
            raise e
        room = self.plan.doors[door_id].leads_to
        depth = self.plan.rooms[room].goal_depth if room in self.plan.rooms else 1.0
        pts = M.door_path(door, depth, self.path_s)
        if self.s.use_worldmodel and self.s.sense_at_approach:
            # the last views before the room from its doorstep: from the hall's centreline the
            # lateral move to the door and the room's depth were one stretch on odometry alone
            # (t_junction seed 10: 2.35 m, a 3.1 deg slip, 10.3 cm at the goal)
            leg += 1
            self._feedback(gh, "path", route.halls, leg, f"to the doorstep of {door_id}")
            r = self.do_leg(gh, pts[:1], None, f"{leg} (doorstep of {door_id})", creep=True)
            self._check_leg(r, f"doorstep of {door_id}", hall)
            self.do_sense(gh, what=f"doorstep of {door_id}", sonar=False)
            door = self._door(self._frames(), door_id)
            if door.state == M.STATE_CLOSED:
                e = Replan(f"{door_id} is closed (sensed from its doorstep)", closed_door=door_id)
                e.hall = hall
                raise e
            pts = M.door_path(door, depth, self.path_s)[1:]
        elif self.s.use_worldmodel and self._last_sense_turned and self.s.resense_before_door:
            # the door stop's sonar scan turned the base after its views: that turn's slip is in
            # odometry only; views again (no scan) tie the pose to the door's edges before passing
            self.do_sense(gh, pans=self._door_pans(door), what=f"before {door_id}", sonar=False)
            door = self._door(self._frames(), door_id)
            pts = M.door_path(door, depth, self.path_s)
        leg += 1
        self._feedback(gh, "path", route.halls, leg, f"through {door_id} ({M.STATE_NAMES[door.state]}) into {room}")
        # the heading is kept through the doorway (a turn in place slips; the base is omnidirectional)
        r = self.do_leg(gh, pts, None, f"{leg} (through {door_id})", creep=True)
        if r is not None and r.outcome != FollowPath.Result.OUTCOME_SUCCEEDED:
            # blocked in the doorway: treat the door as closed for this mission, back out, replan
            self._check_leg_quiet()
            self.do_leg(gh, [f.point(f.locate(door.centre)[0])], None, f"{leg} (back out of {door_id})")
            e = Replan(f"{door_id}: could not pass ({r.message})", closed_door=door_id)
            e.hall = hall
            raise e
        self._inside = (room, door_id, hall)
        # in the room: turn in place to face in (the goal pose's heading)
        turn = se2.wrap(math.atan2(door.normal[1], door.normal[0]) - self.pose_map()[2])
        if abs(turn) > math.radians(2.0):
            self._feedback(gh, "path", route.halls, leg + 1, f"face into {room}")
            self._check_leg(self.do_rotate(gh, turn, f"{leg + 1} (face into {room})"), f"turn in {room}", hall)

    def _look_aside(self, gh, route, hall: str, door_id: str, door: M.DoorGoal, leg: int) -> int:
        """Sense a door not found from in front of it from ``door_look_aside`` past it along the
        hall (M.look_aside_at), looking back at it; back to this stop when it is still not found."""
        frames = self._frames()
        f = frames[hall]
        X = self.pose_map()
        at, lat = f.locate(X)
        at_d = f.locate(door.centre)[0]
        look = M.look_aside_at(f, at_d, self._along, self.s.door_look_aside)
        if look is None:
            return leg
        walls, pts = M.walls_and_points(self._objects(), self._points())
        lateral, _clr = M.clear_lateral(f, X, look, walls, pts + list(self._obstacles), self.path_s)
        leg += 1
        name = f"beside {door_id}: {hall} at {look:.2f} m"
        self._feedback(gh, "path", route.halls, leg, name)
        self._check_leg(self.do_leg(gh, [f.point(look, lateral)], None, f"{leg} ({name})"), name, hall)
        self.do_sense(gh, pans=self._door_pans(door), what=f"looking for {door_id} from beside it")
        if not self._door(self._frames(), door_id).found:
            leg += 1
            name = f"back to {hall} at {at:.2f} m"
            self._feedback(gh, "path", route.halls, leg, name)
            self._check_leg(self.do_leg(gh, [f.point(at, lat)], None, f"{leg} ({name})"), name, hall)
        return leg

    def _leave_room(self, gh, room: str, door_id: str, hall: str) -> str:
        """Out of ``room`` the way the robot came in: by guarded creep back through ``door_id`` (its
        centre, then the hall's centreline in front of it), the heading kept; then a sense in the
        hall. Returns the hall. A blocked doorway ends the mission (there is no other way out known)."""
        frames = self._frames()
        door = self._door(frames, door_id)
        f = frames[hall]
        out = f.point(f.locate(door.centre)[0])
        self._feedback(gh, "path", [hall], 0, f"out of {room} through {door_id}")
        r = self.do_leg(gh, [door.centre, out], None, f"0 (out of {room} through {door_id})", creep=True)
        if r is not None and r.outcome != FollowPath.Result.OUTCOME_SUCCEEDED:
            self._check_leg_quiet()
            raise MissionFailed(f"could not leave {room} through {door_id}: {r.message}")
        self._inside = None
        self.do_sense(gh, what=f"out of {room}")
        return hall

    def _remember_obstacle(self, message: str) -> None:
        """The base's sonar guard stopped a leg: the echo it reported, in map, joins the points the
        next legs keep the robot's radius + margin from (the world model need not have seen it:
        stereo sees a post's silhouette, which moves with the viewpoint)."""
        from mobi_base.safety import guard_obstacle, parse_guard_text
        g = parse_guard_text(message)
        if g is None:
            return
        p = guard_obstacle(g[0], g[1], g[2], self._sonar_angles, self._body_radius)
        if p is None:
            return
        q = se2.compose(self.pose_map(), [p[0], p[1], 0.0])[:2]
        self._obstacles.append(q)
        self.get_logger().info(f"obstacle from the sonar guard (sonar_{g[0]}) at ({q[0]:.2f}, {q[1]:.2f}) in map: "
                               f"the next legs keep clear of it")

    def _check_leg_quiet(self) -> None:
        with self._cond:
            es = self._estop
        if es is not None and es.active and self.reset_estop.wait_for_service(timeout_sec=10.0):
            fut = self.reset_estop.call_async(Trigger.Request())
            ev = threading.Event()
            fut.add_done_callback(lambda _f: ev.set())
            ev.wait(10.0)

    def _door_pans(self, door: M.DoorGoal) -> List[float]:
        X = self.pose_map()
        b = se2.wrap(math.atan2(door.centre[1] - X[1], door.centre[0] - X[0]) - X[2])
        lo, hi = self.pan_limits
        base = list(self.s.pan_angles)
        extra = [min(max(b + d, lo), hi) for d in self.s.door_pans]
        return base + [p for p in extra if all(abs(p - q) > 0.2 for q in base)]

    def destroy_node(self):
        if self._held_node is not None:
            self._held_node.destroy_node()
            self._held_node = None
        return super().destroy_node()


def main(args=None) -> None:
    sys.exit(run_node(PlannerNode, args=args, multithreaded=False))


if __name__ == "__main__":
    main()
