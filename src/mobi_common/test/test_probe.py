from std_msgs.msg import String
from mobi_common.testing import Probe
def test_probe_roundtrip():
    with Probe("a") as a, Probe("b") as b:
        b.subscribe("chat", String)
        pub = a.node.create_publisher(String, "chat", 10)
        a.wait_for(lambda: pub.get_subscription_count() > 0, 10, "match")
        pub.publish(String(data="hi"))
        msgs = b.wait_for_messages("chat", 1, 5)
        assert msgs[0].data == "hi"


def test_callback_exception_surfaces_in_wait_for():
    import pytest

    with Probe("a") as a, Probe("b") as b:
        def bad(_msg):
            raise ValueError("boom")

        b.node.create_subscription(String, "chat2", bad, 10)
        pub = a.node.create_publisher(String, "chat2", 10)
        a.wait_for(lambda: pub.get_subscription_count() > 0, 10, "match")
        pub.publish(String(data="x"))
        with pytest.raises(RuntimeError, match="probe callback raised") as info:
            b.wait_for(lambda: False, 10, "never")
        assert isinstance(info.value.__cause__, ValueError)
