"""run_node stops cleanly on SIGINT and SIGTERM while messages are being taken and published:
exit code 0, no traceback (a KeyboardInterrupt raised inside rclpy's message conversion used to
surface as a pybind11 RuntimeError and exit 1)."""
import os
import signal
import subprocess
import sys

import pytest

NODE = r'''
import sys
from std_msgs.msg import String
from rclpy.node import Node
from mobi_common.node_util import RELIABLE_QOS, create_draining_subscription, run_node


class Flood(Node):
    def __init__(self):
        super().__init__("flood")
        self.pub = self.create_publisher(String, "flood", RELIABLE_QOS)
        self.n = 0
        create_draining_subscription(self, String, "flood", self.on_msg, RELIABLE_QOS)
        self.create_timer(0.001, self.tick)

    def tick(self):
        for _ in range(5):
            self.pub.publish(String(data="x" * 200))

    def on_msg(self, msg):
        self.n += 1
        if self.n == 100:
            print("flowing", flush=True)


sys.exit(run_node(Flood))
'''


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_under_message_load_stops_the_node_cleanly(sig):
    env = dict(os.environ)                 # the session's isolated domain (conftest.py)
    for attempt in range(4):
        p = subprocess.Popen([sys.executable, "-c", NODE], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        try:
            line = p.stdout.readline()                  # blocks until messages flow (or the node dies)
            assert line.strip() == "flowing", p.stderr.read()
            p.send_signal(sig)
            out, err = p.communicate(timeout=20)
        finally:
            if p.poll() is None:
                p.kill()
                p.communicate()
        assert p.returncode == 0, f"attempt {attempt}: exit {p.returncode}\n{err}"
        assert "Traceback" not in err, err
