"""The worldmodel node in-process, with a Probe faking its collaborators (the base's new_frame, the
head, the stereo node answering stereo/capture with a VerticalEdgeArray of a known hallway), and its
pure core against the offline experiment's code."""
import json
import math

import numpy as np
import pytest
import rclpy

from mobi_common import se2
from mobi_common.description import load_robot
from mobi_common.testing import NodeRunner
from mobi_worldmodel.fig11 import Fig11Settings, build_problem, stereo_run, view_covariance
from mobi_worldmodel.worldmodel_node import (WorldModelCore, confined_path, ellipse, map_to_odom, view_from_edges)

ROBOT = load_robot()
CAM = ROBOT["cameras"]
F, BASE = float(CAM["focal_length"]), float(CAM["baseline"])
CX, CY = (int(CAM["width"]) - 1) / 2.0, (int(CAM["height"]) - 1) / 2.0
H, CEIL = float(CAM["head_height"]), 2.6
SIG = float(ROBOT["pan_tilt"]["angle_sigma"])
WAIT = 30.0


# ---------------------------------------------------------------------------------------------- core

@pytest.fixture(scope="module")
def rendered():
    from mobi_sim.world import load_world
    s = Fig11Settings(n_stops=3, pans=(1.5, 0.75, -0.75, -1.5))
    return stereo_run(load_world(), 3, s), s


def test_online_core_makes_the_offline_experiments_decisions_and_estimates(rendered):
    """WorldModelCore, fed stop by stop, equals fig11.build_problem on the same rendered views."""
    from mobi_worldmodel.fig11 import odometry_legs
    rd, s = rendered
    links, covs = odometry_legs(rd["poses"], 3, s)
    prob, filt, counts = build_problem(rd, links, covs, s)
    core = WorldModelCore(s)
    for i, views in enumerate(rd["stops"]):
        core.add_stop(None if i == 0 else links[i - 1], None if i == 0 else covs[i - 1], views)
    assert [o.track for o in core.prob.observations] == [o.track for o in prob.observations]
    assert core.counts == counts
    a, b = core.estimate(), filt.estimate()
    np.testing.assert_allclose(a.poses, b.poses, atol=1e-12)
    np.testing.assert_allclose(a.pose_covs, b.pose_covs, atol=1e-15)
    assert sum(c["matched"] for c in counts[1:]) > 10


def test_a_map_file_evaluated_by_the_experiment_gives_the_nodes_estimate_and_the_experiments_scores(rendered):
    """fig11.evaluate_recorded on the core's map file (the node's snapshot format): (a) equals the
    core's estimate, and the labels it gives the edges from the true poses alone equal the
    renderer's truth ids, so every score equals the in-process experiment's."""
    import json
    from mobi_sim.world import load_world
    from mobi_worldmodel.fig11 import evaluate, evaluate_recorded, odometry_legs
    rd, s = rendered
    links, covs = odometry_legs(rd["poses"], 3, s)
    core = WorldModelCore(s)
    for i, views in enumerate(rd["stops"]):
        core.add_stop(None if i == 0 else links[i - 1], None if i == 0 else covs[i - 1], views)
    snap = json.loads(json.dumps(core.to_json([f"F_{i}" for i in range(core.n_frames)], [None] * core.n_frames)))
    rec = evaluate_recorded(snap, rd["poses"], load_world())          # the settings from the file
    direct = evaluate(rd, links, covs, s, 3)
    np.testing.assert_allclose(rec["estimates"]["pairwise"].poses, core.estimate().poses, atol=1e-12)
    labels = [o.truth for o in rec["problem"].observations]
    assert labels == [o.truth for o in direct["problem"].observations] and sum(x is not None for x in labels) > 10
    for k in ("odometry", "pairwise", "full", "batch"):
        for m in ("final_pos_err_m", "nees", "points_rms_m"):
            assert rec["scores"][k][m] == pytest.approx(direct["scores"][k][m], rel=1e-9), (k, m)
    with pytest.raises(ValueError, match="true poses"):
        evaluate_recorded(snap, rd["poses"][:2], load_world())


def test_view_covariance_from_published_edges_equals_the_experiments():
    """The joint covariance rebuilt from a VerticalEdgeArray's fields (columns, rows) is the one
    fig11 computes from the pipeline's internals (depth, level rows)."""
    from mobi_sim.camera_model import RenderSettings, Rig, Scene, render_pair
    from mobi_sim.world import load_world
    from mobi_stereo.pipeline import CameraModel, StereoSettings, process_pair
    w = load_world()
    rig = Rig.from_description(ROBOT)
    cam = CameraModel(rig.f, rig.cx, rig.cy, rig.width, rig.height, rig.baseline)
    pose = np.array([3.0, 0.1, 0.05])
    for pan, tilt in ((0.5, 0.0), (-0.6, 0.003), (0.0, 0.1)):
        left, right = render_pair(Scene.from_world(w), pose, pan, tilt, rig, RenderSettings(), np.random.default_rng(1))
        res = process_pair(left, right, cam, pan, tilt, StereoSettings(), rig.angle_sigma, rig.head_height)
        assert len(res) >= 2, (pan, tilt)
        sig_tilt = math.hypot(rig.angle_sigma, tilt) if abs(tilt) < 0.005 else rig.angle_sigma
        R = view_covariance(res, cam, pan, rig.angle_sigma, sig_tilt)
        v = view_from_edges(pan, tilt, res.xy, res.cov, res.column_left, res.column_right,
                            res.left.row_top + res.row_offset, res.left.row_bottom + res.row_offset,
                            res.left.polarity, res.left.grey_left, res.left.grey_right, res.left.contrast,
                            rig.f, rig.cy, rig.baseline, rig.angle_sigma, max_range=100.0)
        np.testing.assert_allclose(v["R"], R, rtol=1e-9, atol=1e-15)


def test_confined_paths_ellipse_and_map_to_odom(tmp_path):
    assert confined_path(tmp_path, "hall") == (tmp_path / "hall.json").resolve()
    for bad in ("", ".", "..", "../x", "a/b", "/etc/passwd", "x\0y"):
        with pytest.raises(ValueError, match="refused"):
            confined_path(tmp_path, bad)
    (tmp_path / "link.json").symlink_to("/tmp/elsewhere.json")
    with pytest.raises(ValueError, match="outside the map directory"):
        confined_path(tmp_path, "link.json")
    C = np.array([[4.0, 1.0], [1.0, 2.0]])
    a, b, ang = ellipse(C, chi2=1.0)
    w, V = np.linalg.eigh(C)
    assert a == pytest.approx(math.sqrt(w[1]), rel=1e-12) and b == pytest.approx(math.sqrt(w[0]), rel=1e-12)
    u = np.array([math.cos(ang), math.sin(ang)])
    np.testing.assert_allclose(C @ u, w[1] * u, atol=1e-12)          # the major axis is an eigenvector
    X, O = np.array([1.0, 2.0, 0.3]), np.array([-0.5, 0.2, -0.4])
    np.testing.assert_allclose(se2.compose(map_to_odom(X, O), O), X, atol=1e-12)   # map->odom ⊕ odom pose = map pose


# ---------------------------------------------------------------------------------------------- node

class FakeWorld:
    """Vertical edges on the walls y = +-1 of a hallway (map = the true F_0), seen by a fake stereo
    head: true head-frame position, column noise ``px`` and one pan error per view, the node's
    covariance model (mobi_stereo.triangulation)."""

    def __init__(self, seed=5):
        self.rng = np.random.default_rng(seed)
        xs = np.arange(-1.0, 7.0, 0.37)
        self.points = np.array([[x, 1.0 if k % 2 else -1.0] for k, x in enumerate(xs)])
        self.polarity = np.array([1 if (k // 2) % 2 else -1 for k in range(len(xs))])
        self.grey = np.column_stack([np.linspace(60, 200, len(xs)), np.linspace(200, 60, len(xs))])
        self.px = 0.3

    def view(self, pose, pan):
        from mobi_stereo.triangulation import covariance, head_to_base, triangulate
        pan_err = self.rng.normal(0.0, SIG)
        out = []
        d = BASE / 2
        for k, p in enumerate(self.points):
            b = se2.compose(se2.inverse(pose), np.array([p[0], p[1], 0.0]))[:2]       # in base_link
            c, s = math.cos(pan + pan_err), math.sin(pan + pan_err)
            Z, X = c * b[0] + s * b[1], -(-s * b[0] + c * b[1])                     # head frame (X right)
            if Z < 0.5 or abs(X / Z) > 0.55 or math.hypot(*b) > 6.0:
                continue
            xl = F * (X + d) / Z + self.rng.normal(0, self.px)
            xr = F * (X - d) / Z + self.rng.normal(0, self.px)
            Xm, Zm = triangulate([xl], [xr], F, d)
            y_row = 0.5 * F * (2 * H - CEIL) / Zm[0]
            xy, cov = head_to_base(np.column_stack([Xm, Zm]), covariance([xl], [xr], F, d, self.px), pan, (0, 0),
                                   SIG, SIG, [y_row], F)
            gl, gr = self.grey[k]
            out.append(dict(x=xy[0, 0], y=xy[0, 1], cov=cov[0], cl=xl + CX, cr=xr + CX,
                            rt=CY - F * (CEIL - H) / Zm[0], rb=CY + F * H / Zm[0], pol=int(self.polarity[k]),
                            gl=gl, gr=gr, con=gr - gl, id=k))
        return out


class Fakes:
    """The probe as base (new_frame from a scripted true path with a known odometry error), head
    (states at the commanded angles) and stereo (stereo/capture -> a VerticalEdgeArray)."""

    def __init__(self, probe, world, truth, odo):
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger

        from mobi_common.node_util import RELIABLE_QOS, SENSOR_PUB_QOS
        from mobi_interfaces.msg import VerticalEdgeArray
        from mobi_interfaces.srv import NewFrame
        n = probe.node
        self.probe, self.world, self.truth, self.odo = probe, world, truth, odo
        self.stop = 0
        self.pan = 0.0
        self.JointState, self.VEA, self.Odometry = JointState, VerticalEdgeArray, Odometry
        self.state_pub = n.create_publisher(JointState, "pan_tilt/state", SENSOR_PUB_QOS)
        self.vert_pub = n.create_publisher(VerticalEdgeArray, "stereo/verticals", RELIABLE_QOS)
        self.odom_pub = n.create_publisher(Odometry, "odom", SENSOR_PUB_QOS)
        n.create_subscription(JointState, "pan_tilt/command", self.on_command, RELIABLE_QOS)
        n.create_service(NewFrame, "base/new_frame", self.on_new_frame)
        n.create_service(Trigger, "stereo/capture", self.on_capture)
        self.captures = 0
        self.t_ns = 0

    def stamp(self):                             # the probe's clock (the node's: both system time), increasing
        from builtin_interfaces.msg import Time
        self.t_ns = max(self.t_ns + 1000, self.probe.node.get_clock().now().nanoseconds)
        return Time(sec=self.t_ns // 1_000_000_000, nanosec=self.t_ns % 1_000_000_000)

    def odom_pose(self):                         # odom = the odometry chain from a start at odom (0.3, -0.2, 0.1)
        O = np.array([0.3, -0.2, 0.1])
        for k in range(1, self.stop + 1):
            O = se2.compose(O, self.odo[k - 1][0])
        return O

    def publish_odom(self):
        m = self.Odometry()
        m.header.stamp, m.header.frame_id, m.child_frame_id = self.stamp(), "odom", "base_link"
        O = self.odom_pose()
        m.pose.pose.position.x, m.pose.pose.position.y = float(O[0]), float(O[1])
        m.pose.pose.orientation.z, m.pose.pose.orientation.w = math.sin(O[2] / 2), math.cos(O[2] / 2)
        c = np.zeros((6, 6))
        c[np.ix_([0, 1, 5], [0, 1, 5])] = 1e-4 * np.eye(3) * (1 + self.stop)
        m.pose.covariance = [float(v) for v in c.reshape(-1)]
        self.odom_pub.publish(m)

    def on_command(self, msg):
        self.pan = float(msg.position[list(msg.name).index("pan")])
        for _ in range(3):
            self.state_pub.publish(self.JointState(name=["pan", "tilt"], position=[self.pan, 0.0], velocity=[0.0, 0.0],
                                                   header=self._hdr()))

    def _hdr(self):
        from std_msgs.msg import Header
        return Header(stamp=self.stamp())

    def on_new_frame(self, req, resp):
        from mobi_interfaces.msg import FrameTransform
        T, C = (np.array([0.02, -0.01, 0.005]), np.eye(3) * 1e-4) if self.stop == 0 else self.odo[self.stop - 1]
        resp.success = True
        resp.transform = FrameTransform(parent="x", child=req.name, x=float(T[0]), y=float(T[1]), theta=float(T[2]),
                                        covariance=[float(v) for v in np.asarray(C).reshape(-1)])
        return resp

    def on_capture(self, req, resp):
        from mobi_interfaces.msg import VerticalEdge
        m = self.VEA()
        m.header.stamp, m.header.frame_id = self.stamp(), "base_link"
        m.pan, m.tilt = self.pan, 0.0
        for e in self.world.view(self.truth[self.stop], self.pan):
            m.edges.append(VerticalEdge(x=float(e["x"]), y=float(e["y"]), covariance=[float(v) for v in e["cov"].reshape(-1)],
                                        column_left=float(e["cl"]), column_right=float(e["cr"]), sigma_px=self.world.px,
                                        contrast=float(e["con"]), grey_left=float(e["gl"]), grey_right=float(e["gr"]),
                                        polarity=e["pol"], row_top=float(e["rt"]), row_bottom=float(e["rb"])))
        self.vert_pub.publish(m)
        self.captures += 1
        resp.success = True
        resp.message = f"{len(m.edges)} edges, stamp {m.header.stamp.sec}.{m.header.stamp.nanosec:09d}"
        return resp


@pytest.fixture
def node(tmp_path):
    from mobi_worldmodel.worldmodel_node import WorldModelNode
    P = rclpy.parameter.Parameter
    over = [P("map_dir", value=str(tmp_path / "maps")), P("settle_timeout", value=10.0),
            P("capture_timeout", value=10.0)]
    runner = NodeRunner(lambda ctx: WorldModelNode(context=ctx, parameter_overrides=over), threads=3)
    try:
        yield runner.node
    finally:
        runner.close()


def _diag_counts(probe):
    out = {}
    for m in probe.messages.get("/diagnostics", []):
        for st in m.status:
            if st.name.startswith("worldmodel"):
                for kv in st.values:
                    out[kv.key] = kv.value
    return out


def test_sense_twice_merges_and_publishes_then_rejects_bad_input(node, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
    from rclpy.action import ActionClient
    from visualization_msgs.msg import MarkerArray

    from mobi_common.node_util import LATCHED_QOS, RELIABLE_QOS
    from mobi_common.testing import Probe
    from mobi_interfaces.action import Sense
    from mobi_interfaces.msg import VerticalEdge, WorldModel
    from mobi_interfaces.srv import LoadMap, SaveMap

    truth = [np.zeros(3), np.array([1.2, 0.05, 0.02])]
    leg = se2.compose(se2.inverse(truth[0]), truth[1])
    C = np.diag([0.03, 0.03, 0.03]) ** 2
    err = np.array([0.05, -0.04, 0.035])                  # a 2-sigma-ish odometry error: 6 cm, 2 deg
    odo = [(leg + err, C)]
    with Probe("wm_probe") as probe:
        fk = Fakes(probe, FakeWorld(), truth, odo)
        for topic, typ, qos in (("worldmodel/map", WorldModel, LATCHED_QOS), ("worldmodel/markers", MarkerArray, LATCHED_QOS),
                                ("worldmodel/pose", PoseWithCovarianceStamped, RELIABLE_QOS),
                                ("worldmodel/map_to_odom", TransformStamped, LATCHED_QOS),
                                ("/diagnostics", DiagnosticArray, RELIABLE_QOS)):
            probe.subscribe(topic, typ, qos)
        client = ActionClient(probe.node, Sense, "worldmodel/sense")
        probe.wait_for(lambda: client.server_is_ready() and fk.vert_pub.get_subscription_count()
                       and fk.state_pub.get_subscription_count() and fk.odom_pub.get_subscription_count(), WAIT, "discovery")
        pans = [1.4, 0.7, -0.7, -1.4, 2.3, -2.3]

        def sense():
            fk.publish_odom()
            probe.wait_for(lambda: node._odom is not None and np.allclose(node._odom[1], fk.odom_pose()), WAIT, "odom at the node")
            g = Sense.Goal(use_stereo=True, use_sonar=False, pan_angles=pans)
            h = probe.wait_for_future(probe.in_spin(lambda: client.send_goal_async(g)), WAIT, "goal accepted")
            assert h.accepted
            return probe.wait_for_future(probe.in_spin(h.get_result_async), WAIT, "sense result").result

        r0 = sense()
        assert r0.success, r0.message
        assert r0.frame == "F_0" and r0.points_new > 10 and r0.points_merged == 0
        assert r0.posterior.x == 0.0 and r0.posterior.theta == 0.0
        fk.stop = 1
        r1 = sense()
        assert r1.success, r1.message
        assert fk.captures == 2 * len(pans)
        # prior = the base's odometry; posterior much nearer the true leg
        prior = np.array([r1.prior.x, r1.prior.y, r1.prior.theta])
        post = np.array([r1.posterior.x, r1.posterior.y, r1.posterior.theta])
        np.testing.assert_allclose(prior, odo[0][0], atol=1e-12)
        e_prior, e_post = se2.difference(prior, leg), se2.difference(post, leg)
        Cp = np.asarray(r1.posterior.covariance).reshape(3, 3)
        print(f"leg error prior {e_prior}, posterior {e_post}, posterior sigma {np.sqrt(np.diag(Cp))}")
        assert np.hypot(*e_post[:2]) < 0.2 * np.hypot(*e_prior[:2]) and abs(e_post[2]) < 0.2 * abs(e_prior[2])
        assert float(e_post @ np.linalg.solve(Cp, e_post)) < 16.3         # chi2_3 99.9 %
        assert r1.points_merged >= 5
        # the latched map: frames, links, map poses, points with counts
        wm = probe.wait_for(lambda: (m := probe.last("worldmodel/map")) and len(m.frames) == 2 and m, WAIT, "map of 2 frames")
        assert wm.header.frame_id == "map" and list(wm.frames) == ["F_0", "F_1"]
        assert [(t.parent, t.child) for t in wm.transforms] == [("F_0", "F_1"), ("map", "F_0"), ("map", "F_1")]
        assert wm.transforms[0].x == pytest.approx(post[0], abs=1e-12)
        merged = [p for p in wm.points if p.observations > 1]
        assert len(merged) >= r1.points_merged
        for p in merged:                           # merged points within 3.7 sigma of the truth (map = true F_0)
            C2 = np.asarray(p.position.covariance).reshape(2, 2)
            d = np.array([p.position.x, p.position.y])
            j = int(np.argmin(np.linalg.norm(fk.world.points - d, axis=1)))
            e = d - fk.world.points[j]
            assert float(e @ np.linalg.solve(C2, e)) < 13.8, (e, C2)
        # pose in map = the merged F_1; map->odom maps the odometry pose there onto it
        pose = probe.wait_for(lambda: probe.last("worldmodel/pose"), WAIT, "pose")
        P = pose.pose.pose
        assert pose.header.frame_id == "map"
        assert P.position.x == pytest.approx(post[0], abs=1e-9)
        tf = probe.wait_for(lambda: (m := probe.last("worldmodel/map_to_odom")) and m, WAIT, "map_to_odom")
        assert tf.header.frame_id == "map" and tf.child_frame_id == "odom"
        T_mo = np.array([tf.transform.translation.x, tf.transform.translation.y,
                         2 * math.atan2(tf.transform.rotation.z, tf.transform.rotation.w)])
        np.testing.assert_allclose(se2.compose(T_mo, fk.odom_pose()), post, atol=1e-9)
        # a sense puts its new frame's odometry into odom_at before it updates the merged pose and
        # map->odom: a pose between stops computed in between agrees with the map->odom it goes with
        # (it read the new odometry with the old stop once, off by the whole leg)
        O = fk.odom_pose()
        node.odom_at.append([list(O + np.array([1.2, 0.0, 0.0])), np.eye(3).tolist()])
        try:
            X, _C, T = node._pose_between(O, np.diag([1e-6, 1e-6, 1e-8]))
        finally:
            node.odom_at.pop()
        np.testing.assert_allclose(se2.compose(T, O), X, atol=1e-9)
        np.testing.assert_allclose(X, post, atol=1e-9)
        mk = probe.wait_for(lambda: probe.last("worldmodel/markers"), WAIT, "markers")
        assert {m.ns for m in mk.markers[1:]} >= {"points_merged", "points_once", "frames", "frame_axes"}
        # save / load confined to the map directory
        save = probe.node.create_client(SaveMap, "worldmodel/save")
        load = probe.node.create_client(LoadMap, "worldmodel/load")
        probe.wait_for(lambda: save.service_is_ready() and load.service_is_ready(), WAIT, "save/load")
        rs = probe.wait_for_future(save.call_async(SaveMap.Request(name="hall")), WAIT, "save")
        assert rs.success and rs.path == str((tmp_path / "maps" / "hall.json").resolve()), rs.message
        d = json.loads((tmp_path / "maps" / "hall.json").read_text())
        assert d["format"] == "mobi_worldmodel_map/1" and d["problem"]["format"] == "mobi_worldmodel_problem/1"
        bad = probe.wait_for_future(save.call_async(SaveMap.Request(name="../escape")), WAIT, "bad save")
        assert not bad.success and "refused" in bad.message and not (tmp_path / "escape.json").exists()
        rl = probe.wait_for_future(load.call_async(LoadMap.Request(name="hall")), WAIT, "load")
        assert rl.success and rl.frames == 2 and rl.points == len(wm.points), rl.message
        np.testing.assert_allclose(node.core.estimate().poses[-1], post, atol=1e-12)   # the replay merges the same
        missing = probe.wait_for_future(load.call_async(LoadMap.Request(name="nothere")), WAIT, "load missing")
        assert not missing.success and "cannot read" in missing.message
        # bad input: verticals in the wrong frame, an edge with a NaN covariance
        wrong = fk.VEA()
        wrong.header.frame_id = "camera_left"
        fk.vert_pub.publish(wrong)
        nan = fk.VEA()
        nan.header.frame_id = "base_link"
        nan.edges = [VerticalEdge(x=2.0, y=1.0, covariance=[math.nan, 0.0, 0.0, 1e-4], column_left=300.0, column_right=250.0),
                     VerticalEdge(x=2.0, y=-1.0, covariance=[1e-4, 0.0, 0.0, 1e-4], column_left=300.0, column_right=250.0)]
        fk.vert_pub.publish(nan)
        got = probe.wait_for(lambda: (c := _diag_counts(probe)).get("rejected.wrong_frame") and c.get("rejected.bad_edge")
                             and c, WAIT, "rejections on /diagnostics")
        assert got["rejected.wrong_frame"] == "1" and got["rejected.bad_edge"] == "1"
        assert got["frames"] == "2"
        with node._cond:
            assert len(node._verticals[-1][4]["xy"]) == 1       # the good edge of that message kept
        # a goal with a pan beyond the head's limits is refused and counted
        h = probe.wait_for_future(probe.in_spin(lambda: client.send_goal_async(Sense.Goal(use_stereo=True, pan_angles=[4.0]))),
                                  WAIT, "bad goal answered")
        assert not h.accepted
        probe.wait_for(lambda: _diag_counts(probe).get("rejected.bad_goal") == "1", WAIT, "bad_goal counted")
