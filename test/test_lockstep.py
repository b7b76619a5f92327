"""Lockstep through real processes (sim + base + an offboard participant over DDS).

* the main job twice with the same seed, once with two busy-loop processes beside it: the same
  corner reports, and the recorded odom, wheels/command and sim/ground_truth streams equal message
  for message, byte for byte;
* the same goal at rate 0 and at rate 1: the same wheel commands;
* a participant that hangs (SIGSTOP): reported within the timeout, the run goes on, the robot stops
  and does not move on stale commands; after SIGCONT it answers again.
"""
from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.integration

WAIT = 90.0


@contextlib.contextmanager
def busy_loops(n: int = 2):
    """``n`` CPU-burning processes beside the test (a loaded 2-core machine)."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait(timeout=10)


def run_demo(run_dir, domain: int, seed: int) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mobi_launch.cli", "loop", "--seed", str(seed),
                           "--domain", str(domain), "--run-dir", str(run_dir)],
                          capture_output=True, text=True, timeout=600)


def report_lines(out: str) -> list[str]:
    return [ln for ln in out.splitlines() if ln.startswith("corner ") or "mean NEES" in ln]


def stamped_stream(bag_dir, topic: str, msg_type) -> list[tuple[int, bytes]]:
    """(header stamp [ns], CDR bytes) of every message of ``topic`` in the bag, in order. While the
    participants join, the sim re-sends the t = 0 tick and the base answers it again with the same
    bytes, as often as joining takes (wall time): a repeat of the previous message is left out."""
    from rclpy.serialization import deserialize_message
    from mobi_bag.storage import open_bag
    out = []
    for _t, _log, data in open_bag(bag_dir).messages([topic]):
        st = deserialize_message(data, msg_type).header.stamp
        m = (st.sec * 1_000_000_000 + st.nanosec, bytes(data))
        if not out or m != out[-1]:
            out.append(m)
    return out


def test_demo_same_run_idle_and_loaded(tmp_path, ros_domain_id):
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState
    a = run_demo(tmp_path / "idle", ros_domain_id, seed=2)
    assert a.returncode == 0, (a.stdout + a.stderr)[-4000:]
    with busy_loops(2):
        b = run_demo(tmp_path / "loaded", ros_domain_id, seed=2)
    assert b.returncode == 0, (b.stdout + b.stderr)[-4000:]
    ra, rb = report_lines(a.stdout), report_lines(b.stdout)
    assert len(ra) == 5, a.stdout[-3000:]
    assert ra == rb
    for topic, typ in (("/odom", Odometry), ("/wheels/command", JointState), ("/sim/ground_truth", Odometry)):
        sa = stamped_stream(tmp_path / "idle" / "bag", topic, typ)
        sb = stamped_stream(tmp_path / "loaded" / "bag", topic, typ)
        # the recorder joins when it has matched: compare the window both bags hold
        lo = max(sa[0][0], sb[0][0])
        hi = min(sa[-1][0], sb[-1][0])
        wa = [m for m in sa if lo <= m[0] <= hi]
        wb = [m for m in sb if lo <= m[0] <= hi]
        print(f"{topic}: {len(wa)} messages equal over t = {lo * 1e-9:.2f} .. {hi * 1e-9:.2f} s")
        assert lo <= 1_000_000_000, f"{topic}: a bag starts at {lo * 1e-9:.2f} s, after the first leg started"
        assert hi >= 15_000_000_000, f"{topic}: the common window ends at {hi * 1e-9:.2f} s"
        assert len(wa) == len(wb) and len(wa) > 100
        first = next((i for i, (x, y) in enumerate(zip(wa, wb)) if x != y), None)
        assert first is None, f"{topic}: message {first} differs (t = {wa[first][0] * 1e-9:.3f} s)"


class Participant:
    """The probe as lockstep participant 'test', with the base's heartbeat at every tick."""

    def __init__(self, probe, lookahead: float = 0.0):
        from rclpy.action import ActionClient
        from std_msgs.msg import Header
        from mobi_common.node_util import RELIABLE_QOS
        from mobi_common.participant import LockstepParticipant
        from mobi_interfaces.action import FollowPath
        self.FP = FollowPath
        node = probe.node
        self.probe = probe
        self.hb = node.create_publisher(Header, "base/heartbeat", RELIABLE_QOS)
        self.beating = True
        self.part = LockstepParticipant(node, "test", on_tick=self._tick, lookahead=lookahead)
        self.client = ActionClient(node, FollowPath, "base/follow_path")

    def _tick(self, stamp):
        from std_msgs.msg import Header
        if self.beating and stamp.nanosec % 100_000_000 == 0:
            self.hb.publish(Header(stamp=stamp))

    def goal(self, dx: float, start: float, speed: float = 0.4):
        from builtin_interfaces.msg import Time
        from geometry_msgs.msg import Pose2D
        g = self.FP.Goal(frame_id="odom", mode=self.FP.Goal.MODE_SMOOTH_DRIVER,
                         heading_mode=self.FP.Goal.HEADING_FIXED, max_speed=speed, max_accel=0.4,
                         max_lat_accel=0.4, max_lat_jerk=1.0, max_yaw_rate=0.5)
        g.start_time = Time(sec=int(start), nanosec=int(round((start % 1) * 1e9)))
        g.points = [Pose2D(x=0.0, y=0.0, theta=0.0), Pose2D(x=float(dx), y=0.0, theta=0.0)]
        self.probe.wait_for(self.client.server_is_ready, WAIT, "base/follow_path")
        sent = self.probe.in_spin(lambda: self.client.send_goal_async(g))
        gh = self.probe.wait_for_future(sent, WAIT, "goal accepted")
        assert gh.accepted
        return self.probe.in_spin(gh.get_result_async)


def stamp_ns(st) -> int:
    return st.sec * 1_000_000_000 + st.nanosec


def _commands_of_goal(launched, rate: float) -> list[tuple[int, tuple]]:
    from sensor_msgs.msg import JointState
    from mobi_common.node_util import RELIABLE_QOS
    stack = launched("robot", rate=rate, sets=["sim.devices=[sonar, bumpers]"],
                     extra_args=["--lockstep-with", "test"], use_sim_time=False)
    p = stack.probe
    p.subscribe("wheels/command", JointState, RELIABLE_QOS)
    part = Participant(p)
    part.part.hold()                                   # t = 0 until the goal is in
    p.wait_for(lambda: p.node.count_publishers("wheels/command") >= 1, WAIT, "base's wheels/command")
    fut = part.goal(0.8, start=0.5)
    part.part.release()
    t0 = time.monotonic()
    res = p.wait_for_future(fut, WAIT, "goal result").result
    wall = time.monotonic() - t0
    assert res.outcome == part.FP.Result.OUTCOME_SUCCEEDED, res.message
    end = stamp_ns(res.end_time)
    p.wait_for(lambda: any(stamp_ns(m.header.stamp) >= end for m in p.messages["wheels/command"]), WAIT,
               "the goal's last command")
    cmds = [(stamp_ns(m.header.stamp), tuple(m.velocity)) for m in p.messages["wheels/command"]
            if 400_000_000 <= stamp_ns(m.header.stamp) <= end]
    stack.stop()
    return cmds, wall, end * 1e-9


def test_rate0_and_rate1_same_wheel_commands(launched):
    fast, _, _ = _commands_of_goal(launched, 0.0)
    real, wall, t_end = _commands_of_goal(launched, 1.0)
    print(f"rate 1: the goal's {t_end:.2f} s of sim time took {wall:.2f} s of wall time")
    assert wall >= 0.95 * t_end              # lockstep at rate 1: never faster than real time
    moving = [c for c in fast if any(abs(v) > 1e-6 for v in c[1])]
    print(f"{len(fast)} commands, {len(moving)} moving; rate 0 == rate 1: {fast == real}")
    assert len(moving) > 50
    assert [c[0] for c in fast] == [c[0] for c in real]        # one answer per 20 ms tick
    assert fast == real


def test_hung_participant_reported_and_robot_stopped(launched):
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from mobi_common.node_util import RELIABLE_QOS
    timeout = 0.5
    stack = launched("robot", rate=0.0, sets=["sim.devices=[bumpers]", f"sim.lockstep.timeout={timeout}"],
                     extra_args=["--lockstep-with", "test"], use_sim_time=False)
    p = stack.probe
    p.subscribe("sim/ground_truth", Odometry, RELIABLE_QOS)
    p.subscribe("/diagnostics", DiagnosticArray, RELIABLE_QOS)
    part = Participant(p, lookahead=0.0)
    fut = part.goal(3.0, start=0.2)
    p.wait_for(lambda: (m := p.last("sim/ground_truth")) is not None and m.twist.twist.linear.x > 0.3, WAIT,
               "driving at speed")
    base = stack.node_pid("base")
    os.kill(base, signal.SIGSTOP)
    t_stop = time.monotonic()
    try:
        def reported():
            for m in p.messages["/diagnostics"]:
                for st in m.status:
                    kv = {v.key: v.value for v in st.values}
                    if st.name.startswith("sim") and kv.get("lockstep.dropped.base") == "True" \
                            and "lockstep.late.base" in kv:
                        return kv
            return None
        kv = p.wait_for(reported, WAIT, "the sim reporting the base on /diagnostics")
        t_report = time.monotonic() - t_stop
        late = float(kv["lockstep.late.base"])
        print(f"base SIGSTOPped: reported after {t_report:.2f} s wall ({late:.2f} s late)")
        assert timeout <= late < timeout + 1.0
        # the run goes on without it, motors stopped: the robot comes to rest and stays there
        n0 = len(p.messages["sim/ground_truth"])
        p.wait_for(lambda: len(p.messages["sim/ground_truth"]) > n0 + 150, WAIT, "3 s of sim time without the base")
        after = p.messages["sim/ground_truth"][n0:]
        t_cut = stamp_ns(after[0].header.stamp) + 500_000_000
        rest = [m for m in after if stamp_ns(m.header.stamp) >= t_cut]
        assert rest and all(math.hypot(m.twist.twist.linear.x, m.twist.twist.linear.y) < 1e-3 for m in rest)
        x = [m.pose.pose.position.x for m in rest]
        assert max(x) - min(x) < 1e-4, "the robot moved on a stale command"
    finally:
        os.kill(base, signal.SIGCONT)
    # it answers again: the sim stops reporting it dropped
    n_diag = len(p.messages["/diagnostics"])

    def rejoined():
        for m in p.messages["/diagnostics"][n_diag:]:
            for st in m.status:
                kv = {v.key: v.value for v in st.values}
                if st.name.startswith("sim") and kv.get("lockstep.dropped.base") == "False":
                    return True
        return False
    p.wait_for(rejoined, WAIT, "the base back in the lockstep")
    del fut
