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


@pytest.mark.parametrize("executor", ["events", "single"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_under_message_load_stops_the_node_cleanly(sig, executor):
    env = dict(os.environ, MOBI_EXECUTOR=executor)      # the session's isolated domain (conftest.py)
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


SIM_TIME = r'''
import sys, time
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from mobi_common.node_util import RELIABLE_QOS, run_node


class SimTimed(Node):
    """Publishes its own /clock, 20 ms a step, and counts a 0.1 s sim-time timer and a topic."""
    def __init__(self):
        super().__init__("sim_timed", parameter_overrides=[Parameter("use_sim_time", value=True)])
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        self.pub = self.create_publisher(String, "chatter", RELIABLE_QOS)
        self.create_subscription(String, "chatter", self.on_msg, RELIABLE_QOS)
        self.ns, self.fired, self.got = 0, 0, 0
        self.create_timer(0.1, self.on_timer)
        from rclpy.clock import Clock as RClock, ClockType
        self.create_timer(0.001, self.step, clock=RClock(clock_type=ClockType.STEADY_TIME))

    def step(self):
        if self.ns >= 2_000_000_000:                 # 2 s of sim time: 20 timer periods
            print(f"type {type(self.executor).__name__} fired {self.fired} got {self.got}", flush=True)
            raise SystemExit(0)
        self.ns += 20_000_000
        m = Clock()
        m.clock.sec, m.clock.nanosec = divmod(self.ns, 1_000_000_000)
        self.clock_pub.publish(m)
        self.pub.publish(String(data="x"))

    def on_timer(self):
        self.fired += 1

    def on_msg(self, msg):
        self.got += 1


try:
    run_node(SimTimed, executor=sys.argv[1] if len(sys.argv) > 1 else None)
except SystemExit:
    pass
'''


@pytest.mark.parametrize("executor,type_name", [("events", "EventsExecutor"), ("single", "SingleThreadedExecutor")])
def test_each_executor_runs_sim_time_timers_and_subscriptions(executor, type_name):
    p = subprocess.run([sys.executable, "-c", SIM_TIME], env=dict(os.environ, MOBI_EXECUTOR=executor),
                       capture_output=True, text=True, timeout=60)
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("type ")), "")
    assert line, p.stdout + p.stderr
    _, name, _, fired, _, got = line.split()
    assert name == type_name
    # 2 s of sim time in 20 ms steps: the 0.1 s timer fires on sim time (19-20 times, whatever the
    # wall time took), and the topic's messages arrive
    assert 18 <= int(fired) <= 21, line
    assert int(got) >= 50, line


def test_run_node_s_own_executor_kind_wins_over_the_environment():
    """``run_node(..., executor="single")`` (the sim's) spins in rclpy's single-threaded executor
    under MOBI_EXECUTOR=events too."""
    p = subprocess.run([sys.executable, "-c", SIM_TIME, "single"], env=dict(os.environ, MOBI_EXECUTOR="events"),
                       capture_output=True, text=True, timeout=60)
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("type ")), "")
    assert line.split()[1:2] == ["SingleThreadedExecutor"], p.stdout + p.stderr


def test_an_unknown_executor_is_refused_with_the_variable_and_the_choices(monkeypatch):
    from mobi_common.node_util import make_executor
    monkeypatch.setenv("MOBI_EXECUTOR", "fast")
    with pytest.raises(ValueError, match=r"MOBI_EXECUTOR='fast'.*single, events"):
        make_executor()
