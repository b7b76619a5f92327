"""Fuzz over DDS: the whole sim profile (sim, base, stereo, sonar, bumpers, worldmodel, planner and
the bag recorder) as real processes, and a stranger on the domain that sends hypothesis-made
garbage to every subscriber it can reach without moving the robot, bad action goals and bad service
requests. Then every node is still the process it was (no crash, no restart), answers, and
publishes on /diagnostics the rejections it counted, with their reasons.

Not sent here (covered in-process in src/*/test/test_fuzz_*.py): valid-looking wheels/state ticks
and /clock (they would move every node's time), base/new_frame (it would cut a frame into the world
model's chain) and pressed bumpers (an e-stop)."""
from __future__ import annotations

import math
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Pose2D, TwistStamped
from hypothesis import Phase, given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from rclpy.action import ActionClient
from sensor_msgs.msg import CameraInfo, Image, JointState, Range
from std_msgs.msg import Header

from mobi_common import fuzz
from mobi_common.fuzz import fuzz_summary  # noqa: F401 - the per-entry-point summary
from mobi_launch.profile import module_exists

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(not module_exists("mobi_planner.planner_node"), reason="no planner")]

N = 8           # messages per topic (distinct)
NODES = ["sim", "base", "stereo", "sonar", "bumpers", "worldmodel", "planner"]


def _lists(strategy):
    return st.lists(strategy, min_size=3, max_size=N, unique_by=repr)


bad = st.sampled_from([math.nan, math.inf, -math.inf])


@st.composite
def wheel_commands(draw):
    kind = draw(st.sampled_from(["names", "length", "nan"]))
    if kind == "names":
        return JointState(name=draw(st.lists(st.text(max_size=6), min_size=1, max_size=3)).copy(),
                          velocity=[0.0] * 0 if draw(st.booleans()) else [])
    if kind == "length":
        return JointState(name=["wheel_0", "wheel_1", "wheel_2"], velocity=[0.0])
    return JointState(name=["wheel_0", "wheel_1", "wheel_2"], velocity=[draw(bad), 0.0, 0.0])


@st.composite
def cmd_vels(draw):
    m = TwistStamped()
    if draw(st.booleans()):
        m.twist.linear.x = draw(bad)
    else:
        m.header.frame_id = draw(st.sampled_from(["map", "odom", "BASE_LINK", "x" * 300]))
    return m


@st.composite
def ranges(draw):
    m = Range(range=draw(st.one_of(bad.filter(math.isnan), st.just(1.0))))
    m.header.frame_id = draw(st.sampled_from(["sonar_12", "sonar_-1", "sonar_ 3", "sonar", "", "bumper_0"]))
    return m


@st.composite
def images(draw):
    enc = draw(st.sampled_from(["bgr8", "16UC1", "", "mono8"]))
    w, h = draw(st.integers(1, 32)), draw(st.integers(1, 32))
    n = w * h + draw(st.sampled_from([1, -1, 7])) if enc == "mono8" else w * h
    m = Image(encoding=enc, width=w, height=h, step=w, data=bytes(max(n, 0)))
    m.header.frame_id = "camera_left"
    return m


@st.composite
def infos(draw):
    k = [draw(st.one_of(bad, st.just(0.0), st.floats(-1e3, 0.0)))] + [0.0] * 8
    p = [draw(st.sampled_from([0.0, math.nan]))] + [0.0] * 11
    return CameraInfo(k=k, p=p, width=640, height=480)


@st.composite
def odoms(draw):
    m = Odometry()
    if draw(st.booleans()):
        m.header.frame_id = draw(st.sampled_from(["map", "base_link", "world"]))
        m.pose.pose.orientation.w = 1.0
    else:
        m.header.frame_id = "odom"
        m.pose.pose.position.x = draw(bad)
    return m


@st.composite
def head_states(draw):
    if draw(st.booleans()):
        return JointState(name=["pan", "tilt"], position=[draw(bad), 0.0])
    return JointState(name=draw(st.lists(st.sampled_from(["pan", "tilt", "x"]), max_size=3)), position=[0.0] * 4)


@st.composite
def pan_tilt_commands(draw):
    return JointState(name=[draw(st.sampled_from(["yaw", "roll", ""]))], position=[draw(st.floats())])


@st.composite
def verticals(draw):
    from mobi_interfaces.msg import VerticalEdgeArray
    m = VerticalEdgeArray(pan=draw(st.one_of(bad, st.just(0.0))))
    m.header.frame_id = draw(st.sampled_from(["map", "camera_left", "base_link"]))
    if m.header.frame_id == "base_link" and math.isfinite(m.pan):
        m.header.frame_id = "odom"
    return m


@st.composite
def bumper_states(draw):
    from mobi_interfaces.msg import BumperState
    m = BumperState(pressed=[False] * 12)     # never pressed: a press is an e-stop by design
    if draw(st.booleans()):
        m.header.frame_id = draw(st.sampled_from(["map", "bumper_0", ""]))
        m.header.stamp.sec = draw(st.integers(1, 1000))
    else:
        m.header.frame_id = "base_link"       # zero stamp
        m.header.stamp.nanosec = 0
    return m


@st.composite
def acks(draw):
    h = Header(frame_id=draw(st.one_of(st.sampled_from(["stranger", "", "BASE"]), st.text(max_size=8))))
    if h.frame_id in ("worldmodel", "planner", "base"):
        h.frame_id += "_"
    h.stamp.sec = draw(st.integers(0, 2 ** 31 - 1))
    return h


TOPICS = [  # (topic, type, strategy, the node whose entry point it is)
    ("wheels/command", JointState, wheel_commands(), "sim"),
    ("lockstep/ack", Header, acks(), "sim"),
    ("pan_tilt/command", JointState, pan_tilt_commands(), "sim"),
    ("cmd_vel", TwistStamped, cmd_vels(), "base"),
    ("sonar/range", Range, ranges(), "base+sonar"),
    ("stereo/left/image_raw", Image, images(), "stereo"),
    ("stereo/right/camera_info", CameraInfo, infos(), "stereo"),
    ("pan_tilt/state", JointState, head_states(), "stereo+worldmodel"),
    ("odom", Odometry, odoms(), "sonar+worldmodel+planner"),
    ("bumpers", None, bumper_states(), "bumpers+base"),
    ("stereo/verticals", None, verticals(), "worldmodel"),
]

#: node -> reasons it must have counted after the fuzz (at least one of each group)
EXPECT = {
    "sim": [("wheel_command_unknown_joint", "wheel_command_length", "wheel_command_not_finite",
             "wheel_command_missing_wheel", "wheel_command_no_names"), ("lockstep_ack_unknown",),
            ("unknown_joint", "bad_command")],
    "base": [("cmd_vel_non_finite", "cmd_vel_frame", "cmd_vel_unauthorized"), ("sonar_range",),
             ("follow_path_goal", "goal_unauthorized")],
    "stereo": [("bad_encoding", "bad_data"), ("bad_camera_info",), ("bad_head_state",)],
    "sonar": [("wrong_frame", "nan_range"), ("bad_odom", "wrong_frame"), ("bad_goal",)],
    "bumpers": [("wrong_frame", "zero_stamp")],
    "worldmodel": [("wrong_frame",), ("bad_head_state",), ("bad_odom", "wrong_frame"), ("bad_goal",),
                   ("bad_map_name",)],
    "planner": [("bad_pose",), ("unknown_place",), ("wrong_frame", "bad_odom")],
}


@settings(max_examples=1, derandomize=True, database=None, deadline=None, phases=[Phase.generate],
          suppress_health_check=list(__import__("hypothesis").HealthCheck))
@given(data=st.data())
def test_fuzz_the_stack_over_dds(launched, data):
    from mobi_interfaces.action import GoTo, RotationalScan, Sense
    from mobi_interfaces.msg import BumperState, VerticalEdgeArray
    from mobi_interfaces.srv import LoadMap, SaveMap

    drawn = [data.draw(_lists(strat), label=topic) for topic, _, strat, _ in TOPICS]   # all before the launch
    place = data.draw(st.text(min_size=1, max_size=20).map(lambda s: "no_such_" + s), label="place")
    stack = launched("sim", record=True)
    p = stack.probe
    p.subscribe("/diagnostics", DiagnosticArray)
    pids = {n: stack.node_pid(n) for n in NODES}
    types = {"bumpers": BumperState, "stereo/verticals": VerticalEdgeArray}
    pubs = []
    for (topic, typ, strat, who), msgs in zip(TOPICS, drawn):
        pub = p.node.create_publisher(typ or types[topic], topic, 10)
        pubs.append((topic, pub, msgs, who))
    def matched():
        for topic, pub, _, who in pubs:
            names = {i.node_name for i in p.node.get_subscriptions_info_by_topic(p.node.resolve_topic_name(topic))}
            # inputs held for the tick on a helper node: the base's (base_lockstep), the planner's (planner_inputs)
            names |= {n.rsplit("_", 1)[0] for n in names if n in ("base_lockstep", "planner_inputs")}
            want = set(who.split("+"))
            if not want <= names or pub.get_subscription_count() < p.node.count_subscribers(topic):
                return False
        return True
    p.wait_for(matched, 30.0, "every fuzzed node subscribed and matched")
    for topic, pub, msgs, who in pubs:
        for m in msgs:
            fuzz.case(f"{who}:dds:{topic}")
            pub.publish(m)

    def goal(cls, name, g, who):
        client = p.in_spin(lambda: ActionClient(p.node, cls, name))
        assert client.wait_for_server(timeout_sec=30.0), f"{name} not available"
        fut = p.in_spin(lambda: client.send_goal_async(g))
        fuzz.case(f"{who}:dds:{name}")
        return p.wait_for_future(fut, 30.0, f"{name} goal response")

    for pans in ([math.nan], [10.0, 0.0], [0.1] * 100):
        assert not goal(Sense, "worldmodel/sense", Sense.Goal(use_stereo=True, pan_angles=pans), "worldmodel").accepted
    for step, steps in ((math.inf, 0), (0.1, 100000)):
        assert not goal(RotationalScan, "sonar/rotational_scan",
                        RotationalScan.Goal(step_angle=step, steps=steps), "sonar").accepted
    from mobi_interfaces.action import FollowPath
    fp = FollowPath.Goal(points=[Pose2D(x=0.01 * k) for k in range(5000)], max_speed=0.2, max_accel=0.2,
                         max_lat_accel=0.2, max_lat_jerk=1.0, max_yaw_rate=0.5)
    h = goal(FollowPath, "base/follow_path", fp, "base")
    if h.accepted:      # validated in the control loop: the result is the rejection, with the reason
        res = p.wait_for_future(p.in_spin(h.get_result_async), 60.0, "the 5000-point goal's result")
        assert res.result.outcome == FollowPath.Result.OUTCOME_REJECTED, res.result.message
    g = GoTo.Goal(use_pose=True, pose=Pose2D(x=math.nan))
    assert not goal(GoTo, "planner/go_to", g, "planner").accepted
    h = goal(GoTo, "planner/go_to", GoTo.Goal(place=place), "planner")
    if h.accepted:
        res = p.wait_for_future(p.in_spin(h.get_result_async), 60.0, "the unknown place's result")
        assert not res.result.success and "unknown" in res.result.message.lower(), res.result.message
    for srv, cls in (("worldmodel/save", SaveMap), ("worldmodel/load", LoadMap)):
        client = p.in_spin(lambda: p.node.create_client(cls, srv))
        assert client.wait_for_service(timeout_sec=30.0)
        for name in ("../escape", "/etc/passwd", ""):
            fuzz.case(f"worldmodel:dds:{srv}")
            r = p.wait_for_future(p.in_spin(lambda: client.call_async(cls.Request(name=name))), 30.0, srv)
            assert not r.success

    # every node: the same process, and a fresh /diagnostics with the reasons it counted
    def counted():
        msgs = p.messages.get("/diagnostics", [])
        missing = {}
        for node, groups in EXPECT.items():
            got = fuzz.diag_rejections(msgs, node)
            lack = [g for g in groups if not any(got.get(r, 0) > 0 for r in g)]
            if lack:
                missing[node] = lack
        return None if missing else True
    # best-effort inputs (head states, sonar, images) can be dropped on a loaded machine: the same
    # garbage again every 5 s until every node has counted it (cases counted once)
    deadline = time.monotonic() + 60.0
    while True:
        try:
            p.wait_for(counted, min(5.0, max(0.1, deadline - time.monotonic())), "")
            break
        except TimeoutError:
            if time.monotonic() >= deadline:
                break
            for topic, pub, msgs, who in pubs:
                for m in msgs:
                    pub.publish(m)
    try:
        p.wait_for(counted, 1.0, "every node's counted rejections on /diagnostics")
    except TimeoutError:
        msgs = p.messages.get("/diagnostics", [])
        raise AssertionError({n: fuzz.diag_rejections(msgs, n) for n in EXPECT}) from None
    assert any(s.name.startswith("bag_recorder") for m in p.messages["/diagnostics"] for s in m.status), \
        "the recorder published no diagnostics"
    for n in NODES:
        assert stack.node_pid(n) == pids[n], f"{n} was restarted (it crashed)"
        assert len(stack.node(n).get("pids") or [pids[n]]) == 1, f"{n} was restarted"
    assert set(NODES) <= set(p.node.get_node_names())
    fuzz.case("bag_recorder:dds:(every topic above)")
    assert stack.stop() == 0
