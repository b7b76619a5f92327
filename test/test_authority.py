"""Command authority through real processes (docs/authority.md): the sim profile's robot side (sim
and base, in lockstep at rate 0) with the launcher's run key. A foreign node on the same domain
(this test's probe, which has no key) publishes cmd_vel at 100 Hz, signs twists with a key of its
own, and sends unsigned, wrongly signed and replayed follow_path goals: the robot's truth pose does
not move, and the base counts every refusal on /diagnostics. A goal signed with the run's key then
moves it (the lock is not merely jammed)."""
from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

pytestmark = pytest.mark.integration

WAIT = 120.0


def _ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _xy(msg) -> np.ndarray:
    return np.array([msg.pose.pose.position.x, msg.pose.pose.position.y])


def test_only_the_authorised_commander_moves_the_robot(launched):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Pose2D, TwistStamped
    from nav_msgs.msg import Odometry
    from rclpy.action import ActionClient
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from mobi_common import authority
    from mobi_common.node_util import RELIABLE_QOS
    from mobi_interfaces.action import FollowPath
    from mobi_interfaces.msg import AuthorizedTwist

    stack = launched("sim", rate=0.0, extra_args=["--host", "robot"],
                     sets=["sim.lockstep.participants=[base]", "base.safety.link_timeout=0.0"])
    probe = stack.probe
    probe.subscribe("sim/ground_truth", Odometry, QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE), keep=100000)
    probe.subscribe("odom", Odometry, RELIABLE_QOS, keep=10)
    probe.subscribe("/diagnostics", DiagnosticArray, RELIABLE_QOS, keep=2000)
    follow = probe.in_spin(lambda: ActionClient(probe.node, FollowPath, "base/follow_path"))
    probe.wait_for(lambda: follow.server_is_ready() and probe.last("odom") and probe.last("sim/ground_truth"),
                   WAIT, "base/follow_path, odom, truth")

    def send(goal):
        """The goal's answer; sent again when unanswered for 10 s (as the planner does: a request can
        be lost before the server's reader matched it)."""
        for _ in range(6):
            f = probe.in_spin(lambda: follow.send_goal_async(goal))
            try:
                return probe.wait_for_future(f, 10.0, "goal answered")
            except TimeoutError:
                continue
        raise TimeoutError("follow_path goal never answered")

    def leg(length: float) -> FollowPath.Goal:
        o = probe.last("odom").pose.pose.position
        g = FollowPath.Goal(frame_id="odom", mode=FollowPath.Goal.MODE_SMOOTH_DRIVER,
                            heading_mode=FollowPath.Goal.HEADING_FIXED, max_speed=0.3, max_accel=0.4,
                            max_lat_accel=0.4, max_lat_jerk=1.0, max_yaw_rate=0.5)
        g.points = [Pose2D(x=o.x, y=o.y), Pose2D(x=o.x + length, y=o.y)]
        return g

    start = _xy(probe.last("sim/ground_truth"))
    n_truth0 = len(probe.messages["sim/ground_truth"])
    plain = probe.in_spin(lambda: probe.node.create_publisher(TwistStamped, "cmd_vel", RELIABLE_QOS))
    forged = probe.in_spin(lambda: probe.node.create_publisher(AuthorizedTwist, "cmd_vel/authorized", RELIABLE_QOS))
    probe.wait_for(lambda: plain.get_subscription_count() > 0 and forged.get_subscription_count() > 0,
                   WAIT, "the base's cmd_vel subscriptions")
    stranger = authority.Signer(bytes(range(32)), "planner")     # a key of its own, a plausible name
    stop = threading.Event()
    sent = {"plain": 0, "forged": 0}

    clock = probe.node.get_clock()

    def flood():                       # 100 Hz of sim time, as a foreign commander would
        tw = TwistStamped()
        tw.header.frame_id = "base_link"
        tw.twist.linear.x, tw.twist.angular.z = 0.5, 0.3
        nxt = clock.now().nanoseconds
        while not stop.is_set():
            if clock.now().nanoseconds >= nxt:
                plain.publish(tw)
                forged.publish(authority.authorized_twist(stranger, tw))
                sent["plain"] += 1
                sent["forged"] += 1
                nxt += 10_000_000
            else:
                stop.wait(0.001)
    th = threading.Thread(target=flood, daemon=True)
    t_start = clock.now().nanoseconds
    th.start()
    try:
        unsigned = send(leg(0.5))
        wrong = send(authority.sign_goal(stranger, leg(0.5)))
        probe.wait_for(lambda: clock.now().nanoseconds - t_start > 3e9, WAIT, "3 s (sim) of flooding")
    finally:
        stop.set()
        th.join(5)
    assert not unsigned.accepted and not wrong.accepted
    # every truth message of the flood's span of sim time (the sim went on meanwhile: wait for it)
    t_end = probe.node.get_clock().now().nanoseconds
    probe.wait_for(lambda: _ns(probe.last("sim/ground_truth")) >= t_end, WAIT, "truth past the flood")
    truth = [m for m in probe.messages["sim/ground_truth"][n_truth0:] if _ns(m) <= t_end]
    moved = max(float(np.linalg.norm(_xy(m) - start)) for m in truth)
    sim_s = (_ns(truth[-1]) - _ns(truth[0])) * 1e-9
    print(f"foreign commander: {sent['plain']} plain and {sent['forged']} forged cmd_vel, 2 goals over "
          f"{sim_s:.1f} s of sim time ({len(truth)} truth poses); the robot moved {moved * 1e3:.4f} mm")
    assert sim_s > 2.5 and sent["plain"] >= 200 and moved < 1e-4

    def counts():
        for arr in reversed(probe.messages["/diagnostics"]):
            for st in arr.status:
                if st.name.startswith("base"):
                    kv = {v.key: v.value for v in st.values}
                    if "rejected.cmd_vel_unauthorized" in kv:
                        return kv
        return None
    kv = probe.wait_for(lambda: (k := counts()) and int(k.get("rejected.cmd_vel_unauthorized", 0)) >= 400
                        and int(k.get("rejected.goal_unauthorized", 0)) >= 2 and k, WAIT,
                        "the base's counted refusals on /diagnostics")
    assert kv["command_authority"] == "on"
    # the run's key moves it; the same signed goal replayed is refused
    g = authority.sign_goal(stack.run.signer("test"), leg(0.3))
    h = send(g)
    if not h.accepted:
        probe.wait_for(lambda: int(counts().get("rejected.goal_unauthorized", 0)) >= 3, 10.0, "the refusal")
    assert h.accepted, counts().get("last_rejected.goal_unauthorized")
    res = probe.wait_for_future(probe.in_spin(h.get_result_async), WAIT, "the signed leg's result").result
    assert res.outcome == FollowPath.Result.OUTCOME_SUCCEEDED, res.message
    assert not send(g).accepted
    end = _xy(probe.last("sim/ground_truth"))
    assert 0.25 < math.hypot(*(end - start)) < 0.35
    assert stack.stop() == 0
