"""The sim profile through the real launcher: a rotational scan through the base, features on the
topic (issue 11's integration must-show). Real processes over DDS: sim (lockstep with the base),
base, stereo, sonar."""
from __future__ import annotations

import math

import pytest

from mobi_launch.profile import module_exists

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not module_exists("mobi_sonar.sonar_node"), reason="needs mobi_sonar.sonar_node"),
]

WAIT = 120.0     # [s] wall: six rotation steps and 12 x 2 x 6 readings on a loaded 2-core machine


def test_rotational_scan_through_the_base_publishes_features(launched):
    from rclpy.action import ActionClient

    from mobi_common.node_util import LATCHED_QOS
    from mobi_interfaces.action import RotationalScan
    from mobi_interfaces.msg import SonarFeatures, SonarScan

    stack = launched("sim", rate=0.0, record=True)
    probe = stack.probe
    probe.subscribe("sonar/features", SonarFeatures, LATCHED_QOS)
    probe.subscribe("sonar/scan", SonarScan, LATCHED_QOS)
    client = probe.in_spin(lambda: ActionClient(probe.node, RotationalScan, "sonar/rotational_scan"))
    probe.wait_for(client.server_is_ready, WAIT, "the sonar node's rotational_scan server")
    # twelve 5-degree steps: with twelve sensors 30 degrees apart, every bearing at 5-degree spacing, twice
    goal = RotationalScan.Goal(step_angle=math.radians(5.0), steps=12, readings_per_step=3, frame_id="stop_0")
    handle = probe.wait_for_future(probe.in_spin(lambda: client.send_goal_async(goal)), WAIT, "goal accepted")
    assert handle.accepted
    res = probe.wait_for_future(probe.in_spin(handle.get_result_async), WAIT, "scan result").result
    assert res.success, res.message
    scan, feats = res.scan, res.features
    assert scan.header.frame_id == "stop_0" and len(scan.readings) == 12 * 3 * 12
    # the base really turned: the last step's readings were taken about 55 deg from the first
    thetas = [r.robot_pose.theta for r in scan.readings]
    assert math.degrees(max(thetas) - min(thetas)) == pytest.approx(55.0, abs=4.0)   # each step ends within ~0.3 deg
    assert all(len(r.robot_pose_covariance) == 9 for r in scan.readings)
    # the robot starts in corridor_1 (2 m wide) at y = 0, facing east: both side walls as lines 1 m
    # away with normals at +-90 deg in the scan frame (base_link at the start); with this short a
    # scan they may stay "wall or corner" (may_be_corner): the full 72-step scan decides them
    # (the sonar node is no lockstep participant: which firings a step gets depends on when its goal
    # reached the base, so the fit is checked against its own covariance, at 4 sigma)
    def fits(ln, want):
        tol_a = max(math.radians(3), 4 * math.sqrt(ln.covariance[3]))
        tol_r = max(0.05, 4 * math.sqrt(ln.covariance[0]))
        return abs(math.remainder(ln.alpha - want, 2 * math.pi)) < tol_a and abs(ln.rho - 1.0) < tol_r

    for want in (math.pi / 2, -math.pi / 2):
        near = [ln for ln in feats.lines if fits(ln, want)]
        assert near, (f"no wall line with normal {math.degrees(want):.0f} deg: "
                      f"{[(l.rho, l.alpha, math.sqrt(l.covariance[3])) for l in feats.lines]}")
        assert near[0].covariance[0] > 0 and near[0].covariance[3] > 0
        print(f"wall {math.degrees(want):.0f}: alpha {math.degrees(near[0].alpha):.2f} deg, sigma {math.degrees(math.sqrt(near[0].covariance[3])):.2f}, rho {near[0].rho:.3f}")
    assert len(feats.free_space.points) >= 3
    # a second scan from the same stop (turned by the first): combined with the first (two viewpoints;
    # here the same place, so it fuses what both saw) and reported on /diagnostics
    goal2 = RotationalScan.Goal(step_angle=math.radians(5.0), steps=12, readings_per_step=3, frame_id="stop_0b")
    h2 = probe.wait_for_future(probe.in_spin(lambda: client.send_goal_async(goal2)), WAIT, "goal 2 accepted")
    res2 = probe.wait_for_future(probe.in_spin(h2.get_result_async), WAIT, "scan 2 result").result
    assert res2.success, res2.message
    # ... and the same on the latched topics
    got = probe.wait_for(lambda: (m := probe.last("sonar/features")) and m.header.frame_id == "stop_0b" and m,
                         WAIT, "sonar/features of the second scan")
    assert len(got.lines) == len(res2.features.lines)
    assert len(probe.wait_for(lambda: probe.last("sonar/scan"), WAIT, "sonar/scan").readings) == len(scan.readings)
    # the run's bag holds the scan, and the Fig 7 tool draws it from there
    from diagnostic_msgs.msg import DiagnosticArray

    from mobi_bag.testing import recorder_message_counts
    heard = recorder_message_counts(probe.node)
    two = {}

    def on_diag2(msg):
        for st in msg.status:
            for kv in st.values:
                if kv.key == "sonar.two_views":
                    two["v"] = kv.value
    probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag2, 50)
    probe.wait_for(lambda: heard.get("/sonar/scan", 0) >= 2 and heard.get("/sonar/features", 0) >= 2 and two, WAIT,
                   "the recorder counting both scans, and the two-view report on /diagnostics")
    assert "corners_fused" in two["v"]
    assert stack.stop() == 0
    import subprocess
    import sys
    out = stack.run_dir / "fig7.png"
    run = subprocess.run([sys.executable, "-m", "mobi_sonar.cli", "figure", "--bag", str(stack.run_dir / "bag"),
                          "--out", str(out)], capture_output=True, text=True, timeout=WAIT)
    assert run.returncode == 0, run.stderr
    assert out.stat().st_size > 10_000 and "2 of 2 in the bag" in run.stdout, run.stdout


def test_bumper_contact_on_the_topic_matches_the_truth(launched):
    """Drive into corridor_north on cmd_vel: the bumpers node publishes a contact on
    bumpers/contacts whose point lies within 3 sigma of the simulator's true contact (sim/truth/
    contacts, read by the test only) and whose normal points at the wall."""
    import json

    import numpy as np
    from geometry_msgs.msg import TwistStamped
    from std_msgs.msg import String

    from mobi_common.node_util import RELIABLE_QOS
    from mobi_interfaces.msg import BumperState, ContactArray

    stack = launched("sim", rate=0.0)
    probe = stack.probe
    # reliable and deep: the sim publishes bumpers and their truth at >= 50 Hz, and a loaded probe
    # must not let a 10-deep queue overwrite the one message the test looks for
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    probe.subscribe("bumpers/contacts", ContactArray, deep)
    probe.subscribe("bumpers", BumperState, deep)
    probe.subscribe("sim/truth/contacts", String, deep)
    # the sim profile's base obeys signed commands only (docs/authority.md): sign with the run's key
    from mobi_common import authority
    from mobi_interfaces.msg import AuthorizedTwist
    signer = stack.run.signer()
    pub = probe.node.create_publisher(AuthorizedTwist, "cmd_vel/authorized", RELIABLE_QOS)

    def push():
        m = TwistStamped()
        m.header.stamp = probe.node.get_clock().now().to_msg()
        m.header.frame_id = "base_link"
        m.twist.linear.y = 0.25                   # facing east: +y of base_link is north, at the wall
        pub.publish(authority.authorized_twist(signer, m))

    timer = probe.in_spin(lambda: probe.node.create_timer(0.05, push))
    try:
        got = probe.wait_for(lambda: next((m for m in probe.messages.get("bumpers/contacts", []) if m.contacts),
                                          None), WAIT, "a contact on bumpers/contacts")
    finally:
        probe.in_spin(timer.cancel)
    c = got.contacts[0]
    assert c.kind in (c.KIND_SINGLE, c.KIND_CORNER, c.KIND_PLANAR)
    assert abs(math.remainder(c.normal - math.pi / 2, 2 * math.pi)) <= 3 * max(c.normal_sigma, 1e-3) + 1e-6
    # the contact answers the BumperState of its own stamp (a second switch may close a step later)
    press = probe.wait_for(lambda: next((m for m in probe.messages["bumpers"] if m.header.stamp == got.header.stamp),
                                        None), WAIT, "the BumperState of the contact's stamp")
    assert sorted(k for cc in got.contacts for k in cc.bumpers) + list(got.ambiguous_bumpers) == \
        [k for k, p in enumerate(press.pressed) if p]

    def truth_for_stamp():
        for m in probe.messages.get("sim/truth/contacts", []):
            d = json.loads(m.data)
            if abs(float(d.get("stamp", -1)) - (got.header.stamp.sec + 1e-9 * got.header.stamp.nanosec)) < 1e-6:
                return d
        return None
    truth = probe.wait_for(truth_for_stamp, WAIT, "the truth label of the press")
    x, y, yaw = truth["pose"]
    R = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])   # map -> base_link
    pts = [R @ (np.asarray(p["point"], float) - [x, y]) for p in truth["contacts"]]
    assert pts, truth
    P = np.array([c.point.x, c.point.y])
    C = np.asarray(c.point.covariance, float).reshape(2, 2)
    d2 = min(float((p - P) @ np.linalg.solve(C, p - P)) for p in pts)
    assert d2 <= 13.8, (d2, P.tolist(), [p.tolist() for p in pts])     # chi2(2) at 99.9 %
