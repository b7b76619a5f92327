"""Offboard replay (docs/replay.md): a short recorded run of the sim profile (two stops with stereo
views, the second with a sonar scan, a 1 m leg between) replayed into fresh stereo, sonar and
worldmodel processes gives the same map: frames, links, points within 1e-9 m, walls/halls/doors,
every observation's track and status (the snapshot), the same scan. Plus the comparison itself on
perturbed maps and a bag that is no run.

:func:`check_demo_replay` is what test/test_demo.py calls on the demo's own bag."""
from __future__ import annotations

import copy
import math
import time

import pytest
import yaml

from mobi_bag import replay_offboard as ro
from mobi_bag.matching import watch_recording

WAIT = 120.0


def _map(points=((0, 1.0, 2.0),)):
    from mobi_interfaces.msg import FrameTransform, Gaussian2, WorldModel, WorldPoint
    wm = WorldModel(frames=["F_0", "F_1"])
    wm.transforms = [FrameTransform(parent="F_0", child="F_1", x=1.0, y=0.0, theta=0.1, covariance=[1e-4] * 9)]
    wm.points = [WorldPoint(id=i, position=Gaussian2(x=x, y=y, covariance=[1e-4, 0.0, 0.0, 1e-4]), observations=2)
                 for i, x, y in points]
    return wm


def test_compare_maps_finds_a_point_moved_by_more_than_the_tolerance():
    a = _map()
    assert ro.compare_maps(a, copy.deepcopy(a), 1e-9) == []
    b = copy.deepcopy(a)
    b.points[0].position.x += 2e-9
    assert ro.compare_maps(a, b, 1e-9) and "point 0" in ro.compare_maps(a, b, 1e-9)[0]
    c = copy.deepcopy(a)
    c.points[0].position.x += 5e-10
    assert ro.compare_maps(a, c, 1e-9) == []
    d = copy.deepcopy(a)
    d.points[0].id = 7                    # another track
    assert any("point ids" in x for x in ro.compare_maps(a, d, 1e-9))
    e = copy.deepcopy(a)
    e.frames = ["F_0"]
    assert ro.compare_maps(a, e, 1e-9)[0].startswith("frames")


def test_compare_snapshots_finds_another_track():
    snap = {"frames": ["F_0"], "stops": [{"name": "F_0", "odometry": None, "views": []}],
            "problem": {"observations": [{"frame": 0, "view": 0, "track": 3, "status": "new"}]}}
    assert ro.compare_snapshots(snap, copy.deepcopy(snap), 1e-9) == []
    other = copy.deepcopy(snap)
    other["problem"]["observations"][0]["track"] = 4
    assert "another track or status" in ro.compare_snapshots(snap, other, 1e-9)[0]


def test_a_bag_without_the_world_model_is_refused_naming_it(tmp_path):
    from mobi_bag.storage import BagWriter
    bag = tmp_path / "bag"
    with BagWriter(bag) as w:
        h = w.add_topic("/chatter", "std_msgs/msg/String")
        from rclpy.serialization import serialize_message
        from std_msgs.msg import String
        w.write(h, 1, serialize_message(String(data="x")))
    with pytest.raises(ro.BagError, match=r"no /pan_tilt/command.*not a recorded run"):
        ro.read_recording(bag)
    assert ro.main([str(bag)]) == ro.EXIT_UNREADABLE


def test_a_bag_that_misses_the_first_head_command_is_refused(tmp_path):
    """The recorder subscribed to pan_tilt/command after the first sense began: its first pair's
    verticals come before any command. Refused naming the pair (replayed, the stop had a view less)."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from mobi_bag.storage import BagWriter
    from mobi_interfaces.msg import VerticalEdgeArray, WorldModel
    bag = tmp_path / "bag"
    with BagWriter(bag) as w:
        h = {t: w.add_topic(t, ty) for t, ty in [(ro.CMD, "sensor_msgs/msg/JointState"), (ro.STATE, "sensor_msgs/msg/JointState"),
                                                 (ro.WHEELS, "sensor_msgs/msg/JointState"), (ro.LEFT, "sensor_msgs/msg/Image"),
                                                 (ro.RIGHT, "sensor_msgs/msg/Image"), (ro.MAP, "mobi_interfaces/msg/WorldModel"),
                                                 (ro.VERT, "mobi_interfaces/msg/VerticalEdgeArray")]}
        v = VerticalEdgeArray(pan=0.749)
        v.header.stamp.sec = 2
        w.write(h[ro.VERT], 2_000_000_000, serialize_message(v))
        w.write(h[ro.CMD], 2_000_000_001, serialize_message(JointState(name=["pan", "tilt"], position=[-0.75, 0.0])))
        w.write(h[ro.MAP], 4_000_000_000, serialize_message(WorldModel(frames=["F_0"])))
    with pytest.raises(ro.BagError, match=r"stamped 2\.000 s \(pan 0\.749\).*before any /pan_tilt/command"):
        ro.read_recording(bag)


def test_a_bag_with_other_views_than_the_snapshot_is_refused():
    rec = ro.Recording(stops=[ro.Stop(name="F_0", views=[ro.View(-0.75)])], stream=[], images={}, start=0, info={})
    snap = {"stops": [{"name": "F_0", "views": [{"pan": 0.7493}, {"pan": -0.7511}]}]}
    with pytest.raises(ro.BagError, match=r"stop F_0 has views commanded to pans \[-0\.75\].*misses part"):
        ro.check_views(rec, snap, "the bag")
    snap["stops"][0]["views"] = snap["stops"][0]["views"][1:]
    ro.check_views(rec, snap, "the bag")           # the same views: no error


def test_a_new_frame_resend_is_answered_again_without_a_second_call():
    """The world model sends base/new_frame again while unanswered (same request_id): the replayer,
    like the base, answers the resend with the first call's answer and asks its main loop once."""
    import threading

    from mobi_interfaces.srv import NewFrame
    rp = ro.Replayer(None, None, None, 0, timeout=10.0, tol=1e-9)
    out = {}

    def call(key, rid):
        out[key] = rp._ask("new_frame", NewFrame.Request(name="F_1", request_id=rid), NewFrame.Response())
    first = threading.Thread(target=call, args=("first", 41))
    first.start()
    kind, box = rp.events.get(timeout=10.0)              # the main loop gets the first call ...
    again = threading.Thread(target=call, args=("again", 41))
    again.start()                                       # ... a resend arrives before it answers
    box["resp"].success, box["resp"].message = True, "F_0 -> F_1"
    box["resp"].transform.x = 1.25
    box["done"].set()
    first.join(10.0)
    again.join(10.0)
    assert kind == "new_frame" and rp.events.empty() and rp.resends == 1
    assert out["first"].transform.x == out["again"].transform.x == 1.25
    assert out["again"].success and out["again"].message == "F_0 -> F_1 (answered again)"
    t = threading.Thread(target=call, args=("next", 42))  # another id: a new call for the main loop
    t.start()
    kind, box = rp.events.get(timeout=10.0)
    box["done"].set()
    t.join(10.0)
    assert kind == "new_frame" and box["req"].request_id == 42


def check_demo_replay(run_dir) -> dict:
    """Replay ``run_dir``/bag (the demo's) into fresh nodes: the same map as the live run. Returns
    the report (its speed is measured by bench/replay_rtf.py, not asserted here)."""
    rep = ro.replay(str(run_dir / "bag"), str(run_dir / "replay"))
    assert rep["equal"], (rep.get("diverged"), [s["differences"][:3] for s in rep.get("stops", [])],
                          rep.get("snapshot_differences"))
    return rep


@pytest.mark.integration
def test_replay_of_a_short_recorded_run_gives_the_same_map(tmp_path, ros_domain_id):
    from geometry_msgs.msg import Pose2D
    from nav_msgs.msg import Odometry
    from rclpy.action import ActionClient

    from mobi_common import authority
    from mobi_common.node_util import SENSOR_QOS
    from mobi_common.testing import Probe
    from mobi_interfaces.action import FollowPath, Sense
    from mobi_launch.harness import LaunchedRun

    t0 = time.monotonic()
    run_dir = tmp_path / "run"
    # the sim profile without the nodes this run does not use (planner, viewer, bumpers): a lighter run
    from mobi_launch.profile import find_profile
    prof = yaml.safe_load(find_profile("sim").read_text())
    prof["nodes"] = [n for n in prof["nodes"] if n["name"] in ("sim", "base", "stereo", "sonar", "worldmodel")]
    prof["lockstep"]["participants"] = ["base"]
    prof["authority"]["commanders"] = ["sonar"]
    (tmp_path / "sense.yaml").write_text(yaml.safe_dump(prof))
    run = LaunchedRun(str(tmp_path / "sense.yaml"), run_dir, ["--domain", str(ros_domain_id), "--rate", "0.0", "--record",
                                       "--set", "sim.seed=3", "--set", "base.safety.link_timeout=0.0"]).start()
    probe = None
    try:
        run.wait_started(60.0)
        probe = Probe(f"probe_replay_{ros_domain_id}", use_sim_time=True, domain_id=ros_domain_id)
        probe.subscribe("odom", Odometry, SENSOR_QOS, keep=50)
        follow = probe.in_spin(lambda: ActionClient(probe.node, FollowPath, "base/follow_path"))
        sense = probe.in_spin(lambda: ActionClient(probe.node, Sense, "worldmodel/sense"))
        # the recorder subscribed to every topic the replay reads before the first sense: one that
        # came up later missed the first head command (the replay then had stop F_0 with one view)
        # and matched with their writers (the graph can show the subscription first: mobi_bag.matching)
        missing = watch_recording(probe, "bag_recorder", ro.REPLAY_TOPICS)
        probe.wait_for(lambda: follow.server_is_ready() and sense.server_is_ready() and probe.last("odom")
                       and not missing(), WAIT,
                       "base/follow_path, worldmodel/sense, odom, the recorder matched on the replay's topics")
        missing.close()

        def goal(client, g, what):
            h = probe.wait_for_future(probe.in_spin(lambda: client.send_goal_async(g)), WAIT, f"{what} accepted")
            assert h.accepted, what
            return probe.wait_for_future(probe.in_spin(h.get_result_async), WAIT, f"{what} result").result

        pans = [0.75, -0.75]               # two views a stop (both see edges): the test stays short
        r = goal(sense, Sense.Goal(use_stereo=True, use_sonar=False, pan_angles=pans), "sense 0")
        assert r.success, r.message
        m = probe.last("odom").pose.pose
        yaw = 2 * math.atan2(m.orientation.z, m.orientation.w)
        g = FollowPath.Goal(frame_id="odom", mode=FollowPath.Goal.MODE_SMOOTH_DRIVER,
                            heading_mode=FollowPath.Goal.HEADING_FIXED, max_speed=0.4, max_accel=0.4,
                            max_lat_accel=0.4, max_lat_jerk=1.0, max_yaw_rate=0.5)
        g.points = [Pose2D(x=m.position.x, y=m.position.y, theta=yaw),
                    Pose2D(x=m.position.x + 1.0 * math.cos(yaw), y=m.position.y + 1.0 * math.sin(yaw), theta=yaw)]
        res = goal(follow, authority.sign_goal(run.signer(), g), "leg")
        assert res.outcome == FollowPath.Result.OUTCOME_SUCCEEDED, res.message
        r = goal(sense, Sense.Goal(use_stereo=True, use_sonar=True, pan_angles=pans[::-1]), "sense 1")
        assert r.success, r.message
        assert r.points_merged > 0, r.message
        print(f"[t={time.monotonic() - t0:5.1f} s] recorded: {r.message}")
    finally:
        if probe is not None:
            probe.close()
        run.stop(40.0)
        run.close()
    rep = ro.replay(str(run_dir / "bag"), str(tmp_path / "replay"), domain=ros_domain_id, timeout=WAIT)
    print(f"[t={time.monotonic() - t0:5.1f} s] replayed: real-time factor {rep.get('real_time_factor')}")
    assert not rep["diverged"], rep["diverged"]
    assert [s["name"] for s in rep["stops"]] == ["F_0", "F_1"]
    # every pair the live world model captured, a retaken one too (a pair queued from before the
    # head settled: the live run took 3 at F_0 in one of 8 runs at load 20-30), replayed to its edges
    recorded = {st.name: [ro._ns(c.header.stamp) for v in st.views for c in v.captures]
                for st in ro.read_recording(run_dir / "bag").stops}
    for s in rep["stops"]:
        assert s["differences"] == [], (s["name"], s["differences"][:5])
        assert s["max_point_difference"] <= 1e-9
        assert all(c["head_equal"] and c["edges_equal"] for c in s["captures"]), s["captures"]
        assert [round(c["stamp"] * 1e9) for c in s["captures"]] == recorded[s["name"]], s["captures"]
        assert len(s["captures"]) >= len(pans)
    assert rep["stops"][0]["sonar"] is None and rep["stops"][1]["sonar"]["equal"], rep["stops"][1]["sonar"]
    assert rep["sonar"] == "fresh"
    assert rep["snapshot_differences"] == [], rep["snapshot_differences"]
    assert rep["correspondences"]["F_1"]["matched"] > 0
    assert rep["new_frame_from"] == "the bag's worldmodel/new_frame"
    assert rep["equal"]
