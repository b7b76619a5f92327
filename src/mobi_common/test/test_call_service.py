"""node_util.call_service: a call whose answer never comes (here: the server holds the first request,
as a request or an answer lost on a lossy link never arrives) times out with one send; with resend
the next copy is answered and wins, and the rest are dropped from the client's pending requests."""
import threading
import time

import pytest
import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.context import Context
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger

from mobi_common.node_util import call_service


@pytest.fixture
def server():
    """A client node and a server whose first request is held (never answered while the test runs)."""
    ctx = Context()
    rclpy.init(context=ctx)
    node = Node("call_service_test", context=ctx)
    release = threading.Event()
    calls = []

    def on(req, resp):
        calls.append(time.monotonic())
        if len(calls) == 1:
            release.wait(60.0)                  # the lost one
        resp.success, resp.message = True, f"answer to request {len(calls)}"
        return resp
    node.create_service(Trigger, "cs_trigger", on, callback_group=ReentrantCallbackGroup())
    client = node.create_client(Trigger, "cs_trigger", callback_group=ReentrantCallbackGroup())
    ex = MultiThreadedExecutor(num_threads=4, context=ctx)
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    try:
        assert client.wait_for_service(timeout_sec=20.0)
        yield client, calls
    finally:
        release.set()
        ex.shutdown()
        spin.join(10.0)
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_without_resend_an_unanswered_request_times_out(server):
    client, calls = server
    with pytest.raises(TimeoutError, match=r"^no answer within 1\.5 s$"):
        call_service(client, Trigger.Request(), timeout=1.5)
    assert len(calls) == 1
    assert not client._pending_requests          # dropped, so a late answer is not kept


def test_with_resend_the_next_copy_is_answered(server):
    client, calls = server
    r = call_service(client, Trigger.Request(), timeout=20.0, resend=0.3)
    assert r.success and r.message == "answer to request 2"
    assert len(calls) == 2
    assert not client._pending_requests


def test_a_timeout_with_resend_says_how_many_requests_were_sent():
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = Node("call_service_nobody", context=ctx)
        client = node.create_client(Trigger, "cs_nobody")
        t0 = time.monotonic()
        with pytest.raises(TimeoutError, match=r"no answer within 1 s \([3-6] requests sent\)"):
            call_service(client, Trigger.Request(), timeout=1.0, resend=0.25)
        assert time.monotonic() - t0 < 3.0
    finally:
        rclpy.shutdown(context=ctx)
