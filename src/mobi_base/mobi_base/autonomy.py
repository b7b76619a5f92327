"""The base's onboard autonomy, attached to the base node: e-stop, guarded creep, sonar guard,
link watchdog and the ``base/follow_path`` action (:class:`~mobi_base.follow_path_server.FollowPathServer`).

Message conversion only; the rules are in :mod:`mobi_base.safety`. ``BaseAutonomy(node)`` uses the
base node's extension points (``add_twist_filter``, ``set_twist_source``, ``on_odometry``) and its
wheel command publisher. Its per-cycle step (watchdog check, starting queued goals) and the gate run
as a twist filter of the node's control loop. The bumper latch zeroes every twist; the link watchdog
stops what the offboard side drives (cmd_vel, follow_path goals), not another twist source of the node.

Inputs
  ``bumpers``          mobi_interfaces/BumperState (RELIABLE). An unexpected press publishes a zero
                       ``wheels/command`` *in the same callback*, stops the limiter, ends a running
                       goal ESTOPPED and latches ``base/estop``. Bad length: counted rejection.
  ``sonar/range``      sensor_msgs/Range (SENSOR_QOS), ``frame_id`` = ``<sonar_frame_prefix>k``; the
                       guard's readings (stamp = the message's). Unknown frame / NaN: counted rejection.
  ``base/heartbeat``   std_msgs/Header (SENSOR_QOS): link activity for the watchdog (any stamp).
  ``cmd_vel``          (also read by the node) a fresh command for the watchdog.
  goals and cancel requests of ``base/follow_path``: activity (a goal is a fresh command).
Outputs
  ``base/estop``       mobi_interfaces/EStop, LATCHED_QOS, published on every change: active,
                       reason (BUMPER, HARD_CONTACT, WATCHDOG), reason_text, bumpers as latched.
  ``/diagnostics``     (the node's Diagnostics) values ``estop``, ``link``, ``link_silence``,
                       ``estop_callback_ms`` (bumper message in -> zero command out, wall clock, last
                       e-stop); status ERROR while the e-stop is active, WARN while the link is down.
Service
  ``base/reset_estop`` std_srvs/Trigger: clears the bumper latch (bumpers still pressed are
                       acknowledged; motion into them is blocked). A watchdog trip clears only on a
                       fresh command.
"""
from __future__ import annotations

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from sensor_msgs.msg import JointState, Range
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from mobi_common.description import load_robot
from mobi_common.node_util import LATCHED_QOS, RELIABLE_QOS, SENSOR_QOS, declare_settings
from mobi_interfaces.msg import BumperState, EStop

from mobi_base import safety as sf
from mobi_base.follow_path_server import ESTOPPED, FollowPathServer, FollowPathSettings
from mobi_base.follower import FollowerSettings

from mobi_base.topics import BUMPERS, CMD_VEL, ESTOP, HEARTBEAT, RESET_ESTOP, SONAR_RANGE  # noqa: F401


class BaseAutonomy:
    """Safety supervisor and goal runner of the base node (see the module docstring)."""

    def __init__(self, node):
        self.node = node
        self.settings = declare_settings(node, sf.SafetySettings, prefix="safety.")
        prefix = node.declare_parameter("sonar_frame_prefix", "sonar_").value
        if not prefix:
            raise ValueError(f"node {node.get_name()}: bad parameters: sonar_frame_prefix must not be empty")
        self.sonar_prefix = str(prefix)
        robot = load_robot(node.settings.robot_description or None)
        n = int(robot["bumpers"]["count"])
        circum = float(robot["bumpers"]["circumradius"])
        g = node.geom
        self.latch = sf.EStopLatch(n)
        self.guard = sf.SonarGuard(g.sonar_angles, g.sonar_mount_radius, circum, self.settings)
        self.watchdog = sf.LinkWatchdog(self.settings.link_timeout)
        self.monitor = None
        self.ramp = None
        self.travelled = 0.0
        self._last_xy = None
        self.estop_latency = []                    # wall-clock seconds bumper callback -> zero published
        self.server = FollowPathServer(node, self,
                                       declare_settings(node, FollowPathSettings, prefix="follow_path."),
                                       declare_settings(node, FollowerSettings, prefix="follower."))
        self.estop_pub = node.create_publisher(EStop, ESTOP, LATCHED_QOS)
        # sensor bursts from a sim at rate 0 (12 sonar readings per 0.1 s): all queued per executor
        # turn; in lockstep held until the next tick (BaseNode.create_input_subscription)
        node.create_input_subscription(BumperState, BUMPERS, self.on_bumpers, RELIABLE_QOS)
        node.create_input_subscription(Range, SONAR_RANGE, self.on_sonar, SENSOR_QOS)
        node.create_input_subscription(Header, HEARTBEAT, self.on_heartbeat, SENSOR_QOS)
        node.on_cmd_vel(self.on_cmd_vel)             # the node's one cmd_vel subscription
        node.create_service(Trigger, RESET_ESTOP, self.on_reset)
        node.on_odometry(self._on_odometry)
        node.add_twist_filter(self.filter)
        self._published = None
        self.publish_state()

    # ---- helpers for the server ---------------------------------------------------------------
    def _now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def estop_text(self) -> str:
        return self.latch.reason_text if self.latch.active else ""

    def goal_activity(self, now: float) -> None:
        if self.watchdog.command(now):
            self.ramp = None
            self.publish_state()

    def link_activity(self, now: float) -> None:
        self.watchdog.activity(now)

    def guard_cap(self, direction: float, now: float):
        return self.guard.speed_cap(direction, now)

    def creep_started(self) -> None:
        self.monitor = sf.ContactMonitor(self.settings, self.latch.n)

    def creep_ended(self) -> None:
        self.monitor = None

    # ---- inputs --------------------------------------------------------------------------------
    def _on_odometry(self, pose, cov, twist, stamp) -> None:
        xy = np.asarray(pose[:2], float)
        if self._last_xy is not None:
            self.travelled += float(np.hypot(*(xy - self._last_xy)))
        self._last_xy = xy

    def on_bumpers(self, msg: BumperState) -> None:
        t_wall = time.perf_counter()
        pressed = list(msg.pressed)
        if len(pressed) != self.latch.n:
            self.node.diag.reject("bumpers_length", f"{len(pressed)} bumpers, expected {self.latch.n}")
            return
        now = self._now()
        direction = None
        if self.monitor is not None:
            direction = self.server.travel_direction(self.server.pose(now))
        if self.latch.on_bumpers(pressed, self.monitor, now, direction, self.travelled):
            self._stop_now()
            self.estop_latency.append(time.perf_counter() - t_wall)
            del self.estop_latency[:-1000]
            self.node.diag.set_value("estop_callback_ms", f"{1e3 * self.estop_latency[-1]:.3f}")
            self.server.end(ESTOPPED, f"e-stopped: {self.latch.reason_text}")
            self.node.get_logger().error(f"E-STOP: {self.latch.reason_text}")
            self.publish_state()

    def _stop_now(self) -> None:
        """Zero wheel command now (not at the next control tick), limiter and source stopped.
        In lockstep the bumpers are handled at the tick, just before the control period whose
        answer (zero, the latch gates it) is the command: no separate message."""
        node = self.node
        node.last_twist = np.zeros(3)
        node.last_wheel_command = np.zeros(3)
        node.limiter.stop()
        node.clear_twist_source()
        if node.settings.lockstep:
            return
        cmd = JointState()
        cmd.header.stamp = node.get_clock().now().to_msg()
        cmd.name = list(node.wheel_names)
        cmd.velocity = [0.0] * len(node.wheel_names)
        node.cmd_pub.publish(cmd)

    def on_sonar(self, msg: Range) -> None:
        fid = msg.header.frame_id
        try:
            index = fid[len(self.sonar_prefix):]
            if not fid.startswith(self.sonar_prefix) or not (index.isascii() and index.isdigit()):
                raise ValueError(f"frame_id '{fid[:80]}' is not '{self.sonar_prefix}<index>'")
            k = int(index)
            st = msg.header.stamp
            self.guard.update(k, float(msg.range), st.sec + 1e-9 * st.nanosec)
        except ValueError as e:
            self.node.diag.reject("sonar_range", str(e))

    def on_heartbeat(self, msg: Header) -> None:
        """Link activity. In lockstep at the sim time the heartbeat was sent (its stamp, when it
        is a time not after the base's), so when it is handled does not matter."""
        now = self._now()
        t = msg.stamp.sec + 1e-9 * msg.stamp.nanosec
        self.watchdog.activity(t if self.node.settings.lockstep and 0.0 < t <= now else now)

    def on_cmd_vel(self, msg: TwistStamped) -> None:
        """A cmd_vel the node accepts (finite, base frame) is a fresh command; any other is activity."""
        t = msg.twist
        ok = all(math.isfinite(v) for v in (t.linear.x, t.linear.y, t.linear.z,
                                              t.angular.x, t.angular.y, t.angular.z)) \
            and msg.header.frame_id in ("", self.node.settings.base_frame)
        if not ok:
            self.watchdog.activity(self._now())
        elif self.watchdog.command(self._now()):
            self.ramp = None
            self.publish_state()

    def on_reset(self, request, response):
        text = self.latch.reset()
        self.node.get_logger().warning(f"e-stop {text}")
        self.publish_state()
        response.success = True
        response.message = text
        return response

    # ---- control loop --------------------------------------------------------------------------
    def filter(self, twist, now: float) -> np.ndarray:
        """Per-cycle step and gate (a twist filter of the node's control loop)."""
        if self.watchdog.update(now):
            text = (f"link watchdog: no command or heartbeat from the offboard side for "
                    f"{self.watchdog.silence(now):.2f} s > {self.watchdog.timeout:g} s")
            self.node.get_logger().error(text + ": stopping")
            if self.server.run is not None:
                self.server.controlled_stop(ESTOPPED, text, now)
            else:
                self.ramp = sf.StopRamp(self.node.last_twist, now, self.settings.stop_decel,
                                        self.node.limits.max_yaw_accel)
            self.watchdog_text = text
            self.publish_state()
        if not self.watchdog.tripped:
            self.server.poll(now)
        self.node.diag.set_value("link_silence", f"{self.watchdog.silence(now):.2f}")
        if self.latch.active:
            return np.zeros(3)
        source = getattr(self.node, "_source", None)     # the node's active twist source (None: cmd_vel)
        if self.watchdog.tripped and source is None:
            return self.ramp(now) if self.ramp is not None else np.zeros(3)
        if self.monitor is None:
            return self.latch.gate(twist)
        return np.asarray(twist, float)

    # ---- outputs -------------------------------------------------------------------------------
    def state(self):
        """(active, reason, text, bumpers) as published on base/estop."""
        if self.latch.active:
            return True, self.latch.reason, self.latch.reason_text, self.latch.bumpers.copy()
        if self.watchdog.tripped:
            return True, sf.REASON_WATCHDOG, getattr(self, "watchdog_text", "link watchdog"), \
                np.zeros(self.latch.n, bool)
        return False, sf.REASON_NONE, "", np.zeros(self.latch.n, bool)

    def publish_state(self) -> None:
        active, reason, text, bumpers = self.state()
        key = (active, reason, text)
        if key == self._published:
            return
        self._published = key
        m = EStop()
        m.header.stamp = self.node.get_clock().now().to_msg()
        m.header.frame_id = self.node.settings.base_frame
        m.active, m.reason, m.reason_text = bool(active), int(reason), text
        m.bumpers = [bool(b) for b in bumpers]
        self.estop_pub.publish(m)
        d = self.node.diag
        d.set_value("estop", text if active else "clear")
        d.set_value("link", self.watchdog.state)
        if self.latch.active:
            d.set_status(DiagnosticStatus.ERROR, f"e-stop: {text}")
        elif self.watchdog.tripped:
            d.set_status(DiagnosticStatus.WARN, text)
        else:
            d.set_status(DiagnosticStatus.OK, "ok")
        d.publish()


def attach(node) -> BaseAutonomy:
    """The node's autonomy: BaseNode builds one in its constructor (``node.autonomy``); a node
    without one gets a new one."""
    existing = getattr(node, "autonomy", None)
    return existing if isinstance(existing, BaseAutonomy) else BaseAutonomy(node)
