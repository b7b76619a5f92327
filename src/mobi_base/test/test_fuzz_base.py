"""Fuzz: every input of the ``base`` node in-process with hypothesis-made messages: cmd_vel,
wheels/state (free running and as the lockstep tick), bumpers, sonar/range, link/heartbeat,
base/new_frame, base/reset_estop and base/follow_path goals (zero, a few or thousands of knots,
NaN and infinite coordinates and limits, unknown modes and frames, start times in the past and the
far future). Each case: no exception, garbage is a counted rejection, and the wheel command the
base would send stays finite and within the wheels' limit."""
import math
import time

import numpy as np
import pytest
from geometry_msgs.msg import Pose2D, TwistStamped
from hypothesis import given
from hypothesis import strategies as st
from sensor_msgs.msg import JointState, Range
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from mobi_common import fuzz
from mobi_common.fuzz import fuzz_summary  # noqa: F401 - the per-entry-point summary
from mobi_base.base_node import BaseNode
from mobi_base.follow_path_server import GoalRejected
from mobi_interfaces.action import FollowPath
from mobi_interfaces.msg import BumperState
from mobi_interfaces.srv import NewFrame

WHEELS = ["wheel_0", "wheel_1", "wheel_2"]


@pytest.fixture(scope="module")
def base():
    with fuzz.in_process(BaseNode) as node:
        yield node


@pytest.fixture(scope="module")
def base_lockstep():
    with fuzz.in_process(BaseNode, {"lockstep": True, "use_sim_time": True}) as node:
        yield node


def _command_ok(node) -> None:
    node._control()
    w = np.asarray(node.last_wheel_command, float)
    assert np.all(np.isfinite(w)), f"wheel command {w}"
    assert np.all(np.abs(w) <= node.geom.wheel_max_speed * (1 + 1e-9)), f"wheel command {w} beyond the limit"


@fuzz.fuzz_settings(150)
@given(vals=st.lists(fuzz.any_float(), min_size=6, max_size=6), frame=fuzz.frame_ids("base_link"),
       stamp=fuzz.stamps())
def test_fuzz_cmd_vel(base, vals, frame, stamp):
    m = TwistStamped()
    fuzz.set_stamp(m.header, stamp)
    m.header.frame_id = frame
    (m.twist.linear.x, m.twist.linear.y, m.twist.linear.z,
     m.twist.angular.x, m.twist.angular.y, m.twist.angular.z) = vals
    before = fuzz.rejected(base)
    with fuzz.no_crash("base:sub:cmd_vel"):
        base._on_cmd_vel(m)
        _command_ok(base)
    valid = all(math.isfinite(v) for v in vals) and frame in ("", "base_link")
    if not valid:
        assert fuzz.rejected(base) > before, "garbage cmd_vel accepted without a counted rejection"


def _wheels():
    names = st.one_of(st.permutations(WHEELS), st.lists(fuzz.names(*WHEELS), max_size=5))
    pos = st.one_of(st.lists(fuzz.finite_float(-1e4, 1e4), min_size=3, max_size=3), fuzz.float_lists(5),
                    st.just([0.0] * 20000))

    @st.composite
    def build(draw):
        n, p = list(draw(names)), list(draw(pos))
        m = JointState(name=n, position=p, velocity=list(draw(fuzz.float_lists(4))))
        fuzz.set_stamp(m.header, draw(fuzz.stamps()))
        valid = set(WHEELS) <= set(n) and len(p) == len(n) and all(
            math.isfinite(p[n.index(w)]) for w in WHEELS)
        return m, valid
    return build()


@fuzz.fuzz_settings(150)
@given(case=_wheels())
def test_fuzz_wheels_state(base, case):
    msg, valid = case
    before = fuzz.rejected(base)
    with fuzz.no_crash("base:sub:wheels/state"):
        base._on_wheels(msg)
        _command_ok(base)
    if not valid:
        assert fuzz.rejected(base) == before + 1
    assert np.all(np.isfinite(base.odometry.pose)) and np.all(np.isfinite(base.odometry.cov))


@fuzz.fuzz_settings(150)
@given(case=_wheels())
def test_fuzz_lockstep_tick(base_lockstep, case):
    node = base_lockstep
    msg, valid = case
    before = fuzz.rejected(node)
    with fuzz.no_crash("base:sub:wheels/state(lockstep tick)"):
        node._on_wheels(msg)
    if not valid:
        assert fuzz.rejected(node) == before + 1
    assert np.all(np.isfinite(node.last_wheel_command))
    assert np.all(np.isfinite(node.odometry.pose))


@fuzz.fuzz_settings(100)
@given(pressed=st.one_of(st.lists(st.booleans(), min_size=12, max_size=12), st.lists(st.booleans(), max_size=30),
                         st.just([True] * 5000)), stamp=fuzz.stamps(), frame=fuzz.frame_ids("base_link"))
def test_fuzz_bumpers(base, pressed, stamp, frame):
    m = BumperState(pressed=pressed)
    m.header.frame_id = frame
    fuzz.set_stamp(m.header, stamp)
    before = fuzz.rejected(base)
    with fuzz.no_crash("base:sub:bumpers"):
        base.autonomy.on_bumpers(m)
        _command_ok(base)
    if len(pressed) != 12:
        assert fuzz.rejected(base) == before + 1
    with fuzz.no_crash("base:srv:base/reset_estop"):
        r = base.autonomy.on_reset(Trigger.Request(), Trigger.Response())
    assert r.success


@fuzz.fuzz_settings(100)
@given(frame=fuzz.frame_ids(*[f"sonar_{k}" for k in range(12)], "sonar_12", "sonar_-1", "sonar_ 3", "sonar_+3",
                            "sonar_99999999999999999999"),
       r=fuzz.any_float(), stamp=fuzz.stamps())
def test_fuzz_sonar_range(base, frame, r, stamp):
    m = Range(range=r)
    m.header.frame_id = frame
    fuzz.set_stamp(m.header, stamp)
    before = fuzz.rejected(base)
    with fuzz.no_crash("base:sub:sonar/range"):
        base.autonomy.on_sonar(m)
        _command_ok(base)
    valid = frame in [f"sonar_{k}" for k in range(12)] and not math.isnan(r)
    if not valid:
        assert fuzz.rejected(base) == before + 1, f"sonar reading {frame!r} {r} accepted"


@fuzz.fuzz_settings(50)
@given(stamp=fuzz.stamps(), frame=fuzz.frame_ids("planner"))
def test_fuzz_heartbeat(base, stamp, frame):
    h = Header(frame_id=frame)
    fuzz.set_stamp(h, stamp)
    with fuzz.no_crash("base:sub:link/heartbeat"):
        base.autonomy.on_heartbeat(h)
        _command_ok(base)


@fuzz.fuzz_settings(50)
@given(name=st.one_of(st.text(max_size=30), st.just("F" * 10000), st.sampled_from(["", "F_0", "F_1"])))
def test_fuzz_new_frame(base, name):
    with fuzz.no_crash("base:srv:base/new_frame"):
        r = base._on_new_frame(NewFrame.Request(name=name), NewFrame.Response())
    if r.success:
        t = r.transform
        assert all(math.isfinite(v) for v in (t.x, t.y, t.theta, *t.covariance))


def _goal():
    pt = st.builds(Pose2D, x=fuzz.any_float(), y=fuzz.any_float(), theta=fuzz.any_float())
    good_pt = st.builds(Pose2D, x=fuzz.finite_float(-5, 5), y=fuzz.finite_float(-5, 5), theta=fuzz.finite_float(-4, 4))
    far_pt = st.builds(Pose2D, x=st.sampled_from([1e6, 1e9, 1e15, -1e12]), y=fuzz.finite_float(), theta=st.just(0.0))
    points = st.one_of(st.just([]), st.lists(good_pt, min_size=1, max_size=6), st.lists(pt, max_size=6),
                       st.lists(st.one_of(good_pt, far_pt), min_size=2, max_size=4),
                       st.integers(1000, 5000).map(lambda n: [Pose2D(x=0.01 * k, y=0.001 * k * (k % 2)) for k in range(n)]))
    limit = fuzz.mostly(fuzz.finite_float(0.01, 2.0), fuzz.any_float(), odds=12)
    m = fuzz.mostly

    @st.composite
    def build(draw):
        g = FollowPath.Goal(frame_id=draw(m(st.sampled_from(["", "odom"]), fuzz.frame_ids("odom"))),
                            mode=draw(m(st.sampled_from([0, 1, 2]), st.sampled_from([3, 255]))),
                            heading_mode=draw(m(st.sampled_from([0, 1, 2]), st.sampled_from([3, 7]))),
                            points=draw(points),
                            rotate_angle=draw(m(fuzz.finite_float(-10, 10), fuzz.any_float())),
                            max_speed=draw(limit), max_accel=draw(limit),
                            max_lat_accel=draw(limit), max_lat_jerk=draw(limit), max_yaw_rate=draw(limit),
                            allow_contact=draw(st.booleans()))
        fuzz.set_stamp(g.start_time, draw(fuzz.stamps()))
        return g
    return build()


@fuzz.fuzz_settings(120)
@given(goal=_goal())
def test_fuzz_follow_path_goal(base, goal):
    server = base.autonomy.server
    pose = np.zeros(3)
    t0 = time.monotonic()
    with fuzz.no_crash("base:action:base/follow_path"):
        try:
            trajs, _, _ = server.plan_goal(goal, pose)
        except GoalRejected:
            trajs = None
    took = time.monotonic() - t0
    assert took < 10.0, f"planning the goal took {took:.1f} s (a hang of the control loop)"
    if trajs is not None:
        for tr in trajs:
            assert np.all(np.isfinite(tr.pose)), "an accepted goal planned a non-finite trajectory"
        assert goal.frame_id in ("", "odom")
        assert goal.mode in (0, 1, 2)
