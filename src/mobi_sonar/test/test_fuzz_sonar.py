"""Fuzz: the ``sonar`` node's inputs in-process: sonar/range (frame ids, NaN, +-inf, ranges
beyond the limits, any stamp), odom (NaN, +-inf and huge poses, covariances, stamps forwards and
back), sonar/rotational_scan goals (any step angle, step and reading counts) and
sonar/passive_scan over whatever was accepted. Each case: no exception, garbage is a counted
rejection, and a passive scan over the accepted readings never raises."""
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from rclpy.action import GoalResponse
from sensor_msgs.msg import Range
from std_srvs.srv import Trigger

from mobi_common import fuzz
from mobi_common.fuzz import fuzz_summary  # noqa: F401 - the per-entry-point summary
from mobi_interfaces.action import RotationalScan
from mobi_sonar.sonar_node import SonarNode

FRAMES = [f"sonar_{k}" for k in range(12)]


@pytest.fixture(scope="module")
def node():
    with fuzz.in_process(SonarNode) as n:
        yield n


def _odom():
    @st.composite
    def build(draw):
        m = Odometry()
        m.header.frame_id = draw(fuzz.mostly(st.just("odom"), fuzz.frame_ids("odom")))
        fuzz.set_stamp(m.header, draw(fuzz.mostly(st.tuples(st.integers(0, 1000), st.integers(0, 999_999_999)),
                                                  fuzz.stamps())))
        val = fuzz.mostly(fuzz.finite_float(-50, 50), fuzz.any_float())
        p = m.pose.pose
        p.position.x, p.position.y = draw(val), draw(val)
        yaw = draw(fuzz.finite_float(-4, 4))
        p.orientation.z, p.orientation.w = draw(fuzz.mostly(st.just(math.sin(yaw / 2)), fuzz.any_float())), math.cos(yaw / 2)
        cov = [0.0] * 36
        for i in (0, 7, 35):
            cov[i] = draw(fuzz.mostly(fuzz.finite_float(0, 1), fuzz.any_float()))
        m.pose.covariance = cov
        return m
    return build()


@fuzz.fuzz_settings(200)
@given(frame=fuzz.mostly(st.sampled_from(FRAMES), fuzz.frame_ids(*FRAMES, "sonar_12", "sonar_-1", "sonar_01")),
       r=fuzz.mostly(fuzz.finite_float(0.15, 10.7), fuzz.any_float()), stamp=fuzz.stamps(), odom=_odom(),
       passive=st.booleans())
def test_fuzz_range_and_odom(node, frame, r, stamp, odom, passive):
    m = Range(range=r)
    m.header.frame_id = frame
    fuzz.set_stamp(m.header, stamp)
    before = fuzz.rejected(node)
    with fuzz.no_crash("sonar:sub:sonar/range"):
        node._on_range(m)
    k = int(frame[6:]) if frame.startswith("sonar_") and frame[6:].isascii() and frame[6:].isdigit() else -1
    valid = 0 <= k < 12 and not math.isnan(r) and (math.isinf(r) or 0.15 - 1e-9 <= r <= 10.7 + 1e-9)
    if not valid:
        assert fuzz.rejected(node) == before + 1, f"sonar/range {frame!r} {r} accepted"
    before = fuzz.rejected(node)
    with fuzz.no_crash("sonar:sub:odom"):
        node._on_odom(odom)
    p, c = odom.pose.pose, odom.pose.covariance
    if not all(math.isfinite(v) for v in (p.position.x, p.position.y, p.orientation.z, p.orientation.w,
                                          c[0], c[7], c[35])) or odom.header.frame_id not in ("", "odom"):
        assert fuzz.rejected(node) == before + 1, "a bad odom accepted"
    assert all(np.all(np.isfinite(x)) for pc in node._odom for x in pc)
    if passive:
        with fuzz.no_crash("sonar:srv:sonar/passive_scan"):
            node._on_passive(Trigger.Request(), Trigger.Response())


@fuzz.fuzz_settings(100)
@given(step=fuzz.any_float(), steps=st.integers(0, 2 ** 32 - 1), per=st.integers(0, 2 ** 32 - 1),
       frame=fuzz.frame_ids("scan_1"))
def test_fuzz_rotational_scan_goal(node, step, steps, per, frame):
    g = RotationalScan.Goal(step_angle=step, steps=steps, readings_per_step=per, frame_id=frame)
    before = fuzz.rejected(node)
    with fuzz.no_crash("sonar:action:sonar/rotational_scan"):
        ok = node._on_goal(g) == GoalResponse.ACCEPT
    valid = math.isfinite(step) and abs(step) <= math.pi / 2 and steps <= 720 and per <= 1000
    if not valid:
        assert not ok and fuzz.rejected(node) == before + 1, f"goal {g} accepted"
