"""Replaying a recorded run into a fresh base reproduces the recorded odometry.

Run 1: the probe drives encoder angles (wheels/state) and sim time (/clock) for a known motion
into base A; the recorder process (stamps from /clock) records /clock, wheels/state and A's odom.
Run 2: a fresh base B gets only the bag's wheels/state and /clock from the player; B's odometry
must equal the recorded one, stamp by stamp.
"""
from __future__ import annotations

import signal
import threading

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from mobi_bag.storage import open_bag

base_node = pytest.importorskip("mobi_base.base_node")
from mobi_base import kinematics  # noqa: E402
from mobi_common.description import RobotGeometry, load_robot  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402

from mobi_bag.testing import PlayerHarness, start_recorder, stop_recorder  # noqa: E402

DEEP = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
N_STEPS = 200
DT = 0.01
T_START = 100.0


class BaseHarness:
    """A base node on a private context in namespace ``ns`` with /clock remapped to ``ns``/clock
    (other test sessions that share the ROS domain publish /clock and wheels/state too)."""

    def __init__(self, ns: str):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = base_node.BaseNode(context=self.context, namespace=ns,
                                       cli_args=["--ros-args", "-r", f"/clock:={ns}/clock"],
                                       parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, True)])
        self.ex = SingleThreadedExecutor(context=self.context)
        self.ex.add_node(self.node)
        self.t = threading.Thread(target=self._spin, daemon=True)
        self.t.start()

    def _spin(self):
        while self.context.ok():
            try:
                self.ex.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001
                return

    def close(self):
        rclpy.try_shutdown(context=self.context)
        self.t.join(5)
        self.node.destroy_node()


def _odom_rows(msgs):
    return {(m.header.stamp.sec, m.header.stamp.nanosec):
            (m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.orientation.z,
             m.pose.pose.orientation.w, m.pose.covariance[0], m.pose.covariance[35])
            for m in msgs}


def test_replay_into_fresh_base_reproduces_odometry(tmp_path, probe, ns):
    geom = RobotGeometry.from_description(load_robot())
    rates = np.asarray(kinematics.inverse(0.2, 0.05, 0.3, geom), float)   # a curved drive
    bag_dir = tmp_path / "run"
    base_a = BaseHarness(ns)
    rec = start_recorder(bag_dir, "/clock", f"{ns}/wheels/state", f"{ns}/odom", "--use-sim-time",
                         "--chunk-interval", "0.2", "--ros-args", "-r", f"/clock:={ns}/clock")
    try:
        clock_pub = probe.node.create_publisher(Clock, f"{ns}/clock", DEEP)
        wheels_pub = probe.node.create_publisher(JointState, f"{ns}/wheels/state", DEEP)
        odom_a = []
        probe.node.create_subscription(Odometry, f"{ns}/odom", odom_a.append, DEEP)
        probe.wait_for(lambda: wheels_pub.get_subscription_count() >= 2 and clock_pub.get_subscription_count() >= 2
                       and base_a.node.odom_pub.get_subscription_count() >= 2, 30.0,
                       "base A and the recorder matched")
        # lockstep: the next step is published once base A took the previous one (its input is
        # best effort, depth 10: a burst on a loaded machine could overflow it)
        took = threading.Event()
        base_a.node.on_odometry(lambda *a: took.set())
        for k in range(N_STEPS):
            t = T_START + k * DT
            sec, nsec = int(t), int(round((t - int(t)) * 1e9))
            c = Clock()
            c.clock.sec, c.clock.nanosec = sec, nsec
            clock_pub.publish(c)
            js = JointState(name=["wheel_0", "wheel_1", "wheel_2"], position=[float(a) for a in rates * k * DT],
                            velocity=[float(r) for r in rates])
            js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
            took.clear()
            wheels_pub.publish(js)
            if k == 0:
                probe.wait_for(lambda: base_a.node.odometry.initialized, 10.0, "base A took the first step")
            else:
                assert took.wait(10.0), f"base A did not take step {k}"
        # base A publishes odom at 50 Hz of stamp time: every other wheels/state after the first
        expected = N_STEPS // 2
        probe.wait_for(lambda: len(odom_a) >= expected, 20.0, f"{expected} odom from base A")
        assert wheels_pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
        assert base_a.node.odom_pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
    finally:
        out, err = stop_recorder(rec, signal.SIGINT)
        base_a.close()
    assert rec.returncode == 0, err[-2000:]
    bag = open_bag(bag_dir)
    assert set(bag.topics) == {f"{ns}/clock", f"{ns}/wheels/state", f"{ns}/odom"}
    assert bag.topics[f"{ns}/wheels/state"].count == N_STEPS
    recorded = [deserialize_message(d, Odometry) for _, _, d in bag.messages([f"{ns}/odom"])]
    assert len(recorded) == len(odom_a) == expected
    assert _odom_rows(recorded) == _odom_rows(odom_a)
    # log times are sim time at reception: the /clock published just before each wheels/state
    # (or, if that /clock was received a little later, the previous one)
    steps = [(t, deserialize_message(d, JointState).header.stamp) for _, t, d in bag.messages([f"{ns}/wheels/state"])]
    lag = np.array([(s.sec * 10**9 + s.nanosec) - t for t, s in steps], float) / (DT * 1e9)
    assert np.all(lag > -1e-6), "a log time ahead of the clock that preceded the message"
    assert np.all(np.abs(lag - np.round(lag)) < 1e-6), "log times are /clock values"
    assert np.median(lag) < 1.5

    # run 2: fresh base, only the inputs
    base_b = BaseHarness(ns)
    odom_b = []
    probe.node.create_subscription(Odometry, f"{ns}/odom", odom_b.append, DEEP)
    # rate 0.5: base B's wheels/state subscription is best effort, depth 10 (its design); a slow
    # turn of its executor on a loaded machine must not overflow it
    pl = PlayerHarness(bag=str(bag_dir), topics=[f"{ns}/wheels/state", f"{ns}/clock"], rate=0.5)
    try:
        probe.wait_for(lambda: base_b.node.odom_pub.get_subscription_count() >= 1, 20.0, "probe sees base B")
        pl.start(probe, [f"{ns}/wheels/state", f"{ns}/clock"])
        assert pl.join(90.0) == 2 * N_STEPS
        probe.wait_for(lambda: len(odom_b) >= expected, 20.0, "odom from base B")
    finally:
        pl.close()
        base_b.close()
    rec_rows, rep_rows = _odom_rows(recorded), _odom_rows(odom_b)
    assert rec_rows.keys() == rep_rows.keys()
    for k in rec_rows:
        # pose (x, y, qz, qw) to 1e-12; covariance diagonal to 1e-6 relative (a message lost by the
        # best-effort input would merge two encoder steps: same pose, covariance differs ~1e-7)
        np.testing.assert_allclose(rep_rows[k][:4], rec_rows[k][:4], rtol=0, atol=1e-12)
        np.testing.assert_allclose(rep_rows[k][4:], rec_rows[k][4:], rtol=1e-6, atol=0)
    # and the run really moved: about 0.2 m/s for ~2 s along a curve
    last = rec_rows[max(rec_rows)]
    assert 0.25 < float(np.hypot(last[0], last[1])) < 0.45
