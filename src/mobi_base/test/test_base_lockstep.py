"""BaseNode as a lockstep participant (``lockstep: true``), in-process, the simulator faked in the
test: one answer per tick, stamped with the tick; the same tick again gets the same answer;
inputs sent between ticks (cmd_vel, bumpers, heartbeat) act at the next tick, whenever they
arrived; a bumper press makes that tick's answer zero; the base's clock is the tick's time."""
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import TwistStamped
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from mobi_common.node_util import RELIABLE_QOS
from mobi_common.testing import NodeRunner, Probe
from mobi_interfaces.msg import BumperState

from mobi_base.base_node import BaseNode

PERIOD_NS = 20_000_000
NAMES = ["wheel_0", "wheel_1", "wheel_2"]


def ns(st) -> int:
    return st.sec * 1_000_000_000 + st.nanosec


class TickSim:
    def __init__(self, probe):
        self.p = probe
        n = probe.node
        self.ticks = n.create_publisher(JointState, "wheels/state", RELIABLE_QOS)
        self.cmd_vel = n.create_publisher(TwistStamped, "cmd_vel", RELIABLE_QOS)
        self.bumpers = n.create_publisher(BumperState, "bumpers", RELIABLE_QOS)
        self.hb = n.create_publisher(Header, "base/heartbeat", RELIABLE_QOS)
        probe.subscribe("wheels/command", JointState, RELIABLE_QOS)
        self.k = 0

    def sent(self, pub, msg):
        """Publish an input and wait until the base's reader has it (reliable: acknowledged)."""
        pub.publish(msg)
        assert pub.wait_for_all_acked(Duration(seconds=5.0))

    def tick(self, k=None):
        """Publish the tick k (default: the next one) and wait for its answer."""
        k = self.k + 1 if k is None else k
        self.k = max(self.k, k)
        t = k * PERIOD_NS
        m = JointState(name=list(NAMES), position=[0.0, 0.0, 0.0], velocity=[0.0] * 3)
        m.header.stamp = Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)
        n0 = len(self.p.messages["wheels/command"])
        for _ in range(5):
            self.ticks.publish(m)
            try:
                return self.p.wait_for(lambda: next((c for c in self.p.messages["wheels/command"][n0:]
                                                     if ns(c.header.stamp) == t), None), 1.0, f"answer to tick {k}")
            except TimeoutError:
                # a reader that matched this writer only after the sample was sent misses it (discovery
                # is per side): the sim sends the same tick again while it waits, and so does this
                continue
        raise TimeoutError(f"no answer to tick {k} (sent 5 times)")


@pytest.fixture
def stack():
    base = NodeRunner(lambda ctx: BaseNode(context=ctx, parameter_overrides=[
        Parameter("use_sim_time", Parameter.Type.BOOL, True), Parameter("lockstep", Parameter.Type.BOOL, True)]))
    probe = Probe("tick_sim")
    sim = TickSim(probe)
    try:
        probe.wait_for(lambda: sim.ticks.get_subscription_count() > 0 and sim.cmd_vel.get_subscription_count() > 0
                       and sim.bumpers.get_subscription_count() > 0
                       and probe.node.count_publishers("wheels/command") > 0, 10.0, "base discovery")
        yield sim, base.node, probe
    finally:
        probe.close()
        base.close()


def test_one_answer_per_tick_stamped_with_it_and_the_clock_is_the_tick(stack):
    sim, base, probe = stack
    for _ in range(3):
        c = sim.tick()
        assert list(c.name) == NAMES and not any(c.velocity)
        assert base.get_clock().now().nanoseconds == sim.k * PERIOD_NS
    n0 = len(probe.messages["wheels/command"])
    again = sim.tick(k=sim.k)                  # the same tick again: the same answer, nothing new done
    assert ns(again.header.stamp) == sim.k * PERIOD_NS and base.ticks_answered == 3
    sim.tick()
    assert all(ns(c.header.stamp) % PERIOD_NS == 0 for c in probe.messages["wheels/command"][n0:])


def test_inputs_between_ticks_act_at_the_next_tick(stack):
    sim, base, probe = stack
    sim.tick()
    sim.tick()
    sim.sent(sim.hb, Header(stamp=Time(sec=0, nanosec=30_000_000)))
    sim.tick()                                  # t = 0.06 s: the heartbeat counts at its own sim time
    assert base.autonomy.watchdog.last == pytest.approx(0.03)
    m = TwistStamped()
    m.twist.linear.x = 0.2
    sim.sent(sim.cmd_vel, m)
    # the base is not woken by inputs: nothing is answered until the tick
    n0 = len(probe.messages["wheels/command"])
    c = sim.tick()
    assert any(abs(v) > 1e-9 for v in c.velocity)  # the cmd_vel acted in this tick's period
    assert len(probe.messages["wheels/command"]) == n0 + 1
    for _ in range(3):
        sim.sent(sim.cmd_vel, m)
        c = sim.tick()
    assert any(abs(v) > 1e-9 for v in c.velocity)
    sim.sent(sim.bumpers, BumperState(pressed=[True] + [False] * 11))
    c = sim.tick()
    assert not any(c.velocity)                  # the e-stop in the same control cycle as the press
    assert base.autonomy.latch.active


def test_a_sonar_batch_between_ticks_is_handled_whole(stack):
    """The sim flushes 24 sonar readings at once (0.2 s of the ring): all reach the guard at the
    next tick, none overwritten in the held queue."""
    from sensor_msgs.msg import Range
    sim, base, probe = stack
    pub = probe.node.create_publisher(Range, "sonar/range", RELIABLE_QOS)
    probe.wait_for(lambda: pub.get_subscription_count() > 0, 10.0, "base's sonar subscription")
    for _ in range(3):
        sim.tick()
    t = sim.k * PERIOD_NS
    for i in range(24):
        m = Range(range=1.0 + 0.01 * i, field_of_view=0.52, min_range=0.15, max_range=10.0)
        m.header.frame_id = f"sonar_{i % 12}"
        m.header.stamp = Time(sec=0, nanosec=t - (24 - i) * 1_000_000)
        pub.publish(m)
    assert pub.wait_for_all_acked(Duration(seconds=5.0))
    sim.tick()
    # each sensor's newest reading is the second of its two (i = 12..23)
    np.testing.assert_allclose(base.autonomy.guard.range, [1.0 + 0.01 * (12 + k) for k in range(12)])


def test_what_no_answer_depends_on_goes_out_after_the_answer(stack):
    """``after_answer`` (a goal's feedback): held while the tick is handled, run once the wheel
    command is out; outside a tick it runs at once."""
    sim, base, probe = stack
    order = []
    publish = base.cmd_pub.publish

    def recording(msg):
        order.append(("answer", ns(msg.header.stamp)))
        publish(msg)

    base.cmd_pub.publish = recording

    def hold(twist, now):
        base.after_answer(lambda t=now: order.append(("later", round(t * 1e9))))
        return twist

    base.add_twist_filter(hold)
    sim.tick()
    sim.tick()
    t1, t2 = (sim.k - 1) * PERIOD_NS, sim.k * PERIOD_NS
    # a tick the helper sent again (no answer within its 1 s on a loaded machine: seen in a CI run)
    # is answered again with the same command and no control period: each answer counts once
    once = []
    for e in order:
        if not (e[0] == "answer" and e in once):
            once.append(e)
    assert once == [("answer", t1), ("later", t1), ("answer", t2), ("later", t2)]
    base._filters.remove(hold)
    seen = []
    base.after_answer(lambda: seen.append(1))  # not inside a tick: at once
    assert seen == [1]
