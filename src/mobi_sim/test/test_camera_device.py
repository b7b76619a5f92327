"""CameraDevice on a node: pair stamps, camera_info, truth, pan/tilt commands (device stepped by the test)."""
import math
from contextlib import contextmanager
from types import SimpleNamespace

import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, Image, JointState

from mobi_common.description import load_robot
from mobi_common.node_util import SENSOR_QOS
from mobi_common.testing import Probe
from mobi_interfaces.msg import VerticalEdgeArray
from mobi_sim.camera_device import CameraDevice
from mobi_sim.world import default_world_path, load_world


@pytest.fixture(scope="module")
def world():
    return load_world(default_world_path())


def test_camera_device_publishes_pairs_infos_truth_and_moves_the_head(world):
    robot = load_robot()
    host = Probe("sim_host")
    probe = Probe("camera_probe")
    try:
        dev = CameraDevice(host.node, world, robot, np.random.default_rng(1))
        for t, typ in [("stereo/left/image_raw", Image), ("stereo/right/image_raw", Image),
                       ("stereo/left/camera_info", CameraInfo), ("stereo/right/camera_info", CameraInfo),
                       ("pan_tilt/state", JointState), ("sim/truth/verticals", VerticalEdgeArray)]:
            # images reliably (the device publishes them reliably): a best-effort 300 kB sample sent
            # once, just as discovery completes, can be lost on a loaded machine (seen in CI)
            probe.subscribe(t, typ, qos=(10 if typ in (VerticalEdgeArray, Image) else SENSOR_QOS))
        cmd = probe.node.create_publisher(JointState, "pan_tilt/command", 10)
        probe.wait_for(lambda: dev.pub_left.get_subscription_count() >= 1 and dev.pub_right.get_subscription_count() >= 1
                       and cmd.get_subscription_count() >= 1, 10.0, "discovery (matched)")
        body = SimpleNamespace(pose=np.array(world.robot_start, dtype=float))
        dt = 0.005
        dev.step(0.0, body)
        left = probe.wait_for_messages("stereo/left/image_raw", 1)[0]
        right = probe.wait_for_messages("stereo/right/image_raw", 1)[0]
        truth = probe.wait_for_messages("sim/truth/verticals", 1)[0]
        info_r = probe.wait_for_messages("stereo/right/camera_info", 1)[0]
        assert left.encoding == right.encoding == "mono8"
        assert (left.width, left.height) == (640, 480) and len(left.data) == 640 * 480
        assert left.header.stamp == right.header.stamp == truth.header.stamp
        f, b = robot["cameras"]["focal_length"], robot["cameras"]["baseline"]
        assert info_r.p[3] == pytest.approx(-f * b) and info_r.k[0] == pytest.approx(f)
        assert truth.header.frame_id == "base_link" and len(truth.edges) >= 8
        assert all(e.covariance[0] == 0.0 and e.column_left > e.column_right for e in truth.edges)

        # pan toward 0.6 rad: at 1.5 rad/s it takes 0.4 s; tilt beyond the limit is clamped
        cmd.publish(JointState(name=["pan", "tilt"], position=[0.6, 1.0]))
        probe.wait_for(lambda: dev.head.target[0] == pytest.approx(0.6), 5.0, "command taken")
        t = 0.0
        for _ in range(int(0.2 / dt)):
            t += dt
            dev.step(t, body)
        assert dev.head.q[0] == pytest.approx(0.3, abs=1e-6)
        for _ in range(int(0.8 / dt)):
            t += dt
            dev.step(t, body)
        assert dev.head.q[0] == pytest.approx(0.6) and dev.head.q[1] == pytest.approx(robot["pan_tilt"]["tilt_limits"][1])
        assert dev.diag.counts.get("command_clamped") == 1
        probe.wait_for(lambda: any(abs(m.position[0] - 0.6) < 0.02 for m in probe.messages["pan_tilt/state"]), 5.0,
                       "head state")
        # pairs at cameras.rate (1 Hz): t = 0 and t = 1.0
        probe.wait_for_messages("stereo/left/image_raw", 2)
        stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in probe.messages["stereo/left/image_raw"]]
        assert stamps[:2] == pytest.approx([0.0, 1.0], abs=1e-6)
        cmd.publish(JointState(name=["pan"], position=[math.nan]))
        probe.wait_for(lambda: dev.diag.counts.get("non_finite_command") == 1, 5.0, "rejection")
    finally:
        probe.close()
        host.close()


class _Recorder:
    """Stands in for a publisher: keeps what the device sends."""

    def __init__(self):
        self.sent = []

    def publish(self, msg):
        self.sent.append(msg)

    def get_subscription_count(self):
        return 1


@contextmanager
def _deferred_device(world, name):
    """A CameraDevice in lockstep mode (``defer``) whose left image, head state and truth
    publishers record what they are given: (device, {"left", "state", "truth": _Recorder})."""
    host = Probe(name)
    try:
        dev = CameraDevice(host.node, world, load_robot(), np.random.default_rng(7))
        rec = {k: _Recorder() for k in ("left", "state", "truth")}
        dev.pub_left, dev.pub_state, dev.pub_truth = rec["left"], rec["state"], rec["truth"]
        dev.defer = True
        yield dev, rec
    finally:
        host.close()


def test_a_deferred_pair_carries_the_head_angles_of_its_own_step(world):
    """Lockstep renders a pair after the tick (after_tick), when the head has moved on within the
    period: its head state and its truth are those of the pair's step."""
    with _deferred_device(world, "sim_host_defer") as (dev, rec):
        dev.head.command(0, 0.5)                          # panning at 1.5 rad/s from 0
        body = SimpleNamespace(pose=np.array(world.robot_start, dtype=float))
        for k in range(4):                                # one 20 ms period: the pair falls due at t = 0
            dev.step(k * 0.005, body)
        assert dev.head.q[0] > 0.01 and not rec["left"].sent
        dev.after_tick()
        assert len(rec["left"].sent) == len(rec["truth"].sent) == 1
        assert rec["truth"].sent[0].pan == 0.0            # the pair's own angle, not the head's now
        pair_states = [m for m in rec["state"].sent if m.header.stamp == rec["left"].sent[0].header.stamp]
        assert pair_states and all(abs(m.position[0]) < 0.01 for m in pair_states)


def test_in_lockstep_head_states_wait_for_the_tick_and_carry_their_own_step(world):
    """Lockstep (``defer``): the periodic pan_tilt/state goes out after the tick with the pairs, in
    the order they fell due, each with the angles and rates of its own step (no participant's
    answer depends on it: the base puts it on /tf after its answer)."""
    with _deferred_device(world, "sim_host_defer_state") as (dev, rec):
        body = SimpleNamespace(pose=np.array(world.robot_start, dtype=float))
        dev.step(0.0, body)                               # a pair and a state fall due at t = 0
        dev.after_tick()
        n0 = len(rec["state"].sent)
        dev.head.command(0, 0.5)                          # panning from here on
        for k in range(1, 12):                            # to t = 0.055 s: the next state falls due at 0.05
            dev.step(k * 0.005, body)
            if k == 10:
                q10, rate10 = dev.head.q.copy(), dev.head.rate.copy()
        assert len(rec["state"].sent) == n0               # held for the tick
        dev.after_tick()
        new = rec["state"].sent[n0:]
        assert [m.header.stamp.nanosec for m in new] == [50_000_000]
        assert new[0].velocity == pytest.approx(rate10.tolist())      # its own step's rate, not the head's now
        assert new[0].position[0] == pytest.approx(q10[0], abs=5 * dev.rig.angle_sigma + 1e-9)
        assert dev.head.q[0] > q10[0]
