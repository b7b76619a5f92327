"""The sim profile through the real launcher at rate 0 in lockstep (sim with the base): the Fig 11
run through real processes. The robot drives the default hallway in 8 stops, Smooth Driver legs of
1.2 m (base/follow_path) planned along the hallway in map through the world model's estimate, and
at each stop the worldmodel node senses at the experiment's pans (base/new_frame, the head to each
pan, stereo/capture of the real rendered pair and the real stereo node) and merges. The
experiment's own evaluation (mobi_worldmodel.fig11.evaluate_recorded) then reads the node's map
file: its (a) equals the node's, and it scores (a), (b), (c) and odometry against the truth. Only
the test reads sim/ground_truth, to score.

Real processes over DDS: sim, base, stereo, sonar, bumpers, worldmodel."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from mobi_launch.profile import module_exists

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not module_exists("mobi_worldmodel.worldmodel_node"), reason="needs mobi_worldmodel.worldmodel_node"),
]

#: tf2_msgs/msg/TFMessage's type hash in ROS 2 Jazzy, as upstream generates it: the RIHS01 hash of
#: geometry2's tf2_msgs (branch jazzy, 0.36.x), which a Jazzy package's generated
#: rosidl_generator_c description (``tf2_msgs__msg__TFMessage__EXPECTED_HASH``) carries as bytes
#: e3 69 d0 f0 ..., and which rosbags' ROS2_JAZZY type store (Typestore.hash_rihs01) computes alike.
UPSTREAM_TFMESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"

WAIT = 120.0          # [s] wall, per step, on a loaded 2-core machine
STOPS = 8             # stops 1.2 m apart along corridor_1 (7 legs), as the Fig 11 experiment
KILL_AFTER = 2        # kill -9 the world model after this stop (its snapshot restores every frame)
SPACING = 1.2         # [m]


def _pans() -> list:
    """The experiment's pans (both walls, ahead and behind) as one sweep of the head."""
    from mobi_worldmodel.fig11 import Fig11Settings
    return sorted(Fig11Settings().pans, reverse=True)


def _pose(msg) -> np.ndarray:
    p = msg.pose.pose
    return np.array([p.position.x, p.position.y, math.atan2(math.sin(2 * math.atan2(p.orientation.z, p.orientation.w)),
                                                            math.cos(2 * math.atan2(p.orientation.z, p.orientation.w)))])


def test_stop_and_sense_along_the_hallway_beats_odometry(launched):
    from geometry_msgs.msg import Pose2D, PoseWithCovarianceStamped, TransformStamped
    from nav_msgs.msg import Odometry
    from rclpy.action import ActionClient
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from mobi_common import se2
    from mobi_common.node_util import LATCHED_QOS, RELIABLE_QOS, SENSOR_QOS
    from mobi_interfaces.action import FollowPath, Sense
    from mobi_interfaces.msg import WorldModel

    from mobi_common import authority

    t0 = time.monotonic()
    # no offboard heartbeat here: the base's link watchdog is off (the legs are goals, the test holds the link)
    stack = launched("sim", rate=0.0, sets=["sim.seed=3", "base.safety.link_timeout=0.0"])
    probe = stack.probe
    signer = stack.run.signer()            # the profile has command authority: the legs are signed
    deep = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
    probe.subscribe("sim/ground_truth", Odometry, deep, keep=2000)
    probe.subscribe("odom", Odometry, SENSOR_QOS, keep=50)
    probe.subscribe("worldmodel/map", WorldModel, LATCHED_QOS)
    probe.subscribe("worldmodel/pose", PoseWithCovarianceStamped, RELIABLE_QOS, keep=5000)
    probe.subscribe("worldmodel/map_to_odom", TransformStamped, LATCHED_QOS)
    from mobi_common.tf_pub import TF_QOS, TF_STATIC_QOS
    from tf2_msgs.msg import TFMessage   # the upstream type, as any tf2 user subscribes
    probe.subscribe("/tf", TFMessage, QoSProfile(depth=20000, reliability=ReliabilityPolicy.RELIABLE), keep=100000)
    probe.subscribe("/tf_static", TFMessage, TF_STATIC_QOS)
    follow = probe.in_spin(lambda: ActionClient(probe.node, FollowPath, "base/follow_path"))
    sense = probe.in_spin(lambda: ActionClient(probe.node, Sense, "worldmodel/sense"))
    probe.wait_for(lambda: follow.server_is_ready() and sense.server_is_ready() and probe.last("odom")
                   and probe.last("sim/ground_truth"), WAIT, "base/follow_path, worldmodel/sense, odom, truth")

    def goal(client, g, what, timeout=WAIT):
        h = probe.wait_for_future(probe.in_spin(lambda: client.send_goal_async(g)), WAIT, f"{what} accepted")
        assert h.accepted, what
        return probe.wait_for_future(probe.in_spin(h.get_result_async), timeout, f"{what} result").result

    def ns(stamp) -> int:
        return stamp.sec * 1_000_000_000 + stamp.nanosec

    def still_truth(after: int = -1):
        """Ground truth once the robot is at rest (two messages 0.1 s of sim time apart agree),
        stamped at or after ``after`` [ns, sim] (a loaded probe's newest truth can still be from
        before the leg: seen at load 25, the stop's truth 1.2 m behind)."""
        def at_rest():
            buf = probe.messages["sim/ground_truth"]
            if len(buf) < 2 or ns(buf[-1].header.stamp) < after:
                return None
            a, b = buf[-1], buf[-6] if len(buf) >= 6 else buf[0]
            if np.allclose(_pose(a), _pose(b), atol=1e-5) and math.hypot(a.twist.twist.linear.x, a.twist.twist.linear.y) < 1e-3:
                return (_pose(a),)
            return None
        return probe.wait_for(at_rest, WAIT, "the robot at rest")[0]

    truth, priors, posts, results = [], [], [], []
    leg_end = -1
    for k in range(STOPS):
        if k > 0:                              # drive the next leg to the next stop on the hallway's axis
            # odometry of the robot at rest (after the last leg ended: the probe's newest may be older)
            here = _pose(probe.wait_for(lambda: probe.last("odom") if ns(probe.last("odom").header.stamp) >= leg_end
                                        else None, WAIT, "odom after the last leg"))
            # planned in map (F_0, facing along the hallway) and sent in odom through the world model's
            # estimate of the last stop, as a mission plans its legs: legs planned on odometry alone
            # drift with it (seen in CI: about 30 cm south by stop 7, where the pillar stopped the leg)
            at = np.zeros(3)
            for P in posts:
                at = se2.compose(at, P)
            target = se2.compose(here, se2.compose(se2.inverse(at), np.array([SPACING * k, 0.0, 0.0])))
            g = FollowPath.Goal(frame_id="odom", mode=FollowPath.Goal.MODE_SMOOTH_DRIVER,
                                heading_mode=FollowPath.Goal.HEADING_INTERPOLATE, max_speed=0.4, max_accel=0.4,
                                max_lat_accel=0.4, max_lat_jerk=1.0, max_yaw_rate=0.5)
            g.points = [Pose2D(x=float(here[0]), y=float(here[1]), theta=float(here[2])),
                        Pose2D(x=float(target[0]), y=float(target[1]), theta=float(target[2]))]
            r = goal(follow, authority.sign_goal(signer, g), f"leg {k}")
            assert r.outcome == FollowPath.Result.OUTCOME_SUCCEEDED, r.message
            leg_end = ns(r.end_time)
        truth.append(still_truth(leg_end))
        pans = _pans() if k % 2 == 0 else _pans()[::-1]       # the order alternates: one sweep per stop
        r = goal(sense, Sense.Goal(use_stereo=True, use_sonar=False, pan_angles=pans), f"sense {k}")
        assert r.success, r.message
        print(f"[t={time.monotonic() - t0:5.1f} s] {r.message}")
        results.append(r)
        if k > 0:
            priors.append(np.array([r.prior.x, r.prior.y, r.prior.theta]))
            posts.append(np.array([r.posterior.x, r.posterior.y, r.posterior.theta]))
        if k == KILL_AFTER:                    # crash recovery: kill -9, the launcher restarts it, the
            _kill_and_restore(stack, probe, sense, k + 1)   # snapshot gives back every frame
    # truth relative to the first stop (= map)
    X0 = truth[0]
    print("true stops in the world: " + ", ".join(f"({t[0]:.2f}, {t[1]:.2f}, {math.degrees(t[2]):.1f} deg)" for t in truth))
    true_f0 = [se2.compose(se2.inverse(X0), t) for t in truth]
    odo, est = [np.zeros(3)], [np.zeros(3)]
    for T, P in zip(priors, posts):
        odo.append(se2.compose(odo[-1], T))
        est.append(se2.compose(est[-1], P))
    e_odo = np.array([se2.difference(o, t) for o, t in zip(odo, true_f0)])[1:]
    e_est = np.array([se2.difference(e, t) for e, t in zip(est, true_f0)])[1:]
    for i, (T, P) in enumerate(zip(priors, posts)):
        tl = se2.compose(se2.inverse(true_f0[i]), true_f0[i + 1])
        eo, ee = se2.difference(T, tl), se2.difference(P, tl)
        print(f"stop {i + 1}: leg error odometry {100 * np.hypot(*eo[:2]):.2f} cm {math.degrees(eo[2]):.3f} deg, merged "
              f"{100 * np.hypot(*ee[:2]):.2f} cm {math.degrees(ee[2]):.3f} deg; pose error in map odometry "
              f"{100 * np.hypot(*e_odo[i, :2]):.2f} cm {math.degrees(e_odo[i, 2]):.2f} deg, merged "
              f"{100 * np.hypot(*e_est[i, :2]):.2f} cm {math.degrees(e_est[i, 2]):.2f} deg")
    rms = lambda e: (float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, 1)))), float(np.sqrt(np.mean(e[:, 2] ** 2))))  # noqa: E731
    (po, ho), (pe, he) = rms(e_odo), rms(e_est)
    print(f"pose error in map over the stops (RMS): odometry {100 * po:.2f} cm {math.degrees(ho):.2f} deg, "
          f"merged {100 * pe:.2f} cm {math.degrees(he):.2f} deg")
    # the merged chain is good in absolute terms, and beats odometry whenever odometry is off by more
    # than the merge's own accuracy (a lucky run's odometry can end within 0.05 deg: seen on a fresh
    # clone, odometry 0.04 deg RMS against merged 0.18 deg)
    assert pe < 0.015 and he < math.radians(0.3), (pe, math.degrees(he))
    assert pe < po or po < 0.01, (pe, po)
    assert he < ho or ho < math.radians(0.3), (math.degrees(he), math.degrees(ho))
    assert math.hypot(*e_est[-1, :2]) < 0.03
    est = est[-1]
    assert sum(r.points_merged for r in results[1:]) > 0 and all(r.points_merged > 0 for r in results[1:])
    # the latched map holds every frame and merged points; the pose is the last frame's in map
    wm = probe.wait_for(lambda: (m := probe.last("worldmodel/map")) and len(m.frames) == STOPS and m, WAIT,
                        f"worldmodel/map with {STOPS} frames")
    assert sum(p.observations > 1 for p in wm.points) > 0
    assert wm.transforms[-1].parent == "map" and wm.transforms[-1].x == pytest.approx(est[0], abs=1e-6)
    tf = probe.wait_for(lambda: probe.last("worldmodel/map_to_odom"), WAIT, "map_to_odom")
    T_mo = np.array([tf.transform.translation.x, tf.transform.translation.y,
                     2 * math.atan2(tf.transform.rotation.z, tf.transform.rotation.w)])
    np.testing.assert_allclose(se2.compose(T_mo, _pose(probe.last("odom")))[:2], est[:2], atol=2e-3)
    _check_tf(probe)
    _experiment_on_the_recorded_run(stack, wm, truth)
    print(f"wall time {time.monotonic() - t0:.1f} s")
    # the launcher reports the kill: exit 1 naming the world model, restarted once
    assert stack.stop() == 1
    rec = stack.run.node("worldmodel")
    assert len(rec.get("pids") or []) == 2, rec


def _experiment_on_the_recorded_run(stack, wm, truth) -> None:
    """The Fig 11 experiment's evaluation on what the node recorded (its snapshot: every stop's
    odometry link and views, with the settings that made it): the online loop re-run in process
    gives the node's estimate of every frame, and (a), (b), (c) and odometry are scored against
    the truth as the experiment scores its seeds (metrics written beside the run)."""
    import json

    from mobi_common import se2
    from mobi_sim.world import load_world
    from mobi_worldmodel.fig11 import evaluate_recorded, seed_json, summarize

    snap = json.loads((stack.run_dir / "worldmodel.snapshot.json").read_text())
    assert snap["settings"]["pans"] and len(snap["stops"]) == STOPS
    for st in snap["stops"]:                       # every view at the experiment's pans (as the encoders read)
        np.testing.assert_allclose(sorted(v["pan"] for v in st["views"]), sorted(_pans()), atol=0.05)
    world = load_world()
    r = evaluate_recorded(snap, np.array(truth), world, seed=3)
    # the same numbers: the node's map -> F_i, as published, against the experiment's (a)
    node_poses = np.array([[t.x, t.y, t.theta] for t in wm.transforms[STOPS - 1:]])
    assert [t.child for t in wm.transforms[STOPS - 1:]] == r["frames"]
    np.testing.assert_allclose(node_poses, r["estimates"]["pairwise"].poses, atol=1e-9)
    node_links = np.array([[t.x, t.y, t.theta] for t in wm.transforms[:STOPS - 1]])
    exp_links = np.array([se2.compose(se2.inverse(a), b) for a, b in
                          zip(r["estimates"]["pairwise"].poses[:-1], r["estimates"]["pairwise"].poses[1:])])
    np.testing.assert_allclose(node_links, exp_links, atol=1e-9)
    m = summarize([r], world.name)
    (stack.run_dir / "fig11_metrics.json").write_text(json.dumps(m, indent=2))
    (stack.run_dir / "fig11_seed.json").write_text(json.dumps(seed_json(r)))
    sc, cs = r["scores"], r["correspondence"]
    print("the experiment on the recorded run: final position error " + ", ".join(
        f"{k} {100 * sc[k]['final_pos_err_m']:.2f} cm (NEES {sc[k]['nees']:.2f})" for k in ("odometry", "pairwise", "full", "batch"))
        + f"; merged points RMS pairwise {100 * sc['pairwise']['points_rms_m']:.2f} cm over {sc['pairwise']['n_points']}, "
        f"odometry {100 * sc['odometry']['points_rms_m']:.2f} cm; matches {cs['true_matches']}/{cs['matches']} true, "
        f"{cs['reobservations_matched']}/{cs['reobservations']} re-observations")
    assert cs["matches"] >= 30 and cs["true_matches"] / cs["matches"] >= 0.95 and cs["recall"] >= 0.7, cs
    for k in ("pairwise", "full", "batch"):
        assert sc[k]["final_pos_err_m"] < 0.03 and sc[k]["nees"] < 30.0, (k, sc[k])   # one seed: no gross error
        assert sc[k]["points_rms_m"] < 0.03 and sc[k]["n_points"] >= 10, (k, sc[k])
    assert sc["pairwise"]["final_pos_err_m"] <= 1.5 * sc["batch"]["final_pos_err_m"] + 0.005
    assert sc["pairwise"]["points_rms_m"] < sc["odometry"]["points_rms_m"] or sc["odometry"]["points_rms_m"] < 0.01


def _kill_and_restore(stack, probe, sense, frames: int) -> None:
    """kill -9 the world model; the launcher restarts it (restart: on-failure) and it restores its
    snapshot: the latched map comes back with all ``frames`` frames and the sense server answers."""
    from mobi_interfaces.msg import WorldModel
    old = stack.run.kill_node("worldmodel")
    t0 = time.monotonic()
    new = stack.run.wait_for(lambda: (p := stack.run.node("worldmodel").get("pid")) and p != old and p, WAIT,
                             "the world model restarted")
    n0 = len(probe.messages["worldmodel/map"])
    wm = probe.wait_for(lambda: any(isinstance(m, WorldModel) and len(m.frames) == frames
                                    for m in probe.messages["worldmodel/map"][n0:]) and probe.last("worldmodel/map"),
                        WAIT, f"the restored map with {frames} frames")
    probe.wait_for(lambda: sense.server_is_ready(), WAIT, "worldmodel/sense after the restart")
    assert len(wm.frames) == frames and wm.frames[-1] == f"F_{frames - 1}"
    print(f"world model kill -9 (pid {old}) -> restarted (pid {new}) with {len(wm.frames)} frames and "
          f"{len(wm.points)} points in {time.monotonic() - t0:.1f} s wall")


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _check_tf(probe) -> None:
    """/tf and /tf_static: the upstream type hash on the wire, the static sensor frames, and
    map->odom->base_link composed at each worldmodel/pose's stamp equal to that pose (1e-9)."""
    from mobi_common import se2
    for topic in ("/tf", "/tf_static"):
        infos = probe.node.get_publishers_info_by_topic(topic)
        assert infos, f"no publisher of {topic}"
        for info in infos:
            assert info.topic_type == "tf2_msgs/msg/TFMessage"
            h = info.topic_type_hash
            assert f"RIHS0{h.version}_{h.value.hex()}" == UPSTREAM_TFMESSAGE_HASH, (topic, info.node_name)
    static = probe.wait_for(lambda: probe.last("/tf_static"), WAIT, "/tf_static")
    kids = {t.child_frame_id: t for t in static.transforms}
    assert {f"sonar_{k}" for k in range(12)} | {f"bumper_{k}" for k in range(12)} | {"camera_left", "camera_right", "head_base"} <= set(kids)
    assert kids["sonar_3"].transform.translation.y == pytest.approx(0.325) and kids["camera_left"].header.frame_id == "pan_tilt"
    # map->odom comes with each worldmodel/pose at its stamp; a stop republishes a stamp's pose (and
    # map->odom) with the merge's correction. Every pose must be the composition of a map->odom and an
    # odom->base_link published at its stamp: which of a stamp's copies came first on the two topics
    # is not an order a loaded probe can rely on, so each pose is checked against all of them
    m2o, o2b, heads = {}, {}, 0
    for msg in probe.messages["/tf"]:
        for t in msg.transforms:
            key = (t.header.stamp.sec, t.header.stamp.nanosec)
            v = np.array([t.transform.translation.x, t.transform.translation.y, _yaw(t.transform.rotation)])
            if (t.header.frame_id, t.child_frame_id) == ("map", "odom"):
                m2o.setdefault(key, []).append(v)
            elif (t.header.frame_id, t.child_frame_id) == ("odom", "base_link"):
                o2b.setdefault(key, []).append(v)
            elif t.child_frame_id == "pan_tilt":
                heads += 1
    assert heads > 0 and len(o2b) > 100 and len(m2o) > 10, (heads, len(o2b), len(m2o))
    checked, worst, bad = 0, 0.0, []
    for n, p in enumerate(probe.messages["worldmodel/pose"]):
        key = (p.header.stamp.sec, p.header.stamp.nanosec)
        if key in o2b and key in m2o:
            d = min(float(np.max(np.abs(se2.difference(se2.compose(a, b), _pose(p)))))
                    for a in m2o[key] for b in o2b[key])
            worst = max(worst, d)
            checked += 1
            if d >= 1e-9:
                bad.append(dict(pose=n, stamp=key, err=d, m2o=len(m2o[key]), o2b=len(o2b[key]),
                                poses_at_stamp=sum(1 for q in probe.messages["worldmodel/pose"]
                                                   if (q.header.stamp.sec, q.header.stamp.nanosec) == key)))
    print(f"/tf: map->odom->base_link against worldmodel/pose at {checked} stamps: worst {worst:.2e}")
    assert checked >= 10 and worst < 1e-9, (checked, worst, len(bad), bad[:6])
