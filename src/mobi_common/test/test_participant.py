"""LockstepParticipant on a node: answers, and the answer again for a tick the sim re-sends."""
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from mobi_common.participant import ACK_TOPIC, TICK_QOS, TICK_TOPIC, LockstepParticipant
from mobi_common.testing import Probe


def _tick(sec: int, nanosec: int = 0) -> JointState:
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
    return m


def test_a_re_sent_tick_is_answered_again_and_an_old_one_not():
    """While participants join, the sim sends the t = 0 tick again every half second: an answer
    sent before the sim's reader had matched the participant's writer is lost (volatile), so the
    participant answers the same tick again (the two-host run at 30 % loss waited 120 s for a
    planner that had answered once). A tick older than the last answered is not answered."""
    part_probe = Probe("participant_host")
    sim = Probe("participant_sim")
    try:
        part = LockstepParticipant(part_probe.node, "planner", lookahead=0.2)
        ticks = sim.node.create_publisher(JointState, TICK_TOPIC, TICK_QOS)
        sim.subscribe(ACK_TOPIC, Header, qos=TICK_QOS)
        sim.wait_for(lambda: ticks.get_subscription_count() >= 1 and part._pub.get_subscription_count() >= 1,
                     10.0, "matched")
        ticks.publish(_tick(0))
        first = sim.wait_for_messages(ACK_TOPIC, 1)[0]
        assert (first.frame_id, first.stamp.sec, first.stamp.nanosec) == ("planner", 0, 200_000_000)
        ticks.publish(_tick(0))                           # the same tick again
        again = sim.wait_for_messages(ACK_TOPIC, 2)[1]
        assert (again.stamp.sec, again.stamp.nanosec) == (0, 200_000_000)
        ticks.publish(_tick(1))
        sim.wait_for_messages(ACK_TOPIC, 3)
        ticks.publish(_tick(0, 20_000_000))               # older than the last answer: no answer
        ticks.publish(_tick(1, 20_000_000))               # more than half the lookahead left: later
        ticks.publish(_tick(1, 100_000_000))              # half of it left: answered
        last = sim.wait_for_messages(ACK_TOPIC, 4)[3]
        assert (last.stamp.sec, last.stamp.nanosec) == (1, 300_000_000)
        assert len(sim.messages[ACK_TOPIC]) == 4
    finally:
        sim.close()
        part_probe.close()


def test_with_a_lookahead_a_participant_answers_once_per_half_lookahead():
    """A lookahead L lets the sim run L past the tick answered; the participant answers again once
    L/2 or less is left, so 1 s of 20 ms ticks, each sent as the sim sends them (once an answer
    covers it), gets an answer per L/2 of sim time (11; at most twice that when a tick comes
    before the last answer went out), not one per tick (51), and the sim always goes on."""
    part_probe = Probe("participant_sparse")
    sim = Probe("participant_sparse_sim")
    try:
        LockstepParticipant(part_probe.node, "planner", lookahead=0.2)
        ticks = sim.node.create_publisher(JointState, TICK_TOPIC, TICK_QOS)
        sim.subscribe(ACK_TOPIC, Header, qos=TICK_QOS)
        sim.wait_for(lambda: ticks.get_subscription_count() >= 1 and sim.node.count_publishers(ACK_TOPIC) >= 1,
                     10.0, "matched")
        for k in range(51):                               # 0 .. 1.0 s
            t = 20_000_000 * k
            if k:
                sim.wait_for(lambda: horizon_of(sim) >= t, 10.0, f"the answer covering tick {k}")
            ticks.publish(_tick(t // 1_000_000_000, t % 1_000_000_000))
        sim.wait_for(lambda: horizon_of(sim) >= 1_200_000_000, 10.0, "the answer to the last tick")
        acks = sim.messages[ACK_TOPIC]
        assert 11 <= len(acks) <= 22, [(a.stamp.sec, a.stamp.nanosec) for a in acks]
    finally:
        sim.close()
        part_probe.close()


def horizon_of(probe) -> int:
    acks = probe.messages.get(ACK_TOPIC, [])
    return max((a.stamp.sec * 1_000_000_000 + a.stamp.nanosec for a in acks), default=-1)


def test_a_participant_driving_the_clock_reads_the_tick_and_takes_no_clock():
    """``drive_clock``: the node's clock is the newest tick's time, set before ``on_tick`` runs;
    /clock no longer moves it (the node has no /clock subscription), and an older tick leaves it."""
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    part_probe = Probe("participant_clocked", use_sim_time=True)
    sim = Probe("participant_sim_clock")
    try:
        node = part_probe.node
        seen = []
        part = part_probe.in_spin(lambda: LockstepParticipant(
            node, "planner", on_tick=lambda st: seen.append((st.sec, node.get_clock().now().nanoseconds)),
            drive_clock=True))
        assert not any(s.topic_name == "/clock" for s in node.subscriptions)
        ticks = sim.node.create_publisher(JointState, TICK_TOPIC, TICK_QOS)
        clock = sim.node.create_publisher(Clock, "/clock", QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        sim.subscribe(ACK_TOPIC, Header, qos=TICK_QOS)
        sim.wait_for(lambda: ticks.get_subscription_count() >= 1 and part._pub.get_subscription_count() >= 1,
                     10.0, "matched")
        ticks.publish(_tick(3, 20_000_000))
        sim.wait_for_messages(ACK_TOPIC, 1)
        assert seen == [(3, 3_020_000_000)]              # the clock was the tick's when on_tick ran
        clock.publish(Clock(clock=Time(sec=100)))         # /clock does not move it
        ticks.publish(_tick(2))                           # nor does an older tick
        sim.wait_for(lambda: len(seen) == 2, 10.0, "the older tick")
        assert node.get_clock().now().nanoseconds == 3_020_000_000
        ticks.publish(_tick(4))
        sim.wait_for_messages(ACK_TOPIC, 2)
        assert node.get_clock().now().nanoseconds == 4_000_000_000
    finally:
        sim.close()
        part_probe.close()


def _stamp(sec: int, nanosec: int = 0):
    from builtin_interfaces.msg import Time
    return Time(sec=sec, nanosec=nanosec)


def test_a_stamp_clock_follows_the_newest_stamp_and_takes_no_clock():
    """``StampClock`` on a sim-time node: no /clock subscription; the clock reads the newest stamp
    given, a late (older) stamp leaves it, one more than a second older is a new run and sets it."""
    from mobi_common.participant import StampClock

    p = Probe("stamp_clocked", use_sim_time=True)
    try:
        node = p.node
        c = p.in_spin(lambda: StampClock(node))
        assert c.active
        assert not any(s.topic_name == "/clock" for s in node.subscriptions)
        assert node.get_clock().now().nanoseconds == 0
        c.advance(_stamp(5, 500))
        assert node.get_clock().now().nanoseconds == 5_000_000_500
        c.advance(_stamp(4, 600_000_000))                # late by 0.4 s: kept
        assert node.get_clock().now().nanoseconds == 5_000_000_500
        c.advance(_stamp(6))
        assert node.get_clock().now().nanoseconds == 6_000_000_000
        c.advance(_stamp(0, 20_000_000))                 # a new run
        assert node.get_clock().now().nanoseconds == 20_000_000
    finally:
        p.close()


def test_a_stamp_clock_on_wall_time_leaves_the_clock_alone():
    from mobi_common.participant import StampClock

    p = Probe("stamp_wall")
    try:
        c = p.in_spin(lambda: StampClock(p.node))
        assert not c.active
        c.advance(_stamp(5))
        assert p.node.get_clock().now().nanoseconds > 1_000_000_000 * 1_000_000_000  # wall time (after 2001)
    finally:
        p.close()
