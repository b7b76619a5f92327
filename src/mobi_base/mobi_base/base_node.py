"""The onboard base node (node name ``base``): wheels, odometry, cmd_vel, new frames.

Conversions only; the math is in :mod:`mobi_base.kinematics`, :mod:`mobi_base.odometry` and
:mod:`mobi_base.velocity_limits`. Runs on sim time (``use_sim_time: true`` in config/base.yaml).

Inputs
  ``wheels/state``  sensor_msgs/JointState — encoder angles [rad] of the wheels named in robot.yaml
                    (any order, extra joints ignored). Rejected (counted on /diagnostics): missing
                    wheel names, positions shorter than names, non-finite angles, a stamp not newer
                    than the previous one, an implausible jump (> 2 · wheel_max_speed · dt + 0.1 rad;
                    the reference is then reset and that motion is lost).
  ``cmd_vel``       geometry_msgs/TwistStamped in base_link (empty frame_id accepted) — rejected when
                    non-finite or in another frame. The watchdog runs on arrival time (sim clock).
Outputs
  ``wheels/command`` sensor_msgs/JointState velocities [rad/s] at ``control_rate`` (sim time).
  ``odom``           nav_msgs/Odometry odom -> base_link at up to ``odom_rate``; pose covariance 6x6
                     from the 3x3 (x, y, yaw -> indices 0, 1, 5; z, roll, pitch get ``planar_variance``),
                     twist in base_link with covariance (see Odometry.twist).
  ``/tf``, ``/tf_static`` odom -> base_link and the head's joints with every odom; the sensor frames of
                     the robot description, latched (``publish_tf``; docs/tf.md).
  ``/diagnostics``   counted rejections, watchdog state, active twist source.
Service
  ``base/new_frame`` mobi_interfaces/srv/NewFrame: T_{i-1,i} (x, y, theta, 3x3 covariance) since the
                     previous call, then restarts the accumulation. parent = previous frame name
                     (``first_frame`` initially), child = request name or ``F_<n>``. A request
                     carrying the ``request_id`` of the last one answered is a resend: answered
                     again, unchanged, with no new frame (a lost answer on the link).

Lockstep (``lockstep: true``; docs/lockstep.md): the base is the simulator's lockstep participant.
Each ``wheels/state`` is a tick: the base updates its odometry, handles every input that came in
since the previous tick (cmd_vel, bumpers, sonar, heartbeat: held until the tick, then taken
topic by topic in arrival order), runs one control period at the tick's time and answers with its
``wheels/command`` stamped with the tick's stamp. Its clock is the tick's time (not /clock), so
what it does is the same whatever the machine's load; the control timer is not used.

Onboard autonomy (``self.autonomy``, :mod:`mobi_base.autonomy`, docs/base_autonomy.md): the
``base/follow_path`` action, ``base/estop`` / ``base/reset_estop``, ``bumpers``, ``sonar/range``,
``base/heartbeat``; it plugs into the extension points below.

Extension points (for the trajectory follower, e-stop, guarded moves, link watchdog):
  * ``set_twist_source(source)`` / ``clear_twist_source()``: a :class:`TwistSource` that replaces
    cmd_vel while it is active; the control timer asks it for the body twist each period.
  * ``add_twist_filter(fn)``: ``fn(twist (3,), now) -> twist (3,)`` applied after the source, in order
    (an e-stop gate returns zeros); wheel saturation comes last.
  * ``on_odometry(fn)``: ``fn(pose (3,), cov (3, 3), twist (3,), stamp_s)`` after each accepted encoder step.
  * ``after_answer(fn)``: in lockstep, ``fn()`` once this tick's wheel command is out (a publish no
    answer depends on, as a goal's feedback); at once outside a tick. ``flush_after_answer()`` runs
    what is held now.
"""
from __future__ import annotations

if __name__ == "__main__":               # started as a node process: a SIGINT while importing stops it
    from mobi_common.signals import note_sigint
    note_sigint()

import functools
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, List, Optional, Protocol

import numpy as np
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry as OdometryMsg
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.time import Time
from sensor_msgs.msg import JointState

from mobi_common import authority, tf_frames
from mobi_common.description import DescriptionError, RobotGeometry, load_robot
from mobi_common.tf_pub import TFPublisher, transform_msg
from mobi_common.participant import drive_clock_by_ticks
from mobi_common.node_util import (Diagnostics, SubscriptionWaiter, TickInputs, create_draining_subscription,
                                   declare_settings, helper_node, run_node, take_one)
from mobi_interfaces.msg import AuthorizedTwist, FrameTransform
from mobi_interfaces.srv import NewFrame

from mobi_base import kinematics, topics
from mobi_base.autonomy import BaseAutonomy
from mobi_base.odometry import Odometry, OdometrySettings
from mobi_base.velocity_limits import TwistLimiter, VelocityLimits, stop_latency_bound


@dataclass(frozen=True)
class BaseSettings:
    """Node-level settings of ``base`` (the odometry model is ``odometry.*``, limits ``limits.*``)."""

    robot_description: str = field(default="", metadata={
        "description": "path of robot.yaml; empty = the shipped mobi_common/config/robot.yaml"})
    control_rate: float = field(default=100.0, metadata={
        "description": "rate of the control loop publishing wheels/command [Hz, sim time]"})
    odom_rate: float = field(default=50.0, metadata={
        "description": "maximum rate of odom messages [Hz, sim time]; 0 = one per wheels/state"})
    odom_frame: str = field(default="odom", metadata={"description": "frame id of the odometry origin"})
    base_frame: str = field(default="base_link", metadata={"description": "frame id of the robot body"})
    first_frame: str = field(default="F_0", metadata={
        "description": "name of the frame the first base/new_frame call is relative to"})
    planar_variance: float = field(default=1e-6, metadata={
        "description": "variance given to z, roll, pitch in the 6x6 covariances (flat floor) [m^2, rad^2]"})
    publish_tf: bool = field(default=True, metadata={
        "description": "publish odom->base_link and the head's pan/tilt on /tf with every odom, and the sensor "
                       "frames of the robot description on /tf_static (docs/tf.md)"})
    lockstep: bool = field(default=False, metadata={
        "description": "lockstep participant: answer every wheels/state tick with the wheel command for the "
                       "next period, stamped with the tick (control runs on ticks, not on a timer)"})

    def __post_init__(self):
        if not (math.isfinite(self.control_rate) and self.control_rate > 0):
            raise ValueError(f"control_rate must be positive, got {self.control_rate}")
        if not (math.isfinite(self.odom_rate) and self.odom_rate >= 0):
            raise ValueError(f"odom_rate must be >= 0, got {self.odom_rate}")
        for name in ("odom_frame", "base_frame", "first_frame"):
            if not getattr(self, name):
                raise ValueError(f"{name} must not be empty")
        if not (math.isfinite(self.planar_variance) and self.planar_variance > 0):
            raise ValueError(f"planar_variance must be positive, got {self.planar_variance}")


class TwistSource(Protocol):
    """Something that drives the base instead of cmd_vel (e.g. the path follower)."""

    name: str

    def twist(self, now: float, dt: float) -> Optional[np.ndarray]:
        """Body twist (3,) [m/s, m/s, rad/s] in base_link for this control period; None = finished
        (the node falls back to cmd_vel, which starts stopped)."""


def yaw_to_quaternion(yaw: float):
    """(x, y, z, w) of a rotation by yaw [rad] about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


_COV3_IN_6 = np.array([0, 1, 5, 6, 7, 11, 30, 31, 35])     # (x, y, yaw) block in a row-major 6x6
_PLANAR_IN_6 = np.array([14, 21, 28])                        # z, roll, pitch diagonal


def pose_cov_6x6(c3: np.ndarray, planar_variance: float) -> np.ndarray:
    """Row-major 6x6 (x, y, z, roll, pitch, yaw) as a float64 (36,) array (what a message's
    covariance field takes without a per-element check) from the 3x3 over (x, y, yaw)."""
    c6 = np.zeros(36)
    c6[_COV3_IN_6] = np.asarray(c3, dtype=float).reshape(9)
    c6[_PLANAR_IN_6] = planar_variance
    return c6


def _stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


class BaseNode(Node):
    """Node ``base``; see the module docstring for its interface."""

    def __init__(self, **kwargs):
        super().__init__("base", **kwargs)
        self.settings = declare_settings(self, BaseSettings)
        self.odom_settings = declare_settings(self, OdometrySettings, prefix="odometry.")
        self.limits = declare_settings(self, VelocityLimits, prefix="limits.")
        self.authority = declare_settings(self, authority.AuthoritySettings, prefix="authority.")
        self.verifier = None
        if self.authority.enabled:
            try:
                self.verifier = authority.Verifier(authority.load_key(self.authority.key_file))
            except authority.CommandKeyError as e:
                raise ValueError(f"authority.key_file: {e}") from None
        try:
            robot = load_robot(self.settings.robot_description or None)
        except DescriptionError as e:
            raise ValueError(str(e)) from None
        self.geom = RobotGeometry.from_description(robot)
        self._k_inv = kinematics.inverse_matrix(self.geom)
        self.wheel_names = list(robot["wheels"]["names"])
        self.odometry = Odometry(self.geom, self.odom_settings)
        self.limiter = TwistLimiter(self.limits)
        self.diag = Diagnostics(self, "base")

        self._source: Optional[TwistSource] = None
        self._filters: List[Callable[[np.ndarray, float], np.ndarray]] = []
        self._odom_listeners: List[Callable] = []
        self._last_wheel_stamp: Optional[float] = None
        self._last_odom_pub: Optional[float] = None
        self._last_control: Optional[float] = None
        self._frame_parent = self.settings.first_frame
        self._frame_count = 0
        self._last_frame_answer = None         # (request_id, response) of the last frame opened with an id
        self.last_twist = np.zeros(3)          # body twist last sent (after filters, saturation)
        self.last_wheel_command = np.zeros(3)

        self.cmd_pub = self.create_publisher(JointState, topics.WHEELS_COMMAND, topics.WHEELS_COMMAND_QOS)
        self.odom_pub = self.create_publisher(OdometryMsg, topics.ODOM, topics.ODOM_QOS)
        self._odom_msg = OdometryMsg()
        self._odom_msg.header.frame_id = self.settings.odom_frame
        self._odom_msg.child_frame_id = self.settings.base_frame
        self._odom_tf = None                   # the odom -> base_link transform, refilled per odom
        self._cmd_msg = JointState(name=list(self.wheel_names))
        self._robot = robot
        self.tf = None
        self._tick_node = None                 # lockstep: holds the tick and input subscriptions (not spun)
        self.tick_inputs = TickInputs()
        #: lockstep: inputs no answer depends on, handled after the answer (the head's joints, for /tf)
        self.after_answer_inputs = TickInputs()
        if self.settings.publish_tf:
            self.tf = TFPublisher(self, static=tf_frames.static_frames(robot, self.settings.base_frame))
            if self.settings.lockstep:         # not an executor turn per head state: taken at the tick
                self.after_answer_inputs.add(self._held_subscription(JointState, topics.PAN_TILT_STATE,
                                                                     topics.PAN_TILT_STATE_QOS), self._on_pan_tilt)
            else:
                self.create_subscription(JointState, topics.PAN_TILT_STATE, self._on_pan_tilt,
                                         topics.PAN_TILT_STATE_QOS)
        self._wheel_names_seen = None          # joint names of the last wheels/state and their indices
        self._wheel_idx = None
        self._tick_now: Optional[float] = None  # lockstep: the time of the tick handled [s] (= the clock)
        self._after_answer: list = []          # lockstep: publishes no answer depends on (after_answer)
        self._in_tick = False
        self._last_tick_ns = None              # lockstep: stamp [ns] of the tick last answered
        self.ticks_answered = 0
        if self.settings.lockstep:
            drive_clock_by_ticks(self)
        if self.settings.lockstep:
            # ticks: waited for and taken in a loop of their own (an executor turn every few ticks,
            # TICK_SLICE_S, not one per tick: an rclpy executor turn costs more than a tick)
            self._tick_sub = self._tick_helper().create_subscription(
                JointState, self.resolve_topic_name(topics.WHEELS_STATE), lambda m: None, topics.WHEELS_STATE_QOS)
            self._tick_waiter = SubscriptionWaiter(self, [self._tick_sub])
            self.create_timer(0.0, self._tick_loop, clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            # wheel states come in bursts from a sim at rate 0: take every queued one per executor turn
            create_draining_subscription(self, JointState, topics.WHEELS_STATE, self._on_wheels,
                                         topics.WHEELS_STATE_QOS)
        self._cmd_vel_listeners: List[Callable[[TwistStamped], None]] = []
        self.create_input_subscription(TwistStamped, topics.CMD_VEL, self._on_cmd_vel, topics.CMD_VEL_QOS)
        if self.verifier is not None:
            self.create_input_subscription(AuthorizedTwist, topics.CMD_VEL_AUTHORIZED, self._on_authorized_twist,
                                           topics.CMD_VEL_QOS)
        self.diag.set_value("command_authority", "on" if self.verifier is not None else "off")
        self.create_service(NewFrame, topics.NEW_FRAME, self._on_new_frame)
        if not self.settings.lockstep:
            self.create_timer(1.0 / self.settings.control_rate, self._control)
        self.diag.set_value("lockstep", self.settings.lockstep)
        self.diag.set_value("twist_source", "cmd_vel")
        bound = stop_latency_bound(self.limits, self.geom)
        self.diag.set_value("stop_latency_bound_s", f"{bound:.3f}")
        if bound > 0.5:
            self.get_logger().warning(f"limits.*: the robot may need {bound:.2f} s > 0.5 s to stop after "
                                      f"cmd_vel falls silent (lower max_speed/max_yaw_rate or cmd_timeout)")
        self.get_logger().info(
            f"base up: wheels {self.wheel_names}, control {self.settings.control_rate:g} Hz, "
            f"odometry k_r={self.odom_settings.k_r:g} q={self.odom_settings.q:g} k_phi={self.odom_settings.k_phi:g} "
            f"k_xy_phi={self.odom_settings.k_xy_phi:g}")
        # onboard autonomy: base/follow_path, bumper e-stop, guarded creep, sonar guard, link watchdog
        self.autonomy = BaseAutonomy(self)

    # ---- extension points ------------------------------------------------------------------
    def set_twist_source(self, source: TwistSource) -> None:
        """Let ``source`` drive the base (replacing cmd_vel) until it returns None or is cleared."""
        self._source = source
        self.diag.set_value("twist_source", getattr(source, "name", type(source).__name__))

    def clear_twist_source(self) -> None:
        """Back to cmd_vel; the limiter starts from the last twist sent and, without fresh
        commands, the watchdog ramps it down."""
        self._source = None
        self.limiter.output = self.last_twist.copy()
        self.diag.set_value("twist_source", "cmd_vel")

    def create_input_subscription(self, msg_type, topic: str, callback: Callable, qos):
        """An input of the base. Free running: a draining subscription (every queued message per
        executor turn). Lockstep: its messages are held and handled at the next tick, before the
        control period (:class:`TickInputs`), so the answer does not depend on arrival timing."""
        if not self.settings.lockstep:
            return create_draining_subscription(self, msg_type, topic, callback, qos)
        sub = self._held_subscription(msg_type, topic, qos)
        self.tick_inputs.add(sub, callback)
        return sub

    def _held_subscription(self, msg_type, topic: str, qos):
        """Lockstep: a subscription on the helper node, its messages held until the tick takes them."""
        # the queue must hold a period's burst (a sonar batch is 24 readings)
        deep = QoSProfile(history=qos.history, depth=max(int(qos.depth), self.TICK_INPUT_DEPTH),
                          reliability=qos.reliability, durability=qos.durability)
        return self._tick_helper().create_subscription(msg_type, self.resolve_topic_name(topic),
                                                       lambda m: None, deep)

    #: lockstep: queue depth of the inputs held until the tick
    TICK_INPUT_DEPTH = 200

    def _tick_helper(self) -> Node:
        """Lockstep: the node that holds the tick and input subscriptions; no executor spins it."""
        if self._tick_node is None:
            self._tick_node = helper_node(self, "lockstep")
        return self._tick_node

    #: lockstep: the tick loop gives the executor a turn (goals, services) after TICK_SLICE_S of wall
    #: time once it has handled TICK_TURN_TICKS ticks or no tick came for TICK_IDLE_S (the simulation
    #: is held: perhaps waiting for what the executor serves), and after TICK_SLICE_MAX_S in any case.
    #: A turn costs more CPU than a tick: on a loaded machine, where ticks come slowly, a turn per
    #: TICK_SLICE_S would be more than one per tick.
    TICK_SLICE_S = 0.01
    TICK_TURN_TICKS = 5
    TICK_IDLE_S = 0.04
    TICK_SLICE_MAX_S = 0.05

    def _tick_loop(self) -> None:
        """Lockstep: wait for ticks and answer them, until the executor's turn (see TICK_SLICE_S)."""
        start = last = time.monotonic()
        n = 0
        try:
            while self.context.ok():
                now = time.monotonic()
                if n >= self.TICK_TURN_TICKS:
                    end = start + self.TICK_SLICE_S
                else:
                    end = min(start + self.TICK_SLICE_MAX_S, max(start + self.TICK_SLICE_S, last + self.TICK_IDLE_S))
                left = end - now
                if left <= 0:
                    return
                # one tick per wake-up: a tick still queued wakes the next wait at once (no empty take)
                if self._tick_waiter.wait_ready(left):
                    msg = take_one(self._tick_sub)
                    if msg is not None:
                        self._on_wheels(msg)
                        n += 1
                        last = time.monotonic()
        except RuntimeError:
            if self.context.ok():
                raise                           # shutting down under a take: the executor ends the spin

    def add_twist_filter(self, fn: Callable[[np.ndarray, float], np.ndarray]) -> None:
        self._filters.append(fn)

    def on_odometry(self, fn: Callable) -> None:
        self._odom_listeners.append(fn)

    def on_cmd_vel(self, fn: Callable[[TwistStamped], None]) -> None:
        """``fn(msg)`` sees every cmd_vel message (valid or not) before the limiter takes it."""
        self._cmd_vel_listeners.append(fn)

    # ---- inputs ------------------------------------------------------------------------------
    def _now(self) -> float:
        if self._tick_now is not None:         # lockstep: the clock is the last tick's time
            return self._tick_now
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_cmd_vel(self, msg: TwistStamped) -> None:
        if self.verifier is not None:      # not even link activity: a stranger must not keep the link alive
            self.diag.reject("cmd_vel_unauthorized", "plain cmd_vel refused: command authority is on "
                             f"(send signed {topics.CMD_VEL_AUTHORIZED}; docs/authority.md)")
            return
        self._accept_cmd_vel(msg)

    def _on_authorized_twist(self, msg) -> None:
        reason = authority.check_twist(self.verifier, msg)
        if reason:
            self.diag.reject("cmd_vel_unauthorized", f"{topics.CMD_VEL_AUTHORIZED}: {reason}")
            return
        self._accept_cmd_vel(msg.twist)

    def _stale(self, stamp) -> str:
        """Why a command stamped ``stamp`` is stale after a link loss (safety.LinkWatchdog.stale), or ""."""
        autonomy = getattr(self, "autonomy", None)
        return "" if autonomy is None else autonomy.watchdog.stale(_stamp_s(stamp))

    def authorize_goal(self, goal) -> bool:
        """A follow_path goal may run: authority off, or signed with the run's key, and not sent before
        the last link loss (else counted)."""
        if self.verifier is not None:
            reason = authority.check_goal(self.verifier, goal)
            if reason:
                self.diag.reject("goal_unauthorized", f"follow_path goal refused: {reason}")
                return False
        reason = self._stale(goal.start_time)
        if reason:
            self.diag.reject("command_stale", f"follow_path goal refused: {reason}")
            return False
        return True

    def _accept_cmd_vel(self, msg: TwistStamped) -> None:
        reason = self._stale(msg.header.stamp)
        if reason:
            self.diag.reject("command_stale", f"cmd_vel refused: {reason}")
            return
        for fn in self._cmd_vel_listeners:
            fn(msg)
        t = msg.twist
        v = np.array([t.linear.x, t.linear.y, t.angular.z], dtype=float)
        if not np.all(np.isfinite([t.linear.x, t.linear.y, t.linear.z,
                                   t.angular.x, t.angular.y, t.angular.z])):
            self.diag.reject("cmd_vel_non_finite", f"twist {v}")
            return
        if msg.header.frame_id not in ("", self.settings.base_frame):
            self.diag.reject("cmd_vel_frame", f"frame_id '{msg.header.frame_id}' is not "
                             f"'{self.settings.base_frame}'")
            return
        self.limiter.command(v, self._now())

    def _on_wheels(self, msg: JointState) -> None:
        names = msg.name
        if names == self._wheel_names_seen:    # the same joint order as the last state: the same indices
            idx = self._wheel_idx
        else:
            try:
                idx = [list(names).index(n) for n in self.wheel_names]
            except ValueError:
                self.diag.reject("wheels_names", f"names {list(msg.name)} lack {self.wheel_names}")
                return
            self._wheel_names_seen, self._wheel_idx = list(names), idx
        position = msg.position
        if len(position) != len(names):
            self.diag.reject("wheels_length", f"{len(msg.position)} positions for {len(msg.name)} names")
            return
        values = [position[i] for i in idx]
        if not all(map(math.isfinite, values)):
            self.diag.reject("wheels_non_finite", f"angles {np.array(values, dtype=float)}")
            return
        angles = np.array(values, dtype=float)
        stamp = _stamp_s(msg.header.stamp)
        if self.settings.lockstep:
            self._on_tick(msg, angles, stamp)
            return
        self._odometry_step(msg, angles, stamp)

    def _on_tick(self, msg: JointState, angles: np.ndarray, stamp: float) -> None:
        """Lockstep: odometry, the inputs since the last tick, one control period, the answer."""
        t_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        last = self._last_tick_ns
        if last is not None:
            if t_ns == last:                   # the same tick again (sent while participants join)
                self.cmd_pub.publish(self._cmd_msg)
                return
            if t_ns < last:
                self.diag.reject("wheels_out_of_order", f"tick {stamp:.6f} before {last * 1e-9:.6f}")
                return
        self.get_clock().set_ros_time_override(Time(nanoseconds=t_ns, clock_type=ClockType.ROS_TIME))
        self._tick_now = t_ns * 1e-9           # what the clock now reads, without a Time object per call
        self._in_tick = True                   # odom, feedback: out after the answer (after_answer)
        try:
            self._odometry_step(msg, angles, stamp)
            self._last_tick_ns = t_ns
            self.tick_inputs.handle()
            self._control(msg.header.stamp)
        finally:
            self._in_tick = False
        self.ticks_answered += 1
        self.flush_after_answer()
        self.after_answer_inputs.handle()

    def after_answer(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` (a publish no answer depends on: a goal's feedback) once this tick's answer
        is out, off the lockstep's critical path; at once outside a tick."""
        if self._in_tick:
            self._after_answer.append(fn)
        else:
            fn()

    def flush_after_answer(self) -> None:
        """Run what ``after_answer`` holds, now."""
        later, self._after_answer = self._after_answer, []
        for fn in later:
            fn()

    def _odometry_step(self, msg: JointState, angles: np.ndarray, stamp: float) -> None:
        if self._last_wheel_stamp is not None and stamp <= self._last_wheel_stamp:
            self.diag.reject("wheels_out_of_order",
                             f"stamp {stamp:.6f} not after {self._last_wheel_stamp:.6f}")
            return
        dt = None if self._last_wheel_stamp is None else stamp - self._last_wheel_stamp
        if dt is not None and self.odometry.initialized:
            jump = float(np.max(np.abs(angles - self.odometry.last_angles)))
            if jump > 2.0 * self.geom.wheel_max_speed * dt + 0.1:
                self.diag.reject("wheels_jump", f"wheel angle jump {jump:.3f} rad in {dt:.4f} s; re-referenced")
                self.odometry.last_angles = angles.copy()
                self._last_wheel_stamp = stamp
                return
        self._last_wheel_stamp = stamp
        self.odometry.update(angles)
        if dt is None:
            return
        twist, twist_cov = self.odometry.twist(dt)
        for fn in self._odom_listeners:
            fn(self.odometry.pose.copy(), self.odometry.cov.copy(), twist, stamp)
        rate = self.settings.odom_rate
        if rate == 0 or self._last_odom_pub is None or stamp - self._last_odom_pub >= 1.0 / rate - 1e-9:
            self._last_odom_pub = stamp
            self.after_answer(functools.partial(self._publish_odom, msg.header.stamp, twist, twist_cov))

    def _publish_odom(self, stamp, twist: np.ndarray, twist_cov: np.ndarray) -> None:
        s = self.settings
        p, c = self.odometry.pose, self.odometry.cov
        m = self._odom_msg                  # one message, refilled: every field is set below
        m.header.stamp = stamp
        m.pose.pose.position.x = float(p[0])
        m.pose.pose.position.y = float(p[1])
        q = yaw_to_quaternion(float(p[2]))
        (m.pose.pose.orientation.x, m.pose.pose.orientation.y,
         m.pose.pose.orientation.z, m.pose.pose.orientation.w) = q
        m.pose.covariance = pose_cov_6x6(c, s.planar_variance)
        m.twist.twist.linear.x = float(twist[0])
        m.twist.twist.linear.y = float(twist[1])
        m.twist.twist.angular.z = float(twist[2])
        m.twist.covariance = pose_cov_6x6(twist_cov, s.planar_variance)
        self.odom_pub.publish(m)
        if self.tf is not None:     # the same pose and stamp as the odom message, bit for bit
            t = self._odom_tf
            if t is None:           # one message, refilled (frames and z never change)
                t = self._odom_tf = transform_msg(
                    stamp, tf_frames.Frame(s.odom_frame, s.base_frame, (float(p[0]), float(p[1]), 0.0), q))
            else:
                t.header.stamp = stamp
                t.transform.translation.x = float(p[0])
                t.transform.translation.y = float(p[1])
                r = t.transform.rotation
                r.x, r.y, r.z, r.w = q
            self.tf.send([t])

    def _on_pan_tilt(self, msg: JointState) -> None:
        """The head's joints on /tf (head_base -> pan_tilt); a malformed state is counted and dropped."""
        try:
            pan, tilt = (float(msg.position[list(msg.name).index(j)]) for j in ("pan", "tilt"))
        except (ValueError, IndexError):
            self.diag.reject("bad_pan_tilt", "pan_tilt/state without pan and tilt positions")
            return
        if not (math.isfinite(pan) and math.isfinite(tilt)):
            self.diag.reject("bad_pan_tilt", "pan_tilt/state with a non-finite angle")
            return
        self.tf.send([transform_msg(msg.header.stamp, tf_frames.head_frame(self._robot, pan, tilt))])

    # ---- control loop ------------------------------------------------------------------------
    def _control(self, tick=None) -> None:
        """One control period: the active source's twist, the filters, saturation, the wheel
        command. ``tick``: the stamp (msg) of the lockstep tick answered (None: the timer's)."""
        now = self._now()
        dt = 1.0 / self.settings.control_rate if self._last_control is None else now - self._last_control
        if dt <= 0:
            return
        self._last_control = now
        twist, timed_out = self._twist_from_sources(now, dt)
        for fn in self._filters:
            twist = np.asarray(fn(twist, now), dtype=float).reshape(3)
        if not np.all(np.isfinite(twist)):
            self.diag.reject("control_non_finite", f"twist {twist} from the active source; stopping")
            twist = np.zeros(3)
        wheels = self._k_inv @ twist
        scale = kinematics.saturation_scale(wheels, self.geom.wheel_max_speed)   # no wheel beyond its limit
        self.last_twist = twist * scale
        self.last_wheel_command = wheels * scale
        self.diag.set_value("cmd_vel_timed_out", timed_out)
        cmd = self._cmd_msg
        cmd.header.stamp = tick if tick is not None else self.get_clock().now().to_msg()
        cmd.velocity = self.last_wheel_command.tolist()
        self.cmd_pub.publish(cmd)

    def _twist_from_sources(self, now: float, dt: float):
        """The body twist (3,) of the active source: a TwistSource if one is set, else cmd_vel through
        the limiter and watchdog. Returns (twist, cmd_vel_timed_out)."""
        if self._source is not None:
            t = self._source.twist(now, dt)
            if t is not None:
                return np.asarray(t, dtype=float).reshape(3), False
            self.clear_twist_source()
        return self.limiter.step(now, dt)

    # ---- service -----------------------------------------------------------------------------
    def destroy_node(self):
        if self._tick_node is not None:
            self._tick_node.destroy_node()
            self._tick_node = None
        return super().destroy_node()

    def _on_new_frame(self, request: NewFrame.Request, response: NewFrame.Response) -> NewFrame.Response:
        if not self.odometry.initialized:
            response.success = False
            response.message = "no wheels/state received yet: odometry not started"
            return response
        last = self._last_frame_answer
        if request.request_id and last is not None and last[0] == request.request_id:
            # a resend of the last call (its answer was lost on the link): the same answer, no new frame
            response.transform, response.success = last[1].transform, True
            response.message = last[1].message + " (answered again)"
            return response
        rel, cov = self.odometry.new_frame()
        self._frame_count += 1
        child = request.name or f"F_{self._frame_count}"
        response.transform = FrameTransform(
            parent=self._frame_parent, child=child, x=float(rel[0]), y=float(rel[1]),
            theta=float(rel[2]), covariance=[float(v) for v in cov.reshape(-1)])
        response.success = True
        response.message = f"{self._frame_parent} -> {child}"
        self._frame_parent = child
        if request.request_id:
            self._last_frame_answer = (request.request_id, response)
        return response


def main(args=None) -> None:
    sys.exit(run_node(BaseNode, args=args))


if __name__ == "__main__":
    main()
