"""SubscriptionWaiter.wait_ready and take_one, what the lockstep loops of the sim and the base wait
and take with: the ready subscriptions in the order given, ready for as long as a message is
queued (so one take per wake-up misses nothing), an empty list on timeout, None for an empty take."""
import time

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32

from mobi_common.node_util import SubscriptionWaiter, take_one

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)


def test_wait_ready_lists_queued_subscriptions_in_order_until_taken():
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = Node("waiter_test", context=ctx)
        subs = [node.create_subscription(Int32, name, lambda m: None, QOS) for name in ("wa", "wb")]
        matched = set()
        pubs = [node.create_publisher(Int32, name, QOS, event_callbacks=PublisherEventCallbacks(
                    matched=lambda info, n=name: matched.add(n) if info.current_count > 0 else None))
                for name in ("wa", "wb")]
        waiter = SubscriptionWaiter(node, subs)
        ex = SingleThreadedExecutor(context=ctx)       # the matched events wake it: no polling
        ex.add_node(node)
        deadline = time.monotonic() + 10.0
        while any(p.get_subscription_count() == 0 for p in pubs) and len(matched) < 2:
            assert time.monotonic() < deadline, "subscriptions never matched"
            ex.spin_once(timeout_sec=deadline - time.monotonic())
        ex.remove_node(node)
        t0 = time.monotonic()
        assert waiter.wait_ready(0.05) == []                      # nothing queued: a timeout
        assert time.monotonic() - t0 >= 0.04
        assert take_one(subs[0]) is None

        pubs[1].publish(Int32(data=7))
        pubs[0].publish(Int32(data=1))
        pubs[0].publish(Int32(data=2))
        for p in pubs:
            assert p.wait_for_all_acked(Duration(seconds=10.0))
        assert waiter.wait_ready(1.0) == subs                     # both, in the order given
        assert take_one(subs[0]).data == 1
        assert waiter.wait_ready(0.0) == subs                     # still one queued on each
        assert take_one(subs[0]).data == 2
        assert waiter.wait_ready(0.0) == [subs[1]]
        assert take_one(subs[1]).data == 7
        assert take_one(subs[1]) is None
        assert waiter.wait_ready(0.0) == []
        assert waiter.wait(0.0) is False
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    assert waiter.wait_ready(0.0) is None                         # the context is down: do not wait
