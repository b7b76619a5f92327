"""The sonar node in-process with a Probe standing in for the simulator and the base: bad readings
are refused and counted on /diagnostics without a crash; a passive scan tags readings with the
odometry pose interpolated at their stamps and publishes features."""
import math

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Range
from std_srvs.srv import Trigger

from mobi_common.node_util import LATCHED_QOS, RELIABLE_QOS, SENSOR_PUB_QOS
from mobi_common.testing import NodeRunner, Probe
from mobi_interfaces.msg import SonarFeatures, SonarScan
from mobi_sonar.sonar_node import SonarNode


@pytest.fixture
def sonar_node():
    runner = NodeRunner(lambda ctx: SonarNode(context=ctx))   # spun as `mobi_sonar.sonar_node` is: one thread
    try:
        yield runner.node
    finally:
        runner.close()


def rng_msg(k, r, t_ns, frame=None):
    m = Range()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(t_ns), 1_000_000_000)
    m.header.frame_id = frame if frame is not None else f"sonar_{k}"
    m.range = float(r)
    return m


def odom_msg(t_ns, x, yaw):
    m = Odometry()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(t_ns), 1_000_000_000)
    m.header.frame_id = "odom"
    m.pose.pose.position.x = float(x)
    m.pose.pose.orientation.z, m.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    cov = [0.0] * 36
    cov[0] = cov[7] = 1e-4
    cov[35] = 1e-5
    m.pose.covariance = cov
    return m


def _readers_matched(node, topics) -> bool:
    """Every subscription of ``node`` on ``topics`` has matched a publisher."""
    subs = [s for s in node.subscriptions if s.topic_name in topics]
    return {s.topic_name for s in subs} == set(topics) and all(s.get_publisher_count() > 0 for s in subs)


def test_bad_readings_are_counted_and_a_passive_scan_is_interpreted(sonar_node):
    with Probe("sonar_probe") as probe:
        probe.subscribe("/diagnostics", DiagnosticArray, RELIABLE_QOS)
        probe.subscribe("sonar/features", SonarFeatures, LATCHED_QOS)
        probe.subscribe("sonar/scan", SonarScan, LATCHED_QOS)
        pr = probe.node.create_publisher(Range, "sonar/range", SENSOR_PUB_QOS)
        po = probe.node.create_publisher(Odometry, "odom", SENSOR_PUB_QOS)
        cli = probe.node.create_client(Trigger, "sonar/passive_scan")
        # both sides matched: the node's best-effort readers drop what comes before they match the
        # writers, which on a loaded machine can be well after the writers matched them
        probe.wait_for(lambda: pr.get_subscription_count() and po.get_subscription_count() and cli.service_is_ready()
                       and _readers_matched(sonar_node, ("/odom", "/sonar/range")), 30.0, "discovery")
        for t in range(0, 11):                      # 1 s of odometry at 10 Hz, moving along x
            po.publish(odom_msg(t * 100_000_000, 0.1 * t, 0.0))
        probe.wait_for(lambda: len(sonar_node._odom_t) == 11, 10.0, "odometry")
        pr.publish(rng_msg(0, math.nan, 50_000_000))                       # NaN: invalid
        pr.publish(rng_msg(0, 50.0, 60_000_000))                           # beyond max: should be +inf
        pr.publish(rng_msg(0, 2.0, 70_000_000, frame="camera_left"))       # not a sonar
        pr.publish(rng_msg(0, 2.0, 70_000_000, frame="sonar_99"))          # no such sensor
        probe.wait_for(lambda: sum(sonar_node.diag.counts.values()) == 4, 10.0, "four rejections")
        assert sonar_node.diag.counts == {"nan_range": 1, "range_out_of_limits": 1, "wrong_frame": 2}
        # the rejections reach /diagnostics
        def reported():
            for m in probe.messages.get("/diagnostics", []):
                for st in m.status:
                    kv = {v.key: v.value for v in st.values}
                    if kv.get("rejected.wrong_frame") == "2":
                        return True
            return False
        probe.wait_for(reported, 10.0, "rejections on /diagnostics")
        # good readings: +inf is a reading (no echo), finite ones in limits; the last two arrive out
        # of order (kept sorted by stamp)
        for i in list(range(22)) + [23, 22]:
            pr.publish(rng_msg(i % 12, 1.5 if i % 3 else math.inf, 100_000_000 + i * 30_000_000))
        probe.wait_for(lambda: len(sonar_node._reads) == 24, 10.0, "24 readings")
        res = probe.wait_for_future(cli.call_async(Trigger.Request()), 10.0, "passive scan")
        assert res.success, res.message
        scan = probe.wait_for(lambda: probe.last("sonar/scan"), 10.0, "sonar/scan")
        assert scan.header.frame_id == "odom" and len(scan.readings) == 24
        stamps = [r.stamp.sec * 1_000_000_000 + r.stamp.nanosec for r in scan.readings]
        assert stamps == [100_000_000 + i * 30_000_000 for i in range(24)]     # in time order
        assert [r.sensor for r in scan.readings[-2:]] == [22 % 12, 23 % 12]
        r0 = scan.readings[0]                          # stamp 0.1 s: odometry x = 0.1 exactly
        assert r0.robot_pose.x == pytest.approx(0.1) and r0.bearing == pytest.approx(0.0)
        r5 = scan.readings[5]                          # stamp 0.25 s: interpolated between 0.2 and 0.3
        assert r5.robot_pose.x == pytest.approx(0.25) and r5.bearing == pytest.approx(5 * math.pi / 6)
        assert r5.robot_pose_covariance[0] == pytest.approx(1e-4)
        feats = probe.wait_for(lambda: probe.last("sonar/features"), 10.0, "sonar/features")
        assert feats.header.frame_id == "odom" and feats.rejected == 0
        # nothing new since: the next passive scan says so
        res = probe.wait_for_future(cli.call_async(Trigger.Request()), 10.0, "passive scan")
        assert not res.success and "no readings" in res.message
        # the clock going back by more than a second is a new run: the old readings go
        pr.publish(rng_msg(3, 1.5, 5_000_000_000))
        probe.wait_for(lambda: sonar_node._reads_t[-1:] == [5_000_000_000], 10.0, "a reading at 5 s")
        pr.publish(rng_msg(4, 1.5, 500_000_000))
        probe.wait_for(lambda: sonar_node._reads_t == [500_000_000], 10.0, "the old readings dropped")


def test_on_sim_time_the_clock_is_the_newest_odometry_and_no_clock_is_taken():
    """On sim time the node's clock (its diagnostics, its goals) reads the newest odometry's stamp:
    it takes no /clock (an executor turn per message at 50 Hz of sim time)."""
    from rclpy.parameter import Parameter

    runner = NodeRunner(lambda ctx: SonarNode(context=ctx, parameter_overrides=[
        Parameter("use_sim_time", Parameter.Type.BOOL, True)]))
    try:
        node = runner.node
        assert not any(s.topic_name == "/clock" for s in node.subscriptions)
        with Probe("sonar_clock_probe") as probe:
            po = probe.node.create_publisher(Odometry, "odom", SENSOR_PUB_QOS)
            probe.wait_for(lambda: po.get_subscription_count() and _readers_matched(node, ("/odom",)), 30.0, "discovery")
            for t in (1, 2, 3):
                po.publish(odom_msg(t * 1_000_000_000 + 20_000_000, 0.0, 0.0))
            probe.wait_for(lambda: len(node._odom_t) == 3, 10.0, "odometry")
            assert node.get_clock().now().nanoseconds == 3_020_000_000
    finally:
        runner.close()


def _wall(oid, rho, alpha, a, b, cov=(1e-4, 0.0, 0.0, 1e-6), frame="map"):
    from mobi_interfaces.msg import WorldObject
    return WorldObject(id=oid, kind=WorldObject.KIND_WALL, frame=frame, geometry=[*a, *b], values=[rho, alpha],
                       covariance=list(cov))


def _passive_scan_of_one_echo(probe, node, pr, po, cli, t0_ns, x):
    """1 s of odometry standing at (x, 0, 0) from t0, then one firing of the ring: sensor 0 (axis
    +x) 2.5 m, the others nothing; a passive scan of it. Returns its features."""
    for t in range(11):
        po.publish(odom_msg(t0_ns + t * 100_000_000, x, 0.0))
    probe.wait_for(lambda: node._odom_t[-1:] == [t0_ns + 1_000_000_000], 10.0, "odometry")
    for k in range(12):
        pr.publish(rng_msg(k, 2.5 if k == 0 else math.inf, t0_ns + 200_000_000 + k * 10_000_000))
    probe.wait_for(lambda: node._reads_t[-1:] == [t0_ns + 310_000_000], 10.0, "the ring's firing")
    res = probe.wait_for_future(cli.call_async(Trigger.Request()), 10.0, "passive scan")
    assert res.success, res.message
    return probe.wait_for(lambda: (lambda m: m if m is not None and m.header.stamp.sec * 1_000_000_000 +
                                   m.header.stamp.nanosec == t0_ns + 200_000_000 else None)(probe.last("sonar/features")),
                          10.0, "the scan's features")


def test_the_world_models_walls_explain_a_double_bounce(sonar_node):
    """Once the world model has a map, its walls are known walls of every scan: a reading from
    far behind one of them (here 2.5 m along the axis of a sensor facing a wall 1 m away, whose
    whole cone at that range lies behind it) came back by a mirror. Before the map the same reading
    is a chord patch; a map wall that is not finite, in another frame or with a covariance that is
    not positive semi-definite, and a door without finite jambs, are refused and counted."""
    from geometry_msgs.msg import TransformStamped
    from mobi_interfaces.msg import FrameTransform, WorldModel, WorldObject

    with Probe("sonar_map_probe") as probe:
        probe.subscribe("sonar/features", SonarFeatures, LATCHED_QOS)
        pr = probe.node.create_publisher(Range, "sonar/range", SENSOR_PUB_QOS)
        po = probe.node.create_publisher(Odometry, "odom", SENSOR_PUB_QOS)
        pm = probe.node.create_publisher(WorldModel, "worldmodel/map", LATCHED_QOS)
        pt = probe.node.create_publisher(TransformStamped, "worldmodel/map_to_odom", LATCHED_QOS)
        cli = probe.node.create_client(Trigger, "sonar/passive_scan")
        probe.wait_for(lambda: pr.get_subscription_count() and po.get_subscription_count() and cli.service_is_ready()
                       and pm.get_subscription_count() and pt.get_subscription_count()
                       and _readers_matched(sonar_node, ("/odom", "/sonar/range")), 30.0, "discovery")
        before = _passive_scan_of_one_echo(probe, sonar_node, pr, po, cli, 0, 0.0)
        assert list(before.specular) == [] and len(before.patches) == 1
        # the map: a wall at x = 2 in map, where odom is map shifted by 0.5 m along x; the robot now
        # stands at x = 0.5 in odom, x = 1 in map: the wall is 1 m ahead of it
        wm = WorldModel()
        wm.header.frame_id = "map"
        wm.frames = ["F_0"]
        wm.transforms = [FrameTransform(parent="map", child="F_0", covariance=[1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 1e-5])]
        wm.objects = [_wall(1, 2.0, 0.0, (2.0, -2.0), (2.0, 2.0)),
                      _wall(2, math.nan, 0.0, (0.0, 0.0), (1.0, 0.0)),
                      _wall(3, 1.0, 0.0, (1.0, 0.0), (1.0, 1.0), cov=(1e-4, 0.0, 0.0, -1e-6)),
                      _wall(4, 1.0, 0.0, (1.0, 0.0), (1.0, 1.0), frame="F_0"),
                      WorldObject(id=5, kind=WorldObject.KIND_DOOR, frame="map", geometry=[2.0, 0.0, math.inf, 0.0])]
        pm.publish(wm)
        m2o = TransformStamped()
        m2o.header.frame_id, m2o.child_frame_id = "map", "odom"
        m2o.header.stamp.sec = 2
        m2o.transform.translation.x = 0.5
        m2o.transform.rotation.w = 1.0
        pt.publish(m2o)
        probe.wait_for(lambda: sonar_node._map is not None and sonar_node._map_to_odom is not None, 10.0, "the map")
        assert len(sonar_node._map[0]) == 1
        assert sonar_node.diag.counts == {"bad_map_wall": 2, "wrong_map_frame": 1, "bad_map_door": 1}
        after = _passive_scan_of_one_echo(probe, sonar_node, pr, po, cli, 2_000_000_000, 0.5)
        assert len(after.specular) == 1 and len(after.patches) == 0
        assert sonar_node.diag.values["sonar.known_walls_from_map"] == "1"


def test_a_map_wall_is_split_at_its_doors_and_mirrors_only_where_it_is():
    """The world model's wall with a door in it: two pieces, jamb to jamb left out. A reading from
    far behind the wall is a double bounce where the whole cone meets a piece, and may be a direct
    echo where any of it passes through the door (the room beyond) or past the wall's end: the
    map's walls mirror nowhere beyond their extent (no image-source test for them)."""
    import numpy as np

    from mobi_interfaces.msg import WorldModel, WorldObject
    from mobi_sonar.convert import map_walls
    from mobi_sonar.features import InterpretSettings, Ring, interpret, prepare
    from mobi_common.description import load_robot

    wm = WorldModel()
    wm.header.frame_id = "map"
    wm.objects = [_wall(1, 1.0, 0.0, (1.0, -3.0), (1.0, 3.0)),
                  WorldObject(id=2, kind=WorldObject.KIND_DOOR, frame="map",
                              geometry=[1.0, 0.0, 1.02, -0.45, 1.02, 0.45, 2.0, 0.0], values=[1.0, 0.0, 0.9])]
    walls, stop, refused = map_walls(wm, "map")
    assert refused == [] and stop is None
    ends = sorted((round(float(a[1]), 3), round(float(b[1]), 3)) for _, _, a, b, _, _ in walls)
    assert ends == [(-3.0, -0.45), (0.45, 3.0)] and all(w[5] == 0.0 for w in walls)
    ring, s = Ring.from_robot(load_robot()), InterpretSettings()

    def flagged(y):                    # sensor 0 (axis +x) of a robot at (0, y): 2.5 m, the others nothing
        rng = np.full(12, np.inf)
        rng[0] = 2.5
        pose = np.tile([0.0, y, 0.0], (12, 1))
        scan = prepare(np.arange(12), np.asarray(ring.angles), rng, pose, None, ring, s)
        return len(interpret(scan, ring, s, map_lines=walls).specular) == 1

    assert flagged(-1.0) and flagged(1.5)      # the whole cone meets a piece
    assert not flagged(0.0)                    # through the door
    assert not flagged(-0.6)                   # the axis meets a piece, the cone's edge passes the jamb
    assert not flagged(3.6)                    # past the wall's end
