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

    stack = launched("sim", rate=0.0)
    probe = stack.probe
    probe.subscribe("sonar/features", SonarFeatures, LATCHED_QOS)
    probe.subscribe("sonar/scan", SonarScan, LATCHED_QOS)
    client = probe.in_spin(lambda: ActionClient(probe.node, RotationalScan, "sonar/rotational_scan"))
    probe.wait_for(client.server_is_ready, WAIT, "the sonar node's rotational_scan server")
    # six 5-degree steps: with twelve sensors 30 degrees apart, every bearing at 5-degree spacing
    goal = RotationalScan.Goal(step_angle=math.radians(5.0), steps=6, readings_per_step=2, frame_id="stop_0")
    handle = probe.wait_for_future(probe.in_spin(lambda: client.send_goal_async(goal)), WAIT, "goal accepted")
    assert handle.accepted
    res = probe.wait_for_future(probe.in_spin(handle.get_result_async), WAIT, "scan result").result
    assert res.success, res.message
    scan, feats = res.scan, res.features
    assert scan.header.frame_id == "stop_0" and len(scan.readings) == 6 * 2 * 12
    # the base really turned: the last step's readings were taken about 25 deg from the first
    thetas = [r.robot_pose.theta for r in scan.readings]
    assert math.degrees(max(thetas) - min(thetas)) == pytest.approx(25.0, abs=2.0)
    assert all(len(r.robot_pose_covariance) == 9 for r in scan.readings)
    # the robot starts in corridor_1 (2 m wide) at y = 0, facing east: both side walls as lines 1 m
    # away with normals at +-90 deg in the scan frame (base_link at the start)
    walls = [ln for ln in feats.lines if not ln.may_be_corner]
    for want in (math.pi / 2, -math.pi / 2):
        near = [ln for ln in walls if abs(math.remainder(ln.alpha - want, 2 * math.pi)) < math.radians(3)]
        assert near, f"no wall line with normal {math.degrees(want):.0f} deg: {[(l.rho, l.alpha) for l in feats.lines]}"
        assert near[0].rho == pytest.approx(1.0, abs=0.05)
        assert near[0].covariance[0] > 0 and near[0].covariance[3] > 0
    assert len(feats.free_space.points) >= 3
    # ... and the same on the latched topics
    got = probe.wait_for(lambda: probe.last("sonar/features"), WAIT, "sonar/features")
    assert got.header.frame_id == "stop_0" and len(got.lines) == len(feats.lines)
    assert len(probe.wait_for(lambda: probe.last("sonar/scan"), WAIT, "sonar/scan").readings) == len(scan.readings)
