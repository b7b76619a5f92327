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


EARLY = r'''
import os, signal, sys
from mobi_common.signals import note_sigint
note_sigint()                                  # as a node module does first when run as __main__
os.kill(os.getpid(), signal.SIGINT)            # the launcher stops it while it is still importing
import numpy, scipy.special                    # noqa: F401,E401  (the imports go on)
from rclpy.node import Node
from mobi_common.node_util import run_node
built = []
sys.exit(run_node(lambda: built.append(1) or Node("never")))
'''


def test_a_sigint_while_importing_ends_the_node_cleanly_without_building_it():
    p = subprocess.run([sys.executable, "-c", EARLY], env=dict(os.environ), capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr and "KeyboardInterrupt" not in p.stderr, p.stderr


def test_node_modules_note_sigint_only_when_run_as_main():
    code = ("import signal; h = signal.getsignal(signal.SIGINT); import mobi_base.base_node, mobi_sim.sim_node; "
            "assert signal.getsignal(signal.SIGINT) is h")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
