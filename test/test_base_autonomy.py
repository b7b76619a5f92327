"""The base's onboard autonomy through the real launcher and real processes (sim + base over DDS).

Both run in lockstep at rate 0, the probe's offboard side a lockstep participant (its heartbeat and
cmd_vel stamped with the sim's ticks), so they are the same on an idle and on a loaded machine.

* an L-shaped path down corridor_1 and round the corner into corridor_2 at 0.5 m/s, tracked against
  sim/ground_truth; then a goal towards the hall's east wall, which the sonar guard stops short
  (obstructed); then a drive into that wall on cmd_vel: e-stopped, wheel commands zero within one
  control period (tick) of the bumper message, the robot stopped within v L + v^2 / (2 a_max);
* a guarded creep through the open door_105 that brushes its east jamb (single contacts, no e-stop),
  then a goal whose offboard side falls silent: the link watchdog stops the robot.

The floor is low-slip (sim.slip_sigma 0.0045, a tenth of the default, and radius_sigma 1e-4): with
the default slip the odometry's heading walks 3.2 deg (1 sigma) over 10 m, which no follower of
odometry can undo, and the contacts would not land where the creep puts them. The base follows its
odometry; what is measured here is how well it does that, against the truth.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from mobi_launch.profile import module_exists

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not (module_exists("mobi_sim.sim_node") and module_exists("mobi_base.autonomy")),
                       reason="needs mobi_sim.sim_node and mobi_base.autonomy"),
]


def _wired() -> bool:
    try:
        from pathlib import Path
        import mobi_base.base_node as bn
        return "autonomy" in Path(bn.__file__).read_text()
    except Exception:  # noqa: BLE001
        return False


needs_wiring = pytest.mark.skipif(not _wired(), reason="base_node.py does not attach mobi_base.autonomy yet")

RATE = 0.0        # lockstep: the run is the same at any real-time factor; 0 goes as fast as the base
PERIOD = 0.02     # [s] the lockstep control period (the sim's wheels/state period): one answer each
WAIT = 90.0       # [s] wall bound on a single wait
LOW_SLIP = ["sim.devices=[sonar, bumpers]", "sim.slip_sigma=0.0045", "sim.radius_sigma=0.0001"]
BODY = 0.345      # shell circumradius [m]
SIDE = 0.345 * math.cos(math.radians(13))   # apothem of the odd (side) bumpers 3 and 9 [m]


def stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def pose_of(msg) -> np.ndarray:
    q = msg.pose.pose.orientation
    return np.array([msg.pose.pose.position.x, msg.pose.pose.position.y,
                     math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))])


def wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def to_frame(origin, p):
    """Pose p (3,) in map expressed in the frame whose map pose is ``origin`` (the odom frame)."""
    c, s = math.cos(origin[2]), math.sin(origin[2])
    d = p[:2] - origin[:2]
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], wrap(p[2] - origin[2])])


def polyline_distance(pts, line):
    """Distance (n,) of points (n, 2) to the polyline (m, 2)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    out = np.empty(len(pts))
    for i, p in enumerate(pts):
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / L2, 0.0, 1.0)
        out[i] = np.min(np.hypot(*(a + t[:, None] * ab - p).T))
    return out


class Offboard:
    """The offboard side, on the probe, as lockstep participant 'offboard': heartbeat at 10 Hz and
    cmd_vel (when set) at 20 Hz, both sent at the sim's ticks and stamped with them; goals."""

    def __init__(self, probe):
        from geometry_msgs.msg import TwistStamped
        from rclpy.action import ActionClient
        from std_msgs.msg import Header
        from std_srvs.srv import Trigger
        from mobi_common.node_util import LATCHED_QOS, RELIABLE_QOS, SENSOR_QOS
        from mobi_interfaces.action import FollowPath
        from mobi_interfaces.msg import BumperState, EStop
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import JointState
        self.FP, self.Header, self.Twist = FollowPath, Header, TwistStamped
        self.probe = probe
        n = probe.node
        for topic, typ, qos in (("sim/ground_truth", Odometry, SENSOR_QOS), ("odom", Odometry, SENSOR_QOS),
                                ("bumpers", BumperState, RELIABLE_QOS), ("wheels/command", JointState, RELIABLE_QOS),
                                ("base/estop", EStop, LATCHED_QOS)):
            probe.subscribe(topic, typ, qos)
        from diagnostic_msgs.msg import DiagnosticArray
        probe.subscribe("/diagnostics", DiagnosticArray, RELIABLE_QOS)
        self.hb_pub = n.create_publisher(Header, "base/heartbeat", RELIABLE_QOS)
        self.cmd_pub = n.create_publisher(TwistStamped, "cmd_vel", RELIABLE_QOS)
        self.client = ActionClient(n, FollowPath, "base/follow_path")
        self.reset = n.create_client(Trigger, "base/reset_estop")
        self.Trigger = Trigger
        self.heartbeat = True
        self.last_heartbeat = None
        self.twist = None
        self.feedback = []
        from mobi_common.participant import LockstepParticipant
        self.participant = LockstepParticipant(n, "offboard", on_tick=self._tick)
        probe.wait_for(lambda: self.client.server_is_ready() and self.reset.service_is_ready()
                       and probe.messages["sim/ground_truth"] and probe.messages["odom"]
                       and probe.messages["base/estop"], WAIT, "base autonomy up")

    def now(self) -> float:
        """Sim time [s] of the newest tick."""
        st = self.participant.last_tick
        return 0.0 if st is None else stamp_s(st)

    def _tick(self, stamp):
        ms = (stamp.sec * 1000 + stamp.nanosec // 1_000_000)
        if ms % 100 == 0:
            self._beat(stamp)
        if ms % 50 == 0:
            self._cmd(stamp)

    def _beat(self, stamp):
        if self.heartbeat:
            m = self.Header()
            m.stamp = stamp
            self.hb_pub.publish(m)
            self.last_heartbeat = stamp_s(m.stamp)

    def _cmd(self, stamp):
        if self.twist is not None:
            m = self.Twist()
            m.header.stamp = stamp
            m.header.frame_id = "base_link"
            m.twist.linear.x, m.twist.linear.y, m.twist.angular.z = map(float, self.twist)
            self.cmd_pub.publish(m)

    def goal(self, points, heading_mode=0, speed=0.5, allow_contact=False):
        from geometry_msgs.msg import Pose2D
        g = self.FP.Goal(frame_id="odom", mode=self.FP.Goal.MODE_SMOOTH_DRIVER, heading_mode=heading_mode,
                         max_speed=speed, max_accel=0.5, max_lat_accel=0.5, max_lat_jerk=1.0,
                         max_yaw_rate=0.8, allow_contact=allow_contact)
        g.points = [Pose2D(x=float(p[0]), y=float(p[1]), theta=0.0) for p in points]
        return g

    def send(self, g):
        fut = self.probe.in_spin(lambda: self.client.send_goal_async(
            g, feedback_callback=lambda f: self.feedback.append(f.feedback)))
        gh = self.probe.wait_for_future(fut, WAIT, "goal response")
        assert gh.accepted
        return self.probe.in_spin(gh.get_result_async)

    def result(self, fut, timeout=WAIT):
        return self.probe.wait_for_future(fut, timeout, "goal result").result

    def truth(self):
        return self.probe.last("sim/ground_truth")

    def odom_pose(self):
        return pose_of(self.probe.last("odom"))

    def truth_between(self, t0, t1):
        return [m for m in self.probe.messages["sim/ground_truth"] if t0 <= stamp_s(m.header.stamp) <= t1]

    def wait_stopped(self, what="robot at rest"):
        def still():
            m = self.truth()
            tw = m.twist.twist
            return m if math.hypot(tw.linear.x, tw.linear.y) < 0.002 and abs(tw.angular.z) < 0.005 else None
        return self.probe.wait_for(still, WAIT, what)

    def estops(self, t0=-math.inf):
        return [m for m in self.probe.messages["base/estop"] if stamp_s(m.header.stamp) >= t0]


@needs_wiring
def test_l_path_guard_and_wall_crash(launched):
    from mobi_base import trajectory as tj
    stack = launched("robot", rate=RATE, sets=LOW_SLIP + ["sim.start_pose=[14.5, 0.0, 0.0]", "base.limits.max_speed=0.5",
                                                          "base.limits.max_yaw_rate=0.8"],
                     extra_args=["--lockstep-with", "offboard"], use_sim_time=False)
    off = Offboard(stack.probe)
    R = off.FP.Result
    origin = pose_of(off.truth())                 # odom = the start pose (the robot has not moved)
    np.testing.assert_allclose(origin, [14.5, 0.0, 0.0], atol=1e-6)

    # --- the L: 6.5 m east along corridor_1, 4 m north into corridor_2 ---------------------------------
    pts = np.array([[0.0, 0.0], [6.5, 0.0], [6.5, 4.0]])
    t0 = off.now()
    res = off.result(off.send(off.goal(pts, speed=0.5)))
    t1 = off.now()
    assert res.outcome == R.OUTCOME_SUCCEEDED, res.message
    rest = off.wait_stopped()
    ref = tj.plan(tj.MODE_SMOOTH_DRIVER, np.column_stack([pts, np.zeros(3)]),
                  tj.Limits(max_speed=0.5, max_accel=0.5, max_lat_accel=0.5, max_lat_jerk=1.0, max_yaw_rate=0.8))
    truth = np.array([to_frame(origin, pose_of(m)) for m in off.truth_between(t0, t1)])
    assert len(truth) > 0.8 * 50 * ref.duration
    cross = polyline_distance(truth[:, :2], ref.pose[:, :2])
    rms = float(np.sqrt(np.mean(cross ** 2)))
    final = to_frame(origin, pose_of(rest))
    pos_err = float(np.hypot(*(final[:2] - pts[-1])))
    yaw_err = abs(float(wrap(final[2] - math.pi / 2)))
    print(f"L path {ref.length:.2f} m in {t1 - t0:.1f} s (plan {ref.duration:.1f} s): truth cross-track rms "
          f"{rms * 1000:.1f} mm, max {cross.max() * 1000:.1f} mm; final {pos_err * 1000:.1f} mm "
          f"{math.degrees(yaw_err):.2f} deg; base's rms {res.rms_tracking_error * 1000:.1f} mm")
    assert rms <= 0.02 and pos_err <= 0.02 and math.degrees(yaw_err) <= 1.0
    assert res.rms_tracking_error <= 0.02
    assert max(m.progress for m in off.feedback) > 0.99
    assert not any(m.active for m in off.estops())

    # --- a goal through the east wall of corridor_2: the sonar guard stops it short --------------------
    p = off.odom_pose()
    res = off.result(off.send(off.goal([p[:2], p[:2] + [1.6, 0.0]], heading_mode=1, speed=0.4)))
    assert res.outcome == R.OUTCOME_OBSTRUCTED and "sonar_9" in res.message, res.message
    rest = off.wait_stopped()
    gap = 22.0 - pose_of(rest)[0] - SIDE
    print(f"guard: stopped {gap * 100:.1f} cm from the wall ({res.message})")
    assert 0.03 <= gap <= 0.25
    assert not any(any(m.pressed) for m in off.probe.messages["bumpers"])

    # --- back off 0.7 m, then drive into the wall on cmd_vel at 0.5 m/s ----------------------------------
    p = off.odom_pose()
    res = off.result(off.send(off.goal([p[:2], p[:2] + [-0.7, 0.0]], heading_mode=1, speed=0.4)))
    assert res.outcome == R.OUTCOME_SUCCEEDED, res.message
    n_bump = len(off.probe.messages["bumpers"])
    off.twist = (0.0, -0.5, 0.0)                  # facing north: -y of base_link is east
    hit = off.probe.wait_for(lambda: next((m for m in off.probe.messages["bumpers"][n_bump:] if any(m.pressed)),
                                          None), WAIT, "bumper press")
    e = off.probe.wait_for(lambda: next((m for m in off.estops() if m.active), None), WAIT, "e-stop")
    off.twist = None
    rest = off.wait_stopped()
    t_b = stamp_s(hit.header.stamp)
    assert e.reason == e.REASON_BUMPER and list(e.bumpers) == list(hit.pressed)
    cmds = [(stamp_s(m.header.stamp), m) for m in off.probe.messages["wheels/command"]]
    first_zero = next(t for t, m in cmds if t >= t_b - 1e-9 and not any(m.velocity))
    late = [t for t, m in cmds if t > t_b + PERIOD + 1e-9 and any(m.velocity)]
    # the zero command answers the tick that ends the period of the press: the same control cycle
    assert first_zero <= t_b + PERIOD + 1e-9 and not late, (first_zero - t_b, late[:3])
    # stopping distance: speed at the press, latency = command latency + one sim spin + motor lag
    before = [m for m in off.probe.messages["sim/ground_truth"] if stamp_s(m.header.stamp) <= t_b][-1]
    v = math.hypot(before.twist.twist.linear.x, before.twist.twist.linear.y)
    from mobi_common.description import RobotGeometry, load_robot
    geom = RobotGeometry.from_description(load_robot())
    a_max = geom.wheel_max_accel * geom.wheel_radius / max(abs(math.sin(a)) for a in geom.wheel_alpha)
    latency = (first_zero - t_b) + 0.05                      # + the motor lag
    bound = v * latency + v * v / (2 * a_max)
    travel = float(np.hypot(*(pose_of(rest)[:2] - pose_of(before)[:2])))
    print(f"crash at {v:.3f} m/s: zero command {1000 * (first_zero - t_b):.1f} ms (sim) after the press, "
          f"stopped {travel * 1000:.1f} mm later (bound {bound * 1000:.1f} mm)")
    # cmd_vel is best effort (REP-2003): on a loaded machine a dropped message lets the 0.1 s watchdog
    # dip the speed before the crash (seen: 0.4498 m/s); the stopping bound is what is checked
    assert v > 0.4 and travel <= bound
    # the goal interface refuses to move while latched; reset clears it
    p = off.odom_pose()
    res = off.result(off.send(off.goal([p[:2], p[:2] + [-0.5, 0.0]], heading_mode=1)))
    assert res.outcome == R.OUTCOME_REJECTED and "e-stop active" in res.message
    r = off.probe.wait_for_future(off.reset.call_async(off.Trigger.Request()), WAIT, "reset")
    assert r.success
    off.probe.wait_for(lambda: not off.probe.last("base/estop").active, WAIT, "e-stop cleared")


@needs_wiring
def test_doorway_creep_and_link_watchdog(launched):
    # centre 2 cm closer to door_105's east jamb (x = 12.45) than the side bumper's apothem
    x0 = 12.45 - SIDE + 0.02
    stack = launched("robot", rate=RATE, sets=LOW_SLIP + [f"sim.start_pose=[{x0:.4f}, 0.0, 1.5707963267948966]"],
                     extra_args=["--lockstep-with", "offboard"], use_sim_time=False)
    off = Offboard(stack.probe)
    R = off.FP.Result
    origin = pose_of(off.truth())
    n_bump = len(off.probe.messages["bumpers"])

    # --- the creep: 2 m north through the door (odom x = north) -------------------------------------
    res = off.result(off.send(off.goal([[0.0, 0.0], [2.0, 0.0]], speed=0.3, allow_contact=True)))
    assert res.outcome == R.OUTCOME_SUCCEEDED, res.message
    rest = off.wait_stopped()
    sets = [tuple(np.flatnonzero(m.pressed)) for m in off.probe.messages["bumpers"][n_bump:] if any(m.pressed)]
    kinds = sorted(set(sets))
    print(f"creep: contacts {kinds}; final {pose_of(rest).round(3).tolist()}")
    assert (9,) in kinds                                           # the east jamb on the right side
    for s in kinds:                                                # one contact: a bumper or a vertex pair
        assert len(s) == 1 or (len(s) == 2 and (s[1] - s[0]) in (1, 11)), s
    assert not any(m.active for m in off.estops())
    assert pose_of(rest)[1] > 1.0 + BODY + 0.5                     # through the door, inside office_105
    assert "guarded creep at 0.1 m/s" in res.message

    # --- the offboard side falls silent during a goal ----------------------------------------------
    p = off.odom_pose()
    fut = off.send(off.goal([p[:2], p[:2] + [1.5, 0.0]], speed=0.4))
    t_go = off.now()
    off.probe.wait_for(lambda: off.now() > t_go + 1.2, WAIT, "driving")
    off.heartbeat = False
    t_quiet = off.last_heartbeat
    res = off.result(fut)
    assert res.outcome == R.OUTCOME_ESTOPPED and "link watchdog" in res.message, res.message
    rest = off.wait_stopped()
    e = off.probe.last("base/estop")
    assert e.active and e.reason == e.REASON_WATCHDOG
    timeout, decel = 1.0, 0.5                                      # safety.link_timeout, safety.stop_decel
    t_rest = stamp_s(next(m for m in off.probe.messages["sim/ground_truth"] if stamp_s(m.header.stamp) > t_quiet
                          and math.hypot(m.twist.twist.linear.x, m.twist.twist.linear.y) < 0.002
                          and stamp_s(m.header.stamp) > t_quiet + timeout).header.stamp)
    print(f"watchdog: stopped {t_rest - t_quiet:.2f} s after the last heartbeat")
    assert t_rest - t_quiet <= timeout + 0.4 / decel + 0.3     # + heartbeat period, motor lag

    def diag_says():
        for m in off.probe.messages["/diagnostics"]:
            for st in m.status:
                kv = {v.key: v.value for v in st.values}
                if kv.get("link") == "tripped" and "link watchdog" in kv.get("estop", ""):
                    return True
        return False
    off.probe.wait_for(diag_says, WAIT, "watchdog on /diagnostics")
    # heartbeats alone do not clear it; a fresh command does
    off.heartbeat = True
    t_hb = off.now()
    off.probe.wait_for(lambda: off.now() > t_hb + 0.5, WAIT, "heartbeats")
    assert off.probe.last("base/estop").active
    off.twist = (0.0, 0.0, 0.0)
    off.probe.wait_for(lambda: not off.probe.last("base/estop").active, WAIT, "cleared by a command")
    off.twist = None
