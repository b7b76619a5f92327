"""Test support for the base node: a lockstep fake simulator (no rclpy in the base's core modules;
this one is for tests only).

``LockstepSim`` plays the sim's side of the wheels: each ``step`` advances ``STEP_NS`` of sim time,
publishes the encoder state (and whatever ``_inputs`` adds) and then /clock, waits (bounded) for the
base's wheel command of that period, and integrates it through an acceleration-limited motor and
exact rigid-body motion. Subclasses add the other topics a test needs.
"""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import TwistStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from mobi_common import se2

from mobi_base import kinematics as kin
from mobi_base.odometry import step_relation

__all__ = ["STEP_NS", "DT", "stamp", "LockstepSim"]

STEP_NS = 10_000_000
DT = STEP_NS * 1e-9


def stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class LockstepSim:
    """Wheels with an acceleration-limited motor, exact rigid-body motion, /clock in lockstep."""

    def __init__(self, probe, geom):
        self.p, self.geom = probe, geom
        n = probe.node
        self.clock_pub = n.create_publisher(Clock, "/clock", 10)
        self.state_pub = n.create_publisher(JointState, "wheels/state", 10)
        self.cmd_pub = n.create_publisher(TwistStamped, "cmd_vel", 10)
        probe.subscribe("wheels/command", JointState)
        self.ns = 0
        self.angle = np.zeros(3)
        self.rate = np.zeros(3)
        self.pose = np.zeros(3)
        self.names = ["wheel_0", "wheel_1", "wheel_2"]

    def publish_state(self, stamp_ns=None, positions=None, names=None):
        m = JointState()
        m.header.stamp = stamp(self.ns if stamp_ns is None else stamp_ns)
        m.name = self.names if names is None else names
        m.position = [float(a) for a in (self.angle if positions is None else positions)]
        m.velocity = [float(r) for r in self.rate]
        self.state_pub.publish(m)

    def send_cmd(self, vx, vy, w, frame=""):
        m = TwistStamped()
        m.header.stamp = stamp(self.ns)
        m.header.frame_id = frame
        m.twist.linear.x, m.twist.linear.y, m.twist.angular.z = float(vx), float(vy), float(w)
        self.cmd_pub.publish(m)

    def command_at(self, ns):
        """The newest wheel command stamped at or after ``ns``, or None."""
        for m in reversed(self.p.messages["wheels/command"]):
            if m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec >= ns:
                return m
        return None

    def _inputs(self) -> None:
        """Published after the wheel state and before /clock each step (subclasses: more topics)."""

    def step(self, before_clock=None):
        """Advance one step: state (+ inputs) and clock, wait for the base's command of this period,
        integrate it. Returns the command."""
        self.ns += STEP_NS
        self.publish_state()
        self._inputs()
        if before_clock:
            before_clock()
        clock = Clock(clock=stamp(self.ns))
        self.clock_pub.publish(clock)
        cmd = None
        for _ in range(5):
            try:
                cmd = self.p.wait_for(lambda: self.command_at(self.ns), 1.0, f"wheels/command at {self.ns} ns")
                break
            except TimeoutError:
                # the base's best-effort /clock reader may match this writer only after a sample was
                # sent (discovery is per side): the same time again is harmless, a lost one stalls
                self.clock_pub.publish(clock)
        if cmd is None:
            raise TimeoutError(f"no wheels/command at {self.ns} ns within 5 s (clock sent 5 times)")
        self.integrate(np.array(cmd.velocity))
        return cmd

    def integrate(self, target):
        amax = self.geom.wheel_max_accel * DT
        new_rate = self.rate + np.clip(target - self.rate, -amax, amax)
        mean_rate = 0.5 * (self.rate + new_rate)
        self.angle = self.angle + mean_rate * DT
        self.rate = new_rate
        vx, vy, w = kin.forward(mean_rate, self.geom)
        self.pose = se2.compose(self.pose, step_relation([vx * DT, vy * DT, w * DT]))
