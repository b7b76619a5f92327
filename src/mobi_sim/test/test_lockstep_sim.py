"""The sim node in lockstep, in-process against a probe playing the base: it holds at t = 0 until
the base answers, applies each answer for exactly the period after its tick (the run equals an
offline replay of the same commands through the same seeded body, bit for bit), ignores commands
that answer no tick (counted), and with on_timeout 'hold' keeps holding a silent participant while
reporting it."""
import math

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

from mobi_common.description import load_robot
from mobi_common.node_util import RELIABLE_QOS
from mobi_common.testing import Probe
from mobi_sim.clock import SimClock
from mobi_sim.omni_body import BodySettings, OmniBody
from mobi_sim.world import default_world_path, load_world

from mobi_sim.testing import running_sim

NAMES = ["wheel_0", "wheel_1", "wheel_2"]


def t_of(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

WAIT = 30.0
PERIOD_NS = 20_000_000


def ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class FakeBase:
    """Answers every wheels/state tick with ``policy(k)`` [rad/s], stamped with the tick."""

    def __init__(self, probe, policy, stamp_offset_ns=0):
        self.p, self.policy, self.offset = probe, policy, stamp_offset_ns
        self.pub = probe.node.create_publisher(JointState, "wheels/command", RELIABLE_QOS)
        self.ticks = []
        self.answering = True
        probe.node.create_subscription(JointState, "wheels/state", self._on_tick, RELIABLE_QOS)

    def _on_tick(self, msg):
        self.ticks.append(ns(msg.header.stamp))
        if not self.answering:
            return
        k = ns(msg.header.stamp) // PERIOD_NS
        cmd = JointState(name=list(NAMES), velocity=[float(v) for v in self.policy(k)])
        cmd.header.stamp = msg.header.stamp
        cmd.header.stamp.nanosec = (cmd.header.stamp.nanosec + self.offset) % 1_000_000_000
        self.pub.publish(cmd)


def policy(k):
    return np.array([2.0 * math.sin(0.05 * k), 3.0, -2.5 + 0.01 * k]) if k < 150 else np.zeros(3)


def test_lockstep_holds_at_start_then_applies_each_answer_for_its_period():
    seed = 7
    with running_sim(**{"rate": 0.0, "seed": seed, "lockstep.participants": ["base"],
                        "ground_truth_rate": 50.0}) as sim, Probe("fake_base") as p:
        p.subscribe("sim/ground_truth", Odometry, RELIABLE_QOS)
        base = FakeBase(p, policy)
        base.answering = False
        # held at t = 0: the t = 0 tick is sent again while the participant has not joined
        p.wait_for(lambda: len(base.ticks) >= 2, WAIT, "the t = 0 tick twice")
        assert set(base.ticks) == {0} and sim.clock.steps == 0
        base.answering = True
        base.pub.publish(_answer(0))                 # the answer to the t = 0 tick
        p.wait_for(lambda: any(t_of(m) >= 3.2 for m in p.messages["sim/ground_truth"]), WAIT, "3.2 s of sim time")
        truth = {ns(m.header.stamp): m for m in p.messages["sim/ground_truth"]}
        assert sim._barrier.stale["base"] == 0
    # offline: the same seeded body, each policy(k) held for the period after tick k
    robot = load_robot()
    world = load_world(default_world_path())
    body_ss, _ = np.random.SeedSequence(seed).spawn(2)
    body = OmniBody(robot, world, np.array(world.robot_start, float),
                    BodySettings(radius_sigma=5e-4, slip_sigma=0.045, motor_tau=0.05, collide=True),
                    np.random.default_rng(body_ss))
    dt = SimClock(200.0).dt
    compared = 0
    for k in range(160):
        for _ in range(4):
            body.step(dt, policy(k))
        t = (k + 1) * PERIOD_NS
        if t in truth:
            m = truth[t]
            assert (m.pose.pose.position.x, m.pose.pose.position.y) == (float(body.pose[0]), float(body.pose[1])), t
            compared += 1
    assert compared >= 150
    moved = np.hypot(body.pose[0] - world.robot_start[0], body.pose[1] - world.robot_start[1])
    assert moved > 0.1


def _answer(k):
    from builtin_interfaces.msg import Time
    m = JointState(name=list(NAMES), velocity=[float(v) for v in policy(k)])
    m.header.stamp = Time(sec=0, nanosec=k * PERIOD_NS)
    return m


def test_commands_that_answer_no_tick_are_counted_not_applied():
    with running_sim(**{"rate": 0.0, "lockstep.participants": ["base"]}) as sim, Probe("fake_base") as p:
        p.subscribe("sim/ground_truth", Odometry, RELIABLE_QOS)
        FakeBase(p, lambda k: np.array([5.0, 5.0, 5.0]), stamp_offset_ns=5_000_000)   # 5 ms off the tick
        p.wait_for(lambda: sim._barrier.stale["base"] >= 3, WAIT, "out-of-step commands counted")
        assert sim.clock.steps == 0 and not np.any(sim._cmd)


def test_hold_policy_keeps_holding_and_reports_again():
    with running_sim(**{"rate": 0.0, "lockstep.participants": ["base", "test"], "lockstep.timeout": 0.2,
                        "lockstep.on_timeout": "hold", "lockstep.join_timeout": 0.3}) as sim, Probe("fake_base") as p:
        FakeBase(p, lambda k: np.zeros(3))
        p.wait_for(lambda: sum(r.name == "test" for r in sim.late_reports) >= 3, WAIT,
                   "the silent participant reported three times")
        assert not any(r.dropped for r in sim.late_reports)
        assert sim.clock.steps == 0                  # nobody went on without it
        assert "test" in sim.lockstep_summary()
