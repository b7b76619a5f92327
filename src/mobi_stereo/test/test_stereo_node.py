"""The stereo node in-process, with a Probe faking the simulator: a rendered pair of the default
hallway + pan_tilt/state in, stereo/verticals out (by rate and by stereo/capture), bad input counted."""
import threading

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import MultiThreadedExecutor
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from mobi_common.description import load_robot
from mobi_common.node_util import SENSOR_PUB_QOS
from mobi_common.testing import Probe
from mobi_interfaces.msg import VerticalEdgeArray
from mobi_sim.camera_model import RenderSettings, Rig, Scene, render_pair, truth_verticals
from mobi_sim.world import default_world_path, load_world
from mobi_stereo.stereo_node import StereoNode


def image_msg(img, stamp, encoding="mono8", frame="camera_left"):
    m = Image()
    m.header.stamp = stamp
    m.header.frame_id = frame
    m.height, m.width = img.shape[:2]
    m.encoding = encoding
    m.step = img.shape[1] * (3 if img.ndim == 3 else 1)
    m.data = img.tobytes()
    return m


def info_msg(rig, right: bool):
    m = CameraInfo()
    m.width, m.height = rig.width, rig.height
    m.k = [rig.f, 0.0, rig.cx, 0.0, rig.f, rig.cy, 0.0, 0.0, 1.0]
    m.p = [rig.f, 0.0, rig.cx, -rig.f * rig.baseline if right else 0.0, 0.0, rig.f, rig.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return m


def hallway_pair(pan: float, seed: int):
    """A rendered pair from the default hallway's start, the head at ``pan``."""
    rig = Rig.from_description(load_robot())
    world = load_world(default_world_path())
    return render_pair(Scene.from_world(world), np.array(world.robot_start, dtype=float), pan, 0.0, rig,
                       RenderSettings(), np.random.default_rng(seed))


def input_publishers(probe, client=None):
    """(left, right, pan_tilt/state) publishers of the probe, once the node has matched them (and
    ``client``'s service is up)."""
    pl = probe.node.create_publisher(Image, "stereo/left/image_raw", SENSOR_PUB_QOS)
    pr = probe.node.create_publisher(Image, "stereo/right/image_raw", SENSOR_PUB_QOS)
    ps = probe.node.create_publisher(JointState, "pan_tilt/state", SENSOR_PUB_QOS)
    probe.wait_for(lambda: pl.get_subscription_count() and pr.get_subscription_count() and ps.get_subscription_count()
                   and probe.node.count_publishers("stereo/verticals") and (client is None or client.service_is_ready()),
                   10.0, "discovery")
    return pl, pr, ps


@pytest.fixture
def stereo_node(request):
    rate = getattr(request, "param", 20.0)
    ctx = Context()
    rclpy.init(context=ctx)
    node = StereoNode(context=ctx, parameter_overrides=[rclpy.parameter.Parameter("rate", value=rate)])
    ex = MultiThreadedExecutor(num_threads=3, context=ctx)
    ex.add_node(node)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    try:
        yield node
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        th.join(timeout=5.0)


def test_stereo_node_publishes_verticals_of_a_rendered_pair(stereo_node):
    world = load_world(default_world_path())
    scene = Scene.from_world(world)
    rig = Rig.from_description(load_robot())
    pose = np.array(world.robot_start, dtype=float)
    pan, tilt = 0.2, 0.0
    left, right = render_pair(scene, pose, pan, tilt, rig, RenderSettings(), np.random.default_rng(4))
    truth = truth_verticals(scene, pose, pan, tilt, rig, RenderSettings())
    with Probe("stereo_probe") as probe:
        probe.subscribe("stereo/verticals", VerticalEdgeArray)
        pl = probe.node.create_publisher(Image, "stereo/left/image_raw", SENSOR_PUB_QOS)
        pr = probe.node.create_publisher(Image, "stereo/right/image_raw", SENSOR_PUB_QOS)
        il = probe.node.create_publisher(CameraInfo, "stereo/left/camera_info", SENSOR_PUB_QOS)
        ir = probe.node.create_publisher(CameraInfo, "stereo/right/camera_info", SENSOR_PUB_QOS)
        ps = probe.node.create_publisher(JointState, "pan_tilt/state", SENSOR_PUB_QOS)
        cli = probe.node.create_client(Trigger, "stereo/capture")
        probe.wait_for(lambda: pl.get_subscription_count() and pr.get_subscription_count() and ps.get_subscription_count()
                       and probe.node.count_publishers("stereo/verticals") and cli.service_is_ready(), 10.0, "discovery")
        stamp = rclpy.time.Time(seconds=12, nanoseconds=500_000_000).to_msg()
        il.publish(info_msg(rig, False))
        ir.publish(info_msg(rig, True))
        ps.publish(JointState(header=Header(stamp=stamp), name=["pan", "tilt"], position=[pan, tilt]))
        probe.wait_for(lambda: len(stereo_node._states) == 1 and len(stereo_node.info) == 2, 10.0, "state and infos")
        pl.publish(image_msg(left, stamp))
        pr.publish(image_msg(right, stamp, frame="camera_right"))
        msg = probe.wait_for_messages("stereo/verticals", 1, timeout=10.0)[0]
        assert msg.header.stamp == stamp and msg.header.frame_id == "base_link"
        assert msg.pan == pytest.approx(pan)
        T = np.array([t.base_xy for t in truth])
        assert len(msg.edges) >= 8
        for e in msg.edges:
            d = np.hypot(*(T - [e.x, e.y]).T)
            C = np.array(e.covariance).reshape(2, 2)
            assert d.min() < 0.05 + 4.0 * np.sqrt(np.linalg.eigvalsh(C).max())
            assert np.all(np.linalg.eigvalsh(C) > 0) and C[0, 1] == pytest.approx(C[1, 0])
            assert e.column_left > e.column_right and e.polarity in (-1, 1) and e.sigma_px > 0

        # on demand: the next pair after the request (rgb8 this time), published and acknowledged
        fut = cli.call_async(Trigger.Request())
        stamp2 = rclpy.time.Time(seconds=13).to_msg()
        ps.publish(JointState(header=Header(stamp=stamp2), name=["pan", "tilt"], position=[pan, tilt]))
        probe.wait_for(lambda: len(stereo_node._states) == 2, 10.0, "second state")
        pl.publish(image_msg(np.dstack([left] * 3), stamp2, "rgb8"))
        pr.publish(image_msg(np.dstack([right] * 3), stamp2, "rgb8"))
        resp = probe.wait_for_future(fut, 15.0, "capture response")
        assert resp.success and resp.message.endswith("stamp 13.000000000"), resp.message
        probe.wait_for(lambda: any(m.header.stamp == stamp2 for m in probe.messages["stereo/verticals"]), 10.0, "captured")
        got = [m for m in probe.messages["stereo/verticals"] if m.header.stamp == stamp2][0]
        assert len(got.edges) == int(resp.message.split()[0]) >= 8

        # bad input: counted, never processed. The images travel best effort (REP-2003 sensor QoS at
        # the node) and a loaded machine can drop one: the batch is sent again until each is counted
        bad = Image(encoding="mono8", width=640, height=480, step=640, data=bytes(10))

        def counted():
            c = stereo_node.diag.counts
            return all(c.get(k, 0) >= 1 for k in ("bad_encoding", "size_mismatch", "bad_data", "stamp_mismatch"))
        for _ in range(5):
            pl.publish(image_msg(left.astype(np.uint16), stamp, "mono16"))
            pl.publish(image_msg(left[:100], rclpy.time.Time(seconds=14).to_msg()))
            pr.publish(image_msg(right, rclpy.time.Time(seconds=14).to_msg()))
            pl.publish(image_msg(left, rclpy.time.Time(seconds=15).to_msg()))
            pr.publish(image_msg(right, rclpy.time.Time(seconds=15, nanoseconds=20_000_000).to_msg()))
            pl.publish(bad)
            try:
                probe.wait_for(counted, 3.0, "rejections")
                break
            except TimeoutError:
                continue
        assert counted(), stereo_node.diag.counts
        n = len(probe.messages["stereo/verticals"])
        assert all(m.header.stamp.sec < 14 for m in probe.messages["stereo/verticals"][:n])


@pytest.mark.parametrize("stereo_node", [0.0], indirect=True)
def test_every_pair_at_rate_zero_and_no_head_state_is_counted(stereo_node):
    left, right = hallway_pair(0.0, 8)
    with Probe("stereo_probe0") as probe:
        probe.subscribe("stereo/verticals", VerticalEdgeArray)
        pl, pr, ps = input_publishers(probe)
        # The images travel best effort (the node's sensor QoS): a loaded machine can drop one (a
        # fresh-clone run once lost the first pair), so a pair is sent again, with the same stamp,
        # until the node has taken it; at most 5 times, 3 s each
        def send_until(t, taken) -> None:
            for _ in range(5):
                pl.publish(image_msg(left, t))
                pr.publish(image_msg(right, t))
                try:
                    probe.wait_for(taken, 3.0, f"the pair stamped {t.sec} s taken")
                    return
                except TimeoutError:
                    continue
            assert taken(), f"the pair stamped {t.sec} s was never taken: {stereo_node.diag.counts}"

        t0 = rclpy.time.Time(seconds=3).to_msg()             # no head state yet: counted, not published
        send_until(t0, lambda: stereo_node.diag.counts.get("no_head_state", 0) >= 1)
        for k in range(3):                                   # rate 0: every pair, no camera_info: robot.yaml
            t = rclpy.time.Time(seconds=4 + k).to_msg()
            ps.publish(JointState(header=Header(stamp=t), name=["tilt", "pan"], position=[0.0, 0.0]))
            probe.wait_for(lambda: len(stereo_node._states) == k + 1, 10.0, "state")
            send_until(t, lambda t=t: any(m.header.stamp == t for m in probe.messages["stereo/verticals"]))
        msgs = probe.messages["stereo/verticals"]
        first = list(dict.fromkeys(m.header.stamp.sec for m in msgs))   # stamps in order, a resent pair once
        assert first == [4, 5, 6], first
        assert all(len(m.edges) >= 8 for m in msgs)


def test_capture_waits_for_the_head_state_at_its_pair(stereo_node):
    """The pair can be taken before the head states around its stamp (separate subscriptions; at
    rate 0 beside two busy loops three captures in a row once found none, and the demo's sense
    failed). stereo/capture waits for a state stamped at or after the pair (``head_state_wait``)
    and uses it; with none coming it fails, counted, once the wait is over."""
    left, right = hallway_pair(0.3, 5)
    with Probe("stereo_probe_wait") as probe:
        probe.subscribe("stereo/verticals", VerticalEdgeArray)
        cli = probe.node.create_client(Trigger, "stereo/capture")
        pl, pr, ps = input_publishers(probe, cli)

        def state(sec: float, pan: float) -> None:
            n = len(stereo_node._states)
            t = rclpy.time.Time(nanoseconds=int(sec * 1e9)).to_msg()
            for _ in range(5):                 # best effort: sent again until the node has it
                ps.publish(JointState(header=Header(stamp=t), name=["pan", "tilt"], position=[pan, 0.0]))
                try:
                    probe.wait_for(lambda: len(stereo_node._states) > n, 3.0, f"the state at {sec} s")
                    return
                except TimeoutError:
                    continue
            raise AssertionError(f"the state at {sec} s was never taken")

        def pair(sec: int) -> None:
            n = stereo_node._pairs_completed
            t = rclpy.time.Time(seconds=sec).to_msg()
            for _ in range(5):
                pl.publish(image_msg(left, t))
                pr.publish(image_msg(right, t))
                try:
                    probe.wait_for(lambda: stereo_node._pairs_completed > n, 3.0, f"the pair at {sec} s")
                    return
                except TimeoutError:
                    continue
            raise AssertionError(f"the pair at {sec} s was never taken")

        state(19.0, 0.0)                       # 1 s before the pair: outside head_state_tolerance
        fut = cli.call_async(Trigger.Request())
        probe.wait_for(lambda: stereo_node.captures == 1, 10.0, "the capture request taken")
        pair(20)                               # taken: the capture now waits for the head at 20 s
        state(20.05, 0.3)
        resp = probe.wait_for_future(fut, 10.0, "capture response")
        assert resp.success and resp.message.endswith("stamp 20.000000000"), resp.message
        probe.wait_for(lambda: any(m.header.stamp.sec == 20 for m in probe.messages["stereo/verticals"]), 10.0,
                       "the captured verticals")
        got = [m for m in probe.messages["stereo/verticals"] if m.header.stamp.sec == 20][0]
        assert got.pan == pytest.approx(0.3) and len(got.edges) >= 8

        # no state after the pair: the capture fails once head_state_wait is over, counted
        before = stereo_node.diag.counts.get("no_head_state", 0)
        fut = cli.call_async(Trigger.Request())
        probe.wait_for(lambda: stereo_node.captures == 2, 10.0, "the second capture request taken")
        pair(40)                               # 20 s after the last state
        resp = probe.wait_for_future(fut, 10.0 + stereo_node.s.head_state_wait, "capture response")
        assert not resp.success and "no pan_tilt/state" in resp.message
        assert stereo_node.diag.counts.get("no_head_state", 0) > before
