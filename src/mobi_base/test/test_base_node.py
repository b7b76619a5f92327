"""BaseNode in-process on a private context, the simulator faked inside the test.

The fake simulator (on a Probe) runs in lockstep with the base: it publishes /clock and
wheels/state at t_k = k * 10 ms, waits (bounded, event driven) for the base's wheels/command of
that period, and integrates it through a motor with the robot's acceleration limit and the exact
kinematics of mobi_base.kinematics.
"""
import math

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry as OdometryMsg
from rclpy.parameter import Parameter

from mobi_common import se2
from mobi_common.description import RobotGeometry, load_robot
from mobi_common.testing import NodeRunner, Probe
from mobi_interfaces.srv import NewFrame
from mobi_base import kinematics as kin
from mobi_base.base_node import BaseNode, pose_cov_6x6, yaw_to_quaternion
from mobi_base.testing import DT, STEP_NS, LockstepSim


class FakeSim(LockstepSim):
    """The lockstep wheels and clock, plus the base's odom and diagnostics heard."""

    def __init__(self, probe: Probe, geom):
        super().__init__(probe, geom)
        probe.subscribe("odom", OdometryMsg)
        probe.subscribe("/diagnostics", DiagnosticArray)

    def connect(self):
        n = self.p.node
        self.p.wait_for(lambda: all(pub.get_subscription_count() > 0 for pub in
                                    (self.clock_pub, self.state_pub, self.cmd_pub))
                        and n.count_publishers("wheels/command") > 0
                        and n.count_publishers("odom") > 0, 10.0, "base node discovery")


@pytest.fixture(scope="module")
def setup():
    geom = RobotGeometry.from_description(load_robot())
    base = NodeRunner(lambda ctx: BaseNode(context=ctx, parameter_overrides=[
        Parameter("use_sim_time", Parameter.Type.BOOL, True),
        Parameter("odom_rate", Parameter.Type.DOUBLE, 0.0)]))
    probe = Probe("fake_sim")
    sim = FakeSim(probe, geom)
    try:
        sim.connect()
        yield sim, base.node, probe, geom
    finally:
        probe.close()
        base.close()


def _odom_pose(m):
    q = m.pose.pose.orientation
    return np.array([m.pose.pose.position.x, m.pose.pose.position.y, 2 * math.atan2(q.z, q.w)])


def test_drive_silence_and_new_frame(setup):
    sim, base, probe, geom = setup
    # startup: state and clock flow, the base commands zero
    for _ in range(5):
        cmd = sim.step()
        assert np.allclose(cmd.velocity, 0.0)
    assert list(cmd.name) == ["wheel_0", "wheel_1", "wheel_2"]
    # first new_frame: no motion yet, zero covariance, parent F_0
    client = probe.node.create_client(NewFrame, "base/new_frame")
    probe.wait_for(client.service_is_ready, 10.0, "base/new_frame")
    r = probe.wait_for_future(client.call_async(NewFrame.Request(name="start")), 5.0, "new_frame")
    assert r.success and r.transform.parent == "F_0" and r.transform.child == "start"
    assert abs(r.transform.x) < 1e-12 and max(abs(v) for v in r.transform.covariance) < 1e-15

    # drive: vx = 0.3 m/s, w = 0.2 rad/s, commanded every step for 3 s
    for k in range(300):
        cmd = sim.step(before_clock=lambda: sim.send_cmd(0.3, 0.0, 0.2))
    np.testing.assert_allclose(cmd.velocity, kin.inverse(0.3, 0.0, 0.2, geom), atol=1e-9)
    odom = probe.wait_for(lambda: [m for m in probe.messages["odom"]
                                   if m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == sim.ns - STEP_NS
                                   or m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == sim.ns],
                          5.0, "recent odom")[-1]
    est = _odom_pose(odom)
    assert est[0] > 0.5                                    # it moved forward...
    # ...and odometry follows the (noise-free) fake robot up to one step of lag
    lag_bound = 0.3 * DT + 1e-9
    assert np.linalg.norm(est[:2] - sim.pose[:2]) <= lag_bound + 1e-6
    assert odom.header.frame_id == "odom" and odom.child_frame_id == "base_link"
    c6 = np.array(odom.pose.covariance).reshape(6, 6)
    assert c6[1, 1] > 0 and c6[5, 5] > 0 and c6[0, 0] > 0 and c6[2, 2] == pytest.approx(1e-6)
    np.testing.assert_allclose(c6, c6.T)
    assert np.all(np.linalg.eigvalsh(c6) > -1e-15)
    assert odom.twist.twist.linear.x == pytest.approx(0.3, abs=0.01)
    assert odom.twist.twist.angular.z == pytest.approx(0.2, abs=0.01)

    # silence: the robot is stopped (all wheel rates zero) within 0.5 s
    t_last = sim.ns
    stopped = None
    for k in range(80):
        sim.step()
        if stopped is None and np.all(sim.rate == 0.0):
            stopped = sim.ns
    assert stopped is not None, "never stopped"
    print(f"fake sim: wheels stopped {(stopped - t_last) * 1e-9:.2f} s after the last cmd_vel")
    assert (stopped - t_last) * 1e-9 <= 0.5
    pose_stop = sim.pose.copy()

    # new_frame: the motion since "start" with its covariance, then restart
    r = probe.wait_for_future(client.call_async(NewFrame.Request(name="")), 5.0, "new_frame")
    tr = r.transform
    assert r.success and tr.parent == "start" and tr.child == "F_2"
    np.testing.assert_allclose([tr.x, tr.y], pose_stop[:2], atol=1e-6)
    assert se2.wrap(tr.theta - pose_stop[2]) == pytest.approx(0.0, abs=1e-6)
    c = np.array(tr.covariance).reshape(3, 3)
    np.testing.assert_allclose(c, base.odometry.cov, rtol=1e-9, atol=1e-18)   # started at the origin
    assert np.all(np.linalg.eigvalsh(c) > 0) and c[1, 1] > c[0, 0]            # cross-track dominates
    r = probe.wait_for_future(client.call_async(NewFrame.Request(name="next")), 5.0, "new_frame")
    assert r.transform.parent == "F_2" and abs(r.transform.x) < 1e-12

    # a resend (the same request_id: its answer was lost on the link) is answered again, unchanged,
    # and opens no frame; the next id opens the next frame from there
    for k in range(30):
        sim.step(before_clock=lambda: sim.send_cmd(0.2, 0.0, 0.0))
    first = probe.wait_for_future(client.call_async(NewFrame.Request(name="G_1", request_id=77)), 5.0, "new_frame")
    for k in range(30):
        sim.step(before_clock=lambda: sim.send_cmd(0.2, 0.0, 0.0))
    again = probe.wait_for_future(client.call_async(NewFrame.Request(name="G_1", request_id=77)), 5.0, "new_frame")
    assert first.success and again.success and first.transform.parent == "next" and first.transform.x > 0.005
    assert (again.transform.parent, again.transform.child, again.transform.x, list(again.transform.covariance)) == \
        (first.transform.parent, first.transform.child, first.transform.x, list(first.transform.covariance))
    assert again.message.endswith("(answered again)")
    nxt = probe.wait_for_future(client.call_async(NewFrame.Request(name="G_2", request_id=78)), 5.0, "new_frame")
    assert nxt.transform.parent == "G_1" and nxt.transform.x > 0.005     # the motion since G_1 was opened
    for k in range(80):                       # silence: at rest again for the next test
        sim.step()
    assert np.all(sim.rate == 0.0)


def test_bad_inputs_are_counted_and_ignored(setup):
    sim, base, probe, geom = setup
    n0 = len(probe.messages["/diagnostics"])
    counts0 = dict(base.diag.counts)
    pose0 = base.odometry.pose.copy()
    for _ in range(3):
        sim.step(before_clock=lambda: sim.send_cmd(float("nan"), 0.0, 0.0))
    sim.step(before_clock=lambda: sim.send_cmd(0.2, 0.0, 0.0, frame="map"))
    sim.publish_state(stamp_ns=sim.ns - 5 * STEP_NS)                       # out of order
    sim.publish_state(names=["a", "b", "c"])                               # wrong names
    sim.publish_state(stamp_ns=sim.ns + 1, positions=[0.0, float("inf"), 0.0])   # non-finite
    probe.wait_for(lambda: base.diag.counts.get("wheels_non_finite", 0) > counts0.get("wheels_non_finite", 0),
                   5.0, "rejections counted")
    cmd = None
    for _ in range(10):
        cmd = sim.step()
    assert np.allclose(cmd.velocity, 0.0)           # nothing was accepted: still stopped
    np.testing.assert_allclose(base.odometry.pose, pose0, atol=1e-12)
    for key in ("cmd_vel_non_finite", "cmd_vel_frame", "wheels_out_of_order", "wheels_names", "wheels_non_finite"):
        assert base.diag.counts.get(key, 0) > counts0.get(key, 0), key
    assert base.diag.counts["cmd_vel_non_finite"] - counts0.get("cmd_vel_non_finite", 0) == 3
    # and they appear on /diagnostics (published once per second of sim time)
    for _ in range(110):
        sim.step()

    def has_counts():
        for m in probe.messages["/diagnostics"][n0:]:
            kv = {v.key: v.value for st in m.status for v in st.values}
            if int(kv.get("rejected.cmd_vel_non_finite", 0)) >= 3 and "rejected.wheels_out_of_order" in kv:
                return True
        return False
    probe.wait_for(has_counts, 5.0, "rejections on /diagnostics")


def test_twist_source_extension_point(setup):
    """A source registered with set_twist_source drives the wheels; returning None hands back to
    cmd_vel (silent here), so the base stops; a twist filter (an e-stop gate) overrides the source."""
    sim, base, probe, geom = setup

    class Constant:
        name = "constant"

        def __init__(self, twist, periods):
            self.t, self.left = np.array(twist), periods

        def twist(self, now, dt):
            self.left -= 1
            return self.t if self.left >= 0 else None

    base.set_twist_source(Constant([0.0, 0.2, 0.3], 30))
    cmds = [sim.step() for _ in range(25)]
    np.testing.assert_allclose(cmds[-1].velocity, kin.inverse(0.0, 0.2, 0.3, geom), atol=1e-9)
    cmds = [sim.step() for _ in range(60)]           # source finished -> cmd_vel path, silent -> stop
    assert np.allclose(cmds[-1].velocity, 0.0) and np.all(sim.rate == 0.0)
    gate = {"on": True}
    base.add_twist_filter(lambda tw, now: np.zeros(3) if gate["on"] else tw)
    try:
        base.set_twist_source(Constant([0.3, 0.0, 0.0], 20))
        cmds = [sim.step() for _ in range(10)]
        assert all(np.allclose(c.velocity, 0.0) for c in cmds)
    finally:
        gate["on"] = False
        base.clear_twist_source()


def test_message_helpers():
    q = yaw_to_quaternion(math.pi / 2)
    assert q[2] == pytest.approx(math.sqrt(0.5)) and q[3] == pytest.approx(math.sqrt(0.5))
    c3 = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 5.0], [3.0, 5.0, 6.0]])
    c6 = np.array(pose_cov_6x6(c3, 1e-6)).reshape(6, 6)
    assert c6[0, 5] == 3.0 and c6[5, 1] == 5.0 and c6[5, 5] == 6.0 and c6[3, 3] == 1e-6
