"""base/follow_path, e-stop, guarded creep, sonar guard and link watchdog: the base node in-process
(BaseNode + mobi_base.autonomy on a private context), the simulator faked inside the test.

The fake simulator (a Probe) runs in lockstep with the base: every 10 ms of sim time it publishes
wheels/state, the offboard heartbeat, optional bumper and sonar messages, then /clock, waits
(bounded, event driven) for the base's wheels/command of that period and integrates it through an
acceleration-limited motor and the exact kinematics. Its pose is the truth the assertions use.
"""
import math

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import Pose2D, TwistStamped
from rclpy.action import ActionClient
from rclpy.parameter import Parameter
from sensor_msgs.msg import Range
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from mobi_common import se2
from mobi_common.description import RobotGeometry, load_robot
from mobi_common.node_util import LATCHED_QOS, RELIABLE_QOS
from mobi_common.testing import NodeRunner, Probe
from mobi_interfaces.action import FollowPath
from mobi_interfaces.msg import BumperState, EStop
from mobi_base import kinematics as kin
from mobi_base import safety as sf
from mobi_base.base_node import BaseNode
from mobi_base.testing import STEP_NS, LockstepSim, stamp

R = FollowPath.Result


class FakeSim(LockstepSim):
    """Lockstep wheels + clock + heartbeat; optional wall at x = wall_x (odom) seen by sonar_0..."""

    def __init__(self, probe: Probe, geom):
        super().__init__(probe, geom)
        n = probe.node
        self.bump_pub = n.create_publisher(BumperState, "bumpers", RELIABLE_QOS)
        self.sonar_pub = n.create_publisher(Range, "sonar/range", 10)
        self.hb_pub = n.create_publisher(Header, "base/heartbeat", 10)
        probe.subscribe("base/estop", EStop, LATCHED_QOS)
        self.client = ActionClient(n, FollowPath, "base/follow_path")
        self.heartbeat = True
        self.wall_x = None
        self.feedback = []

    def connect(self):
        n = self.p.node
        self.p.wait_for(lambda: all(pub.get_subscription_count() > 0 for pub in
                                    (self.clock_pub, self.state_pub, self.bump_pub, self.sonar_pub, self.hb_pub))
                        and n.count_publishers("wheels/command") > 0 and self.client.server_is_ready(),
                        10.0, "base node discovery")

    def bumpers(self, pressed_idx):
        m = BumperState()
        m.header.stamp = stamp(self.ns)
        m.pressed = [k in pressed_idx for k in range(12)]
        self.bump_pub.publish(m)

    def _sonar(self):
        if self.wall_x is None or (self.ns // STEP_NS) % 10:
            return
        for k, a in enumerate(self.geom.sonar_angles):
            ang = se2.wrap(self.pose[2] + a)
            if abs(ang) > math.radians(15):         # the wall's normal outside the cone: specular, no echo
                continue
            ox = self.pose[0] + self.geom.sonar_mount_radius * math.cos(ang)
            m = Range()
            m.header.stamp = stamp(self.ns)
            m.header.frame_id = f"sonar_{k}"
            m.range = float(self.wall_x - ox)
            self.sonar_pub.publish(m)

    def _inputs(self):
        if self.heartbeat:
            self.hb_pub.publish(Header(stamp=stamp(self.ns)))
        self._sonar()

    def send(self, goal: FollowPath.Goal):
        fut = self.p.in_spin(lambda: self.client.send_goal_async(
            goal, feedback_callback=lambda f: self.feedback.append(f.feedback)))
        gh = self.p.wait_for_future(fut, 5.0, "goal response")
        assert gh.accepted
        return gh, self.p.in_spin(gh.get_result_async)

    def run_until(self, fut, max_steps, before_clock=None):
        for _ in range(max_steps):
            if fut.done():
                return fut.result().result
            self.step(before_clock)
        # the result is sent by the node's executor after the last cycle: bounded wait
        return self.p.wait_for_future(fut, 5.0, "goal result").result

    def estop(self):
        return self.p.last("base/estop")


def goal(points, mode=FollowPath.Goal.MODE_SMOOTH_DRIVER, speed=0.4, **kw):
    g = FollowPath.Goal(frame_id="odom", mode=mode, heading_mode=kw.pop("heading_mode", 0),
                        max_speed=speed, max_accel=0.5, max_lat_accel=0.5, max_lat_jerk=1.0, max_yaw_rate=0.6)
    g.points = [Pose2D(x=float(p[0]), y=float(p[1]), theta=float(p[2]) if len(p) > 2 else 0.0) for p in points]
    for k, v in kw.items():
        setattr(g, k, v)
    return g


@pytest.fixture(scope="module")
def setup():
    geom = RobotGeometry.from_description(load_robot())
    base = NodeRunner(lambda ctx: BaseNode(context=ctx, parameter_overrides=[
        Parameter("use_sim_time", Parameter.Type.BOOL, True),
        Parameter("safety.link_timeout", Parameter.Type.DOUBLE, 0.5)]))
    probe = Probe("fake_sim_fp")
    sim = FakeSim(probe, geom)
    try:
        sim.connect()
        for _ in range(3):
            sim.step()
        yield sim, base, probe
    finally:
        probe.close()
        base.close()


def _here(sim):
    return sim.pose.copy()


def test_reason_codes_match_the_message():
    assert (sf.REASON_NONE, sf.REASON_BUMPER, sf.REASON_WATCHDOG, sf.REASON_MANUAL, sf.REASON_HARD_CONTACT) == \
        (EStop.REASON_NONE, EStop.REASON_BUMPER, EStop.REASON_WATCHDOG, EStop.REASON_MANUAL,
         EStop.REASON_HARD_CONTACT)


def test_straight_goal_succeeds_and_reports(setup):
    sim, base, probe = setup
    p0 = _here(sim)
    sim.feedback.clear()
    _, fut = sim.send(goal([p0, p0 + [1.0, 0.0, 0.0]]))
    res = sim.run_until(fut, 600)
    assert res.outcome == R.OUTCOME_SUCCEEDED, res.message
    assert abs(res.final_pose.x - (p0[0] + 1.0)) < 0.006 and abs(res.final_pose.y - p0[1]) < 0.006
    assert 0.0 <= res.rms_tracking_error < 0.005
    np.testing.assert_allclose(sim.pose[:2], p0[:2] + [1.0, 0.0], atol=0.006)   # the fake's truth
    prog = [f.progress for f in sim.feedback]
    assert len(prog) > 10 and prog == sorted(prog) and prog[-1] > 0.95
    assert max(f.tracking_error for f in sim.feedback) < 0.02


@pytest.mark.parametrize("patch, reason", [
    (dict(points=[(0, 0)]), "fewer than 2 points"),
    (dict(points=[(0, 0), (float("nan"), 1.0)]), "NaN"),
    (dict(max_speed=0.0), "max_speed must be"),
    (dict(max_lat_jerk=-1.0), "max_lat_jerk must be"),
    (dict(frame_id="map"), "not the odometry frame"),
    (dict(mode=7), "mode must be"),
    (dict(points=[(0, 0), (1.0, 0.0), (1.0, 0.02)]), "does not fit"),
])
def test_invalid_goals_are_rejected_with_the_reason(setup, patch, reason):
    sim, base, probe = setup
    p0 = _here(sim)
    pts = [tuple(p0[:2] + np.array(p)) for p in patch.pop("points", [(0, 0), (1, 0)])]
    g = goal(pts, **patch)
    before = base.node.diag.counts.get("follow_path_goal", 0)
    _, fut = sim.send(g)
    res = sim.run_until(fut, 20)
    assert res.outcome == R.OUTCOME_REJECTED and reason in res.message, res.message
    assert base.node.diag.counts["follow_path_goal"] == before + 1
    np.testing.assert_allclose(sim.pose, p0, atol=1e-9)      # nothing moved


def test_bumper_estop_zeroes_in_the_callback_latches_and_resets(setup):
    sim, base, probe = setup
    p0 = _here(sim)
    _, fut = sim.send(goal([p0, p0 + [2.0, 0.0, 0.0]]))
    for _ in range(150):
        sim.step()
    assert np.max(np.abs(sim.rate)) > 2.0                    # driving
    n_before = len(probe.messages["wheels/command"])
    sim.bumpers([0])
    # the zero command comes from the bumper callback: no clock tick in between
    zero = probe.wait_for(lambda: next((m for m in probe.messages["wheels/command"][n_before:]
                                        if not any(m.velocity)), None), 5.0, "zero wheels/command")
    assert zero.header.stamp.sec * 10**9 + zero.header.stamp.nanosec == sim.ns
    res = sim.run_until(fut, 50)
    assert res.outcome == R.OUTCOME_ESTOPPED and "bumpers [0]" in res.message
    e = probe.wait_for(lambda: (m := sim.estop()) is not None and m.active and m, 5.0, "estop latched")
    assert e.reason == EStop.REASON_BUMPER and e.bumpers[0] and not any(e.bumpers[1:])
    for _ in range(30):
        cmd = sim.step()
        assert not any(cmd.velocity)
    # a new goal is rejected while latched
    _, fut = sim.send(goal([sim.pose, sim.pose + [0.5, 0.0, 0.0]]))
    res = sim.run_until(fut, 20)
    assert res.outcome == R.OUTCOME_REJECTED and "e-stop active" in res.message
    # reset while still pressed: acknowledged, motion into bumper 0 blocked, away allowed
    client = probe.node.create_client(Trigger, "base/reset_estop")
    probe.wait_for(client.service_is_ready, 5.0, "reset service")
    r = probe.wait_for_future(client.call_async(Trigger.Request()), 5.0, "reset")
    assert r.success and "acknowledged bumpers [0]" in r.message
    probe.wait_for(lambda: not sim.estop().active, 5.0, "estop cleared")
    assert base.node.autonomy.latch.gate([0.3, 0.1, 0.2]).tolist() == [0.0, 0.1, 0.2]
    assert base.node.autonomy.latch.gate([-0.3, 0.1, 0.0]).tolist() == [-0.3, 0.1, 0.0]
    sim.bumpers([])
    for _ in range(5):
        sim.step()
    assert not base.node.autonomy.latch.ack.any()


def test_guarded_creep_allows_brushing_and_stops_on_hard_contact(setup):
    sim, base, probe = setup
    p0 = _here(sim)
    _, fut = sim.send(goal([p0, p0 + [1.5, 0.0, 0.0]], speed=0.4, allow_contact=True))
    for _ in range(100):
        sim.step()
    assert base.node.autonomy.monitor is not None
    v = kin.forward(sim.rate, sim.geom)
    assert 0.05 < v[0] <= 0.1 + 0.002                         # capped at the creep speed (+ feedback)
    # a door edge brushing the left side: bumper 2, vertex 2-3, bumper 3, vertex 3-4, bumper 4
    for pressed in ([2], [2, 3], [3], [3, 4], [4]):
        for _ in range(10):
            sim.step(before_clock=lambda: sim.bumpers(pressed))
    assert not base.node.autonomy.latch.active and fut.done() is False
    assert sim.estop() is None or not sim.estop().active
    for _ in range(20):
        sim.step(before_clock=lambda: sim.bumpers([]))
    # a wall met face-on (three bumpers): hard contact
    sim.bumpers([2, 3, 4])
    res = sim.run_until(fut, 50)
    assert res.outcome == R.OUTCOME_ESTOPPED and "planar contact" in res.message
    e = probe.wait_for(lambda: (m := sim.estop()) is not None and m.active and m, 5.0, "estop")
    assert e.reason == EStop.REASON_HARD_CONTACT
    sim.bumpers([])
    client = probe.node.create_client(Trigger, "base/reset_estop")
    probe.wait_for(client.service_is_ready, 5.0, "reset service")
    assert probe.wait_for_future(client.call_async(Trigger.Request()), 5.0, "reset").success
    for _ in range(5):
        sim.step()


def test_sonar_guard_slows_stops_and_reports_obstructed(setup):
    sim, base, probe = setup
    s = base.node.autonomy.settings
    p0 = _here(sim)
    sim.wall_x = p0[0] + 1.6                                   # a wall 1.6 m ahead, the goal 3 m ahead
    body = 0.345
    _, fut = sim.send(goal([p0, p0 + [3.0, 0.0, 0.0]], speed=0.5))
    speeds = []
    res = sim.run_until(fut, 800, before_clock=lambda: speeds.append(kin.forward(sim.rate, sim.geom)[0]))
    assert res.outcome == R.OUTCOME_OBSTRUCTED and "sonar_0" in res.message, res.message
    gap = sim.wall_x - sim.pose[0] - body
    # stopped short of the wall, no further than the margin plus what one sonar period lets it drift
    assert s.guard_margin - 0.02 <= gap <= s.guard_margin + 0.12, gap
    assert max(speeds) > 0.3 and abs(speeds[-1]) < 0.02
    sim.wall_x = None
    for _ in range(60):                                        # readings age out
        sim.step()


def test_cancel_preempt_and_rotate(setup):
    sim, base, probe = setup
    p0 = _here(sim)
    gh, fut = sim.send(goal([p0, p0 + [0.0, -2.0, 0.0]], heading_mode=FollowPath.Goal.HEADING_FIXED))
    for _ in range(150):
        sim.step()
    cf = gh.cancel_goal_async()
    res = sim.run_until(fut, 200)
    assert res.outcome == R.OUTCOME_CANCELED
    assert np.max(np.abs(sim.rate)) < 1e-9 and abs(sim.pose[2] - p0[2]) < 0.01
    assert probe.wait_for_future(cf, 5.0, "cancel response") is not None
    # preemption: a second goal replaces the first, which ends CANCELED
    p1 = _here(sim)
    _, f1 = sim.send(goal([p1, p1 + [0.0, 1.0, 0.0]], heading_mode=FollowPath.Goal.HEADING_FIXED))
    for _ in range(50):
        sim.step()
    _, f2 = sim.send(goal([sim.pose, p1 + [0.5, 0.0, 0.0]], heading_mode=FollowPath.Goal.HEADING_FIXED,
                          speed=0.3))
    r1 = sim.run_until(f1, 20)
    assert r1.outcome == R.OUTCOME_CANCELED and "preempted" in r1.message
    r2 = sim.run_until(f2, 800)
    assert r2.outcome == R.OUTCOME_SUCCEEDED, r2.message
    np.testing.assert_allclose(sim.pose[:2], p1[:2] + [0.5, 0.0], atol=0.006)
    # rotate in place by 90 deg
    th0 = sim.pose[2]
    g = goal([], mode=FollowPath.Goal.MODE_ROTATE, rotate_angle=math.pi / 2, max_speed=0.0)
    _, f3 = sim.send(g)
    r3 = sim.run_until(f3, 800)
    assert r3.outcome == R.OUTCOME_SUCCEEDED, r3.message
    assert se2.wrap(sim.pose[2] - th0 - math.pi / 2) == pytest.approx(0.0, abs=0.006)


def test_link_watchdog_stops_and_needs_a_fresh_command(setup):
    sim, base, probe = setup
    timeout = base.node.autonomy.settings.link_timeout
    p0 = _here(sim)
    _, fut = sim.send(goal([p0, p0 + [3.0, 0.0, 0.0]], speed=0.4))
    for _ in range(150):
        sim.step()
    assert np.max(np.abs(sim.rate)) > 2.0
    sim.heartbeat = False
    t_silent = sim.ns
    stopped = None
    for _ in range(200):
        sim.step()
        if stopped is None and np.max(np.abs(sim.rate)) < 1e-9:
            stopped = sim.ns
            break
    res = sim.run_until(fut, 50)
    assert res.outcome == R.OUTCOME_ESTOPPED and "link watchdog" in res.message
    # stopped within the watchdog time plus the controlled stop from 0.4 m/s at stop_decel
    bound = timeout + 0.4 / base.node.autonomy.settings.stop_decel + 0.05
    assert stopped is not None and (stopped - t_silent) * 1e-9 <= bound
    e = probe.wait_for(lambda: (m := sim.estop()) is not None and m.active and m, 5.0, "estop")
    assert e.reason == EStop.REASON_WATCHDOG
    # heartbeats alone do not move it again; a fresh cmd_vel does
    sim.heartbeat = True
    for _ in range(20):
        assert not any(sim.step().velocity)
    assert sim.estop().active
    # commands sent before the link was lost, delivered after it returned, are stale: refused and
    # counted, they neither clear the trip nor move the robot; an unstamped one cannot be told apart
    trip = base.node.autonomy.watchdog.last_trip
    assert trip is not None and t_silent * 1e-9 < trip
    stale0 = base.node.diag.counts.get("command_stale", 0)

    def twist(at_ns):
        def send():
            m = TwistStamped()
            m.header.stamp = stamp(at_ns) if at_ns else stamp(0)
            m.twist.linear.x = 0.1
            sim.cmd_pub.publish(m)
        return send
    for old_ns in (t_silent, 0):
        for _ in range(20):
            assert not any(sim.step(before_clock=twist(old_ns)).velocity)
        assert sim.estop().active
    fut_stale = sim.p.in_spin(lambda: sim.client.send_goal_async(
        goal([p0, p0 + [1.0, 0.0, 0.0]], speed=0.4, start_time=stamp(t_silent))))
    assert not sim.p.wait_for_future(fut_stale, 5.0, "stale goal response").accepted
    assert base.node.diag.counts.get("command_stale", 0) >= stale0 + 41
    assert sim.estop().active and not any(sim.step().velocity)

    def cmd():
        twist(sim.ns)()
    for _ in range(40):
        c = sim.step(before_clock=cmd)
    assert any(c.velocity)
    probe.wait_for(lambda: not sim.estop().active, 5.0, "watchdog cleared")
    for _ in range(60):
        sim.step()


def test_base_autonomy_yaml_matches_the_settings():
    """config/base_autonomy.yaml: node 'base', exactly the settings' fields with their defaults."""
    import dataclasses
    from pathlib import Path

    import yaml

    from mobi_base.follow_path_server import FollowPathSettings
    from mobi_base.follower import FollowerSettings

    path = Path(__file__).resolve().parents[1] / "config" / "base_autonomy.yaml"
    params = yaml.safe_load(path.read_text())["base"]["ros__parameters"]
    assert params.pop("sonar_frame_prefix") == "sonar_"
    for key, cls in (("safety", sf.SafetySettings), ("follow_path", FollowPathSettings),
                     ("follower", FollowerSettings)):
        sub = params.pop(key)
        assert set(sub) == {f.name for f in dataclasses.fields(cls)}, key
        for f in dataclasses.fields(cls):
            assert sub[f.name] == pytest.approx(f.default, rel=1e-12), f"{key}.{f.name}"
    assert not params


def test_bspline_goal_turns_first_when_the_heading_is_off(setup):
    """HEADING_TANGENT with the path starting 90 deg off the robot's heading: a ROTATE is chained
    first (said in the result), then the B-spline through the knots; ends on the last knot, facing
    along the final tangent."""
    sim, base, probe = setup
    p0 = _here(sim)
    c, s = math.cos(p0[2]), math.sin(p0[2])
    left = np.array([-s, c])                                    # 90 deg left of the robot
    fwd = np.array([c, s])
    knots = [p0[:2], p0[:2] + 0.6 * left, p0[:2] + 1.2 * left + 0.3 * fwd]
    _, fut = sim.send(goal(knots, mode=FollowPath.Goal.MODE_BSPLINE, speed=0.3))
    res = sim.run_until(fut, 1500)
    assert res.outcome == R.OUTCOME_SUCCEEDED and "in place first" in res.message, res.message
    np.testing.assert_allclose(sim.pose[:2], knots[-1], atol=0.006)
    assert res.rms_tracking_error < 0.01
