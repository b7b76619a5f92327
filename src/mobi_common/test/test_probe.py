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
