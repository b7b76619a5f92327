"""The ``base/follow_path`` action of the onboard base (mobi_interfaces/action/FollowPath).

A :class:`FollowPathServer` is owned by the base node and driven by its control loop: it is the
node's :class:`~mobi_base.base_node.TwistSource` while a goal runs (``twist(now, dt)`` returns the
body twist for the period, None once the goal has ended). The math is in the pure modules:
:func:`mobi_base.trajectory.plan` builds the trajectory, :class:`mobi_base.follower.Follower`
follows it, :mod:`mobi_base.safety` gives the sonar guard's speed cap.

Goal handling (all on the node's single executor thread; no thread, no busy coroutine):

* A goal is accepted at once and queued; the first control cycle at or after its ``start_time``
  (sim time; zero: the next one) validates it and plans it. A start time makes a sequence of
  goals independent of when the offboard side sent them (lockstep runs are then the same). Invalid
  goals end with ``OUTCOME_REJECTED`` and the reason in ``message`` (also a counted rejection on
  /diagnostics): frame_id other than the odometry frame (or empty), unknown mode or heading mode,
  fewer than two points, NaN/inf, coinciding points, a corner that does not fit, a limit <= 0 (for
  ROTATE only the yaw limit is needed: zero linear limits then take the base's), an active e-stop.
* The trajectory starts at the robot's current odometry pose: if ``points[0]`` lies within
  ``join_tolerance`` of it, the pose replaces it, else the pose is put before it. Under
  HEADING_TANGENT, a start heading more than ``rotate_first`` away from the path's first tangent is
  first turned in place (a ROTATE trajectory chained before the path).
* Limits above the base's ``limits.max_speed`` / ``max_yaw_rate`` are lowered to them; a goal with
  ``allow_contact`` (guarded creep) is capped at ``safety.creep_max_speed`` and has no sonar guard
  (the contact rule of :class:`mobi_base.safety.ContactMonitor` applies instead).
* Each control cycle: the follower's speed cap = min(base limit, sonar guard cap in the direction of
  travel, controlled-stop ramp); the follower slows along the path to meet it. Feedback at
  ``feedback_rate``: progress (by reference time), pose (odom), tracking error [m].
* Ends: SUCCEEDED (converged within the follower's tolerances), OBSTRUCTED (the guard stopped the
  robot, or the follower did not settle), ESTOPPED (bumper or hard contact: ended by the node in the
  bumper callback; link watchdog: after a controlled stop), CANCELED (cancel request: controlled
  stop first; or preempted by a newer goal, then the new goal starts from the current pose).
  Result: final pose (odom) and the RMS of the position error over every control cycle of the goal.

Goal status: the goal stays ACCEPTED while it runs and is moved through EXECUTING to its terminal
state when it ends (``goal_handle.execute`` with a callback that returns the stored result). rclpy's
coroutine tasks would poll the single-threaded executor in a busy loop for as long as a goal ran.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np
from geometry_msgs.msg import Pose2D
from rclpy.action import ActionServer, CancelResponse, GoalResponse

from mobi_interfaces.action import FollowPath

from mobi_base import bspline as _bspline  # noqa: F401 - imported now, not at the first goal (scipy)
from mobi_base import smooth_driver as _smooth_driver  # noqa: F401
from mobi_base import trajectory as tj
from mobi_base.follower import Follower, FollowerSettings
from mobi_base.safety import guard_text
from mobi_base.topics import FOLLOW_PATH as ACTION_NAME

SUCCEEDED = FollowPath.Result.OUTCOME_SUCCEEDED
ESTOPPED = FollowPath.Result.OUTCOME_ESTOPPED
OBSTRUCTED = FollowPath.Result.OUTCOME_OBSTRUCTED
CANCELED = FollowPath.Result.OUTCOME_CANCELED
REJECTED = FollowPath.Result.OUTCOME_REJECTED
OUTCOME_NAMES = {SUCCEEDED: "succeeded", ESTOPPED: "e-stopped", OBSTRUCTED: "obstructed",
                 CANCELED: "canceled", REJECTED: "rejected"}


@dataclass(frozen=True)
class FollowPathSettings:
    """Parameters of the follow_path action (node parameters ``follow_path.*``)."""

    feedback_rate: float = field(default=10.0, metadata={"description": "feedback messages per second [Hz, sim time]"})
    join_tolerance: float = field(default=0.05, metadata={
        "description": "points[0] closer than this to the robot is replaced by its pose, else the pose is put first [m]"})
    rotate_first: float = field(default=0.15, metadata={
        "description": "under HEADING_TANGENT, turn in place first when the heading is further off the path [rad]"})
    pose_extrapolation: float = field(default=0.05, metadata={
        "description": "longest extrapolation of the odometry pose to the control time [s]"})
    plan_dt: float = field(default=0.01, metadata={"description": "sample step of planned trajectories [s]"})
    max_points: int = field(default=100, metadata={
        "description": "most points a goal may have (planning runs in the control loop and grows with them)"})
    max_length: float = field(default=50.0, metadata={
        "description": "longest path a goal may give, through its points from the robot [m] (planning grows with it)"})
    max_duration: float = field(default=600.0, metadata={
        "description": "longest a goal may last at its limits (path or turn over max speed / yaw rate and "
                       "acceleration) [s]; planning samples every plan_dt of it"})

    def __post_init__(self):
        for name in ("feedback_rate", "join_tolerance", "rotate_first", "plan_dt"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"follow_path.{name} must be a finite number > 0, got {v!r}")
        if int(self.max_points) < 2 or not all(math.isfinite(v) and v > 0 for v in (self.max_length, self.max_duration)):
            raise ValueError("follow_path.max_points must be >= 2, follow_path.max_length and max_duration finite "
                             "numbers > 0")
        if not (isinstance(self.pose_extrapolation, (int, float)) and 0 <= self.pose_extrapolation < 1):
            raise ValueError(f"follow_path.pose_extrapolation must be in [0, 1), got {self.pose_extrapolation!r}")


class GoalRejected(ValueError):
    """A goal that cannot run; the message is the reason sent back."""


def pose2d(p) -> Pose2D:
    return Pose2D(x=float(p[0]), y=float(p[1]), theta=float(tj.wrap_angle(p[2])))


class _Run:
    """One accepted goal while it runs."""

    def __init__(self, goal_handle, trajs: List[tj.Trajectory], creep: bool, note: str):
        self.goal_handle = goal_handle
        self.trajs = trajs
        self.index = 0
        self.creep = creep
        self.note = note
        self.follower: Optional[Follower] = None
        self.sq = 0.0
        self.n = 0
        self.total = sum(t.duration for t in trajs)
        self.done_time = 0.0
        self.stop: Optional[tuple] = None       # (outcome, message, t0, v0, w0)
        self.outcome: Optional[int] = None
        self.result: Optional[FollowPath.Result] = None
        self.last_feedback = -math.inf
        self.guard_text = ""

    @property
    def rms(self) -> float:
        return math.sqrt(self.sq / self.n) if self.n else 0.0

    def progress(self) -> float:
        if self.total <= 0:
            return 1.0
        tau = self.follower.tau if self.follower is not None else 0.0
        return float(min(1.0, (self.done_time + tau) / self.total))


class FollowPathServer:
    """The action server and goal runner; see the module docstring.

    ``node``: the base node (uses ``odometry``, ``geom``, ``limits``, ``settings.odom_frame``,
    ``diag``, ``on_odometry``, ``set_twist_source``, ``last_twist``, ``get_clock``).
    ``safety``: an object with ``estop_text() -> str`` ('' when clear), ``goal_activity(now)``
    (a fresh command for the link watchdog), ``guard_cap(direction, now) -> (cap, free, sensor)``,
    ``creep_started()``, ``creep_ended()`` and ``settings`` (:class:`~mobi_base.safety.SafetySettings`).
    """

    name = "follow_path"

    def __init__(self, node, safety, settings: FollowPathSettings = FollowPathSettings(),
                 follower_settings: FollowerSettings = FollowerSettings()):
        self.node = node
        self.safety = safety
        self.settings = settings
        self.follower_settings = follower_settings
        self.run: Optional[_Run] = None
        self._pending: list = []
        self._results: dict = {}                # goal id -> Result, until delivered
        self._odom = None                       # (pose, twist, stamp) from the node's odometry
        self.speed = 0.0                        # measured body speed [m/s]
        self.finished: list = []                # (goal id, outcome) of ended goals, newest last
        node.on_odometry(self._on_odometry)
        self.server = ActionServer(node, FollowPath, ACTION_NAME, execute_callback=self._deliver,
                                   goal_callback=self._on_goal, handle_accepted_callback=self._on_accepted,
                                   cancel_callback=self._on_cancel)

    # ---- action callbacks ----------------------------------------------------------------
    def _now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def _on_goal(self, request) -> GoalResponse:
        authorize = getattr(self.node, "authorize_goal", None)
        if authorize is not None and not authorize(request):
            return GoalResponse.REJECT          # counted on /diagnostics by the node; not link activity
        self.safety.goal_activity(self._now())
        return GoalResponse.ACCEPT              # validated in the control loop: rejections carry a reason

    def _on_accepted(self, goal_handle) -> None:
        self._pending.append(goal_handle)

    def _on_cancel(self, cancel_request) -> CancelResponse:
        self.safety.link_activity(self._now())
        return CancelResponse.ACCEPT

    def _deliver(self, goal_handle):
        """Execute callback, called once the goal has ended: set the terminal state, return the result."""
        res = self._results.pop(bytes(goal_handle.goal_id.uuid), None)
        if res is None:                         # cannot happen: execute() is only called at the end
            res = FollowPath.Result(outcome=REJECTED, message="internal: no result")
        if res.outcome == SUCCEEDED:
            goal_handle.succeed()
        elif res.outcome == CANCELED and goal_handle.is_cancel_requested:
            goal_handle.canceled()
        else:
            goal_handle.abort()
        return res

    # ---- odometry ------------------------------------------------------------------------
    def _on_odometry(self, pose, cov, twist, stamp) -> None:
        self._odom = (np.asarray(pose, float), np.asarray(twist, float), float(stamp))
        self.speed = math.hypot(twist[0], twist[1])

    def pose(self, now: float) -> np.ndarray:
        """Odometry pose (3,) extrapolated to ``now`` along the measured body twist (first order)."""
        if self._odom is None:
            return np.asarray(self.node.odometry.pose, float).copy()
        p, tw, st = self._odom
        dt = min(max(now - st, 0.0), self.settings.pose_extrapolation)
        c, s = math.cos(p[2]), math.sin(p[2])
        return p + dt * np.array([c * tw[0] - s * tw[1], s * tw[0] + c * tw[1], tw[2]])

    # ---- planning ------------------------------------------------------------------------
    def plan_goal(self, g, pose: np.ndarray):
        """(trajectories, creep, note) for goal ``g`` from ``pose``; raises GoalRejected(reason)."""
        node = self.node
        frame = node.settings.odom_frame
        if g.frame_id not in ("", frame):
            raise GoalRejected(f"frame_id '{g.frame_id}' is not the odometry frame '{frame}'")
        text = self.safety.estop_text()
        if text:
            raise GoalRejected(f"e-stop active ({text}): call base/reset_estop")
        if g.mode not in (tj.MODE_BSPLINE, tj.MODE_SMOOTH_DRIVER, tj.MODE_ROTATE):
            raise GoalRejected(f"mode must be 0 (B-spline), 1 (Smooth Driver) or 2 (rotate), got {g.mode}")
        if g.heading_mode not in (tj.HEADING_TANGENT, tj.HEADING_FIXED, tj.HEADING_INTERPOLATE):
            raise GoalRejected(f"heading_mode must be 0, 1 or 2, got {g.heading_mode}")
        lim = node.limits
        notes = []
        vals = {"max_speed": g.max_speed, "max_accel": g.max_accel, "max_lat_accel": g.max_lat_accel,
                "max_lat_jerk": g.max_lat_jerk, "max_yaw_rate": g.max_yaw_rate}
        if g.mode == tj.MODE_ROTATE:       # only the yaw rate matters; unset linear limits: the base's
            for k, default in (("max_speed", lim.max_speed), ("max_accel", lim.max_accel),
                               ("max_lat_accel", lim.max_accel), ("max_lat_jerk", 1.0)):
                if vals[k] == 0.0:
                    vals[k] = default
        for k, v in vals.items():
            if not math.isfinite(v) or v <= 0:
                raise GoalRejected(f"{k} must be a finite number > 0, got {v!r}")
        if vals["max_speed"] > lim.max_speed:
            notes.append(f"max_speed lowered to the base's {lim.max_speed:g} m/s")
            vals["max_speed"] = lim.max_speed
        if vals["max_yaw_rate"] > lim.max_yaw_rate:
            notes.append(f"max_yaw_rate lowered to the base's {lim.max_yaw_rate:g} rad/s")
            vals["max_yaw_rate"] = lim.max_yaw_rate
        creep = bool(g.allow_contact)
        if creep and vals["max_speed"] > self.safety.settings.creep_max_speed:
            vals["max_speed"] = self.safety.settings.creep_max_speed
            notes.append(f"guarded creep at {vals['max_speed']:g} m/s")
        try:
            limits = tj.Limits(max_yaw_accel=lim.max_yaw_accel, **vals)
        except ValueError as e:
            raise GoalRejected(str(e)) from None
        dt = self.settings.plan_dt
        if g.mode == tj.MODE_ROTATE:
            if not math.isfinite(g.rotate_angle):
                raise GoalRejected(f"rotate_angle must be finite, got {g.rotate_angle!r}")
            self._check_duration(abs(g.rotate_angle), vals["max_yaw_rate"], lim.max_yaw_accel, "rad")
            try:
                return [tj.plan(tj.MODE_ROTATE, [pose], limits, rotate_angle=g.rotate_angle, dt=dt,
                                start_pose=pose)], creep, "; ".join(notes)
            except ValueError as e:
                raise GoalRejected(str(e)) from None
        if len(g.points) > self.settings.max_points:
            raise GoalRejected(f"points: {len(g.points)} points, at most follow_path.max_points = "
                               f"{self.settings.max_points}")
        pts = np.array([[p.x, p.y, p.theta] for p in g.points], dtype=float).reshape(-1, 3)
        if len(pts) < 2:
            raise GoalRejected(f"points: fewer than 2 points (got {len(pts)})")
        bad = np.flatnonzero(~np.isfinite(pts).all(axis=1))
        if bad.size:
            raise GoalRejected(f"points: point {bad[0]} has a NaN or infinite coordinate: {pts[bad[0]].tolist()}")
        with np.errstate(over="ignore", invalid="ignore"):
            length = float(np.sum(np.hypot(*np.diff(np.vstack([pose[:2], pts[:, :2]]), axis=0).T)))
        if not length <= self.settings.max_length:
            raise GoalRejected(f"points: a path of {length:.4g} m, at most follow_path.max_length = "
                               f"{self.settings.max_length:g} m")
        self._check_duration(length, vals["max_speed"], vals["max_accel"], "m")
        if math.hypot(*(pts[0, :2] - pose[:2])) <= self.settings.join_tolerance:
            pts[0] = pose
        else:
            pts = np.vstack([pose, pts])
        try:
            traj = tj.plan(g.mode, pts, limits, g.heading_mode, dt=dt, start_pose=pose)
        except ValueError as e:
            raise GoalRejected(str(e)) from None
        trajs = [traj]
        if g.heading_mode == tj.HEADING_TANGENT:
            off = tj.wrap_angle(traj.pose[0, 2] - pose[2])
            if abs(off) > self.settings.rotate_first:
                trajs.insert(0, tj.rotate_in_place(pose, off, limits, dt))
                notes.append(f"turns {math.degrees(off):.0f} deg in place first")
        return trajs, creep, "; ".join(notes)

    def _check_duration(self, extent: float, rate: float, accel: float, unit: str) -> None:
        """Reject a goal that would last longer than max_duration: ``extent`` (path [m] or turn
        [rad]) at most ``rate`` with acceleration ``accel`` takes at least this long."""
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            t = max(extent / rate, 2.0 * math.sqrt(extent / accel)) if extent > 0 else 0.0
        if not t <= self.settings.max_duration:
            raise GoalRejected(f"{extent:.4g} {unit} at {rate:.3g}/s and {accel:.3g}/s^2 lasts at least {t:.4g} s, "
                               f"at most follow_path.max_duration = {self.settings.max_duration:g} s")

    # ---- control loop --------------------------------------------------------------------
    def poll(self, now: float) -> None:
        """Start queued goals (the newest preempts the running one) whose ``start_time`` has come.
        Called by the node each cycle."""
        while self._pending:
            gh = self._pending[0]
            st = gh.request.start_time
            if gh.is_active and not gh.is_cancel_requested and st.sec + 1e-9 * st.nanosec > now + 1e-9:
                return                          # not yet: it waits in the queue, in order
            self._pending.pop(0)
            if not gh.is_active:
                continue
            if gh.is_cancel_requested:
                self._deliver_now(gh, CANCELED, "canceled before it started", self.pose(now), 0.0)
                continue
            pose = self.pose(now)
            try:
                trajs, creep, note = self.plan_goal(gh.request, pose)
            except GoalRejected as e:
                self.node.diag.reject("follow_path_goal", str(e))
                self._deliver_now(gh, REJECTED, str(e), pose, 0.0)
                continue
            if self.run is not None:
                self.end(CANCELED, "preempted by a newer goal")
            self.run = _Run(gh, trajs, creep, note)
            self._next_follower()
            if creep:
                self.safety.creep_started()
            self.node.set_twist_source(self)
            self.node.get_logger().info(
                f"follow_path: goal started ({len(trajs)} trajectory(ies), {self.run.total:.2f} s"
                f"{', ' + note if note else ''})")

    def _next_follower(self) -> None:
        r = self.run
        lim = self.node.limits
        r.follower = Follower(r.trajs[r.index], self.node.geom, self.follower_settings,
                              max_speed=lim.max_speed, max_yaw_rate=lim.max_yaw_rate)

    def travel_direction(self, pose: np.ndarray) -> Optional[float]:
        """Direction of travel [rad] in base_link of the running goal's reference over the next
        0.2 s (None when it does not translate there)."""
        r = self.run
        if r is None or r.follower is None:
            return None
        traj, tau = r.follower.traj, r.follower.tau
        a, _ = traj.sample(tau)
        b, _ = traj.sample(tau + 0.2)
        d = b[:2] - a[:2]
        if math.hypot(d[0], d[1]) < 1e-3:
            return None
        return float(tj.wrap_angle(math.atan2(d[1], d[0]) - pose[2]))

    def controlled_stop(self, outcome: int, message: str, now: float) -> None:
        """Stop the running goal along its path (deceleration safety.stop_decel and the base's yaw
        acceleration), then end it with ``outcome``."""
        r = self.run
        if r is None or r.stop is not None:
            return
        lt = np.asarray(self.node.last_twist, float)
        r.stop = (outcome, message, now, math.hypot(lt[0], lt[1]), abs(lt[2]))

    def twist(self, now: float, dt: float) -> Optional[np.ndarray]:
        """TwistSource: the body twist (3,) for this control period, None when no goal runs."""
        r = self.run
        if r is None:
            return None
        pose = self.pose(now)
        if r.goal_handle.is_cancel_requested and r.stop is None:
            self.controlled_stop(CANCELED, "canceled", now)
        lim = self.node.limits
        cap_v, cap_w = lim.max_speed, lim.max_yaw_rate
        if r.stop is not None:
            outcome, message, t0, v0, w0 = r.stop
            cap_v = min(cap_v, max(0.0, v0 - self.safety.settings.stop_decel * (now - t0)))
            cap_w = min(cap_w, max(0.0, w0 - lim.max_yaw_accel * (now - t0)))
            if cap_v <= 0.0 and cap_w <= 0.0:
                self._finish(outcome, message, pose)
                return None
        direction = self.travel_direction(pose)
        s = self.safety.settings
        if direction is not None and not r.creep and s.guard_enabled:
            vcap, free, k = self.safety.guard_cap(direction, now)
            if vcap < cap_v:
                cap_v = vcap
                r.guard_text = guard_text(k, free, direction, vcap)
            if vcap < s.guard_stop_speed and self.speed < s.guard_stop_speed \
                    and np.hypot(*self.node.last_twist[:2]) < s.guard_stop_speed:
                self._finish(OBSTRUCTED, f"obstructed: {r.guard_text}", pose)
                return None
        fol = r.follower
        # a stalled cycle (the node blocked) must not let the reference run ahead: at most 3 periods
        dt = min(dt, 3.0 / self.node.settings.control_rate)
        fol.max_speed = max(cap_v, 1e-4)
        fol.max_yaw_rate = max(cap_w, 1e-4)
        out = fol.step(pose, dt)
        r.sq += out.position_error ** 2
        r.n += 1
        if now - r.last_feedback >= 1.0 / self.settings.feedback_rate - 1e-9:
            r.last_feedback = now
            fb = FollowPath.Feedback(progress=r.progress(), pose=pose2d(pose), tracking_error=float(out.position_error))
            handle = r.goal_handle
            later = getattr(self.node, "after_answer", None)     # lockstep: after the wheel command
            if later is None:
                handle.publish_feedback(fb)
            else:
                later(lambda: handle.publish_feedback(fb))
        if out.done:
            if r.stop is not None:              # reached the end while stopping: report the stop
                self._finish(r.stop[0], r.stop[1], pose)
                return None
            if not out.converged:
                self._finish(OBSTRUCTED, f"did not settle within {self.follower_settings.settle_timeout:g} s "
                             f"of the end ({out.position_error * 100:.1f} cm, "
                             f"{math.degrees(out.yaw_error):.1f} deg off)", pose)
                return None
            r.done_time += r.trajs[r.index].duration
            r.index += 1
            if r.index >= len(r.trajs):
                self._finish(SUCCEEDED, "succeeded" + (f" ({r.note})" if r.note else ""), pose)
                return None
            self._next_follower()
        return np.asarray(out.twist, float)

    # ---- ending --------------------------------------------------------------------------
    def end(self, outcome: int, message: str) -> bool:
        """End the running goal now (e.g. an e-stop). Returns True when a goal was running."""
        if self.run is None:
            return False
        self._finish(outcome, message, self.pose(self._now()))
        return True

    def _finish(self, outcome: int, message: str, pose) -> None:
        r = self.run
        self.run = None
        if r.creep:
            self.safety.creep_ended()
        self.node.get_logger().info(f"follow_path: goal {OUTCOME_NAMES[outcome]}: {message} "
                                    f"(rms tracking error {r.rms * 1000:.1f} mm)")
        self._deliver_now(r.goal_handle, outcome, message, pose, r.rms)

    def _deliver_now(self, gh, outcome, message, pose, rms) -> None:
        flush = getattr(self.node, "flush_after_answer", None)
        if flush is not None:                   # a feedback held for after the answer goes before the result
            flush()
        self._results[bytes(gh.goal_id.uuid)] = FollowPath.Result(
            outcome=outcome, message=message, final_pose=pose2d(pose), rms_tracking_error=float(rms),
            end_time=self.node.get_clock().now().to_msg())
        self.finished.append((bytes(gh.goal_id.uuid), outcome))
        del self.finished[:-100]
        if gh.is_active:
            gh.execute()
