"""The bumpers node in-process through real DDS, a Probe faking the simulator: BumperState in,
ContactArray out (kinds, header, release), bad input counted on /diagnostics, never a crash."""
import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.time import Time

from mobi_bumpers.bumpers_node import BumpersNode
from mobi_bumpers.contacts import KIND_CORNER, KIND_PLANAR, KIND_SINGLE, BumperGeometry
from mobi_common.description import load_robot
from mobi_common.node_util import SENSOR_PUB_QOS
from mobi_common.testing import NodeRunner, Probe
from mobi_interfaces.msg import BumperState, ContactArray

GEOM = BumperGeometry.from_robot(load_robot())
CONTACTS = "bumpers/contacts"


def state(sec, pressed=(), frame="base_link", nanosec=0):
    m = BumperState()
    m.header.stamp = Time(seconds=sec, nanoseconds=nanosec).to_msg()
    m.header.frame_id = frame
    p = [False] * 12
    for k in pressed:
        p[k] = True
    m.pressed = p
    return m


@pytest.fixture
def node():
    runner = NodeRunner(lambda ctx: BumpersNode(context=ctx))
    try:
        yield runner.node
    finally:
        runner.close()


def connected(probe, pub):
    probe.wait_for(lambda: pub.get_subscription_count() and probe.node.count_publishers(CONTACTS), 10.0, "discovery")


def send_until(probe, pub, msg, predicate, what, tries=5):
    """BumperState travels best effort at the node (REP-2003): on a loaded machine one can be
    dropped, so the message is sent again (same stamp: accepted as a repeat) until it was seen."""
    for _ in range(tries):
        pub.publish(msg)
        try:
            return probe.wait_for(predicate, 3.0, what)
        except TimeoutError:
            continue
    return probe.wait_for(predicate, 0.1, what)


def test_contacts_of_each_kind_then_released(node):
    with Probe("bumpers_probe") as probe:
        probe.subscribe(CONTACTS, ContactArray)
        pub = probe.node.create_publisher(BumperState, "bumpers", SENSOR_PUB_QOS)
        connected(probe, pub)
        msgs = probe.messages[CONTACTS]
        # the ring free: nothing published
        send_until(probe, pub, state(1), lambda: node.states >= 1, "free state handled")
        assert msgs == []
        cases = [(2, (5,), KIND_SINGLE), (3, (3, 4), KIND_CORNER), (4, (11, 0, 1), KIND_PLANAR)]
        for sec, ks, kind in cases:
            got = send_until(probe, pub, state(sec, ks),
                             lambda: [m for m in msgs if m.header.stamp.sec == sec], f"contacts at {sec} s")
            m = got[0]
            assert m.header.frame_id == "base_link" and m.header.stamp.nanosec == 0
            assert len(m.contacts) == 1 and list(m.ambiguous_bumpers) == []
            c = m.contacts[0]
            want = {KIND_SINGLE: GEOM.single(5), KIND_CORNER: GEOM.corner(3), KIND_PLANAR: GEOM.planar(0)}[kind]
            assert c.kind == kind and tuple(c.bumpers) == want.bumpers
            np.testing.assert_allclose([c.point.x, c.point.y], want.mean, atol=1e-12)
            np.testing.assert_allclose(np.reshape(c.point.covariance, (2, 2)), want.cov, atol=1e-15)
            assert c.normal == pytest.approx(want.normal) and c.normal_sigma == pytest.approx(want.normal_sigma)
        # four adjacent: ambiguous, nothing invented
        got = send_until(probe, pub, state(5, (6, 7, 8, 9)),
                         lambda: [m for m in msgs if m.header.stamp.sec == 5], "ambiguous")
        assert list(got[0].ambiguous_bumpers) == [6, 7, 8, 9] and len(got[0].contacts) == 0
        # released: one empty array, then silence while free
        got = send_until(probe, pub, state(6), lambda: [m for m in msgs if m.header.stamp.sec == 6], "released")
        assert len(got[0].contacts) == 0 and len(got[0].ambiguous_bumpers) == 0
        send_until(probe, pub, state(7), lambda: node.states >= 7, "free again")
        assert not [m for m in msgs if m.header.stamp.sec == 7]
        assert node.diag.counts == {}


def test_bad_input_is_counted_on_diagnostics(node):
    with Probe("bumpers_probe_bad") as probe:
        probe.subscribe(CONTACTS, ContactArray)
        probe.subscribe("/diagnostics", DiagnosticArray)
        pub = probe.node.create_publisher(BumperState, "bumpers", SENSOR_PUB_QOS)
        connected(probe, pub)
        send_until(probe, pub, state(10, (2,)), lambda: node.states >= 1, "a good state")
        bad = [state(11, (3,), frame="odom"), state(0, (3,)), state(9, (3,), nanosec=5)]

        def counted():
            c = node.diag.counts
            return all(c.get(k, 0) >= 1 for k in ("wrong_frame", "zero_stamp", "stamp_backwards"))
        for _ in range(5):
            for m in bad:
                pub.publish(m)
            try:
                probe.wait_for(counted, 3.0, "rejections")
                break
            except TimeoutError:
                continue
        assert counted(), node.diag.counts
        # nothing was published for the rejected states; the node still works afterwards
        assert all(m.header.stamp.sec == 10 for m in probe.messages[CONTACTS])
        send_until(probe, pub, state(12, (3,)), lambda: [m for m in probe.messages[CONTACTS] if m.header.stamp.sec == 12],
                   "a good state after the bad ones")

        # the counts reach /diagnostics (published every second by the node's Diagnostics)
        def reported():
            for arr in probe.messages["/diagnostics"]:
                for st in arr.status:
                    kv = {v.key: v.value for v in st.values}
                    if st.name == "bumpers: bumper inputs" and all(
                            int(kv.get(f"rejected.{k}", 0)) >= 1 for k in ("wrong_frame", "zero_stamp", "stamp_backwards")):
                        return st
            return None
        st = probe.wait_for(reported, 10.0, "rejections on /diagnostics")
        assert st.level == b"\x01"                      # WARN once anything was rejected
        assert rclpy.ok(context=node.context)
