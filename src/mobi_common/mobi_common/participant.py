"""An offboard lockstep participant on an rclpy node (the demo, tests, later the planner).

The simulator's tick is ``wheels/state`` (reliable); a participant other than the base answers
on ``lockstep/ack`` with a std_msgs/Header (stamp = the tick's stamp, or later with a lookahead;
frame_id = its name). See
``mobi_common.lockstep`` and docs/lockstep.md.

:class:`LockstepParticipant` answers each tick one executor cycle after it arrived, so that
everything that reached the node before the tick (an action result, a service response) has been
handled by then; and not at all while the node's own logic is busy deciding (``hold``/``release``,
or a ``gate`` predicate). That makes what the node sends (goals, heartbeats) reach the robot at the
same sim time in every run, however loaded the machine is.

With ``drive_clock`` the node's clock is the tick's time (:func:`drive_clock_by_ticks`): the node
takes no /clock, one executor turn less per tick, and what it stamps or times is the tick it saw.
"""
from __future__ import annotations

import threading
from typing import Callable, Optional

from builtin_interfaces.msg import Time
from rclpy.clock import ClockType
from rclpy.time import Time as RclTime
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from mobi_common.node_util import ExecutorCall

__all__ = ["LockstepParticipant", "StampClock", "drive_clock_by_ticks", "TICK_TOPIC", "ACK_TOPIC", "TICK_QOS"]

TICK_TOPIC = "wheels/state"
ACK_TOPIC = "lockstep/ack"
TICK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def drive_clock_by_ticks(node) -> None:
    """Detach ``node``'s clock from /clock: the node sets it itself (``set_ros_time_override``) to
    the time of the tick it handles, so its time is the same at any load and ordering, and it takes
    no /clock message (each costs an executor turn: 0.3 ms of CPU in a small node)."""
    ts = getattr(node, "_time_source", None)
    clock = node.get_clock()
    if ts is not None:
        ts._associated_clocks.discard(clock)          # rclpy's TimeSource keeps its clocks in this set
        if getattr(ts, "_clock_sub", None) is not None:
            node.destroy_subscription(ts._clock_sub)
            ts._clock_sub = None
    clock._set_ros_time_is_active(True)


#: a stamp this much older than the newest one is a new run (the simulator restarted), not a late one
NEW_RUN_NS = 1_000_000_000


class StampClock:
    """The clock of a node on sim time, read from the stamps of a stream the node takes anyway
    (odometry, bumper states, head states) instead of from /clock: each /clock message costs the
    node an executor turn (0.3 ms of CPU in a small node, at 50 Hz of sim time), and the node's
    clock only stamps its diagnostics and times its goals.

    ``advance(stamp)`` with each message's stamp, after the message was accepted; the clock keeps
    the newest stamp, and goes back only by more than :data:`NEW_RUN_NS` (a new run). Before the
    first stamp it reads 0. With ``use_sim_time`` false it does nothing: the node keeps the wall
    clock (a real robot)."""

    def __init__(self, node):
        self._clock = None
        self._ns = -1
        if node.get_parameter("use_sim_time").value:
            drive_clock_by_ticks(node)
            self._clock = node.get_clock()

    @property
    def active(self) -> bool:
        return self._clock is not None

    def advance(self, stamp) -> None:
        if self._clock is None:
            return
        ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
        if ns > self._ns or ns < self._ns - NEW_RUN_NS:
            self._ns = ns
            self._clock.set_ros_time_override(RclTime(nanoseconds=ns, clock_type=ClockType.ROS_TIME))


class LockstepParticipant:
    """Answer the simulator's ticks as participant ``name`` on ``node``.

    ``on_tick(stamp)`` (optional) runs in the tick's callback, before the answer (e.g. a heartbeat
    stamped with the tick). ``gate()`` (optional) is asked before answering; False holds the answer.
    ``hold()``/``release()`` nest; a release answers the held ticks at once. Thread-safe: the node
    may spin in another thread than the one calling hold/release.

    ``lookahead`` [s]: each answer lets the simulation run this much sim time past the tick without
    waiting for this participant. Only safe for a participant whose messages take effect at least
    that much later (the demo: its next goal starts ``pause`` after the previous one ended). With a
    lookahead a tick is answered only once half of it or less is left (or when re-sent, or on a
    release or poke): one answer, and one executor turn, per half lookahead of sim time instead of
    one per tick, and the simulation still never waits for an answer while the participant keeps up.

    ``drive_clock``: the node's clock reads the newest tick's time, set before ``on_tick`` runs
    (:func:`drive_clock_by_ticks`); a tick older than the newest leaves it alone."""

    def __init__(self, node, name: str, on_tick: Optional[Callable] = None,
                 gate: Optional[Callable[[], bool]] = None, lookahead: float = 0.0,
                 drive_clock: bool = False):
        self.node = node
        self._clock = None
        self._clock_ns = -1
        if drive_clock:
            drive_clock_by_ticks(node)
            self._clock = node.get_clock()
        self.lookahead_ns = int(round(lookahead * 1e9))
        self._acked_ns = -1
        self.name = str(name)
        self._on_tick_cb = on_tick
        self._gate = gate
        self._lock = threading.Lock()
        self._pending: list = []
        self._holds = 0
        self.last_tick = None                  # builtin_interfaces/Time of the newest tick
        self.ticks = 0
        self.acked = 0
        self._pub = node.create_publisher(Header, ACK_TOPIC, TICK_QOS)
        self._gc = ExecutorCall(node, self._flush)
        self._sub = node.create_subscription(JointState, TICK_TOPIC, self._on_tick, TICK_QOS)

    def _on_tick(self, msg: JointState) -> None:
        st = msg.header.stamp
        if self._clock is not None:
            ns = st.sec * 1_000_000_000 + st.nanosec
            if ns > self._clock_ns:
                self._clock_ns = ns
                self._clock.set_ros_time_override(RclTime(nanoseconds=ns, clock_type=ClockType.ROS_TIME))
        if self._on_tick_cb is not None:
            self._on_tick_cb(st)
        with self._lock:
            self.last_tick = st
            self.ticks += 1
            self._pending.append(st)
            if self.lookahead_ns:
                left = self._acked_ns - (st.sec * 1_000_000_000 + st.nanosec)   # sim time the sim may still run
                if self.lookahead_ns // 2 < left < self.lookahead_ns:
                    return                     # answered later (a re-sent tick has left == lookahead)
        self._gc.trigger()                     # answered in the next executor cycle

    def _flush(self) -> None:
        with self._lock:
            if self._holds or not self._pending:
                return
            if self._gate is not None and not self._gate():
                return
            newest, self._pending = self._pending[-1], []
            ns = newest.sec * 1_000_000_000 + newest.nanosec + self.lookahead_ns
            # the same tick again is the sim re-sending it while participants join: the answer
            # sent before the sim's reader had matched this writer was lost (volatile), so send it
            # again; an older tick arriving late needs no answer
            if ns < self._acked_ns:
                return
            self._acked_ns = ns
        self._pub.publish(Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
                                 frame_id=self.name))
        self.acked += 1

    def hold(self) -> None:
        """Stop answering (the simulation waits) until ``release``."""
        with self._lock:
            self._holds += 1

    def release(self) -> None:
        with self._lock:
            self._holds = max(0, self._holds - 1)
        self._gc.trigger()

    def poke(self) -> None:
        """Re-check the gate now (call after changing what it looks at)."""
        self._gc.trigger()

    def close(self) -> None:
        self._gc = ExecutorCall(self.node)      # a trigger after close answers nothing
