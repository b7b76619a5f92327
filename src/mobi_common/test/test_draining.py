"""create_draining_subscription: a burst already queued is handled in one executor turn, in order,
each message once; a plain rclpy subscription takes one message per turn."""
import time

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32

from mobi_common.node_util import create_draining_subscription, take_queued

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)


def _burst(drain: bool, n: int = 50):
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        talker = Node("drain_talker", context=ctx)
        listener = Node("drain_listener", context=ctx)
        got = []
        if drain:
            create_draining_subscription(listener, Int32, "burst", lambda m: got.append(m.data), QOS)
        else:
            listener.create_subscription(Int32, "burst", lambda m: got.append(m.data), QOS)
        pub = talker.create_publisher(Int32, "burst", QOS)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(listener)
        deadline = time.monotonic() + 10.0
        while pub.get_subscription_count() == 0:          # discovery; the listener has nothing to take yet
            assert time.monotonic() < deadline, "listener never matched"
            ex.spin_once(timeout_sec=0.05)
        for k in range(n):
            pub.publish(Int32(data=k))
        assert pub.wait_for_all_acked(Duration(seconds=10.0)), "burst not delivered"   # all queued now
        ex.spin_once(timeout_sec=5.0)
        first_turn = len(got)
        turns = 1
        while len(got) < n and turns < 10 * n:
            ex.spin_once(timeout_sec=1.0)
            turns += 1
        ex.shutdown()
        talker.destroy_node()
        listener.destroy_node()
        return got, first_turn, turns
    finally:
        rclpy.try_shutdown(context=ctx)


def test_a_queued_burst_is_handled_in_one_turn_in_order():
    got, first, turns = _burst(drain=True)
    assert got == list(range(50))
    assert first == 50 and turns == 1


def test_plain_subscription_takes_one_message_per_turn():
    got, first, turns = _burst(drain=False)
    assert got == list(range(50))
    assert first == 1 and turns == 50


def test_take_queued_without_the_take_call_says_so():
    import pytest

    class NoHandle:
        pass

    with pytest.raises(NotImplementedError, match="take unavailable"):
        list(take_queued(NoHandle()))
