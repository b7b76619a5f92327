"""Fuzz: the ``planner`` node's inputs in-process: odom, worldmodel/pose, worldmodel/map_to_odom,
worldmodel/map (objects with NaN / +-inf values, wrong frames, thousands of objects), base/estop
and planner/go_to goals (unknown place names, empty, very long, NaN and infinite poses). Each
case: no exception; garbage is a counted rejection and leaves the planner's state as it was."""
import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from hypothesis import given
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from rclpy.action import GoalResponse

from mobi_common import fuzz
from mobi_common.fuzz import fuzz_summary  # noqa: F401 - the per-entry-point summary
from mobi_interfaces.action import GoTo
from mobi_interfaces.msg import EStop, WorldModel, WorldObject
from mobi_planner.planner_node import PlannerNode


@pytest.fixture(scope="module")
def node():
    with fuzz.in_process(PlannerNode) as n:
        yield n


val = fuzz.mostly(fuzz.finite_float(-20, 20), fuzz.any_float())


@fuzz.fuzz_settings(80)
@given(vals=st.lists(val, min_size=6, max_size=6), frame=fuzz.mostly(st.just("odom"), fuzz.frame_ids("odom", "map")),
       stamp=fuzz.stamps())
def test_fuzz_odom_pose_and_correction(node, vals, frame, stamp):
    x, y, qz, qw, c, th = vals
    m = Odometry()
    m.header.frame_id = frame
    fuzz.set_stamp(m.header, stamp)
    m.pose.pose.position.x, m.pose.pose.position.y = x, y
    m.pose.pose.orientation.z, m.pose.pose.orientation.w = qz, qw
    m.pose.covariance = [c if i in (0, 7, 35) else 0.0 for i in range(36)]
    before, odom = fuzz.rejected(node), node._odom
    with fuzz.no_crash("planner:sub:odom"):
        node._on_odom(m)
    if frame not in ("", "odom") or not all(math.isfinite(v) for v in (x, y, qz, qw, c)):
        assert fuzz.rejected(node) == before + 1 and node._odom is odom
    p = PoseWithCovarianceStamped()
    p.pose.covariance = [c if i in (0, 7, 35) else 0.0 for i in range(36)]
    before = fuzz.rejected(node)
    with fuzz.no_crash("planner:sub:worldmodel/pose"):
        node._on_pose(p)
    assert (fuzz.rejected(node) == before) == math.isfinite(c)
    t = TransformStamped()
    t.transform.translation.x, t.transform.translation.y, t.transform.rotation.z, t.transform.rotation.w = x, y, qz, qw
    before, T = fuzz.rejected(node), node._T_mo.copy()
    with fuzz.no_crash("planner:sub:worldmodel/map_to_odom"):
        node._on_m2o(t)
    if not all(math.isfinite(v) for v in (x, y, qz, qw)):
        assert fuzz.rejected(node) == before + 1 and np.array_equal(node._T_mo, T)
    assert np.all(np.isfinite(node._T_mo))


def _object():
    lst = st.lists(fuzz.mostly(fuzz.finite_float(-20, 20), fuzz.any_float(), odds=10), max_size=8)
    return st.builds(WorldObject, id=st.integers(0, 2 ** 32 - 1), kind=st.integers(0, 255), name=st.text(max_size=10),
                     frame=fuzz.frame_ids("map"), geometry=lst, values=lst, covariance=lst,
                     state=st.integers(0, 255))


@fuzz.fuzz_settings(80)
@given(objs=st.one_of(st.lists(_object(), max_size=6), st.just("many")),
       frame=fuzz.mostly(st.just("map"), fuzz.frame_ids("map")))
def test_fuzz_map(node, objs, frame):
    if objs == "many":
        objs = [WorldObject(id=k, kind=WorldObject.KIND_WALL, geometry=[0.0, k, 1.0, k], values=[k, 0.0],
                            covariance=[1e-4, 0, 0, 1e-4]) for k in range(2000)]
    m = WorldModel(objects=objs)
    m.header.frame_id = frame
    before, kept = fuzz.rejected(node), node._map
    with fuzz.no_crash("planner:sub:worldmodel/map"):
        node._on_map(m)
    finite = all(math.isfinite(v) for o in objs for v in (*o.geometry, *o.values, *o.covariance))
    if not finite or frame not in ("", "map"):
        assert fuzz.rejected(node) == before + 1 and node._map is kept, "a bad map was taken"
    else:
        assert node._map is m
    with fuzz.no_crash("planner:sub:worldmodel/map"):
        node._objects() if hasattr(node, "_objects") else None


@fuzz.fuzz_settings(40)
@given(active=st.booleans(), reason=st.text(max_size=30))
def test_fuzz_estop(node, active, reason):
    with fuzz.no_crash("planner:sub:base/estop"):
        node._on_estop(EStop(active=active, reason=reason) if "reason" in EStop.get_fields_and_field_types()
                       else EStop(active=active))


@fuzz.fuzz_settings(120)
@given(place=fuzz.mostly(st.sampled_from(["office_105", "hall_a", "door_105"]),
                         st.one_of(st.text(max_size=20), st.just("x" * 100000), st.just(""))),
       use_pose=st.booleans(), pose=st.lists(val, min_size=3, max_size=3))
def test_fuzz_go_to_goal(node, place, use_pose, pose):
    g = GoTo.Goal(place=place, use_pose=use_pose)
    g.pose.x, g.pose.y, g.pose.theta = pose
    before = fuzz.rejected(node)
    with fuzz.no_crash("planner:action:planner/go_to"):
        ok = node._on_goal(g) == GoalResponse.ACCEPT
    if use_pose and not all(math.isfinite(v) for v in pose):
        assert not ok and fuzz.rejected(node) == before + 1
    elif not use_pose and place not in node.plan.places():
        assert fuzz.rejected(node) == before + 1, f"unknown place {place[:30]!r} not counted"
    reasons = node.diag.counts
    assert all(len(k) < 40 for k in reasons), "a reason key carries the input"
